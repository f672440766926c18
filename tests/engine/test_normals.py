"""The kernel's own ln and (cos, sin) of Box–Muller against NumPy's libm-based functions.

The kernel evaluates ln u (u in (0, 1]) and cos/sin 2πu (u in [0, 1)) by series so that its
lane loops vectorise; these tests bound their error on 10⁶ random arguments (seed 7) spread
the way the generator produces them, plus the edge cases.
"""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from engine.kernels import rng as _rng

EPS = np.finfo(float).eps


@njit(cache=False)
def _logs(u, out):
    for k in range(u.shape[0]):
        out[k] = _rng.log_unit(u[k])


@njit(cache=False)
def _turns(u, cos_out, sin_out):
    for k in range(u.shape[0]):
        cos_out[k], sin_out[k] = _rng.cos_sin_turn(u[k])


@pytest.fixture(scope="module")
def uniforms():
    rng = np.random.default_rng(7)
    k = rng.integers(0, 2**53, 1_000_000, dtype=np.uint64).astype(float)
    return k * 2.0**-53  # the generator's [0, 1) grid


def test_log_within_one_and_a_half_ulp(uniforms):
    u = np.concatenate([1.0 - uniforms,  # what Box–Muller takes the log of: (0, 1]
                        10.0 ** np.linspace(-300, 0, 20_001),
                        [1.0, 2.0**-53, 2.0**-1022, 0.5, np.nextafter(1.0, 0.0),
                         np.sqrt(0.5), np.nextafter(np.sqrt(0.5), 1.0)]])
    got = np.empty_like(u)
    _logs(u, got)
    want = np.log(u)
    assert got[u == 1.0].tolist() == [0.0] * int((u == 1.0).sum())
    nonzero = want != 0
    rel = np.abs(got[nonzero] - want[nonzero]) / np.abs(want[nonzero])
    assert rel.max() <= 1.5 * EPS, rel.max() / EPS
    assert np.all(np.sign(got) == np.sign(want))


def test_cos_sin_of_a_turn_match_numpy(uniforms):
    u = np.concatenate([uniforms, np.arange(16) / 16, [np.nextafter(1.0, 0.0), 0.125 - 2**-53]])
    c, s = np.empty_like(u), np.empty_like(u)
    _turns(u, c, s)
    angle = 2.0 * np.pi * u
    assert np.abs(c - np.cos(angle)).max() <= 7e-16
    assert np.abs(s - np.sin(angle)).max() <= 7e-16
    # exact at the quarter turns, and on the unit circle everywhere
    assert c[u.size - 18 + np.array([0, 4, 8, 12])].tolist() == [1.0, 0.0, -1.0, 0.0]
    assert s[u.size - 18 + np.array([0, 4, 8, 12])].tolist() == [0.0, 1.0, 0.0, -1.0]
    assert np.abs(c * c + s * s - 1.0).max() <= 4 * EPS


def test_normals_equal_box_muller_with_numpy_functions():
    """brownian_normals (the kernel's very draws) against Box–Muller evaluated with NumPy on
    the same xoshiro256+ uniforms, recomputed here from the generator's definition."""
    key0, key1 = np.uint64(12345), np.uint64(678)
    normals = _rng.brownian_normals(key0, key1, np.array([0, 5]), 64, 1)
    state = np.empty(4, dtype=np.uint64)
    for row, path in enumerate((0, 5)):
        _rng.seed_path_state(key0, key1, path, state)
        s = [int(v) for v in state]
        uniforms = []
        mask = (1 << 64) - 1
        for _ in range(64):  # xoshiro256+ in Python integers
            result = (s[0] + s[3]) & mask
            t = (s[1] << 17) & mask
            s[2] ^= s[0]
            s[3] ^= s[1]
            s[1] ^= s[2]
            s[0] ^= s[3]
            s[2] ^= t
            s[3] = ((s[3] << 45) | (s[3] >> 19)) & mask
            uniforms.append((result >> 11) * 2.0**-53)
        u1 = 1.0 - np.array(uniforms[0::2])
        u2 = np.array(uniforms[1::2])
        radius = np.sqrt(-2.0 * np.log(u1))
        want = np.empty(64)
        want[0::2] = radius * np.cos(2 * np.pi * u2)
        want[1::2] = radius * np.sin(2 * np.pi * u2)
        np.testing.assert_allclose(normals[row, :, 0], want, rtol=0, atol=2e-15)
