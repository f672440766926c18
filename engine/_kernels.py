"""Numba kernels of the engine: plain arrays in, plain arrays out, no validation.

Nothing here checks its input; :mod:`engine.simulate` validates and prepares every array.
Conventions (all float64 unless stated):

* ``x`` (N, n) agent states, ``c`` (N,) adaptive gains.
* The graph is given in CSR form of the weight matrix W (``indptr``, ``indices``, ``weights``)
  with row sums ``degree``; ξ_i = degree_i x_i − Σ_j W_ij x_j. The implicit scheme also takes
  the dense Laplacian ``laplacian_dense`` (N, N) and ``lu_pattern``, the entries its
  elimination can make nonzero.
* Random numbers: every path p owns a xoshiro256+ stream seeded from (key, p) by SplitMix64,
  and Box–Muller normals using both outputs, with ln and cos/sin evaluated by series (below)
  so that the lane loops vectorise. Path p therefore draws the same increments
  whatever the thread count, the batching or the total number of paths.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numba.extending import intrinsic

# Kernel codes (kept in sync with engine.protocols / engine.schemes registries).
PROTOCOL_UNIFIED = 0
PROTOCOL_REMARK = 1
PROTOCOL_UNDIRECTED = 2
PROTOCOL_NONE = 3

SCHEME_EULER = 0
SCHEME_MILSTEIN = 1
SCHEME_TAMED = 2  # per agent: h f_i/√(1 + h²‖f_i‖²), h ċ_i/√(1 + h²ċ_i²) (engine.schemes)
SCHEME_IMPLICIT = 3

NOISE_COMMON = 0
NOISE_INDEPENDENT = 1

#: LLVM fast-math flags that keep NaN/inf semantics (divergence detection relies on them):
#: fused multiply-add contraction, no signed zeros, reciprocal approximation.
_FASTMATH = {"contract", "nsz", "arcp"}

#: A path whose joint norm sqrt(Σ|x_i|² + Σc_i²) exceeds this (or turns non-finite) is declared
#: diverged.
DIVERGENCE_BOUND = 1e50

# ---------------------------------------------------------------- normals without libm
# Box–Muller needs ln u and (cos, sin) 2πu. libm's functions are scalar calls that keep LLVM
# from vectorising the lane loop; these are plain arithmetic (measured: the Euler kernel
# 19.3-20.9 -> 26.6-28.2 million path-steps/s on the paper's example). Accuracy, tested against
# NumPy in tests/engine/test_normals.py: ln within 1.5 ulp, cos/sin within 7e-16.


@intrinsic
def _float_bits(typingctx, value):
    """The IEEE-754 bits of a float64, as a uint64 (a bit cast)."""
    if value != types.float64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.uint64))

    return types.uint64(types.float64), codegen


@intrinsic
def _bits_float(typingctx, bits):
    """The float64 whose IEEE-754 bits are ``bits`` (a uint64; a bit cast)."""
    if bits != types.uint64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.float64))

    return types.float64(types.uint64), codegen


_MANTISSA_BITS = np.uint64((1 << 52) - 1)
_ONE_BITS = np.uint64(1023 << 52)
_SQRT2 = math.sqrt(2.0)
_LN2_HI = 6.93147180369123816490e-01  # ln 2 split so that e·_LN2_HI is exact (fdlibm)
_LN2_LO = 1.90821492927058770002e-10
_HALF_PI = math.pi / 2
# atanh series ln m = 2s (1 + s²/3 + s⁴/5 + …), s = (m−1)/(m+1), |s| ≤ 0.172: 11 terms
_L1, _L2, _L3, _L4, _L5, _L6, _L7, _L8, _L9, _L10, _L11 = (1.0 / (2 * k + 1)
                                                         for k in range(1, 12))
# Taylor series of sin and cos on [−π/4, π/4], 8 terms each (remainders below 1e-17)
_S1, _S2, _S3, _S4, _S5, _S6, _S7, _S8 = ((-1) ** k / math.factorial(2 * k + 1)
                                          for k in range(1, 9))
_C1, _C2, _C3, _C4, _C5, _C6, _C7, _C8 = ((-1) ** k / math.factorial(2 * k)
                                          for k in range(1, 9))


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _log_unit(u):
    """ln u for u in [2⁻¹⁰²², 1]: u = m·2^e with m in [√½, √2), ln u = e ln 2 + 2 atanh s."""
    bits = _float_bits(u)
    e = np.int64(bits >> np.uint64(52)) - 1023
    m = _bits_float((bits & _MANTISSA_BITS) | _ONE_BITS)  # in [1, 2)
    big = m > _SQRT2
    m = m * 0.5 if big else m
    e = e + 1 if big else e
    s = (m - 1.0) / (m + 1.0)
    z = s * s
    p = ((((((((((_L11 * z + _L10) * z + _L9) * z + _L8) * z + _L7) * z + _L6) * z + _L5) * z
              + _L4) * z + _L3) * z + _L2) * z + _L1)
    ef = float(e)
    return ef * _LN2_HI + ((2.0 * s + 2.0 * s * (z * p)) + ef * _LN2_LO)


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _cos_sin_turn(u):
    """(cos 2πu, sin 2πu) for u in [0, 1): the nearest quarter turn q and x = 2πu − qπ/2 in
    [−π/4, π/4], where the series converge fast."""
    t = 4.0 * u
    q = np.int64(t + 0.5)
    x = (t - float(q)) * _HALF_PI
    z = x * x
    sin_x = x + x * (z * (((((((_S8 * z + _S7) * z + _S6) * z + _S5) * z + _S4) * z + _S3) * z
                           + _S2) * z + _S1))
    cos_x = 1.0 + z * (((((((_C8 * z + _C7) * z + _C6) * z + _C5) * z + _C4) * z + _C3) * z
                        + _C2) * z + _C1)
    odd = (q & 1) == 1
    c = -sin_x if odd else cos_x
    s = cos_x if odd else sin_x
    if (q & 2) == 2:
        c = -c
        s = -s
    return c, s


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _splitmix64(z):
    z = z + _GOLDEN
    r = z
    r = (r ^ (r >> np.uint64(30))) * _MIX1
    r = (r ^ (r >> np.uint64(27))) * _MIX2
    r = r ^ (r >> np.uint64(31))
    return z, r


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH)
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


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _rotl(x, k):
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _xoshiro_step(s0, s1, s2, s3):
    """One xoshiro256+ step: (double in [0, 1), new state words)."""
    result = s0 + s3
    t = s1 << np.uint64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = _rotl(s3, 45)
    return float(result >> np.uint64(11)) * (1.0 / 9007199254740992.0), s0, s1, s2, s3


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _next_uniform(state):
    """xoshiro256+ step on a state array (4 uint64); returns a double in [0, 1)."""
    u, state[0], state[1], state[2], state[3] = _xoshiro_step(state[0], state[1], state[2],
                                                              state[3])
    return u


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _next_normal(state, spare):
    """Standard normal by Box–Muller; ``spare`` (2,) holds [has_spare, value]."""
    if spare[0] != 0.0:
        spare[0] = 0.0
        return spare[1]
    u1 = 1.0 - _next_uniform(state)  # (0, 1]
    u2 = _next_uniform(state)
    radius = np.sqrt(-2.0 * _log_unit(u1))
    cos_a, sin_a = _cos_sin_turn(u2)
    spare[0] = 1.0
    spare[1] = radius * sin_a
    return radius * cos_a


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH)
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


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH)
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


#: Paths integrated side by side in one block (the SIMD lanes of the structure-of-arrays
#: layout) are a run-time argument, ``lanes``: block b holds global paths
#: [b·lanes, (b+1)·lanes). It must stay a run-time value: with a compile-time trip count LLVM
#: unrolls the lane loops fully before its loop vectoriser runs and then cannot prove the
#: arrays distinct, so the code stays scalar (measured: 16 constant lanes 11.2e6 path-steps/s,
#: 16 run-time lanes 14.6e6, 64 run-time lanes 22e6 on the paper's example). Multiples of 16
#: (4 AVX2 registers × the vectoriser's interleave of 4) leave no scalar remainder;
#: ``engine.simulate.block_lanes`` picks the width (multiples of 4, from a measured speed table).


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _lane_normals(s0, s1, s2, s3, cos_out, sin_out):
    """One Box–Muller pair per lane from the lanes' xoshiro256+ states (updated in place)."""
    lanes = s0.shape[0]
    for lane in range(lanes):
        r1, a0, a1, a2, a3 = _xoshiro_step(s0[lane], s1[lane], s2[lane], s3[lane])
        u2, s0[lane], s1[lane], s2[lane], s3[lane] = _xoshiro_step(a0, a1, a2, a3)
        u1 = 1.0 - r1
        radius = np.sqrt(-2.0 * _log_unit(u1))
        cos_a, sin_a = _cos_sin_turn(u2)
        cos_out[lane] = radius * cos_a
        sin_out[lane] = radius * sin_a


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _disagreement(x, indptr, indices, weights, degree, xi):
    """ξ_i = degree_i x_i − Σ_j W_ij x_j for the paths of a block (arrays (N, n, lanes))."""
    n_agents, n, lanes = x.shape
    for i in range(n_agents):
        for a in range(n):
            d = degree[i]
            for lane in range(lanes):
                xi[i, a, lane] = d * x[i, a, lane]
        for nz in range(indptr[i], indptr[i + 1]):
            j = indices[nz]
            w = weights[nz]
            for a in range(n):
                for lane in range(lanes):
                    xi[i, a, lane] -= w * x[j, a, lane]


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _drift(x, c, growth, A, B, K, P, Gamma, indptr, indices, weights, degree,
           protocol, mu, k1, k2, xi, v, f, cdot, sigma_gain, gain, sigma, quad):
    """Closed-loop drift of the paths of a block (arrays (N, ·, lanes)).

    Writes ξ, v = Kξ_i, f = A x_i + B c_iΣ_i v_i, ċ = growth·ξ_iᵀΓξ_i, Σ_i and c_iΣ_i.
    """
    n_agents, n, lanes = x.shape
    m = B.shape[1]
    _disagreement(x, indptr, indices, weights, degree, xi)
    for i in range(n_agents):
        for lane in range(lanes):
            sigma[lane] = 0.0
            quad[lane] = 0.0
        for a in range(n):
            for b in range(n):
                pab = P[a, b]
                gab = Gamma[a, b]
                for lane in range(lanes):
                    prod = xi[i, a, lane] * xi[i, b, lane]
                    sigma[lane] += pab * prod
                    quad[lane] += gab * prod
        if protocol == PROTOCOL_UNIFIED:
            if mu == 1.0:
                for lane in range(lanes):
                    sigma_gain[i, lane] = k1 * (k2 + sigma[lane] / c[i, lane])
            else:
                for lane in range(lanes):
                    sigma_gain[i, lane] = k1 * (k2 + sigma[lane] / c[i, lane]) ** mu
        elif protocol == PROTOCOL_REMARK:
            if mu == 1.0:
                for lane in range(lanes):
                    sigma_gain[i, lane] = k1 * (k2 + sigma[lane])
            else:
                for lane in range(lanes):
                    sigma_gain[i, lane] = k1 * (k2 + sigma[lane]) ** mu
        elif protocol == PROTOCOL_UNDIRECTED:
            for lane in range(lanes):
                sigma_gain[i, lane] = 1.0
        else:
            for lane in range(lanes):
                sigma_gain[i, lane] = 0.0
        if protocol == PROTOCOL_NONE:
            for lane in range(lanes):
                gain[i, lane] = 0.0
                cdot[i, lane] = 0.0
        else:
            for lane in range(lanes):
                gain[i, lane] = c[i, lane] * sigma_gain[i, lane]
                cdot[i, lane] = growth * quad[lane]
        for r in range(m):
            for lane in range(lanes):
                v[i, r, lane] = 0.0
            for b in range(n):
                krb = K[r, b]
                for lane in range(lanes):
                    v[i, r, lane] += krb * xi[i, b, lane]
        for a in range(n):
            for lane in range(lanes):
                f[i, a, lane] = 0.0
            for b in range(n):
                aab = A[a, b]
                for lane in range(lanes):
                    f[i, a, lane] += aab * x[i, b, lane]
            for r in range(m):
                bar = B[a, r]
                for lane in range(lanes):
                    f[i, a, lane] += bar * gain[i, lane] * v[i, r, lane]


# ---------------------------------------------------------------- n = 2, m = 1 (the paper's case)
# With run-time n and m every term of the drift is a lane loop of its own that stores its
# partial result; for n = 2, m = 1 one lane loop per agent keeps the terms in registers (the
# same sums in the same order as the general loops, so the results agree to rounding).


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _drift_n2m1(x, c, growth, A, B, K, P, Gamma, indptr, indices, weights, degree,
                protocol, mu, k1, k2, xi, v, f, cdot, sigma_gain, gain, sigma, quad):
    """:func:`_drift` for n = 2 states and m = 1 input: the same outputs."""
    n_agents, _, lanes = x.shape
    p00, p01, p10, p11 = P[0, 0], P[0, 1], P[1, 0], P[1, 1]
    g00, g01, g10, g11 = Gamma[0, 0], Gamma[0, 1], Gamma[1, 0], Gamma[1, 1]
    a00, a01, a10, a11 = A[0, 0], A[0, 1], A[1, 0], A[1, 1]
    b0, b1 = B[0, 0], B[1, 0]
    q0, q1 = K[0, 0], K[0, 1]
    _disagreement(x, indptr, indices, weights, degree, xi)
    for i in range(n_agents):
        for lane in range(lanes):
            e0 = xi[i, 0, lane]
            e1 = xi[i, 1, lane]
            e00 = e0 * e0
            e01 = e0 * e1
            e10 = e1 * e0
            e11 = e1 * e1
            sigma[lane] = p00 * e00 + p01 * e01 + p10 * e10 + p11 * e11
            quad[lane] = g00 * e00 + g01 * e01 + g10 * e10 + g11 * e11
            v[i, 0, lane] = q0 * e0 + q1 * e1
        # the same loops as _drift's: an inlined helper shared by both ran 25-50 % slower
        if protocol == PROTOCOL_UNIFIED:
            if mu == 1.0:
                for lane in range(lanes):
                    sigma_gain[i, lane] = k1 * (k2 + sigma[lane] / c[i, lane])
            else:
                for lane in range(lanes):
                    sigma_gain[i, lane] = k1 * (k2 + sigma[lane] / c[i, lane]) ** mu
        elif protocol == PROTOCOL_REMARK:
            if mu == 1.0:
                for lane in range(lanes):
                    sigma_gain[i, lane] = k1 * (k2 + sigma[lane])
            else:
                for lane in range(lanes):
                    sigma_gain[i, lane] = k1 * (k2 + sigma[lane]) ** mu
        elif protocol == PROTOCOL_UNDIRECTED:
            for lane in range(lanes):
                sigma_gain[i, lane] = 1.0
        else:
            for lane in range(lanes):
                sigma_gain[i, lane] = 0.0
        if protocol == PROTOCOL_NONE:
            for lane in range(lanes):
                gain[i, lane] = 0.0
                cdot[i, lane] = 0.0
        else:
            for lane in range(lanes):
                gain[i, lane] = c[i, lane] * sigma_gain[i, lane]
                cdot[i, lane] = growth * quad[lane]
        for lane in range(lanes):
            x0 = x[i, 0, lane]
            x1 = x[i, 1, lane]
            u = gain[i, lane] * v[i, 0, lane]
            f0 = a00 * x0 + a01 * x1 + b0 * u
            f1 = a10 * x0 + a11 * x1 + b1 * u
            f[i, 0, lane] = f0
            f[i, 1, lane] = f1


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _explicit_step_n2(x, c, f, cdot, dw, C, C2, dt, scheme):
    """One Euler, Milstein or tamed step for n = 2, in place: x_i += h_i f_i + C x_i ΔW
    (+ ½(ΔW² − h) C² x_i for Milstein), c_i += k_i ċ_i, with h_i = k_i = h except for the
    tamed scheme, h_i = h/√(1 + h²‖f_i‖²) and k_i = h/√(1 + h²ċ_i²) (:data:`SCHEME_TAMED`)."""
    n_agents, _, lanes = x.shape
    common = dw.shape[0] == 1
    c00, c01, c10, c11 = C[0, 0], C[0, 1], C[1, 0], C[1, 1]
    d00, d01, d10, d11 = C2[0, 0], C2[0, 1], C2[1, 0], C2[1, 1]
    for i in range(n_agents):
        j = 0 if common else i
        if scheme == SCHEME_MILSTEIN:
            for lane in range(lanes):
                x0 = x[i, 0, lane]
                x1 = x[i, 1, lane]
                d = dw[j, lane]
                half = 0.5 * (d * d - dt)
                x[i, 0, lane] = x0 + (dt * f[i, 0, lane] + (c00 * x0 + c01 * x1) * d
                                      + half * (d00 * x0 + d01 * x1))
                x[i, 1, lane] = x1 + (dt * f[i, 1, lane] + (c10 * x0 + c11 * x1) * d
                                      + half * (d10 * x0 + d11 * x1))
                c[i, lane] += dt * cdot[i, lane]
        elif scheme == SCHEME_TAMED:
            for lane in range(lanes):
                x0 = x[i, 0, lane]
                x1 = x[i, 1, lane]
                d = dw[j, lane]
                f0 = f[i, 0, lane]
                f1 = f[i, 1, lane]
                cd = cdot[i, lane]
                h = dt / np.sqrt(1.0 + (dt * dt) * (f0 * f0 + f1 * f1))
                x[i, 0, lane] = x0 + (h * f0 + (c00 * x0 + c01 * x1) * d)
                x[i, 1, lane] = x1 + (h * f1 + (c10 * x0 + c11 * x1) * d)
                c[i, lane] += dt / np.sqrt(1.0 + (dt * cd) * (dt * cd)) * cd
        else:
            for lane in range(lanes):
                x0 = x[i, 0, lane]
                x1 = x[i, 1, lane]
                d = dw[j, lane]
                x[i, 0, lane] = x0 + (dt * f[i, 0, lane] + (c00 * x0 + c01 * x1) * d)
                x[i, 1, lane] = x1 + (dt * f[i, 1, lane] + (c10 * x0 + c11 * x1) * d)
                c[i, lane] += dt * cdot[i, lane]


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _implicit_step_m_matrix(x, c, cdot, gain, dw, C, F, FB, KF, kfb, laplacian, lu_pattern,
                            dt, rhs, y, b, M, factor, pivot):
    """Linearly implicit Euler step for m = 1 and kfb = K F B ≤ 0, all lanes at once.

    Solves (I − h kfb L diag(gain)) v = L (K F r), r_i = x_i + C x_i ΔW, then
    x_i⁺ = F r_i + h gain_i F B v_i and c_i⁺ = c_i + h ċ_i. The matrix is a nonsingular
    M-matrix (a Z-matrix whose eigenvalues have real parts ≥ 1, since L diag(gain) is similar to
    the Laplacian diag(gain) L), so Gaussian elimination without pivoting is stable.
    ``factor`` and ``pivot`` are (lanes,) scratch arrays. ``lu_pattern`` (N, N) marks the
    entries of L together with the fill-in of its elimination
    (``engine.simulate.lu_fill_pattern``); the others stay zero throughout and are skipped,
    which changes no finite result.
    """
    n_agents, n, lanes = x.shape
    common = dw.shape[0] == 1
    if n == 2:  # the same sums in one lane loop per agent (terms kept in registers)
        c00, c01, c10, c11 = C[0, 0], C[0, 1], C[1, 0], C[1, 1]
        kf0, kf1 = KF[0, 0], KF[0, 1]
        for i in range(n_agents):
            j = 0 if common else i
            for lane in range(lanes):
                x0 = x[i, 0, lane]
                x1 = x[i, 1, lane]
                d = dw[j, lane]
                r0 = x0 + c00 * x0 * d + c01 * x1 * d
                r1 = x1 + c10 * x0 * d + c11 * x1 * d
                rhs[i, 0, lane] = r0
                rhs[i, 1, lane] = r1
                y[i, lane] = kf0 * r0 + kf1 * r1
    else:
        for i in range(n_agents):
            j = 0 if common else i
            for a in range(n):
                for lane in range(lanes):
                    rhs[i, a, lane] = x[i, a, lane]
                for bb in range(n):
                    cab = C[a, bb]
                    for lane in range(lanes):
                        rhs[i, a, lane] += cab * x[i, bb, lane] * dw[j, lane]
            for lane in range(lanes):
                y[i, lane] = 0.0
            for bb in range(n):
                k = KF[0, bb]
                for lane in range(lanes):
                    y[i, lane] += k * rhs[i, bb, lane]
    for i in range(n_agents):
        for lane in range(lanes):
            b[i, lane] = 0.0
        for j in range(n_agents):
            if not lu_pattern[i, j]:
                continue
            lij = laplacian[i, j]
            for lane in range(lanes):
                b[i, lane] += lij * y[j, lane]
                M[i, j, lane] = -dt * kfb * lij * gain[j, lane]
        for lane in range(lanes):
            M[i, i, lane] += 1.0
    for col in range(n_agents):
        for lane in range(lanes):
            pivot[lane] = 1.0 / M[col, col, lane]
            M[col, col, lane] = pivot[lane]  # the back-substitution multiplies by it
        for row in range(col + 1, n_agents):
            if not lu_pattern[row, col]:
                continue
            for lane in range(lanes):
                factor[lane] = M[row, col, lane] * pivot[lane]
                b[row, lane] -= factor[lane] * b[col, lane]
            for k in range(col + 1, n_agents):
                if not lu_pattern[col, k]:
                    continue
                for lane in range(lanes):
                    M[row, k, lane] -= factor[lane] * M[col, k, lane]
    for row in range(n_agents - 1, -1, -1):
        for k in range(row + 1, n_agents):
            if not lu_pattern[row, k]:
                continue
            for lane in range(lanes):
                b[row, lane] -= M[row, k, lane] * b[k, lane]
        for lane in range(lanes):
            b[row, lane] *= M[row, row, lane]
    if n == 2:
        f00, f01, f10, f11 = F[0, 0], F[0, 1], F[1, 0], F[1, 1]
        h0, h1 = dt * FB[0, 0], dt * FB[1, 0]
        for i in range(n_agents):
            for lane in range(lanes):
                g = gain[i, lane]
                bi = b[i, lane]
                r0 = rhs[i, 0, lane]
                r1 = rhs[i, 1, lane]
                x[i, 0, lane] = h0 * g * bi + f00 * r0 + f01 * r1
                x[i, 1, lane] = h1 * g * bi + f10 * r0 + f11 * r1
                c[i, lane] += dt * cdot[i, lane]
        return
    for i in range(n_agents):
        for a in range(n):
            hfb = dt * FB[a, 0]
            for lane in range(lanes):
                x[i, a, lane] = hfb * gain[i, lane] * b[i, lane]
            for bb in range(n):
                fab = F[a, bb]
                for lane in range(lanes):
                    x[i, a, lane] += fab * rhs[i, bb, lane]
        for lane in range(lanes):
            c[i, lane] += dt * cdot[i, lane]


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _lane_sum(values):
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


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _weighted_m2(values, weight, mean, tmp):
    """Σ weight·(values − mean)² over the lanes, in :func:`_lane_sum`'s order."""
    for lane in range(values.shape[0]):
        dev = values[lane] - mean
        tmp[lane] = weight[lane] * (dev * dev)
    return _lane_sum(tmp)


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH, inline="always")
def _block_moments(values, weight, count, tmp, out, block, rec, column):
    """``out[block, rec, :, column]`` = the sum, mean and centred sum of squares of ``values``
    (lanes) over the lanes of ``weight`` 1 (``count`` of them), each in :func:`_lane_sum`'s
    order (a mean of NaN and no spread when no lane counts)."""
    lanes = values.shape[0]
    for lane in range(lanes):
        tmp[lane] = weight[lane] * values[lane]
    total = _lane_sum(tmp)
    out[block, rec, 0, column] = total
    if count > 0.0:
        mean = total / count
        out[block, rec, 1, column] = mean
        out[block, rec, 2, column] = _weighted_m2(values, weight, mean, tmp)
    else:
        out[block, rec, 1, column] = np.nan
        out[block, rec, 2, column] = 0.0


@njit(cache=True, nogil=True, error_model="numpy", fastmath=_FASTMATH)
def simulate_batch(
    A, B, C, C2, K, P, Gamma,
    indptr, indices, weights, degree, laplacian_dense, lu_pattern,
    F, FB, KF, KFB,
    protocol, scheme, noise,
    gamma, mu, k1, k2,
    c0, x0, dt, n_steps, record_every,
    key0, key1, substeps,
    first_block, n_blocks, lanes, n_paths_total, n_sample,
    acc_rel, acc_gain, acc_gain_m2, acc_trace, traces, diverged_step, max_input,
    sample_x, sample_gain, sample_sigma_gain, sample_input_norm, cancel,
):
    """Integrate the blocks [first_block, first_block + n_blocks) of ``lanes`` paths each.

    The ``lanes`` paths of a block are integrated side by side (structure of arrays, the lane index
    last), each with its own random stream. Each block accumulates its sums over its paths in
    :func:`_lane_sum`'s fixed order, so the totals (summed in block order by the caller) do not
    depend on the number of threads.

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
    n_agents, n = x0.shape
    m = B.shape[1]
    n_records = acc_rel.shape[1]
    n_band = traces.shape[2] - 1 - n
    n_noise = 1 if noise == NOISE_COMMON else n_agents
    sqrt_dt = np.sqrt(dt / substeps)
    nm = n_agents * m
    n2m1 = n == 2 and m == 1
    stopped = False
    for local_block in range(n_blocks):
        block = first_block + local_block
        if stopped or cancel[0] != 0:
            stopped = True
            for lane in range(lanes):
                diverged_step[local_block * lanes + lane] = -3
            continue
        x = np.empty((n_agents, n, lanes))
        c = np.empty((n_agents, lanes))
        xi = np.empty((n_agents, n, lanes))
        v = np.empty((n_agents, m, lanes))
        f = np.empty((n_agents, n, lanes))
        cdot = np.empty((n_agents, lanes))
        sigma_gain = np.empty((n_agents, lanes))
        gain = np.empty((n_agents, lanes))
        norm2 = np.empty(lanes)
        sigma = np.empty(lanes)
        quad = np.empty(lanes)
        scale = np.ones(lanes)  # the tamed scheme's factors of agent i (1: the others)
        gscale = np.ones(lanes)
        dw = np.empty((n_noise, lanes))
        spare = np.empty(lanes)
        cx = np.empty((n, lanes))
        cxx = np.empty((n, lanes))
        rhs = np.empty((n_agents, n))
        y = np.empty((n_agents, m))
        M = np.empty((nm, nm)) if scheme == SCHEME_IMPLICIT else np.empty((1, 1))
        # m = 1 and KFB ≤ 0 (the SARE gains): the implicit matrix I + h|KFB| L diag(gain) is a
        # nonsingular M-matrix, so elimination needs no pivoting and runs across the lanes.
        m_matrix = scheme == SCHEME_IMPLICIT and m == 1 and KFB[0, 0] <= 0.0
        na_m = n_agents if m_matrix else 1
        rhs3 = np.empty((na_m, n, lanes))
        y1 = np.empty((na_m, lanes))
        bv = np.empty((na_m, lanes))
        Mv = np.empty((na_m, na_m, lanes))
        vb = np.empty(nm) if scheme == SCHEME_IMPLICIT else np.empty(1)
        weight = np.ones(lanes)  # 1: lane counts in the block sums, 0: excluded
        for lane in range(lanes):
            if block * lanes + lane >= n_paths_total:
                weight[lane] = 0.0  # unused slot of the last block
        s0 = np.empty(lanes, dtype=np.uint64)
        s1 = np.empty(lanes, dtype=np.uint64)
        s2 = np.empty(lanes, dtype=np.uint64)
        s3 = np.empty(lanes, dtype=np.uint64)
        state = np.empty(4, dtype=np.uint64)
        cos_tmp = np.empty(lanes)
        rec_total = np.empty(lanes)
        rec_mean = np.empty(lanes)
        rec_comp = np.empty(lanes)
        agent_sum = np.empty(n_agents)
        lane_tmp = np.empty(lanes)
        # A lane that diverges is excluded from the block sums by integrating the block once
        # more with its weight set to 0 (paths are deterministic): no per-path buffers.
        # The first pass tests for divergence only before each record (every state that
        # enters a statistic or a sample is tested); the second pass, run only when a lane
        # diverged, tests every step, so ``diverged_step`` is the exact step. A state can
        # cross the bound between two records and come back below it (a factor 1 + C·ΔW near
        # 0): the second pass then finds a lane the first did not, and a third pass, with
        # the same every-step test, leaves that lane out of the sums as well.
        for attempt in range(3):
            check_every = record_every if attempt == 0 else 1
            for r_ in range(n_records):
                for j in range(1 + n):
                    for s_ in range(3):
                        acc_trace[local_block, r_, s_, j] = 0.0
                for i in range(n_agents):
                    acc_gain[local_block, r_, i] = 0.0
                    acc_gain_m2[local_block, r_, i] = 0.0
                    for a in range(n):
                        acc_rel[local_block, r_, i, a] = 0.0
            if attempt > 0:
                for lane in range(lanes):
                    path = block * lanes + lane
                    if path < n_sample:
                        sample_x[path] = np.nan
                        sample_gain[path] = np.nan
                        sample_sigma_gain[path] = np.nan
                        sample_input_norm[path] = np.nan
            done = np.full(lanes, -1, dtype=np.int64)  # −1 running, else step of divergence
            count = 0.0  # the block's counted lanes (weights change only between attempts)
            for lane in range(lanes):
                count += weight[lane]
            for lane in range(lanes):
                path = block * lanes + lane
                seed_path_state(key0, key1, path, state)
                s0[lane] = state[0]
                s1[lane] = state[1]
                s2[lane] = state[2]
                s3[lane] = state[3]
                for i in range(n_agents):
                    c[i, lane] = c0[i]
                    for a in range(n):
                        x[i, a, lane] = x0[i, a]
            have_spare = False
            rec = 0
            for lane in range(lanes):
                max_input[local_block * lanes + lane] = 0.0
            for k in range(n_steps + 1):
                if cancel[0] != 0:
                    stopped = True
                    break
                growth = np.exp(gamma * k * dt) if gamma != 0.0 else 1.0
                if n2m1:
                    _drift_n2m1(x, c, growth, A, B, K, P, Gamma, indptr, indices, weights,
                                degree, protocol, mu, k1, k2, xi, v, f, cdot, sigma_gain, gain,
                                sigma, quad)
                else:
                    _drift(x, c, growth, A, B, K, P, Gamma, indptr, indices, weights, degree,
                           protocol, mu, k1, k2, xi, v, f, cdot, sigma_gain, gain, sigma, quad)
                if k % record_every == 0:
                    # lanes innermost (they vectorise); every per-path sum keeps its order
                    # (components, then agents), every block sum _lane_sum's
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
                        # block sums over the lanes (counted lanes only) in _lane_sum's order
                        for i in range(n_agents):
                            for lane in range(lanes):
                                e = x[i, a, lane] - x[0, a, lane]
                                lane_tmp[lane] = weight[lane] * (e * e)
                            acc_rel[local_block, rec, i, a] = _lane_sum(lane_tmp)
                        for lane in range(lanes):
                            traces[local_block, rec, 1 + a, lane] = rec_comp[lane]
                        _block_moments(rec_comp, weight, count, lane_tmp, acc_trace,
                                       local_block, rec, 1 + a)
                    for i in range(n_agents):
                        for lane in range(lanes):
                            lane_tmp[lane] = weight[lane] * c[i, lane]
                        agent_sum[i] = _lane_sum(lane_tmp)
                        acc_gain[local_block, rec, i] = agent_sum[i]
                    for lane in range(lanes):
                        traces[local_block, rec, 0, lane] = rec_total[lane]
                    _block_moments(rec_total, weight, count, lane_tmp, acc_trace, local_block,
                                   rec, 0)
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
                                sample_gain[path, rec, i] = c[i, lane]
                                sample_sigma_gain[path, rec, i] = sigma_gain[i, lane]
                                un = 0.0
                                for r in range(m):
                                    ur = gain[i, lane] * v[i, r, lane]
                                    un += ur * ur
                                sample_input_norm[path, rec, i] = np.sqrt(un)
                                for a in range(n):
                                    sample_x[path, rec, i, a] = x[i, a, lane]
                    # centred sum of squares of the gains over the block's counted lanes (the
                    # mean from the block sums above), agents innermost as there
                    if count > 0.0:
                        for i in range(n_agents):
                            acc_gain_m2[local_block, rec, i] = _weighted_m2(
                                c[i], weight, agent_sum[i] / count, lane_tmp)
                    rec += 1
                if k == n_steps:
                    break
                # ---- Brownian increments: per path the very sequence of brownian_normals ----
                for j in range(n_noise):
                    if have_spare:
                        for lane in range(lanes):
                            dw[j, lane] = sqrt_dt * spare[lane]
                        have_spare = False
                    else:
                        _lane_normals(s0, s1, s2, s3, cos_tmp, spare)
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
                            _lane_normals(s0, s1, s2, s3, cos_tmp, spare)
                            for lane in range(lanes):
                                dw[j, lane] += sqrt_dt * cos_tmp[lane]
                            have_spare = True
                # ---- one step of the chosen scheme ----
                if scheme == SCHEME_IMPLICIT and m_matrix:
                    _implicit_step_m_matrix(x, c, cdot, gain, dw, C, F, FB, KF, KFB[0, 0],
                                            laplacian_dense, lu_pattern, dt, rhs3, y1, bv, Mv,
                                            sigma, quad)
                elif scheme == SCHEME_IMPLICIT:
                    for lane in range(lanes):
                        for i in range(n_agents):
                            d = dw[0, lane] if n_noise == 1 else dw[i, lane]
                            for a in range(n):
                                acc = 0.0
                                for b in range(n):
                                    acc += C[a, b] * x[i, b, lane]
                                rhs[i, a] = x[i, a, lane] + acc * d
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
                                    lg = dt * laplacian_dense[i, j] * gain[j, lane]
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
                                    acc += dt * gain[i, lane] * FB[a, r] * vb[i * m + r]
                                x[i, a, lane] = acc
                            c[i, lane] += dt * cdot[i, lane]
                else:
                    if n == 2:
                        _explicit_step_n2(x, c, f, cdot, dw, C, C2, dt, scheme)
                    # n == 2 runs zero iterations: an else (inline or as a function) measured
                    # 5-8 % slower in every explicit scheme, n = 2 and 3 alike (codegen)
                    for i in range(n_agents if n != 2 else 0):
                        j = 0 if n_noise == 1 else i
                        for a in range(n):
                            for lane in range(lanes):
                                cx[a, lane] = 0.0
                            for b in range(n):
                                cab = C[a, b]
                                for lane in range(lanes):
                                    cx[a, lane] += cab * x[i, b, lane]
                        if scheme == SCHEME_TAMED:  # agent i's own factors (SCHEME_TAMED)
                            for lane in range(lanes):
                                norm2[lane] = 0.0
                            for a in range(n):
                                for lane in range(lanes):
                                    norm2[lane] += f[i, a, lane] * f[i, a, lane]
                            for lane in range(lanes):
                                scale[lane] = 1.0 / np.sqrt(1.0 + (dt * dt) * norm2[lane])
                                hc = dt * cdot[i, lane]
                                gscale[lane] = 1.0 / np.sqrt(1.0 + hc * hc)
                        if scheme == SCHEME_MILSTEIN:
                            for a in range(n):
                                for lane in range(lanes):
                                    cxx[a, lane] = 0.0
                                for b in range(n):
                                    cab = C2[a, b]
                                    for lane in range(lanes):
                                        cxx[a, lane] += cab * x[i, b, lane]
                            for a in range(n):
                                for lane in range(lanes):
                                    d = dw[j, lane]
                                    x[i, a, lane] += (dt * f[i, a, lane] + cx[a, lane] * d
                                                      + 0.5 * (d * d - dt) * cxx[a, lane])
                        else:
                            for a in range(n):
                                for lane in range(lanes):
                                    x[i, a, lane] += (dt * scale[lane] * f[i, a, lane]
                                                      + cx[a, lane] * dw[j, lane])
                        for lane in range(lanes):
                            c[i, lane] += dt * gscale[lane] * cdot[i, lane]
                # ---- divergence: Σ x² + Σ c² not finite or above the bound² (NaN fails `<`) ----
                if (k + 1) % check_every != 0 and k + 1 != n_steps:
                    continue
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
                        done[lane] = k + 1
                running = 0
                for lane in range(lanes):
                    if done[lane] < 0 and block * lanes + lane < n_paths_total:
                        running += 1
                if running == 0:
                    break  # every path of the block diverged: nothing left to integrate
                for lane in range(lanes):
                    if done[lane] >= 0:
                        for i in range(n_agents):
                            c[i, lane] = 1.0
                            for a in range(n):
                                x[i, a, lane] = 0.0
            if stopped:
                break
            fresh = False
            for lane in range(lanes):
                path = block * lanes + lane
                if path >= n_paths_total:
                    weight[lane] = 0.0
                elif done[lane] >= 0 and weight[lane] != 0.0:
                    weight[lane] = 0.0
                    fresh = True
            if not fresh or attempt == 2:
                break
        for lane in range(lanes):
            row = local_block * lanes + lane
            path = block * lanes + lane
            max_input[row] = np.sqrt(max_input[row])
            if stopped:
                diverged_step[row] = -3
            else:
                diverged_step[row] = -2 if path >= n_paths_total else done[lane]
    return None


#: Flips every bit but the sign of a negative double's bits: the int64 keys then order as the
#: doubles do (−0 before +0), so exact minima and maxima are integer ones, which vectorise.
_ORDER_MASK = 0x7FFFFFFFFFFFFFFF


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _order_key(bits):
    """A double's bits as an int64 that orders as the doubles do; its own inverse."""
    return bits ^ ((bits >> 63) & _ORDER_MASK)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _hist_bin(bits, key0, shift, n_bins):
    """The histogram bin of a double's bits (see :func:`accumulate_log_histogram`)."""
    return min(max((bits >> shift) - key0 + 1, 0), n_bins - 1)


@njit(cache=True, nogil=True, error_model="numpy")
def _full_blocks(ok, lanes):
    """Per block of ``ok`` (B·L,): True when every lane is used."""
    n_blocks = ok.shape[0] // lanes
    full = np.ones(n_blocks, dtype=np.bool_)
    for blk in range(n_blocks):
        for lane in range(lanes):
            if not ok[blk * lanes + lane]:
                full[blk] = False
    return full


@njit(cache=True, nogil=True, error_model="numpy")
def accumulate_log_histogram(traces, ok, first_record, last_record, hist, low, high, key0,
                             shift):
    """Add the paths ``ok`` (B·L,) of ``traces`` (B, R, q, L) to log histograms, records
    [first, last).

    A value's bin is its bits shifted right by ``shift`` (sign, exponent and the leading
    mantissa bits: 52 − ``shift`` of them split each octave into equal parts), less ``key0``,
    plus 1, clipped to [0, bins − 1]: bin 0 holds values ≤ 0 and those below the range, the
    last bin those above it and +inf. No logarithm and no table, so the lane loops vectorise.
    ``low``/``high`` (R, q) track the exact minimum and maximum. Distinct record ranges touch
    distinct parts of the outputs, so ranges can be filled by different threads; counts do
    not depend on order. NaN must not occur among the paths ``ok``.
    """
    n_blocks, _, q, lanes = traces.shape
    n_bins = hist.shape[2]
    bits = traces.view(np.int64)
    low_bits = low.view(np.int64)
    high_bits = high.view(np.int64)
    full = _full_blocks(ok, lanes)
    index = np.empty(lanes, dtype=np.int64)
    for r in range(first_record, last_record):  # record outermost: hist[r] stays in cache
        for j in range(q):
            lo = _order_key(low_bits[r, j])
            hi = _order_key(high_bits[r, j])
            for blk in range(n_blocks):
                if full[blk]:  # the common case: no test per lane
                    for lane in range(lanes):
                        b = bits[blk, r, j, lane]
                        lo = min(lo, _order_key(b))
                        hi = max(hi, _order_key(b))
                        index[lane] = _hist_bin(b, key0, shift, n_bins)
                    for lane in range(lanes):
                        hist[r, j, index[lane]] += 1
                    continue
                for lane in range(lanes):
                    if ok[blk * lanes + lane]:
                        b = bits[blk, r, j, lane]
                        lo = min(lo, _order_key(b))
                        hi = max(hi, _order_key(b))
                        hist[r, j, _hist_bin(b, key0, shift, n_bins)] += 1
            low_bits[r, j] = _order_key(lo)
            high_bits[r, j] = _order_key(hi)
    return None


@njit(cache=True, nogil=True, error_model="numpy")
def accumulate_groups(traces, ok, first_path, column, first_record, last_record, sums):
    """Add ``traces[b, r, column, lane]`` of the paths ``ok`` (B·L,) — global path
    ``first_path + b·L + lane`` — to ``sums[r, path % G]`` (R, G) for r in [first, last).
    Every sum takes its paths in increasing order: a group's sums do not depend on how paths
    were batched or records split over threads."""
    n_blocks, _, _, lanes = traces.shape
    n_groups = sums.shape[1]
    group = np.empty(lanes, dtype=np.int64)
    # block outermost, so a block's records are read in memory order (record outermost read
    # one run of lanes per block, far apart); a record's G sums lie side by side, in L1
    for b in range(n_blocks):
        for lane in range(lanes):
            group[lane] = (first_path + b * lanes + lane) % n_groups
        for r in range(first_record, last_record):
            for lane in range(lanes):
                if ok[b * lanes + lane]:
                    sums[r, group[lane]] += traces[b, r, column, lane]
    return None


@njit(cache=True, nogil=True, error_model="numpy")
def merge_top_values(traces, ok, first_record, last_record, top):
    """Keep in ``top`` (R, q, k), a binary min-heap along its last axis (the smallest kept value
    first; a sorted row is one), the k largest of its values and of ``traces[b, r, j, lane]``
    (B, R, q, L) over the paths ``ok`` (B·L,), for every record r in [first, last) and j < q.
    The kept values are a set: the same for any order or batching of the paths. A heap
    replaces its smallest value in O(log k) steps, where a sorted row slid O(k) values for
    every value taken. NaN never enters."""
    _, q, k = top.shape
    n_blocks, _, _, lanes = traces.shape
    for r in range(first_record, last_record):  # record outermost: top[r] stays in cache
        for j in range(q):
            for b in range(n_blocks):
                for lane in range(lanes):
                    if not ok[b * lanes + lane]:
                        continue
                    v = traces[b, r, j, lane]
                    if not v > top[r, j, 0]:
                        continue
                    slot = 0  # v replaces the smallest; sift it down to where it belongs
                    while True:
                        child = 2 * slot + 1
                        if child >= k:
                            break
                        if child + 1 < k and top[r, j, child + 1] < top[r, j, child]:
                            child += 1
                        if not top[r, j, child] < v:
                            break
                        top[r, j, slot] = top[r, j, child]
                        slot = child
                    top[r, j, slot] = v
    return None


@njit(cache=True, nogil=True, error_model="numpy")
def histogram_quantiles(hist, n_used, levels, edges, low, high, key0, shift, first_record,
                        last_record, out):
    """Quantiles ``out`` (len(levels), R, q) of the histograms ``hist`` (R, q, bins) of
    ``n_used`` values, records [first, last): for level ℓ (ascending) the first bin whose
    cumulative count reaches ℓ·n_used, interpolated geometrically between its ``edges`` by
    the share of the count it still needs, clamped to the exact ``low``/``high`` (R, q).
    The scan starts at the bin of ``low`` (none below it holds a value)."""
    _, q, n_bins = hist.shape
    low_bits = low.view(np.int64)
    for r in range(first_record, last_record):
        for j in range(q):
            idx = _hist_bin(low_bits[r, j], key0, shift, n_bins)
            before = 0
            for li in range(levels.shape[0]):
                target = levels[li] * n_used
                while idx < n_bins - 1 and before + hist[r, j, idx] < target:
                    before += hist[r, j, idx]
                    idx += 1
                inside = hist[r, j, idx]
                frac = min(max((target - before) / max(inside, 1), 0.0), 1.0)
                value = edges[idx] * (edges[idx + 1] / edges[idx]) ** frac
                out[li, r, j] = min(max(value, low[r, j]), high[r, j])
    return None



@njit(cache=True, nogil=True, error_model="numpy")
def accumulate_window_histogram(traces, ok, first_record, last_record, key_low, shift, counts):
    """Add the paths ``ok`` (B·L,) of ``traces`` (B, R, q, L) to ``counts`` (R, q, W + 2),
    records [first, last): a histogram of the order keys (:func:`_order_key` of the bits) of
    a window [key_low, key_low + W·2^shift) per record and quantity (``key_low``, ``shift``
    (R, q) int64). Bin b + 1 holds the keys key_low + [b·2^shift, (b + 1)·2^shift), bin 0
    those below the window, bin W + 1 those above. Over a positive range the keys are the
    exponent and mantissa bits, so the bins are about equally wide in log scale, the finer
    the narrower the window (HdrHistogram's significant digits, set per record and
    quantity). A shift and an add per value, like :func:`accumulate_log_histogram`, so the
    lanes vectorise; counts do not depend on the order of the paths. NaN must not occur
    among the paths ``ok``."""
    n_blocks, _, q, lanes = traces.shape
    n_bins = counts.shape[2]
    bits = traces.view(np.int64)
    full = _full_blocks(ok, lanes)
    index = np.empty(lanes, dtype=np.int64)
    for r in range(first_record, last_record):  # record outermost: counts[r] stays in cache
        for j in range(q):
            k0 = key_low[r, j]
            s = shift[r, j]
            for blk in range(n_blocks):
                if full[blk]:
                    for lane in range(lanes):
                        offset = _order_key(bits[blk, r, j, lane]) - k0
                        index[lane] = min(max((offset >> s) + 1, 0), n_bins - 1)
                    for lane in range(lanes):
                        counts[r, j, index[lane]] += 1
                    continue
                for lane in range(lanes):
                    if ok[blk * lanes + lane]:
                        offset = _order_key(bits[blk, r, j, lane]) - k0
                        counts[r, j, min(max((offset >> s) + 1, 0), n_bins - 1)] += 1
    return None


@njit(cache=True, nogil=True, error_model="numpy")
def window_quantiles(counts, n_used, levels, key_low, shift, low, high, first_record,
                     last_record, out, width, inside):
    """Quantiles ``out`` (len(levels), R, q) from the window histograms ``counts`` (R, q,
    W + 2) of :func:`accumulate_window_histogram` over ``n_used`` values, records [first,
    last): for level ℓ (ascending) the bin where the count reaches ℓ·(n_used − 1) + ½ (the
    middle of np.quantile's virtual index), interpolated linearly inside it, clamped to the
    exact ``low``/``high`` (R, q). ``inside`` (same shape, bool) is False where the level
    falls below or above the window (``out`` is then not set); ``width`` holds the bin's
    width in decades (−1 for a bin whose lower edge is not positive)."""
    _, q, n_bins = counts.shape
    for r in range(first_record, last_record):
        for j in range(q):
            step = np.int64(1) << shift[r, j]
            before = 0
            idx = 0
            for li in range(levels.shape[0]):
                target = levels[li] * (n_used - 1) + 0.5
                while idx < n_bins - 1 and before + counts[r, j, idx] < target:
                    before += counts[r, j, idx]
                    idx += 1
                if idx == 0 or idx == n_bins - 1:
                    inside[li, r, j] = False
                    continue
                inside[li, r, j] = True
                start = key_low[r, j] + (idx - 1) * step
                stop = start + step
                lo = _bits_float(np.uint64(start ^ ((start >> 63) & _ORDER_MASK)))
                hi = _bits_float(np.uint64(stop ^ ((stop >> 63) & _ORDER_MASK)))
                frac = min(max((target - before) / max(counts[r, j, idx], 1), 0.0), 1.0)
                value = lo + frac * (hi - lo)
                out[li, r, j] = min(max(value, low[r, j]), high[r, j])
                width[li, r, j] = math.log10(hi / lo) if lo > 0.0 else -1.0
    return None
