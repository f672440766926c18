"""The sweep store opens in xarray as the Dataset ``engine.sweep`` returns (coordinates, units,
consolidated metadata, theorems as named boolean flags), and a sweep's Dask cluster listens on
the loopback interface only (issues 18 item 7 and 21 item 4)."""

from __future__ import annotations

import ipaddress
import json
import warnings

import numpy as np
import psutil
import pytest
import xarray as xr

import engine
from engine import _sweep, _sweep_store
from engine._sweep import sweep

BASE = engine.Scenario(T=0.3, n_paths=6, scheme="euler")
THEOREMS = ("theorem_1", "theorem_4_1", "remark", "theorem_3_1", "theorem_3_2")


@pytest.fixture(scope="module")
def stored(client, tmp_path_factory):
    # protocol × mu: cells where Theorem 1, Theorem 4.1 or none applies
    store = tmp_path_factory.mktemp("sweep") / "grid.zarr"
    axes = {"protocol": ["unified", "none"], "mu": [1.0, 2.0]}
    ds = sweep(BASE, axes, seeds=2, client=client, store=store)
    return store, axes, ds


def test_open_zarr_gives_the_returned_dataset(stored):
    store, _, ds = stored
    assert (store / ".zmetadata").is_file()  # consolidated metadata (zarr format 2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no fallback to unconsolidated, no zarr-3 extension
        with xr.open_zarr(store, consolidated=True) as back:
            back = back.load()
    xr.testing.assert_identical(back, ds)
    xr.testing.assert_identical(_sweep.open_store(store), ds)


def test_store_is_self_describing(stored, seeds_of):
    store, axes, _ = stored
    with xr.open_zarr(store) as ds:
        assert set(ds.coords) == {"protocol", "mu", "seed"}
        assert ds["protocol"].values.tolist() == axes["protocol"]
        assert ds["mu"].values.tolist() == axes["mu"]
        assert ds["seed"].values.tolist() == seeds_of(BASE.seed, 2)
        for name, var in ds.data_vars.items():
            assert var.dims == ("protocol", "mu", "seed"), name
            assert var.attrs.get("long_name"), name
            # numbers or named flags: no bitmask, no code to look up
            assert var.dtype.kind in "fb", (name, var.dtype)
        for name in ("fall", "rate", "ms_ratio", "consensus_fraction", "final_gain"):
            assert "units" in ds[name].attrs, name
        assert ds["rate"].attrs["units"] == "1/model time unit"
        assert "theorem" not in ds and "table" not in ds
        spec = _sweep.SweepSpec.from_dict(json.loads(ds.attrs["spec"]))
        assert spec.scenario == BASE and spec.axes == {k: tuple(v) for k, v in axes.items()}


def test_theorem_flags_are_check_theorems_of_each_cell(stored, seeds_of):
    store, axes, _ = stored
    with xr.open_zarr(store) as ds:
        ds = ds.load()
    seen = set()
    for protocol in axes["protocol"]:
        for mu in axes["mu"]:
            for seed in seeds_of(BASE.seed, 2):
                applicable = engine.check_theorems(
                    BASE.replace(protocol=protocol, mu=mu, seed=seed)).applicable
                seen.update(applicable)
                where = {"protocol": protocol, "mu": mu, "seed": seed}
                for key in THEOREMS:
                    assert bool(ds[f"applies_{key}"].sel(where)) == (key in applicable), (
                        key, where)
    assert {"theorem_1", "theorem_4_1"} <= seen  # the grid holds flags of both values


def test_fall_is_the_explorers_ratio(stored, seeds_of):
    _, _, ds = stored
    cell = BASE.replace(protocol="unified", mu=1.0, seed=seeds_of(BASE.seed, 2)[1])
    r = engine.simulate(cell)
    got = ds["fall"].sel(protocol="unified", mu=1.0, seed=cell.seed).item()
    assert np.isfinite(got) and got == r.ms_disagreement[0] / r.ms_disagreement[-1]
    assert _sweep.DEFAULT_METRIC == "fall"


class StopAfter:
    """Progress callback and cancel flag in one: set once ``cells`` cells are done."""

    def __init__(self, cells: int):
        self.cells, self.flag = cells, False

    def __call__(self, done, total):
        self.flag = self.flag or done >= self.cells

    def is_set(self):
        return self.flag


def test_partial_store_counts_what_is_done(client, tmp_path):
    store = tmp_path / "partial.zarr"
    stop = StopAfter(1)
    spec = _sweep.SweepSpec.build(BASE.replace(T=2.0), {"gamma": [0.0, 0.5, 1.0, 1.5]},
                                  seeds=12)
    ds = _sweep.run_sweep(spec, client=client, store=store, progress=stop, cancel=stop,
                          max_task_cells=1)
    with xr.open_zarr(store) as back:
        back = back.load()
    xr.testing.assert_identical(back, ds)
    done = back["done"].values
    assert 1 <= done.sum() < done.size == back.attrs["n_cells"]
    assert back.attrs["n_done"] == done.sum() and back.attrs["complete"] == 0
    assert np.isnan(back["fall"].values[~done]).all()
    assert np.isfinite(back["fall"].values[done]).all()


def test_cells_held_back_by_the_write_interval_reach_the_store_on_stop(client, tmp_path,
                                                                      monkeypatch):
    # with writes held back, only the first batch is written while cells run: the cells
    # finished after it must still be in the store once a stop ends the sweep
    monkeypatch.setattr(_sweep, "STORE_WRITE_SECONDS", 1e9)
    store = tmp_path / "held.zarr"
    stop = StopAfter(4)
    spec = _sweep.SweepSpec.build(BASE.replace(T=2.0), {"gamma": [0.0, 0.5, 1.0, 1.5]},
                                  seeds=12)
    ds = _sweep.run_sweep(spec, client=client, store=store, progress=stop, cancel=stop,
                          max_task_cells=1)
    assert 4 <= int(ds["done"].sum()) < spec.n_cells
    xr.testing.assert_identical(_sweep.open_store(store), ds)


def listening_sockets() -> list[tuple[int, str, int]]:
    """(pid, address, port) of every listening inet socket of this process and its children."""
    me = psutil.Process()
    out = []
    for proc in [me, *me.children(recursive=True)]:
        try:
            conns = proc.net_connections(kind="inet")
        except psutil.Error:
            continue
        out += [(proc.pid, c.laddr.ip, c.laddr.port) for c in conns
                if c.status == psutil.CONN_LISTEN]
    return out


def test_sweep_cluster_listens_on_loopback_only():
    class Look:
        """Polled by the sweep while its own LocalCluster runs the cells: list the sockets."""

        seen: list = []

        def is_set(self):
            if not self.seen:
                self.seen.extend(listening_sockets())
            return False

    look = Look()
    sweep(BASE, {"gamma": [0.0, 0.5, 1.0, 1.5]}, metrics=["fall"], cancel=look)
    pids = {pid for pid, _, _ in look.seen}
    assert len(pids) >= 2, look.seen  # the scheduler's process and a worker's were looked at
    exposed = [s for s in look.seen if not ipaddress.ip_address(s[1]).is_loopback]
    assert not exposed, exposed


def test_write_stores_the_chunks_of_the_cells_it_is_given(tmp_path, monkeypatch):
    """Store.write puts the table's numbers and theorem bits of the chunks holding the given
    cells into the store, and nothing of the other chunks (chunks of 2 cells here)."""
    monkeypatch.setattr(_sweep_store, "CHUNK_CELLS", 2)
    spec = _sweep.SweepSpec.build(BASE, {"gamma": [0.0, 0.5, 1.0, 1.5]}, seeds=2,
                                  metrics=("fall", "theorem"))
    book = _sweep_store.Store.create(tmp_path / "s.zarr", spec)
    assert book.chunks == (1, 2)  # one gamma value per chunk
    rng = np.random.default_rng(3)
    falls = rng.uniform(1.0, 9.0, size=(4, 2))
    codes = rng.integers(0, 2 ** len(THEOREMS), size=(4, 2))
    book.table[..., 0] = 1.0
    book.table[..., 1] = falls
    book.table[..., 2] = codes
    book.write([2, 7])  # cells (1, 0) and (3, 1): the chunks of gamma 0.5 and 1.5
    written = np.array([False, True, False, True])
    ds = _sweep.open_store(tmp_path / "s.zarr")
    assert np.array_equal(ds["done"].values, np.repeat(written[:, None], 2, axis=1))
    np.testing.assert_array_equal(ds["fall"].values[written], falls[written])
    assert np.isnan(ds["fall"].values[~written]).all()
    for bit, key in enumerate(THEOREMS):
        flags = ds[f"applies_{key}"].values
        assert np.array_equal(flags[written], (codes[written] >> bit) % 2 == 1), key
        assert not flags[~written].any(), key


@pytest.mark.parametrize("attrs", [None, {"format": "engine.sweep/1", "spec": "{}"}],
                         ids=["no-store", "other-format"])
def test_reading_and_resuming_refuse_what_is_no_store_alike(tmp_path, attrs):
    """open_store and Store.open (a resume) give the same error on the field ``store``."""
    import zarr

    path = tmp_path / "x.zarr"
    if attrs is None:
        path.mkdir()
        (path / "notes.txt").write_text("not a store")
    else:
        zarr.open_group(str(path), mode="w", zarr_format=2).attrs.update(attrs)
    spec = _sweep.SweepSpec.build(BASE, {"gamma": [0.0]})
    errors = []
    for read in (_sweep.open_store, lambda p: _sweep_store.Store.open(p, spec)):
        with pytest.raises(engine.ScenarioError) as info:
            read(path)
        errors.append(info.value)
    assert [e.field for e in errors] == ["store", "store"]
    assert errors[0].reason == errors[1].reason
    assert "is not a sweep store" in errors[0].reason
    if attrs is not None:
        assert "'engine.sweep/1'" in errors[0].reason
