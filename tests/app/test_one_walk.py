"""One browser event, one walk of the page's model graph (app/components/one_walk.py, issue 22).

A served page (app/main.py in a session's document, as ``panel serve app`` builds it) gets a
preset's click through Panel's own handler of a button's event: Bokeh must walk the document's
model graph (``doc.models.recompute``) once for it, not once per changed property, and every
change must still reach the browser, serialised after that walk.
"""

from __future__ import annotations

import threading
import weakref

import pytest
from _served import Request, record_dashboards
from bokeh.application import Application
from bokeh.application.handlers.directory import DirectoryHandler
from bokeh.document import Document
from bokeh.events import ButtonClick
from bokeh.models import Column, Div
from bokeh.server.contexts import BokehSessionContext
from panel.io.state import set_curdoc, state

import engine
from app.components import one_walk
from app.components.widgets import set_alert
from app.server.resources import ASSETS
from app.server.serving import gate


@pytest.fixture
def page(monkeypatch):
    """(dashboard, doc): one served page, built as app/main.py builds it."""
    built = record_dashboards(monkeypatch)
    one_walk.install()
    doc = Document()
    context = BokehSessionContext("one-walk", None, doc)
    context._request = Request()
    doc._session_context = weakref.ref(context)
    gate.session_created("one-walk", "127.0.0.1")
    with set_curdoc(doc):
        Application(DirectoryHandler(filename=str(ASSETS.parent / "app"))).initialize_document(doc)
    yield built[-1], doc
    for d in built:
        d.state.close()
    gate.release("one-walk")


def _count_walks(doc, monkeypatch) -> list:
    walks = []
    real = doc.models.recompute

    def counting():
        walks.append(1)
        return real()

    monkeypatch.setattr(doc.models, "recompute", counting)
    return walks


def _click(button, doc) -> None:
    model = next(m for m, _parent in button._models.values() if m.document is doc)
    with set_curdoc(doc):
        button._process_bokeh_event(doc, ButtonClick(model))


def test_a_preset_click_walks_the_model_graph_no_more(page, monkeypatch):
    dash, doc = page
    assert one_walk.installed()
    key = "paper_undirected"
    assert dash.state.preset_key != key
    button = next(b for b in dash.controls.preset_buttons if f"preset-{key}" in b.css_classes)
    sent = []
    doc.on_change(sent.append)
    walks = _count_walks(doc, monkeypatch)
    _click(button, doc)
    assert dash.state.preset_key == key  # the click was handled
    assert sent, "the click's changes never left the document"
    # no walk: the click changes no model-valued property (the text panes keep their style
    # sheets, the editor's legend its two items), and the one freeze's end walks only then
    assert len(walks) == 0


def test_the_changes_leave_after_the_walk(monkeypatch):
    """Frozen, a new model is attached to the document only by the walk at the end (a change
    set on it before has no event of its own): the change that adds it must be sent after the
    walk, when the new model is the document's and is serialised whole, as it is then."""
    doc = Document()
    root = Column(children=[])
    doc.add_root(root)
    doc._session_context = weakref.ref(BokehSessionContext("one-walk-2", None, doc))
    monkeypatch.setitem(state._connected, doc, True)  # a browser is connected
    monkeypatch.setitem(state._thread_id_, doc, threading.get_ident())  # served on this thread
    sent = []
    doc.on_change(lambda event: sent.append((event, doc.models.get_by_id(div.id))))
    with set_curdoc(doc), one_walk.one_walk(doc):
        div = Div(text="old")
        root.children = [div]
        div.text = "new"
        assert sent == []  # held until the update is over
    [(event, known)] = [(e, k) for e, k in sent if getattr(e, "attr", None) == "children"]
    assert known is div  # the walk was done when the change went out


def test_a_change_delivered_on_the_next_tick_walks_the_graph_no_more(page, monkeypatch):
    """The page's own next-tick callbacks (a run's results, a story's step, a sweep cell
    loaded: ``Dashboard``'s schedule) are one walk each, as a browser event is."""
    dash, doc = page
    ticks = []
    monkeypatch.setattr(doc, "add_next_tick_callback", ticks.append)
    before = len(ticks)
    key = "paper_undirected"
    dash._schedule(lambda: dash.controls._on_preset(key))
    assert len(ticks) == before + 1
    tick = ticks[-1]
    walks = _count_walks(doc, monkeypatch)
    tick()
    assert dash.state.preset_key == key
    assert len(walks) == 0


def _served_doc(monkeypatch, sid):
    doc = Document()
    root = Column(children=[Div(text="a")])
    doc.add_root(root)
    doc._session_context = weakref.ref(BokehSessionContext(sid, None, doc))
    monkeypatch.setitem(state._connected, doc, True)
    monkeypatch.setitem(state._thread_id_, doc, threading.get_ident())
    return doc, root


def test_an_update_that_changes_no_model_valued_property_walks_nothing(monkeypatch):
    """A status line, a progress tick, a source's data: no walk at all (Bokeh's own freeze
    walks the graph at every end)."""
    doc, root = _served_doc(monkeypatch, "one-walk-3")
    walks = _count_walks(doc, monkeypatch)
    with set_curdoc(doc), one_walk.one_walk(doc):
        root.children[0].text = "b"
        root.width = 300
    assert walks == []
    with set_curdoc(doc), one_walk.one_walk(doc):
        root.children = [*root.children, Div(text="c")]
        with one_walk.one_walk(doc):  # nested: the outermost walks
            root.children = [*root.children, Div(text="d")]
        assert walks == []
    assert len(walks) == 1


def test_a_root_added_or_removed_in_the_update_is_walked(monkeypatch):
    """Bokeh adds and removes roots inside its own freeze, without invalidating: its end is
    what walks the graph, so the end of that nested freeze must count as a change."""
    doc, root = _served_doc(monkeypatch, "one-walk-4")
    extra = Column(children=[Div(text="e")])
    with set_curdoc(doc), one_walk.one_walk(doc):
        doc.add_root(extra)
    assert extra.children[0].document is doc
    assert doc.models.get_by_id(extra.children[0].id) is extra.children[0]
    with set_curdoc(doc), one_walk.one_walk(doc):
        doc.remove_root(extra)
    assert extra.document is None and doc.models.get_by_id(extra.id) is None


def test_a_text_panes_new_text_changes_no_model_valued_property(page, monkeypatch):
    """An alert's, an HTML or Markdown pane's new text: the text changes, its style sheets
    stay the models they were (Panel sent them again, computed from the default theme), and
    nothing needs a walk of the page's graph."""
    dash, doc = page
    monkeypatch.setitem(state._connected, doc, True)
    panes = [dash.results.stale_alert, dash.results.errors_caption]
    models = [next(m for m, _p in p._models.values() if m.document is doc) for p in panes]
    sheets = [list(m.stylesheets) for m in models]
    walks = _count_walks(doc, monkeypatch)
    with set_curdoc(doc), one_walk.one_walk(doc):
        set_alert(panes[0], "A new warning")
        panes[1].object = "A new caption."
    assert "A new warning" in models[0].text
    assert "A new caption." in models[1].text
    assert [list(m.stylesheets) for m in models] == sheets
    assert walks == []


def test_the_first_result_of_the_pages_scenario_adds_no_model(page, monkeypatch):
    """The page is built with its scenario's figures: drawing its first result only fills
    their sources (no new Bokeh model, no walk of the page's graph on the loop)."""
    dash, doc = page
    monkeypatch.setitem(state._connected, doc, True)
    before = {m.id for m in doc.models}
    result = engine.simulate(dash.state.scenario.replace(n_paths=4))
    walks = _count_walks(doc, monkeypatch)
    with set_curdoc(doc), one_walk.one_walk(doc):
        dash.state.result = result
    assert len(dash.figs.gain_mean.data["xs"]) > 0  # it was drawn
    assert all(len(src.data["xs"]) > 0 for _f, src, _c in dash.figs.relative)
    assert walks == []
    doc.models.recompute()
    assert {m.id for m in doc.models} == before


def _bokehs_walk(doc) -> set:
    """The models Bokeh's own walk reaches from the document's roots (``collect_models``, which
    reads every property through its descriptor; :func:`one_walk.references` replaces
    ``Model.references`` only)."""
    from bokeh.model.util import collect_models

    return {m for root in doc.roots for m in collect_models(root)}


def test_the_walk_reaches_the_models_that_bokehs_walk_reaches(page, monkeypatch):
    """Through a page's life (built, its first result, a preset's click, the sweep's card
    opened, a story's step), the walk from the stored values reaches every model Bokeh's own
    walk reaches and no other, and the document holds exactly those."""
    dash, doc = page
    assert one_walk.installed()
    monkeypatch.setitem(state._connected, doc, True)
    monkeypatch.setitem(state._thread_id_, doc, threading.get_ident())

    def check(moment: str) -> int:
        ours = {m for root in doc.roots for m in root.references()}
        theirs = _bokehs_walk(doc)
        assert {m.id for m in ours} == {m.id for m in theirs}, moment
        doc.models.recompute()
        assert {m.id for m in doc.models} == {m.id for m in theirs}, moment
        return len(theirs)

    built = check("built")
    with set_curdoc(doc), one_walk.one_walk(doc):
        dash.state.result = engine.simulate(dash.state.scenario.replace(n_paths=4))
    check("its first result")
    button = next(b for b in dash.controls.preset_buttons
                  if "preset-paper_directed" in b.css_classes)
    _click(button, doc)
    assert dash.state.preset_key == "paper_directed"
    check("a preset's click")
    ticks = []
    monkeypatch.setattr(doc, "add_next_tick_callback", ticks.append)
    with set_curdoc(doc):
        dash._sweep_card.collapsed = False
    for tick in ticks:
        tick()
    assert check("the sweep's card opened") > built + 50  # the sweep's widgets and heat map
    with set_curdoc(doc):
        dash.story.start(next(iter(dash.story.stories)))
    check("a story's first step")


def test_no_default_that_bokeh_does_not_store_holds_a_model():
    """The walk's premise: for every model class of Bokeh and Panel, a property that may hold
    models either has a default that Bokeh builds and stores with each model (a callable or
    mutable one) or a default without any model in it."""
    import bokeh.models  # noqa: F401  (the catalogue of Bokeh's model classes)
    import panel.models  # noqa: F401
    from bokeh.core.has_props import HasProps
    from bokeh.model import Model
    from bokeh.model.util import visit_value_and_its_immediate_references

    checked = 0
    for cls in list(Model.model_class_reverse_map.values()):
        for attr, prop in cls.properties_with_refs().items():
            desc = cls.lookup(attr)
            overridden = cls.__overridden_defaults__.get(attr)
            if prop._may_have_unstable_default() or desc.is_unstable(overridden):
                continue  # built with each model, and stored
            default = overridden if attr in cls.__overridden_defaults__ else prop._default
            held = []
            visit_value_and_its_immediate_references(default, held.append)
            assert not held and not isinstance(default, HasProps), (cls.__name__, attr, default)
            checked += 1
    assert checked > 100  # the catalogue was read


def test_the_sweeps_card_is_filled_a_tick_after_its_tab_is_built(page, monkeypatch):
    """A served page's first open of the sweep's card is two of the loop's callbacks: the
    browser's event builds the tab (Python objects and the heat map's figure), and the next
    tick puts it in the card (its Bokeh models, one walk, the patch): not one callback as
    long as both."""
    dash, doc = page
    monkeypatch.setitem(state._connected, doc, True)
    monkeypatch.setitem(state._thread_id_, doc, threading.get_ident())
    ticks = []
    monkeypatch.setattr(doc, "add_next_tick_callback", ticks.append)
    card = dash._sweep_card
    before = {m.id for m in doc.models}
    with set_curdoc(doc):
        card.collapsed = False
    assert dash._sweep is not None  # built in the event's callback
    assert not dash._sweep_shown() and len(ticks) == 1
    assert {m.id for m in doc.models} == before  # nothing of it in the document yet
    walks = _count_walks(doc, monkeypatch)
    ticks[0]()
    assert dash._sweep_shown() and len(card.objects) == 1
    assert any(m is dash.sweep.figure for m in doc.models)
    assert len(walks) == 1  # the tick's one walk
    with set_curdoc(doc):
        card.collapsed = True
        card.collapsed = False
    assert len(ticks) == 1 and len(walks) == 1  # opened again: nothing built, nothing walked
    dash.sweep.close()


def test_a_page_built_for_its_websocket_sends_its_sources_again_once_loaded(page, monkeypatch):
    """A page Bokeh built for its websocket (the request's session expired first) sends every
    data source again once the browser has it: its first result, drawn while the browser
    pulled the page, sometimes never reached the plots (tests/browser/test_first_page_hosts)."""
    from bokeh.models import ColumnDataSource

    from app.components import dashboard

    dash, doc = page
    assert not dashboard._built_for_its_websocket(doc)  # the page's own request: /app
    monkeypatch.setattr(Request, "path", "/app/ws")
    assert dashboard._built_for_its_websocket(doc)
    monkeypatch.setitem(state._connected, doc, True)
    monkeypatch.setitem(state._thread_id_, doc, threading.get_ident())
    sent = []
    doc.on_change(sent.append)
    with set_curdoc(doc):
        dash._resend_sources()
    sources = {m.id for m in doc.models if isinstance(m, ColumnDataSource)}
    assert len(sources) > 10
    assert {e.model.id for e in sent if getattr(e, "attr", None) == "data"} == sources
