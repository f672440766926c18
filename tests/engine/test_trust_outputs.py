"""How far to trust a run, in every output: the analytic heavy-tail rule (engine._tails) against
closed forms and plain NumPy Monte Carlo, and its warnings in Result.summary(), the CLI, the
reproduce summary and the sweep metrics (issue 18, item 4)."""

from __future__ import annotations

import io
import json
import re
from contextlib import redirect_stderr, redirect_stdout

import numpy as np
import pytest

import engine
from engine import _sweep, _tails, cli, presets, reproduce


def scalar(a: float, c: float) -> _tails.ModeCheck:
    return _tails.check_mode(np.array([[a]]), np.array([[c]]), "scalar")


# ---- the rule against closed forms ------------------------------------------------------------
@pytest.mark.parametrize("a, c, level", [
    (-20.0, 6.5, "lottery"),     # 2a + c² = 2.25 > 0 > a − c²/2: the paper's second state
    (-20.0, 0.65, None),         # the same with the noise × 0.1
    (-22.63, 6.5, "interval"),   # 2a + c² < 0 < 4a + 6c²: mean decays, variance of x² grows
    (1.0, 0.5, None),            # every path grows: unstable, not a lottery
    (-1.0, 0.0, None),
])
def test_scalar_mode_matches_geometric_brownian_motion(a, c, level):
    # x = x0 exp((a − c²/2)t + c w): E x² ∝ e^{(2a + c²)t}, E x⁴ ∝ e^{(4a + 6c²)t},
    # log|x|/t → a − c²/2
    check = scalar(a, c)
    assert check.ms_rate == pytest.approx(2 * a + c * c, abs=1e-9)
    assert check.fourth_rate == pytest.approx(4 * a + 6 * c * c, abs=1e-9)
    if check.ms_rate > 0:
        assert check.as_exact and check.as_rate == pytest.approx(a - c * c / 2, abs=1e-12)
    assert check.level == level


def test_paper_open_loop_is_a_lottery_with_its_exact_exponents():
    check = _tails.check_mode(engine.paper.PAPER_A, engine.paper.PAPER_C, "open loop")
    # upper triangular pair: modes (−0.5, 0) and (−20, 6.5)
    assert sorted((p[0].real, p[1].real) for p in check.pairs) == [(-20.0, 6.5), (-0.5, 0.0)]
    assert check.ms_rate == pytest.approx(2.25, abs=1e-9)
    assert check.as_rate == pytest.approx(-0.5, abs=1e-12)
    assert check.level == "lottery"
    quiet = _tails.check_mode(engine.paper.PAPER_A, 0.1 * engine.paper.PAPER_C, "× 0.1")
    assert quiet.level is None and quiet.ms_rate == pytest.approx(-1.0, abs=1e-9)


@pytest.mark.parametrize("mu, nu", [(-1.0 + 2.0j, 0.5 + 0.3j), (-3.0 + 0.5j, 1.5 - 1.0j)])
def test_complex_mode_rates_match_the_kronecker_generators(mu, nu):
    # a complex scalar mode in real form: two independent derivations of g(2) and g(4)
    def real(z):
        return np.array([[z.real, -z.imag], [z.imag, z.real]])

    M, D = real(mu), real(nu)
    g2, g4, lam = _tails.pair_rates(mu, nu)
    assert _tails.second_moment_rate(M, D) == pytest.approx(g2, abs=1e-9)
    assert _tails.fourth_moment_rate(M, D) == pytest.approx(g4, abs=1e-8)
    check = _tails.check_mode(M, D, "complex")
    assert check.pairs and max(_tails.pair_rates(*p)[2] for p in check.pairs) == pytest.approx(lam)


def test_lyapunov_estimate_against_the_exact_triangular_value():
    # rotated out of triangular form, so the estimate sees a full pair; the exact value is
    # max(a_k − c_k²/2) over the diagonal pairs (−1, 0.5) and (−2, 2): −1.125
    T = np.array([[-1.0, 3.0], [0.0, -2.0]])
    S = np.array([[0.5, 1.0], [0.0, 2.0]])
    Q = np.array([[np.cos(0.7), -np.sin(0.7)], [np.sin(0.7), np.cos(0.7)]])
    exact = max(-1.0 - 0.5 ** 2 / 2, -2.0 - 2.0 ** 2 / 2)
    estimate, error = _tails.lyapunov_estimate(Q @ T @ Q.T, Q @ S @ Q.T)
    assert error < 0.05
    assert abs(estimate - exact) < 4 * error + 0.02


def test_lyapunov_estimate_of_the_weakly_noisy_oscillator():
    # x' = v, dv = −x dt + σ v dw: for small σ the angle is uniform and averaging
    # d log(x² + v²) = σ²(sin²φ − 2 sin⁴φ) dt + … gives λ₁ = −σ²/8 (+ O(σ⁴))
    sigma = 0.3
    M, D = np.array([[0.0, 1.0], [-1.0, 0.0]]), np.diag([0.0, sigma])
    estimate, error = _tails.lyapunov_estimate(M, D)
    assert error < 0.003
    assert abs(estimate + sigma ** 2 / 8) < 4 * error + 0.1 * sigma ** 2 / 8


def test_moment_exponents_against_numpy_monte_carlo():
    # a pair with no common eigenvector (no closed form): slopes of log E|x|², log E|x|⁴ and
    # E log|x| from 20,000 Milstein paths (seed 1, dt = 2e-3) over t ∈ [2, 6]
    M = np.array([[-1.0, 1.0], [-0.5, -1.5]])
    D = np.array([[0.4, 0.0], [0.2, -0.3]])
    assert _tails.joint_triangular_pairs(M, D) == ()
    rng = np.random.default_rng(1)
    paths, dt = 20_000, 2e-3
    x = np.ones((paths, 2))
    D2 = D @ D
    marks = {}
    for k in range(1, 3001):
        dw = rng.standard_normal(paths) * np.sqrt(dt)
        x = (x + dt * (x @ M.T) + dw[:, None] * (x @ D.T)
             + 0.5 * (dw ** 2 - dt)[:, None] * (x @ D2.T))
        if k in (1000, 3000):
            r2 = (x ** 2).sum(axis=1)
            marks[k] = (np.log(r2.mean()), np.log((r2 ** 2).mean()), 0.5 * np.log(r2).mean())
    slopes = (np.array(marks[3000]) - np.array(marks[1000])) / 4.0
    check = _tails.check_mode(M, D, "mc")
    assert slopes[0] == pytest.approx(check.ms_rate, abs=0.15)
    assert slopes[1] == pytest.approx(check.fourth_rate, abs=0.3)
    assert slopes[2] == pytest.approx(_tails.lyapunov_estimate(M, D)[0], abs=0.15)


# ---- the closed loop ----------------------------------------------------------------------------
def test_paper_closed_loop_is_warned_and_its_noise_tenth_is_not():
    report = engine.analyze_tails(presets.paper_directed())
    # at c_i Σ_i = 1 each disagreement mode's second state has a = −20 − 2.63 λ (K = −BᵀP),
    # 2a + c² < 0 < 4a + 6c²: the interval level, and the open-loop lottery named as the cause
    assert report.level == "interval"
    assert {c.where for c in report.closed_loop} == {"λ = 1", "λ = 2", "λ = 1.5 ± 0.866i"}
    K = engine.protocol_gains(presets.paper_directed()).K
    a = -20.0 + K[0, 1] * 1.0
    lam1 = next(c for c in report.closed_loop if c.where == "λ = 1")
    assert lam1.fourth_rate == pytest.approx(4 * a + 6 * 6.5 ** 2, rel=1e-3)
    assert len(report.warnings) == 1 and "2a + c² = 2.25" in report.warnings[0]
    assert report.high_gain is not None and report.high_gain.level is None
    assert engine.tail_warnings(presets.paper_directed(noise_scale=0.1)) == ()
    # large starting gains damp the second state: no verdict (4a + 6c² < 0 at c0 = 30)
    assert engine.tail_warnings(presets.paper_directed(c0=30.0)) == ()


@pytest.mark.parametrize("c0, noise, window", [
    (0.1, "common", (15.0, 20.0)), (0.3, "common", (15.0, 20.0)),
    # decaying under one common noise: the consensus part (E|x̄|² grows at 2.25) swamps the
    # stacked moments' disagreement in round-off beyond t ≈ 9, so read the slope earlier
    (1.0, "common", (4.0, 8.0)),
    (0.1, "independent", (15.0, 20.0)), (0.3, "independent", (15.0, 20.0))])
def test_closed_loop_second_moment_rate_matches_the_exact_stacked_moments(c0, noise, window):
    # Γ = 0 freezes c_i = c0: the closed loop is linear and engine.exact_second_moment
    # integrates the stacked N·n moment equation; its late log-slope is the growth rate of
    # E|ϑ|², which the per-mode (common) or stacked (independent) check must give
    s = presets.paper_undirected(Gamma=np.zeros((2, 2)), c0=c0, noise=noise)
    report = engine.analyze_tails(s)
    exact = engine.exact_second_moment(s, np.array(window), quantity="disagreement")
    slope = np.log(exact[1] / exact[0]) / (window[1] - window[0])
    assert max(c.ms_rate for c in report.closed_loop) == pytest.approx(slope, abs=0.02)
    if c0 == 0.1:  # E|ϑ|² grows while paths decay (λ₁ = −0.5, the slow state)
        assert report.level == "lottery"


def test_lottery_mean_is_beyond_any_sample():
    # frozen gains c0 = 0.1: the exact Σ_i E(x_i1 − x_01)² at T = 1 is 41, but 2,000 paths
    # (seed 3) give about 1e-7, and their 95 % interval excludes the truth by orders of
    # magnitude; with the noise × 0.1 the interval holds the exact value
    for noise_scale, warned in ((1.0, True), (0.1, False)):
        s = presets.paper_undirected(Gamma=np.zeros((2, 2)), c0=0.1, T=1.0, n_paths=2000,
                                     scheme="euler", seed=3, noise_scale=noise_scale)
        r = engine.simulate(s)
        exact = engine.exact_second_moment(s, r.t[-1:], quantity="component_error")[0, 1]
        lo, hi = r.component_error_ci[:, -1, 1]
        assert bool(r.analytic_warnings) is warned
        if warned:
            assert hi < 1e-3 * exact
        else:
            # weak error of Euler at dt = 1e-3 besides Monte Carlo: 2 % of margin
            assert 0.98 * lo <= exact <= 1.02 * hi


def test_without_control_the_open_loop_lottery_is_the_warning():
    report = engine.analyze_tails(presets.paper_directed(protocol="none"))
    assert report.level == "lottery" and "grows (rate 2.25)" in report.warnings[0]


def test_a_verdict_is_a_warning_once_its_gap_over_the_horizon_reaches_one():
    # without control: log E|x|² − 2 E log|x| grows at g(2) − 2λ₁ = 2.25 + 1 = 3.25 per unit time
    short = engine.analyze_tails(presets.paper_directed(protocol="none", T=0.3))
    assert short.warnings == () and short.level is None and "mild" in short.notes[0]
    long = engine.analyze_tails(presets.paper_directed(protocol="none", T=0.32))
    assert long.level == "lottery" and "e^1.04" in long.warnings[0]


def unreachable(a21: float) -> engine.Scenario:
    # u acts on x₀ only (B = e₀, user K = [−1, 0]); x₁ is the paper's lottery state
    return engine.Scenario(A=np.array([[-1.0, 0.5], [a21, -20.0]]), B=np.array([[1.0], [0.0]]),
                           C=np.array([[0.0, 0.0], [0.0, 6.5]]),
                           adjacency=engine.paper.undirected_six(), protocol="undirected")


def test_a_mode_the_feedback_cannot_reach_is_a_lottery_at_every_gain():
    K = np.array([[-1.0, 0.0]])
    # a21 = 0: x₁ is autonomous, dx₁ = −20 x₁ dt + 6.5 x₁ dw whatever u does
    for c0 in (1.0, 10.0, 1000.0):
        report = engine.analyze_tails(unreachable(0.0).replace(c0=c0), K)
        assert report.level == "lottery"
        assert all(c.ms_rate == pytest.approx(2.25, abs=1e-6) for c in report.closed_loop)
    # a21 ≠ 0: reachable, but its high-gain limit (ker K = span e₁, Π A = −20, Π C = 6.5) is not
    report = engine.analyze_tails(unreachable(0.1), K)
    high = report.high_gain
    assert high.ms_rate == pytest.approx(2.25) and high.as_rate == pytest.approx(-41.125)
    assert high.level == "lottery" and any("high-gain limit" in w for w in report.warnings)


def test_high_gain_limit_is_the_zero_dynamics_closed_form():
    # K = [−1, −1], B = e₁: ker K = {x₁ = −x₀}, where dx₀ = (−x₀ + 3x₁) dt + 0.5 x₀ dw
    # = −4 x₀ dt + 0.5 x₀ dw: a = −4, c = 0.5 (the feedback moves the state along B only)
    s = engine.Scenario(A=np.array([[-1.0, 3.0], [2.0, -20.0]]), B=np.array([[0.0], [1.0]]),
                        C=np.diag([0.5, 6.5]), adjacency=engine.paper.undirected_six(),
                        protocol="undirected")
    high = engine.analyze_tails(s, np.array([[-1.0, -1.0]])).high_gain
    assert high.ms_rate == pytest.approx(2 * -4.0 + 0.5 ** 2)
    assert high.fourth_rate == pytest.approx(4 * -4.0 + 6 * 0.5 ** 2)


# ---- every output -------------------------------------------------------------------------
@pytest.fixture(scope="module", params=[7, 8])
def heavy(request):
    return engine.simulate(presets.paper_directed(T=2, n_paths=2000, scheme="euler",
                                                  seed=request.param))


@pytest.fixture(scope="module")
def tenth():
    return engine.simulate(presets.paper_directed(T=2, n_paths=2000, scheme="euler", seed=8,
                                                  noise_scale=0.1))


def test_summary_carries_intervals_rate_and_warnings(heavy, tenth):
    text = heavy.summary()
    assert "\n" not in text
    shown = re.search(r"E\|ϑ\(T\)\|² = (\S+) \[(\S+), (\S+)\] \(95 %\)", text).groups()
    expected = (heavy.ms_disagreement[-1], *heavy.ms_disagreement_ci[:, -1])
    np.testing.assert_allclose([float(v) for v in shown], expected, rtol=1e-4)
    assert shown[1] != shown[2]
    fit = engine.fit_rate(heavy)
    shown = re.search(r"fitted decay rate of E\|ϑ\|² over [^:]+: (\S+) \[(\S+), (\S+)\]",
                      text).groups()
    np.testing.assert_allclose([float(v) for v in shown], [fit.rate, *fit.ci], rtol=1e-4)
    # the sample flags state 1's error at most records, and the analytic rule fires as well
    counts = heavy.heavy_tail_counts()
    assert counts[1][1] > heavy.t.size // 2
    assert "warning: heavy tails in the sample" in text and "state k = 1" in text
    assert "warning: analytic:" in text and heavy.analytic_warnings
    assert heavy.heavy_tail_share == pytest.approx(
        np.mean(heavy.disagreement_heavy_tailed | heavy.component_heavy_tailed.any(axis=1)))
    assert "warning" not in tenth.summary() and tenth.trust_warnings() == ()


def test_cli_run_prints_the_warnings(heavy, tmp_path, tenth):
    for result, warned in ((heavy, True), (tenth, False)):
        path = tmp_path / "s.json"
        path.write_text(result.scenario.to_json())
        out, err = io.StringIO(), io.StringIO()
        with redirect_stdout(out), redirect_stderr(err):
            status = cli.main(["run", str(path), "--out", str(tmp_path / "r.npz")])
        assert status == 0
        assert ("warning: analytic:" in err.getvalue()) is warned
        assert ("warning: heavy tails in the sample" in err.getvalue()) is warned
        assert ("warning: analytic:" in out.getvalue()) is warned  # in the summary line


@pytest.mark.parametrize("seed", [7, 8])
def test_reproduce_summary_and_cli_carry_the_warnings(seed, tmp_path):
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        status = cli.main(["reproduce", "--out", str(tmp_path), "--paths", "2000", "--seed",
                           str(seed), "--T", "2"])
    assert status == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    trust = summary["directed"]["trust"]
    assert trust["analytic_warnings"] and trust["heavy_tailed_records"]["component"][1] > 0
    assert any(w.startswith("heavy tails in the sample") for w in trust["warnings"])
    lo, hi = trust["ms_disagreement_final_ci"]
    assert lo <= trust["ms_disagreement_final"] <= hi
    assert trust["fitted_rate_ci"][0] <= summary["directed"]["fitted_rate_ms_disagreement"]
    assert "warning: directed: analytic:" in err.getvalue()
    back = reproduce.load_experiments(tmp_path)
    assert reproduce.summarize(back)["directed"]["trust"] == json.loads(json.dumps(trust))


def test_sweep_metrics_of_one_cell(heavy, tenth):
    names = ("rate", "rate_low", "rate_high", "heavy_tail_share", "tail_warning")
    for result, code in ((heavy, 1.0), (tenth, 0.0)):
        got = _sweep.cell_metrics(result, engine.check_theorems(result.scenario), names, 1e-6)
        fit = engine.fit_rate(result)
        assert (got["rate"], got["rate_low"], got["rate_high"]) == (
            fit.rate, fit.rate_low, fit.rate_high)
        flagged = result.disagreement_heavy_tailed | result.component_heavy_tailed.any(axis=1)
        assert got["heavy_tail_share"] == np.count_nonzero(flagged) / result.t.size
        assert got["tail_warning"] == code
    assert 0 < _sweep.cell_metrics(heavy, None, ["heavy_tail_share"], 1e-6)["heavy_tail_share"]
    none = presets.paper_directed(protocol="none")
    assert _sweep.cell_metrics(None, None, ["tail_warning"], 1e-6, none)["tail_warning"] == 2.0
