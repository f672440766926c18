"""``python -m benchmarks``: run the sections, print the tables, write RESULTS.md and plots.

Sections (``--only`` takes a name or its number, and may be repeated)::

    1 throughput   C loop, SIMD C loop, NumPy, sdeint, JAX and the engine on the paper
                   example; cost of statistics, 2 threads vs 1 and the targets
    2 dashboard    parameter change -> result ready (engine side; browser part read from file)
    3 startup      `panel serve app` to the first HTTP 200, cold and warm numba cache
    4 scaling      cost per path-step against N on ring-with-chords graphs
    5 memory       peak RSS of 100 and 100,000 paths, one subprocess per case
    6 reliability  another session's slider while one runs the largest job; stop/close to
                   idle; memory over 100 page cycles and three large scenarios
    7 sweep        engine.sweep on 1 and 2 Dask workers against a plain simulate loop
    8 app          a slider move's app-side cost at N = 6, 100, 400; slider -> repainted
                   plot in headless Chromium beside a trivial Panel round trip; drag rate
    9 large_network  the large-network scheme (tamed) against Euler at dt/8 on the same
                   paths at N = 1,000 and 10,000: relative errors, and its cost beside Euler's
   10 firstpage    a fresh clone's cold `make run` to HTTP 200, first page and every preset's
                   first result, the worst event-loop stall of a scripted session, 2nd start
   11 class        30 simulated students and a lecturer (in-process pages): slider -> result
                   against a page alone, RSS, the result cache's hit rate; a flood of links
   12 replay       the agents' replay in headless Chromium: each speed's length by the page's
                   clock, frames per second, websocket frames sent while it plays

Results of every section are kept in ``benchmarks/results.json`` (generated, not tracked);
RESULTS.md is rendered from all sections stored there, so ``--only`` refreshes one section
without losing the others measured on the same machine. In a fresh clone run the whole suite
first: RESULTS.md then shows only what this machine measured.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from . import c_loop, report, sections, simd_loop
from .app_bench import app_benchmark
from .app_bench import format_report as app_report
from .class_sim import class_benchmark
from .class_sim import format_report as class_report
from .firstpage import firstpage, firstpage_report
from .large_network import format_report as large_network_report
from .large_network import large_network_benchmark
from .machine import load_average, machine_info
from .memory import memory
from .reliability import reliability
from .replay_bench import format_report as replay_report
from .replay_bench import replay_benchmark
from .startup import startup
from .sweep_bench import format_report as sweep_report
from .sweep_bench import sweep_benchmark

HERE = Path(__file__).resolve().parent
SECTIONS = ("throughput", "dashboard", "startup", "scaling", "memory", "reliability",
            "sweep", "app", "large_network", "firstpage", "class", "replay")


def _section_name(value: str) -> str:
    v = value.strip().lower()
    if v.isdigit() and 1 <= int(v) <= len(SECTIONS):
        return SECTIONS[int(v) - 1]
    matches = [s for s in SECTIONS if s.startswith(v)]
    if len(matches) != 1:
        raise argparse.ArgumentTypeError(
            f"unknown section {value!r}: choose from {', '.join(SECTIONS)} "
            f"(or 1-{len(SECTIONS)})")
    return matches[0]


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help="small sizes for a smoke run (< 1 min); RESULTS.md says so")
    p.add_argument("--only", action="append", type=_section_name, metavar="SECTION",
                   help="run only this section (name or number; repeatable)")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats per case (>= 3)")
    p.add_argument("--memory-steps", type=int, default=None,
                   help="steps of the memory cases (default 10,000; --quick: 20)")
    p.add_argument("--out", type=Path, default=HERE / "out",
                   help="directory of scaling.html and other artefacts (default benchmarks/out)")
    p.add_argument("--results", type=Path, default=HERE / "RESULTS.md",
                   help="Markdown summary to write (default benchmarks/RESULTS.md)")
    return p.parse_args(argv)


def _log(msg: str) -> None:
    print(msg, flush=True)


def _load(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    cfg = sections.Config.quick_config() if args.quick else sections.Config()
    cfg = sections.Config(**{**cfg.__dict__, "repeats": max(3, args.repeats)})
    if args.memory_steps:
        cfg = sections.Config(**{**cfg.__dict__, "memory_steps": args.memory_steps})
    todo = list(dict.fromkeys(args.only)) if args.only else list(SECTIONS)
    command = "python -m benchmarks" + (" " + shlex.join(argv if argv is not None
                                                          else sys.argv[1:])
                                        if (argv if argv is not None else sys.argv[1:]) else "")
    t_start = time.perf_counter()
    machine = machine_info()
    _log(f"benchmarks: {machine['cpu_model']}, {machine['cores']} cores, load "
         f"{machine['load_average_start']}; sections: {', '.join(todo)}"
         f"{' (quick)' if args.quick else ''}")
    try:
        binary = c_loop.build()
        _log(f"C loop: {c_loop.compile_command()} -> {binary}")
        binary = simd_loop.build()
        _log(f"SIMD C loop: {simd_loop.compile_command()} -> {binary}")
    except c_loop.CBuildError as exc:
        _log(f"C loop could not be built: {exc}")
        return 2
    ok, msg = sections.engine_status()
    _log(f"engine: {msg}")

    args.out.mkdir(parents=True, exist_ok=True)
    # next to RESULTS.md, generated and not tracked: `--only` on this machine keeps the other
    # sections of earlier runs (a fresh clone's RESULTS.md is the last full run's summary)
    store_path = args.results.with_name("results.json")
    store = _load(store_path)
    store.setdefault("sections", {})
    run_info = {"date": machine["date"], "command": command, "quick": args.quick,
                "git_commit": machine["git_commit"],
                "engine_uncommitted": machine["engine_uncommitted"]}
    results: dict[str, Any] = {}
    for name in todo:
        t0 = time.perf_counter()
        if name == "throughput":
            res = sections.throughput(cfg, _log)
            _log("\n" + report.checks_table(res["checks"], False) + "\n")
            _log(report.throughput_table(res, False) + "\n")
            if res.get("targets"):
                _log(report.targets_table(res, False) + "\n")
        elif name == "dashboard":
            res = sections.dashboard(cfg, _log, args.out)
            if not res.get("skipped"):
                _log("\n" + report.dashboard_table(res, False) + "\n")
            _log(report.browser_block(res.get("browser")) + "\n")
        elif name == "startup":
            res = startup(cfg.startup_repeats, cfg.startup_cold, _log)
            if res.get("rows"):
                _log("\n" + report.startup_table(res, False) + "\n")
        elif name == "scaling":
            res = sections.scaling(cfg, _log)
            if res.get("rows"):
                _log("\n" + report.scaling_table(res, False))
                e, ec = res.get("exponent"), res.get("exponent_cpu")
                _log(f"fitted exponent (N = 100 ... 10,000): wall "
                     f"{'-' if e is None else f'{e:.2f}'}, CPU "
                     f"{'-' if ec is None else f'{ec:.2f}'}\n")
                html = sections.scaling_plot(res, args.out / "scaling.html")
                if html:
                    _log(f"plot: {html}")
        elif name == "reliability":
            res = reliability(args.quick, _log)
            _log("\n" + report.reliability_table(res, False) + "\n")
        elif name == "sweep":
            res = sweep_benchmark(args.quick)
            _log("\n" + sweep_report(res) + "\n")
        elif name == "app":
            res = app_benchmark(args.quick, _log)
            _log("\n" + app_report(res) + "\n")
        elif name == "large_network":
            res = large_network_benchmark(args.quick, _log)
            _log("\n" + large_network_report(res) + "\n")
        elif name == "firstpage":
            res = firstpage(args.quick, _log)
            _log("\n" + firstpage_report(res) + "\n")
        elif name == "class":
            res = class_benchmark(args.quick, _log)
            _log("\n" + class_report(res) + "\n")
        elif name == "replay":
            res = replay_benchmark(args.quick, _log)
            _log("\n" + replay_report(res) + "\n")
        else:
            ok, msg = sections.engine_status()
            res = (memory(cfg.memory_paths, cfg.memory_steps, args.quick or
                          cfg.memory_steps != 10_000, _log)
                   if ok else {"skipped": msg, "rows": []})
            if res.get("rows"):
                _log("\n" + report.memory_table(res, False) + "\n")
        if res.get("skipped"):
            _log(f"({name} skipped: {res['skipped']})")
        res["run"] = {**run_info, "seconds": time.perf_counter() - t0,
                      "load_average_end": load_average()}
        results[name] = res
        store["sections"][name] = res

    machine["load_average_end"] = load_average()
    store["machine"] = machine
    store_path.write_text(json.dumps(store, indent=1, default=float))
    args.results.write_text(report.results_markdown(store))
    _log(f"wrote {args.results} and {store_path} ({time.perf_counter() - t_start:.0f} s)")
    failed = [c["name"] for c in results.get("throughput", {}).get("checks", [])
              if not c["passed"]]
    if failed:
        _log("CROSS-CHECK FAILED: " + "; ".join(failed))
        return 1
    return 0
