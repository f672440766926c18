"""Communication topologies: validation, Laplacian, leader/follower decomposition, generators.

Convention (docs/ARCHITECTURE.md): ``W[i, j] > 0`` means agent ``i`` RECEIVES from agent ``j``,

    xi_i = sum_j W[i, j] (x_i - x_j),        L = diag(W.sum(1)) - W,

so an arrow ``j -> i`` in a drawing (information flows from ``j`` to ``i``) is the entry
``W[i, j]``. A directed graph contains a spanning tree iff the condensation of this flow graph
has exactly one root (a strongly connected component without incoming arrows). That root is the
leader set V_l of the paper's Lemma (lem-decomposition); relabelling the nodes leaders first,

    L = [[L11, 0  ],
         [L21, L22]],

because no leader receives from a follower (the block ``L12`` is zero). ``L11`` is the
Laplacian of the strongly connected subgraph on V_l, ``L22`` is a nonsingular M-matrix.
The weights of the paper's Lemmas (lem-strongly-connected, lem-nonsingular-M) are

    r : r^T L11 = 0, sum(r) = 1,  R = diag(r),   R L11 + L11^T R  is PSD, simple zero eigenvalue,
    s = (L22^T)^{-1} 1,           S = diag(s),   S L22 + L22^T S  is positive definite.

Size limits: for ``N <= DENSE_LIMIT`` every matrix field is a dense ``numpy.ndarray`` and the
eigen-quantities come from dense LAPACK solves. For larger ``N`` the matrix fields are
``scipy.sparse.csr_array`` (a dense 10,000 x 10,000 float matrix takes 800 MB) and the
eigen-quantities are computed with LOBPCG (``scipy.sparse.linalg.lobpcg``, Jacobi
preconditioner, the known null vector 1 deflated), the singular value with ARPACK on the Gram
matrix, and the linear solves for r and s with ILU-preconditioned GMRES; a quantity whose
iteration does not converge is reported as ``None``.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import networkx as nx
import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from engine import _validate as _validation
from engine.errors import GraphError

__all__ = [
    "DENSE_LIMIT",
    "SYMMETRY_RTOL",
    "GraphAnalysis",
    "analyze_graph",
    "complete_graph",
    "laplacian",
    "laplacian_csr",
    "line_graph",
    "random_graph",
    "ring_graph",
    "ring_with_chords",
    "star_graph",
    "to_dense",
    "to_networkx",
]

DENSE_LIMIT = 2000
"""Largest N for which :func:`analyze_graph` returns dense matrices and uses dense eigen-solves."""

SYMMETRY_RTOL = 1e-12
"""``max|W - W^T| <= SYMMETRY_RTOL * max|W|`` counts as symmetric (an undirected graph)."""

Matrix = np.ndarray | sp.csr_array


# --------------------------------------------------------------------------------------------
# Result type
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class GraphAnalysis:
    """Structure and Lemma quantities of a communication topology.

    Attributes
    ----------
    weights : ndarray, shape (N, N)
        The validated weight matrix W (``W[i, j] > 0``: i receives from j). Symmetrized,
        ``(W + W^T) / 2``, when its asymmetry is within ``SYMMETRY_RTOL``.
    laplacian : ndarray, shape (N, N)
        ``L = diag(W.sum(1)) - W``.
    laplacian_csr : scipy.sparse.csr_array, shape (N, N)
        The same Laplacian in CSR form.
    n_agents : int
        N.
    directed : bool
        True when W is not symmetric.
    connected : bool
        Undirected: connected. Directed: weakly connected.
    has_spanning_tree : bool
        A directed spanning tree exists (exactly one root in ``condensation_roots``). For an
        undirected graph this equals ``connected``.
    leader_set : tuple of int
        The root strongly connected component V_l, sorted (all nodes for a connected undirected
        graph). Empty when there is no spanning tree.
    follower_set : tuple of int
        V_f, the other nodes, sorted. Empty when there is no spanning tree (no decomposition).
    condensation_roots : tuple of tuple of int
        The strongly connected components with no incoming arrow, each sorted, ordered by their
        smallest node. For undirected graphs these are the connected components.
    L11, L21, L22 : ndarray or None, shapes (M, M), (N-M, M), (N-M, N-M)
        Blocks of the leaders-first Laplacian (the block L12 is zero). None without a spanning
        tree; ``L21`` and ``L22`` are empty (0 rows) when every node is a leader.
    r : ndarray or None, shape (M,)
        Positive, ``r^T L11 = 0``, ``sum(r) = 1``. For M = 1, ``r = [1]`` and ``L11 = [[0]]``.
    s : ndarray or None, shape (N-M,)
        ``s = (L22^T)^{-1} 1`` (positive); shape (0,) when there are no followers.
    lambda2_leader : float or None
        Second smallest eigenvalue of ``R L11 + L11^T R``. None for M = 1: the leader block is a
        single node, the matrix is ``[[0]]``, λ2 does not exist and is not needed (the leader's
        disagreement ξ_l is identically zero). None without a spanning tree.
    lambda1_follower : float or None
        Smallest eigenvalue of ``S L22 + L22^T S``. None when there are no followers.
    sigma_max_SL21 : float or None
        Largest singular value of ``S L21``. None when there are no followers (chosen over 0.0
        so that every follower quantity is None together and a caller cannot mistake "no
        coupling term" for "a coupling term of size 0").
    lambda2 : float or None
        Undirected graphs: λ2(L), the algebraic connectivity (0.0 when disconnected; None for
        N = 1, where L = [[0]] has a single eigenvalue). None for directed graphs.

    Notes
    -----
    For ``N > DENSE_LIMIT`` the matrix fields (``weights``, ``laplacian``, ``L11``, ``L21``,
    ``L22``) are ``scipy.sparse.csr_array`` instead of dense arrays, and an eigen-quantity whose
    iterative solver does not converge is None. Without a spanning tree both ``leader_set``
    and ``follower_set`` are empty: the graph has no leader/follower decomposition.
    """

    weights: Matrix
    laplacian: Matrix
    laplacian_csr: sp.csr_array
    n_agents: int
    directed: bool
    connected: bool
    has_spanning_tree: bool
    leader_set: tuple[int, ...]
    follower_set: tuple[int, ...]
    L11: Matrix | None
    L21: Matrix | None
    L22: Matrix | None
    r: np.ndarray | None
    s: np.ndarray | None
    lambda2_leader: float | None
    lambda1_follower: float | None
    sigma_max_SL21: float | None
    lambda2: float | None
    condensation_roots: tuple[tuple[int, ...], ...] = ()

    def summary(self) -> str:
        """One plain-language line describing the topology and its Lemma quantities."""
        kind = "directed" if self.directed else "undirected"
        parts = [f"{kind}, N = {self.n_agents}"]
        if not self.directed:
            parts.append("connected" if self.connected else "not connected")
            if self.connected and self.lambda2 is not None:
                parts.append(f"λ2(L)={self.lambda2:.4g}")
            elif not self.connected:
                parts.append(f"{len(self.condensation_roots)} components")
            return "; ".join(parts)
        if not self.has_spanning_tree:
            roots = ", ".join(_fmt_set(c) for c in self.condensation_roots)
            weak = "weakly connected" if self.connected else "not weakly connected"
            parts.append(
                f"{weak}, no spanning tree: {len(self.condensation_roots)} root components {roots}"
            )
            return "; ".join(parts)
        parts[0] += ", has a spanning tree"
        parts.append(f"leaders {_fmt_set(self.leader_set)} (M = {len(self.leader_set)})")
        if self.lambda2_leader is not None:
            parts.append(f"λ2(RL11+L11ᵀR)={self.lambda2_leader:.4g}")
        if self.follower_set:
            if self.lambda1_follower is not None:
                parts.append(f"λ1(SL22+L22ᵀS)={self.lambda1_follower:.4g}")
            if self.sigma_max_SL21 is not None:
                parts.append(f"σmax(SL21)={self.sigma_max_SL21:.4g}")
        else:
            parts.append("no followers")
        return "; ".join(parts)


def _fmt_set(nodes: Iterable[int], limit: int = 8) -> str:
    nodes = list(nodes)
    shown = ", ".join(str(v) for v in nodes[:limit])
    if len(nodes) > limit:
        shown += ", …"
    return "{" + shown + "}"


# --------------------------------------------------------------------------------------------
# Conversion and validation
# --------------------------------------------------------------------------------------------


def _node_order(G: nx.Graph) -> list[Any]:
    try:
        return sorted(G.nodes)
    except TypeError:
        return list(G.nodes)


def _from_networkx(G: nx.Graph) -> tuple[sp.csr_array, list[Any]]:
    """Weight matrix (CSR) of a networkx graph: arrow u -> v with weight w gives W[v, u] = w."""
    nodes = _node_order(G)
    if not nodes:
        raise GraphError("W", "the graph has no nodes: a topology needs at least one agent")
    try:
        # A[u, v] = weight of u -> v (weight 1 when the attribute is missing; parallel edges sum)
        A = nx.to_scipy_sparse_array(G, nodelist=nodes, weight="weight", dtype=float, format="csr")
    except (TypeError, ValueError) as exc:
        raise GraphError("W", f"edge weights must be numbers: {exc}") from exc
    return sp.csr_array(A.T), nodes


def _validate(W: Any) -> tuple[Matrix, list[Any] | None]:
    """Convert ``W`` (array-like, scipy sparse or networkx graph) to a checked float matrix.

    Returns a new dense ``ndarray`` or ``csr_array`` (sparse input) plus the node labels of a
    networkx input (None otherwise).
    """
    labels: list[Any] | None = None
    if isinstance(W, nx.Graph):
        W, labels = _from_networkx(W)
    return _validation.weights("W", W, labels=labels, error=GraphError), labels


def _is_symmetric(A: Matrix) -> bool:
    if sp.issparse(A):
        scale = abs(A).max() if A.nnz else 0.0
        diff = abs(A - A.T)
        asym = diff.max() if diff.nnz else 0.0
    else:
        scale = np.abs(A).max()
        asym = np.abs(A - A.T).max()
    return bool(asym <= SYMMETRY_RTOL * scale)


def _laplacian_of(A: Matrix) -> Matrix:
    """``diag(A.sum(1)) - A`` keeping the storage type (dense or CSR)."""
    deg = np.asarray(A.sum(axis=1)).ravel()
    if sp.issparse(A):
        return sp.csr_array(sp.diags_array(deg, format="csr") - A)
    L = np.negative(A) + 0.0  # + 0.0 turns -0.0 into 0.0
    L[np.diag_indices_from(L)] = deg
    return L


def laplacian(W: Any) -> np.ndarray:
    """Dense graph Laplacian of a validated weight matrix.

    Parameters
    ----------
    W : array_like, shape (N, N), scipy sparse matrix or networkx graph
        ``W[i, j] >= 0`` is the weight with which agent i receives from agent j.

    Returns
    -------
    L : ndarray, shape (N, N)
        ``L = diag(W.sum(1)) - W`` (rows sum to zero).

    Raises
    ------
    GraphError
        W is not square, empty, not finite, has a negative weight or a self loop.
    """
    A, _ = _validate(W)
    L = _laplacian_of(A)
    return L.toarray() if sp.issparse(L) else L


def laplacian_csr(W: Any) -> sp.csr_array:
    """Graph Laplacian ``L = diag(W.sum(1)) - W`` as a ``scipy.sparse.csr_array``, shape (N, N).

    Same input and validation as :func:`laplacian`.
    """
    A, _ = _validate(W)
    return sp.csr_array(_laplacian_of(A))


def to_networkx(W: Any) -> nx.Graph | nx.DiGraph:
    """The information-flow graph of a weight matrix.

    Parameters
    ----------
    W : array_like, shape (N, N), or scipy sparse matrix

    Returns
    -------
    G : networkx.Graph or networkx.DiGraph
        Nodes ``0..N-1``. A ``Graph`` when W is symmetric (edge {i, j} with weight W[i, j]),
        otherwise a ``DiGraph`` with an arrow ``j -> i`` of weight ``W[i, j]`` for every
        ``W[i, j] > 0`` (j sends to i). ``analyze_graph(to_networkx(W))`` sees the same W.
    """
    A, _ = _validate(W)
    n = A.shape[0]
    coo = sp.coo_array(A)
    symmetric = _is_symmetric(A)
    G: nx.Graph = nx.Graph() if symmetric else nx.DiGraph()
    G.add_nodes_from(range(n))
    mask = coo.data != 0
    if symmetric:
        mask &= coo.row >= coo.col
    G.add_weighted_edges_from(
        (int(j), int(i), float(w))
        for i, j, w in zip(coo.row[mask], coo.col[mask], coo.data[mask], strict=True)
    )
    return G


# --------------------------------------------------------------------------------------------
# Linear algebra helpers (dense LAPACK for small matrices, iterative solvers for large ones)
# --------------------------------------------------------------------------------------------


def to_dense(A: Any) -> np.ndarray:
    """A dense or scipy sparse matrix as a dense float ndarray (no copy of a float ndarray)."""
    return A.toarray().astype(float, copy=False) if sp.issparse(A) else np.asarray(A, dtype=float)


def _lambda_min(Q: Matrix, *, deflate_ones: bool) -> float | None:
    """Smallest eigenvalue of a symmetric PSD matrix Q, shape (n, n), on ``1^⊥`` if asked.

    With ``deflate_ones`` the all-ones vector must be a null vector of Q (true for a symmetric
    Laplacian and for ``R L11 + L11^T R``); the result is then λ2(Q). Dense LAPACK for
    ``n <= DENSE_LIMIT``; otherwise LOBPCG with a Jacobi preconditioner and the constraint
    ``x ⊥ 1`` (no factorization, so no fill-in on expander-like graphs). Returns None when
    LOBPCG does not reach a relative residual of 1e-6.
    """
    n = Q.shape[0]
    if n <= max(DENSE_LIMIT, 8):
        index = 1 if deflate_ones else 0
        return float(sla.eigh(to_dense(Q), eigvals_only=True, subset_by_index=[index, index])[0])
    Qs = sp.csr_array(Q)
    diag = Qs.diagonal()
    scale = float(np.abs(diag).max()) or 1.0
    precond = sp.diags_array(1.0 / np.where(diag > 0, diag, scale))
    X = np.random.default_rng(0).standard_normal((n, 1))
    Y = np.ones((n, 1)) if deflate_ones else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        vals, vecs = spla.lobpcg(Qs, X, M=precond, Y=Y, tol=1e-10, maxiter=2000, largest=False)
    lam, x = float(vals[0]), vecs[:, 0]
    residual = np.linalg.norm(Qs @ x - lam * x) / max(np.linalg.norm(x), 1e-300)
    return lam if residual <= 1e-6 * scale else None


def _solve(A: Matrix, b: np.ndarray) -> np.ndarray:
    """Solve ``A x = b`` for a nonsingular A, shape (n, n).

    Dense LAPACK for small n; for large sparse A, GMRES with an incomplete-LU preconditioner
    (sparse LU of expander-like graphs fills in almost completely), falling back to ``spsolve``.
    """
    n = A.shape[0]
    if not sp.issparse(A) or n <= DENSE_LIMIT:
        return np.linalg.solve(to_dense(A), b)
    As = sp.csc_array(A)
    try:
        ilu = spla.spilu(As, drop_tol=1e-5, fill_factor=20)
        precond = spla.LinearOperator(As.shape, ilu.solve)
        x, info = spla.gmres(As, b, M=precond, rtol=1e-13, atol=0.0, restart=100, maxiter=50)
    except RuntimeError:
        info = -1
    if info != 0 or np.linalg.norm(As @ x - b) > 1e-10 * np.linalg.norm(b):
        x = spla.spsolve(As, b)
    return np.asarray(x).ravel()


def _sigma_max(B: Matrix) -> float | None:
    """Largest singular value (spectral norm) of B, shape (p, q)."""
    if min(B.shape) == 0:
        return 0.0
    if max(B.shape) <= DENSE_LIMIT:
        return float(np.linalg.norm(to_dense(B), 2))
    Bs = sp.csr_array(B)
    G = Bs.T @ Bs if B.shape[1] <= B.shape[0] else Bs @ Bs.T
    if G.shape[0] <= DENSE_LIMIT:
        lam = sla.eigh(to_dense(G), eigvals_only=True)[-1]
    else:
        try:
            lam = spla.eigsh(sp.csr_array(G), k=1, which="LA", return_eigenvectors=False)[0]
        except (spla.ArpackNoConvergence, spla.ArpackError, RuntimeError):
            return None
    return float(np.sqrt(max(lam, 0.0)))


def _left_null_vector(L11: Matrix) -> np.ndarray:
    """r with ``r^T L11 = 0`` and ``sum(r) = 1`` for a strongly connected Laplacian L11.

    ``L11^T`` has rank M-1 and its rows sum to zero (``L11 1 = 0``), so replacing one row by
    ``1^T`` gives a nonsingular system (``1`` is not orthogonal to the positive r).
    """
    M = L11.shape[0]
    if M == 1:
        return np.ones(1)
    b = np.zeros(M)
    b[-1] = 1.0
    if sp.issparse(L11):
        T = sp.csr_array(L11.T)
        A = sp.vstack([T[: M - 1], sp.csr_array(np.ones((1, M)))], format="csc")
    else:
        A = np.array(L11.T, dtype=float)
        A[-1] = 1.0
    r = _solve(A, b)
    return r / r.sum()


def _readonly(*arrays: np.ndarray | None) -> None:
    for a in arrays:
        if isinstance(a, np.ndarray):
            a.setflags(write=False)


# --------------------------------------------------------------------------------------------
# Analysis
# --------------------------------------------------------------------------------------------


def analyze_graph(W: Any) -> GraphAnalysis:
    """Validate a topology and compute its leader/follower decomposition and Lemma quantities.

    Parameters
    ----------
    W : array_like, shape (N, N), scipy sparse matrix, or networkx Graph / DiGraph
        Weight matrix, ``W[i, j] > 0``: agent i receives from agent j, so
        ``xi_i = sum_j W[i, j] (x_i - x_j)`` and ``L = diag(W.sum(1)) - W``. A networkx
        ``DiGraph`` arrow ``u -> v`` with attribute ``"weight"`` (default 1) means information
        flows from u to v, i.e. ``W[v, u] = weight``; an undirected ``Graph`` gives a symmetric
        W. Nodes are ordered by ``sorted(G.nodes)`` when sortable, else in insertion order.

    Returns
    -------
    GraphAnalysis
        See its attributes. Leaders are the root strongly connected component of the flow graph;
        in the leaders-first order ``L = [[L11, 0], [L21, L22]]``.

    Raises
    ------
    GraphError
        W is not square, empty, has a NaN/inf, a negative weight or a self loop; the message
        names the first offending entry, e.g. ``"W[2, 3] = -1 is negative: weights must be ≥ 0"``.

    Notes
    -----
    Dense LAPACK solves are used for ``N <= DENSE_LIMIT`` (2000). Beyond it the matrix fields
    are CSR, eigenvalues come from LOBPCG and linear solves from ILU-preconditioned GMRES (no
    sparse LU: random chords make it fill in); an eigenvalue that does not converge is None.
    Structure (SCCs, condensation) is O(N + |E|) at every size.
    """
    A, _ = _validate(W)
    n = A.shape[0]
    dense_out = n <= DENSE_LIMIT
    if dense_out and sp.issparse(A):
        A = A.toarray()
    elif not dense_out and not sp.issparse(A):
        A = sp.csr_array(A)
    directed = not _is_symmetric(A)
    if not directed:
        A = (A + A.T) / 2
        A = sp.csr_array(A) if sp.issparse(A) else A
    L = _laplacian_of(A)
    L_csr = sp.csr_array(L)

    # --- structure: flow graph j -> i for W[i, j] > 0, its SCCs and their condensation
    flow = nx.from_scipy_sparse_array(
        sp.csr_array(L_csr.T != 0, dtype=np.int8), create_using=nx.DiGraph
    )
    flow.remove_edges_from(nx.selfloop_edges(flow))
    sccs = [sorted(int(v) for v in c) for c in nx.strongly_connected_components(flow)]
    cond = nx.condensation(flow, scc=sccs)
    roots = sorted(
        (tuple(sorted(int(v) for v in cond.nodes[c]["members"])) for c in cond.nodes
         if cond.in_degree(c) == 0),
        key=lambda c: c[0],
    )
    connected = nx.is_weakly_connected(flow)
    has_tree = len(roots) == 1

    lambda2: float | None = None
    if not directed and n > 1:
        lam = _lambda_min(L, deflate_ones=True)
        lambda2 = None if lam is None else max(lam, 0.0)

    fields: dict[str, Any] = dict(
        L11=None, L21=None, L22=None, r=None, s=None,
        lambda2_leader=None, lambda1_follower=None, sigma_max_SL21=None,
    )
    leaders: tuple[int, ...] = ()
    followers: tuple[int, ...] = ()
    if has_tree:
        leaders = roots[0]
        leader_mask = np.zeros(n, dtype=bool)
        leader_mask[list(leaders)] = True
        followers = tuple(int(v) for v in np.flatnonzero(~leader_mask))
        fields.update(_blocks(L, list(leaders), list(followers), directed, lambda2))

    if dense_out:
        _readonly(A, L, *(fields[k] for k in ("L11", "L21", "L22", "r", "s")))
    return GraphAnalysis(
        weights=A,
        laplacian=L,
        laplacian_csr=L_csr,
        n_agents=n,
        directed=directed,
        connected=connected,
        has_spanning_tree=has_tree,
        leader_set=leaders,
        follower_set=followers,
        lambda2=lambda2,
        condensation_roots=tuple(roots),
        **fields,
    )


def _blocks(
    L: Matrix, leaders: list[int], followers: list[int], directed: bool, lambda2: float | None
) -> dict[str, Any]:
    """Leaders-first blocks of L and the quantities of Lemmas lem-strongly-connected and
    lem-nonsingular-M."""
    M, F = len(leaders), len(followers)
    if sp.issparse(L):
        Lr = sp.csr_array(L[leaders, :])
        Lf = sp.csr_array(L[followers, :])
        L11 = sp.csr_array(Lr[:, leaders])
        L21 = sp.csr_array(Lf[:, leaders])
        L22 = sp.csr_array(Lf[:, followers])
    else:
        L11 = L[np.ix_(leaders, leaders)]
        L21 = L[np.ix_(followers, leaders)]
        L22 = L[np.ix_(followers, followers)]

    # undirected (connected): L11 = L is symmetric, L^T 1 = L 1 = 0, so r = 1/M exactly
    r = _left_null_vector(L11) if directed else np.full(M, 1.0 / M)
    lambda2_leader: float | None = None
    if M > 1:
        if not directed:
            # undirected and connected: L11 = L, R = I/N, so R L11 + L11^T R = (2/N) L
            # (when λ2(L) did not converge, the same solve on (2/N) L would not either)
            lambda2_leader = None if lambda2 is None else 2.0 * lambda2 / M
        else:
            R = sp.diags_array(r) if sp.issparse(L11) else np.diag(r)
            Q = R @ L11
            # (R L11 + L11^T R) 1 = R L11 1 + L11^T r = 0: the null vector is 1
            lambda2_leader = _lambda_min(Q + Q.T, deflate_ones=True)

    s = np.zeros(0)
    lambda1_follower: float | None = None
    sigma_max: float | None = None
    if F > 0:
        ones = np.ones(F)
        s = _solve(L22.T, ones)
        S = sp.diags_array(s) if sp.issparse(L22) else np.diag(s)
        Q = S @ L22
        lambda1_follower = _lambda_min(Q + Q.T, deflate_ones=False)
        sigma_max = _sigma_max(S @ L21)

    return dict(
        L11=L11, L21=L21, L22=L22, r=r, s=s,
        lambda2_leader=lambda2_leader, lambda1_follower=lambda1_follower,
        sigma_max_SL21=sigma_max,
    )


# --------------------------------------------------------------------------------------------
# Generators (numpy weight matrices built via networkx)
# --------------------------------------------------------------------------------------------


def _check_n(n: int, minimum: int, what: str) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer):
        raise GraphError("n", f"must be an integer, found {n!r}")
    if n < minimum:
        raise GraphError("n", f"must be ≥ {minimum} for a {what}, found {n}")
    return int(n)


def _weights_of(G: nx.Graph, n: int, *, sparse: bool = False) -> Matrix:
    """W (float, N×N, zero diagonal) of a generated graph on nodes 0..n-1."""
    A = nx.to_scipy_sparse_array(G, nodelist=range(n), weight="weight", dtype=float,
                                 format="csr")
    W = sp.csr_array(A.T)
    return W if sparse else W.toarray()


def ring_graph(n: int, directed: bool = False) -> np.ndarray:
    """Cycle 0 - 1 - ... - (n-1) - 0, shape (n, n).

    Undirected: every agent receives from both neighbours. Directed: information flows
    0 -> 1 -> ... -> n-1 -> 0, i.e. ``W[(i + 1) % n, i] = 1``. Requires n ≥ 3.
    """
    n = _check_n(n, 3, "ring")
    G = nx.cycle_graph(n, create_using=nx.DiGraph if directed else nx.Graph)
    return _weights_of(G, n)


def line_graph(n: int, directed: bool = False) -> np.ndarray:
    """Path 0 - 1 - ... - (n-1), shape (n, n).

    Directed: information flows 0 -> 1 -> ... -> n-1 (``W[i + 1, i] = 1``; agent 0 is the leader).
    """
    n = _check_n(n, 1, "line")
    G = nx.path_graph(n, create_using=nx.DiGraph if directed else nx.Graph)
    return _weights_of(G, n)


def star_graph(n: int, directed: bool = False) -> np.ndarray:
    """Star with centre 0 and n-1 leaves, shape (n, n).

    Directed: information flows from the centre outward (``W[i, 0] = 1`` for i ≥ 1).
    """
    n = _check_n(n, 1, "star")
    G: nx.Graph = nx.DiGraph() if directed else nx.Graph()
    G.add_nodes_from(range(n))
    G.add_edges_from((0, i) for i in range(1, n))
    return _weights_of(G, n)


def complete_graph(n: int) -> np.ndarray:
    """Complete undirected graph, shape (n, n): ``W = 1 1^T - I``."""
    n = _check_n(n, 1, "complete graph")
    return _weights_of(nx.complete_graph(n), n)


def random_graph(n: int, p: float, seed: int | None, directed: bool = False) -> np.ndarray:
    """Erdős–Rényi G(n, p) weight matrix, shape (n, n), from ``networkx.gnp_random_graph``.

    Each of the n(n-1)/2 pairs (undirected) or n(n-1) ordered pairs (directed) is an edge with
    probability p, independently. The same ``seed`` gives the same matrix. The result need not
    be connected or have a spanning tree; check with :func:`analyze_graph`. O(n²) work.
    """
    n = _check_n(n, 1, "random graph")
    if not (isinstance(p, int | float | np.floating) and 0.0 <= float(p) <= 1.0):
        raise GraphError("p", f"must be a probability in [0, 1], found {p!r}")
    G = nx.gnp_random_graph(n, float(p), seed=seed, directed=directed)
    return _weights_of(G, n)


def ring_with_chords(
    n: int, mean_degree: float = 4, seed: int | None = 0, *, sparse: bool = False
) -> np.ndarray | sp.csr_array:
    """Undirected ring plus uniformly random chords, mean degree about ``mean_degree``.

    The ring gives every node degree 2 (n edges); ``round(n (mean_degree - 2) / 2)`` distinct
    chords (pairs not already joined) are added, so the mean degree ``2 |E| / n`` is
    ``mean_degree`` up to rounding. Work is O(n + |E|) (no dense n×n step unless the graph is
    nearly complete), so n = 10,000 takes well under a second.

    Parameters
    ----------
    n : int
        Number of agents, ≥ 3.
    mean_degree : float
        Target mean degree, in [2, n - 1].
    seed : int or None
        Seed of ``numpy.random.default_rng`` choosing the chords (reproducible).
    sparse : bool
        Return a ``scipy.sparse.csr_array`` instead of a dense ndarray.

    Returns
    -------
    W : ndarray or csr_array, shape (n, n)
        Symmetric 0/1 weights, zero diagonal.
    """
    n = _check_n(n, 3, "ring with chords")
    if not 2 <= mean_degree <= n - 1:
        raise GraphError(
            "mean_degree", f"must lie in [2, n - 1] = [2, {n - 1}], found {mean_degree}"
        )
    G = nx.cycle_graph(n)
    n_chords = int(round(n * (mean_degree - 2) / 2))
    n_free = n * (n - 1) // 2 - n
    n_chords = min(n_chords, n_free)
    rng = np.random.default_rng(seed)
    if n_chords > n_free // 2:
        # dense regime (small n): enumerate the free pairs and draw without replacement
        iu, ju = np.triu_indices(n, k=1)
        free = [(int(a), int(b)) for a, b in zip(iu, ju, strict=True) if not G.has_edge(a, b)]
        pick = rng.choice(len(free), size=n_chords, replace=False)
        G.add_edges_from(free[k] for k in np.sort(pick))
    else:
        added = 0
        while added < n_chords:
            batch = max(16, 2 * (n_chords - added))
            pairs = rng.integers(0, n, size=(batch, 2))
            for a, b in pairs:
                a, b = int(a), int(b)
                if a == b or G.has_edge(a, b):
                    continue
                G.add_edge(a, b)
                added += 1
                if added == n_chords:
                    break
    return _weights_of(G, n, sparse=sparse)
