"""Quantile bands beyond EXACT_QUANTILE_MAX_PATHS paths: against np.quantile of the same paths.

The rank error of an estimate q̂ of the level-ℓ quantile of n values v is the distance from ℓ
to the interval [#{v < q̂}/n, #{v ≤ q̂}/n]; the bands must keep it within 1 % (0.01) at 1,001,
10⁴ and 10⁵ paths, on a converged ensemble (every path within 0.1 % of the others, inside one
quarter-octave bin of the former histograms) and on a spread one (the paper's heavy-tailed
directed example). The values are the engine's own per-path |ϑ(T)|² (``final_disagreement``)
or, at every record and for every band, the NumPy reference's on the same increments.
"""

from __future__ import annotations

import numpy as np
import pytest

import engine
from engine import _simulate as sim
from engine import kernels, presets

RANK_TOL = 0.01


def rank_error(estimate: np.ndarray, values: np.ndarray, levels) -> np.ndarray:
    """Rank error of ``estimate`` (len(levels), ...) against ``values`` (P, ...)."""
    values = np.asarray(values)
    out = np.empty(np.shape(estimate))
    for li, level in enumerate(levels):
        below = (values < estimate[li]).mean(axis=0)
        at_most = (values <= estimate[li]).mean(axis=0)
        out[li] = np.maximum(below - level, 0.0) + np.maximum(level - at_most, 0.0)
    return out


def _converged(n_paths: int) -> engine.Scenario:
    """The default scenario with a hundredth of the noise: |ϑ(T)|² within 0.1 % across paths."""
    return engine.Scenario(T=0.3, dt=1e-3, n_paths=n_paths, noise_scale=0.01, seed=4,
                           record_every=50, n_sample_paths=0)


def _spread(n_paths: int) -> engine.Scenario:
    """The paper's directed example (C22 = 6.5), Euler: values over decades."""
    return presets.paper_directed(n_paths=n_paths, T=0.1, dt=1e-3, record_every=5,
                                  scheme="euler", n_sample_paths=0, seed=17)


@pytest.mark.parametrize("make", [_converged, _spread], ids=["converged", "spread"])
@pytest.mark.parametrize("n_paths", [1001, 10_000, 100_000])
def test_final_disagreement_quantiles_rank_error(make, n_paths):
    """|ϑ(T)|² bands at T within 1 % rank error of the paths' own values."""
    result = engine.simulate(make(n_paths))
    values = result.final_disagreement[np.isfinite(result.final_disagreement)]
    assert values.size == result.n_paths_used > 0.9 * n_paths
    estimate = result.disagreement_quantiles[:, -1]
    err = rank_error(estimate, values, engine.QUANTILE_LEVELS)
    assert err.max() <= RANK_TOL, (err, estimate, np.quantile(values, engine.QUANTILE_LEVELS))
    if make is _converged:  # the case the quarter-octave bins could not resolve
        want = np.quantile(values, engine.QUANTILE_LEVELS)
        assert (want[2] - want[0]) / want[1] < 1e-3
        assert np.all(np.diff(estimate) > 0.0)
        assert result.quantile_resolution_decades < 1e-3  # the old bins: 0.097
    assert np.all(estimate[0] <= estimate[1]) and np.all(estimate[1] <= estimate[2])


@pytest.mark.parametrize("make", [_converged, _spread], ids=["converged", "spread"])
def test_every_band_at_every_record_against_the_reference(make, reference):
    """2,000 paths: every band (|ϑ|², the components, the gains) at every record within 1 %
    rank error of the NumPy reference's values on the engine's increments."""
    n_paths = 2000
    scenario = make(n_paths)
    result = engine.simulate(scenario)
    ref = reference.run(scenario, engine.brownian_increments(scenario, np.arange(n_paths)))
    stats = reference.statistics(ref)
    assert result.n_paths_used == int((ref.diverged_step < 0).sum())
    for band, per_path in (("disagreement_quantiles", "disagreement"),
                           ("component_error_quantiles", "component"),
                           ("gain_quantiles", "gain")):
        estimate = getattr(result, band)
        values = stats[per_path]
        assert estimate.shape == (3,) + values.shape[1:], band
        err = rank_error(estimate, values, engine.QUANTILE_LEVELS)
        spread = values.max(axis=0) > values.min(axis=0)  # t = 0: every path alike
        assert err[:, spread].max() <= RANK_TOL, (band, err.max())
        np.testing.assert_allclose(estimate[:, ~spread], np.broadcast_to(
            values.min(axis=0)[~spread], estimate[:, ~spread].shape), rtol=1e-12)


def test_window_histogram_counts_equal_numpy():
    """The kernel's bin of every value equals one computed in NumPy from the bits (values on
    bin edges, below and above the window, zero, a partly used block, shifts 0 to 40)."""
    rng = np.random.default_rng(5)
    R, q, L, blocks, W = 3, 4, 16, 5, 64
    traces = rng.lognormal(0.0, 1.0, size=(blocks, R, q, L))
    traces[0, 0, 0, :4] = 0.0
    low = sim._value_to_key(rng.uniform(0.3, 1.0, size=(R, q)))
    shift = np.array([[0, 20, 40, 44]] * R, dtype=np.int64)
    traces[1, :, :, 3] = sim._key_to_value(low + (5 << shift))  # exactly on an edge
    ok = np.ones(blocks * L, dtype=bool)
    ok[-5:] = False
    ok[7] = False
    counts = np.zeros((R, q, W + 2), dtype=np.int32)
    kernels.accumulate_window_histogram(traces, ok, 0, R, low, shift, counts)
    used = traces.transpose(1, 2, 0, 3).reshape(R, q, -1)[:, :, ok]
    for r in range(R):
        for j in range(q):
            keys = used[r, j].view(np.int64)  # values ≥ 0: the key is the bits
            index = np.clip((keys - low[r, j]) // (2 ** int(shift[r, j])) + 1, 0, W + 1)
            assert np.array_equal(counts[r, j], np.bincount(index, minlength=W + 2)), (r, j)
    assert counts[:, 3, 1:-1].sum() > 0 and counts[:, 0, 0].sum() > 0


def test_quantile_memory_does_not_grow_with_paths():
    """The pilot keeps at most ceil(QUANTILE_PILOT_PATHS / lanes) blocks; the bins are fixed."""
    fine = sim._FineQuantiles(R=7, q=3, lanes=64, n_blocks=10_000)
    assert fine.values.shape == (7, 3, 1024)
    assert fine.counts.shape == (7, 3, sim.FINE_BINS + 2)
    assert sim._FineQuantiles(R=7, q=3, lanes=64, n_blocks=10).values.shape == (7, 3, 640)
