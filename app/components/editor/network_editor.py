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

from typing import Any

import numpy as np
import panel as pn
import param

from app.components.editor.editor_view import EditorView
from app.components.editor.graph_layout import (
    LAYOUTS,
    MODES,
    Positions,
    WeightMatrix,
    _check_positions,
    _check_weights,
    _free_spot,
    circular_positions,
    edge_geometry,
    edge_list,
    spring_positions,
)

__all__ = ["NetworkEditor", "circular_positions", "edge_list", "edge_geometry"]

class NetworkEditor(pn.viewable.Viewer):
    """Draw and edit the weight matrix W of a (directed or undirected) agent network.

    Modes: "move" drags nodes; "add edge" taps source then target and toggles the edge;
    "delete" removes a clicked arrow, or the edge from a tapped source to a tapped target.
    "Delete node" removes the selected (last tapped) node.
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
        self._internal = False  # True while the editor sets its own params
        #: the Bokeh drawing (sources, figure, table): it reads this editor's params
        self.view = EditorView(self)
        self._apply_mode()
        self.view.refresh(refit=True)
        self.param.watch(self._on_graph_params, ["weights", "positions", "directed", "highlight"])
        self.param.watch(lambda _e: self._apply_mode(), ["mode"])

    def __panel__(self) -> pn.viewable.Viewable:
        return self.view.layout

    # ------------------------------------------------------------------ public API
    @property
    def figure(self):
        """The Bokeh figure the graph is drawn in (presenter mode restyles it)."""
        return self.view.figure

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
            self.view.refresh_table()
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
        spot = _free_spot(self.positions, self.view.box.data)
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

    def show_node_values(self, values: Any = None, label: str = "") -> None:
        """Fill node i by ``values[i]`` in [0, 1] (NaN: its normal look); ``None`` restores
        every node's normal look. ``label`` titles the colour bar. Values of another length
        than N (a result of an earlier graph) are not drawn."""
        self.view.show_node_values(values, label)

    def show_root_groups(self, groups: Any = ()) -> None:
        """Draw a halo in one colour per group (tuples of node indices) and the key line
        "root groups: {0, 1, 2}, {3}"; an empty ``groups`` removes both."""
        self.view.show_root_groups(groups)

    def highlight_edge(self, edge: tuple[int, int] | None) -> None:
        """Draw the arrow ``edge = (source, target)`` thick, orange and dashed until it is
        deleted or ``highlight_edge(None)``; an edge not (yet) in the graph is drawn once it
        is there."""
        self.view.highlight_edge(edge)

    @property
    def highlighted_edge(self) -> tuple[int, int] | None:
        """The edge drawn highlighted (None: none)."""
        return self.view.overlays.edge_mark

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
            self.view.select([index])
            return
        source, self._pending = self._pending, None
        self._set_selected(None)
        self.view.select([])
        if source == index:
            self._say("edge cancelled")
        elif self.mode == "delete":
            self.remove_edge(source, index)
        else:
            self.toggle_edge(source, index)

    # ------------------------------------------------------------------ changing the params
    def _commit(self, *, message: str | None = None, refit: bool = True,
                push_nodes: bool = True, **updates: Any) -> None:
        """Set params from inside the editor (new arrays), then redraw once."""
        for key in ("weights", "positions"):
            if key in updates:
                updates[key] = np.array(updates[key], dtype=float)
        n_before = len(self.view.nodes.data["x"])
        self._internal = True
        try:
            self.param.update(**updates)
        finally:
            self._internal = False
        if self.n_agents != n_before:  # indices shifted: forget any selection
            self._pending = None
            self._set_selected(None)
            self.view.select([])
        self.view.refresh(refit=refit, push_nodes=push_nodes)
        if message is not None:
            self._say(message)

    def _say(self, text: str) -> None:
        with param.edit_constant(self):
            self.message = text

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
        if "weights" in names and len(self.view.nodes.data["x"]) != len(W):
            refit = True
        if "weights" in names:
            self._pending = None
        self._commit(message=message, refit=refit, **fixes)

    def _on_node_selection(self, attr: str, old: list[int], new: list[int]) -> None:
        """Taps arrive here as changes of ``network_nodes.selected.indices``."""
        if self.view.syncing:
            return
        new = [int(k) for k in new if 0 <= int(k) < self.n_agents]
        if self.mode == "move" and not new:
            return  # the browser clears a move-mode selection itself (see _TAP_JS)
        try:
            self.tap_node(new[-1] if new else None)
        except Exception as exc:  # noqa: BLE001
            self._say(f"error: {exc}")

    def _on_edge_selection(self, attr: str, old: list[int], new: list[int]) -> None:
        """A click on an arrow in delete mode arrives as the selection of its edge's row."""
        if self.view.syncing or not new:
            return
        data = self.view.edges.data
        k = int(new[-1])
        self.view.clear_edge_selection()
        if self.mode != "delete" or not 0 <= k < len(data["source"]):
            return
        self._pending = None
        self._set_selected(None)
        self.view.select([])
        try:
            self.remove_edge(int(data["source"][k]), int(data["target"][k]))
        except Exception as exc:  # noqa: BLE001
            self._say(f"error: {exc}")

    def _on_nodes_data(self, attr: str, old: Any, new: Any) -> None:
        """A node drag (PointDrawTool) ended in the browser."""
        if self.view.syncing:
            return
        data = self.view.nodes.data
        index = [int(k) for k in data["index"]]
        n = self.n_agents
        if len(index) != n:  # PointDrawTool deletes selected points on Backspace
            missing = sorted(set(range(n)) - set(index))
            if len(index) == n - 1 and len(missing) == 1:
                self.delete_node(missing[0])
            else:
                self.view.refresh()
            return
        pos = np.column_stack([np.asarray(data["x"], dtype=float),
                               np.asarray(data["y"], dtype=float)])
        order = np.argsort(index)
        pos = pos[order]
        if not np.all(np.isfinite(pos)):
            self.view.refresh()
            return
        moved = np.flatnonzero(np.any(np.abs(pos - self.positions) > 1e-12, axis=1))
        if len(moved) == 0:
            return
        who = ", ".join(str(k) for k in moved)
        self._commit(positions=pos, refit=False, push_nodes=False,
                     message=f"agent{'s' if len(moved) > 1 else ''} {who} moved")

    def _on_table_value(self, event: param.parameterized.Event) -> None:
        """Weight edits in the table (frontend edits or a new ``value``)."""
        if self.view.syncing:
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
            self.view.refresh_table()
            return
        if not changes:
            self.view.refresh_table()
            return
        for s, t, w in changes:
            self.set_weight(s, t, w)

    # ------------------------------------------------------------------ mode and selection
    def _apply_mode(self) -> None:
        self.view.apply_mode(self.mode)
        self._pending = None
        self.view.select([])
        self._set_selected(None)
        hints = {"move": "move: drag agents; tap one to select it",
                 "add edge": "add edge: tap the sending agent, then the receiving one",
                 "delete": "delete: click an arrow, or tap the sending agent, then the "
                           "receiving one"}
        self._say(hints[self.mode])

    def _set_selected(self, index: int | None) -> None:
        """Set ``selected`` and redraw the old and new selected node's outline."""
        old = self.selected
        with param.edit_constant(self):
            self.selected = index
        if old != index:
            self.view.outline_rows([old, index])
