"""Path p's trajectory depends only on (seed, p): not on threads, batching, the path count or
the block width.

Comparisons are bit for bit (``np.array_equal``), including the ensemble statistics, whose
per-block sums the engine merges in block order; only between runs with different block widths
(:func:`engine._simulate.block_lanes`) do the sums differ, by their rounding.
"""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np
import pytest
import scipy.stats

import engine
from engine import _simulate as simulate_module
from engine import presets
from engine._simulate import EXACT_QUANTILE_MAX_PATHS, LANE_CHOICES, block_lanes

ARRAYS = ("t", "sample_x", "sample_gain", "sample_sigma_gain", "sample_input_norm",
          "sample_diverged", "ms_relative_error", "ms_disagreement", "mean_gain",
          "disagreement_quantiles", "component_error_quantiles", "gain_quantiles",
          "diverged_paths")


def _assert_identical(a: engine.Result, b: engine.Result, names=ARRAYS):
    for name in names:
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert a.n_paths_used == b.n_paths_used and a.n_diverged == b.n_diverged


def _noisy(**changes) -> engine.Scenario:
    """Paper's directed example with a random x(0) (seed 0), short horizon, strong noise."""
    return presets.paper_directed(T=0.3, dt=1e-3, record_every=10, **changes)


@pytest.mark.parametrize("n_paths", [37, EXACT_QUANTILE_MAX_PATHS + 200])
@pytest.mark.parametrize("scheme", ["implicit", "euler"])
def test_thread_count_does_not_change_anything(n_paths, scheme, restore_threads):
    """1 vs 2 threads (different batch schedules too), exact and histogram quantiles."""
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.fail("the reproducibility suite needs numba to allow 2 threads")
    scenario = _noisy(n_paths=n_paths, scheme=scheme, n_sample_paths=5)
    numba.set_num_threads(1)
    one = engine.simulate(scenario)
    numba.set_num_threads(2)
    two = engine.simulate(scenario)
    _assert_identical(one, two)
    assert one.n_paths_used == n_paths


def test_path_count_does_not_change_the_first_paths():
    small = engine.simulate(_noisy(n_paths=5, n_sample_paths=5))
    large = engine.simulate(_noisy(n_paths=37, n_sample_paths=5))
    for name in ("sample_x", "sample_gain", "sample_sigma_gain", "sample_input_norm"):
        assert np.array_equal(getattr(small, name), getattr(large, name)), name
    assert not np.array_equal(small.ms_disagreement, large.ms_disagreement)   # more paths


def test_partial_results_equal_runs_with_fewer_paths():
    """simulate_iter's partial result after k paths equals a full run with k paths, and the
    last one equals simulate()."""
    scenario = _noisy(n_paths=200, n_sample_paths=4)
    partials = list(engine.simulate_iter(scenario))
    assert len(partials) >= 2
    assert partials[-1].complete and not any(p.complete for p in partials[:-1])
    done = [p.n_paths_done for p in partials]
    assert done == sorted(done) and done[-1] == 200
    _assert_identical(partials[-1], engine.simulate(scenario))
    lanes = block_lanes(scenario)
    for part in partials[:-1]:
        k = part.n_paths_done
        assert k % lanes == 0
        fewer = scenario.replace(n_paths=k)
        full = engine.simulate(fewer)
        if block_lanes(fewer) == lanes:
            _assert_identical(part, full)
        else:  # other block width: same paths, sums in another grouping
            _assert_same_up_to_summation(part, full)


SAMPLES = ("t", "sample_x", "sample_gain", "sample_sigma_gain", "sample_input_norm",
           "sample_diverged", "diverged_paths")


def _assert_same_up_to_summation(a: engine.Result, b: engine.Result):
    _assert_identical(a, b, names=SAMPLES)
    for name in ("ms_relative_error", "ms_disagreement", "mean_gain",
                 "disagreement_quantiles", "component_error_quantiles", "gain_quantiles"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=0,
                                   err_msg=name)


@pytest.mark.parametrize("scheme", ["euler", "milstein", "tamed", "implicit"])
def test_block_width_changes_only_the_rounding_of_the_sums(scheme, monkeypatch):
    """Every path is computed the same in a block of 16 or of 64 lanes (the vectorised lane
    loops do per lane exactly the scalar arithmetic); the block sums regroup."""
    scenario = _noisy(n_paths=70, scheme=scheme, n_sample_paths=6)
    results = {}
    for lanes in (16, 64):
        monkeypatch.setattr(simulate_module, "block_lanes", lambda s, lanes=lanes: lanes)
        results[lanes] = engine.simulate(scenario)
    _assert_same_up_to_summation(results[16], results[64])
    assert results[16].n_paths_used == 70


def test_block_width_follows_the_scenario():
    """Multiples of 4, wide blocks for many paths on small graphs, narrow ones for small runs
    and large graphs (the block's working arrays stay within BLOCK_MEMORY_BYTES)."""
    assert all(L % 4 == 0 and 16 <= L <= 64 for L in LANE_CHOICES)
    paper = presets.paper_directed()
    assert block_lanes(paper.replace(n_paths=10_000)) == 64
    assert block_lanes(paper.replace(n_paths=100)) == 52  # two blocks, 4 padded paths
    assert block_lanes(paper.replace(n_paths=128)) == 64
    assert block_lanes(paper.replace(n_paths=10)) == 16
    big = engine.Scenario(adjacency=engine.graphs.ring_with_chords(10_000, sparse=True),
                          n_paths=1000, scheme="euler")
    per_lane = 8 * 10_000 * (3 * 2 + 1 + 4)
    assert 16 < block_lanes(big) <= simulate_module.BLOCK_MEMORY_BYTES // per_lane < 64
    huge = big.replace(adjacency=engine.graphs.ring_with_chords(100_000, sparse=True),
                       x0=None, c0=1.0)
    assert block_lanes(huge) == 16  # nothing fits: the narrowest block
    for n_paths in (1, 17, 33, 100, 129, 1000, 5000):
        L = block_lanes(paper.replace(n_paths=n_paths))
        assert L in LANE_CHOICES and n_paths <= 4 * L * math.ceil(n_paths / (4 * L))


def test_cancel_keeps_a_consistent_prefix():
    class CancelAfterFirst:
        def __init__(self):
            self.calls = 0

        def is_set(self):
            self.calls += 1
            return True

    scenario = _noisy(n_paths=400, n_sample_paths=2)
    progress = []
    result = engine.simulate(scenario, cancel=CancelAfterFirst(),
                             progress=lambda done, total: progress.append((done, total)))
    assert result.cancelled and not result.complete
    assert 0 < result.n_paths_done < 400 and progress == [(result.n_paths_done, 400)]
    _assert_identical(result, engine.simulate(scenario.replace(n_paths=result.n_paths_done)))


def test_exact_quantiles_split_over_threads_equal_one_call(restore_threads):
    """301 records: with 2 threads the exact quantiles are computed in record ranges on the
    workers; they equal np.quantile over all paths at once (and the 1-thread run)."""
    scenario = _noisy(n_paths=37, n_sample_paths=2).replace(record_every=1)
    numba.set_num_threads(2)
    two = engine.simulate(scenario)
    numba.set_num_threads(1)
    one = engine.simulate(scenario)
    _assert_identical(one, two)
    assert two.disagreement_quantiles.shape[1] == 301


def test_different_seeds_differ_same_seed_repeats():
    a = engine.simulate(_noisy(n_paths=16, seed=1))
    b = engine.simulate(_noisy(n_paths=16, seed=2))
    again = engine.simulate(_noisy(n_paths=16, seed=1))
    _assert_identical(a, again)
    assert not np.array_equal(a.sample_x, b.sample_x)
    assert not np.array_equal(a.ms_disagreement, b.ms_disagreement)
    # the seed also keys x(0) when it is drawn
    assert not np.array_equal(a.sample_x[:, 0], b.sample_x[:, 0])


@pytest.mark.parametrize("noise", engine.NOISE_MODELS)
def test_brownian_increments_of_a_path_do_not_depend_on_the_others(noise):
    scenario = _noisy(n_paths=50, noise=noise)
    many = engine.brownian_increments(scenario, np.arange(50))
    n_noise = 1 if noise == "common" else scenario.n_agents
    assert many.shape == (50, scenario.n_steps, n_noise)
    for p in (0, 7, 8, 49):
        alone = engine.brownian_increments(scenario, [p])
        assert np.array_equal(alone[0], many[p]), p
    picked = engine.brownian_increments(scenario, [49, 3, 17])
    assert np.array_equal(picked, many[[49, 3, 17]])
    # a path far beyond n_paths is still defined by (seed, p) alone
    far = engine.brownian_increments(scenario.replace(n_paths=1), [123_456])
    assert np.array_equal(far, engine.brownian_increments(scenario, [123_456]))
    # distinct paths get distinct streams
    assert not np.array_equal(many[0], many[1])


def test_brownian_increments_are_standard_normal():
    """Seed 12345, 400 paths × 500 steps = 2·10⁵ draws of ΔW/√dt: mean, variance, KS test,
    lag-one autocorrelation within a path and correlation between neighbouring paths."""
    scenario = engine.Scenario(T=0.5, dt=1e-3, seed=12345, n_paths=400)
    dW = engine.brownian_increments(scenario, np.arange(400))[:, :, 0]
    z = dW / np.sqrt(scenario.dt)
    n = z.size
    assert abs(z.mean()) < 4.0 / np.sqrt(n)
    assert abs(z.var() - 1.0) < 4.0 * np.sqrt(2.0 / n)
    ks = scipy.stats.kstest(z.ravel(), "norm")
    assert ks.pvalue > 1e-3, ks
    assert abs(scipy.stats.skew(z.ravel())) < 4.0 * np.sqrt(6.0 / n)
    assert abs(scipy.stats.kurtosis(z.ravel())) < 4.0 * np.sqrt(24.0 / n)
    lag1 = np.mean(z[:, 1:] * z[:, :-1])
    assert abs(lag1) < 4.0 / np.sqrt(z[:, 1:].size)
    cross = np.mean(z[1:] * z[:-1])
    assert abs(cross) < 4.0 / np.sqrt(z[1:].size)
    # the sum over a path is N(0, T) per path
    ks_T = scipy.stats.kstest(dW.sum(axis=1) / np.sqrt(scenario.T), "norm")
    assert ks_T.pvalue > 1e-3, ks_T


def test_result_is_a_frozen_snapshot():
    r = engine.simulate(_noisy(n_paths=8))
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.n_paths_used = 0


TRUST = ("ms_disagreement_ci", "component_error_ci", "mean_gain_ci", "disagreement_tail_index",
         "component_tail_index", "disagreement_top_share", "final_disagreement",
         "max_input_norm", "ms_disagreement_by_group", "n_paths_by_group")


@pytest.mark.parametrize("n_paths", [300, EXACT_QUANTILE_MAX_PATHS + 200])
def test_simulate_is_the_last_result_of_simulate_iter(n_paths):
    """simulate() builds only the final result; it must be simulate_iter's last one, bit for
    bit, over several batches (exact and histogram quantiles)."""
    scenario = _noisy(n_paths=n_paths, n_sample_paths=5)
    results = list(engine.simulate_iter(scenario, partial_quantiles=False))
    assert len(results) > 1 and results[-1].complete
    direct = engine.simulate(scenario)
    assert direct.complete and not direct.cancelled
    _assert_identical(direct, results[-1], ARRAYS + TRUST)
    assert direct.n_paths_done == results[-1].n_paths_done == n_paths


def test_batch_sizes_share_blocks_evenly_and_skip_the_ramp_when_nobody_watches():
    """Batches hold a multiple of the threads' count of blocks (only the last may hold fewer),
    so no worker waits for another's extra block; without a reader of partial results or
    progress (simulate()) the first batch is already the largest. The numbers do not depend
    on it: the test above compares simulate() with simulate_iter() bit for bit."""
    from engine._simulate import _BatchSizer

    def sizes(sizer, blocks, seconds_per_block):
        out = []
        while blocks:
            size = sizer.next(blocks)
            sizer.observe(size, seconds_per_block * size / sizer.threads)
            out.append(size)
            blocks -= size
        return out

    watched = sizes(_BatchSizer(2, 13), 157, 0.01)
    assert watched[0] == 2 and sum(watched) == 157
    assert all(size % 2 == 0 and size <= 12 for size in watched[:-1])
    assert max(watched) == 12 and watched[1] > watched[0]
    unwatched = sizes(_BatchSizer(2, 13, ramp=False), 157, 10.0)  # slow blocks: still largest
    assert unwatched == [12] * 13 + [1]
    assert sizes(_BatchSizer(1, 7, ramp=False), 20, 0.01) == [7, 7, 6]
