"""The paper's adaptive protocols and the gains derived from the SARE.

Every protocol has the form (paper eq. (2))

    u_i = c_i Σ_i K ξ_i,   ċ_i = e^{γt} ξ_iᵀ Γ ξ_i,   ξ_i = Σ_j W_ij (x_i − x_j),

and they differ only in the auxiliary gain Σ_i (σ_i = ξ_iᵀ P ξ_i):

========== ============================ =====================================
name       Σ_i                          where in the paper
========== ============================ =====================================
unified    k1 (k2 + σ_i / c_i)^μ        Theorem 1 (μ > 1), Theorem 4.1 (μ = 1)
remark     k1 (k2 + σ_i)^μ              remark after Theorem 1
undirected 1                            Theorems 3.1 (γ = 0) and 3.2 (γ window)
none       u_i = 0, c_i frozen          uncontrolled baseline (not in the paper)
========== ============================ =====================================
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kernels.codes import PROTOCOL_NONE, PROTOCOL_REMARK, PROTOCOL_UNDIRECTED, PROTOCOL_UNIFIED


@dataclass(frozen=True)
class Protocol:
    """One protocol of the registry: its name, kernel code and a plain description."""

    name: str
    code: int
    sigma_gain: str
    description: str


PROTOCOLS: dict[str, Protocol] = {
    "unified": Protocol(
        "unified", PROTOCOL_UNIFIED, "k1 (k2 + σ_i/c_i)^μ",
        "Unified directed-graph protocol (Theorem 1 for μ > 1, Theorem 4.1 for μ = 1).",
    ),
    "remark": Protocol(
        "remark", PROTOCOL_REMARK, "k1 (k2 + σ_i)^μ",
        "Variant of the remark after Theorem 1 (μ = 3, k1 = k2 = 1 is Li et al. 2015).",
    ),
    "undirected": Protocol(
        "undirected", PROTOCOL_UNDIRECTED, "1",
        "Undirected-graph protocol with e^{γt} in the gain law (Theorems 3.1 and 3.2).",
    ),
    "none": Protocol(
        "none", PROTOCOL_NONE, "—",
        "No control (u = 0): the uncontrolled baseline, not a protocol of the paper.",
    ),
}


@dataclass(frozen=True)
class ProtocolGains:
    """Feedback matrices of a run: ``P`` (n×n), ``K`` (m×n) and ``Gamma`` (n×n).

    By default K = −BᵀP and Γ = PBBᵀP with P the SARE solution.
    ``sare_residual`` is the relative residual of P in the SARE (None if P was user-supplied
    and not checked), ``from_sare`` says whether P came from the solver.
    """

    P: np.ndarray
    K: np.ndarray
    Gamma: np.ndarray
    sare_residual: float | None = None
    from_sare: bool = True

    @property
    def lambda_max_P(self) -> float:
        """Largest eigenvalue of P; the paper's rate is δ = 1/λmax(P)."""
        return float(np.linalg.eigvalsh(self.P)[-1])


def default_gains(B: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (K, Γ) = (−BᵀP, PBBᵀP) for the SARE solution P."""
    K = -B.T @ P
    Gamma = P @ B @ B.T @ P
    return K, 0.5 * (Gamma + Gamma.T)
