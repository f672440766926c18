"""Convergence and stability of the time-stepping schemes.

* Strong orders of "euler" (≈ 0.5) and "milstein" (≈ 1.0) on a linear SDE with an exact
  solution: protocol "none", A = a·I + ω·J (J skew) and C = s·I commute, so
  x(T) = exp((A − C²/2) T + C W(T)) x(0). The study runs a NumPy Euler/Milstein on the engine's
  own finest increments, summed to the coarser steps (one Brownian path for every dt), and the
  engine is shown to equal that NumPy scheme on its own increments at every dt, so it inherits
  the order. The engine's own errors (each dt with its own increments) are fitted too.
* The ensemble second moment of the uncontrolled system against the moment ODE
  dM/dt = AM + MAᵀ + CMCᵀ, with a tolerance of 4 Monte Carlo standard errors computed from the
  exact fourth moment (Kronecker form of the moment equations).
* The default scheme survives the paper's stiff γ-comparison start where Euler blows up, and
  divergence is reported, with statistics over the surviving paths only.
* The implicit scheme agrees with Euler to O(dt) on a mild case.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

import engine
from engine import presets

# ---- strong order ------------------------------------------------------------------------

A_SO = np.array([[-0.3, 0.5], [-0.5, -0.3]])   # a = −0.3, ω = 0.5
S_SO = 1.2                                      # C = s·I (noise dominates the Euler error)
T_SO = 1.0
LEVELS = np.arange(4, 10)                       # dt = 2^-4 … 2^-9
N_AGENTS_SO = 20                                # independent noise: 20 Brownian motions a path
SEED_SO = 2024


def _order_scenario(k: int, scheme: str, n_paths: int, n_sample: int) -> engine.Scenario:
    x0 = np.random.default_rng(0).uniform(-1.0, 1.0, (N_AGENTS_SO, 2))
    return engine.Scenario(
        A=A_SO, B=np.array([[0.0], [1.0]]), C=S_SO * np.eye(2),
        adjacency=engine.graphs.ring_graph(N_AGENTS_SO), protocol="none", x0=x0,
        T=T_SO, dt=2.0 ** -int(k), n_paths=n_paths, n_sample_paths=n_sample,
        record_every=2 ** int(k), noise="independent", scheme=scheme, seed=SEED_SO,
    )


def _numpy_scheme(scheme: str, x0: np.ndarray, inc: np.ndarray, h: float) -> np.ndarray:
    """Euler or Milstein for dx = A x dt + s x dw_i on increments inc (P, steps, N)."""
    x = np.broadcast_to(x0, (inc.shape[0],) + x0.shape).copy()
    for j in range(inc.shape[1]):
        d = inc[:, j, :, None]
        step = h * np.einsum("ab,pib->pia", A_SO, x) + S_SO * x * d
        if scheme == "milstein":
            step += 0.5 * S_SO**2 * x * (d * d - h)
        x = x + step
    return x


def _exact(x0: np.ndarray, W_T: np.ndarray) -> np.ndarray:
    """x(T) = exp(s W(T) − s²T/2) e^{AT} x(0) per agent (A and s·I commute)."""
    growth = np.exp(S_SO * W_T - 0.5 * S_SO**2 * T_SO)          # (P, N)
    return growth[..., None] * (x0 @ expm(A_SO * T_SO).T)[None]


def _slope(errors) -> float:
    return float(np.polyfit(np.log(2.0 ** -LEVELS), np.log(errors), 1)[0])


@pytest.fixture(scope="module")
def strong_errors():
    """Mean |x_h(T) − x(T)| over 100 paths × 20 agents on ONE set of Brownian paths."""
    finest = _order_scenario(LEVELS[-1], "euler", 100, 0)
    x0 = finest.initial_state()
    dW = engine.brownian_increments(finest, np.arange(100))      # (100, 512, 20)
    exact = _exact(x0, dW.sum(axis=1))
    errors = {}
    for scheme in ("euler", "milstein"):
        errs = []
        for k in LEVELS:
            factor = 2 ** (LEVELS[-1] - k)
            inc = dW.reshape(100, 2**k, factor, N_AGENTS_SO).sum(axis=2)
            xh = _numpy_scheme(scheme, x0, inc, 2.0**-k)
            errs.append(np.linalg.norm(xh - exact, axis=2).mean())
        errors[scheme] = np.array(errs)
    return errors


def test_strong_order_euler_and_milstein(strong_errors):
    """Seed 2024: measured orders ≈ 0.555 (Euler) and ≈ 1.01 (Milstein)."""
    order_euler = _slope(strong_errors["euler"])
    order_milstein = _slope(strong_errors["milstein"])
    assert 0.4 <= order_euler <= 0.65, order_euler
    assert 0.85 <= order_milstein <= 1.2, order_milstein
    # errors shrink monotonically, and Milstein beats Euler at every step
    assert np.all(np.diff(strong_errors["euler"]) < 0)
    assert np.all(np.diff(strong_errors["milstein"]) < 0)
    assert np.all(strong_errors["milstein"] < strong_errors["euler"])
    assert engine.SCHEMES["euler"].strong_order == 0.5
    assert engine.SCHEMES["milstein"].strong_order == 1.0


@pytest.fixture(scope="module")
def engine_runs():
    """Engine runs at every dt: 50 paths, all kept as sample paths (final state recorded)."""
    runs = {}
    for scheme, k in itertools.product(("euler", "milstein"), LEVELS):
        scenario = _order_scenario(k, scheme, 50, 50)
        runs[scheme, k] = (scenario, engine.simulate(scenario),
                           engine.brownian_increments(scenario, np.arange(50)))
    return runs


@pytest.mark.parametrize("scheme", ["euler", "milstein"])
def test_engine_equals_numpy_scheme_at_every_dt(scheme, engine_runs):
    for k in LEVELS:
        scenario, result, dW = engine_runs[scheme, k]
        assert result.t[-1] == pytest.approx(T_SO)
        mine = _numpy_scheme(scheme, scenario.initial_state(), dW, scenario.dt)
        got = result.sample_x[:, -1]
        assert np.max(np.abs(got - mine)) <= 1e-10 * np.max(np.abs(mine)), (scheme, k)


def test_engine_strong_order_on_its_own_increments(engine_runs):
    """Each dt with its own increments (independent samples): same orders, looser noise."""
    orders = {}
    for scheme in ("euler", "milstein"):
        errs = []
        for k in LEVELS:
            scenario, result, dW = engine_runs[scheme, k]
            exact = _exact(scenario.initial_state(), dW.sum(axis=1))
            errs.append(np.linalg.norm(result.sample_x[:, -1] - exact, axis=2).mean())
        orders[scheme] = _slope(errs)
    assert 0.4 <= orders["euler"] <= 0.65, orders
    assert 0.85 <= orders["milstein"] <= 1.2, orders


# ---- second moment against the moment ODE -------------------------------------------------

A_M = np.array([[-1.0, 2.0], [-0.5, -0.3]])
C_M = np.array([[0.5, 0.3], [-0.2, 0.4]])     # does not commute with A_M
X0_M = np.array([[0.2, -0.1], [1.0, 0.5], [-0.6, 1.2], [0.9, -0.8]])


def _kron_all(mats):
    out = mats[0]
    for m in mats[1:]:
        out = np.kron(out, m)
    return out


def _moment_generators(A, C):
    """G2, G4 with d/dt E[e^{⊗2}] = G2 E[e^{⊗2}], d/dt E[e^{⊗4}] = G4 E[e^{⊗4}] for
    de = A e dt + C e dw (Itô: one A per slot, one C⊗C per pair of slots)."""
    n = A.shape[0]
    eye = np.eye(n)

    def placed(entries, k):
        mats = [eye] * k
        for slot, M in entries:
            mats[slot] = M
        return _kron_all(mats)

    G2 = placed([(0, A)], 2) + placed([(1, A)], 2) + placed([(0, C), (1, C)], 2)
    G4 = sum(placed([(s, A)], 4) for s in range(4))
    G4 = G4 + sum(placed([(a, C), (b, C)], 4) for a, b in itertools.combinations(range(4), 2))
    return G2, G4


def test_moment_generators_closed_forms():
    """Sanity of the reference: scalar GBM has E x² = e^{(2a + c²)t}, E x⁴ = e^{(4a + 6c²)t};
    and G2 agrees with solve_ivp of dM/dt = AM + MAᵀ + CMCᵀ."""
    G2, G4 = _moment_generators(np.array([[-0.7]]), np.array([[0.9]]))
    assert G2[0, 0] == pytest.approx(2 * -0.7 + 0.81)
    assert G4[0, 0] == pytest.approx(4 * -0.7 + 6 * 0.81)
    G2, _ = _moment_generators(A_M, C_M)
    e = X0_M[2] - X0_M[0]

    def rhs(_t, m):
        M = m.reshape(2, 2)
        return (A_M @ M + M @ A_M.T + C_M @ M @ C_M.T).ravel()

    sol = solve_ivp(rhs, (0.0, 0.5), np.outer(e, e).ravel(), rtol=1e-11, atol=1e-13)
    assert np.allclose(sol.y[:, -1], expm(0.5 * G2) @ np.kron(e, e), rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize(("scheme", "dt"), [("euler", 1e-3), ("milstein", 1e-3),
                                            ("implicit", 1e-3), ("tamed", 2.5e-4)])
def test_second_moment_matches_moment_ode(scheme, dt):
    """With one common w, e_i = x_i − x_1 solves de = A e dt + C e dw, so
    ms_relative_error[:, i, k] = E e_ik² must follow the moment ODE within 4 standard errors
    (4000 paths, seed 99). Tamed Euler runs at dt = 2.5e-4: its drift is damped by
    1/(1 + h‖F‖) with F the drift of all agents, an O(h‖F‖) weak bias that at dt = 1e-3 reaches
    ~1 % on components whose mean crosses zero; the others' O(h) bias is ≪ 1 SE."""
    n_paths = 4000
    scenario = engine.Scenario(
        A=A_M, B=np.array([[1.0], [0.0]]), C=C_M, adjacency=engine.graphs.ring_graph(4),
        protocol="none", x0=X0_M, T=0.5, dt=dt, n_paths=n_paths,
        record_every=int(round(0.05 / dt)), scheme=scheme, seed=99, n_sample_paths=0,
    )
    result = engine.simulate(scenario)
    assert result.n_paths_used == n_paths
    G2, G4 = _moment_generators(A_M, C_M)
    worst = 0.0
    for j, t in enumerate(result.t[1:], start=1):
        E2, E4 = expm(G2 * t), expm(G4 * t)
        for i in range(1, 4):
            e = X0_M[i] - X0_M[0]
            M = (E2 @ np.kron(e, e)).reshape(2, 2)
            Y = (E4 @ _kron_all([e, e, e, e])).reshape(2, 2, 2, 2)
            for k in range(2):
                se = np.sqrt((Y[k, k, k, k] - M[k, k] ** 2) / n_paths)
                z = abs(result.ms_relative_error[j, i, k] - M[k, k]) / se
                worst = max(worst, z)
    assert worst < 4.0, worst
    # agent 1 is its own reference: exactly zero
    assert np.all(result.ms_relative_error[:, 0, :] == 0.0)


# ---- stiff start: the default scheme, and divergence reporting ----------------------------


@pytest.mark.parametrize("mu", [3.0, 2.0])
def test_default_scheme_survives_stiff_start(mu):
    """Unified protocol, μ = 3 (and 2), x(0) = GAMMA_COMPARISON_X0 on directed_six, dt = 1e-3:
    σ_i(0) ~ 10³ makes Σ_i huge; the default scheme stays finite and consensus proceeds,
    explicit Euler overflows within a few steps and says so."""
    scenario = presets.stiff_start(mu=mu, T=1.0, dt=1e-3, n_paths=16, n_sample_paths=4)
    assert np.array_equal(scenario.initial_state(), engine.paper.GAMMA_COMPARISON_X0)
    assert np.array_equal(scenario.adjacency, engine.paper.directed_six())
    assert scenario.scheme == engine.DEFAULT_SCHEME
    result = engine.simulate(scenario)
    assert result.n_diverged == 0 and result.first_divergence_time is None
    assert result.n_paths_used == 16
    for name in ("sample_x", "sample_gain", "ms_disagreement", "ms_relative_error", "mean_gain",
                 "disagreement_quantiles"):
        assert np.all(np.isfinite(getattr(result, name))), name
    # monotone: the disagreement of every sample path never increases, and it fell a lot
    theta = result.sample_x - result.sample_x.mean(axis=2, keepdims=True)
    per_path = (theta ** 2).sum(axis=(2, 3))
    assert np.all(np.diff(per_path, axis=1) <= 0.0)
    assert result.ms_disagreement[-1] < 0.2 * result.ms_disagreement[0]
    assert np.all(result.mean_gain[-1] >= scenario.c0)

    euler = engine.simulate(scenario.replace(scheme="euler"))
    assert euler.n_diverged == 16 and euler.n_paths_used == 0
    assert np.array_equal(np.sort(euler.diverged_paths), np.arange(16))
    assert euler.first_divergence_time is not None and 0 < euler.first_divergence_time <= 0.01
    assert np.all(euler.sample_diverged)
    assert "diverged" in euler.summary()


def test_divergence_reported_and_excluded_from_statistics(reference):
    """Geometric Brownian motion with Euler and a huge noise: some paths pass the bound 1e50,
    others do not (seed 6: about 40 % of 64). The diverged set, the first divergence time and
    every statistic over the survivors must match the NumPy reference on the same increments.
    Agent 2 starts at 1e-8 · agent 1, so |x| of the path is |x_1| to 1e-16: whether the bound is
    applied to the largest entry or to the joint norm of (x, c) makes no difference here."""
    scenario = engine.Scenario(
        A=[[0.0]], B=[[1.0]], C=[[30.0]], adjacency=[[0.0, 1.0], [1.0, 0.0]], protocol="none",
        scheme="euler", x0=[[1.0], [1e-8]], T=2.0, dt=0.01, n_paths=64, n_sample_paths=8,
        seed=6, record_every=10,
    )
    result = engine.simulate(scenario)
    ref = reference.run(scenario, engine.brownian_increments(scenario, np.arange(64)))
    bad = np.flatnonzero(ref.diverged_step >= 0)
    assert 0 < bad.size < 64
    assert np.array_equal(np.sort(result.diverged_paths), bad)
    assert result.n_diverged == bad.size
    assert result.n_paths_used == 64 - bad.size and result.n_paths_done == 64
    assert result.first_divergence_time == pytest.approx(ref.diverged_step[bad].min() * 0.01)
    stats = reference.statistics(ref)
    for name in ("ms_relative_error", "ms_disagreement", "mean_gain", "disagreement_quantiles",
                 "component_error_quantiles", "gain_quantiles"):
        got = getattr(result, name)
        assert np.all(np.isfinite(got)), name          # never NaN-filled while paths remain
        assert reference.rel(got, stats[name]) < 1e-10, name
    # sample paths: flagged, recorded up to the divergence, NaN afterwards
    assert np.array_equal(result.sample_diverged, ref.diverged_step[:8] >= 0)
    for p in range(8):
        finite = np.isfinite(result.sample_x[p, :, 0, 0])
        assert np.array_equal(finite, np.isfinite(ref.x[p, :, 0, 0])), p
        assert np.allclose(result.sample_x[p][finite], ref.x[p][finite], rtol=1e-10, atol=0)


def _blow_ups(n_paths: int) -> engine.Scenario:
    """Two agents without a protocol and with strong noise: some paths diverge."""
    return engine.Scenario(
        A=[[0.0]], B=[[1.0]], C=[[30.0]], adjacency=[[0.0, 1.0], [1.0, 0.0]], protocol="none",
        scheme="euler", x0=[[1.0], [1e-8]], T=2.0, dt=0.01, n_paths=n_paths,
        n_sample_paths=8, seed=6, record_every=10,
    )


def _blow_up_run(reference, n_paths: int):
    """The reference run of :func:`_blow_ups` and every result of simulate_iter on it (several
    batches, some paths diverged)."""
    scenario = _blow_ups(n_paths)
    ref = reference.run(scenario, engine.brownian_increments(scenario, np.arange(n_paths)))
    results = list(engine.simulate_iter(scenario))
    assert len(results) > 1 and results[-1].n_diverged > 0
    return ref, results


def _first_paths_statistics(reference, ref, done: int) -> dict:
    """The reference's statistics over the survivors among its first ``done`` paths."""
    return reference.statistics(type(ref)(
        t=ref.t, x=ref.x[:done], c=ref.c[:done], sigma_gain=ref.sigma_gain,
        input_norm=ref.input_norm, diverged_step=ref.diverged_step[:done],
        final_x=ref.final_x))


def test_partial_results_leave_diverged_paths_out_of_the_exact_bands(reference):
    """The same blow-ups over several batches (simulate_iter, partial quantiles): every result's
    exact bands are those of the NumPy reference over the survivors among the paths done so
    far. The kernel writes every path's values in place and the diverged ones are overwritten
    with NaN, sorted last; a NaN or a diverged value among the kept ones would show here."""
    ref, results = _blow_up_run(reference, 300)
    for result in results:
        done = result.n_paths_done
        sub = _first_paths_statistics(reference, ref, done)
        assert result.n_paths_used == int(np.sum(ref.diverged_step[:done] < 0))
        for name in ("disagreement_quantiles", "component_error_quantiles", "gain_quantiles"):
            got = getattr(result, name)
            assert np.all(np.isfinite(got)), (done, name)
            assert reference.rel(got, sub[name]) < 1e-10, (done, name)


@pytest.mark.parametrize("n_paths", [300, 1200])  # exact bands (≤ 1,000 paths), histograms
def test_partial_results_take_means_and_top_values_from_the_survivors(reference, n_paths):
    """The kernel sums the means and moments while it records; the top values (the tail
    diagnostics) and the path groups' sums are merged per batch. Every partial result of a
    run with blow-ups, over several batches (exact bands and histograms alike), must have the
    means, the largest path's share of the sum, Hill's index and the groups' means of the
    NumPy reference over the survivors among the paths done so far: a diverged path's
    values, or a block's paths missed, would show here. Some of these paths cross the bound
    between two records and come back below it (a factor 1 + 30·ΔW near 0): only the
    every-step test of the second pass finds them, and they must leave the block sums too
    (before the third pass they stayed in the relative errors and the gains: 17 % and 1.4 %
    off at 1,200 paths)."""
    from engine import _stats

    ref, results = _blow_up_run(reference, n_paths)
    for result in results:
        done = result.n_paths_done
        ok = ref.diverged_step[:done] < 0
        assert result.n_paths_used == int(ok.sum())
        sub = _first_paths_statistics(reference, ref, done)
        for name in ("ms_relative_error", "ms_disagreement", "mean_gain"):
            assert reference.rel(getattr(result, name), sub[name]) < 1e-12, (done, name)
        x = ref.x[:done][ok]                                            # (P, R, N, n)
        values = {"disagreement": ((x - x.mean(axis=2, keepdims=True)) ** 2).sum(axis=(2, 3)),
                  "component": ((x - x[:, :, :1, :]) ** 2).sum(axis=2)[..., 0]}
        k = result.tail_k
        for name, v in values.items():
            ranked = np.sort(v, axis=0)[::-1]                          # (P, R), largest first
            share = ranked[0] / v.sum(axis=0)
            alpha = _stats.hill_tail_index(ranked[:k + 1], k)
            got_share = getattr(result, f"{name}_top_share")
            got_alpha = getattr(result, f"{name}_tail_index")
            if name == "component":
                got_share, got_alpha = got_share[:, 0], got_alpha[:, 0]
            live = v.sum(axis=0) > 0
            assert np.allclose(got_share[live], share[live], rtol=1e-10, atol=0), (done, name)
            assert np.allclose(got_alpha, alpha, rtol=1e-9, atol=0, equal_nan=True), (done, name)
        # the jackknife's path groups: path p in group p mod G, over the survivors
        groups = np.flatnonzero(ok) % result.n_paths_by_group.size
        counts = np.bincount(groups, minlength=result.n_paths_by_group.size)
        assert np.array_equal(result.n_paths_by_group, counts), done
        for g in np.flatnonzero(counts):
            want = values["disagreement"][groups == g].mean(axis=0)
            assert reference.rel(result.ms_disagreement_by_group[g], want) < 1e-12, (done, g)


def test_implicit_agrees_with_euler_to_first_order():
    """Same increments, mild case: max |x_implicit − x_euler| ∝ dt (fitted slope ≈ 1)."""
    A = np.array([[-0.4, 1.1, 0.0], [-0.7, 0.2, 0.5], [0.3, -0.2, -1.3]])
    B = np.array([[0.0, 1.0], [1.0, 0.3], [0.2, -0.5]])
    W = engine.graphs.ring_graph(5)
    W[0, 2] = W[2, 0] = 0.5
    x0 = np.random.default_rng(1).uniform(-1, 1, (5, 3))
    steps = np.array([4e-3, 2e-3, 1e-3, 5e-4])
    diffs = []
    for h in steps:
        scenario = engine.Scenario(
            A=A, B=B, C=np.diag([0.3, -0.2, 0.25]), adjacency=W, protocol="undirected",
            gamma=0.3, x0=x0, T=1.0, dt=h, n_paths=8, n_sample_paths=8, seed=4,
            record_every=int(round(0.125 / h)),
        )
        implicit = engine.simulate(scenario.replace(scheme="implicit"))
        euler = engine.simulate(scenario.replace(scheme="euler"))
        gap = np.abs(implicit.sample_x - euler.sample_x).max(axis=(1, 2, 3))
        diffs.append(gap.mean())
        assert gap.max() < 5.0 * h * np.abs(euler.sample_x).max()
    slope = np.polyfit(np.log(steps), np.log(diffs), 1)[0]
    assert 0.85 <= slope <= 1.15, slope
