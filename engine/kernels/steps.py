"""One time step of each scheme, in place on a block's state (arrays (N, ·, lanes))."""

from __future__ import annotations

import numpy as np
from numba import njit

from .codes import FASTMATH, SCHEME_MILSTEIN, SCHEME_TAMED


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH)
def solve_dense(M, b, size):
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




@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def explicit_step_n2(x, c, f, cdot, dw, C, C2, dt, scheme):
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


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def implicit_step_m_matrix(x, c, dw, model, graph, dt, dr, im):
    """Linearly implicit Euler step for m = 1 and kfb = K F B ≤ 0, all lanes at once.

    Solves (I − h kfb L diag(gain)) v = L (K F r), r_i = x_i + C x_i ΔW, then
    x_i⁺ = F r_i + h gain_i F B v_i and c_i⁺ = c_i + h ċ_i. The matrix is a nonsingular
    M-matrix (a Z-matrix whose eigenvalues have real parts ≥ 1, since L diag(gain) is similar to
    the Laplacian diag(gain) L), so Gaussian elimination without pivoting is stable.
    ``factor`` and ``pivot`` are (lanes,) scratch arrays of ``dr``. ``lu_pattern`` (N, N) marks the
    entries of L together with the fill-in of its elimination
    (``engine._simulate.lu_fill_pattern``); the others stay zero throughout and are skipped,
    which changes no finite result.
    """
    cdot, gain, rhs, y, b, M = dr.cdot, dr.gain, im.rhs3, im.y1, im.bv, im.Mv
    factor, pivot = dr.sigma, dr.quad
    C, F, FB, KF, kfb = model.C, model.F, model.FB, model.KF, model.KFB[0, 0]
    laplacian, lu_pattern = graph.laplacian, graph.lu_pattern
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




@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def implicit_step_dense(x, c, dw, model, graph, dt, dr, im):
    """Linearly implicit Euler step for any m, one lane at a time: solves
    (I − h (L diag(gain)) ⊗ KFB) v = (L ⊗ I) y with y_i = K F r_i, r_i = x_i + C x_i ΔW, by
    Gaussian elimination with partial pivoting, then x_i⁺ = F r_i + h gain_i F B v_i."""
    n_agents, n, lanes = x.shape
    m = model.B.shape[1]
    nm = n_agents * m
    n_noise = dw.shape[0]
    C, F, FB, KF, KFB = model.C, model.F, model.FB, model.KF, model.KFB
    laplacian_dense = graph.laplacian
    cdot, gain, rhs, y, M, vb = dr.cdot, dr.gain, im.rhs, im.y, im.M, im.vb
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
        solve_dense(M, vb, nm)
        for i in range(n_agents):
            for a in range(n):
                acc = 0.0
                for b in range(n):
                    acc += F[a, b] * rhs[i, b]
                for r in range(m):
                    acc += dt * gain[i, lane] * FB[a, r] * vb[i * m + r]
                x[i, a, lane] = acc
            c[i, lane] += dt * cdot[i, lane]


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def explicit_step(x, c, dw, C, C2, dt, scheme, dr, ex):
    """One Euler, Milstein or tamed step for any n (see :func:`explicit_step_n2`), in place.

    For n = 2 it runs :func:`explicit_step_n2` and then its general loop zero times: an else
    (inline or as a function) measured slower in every explicit scheme (codegen).
    """
    n_agents, n, lanes = x.shape
    n_noise = dw.shape[0]
    f, cdot = dr.f, dr.cdot
    norm2, scale, gscale, cx, cxx = ex.norm2, ex.scale, ex.gscale, ex.cx, ex.cxx
    if n == 2:
        explicit_step_n2(x, c, f, cdot, dw, C, C2, dt, scheme)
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
