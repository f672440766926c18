"""numba passes of :mod:`engine._stats` over a batch's per-path traces (plain arrays only)."""

from __future__ import annotations

from numba import njit


@njit(cache=True, nogil=True, error_model="numpy")
def block_third_moments(traces, ok, means, first_column, first_record, last_record, out):
    """``out[b, r, j]`` = Σ over the lanes ``ok`` of block b of
    (traces[b, r, first_column + j, lane] − means[b, r, j])³, for r in [first, last).

    ``traces`` (B, R, q, L), ``ok`` (B·L,), ``means`` and ``out`` (B, R, J). Each sum takes the
    lanes in order, so it depends on the block's paths only (not on threads or batches)."""
    n_blocks, _, _, lanes = traces.shape
    n_columns = out.shape[2]
    for b in range(n_blocks):
        for r in range(first_record, last_record):
            for j in range(n_columns):
                mean = means[b, r, j]
                total = 0.0
                for lane in range(lanes):
                    if ok[b * lanes + lane]:
                        dev = traces[b, r, first_column + j, lane] - mean
                        total += dev * dev * dev
                out[b, r, j] = total
    return None
