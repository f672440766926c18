"""The dashboard: ``create_app()`` builds one session's page from one ``ExplorerState``.

Layout: a FastListTemplate with presets, sliders, advanced settings and sharing in the sidebar;
the network editor, graph facts and theorem panel on top of the main area, then the plots, the γ
comparison and the "watch the agents converge" animation. Widgets write to the state; watchers
on the state redraw the views (sources' ``.data`` only). Heavy work never runs here: it runs in
the state's background runners, whose results arrive through the document's next-tick queue.
"""

from __future__ import annotations

import functools
import html
import io
import logging
from pathlib import Path

import numpy as np
import panel as pn
from panel.io.resources import CDN_DIST
from panel.io.state import set_curdoc
from panel.theme.fast import Fast

import engine

from . import plots, views
from .figures import TimeFigures, set_renderer_visible
from .network_editor import NetworkEditor, circular_positions
from .presets import load_presets
from .serving import LIMITS
from .sharing import QUERY_KEY, ShareError, decode_view, encode_view
from .state import CHECK_PATHS, SLIDER_FIELDS, ExplorerState, check_loadable, describe_error
from .text import as_markdown

log = logging.getLogger(__name__)

__all__ = ["Dashboard", "create_app"]

ASSETS = Path(__file__).resolve().parent.parent / "assets"
TITLE = "Adaptive consensus explorer"

#: Slider ranges (start, end, step); a loaded value outside widens the range.
SLIDER_RANGES = {
    "noise_scale": (0.0, 3.0, 0.05),
    "gamma": (0.0, 3.0, 0.05),
    "mu": (1.0, 5.0, 0.1),
    "k1": (0.1, 5.0, 0.1),
    "k2": (0.1, 5.0, 0.1),
}
FIELD_LABELS = {
    "A": "A", "B": "B", "C": "C", "adjacency": "graph", "c0": "c(0)", "x0": "x(0)",
    "T": "T", "dt": "dt", "n_paths": "paths", "seed": "seed", "scheme": "scheme",
    "protocol": "protocol", "noise": "noise model", "noise_scale": "noise intensity",
    "gamma": "γ", "mu": "μ", "k1": "k₁", "k2": "k₂", "record_every": "record every",
    "K": "K", "Gamma": "Γ", "P": "P", "x0_range": "x(0) range", "n_sample_paths": "sample paths",
}

EXPLAIN = {
    "relative": (
        "Relative states of sample paths",
        "Each agent's state minus agent 0's, one plot per state component (the paper's Figures "
        "6 and 8; agents are numbered from 0 as in the graph, so agent 0 is the paper's agent 1)."
        " Consensus means every curve goes to 0. Solid: the first recorded path; dashed: two more.",
        "x<sub>ik</sub>(t) − x<sub>0k</sub>(t),  dx<sub>i</sub> = (Ax<sub>i</sub> + "
        "Bu<sub>i</sub>)dt + Cx<sub>i</sub>dw"),
    "gains": (
        "Adaptive gains",
        "Each agent tunes its own coupling gain from what it sees of its neighbours; no one needs "
        "global information. Thick: mean over paths; shaded: 10–90 % of paths; hatched: the "
        "95 % interval of the mean; dashed: one path.",
        "ċ<sub>i</sub> = e<sup>γt</sup> ξ<sub>i</sub><sup>T</sup>Γξ<sub>i</sub>,  "
        "ξ<sub>i</sub> = Σ<sub>j</sub> w<sub>ij</sub>(x<sub>i</sub> − x<sub>j</sub>),  "
        "Γ = PBB<sup>T</sup>P"),
    "errors": (
        "Mean-square relative errors",
        "The ensemble average over the paths that did not diverge, on a log axis (the paper's "
        "m.s. plots). Thin: each agent; thick: summed over agents; shaded: 10–90 % of paths; "
        "hatched: the 95 % interval of the mean. Amber strips mark where a mean is set by a few "
        "paths (a heavy tail): read the median there. Where Theorem 3.2 applies, the dashed line "
        "shows its guaranteed slope e<sup>−δt</sup>; where the closed loop is linear, the dotted "
        "line is the exact curve.",
        "E|x<sub>ik</sub> − x<sub>0k</sub>|<sup>2</sup>,  δ = 1/λ<sub>max</sub>(P)"),
    "effort": (
        "Control effort",
        "How hard each agent pushes, along the first recorded path. Theorem 3.2 guarantees a "
        "bounded input for γ < 3/(2λ<sub>max</sub>(P)).",
        "|u<sub>i</sub>| = |c<sub>i</sub>Σ<sub>i</sub>Kξ<sub>i</sub>|,  K = −B<sup>T</sup>P,  "
        "Σ<sub>i</sub> = k<sub>1</sub>(k<sub>2</sub> + σ<sub>i</sub>/c<sub>i</sub>)<sup>μ</sup>"),
    "comparison": (
        "γ comparison",
        "The same scenario run for every γ in the list; the paper (Figures 9–10, γ = 0, 0.5, 1) "
        "reports faster convergence for larger γ, which makes the gains grow faster. Check it "
        "here: where the decay is set by a mode the input barely reaches (in the paper's example "
        "x<sub>1</sub>, A<sub>11</sub> = −0.5, so E|ϑ|<sup>2</sup> ~ e<sup>−t</sup>), every γ "
        "gives the same rate. Dashed: the exponential fit of E|ϑ|<sup>2</sup> over the last "
        "three quarters of the horizon, its rate in the legend and, with its 95 % interval "
        "(a jackknife over 20 groups of paths), in the table.",
        "E|ϑ(t)|<sup>2</sup> = E Σ<sub>i</sub>|x<sub>i</sub> − x̄|<sup>2</sup>  ≈  "
        "e<sup>a − rate·t</sup>,  or per component Σ<sub>i</sub>E|x<sub>ik</sub> − "
        "x<sub>0k</sub>|<sup>2</sup>"),
    "agents": (
        "Watch the agents converge",
        "One sample path replayed: every dot is an agent in its state plane, with a short trail. "
        "Press play; the dashed cursor in the plots above follows the same time.",
        "(x<sub>i1</sub>(t), x<sub>i2</sub>(t)),  i = 0 … N−1"),
}


def _read_css() -> str:
    try:
        return (ASSETS / "style.css").read_text()
    except OSError:
        return ""


#: The project's stylesheet; given to every HTML pane (each renders in its own shadow root).
CSS = _read_css()


def _html(obj: str = "", **kwargs) -> pn.pane.HTML:
    return pn.pane.HTML(obj, stylesheets=[CSS], **kwargs)


class OfflineFast(Fast):
    """Panel's Fast design without its Google Fonts link: the page must work offline."""

    _resources = {
        **{k: v for k, v in Fast._resources.items() if k != "font"},
        "js_modules": {**Fast._resources["js_modules"],
                       "fast-design": f"{CDN_DIST}bundled/fast/js/fast_design.js"},
    }


def _explain(key: str, extra=None) -> pn.pane.HTML:
    title, text, formula = EXPLAIN[key]
    body = (f'<div class="explain"><h3>{title}</h3><p>{text}</p>'
            f'<div class="formula">{formula}</div></div>')
    return _html(body, sizing_mode="stretch_width", margin=(0, 10),
                        css_classes=[f"explain-{key}"])


def _alert(kind: str, css: str, **kwargs) -> pn.pane.Alert:
    return pn.pane.Alert("", alert_type=kind, visible=False, css_classes=[css],
                         sizing_mode="stretch_width", margin=(4, 10), **kwargs)


def _set_alert(alert: pn.pane.Alert, text: str, kind: str | None = None) -> None:
    """Show plain ``text`` (escaped: it may quote user input) or hide the alert when empty;
    ``kind`` changes its type ("info", "success", "warning", "danger")."""
    # one update, so the browser re-lays out once (text and visibility together)
    changes = {"object": as_markdown(text) if text else "", "visible": bool(text)}
    if kind is not None:
        changes["alert_type"] = kind
    alert.param.update(**changes)


def _safe(method):
    """Run a callback; show a plain message instead of raising into the server."""
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except Exception as exc:  # a callback must never break the session
            log.warning("dashboard callback %s failed: %s: %s", method.__name__,
                        type(exc).__name__, exc)
            log.debug("details", exc_info=True)
            try:
                self.state.run_error = describe_error(exc)[1]
            except Exception:  # pragma: no cover - the state itself is broken
                pass
    return wrapper




def _session_schedule():
    """``doc.add_next_tick_callback`` for a served session, None elsewhere (direct calls)."""
    doc = pn.state.curdoc
    if doc is None or doc.session_context is None:
        return None

    def schedule(fn):
        def callback():
            with set_curdoc(doc), pn.io.hold(doc):
                fn()
        doc.add_next_tick_callback(callback)

    return schedule


def _initial_view():
    """(scenario, positions, γ list, message) from the ``?s=`` query of the request."""
    try:
        args = pn.state.session_args or {}
    except Exception:  # not served
        args = {}
    raw = args.get(QUERY_KEY) if isinstance(args, dict) else None
    if not raw:
        return None, None, None, ""
    value = raw[0] if isinstance(raw, (list, tuple)) else raw
    try:
        scenario, positions, gammas = decode_view(value)
        check_loadable(scenario)
    except (ShareError, engine.EngineError) as exc:
        reason = describe_error(exc)[1] if isinstance(exc, engine.EngineError) else str(exc)
        return None, None, None, (f"The shared link could not be opened: {reason} Showing the "
                                  "default scenario instead.")
    return scenario, positions, gammas, "Scenario restored from the link."


class Dashboard:
    """One session's page: the state, the figures, the widgets and their wiring."""

    def __init__(self, scenario: engine.Scenario | None = None, *, positions=None,
                 compare_gammas: str | None = None, schedule="auto", served: bool | None = None):
        self.served = bool(pn.state.curdoc is not None and pn.state.curdoc.session_context
                           is not None) if served is None else served
        notice = ""
        if scenario is None and self.served:
            scenario, positions, compare_gammas, notice = _initial_view()
        self.presets = load_presets()
        preset_key = ""
        if scenario is None:
            preset_key = "paper_directed"
            scenario = self.presets[preset_key].build()
        if schedule == "auto":
            schedule = _session_schedule()
        state_kwargs = {}
        if compare_gammas is not None:
            state_kwargs["compare_gammas"] = compare_gammas
        if positions is not None:
            state_kwargs["positions"] = np.asarray(positions, dtype=float)
        self.state = ExplorerState(scenario, schedule=schedule, **state_kwargs)
        if preset_key:
            p = self.presets[preset_key]
            self.state.param.update(preset_key=p.key, preset_title=p.label,
                                    preset_description=p.explanation)
        if notice:
            self.state.notice = notice
        self._syncing = False
        # Set while a slider's own event writes the state, so the state is not echoed back
        # into the widget: a coalesced message can carry a newer ``value`` and an older
        # ``value_throttled``, and echoing the older one would undo the user's last move.
        self._from_slider = False
        self._url_ready = False
        self._samples_key = None
        self._rate_txt = ""
        self.figs = TimeFigures()
        self._build_widgets()
        self._build_layout()
        self._wire()
        self._draw_everything()
        if self.served:
            pn.state.on_session_destroyed(self._on_destroyed)
            pn.state.onload(self._on_load)

    # ================================================================ widgets
    def _build_widgets(self) -> None:
        s = self.state
        # ---------------------------------------------------------- presets
        self.preset_buttons = []
        for key, preset in self.presets.items():
            b = pn.widgets.Button(label=preset.label, description=preset.explanation,
                                  color="primary" if key.startswith("paper") else "default",
                                  sizing_mode="stretch_width", css_classes=[f"preset-{key}"],
                                  margin=(3, 5))
            b.on_click(functools.partial(self._on_preset, key))
            self.preset_buttons.append(b)
        self.preset_info = _html("", css_classes=["preset-info"],
                                        sizing_mode="stretch_width", margin=(0, 10))
        # ---------------------------------------------------------- sliders
        self.sliders: dict[str, pn.widgets.FloatSlider] = {}
        for name in SLIDER_FIELDS:
            start, end, step = SLIDER_RANGES[name]
            value = float(getattr(s, name))
            w = pn.widgets.FloatSlider(
                label=s.param[name].label, start=min(start, value), end=max(end, value),
                step=step, value=value, sizing_mode="stretch_width",
                css_classes=[f"slider-{name}"], format="0[.]00")
            w.param.watch(functools.partial(self._on_slider_value, name), "value")
            w.param.watch(functools.partial(self._on_slider_throttled, name), "value_throttled")
            self.sliders[name] = w
        self.live_note = _html("", css_classes=["live-note"], margin=(0, 10))
        # ---------------------------------------------------------- advanced
        p = s.param
        self.c0_input = pn.widgets.FloatInput.from_param(p.c0, step=0.1, css_classes=["input-c0"])
        self.T_input = pn.widgets.FloatInput.from_param(p.T, step=1.0, css_classes=["input-T"])
        self.dt_input = pn.widgets.FloatInput.from_param(p.dt, step=1e-4, format="0.[000000]",
                                                         css_classes=["input-dt"])
        self.paths_input = pn.widgets.IntInput.from_param(p.n_paths, step=10,
                                                          css_classes=["input-paths"])
        self.seed_input = pn.widgets.IntInput.from_param(p.seed, css_classes=["input-seed"])
        self.scheme_select = pn.widgets.Select.from_param(p.scheme, css_classes=["input-scheme"])
        self.protocol_select = pn.widgets.Select.from_param(p.protocol,
                                                            css_classes=["input-protocol"])
        self.noise_select = pn.widgets.Select.from_param(p.noise, css_classes=["input-noise"])
        for w in (self.c0_input, self.T_input, self.dt_input, self.paths_input, self.seed_input,
                  self.scheme_select, self.protocol_select, self.noise_select):
            w.sizing_mode = "stretch_width"
        self.matrix_inputs = {}
        self.matrix_errors = {}
        hints = {"A": "A (n×n): rows split by ';'", "B": "B (n×m)",
                 "C": "C (n×n), noise diffusion"}
        for name in ("A", "B", "C"):
            w = pn.widgets.TextInput.from_param(p[f"{name}_text"], label=hints[name],
                                                sizing_mode="stretch_width",
                                                css_classes=[f"matrix-{name}"])
            self.matrix_inputs[name] = w
            self.matrix_errors[name] = _alert("danger", f"matrix-error-{name}")
        self.advanced_error = _alert("danger", "advanced-error")
        self.protocol_help = _html("", css_classes=["protocol-help"], margin=(0, 10))
        # ---------------------------------------------------------- share / export
        self.link_box = pn.widgets.TextInput(label="Link to this view", value="", disabled=False,
                                             sizing_mode="stretch_width",
                                             css_classes=["share-link"])
        self.download_scenario = pn.widgets.FileDownload(
            callback=self._scenario_file, filename="scenario.json", label="Scenario JSON",
            color="default", sizing_mode="stretch_width", css_classes=["download-scenario"])
        self.download_csv = pn.widgets.FileDownload(
            callback=self._results_file, filename="results.csv", label="Results CSV",
            color="default", sizing_mode="stretch_width", css_classes=["download-csv"])
        # chunked upload with a size cap checked in the browser (and again on the server):
        # a plain FileInput sends the file in one websocket message, and one over Bokeh's
        # message limit closes the connection without a word
        self.upload = pn.widgets.FileDropper(
            accepted_filetypes=[".json", "application/json"], multiple=False,
            max_file_size=f"{int(LIMITS.upload_mb * 1000)}KB", chunk_size=1_000_000,
            sizing_mode="stretch_width", css_classes=["upload-scenario"])
        self._uploaded: dict = {}
        self.upload.param.watch(self._on_upload, "value")
        self.upload_error = _alert("danger", "upload-error")
        # ---------------------------------------------------------- run status
        self.progress = pn.indicators.Progress(value=0, max=100, active=False, width=160,
                                               height=18, align="center", bar_color="primary",
                                               css_classes=["run-progress"])
        self.status = _html("", css_classes=["run-status"], align="center",
                                   margin=(0, 10))
        self.stop_button = pn.widgets.Button(label="Stop", color="warning", width=80,
                                             align="center", css_classes=["stop-button"])
        self.stop_button.on_click(self._on_stop)
        self.rerun_button = pn.widgets.Button(label="Run again", color="default",
                                              width=100, align="center",
                                              css_classes=["rerun-button"])
        self.rerun_button.on_click(self._on_rerun)
        # the dt check (engine.check_step, in the state's background runner) and its advice
        self.check_button = pn.widgets.Button(
            label="Check dt", color="default", width=110, align="center",
            description=f"Re-run {CHECK_PATHS} paths at dt and at dt/2 on the same Brownian "
                        "paths and compare", css_classes=["check-dt-button"])
        self.check_button.on_click(self._on_check_click)
        self.check_spinner = pn.indicators.LoadingSpinner(
            value=False, visible=False, size=22, align="center", color="primary",
            css_classes=["check-dt-spinner"])
        self.apply_scheme_button = pn.widgets.Button(
            label="", color="primary", visible=False, align="center",
            css_classes=["apply-scheme-button"])
        self.apply_scheme_button.on_click(functools.partial(self._on_apply, "scheme"))
        self.apply_dt_button = pn.widgets.Button(
            label="", color="primary", visible=False, align="center",
            css_classes=["apply-dt-button"])
        self.apply_dt_button.on_click(functools.partial(self._on_apply, "dt"))
        self.check_alert = _alert("info", "check-dt-alert")
        self.notice_alert = _alert("info", "notice-alert")
        self.run_error_alert = _alert("danger", "run-error")
        self.divergence_alert = _alert("warning", "divergence-alert")
        self.input_error_alert = _alert("danger", "input-error")
        # ---------------------------------------------------------- graph
        self.editor = NetworkEditor(
            weights=np.asarray(s.weights, dtype=float),
            positions=(s.positions if s.positions is not None
                       else circular_positions(len(s.weights))),
            directed=not np.allclose(s.weights, np.asarray(s.weights).T))
        self.graph_select = pn.widgets.Select(
            label="Graph preset", options=list(engine.presets.GRAPHS), width=190,
            css_classes=["graph-preset"])
        self.graph_n = pn.widgets.IntInput(label="N agents", value=6, start=3, end=30, width=90,
                                           css_classes=["graph-n"])
        self.graph_apply = pn.widgets.Button(label="Use this graph", color="primary",
                                             width=130, align="end",
                                             css_classes=["graph-apply"])
        self.graph_apply.on_click(self._on_graph_preset)
        self.graph_facts = _html("", css_classes=["graph-facts-pane"],
                                        sizing_mode="stretch_width", margin=(0, 10))
        self.graph_error = _alert("danger", "graph-error")
        self.agent_key = _html("", css_classes=["agent-key"], sizing_mode="stretch_width",
                                      margin=(0, 10))
        # ---------------------------------------------------------- theorems
        self.theorem_pane = _html("", css_classes=["theorem-panel"],
                                         sizing_mode="stretch_width", margin=(0, 10))
        self.no_theorem_alert = _alert("warning", "no-theorem-alert")
        # ---------------------------------------------------------- plots
        self.relative_column = pn.Column(sizing_mode="stretch_width", margin=0)
        self.errors_caption = _html("", css_classes=["errors-caption"], margin=(0, 10))
        self.paths_caption = _html("", css_classes=["paths-caption"], margin=(0, 10))
        self.gains_pane = pn.pane.Bokeh(self.figs.gains, sizing_mode="stretch_width")
        self.errors_pane = pn.pane.Bokeh(self.figs.errors, sizing_mode="stretch_width")
        # how far to trust the means (docs/TRUST.md)
        self.errors_ci_toggle = pn.widgets.Checkbox(label="95 % interval", value=True,
                                                    css_classes=["errors-ci-toggle"],
                                                    align="center")
        self.gains_ci_toggle = pn.widgets.Checkbox(label="95 % interval", value=True,
                                                   css_classes=["gains-ci-toggle"],
                                                   align="center")
        self.median_toggle = pn.widgets.Toggle(label="Median as the main curve", value=False,
                                               color="default", width=200,
                                               align="center", css_classes=["median-toggle"])
        self.heavy_alert = _alert("warning", "heavy-tail-note")
        self._exact_key = None
        self.effort_pane = pn.pane.Bokeh(self.figs.effort, sizing_mode="stretch_width")
        # ---------------------------------------------------------- comparison
        self.compare_input = pn.widgets.TextInput.from_param(
            s.param.compare_gammas, width=200, css_classes=["compare-gammas"])
        self.compare_toggle = pn.widgets.Checkbox.from_param(
            s.param.compare_enabled, align="end", css_classes=["compare-enabled"])
        self.compare_progress = pn.indicators.Progress(value=0, max=100, active=False, width=140,
                                                       height=16, align="end",
                                                       css_classes=["compare-progress"])
        self.compare_quantity = pn.widgets.RadioButtonGroup(
            options=["E|ϑ|²", "x₁", "x₂"], value="E|ϑ|²", align="end",
            css_classes=["compare-quantity"])
        self.compare_quantity.param.watch(self._on_comparison, "value")
        self.compare_table = _html("", css_classes=["compare-table"],
                                          sizing_mode="stretch_width", margin=(0, 10))
        self.compare_error = _alert("danger", "compare-error")
        self.comparison_pane = pn.pane.Bokeh(self.figs.comparison, sizing_mode="stretch_width")
        # ---------------------------------------------------------- animation
        self.player = pn.widgets.Player(start=0, end=1, value=0, interval=40, step=2,
                                        loop_policy="once", show_loop_controls=False,
                                        show_value=False, width=420,
                                        css_classes=["agents-player"])
        self.player.param.watch(self._on_player, "value")
        self.agents_pane = pn.pane.Bokeh(self.figs.agents, sizing_mode="stretch_width")
        # carries the run_info source (what the plotted data belongs to) into the document
        self.figs.agents.renderers[0].tags = [self.figs.run_info]

    # ================================================================ layout
    def _build_layout(self) -> None:
        sidebar = [
            _html("<h3>Presets</h3>", margin=(0, 10)),
            pn.Column(*self.preset_buttons, sizing_mode="stretch_width",
                      css_classes=["preset-list"]),
            self.preset_info,
            _html("<h3>Protocol</h3>", margin=(0, 10)),
            *self.sliders.values(),
            self.live_note,
            pn.Card(
                self.protocol_select, self.protocol_help, self.c0_input, self.T_input,
                self.dt_input, self.paths_input, self.seed_input, self.scheme_select,
                self.noise_select,
                _html("<b>Agent dynamics</b> (entries split by spaces, rows by ';')",
                             margin=(8, 10, 0, 10)),
                self.matrix_inputs["A"], self.matrix_errors["A"],
                self.matrix_inputs["B"], self.matrix_errors["B"],
                self.matrix_inputs["C"], self.matrix_errors["C"],
                self.advanced_error,
                title="Advanced", collapsed=True, sizing_mode="stretch_width",
                css_classes=["advanced-card"]),
            pn.Card(
                self.link_box,
                pn.Row(self.download_scenario, self.download_csv, sizing_mode="stretch_width"),
                _html("<small>Open a scenario file:</small>", margin=(4, 10, 0, 10)),
                self.upload, self.upload_error,
                title="Share & export", collapsed=False, sizing_mode="stretch_width",
                css_classes=["share-card"]),
        ]
        status_row = pn.Row(self.progress, self.status, self.stop_button, self.rerun_button,
                            self.check_button, self.check_spinner, self.apply_scheme_button,
                            self.apply_dt_button, sizing_mode="stretch_width",
                            css_classes=["status-row"])
        graph_card = pn.Card(
            self.editor,
            pn.Row(self.graph_select, self.graph_n, self.graph_apply),
            self.graph_facts, self.graph_error,
            title="Communication graph (edit it: add edge / delete modes)",
            sizing_mode="stretch_width", css_classes=["graph-card"], collapsible=False,
            styles={"flex": "1 1 500px"}, min_width=420)
        theorem_card = pn.Card(
            self.no_theorem_alert, self.theorem_pane,
            title="Which theorem applies?", sizing_mode="stretch_width",
            css_classes=["theorem-card"], collapsible=False,
            styles={"flex": "1 1 360px"}, min_width=320)
        top = pn.FlexBox(graph_card, theorem_card, sizing_mode="stretch_width",
                         flex_wrap="wrap", css_classes=["top-row"])

        def block(key, *content):
            return pn.Column(_explain(key), *content, sizing_mode="stretch_width",
                             css_classes=["plot-block", f"block-{key}"],
                             styles={"flex": "1 1 520px"}, min_width=380)

        plots_box = pn.FlexBox(
            block("relative", self.agent_key, self.relative_column),
            block("errors", self.errors_caption, self.heavy_alert,
                  pn.Row(self.errors_ci_toggle, self.median_toggle, margin=(0, 10)),
                  self.errors_pane),
            block("gains", pn.Row(self.gains_ci_toggle, margin=(0, 10)), self.gains_pane),
            block("effort", self.effort_pane),
            sizing_mode="stretch_width", flex_wrap="wrap", css_classes=["plots-box"])
        comparison_card = pn.Card(
            _explain("comparison"),
            pn.Row(self.compare_input, self.compare_quantity, self.compare_toggle,
                   self.compare_progress),
            self.compare_error, self.comparison_pane, self.compare_table,
            title="γ comparison", sizing_mode="stretch_width", css_classes=["comparison-card"])
        agents_card = pn.Card(
            _explain("agents"), self.player, self.agents_pane,
            title="Watch the agents converge", sizing_mode="stretch_width",
            css_classes=["agents-card"])
        # Separate roots in the template, not one Column: a change that re-lays out one root
        # (an HTML pane's new text does) then repaints only that root's plots, not every plot
        # of the page.
        self.main_items = [
            status_row, self.check_alert, self.notice_alert, self.run_error_alert,
            self.divergence_alert,
            self.input_error_alert, top, plots_box, comparison_card, agents_card]
        self.main = pn.Column(*self.main_items, sizing_mode="stretch_width")  # for notebooks
        self.template = pn.template.FastListTemplate(
            title=TITLE, sidebar=sidebar, main=self.main_items, sidebar_width=300,
            main_layout=None,
            theme_toggle=True, accent="#1f77b4", header_background="#1f4e79",
            raw_css=[CSS], main_max_width="", collapsed_sidebar=False, design=OfflineFast,
            font="system-ui, -apple-system, 'Segoe UI', Roboto, 'Helvetica Neue', Arial, "
                 "sans-serif")

    # ================================================================ wiring
    def _wire(self) -> None:
        s = self.state
        s.param.watch(self._on_result, ["result"])
        s.param.watch(self._on_comparison, ["comparison", "comparison_fits"])
        s.param.watch(self._on_report, ["report", "preview_report", "preview_values"])
        s.param.watch(self._on_graph, ["graph", "graph_error"])
        s.param.watch(self._on_errors, ["field_errors"])
        s.param.watch(self._on_messages, ["run_error", "notice", "upload_error",
                                          "compare_error", "theorem_error"])
        s.param.watch(self._on_running, ["running", "progress", "compare_running",
                                         "compare_progress"])
        s.param.watch(self._on_scenario, ["scenario"])
        s.param.watch(self._on_state_weights, ["weights"])
        s.param.watch(self._on_url_inputs, ["positions", "compare_gammas"])
        s.param.watch(self._on_preset_info, ["preset_title", "preset_description"])
        for name in SLIDER_FIELDS:
            s.param.watch(functools.partial(self._on_state_slider, name), [name])
        s.param.watch(self._on_protocol, ["protocol"])
        s.param.watch(self._on_check, ["step_check", "check_running", "check_error"])
        s.param.watch(self._on_exact, ["exact_curves"])
        self.median_toggle.param.watch(self._on_error_view, ["value"])
        self.errors_ci_toggle.param.watch(self._on_ci_toggle, ["value"])
        self.gains_ci_toggle.param.watch(self._on_ci_toggle, ["value"])
        self.editor.param.watch(self._on_editor_weights, ["weights"])
        self.editor.param.watch(self._on_editor_positions, ["positions"])

    def _draw_everything(self) -> None:
        self._on_preset_info()
        self._on_protocol()
        self._on_scenario()
        self._on_graph()
        self._on_report()
        self._on_errors()
        self._on_messages()
        self._on_running()
        self._on_check()
        self._on_ci_toggle()
        if self.state.result is not None:
            self._on_result()
        if self.state.comparison:
            self._on_comparison()

    # ================================================================ callbacks: inputs
    @_safe
    def _on_slider_value(self, name, event) -> None:
        if self._syncing:
            return
        self._from_slider = True
        try:
            if self.state.is_small:
                setattr(self.state, name, float(event.new))
            else:
                self.state.preview(**{name: float(event.new)})
        finally:
            self._from_slider = False

    @_safe
    def _on_slider_throttled(self, name, event) -> None:
        if self._syncing or event.new is None:
            return
        self._from_slider = True
        try:
            setattr(self.state, name, float(event.new))
        finally:
            self._from_slider = False

    @_safe
    def _on_state_slider(self, name, event) -> None:
        w = self.sliders[name]
        value = float(event.new)
        if w.value == value or self._from_slider:
            return
        self._syncing = True
        try:
            w.param.update(start=min(w.start, value), end=max(w.end, value), value=value)
        finally:
            self._syncing = False

    @_safe
    def _on_preset(self, key, event=None) -> None:
        preset = self.presets[key]
        scenario = preset.build()
        self.state.notice = ""
        self.state.load_scenario(scenario, title=preset.label, description=preset.explanation,
                                 key=key, compare_gammas=preset.compare_gammas)

    @_safe
    def _on_graph_preset(self, event=None) -> None:
        name = self.graph_select.value
        W = np.asarray(engine.presets.GRAPHS[name](int(self.graph_n.value)), dtype=float)
        self.editor.set_graph(W, positions=circular_positions(len(W)),
                              directed=not np.allclose(W, W.T))

    @_safe
    def _on_editor_weights(self, event) -> None:
        W = np.array(event.new, dtype=float)
        if self.state.weights is not None and np.array_equal(W, self.state.weights):
            return
        self.state.weights = W

    @_safe
    def _on_editor_positions(self, event) -> None:
        P = np.array(event.new, dtype=float)
        cur = self.state.positions
        if cur is not None and np.shape(cur) == P.shape and np.allclose(cur, P):
            return
        self.state.positions = P

    @_safe
    def _on_state_weights(self, event) -> None:
        W = np.asarray(event.new, dtype=float)
        if np.array_equal(W, self.editor.weights):
            return
        P = self.state.positions
        if P is None or len(P) != len(W):
            P = circular_positions(len(W))
        self.editor.set_graph(W, positions=P, directed=not np.allclose(W, W.T))

    @_safe
    def _on_upload(self, event) -> None:
        # the drop zone changes its value dict in place (earlier files stay in it, a removed
        # file triggers too): load what arrived since the last call
        files = event.new or {}
        fresh = [v for k, v in files.items() if self._uploaded.get(k) is not v]
        self._uploaded = dict(files)
        if fresh:
            self.state.load_json(fresh[-1])

    @_safe
    def _on_stop(self, event=None) -> None:
        self.state.stop()

    @_safe
    def _on_rerun(self, event=None) -> None:
        self.state.rerun()

    # ================================================================ callbacks: outputs
    @_safe
    def _on_preset_info(self, *events) -> None:
        s = self.state
        if s.preset_title:
            title, text = html.escape(s.preset_title), html.escape(s.preset_description)
            self.preset_info.object = (f'<div class="preset-current"><b>{title}</b><br>{text}'
                                       "</div>")
        else:
            self.preset_info.object = ""

    @_safe
    def _on_protocol(self, *events) -> None:
        proto = engine.PROTOCOLS.get(self.state.protocol)
        self.protocol_help.object = (f"<small>Σ<sub>i</sub> = {html.escape(proto.sigma_gain)}. "
                                     f"{html.escape(proto.description)}</small>" if proto else "")

    @_safe
    def _on_scenario(self, *events) -> None:
        s = self.state
        sc = s.scenario
        if sc is None:
            return
        work = sc.n_paths * sc.n_steps
        if s.is_small:
            self.live_note.object = ("<small>Small run: the plots follow the sliders while you "
                                     "drag.</small>")
        else:
            self.live_note.object = (f"<small>{sc.n_paths} paths × {sc.n_steps} steps "
                                     f"({work:.1e}): the theorem panel follows the sliders, the "
                                     "simulation reruns when you release them.</small>")
        self._update_url()

    @_safe
    def _on_url_inputs(self, *events) -> None:
        self._update_url()

    @_safe
    def _on_report(self, *events) -> None:
        s = self.state
        preview = s.preview_report is not None
        report = s.preview_report if preview else s.report
        gamma = s.preview_values.get("gamma", s.gamma) if preview else s.gamma
        text = views.theorem_html(report, gamma=gamma)
        if self.theorem_pane.object != text:
            self.theorem_pane.object = text
        if report is not None and not report.applicable:
            why = ("the SARE has no positive definite solution, so the protocol's gains cannot "
                   "be designed" if not report.sare_ok else
                   "some hypothesis fails (see the ✗ below)")
            _set_alert(self.no_theorem_alert,
                       f"No theorem of the paper covers this scenario: {why}. The simulation "
                       "still runs, but consensus is not guaranteed.")
        elif report is None and s.theorem_error:
            _set_alert(self.no_theorem_alert, s.theorem_error)
        else:
            _set_alert(self.no_theorem_alert, "")

    @_safe
    def _on_graph(self, *events) -> None:
        s = self.state
        g = s.graph
        self.graph_facts.object = views.graph_html(g, s.graph_error)
        _set_alert(self.graph_error, self._graph_alert_text())
        if g is not None:
            highlight = list(g.leader_set) if g.directed else []
            if list(self.editor.highlight) != highlight:
                self.editor.highlight = highlight
        self.agent_key.object = self._agent_key_html()

    def _graph_alert_text(self) -> str:
        s = self.state
        msg = s.field_errors.get("adjacency", "")
        return s.graph_error or (f"The graph cannot be simulated: {msg}" if msg else "")

    def _agent_key_html(self) -> str:
        g = self.state.graph
        if g is None:
            return ""
        chips = []
        for i in range(g.n_agents):
            chips.append(f'<span class="chip"><span class="dot" style="background:'
                         f'{plots.agent_color(i)}"></span>{i}</span>')
        return '<div class="agent-chips">agents: ' + "".join(chips) + "</div>"

    @_safe
    def _on_errors(self, *events) -> None:
        errors = dict(self.state.field_errors)
        for name in ("A", "B", "C"):
            _set_alert(self.matrix_errors[name], errors.pop(name, ""))
        errors.pop("adjacency", None)
        _set_alert(self.graph_error, self._graph_alert_text())
        others = [f"{FIELD_LABELS.get(k, k)}: {v}" for k, v in errors.items()]
        _set_alert(self.advanced_error, "\n".join(others))
        if self.state.field_errors:
            names = ", ".join(FIELD_LABELS.get(k, k) for k in self.state.field_errors)
            _set_alert(self.input_error_alert,
                       f"Fix the input{'s' if len(self.state.field_errors) > 1 else ''} "
                       f"marked in red ({names}); the plots show the last valid run.")
        else:
            _set_alert(self.input_error_alert, "")

    @_safe
    def _on_messages(self, *events) -> None:
        s = self.state
        _set_alert(self.run_error_alert, s.run_error)
        _set_alert(self.notice_alert, s.notice)
        _set_alert(self.upload_error, s.upload_error)
        _set_alert(self.compare_error, s.compare_error)
        if any(e.name == "theorem_error" for e in events):
            self._on_report()

    @_safe
    def _on_running(self, *events) -> None:
        # Widgets (progress bars, buttons) change every partial result; the HTML status line
        # only when a run starts or ends: each HTML change re-lays out the whole page.
        s = self.state
        self.progress.value = int(round(100 * s.progress))
        self.progress.active = bool(s.running) and s.progress == 0
        if not s.running or not events or any(e.name == "running" for e in events):
            self.status.object = html.escape(s.status_text())
        self.stop_button.disabled = not (s.running or s.compare_running)
        self.compare_progress.value = int(round(100 * s.compare_progress))
        self.compare_progress.visible = bool(s.compare_running)

    @_safe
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
            "generation": [int(self.state.generation)]}
        figs.set_time_axis(float(res.t[-1]) if len(res.t) else sc.T)
        n = res.scenario.n_states
        rebuilt = figs.ensure_components(n) or len(self.relative_column) != n
        if rebuilt:
            self.relative_column.objects = [pn.pane.Bokeh(f, sizing_mode="stretch_width")
                                            for f, _s, _c in figs.relative]
        # The recorded sample paths are complete in the first partial result of a run and the
        # same array object in all later ones: redraw them (4 figures) only when they change.
        S = res.sample_x.shape[0]
        samples_key = (sc.to_json(), id(res.sample_x), min(int(res.n_paths_done), S))
        if rebuilt or samples_key != self._samples_key:
            self._samples_key = samples_key
            for k, (_f, src, _c) in enumerate(figs.relative):
                src.data = plots.relative_state_lines(res, k)
            figs.gain_sample.data = plots.gain_sample_lines(res)
            figs.effort_lines.data = plots.effort_lines(res)
            new_samples = True
        else:
            new_samples = False
        figs.gain_band.data = plots.gain_bands(res)
        figs.gain_ci.data = plots.gain_ci_bands(res)
        figs.gain_mean.data = plots.gain_mean_lines(res)
        figs.error_band.data = plots.error_bands(res)
        figs.error_agents.data = plots.error_agent_lines(res)
        self._draw_error_curves(res)
        findings = plots.heavy_tails(res)
        figs.error_ci.data = plots.error_ci_bands(res, findings)
        figs.error_heavy.data = plots.heavy_stretches(res, findings)
        self._show_heavy_note(res, findings)
        self._draw_exact(res)
        delta = self._guaranteed_delta(res.scenario)
        figs.error_rate.data = plots.rate_guide(res, delta)
        set_renderer_visible(figs.errors, figs.error_rate_renderer, delta is not None)
        # captions and alerts
        summary = plots.run_summary(res)
        state_txt = ("complete" if summary["complete"] else
                     "stopped" if summary["cancelled"] else "so far")
        rate_txt = (f" Theorem 3.2 guarantees δ = {delta:.3g}." if delta is not None else
                    " Theorem 3.2 does not apply here, so no rate is guaranteed.")
        figs.errors_paths.text = (f'{summary["n_paths_used"]} paths ({state_txt}; '
                                  f'{summary["n_diverged"]} diverged)')
        self._rate_txt = rate_txt
        self._set_errors_caption()
        _set_alert(self.divergence_alert, self.state.divergence_message())
        self._on_running()
        if not new_samples:
            return
        # animation: fixed axes over the whole replayed path
        x0, x1, y0, y1 = plots.agent_bounds(res)
        figs.agents.x_range.update(start=x0, end=x1)
        figs.agents.y_range.update(start=y0, end=y1)
        R = len(res.t)
        at_end = self.player.value >= self.player.end
        self.player.end = max(1, R - 1)
        if at_end or self.player.value > self.player.end:
            self.player.value = self.player.end
        self._draw_snapshot()

    def _set_errors_caption(self) -> None:
        exact = (" Dotted: the exact curves of this linear closed loop (no simulation)."
                 if self._exact_key is not None else "")
        caption = (f"The curves average the paths that did not diverge."
                   f"{self._rate_txt}{exact}")
        if self.errors_caption.object != caption:
            self.errors_caption.object = caption

    def _draw_error_curves(self, res) -> None:
        """The thick curves (means, or medians with the switch on) and the thin means."""
        median = bool(self.median_toggle.value)
        self.figs.error_totals.data = plots.error_main_lines(res, median=median)
        self.figs.error_means.data = (plots.error_mean_lines(res) if median else
                                      plots.empty_lines(("component",)))

    def _show_heavy_note(self, res, findings) -> None:
        # The note is an HTML pane: each change re-lays out the plots around it, so during a
        # run it is shown once and then only replaced by the final result's.
        text = plots.heavy_tail_note(findings)
        if res.complete or res.cancelled or (text and not self.heavy_alert.visible):
            _set_alert(self.heavy_alert, text)
        self.median_toggle.color = "warning" if findings else "default"

    def _draw_exact(self, res=None) -> None:
        res = self.state.result if res is None else res
        exact = self.state.exact_curves
        key = (id(exact) if res is not None and exact is not None
               and exact["scenario"] == res.scenario else None)
        if key == self._exact_key:
            return
        self._exact_key = key
        self.figs.error_exact.data = (
            plots.exact_error_lines(exact["t"], exact["component_error"]) if key is not None
            else plots.empty_lines(("component",)))
        self._set_errors_caption()

    @_safe
    def _on_exact(self, *events) -> None:
        self._draw_exact()

    @_safe
    def _on_error_view(self, *events) -> None:
        if self.state.result is not None:
            self._draw_error_curves(self.state.result)

    @_safe
    def _on_ci_toggle(self, *events) -> None:
        figs = self.figs
        set_renderer_visible(figs.errors, figs.error_ci_renderer,
                             bool(self.errors_ci_toggle.value))
        set_renderer_visible(figs.gains, figs.gain_ci_renderer, bool(self.gains_ci_toggle.value))

    @_safe
    def _on_check(self, *events) -> None:
        s = self.state
        running = bool(s.check_running)
        self.check_button.param.update(disabled=running,
                                       label="Checking dt…" if running else "Check dt")
        self.check_spinner.param.update(value=running, visible=running)
        check = s.step_check
        if s.check_error:
            _set_alert(self.check_alert, s.check_error, "danger")
        elif check is not None:
            _set_alert(self.check_alert, f"Step check ({check.scheme} scheme): {check.message}.",
                       "success" if check.ok else "warning")
        elif running and s.scenario is not None:
            _set_alert(self.check_alert,
                       f"Checking dt = {s.scenario.dt:g}: re-running {CHECK_PATHS} paths at dt "
                       "and at dt/2 on the same Brownian paths…", "info")
        else:
            _set_alert(self.check_alert, "")
        scheme = check.suggested_scheme if check is not None else None
        dt = check.suggested_dt if check is not None else None
        self.apply_scheme_button.param.update(
            visible=bool(scheme), label=f"Use scheme '{scheme}'" if scheme else "")
        self.apply_dt_button.param.update(
            visible=bool(dt), label=f"Use dt = {dt:.1g}" if dt else "")

    @_safe
    def _on_check_click(self, event=None) -> None:
        self.state.check_dt()

    @_safe
    def _on_apply(self, what, event=None) -> None:
        self.state.apply_step_suggestion(what)

    def _guaranteed_delta(self, scenario) -> float | None:
        report = self.state.report
        if report is None or self.state.scenario is None or scenario != self.state.scenario:
            try:
                report = engine.check_theorems(scenario)
            except Exception:
                return None
        return report.delta if report.rate_guaranteed else None

    @_safe
    def _on_comparison(self, *events) -> None:
        s = self.state
        results, fits = s.comparison, s.comparison_fits
        labels = list(self.compare_quantity.options)
        n = next(iter(results.values())).scenario.n_states if results else 2
        wanted = ["E|ϑ|²"] + [f"x{plots._sub(k + 1)}" for k in range(n)]
        if labels != wanted:
            self.compare_quantity.options = wanted
            if self.compare_quantity.value not in wanted:
                self.compare_quantity.value = "E|ϑ|²"
        choice = self.compare_quantity.value
        component = None if choice == "E|ϑ|²" else wanted.index(choice) - 1
        self.figs.comparison_lines.data = plots.comparison_lines(results, fits, component)
        self.figs.comparison_fits.data = (plots.comparison_fit_lines(results, fits)
                                          if component is None else plots.empty_lines(("gamma",)))
        self.figs.comparison.yaxis.axis_label = (
            "E|ϑ(t)|²" if component is None else
            f"Σᵢ E|xᵢ{plots._sub(component + 1)} − x₀{plots._sub(component + 1)}|²")
        rows = []
        for g in sorted(results):
            res, fit = results[g], fits.get(g)
            rate = plots.rate_text(fit)
            heavy = plots.fit_heavy_fraction(res, fit)
            if heavy >= plots.HEAVY_MIN_FRACTION:
                rate += (f' <span class="heavy-mark" title="E|ϑ|² is heavy-tailed on '
                         f'{100 * heavy:.0f} % of the fit window: the rate is biased and its '
                         'interval too narrow">heavy tail</span>')
            try:
                rep = engine.check_theorems(res.scenario)
                guarantee = (f"δ = {rep.delta:.3g} (Thm 3.2)" if rep.rate_guaranteed else
                             "none")
            except Exception:
                guarantee = "—"
            div = f", {res.n_diverged} diverged" if res.n_diverged else ""
            rows.append(f"<tr><td>γ = {g:g}</td><td>{rate}</td><td>{guarantee}</td>"
                        f"<td>{res.n_paths_used} paths{div}</td></tr>")
        self.compare_table.object = (
            '<table class="compare"><tr><th></th><th>fitted rate [95 % interval]</th>'
            "<th>guaranteed</th>"
            "<th>behind it</th></tr>" + "".join(rows) + "</table>" if rows else "")

    @_safe
    def _on_player(self, event=None) -> None:
        self._draw_snapshot()

    def _draw_snapshot(self) -> None:
        res = self.state.result
        if res is None:
            return
        r = int(self.player.value)
        points, trails = plots.agent_snapshot(res, r)
        self.figs.agent_points.data = points
        self.figs.agent_trails.data = trails
        R = len(res.t)
        t = float(res.t[min(r, R - 1)]) if R else 0.0
        self.figs.agents_time.text = f"t = {t:.2f}"
        show = 0 < r < R - 1
        for span in self.figs.cursors:
            span.location = t
            span.visible = show
        n = res.scenario.n_states
        self.figs.agents.xaxis.axis_label = "xᵢ₁" if n >= 2 else "t"
        self.figs.agents.yaxis.axis_label = "xᵢ₂" if n >= 2 else "xᵢ₁"

    # ================================================================ sharing
    def view_token(self) -> str | None:
        s = self.state
        if s.scenario is None:
            return None
        return encode_view(s.scenario, positions=s.positions, compare_gammas=s.compare_gammas)

    def _update_url(self) -> None:
        token = self.view_token()
        if token is None:
            return
        loc = pn.state.location if self.served else None
        path = "/app"
        if loc is not None:
            path = loc.pathname or path
        self.link_box.value = f"{path}?{QUERY_KEY}={token}"
        if loc is not None and self._url_ready:
            if loc.query_params.get(QUERY_KEY) != token:
                loc.update_query(**{QUERY_KEY: token})

    def _on_load(self) -> None:
        try:
            self._url_ready = True
            loc = pn.state.location
            if loc is not None and loc.href:
                base = loc.href.split("?")[0]
                token = self.view_token()
                if token:
                    self.link_box.value = f"{base}?{QUERY_KEY}={token}"
            self._update_url()
        except Exception as exc:
            log.warning("could not set the URL: %s", exc)

    def _scenario_file(self):
        s = self.state
        scenario = s.scenario if s.scenario is not None else s._base
        return io.StringIO(scenario.to_json(indent=2))

    def _results_file(self):
        res = self.state.result
        if res is None:
            return io.StringIO("# no result yet\n")
        return io.StringIO(res.to_csv())

    def _on_destroyed(self, session_context) -> None:
        self.state.close()


def create_app(scenario: engine.Scenario | None = None, **kwargs):
    """Build the whole dashboard (a FastListTemplate) for one session, notebook or test.

    ``scenario`` starts from a given ``engine.Scenario``; by default the paper's directed
    experiment, or the one encoded in the page's ``?s=`` link when served.
    """
    pn.extension("tabulator", "filedropper", notifications=False)
    dashboard = Dashboard(scenario, **kwargs)
    template = dashboard.template
    template.dashboard = dashboard  # tests and notebooks reach the state through it
    return template
