"""A page's pull is serialised off the event loop, under the document's lock
(``app/server/pull.py``): the reply is Bokeh's own, the loop keeps ticking meanwhile, and a
locked callback waits for the end of the pull."""

from __future__ import annotations

import asyncio
import re
import threading
import time
import weakref

import pytest
from _served import Request, record_dashboards
from bokeh.document import Document
from bokeh.protocol import Protocol
from bokeh.server.contexts import BokehSessionContext
from bokeh.server.session import ServerSession
from tornado.ioloop import IOLoop

from app.components import page
from app.server import pull
from app.server.serving import gate


def _unbuffered(content: str) -> str:
    """A reply's JSON less its binary buffers' ids (new ones at every serialisation)."""
    return re.sub(r'"data":\{"id":"p\d+"\}', '"data":{}', content)


class _Connection:
    """What ``ServerSession._handle_pull`` reads of a websocket connection."""

    def __init__(self) -> None:
        self.protocol = Protocol()


@pytest.fixture
def built_doc(monkeypatch):
    built = record_dashboards(monkeypatch)
    doc = Document()
    context = BokehSessionContext("pull-test", None, doc)
    context._request = Request()
    doc._session_context = weakref.ref(context)
    gate.session_created("pull-test", "10.77.0.2")
    page._build_off_loop(None, doc)
    yield doc
    for dashboard in built:
        dashboard.state.close()
    gate.release("pull-test")


def test_the_pull_is_serialised_off_the_loop_under_the_lock(built_doc, monkeypatch):
    monkeypatch.setattr(ServerSession, "_handle_pull", ServerSession._handle_pull)
    threads = []
    reply = ServerSession._handle_pull.__wrapped__

    def recording(self, message, connection):
        threads.append(threading.get_ident())
        return reply(self, message, connection)

    monkeypatch.setattr(ServerSession._handle_pull, "__wrapped__", recording)
    pull.install()
    pull.install()  # once
    assert getattr(ServerSession._handle_pull, pull._INSTALLED)

    async def scenario():
        session = ServerSession("pull-test", built_doc, io_loop=IOLoop.current())
        request = Protocol().create("PULL-DOC-REQ")
        request.header["msgid"] = "m1"
        ticks, order = [], []
        done = asyncio.Event()

        async def ticker():
            while not done.is_set():
                await asyncio.sleep(0.005)
                ticks.append(time.monotonic())

        async def locked_after():
            await asyncio.sleep(0.01)  # asks for the lock while the pull holds it
            await session.with_document_locked(lambda: order.append(("locked", time.monotonic())))

        tick = asyncio.ensure_future(ticker())
        later = asyncio.ensure_future(locked_after())
        start = time.monotonic()
        answer = await session._handle_pull(request, _Connection())
        end = time.monotonic()
        # Bokeh's own reply to the same document (nothing can change it in between: the pull
        # held the lock until now, and this coroutine has not yielded since)
        expected = Protocol().create("PULL-DOC-REPLY", "m1", built_doc)
        await later
        done.set()
        await tick
        return answer, expected, start, end, ticks, order, threading.get_ident()

    answer, expected, start, end, ticks, order, loop_thread = asyncio.run(scenario())
    assert _unbuffered(answer.content_json) == _unbuffered(expected.content_json)
    assert len(answer.buffers) == len(expected.buffers) > 0
    assert threads and threads[0] != loop_thread
    during = sum(start < t < end for t in ticks)
    assert during >= 3, f"the loop ticked {during} times during a {end - start:.2f} s pull"
    assert order and order[0][1] >= end - 0.005, "a locked callback ran during the pull"
