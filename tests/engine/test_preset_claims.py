"""Every preset's claim, checked on the engine's numbers.

One test per preset (``engine.presets.PRESETS`` and ``assets/presets/*.json``): it runs the
preset at its own size and seed (seed 0, 100 paths) through :func:`engine.simulate` and asserts
the sentence of ``Preset.claim`` on the result, against references computed here: the agents'
own eigenvalues, the exact initial control effort, the analytic noise margin. Where a test
needs more recorded sample paths than the preset keeps, it says so (``n_sample_paths`` changes
no statistic: the ensemble curves are over all paths). The numbers measured are in
docs/TEACHING.md.
"""

from __future__ import annotations

import json
import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest

import engine
from engine import presets

PRESETS = presets.PRESETS
PRESET_DIR = Path(__file__).resolve().parents[2] / "assets" / "presets"


@cache
def _run(key: str, variant: bool = False, **changes) -> engine.Result:
    preset = PRESETS[key]
    scenario = preset.build_variant() if variant else preset.build()
    return engine.simulate(scenario.replace(**changes) if changes else scenario)


def _json_preset(name: str) -> tuple[dict, engine.Scenario]:
    spec = json.loads((PRESET_DIR / name).read_text())
    return spec, PRESETS[spec["base"]].build(**spec["changes"])


def _slowest_decay(A) -> float:
    """−max Re λ(A): the decay rate of the agents' slowest own mode."""
    return -float(np.max(np.linalg.eigvals(A).real))


def test_every_preset_states_one_claim():
    claims = {key: p.claim for key, p in PRESETS.items()}
    for f in sorted(PRESET_DIR.glob("*.json")):
        spec = json.loads(f.read_text())
        claims[spec["key"]] = spec.get("claim", "")
    for key, claim in claims.items():
        assert claim and "\n" not in claim, key
        assert claim.endswith(".") and claim.count(". ") == 0, (key, claim)  # one sentence


# ---------------------------------------------------------------------------- paper
@pytest.mark.parametrize("key", ["paper_directed", "paper_undirected"])
def test_paper_example_agreement_is_stability(key):
    """E|ϑ|² falls by > 10⁴ over T = 10 at the fitted rate 2·0.5 = 1 (1 % tolerance): twice
    the decay rate of A's slow eigenvalue −0.5, the rate of uncontrolled agents."""
    scenario = PRESETS[key].build()
    result = _run(key)
    d = result.ms_disagreement
    assert result.n_diverged == 0
    assert d[-1] < 1e-4 * d[0]
    own = 2.0 * _slowest_decay(scenario.A)
    assert own == pytest.approx(1.0)
    assert engine.fit_rate(result).rate == pytest.approx(own, rel=0.01)
    # the same rate without any control: the protocol is not what sets it
    alone = engine.simulate(scenario.replace(protocol="none"))
    assert engine.fit_rate(alone).rate == pytest.approx(own, rel=0.01)


def test_paper_gamma_comparison_gamma_does_not_help():
    """Fitted rates and E|ϑ|²(T) at γ = 0, 0.5, 1 agree to 1e-4 (relative)."""
    preset = PRESETS["paper_gamma_comparison"]
    gammas = [float(g) for g in preset.compare_gammas.split(",")]
    assert gammas == [0.0, 0.5, 1.0]
    results = [engine.simulate(s) for s in presets.gamma_comparison(preset.build(), gammas)]
    rates = [engine.fit_rate(r).rate for r in results]
    finals = [r.ms_disagreement[-1] for r in results]
    assert max(rates) - min(rates) < 1e-4 * rates[0]
    assert max(finals) - min(finals) < 1e-4 * finals[0]
    assert rates[0] == pytest.approx(2.0 * _slowest_decay(preset.build().A), rel=0.01)


# ---------------------------------------------------------------------------- the network
def test_teaching_agents_do_not_agree_or_settle_alone():
    """The oscillators' eigenvalues are ±i: neither stable nor unstable, so without control
    E|ϑ|² never falls below half its start (it grows with the noise)."""
    eig = np.linalg.eigvals(presets.TEACHING_A)
    np.testing.assert_allclose(np.sort(eig.imag), [-1.0, 1.0])
    np.testing.assert_allclose(eig.real, 0.0, atol=1e-15)
    alone = _run("consensus_not_stability", variant=True)
    assert PRESETS["consensus_not_stability"].variant["protocol"] == "none"
    assert alone.ms_disagreement.min() > 0.5 * alone.ms_disagreement[0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_network_matters_and_no_spanning_tree(seed):
    """With the spanning tree E|ϑ|² falls by > 100× over T = 10; the variant, one edge
    (0 → 3) removed, has no spanning tree and never falls below 10 % of its start.
    ``no_spanning_tree`` is that variant, and its own variant puts the edge back. At the
    preset's seed 0 and at seeds 1, 2 (a new realisation)."""
    tree, cut = PRESETS["network_matters"], PRESETS["no_spanning_tree"]
    W, W_cut = tree.build().adjacency, tree.build_variant().adjacency
    assert np.array_equal(cut.build().adjacency, W_cut)
    assert np.array_equal(cut.build_variant().adjacency, W)
    removed = np.argwhere(W != W_cut)
    assert removed.tolist() == [[3, 0]] and W_cut[3, 0] == 0  # exactly the edge 0 → 3
    assert engine.analyze_graph(W).has_spanning_tree
    assert not engine.analyze_graph(W_cut).has_spanning_tree

    with_tree = _run("network_matters", seed=seed)
    d = with_tree.ms_disagreement
    assert with_tree.n_diverged == 0 and d[-1] < d[0] / 100
    for without in (_run("network_matters", variant=True, seed=seed),
                    _run("no_spanning_tree", seed=seed)):
        d = without.ms_disagreement
        assert without.n_diverged == 0
        assert d.min() >= 0.1 * d[0]
    np.testing.assert_array_equal(
        _run("no_spanning_tree", variant=True, seed=seed).ms_disagreement,
        with_tree.ms_disagreement)  # the same scenario


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_consensus_is_not_stability(seed):
    """E|ϑ|² falls by > 10⁴ while, on each of 20 recorded sample paths (the preset keeps 3),
    the agents keep oscillating: the RMS of |x_i(T)| over paths and agents is more than half
    that at t = 0 (measured 1.32, 0.70, 1.10 at seeds 0, 1, 2), and x_01 changes sign within
    the last period 2π."""
    result = _run("consensus_not_stability", n_sample_paths=20, seed=seed)
    d = result.ms_disagreement
    assert result.n_diverged == 0 and d[-1] < 1e-4 * d[0]
    x = result.sample_x  # (S, R, N, n)
    assert x.shape[0] == 20
    rms = np.sqrt((x ** 2).sum(axis=3).mean(axis=(0, 2)))
    assert rms[-1] > 0.5 * rms[0]
    last = result.t >= result.t[-1] - 2 * np.pi
    x01 = x[:, last, 0, 0]
    assert np.all(x01.max(axis=1) > 0) and np.all(x01.min(axis=1) < 0)


# ---------------------------------------------------------------------------- γ and μ
@pytest.mark.parametrize("seed", [0, 1])
def test_gamma_speeds_up_adaptation(seed):
    """E|ϑ|²(T) at γ = 1 is > 10× below γ = 0 (measured: over 3000× at seeds 0 and 1),
    decreasing along the preset's γ list, and the gains, c_i(0) = 0.01, grow > 3× more at
    γ = 1."""
    preset = PRESETS["gamma_speeds_adaptation"]
    gammas = [float(g) for g in preset.compare_gammas.split(",")]
    assert gammas[0] == 0.0 and gammas[-1] == 1.0
    results = [engine.simulate(s) for s in
               presets.gamma_comparison(preset.build(seed=seed), gammas)]
    finals = np.array([r.ms_disagreement[-1] for r in results])
    assert all(r.n_diverged == 0 for r in results)
    assert finals[-1] < finals[0] / 10
    assert np.all(np.diff(finals) < 0)
    c0 = preset.build().c0
    growth = [float((r.mean_gain[-1] - c0).mean()) for r in results]
    assert growth[-1] > 3 * growth[0] > 0


def _initial_effort(scenario: engine.Scenario) -> np.ndarray:
    """|u_i(0)| = c_i Σ_i |K ξ_i| from x(0), with Σ_i = k1(k2 + σ_i/c_i)^μ (NumPy)."""
    P = engine.solve_sare(scenario.A, scenario.B, scenario.noise_matrix).P
    K = -scenario.B.T @ P
    W = np.asarray(scenario.adjacency)
    L = np.diag(W.sum(axis=1)) - W
    xi = L @ scenario.initial_state()
    sigma = np.einsum("ia,ab,ib->i", xi, P, xi)
    c = np.asarray(scenario.c0)
    Sigma = scenario.k1 * (scenario.k2 + sigma / c) ** scenario.mu
    return c * Sigma * np.linalg.norm(xi @ K.T, axis=1)


def test_effect_of_mu():
    """μ = 3 against its variant μ = 1: the peak control effort (at t = 0, equal to the exact
    c_i Σ_i |Kξ_i| to 1e-9) is > 100× larger, the gains grow less than half as much, and
    E|ϑ|²(T) is not lower."""
    preset = PRESETS["effect_of_mu"]
    mu3, mu1 = preset.build(), preset.build_variant()
    assert (mu3.mu, mu1.mu) == (3.0, 1.0)
    r3, r1 = _run("effect_of_mu"), _run("effect_of_mu", variant=True)
    assert r3.n_diverged == r1.n_diverged == 0
    for scenario, result in ((mu3, r3), (mu1, r1)):
        np.testing.assert_allclose(result.sample_input_norm[0, 0], _initial_effort(scenario),
                                   rtol=1e-9)
        assert np.nanmax(result.sample_input_norm[0]) == pytest.approx(
            result.sample_input_norm[0, 0].max())  # the peak is at the start
    assert r3.sample_input_norm[0].max() > 100 * r1.sample_input_norm[0].max()
    grow3 = float((r3.mean_gain[-1] - mu3.c0).mean())
    grow1 = float((r1.mean_gain[-1] - mu1.c0).mean())
    assert 0 < grow3 < 0.5 * grow1
    assert r3.ms_disagreement[-1] >= r1.ms_disagreement[-1]


# ---------------------------------------------------------------------------- numerics
def test_noise_too_strong_and_its_margin():
    """No SARE solution at noise scale 1; the margin found by bisection is the analytic
    √(−2a)/c = √(2·0.5)/1.5 = 2/3 of the unreachable state x₁ (dx₁ = a x₁ dt + c s x₁ dw is
    mean-square stable iff 2a + c²s² < 0), to 2e-3; and P₁₁ = 1/(1 − 2.25 s²) below it."""
    scenario = PRESETS["noise_too_strong"].build()
    a, c = scenario.A[0, 0], scenario.C[0, 0]
    assert scenario.B[0, 0] == 0 and not scenario.A[0, 1:].any() and not scenario.A[1:, 0].any()
    exact = math.sqrt(-2 * a) / c
    assert exact == pytest.approx(2 / 3)
    with pytest.raises(engine.SareError, match="mean-square"):
        engine.solve_sare(scenario.A, scenario.B, scenario.noise_matrix)
    with pytest.raises(engine.SareError):
        engine.simulate(scenario.replace(n_paths=2, T=0.1))
    margin = presets.sare_noise_margin(scenario)
    assert margin == pytest.approx(exact, rel=2e-3) and margin < scenario.noise_scale
    assert presets.sare_noise_margin(scenario.replace(C=2 * scenario.C)) == pytest.approx(
        exact / 2, rel=2e-3)
    scales = np.array([0.0, 0.3, 0.6, 0.65, 0.7, 1.0])
    lam = presets.lambda_max_by_noise_scale(scenario, scales)
    below = scales < exact
    assert np.all(np.isfinite(lam[below])) and np.all(np.isnan(lam[~below]))
    assert np.all(lam[below] >= 1.0 / (1.0 - 2.25 * scales[below] ** 2) - 1e-9)
    assert np.all(np.diff(lam[below]) > 0)
    # the variant, below the margin, solves and reaches agreement
    variant = PRESETS["noise_too_strong"].build_variant()
    assert variant.noise_scale < margin
    P = engine.solve_sare(variant.A, variant.B, variant.noise_matrix).P
    assert P[0, 0] == pytest.approx(1.0 / (1.0 - 2.25 * variant.noise_scale ** 2), rel=1e-8)
    result = engine.simulate(variant)
    assert result.n_diverged == 0 and result.ms_disagreement[-1] < result.ms_disagreement[0] / 100


def test_noise_margin_ends():
    """inf when the SARE solves at the upper end (noise on the actuated velocity of the
    oscillators), 0 when it fails without noise (an unstable state no input reaches)."""
    assert presets.sare_noise_margin(presets.oscillators(), upper=10.0) == math.inf
    unreachable = engine.Scenario(A=np.diag([0.5, 0.0]), B=[[0.0], [1.0]], C=np.eye(2))
    assert presets.sare_noise_margin(unreachable) == 0.0
    with pytest.raises(ValueError, match="upper"):
        presets.sare_noise_margin(unreachable, upper=-1.0)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_time_step_too_large(seed):
    """assets/presets/step_too_large.json: explicit Euler at dt = 0.01 from a fixed x(0) loses
    25–60 % of its 100 paths (measured 43, 46, 42, 40 at seeds 0–3); at dt/4, and with the
    implicit or tamed scheme at dt, none; those three agree on E|ϑ|²(T) within 10 %. The
    preset's own seed is 0; seeds 1–3 are what 'new random realisation' gives."""
    spec, scenario = _json_preset("step_too_large.json")
    assert scenario.scheme == "euler" and scenario.dt == 0.01 and scenario.x0 is not None
    scenario = scenario.replace(seed=seed)
    coarse = engine.simulate(scenario)
    assert 0.25 * scenario.n_paths < coarse.n_diverged < 0.6 * scenario.n_paths
    assert coarse.n_paths_used == scenario.n_paths - coarse.n_diverged
    fixed = [engine.simulate(scenario.replace(dt=scenario.dt / 4)),
             engine.simulate(scenario.replace(**spec["variant"])),
             engine.simulate(scenario.replace(scheme="tamed"))]
    assert spec["variant"] == {"scheme": "implicit"}
    assert [r.n_diverged for r in fixed] == [0, 0, 0]
    finals = np.array([r.ms_disagreement[-1] for r in fixed])
    assert finals.max() < 1.1 * finals.min()
