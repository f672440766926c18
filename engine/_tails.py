"""Analytic heavy-tail warnings: where a mode's moments grow while its paths decay.

A linear SDE dx = M x dt + D x dw (one scalar w) has the moment exponents
g(p) = lim (1/t) log E|x|^p, convex in p with g(0) = 0 and g'(0) = λ₁, the top Lyapunov
exponent (the a.s. rate of log|x|). The squared error v = |x|² then has, in the long run,
the tail index α = p*/2 where g(p*) = 0 (its moments E v^β grow for β > α). Two exact
exponents decide the verdict, without any sample:

* ``lottery``: g(2) > 0 > λ₁ (α < 1). E|x|² grows while almost every path decays: every
  sample mean of a squared error is set by rare paths and has no meaning at any sample size.
* ``interval``: g(2) < 0 < g(4) (1 < α < 2). The mean decays, but the variance of the squared
  error grows: the mean converges slowly and every normal-theory interval is meaningless.

g(2) and g(4) are spectral abscissas of the second-moment generators of x and of x⊗x (exact);
λ₁ is exact where (M, D) are jointly triangularizable (then λ₁ = max Re(μ_k − ν_k²/2) over the
diagonal pairs), otherwise a seeded numerical estimate (Khasminskii's formula). A verdict
becomes a warning when its log-gap over the horizon T reaches :data:`MIN_LOG_GAP`. The rule, its
closed-loop form and its references are in docs/TRUST.md ("The analytic warning").
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from .riccati import _ms_abscissa, _on_symmetric

#: Largest mode dimension whose fourth-moment exponent is computed (Sym² of R^d has
#: d(d+1)/2 dimensions; its second-moment generator then has (d(d+1)/2)² entries).
MAX_FOURTH_DIM = 8
#: Graph eigenvalues checked at most (least damped first, then the most oscillatory); fewer
#: for n > 8, where one complex mode's second-moment generator has (2n)⁴ entries.
MAX_MODES = 24
MAX_MODES_LARGE_N = 6
#: Dense graph eigenvalues up to this many agents; beyond, only λ₂ of an undirected graph.
DENSE_EIG_LIMIT = 400
#: Largest N·n of the stacked check under independent noise (its second-moment generator has
#: (N·n)² × (N·n)² entries before the reduction to symmetric matrices).
MAX_STACKED_STATES = 24
_TOL = 1e-9
#: A verdict is a warning once its log-gap over the horizon reaches this (a factor e): below,
#: the mean and the typical path still agree within that factor at T (it goes in the notes).
MIN_LOG_GAP = 1.0


@dataclass(frozen=True)
class ModeCheck:
    """The moment and path exponents of one linear mode dx = M x dt + D x dw.

    ``ms_rate`` = g(2), ``fourth_rate`` = g(4) (NaN above :data:`MAX_FOURTH_DIM`),
    ``as_rate`` = λ₁ (NaN when not needed: g(2) < 0 implies λ₁ ≤ g(2)/2 < 0; or not estimated),
    ``as_exact``: λ₁ from a joint triangular form, ``as_error``: the estimate's standard error
    otherwise. ``pairs``: the diagonal (μ_k, ν_k) of the joint triangular form, or ().
    ``level``: "lottery", "interval" or None.
    """

    where: str
    ms_rate: float
    fourth_rate: float
    as_rate: float
    as_exact: bool
    as_error: float
    pairs: tuple[tuple[complex, complex], ...]
    level: str | None

    @property
    def gap(self) -> float:
        """Growth rate of the log-gap that the level is about: lottery g(2) − 2λ₁ (log of E|x|²
        over the typical |x|²), interval g(4) − 2g(2) (log of E|x|⁴/(E|x|²)²); NaN if None."""
        if self.level == "lottery":
            return self.ms_rate - 2 * self.as_rate
        if self.level == "interval":
            return self.fourth_rate - 2 * self.ms_rate
        return math.nan


@dataclass(frozen=True)
class TailReport:
    """The analytic verdict on a scenario: its mode checks and the warnings they give.

    ``level``: the worst level among the warned modes ("lottery", "interval" or None); a mode
    whose log-gap over the horizon is below :data:`MIN_LOG_GAP` is only noted.
    """

    open_loop: ModeCheck
    closed_loop: tuple[ModeCheck, ...]
    high_gain: ModeCheck | None
    warnings: tuple[str, ...]
    notes: tuple[str, ...]
    level: str | None


# ---- exponents of one linear SDE -----------------------------------------------------------
def second_moment_rate(M: np.ndarray, D: np.ndarray) -> float:
    """g(2): spectral abscissa of X ↦ MX + XMᵀ + DXDᵀ (E|x|² ~ e^{g(2) t})."""
    return _ms_abscissa(np.asarray(M, float), np.asarray(D, float))


def _sym2_basis(d: int) -> np.ndarray:
    """Orthonormal basis (d², d(d+1)/2) of the symmetric tensors in R^d ⊗ R^d."""
    cols = []
    for i in range(d):
        for j in range(i, d):
            v = np.zeros((d, d))
            v[i, j] = v[j, i] = 1.0
            cols.append(v.ravel() / np.linalg.norm(v))
    return np.array(cols).T


def fourth_moment_rate(M: np.ndarray, D: np.ndarray) -> float:
    """g(4): y = x⊗x solves dy = (M⊗I + I⊗M + D⊗D) y dt + (D⊗I + I⊗D) y dw and |y|² = |x|⁴,
    so g(4) is g(2) of that system on the symmetric tensors (NaN above MAX_FOURTH_DIM)."""
    M, D = np.asarray(M, float), np.asarray(D, float)
    d = M.shape[0]
    if d > MAX_FOURTH_DIM:
        return math.nan
    eye = np.eye(d)
    S = _sym2_basis(d)
    My = S.T @ (np.kron(M, eye) + np.kron(eye, M) + np.kron(D, D)) @ S
    Dy = S.T @ (np.kron(D, eye) + np.kron(eye, D)) @ S
    return _ms_abscissa(My, Dy)


def _common_eigenvector(M: np.ndarray, D: np.ndarray) -> np.ndarray | None:
    """A unit vector v with Mv ∥ v and Dv ∥ v, or None (searched among eigenvectors of
    M + τD for a few τ: a common eigenvector is one of them when their eigenvalues differ)."""
    scale = max(np.linalg.norm(M), np.linalg.norm(D), 1.0)
    for tau in (0.0, 0.61803398875, -1.41421356237):
        _, vectors = np.linalg.eig(M + tau * D)
        for v in vectors.T:
            v = v / np.linalg.norm(v)
            if all(np.linalg.norm(X @ v - (v.conj() @ X @ v) * v) <= _TOL * scale
                   for X in (M, D)):
                return v
    return None


def joint_triangular_pairs(M: np.ndarray, D: np.ndarray) -> tuple[tuple[complex, complex], ...]:
    """Diagonal pairs (μ_k, ν_k) of a joint (complex) triangular form of (M, D), or () when
    none is found: deflate a common eigenvector at a time (Schur-like, unitary steps)."""
    M, D = np.asarray(M, complex), np.asarray(D, complex)
    pairs = []
    while M.shape[0]:
        v = _common_eigenvector(M, D)
        if v is None:
            return ()
        pairs.append((complex(v.conj() @ M @ v), complex(v.conj() @ D @ v)))
        Q, _ = np.linalg.qr(np.column_stack([v, np.eye(M.shape[0], dtype=complex)]))
        Q = Q[:, :M.shape[0]]
        Q[:, 0] = v  # QR may flip the phase; the first column must be v itself
        M = (Q.conj().T @ M @ Q)[1:, 1:]
        D = (Q.conj().T @ D @ Q)[1:, 1:]
    return tuple(pairs)


def pair_rates(mu: complex, nu: complex) -> tuple[float, float, float]:
    """(g(2), g(4), λ₁) of the scalar complex mode dz = μ z dt + ν z dw:
    z = z₀ exp((μ − ν²/2) t + ν w), so |z|^p = |z₀|^p exp(p Re(μ − ν²/2) t + p Re ν w) and
    g(p) = p Re(μ − ν²/2) + p² (Re ν)²/2 (real case: 2a + c², 4a + 6c², a − c²/2)."""
    drift, vol = (mu - nu * nu / 2).real, nu.real ** 2
    return 2 * drift + 2 * vol, 4 * drift + 8 * vol, drift


def stacked_second_moment_rate(M: np.ndarray, noises) -> float:
    """g(2) of dx = Mx dt + Σ_l D_l x dw_l (independent w_l): abscissa of
    X ↦ MX + XMᵀ + Σ_l D_l X D_lᵀ on symmetric X."""
    d = M.shape[0]
    eye = np.eye(d)
    op = np.kron(eye, M) + np.kron(M, eye) + sum(np.kron(D, D) for D in noises)
    return float(np.max(np.linalg.eigvals(_on_symmetric(op, d)).real))


def lyapunov_estimate(M: np.ndarray, D: np.ndarray, *, blocks: int = 1, chains: int = 256,
                      steps: int | None = 2000, seed: int = 0) -> tuple[float, float]:
    """Top Lyapunov exponent λ₁ of dx = Mx dt + Dx dw and its standard error, by Khasminskii's
    formula: the time average of d log|x| along the projection of x on the unit sphere.
    ``blocks`` = N > 1: x stacks N agents and D (n×n) acts on each with its own w_l
    (independent noise; the D_l = e_l e_lᵀ ⊗ D commute, so Milstein needs no Lévy areas).

    Steps of h = 0.02 / max(‖M‖, ‖D‖², 1e-12): a Milstein step of the noise, then the exact
    drift flow e^{hM} (an explicit drift step would add about h‖M‖²/2 to the rate of a
    rotation, as large as the rates of a weakly noisy oscillator). ``steps`` (2,000: about 40
    time constants of the fastest scale) or None: 40 of the slowest drift time constants
    (1 / the smallest nonzero |Re eig M|), clipped to [2,000, 8,000] (the stacked agents, whose
    average decays slowly). Each of ``chains`` seeded chains is renormalised every step; the
    first fifth is burn-in.
    """
    import scipy.linalg

    M, D = np.asarray(M, float), np.asarray(D, float)
    h = 0.02 / max(np.linalg.norm(M, 2), np.linalg.norm(D, 2) ** 2, 1e-12)
    if steps is None:
        decay = np.abs(np.linalg.eigvals(M).real)
        slow = decay[decay > 1e-9 * max(decay.max(), 1e-300)]
        steps = 2000 if slow.size == 0 else int(np.clip(40.0 / (slow.min() * h), 2000, 8000))
    n = D.shape[0]
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((chains, blocks * n))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    DT, D2T = D.T.copy(), (D @ D).T.copy()
    flowT = scipy.linalg.expm(h * M).T.copy()
    burn = steps // 5
    total = np.zeros(chains)
    for k in range(steps):
        dw = rng.standard_normal((chains, blocks, 1)) * math.sqrt(h)
        x3 = x.reshape(chains, blocks, n)
        x3 = x3 + dw * (x3 @ DT) + 0.5 * (dw * dw - h) * (x3 @ D2T)
        x = x3.reshape(chains, blocks * n) @ flowT
        norm = np.sqrt(np.einsum("pi,pi->p", x, x))
        if k >= burn:
            total += np.log(norm)
        x /= norm[:, None]
    rates = total / ((steps - burn) * h)
    return float(rates.mean()), float(rates.std(ddof=1) / math.sqrt(chains))


def check_mode(M: np.ndarray, D: np.ndarray, where: str, *, estimate: bool = True) -> ModeCheck:
    """The verdict on one linear mode (see the module docstring); ``estimate=False`` leaves
    λ₁ NaN (and the level None) where it has no closed form."""
    M, D = np.asarray(M, float), np.asarray(D, float)
    ms = second_moment_rate(M, D)
    fourth = fourth_moment_rate(M, D)
    pairs = joint_triangular_pairs(M, D)
    as_rate, exact, error = math.nan, bool(pairs), math.nan
    level = None
    if ms > 0:
        if pairs:
            as_rate, error = max(pair_rates(mu, nu)[2] for mu, nu in pairs), 0.0
        elif estimate:
            as_rate, error = lyapunov_estimate(M, D)
        # the estimate's error is a few per cent at most: ask for 3 standard errors of margin
        if as_rate + 3 * error < 0:
            level = "lottery"
    elif fourth > 0:
        level = "interval"  # g(2) < 0 implies λ₁ ≤ g(2)/2 < 0 (Jensen): paths decay
    return ModeCheck(where, ms, fourth, as_rate, exact, error, pairs, level)


# ---- the closed loop of a scenario ---------------------------------------------------------
def _graph_eigenvalues(adjacency, limit: int = MAX_MODES) -> tuple[np.ndarray, str | None]:
    """Nonzero Laplacian eigenvalues (Im ≥ 0, distinct, at most MAX_MODES) and a note."""
    import scipy.sparse as sp

    N = adjacency.shape[0]
    if N > DENSE_EIG_LIMIT:
        from .graphs import analyze_graph

        graph = analyze_graph(adjacency)
        if not graph.directed and graph.lambda2:
            return np.array([graph.lambda2]), (f"only the mode of λ₂ checked (N = {N} > "
                                               f"{DENSE_EIG_LIMIT})")
        return np.array([]), f"graph modes not checked (directed, N = {N} > {DENSE_EIG_LIMIT})"
    W = adjacency.toarray() if sp.issparse(adjacency) else np.asarray(adjacency, float)
    lam = np.linalg.eigvals(np.diag(W.sum(axis=1)) - W)
    scale = max(1.0, float(np.abs(lam).max()))
    lam = lam[np.abs(lam) > 1e-9 * scale]
    lam = np.where(lam.imag < 0, lam.conj(), lam)
    lam = np.unique(np.round(lam, 9))
    note = None
    if lam.size > limit:
        by_re = lam[np.argsort(lam.real)]
        by_im = lam[np.argsort(-np.abs(lam.imag) / np.maximum(lam.real, 1e-12))]
        lam = np.unique(np.concatenate([by_re[:limit // 2], by_im[:limit // 2]]))
        note = (f"{lam.size} of the graph's modes checked (least damped, most oscillatory)")
    return lam, note


def _stacked_independent(A, BK, C, W, coupling) -> tuple[tuple[ModeCheck, ...], str | None]:
    """Independent noise couples the graph's modes: check the stacked closed loop
    dX = (I⊗A + d L⊗BK) X dt + Σ_l (e_l e_lᵀ ⊗ C) X dw_l instead (g(2) exact, λ₁ estimated; no
    g(4), so no interval level)."""
    if W is None or W.shape[0] * A.shape[0] > MAX_STACKED_STATES:
        return (), (f"independent noise: the closed loop is checked for N·n ≤ "
                    f"{MAX_STACKED_STATES} only")
    import scipy.sparse as sp

    W = W.toarray() if sp.issparse(W) else np.asarray(W, float)
    N = W.shape[0]
    L = np.diag(W.sum(axis=1)) - W
    M = np.kron(np.eye(N), A) + coupling * np.kron(L, BK)
    noises = [np.kron(np.diag(np.eye(N)[l]), C) for l in range(N)]
    ms = stacked_second_moment_rate(M, noises)
    as_rate = error = math.nan
    level = None
    if ms > 0:
        as_rate, error = lyapunov_estimate(M, C, blocks=N, chains=64, steps=None)
        if as_rate + 3 * error < 0:
            level = "lottery"
    check = ModeCheck("the stacked closed loop", ms, math.nan, as_rate, False, error, (), level)
    return (check,), "independent noise: the stacked closed loop checked (no fourth moment)"


def _mode_matrices(A, BK, C, g: complex) -> tuple[np.ndarray, np.ndarray]:
    """Real drift and noise of the disagreement mode with coupling g = c·Σ·λ."""
    if abs(g.imag) <= _TOL * max(1.0, abs(g)):
        return A + g.real * BK, C
    re, im = A + g.real * BK, g.imag * BK
    return np.block([[re, -im], [im, re]]), np.kron(np.eye(2), C)


def _zero_dynamics(A, B, K, C) -> tuple[np.ndarray, np.ndarray] | None:
    """(ΠA, ΠC) on ker K, Π = I − B(KB)⁻¹K: the limit of the modes as the gain → ∞."""
    n, m = A.shape[0], B.shape[1]
    if m >= n:
        return None
    KB = K @ B
    if np.linalg.matrix_rank(KB) < m:
        return None
    Pi = np.eye(n) - B @ np.linalg.solve(KB, K)
    _, s, vt = np.linalg.svd(K)
    Nb = vt[np.count_nonzero(s > 1e-12 * max(s.max(), 1e-300)):].T  # ker K, orthonormal
    return Nb.T @ Pi @ A @ Nb, Nb.T @ Pi @ C @ Nb


def minimal_coupling(scenario) -> float:
    """The smallest c_i Σ_i the protocol allows at any time: c_i never decreases (ċ_i =
    e^{γt} ξ_iᵀΓξ_i ≥ 0 for Γ ⪰ 0) and Σ_i ≥ k1 k2^μ (unified, remark) or = 1 (undirected)."""
    c_min = float(np.min(scenario.c0))
    if scenario.protocol in ("unified", "remark"):
        return c_min * scenario.k1 * scenario.k2 ** scenario.mu
    if scenario.protocol == "undirected":
        return c_min
    return 0.0


def _fmt_lambda(lam: complex) -> str:
    if abs(lam.imag) < 1e-9:
        return f"{lam.real:.4g}"
    return f"{lam.real:.4g} ± {abs(lam.imag):.4g}i"


def _fmt_pair(mu: complex, nu: complex) -> str:
    if abs(mu.imag) < 1e-12 and abs(nu.imag) < 1e-12:
        return f"a = {mu.real:.4g}, c = {nu.real:.4g}"
    return f"μ = {mu:.4g}, ν = {nu:.4g}"


def _open_loop_text(check: ModeCheck) -> str:
    if check.level != "lottery":
        return ""
    modes = [(mu, nu) for mu, nu in check.pairs
             if pair_rates(mu, nu)[0] > 0 > pair_rates(mu, nu)[2]]
    if modes:
        mu, nu = modes[0]
        g2, _, lam = pair_rates(mu, nu)
        return (f" (the agents' own dynamics are a lottery: the mode {_fmt_pair(mu, nu)} has "
                f"2a + c² = {g2:.4g} > 0 > a − c²/2 = {lam:.4g})")
    return (f" (the agents' own dynamics are a lottery: E|x|² grows at {check.ms_rate:.4g} "
            f"while paths decay at {check.as_rate:.4g})")


@functools.lru_cache(maxsize=64)
def _cached_report(A_b, B_b, C_b, K_b, W_b, n, m, N, coupling, protocol, noise,
                   horizon) -> TailReport:
    A = np.frombuffer(A_b).reshape(n, n)
    B = np.frombuffer(B_b).reshape(n, m)
    C = np.frombuffer(C_b).reshape(n, n)
    K = np.frombuffer(K_b).reshape(m, n)
    W = np.frombuffer(W_b).reshape(N, N) if W_b else None
    return _report(A, B, C, K, W, coupling, protocol, noise, horizon)


def _report(A, B, C, K, W, coupling, protocol, noise, horizon) -> TailReport:
    uncontrolled = protocol == "none" or not np.any(K)
    # the open loop's λ₁ is estimated only where it is reported: without control, or as the
    # cause of a closed-loop warning
    open_loop = check_mode(A, C, "the agents' own dynamics", estimate=uncontrolled)
    notes = []
    if uncontrolled:
        closed = (open_loop,)
        high = None
        where = "without control the disagreement follows the agents' own dynamics"
        return _finish(open_loop, closed, None, where, "", horizon, notes)
    if W is None:
        lam, note = np.array([]), "graph modes not checked"
    else:
        lam, note = _graph_eigenvalues(W, MAX_MODES if A.shape[0] <= 8 else MAX_MODES_LARGE_N)
    if note:
        notes.append(note)
    BK = B @ K
    if noise == "independent":
        closed, note = _stacked_independent(A, BK, C, W, coupling)
        if note:
            notes.append(note)
        where = f"at the lowest coupling the protocol allows (c_i Σ_i = {coupling:.4g})"
        if any(c.level for c in closed) and math.isnan(open_loop.as_rate):
            open_loop = check_mode(A, C, "the agents' own dynamics")
        return _finish(open_loop, closed, None, where, _open_loop_text(open_loop), horizon,
                       notes)
    closed = tuple(check_mode(*_mode_matrices(A, BK, C, coupling * complex(l)),
                              f"λ = {_fmt_lambda(complex(l))}") for l in lam)
    zero = _zero_dynamics(A, B, K, C)
    high = None if zero is None else check_mode(*zero, "the high-gain limit")
    where = f"at the lowest coupling the protocol allows (c_i Σ_i = {coupling:.4g})"
    if any(c.level for c in (*closed, high) if c is not None) and math.isnan(open_loop.as_rate):
        open_loop = check_mode(A, C, "the agents' own dynamics")
    return _finish(open_loop, closed, high, where, _open_loop_text(open_loop), horizon, notes)


def _finish(open_loop, closed, high, where, cause, horizon, notes) -> TailReport:
    """Split the verdicts into warnings (log-gap over the horizon ≥ MIN_LOG_GAP) and notes."""
    def strong(c):
        return c is not None and c.level is not None and c.gap * horizon >= MIN_LOG_GAP

    notes = list(notes)
    for c in (*closed, high):
        if c is not None and c.level is not None and not strong(c):
            notes.append(f"{c.where}: {c.level} verdict, but mild over the horizon (log-gap "
                         f"{c.gap * horizon:.2g} < {MIN_LOG_GAP:g} at T = {horizon:g})")
    loud = tuple(c for c in closed if strong(c))
    warnings = _warnings(loud, high if strong(high) else None, where, cause, horizon)
    levels = {c.level for c in (*loud, high) if strong(c)}
    level = "lottery" if "lottery" in levels else ("interval" if levels else None)
    return TailReport(open_loop, tuple(closed), high, warnings, tuple(notes), level)


def _warnings(closed, high, where, cause, horizon) -> tuple[str, ...]:
    out = []
    for level in ("lottery", "interval"):
        hit = [c for c in closed if c.level == level]
        if not hit:
            continue
        modes = ", ".join(c.where for c in hit[:4]) + (", …" if len(hit) > 4 else "")
        worst = max(hit, key=lambda c: c.ms_rate if level == "lottery" else c.fourth_rate)
        prefix = f"analytic: {where}, the disagreement mode{'s' if len(hit) > 1 else ''} " \
                 f"of {modes}" if hit[0].where.startswith("λ") else f"analytic: {where}"
        by_t = f" (by T = {horizon:g}, a factor of about e^{worst.gap * horizon:.3g})"
        if level == "lottery":
            out.append(f"{prefix}: E|ϑ|² grows (rate {worst.ms_rate:.4g}) while almost every "
                       f"path decays (rate {worst.as_rate:.4g}){by_t}; every mean of a squared "
                       f"error and its interval are set by rare paths, whatever the sample shows"
                       f"{cause}")
        else:
            out.append(f"{prefix}: E|ϑ|² decays (rate {worst.ms_rate:.4g}) but the variance of "
                       f"|ϑ|² grows (E|ϑ|⁴ rate {worst.fourth_rate:.4g}) while paths decay"
                       f"{by_t}; the "
                       f"mean-square curves are set by rare paths and their 95 % intervals are "
                       f"not to be trusted, whatever the sample shows{cause}")
    if high is not None and high.level is not None:
        what = ("E|ϑ|² grows while almost every path decays" if high.level == "lottery"
                else "the variance of |ϑ|² grows while paths decay")
        out.append(f"analytic: in the high-gain limit (the dynamics on ker K that the feedback "
                   f"cannot reach) {what}: this stays so however large the gains grow")
    return tuple(out)


def analyze_tails(scenario, K: np.ndarray | None = None) -> TailReport:
    """The analytic heavy-tail verdict on ``scenario`` (``K`` defaults to its protocol gains).

    Cheap and cached on (A, B, noise_scale·C, K, graph, starting coupling, protocol, noise, T).
    """
    if K is None:
        from ._gains import protocol_gains

        K = protocol_gains(scenario).K
    A = np.ascontiguousarray(scenario.A, float)
    B = np.ascontiguousarray(scenario.B, float)
    C = np.ascontiguousarray(scenario.noise_matrix, float)
    K = np.ascontiguousarray(K, float)
    n, m = B.shape
    N = scenario.n_agents
    W_b = b""
    if N <= DENSE_EIG_LIMIT:
        import scipy.sparse as sp

        W = scenario.adjacency
        W_b = np.ascontiguousarray(W.toarray() if sp.issparse(W) else W, float).tobytes()
    if not W_b:
        return _report(A, B, C, K, scenario.adjacency, minimal_coupling(scenario),
                       scenario.protocol, scenario.noise, float(scenario.T))
    return _cached_report(A.tobytes(), B.tobytes(), C.tobytes(), K.tobytes(), W_b, n, m, N,
                          minimal_coupling(scenario), scenario.protocol, scenario.noise,
                          float(scenario.T))


def tail_warnings(scenario, K: np.ndarray | None = None) -> tuple[str, ...]:
    """The plain-language analytic warnings of ``scenario`` (empty when there is none)."""
    return analyze_tails(scenario, K).warnings
