"""Vectorised NumPy reference: Euler–Maruyama over all paths at once.

State arrays have shape (n_paths, n_agents, n). Each step is a handful of small dense products
on the flattened (n_paths, n_agents * n) state with Kronecker-expanded matrices, which is the
fastest plain-NumPy form for the paper's 6-agent example (it is O(N^2) per path, so it is a
reference for small N only). The arithmetic is that of ``c_reference/euler_loop.c``.
"""

from __future__ import annotations

import numpy as np

from .model import Model

#: Paths per block: the (block, N*n) arrays then stay in cache and below OpenBLAS's threading
#: threshold (multi-threaded skinny products are many times slower here).
DEFAULT_BLOCK = 2048


def simulate_numpy(model: Model, n_paths: int, n_steps: int, dt: float, *,
                   seed: int | None = 0, dW: np.ndarray | None = None,
                   block: int = DEFAULT_BLOCK) -> tuple[np.ndarray, np.ndarray]:
    """Final states of ``n_paths`` paths after ``n_steps`` Euler–Maruyama steps of size ``dt``.

    Parameters
    ----------
    model : Model
    n_paths, n_steps : int
    dt : float
    seed : int, optional
        Master seed when ``dW`` is not given: block b of paths draws its increments (one
        scalar per path-step, step by step) from ``SeedSequence(seed).spawn(n_blocks)[b]``.
    dW : ndarray, shape (n_paths, n_steps), optional
        Brownian increments to use instead of drawing them.
    block : int
        Paths integrated together (a loop over blocks of paths, vectorised inside a block).

    Returns
    -------
    x : ndarray, shape (n_paths, N, n)
    c : ndarray, shape (n_paths, N)
    """
    if dW is not None:
        dW = np.asarray(dW, dtype=float)
        if dW.shape != (n_paths, n_steps):
            raise ValueError(f"`dW` must have shape {(n_paths, n_steps)}, found {dW.shape}")
    N, n = model.n_agents, model.n_states
    starts = range(0, n_paths, max(1, block))
    streams = np.random.SeedSequence(seed).spawn(len(starts))
    xs = np.empty((n_paths, N, n))
    cs = np.empty((n_paths, N))
    for start, stream in zip(starts, streams, strict=True):
        stop = min(n_paths, start + block)
        dW_b = dW[start:stop] if dW is not None else None
        rng = None if dW is not None else np.random.default_rng(stream)
        xs[start:stop], cs[start:stop] = _simulate_block(model, stop - start, n_steps, dt,
                                                         dW_b, rng)
    return xs, cs


def _simulate_block(model: Model, n_paths: int, n_steps: int, dt: float,
                    dW: np.ndarray | None, rng: np.random.Generator | None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """All paths of one block at once; increments from ``dW`` if given, else from ``rng``."""
    N, n, m = model.n_agents, model.n_states, model.n_inputs
    eye_N = np.eye(N)
    LkT = np.kron(model.L, np.eye(n)).T  # xi_flat = x_flat @ LkT
    AkT = np.kron(eye_N, model.A).T
    BkT = np.kron(eye_N, model.B).T
    CkT = np.kron(eye_N, model.C).T
    QT = np.concatenate([model.P, model.Gamma, model.K.T], axis=1)  # xi @ [P | Gamma | K']
    k1, k2, mu, gamma = model.k1, model.k2, model.mu, model.gamma
    sqrt_dt = np.sqrt(dt)

    x = np.broadcast_to(model.x0.reshape(1, N * n), (n_paths, N * n)).copy()
    c = np.broadcast_to(model.c0.reshape(1, N), (n_paths, N)).copy().reshape(n_paths * N)
    for s in range(n_steps):
        dw = dW[:, s] if dW is not None else sqrt_dt * rng.standard_normal(n_paths)
        xi = (x @ LkT).reshape(n_paths * N, n)
        Q = xi @ QT
        sigma = np.einsum("ik,ik->i", xi, Q[:, :n])
        q = np.einsum("ik,ik->i", xi, Q[:, n:2 * n])
        base = k2 + sigma / c
        if model.protocol == "undirected":
            Sig = 1.0
        else:
            Sig = k1 * base if mu == 1.0 else k1 * base**mu
        u = (c * Sig)[:, None] * Q[:, 2 * n:]
        drift = x @ AkT + u.reshape(n_paths, N * m) @ BkT
        x = x + drift * dt + (x @ CkT) * dw[:, None]
        egt = 1.0 if gamma == 0.0 else np.exp(gamma * s * dt)
        c = c + dt * egt * q
    return x.reshape(n_paths, N, n), c.reshape(n_paths, N)


def final_statistics(model: Model, x: np.ndarray, c: np.ndarray) -> dict[str, float]:
    """Checksums printed by the C loop: means over finite paths of |xi|^2, log|xi|^2, mean_i c_i."""
    xi = np.einsum("ij,pjk->pik", model.L, x)
    xi2 = (xi**2).sum(axis=(1, 2))
    cm = c.mean(axis=1)
    ok = np.isfinite(xi2) & np.isfinite(cm)
    return {
        "mean_final_xi2": float(xi2[ok].mean()),
        "mean_final_log_xi2": float(np.log(np.maximum(xi2[ok], 1e-300)).mean()),
        "mean_final_c": float(cm[ok].mean()),
        "n_nonfinite": int((~ok).sum()),
    }
