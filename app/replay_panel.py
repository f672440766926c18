"""One sample path replayed in the agents' state plane, with a time cursor in the time plots."""

from __future__ import annotations

import panel as pn
import param

from . import plots
from .explain import explain
from .figures import TimeFigures, assign
from .state import ExplorerState
from .widgets import callback

__all__ = ["ReplayPanel"]

#: Frames per second of the player and the whole replay's target length (s).
INTERVAL_MS = 40
REPLAY_SECONDS = 15


class ReplayPanel(pn.viewable.Viewer):
    """Player, speed and the agents' plane."""

    state = param.ClassSelector(class_=ExplorerState)

    def __init__(self, state: ExplorerState, figs: TimeFigures, **params):
        super().__init__(state=state, **params)
        self.figs = figs
        self.player = pn.widgets.Player(start=0, end=1, value=0, interval=INTERVAL_MS, step=2,
                                        loop_policy="once", show_loop_controls=False,
                                        show_value=False, width=420,
                                        css_classes=["agents-player"])
        self.player.param.watch(self._draw, "value")
        self.agents_pane = pn.pane.Bokeh(figs.agents, sizing_mode="stretch_width")
        # carries the run_info source (what the plotted data belongs to) into the document
        figs.agents.renderers[0].tags = [figs.run_info]
        self._paths = None  # the result whose sample path is replayed
        state.param.watch(self._on_result, ["result"])
        if state.result is not None:
            self._on_result()

    def __panel__(self):
        return pn.Card(explain("agents"), self.player, self.agents_pane,
                       title="Watch the agents converge", sizing_mode="stretch_width",
                       css_classes=["agents-card"])

    @callback
    def _on_result(self, *events) -> None:
        res = self.state.result
        if res is None:
            return
        # the replayed path is the same in later partials and in the full run after the
        # coarse ensemble (its first paths): then nothing changes
        if plots.same_samples(res, self._paths):
            return
        self._paths = res
        x0, x1, y0, y1 = plots.agent_bounds(res)
        self.figs.agents.x_range.update(start=x0, end=x1)
        self.figs.agents.y_range.update(start=y0, end=y1)
        R = len(res.t)
        at_end = self.player.value >= self.player.end
        # the whole horizon in about REPLAY_SECONDS, whatever the number of records
        step = max(1, round(R / (REPLAY_SECONDS * 1000 / INTERVAL_MS)))
        self.player.param.update(end=max(1, R - 1), step=step)
        if at_end or self.player.value > self.player.end:
            self.player.value = self.player.end
        self._draw()

    @callback
    def _draw(self, *events) -> None:
        res = self.state.result
        if res is None:
            return
        r = int(self.player.value)
        points, trails = plots.agent_snapshot(res, r)
        # the coarse ensemble's first path is the full run's: then nothing is sent
        assign(self.figs.agent_points, points)
        assign(self.figs.agent_trails, trails)
        R = len(res.t)
        t = float(res.t[min(r, R - 1)]) if R else 0.0
        self.figs.agents_time.text = f"t = {t:.2f}"
        show = 0 < r < R - 1
        for span in self.figs.cursors:
            span.location = t
            span.visible = show
        n = res.scenario.n_states
        self.figs.agents.xaxis.axis_label = "xᵢ₁" if n >= 2 else "t"
        self.figs.agents.yaxis.axis_label = "xᵢ₂" if n >= 2 else "xᵢ₁"
