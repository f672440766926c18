"""Exact second moments of linear closed loops, from the moment equation (no simulation).

When the gains do not move (protocol ``"none"``, or the undirected protocol with Γ = 0, so
that c_i stays c_i(0) and Σ_i = 1), the stacked state X = (x_1, …, x_N) solves the linear SDE

    dX = 𝒜 X dt + Σ_l 𝒞_l X dw_l,   𝒜 = I_N ⊗ A + (diag(c) L) ⊗ (B K),

with 𝒞 = I_N ⊗ C̃ for one common w (the paper), or 𝒞_l = e_l e_lᵀ ⊗ C̃ for one w_l per agent
(C̃ = noise_scale · C). Its second moment M = E[X Xᵀ] obeys the linear ODE (Itô)

    dM/dt = 𝒜 M + M 𝒜ᵀ + Σ_l 𝒞_l M 𝒞_lᵀ,   M(0) = X(0) X(0)ᵀ,

solved here exactly in Kronecker form, d vec M/dt = G vec M with
G = 𝒜 ⊗ I + I ⊗ 𝒜 + Σ_l 𝒞_l ⊗ 𝒞_l, by ``scipy.sparse.linalg.expm_multiply`` (Al-Mohy &
Higham, SIAM J. Sci. Comput. 33(2), 2011) from one requested time to the next.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import expm_multiply

from ._gains import protocol_gains
from .errors import EngineError
from .graphs import laplacian_csr
from .scenario import Scenario

#: Largest N·n handled (vec M has (N·n)² entries).
MAX_STACKED_STATES = 400

QUANTITIES = ("disagreement", "component_error", "relative_error")


def closed_loop_matrices(scenario: Scenario) -> tuple[sp.csr_array, list[sp.csr_array]]:
    """𝒜 (Nn×Nn) and the list of 𝒞_l of a scenario whose closed loop is linear.

    Raises :class:`EngineError` when it is not: the unified and remark protocols (Σ_i depends on
    the state), or the undirected protocol with Γ ≠ 0 (c_i grows with the errors).
    """
    protocol = scenario.protocol
    N = scenario.n_agents
    A = sp.csr_array(np.asarray(scenario.A, dtype=float))
    C = sp.csr_array(np.asarray(scenario.noise_matrix, dtype=float))
    eye_N = sp.identity(N, format="csr")
    drift = sp.kron(eye_N, A, format="csr")
    if protocol == "undirected":
        gains = protocol_gains(scenario)
        if np.any(np.asarray(gains.Gamma) != 0.0):
            raise EngineError("exact second moments need a linear closed loop: with protocol "
                              "'undirected' set `Gamma` to zeros (frozen gains c_i = c_i(0)); "
                              f"found Γ with max |Γ| = {np.abs(gains.Gamma).max():.3g}")
        c0 = np.asarray(scenario.c0, dtype=float) * np.ones(N)
        coupling = sp.csr_array(sp.diags_array(c0) @ laplacian_csr(scenario.adjacency))
        BK = sp.csr_array(np.asarray(scenario.B, dtype=float) @ np.asarray(gains.K))
        drift = drift + sp.kron(coupling, BK, format="csr")
    elif protocol != "none":
        raise EngineError(f"exact second moments need a linear closed loop (protocol 'none', or "
                          f"'undirected' with `Gamma` = 0); protocol {protocol!r} makes Σ_i "
                          f"depend on the state")
    if scenario.noise == "common":
        noises = [sp.kron(eye_N, C, format="csr")]
    else:
        noises = []
        for agent in range(N):
            pick = sp.csr_array(([1.0], ([agent], [agent])), shape=(N, N))
            noises.append(sp.kron(pick, C, format="csr"))
    return drift, noises


def _generator(drift: sp.csr_array, noises: list[sp.csr_array]) -> sp.csr_array:
    size = drift.shape[0]
    eye = sp.identity(size, format="csr")
    G = sp.kron(drift, eye, format="csr") + sp.kron(eye, drift, format="csr")
    for noise in noises:
        G = G + sp.kron(noise, noise, format="csr")
    return sp.csr_array(G)


def second_moment_matrices(scenario: Scenario, t) -> np.ndarray:
    """M(t) = E[X Xᵀ] (R, N·n, N·n) at the times ``t`` (any order, ≥ 0)."""
    times = np.atleast_1d(np.asarray(t, dtype=float))
    if times.ndim != 1 or not np.all(np.isfinite(times)) or np.any(times < 0.0):
        raise EngineError("`t` must be a 1-d array of finite times ≥ 0")
    N, n = scenario.n_agents, scenario.n_states
    size = N * n
    if size > MAX_STACKED_STATES:
        raise EngineError(f"exact second moments allow N·n ≤ {MAX_STACKED_STATES} (vec M has "
                          f"(N·n)² entries); here N·n = {size}")
    G = _generator(*closed_loop_matrices(scenario))
    x0 = np.asarray(scenario.initial_state(), dtype=float).reshape(size)
    m = np.outer(x0, x0).reshape(size * size)
    order = np.argsort(times, kind="stable")
    out = np.empty((times.size, size, size))
    now = 0.0
    for index in order:
        step = times[index] - now
        if step > 0.0:
            m = expm_multiply(G * step, m)
            now = times[index]
        out[index] = m.reshape(size, size)
    return 0.5 * (out + np.transpose(out, (0, 2, 1)))


def exact_second_moment(scenario: Scenario, t, *, quantity: str = "disagreement") -> np.ndarray:
    """Exact ensemble curves of a linear closed loop at the times ``t`` (R,).

    Parameters
    ----------
    scenario : Scenario
        Protocol ``"none"``, or ``"undirected"`` with ``Gamma`` = 0 (gains frozen at c_i(0));
        common or independent noise. Raises :class:`~engine.EngineError` otherwise.
    t : array_like, shape (R,)
        Times ≥ 0 (e.g. ``result.t``).
    quantity : str
        ``"disagreement"``: (R,) E|ϑ|², as ``Result.ms_disagreement``;
        ``"component_error"``: (R, n) Σ_i E (x_ik − x_1k)², as ``Result.ms_component_error``;
        ``"relative_error"``: (R, N, n) E (x_ik − x_1k)², as ``Result.ms_relative_error``.

    These are the moments of the SDE itself: a simulation at step dt differs from them by its
    weak error (order dt for the engine's schemes) besides the Monte Carlo error.
    """
    if quantity not in QUANTITIES:
        raise EngineError(f"`quantity` must be one of {QUANTITIES}, found {quantity!r}")
    N, n = scenario.n_agents, scenario.n_states
    M = second_moment_matrices(scenario, t).reshape(-1, N, n, N, n)
    diag = np.einsum("riaia->ria", M)                     # E x_ia²
    if quantity == "disagreement":
        total = np.einsum("riaja->ra", M)                 # Σ_ij E x_ia x_ja
        return diag.sum(axis=1).sum(axis=1) - total.sum(axis=1) / N
    cross = np.einsum("riaa->ria", M[:, :, :, 0, :])      # E x_ia x_1a
    relative = diag - 2.0 * cross + diag[:, :1, :]
    relative[:, 0, :] = 0.0
    if quantity == "relative_error":
        return relative
    return relative.sum(axis=1)
