"""NetworkEditor without a browser: taps are simulated the way Bokeh reports them."""

from __future__ import annotations

import numpy as np
import panel as pn
import pytest

from app.components.editor.graph_layout import SELECTED_COLOR
from app.components.editor.network_editor import (
    NetworkEditor,
    circular_positions,
    edge_geometry,
    edge_list,
)


def six_node_W() -> np.ndarray:
    """Directed: 0 → 1 → 2 → 0 (leaders), 2 ⇄ 3, 3 → 4 → 5."""
    W = np.zeros((6, 6))
    W[1, 0] = W[2, 1] = W[0, 2] = 1.0
    W[3, 2] = 2.0
    W[2, 3] = 1.0
    W[4, 3] = 1.0
    W[5, 4] = 0.5
    return W


@pytest.fixture
def editor() -> NetworkEditor:
    return NetworkEditor(weights=six_node_W(), highlight=[0, 1, 2])


def tap(ed: NetworkEditor, *nodes: int | None) -> None:
    """What a TapTool/PointDrawTool tap does to the node source's selection."""
    for k in nodes:
        ed.view.nodes.selected.indices = [] if k is None else [k]


def edges_in_source(ed: NetworkEditor) -> set[tuple[int, int]]:
    d = ed.view.edges.data
    return {(int(s), int(t)) for s, t in zip(d["source"], d["target"], strict=True)}


def test_construction_fills_sources(editor: NetworkEditor) -> None:
    nodes, edges = editor.view.nodes, editor.view.edges
    assert nodes.name == "network_nodes" and edges.name == "network_edges"
    assert len(nodes.data["x"]) == 6
    assert list(nodes.data["label"]) == [str(k) for k in range(6)]
    np.testing.assert_allclose(np.column_stack([nodes.data["x"], nodes.data["y"]]),
                               editor.positions)
    # one row per W[i, j] > 0, drawn j → i
    assert edges_in_source(editor) == {(0, 1), (1, 2), (2, 0), (2, 3), (3, 2), (3, 4), (4, 5)}
    assert len(editor.view.table.value) == 7
    assert set(editor.view.table.value.columns) == {"from", "to", "weight"}
    assert editor.positions.shape == (6, 2)
    leader, agent = nodes.data["fill_color"][0], nodes.data["fill_color"][5]
    assert leader != agent
    assert [it.label.value for it in editor.view.legend.items if it.visible] == [
        "agent", "leader set V_l"]


def test_arrow_points_from_sender_to_receiver(editor: NetworkEditor) -> None:
    d = editor.view.edges.data
    k = [i for i, (s, t) in enumerate(zip(d["source"], d["target"], strict=True))
         if (s, t) == (4, 5)][0]
    p4, p5 = editor.positions[4], editor.positions[5]
    start = np.array([d["x_start"][k], d["y_start"][k]])
    end = np.array([d["x_end"][k], d["y_end"][k]])
    np.testing.assert_allclose(start, p4)
    assert np.linalg.norm(end - p5) < np.linalg.norm(start - p5)  # head near the receiver
    assert np.dot(end - start, p5 - p4) > 0


def test_reciprocal_edges_are_drawn_apart(editor: NetworkEditor) -> None:
    d = editor.view.edges.data
    rows = {(int(s), int(t)): k for k, (s, t) in enumerate(zip(d["source"], d["target"],
                                                                strict=True))}
    a, b = rows[(2, 3)], rows[(3, 2)]
    assert d["offset"][a] > 0 and d["offset"][b] > 0
    mid_a = np.array([d["x0"][a] + d["x1"][a], d["y0"][a] + d["y1"][a]]) / 2
    mid_b = np.array([d["x0"][b] + d["x1"][b], d["y0"][b] + d["y1"][b]]) / 2
    assert np.linalg.norm(mid_a - mid_b) > 1e-3


def test_directed_taps_toggle_W_target_source(editor: NetworkEditor) -> None:
    editor.mode = "add edge"
    tap(editor, 4)
    assert editor._pending == 4
    assert "agent 4" in editor.message
    assert editor.weights[0, 4] == 0
    tap(editor, 0)
    assert editor.weights[0, 4] == 1.0 and editor.weights[4, 0] == 0.0
    assert editor.message == "edge 4 → 0 added"
    assert (4, 0) in edges_in_source(editor)
    assert editor.view.nodes.selected.indices == []
    tap(editor, 4, 0)  # same pair again: toggled off
    assert editor.weights[0, 4] == 0.0
    assert editor.message == "edge 4 → 0 removed"
    assert (4, 0) not in edges_in_source(editor)


def test_undirected_taps_toggle_both_entries() -> None:
    W = six_node_W()
    ed = NetworkEditor(weights=np.maximum(W, W.T), directed=False)
    ed.mode = "add edge"
    tap(ed, 1, 4)
    assert ed.weights[1, 4] == ed.weights[4, 1] == 1.0
    assert ed.message == "edge 1 ↔ 4 added"
    assert (1, 4) in edges_in_source(ed)
    tap(ed, 4, 1)
    assert ed.weights[1, 4] == ed.weights[4, 1] == 0.0
    np.testing.assert_array_equal(ed.weights, ed.weights.T)


def test_delete_mode_removes_only(editor: NetworkEditor) -> None:
    editor.mode = "delete"
    tap(editor, 3, 4)
    assert editor.weights[4, 3] == 0.0
    assert editor.message == "edge 3 → 4 removed"
    tap(editor, 4, 3)  # no such edge (W[3, 4] == 0): nothing is added
    assert editor.weights[3, 4] == 0.0
    assert "no edge 4 → 3" in editor.message


def test_tap_on_same_node_or_empty_space_cancels(editor: NetworkEditor) -> None:
    editor.mode = "add edge"
    before = editor.weights
    tap(editor, 2)
    editor.tap_node(2)  # Bokeh sends nothing when the selection does not change
    assert editor.message == "edge cancelled"
    tap(editor, 2, None)
    assert editor.message == "edge cancelled" and editor._pending is None
    assert editor.weights is before


def test_taps_in_move_mode_only_select(editor: NetworkEditor) -> None:
    before = editor.weights
    tap(editor, 3, 5)
    assert editor.weights is before
    assert editor.selected == 5


def test_selected_node_is_outlined(editor: NetworkEditor) -> None:
    tap(editor, 3)
    colors = editor.view.nodes.data["line_color"]
    assert colors[3] == SELECTED_COLOR and editor.view.nodes.data["line_width"][3] > 2
    x_before = list(editor.view.nodes.data["x"])
    tap(editor, 4)
    colors = editor.view.nodes.data["line_color"]
    assert colors[4] == SELECTED_COLOR and colors[3] != SELECTED_COLOR
    assert list(editor.view.nodes.data["x"]) == x_before  # outlining patches colours only


def test_add_node(editor: NetworkEditor) -> None:
    new = editor.add_node()
    assert new == 6
    assert editor.weights.shape == (7, 7) and editor.positions.shape == (7, 2)
    assert not editor.weights[6].any() and not editor.weights[:, 6].any()
    np.testing.assert_array_equal(editor.weights[:6, :6], six_node_W())
    others = editor.positions[:6]
    assert np.min(np.linalg.norm(others - editor.positions[6], axis=1)) > 0.3
    assert len(editor.view.nodes.data["x"]) == 7
    assert "agent 6 added" in editor.message


def test_delete_selected_node_reindexes(editor: NetworkEditor) -> None:
    positions = editor.positions.copy()
    tap(editor, 3)  # move mode: select agent 3
    editor.delete_node()
    assert editor.weights.shape == (5, 5) and editor.positions.shape == (5, 2)
    keep = [0, 1, 2, 4, 5]
    np.testing.assert_array_equal(editor.weights, six_node_W()[np.ix_(keep, keep)])
    np.testing.assert_array_equal(editor.positions, positions[keep])
    assert editor.highlight == [0, 1, 2]
    assert editor.selected is None
    assert len(editor.view.nodes.data["x"]) == 5 and len(editor.view.table.value) == 4
    # the old edge 4 → 5 is now 3 → 4
    assert editor.weights[4, 3] == 0.5


def test_delete_node_shifts_highlight(editor: NetworkEditor) -> None:
    editor.highlight = [2, 4]
    editor.delete_node(0)
    assert editor.highlight == [1, 3]


def test_delete_without_selection_says_so(editor: NetworkEditor) -> None:
    editor.delete_node()
    assert editor.weights.shape == (6, 6)
    assert "select an agent first" in editor.message


def test_pointdraw_backspace_deletion_is_a_node_deletion(editor: NetworkEditor) -> None:
    d = dict(editor.view.nodes.data)
    keep = [0, 1, 2, 3, 5]
    editor.view.nodes.data = {k: [v[i] for i in keep] for k, v in d.items()}
    assert editor.weights.shape == (5, 5)
    assert "agent 4 deleted" in editor.message


def test_table_edit_updates_W(editor: NetworkEditor) -> None:
    df = editor.view.table.value.copy()
    row = df.index[(df["from"] == 4) & (df["to"] == 5)][0]
    df.loc[row, "weight"] = 3.0
    editor.view.table.value = df
    assert editor.weights[5, 4] == 3.0
    assert "weight 3" in editor.message


def test_table_weight_zero_removes_edge(editor: NetworkEditor) -> None:
    df = editor.view.table.value.copy()
    df.loc[(df["from"] == 0) & (df["to"] == 1), "weight"] = 0.0
    editor.view.table.value = df
    assert editor.weights[1, 0] == 0.0
    assert editor.message == "edge 0 → 1 removed"
    assert len(editor.view.table.value) == 6


def test_table_negative_weight_rejected_and_reverted(editor: NetworkEditor) -> None:
    before = editor.weights
    df = editor.view.table.value.copy()
    df.loc[(df["from"] == 3) & (df["to"] == 4), "weight"] = -2.0
    editor.view.table.value = df
    assert editor.weights is before
    assert "rejected" in editor.message
    reverted = editor.view.table.value
    assert float(reverted.loc[(reverted["from"] == 3) & (reverted["to"] == 4), "weight"].iloc[0]) \
        == 1.0


def test_table_edit_undirected_is_symmetric() -> None:
    W = six_node_W()
    ed = NetworkEditor(weights=np.maximum(W, W.T), directed=False)
    df = ed.view.table.value.copy()
    df.loc[(df["from"] == 2) & (df["to"] == 3), "weight"] = 5.0
    ed.view.table.value = df
    assert ed.weights[2, 3] == ed.weights[3, 2] == 5.0


def test_weights_always_a_new_object(editor: NetworkEditor) -> None:
    seen = [editor.weights]
    events = []
    editor.param.watch(lambda e: events.append(e.new), "weights")
    editor.mode = "add edge"
    tap(editor, 5, 0)
    seen.append(editor.weights)
    editor.set_weight(0, 5, 2.0)
    seen.append(editor.weights)
    editor.add_node()
    seen.append(editor.weights)
    editor.delete_node(6)
    seen.append(editor.weights)
    editor.directed = False
    seen.append(editor.weights)
    assert len({id(w) for w in seen}) == len(seen)
    assert len(events) == 5
    assert seen[0][0, 5] == 0  # the first array was never modified in place


def test_arrows_only_when_directed(editor: NetworkEditor) -> None:
    assert editor.view.arrows.visible
    assert editor.view.arrows.source is editor.view.edges
    editor.directed = False
    assert not editor.view.arrows.visible
    assert "undirected" in editor.view.caption.object
    editor.directed = True
    assert editor.view.arrows.visible
    assert "receives from" in editor.view.caption.object


def test_switching_to_undirected_symmetrises(editor: NetworkEditor) -> None:
    editor.directed = False
    np.testing.assert_array_equal(editor.weights, np.maximum(six_node_W(), six_node_W().T))
    assert "symmetrised" in editor.message
    assert edges_in_source(editor) == {(0, 1), (1, 2), (0, 2), (2, 3), (3, 4), (4, 5)}


def test_external_weights_with_new_size_relayouts(editor: NetworkEditor) -> None:
    W = np.zeros((4, 4))
    W[1, 0] = W[2, 1] = W[3, 2] = 1.0
    editor.weights = W
    np.testing.assert_allclose(editor.positions, circular_positions(4))
    assert len(editor.view.nodes.data["x"]) == 4
    assert edges_in_source(editor) == {(0, 1), (1, 2), (2, 3)}


def test_external_weights_same_size_keeps_layout(editor: NetworkEditor) -> None:
    editor.relayout("spring")
    pos = editor.positions.copy()
    W = six_node_W()
    W[5, 0] = 1.0
    editor.weights = W
    np.testing.assert_array_equal(editor.positions, pos)
    assert (0, 5) in edges_in_source(editor)


def test_equal_weights_echoed_back_keep_a_pending_tap(editor: NetworkEditor) -> None:
    editor.mode = "add edge"
    tap(editor, 1)
    editor.weights = editor.weights.copy()  # e.g. a dashboard pushing its state back
    tap(editor, 5)
    assert editor.weights[5, 1] == 1.0


def test_set_graph(editor: NetworkEditor) -> None:
    A = np.ones((3, 3)) - np.eye(3)
    editor.set_graph(A)
    assert editor.directed is False  # inferred: A is symmetric
    assert editor.weights.shape == (3, 3) and editor.positions.shape == (3, 2)
    assert editor.highlight == []
    assert not editor.view.legend.visible
    P = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    W = np.zeros((3, 3))
    W[1, 0] = 1.0
    editor.set_graph(W, positions=P)
    assert editor.directed is True
    np.testing.assert_array_equal(editor.positions, P)
    editor.set_graph(W, directed=False, highlight=[1])
    assert editor.highlight == [1] and editor.view.legend.visible
    # the legend's items are the same two models, shown or hidden: no new model in the page
    assert [it.visible for it in editor.view.legend.items] == [True, True]
    assert [it.index for it in editor.view.legend.items] == [0, 1]
    assert editor.view.legend.items == list(editor.view.legend_items)
    assert editor.weights[0, 1] == editor.weights[1, 0] == 1.0
    with pytest.raises(ValueError, match="positions"):
        editor.set_graph(W, positions=np.zeros((2, 2)))


@pytest.mark.parametrize("bad", [np.ones((3, 3)), -np.ones((2, 2)) + np.eye(2), np.zeros((2, 3)),
                                 np.array([[0.0, np.nan], [1.0, 0.0]])])
def test_invalid_weights_are_refused(editor: NetworkEditor, bad: np.ndarray) -> None:
    with pytest.raises(ValueError):
        editor.weights = bad
    with pytest.raises(ValueError):
        editor.set_graph(bad)
    assert editor.weights.shape == (6, 6)


def test_drag_end_updates_positions_and_edges(editor: NetworkEditor) -> None:
    data = dict(editor.view.nodes.data)
    x = np.array(data["x"], dtype=float)
    x[5] += 0.4
    data["x"] = x
    editor.view.nodes.data = data  # what PointDrawTool sends at the end of a drag
    assert editor.positions[5, 0] == pytest.approx(x[5])
    assert editor.message == "agent 5 moved"
    d = editor.view.edges.data
    k = [i for i, t in enumerate(d["target"]) if t == 5][0]
    assert d["x1"][k] == pytest.approx(x[5])


def test_relayout_is_deterministic(editor: NetworkEditor) -> None:
    editor.relayout("spring")
    first = editor.positions.copy()
    editor.relayout("circular")
    np.testing.assert_allclose(editor.positions, circular_positions(6))
    editor.relayout("spring")
    np.testing.assert_allclose(editor.positions, first)


def test_mode_switches_the_active_tool(editor: NetworkEditor) -> None:
    tb = editor.figure.toolbar
    assert tb.active_multi is editor.view.point_draw and tb.active_tap is None
    editor.mode = "add edge"
    assert tb.active_tap is editor.view.tap and tb.active_multi is None
    assert not editor.view.point_draw.add


def test_pure_helpers() -> None:
    W = six_node_W()
    assert (0, 1) in edge_list(W, True) and (1, 0) not in edge_list(W, True)
    assert all(s < t for s, t in edge_list(W, False))
    geo = edge_geometry(np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([0]), np.array([1]),
                        np.array([0.0]), 0.1)
    assert geo["x_end"][0] == pytest.approx(0.9) and geo["x1"][0] == 1.0
    np.testing.assert_allclose(circular_positions(4)[0], [0.0, 1.0], atol=1e-12)


def test_renders_as_panel_layout(editor: NetworkEditor) -> None:
    root = pn.panel(editor).get_root()
    assert root is not None
    classes = {c for m in root.select({"type": object}) if hasattr(m, "css_classes")
               for c in (m.css_classes or [])}
    for cls in ("ne-mode", "ne-add-node", "ne-delete-node", "ne-relayout", "ne-directed",
                "ne-weights-table", "ne-message"):
        assert cls in classes
