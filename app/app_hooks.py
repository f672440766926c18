"""Server lifecycle hooks of the ``app`` directory application (run once per server)."""

from __future__ import annotations

import logging

log = logging.getLogger(__name__)


def on_server_loaded(server_context) -> None:
    """Install the security headers and the websocket Origin rule, the event-loop lag monitor,
    one model-graph walk per browser event (``app/components/one_walk.py``), a page's pull
    serialised off the loop (``app/server/pull.py``), and start compiling
    (or loading from the numba cache) every kernel variant the pages use.

    The warm-up runs on a background thread (``app.state.warmup.KERNELS``): the server answers at
    once, and a run that arrives before the kernels are ready waits for them, saying so in
    the page. ``make run`` runs ``python -m engine warm`` first, so that this only loads."""
    from app.components import one_walk
    from app.server import lag_monitor, pull
    from app.server.serving import install
    from app.state.warmup import KERNELS

    install()
    one_walk.install()  # one walk of a page's model graph per browser event
    if server_context is not None:  # served: this runs on the server's event loop
        lag_monitor.install()
        pull.install()  # a page's pull serialised off the loop
        # the page's modules, before the server listens: the first page would import them on
        # the event loop (and a background import would hold the import lock it waits for)
        import app.components.dashboard  # noqa: F401
        from app.components import page

        # every page is then built on a worker thread before Bokeh's loop-side build
        page.install(server_context.application_context.application)
    KERNELS.start()


def on_session_created(session_context) -> None:
    """Admit the page or record why not (at most so many open, so many per client address,
    so many per address a minute); ``app/main.py`` then builds the dashboard or a refusal."""
    from app.server import lag_monitor
    from app.server.serving import client_address, gate

    lag_monitor.install()  # the loop that serves the pages (once per loop)
    gate.session_created(session_context.id, client_address(session_context.request))


def on_session_destroyed(session_context) -> None:
    """The page is gone: its place is free again."""
    from app.server.serving import gate

    gate.release(session_context.id)
