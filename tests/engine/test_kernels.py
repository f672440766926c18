"""The numba kernel against an independent plain-NumPy implementation of the same equations.

Both integrate the very same Brownian increments (``engine.brownian_increments`` reproduces the
kernel's draws), so every recorded quantity must agree to rounding: x_i, c_i, Σ_i and |u_i| of
every path at every step, for every protocol × scheme × noise model, and the ensemble
statistics of the Result. The reference lives in ``conftest.py`` (fixture ``reference``); the
implicit scheme there is a dense ``np.linalg.solve`` of the full N·n system, a different method
from the kernel's Woodbury reduction to an N·m system.

The parameters are deliberately generic (γ ≠ 0, μ ≠ 1, k1, k2 ≠ 1, n = 3, m = 2, a directed
graph with unequal weights, random x(0) and c(0), noise_scale ≠ 1, a full non-diagonal C) so
that a wrong or missing term shows up; ``test_reference_comparison_has_power`` checks that.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.sparse as sp

import engine
from engine.graphs import ring_with_chords

RTOL = 1e-10

A3 = np.array([[-0.4, 1.1, 0.0], [-0.7, 0.2, 0.5], [0.3, -0.2, -1.3]])
B32 = np.array([[0.0, 1.0], [1.0, 0.3], [0.2, -0.5]])
C3 = np.array([[0.3, 0.1, 0.0], [-0.2, 0.4, 0.1], [0.0, 0.15, -0.25]])



def _directed_weights() -> np.ndarray:
    """5 agents, W[i, j] > 0: i receives from j; unequal weights, a spanning tree from 0."""
    W = np.zeros((5, 5))
    for i, j, w in [(1, 0, 0.7), (2, 1, 1.6), (0, 2, 0.4), (3, 0, 2.2), (3, 2, 0.5),
                    (4, 3, 1.3), (4, 1, 0.9), (2, 4, 0.3)]:
        W[i, j] = w
    return W


def _generic(**changes) -> engine.Scenario:
    rng = np.random.default_rng(7)
    x0 = rng.uniform(-0.8, 0.8, (5, 3))
    c0 = rng.uniform(0.5, 2.0, 5)
    base = engine.Scenario(
        A=A3, B=B32, C=C3, adjacency=_directed_weights(), gamma=0.7, mu=1.7, k1=1.3, k2=0.6,
        c0=c0, x0=x0, T=0.05, dt=1e-3, n_paths=4, n_sample_paths=4, record_every=1,
        noise_scale=0.8, seed=11,
    )
    return base.replace(**changes)


def _compare_samples(result, ref, reference, protocol):
    assert result.n_diverged == 0 and np.all(ref.diverged_step < 0)
    assert np.allclose(result.t, ref.t, rtol=0, atol=1e-15)
    assert reference.rel(result.sample_x, ref.x) < RTOL
    assert reference.rel(result.sample_gain, ref.c) < RTOL
    if protocol == "none":
        # no control: Σ_i and u_i are identically zero, the gains stay at c(0)
        assert np.all(result.sample_sigma_gain == 0.0)
        assert np.all(result.sample_input_norm == 0.0)
        assert np.all(result.sample_gain == result.scenario.c0)
    else:
        assert reference.rel(result.sample_sigma_gain, ref.sigma_gain) < RTOL
        assert reference.rel(result.sample_input_norm, ref.input_norm) < RTOL


# Regression (bug found by this suite, fixed in fcfa218): the Milstein branch used to update
# x[i, a] in place inside its loop over a and then evaluate C̃² x_i on the partly updated x_i,
# wrong whenever C̃² has off-diagonal entries (C3 here; not the paper's diagonal C).
CASES = list(itertools.product(engine.PROTOCOLS, engine.SCHEMES, engine.NOISE_MODELS))


@pytest.mark.parametrize(("protocol", "scheme", "noise"), CASES,
                         ids=["-".join(c) for c in CASES])
def test_kernel_matches_numpy_step_by_step(protocol, scheme, noise, reference):
    scenario = _generic(protocol=protocol, scheme=scheme, noise=noise)
    result = engine.simulate(scenario)
    dW = engine.brownian_increments(scenario, np.arange(scenario.n_paths))
    assert dW.shape == (4, scenario.n_steps, 1 if noise == "common" else 5)
    ref = reference.run(scenario, dW)
    _compare_samples(result, ref, reference, protocol)
    # the run is not trivial: the states moved and (with control) the gains grew
    assert np.max(np.abs(ref.x[:, -1] - ref.x[:, 0])) > 1e-2
    if protocol != "none":
        assert np.all(ref.c[:, -1] > ref.c[:, 0])


# n = 2, m = 1 (the paper's sizes) runs through the kernel's specialised drift and explicit
# step: the same comparison there, with a full C and a non-symmetric A.
A2 = np.array([[-0.4, 1.1], [-0.7, 0.2]])
B21 = np.array([[0.3], [1.0]])
C2 = np.array([[0.3, 0.1], [-0.2, 0.4]])


def _two_state_run(reference, seed: int, **changes):
    """n = 2, m = 1 (the kernel's own loops for the paper's sizes): the scenario, the engine's
    result and the NumPy reference on the same increments (4 paths), x0 drawn with ``seed``."""
    x0 = np.random.default_rng(seed).uniform(-0.8, 0.8, (5, 2))
    scenario = _generic(A=A2, B=B21, C=C2, x0=x0, **changes)
    return (scenario, engine.simulate(scenario),
            reference.run(scenario, engine.brownian_increments(scenario, range(4))))


@pytest.mark.parametrize(("protocol", "scheme", "noise"), CASES,
                         ids=["-".join(c) for c in CASES])
def test_kernel_matches_numpy_for_two_states_one_input(protocol, scheme, noise, reference):
    scenario, result, ref = _two_state_run(reference, 8, protocol=protocol, scheme=scheme,
                                           noise=noise)
    _compare_samples(result, ref, reference, protocol)
    assert np.max(np.abs(ref.x[:, -1] - ref.x[:, 0])) > 1e-2
    if protocol != "none":
        assert np.all(ref.c[:, -1] > ref.c[:, 0])
    if scheme == "milstein":  # the correction term is in: Euler on the same increments differs
        euler = reference.run(scenario.replace(scheme="euler"),
                              engine.brownian_increments(scenario, range(4)))
        assert reference.rel(euler.x, ref.x) > 1e3 * RTOL


@pytest.mark.parametrize("noise", engine.NOISE_MODELS)
@pytest.mark.parametrize("scheme", engine.SCHEMES)
def test_kernel_matches_numpy_for_the_papers_protocol(scheme, noise, reference):
    """The paper's protocol (unified, μ = 1) at n = 2, m = 1, where the kernel's drift takes
    its own branch (no power) in the specialised loops."""
    _, result, ref = _two_state_run(reference, 9, protocol="unified", mu=1.0, scheme=scheme,
                                    noise=noise)
    _compare_samples(result, ref, reference, "unified")
    assert np.all(ref.c[:, -1] > ref.c[:, 0])


@pytest.mark.parametrize("noise", engine.NOISE_MODELS)
@pytest.mark.parametrize("protocol", list(engine.PROTOCOLS))
def test_milstein_matches_numpy_with_diagonal_noise(protocol, noise, reference):
    """With a diagonal C (as in the paper) C̃² is diagonal and the Milstein step is checked."""
    C = np.diag([0.35, -0.5, 0.6])
    scenario = _generic(protocol=protocol, scheme="milstein", noise=noise, C=C)
    result = engine.simulate(scenario)
    ref = reference.run(scenario, engine.brownian_increments(scenario, range(4)))
    _compare_samples(result, ref, reference, protocol)
    # the correction term matters at this tolerance: Euler on the same increments differs
    euler = reference.run(scenario.replace(scheme="euler"),
                          engine.brownian_increments(scenario, range(4)))
    assert reference.rel(euler.x, ref.x) > 1e3 * RTOL


def test_reference_comparison_has_power(reference):
    """Dropping or changing any single ingredient moves the reference well beyond RTOL."""
    scenario = _generic(protocol="unified", scheme="tamed", noise="independent")
    result = engine.simulate(scenario)
    dW = engine.brownian_increments(scenario, range(4))
    gains = engine.protocol_gains(scenario)
    mutants = {
        "gamma": scenario.replace(gamma=0.0),
        "mu": scenario.replace(mu=1.0),
        "k1": scenario.replace(k1=1.0),
        "k2": scenario.replace(k2=1.0),
        "noise_scale": scenario.replace(noise_scale=1.0),
        "protocol": scenario.replace(protocol="remark"),
        "scheme": scenario.replace(scheme="euler"),
        "weights": scenario.replace(adjacency=(_directed_weights() > 0).astype(float)),
    }
    for name, mutant in mutants.items():
        ref = reference.run(mutant, dW, gains=gains)
        diff = max(reference.rel(result.sample_x, ref.x), reference.rel(result.sample_gain, ref.c))
        assert diff > 1e4 * RTOL, name
    ref = reference.run(scenario, engine.brownian_increments(scenario.replace(seed=12), range(4)))
    assert reference.rel(result.sample_x, ref.x) > 1e4 * RTOL  # other increments


def _check_statistics(result, ref, reference):
    stats = reference.statistics(ref)
    assert result.n_paths_used == result.n_paths_done == ref.x.shape[0]
    for name in ("ms_relative_error", "ms_disagreement", "mean_gain",
                 "disagreement_quantiles", "component_error_quantiles", "gain_quantiles"):
        got, want = getattr(result, name), stats[name]
        assert got.shape == want.shape, name
        assert reference.rel(got, want) < RTOL, name
    assert result.quantile_levels == (0.1, 0.5, 0.9)


@pytest.mark.parametrize(
    ("n_agents", "protocol", "scheme", "noise"),
    [(5, "unified", "tamed", "common"), (5, "remark", "implicit", "independent"),
     (10, "undirected", "euler", "common")],
)
def test_ensemble_statistics_match_numpy(n_agents, protocol, scheme, noise, reference):
    """Means and (exact, ≤ 1000 paths) quantiles of the Result from the NumPy states."""
    if n_agents == 5:
        scenario = _generic(protocol=protocol, scheme=scheme, noise=noise, n_paths=40,
                            n_sample_paths=0)
    else:  # 10 agents: the gain bands keep only the first 8
        W = engine.graphs.ring_graph(10) * 1.5
        W[0, 5] = W[5, 0] = 0.8
        x0 = np.random.default_rng(3).uniform(-1, 1, (10, 3))
        scenario = _generic(protocol=protocol, scheme=scheme, noise=noise, n_paths=40,
                            n_sample_paths=0, adjacency=W, x0=x0, c0=1.2)
    result = engine.simulate(scenario)
    ref = reference.run(scenario, engine.brownian_increments(scenario, range(40)))
    assert result.gain_quantiles.shape == (3, ref.t.size, min(n_agents, 8))
    _check_statistics(result, ref, reference)


@pytest.mark.parametrize("scheme", ["euler", "tamed", "implicit"])
def test_sparse_ring_with_chords_200_agents(scheme, reference):
    """N = 200 agents on a CSR graph; the reference applies W with scipy.sparse.

    (Small x(0): with degrees up to 10 a large σ_i would make explicit Euler unstable.)"""
    W = ring_with_chords(200, mean_degree=4, seed=5, sparse=True)
    assert sp.issparse(W)
    rng = np.random.default_rng(21)
    A = np.array([[-0.3, 1.0], [-1.0, -0.2]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[0.2, 0.1], [0.0, 0.3]])
    scenario = engine.Scenario(
        A=A, B=B, C=C, adjacency=W, protocol="unified", gamma=0.4, mu=1.3, k1=0.9, k2=1.4,
        c0=rng.uniform(0.8, 1.5, 200), x0=rng.uniform(-0.25, 0.25, (200, 2)), T=0.01, dt=1e-3,
        n_paths=3, n_sample_paths=3, record_every=5, scheme=scheme, seed=3,
    )
    result = engine.simulate(scenario)
    ref = reference.run(scenario, engine.brownian_increments(scenario, range(3)))
    assert result.sample_x.shape == (3, 3, 200, 2)
    _compare_samples(result, ref, reference, "unified")
    _check_statistics(result, ref, reference)
