"""Background runs: off the event loop, cancellable, never drawing stale results.

A :class:`Runner` owns one *channel* of work for one session (the main simulation, or the
γ comparison). ``submit(job)`` bumps a generation counter, sets the cancel flag of the run in
progress and starts ``job(cancel, emit)`` on a shared thread pool (the numba kernels release the
GIL, so several sessions run side by side). Whatever the job ``emit``\\ s is handed to the
session's ``on_result`` callback through ``schedule`` (``document.add_next_tick_callback`` when
served, a direct call otherwise), and only if its generation is still the current one. Partial
results that pile up while the page is busy are coalesced: only the newest is drawn.
"""

from __future__ import annotations

import atexit
import logging
import threading
import time
import weakref
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np

import engine
from app.server.serving import LIMITS

log = logging.getLogger(__name__)

__all__ = ["ResultCache", "Runner", "executor", "result_cache"]

_EXECUTOR: ThreadPoolExecutor | None = None
_EXECUTOR_LOCK = threading.Lock()


def executor() -> ThreadPoolExecutor:
    """The process-wide pool every session's runs share (created on first use).

    Sized so that no session's job waits for another session's: the threads mostly wait on
    the engine's kernel pools, where the CPU work is shared out.
    """
    global _EXECUTOR
    with _EXECUTOR_LOCK:
        if _EXECUTOR is None:
            _EXECUTOR = ThreadPoolExecutor(max_workers=2 * LIMITS.max_sessions + 4,
                                           thread_name_prefix="consensus-run")
            atexit.register(_EXECUTOR.shutdown, wait=False, cancel_futures=True)
        return _EXECUTOR


def result_nbytes(result) -> int:
    """Bytes held by the arrays of an ``engine.Result`` (its scenario and gains are small)."""
    return sum(v.nbytes for v in vars(result).values() if isinstance(v, np.ndarray))


class ResultCache:
    """A thread-safe LRU of complete results keyed by the ``Scenario`` (its value hash).

    Presets, the URL round trip and "back to the previous value" then draw instantly. Bounded
    in bytes (``max_bytes``, oldest dropped first; a result above a quarter of it is not kept),
    and each entry remembers the sessions that use it: :meth:`release` (a session closed)
    drops the entries no open session uses any more.
    """

    def __init__(self, max_bytes: float = 256e6):
        self.max_bytes = int(max_bytes)
        self._items: OrderedDict[object, tuple[object, int, set]] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self._served: dict[object, weakref.WeakSet] = {}  # owner -> results it got from here
        self.hits = self.misses = 0

    @property
    def nbytes(self) -> int:
        with self._lock:
            return self._bytes

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def lookup(self, key, owner=None):
        """:meth:`get`, counted in :attr:`hits` / :attr:`misses` (a run asking for its result:
        the cache's hit rate, logged every :data:`LOG_EVERY` lookups)."""
        value = self.get(key, owner)
        with self._lock:
            if value is None:
                self.misses += 1
            else:
                self.hits += 1
            lookups = self.hits + self.misses
        if lookups % LOG_EVERY == 0:
            log.info("result cache: %s", self.describe())
        return value

    @property
    def hit_rate(self) -> float:
        """Hits per counted lookup (NaN before the first)."""
        with self._lock:
            lookups = self.hits + self.misses
            return self.hits / lookups if lookups else float("nan")

    def describe(self) -> str:
        with self._lock:
            hits, lookups = self.hits, self.hits + self.misses
            entries, mb = len(self._items), self._bytes / 1e6
        rate = f"{100 * hits / lookups:.0f} %" if lookups else "n/a"
        return f"{hits:,} hits of {lookups:,} lookups ({rate}), {entries} results, {mb:.1f} MB"

    def get(self, key, owner=None):
        with self._lock:
            item = self._items.get(key)
            if item is None:
                return None
            self._items.move_to_end(key)
            if owner is not None:
                item[2].add(owner)
                self._served.setdefault(owner, weakref.WeakSet()).add(item[0])
            return item[0]

    def served(self, owner, value) -> bool:
        """True when ``value`` reached ``owner`` from this cache (not from its own run)."""
        with self._lock:
            got = self._served.get(owner)
            return got is not None and value in got

    def put(self, key, value, owner=None) -> bool:
        """Keep ``value``; returns False when it is too large to be kept."""
        size = result_nbytes(value)
        if size > self.max_bytes // 4:
            return False
        with self._lock:
            old = self._items.pop(key, None)
            owners = old[2] if old is not None else set()
            if old is not None:
                self._bytes -= old[1]
            if owner is not None:
                owners.add(owner)
            self._items[key] = (value, size, owners)
            self._bytes += size
            while self._bytes > self.max_bytes and self._items:
                _key, (_v, dropped, _o) = self._items.popitem(last=False)
                self._bytes -= dropped
            return True

    def release(self, owner) -> None:
        """``owner`` (a session) is gone: drop what no other session uses."""
        with self._lock:
            self._served.pop(owner, None)
            for key in list(self._items):
                value, size, owners = self._items[key]
                owners.discard(owner)
                if not owners:
                    del self._items[key]
                    self._bytes -= size

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self._served.clear()
            self._bytes = 0
            self.hits = self.misses = 0


#: The cache's hit rate is logged (INFO) after every this many counted lookups.
LOG_EVERY = 100

result_cache = ResultCache(LIMITS.cache_mb * 1e6)

Emit = Callable[[object], None]
Job = Callable[[engine.CancelToken, Emit], None]


class Runner:
    """One cancellable channel of background work for one session.

    Parameters
    ----------
    on_result : callable(payload)
        Called with every payload the current job emits (coalesced: the newest wins).
    on_error : callable(exception)
        Called when the current job raises.
    on_done : callable(cancelled: bool), optional
        Called once when the current job ends (after its last payload).
    schedule : callable(fn), optional
        Runs ``fn`` where the page may be modified (``doc.add_next_tick_callback``). ``None``
        calls it directly on the worker thread (tests, notebooks), under a lock.
    """

    def __init__(self, on_result, on_error, on_done=None, schedule=None, name="run"):
        self.name = name
        self._on_result = on_result
        self._on_error = on_error
        self._on_done = on_done
        self._schedule = schedule
        self._lock = threading.RLock()
        self._idle = threading.Condition(self._lock)
        self.generation = 0
        self._cancel: engine.CancelToken | None = None
        self._running = 0  # jobs whose thread has not finished yet
        self._queue: list[tuple[int, str, object]] = []
        self._flush_scheduled = False
        self._deliver_lock = threading.Lock()
        self.closed = False

    # ------------------------------------------------------------------ control
    @property
    def busy(self) -> bool:
        with self._lock:
            return self._running > 0 or bool(self._queue) or self._flush_scheduled

    def set_schedule(self, schedule) -> None:
        self._schedule = schedule

    def submit(self, job: Job) -> int:
        """Cancel what runs, start ``job(cancel, emit)``; returns the new generation."""
        with self._lock:
            if self.closed:
                return self.generation
            if self._cancel is not None:
                self._cancel.set()
            self.generation += 1
            gen = self.generation
            cancel = engine.CancelToken()  # read by the kernels: stops a run within a step
            self._cancel = cancel
            self._running += 1
        try:
            executor().submit(self._run, gen, cancel, job)
        except RuntimeError:  # interpreter shutting down
            with self._lock:
                self._running -= 1
                self._idle.notify_all()
        return gen

    def cancel(self) -> None:
        """Stop the run in progress (within one time step of the kernels) and drop its output."""
        with self._lock:
            if self._cancel is not None:
                self._cancel.set()

    def stop(self) -> None:
        """Ask the current run to stop but keep what it already produced (the Stop button)."""
        self.cancel()

    def invalidate(self) -> None:
        """Cancel and make anything still in flight stale."""
        with self._lock:
            if self._cancel is not None:
                self._cancel.set()
            self.generation += 1

    def close(self) -> None:
        """The session is gone: cancel, and never call back again."""
        with self._lock:
            self.closed = True
        self.invalidate()

    def wait_idle(self, timeout: float = 60.0) -> bool:
        """Block until no job runs and every payload has been delivered (tests)."""
        deadline = time.monotonic() + timeout
        with self._idle:
            while self._running > 0 or self._queue or self._flush_scheduled:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._idle.wait(min(remaining, 0.05))
        return True

    # ------------------------------------------------------------------ worker side
    def _run(self, gen: int, cancel: engine.CancelToken, job: Job) -> None:
        def emit(payload) -> None:
            if not cancel.is_set() or gen == self.generation:
                self._enqueue(gen, "result", payload)

        cancelled = False
        try:
            job(cancel, emit)
            cancelled = cancel.is_set()
        except Exception as exc:  # reported in the page, never raised into the server log
            log.debug("%s job %d failed", self.name, gen, exc_info=True)
            self._enqueue(gen, "error", exc)
        finally:
            self._enqueue(gen, "done", cancelled)
            with self._lock:
                self._running -= 1
                self._idle.notify_all()

    def _enqueue(self, gen: int, kind: str, payload) -> None:
        with self._lock:
            if gen != self.generation or self.closed:
                return
            if (kind == "result" and self._queue and self._queue[-1][1] == "result"
                    and self._queue[-1][0] == gen):
                self._queue[-1] = (gen, kind, payload)  # coalesce: newest partial wins
            else:
                self._queue.append((gen, kind, payload))
            if self._flush_scheduled:
                return
            self._flush_scheduled = True
            schedule = self._schedule
        if schedule is None:
            self._flush()
        else:
            try:
                schedule(self._flush)
            except Exception:  # the document is gone (session closed)
                log.debug("%s: could not schedule delivery", self.name, exc_info=True)
                with self._lock:
                    self._queue.clear()
                    self._flush_scheduled = False
                    self._idle.notify_all()

    def _flush(self) -> None:
        with self._deliver_lock:
            while True:
                with self._lock:
                    if not self._queue:
                        self._flush_scheduled = False
                        self._idle.notify_all()
                        return
                    gen, kind, payload = self._queue.pop(0)
                    current = gen == self.generation and not self.closed
                if not current:
                    continue
                try:
                    if kind == "result":
                        self._on_result(payload)
                    elif kind == "error":
                        self._on_error(payload)
                    elif kind == "done" and self._on_done is not None:
                        self._on_done(bool(payload))
                except Exception as exc:  # a drawing bug must not kill the session
                    log.warning("%s: delivering %s failed: %s: %s", self.name, kind,
                                type(exc).__name__, exc)
                    log.debug("details", exc_info=True)
