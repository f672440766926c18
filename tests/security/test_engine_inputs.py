"""Inputs a user or another program can hand the engine: large sparse graphs, bad CLI files.

Every bad input must end in one ``error: ...`` line and exit status 2 (never a traceback), and
a large sparse topology must be analysed without a dense N×N matrix.
"""

from __future__ import annotations

import time
import tracemalloc

import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp

import engine
from engine.graphs import DENSE_LIMIT

N_LARGE = 5000
# a dense float N×N matrix at N_LARGE: 200 MB; the sparse path needs a few tens of MB at most
DENSE_BYTES = N_LARGE * N_LARGE * 8


# ------------------------------------------------------------------------------------------
# Large sparse topologies
# ------------------------------------------------------------------------------------------


def flow_graph(W: sp.csr_array) -> nx.DiGraph:
    """Reference flow graph: an arrow j -> i for every W[i, j] > 0, built by networkx."""
    G = nx.DiGraph()
    G.add_nodes_from(range(W.shape[0]))
    coo = sp.coo_array(W)
    G.add_edges_from((int(j), int(i)) for i, j, w in zip(coo.row, coo.col, coo.data,
                                                          strict=True) if w > 0)
    return G


def ring(n: int) -> sp.csr_array:
    return sp.csr_array(nx.to_scipy_sparse_array(nx.cycle_graph(n), dtype=float, format="csr"))


def two_rings(n: int) -> sp.csr_array:
    half = n // 2
    G = nx.union(nx.cycle_graph(half), nx.cycle_graph(range(half, n)))
    return sp.csr_array(nx.to_scipy_sparse_array(G, nodelist=range(n), dtype=float,
                                                 format="csr"))


def digraph_with_tree(n: int, seed: int) -> sp.csr_array:
    """Directed ring on the first n // 50 agents (the leaders); every other agent receives from
    an earlier one (a spanning tree) plus 2n random arrows from earlier agents."""
    rng = np.random.default_rng(seed)
    m = max(3, n // 50)
    rows = [(i + 1) % m for i in range(m)] + list(range(m, n))
    cols = list(range(m)) + [int(rng.integers(0, i)) for i in range(m, n)]
    extra = rng.integers(m, n, size=2 * n)
    rows += list(extra)
    cols += [int(rng.integers(0, i)) for i in extra]
    W = sp.csr_array((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    W.sum_duplicates()
    W.data[:] = rng.uniform(0.5, 2.0, W.nnz)
    return W


def random_digraph(n: int, seed: int) -> sp.csr_array:
    """Uniform random arrows, mean in-degree 3: many source components, no spanning tree."""
    W = sp.random_array((n, n), density=3.0 / n, format="csr", rng=np.random.default_rng(seed))
    W.setdiag(0.0)
    W.eliminate_zeros()
    return sp.csr_array(W)


def assert_structure_matches_networkx(g: engine.GraphAnalysis, W: sp.csr_array) -> None:
    G = flow_graph(W)
    n = W.shape[0]
    assert g.n_agents == n
    assert g.connected == nx.is_weakly_connected(G)
    # spanning tree iff some node reaches every node; the leaders are exactly those nodes
    if g.has_spanning_tree:
        v = g.leader_set[0]
        assert nx.descendants(G, v) | {v} == set(range(n))
        assert set(g.leader_set) == nx.ancestors(G, v) | {v}
        assert set(g.follower_set) == set(range(n)) - set(g.leader_set)
    else:
        assert g.leader_set == () and g.follower_set == ()
    C = nx.condensation(G)
    sources = sorted((tuple(sorted(C.nodes[c]["members"])) for c in C if C.in_degree(c) == 0),
                     key=lambda c: c[0])
    assert g.condensation_roots == tuple(sources)
    assert g.has_spanning_tree == (len(sources) == 1)


@pytest.mark.parametrize("make, protocol, tree, connected", [
    pytest.param(ring, "undirected", True, True, id="ring"),
    pytest.param(two_rings, "undirected", False, False, id="two_rings"),
    pytest.param(lambda n: digraph_with_tree(n, 3), "unified", True, True, id="digraph_tree"),
    pytest.param(lambda n: random_digraph(n, 4), "unified", False, False, id="random_digraph"),
])
def test_large_sparse_graph_analysis_is_fast_sparse_and_matches_networkx(make, protocol, tree,
                                                                        connected):
    assert N_LARGE > DENSE_LIMIT  # the sparse path, not dense LAPACK
    W = make(N_LARGE)
    scenario = engine.Scenario(adjacency=W, protocol=protocol, scheme="tamed")
    start = time.perf_counter()
    report = engine.check_theorems(scenario)
    g = engine.analyze_graph(scenario.adjacency)
    assert time.perf_counter() - start < 10.0
    assert isinstance(g.weights, sp.csr_array) and isinstance(g.laplacian, sp.csr_array)
    assert g.has_spanning_tree is tree
    assert g.connected is connected
    assert_structure_matches_networkx(g, W)
    directed_tree = "theorem_4_1" in report.applicable
    undirected_connected = "theorem_3_1" in report.applicable
    assert (directed_tree or undirected_connected) == tree
    assert report.graph_summary == g.summary()


@pytest.mark.parametrize("make", [
    pytest.param(lambda n: digraph_with_tree(n, 5), id="digraph_tree"),
    pytest.param(lambda n: engine.graphs.ring_with_chords(n, 4, seed=6, sparse=True),
                 id="ring_with_chords"),
])
def test_large_sparse_graph_never_allocates_a_dense_matrix(make):
    W = make(N_LARGE)
    scenario = engine.Scenario(adjacency=W, protocol="unified", scheme="tamed")
    tracemalloc.start()
    try:
        report = engine.check_theorems(scenario)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert report.applicable == ("theorem_4_1",)
    assert peak < DENSE_BYTES / 4, f"peak {peak / 1e6:.0f} MB"
