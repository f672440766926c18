"""`check_theorems` on cases whose answer is reasoned out by hand from the paper's hypotheses.

P is computed here independently of the engine's solver, by the fixed point
P_{k+1} = CARE(A, B, Q = I + CᵀP_kC, R = I) with ``scipy.linalg.solve_continuous_are``.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse as sp
from _graphs import digraph_with_tree

import engine
from engine import presets
from engine.paper import PAPER_A, PAPER_B, PAPER_C, PRINTED_P

ALL_KEYS = {"theorem_1", "theorem_4_1", "remark", "theorem_3_1", "theorem_3_2"}


def _fixed_point_P(A, B, C, tol=1e-14, max_iter=10_000) -> np.ndarray:
    n = A.shape[0]
    P = scipy.linalg.solve_continuous_are(A, B, np.eye(n), np.eye(B.shape[1]))
    for _ in range(max_iter):
        P_new = scipy.linalg.solve_continuous_are(A, B, np.eye(n) + C.T @ P @ C,
                                                  np.eye(B.shape[1]))
        if np.linalg.norm(P_new - P) <= tol * np.linalg.norm(P_new):
            return 0.5 * (P_new + P_new.T)
        P = P_new
    raise AssertionError("fixed point did not converge")


@pytest.fixture(scope="module")
def paper_P() -> np.ndarray:
    P = _fixed_point_P(PAPER_A, PAPER_B, PAPER_C)
    residual = PAPER_A.T @ P + P @ PAPER_A - P @ PAPER_B @ PAPER_B.T @ P \
        + PAPER_C.T @ P @ PAPER_C + np.eye(2)
    assert np.abs(residual).max() < 1e-10
    assert np.all(np.linalg.eigvalsh(P) > 0)
    return P


def _failed(report, key) -> set[str]:
    return {c.name for c in report.get(key).conditions if not c.passed}


def test_independent_P_matches_engine(paper_P):
    gains = engine.protocol_gains(presets.paper_directed())
    assert np.allclose(gains.P, paper_P, rtol=1e-9, atol=1e-12)
    assert np.allclose(gains.K, -PAPER_B.T @ paper_P, rtol=1e-9, atol=1e-12)
    assert np.allclose(gains.Gamma, paper_P @ PAPER_B @ PAPER_B.T @ paper_P, rtol=1e-9,
                       atol=1e-12)
    assert np.linalg.eigvalsh(paper_P)[-1] == pytest.approx(2.63, abs=5e-3)


def test_paper_directed_is_theorem_4_1_not_theorem_1():
    """Section 5.1: spanning tree, unified protocol, μ = 1, γ = 0, default gains."""
    report = engine.check_theorems(presets.paper_directed())
    assert report.applicable == ("theorem_4_1",)
    assert _failed(report, "theorem_1") == {"μ"}             # μ > 1 is required
    assert "protocol" in _failed(report, "remark")
    assert _failed(report, "theorem_3_1") >= {"undirected and connected"}
    assert report.sare_ok and report.input_bounded is None
    assert not report.rate_guaranteed


def test_mu_two_with_unit_parameters_is_theorem_1():
    """μ = 2 > 1, k1 = k2 = 1, c_i(0) = 1; Σ_i(0) = (1 + σ_i/c_i)² ≥ 1 automatically."""
    report = engine.check_theorems(presets.paper_directed(mu=2.0, k1=1.0, k2=1.0, c0=1.0))
    assert report.applicable == ("theorem_1",)
    assert _failed(report, "theorem_4_1") == {"μ"}
    # each hypothesis of Theorem 1 is really checked
    assert _failed(report, "theorem_1") == set()
    assert "k1" in _failed(engine.check_theorems(presets.paper_directed(mu=2.0, k1=0.5)),
                           "theorem_1")
    assert "k2" in _failed(engine.check_theorems(presets.paper_directed(mu=2.0, k2=0.5)),
                           "theorem_1")
    assert "min c_i(0)" in _failed(engine.check_theorems(presets.paper_directed(mu=2.0, c0=0.5)),
                                   "theorem_1")
    assert "γ" in _failed(engine.check_theorems(presets.paper_directed(mu=2.0, gamma=0.5)),
                          "theorem_1")


def test_remark_protocol_mu_three():
    """Σ_i = k1(k2 + σ_i)^μ with μ = 3, k1 = k2 = 1, c_i(0) = 1 (Li et al. 2015)."""
    report = engine.check_theorems(presets.paper_directed(protocol="remark", mu=3.0))
    assert report.applicable == ("remark",)
    assert "protocol" in _failed(report, "theorem_1")
    # μ = 1 is excluded from the remark (it requires μ > 1)
    assert "μ" in _failed(engine.check_theorems(presets.paper_directed(protocol="remark")),
                          "remark")


def test_undirected_gamma_zero_is_theorem_3_1():
    report = engine.check_theorems(presets.paper_undirected(gamma=0.0))
    assert report.applicable == ("theorem_3_1",)
    assert _failed(report, "theorem_3_2") == {"γ window 1/λmax(P) ≤ γ < 3/(2λmax(P))"}
    assert report.input_bounded is False          # bounded input needs 0 < γ


def test_gamma_inside_hand_computed_window_is_theorem_3_2(paper_P):
    lam = float(np.linalg.eigvalsh(paper_P)[-1])
    lo, hi = 1.0 / lam, 3.0 / (2.0 * lam)
    gamma = 0.5 * (lo + hi)
    report = engine.check_theorems(presets.paper_undirected(gamma=gamma))
    assert report.applicable == ("theorem_3_2",)
    assert "γ" in _failed(report, "theorem_3_1")
    assert report.rate_guaranteed
    assert report.lambda_max_P == pytest.approx(lam, rel=1e-9)
    assert report.delta == pytest.approx(1.0 / lam, rel=1e-9)
    assert report.as_rate == pytest.approx(0.5 / lam, rel=1e-9)
    assert report.gamma_window == pytest.approx((lo, hi), rel=1e-9)
    assert report.input_bounded is True
    # just inside the upper end still applies; at the upper end it does not
    assert engine.check_theorems(presets.paper_undirected(gamma=hi * (1 - 1e-6))).rate_guaranteed
    at_hi = engine.check_theorems(presets.paper_undirected(gamma=hi * (1 + 1e-9)))
    assert not at_hi.rate_guaranteed and at_hi.input_bounded is False
    below = engine.check_theorems(presets.paper_undirected(gamma=0.9 * lo))
    assert below.applicable == () and below.input_bounded is True   # bounded, no rate


def test_paper_gamma_one_lies_outside_the_window(paper_P):
    """The paper picks γ = 1 "by Theorem 3.2". With the correct SARE solution,
    λmax(P) ≈ 2.63 and the window is ≈ [0.380, 0.570): γ = 1 lies OUTSIDE it. The printed
    P = [[1, 0.0047], [0.0047, 0.9046]] (λmax ≈ 1.0002, window ≈ [0.9998, 1.4997)) would put
    γ = 1 inside, but the printed P does not solve the SARE."""
    report = engine.check_theorems(presets.paper_undirected())
    assert presets.paper_undirected().gamma == 1.0
    lo, hi = report.gamma_window
    assert hi < 1.0 and lo == pytest.approx(0.380, abs=1e-3) and hi == pytest.approx(0.570,
                                                                                      abs=1e-3)
    assert "theorem_3_2" not in report.applicable and not report.rate_guaranteed
    assert report.applicable == ()                   # γ ≠ 0 also rules out Theorem 3.1
    lam_printed = float(np.linalg.eigvalsh(PRINTED_P)[-1])
    assert 1.0 / lam_printed <= 1.0 < 1.5 / lam_printed
    printed_residual = PAPER_A.T @ PRINTED_P + PRINTED_P @ PAPER_A \
        - PRINTED_P @ PAPER_B @ PAPER_B.T @ PRINTED_P + PAPER_C.T @ PRINTED_P @ PAPER_C + np.eye(2)
    assert np.abs(printed_residual).max() > 1.0
    assert not np.allclose(PRINTED_P, paper_P, atol=0.1)


def test_graph_without_spanning_tree_nothing_applies():
    report = engine.check_theorems(presets.no_spanning_tree())
    assert report.applicable == ()
    assert "directed spanning tree" in _failed(report, "theorem_4_1")
    # adding back the edge 0 → 3 restores a spanning tree (and Theorem 4.1)
    W = presets.directed_without_spanning_tree()
    W[3, 0] = 1.0
    assert engine.check_theorems(presets.paper_directed(adjacency=W)).applicable == (
        "theorem_4_1",)


def test_noise_too_strong_has_no_sare_solution():
    """The preset's first state is not reachable (B[0] = 0) and decoupled (A[0, 1:] = 0,
    C diagonal), A11 = −0.5, C11 = 1.5: the (1,1) entry of the SARE reads
    (2·(−0.5) + 1.5²) P11 + 1 = 0, i.e. P11 = −1/1.25 < 0: no positive definite P exists
    (not mean-square stabilizable)."""
    scenario = presets.noise_too_strong()
    assert 2 * scenario.A[0, 0] + scenario.C[0, 0] ** 2 > 0 and scenario.B[0, 0] == 0
    report = engine.check_theorems(scenario)
    assert report.sare_ok is False
    assert "mean-square" in report.sare_message
    assert report.applicable == ()
    assert report.delta is None and report.gamma_window is None and report.lambda_max_P is None
    assert "No theorem applies" in report.summary()
    with pytest.raises(engine.SareError):
        engine.protocol_gains(scenario)


def test_independent_noise_no_theorem_applies():
    common = engine.check_theorems(presets.paper_directed())
    assert common.applicable == ("theorem_4_1",)
    for scenario in (presets.paper_directed(noise="independent"),
                     presets.paper_undirected(gamma=0.0, noise="independent")):
        report = engine.check_theorems(scenario)
        assert report.applicable == ()
        assert all("noise model" in _failed(report, key) for key in ALL_KEYS)
    report = engine.check_theorems(presets.paper_directed(noise="independent"))
    assert _failed(report, "theorem_4_1") == {"noise model"}


@pytest.mark.parametrize("override", ["K", "Gamma", "P"])
def test_overridden_gain_fails_the_default_gain_condition(override, paper_P):
    values = {"K": -PAPER_B.T @ paper_P * 2.0, "Gamma": 2.0 * np.eye(2), "P": paper_P}
    report = engine.check_theorems(presets.paper_directed(**{override: values[override]}))
    assert "theorem_4_1" not in report.applicable
    assert _failed(report, "theorem_4_1") == {"gains K = −BᵀP, Γ = PBBᵀP"}


def test_every_report_lists_every_theorem():
    for scenario in (presets.paper_directed(), presets.paper_undirected(),
                     presets.noise_too_strong(), presets.paper_directed(protocol="none")):
        report = engine.check_theorems(scenario)
        assert {t.key for t in report.theorems} == ALL_KEYS
        for t in report.theorems:
            assert t.applies == all(c.passed for c in t.conditions)
    none = engine.check_theorems(presets.paper_directed(protocol="none"))
    assert none.applicable == ()


@pytest.mark.parametrize("case", ["undirected_ring", "digraph_unified_mu2", "digraph_remark"])
def test_sparse_adjacency_gives_the_same_report_as_dense(case):
    # a Scenario stores W read-only; the sparse copy used to crash in graphs._validate
    if case == "undirected_ring":
        W = sp.csr_array(engine.graphs.ring_graph(10))
        kwargs = dict(protocol="undirected", gamma=0.45)
    elif case == "digraph_unified_mu2":
        W = digraph_with_tree(10, seed=1)
        kwargs = dict(protocol="unified", mu=2.0, c0=1.0)
    else:
        W = digraph_with_tree(10, seed=2)
        kwargs = dict(protocol="remark", mu=3.0)
    sparse = engine.check_theorems(engine.Scenario(adjacency=W, **kwargs))
    dense = engine.check_theorems(engine.Scenario(adjacency=W.toarray(), **kwargs))
    assert [t.key for t in sparse.theorems] == [t.key for t in dense.theorems]
    assert [t.applies for t in sparse.theorems] == [t.applies for t in dense.theorems]
    assert sparse.applicable == dense.applicable and sparse.applicable  # something applies
    for ts, td in zip(sparse.theorems, dense.theorems, strict=True):
        assert [(c.name, c.value, c.requirement, c.passed) for c in ts.conditions] == \
            [(c.name, c.value, c.requirement, c.passed) for c in td.conditions]
    assert sparse.delta == dense.delta and sparse.gamma_window == dense.gamma_window
    assert sparse.input_bounded == dense.input_bounded
    assert sparse.graph_summary == dense.graph_summary
    assert sparse == dense
