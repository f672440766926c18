"""Tests of engine.riccati against references that do not use the solver.

References: the scalar closed form, decoupled closed forms, SciPy's deterministic CARE, a full
Kronecker-product mean-square stability test written here, and the second-moment ODE integrated
with ``scipy.integrate.solve_ivp``.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest
import scipy.linalg
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.integrate import solve_ivp

from engine.errors import EngineError, SareError
from engine.paper import PAPER_A, PAPER_B, PAPER_C, PRINTED_GAMMA, PRINTED_K, PRINTED_P
from engine.riccati import (
    SARE_METHODS,
    SareSolution,
    is_mean_square_stable,
    sare_residual,
    solve_sare,
)

METHODS = ("newton", "fixed_point")


# ---------------------------------------------------------------------------------------------
# Independent references
# ---------------------------------------------------------------------------------------------


def riccati_matrix(A, B, C, P):
    """R(P) = AᵀP + PA − PBBᵀP + CᵀPC + I, written out directly."""
    return A.T @ P + P @ A - P @ B @ B.T @ P + C.T @ P @ C + np.eye(A.shape[0])


def kron_ms_abscissa(Acl, C):
    """Spectral abscissa of the full n²×n² matrix I⊗Acl + Acl⊗I + C⊗C."""
    eye = np.eye(Acl.shape[0])
    op = np.kron(eye, Acl) + np.kron(Acl, eye) + np.kron(C, C)
    return float(np.max(np.linalg.eigvals(op).real))


def sym_ms_abscissa(Acl, C):
    """The same abscissa from the operator X ↦ AclX + XAclᵀ + CXCᵀ on symmetric matrices,
    assembled by applying it to the basis E_ij + E_ji (i ≤ j): n(n+1)/2 unknowns, cheaper
    for n = 20. Agreement with the full Kronecker matrix is tested below."""
    n = Acl.shape[0]
    iu = np.triu_indices(n)
    columns = []
    for i, j in zip(*iu, strict=True):
        E = np.zeros((n, n))
        E[i, j] = E[j, i] = 1.0
        columns.append((Acl @ E + E @ Acl.T + C @ E @ C.T)[iu])
    return float(np.max(np.linalg.eigvals(np.array(columns).T).real))


def care_gain(A, B, q=1.0):
    """Gain BᵀP of SciPy's deterministic CARE with Q = qI, R = I."""
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")  # degenerate random draws; failures are handled
        P = scipy.linalg.solve_continuous_are(A, B, q * np.eye(A.shape[0]), np.eye(B.shape[1]))
    return B.T @ P


def scalar_sare(a, b, c):
    """Positive root of 2aP − b²P² + c²P + 1 = 0 (b ≠ 0), or −1/(2a + c²) for b = 0."""
    h = 2 * a + c * c
    if b == 0:
        return -1.0 / h
    return (h + math.sqrt(h * h + 4 * b * b)) / (2 * b * b)


def relative_difference(X, Y):
    return float(np.linalg.norm(X - Y) / np.linalg.norm(Y))


def agreement_tolerance(A, B, C, P, base=1e-9):
    """How closely two accurate solvers can agree: base + 1e-14·κ, with κ the condition number
    of the closed-loop operator X ↦ AclᵀX + XAcl + CᵀXC (full Kronecker matrix) at P."""
    Acl = A - B @ B.T @ P
    eye = np.eye(A.shape[0])
    L = np.kron(eye, Acl.T) + np.kron(Acl.T, eye) + np.kron(C.T, C.T)
    return base + 1e-14 * float(np.linalg.cond(L))


def assert_valid_solution(sol, A, B, C, residual_bound=1e-10, abscissa=kron_ms_abscissa):
    """Checks that do not trust the solver: symmetry, SPD, residual, m.s. stable closed loop."""
    P = sol.P
    assert P.shape == A.shape
    np.testing.assert_array_equal(P, P.T)
    assert np.linalg.eigvalsh(P)[0] > 0
    R = riccati_matrix(A, B, C, P)
    scale = (
        np.linalg.norm(A.T @ P)
        + np.linalg.norm(P @ A)
        + np.linalg.norm(P @ B @ B.T @ P)
        + np.linalg.norm(C.T @ P @ C)
        + math.sqrt(A.shape[0])
    )
    assert np.linalg.norm(R) / scale <= residual_bound
    assert 0 <= sol.residual <= residual_bound
    assert abscissa(A - B @ B.T @ P, C) < 0


# ---------------------------------------------------------------------------------------------
# The paper's example
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def paper_solutions():
    return {m: solve_sare(PAPER_A, PAPER_B, PAPER_C, method=m) for m in METHODS}


def test_paper_example_needs_the_noise_continuation():
    # The deterministic CARE gain does not mean-square stabilize the paper's system, so the
    # Newton solver cannot start from it at full noise.
    K0 = care_gain(PAPER_A, PAPER_B)
    assert kron_ms_abscissa(PAPER_A - PAPER_B @ K0, PAPER_C) > 0


@pytest.mark.parametrize("method", METHODS)
def test_paper_example_residual(paper_solutions, method):
    sol = paper_solutions[method]
    assert isinstance(sol, SareSolution)
    assert sol.method == method
    assert sol.iterations >= 1
    assert_valid_solution(sol, PAPER_A, PAPER_B, PAPER_C, residual_bound=1e-10)


def test_paper_example_methods_agree(paper_solutions):
    P_newton = paper_solutions["newton"].P
    P_fixed = paper_solutions["fixed_point"].P
    assert relative_difference(P_fixed, P_newton) <= 1e-9


def test_paper_printed_P_does_not_solve_the_sare(paper_solutions):
    P = paper_solutions["newton"].P
    # Ours is a solution, the printed one is not: its (2,2) residual is about 2.22.
    assert sare_residual(PAPER_A, PAPER_B, PAPER_C, P) <= 1e-10
    assert sare_residual(PAPER_A, PAPER_B, PAPER_C, PRINTED_P) > 1e-2
    R_printed = riccati_matrix(PAPER_A, PAPER_B, PAPER_C, PRINTED_P)
    # sare_residual is the documented relative residual.
    P_ = PRINTED_P
    scale = (
        np.linalg.norm(PAPER_A.T @ P_)
        + np.linalg.norm(P_ @ PAPER_A)
        + np.linalg.norm(P_ @ PAPER_B @ PAPER_B.T @ P_)
        + np.linalg.norm(PAPER_C.T @ P_ @ PAPER_C)
        + math.sqrt(2)
    )
    assert sare_residual(PAPER_A, PAPER_B, PAPER_C, P_) == pytest.approx(
        np.linalg.norm(R_printed) / scale, rel=1e-12
    )
    assert R_printed[1, 1] == pytest.approx(2.218, abs=1e-3)
    assert np.max(np.abs(R_printed - np.diag([0.0, R_printed[1, 1]]))) < 1e-3
    # Neglecting the weak coupling (A12 = 0.1, P12 ≈ 0.004), the SARE decouples:
    # (1,1): −P11 + 1 ≈ 0; (2,2): −40p − p² + 42.25p + 1 = 0, i.e. p² − 2.25p − 1 = 0.
    p22 = (2.25 + math.sqrt(2.25**2 + 4)) / 2
    assert P[1, 1] == pytest.approx(p22, abs=1e-3)
    assert P[0, 0] == pytest.approx(1.0, abs=1e-3)
    assert abs(P[1, 1] - PRINTED_P[1, 1]) > 1.5
    # The printed K and Γ follow from the printed P (K = −BᵀP, Γ = PBBᵀP): the slip is in P.
    np.testing.assert_allclose(PRINTED_K, -PAPER_B.T @ PRINTED_P, atol=1e-12)
    Gamma = PRINTED_P @ PAPER_B @ PAPER_B.T @ PRINTED_P
    np.testing.assert_allclose(PRINTED_GAMMA, Gamma, atol=2e-4)


def test_paper_closed_loop_second_moment_decays(paper_solutions):
    P = paper_solutions["newton"].P
    Acl = PAPER_A - PAPER_B @ PAPER_B.T @ P
    abscissa = kron_ms_abscissa(Acl, PAPER_C)
    assert abscissa < 0
    assert is_mean_square_stable(Acl, PAPER_C)

    def second_moment_norm(Acl, T):
        def rhs(_t, m):
            M = m.reshape(2, 2)
            return (Acl @ M + M @ Acl.T + PAPER_C @ M @ PAPER_C.T).ravel()

        out = solve_ivp(rhs, (0.0, T), np.eye(2).ravel(), method="LSODA", rtol=1e-9, atol=1e-14)
        assert out.success
        return np.linalg.norm(out.y[:, -1].reshape(2, 2))

    T = 10.0
    norm_T = second_moment_norm(Acl, T)
    assert norm_T < 1e-3
    # The decay rate of E[xxᵀ] matches the Kronecker abscissa.
    assert math.log(norm_T) / T == pytest.approx(abscissa, abs=0.1)
    # The same ODE grows under the deterministic CARE gain: the check can fail.
    Acl0 = PAPER_A - PAPER_B @ care_gain(PAPER_A, PAPER_B)
    assert not is_mean_square_stable(Acl0, PAPER_C)
    assert second_moment_norm(Acl0, T) > 1e3


# ---------------------------------------------------------------------------------------------
# Closed forms
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("a", "b", "c"),
    [
        (-1.0, 1.0, 0.0),
        (-1.0, 1.0, 3.0),  # needs the continuation: the CARE gain is not m.s. stabilizing
        (2.0, 1.0, 1.0),  # unstable drift
        (0.5, 2.0, 1.5),
        (3.0, 0.5, 10.0),  # unstable, strong noise
        (-20.0, 1.0, 6.5),
        (1.0, -1.0, 2.0),  # negative input gain
        (0.0, 1.0, 0.0),
        (-1.0, 1e-2, math.sqrt(3.0)),  # expensive control: P ≈ 1e4
        (-1.0, 0.0, 0.5),  # no input, stable in mean square
    ],
)
@pytest.mark.parametrize("method", METHODS)
def test_scalar_closed_form(a, b, c, method):
    A, B, C = np.array([[a]]), np.array([[b]]), np.array([[c]])
    sol = solve_sare(A, B, C, method=method)
    assert sol.P[0, 0] == pytest.approx(scalar_sare(a, b, c), rel=1e-10)
    assert_valid_solution(sol, A, B, C, residual_bound=1e-10)


@pytest.mark.parametrize("method", METHODS)
def test_uncontrollable_noisy_mode_below_the_threshold(method):
    # A = diag(−1, −1), B = e1, C = diag(0, 2s): P12 = 0, P11 = √2 − 1, P22 = 1/(2 − 4s²).
    s = 0.6
    A, B, C = -np.eye(2), np.array([[1.0], [0.0]]), np.diag([0.0, 2.0 * s])
    sol = solve_sare(A, B, C, method=method)
    expected = np.diag([math.sqrt(2.0) - 1.0, 1.0 / (2.0 - 4.0 * s * s)])
    np.testing.assert_allclose(sol.P, expected, rtol=1e-9, atol=1e-12)
    assert_valid_solution(sol, A, B, C)


def test_zero_noise_is_scipys_care():
    A = np.array([[0.0, 1.0], [-2.0, 3.0]])
    B = np.array([[0.0], [1.0]])
    sol = solve_sare(A, B, np.zeros((2, 2)))
    P_care = scipy.linalg.solve_continuous_are(A, B, np.eye(2), np.eye(1))
    assert relative_difference(sol.P, P_care) <= 1e-12


def test_uncontrollable_stable_mode_is_fine():
    A = np.diag([-1.0, 1.0])
    B = np.array([[0.0], [1.0]])
    C = np.diag([0.5, 0.0])
    sol = solve_sare(A, B, C)
    # Decoupled: P11 = 1/(2 − 0.25); P22 = 1 + √2 (the CARE of a = 1, b = 1).
    np.testing.assert_allclose(sol.P, np.diag([1 / 1.75, 1 + math.sqrt(2)]), rtol=1e-10, atol=1e-13)


# ---------------------------------------------------------------------------------------------
# Larger and random systems
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def system_n20():
    """n = 20, m = 3: noise between what the CARE gain tolerates and what a high-gain
    CARE gain (Q = 100 I) tolerates, so a solution exists but needs the continuation."""
    rng = np.random.default_rng(20)
    n = 20
    A = rng.normal(size=(n, n)) / math.sqrt(n)
    B = rng.normal(size=(n, 3))
    C = 0.075 * rng.normal(size=(n, n)) / math.sqrt(n)
    return A, B, C


@pytest.fixture(scope="module")
def solutions_n20(system_n20):
    A, B, C = system_n20
    return {m: solve_sare(A, B, C, method=m) for m in METHODS}


def test_n20_is_certified_and_needs_the_continuation(system_n20):
    A, B, C = system_n20
    assert max(np.linalg.eigvals(A).real) > 0  # open loop unstable
    assert sym_ms_abscissa(A - B @ care_gain(A, B, 100.0), C) < 0  # a solution exists
    assert sym_ms_abscissa(A - B @ care_gain(A, B), C) > 0  # the CARE gain is not enough


@pytest.mark.parametrize("method", METHODS)
def test_n20_residual(system_n20, solutions_n20, method):
    A, B, C = system_n20
    assert_valid_solution(
        solutions_n20[method], A, B, C, residual_bound=1e-10, abscissa=sym_ms_abscissa
    )


def test_n20_closed_loop_full_kronecker(system_n20, solutions_n20):
    A, B, C = system_n20
    P = solutions_n20["newton"].P
    assert kron_ms_abscissa(A - B @ B.T @ P, C) < 0


def test_n20_methods_agree(solutions_n20):
    P_newton = solutions_n20["newton"].P
    P_fixed = solutions_n20["fixed_point"].P
    assert relative_difference(P_fixed, P_newton) <= 1e-9


def noise_margin(Acl, C):
    """Largest s with (Acl, sC) mean-square stable: 1/√ρ(L⁻¹(C⊗C)), L = I⊗Acl + Acl⊗I Hurwitz."""
    if max(np.linalg.eigvals(Acl).real) >= -1e-8:
        return 0.0  # not (robustly) Hurwitz
    eye = np.eye(Acl.shape[0])
    L = np.kron(eye, Acl) + np.kron(Acl, eye)
    rho = max(abs(np.linalg.eigvals(np.linalg.solve(L, np.kron(C, C)))))
    return math.inf if rho == 0 else 1 / math.sqrt(rho)


def _random_system(draw):
    n = draw(st.integers(1, 6))
    m = draw(st.integers(1, 3))
    entries = st.floats(-2.0, 2.0, allow_nan=False, allow_infinity=False)
    A = draw(hnp.arrays(np.float64, (n, n), elements=entries))
    B = draw(hnp.arrays(np.float64, (n, m), elements=entries))
    C_dir = draw(hnp.arrays(np.float64, (n, n), elements=entries))
    return A, B, C_dir


@st.composite
def certified_systems(draw):
    """Random (A, B, C) with an independent certificate of mean-square stabilizability.

    C is a multiple u of the noise the deterministic CARE gain K0 tolerates (u > 1: the solver
    cannot start from K0 and must continue in the noise). The certificate is a gain K (SciPy's
    CARE gain for Q = qI) of moderate size with A − BK mean-square stable with a margin.
    """
    A, B, C_dir = _random_system(draw)
    try:
        K0 = care_gain(A, B)
    except (np.linalg.LinAlgError, ValueError):
        K0 = None
    assume(K0 is not None and np.all(np.isfinite(K0)))
    margin = noise_margin(A - B @ K0, C_dir)
    assume(math.isfinite(margin) and margin > 0)  # C_dir ≠ 0 (and K0 stabilizing)
    u = draw(st.floats(0.0, 3.0))
    C = u * margin * C_dir
    certified = False
    for q in (1.0, 1e2, 1e4):
        try:
            K = care_gain(A, B, q)
        except (np.linalg.LinAlgError, ValueError):
            break
        sane = np.all(np.isfinite(K)) and np.linalg.norm(K) <= 1e6
        if sane and kron_ms_abscissa(A - B @ K, C) < -1e-2:
            certified = True
            break
    assume(certified)
    return A, B, C


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(certified_systems())
def test_random_certified_systems(system):
    A, B, C = system
    P_newton = solve_sare(A, B, C, method="newton")
    assert_valid_solution(P_newton, A, B, C, residual_bound=1e-10)
    P_fixed = solve_sare(A, B, C, method="fixed_point")
    assert_valid_solution(P_fixed, A, B, C, residual_bound=1e-9)
    tolerance = agreement_tolerance(A, B, C, P_newton.P, base=1e-8)
    assert relative_difference(P_fixed.P, P_newton.P) <= tolerance


@st.composite
def stabilizable_systems(draw):
    """Random (A, B, C) with (A, B) stabilizable (SciPy's CARE exists), C unrestricted."""
    A, B, C_dir = _random_system(draw)
    try:
        care_gain(A, B)
    except (np.linalg.LinAlgError, ValueError):
        assume(False)
    noise = draw(st.floats(0.0, 2.0))
    return A, B, noise * C_dir


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(stabilizable_systems())
def test_random_systems_methods_consistent(system):
    # Unrestricted noise, so anything from benign to hopelessly ill-conditioned: what is
    # returned meets the documented guarantee (residual ≤ 1e-8, SPD, m.s. stabilizing), the
    # methods agree as closely as the conditioning allows, a system Newton proves not
    # mean-square stabilizable is refused by both; never a LinAlgError.
    A, B, C = system
    outcomes = {}
    for method in METHODS:
        try:
            outcomes[method] = solve_sare(A, B, C, method=method)
        except SareError as exc:
            outcomes[method] = exc
    newton, fixed = outcomes["newton"], outcomes["fixed_point"]
    if isinstance(newton, SareSolution):
        assert_valid_solution(newton, A, B, C, residual_bound=1e-8)
        tolerance = agreement_tolerance(A, B, C, newton.P, base=1e-8)
        if isinstance(fixed, SareSolution):
            assert_valid_solution(fixed, A, B, C, residual_bound=1e-8)
            assert relative_difference(fixed.P, newton.P) <= tolerance
        else:
            # The fixed point (SciPy's CARE at every step) may refuse an ill-conditioned
            # equation honestly, never a well-conditioned one. Ill-conditioned: a large
            # closed-loop condition number, or a huge P (tiny B against an unstable A, where
            # P ~ 1/b² and every CARE step loses digits).
            assert tolerance > 1e-7 or np.linalg.norm(newton.P) > 1e6, str(fixed)
            assert "residual" in str(fixed) or "max_iter" in str(fixed), str(fixed)
    elif "not mean-square stabilizable" in str(newton) or "not stabilizable" in str(newton):
        assert not isinstance(fixed, SareSolution)
    else:
        assert "ill-conditioned" in str(newton) or "max_iter" in str(newton), str(newton)


# ---------------------------------------------------------------------------------------------
# Refusals
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("A", "B", "mode"),
    [
        (np.array([[1.0]]), np.array([[0.0]]), "λ = 1 "),
        (np.array([[0.0]]), np.array([[0.0]]), "λ = 0 "),  # marginal mode
        (
            scipy.linalg.block_diag([[0.5, 1.0], [-1.0, 0.5]], [[-1.0]]),
            np.array([[0.0], [0.0], [1.0]]),
            "λ = 0.5",  # unstable complex pair 0.5 ± 1j
        ),
    ],
)
@pytest.mark.parametrize("method", METHODS)
def test_not_stabilizable(A, B, mode, method):
    with pytest.raises(SareError, match="not stabilizable") as info:
        solve_sare(A, B, np.zeros_like(A), method=method)
    assert mode in str(info.value)


@pytest.mark.parametrize("method", METHODS)
def test_not_mean_square_stabilizable(method):
    # The noise acts on an uncontrollable stable mode: 2·(−1) + (2s)² < 0 iff s < 1/√2.
    A, B, C = -np.eye(2), np.array([[1.0], [0.0]]), np.diag([0.0, 2.0])
    with pytest.raises(SareError, match="mean-square") as info:
        solve_sare(A, B, C, method=method)
    assert f"{1 / math.sqrt(2):.4g}" in str(info.value)
    # Above the threshold it is still refused.
    with pytest.raises(SareError, match="mean-square"):
        solve_sare(A, B, 0.75 * C, method=method)


@pytest.mark.parametrize("method", METHODS)
def test_no_input_mean_square_unstable(method):
    with pytest.raises(SareError, match="mean-square") as info:
        solve_sare([[-1.0]], [[0.0]], [[2.0]], method=method)
    assert f"{1 / math.sqrt(2):.4g}" in str(info.value)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        (dict(A=[[1.0, 2.0]], B=[[1.0]], C=[[1.0]]), "`A`"),
        (dict(A=np.eye(2), B=np.ones((3, 1)), C=np.eye(2)), "`B`"),
        (dict(A=np.eye(2), B=np.ones(2), C=np.eye(2)), "`B`"),
        (dict(A=np.eye(2), B=np.ones((2, 1)), C=np.eye(3)), "`C`"),
        (dict(A=np.eye(2), B=np.ones((2, 1)), C=np.ones((2, 3))), "`C`"),
        (dict(A=[[np.nan]], B=[[1.0]], C=[[1.0]]), "`A`"),
        (dict(A=[[1.0]], B=[[np.inf]], C=[[1.0]]), "`B`"),
        (dict(A=[[1.0]], B=[[1.0]], C=[[np.nan]]), "`C`"),
        (dict(A=[[1j]], B=[[1.0]], C=[[1.0]]), "`A`"),
        (dict(A="abc", B=[[1.0]], C=[[1.0]]), "`A`"),
        (dict(A=np.zeros((0, 0)), B=[[1.0]], C=[[1.0]]), "`A`"),
        (dict(A=[[1.0, 2.0], [3.0]], B=[[1.0]], C=[[1.0]]), "`A`"),
    ],
)
def test_bad_input_names_the_matrix(kwargs, name):
    with pytest.raises(SareError) as info:
        solve_sare(**kwargs)
    assert name in str(info.value)


def test_row_mismatch_message():
    with pytest.raises(SareError, match=r"`B`: must have as many rows as `A` \(2\), "
                                        r"found shape \(3, 1\)") as info:
        solve_sare(np.eye(2), np.ones((3, 1)), np.eye(2))
    assert info.value.field == "B"


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        (dict(method="bogus"), "`method`"),
        (dict(tol=0.0), "`tol`"),
        (dict(tol=float("nan")), "`tol`"),
        (dict(max_iter=0), "`max_iter`"),
        (dict(max_iter=2.5), "`max_iter`"),
    ],
)
def test_bad_options(kwargs, name):
    with pytest.raises(SareError) as info:
        solve_sare([[-1.0]], [[1.0]], [[0.0]], **kwargs)
    assert name in str(info.value)


def test_helpers_validate():
    with pytest.raises(SareError, match="`P`"):
        sare_residual(PAPER_A, PAPER_B, PAPER_C, np.eye(3))
    with pytest.raises(SareError, match="`Acl`"):
        is_mean_square_stable(np.ones((2, 3)), np.eye(2))
    with pytest.raises(SareError, match="`C`"):
        is_mean_square_stable(np.eye(2), np.eye(3))


def test_iteration_budget_is_enforced():
    with pytest.raises(SareError, match="max_iter"):
        solve_sare(PAPER_A, PAPER_B, PAPER_C, method="fixed_point", max_iter=5)
    with pytest.raises(SareError, match="max_iter"):
        solve_sare(PAPER_A, PAPER_B, PAPER_C, method="newton", max_iter=3)


# ---------------------------------------------------------------------------------------------
# Helpers and API shape
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("lam", "mu", "stable"),
    [
        (-1.0, 1.0, True),
        (-20.0, 6.5, False),
        (-1.0, 1.5, False),
        (0.1, 0.0, False),
        (-3.0, 2.4, True),
    ],
)
def test_is_mean_square_stable_scalar(lam, mu, stable):
    # dX = λX dt + μX dW is mean-square stable iff 2λ + μ² < 0.
    assert (2 * lam + mu * mu < 0) is stable
    assert is_mean_square_stable([[lam]], [[mu]]) is stable


def test_is_mean_square_stable_matches_full_kronecker():
    rng = np.random.default_rng(7)
    signs = set()
    for _ in range(30):
        n = int(rng.integers(1, 6))
        Acl = rng.normal(size=(n, n)) - 1.5 * np.eye(n)
        C = 0.8 * rng.normal(size=(n, n))
        abscissa = kron_ms_abscissa(Acl, C)
        # The symmetric-matrix reference used for n = 20 gives the same abscissa.
        assert sym_ms_abscissa(Acl, C) == pytest.approx(abscissa, abs=1e-9)
        if abs(abscissa) > 1e-6:
            assert is_mean_square_stable(Acl, C) is (abscissa < 0)
            signs.add(abscissa < 0)
    assert signs == {True, False}


def test_solution_is_frozen_and_methods_are_listed():
    sol = solve_sare([[-1.0]], [[1.0]], [[0.5]])
    with pytest.raises(dataclasses.FrozenInstanceError):
        sol.P = np.eye(1)  # type: ignore[misc]
    assert set(SARE_METHODS) == set(METHODS)
    assert issubclass(SareError, EngineError) and issubclass(SareError, ValueError)
