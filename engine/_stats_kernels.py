"""numba passes of :mod:`engine._stats` over a batch's per-path traces (plain arrays only)."""

from __future__ import annotations

import numpy as np
from numba import njit

_FASTMATH = {"contract", "nsz", "arcp"}


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _cube_sum(traces, b, r, column, mean, keep, cubes):
    """Σ over the lanes ``keep`` of (traces[b, r, column, lane] − mean)³ in a fixed order:
    four interleaved partial sums (lane mod 4), then (s0 + s1) + (s2 + s3)."""
    lanes = cubes.shape[0]
    # a select, not a product: the traces of diverged lanes may hold inf or NaN
    for lane in range(lanes):
        dev = traces[b, r, column, lane] - mean
        cubes[lane] = dev * dev * dev if keep[b, lane] else 0.0
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    s3 = 0.0
    head = lanes - lanes % 4
    for k in range(0, head, 4):
        s0 += cubes[k]
        s1 += cubes[k + 1]
        s2 += cubes[k + 2]
        s3 += cubes[k + 3]
    for k in range(head, lanes):
        s0 += cubes[k]
    return (s0 + s1) + (s2 + s3)


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH)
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
