"""One model-graph recompute and one patch per callback on a served page's document.

Bokeh recomputes a document's whole model graph (every model reachable from its ~26 roots)
after each property change whose old or new value holds a model, which a Panel pane's update
does (its stylesheets): a preset switch made dozens of such changes, each a walk of thousands
of models, all on the event loop (issue 22). Bokeh's ``doc.models.freeze()`` defers that walk to
the end of the block. :func:`install` wraps a browser's patch (a click, a slider:
``patch_doc.apply_to_document``) in a hold (events combined, sent once at the end) and a freeze,
the hold outermost, so that the graph is recomputed (new models attached) before the held
events are serialised. Session callbacks (next tick, timeout, periodic) are not wrapped: held
there, a run's last status never reached the page (tests/browser/test_dashboard.py's bad
matrix entry stayed at "Running 100 paths…"); the page's own deliveries hold the document
themselves (``pn.io.hold``).

It also serialises a page's whole document for the browser's first pull (``PULL-DOC-REPLY``,
every model of the page) on a worker thread, with the session's document lock held as Bokeh
holds it: nothing on the loop changes the document meanwhile, and the loop keeps serving.
"""

from __future__ import annotations

import asyncio
import logging
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

__all__ = ["coalesced", "install"]

log = logging.getLogger(__name__)

_INSTALLED = False
_TRACKING = False
#: Set on a document's model manager when its graph was invalidated (see :func:`coalesced`).
_INVALIDATED = "_consensus_invalidated"
#: Serialises the documents that browsers pull (one at a time: they share the GIL anyway).
PULLS = ThreadPoolExecutor(max_workers=1, thread_name_prefix="doc-pull")


@contextmanager
def coalesced(doc):
    """Hold ``doc``'s change events and freeze its model graph for the block (nestable: an
    enclosing hold is kept, an enclosing block recomputes). The graph is recomputed at the end
    only if the block changed it (a model-valued property or the roots): most callbacks
    (a status line, a progress tick) change none, and a walk of the page costs what the
    batching saves."""
    _track_invalidations()
    models = doc.models
    held = doc.callbacks.hold_value
    if held is None:
        doc.hold("combine")
    roots = [r.id for r in doc.roots]
    outer = getattr(models, _INVALIDATED, False)
    setattr(models, _INVALIDATED, False)
    models._push_freeze()
    try:
        yield
    finally:
        if not hasattr(doc, "_roots"):  # the block destroyed the document (a discarded session)
            models._freeze_count -= 1
        else:
            changed = getattr(models, _INVALIDATED, False) or [r.id for r in doc.roots] != roots
            setattr(models, _INVALIDATED, outer or changed)  # an enclosing block's walk
            if changed:
                models._pop_freeze()  # recomputes when no other freeze is left
            else:
                models._freeze_count -= 1
            if held is None:
                doc.unhold()


def _track_invalidations() -> None:
    """Mark a model manager whose graph was invalidated (Bokeh recomputes it unless frozen)."""
    global _TRACKING
    if _TRACKING:
        return
    from bokeh.document.models import DocumentModelManager

    original = DocumentModelManager.invalidate

    def invalidate(self) -> None:
        setattr(self, _INVALIDATED, True)
        original(self)

    DocumentModelManager.invalidate = invalidate
    _TRACKING = True


def install() -> None:
    """Wrap Bokeh's server-side document changes in :func:`coalesced` (idempotent)."""
    global _INSTALLED
    if _INSTALLED:
        return
    from bokeh.document.models import DocumentModelManager
    from bokeh.protocol.messages.patch_doc import patch_doc
    from bokeh.server.session import ServerSession, _needs_document_lock

    # Bokeh's private parts this leans on (checked on 3.9): without them, serve unbatched
    needed = [(ServerSession, "_handle_pull"),
              (patch_doc, "apply_to_document"), (DocumentModelManager, "_push_freeze"),
              (DocumentModelManager, "_pop_freeze"), (DocumentModelManager, "invalidate")]
    missing = [f"{owner.__name__}.{name}" for owner, name in needed if not hasattr(owner, name)]
    if missing:
        log.warning("this Bokeh has no %s: pages' changes are not batched", ", ".join(missing))
        _INSTALLED = True
        return
    original_apply = patch_doc.apply_to_document

    def apply_to_document(self, doc, setter=None):
        with coalesced(doc):
            return original_apply(self, doc, setter)

    @_needs_document_lock
    def _handle_pull(self, message, connection):
        # an awaitable: Bokeh's lock wrapper awaits it with the lock still held
        return asyncio.get_running_loop().run_in_executor(
            PULLS, connection.protocol.create, "PULL-DOC-REPLY", message.header["msgid"],
            self.document)

    ServerSession._handle_pull = _handle_pull
    patch_doc.apply_to_document = apply_to_document
    _INSTALLED = True
