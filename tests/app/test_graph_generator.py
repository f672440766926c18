"""The graph presets a lecturer picks (#20): the random graph is connected, or says it is not,
and the key line under a split graph stays short enough for the card."""

from __future__ import annotations

import re

import networkx as nx
import numpy as np

import engine
from app.components.editor.network_editor import NetworkEditor
from app.components.graph_panel import GraphPanel, connected_random_graph
from app.state.state import ExplorerState


def _components(W: np.ndarray) -> int:
    return nx.number_connected_components(nx.from_numpy_array(W))


def test_the_200_agent_random_graph_is_connected_and_says_which_seed():
    W, note = connected_random_graph(200)
    assert W.shape == (200, 200) and np.array_equal(W, W.T) and not np.any(np.diag(W))
    assert _components(W) == 1
    p, seed = re.search(r"p = ([0-9.e-]+)\), seed (\d+)", note).groups()
    assert "connected" in note and "None of" not in note
    # the note is the recipe: G(200, p = 1.5 ln(200)/200) at that seed is this graph
    exact = 1.5 * np.log(200) / 200
    assert abs(float(p) - exact) < 1e-3
    again = np.asarray(engine.graphs.random_graph(200, p=exact, seed=int(seed)))
    assert np.array_equal(W, again)


def test_a_random_graph_that_stays_split_says_so():
    # at mean degree 4, 200 agents: seeds 1 and 2 both leave isolated agents
    p = 4 / 199
    for seed in (1, 2):
        assert _components(np.asarray(engine.graphs.random_graph(200, p=p, seed=seed))) > 1
    W, note = connected_random_graph(200, seeds=range(1, 3), p=p)
    parts = _components(W)
    assert parts > 1
    assert f"has {parts} separate components" in note and "None of seeds 1–2" in note


def test_the_panel_shows_the_note_and_hides_it_for_another_graph():
    state = ExplorerState(engine.presets.paper_undirected(n_paths=8, T=1.0), autorun=False)
    panel = GraphPanel(state)
    panel.graph_select.value, panel.graph_n.value = "random", 200
    panel._on_graph_preset()
    assert panel.graph_note.visible and "connected" in panel.graph_note.object
    assert state.graph is not None and state.graph.n_agents == 200
    assert _components(np.asarray(state.scenario.adjacency)) == 1
    panel.graph_select.value, panel.graph_n.value = "ring", 8
    panel._on_graph_preset()
    assert not panel.graph_note.visible


def test_the_key_line_of_many_components_stays_short():
    # ten pieces: one of 190 agents and nine isolated ones
    W = np.zeros((199, 199))
    for k in range(189):
        W[k, k + 1] = W[k + 1, k] = 1.0
    editor = NetworkEditor(weights=W, directed=False)
    groups = [tuple(range(190)), *[(k,) for k in range(190, 199)]]
    editor.show_root_groups(groups)
    key = editor.view.overlays.root_key.object
    text = re.sub(r"<[^>]+>", "", key)
    assert "{0, 1, 2, 3, 4, …, 189} (190 agents)" in text
    assert "and 4 more" in text  # 10 groups, 6 named
    assert "{194}" in text and "{195}" not in text
    assert len(text) < 200
    assert editor.view.overlays.root_key.sizing_mode == "stretch_width"  # wraps inside the card
