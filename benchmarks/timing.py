"""Timing helpers: a warm-up run, then the best (and median) of at least three repeats."""

from __future__ import annotations

import dataclasses
import statistics
import time
from collections.abc import Callable
from typing import Any

MIN_REPEATS = 3


@dataclasses.dataclass
class Timing:
    """Wall times (s) of the timed repeats; the warm-up is not included."""

    times: list[float]
    warmup: str = "same call"

    @property
    def best(self) -> float:
        return min(self.times)

    @property
    def median(self) -> float:
        return statistics.median(self.times)

    def to_dict(self) -> dict[str, Any]:
        return {"times": self.times, "best": self.best, "median": self.median,
                "warmup": self.warmup}


def measure(fn: Callable[[], Any], *, repeats: int = MIN_REPEATS,
            warmup: Callable[[], Any] | None = None, warmup_label: str = "same call",
            self_timed: bool = False) -> Timing:
    """Run ``warmup`` (default: ``fn``) once, then ``fn`` ``repeats`` times (at least 3).

    With ``self_timed`` the function returns its own elapsed seconds (the C loop prints the time
    of its integration loop, without process start-up), which are used instead of wall time.
    """
    repeats = max(MIN_REPEATS, repeats)
    (warmup or fn)()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        wall = time.perf_counter() - t0
        times.append(float(out) if self_timed else wall)
    return Timing(times, warmup_label if warmup is not None else "same call")
