"""Timing helpers: a warm-up run, then the best (and median) of at least three repeats."""

from __future__ import annotations

import dataclasses
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

MIN_REPEATS = 3


@dataclasses.dataclass
class Timing:
    """Wall and CPU times (s) of the timed repeats; the warm-up is not included.

    CPU time is that of the whole process (all threads): it does not grow while other jobs
    hold the CPU, so on a shared machine it is the steadier measure of cost, while wall time
    is what a user waits.
    """

    times: list[float]
    cpu_times: list[float]
    warmup: str = "same call"

    @property
    def best(self) -> float:
        return min(self.times)

    @property
    def median(self) -> float:
        return statistics.median(self.times)

    @property
    def best_cpu(self) -> float:
        return min(self.cpu_times)

    def to_dict(self) -> dict[str, Any]:
        return {"times": self.times, "cpu_times": self.cpu_times, "best": self.best,
                "median": self.median, "warmup": self.warmup}


def measure(fn: Callable[[], Any], *, repeats: int = MIN_REPEATS,
            warmup: Callable[[], Any] | None = None, warmup_label: str = "same call",
            self_timed: bool = False) -> Timing:
    """Run ``warmup`` (default: ``fn``) once, then ``fn`` ``repeats`` times (at least 3).

    With ``self_timed`` the function returns its own ``(wall, cpu)`` seconds (the C loop prints
    the times of its integration loop, without process start-up), used instead of ours.
    """
    repeats = max(MIN_REPEATS, repeats)
    (warmup or fn)()
    times, cpu_times = [], []
    for _ in range(repeats):
        wall, cpu, out = _timed(fn)
        if self_timed:
            wall, cpu = (float(v) for v in out)
        times.append(wall)
        cpu_times.append(cpu)
    return Timing(times, cpu_times, warmup_label if warmup is not None else "same call")


def _timed(fn: Callable[[], Any]) -> tuple[float, float, Any]:
    """(wall s, process CPU s, result) of one call."""
    c0 = time.process_time()
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, time.process_time() - c0, out


def measure_interleaved(fns: Sequence[Callable[[], Any]], *, repeats: int = MIN_REPEATS,
                        warmups: Sequence[Callable[[], Any]] | None = None,
                        warmup_label: str = "same call") -> list[Timing]:
    """Time several functions in turns (a, b, a, b, ...) after one warm-up each.

    A ratio of two best times measured one after the other drifts with the machine's speed
    (other jobs, on a shared host, for minutes at a time); taken in turns, every function sees
    the same stretches of a fast or slow machine, so the ratio of their best times stays fair.
    """
    repeats = max(MIN_REPEATS, repeats)
    for warm in warmups or fns:
        warm()
    times: list[list[float]] = [[] for _ in fns]
    cpu_times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            wall, cpu, _ = _timed(fn)
            times[k].append(wall)
            cpu_times[k].append(cpu)
    label = warmup_label if warmups is not None else "same call"
    return [Timing(t, c, label) for t, c in zip(times, cpu_times, strict=True)]
