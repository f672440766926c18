"""A :class:`~engine.Result` in the formats other tools read: an xarray Dataset (and NetCDF
through it) and a plain CSV table with a CSV-on-the-Web metadata sidecar.

Agents, components and quantile levels are counted from 0 as in the API
(``result.ms_relative_error[:, i, k]`` is the CSV's ``ms_rel_err_agent{i}_x{k}`` and the
Dataset's ``ms_relative_error.sel(agent=i, component=k)``). xarray is imported lazily.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

#: Model time and the states are dimensionless in the paper's examples: quantities are "1"
#: (CF/UDUNITS), times are in the scenario's time unit.
TIME_UNITS = "model time unit"
PER_TIME = "1/model time unit"

#: name → (dims, long_name, units) of every statistic variable of :func:`to_xarray`.
VARIABLES: dict[str, tuple[tuple[str, ...], str, str]] = {
    "ms_disagreement": (("t",), "E|theta|^2, mean-square disagreement (theta = x - 1 (x) mean x)",
                        "1"),
    "ms_disagreement_ci": (("bound", "t"), "95 % confidence interval of E|theta|^2", "1"),
    "ms_relative_error": (("t", "agent", "component"),
                          "E (x_ik - x_0k)^2, mean-square state of agent i relative to agent 0",
                          "1"),
    "ms_component_error": (("t", "component"), "sum_i E (x_ik - x_0k)^2", "1"),
    "component_error_ci": (("bound", "t", "component"),
                           "95 % confidence interval of sum_i E (x_ik - x_0k)^2", "1"),
    "mean_gain": (("t", "agent"), "E c_i, mean adaptive gain", "1"),
    "mean_gain_ci": (("bound", "t", "agent"), "95 % confidence interval of E c_i", "1"),
    "disagreement_quantiles": (("quantile", "t"), "quantiles of |theta|^2 over paths", "1"),
    "component_error_quantiles": (("quantile", "t", "component"),
                                  "quantiles of sum_i (x_ik - x_0k)^2 over paths", "1"),
    "gain_quantiles": (("quantile", "t", "banded_agent"), "quantiles of c_i over paths", "1"),
    "disagreement_tail_index": (("t",), "Hill estimate of the tail index of |theta|^2", "1"),
    "component_tail_index": (("t", "component"),
                             "Hill estimate of the tail index of sum_i (x_ik - x_0k)^2", "1"),
    "disagreement_top_share": (("t",), "share of the sum of |theta|^2 held by the largest path",
                               "1"),
    "component_top_share": (("t", "component"),
                            "share of the sum of sum_i (x_ik - x_0k)^2 held by the largest path",
                            "1"),
    "disagreement_heavy_tailed": (("t",), "|theta|^2 heavy-tailed (the data reject a finite "
                                          "variance): the mean and its interval are not to be "
                                          "trusted", ""),
    "component_heavy_tailed": (("t", "component"), "sum_i (x_ik - x_0k)^2 heavy-tailed: its "
                                                   "mean and interval are not to be trusted",
                               ""),
    "ms_disagreement_by_group": (("group", "t"), "E|theta|^2 over the paths p = g (mod G)", "1"),
    "n_paths_by_group": (("group",), "paths used in group g", "1"),
    "sample_x": (("sample", "t", "agent", "component"), "state x_ik of a sample path", "1"),
    "sample_gain": (("sample", "t", "agent"), "adaptive gain c_i of a sample path", "1"),
    "sample_sigma_gain": (("sample", "t", "agent"), "Sigma_i of a sample path", "1"),
    "sample_input_norm": (("sample", "t", "agent"), "|u_i| of a sample path", "1"),
    "sample_diverged": (("sample",), "the sample path diverged", ""),
    "final_disagreement": (("path",), "|theta(T)|^2 of every path (NaN: diverged or not run)",
                           "1"),
    "max_input_norm": (("path",), "largest |u_i| over agents and records (NaN likewise)", "1"),
    "diverged_paths": (("diverged",), "indices of the paths that diverged", "1"),
}


def _attr(value: Any) -> Any:
    """An attribute value NetCDF-3 can hold (no bool, no None)."""
    if value is None:
        return math.nan
    if isinstance(value, (bool, np.bool_)):
        return int(value)
    return value


def global_attrs(result) -> dict[str, Any]:
    """Run-level metadata shared by the Dataset and the CSV sidecar."""
    return {
        "title": "Adaptive consensus: ensemble statistics of one simulation",
        "source": "adaptive-consensus-explorer engine (engine.simulate)",
        "Conventions": "CF-1.8",
        "summary": result.summary(),
        # one warning a line: netCDF-3 attributes hold no lists (the CSV sidecar gets a list)
        "trust_warnings": "\n".join(result.trust_warnings()),
        "scenario": result.scenario.to_json(),
        "n_paths_requested": result.scenario.n_paths,
        "n_paths_done": result.n_paths_done,
        "n_paths_used": result.n_paths_used,
        "n_diverged": result.n_diverged,
        "first_divergence_time": _attr(result.first_divergence_time),
        "complete": int(result.complete),
        "cancelled": int(result.cancelled),
        "elapsed_seconds": float(result.elapsed),
        "ci_level": float(result.ci_level),
        "tail_k": _attr(result.tail_k),
        "quantile_resolution_decades": float(result.quantile_resolution_decades),
        "sare_residual": _attr(result.gains.sare_residual),
        "gains_from_sare": int(result.gains.from_sare),
        "agent_numbering": "from 0, as in the Python API",
    }


def to_xarray(result):
    """See :meth:`engine.Result.to_xarray`."""
    import xarray as xr

    R, N, n = result.ms_relative_error.shape
    Nb = result.gain_quantiles.shape[-1]
    coords = {
        "t": ("t", np.asarray(result.t, dtype=float),
              {"long_name": "time", "units": TIME_UNITS, "standard_name": "time"}),
        "agent": ("agent", np.arange(N), {"long_name": "agent index (from 0)"}),
        "component": ("component", np.arange(n), {"long_name": "state component (from 0)"}),
        "quantile": ("quantile", np.asarray(result.quantile_levels, dtype=float),
                     {"long_name": "quantile level over the paths used", "units": "1"}),
        "banded_agent": ("banded_agent", np.arange(Nb),
                         {"long_name": "agent index of the gain quantile bands"}),
        "sample": ("sample", np.asarray(result.sample_path_index),
                   {"long_name": "path index of a stored sample path"}),
        "path": ("path", np.arange(np.asarray(result.final_disagreement).size),
                 {"long_name": "path index"}),
        "bound": ("bound", np.array(["lower", "upper"]),
                  {"long_name": f"bound of the {result.ci_level:.0%} interval"}),
    }
    data_vars: dict[str, Any] = {}
    for name, (dims, long_name, units) in VARIABLES.items():
        value = (result.ms_component_error if name == "ms_component_error"
                 else getattr(result, name))
        if value is None:  # a result read from an archive older than the field
            continue
        attrs = {"long_name": long_name}
        if units:
            attrs["units"] = units
        if name.endswith("_ci") or name.endswith("heavy_tailed"):
            attrs["ci_level"] = float(result.ci_level)
        data_vars[name] = (dims, np.asarray(value), attrs)
    if result.ms_disagreement_by_group is not None:
        coords["group"] = ("group", np.arange(result.ms_disagreement_by_group.shape[0]),
                           {"long_name": "path group g (paths p = g mod G)"})
    gains = result.gains
    data_vars["P"] = (("component", "component_2"), np.asarray(gains.P),
                      {"long_name": "SARE solution P of the protocol"})
    data_vars["K"] = (("input", "component"), np.asarray(gains.K),
                      {"long_name": "feedback gain K"})
    data_vars["Gamma"] = (("component", "component_2"), np.asarray(gains.Gamma),
                          {"long_name": "adaptation weight Gamma"})
    coords["component_2"] = ("component_2", np.arange(n), {"long_name": "state component"})
    coords["input"] = ("input", np.arange(np.asarray(gains.K).shape[0]),
                       {"long_name": "input component (from 0)"})
    return xr.Dataset(data_vars, coords=coords, attrs=global_attrs(result))


def to_netcdf(result, path: str | Path) -> Path:
    """See :meth:`engine.Result.to_netcdf`."""
    path = Path(path)
    # NetCDF-3 (64-bit offsets) through scipy: no HDF5 library needed to write or read it
    result.to_xarray().to_netcdf(path, engine="scipy", format="NETCDF3_64BIT")
    return path


# ---- CSV ------------------------------------------------------------------------------------
def csv_columns(result) -> list[tuple[str, np.ndarray, str]]:
    """(name, values over the records, description) of every CSV column, in order."""
    R, N, n = result.ms_relative_error.shape
    levels = [int(round(q * 100)) for q in result.quantile_levels]
    cols: list[tuple[str, np.ndarray, str]] = [
        ("t", result.t, f"time ({TIME_UNITS})"),
        ("ms_disagreement", result.ms_disagreement, "E|theta|^2"),
    ]
    ci = result.ms_disagreement_ci
    if ci is not None:
        cols += [("ms_disagreement_ci_low", ci[0], "lower bound of the interval of E|theta|^2"),
                 ("ms_disagreement_ci_high", ci[1], "upper bound of the interval of E|theta|^2")]
    cols += [(f"disagreement_q{q}", result.disagreement_quantiles[j],
              f"{q} % quantile of |theta|^2 over paths") for j, q in enumerate(levels)]
    if result.disagreement_heavy_tailed is not None:
        cols += [("disagreement_tail_index", result.disagreement_tail_index,
                  "Hill estimate of the tail index of |theta|^2"),
                 ("disagreement_heavy_tailed", result.disagreement_heavy_tailed,
                  "True: |theta|^2 heavy-tailed, its mean and interval not to be trusted")]
    comp = result.ms_component_error
    for k in range(n):
        cols.append((f"ms_component_error_x{k}", comp[:, k], f"sum_i E (x_i{k} - x_0{k})^2"))
        if result.component_error_ci is not None:
            cols += [(f"ms_component_error_x{k}_ci_low", result.component_error_ci[0, :, k],
                      "lower bound of its interval"),
                     (f"ms_component_error_x{k}_ci_high", result.component_error_ci[1, :, k],
                      "upper bound of its interval")]
        if result.component_heavy_tailed is not None:
            cols += [(f"component_tail_index_x{k}", result.component_tail_index[:, k],
                      "Hill estimate of its tail index"),
                     (f"component_heavy_tailed_x{k}", result.component_heavy_tailed[:, k],
                      "True: heavy-tailed, its mean and interval not to be trusted")]
    for i in range(N):
        for k in range(n):
            cols.append((f"ms_rel_err_agent{i}_x{k}", result.ms_relative_error[:, i, k],
                         f"E (x_{i}{k} - x_0{k})^2"))
    for i in range(N):
        cols.append((f"mean_gain_agent{i}", result.mean_gain[:, i], f"E c_{i}"))
        if result.mean_gain_ci is not None:
            cols += [(f"mean_gain_agent{i}_ci_low", result.mean_gain_ci[0, :, i],
                      "lower bound of its interval"),
                     (f"mean_gain_agent{i}_ci_high", result.mean_gain_ci[1, :, i],
                      "upper bound of its interval")]
    return cols


def _cell(value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "True" if value else "False"
    text = f"{float(value):.10g}"
    # "0" would make pandas read an all-zero column as integers
    return text + ".0" if text.lstrip("-").isdigit() else text


def csv_text(result) -> str:
    """The CSV table: one header line, one row per record, nothing else."""
    cols = csv_columns(result)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow([name for name, _, _ in cols])
    arrays = [np.asarray(values) for _, values, _ in cols]
    for r in range(result.t.size):
        writer.writerow([_cell(a[r]) for a in arrays])
    return buffer.getvalue()


def sidecar_path(path: str | Path) -> Path:
    """Where the metadata of the CSV ``path`` goes: ``<path>-metadata.json`` (the CSV on the
    Web convention, W3C), so that it never replaces a scenario ``.json`` beside it."""
    path = Path(path)
    return path.with_name(path.name + "-metadata.json")


def csv_metadata(result, csv_name: str) -> dict[str, Any]:
    """CSVW metadata of the table: column descriptions, the run's summary and its scenario."""
    columns = []
    for name, values, description in csv_columns(result):
        kind = "boolean" if np.asarray(values).dtype == bool else "double"
        columns.append({"name": name, "titles": name, "dc:description": description,
                        "datatype": kind})
    meta = global_attrs(result)
    meta["scenario"] = result.scenario.to_dict()
    meta["trust_warnings"] = list(result.trust_warnings())
    meta = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in meta.items()}
    return {"@context": "http://www.w3.org/ns/csvw", "url": csv_name,
            "dc:title": meta.pop("title"), "dc:description": meta.pop("summary"),
            "tableSchema": {"columns": columns}, "run": meta}


def write_csv(result, path: str | Path) -> tuple[str, Path]:
    """Write the CSV at ``path`` and its sidecar; return (text, sidecar path)."""
    path = Path(path)
    text = csv_text(result)
    path.write_text(text)
    side = sidecar_path(path)
    side.write_text(json.dumps(csv_metadata(result, path.name), indent=2))
    return text, side
