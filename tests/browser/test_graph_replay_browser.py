"""The graph's highlights in headless Chromium (#9): the replay colours the network editor's
nodes by each agent's deviation from the agents' average (the browser's ``network_nodes``
equals plain NumPy on ``result.sample_x`` at the replayed record), the speed control and the
player's time; the root groups of the "no spanning tree" preset get their halos (compared with
a networkx condensation) and lose them with the edge 0 → 3; a story's delete-edge step draws
its arrow highlighted. Screenshots in test-artifacts/graph_replay_*.png."""

from __future__ import annotations

import numpy as np
import pytest
from _graphs import nx_roots
from _replay_probe import colour, deviation
from test_dashboard import ARTIFACTS, open_app

from app.components.editor.editor_overlays import EDGE_MARK_COLOR
from app.components.editor.graph_layout import AGENT_COLOR, LEADER_COLOR, SELECTED_COLOR

pytestmark = pytest.mark.browser

JS_DATA = """(name) => {
  const m = Bokeh.documents[0].get_model_by_name(name);
  if (!m) { return null; }
  const d = m.data, out = {};
  const keys = d instanceof Map ? Array.from(d.keys()) : Object.keys(d);
  for (const k of keys) {
    const v = d instanceof Map ? d.get(k) : d[k];
    out[k] = Array.from(v, (e) => (typeof e === 'number' && !Number.isFinite(e)) ? null : e);
  }
  return out;
}"""

JS_BAR_ALPHA = """() => Bokeh.documents[0].get_model_by_name('node_value_colorbar').scale_alpha"""

JS_SCROLL_TO = """(name) => {
  const doc = Bokeh.documents[0];
  Bokeh.index.find_one(doc.get_model_by_name(name)).el.scrollIntoView({block: 'center'});
}"""


def test_replay_colours_the_graph_and_root_groups_are_highlighted(page, app_server):
    ARTIFACTS.mkdir(exist_ok=True)
    app = open_app(page, app_server)
    nodes = lambda: page.evaluate(JS_DATA, "network_nodes")  # noqa: E731
    lead = set(app.state.graph.leader_set)
    normal = [LEADER_COLOR if k in lead else AGENT_COLOR for k in range(6)]
    assert nodes()["fill_color"] == normal
    res = app.state.result
    dev = deviation(res)

    # ---- the speed control sets the length of a whole replay on the server
    page.locator(".agents-card").scroll_into_view_if_needed()
    player = app.dash.replay.player
    page.locator(".replay-speed button", has_text="2×").click()
    app.wait(lambda: app.dash.replay.speed == 2.0, "speed 2× on the server", 10)
    assert player.seconds == pytest.approx(7.5)
    page.locator(".replay-speed button", has_text="1×").click()
    app.wait(lambda: app.dash.replay.speed == 1.0, "speed 1× on the server", 10)

    # ---- play, pause; the browser's nodes are the deviation at the replayed record
    page.locator(".agents-player button.first").click()
    app.wait(lambda: player.value == 0, "the player at the start", 10)
    page.locator(".agents-player button.play").click()
    seen = []
    app.wait(lambda: seen.append(nodes()["fill_color"]) or len(set(map(tuple, seen))) >= 3,
             "the node colours to change while it plays (in the page)", 20)
    page.locator(".agents-player button.pause").click()
    app.wait(lambda: 0 < player.value < player.end, "the paused record on the server", 20)
    r = int(player.value)

    def matches():
        d = nodes()
        got = np.array([np.nan if v is None else v for v in d["value"]], dtype=float)
        return np.allclose(got, dev[r], rtol=1e-9, atol=1e-12) and \
            d["fill_color"] == [colour(v) for v in dev[r]]
    app.wait(matches, f"the browser's node colours at record {r}", 20)
    assert page.evaluate(JS_BAR_ALPHA) == 1  # the colour bar says what the colour means
    title = page.locator(".agents-player .pn-player-title").inner_text()
    assert title == f"t = {res.t[r]:.2f} of {res.t[-1]:.2f}"
    # the editor's selection outline is drawn over the replay's colours
    app.tap_node(4)
    app.wait(lambda: app.dash.editor.selected == 4, "agent 4 selected", 10)
    app.wait(lambda: nodes()["line_color"][4] == SELECTED_COLOR, "the selection outline", 10)
    assert nodes()["fill_color"][4] == colour(dev[r][4])
    page.set_viewport_size({"width": 1600, "height": 2200})
    page.wait_for_timeout(400)
    page.screenshot(path=str(ARTIFACTS / "graph_replay_playing.png"), animations="disabled")
    page.set_viewport_size({"width": 1600, "height": 1000})
    page.evaluate(JS_SCROLL_TO, "network_figure")
    page.wait_for_timeout(300)
    page.locator(".graph-card").screenshot(path=str(ARTIFACTS / "graph_replay_nodes.png"),
                                           animations="disabled")

    # ---- 4× while it plays: the page keeps playing, faster, to the end, where the nodes
    # get their normal look again
    page.locator(".agents-card").scroll_into_view_if_needed()
    page.locator(".agents-player button.play").click()
    page.locator(".replay-speed button", has_text="4×").click()
    app.wait(lambda: app.dash.replay.speed == 4.0, "4× on the server", 10)
    app.wait(lambda: page.evaluate("() => window.replayStats.seconds") == 3.75,
             "the playing page at 4×", 10)
    app.wait(lambda: player.value == player.end, "the replay to reach its end", 60)
    app.wait(lambda: nodes()["fill_color"] == normal, "the normal node colours", 20)
    app.wait(lambda: page.evaluate(JS_BAR_ALPHA) == 0, "the colour bar hidden", 10)
    # ---- reset to the start: normal too
    page.locator(".agents-player button.previous").click()
    app.wait(lambda: nodes()["fill_color"] != normal, "a frame before the end coloured", 20)
    page.locator(".agents-player button.first").click()
    app.wait(lambda: nodes()["fill_color"] == normal, "the normal look at the start", 20)

    # ---- no spanning tree: one halo colour per root group, the key line
    page.locator(".preset-no_spanning_tree button").click()
    app.wait(lambda: "no directed spanning tree" in app.text(".graph-facts-pane"),
             "graph facts", 20)
    W = np.asarray(app.state.scenario.adjacency, dtype=float)
    roots = nx_roots(W)
    assert sorted(map(sorted, roots)) == [[0, 1, 2], [3]]

    def halos():
        d = nodes()
        on = {k for k, a in enumerate(d["halo_alpha"]) if a > 0}
        groups = [{d["halo_color"][k] for k in g} for g in roots]
        return on == set().union(*roots) and all(len(g) == 1 for g in groups) and \
            len(set.union(*groups)) == len(roots)
    app.wait(halos, "one halo colour per root group in the browser", 20)
    app.wait(lambda: "root groups: {0, 1, 2}, {3}" in app.text(".ne-root-groups"),
             "the root-group key line", 10)
    app.wait_idle()
    page.evaluate(JS_SCROLL_TO, "network_figure")
    page.mouse.move(1590, 990)  # no tooltip of the preset button in the picture
    page.wait_for_timeout(300)
    page.locator(".graph-card").screenshot(path=str(ARTIFACTS / "graph_replay_root_groups.png"),
                                           animations="disabled")

    # ---- the edge 0 → 3 restores the spanning tree: the halos go
    app.set_mode("add edge")
    app.tap_node(0)
    app.wait(lambda: app.dash.editor.selected == 0, "agent 0 selected", 10)
    app.tap_node(3)
    app.wait(lambda: set(nodes()["halo_alpha"]) == {0}, "no halo in the browser", 20)
    app.wait(lambda: not page.locator(".ne-root-groups").is_visible(), "no key line", 10)
    app.set_mode("move")
    assert app.errors() == []


def test_a_story_step_highlights_the_arrow_to_delete(page, app_server):
    app = open_app(page, app_server)
    edges = lambda: page.evaluate(JS_DATA, "network_edges")  # noqa: E731
    page.locator(".story-select select").select_option(label="The network matters")
    page.locator(".story-start button").click()
    for _ in range(2):
        app.wait(lambda: not page.locator(".story-next button").is_disabled(), "Next", 60)
        page.locator(".story-next button").click()
    app.wait(lambda: app.dash.story.highlight_edge == (0, 3), "the delete-edge step", 30)

    def marked():
        d = edges()
        return [(s, t) for s, t, c in zip(d["source"], d["target"], d["line_color"],
                                          strict=True) if c == EDGE_MARK_COLOR]
    app.wait(lambda: marked() == [(0, 3)], "the arrow 0 → 3 highlighted in the browser", 20)
    d = edges()
    k = [i for i, c in enumerate(d["line_color"]) if c == EDGE_MARK_COLOR][0]
    assert d["line_dash"][k] == "dashed" and d["line_width"][k] > max(
        w for i, w in enumerate(d["line_width"]) if i != k)
    page.evaluate(JS_SCROLL_TO, "network_figure")
    page.wait_for_timeout(300)
    page.locator(".graph-card").screenshot(path=str(ARTIFACTS / "graph_replay_story_edge.png"),
                                           animations="disabled")
    page.locator(".story-act button").click()  # "Do it for me" deletes the edge
    app.wait(lambda: marked() == [], "no highlighted arrow once it is deleted", 20)
    assert (0, 3) not in set(zip(edges()["source"], edges()["target"], strict=True))
    app.wait(lambda: page.locator(".story-act button").is_disabled(), "the step shown done", 10)
    page.locator(".story-leave button").click()
    app.wait(lambda: not app.dash.story.active, "the story left", 10)
    assert app.errors() == []
