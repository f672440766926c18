"""Recording: a block's sums over its lanes, in a fixed order, and its per-record outputs."""

from __future__ import annotations

import numpy as np
from numba import njit

from .codes import FASTMATH


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def lane_sum(values):
    """Σ values in a fixed order that vectorises: four interleaved partial sums (index mod 4),
    then (s0 + s1) + (s2 + s3). A block's sums over its lanes use it, so they depend only on
    the block's paths (not on threads or batches); an ordered sum is a chain of dependent adds."""
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    s3 = 0.0
    size = values.shape[0]
    head = size - size % 4
    for k in range(0, head, 4):
        s0 += values[k]
        s1 += values[k + 1]
        s2 += values[k + 2]
        s3 += values[k + 3]
    for k in range(head, size):
        s0 += values[k]
    return (s0 + s1) + (s2 + s3)


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def weighted_m2(values, weight, mean, tmp):
    """Σ weight·(values − mean)² over the lanes, in :func:`lane_sum`'s order."""
    for lane in range(values.shape[0]):
        dev = values[lane] - mean
        tmp[lane] = weight[lane] * (dev * dev)
    return lane_sum(tmp)


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def block_moments(values, weight, count, tmp, out, block, rec, column):
    """``out[block, rec, :, column]`` = the sum, mean and centred sum of squares of ``values``
    (lanes) over the lanes of ``weight`` 1 (``count`` of them), each in :func:`lane_sum`'s
    order (a mean of NaN and no spread when no lane counts)."""
    lanes = values.shape[0]
    for lane in range(lanes):
        tmp[lane] = weight[lane] * values[lane]
    total = lane_sum(tmp)
    out[block, rec, 0, column] = total
    if count > 0.0:
        mean = total / count
        out[block, rec, 1, column] = mean
        out[block, rec, 2, column] = weighted_m2(values, weight, mean, tmp)
    else:
        out[block, rec, 1, column] = np.nan
        out[block, rec, 2, column] = 0.0




@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def clear_block(out, local_block, block, lanes, n_sample, clear_samples):
    """Zero the block's sums (and NaN-fill its sampled paths when ``clear_samples``)."""
    acc_rel, acc_gain, acc_gain_m2, acc_trace = (out.acc_rel, out.acc_gain, out.acc_gain_m2,
                                                 out.acc_trace)
    n_records, n_agents, n = acc_rel.shape[1], acc_rel.shape[2], acc_rel.shape[3]
    for r_ in range(n_records):
        for j in range(1 + n):
            for s_ in range(3):
                acc_trace[local_block, r_, s_, j] = 0.0
        for i in range(n_agents):
            acc_gain[local_block, r_, i] = 0.0
            acc_gain_m2[local_block, r_, i] = 0.0
            for a in range(n):
                acc_rel[local_block, r_, i, a] = 0.0
    if clear_samples:
        for lane in range(lanes):
            path = block * lanes + lane
            if path < n_sample:
                out.sample_x[path] = np.nan
                out.sample_gain[path] = np.nan
                out.sample_sigma_gain[path] = np.nan
                out.sample_input_norm[path] = np.nan


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def record_block(out, run, x, c, dr, ta, done, local_block, block, rec):
    """Record ``rec`` of a block: its sums over the counted lanes, the per-path traces, the
    largest inputs so far and the full state of its sampled paths.

    Lanes innermost (they vectorise); every per-path sum keeps its order (components, then
    agents), every block sum :func:`lane_sum`'s.
    """
    v, gain, sigma_gain, weight = dr.v, dr.gain, dr.sigma_gain, ta.weight
    rec_total, rec_mean, rec_comp, lane_tmp, agent_sum = (ta.rec_total, ta.rec_mean,
                                                          ta.rec_comp, ta.lane_tmp, ta.agent_sum)
    n_sample = run.n_sample
    acc_rel, acc_gain, acc_gain_m2, acc_trace = (out.acc_rel, out.acc_gain, out.acc_gain_m2,
                                                 out.acc_trace)
    traces, max_input = out.traces, out.max_input
    n_agents, n, lanes = x.shape
    m = v.shape[1]
    n_band = traces.shape[2] - 1 - n
    count = 0.0  # the block's counted lanes, summed in lane order
    for lane in range(lanes):
        count += weight[lane]
    for lane in range(lanes):
        rec_total[lane] = 0.0
    for a in range(n):
        for lane in range(lanes):
            rec_mean[lane] = 0.0
            rec_comp[lane] = 0.0
        for i in range(n_agents):
            for lane in range(lanes):
                rec_mean[lane] += x[i, a, lane]
        for lane in range(lanes):
            rec_mean[lane] /= n_agents
        for i in range(n_agents):
            for lane in range(lanes):
                dev = x[i, a, lane] - rec_mean[lane]
                rec_total[lane] += dev * dev
                e = x[i, a, lane] - x[0, a, lane]
                rec_comp[lane] += e * e
        # block sums over the lanes (counted lanes only) in lane_sum's order
        for i in range(n_agents):
            for lane in range(lanes):
                e = x[i, a, lane] - x[0, a, lane]
                lane_tmp[lane] = weight[lane] * (e * e)
            acc_rel[local_block, rec, i, a] = lane_sum(lane_tmp)
        for lane in range(lanes):
            traces[local_block, rec, 1 + a, lane] = rec_comp[lane]
        block_moments(rec_comp, weight, count, lane_tmp, acc_trace, local_block, rec, 1 + a)
    for i in range(n_agents):
        for lane in range(lanes):
            lane_tmp[lane] = weight[lane] * c[i, lane]
        agent_sum[i] = lane_sum(lane_tmp)
        acc_gain[local_block, rec, i] = agent_sum[i]
    for lane in range(lanes):
        traces[local_block, rec, 0, lane] = rec_total[lane]
    block_moments(rec_total, weight, count, lane_tmp, acc_trace, local_block, rec, 0)
    for b in range(n_band):
        for lane in range(lanes):
            traces[local_block, rec, 1 + n + b, lane] = c[b, lane]
    # the largest |u_i|² so far, agents outermost so that the lanes vectorise
    first_row = local_block * lanes
    for i in range(n_agents):
        for lane in range(lanes):
            rec_mean[lane] = 0.0
        for r in range(m):
            for lane in range(lanes):
                ur = gain[i, lane] * v[i, r, lane]
                rec_mean[lane] += ur * ur
        for lane in range(lanes):
            if done[lane] < 0 and rec_mean[lane] > max_input[first_row + lane]:
                max_input[first_row + lane] = rec_mean[lane]
    for lane in range(lanes if block * lanes < n_sample else 0):
        path = block * lanes + lane
        if path < n_sample and done[lane] < 0:
            for i in range(n_agents):
                out.sample_gain[path, rec, i] = c[i, lane]
                out.sample_sigma_gain[path, rec, i] = sigma_gain[i, lane]
                un = 0.0
                for r in range(m):
                    ur = gain[i, lane] * v[i, r, lane]
                    un += ur * ur
                out.sample_input_norm[path, rec, i] = np.sqrt(un)
                for a in range(n):
                    out.sample_x[path, rec, i, a] = x[i, a, lane]
    # centred sum of squares of the gains over the block's counted lanes (the mean from the
    # block sums above), agents innermost as there
    if count > 0.0:
        for i in range(n_agents):
            acc_gain_m2[local_block, rec, i] = weighted_m2(c[i], weight, agent_sum[i] / count,
                                                           lane_tmp)
