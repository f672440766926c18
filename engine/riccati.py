"""The stochastic algebraic Riccati equation (SARE) of the paper.

For dx = (Ax + Bu) dt + Cx dw (one scalar Wiener process w) the paper designs its gains from the
symmetric positive definite, stabilizing solution P of

    AᵀP + PA − PBBᵀP + CᵀPC + I = 0,

which exists (and is unique) iff the system is mean-square stabilizable (Rami and Zhou, 2000).

Two solvers, listed in :data:`SARE_METHODS`:

``"newton"`` (default)
    Newton–Kleinman: for a gain K solve the generalized Lyapunov equation
    (A − BK)ᵀP + P(A − BK) + CᵀPC + I + KᵀK = 0 exactly in Kronecker (vec) form, restricted to
    symmetric P (n(n+1)/2 unknowns), set K = BᵀP, repeat. The stabilizing initial gain comes from
    a continuation in the noise: C is scaled by s from 0 (the deterministic CARE, solved by
    SciPy) to 1, each stage starting from the previous stage's gain, which is mean-square
    stabilizing up to a computable noise scale. Residual-correction steps polish the result.
``"fixed_point"``
    P_{k+1} = CARE(A, B, Q = I + CᵀP_kC, R = I) from P_0 = CARE(A, B, I, I): a monotonically
    increasing sequence, linearly convergent; slow near the stabilizability boundary.

Every failure is a :class:`~engine.errors.SareError`, never a ``LinAlgError``, and no solution is
returned unless P is SPD, has a small residual and A − BBᵀP is mean-square stable with C.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass
from typing import NoReturn

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from . import _validate
from .errors import SareError, SareInputError

__all__ = [
    "SARE_METHODS",
    "SareSolution",
    "is_mean_square_stable",
    "sare_residual",
    "solve_sare",
]

Matrix = NDArray[np.float64]

#: The SARE solvers by name, with a one-line description (for user interfaces).
SARE_METHODS: dict[str, str] = {
    "newton": "Newton–Kleinman (Kronecker-form Lyapunov solves) with continuation in the noise",
    "fixed_point": "Fixed point P ← CARE(A, B, I + CᵀPC, I); monotone, linearly convergent",
}

#: Default iteration budgets (``max_iter=None``): total Newton steps over all continuation
#: stages, or fixed-point steps (linear convergence can need thousands near the boundary).
_DEFAULT_MAX_ITER = {"newton": 500, "fixed_point": 10_000}
#: A returned solution must have at most this relative residual (or ``tol``, if larger).
_ACCEPT_RESIDUAL = 1e-8
#: Newton steps allowed within one continuation stage.
_STAGE_MAX_ITER = 40
#: Relative change of P at which an intermediate continuation stage stops (it only has to
#: supply a stabilizing gain; the last stage, at s = 1, is solved to ``tol``).
_STAGE_TOL = 1e-2
#: Fraction of the distance to the largest noise scale that the current gain still stabilizes
#: taken by the next continuation stage.
_STAGE_FRACTION = 0.9
#: The stabilizing solution blows up at the boundary of mean-square stabilizability. The
#: continuation gives up when ‖P‖_F exceeds this multiple of max(1, ‖P_CARE‖_F) (the Lyapunov
#: solves have no correct digits left) ...
_BLOWUP = 1e13
#: ... or when a stage breaks down after ‖P‖_F has grown by this factor ...
_BREAKDOWN_GROWTH = 1e6
#: ... or when the step would be smaller than this (no progress).
_MIN_SCALE_GAP = 1e-12
#: The fixed point is declared divergent once ‖P_k‖ exceeds this multiple of max(1, ‖P_0‖) ...
_FIXED_POINT_BLOWUP = 1e14
#: ... and asks the Newton continuation early after this many steps of growing change, once
#: ‖P_k‖ ≥ ``_GROWTH_NORM``·max(1, ‖P_0‖).
_GROWTH_STEPS = 10
_GROWTH_NORM = 1e3


@dataclass(frozen=True)
class SareSolution:
    """Solution of AᵀP + PA − PBBᵀP + CᵀPC + I = 0.

    Attributes
    ----------
    P : ndarray, shape (n, n)
        The symmetric positive definite, stabilizing solution (exactly symmetric).
    residual : float
        Relative Frobenius residual, see :func:`sare_residual`.
    iterations : int
        ``"newton"``: Lyapunov solves over all continuation stages, including the final
        correction steps. ``"fixed_point"``: CARE solves after P_0.
    method : str
        The solver used, a key of :data:`SARE_METHODS`.
    """

    P: Matrix
    residual: float
    iterations: int
    method: str


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def _check_stabilizable(A: Matrix, B: Matrix) -> None:
    """PBH test on the eigenvalues of A with Re λ ≥ 0; raise SareError naming a bad mode."""
    n = A.shape[0]
    scale = max(1.0, float(np.linalg.norm(np.hstack([A, B]), 2)))
    try:
        eigenvalues = scipy.linalg.eigvals(A)
    except (np.linalg.LinAlgError, ValueError) as exc:  # pragma: no cover - finite input
        raise SareError(f"eigenvalues of `A` could not be computed ({exc})") from None
    for lam in eigenvalues:
        if lam.real < -1e-12 * scale:
            continue
        pencil = np.hstack([A - lam * np.eye(n), B.astype(complex)])
        sigma_min = float(scipy.linalg.svdvals(pencil)[-1])
        if sigma_min <= 1e-10 * (scale + abs(lam)):
            raise SareError(
                f"(A, B) is not stabilizable: the mode λ = {_format_eigenvalue(lam)} of `A` "
                f"(Re λ ≥ 0) is uncontrollable from `B` (PBH test: σmin([A − λI, B]) = "
                f"{sigma_min:.3g}); no feedback stabilizes it, so the SARE has no stabilizing "
                "solution"
            )


def _format_eigenvalue(lam: complex) -> str:
    if abs(lam.imag) <= 1e-12 * max(1.0, abs(lam)):
        return f"{lam.real:.6g}"
    return f"{lam.real:.6g}{lam.imag:+.6g}j"


# --------------------------------------------------------------------------------------------
# Building blocks
# --------------------------------------------------------------------------------------------


def _residual(A: Matrix, B: Matrix, C: Matrix, P: Matrix) -> tuple[Matrix, float]:
    """Residual matrix R(P) and its relative Frobenius norm."""
    n = A.shape[0]
    AtP = A.T @ P
    PA = P @ A
    PB = P @ B
    PBBtP = PB @ PB.T
    CtPC = C.T @ P @ C
    R = AtP + PA - PBBtP + CtPC + np.eye(n)
    scale = (
        np.linalg.norm(AtP)
        + np.linalg.norm(PA)
        + np.linalg.norm(PBBtP)
        + np.linalg.norm(CtPC)
        + math.sqrt(n)
    )
    return R, float(np.linalg.norm(R) / scale)


@functools.lru_cache(maxsize=32)
def _symmetric_basis(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
    """Index vectors of the symmetric (vech) coordinates of n×n matrices, column-major vec.

    For the pairs (i, j) with i ≥ j: ``lower`` = i + jn and ``upper`` = j + in. vech(X) =
    vec(X)[lower] and, for symmetric X, vec(X) = Σ_k vech(X)_k (e_lower[k] + e_upper[k]) (one
    term on the diagonal). ``diagonal`` marks the pairs with i = j.
    """
    j, i = np.triu_indices(n)  # j ≤ i  ⇔  pairs (i, j) with i ≥ j
    lower = i + j * n
    upper = j + i * n
    diagonal = (i == j).astype(np.intp)
    for a in (lower, upper, diagonal):
        a.flags.writeable = False
    return lower, upper, diagonal


def _on_symmetric(op: Matrix, n: int) -> Matrix:
    """Restriction to symmetric matrices (in vech coordinates) of a Kronecker-form operator
    that maps symmetric matrices to symmetric matrices."""
    lower, upper, diagonal = _symmetric_basis(n)
    rows = op[lower]
    return rows[:, lower] + rows[:, upper] * (1 - diagonal)


def _lyapunov_matrix(Acl: Matrix, C: Matrix) -> Matrix:
    """Matrix of X ↦ AclᵀX + XAcl + CᵀXC on vech(X), X symmetric (n(n+1)/2 unknowns).

    The restriction of the Kronecker matrix I⊗Aclᵀ + Aclᵀ⊗I + Cᵀ⊗Cᵀ (acting on vec(X),
    column-major) to symmetric X, which it maps to symmetric matrices.
    """
    n = Acl.shape[0]
    eye = np.eye(n)
    return _on_symmetric(np.kron(eye, Acl.T) + np.kron(Acl.T, eye) + np.kron(C.T, C.T), n)


def _solve_lyapunov(Acl: Matrix, C: Matrix, Q: Matrix) -> Matrix:
    """Solve AclᵀX + XAcl + CᵀXC + Q = 0 (Q symmetric) exactly in Kronecker form.

    Raises ``np.linalg.LinAlgError`` on a singular operator or a non-finite solution; the
    callers translate it.
    """
    n = Acl.shape[0]
    lower, upper, _ = _symmetric_basis(n)
    Qs = 0.5 * (Q + Q.T)
    x = np.linalg.solve(_lyapunov_matrix(Acl, C), -Qs.reshape(-1, order="F")[lower])
    if not np.all(np.isfinite(x)):
        raise np.linalg.LinAlgError("non-finite solution of the Lyapunov equation")
    X = np.empty(n * n)
    X[lower] = x
    X[upper] = x
    return X.reshape((n, n), order="F")


def _ms_abscissa(Acl: Matrix, C: Matrix) -> float:
    """Spectral abscissa of I⊗Acl + Acl⊗I + C⊗C (generator of the second moment).

    Computed on symmetric matrices (n(n+1)/2 unknowns): the operator preserves the real
    symmetric and skew-symmetric parts, and its complexification preserves the Hermitian
    matrices, on which it is resolvent positive, so its abscissa is attained at a real
    symmetric (positive semidefinite) eigenvector. Same result as the full Kronecker matrix.
    """
    n = Acl.shape[0]
    eye = np.eye(n)
    op = np.kron(eye, Acl) + np.kron(Acl, eye) + np.kron(C, C)
    return float(np.max(np.linalg.eigvals(_on_symmetric(op, n)).real))


def _noise_margin(Acl: Matrix, C: Matrix) -> float:
    """Supremum of the noise scales s for which (Acl, sC) is mean-square stable.

    With L = I⊗Acl + Acl⊗I Hurwitz, L + s²(C⊗C) is Hurwitz iff s²ρ(L⁻¹(C⊗C)) < 1 (L is resolvent
    positive and C⊗C positive). Returns 0 when Acl is not Hurwitz, ``inf`` when C = 0.
    """
    if np.max(np.linalg.eigvals(Acl).real) >= -1e-12 * max(1.0, float(np.linalg.norm(Acl))):
        return 0.0  # not (robustly) Hurwitz
    n = Acl.shape[0]
    eye = np.eye(n)
    L = _on_symmetric(np.kron(eye, Acl) + np.kron(Acl, eye), n)
    try:
        M = np.linalg.solve(L, _on_symmetric(np.kron(C, C), n))
    except np.linalg.LinAlgError:
        return 0.0
    rho = float(np.max(np.abs(np.linalg.eigvals(M))))
    return math.inf if rho == 0.0 else 1.0 / math.sqrt(rho)


def _care(A: Matrix, B: Matrix, Q: Matrix) -> Matrix:
    """Stabilizing solution of AᵀP + PA − PBBᵀP + Q = 0 (Q ≻ 0), symmetrised.

    SciPy's solver, with and without balancing (the balanced one can return a wrong P without
    warning when the data hold tiny entries, e.g. 1e-143), each polished by up to three
    Newton–Kleinman steps (Bartels–Stewart Lyapunov solves) while the residual drops; the
    candidate with the smallest residual whose P is SPD and stabilizing is returned. Raises
    ``np.linalg.LinAlgError`` when there is none.
    """
    R = np.eye(B.shape[1])
    best: Matrix | None = None
    best_res = math.inf
    for balanced in (True, False):
        # Ill-conditioned data may warn inside SciPy; every candidate is checked here.
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
            warnings.simplefilter("ignore", RuntimeWarning)
            try:
                P = scipy.linalg.solve_continuous_are(A, B, Q, R, balanced=balanced)
            except (np.linalg.LinAlgError, ValueError):
                continue
            if not np.all(np.isfinite(P)):
                continue
            P = 0.5 * (P + P.T)
            res = _care_residual(A, B, Q, P)
            for _ in range(3):
                if res <= 1e-13:
                    break
                PB = P @ B
                residual = A.T @ P + P @ A - PB @ PB.T + Q
                try:
                    X = scipy.linalg.solve_continuous_lyapunov((A - B @ PB.T).T, -residual)
                except (np.linalg.LinAlgError, ValueError):
                    break
                P_new = P + 0.5 * (X + X.T)
                res_new = _care_residual(A, B, Q, P_new)
                if not res_new < res:
                    break
                P, res = P_new, res_new
        stabilizing = np.max(np.linalg.eigvals(A - B @ (B.T @ P)).real) < 0
        if res < best_res and stabilizing and _is_positive_definite(P):
            best, best_res = P, res
        if best_res <= 1e-13:
            break
    if best is None:
        raise np.linalg.LinAlgError("SciPy's CARE solver gave no stabilizing SPD solution")
    return best


def _care_residual(A: Matrix, B: Matrix, Q: Matrix, P: Matrix) -> float:
    """Relative Frobenius residual of P in AᵀP + PA − PBBᵀP + Q = 0 (inf if not finite)."""
    PB = P @ B
    AtP = A.T @ P
    residual = AtP + AtP.T - PB @ PB.T + Q
    scale = 2 * np.linalg.norm(AtP) + np.linalg.norm(PB @ PB.T) + np.linalg.norm(Q)
    value = float(np.linalg.norm(residual) / scale)
    return value if math.isfinite(value) else math.inf


def _is_positive_definite(P: Matrix) -> bool:
    return bool(np.linalg.eigvalsh(P)[0] > 0.0)


class _StageFailure(Exception):
    """A Newton stage broke down (internal; triggers a smaller continuation step)."""

    def __init__(self, steps: int):
        super().__init__(steps)
        self.steps = steps


# --------------------------------------------------------------------------------------------
# Newton–Kleinman with continuation in the noise
# --------------------------------------------------------------------------------------------


def _newton_stage(
    A: Matrix, B: Matrix, Cs: Matrix, K: Matrix, budget: int, tol: float
) -> tuple[Matrix, int, bool]:
    """Newton–Kleinman from the gain K for the noise Cs.

    Stops when the relative change of P is ≤ tol, or when the residual has not improved for
    three steps (the rounding floor of an ill-conditioned equation); returns the iterate with
    the smallest residual as (P, steps, converged), converged meaning change ≤ tol or a floor
    at most ``_ACCEPT_RESIDUAL``. Raises _StageFailure when a Lyapunov solve breaks down or gives
    a P that is not positive definite (K was not stabilizing).
    """
    eye = np.eye(A.shape[0])
    P_old: Matrix | None = None
    best_P, best_res, stalled = eye, math.inf, 0
    for step in range(1, budget + 1):
        try:
            P = _solve_lyapunov(A - B @ K, Cs, eye + K.T @ K)
        except (np.linalg.LinAlgError, ValueError):
            raise _StageFailure(step) from None
        if not _is_positive_definite(P):
            raise _StageFailure(step)
        K = B.T @ P
        res = _residual(A, B, Cs, P)[1]
        if res < best_res:
            best_P, best_res, stalled = P, res, 0
        else:
            stalled += 1
        if P_old is not None and np.linalg.norm(P - P_old) <= tol * np.linalg.norm(P):
            return P, step, True
        if stalled >= 3:
            return best_P, step, best_res <= _ACCEPT_RESIDUAL
        P_old = P
    return best_P, budget, False


def _not_ms_stabilizable(s: float, P: Matrix, s_max: float) -> SareError:
    return SareError(
        "(A, B, C) is not mean-square stabilizable: with the noise C scaled by s, the "
        f"stabilizing SARE solution blows up as s approaches ≈ {s_max:.4g} < 1 and ceases to "
        f"exist there (solved up to s = {s:.6g}, where ‖P‖_F = {np.linalg.norm(P):.3g}); the "
        f"noise must be scaled below ≈ {s_max:.4g} for a solution to exist"
    )


def _continuation(A: Matrix, B: Matrix, C: Matrix, tol: float, max_iter: int) -> tuple[Matrix, int]:
    """Solve the SARE with noise sC for s from 0 to 1; returns (P at s = 1, Newton steps).

    Stage s → s' starts Newton–Kleinman from the gain K of stage s, which is mean-square
    stabilizing for all scales below s_max(K) (:func:`_noise_margin`); s' goes a fixed fraction
    of the way to s_max(K), or to 1. Intermediate stages are solved loosely (they only supply a
    gain), the last one to ``tol``; a breakdown halves the step. The solution blows up at the
    boundary of mean-square stabilizability: a blow-up (or a breakdown once P has grown by
    orders of magnitude) before s = 1 is reported as "not mean-square stabilizable".
    """
    n = A.shape[0]
    try:
        P = _care(A, B, np.eye(n))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SareError("the deterministic Riccati equation (C = 0) failed although (A, B) "
                        "passed the stabilizability test, so it is too ill-conditioned "
                        f"for SciPy's CARE solver: {exc}") from None
    norm0 = max(1.0, float(np.linalg.norm(P)))
    s = 0.0
    s_max = _noise_margin(A - B @ (B.T @ P), C)
    used = 0
    while True:
        K = B.T @ P
        target = 1.0 if s_max == math.inf else min(1.0, s + _STAGE_FRACTION * (s_max - s))
        while True:
            final = target == 1.0
            budget = min(_STAGE_MAX_ITER, max_iter - used)
            if budget <= 0:
                raise SareError(
                    f"Newton continuation did not reach noise scale 1 within max_iter={max_iter} "
                    f"iterations (reached s = {s:.6g}, where ‖P‖_F = {np.linalg.norm(P):.3g}); "
                    "the system may be close to the boundary of mean-square stabilizability; "
                    "increase `max_iter`"
                )
            accepted = False
            try:
                P_new, steps, converged = _newton_stage(
                    A, B, target * C, K, budget, tol if final else _STAGE_TOL
                )
            except _StageFailure as failure:
                used += failure.steps
            else:
                used += steps
                if final and converged:
                    return P_new, used
                if not final:
                    s_max_new = _noise_margin(A - B @ (B.T @ P_new), C)
                    accepted = s_max_new > target
            if accepted:
                break
            # Breakdown, or a gain that does not stabilize beyond the stage: a smaller step,
            # unless P has blown up or the step has become negligible.
            target = s + 0.5 * (target - s)
            if np.linalg.norm(P) > _BREAKDOWN_GROWTH * norm0 or target - s <= _MIN_SCALE_GAP:
                if s_max > 1.0:
                    # The current gain certifies mean-square stabilizability: numerical failure.
                    raise SareError(
                        "(A, B, C) is mean-square stabilizable (the gain reached at noise scale "
                        f"s = {s:.6g} stabilizes it), but Newton–Kleinman failed beyond that "
                        f"scale: the SARE is too ill-conditioned (‖P‖_F ≈ "
                        f"{np.linalg.norm(P):.3g}); try method='fixed_point'"
                    )
                raise _not_ms_stabilizable(s, P, s_max)
        s, P, s_max = target, P_new, s_max_new
        if np.linalg.norm(P) > _BLOWUP * norm0 and s_max <= 1.0:
            raise _not_ms_stabilizable(s, P, s_max)


def _refine(A: Matrix, B: Matrix, C: Matrix, P: Matrix, steps: int = 3) -> tuple[Matrix, int]:
    """Residual-correction Newton steps L_P(X) = −R(P), kept only while the residual drops."""
    R, res = _residual(A, B, C, P)
    done = 0
    for _ in range(steps):
        if res <= 1e-15:
            break
        try:
            X = _solve_lyapunov(A - B @ (B.T @ P), C, R)
        except (np.linalg.LinAlgError, ValueError):
            break
        done += 1
        P_new = P + X
        R_new, res_new = _residual(A, B, C, P_new)
        if not res_new < res:
            break
        P, R, res = P_new, R_new, res_new
    return P, done


# --------------------------------------------------------------------------------------------
# Fixed point
# --------------------------------------------------------------------------------------------


def _fixed_point(A: Matrix, B: Matrix, C: Matrix, tol: float, max_iter: int) -> tuple[Matrix, int]:
    """P_{k+1} = CARE(A, B, I + CᵀP_kC, I) from P_0 = CARE(A, B, I, I); returns (P, k).

    The iterates increase monotonically; they converge iff a solution exists, and grow without
    bound otherwise. Divergence is declared when ‖P_k‖ exceeds ``_FIXED_POINT_BLOWUP``·‖P_0‖ or
    a CARE solve fails. Sustained growth (the change growing for ``_GROWTH_STEPS`` steps once
    ‖P_k‖ ≥ ``_GROWTH_NORM``·‖P_0‖) is ambiguous (a convergent sequence can grow
    geometrically for a while); it triggers one early diagnosis by the Newton continuation,
    and the iteration goes on unless that finds no solution.
    """
    n = A.shape[0]
    eye = np.eye(n)
    try:
        P = _care(A, B, eye)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SareError("the deterministic Riccati equation (C = 0) failed although (A, B) "
                        "passed the stabilizability test, so it is too ill-conditioned "
                        f"for SciPy's CARE solver: {exc}") from None
    norm0 = max(1.0, float(np.linalg.norm(P)))
    delta_old = math.inf
    rate = math.nan
    growing = 0
    diagnosed = False
    for k in range(1, max_iter + 1):
        try:
            P_new = _care(A, B, eye + C.T @ P @ C)
        except (np.linalg.LinAlgError, ValueError):
            _raise_fixed_point_divergence(A, B, C, tol, P, k, "a CARE solve failed")
        norm = float(np.linalg.norm(P_new))
        if norm > _FIXED_POINT_BLOWUP * norm0:
            _raise_fixed_point_divergence(A, B, C, tol, P_new, k, "no convergence")
        delta = float(np.linalg.norm(P_new - P))
        P = P_new
        rate = delta / delta_old if delta_old > 0 else 0.0
        delta_old = delta
        if delta <= tol * norm:
            return P, k
        # Error estimate of a linearly convergent sequence: ‖P_k − P*‖ ≈ Δ_k ρ/(1 − ρ).
        if k >= 3 and rate < 1.0 and delta * rate / (1.0 - rate) <= tol * norm:
            return P, k
        growing = growing + 1 if rate >= 1.0 else 0
        if not diagnosed and growing >= _GROWTH_STEPS and norm >= _GROWTH_NORM * norm0:
            diagnosed = True
            diagnosis = _newton_diagnosis(A, B, C, tol)
            if diagnosis is not None:
                raise SareError(
                    f"fixed-point iteration diverging (‖P‖_F grew to {norm:.3g}, its change "
                    f"growing for {growing} iterations): {diagnosis}"
                )
    raise SareError(
        f"fixed-point iteration did not converge within max_iter={max_iter} iterations "
        f"(last ratio of successive changes ≈ {rate:.4g}; ‖P‖_F = {np.linalg.norm(P):.3g}); "
        "increase `max_iter` or use method='newton'"
    )


def _newton_diagnosis(A: Matrix, B: Matrix, C: Matrix, tol: float) -> SareError | None:
    """The Newton continuation's error for (A, B, C), or None if it finds a solution."""
    try:
        _continuation(A, B, C, tol, _DEFAULT_MAX_ITER["newton"])
    except SareError as exc:
        return exc
    return None


def _raise_fixed_point_divergence(
    A: Matrix, B: Matrix, C: Matrix, tol: float, P: Matrix, k: int, reason: str
) -> NoReturn:
    """Raise SareError for a fixed point that grew without converging, locating the noise scale
    at which the solution ceases to exist with the Newton continuation."""
    head = (
        f"fixed-point iteration diverged (‖P‖_F grew to {np.linalg.norm(P):.3g} after {k} "
        f"iterations; {reason})"
    )
    diagnosis = _newton_diagnosis(A, B, C, tol)
    if diagnosis is not None:
        raise SareError(f"{head}: {diagnosis}")
    raise SareError(
        f"{head}, although a stabilizing solution exists (method='newton' finds it); "
        "use method='newton'"
    )


# --------------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------------


def sare_residual(A: ArrayLike, B: ArrayLike, C: ArrayLike, P: ArrayLike) -> float:
    """Relative Frobenius residual of P in the SARE.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    C : array_like, shape (n, n)
    P : array_like, shape (n, n)
        Used as given (not symmetrised).

    Returns
    -------
    float
        ‖R(P)‖_F / (‖AᵀP‖_F + ‖PA‖_F + ‖PBBᵀP‖_F + ‖CᵀPC‖_F + ‖I‖_F) with
        R(P) = AᵀP + PA − PBBᵀP + CᵀPC + I.
    """
    A, B, C = _validate.system(A, B, C, error=SareInputError)
    P = _validate.square_matrix("P", P, A.shape[0], of="A", error=SareInputError)
    return _residual(A, B, C, P)[1]


def is_mean_square_stable(Acl: ArrayLike, C: ArrayLike) -> bool:
    """Whether dx = Acl x dt + C x dw is mean-square (exponentially) stable.

    Parameters
    ----------
    Acl : array_like, shape (n, n)
        Drift matrix (e.g. the closed loop A − BBᵀP).
    C : array_like, shape (n, n)
        Diffusion matrix.

    Returns
    -------
    bool
        True iff I⊗Acl + Acl⊗I + C⊗C is Hurwitz (every eigenvalue has Re < 0).
    """
    Acl = _validate.square_matrix("Acl", Acl, error=SareInputError)
    C = _validate.square_matrix("C", C, Acl.shape[0], of="Acl", error=SareInputError)
    return _ms_abscissa(Acl, C) < 0.0


def solve_sare(
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike,
    *,
    method: str = "newton",
    tol: float = 1e-12,
    max_iter: int | None = None,
) -> SareSolution:
    """Solve AᵀP + PA − PBBᵀP + CᵀPC + I = 0 for the stabilizing SPD solution P.

    Parameters
    ----------
    A : array_like, shape (n, n)
        Drift matrix of dx = (Ax + Bu) dt + Cx dw.
    B : array_like, shape (n, m)
        Input matrix.
    C : array_like, shape (n, n)
        Diffusion matrix (one scalar Wiener process).
    method : {"newton", "fixed_point"}
        Solver, see :data:`SARE_METHODS`.
    tol : float
        Relative tolerance on the change of P between iterations (``"fixed_point"``: on the
        estimated distance to the limit).
    max_iter : int, optional
        Iteration budget: total Newton steps over all continuation stages (default 500), or
        fixed-point steps (default 10 000; the paper's example needs about 400).

    Returns
    -------
    SareSolution
        ``P`` (n×n, SPD, symmetric), ``residual``, ``iterations``, ``method``.

    Raises
    ------
    SareError
        Malformed input (the message names the matrix); (A, B) not stabilizable (names the
        uncontrollable mode); (A, B, C) not mean-square stabilizable (names the noise scale at
        which the solution ceases to exist); or a solver failure. The returned P is always SPD,
        has residual ≤ max(1e-8, tol) and makes A − BBᵀP mean-square stable with C.
    """
    if method not in SARE_METHODS:
        raise SareInputError("method", f"must be one of {sorted(SARE_METHODS)}, "
                                       f"found {method!r}")
    if isinstance(tol, bool) or not isinstance(tol, (int, float, np.floating, np.integer)):
        raise SareInputError("tol", f"must be a positive number, found {tol!r}")
    if not (math.isfinite(tol) and tol > 0):
        raise SareInputError("tol", f"must be a positive finite number, found {tol!r}")
    if max_iter is None:
        max_iter = _DEFAULT_MAX_ITER[method]
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise SareInputError("max_iter", f"must be a positive integer, found {max_iter!r}")
    max_iter = int(max_iter)
    A, B, C = _validate.system(A, B, C, error=SareInputError)
    _check_stabilizable(A, B)

    if method == "newton":
        P, iterations = _continuation(A, B, C, tol, max_iter)
        P, extra = _refine(A, B, C, P)
        iterations += extra
    else:
        P, iterations = _fixed_point(A, B, C, tol, max_iter)
    P = 0.5 * (P + P.T)
    return _checked_solution(A, B, C, P, iterations, method, tol)


def _checked_solution(
    A: Matrix, B: Matrix, C: Matrix, P: Matrix, iterations: int, method: str, tol: float
) -> SareSolution:
    """Refuse any P that is not SPD, not accurate, or not mean-square stabilizing."""
    lam_min = float(np.linalg.eigvalsh(P)[0])
    if not lam_min > 0.0:
        raise SareError(
            f"the {method} solver produced a P that is not positive definite (λmin = {lam_min:.3g})"
        )
    residual = _residual(A, B, C, P)[1]
    if not residual <= max(_ACCEPT_RESIDUAL, tol):
        raise SareError(
            f"the {method} solver reached only a relative residual of {residual:.3g} "
            f"(required ≤ {max(_ACCEPT_RESIDUAL, tol):.1g})"
        )
    abscissa = _ms_abscissa(A - B @ (B.T @ P), C)
    if not abscissa < 0.0:
        raise SareError(
            f"the {method} solver produced a P whose closed loop A − BBᵀP is not mean-square "
            f"stable with C (spectral abscissa of I⊗Acl + Acl⊗I + C⊗C = {abscissa:.3g})"
        )
    return SareSolution(P=P, residual=residual, iterations=int(iterations), method=method)
