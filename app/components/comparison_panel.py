"""The γ comparison: the current scenario run for every γ of a list, overlaid, with fitted rates.

Two views: the curves as they are (log axis, the fitted rate lines dashed in a darker shade),
or each curve divided by the first γ's (:mod:`app.render.plot_compare`), on a log axis centred on 1
with a line at 1, where a factor of 2 between γ values shows even when the curves span many
decades. The view is the page's own choice of picture, not part of the scenario.

It follows the current scenario (it reruns when anything but γ changes, on release of a
slider); when it is switched off, or the inputs are not runnable, what it still shows is
marked as belonging to an earlier scenario.
"""

from __future__ import annotations

import panel as pn
import param
from bokeh.models import DataRange1d

import engine
from app.components.explain import explain
from app.components.widgets import alert, callback, html_pane, set_alert
from app.render import plot_compare, plot_trust, plots
from app.render.figures import TimeFigures
from app.state.state import ExplorerState

__all__ = ["ComparisonPanel"]


class ComparisonPanel(pn.viewable.Viewer):
    """γ list, quantity, overlay plot and table of fitted against guaranteed rates."""

    state = param.ClassSelector(class_=ExplorerState)

    def __init__(self, state: ExplorerState, figs: TimeFigures, **params):
        super().__init__(state=state, **params)
        self.figs = figs
        self.compare_input = pn.widgets.TextInput.from_param(state.param.compare_gammas,
                                                             width=200,
                                                             css_classes=["compare-gammas"])
        self.compare_toggle = pn.widgets.Checkbox.from_param(state.param.compare_enabled,
                                                             align="end",
                                                             css_classes=["compare-enabled"])
        self.compare_progress = pn.indicators.Progress(value=0, max=100, active=False,
                                                       width=140, height=16, align="end",
                                                       css_classes=["compare-progress"])
        self.compare_quantity = pn.widgets.RadioButtonGroup(
            options=["E|ϑ|²", "x₁", "x₂"], value="E|ϑ|²", align="end",
            css_classes=["compare-quantity"])
        self.compare_quantity.param.watch(self._draw, "value")
        self.compare_view = pn.widgets.RadioButtonGroup(
            options=plot_compare.view_options(self._reference_gamma()), value="as_is",
            align="end", css_classes=["compare-view"])
        self.compare_view.param.watch(self._draw, "value")
        self.compare_table = html_pane("", css_classes=["compare-table"],
                                       sizing_mode="stretch_width", margin=(0, 10))
        self.compare_error = alert("danger", "compare-error")
        self.stale_alert = alert("warning", "comparison-stale")
        self.comparison_pane = pn.pane.Bokeh(figs.comparison, sizing_mode="stretch_width")
        state.param.watch(self._draw, ["comparison", "comparison_fits"])
        state.param.watch(self._on_status, ["compare_running", "compare_progress",
                                            "compare_error", "comparison_base", "scenario",
                                            "errors", "compare_enabled"])
        self._draw()
        self._on_status()

    def __panel__(self):
        return pn.Card(
            explain("comparison"),
            pn.Row(self.compare_input, self.compare_quantity, self.compare_view,
                   self.compare_toggle, self.compare_progress),
            self.compare_error, self.stale_alert, self.comparison_pane, self.compare_table,
            title="γ comparison", sizing_mode="stretch_width", css_classes=["comparison-card"])

    def _reference_gamma(self) -> float | None:
        """The γ the relative view divides by: the smallest γ drawn, else of the list typed."""
        try:
            gammas = plots.parse_gamma_list(self.state.compare_gammas, max_values=10 ** 6)
        except ValueError:
            gammas = ()
        return plot_compare.reference_gamma(self.state.comparison, gammas)

    @callback
    def _on_status(self, *events) -> None:
        s = self.state
        self.compare_progress.param.update(value=int(round(100 * s.compare_progress)),
                                           visible=bool(s.compare_running))
        set_alert(self.compare_error, s.compare_error)
        stale = bool(s.comparison) and not s.compare_running and not s.comparison_is_current
        why = ("the comparison is switched off" if not s.compare_enabled else
               "an input is not valid" if not s.runnable else
               "it has not been rerun for the current inputs yet")
        set_alert(self.stale_alert, f"These curves belong to an earlier scenario: {why}."
                  if stale else "")

    @callback
    def _draw(self, *events) -> None:
        s = self.state
        results, fits = s.comparison, s.comparison_fits
        n = next(iter(results.values())).scenario.n_states if results else 2
        wanted = ["E|ϑ|²"] + [f"x{plots._sub(k + 1)}" for k in range(n)]
        if list(self.compare_quantity.options) != wanted:
            self.compare_quantity.options = wanted
            if self.compare_quantity.value not in wanted:
                self.compare_quantity.value = "E|ϑ|²"
        choice = self.compare_quantity.value
        component = None if choice == "E|ϑ|²" else wanted.index(choice) - 1
        reference = self._reference_gamma()
        options = plot_compare.view_options(reference)
        if dict(self.compare_view.options) != options:
            self.compare_view.options = options  # same values: the choice is kept
        relative = self.compare_view.value == "relative"
        figs, fig = self.figs, self.figs.comparison
        empty_fits = plots.empty_lines(("gamma",))
        if relative:
            lines = plot_compare.relative_lines(results, fits, component)
            # fits hidden: as ratios they would be a second line on each ratio curve;
            # the rates are in the legend and the table
            fit_data = empty_fits
            bounds = plot_compare.relative_bounds(lines)
            ranged_on = [figs.comparison_bounds_renderer]
            label = plot_compare.ratio_label(component, reference)
            tip = f"ratio to γ = {reference:g}" if reference is not None else "ratio"
        else:
            lines = plot_compare.comparison_lines(results, fits, component)
            fit_data = (plot_compare.fit_lines(results, fits) if component is None
                        else empty_fits)
            bounds = {"x": [], "y": []}
            ranged_on = []  # every renderer: the curves and the fits
            label = ("E|ϑ(t)|²" if component is None else
                     f"Σᵢ E|xᵢ{plots._sub(component + 1)} − x₀{plots._sub(component + 1)}|²")
            tip = plot_compare.quantity_label(component)
        # the range's renderers first, then the data: the browser ranges on the new data
        if isinstance(fig.y_range, DataRange1d) and list(fig.y_range.renderers) != ranged_on:
            fig.y_range.renderers = ranged_on
        figs.comparison_bounds.data = bounds
        figs.comparison_lines.data = lines
        figs.comparison_fits.data = fit_data
        figs.comparison_unity.visible = relative
        fig.yaxis.axis_label = label
        # two columns: the curves, and beside each its fit (when it has one)
        n_rows = max(len(lines["xs"]), 1)
        for legend in fig.legend:
            if legend.nrows != n_rows:
                legend.nrows = n_rows
        figs.comparison_hover.update(tooltips=[("", "@label"), ("t", "$x{0.00}"),
                                               (tip, "$y{%.3g}")], formatters={"$y": "printf"})
        rows = []
        for g in sorted(results):
            res, fit = results[g], fits.get(g)
            rate = plot_trust.rate_text(fit)
            heavy = plot_trust.fit_heavy_fraction(res, fit)
            if heavy >= plot_trust.HEAVY_MIN_FRACTION:
                rate += (f' <span class="heavy-mark" title="E|ϑ|² is heavy-tailed on '
                         f'{100 * heavy:.0f} % of the fit window: the rate is biased and its '
                         'interval too narrow">heavy tail</span>')
            # the graph's analysis reused: without it every row re-analyses the graph
            graph = s.graph if res.scenario.adjacency is s.scenario.adjacency else None
            try:
                rep = engine.check_theorems(res.scenario, graph=graph)
                guarantee = (f"δ = {rep.delta:.3g} (Thm 3.2)" if rep.rate_guaranteed else
                             "none")
            except engine.EngineError:
                guarantee = "—"
            div = f", {res.n_diverged} diverged" if res.n_diverged else ""
            rows.append(f"<tr><td>γ = {g:g}</td><td>{rate}</td><td>{guarantee}</td>"
                        f"<td>{res.n_paths_used} paths{div}</td></tr>")
        self.compare_table.object = (
            '<table class="compare"><tr><th></th><th>fitted rate [95 % interval]</th>'
            "<th>guaranteed</th><th>behind it</th></tr>" + "".join(rows) + "</table>"
            if rows else "")
