"""One scheduler for every page's runs: the engine's kernels run one *slice* at a time (one
batch of a run, :func:`engine.simulate_iter`'s step between two partial results), handed out
round robin over the pages that wait, a page's previews (small runs) before anyone's large run.

A run asks for a slice before each batch (``with SCHEDULER.slice(page, cancel, urgent)``), so
a page whose queue holds several large runs delays another page's next result by at most the
slices that were already running when it asked. The slices change when a batch runs, never
what it computes: the engine's results are the same for any batching and pause.
"""

from __future__ import annotations

import itertools
import threading
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field

__all__ = ["PREVIEW_WORK", "SCHEDULER", "Scheduler"]

#: Runs of at most this many agent-path-steps are previews (a slider's coarse ensemble):
#: their slices go before any large run's.
PREVIEW_WORK = 1e6
#: How often a waiting run looks at its cancel flag (s); a cancelled run leaves the queue.
CANCEL_POLL = 0.02
#: Slices remembered in :attr:`Scheduler.handed` (what the tests and the bench read).
HISTORY = 10_000


@dataclass(eq=False)
class _Ticket:
    page: object
    urgent: bool
    seq: int
    granted: bool = field(default=False)


class Scheduler:
    """Slices of kernel work, ``slots`` at a time, shared fairly between pages.

    The next slice goes to the waiting ticket that is urgent (a preview) if any is, then whose
    page was served least recently, then that asked first: round robin over pages, first come
    first served within one page. :attr:`handed` records ``(page, urgent)`` of every slice in
    the order they were handed out.
    """

    def __init__(self, slots: int = 1):
        self.slots = max(1, int(slots))
        self._cond = threading.Condition()
        self._waiting: list[_Ticket] = []
        self._running = 0
        self._served: dict[object, int] = {}  # page -> the turn it was last served at
        self._turn = itertools.count(1)
        self._seq = itertools.count()
        self.handed: deque[tuple[object, bool]] = deque(maxlen=HISTORY)
        self.slices = 0

    @property
    def waiting(self) -> int:
        with self._cond:
            return len(self._waiting)

    def since(self, count: int) -> list[tuple[object, bool]]:
        """``(page, urgent)`` of the slices handed out after the first ``count`` (compare
        with an earlier :attr:`slices`), oldest first, as far as :attr:`handed` reaches."""
        with self._cond:
            newer = self.slices - count
            return list(self.handed)[-newer:] if newer > 0 else []

    def _pick(self) -> _Ticket:
        return min(self._waiting, key=lambda t: (not t.urgent, self._served.get(t.page, 0),
                                                 t.seq))

    def _hand_out(self) -> None:
        while self._running < self.slots and self._waiting:
            ticket = self._pick()
            self._waiting.remove(ticket)
            ticket.granted = True
            self._running += 1
            self._served[ticket.page] = next(self._turn)
            self.handed.append((ticket.page, ticket.urgent))
            self.slices += 1
        self._cond.notify_all()

    def acquire(self, page, cancel=None, urgent: bool = False) -> bool:
        """Wait for a slice: True once it is this run's (call :meth:`release` after), False
        when ``cancel`` was set first (no slice is held then)."""
        with self._cond:
            ticket = _Ticket(page, urgent, next(self._seq))
            self._waiting.append(ticket)
            self._hand_out()
            while not ticket.granted:
                if cancel is not None and cancel.is_set():
                    self._waiting.remove(ticket)
                    return False
                self._cond.wait(CANCEL_POLL if cancel is not None else None)
            return True

    def release(self) -> None:
        with self._cond:
            self._running -= 1
            self._hand_out()

    @contextmanager
    def slice(self, page, cancel=None, urgent: bool = False):
        """``with scheduler.slice(page, cancel, urgent) as granted:`` one batch of work;
        ``granted`` is False when the run was cancelled while it waited."""
        granted = self.acquire(page, cancel, urgent)
        try:
            yield granted
        finally:
            if granted:
                self.release()

    def forget(self, page) -> None:
        """``page`` closed: its turn is not kept (its waiting runs leave through cancel)."""
        with self._cond:
            self._served.pop(page, None)


SCHEDULER = Scheduler()
