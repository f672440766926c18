"""Sweep benchmark: cells/s of ``engine._sweep.sweep`` on 1 and 2 Dask workers against a plain
Python loop over ``engine.simulate`` on the same cells, and the scheduling overhead per task.

Targets (reported beside the numbers): with 2 workers at least 1.8× the plain loop on one
core (numba threads = 1); scheduling overhead per task at most 5 % of one default cell
(``engine.Scenario()``: 100 paths × 10,000 steps) on one core. Every sweep writes its zarr
store (a fresh one per repeat, so nothing is resumed). Cluster start-up is timed apart and
excluded from the rates; the workers are warmed (numba cache loaded) before timing.

Run alone: ``python -m benchmarks.sweep_bench [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

SPEEDUP_TARGET = 1.8
OVERHEAD_TARGET = 0.05


def _best(fn, repeats: int) -> float:
    """Best wall time (s) of ``repeats`` calls of ``fn``."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def sweep_benchmark(quick: bool) -> dict[str, Any]:
    """Measure sweep throughput and per-task overhead; a JSON-ready dict with ``rows``,
    ``overhead``, ``targets`` and ``notes``."""
    import numba
    from distributed import Client

    import engine
    from engine._sweep import SweepSpec, _run_cell, local_cluster, run_sweep

    repeats = 1 if quick else 3
    load_before = os.getloadavg()[0]
    # default cells (quick: a fifth of the horizon) over a gamma × noise grid
    base = engine.Scenario() if not quick else engine.Scenario(T=2.0)
    axes = ({"gamma": [0.0, 0.5, 1.0, 1.5], "noise_scale": [0.5, 0.75, 1.0, 1.25]}
            if not quick else {"gamma": [0.0, 0.5, 1.0], "noise_scale": [0.5, 1.0]})
    spec = SweepSpec.build(base, axes)
    trivial = SweepSpec.build(engine.Scenario(T=1e-3, dt=1e-3, n_paths=1),
                              {"gamma": [0.01 * i for i in range(100 if quick else 400)]})
    n = spec.n_cells
    engine.simulate(base.replace(n_paths=2, T=0.01))  # numba kernels loaded from the cache

    default_threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        default_cell = _best(lambda: engine.simulate(engine.Scenario()), repeats)
        loop_1 = _best(lambda: [engine.simulate(c) for c in spec.cells], repeats)
        # a trivial task's own work (Scenario from JSON, simulate, theorem check, metrics)
        task = (trivial.cells[0].to_json(), trivial.metrics, trivial.tolerance)
        trivial_cell = _best(lambda: _run_cell(*task), 20)
    finally:
        numba.set_num_threads(default_threads)
    loop_n = _best(lambda: [engine.simulate(c) for c in spec.cells], repeats)

    rows: list[dict[str, Any]] = [
        {"case": "plain loop over engine.simulate, 1 numba thread", "workers": 1,
         "cells": n, "seconds": loop_1, "cells_per_s": n / loop_1, "speedup": 1.0},
        {"case": f"plain loop over engine.simulate, {default_threads} numba threads "
                 "(engine default)", "workers": 1, "cells": n, "seconds": loop_n,
         "cells_per_s": n / loop_n, "speedup": loop_1 / loop_n},
    ]
    overhead: dict[str, Any] = {"default_cell_s": default_cell, "trivial_cell_s": trivial_cell,
                                "tasks": trivial.n_cells}
    with tempfile.TemporaryDirectory() as tmp:
        stores = iter(Path(tmp) / f"s{i}.zarr" for i in range(1000))
        for workers in (1, 2):
            t0 = time.perf_counter()
            with local_cluster(workers) as cluster, Client(cluster) as client:
                started = time.perf_counter() - t0
                client.run(lambda: engine.simulate(base.replace(n_paths=2, T=0.01)) and None)
                run_sweep(SweepSpec.build(base.replace(T=0.01), {"gamma": [0.0, 1.0]}),
                          client=client)
                wall = _best(lambda c=client: run_sweep(spec, client=c, store=next(stores)),
                             repeats)
                rows.append({"case": f"sweep on {workers} worker process(es)",
                             "workers": workers, "cells": n, "seconds": wall,
                             "cells_per_s": n / wall, "speedup": loop_1 / wall,
                             "cluster_start_s": started})
                tiny = _best(lambda c=client: run_sweep(trivial, client=c,
                                                        store=next(stores)), repeats)
                per_task = tiny / trivial.n_cells
                overhead[f"per_task_s_{workers}w"] = per_task
                # wall per task on one worker, less the task's own work
                if workers == 1:
                    overhead["per_task_s"] = max(per_task - trivial_cell, 0.0)
    overhead["fraction_of_default_cell"] = overhead["per_task_s"] / default_cell
    speedup = rows[-1]["speedup"]
    targets = [
        {"name": "2 workers vs plain loop (1 thread)", "value": speedup,
         "target": f">= {SPEEDUP_TARGET}", "met": speedup >= SPEEDUP_TARGET},
        {"name": "scheduling overhead per task / default cell",
         "value": overhead["fraction_of_default_cell"], "target": f"<= {OVERHEAD_TARGET:.0%}",
         "met": overhead["fraction_of_default_cell"] <= OVERHEAD_TARGET},
    ]
    cell = f"{base.n_paths} paths x {base.n_steps} steps, N = {base.n_agents}"
    notes = [
        f"{n} cells ({' x '.join(f'{k} {len(v)}' for k, v in axes.items())}) of {cell}, "
        f"scheme {base.scheme!r}; best of {repeats}.",
        "Sweeps include the per-cell theorem check and metrics and the zarr writes; the plain "
        "loop only calls engine.simulate.",
        f"Overhead: {trivial.n_cells} one-step one-path cells on 1 worker, wall per task less "
        f"the in-process run time of such a task ({trivial_cell * 1e3:.2f} ms: simulate, "
        f"theorem check, metrics); default cell "
        f"{default_cell * 1e3:.1f} ms on 1 thread.",
        f"Machine: {os.cpu_count()} cores; workers run 1 thread and 1 numba thread each; "
        f"1-min load average {load_before:.2f} before, {os.getloadavg()[0]:.2f} after (other "
        f"jobs on the cores slow the sweeps and the loop alike, but not equally).",
    ]
    return {"quick": quick, "load_average": [load_before, os.getloadavg()[0]], "rows": rows,
            "overhead": overhead, "targets": targets, "notes": notes}


def format_report(result: dict[str, Any]) -> str:
    """Plain-text table of :func:`sweep_benchmark`'s result."""
    lines = [f"{'case':<62}{'cells/s':>10}{'seconds':>10}{'speed-up':>10}"]
    for r in result["rows"]:
        lines.append(f"{r['case']:<62}{r['cells_per_s']:>10.2f}{r['seconds']:>10.3f}"
                     f"{r['speedup']:>9.2f}x")
    o = result["overhead"]
    lines.append(f"overhead per task: {o['per_task_s'] * 1e3:.2f} ms on 1 worker "
                 f"(wall per trivial task: 1 worker {o['per_task_s_1w'] * 1e3:.2f} ms, "
                 f"2 workers {o['per_task_s_2w'] * 1e3:.2f} ms); default cell "
                 f"{o['default_cell_s'] * 1e3:.1f} ms")
    for t in result["targets"]:
        value = f"{t['value']:.1%}" if "overhead" in t["name"] else f"{t['value']:.2f}x"
        lines.append(f"target {t['name']}: {value} (target {t['target']}) "
                     f"{'met' if t['met'] else 'NOT met'}")
    lines += [f"note: {note}" for note in result["notes"]]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.sweep_bench",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small cells, one repeat")
    parser.add_argument("--json", type=Path, help="also write the result as JSON here")
    args = parser.parse_args(argv)
    result = sweep_benchmark(args.quick)
    print(format_report(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    sys.exit(main())
