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
import contextlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

SPEEDUP_TARGET = 1.8
OVERHEAD_TARGET = 0.05


def _cpu(pids: list[int]) -> float:
    """CPU seconds (user + system) used so far by this process and the processes ``pids``."""
    import psutil

    total = time.process_time()
    for pid in pids:
        times = psutil.Process(pid).cpu_times()
        total += times.user + times.system
    return total


def _best(fn, repeats: int, pids: list[int] = ()) -> tuple[float, float]:
    """(wall, CPU) seconds of the fastest of ``repeats`` calls of ``fn``; CPU counts this
    process and the worker processes ``pids`` (steady when other jobs share the cores)."""
    runs = []
    for _ in range(repeats):
        c0 = _cpu(list(pids))
        t0 = time.perf_counter()
        fn()
        runs.append((time.perf_counter() - t0, _cpu(list(pids)) - c0))
    return min(runs)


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

    def one_thread(fn):
        def run():
            numba.set_num_threads(1)
            try:
                return fn()
            finally:
                numba.set_num_threads(default_threads)
        return run

    default_cell, default_cpu = _best(one_thread(lambda: engine.simulate(engine.Scenario())),
                                      repeats)
    # a trivial task's own work (Scenario from JSON, simulate, theorem check, metrics)
    task = (trivial.cells[0].to_json(), trivial.metrics, trivial.tolerance)
    trivial_cell, trivial_cpu = _best(one_thread(lambda: _run_cell(*task)), 20)

    def loop():
        return [engine.simulate(c) for c in spec.cells]

    overhead: dict[str, Any] = {"default_cell_s": default_cell, "default_cell_cpu_s":
                                default_cpu, "trivial_task_s": trivial_cell,
                                "trivial_task_cpu_s": trivial_cpu, "tasks": trivial.n_cells}
    cases = ("loop 1", f"loop {default_threads}", "sweep 1", "sweep 2")
    best: dict[str, tuple[float, float]] = {}
    started: dict[int, float] = {}
    with contextlib.ExitStack() as stack, tempfile.TemporaryDirectory() as tmp:
        stores = iter(Path(tmp) / f"s{i}.zarr" for i in range(1000))
        clients, pids = {}, {}
        for workers in (1, 2):
            t0 = time.perf_counter()
            cluster = stack.enter_context(local_cluster(workers))
            clients[workers] = stack.enter_context(Client(cluster))
            started[workers] = time.perf_counter() - t0
            pids[workers] = list(clients[workers].run(os.getpid).values())
            # warm: numba kernels loaded in every worker before timing
            run_sweep(SweepSpec.build(base.replace(T=0.01), {"gamma": [0.0, 1.0, 2.0]}),
                      client=clients[workers])
        runs = {"loop 1": (one_thread(loop), []), f"loop {default_threads}": (loop, [])}
        for workers in (1, 2):
            runs[f"sweep {workers}"] = (
                lambda c=clients[workers]: run_sweep(spec, client=c, store=next(stores)),
                pids[workers])
        # rounds of every case in turn, so that a change of the machine's load hits them alike
        for _ in range(repeats):
            for case in cases:
                fn, case_pids = runs[case]
                timing = _best(fn, 1, case_pids)
                best[case] = min(best.get(case, timing), timing)
        for workers in (1, 2):
            client = clients[workers]
            # one task per trivial cell: the scheduling cost every task pays
            tiny, tiny_cpu = _best(lambda c=client: run_sweep(
                trivial, client=c, store=next(stores), max_task_cells=1), repeats,
                pids[workers])
            overhead[f"wall_per_task_s_{workers}w"] = tiny / trivial.n_cells
            overhead[f"cpu_per_task_s_{workers}w"] = tiny_cpu / trivial.n_cells
            # the same cells batched as the sweep does by default (up to 64 per task)
            batched, _ = _best(lambda c=client: run_sweep(trivial, client=c,
                                                          store=next(stores)), repeats)
            overhead[f"wall_per_batched_cell_s_{workers}w"] = batched / trivial.n_cells
    loop_1 = best["loop 1"][0]
    loop_n = best[f"loop {default_threads}"][0]

    def row(case, workers, wall, cpu, **extra):
        return {"case": case, "workers": workers, "cells": n, "seconds": wall,
                "cells_per_s": n / wall, "speedup": loop_1 / wall, "cpu_per_cell_s": cpu / n,
                **extra}

    rows: list[dict[str, Any]] = [
        row("plain loop over engine.simulate, 1 numba thread", 1, *best["loop 1"]),
        row(f"plain loop over engine.simulate, {default_threads} numba threads (default)", 1,
            *best[f"loop {default_threads}"]),
    ] + [row(f"sweep on {w} worker process(es)", w, *best[f"sweep {w}"],
             cluster_start_s=started[w]) for w in (1, 2)]
    # per task, less the task's own work: wall on one worker (what a sweep of many short cells
    # waits), and CPU of the client and workers together (what it costs the machine)
    overhead["per_task_s"] = max(overhead["wall_per_task_s_1w"] - trivial_cell, 0.0)
    overhead["per_task_cpu_s"] = max(overhead["cpu_per_task_s_1w"] - trivial_cpu, 0.0)
    overhead["fraction_of_default_cell"] = overhead["per_task_s"] / default_cell
    overhead["cpu_fraction_of_default_cell"] = overhead["per_task_cpu_s"] / default_cpu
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
        f"scheme {base.scheme!r}; best of {repeats} rounds, each round timing every case in "
        f"turn.",
        "Sweeps include the per-cell theorem check and metrics and the zarr writes; the plain "
        "loop only calls engine.simulate. CPU counts the client process (scheduler, client, "
        "zarr) and the workers.",
        f"Overhead: {trivial.n_cells} one-step one-path cells on 1 worker, one task each, "
        f"per task less the in-process cost of such a cell ({trivial_cell * 1e3:.2f} ms wall, "
        f"{trivial_cpu * 1e3:.2f} ms CPU: simulate, theorem check, metrics); default cell "
        f"{default_cell * 1e3:.1f} ms wall, {default_cpu * 1e3:.1f} ms CPU on 1 thread.",
        f"Ceiling at the time of the run: the engine's own {default_threads}-thread loop "
        f"(each default cell is two blocks of paths, split over the threads) reached "
        f"{loop_1 / loop_n:.2f}x the 1-thread loop; a multi-process speed-up cannot exceed "
        f"what the cores give it.",
        f"Machine: {os.cpu_count()} cores; workers run 1 thread and 1 numba thread each; "
        f"1-min load average {load_before:.2f} before, {os.getloadavg()[0]:.2f} after (other "
        f"jobs on the cores slow the sweeps and the loop alike, but not equally).",
    ]
    return {"quick": quick, "load_average": [load_before, os.getloadavg()[0]], "rows": rows,
            "overhead": overhead, "targets": targets, "notes": notes}


def _ms(value: float | None) -> str:
    return "n/a" if value is None else f"{value * 1e3:.2f} ms"


def format_report(result: dict[str, Any]) -> str:
    """Plain-text table of :func:`sweep_benchmark`'s result (older stored results, without
    some fields, print "n/a" there)."""
    lines = [f"{'case':<60}{'cells/s':>9}{'seconds':>9}{'speed-up':>10}{'CPU/cell':>10}"]
    for r in result["rows"]:
        cpu = r.get("cpu_per_cell_s")
        lines.append(f"{r['case']:<60}{r['cells_per_s']:>9.2f}{r['seconds']:>9.3f}"
                     f"{r['speedup']:>9.2f}x{'n/a' if cpu is None else f'{cpu * 1e3:.1f}ms':>10}")
    o = result["overhead"]
    frac = o.get("cpu_fraction_of_default_cell")
    lines.append(f"overhead per task on 1 worker: {_ms(o.get('per_task_s'))} wall, "
                 f"{_ms(o.get('per_task_cpu_s'))} CPU (wall per trivial task: 1 worker "
                 f"{_ms(o.get('wall_per_task_s_1w'))}, 2 workers "
                 f"{_ms(o.get('wall_per_task_s_2w'))}; batched up to 64 per task: "
                 f"{_ms(o.get('wall_per_batched_cell_s_1w'))} and "
                 f"{_ms(o.get('wall_per_batched_cell_s_2w'))} per cell); default cell "
                 f"{_ms(o.get('default_cell_s'))} wall, {_ms(o.get('default_cell_cpu_s'))} CPU; "
                 f"CPU overhead / default cell {'n/a' if frac is None else f'{frac:.1%}'}")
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
