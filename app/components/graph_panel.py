"""The communication graph: the network editor, graph presets, graph facts, protocol advice.

The editor's weights and positions go to the state (``state.set_graph``, ``state.positions``);
a new scenario (preset, link) redraws the editor when its graph differs. When the graph's kind
and the protocol do not match (an undirected graph judged by the directed protocol, or the
reverse), one button switches the protocol and says why.
"""

from __future__ import annotations

import math

import numpy as np
import panel as pn
import param
from scipy.sparse.csgraph import connected_components

import engine
from app.components.editor.network_editor import NetworkEditor, circular_positions
from app.components.widgets import alert, callback, html_pane, set_alert
from app.render import plots, views
from app.server.serving import LIMITS
from app.state.state import ExplorerState

__all__ = ["GraphPanel", "connected_random_graph"]

#: Seeds the "random" graph preset tries, in order, for a connected graph.
RANDOM_SEEDS = range(1, 31)


def connected_random_graph(n: int, seeds=RANDOM_SEEDS,
                           p: float | None = None) -> tuple[np.ndarray, str]:
    """An undirected Erdős–Rényi G(n, p) graph, the first of ``seeds`` that is connected, and
    a sentence saying which it is (or that none was connected, and how many parts this has).

    By default p = max(4/(n-1), 1.5 ln(n)/n): mean degree 4 for small n, and above the
    connectivity threshold ln(n)/n for large n (at mean degree 4 a 200-agent graph is almost
    never connected: about n·e⁻⁴ ≈ 4 agents are isolated on average).
    """
    if p is None:
        p = min(1.0, max(4.0 / max(n - 1, 1), 1.5 * math.log(max(n, 2)) / n))
    what = f"G(N = {n}, p = {p:.3g})"
    for seed in seeds:
        W = np.asarray(engine.graphs.random_graph(n, p=p, seed=seed), dtype=float)
        parts = connected_components(W, directed=False)[0]
        if parts == 1:
            return W, (f"Random graph {what}, seed {seed}: the first of seeds {seeds[0]}–"
                       f"{seeds[-1]} whose graph is connected.")
    return W, (f"None of seeds {seeds[0]}–{seeds[-1]} gave a connected random graph "
               f"{what}: this one (seed {seed}) has {parts} separate components (see the graph "
               "facts for what that means for agreement). Add links, or raise N.")


def protocol_advice(graph, protocol: str) -> tuple[str, str] | None:
    """``(protocol to offer, why)`` when the graph's kind and the protocol do not match."""
    if graph is None:
        return None
    if not graph.directed and protocol in ("unified", "remark"):
        return "undirected", (
            "This graph is undirected: the paper's undirected protocol (Σᵢ = 1, Theorems 3.1 "
            "and 3.2, with a guaranteed rate and the γ window) applies to it; the directed "
            "protocol is judged by Theorem 1 / 4.1, which need a directed spanning tree.")
    if graph.directed and protocol == "undirected":
        return "unified", (
            "This graph is directed: the undirected protocol's theorems (3.1, 3.2) need a "
            "symmetric graph; the unified protocol (Theorems 1 and 4.1) is made for directed "
            "graphs with a spanning tree.")
    return None


class GraphPanel(pn.viewable.Viewer):
    """The editor and everything about the graph."""

    state = param.ClassSelector(class_=ExplorerState)

    def __init__(self, state: ExplorerState, **params):
        super().__init__(state=state, **params)
        W = engine.graphs.to_dense(state.scenario.adjacency)
        P = state.positions if state.positions is not None and len(state.positions) == len(W) \
            else circular_positions(len(W))
        self.editor = NetworkEditor(weights=W, positions=P, directed=not np.allclose(W, W.T))
        self.graph_select = pn.widgets.Select(
            label="Graph preset", options=list(engine.presets.GRAPHS), width=190,
            css_classes=["graph-preset"])
        # no start/end: the browser would clamp a typed value silently; it is checked below
        self.graph_n = pn.widgets.IntInput(label="N agents", value=6, width=90,
                                           css_classes=["graph-n"])
        self.graph_apply = pn.widgets.Button(label="Use this graph", color="primary",
                                             width=130, align="end", css_classes=["graph-apply"])
        self.graph_apply.on_click(self._on_graph_preset)
        self.graph_facts = html_pane("", css_classes=["graph-facts-pane"],
                                     sizing_mode="stretch_width", margin=(0, 10))
        self.graph_error = alert("danger", "graph-error")
        self.graph_note = alert("info", "graph-note")
        self._noted = None  # the adjacency graph_note speaks of
        self._facts_A = None  # the A the graph facts were written for
        self.advice = alert("info", "protocol-advice")
        self.advice_button = pn.widgets.Button(label="", color="primary", visible=False,
                                               css_classes=["protocol-advice-button"],
                                               margin=(0, 10))
        self.advice_button.on_click(self._on_advice)
        self.agent_key = html_pane("", css_classes=["agent-key"], sizing_mode="stretch_width",
                                   margin=(0, 10))
        self.editor.param.watch(self._on_editor_weights, ["weights"])
        self.editor.param.watch(self._on_editor_positions, ["positions"])
        self._drawn = state.scenario.adjacency  # the adjacency the editor shows
        state.param.watch(self._on_scenario, ["scenario"])
        state.param.watch(self._on_graph, ["graph", "graph_error", "errors"])
        self._on_graph()

    def __panel__(self):
        return pn.Card(
            self.editor, pn.Row(self.graph_select, self.graph_n, self.graph_apply),
            self.graph_note, self.graph_facts, self.graph_error, self.advice, self.advice_button,
            title="Communication graph (edit it: add edge / delete modes)",
            sizing_mode="stretch_width", css_classes=["graph-card"], collapsible=False,
            styles={"flex": "1 1 500px"}, min_width=420)

    # ---------------------------------------------------------------- editor -> state
    @callback
    def _on_editor_weights(self, event) -> None:
        self.state.set_graph(np.array(event.new, dtype=float))

    @callback
    def _on_editor_positions(self, event) -> None:
        P = np.array(event.new, dtype=float)
        cur = self.state.positions
        if cur is None or np.shape(cur) != P.shape or not np.allclose(cur, P):
            self.state.positions = P

    @callback
    def _on_graph_preset(self, event=None) -> None:
        n, most = self.graph_n.value, LIMITS.max_agents
        if n is None or not 2 <= n <= most:
            set_alert(self.graph_error, f"N agents must be a whole number from 2 to {most} "
                                        f"(this server's limit, CONSENSUS_MAX_AGENTS); found "
                                        f"{n}.")
            return
        if self.graph_select.value == "random":
            W, note = connected_random_graph(int(n))
        else:
            W, note = np.asarray(engine.presets.GRAPHS[self.graph_select.value](int(n)),
                                 dtype=float), ""
        set_alert(self.graph_note, note)
        self._noted = W if note else None
        self.editor.set_graph(W, positions=circular_positions(len(W)),
                              directed=not np.allclose(W, W.T))

    @callback
    def _on_advice(self, event=None) -> None:
        advice = protocol_advice(self.state.graph, self.state.scenario.protocol)
        if advice is not None:
            self.state.set(protocol=advice[0])
            self.state.notice = f"Protocol set to '{advice[0]}'. {advice[1]}"

    # ---------------------------------------------------------------- state -> views
    @callback
    def _on_scenario(self, *events) -> None:
        self._advise()
        if self.state.scenario.A is not self._facts_A:  # what a split graph means depends on A
            self._draw_facts()
        adjacency = self.state.scenario.adjacency
        if adjacency is self._drawn:  # a slider move keeps the same (read-only) array
            return
        self._drawn = adjacency
        W = engine.graphs.to_dense(adjacency)
        if self._noted is not None and not (W.shape == self._noted.shape
                                            and np.array_equal(W, self._noted)):
            self._noted = None
            set_alert(self.graph_note, "")  # the note was about another graph
        if W.shape == self.editor.weights.shape and np.array_equal(W, self.editor.weights):
            return
        P = self.state.positions
        if P is None or len(P) != len(W):
            P = circular_positions(len(W))
        self.editor.set_graph(W, positions=P, directed=not np.allclose(W, W.T))

    @callback
    def _on_graph(self, *events) -> None:
        s = self.state
        g = s.graph
        self._draw_facts()
        msg = s.errors.get("adjacency", "")
        set_alert(self.graph_error,
                  s.graph_error or (f"The graph cannot be simulated: {msg}" if msg else ""))
        if g is not None:
            highlight = list(g.leader_set) if g.directed else []
            if list(self.editor.highlight) != highlight:
                self.editor.highlight = highlight
        # without a spanning tree, each root group (undirected: component) gets its halo
        split = g is not None and not g.has_spanning_tree
        self.editor.show_root_groups(g.condensation_roots if split else ())
        self._advise()
        self.agent_key.object = self._agent_key_html(g)

    def _draw_facts(self) -> None:
        s = self.state
        self._facts_A = s.scenario.A
        text = views.graph_html(s.graph, s.graph_error, A=s.scenario.A)
        if self.graph_facts.object != text:
            self.graph_facts.object = text

    def _advise(self) -> None:
        advice = protocol_advice(self.state.graph, self.state.scenario.protocol)
        set_alert(self.advice, advice[1] if advice else "")
        self.advice_button.param.update(
            visible=advice is not None,
            label=f"Use the {advice[0]} protocol" if advice else "")

    @staticmethod
    def _agent_key_html(g) -> str:
        if g is None:
            return ""
        chips = "".join(f'<span class="chip"><span class="dot" style="background:'
                        f'{plots.agent_color(i)}"></span>{i}</span>' for i in range(g.n_agents))
        return '<div class="agent-chips">agents: ' + chips + "</div>"
