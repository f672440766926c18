"""The next default page built before it is asked for (``app/components/page.py``'s
``SparePages``), through Bokeh's own session creation (``ApplicationContext``), no HTTP."""

from __future__ import annotations

import asyncio
import time

import pytest
from _served import Request, record_dashboards
from bokeh.application.handlers.directory import DirectoryHandler
from bokeh.server import contexts
from bokeh.server.callbacks import PeriodicCallback
from bokeh.util.token import generate_jwt_token
from panel.io.application import Application as PanelApplication
from tornado.ioloop import IOLoop

from app.components import page
from app.server.resources import ASSETS
from app.server.serving import gate

#: A client address of these tests only (the gate counts pages per address).
CLIENT = "10.77.0.1"


class ClientRequest(Request):
    remote_ip = CLIENT

    def __init__(self, arguments: dict | None = None) -> None:
        self.arguments = arguments or {}


@pytest.fixture
def served(monkeypatch):
    """(application context, its dashboards as built, the ``on_disconnect`` calls): the app
    directory as ``panel serve app`` loads it, with page.install's patches undone after."""
    monkeypatch.setattr(contexts, "Document", contexts.Document)
    monkeypatch.setattr(contexts.ApplicationContext, "create_session_if_needed",
                        contexts.ApplicationContext.create_session_if_needed)
    monkeypatch.setattr(page, "REPLENISH_S", 0.2)
    monkeypatch.setattr(page, "SPARES", page.SparePages())
    built = record_dashboards(monkeypatch)
    hooked = []
    real_hook = gate.on_disconnect
    monkeypatch.setattr(gate, "on_disconnect",
                        lambda sid, callback: (hooked.append((sid, callback)),
                                               real_hook(sid, callback)))
    sessions = []

    async def make():
        application = PanelApplication(DirectoryHandler(filename=str(ASSETS.parent / "app")))
        context = contexts.ApplicationContext(application, io_loop=IOLoop.current(),
                                              url="/app")
        page.install(application, context.server_context)
        return context

    async def open_page(context, sid, arguments=None, token=None):
        sessions.append(sid)
        return await context.create_session_if_needed(sid, ClientRequest(arguments), token)

    yield make, open_page, built, hooked
    for dashboard in built:
        dashboard.close()
    for sid in sessions:
        gate.release(sid)


def _run(coro):
    return asyncio.run(coro)


def test_a_request_for_the_default_page_takes_the_page_built_ahead(served):
    make, open_page, built, hooked = served

    async def scenario():
        context = await make()
        application = context.application
        spare = page.SPARES.pending(application)
        assert spare is not None, "no page is built ahead when the server starts"
        await asyncio.wrap_future(spare.future)
        assert len(built) == 1 and hooked == []  # built, and not yet any session's
        session = await open_page(context, "spare-1")
        assert session.document is spare.doc
        assert page.is_built(session.document) and len(built) == 1  # no second build
        dashboard = page.dashboard_of(session.document)
        assert dashboard is built[0]
        # attached to the session that took it: its runs stop when that websocket closes, and
        # its idle check is a periodic callback of the session (not a retry on every tick)
        assert hooked == [("spare-1", dashboard.cancel_runs)]
        assert any(isinstance(cb, PeriodicCallback) for cb in session.document.session_callbacks)
        assert session.document.session_context.id == "spare-1"
        # the next one is built a while later, not at once
        assert page.SPARES.pending(application) is None
        deadline = time.monotonic() + 30
        while page.SPARES.pending(application) is None:
            assert time.monotonic() < deadline, "the next page was never built ahead"
            await asyncio.sleep(0.05)
        following = page.SPARES.pending(application)
        await asyncio.wrap_future(following.future)
        second = await open_page(context, "spare-2")
        assert second.document is following.doc and len(built) == 2

    _run(scenario())


def test_a_link_or_a_refused_request_gets_a_document_of_its_own(served, monkeypatch):
    make, open_page, built, hooked = served

    async def scenario():
        context = await make()
        spare = page.SPARES.pending(context.application)
        await asyncio.wrap_future(spare.future)
        # a share link (its own arguments; also when they come in the session's token)
        linked = await open_page(context, "spare-link", {"presenter": [b"1"]})
        assert linked.document is not spare.doc and page.is_built(linked.document)
        token = generate_jwt_token("spare-token", extra_payload={"arguments": {"story": [b"x"]}})
        tokened = await open_page(context, "spare-token", token=token)
        assert tokened.document is not spare.doc
        assert page.SPARES.pending(context.application) is spare  # still there
        # a request the gate turns away: its refusal, and the page built ahead stays
        monkeypatch.setattr(gate, "per_client", 2)
        refused = await open_page(context, "spare-refused")
        assert refused.document is not spare.doc
        assert page.dashboard_of(refused.document) is None
        assert gate.refusal("spare-refused")
        assert page.SPARES.pending(context.application) is spare
        assert spare.doc.session_context.id.startswith("built-ahead-")

    _run(scenario())


@pytest.mark.parametrize(("arguments", "token_arguments", "default"), [
    ({}, None, True),
    ({"bokeh-session-id": [b"x"], "bokeh-absolute-url": [b"y"]}, None, True),
    ({"s": [b"abc"]}, None, False),
    ({"story": [b"network_matters"]}, None, False),
    ({"s": [b"abc"]}, {}, True),  # the session's arguments are its token's
    ({}, {"presenter": [b"1"]}, False),
])
def test_which_requests_ask_for_the_default_page(arguments, token_arguments, default):
    token = None
    if token_arguments is not None:
        token = generate_jwt_token("t", extra_payload={"arguments": token_arguments})
    assert page.asks_default_page(ClientRequest(arguments), token) is default


def test_each_new_session_puts_the_next_build_off(monkeypatch):
    # a build shares the GIL with the loop serving the new pages: it waits for a quiet spell
    made = []

    class Spare:  # what SparePages keeps, without building a page
        def __init__(self, application, server_context):
            made.append(time.monotonic())

    monkeypatch.setattr(page, "_Spare", Spare)
    monkeypatch.setattr(page, "REPLENISH_S", 1.0)
    spares, application = page.SparePages(), object()
    link = ClientRequest({"s": [b"abc"]})  # takes no spare: only the timer matters
    start = time.monotonic()
    spares.take(application, "a", link, None)
    time.sleep(0.5)
    spares.take(application, "b", link, None)
    second = time.monotonic()
    time.sleep(0.8)  # 1.3 s after the first session, 0.8 s after the second
    assert made == [], "the next page was built while sessions were still arriving"
    deadline = start + 10
    while not made:
        assert time.monotonic() < deadline, "the next page was never built"
        time.sleep(0.02)
    assert made[0] - second >= 0.95
    assert spares.pending(application) is not None
