"""A page with the views a story points at, for tests/browser/test_story_browser.py.

``panel serve tests/browser/story_page.py``: the dashboard's own views (controls, graph,
theorems, status, time plots, γ comparison, replay) around one ExplorerState, laid out as
app/components/dashboard.py lays them out, with the StoryPanel and the PresenterToggle in the
sidebar.
The focus → view map, the editor's edge highlight and the ``?presenter=1`` flag are wired the
way the dashboard is to wire them. ``?story=<key>`` starts that story at load.

``page()`` builds one session's page; ``pn.state.curdoc.story_page`` then holds
``(state, story, presenter, figs)``, which test_story_browser's walks read when they serve
``page`` in their own process (``pn.serve``) to check the session's state beside the browser.
"""

import panel as pn

from app.components.comparison_panel import ComparisonPanel
from app.components.controls import Controls
from app.components.dashboard import OfflineFast, _session_schedule
from app.components.graph_panel import GraphPanel
from app.components.presenter import PresenterToggle, presenter_from_args, presenter_plot_from_args
from app.components.replay_panel import ReplayPanel
from app.components.results_panel import ResultsPanel
from app.components.status_bar import StatusBar
from app.components.story_panel import StoryPanel
from app.components.theorem_panel import TheoremPanel
from app.components.widgets import CSS
from app.render.figures import TimeFigures
from app.state.presets import load_presets
from app.state.state import ExplorerState


def page():
    args = pn.state.session_args or {}
    presets = load_presets()
    preset = presets["network_matters"]
    scenario = preset.build()
    state = ExplorerState(scenario, schedule=_session_schedule(), autorun=False,
                          preset_key=preset.key, preset_title=preset.label,
                          preset_text=preset.explanation, preset_scenario=scenario)
    figs = TimeFigures()
    controls = Controls(state, presets)
    graph = GraphPanel(state)
    results = ResultsPanel(state, figs)
    story = StoryPanel(state, presets)
    # the editor's drawing grows too (NetworkEditor keeps its figure in `_figure`)
    presenter = PresenterToggle(figs, extra_figures=[graph.editor.figure],
                                on=presenter_from_args(args),
                                plot=presenter_plot_from_args(args) or "errors")
    presenter.follow(story)
    # as the dashboard's main items, the status bar and the time plots each in a root with a
    # class (assets/presenter.css finds the template's cards by them)
    views = [pn.Column(StatusBar(state), css_classes=["status-panel"],
                       sizing_mode="stretch_width"),
             pn.FlexBox(graph, TheoremPanel(state), sizing_mode="stretch_width",
                        flex_wrap="wrap", css_classes=["top-row"]),
             pn.Column(results, css_classes=["results-panel"], sizing_mode="stretch_width"),
             ReplayPanel(state, figs, editor=graph.editor), ComparisonPanel(state, figs)]
    # the editor shows the edge a delete-edge step asks for
    story.param.watch(lambda e: graph.editor.highlight_edge(e.new), "highlight_edge")
    # a relative-state figure built later (a scenario with more states) gets the sizes too
    results.relative_column.param.watch(lambda _e: presenter.restyle(), "objects")
    state.start()
    pn.state.on_session_destroyed(lambda _context: state.close())
    pn.state.curdoc.story_page = (state, story, presenter, figs)  # tests reach them
    raw = args.get("story")
    if raw:
        key = raw[-1].decode() if isinstance(raw[-1], bytes) else str(raw[-1])
        if key in story.stories:
            pn.state.onload(lambda: story.start(key))
    return pn.template.FastListTemplate(
        title="Stories", sidebar=[story, presenter, controls], main=views, sidebar_width=330,
        main_layout=None, raw_css=[CSS], main_max_width="", design=OfflineFast,
        theme_toggle=False, accent="#1f77b4", header_background="#1f4e79")


if pn.state.served:
    pn.extension("tabulator", notifications=False)
    page().servable(title="Stories")
