"""Large networks: the scheme the engine recommends for N·m > IMPLICIT_MAX_SYSTEM (tamed Euler,
tamed per agent) against Euler at dt/8 on the same Brownian paths, at N = 1,000 and 10,000.

Undirected ``ring_with_chords(N, sparse=True)``, undirected protocol, 64 paths, T = 0.5,
dt = 1e-3, records every 0.05. The runs at dt sum 8 normals per step (``substeps``), so they
follow the Brownian paths of the run at dt/8. Reported per N: the largest relative error over
the records of E|ϑ|² and of the agents' mean gain, for tamed and for Euler at dt, the Monte
Carlo standard error of the reference's means (relative), and the wall time of a tamed and an
Euler run at dt, taken in turns (best of the repeats).

Run alone: ``python -m benchmarks --only large_network``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

SIZES = (1000, 10_000)
N_PATHS = 64
FINE = 8
DT = 1e-3


def _scenario(N: int, scheme: str, dt: float, record_every: int):
    import engine

    W = engine.graphs.ring_with_chords(N, sparse=True)
    return engine.Scenario(adjacency=W, protocol="undirected", T=0.5, dt=dt, n_paths=N_PATHS,
                           seed=3, scheme=scheme, record_every=record_every, n_sample_paths=0)


def _case(N: int, repeats: int, log) -> dict[str, Any]:
    from engine import _checks
    from engine.schemes import LARGE_NETWORK_SCHEME

    from .timing import measure_interleaved

    t0 = time.perf_counter()
    fine = _checks._run(_scenario(N, "euler", DT / FINE, 50 * FINE), 1, N_PATHS)
    fine_s = time.perf_counter() - t0
    x = fine.sample_x
    theta = ((x - x.mean(axis=2, keepdims=True)) ** 2).sum(axis=(2, 3))[:, 1:]
    gain = fine.sample_gain.mean(axis=2)[:, 1:]
    del x
    row: dict[str, Any] = {"N": N, "paths": N_PATHS, "dt": DT, "fine_dt": DT / FINE,
                           "fine_seconds": fine_s, "reference_used": fine.n_paths_used}
    se_theta = theta.std(axis=0, ddof=1) / np.sqrt(N_PATHS) / theta.mean(axis=0)
    se_gain = gain.std(axis=0, ddof=1) / np.sqrt(N_PATHS) / gain.mean(axis=0)
    row["mc_se_theta"] = float(se_theta.max())
    row["mc_se_gain"] = float(se_gain.max())
    for scheme in (LARGE_NETWORK_SCHEME, "euler"):
        run = _checks._run(_scenario(N, scheme, DT, 50), FINE, 0)
        err_theta = run.ms_disagreement[1:] / fine.ms_disagreement[1:] - 1.0
        err_gain = run.mean_gain.mean(axis=1)[1:] / fine.mean_gain.mean(axis=1)[1:] - 1.0
        row[f"{scheme}_used"] = run.n_paths_used
        row[f"{scheme}_err_theta"] = float(np.abs(err_theta).max())
        row[f"{scheme}_err_gain"] = float(np.abs(err_gain).max())
        row[f"{scheme}_err_theta_by_t"] = [float(v) for v in err_theta]
    import engine

    tamed = _scenario(N, LARGE_NETWORK_SCHEME, DT, 50)
    euler = _scenario(N, "euler", DT, 50)
    timings = measure_interleaved([lambda: engine.simulate(tamed),
                                   lambda: engine.simulate(euler)], repeats=repeats)
    row["tamed_s"], row["euler_s"] = timings[0].best, timings[1].best
    log(f"large network N = {N}: tamed E|theta|^2 err {row['tamed_err_theta']:.2e}, "
        f"gain err {row['tamed_err_gain']:.2e}; euler {row['euler_err_theta']:.2e}, "
        f"{row['euler_err_gain']:.2e}; MC SE {row['mc_se_theta']:.1e}, {row['mc_se_gain']:.1e}"
        f"; tamed/euler time {row['tamed_s'] / row['euler_s']:.3f}")
    return row


def large_network_benchmark(quick: bool, log) -> dict[str, Any]:
    """Rows of the section (N = 1,000 only with ``quick``)."""
    sizes = SIZES[:1] if quick else SIZES
    return {"rows": [_case(N, 3, log) for N in sizes]}


def format_report(res: dict[str, Any]) -> str:
    """A plain-text / Markdown table of the rows."""
    head = ("| N | paths | tamed: max rel. err. E\\|ϑ\\|² | tamed: mean gain | Euler at dt: "
            "E\\|ϑ\\|² | Euler at dt: mean gain | MC SE (rel.) E\\|ϑ\\|², gain | "
            "tamed / Euler time |")
    lines = [head, "|" + "---|" * 8]
    for r in res.get("rows", []):
        lines.append(
            f"| {r['N']:,} | {r['paths']} | {r['tamed_err_theta']:.2e} | "
            f"{r['tamed_err_gain']:.2e} | {r['euler_err_theta']:.2e} | "
            f"{r['euler_err_gain']:.2e} | {r['mc_se_theta']:.1e}, {r['mc_se_gain']:.1e} | "
            f"{r['tamed_s'] / r['euler_s']:.3f} |")
    lines.append("")
    lines.append(f"Reference: Euler at dt/{FINE} on the same Brownian paths; errors are the "
                 "largest over the records t = 0.05 … 0.5.")
    return "\n".join(lines)
