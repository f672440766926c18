"""Standalone Bokeh HTML figures of the paper's Section 5.

``python -m engine reproduce --out DIR`` writes the experiments' data; ``python -m app.report
DIR [--out FIG_DIR]`` reads it and writes the figures (``make reproduce`` runs both). This module
lives in ``app/`` because the engine never imports plotting libraries (nor ``app``); it needs
Bokeh only (not Panel).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from bokeh.embed import file_html
from bokeh.layouts import column, gridplot
from bokeh.models import ColumnDataSource, Div
from bokeh.palettes import Category10_10
from bokeh.plotting import figure
from bokeh.resources import INLINE

from app.render import plots
from engine import EngineError, analyze_graph
from engine.reproduce import Experiments, load_experiments

COLORS = Category10_10


def _fig(title: str, y_label: str, *, log: bool = False, width: int = 520, height: int = 300):
    return figure(title=title, width=width, height=height, x_axis_label="t",
                  y_axis_label=y_label, y_axis_type="log" if log else "linear",
                  tools="pan,wheel_zoom,box_zoom,reset,save", output_backend="webgl")


def _positive(y: np.ndarray) -> np.ndarray:
    y = np.array(y, dtype=float)
    y[~(y > 0)] = np.nan
    return y


def gains_figure(result, title: str):
    """c_i(t): ensemble mean per agent with the 10–90 % band of agent 1, and one sample path."""
    p = _fig(title, "adaptive gain c_i(t)")
    t = result.t
    N = result.mean_gain.shape[1]
    path = plots.drawable_path(result)  # a diverged path is never drawn
    band = result.gain_quantiles
    p.varea(x=t, y1=band[0, :, 0], y2=band[2, :, 0], fill_alpha=0.15, color=COLORS[0],
            legend_label="agent 1: 10–90 % band")
    for i in range(N):
        p.line(t, result.mean_gain[:, i], color=COLORS[i % 10], line_width=2,
               legend_label=f"E c_{i + 1}")
        if path is not None:
            p.line(t, result.sample_gain[path, :, i], color=COLORS[i % 10], line_dash="dashed",
                   alpha=0.7)
    p.legend.location = "bottom_right"
    p.legend.click_policy = "hide"
    return p


def relative_states_figures(result, title: str):
    """x_ik(t) − x_1k(t) of one sample path, one figure per component k."""
    figs = []
    path = plots.drawable_path(result)  # a diverged path is never drawn
    if path is None:
        return figs
    x = result.sample_x[path]
    for k in range(x.shape[2]):
        p = _fig(f"{title}: x_i{k + 1} − x_1{k + 1}, one sample path", "relative state")
        for i in range(1, x.shape[1]):
            p.line(result.t, x[:, i, k] - x[:, 0, k], color=COLORS[i % 10],
                   legend_label=f"i = {i + 1}")
        p.legend.click_policy = "hide"
        figs.append(p)
    return figs


def ms_error_figures(result, title: str):
    """E‖x_ik − x_1k‖² over the ensemble, log axis, one figure per component."""
    figs = []
    for k in range(result.ms_relative_error.shape[2]):
        p = _fig(f"{title}: E|x_i{k + 1} − x_1{k + 1}|² ({result.n_paths_used} paths)",
                 "m.s. relative error", log=True)
        for i in range(1, result.ms_relative_error.shape[1]):
            p.line(result.t, _positive(result.ms_relative_error[:, i, k]),
                   color=COLORS[i % 10], line_width=2, legend_label=f"i = {i + 1}")
        p.legend.click_policy = "hide"
        figs.append(p)
    return figs


def gamma_comparison_figures(comparison: dict):
    """E Σ_i‖x_ik − x_1k‖² for each γ, one figure per component (the paper's Figs. 7–8)."""
    first = next(iter(comparison.values()))
    figs = []
    for k in range(first.ms_relative_error.shape[2]):
        p = _fig(f"γ comparison: Σ_i E|x_i{k + 1} − x_1{k + 1}|²", "m.s. relative error",
                 log=True)
        for j, (g, r) in enumerate(comparison.items()):
            p.line(r.t, _positive(r.ms_relative_error[:, :, k].sum(axis=1)),
                   color=COLORS[j % 10], line_width=2, legend_label=f"γ = {g:g}")
        p.legend.click_policy = "hide"
        figs.append(p)
    return figs


def graph_figure(W: np.ndarray, title: str):
    """The communication graph on a circle; arrows j → i where agent i receives from j."""
    from bokeh.models import Arrow, VeeHead

    analysis = analyze_graph(W)
    N = W.shape[0]
    angle = 2 * np.pi * np.arange(N) / N
    xy = np.column_stack([np.cos(angle), np.sin(angle)])
    p = figure(title=title, width=360, height=360, x_range=(-1.4, 1.4), y_range=(-1.4, 1.4),
               tools="save", toolbar_location="above")
    p.axis.visible = False
    p.grid.visible = False
    for i, j in zip(*np.nonzero(W), strict=True):
        if analysis.directed:
            start, end = xy[j], xy[i]
            d = end - start
            end = end - 0.12 * d / np.linalg.norm(d)
            p.add_layout(Arrow(end=VeeHead(size=10), x_start=start[0], y_start=start[1],
                               x_end=end[0], y_end=end[1], line_width=1.5))
        elif i < j:
            p.line([xy[i, 0], xy[j, 0]], [xy[i, 1], xy[j, 1]], line_width=1.5)
    leaders = set(analysis.leader_set) if analysis.directed else set()
    colors = ["#d62728" if i in leaders else "#1f77b4" for i in range(N)]
    src = ColumnDataSource(dict(x=xy[:, 0], y=xy[:, 1], c=colors,
                                label=[str(i + 1) for i in range(N)]))
    p.scatter("x", "y", size=24, color="c", source=src)
    p.text("x", "y", text="label", source=src, text_align="center",
           text_baseline="middle", text_color="white")
    return p


def write_figures(experiments: Experiments, out_dir: str | Path) -> list[Path]:
    """Write the paper's Figures 1–8 as standalone HTML files; return their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    d, u = experiments.directed, experiments.undirected
    pages = {
        "fig1_directed_graph.html": column(
            graph_figure(np.asarray(d.scenario.adjacency), "Directed graph (ours; red: V_l)"),
            Div(text="Arrow j → i: agent i receives from agent j.")),
        "fig2_undirected_graph.html": graph_figure(np.asarray(u.scenario.adjacency),
                                                   "Undirected graph (ours)"),
        "fig3_gains_directed.html": gains_figure(d, "Adaptive gains, directed topology"),
        "fig4_gains_undirected.html": gains_figure(u, "Adaptive gains, undirected, γ = 1"),
        "fig5_states_directed.html": gridplot(
            [relative_states_figures(d, "Directed"), ms_error_figures(d, "Directed")]),
        "fig6_states_undirected.html": gridplot(
            [relative_states_figures(u, "Undirected"), ms_error_figures(u, "Undirected")]),
        "fig7_8_gamma_comparison.html": gridplot(
            [gamma_comparison_figures(experiments.gamma_comparison)]),
    }
    written = []
    for name, layout in pages.items():
        path = out / name
        path.write_text(file_html(layout, INLINE, title=name.removesuffix(".html")))
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    """``python -m app.report DIR``: figures from the data of ``python -m engine reproduce``."""
    parser = argparse.ArgumentParser(
        prog="python -m app.report",
        description="Draw the Section 5 figures (standalone HTML) from the data written by "
                    "`python -m engine reproduce --out DIR`.")
    parser.add_argument("data_dir", help="directory written by `python -m engine reproduce`")
    parser.add_argument("--out", help="directory for the HTML figures (default: data_dir)")
    args = parser.parse_args(argv)
    try:
        experiments = load_experiments(args.data_dir)
        written = write_figures(experiments, args.out or args.data_dir)
    except (EngineError, OSError) as exc:
        print(f"error: {exc} (write the data first: python -m engine reproduce --out "
              f"{args.data_dir})", file=sys.stderr)
        return 2
    for path in written:
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
