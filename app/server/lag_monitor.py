"""Event-loop lag monitor: how long the server's event loop was unable to run a callback.

A callback re-schedules itself every :data:`INTERVAL` seconds on the Tornado loop that serves
the pages and measures its own delay (when it ran minus when it was due). A delay is a stall:
the loop was busy with something else (a long callback, a compile holding the GIL). Any stall
over :data:`THRESHOLD` is logged with the loop thread's stack *while it was stalled*, sampled
by a watchdog thread, so that the log says what blocked the loop, not only that it was.

:func:`install` is idempotent per loop (``app/app_hooks.py`` calls it for the server and each
session; the browser tests' server calls it per session); :func:`worst_stall` and
:func:`stalls` are what the browser tests and the bench read.
"""

from __future__ import annotations

import logging
import re
import sys
import threading
import time
import traceback
from dataclasses import dataclass

log = logging.getLogger(__name__)

__all__ = ["INTERVAL", "THRESHOLD", "LagMonitor", "Stall", "computing", "install", "monitors",
           "parse_log", "stalls", "worst_stall"]

#: Seconds between the monitor's callbacks (its resolution).
INTERVAL = 0.05
#: Stalls longer than this (s) are logged with the stack that caused them.
THRESHOLD = 0.25
#: Stalls kept per monitor (the oldest are dropped).
MAX_KEPT = 100


#: A stalled loop's stack holding one of these was computing: compiling, simulating, solving.
COMPUTING = ("/numba/", "/llvmlite/", "/engine/", "/scipy/", "/numpy/linalg/")
#: A stall in these is Bokeh/Panel building or sending a new session's page on the loop.
PAGE_BUILD = ("in create_app\n", "in _handle_pull\n", "in server_html_page_for_session\n")
_ROOT = __file__.rsplit("/app/", 1)[0]
_LOGGED = re.compile(r"event loop stalled for (\d+) ms; the loop thread was in:\n")


def computing(stack: str) -> bool:
    """Whether a stall's stack shows the loop computing (a compile, a simulation, a SARE solve)
    or in the project's own code, rather than in Bokeh/Panel's document work (building,
    serialising or re-indexing a page, which they do on the loop for every session)."""
    if any(marker in stack for marker in PAGE_BUILD):
        return False  # a new session's page, built and sent on the loop (reported, not ours)
    frames = [line for line in stack.splitlines() if line.lstrip().startswith("File ")]
    ours = bool(frames) and f'"{_ROOT}/' in frames[-1] and "/site-packages/" not in frames[-1]
    return ours or any(marker in stack for marker in COMPUTING)


def parse_log(text: str) -> list[tuple[float, str]]:
    """``(seconds, stack)`` of every stall a server's log reports (as :class:`LagMonitor`
    logs them)."""
    found = []
    matches = list(_LOGGED.finditer(text))
    for k, m in enumerate(matches):
        end = matches[k + 1].start() if k + 1 < len(matches) else len(text)
        stack = text[m.end():end]
        lines = stack.splitlines()
        kept = []
        for line in lines:  # the stack's lines are indented; the log's next record is not
            if kept and line and not line.startswith(" "):
                break
            kept.append(line)
        found.append((int(m.group(1)) / 1e3, "\n".join(kept)))
    return found


@dataclass(frozen=True)
class Stall:
    """One stall: when it ended (``time.monotonic()``), how long (s), the loop's stack."""

    ended: float
    seconds: float
    stack: str


class LagMonitor:
    """Measures the delay of a self-rescheduling callback on ``loop`` (a Tornado IOLoop)."""

    def __init__(self, loop, interval: float = INTERVAL, threshold: float = THRESHOLD):
        self.loop = loop
        self.interval = interval
        self.threshold = threshold
        self.worst = 0.0
        self.ticks = 0
        self._stalls: list[Stall] = []
        self._lock = threading.Lock()
        self._due = time.monotonic() + interval
        self._thread_id: int | None = None
        self._sampled: str | None = None
        self._stopped = threading.Event()
        loop.add_callback(self._start)  # thread-safe; the rest runs on the loop's thread

    # ------------------------------------------------------------------ loop side
    def _start(self) -> None:
        self._thread_id = threading.get_ident()
        self._due = time.monotonic() + self.interval
        self.loop.call_later(self.interval, self._tick)
        threading.Thread(target=self._watch, name="lag-monitor", daemon=True).start()

    def _tick(self) -> None:
        if self._stopped.is_set():
            return
        now = time.monotonic()
        lag = max(0.0, now - self._due)
        self.ticks += 1
        with self._lock:
            stack, self._sampled = self._sampled, None
            if lag > self.worst:
                self.worst = lag
            if lag > self.threshold:
                self._stalls.append(Stall(now, lag, stack or "(not sampled)"))
                del self._stalls[:-MAX_KEPT]
        if lag > self.threshold:
            log.warning("event loop stalled for %.0f ms; the loop thread was in:\n%s",
                        1e3 * lag, stack or "(not sampled)")
        self._due = now + self.interval
        self.loop.call_later(self.interval, self._tick)

    # ------------------------------------------------------------------ watchdog side
    def _watch(self) -> None:
        """Sample the loop thread's stack once per stall, while it is stalled."""
        while not self._stopped.wait(self.interval):
            late = time.monotonic() - self._due
            if late <= self.threshold:
                continue
            with self._lock:
                if self._sampled is not None:
                    continue
                frame = sys._current_frames().get(self._thread_id)
                self._sampled = ("".join(traceback.format_stack(frame)) if frame is not None
                                 else "(loop thread not found)")

    # ------------------------------------------------------------------ read-outs
    def stalls(self, since: float = float("-inf")) -> list[Stall]:
        """Stalls over the threshold that ended after ``since`` (``time.monotonic()``)."""
        with self._lock:
            return [s for s in self._stalls if s.ended > since]

    def current_lag(self) -> float:
        """How late the next callback already is (s): a stall still in progress."""
        if self._thread_id is None or self._stopped.is_set():
            return 0.0
        return max(0.0, time.monotonic() - self._due)

    def stop(self) -> None:
        self._stopped.set()


_MONITORS: dict[int, LagMonitor] = {}
_REGISTRY_LOCK = threading.Lock()


def install(loop=None, **options) -> LagMonitor:
    """The monitor of ``loop`` (default: the current thread's Tornado IOLoop), started once."""
    if loop is None:
        from tornado.ioloop import IOLoop

        loop = IOLoop.current()
    with _REGISTRY_LOCK:
        monitor = _MONITORS.get(id(loop))
        if monitor is None or monitor.loop is not loop:
            monitor = _MONITORS[id(loop)] = LagMonitor(loop, **options)
        return monitor


def monitors() -> list[LagMonitor]:
    with _REGISTRY_LOCK:
        return list(_MONITORS.values())


def worst_stall(since: float = float("-inf")) -> Stall | None:
    """The longest stall over the threshold of any monitored loop since ``since``, counting a
    stall still in progress; None if there was none."""
    found = [s for m in monitors() for s in m.stalls(since)]
    now = time.monotonic()
    for m in monitors():
        lag = m.current_lag()
        if lag > m.threshold:
            found.append(Stall(now, lag, "(still stalled)"))
    return max(found, key=lambda s: s.seconds, default=None)


def stalls(since: float = float("-inf")) -> list[Stall]:
    return [s for m in monitors() for s in m.stalls(since)]
