"""The closed-loop drift of a block of paths (arrays (N, ·, lanes), the lanes innermost).

``model``, ``graph`` and ``law`` are the bundles of :mod:`engine.kernels.bundles`, ``dr`` the
block's :class:`~engine.kernels.bundles.Drift` arrays.
"""

from __future__ import annotations

from numba import njit

from .codes import FASTMATH, PROTOCOL_NONE, PROTOCOL_REMARK, PROTOCOL_UNDIRECTED, PROTOCOL_UNIFIED


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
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


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def drift(x, c, growth, model, graph, law, dr):
    """Closed-loop drift of the paths of a block (arrays (N, ·, lanes)).

    Writes into ``dr`` (:class:`engine.kernels.bundles.Drift`): ξ, v = Kξ_i,
    f = A x_i + B c_iΣ_i v_i, ċ = growth·ξ_iᵀΓξ_i, Σ_i and
    c_iΣ_i.
    """
    A, B, K, P, Gamma = model.A, model.B, model.K, model.P, model.Gamma
    indptr, indices, weights, degree = graph.indptr, graph.indices, graph.weights, graph.degree
    protocol, mu, k1, k2 = law.protocol, law.mu, law.k1, law.k2
    xi, v, f, cdot, sigma_gain, gain = dr.xi, dr.v, dr.f, dr.cdot, dr.sigma_gain, dr.gain
    sigma, quad = dr.sigma, dr.quad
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


@njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH, inline="always")
def drift_n2m1(x, c, growth, model, graph, law, dr):
    """:func:`drift` for n = 2 states and m = 1 input: the same outputs."""
    A, B, K, P, Gamma = model.A, model.B, model.K, model.P, model.Gamma
    indptr, indices, weights, degree = graph.indptr, graph.indices, graph.weights, graph.degree
    protocol, mu, k1, k2 = law.protocol, law.mu, law.k1, law.k2
    xi, v, f, cdot, sigma_gain, gain = dr.xi, dr.v, dr.f, dr.cdot, dr.sigma_gain, dr.gain
    sigma, quad = dr.sigma, dr.quad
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
        # the same loops as drift's: an inlined helper shared by both ran 25-50 % slower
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

