"""The server's kernel warm-up gives way to page builds (``app/state/warmup.py``): run
together, both hold the GIL and each took several times as long (RESULTS.md, section 10)."""

from __future__ import annotations

import threading
import time

import engine
from app.state import warmup as warmup_module
from app.state.warmup import KernelWarmup


def _counting_warm(starts: list, n: int = 4):
    """An ``engine.warm`` of ``n`` quick runs that appends each run's start time to ``starts``."""
    def warm(progress=None):
        for k in range(n):
            starts.append(time.monotonic())
            if progress is not None:
                progress(k + 1, n, f"run {k}")
        return engine.WarmReport(compiled=0, loaded=0, variants=0, seconds=0.0)
    return warm


def test_the_warm_up_waits_while_a_page_is_built(monkeypatch):
    # together they share the GIL and both took longer (RESULTS.md, section 10)
    starts: list[float] = []
    monkeypatch.setattr(warmup_module.engine, "warm", _counting_warm(starts))
    monkeypatch.setattr(warmup_module.gc, "freeze", lambda: None)  # not this test process's objects
    warmup = KernelWarmup(yield_s=30.0, grace_s=0.0)
    with warmup.building():
        warmup.start()
        time.sleep(0.5)
        assert starts == [] and warmup.pending  # not one run while the build is under way
        ended = time.monotonic()
    assert warmup.wait(10)
    assert len(starts) == 4 and starts[0] >= ended
    # a build that starts between two runs holds the next one back
    starts.clear()
    warmup = KernelWarmup(yield_s=30.0, grace_s=0.0)
    building = warmup.building()
    real = KernelWarmup._progress

    def progress(self, done, total, label):
        if done == 1:
            building.__enter__()
            threading.Timer(0.4, building.__exit__, (None, None, None)).start()
        real(self, done, total, label)

    monkeypatch.setattr(KernelWarmup, "_progress", progress)
    warmup.start()
    assert warmup.wait(10)
    assert starts[1] - starts[0] >= 0.35


def test_the_warm_up_yields_to_builds_for_a_bounded_time(monkeypatch):
    # a burst of pages must not keep every page's run waiting for the kernels
    starts: list[float] = []
    monkeypatch.setattr(warmup_module.engine, "warm", _counting_warm(starts))
    monkeypatch.setattr(warmup_module.gc, "freeze", lambda: None)  # not this test process's objects
    warmup = KernelWarmup(yield_s=0.3, grace_s=0.0)
    with warmup.building():  # a build that never ends, as far as the warm-up can tell
        started = time.monotonic()
        warmup.start()
        assert warmup.wait(10), "the warm-up waited for the build beyond its bound"
        assert len(starts) == 4 and 0.25 <= starts[0] - started < 5.0
