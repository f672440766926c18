"""The large-network scheme is right at large N: tamed Euler at the default dt against Euler at
dt/8 on the same Brownian paths, N = 1,000 agents (N = 10,000 in ``python -m benchmarks --only
large_network``).

The run at dt draws 8 normals per step and uses ΔW = √(dt/8)(z_1 + … + z_8) (``substeps``), the
Euler run at dt/8 uses them one by one: the two follow the same Brownian paths, so what differs
is the discretisation. The tamed run must be as close to the reference as Euler at the same
dt is, up to the Monte Carlo error of the ensemble means (3 standard errors of the reference's
mean over its 64 paths), at every record. Monte Carlo error alone is not a bound any
first-order scheme meets here: after t = 0.2 the disagreement sits in the slow first component,
which the noise (on the second) hardly spreads, and |ϑ|² varies by 2e-4 across paths, less than
Euler's own O(dt) bias (1e-4 at t = 0.5, 4.5 SE).
"""

from __future__ import annotations

import numpy as np
import pytest

import engine
from engine import _checks
from engine.schemes import IMPLICIT_MAX_SYSTEM, LARGE_NETWORK_SCHEME

N_AGENTS = 1000
N_PATHS = 64
FINE = 8
DT = 1e-3


def _scenario(scheme: str, dt: float, record_every: int) -> engine.Scenario:
    W = engine.graphs.ring_with_chords(N_AGENTS, sparse=True)
    return engine.Scenario(adjacency=W, protocol="undirected", T=0.5, dt=dt, n_paths=N_PATHS,
                           seed=3, scheme=scheme, record_every=record_every, n_sample_paths=0)


def _per_path(result) -> tuple[np.ndarray, np.ndarray]:
    """|ϑ|² (P, R) and the agents' mean gain (P, R) of every path."""
    x = result.sample_x
    theta = x - x.mean(axis=2, keepdims=True)
    return (theta ** 2).sum(axis=(2, 3)), result.sample_gain.mean(axis=2)


@pytest.fixture(scope="module")
def fine_euler():
    """Euler at dt/8, records every 0.05, every path kept."""
    result = _checks._run(_scenario("euler", DT / FINE, 50 * FINE), 1, N_PATHS)
    assert result.n_paths_used == N_PATHS
    return result


def test_large_network_scheme_is_what_the_engine_recommends():
    """The refusal of the implicit scheme names the scheme tested here."""
    W = engine.graphs.ring_with_chords(IMPLICIT_MAX_SYSTEM + 1, sparse=True)
    with pytest.raises(engine.ScenarioError, match=f"'{LARGE_NETWORK_SCHEME}'"):
        engine.Scenario(adjacency=W, scheme="implicit")
    assert engine.SCHEMES[LARGE_NETWORK_SCHEME].name == "tamed"


def test_tamed_agrees_with_fine_euler_at_1000_agents(fine_euler):
    """E|ϑ|² and the agents' mean gain at t = 0.05 … 0.5 (seed 3)."""
    runs = {scheme: _checks._run(_scenario(scheme, DT, 50), FINE, N_PATHS)
            for scheme in (LARGE_NETWORK_SCHEME, "euler")}
    ref_theta, ref_gain = _per_path(fine_euler)
    for name, ref_paths, value in (("E|theta|^2", ref_theta, lambda r: r.ms_disagreement),
                                   ("mean gain", ref_gain, lambda r: r.mean_gain.mean(axis=1))):
        ref = ref_paths.mean(axis=0)[1:]
        se = ref_paths.std(axis=0, ddof=1)[1:] / np.sqrt(N_PATHS)
        tamed = value(runs[LARGE_NETWORK_SCHEME])[1:]
        euler = value(runs["euler"])[1:]
        assert runs[LARGE_NETWORK_SCHEME].n_paths_used == N_PATHS
        tol = 3.0 * se + np.abs(euler - ref)
        assert np.all(np.abs(tamed - ref) <= tol), (name, (tamed - ref) / ref, tol / ref)


def test_global_taming_fails_the_same_comparison(fine_euler, reference):
    """Sensitivity: the former taming by the norm of the whole path's drift (all N agents),
    in the NumPy reference on the very increments of the tamed run above, is far outside."""
    scenario = _scenario("tamed", DT, 50)
    fine = engine.brownian_increments(scenario.replace(dt=DT / FINE, record_every=50 * FINE),
                                      range(N_PATHS))
    dW = fine.reshape(N_PATHS, scenario.n_steps, FINE, 1).sum(axis=2)
    old = reference.run(scenario, dW, tamed_global=True)
    theta = old.x - old.x.mean(axis=2, keepdims=True)
    ms = (theta ** 2).sum(axis=(2, 3)).mean(axis=0)[1:]
    ref_theta, _ = _per_path(fine_euler)
    ref = ref_theta.mean(axis=0)[1:]
    se = ref_theta.std(axis=0, ddof=1)[1:] / np.sqrt(N_PATHS)
    assert np.any(np.abs(ms - ref) > 30.0 * se + 0.05 * ref), (ms - ref) / ref
