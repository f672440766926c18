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
    CONSENSUS_MAX_PAGES_PER_CLIENT  pages one client address may hold open  (default 4)
    CONSENSUS_PAGES_PER_MINUTE  new pages per client address and minute     (default 30)
    CONSENSUS_IDLE_MINUTES      a page with no message for this long is closed (default 30)
    CONSENSUS_TRUSTED_PROXY_HEADER  header naming the client behind a proxy (default: none)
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
import weakref
from collections import defaultdict, deque
from dataclasses import dataclass, fields

log = logging.getLogger(__name__)

__all__ = ["LIMITS", "Limits", "SessionGate", "SECURITY_HEADERS", "client_address", "gate",
           "install", "release_memory"]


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
    max_pages_per_client: int = 4
    pages_per_minute: int = 30
    idle_minutes: float = 30.0
    max_sweep_work: float = 2e10
    max_sweep_session_work: float = 1e11
    max_sweep_cells: int = 2500
    #: e.g. ``X-Forwarded-For``: only when the operator sets it is the header believed
    trusted_proxy_header: str = ""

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
            if f.type in ("str", str):
                values[f.name] = environ[name].strip()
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


def client_address(request, header: str | None = None) -> str | None:
    """Who opened a page: the request's peer address, or, when the operator trusts a proxy's
    ``header`` (``CONSENSUS_TRUSTED_PROXY_HEADER``), the last address in it (the one that
    proxy added; any earlier one came from the client and could be anything)."""
    if request is None:
        return None
    header = LIMITS.trusted_proxy_header if header is None else header
    if header:
        value = (getattr(request, "headers", None) or {}).get(header)
        if isinstance(value, list):
            value = value[-1] if value else None
        if value:
            last = str(value).split(",")[-1].strip()
            if last:
                return last[:100]
    return getattr(request, "remote_ip", None)


#: How long after a page closes its place is free: Bokeh discards a session without a
#: connection after ``--unused-session-lifetime`` (15 s), checked every 17 s.
FREED_WITHIN_SECONDS = 35


class SessionGate:
    """Admission of new pages and what the server knows of each page's connection.

    At most ``max_sessions`` pages open, at most ``per_client`` of them from one client address
    (one script cannot hold every place), and at most ``per_minute`` new pages per address in
    any 60 s (a reload loop cannot take the server). It also keeps, per page, when its browser
    last sent a message (:meth:`touch`, :meth:`idle_seconds`), the callbacks to run when its
    connection is lost (:meth:`on_disconnect`) and its websockets (:meth:`disconnect`).
    """

    def __init__(self, max_sessions: int, per_minute: int, clock=time.monotonic,
                 per_client: int | None = None):
        self.max_sessions = max_sessions
        self.per_minute = per_minute
        self.per_client = max_sessions if per_client is None else per_client
        self._clock = clock
        self._open: set[str] = set()
        self._client: dict[str, str] = {}  # open session -> its client address
        self._recent: dict[str, deque] = defaultdict(deque)
        self._refused: dict[str, str] = {}
        # Bokeh may re-create a discarded session (same id) before the old one's destroy hook
        # has run: an id is gone only when every creation of it has been released
        self._live: dict[str, int] = defaultdict(int)
        self._seen: dict[str, float] = {}
        self._hooks: dict[str, list] = defaultdict(list)
        self._sockets: dict[str, weakref.WeakSet] = defaultdict(weakref.WeakSet)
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
        """Register a new session; returns None when admitted, else the reason it is not
        (which says when to try again)."""
        now = self._clock()
        client = address or "?"
        with self._lock:
            self._live[session_id] += 1
            recent = self._recent[client]
            while recent and now - recent[0][0] > 60.0:
                recent.popleft()
            if any(seen == session_id for _t, seen in recent):
                # Bokeh re-creates a session discarded before its websocket connected (same id)
                self._open.add(session_id)
                self._client[session_id] = client
                return None
            if len(recent) >= self.per_minute:
                wait = max(1, int(60.0 - (now - recent[0][0])) + 1)
                return (f"Too many pages opened from your address in the last minute (limit "
                        f"{self.per_minute}). Reload in {wait} s.")
            mine = sum(1 for c in self._client.values() if c == client)
            if mine >= self.per_client:
                return (f"Your address already has {mine} pages of this server open, the "
                        f"limit per client ({self.per_client}), so that every student gets "
                        f"a place. Close one of them and reload this page about "
                        f"{FREED_WITHIN_SECONDS} s later.")
            if len(self._open) >= self.max_sessions:
                return (f"The server already serves its limit of {self.max_sessions} open "
                        f"pages. Try again in a few minutes: a closed page frees its place "
                        f"within {FREED_WITHIN_SECONDS} s, and a page left idle for "
                        f"{LIMITS.idle_minutes:g} minutes is closed.")
            recent.append((now, session_id))
            self._open.add(session_id)
            self._client[session_id] = client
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
            self._client.pop(session_id, None)
            self._refused.pop(session_id, None)
            self._seen.pop(session_id, None)
            self._hooks.pop(session_id, None)
            self._sockets.pop(session_id, None)

    @property
    def open_sessions(self) -> int:
        with self._lock:
            return len(self._open)

    def pages_of(self, address: str | None) -> int:
        """Open pages of one client address."""
        with self._lock:
            return sum(1 for c in self._client.values() if c == (address or "?"))

    # ------------------------------------------------------------------ connections
    def touch(self, session_id: str, socket=None) -> None:
        """The page's browser sent a message (over ``socket``, kept to :meth:`disconnect`)."""
        with self._lock:
            if session_id in self._open:
                self._seen[session_id] = self._clock()
                if socket is not None:
                    self._sockets[session_id].add(socket)

    def idle_seconds(self, session_id: str) -> float:
        """Seconds since the page's browser last sent anything; 0 before its websocket has
        connected (Bokeh's unused-session lifetime discards a page that never connects)."""
        with self._lock:
            seen = self._seen.get(session_id)
        return 0.0 if seen is None else self._clock() - seen

    def on_disconnect(self, session_id: str, callback) -> None:
        """Call ``callback()`` when the page's websocket closes (page or browser closed)."""
        with self._lock:
            self._hooks[session_id].append(callback)

    def off_disconnect(self, session_id: str, callback) -> None:
        """Undo :meth:`on_disconnect` (that page's objects are gone; a re-created session of
        the same id keeps its own callbacks)."""
        with self._lock:
            hooks = self._hooks.get(session_id)
            if hooks and callback in hooks:
                hooks.remove(callback)
            if not hooks:
                self._hooks.pop(session_id, None)

    def connection_lost(self, session_id: str) -> None:
        """The page's last websocket closed: run its :meth:`on_disconnect` callbacks now
        (Bokeh destroys the session only 15-32 s later)."""
        with self._lock:
            hooks = list(self._hooks.get(session_id, ()))
        for callback in hooks:
            try:
                callback()
            except Exception:  # one page's hook must not break the server's close handling
                log.warning("disconnect hook of %s failed", session_id, exc_info=True)

    def disconnect(self, session_id: str) -> int:
        """Close the page's websockets (the server's idle timeout); returns how many."""
        with self._lock:
            sockets = list(self._sockets.get(session_id, ()))
        for socket in sockets:
            socket.close(1000, "idle")
        return len(sockets)


gate = SessionGate(LIMITS.max_sessions, LIMITS.pages_per_minute,
                   per_client=LIMITS.max_pages_per_client)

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
    """Add :data:`SECURITY_HEADERS` to every response of this process's Tornado server,
    refuse websocket connections that send no Origin (Bokeh checks an Origin only when one is
    sent; browsers always send it), and tell :data:`gate` of every message a page sends and
    of a page's closed websocket. Idempotent."""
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
    original_message = WSHandler.on_message
    original_close = WSHandler.on_close

    original_open = WSHandler._async_open

    async def _async_open(self, token):
        result = await original_open(self, token)
        if self.connection is not None:  # a client that connects and then stays silent
            gate.touch(self.connection.session.id, self)
        return result

    async def on_message(self, fragment):
        connection = self.connection
        if connection is not None:
            gate.touch(connection.session.id, self)
        return await original_message(self, fragment)

    def on_close(self) -> None:
        connection = self.connection
        session = getattr(connection, "_session", None)  # detached by the original
        original_close(self)
        if session is not None and session.connection_count == 0:
            gate.connection_lost(session.id)

    WSHandler._async_open = _async_open
    WSHandler.on_message = on_message
    WSHandler.on_close = on_close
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
