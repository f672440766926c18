"""The replay plays in the page (#20, item 2): at 1× a whole replay of the default scenario
(T = 10) lasts REPLAY_SECONDS = 15 s by the page's own clock (± 1 s), 4× a quarter of it, and
the page sends no websocket frame per drawn frame (at most a few for play and the end). At a
pause the page's own drawing of the record it rests on (read in the same task as the click,
before the server can answer) equals the Python reference: the nodes' deviation
(plain NumPy on result.sample_x), their palette colours, the agents' points and the time
cursors; the server then rests on the same record. A scrub's release does the same."""

from __future__ import annotations

import numpy as np
import pytest
from _replay_probe import JS_CLICK_AND_READ, SentFrames, colour, deviation, play_to_the_end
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
        assert shown["cursors"] and all(c == [t[r], True] for c in shown["cursors"])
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
