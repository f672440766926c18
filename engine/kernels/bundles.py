"""The typed bundles the integrator takes instead of positional arguments.

NamedTuples of arrays and scalars (numba compiles one specialisation per field types); the
caller builds the first five (:func:`engine._prepare.prepare` the first four, the block runner
:mod:`engine._blocks` the outputs), and :func:`engine.kernels.batch.new_work` allocates a
block's scratch bundles.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Model(NamedTuple):
    """dx = (A x + B u) dt + C x dW with u_i = c_i Σ_i K ξ_i; F = (I − hA)⁻¹, FB = F B,
    KF = K F and KFB = K F B for the implicit scheme ((1, 1) zeros otherwise)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    C2: np.ndarray
    K: np.ndarray
    P: np.ndarray
    Gamma: np.ndarray
    F: np.ndarray
    FB: np.ndarray
    KF: np.ndarray
    KFB: np.ndarray


class Graph(NamedTuple):
    """The weight matrix in CSR form with its row sums; the implicit scheme's dense Laplacian
    (N, N) and ``lu_pattern``, the entries its elimination can make nonzero."""

    indptr: np.ndarray
    indices: np.ndarray
    weights: np.ndarray
    degree: np.ndarray
    laplacian: np.ndarray
    lu_pattern: np.ndarray


class Law(NamedTuple):
    """The gain law: ``protocol`` (a code of :mod:`engine.kernels.codes`), μ, k1, k2 and γ."""

    protocol: int
    mu: float
    k1: float
    k2: float
    gamma: float


class Run(NamedTuple):
    """The run: scheme and noise codes, the time grid, the random keys, the initial state
    (``c0`` (N,), ``x0`` (N, n)), the block width and the number of paths and samples."""

    scheme: int
    noise: int
    dt: float
    n_steps: int
    record_every: int
    substeps: int
    key0: np.uint64
    key1: np.uint64
    c0: np.ndarray
    x0: np.ndarray
    lanes: int
    n_paths_total: int
    n_sample: int


class Outputs(NamedTuple):
    """The caller's preallocated outputs (see :func:`engine.kernels.batch.simulate_batch`)."""

    acc_rel: np.ndarray
    acc_gain: np.ndarray
    acc_gain_m2: np.ndarray
    acc_trace: np.ndarray
    traces: np.ndarray
    diverged_step: np.ndarray
    max_input: np.ndarray
    sample_x: np.ndarray
    sample_gain: np.ndarray
    sample_sigma_gain: np.ndarray
    sample_input_norm: np.ndarray


# A block's scratch arrays come in small bundles: passing a bundle to an inlined helper
# increfs every array in it, so each per-step helper gets only the arrays it touches.


class Drift(NamedTuple):
    """The drift's outputs and scratch (arrays (N, ·, lanes) and (lanes,))."""

    xi: np.ndarray
    v: np.ndarray
    f: np.ndarray
    cdot: np.ndarray
    sigma_gain: np.ndarray
    gain: np.ndarray
    sigma: np.ndarray
    quad: np.ndarray


class Noise(NamedTuple):
    """The lanes' xoshiro256+ states (s0 … s3), the step's ΔW and the spare normals."""

    dw: np.ndarray
    spare: np.ndarray
    cos_tmp: np.ndarray
    s0: np.ndarray
    s1: np.ndarray
    s2: np.ndarray
    s3: np.ndarray
    state: np.ndarray


class Explicit(NamedTuple):
    """Scratch of the explicit steps (``scale``/``gscale``: the tamed factors, else 1)."""

    norm2: np.ndarray
    scale: np.ndarray
    gscale: np.ndarray
    cx: np.ndarray
    cxx: np.ndarray


class Implicit(NamedTuple):
    """Scratch of the implicit steps: the dense solve (rhs, y, M, vb) and the lane-wise
    M-matrix elimination (rhs3, y1, bv, Mv)."""

    rhs: np.ndarray
    y: np.ndarray
    M: np.ndarray
    vb: np.ndarray
    rhs3: np.ndarray
    y1: np.ndarray
    bv: np.ndarray
    Mv: np.ndarray


class Tally(NamedTuple):
    """The lanes' weights (1: counted in the block sums, 0: excluded) and recording scratch."""

    weight: np.ndarray
    norm2: np.ndarray
    rec_total: np.ndarray
    rec_mean: np.ndarray
    rec_comp: np.ndarray
    agent_sum: np.ndarray
    lane_tmp: np.ndarray


# The quantile passes (:mod:`engine.kernels.passes`) take the same few arrays in bundles.


class Extremes(NamedTuple):
    """The exact minimum and maximum (R, q) of the recorded values (quantiles are clamped)."""

    low: np.ndarray
    high: np.ndarray


class Window(NamedTuple):
    """A window histogram's lowest order key and bin width as a shift, per record and quantity
    (R, q) int64 (see :func:`engine.kernels.passes.accumulate_window_histogram`)."""

    key_low: np.ndarray
    shift: np.ndarray


class WindowOut(NamedTuple):
    """Window quantiles (levels, R, q), each bin's width in decades, and whether the level
    fell inside the window (``values`` is not set where it did not)."""

    values: np.ndarray
    width: np.ndarray
    inside: np.ndarray
