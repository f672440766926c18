"""The dashboard: ``create_app()`` composes one session's page from small views of one state.

One :class:`~app.state.state.ExplorerState` per session is the source of truth. Each view is a
``pn.viewable.Viewer`` that writes the fields it edits to the state and draws only what it
reads from it (all in :mod:`app.components`): ``Controls`` (presets, sliders, inputs),
``GraphPanel``, ``TheoremPanel``, ``StatusBar``, ``ResultsPanel``, ``ComparisonPanel``,
``ReplayPanel`` and ``SharePanel``. Heavy work never runs here: it runs in the state's
background runners, whose results arrive through the document's next-tick queue.
"""

from __future__ import annotations

import logging

import numpy as np
import panel as pn
from panel.io.resources import CDN_DIST
from panel.io.state import set_curdoc
from panel.theme.fast import Fast

import engine
from app.components.comparison_panel import ComparisonPanel
from app.components.controls import Controls
from app.components.export_panel import ExportPanel
from app.components.graph_panel import GraphPanel
from app.components.one_walk import one_walk
from app.components.paint_patch import PaintPatch
from app.components.presenter import (
    PresenterToggle,
    presenter_figures,
    presenter_from_args,
    presenter_plot_from_args,
)
from app.components.replay_panel import ReplayPanel
from app.components.results_panel import ResultsPanel
from app.components.share_panel import SharePanel, decode_link
from app.components.status_bar import StatusBar
from app.components.story_panel import StoryPanel
from app.components.sweep_tab import SweepTab
from app.components.theorem_panel import TheoremPanel
from app.components.widgets import CSS, callback
from app.render.figures import TimeFigures
from app.server.serving import LIMITS, gate
from app.server.sharing import QUERY_KEY, ShareError, query_value
from app.state.jobs import describe_error
from app.state.presets import load_presets
from app.state.state import ExplorerState

log = logging.getLogger(__name__)

__all__ = ["Dashboard", "create_app"]

TITLE = "Adaptive consensus explorer"
DEFAULT_PRESET = "paper_directed"


class OfflineFast(Fast):
    """Panel's Fast design without its Google Fonts link: the page must work offline."""

    _resources = {
        **{k: v for k, v in Fast._resources.items() if k != "font"},
        "js_modules": {**Fast._resources["js_modules"],
                       "fast-design": f"{CDN_DIST}bundled/fast/js/fast_design.js"},
    }


def _session_schedule():
    """``doc.add_next_tick_callback`` for a served session, None elsewhere (direct calls)."""
    doc = pn.state.curdoc
    if doc is None or doc.session_context is None:
        return None

    def schedule(fn):
        def callback():
            with set_curdoc(doc), one_walk(doc):
                fn()
        doc.add_next_tick_callback(callback)

    return schedule


def _now(fn) -> None:
    fn()


def _built_for_its_websocket(doc) -> bool:
    """Whether Bokeh built this page for its websocket: the session made for the page's
    request expired before the websocket connected (a busy server)."""
    return doc.session_context.request.path.endswith("/ws")


def _initial_view():
    """(scenario, positions, γ list, message) from the ``?s=`` query of the request."""
    args = pn.state.session_args or {}
    raw = args.get(QUERY_KEY)
    if not raw:
        return None, None, None, ""
    value = raw[0] if isinstance(raw, (list, tuple)) else raw
    if isinstance(value, bytes):
        value = value.decode("ascii", errors="replace")
    try:
        scenario, positions, gammas = decode_link(value)
    except (ShareError, engine.EngineError) as exc:
        reason = describe_error(exc)[1] if isinstance(exc, engine.EngineError) else str(exc)
        return None, None, None, (f"The shared link could not be opened: {reason} Showing the "
                                  "default scenario instead.")
    return scenario, positions, gammas, "Scenario restored from the link."


class Dashboard:
    """One session's page: the state and the views composed around it."""

    def __init__(self, scenario: engine.Scenario | None = None, *, positions=None,
                 compare_gammas: str | None = None, schedule="auto", served: bool | None = None):
        doc = pn.state.curdoc
        self.served = (doc is not None and doc.session_context is not None) if served is None \
            else served
        notice = ""
        if scenario is None and self.served:
            scenario, positions, compare_gammas, notice = _initial_view()
        if schedule == "auto":
            schedule = _session_schedule()
        presets = load_presets()
        preset = presets[DEFAULT_PRESET] if scenario is None else None
        params = dict(notice=notice)
        if preset is not None:
            scenario = preset.build()
            params.update(preset_key=preset.key, preset_title=preset.label,
                          preset_text=preset.explanation, preset_scenario=scenario)
        if positions is not None:
            params["positions"] = np.asarray(positions, dtype=float)
        if compare_gammas is not None:
            params["compare_gammas"] = compare_gammas
        self.state = ExplorerState(scenario, schedule=schedule, autorun=False, **params)
        self.figs = TimeFigures()
        self.controls = Controls(self.state, presets)
        self.graph = GraphPanel(self.state)
        self.theorems = TheoremPanel(self.state)
        self.status = StatusBar(self.state)
        self.results = ResultsPanel(self.state, self.figs)
        self.comparison = ComparisonPanel(self.state, self.figs)
        self.replay = ReplayPanel(self.state, self.figs, editor=self.graph.editor)
        self.share = SharePanel(self.state, served=self.served)
        self._schedule = schedule
        self._sweep: SweepTab | None = None  # built when its card is first opened
        self.state.param.watch(self._on_scenario_for_sweep, ["scenario"])
        self.story = StoryPanel(self.state, presets)
        self.story.param.watch(self._on_story_edge, ["highlight_edge"])
        args = (pn.state.session_args or {}) if self.served else {}
        self.presenter = PresenterToggle(self.figs, extra_figures=[self.graph.editor.figure],
                                         on=presenter_from_args(args),
                                         plot=presenter_plot_from_args(args) or "errors")
        self.presenter.follow(self.story)  # a story step's plot is the one shown large
        self.export = ExportPanel(
            lambda: presenter_figures(self.figs, [self.graph.editor.figure]))
        self.results.relative_column.param.watch(self._on_relative_figures, "objects")
        self._story_from_link(args)
        self.state.param.watch(self._on_preset_for_story, ["preset_key"])
        # a preset picked or a story's step entered in presenter mode, its run not settled
        self._reveal_pending = False
        self.state.param.watch(self._on_pick_for_presenter, ["preset_key"])
        self.story.param.watch(self._on_pick_for_presenter, ["step_index"])
        self.state.param.watch(self._on_run_for_presenter,
                               ["running", "run_error", "errors", "result"])
        self.state.start()  # the views are listening: run
        self.template = self._template()
        if self.served:
            pn.state.on_session_destroyed(self._on_destroyed)
            pn.state.onload(self.share.on_load)
            self._watch_connection(doc)
            if _built_for_its_websocket(doc):
                pn.state.onload(self._resend_sources)

    def _story_from_link(self, args) -> None:
        """``?story=<preset key>`` opens the page at that story's first step (a lecturer's
        link; with ``&presenter=1`` ready for the projector)."""
        key = query_value(args, "story")
        if not key:
            return
        if key in self.story.stories:
            self.story.start(key)
        else:
            self.state.notice = (f"There is no story {key[:60]!r} (the link's ?story=): pick one "
                                 f"under Stories. Stories: {', '.join(self.story.stories)}.")

    @callback
    def _on_relative_figures(self, event) -> None:
        """A relative-state figure built later (more states): presenter sizes, and exported."""
        self.presenter.restyle()
        self.export.refresh()

    def _load_cell(self, scenario: engine.Scenario) -> None:
        """A click on a sweep cell: that cell's scenario, in the explorer."""
        self.state.load_scenario(scenario, title="Sweep cell",
                                 description="Loaded from a cell of the sweep (its first seed).",
                                 key="sweep", compare_gammas=self.state.compare_gammas)
        self.state.notice = "Scenario loaded from the sweep's cell."

    @callback
    def _on_story_edge(self, event) -> None:
        """A story's "delete this edge" step: that arrow highlighted on the graph."""
        self.graph.editor.highlight_edge(event.new)

    @property
    def sweep(self) -> SweepTab:
        """The sweep tab, built on first use (its card starts collapsed: most pages never
        open it, and its widgets and heat map were a tenth of every page's build)."""
        if self._sweep is None:
            self._sweep = SweepTab(self.state.scenario, on_load=self._load_cell,
                                   schedule=self._schedule)
        return self._sweep

    def _on_scenario_for_sweep(self, event) -> None:
        if self._sweep is not None:
            self._sweep.scenario = event.new

    @callback
    def _on_sweep_card(self, event) -> None:
        """The sweep's card opened for the first time: the tab is built now and its content
        replaces the placeholder on the next tick (also when something built the tab before
        the card opened): two of the loop's callbacks rather than one twice as long."""
        if not event.new and not self._sweep_shown():
            (self._schedule or _now)(self._show_sweep)

    def _sweep_shown(self) -> bool:
        layout = self.sweep.__panel__()  # what the card holds of it
        return any(obj is layout for obj in self._sweep_card.objects)

    @callback
    def _show_sweep(self) -> None:
        if not self._sweep_shown():
            self._sweep_card.objects = [self.sweep]

    def _on_preset_for_story(self, event) -> None:
        """Another preset (or a link, an upload, a sweep cell) ends the story in progress."""
        if self.story.active and event.new != self.story.story_key:
            self.story.leave()

    def _on_pick_for_presenter(self, event) -> None:
        self._reveal_pending = self.presenter.on

    @callback
    def _on_run_for_presenter(self, *events) -> None:
        """The run of a preset picked, or of a story's step entered, in presenter mode
        settled: the step's view, else the large plot or the refusal of the inputs, scrolled
        into sight (what the run brought, an alert or a note, moved it)."""
        if not self._reveal_pending:
            return
        kind, _text = self.state.status()
        refused = kind == "invalid" or (kind == "failed" and bool(self.state.run_error))
        if refused or kind == "done":
            self._reveal_pending = False
            self.presenter.reveal(refused=refused, story_step=self.story.active)

    @property
    def editor(self):
        """The network editor (tests and notebooks drive it)."""
        return self.graph.editor

    def _template(self):
        top = pn.FlexBox(self.graph, self.theorems, sizing_mode="stretch_width",
                         flex_wrap="wrap", css_classes=["top-row"])
        # Separate roots in the template, not one Column: a change that re-lays out one root
        # (an HTML pane's new text does) then repaints only that root's plots.
        sweep = pn.Card(pn.pane.HTML("Building the sweep…"),
                        title="Sweep: a grid of scenarios on Dask",
                        collapsed=True, sizing_mode="stretch_width", css_classes=["sweep-card"])
        self._sweep_card = sweep
        sweep.param.watch(self._on_sweep_card, "collapsed")
        # Bokeh renders the roots in order: the paint patch in the first one is installed
        # before any figure paints (in the results panel, a page's first paints went unpatched)
        self.paint_patch = PaintPatch()
        # the status bar and the time plots each in a root with a class: presenter mode
        # (assets/presenter.css) finds the template's cards by them
        self.main_items = [
            pn.Column(self.paint_patch, self.status, css_classes=["status-panel"],
                      sizing_mode="stretch_width"),
            top,
            pn.Column(self.results, css_classes=["results-panel"], sizing_mode="stretch_width"),
            # replay under the plots its cursors move (top row: presenter.css would hide graph)
            self.replay, self.comparison, sweep]
        self.main = pn.Column(*self.main_items, sizing_mode="stretch_width")  # for notebooks
        return pn.template.FastListTemplate(
            title=TITLE, sidebar=[self.story, self.presenter, self.controls, self.share,
                     self.export],
            main=self.main_items, sidebar_width=300, main_layout=None, theme_toggle=True,
            accent="#1f77b4", header_background="#1f4e79", raw_css=[CSS], main_max_width="",
            collapsed_sidebar=False, design=OfflineFast,
            font="system-ui, -apple-system, 'Segoe UI', Roboto, 'Helvetica Neue', Arial, "
                 "sans-serif")

    def view_token(self) -> str | None:
        return self.share.view_token()

    # ------------------------------------------------------------------ session lifecycle
    @callback
    def _resend_sources(self) -> None:
        """Send every data source again once the browser has the page. On a page built for
        its websocket the first result, drawn while the browser pulled the page, sometimes
        never reached the plots (1 in 3 such pages here; tests/browser/test_first_page_hosts)."""
        from bokeh.models import ColumnDataSource

        for model in list(pn.state.curdoc.models):
            if isinstance(model, ColumnDataSource):
                model.trigger("data", model.data, model.data)

    def _watch_connection(self, doc) -> None:
        """Stop the runs as soon as the page's websocket closes (Bokeh destroys the session
        15-32 s later), and close a page whose browser has sent nothing for
        ``CONSENSUS_IDLE_MINUTES`` (its place goes to another student)."""
        self._session_id = doc.session_context.id
        gate.on_disconnect(self._session_id, self.cancel_runs)
        limit = LIMITS.idle_minutes * 60.0
        period = int(1000 * min(60.0, max(1.0, limit / 4)))
        self._idle_check = pn.state.add_periodic_callback(self._check_idle, period=period)

    def cancel_runs(self) -> None:
        """Every run of this page (simulation, comparison, checks, sweep) stops at its next
        step check; called from the server's thread when the connection closes."""
        self.state.cancel_runs()
        if self._sweep is not None:
            self._sweep.runner.cancel()

    def _check_idle(self) -> None:
        idle = gate.idle_seconds(self._session_id)
        if idle < LIMITS.idle_minutes * 60.0:
            return
        self._idle_check.stop()
        self.cancel_runs()
        log.info("page %s idle for %.0f s: disconnected", self._session_id, idle)
        doc = pn.state.curdoc
        sid = self._session_id

        def tell() -> None:  # on a document tick: Panel defers a periodic callback's edits
            with set_curdoc(doc), one_walk(doc):
                self.state.notice = (
                    f"This page was idle for {LIMITS.idle_minutes:g} minutes, so the server "
                    "closed its connection to give its place to someone else. Reload the page "
                    "to reconnect.")
            # a moment later, so that the notice reaches the page first
            doc.add_timeout_callback(lambda: gate.disconnect(sid), 1500)

        doc.add_next_tick_callback(tell)

    def _on_destroyed(self, session_context) -> None:
        gate.off_disconnect(self._session_id, self.cancel_runs)
        if self._sweep is not None:
            self._sweep.close()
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
