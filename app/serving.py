"""What the server allows: the operator's limits, who may open a page, and the response headers.

Every limit has a default safe for a laptop serving a class and an environment variable that
changes it (README, "Serving it to others")::

    CONSENSUS_MAX_RUN_WORK      agent-path-steps of one run                 (default 4e9)
    CONSENSUS_MAX_SESSION_WORK  agent-path-steps one session may spend      (default 1e11)
    CONSENSUS_MAX_RUN_SECONDS   wall time after which a run is stopped      (default 90)
    CONSENSUS_MAX_AGENTS        agents of a graph the page accepts          (default 200)
    CONSENSUS_MAX_SAMPLE_PATHS  full sample paths a run may keep            (default 10)
    CONSENSUS_MAX_GAMMAS        γ values in one comparison                  (default 8)
    CONSENSUS_CACHE_MB          bytes of finished results kept for reuse    (default 256)
    CONSENSUS_UPLOAD_MB         size of an uploaded scenario file           (default 4)
    CONSENSUS_MAX_SESSIONS      browser sessions open at once               (default 32)
    CONSENSUS_PAGES_PER_MINUTE  new pages per client address and minute     (default 30)
    CONSENSUS_MAX_SWEEP_WORK    agent-path-steps of one sweep (all cells)   (default 2e10)
    CONSENSUS_MAX_SWEEP_SESSION_WORK  agent-path-steps of all sweeps of a page (default 1e11)
    CONSENSUS_MAX_SWEEP_CELLS   cells (points × seeds) of one sweep         (default 2500)

Pure Python apart from :func:`install`, which patches the Tornado/Bokeh handlers of the
running server (headers, Origin required on the websocket).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import threading
import time
from collections import defaultdict, deque
from dataclasses import dataclass, fields

log = logging.getLogger(__name__)

__all__ = ["LIMITS", "Limits", "SessionGate", "SECURITY_HEADERS", "gate", "install",
           "release_memory"]


@dataclass(frozen=True)
class Limits:
    """The operator's caps (see the module docstring for their variables)."""

    max_run_work: float = 4e9
    max_session_work: float = 1e11
    max_run_seconds: float = 90.0
    max_agents: int = 200
    max_sample_paths: int = 10
    max_gammas: int = 8
    cache_mb: float = 256.0
    upload_mb: float = 4.0
    max_sessions: int = 32
    pages_per_minute: int = 30
    max_sweep_work: float = 2e10
    max_sweep_session_work: float = 1e11
    max_sweep_cells: int = 2500

    @classmethod
    def from_environment(cls, environ=None) -> Limits:
        """Defaults overridden by ``CONSENSUS_<FIELD>`` variables; a bad value is logged and
        ignored (the server still starts, with the default)."""
        environ = os.environ if environ is None else environ
        values = {}
        for f in fields(cls):
            name = f"CONSENSUS_{f.name.upper()}"
            if name not in environ:
                continue
            kind = int if f.type in ("int", int) else float
            try:
                value = kind(float(environ[name]))
                if not value > 0:
                    raise ValueError("must be > 0")
            except ValueError as exc:
                log.error("ignoring %s=%r: %s", name, environ[name], exc)
                continue
            values[f.name] = value
        return cls(**values)


LIMITS = Limits.from_environment()


class SessionGate:
    """Admission of new pages: at most ``max_sessions`` open, and at most ``per_minute`` new
    pages per client address in any 60 s (a reload loop or a script cannot take the server)."""

    def __init__(self, max_sessions: int, per_minute: int, clock=time.monotonic):
        self.max_sessions = max_sessions
        self.per_minute = per_minute
        self._clock = clock
        self._open: set[str] = set()
        self._recent: dict[str, deque] = defaultdict(deque)
        self._refused: dict[str, str] = {}
        # Bokeh may re-create a discarded session (same id) before the old one's destroy hook
        # has run: an id is gone only when every creation of it has been released
        self._live: dict[str, int] = defaultdict(int)
        self._lock = threading.Lock()

    def session_created(self, session_id: str, address: str | None) -> None:
        """Bokeh's ``on_session_created`` hook: decide once per session (see :meth:`refusal`)."""
        reason = self.admit(session_id, address)
        if reason:
            with self._lock:
                self._refused[session_id] = reason

    def refusal(self, session_id: str) -> str | None:
        """Why the page of ``session_id`` was turned away, or None."""
        with self._lock:
            return self._refused.get(session_id)

    def admit(self, session_id: str, address: str | None) -> str | None:
        """Register a new session; returns None when admitted, else the reason it is not."""
        now = self._clock()
        with self._lock:
            self._live[session_id] += 1
            recent = self._recent[address or "?"]
            while recent and now - recent[0][0] > 60.0:
                recent.popleft()
            if any(seen == session_id for _t, seen in recent):
                # Bokeh re-creates a session discarded before its websocket connected (same id)
                self._open.add(session_id)
                return None
            if len(recent) >= self.per_minute:
                return (f"Too many pages opened from your address in the last minute (limit "
                        f"{self.per_minute}). Wait a minute and reload.")
            if len(self._open) >= self.max_sessions:
                return (f"The server already serves its limit of {self.max_sessions} open "
                        "pages. Close another tab or try again in a few minutes.")
            recent.append((now, session_id))
            self._open.add(session_id)
            log.info("page %s admitted for %s (%d open)", session_id, address, len(self._open))
            return None

    def release(self, session_id: str) -> None:
        """Bokeh's ``on_session_destroyed`` hook: one creation of ``session_id`` has ended."""
        with self._lock:
            left = self._live.get(session_id, 0) - 1
            if left > 0:
                self._live[session_id] = left
                return
            self._live.pop(session_id, None)
            self._open.discard(session_id)
            self._refused.pop(session_id, None)

    @property
    def open_sessions(self) -> int:
        with self._lock:
            return len(self._open)


gate = SessionGate(LIMITS.max_sessions, LIMITS.pages_per_minute)

#: Sent with every HTTP response. Bokeh's page needs inline and eval'd script (its document
#: and CustomJS), so the policy cannot forbid them; it forbids everything else from elsewhere
#: (an injected script could not send data out), plugins, framing and foreign form targets.
#: ``connect-src blob:`` lets Panel load the page's own ESM components (a blob is local).
SECURITY_HEADERS = {
    "Content-Security-Policy": (
        "default-src 'self'; script-src 'self' 'unsafe-inline' 'unsafe-eval' blob:; "
        "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; font-src 'self' data:; "
        "connect-src 'self' blob:; worker-src 'self' blob:; object-src 'none'; base-uri 'self'; "
        "form-action 'self'; "
        "frame-ancestors 'none'"),
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
}

_INSTALLED = False


def install() -> None:
    """Add :data:`SECURITY_HEADERS` to every response of this process's Tornado server and
    refuse websocket connections that send no Origin (Bokeh checks an Origin only when one is
    sent; browsers always send it). Idempotent."""
    global _INSTALLED
    if _INSTALLED:
        return
    from bokeh.server.views.ws import WSHandler
    from tornado import web

    original_defaults = web.RequestHandler.set_default_headers

    def set_default_headers(self) -> None:
        original_defaults(self)
        for name, value in SECURITY_HEADERS.items():
            self.set_header(name, value)

    web.RequestHandler.set_default_headers = set_default_headers
    original_get = WSHandler.get

    async def get(self, *args, **kwargs):
        if not self.request.headers.get("Origin"):
            log.warning("refused a websocket without an Origin header from %s",
                        self.request.remote_ip)
            self.set_status(403)
            self.finish("a websocket needs an Origin header")
            return None
        return await original_get(self, *args, **kwargs)

    WSHandler.get = get
    _INSTALLED = True


def _load_libc():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return libc if hasattr(libc, "malloc_trim") else None
    except OSError:  # not glibc
        return None


_LIBC = _load_libc()


def release_memory() -> None:
    """Hand freed memory back to the OS (glibc keeps large freed blocks in its arenas, so a
    closed page's results would otherwise stay in the server's resident size)."""
    if _LIBC is not None:
        _LIBC.malloc_trim(0)
