"""One model-graph recompute and one patch per callback on a served page's document.

Bokeh recomputes a document's whole model graph (every model reachable from its ~26 roots)
after each property change whose old or new value holds a model, which a Panel pane's update
does (its stylesheets): a preset switch made dozens of such changes, each a walk of thousands
of models, all on the event loop (issue 22). Bokeh's ``doc.models.freeze()`` defers that walk to
the end of the block. :func:`install` wraps the two ways the loop changes a session's document
-- a session callback (next tick, timeout, periodic: ``ServerSession.with_document_locked``)
and a browser's patch (a click, a slider: ``patch_doc.apply_to_document``) -- in a hold
(events combined, sent once at the end) and a freeze, the hold outermost, so that the graph is
recomputed (new models attached) before the held events are serialised.
"""

from __future__ import annotations

import functools
from contextlib import contextmanager

__all__ = ["coalesced", "install"]

_INSTALLED = False


@contextmanager
def coalesced(doc):
    """Hold ``doc``'s change events and freeze its model graph for the block (nestable: an
    enclosing hold is kept, Bokeh's freeze is counted)."""
    held = doc.callbacks.hold_value
    if held is None:
        doc.hold("combine")
    try:
        with doc.models.freeze():
            yield
    finally:
        if held is None:
            doc.unhold()


def install() -> None:
    """Wrap Bokeh's server-side document changes in :func:`coalesced` (idempotent)."""
    global _INSTALLED
    if _INSTALLED:
        return
    from bokeh.protocol.messages.patch_doc import patch_doc
    from bokeh.server.session import ServerSession

    original_locked = ServerSession.with_document_locked

    def with_document_locked(self, func, *args, **kwargs):
        doc = self.document

        @functools.wraps(func)
        def batched(*a, **kw):
            with coalesced(doc):
                return func(*a, **kw)

        return original_locked(self, batched, *args, **kwargs)

    original_apply = patch_doc.apply_to_document

    def apply_to_document(self, doc, setter=None):
        with coalesced(doc):
            return original_apply(self, doc, setter)

    ServerSession.with_document_locked = with_document_locked
    patch_doc.apply_to_document = apply_to_document
    _INSTALLED = True
