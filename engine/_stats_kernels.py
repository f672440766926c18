"""numba passes of :mod:`engine._stats` over a batch's per-path traces (plain arrays only)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract", "nsz", "arcp"})
def block_third_moments(traces, ok, means, first_column, first_record, last_record, out):
    """``out[b, r, j]`` = Σ over the lanes ``ok`` of block b of
    (traces[b, r, first_column + j, lane] − means[b, r, j])³, for r in [first, last).

    ``traces`` (B, R, q, L), ``ok`` (B·L,), ``means`` and ``out`` (B, R, J). Each sum takes the
    lanes in a fixed order (four interleaved partial sums, lane mod 4), so it depends on the
    block's paths only, not on threads or batches."""
    n_blocks, _, _, lanes = traces.shape
    n_columns = out.shape[2]
    keep = np.empty(lanes, dtype=np.bool_)
    cubes = np.empty(lanes)
    head = lanes - lanes % 4
    for b in range(n_blocks):
        for lane in range(lanes):
            keep[lane] = ok[b * lanes + lane]
        for r in range(first_record, last_record):
            for j in range(n_columns):
                mean = means[b, r, j]
                # a select, not a product: the traces of diverged lanes may hold inf or NaN
                for lane in range(lanes):
                    dev = traces[b, r, first_column + j, lane] - mean
                    cubes[lane] = dev * dev * dev if keep[lane] else 0.0
                s0 = 0.0
                s1 = 0.0
                s2 = 0.0
                s3 = 0.0
                for k in range(0, head, 4):
                    s0 += cubes[k]
                    s1 += cubes[k + 1]
                    s2 += cubes[k + 2]
                    s3 += cubes[k + 3]
                for k in range(head, lanes):
                    s0 += cubes[k]
                out[b, r, j] = (s0 + s1) + (s2 + s3)
    return None
