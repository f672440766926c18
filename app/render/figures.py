"""Bokeh figures of the dashboard, each with its named ColumnDataSources.

Built once per session; afterwards only ``source.data`` changes (``app.render.plots`` computes it).
Every source has a ``name=`` so browser tests can read
``Bokeh.documents[0].get_model_by_name(NAME).data``. Many curves share ONE ``multi_line``
drawn with WebGL.
"""

from __future__ import annotations

from bokeh.core.properties import field
from bokeh.models import (
    ColumnDataSource,
    HoverTool,
    Label,
    LabelSet,
    LegendItem,
    Range1d,
    Span,
)
from bokeh.plotting import figure

from app.render import plot_trust, plots

__all__ = ["CI_HATCH", "TimeFigures", "assign", "hatched", "make_figure",
           "set_renderer_visible"]

TOOLS = "pan,wheel_zoom,box_zoom,reset,save"
CI_HATCH = "/"
HEIGHT = 270


def make_figure(*, y_label: str, x_label: str = "t", y_axis_type: str = "linear",
                x_range=None, height: int = HEIGHT, name: str | None = None, tools: str = TOOLS,
                webgl: bool = False):
    """A responsive figure on the 2-D canvas with the save tool and the project's defaults.

    Canvas, not WebGL: where WebGL is software-rendered (headless Chromium, many projectors'
    laptops without a GPU driver) each WebGL repaint is copied back from the GPU buffer, and
    one result update of the time plots cost about 5× the canvas's in the browser (the
    numbers are in RESULTS.md, app section).
    """
    kwargs = {}
    if x_range is not None:
        kwargs["x_range"] = x_range
    fig = figure(height=height, sizing_mode="stretch_width",
                 output_backend="webgl" if webgl else "canvas",
                 tools=tools, toolbar_location="above", y_axis_type=y_axis_type,
                 x_axis_label=x_label, y_axis_label=y_label, min_border_left=50,
                 name=name, **kwargs)
    fig.toolbar.logo = None
    fig.axis.axis_label_text_font_style = "normal"
    fig.title.text_font_size = "12px"
    return fig


def _source(name: str, data: dict) -> ColumnDataSource:
    return ColumnDataSource(data=data, name=name)


def _corner_label(fig, name: str) -> Label:
    label = Label(x=8, y=6, x_units="screen", y_units="screen", text="", name=name,
                  text_font_size="12px", text_color="#555555", background_fill_color="white",
                  background_fill_alpha=0.6)
    fig.add_layout(label)
    return label


def _ci_patches(fig, source: ColumnDataSource):
    """The 95 % intervals of the means: hatched and outlined, unlike the quantile bands
    (column ``hatch``: a preview's are outlined only, see ``hatched``)."""
    return fig.patches("xs", "ys", source=source, fill_color="color", fill_alpha=0.22,
                       hatch_pattern="hatch", hatch_color="color", hatch_alpha=0.55,
                       hatch_scale=8, line_color="color", line_alpha=0.7, line_width=0.8,
                       legend_label=plot_trust.CI_LABEL)


def _legend_below(fig) -> None:
    """The figure's legend under the plot, two entries a row."""
    legend = fig.legend[0]
    legend.update(location="center", orientation="horizontal", ncols=2, border_line_alpha=0.0,
                  label_height=14, glyph_height=14, margin=2, padding=4, spacing=0,
                  label_text_font_size="11px", background_fill_alpha=0.6)
    fig.add_layout(legend, "below")


def hatched(data: dict, final: bool) -> dict:
    """``data`` of a 95 % interval source with its ``hatch`` column: hatched for a final
    result only. The browser builds each hatch pattern anew on every paint, so a drag's
    previews (several a second) are drawn without it."""
    return {**data, "hatch": [CI_HATCH if final else " "] * len(data["xs"])}


def assign(source: ColumnDataSource, data: dict) -> bool:
    """``source.data = data`` unless it already holds these values; True if it was assigned.

    Every assignment is sent to the browser and repaints each figure drawing the source, so
    a delivery sends only what changed (e.g. the sample paths of a run's coarse ensemble are
    its first paths, the same values as in the full run's result).
    """
    if plots.same_data(source.data, data):
        return False
    source.data = data
    return True


def set_renderer_visible(fig, renderer, visible: bool) -> None:
    """Show or hide ``renderer`` and its legend entry (a hidden renderer's entry stays drawn)."""
    renderer.visible = visible
    for legend in fig.legend:
        for item in legend.items:
            if renderer in item.renderers:
                item.visible = visible


def _cursor() -> Span:
    return Span(location=0.0, dimension="height", line_color="#888888", line_dash="dashed",
                line_width=1.5, visible=False, name="time_cursor",
                level="overlay")  # a moved cursor repaints only the overlay canvas


class TimeFigures:
    """All the time-series figures and their sources for one session.

    ``relative_states`` (one figure per state component, built on demand as ``n`` changes),
    ``gains``, ``errors`` (log), ``effort``, ``comparison`` (log) and the ``agents`` snapshot.
    """

    def __init__(self):
        # A fixed time axis [0, T] shared by the time plots (set per result): a shared
        # DataRange1d would repaint every linked figure whenever any of them gets new data.
        self.x_range = Range1d(0.0, 10.0, reset_start=0.0, reset_end=10.0)
        self.cursors: list[Span] = []
        self.relative: list[tuple[object, ColumnDataSource, Span]] = []
        # (figure, the sources its y range fits, log axis): see fit_y_ranges
        self._y_fits: list[tuple[object, tuple[ColumnDataSource, ...], bool]] = []

        # what the plotted data belongs to (set before the plot sources in the same tick)
        self.run_info = _source("run_info", {"gamma": [], "noise_scale": [], "mu": [],
                                             "n_paths_done": [], "n_paths_used": [],
                                             "n_diverged": [], "complete": [],
                                             "generation": []})

        # adaptive gains c_i(t)
        self.gain_band = _source("gain_band", plots.empty_band())
        self.gain_mean = _source("gain_mean", plots.empty_lines(("agent",)))
        self.gain_sample = _source("gain_sample", plots.empty_lines(("agent",)))
        f = make_figure(y_label="cᵢ(t)", x_range=self.x_range, name="gains_figure",
                        webgl=False, height=HEIGHT + 24)
        f.y_range = Range1d(0.0, 1.0)
        self.gain_ci = _source("gain_ci", hatched(plots.empty_band(), True))
        self._y_fits.append((f, (self.gain_band, self.gain_ci, self.gain_mean,
                                 self.gain_sample), False))
        f.patches("xs", "ys", source=self.gain_band, fill_color="color", fill_alpha=0.15,
                  line_alpha=0.0, legend_label="10–90 % of paths")
        self.gain_ci_renderer = _ci_patches(f, self.gain_ci)
        mean_r = f.multi_line("xs", "ys", source=self.gain_mean, line_color="color",
                              line_width=2.5)
        f.multi_line("xs", "ys", source=self.gain_sample, line_color="color", line_width=1,
                     line_dash="dashed", line_alpha=0.8)
        f.add_tools(HoverTool(renderers=[mean_r], tooltips=[("", "@label"), ("t", "$x{0.00}"),
                                                            ("c", "$y{0.000}")],
                              line_policy="nearest"))
        _legend_below(f)
        self.gains = f
        self._add_cursor(f)

        # ensemble m.s. relative errors (log axis)
        self.error_band = _source("error_band", plots.empty_band())
        self.error_ci = _source("error_ci", hatched(plots.empty_band(), True))
        self.error_agents = _source("error_agents", plots.empty_lines(("agent", "component",
                                                                       "dash")))
        # the thick curves: the means, or the medians when the median switch is on
        self.error_totals = _source("error_totals", plots.empty_lines(("component",)))
        # the means drawn thin beside the medians (empty while the means are the thick curves)
        self.error_means = _source("error_means", plots.empty_lines(("component",)))
        self.error_exact = _source("error_exact", plots.empty_lines(("component",)))
        self.error_heavy = _source("error_heavy", {"x0": [], "x1": [], "color": [],
                                                   "label": [], "component": []})
        self.error_rate = _source("error_rate", {"x": [], "y": []})
        f = make_figure(y_label="E|xᵢₖ − x₀ₖ|²", y_axis_type="log", x_range=self.x_range,
                        name="errors_figure", height=HEIGHT + 80)
        # where a mean is set by a few paths: light strips behind everything (a strip spans
        # the plot's height and does not take part in the y range)
        heavy_r = f.vstrip(x0="x0", x1="x1", source=self.error_heavy, fill_color="#f2b134",
                           fill_alpha=0.14, line_alpha=0.0)
        f.patches("xs", "ys", source=self.error_band, fill_color="color", fill_alpha=0.12,
                  line_alpha=0.0, legend_label="10–90 % of paths")
        self.error_ci_renderer = _ci_patches(f, self.error_ci)
        f.multi_line("xs", "ys", source=self.error_agents, line_color="color", line_width=1,
                     line_alpha=0.55, line_dash="dash")
        means_r = f.multi_line("xs", "ys", source=self.error_means, line_color="color",
                               line_width=1.5, line_dash="dashed")
        tot_r = f.multi_line("xs", "ys", source=self.error_totals, line_color="color",
                             line_width=3, legend_field="label")
        exact_r = f.multi_line("xs", "ys", source=self.error_exact, line_color="color",
                               line_width=2.5, line_dash="dotted")
        self.error_rate_renderer = f.line(
            "x", "y", source=self.error_rate, line_color="#777777", line_width=2,
            line_dash="dashed", legend_label="slope e^(−δt) (Theorem 3.2)", visible=False)
        # one legend item per source (legend_field would put every renderer with a "label"
        # column into one item, which Bokeh refuses for different sources)
        for renderer in (means_r, exact_r, heavy_r):
            f.legend[0].items.append(LegendItem(label=field("label"), renderers=[renderer]))
        # An interval of a mean of squares may reach 0 (-∞ on this axis, drawn at LOG_FLOOR),
        # and one agent's error may start near 0 (an agent that starts where agent 0 does:
        # 1e-33 set the axis): the y range follows the sums, the thin lines run off the bottom.
        f.y_range = Range1d(1e-3, 1.0)
        self._y_fits.append((f, (self.error_band, self.error_totals, self.error_means,
                                 self.error_exact, self.error_rate), True))
        _legend_below(f)  # many entries: below the plot, not over the curves
        f.add_tools(HoverTool(renderers=[tot_r], tooltips=[("", "@label"), ("t", "$x{0.00}"),
                                                           ("value", "$y{0.00e}")],
                              line_policy="nearest"))
        # How many paths are behind the curves: a label in the plot (changing it repaints
        # this plot only; changing an HTML pane would re-lay out the whole page).
        self.errors_paths = _corner_label(f, name="errors_paths_label")
        self.errors = f
        self._add_cursor(f)

        # control effort |u_i(t)|
        self.effort_lines = _source("effort_lines", plots.empty_lines(("agent",)))
        f = make_figure(y_label="|uᵢ(t)|", y_axis_type="log", x_range=self.x_range,
                        name="effort_figure", webgl=False)
        f.y_range = Range1d(1e-3, 1.0)
        self._y_fits.append((f, (self.effort_lines,), True))
        f.multi_line("xs", "ys", source=self.effort_lines, line_color="color", line_width=1.5)
        self.effort = f
        self._add_cursor(f)

        # γ comparison (log axis)
        self.comparison_lines = _source("comparison_lines",
                                        plots.empty_lines(("gamma", "rate", "paths")))
        self.comparison_fits = _source("comparison_fits", plots.empty_lines(("gamma",)))
        f = make_figure(y_label="E|ϑ(t)|²", y_axis_type="log", name="comparison_figure",
                        height=320)
        self.comparison_curve_renderer = f.multi_line(
            "xs", "ys", source=self.comparison_lines, line_color="color", line_width=2.5,
            legend_field="label")
        # the fit lies on its curve: in the curve's colour and thinner it vanished under it
        self.comparison_fit_renderer = f.multi_line(
            "xs", "ys", source=self.comparison_fits, line_color="color", line_width=2,
            line_dash="dashed")
        legend = f.legend[0]
        legend.items.append(LegendItem(label=field("label"),
                                       renderers=[self.comparison_fit_renderer]))
        # spacing is also the gap between the columns (curves | their fits)
        legend.update(location="bottom_left", background_fill_alpha=0.6,
                      label_text_font_size="11px", label_height=14, glyph_height=14,
                      spacing=4, padding=6)
        self.comparison_hover = HoverTool(
            renderers=[self.comparison_curve_renderer], line_policy="nearest",
            tooltips=[("", "@label"), ("t", "$x{0.00}"), ("E|ϑ|²", "$y{0.00e}")])
        f.add_tools(self.comparison_hover)
        # the relative view: a line at 1, and undrawn points that centre its axis on 1
        self.comparison_unity = Span(location=1.0, dimension="width", line_color="#444444",
                                     line_dash="dotted", line_width=1.5, visible=False,
                                     name="comparison_unity")
        f.add_layout(self.comparison_unity)
        self.comparison_bounds = _source("comparison_bounds", {"x": [], "y": []})
        self.comparison_bounds_renderer = f.scatter("x", "y", source=self.comparison_bounds,
                                                    visible=False,
                                                    name="comparison_bounds_renderer")
        self.comparison = f

        # agents at one instant (the animation)
        self.agent_points = _source("agent_points", plots.empty_points())
        self.agent_trails = _source("agent_trails", plots.empty_lines(("agent",)))
        f = make_figure(y_label="xᵢ₂", x_label="xᵢ₁", name="agents_figure", height=320,
                        tools="pan,wheel_zoom,reset,save", x_range=Range1d(-1, 1),
                        webgl=False)
        f.y_range = Range1d(-1, 1)
        # the moving parts on the overlay canvas: a replay's frame repaints them, not the
        # axes and grids of the primary canvas (as the time cursors do)
        f.multi_line("xs", "ys", source=self.agent_trails, line_color="color", line_width=2,
                     line_alpha=0.5, level="overlay")
        f.scatter("x", "y", source=self.agent_points, fill_color="color", line_color="white",
                  size=16, level="overlay")
        f.add_layout(LabelSet(x="x", y="y", text="label", source=self.agent_points,
                              text_font_size="10px", text_color="white", text_align="center",
                              text_baseline="middle", level="overlay"))
        self.agents_time = _corner_label(f, name="agents_time_label")
        self.agents_time.level = "overlay"  # above the agents, as before
        self.agents = f

    def set_time_axis(self, t_end: float) -> None:
        """Show [0, t_end] on every time plot (no change, no repaint)."""
        t_end = float(t_end) if t_end and t_end > 0 else 1.0
        if self.x_range.reset_end != t_end:
            self.x_range.update(start=0.0, end=t_end, reset_start=0.0, reset_end=t_end)

    def fit_y_ranges(self) -> None:
        """Fit the gains' and errors' y axes to their sources' data (no change, no repaint).

        Set here, in the same document patch as the data, rather than by a DataRange1d in the
        browser: that fitted itself after the first paint and so painted each update twice.
        """
        for fig, sources, log in self._y_fits:
            bounds = plots.y_bounds([src.data for src in sources], log=log)
            if bounds is None:
                continue
            yr = fig.y_range
            if (yr.start, yr.end, yr.reset_start, yr.reset_end) != (*bounds, *bounds):
                yr.update(start=bounds[0], end=bounds[1], reset_start=bounds[0],
                          reset_end=bounds[1])

    def _add_cursor(self, fig) -> None:
        span = _cursor()
        fig.add_layout(span)
        self.cursors.append(span)

    # ------------------------------------------------------------------ relative states
    def ensure_components(self, n: int) -> bool:
        """Have one relative-state figure per state component; True if they were rebuilt."""
        if len(self.relative) == n:
            return False
        # keep the existing ones, add or drop at the end
        while len(self.relative) > n:
            fig, _src, span = self.relative.pop()
            self.cursors.remove(span)
            self._y_fits = [fit for fit in self._y_fits if fit[0] is not fig]
        while len(self.relative) < n:
            k = len(self.relative)
            src = _source(f"relative_states_x{k + 1}",
                          plots.empty_lines(("agent", "path", "alpha", "dash")))
            sub = plots._sub(k + 1)
            fig = make_figure(y_label=f"xᵢ{sub}(t) − x₀{sub}(t)", x_range=self.x_range,
                              name=f"relative_states_figure_x{k + 1}")
            fig.y_range = Range1d(-1.0, 1.0)
            self._y_fits.append((fig, (src,), False))
            fig.multi_line("xs", "ys", source=src, line_color="color", line_alpha="alpha",
                           line_width=1.5, line_dash="dash")
            span = _cursor()
            fig.add_layout(span)
            self.cursors.append(span)
            self.relative.append((fig, src, span))
        return True
