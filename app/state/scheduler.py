"""One scheduler for every page's runs: the engine's kernels run in *slices* (one batch of a
run, :func:`engine.simulate_iter`'s step between two partial results), handed out round robin
over the pages that wait, previews (the slider's coarse ensemble) first.

A run asks for a slice before each batch (``with SCHEDULER.slice(page, cancel, urgent,
lane)``), so a page whose queue holds several large runs delays another page's next result by
at most the slices that were already running when it asked. Two lanes, each with its own
slots: ``"normal"`` (interactive runs) and ``"background"`` (large runs, whose kernel threads
run at a lower OS priority), so an interactive slice never waits behind a large run's batch
(a batch of the largest runs holds a block of every thread for seconds). The slices change
when a batch runs, never what it computes: the engine's results are the same for any batching
and pause.
"""

from __future__ import annotations

import itertools
import threading
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field

__all__ = ["LANES", "PREVIEW_WORK", "SCHEDULER", "Scheduler"]

#: Runs of at most this many agent-path-steps are previews (a slider's coarse ensemble):
#: their slices go before any large run's.
PREVIEW_WORK = 1e6
#: How often a waiting run looks at its cancel flag (s); a cancelled run leaves the queue.
CANCEL_POLL = 0.02
#: Slices remembered in :attr:`Scheduler.handed` (what the tests and the bench read).
HISTORY = 10_000
#: The lanes, named as the engine's priorities (``engine.simulate_iter(priority=...)``).
LANES = ("normal", "background")


@dataclass(eq=False)
class _Ticket:
    page: object
    urgent: bool
    lane: str
    seq: int
    granted: bool = field(default=False)


class Scheduler:
    """Slices of kernel work, ``slots`` at a time in each lane, shared fairly between pages.

    In a lane, the next slice goes to the waiting ticket that is urgent (a preview) if any is,
    then whose page was served least recently in that lane, then that asked first: round
    robin over pages, first come first served within one page. :attr:`handed` records
    ``(page, urgent, lane)`` of every slice in the order they were handed out.
    """

    def __init__(self, slots: int = 1, lanes: tuple[str, ...] = LANES):
        self.slots = max(1, int(slots))
        self.lanes = tuple(lanes)
        self._cond = threading.Condition()
        self._waiting: list[_Ticket] = []
        self._running = dict.fromkeys(self.lanes, 0)
        self._served: dict[tuple[str, object], int] = {}  # (lane, page) -> its last turn
        self._turn = itertools.count(1)
        self._seq = itertools.count()
        self.handed: deque[tuple[object, bool, str]] = deque(maxlen=HISTORY)
        self.slices = 0

    @property
    def waiting(self) -> int:
        with self._cond:
            return len(self._waiting)

    def since(self, count: int) -> list[tuple[object, bool, str]]:
        """``(page, urgent, lane)`` of the slices handed out after the first ``count`` (compare
        with an earlier :attr:`slices`), oldest first, as far as :attr:`handed` reaches."""
        with self._cond:
            newer = self.slices - count
            return list(self.handed)[-newer:] if newer > 0 else []

    def _pick(self, lane: str) -> _Ticket | None:
        tickets = [t for t in self._waiting if t.lane == lane]
        if not tickets:
            return None
        return min(tickets, key=lambda t: (not t.urgent, self._served.get((lane, t.page), 0),
                                           t.seq))

    def _hand_out(self) -> None:
        for lane in self.lanes:
            while self._running[lane] < self.slots:
                ticket = self._pick(lane)
                if ticket is None:
                    break
                self._waiting.remove(ticket)
                ticket.granted = True
                self._running[lane] += 1
                self._served[(lane, ticket.page)] = next(self._turn)
                self.handed.append((ticket.page, ticket.urgent, lane))
                self.slices += 1
        self._cond.notify_all()

    def acquire(self, page, cancel=None, urgent: bool = False, lane: str = "normal") -> bool:
        """Wait for a slice of ``lane``: True once it is this run's (call :meth:`release`
        with the same lane after), False when ``cancel`` was set first (no slice is held)."""
        if lane not in self._running:
            raise ValueError(f"`lane` must be one of {self.lanes}, found {lane!r}")
        with self._cond:
            ticket = _Ticket(page, urgent, lane, next(self._seq))
            self._waiting.append(ticket)
            self._hand_out()
            while not ticket.granted:
                if cancel is not None and cancel.is_set():
                    self._waiting.remove(ticket)
                    return False
                self._cond.wait(CANCEL_POLL if cancel is not None else None)
            return True

    def release(self, lane: str = "normal") -> None:
        with self._cond:
            self._running[lane] -= 1
            self._hand_out()

    @contextmanager
    def slice(self, page, cancel=None, urgent: bool = False, lane: str = "normal"):
        """``with scheduler.slice(page, cancel, urgent, lane) as granted:`` one batch of
        work; ``granted`` is False when the run was cancelled while it waited."""
        granted = self.acquire(page, cancel, urgent, lane)
        try:
            yield granted
        finally:
            if granted:
                self.release(lane)

    def forget(self, page) -> None:
        """``page`` closed: its turns are not kept (its waiting runs leave through cancel)."""
        with self._cond:
            for lane in self.lanes:
                self._served.pop((lane, page), None)


SCHEDULER = Scheduler()
