"""The benchmark references agree with each other (no timings are asserted here).

The C loop (file mode), the SIMD C loop (file mode), the vectorised NumPy reference, sdeint and
the JAX peer (when installed) integrate the same Brownian increments of the paper's Section 5
example; their final states must agree to ~1e-12. The NumPy
reference's statistics must match an independent run (other seed, other generator: the C loop's
own xoshiro256++ / Box–Muller normals) within Monte Carlo error.
"""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks import c_loop, crosscheck, simd_loop
from benchmarks.model import paper_model, undirected_model, undirected_weights
from benchmarks.numpy_reference import simulate_numpy
from benchmarks.peers import simulate_sdeint


@pytest.fixture(scope="module")
def model():
    return paper_model(use_engine=False)


@pytest.fixture(scope="module")
def c_binary():
    try:
        return c_loop.build()
    except c_loop.CBuildError as exc:
        pytest.skip(f"C reference not buildable: {exc}")


@pytest.fixture(scope="module")
def simd_binary():
    try:
        return simd_loop.build()
    except c_loop.CBuildError as exc:
        pytest.skip(f"SIMD C reference not buildable: {exc}")


DT = 2.0**-10  # a power of two, so sdeint's step (tspan[-1] - tspan[0]) / n is exactly DT


def test_c_numpy_sdeint_same_trajectory(model, c_binary):
    n_paths, n_steps = 6, 600
    dW = crosscheck.increments(n_paths, n_steps, DT, seed=2024)
    res_c = c_loop.run_file(model, dW, DT)
    res_np = simulate_numpy(model, n_paths, n_steps, DT, dW=dW)
    res_sde = simulate_sdeint(model, n_paths, n_steps, DT, dW=dW)
    for res in (res_c, res_np, res_sde):
        assert res[0].shape == (n_paths, 6, 2) and res[1].shape == (n_paths, 6)
        assert np.all(np.isfinite(res[0])) and np.all(np.isfinite(res[1]))
    assert crosscheck.rel_diff(res_c, res_np) < 1e-12
    assert crosscheck.rel_diff(res_c, res_sde) < 1e-12
    assert crosscheck.rel_diff(res_np, res_sde) < 1e-12
    # the run actually moved: gains grew, disagreement shrank
    assert np.all(res_c[1] > model.c0)
    xi0 = model.L @ model.x0
    xi = np.einsum("ij,pjk->pik", model.L, res_c[0])
    assert np.all((xi**2).sum(axis=(1, 2)) < (xi0**2).sum())


def test_references_agree_with_general_parameters(c_binary):
    """gamma != 0, mu != 1, the undirected graph: the generic code paths agree too."""
    model = paper_model(use_engine=False, W=undirected_weights(), gamma=0.5, mu=0.5)
    dW = crosscheck.increments(3, 400, DT, seed=99)
    res_c = c_loop.run_file(model, dW, DT)
    res_np = simulate_numpy(model, 3, 400, DT, dW=dW)
    res_sde = simulate_sdeint(model, 3, 400, DT, dW=dW)
    assert crosscheck.rel_diff(res_c, res_np) < 1e-12
    assert crosscheck.rel_diff(res_c, res_sde) < 1e-12


def test_references_agree_on_the_undirected_protocol(c_binary):
    """Section 5's undirected experiment (Sigma_i = 1, gamma = 1)."""
    model = undirected_model(use_engine=False)
    dW = crosscheck.increments(3, 500, DT, seed=11)
    res_c = c_loop.run_file(model, dW, DT)
    res_np = simulate_numpy(model, 3, 500, DT, dW=dW)
    res_sde = simulate_sdeint(model, 3, 500, DT, dW=dW)
    assert crosscheck.rel_diff(res_c, res_np) < 1e-12
    assert crosscheck.rel_diff(res_c, res_sde) < 1e-12
    # the built-in run mode uses the same graph and gamma: its statistics match NumPy's
    check = crosscheck.check_c_statistics(model, n_paths=1000, n_steps=300, dt=1e-3, seed=4)
    assert check.passed, check.summary()


def test_numpy_blocks_do_not_change_the_trajectory(model):
    dW = crosscheck.increments(10, 200, DT, seed=5)
    a = simulate_numpy(model, 10, 200, DT, dW=dW, block=3)
    b = simulate_numpy(model, 10, 200, DT, dW=dW, block=64)
    assert crosscheck.rel_diff(a, b) < 1e-14


def test_harness_crosscheck_passes(model, c_binary):
    check = crosscheck.check_trajectories(model, n_paths=4, n_steps=256, with_simd=False,
                                          with_jax=False)
    assert check.passed, check.summary()


@pytest.mark.parametrize("n_paths", [1, 16, 21])
def test_simd_loop_same_trajectory_as_c(model, c_binary, simd_binary, n_paths):
    """Full, partial (21 = 16 + 5) and single-lane blocks: unused lanes do not leak."""
    dW = crosscheck.increments(n_paths, 300, DT, seed=31)
    assert crosscheck.rel_diff(simd_loop.run_file(model, dW, DT),
                               c_loop.run_file(model, dW, DT)) < 1e-12


def test_simd_loop_general_parameters_and_undirected(c_binary, simd_binary):
    for model in (paper_model(use_engine=False, W=undirected_weights(), gamma=0.5, mu=0.5),
                  undirected_model(use_engine=False)):
        dW = crosscheck.increments(5, 400, DT, seed=99)
        assert crosscheck.rel_diff(simd_loop.run_file(model, dW, DT),
                                   c_loop.run_file(model, dW, DT)) < 1e-12


def test_simd_run_mode_matches_c_run_mode_and_numpy(model, c_binary, simd_binary):
    """The same xoshiro256++ streams per path as the C loop: the checksums agree closely;
    and NumPy's statistics agree within Monte Carlo error."""
    a = c_loop.run(37, 200, 1e-3, 5)
    b = simd_loop.run(37, 200, 1e-3, 5)
    for key in ("mean_final_xi2", "mean_final_log_xi2", "mean_final_c"):
        assert b[key] == pytest.approx(a[key], rel=1e-9)
    check = crosscheck.check_c_statistics(model, n_paths=2000, n_steps=400, dt=1e-3, seed=3,
                                          simd=True)
    assert check.passed, check.summary()


def test_jax_peer_same_trajectory_as_c(model, c_binary):
    # jax is installed by `make install` (the jax extra): a missing jax fails here, no skip
    from benchmarks.peers import simulate_jax_dw

    dW = crosscheck.increments(3, 200, DT, seed=8)
    assert crosscheck.rel_diff(simulate_jax_dw(model, dW, DT),
                               c_loop.run_file(model, dW, DT)) < 1e-12


def test_numpy_statistics_match_independent_run(model):
    """Two NumPy runs with unrelated seeds: per-path observables agree within 5 standard errors."""
    n_paths, n_steps, dt = 2000, 400, 1e-3
    a = crosscheck.path_observables(model, *simulate_numpy(model, n_paths, n_steps, dt, seed=1))
    b = crosscheck.path_observables(model, *simulate_numpy(model, n_paths, n_steps, dt,
                                                           seed=987654))
    check = crosscheck.compare_samples("NumPy seed 1 vs seed 987654", a, b)
    assert check.passed, check.summary()
    # and the runs are really independent, not the same stream
    assert not np.array_equal(a["x0_2"], b["x0_2"])


def test_numpy_statistics_match_c_run_mode(model, c_binary):
    """The C loop's own generator (xoshiro256++ / Box–Muller) gives the same statistics."""
    check = crosscheck.check_c_statistics(model, n_paths=2000, n_steps=400, dt=1e-3, seed=3)
    assert check.passed, check.summary()
