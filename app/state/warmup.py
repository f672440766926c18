"""The server's kernel warm-up: every kernel variant the pages use compiled (or loaded from
numba's cache) once per process on a background thread, out of the way of page builds."""

from __future__ import annotations

import contextlib
import gc
import logging
import threading
import time

import engine

log = logging.getLogger(__name__)

__all__ = ["COMPILING", "KERNELS", "KernelWarmup"]

#: The warm-up and a page build, run together, both hold the GIL and each took several times
#: as long as alone (RESULTS.md, section 10): the warm-up waits while a page is built, for
#: this many seconds in all (a burst of pages must not keep the kernels, and so every page's
#: run, waiting for long) ...
WARMUP_YIELD_S = 5.0
#: ... and starts this long after the server, so that a page requested with the start (a
#: browser that waited for the server) is built first.
WARMUP_GRACE_S = 0.5
#: The page's words while the kernels compile (or load from numba's cache).
COMPILING = "Compiling the simulation kernels (first run only)…"


class KernelWarmup:
    """The server's warm-up (:func:`engine.warm`) on a background thread: the server
    answers at once, and a run that arrives before the kernels are ready waits for them
    (saying so in the page) instead of compiling on its own. It yields to page builds
    (:meth:`building`): before each of its runs it waits while one is under way."""

    def __init__(self, yield_s: float = WARMUP_YIELD_S, grace_s: float = WARMUP_GRACE_S) -> None:
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self.ready = threading.Event()
        self.done = self.total = 0
        self.started: float | None = None
        self.report: engine.WarmReport | None = None
        self._builds = 0
        self._quiet = threading.Condition()
        self._yield_left = yield_s
        self._grace_s = grace_s

    @contextlib.contextmanager
    def building(self):
        """A page build is under way: the warm-up waits for its end before its next run."""
        with self._quiet:
            self._builds += 1
        try:
            yield
        finally:
            with self._quiet:
                self._builds -= 1
                self._quiet.notify_all()

    @property
    def builds(self) -> int:
        """Page builds under way."""
        return self._builds

    def _yield(self) -> None:
        if self._yield_left <= 0:
            return
        start = time.monotonic()
        with self._quiet:
            self._quiet.wait_for(lambda: self._builds == 0, timeout=self._yield_left)
        self._yield_left -= time.monotonic() - start

    def start(self) -> None:
        """Start the warm-up once per process (later calls do nothing)."""
        with self._lock:
            if self._thread is not None:
                return
            self.started = time.monotonic()
            self._thread = threading.Thread(target=self._run, name="kernel-warmup", daemon=True)
            self._thread.start()

    def run(self) -> None:
        """Warm in the calling thread (tests, a server that starts the page only afterwards)."""
        self.start()
        self.wait()

    def wait(self, timeout: float | None = None) -> bool:
        return self.ready.wait(timeout) if self._thread is not None else True

    @property
    def pending(self) -> bool:
        """The warm-up was started and is not finished."""
        return self._thread is not None and not self.ready.is_set()

    def _progress(self, done: int, total: int, label: str) -> None:
        self.done, self.total = done, total
        self._yield()

    def _run(self) -> None:
        try:
            time.sleep(self._grace_s)
            self._yield()
            self.report = engine.warm(progress=self._progress)
            log.info("engine warmed: %s", self.report.describe())
        except Exception as exc:  # a failed warm-up must not stop the server: runs compile
            log.warning("engine warm-up failed: %s: %s", type(exc).__name__, exc)
        finally:
            # what is alive now lives as long as the server: out of the collector's full
            # passes, which Panel runs on the event loop after every closed page
            gc.freeze()
            self.ready.set()

    def text(self) -> str:
        waited = time.monotonic() - (self.started or time.monotonic())
        step = f"warm-up run {self.done} of {self.total}, " if self.total else ""
        return f"{COMPILING} {step}{waited:.0f} s"

    def fraction(self) -> float | None:
        return self.done / self.total if self.total else None


KERNELS = KernelWarmup()
