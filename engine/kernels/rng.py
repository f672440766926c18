"""Random numbers of the kernels: per path a xoshiro256+ stream seeded from (key, path) by
SplitMix64, and Box–Muller normals using both outputs, with ln and cos/sin evaluated by series
so that the lane loops vectorise. Path p therefore draws the same increments whatever the
thread count, the batching or the total number of paths.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numba.extending import intrinsic

from .codes import FASTMATH

# ---------------------------------------------------------------- normals without libm
# Box–Muller needs ln u and (cos, sin) 2πu. libm's functions are scalar calls that keep LLVM
# from vectorising the lane loop; these are plain arithmetic (measured: the Euler kernel
# 19.3-20.9 -> 26.6-28.2 million path-steps/s on the paper's example). Accuracy, tested against
# NumPy in tests/engine/test_normals.py: ln within 1.5 ulp, cos/sin within 7e-16.


@intrinsic
def float_bits(typingctx, value):
    """The IEEE-754 bits of a float64, as a uint64 (a bit cast)."""
    if value != types.float64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.uint64))

    return types.uint64(types.float64), codegen


@intrinsic
def bits_float(typingctx, bits):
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


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def log_unit(u):
    """ln u for u in [2⁻¹⁰²², 1]: u = m·2^e with m in [√½, √2), ln u = e ln 2 + 2 atanh s."""
    bits = float_bits(u)
    e = np.int64(bits >> np.uint64(52)) - 1023
    m = bits_float((bits & _MANTISSA_BITS) | _ONE_BITS)  # in [1, 2)
    big = m > _SQRT2
    m = m * 0.5 if big else m
    e = e + 1 if big else e
    s = (m - 1.0) / (m + 1.0)
    z = s * s
    p = ((((((((((_L11 * z + _L10) * z + _L9) * z + _L8) * z + _L7) * z + _L6) * z + _L5) * z
              + _L4) * z + _L3) * z + _L2) * z + _L1)
    ef = float(e)
    return ef * _LN2_HI + ((2.0 * s + 2.0 * s * (z * p)) + ef * _LN2_LO)


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def cos_sin_turn(u):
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


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def _splitmix64(z):
    z = z + _GOLDEN
    r = z
    r = (r ^ (r >> np.uint64(30))) * _MIX1
    r = (r ^ (r >> np.uint64(27))) * _MIX2
    r = r ^ (r >> np.uint64(31))
    return z, r


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH)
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


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def _rotl(x, k):
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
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


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def _next_uniform(state):
    """xoshiro256+ step on a state array (4 uint64); returns a double in [0, 1)."""
    u, state[0], state[1], state[2], state[3] = _xoshiro_step(state[0], state[1], state[2],
                                                              state[3])
    return u


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def next_normal(state, spare):
    """Standard normal by Box–Muller; ``spare`` (2,) holds [has_spare, value]."""
    if spare[0] != 0.0:
        spare[0] = 0.0
        return spare[1]
    u1 = 1.0 - _next_uniform(state)  # (0, 1]
    u2 = _next_uniform(state)
    radius = np.sqrt(-2.0 * log_unit(u1))
    cos_a, sin_a = cos_sin_turn(u2)
    spare[0] = 1.0
    spare[1] = radius * sin_a
    return radius * cos_a


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH)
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
                out[p, k, j] = next_normal(state, spare)
    return out



@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def lane_normals(s0, s1, s2, s3, cos_out, sin_out):
    """One Box–Muller pair per lane from the lanes' xoshiro256+ states (updated in place)."""
    lanes = s0.shape[0]
    for lane in range(lanes):
        r1, a0, a1, a2, a3 = _xoshiro_step(s0[lane], s1[lane], s2[lane], s3[lane])
        u2, s0[lane], s1[lane], s2[lane], s3[lane] = _xoshiro_step(a0, a1, a2, a3)
        u1 = 1.0 - r1
        radius = np.sqrt(-2.0 * log_unit(u1))
        cos_a, sin_a = cos_sin_turn(u2)
        cos_out[lane] = radius * cos_a
        sin_out[lane] = radius * sin_a

