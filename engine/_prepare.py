"""A scenario's kernel-ready arrays: the block width, the recording step, the random streams'
keys and the integrator's argument bundles (:class:`Prepared`), and the run's size checks."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from . import kernels
from ._gains import protocol_gains
from .errors import BudgetError
from .kernels.codes import NOISE_CODES
from .protocols import PROTOCOLS, ProtocolGains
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
#: Agents whose gain quantiles are kept.
MAX_BANDED_AGENTS = 8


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


@dataclass(frozen=True)
class Prepared:
    """Kernel-ready arrays of one scenario: the integrator's bundles and the run's shape."""

    model: kernels.Model
    graph: kernels.Graph
    law: kernels.Law
    run: kernels.Run
    lanes: int
    gains: ProtocolGains
    n_records: int
    record_every: int
    n_band: int
    n_sample: int


def prepare(scenario: Scenario, lanes: int, n_sample: int, substeps: int = 1) -> Prepared:
    """The kernel's arguments for ``scenario`` in blocks of ``lanes`` paths, keeping the first
    ``n_sample`` paths whole; ``substeps`` > 1 sums that many normals per step (ΔW of the run
    at dt/substeps summed, see :func:`engine.kernels.batch.simulate_batch`)."""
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
    run = kernels.Run(SCHEMES[scenario.scheme].code, NOISE_CODES[scenario.noise], float(dt),
                      int(scenario.n_steps), int(record_every), int(substeps), key0, key1,
                      np.ascontiguousarray(scenario.c0, dtype=float),
                      np.ascontiguousarray(scenario.initial_state(), dtype=float), int(lanes),
                      int(scenario.n_paths), int(n_sample))
    return Prepared(model=model, graph=graph, law=law, run=run, lanes=int(lanes), gains=gains,
                    n_records=n_records, record_every=record_every,
                    n_band=min(N, MAX_BANDED_AGENTS), n_sample=int(n_sample))
