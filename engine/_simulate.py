"""The engine's entry points: :func:`simulate` and its incremental form :func:`simulate_iter`.

Paths are integrated in blocks of ``lanes`` paths (:func:`block_lanes`, a function of the
scenario alone); block b always holds paths [b·lanes, (b+1)·lanes). Each block sums its
statistics sequentially and blocks are merged in index order, so results are bit-identical for
any number of threads and any batching. Path p's Brownian increments depend only on (seed, p).
Blocks run on a shared pool of worker threads (the numba kernel releases the GIL), as many as
``numba.get_num_threads()``.
"""

from __future__ import annotations

import collections
import math
import os
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Protocol as TypingProtocol

import numba
import numpy as np
import scipy.sparse as sp

from . import _stats, kernels
from ._gains import protocol_gains
from .errors import BudgetError
from .kernels.codes import NOISE_CODES
from .protocols import PROTOCOLS, ProtocolGains
from .result import QUANTILE_LEVELS, Result
from .scenario import Scenario
from .schemes import SCHEMES

#: Block sizes tried by :func:`block_lanes` (multiples of the AVX2 width, 4) and their measured
#: speed per path-step relative to 64 lanes (paper example, 1 thread, Euler; implicit is alike):
#: wider blocks amortise the per-loop overhead of the vectorised lane loops, multiples of 8 or
#: 16 leave no scalar remainder, and beyond 64 the gain is under 2 %.
LANE_CHOICES = {64: 1.0, 60: 0.95, 56: 0.96, 52: 0.92, 48: 0.94, 44: 0.88, 40: 0.89, 36: 0.83,
                32: 0.86, 28: 0.73, 24: 0.73, 20: 0.62, 16: 0.64}
#: Working arrays of one block kept within this many bytes. Not a cache bound: the lane loops
#: stream through memory well, and wide blocks stay faster per agent-step far beyond L2
#: (measured, N = 10,000 ring with chords, Euler: 16 lanes 15 ns, 32 lanes 11 ns, 64 lanes
#: 12 ns per agent-step); it keeps a block of a large graph (or the implicit scheme's N×N
#: table) from taking hundreds of MB per worker thread.
BLOCK_MEMORY_BYTES = 32 << 20
#: Records aimed at when ``record_every`` is None, and the cap on records × N × n.
TARGET_RECORDS = 500
MAX_RECORD_FLOATS = 250_000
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
#: Doubles in one batch's buffers (32 MB): with the histograms, what memory a run needs
#: beyond its results, whatever the number of paths.
BATCH_MAX_FLOATS = 4_000_000
#: Agents whose gain quantiles are kept.
MAX_BANDED_AGENTS = 8


#: OS niceness of the background pool's threads: large runs yield the cores to interactive ones.
BACKGROUND_NICENESS = 10
#: Large runs that progress side by side on the background pool (more wait for a thread).
BACKGROUND_RUNS = 4
PRIORITIES = ("normal", "background")


class CancelFlag(TypingProtocol):
    """Anything with ``is_set()``, e.g. :class:`threading.Event`."""

    def is_set(self) -> bool: ...


class CancelToken:
    """A cancel flag that the kernels read while they integrate (not only between batches).

    ``set()`` stops a run within one time step of the kernel, whatever its size. A plain
    :class:`threading.Event` passed as ``cancel`` works too, but is polled every
    :data:`POLL_SECONDS` by a helper thread while the run lasts.
    """

    def __init__(self) -> None:
        self.flag = np.zeros(1, dtype=np.uint8)
        self._event = threading.Event()

    def set(self) -> None:
        self.flag[0] = 1
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._event.wait(timeout)


POLL_SECONDS = 0.02


def work(scenario: Scenario) -> int:
    """The work of a run in agent-path-steps: ``n_agents × n_paths × n_steps``."""
    return scenario.n_agents * scenario.n_paths * scenario.n_steps


def check_budget(scenario: Scenario, max_work: float | None) -> None:
    """Raise :class:`BudgetError` when ``scenario`` needs more than ``max_work`` agent-path-steps.

    The message says how much the run needs and which single change would make it fit
    (fewer paths, a shorter horizon or a larger step).
    """
    if max_work is None:
        return
    needed = work(scenario)
    if needed <= max_work:
        return
    ratio = max_work / needed
    paths = int(scenario.n_paths * ratio)
    horizon = scenario.T * ratio
    step = scenario.dt / ratio
    hints = []
    if paths >= 1:
        hints.append(f"at most {paths:,} paths")
    if horizon >= scenario.dt:
        hints.append(f"a horizon T of at most {horizon:.3g}")
    if step <= scenario.T:
        hints.append(f"a time step dt of at least {step:.3g}")
    fit = ("; it would fit with " + ", or ".join(hints)) if hints else ""
    raise BudgetError(needed, max_work,
                      f"this run needs {needed:.3g} agent-path-steps ({scenario.n_agents} agents "
                      f"× {scenario.n_paths:,} paths × {scenario.n_steps:,} steps), above the "
                      f"limit of {max_work:.3g}{fit}")


def block_lanes(scenario: Scenario) -> int:
    """Paths per block (the kernel's structure-of-arrays lanes) for ``scenario``.

    A function of the scenario only, never of the thread count, so the block sums — and so
    every number of a result — are the same on any number of threads. Chooses from
    :data:`LANE_CHOICES` the width that finishes the padded paths soonest on two workers,
    among the widths whose working set (about ``3n + m + 4`` doubles per agent and lane, plus
    the implicit scheme's N×N elimination table) fits :data:`BLOCK_MEMORY_BYTES`.
    """
    N, n, m = scenario.n_agents, scenario.n_states, scenario.n_inputs
    per_lane = 8 * N * (3 * n + m + 4)
    if scenario.scheme == "implicit" and m == 1:
        per_lane += 8 * N * (N + n + 2)
    fits = [L for L in LANE_CHOICES if L * per_lane <= BLOCK_MEMORY_BYTES]
    if not fits:
        return min(LANE_CHOICES)
    P = scenario.n_paths

    def finish(L: int) -> float:
        rounds = math.ceil(math.ceil(P / L) / 2)
        return rounds * L / LANE_CHOICES[L]

    return min(fits, key=lambda L: (finish(L), -L))


def lu_fill_pattern(laplacian: np.ndarray) -> np.ndarray:
    """Entries (N, N) that Gaussian elimination without pivoting of I + D·L can make nonzero:
    the pattern of L and the diagonal, closed under fill-in (row ← row − factor · pivot row).
    """
    pattern = (np.asarray(laplacian) != 0.0) | np.eye(len(laplacian), dtype=bool)
    for col in range(len(pattern)):
        rows = np.flatnonzero(pattern[col + 1:, col]) + col + 1
        if rows.size:
            pattern[np.ix_(rows, np.arange(col + 1, len(pattern)))] |= pattern[col, col + 1:]
    return pattern


def recording_step(scenario: Scenario) -> int:
    """Steps between records: ``record_every`` or an automatic choice (≈ 500 records)."""
    if scenario.record_every is not None:
        return scenario.record_every
    n_steps = scenario.n_steps
    per_record = scenario.n_agents * scenario.n_states
    target = max(20, min(TARGET_RECORDS, MAX_RECORD_FLOATS // max(per_record, 1)))
    step = max(1, math.ceil(n_steps / target))
    for candidate in range(step, 2 * step + 1):  # prefer a divisor so t ends at T
        if n_steps % candidate == 0:
            return candidate
    return step


def brownian_increments(scenario: Scenario, paths) -> np.ndarray:
    """The increments ΔW (P, n_steps, n_noise) that the kernel draws for the given paths.

    ``n_noise`` is 1 for ``noise="common"`` and N for ``"independent"``. Meant for tests and
    for re-implementations that must follow the very same sample paths.
    """
    key0, key1 = _stream_keys(scenario.seed)
    n_noise = 1 if scenario.noise == "common" else scenario.n_agents
    normals = kernels.brownian_normals(key0, key1, np.asarray(paths, dtype=np.int64),
                                        scenario.n_steps, n_noise)
    return math.sqrt(scenario.dt) * normals


def _stream_keys(seed: int) -> tuple[np.uint64, np.uint64]:
    words = np.random.SeedSequence(seed).generate_state(2, dtype=np.uint64)
    return np.uint64(words[0]), np.uint64(words[1])


@dataclass
class _Prepared:
    """Kernel-ready arrays of one scenario."""

    args: tuple
    lanes: int
    gains: ProtocolGains
    n_records: int
    record_every: int
    n_band: int


def _prepare(scenario: Scenario, substeps: int = 1) -> _Prepared:
    """Kernel arguments of ``scenario``; ``substeps`` > 1 sums that many normals per step
    (ΔW of the run at dt/substeps summed, see :func:`engine.kernels.batch.simulate_batch`)."""
    gains = protocol_gains(scenario)
    A = np.ascontiguousarray(scenario.A, dtype=float)
    B = np.ascontiguousarray(scenario.B, dtype=float)
    C = np.ascontiguousarray(scenario.noise_matrix, dtype=float)
    W = sp.csr_array(scenario.adjacency, dtype=float, copy=True)
    W.sum_duplicates()
    W.sort_indices()
    degree = np.asarray(W.sum(axis=1)).ravel().astype(float)
    N, n = scenario.n_agents, scenario.n_states
    dt = scenario.dt
    if scenario.scheme == "implicit":
        laplacian = np.diag(degree) - W.toarray()
        F = np.linalg.inv(np.eye(n) - dt * A)
        FB = F @ B
        KF = gains.K @ F
        KFB = KF @ B
    else:
        laplacian = np.zeros((1, 1))
        F = FB = KF = KFB = np.zeros((1, 1))
    record_every = recording_step(scenario)
    n_records = scenario.n_steps // record_every + 1
    key0, key1 = _stream_keys(scenario.seed)
    model = kernels.Model(
        A, B, C, C @ C, np.ascontiguousarray(gains.K, dtype=float),
        np.ascontiguousarray(gains.P, dtype=float), np.ascontiguousarray(gains.Gamma, dtype=float),
        F, FB, KF, KFB)
    graph = kernels.Graph(W.indptr.astype(np.int64), W.indices.astype(np.int64),
                          W.data.astype(float), degree, np.ascontiguousarray(laplacian),
                          lu_fill_pattern(laplacian))
    law = kernels.Law(PROTOCOLS[scenario.protocol].code, float(scenario.mu),
                      float(scenario.k1), float(scenario.k2), float(scenario.gamma))
    # lanes, n_paths_total and n_sample are set per call by _run_blocks
    run = kernels.Run(SCHEMES[scenario.scheme].code, NOISE_CODES[scenario.noise], float(dt),
                      int(scenario.n_steps), int(record_every), int(substeps), key0, key1,
                      np.ascontiguousarray(scenario.c0, dtype=float),
                      np.ascontiguousarray(scenario.initial_state(), dtype=float), 0, 0, 0)
    args = (model, graph, law, run)
    return _Prepared(args=args, lanes=block_lanes(scenario), gains=gains, n_records=n_records,
                     record_every=record_every,
                     n_band=min(N, MAX_BANDED_AGENTS))


_POOLS: dict[str, ThreadPoolExecutor] = {}
_POOL_LOCK = threading.Lock()


def _lower_priority() -> None:
    # per-thread niceness (Linux): the OS scheduler then gives interactive runs the cores first
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), BACKGROUND_NICENESS)
    except (AttributeError, OSError):  # not Linux, or not permitted: plain sharing then
        pass


def _pool(priority: str = "normal") -> ThreadPoolExecutor:
    """The engine's worker threads (numba kernels release the GIL), shared by all runs of one
    priority; the ``"background"`` pool's threads run at a lower OS priority."""
    with _POOL_LOCK:
        if priority not in _POOLS:
            threads = max(1, numba.config.NUMBA_NUM_THREADS)
            # background: room for several large runs at once, so one run's long blocks do
            # not queue another's; the OS shares the cores among them
            _POOLS[priority] = ThreadPoolExecutor(
                max_workers=threads if priority == "normal" else BACKGROUND_RUNS * threads,
                thread_name_prefix=f"engine-{priority}",
                initializer=_lower_priority if priority == "background" else None)
        return _POOLS[priority]


def _split_over_workers(start: int, stop: int, threads: int, work, min_share: int = 1,
                        priority: str = "normal") -> list:
    """Run ``work(lo, hi)`` on contiguous ranges covering [start, stop), one per worker (at most
    ``threads``, each range at least ``min_share`` long), on the engine's pool; the calling
    thread does the work itself when one worker suffices at normal priority. Returns the
    results in range order.
    """
    count = stop - start
    workers = max(1, min(threads, count // max(1, min_share)))
    if workers == 1 and priority == "normal":
        return [work(start, stop)]
    edges = [start + (count * w) // workers for w in range(workers + 1)]
    futures = [_pool(priority).submit(work, edges[w], edges[w + 1]) for w in range(workers)]
    return [future.result() for future in futures]


def _run_blocks(args, lanes, first_block, size, threads, n_paths, n_sample, acc_rel, acc_gain,
                acc_gain_m2, acc_trace, traces, diverged_step, max_input, samples, flag,
                priority) -> None:
    """Integrate ``size`` blocks, split into contiguous chunks over ``threads`` workers.

    Every block writes only its own slices of the outputs, so the split changes nothing in the
    numbers; it only decides which worker computes which block.
    """
    L = lanes
    model, graph, law, run_ = args
    run_ = run_._replace(lanes=int(L), n_paths_total=int(n_paths), n_sample=int(n_sample))

    def run(lo: int, hi: int) -> None:
        a, b = lo - first_block, hi - first_block
        out = kernels.Outputs(acc_rel[a:b], acc_gain[a:b], acc_gain_m2[a:b], acc_trace[a:b],
                              traces[a:b], diverged_step[a * L:b * L], max_input[a * L:b * L],
                              *samples)
        kernels.simulate_batch(model, graph, law, run_, lo, hi - lo, out, flag)

    _split_over_workers(first_block, first_block + size, threads, run, priority=priority)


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


def _bin_edges() -> np.ndarray:
    """Edges (N_BINS + 1,): bin b holds [edges[b], edges[b + 1]). The regular bins' edges are
    the doubles whose bits are (HIST_KEY0 + b − 1) << HIST_SHIFT; the outer two bins get a
    nominal quarter octave (their quantiles are clamped to the exact min/max)."""
    keys = (HIST_KEY0 + np.arange(N_BINS - 1, dtype=np.int64)) << HIST_SHIFT
    inner = keys.view(np.float64)
    return np.concatenate([[inner[0] / 1.25], inner, [inner[-1] * 1.25]])


_EDGES = _bin_edges()


def _quantiles_from_histogram(hist: np.ndarray, n_used: int, low: np.ndarray,
                              high: np.ndarray, threads: int = 1) -> np.ndarray:
    """Quantiles (3, R, q) from the histograms (R, q, N_BINS), interpolated geometrically
    inside bins (:func:`engine.kernels.passes.histogram_quantiles`), ranges of records on the
    worker threads.

    ``low``/``high`` (R, q) are the exact minimum and maximum; results are clamped to them, so a
    distribution concentrated in one bin gives the exact value rather than the bin's spread.
    """
    R, q, _ = hist.shape
    out = np.full((len(QUANTILE_LEVELS), R, q), np.nan)
    if n_used == 0:
        return out
    levels = np.asarray(QUANTILE_LEVELS, dtype=float)
    _split_over_workers(0, R, threads, min_share=50, work=lambda lo, hi:
                        kernels.histogram_quantiles(hist, n_used, levels, _EDGES, low, high,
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
        parts = _split_over_workers(0, exact.shape[0], threads, min_share=50, work=work)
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
        coarse = _quantiles_from_histogram(hist, n_used, low, high, threads)
        if self.key_low is None or n_used == 0:
            return coarse, HIST_WIDTH
        shape = coarse.shape
        fine, width = np.empty(shape), np.empty(shape)
        inside = np.zeros(shape, dtype=bool)
        levels = np.asarray(QUANTILE_LEVELS, dtype=float)
        _split_over_workers(0, shape[1], threads, min_share=50, work=lambda lo, hi:
                            kernels.window_quantiles(self.counts, n_used, levels,
                                                      self.key_low, self.shift, low, high,
                                                      lo, hi, fine, width, inside))
        width = np.where(inside & (width >= 0.0), width, HIST_WIDTH)
        return np.where(inside, fine, coarse), float(width.max())


def _histogram_batch(traces, ok, hist, low, high, split) -> None:
    """Add a batch's non-diverged traces to the histograms, record ranges through
    ``split`` (as the other statistics passes)."""
    split(lambda first, last: kernels.accumulate_log_histogram(
        traces, ok, first, last, hist, low, high, HIST_KEY0, HIST_SHIFT), traces.shape[1])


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

    def take(self, first_block: int, size: int):
        R, N, n, q, L = self.shape
        if size > self.blocks:
            self.blocks = size
            self.sums = (np.empty((size, R, N, n)), np.empty((size, R, N)),
                         np.empty((size, R, N)), np.empty((size, R, 3, 1 + n)))
            self.per_path = (np.empty(size * L, dtype=np.int64), np.empty(size * L))
            self.traces = np.empty((size, R, q, L)) if self.kept is None else None
        traces = (self.traces[:size] if self.kept is None
                  else self.kept[first_block:first_block + size])
        return (*(a[:size] for a in self.sums), traces,
                *(a[:size * L] for a in self.per_path))


class _KernelFlag:
    """The (1,) uint8 array the kernels read, fed from any :class:`CancelFlag`."""

    def __init__(self, cancel: CancelFlag | None):
        self._stop = threading.Event()
        if isinstance(cancel, CancelToken):
            self.array = cancel.flag
            return
        self.array = np.zeros(1, dtype=np.uint8)
        if cancel is not None:
            threading.Thread(target=self._poll, args=(cancel,), daemon=True,
                             name="engine-cancel-poll").start()

    def _poll(self, cancel: CancelFlag) -> None:
        while not self._stop.wait(POLL_SECONDS):
            if cancel.is_set():
                self.array[0] = 1
                return

    def close(self) -> None:
        self._stop.set()


def simulate_iter(scenario: Scenario, *, cancel: CancelFlag | None = None,
                  progress: Callable[[int, int], None] | None = None,
                  partial_quantiles: bool = True, max_work: float | None = None,
                  priority: str = "normal") -> Iterator[Result]:
    """Run ``scenario`` and yield a :class:`Result` after every batch of paths.

    The first batch has one block of :func:`block_lanes` paths per thread, so a coarse ensemble
    appears quickly; later batches are sized to take about a quarter of a second. The last
    result has ``complete=True``. If ``cancel.is_set()`` becomes true, the kernels stop within
    one time step (a :class:`CancelToken` is read directly, any other flag is polled every
    20 ms) and iteration ends with a result whose ``cancelled`` is True, holding the blocks of
    paths that were finished. ``progress(done_paths, total_paths)`` is called after every
    batch. With ``partial_quantiles=False`` the quantile bands of partial results are NaN (they
    cost a few milliseconds per batch); the last result always has them.

    ``max_work`` (agent-path-steps, see :func:`work`) refuses a larger run up front with a
    :class:`~engine.errors.BudgetError`. ``priority="background"`` runs the kernels on threads
    of lower OS priority, so that a concurrent ``"normal"`` run gets the cores first.
    """
    yield from _run(scenario, cancel, progress, partial_quantiles, max_work, priority, True)


def _run(scenario, cancel, progress, partial_quantiles, max_work, priority,
         every_batch) -> Iterator[Result]:
    """:func:`simulate_iter`'s checks and cancel flag around :func:`_simulate_iter`."""
    if priority not in PRIORITIES:
        raise ValueError(f"`priority` must be one of {PRIORITIES}, found {priority!r}")
    check_budget(scenario, max_work)
    flag = _KernelFlag(cancel)
    try:
        yield from _simulate_iter(scenario, cancel, progress, partial_quantiles, flag.array,
                                  priority, every_batch=every_batch)
    finally:
        flag.close()


def _simulate_iter(scenario, cancel, progress, partial_quantiles, flag,
                   priority, substeps: int = 1,
                   n_sample: int | None = None, every_batch: bool = True) -> Iterator[Result]:
    """The run behind :func:`simulate_iter`. Private knobs of the time-step check
    (``engine._checks``): ``substeps`` (Brownian increments of a run at dt/substeps, summed)
    and ``n_sample`` (sample paths kept, beyond the scenario's limit of 50). With
    ``every_batch=False`` only the last result is built and yielded (:func:`simulate`)."""
    start = time.perf_counter()
    prep = _prepare(scenario, substeps)
    N, n = scenario.n_agents, scenario.n_states
    R = prep.n_records
    S = min(scenario.n_sample_paths if n_sample is None else n_sample, scenario.n_paths)
    q = 1 + n + prep.n_band
    total_rel = np.zeros((R, N, n))
    total_gain = np.zeros((R, N))
    total_dis = np.zeros(R)
    # per-path |ϑ|² and Σ_i (x_ik − x_1k)²: moments for the intervals, largest values for the
    # tail diagnostics, |ϑ|² by path group for the jackknife of fitted rates
    moments = _stats.RunningMoments((R, 1 + n), third=True)
    gain_moments = _stats.RunningMoments((R, N), third=True)
    top = _stats.TopValues(_stats.tail_k_store(scenario.n_paths), (R, 1 + n))
    groups = _stats.GroupSums(R)
    keep_exact = scenario.n_paths <= EXACT_QUANTILE_MAX_PATHS
    # only the last result read and every value kept: its largest values come from the final
    # sort of the exact bands instead of a merge per batch (the same set)
    top_at_end = keep_exact and not every_batch
    L = prep.lanes
    n_blocks = math.ceil(scenario.n_paths / L)
    # up to EXACT_QUANTILE_MAX_PATHS paths: every path's values, by record and quantity, at
    # the path's index (the last block's unused lanes too); a view of it by block is what the
    # kernel writes
    exact = np.empty((R, q, n_blocks * L)) if keep_exact else None
    kept = (exact.reshape(R, q, n_blocks, L).transpose(2, 0, 1, 3) if keep_exact else None)
    hist = np.zeros((R, q, 1 if keep_exact else N_BINS), dtype=np.int32)  # ≤ 1e7 paths
    fine = None if keep_exact else _FineQuantiles(R, q, L, n_blocks)
    resolution = 0.0
    trace_low = np.full((R, q), np.inf)
    trace_high = np.full((R, q), -np.inf)
    sample_x = np.full((S, R, N, n), np.nan)
    sample_gain = np.full((S, R, N), np.nan)
    sample_sigma_gain = np.full((S, R, N), np.nan)
    sample_input_norm = np.full((S, R, N), np.nan)
    final_disagreement = np.full(scenario.n_paths, np.nan)
    max_input_norm = np.full(scenario.n_paths, np.nan)
    diverged_paths: list[np.ndarray] = []
    first_divergence: float | None = None
    n_done = n_used = 0
    t = np.arange(R) * prep.record_every * scenario.dt
    floats_per_block = R * N * (n + 1) + (0 if keep_exact else L * R * q)
    # a batch's buffers (mostly the per-path traces, beyond the exact bands) stay below
    # BATCH_MAX_FLOATS doubles
    threads = numba.get_num_threads()
    max_batch = max(threads, min(256, int(BATCH_MAX_FLOATS // floats_per_block)))

    block = 0
    sizer = _BatchSizer(threads, max_batch, ramp=every_batch or progress is not None)
    # one set of batch buffers for the whole run, grown to the largest batch: fresh arrays
    # would fault their pages in again on every batch (the kernel zeroes the block sums; a
    # path's traces are read only when it ran to the end without diverging)
    buffers = _BatchBuffers(R, N, n, q, L, kept)

    def split(work, n_records: int) -> None:  # the statistics' passes, by record range
        _split_over_workers(0, n_records, threads, work, min_share=16, priority=priority)
    while block < n_blocks:
        size = sizer.next(n_blocks - block)
        batch_start = time.perf_counter()
        (acc_rel, acc_gain, acc_gain_m2, acc_trace, traces, diverged_step,
         max_input) = buffers.take(block, size)
        _run_blocks(prep.args, L, block, size, threads, scenario.n_paths, S, acc_rel, acc_gain,
                    acc_gain_m2, acc_trace, traces, diverged_step, max_input,
                    (sample_x, sample_gain, sample_sigma_gain, sample_input_norm), flag,
                    priority)
        sizer.observe(size, time.perf_counter() - batch_start)
        stopped = diverged_step == -3
        if stopped.any():  # cancelled inside the kernel: keep only the blocks that finished
            size = int(np.argmax(stopped)) // L
            diverged_step = diverged_step[:size * L]
            traces = traces[:size]
            max_input = max_input[:size * L]
            first_lost = (block + size) * L
            sample_x[first_lost:] = np.nan
            sample_gain[first_lost:] = np.nan
            sample_sigma_gain[first_lost:] = np.nan
            sample_input_norm[first_lost:] = np.nan
        ran = diverged_step >= -1
        ok = diverged_step == -1
        counts = ok.reshape(size, L).sum(axis=1)
        trace_m3, gain_m3 = _block_third_moments(traces, ok, counts, acc_trace[:size],
                                                 acc_gain[:size], n, prep.n_band, split)
        for g in range(size):  # merge in block order: thread-count independent
            total_rel += acc_rel[g]
            total_gain += acc_gain[g]
            total_dis += acc_trace[g, :, 0, 0]
            count = int(counts[g])
            if count:
                moments.merge(count, acc_trace[g, :, 1], acc_trace[g, :, 2], trace_m3[g])
                gain_moments.merge(count, acc_gain[g] / count, acc_gain_m2[g], gain_m3[g])
        if not top_at_end:
            top.add(traces, ok, split)
        groups.add(traces, ok, block * L, 0, split)
        paths = slice(block * L, block * L + int(ran.sum()))
        final_disagreement[paths] = np.where(ok[ran], traces[:, -1, 0, :].reshape(-1)[ran],
                                             np.nan)
        max_input_norm[paths] = np.where(ok[ran], max_input[ran], np.nan)
        bad = np.flatnonzero(ran & ~ok)
        if bad.size:
            diverged_paths.append(block * L + bad)
            t_bad = float(diverged_step[bad].min() * scenario.dt)
            first_divergence = t_bad if first_divergence is None else min(first_divergence,
                                                                           t_bad)
        # diverged paths' kept values: NaN, sorted last (the last block's unused lanes lie
        # beyond n_done, where nothing reads)
        if exact is not None and bad.size:
            exact[:, :, block * L + bad] = np.nan
        if exact is None and ok.any():
            _histogram_batch(traces, ok, hist, trace_low, trace_high, split)
        if fine is not None:
            fine.add(traces, ok, block, split)
        n_done += int(ran.sum())
        n_used += int(ok.sum())
        block += size
        cancelled = block < n_blocks and (bool(stopped.any()) or
                                          (cancel is not None and cancel.is_set()))
        complete = block >= n_blocks
        if progress is not None:
            progress(n_done, scenario.n_paths)
        if not (every_batch or complete or cancelled):
            continue  # nobody reads this partial result: build none
        if partial_quantiles or complete or cancelled:
            if fine is not None:
                quantiles, resolution = fine.quantiles(hist, n_used, n_done, trace_low,
                                                       trace_high, threads)
            else:
                quantiles = _ensemble_quantiles(exact, hist, n_used, n_done, trace_low,
                                                trace_high, threads, last=complete or cancelled)
            if top_at_end and n_used:  # the last result: the kept values are sorted now
                top.take_sorted(exact[:, :1 + n, :n_used])
        else:
            quantiles = np.full((len(QUANTILE_LEVELS), R, q), np.nan)
        yield _make_result(scenario, prep, t, total_rel, total_gain, total_dis, quantiles,
                           n_done, n_used,
                           diverged_paths, first_divergence, sample_x, sample_gain,
                           sample_sigma_gain, sample_input_norm, complete, cancelled,
                           time.perf_counter() - start, final_disagreement, max_input_norm,
                           resolution,
                           _trust_fields(scenario, total_rel, total_gain, total_dis, n_used,
                                         moments, gain_moments, top, groups))
        if cancelled:
            return


def _block_third_moments(traces, ok, counts, acc_trace, acc_gain, n, n_band, split):
    """Per block of the batch, the centred sums of cubes (B, R, 1 + n) of |ϑ|² and the
    component errors and (B, R, N) of the gains, about the blocks' means, from the per-path
    traces in one pass over them; the traces hold the gains of the first ``n_band`` agents
    only, so the others' are 0 here (and their intervals the t intervals, see
    :func:`_interval`)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        gain_means = acc_gain[:, :, :n_band] / counts[:, None, None]
    means = np.concatenate([acc_trace[:, :, 1, :], gain_means], axis=2)
    cubes = _stats.block_third_moments(traces, ok, means, 0, split)
    gain_m3 = np.zeros(acc_gain.shape)
    gain_m3[:, :, :n_band] = cubes[:, :, 1 + n:]
    return cubes[:, :, :1 + n], gain_m3


def _trust_fields(scenario, total_rel, total_gain, total_dis, n_used, moments, gain_moments,
                  top, groups) -> dict:
    """Intervals, tail diagnostics and path-group means of a (partial) result."""
    scale = 1.0 / n_used if n_used else np.nan
    component_sum = total_rel.sum(axis=1)
    k = _stats.tail_k(n_used, scenario.n_paths)
    top_values = top.sorted()
    if n_used >= k + 1:
        alpha = _stats.hill_tail_index(top_values, k)
    else:
        alpha = np.full(top_values.shape[1:], np.nan)
    sums = np.column_stack([total_dis, component_sum])
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(sums > 0.0, top_values[0] / sums, np.nan)
    heavy = alpha < _stats.heavy_tail_threshold(k)  # NaN compares False
    return dict(
        ms_disagreement_ci=_interval(moments, total_dis * scale, np.s_[:, 0], True),
        component_error_ci=_interval(moments, component_sum * scale, np.s_[:, 1:], True),
        mean_gain_ci=_interval(gain_moments, total_gain * scale, np.s_[:, :], False,
                               skewed=min(scenario.n_agents, MAX_BANDED_AGENTS)),
        disagreement_tail_index=alpha[:, 0].copy(), component_tail_index=alpha[:, 1:].copy(),
        disagreement_top_share=share[:, 0].copy(), component_top_share=share[:, 1:].copy(),
        disagreement_heavy_tailed=heavy[:, 0].copy(), component_heavy_tailed=heavy[:, 1:].copy(),
        tail_k=int(k), ms_disagreement_by_group=groups.means(),
        n_paths_by_group=groups.counts.copy(), ci_level=_stats.CI_LEVEL,
    )


def _interval(moments, centre, part, nonnegative, skewed: int | None = None) -> np.ndarray:
    """The skewness-corrected interval (engine._stats.skewed_interval) of columns ``part`` of
    ``moments``, about the plotted mean ``centre`` (its rounding, not the merged mean's). Only
    the first ``skewed`` columns (all by default) had their cubes summed: the merge gives the
    others a between-blocks part alone, so they get no skew (the t interval)."""
    m3 = moments.m3[part]
    if skewed is not None:
        m3 = m3.copy()
        m3[..., skewed:] = 0.0
    return _stats.skewed_interval(moments.count, centre, moments.m2[part], m3, nonnegative)


def _make_result(scenario, prep, t, total_rel, total_gain, total_disagreement, quantiles,
                 n_done, n_used,
                 diverged_paths, first_divergence, sample_x, sample_gain, sample_sigma_gain,
                 sample_input_norm, complete, cancelled, elapsed, final_disagreement,
                 max_input_norm, resolution: float, trust: dict) -> Result:
    n = scenario.n_states
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = 1.0 / n_used if n_used else np.nan
    diverged = (np.concatenate(diverged_paths) if diverged_paths
                else np.zeros(0, dtype=np.int64))
    S = sample_x.shape[0]
    sample_index = np.arange(S)
    return Result(
        scenario=scenario, gains=prep.gains, t=t,
        sample_path_index=sample_index,
        sample_x=sample_x.copy(), sample_gain=sample_gain.copy(),
        sample_sigma_gain=sample_sigma_gain.copy(), sample_input_norm=sample_input_norm.copy(),
        sample_diverged=np.isin(sample_index, diverged),
        ms_relative_error=total_rel * scale,
        ms_disagreement=total_disagreement * scale,
        mean_gain=total_gain * scale,
        disagreement_quantiles=quantiles[:, :, 0],
        component_error_quantiles=quantiles[:, :, 1:1 + n],
        gain_quantiles=quantiles[:, :, 1 + n:],
        n_paths_done=n_done, n_paths_used=n_used, n_diverged=int(diverged.size),
        diverged_paths=diverged, first_divergence_time=first_divergence,
        complete=complete, cancelled=cancelled, elapsed=elapsed,
        final_disagreement=final_disagreement.copy(), max_input_norm=max_input_norm.copy(),
        quantile_resolution_decades=resolution,
        **trust,
    )


def simulate(scenario: Scenario, *, progress: Callable[[int, int], None] | None = None,
             cancel: CancelFlag | None = None, max_work: float | None = None,
             priority: str = "normal") -> Result:
    """Run ``scenario`` to the end (or until ``cancel`` is set) and return the last Result.

    Equivalent to exhausting :func:`simulate_iter` (same ``max_work`` and ``priority``).
    Example::

        >>> import engine
        >>> result = engine.simulate(engine.Scenario(n_paths=20, T=1.0))
        >>> result.ms_relative_error.shape   # (records, agents, states)
        (501, 6, 2)
    """
    last = collections.deque(_run(scenario, cancel, progress, False, max_work, priority,
                                  False), maxlen=1)
    return last[0]
