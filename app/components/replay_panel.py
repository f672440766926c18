"""One sample path replayed in the agents' state plane, with a time cursor in the time plots
and, on the network editor's graph, each agent's distance from the agents' average."""

from __future__ import annotations

import math

import numpy as np
import panel as pn
import param

from app.components.explain import explain
from app.components.js import read_js
from app.components.widgets import callback
from app.render import plots
from app.render.figures import TimeFigures, assign
from app.render.plot_health import drawable_path, sample_health
from app.state.state import ExplorerState

__all__ = ["DEVIATION_LABEL", "SPEEDS", "ReplayPanel", "agent_deviation", "replay_timing"]

#: Shortest interval between frames (ms) and the whole replay's length at 1× (s).
INTERVAL_MS = 40
REPLAY_SECONDS = 15
SPEEDS = {"0.5×": 0.5, "1×": 1.0, "2×": 2.0, "4×": 4.0}
DEVIATION_LABEL = "|xᵢ(t) − x̄(t)| / largest on this path"

# A new interval takes effect in the browser at the next Play: restart a running player.
_RESTART_JS = read_js("replay_restart.js")


def replay_timing(n_records: int, speed: float) -> tuple[int, int]:
    """``(step, interval_ms)`` that play ``n_records`` in REPLAY_SECONDS / ``speed``: the
    fewest records per frame that keep a frame at least INTERVAL_MS long."""
    frames = max(1, n_records - 1)
    length_ms = 1000.0 * REPLAY_SECONDS / speed
    step = max(1, math.ceil(frames * INTERVAL_MS / length_ms))
    return step, max(INTERVAL_MS, round(length_ms * step / frames))


def agent_deviation(result, path: int = 0) -> np.ndarray:
    """(R, N): |x_i(t) − mean_j x_j(t)| (Euclidean over the state) on the replayed path
    (:func:`~app.render.plot_health.drawable_path`), divided by its largest value over the path;
    NaN from the path's first unsound record on (where :func:`~app.render.plots.agent_snapshot`
    stops drawing it). Empty (0, N) when there is nothing to draw."""
    x = np.asarray(result.sample_x, dtype=float)  # (S, R, N, n)
    if x.ndim != 4 or x.shape[1] == 0:
        return np.zeros((0, x.shape[2] if x.ndim == 4 else 0))
    chosen = drawable_path(result, path)
    if chosen is None:
        return np.zeros((0, x.shape[2]))
    sound = int(sample_health(result).lengths[chosen])  # where the agents' plane stops too
    xs = x[chosen]
    with np.errstate(invalid="ignore", over="ignore"):
        dev = np.linalg.norm(xs - xs.mean(axis=1, keepdims=True), axis=2)
    dev[sound:] = np.nan
    dev[~np.isfinite(dev)] = np.nan
    top = np.nanmax(dev) if np.any(np.isfinite(dev)) else 0.0
    return dev / top if top > 0 else np.where(np.isfinite(dev), 0.0, np.nan)


class ReplayPanel(pn.viewable.Viewer):
    """Player, speed and the agents' plane; the graph's nodes coloured while it plays."""

    state = param.ClassSelector(class_=ExplorerState)
    speed = param.Selector(default=1.0, objects=list(SPEEDS.values()),
                           doc="replay speed (1×: the whole horizon in REPLAY_SECONDS)")

    def __init__(self, state: ExplorerState, figs: TimeFigures, editor=None, **params):
        super().__init__(state=state, **params)
        self.figs = figs
        self.editor = editor  # a NetworkEditor whose nodes show the deviation (or None)
        self.player = pn.widgets.Player(start=0, end=1, value=0, interval=INTERVAL_MS, step=2,
                                        loop_policy="once", show_loop_controls=False,
                                        show_value=False, width=420, label="t = 0",
                                        visible_buttons=["first", "previous", "reverse",
                                                         "pause", "play", "next", "last"],
                                        css_classes=["agents-player"])
        self.player.jscallback(interval=_RESTART_JS)
        self.player.param.watch(self._draw, "value")
        self.speed_widget = pn.widgets.RadioButtonGroup.from_param(
            self.param.speed, options=SPEEDS, label="speed",
            css_classes=["replay-speed"], width=200, align="center")
        self.param.watch(self._on_speed, "speed")
        self.graph_note = pn.pane.HTML(
            "While it plays, the communication graph fills each agent by its distance from "
            "the agents' average at that time, |xᵢ(t) − x̄(t)|, divided by the largest on this "
            "path (light: at the average; dark purple: farthest).",
            css_classes=["replay-graph-note"], margin=(0, 10), styles={"font-size": "0.85em"})
        self.agents_pane = pn.pane.Bokeh(figs.agents, sizing_mode="stretch_width")
        # carries the run_info source (what the plotted data belongs to) into the document
        figs.agents.renderers[0].tags = [figs.run_info]
        self._paths = None  # the result whose sample path is replayed
        self._deviation = np.zeros((0, 0))  # agent_deviation of it
        state.param.watch(self._on_result, ["result"])
        if state.result is not None:
            self._on_result()

    def __panel__(self):
        return pn.Card(explain("agents"), pn.Row(self.player, self.speed_widget),
                       self.graph_note, self.agents_pane, title="Watch the agents converge",
                       sizing_mode="stretch_width", css_classes=["agents-card"])

    @callback
    def _on_speed(self, *events) -> None:
        self._set_timing()

    def _set_timing(self) -> None:
        step, interval = replay_timing(self.player.end + 1, self.speed)
        self.player.param.update(step=step, interval=interval)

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
        self._deviation = agent_deviation(res)
        x0, x1, y0, y1 = plots.agent_bounds(res)
        self.figs.agents.x_range.update(start=x0, end=x1)
        self.figs.agents.y_range.update(start=y0, end=y1)
        R = len(res.t)
        at_end = self.player.value >= self.player.end
        self.player.end = max(1, R - 1)
        self._set_timing()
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
        self.player.label = f"t = {t:.2f} of {float(res.t[-1]) if R else 0.0:.2f}"
        show = 0 < r < R - 1
        for span in self.figs.cursors:
            span.location = t
            span.visible = show
        if self.editor is not None:
            dev = self._deviation
            self.editor.show_node_values(dev[r] if show and r < len(dev) else None,
                                         DEVIATION_LABEL)
        n = res.scenario.n_states
        self.figs.agents.xaxis.axis_label = "xᵢ₁" if n >= 2 else "t"
        self.figs.agents.yaxis.axis_label = "xᵢ₂" if n >= 2 else "xᵢ₁"
