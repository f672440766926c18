"""Plot data from a real (small) engine Result: shapes, one multi_line, honest log axes."""

import math

import numpy as np
import pytest

import engine
from app import plots


@pytest.fixture(scope="module")
def result():
    sc = engine.presets.paper_directed(n_paths=16, T=2.0, dt=1e-2, n_sample_paths=2)
    return engine.simulate(sc)


def _lines_ok(data, n_lines):
    assert len(data["xs"]) == len(data["ys"]) == len(data["color"]) == n_lines
    for xs, ys in zip(data["xs"], data["ys"], strict=True):
        assert len(xs) == len(ys)


def test_relative_states_one_line_per_path_and_agent(result):
    S, R, N, n = result.sample_x.shape
    for k in range(n):
        d = plots.relative_state_lines(result, k)
        _lines_ok(d, S * N)
        # agent 0 is the reference: its relative state is exactly 0
        ref = [ys for ys, a in zip(d["ys"], d["agent"], strict=True) if a == 0]
        assert all(np.all(np.asarray(y) == 0) for y in ref)
        x = result.sample_x[0, :, 3, k] - result.sample_x[0, :, 0, k]
        np.testing.assert_allclose(d["ys"][3], x)
    assert plots.relative_state_lines(result, n)["xs"] == []  # no such component


def test_gains(result):
    N = result.scenario.n_agents
    _lines_ok(plots.gain_mean_lines(result), N)
    _lines_ok(plots.gain_sample_lines(result), N)
    band = plots.gain_bands(result)
    assert len(band["xs"]) == min(N, 8)
    assert len(band["xs"][0]) == 2 * len(result.t)


def test_errors_are_positive_or_gaps_on_the_log_axis(result):
    N, n = result.scenario.n_agents, result.scenario.n_states
    d = plots.error_agent_lines(result)
    _lines_ok(d, (N - 1) * n)
    tot = plots.error_totals(result)
    _lines_ok(tot, n)
    for ys in d["ys"] + tot["ys"]:
        y = np.asarray(ys)
        assert np.all(np.isnan(y) | (y > 0))
    np.testing.assert_allclose(tot["ys"][0], result.ms_relative_error[:, :, 0].sum(axis=1))


def test_rate_guide_has_slope_minus_delta(result):
    d = plots.rate_guide(result, 0.4)
    slope = (math.log(d["y"][-1]) - math.log(d["y"][0])) / (d["x"][-1] - d["x"][0])
    assert slope == pytest.approx(-0.4)
    assert d["y"][0] == pytest.approx(result.ms_relative_error[0].sum())
    assert plots.rate_guide(result, None) == {"x": [], "y": []}


def test_effort_and_snapshot(result):
    N = result.scenario.n_agents
    _lines_ok(plots.effort_lines(result), N)
    pts, trails = plots.agent_snapshot(result, 10)
    assert len(pts["x"]) == N
    assert pts["x"][2] == pytest.approx(result.sample_x[0, 10, 2, 0])
    _lines_ok(trails, N)


def test_agent_bounds_cover_the_whole_path(result):
    x0, x1, y0, y1 = plots.agent_bounds(result)
    x = result.sample_x[0]
    assert x0 < x[..., 0].min() and x1 > x[..., 0].max()
    assert y0 < x[..., 1].min() and y1 > x[..., 1].max()


def test_comparison_one_curve_per_gamma_with_fit(result):
    results = {1.0: result, 0.0: result}
    fits = {g: engine.fit_rate(r) for g, r in results.items()}
    d = plots.comparison_lines(results, fits)
    assert d["gamma"] == [0.0, 1.0]
    assert len(set(d["color"])) == 2
    assert "fitted rate" in d["label"][0]
    f = plots.comparison_fit_lines(results, fits)
    assert len(f["xs"]) == 2


@pytest.mark.parametrize("text, values", [("0, 0.5, 1", [0, 0.5, 1]), ("1 0 1", [0, 1]),
                                          ("2;0.25", [0.25, 2])])
def test_gamma_list(text, values):
    assert plots.parse_gamma_list(text) == values


@pytest.mark.parametrize("text", ["", "a, 1", "-1", "inf"])
def test_gamma_list_errors(text):
    with pytest.raises(ValueError):
        plots.parse_gamma_list(text)


def test_run_summary(result):
    s = plots.run_summary(result)
    assert s["n_paths_used"] + s["n_diverged"] == s["n_paths_done"] == 16
    assert s["complete"]
