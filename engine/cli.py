"""Command line: ``python -m engine run|check|reproduce|warm``.

* ``run scenario.json --out result.npz [--csv result.csv]`` simulates a scenario file
  (progress bar on a terminal).
* ``check scenario.json`` prints which theorem of the paper applies.
* ``reproduce --out DIR`` runs the paper's Section 5 experiments and writes the figures
  (standalone Bokeh HTML) and ``summary.json``.
* ``warm`` compiles and caches the numba kernels (``make run`` calls it).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .errors import EngineError
from .scenario import Scenario


def _progress_bar(stream=sys.stderr):
    if not stream.isatty():
        return None
    start = time.perf_counter()

    def show(done: int, total: int) -> None:
        width = 30
        filled = int(width * done / total)
        rate = done / max(time.perf_counter() - start, 1e-9)
        stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} paths "
                     f"({rate:.0f} paths/s)")
        if done == total:
            stream.write("\n")
        stream.flush()

    return show


def _load(path: str) -> Scenario:
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise SystemExit(f"error: cannot read scenario file {path!r}: {exc.strerror}") from exc
    return Scenario.from_json(text)


def cmd_run(args: argparse.Namespace) -> int:
    from .simulate import simulate

    scenario = _load(args.scenario)
    result = simulate(scenario, progress=_progress_bar())
    out = result.to_npz(args.out)
    print(result.summary())
    print(f"wrote {out}")
    if args.csv:
        result.to_csv(args.csv)
        print(f"wrote {args.csv}")
    if result.n_diverged:
        print(f"warning: {result.n_diverged} path(s) diverged (first at t = "
              f"{result.first_divergence_time:.4g}); they are excluded from the statistics",
              file=sys.stderr)
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    from .theory import check_theorems

    report = check_theorems(_load(args.scenario))
    print(report.graph_summary)
    print(report.summary())
    for theorem in report.theorems:
        mark = "applies" if theorem.applies else "does not apply"
        print(f"\n{theorem.title} [{theorem.paper_label}]: {mark}")
        for c in theorem.conditions:
            print(f"  {'✓' if c.passed else '✗'} {c.name}: {c.value} (needs {c.requirement})")
    for note in report.notes:
        print(f"note: {note}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from .reproduce import run_experiments, summarize

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    experiments = run_experiments(n_paths=args.paths, seed=args.seed, T=args.T,
                                  progress=lambda msg: print(f"running: {msg}", flush=True))
    summary = summarize(experiments)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    try:
        from app.report import write_figures
    except ImportError as exc:  # pragma: no cover - bokeh is a dependency
        print(f"figures skipped: {exc}", file=sys.stderr)
        written = []
    else:
        written = write_figures(experiments, out)
    print(f"P = {summary['P']}  (relative SARE residual {summary['sare_residual']:.2e})")
    print(f"printed P = {summary['printed']['P']}  (relative SARE residual "
          f"{summary['printed']['sare_residual']:.2e})")
    for path in [out / "summary.json", *written]:
        print(f"wrote {path}")
    print(f"done in {time.perf_counter() - start:.1f} s")
    return 0


def cmd_warm(args: argparse.Namespace) -> int:
    from .schemes import SCHEMES
    from .simulate import simulate

    start = time.perf_counter()
    base = Scenario(n_paths=2, T=0.01, dt=1e-3)
    for scheme in SCHEMES:
        simulate(base.replace(scheme=scheme))
    print(f"numba kernels compiled and cached in {time.perf_counter() - start:.1f} s")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m engine", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="simulate a scenario JSON file")
    run.add_argument("scenario", help="scenario JSON (as written by Scenario.to_json)")
    run.add_argument("--out", required=True, help="output .npz file")
    run.add_argument("--csv", help="also write the ensemble statistics as CSV")
    run.set_defaults(func=cmd_run)
    check = sub.add_parser("check", help="which theorem of the paper applies")
    check.add_argument("scenario")
    check.set_defaults(func=cmd_check)
    rep = sub.add_parser("reproduce", help="run the paper's Section 5 experiments")
    rep.add_argument("--out", required=True, help="output directory")
    rep.add_argument("--paths", type=int, default=100, help="Monte Carlo paths (default 100)")
    rep.add_argument("--seed", type=int, default=0)
    rep.add_argument("--T", type=float, default=10.0, help="horizon (default 10)")
    rep.set_defaults(func=cmd_reproduce)
    warm = sub.add_parser("warm", help="compile and cache the numba kernels")
    warm.set_defaults(func=cmd_warm)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except EngineError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
