"""The benchmark model: the paper's Section 5 example (6 agents, n = 2, m = 1).

Everything the references need is gathered in one :class:`Model`, built by :func:`paper_model`.
Sources are the engine where it already provides them (``engine.presets`` for the weight
matrices, ``engine.solve_sare`` for P) and the built-in constants below otherwise; the
:attr:`Model.source` string says which were used, and the harness reports it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

A_PAPER = np.array([[-0.5, 0.1], [0.0, -20.0]])
B_PAPER = np.array([[0.0], [1.0]])
C_PAPER = np.array([[0.0, 0.0], [0.0, 6.5]])
#: SARE solution of the example (A'P + PA - PBB'P + C'PC + I = 0), as engine.solve_sare
#: (Newton) returns it, relative residual 6e-17. The C loop holds the same digits.
P_PAPER = np.array([[0.999981309787869, 0.004323217798236041],
                    [0.004323217798236041, 2.6304865139082616]])

#: Fixed initial state (uniform on [-2, 2], rounded to 4 digits); the C loop holds the same.
X0_PAPER = np.array(
    [
        [-1.4649, -0.3628],
        [-0.0835, 1.4149],
        [0.5756, -1.5533],
        [0.1085, -0.7981],
        [-0.2167, -0.0113],
        [1.0889, -1.7392],
    ]
)


def directed_weights() -> np.ndarray:
    """Directed preset, as ``engine.paper.directed_six``: leaders 0->1->2->0 (a cycle),
    followers 0->3, 3->4, 1->4, 4->5, 2->5.

    ``W[i, j] = 1`` means agent i receives from agent j. (The benchmark issue listed the same
    graph without the edge 1->4; the engine's preset is the project's, so it is used here.)
    """
    W = np.zeros((6, 6))
    for i, j in [(1, 0), (2, 1), (0, 2), (3, 0), (4, 3), (4, 1), (5, 4), (5, 2)]:
        W[i, j] = 1.0
    return W


def undirected_weights() -> np.ndarray:
    """Undirected 6-node ring with one chord: edges 0-1, 1-2, 2-3, 3-4, 4-5, 5-0, 0-3."""
    W = np.zeros((6, 6))
    for i, j in [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0), (0, 3)]:
        W[i, j] = W[j, i] = 1.0
    return W


def ring_with_chords_weights(n_agents: int, chord_step: int | None = None, *,
                             sparse: bool = False):
    """Fallback ring-with-chords graph (undirected): ring i ~ i+1 plus chords i ~ i+s.

    Used only when ``engine.graphs`` has no ``ring_with_chords``; ``s`` defaults to
    ``max(2, n_agents // 4)``. Every agent has degree 4 (fewer for tiny N). With ``sparse`` a
    ``scipy.sparse.csr_array`` is returned (a dense 10,000-agent W would take 800 MB).
    """
    import scipy.sparse as sp

    if n_agents < 3:
        raise ValueError(f"`n_agents` must be at least 3, found {n_agents}")
    s = chord_step or max(2, n_agents // 4)
    idx = np.arange(n_agents)
    rows, cols = [], []
    for step in (1, s):
        rows += [idx, (idx + step) % n_agents]
        cols += [(idx + step) % n_agents, idx]
    r, c = np.concatenate(rows), np.concatenate(cols)
    keep = r != c
    W = sp.coo_array((np.ones(int(keep.sum())), (r[keep], c[keep])),
                     shape=(n_agents, n_agents)).tocsr()
    W.sum_duplicates()
    W.data[:] = 1.0
    return W if sparse else W.toarray()


def laplacian(W: np.ndarray) -> np.ndarray:
    """L = diag(W 1) - W (same arithmetic as the C loop: exact for integer weights)."""
    L = -np.asarray(W, dtype=float).copy()
    L[np.diag_indices_from(L)] += np.asarray(W, dtype=float).sum(axis=1)
    return L


@dataclasses.dataclass(frozen=True)
class Model:
    """Matrices and protocol parameters of the benchmark.

    ``protocol`` is ``"unified"`` (Sigma_i = k1 (k2 + sigma_i / c_i)^mu) or ``"undirected"``
    (Sigma_i = 1); the gains follow c_i' = e^{gamma t} xi_i' Gamma xi_i in both.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    P: np.ndarray
    W: np.ndarray
    x0: np.ndarray
    c0: np.ndarray
    gamma: float = 0.0
    mu: float = 1.0
    k1: float = 1.0
    k2: float = 1.0
    protocol: str = "unified"
    source: str = "built-in constants"

    def __post_init__(self) -> None:
        if self.protocol not in ("unified", "undirected"):
            raise ValueError(f"`protocol` must be 'unified' or 'undirected', found "
                             f"{self.protocol!r}")

    @property
    def K(self) -> np.ndarray:
        """K = -B'P, shape (m, n)."""
        return -self.B.T @ self.P

    @property
    def Gamma(self) -> np.ndarray:
        """Gamma = P B B' P, shape (n, n)."""
        PB = self.P @ self.B
        return PB @ PB.T

    @property
    def L(self) -> np.ndarray:
        return laplacian(self.W)

    @property
    def n_agents(self) -> int:
        return self.W.shape[0]

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.B.shape[1]


def _engine_P() -> tuple[np.ndarray | None, str]:
    try:
        import engine

        sol = engine.solve_sare(A_PAPER, B_PAPER, C_PAPER)
        return np.asarray(sol.P, dtype=float), "P from engine.solve_sare"
    except Exception:  # engine not written yet, or failing: the constant is documented above
        return None, "P built-in"


def engine_directed_six() -> tuple[np.ndarray | None, str]:
    """The engine's directed 6-node preset (``engine.presets`` or ``engine.paper``), if any."""
    import importlib

    for module in ("engine.presets", "engine.paper"):
        try:
            mod = importlib.import_module(module)
        except Exception:
            continue
        fn = getattr(mod, "directed_six", None)
        if callable(fn):
            return np.asarray(fn(), dtype=float), f"{module}.directed_six"
    return None, "none"


def engine_undirected_six() -> np.ndarray:
    """The engine's undirected 6-node preset if it exists, else :func:`undirected_weights`."""
    import importlib

    for module in ("engine.presets", "engine.paper"):
        try:
            fn = getattr(importlib.import_module(module), "undirected_six", None)
        except Exception:
            continue
        if callable(fn):
            return np.asarray(fn(), dtype=float)
    return undirected_weights()


def _engine_directed_W() -> tuple[np.ndarray | None, str]:
    W, where = engine_directed_six()
    if W is None:
        return None, "W built-in"
    if W.shape != (6, 6) or not np.array_equal(W, directed_weights()):
        # the C loop's run mode hard-codes directed_weights(): say so loudly
        return W, f"W from {where} (DIFFERS from the C loop's built-in graph)"
    return W, f"W from {where} (= built-in)"


def paper_model(*, use_engine: bool = True, W: np.ndarray | None = None, gamma: float = 0.0,
                mu: float = 1.0, protocol: str = "unified") -> Model:
    """The Section 5 model with the directed preset (or ``W``) and x0 = :data:`X0_PAPER`."""
    P, p_src = _engine_P() if use_engine else (None, "P built-in")
    w_src = "W given"
    if W is None:
        W, w_src = _engine_directed_W() if use_engine else (None, "W built-in")
        if W is None:
            W = directed_weights()
    P = P_PAPER if P is None else P
    N = W.shape[0]
    x0 = X0_PAPER if N == 6 else np.random.default_rng(0).uniform(-2, 2, (N, 2))
    return Model(A=A_PAPER, B=B_PAPER, C=C_PAPER, P=P, W=np.asarray(W, dtype=float),
                 x0=x0.copy(), c0=np.ones(N), gamma=gamma, mu=mu, protocol=protocol,
                 source=f"{p_src}; {w_src}")


def undirected_model(*, use_engine: bool = True, gamma: float = 1.0) -> Model:
    """The Section 5 undirected experiment: ring with chord, protocol "undirected", gamma = 1."""
    W = engine_undirected_six() if use_engine else undirected_weights()
    return paper_model(use_engine=use_engine, W=W, gamma=gamma, protocol="undirected")
