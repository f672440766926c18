"""The run status line and its controls (Stop, Run again, New realisation, Check dt), and the
page's messages (notices, run errors, divergence, a failed view callback)."""

from __future__ import annotations

import functools
import html

import panel as pn
import param

from app.components.summary import FirstVisitHint, ResultSummary
from app.components.widgets import alert, callback, html_pane, set_alert
from app.state.jobs import CHECK_PATHS
from app.state.runner import result_cache
from app.state.state import ExplorerState

__all__ = ["StatusBar"]

WRAP_NARROW = "@media (max-width: 1200px) { :host { flex-wrap: wrap; } }"
RERUN_TIP = "Run all paths of the current inputs (after a stop, a preview or a failure)"
RERUN_DONE = ("Nothing to run again: the same inputs and seed give the same numbers. "
              "New realisation draws new Brownian paths")


class StatusBar(pn.viewable.Viewer):
    """What runs, for which inputs, and the buttons that act on it."""

    state = param.ClassSelector(class_=ExplorerState)

    def __init__(self, state: ExplorerState, **params):
        super().__init__(state=state, **params)
        self.progress = pn.indicators.Progress(value=0, max=100, active=False, width=160,
                                               height=18, align="center", bar_color="primary",
                                               css_classes=["run-progress"])
        self.status = html_pane("", css_classes=["run-status"], align="center", margin=(0, 10))
        self.stop_button = pn.widgets.Button(label="Stop", color="warning", width=80,
                                             align="center", css_classes=["stop-button"])
        self.rerun_button = pn.widgets.Button(label="Run again", width=100, align="center",
                                              css_classes=["rerun-button"],
                                              description=RERUN_TIP)
        self.reseed_button = pn.widgets.Button(
            label="New realisation", width=140, align="center", css_classes=["reseed-button"],
            description="Run again with the next seed: new Brownian paths (and new random "
                        "initial states, unless x(0) is given)")
        self.check_button = pn.widgets.Button(
            label="Check dt", width=110, align="center", css_classes=["check-dt-button"],
            description=f"Re-run {CHECK_PATHS} paths at dt and at dt/2 on the same Brownian "
                        "paths and compare")
        self.check_spinner = pn.indicators.LoadingSpinner(
            value=False, visible=False, size=22, align="center", color="primary",
            css_classes=["check-dt-spinner"])
        self.apply_scheme_button = pn.widgets.Button(label="", color="primary", visible=False,
                                                     align="center",
                                                     css_classes=["apply-scheme-button"])
        self.apply_dt_button = pn.widgets.Button(label="", color="primary", visible=False,
                                                 align="center", css_classes=["apply-dt-button"])
        self.stop_button.on_click(self._on_stop)
        self.rerun_button.on_click(self._on_rerun)
        self.reseed_button.on_click(self._on_reseed)
        self.check_button.on_click(self._on_check_click)
        self.apply_scheme_button.on_click(functools.partial(self._on_apply, "scheme"))
        self.apply_dt_button.on_click(functools.partial(self._on_apply, "dt"))
        self.check_alert = alert("info", "check-dt-alert")
        self.notice_alert = alert("info", "notice-alert")
        self.run_error_alert = alert("danger", "run-error")
        self.ui_error_alert = alert("danger", "ui-error")
        self.divergence_alert = alert("warning", "divergence-alert")
        self.summary = ResultSummary(state)
        self.hint = FirstVisitHint(sizing_mode="stretch_width", margin=(0, 10))
        state.param.watch(self._on_running, ["running", "progress", "compare_running",
                                             "compare_progress", "live", "result", "errors",
                                             "run_error", "scenario", "activity"])
        state.param.watch(self._on_messages, ["notice", "ui_error", "result", "scenario",
                                              "errors"])
        state.param.watch(self._on_check, ["step_check", "check_running", "check_error"])
        self._on_running()
        self._on_messages()
        self._on_check()

    def __panel__(self):
        # wraps in narrow windows only: at 1024 px one line pushed "Check dt" off-screen, and
        # where one line fits, a wrap coming and going with the text re-lays out the page
        # (the plots then stopped following a drag)
        row = pn.Row(self.progress, self.status, self.stop_button, self.rerun_button,
                     self.reseed_button, self.check_button, self.check_spinner,
                     self.apply_scheme_button, self.apply_dt_button,
                     sizing_mode="stretch_width", css_classes=["status-row"],
                     stylesheets=[WRAP_NARROW])
        return pn.Column(self.hint, row, self.summary, self.check_alert, self.notice_alert,
                         self.run_error_alert, self.ui_error_alert, self.divergence_alert,
                         sizing_mode="stretch_width", css_classes=["status-stack"])

    # ---------------------------------------------------------------- buttons
    @callback
    def _on_stop(self, event=None) -> None:
        self.state.stop()

    @callback
    def _on_rerun(self, event=None) -> None:
        self.state.rerun()

    @callback
    def _on_reseed(self, event=None) -> None:
        self.state.reseed()

    @callback
    def _on_check_click(self, event=None) -> None:
        self.state.check_dt()

    @callback
    def _on_apply(self, what, event=None) -> None:
        self.state.apply_step_suggestion(what)

    # ---------------------------------------------------------------- read-outs
    @callback
    def _on_running(self, *events) -> None:
        s = self.state
        running = bool(s.running)
        self.progress.param.update(value=int(round(100 * s.progress)) if running else
                                   (100 if s.result_is_current else 0),
                                   active=running and s.progress == 0)
        kind, text = s.status()
        if kind == "done" and result_cache.served(id(s), s.result):
            res = s.result
            text = (f"Done: {res.n_paths_done} paths, from the cache (run before "
                    f"in {res.elapsed:.2f} s)")
        markup = f'<span class="status-{kind}">{html.escape(text)}</span>'
        if self.status.object != markup:
            self.status.object = markup
        self.stop_button.disabled = not (running or s.compare_running)
        # the same inputs and seed give the same numbers: with all of them drawn, only a new
        # seed (New realisation) shows anything new
        settled = kind == "done" and s.result is not None and s.result.scenario == s.scenario
        self.reseed_button.disabled = not s.runnable
        self.rerun_button.param.update(
            disabled=not s.runnable or settled,
            description=RERUN_DONE if settled else RERUN_TIP)
        set_alert(self.run_error_alert, s.run_error if kind == "failed" and s.run_error else "")

    @callback
    def _on_messages(self, *events) -> None:
        s = self.state
        set_alert(self.notice_alert, s.notice)
        set_alert(self.ui_error_alert, s.ui_error)
        set_alert(self.divergence_alert, s.divergence_message())

    @callback
    def _on_check(self, *events) -> None:
        s = self.state
        running = bool(s.check_running)
        self.check_button.param.update(disabled=running,
                                       label="Checking dt…" if running else "Check dt")
        self.check_spinner.param.update(value=running, visible=running)
        check = s.step_check
        if s.check_error:
            set_alert(self.check_alert, s.check_error, "danger")
        elif check is not None:
            set_alert(self.check_alert, f"Step check ({check.scheme} scheme): {check.message}.",
                      "success" if check.ok else "warning")
        elif running:
            set_alert(self.check_alert,
                      f"Checking dt = {s.scenario.dt:g}: re-running {CHECK_PATHS} paths at dt "
                      "and at dt/2 on the same Brownian paths…", "info")
        else:
            set_alert(self.check_alert, "")
        scheme = check.suggested_scheme if check is not None else None
        dt = check.suggested_dt if check is not None else None
        self.apply_scheme_button.param.update(
            visible=bool(scheme), label=f"Use scheme '{scheme}'" if scheme else "")
        self.apply_dt_button.param.update(
            visible=bool(dt), label=f"Use dt = {dt:.1g}" if dt else "")
