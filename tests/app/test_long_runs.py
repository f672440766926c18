"""A long run says what it does and ends with a message: the kernels compiling (first run
only), the seconds so far, and the server's time limit, which fires and says so."""

from __future__ import annotations

import dataclasses
import threading

import pytest

import engine
from app.state import jobs, runs
from app.state.state import ExplorerState
from app.state.warmup import KernelWarmup


def _texts(state) -> list[str]:
    """Every status line the state shows from now on (recorded as it changes)."""
    seen: list[str] = []
    lock = threading.Lock()

    def record(*events) -> None:
        with lock:
            text = state.status_text()
            if not seen or seen[-1] != text:
                seen.append(text)
    state.param.watch(record, ["running", "activity", "result", "run_error", "progress"])
    return seen


def _long() -> engine.Scenario:
    """100 agents × 4,000 paths × 40,000 steps (1.6e10 agent-path-steps): 400 paths took
    5.5 s on a quiet 2-core machine, so this is about 55 s, far beyond a 4 s limit on any
    machine of the kind (a 10× run at 400 paths finished inside the limit on CI)."""
    return engine.Scenario(adjacency=engine.graphs.ring_graph(100), protocol="undirected",
                           scheme="euler", T=40.0, dt=1e-3, n_paths=4000)


def test_the_time_limit_stops_a_long_run_and_says_so(monkeypatch):
    limits = dataclasses.replace(jobs.LIMITS, max_run_seconds=4.0, max_run_work=2e10)
    for module in (jobs, runs):  # both read the caps: the page's check and the job's timer
        monkeypatch.setattr(module, "LIMITS", limits)
    monkeypatch.setattr(jobs, "TICK", 0.2)
    state = ExplorerState(_long(), compare_enabled=False, autorun=False)
    seen = _texts(state)
    try:
        state.start()
        assert state.wait_idle(120)
        kind, text = state.status()
        assert kind == "failed", seen
        assert "Stopped after 4 s" in text and "time limit" in text
        assert "of 4,000 paths were finished" in text
        # while it ran, the status line counted its seconds and named the limit
        assert any(t.startswith("Running 4,000 paths…") and "stops a run at 4 s" in t
                   for t in seen), seen
    finally:
        state.close()


class _SlowWarmup(KernelWarmup):
    """A warm-up that lasts until the test releases it."""

    def __init__(self) -> None:
        super().__init__()
        self.release = threading.Event()

    def _run(self) -> None:
        self.total = 3
        self.release.wait(60)
        self.done = 3
        self.ready.set()


def test_a_run_during_the_warm_up_says_it_is_compiling_and_then_runs(monkeypatch):
    warmup = _SlowWarmup()
    monkeypatch.setattr(jobs, "KERNELS", warmup)
    monkeypatch.setattr(jobs, "TICK", 0.1)
    warmup.start()
    scenario = engine.presets.paper_directed(n_paths=8, T=0.5, dt=1e-2)
    state = ExplorerState(scenario, compare_enabled=False, autorun=False)
    seen = _texts(state)
    try:
        state.start()
        deadline = threading.Event()
        for _ in range(100):
            if state.activity:
                break
            deadline.wait(0.05)
        kind, text = state.status()
        assert kind == "running"
        assert text.startswith(jobs.COMPILING) and "warm-up run 0 of 3" in text
        assert state.result is None  # nothing ran: the run waits for the kernels
        warmup.release.set()
        assert state.wait_idle(120)
        kind, text = state.status()
        assert kind == "done", seen
        assert state.activity == ""
    finally:
        warmup.release.set()
        state.close()


@pytest.mark.parametrize("compiling", [False, True])
def test_the_ticker_names_what_the_run_does(monkeypatch, compiling):
    monkeypatch.setattr(jobs, "TICK", 0.05)
    if compiling:
        monkeypatch.setattr(jobs._CompileWatch, "since", jobs.time.monotonic())
    got: list = []
    event = threading.Event()

    def emit(payload) -> None:
        got.append(payload)
        event.set()
    ticker = jobs._Ticker(engine.Scenario(n_paths=7), emit)
    try:
        assert event.wait(5)
    finally:
        ticker.stop()
    assert isinstance(got[0], jobs.Working)
    if compiling:
        assert got[0].text.startswith(jobs.COMPILING) and got[0].fraction is None
    else:
        assert got[0].text.startswith("Running 7 paths…") and got[0].fraction == 0.0
