"""The replay plays in the page (#20, item 2): at 1× a whole replay of the default scenario
(T = 10) lasts REPLAY_SECONDS = 15 s by the page's own clock (± 1 s), 4× a quarter of it, and
the page sends no websocket frame per drawn frame (at most a few for play and the end). At a
pause the page's own drawing of the record it rests on (read in the same task as the click,
before the server can answer) equals the Python reference: the nodes' deviation
(plain NumPy on result.sample_x), their palette colours, the agents' points and the time
cursors; the server then rests on the same record. A scrub's release does the same.

What the frame rate relies on: a frame at the record the page already shows changes no
source (no repaint); a frame repaints the agents' overlay canvas only (the agents are drawn
there), not its axes and grids; every frame drawn is painted before the next is drawn (none
is replaced unseen); and a frame writes no renderer's position stylesheet with
the same text (Bokeh rewrites it on every paint: the page then recomputes its styles at the
paint's next CSS read; the page's PaintPatch, app/components/js/paint_patch.js, skips such a
write), while a resized figure's stylesheets still follow it."""

from __future__ import annotations

import numpy as np
import pytest
from _replay_probe import (
    JS_CLICK_AND_READ,
    JS_STATS,
    SentFrames,
    colour,
    deviation,
    play_to_the_end,
)
from test_dashboard import open_app

from app.components.replay_panel import REPLAY_SECONDS

pytestmark = pytest.mark.browser


def floats(values) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=float)


def test_a_replay_lasts_its_length_in_the_page_and_sends_no_frame_per_frame(page, app_server):
    sent = SentFrames(page)
    app = open_app(page, app_server)
    assert app.state.scenario.T == 10.0
    page.locator(".agents-card").scroll_into_view_if_needed()
    one = play_to_the_end(page, 60, sent)
    assert one["from"] == 0 and one["end"] == app.dash.replay.player.end
    assert one["length_s"] == pytest.approx(REPLAY_SECONDS, abs=1.0), one
    assert one["frames"] > 20 and one["sent"] <= 3, one  # the end's record: one message
    app.wait(lambda: app.dash.replay.player.value == app.dash.replay.player.end,
             "the server at the last record", 20)
    page.locator(".replay-speed button", has_text="4×").click()
    app.wait(lambda: app.dash.replay.speed == 4.0, "4× on the server", 10)
    four = play_to_the_end(page, 30, sent)
    assert four["length_s"] == pytest.approx(REPLAY_SECONDS / 4, abs=0.5), four
    assert four["sent"] <= 3, four
    assert app.errors() == []


def test_a_paused_frame_is_the_python_reference(page, app_server):
    app = open_app(page, app_server)
    res, player = app.state.result, app.dash.replay.player
    dev, x, t = deviation(res), np.asarray(res.sample_x[0], dtype=float), np.asarray(res.t)
    page.locator(".agents-card").scroll_into_view_if_needed()
    page.locator(".agents-player button.first").click()
    app.wait(lambda: player.value == 0, "the player at the start", 10)
    page.locator(".agents-player button.play").click()
    page.wait_for_timeout(3000)
    pause = page.locator(".agents-player button.pause").element_handle()
    shown = page.evaluate(JS_CLICK_AND_READ, pause)
    r = shown["record"]
    assert 0 < r < player.end

    def check(shown, r):
        got = floats(shown["nodes"]["value"])
        np.testing.assert_allclose(got, dev[r], rtol=1e-9, atol=1e-12)
        assert shown["nodes"]["fill_color"] == [colour(v) for v in dev[r]]
        np.testing.assert_array_equal(floats(shown["points"]["x"]), x[r, :, 0])
        np.testing.assert_array_equal(floats(shown["points"]["y"]), x[r, :, 1])
        assert shown["cursors"] and all(c == [t[r], True] for c in shown["cursors"]), (
            shown["cursors"], t[r])
        assert shown["label"] == f"t = {t[r]:.2f}"
    check(shown, r)
    app.wait(lambda: player.value == r and app.dash.figs.agents_time.text == f"t = {t[r]:.2f}",
             f"the server at the paused record {r}", 20)
    # a scrub's release: the page draws the record, the server rests on it
    scrub = page.locator(".agents-player input.rp-scrub")
    scrub.evaluate("(s) => { s.value = '120'; s.dispatchEvent(new Event('input')); }")
    shown = page.evaluate(JS_CLICK_AND_READ.replace("button.click();", ""),
                          scrub.element_handle())
    assert shown["record"] == 120
    check(shown, 120)
    scrub.evaluate("(s) => s.dispatchEvent(new Event('change'))")
    app.wait(lambda: player.value == 120, "the server at the scrubbed record", 20)
    # Python sets the record (a story, a test): the page shows it
    player.value = 200  # Panel sends it on the server's event loop
    app.wait(lambda: page.locator(".agents-player .pn-player-title").inner_text()
             == f"t = {t[200]:.2f} of {t[-1]:.2f}", "the page at record 200", 20)
    assert app.errors() == []


#: Counts, from now on, the change signals of the sources a frame draws and the document's
#: changes of the time cursors.
JS_COUNT_CHANGES = """() => {
  const doc = Bokeh.documents[0];
  const n = window.__changes = {};
  for (const name of ['agent_points', 'agent_trails', 'network_nodes']) {
    n[name] = 0;
    const src = doc.get_model_by_name(name);
    src.change.connect(() => { window.__changes[name] += 1; });
    src.properties.data.change.connect(() => { window.__changes[name] += 1; });
  }
  n.cursors = 0;
  for (const m of doc.all_models) {
    if (m.name === 'time_cursor') { m.change.connect(() => { window.__changes.cursors += 1; }); }
  }
  return true;
}"""
JS_READ_CHANGES = "() => Object.assign({}, window.__changes)"
JS_SCRUB_TO = "(s, v) => { s.value = String(v); s.dispatchEvent(new Event('input')); }"


def test_a_frame_at_the_shown_record_touches_no_source(page, app_server):
    app = open_app(page, app_server)
    res = app.state.result
    x = np.asarray(res.sample_x[0], dtype=float)
    page.locator(".agents-card").scroll_into_view_if_needed()
    scrub = page.locator(".agents-player input.rp-scrub")
    scrub.evaluate(JS_SCRUB_TO, 120)
    page.evaluate(JS_COUNT_CHANGES)
    scrub.evaluate(JS_SCRUB_TO, 120)  # the same record again: nothing to draw
    assert page.evaluate(JS_READ_CHANGES) == {"agent_points": 0, "agent_trails": 0,
                                              "network_nodes": 0, "cursors": 0}
    scrub.evaluate(JS_SCRUB_TO, 121)  # the next one: every part moves, drawn in place
    moved = page.evaluate(JS_READ_CHANGES)
    assert moved["agent_points"] >= 1 and moved["agent_trails"] >= 1 and moved["cursors"] >= 1
    assert moved["network_nodes"] >= 1
    points = page.evaluate("""() => { const d = Bokeh.documents[0]
      .get_model_by_name('agent_points').data; const c = (k) => d instanceof Map ? d.get(k) : d[k];
      return [Array.from(c('x')), Array.from(c('y'))]; }""")
    np.testing.assert_array_equal(points[0], x[121, :, 0])
    np.testing.assert_array_equal(points[1], x[121, :, 1])
    assert app.errors() == []


#: Watches the agents' figure's renderers' position stylesheets: the writes that left the
#: text as it was (`same`), the others (`changed`), and the texts.
JS_WATCH_STYLES = """() => {
  const fig = Bokeh.documents[0].get_model_by_name('agents_figure');
  const views = Array.from(Bokeh.index.find_one(fig).renderer_views.values())
    .filter((v) => v.position != null && v.position.el != null);
  const w = window.__styles = {same: 0, changed: 0, els: views.map((v) => v.position.el)};
  const text = (nodes) => Array.from(nodes, (n) => n.textContent).join('');
  const obs = new MutationObserver((records) => {
    for (const r of records) {
      const same = r.type === 'childList' && text(r.removedNodes) === text(r.addedNodes);
      window.__styles[same ? 'same' : 'changed'] += 1;
    }
  });
  for (const el of w.els) {
    obs.observe(el, {childList: true, characterData: true, subtree: true});
  }
  return w.els.length;
}"""
#: Counts the agents' figure's paints of its primary canvas (axes, grids) and its overlays.
JS_COUNT_LAYERS = """() => {
  const v = Bokeh.index.find_one(Bokeh.documents[0].get_model_by_name('agents_figure'));
  const n = window.__layers = {primary: 0, overlays: 0};
  for (const [layer, name] of [['primary', '_paint_primary'], ['overlays', '_paint_overlays']]) {
    const paint = v[name];
    v[name] = function (...a) { n[layer] += 1; return paint.apply(this, a); };
  }
  return true;
}"""
#: Counts the changes of the agents' points and, of them, those replaced by the next change
#: before the agents' figure painted them (`unpainted`: a frame drawn and never shown).
JS_COUNT_UNPAINTED = """() => {
  const doc = Bokeh.documents[0];
  const v = Bokeh.index.find_one(doc.get_model_by_name('agents_figure'));
  const w = window.__shown = {changes: 0, unpainted: 0, paints: 0, pending: false};
  const paint = v._paint_overlays;
  v._paint_overlays = function (...a) { w.paints += 1; w.pending = false;
                                        return paint.apply(this, a); };
  doc.get_model_by_name('agent_points').change.connect(() => {
    if (w.pending) { w.unpainted += 1; }
    w.changes += 1;
    w.pending = true;
  });
  return true;
}"""
JS_STYLES = """() => ({same: window.__styles.same, changed: window.__styles.changed,
                     texts: window.__styles.els.map((e) => e.textContent)})"""


def test_a_frame_repaints_the_overlay_only_and_rewrites_no_unchanged_stylesheet(page, app_server):
    app = open_app(page, app_server)
    page.locator(".agents-card").scroll_into_view_if_needed()
    player = app.dash.replay.player
    page.locator(".agents-player button.first").click()
    app.wait(lambda: player.value == 0, "the player at the start", 10)
    page.wait_for_timeout(500)
    assert page.evaluate(JS_WATCH_STYLES) > 0
    page.evaluate(JS_COUNT_LAYERS)
    page.evaluate(JS_COUNT_UNPAINTED)
    before = page.evaluate(JS_STYLES)
    page.locator(".agents-player button.play").click()
    page.wait_for_timeout(1500)
    page.locator(".agents-player button.pause").click()
    page.wait_for_timeout(300)
    during = page.evaluate(JS_STATS)
    assert during["frames"] > 5, during  # it painted while it played
    after = page.evaluate(JS_STYLES)
    assert after["same"] == 0, after
    # the moving agents are on the overlay canvas: the axes and grids were not repainted
    layers = page.evaluate("() => Object.assign({}, window.__layers)")
    assert layers["overlays"] > 5 and layers["primary"] == 0, layers
    # every frame drawn was painted before the next one was drawn (Bokeh's paint throttle
    # alone let every other frame be replaced unseen)
    shown = page.evaluate("() => Object.assign({}, window.__shown)")
    assert shown["changes"] > 5 and shown["unpainted"] == 0, shown
    # a narrower page: the renderers' stylesheets follow the figure's new size
    size = page.viewport_size
    page.set_viewport_size({"width": size["width"] - 300, "height": size["height"]})
    app.wait(lambda: page.evaluate(JS_STYLES)["changed"] > after["changed"],
             "the stylesheets after a resize", 20)
    page.wait_for_timeout(500)
    resized = page.evaluate(JS_STYLES)

    def widths(texts):
        return [float(t.split("width:")[1].split("px")[0]) for t in texts if "width:" in t]
    assert widths(resized["texts"]) and widths(before["texts"])
    assert max(widths(resized["texts"])) < max(widths(before["texts"])), (before, resized)
    assert resized["same"] == 0, resized
    page.set_viewport_size(size)
    assert app.errors() == []
