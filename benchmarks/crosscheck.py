"""Cross-checks of the references before anything is timed.

The C loop (file mode), the SIMD C loop (file mode), the NumPy reference, sdeint and the JAX
peer integrate the same increments; their final states must agree to about machine precision
(the only differences are the order of floating-point sums inside the small products, and
contractions under -ffast-math / XLA). Then the references that draw their own normals (both C
loops' run modes, JAX) are compared with NumPy on the statistics.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import c_loop, simd_loop
from .model import Model
from .numpy_reference import final_statistics, simulate_numpy
from .peers import jax_available, make_jax_simulator, simulate_jax_dw, simulate_sdeint

#: Relative agreement required of trajectories on identical increments.
TRAJECTORY_RTOL = 1e-12


@dataclasses.dataclass
class TrajectoryCheck:
    n_paths: int
    n_steps: int
    dt: float
    max_rel: dict[str, float]  # pair -> max |a - b| / max(|a|, tiny) over x and c
    tol: float = TRAJECTORY_RTOL

    @property
    def passed(self) -> bool:
        return all(np.isfinite(v) and v <= self.tol for v in self.max_rel.values())

    def summary(self) -> str:
        parts = ", ".join(f"{k}: {v:.1e}" for k, v in self.max_rel.items())
        verdict = "PASS" if self.passed else "FAIL"
        return (f"{verdict} (max relative difference of final (x, c) on identical increments, "
                f"{self.n_paths} paths x {self.n_steps} steps, dt={self.dt:g}, "
                f"tol {self.tol:g}: {parts})")


def rel_diff(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> float:
    """Max over x and c of the elementwise |a - b|, relative to the array's largest magnitude.

    Infinite when either side has a non-finite value (a diverged path proves nothing).
    """
    worst = 0.0
    for u, v in zip(a, b, strict=True):
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(v))):
            return float("inf")
        scale = max(float(np.max(np.abs(u))), 1e-300)
        worst = max(worst, float(np.max(np.abs(u - v))) / scale)
    return worst


def increments(n_paths: int, n_steps: int, dt: float, seed: int) -> np.ndarray:
    return np.sqrt(dt) * np.random.default_rng(seed).standard_normal((n_paths, n_steps))


def check_trajectories(model: Model, *, n_paths: int = 8, n_steps: int = 1024,
                       dt: float = 2.0**-10, seed: int = 12345,
                       with_sdeint: bool = True, with_simd: bool = True,
                       with_jax: bool | None = None) -> TrajectoryCheck:
    """C (file mode) vs NumPy vs sdeint, and the SIMD C loop and JAX (when installed) vs C,
    on the same increments. The default 8 paths fill a SIMD block only half: the unused lanes
    run too and must not leak into the used ones."""
    dW = increments(n_paths, n_steps, dt, seed)
    res_c = c_loop.run_file(model, dW, dt)
    res_np = simulate_numpy(model, n_paths, n_steps, dt, dW=dW)
    diffs = {"C vs NumPy": rel_diff(res_c, res_np)}
    if with_simd:
        diffs["SIMD C vs C"] = rel_diff(simd_loop.run_file(model, dW, dt), res_c)
    if with_jax is None:
        with_jax = jax_available()
    if with_jax:
        diffs["JAX vs C"] = rel_diff(simulate_jax_dw(model, dW, dt), res_c)
    if with_sdeint:
        res_sde = simulate_sdeint(model, n_paths, n_steps, dt, dW=dW)
        diffs["C vs sdeint"] = rel_diff(res_c, res_sde)
        diffs["NumPy vs sdeint"] = rel_diff(res_np, res_sde)
    return TrajectoryCheck(n_paths, n_steps, dt, diffs)


@dataclasses.dataclass
class StatisticsCheck:
    label: str
    a: dict[str, float]
    b: dict[str, float]
    z: dict[str, float]  # |mean_a - mean_b| / combined standard error
    z_max: float = 5.0

    @property
    def passed(self) -> bool:
        return all(np.isfinite(v) and v <= self.z_max for v in self.z.values())

    def summary(self) -> str:
        parts = ", ".join(f"{k}: {self.a[k]:.5g} vs {self.b[k]:.5g} (z={v:.2f})"
                          for k, v in self.z.items())
        return f"{'PASS' if self.passed else 'FAIL'} ({self.label}; |z| <= {self.z_max:g}: {parts})"


def path_observables(model: Model, x: np.ndarray, c: np.ndarray) -> dict[str, np.ndarray]:
    """Per-path quantities compared between independent runs (light-tailed on short horizons)."""
    xi = np.einsum("ij,pjk->pik", model.L, x)
    return {
        "log_xi2": np.log((xi**2).sum(axis=(1, 2))),
        "mean_c": c.mean(axis=1),
        "x0_2": x[:, 0, 1],
    }


def compare_samples(label: str, a: dict[str, np.ndarray], b: dict[str, np.ndarray],
                    z_max: float = 5.0) -> StatisticsCheck:
    ma, mb, z = {}, {}, {}
    for k in a:
        ua, ub = a[k][np.isfinite(a[k])], b[k][np.isfinite(b[k])]
        ma[k], mb[k] = float(ua.mean()), float(ub.mean())
        se = np.sqrt(ua.var(ddof=1) / ua.size + ub.var(ddof=1) / ub.size)
        z[k] = abs(ma[k] - mb[k]) / se if se > 0 else (0.0 if ma[k] == mb[k] else np.inf)
    return StatisticsCheck(label, ma, mb, z, z_max)


def check_c_statistics(model: Model, *, n_paths: int = 4000, n_steps: int = 1000,
                       dt: float = 1e-3, seed: int = 7, simd: bool = False) -> StatisticsCheck:
    """C run mode (its own xoshiro/Box–Muller normals) vs NumPy (PCG64) on the checksums;
    ``simd=True``: the SIMD C loop's run mode (the same streams, libmvec's log/cos/sin).

    The C run mode has the paper model built in (preset graph of ``model.protocol``, fixed x0):
    ``model`` must be :func:`~benchmarks.model.paper_model` or ``undirected_model``.

    The C loop reports only means, so the standard error comes from the NumPy sample (the
    two runs have the same number of paths and, under the null, the same variance).
    """
    runner = simd_loop.run if simd else c_loop.run
    out_c = runner(n_paths, n_steps, dt, seed, protocol=model.protocol, gamma=model.gamma)
    x, c = simulate_numpy(model, n_paths, n_steps, dt, seed=seed)
    obs = path_observables(model, x, c)
    st_np = final_statistics(model, x, c)
    a = {"mean_final_log_xi2": out_c["mean_final_log_xi2"], "mean_final_c": out_c["mean_final_c"]}
    b = {"mean_final_log_xi2": st_np["mean_final_log_xi2"], "mean_final_c": st_np["mean_final_c"]}
    sd = {"mean_final_log_xi2": obs["log_xi2"].std(ddof=1),
          "mean_final_c": obs["mean_c"].std(ddof=1)}
    z = {k: abs(a[k] - b[k]) / (sd[k] * np.sqrt(2.0 / n_paths)) for k in a}
    name = "SIMD C" if simd else "C"
    return StatisticsCheck(f"{name} run mode vs NumPy, {n_paths} paths x {n_steps} steps",
                           a, b, z)


def check_jax_statistics(model: Model, *, n_paths: int = 4000, n_steps: int = 1000,
                         dt: float = 1e-3, seed: int = 7) -> StatisticsCheck:
    """The JAX peer with its own normals (the timed code path) vs NumPy, per-path samples."""
    x_j, c_j = make_jax_simulator(model, n_steps, dt)(seed, n_paths)
    x, c = simulate_numpy(model, n_paths, n_steps, dt, seed=seed)
    return compare_samples(f"JAX (own normals) vs NumPy, {n_paths} paths x {n_steps} steps",
                           path_observables(model, x_j, c_j), path_observables(model, x, c))


# ----------------------------------------------------------------------------- engine

def engine_scenario_for(model: Model, *, n_paths: int, n_steps: int, dt: float,
                        scheme: str = "euler", seed: int = 0, **extra):
    """An ``engine.Scenario`` integrating exactly ``model`` (same W, x0, c0, gains)."""
    import engine

    kwargs = dict(adjacency=model.W, protocol=model.protocol, gamma=model.gamma, mu=model.mu,
                  k1=model.k1, k2=model.k2, c0=model.c0, x0=model.x0, A=model.A, B=model.B,
                  C=model.C, T=n_steps * dt, dt=dt, n_paths=n_paths, seed=seed, scheme=scheme,
                  noise="common")
    kwargs.update(extra)
    return engine.Scenario(**kwargs)


def check_engine_trajectories(model: Model, *, n_paths: int = 3, n_steps: int = 1024,
                              dt: float = 2.0**-10, seed: int = 5) -> TrajectoryCheck:
    """engine.simulate (scheme "euler") vs the C loop on the engine's own increments.

    ``engine.brownian_increments`` returns the increments the kernel draws for each path; the
    C loop integrates them in file mode and its final states are compared with the engine's
    recorded sample paths (``record_every = n_steps``: the last record is the final state).
    """
    import engine

    sc = engine_scenario_for(model, n_paths=n_paths, n_steps=n_steps, dt=dt, seed=seed,
                             record_every=n_steps, n_sample_paths=n_paths)
    if sc.n_steps != n_steps:
        raise RuntimeError(f"engine took {sc.n_steps} steps for T = {sc.T}, dt = {dt}")
    dW = engine.brownian_increments(sc, np.arange(n_paths))[:, :, 0]
    result = engine.simulate(sc)
    res_engine = (np.asarray(result.sample_x[:, -1]), np.asarray(result.sample_gain[:, -1]))
    res_c = c_loop.run_file(model, dW, dt)
    return TrajectoryCheck(n_paths, n_steps, dt, {"engine vs C": rel_diff(res_engine, res_c)})
