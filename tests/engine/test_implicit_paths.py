"""The implicit scheme's two solvers: lane-parallel elimination without pivoting (m = 1 and
K F B ≤ 0, i.e. the SARE gains) and the pivoting per-path solve (any other K), both against
the dense NumPy reference of conftest.py on the same Brownian increments."""

from __future__ import annotations

import numpy as np
import pytest

import engine

RTOL = 1e-10


def _scenario(**changes):
    rng = np.random.default_rng(3)
    base = engine.presets.paper_directed(
        x0=rng.uniform(-2, 2, (6, 2)), c0=rng.uniform(0.5, 2.0, 6), gamma=0.4, mu=1.5,
        k1=1.2, k2=0.7, T=0.05, dt=1e-3, n_paths=5, n_sample_paths=5, record_every=1,
        scheme="implicit", seed=5)
    return base.replace(**changes)


@pytest.mark.parametrize("noise", engine.NOISE_MODELS)
@pytest.mark.parametrize("protocol", ["unified", "remark", "undirected"])
def test_m_matrix_elimination_matches_dense_solve(protocol, noise, reference):
    scenario = _scenario(protocol=protocol, noise=noise)
    gains = engine.protocol_gains(scenario)
    F = np.linalg.inv(np.eye(2) - scenario.dt * scenario.A)
    assert (gains.K @ F @ scenario.B)[0, 0] < 0  # the fast path is the one exercised
    result = engine.simulate(scenario)
    ref = reference.run(scenario, engine.brownian_increments(scenario, range(5)))
    assert reference.rel(result.sample_x, ref.x) < RTOL
    assert reference.rel(result.sample_gain, ref.c) < RTOL
    assert np.max(np.abs(ref.x[:, -1] - ref.x[:, 0])) > 1e-2


def test_pivoting_solve_for_a_gain_of_the_other_sign(reference):
    """K = +BᵀP makes K F B > 0: the matrix is no M-matrix and the pivoting path is used."""
    base = _scenario(protocol="undirected")
    K = -engine.protocol_gains(base).K
    scenario = base.replace(K=K)
    result = engine.simulate(scenario)
    ref = reference.run(scenario, engine.brownian_increments(scenario, range(5)))
    assert reference.rel(result.sample_x, ref.x) < RTOL


def test_stiff_start_large_network_stays_finite_and_decays():
    """N = 40 ring, the stiff unified μ = 3 start: no divergence, disagreement decays."""
    W = engine.graphs.ring_graph(40)
    x0 = np.random.default_rng(0).uniform(-10, 10, (40, 2))
    s = engine.Scenario(adjacency=W, mu=3.0, x0=x0, T=0.5, n_paths=16, scheme="implicit")
    r = engine.simulate(s)
    assert r.n_diverged == 0
    assert r.ms_disagreement[-1] < 0.5 * r.ms_disagreement[0]
