"""Numbers taken from the seed paper (Section 5), and the graphs we chose for its experiments.

The paper's graph figures are missing from its source, so the two 6-node graphs below are ours;
they satisfy what the experiments need (see the docstrings). The printed P, K and Γ are the
paper's claims, kept here to be *checked* (``tests/engine/test_riccati.py``), never used.
"""

from __future__ import annotations

import numpy as np

#: Agent dynamics of Section 5: dx_i = (A x_i + B u_i) dt + C x_i dw.
PAPER_A = np.array([[-0.5, 0.1], [0.0, -20.0]])
PAPER_B = np.array([[0.0], [1.0]])
PAPER_C = np.array([[0.0, 0.0], [0.0, 6.5]])

#: P, K and Γ as printed in Section 5 (they do not solve the SARE; see the README).
PRINTED_P = np.array([[1.0, 0.0047], [0.0047, 0.9046]])
PRINTED_K = np.array([[-0.0047, -0.9046]])
PRINTED_GAMMA = np.array([[0.0, 0.0042], [0.0042, 0.8182]])

#: Initial state of the γ-comparison experiment, x(0) = [x_1ᵀ … x_6ᵀ]ᵀ.
GAMMA_COMPARISON_X0 = np.array(
    [-10, -20, -1.5, -15, -0.5, -5, 0.1, 1, 10, 10, 2, 2], dtype=float
).reshape(6, 2)

#: The γ values compared in the paper.
GAMMA_COMPARISON_VALUES = (0.0, 0.5, 1.0)


def directed_six() -> np.ndarray:
    """Our 6-node directed graph with a spanning tree (W[i, j] > 0: i receives from j).

    Leaders V_l = {0, 1, 2} form the cycle 0 → 1 → 2 → 0 (root strongly connected component of
    3 nodes); followers V_f = {3, 4, 5}: 0 → 3, 3 → 4, 1 → 4, 4 → 5, 2 → 5. No edge goes from
    a follower back to a leader, so L = [[L11, 0], [L21, L22]] in this order.
    """
    W = np.zeros((6, 6))
    for source, target in [(0, 1), (1, 2), (2, 0), (0, 3), (3, 4), (1, 4), (4, 5), (2, 5)]:
        W[target, source] = 1.0
    return W


def undirected_six() -> np.ndarray:
    """Our 6-node connected undirected graph: the ring 0–1–2–3–4–5–0 with the chord 0–3."""
    W = np.zeros((6, 6))
    for a, b in [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0), (0, 3)]:
        W[a, b] = W[b, a] = 1.0
    return W
