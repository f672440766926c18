"""Shared fixtures of the engine verification suite: an independent NumPy reference.

``reference`` re-implements the paper's closed loop and the four time-stepping schemes in plain
NumPy, written from the equations (paper eq. (2) and ``shared/notes/numerics.md``), not from the
numba kernel. It is vectorised over Monte Carlo paths and integrates *given* Brownian increments,
so tests can feed it ``engine.brownian_increments(scenario, paths)`` and compare step by step.

Equations (W[i, j] > 0: agent i receives from agent j; x has shape (paths, N, n)):

    ξ_i = Σ_j W_ij (x_i − x_j),          σ_i = ξ_iᵀ P ξ_i,
    Σ_i = k1 (k2 + σ_i/c_i)^μ (unified),  k1 (k2 + σ_i)^μ (remark),  1 (undirected),
    u_i = c_i Σ_i K ξ_i  (u = 0 for "none"),  f_i = A x_i + B u_i,
    ċ_i = e^{γt} ξ_iᵀ Γ ξ_i  (0 for "none"),  g_i = C̃ x_i,  C̃ = noise_scale · C.

Schemes (h = dt, ΔW common to all agents or one per agent):

    euler     x⁺ = x + h f + C̃x ΔW,                          c⁺ = c + h ċ
    milstein  euler + ½ C̃² x (ΔW² − h)
    tamed     x_i⁺ = x_i + h f_i/√(1 + h²‖f_i‖²) + C̃x_i ΔW,  c_i⁺ = c_i + h ċ_i/√(1 + h²ċ_i²)
              (each agent tamed by its own drift; ``tamed_global=True``: the former taming of
              every f_i and ċ_i by 1/(1 + h‖F‖), F = (all f_i, all ċ_i) of the path)
    implicit  (I − h(I_N⊗A + diag(c∘Σ) L⊗BK)) x⁺ = x + C̃x ΔW  (dense solve of the N·n system),
              c⁺ = c + h ċ(x)
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse as sp

import engine

#: A path is declared diverged once its joint norm sqrt(Σ|x_i|² + Σc_i²) reaches this bound or
#: turns non-finite (engine.kernels.codes.DIVERGENCE_BOUND).
DIVERGENCE_BOUND = 1e50


@dataclass
class RefRun:
    """Records of a reference run, on the grid k = 0, r, 2r, … (r = record_every)."""

    t: np.ndarray            # (R,)
    x: np.ndarray            # (P, R, N, n)
    c: np.ndarray            # (P, R, N)
    sigma_gain: np.ndarray   # (P, R, N)
    input_norm: np.ndarray   # (P, R, N)
    diverged_step: np.ndarray  # (P,) −1, or the first step k whose state broke the bound
    final_x: np.ndarray      # (P, N, n) state after the last step (frozen at divergence)


def _apply_graph(W, x: np.ndarray) -> np.ndarray:
    """ξ (P, N, n) from x (P, N, n): ξ_i = Σ_j W_ij (x_i − x_j), W dense or scipy sparse."""
    P_, N, n = x.shape
    flat = np.transpose(x, (1, 0, 2)).reshape(N, P_ * n)
    deg = np.asarray(W.sum(axis=1)).ravel()
    Wx = np.asarray(W @ flat)
    xi = deg[:, None] * flat - Wx
    return np.transpose(xi.reshape(N, P_, n), (1, 0, 2))


def closed_loop(x, c, t, *, A, B, K, P, Gamma, W, protocol, gamma, mu, k1, k2):
    """f (P, N, n), ċ (P, N), Σ (P, N), u (P, N, m) of the closed loop at time t."""
    xi = _apply_graph(W, x)
    sigma = np.einsum("pia,ab,pib->pi", xi, P, xi)
    if protocol == "unified":
        Sig = k1 * (k2 + sigma / c) ** mu
    elif protocol == "remark":
        Sig = k1 * (k2 + sigma) ** mu
    elif protocol == "undirected":
        Sig = np.ones_like(sigma)
    elif protocol == "none":
        Sig = np.zeros_like(sigma)
    else:  # pragma: no cover - the tests only pass known names
        raise ValueError(protocol)
    Kxi = np.einsum("ra,pia->pir", K, xi)
    u = (c * Sig)[..., None] * Kxi
    f = np.einsum("ab,pib->pia", A, x) + np.einsum("ar,pir->pia", B, u)
    if protocol == "none":
        cdot = np.zeros_like(c)
    else:
        cdot = np.exp(gamma * t) * np.einsum("pia,ab,pib->pi", xi, Gamma, xi)
    return f, cdot, Sig, u


def reference_run(scenario: engine.Scenario, dW: np.ndarray, *, record_every: int | None = None,
                  gains: engine.ProtocolGains | None = None, x0: np.ndarray | None = None,
                  tamed_global: bool = False) -> RefRun:
    """Integrate ``scenario`` on the increments ``dW`` (P, n_steps, n_noise) in plain NumPy."""
    g = gains if gains is not None else engine.protocol_gains(scenario)
    A = np.array(scenario.A)
    B = np.array(scenario.B)
    Ct = scenario.noise_scale * np.array(scenario.C)
    W = scenario.adjacency
    N, n = scenario.n_agents, scenario.n_states
    h = scenario.dt
    n_paths, n_steps, n_noise = dW.shape
    assert n_steps == scenario.n_steps
    r = record_every if record_every is not None else (scenario.record_every or 1)
    params = dict(A=A, B=B, K=np.array(g.K), P=np.array(g.P), Gamma=np.array(g.Gamma), W=W,
                  protocol=scenario.protocol, gamma=scenario.gamma, mu=scenario.mu,
                  k1=scenario.k1, k2=scenario.k2)
    start = scenario.initial_state() if x0 is None else x0
    x = np.broadcast_to(start, (n_paths, N, n)).astype(float).copy()
    c = np.broadcast_to(np.asarray(scenario.c0, float), (n_paths, N)).copy()
    R = n_steps // r + 1
    rec_x = np.full((n_paths, R, N, n), np.nan)
    rec_c = np.full((n_paths, R, N), np.nan)
    rec_s = np.full((n_paths, R, N), np.nan)
    rec_u = np.full((n_paths, R, N), np.nan)
    diverged = np.full(n_paths, -1, dtype=np.int64)
    if scenario.scheme == "implicit":
        Wd = W.toarray() if sp.issparse(W) else np.asarray(W)
        L = np.diag(Wd.sum(axis=1)) - Wd
        BK = B @ params["K"]
        base = np.kron(np.eye(N), A)
        LBK = np.kron(L, BK)  # block (i, j) = L_ij BK; rows are then scaled by c_i Σ_i
        eye = np.eye(N * n)
    CC = Ct @ Ct
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(n_steps + 1):
            t = k * h
            f, cdot, Sig, u = closed_loop(x, c, t, **params)
            alive = diverged < 0
            if k % r == 0:
                j = k // r
                rec_x[alive, j] = x[alive]
                rec_c[alive, j] = c[alive]
                rec_s[alive, j] = Sig[alive]
                rec_u[alive, j] = np.linalg.norm(u, axis=2)[alive]
            if k == n_steps:
                break
            d = dW[:, k, :]
            dw = d[:, :, None]  # (P, 1, 1) common noise, (P, N, 1) one ΔW_i per agent
            gx = np.einsum("ab,pib->pia", Ct, x)
            if scenario.scheme == "euler":
                x_new = x + h * f + gx * dw
                c_new = c + h * cdot
            elif scenario.scheme == "milstein":
                x_new = (x + h * f + gx * dw
                         + 0.5 * np.einsum("ab,pib->pia", CC, x) * (dw * dw - h))
                c_new = c + h * cdot
            elif scenario.scheme == "tamed" and tamed_global:
                normF = np.sqrt((f ** 2).sum(axis=(1, 2)) + (cdot ** 2).sum(axis=1))
                scale = 1.0 / (1.0 + h * normF)
                x_new = x + h * scale[:, None, None] * f + gx * dw
                c_new = c + h * scale[:, None] * cdot
            elif scenario.scheme == "tamed":
                x_scale = 1.0 / np.sqrt(1.0 + h ** 2 * (f ** 2).sum(axis=2))   # (P, N)
                c_scale = 1.0 / np.sqrt(1.0 + (h * cdot) ** 2)
                x_new = x + h * x_scale[:, :, None] * f + gx * dw
                c_new = c + h * c_scale * cdot
            elif scenario.scheme == "implicit":
                gain = c * Sig  # frozen over the step
                Mats = eye[None] - h * (base[None] + np.repeat(gain, n, axis=1)[:, :, None]
                                        * LBK[None])
                rhs = (x + gx * dw).reshape(n_paths, N * n)
                x_new = np.linalg.solve(Mats, rhs[..., None])[..., 0].reshape(n_paths, N, n)
                c_new = c + h * cdot
            else:  # pragma: no cover
                raise ValueError(scenario.scheme)
            # the joint norm sqrt(Σ|x_i|² + Σc_i²) of the path, compared with the bound
            size = np.sqrt((x_new ** 2).sum(axis=(1, 2)) + (c_new ** 2).sum(axis=1))
            broke = alive & ~(size < DIVERGENCE_BOUND)
            diverged[broke] = k + 1
            keep = diverged < 0
            x[keep] = x_new[keep]
            c[keep] = c_new[keep]
    t_rec = np.arange(R) * r * h
    return RefRun(t=t_rec, x=rec_x, c=rec_c, sigma_gain=rec_s, input_norm=rec_u,
                  diverged_step=diverged, final_x=x)


def reference_statistics(run: RefRun, n_band: int | None = None) -> dict[str, np.ndarray]:
    """Ensemble statistics over the non-diverged paths of ``run``, from their definitions."""
    ok = run.diverged_step < 0
    x = run.x[ok]                      # (P, R, N, n)
    c = run.c[ok]
    N = x.shape[2]
    nb = min(N, 8) if n_band is None else n_band
    rel = (x - x[:, :, :1, :]) ** 2    # (x_ik − x_1k)²
    theta = x - x.mean(axis=2, keepdims=True)
    dis = (theta ** 2).sum(axis=(2, 3))            # |ϑ|² per path and record
    comp = rel.sum(axis=2)                         # Σ_i (x_ik − x_1k)²
    levels = engine.QUANTILE_LEVELS
    return dict(
        ms_relative_error=rel.mean(axis=0),
        ms_disagreement=dis.mean(axis=0),
        mean_gain=c.mean(axis=0),
        disagreement=dis, component=comp, gain=c[:, :, :nb],
        disagreement_quantiles=np.quantile(dis, levels, axis=0),
        component_error_quantiles=np.quantile(comp, levels, axis=0),
        gain_quantiles=np.quantile(c[:, :, :nb], levels, axis=0),
    )


def relative_difference(a: np.ndarray, b: np.ndarray) -> float:
    """max |a − b| / max(max |b|, tiny): one relative number for a whole array."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    assert a.shape == b.shape, (a.shape, b.shape)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.fixture(scope="session")
def reference():
    """The NumPy reference implementation (see the module docstring)."""
    return SimpleNamespace(run=reference_run, statistics=reference_statistics,
                           closed_loop=closed_loop, rel=relative_difference,
                           DIVERGENCE_BOUND=DIVERGENCE_BOUND)


# the sweep tests' shared fixtures (tests/engine/test_sweep.py, test_sweep_store.py)


@pytest.fixture(scope="module")
def client():
    """A Dask client of a LocalCluster of two worker processes, one per test module."""
    from distributed import Client

    from engine import _sweep

    with _sweep.local_cluster(2) as cluster, Client(cluster) as dask_client:
        yield dask_client


def _seeds_of(base_seed: int, k: int) -> list[int]:
    """The seeds a sweep must use: child j of SeedSequence(seed).spawn(k), 31 bits."""
    children = np.random.SeedSequence(base_seed).spawn(k)
    return [int(c.generate_state(1, dtype=np.uint32)[0]) >> 1 for c in children]


@pytest.fixture(scope="session")
def seeds_of():
    """``seeds_of(base_seed, k)``: the k cell seeds derived from ``base_seed`` with NumPy's
    SeedSequence (not with the sweep's own helpers)."""
    return _seeds_of
