"""A Result in the ecosystem's formats: xarray Dataset, NetCDF, and a CSV that pandas reads as it
stands (issue 18, item 7). Each check holds the exported numbers against the Result's own arrays
or against a property the numbers must have whatever the exporter does (agent 0 is the
reference agent, so its relative error is exactly 0; an interval brackets its mean)."""

from __future__ import annotations

import io
import json

import numpy as np
import pandas as pd
import pytest
import xarray as xr

import engine
from engine._export import sidecar_path


@pytest.fixture(scope="module")
def result():
    return engine.simulate(engine.presets.paper_directed(n_paths=12, T=0.5, record_every=10))


@pytest.fixture(scope="module")
def heavy():
    """Issue 18's heavy-tailed case (seed 8, 2,000 paths, Euler), recorded every 50 steps."""
    return engine.simulate(engine.presets.paper_directed(T=2.0, n_paths=2000, scheme="euler",
                                                         seed=8, record_every=50))


def test_dataset_has_coordinates_from_0_and_the_arrays_under_them(result):
    ds = result.to_xarray()
    R, N, n = result.ms_relative_error.shape
    np.testing.assert_array_equal(ds["t"], result.t)
    assert list(ds["agent"].values) == list(range(N))
    assert list(ds["component"].values) == list(range(n))
    np.testing.assert_array_equal(ds["quantile"], result.quantile_levels)
    # agent 0 is the reference of the relative states: exactly 0 there, not elsewhere
    assert np.all(ds["ms_relative_error"].sel(agent=0).values == 0.0)
    assert np.all(ds["ms_relative_error"].sel(agent=N - 1).values[1:] > 0.0)
    for i, k in ((1, 0), (N - 1, n - 1)):
        np.testing.assert_array_equal(ds["ms_relative_error"].sel(agent=i, component=k),
                                      result.ms_relative_error[:, i, k])
    np.testing.assert_array_equal(ds["mean_gain"].sel(agent=2), result.mean_gain[:, 2])
    np.testing.assert_array_equal(ds["disagreement_quantiles"].sel(quantile=0.9),
                                  result.disagreement_quantiles[2])
    np.testing.assert_array_equal(ds["sample_x"].sel(sample=result.sample_path_index[1]),
                                  result.sample_x[1])


def test_dataset_carries_intervals_tail_flags_units_and_the_scenario(result):
    ds = result.to_xarray()
    low = ds["ms_disagreement_ci"].sel(bound="lower")
    high = ds["ms_disagreement_ci"].sel(bound="upper")
    assert bool((low <= ds["ms_disagreement"]).all() and (ds["ms_disagreement"] <= high).all())
    assert bool((high > low).any())
    assert ds["disagreement_heavy_tailed"].dtype == bool
    np.testing.assert_array_equal(ds["disagreement_tail_index"],
                                  result.disagreement_tail_index)
    np.testing.assert_array_equal(ds["component_heavy_tailed"],
                                  result.component_heavy_tailed)
    for name, var in ds.data_vars.items():
        assert var.attrs.get("long_name"), name
    assert ds["t"].attrs["units"] and ds["ms_disagreement"].attrs["units"] == "1"
    assert engine.Scenario.from_json(ds.attrs["scenario"]) == result.scenario
    assert ds.attrs["n_paths_used"] == result.n_paths_used == 12


def test_netcdf_round_trip_through_xarray(tmp_path, result):
    path = result.to_netcdf(tmp_path / "run.nc")
    with xr.open_dataset(path) as back:
        back = back.load()
    xr.testing.assert_identical(back, result.to_xarray())
    assert back["disagreement_heavy_tailed"].dtype == bool


def test_csv_reads_in_pandas_as_it_stands_with_agents_from_0(tmp_path, result):
    path = tmp_path / "run.csv"
    text = result.to_csv(path)
    assert path.read_text() == text
    table = pd.read_csv(path)
    R, N, n = result.ms_relative_error.shape
    assert len(table) == R
    assert table.columns[0] == "t" and table["t"].dtype == float
    np.testing.assert_allclose(table["t"], result.t, rtol=1e-9)
    assert all(table[f"ms_rel_err_agent0_x{k}"].eq(0.0).all() for k in range(n))
    assert f"ms_rel_err_agent{N}_x0" not in table
    np.testing.assert_allclose(table[f"ms_rel_err_agent{N - 1}_x{n - 1}"],
                               result.ms_relative_error[:, N - 1, n - 1], rtol=1e-9)
    np.testing.assert_allclose(table[f"mean_gain_agent{N - 1}"], result.mean_gain[:, N - 1],
                               rtol=1e-9)
    # every column is numbers or True/False: no junk line, no text
    assert all(dtype.kind in "fb" for dtype in table.dtypes), table.dtypes[
        [d.kind not in "fb" for d in table.dtypes]]


def test_csv_has_the_intervals_and_heavy_tail_flags_as_columns(tmp_path, result):
    table = pd.read_csv(io.StringIO(result.to_csv()))
    lo, mid, hi = (table[f"ms_disagreement{s}"] for s in ("_ci_low", "", "_ci_high"))
    assert (lo <= mid).all() and (mid <= hi).all()
    np.testing.assert_allclose(hi, result.ms_disagreement_ci[1], rtol=1e-9)
    np.testing.assert_allclose(table["mean_gain_agent1_ci_low"], result.mean_gain_ci[0, :, 1],
                               rtol=1e-9)
    np.testing.assert_allclose(table["ms_component_error_x1_ci_high"],
                               result.component_error_ci[1, :, 1], rtol=1e-9)
    assert table["disagreement_heavy_tailed"].dtype == bool
    assert table["component_heavy_tailed_x1"].dtype == bool
    np.testing.assert_array_equal(table["disagreement_heavy_tailed"],
                                  result.disagreement_heavy_tailed)


def test_csv_sidecar_describes_every_column_and_holds_the_scenario(tmp_path, result):
    path = tmp_path / "run.csv"
    result.to_csv(path)
    meta = json.loads(sidecar_path(path).read_text())
    assert sidecar_path(path).name == "run.csv-metadata.json"
    assert meta["url"] == "run.csv"
    names = [c["name"] for c in meta["tableSchema"]["columns"]]
    assert names == list(pd.read_csv(path).columns)
    assert engine.Scenario.from_dict(meta["run"]["scenario"]) == result.scenario
    assert meta["dc:description"] == result.summary()


def test_heavy_tailed_run_is_flagged_in_the_csv_and_the_dataset(heavy):
    # the case's premise: the second state's error is heavy-tailed at some records
    assert heavy.component_heavy_tailed[:, 1].any() and not heavy.component_heavy_tailed.all()
    table = pd.read_csv(io.StringIO(heavy.to_csv()))
    flagged = table["component_heavy_tailed_x1"].to_numpy()
    np.testing.assert_array_equal(flagged, heavy.component_heavy_tailed[:, 1])
    assert table.loc[flagged, "component_tail_index_x1"].lt(2.0).all()
    np.testing.assert_array_equal(table["disagreement_heavy_tailed"],
                                  heavy.disagreement_heavy_tailed)
    assert bool(heavy.to_xarray()["component_heavy_tailed"].sel(component=1).any())


def test_trust_warnings_reach_the_csv_sidecar_and_the_dataset(tmp_path, heavy):
    # seed 8 carries the analytic warning (docs/TRUST.md); its noise x0.1 twin carries none
    quiet = engine.simulate(engine.presets.paper_directed(
        T=2.0, n_paths=2000, scheme="euler", seed=8, record_every=50,
        C=0.1 * np.asarray(engine.presets.paper_directed().C)))
    for run, warned in ((heavy, True), (quiet, False)):
        path = tmp_path / f"run_{warned}.csv"
        run.to_csv(path)
        listed = json.loads(sidecar_path(path).read_text())["run"]["trust_warnings"]
        attr = run.to_xarray().attrs["trust_warnings"]
        assert listed == list(run.trust_warnings())
        assert attr == "\n".join(listed)
        assert bool(listed) is warned
