"""The latency probes of _latency.py (used by benchmarks/app_latency.py) against the trivial
app: they see every repaint, measure it in the browser's clock, and attribute each plotted
value to the thumb position it came from. No timing targets: the machine is shared."""

from __future__ import annotations

import math

import pytest
from _latency import (
    TRIVIAL_COLUMN,
    TRIVIAL_HANDLE,
    TRIVIAL_SOURCE,
    drag,
    near,
    open_probe,
    serve_trivial,
    step_latencies,
    summarize,
)

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def trivial_url():
    with serve_trivial() as url:
        yield url


def _open(page, url):
    return open_probe(page, url, TRIVIAL_HANDLE, TRIVIAL_SOURCE, TRIVIAL_SOURCE,
                      TRIVIAL_COLUMN, timeout_ms=60_000, quiet_ms=300)


def test_each_key_press_is_timed_to_the_repaint_of_its_value(page, trivial_url):
    handle = _open(page, trivial_url)
    samples = step_latencies(page, handle, TRIVIAL_SOURCE, n=5, settle_ms=100)
    assert len(samples) == 5
    for s in samples:
        assert math.isfinite(s["paint_ms"]) and s["paint_ms"] > 0
        assert 0 < s["change_ms"] <= s["paint_ms"]
    # every press is one step of 0.1 from 0: the values the plot was waited for
    assert [round(s["value"], 6) for s in samples] == [0.1, 0.2, 0.3, 0.4, 0.5]
    stats = summarize([s["paint_ms"] for s in samples])
    assert stats["n"] == 5 and stats["min"] <= stats["median"] <= stats["max"]


def test_the_last_step_turns_back_at_the_end_of_the_range(page, trivial_url):
    handle = _open(page, trivial_url)
    handle.press("End")
    page.wait_for_function("() => Math.abs(__lat.plotted() - 10) < 1e-9", timeout=10_000)
    samples = step_latencies(page, handle, TRIVIAL_SOURCE, n=2, settle_ms=100)
    assert [round(s["value"], 6) for s in samples] == [9.9, 9.8]


def test_a_drag_plots_several_values_each_one_the_thumb_passed(page, trivial_url):
    handle = _open(page, trivial_url)
    res = drag(page, handle, TRIVIAL_SOURCE, seconds=2.0, release_timeout_ms=15_000)
    # a count, not a rate: the per-second target is the benchmark's (CI plotted 5 in 2.3 s)
    assert res["distinct"] >= 2, res
    assert res["thumb_distinct"] >= res["distinct"]
    assert all(any(near(p, t) for t in res["thumb_values"]) for p in res["plotted_values"])
    assert res["final_match"] and res["matching"] <= res["distinct"]
