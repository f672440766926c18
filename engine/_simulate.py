"""The engine's entry points: :func:`simulate` and its incremental form :func:`simulate_iter`.

Paths are integrated in blocks of ``lanes`` paths (:func:`block_lanes`, a function of the
scenario alone); block b always holds paths [b·lanes, (b+1)·lanes). Each block sums its
statistics sequentially and blocks are merged in index order, so results are bit-identical for
any number of threads and any batching. Path p's Brownian increments depend only on (seed, p).
Blocks run on a shared pool of worker threads (the numba kernel releases the GIL), as many as
``numba.get_num_threads()``.

This module is the batch loop; its parts are private modules: :mod:`engine._prepare` (the
kernel's bundles), :mod:`engine._blocks` (the block runner), :mod:`engine._ensemble` (the
statistics merged in block order), :mod:`engine._quantiles`, :mod:`engine._assemble` (the
Result) and :mod:`engine._workers` (threads, cancel flags).
"""

from __future__ import annotations

import collections
import math
import time
from collections.abc import Callable, Iterator

import numba
import numpy as np

# the module the engine, tests and benchmarks import: its parts' names are re-exported here
from ._assemble import RunStatus, make_result
from ._blocks import (  # noqa: F401
    BATCH_MAX_FLOATS,
    _BatchBuffers,
    _BatchSizer,
    batch_limit,
    run_blocks,
)
from ._ensemble import Ensemble
from ._gains import protocol_gains  # noqa: F401
from ._prepare import (  # noqa: F401
    BLOCK_MEMORY_BYTES,
    LANE_CHOICES,
    MAX_BANDED_AGENTS,
    MAX_RECORD_FLOATS,
    TARGET_RECORDS,
    Prepared,
    block_lanes,
    brownian_increments,
    check_budget,
    lu_fill_pattern,
    prepare,
    recording_step,
    work,
)
from ._quantiles import (  # noqa: F401
    EXACT_QUANTILE_MAX_PATHS,
    FINE_BINS,
    HIST_HIGH_EXPONENT,
    HIST_KEY0,
    HIST_LOW_EXPONENT,
    HIST_SHIFT,
    HIST_WIDTH,
    N_BINS,
    PILOT_TAIL,
    QUANTILE_PILOT_PATHS,
    _bin_edges,
    _ensemble_quantiles,
    _FineQuantiles,
    _key_to_value,
    _quantiles_from_histogram,
    _value_to_key,
    quantiles_of_sorted,
)
from ._workers import (  # noqa: F401
    BACKGROUND_NICENESS,
    BACKGROUND_RUNS,
    POLL_SECONDS,
    PRIORITIES,
    CancelFlag,
    CancelToken,
    KernelFlag,
)
from .result import Result
from .scenario import Scenario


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
    flag = KernelFlag(cancel)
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
    S = min(scenario.n_sample_paths if n_sample is None else n_sample, scenario.n_paths)
    prep = prepare(scenario, block_lanes(scenario), S, substeps)
    L = prep.lanes
    n_blocks = math.ceil(scenario.n_paths / L)
    threads = numba.get_num_threads()
    ens = Ensemble(scenario, prep, n_blocks, every_batch, threads, priority)
    sizer = _BatchSizer(threads, batch_limit(prep, ens.q, ens.keep_exact, threads),
                        ramp=every_batch or progress is not None)
    # one set of batch buffers for the whole run, grown to the largest batch: fresh arrays
    # would fault their pages in again on every batch (the kernel zeroes the block sums; a
    # path's traces are read only when it ran to the end without diverging)
    buffers = _BatchBuffers(prep.n_records, scenario.n_agents, scenario.n_states, ens.q, L,
                            ens.kept)
    block = 0
    while block < n_blocks:
        size = sizer.next(n_blocks - block)
        batch_start = time.perf_counter()
        batch = buffers.take(block, size)
        run_blocks(prep, block, batch, ens.samples, flag, threads, priority)
        sizer.observe(size, time.perf_counter() - batch_start)
        stopped = batch.diverged_step == -3
        if stopped.any():  # cancelled inside the kernel: keep only the blocks that finished
            size = int(np.argmax(stopped)) // L
            batch = batch.first(size, L)
            ens.samples.forget((block + size) * L)
        ens.add(batch, block)
        block += size
        cancelled = block < n_blocks and (bool(stopped.any()) or
                                          (cancel is not None and cancel.is_set()))
        complete = block >= n_blocks
        if progress is not None:
            progress(ens.n_done, scenario.n_paths)
        if not (every_batch or complete or cancelled):
            continue  # nobody reads this partial result: build none
        if partial_quantiles or complete or cancelled:
            quantiles = ens.quantiles(last=complete or cancelled)
        else:
            quantiles = ens.no_quantiles()
        yield make_result(ens, quantiles,
                          RunStatus(complete, cancelled, time.perf_counter() - start))
        if cancelled:
            return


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
