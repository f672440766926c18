"""One walk of a page's model graph per server callback, not one per change.

Bokeh re-walks every model of a document (``doc.models.recompute``: the references of each of
a page's hundreds of models) after each change of a property that holds models: a pane's new
``objects``, a widget's ``stylesheets``, a figure's renderers. One browser event (a preset's
click) or one run result changes several such properties, one after the other, in one callback
on the event loop, so a page walked its graph that many times in a row (issue 22's longest
stalls). :func:`one_walk` runs one synchronous update with the document's events held and its
model graph frozen: the graph is walked once when the update is over, and only if it changed
(Bokeh's own freeze walks it at every end); then the held changes go to the browser,
serialised after that walk (a model added while frozen is attached to the document only by
the walk: changes made to it before are in its full serialisation).

Nothing is held across callbacks or threads: what the update schedules (a next-tick callback,
a run's result) waits only for the end of that update, not for another callback.
:func:`install` makes Panel's handlers of the browser's events (a widget's changed value, a
button's click) run in :func:`one_walk`; the app's own next-tick callbacks use it directly.

Most of those walks had one cause: a text pane (HTML, Markdown, an alert) sends all its
properties with each new text, ``stylesheets`` too, computed there from the default theme
rather than the page's design: each pane's first new text replaced its style sheets (a walk,
and the browser restyling the pane). :func:`install` also keeps a text pane's style sheets
when only its text changes, so that a new text changes no model-valued property.

The walk itself reads each model's stored values (:func:`references`): Bokeh's reads every
property that may hold models through its descriptor, which recomputes the default of each
unset one (a theme lookup and a copy) at every walk, and that was most of a walk's time. A
default Bokeh does not store is immutable and holds no model (``has_unstable_default``; the
test suite checks every model class for it), so the stored values reach the same models.
"""

from __future__ import annotations

import functools
import threading
from contextlib import contextmanager

__all__ = ["install", "installed", "one_walk", "references"]

_LOCK = threading.Lock()
_PATCHED = "_consensus_one_walk"
#: Set on a document's model manager when its graph was invalidated (see :func:`_frozen`).
_INVALIDATED = "_consensus_invalidated"


@contextmanager
def one_walk(doc):
    """Hold ``doc``'s events and freeze its model graph for one synchronous update: one walk of
    the graph at the end if the update changed it, then the changes sent (the freeze ends
    inside the hold)."""
    import panel as pn

    with pn.io.hold(doc), _frozen(doc.models):
        yield


@contextmanager
def _frozen(models):
    """``models.freeze()``, whose end walks the graph only if it was invalidated meanwhile:
    Bokeh's walks it at every end, and most updates (a status line, a progress tick, a
    source's data) change no model-valued property."""
    _track_invalidations()
    outer = getattr(models, _INVALIDATED, False)
    setattr(models, _INVALIDATED, False)
    models._push_freeze()
    try:
        yield
    finally:
        changed = getattr(models, _INVALIDATED, False)
        setattr(models, _INVALIDATED, outer or changed)  # an enclosing freeze walks then
        if changed:
            models._pop_freeze()  # walks unless another freeze is still open
        else:
            models._freeze_count -= 1


def _track_invalidations() -> None:
    """Mark a document's model manager when its graph may have changed: invalidated (a change
    of a property that holds models) or a nested freeze ended (Bokeh's ``add_root`` and
    ``remove_root``, Panel's update of a model-valued property, each counting on that end to
    walk the graph)."""
    from bokeh.document.models import DocumentModelManager

    with _LOCK:
        for name in ("invalidate", "_pop_freeze"):
            original = getattr(DocumentModelManager, name)
            if getattr(original, _PATCHED, False):
                continue
            setattr(DocumentModelManager, name, _marking(original))


def _marking(original):
    @functools.wraps(original)
    def method(self) -> None:
        setattr(self, _INVALIDATED, True)
        original(self)

    setattr(method, _PATCHED, True)
    return method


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


def references(model) -> set:
    """Every model reachable from ``model``, itself included: Bokeh's
    ``Model.references()``, read from the values each model stores (an explicit value, a
    theme's, or the mutable default Bokeh built with the model), not through its descriptors."""
    from bokeh.model.util import visit_value_and_its_immediate_references

    found: dict = {}
    queued = [model]

    def queue(child) -> None:
        if child.id not in found:
            queued.append(child)

    while queued:
        obj = queued.pop()
        if obj.id in found:
            continue
        found[obj.id] = obj
        values, defaults = obj._property_values, obj._unstable_default_values
        themed = obj.themed_values()
        for attr in type(obj).properties_with_refs():
            if attr in values:
                child = values[attr]
            elif themed is not None and attr in themed:
                child = getattr(obj, attr)  # a theme's value: Bokeh stores it on first read
            elif attr in defaults:
                child = defaults[attr]
            else:
                continue  # a default Bokeh did not store: immutable, no model in it
            visit_value_and_its_immediate_references(child, queue)
    return set(found.values())


def _references(self) -> set:
    return references(self)


def installed() -> bool:
    from bokeh.model import Model
    from panel.reactive import Syncable

    return getattr(Model.references, _PATCHED, False) and all(
        getattr(getattr(Syncable, name), _PATCHED, False)
        for name in ("_change_event", "_process_bokeh_event"))


def install() -> None:
    """Run Panel's handlers of the browser's changes and events in :func:`one_walk`, keep a
    text pane's equal style sheets, and walk a model graph by :func:`references` (once)."""
    from bokeh.model import Model
    from panel.pane.markup import HTMLBasePane
    from panel.reactive import Syncable

    with _LOCK:
        if not getattr(Model.references, _PATCHED, False):
            setattr(_references, _PATCHED, True)
            Model.references = _references
        for name in ("_change_event", "_process_bokeh_event"):
            method = getattr(Syncable, name)
            if not getattr(method, _PATCHED, False):
                setattr(Syncable, name, _walked_once(method))
        if not getattr(HTMLBasePane._update, _PATCHED, False):
            HTMLBasePane._update = _keeping_sheets(HTMLBasePane._update)


def _keeping_sheets(update):
    """``HTMLBasePane._update`` (a new text: every property sent again) less ``stylesheets``:
    Panel keeps them in step with the pane's ``stylesheets`` and design by their own watchers,
    and here it computes them from the pane's default theme, not the page's design."""
    @functools.wraps(update)
    def wrapper(self, ref, model):
        get_properties = type(self)._get_properties

        def properties(doc):
            props = get_properties(self, doc)
            props.pop("stylesheets", None)
            return props

        self._get_properties = properties  # this call's, on the instance
        try:
            return update(self, ref, model)
        finally:
            del self._get_properties

    setattr(wrapper, _PATCHED, True)
    return wrapper
