"""The network editor's pure parts: its conventions, validation, layouts, edge geometry and
the browser-side snippets that keep the drawing in step while a node is dragged."""

from __future__ import annotations

from typing import Any

import networkx as nx
import numpy as np
import param

import engine
from app.components.js import read_js

__all__ = ["circular_positions", "edge_geometry", "edge_list", "spring_positions"]

MODES = ("move", "add edge", "delete")
LAYOUTS = ("circular", "spring")

AGENT_COLOR = "#4c78a8"
LEADER_COLOR = "#e45756"
SELECTED_COLOR = "#f2a900"
EDGE_COLOR = "#8c8c8c"
NODE_SIZE = 26
#: How far (screen pixels) from an arrow a click in delete mode still hits it.
EDGE_HIT_PX = 8
LAYOUT_SEED = 7

DIRECTED_CAPTION = "arrow j → i: agent i receives from j  (W[i, j] > 0)"
UNDIRECTED_CAPTION = "undirected: every line is a two-way link, W = Wᵀ"


# --------------------------------------------------------------------------- validation
def _check_weights(W: Any) -> None:
    if np.shape(W) != (0, 0):  # the editor's default, before it is given a graph
        engine.validate_weights(W, "weights")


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


_FIT_VIEW_JS = read_js("editor_fit_view.js")

_DRAG_EDGES_JS = read_js("editor_drag_edges.js")

# Move mode: Bokeh turns a button held 300 ms before moving into a "press" and sends no pan
# after it, so PointDrawTool would not move the node. From a press on a node, follow the
# pointer here (the edges as while dragging) and hand the new data to Python on release.
_PRESS_DRAG_JS = read_js("editor_press_drag.js").replace("\n/* editor_drag_edges.js */\n",
                                                        _DRAG_EDGES_JS)

# Move mode: a tap's selection is handed to Python (which marks the node), then cleared, so
# that a later drag moves one node only (PointDrawTool drags every selected point).
_TAP_JS = read_js("editor_tap.js")

# Delete mode (the edges' tags hold "delete"): a tap off every agent but within EDGE_HIT_PX of
# an arrow selects that arrow's row of the edges, which Python removes. Bokeh's own segment
# hit test allows 2 px; the arrow runs from the sender to its head, short of the receiver.
_EDGE_TAP_JS = read_js("editor_edge_tap.js")

# Bokeh turns a second tap within 300 ms (anywhere) into a double tap, which TapTool and
# PointDrawTool ignore; do what a tap would have done, so quick source/target taps work.
_DOUBLETAP_JS = read_js("editor_doubletap.js")


# --------------------------------------------------------------------------- the widget
