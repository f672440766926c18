"""A run handed out in slices (its batches, paused between them while other runs take the
workers: the app's scheduler) gives the same numbers as a run alone, bit for bit, whatever
the batch sizes and however the slices of several runs interleave."""

import os
import threading

import numpy as np
import pytest

import engine
from engine import _blocks


def _arrays(result):
    return {k: v for k, v in vars(result).items() if isinstance(v, np.ndarray)}


def _assert_same(a, b):
    arrays = _arrays(a)
    assert len(arrays) > 5
    for key, value in arrays.items():
        np.testing.assert_array_equal(value, getattr(b, key), err_msg=key)


class _RandomBatches:
    """Batch sizes drawn at random (seeded): the slices a scheduler might cut."""

    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)

    def __call__(self, sizer, size, seconds):
        sizer.size = int(self.rng.integers(1, 6))


@pytest.fixture
def random_batches(monkeypatch):
    monkeypatch.setattr(_blocks._BatchSizer, "observe",
                        lambda self, size, seconds: _RandomBatches.current(self, size, seconds))
    _RandomBatches.current = _RandomBatches(0)
    return _RandomBatches


def test_interleaved_slices_of_two_runs_match_each_run_alone(random_batches):
    a = engine.Scenario(n_paths=1500, T=2.0, dt=1e-2, seed=11, n_sample_paths=5)
    b = engine.Scenario(n_paths=1100, T=2.0, dt=1e-2, seed=12, noise_scale=0.7, gamma=0.3)
    alone_a, alone_b = engine.simulate(a), engine.simulate(b)
    rng = np.random.default_rng(1)
    runs = {"a": engine.simulate_iter(a), "b": engine.simulate_iter(b)}
    last, batches = {}, {"a": 0, "b": 0}
    while runs:
        name = sorted(runs)[int(rng.integers(len(runs)))]  # whose slice is next
        try:
            last[name] = next(runs[name])
            batches[name] += 1
        except StopIteration:
            del runs[name]
    # several slices each, so the test did cut the runs (a run alone takes one batch)
    assert batches["a"] > 3 and batches["b"] > 3
    assert last["a"].complete and last["b"].complete
    _assert_same(last["a"], alone_a)
    _assert_same(last["b"], alone_b)


def test_different_slicings_give_the_same_numbers(random_batches):
    scenario = engine.Scenario(n_paths=1025, T=2.0, dt=1e-2, seed=4, scheme="milstein")
    results = []
    for seed in (1, 2):
        random_batches.current = random_batches(seed)
        *_, last = engine.simulate_iter(scenario)
        results.append(last)
    _assert_same(results[0], results[1])
    _assert_same(results[0], engine.simulate(scenario))



def test_background_threads_are_niced_below_the_process_even_when_it_is_niced():
    """A large run yields the cores to interactive ones only if its threads really are of
    lower priority; a server started with ``nice`` must not leave both pools level."""
    from engine import _workers

    engine.simulate(engine.Scenario(n_paths=64, T=0.5, dt=1e-2), priority="background")
    pool = _workers._pool("background")
    tids = {pool.submit(threading.get_native_id).result() for _ in range(8)}
    own = os.getpriority(os.PRIO_PROCESS, 0)
    assert {os.getpriority(os.PRIO_PROCESS, tid) for tid in tids} == {min(19, own + 10)}
    normal = _workers._pool("normal").submit(threading.get_native_id).result()
    assert os.getpriority(os.PRIO_PROCESS, normal) == own
    assert own < 19  # else the test shows nothing: run it from a shell of niceness < 19
