"""The engine's worker threads and cancel flags: the pools the kernels run on (they release
the GIL), the split of a range of blocks or records over them, and the flag the kernels read."""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Protocol as TypingProtocol

import numba
import numpy as np

#: Nice levels the background pool's threads add to the process's own (at most 19): large
#: runs yield the cores to interactive ones, also in a server that was started niced.
BACKGROUND_NICENESS = 10
MAX_NICENESS = 19
#: Large runs that progress side by side on the background pool (more wait for a thread).
BACKGROUND_RUNS = 4
PRIORITIES = ("normal", "background")
POLL_SECONDS = 0.02


class CancelFlag(TypingProtocol):
    """Anything with ``is_set()``, e.g. :class:`threading.Event`."""

    def is_set(self) -> bool: ...


class CancelToken:
    """A cancel flag that the kernels read while they integrate (not only between batches).

    ``set()`` stops a run within one time step of the kernel, whatever its size. A plain
    :class:`threading.Event` passed as ``cancel`` works too, but is polled every
    :data:`POLL_SECONDS` by a helper thread while the run lasts.
    """

    def __init__(self) -> None:
        self.flag = np.zeros(1, dtype=np.uint8)
        self._event = threading.Event()

    def set(self) -> None:
        self.flag[0] = 1
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._event.wait(timeout)


class KernelFlag:
    """The (1,) uint8 array the kernels read, fed from any :class:`CancelFlag`."""

    def __init__(self, cancel: CancelFlag | None):
        self._stop = threading.Event()
        if isinstance(cancel, CancelToken):
            self.array = cancel.flag
            return
        self.array = np.zeros(1, dtype=np.uint8)
        if cancel is not None:
            threading.Thread(target=self._poll, args=(cancel,), daemon=True,
                             name="engine-cancel-poll").start()

    def _poll(self, cancel: CancelFlag) -> None:
        while not self._stop.wait(POLL_SECONDS):
            if cancel.is_set():
                self.array[0] = 1
                return

    def close(self) -> None:
        self._stop.set()


_POOLS: dict[str, ThreadPoolExecutor] = {}
_POOL_LOCK = threading.Lock()


def background_niceness(current: int) -> int:
    """The niceness of a background thread of a process at niceness ``current``: relative,
    since an unprivileged process cannot set a niceness below its own (10 under ``nice -n 15``
    would be refused, leaving both pools at 15)."""
    return min(MAX_NICENESS, current + BACKGROUND_NICENESS)


def _lower_priority() -> None:
    # per-thread niceness (Linux): the OS scheduler then gives interactive runs the cores first
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid,
                       background_niceness(os.getpriority(os.PRIO_PROCESS, tid)))
    except (AttributeError, OSError):  # not Linux, or not permitted: plain sharing then
        pass


def _pool(priority: str = "normal") -> ThreadPoolExecutor:
    """The engine's worker threads (numba kernels release the GIL), shared by all runs of one
    priority; the ``"background"`` pool's threads run at a lower OS priority."""
    with _POOL_LOCK:
        if priority not in _POOLS:
            threads = max(1, numba.config.NUMBA_NUM_THREADS)
            # background: room for several large runs at once, so one run's long blocks do
            # not queue another's; the OS shares the cores among them
            _POOLS[priority] = ThreadPoolExecutor(
                max_workers=threads if priority == "normal" else BACKGROUND_RUNS * threads,
                thread_name_prefix=f"engine-{priority}",
                initializer=_lower_priority if priority == "background" else None)
        return _POOLS[priority]


def split_over_workers(start: int, stop: int, threads: int, work, min_share: int = 1,
                       priority: str = "normal") -> list:
    """Run ``work(lo, hi)`` on contiguous ranges covering [start, stop), one per worker (at most
    ``threads``, each range at least ``min_share`` long), on the engine's pool; the calling
    thread does the work itself when one worker suffices at normal priority. Returns the
    results in range order.
    """
    count = stop - start
    workers = max(1, min(threads, count // max(1, min_share)))
    if workers == 1 and priority == "normal":
        return [work(start, stop)]
    edges = [start + (count * w) // workers for w in range(workers + 1)]
    futures = [_pool(priority).submit(work, edges[w], edges[w + 1]) for w in range(workers)]
    return [future.result() for future in futures]
