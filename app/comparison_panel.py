"""The γ comparison: the current scenario run for every γ of a list, overlaid, with fitted rates.

It follows the current scenario (it reruns when anything but γ changes, on release of a
slider); when it is switched off, or the inputs are not runnable, what it still shows is
marked as belonging to an earlier scenario.
"""

from __future__ import annotations

import panel as pn
import param

import engine

from . import plot_trust, plots
from .explain import explain
from .figures import TimeFigures
from .state import ExplorerState
from .widgets import alert, callback, html_pane, set_alert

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
            pn.Row(self.compare_input, self.compare_quantity, self.compare_toggle,
                   self.compare_progress),
            self.compare_error, self.stale_alert, self.comparison_pane, self.compare_table,
            title="γ comparison", sizing_mode="stretch_width", css_classes=["comparison-card"])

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
        figs = self.figs
        figs.comparison_lines.data = plots.comparison_lines(results, fits, component)
        figs.comparison_fits.data = (plots.comparison_fit_lines(results, fits)
                                     if component is None else plots.empty_lines(("gamma",)))
        figs.comparison.yaxis.axis_label = (
            "E|ϑ(t)|²" if component is None else
            f"Σᵢ E|xᵢ{plots._sub(component + 1)} − x₀{plots._sub(component + 1)}|²")
        rows = []
        for g in sorted(results):
            res, fit = results[g], fits.get(g)
            rate = plot_trust.rate_text(fit)
            heavy = plot_trust.fit_heavy_fraction(res, fit)
            if heavy >= plot_trust.HEAVY_MIN_FRACTION:
                rate += (f' <span class="heavy-mark" title="E|ϑ|² is heavy-tailed on '
                         f'{100 * heavy:.0f} % of the fit window: the rate is biased and its '
                         'interval too narrow">heavy tail</span>')
            try:
                rep = engine.check_theorems(res.scenario)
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
