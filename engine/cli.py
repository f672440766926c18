"""Command line: ``python -m engine run|check|reproduce|warm``.

* ``run scenario.json --out result.npz [--csv result.csv]`` simulates a scenario file
  (progress bar on a terminal), writes exactly the files named (the CSV with its metadata
  beside it, ``result.csv-metadata.json``), and prints the summary (with the intervals) and
  every trust warning (``warning: ...`` on stderr).
* ``check scenario.json`` prints which theorem of the paper applies, and the analytic
  heavy-tail warnings (docs/TRUST.md), which need no simulation.
* ``reproduce --out DIR`` runs the paper's Section 5 experiments and writes their results
  (``.npz``), an index and ``summary.json``; ``python -m app.report DIR`` draws the figures.
* ``warm`` compiles and caches the numba kernels (``make run`` calls it).

Every bad argument or file ends in one line ``error: ...`` on stderr and exit status 2; output
paths are checked before any simulation starts.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from ._export import sidecar_path
from ._sweep_cli import add_parser as add_sweep_parser
from .errors import EngineError, ScenarioError
from .scenario import MAX_JSON_CHARS, Scenario

EXIT_USAGE = 2


class CliError(EngineError):
    """A command-line argument, input file or output path is unusable; the message names it."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (argparse prints the usage block and exits itself)."""

    def error(self, message: str):
        raise CliError(f"{self.prog}: {message} (see {self.prog} --help)")


def _one_line(text: str, limit: int = 600) -> str:
    """Whitespace collapsed, cut to ``limit`` characters (a message may quote the input)."""
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 1] + "…"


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


# --------------------------------------------------------------------------------------------
# Inputs and outputs
# --------------------------------------------------------------------------------------------


def _load(path: str) -> Scenario:
    """Read and validate a scenario file; every failure is a :class:`CliError` naming it."""
    try:
        with open(path, "rb") as file:
            raw = file.read(MAX_JSON_CHARS + 1)  # bounded: the path may be /dev/zero
    except OSError as exc:
        raise CliError(f"{path}: cannot read the scenario file: {exc.strerror or exc}") from exc
    if len(raw) > MAX_JSON_CHARS:
        raise CliError(f"{path}: is larger than {MAX_JSON_CHARS:,} bytes, the limit for a "
                       f"scenario file")
    try:
        text = raw.decode("utf-8-sig")  # -sig: a byte-order mark from a Windows editor is fine
    except UnicodeDecodeError as exc:
        raise CliError(f"{path}: is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset "
                       f"{exc.start}); a scenario file is JSON as written by "
                       f"Scenario.to_json") from exc
    try:
        return Scenario.from_json(text)
    except ScenarioError as exc:
        raise CliError(f"{path}: {exc}") from exc
    except (ValueError, TypeError, OverflowError, RecursionError, MemoryError) as exc:
        # a gap in Scenario's own validation must still end in one line, not a traceback
        raise CliError(f"{path}: is not a valid scenario ({type(exc).__name__}: "
                       f"{_one_line(str(exc), 200)})") from exc


def _probe_directory(directory: Path) -> None:
    """Raise OSError unless a file can be created in ``directory`` (as root, permission bits
    do not tell: create one and remove it)."""
    fd, probe = tempfile.mkstemp(dir=directory, prefix=".write-test-")
    os.close(fd)
    os.unlink(probe)


def _writable_file(path: str, option: str) -> Path:
    """``path`` as a Path after checking it can be written, before any work is done."""
    target = Path(path)
    if target.is_dir():
        raise CliError(f"{option} {path}: is a directory; give a file name")
    parent = target.parent
    if not parent.exists():
        raise CliError(f"{option} {path}: the directory {parent} does not exist")
    if not parent.is_dir():
        raise CliError(f"{option} {path}: {parent} is not a directory")
    try:
        if target.exists():
            open(target, "ab").close()  # append mode: checks write access, keeps the content
        else:
            _probe_directory(parent)
    except OSError as exc:
        raise CliError(f"{option} {path}: cannot be written ({exc.strerror or exc})") from exc
    return target


def _writable_directory(path: str, option: str) -> Path:
    """Create ``path`` if needed and check that files can be written in it."""
    target = Path(path)
    if target.exists() and not target.is_dir():
        raise CliError(f"{option} {path}: exists and is not a directory")
    try:
        target.mkdir(parents=True, exist_ok=True)
        _probe_directory(target)
    except OSError as exc:
        raise CliError(f"{option} {path}: cannot write in this directory "
                       f"({exc.strerror or exc})") from exc
    return target


def _writing(path: Path, write):
    """Call ``write()``; a late OSError (disk full, removed directory) becomes a CliError."""
    try:
        return write()
    except OSError as exc:
        raise CliError(f"{path}: cannot be written ({exc.strerror or exc})") from exc


# --------------------------------------------------------------------------------------------
# Commands
# --------------------------------------------------------------------------------------------


def cmd_run(args: argparse.Namespace) -> int:
    from ._simulate import simulate

    scenario = _load(args.scenario)
    out = _writable_file(args.out, "--out")
    csv = _writable_file(args.csv, "--csv") if args.csv else None
    if csv is not None and csv.resolve() == out.resolve():
        raise CliError(f"--out and --csv name the same file {args.out}")
    if csv is not None:
        _writable_file(str(sidecar_path(csv)), "--csv (its metadata file)")
    result = simulate(scenario, progress=_progress_bar())
    written = _writing(out, lambda: result.to_npz(out))
    print(result.summary())
    print(f"wrote {written}")
    if csv is not None:
        _writing(csv, lambda: result.to_csv(csv))
        print(f"wrote {csv}")
        print(f"wrote {sidecar_path(csv)}")
    if result.n_diverged:
        print(f"warning: {result.n_diverged} path(s) diverged (first at t = "
              f"{result.first_divergence_time:.4g}); they are excluded from the statistics",
              file=sys.stderr)
    for warning in result.trust_warnings():
        print(f"warning: {warning}", file=sys.stderr)
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    from ._tails import analyze_tails
    from .errors import SareError
    from .theory import check_theorems

    scenario = _load(args.scenario)
    report = check_theorems(scenario)
    print(report.graph_summary)
    print(report.summary())
    for theorem in report.theorems:
        mark = "applies" if theorem.applies else "does not apply"
        print(f"\n{theorem.title} [{theorem.paper_label}]: {mark}")
        for c in theorem.conditions:
            print(f"  {'✓' if c.passed else '✗'} {c.name}: {c.value} (needs {c.requirement})")
    for note in report.notes:
        print(f"note: {note}")
    try:
        tails = analyze_tails(scenario)
    except SareError:  # no gains: the theorem report above already says why
        return 0
    for warning in tails.warnings:
        print(f"warning: {warning}")
    for note in tails.notes:
        print(f"note: {note}")
    return 0


def _described(summary: dict):
    """(name, description) of every experiment in a reproduce summary."""
    yield "directed", summary["directed"]
    yield "undirected", summary["undirected"]
    for gamma, described in summary["gamma_comparison"].items():
        yield f"γ comparison γ = {gamma}", described


_REPRODUCE_OPTIONS = {"n_paths": "--paths", "seed": "--seed", "T": "--T"}


def cmd_reproduce(args: argparse.Namespace) -> int:
    from .reproduce import experiment_scenarios, run_experiments, save_experiments, summarize

    try:  # the options' ranges are the Scenario's: refuse them before any simulation
        experiment_scenarios(n_paths=args.paths, seed=args.seed, T=args.T)
    except ScenarioError as exc:
        option = _REPRODUCE_OPTIONS.get(exc.field, f"`{exc.field}`")
        raise CliError(f"{option}: {exc}") from exc
    out = _writable_directory(args.out, "--out")
    start = time.perf_counter()
    experiments = run_experiments(n_paths=args.paths, seed=args.seed, T=args.T,
                                  progress=lambda msg: print(f"running: {msg}", flush=True))
    summary = summarize(experiments)
    summary_path = out / "summary.json"
    written = _writing(out, lambda: save_experiments(experiments, out))
    _writing(summary_path, lambda: summary_path.write_text(json.dumps(summary, indent=2)))
    print(f"P = {summary['P']}  (relative SARE residual {summary['sare_residual']:.2e})")
    print(f"printed P = {summary['printed']['P']}  (relative SARE residual "
          f"{summary['printed']['sare_residual']:.2e})")
    for name, described in _described(summary):
        for warning in described["trust"]["warnings"]:
            print(f"warning: {name}: {warning}", file=sys.stderr)
    for path in [*written, summary_path]:
        print(f"wrote {path}")
    print(f"done in {time.perf_counter() - start:.1f} s; figures: python -m app.report {out}")
    return 0


def cmd_warm(args: argparse.Namespace) -> int:
    from . import _numba_cache
    from ._warm import warm

    report = warm()
    where = {"default": "", "temporary": " (cached only until this process exits)",
             "disabled": " (not cached)"}.get(_numba_cache.cache_status(), "")
    print(f"numba kernels: {report.describe()}{where}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m engine", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="simulate a scenario JSON file")
    run.add_argument("scenario", help="scenario JSON (as written by Scenario.to_json)")
    run.add_argument("--out", required=True, help="output .npz file (written under this name)")
    run.add_argument("--csv", help="also write the ensemble statistics as CSV (and its "
                                   "metadata as CSV-metadata.json beside it)")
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
    add_sweep_parser(sub)  # dask is imported only when a sweep runs
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns the exit status (2 with one ``error:`` line on bad input)."""
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except EngineError as exc:
        print(f"error: {_one_line(str(exc))}", file=sys.stderr)
        return EXIT_USAGE
