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
from concurrent.futures import ThreadPoolExecutor

import panel as pn
from bokeh.application.handlers.handler import Handler
from bokeh.core.validation.check import check_integrity, process_validation_issues
from bokeh.models import ImportedStyleSheet
from bokeh.settings import settings
from panel.io import server as panel_server
from panel.io.resources import LOCAL_DIST, patch_stylesheet
from panel.io.state import set_curdoc

from app.render.text import as_html
from app.server.serving import gate
from app.state.warmup import KERNELS

log = logging.getLogger(__name__)

__all__ = ["BUILDS", "PrebuildHandler", "build_page", "install", "is_built", "use_local_panel_dist"]

#: Builds one page at a time: two builds at once would only share the GIL, and Panel's
#: per-server registries are then touched by one thread besides the loop's.
BUILDS = ThreadPoolExecutor(max_workers=1, thread_name_prefix="page-build")
_BUILT = "_consensus_page_built"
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


def build_page(doc) -> None:
    """The page of ``doc``'s session: the dashboard, or why it was not admitted
    (``app_hooks.on_session_created`` decided). Call it with ``doc`` as Panel's curdoc."""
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
        create_app().servable(title="Adaptive consensus explorer")


def is_built(doc) -> bool:
    """Whether :class:`PrebuildHandler` already built ``doc``'s page."""
    return bool(getattr(doc, _BUILT, False))


def _build_off_loop(application, doc) -> None:
    # Panel tells "on the document's thread" (models updated at once) from "elsewhere" (updates
    # queued for the loop) by this; during the build, this thread is the document's
    pn.state._thread_id_[doc] = threading.get_ident()
    prefix = getattr(application, "_set_session_prefix", None)
    if prefix is not None:  # Panel's base_url/rel_path of this page, which it sets after us
        prefix(doc)
    with set_curdoc(doc), KERNELS.building():
        build_page(doc)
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
        loop = asyncio.get_running_loop()
        try:
            # a fresh context: the loop's own (its curdoc) is not the page's
            await loop.run_in_executor(BUILDS, contextvars.Context().run, _build_off_loop,
                                       self._application, doc)
        except Exception:  # the loop builds it then (app/main.py), and says what went wrong
            log.exception("page %s: the build off the event loop failed", session_context.id)
            doc.clear()


def install(application) -> None:
    """Add :class:`PrebuildHandler` to ``application`` (a Bokeh Application), once, and skip
    the stylesheet walk of a page's HTML for the pages it built (:func:`_css_once`)."""
    if not any(isinstance(h, PrebuildHandler) for h in application.handlers):
        application.add(PrebuildHandler(application))
    panel_server.patch_model_css = _css_once
