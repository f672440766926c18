"""The event-loop lag monitor: a stall is measured, logged with what blocked the loop."""

from __future__ import annotations

import asyncio
import threading
import time

import pytest
from tornado.ioloop import IOLoop

from app.server import lag_monitor


@pytest.fixture
def loop():
    """A Tornado IOLoop running on its own thread, as the server's does."""
    ready = threading.Event()
    box = {}

    def serve() -> None:
        asyncio.set_event_loop(asyncio.new_event_loop())
        box["loop"] = IOLoop.current()
        ready.set()
        box["loop"].start()
    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    assert ready.wait(5)
    yield box["loop"]
    box["loop"].add_callback(box["loop"].stop)
    thread.join(5)


def _blocking_callback_for_the_test(seconds: float) -> None:
    time.sleep(seconds)  # time.sleep holds the loop as a long computation would


def _within(seconds: float, ready) -> bool:
    """Poll ``ready()`` for up to ``seconds`` (a bound on a wait, not a timing assertion)."""
    end = time.monotonic() + seconds
    while not ready():
        if time.monotonic() > end:
            return False
        time.sleep(0.05)
    return True


def _ours(stalls) -> list:
    return [st for st in stalls if "_blocking_callback_for_the_test" in st.stack]


def test_a_blocked_loop_is_a_stall_with_its_stack(loop, caplog):
    monitor = lag_monitor.install(loop)
    assert lag_monitor.install(loop) is monitor  # once per loop
    try:
        assert _within(10.0, lambda: monitor.ticks >= 3)  # running, every INTERVAL
        since = time.monotonic()
        with caplog.at_level("WARNING", logger="app.server.lag_monitor"):
            loop.add_callback(_blocking_callback_for_the_test, 0.6)
            assert _within(10.0, lambda: _ours(monitor.stalls(since)))
        # a loaded machine may add stalls of its own; ours is there once, at least as long
        ours = _ours(monitor.stalls(since))
        assert len(ours) == 1 and ours[0].seconds >= 0.55
        assert lag_monitor.worst_stall(since).seconds >= ours[0].seconds
        assert any("event loop stalled for" in r.message and
                   "_blocking_callback_for_the_test" in r.message for r in caplog.records)
    finally:
        monitor.stop()


def test_a_short_callback_is_no_stall(loop):
    monitor = lag_monitor.install(loop)
    try:
        since = time.monotonic()
        loop.add_callback(_blocking_callback_for_the_test, 0.1)
        assert _within(10.0, lambda: monitor.worst >= 0.05)  # the 0.1 s callback was measured
        # nothing under the threshold is reported (a loaded machine may stretch it past)
        assert all(st.seconds >= lag_monitor.THRESHOLD for st in monitor.stalls(since))
    finally:
        monitor.stop()


def test_the_log_gives_the_stalls_back_and_tells_computing_from_document_work(loop, caplog):
    monitor = lag_monitor.install(loop)
    try:
        with caplog.at_level("WARNING", logger="app.server.lag_monitor"):
            loop.add_callback(_blocking_callback_for_the_test, 0.4)
            assert _within(10.0, lambda: any("_blocking_callback_for_the_test" in r.getMessage()
                                             for r in caplog.records))
        text = "\n".join(f"2026-01-01 00:00:00,000 {r.getMessage()}" for r in caplog.records)
        parsed = lag_monitor.parse_log(text + "\n2026-01-01 00:00:01,000 next record\n")
        ours = [(sec, st) for sec, st in parsed if "_blocking_callback_for_the_test" in st]
        assert len(ours) == 1
        seconds, stack = ours[0]
        assert seconds >= 0.35
        assert "_blocking_callback_for_the_test" in stack and "next record" not in stack
        # its innermost frame is this project's code: computing on the loop
        assert lag_monitor.computing(stack)
    finally:
        monitor.stop()
    bokeh = ('  File "/venv/site-packages/bokeh/document/models.py", line 1, in recompute\n'
             '  File "/venv/site-packages/bokeh/model/util.py", line 2, in collect_models\n')
    numba = bokeh + '  File "/venv/site-packages/numba/core/dispatcher.py", line 3, in compile\n'
    assert not lag_monitor.computing(bokeh)
    assert lag_monitor.computing(numba)


def test_a_page_build_is_document_work_even_where_it_runs_our_code():
    stack = ('  File "/repo/app/dashboard.py", line 236, in create_app\n'
             f'  File "{lag_monitor._ROOT}/app/textmatrix.py", line 69, in format_matrix\n')
    assert not lag_monitor.computing(stack)
    assert lag_monitor.computing(stack.replace("in create_app", "in callback"))
