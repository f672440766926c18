"""One served page, built off the server's event loop.

Bokeh builds a session's document on its event loop (``initialize_document`` runs
``app/main.py``), and a page's build is seconds of Python: Panel turning the dashboard into Bokeh
models. Every other page, websocket and run result waits for it (issue 22). Bokeh awaits the
application's ``on_session_created`` handlers before that build, so :class:`PrebuildHandler`,
added to the application by ``app/app_hooks.py``, builds the page there, on one worker thread,
into the session's own document: nobody else holds that document until the build returns, and
the loop gets the GIL back every switch interval instead of waiting for the whole build.
``app/main.py`` then finds the page built and only builds it itself when no prebuild happened
(a failure, or a server without the handler).
"""

from __future__ import annotations

import asyncio
import contextvars
import logging
import threading
import weakref
from concurrent.futures import ThreadPoolExecutor

import panel as pn
from bokeh.application.handlers.handler import Handler
from bokeh.core.validation.check import check_integrity, process_validation_issues
from bokeh.document import Document
from bokeh.models import ImportedStyleSheet
from bokeh.server import contexts
from bokeh.server.contexts import BokehSessionContext
from bokeh.settings import settings
from bokeh.util.token import get_token_payload
from panel.io import server as panel_server
from panel.io.location import Location
from panel.io.resources import LOCAL_DIST, patch_stylesheet
from panel.io.state import set_curdoc
from panel.util import edit_readonly

from app.render.text import as_html
from app.server.serving import client_address, gate
from app.state.warmup import KERNELS

log = logging.getLogger(__name__)

__all__ = ["BUILDS", "SPARES", "PrebuildHandler", "SparePages", "asks_default_page", "build_page",
           "dashboard_of", "install", "is_built", "use_local_panel_dist"]

#: Builds one page at a time: two builds at once would only share the GIL, and Panel's
#: per-server registries are then touched by one thread besides the loop's.
BUILDS = ThreadPoolExecutor(max_workers=1, thread_name_prefix="page-build")
_BUILT = "_consensus_page_built"
_DASHBOARD = "_consensus_dashboard"
_SPARE = "_consensus_spare"
_CSS = "_consensus_css_dist_url"
_PATCH_MODEL_CSS = panel_server.patch_model_css


def use_local_panel_dist(doc) -> None:
    """Name Panel's bundled stylesheets by this server's ``static/extensions/panel/`` route in
    the models of ``doc`` (call it before building the page).

    Panel learns that route (``dist_url``) only when it renders the page's HTML, which it does
    after the build, and patches the models built so far. A session that Bokeh builds for a
    websocket (the one made by the page's request expired first, as it does when the server is
    busy) never renders HTML, so its models keep cdn.holoviz.org URLs, which the page's
    Content-Security-Policy blocks and a closed network cannot reach (Panel issue #7073).
    Relative, as Panel's own: it resolves against the page's URL, behind a proxy prefix too.
    """
    variables = doc._template_variables
    if "dist_url" not in variables:
        rel = pn.state.rel_path
        variables["dist_url"] = f"{rel}/{LOCAL_DIST}" if rel else LOCAL_DIST


def build_page(doc, attach: bool = True) -> None:
    """The page of ``doc``'s session: the dashboard, or why it was not admitted
    (``app_hooks.on_session_created`` decided). Call it with ``doc`` as Panel's curdoc;
    ``attach=False`` for a page built ahead of its session (:class:`SparePages`)."""
    from app.components.dashboard import create_app

    refusal = gate.refusal(doc.session_context.id)
    if refusal:
        pn.pane.HTML('<div class="refused"><h2>This page was not opened</h2>'
                     f'<p>{as_html(refusal)}</p></div>').servable(
            title="Adaptive consensus explorer: busy")
        return
    use_local_panel_dist(doc)
    # The template adds its parts as ~26 document roots; Bokeh recomputes the document's
    # model graph after each one unless the model set is frozen (RESULTS.md, section 3).
    with doc.models.freeze():
        template = create_app(attach=attach)
        template.servable(title="Adaptive consensus explorer")
    setattr(doc, _DASHBOARD, template.dashboard)


def is_built(doc) -> bool:
    """Whether :class:`PrebuildHandler` already built ``doc``'s page."""
    return bool(getattr(doc, _BUILT, False))


def dashboard_of(doc):
    """The ``Dashboard`` built into ``doc`` (None for a refusal, or before the build)."""
    return getattr(doc, _DASHBOARD, None)


def _build_off_loop(application, doc, attach: bool = True) -> None:
    # Panel tells "on the document's thread" (models updated at once) from "elsewhere" (updates
    # queued for the loop) by this; during the build, this thread is the document's
    pn.state._thread_id_[doc] = threading.get_ident()
    prefix = getattr(application, "_set_session_prefix", None)
    if prefix is not None:  # Panel's base_url/rel_path of this page, which it sets after us
        prefix(doc)
    with set_curdoc(doc), KERNELS.building():
        build_page(doc, attach=attach)
        _patch_css_here(doc)
        if settings.perform_document_validation():
            # Bokeh validates the document after app/main.py, on the loop, walking each root's
            # references: done here on the models the build indexed, and that call made a no-op
            process_validation_issues(check_integrity(list(doc.models)))
            doc.validate = _validated
    setattr(doc, _BUILT, True)


def _validated() -> None:
    """A prebuilt document's ``validate``: it was validated off the loop."""


def _patch_css_here(doc) -> None:
    """What Panel's walk of every root does when it renders the page's HTML, on the loop (the
    page's style sheets pointed at ``dist_url``): done here, and marked for :func:`_css_once`."""
    dist_url = doc._template_variables.get("dist_url")
    if dist_url is None:
        return
    # the build's freeze ended with an index of the page's models: its style sheets are read
    # there, not by a walk of every root (no session listens yet, so nothing is held)
    for model in list(doc.models):
        if isinstance(model, ImportedStyleSheet):
            patch_stylesheet(model, dist_url)
    setattr(doc, _CSS, dist_url)


def _css_once(root, dist_url) -> None:
    """``panel.io.server.patch_model_css``, a no-op for a root whose document was patched for
    the same ``dist_url`` off the loop (:func:`_patch_css_here`)."""
    doc = root.document
    if doc is not None and getattr(doc, _CSS, None) == dist_url:
        return
    _PATCH_MODEL_CSS(root, dist_url=dist_url)


class PrebuildHandler(Handler):
    """An application handler whose ``on_session_created`` builds the page on :data:`BUILDS`;
    its ``modify_document`` (run on the loop) has nothing left to do."""

    def __init__(self, application) -> None:
        super().__init__()
        self._application = application

    def modify_document(self, doc) -> None:
        pass

    async def on_session_created(self, session_context) -> None:
        doc = session_context._document
        spare = getattr(doc, _SPARE, None)
        if spare is not None and await _adopt(spare, session_context):
            return
        loop = asyncio.get_running_loop()
        try:
            # a fresh context: the loop's own (its curdoc) is not the page's
            await loop.run_in_executor(BUILDS, contextvars.Context().run, _build_off_loop,
                                       self._application, doc)
        except Exception:  # the loop builds it then (app/main.py), and says what went wrong
            log.exception("page %s: the build off the event loop failed", session_context.id)
            doc.clear()


async def _adopt(spare: _Spare, session_context) -> bool:
    """The page built ahead in ``spare`` becomes ``session_context``'s: False if it cannot
    (its build failed), and the document is then emptied for the page's own build."""
    doc = spare.doc
    delattr(doc, _SPARE)
    try:
        await asyncio.wrap_future(spare.future)
    except Exception:
        log.exception("page %s: the page built ahead failed; building it now",
                      session_context.id)
        doc.clear()
        return False
    dashboard = dashboard_of(doc)
    if gate.refusal(session_context.id):  # SparePages.take asked the gate first
        log.error("page %s was refused after it took a page built ahead", session_context.id)
        dashboard.close()
        doc.clear()
        return False
    # the loop's document now, as Panel's initialize_document claims it: from another thread
    # (the build's), Panel would defer the attach's periodic callback until the websocket opens
    # and re-try it on every tick of the loop meanwhile
    pn.state._thread_id_[doc] = threading.get_ident()
    with set_curdoc(doc):
        _locate(doc, session_context.request)
        dashboard.attach(doc)
    return True


def _locate(doc, request) -> None:
    """A page built ahead learns its address from the request that took it, as Panel's
    ``Location`` of a page built for its request does (the share link's base)."""
    location = pn.state.location
    if location is None or request is None:
        return
    known = Location.from_request(request).param.values()
    with edit_readonly(location):
        location.param.update({k: known[k] for k in _ADDRESS if k in known})


#: What a Location knows of its request.
_ADDRESS = ("href", "protocol", "hostname", "port", "pathname", "search", "hash")


class _Spare:
    """One page built ahead: its document, the session context it was built for (a stand-in
    that Bokeh replaces when a request takes it) and its build's future."""

    def __init__(self, application, server_context) -> None:
        self.doc = Document()
        self.context = BokehSessionContext(f"built-ahead-{id(self.doc):x}", server_context,
                                           self.doc)
        self.context._request = _BLANK_REQUEST
        self.doc._session_context = weakref.ref(self.context)
        self.future = BUILDS.submit(contextvars.Context().run, _build_off_loop, application,
                                    self.doc, False)


class _BlankRequest:
    """What a page built ahead knows of its request: nothing (no link, the default page)."""

    arguments: dict = {}
    headers: dict = {}
    cookies: dict = {}
    remote_ip = None


_BLANK_REQUEST = _BlankRequest()


def asks_default_page(request, token: str | None = None) -> bool:
    """Whether a session's request asks for nothing but the default page: no argument but
    Bokeh's own (a share link's ``?s=``, a story's ``?story=`` or ``?presenter=1`` are built
    for their request). The arguments are the session's: its token's, else the request's."""
    arguments = None
    if token:
        try:
            arguments = get_token_payload(token).get("arguments")
        except Exception:
            return False
    if arguments is None:
        arguments = getattr(request, "arguments", None) or {}
    return all(str(name).startswith("bokeh-") for name in arguments)


#: Seconds after the last new session before the next page is built ahead: a build shares
#: the GIL with the loop, which is serving the new pages' scripts and first pulls.
REPLENISH_S = 8.0


class SparePages:
    """The next default page of each application, built before it is asked for (issue 22).

    A page's build is seconds of Python; a request for the default page takes the page built
    ahead (built, or being built: it waits for the rest). The next one is queued on
    :data:`BUILDS` once no new session came for :data:`REPLENISH_S`. Requests that find none,
    requests with arguments and requests the gate would refuse get a document of their own,
    built as before.

    Bokeh makes a session's document with ``Document()`` inside
    ``ApplicationContext.create_session_if_needed`` and awaits nothing before the
    application's ``on_session_created`` (the gate decides there): :meth:`install` wraps that
    method, so that the ``Document`` it makes is the spare when :meth:`take` allows.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._next: dict[int, _Spare] = {}
        self._server_context = {}
        self._timers: dict[int, threading.Timer] = {}

    def prepare(self, application, server_context=None) -> None:
        """Queue the next page of ``application`` (once; it is kept until a request takes it)."""
        with self._lock:
            if server_context is not None:
                self._server_context[id(application)] = server_context
            if id(application) in self._next:
                return
            self._next[id(application)] = _Spare(
                application, self._server_context.get(id(application)))

    def take(self, application, session_id: str, request, token: str | None):
        """A new session of ``application``: the page built ahead for its request, or None
        (build one for it). Either way the next page is built :data:`REPLENISH_S` later."""
        self._later(application)
        if not asks_default_page(request, token):
            return None
        if gate.would_refuse(session_id, client_address(_Headers(request, token))):
            return None  # its refusal is built into a document of its own
        with self._lock:
            spare = self._next.pop(id(application), None)
        if spare is None:
            return None
        setattr(spare.doc, _SPARE, spare)
        return spare.doc

    def _later(self, application) -> None:
        timer = threading.Timer(REPLENISH_S, self.prepare, (application,))
        timer.daemon = True
        with self._lock:
            previous = self._timers.get(id(application))
            if previous is not None:
                previous.cancel()
            self._timers[id(application)] = timer
        timer.start()

    def pending(self, application) -> _Spare | None:
        with self._lock:
            return self._next.get(id(application))


SPARES = SparePages()


class _Headers:
    """A request as :func:`app.server.serving.client_address` reads it, with the headers the
    session will see (its token's, else the request's)."""

    def __init__(self, request, token: str | None) -> None:
        headers = None
        if token:
            try:
                headers = get_token_payload(token).get("headers")
            except Exception:
                headers = None
        self.headers = headers if headers is not None else getattr(request, "headers", None)
        self.remote_ip = getattr(request, "remote_ip", None)


_ASKING: contextvars.ContextVar = contextvars.ContextVar("consensus_asking", default=None)
_CREATE_SESSION = contexts.ApplicationContext.create_session_if_needed


async def _create_session(self, session_id, request=None, token=None):
    """Bokeh's ``create_session_if_needed``, with what its ``Document()`` is asked for."""
    asking = _ASKING.set((self, session_id, request, token))
    try:
        return await _CREATE_SESSION(self, session_id, request, token)
    finally:
        _ASKING.reset(asking)


def _session_document() -> Document:
    """``Document()`` as Bokeh's server module calls it: the spare page when the session's
    request may take it (:meth:`SparePages.take`), else a new document."""
    asking = _ASKING.get()
    if asking is not None:
        context, session_id, request, token = asking
        application = context._application
        if any(isinstance(h, PrebuildHandler) for h in application.handlers):
            doc = SPARES.take(application, session_id, request, token)
            if doc is not None:
                return doc
    return Document()


def install(application, server_context=None) -> None:
    """Add :class:`PrebuildHandler` to ``application`` (a Bokeh Application), once, skip
    the stylesheet walk of a page's HTML for the pages it built (:func:`_css_once`) and, with
    the ``server_context`` of a running server, start building its next page
    (:class:`SparePages`)."""
    if not any(isinstance(h, PrebuildHandler) for h in application.handlers):
        application.add(PrebuildHandler(application))
    panel_server.patch_model_css = _css_once
    if server_context is not None:
        contexts.ApplicationContext.create_session_if_needed = _create_session
        contexts.Document = _session_document
        SPARES.prepare(application, server_context)
