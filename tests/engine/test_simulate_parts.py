"""The parts engine._simulate is built from, checked on their own.

The quantile bands of more than EXACT_QUANTILE_MAX_PATHS paths (``_FineQuantiles.quantiles``)
must be the window histogram's quantiles where the level lies inside the pilot's window and the
quarter-octave histogram's elsewhere, whichever of the two it computes; the reference here
composes the two kernels directly, over every record.
"""

from __future__ import annotations

import numpy as np
import pytest

from engine import _quantiles as sim
from engine import kernels
from engine.kernels.bundles import Extremes, Window, WindowOut
from engine.result import QUANTILE_LEVELS


def _whole(work, n_records):
    work(0, n_records)


def _feed(shifted: bool):
    """A _FineQuantiles and histograms fed 40 blocks of 64 lognormal paths (16 pilot blocks);
    with ``shifted`` the later paths of the last two records are 100 times larger, so that
    their median and 90 % level leave the pilot's window."""
    rng = np.random.default_rng(11)
    R, q, L, n_blocks = 5, 3, 64, 40
    fine = sim._FineQuantiles(R, q, L, n_blocks)
    assert fine.pilot_blocks == 16
    hist = np.zeros((R, q, sim.N_BINS), dtype=np.int32)
    low, high = np.full((R, q), np.inf), np.full((R, q), -np.inf)
    n_used = 0
    for first in range(0, n_blocks, 8):
        traces = rng.lognormal(0.0, 1.0, size=(8, R, q, L))
        if shifted and first >= fine.pilot_blocks:
            traces[:, -2:] *= 100.0
        ok = rng.random(8 * L) > 0.05
        sim._histogram_batch(traces, ok, hist, low, high, _whole)
        fine.add(traces, ok, first, _whole)
        n_used += int(ok.sum())
    return fine, hist, low, high, n_used, n_blocks * L


@pytest.mark.parametrize("shifted", [False, True], ids=["inside", "partly-outside"])
def test_fine_quantiles_are_the_window_ones_inside_and_the_coarse_ones_outside(shifted):
    fine, hist, low, high, n_used, n_done = _feed(shifted)
    got, resolution = fine.quantiles(hist, n_used, n_done, low, high, threads=2)

    shape = (len(QUANTILE_LEVELS),) + hist.shape[:2]
    window, width = np.empty(shape), np.empty(shape)
    inside = np.zeros(shape, dtype=bool)
    levels = np.asarray(QUANTILE_LEVELS, dtype=float)
    kernels.window_quantiles(fine.counts, n_used, levels, Window(fine.key_low, fine.shift),
                             Extremes(low, high), 0, shape[1], WindowOut(window, width, inside))
    coarse = np.full(shape, np.nan)
    kernels.histogram_quantiles(hist, n_used, levels, sim._bin_edges(), Extremes(low, high),
                                sim.HIST_KEY0, sim.HIST_SHIFT, 0, shape[1], coarse)
    expected = np.where(inside, window, coarse)
    expected_width = np.where(inside & (width >= 0.0), width, sim.HIST_WIDTH).max()

    assert inside.all() != shifted  # the case the parameter names
    if shifted:
        assert inside[:, :-2].all() and not inside[:, -2:].all()
    assert np.isfinite(got).all()
    np.testing.assert_array_equal(got, expected)
    assert resolution == expected_width
