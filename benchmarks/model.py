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
#: SARE solution of the example (A'P + PA - PBB'P + C'PC + I = 0, residual about 1e-8).
P_PAPER = np.array([[0.99998131, 0.00432322], [0.00432322, 2.63048651]])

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
    """Directed preset: leaders 0->1->2->0 cycle, followers 0->3->4->5 and 2->5.

    ``W[i, j] = 1`` means agent i receives from agent j.
    """
    W = np.zeros((6, 6))
    for i, j in [(1, 0), (2, 1), (0, 2), (3, 0), (4, 3), (5, 4), (5, 2)]:
        W[i, j] = 1.0
    return W


def undirected_weights() -> np.ndarray:
    """Undirected 6-node ring with one chord: edges 0-1, 1-2, 2-3, 3-4, 4-5, 5-0, 0-3."""
    W = np.zeros((6, 6))
    for i, j in [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0), (0, 3)]:
        W[i, j] = W[j, i] = 1.0
    return W


def ring_with_chords_weights(n_agents: int, chord_step: int | None = None) -> np.ndarray:
    """Fallback ring-with-chords graph (undirected): ring i ~ i+1 plus chords i ~ i+s.

    Used only when ``engine.graphs`` has no ring-with-chords generator; ``s`` defaults to
    ``max(2, n_agents // 4)``. Every agent has degree 4 (3 for tiny N), so the cost per
    agent-step is flat in N for a sparse kernel.
    """
    if n_agents < 3:
        raise ValueError(f"`n_agents` must be at least 3, found {n_agents}")
    s = chord_step or max(2, n_agents // 4)
    W = np.zeros((n_agents, n_agents))
    idx = np.arange(n_agents)
    for step in (1, s):
        W[idx, (idx + step) % n_agents] = 1.0
        W[(idx + step) % n_agents, idx] = 1.0
    np.fill_diagonal(W, 0.0)
    return W


def laplacian(W: np.ndarray) -> np.ndarray:
    """L = diag(W 1) - W (same arithmetic as the C loop: exact for integer weights)."""
    L = -np.asarray(W, dtype=float).copy()
    L[np.diag_indices_from(L)] += np.asarray(W, dtype=float).sum(axis=1)
    return L


@dataclasses.dataclass(frozen=True)
class Model:
    """Matrices and protocol parameters of the benchmark ("unified" protocol by default)."""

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
    source: str = "built-in constants"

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


def _engine_directed_W() -> tuple[np.ndarray | None, str]:
    """The directed preset from engine.presets if it exists and equals ours."""
    try:
        from engine import presets
    except Exception:
        return None, "W built-in"
    for name in ("DIRECTED_W", "DIRECTED_WEIGHTS", "W_DIRECTED", "directed_weights",
                 "directed_adjacency", "DIRECTED_ADJACENCY", "directed_graph"):
        obj = getattr(presets, name, None)
        if obj is None:
            continue
        try:
            W = np.asarray(obj() if callable(obj) else obj, dtype=float)
        except Exception:
            continue
        if W.shape == (6, 6):
            if not np.array_equal(W, directed_weights()):
                return None, f"W built-in (engine.presets.{name} differs!)"
            return W, f"W from engine.presets.{name}"
    return None, "W built-in"


def paper_model(*, use_engine: bool = True, W: np.ndarray | None = None, gamma: float = 0.0,
                mu: float = 1.0) -> Model:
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
                 x0=x0.copy(), c0=np.ones(N), gamma=gamma, mu=mu, source=f"{p_src}; {w_src}")
