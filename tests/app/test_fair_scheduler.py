"""The scheduler shares the kernels fairly between pages: round robin over pages, previews
first, cancel leaves the queue; and the real runs go through it one batch per slice.

Counted in slices (the order the scheduler hands them out), never in seconds.
"""

import threading

import numpy as np
import pytest

import engine
from app.state.jobs import INTERACTIVE_WORK, run_to_end, simulation_job
from app.state.runner import Runner, result_cache
from app.state.scheduler import SCHEDULER, Scheduler

JOIN = 120  # s: only a bound on a deadlock, never a measured time


def _wait_for(predicate, what):
    done = threading.Event()
    for _ in range(JOIN * 50):
        if predicate():
            return
        done.wait(0.02)
    raise AssertionError(f"never happened: {what}")


def _holder(scheduler):
    """A thread that holds a slice until its event is set."""
    release = threading.Event()
    got = threading.Event()

    def hold():
        with scheduler.slice("holder"):
            got.set()
            release.wait(JOIN)

    t = threading.Thread(target=hold, daemon=True)
    t.start()
    assert got.wait(JOIN)
    return release, t


def _one_slice(scheduler, page, order, urgent=False, cancel=None):
    def run():
        with scheduler.slice(page, cancel, urgent) as granted:
            order.append((page, granted))
    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def _queue_then_release(scheduler, requests):
    """Hold the slot, queue ``requests`` ((page, urgent), in this order), release: the order
    in which they were served."""
    release, holder = _holder(scheduler)
    order, threads = [], []
    for k, (page, urgent) in enumerate(requests):
        threads.append(_one_slice(scheduler, page, order, urgent))
        _wait_for(lambda k=k: scheduler.waiting == k + 1, f"request {k} queued")
    release.set()
    for t in [holder, *threads]:
        t.join(JOIN)
    return [page for page, _granted in order]


def test_a_page_with_a_full_queue_lets_another_page_in_after_one_slice():
    order = _queue_then_release(Scheduler(), [("A", False)] * 4 + [("B", False)])
    # A asked four times before B: B's slice comes after one of A's, not after four
    assert order == ["A", "B", "A", "A", "A"]


def test_pages_take_turns_round_robin():
    order = _queue_then_release(Scheduler(), [("A", False)] * 3 + [("B", False)] * 3
                                + [("C", False)])
    assert order == ["A", "B", "C", "A", "B", "A", "B"]


def test_a_preview_goes_before_any_large_slice():
    order = _queue_then_release(Scheduler(), [("A", False)] * 3 + [("B", False),
                                                                    ("C", True)])
    assert order[0] == "C"
    assert order[1:] == ["A", "B", "A", "A"]


def test_the_scheduler_records_what_it_handed_out():
    scheduler = Scheduler()
    _queue_then_release(scheduler, [("A", False), ("B", True)])
    assert list(scheduler.handed) == [("holder", False, "normal"), ("B", True, "normal"),
                                      ("A", False, "normal")]
    assert scheduler.slices == 3


def test_a_run_cancelled_while_it_waits_leaves_the_queue_without_a_slice():
    scheduler = Scheduler()
    release, holder = _holder(scheduler)
    cancel = engine.CancelToken()
    order = []
    t = _one_slice(scheduler, "A", order, cancel=cancel)
    _wait_for(lambda: scheduler.waiting == 1, "A queued")
    cancel.set()  # the slot is still held: A must leave on its own
    t.join(JOIN)
    assert order == [("A", False)] and scheduler.waiting == 0
    release.set()
    holder.join(JOIN)
    assert [page for page, *_ in scheduler.handed] == ["holder"]


def test_an_interactive_slice_does_not_wait_behind_a_background_one():
    scheduler = Scheduler()
    release = threading.Event()
    got = threading.Event()

    def hold():
        with scheduler.slice("big", lane="background"):
            got.set()
            release.wait(JOIN)

    holder = threading.Thread(target=hold, daemon=True)
    holder.start()
    assert got.wait(JOIN)
    order = []
    queued = _one_slice(scheduler, "big", order)  # nothing of the normal lane runs: at once
    queued.join(JOIN)
    assert order == [("big", True)]
    order.clear()
    t = threading.Thread(target=lambda: order.append(
        scheduler.acquire("other", lane="background")), daemon=True)
    t.start()
    _wait_for(lambda: scheduler.waiting == 1, "the second background slice queued")
    release.set()  # it waited for the lane's slot, and gets it now
    t.join(JOIN)
    holder.join(JOIN)
    assert order == [True]
    scheduler.release("background")
    with pytest.raises(ValueError, match="lane"):
        scheduler.acquire("x", lane="fast")


# ---------------------------------------------------------------- real runs through the pool
class _Sink:
    def __init__(self):
        self.results, self.errors, self.done = [], [], []

    def runner(self, name):
        return Runner(self.results.append, self.errors.append, self.done.append, name=name)


def _same_numbers(a, b):
    arrays = {k: v for k, v in vars(a).items() if isinstance(v, np.ndarray)}
    assert arrays
    for key, value in arrays.items():
        np.testing.assert_array_equal(value, getattr(b, key), err_msg=key)


@pytest.fixture
def clean_cache():
    result_cache.clear()
    yield
    result_cache.clear()


def test_page_b_runs_within_one_slice_of_page_a_s_queue_of_large_runs(clean_cache):
    """Three large runs of page A take turns; page B's run (large too: the same lane, and
    several slices) gets a slice right after A's running one, and its numbers are those of a
    run alone."""
    big = engine.Scenario(n_paths=20_000, T=10.0, dt=1e-3, seed=3)
    small = engine.Scenario(n_paths=1_000, T=10.0, dt=1e-3, seed=5)
    assert engine.work(small) > INTERACTIVE_WORK  # A's lane: it waits its turn like A's runs
    sink_a, sink_b = _Sink(), _Sink()
    runners = [sink_a.runner(f"A{k}") for k in range(3)]
    for k, r in enumerate(runners):
        r.submit(simulation_job(big.replace(seed=10 + k), owner="page-A"))
    try:
        start = SCHEDULER.slices
        _wait_for(lambda: sum(p == "page-A" for p, *_ in SCHEDULER.since(start)) >= 4
                  and SCHEDULER.waiting >= 2, "A's three runs queued")
        runner_b = sink_b.runner("B")
        box = {}

        def page_b():
            box["result"] = run_to_end(small, engine.CancelToken(), owner="page-B")

        tb = threading.Thread(target=page_b, daemon=True)
        # B's ticket joins A's two waiting ones; note where the history stood
        before = SCHEDULER.slices
        tb.start()
        tb.join(JOIN)
        handed = SCHEDULER.since(before)
        b_slices = [i for i, (p, *_) in enumerate(handed) if p == "page-B"]
        assert b_slices, handed
        a_before_b = sum(p == "page-A" for p, *_ in handed[:b_slices[0]])
        # at most A's slice that was about to be handed as B started (B's setup is not
        # atomic with the history's length), then B: not A's whole queue (2 waiting)
        assert a_before_b <= 1, handed[:b_slices[0] + 1]
        # while B runs, A takes one slice between B's (round robin), not several
        for first, second in zip(b_slices, b_slices[1:], strict=False):
            assert second - first <= 2, handed
        _same_numbers(box["result"], engine.simulate(small))
        assert runner_b.wait_idle(1)
    finally:
        for r in runners:
            r.close()
        for r in runners:
            assert r.wait_idle(JOIN)


def test_cancel_stops_a_page_s_queued_and_running_work(clean_cache):
    big = engine.Scenario(n_paths=20_000, T=10.0, dt=1e-3, seed=3)
    sinks = [_Sink() for _ in range(3)]
    runners = [sink.runner(f"C{k}") for k, sink in enumerate(sinks)]
    for k, r in enumerate(runners):
        r.submit(simulation_job(big.replace(seed=20 + k), owner="page-C"))
    start = SCHEDULER.slices
    _wait_for(lambda: sum(p == "page-C" for p, *_ in SCHEDULER.since(start)) >= 3
              and SCHEDULER.waiting >= 2, "C's runs queued and running")
    for r in runners:
        r.cancel()
    for r in runners:
        assert r.wait_idle(JOIN)
    assert SCHEDULER.waiting == 0
    for sink in sinks:
        assert sink.done == [True]
        # the run stopped short: its last result is cancelled, with paths left undone
        results = [res for res in sink.results if isinstance(res, engine.Result)]
        if results:  # a run cancelled before its first batch had nothing to show
            assert results[-1].cancelled and results[-1].n_paths_done < big.n_paths


def test_a_second_page_s_identical_scenario_is_a_cache_hit(clean_cache):
    scenario = engine.Scenario(n_paths=16, T=1.0, dt=1e-2, seed=8)
    first = run_to_end(scenario, engine.CancelToken(), owner="page-1")
    assert (result_cache.hits, result_cache.misses) == (0, 1)
    second = run_to_end(scenario, engine.CancelToken(), owner="page-2")
    assert second is first
    assert (result_cache.hits, result_cache.misses) == (1, 1)
    assert result_cache.hit_rate == 0.5
    assert "1 hits of 2 lookups (50 %)" in result_cache.describe()
    # a different seed is another scenario: a miss
    run_to_end(scenario.replace(seed=9), engine.CancelToken(), owner="page-2")
    assert (result_cache.hits, result_cache.misses) == (1, 2)


def test_closing_a_page_empties_its_queue(clean_cache):
    """A page running a large simulation and its γ comparison (two runs in its queue) is
    closed: both leave the scheduler, and it hands that page no slice afterwards."""
    from app.state.state import ExplorerState

    big = engine.Scenario(n_paths=20_000, T=10.0, dt=1e-3, seed=31)
    other = _Sink().runner("other")  # another page keeps the lane busy meanwhile
    other.submit(simulation_job(big.replace(seed=32), owner="page-other"))
    state = ExplorerState(big, compare_gammas="0, 0.5, 1", autorun=True)
    page = id(state)
    try:
        start = SCHEDULER.slices
        _wait_for(lambda: sum(p == page for p, *_ in SCHEDULER.since(start)) >= 2
                  and state.runs.compare_runner.busy, "the page's runs under way")
        closed = SCHEDULER.slices
        state.close()
        assert state.wait_idle(JOIN)
        assert all(not r.busy for r in state.runs.runners)
        # each of its two runs may be handed one slice as the cancel lands (its batch then
        # stops at the first step), not more
        after = sum(p == page for p, *_ in SCHEDULER.since(closed))
        assert after <= 2
        idle = SCHEDULER.slices
        other.wait_idle(0.5)  # the other page's run goes on: slices keep being handed out
        assert not any(p == page for p, *_ in SCHEDULER.since(idle))
    finally:
        other.close()
        assert other.wait_idle(JOIN)
