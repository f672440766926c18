"""The integrator's loop: blocks of paths, up to three passes per block, steps and records.

Every helper is ``inline="always"``, so the compiled loop is the one the helpers spell out.

Paths integrated side by side in one block (the SIMD lanes of the structure-of-arrays layout)
are a run-time value, ``run.lanes``: block b holds global paths [b·lanes, (b+1)·lanes). It must
stay a run-time value: with a compile-time trip count LLVM unrolls the lane loops fully before
its loop vectoriser runs and then cannot prove the arrays distinct, so the code stays scalar.
Multiples of 16 (4 AVX2 registers × the vectoriser's interleave of 4) leave no scalar
remainder; ``engine._simulate.block_lanes`` picks the width.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .bundles import Drift, Explicit, Implicit, Noise, Tally
from .codes import DIVERGENCE_BOUND, FASTMATH, NOISE_COMMON, SCHEME_IMPLICIT
from .drift import drift, drift_n2m1
from .record import clear_block, record_block
from .rng import lane_normals, seed_path_state
from .steps import explicit_step, implicit_step_dense, implicit_step_m_matrix


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def new_work(n_agents, n, m, lanes, n_noise, scheme, m_matrix):
    """A block's scratch bundles (:mod:`engine.kernels.bundles`): Drift, Noise, Explicit,
    Implicit and Tally."""
    nm = n_agents * m
    na_m = n_agents if m_matrix else 1
    dense = np.empty((nm, nm)) if scheme == SCHEME_IMPLICIT else np.empty((1, 1))
    dense_rhs = np.empty(nm) if scheme == SCHEME_IMPLICIT else np.empty(1)
    dr = Drift(np.empty((n_agents, n, lanes)), np.empty((n_agents, m, lanes)),
               np.empty((n_agents, n, lanes)), np.empty((n_agents, lanes)),
               np.empty((n_agents, lanes)), np.empty((n_agents, lanes)), np.empty(lanes),
               np.empty(lanes))
    nz = Noise(np.empty((n_noise, lanes)), np.empty(lanes), np.empty(lanes),
               np.empty(lanes, dtype=np.uint64), np.empty(lanes, dtype=np.uint64),
               np.empty(lanes, dtype=np.uint64), np.empty(lanes, dtype=np.uint64),
               np.empty(4, dtype=np.uint64))
    ex = Explicit(np.empty(lanes), np.ones(lanes), np.ones(lanes), np.empty((n, lanes)),
                  np.empty((n, lanes)))
    im = Implicit(np.empty((n_agents, n)), np.empty((n_agents, m)), dense, dense_rhs,
                  np.empty((na_m, n, lanes)), np.empty((na_m, lanes)), np.empty((na_m, lanes)),
                  np.empty((na_m, na_m, lanes)))
    ta = Tally(np.ones(lanes), np.empty(lanes), np.empty(lanes), np.empty(lanes),
               np.empty(lanes), np.empty(n_agents), np.empty(lanes))
    return dr, nz, ex, im, ta


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def start_paths(x, c, nz, run, block):
    """Seed the block's lanes' streams and set their initial state."""
    n_agents, n, lanes = x.shape
    for lane in range(lanes):
        path = block * lanes + lane
        seed_path_state(run.key0, run.key1, path, nz.state)
        nz.s0[lane] = nz.state[0]
        nz.s1[lane] = nz.state[1]
        nz.s2[lane] = nz.state[2]
        nz.s3[lane] = nz.state[3]
        for i in range(n_agents):
            c[i, lane] = run.c0[i]
            for a in range(n):
                x[i, a, lane] = run.x0[i, a]


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def draw_increments(nz, substeps, sqrt_dt, have_spare):
    """ΔW of one step into ``nz.dw``: per path the very sequence of ``brownian_normals``, the
    ``substeps`` normals of a channel summed. Returns whether a spare normal is left."""
    dw, spare, cos_tmp = nz.dw, nz.spare, nz.cos_tmp
    n_noise, lanes = dw.shape
    for j in range(n_noise):
        if have_spare:
            for lane in range(lanes):
                dw[j, lane] = sqrt_dt * spare[lane]
            have_spare = False
        else:
            lane_normals(nz.s0, nz.s1, nz.s2, nz.s3, cos_tmp, spare)
            for lane in range(lanes):
                dw[j, lane] = sqrt_dt * cos_tmp[lane]
            have_spare = True
    for _sub in range(1, substeps):  # the fine run's later sub-steps, summed
        for j in range(n_noise):
            if have_spare:
                for lane in range(lanes):
                    dw[j, lane] += sqrt_dt * spare[lane]
                have_spare = False
            else:
                lane_normals(nz.s0, nz.s1, nz.s2, nz.s3, cos_tmp, spare)
                for lane in range(lanes):
                    dw[j, lane] += sqrt_dt * cos_tmp[lane]
                have_spare = True
    return have_spare


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def mark_diverged(x, c, norm2, done, step):
    """Mark in ``done`` the running lanes whose Σ x² + Σ c² is not finite or above the
    bound² (NaN fails `<`) at ``step``."""
    n_agents, n, lanes = x.shape
    for lane in range(lanes):
        norm2[lane] = 0.0
    for i in range(n_agents):
        for lane in range(lanes):
            norm2[lane] += c[i, lane] * c[i, lane]
        for a in range(n):
            for lane in range(lanes):
                norm2[lane] += x[i, a, lane] * x[i, a, lane]
    for lane in range(lanes):
        if done[lane] < 0 and not norm2[lane] < DIVERGENCE_BOUND * DIVERGENCE_BOUND:
            done[lane] = step


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def running_lanes(done, block, lanes, n_paths_total):
    """How many used lanes of the block have not diverged."""
    running = 0
    for lane in range(lanes):
        if done[lane] < 0 and block * lanes + lane < n_paths_total:
            running += 1
    return running


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def park_diverged(x, c, done):
    """Reset diverged lanes to a harmless state (x = 0, c = 1) so they stay finite."""
    n_agents, n, lanes = x.shape
    for lane in range(lanes):
        if done[lane] >= 0:
            for i in range(n_agents):
                c[i, lane] = 1.0
                for a in range(n):
                    x[i, a, lane] = 0.0


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def exclude_diverged(weight, done, block, n_paths_total):
    """Weight 0 for unused slots and newly diverged lanes; True if a lane was newly excluded
    (the block must then be integrated once more)."""
    lanes = weight.shape[0]
    fresh = False
    for lane in range(lanes):
        path = block * lanes + lane
        if path >= n_paths_total:
            weight[lane] = 0.0
        elif done[lane] >= 0 and weight[lane] != 0.0:
            weight[lane] = 0.0
            fresh = True
    return fresh


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def finish_block(out, done, local_block, block, run, stopped):
    """The block's per-path outputs: |u| max (from its square) and the divergence codes."""
    lanes = run.lanes
    for lane in range(lanes):
        row = local_block * lanes + lane
        path = block * lanes + lane
        out.max_input[row] = np.sqrt(out.max_input[row])
        if stopped:
            out.diverged_step[row] = -3
        else:
            out.diverged_step[row] = -2 if path >= run.n_paths_total else done[lane]


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH)
def simulate_batch(model, graph, law, run, first_block, n_blocks, out, cancel):
    """Integrate the blocks [first_block, first_block + n_blocks) of ``run.lanes`` paths each.

    ``model``, ``graph``, ``law``, ``run`` and ``out`` are the bundles of
    :mod:`engine.kernels.bundles`.
    The ``lanes`` paths of a block are integrated side by side (structure of arrays, the lane
    index last), each with its own random stream. Each block accumulates its sums over its
    paths in :func:`engine.kernels.record.lane_sum`'s fixed order, so the totals (summed in
    block order by the caller) do not depend on the number of threads.

    Outputs (preallocated by the caller):
      acc_rel (n_blocks, R, N, n)   Σ over non-diverged paths of (x_ik − x_1k)²   (zeroed)
      acc_gain (n_blocks, R, N)     Σ over non-diverged paths of c_i               (zeroed)
      acc_gain_m2 (n_blocks, R, N)  Σ over the same paths of (c_i − c̄_i)², c̄_i the block's
                                    mean: centred within the block (two passes over its
                                    lanes at each record), so the caller merges blocks with
                                    Chan's update and the variance never suffers the
                                    cancellation of Σc² − (Σc)²/n                  (zeroed)
      acc_trace (n_blocks, R, 3, 1 + n)  per block and record the sum, mean and centred sum
                                    of squares (as acc_gain_m2) over its counted paths of
                                    the traces' first 1 + n values, computed while they are
                                    in registers (zeroed)
      traces (n_blocks, R, 1 + n + n_band, lanes)  per path |ϑ|², Σ_i (x_ik − x_1k)², c_b,
                                    the lanes innermost: a record's values of a block are
                                    written as contiguous runs (a path-major layout wrote
                                    one scattered value per lane)
      diverged_step (n_blocks·lanes,)  −1 ok, −2 unused slot, −3 cancelled before the block
                                    finished, else the first step k whose state broke the
                                    bound (exact)
      max_input (n_blocks·lanes,)   per path the largest |u_i| over agents and records
      sample_* (S, R, ...)          full records of global paths < n_sample (NaN-filled)

    ``cancel`` (1,) uint8 is read every step: once another thread sets it non-zero, the block
    in progress and the rest are marked −3 and the call returns (a bounded wait for any size).

    ``substeps`` (≥ 1): every step draws ``substeps`` normals z_1 … z_s per noise channel from
    the path's stream and uses ΔW = √(dt/s) (z_1 + … + z_s), so a run at dt with s = 2 sees
    exactly the pairwise sums of the increments of the run at dt/2 with s = 1 (the time-step
    check of ``engine._checks``). With s = 1, ΔW = √dt z, the increments of
    ``brownian_normals``.
    """
    n_agents, n = run.x0.shape
    m = model.B.shape[1]
    lanes = run.lanes
    n_noise = 1 if run.noise == NOISE_COMMON else n_agents
    sqrt_dt = np.sqrt(run.dt / run.substeps)
    n2m1 = n == 2 and m == 1
    # m = 1 and KFB ≤ 0 (the SARE gains): the implicit matrix I + h|KFB| L diag(gain) is a
    # nonsingular M-matrix, so elimination needs no pivoting and runs across the lanes.
    m_matrix = run.scheme == SCHEME_IMPLICIT and m == 1 and model.KFB[0, 0] <= 0.0
    scheme, dt, C, C2 = run.scheme, run.dt, model.C, model.C2
    implicit = scheme == SCHEME_IMPLICIT
    stopped = False
    for local_block in range(n_blocks):
        block = first_block + local_block
        if stopped or cancel[0] != 0:
            stopped = True
            for lane in range(lanes):
                out.diverged_step[local_block * lanes + lane] = -3
            continue
        x = np.empty((n_agents, n, lanes))
        c = np.empty((n_agents, lanes))
        dr, nz, ex, im, ta = new_work(n_agents, n, m, lanes, n_noise, scheme, m_matrix)
        exclude_diverged(ta.weight, np.full(lanes, -1, dtype=np.int64), block, run.n_paths_total)
        # A lane that diverges is excluded from the block sums by integrating the block once
        # more with its weight set to 0 (paths are deterministic): no per-path buffers.
        # The first pass tests for divergence only before each record (every state that
        # enters a statistic or a sample is tested); the second pass, run only when a lane
        # diverged, tests every step, so ``diverged_step`` is the exact step. A state can
        # cross the bound between two records and come back below it (a factor 1 + C·ΔW near
        # 0): the second pass then finds a lane the first did not, and a third pass, with
        # the same every-step test, leaves that lane out of the sums as well.
        for attempt in range(3):
            check_every = run.record_every if attempt == 0 else 1
            clear_block(out, local_block, block, lanes, run.n_sample, attempt > 0)
            done = np.full(lanes, -1, dtype=np.int64)  # −1 running, else step of divergence
            start_paths(x, c, nz, run, block)
            have_spare = False
            rec = 0
            for lane in range(lanes):
                out.max_input[local_block * lanes + lane] = 0.0
            for k in range(run.n_steps + 1):
                if cancel[0] != 0:
                    stopped = True
                    break
                growth = np.exp(law.gamma * k * run.dt) if law.gamma != 0.0 else 1.0
                if n2m1:
                    drift_n2m1(x, c, growth, model, graph, law, dr)
                else:
                    drift(x, c, growth, model, graph, law, dr)
                if k % run.record_every == 0:
                    record_block(out, run, x, c, dr, ta, done, local_block, block, rec)
                    rec += 1
                if k == run.n_steps:
                    break
                have_spare = draw_increments(nz, run.substeps, sqrt_dt, have_spare)
                if implicit and m_matrix:
                    implicit_step_m_matrix(x, c, nz.dw, model, graph, dt, dr, im)
                elif implicit:
                    implicit_step_dense(x, c, nz.dw, model, graph, dt, dr, im)
                else:
                    explicit_step(x, c, nz.dw, C, C2, dt, scheme, dr, ex)
                if (k + 1) % check_every != 0 and k + 1 != run.n_steps:
                    continue
                mark_diverged(x, c, ta.norm2, done, k + 1)
                if running_lanes(done, block, lanes, run.n_paths_total) == 0:
                    break  # every path of the block diverged: nothing left to integrate
                park_diverged(x, c, done)
            if stopped:
                break
            if not exclude_diverged(ta.weight, done, block, run.n_paths_total) or attempt == 2:
                break
        finish_block(out, done, local_block, block, run, stopped)
    return None
