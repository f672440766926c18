"""Tests of engine.graphs.

Expected values are worked out by hand in the comments (convention: W[i, j] > 0 means agent i
receives from agent j, L = diag(W.sum(1)) - W, an arrow j -> i means information flows j to i).
"""

from __future__ import annotations

import dataclasses
import math
import re

import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal

import engine.graphs as graphs
from engine.errors import EngineError, GraphError
from engine.graphs import (
    GraphAnalysis,
    analyze_graph,
    complete_graph,
    laplacian,
    laplacian_csr,
    line_graph,
    random_graph,
    ring_graph,
    ring_with_chords,
    star_graph,
    to_networkx,
)

# ------------------------------------------------------------------------------------------
# Hand-worked small graphs
# ------------------------------------------------------------------------------------------


def chain3() -> np.ndarray:
    # 0 -> 1 -> 2: agent 1 receives from 0, agent 2 receives from 1
    W = np.zeros((3, 3))
    W[1, 0] = 1.0
    W[2, 1] = 1.0
    return W


def test_directed_chain():
    g = analyze_graph(chain3())
    assert isinstance(g, GraphAnalysis)
    assert g.n_agents == 3
    assert g.directed and g.connected and g.has_spanning_tree
    assert g.leader_set == (0,)
    assert g.follower_set == (1, 2)
    assert g.condensation_roots == ((0,),)
    # L = [[0, 0, 0], [-1, 1, 0], [0, -1, 1]]
    assert_array_equal(g.laplacian, [[0, 0, 0], [-1, 1, 0], [0, -1, 1]])
    assert_array_equal(g.laplacian_csr.toarray(), g.laplacian)
    assert isinstance(g.laplacian_csr, sp.csr_array)
    # M = 1: L11 = [[0]], r = [1]
    assert_array_equal(g.L11, [[0.0]])
    assert_array_equal(g.r, [1.0])
    assert g.lambda2_leader is None
    # L21 = [[-1], [0]], L22 = [[1, 0], [-1, 1]]
    assert_array_equal(g.L21, [[-1.0], [0.0]])
    assert_array_equal(g.L22, [[1.0, 0.0], [-1.0, 1.0]])
    # L22^T s = 1: [[1, -1], [0, 1]] s = [1, 1] -> s2 = 1, s1 = 1 + s2 = 2
    assert_allclose(g.s, [2.0, 1.0])
    # S L22 = [[2, 0], [-1, 1]]; S L22 + L22^T S = [[4, -1], [-1, 2]]
    # trace 6, det 7 -> eigenvalues 3 -+ sqrt(2)
    assert g.lambda1_follower == pytest.approx(3 - math.sqrt(2), rel=1e-12)
    # S L21 = [[-2], [0]] -> sigma_max = 2
    assert g.sigma_max_SL21 == pytest.approx(2.0, rel=1e-12)
    assert g.lambda2 is None  # directed
    text = g.summary()
    assert "directed" in text and "has a spanning tree" in text and "leaders {0}" in text
    assert "\n" not in text


def cycle_with_followers() -> np.ndarray:
    # root SCC: the unweighted cycle 0 -> 1 -> 2 -> 0; followers: 0 -> 3, 3 -> 4, 1 -> 4
    W = np.zeros((5, 5))
    W[1, 0] = W[2, 1] = W[0, 2] = 1.0
    W[3, 0] = 1.0
    W[4, 3] = 1.0
    W[4, 1] = 1.0
    return W


def test_root_cycle_with_two_followers():
    g = analyze_graph(cycle_with_followers())
    assert g.leader_set == (0, 1, 2)
    assert g.follower_set == (3, 4)
    assert g.condensation_roots == ((0, 1, 2),)
    # L11 rows: agent 0 receives from 2, 1 from 0, 2 from 1
    L11 = np.array([[1.0, 0, -1], [-1, 1, 0], [0, -1, 1]])
    assert_array_equal(g.L11, L11)
    # every column of L11 sums to zero -> r = 1/3 (1, 1, 1)
    assert_allclose(g.r, [1 / 3, 1 / 3, 1 / 3], rtol=1e-12)
    assert_allclose(g.r @ g.L11, 0.0, atol=1e-14)
    # R L11 + L11^T R = (1/3)(L11 + L11^T) = (1/3) * Laplacian(K3), eigenvalues 0, 1, 1
    assert g.lambda2_leader == pytest.approx(1.0, rel=1e-12)
    # agent 3 receives from 0; agent 4 from 3 and 1
    assert_array_equal(g.L21, [[-1.0, 0, 0], [0, -1, 0]])
    assert_array_equal(g.L22, [[1.0, 0], [-1, 2]])
    # L22^T s = 1: [[1, -1], [0, 2]] s = 1 -> s2 = 1/2, s1 = 1 + s2 = 3/2
    assert_allclose(g.s, [1.5, 0.5], rtol=1e-12)
    # S L22 + L22^T S = [[3, -1/2], [-1/2, 2]]: trace 5, det 23/4 -> (5 -+ sqrt 2) / 2
    assert g.lambda1_follower == pytest.approx((5 - math.sqrt(2)) / 2, rel=1e-12)
    # S L21 = diag(-3/2, -1/2) padded with a zero column -> sigma_max = 3/2
    assert g.sigma_max_SL21 == pytest.approx(1.5, rel=1e-12)


def test_weighted_cycle_r_by_hand():
    # 0 -> 1 (weight 1), 1 -> 2 (weight 2), 2 -> 0 (weight 4)
    W = np.zeros((3, 3))
    W[1, 0] = 1.0
    W[2, 1] = 2.0
    W[0, 2] = 4.0
    g = analyze_graph(W)
    # L11 = [[4, 0, -4], [-1, 1, 0], [0, -2, 2]]
    # r^T L11 = 0: column 0: 4 r0 - r1 = 0; column 1: r1 - 2 r2 = 0 -> r = r0 (1, 4, 2)
    # sum 1 -> r = (1/7, 4/7, 2/7)
    assert g.leader_set == (0, 1, 2) and g.follower_set == ()
    assert_allclose(g.r, [1 / 7, 4 / 7, 2 / 7], rtol=1e-12)
    assert_allclose(g.r @ g.L11, 0.0, atol=1e-14)
    # R L11 = (1/7)[[4, 0, -4], [-4, 4, 0], [0, -4, 4]]; adding its transpose gives
    # (4/7) * Laplacian(K3), eigenvalues 0, 12/7, 12/7
    assert g.lambda2_leader == pytest.approx(12 / 7, rel=1e-12)
    # no followers: empty blocks, the follower quantities are None
    assert g.L21.shape == (0, 3) and g.L22.shape == (0, 0) and g.s.shape == (0,)
    assert g.lambda1_follower is None and g.sigma_max_SL21 is None
    assert "no followers" in g.summary()


def test_no_spanning_tree_two_sources():
    # 0 -> 2 and 1 -> 2: two root components {0} and {1}
    W = np.zeros((3, 3))
    W[2, 0] = W[2, 1] = 1.0
    g = analyze_graph(W)
    assert g.directed and g.connected  # weakly connected
    assert not g.has_spanning_tree
    assert g.condensation_roots == ((0,), (1,))
    assert g.leader_set == () and g.follower_set == ()
    for name in ("L11", "L21", "L22", "r", "s", "lambda2_leader", "lambda1_follower",
                 "sigma_max_SL21", "lambda2"):
        assert getattr(g, name) is None, name
    assert "no spanning tree" in g.summary()


def test_undirected_disconnected():
    # edges {0, 1} and {2, 3}
    W = np.zeros((4, 4))
    W[0, 1] = W[1, 0] = W[2, 3] = W[3, 2] = 1.0
    g = analyze_graph(W)
    assert not g.directed
    assert not g.connected and not g.has_spanning_tree
    assert g.condensation_roots == ((0, 1), (2, 3))
    assert g.leader_set == ()
    assert g.lambda2 == pytest.approx(0.0, abs=1e-12)  # disconnected: λ2(L) = 0
    assert "not connected" in g.summary()


def test_undirected_path_of_three():
    # L = [[1, -1, 0], [-1, 2, -1], [0, -1, 1]]: characteristic polynomial λ(λ - 1)(λ - 3)
    g = analyze_graph(line_graph(3))
    assert not g.directed and g.connected and g.has_spanning_tree
    assert g.lambda2 == pytest.approx(1.0, rel=1e-12)
    assert g.leader_set == (0, 1, 2) and g.follower_set == ()
    # r = 1/3 and R L + L R = (2/3) L -> λ2 = 2/3
    assert_allclose(g.r, [1 / 3] * 3, rtol=1e-12)
    assert g.lambda2_leader == pytest.approx(2 / 3, rel=1e-12)
    assert g.lambda1_follower is None and g.sigma_max_SL21 is None
    assert "λ2(L)=1" in g.summary()


def test_single_node():
    g = analyze_graph([[0.0]])
    assert g.n_agents == 1
    assert not g.directed and g.connected and g.has_spanning_tree
    assert g.leader_set == (0,) and g.follower_set == ()
    assert_array_equal(g.L11, [[0.0]])
    assert_array_equal(g.r, [1.0])
    assert g.lambda2 is None and g.lambda2_leader is None
    assert g.lambda1_follower is None and g.sigma_max_SL21 is None
    g.summary()


def test_tiny_asymmetry_counts_as_undirected():
    W = line_graph(3)
    W[0, 1] += 1e-14  # relative asymmetry 1e-14 <= 1e-12
    g = analyze_graph(W)
    assert not g.directed
    assert_array_equal(g.weights, g.weights.T)
    W[0, 1] += 1e-9
    assert analyze_graph(W).directed


def test_result_is_frozen_and_read_only():
    g = analyze_graph(chain3())
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.n_agents = 4
    with pytest.raises(ValueError):
        g.laplacian[0, 0] = 1.0
    field_names = {f.name for f in dataclasses.fields(GraphAnalysis)}
    assert {"weights", "laplacian", "laplacian_csr", "n_agents", "directed", "connected",
            "has_spanning_tree", "leader_set", "follower_set", "L11", "L21", "L22", "r", "s",
            "lambda2_leader", "lambda1_follower", "sigma_max_SL21", "lambda2",
            "condensation_roots"} == field_names


def test_input_not_modified():
    W = chain3()
    before = W.copy()
    analyze_graph(W)
    assert_array_equal(W, before)


# ------------------------------------------------------------------------------------------
# Lemma checks as properties
# ------------------------------------------------------------------------------------------

weights_st = st.floats(0.1, 10.0, allow_nan=False, allow_infinity=False)


@st.composite
def digraphs_with_spanning_tree(draw) -> np.ndarray:
    n = draw(st.integers(1, 8))
    order = draw(st.permutations(range(n)))
    W = np.zeros((n, n))
    for k in range(1, n):
        # node order[k] receives from an earlier node: a spanning tree rooted at order[0]
        parent = order[draw(st.integers(0, k - 1))]
        W[order[k], parent] = draw(weights_st)
    extra = draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1), weights_st),
                          max_size=3 * n))
    for i, j, w in extra:
        if i != j:
            W[i, j] = w
    return W


@st.composite
def random_digraphs(draw) -> np.ndarray:
    n = draw(st.integers(1, 7))
    W = np.zeros((n, n))
    edges = draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1), weights_st),
                          max_size=2 * n))
    for i, j, w in edges:
        if i != j:
            W[i, j] = w
    return W


def roots_by_reachability(W: np.ndarray) -> set[int]:
    """Nodes from which information reaches every node (independent of networkx)."""
    n = W.shape[0]
    reach = np.eye(n, dtype=bool) | (W.T > 0)  # reach[j, i]: j -> i
    for k in range(n):  # Warshall transitive closure
        reach |= reach[:, [k]] & reach[[k], :]
    return {v for v in range(n) if reach[v].all()}


@settings(max_examples=150, deadline=None)
@given(digraphs_with_spanning_tree())
def test_lemma_properties(W):
    g = analyze_graph(W)
    n = W.shape[0]
    assert g.has_spanning_tree and len(g.condensation_roots) == 1
    leaders, followers = list(g.leader_set), list(g.follower_set)
    assert sorted(leaders + followers) == list(range(n))
    assert set(leaders) == roots_by_reachability(W)
    L = g.laplacian
    # lem-decomposition: leaders never receive from followers, so in the leaders-first order
    # L = [[L11, 0], [L21, L22]] (the upper-right block is zero)
    assert np.all(W[np.ix_(leaders, followers)] == 0)
    perm = leaders + followers
    Lp = L[np.ix_(perm, perm)]
    M = len(leaders)
    assert np.all(Lp[:M, M:] == 0)
    assert_array_equal(Lp[:M, :M], g.L11)
    assert_array_equal(Lp[M:, :M], g.L21)
    assert_array_equal(Lp[M:, M:], g.L22)
    # L11 is the Laplacian of the induced subgraph: rows sum to zero
    assert_allclose(g.L11.sum(axis=1), 0.0, atol=1e-12)
    scale = max(1.0, np.abs(L).max())
    # lem-strongly-connected: r > 0, sum 1, r^T L11 = 0; R L11 + L11^T R PSD, simple zero
    assert np.all(g.r > 0)
    assert g.r.sum() == pytest.approx(1.0)
    assert_allclose(g.r @ g.L11, 0.0, atol=1e-10 * scale)
    Q = np.diag(g.r) @ g.L11
    ev = np.linalg.eigvalsh(Q + Q.T)
    assert abs(ev[0]) <= 1e-10 * scale
    if M > 1:
        assert ev[1] > 1e-10 * scale
        assert g.lambda2_leader == pytest.approx(ev[1], rel=1e-8, abs=1e-12)
    else:
        assert g.lambda2_leader is None
    # lem-nonsingular-M: L22 a nonsingular M-matrix; s > 0; S L22 + L22^T S positive definite
    if followers:
        L22 = g.L22
        off = L22 - np.diag(np.diag(L22))
        assert np.all(off <= 0)  # Z-matrix
        assert np.all(np.linalg.eigvals(L22).real > 0)
        assert np.all(np.linalg.inv(L22) >= -1e-12)  # inverse-nonnegative
        assert_allclose(L22.T @ g.s, 1.0, rtol=1e-9)
        assert np.all(g.s > 0)
        P = np.diag(g.s) @ L22
        evf = np.linalg.eigvalsh(P + P.T)
        assert evf[0] > 0
        assert g.lambda1_follower == pytest.approx(evf[0], rel=1e-8)
        sv = np.linalg.svd(np.diag(g.s) @ g.L21, compute_uv=False)
        assert g.sigma_max_SL21 == pytest.approx(sv[0], rel=1e-8)
    else:
        assert g.lambda1_follower is None and g.sigma_max_SL21 is None


@settings(max_examples=150, deadline=None)
@given(random_digraphs())
def test_spanning_tree_iff_single_root(W):
    g = analyze_graph(W)
    roots = roots_by_reachability(W)
    assert g.has_spanning_tree == bool(roots)
    assert g.has_spanning_tree == (len(g.condensation_roots) == 1)
    if roots:
        assert set(g.leader_set) == roots
    else:
        assert g.leader_set == () and g.L11 is None
    # the roots partition into strongly connected components without incoming arrows
    members = [v for c in g.condensation_roots for v in c]
    assert len(members) == len(set(members))
    assert g.connected == nx.is_weakly_connected(nx.from_numpy_array(W.T, create_using=nx.DiGraph))


@settings(max_examples=60, deadline=None)
@given(random_digraphs())
def test_round_trips(W):
    g = analyze_graph(W)
    assert_array_equal(analyze_graph(to_networkx(W)).weights, g.weights)
    assert_array_equal(analyze_graph(sp.csr_array(W)).weights, g.weights)
    assert_array_equal(laplacian(W), g.laplacian)


# ------------------------------------------------------------------------------------------
# networkx and sparse input
# ------------------------------------------------------------------------------------------


def test_networkx_digraph_equals_array():
    G = nx.DiGraph()
    G.add_edge("b", "c")  # weight 1 by default
    G.add_edge("a", "b", weight=2.0)
    # nodes sorted: a=0, b=1, c=2; arrow a -> b means b receives from a: W[1, 0] = 2
    expected = np.zeros((3, 3))
    expected[1, 0] = 2.0
    expected[2, 1] = 1.0
    g = analyze_graph(G)
    assert_array_equal(g.weights, expected)
    assert g.leader_set == (0,)
    h = analyze_graph(expected)
    assert_array_equal(g.laplacian, h.laplacian)
    assert g.lambda1_follower == h.lambda1_follower


def test_networkx_graph_is_symmetric():
    G = nx.Graph()
    G.add_edges_from([(2, 1), (0, 1)])
    g = analyze_graph(G)
    assert not g.directed
    assert_array_equal(g.weights, line_graph(3))


def test_networkx_unsortable_nodes_keep_insertion_order():
    G = nx.DiGraph()
    G.add_nodes_from(["x", 1, (2, 3)])  # str, int, tuple: not sortable
    G.add_edge("x", 1)
    G.add_edge(1, (2, 3))
    assert_array_equal(analyze_graph(G).weights, chain3())


def test_networkx_round_trip():
    W = cycle_with_followers()
    W[4, 1] = 2.5
    G = to_networkx(W)
    assert isinstance(G, nx.DiGraph)
    assert G[1][4]["weight"] == 2.5  # 1 -> 4: agent 4 receives from 1
    assert_array_equal(analyze_graph(G).weights, W)
    U = to_networkx(ring_graph(5))
    assert type(U) is nx.Graph and U.number_of_edges() == 5


def test_sparse_input_equals_dense():
    W = cycle_with_followers()
    g, h = analyze_graph(W), analyze_graph(sp.csr_array(W))
    assert isinstance(h.weights, np.ndarray)  # small N: dense fields whatever the input
    for name in ("weights", "laplacian", "L11", "L21", "L22", "r", "s"):
        assert_allclose(getattr(h, name), getattr(g, name), rtol=1e-12, atol=1e-14)
    assert h.lambda1_follower == pytest.approx(g.lambda1_follower)
    assert_array_equal(laplacian_csr(sp.coo_array(W)).toarray(), laplacian(W))


def test_read_only_sparse_input_is_analysed_and_never_modified():
    # a Scenario freezes the CSR arrays of its adjacency; _validate must work on a copy
    W = sp.csr_array((np.array([1.0, 0.0, 2.0, 3.0]), (np.array([1, 1, 2, 2]),
                                                       np.array([0, 2, 1, 1]))), shape=(3, 3))
    data, indices, indptr = W.data.copy(), W.indices.copy(), W.indptr.copy()
    for part in (W.data, W.indices, W.indptr):
        part.setflags(write=False)
    g = analyze_graph(W)
    # duplicates summed (W[2, 1] = 2 + 3) and the explicit zero W[1, 2] dropped
    assert_array_equal(g.weights, [[0, 0, 0], [1, 0, 0], [0, 5, 0]])
    assert g.leader_set == (0,) and g.follower_set == (1, 2)
    assert_array_equal(laplacian_csr(W).toarray(), laplacian(W.toarray()))
    assert_array_equal(W.data, data)
    assert_array_equal(W.indices, indices)
    assert_array_equal(W.indptr, indptr)


def test_large_graph_path_matches_dense(monkeypatch):
    # the same directed graph analysed with dense LAPACK and with the sparse iterative path
    rng = np.random.default_rng(7)
    n, n_leaders = 40, 15
    W = np.zeros((n, n))
    for i in range(n_leaders):  # weighted ring among the leaders plus chords
        W[(i + 1) % n_leaders, i] = rng.uniform(0.5, 2)
    for _ in range(20):
        i, j = rng.integers(0, n_leaders, 2)
        if i != j:
            W[i, j] = rng.uniform(0.5, 2)
    for i in range(n_leaders, n):  # each follower receives from an earlier node (+ extras)
        W[i, rng.integers(0, i)] = rng.uniform(0.5, 2)
        j = rng.integers(n_leaders, n)
        if j != i:
            W[i, j] = rng.uniform(0.5, 2)
    g = analyze_graph(W)
    monkeypatch.setattr(graphs, "DENSE_LIMIT", 10)
    h = analyze_graph(W)
    assert isinstance(h.weights, sp.csr_array) and isinstance(h.L22, sp.csr_array)
    assert h.leader_set == g.leader_set == tuple(range(n_leaders))
    assert_allclose(h.L22.toarray(), g.L22)
    assert_allclose(h.r, g.r, rtol=1e-9)
    assert_allclose(h.s, g.s, rtol=1e-9)
    assert h.lambda2_leader == pytest.approx(g.lambda2_leader, rel=1e-6)
    assert h.lambda1_follower == pytest.approx(g.lambda1_follower, rel=1e-6)
    assert h.sigma_max_SL21 == pytest.approx(g.sigma_max_SL21, rel=1e-8)
    # undirected through the sparse path: C30 has λ2 = 2 - 2 cos(2π/30)
    u = analyze_graph(ring_graph(30))
    assert isinstance(u.laplacian, sp.csr_array)
    assert u.lambda2 == pytest.approx(2 - 2 * math.cos(2 * math.pi / 30), rel=1e-6)
    assert u.lambda2_leader == pytest.approx(2 * u.lambda2 / 30, rel=1e-12)


# ------------------------------------------------------------------------------------------
# Generators
# ------------------------------------------------------------------------------------------


def _check_weight_matrix(W: np.ndarray, n: int) -> None:
    assert isinstance(W, np.ndarray) and W.dtype == float and W.shape == (n, n)
    assert np.all(np.diag(W) == 0)


def test_ring_graph():
    W = ring_graph(6)
    _check_weight_matrix(W, 6)
    assert_array_equal(W.sum(axis=1), 2.0)
    g = analyze_graph(W)
    # C6: eigenvalues 2 - 2 cos(2πk/6); k = 1 gives 2 - 1 = 1
    assert not g.directed and g.connected and g.lambda2 == pytest.approx(1.0)
    D = ring_graph(5, directed=True)
    _check_weight_matrix(D, 5)
    assert D[1, 0] == 1 and D[0, 4] == 1 and D.sum() == 5  # 0 -> 1 -> ... -> 4 -> 0
    d = analyze_graph(D)
    assert d.directed and d.leader_set == tuple(range(5)) and d.follower_set == ()
    # in-degrees all 1 -> r = 1/5; L + L^T = Laplacian(C5) -> λ2 = (2 - 2 cos(2π/5)) / 5
    assert_allclose(d.r, 0.2)
    assert d.lambda2_leader == pytest.approx((2 - 2 * math.cos(2 * math.pi / 5)) / 5)


def test_line_graph():
    W = line_graph(4)
    _check_weight_matrix(W, 4)
    assert_array_equal(W.sum(axis=1), [1, 2, 2, 1])
    D = line_graph(4, directed=True)
    assert_array_equal(np.argwhere(D), [[1, 0], [2, 1], [3, 2]])  # 0 -> 1 -> 2 -> 3
    d = analyze_graph(D)
    assert d.leader_set == (0,) and d.follower_set == (1, 2, 3)
    # L22 lower bidiagonal (1 on, -1 below): L22^T s = 1 -> s = (3, 2, 1)
    assert_allclose(d.s, [3, 2, 1])
    assert_array_equal(line_graph(1), [[0.0]])


def test_star_graph():
    W = star_graph(5)
    _check_weight_matrix(W, 5)
    assert_array_equal(W.sum(axis=1), [4, 1, 1, 1, 1])
    # star K(1,4): Laplacian eigenvalues 0, 1, 1, 1, 5
    assert analyze_graph(W).lambda2 == pytest.approx(1.0)
    D = star_graph(5, directed=True)
    assert_array_equal(D[:, 0], [0, 1, 1, 1, 1]) and D[:, 1:].sum() == 0  # centre outward
    d = analyze_graph(D)
    assert d.leader_set == (0,)
    # L22 = I, s = 1, S L22 + L22^T S = 2 I; S L21 = -(1,1,1,1)^T with norm 2
    assert d.lambda1_follower == pytest.approx(2.0)
    assert d.sigma_max_SL21 == pytest.approx(2.0)


def test_complete_graph():
    W = complete_graph(4)
    _check_weight_matrix(W, 4)
    assert_array_equal(W, np.ones((4, 4)) - np.eye(4))
    assert analyze_graph(W).lambda2 == pytest.approx(4.0)  # K_n: eigenvalues 0, n, ..., n


def test_random_graph_reproducible():
    A = random_graph(30, 0.2, seed=3)
    _check_weight_matrix(A, 30)
    assert_array_equal(A, random_graph(30, 0.2, seed=3))
    assert_array_equal(A, A.T)
    assert not np.array_equal(A, random_graph(30, 0.2, seed=4))
    D = random_graph(30, 0.2, seed=3, directed=True)
    assert_array_equal(D, random_graph(30, 0.2, seed=3, directed=True))
    assert not np.array_equal(D, D.T)
    assert random_graph(6, 0.0, seed=0).sum() == 0
    assert_array_equal(random_graph(6, 1.0, seed=0), complete_graph(6))
    assert_array_equal(random_graph(6, 1.0, seed=0, directed=True), complete_graph(6))


def test_ring_with_chords_small():
    W = ring_with_chords(20, mean_degree=4, seed=1)
    _check_weight_matrix(W, 20)
    assert_array_equal(W, W.T)
    assert all(W[i, (i + 1) % 20] == 1 for i in range(20))  # the ring is there
    # 20 ring edges + round(20 * (4 - 2) / 2) = 20 chords -> 40 edges, mean degree 80 / 20 = 4
    assert W.sum() == 80
    S = ring_with_chords(20, mean_degree=4, seed=1, sparse=True)
    assert isinstance(S, sp.csr_array)
    assert_array_equal(S.toarray(), W)
    assert not np.array_equal(W, ring_with_chords(20, mean_degree=4, seed=2))
    # nearly complete (dense regime of the sampler): 8 nodes, mean degree 7 -> complete
    assert_array_equal(ring_with_chords(8, mean_degree=7, seed=0), complete_graph(8))


def test_ring_with_chords_ten_thousand():
    n = 10_000
    W = ring_with_chords(n, sparse=True)
    assert isinstance(W, sp.csr_array) and W.shape == (n, n)
    assert W.diagonal().sum() == 0
    mean_degree = W.sum() / n
    assert abs(mean_degree - 4) <= 0.4
    g = analyze_graph(W)
    assert not g.directed and g.connected and g.has_spanning_tree
    assert isinstance(g.laplacian, sp.csr_array)  # N > DENSE_LIMIT: sparse matrix fields
    assert g.lambda2 is not None and g.lambda2 > 0


# ------------------------------------------------------------------------------------------
# Validation
# ------------------------------------------------------------------------------------------


def test_negative_weight_named():
    W = np.zeros((4, 4))
    W[2, 3] = -1.0
    message = "W[2, 3] = -1 is negative: weights must be ≥ 0"
    with pytest.raises(GraphError, match=re.escape(message)):
        analyze_graph(W)


def test_nan_and_inf_named():
    W = np.zeros((3, 3))
    W[0, 2] = np.nan
    with pytest.raises(GraphError, match=re.escape("W[0, 2] = nan is not finite")):
        analyze_graph(W)
    W[0, 2] = 0.0
    W[1, 0] = np.inf
    with pytest.raises(GraphError, match=re.escape("W[1, 0] = inf is not finite")):
        analyze_graph(W)


def test_self_loop_named():
    W = np.zeros((3, 3))
    W[1, 1] = 0.5
    with pytest.raises(GraphError, match=re.escape("W[1, 1] = 0.5: self loops are not allowed")):
        analyze_graph(W)


def test_shape_errors():
    with pytest.raises(GraphError, match=re.escape("`W`: must be a square N×N matrix, "
                                                   "found shape (2, 3)")) as info:
        analyze_graph(np.zeros((2, 3)))
    assert info.value.field == "W"
    with pytest.raises(GraphError, match=re.escape("found shape (4,)")):
        analyze_graph(np.zeros(4))
    with pytest.raises(GraphError, match="empty"):
        analyze_graph(np.zeros((0, 0)))
    with pytest.raises(GraphError, match="numeric"):
        analyze_graph([[0, 1], [1]])
    with pytest.raises(GraphError, match="complex"):
        analyze_graph(np.zeros((2, 2), dtype=complex))
    with pytest.raises(GraphError, match="no nodes"):
        analyze_graph(nx.DiGraph())


def test_validation_of_sparse_and_networkx_input():
    S = sp.csr_array(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -2.0], [1.0, 0.0, 0.0]]))
    with pytest.raises(GraphError, match=re.escape("W[1, 2] = -2 is negative")):
        analyze_graph(S)
    with pytest.raises(GraphError, match=re.escape("W[0, 0] = 3: self loops")):
        analyze_graph(sp.csr_array(np.diag([3.0, 0.0])))
    G = nx.DiGraph()
    G.add_edge("a", "b", weight=-1.0)
    # arrow a -> b is W[b, a] = W[1, 0]
    with pytest.raises(GraphError, match=re.escape("W[1, 0] = -1 is negative")) as info:
        analyze_graph(G)
    assert "'a' -> 'b'" in str(info.value)
    G = nx.DiGraph()
    G.add_edge("a", "a")
    with pytest.raises(GraphError, match="self loops.*node 'a'"):
        analyze_graph(G)


def test_errors_are_engine_errors_and_laplacian_validates():
    with pytest.raises(EngineError):
        laplacian([[0.0, -1.0], [0.0, 0.0]])
    with pytest.raises(ValueError):
        laplacian_csr([[1.0]])
    assert_array_equal(laplacian(chain3()), [[0, 0, 0], [-1, 1, 0], [0, -1, 1]])
    assert_array_equal(laplacian_csr(chain3()).toarray(), laplacian(chain3()))
    with pytest.raises(GraphError, match="`n`"):
        ring_graph(2)
    with pytest.raises(GraphError, match="`p`"):
        random_graph(5, 1.5, seed=0)
    with pytest.raises(GraphError, match="`mean_degree`"):
        ring_with_chords(10, mean_degree=12)
