"""How far the numbers can be trusted: intervals, heavy tails, exact moments, the step check.

References are independent of the engine's online statistics: plain NumPy over the kept sample
paths (same paths, same increments), closed forms, the moment equation integrated by
``solve_ivp``, and coverage over many seeds.
"""

from __future__ import annotations

import importlib
import math

import numba
import numpy as np
import pytest
import scipy.stats
from scipy.integrate import solve_ivp

import engine
from engine import _stats, presets

simulate_module = importlib.import_module("engine.simulate")

TRUST_ARRAYS = ("ms_disagreement_ci", "component_error_ci", "mean_gain_ci",
                "disagreement_tail_index", "component_tail_index", "disagreement_top_share",
                "component_top_share", "disagreement_heavy_tailed", "component_heavy_tailed",
                "ms_disagreement_by_group", "n_paths_by_group")


def _numpy_interval(values: np.ndarray, nonnegative: bool) -> np.ndarray:
    """(2, ...) t-interval over axis 0 of per-path values, written from the textbook formula."""
    n = values.shape[0]
    mean = values.mean(axis=0)
    half = scipy.stats.t.ppf(0.975, n - 1) * values.std(axis=0, ddof=1) / math.sqrt(n)
    low = np.maximum(mean - half, 0.0) if nonnegative else mean - half
    return np.stack([low, mean + half])


# ---- intervals against NumPy on the same paths ---------------------------------------------


@pytest.mark.parametrize(("scheme", "noise"), [("euler", "common"), ("implicit", "independent")])
def test_intervals_equal_numpy_over_the_sample_paths(scheme, noise):
    """All 50 paths kept as sample paths (two or more blocks, merged by Chan's update): the
    intervals must equal the t-interval computed by NumPy from those paths' states."""
    scenario = presets.paper_directed(T=0.3, record_every=10, n_paths=50, n_sample_paths=50,
                                      scheme=scheme, noise=noise, seed=3)
    assert math.ceil(50 / simulate_module.block_lanes(scenario)) >= 2
    result = engine.simulate(scenario)
    assert result.n_paths_used == 50
    x = result.sample_x                                            # (P, R, N, n)
    theta2 = ((x - x.mean(axis=2, keepdims=True)) ** 2).sum(axis=(2, 3))
    component = ((x - x[:, :, :1, :]) ** 2).sum(axis=2)          # (P, R, n)
    expected = {"ms_disagreement_ci": _numpy_interval(theta2, True),
                "component_error_ci": _numpy_interval(component, True),
                "mean_gain_ci": _numpy_interval(result.sample_gain, False)}
    for name, reference in expected.items():
        got = getattr(result, name)
        assert got.shape == reference.shape, name
        scale = np.abs(reference).max(axis=0, keepdims=True) + 1e-300
        assert np.allclose(got / scale, reference / scale, rtol=0, atol=1e-12), name
    # the centre is the plotted curve: [max(m − h, 0), m + h]
    half = result.ms_disagreement_ci[1] - result.ms_disagreement
    assert np.all(half[1:] > 0)
    assert np.allclose(result.ms_disagreement_ci[0],
                       np.maximum(result.ms_disagreement - half, 0.0), rtol=1e-14, atol=0)
    assert np.all(result.mean_gain_ci[0] <= result.mean_gain)
    assert np.all(result.mean_gain <= result.mean_gain_ci[1])
    assert np.all(result.mean_gain_ci[1, 1:] > result.mean_gain_ci[0, 1:])   # gains do spread


def test_constant_values_have_intervals_of_rounding_width():
    """Protocol 'none': c_i ≡ c_i(0) = 0.3 on every path, and at t = 0 every path has the same
    |ϑ|². Block-centred sums of squares leave a width at the rounding of the mean (≤ 1e-13
    relative); the formula Σv² − (Σv)²/n would leave about √ε ≈ 1e-8 of the value."""
    scenario = presets.paper_directed(protocol="none", T=0.2, record_every=10, n_paths=70,
                                      c0=0.3, seed=2)
    result = engine.simulate(scenario)
    assert np.all(np.abs(result.mean_gain_ci - 0.3) <= 1e-13 * 0.3)
    width0 = np.diff(result.ms_disagreement_ci[:, 0])[0]
    assert 0.0 <= width0 <= 1e-13 * result.ms_disagreement[0]
    assert np.all(np.diff(result.ms_disagreement_ci[:, 1:], axis=0) > 1e-6)


@pytest.mark.parametrize("n_paths", [37, simulate_module.EXACT_QUANTILE_MAX_PATHS + 200])
def test_new_statistics_do_not_depend_on_the_thread_count(n_paths, restore_threads):
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.fail("the reproducibility suite needs numba to allow 2 threads")
    scenario = presets.paper_directed(T=0.3, dt=1e-3, record_every=10, n_paths=n_paths,
                                      scheme="euler")
    numba.set_num_threads(1)
    one = engine.simulate(scenario)
    numba.set_num_threads(2)
    two = engine.simulate(scenario)
    for name in TRUST_ARRAYS:
        assert np.array_equal(getattr(one, name), getattr(two, name), equal_nan=True), name
    assert one.tail_k == two.tail_k


def test_partial_results_carry_the_statistics_of_a_run_with_fewer_paths():
    scenario = presets.paper_directed(T=0.3, record_every=10, n_paths=300, scheme="euler")
    partials = list(engine.simulate_iter(scenario))
    assert len(partials) >= 2
    first = partials[0]
    alone = engine.simulate(scenario.replace(n_paths=first.n_paths_used))
    for name in TRUST_ARRAYS:
        if name == "n_paths_by_group":
            continue
        a, b = getattr(first, name), getattr(alone, name)
        assert np.allclose(a, b, rtol=1e-12, atol=0, equal_nan=True), name
    assert first.tail_k == alone.tail_k
    assert np.array_equal(first.n_paths_by_group, alone.n_paths_by_group)


# ---- heavy tails ---------------------------------------------------------------------------


def test_hill_estimates_of_pareto_samples_and_the_running_top_values():
    """Exact Pareto samples (P(V > v) = v^−α): Hill's estimate over the top 100 of 10,000 is
    within 3 standard errors (α/√k) of α; the batch-merged top values equal a full sort."""
    rng = np.random.default_rng(11)
    for alpha in (0.8, 1.5, 4.0):
        v = rng.pareto(alpha, size=(1, 1, 1, 10_000)) + 1.0  # one block (B, R, q, lanes)
        top = _stats.TopValues(101, (1, 1))
        for chunk in np.array_split(np.arange(10_000), 7):
            ok = np.zeros(10_000, bool)
            ok[chunk] = True
            top.add(v, ok)
        assert np.array_equal(top.sorted()[:, 0, 0], np.sort(v[0, 0, 0])[::-1][:101])
        estimate = _stats.hill_tail_index(top.sorted(), 100)[0, 0]
        assert abs(estimate - alpha) < 3 * alpha / 10, (alpha, estimate)
    # many ties, values taken in a shuffled order over uneven batches: still the top of a sort
    tied = rng.integers(0, 40, size=(1, 3, 2, 5_000)).astype(float)
    heap = _stats.TopValues(57, (3, 2))
    for chunk in np.array_split(rng.permutation(5_000), 5):
        ok = np.zeros(5_000, bool)
        ok[chunk] = True
        heap.add(tied, ok)
    want = np.moveaxis(np.sort(tied[0], axis=-1)[..., ::-1][..., :57], -1, 0)
    assert np.array_equal(heap.sorted(), want)
    equal = np.full((11, 1), 2.5)
    assert _stats.hill_tail_index(equal, 10)[0] == np.inf
    few = _stats.TopValues(11, (1, 1))
    few.add(v, np.arange(10_000) < 5)                         # fewer values than kept
    assert np.isnan(_stats.hill_tail_index(few.sorted(), 10)[0, 0])
    assert _stats.heavy_tail_threshold(100) == pytest.approx(2 / (1 + 1.6448536 / 10))


def _at(result: engine.Result, t: float) -> int:
    return int(np.argmin(np.abs(result.t - t)))


#: Seed 7 is the case of the issue; the others show it is not one seed's accident.
HEAVY_SEEDS = (7, 0, 1, 2, 4, 5)


@pytest.mark.parametrize("seed", HEAVY_SEEDS)
def test_the_second_component_of_the_paper_example_is_flagged(seed):
    """2·(−20) + 6.5² > 0: the second component is m.s. unstable alone while almost every path
    decays, so Σ_i (x_i2 − x_12)² is heavy-tailed (a Kesten-type power tail: E|x_2|^m grows
    for m > 1 − 2a/c² ≈ 1.95, i.e. α ≈ 0.97 for its square). Measured for seed 7 at t = 0.5
    (2,000 paths, Euler): mean 4.2e-5, median 8.2e-7, 90 % quantile 6.2e-6, α̂ = 0.97, the
    largest path holds 90 % of the sum."""
    scenario = presets.paper_directed(T=2.0, scheme="euler", n_paths=2000, seed=seed)
    result = engine.simulate(scenario)
    assert result.tail_k == 44
    r = _at(result, 0.5)
    window = (result.t >= 0.4) & (result.t <= 0.6)
    later = result.t >= 0.25
    flags = result.component_heavy_tailed[:, 1]
    if seed == 7:
        assert flags[r]
        assert result.ms_component_error[r, 1] > 20 * result.component_error_quantiles[1, r, 1]
        assert result.component_tail_index[r, 1] < 1.2
        assert result.component_top_share[r, 1] > 0.5
    assert flags[window].mean() >= 0.8
    assert flags[later].mean() >= 0.9
    # the first component (no noise of its own) and |ϑ|² (dominated by it) are not flagged
    assert not result.component_heavy_tailed[:, 0].any()
    assert not result.disagreement_heavy_tailed.any()


@pytest.mark.parametrize("n_paths", [2000, 100])
def test_the_light_tailed_example_is_never_flagged(n_paths):
    """noise_scale = 0.1: 2·(−20) + 0.65² < 0, the tail index of the square is ~48; mean,
    median and quantiles agree. No record of any quantity may be flagged, over seven seeds,
    with 2,000 paths and with the dashboard's 100 (where Hill's estimate of an
    exponential-type tail is biased towards ln(n/k) ≈ 2.3: the one-sided test absorbs it)."""
    for seed in HEAVY_SEEDS + (3,):
        scenario = presets.paper_directed(T=2.0, scheme="euler", n_paths=n_paths, seed=seed,
                                          noise_scale=0.1)
        result = engine.simulate(scenario)
        r = _at(result, 0.5)
        mean, median = result.ms_component_error[r, 1], result.component_error_quantiles[1, r, 1]
        assert abs(mean / median - 1) < 0.1, (seed, mean, median)
        assert not result.component_heavy_tailed.any(), seed
        assert not result.disagreement_heavy_tailed.any(), seed
        assert np.nanmin(result.component_tail_index[:, 1]) > 1.5


# ---- exact second moments ------------------------------------------------------------------

A_M = np.array([[-1.0, 2.0], [-0.5, -0.3]])
C_M = np.array([[0.5, 0.3], [-0.2, 0.4]])     # does not commute with A_M
X0_M = np.array([[0.2, -0.1], [1.0, 0.5], [-0.6, 1.2], [0.9, -0.8]])


def _frozen_gains(**changes) -> engine.Scenario:
    """Undirected protocol with Γ = 0 (c_i ≡ c_i(0), Σ_i = 1): a linear closed loop with
    control (K from the SARE), on a ring of 4 agents."""
    base = engine.Scenario(A=A_M, B=np.array([[1.0], [0.0]]), C=C_M,
                           adjacency=engine.graphs.ring_graph(4), protocol="undirected",
                           Gamma=np.zeros((2, 2)), c0=[1.0, 0.5, 2.0, 1.5], x0=X0_M, T=0.5,
                           dt=1e-3, n_paths=100, record_every=50, scheme="euler",
                           n_sample_paths=0)
    return base.replace(**changes)


def _moment_ode_reference(scenario: engine.Scenario, t: np.ndarray, reference) -> np.ndarray:
    """M(t) (R, Nn, Nn) by solve_ivp of dM/dt = 𝒜M + M𝒜ᵀ + Σ_l 𝒞_l M 𝒞_lᵀ, with 𝒜 read off the
    NumPy reference closed loop (conftest) applied to unit states, and 𝒞_l written from the
    SDE: agent i's noise C̃ x_i dw (common w) or dw_i (one per agent)."""
    N, n = scenario.n_agents, scenario.n_states
    gains = engine.protocol_gains(scenario)
    basis = np.eye(N * n).reshape(N * n, N, n)
    c = np.broadcast_to(np.asarray(scenario.c0, float), (N * n, N)).copy()
    f, *_ = reference.closed_loop(basis, c, 0.0, A=scenario.A, B=scenario.B, K=gains.K,
                                  P=gains.P, Gamma=gains.Gamma, W=scenario.adjacency,
                                  protocol=scenario.protocol, gamma=0.0, mu=1.0, k1=1.0, k2=1.0)
    drift = f.reshape(N * n, N * n).T                        # column j = f(e_j)
    Ct = scenario.noise_matrix
    if scenario.noise == "common":
        noises = [np.kron(np.eye(N), Ct)]
    else:
        noises = [np.kron(np.diag(np.eye(N)[i]), Ct) for i in range(N)]

    def rhs(_t, m):
        M = m.reshape(N * n, N * n)
        out = drift @ M + M @ drift.T
        for G in noises:
            out += G @ M @ G.T
        return out.ravel()

    x0 = scenario.initial_state().ravel()
    sol = solve_ivp(rhs, (0.0, float(np.max(t))), np.outer(x0, x0).ravel(), t_eval=t,
                    method="DOP853", rtol=1e-11, atol=1e-14)
    return sol.y.T.reshape(-1, N * n, N * n)


def test_exact_moment_of_scalar_geometric_brownian_motion():
    """n = 1, protocol 'none', one w: ϑ_i = x_i − x̄ solves dϑ = aϑ dt + cϑ dw, so
    E|ϑ(t)|² = |ϑ(0)|² e^{(2a + c²) t} and Σ_i E(x_i − x_1)² = Σ_i (x_i − x_1)²(0) e^{(2a+c²)t}."""
    a, c = -1.0, 0.7
    x0 = np.array([[1.0], [0.2], [-0.7]])
    scenario = engine.Scenario(A=[[a]], B=[[1.0]], C=[[c]], adjacency=engine.graphs.ring_graph(3),
                               protocol="none", x0=x0, T=1.0, dt=1e-3)
    t = np.array([0.7, 0.0, 0.1, 1.3])
    growth = np.exp((2 * a + c * c) * t)
    theta0 = ((x0 - x0.mean()) ** 2).sum()
    assert np.allclose(engine.exact_second_moment(scenario, t), theta0 * growth, rtol=1e-12)
    comp = engine.exact_second_moment(scenario, t, quantity="component_error")
    assert np.allclose(comp[:, 0], ((x0 - x0[0]) ** 2).sum() * growth, rtol=1e-12)


@pytest.mark.parametrize("noise", ["common", "independent"])
def test_exact_moment_equals_the_moment_ode_of_the_reference_closed_loop(noise, reference):
    scenario = _frozen_gains(noise=noise)
    t = np.array([0.0, 0.05, 0.2, 0.5])
    M = _moment_ode_reference(scenario, t, reference).reshape(-1, 4, 2, 4, 2)
    N = scenario.n_agents
    theta2 = (np.einsum("riaia->r", M) - np.einsum("riaja->r", M) / N)
    relative = np.empty((t.size, N, 2))
    for i in range(N):
        diag = np.einsum("raa->ra", M[:, i, :, i, :])
        first = np.einsum("raa->ra", M[:, 0, :, 0, :])
        relative[:, i] = diag + first - 2 * np.einsum("raa->ra", M[:, i, :, 0, :])
    assert np.allclose(engine.exact_second_moment(scenario, t), theta2, rtol=1e-8)
    got = engine.exact_second_moment(scenario, t, quantity="relative_error")
    assert np.allclose(got, relative, rtol=1e-8, atol=1e-12)
    assert np.allclose(engine.exact_second_moment(scenario, t, quantity="component_error"),
                       relative.sum(axis=1), rtol=1e-8)
    # the control matters: without it the moments differ
    free = engine.exact_second_moment(scenario.replace(protocol="none"), t)
    assert abs(free[-1] / theta2[-1] - 1) > 0.1


def test_exact_moment_refuses_nonlinear_closed_loops():
    with pytest.raises(engine.EngineError, match="linear closed loop"):
        engine.exact_second_moment(presets.paper_directed(), [0.1])
    with pytest.raises(engine.EngineError, match="Gamma"):
        engine.exact_second_moment(presets.paper_undirected(), [0.1])


@pytest.mark.parametrize("noise", ["common", "independent"])
def test_intervals_cover_the_exact_second_moment(noise):
    """The 95 % interval of E|ϑ|² at t = 0.1, 0.25, 0.5 covers the exact value (moment ODE) in
    90–99 % of 300 independent seeds (100 paths each; measured 94.7/96.3/95.3 % common,
    96.3/94.0/94.3 % independent). Euler's weak bias at dt = 1e-3 is ~1e-3 of the value, far
    inside the half-widths of 5–13 %."""
    scenario = _frozen_gains(noise=noise)
    exact = None
    covered = []
    for seed in range(300):
        result = engine.simulate(scenario.replace(seed=seed))
        if exact is None:
            rows = [_at(result, t) for t in (0.1, 0.25, 0.5)]
            exact = engine.exact_second_moment(scenario, result.t[rows])
        low, high = result.ms_disagreement_ci[:, rows]
        covered.append((low <= exact) & (exact <= high))
        assert not result.disagreement_heavy_tailed[rows].any()
    coverage = np.mean(covered, axis=0)
    assert np.all((coverage >= 0.90) & (coverage <= 0.99)), coverage


# ---- the fitted rate's interval ------------------------------------------------------------


def _gbm(c: float, **changes) -> engine.Scenario:
    base = engine.Scenario(A=[[-1.0]], B=[[1.0]], C=[[c]], adjacency=engine.graphs.ring_graph(3),
                           protocol="none", x0=[[1.0], [0.2], [-0.7]], T=2.0, dt=1e-3,
                           n_paths=100, record_every=50, scheme="euler", n_sample_paths=0)
    return base.replace(**changes)


def _euler_rate(a: float, c: float, h: float) -> float:
    """Euler on dϑ = aϑ dt + cϑ dw: E|ϑ_k|² = |ϑ_0|² ((1 + ah)² + c²h)^k exactly, so the
    scheme's E|ϑ|² decays at exactly −ln((1 + ah)² + c²h)/h."""
    return -math.log((1 + a * h) ** 2 + c * c * h) / h


def test_rate_interval_covers_the_exact_rate():
    """Scalar GBM, Euler: the fitted rate of E|ϑ|² (window [0.5, 2]) against the scheme's exact
    rate. The jackknife interval covers it in 90–99 % of 200 seeds (measured 95.5 %); the
    regression's own standard error, which ignores that every point averages the same paths,
    covers it in only about a quarter of them (measured 25.5 %), so it must not be used."""
    exact = _euler_rate(-1.0, 0.3, 1e-3)
    covered, naive = [], []
    for seed in range(200):
        result = engine.simulate(_gbm(0.3, seed=seed))
        fit = engine.fit_rate(result)
        assert fit.n_groups == 20 and fit.ci == (fit.rate_low, fit.rate_high)
        covered.append(fit.rate_low <= exact <= fit.rate_high)
        mask = result.t >= fit.t_start
        t, y = result.t[mask], np.log(result.ms_disagreement[mask])
        slope, intercept = np.polyfit(t, y, 1)
        assert -slope == pytest.approx(fit.rate, rel=1e-12)
        se = np.sqrt(np.var(y - slope * t - intercept, ddof=2) / ((t - t.mean()) ** 2).sum())
        naive.append(abs(-slope - exact) <= scipy.stats.t.ppf(0.975, t.size - 2) * se)
    assert 0.90 <= np.mean(covered) <= 0.99, np.mean(covered)
    assert np.mean(naive) < 0.5


def test_rate_interval_of_a_heavy_tailed_curve_comes_with_the_flag():
    """c = 1: |ϑ|² is lognormal with log-spread 2c√t = 2.8 at t = 2; 100 paths miss the rare
    large paths that carry the mean, so the fitted rate is biased and its interval covers the
    exact rate in far fewer than 95 % of seeds (measured 68 %) — and most of the fit window is
    flagged heavy-tailed (measured 77 %). The median curve's fit has no interval."""
    exact = _euler_rate(-1.0, 1.0, 1e-3)
    covered, flagged = [], []
    for seed in range(100):
        result = engine.simulate(_gbm(1.0, seed=seed))
        fit = engine.fit_rate(result)
        covered.append(fit.rate_low <= exact <= fit.rate_high)
        flagged.append(result.disagreement_heavy_tailed[result.t >= fit.t_start].mean())
    assert np.mean(covered) < 0.85
    assert np.mean(flagged) > 0.5
    median_fit = engine.fit_rate(result, quantity="median_disagreement")
    assert math.isnan(median_fit.rate_low) and math.isfinite(median_fit.rate)


# ---- the time-step check -------------------------------------------------------------------


@pytest.mark.parametrize(("scheme", "noise"), [("euler", "common"), ("milstein", "independent"),
                                               ("implicit", "common")])
def test_coarse_run_uses_the_pairwise_sums_of_the_fine_increments(scheme, noise, reference):
    """The run at dt with substeps = 2 equals the NumPy reference at dt driven by the pairwise
    sums of the increments that engine.brownian_increments gives the run at dt/2."""
    from engine import _checks

    coarse = presets.paper_directed(T=0.05, dt=1e-3, record_every=5, n_paths=6, scheme=scheme,
                                    noise=noise, seed=4)
    fine = coarse.replace(dt=5e-4, record_every=10)
    dW_fine = engine.brownian_increments(fine, np.arange(6))
    dW = dW_fine[:, 0::2] + dW_fine[:, 1::2]
    ref = reference.run(coarse, dW)
    got = _checks._run(coarse, 2, 6)
    assert np.allclose(got.sample_x, ref.x, rtol=1e-10, atol=1e-12)
    assert np.allclose(got.sample_gain, ref.c, rtol=1e-10)
    # …and not the increments of the plain run at dt
    plain = reference.run(coarse, engine.brownian_increments(coarse, np.arange(6)))
    assert not np.allclose(got.sample_x, plain.x, rtol=1e-3)
    # the fine run is the ordinary one
    assert np.array_equal(_checks._run(fine, 1, 6).sample_x,
                          engine.simulate(fine.replace(n_sample_paths=6)).sample_x)


@pytest.mark.parametrize(("scheme", "order", "low", "high"),
                         [("euler", 0.5, 0.4, 0.65), ("milstein", 1.0, 0.85, 1.15)])
def test_step_difference_shrinks_at_the_strong_order(scheme, order, low, high):
    """Scalar GBM dx = −x dt + x dw (known solution x0·exp(−1.5t + w)): the RMS difference at
    T between dt and dt/2 on the same Brownian paths scales like dt^p (measured slopes 0.52
    Euler, 1.00 Milstein over dt = 0.02 … 0.00125, 256 paths). For Euler its size is known
    too: the coarse step misses ½c²x(ΔW² − h) per step; the two half steps' terms differ by
    c² x δW₁δW₂, so the relative RMS difference is ≈ (c²/2)·√(T·dt) = 0.5·√dt."""
    base = engine.Scenario(A=[[-1.0]], B=[[1.0]], C=[[1.0]], adjacency=engine.graphs.ring_graph(3),
                           protocol="none", x0=[[1.0], [-0.5], [0.3]], T=1.0, dt=0.02,
                           scheme=scheme, seed=5)
    steps = [0.02, 0.01, 0.005, 0.0025, 0.00125]
    checks = [engine.check_step(base.replace(dt=dt), n_paths=256) for dt in steps]
    assert all(c.t[-1] == pytest.approx(1.0) for c in checks)
    differences = [c.state_difference[-1] for c in checks]
    slope = np.polyfit(np.log(steps), np.log(differences), 1)[0]
    assert low <= slope <= high, slope
    if scheme == "euler":
        relative = np.array([c.state_difference[-1] / c.state_scale[-1] for c in checks])
        assert np.all(np.abs(relative / (0.5 * np.sqrt(steps)) - 1) < 0.3), relative
    assert checks[-1].ok and checks[-1].message.startswith("dt looks fine")


def test_the_time_step_too_large_preset_is_told_so():
    """assets/presets/step_too_large.json: explicit Euler at dt = 0.01 on the paper example,
    whose adaptive gains make the drift stiff: 27 of 64 paths overflow at dt, none at dt/2
    (measured), and the survivors differ by 43 %. The check must say dt is too large and
    suggest the implicit scheme."""
    import json
    from pathlib import Path

    spec = json.loads((Path(__file__).parents[2] / "assets/presets/step_too_large.json")
                      .read_text())
    scenario = getattr(presets, spec["base"])(**spec["changes"])
    check = engine.check_step(scenario, n_paths=64)
    assert not check.ok
    assert check.message.startswith("dt is too large (")
    assert "\n" not in check.message
    assert check.n_diverged_coarse > check.n_diverged_fine
    assert check.suggested_scheme == "implicit" and "implicit" in check.message
    assert check.suggested_dt is not None and check.suggested_dt <= scenario.dt / 2
    assert check.difference > check.rtol


def test_the_default_scenario_passes_the_step_check():
    check = engine.check_step(engine.Scenario(), n_paths=32)
    assert check.ok, check.message
    assert check.message.startswith("dt looks fine")
    assert check.suggested_dt is None and check.suggested_scheme is None
    assert 0 < check.difference <= 0.05
    assert check.n_diverged_coarse == check.n_diverged_fine == 0


def test_check_step_refuses_bad_arguments():
    with pytest.raises(engine.EngineError, match="n_paths"):
        engine.check_step(engine.Scenario(), n_paths=1)
    with pytest.raises(engine.EngineError, match="rtol"):
        engine.check_step(engine.Scenario(), rtol=0.0)
