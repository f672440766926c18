"""Plot data from a real (small) engine Result: shapes, one multi_line, honest log axes."""

import math

import numpy as np
import pytest

import engine
from app.render import plot_compare, plot_trust, plots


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
    d = plot_compare.comparison_lines(results, fits)
    assert d["gamma"] == [0.0, 1.0]
    assert len(set(d["color"])) == 2
    assert "fitted rate" in d["label"][0]
    f = plot_compare.comparison_fit_lines(results, fits)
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


# --------------------------------------------------------------------------- trust read-outs
def test_interval_bands_follow_the_results_intervals(result):
    t, R = result.t, len(result.t)
    d = plot_trust.error_ci_bands(result)
    _lines_ok(d, result.scenario.n_states)
    ci = result.component_error_ci
    ok = ci[1, :, 0] > 0  # t = 0: every path starts alike, the interval is [0, 0]-free
    np.testing.assert_array_equal(d["ys"][0][: ok.sum()], np.maximum(ci[0, ok, 0],
                                                                     plots.LOG_FLOOR))
    np.testing.assert_array_equal(d["ys"][0][ok.sum():], ci[1, ok, 0][::-1])
    g = plot_trust.gain_ci_bands(result, max_agents=2)
    _lines_ok(g, 2)
    assert len(g["xs"][1]) == 2 * R
    np.testing.assert_array_equal(g["ys"][1][:R], result.mean_gain_ci[0, :, 1])
    np.testing.assert_array_equal(g["xs"][1][:R], t)


def test_median_main_lines_and_thin_means(result):
    med = plot_trust.error_main_lines(result, median=True)
    _lines_ok(med, result.scenario.n_states)
    np.testing.assert_array_equal(med["ys"][1], plots._clean(
        result.component_error_quantiles[1, :, 1], log=True))
    assert plot_trust.error_main_lines(result)["label"] == plots.error_totals(result)["label"]
    means = plot_trust.error_mean_lines(result)
    np.testing.assert_array_equal(means["ys"][0], plots.error_totals(result)["ys"][0])
    assert means["label"][0].startswith("mean")


def test_heavy_stretches_merge_short_gaps(result):
    import dataclasses

    R = len(result.t)
    flags = np.zeros((R, result.scenario.n_states), dtype=bool)
    flags[0, 1] = True            # t = 0 never counts
    flags[10:30, 1] = True
    flags[31:40, 1] = True        # one unflagged record between: the same stretch
    flags[80:90, 1] = True        # far away: a stretch of its own
    res = dataclasses.replace(result, component_heavy_tailed=flags)
    finding = plot_trust.HeavyTail("x", 1, 0.5, 1, 1, 0.9, 1.0, 1.0, 0.0, 1.0, 16)
    d = plot_trust.heavy_stretches(res, [finding], merge_gap=2)
    t = result.t
    assert len(d["x0"]) == 2
    assert t[9] < d["x0"][0] < t[10] and t[39] < d["x1"][0] < t[40]
    assert t[79] < d["x0"][1] < t[80] and t[89] < d["x1"][1] < t[90]
    assert plot_trust.heavy_stretches(res, [])["x0"] == []  # only curves with a note are marked


def test_exact_lines_and_rate_text():
    t = np.linspace(0, 1, 5)
    values = np.column_stack([np.exp(-t), np.zeros(5)])
    d = plot_trust.exact_error_lines(t, values)
    _lines_ok(d, 2)
    np.testing.assert_allclose(d["ys"][0], np.exp(-t))
    assert np.isnan(d["ys"][1]).all()  # zeros cannot be drawn on the log axis
    assert d["color"][0] != plots.COMPONENT_PALETTE[0]  # darker than the simulated curve
    assert plot_trust.exact_error_lines(t, values[:3])["xs"] == []

    class Fit:
        rate, rate_low, rate_high = 1.2345, 1.1, 1.37

    assert plot_trust.rate_text(Fit()) == "1.234 [1.100, 1.370]"
    Fit.rate_low, Fit.rate_high = 1.2343, 1.2347
    assert plot_trust.rate_text(Fit()) == "1.23450 [1.23430, 1.23470]"
    Fit.rate_low = Fit.rate_high = math.nan
    assert plot_trust.rate_text(Fit()) == "1.234"
    assert plot_trust.rate_text(None) == "—"


# --------------------------------------------------------------------------- diverged paths
@pytest.fixture(scope="module")
def diverged():
    """The 'time step too large' preset (explicit Euler, dt = 0.01, seed 0, 100 paths) with
    10 recorded sample paths: 3 of them (1, 4, 9) overflow within t = 0.1, reaching 1e48
    before the engine flags them."""
    from app.state.presets import load_presets

    sc = load_presets()["step_too_large"].build().replace(n_sample_paths=10)
    res = engine.simulate(sc)
    assert res.sample_diverged.any() and not res.sample_diverged.all()
    return res


def _healthy(res):
    return np.flatnonzero(~res.sample_diverged)


def _finite_and_within(data, bound):
    for ys in data["ys"]:
        y = np.asarray(ys, dtype=float)
        assert np.all(np.isnan(y) | (np.abs(y) <= bound))


def test_the_diverged_run_really_has_absurd_values(diverged):
    """What must not reach the plots: a recorded diverged path that goes past 1e6 times the
    healthy paths' largest |x| before it becomes NaN."""
    bad = np.flatnonzero(diverged.sample_diverged)
    healthy_max = np.abs(diverged.sample_x[_healthy(diverged)]).max()
    assert np.nanmax(np.abs(diverged.sample_x[bad])) > 1e6 * healthy_max
    assert np.isnan(diverged.sample_x[bad]).any()


def test_relative_states_draw_only_paths_that_did_not_diverge(diverged):
    healthy = _healthy(diverged)
    x = diverged.sample_x[healthy]
    for k in range(diverged.scenario.n_states):
        d = plots.relative_state_lines(diverged, k, max_paths=3)
        N = diverged.scenario.n_agents
        _lines_ok(d, 3 * N)
        assert sorted(set(d["path"])) == [int(diverged.sample_path_index[s])
                                          for s in healthy[:3]]
        # the axes are set by the healthy paths alone
        bound = np.abs(x[:, :, :, k] - x[:, :, :1, k]).max()
        _finite_and_within(d, bound)
        assert all(len(xs) == len(diverged.t) for xs in d["xs"])
        assert d["alpha"][0] == 0.9 and d["alpha"][N] == 0.35


def test_one_path_views_move_off_a_diverged_path(diverged):
    bad = int(np.flatnonzero(diverged.sample_diverged)[0])
    first = int(_healthy(diverged)[0])
    assert plots.drawable_path(diverged, bad) == first
    assert plots.drawable_path(diverged, first) == first
    gains = plots.gain_sample_lines(diverged, path=bad)
    for i, ys in enumerate(gains["ys"]):
        np.testing.assert_array_equal(ys, diverged.sample_gain[first, :, i])
    effort = plots.effort_lines(diverged, path=bad)
    healthy_u = diverged.sample_input_norm[_healthy(diverged)]
    _finite_and_within(effort, healthy_u.max())
    np.testing.assert_array_equal(effort["ys"][2], plots._clean(
        diverged.sample_input_norm[first, :, 2], log=True))
    pts, trails = plots.agent_snapshot(diverged, 30, path=bad)
    assert pts["x"][1] == pytest.approx(diverged.sample_x[first, 30, 1, 0])
    x0, x1, y0, y1 = plots.agent_bounds(diverged, path=bad)
    assert (x0, x1, y0, y1) == plots.agent_bounds(diverged, path=first)
    assert max(abs(x0), abs(x1), abs(y0), abs(y1)) < 2 * np.abs(diverged.sample_x[first]).max()


def test_when_every_recorded_path_diverged_one_ends_at_its_last_sound_record(diverged):
    """Only the diverged recorded paths kept (the same run's arrays): the path drawn is cut
    before its first value beyond ABSURD_FACTOR × the median |x| at t = 0, so before its last
    finite record, and nothing non-finite or absurd is in the data."""
    import dataclasses

    bad = np.flatnonzero(diverged.sample_diverged)
    only = dataclasses.replace(
        diverged, sample_x=diverged.sample_x[bad], sample_gain=diverged.sample_gain[bad],
        sample_sigma_gain=diverged.sample_sigma_gain[bad],
        sample_input_norm=diverged.sample_input_norm[bad],
        sample_diverged=diverged.sample_diverged[bad],
        sample_path_index=diverged.sample_path_index[bad])
    health = plots.sample_health(only)
    assert not health.sound.any()
    x = only.sample_x
    start = np.median(np.abs(x[:, 0]).reshape(len(bad), -1).max(axis=1))
    limit = plots.ABSURD_FACTOR * start
    for s in range(len(bad)):
        size = np.abs(x[s]).reshape(len(only.t), -1).max(axis=1)
        last_finite = int(np.flatnonzero(np.isfinite(size))[-1])
        assert 0 < health.lengths[s] <= last_finite + 1
        assert np.all(size[: health.lengths[s]] <= limit)
    d = plots.relative_state_lines(only, 0)
    _lines_ok(d, only.scenario.n_agents)  # one path, the one with the longest sound part
    s = int(np.argmax(health.lengths))
    assert set(d["path"]) == {int(only.sample_path_index[s])}
    assert all(len(xs) == health.lengths[s] < len(only.t) for xs in d["xs"])
    _finite_and_within(d, 2 * limit)
    for data in (plots.gain_sample_lines(only), plots.effort_lines(only)):
        assert all(len(xs) == health.lengths[s] for xs in data["xs"])
        for ys in data["ys"]:
            y = np.asarray(ys, dtype=float)
            assert np.all(np.isnan(y) | (np.abs(y) < 1e12))
    pts, trails = plots.agent_snapshot(only, len(only.t) - 1)
    assert all(math.isnan(v) for v in pts["x"])  # past the sound part: no point
    assert all(len(xs) <= health.lengths[s] for xs in trails["xs"])
    bounds = plots.agent_bounds(only)
    assert max(map(abs, bounds)) < 2 * limit


def test_a_partial_result_without_sample_paths_draws_nothing():
    sc = engine.presets.paper_directed(n_paths=4, T=0.1, dt=1e-2, n_sample_paths=0)
    res = engine.simulate(sc)
    assert plots.drawable_paths(res) == [] and plots.drawable_path(res) is None
    assert plots.relative_state_lines(res, 0)["xs"] == []
    assert plots.gain_sample_lines(res)["xs"] == []
    assert plots.agent_snapshot(res, 0) == (plots.empty_points(), plots.empty_lines(("agent",)))

