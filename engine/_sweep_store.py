"""The sweep's Dataset and its zarr store: one self-describing layout for both.

:func:`dataset` builds the :class:`xarray.Dataset` that :func:`engine.sweep` returns, and the
store is that same Dataset written by xarray (zarr format 2, consolidated metadata), so that
``xarray.open_zarr(store)`` gives it back with its coordinates, units and attributes. Cells are
then written into it as they finish (:class:`Store`), the ``done`` flag of a chunk after the
metrics of that chunk.

In memory a sweep keeps a *table* (:func:`empty_table`): shape (*grid, 1 + metrics), column 0
``done`` (1.0 or 0.0), then one float column per metric, ``theorem`` as a bitmask over
:data:`THEOREM_KEYS`. The bitmask never leaves this module: the Dataset and the store hold one
boolean variable per theorem, ``applies_<key>``.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import ScenarioError

if TYPE_CHECKING:  # pragma: no cover
    from ._sweep import SweepSpec

#: Store format written in the zarr group's attributes (bumped when the layout changes).
STORE_FORMAT = "engine.sweep/2"
#: Theorem keys of :func:`engine.check_theorems`, in the order of the in-memory bitmask.
THEOREM_KEYS = ("theorem_1", "theorem_4_1", "remark", "theorem_3_1", "theorem_3_2")
#: The paper's result behind each key (engine.theory's titles, in ASCII for NetCDF-3).
THEOREM_TITLES = {
    "theorem_1": "Theorem 1: directed graphs, mu > 1",
    "theorem_4_1": "Theorem 4.1: directed graphs, mu = 1",
    "remark": "Remark: Sigma_i = k1 (k2 + sigma_i)^mu on directed graphs",
    "theorem_3_1": "Theorem 3.1: undirected graphs, Sigma_i = 1, gamma = 0",
    "theorem_3_2": "Theorem 3.2: undirected graphs, gamma window, explicit rates",
}
#: Cells per zarr chunk at most (a chunk is rewritten whenever one of its cells finishes).
CHUNK_CELLS = 256
#: Coordinates' (long_name, units) for the axes that have units other than "1".
AXIS_ATTRS = {
    "T": ("horizon T", "model time unit"), "dt": ("time step dt", "model time unit"),
    "gamma": ("gamma, weight of the adaptive term", "1"),
    "noise_scale": ("scale of the noise matrices", "1"),
    "n_paths": ("Monte Carlo paths", "1"), "n_agents": ("number of agents N", "1"),
}


def flag_name(key: str) -> str:
    """The Dataset variable of theorem ``key``: ``applies_<key>``."""
    return f"applies_{key}"


def theorem_code(applicable: Sequence[str]) -> int:
    """The bitmask over :data:`THEOREM_KEYS` of the keys ``applicable``."""
    code = 0
    for key in applicable:
        code |= 1 << THEOREM_KEYS.index(key)
    return code


def chunks(shape: tuple[int, ...]) -> tuple[int, ...]:
    """Chunk shape holding at most CHUNK_CELLS cells: whole trailing dimensions, then a slab."""
    out = [1] * len(shape)
    size = 1
    for i in range(len(shape) - 1, -1, -1):
        if size * shape[i] <= CHUNK_CELLS:
            out[i] = shape[i]
            size *= shape[i]
        else:
            out[i] = max(1, CHUNK_CELLS // size)
            break
    return tuple(out)


def spec_differences(stored: dict, wanted: dict) -> list[str]:
    """Keys (``scenario.dt`` for nested ones) where two specs differ."""
    out = []
    for key in sorted(set(stored) | set(wanted)):
        a, b = stored.get(key), wanted.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += [f"{key}.{k}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        elif a != b:
            out.append(key)
    return out


def empty_table(spec: SweepSpec) -> np.ndarray:
    """The grid's table (see the module docstring), nothing computed yet."""
    table = np.full((*spec.shape, 1 + len(spec.metrics)), np.nan)
    table[..., 0] = 0.0
    return table


def _variables(spec: SweepSpec) -> list[tuple[str, int, int | None]]:
    """(variable name, table column, theorem bit or None), in the Dataset's order."""
    out = []
    for column, name in enumerate(spec.metrics, start=1):
        if name == "theorem":
            out += [(flag_name(key), column, bit) for bit, key in enumerate(THEOREM_KEYS)]
        else:
            out.append((name, column, None))
    return out


def _theorem_flags(codes: np.ndarray, done: np.ndarray, bit: int) -> np.ndarray:
    """Bit ``bit`` of a column of bitmasks ``codes`` as booleans, False where not ``done``."""
    codes = np.where(done, np.nan_to_num(codes, nan=0.0), 0.0).astype(np.int64)
    return (codes >> bit & 1).astype(bool)


def dataset(spec: SweepSpec, table: np.ndarray, elapsed: float | None = None):
    """The Dataset of a table: coordinates (the axes, ``seed``) with long names and units, one
    float variable per metric, one boolean ``applies_<key>`` per theorem, ``done``; the spec
    and counts as attributes."""
    import xarray as xr

    from ._sweep import METRICS

    coords: dict[str, Any] = {}
    for axis, values in spec.axes.items():
        long_name, units = AXIS_ATTRS.get(axis, (f"Scenario field {axis}", "1"))
        attrs = {"long_name": long_name}
        if not isinstance(values[0], str):
            attrs["units"] = units
        coords[axis] = (axis, np.asarray(values), attrs)
    coords["seed"] = ("seed", np.asarray(spec.seed_values, dtype=np.int64),
                      {"long_name": "seed of the cell (SeedSequence child of the base seed)"})
    done = table[..., 0] == 1.0
    data_vars: dict[str, Any] = {}
    for name, column, bit in _variables(spec):
        values = table[..., column]
        if bit is None:
            metric = METRICS[spec.metrics[column - 1]]
            data_vars[name] = (spec.dims, values.copy(), {
                "long_name": metric.description, "units": metric.units})
        else:
            key = THEOREM_KEYS[bit]
            data_vars[name] = (spec.dims, _theorem_flags(values, done, bit), {
                "long_name": f"{THEOREM_TITLES[key]}: every condition holds "
                             f"(engine.check_theorems; False where not computed)",
                "theorem": key})
    data_vars["done"] = (spec.dims, done, {"long_name": "cell computed"})
    attrs = {"format": STORE_FORMAT, "spec": json.dumps(spec.to_dict()),
             "graph": spec.graph or "", "tolerance": spec.tolerance, "n_cells": spec.n_cells,
             "n_done": int(done.sum()), "complete": int(done.all())}
    if elapsed is not None:
        attrs["elapsed"] = float(elapsed)
    return xr.Dataset(data_vars, coords=coords, attrs=attrs)


def table_of(spec: SweepSpec, arrays: Mapping[str, np.ndarray]) -> np.ndarray:
    """The in-memory table (C-contiguous) from the grid variables of :func:`dataset`
    (name → array: a Dataset's ``.values`` or a store's arrays)."""
    table = empty_table(spec)
    done = np.asarray(arrays["done"], dtype=bool)
    table[..., 0] = done
    codes: dict[int, np.ndarray] = {}
    for name, column, bit in _variables(spec):
        values = np.asarray(arrays[name])
        if bit is None:
            table[..., column] = values
        else:
            codes[column] = codes.get(column, 0) + (values.astype(np.int64) << bit)
    for column, code in codes.items():
        table[..., column] = np.where(done, code, np.nan)
    return table


def _open_group(path: Path):
    import zarr

    return zarr.open_group(str(path), mode="r", zarr_format=2)


def _checked_spec(path: Path) -> dict:
    """The spec (as JSON data) of the sweep store at ``path``; a :class:`ScenarioError` on
    ``store`` when it is no sweep store or one of another format."""
    try:
        group = _open_group(path)
        fmt = group.attrs.get("format")
        stored = json.loads(group.attrs["spec"]) if fmt == STORE_FORMAT else None
    except Exception as exc:
        raise ScenarioError("store", f"{str(path)!r} is not a sweep store "
                                     f"({type(exc).__name__}: {exc})") from exc
    if fmt != STORE_FORMAT:
        raise ScenarioError("store", f"{str(path)!r} is not a sweep store of format "
                                     f"{STORE_FORMAT!r} (found {fmt!r})")
    return stored


def read_table(path: str | os.PathLike) -> tuple[np.ndarray, tuple[str, ...]] | None:
    """(table, columns) of the store at ``path`` as it is now (``columns``: ``done``, then the
    metrics), or None when there is no store yet; what a live view of a running sweep reads."""
    from ._sweep import SweepSpec

    path = Path(path)
    if not path.exists():
        return None
    group = _open_group(path)
    spec = SweepSpec.from_dict(json.loads(group.attrs["spec"]))
    names = [name for name, _, _ in _variables(spec)] + ["done"]
    return table_of(spec, {name: group[name][...] for name in names}), ("done", *spec.metrics)


def open_store(path: str | os.PathLike):
    """Read a sweep store (complete or partial) as an :class:`xarray.Dataset` (loaded).

    Cells not computed yet hold NaN, False flags and ``done`` False; ``n_done`` and
    ``complete`` are counted from ``done`` (a killed sweep left them unchanged on disk).
    """
    import xarray as xr

    path = Path(path)
    _checked_spec(path)
    with xr.open_zarr(str(path), consolidated=False) as ds:
        ds = ds.load()
    done = ds["done"].values
    ds.attrs.update(n_done=int(done.sum()), complete=int(done.all()))
    return ds


def _write_all(writes: list) -> None:
    """``array[region] = values`` for every triple, concurrently on zarr's event loop (one
    round trip instead of one per array: the variables' chunks are small files); one by one
    where zarr's internals differ."""
    try:
        import asyncio

        from zarr.core.sync import sync

        async def gather():
            await asyncio.gather(*(array._async_array.setitem(region, values)
                                   for array, region, values in writes))

        sync(gather())
    except (ImportError, AttributeError):
        for array, region, values in writes:
            array[region] = values


class Store:
    """The zarr store of a sweep: the Dataset of :func:`dataset`, written by xarray, then
    filled cell by cell.

    Zarr format 2 with consolidated metadata (``.zmetadata``; no zarr-3 extension), every grid
    variable chunked alike (:func:`chunks`). :meth:`write` rewrites whole chunks from the
    in-memory table, every metric's chunk before the ``done`` chunk: zarr's LocalStore writes
    each chunk to a temporary file that it renames, so a kill at any moment leaves every cell
    marked done with all of its numbers, and a cell written but not yet marked is recomputed
    (to the same numbers) on resume. The store itself is built under a temporary name and
    renamed, so it is either absent or complete.
    """

    def __init__(self, path: Path, spec: SweepSpec, table: np.ndarray):
        import zarr

        self.path = path
        self.spec = spec
        self.group = zarr.open_group(str(path), mode="r+", zarr_format=2)
        # opened once: opening an array reads its metadata files
        self.arrays = {name: self.group[name] for name, _, _ in _variables(spec)}
        self.arrays["done"] = self.group["done"]
        self.table = table
        self.chunks = chunks(spec.shape)

    @classmethod
    def open(cls, path: str | os.PathLike, spec: SweepSpec) -> Store | None:
        """Reopen the store at ``path`` if it holds the same spec; None if there is none."""
        path = Path(path)
        if not path.exists():
            return None
        wanted = json.loads(json.dumps(spec.to_dict()))
        stored = _checked_spec(path)
        if stored != wanted:
            diff = ", ".join(spec_differences(stored, wanted)) or "?"
            raise ScenarioError("store", f"{str(path)!r} holds a sweep with a different "
                                         f"spec (differs in: {diff}); resume it with the "
                                         f"same spec or choose another store")
        return cls(path, spec, read_table(path)[0])

    @classmethod
    def create(cls, path: str | os.PathLike, spec: SweepSpec) -> Store:
        """Create an empty store at ``path`` (which must not exist)."""
        path = Path(path)
        table = empty_table(spec)
        ds = dataset(spec, table)
        grid = chunks(spec.shape)
        encoding = {name: {"chunks": grid} for name in ds.data_vars}
        tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.partial")
        try:
            ds.to_zarr(str(tmp), mode="w", consolidated=True, zarr_format=2,
                       encoding=encoding)
            path.parent.mkdir(parents=True, exist_ok=True)
            os.rename(tmp, path)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return cls(path, spec, table)

    def write(self, indices: Sequence[int]) -> None:
        """Write the chunks holding the flat cell ``indices`` (each chunk whole, from memory):
        every variable's, then ``done``'s."""
        shape = self.table.shape[:-1]
        blocks = sorted({tuple(i // c for i, c in zip(np.unravel_index(k, shape), self.chunks,
                                                       strict=True)) for k in indices})
        regions = [tuple(slice(b * c, (b + 1) * c) for b, c in zip(block, self.chunks,
                                                                    strict=True))
                   for block in blocks]
        writes, marks = [], []
        for region in regions:  # only these chunks' rows of the table are read
            rows = self.table[region]
            done = rows[..., 0] == 1.0
            for name, column, bit in _variables(self.spec):
                values = rows[..., column]
                if bit is not None:
                    values = _theorem_flags(values, done, bit)
                writes.append((self.arrays[name], region, values))
            marks.append((self.arrays["done"], region, done))
        _write_all(writes)
        _write_all(marks)

    def finish(self, ds) -> None:
        """Record the returned Dataset's counts (and elapsed time) in the store's attributes
        and consolidated metadata, so that ``xarray.open_zarr`` gives that Dataset."""
        import zarr

        self.group.attrs.update({k: ds.attrs[k] for k in ("n_done", "complete", "elapsed")
                                 if k in ds.attrs})
        zarr.consolidate_metadata(str(self.path), zarr_format=2)
