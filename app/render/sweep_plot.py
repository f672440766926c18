"""The Sweep tab's heat map: pure functions that hold no state.

The grid, its caps and its theory are in :mod:`app.render.sweep_grid` (re-exported here).
:func:`heatmap_data` turns the sweep's table (``engine.read_table``: ``done``, then
the metrics) into the heat map's ColumnDataSource columns, on a colour scale that is fixed
(fractions) or anchored (the fall) from the first cell on.
"""

from __future__ import annotations

import io
import math
import warnings

import numpy as np
from bokeh.models import (
    ColorBar,
    ColumnDataSource,
    HoverTool,
    LinearColorMapper,
    LogColorMapper,
    Range1d,
    TapTool,
)
from bokeh.palettes import Viridis256
from bokeh.plotting import figure

from app.render.sweep_grid import (
    AXES,
    Grid,
    GridTheory,
    axis_values,
    check_work,
    default_range,
    grid_theory,
    swept_axes,
)
from engine import AGREE_FALL, DEFAULT_TOLERANCE, THEOREM_KEYS

__all__ = ["AXES", "METRIC_LABELS", "Grid", "GridTheory", "axis_values", "cell_index",
           "check_work", "default_range", "grid_theory", "heatmap_data", "make_heatmap",
           "swept_axes", "to_csv_bytes", "to_netcdf_bytes"]

#: Metrics the map can show (the sweep's metrics less ``theorem``), and their labels.
METRIC_LABELS = {"fall": f"fall of E|ϑ|² over the horizon, E|ϑ(0)|² / E|ϑ(T)|² "
                         f"(≥ {AGREE_FALL:g}×: the agents agree)",
                 "consensus_fraction": f"fraction of paths with |ϑ(T)|² < {DEFAULT_TOLERANCE:g} "
                                       f"(absolute)",
                 "ms_ratio": "E|ϑ(T)|² / E|ϑ(0)|²", "rate": "fitted decay rate of E|ϑ|²",
                 "final_gain": "final mean gain c(T)", "max_input": "largest |u|",
                 "diverged_fraction": "fraction of paths diverged",
                 "delta": "guaranteed rate δ (Theorem 3.2)",
                 "heavy_tail_share": "share of records with heavy tails (sample)"}
#: Metrics coloured on a log scale (positive, spanning decades).
LOG_METRICS = ("fall", "ms_ratio", "max_input")
#: Colour scales known before any cell is computed (fractions), so that the first cells are
#: painted as they will be at the end.
FIXED_SCALES = {"consensus_fraction": (0.0, 1.0), "diverged_fraction": (0.0, 1.0)}
#: Colour scales that always span these values and widen to the data: the fall from "no fall"
#: to 100 × the verdict's threshold.
ANCHORED_SCALES = {"fall": (1.0, 100 * AGREE_FALL)}
SHORT_THEOREMS = {"theorem_1": "Thm 1", "theorem_4_1": "Thm 4.1", "remark": "Remark",
                  "theorem_3_1": "Thm 3.1", "theorem_3_2": "Thm 3.2"}
CELL_COLUMNS = ("x", "y", "w", "h", "xi", "yi", "where", "value", "value_text", "status",
                "theorem", "seeds_done", "color", "hatch", "line_color", "line_width")
PENDING_COLOR, NO_SARE_COLOR, DIVERGED_COLOR, NO_VALUE_COLOR = (
    "#e6e6e6", "#9e9e9e", "#5a1010", "#c8c8c8")


def _theorem_text(code: float) -> str:
    if math.isnan(code):
        return ""
    names = [SHORT_THEOREMS[k] for bit, k in enumerate(THEOREM_KEYS) if int(code) >> bit & 1]
    return ", ".join(names) if names else "none"


def _edges(values: tuple) -> tuple[np.ndarray, np.ndarray]:
    """Cell centres and widths for values on a (near) uniform grid."""
    v = np.asarray(values, dtype=float)
    if v.size == 1:
        width = abs(v[0]) * 0.2 or 1.0
        return v, np.full(1, width)
    step = np.diff(v)
    left = np.concatenate([[step[0]], step])
    right = np.concatenate([step, [step[-1]]])
    return v, 0.5 * (left + right)


def _scale(values: np.ndarray, metric: str) -> tuple[float, float]:
    """The colour range of ``metric``: fixed, or the data's widened to the anchors; never
    empty (a single value is the range's bottom, not its middle)."""
    log = metric in LOG_METRICS
    if metric in FIXED_SCALES:
        return FIXED_SCALES[metric]
    finite = values[np.isfinite(values) & ((values > 0) if log else True)]
    anchors = ANCHORED_SCALES.get(metric, ())
    points = np.concatenate([finite, anchors])
    if points.size == 0:
        return (1.0, 10.0) if log else (0.0, 1.0)
    lo, hi = float(points.min()), float(points.max())
    if hi <= lo:
        hi = lo * 10 if log else lo + (abs(lo) or 1.0)
    return lo, hi


def _colors(values: np.ndarray, metric: str) -> tuple[list[str], float, float]:
    lo, hi = _scale(values, metric)
    with np.errstate(divide="ignore", invalid="ignore"):
        if metric in LOG_METRICS:
            t = (np.log10(values) - math.log10(lo)) / (math.log10(hi) - math.log10(lo))
        else:
            t = (values - lo) / (hi - lo)
    idx = np.clip(np.nan_to_num(t, nan=0.0) * 255, 0, 255).astype(int)
    return [Viridis256[k] for k in idx], lo, hi


def heatmap_data(grid: Grid, theory: GridTheory, keep: tuple[np.ndarray, np.ndarray],
                 table: np.ndarray | None, columns: list[str], metric: str
                 ) -> tuple[dict, tuple[float, float]]:
    """Columns of the heat map's source (one row per grid point, x-major) and the colour range.

    ``table`` is the sweep's table over the swept axes, shape (nx', ny', seeds, columns) with
    ``columns`` = ["done", *metrics] (None: nothing computed yet). A point's value is the mean
    over its computed seeds.
    """
    nx, ny = grid.shape
    xc, xw = _edges(grid.xs)
    yc, yh = _edges(grid.ys)
    done = np.zeros((nx, ny, grid.seeds), dtype=bool)
    full = {name: np.full((nx, ny, grid.seeds), np.nan) for name in columns[1:]}
    if table is not None:
        kx, ky = np.ix_(*keep)
        done[kx, ky] = table[..., 0] == 1.0
        for c, name in enumerate(columns[1:], start=1):
            full[name][kx, ky] = table[..., c]
    n_done = done.sum(axis=2)
    with warnings.catch_warnings():  # a point with no computed seed: mean of nothing
        warnings.simplefilter("ignore", RuntimeWarning)
        value = np.nanmean(full[metric], axis=2)
        diverged = np.nanmean(full["diverged_fraction"], axis=2)
    colors, lo, hi = _colors(value.ravel(), metric)
    data = {k: [] for k in CELL_COLUMNS}
    for i in range(nx):
        for j in range(ny):
            k = i * ny + j
            v = float(value[i, j])
            codes = full["theorem"][i, j][done[i, j]] if "theorem" in full else []
            theorem = _theorem_text(codes[0]) if len(codes) else ""
            if len(codes) > 1 and np.any(codes != codes[0]):
                theorem += " (differs between seeds)"
            applies = len(codes) > 0 and theorem not in ("", "none") and np.all(codes == codes[0])
            color, hatch, text = colors[k], " ", f"{v:.4g}"
            if not theory.solvable[i, j]:
                status, color, hatch, text = ("the SARE has no solution: not simulated",
                                              NO_SARE_COLOR, "/", "n/a")
                theorem = "none (no SARE solution)"
            elif n_done[i, j] == 0:
                status, color, text = "not computed yet", PENDING_COLOR, "…"
            elif diverged[i, j] >= 1.0:
                status, color, hatch = "every path diverged", DIVERGED_COLOR, "x"
                text = "diverged" if math.isnan(v) else text
            elif not math.isfinite(v):
                why = "Theorem 3.2 does not apply" if metric == "delta" else "no value"
                status, color, text = why, NO_VALUE_COLOR, "n/a"
            elif diverged[i, j] > 0:
                status, hatch = f"{diverged[i, j]:.0%} of paths diverged", "."
            else:
                status = "computed"
            data["x"].append(float(xc[i]))
            data["y"].append(float(yc[j]))
            data["w"].append(float(xw[i]))
            data["h"].append(float(yh[j]))
            data["xi"].append(i)
            data["yi"].append(j)
            data["value"].append(v)
            data["where"].append(f"{grid.x_axis} = {grid.xs[i]:g}, "
                                 f"{grid.y_axis} = {grid.ys[j]:g}")
            data["value_text"].append(text)
            data["status"].append(status)
            data["theorem"].append(theorem or "…")
            data["seeds_done"].append(f"{n_done[i, j]} of {grid.seeds}")
            data["color"].append(color)
            data["hatch"].append(hatch)
            data["line_color"].append("black" if applies else "white")
            data["line_width"].append(2.5 if applies else 0.5)
    return data, (lo, hi)


def window_segments(grid: Grid, theory: GridTheory) -> dict:
    """Theorem 3.2's γ window as segments (one per row of the other axis), for the ``gamma``
    axis; empty when γ is not an axis or the protocol is not ``undirected``."""
    out = {k: [] for k in ("x0", "y0", "x1", "y1", "edge")}
    if "gamma" not in (grid.x_axis, grid.y_axis) or grid.base.protocol != "undirected":
        return out
    gamma_on_x = grid.x_axis == "gamma"
    others = grid.ys if gamma_on_x else grid.xs
    centres, widths = _edges(others)
    for k in range(len(others)):
        row = (slice(None), k) if gamma_on_x else (k, slice(None))
        for edge, arr in (("1/λmax(P)", theory.window_lo), ("3/(2λmax(P))", theory.window_hi)):
            g = arr[row]
            g = g[np.isfinite(g)]
            if g.size == 0:
                continue
            a, b = centres[k] - widths[k] / 2, centres[k] + widths[k] / 2
            x0, y0, x1, y1 = (g[0], a, g[0], b) if gamma_on_x else (a, g[0], b, g[0])
            for key, val in zip(("x0", "y0", "x1", "y1", "edge"), (x0, y0, x1, y1, edge),
                                strict=True):
                out[key].append(float(val) if key != "edge" else val)
    return out


def boundary_segments(grid: Grid, theory: GridTheory) -> dict:
    """The SARE solvability boundaries as segments across the plot."""
    out = {k: [] for k in ("x0", "y0", "x1", "y1")}
    xc, xw = _edges(grid.xs)
    yc, yh = _edges(grid.ys)
    for axis, value in theory.boundaries:
        if axis == grid.x_axis:
            seg = (value, yc[0] - yh[0] / 2, value, yc[-1] + yh[-1] / 2)
        else:
            seg = (xc[0] - xw[0] / 2, value, xc[-1] + xw[-1] / 2, value)
        for key, val in zip(("x0", "y0", "x1", "y1"), seg, strict=True):
            out[key].append(float(val))
    return out


def ranges(grid: Grid) -> tuple[tuple[float, float], tuple[float, float]]:
    """The plot's x and y extents (the outer cell edges)."""
    xc, xw = _edges(grid.xs)
    yc, yh = _edges(grid.ys)
    return ((xc[0] - xw[0] / 2, xc[-1] + xw[-1] / 2), (yc[0] - yh[0] / 2, yc[-1] + yh[-1] / 2))


def cell_index(grid: Grid, x: float, y: float) -> tuple[int, int] | None:
    """The grid point whose cell holds the data coordinates (x, y), or None."""
    out = []
    for values, pos in ((grid.xs, x), (grid.ys, y)):
        centres, widths = _edges(values)
        k = int(np.argmin(np.abs(centres - pos)))
        if abs(centres[k] - pos) > widths[k] / 2 + 1e-12:
            return None
        out.append(k)
    return out[0], out[1]


def make_heatmap():
    """The heat map figure and its sources: (figure, cells, window, boundary, colour bars by
    scale). The tab sets the ranges and labels for each grid, and shows
    a line renderer (and the legend) only when it has segments."""
    cells = ColumnDataSource({k: [] for k in CELL_COLUMNS}, name="sweep_cells")
    window = ColumnDataSource({k: [] for k in ("x0", "y0", "x1", "y1", "edge")},
                              name="sweep_window")
    boundary = ColumnDataSource({k: [] for k in ("x0", "y0", "x1", "y1")},
                                name="sweep_boundary")
    fig = figure(height=440, sizing_mode="stretch_width", tools="tap,save,reset",
                 toolbar_location="above", name="sweep_figure", x_range=Range1d(0, 1),
                 y_range=Range1d(0, 1))
    rects = fig.rect("x", "y", "w", "h", source=cells, fill_color="color",
                     line_color="line_color", line_width="line_width", hatch_pattern="hatch",
                     hatch_color="white", hatch_alpha=0.6, hatch_scale=14,
                     nonselection_fill_alpha=1.0, nonselection_hatch_alpha=0.6,
                     selection_line_color="red")
    for source, color, label in ((window, "#ff4f9a", "Theorem 3.2's γ window"),
                                 (boundary, "#ff9f1a", "SARE solvable | not")):
        fig.segment("x0", "y0", "x1", "y1", source=source, line_color=color, line_width=3,
                    line_dash="dashed", legend_label=label, visible=False)
    legend = fig.legend[0]
    fig.add_layout(legend, "below")  # outside the cells
    legend.update(orientation="horizontal", visible=False, border_line_alpha=0)
    fig.add_tools(HoverTool(renderers=[rects], tooltips=[
        ("cell", "@where"), ("value", "@value_text"), ("status", "@status"),
        ("theorem", "@theorem"), ("seeds done", "@seeds_done")]))
    fig.select_one(TapTool).renderers = [rects]
    fig.grid.visible = False
    # one colour bar per scale, the other hidden (BokehJS does not redraw a bar whose mapper
    # is swapped)
    bars = {}
    for kind, mapper in (("linear", LinearColorMapper(palette=Viridis256, low=0, high=1)),
                         ("log", LogColorMapper(palette=Viridis256, low=1, high=10))):
        bars[kind] = ColorBar(color_mapper=mapper, width=12, name=f"sweep_colorbar_{kind}",
                              visible=kind == "linear")
        fig.add_layout(bars[kind], "right")
    return fig, cells, window, boundary, bars


def show_colorbar(bars: dict, metric: str, low: float, high: float) -> None:
    """Show the colour bar of ``metric``'s scale, spanning [low, high]."""
    shown = "log" if metric in LOG_METRICS else "linear"
    for kind, bar in bars.items():
        if kind == shown:
            bar.color_mapper.update(low=low, high=high)
            bar.title = METRIC_LABELS[metric]
        bar.visible = kind == shown


def show_lines(fig) -> None:
    """Show the line renderers that have data, and the legend if any does."""
    shown = False
    for item in fig.legend.items:
        (renderer,) = item.renderers
        renderer.visible = item.visible = bool(len(renderer.data_source.data["x0"]))
        shown |= renderer.visible
    fig.legend.visible = shown


def to_netcdf_bytes(ds) -> io.BytesIO:
    """The Dataset as NetCDF-3 (xarray's scipy backend, as ``python -m engine sweep``)."""
    return io.BytesIO(ds.to_netcdf(engine="scipy"))


def to_csv_bytes(ds) -> io.BytesIO:
    """The Dataset as CSV, one row per cell (axes, seed, metrics, done)."""
    return io.BytesIO(ds.to_dataframe().reset_index().to_csv(index=False).encode())
