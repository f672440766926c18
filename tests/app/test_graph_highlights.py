"""The graph's highlights without a browser (#9): the replay colours the editor's nodes by each
agent's deviation from the agents' average (checked against plain NumPy on result.sample_x),
root groups of a graph without a spanning tree get one halo colour each (checked against a
networkx condensation), and a story's "delete this edge" step highlights that arrow."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from _graphs import nx_roots

import engine
from app.components.dashboard import create_app
from app.components.editor.editor_overlays import DEVIATION_PALETTE, EDGE_MARK_COLOR, ROOT_COLORS
from app.components.editor.graph_layout import AGENT_COLOR, EDGE_COLOR, LEADER_COLOR, SELECTED_COLOR
from app.components.editor.network_editor import NetworkEditor
from app.components.graph_panel import GraphPanel
from app.components.replay_panel import REPLAY_SECONDS, SPEEDS, agent_deviation
from app.render.plot_health import drawable_path
from app.state.state import ExplorerState
from engine.graphs import ring_graph


@pytest.fixture
def dash(small):
    d = create_app(small()).dashboard
    assert d.state.wait_idle(120)
    yield d
    d.state.close()


def expected_deviation(result) -> np.ndarray:
    """(R, N) |x_i − mean_j x_j| / its maximum over path 0, in plain NumPy."""
    x = np.asarray(result.sample_x[0], dtype=float)  # (R, N, n)
    assert np.all(np.isfinite(x)), "path 0 diverged: pick another seed for this test"
    d = np.sqrt(((x - x.mean(axis=1)[:, None, :]) ** 2).sum(axis=2))
    return d / d.max()


def palette_color(v: float) -> str:
    """LinearColorMapper(low=0, high=1) over DEVIATION_PALETTE, written out."""
    n = len(DEVIATION_PALETTE)
    return DEVIATION_PALETTE[n - 1 if v >= 1 else int(v * n)]


def nodes(dash, col):
    return list(dash.editor.view.nodes.data[col])


# ----------------------------------------------------------------------------- replay
def test_replay_colours_the_nodes_by_the_deviation_and_restores_them(dash):
    res, player = dash.state.result, dash.replay.player
    normal = nodes(dash, "fill_color")
    assert set(normal) <= {AGENT_COLOR, LEADER_COLOR}
    lead = set(dash.state.graph.leader_set)
    assert normal == [LEADER_COLOR if k in lead else AGENT_COLOR for k in range(6)]
    dev = expected_deviation(res)
    R = len(res.t)
    # the record where some agent is farthest (inside the replay) is drawn with the bar's end
    peak = int(np.argmax(dev[1:R - 1].max(axis=1))) + 1
    for r in (1, 7, R // 3, peak, R - 2):
        player.value = r
        got = np.array(nodes(dash, "value"), dtype=float)
        np.testing.assert_allclose(got, dev[r], rtol=1e-12, atol=1e-14)
        assert nodes(dash, "fill_color") == [palette_color(v) for v in dev[r]]
        view = dash.editor.view
        assert view.overlays.color_bar.scale_alpha == 1 and not view.legend.visible
        if r == peak:  # the farthest agent of the whole path: the bar's dark end
            assert max(nodes(dash, "value")) == pytest.approx(1.0, abs=1e-12)
            assert DEVIATION_PALETTE[-1] in nodes(dash, "fill_color")
    # a farther agent is never lighter: the palette darkens monotonically with the value
    order = np.argsort(dev[7])
    player.value = 7
    shade = [DEVIATION_PALETTE.index(nodes(dash, "fill_color")[k]) for k in order]
    assert shade == sorted(shade) and shade[0] < shade[-1]
    for r in (player.end, 0):  # at the end, back to the start: the normal look again
        player.value = r
        assert nodes(dash, "fill_color") == normal
        assert all(math.isnan(v) for v in nodes(dash, "value"))
        view = dash.editor.view
        assert view.overlays.color_bar.scale_alpha == 0 and view.legend.visible


def test_the_selection_outline_stays_while_the_replay_colours(dash):
    player, editor = dash.replay.player, dash.editor
    player.value = 10
    editor.tap_node(4)  # move mode: a tap selects
    assert editor.selected == 4
    for r in (10, 25):
        player.value = r
        assert nodes(dash, "line_color")[4] == SELECTED_COLOR
        assert nodes(dash, "line_width")[4] == 5.0
        assert nodes(dash, "fill_color")[4] == palette_color(
            expected_deviation(dash.state.result)[r, 4])
    editor.tap_node(None)
    player.value = 0
    assert SELECTED_COLOR not in nodes(dash, "line_color")


def test_speed_sets_the_replays_length_and_the_player_shows_t(dash):
    player = dash.replay.player
    assert dash.replay.speed == 1.0
    for label, speed in SPEEDS.items():
        dash.replay.speed_widget.value = speed
        assert player.seconds == pytest.approx(REPLAY_SECONDS / speed), label
    res = dash.state.result
    player.value = 37
    assert player.label == f"t = {res.t[37]:.2f} of {res.t[-1]:.2f}"
    assert dash.figs.agents_time.text == f"t = {res.t[37]:.2f}"


def test_the_page_gets_the_whole_path_to_play(dash):
    """The sources the page plays from hold, at every record, what the server draws there:
    the agents' points (agent_snapshot) and the nodes' deviation (plain NumPy)."""
    res, player, replay = dash.state.result, dash.replay.player, dash.replay
    x = np.asarray(res.sample_x[0], dtype=float)
    R, N = x.shape[0], x.shape[1]
    np.testing.assert_array_equal(replay.times_source.data["t"], res.t)
    px = np.asarray(replay.path_source.data["px"]).reshape(R, N)
    py = np.asarray(replay.path_source.data["py"]).reshape(R, N)
    dev = np.asarray(replay.path_source.data["dev"]).reshape(R, N)
    np.testing.assert_array_equal(px, x[:, :, 0])
    np.testing.assert_array_equal(py, x[:, :, 1])
    np.testing.assert_allclose(dev, expected_deviation(res), rtol=1e-12, atol=1e-14)
    assert (player.end, player.agents, player.sound) == (R - 1, N, R)
    normal = nodes(dash, "fill_color")
    assert player.normal_fill == normal and len(player.palette) == len(DEVIATION_PALETTE)


def test_a_result_of_another_size_is_not_drawn_on_the_graph():
    editor = NetworkEditor(weights=np.ones((3, 3)) - np.eye(3))
    before = list(editor.view.nodes.data["fill_color"])
    editor.show_node_values(np.array([0.1, 0.2, 0.3, 0.4]), "x")
    assert list(editor.view.nodes.data["fill_color"]) == before
    editor.show_node_values(np.array([0.0, np.nan, 1.0]), "x")
    assert list(editor.view.nodes.data["fill_color"]) == [DEVIATION_PALETTE[0], before[1],
                                                      DEVIATION_PALETTE[-1]]


# ----------------------------------------------------------------------------- root groups
def random_digraph(n: int, p: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    W = (rng.random((n, n)) < p).astype(float)
    np.fill_diagonal(W, 0.0)
    return W


GRAPHS = {
    "no_spanning_tree preset": engine.presets.directed_without_spanning_tree(),
    "two separate rings": np.kron(np.eye(2), ring_graph(4, directed=True)),
    "undirected, three pieces": np.kron(np.eye(3), ring_graph(3)),
    **{f"random {s}": random_digraph(9, 0.13, s) for s in range(6)},
}


@pytest.mark.parametrize("name", list(GRAPHS))
def test_root_groups_get_one_halo_colour_each(small, name):
    W = np.asarray(GRAPHS[name], dtype=float)
    state = ExplorerState(small(), autorun=False)
    panel = GraphPanel(state)
    editor = panel.editor
    editor.set_graph(W, directed=not np.allclose(W, W.T))
    roots = nx_roots(W)
    halo = list(editor.view.nodes.data["halo_color"])
    alpha = np.asarray(editor.view.nodes.data["halo_alpha"])
    if len(roots) == 1:  # a spanning tree: no halo, no key
        assert np.all(alpha == 0) and not editor.view.overlays.root_key.visible
        return
    in_root = set().union(*roots)
    assert {k for k in range(len(W)) if alpha[k] > 0} == in_root
    colours = [{halo[k] for k in g} for g in roots]
    assert all(len(c) == 1 for c in colours)  # one colour per group
    firsts = [c.pop() for c in colours]
    assert len(set(firsts)) == min(len(roots), len(ROOT_COLORS))
    key = editor.view.overlays.root_key.object
    assert editor.view.overlays.root_key.visible
    for g in roots:
        assert "{" + ", ".join(map(str, sorted(g))) + "}" in key
    assert ("root groups:" if not np.allclose(W, W.T) else "separate components:") in key


def test_the_halo_goes_when_the_spanning_tree_comes_back():
    state = ExplorerState(engine.presets.no_spanning_tree(n_paths=8, T=1.0), autorun=False)
    editor = GraphPanel(state).editor
    assert list(editor.view.nodes.data["root_group"]) == [0, 0, 0, 1, -1, -1]
    assert "root groups:</b>" in editor.view.overlays.root_key.object
    key = editor.view.overlays.root_key
    assert ">{0, 1, 2}<" in key.object and ">{3}<" in key.object
    editor.toggle_edge(0, 3)  # 0 → 3: agent 3 hears the root cycle again
    assert state.graph.has_spanning_tree
    assert set(editor.view.nodes.data["halo_alpha"]) == {0.0} and not key.visible
    editor.toggle_edge(0, 3)
    assert list(editor.view.nodes.data["root_group"]) == [0, 0, 0, 1, -1, -1]


# ----------------------------------------------------------------------------- edge mark
def marked(editor) -> list[tuple[int, int]]:
    d = editor.view.edges.data
    rows = [k for k, c in enumerate(d["line_color"]) if c == EDGE_MARK_COLOR]
    for k in rows:
        assert d["line_dash"][k] == "dashed" and d["line_width"][k] > 5
    for k in set(range(len(d["source"]))) - set(rows):
        assert d["line_color"][k] == EDGE_COLOR and d["line_dash"][k] == "solid"
    return [(int(d["source"][k]), int(d["target"][k])) for k in rows]


def test_a_delete_edge_step_highlights_its_arrow_until_it_is_deleted():
    d = create_app(engine.presets.paper_directed(n_paths=8, T=1.0)).dashboard
    try:
        assert d.state.wait_idle(120)
        editor = d.editor
        assert marked(editor) == []
        d.story.start("network_matters")
        d.story.goto(2)
        assert d.story.highlight_edge == (0, 3)
        assert marked(editor) == [(0, 3)]
        editor.remove_edge(0, 3)  # the user does the step
        assert d.story.done and marked(editor) == [] and editor.highlighted_edge is None
        editor.toggle_edge(0, 3)  # undone: the story asks again, the arrow is marked again
        assert marked(editor) == [(0, 3)]
        d.story.leave()
        assert marked(editor) == []
    finally:
        d.state.close()


def test_highlight_edge_waits_for_its_edge_and_ends_with_it():
    W = ring_graph(4, directed=True)
    editor = NetworkEditor(weights=W)
    editor.highlight_edge((0, 2))  # not an edge yet
    assert marked(editor) == []
    editor.toggle_edge(0, 2)
    assert marked(editor) == [(0, 2)]
    editor.toggle_edge(0, 2)  # deleted: done; adding it again draws it plainly
    editor.toggle_edge(0, 2)
    assert marked(editor) == [] and editor.highlighted_edge is None
    undirected = NetworkEditor(weights=ring_graph(4), directed=False)
    undirected.highlight_edge((1, 0))  # either end first on an undirected graph
    assert marked(undirected) == [(0, 1)]
    undirected.highlight_edge(None)
    assert marked(undirected) == []


def test_the_replay_sits_right_after_the_time_plots(dash):
    items = dash.main_items
    k = next(i for i, it in enumerate(items) if "results-panel" in (it.css_classes or []))
    assert items[k + 1] is dash.replay



def test_past_a_divergence_the_nodes_keep_their_normal_look(dash):
    """Every recorded path diverged, path 0 last (NaN from record 50, the others earlier):
    path 0 is replayed, its deviation is normalised over records 0-49 only and records from
    50 on keep the normal look."""
    res = dash.state.result
    x = np.array(res.sample_x, dtype=float)
    for p in range(x.shape[0]):
        x[p, 50 - 3 * p:] = np.nan
    broken = dataclasses.replace(res, sample_x=x,
                                 sample_diverged=np.ones(x.shape[0], dtype=bool))
    assert drawable_path(broken, 0) == 0
    dev = agent_deviation(broken, path=0)
    ref = np.sqrt(((x[0, :50] - x[0, :50].mean(axis=1)[:, None]) ** 2).sum(axis=2))
    np.testing.assert_allclose(dev[:50], ref / ref.max(), rtol=1e-12)
    assert np.all(np.isnan(dev[50:]))
    editor = dash.editor
    normal = list(editor.view.nodes.data["fill_color"])
    editor.show_node_values(dev[60], "x")
    assert list(editor.view.nodes.data["fill_color"]) == normal
    assert editor.view.overlays.color_bar.scale_alpha == 0  # nothing coloured: no bar either
    editor.show_node_values(dev[20], "x")
    assert list(editor.view.nodes.data["fill_color"]) == [palette_color(v) for v in dev[20]]
