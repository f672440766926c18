"""The Sweep tab without a browser: the grid its boxes describe is what engine.sweep runs, a
cell's numbers are engine.simulate's (checked against metrics computed here from the Result),
a click loads that cell, the caps refuse naming the field, Stop cancels, the files parse back.

Sweeps are tiny (a few paths, short horizons) and run on the tab's real process-wide Dask
cluster (two worker processes here), started once for the module.
"""

from __future__ import annotations

import html
import io
import ipaddress
import math
import os
import re
import time

import dask
import numpy as np
import pandas as pd
import psutil
import pytest
import xarray as xr

import engine
from app.components import sweep_tab
from app.components.sweep_tab import SweepTab
from app.render import sweep_plot as sp
from app.server.serving import Limits

BASE = engine.Scenario(protocol="undirected", adjacency=engine.presets.undirected_six(),
                       T=0.5, dt=1e-2, n_paths=4)
HOSTILE = "<img src=x onerror=alert(1)>"


@pytest.fixture(scope="module")
def scheduler():
    from distributed import Client

    address = sweep_tab.dask_address()  # the server's cluster, as a page would start it
    with Client(address, set_as_default=False) as client:
        yield client


def shown(pane) -> str:
    """The text a Markdown pane shows (as_markdown's escapes undone)."""
    return re.sub(r"\\(.)", r"\1", html.unescape(pane.object))


def make_tab(scenario=BASE, **kwargs):
    loaded = []
    tab = SweepTab(scenario, on_load=loaded.append, **kwargs)
    tab.loaded = loaded
    return tab


def configure(tab, **values):
    """Set the boxes: the axes first (choosing an axis puts its range around the scenario)."""
    tab.param.update(**{k: v for k, v in values.items() if k.endswith("_axis")})
    tab.param.update(**{k: v for k, v in values.items() if not k.endswith("_axis")})


def run(tab, timeout=120):
    tab.run()
    assert tab.runner.wait_idle(timeout)
    return tab


@pytest.fixture(scope="module")
def finished(scheduler):
    tab = make_tab()
    configure(tab, x_axis="gamma", x_from="0", x_to="1", x_points=2,
                     y_axis="noise_scale", y_from="0.5", y_to="1.5", y_points=3, seeds=2)
    run(tab)
    assert not tab.message.visible, tab.message.object
    yield tab
    tab.close()


def expected_metrics(result: engine.Result) -> dict[str, float]:
    """The sweep's metrics recomputed from a Result (docs/SWEEPS.md's table)."""
    final = np.asarray(result.final_disagreement)
    peaks = np.asarray(result.max_input_norm)
    return {"fall": result.ms_disagreement[0] / result.ms_disagreement[-1],
            "rate": engine.fit_rate(result).rate,
            "ms_ratio": result.ms_disagreement[-1] / result.ms_disagreement[0],
            "consensus_fraction": np.mean(final < 1e-6),
            "final_gain": np.mean(result.mean_gain[-1]),
            "max_input": np.nanmax(peaks) if np.isfinite(peaks).any() else math.nan,
            "diverged_fraction": result.n_diverged / result.n_paths_done}


def test_workers_are_processes_at_low_priority(scheduler):
    nice = scheduler.run(os.nice, 0)
    assert len(nice) == engine.worker_count()
    assert set(nice.values()) == {os.nice(0) + 10}


def test_limits_read_from_the_environment():
    limits = Limits.from_environment({"CONSENSUS_MAX_SWEEP_WORK": "1e6",
                                      "CONSENSUS_MAX_SWEEP_SESSION_WORK": "5e6",
                                      "CONSENSUS_MAX_SWEEP_CELLS": "12"})
    assert (limits.max_sweep_work, limits.max_sweep_session_work,
            limits.max_sweep_cells) == (1e6, 5e6, 12)
    assert Limits().max_sweep_cells == 2500


def test_default_ranges_hold_the_scenario_and_the_window():
    tab = make_tab(BASE.replace(noise_scale=1.0, mu=2.0))
    hi = engine.check_theorems(BASE).gamma_window[1]
    assert (float(tab.x_from), float(tab.x_to)) == (0.0, pytest.approx(2 * hi, rel=1e-2))
    assert (tab.y_from, tab.y_to) == ("0.5", "1.5")
    tab.x_axis = "mu"
    assert (tab.x_from, tab.x_to) == ("1", "3")
    tab.close()


def test_grid_from_the_boxes_is_what_engine_sweep_runs(monkeypatch, scheduler):
    calls = []
    real = engine.sweep

    def recording(scenario, axes, **kwargs):
        calls.append((scenario, axes, kwargs))
        return real(scenario, axes, **kwargs)

    monkeypatch.setattr(engine, "sweep", recording)
    tab = make_tab()
    configure(tab, x_axis="k1", x_from="1", x_to="2", x_points=3, y_axis="n_paths",
                     y_from="2", y_to="6", y_points=3, seeds=2)
    run(tab)
    (scenario, axes, kwargs), = calls
    assert scenario == BASE
    assert axes == {"k1": [1.0, 1.5, 2.0], "n_paths": [2, 4, 6]}
    assert all(type(v) is int for v in axes["n_paths"])
    assert kwargs["seeds"] == 2 and kwargs["cancel"] is not None
    ds = tab.progress.dataset
    assert dict(ds.sizes) == {"k1": 3, "n_paths": 3, "seed": 2} and ds.attrs["complete"]
    tab.close()


def test_cells_equal_engine_simulate(finished):
    ds = finished.progress.dataset
    assert ds.attrs["complete"] == 1
    assert list(ds["gamma"].values) == [0.0, 1.0]
    assert list(ds["noise_scale"].values) == [0.5, 1.0, 1.5]
    seeds = engine._sweep.derive_seeds(BASE.seed, 2)
    assert list(ds["seed"].values) == list(seeds)
    for i, g in enumerate([0.0, 1.0]):
        for j, s in enumerate([0.5, 1.0, 1.5]):
            for k, seed in enumerate(seeds):
                result = engine.simulate(BASE.replace(gamma=g, noise_scale=s, seed=seed))
                for name, want in expected_metrics(result).items():
                    got = float(ds[name].values[i, j, k])
                    assert got == want or (math.isnan(got) and math.isnan(want)), (name, i, j)


def test_heat_map_holds_the_seed_means(finished):
    ds = finished.progress.dataset
    for metric in ("consensus_fraction", "ms_ratio", "final_gain"):
        finished.metric = metric
        data = finished.cells.data
        want = ds[metric].mean("seed").values.ravel()  # x-major, as the source's rows
        np.testing.assert_allclose(data["value"], want, rtol=1e-12)
        assert data["status"] == ["computed"] * 6
        assert data["where"][1] == "gamma = 0, noise_scale = 1"
    finished.metric = "consensus_fraction"
    # Theorem 3.2's window: a segment at 1/λmax(P) and 3/(2λmax(P)) per noise row
    window = finished.window.data
    lam = engine.protocol_gains(BASE.replace(noise_scale=1.0, protocol="unified")).lambda_max_P
    assert 1 / lam in window["x0"] and 1.5 / lam in window["x0"]


def test_tap_loads_that_cell(finished):
    finished.loaded.clear()
    finished._on_tap(1 * 3 + 2)  # gamma = 1, noise_scale = 1.5
    (scenario,) = finished.loaded
    seed = engine._sweep.derive_seeds(BASE.seed, 1)[0]
    assert scenario == BASE.replace(gamma=1.0, noise_scale=1.5, seed=seed)
    ms = engine.simulate(scenario).ms_disagreement
    assert ms[-1] / ms[0] == finished.progress.dataset["ms_ratio"].values[1, 2, 0]
    assert "gamma = 1, noise_scale = 1.5" in shown(finished.message)


def test_tap_event_maps_data_coordinates_to_the_cell(finished):
    finished.loaded.clear()
    event = type("E", (), {"x": 0.9, "y": 0.6})()  # inside the cell gamma = 1, noise = 0.5
    finished._on_tap_event(event)
    assert (finished.loaded[0].gamma, finished.loaded[0].noise_scale) == (1.0, 0.5)
    finished._on_tap_event(type("E", (), {"x": 5.0, "y": 0.6})())  # outside the map
    assert len(finished.loaded) == 1


def test_export_files_parse_back(finished):
    ds = finished.progress.dataset
    back = xr.open_dataset(io.BytesIO(finished._netcdf().getvalue()), engine="scipy")
    for name in ("fall", "rate", "ms_ratio", "consensus_fraction", "final_gain", "max_input",
                 "diverged_fraction", "delta"):
        np.testing.assert_array_equal(back[name].values, ds[name].values)
    flags = [name for name in ds.data_vars if name.startswith("applies_")]
    assert len(flags) == 5 and all(back[f].dtype == bool for f in flags)
    for flag in flags:
        np.testing.assert_array_equal(back[flag].values, ds[flag].values)
    # γ = 1 lies in Theorem 3.2's window at noise 0.5 (the map draws that window)
    assert back["applies_theorem_3_2"].sel(gamma=1.0, noise_scale=0.5).values.all()
    assert back["done"].values.all() and list(back["seed"].values) == list(ds["seed"].values)
    table = pd.read_csv(io.BytesIO(finished._csv().getvalue()))
    assert len(table) == 12
    row = table[(table.gamma == 1.0) & (table.noise_scale == 1.5)].iloc[1]
    assert row["ms_ratio"] == ds["ms_ratio"].values[1, 2, 1]
    assert row["seed"] == ds["seed"].values[1]
    assert table["applies_theorem_3_2"].dtype == bool


def test_server_cluster_listens_on_loopback_only(finished):
    # the page's cluster lives on after a sweep: none of its ports may face the network
    me = psutil.Process()
    seen = []
    for proc in [me, *me.children(recursive=True)]:
        try:
            seen += [(proc.pid, c.laddr.ip, c.laddr.port)
                     for c in proc.net_connections(kind="inet")
                     if c.status == psutil.CONN_LISTEN]
        except psutil.Error:
            continue
    assert len({pid for pid, _, _ in seen}) > engine.worker_count(), seen
    exposed = [s for s in seen if not ipaddress.ip_address(s[1]).is_loopback]
    assert not exposed, exposed


def test_default_metric_is_the_fall_with_the_explorers_threshold(finished):
    from app.components import summary

    assert make_tab().metric == "fall"
    assert engine._sweep.AGREE_FALL == 1 / summary.AGREE  # "the agents agree" in both
    assert "1e-06" in sp.METRIC_LABELS["consensus_fraction"]  # its tolerance is shown
    finished.metric = "fall"
    ds = finished.progress.dataset
    np.testing.assert_allclose(finished.cells.data["value"],
                               ds["fall"].mean("seed").values.ravel(), rtol=1e-12)
    assert finished.colorbars["log"].visible and not finished.colorbars["linear"].visible
    finished.metric = "consensus_fraction"


def _partial_map(metric: str, value: float):
    """The heat map of a 3 × 1 grid with only its first cell computed, ``metric`` = value."""
    grid = sp.Grid(BASE, "gamma", (0.0, 0.5, 1.0), "k1", (1.0,), 1)
    theory = sp.GridTheory(np.ones((3, 1), bool), np.full((3, 1), np.nan),
                           np.full((3, 1), np.nan), ())
    columns = ["done", "diverged_fraction", "theorem", metric]
    table = np.full((3, 1, 1, 4), np.nan)
    table[..., 0] = 0.0
    table[0, 0, 0] = [1.0, 0.0, 0.0, value]
    return sp.heatmap_data(grid, theory, (np.arange(3), np.arange(1)), table, columns, metric)


def test_zero_cells_are_painted_on_the_final_scale_from_the_start():
    from bokeh.palettes import Viridis256

    # a fraction: its scale is [0, 1] before any cell, so a first cell of 0 is the bottom
    data, scale = _partial_map("consensus_fraction", 0.0)
    assert scale == (0.0, 1.0)
    assert data["color"][0] == Viridis256[0] and data["color"][1] == sp.PENDING_COLOR
    data, _ = _partial_map("consensus_fraction", 1.0)
    assert data["color"][0] == Viridis256[255]
    # the fall: the scale spans 1 to 10^4 from the start, so a lone fall of 30 is painted
    # below the verdict's 100, and one of 3.4e4 at the top
    data, (lo, hi) = _partial_map("fall", 30.0)
    assert (lo, hi) == (1.0, 1e4)
    assert Viridis256.index(data["color"][0]) == int(np.log10(30) / 4 * 255)
    data, (lo, hi) = _partial_map("fall", 3.4e4)
    assert hi == 3.4e4 and data["color"][0] == Viridis256[255]


@pytest.mark.parametrize("box", ["x_from", "y_to"])
def test_unreadable_text_is_refused_naming_the_box(box):
    tab = make_tab()
    setattr(tab, box, HOSTILE)
    tab.run()
    axis = tab.x_axis if box.startswith("x") else tab.y_axis
    assert f"`{axis} {box[2:]}`: cannot read {HOSTILE!r}" in shown(tab.message)
    assert "<img" not in tab.message.object
    assert not tab.runner.busy and tab.loaded == []
    tab.close()


def test_a_value_the_scenario_refuses_names_the_field():
    tab = make_tab()
    tab.param.update(x_from="0", x_to="80")  # γ ≤ 50: the grid 0, 20, 40, 60, 80
    tab.run()
    assert "`gamma`: must be ≤ 50, found 60" in shown(tab.message)
    tab.param.update(x_from="0", x_to="1", y_axis="gamma")
    tab.run()
    assert "`y axis`: must differ from the x axis (gamma)" in shown(tab.message)
    tab.close()


def test_work_cap_refuses_and_names_a_size_that_fits():
    per_cell = engine.work(BASE)  # 6 agents × 4 paths × 50 steps
    tab = make_tab(limits=Limits(max_sweep_work=20 * per_cell))
    tab.param.update(x_points=3, y_points=3, seeds=5)  # 45 cells
    tab.run()
    text = shown(tab.message)
    assert text.startswith("`seeds`: this sweep needs") and "CONSENSUS_MAX_SWEEP_WORK" in text
    assert "2 seeds would fit" in text and not tab.runner.busy
    tab.seeds = 2
    assert tab.check_work(tab.grid()) == 18 * per_cell
    # even one seed is too many: fewer points
    tab.param.update(x_points=5, y_points=5, seeds=1)
    tab.run()
    assert shown(tab.message).startswith("`points`") and "4 × 4 points" in shown(tab.message)
    tab.close()


def test_session_and_cell_caps():
    per_cell = engine.work(BASE)
    tab = make_tab(limits=Limits(max_sweep_session_work=30 * per_cell, max_sweep_cells=50))
    tab.param.update(x_points=3, y_points=3, seeds=2)
    tab.work_used = 20 * per_cell  # 10 left: one seed of 9 points fits
    tab.run()
    assert "CONSENSUS_MAX_SWEEP_SESSION_WORK" in shown(tab.message)
    assert "1 seed would fit" in shown(tab.message)
    tab.work_used = 0
    tab.param.update(x_points=6, y_points=5, seeds=2)
    tab.run()
    assert "60 cells" in shown(tab.message) and "1 seed would fit" in shown(tab.message)
    tab.close()


def test_stop_cancels_the_cells_not_started(scheduler):
    tab = make_tab(BASE.replace(T=2.0, dt=2e-3, n_paths=40))
    tab.param.update(x_points=8, y_points=5, seeds=2)  # 80 cells of ~20 ms each
    tab.run()
    # the first cell waits for the workers to load the kernels: minutes on a loaded machine
    deadline = time.monotonic() + 300
    while (tab.progress is None or tab.progress.n_done == 0) and time.monotonic() < deadline:
        time.sleep(0.01)
    tab.stop()
    assert tab.runner.wait_idle(60)
    p = tab.progress
    assert 0 < p.n_done < p.n_total == 80
    assert "Stopped" in tab.status.object and not tab.run_button.disabled
    statuses = tab.cells.data["status"]
    assert statuses.count("not computed yet") == 40 - sum(
        s != "not computed yet" for s in statuses)
    time.sleep(1.0)  # the scheduler forgets the cancelled tasks
    left = scheduler.run_on_scheduler(
        lambda dask_scheduler: [k for k in dask_scheduler.tasks if "engine-sweep" in str(k)])
    assert left == []
    tab.close()


def test_points_without_a_sare_solution_are_marked_not_run():
    base = engine.presets.noise_too_strong(T=0.2, n_paths=4, noise_scale=0.5)
    tab = make_tab(base)
    configure(tab, x_axis="noise_scale", x_from="0.3", x_to="1.2", x_points=4,
                     y_axis="k1", y_from="1", y_to="2", y_points=2)
    run(tab)
    assert not tab.message.visible, tab.message.object
    ds = tab.progress.dataset
    assert list(ds["noise_scale"].values) == [0.3, 0.6]  # 0.9 and 1.2 have no solution
    status = tab.cells.data["status"]
    assert status[:4] == ["computed"] * 4
    assert status[4:] == ["the SARE has no solution: not simulated"] * 4
    (boundary,) = tab.boundary.data["x0"]
    assert boundary == pytest.approx(engine.presets.sare_noise_margin(base), rel=2e-3)
    tab._on_tap(5)
    assert tab.loaded == [] and "no solution" in shown(tab.message)
    tab.close()


def test_diverged_cells_are_shown_as_such():
    base = BASE.replace(scheme="euler", dt=0.05, T=5.0)
    tab = make_tab(base)
    configure(tab, x_axis="noise_scale", x_from="0.2", x_to="4", x_points=2,
                     y_axis="k1", y_from="1", y_to="1", y_points=1, metric="ms_ratio")
    run(tab)
    data = tab.cells.data
    assert data["status"][1] == "every path diverged" and data["value_text"][1] == "diverged"
    assert data["color"][1] == sp.DIVERGED_COLOR and data["hatch"][1] == "x"
    assert data["status"][0] == "computed"
    tab.close()


def test_close_while_running_frees_the_cluster(scheduler):
    tab = make_tab(BASE.replace(T=2.0, dt=2e-3, n_paths=40))
    tab.param.update(x_points=8, y_points=5, seeds=2)
    tab.run()
    time.sleep(0.5)
    tab.close()
    assert tab.runner.wait_idle(30)
    time.sleep(1.5)
    left = scheduler.run_on_scheduler(
        lambda dask_scheduler: [k for k in dask_scheduler.tasks if "engine-sweep" in str(k)])
    assert left == []


def test_a_sweep_leaves_dasks_process_wide_scheduler_alone(scheduler, monkeypatch):
    """A page's sweep must not make its client dask's process-wide default: two pages' sweeps
    restored that config out of order and left 'dask.distributed' with no client behind it,
    and every NetCDF export of the server failed after."""
    before = dask.config.get("scheduler", None)
    seen = []
    real = engine.sweep

    def sweep(*args, **kwargs):  # what the rest of the process sees while a sweep runs
        seen.append(dask.config.get("scheduler", None))
        return real(*args, **kwargs)

    monkeypatch.setattr(engine, "sweep", sweep)
    tab = make_tab(BASE)
    run(tab)
    assert tab.progress.dataset.attrs["complete"] == 1
    assert seen == [before]
    back = xr.open_dataset(io.BytesIO(tab._netcdf().getvalue()), engine="scipy")
    np.testing.assert_array_equal(back["fall"].values, tab.progress.dataset["fall"].values)
    tab.close()


def test_one_session_stopping_leaves_an_identical_sweep_of_another_running(scheduler):
    # equal specs give equal Dask keys: each session's own client cancels only its own wants
    slow = BASE.replace(T=2.0, dt=2e-3, n_paths=40)
    before = dask.config.get("scheduler", None)
    first, second = make_tab(slow), make_tab(slow)
    for tab in (first, second):
        tab.param.update(x_points=8, y_points=5, seeds=2)
        tab.run()
    deadline = time.monotonic() + 60
    while (first.progress is None or first.progress.n_done == 0) and time.monotonic() < deadline:
        time.sleep(0.01)
    first.stop()
    assert first.runner.wait_idle(30) and second.runner.wait_idle(120)
    assert first.progress.n_done < 80 and "Stopped" in first.status.object
    assert not second.message.visible, second.message.object
    assert second.progress.dataset.attrs["complete"] == 1
    # two overlapping sweeps leave dask's process-wide scheduler as it was (they left it at
    # 'dask.distributed' with no client, and every NetCDF export failed after), and an
    # export of a run still works
    assert dask.config.get("scheduler", None) == before
    back = xr.open_dataset(io.BytesIO(second._netcdf().getvalue()), engine="scipy")
    np.testing.assert_array_equal(back["fall"].values, second.progress.dataset["fall"].values)
    first.close()
    second.close()


def test_a_grid_without_any_sare_solution_is_refused_and_costs_nothing():
    tab = make_tab(engine.presets.noise_too_strong(T=0.2, n_paths=4))
    configure(tab, x_axis="noise_scale", x_from="1", x_to="2", x_points=2, y_axis="k1",
              y_from="1", y_to="2", y_points=2)
    run(tab)
    assert "`noise_scale`: the SARE has no solution at any point" in shown(tab.message)
    assert tab.work_used == 0 and tab.progress is None and not tab.run_button.disabled
    tab.close()
