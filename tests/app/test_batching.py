"""A served page's document changes are batched: one model-graph recompute and one patch per
callback (app/server/batching.py; issue 22: a preset switch re-walked the whole page's model
graph dozens of times on the event loop)."""

from __future__ import annotations

import asyncio
import threading

from bokeh.document import Document
from bokeh.document.events import ModelChangedEvent
from bokeh.models import Div
from bokeh.protocol import Protocol
from bokeh.protocol.messages.patch_doc import patch_doc
from bokeh.server.session import ServerSession
from tornado.ioloop import IOLoop

from app.server import batching


def test_a_block_that_changes_no_model_reference_walks_nothing(monkeypatch):
    doc = Document()
    div = Div(text="a")
    doc.add_root(div)
    calls = []
    real = doc.models.recompute
    monkeypatch.setattr(doc.models, "recompute", lambda: (calls.append(1), real()))
    with batching.coalesced(doc):
        div.text = "b"  # a string: no model reachable changes
    assert calls == [] and doc.models._freeze_count == 0
    with batching.coalesced(doc):
        doc.add_root(Div(text="c"))  # a root: the graph changes
    assert calls == [1]
    assert {m.id for r in doc.roots for m in r.references()} == set(doc.models._models)
    with batching.coalesced(doc):
        div.styles = {"color": "red"}
        div.stylesheets = [":host { color: red; }"]
        with batching.coalesced(doc):  # nested: the outer block walks, once
            div.tags = [Div(text="tagged")]
        assert calls == [1]
    assert calls == [1, 1]
    assert doc.models.get_by_id(div.tags[0].id) is div.tags[0]


def test_coalesced_keeps_an_enclosing_hold():
    doc = Document()
    doc.add_root(Div(text="a"))
    doc.hold("combine")
    with batching.coalesced(doc):
        pass
    assert doc.callbacks.hold_value == "combine"  # not released by the inner block
    doc.unhold()


def test_a_browser_patch_runs_batched_and_a_session_callback_does_not(monkeypatch):
    monkeypatch.setattr(batching, "_INSTALLED", False)
    monkeypatch.setattr(patch_doc, "apply_to_document", patch_doc.apply_to_document)
    # Bokeh's own takes the session's lock (async); what it wraps is what is checked here
    monkeypatch.setattr(ServerSession, "with_document_locked",
                        lambda self, func, *args, **kwargs: func(*args, **kwargs))
    batching.install()
    source = Document()
    div = Div(text="before")
    source.add_root(div)
    served = Document.from_json(source.to_json())
    seen = []
    real_apply = served.apply_json_patch

    def apply_json_patch(*args, **kwargs):  # a click's Python callbacks run in here
        seen.append((served.callbacks.hold_value, served.models._freeze_count))
        return real_apply(*args, **kwargs)

    monkeypatch.setattr(served, "apply_json_patch", apply_json_patch)
    message = Protocol().create("PATCH-DOC", [ModelChangedEvent(source, div, "text", "after")])
    message.apply_to_document(served)
    assert seen == [("combine", 1)]
    assert served.roots[0].text == "after"
    assert served.callbacks.hold_value is None and served.models._freeze_count == 0

    class Session:  # what the wrapper reads of a ServerSession
        document = served

    inside = []
    ServerSession.with_document_locked(
        Session(), lambda: inside.append((served.callbacks.hold_value,
                                          served.models._freeze_count)))
    # held there, a run's last status never reached the page (see batching's docstring)
    assert inside == [(None, 0)]
    assert served.callbacks.hold_value is None and served.models._freeze_count == 0


def test_a_pulled_document_is_serialised_off_the_loop(monkeypatch):
    monkeypatch.setattr(batching, "_INSTALLED", False)
    for name in ("with_document_locked", "_handle_pull"):
        monkeypatch.setattr(ServerSession, name, getattr(ServerSession, name))
    monkeypatch.setattr(patch_doc, "apply_to_document", patch_doc.apply_to_document)
    batching.install()
    doc = Document()
    doc.add_root(Div(text="pulled"))
    threads = []
    real = doc.to_json

    def to_json(*args, **kwargs):
        threads.append(threading.get_ident())
        return real(*args, **kwargs)

    monkeypatch.setattr(doc, "to_json", to_json)

    class Connection:
        protocol = Protocol()

    async def pull():
        connection = Connection()
        connection.session = ServerSession("pull-test", doc, io_loop=IOLoop.current())
        reply = await ServerSession.pull(Protocol().create("PULL-DOC-REQ"), connection)
        return threading.get_ident(), reply

    loop_thread, reply = asyncio.run(pull())
    assert reply.msgtype == "PULL-DOC-REPLY"
    assert [r["attributes"]["text"] for r in reply.content["doc"]["roots"]] == ["pulled"]
    assert len(threads) == 1 and threads[0] != loop_thread


def test_a_bokeh_without_the_private_parts_serves_unbatched(monkeypatch, caplog):
    # another Bokeh may lack what install() wraps: the server must still start, unpatched
    monkeypatch.setattr(batching, "_INSTALLED", False)
    monkeypatch.delattr(ServerSession, "_handle_pull")
    apply = patch_doc.apply_to_document
    with caplog.at_level("WARNING", logger=batching.__name__):
        batching.install()
    assert "ServerSession._handle_pull" in caplog.text
    assert patch_doc.apply_to_document is apply
