"""How far the numbers can be trusted: intervals, heavy tails, exact moments, the step check.

References are independent of the engine's online statistics: plain NumPy over the kept sample
paths (same paths, same increments), closed forms, the moment equation integrated by
``solve_ivp``, and coverage over many seeds.
"""

from __future__ import annotations

import math
import warnings

import numba
import numpy as np
import pytest
import scipy.stats
from scipy.integrate import solve_ivp

import engine
from engine import _simulate as simulate_module
from engine import _stats, presets

TRUST_ARRAYS = ("ms_disagreement_ci", "component_error_ci", "mean_gain_ci",
                "disagreement_tail_index", "component_tail_index", "disagreement_top_share",
                "component_top_share", "disagreement_heavy_tailed", "component_heavy_tailed",
                "ms_disagreement_by_group", "n_paths_by_group")


def _numpy_interval(values: np.ndarray, nonnegative: bool) -> np.ndarray:
    """(2, ...) Hall's skewness-corrected interval over axis 0 of per-path values, written from
    the formulas (P. Hall, JRSS B 54(1), 1992, and the γ² part of the n⁻¹ Edgeworth term) with
    NumPy's and SciPy's own moments: T = √n(v̄ − μ)/s, g(T) = T + aT² + a²T³/3 + b,
    a = γ/(3√n), b = γ/(6√n), the interval v̄ − g⁻¹(±c) s/√n."""
    n = values.shape[0]
    mean = values.mean(axis=0)
    s = values.std(axis=0, ddof=1)
    with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # constant columns: NaN, set to 0
        gamma = np.nan_to_num(scipy.stats.skew(values, axis=0, bias=True))
    gamma = np.where(s > 1e-12 * np.abs(mean), gamma, 0.0)  # constant columns: no skew
    z = scipy.stats.norm.ppf(0.975)
    c = scipy.stats.t.ppf(0.975, n - 1) + gamma ** 2 * z * (z ** 4 + 2 * z ** 2 - 3) / (18 * n)
    a, b = gamma / (3 * math.sqrt(n)), gamma / (6 * math.sqrt(n))
    ends = []
    for x in (c, -c):
        with np.errstate(invalid="ignore", divide="ignore"):
            root = (np.cbrt(1 + 3 * a * (x - b)) - 1) / a
        ends.append(np.where(a != 0, root, x - b))
    low, high = mean - ends[0] * s / math.sqrt(n), mean - ends[1] * s / math.sqrt(n)
    low = np.maximum(low, 0.0) if nonnegative else low
    return np.stack([low, high])


# ---- intervals against NumPy on the same paths ---------------------------------------------


@pytest.mark.parametrize(("scheme", "noise"), [("euler", "common"), ("implicit", "independent")])
def test_intervals_equal_numpy_over_the_sample_paths(scheme, noise):
    """All 50 paths kept as sample paths (two or more blocks, merged by Chan's and Pébay's
    updates): the intervals must equal Hall's interval computed by NumPy from those paths'
    states."""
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
    # the plotted curve lies inside, and the skew of squared errors lengthens the upper side
    low, high = result.ms_disagreement_ci
    assert np.all(low[1:] < result.ms_disagreement[1:])
    assert np.all(result.ms_disagreement[1:] < high[1:])
    upper, lower = high - result.ms_disagreement, result.ms_disagreement - low
    assert np.mean(upper[1:] > lower[1:]) > 0.9
    assert np.all(result.mean_gain_ci[0] <= result.mean_gain)
    assert np.all(result.mean_gain <= result.mean_gain_ci[1])
    assert np.all(result.mean_gain_ci[1, 1:] > result.mean_gain_ci[0, 1:])   # gains do spread


def test_intervals_equal_numpy_beyond_the_exact_quantile_paths():
    """1,200 paths (above EXACT_QUANTILE_MAX_PATHS: the per-path traces are a batch buffer, not
    the kept bands), all kept as sample paths through the private ``n_sample`` knob: the
    third moments summed batch by batch still give NumPy's Hall interval (seed 11)."""
    import collections

    scenario = _frozen_gains(noise="independent", T=0.5, n_paths=1200, seed=11)
    assert scenario.n_paths > simulate_module.EXACT_QUANTILE_MAX_PATHS
    flag = np.zeros(1, dtype=np.uint8)
    result = collections.deque(simulate_module._simulate_iter(
        scenario, None, None, False, flag, "normal", n_sample=1200, every_batch=False),
        maxlen=1)[0]
    x = result.sample_x
    theta2 = ((x - x.mean(axis=2, keepdims=True)) ** 2).sum(axis=(2, 3))
    component = ((x - x[:, :, :1, :]) ** 2).sum(axis=2)
    for name, values in (("ms_disagreement_ci", theta2), ("component_error_ci", component)):
        reference = _numpy_interval(values, True)
        scale = np.abs(reference).max(axis=0, keepdims=True) + 1e-300
        assert np.allclose(getattr(result, name) / scale, reference / scale, rtol=0,
                           atol=1e-12), name


def test_gains_beyond_the_banded_agents_keep_the_t_interval():
    """10 agents: the traces hold the gains of the first 8 (MAX_BANDED_AGENTS), whose
    intervals are Hall's; agents 8 and 9 have no per-path values to skew-correct and keep the
    Student-t interval, both against NumPy over all 40 paths kept as sample paths (seed 2)."""
    scenario = engine.Scenario(adjacency=engine.graphs.ring_graph(10), protocol="undirected",
                               n_paths=40, n_sample_paths=40, T=0.3, record_every=10,
                               scheme="euler", seed=2)
    assert simulate_module.MAX_BANDED_AGENTS == 8
    result = engine.simulate(scenario)
    gains = result.sample_gain                                       # (P, R, N)
    hall = _numpy_interval(gains, False)
    mean, s = gains.mean(axis=0), gains.std(axis=0, ddof=1)
    half = scipy.stats.t.ppf(0.975, 39) * s / math.sqrt(40)
    student = np.stack([mean - half, mean + half])
    got = result.mean_gain_ci
    scale = np.abs(mean) + 1e-300
    assert np.allclose(got[:, :, :8] / scale[:, :8], hall[:, :, :8] / scale[:, :8], atol=1e-12)
    assert np.allclose(got[:, :, 8:] / scale[:, 8:], student[:, :, 8:] / scale[:, 8:],
                       atol=1e-12)
    assert not np.allclose(hall[:, -1, :8], student[:, -1, :8], rtol=1e-3)   # skew matters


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


def interval_coverage(noise: str, seeds) -> tuple[np.ndarray, np.ndarray]:
    """(t, coverage (R, 1 + n)): the share of ``seeds`` (one run of 100 paths each, T = 4, a
    record every 0.05) whose ``ms_disagreement_ci`` and ``component_error_ci`` contain the
    exact E|ϑ|² and Σ_i E(x_ik − x_1k)² (moment equation) at each record. Euler's weak bias at
    dt = 1e-3 is under 0.5 % of the value, against half-widths of 7–40 %."""
    scenario = _frozen_gains(noise=noise, T=4.0)
    exact = None
    covered = []
    for seed in seeds:
        result = engine.simulate(scenario.replace(seed=seed))
        if exact is None:
            exact = np.column_stack([
                engine.exact_second_moment(scenario, result.t),
                engine.exact_second_moment(scenario, result.t, quantity="component_error")])
        ci = np.concatenate([result.ms_disagreement_ci[:, :, None], result.component_error_ci],
                            axis=2)
        covered.append((ci[0] <= exact) & (exact <= ci[1]))
    return result.t, np.mean(covered, axis=0)


@pytest.mark.parametrize("noise", ["common", "independent"])
def test_intervals_cover_the_exact_second_moment(noise):
    """300 seeds (2000–2299), 100 paths: at every record with t > 0 (at t = 0 every path is
    x(0)), E|ϑ|² and both component curves are covered in 90–99 % of the seeds (the band is
    ±3 standard errors of a 300-seed share), and 94–96.5 % on average over the records. The
    Student-t interval fails it (measured: down to 86.0 % common, 89.3 % independent, on the
    first component's curve)."""
    t, coverage = interval_coverage(noise, range(2000, 2300))
    assert t[-1] == pytest.approx(4.0) and t.size == 81
    late = coverage[1:]
    assert np.all((late >= 0.90) & (late <= 0.99)), (late.min(axis=0), late.max(axis=0))
    assert np.all((late.mean(axis=0) >= 0.94) & (late.mean(axis=0) <= 0.965)), late.mean(axis=0)


@pytest.mark.slow
@pytest.mark.parametrize("noise", ["common", "independent"])
def test_intervals_cover_at_every_record_over_2000_seeds(noise):
    """The promise of docs/TRUST.md: 93–97 % at every record (t = 0.05 … 4) with 100 paths,
    over 2,000 seeds (0–1999; the standard error of a share is 0.5 %). Measured 94.25–96.45 %
    (common) and 94.25–96.35 % (independent); the t interval covered 89.0 % (common, first
    component, t = 3.8) and 90.3 % (independent, t = 4) on the first 1,000 of these seeds."""
    _, coverage = interval_coverage(noise, range(2000))
    late = coverage[1:]
    assert np.all((late >= 0.93) & (late <= 0.97)), (late.min(axis=0), late.max(axis=0))


def test_third_moments_merge_to_those_of_the_whole_sample():
    """Blocks of uneven sizes (one of a single value, an empty one), merged in order with
    Pébay's update, give the count, mean and centred sums of squares and cubes of the whole
    sample; the kernel's per-block cubes equal NumPy's; and the interval of values without
    skew is the t interval (seed 5)."""
    rng = np.random.default_rng(5)
    values = rng.lognormal(0.0, 1.0, size=(257, 3, 2))
    values[:, 0, 0] = 7.0 + rng.normal(0, 1e-9, 257)      # nearly constant: no spurious skew
    moments = _stats.RunningMoments((3, 2), third=True)
    for chunk in np.split(np.arange(257), [1, 1, 40, 41, 200]):
        part = values[chunk]
        if part.shape[0] == 0:
            continue
        mean = part.mean(axis=0)
        moments.merge(part.shape[0], mean, ((part - mean) ** 2).sum(axis=0),
                      ((part - mean) ** 3).sum(axis=0))
    dev = values - values.mean(axis=0)
    assert moments.count == 257
    assert np.allclose(moments.mean, values.mean(axis=0), rtol=1e-13)
    assert np.allclose(moments.m2, (dev ** 2).sum(axis=0), rtol=1e-11)
    assert np.allclose(moments.m3[:, 1], (dev ** 3).sum(axis=0)[:, 1], rtol=1e-10)
    assert np.allclose(moments.m3[1:], (dev ** 3).sum(axis=0)[1:], rtol=1e-10)
    got = moments.interval(True)
    assert np.allclose(got, _numpy_interval(values, True), rtol=1e-9)
    assert np.abs(_stats.skewness(257, moments.m2, moments.m3)[0, 0]) < 0.5
    # a block's cubes from the traces layout (B, R, q, L), some lanes left out
    traces = rng.lognormal(size=(3, 4, 5, 16))
    ok = rng.random(48) < 0.7
    mask = ok.reshape(3, 1, 1, 16)
    means = np.where(mask, traces, 0).sum(axis=-1)[:, :, 1:4] / mask.sum(axis=-1)[:, :, :1]
    cubes = _stats.block_third_moments(traces, ok, means, 1)
    want = (np.where(mask, traces[:, :, 1:4] - means[..., None], 0.0) ** 3).sum(axis=-1)
    assert np.allclose(cubes, want, rtol=1e-12)
    # no skew: the t interval; skewed: longer above
    sym = np.array([-1.0, 0.0, 1.0] * 10)
    mean, m2 = sym.mean(), ((sym - sym.mean()) ** 2).sum()
    low, high = _stats.skewed_interval(30, np.array(mean), np.array(m2), np.array(0.0), False)
    half = scipy.stats.t.ppf(0.975, 29) * sym.std(ddof=1) / math.sqrt(30)
    assert low == pytest.approx(mean - half, abs=1e-15) and high == pytest.approx(half)
    skewed = values[:, 2, 1]
    low, high = _numpy_interval(skewed, False)
    assert high - skewed.mean() > 1.2 * (skewed.mean() - low)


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


def _weak_case(dt: float) -> engine.Scenario:
    """The case of issue 18: 5 agents, an oscillator A = [[0, 1], [−1, −0.1]] with
    C = diag(0.2, 0.5), undirected protocol with Γ = 0 (a linear closed loop), x(0) fixed,
    T = 4, Euler."""
    x0 = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.5], [0.5, -1.0], [0.2, 0.3]])
    return engine.Scenario(A=[[0.0, 1.0], [-1.0, -0.1]], B=[[0.0], [1.0]],
                           C=np.diag([0.2, 0.5]), adjacency=engine.graphs.ring_graph(5),
                           protocol="undirected", Gamma=np.zeros((2, 2)), c0=1.0, x0=x0, T=4.0,
                           dt=dt, scheme="euler", seed=3)


def _euler_weak_error(scenario: engine.Scenario, t: np.ndarray, reference) -> float:
    """max over the times t (> 0) of |E_h|ϑ|² / E|ϑ|² − 1|, where E_h is the Euler scheme's own
    second moment, exact by the recursion M ← (I + h𝒜) M (I + h𝒜)ᵀ + h Σ_l 𝒞_l M 𝒞_lᵀ (𝒜 read
    off the NumPy reference closed loop, as in _moment_ode_reference), and E the SDE's
    (engine.exact_second_moment, itself held to the moment ODE above)."""
    N, n, h = scenario.n_agents, scenario.n_states, scenario.dt
    gains = engine.protocol_gains(scenario)
    basis = np.eye(N * n).reshape(N * n, N, n)
    c = np.broadcast_to(np.asarray(scenario.c0, float), (N * n, N)).copy()
    f, *_ = reference.closed_loop(basis, c, 0.0, A=scenario.A, B=scenario.B, K=gains.K,
                                  P=gains.P, Gamma=gains.Gamma, W=scenario.adjacency,
                                  protocol=scenario.protocol, gamma=0.0, mu=1.0, k1=1.0, k2=1.0)
    step = np.eye(N * n) + h * f.reshape(N * n, N * n).T
    noise = np.kron(np.eye(N), scenario.noise_matrix)          # one common w
    x0 = scenario.initial_state().ravel()
    M = np.outer(x0, x0)
    wanted = set(np.rint(t / h).astype(int).tolist())
    scheme = {}
    for k in range(int(max(wanted)) + 1):
        if k in wanted:
            Mk = M.reshape(N, n, N, n)
            scheme[k] = np.einsum("iaia->", Mk) - np.einsum("iaja->", Mk) / N
        M = step @ M @ step.T + h * noise @ M @ noise.T
    k = np.rint(t / h).astype(int)
    exact = engine.exact_second_moment(scenario, k * h)
    ratio = np.array([scheme[i] for i in k]) / exact
    return float(np.max(np.abs(ratio[k > 0] - 1.0)))


def test_check_step_estimates_the_weak_error_of_the_exact_moment(reference):
    """Euler's true weak error of E|ϑ|² on the issue's case is known exactly at every dt (its
    own moment recursion against the SDE's): 8.4 / 5.7 / 4.35 / 2.9 / 2.2 / 1.5 / 0.75 % at
    dt = 0.06 … 0.005. With 2,000 paths the check must say "too large" wherever it exceeds
    5 % and "fine" wherever it is below 2.5 %, and its Richardson estimate must match it
    within 3 standard errors + 10 % (measured 8.42 ± 0.27 % at dt = 0.06). The raw difference
    between dt and dt/2, which the check used to judge, is half of it."""
    rtol = 0.05
    judged = {"too large": 0, "fine": 0}
    for dt in (0.06, 0.04, 0.03, 0.02, 0.015, 0.01, 0.005):
        check = engine.check_step(_weak_case(dt), n_paths=2000, rtol=rtol)
        true = _euler_weak_error(_weak_case(dt), check.t, reference)
        assert abs(check.weak_error - true) <= 3 * check.weak_error_se + 0.1 * true, \
            (dt, check.weak_error, check.weak_error_se, true)
        assert check.disagreement_change.max() < 0.6 * true            # d ≈ e/2
        assert np.all(check.gain_error == 0.0)                         # Γ = 0: c ≡ c(0)
        if true > rtol:
            judged["too large"] += 1
            assert not check.ok and check.message.startswith("dt is too large ("), dt
            assert check.suggested_dt < dt and check.suggested_dt_checked
            assert _euler_weak_error(_weak_case(check.suggested_dt), check.t, reference) < rtol
        elif true < rtol / 2:
            judged["fine"] += 1
            assert check.ok and check.message.startswith("dt looks fine ("), dt
            assert check.suggested_dt is None and len(check.tried) == 1
    assert judged == {"too large": 2, "fine": 3}


def test_check_step_never_suggests_a_step_that_failed():
    """dx = −100 x dt (+ a little noise), Euler: |1 − 100h| > 1 for h > 0.02, so every path
    diverges at dt = 0.05 and at dt/2 = 0.025 (T = 20). The check must not suggest 0.025:
    it goes on down (0.02, where |1 − 100h| = 1 and E|ϑ|² does not decay, fails too) and
    suggests only a step below every failed one, checked or said not to be."""
    scenario = engine.Scenario(A=[[-100.0]], B=[[1.0]], C=[[0.1]],
                               adjacency=engine.graphs.ring_graph(3), protocol="none",
                               x0=[[1.0], [0.2], [-0.7]], T=20.0, dt=0.05, scheme="euler")
    check = engine.check_step(scenario, n_paths=16)
    assert not check.ok and check.message.startswith("dt is too large (")
    assert check.n_diverged_coarse == check.n_diverged_fine == 16
    assert math.isnan(check.weak_error)
    assert "16 of 16 paths diverge" in check.message
    assert check.suggested_scheme == "implicit"
    tried = [trial.dt for trial in check.tried]
    assert tried[0] == 0.05 and len(tried) >= 2 and 0.025 not in tried[1:]
    failed = [trial.dt for trial in check.tried if not trial.passed]
    assert check.suggested_dt < min(failed)
    assert check.tried[-1].passed == check.suggested_dt_checked
    if not check.suggested_dt_checked:
        assert "not checked" in check.message and f"dt ≤ {check.suggested_dt:g}" in check.message
    assert len(check.tried) <= 5
    work = sum(3 * 3 * 16 * round(20.0 / t) for t in tried)
    assert work <= engine._checks.check_work(scenario, 16)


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


if __name__ == "__main__":  # the coverage table of docs/TRUST.md
    import sys

    n_seeds = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
    for noise in ("common", "independent"):
        t, coverage = interval_coverage(noise, range(n_seeds))
        print(f"noise {noise!r}, {n_seeds} seeds, 100 paths: coverage of E|θ|², components 1, 2")
        for r in [*range(1, t.size, 4), t.size - 1]:
            print(f"  t = {t[r]:4.2f}: " + "  ".join(f"{c:.3f}" for c in coverage[r]))
        late = coverage[1:]
        print(f"  every t > 0: min {late.min(axis=0)}, max {late.max(axis=0)}, "
              f"mean {late.mean(axis=0).round(4)}")


def test_smaller_steps_are_checked_whatever_record_every_the_user_set():
    """The user's record_every = 1 fits dt = 0.05 (401 records) but not dt = 1e-4 (200,001
    records, above the engine's limit): the check must run the smaller step with its own
    recording instead of refusing the user's."""
    scenario = engine.Scenario(A=[[-1.0]], B=[[1.0]], C=[[0.1]],
                               adjacency=engine.graphs.ring_graph(3), protocol="none",
                               x0=[[1.0], [0.2], [-0.7]], T=20.0, dt=0.05, scheme="euler",
                               record_every=1)
    with pytest.raises(engine.ScenarioError):
        scenario.replace(dt=1e-4)  # the premise
    assert engine._checks._work(scenario, 1e-4, 16) == 3 * 3 * 16 * 200_000
    pair = engine._checks._compare(scenario, 1e-4, 16, 0.05, 2.0)
    assert pair.trial.dt == 1e-4 and math.isfinite(pair.trial.weak_error)
