"""Ensemble statistics: consensus on the paper's presets, Theorem 3.2's bound, rate fits, and
the quantile bands (exact up to 1000 paths, log-histogram beyond)."""

from __future__ import annotations

import numpy as np
import pytest

import engine
from engine import presets
from engine._simulate import EXACT_QUANTILE_MAX_PATHS, HIST_WIDTH, quantiles_of_sorted
from engine.result import QUANTILE_LEVELS

QUANTILE_FIELDS = ("disagreement_quantiles", "component_error_quantiles", "gain_quantiles")


@pytest.mark.parametrize("preset", [presets.paper_directed, presets.paper_undirected])
def test_mean_square_consensus_on_paper_presets(preset):
    """40 paths, T = 5 (seed 0). In the paper's example B = [0 1]ᵀ and C = diag(0, 6.5): the
    second component is driven to consensus by the protocol (uncontrolled, 2·(−20) + 6.5² > 0
    would make it mean-square unstable), and the first, noise-free, follows
    ẋ_1 = −0.5 x_1 + 0.1 x_2, so E|ϑ|² ends up decaying like e^{−t}: rate 2·0.5 = 1."""
    scenario = preset(n_paths=40, T=5.0)
    result = engine.simulate(scenario)
    assert result.complete and result.n_paths_used == 40 and result.n_diverged == 0
    dis = result.ms_disagreement
    assert np.all(np.isfinite(dis))
    assert dis[-1] < 1e-2 * dis[0]
    # the controlled, noisy component has collapsed far below the slow one
    rel = result.ms_relative_error[-1]
    assert rel[:, 1].max() < 1e-3 * rel[:, 0].max()
    assert np.all(rel[0] == 0.0)                      # agent 1 against itself
    # every agent approaches agent 1 (mean over the last tenth vs the first tenth)
    R = result.t.size
    early = result.ms_relative_error[: R // 10].mean(axis=0)
    late = result.ms_relative_error[-R // 10:].mean(axis=0)
    assert np.all(late[1:] < 0.05 * early[1:])
    fit = engine.fit_rate(result, t_start=2.5)
    assert 0.9 <= fit.rate <= 1.1, fit
    # adaptive gains never decrease (ċ_i = e^{γt} ξ_iᵀΓξ_i ≥ 0, Γ ⪰ 0)
    assert np.all(np.diff(result.mean_gain, axis=0) >= 0.0)
    assert np.all(result.mean_gain[0] == scenario.c0)


def test_theorem_3_2_bound_holds_in_mean_square():
    """γ = 0.45 lies in the Theorem 3.2 window [1/λmax(P), 3/(2λmax(P))) ≈ [0.380, 0.570) of
    the paper's example; then E|ϑ(t)|² ≤ ms_bound(t). All 50 paths are kept as sample paths,
    so the Monte Carlo standard error comes from the paths themselves (seed 0)."""
    scenario = presets.paper_undirected(gamma=0.45, n_paths=50, n_sample_paths=50, T=5.0)
    report = engine.check_theorems(scenario)
    lo, hi = report.gamma_window
    assert lo <= 0.45 < hi and report.rate_guaranteed
    result = engine.simulate(scenario)
    bound = engine.ms_bound(scenario, result.t)
    assert bound is not None and bound.shape == result.t.shape
    theta = result.sample_x - result.sample_x.mean(axis=2, keepdims=True)
    per_path = (theta ** 2).sum(axis=(2, 3))                    # (50, R)
    assert np.allclose(per_path.mean(axis=0), result.ms_disagreement, rtol=1e-10, atol=0)
    se = per_path.std(axis=0, ddof=1) / np.sqrt(50)
    assert np.all(result.ms_disagreement <= bound + 3.0 * se)
    # at t = 0 the bound dominates |ϑ(0)|² deterministically, and decays at δ = 1/λmax(P)
    assert bound[0] >= result.ms_disagreement[0]
    assert np.allclose(np.log(bound[1:] / bound[0]), -report.delta * result.t[1:], rtol=1e-12)
    # outside the window (the paper's γ = 1 with the correct P) no bound is claimed
    assert engine.ms_bound(presets.paper_undirected(), result.t) is None


@pytest.mark.parametrize("scheme", ["euler", "implicit"])
def test_fit_rate_recovers_exponential_closed_form(scheme):
    """Protocol "none", A = −a I, C = 0: |ϑ(t)|² = |ϑ(0)|² e^{−2at} on every path. The schemes
    give the discrete rates −2 log(1 − ah)/h (Euler) and 2 log(1 + ah)/h (implicit), both
    2a + O(h)."""
    a, h = 1.5, 1e-3
    x0 = np.random.default_rng(8).uniform(-2, 2, (6, 2))
    scenario = engine.Scenario(
        A=-a * np.eye(2), B=np.array([[0.0], [1.0]]), C=np.zeros((2, 2)),
        adjacency=engine.paper.undirected_six(), protocol="none", x0=x0, T=4.0, dt=h,
        n_paths=5, scheme=scheme,
    )
    result = engine.simulate(scenario)
    theta0 = x0 - x0.mean(axis=0)
    discrete = -2 * np.log(1 - a * h) / h if scheme == "euler" else 2 * np.log(1 + a * h) / h
    assert np.allclose(result.ms_disagreement, (theta0 ** 2).sum() * np.exp(-discrete * result.t),
                       rtol=1e-10)
    for quantity in ("ms_disagreement", "median_disagreement"):
        fit = engine.fit_rate(result, quantity=quantity)
        assert fit.rate == pytest.approx(discrete, rel=1e-9)
        assert fit.rate == pytest.approx(2 * a, rel=2e-3)
        assert fit.intercept == pytest.approx(np.log((theta0 ** 2).sum()), rel=1e-9)
        assert fit.t_start == pytest.approx(1.0) and fit.t_end == pytest.approx(4.0)
        assert fit.n_points == np.count_nonzero(result.t >= 1.0)
    window = engine.fit_rate(result, t_start=0.5, t_end=1.5)
    assert window.rate == pytest.approx(discrete, rel=1e-9)
    assert window.n_points == np.count_nonzero((result.t >= 0.5) & (result.t <= 1.5))
    # values at or below the floor are left out: a floor above everything leaves no fit
    empty = engine.fit_rate(result, floor=1e30)
    assert np.isnan(empty.rate) and empty.n_points == 0
    with pytest.raises(ValueError, match="quantity"):
        engine.fit_rate(result, quantity="mean")


def _noisy_scenario(n_paths: int) -> engine.Scenario:
    """Paper's directed example (C22 = 6.5), Euler, short run: a wide spread across paths."""
    return presets.paper_directed(n_paths=n_paths, T=0.1, dt=1e-3, record_every=5,
                                  scheme="euler", n_sample_paths=0, seed=17)


@pytest.mark.parametrize("n_paths", [300, 1200])
def test_quantile_bands_are_ordered(n_paths):
    result = engine.simulate(_noisy_scenario(n_paths))
    for name in QUANTILE_FIELDS:
        q = getattr(result, name)
        assert q.shape[0] == 3 and np.all(np.isfinite(q)), name
        assert np.all(q[0] <= q[1]) and np.all(q[1] <= q[2]), name
    # the spread is real (not a degenerate band) once the noise (C22 = 6.5) has acted on the
    # second component
    q2 = result.component_error_quantiles[:, 1:, 1]
    assert np.all(q2[2] > 3.0 * q2[0])
    if n_paths <= EXACT_QUANTILE_MAX_PATHS:
        # exact quantiles resolve the small spread of the gains too (the histograms' quarter-octave
        # bins cannot: there q10 = q90 is possible after clamping to the exact min/max)
        assert np.all(result.gain_quantiles[2, 1:] > result.gain_quantiles[0, 1:])


def test_histogram_quantiles_within_one_bin_of_exact(reference):
    """1200 paths (> EXACT_QUANTILE_MAX_PATHS): quantiles come from log histograms of a quarter
    octave per bin (≤ log10 1.25 decade). They must lie within one bin width of np.quantile of
    the very same values, recomputed by the NumPy reference on the engine's increments."""
    n_paths = 1200
    assert n_paths > EXACT_QUANTILE_MAX_PATHS
    scenario = _noisy_scenario(n_paths)
    result = engine.simulate(scenario)
    assert HIST_WIDTH == pytest.approx(np.log10(1.25))
    # the pilot's equal-count bins (tests/engine/test_quantiles_large.py) are finer
    assert 0.0 < result.quantile_resolution_decades < HIST_WIDTH
    ref = reference.run(scenario, engine.brownian_increments(scenario, np.arange(n_paths)))
    stats = reference.statistics(ref)
    for name in ("ms_relative_error", "ms_disagreement", "mean_gain"):   # means stay exact
        assert reference.rel(getattr(result, name), stats[name]) < 1e-10, name
    for name in QUANTILE_FIELDS:
        got, want = getattr(result, name), stats[name]
        assert got.shape == want.shape
        positive = want > 0
        assert np.array_equal(got > 0, positive), name
        gap = np.abs(np.log10(got[positive]) - np.log10(want[positive]))
        assert gap.max() <= HIST_WIDTH * (1 + 1e-9), (name, gap.max())
    # at t = 0 all paths agree: the clamp to the exact min/max makes the quantile exact
    assert np.allclose(result.disagreement_quantiles[:, 0], stats["ms_disagreement"][0],
                       rtol=1e-12)
    # with ≤ 1000 paths the same scenario gives np.quantile exactly
    exact = engine.simulate(scenario.replace(n_paths=EXACT_QUANTILE_MAX_PATHS))
    assert exact.quantile_resolution_decades == 0.0
    sub = reference.statistics(
        type(ref)(t=ref.t, x=ref.x[:EXACT_QUANTILE_MAX_PATHS], c=ref.c[:EXACT_QUANTILE_MAX_PATHS],
                  sigma_gain=ref.sigma_gain, input_norm=ref.input_norm,
                  diverged_step=ref.diverged_step[:EXACT_QUANTILE_MAX_PATHS],
                  final_x=ref.final_x))
    for name in QUANTILE_FIELDS:
        assert reference.rel(getattr(exact, name), sub[name]) < 1e-10, name


def test_bit_binning_equals_the_quarter_octave_of_frexp():
    """The histogram kernel finds bins by shifting a double's bits; on 2·10⁵ values spread
    over 90 decades (plus 0, −0, negatives, inf, subnormals, the range's edges and values
    beyond it) it must put every value in the quarter octave that ``np.frexp`` gives
    (v = m·2^e, m in [0.5, 1): bin 1 + 4·(e − 1 + 133) + ⌊8m − 4⌋, clipped), and find the
    exact minimum and maximum. Seed 0."""
    from engine import _simulate as sim
    from engine import kernels
    rng = np.random.default_rng(0)
    v = np.concatenate([10.0 ** rng.uniform(-45, 45, 200_000), -10.0 ** rng.uniform(-5, 5, 99),
                        [0.0, -0.0, -1.0, np.inf, 1e-40, 1e40, 1.0, 1.25, 1.2499999999999998,
                         1e-300, 1e300, 5e-324, 2.2e-308, np.finfo(float).max, 2.0 ** -134,
                         2.0 ** -133, 2.0 ** 133, np.nextafter(2.0 ** 133, 0.0)]])
    rng.shuffle(v)
    traces = v.reshape(1, 1, 1, -1).copy()  # one block of len(v) lanes
    hist = np.zeros((1, 1, sim.N_BINS), np.int32)
    low, high = np.full((1, 1), np.inf), np.full((1, 1), -np.inf)
    kernels.accumulate_log_histogram(traces, np.ones(len(v), bool), 0, 1, hist, low, high,
                                      sim.HIST_KEY0, sim.HIST_SHIFT)
    mantissa, exponent = np.frexp(v)
    with np.errstate(invalid="ignore"):
        index = 1 + 4 * (exponent.astype(np.int64) - 1 - sim.HIST_LOW_EXPONENT) + \
            np.floor(8 * mantissa - 4).astype(np.int64)
    index[v < 2.0 ** sim.HIST_LOW_EXPONENT] = 0
    index[v >= 2.0 ** sim.HIST_HIGH_EXPONENT] = sim.N_BINS - 1
    expected = np.bincount(index, minlength=sim.N_BINS)
    assert expected.shape == (sim.N_BINS,)
    assert np.array_equal(hist[0, 0], expected)
    assert low[0, 0] == v.min() and high[0, 0] == np.inf
    # the edges the quantiles interpolate between are the regular bins' own
    edges = sim._bin_edges()
    inside = (index > 0) & (index < sim.N_BINS - 1)
    assert np.all(edges[index[inside]] <= v[inside])
    assert np.all(v[inside] < edges[index[inside] + 1])
    widths = np.log10(edges[2:-1] / edges[1:-2])
    assert widths.max() == pytest.approx(sim.HIST_WIDTH, rel=1e-12)
    # a second batch, partly unused: counts add, the unused lanes leave no trace
    ok = np.arange(len(v)) % 3 != 0
    kernels.accumulate_log_histogram(traces, ok, 0, 1, hist, low, high,
                                      sim.HIST_KEY0, sim.HIST_SHIFT)
    assert np.array_equal(hist[0, 0], expected + np.bincount(index[ok], minlength=sim.N_BINS))
    fresh_low, fresh_high = np.full((1, 1), np.inf), np.full((1, 1), -np.inf)
    kernels.accumulate_log_histogram(traces, ok, 0, 1, np.zeros_like(hist), fresh_low,
                                      fresh_high, sim.HIST_KEY0, sim.HIST_SHIFT)
    assert fresh_low[0, 0] == v[ok].min() and fresh_high[0, 0] == v[ok].max()


def test_histogram_quantiles_equal_a_cumulative_count_in_numpy():
    """Quantiles read off the histograms (a numba scan from the minimum's bin) equal a plain
    NumPy reading of the same counts: the first bin whose cumulative count reaches ℓ·n (argmax
    of cumsum ≥ target), the share still needed inside it, geometric interpolation between
    its edges, the exact min/max clamp. Random histograms over 40 records × 5 quantities
    (seed 3) of 700 values, so that ℓ·n is a whole count (a cumulative count meeting it
    exactly, before empty bins, must stop the scan), counts packed into a few bins, in one
    bin, or spread; min/max in the outer bins too."""
    from engine import _simulate as sim
    from engine import kernels
    rng = np.random.default_rng(3)
    R, q = 40, 5
    values = 10.0 ** rng.normal(0, 8, (R, q, 1)) * 10.0 ** rng.normal(0, 1, (R, q, 700))
    values[0, 0] = 2.5  # one bin
    values[1, 1, :5] = 0.0  # zeros: bin 0
    values[2, 2, -3:] = 1e45  # beyond the range: the last bin
    values[3, 3] = np.repeat([1.0, 1000.0], 350)  # the median's count is met by the first bin
    traces = np.moveaxis(values, -1, 0)[None].transpose(0, 2, 3, 1).copy()  # (1, R, q, 700)
    hist = np.zeros((R, q, sim.N_BINS), np.int32)
    low, high = np.full((R, q), np.inf), np.full((R, q), -np.inf)
    kernels.accumulate_log_histogram(traces, np.ones(700, bool), 0, R, hist, low, high,
                                      sim.HIST_KEY0, sim.HIST_SHIFT)
    n = 700
    got = sim._quantiles_from_histogram(hist, n, low, high, threads=2)
    edges = sim._bin_edges()
    cum = np.cumsum(hist, axis=-1)
    for level_index, level in enumerate(engine.QUANTILE_LEVELS):
        target = level * n
        idx = np.argmax(cum >= target, axis=-1)
        inside = np.take_along_axis(hist, idx[..., None], axis=-1)[..., 0]
        before = np.take_along_axis(cum, idx[..., None], axis=-1)[..., 0] - inside
        frac = np.clip((target - before) / np.maximum(inside, 1), 0.0, 1.0)
        want = np.clip(edges[idx] * (edges[idx + 1] / edges[idx]) ** frac, low, high)
        assert np.allclose(got[level_index], want, rtol=1e-13, atol=0), level
    assert np.all(got[:, 0, 0] == 2.5)
    assert got[1, 3, 3] == 1.25  # the upper edge of 1's bin, not the lower edge of 1000's
    assert np.all(np.diff(got, axis=0) >= 0)  # levels ascend
    assert np.all(np.isnan(sim._quantiles_from_histogram(hist, 0, low, high)))


@pytest.mark.parametrize("n_paths", [1, 2, 3, 7, 11, 37, 1000])
def test_quantiles_of_sorted_values_equal_numpy_quantile_bit_for_bit(n_paths):
    """The exact bands (≤ 1000 paths) come from one sort per column instead of np.quantile's
    partition; they must be np.quantile's numbers exactly, ties and constant columns included
    (seed 1)."""
    rng = np.random.default_rng(1)
    spread = rng.lognormal(size=(13, 4, n_paths))
    for values in (spread, np.round(spread, 1), np.full((5, 2, n_paths), 2.5)):
        for levels in (QUANTILE_LEVELS, (0.0, 1.0, 0.25, 0.75), tuple(rng.random(5))):
            got = quantiles_of_sorted(np.sort(values, axis=-1), levels)
            assert np.array_equal(got, np.quantile(values, levels, axis=-1)), (n_paths, levels)


@pytest.mark.parametrize("n", [2, 3, 5, 20, 101, 10_001])
@pytest.mark.parametrize("level", [0.9, 0.95, 0.99])
def test_t_quantile_equals_scipy_stats(n, level):
    # engine._stats uses scipy.special (no scipy.stats import at start-up): same numbers
    import scipy.stats

    from engine._stats import t_quantile
    assert t_quantile(n, level) == pytest.approx(scipy.stats.t.ppf(0.5 + level / 2, n - 1),
                                                 rel=1e-12)
    assert np.isnan(t_quantile(1, level))


def test_the_heavy_tail_test_level_is_the_normal_95_percent_point():
    import scipy.stats

    from engine._stats import TAIL_TEST_Z
    assert TAIL_TEST_Z == pytest.approx(scipy.stats.norm.ppf(0.95), rel=1e-12)
