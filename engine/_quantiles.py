"""The ensemble's quantile bands: exact from the kept values of up to
:data:`EXACT_QUANTILE_MAX_PATHS` paths, else from quarter-octave histograms refined by a
window histogram set from the first paths (:class:`FineQuantiles`)."""

from __future__ import annotations

import math

import numpy as np

from . import kernels
from ._workers import split_over_workers
from .kernels.bundles import Extremes, Window, WindowOut
from .result import QUANTILE_LEVELS

#: Quantile histograms: a quarter octave per bin, [2^e·(1 + k/4), 2^e·(1 + (k+1)/4)), found
#: from a double's bits shifted right by HIST_SHIFT (its exponent and two leading mantissa
#: bits, as HdrHistogram does), over [2^−133, 2^133) ≈ [1e−40, 1e40]; one more bin below (≤ 0
#: included) and one above. The widest bin, [2^e, 1.25·2^e), spans HIST_WIDTH decades.
HIST_SHIFT = 50
HIST_LOW_EXPONENT, HIST_HIGH_EXPONENT = -133, 133
HIST_KEY0 = (1023 + HIST_LOW_EXPONENT) << (52 - HIST_SHIFT)
N_BINS = ((HIST_HIGH_EXPONENT - HIST_LOW_EXPONENT) << (52 - HIST_SHIFT)) + 2
HIST_WIDTH = math.log10(1.25)
#: Up to this many paths, quantiles are exact (per-path traces kept). Beyond, the paths of the
#: first ceil(QUANTILE_PILOT_PATHS / lanes) blocks are kept (exact quantiles while they run,
#: and at the end when they are every path). Their values then set, per record and quantity,
#: a window from their PILOT_TAIL to their 1 − PILOT_TAIL quantile, split into FINE_BINS
#: bins of about equal width in log scale (a window of order keys, see
#: :func:`engine.kernels.passes.accumulate_window_histogram`), into which every path is counted. A
#: quantile is interpolated inside its bin: in a converged ensemble as in a spread one, the
#: window is narrow where the values are, and a bin holds a small share of the paths. The
#: quarter-octave histograms (HIST_WIDTH decades) serve a level outside the window.
EXACT_QUANTILE_MAX_PATHS = 1000
QUANTILE_PILOT_PATHS = 1000
PILOT_TAIL = 0.05
FINE_BINS = 1024


def _bin_edges() -> np.ndarray:
    """Edges (N_BINS + 1,): bin b holds [edges[b], edges[b + 1]). The regular bins' edges are
    the doubles whose bits are (HIST_KEY0 + b − 1) << HIST_SHIFT; the outer two bins get a
    nominal quarter octave (their quantiles are clamped to the exact min/max)."""
    keys = (HIST_KEY0 + np.arange(N_BINS - 1, dtype=np.int64)) << HIST_SHIFT
    inner = keys.view(np.float64)
    return np.concatenate([[inner[0] / 1.25], inner, [inner[-1] * 1.25]])


_EDGES = _bin_edges()


def _quantiles_from_histogram(hist: np.ndarray, n_used: int, low: np.ndarray,
                              high: np.ndarray, threads: int = 1,
                              records: tuple[int, int] | None = None) -> np.ndarray:
    """Quantiles (3, R, q) from the histograms (R, q, N_BINS), interpolated geometrically
    inside bins (:func:`engine.kernels.passes.histogram_quantiles`), ranges of records on the
    worker threads; with ``records`` (first, stop) only those (the others NaN).

    ``low``/``high`` (R, q) are the exact minimum and maximum; results are clamped to them, so a
    distribution concentrated in one bin gives the exact value rather than the bin's spread.
    """
    R, q, _ = hist.shape
    out = np.full((len(QUANTILE_LEVELS), R, q), np.nan)
    if n_used == 0:
        return out
    levels = np.asarray(QUANTILE_LEVELS, dtype=float)
    first, stop = (0, R) if records is None else records
    extremes = Extremes(low, high)
    split_over_workers(first, stop, threads, min_share=50, work=lambda lo, hi:
                        kernels.histogram_quantiles(hist, n_used, levels, _EDGES, extremes,
                                                     HIST_KEY0, HIST_SHIFT, lo, hi, out))
    return out


def _ensemble_quantiles(exact: np.ndarray | None, hist: np.ndarray, n_used: int,
                        n_done: int, low: np.ndarray, high: np.ndarray, threads: int = 1,
                        last: bool = False) -> np.ndarray:
    """Quantiles (3, R, q): exact from the kept values of the first ``n_done`` paths (R, q,
    ≥ n_done; NaN for the diverged ones, which the sort puts last, leaving the ``n_used``
    others first), else from the histograms.

    Exact quantiles are computed for ranges of records on the worker threads (NumPy's sort
    releases the GIL): the same numbers as one ``np.quantile`` call over all paths. For the
    run's ``last`` result the kept values are sorted where they are (nothing reads their
    order afterwards), saving the copy.
    """
    if exact is not None:
        if n_used == 0:
            return np.full((len(QUANTILE_LEVELS),) + hist.shape[:2], np.nan)

        def work(lo: int, hi: int) -> np.ndarray:
            values = exact[lo:hi, :, :n_done]
            if last:
                values.sort(axis=-1)
            else:
                values = np.sort(values, axis=-1)
            return quantiles_of_sorted(values[..., :n_used], QUANTILE_LEVELS)
        parts = split_over_workers(0, exact.shape[0], threads, min_share=50, work=work)
        return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)
    return _quantiles_from_histogram(hist, n_used, low, high, threads)


def quantiles_of_sorted(ordered: np.ndarray, levels) -> np.ndarray:
    """``np.quantile(values, levels, axis=-1)`` (the default "linear" method, Hyndman & Fan's
    type 7) of ``ordered`` (..., P), the finite ``values`` sorted along their last axis:
    NumPy's interpolation, virtual index q·(P − 1), the neighbours below and above, and the
    lerp that is exact at both ends. One sort serves every level: NumPy's partition of a
    column for several order statistics at once is several times slower than sorting it."""
    P = ordered.shape[-1]
    levels = np.asarray(levels, dtype=float)
    virtual = (P - 1) * levels
    below = np.floor(virtual)
    gamma = virtual - below
    below = np.clip(below, 0, P - 1).astype(np.int64)
    above = np.minimum(below + 1, P - 1)
    at_top = virtual >= P - 1
    below[at_top] = above[at_top] = P - 1
    a = np.moveaxis(ordered[..., below], -1, 0)  # (levels, ...)
    b = np.moveaxis(ordered[..., above], -1, 0)
    g = gamma.reshape((-1,) + (1,) * (ordered.ndim - 1))
    diff = b - a
    return np.where(g >= 0.5, b - diff * (1.0 - g), a + diff * g)


def _key_to_value(keys: np.ndarray) -> np.ndarray:
    """The doubles whose order keys (:func:`engine.kernels.passes.order_key`) are ``keys``."""
    keys = np.asarray(keys, dtype=np.int64)
    return (keys ^ ((keys >> 63) & kernels.ORDER_MASK)).view(np.float64)


def _value_to_key(values: np.ndarray) -> np.ndarray:
    bits = np.ascontiguousarray(values, dtype=np.float64).view(np.int64)
    return bits ^ ((bits >> 63) & kernels.ORDER_MASK)


class _FineQuantiles:
    """Quantiles of more than EXACT_QUANTILE_MAX_PATHS paths in memory independent of their
    number (see :data:`FINE_BINS`): the pilot's values (R, q, pilot slots, path order, NaN for
    a path not counted), then a window histogram per record and quantity."""

    def __init__(self, R: int, q: int, lanes: int, n_blocks: int):
        self.lanes = lanes
        self.pilot_blocks = min(n_blocks, math.ceil(QUANTILE_PILOT_PATHS / lanes))
        self.complete_pilot = self.pilot_blocks == n_blocks  # the pilot is every path
        self.values: np.ndarray | None = np.empty((R, q, self.pilot_blocks * lanes))
        self.ok = np.zeros(self.pilot_blocks * lanes, dtype=bool)
        self.blocks_done = 0
        self.key_low: np.ndarray | None = None
        self.shift = np.zeros((R, q), dtype=np.int64)
        self.counts = np.zeros((R, q, FINE_BINS + 2), dtype=np.int32)  # ≤ 1e7 paths

    def add(self, traces: np.ndarray, ok: np.ndarray, first_block: int, split) -> None:
        """Take a batch's blocks ``traces`` (B, R, q, L), ``ok`` (B·L,) from ``first_block``."""
        L = self.lanes
        if self.values is not None:
            take = max(0, min(traces.shape[0], self.pilot_blocks - first_block))
            if take:
                slots = slice(first_block * L, (first_block + take) * L)
                view = self.values.reshape(*self.values.shape[:2], -1, L)
                view[:, :, first_block:first_block + take] = traces[:take].transpose(1, 2, 0, 3)
                self.values[:, :, slots][:, :, ~ok[:take * L]] = np.nan
                self.ok[slots] = ok[:take * L]
                self.blocks_done = first_block + take
            if self.blocks_done < self.pilot_blocks or self.complete_pilot:
                return
            self._window_from_pilot(split)
            traces, ok = traces[take:], ok[take * L:]
        if self.key_low is not None and traces.shape[0] and ok.any():
            self._count(traces, ok, split)

    def _count(self, traces, ok, split) -> None:
        split(lambda first, last: kernels.accumulate_window_histogram(
            traces, ok, first, last, self.key_low, self.shift, self.counts), traces.shape[1])

    def _window_from_pilot(self, split) -> None:
        """Windows from the pilot's PILOT_TAIL and 1 − PILOT_TAIL quantiles, the narrowest
        shift that fits FINE_BINS bins, and the pilot's counts; its values are dropped."""
        values = self.values
        n0 = int(self.ok.sum())
        self.values = None
        if n0 == 0:
            return  # no pilot path survived: the quarter-octave histograms serve
        kept = values[..., self.ok]  # (R, q, n0), contiguous
        at = (int(PILOT_TAIL * (n0 - 1)), int(math.ceil((1 - PILOT_TAIL) * (n0 - 1))))
        ends = np.partition(kept, at, axis=-1)
        low, high = _value_to_key(ends[..., at[0]]), _value_to_key(ends[..., at[1]])
        span = (high - low).astype(np.float64)
        # 2^shift · FINE_BINS > span: the window holds the pilot's central range
        shift = np.ceil(np.log2(np.maximum(span + 1.0, 1.0) / FINE_BINS))
        self.shift = np.clip(shift, 0, 62).astype(np.int64)
        self.key_low = low
        self._count(kept[None], np.ones(n0, dtype=bool), split)  # one block of n0 lanes

    def quantiles(self, hist, n_used, n_done, low, high, threads) -> tuple[np.ndarray, float]:
        """Quantiles (3, R, q) and their resolution in decades (the widest bin that holds
        one, 0 when exact)."""
        if self.values is not None:
            return _ensemble_quantiles(self.values, hist, n_used, n_done, low, high,
                                       threads), 0.0
        if self.key_low is None or n_used == 0:
            return _quantiles_from_histogram(hist, n_used, low, high, threads), HIST_WIDTH
        shape = (len(QUANTILE_LEVELS),) + hist.shape[:2]
        fine, width = np.empty(shape), np.empty(shape)
        inside = np.zeros(shape, dtype=bool)
        levels = np.asarray(QUANTILE_LEVELS, dtype=float)
        window = Window(self.key_low, self.shift)
        extremes, result = Extremes(low, high), WindowOut(fine, width, inside)
        split_over_workers(0, shape[1], threads, min_share=50, work=lambda lo, hi:
                            kernels.window_quantiles(self.counts, n_used, levels, window,
                                                      extremes, lo, hi, result))
        width = np.where(inside & (width >= 0.0), width, HIST_WIDTH)
        # the quarter-octave quantiles only of the records where a level left the window
        outside = np.flatnonzero(~inside.all(axis=(0, 2)))
        if outside.size == 0:
            return fine, float(width.max())
        coarse = _quantiles_from_histogram(hist, n_used, low, high, threads,
                                           (int(outside[0]), int(outside[-1]) + 1))
        return np.where(inside, fine, coarse), float(width.max())


def _histogram_batch(traces, ok, hist, low, high, split) -> None:
    """Add a batch's non-diverged traces to the histograms, record ranges through
    ``split`` (as the other statistics passes)."""
    split(lambda first, last: kernels.accumulate_log_histogram(
        traces, ok, first, last, hist, low, high, HIST_KEY0, HIST_SHIFT), traces.shape[1])
