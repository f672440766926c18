"""The gains of a scenario's protocol: P from the SARE, K = −BᵀP and Γ = PBBᵀP.

Kept apart from the simulator so the theorem checker and the simulator both read the gains
from here (neither imports the other for them).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from .errors import SareError
from .protocols import ProtocolGains, default_gains
from .riccati import sare_residual, solve_sare
from .scenario import Scenario


@lru_cache(maxsize=64)
def _cached_sare(A: bytes, B: bytes, C: bytes, n: int, m: int):
    A_ = np.frombuffer(A).reshape(n, n)
    B_ = np.frombuffer(B).reshape(n, m)
    C_ = np.frombuffer(C).reshape(n, n)
    return solve_sare(A_, B_, C_)


def protocol_gains(scenario: Scenario, *, require_sare: bool = False) -> ProtocolGains:
    """P, K = −BᵀP and Γ = PBBᵀP of a scenario (user overrides take precedence).

    P solves the SARE AᵀP + PA − PBBᵀP + C̃ᵀPC̃ + I = 0 with C̃ = noise_scale · C. Raises
    :class:`SareError` when it has no stabilizing solution, except for protocol ``"none"``,
    which needs no gains (P = I, K = 0, Γ = 0 are then used for the read-outs), unless
    ``require_sare`` (then it raises for every protocol).
    """
    A, B, C = scenario.A, scenario.B, scenario.noise_matrix
    n, m = scenario.n_states, scenario.n_inputs
    if scenario.P is not None:
        P = np.array(scenario.P)
        residual: float | None = sare_residual(A, B, C, P)
        from_sare = False
    else:
        try:
            solution = _cached_sare(np.ascontiguousarray(A, float).tobytes(),
                                    np.ascontiguousarray(B, float).tobytes(),
                                    np.ascontiguousarray(C, float).tobytes(), n, m)
        except SareError:
            if require_sare or scenario.protocol != "none":
                raise
            return ProtocolGains(P=np.eye(n), K=np.zeros((m, n)), Gamma=np.zeros((n, n)),
                                 sare_residual=None, from_sare=False)
        P, residual, from_sare = solution.P, solution.residual, True
    K, Gamma = default_gains(B, P)
    if scenario.K is not None:
        K = np.array(scenario.K)
    if scenario.Gamma is not None:
        Gamma = np.array(scenario.Gamma)
    return ProtocolGains(P=P, K=K, Gamma=Gamma, sare_residual=residual, from_sare=from_sare)
