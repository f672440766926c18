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


def _random_digraph(N, density, seed):
    rng = np.random.default_rng(seed)
    W = np.where(rng.random((N, N)) < density, rng.uniform(0.2, 2.0, (N, N)), 0.0)
    np.fill_diagonal(W, 0.0)
    for i in range(1, N):  # a spanning tree rooted at 0, in a random order
        W[i, rng.integers(0, i)] = 1.0
    perm = rng.permutation(N)
    return W[np.ix_(perm, perm)]


@pytest.mark.parametrize("seed", range(6))
def test_fill_pattern_holds_every_nonzero_of_the_elimination(seed):
    """The skipped entries of the lane-parallel elimination really stay zero: eliminate
    I + D·L in NumPy (no pivoting, random positive D) and look where the factors are nonzero."""
    from engine._simulate import lu_fill_pattern

    rng = np.random.default_rng(100 + seed)
    N = int(rng.integers(2, 14))
    W = _random_digraph(N, float(rng.uniform(0.05, 0.4)), seed)
    L = np.diag(W.sum(axis=1)) - W
    pattern = lu_fill_pattern(L)
    assert np.all(pattern[L != 0]) and np.all(np.diag(pattern))
    M = np.eye(N) + 0.3 * L * rng.uniform(0.5, 3.0, N)[None, :]
    touched = M != 0
    for col in range(N):
        for row in range(col + 1, N):
            factor = M[row, col] / M[col, col]
            M[row, col:] -= factor * M[col, col:]
            touched[row, col + 1:] |= M[row, col + 1:] != 0
    assert not np.any(touched & ~pattern)
    # and the pattern is not the trivially safe full matrix on a sparse graph
    if N >= 8 and (L != 0).mean() < 0.2:
        assert not pattern.all()


@pytest.mark.parametrize("seed", range(3))
def test_m_matrix_elimination_on_random_sparse_graphs(seed, reference):
    """Graphs with much fill-in (random order of a spanning tree plus chords), N = 9."""
    W = _random_digraph(9, 0.12, seed)
    rng = np.random.default_rng(seed)
    scenario = _scenario(adjacency=W, x0=rng.uniform(-2, 2, (9, 2)),
                         c0=rng.uniform(0.5, 2.0, 9))
    result = engine.simulate(scenario)
    ref = reference.run(scenario, engine.brownian_increments(scenario, range(5)))
    assert reference.rel(result.sample_x, ref.x) < RTOL
    assert reference.rel(result.sample_gain, ref.c) < RTOL
