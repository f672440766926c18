"""``python -m engine sweep spec.json --out DIR [--scheduler ADDR] [--resume]``.

The spec file is a JSON object ``{"scenario": {...Scenario.to_dict()...}, "axes": {...},
"seeds": k, "metrics": [...], "graph": name, "tolerance": x}`` (only ``axes`` is required; see
docs/SWEEPS.md). DIR receives the zarr store ``sweep.zarr`` (written as cells finish, so
``--resume`` continues an interrupted sweep), then ``sweep.nc`` (NetCDF-3 through scipy) and
``sweep.csv``. :func:`add_parser` registers the subcommand on ``engine.cli``'s parser;
:func:`main` runs it alone (``python -m engine._sweep_cli spec.json --out DIR``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .errors import EngineError, ScenarioError

STORE_NAME = "sweep.zarr"
NETCDF_NAME = "sweep.nc"
CSV_NAME = "sweep.csv"


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``sweep`` subcommand (and :func:`cmd_sweep`) on an argparse subparsers
    object."""
    parser = subparsers.add_parser(
        "sweep", help="run a parameter sweep on Dask distributed",
        description="Run a grid of scenarios (spec JSON) on Dask distributed; results go to "
                    "DIR/sweep.zarr as cells finish, then DIR/sweep.nc and DIR/sweep.csv.")
    parser.add_argument("spec", help='sweep spec JSON: {"scenario": {...}, "axes": {...}, '
                                     '"seeds": k, "metrics": [...], "graph": name}')
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--scheduler", help="address of a running Dask scheduler "
                                            "(tcp://host:8786); default DASK_SCHEDULER_ADDRESS,"
                                            " else a local cluster of one worker per core")
    parser.add_argument("--resume", action="store_true",
                        help="continue the sweep stored in DIR (same spec) without "
                             "recomputing its finished cells")
    parser.set_defaults(func=cmd_sweep)
    return parser


def _progress(stream):
    """A progress(done, total) callback: a bar on a terminal, else a line per ~10 %."""
    start = time.perf_counter()
    state = {"first": None, "decile": -1}

    def show(done: int, total: int) -> None:
        if state["first"] is None:
            state["first"] = done
            state["decile"] = int(10 * done / total)  # lines start at the next 10 % mark
            if done:
                stream.write(f"sweep: {done} of {total} cells already in the store\n")
        elapsed = time.perf_counter() - start
        computed = done - state["first"]
        rate = computed / max(elapsed, 1e-9)
        if stream.isatty():
            width = 30
            filled = int(width * done / total)
            stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} cells "
                         f"({rate:.1f} cells/s)")
            if done == total:
                stream.write("\n")
        else:
            decile = int(10 * done / total)
            if decile > state["decile"] and (computed or done == total):
                state["decile"] = decile
                stream.write(f"sweep: {100 * done // total}% ({done}/{total} cells, "
                             f"{elapsed:.1f} s)\n")
        stream.flush()

    show.state = state
    return show


def _load_spec(path: str):
    from ._sweep import SweepSpec

    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ScenarioError("spec", f"cannot read {path!r}: {exc.strerror}") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScenarioError("spec", f"{path!r} is not valid JSON: {exc}") from exc
    return SweepSpec.from_dict(data)


def _summary(ds, computed: int, elapsed: float) -> list[str]:
    import numpy as np

    from ._sweep import DEFAULT_METRIC

    dims = " × ".join(f"{d} ({n})" for d, n in ds.sizes.items())
    n_cells = int(ds.attrs["n_cells"])
    lines = [f"sweep: {dims} = {n_cells} cells; {computed} computed, "
             f"{int(ds.attrs['n_done']) - computed} from the store, in {elapsed:.1f} s"]
    lines.append(f"  {'metric':<20}{'min':>12}{'median':>12}{'max':>12}")
    flags = [name for name in ds.data_vars if name.startswith("applies_")]
    for name, var in ds.data_vars.items():
        if name == "done" or name in flags:
            continue
        values = np.asarray(var.values, dtype=float)
        finite = values[np.isfinite(values)]
        if finite.size:
            lo, mid, hi = np.min(finite), np.median(finite), np.max(finite)
            lines.append(f"  {name:<20}{lo:>12.4g}{mid:>12.4g}{hi:>12.4g}")
        else:
            lines.append(f"  {name:<20}{'(no finite value)':>36}")
    if flags:
        done = ds["done"].values
        lines.append("  theorems (cells where every condition holds): " + ", ".join(
            f"{ds[f].attrs.get('theorem', f)} {int(ds[f].values[done].sum())}" for f in flags))
    for axis in list(ds.sizes)[:-1]:
        other = [d for d in ds.sizes if d != axis]
        for name in (DEFAULT_METRIC, "consensus_fraction", "rate"):
            if name in ds:
                # the median: the fall spans decades, a mean would be its largest cell
                values = ds[name].where(ds["done"]).median(other).values
                cells = ", ".join(f"{v}: {m:.3g}" for v, m in
                                  zip(ds[axis].values.tolist(), values, strict=True))
                lines.append(f"  median {name} by {axis}: {cells}")
                break
    return lines


def _export(ds, out: Path) -> list[Path]:
    written = []
    nc = out / NETCDF_NAME
    try:
        ds.to_netcdf(nc, engine="scipy")  # NetCDF-3 through scipy: no extra dependency
        written.append(nc)
    except (ImportError, ValueError, TypeError) as exc:
        print(f"warning: {NETCDF_NAME} not written ({exc})", file=sys.stderr)
    csv = out / CSV_NAME
    ds.to_dataframe().reset_index().to_csv(csv, index=False)
    written.append(csv)
    return written


def cmd_sweep(args: argparse.Namespace) -> int:
    """Run the sweep of ``args.spec`` into ``args.out`` (see the module docstring)."""
    from ._sweep import _message, run_sweep

    spec = _load_spec(args.spec)
    out = Path(args.out)
    store = out / STORE_NAME
    if store.exists() and not args.resume:
        raise ScenarioError("--out", f"{str(out)!r} already holds a sweep store; pass --resume "
                                     f"to continue it, or choose another directory")
    if args.resume and not store.exists():
        raise ScenarioError("--resume", f"{str(out)!r} holds no sweep store to resume")
    out.mkdir(parents=True, exist_ok=True)
    progress = _progress(sys.stderr)
    start = time.perf_counter()
    try:
        ds = run_sweep(spec, client=args.scheduler, store=store, progress=progress)
    except ScenarioError as exc:
        if exc.field != "client":
            raise
        raise ScenarioError("--scheduler", _message(exc)) from exc
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished cells are in {store}; run again with --resume",
              file=sys.stderr)
        return 130
    elapsed = time.perf_counter() - start
    written = _export(ds, out)
    computed = int(ds.attrs["n_done"]) - (progress.state["first"] or 0)
    for line in _summary(ds, computed, elapsed):
        print(line)
    print("wrote " + ", ".join(str(p) for p in [store, *written]))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """A parser with the ``sweep`` subcommand alone (engine.cli adds it beside its own)."""
    parser = argparse.ArgumentParser(prog="python -m engine")
    add_parser(parser.add_subparsers(dest="command", required=True))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``sweep`` with ``argv`` (the arguments after the word ``sweep``)."""
    args = build_parser().parse_args(["sweep", *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.func(args)
    except EngineError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
