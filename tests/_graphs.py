"""Test graphs and graph references shared by the suites (importable: tests/ is on sys.path,
as the directory of the top-level conftest.py)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def digraph_with_tree(n: int, seed: int) -> sp.csr_array:
    """A directed ring on the first max(3, n // 50) agents (the leaders), every other agent
    receiving from an earlier one (a spanning tree) plus 2n random arrows from earlier agents."""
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


def nx_roots(W) -> list[set[int]]:
    """Root strongly connected components of the flow graph j → i (W[i, j] > 0), computed with
    networkx: a reference independent of engine.graphs."""
    import networkx as nx

    W = np.asarray(W)
    G = nx.DiGraph()
    G.add_nodes_from(range(len(W)))
    G.add_edges_from((j, i) for i in range(len(W)) for j in range(len(W)) if W[i, j] > 0)
    C = nx.condensation(G)
    return [set(C.nodes[c]["members"]) for c in C if C.in_degree(c) == 0]
