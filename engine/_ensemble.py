"""A run's ensemble statistics, merged batch by batch in block order (:class:`Ensemble`):
the block sums, the moments behind the intervals, the top values and path groups, the kept
values or histograms behind the quantile bands, the sample paths and the per-path outcomes."""

from __future__ import annotations

import numpy as np

from . import _stats
from ._blocks import BatchOutputs, Samples
from ._prepare import Prepared
from ._quantiles import (
    EXACT_QUANTILE_MAX_PATHS,
    N_BINS,
    _ensemble_quantiles,
    _FineQuantiles,
    _histogram_batch,
)
from ._workers import split_over_workers
from .result import QUANTILE_LEVELS
from .scenario import Scenario


class Ensemble:
    """Everything a (partial) result is built from, for the blocks merged so far.

    ``every_batch=False`` (only the last result is read) with every value kept: the largest
    values come from the final sort of the exact bands instead of a merge per batch (the same
    set). Statistics passes run by record range on ``threads`` workers of ``priority``.
    """

    def __init__(self, scenario: Scenario, prep: Prepared, n_blocks: int, every_batch: bool,
                 threads: int, priority: str):
        self.scenario, self.prep = scenario, prep
        self.threads, self.priority = threads, priority
        N, n = scenario.n_agents, scenario.n_states
        R, L = prep.n_records, prep.lanes
        q = 1 + n + prep.n_band
        self.q = q
        self.total_rel = np.zeros((R, N, n))
        self.total_gain = np.zeros((R, N))
        self.total_dis = np.zeros(R)
        # per-path |ϑ|² and Σ_i (x_ik − x_1k)²: moments for the intervals, largest values for
        # the tail diagnostics, |ϑ|² by path group for the jackknife of fitted rates
        self.moments = _stats.RunningMoments((R, 1 + n), third=True)
        self.gain_moments = _stats.RunningMoments((R, N), third=True)
        self.top = _stats.TopValues(_stats.tail_k_store(scenario.n_paths), (R, 1 + n))
        self.groups = _stats.GroupSums(R)
        self.keep_exact = scenario.n_paths <= EXACT_QUANTILE_MAX_PATHS
        self.top_at_end = self.keep_exact and not every_batch
        # up to EXACT_QUANTILE_MAX_PATHS paths: every path's values, by record and quantity,
        # at the path's index (the last block's unused lanes too); a view of it by block
        # (``kept``) is what the kernel writes
        self.exact = np.empty((R, q, n_blocks * L)) if self.keep_exact else None
        self.kept = (self.exact.reshape(R, q, n_blocks, L).transpose(2, 0, 1, 3)
                     if self.keep_exact else None)
        self.hist = np.zeros((R, q, 1 if self.keep_exact else N_BINS), dtype=np.int32)
        self.fine = None if self.keep_exact else _FineQuantiles(R, q, L, n_blocks)
        self.trace_low = np.full((R, q), np.inf)
        self.trace_high = np.full((R, q), -np.inf)
        self.samples = Samples.empty(prep.n_sample, R, N, n)
        self.final_disagreement = np.full(scenario.n_paths, np.nan)
        self.max_input_norm = np.full(scenario.n_paths, np.nan)
        self.diverged_paths: list[np.ndarray] = []
        self.first_divergence: float | None = None
        self.n_done = self.n_used = 0
        self.resolution = 0.0  # of the last bands computed, in decades (0: exact)
        self.t = np.arange(R) * prep.record_every * scenario.dt

    def _split(self, work, n_records: int) -> None:  # the statistics' passes, by record range
        split_over_workers(0, n_records, self.threads, work, min_share=16,
                           priority=self.priority)

    def add(self, batch: BatchOutputs, block: int) -> None:
        """Merge the finished blocks ``batch`` (the first is block ``block``)."""
        L = self.prep.lanes
        size = batch.traces.shape[0]
        traces, diverged_step = batch.traces, batch.diverged_step
        ran = diverged_step >= -1
        ok = diverged_step == -1
        counts = ok.reshape(size, L).sum(axis=1)
        trace_m3, gain_m3 = self._third_moments(batch, ok, counts)
        for g in range(size):  # merge in block order: thread-count independent
            self.total_rel += batch.acc_rel[g]
            self.total_gain += batch.acc_gain[g]
            self.total_dis += batch.acc_trace[g, :, 0, 0]
            count = int(counts[g])
            if count:
                self.moments.merge(count, batch.acc_trace[g, :, 1], batch.acc_trace[g, :, 2],
                                   trace_m3[g])
                self.gain_moments.merge(count, batch.acc_gain[g] / count,
                                        batch.acc_gain_m2[g], gain_m3[g])
        if not self.top_at_end:
            self.top.add(traces, ok, self._split)
        self.groups.add(traces, ok, block * L, 0, self._split)
        paths = slice(block * L, block * L + int(ran.sum()))
        self.final_disagreement[paths] = np.where(
            ok[ran], traces[:, -1, 0, :].reshape(-1)[ran], np.nan)
        self.max_input_norm[paths] = np.where(ok[ran], batch.max_input[ran], np.nan)
        bad = np.flatnonzero(ran & ~ok)
        if bad.size:
            self.diverged_paths.append(block * L + bad)
            t_bad = float(diverged_step[bad].min() * self.scenario.dt)
            self.first_divergence = (t_bad if self.first_divergence is None
                                     else min(self.first_divergence, t_bad))
        # diverged paths' kept values: NaN, sorted last (the last block's unused lanes lie
        # beyond n_done, where nothing reads)
        if self.exact is not None and bad.size:
            self.exact[:, :, block * L + bad] = np.nan
        if self.exact is None and ok.any():
            _histogram_batch(traces, ok, self.hist, self.trace_low, self.trace_high,
                             self._split)
        if self.fine is not None:
            self.fine.add(traces, ok, block, self._split)
        self.n_done += int(ran.sum())
        self.n_used += int(ok.sum())

    def _third_moments(self, batch: BatchOutputs, ok, counts):
        """Per block of the batch, the centred sums of cubes (B, R, 1 + n) of |ϑ|² and the
        component errors and (B, R, N) of the gains, about the blocks' means, from the
        per-path traces in one pass over them; the traces hold the gains of the first
        ``n_band`` agents only, so the others' are 0 here (and their intervals the t
        intervals, see :func:`engine._assemble.interval`)."""
        n, n_band = self.scenario.n_states, self.prep.n_band
        acc_gain = batch.acc_gain
        with np.errstate(invalid="ignore", divide="ignore"):
            gain_means = acc_gain[:, :, :n_band] / counts[:, None, None]
        means = np.concatenate([batch.acc_trace[:, :, 1, :], gain_means], axis=2)
        cubes = _stats.block_third_moments(batch.traces, ok, means, 0, self._split)
        gain_m3 = np.zeros(acc_gain.shape)
        gain_m3[:, :, :n_band] = cubes[:, :, 1 + n:]
        return cubes[:, :, :1 + n], gain_m3

    def quantiles(self, last: bool) -> np.ndarray:
        """The bands (3, R, q) of the paths merged so far (their resolution in
        :attr:`resolution`); ``last``: the run's last result (the kept values may be sorted
        in place)."""
        if self.fine is not None:
            quantiles, self.resolution = self.fine.quantiles(
                self.hist, self.n_used, self.n_done, self.trace_low, self.trace_high,
                self.threads)
            return quantiles
        quantiles = _ensemble_quantiles(self.exact, self.hist, self.n_used, self.n_done,
                                        self.trace_low, self.trace_high, self.threads,
                                        last=last)
        if self.top_at_end and self.n_used:  # the last result: the kept values are sorted now
            n = self.scenario.n_states
            self.top.take_sorted(self.exact[:, :1 + n, :self.n_used])
        return quantiles

    def no_quantiles(self) -> np.ndarray:
        """NaN bands (3, R, q), for a partial result that skips them."""
        return np.full((len(QUANTILE_LEVELS), self.prep.n_records, self.q), np.nan)
