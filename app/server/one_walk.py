"""One walk of a page's model graph per server callback, not one per change.

Bokeh re-walks every model of a document (``doc.models.recompute``: the references of each of
a page's thousands of models) after each change of a property that holds models: a pane's new
``objects``, a widget's ``stylesheets``, a figure's renderers. One browser event (a preset's
click) or one run result changes a dozen such properties, one after the other, in one callback
on the event loop, so a page walked its graph a dozen times in a row (issue 22's longest
stalls). :func:`one_walk` runs one synchronous update with the document's events held and its
model graph frozen: the graph is walked once when the update is over, and then the held
changes go to the browser, serialised after that walk (a model added while frozen is attached
to the document only by the walk: changes made to it before are in its full serialisation).

Nothing is held across callbacks or threads: what the update schedules (a next-tick callback,
a run's result) waits only for the end of that update, not for another callback.
:func:`install` makes Panel's handlers of the browser's events (a widget's changed value, a
button's click) run in :func:`one_walk`; the app's own next-tick callbacks use it directly.
"""

from __future__ import annotations

import functools
import threading
from contextlib import contextmanager

__all__ = ["install", "installed", "one_walk"]

_LOCK = threading.Lock()
_PATCHED = "_consensus_one_walk"


@contextmanager
def one_walk(doc):
    """Hold ``doc``'s events and freeze its model graph for one synchronous update: one walk of
    the graph at the end, then the changes sent (the freeze ends inside the hold)."""
    import panel as pn

    with pn.io.hold(doc), doc.models.freeze():
        yield


def _served_on_its_thread(doc) -> bool:
    from panel.io.state import state

    if doc is None or getattr(doc, "session_context", None) is None:
        return False  # a notebook's or a test's document: Panel sends its changes itself
    # on another thread Panel's hold sends the changes a tick later, and a freeze is not
    # thread-safe
    return state._thread_id_.get(doc) == threading.get_ident()


def _walked_once(method):
    @functools.wraps(method)
    def wrapper(self, doc, *args, **kwargs):
        if not _served_on_its_thread(doc):
            return method(self, doc, *args, **kwargs)
        with one_walk(doc):
            return method(self, doc, *args, **kwargs)

    setattr(wrapper, _PATCHED, True)
    return wrapper


def installed() -> bool:
    from panel.reactive import Syncable

    return all(getattr(getattr(Syncable, name), _PATCHED, False)
               for name in ("_change_event", "_process_bokeh_event"))


def install() -> None:
    """Run Panel's handlers of the browser's changes and events in :func:`one_walk` (once)."""
    from panel.reactive import Syncable

    with _LOCK:
        for name in ("_change_event", "_process_bokeh_event"):
            method = getattr(Syncable, name)
            if not getattr(method, _PATCHED, False):
                setattr(Syncable, name, _walked_once(method))
