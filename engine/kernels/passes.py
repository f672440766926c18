"""Passes over the recorded traces after the integration: log and window histograms, their
quantiles, path-group sums, the blocks' sums of cubes and the top values (each over a range of
records, so ranges can run on different threads)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .codes import FASTMATH
from .record import lane_sum
from .rng import bits_float

#: Flips every bit but the sign of a negative double's bits: the int64 keys then order as the
#: doubles do (−0 before +0), so exact minima and maxima are integer ones, which vectorise.
ORDER_MASK = 0x7FFFFFFFFFFFFFFF


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def order_key(bits):
    """A double's bits as an int64 that orders as the doubles do; its own inverse."""
    return bits ^ ((bits >> 63) & ORDER_MASK)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _hist_bin(bits, key0, shift, n_bins):
    """The histogram bin of a double's bits (see :func:`accumulate_log_histogram`)."""
    return min(max((bits >> shift) - key0 + 1, 0), n_bins - 1)


@njit(cache=True, nogil=True, error_model="numpy")
def _full_blocks(ok, lanes):
    """Per block of ``ok`` (B·L,): True when every lane is used."""
    n_blocks = ok.shape[0] // lanes
    full = np.ones(n_blocks, dtype=np.bool_)
    for blk in range(n_blocks):
        for lane in range(lanes):
            if not ok[blk * lanes + lane]:
                full[blk] = False
    return full


@njit(cache=True, nogil=True, error_model="numpy")
def accumulate_log_histogram(traces, ok, first_record, last_record, hist, low, high, key0,
                             shift):
    """Add the paths ``ok`` (B·L,) of ``traces`` (B, R, q, L) to log histograms, records
    [first, last).

    A value's bin is its bits shifted right by ``shift`` (sign, exponent and the leading
    mantissa bits: 52 − ``shift`` of them split each octave into equal parts), less ``key0``,
    plus 1, clipped to [0, bins − 1]: bin 0 holds values ≤ 0 and those below the range, the
    last bin those above it and +inf. No logarithm and no table, so the lane loops vectorise.
    ``low``/``high`` (R, q) track the exact minimum and maximum. Distinct record ranges touch
    distinct parts of the outputs, so ranges can be filled by different threads; counts do
    not depend on order. NaN must not occur among the paths ``ok``.
    """
    n_blocks, _, q, lanes = traces.shape
    n_bins = hist.shape[2]
    bits = traces.view(np.int64)
    low_bits = low.view(np.int64)
    high_bits = high.view(np.int64)
    full = _full_blocks(ok, lanes)
    index = np.empty(lanes, dtype=np.int64)
    for r in range(first_record, last_record):  # record outermost: hist[r] stays in cache
        for j in range(q):
            lo = order_key(low_bits[r, j])
            hi = order_key(high_bits[r, j])
            for blk in range(n_blocks):
                if full[blk]:  # the common case: no test per lane
                    for lane in range(lanes):
                        b = bits[blk, r, j, lane]
                        lo = min(lo, order_key(b))
                        hi = max(hi, order_key(b))
                        index[lane] = _hist_bin(b, key0, shift, n_bins)
                    for lane in range(lanes):
                        hist[r, j, index[lane]] += 1
                    continue
                for lane in range(lanes):
                    if ok[blk * lanes + lane]:
                        b = bits[blk, r, j, lane]
                        lo = min(lo, order_key(b))
                        hi = max(hi, order_key(b))
                        hist[r, j, _hist_bin(b, key0, shift, n_bins)] += 1
            low_bits[r, j] = order_key(lo)
            high_bits[r, j] = order_key(hi)
    return None


@njit(cache=True, nogil=True, error_model="numpy")
def accumulate_groups(traces, ok, first_path, column, first_record, last_record, sums):
    """Add ``traces[b, r, column, lane]`` of the paths ``ok`` (B·L,) — global path
    ``first_path + b·L + lane`` — to ``sums[r, path % G]`` (R, G) for r in [first, last).
    Every sum takes its paths in increasing order: a group's sums do not depend on how paths
    were batched or records split over threads."""
    n_blocks, _, _, lanes = traces.shape
    n_groups = sums.shape[1]
    group = np.empty(lanes, dtype=np.int64)
    # block outermost, so a block's records are read in memory order (record outermost read
    # one run of lanes per block, far apart); a record's G sums lie side by side, in L1
    for b in range(n_blocks):
        for lane in range(lanes):
            group[lane] = (first_path + b * lanes + lane) % n_groups
        for r in range(first_record, last_record):
            for lane in range(lanes):
                if ok[b * lanes + lane]:
                    sums[r, group[lane]] += traces[b, r, column, lane]
    return None


@njit(cache=True, nogil=True, error_model="numpy")
def merge_top_values(traces, ok, first_record, last_record, top):
    """Keep in ``top`` (R, q, k), a binary min-heap along its last axis (the smallest kept value
    first; a sorted row is one), the k largest of its values and of ``traces[b, r, j, lane]``
    (B, R, q, L) over the paths ``ok`` (B·L,), for every record r in [first, last) and j < q.
    The kept values are a set: the same for any order or batching of the paths. A heap
    replaces its smallest value in O(log k) steps, where a sorted row slid O(k) values for
    every value taken. NaN never enters."""
    _, q, k = top.shape
    n_blocks, _, _, lanes = traces.shape
    for r in range(first_record, last_record):  # record outermost: top[r] stays in cache
        for j in range(q):
            for b in range(n_blocks):
                for lane in range(lanes):
                    if not ok[b * lanes + lane]:
                        continue
                    v = traces[b, r, j, lane]
                    if not v > top[r, j, 0]:
                        continue
                    slot = 0  # v replaces the smallest; sift it down to where it belongs
                    while True:
                        child = 2 * slot + 1
                        if child >= k:
                            break
                        if child + 1 < k and top[r, j, child + 1] < top[r, j, child]:
                            child += 1
                        if not top[r, j, child] < v:
                            break
                        top[r, j, slot] = top[r, j, child]
                        slot = child
                    top[r, j, slot] = v
    return None


@njit(cache=True, nogil=True, error_model="numpy")
def histogram_quantiles(hist, n_used, levels, edges, extremes, key0, shift, first_record,
                        last_record, out):
    """Quantiles ``out`` (len(levels), R, q) of the histograms ``hist`` (R, q, bins) of
    ``n_used`` values, records [first, last): for level ℓ (ascending) the first bin whose
    cumulative count reaches ℓ·n_used, interpolated geometrically between its ``edges`` by
    the share of the count it still needs, clamped to the exact ``extremes`` (a
    :class:`~engine.kernels.bundles.Extremes`). The scan starts at the bin of the minimum
    (none below it holds a value)."""
    _, q, n_bins = hist.shape
    low, high = extremes.low, extremes.high
    low_bits = low.view(np.int64)
    for r in range(first_record, last_record):
        for j in range(q):
            idx = _hist_bin(low_bits[r, j], key0, shift, n_bins)
            before = 0
            for li in range(levels.shape[0]):
                target = levels[li] * n_used
                while idx < n_bins - 1 and before + hist[r, j, idx] < target:
                    before += hist[r, j, idx]
                    idx += 1
                inside = hist[r, j, idx]
                frac = min(max((target - before) / max(inside, 1), 0.0), 1.0)
                value = edges[idx] * (edges[idx + 1] / edges[idx]) ** frac
                out[li, r, j] = min(max(value, low[r, j]), high[r, j])
    return None



@njit(cache=True, nogil=True, error_model="numpy")
def accumulate_window_histogram(traces, ok, first_record, last_record, key_low, shift, counts):
    """Add the paths ``ok`` (B·L,) of ``traces`` (B, R, q, L) to ``counts`` (R, q, W + 2),
    records [first, last): a histogram of the order keys (:func:`order_key` of the bits) of
    a window [key_low, key_low + W·2^shift) per record and quantity (``key_low``, ``shift``
    (R, q) int64). Bin b + 1 holds the keys key_low + [b·2^shift, (b + 1)·2^shift), bin 0
    those below the window, bin W + 1 those above. Over a positive range the keys are the
    exponent and mantissa bits, so the bins are about equally wide in log scale, the finer
    the narrower the window (HdrHistogram's significant digits, set per record and
    quantity). A shift and an add per value, like :func:`accumulate_log_histogram`, so the
    lanes vectorise; counts do not depend on the order of the paths. NaN must not occur
    among the paths ``ok``."""
    n_blocks, _, q, lanes = traces.shape
    n_bins = counts.shape[2]
    bits = traces.view(np.int64)
    full = _full_blocks(ok, lanes)
    index = np.empty(lanes, dtype=np.int64)
    for r in range(first_record, last_record):  # record outermost: counts[r] stays in cache
        for j in range(q):
            k0 = key_low[r, j]
            s = shift[r, j]
            for blk in range(n_blocks):
                if full[blk]:
                    for lane in range(lanes):
                        offset = order_key(bits[blk, r, j, lane]) - k0
                        index[lane] = min(max((offset >> s) + 1, 0), n_bins - 1)
                    for lane in range(lanes):
                        counts[r, j, index[lane]] += 1
                    continue
                for lane in range(lanes):
                    if ok[blk * lanes + lane]:
                        offset = order_key(bits[blk, r, j, lane]) - k0
                        counts[r, j, min(max((offset >> s) + 1, 0), n_bins - 1)] += 1
    return None


@njit(cache=True, nogil=True, error_model="numpy")
def window_quantiles(counts, n_used, levels, window, extremes, first_record, last_record,
                     result):
    """Quantiles ``result.values`` (len(levels), R, q) from the window histograms ``counts``
    (R, q, W + 2) of :func:`accumulate_window_histogram` over ``n_used`` values, records
    [first, last), for the ``window`` (a :class:`~engine.kernels.bundles.Window`): for level ℓ
    (ascending) the bin where the count reaches ℓ·(n_used − 1) + ½ (the middle of
    np.quantile's virtual index), interpolated linearly inside it, clamped to the exact
    ``extremes``. ``result.inside`` (same shape, bool) is False where the level falls below or
    above the window (``values`` is then not set); ``result.width`` holds the bin's width in
    decades (−1 for a bin whose lower edge is not positive)."""
    _, q, n_bins = counts.shape
    key_low, shift = window.key_low, window.shift
    low, high = extremes.low, extremes.high
    out, width, inside = result.values, result.width, result.inside
    for r in range(first_record, last_record):
        for j in range(q):
            step = np.int64(1) << shift[r, j]
            before = 0
            idx = 0
            for li in range(levels.shape[0]):
                target = levels[li] * (n_used - 1) + 0.5
                while idx < n_bins - 1 and before + counts[r, j, idx] < target:
                    before += counts[r, j, idx]
                    idx += 1
                if idx == 0 or idx == n_bins - 1:
                    inside[li, r, j] = False
                    continue
                inside[li, r, j] = True
                start = key_low[r, j] + (idx - 1) * step
                stop = start + step
                lo = bits_float(np.uint64(start ^ ((start >> 63) & ORDER_MASK)))
                hi = bits_float(np.uint64(stop ^ ((stop >> 63) & ORDER_MASK)))
                frac = min(max((target - before) / max(counts[r, j, idx], 1), 0.0), 1.0)
                value = lo + frac * (hi - lo)
                out[li, r, j] = min(max(value, low[r, j]), high[r, j])
                width[li, r, j] = math.log10(hi / lo) if lo > 0.0 else -1.0
    return None


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def _cube_sum(traces, b, r, column, mean, keep, cubes):
    """Σ over the lanes ``keep`` of (traces[b, r, column, lane] − mean)³, in
    :func:`~engine.kernels.record.lane_sum`'s order (``cubes`` (L,) scratch)."""
    # a select, not a product: the traces of diverged lanes may hold inf or NaN
    for lane in range(cubes.shape[0]):
        dev = traces[b, r, column, lane] - mean
        cubes[lane] = dev * dev * dev if keep[b, lane] else 0.0
    return lane_sum(cubes)


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH)
def block_third_moments(traces, ok, means, first_column, first_record, last_record,
                        record_outer, out):
    """``out[b, r, j]`` = Σ over the lanes ``ok`` of block b of
    (traces[b, r, first_column + j, lane] − means[b, r, j])³, for r in [first, last).

    ``traces`` (B, R, q, L), ``ok`` (B·L,), ``means`` and ``out`` (B, R, J). Each sum depends on
    the block's paths only (not on threads or batches). ``record_outer`` walks records
    outermost, in memory order for the kept bands' view (blocks side by side within a record);
    else blocks outermost, in memory order for a batch buffer."""
    n_blocks, _, _, lanes = traces.shape
    n_columns = out.shape[2]
    keep = ok.reshape(n_blocks, lanes)
    cubes = np.empty(lanes)
    if record_outer:
        for r in range(first_record, last_record):
            for j in range(n_columns):
                for b in range(n_blocks):
                    out[b, r, j] = _cube_sum(traces, b, r, first_column + j, means[b, r, j],
                                             keep, cubes)
    else:
        for b in range(n_blocks):
            for r in range(first_record, last_record):
                for j in range(n_columns):
                    out[b, r, j] = _cube_sum(traces, b, r, first_column + j, means[b, r, j],
                                             keep, cubes)
    return None
