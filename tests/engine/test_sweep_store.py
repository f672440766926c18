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
from engine import _sweep
from engine._sweep import sweep

BASE = engine.Scenario(T=0.3, n_paths=6, scheme="euler")
THEOREMS = ("theorem_1", "theorem_4_1", "remark", "theorem_3_1", "theorem_3_2")


@pytest.fixture(scope="module")
def client():
    from distributed import Client

    with _sweep.local_cluster(2) as cluster, Client(cluster) as dask_client:
        yield dask_client


def seeds_of(base_seed: int, k: int) -> list[int]:
    children = np.random.SeedSequence(base_seed).spawn(k)
    return [int(c.generate_state(1, dtype=np.uint32)[0]) >> 1 for c in children]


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


def test_store_is_self_describing(stored):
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


def test_theorem_flags_are_check_theorems_of_each_cell(stored):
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


def test_fall_is_the_explorers_ratio(stored):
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
