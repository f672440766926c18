"""The block runner: a batch's output buffers (:class:`BatchOutputs`), reused from batch to
batch, the batch sizes (:class:`_BatchSizer`), and :func:`run_blocks`, which integrates a
batch's blocks on the worker threads."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import kernels
from ._prepare import Prepared
from ._workers import split_over_workers

#: Doubles in one batch's buffers (32 MB): with the histograms, what memory a run needs
#: beyond its results, whatever the number of paths.
BATCH_MAX_FLOATS = 4_000_000


class _BatchSizer:
    """Batch sizes in blocks: one block per thread first (a quick coarse ensemble), then sized
    from the measured speed so a batch takes about ``target_seconds`` (regular partial results
    and progress), never more than doubling and never above ``max_batch``, rounded down to a
    multiple of the threads so that none waits for another's extra block. With ``ramp=False``
    (nobody reads the batches) every batch is the largest: fewer rounds of the passes."""

    def __init__(self, threads: int, max_batch: int, target_seconds: float = 0.25,
                 ramp: bool = True):
        self.threads = max(1, threads)
        self.max_batch = max(1, max_batch)
        if self.max_batch >= self.threads:
            self.max_batch -= self.max_batch % self.threads
        self.target = target_seconds
        self.ramp = ramp
        self.size = min(self.threads, self.max_batch) if ramp else self.max_batch

    def next(self, remaining: int) -> int:
        return max(1, min(self.size, remaining))

    def observe(self, size: int, seconds: float) -> None:
        if not self.ramp:
            return
        rounds = math.ceil(size / self.threads)
        per_round = seconds / max(rounds, 1)
        wanted_rounds = max(1, int(self.target / max(per_round, 1e-6)))
        wanted = wanted_rounds * self.threads
        self.size = max(self.threads, min(wanted, 2 * size, self.max_batch))


class Samples(NamedTuple):
    """The sample paths kept whole: ``x`` (S, R, N, n), ``gain``, ``sigma_gain`` and
    ``input_norm`` (S, R, N); NaN until a path ran."""

    x: np.ndarray
    gain: np.ndarray
    sigma_gain: np.ndarray
    input_norm: np.ndarray

    @classmethod
    def empty(cls, S: int, R: int, N: int, n: int) -> Samples:
        return cls(np.full((S, R, N, n), np.nan), np.full((S, R, N), np.nan),
                   np.full((S, R, N), np.nan), np.full((S, R, N), np.nan))

    def forget(self, first_path: int) -> None:
        """NaN from path ``first_path`` on (its blocks were cancelled before they finished)."""
        for values in self:
            values[first_path:] = np.nan


class BatchOutputs(NamedTuple):
    """The kernel's outputs of a batch of B blocks of L lanes: the block sums ``acc_rel``
    (B, R, N, n), ``acc_gain`` and ``acc_gain_m2`` (B, R, N), ``acc_trace`` (B, R, 3, 1 + n),
    the per-path ``traces`` (B, R, q, L), and per path ``diverged_step`` (B·L,: −1 ran to the
    end, −3 cancelled) and ``max_input`` (B·L,)."""

    acc_rel: np.ndarray
    acc_gain: np.ndarray
    acc_gain_m2: np.ndarray
    acc_trace: np.ndarray
    traces: np.ndarray
    diverged_step: np.ndarray
    max_input: np.ndarray

    def first(self, size: int, lanes: int) -> BatchOutputs:
        """The first ``size`` blocks."""
        block = np.s_[:size]
        path = np.s_[:size * lanes]
        return BatchOutputs(*(a[block] for a in self[:5]), self.diverged_step[path],
                            self.max_input[path])

    def blocks(self, lo: int, hi: int, samples: Samples, lanes: int) -> kernels.Outputs:
        """The kernel's :class:`~engine.kernels.Outputs` of blocks [lo, hi) of the batch."""
        return kernels.Outputs(*(a[lo:hi] for a in self[:5]),
                               self.diverged_step[lo * lanes:hi * lanes],
                               self.max_input[lo * lanes:hi * lanes], *samples)


class _BatchBuffers:
    """The kernel's per-batch outputs, reused from batch to batch (views of the first
    ``size`` blocks), reallocated only when a batch needs more blocks than any before.

    With ``kept`` (n_blocks, R, q, L), a view of the exact bands' values, a batch's traces are
    its blocks of ``kept``: the kernel writes every path's values where the sort will read
    them, instead of into a buffer that a pass then copies."""

    def __init__(self, R: int, N: int, n: int, q: int, lanes: int,
                 kept: np.ndarray | None = None):
        self.shape = (R, N, n, q, lanes)
        self.kept = kept
        self.blocks = 0

    def take(self, first_block: int, size: int) -> BatchOutputs:
        R, N, n, q, L = self.shape
        if size > self.blocks:
            self.blocks = size
            self.sums = (np.empty((size, R, N, n)), np.empty((size, R, N)),
                         np.empty((size, R, N)), np.empty((size, R, 3, 1 + n)))
            self.per_path = (np.empty(size * L, dtype=np.int64), np.empty(size * L))
            self.traces = np.empty((size, R, q, L)) if self.kept is None else None
        traces = (self.traces[:size] if self.kept is None
                  else self.kept[first_block:first_block + size])
        return BatchOutputs(*(a[:size] for a in self.sums), traces,
                            *(a[:size * L] for a in self.per_path))


def run_blocks(prep: Prepared, first_block: int, batch: BatchOutputs, samples: Samples, flag,
               threads: int, priority: str) -> None:
    """Integrate the batch's blocks (from ``first_block``), split into contiguous chunks over
    ``threads`` workers.

    Every block writes only its own slices of the outputs, so the split changes nothing in the
    numbers; it only decides which worker computes which block.
    """
    size = batch.acc_rel.shape[0]

    def run(lo: int, hi: int) -> None:
        a, b = lo - first_block, hi - first_block
        kernels.simulate_batch(prep.model, prep.graph, prep.law, prep.run, lo, hi - lo,
                               batch.blocks(a, b, samples, prep.lanes), flag)

    split_over_workers(first_block, first_block + size, threads, run, priority=priority)


def batch_limit(prep: Prepared, q: int, keep_exact: bool, threads: int) -> int:
    """The most blocks in a batch: its buffers (mostly the per-path traces, beyond the exact
    bands) stay below :data:`BATCH_MAX_FLOATS` doubles, and at least one block per thread."""
    R, L = prep.n_records, prep.lanes
    N, n = prep.run.x0.shape  # the initial state (N, n)
    floats_per_block = R * N * (n + 1) + (0 if keep_exact else L * R * q)
    return max(threads, min(256, int(BATCH_MAX_FLOATS // floats_per_block)))
