"""Numba kernels of the engine: plain arrays in, plain arrays out, no validation.

Nothing here checks its input; :mod:`engine.simulate` validates and prepares every array.
Conventions (all float64 unless stated):

* ``x`` (N, n) agent states, ``c`` (N,) adaptive gains.
* The graph is given in CSR form of the weight matrix W (``indptr``, ``indices``, ``weights``)
  with row sums ``degree``; ξ_i = degree_i x_i − Σ_j W_ij x_j. The implicit scheme also takes
  the dense Laplacian ``laplacian_dense`` (N, N).
* Random numbers: every path p owns a xoshiro256+ stream seeded from (key, p) by SplitMix64,
  and Box–Muller normals using both outputs. Path p therefore draws the same increments
  whatever the thread count, the batching or the total number of paths.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# Kernel codes (kept in sync with engine.protocols / engine.schemes registries).
PROTOCOL_UNIFIED = 0
PROTOCOL_REMARK = 1
PROTOCOL_UNDIRECTED = 2
PROTOCOL_NONE = 3

SCHEME_EULER = 0
SCHEME_MILSTEIN = 1
SCHEME_TAMED = 2
SCHEME_IMPLICIT = 3

NOISE_COMMON = 0
NOISE_INDEPENDENT = 1

#: A path whose |x| or c exceeds this (or turns non-finite) is declared diverged.
DIVERGENCE_BOUND = 1e50

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)


@njit(cache=True, nogil=True, inline="always")
def _splitmix64(z):
    z = z + _GOLDEN
    r = z
    r = (r ^ (r >> np.uint64(30))) * _MIX1
    r = (r ^ (r >> np.uint64(27))) * _MIX2
    r = r ^ (r >> np.uint64(31))
    return z, r


@njit(cache=True, nogil=True)
def seed_path_state(key0, key1, path, state):
    """Fill ``state`` (4 uint64) with the xoshiro256+ state of global path ``path``."""
    z = np.uint64(key0) ^ (np.uint64(path) * _GOLDEN)
    z, a = _splitmix64(z)
    z = z ^ np.uint64(key1)
    z, b = _splitmix64(z)
    z, c = _splitmix64(z)
    z, d = _splitmix64(z)
    state[0] = a
    state[1] = b
    state[2] = c
    state[3] = d | np.uint64(1)


@njit(cache=True, nogil=True, inline="always")
def _rotl(x, k):
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@njit(cache=True, nogil=True, inline="always")
def _next_uniform(state):
    """xoshiro256+ step; returns a double in [0, 1)."""
    s0 = state[0]
    s1 = state[1]
    s2 = state[2]
    s3 = state[3]
    result = s0 + s3
    t = s1 << np.uint64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = _rotl(s3, 45)
    state[0] = s0
    state[1] = s1
    state[2] = s2
    state[3] = s3
    return float(result >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True, nogil=True, inline="always")
def _next_normal(state, spare):
    """Standard normal by Box–Muller; ``spare`` (2,) holds [has_spare, value]."""
    if spare[0] != 0.0:
        spare[0] = 0.0
        return spare[1]
    u1 = 1.0 - _next_uniform(state)  # (0, 1]
    u2 = _next_uniform(state)
    radius = np.sqrt(-2.0 * np.log(u1))
    angle = 2.0 * np.pi * u2
    spare[0] = 1.0
    spare[1] = radius * np.sin(angle)
    return radius * np.cos(angle)


@njit(cache=True, nogil=True)
def brownian_normals(key0, key1, paths, n_steps, n_noise):
    """Standard normals (P, n_steps, n_noise) exactly as the simulation kernel draws them."""
    out = np.empty((paths.shape[0], n_steps, n_noise))
    state = np.empty(4, dtype=np.uint64)
    spare = np.zeros(2)
    for p in range(paths.shape[0]):
        seed_path_state(key0, key1, paths[p], state)
        spare[0] = 0.0
        for k in range(n_steps):
            for j in range(n_noise):
                out[p, k, j] = _next_normal(state, spare)
    return out


@njit(cache=True, nogil=True)
def _solve_dense(M, b, size):
    """Solve M[:size,:size] y = b[:size] in place (partial pivoting); result in b."""
    for col in range(size):
        pivot = col
        best = abs(M[col, col])
        for row in range(col + 1, size):
            v = abs(M[row, col])
            if v > best:
                best = v
                pivot = row
        if pivot != col:
            for k in range(col, size):
                tmp = M[col, k]
                M[col, k] = M[pivot, k]
                M[pivot, k] = tmp
            tmp = b[col]
            b[col] = b[pivot]
            b[pivot] = tmp
        inv = 1.0 / M[col, col]
        for row in range(col + 1, size):
            factor = M[row, col] * inv
            if factor != 0.0:
                for k in range(col + 1, size):
                    M[row, k] -= factor * M[col, k]
                b[row] -= factor * b[col]
    for row in range(size - 1, -1, -1):
        acc = b[row]
        for k in range(row + 1, size):
            acc -= M[row, k] * b[k]
        b[row] = acc / M[row, row]


@njit(cache=True, nogil=True, inline="always")
def _drift(x, c, t, A, B, K, P, Gamma, indptr, indices, weights, degree,
           protocol, gamma, mu, k1, k2, xi, v, f, cdot, sigma_gain, gain):
    """Closed-loop drift of one path at time t.

    Writes ξ (N, n), v = Kξ_i (N, m), f = A x_i + B c_i Σ_i v_i (N, n), ċ (N,), Σ_i (N,) and
    the scalar gains c_i Σ_i (N,). Returns Σ_i ‖f_i‖² + Σ_i ċ_i² (used by the tamed scheme).
    """
    n_agents, n = x.shape
    m = B.shape[1]
    growth = np.exp(gamma * t) if gamma != 0.0 else 1.0
    norm2 = 0.0
    for i in range(n_agents):
        for a in range(n):
            xi[i, a] = degree[i] * x[i, a]
        for nz in range(indptr[i], indptr[i + 1]):
            j = indices[nz]
            w = weights[nz]
            for a in range(n):
                xi[i, a] -= w * x[j, a]
    for i in range(n_agents):
        sigma = 0.0
        quad = 0.0
        for a in range(n):
            pa = 0.0
            ga = 0.0
            for b in range(n):
                pa += P[a, b] * xi[i, b]
                ga += Gamma[a, b] * xi[i, b]
            sigma += xi[i, a] * pa
            quad += xi[i, a] * ga
        if protocol == PROTOCOL_UNIFIED:
            base = k2 + sigma / c[i]
            sg = k1 * base if mu == 1.0 else k1 * base ** mu
        elif protocol == PROTOCOL_REMARK:
            base = k2 + sigma
            sg = k1 * base if mu == 1.0 else k1 * base ** mu
        elif protocol == PROTOCOL_UNDIRECTED:
            sg = 1.0
        else:
            sg = 0.0
        sigma_gain[i] = sg
        g = c[i] * sg
        gain[i] = g
        for r in range(m):
            acc = 0.0
            for b in range(n):
                acc += K[r, b] * xi[i, b]
            v[i, r] = acc
        for a in range(n):
            acc = 0.0
            for b in range(n):
                acc += A[a, b] * x[i, b]
            for r in range(m):
                acc += B[a, r] * g * v[i, r]
            f[i, a] = acc
            norm2 += acc * acc
        if protocol == PROTOCOL_NONE:
            cdot[i] = 0.0
        else:
            cdot[i] = growth * quad
            norm2 += cdot[i] * cdot[i]
    return norm2


@njit(cache=True, nogil=True)
def _record(x, c, rec, rel_buf, c_buf, traces, trace_row, n_band):
    """Write the recorded statistics of one path at record index ``rec``."""
    n_agents, n = x.shape
    total = 0.0
    for a in range(n):
        mean = 0.0
        for i in range(n_agents):
            mean += x[i, a]
        mean /= n_agents
        comp = 0.0
        for i in range(n_agents):
            d = x[i, a] - mean
            total += d * d
            e = x[i, a] - x[0, a]
            e2 = e * e
            rel_buf[rec, i, a] = e2
            comp += e2
        traces[trace_row, rec, 1 + a] = comp
    traces[trace_row, rec, 0] = total
    for i in range(n_agents):
        c_buf[rec, i] = c[i]
    for b in range(n_band):
        traces[trace_row, rec, 1 + n + b] = c[b]


@njit(cache=True, nogil=True, parallel=True)
def simulate_batch(
    A, B, C, C2, K, P, Gamma,
    indptr, indices, weights, degree, laplacian_dense,
    F, FB, KF, KFB,
    protocol, scheme, noise,
    gamma, mu, k1, k2,
    c0, x0, dt, n_steps, record_every,
    key0, key1,
    first_block, n_blocks, block_size, n_paths_total, n_sample,
    acc_rel, acc_gain, traces, diverged_step,
    sample_x, sample_gain, sample_sigma_gain, sample_input_norm,
):
    """Integrate the blocks [first_block, first_block + n_blocks) of paths.

    Block b holds global paths [b·block_size, (b+1)·block_size) ∩ [0, n_paths_total). Each block
    accumulates its own sums sequentially, so the totals (summed in block order by the caller)
    do not depend on the number of threads.

    Outputs (preallocated by the caller):
      acc_rel (n_blocks, R, N, n)   Σ over non-diverged paths of (x_ik − x_1k)²
      acc_gain (n_blocks, R, N)     Σ over non-diverged paths of c_i
      traces (n_blocks·block_size, R, 1 + n + n_band)   per-path |ϑ|², Σ_i (x_ik − x_1k)², c_b
      diverged_step (n_blocks·block_size,)  −1, or the step at which the path diverged
      sample_* (S, R, ...)          full records of global paths < n_sample
    """
    n_agents, n = x0.shape
    m = B.shape[1]
    n_records = acc_rel.shape[1]
    n_band = traces.shape[2] - 1 - n
    n_noise = 1 if noise == NOISE_COMMON else n_agents
    sqrt_dt = np.sqrt(dt)
    nm = n_agents * m
    for local_block in prange(n_blocks):
        block = first_block + local_block
        x = np.empty((n_agents, n))
        c = np.empty(n_agents)
        xi = np.empty((n_agents, n))
        v = np.empty((n_agents, m))
        f = np.empty((n_agents, n))
        cdot = np.empty(n_agents)
        sigma_gain = np.empty(n_agents)
        gain = np.empty(n_agents)
        dw = np.empty(n_noise)
        cx = np.empty(n)
        rhs = np.empty((n_agents, n))
        y = np.empty((n_agents, m))
        M = np.empty((nm, nm)) if scheme == SCHEME_IMPLICIT else np.empty((1, 1))
        vb = np.empty(nm) if scheme == SCHEME_IMPLICIT else np.empty(1)
        rel_buf = np.empty((n_records, n_agents, n))
        c_buf = np.empty((n_records, n_agents))
        state = np.empty(4, dtype=np.uint64)
        spare = np.zeros(2)
        for slot in range(block_size):
            path = block * block_size + slot
            row = local_block * block_size + slot
            if path >= n_paths_total:
                diverged_step[row] = -2  # unused slot
                continue
            seed_path_state(key0, key1, path, state)
            spare[0] = 0.0
            for i in range(n_agents):
                c[i] = c0[i]
                for a in range(n):
                    x[i, a] = x0[i, a]
            diverged = -1
            rec = 0
            for k in range(n_steps + 1):
                t = k * dt
                norm2 = _drift(x, c, t, A, B, K, P, Gamma, indptr, indices, weights, degree,
                               protocol, gamma, mu, k1, k2, xi, v, f, cdot, sigma_gain, gain)
                if k % record_every == 0:
                    _record(x, c, rec, rel_buf, c_buf, traces, row, n_band)
                    if path < n_sample:
                        for i in range(n_agents):
                            sample_gain[path, rec, i] = c[i]
                            sample_sigma_gain[path, rec, i] = sigma_gain[i]
                            un = 0.0
                            for r in range(m):
                                ur = gain[i] * v[i, r]
                                un += ur * ur
                            sample_input_norm[path, rec, i] = np.sqrt(un)
                            for a in range(n):
                                sample_x[path, rec, i, a] = x[i, a]
                    rec += 1
                if k == n_steps:
                    break
                for j in range(n_noise):
                    dw[j] = sqrt_dt * _next_normal(state, spare)
                # ---- one step of the chosen scheme ----
                biggest = 0.0
                if scheme == SCHEME_IMPLICIT:
                    for i in range(n_agents):
                        d = dw[0] if n_noise == 1 else dw[i]
                        for a in range(n):
                            acc = 0.0
                            for b in range(n):
                                acc += C[a, b] * x[i, b]
                            rhs[i, a] = x[i, a] + acc * d
                        for r in range(m):
                            acc = 0.0
                            for b in range(n):
                                acc += KF[r, b] * rhs[i, b]
                            y[i, r] = acc
                    # (I − h (L diag(gain)) ⊗ KFB) v = (L ⊗ I) y
                    for i in range(n_agents):
                        for r in range(m):
                            acc = 0.0
                            for j in range(n_agents):
                                acc += laplacian_dense[i, j] * y[j, r]
                            vb[i * m + r] = acc
                            for j in range(n_agents):
                                lg = dt * laplacian_dense[i, j] * gain[j]
                                for s in range(m):
                                    M[i * m + r, j * m + s] = -lg * KFB[r, s]
                            M[i * m + r, i * m + r] += 1.0
                    _solve_dense(M, vb, nm)
                    for i in range(n_agents):
                        for a in range(n):
                            acc = 0.0
                            for b in range(n):
                                acc += F[a, b] * rhs[i, b]
                            for r in range(m):
                                acc += dt * gain[i] * FB[a, r] * vb[i * m + r]
                            x[i, a] = acc
                            if not abs(acc) <= biggest:
                                biggest = abs(acc) if acc == acc else np.inf
                        c[i] += dt * cdot[i]
                        if not abs(c[i]) <= biggest:
                            biggest = abs(c[i]) if c[i] == c[i] else np.inf
                else:
                    scale = 1.0
                    if scheme == SCHEME_TAMED:
                        scale = 1.0 / (1.0 + dt * np.sqrt(norm2))
                    for i in range(n_agents):
                        d = dw[0] if n_noise == 1 else dw[i]
                        for a in range(n):
                            acc = 0.0
                            for b in range(n):
                                acc += C[a, b] * x[i, b]
                            cx[a] = acc
                        if scheme == SCHEME_MILSTEIN:
                            corr = 0.5 * (d * d - dt)
                            for a in range(n):
                                acc = 0.0
                                for b in range(n):
                                    acc += C2[a, b] * x[i, b]
                                x[i, a] += dt * f[i, a] + cx[a] * d + corr * acc
                        else:
                            for a in range(n):
                                x[i, a] += dt * scale * f[i, a] + cx[a] * d
                        for a in range(n):
                            val = abs(x[i, a])
                            if not val <= biggest:
                                biggest = val if x[i, a] == x[i, a] else np.inf
                        c[i] += dt * scale * cdot[i]
                        if not abs(c[i]) <= biggest:
                            biggest = abs(c[i]) if c[i] == c[i] else np.inf
                if not biggest < DIVERGENCE_BOUND:
                    diverged = k + 1
                    break
            diverged_step[row] = diverged
            if diverged < 0:
                for r_ in range(n_records):
                    for i in range(n_agents):
                        acc_gain[local_block, r_, i] += c_buf[r_, i]
                        for a in range(n):
                            acc_rel[local_block, r_, i, a] += rel_buf[r_, i, a]
    return None
