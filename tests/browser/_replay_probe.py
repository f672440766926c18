"""Probes of the in-page replay (app/components/js/replay_player.js), shared by
tests/browser/test_replay_in_page_browser.py and benchmarks/replay_bench.py: the page's own
clock of one replay (``window.replayStats``) and the websocket frames the page sends; the
NumPy reference of the agents' deviation and its colour (tests/browser/test_graph_replay_browser.py
too)."""

from __future__ import annotations

import time

import numpy as np

from app.components.editor.editor_overlays import DEVIATION_PALETTE


# The reference the replay's colours are checked against (plain NumPy, the page's palette).
def deviation(result) -> np.ndarray:
    """(R, N) |x_i − mean_j x_j| / its largest value on path 0, in plain NumPy."""
    x = np.asarray(result.sample_x[0], dtype=float)
    assert np.all(np.isfinite(x))
    d = np.sqrt(((x - x.mean(axis=1)[:, None, :]) ** 2).sum(axis=2))
    return d / d.max()


def colour(v: float) -> str:
    n = len(DEVIATION_PALETTE)
    return DEVIATION_PALETTE[min(n - 1, int(v * n))]


#: What the player recorded of its last replay: performance.now() at Play (`started`) and at
#: the end (`ended`), the record it started `from`, `frames` drawn, `seconds` per whole replay.
JS_STATS = "() => window.replayStats ? Object.assign({}, window.replayStats) : null"

#: Click a player button and read, in the same task (before any answer of the server can be
#: applied), the record the page rests on and what it drew there.
JS_CLICK_AND_READ = """(button) => {
  button.click();
  const doc = Bokeh.documents[0];
  const read = (name) => {
    const d = doc.get_model_by_name(name).data, out = {};
    for (const k of (d instanceof Map ? Array.from(d.keys()) : Object.keys(d))) {
      const v = d instanceof Map ? d.get(k) : d[k];
      out[k] = Array.from(v, (e) => (typeof e === 'number' && !Number.isFinite(e)) ? null
                                    : (e && e.length !== undefined && typeof e !== 'string')
                                      ? Array.from(e) : e);
    }
    return out;
  };
  const cursors = Array.from(doc.all_models).filter((m) => m.name === 'time_cursor')
    .map((m) => [m.location, m.visible]);
  const scrub = button.getRootNode().querySelector('input.rp-scrub');
  return {record: Number(scrub.value), nodes: read('network_nodes'),
          points: read('agent_points'), cursors,
          label: doc.get_model_by_name('agents_time_label').text};
}"""


class SentFrames:
    """Every websocket frame the page sends (``framesent``), with time.monotonic() of its
    arrival here; attach before the page is opened."""

    def __init__(self, page):
        self.times: list[float] = []
        page.on("websocket", lambda ws: ws.on("framesent", lambda _p: self.times.append(
            time.monotonic())))

    def between(self, t0: float, t1: float) -> int:
        return sum(t0 <= t < t1 for t in self.times)


def play_to_the_end(page, timeout_s: float = 60.0, sent: SentFrames | None = None) -> dict:
    """Press first, then play, and wait for the page's replay to end; its replayStats plus
    `sent`, the websocket frames sent from the press of play to the end."""
    page.locator(".agents-player button.first").click()
    page.wait_for_timeout(300)
    return play_from_here(page, timeout_s, sent)


def play_from_here(page, timeout_s: float = 60.0, sent: SentFrames | None = None) -> dict:
    t0 = time.monotonic()
    page.locator(".agents-player button.play").click()
    deadline = t0 + timeout_s
    while True:
        stats = page.evaluate(JS_STATS)
        if stats and stats.get("ended"):
            break
        assert time.monotonic() < deadline, f"the replay did not end in {timeout_s} s: {stats}"
        page.wait_for_timeout(100)
    t1 = time.monotonic()
    stats["length_s"] = (stats["ended"] - stats["started"]) / 1000
    stats["frames_per_s"] = stats["frames"] / stats["length_s"]
    if sent is not None:
        stats["sent"] = sent.between(t0, t1)
    return stats
