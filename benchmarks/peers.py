"""Peer libraries on the same model: sdeint (per path) and JAX (``lax.scan`` + ``vmap``).

JAX is an optional peer: :func:`jax_available` says whether it can be imported, and the harness
reports "not installed" otherwise.
"""

from __future__ import annotations

import importlib.util

import numpy as np

from .model import Model

# ----------------------------------------------------------------------------- sdeint

def sdeint_terms(model: Model):
    """Drift ``f(y, t)`` (d,) and diffusion ``G(y, t)`` (d, 1) of the joint state y = (x, c).

    ``y[:N*n]`` holds the agents' states row by row, ``y[N*n:]`` the gains c_i; the gains have
    no noise term, so their rows of G are zero. Plain NumPy, as an sdeint user would write it.
    """
    N, n = model.n_agents, model.n_states
    A, B, C, P, K, Gam, L = (model.A, model.B, model.C, model.P, model.K, model.Gamma,
                             model.L)
    k1, k2, mu, gamma = model.k1, model.k2, model.mu, model.gamma
    Nn = N * n
    undirected = model.protocol == "undirected"

    def f(y, t):
        x = y[:Nn].reshape(N, n)
        c = y[Nn:]
        xi = L @ x
        sigma = np.einsum("ik,kl,il->i", xi, P, xi)
        q = np.einsum("ik,kl,il->i", xi, Gam, xi)
        if undirected:
            Sig = 1.0
        else:
            Sig = k1 * (k2 + sigma / c) if mu == 1.0 else k1 * (k2 + sigma / c) ** mu
        u = (c * Sig)[:, None] * (xi @ K.T)
        dx = x @ A.T + u @ B.T
        egt = 1.0 if gamma == 0.0 else np.exp(gamma * t)
        return np.concatenate([dx.reshape(Nn), egt * q])

    zeros_c = np.zeros((N, 1))

    def G(y, t):
        x = y[:Nn].reshape(N, n)
        return np.concatenate([(x @ C.T).reshape(Nn, 1), zeros_c])

    return f, G


def simulate_sdeint(model: Model, n_paths: int, n_steps: int, dt: float, *,
                    seed: int | None = 0, dW: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """sdeint.itoEuler path by path; returns the final ``x`` (P, N, n) and ``c`` (P, N).

    ``dW`` (n_paths, n_steps) fixes the increments (sdeint's ``dW=`` argument, shape
    (n_steps, 1) per path); otherwise each path draws its own from one seeded Generator.
    sdeint takes its step as ``(tspan[-1] - tspan[0]) / n_steps``; with ``dt`` a power of two
    that is exactly ``dt``.
    """
    import sdeint

    N, n = model.n_agents, model.n_states
    f, G = sdeint_terms(model)
    tspan = np.arange(n_steps + 1) * dt
    y0 = np.concatenate([model.x0.reshape(-1), model.c0]).astype(float)
    rng = np.random.default_rng(seed)
    xs = np.empty((n_paths, N, n))
    cs = np.empty((n_paths, N))
    for p in range(n_paths):
        inc = (dW[p].reshape(n_steps, 1) if dW is not None
               else np.sqrt(dt) * rng.standard_normal((n_steps, 1)))
        y = sdeint.itoEuler(f, G, y0, tspan, dW=inc)
        xs[p] = y[-1, :N * n].reshape(N, n)
        cs[p] = y[-1, N * n:]
    return xs, cs


# ----------------------------------------------------------------------------- JAX

def jax_available() -> bool:
    return importlib.util.find_spec("jax") is not None


def _jax_euler_step(model: Model, dt: float):
    """``step(x, c, k, dw) -> (x, c)``: one Euler step of one path, in jax.numpy."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    A, B, C, P, K, Gam, L = (jnp.asarray(a) for a in (model.A, model.B, model.C, model.P,
                                                      model.K, model.Gamma, model.L))
    k1, k2, mu, gamma = model.k1, model.k2, model.mu, model.gamma
    undirected = model.protocol == "undirected"

    def step(x, c, k, dw):
        xi = L @ x
        sigma = jnp.einsum("ik,kl,il->i", xi, P, xi)
        q = jnp.einsum("ik,kl,il->i", xi, Gam, xi)
        Sig = 1.0 if undirected else k1 * (k2 + sigma / c) ** mu
        u = (c * Sig)[:, None] * (xi @ K.T)
        x_new = x + (x @ A.T + u @ B.T) * dt + (x @ C.T) * dw
        c_new = c + dt * jnp.exp(gamma * k * dt) * q
        return x_new, c_new

    return step


def simulate_jax_dw(model: Model, dW: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The JAX peer's step (vmap over paths, lax.scan over steps) on given increments ``dW``
    (n_paths, n_steps); returns the final ``x`` (P, N, n) and ``c`` (P, N)."""
    import jax
    import jax.numpy as jnp

    step = _jax_euler_step(model, dt)
    x0, c0 = jnp.asarray(model.x0), jnp.asarray(model.c0)

    def one_path(dw_path):
        def body(carry, kdw):
            x, c = step(*carry, kdw[0], kdw[1])
            return (x, c), None

        ks = jnp.arange(dw_path.shape[0], dtype=jnp.float64)
        (x, c), _ = jax.lax.scan(body, (x0, c0), jnp.stack([ks, dw_path], axis=1))
        return x, c

    x, c = jax.jit(jax.vmap(one_path))(jnp.asarray(dW, dtype=jnp.float64))
    return np.asarray(x), np.asarray(c)


def make_jax_simulator(model: Model, n_steps: int, dt: float):
    """A jitted ``run(key, n_paths) -> (x, c)`` (lax.scan over steps, vmap over paths), float64.

    Raises ImportError when JAX is not installed. The increments are drawn inside the scan
    (``jax.random.normal`` per path-step with a split key per path).
    """
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    x0, c0 = jnp.asarray(model.x0), jnp.asarray(model.c0)
    sqrt_dt = float(np.sqrt(dt))
    euler = _jax_euler_step(model, dt)

    def step(carry, k):
        x, c, key = carry
        key, sub = jax.random.split(key)
        dw = sqrt_dt * jax.random.normal(sub, dtype=jnp.float64)
        x_new, c_new = euler(x, c, k, dw)
        return (x_new, c_new, key), None

    def one_path(key):
        (x, c, _), _ = jax.lax.scan(step, (x0, c0, key), jnp.arange(n_steps))
        return x, c

    batched = jax.jit(jax.vmap(one_path))

    def run(seed: int, n_paths: int):
        keys = jax.random.split(jax.random.PRNGKey(seed), n_paths)
        x, c = batched(keys)
        x.block_until_ready()
        return np.asarray(x), np.asarray(c)

    return run


_JAX_WORKER = """
import json, os, sys, time
os.sched_setaffinity(0, [int(c) for c in sys.argv[7].split(",")])  # before XLA starts threads
from benchmarks.model import paper_model, undirected_model
from benchmarks.peers import make_jax_simulator
protocol, P, S, dt, seed, repeats = sys.argv[1], *map(int, sys.argv[2:4]), float(sys.argv[4]), \\
    *map(int, sys.argv[5:7])
model = paper_model() if protocol == "unified" else undirected_model()
run = make_jax_simulator(model, S, dt)
run(seed, P)  # jit compile + first run
times, cpu = [], []
for _ in range(repeats):
    c0, t0 = time.process_time(), time.perf_counter()
    run(seed, P)
    times.append(time.perf_counter() - t0)
    cpu.append(time.process_time() - c0)
print(json.dumps({"times": times, "cpu_times": cpu}))
"""


def time_jax_on_cores(protocol: str, n_paths: int, n_steps: int, dt: float, seed: int,
                      repeats: int, cores: int = 1) -> dict[str, list[float]]:
    """Time the JAX peer in a subprocess pinned to ``cores`` CPUs (``sched_setaffinity``
    before JAX is imported, so every XLA thread inherits it): JAX on the same core count as an
    engine run with that many numba threads. Returns ``{"times": [...], "cpu_times": [...]}``."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    cpus = sorted(os.sched_getaffinity(0))[:cores]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    proc = subprocess.run(
        [sys.executable, "-c", _JAX_WORKER, protocol, str(n_paths), str(n_steps), repr(dt),
         str(seed), str(repeats), ",".join(map(str, cpus))],
        capture_output=True, text=True, env=env, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])
