"""The background runner: stale results are never delivered, cancel stops, errors arrive.

These tests drive the runner with tiny hand-written jobs (the runner is generic); the engine's
numbers are exercised for real in test_state.py and test_dashboard.py.
"""

import threading
import time

import numpy as np

from app.state.runner import ResultCache, Runner


class Sink:
    def __init__(self):
        self.results, self.errors, self.done = [], [], []
        self.lock = threading.Lock()

    def on_result(self, x):
        with self.lock:
            self.results.append(x)

    def on_error(self, e):
        with self.lock:
            self.errors.append(e)

    def on_done(self, cancelled):
        with self.lock:
            self.done.append(cancelled)


def make_runner(schedule=None):
    sink = Sink()
    return Runner(sink.on_result, sink.on_error, sink.on_done, schedule=schedule), sink


def counting_job(n, delay=0.01, tag=""):
    def job(cancel, emit):
        for k in range(n):
            if cancel.is_set():
                return
            time.sleep(delay)
            emit((tag, k))
    return job


def test_results_arrive_and_wait_idle_returns():
    runner, sink = make_runner()
    runner.submit(counting_job(3, tag="a"))
    assert runner.wait_idle(5)
    assert sink.results[-1] == ("a", 2)
    assert sink.done == [False]
    assert not runner.busy


def test_a_new_submission_cancels_and_drops_the_old_run():
    runner, sink = make_runner()
    started = threading.Event()

    def slow(cancel, emit):
        started.set()
        while not cancel.is_set():
            time.sleep(0.005)
        emit("stale")  # after cancellation: must never be delivered

    runner.submit(slow)
    assert started.wait(2)
    runner.submit(counting_job(2, tag="new"))
    assert runner.wait_idle(5)
    assert "stale" not in sink.results
    assert sink.results[-1] == ("new", 1)
    assert all(r[0] == "new" for r in sink.results)


def test_stop_keeps_what_was_computed():
    runner, sink = make_runner()
    gate = threading.Event()

    def job(cancel, emit):
        emit("first")
        gate.wait(2)
        if cancel.is_set():
            emit("last partial")
            return
        emit("never")

    runner.submit(job)
    time.sleep(0.05)
    runner.stop()
    gate.set()
    assert runner.wait_idle(5)
    assert sink.results[-1] == "last partial"
    assert sink.done == [True]


def test_errors_are_delivered_not_raised():
    runner, sink = make_runner()

    def bad(cancel, emit):
        raise RuntimeError("boom")

    runner.submit(bad)
    assert runner.wait_idle(5)
    assert isinstance(sink.errors[0], RuntimeError)


def test_partials_are_coalesced_when_the_page_is_busy():
    queued = []

    def schedule(fn):  # like doc.add_next_tick_callback, but we decide when it runs
        queued.append(fn)

    runner, sink = make_runner(schedule)
    runner.submit(counting_job(20, delay=0.0, tag="c"))
    deadline = time.time() + 5
    while runner._running and time.time() < deadline:
        time.sleep(0.01)
    assert len(queued) == 1  # one tick requested for twenty partials
    queued.pop()()
    assert sink.results == [("c", 19)]
    assert sink.done == [False]
    assert runner.wait_idle(1)


def test_closed_runner_never_calls_back():
    runner, sink = make_runner()
    runner.close()
    runner.submit(counting_job(2))
    assert runner.wait_idle(2)
    assert sink.results == []


class _Sized:
    """Stands for a Result: the cache counts the bytes of its array attributes."""

    def __init__(self, nbytes: int):
        self.data = np.zeros(nbytes // 8)


def test_cache_is_lru_and_bounded_in_bytes():
    cache = ResultCache(max_bytes=10_000)
    for key in "abcd":
        cache.put(key, _Sized(2400))
    assert len(cache) == 4 and cache.nbytes == 9600
    assert cache.get("a") is not None            # a is now the most recent
    cache.put("e", _Sized(2400))                 # 12,000 > 10,000: the least recent (b) goes
    assert cache.get("b") is None and cache.get("a") is not None
    assert cache.nbytes == 9600
    assert not cache.put("huge", _Sized(4000))   # above a quarter of the cap: not kept
    assert cache.get("huge") is None and cache.nbytes <= cache.max_bytes


def test_cache_entries_go_when_no_session_uses_them():
    cache = ResultCache(max_bytes=1e6)
    cache.put("shared", _Sized(800), owner="session-1")
    cache.get("shared", owner="session-2")
    cache.put("mine", _Sized(800), owner="session-1")
    cache.release("session-1")
    assert cache.get("mine") is None and cache.get("shared") is not None
    cache.release("session-2")
    assert len(cache) == 0 and cache.nbytes == 0
