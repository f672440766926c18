"""Interactive editor for the weight matrix ``W`` of the communication graph.

Convention (docs/ARCHITECTURE.md): ``W[i, j] > 0`` means agent i RECEIVES from agent j;
the edge is drawn as an arrow j → i, the direction information flows.

Nodes are a plain scatter with a ``PointDrawTool`` (a ``GraphRenderer`` cannot be dragged,
bokeh/bokeh#9399); edges are one ``segment`` glyph plus an ``Arrow``/``VeeHead`` annotation,
both fed by one source recomputed from the node positions (in Python after every change and
in the browser while a node is being dragged).

One ``NetworkEditor`` per browser session: its Bokeh models can live in one document only.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import networkx as nx
import numpy as np
import pandas as pd
import panel as pn
import param
from bokeh.models import (
    Arrow,
    ColumnDataSource,
    CustomJS,
    HoverTool,
    Legend,
    LegendItem,
    PointDrawTool,
    Range1d,
    TapTool,
    VeeHead,
)
from bokeh.plotting import figure

from .text import as_markdown

__all__ = ["NetworkEditor", "circular_positions", "edge_list", "edge_geometry"]

MODES = ("move", "add edge", "delete")
LAYOUTS = ("circular", "spring")

AGENT_COLOR = "#4c78a8"
LEADER_COLOR = "#e45756"
SELECTED_COLOR = "#f2a900"
EDGE_COLOR = "#8c8c8c"
NODE_SIZE = 26
LAYOUT_SEED = 7

DIRECTED_CAPTION = "arrow j → i: agent i receives from j  (W[i, j] > 0)"
UNDIRECTED_CAPTION = "undirected: every line is a two-way link, W = Wᵀ"


# --------------------------------------------------------------------------- validation
def _check_weights(W: Any) -> None:
    W = np.asarray(W)
    if W.ndim != 2 or W.shape[0] != W.shape[1]:
        raise ValueError(f"`weights` must be a square N×N matrix; found shape {W.shape}.")
    if not np.all(np.isfinite(W)):
        raise ValueError("All entries of `weights` must be finite.")
    if np.any(W < 0):
        raise ValueError("`weights` must be non-negative (W[i, j] ≥ 0).")
    if np.any(np.diag(W) != 0):
        raise ValueError("`weights` must have a zero diagonal (no self-loops).")


def _check_positions(P: Any) -> None:
    P = np.asarray(P)
    if P.ndim != 2 or P.shape[1] != 2:
        raise ValueError(f"`positions` must have shape (N, 2); found shape {P.shape}.")
    if not np.all(np.isfinite(P)):
        raise ValueError("All entries of `positions` must be finite.")


class WeightMatrix(param.Array):
    """An N×N, finite, non-negative array with a zero diagonal."""

    def _validate(self, val: Any) -> None:
        super()._validate(val)
        if val is not None:
            _check_weights(val)


class Positions(param.Array):
    """An N×2 array of finite node coordinates."""

    def _validate(self, val: Any) -> None:
        super()._validate(val)
        if val is not None:
            _check_positions(val)


# --------------------------------------------------------------------------- pure helpers
def circular_positions(n_agents: int) -> np.ndarray:
    """Agents on the unit circle, agent 0 at the top, clockwise."""
    angle = np.pi / 2 - 2 * np.pi * np.arange(n_agents) / max(n_agents, 1)
    return np.column_stack([np.cos(angle), np.sin(angle)]).astype(float)


def spring_positions(W: np.ndarray, seed: int = LAYOUT_SEED) -> np.ndarray:
    """networkx spring layout of the undirected skeleton of W (fixed seed)."""
    n = W.shape[0]
    if n <= 2:
        return circular_positions(n)
    G = nx.Graph()
    G.add_nodes_from(range(n))
    S = np.maximum(W, W.T)
    G.add_weighted_edges_from((i, j, S[i, j]) for i in range(n) for j in range(i + 1, n)
                              if S[i, j] > 0)
    pos = nx.spring_layout(G, seed=seed, weight=None)
    return np.array([pos[k] for k in range(n)], dtype=float)


def edge_list(W: np.ndarray, directed: bool) -> list[tuple[int, int]]:
    """Edges as (source, target) pairs: directed j → i for W[i, j] > 0; undirected i < j."""
    n = W.shape[0]
    if directed:
        return [(j, i) for j in range(n) for i in range(n) if W[i, j] > 0]
    S = np.maximum(W, W.T)
    return [(i, j) for i in range(n) for j in range(i + 1, n) if S[i, j] > 0]


def edge_geometry(positions: np.ndarray, sources: np.ndarray, targets: np.ndarray,
                  offsets: np.ndarray, gap: float) -> dict[str, np.ndarray]:
    """Segment ends and arrow ends (head ``gap`` short of the target centre).

    ``offsets`` shifts each edge sideways (to the left of its direction), which separates
    the two arrows of a reciprocal pair. The JavaScript drag callback mirrors this function.
    """
    a = positions[sources] if len(sources) else np.zeros((0, 2))
    b = positions[targets] if len(targets) else np.zeros((0, 2))
    d = b - a
    length = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)
    u = d / length[:, None]
    perp = np.column_stack([-u[:, 1], u[:, 0]]) * offsets[:, None]
    a = a + perp
    b = b + perp
    head = b - u * np.minimum(gap, 0.45 * length)[:, None]
    return {"x0": a[:, 0], "y0": a[:, 1], "x1": b[:, 0], "y1": b[:, 1],
            "x_start": a[:, 0], "y_start": a[:, 1], "x_end": head[:, 0], "y_end": head[:, 1]}


def _view_box(positions: np.ndarray) -> dict[str, list[float]]:
    """Padded bounding box of the nodes, plus the arrow gap and edge offset in data units."""
    if len(positions) == 0:
        lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    else:
        lo, hi = positions.min(axis=0), positions.max(axis=0)
    span = max(float(np.max(hi - lo)), 1.0)
    pad = 0.16 * span
    centre = (lo + hi) / 2
    half = np.maximum((hi - lo) / 2 + pad, 0.25 * span)
    return {"x0": [centre[0] - half[0]], "x1": [centre[0] + half[0]],
            "y0": [centre[1] - half[1]], "y1": [centre[1] + half[1]],
            "gap": [0.055 * 2 * float(half.max())], "offset": [0.05 * 2 * float(half.max())]}


def _free_spot(positions: np.ndarray, box: dict[str, list[float]]) -> np.ndarray:
    """A point inside the view box as far as possible from every node."""
    n = len(positions)
    if n == 0:
        return np.zeros(2)
    if n == 1:
        return positions[0] + np.array([0.8, 0.0])
    pad = 0.12 * (box["x1"][0] - box["x0"][0])
    xs = np.linspace(box["x0"][0] + pad, box["x1"][0] - pad, 17)
    ys = np.linspace(box["y0"][0] + pad, box["y1"][0] - pad, 17)
    cand = np.array([(x, y) for y in ys for x in xs])
    dist = np.min(np.linalg.norm(cand[:, None, :] - positions[None, :, :], axis=2), axis=1)
    centre = positions.mean(axis=0)
    score = dist - 1e-3 * np.linalg.norm(cand - centre, axis=1)  # ties: nearer the centre
    return cand[int(np.argmax(score))]


_FIT_VIEW_JS = """
const get = (d, k) => (d instanceof Map ? d.get(k) : d[k]);
const w = fig.inner_width, h = fig.inner_height;
if (!(w > 0 && h > 0)) { return; }
const d = box.data;
const x0 = get(d, 'x0')[0], x1 = get(d, 'x1')[0], y0 = get(d, 'y0')[0], y1 = get(d, 'y1')[0];
const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
let hx = (x1 - x0) / 2, hy = (y1 - y0) / 2;
if (hx / hy < w / h) { hx = hy * w / h; } else { hy = hx * h / w; }
xr.setv({start: cx - hx, end: cx + hx});
yr.setv({start: cy - hy, end: cy + hy});
"""

_DRAG_EDGES_JS = """
const get = (d, k) => (d instanceof Map ? d.get(k) : d[k]);
const nd = nodes.data, ed = edges.data;
const nx = get(nd, 'x'), ny = get(nd, 'y');
const S = get(ed, 'source'), T = get(ed, 'target'), off = get(ed, 'offset');
const c = {};
for (const k of ['x0', 'y0', 'x1', 'y1', 'x_start', 'y_start', 'x_end', 'y_end']) {
  c[k] = get(ed, k);
}
const gap = get(box.data, 'gap')[0];
for (let k = 0; k < S.length; k++) {
  const s = S[k], t = T[k];
  if (s >= nx.length || t >= nx.length) { continue; }
  const dx = nx[t] - nx[s], dy = ny[t] - ny[s];
  const L = Math.max(Math.hypot(dx, dy), 1e-12);
  const ux = dx / L, uy = dy / L;
  const px = -uy * off[k], py = ux * off[k];
  const ax = nx[s] + px, ay = ny[s] + py, bx = nx[t] + px, by = ny[t] + py;
  const g = Math.min(gap, 0.45 * L);
  c.x0[k] = ax; c.y0[k] = ay; c.x1[k] = bx; c.y1[k] = by;
  c.x_start[k] = ax; c.y_start[k] = ay; c.x_end[k] = bx - ux * g; c.y_end[k] = by - uy * g;
}
edges.change.emit();
"""

# Move mode: a tap's selection is handed to Python (which marks the node), then cleared, so
# that a later drag moves one node only (PointDrawTool drags every selected point).
_TAP_JS = """
if (pd.active && nodes.selected.indices.length) { nodes.selected.indices = []; }
"""

# Bokeh turns a second tap within 300 ms (anywhere) into a double tap, which TapTool and
# PointDrawTool ignore; do what a tap would have done, so quick source/target taps work.
_DOUBLETAP_JS = """
const get = (d, k) => (d instanceof Map ? d.get(k) : d[k]);
const nx = get(nodes.data, 'x'), ny = get(nodes.data, 'y');
const kx = fig.inner_width / (xr.end - xr.start), ky = fig.inner_height / (yr.end - yr.start);
let hit = null, best = radius;
for (let k = 0; k < nx.length; k++) {
  const d = Math.hypot((nx[k] - cb_obj.x) * kx, (ny[k] - cb_obj.y) * ky);
  if (d <= best) { best = d; hit = k; }
}
if (hit === null) {
  if (!pd.active) { nodes.selected.indices = []; }
} else {
  nodes.selected.indices = [hit];
  if (pd.active) { nodes.selected.indices = []; }
}
"""


# --------------------------------------------------------------------------- the widget
class NetworkEditor(pn.viewable.Viewer):
    """Draw and edit the weight matrix W of a (directed or undirected) agent network.

    Modes: "move" drags nodes; "add edge" taps source then target and toggles the edge;
    "delete" taps source then target and removes the edge. "Delete node" removes the
    selected (last tapped) node.
    """

    weights = WeightMatrix(default=np.zeros((0, 0)), doc="""
        N×N weight matrix; W[i, j] > 0: agent i receives from agent j. Every change is
        emitted as a new array object.""")
    positions = Positions(default=np.zeros((0, 2)), doc="N×2 node coordinates.")
    directed = param.Boolean(default=True, doc="""
        Directed graph (arrows j → i). Switching off symmetrises W (max of W and Wᵀ).""")
    highlight = param.List(default=[], item_type=(int, np.integer), doc="""
        Node indices drawn in the leader colour (legend entry "leader set V_l").""")
    mode = param.Selector(default="move", objects=list(MODES), doc="Interaction mode.")
    layout = param.Selector(default="circular", objects=list(LAYOUTS),
                            doc="Layout used by the Re-layout button.")
    new_edge_weight = param.Number(default=1.0, bounds=(0, None), inclusive_bounds=(False, True),
                                   doc="Weight given to an edge added by tapping.")
    selected = param.Integer(default=None, allow_None=True, constant=True,
                             doc="Currently selected node (output).")
    message = param.String(default="", constant=True, doc="Plain-language feedback (output).")

    def __init__(self, **params: Any) -> None:
        if "weights" in params:
            params["weights"] = np.array(params["weights"], dtype=float)
        n = np.shape(params.get("weights", np.zeros((0, 0))))[0]
        if "positions" in params:
            params["positions"] = np.array(params["positions"], dtype=float)
        if len(params.get("positions", np.zeros((0, 2)))) != n:
            params["positions"] = circular_positions(n)
        W = params.get("weights")
        if not params.get("directed", True) and W is not None and not np.array_equal(W, W.T):
            params["weights"] = np.maximum(W, W.T)
        super().__init__(**params)
        self._pending: int | None = None
        self._syncing = False  # True while Python writes Bokeh models
        self._internal = False  # True while the editor sets its own params
        self._legend_key: tuple | None = None
        self._build_plot()
        self._build_widgets()
        self._apply_mode()
        self._refresh(refit=True)
        self.param.watch(self._on_graph_params, ["weights", "positions", "directed", "highlight"])
        self.param.watch(lambda _e: self._apply_mode(), ["mode"])

    # ------------------------------------------------------------------ public API
    @property
    def n_agents(self) -> int:
        """Number of agents N."""
        return int(self.weights.shape[0])

    def set_graph(self, W: Any, positions: Any = None, directed: bool | None = None, *,
                  highlight: list[int] | None = None) -> None:
        """Replace the graph (e.g. from a preset).

        ``positions=None`` keeps the current layout when N is unchanged, else uses a circular
        one; ``directed=None`` infers it from W (directed iff W is not symmetric);
        ``highlight=None`` clears the highlighted (leader) set, which belonged to the old graph.
        """
        W = np.array(W, dtype=float)
        _check_weights(W)
        if directed is None:
            directed = not np.allclose(W, W.T)
        if not directed:
            W = np.maximum(W, W.T)
        if positions is None:
            same_size = len(self.positions) == len(W)
            P = self.positions.copy() if same_size else circular_positions(len(W))
        else:
            P = np.array(positions, dtype=float)
            _check_positions(P)
            if len(P) != len(W):
                raise ValueError(f"`positions` must have {len(W)} rows (one per agent); "
                                 f"found {len(P)}.")
        highlight = [int(k) for k in (highlight or []) if 0 <= k < len(W)]
        kind = "directed" if directed else "undirected"
        self._commit(weights=W, positions=P, directed=bool(directed), highlight=highlight,
                     message=f"graph set: {len(W)} agents, "
                             f"{len(edge_list(W, bool(directed)))} {kind} edges")

    def toggle_edge(self, source: int, target: int) -> None:
        """Add or remove edge source → target (W[target, source]; both ways if undirected)."""
        self._check_node(source)
        self._check_node(target)
        if source == target:
            self._say("no self-loops: pick two different agents")
            return
        W = self.weights.copy()
        arrow = "→" if self.directed else "↔"
        present = W[target, source] > 0 or (not self.directed and W[source, target] > 0)
        value = 0.0 if present else float(self.new_edge_weight)
        W[target, source] = value
        if not self.directed:
            W[source, target] = value
        verb = "removed" if present else "added"
        self._commit(weights=W, message=f"edge {source} {arrow} {target} {verb}",
                     refit=False)

    def remove_edge(self, source: int, target: int) -> None:
        """Remove edge source → target (both directions if undirected)."""
        self._check_node(source)
        self._check_node(target)
        arrow = "→" if self.directed else "↔"
        W = self.weights.copy()
        present = W[target, source] > 0 or (not self.directed and W[source, target] > 0)
        if not present:
            self._say(f"no edge {source} {arrow} {target} to delete")
            return
        W[target, source] = 0.0
        if not self.directed:
            W[source, target] = 0.0
        self._commit(weights=W, message=f"edge {source} {arrow} {target} removed", refit=False)

    def set_weight(self, source: int, target: int, weight: float) -> bool:
        """Set W[target, source] (and its mirror if undirected); 0 removes the edge.

        Returns False (and says why in ``message``) for a negative or non-finite weight.
        """
        self._check_node(source)
        self._check_node(target)
        arrow = "→" if self.directed else "↔"
        weight = float(weight)
        if not np.isfinite(weight) or weight < 0 or source == target:
            old = self.weights[target, source]
            self._say(f"weight {weight:g} rejected for edge {source} {arrow} {target}: weights "
                      f"must be ≥ 0 (kept {old:g})")
            self._refresh_table()
            return False
        W = self.weights.copy()
        W[target, source] = weight
        if not self.directed:
            W[source, target] = weight
        text = (f"edge {source} {arrow} {target} removed" if weight == 0
                else f"edge {source} {arrow} {target}: weight {weight:g}")
        self._commit(weights=W, message=text, refit=False)
        return True

    def add_node(self) -> int:
        """Add an unconnected agent at a free spot; returns its index."""
        n = self.n_agents
        W = np.zeros((n + 1, n + 1))
        W[:n, :n] = self.weights
        spot = _free_spot(self.positions, self._box.data)
        P = np.vstack([self.positions, spot[None, :]])
        self._commit(weights=W, positions=P, message=f"agent {n} added (no edges yet)",
                     refit=False)
        return n

    def delete_node(self, index: int | None = None) -> None:
        """Delete agent ``index`` (default: the selected one); later agents shift down by one."""
        if index is None:
            index = self.selected
        if index is None:
            self._say("select an agent first (tap it), then press Delete node")
            return
        self._check_node(index)
        keep = [k for k in range(self.n_agents) if k != index]
        W = self.weights[np.ix_(keep, keep)].copy()
        P = self.positions[keep].copy()
        highlight = [int(k - (k > index)) for k in self.highlight if k != index]
        self._commit(weights=W, positions=P, highlight=highlight, refit=False,
                     message=f"agent {index} deleted; agents above {index} renumbered")

    def relayout(self, layout: str | None = None) -> None:
        """Recompute positions: "circular" or "spring" (networkx, fixed seed)."""
        layout = layout or self.layout
        if layout not in LAYOUTS:
            raise ValueError(f"`layout` must be one of {LAYOUTS}; found {layout!r}.")
        P = (spring_positions(self.weights) if layout == "spring"
             else circular_positions(self.n_agents))
        self._commit(positions=P, message=f"{layout} layout applied")

    def tap_node(self, index: int | None) -> None:
        """What a tap on agent ``index`` (None: empty space) does in the current mode."""
        if index is not None:
            self._check_node(index)
        if self.mode == "move":
            self._set_selected(index)
            if index is not None:
                self._say(f"agent {index} selected (Delete node removes it)")
            return
        if index is None:
            if self._pending is not None:
                self._say("edge cancelled")
            self._pending = None
            self._set_selected(None)
            return
        if self._pending is None or self._pending >= self.n_agents:
            self._pending = index
            self._set_selected(index)
            role = "receives from it" if self.directed else "is the other end"
            verb = "delete" if self.mode == "delete" else "toggle"
            self._say(f"{verb} edge from agent {index}: now tap the agent that {role}")
            self._sync_selection([index])
            return
        source, self._pending = self._pending, None
        self._set_selected(None)
        self._sync_selection([])
        if source == index:
            self._say("edge cancelled")
        elif self.mode == "delete":
            self.remove_edge(source, index)
        else:
            self.toggle_edge(source, index)

    # ------------------------------------------------------------------ construction
    def _build_plot(self) -> None:
        self._box = ColumnDataSource(name="network_view_box", data=_view_box(self.positions))
        self._nodes = ColumnDataSource(name="network_nodes", data=self._node_data())
        self._edges = ColumnDataSource(name="network_edges", data=self._edge_data())
        b = self._box.data
        xr = Range1d(b["x0"][0], b["x1"][0])
        yr = Range1d(b["y0"][0], b["y1"][0])
        fig = figure(height=360, sizing_mode="stretch_width", x_range=xr, y_range=yr,
                     toolbar_location=None, min_border=8, name="network_figure")
        fig.axis.visible = False
        fig.grid.visible = False
        fig.outline_line_alpha = 0.25

        edge_r = fig.segment("x0", "y0", "x1", "y1", source=self._edges, line_color=EDGE_COLOR,
                             line_width="line_width", line_alpha=0.85, name="edge_renderer")
        self._arrows = Arrow(source=self._edges, x_start="x_start", y_start="y_start",
                             x_end="x_end", y_end="y_end", line_alpha=0.0,
                             end=VeeHead(size=12, fill_color=EDGE_COLOR, line_color=EDGE_COLOR),
                             name="network_arrows")
        fig.add_layout(self._arrows)
        node_r = fig.scatter("x", "y", source=self._nodes, size=NODE_SIZE,
                             fill_color="fill_color", line_color="line_color",
                             line_width="line_width",
                             selection_line_color=SELECTED_COLOR, selection_line_width=5,
                             name="node_renderer")
        node_r.nonselection_glyph = None
        label_r = fig.text("x", "y", text="label", source=self._nodes, text_color="white",
                           text_font_size="11px", text_font_style="bold", text_align="center",
                           text_baseline="middle")
        label_r.nonselection_glyph = None
        label_r.selection_glyph = None
        self._node_renderer = node_r

        self._point_draw = PointDrawTool(renderers=[node_r], add=False, drag=True)
        self._tap = TapTool(renderers=[node_r])
        hover_nodes = HoverTool(renderers=[node_r], tooltips=[
            ("agent", "@label"), ("receives from", "@receives_from"), ("sends to", "@sends_to")])
        hover_edges = HoverTool(renderers=[edge_r],
                                tooltips=[("edge", "@text"), ("weight", "@weight{0.[000]}")])
        fig.add_tools(self._point_draw, self._tap, hover_nodes, hover_edges)

        self._legend = Legend(items=[], location="top_left", label_text_font_size="11px",
                              glyph_height=14, glyph_width=14, padding=4, spacing=2,
                              background_fill_alpha=0.6, border_line_alpha=0.0)
        fig.add_layout(self._legend)

        fit = CustomJS(args={"fig": fig, "xr": xr, "yr": yr, "box": self._box}, code=_FIT_VIEW_JS)
        fig.js_on_change("inner_width", fit)
        fig.js_on_change("inner_height", fit)
        self._box.js_on_change("data", fit)
        drag = CustomJS(args={"nodes": self._nodes, "edges": self._edges, "box": self._box},
                        code=_DRAG_EDGES_JS)
        fig.js_on_event("pan", drag)
        fig.js_on_event("panend", drag)
        fig.js_on_event("tap", CustomJS(args={"nodes": self._nodes, "pd": self._point_draw},
                                        code=_TAP_JS))
        fig.js_on_event("doubletap", CustomJS(
            args={"nodes": self._nodes, "pd": self._point_draw, "fig": fig, "xr": xr, "yr": yr,
                  "radius": NODE_SIZE / 2 + 2}, code=_DOUBLETAP_JS))

        self._nodes.on_change("data", self._on_nodes_data)
        self._nodes.selected.on_change("indices", self._on_node_selection)
        self._figure = fig

    def _build_widgets(self) -> None:
        self._mode_widget = pn.widgets.RadioButtonGroup.from_param(
            self.param.mode, width=240, css_classes=["ne-mode"])
        self._directed_widget = pn.widgets.Checkbox.from_param(
            self.param.directed, label="directed", width=90, align="center",
            css_classes=["ne-directed"])
        self._add_button = pn.widgets.Button(label="Add node", width=95,
                                             css_classes=["ne-add-node"])
        self._delete_button = pn.widgets.Button(label="Delete node", width=105,
                                                css_classes=["ne-delete-node"])
        self._layout_widget = pn.widgets.Select.from_param(
            self.param.layout, label="", width=100, css_classes=["ne-layout"])
        self._relayout_button = pn.widgets.Button(label="Re-layout", width=95,
                                                  css_classes=["ne-relayout"])
        self._add_button.on_click(lambda _e: self._guard(self.add_node))
        self._delete_button.on_click(lambda _e: self._guard(self.delete_node))
        self._relayout_button.on_click(lambda _e: self._guard(self.relayout))
        self._table = pn.widgets.Tabulator(
            self._table_frame(), show_index=False, width=250, height=360, layout="fit_data_stretch",
            editors={"from": None, "to": None,
                     "weight": {"type": "number", "min": 0, "step": 0.1}},
            selectable=False, sortable=False, css_classes=["ne-weights-table"])
        self._table.param.watch(self._on_table_value, "value")
        self._plot_pane = pn.pane.Bokeh(self._figure, sizing_mode="stretch_width", height=360,
                                        css_classes=["ne-figure"])
        self._caption = pn.pane.Markdown(DIRECTED_CAPTION, css_classes=["ne-caption"],
                                         margin=(0, 10), styles={"font-size": "0.85em"})
        self._message_pane = pn.pane.Markdown(pn.bind(as_markdown, self.param.message),
                                              css_classes=["ne-message"], margin=(0, 10))
        self._layout = pn.Column(
            pn.FlexBox(self._mode_widget, self._directed_widget, self._add_button,
                       self._delete_button, self._layout_widget, self._relayout_button,
                       align_items="center"),
            pn.Row(self._plot_pane, self._table, sizing_mode="stretch_width"),
            self._caption,
            self._message_pane,
            sizing_mode="stretch_width",
            css_classes=["network-editor"],
        )

    def __panel__(self) -> pn.viewable.Viewable:
        return self._layout

    # ------------------------------------------------------------------ data for the models
    def _node_data(self) -> dict[str, Any]:
        n = self.n_agents
        lead = {int(k) for k in self.highlight}
        W = self.weights
        pos = self.positions if len(self.positions) == n else circular_positions(n)
        def names(ks: np.ndarray) -> str:
            return ", ".join(str(k) for k in ks) or "—"
        return {
            "x": pos[:, 0].copy(), "y": pos[:, 1].copy(),
            "index": np.arange(n),
            "label": [str(k) for k in range(n)],
            "fill_color": [LEADER_COLOR if k in lead else AGENT_COLOR for k in range(n)],
            "role": ["leader" if k in lead else "agent" for k in range(n)],
            "line_color": [self._outline(k)[0] for k in range(n)],
            "line_width": [self._outline(k)[1] for k in range(n)],
            "receives_from": [names(np.flatnonzero(W[k] > 0)) for k in range(n)],
            "sends_to": [names(np.flatnonzero(W[:, k] > 0)) for k in range(n)],
        }

    def _edge_data(self, box: dict[str, list[float]] | None = None) -> dict[str, Any]:
        box = box if box is not None else self._box.data
        W = self.weights
        pairs = edge_list(W, self.directed)
        src = np.array([p[0] for p in pairs], dtype=int)
        tgt = np.array([p[1] for p in pairs], dtype=int)
        if self.directed:
            recip = np.array([W[s, t] > 0 for s, t in pairs], dtype=bool)
        else:
            recip = np.zeros(len(pairs), dtype=bool)
        offsets = np.where(recip, box["offset"][0], 0.0).astype(float)
        weight = np.array([W[t, s] if self.directed else max(W[t, s], W[s, t])
                           for s, t in pairs], dtype=float)
        wmax = weight.max() if len(weight) else 1.0
        arrow = "→" if self.directed else "↔"
        geo = edge_geometry(self.positions, src, tgt, offsets, box["gap"][0])
        return {"source": src, "target": tgt, "weight": weight, "offset": offsets,
                "line_width": 1.5 + 2.0 * weight / wmax if len(weight) else weight,
                "text": [f"{s} {arrow} {t}" for s, t in pairs], **geo}

    def _table_frame(self) -> pd.DataFrame:
        pairs = edge_list(self.weights, self.directed)
        W = self.weights
        return pd.DataFrame({
            "from": pd.Series([s for s, _ in pairs], dtype=int),
            "to": pd.Series([t for _, t in pairs], dtype=int),
            "weight": pd.Series([float(W[t, s]) for s, t in pairs], dtype=float),
        })

    # ------------------------------------------------------------------ syncing
    def _refresh(self, *, refit: bool = True, push_nodes: bool = True) -> None:
        """Push the current params into the Bokeh models and the table."""
        with self._editing_models():
            if refit or self._outside_view():
                self._box.data = _view_box(self.positions)
            if push_nodes:
                self._nodes.data = self._node_data()
            self._edges.data = self._edge_data()
            self._arrows.visible = bool(self.directed)
            self._update_legend()
        self._caption.object = DIRECTED_CAPTION if self.directed else UNDIRECTED_CAPTION
        self._refresh_table()

    def _refresh_table(self) -> None:
        self._syncing = True
        try:
            self._table.value = self._table_frame()
        finally:
            self._syncing = False

    def _outside_view(self) -> bool:
        if len(self.positions) == 0:
            return False
        b = self._box.data
        x, y = self.positions[:, 0], self.positions[:, 1]
        return bool(np.any(x < b["x0"][0]) or np.any(x > b["x1"][0])
                    or np.any(y < b["y0"][0]) or np.any(y > b["y1"][0]))

    def _update_legend(self) -> None:
        n = self.n_agents
        lead = [int(k) for k in self.highlight if 0 <= k < n]
        follow = [k for k in range(n) if k not in set(lead)]
        key = (lead[:1], follow[:1])
        if key == self._legend_key:
            return
        self._legend_key = key
        items = []
        if lead:
            if follow:
                items.append(LegendItem(label="agent", renderers=[self._node_renderer],
                                        index=follow[0]))
            items.append(LegendItem(label="leader set V_l", renderers=[self._node_renderer],
                                    index=lead[0]))
        self._legend.items = items
        self._legend.visible = bool(items)

    @contextmanager
    def _editing_models(self) -> Iterator[None]:
        """Write Bokeh models safely from any Panel or Bokeh callback; mute our own watchers.

        Panel runs some callbacks (e.g. Tabulator edits) without the document lock;
        ``pn.io.unlocked`` holds the document and dispatches the changes itself.
        """
        was = self._syncing
        self._syncing = True
        try:
            with pn.io.unlocked():
                yield
        finally:
            self._syncing = was

    def _sync_selection(self, indices: list[int]) -> None:
        with self._editing_models():
            self._nodes.selected.indices = list(indices)

    def _apply_mode(self) -> None:
        tb = self._figure.toolbar
        with self._editing_models():
            if self.mode == "move":
                tb.active_tap = None
                tb.active_multi = self._point_draw
            else:
                tb.active_multi = None
                tb.active_tap = self._tap
        self._pending = None
        self._sync_selection([])
        self._set_selected(None)
        hints = {"move": "move: drag agents; tap one to select it",
                 "add edge": "add edge: tap the sending agent, then the receiving one",
                 "delete": "delete: tap the sending agent, then the receiving one"}
        self._say(hints[self.mode])

    def _commit(self, *, message: str | None = None, refit: bool = True,
                push_nodes: bool = True, **updates: Any) -> None:
        """Set params from inside the editor (new arrays), then redraw once."""
        for key in ("weights", "positions"):
            if key in updates:
                updates[key] = np.array(updates[key], dtype=float)
        n_before = len(self._nodes.data["x"])
        self._internal = True
        try:
            self.param.update(**updates)
        finally:
            self._internal = False
        if self.n_agents != n_before:  # indices shifted: forget any selection
            self._pending = None
            self._set_selected(None)
            self._sync_selection([])
        self._refresh(refit=refit, push_nodes=push_nodes)
        if message is not None:
            self._say(message)

    def _say(self, text: str) -> None:
        with param.edit_constant(self):
            self.message = text

    def _set_selected(self, index: int | None) -> None:
        """Set ``selected`` and outline that node (a patch: x, y stay untouched mid-drag)."""
        old = self.selected
        with param.edit_constant(self):
            self.selected = index
        nodes = getattr(self, "_nodes", None)
        if nodes is None or old == index:
            return
        n = len(nodes.data["x"])
        rows = [k for k in (old, index) if k is not None and 0 <= k < n]
        if rows:
            with self._editing_models():
                nodes.patch({"line_color": [(k, self._outline(k)[0]) for k in rows],
                             "line_width": [(k, self._outline(k)[1]) for k in rows]})

    def _outline(self, k: int) -> tuple[str, float]:
        if k == self.selected:
            return SELECTED_COLOR, 5.0
        return (LEADER_COLOR if k in {int(j) for j in self.highlight} else AGENT_COLOR), 2.0

    def _check_node(self, index: int) -> None:
        if not 0 <= int(index) < self.n_agents:
            raise IndexError(f"agent index must be in [0, {self.n_agents}); found {index}.")

    def _guard(self, fn: Any) -> None:
        try:
            fn()
        except Exception as exc:  # noqa: BLE001 - shown to the user instead of lost in a log
            self._say(f"error: {exc}")

    # ------------------------------------------------------------------ callbacks
    def _on_graph_params(self, *events: param.parameterized.Event) -> None:
        """External changes to weights/positions/directed/highlight."""
        if self._internal:
            return
        names = {e.name for e in events}
        if names == {"weights"} and all(
                np.shape(e.old) == np.shape(e.new) and np.array_equal(e.old, e.new)
                for e in events):
            return  # an equal array echoed back (e.g. by a dashboard): nothing to redraw
        message = None
        fixes: dict[str, Any] = {}
        W = self.weights
        if "directed" in names:
            if not self.directed and not np.array_equal(W, W.T):
                W = np.maximum(W, W.T)
                fixes["weights"] = W
                message = ("switched to undirected: W symmetrised (W ← max(W, Wᵀ)); "
                           f"{len(edge_list(W, True)) - len(edge_list(self.weights, True))} "
                           "reverse edges added")
            elif not self.directed:
                message = "switched to undirected: W is already symmetric"
            else:
                message = "switched to directed: arrow j → i means agent i receives from j"
        elif "weights" in names and not self.directed and not np.array_equal(W, W.T):
            W = np.maximum(W, W.T)
            fixes["weights"] = W
            message = "undirected mode: the new W was symmetrised (max of W and Wᵀ)"
        refit = bool(names & {"positions"})
        if len(self.positions) != len(W):
            fixes["positions"] = circular_positions(len(W))
            refit = True
        if "weights" in names and len(self._nodes.data["x"]) != len(W):
            refit = True
        if "weights" in names:
            self._pending = None
        self._commit(message=message, refit=refit, **fixes)

    def _on_node_selection(self, attr: str, old: list[int], new: list[int]) -> None:
        """Taps arrive here as changes of ``network_nodes.selected.indices``."""
        if self._syncing:
            return
        new = [int(k) for k in new if 0 <= int(k) < self.n_agents]
        if self.mode == "move" and not new:
            return  # the browser clears a move-mode selection itself (see _TAP_JS)
        try:
            self.tap_node(new[-1] if new else None)
        except Exception as exc:  # noqa: BLE001
            self._say(f"error: {exc}")

    def _on_nodes_data(self, attr: str, old: Any, new: Any) -> None:
        """A node drag (PointDrawTool) ended in the browser."""
        if self._syncing:
            return
        data = self._nodes.data
        index = [int(k) for k in data["index"]]
        n = self.n_agents
        if len(index) != n:  # PointDrawTool deletes selected points on Backspace
            missing = sorted(set(range(n)) - set(index))
            if len(index) == n - 1 and len(missing) == 1:
                self.delete_node(missing[0])
            else:
                self._refresh()
            return
        pos = np.column_stack([np.asarray(data["x"], dtype=float),
                               np.asarray(data["y"], dtype=float)])
        order = np.argsort(index)
        pos = pos[order]
        if not np.all(np.isfinite(pos)):
            self._refresh()
            return
        moved = np.flatnonzero(np.any(np.abs(pos - self.positions) > 1e-12, axis=1))
        if len(moved) == 0:
            return
        who = ", ".join(str(k) for k in moved)
        self._commit(positions=pos, refit=False, push_nodes=False,
                     message=f"agent{'s' if len(moved) > 1 else ''} {who} moved")

    def _on_table_value(self, event: param.parameterized.Event) -> None:
        """Weight edits in the table (frontend edits or a new ``value``)."""
        if self._syncing:
            return
        df = event.new
        try:
            changes = []
            for s, t, w in zip(df["from"], df["to"], df["weight"], strict=True):
                s, t = int(s), int(t)
                if not (0 <= s < self.n_agents and 0 <= t < self.n_agents):
                    continue
                w = float(w) if w is not None else float("nan")
                if w != self.weights[t, s]:
                    changes.append((s, t, w))
        except Exception as exc:  # noqa: BLE001
            self._say(f"table edit ignored: {exc}")
            self._refresh_table()
            return
        if not changes:
            self._refresh_table()
            return
        for s, t, w in changes:
            self.set_weight(s, t, w)
