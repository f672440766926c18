"""What a page's build does on the server's event loop: no stack inspection, no sweep until its
card is opened (issue 22: the page build held the loop for seconds under load)."""

from __future__ import annotations

import asyncio
import gc
import inspect
import threading
import time
import weakref

import panel as pn
import pytest
from _served import Request, record_dashboards
from bokeh.application import Application
from bokeh.application.handlers.directory import DirectoryHandler
from bokeh.document import Document
from bokeh.models import ImportedStyleSheet
from bokeh.server.contexts import BokehSessionContext
from panel.io import server as panel_server
from panel.io.resources import CDN_DIST
from panel.io.state import set_curdoc

from app.components.dashboard import create_app
from app.components.sweep_tab import SweepTab
from app.server.resources import ASSETS
from app.server.serving import gate


@pytest.fixture
def served_page(monkeypatch):
    """``build()``: one page of the ``app`` directory built as ``panel serve app`` builds it
    (Bokeh's directory handler running app/main.py in a session's document); its Dashboard."""
    built = record_dashboards(monkeypatch)
    application = Application(DirectoryHandler(filename=str(ASSETS.parent / "app")))
    sessions = []

    def build():
        sid = f"page-build-{len(sessions)}"
        doc = Document()
        context = BokehSessionContext(sid, None, doc)
        context._request = Request()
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


def test_a_served_page_is_built_off_the_event_loop_which_keeps_running(monkeypatch):
    """``panel serve app``'s order: the application's ``on_session_created`` handlers (awaited on
    the loop), then ``initialize_document`` (app/main.py, synchronous on the loop). The page is
    built by the first, on another thread, while the loop keeps ticking; main.py builds nothing
    more. The loop's ticks go on inside the build's window (a build on the loop runs none there:
    that is the stall); counted, not timed, so that a loaded machine cannot fail it."""
    from panel.io.application import Application as PanelApplication

    from app.components import page
    from app.state.warmup import KERNELS

    builds, held = [], []
    real = page.build_page

    def recording(doc):
        held.append(KERNELS.builds)  # the server's warm-up waits while it is 1
        t0, c0 = time.monotonic(), time.thread_time()
        real(doc)
        builds.append((threading.get_ident(), time.thread_time() - c0, t0, time.monotonic()))

    monkeypatch.setattr(page, "build_page", recording)
    checked = []
    real_check = page.check_integrity
    monkeypatch.setattr(page, "check_integrity",
                        lambda models: checked.append(set(models)) or real_check(models))
    dashboards = record_dashboards(monkeypatch)
    application = PanelApplication(DirectoryHandler(filename=str(ASSETS.parent / "app")))
    page.install(application)
    page.install(application)  # once
    assert sum(isinstance(h, page.PrebuildHandler) for h in application.handlers) == 1
    sid = "page-build-off-loop"
    doc = Document()
    context = BokehSessionContext(sid, None, doc)
    context._request = Request()
    doc._session_context = weakref.ref(context)
    gate.session_created(sid, "127.0.0.1")
    ticks = []

    async def session():
        done = asyncio.Event()

        async def ticker():
            while not done.is_set():
                await asyncio.sleep(0.005)
                ticks.append(time.monotonic())

        tick = asyncio.ensure_future(ticker())
        await asyncio.sleep(0.02)
        await application.on_session_created(context)
        done.set()
        await tick
        return threading.get_ident()

    # as the server is once warm (app.state.jobs freezes the warm heap): a full collection,
    # which holds the GIL, then scans this page's objects, not every module's
    gc.collect()
    gc.freeze()
    try:
        loop_thread = asyncio.run(session())
        with set_curdoc(doc):
            application.initialize_document(doc)
        assert len(builds) == 1, "the page was built more than once (or never)"
        assert held == [1] and KERNELS.builds == 0
        # Bokeh's validation ran on the build's thread, once, on every model of the page
        assert checked == [set(doc.models)]
        assert not real_check(list(doc.models)).error
        thread, cpu, start, end = builds[0]
        assert thread != loop_thread
        assert page.is_built(doc) and doc.title == "Adaptive consensus explorer"
        assert len(doc.roots) > 5
        assert cpu > 0.05
        during = sum(start < t < end for t in ticks)
        assert during >= 3, f"the loop ticked {during} times during a {end - start:.2f} s build"
        # Panel's walk of the page's stylesheets for its HTML was done on the build's thread:
        # every stylesheet names this server's dist, and the HTML's walk is skipped (only for
        # that dist_url)
        dist_url = doc._template_variables["dist_url"]
        sheets = [m for m in doc.models if isinstance(m, ImportedStyleSheet)]
        assert sheets and not [m.url for m in sheets if m.url.startswith(CDN_DIST)]
        walked = []
        monkeypatch.setattr(page, "_PATCH_MODEL_CSS", lambda root, dist_url: walked.append(1))
        for root in doc.roots:
            panel_server.patch_model_css(root, dist_url=dist_url)
        assert walked == []
        panel_server.patch_model_css(doc.roots[0], dist_url="elsewhere/")
        assert walked == [1]

    finally:
        gc.unfreeze()
        for dash in dashboards:
            dash.state.close()
        gate.release(sid)


def test_the_served_page_imports_no_scipy_stats():
    # scipy.stats' import was a fifth of a server's start to its first page (issue 22); the
    # engine's quantiles come from scipy.special
    import subprocess
    import sys
    code = ("import sys\nimport app.app_hooks, app.state.jobs, app.components.dashboard, "
            "app.components.page, engine.cli\nprint('scipy.stats' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, cwd=str(ASSETS.parent))
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "False"
