"""The γ caption of the sidebar (#20) says where γ speeds the decay of E|ϑ|² and where it
slows it; both lists are checked here on the engine's numbers (100 paths, each preset's own
seed), and the reason given (strong coupling over-damps the slowest relative motion) against
the closed loop's eigenvalues, computed here with NumPy."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

import engine
from app.components.controls import GAMMA_SLOWS, GAMMA_SPEEDS, Controls, gamma_caption
from app.state.presets import load_presets
from app.state.state import ExplorerState

PRESETS = engine.presets.PRESETS


@cache
def _rate_and_gain(key: str, gamma: float) -> tuple[float, float]:
    result = engine.simulate(PRESETS[key].build().replace(gamma=gamma))
    return engine.fit_rate(result).rate, float(np.mean(np.asarray(result.mean_gain)[-1]))


@pytest.mark.parametrize("key", GAMMA_SLOWS)
def test_where_the_caption_says_gamma_slows_the_decay(key):
    rates = [_rate_and_gain(key, g)[0] for g in (0.0, 0.5, 1.0)]
    assert rates[0] > rates[1] > rates[2] and rates[2] < 0.9 * rates[0], rates
    # the gains start near 1, and γ makes them grow further
    assert abs(float(np.mean(PRESETS[key].build().c0)) - 1.0) < 1e-12
    assert _rate_and_gain(key, 1.0)[1] > 1.5 * _rate_and_gain(key, 0.0)[1]


@pytest.mark.parametrize("key", GAMMA_SPEEDS)
def test_where_the_caption_says_gamma_speeds_the_decay(key):
    rates = [_rate_and_gain(key, g)[0] for g in (0.0, 0.5, 1.0)]
    assert rates[0] < rates[1] < rates[2] and rates[2] > 2 * rates[0], rates
    assert float(np.mean(PRESETS[key].build().c0)) < 0.1  # gains that start too low


def _slowest_ms_rate(scenario, c: float) -> float:
    """2·min_k −max Re λ(A + c λ_k B K) over the nonzero Laplacian eigenvalues λ_k: the
    noise-free decay rate of E|ϑ|² with every gain equal to c (undirected graph)."""
    A, B = np.asarray(scenario.A, float), np.asarray(scenario.B, float)
    K = np.asarray(engine.protocol_gains(scenario).K, float)
    lam = np.sort(np.linalg.eigvalsh(np.asarray(engine.laplacian(scenario.adjacency), float)))
    return 2 * min(-np.linalg.eigvals(A + c * lk * B @ K).real.max() for lk in lam[1:])


def test_the_reason_strong_coupling_over_damps_the_slowest_mode():
    key = "consensus_not_stability"
    sc = PRESETS[key].build()
    c_slow, c_fast = _rate_and_gain(key, 0.0)[1], _rate_and_gain(key, 1.0)[1]
    rates = [_slowest_ms_rate(sc, c) for c in np.linspace(c_slow, c_fast, 5)]
    assert all(a > b for a, b in zip(rates, rates[1:], strict=False)), rates  # more gain: slower


def test_the_caption_is_in_the_sidebar_under_gamma():
    controls = Controls(ExplorerState(PRESETS["paper_directed"].build(n_paths=8),
                                      autorun=False), load_presets())
    text = controls.gamma_help.object
    assert text == gamma_caption(controls.presets)
    assert "slow" in text and "γ speeds up adaptation" in text and "the network matters" in text
    rows = controls._slider_rows()
    assert rows[rows.index(controls.sliders["gamma"]) + 1] is controls.gamma_help
