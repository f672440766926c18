"""Server lifecycle hooks of the ``app`` directory application (run once per server)."""

from __future__ import annotations

import logging
import time

log = logging.getLogger(__name__)


def on_server_loaded(server_context) -> None:
    """Install the security headers and the websocket Origin rule, then compile (or load
    from the numba cache) the engine's kernels before the first page."""
    from app.serving import install

    install()
    try:
        import engine

        start = time.perf_counter()
        scenario = engine.presets.paper_directed(n_paths=2, T=0.05, dt=1e-3)
        for scheme in engine.SCHEMES:
            engine.simulate(scenario.replace(scheme=scheme))
        engine.check_theorems(scenario)
        log.info("engine warmed in %.1f s", time.perf_counter() - start)
    except Exception as exc:  # a failed warm-up must not stop the server
        log.warning("engine warm-up failed: %s", exc)


def on_session_created(session_context) -> None:
    """Admit the page or record why not (at most so many open, so many per client address,
    so many per address a minute); ``app/main.py`` then builds the dashboard or a refusal."""
    from app.serving import client_address, gate

    gate.session_created(session_context.id, client_address(session_context.request))


def on_session_destroyed(session_context) -> None:
    """The page is gone: its place is free again."""
    from app.serving import gate

    gate.release(session_context.id)
