"""One sample path replayed in the agents' state plane, with a time cursor in the time plots
and, on the network editor's graph, each agent's distance from the agents' average.

The page plays it (:class:`ReplayPlayer`, ``js/replay_player.js``) from the whole path, sent
once per result in the ``replay_path`` / ``replay_times`` sources: no frame is a server round
trip. Python draws the record the player rests on (``player.value``), the same values."""

from __future__ import annotations

import numpy as np
import panel as pn
import param
from bokeh.models import ColumnDataSource
from panel.custom import JSComponent

from app.components.editor.editor_overlays import DEVIATION_PALETTE, _bar_alphas, _label_color
from app.components.explain import explain
from app.components.js import read_js
from app.components.widgets import callback
from app.render import plots
from app.render.figures import TimeFigures, assign
from app.render.plot_health import drawable_path, sample_health
from app.state.state import ExplorerState

__all__ = ["DEVIATION_LABEL", "REPLAY_SECONDS", "SPEEDS", "ReplayPanel", "ReplayPlayer",
           "agent_deviation", "replay_columns"]

#: The whole replay's length at 1× (s).
REPLAY_SECONDS = 15
SPEEDS = {"0.5×": 0.5, "1×": 1.0, "2×": 2.0, "4×": 4.0}
DEVIATION_LABEL = "|xᵢ(t) − x̄(t)| / largest on this path"
_LABELS = [_label_color(c) for c in DEVIATION_PALETTE]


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


def replay_columns(result, path: int = 0) -> tuple[dict, dict, int]:
    """What the page needs to play the replayed path without the server:
    ``({"t": (R,)}, {"px", "py", "dev": (R·N,) record-major}, sound records)``. ``px, py``
    are :func:`~app.render.plots.agent_snapshot`'s points at each record (NaN past the
    path's sound part), ``dev`` is :func:`agent_deviation`."""
    x = np.asarray(result.sample_x, dtype=float)
    t = np.asarray(result.t, dtype=float)
    chosen = drawable_path(result, path) if x.ndim == 4 and x.shape[1] else None
    if chosen is None:
        empty = np.zeros(0)
        return {"t": t}, {"px": empty, "py": empty, "dev": empty}, 0
    R, N, n = x.shape[1], x.shape[2], x.shape[3]
    k = int(sample_health(result).lengths[chosen])
    xs = x[chosen]
    px = xs[:, :, 0] if n >= 2 else np.broadcast_to(t[:, None], (R, N))
    py = xs[:, :, 1] if n >= 2 else xs[:, :, 0]
    px, py = np.array(px, dtype=float), np.array(py, dtype=float)
    for a in (px, py):
        a[k:] = np.nan
        a[~np.isfinite(a)] = np.nan
    dev = agent_deviation(result, path)
    if dev.shape != (R, N):
        dev = np.full((R, N), np.nan)
    return {"t": t}, {"px": px.ravel(), "py": py.ravel(), "dev": dev.ravel()}, k


class ReplayPlayer(JSComponent):
    """The player's buttons, scrub bar and time, animated in the page (replay_player.js):
    each frame is drawn from the ``replay_path`` / ``replay_times`` sources with no message
    to the server. ``value`` is the record the page rests on: the browser sets it on a pause,
    a step, a scrub's release and at the end; Python may set it (the page then shows it)."""

    value = param.Integer(default=0, doc="the record shown while not playing")
    start = param.Integer(default=0, constant=True)
    end = param.Integer(default=1, doc="the last record")
    seconds = param.Number(default=REPLAY_SECONDS, doc="length of a whole replay (s)")
    label = param.String(default="t = 0", doc="the time shown while not playing")
    agents = param.Integer(default=0, doc="N of the replayed path")
    sound = param.Integer(default=0, doc="records of the path before it diverged")
    normal_fill = param.List(default=[], doc="the graph nodes' fill outside a replay")
    normal_label = param.List(default=[], doc="their label colours")
    palette = param.List(default=list(DEVIATION_PALETTE), constant=True)
    palette_label = param.List(default=_LABELS, constant=True)
    value_label = param.String(default=DEVIATION_LABEL, constant=True)
    bar_on = param.Dict(default=_bar_alphas(True), constant=True)
    bar_off = param.Dict(default=_bar_alphas(False), constant=True)

    _esm = read_js("replay_player.js")


class ReplayPanel(pn.viewable.Viewer):
    """Player, speed and the agents' plane; the graph's nodes coloured while it plays."""

    state = param.ClassSelector(class_=ExplorerState)
    speed = param.Selector(default=1.0, objects=list(SPEEDS.values()),
                           doc="replay speed (1×: the whole horizon in REPLAY_SECONDS)")

    def __init__(self, state: ExplorerState, figs: TimeFigures, editor=None, **params):
        super().__init__(state=state, **params)
        self.figs = figs
        self.editor = editor  # a NetworkEditor whose nodes show the deviation (or None)
        self.player = ReplayPlayer(width=420, height=80, css_classes=["agents-player"])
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
        # the replayed path, sent once per result: the page plays it without the server
        self.path_source = ColumnDataSource({"px": [], "py": [], "dev": []}, name="replay_path")
        self.times_source = ColumnDataSource({"t": []}, name="replay_times")
        # carries run_info (what the plotted data belongs to) and the path into the document
        figs.agents.renderers[0].tags = [figs.run_info, self.path_source, self.times_source]
        self._paths = None  # the result whose sample path is replayed
        self._deviation = np.zeros((0, 0))  # agent_deviation of it
        state.param.watch(self._on_result, ["result"])
        if editor is not None:
            editor.param.watch(self._on_nodes, ["highlight", "weights"])
            self._on_nodes()
        if state.result is not None:
            self._on_result()

    def __panel__(self):
        return pn.Card(explain("agents"), pn.Row(self.player, self.speed_widget),
                       self.graph_note, self.agents_pane, title="Watch the agents converge",
                       sizing_mode="stretch_width", css_classes=["agents-card"])

    @callback
    def _on_speed(self, *events) -> None:
        self.player.seconds = REPLAY_SECONDS / self.speed

    @callback
    def _on_nodes(self, *events) -> None:
        fill = self.editor.view.normal_fill()
        self.player.param.update(normal_fill=fill, normal_label=[_label_color(c) for c in fill])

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
        times, path, sound = replay_columns(res)
        self.times_source.data = times
        self.path_source.data = path
        R = len(res.t)
        x = np.asarray(res.sample_x)
        player = self.player
        at_end = player.value >= player.end
        player.param.update(end=max(1, R - 1), sound=sound,
                            agents=int(x.shape[2]) if x.ndim == 4 else 0)
        if at_end or player.value > player.end:
            player.value = player.end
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
