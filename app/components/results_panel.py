"""The time plots of the current run: relative states, m.s. errors, adaptive gains, effort.

Only the sources' ``.data`` change (``app.render.plots`` computes it), and only the sources whose
values changed (:func:`app.render.figures.assign`): each assignment is sent to the browser and
repaints the figures that draw it. When the plotted result is not of the current inputs (an
input is refused, the SARE has no solution, the run was refused or failed) the plots are
dimmed under a banner that says so; they are never passed off as the current scenario's.
"""

from __future__ import annotations

import panel as pn
import param
from panel.io.state import set_curdoc

import engine
from app.components.explain import explain
from app.components.one_walk import one_walk
from app.components.widgets import alert, callback, html_pane, set_alert
from app.render import plot_trust, plots
from app.render.figures import TimeFigures, assign, hatched, set_renderer_visible
from app.state.state import ExplorerState

__all__ = ["ResultsPanel"]

STALE_STYLE = {"opacity": "0.35", "filter": "grayscale(1)"}
# Explicit values, not {}: an emptied ``styles`` leaves the old inline style in the browser.
CURRENT_STYLE = {"opacity": "1", "filter": "none"}


def _after_this_tick():
    """``fn -> None`` running ``fn`` once the server's current callback has finished (with
    the document held: its changes go out in one message), or None outside a served session.
    """
    doc = pn.state.curdoc
    if doc is None or doc.session_context is None:
        return None

    def later(fn) -> None:
        def run() -> None:
            with set_curdoc(doc), one_walk(doc):
                fn()
        doc.add_next_tick_callback(run)

    return later


class ResultsPanel(pn.viewable.Viewer):
    """The four time plots with their captions, toggles and the stale-result banner."""

    state = param.ClassSelector(class_=ExplorerState)

    def __init__(self, state: ExplorerState, figs: TimeFigures, *, defer="auto", **params):
        """``defer(fn)`` runs ``fn`` once the current server callback is over ("auto": the
        session's next tick when served, None: at once)."""
        super().__init__(state=state, **params)
        self.figs = figs
        self.relative_column = pn.Column(sizing_mode="stretch_width", margin=0)
        # the current scenario's figures with the page: built on the loop by its first result,
        # they were new models and a walk of the page's graph before that result could show
        self._ensure_relative(state.scenario.n_states)
        self.errors_caption = html_pane("", css_classes=["errors-caption"], margin=(0, 10))
        self.gains_pane = pn.pane.Bokeh(figs.gains, sizing_mode="stretch_width")
        self.errors_pane = pn.pane.Bokeh(figs.errors, sizing_mode="stretch_width")
        self.effort_pane = pn.pane.Bokeh(figs.effort, sizing_mode="stretch_width")
        self.errors_ci_toggle = pn.widgets.Checkbox(label="95 % interval", value=True,
                                                    css_classes=["errors-ci-toggle"],
                                                    align="center")
        self.gains_ci_toggle = pn.widgets.Checkbox(label="95 % interval", value=True,
                                                   css_classes=["gains-ci-toggle"],
                                                   align="center")
        self.median_toggle = pn.widgets.Toggle(label="Median as the main curve", value=False,
                                               color="default", width=200, align="center",
                                               css_classes=["median-toggle"])
        self.heavy_alert = alert("warning", "heavy-tail-note")
        self.stale_alert = alert("warning", "stale-results")
        self._samples_of = None  # the result whose sample paths are drawn
        self._exact_key = None
        self._rate_txt = ""
        self._stale = None
        self._defer = _after_this_tick() if defer == "auto" else defer
        self._stale_pending = False
        self.median_toggle.param.watch(self._on_error_view, ["value"])
        self.errors_ci_toggle.param.watch(self._on_ci_toggle, ["value"])
        self.gains_ci_toggle.param.watch(self._on_ci_toggle, ["value"])
        state.param.watch(self._on_result, ["result"])
        state.param.watch(self._on_exact, ["exact_curves"])
        state.param.watch(self._on_stale, ["result", "scenario", "errors", "running",
                                           "run_error", "live"])
        self.plots_box = self._build_plots()
        self.layout = pn.Column(self.stale_alert, self.plots_box,
                                sizing_mode="stretch_width")
        self._on_ci_toggle()
        if state.result is not None:
            self._on_result()
        self._on_stale()

    def __panel__(self):
        return self.layout

    def _build_plots(self) -> pn.FlexBox:
        def block(key, *content):
            return pn.Column(explain(key), *content, sizing_mode="stretch_width",
                             css_classes=["plot-block", f"block-{key}"],
                             styles={"flex": "1 1 520px"}, min_width=380)

        return pn.FlexBox(
            block("relative", self.relative_column),
            block("errors", self.errors_caption, self.heavy_alert,
                  pn.Row(self.errors_ci_toggle, self.median_toggle, margin=(0, 10)),
                  self.errors_pane),
            block("gains", pn.Row(self.gains_ci_toggle, margin=(0, 10)), self.gains_pane),
            block("effort", self.effort_pane),
            sizing_mode="stretch_width", flex_wrap="wrap", css_classes=["plots-box"])

    # ---------------------------------------------------------------- current or not
    @callback
    def _on_stale(self, *events) -> None:
        # A moved slider first replaces the scenario (the plotted result is then of an earlier
        # one) and starts its run in the same server callback. Judged at once, the banner
        # would flash up and down (each show/hide re-lays out this part of the page, about
        # 0.3 s of the browser's time); judged once the callback is over, it shows only when
        # nothing of the current inputs is coming.
        if self._defer is None:
            self._show_stale()
        elif not self._stale_pending:
            self._stale_pending = True
            self._defer(self._deferred_stale)

    @callback
    def _deferred_stale(self) -> None:
        self._stale_pending = False
        self._show_stale()

    def _show_stale(self) -> None:
        s = self.state
        stale = s.result is not None and not s.result_is_current and not s.running
        if stale:
            kind, why = s.status()
            set_alert(self.stale_alert, "These plots belong to an earlier scenario, not to the "
                                        f"current inputs. {why}")
        elif self.stale_alert.visible:
            set_alert(self.stale_alert, "")
        if stale != self._stale:
            self._stale = stale
            self.plots_box.styles = STALE_STYLE if stale else CURRENT_STYLE

    # ---------------------------------------------------------------- drawing
    @callback
    def _on_result(self, *events) -> None:
        res = self.state.result
        if res is None:
            return
        figs = self.figs
        sc = res.scenario
        figs.run_info.data = {
            "gamma": [sc.gamma], "noise_scale": [sc.noise_scale], "mu": [sc.mu],
            "n_paths_done": [int(res.n_paths_done)], "n_paths_used": [int(res.n_paths_used)],
            "n_diverged": [int(res.n_diverged)], "complete": [bool(res.complete)],
            "generation": [int(self.state.runs.runner.generation)]}
        figs.set_time_axis(float(res.t[-1]) if len(res.t) else sc.T)
        rebuilt = self._ensure_relative(sc.n_states)
        # The recorded sample paths are complete in the first partial result of a run and the
        # same array in all later ones, and the coarse ensemble's are the full run's first
        # paths: equal by value, their four sources are neither recomputed nor sent.
        if rebuilt or not plots.same_samples(res, self._samples_of):
            self._samples_of = res
            for k, (_f, src, _c) in enumerate(figs.relative):
                assign(src, plots.relative_state_lines(res, k))
            assign(figs.gain_sample, plots.gain_sample_lines(res))
            assign(figs.effort_lines, plots.effort_lines(res))
        final = self._is_final(res)
        assign(figs.gain_band, plots.gain_bands(res))
        assign(figs.gain_ci, hatched(plot_trust.gain_ci_bands(res), final))
        assign(figs.gain_mean, plots.gain_mean_lines(res))
        assign(figs.error_band, plots.error_bands(res))
        assign(figs.error_agents, plots.error_agent_lines(res))
        self._draw_error_curves(res)
        findings = plot_trust.heavy_tails(res)
        assign(figs.error_ci, hatched(plot_trust.error_ci_bands(res, findings), final))
        assign(figs.error_heavy, plot_trust.heavy_stretches(res, findings))
        self._show_heavy_note(res, findings)
        self._draw_exact(res)
        delta = self._guaranteed_delta(sc)
        assign(figs.error_rate, plots.rate_guide(res, delta))
        set_renderer_visible(figs.errors, figs.error_rate_renderer, delta is not None)
        summary = plots.run_summary(res)
        state_txt = ("complete" if summary["complete"] else
                     "stopped" if summary["cancelled"] else "so far")
        self._rate_txt = (f" Theorem 3.2 guarantees δ = {delta:.3g}." if delta is not None else
                          " Theorem 3.2 does not apply here, so no rate is guaranteed.")
        paths_txt = (f'{summary["n_paths_used"]} paths ({state_txt}; '
                     f'{summary["n_diverged"]} diverged)')
        if figs.errors_paths.text != paths_txt:
            figs.errors_paths.text = paths_txt
        self._set_errors_caption()
        figs.fit_y_ranges()

    def _ensure_relative(self, n: int) -> bool:
        """One relative-state figure per state component, in the column; True if rebuilt."""
        rebuilt = self.figs.ensure_components(n) or len(self.relative_column) != n
        if rebuilt:
            self.relative_column.objects = [pn.pane.Bokeh(f, sizing_mode="stretch_width")
                                            for f, _s, _c in self.figs.relative]
        return rebuilt

    def _guaranteed_delta(self, scenario) -> float | None:
        s = self.state
        # the coarse ensemble differs from the current scenario only in its number of paths,
        # on which no theorem depends
        report = (s.report if scenario == s.scenario or scenario == s.preview_of(s.scenario)
                  else None)
        if report is None:
            # the graph's analysis reused when the graph is the same (a stale result's γ)
            graph = s.graph if scenario.adjacency is s.scenario.adjacency else None
            try:
                report = engine.check_theorems(scenario, graph=graph)
            except engine.EngineError:
                return None
        return report.delta if report.rate_guaranteed else None

    def _set_errors_caption(self) -> None:
        exact = (" Dotted: the exact curves of this linear closed loop (no simulation)."
                 if self._exact_key is not None else "")
        caption = f"The curves average the paths that did not diverge.{self._rate_txt}{exact}"
        if self.errors_caption.object != caption:
            self.errors_caption.object = caption

    def _draw_error_curves(self, res) -> None:
        """The thick curves (means, or medians with the switch on) and the thin means."""
        median = bool(self.median_toggle.value)
        assign(self.figs.error_totals, plot_trust.error_main_lines(res, median=median))
        assign(self.figs.error_means, plot_trust.error_mean_lines(res) if median else
               plots.empty_lines(("component",)))

    def _show_heavy_note(self, res, findings) -> None:
        # The note is an HTML pane: each change re-lays out the plots around it. So it is
        # shown once when a partial or coarse result first finds a heavy tail and otherwise
        # changes only with a final result (all paths of the current inputs, or stopped), not
        # with every coarse picture of a drag.
        final = self._is_final(res)
        text = plot_trust.heavy_tail_note(findings)
        if final or (text and not self.heavy_alert.visible):
            set_alert(self.heavy_alert, text)
        self.median_toggle.color = "warning" if findings else "default"

    def _is_final(self, res) -> bool:
        """All paths of the current inputs, or a stopped run: not a preview or a partial."""
        return bool(res.cancelled or (res.complete and res.scenario == self.state.scenario))

    def _draw_exact(self, res=None) -> None:
        res = self.state.result if res is None else res
        exact = self.state.exact_curves
        # the exact curves do not depend on the number of paths: those of a scenario are
        # also its coarse ensemble's
        key = (id(exact) if res is not None and exact is not None
               and res.scenario in (exact["scenario"], self.state.preview_of(exact["scenario"]))
               else None)
        if key == self._exact_key:
            return
        self._exact_key = key
        assign(self.figs.error_exact,
               plot_trust.exact_error_lines(exact["t"], exact["component_error"]) if key is not None
               else plots.empty_lines(("component",)))
        self._set_errors_caption()

    @callback
    def _on_exact(self, *events) -> None:
        self._draw_exact()
        self.figs.fit_y_ranges()

    @callback
    def _on_error_view(self, *events) -> None:
        if self.state.result is not None:
            self._draw_error_curves(self.state.result)
            self.figs.fit_y_ranges()

    @callback
    def _on_ci_toggle(self, *events) -> None:
        figs = self.figs
        set_renderer_visible(figs.errors, figs.error_ci_renderer,
                             bool(self.errors_ci_toggle.value))
        set_renderer_visible(figs.gains, figs.gain_ci_renderer, bool(self.gains_ci_toggle.value))
