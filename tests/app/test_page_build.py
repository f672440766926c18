"""What a page's build does on the server's event loop: no stack inspection, no sweep until its
card is opened (issue 22: the page build held the loop for seconds under load)."""

from __future__ import annotations

import inspect
import weakref

import panel as pn
import pytest
from bokeh.application import Application
from bokeh.application.handlers.directory import DirectoryHandler
from bokeh.document import Document
from bokeh.server.contexts import BokehSessionContext
from panel.io.state import set_curdoc

import app.components.dashboard as dashboard_module
from app.components.dashboard import create_app
from app.components.sweep_tab import SweepTab
from app.server.resources import ASSETS
from app.server.serving import gate


class _Request:
    """What a session's request offers the page (no ``?s=`` link, a local client)."""

    arguments: dict = {}
    headers: dict = {}
    cookies: dict = {}
    remote_ip = "127.0.0.1"
    protocol, host, uri, path = "http", "127.0.0.1", "/app", "/app"


@pytest.fixture
def served_page(monkeypatch):
    """``build()``: one page of the ``app`` directory built as ``panel serve app`` builds it
    (Bokeh's directory handler running app/main.py in a session's document); its Dashboard."""
    built = []
    real = dashboard_module.create_app

    def recording(*args, **kwargs):
        template = real(*args, **kwargs)
        built.append(template.dashboard)
        return template

    monkeypatch.setattr(dashboard_module, "create_app", recording)
    application = Application(DirectoryHandler(filename=str(ASSETS.parent / "app")))
    sessions = []

    def build():
        sid = f"page-build-{len(sessions)}"
        doc = Document()
        context = BokehSessionContext(sid, None, doc)
        context._request = _Request()
        doc._session_context = weakref.ref(context)
        sessions.append((sid, context))
        gate.session_created(sid, "127.0.0.1")
        with set_curdoc(doc):
            application.initialize_document(doc)
        assert built, "app/main.py built no dashboard (refused?)"
        return built[-1], doc

    yield build
    for d in built:
        d.state.close()
    for sid, _context in sessions:
        gate.release(sid)


def _holds(layout, widget) -> bool:
    return any(w is widget for w in layout.select(type(widget)))


def test_a_served_page_is_built_without_inspecting_the_stack(served_page, monkeypatch):
    calls = []
    real = inspect.stack

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(inspect, "stack", counting)
    dash, doc = served_page()
    # the page is the dashboard (not the refusal) and it reached the document
    assert dash.served
    assert doc.title == "Adaptive consensus explorer"
    assert any(root.tags or root.name for root in doc.roots) and len(doc.roots) > 5
    assert calls == []  # pn.state.served walks inspect.stack() (every module's file)


def test_the_sweep_is_built_when_its_card_first_opens(small):
    tpl = create_app(small())
    dash = tpl.dashboard
    try:
        card = dash._sweep_card
        assert dash._sweep is None and card.collapsed
        assert not card.select(pn.widgets.Button)  # a placeholder: no sweep widget yet
        dash.cancel_runs()  # a page closed before the sweep was opened
        dash.state.set(gamma=0.3)
        card.collapsed = False
        assert isinstance(dash._sweep, SweepTab)
        assert len(card.objects) == 1 and _holds(card, dash.sweep.run_button)
        # built from the scenario of that moment, and following it from then on
        assert dash.sweep.scenario == dash.state.scenario
        sweep = dash._sweep
        dash.state.set(gamma=0.6)
        assert dash.sweep.scenario.gamma == 0.6
        card.collapsed = True
        card.collapsed = False
        assert len(card.objects) == 1 and _holds(card, dash.sweep.run_button)  # built once
        assert dash._sweep is sweep
        assert dash.state.wait_idle(120)
    finally:
        dash.state.close()
        if dash._sweep is not None:
            dash._sweep.close()



def test_a_sweep_built_before_its_card_opens_still_fills_the_card(small):
    """Reading ``dash.sweep`` first (a test, a loaded cell) builds the tab; opening the card
    afterwards must still show it, not keep the placeholder."""
    tpl = create_app(small())
    dash = tpl.dashboard
    try:
        card = dash._sweep_card
        sweep = dash.sweep  # built while the card is still collapsed
        assert not card.select(pn.widgets.Button)
        card.collapsed = False
        assert len(card.objects) == 1 and _holds(card, sweep.run_button)
        assert dash.sweep is sweep
    finally:
        dash.state.close()
        if dash._sweep is not None:
            dash._sweep.close()
