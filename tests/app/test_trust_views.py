"""The engine's trust read-outs in the page: interval bands, the heavy-tail note and the median
switch, the fitted rate's interval, the "Check dt" action and the exact curves (docs/TRUST.md).

The sources are compared with the Result's own arrays; the heavy and light cases are the ones
docs/TRUST.md measures (paper_directed, T = 2, Euler, 2,000 paths, seed 7; noise 1 and 0.1).
"""

import html
import re
import threading

import numpy as np
import pytest

import engine
from app.components.dashboard import create_app
from app.render import plot_trust, plots
from app.server.serving import Limits
from app.state import jobs as app_jobs
from app.state import runs as app_runs
from app.state.presets import load_presets


def shown(alert) -> str:
    """The text an alert displays (its object is escaped Markdown)."""
    return html.unescape(re.sub(r"\\(.)", r"\1", alert.object)).replace("<br>", "\n")


def heavy_case(**changes):
    kw = dict(T=2, scheme="euler", n_paths=2000, seed=7)
    kw.update(changes)
    return engine.presets.paper_directed(**kw)


def open_dashboard(scenario):
    d = create_app(scenario).dashboard
    assert d.state.wait_idle(180)
    return d


@pytest.fixture(scope="module")
def heavy():
    d = open_dashboard(heavy_case())
    yield d
    d.state.close()


@pytest.fixture(scope="module")
def light():
    d = open_dashboard(heavy_case(noise_scale=0.1))
    yield d
    d.state.close()


def _finite_patch(t, low, high):
    """What a band over the finite, drawable records is (as plots draws it on a log axis)."""
    ok = np.isfinite(low) & np.isfinite(high) & (high > 0)
    lo = np.maximum(low, plots.LOG_FLOOR)
    return (np.concatenate([t[ok], t[ok][::-1]]),
            np.concatenate([lo[ok], high[ok][::-1]]))


# ==================================================================== interval bands
def test_error_band_data_are_the_results_intervals(light):
    res = light.state.result
    ci = res.component_error_ci
    data = light.figs.error_ci.data
    assert len(data["xs"]) == res.scenario.n_states
    assert set(data["label"]) == {plot_trust.CI_LABEL}
    for k in range(res.scenario.n_states):
        xs, ys = _finite_patch(res.t, ci[0, :, k], ci[1, :, k])
        np.testing.assert_array_equal(data["xs"][k], xs)
        np.testing.assert_array_equal(data["ys"][k], ys)
    # the band brackets the plotted mean
    mean = res.ms_component_error
    assert np.all(ci[0] <= mean * (1 + 1e-12)) and np.all(mean <= ci[1] * (1 + 1e-12))


def test_a_heavy_components_band_is_left_out_where_it_is_flagged(heavy):
    res = heavy.state.result
    ci = res.component_error_ci
    data = heavy.figs.error_ci.data
    blue, red = plots.COMPONENT_PALETTE[:2]
    # the first component is never flagged: its whole interval, as the Result has it
    (k0,) = [j for j, c in enumerate(data["color"]) if c == blue]
    xs, ys = _finite_patch(res.t, ci[0, :, 0], ci[1, :, 0])
    np.testing.assert_array_equal(data["xs"][k0], xs)
    np.testing.assert_array_equal(data["ys"][k0], ys)
    # the second: only outside its marked stretches, and there exactly the Result's interval
    strips = heavy.figs.error_heavy.data
    inside = np.zeros(len(res.t), dtype=bool)
    for a, b in zip(strips["x0"], strips["x1"], strict=True):
        inside |= (res.t >= a) & (res.t <= b)
    assert inside.mean() > 0.9
    outside = ~inside
    pieces = [j for j, c in enumerate(data["color"]) if c == red]
    drawn_t = np.concatenate([np.asarray(data["xs"][j])[: len(data["xs"][j]) // 2]
                              for j in pieces]) if pieces else np.array([])
    xs, _ys = _finite_patch(res.t[outside], ci[0, outside, 1], ci[1, outside, 1])
    np.testing.assert_array_equal(np.sort(drawn_t), np.sort(xs[: len(xs) // 2]))
    for j in pieces:
        n = len(data["xs"][j]) // 2
        rec = np.searchsorted(res.t, np.asarray(data["xs"][j])[:n])
        np.testing.assert_array_equal(np.asarray(data["ys"][j])[n:][::-1], ci[1, rec, 1])


def test_gain_band_data_are_the_results_intervals(heavy):
    res = heavy.state.result
    ci = res.mean_gain_ci
    data = heavy.figs.gain_ci.data
    assert len(data["xs"]) == min(res.scenario.n_agents, 8)
    for i, (xs, ys) in enumerate(zip(data["xs"], data["ys"], strict=True)):
        np.testing.assert_array_equal(xs, np.concatenate([res.t, res.t[::-1]]))
        np.testing.assert_array_equal(ys, np.concatenate([ci[0, :, i], ci[1, ::-1, i]]))


def test_the_interval_checkboxes_hide_the_bands_and_their_legend_entries(heavy):
    figs = heavy.figs
    assert figs.error_ci_renderer.visible and figs.gain_ci_renderer.visible  # on by default

    def entry(fig, renderer):
        return next(i for i in fig.legend[0].items if renderer in i.renderers)

    assert entry(figs.errors, figs.error_ci_renderer).label.value == plot_trust.CI_LABEL
    heavy.results.errors_ci_toggle.value = False
    assert not figs.error_ci_renderer.visible
    assert not entry(figs.errors, figs.error_ci_renderer).visible
    assert figs.gain_ci_renderer.visible  # each plot has its own checkbox
    heavy.results.gains_ci_toggle.value = False
    assert not figs.gain_ci_renderer.visible
    heavy.results.errors_ci_toggle.value = heavy.results.gains_ci_toggle.value = True
    assert figs.error_ci_renderer.visible and entry(figs.errors, figs.error_ci_renderer).visible
    assert figs.gain_ci_renderer.visible


def test_results_without_intervals_draw_no_band(heavy):
    import dataclasses

    old = dataclasses.replace(heavy.state.result, component_error_ci=None, mean_gain_ci=None,
                              component_heavy_tailed=None, disagreement_heavy_tailed=None)
    assert plot_trust.error_ci_bands(old)["xs"] == []
    assert plot_trust.gain_ci_bands(old)["xs"] == []
    assert plot_trust.heavy_tails(old) == []


# ==================================================================== heavy tails
def test_heavy_tail_note_for_the_papers_second_component(heavy):
    res = heavy.state.result
    assert heavy.results.heavy_alert.visible
    text = shown(heavy.results.heavy_alert)
    assert "Σᵢ(xᵢ₂ − x₀₂)²" in text and "xᵢ₁" not in text
    assert "of its 2,000 paths" in text
    assert "The median is the reliable figure here." in text
    flagged = res.component_heavy_tailed[1:, 1]
    assert f"on {100 * flagged.mean():.0f} % of the records" in text
    share = np.where(res.component_heavy_tailed[:, 1], res.component_top_share[:, 1], -1)
    r = int(np.argmax(share))
    assert f"holds {100 * share[r]:.0f} % of the sum at t = {res.t[r]:.3g}" in text
    assert heavy.results.median_toggle.color == "warning"


def test_the_flagged_stretch_is_marked_on_the_plot(heavy):
    res = heavy.state.result
    strips = heavy.figs.error_heavy.data
    assert strips["x0"] and len(strips["x0"]) == len(strips["x1"])
    covered = np.zeros(len(res.t), dtype=bool)
    for a, b in zip(strips["x0"], strips["x1"], strict=True):
        covered |= (res.t >= a) & (res.t <= b)
    flagged = res.component_heavy_tailed[:, 1] & (res.t > 0)
    assert covered[flagged].all()
    assert not covered[0]  # t = 0 (all paths start alike) is never part of it


def test_no_heavy_tail_note_for_the_light_case(light):
    res = light.state.result
    assert not res.component_heavy_tailed.any()
    assert not light.results.heavy_alert.visible
    assert light.figs.error_heavy.data["x0"] == []
    assert light.results.median_toggle.color == "default"


def test_heavy_rule_needs_a_share_of_the_records(heavy):
    import dataclasses

    res = heavy.state.result
    few = np.zeros_like(res.component_heavy_tailed)
    few[1:10, 1] = True  # 9 of 500 records: noise of the per-record flag, no note
    assert plot_trust.heavy_tails(dataclasses.replace(res, component_heavy_tailed=few)) == []
    many = np.zeros_like(res.component_heavy_tailed)
    many[1:101, 0] = True  # 20 %
    (found,) = plot_trust.heavy_tails(dataclasses.replace(res, component_heavy_tailed=many))
    assert found.component == 0 and found.fraction == pytest.approx(0.2)


def test_the_median_switch_swaps_the_main_curve(heavy):
    res = heavy.state.result
    figs = heavy.figs
    n = res.scenario.n_states
    mean = res.ms_component_error
    median = res.component_error_quantiles[list(res.quantile_levels).index(0.5)]
    for k in range(n):
        np.testing.assert_array_equal(figs.error_totals.data["ys"][k],
                                      plots._clean(mean[:, k], log=True))
    assert figs.error_means.data["xs"] == []
    heavy.results.median_toggle.value = True
    try:
        for k in range(n):
            np.testing.assert_array_equal(figs.error_totals.data["ys"][k],
                                          plots._clean(median[:, k], log=True))
            np.testing.assert_array_equal(figs.error_means.data["ys"][k],
                                          plots._clean(mean[:, k], log=True))
        assert all(label.startswith("median") for label in figs.error_totals.data["label"])
        assert all(label.startswith("mean") for label in figs.error_means.data["label"])
        # the 10–90 % band stays, and the median lies inside it
        assert len(figs.error_band.data["xs"]) == n
        q = res.component_error_quantiles
        assert np.all(q[0] <= median) and np.all(median <= q[-1])
        # for the heavy component the mean is far above the median: that is the point
        assert mean[-1, 1] > 5 * median[-1, 1]
    finally:
        heavy.results.median_toggle.value = False
    np.testing.assert_array_equal(figs.error_totals.data["ys"][1],
                                  plots._clean(mean[:, 1], log=True))
    assert figs.error_means.data["xs"] == []


# ==================================================================== fitted rate's interval
def test_rate_interval_in_the_comparison_table(heavy):
    fits = heavy.state.comparison_fits
    assert sorted(fits) == [0.0, 0.5, 1.0]
    table = heavy.comparison.compare_table.object
    assert "fitted rate [95 % interval]" in table
    for fit in fits.values():
        assert np.isfinite(fit.rate_low) and fit.rate_low < fit.rate < fit.rate_high
        assert f"<td>{plot_trust.rate_text(fit)}" in table
        assert re.fullmatch(r"\d+\.\d+ \[\d+\.\d+, \d+\.\d+\]", plot_trust.rate_text(fit))


# ==================================================================== check dt
def test_check_dt_on_the_step_too_large_preset():
    scenario = load_presets()["step_too_large"].build()
    d = open_dashboard(scenario)
    try:
        assert not d.status.check_alert.visible and d.status.check_button.label == "Check dt"
        d.status.check_button.clicks += 1  # what a click does
        assert d.state.wait_idle(60)
        check = d.state.step_check
        assert check is not None and not check.ok
        assert d.status.check_alert.visible and d.status.check_alert.alert_type == "warning"
        assert "dt is too large" in shown(d.status.check_alert)
        assert shown(d.status.check_alert).endswith(check.message + ".")
        assert not d.status.check_button.disabled and not d.status.check_spinner.visible
        assert d.status.apply_scheme_button.visible and d.status.apply_scheme_button.label == \
            "Use scheme 'implicit'"
        dt_button = d.status.apply_dt_button
        assert dt_button.visible and dt_button.label == f"Use dt = {check.suggested_dt:.1g}"
        assert check.suggested_dt < min(trial.dt for trial in check.tried)  # none failed
        d.status.apply_scheme_button.clicks += 1
        assert d.state.scenario.scheme == "implicit"
        # the verdict was about the old scenario: it goes, with the buttons
        assert d.state.step_check is None and not d.status.check_alert.visible
        assert not d.status.apply_scheme_button.visible and not d.status.apply_dt_button.visible
        assert "press “Check dt” to check again" in shown(d.status.notice_alert)
        d.state.stop()
        assert d.state.wait_idle(120)
    finally:
        d.state.close()


def test_check_dt_on_a_benign_scenario_and_its_apply_dt():
    d = open_dashboard(engine.presets.paper_directed(noise_scale=0.1, scheme="euler",
                                                     n_paths=8, T=1.0, dt=1e-3))
    try:
        d.status._on_check_click()
        assert d.state.wait_idle(60)
        assert d.status.check_alert.alert_type == "success"
        assert "dt looks fine" in shown(d.status.check_alert)
        assert not d.status.apply_scheme_button.visible and not d.status.apply_dt_button.visible
        d.state.set(dt=0.02)  # a new scenario: the verdict goes
        assert not d.status.check_alert.visible
        d.status._on_check_click()
        assert d.state.wait_idle(60)
        assert "dt is too large" in shown(d.status.check_alert)
        assert d.status.apply_dt_button.visible and not d.status.apply_scheme_button.visible
        suggested = float(f"{d.state.step_check.suggested_dt:.1g}")
        d.status.apply_dt_button.clicks += 1
        assert d.state.scenario.dt == suggested
        assert d.state.wait_idle(60)
    finally:
        d.state.close()


def test_check_dt_shows_progress_and_a_stale_check_is_dropped(monkeypatch):
    d = open_dashboard(engine.presets.paper_directed(n_paths=8, T=1.0, dt=1e-3))
    gate = threading.Event()
    real = engine.check_step

    def slow_check(scenario, **kw):
        gate.wait(30)
        return real(scenario, **kw)

    monkeypatch.setattr(engine, "check_step", slow_check)
    try:
        d.status._on_check_click()
        assert d.state.check_running
        assert d.status.check_button.disabled and d.status.check_button.label == "Checking dt…"
        assert d.status.check_spinner.visible and d.status.check_spinner.value
        assert "Checking dt = 0.001" in shown(d.status.check_alert)
        d.state.set(gamma=0.3)  # the scenario changes while the check runs
        assert not d.state.check_running and not d.status.check_alert.visible
        assert not d.status.check_button.disabled
        gate.set()
        assert d.state.wait_idle(60)
        # dropped, never drawn
        assert d.state.step_check is None and not d.status.check_alert.visible
    finally:
        gate.set()
        d.state.close()


def test_check_dt_respects_the_servers_budget(monkeypatch):
    d = open_dashboard(engine.presets.paper_directed(n_paths=8, T=1.0, dt=1e-2))
    try:
        monkeypatch.setattr(app_runs, "LIMITS", Limits(max_run_work=1000))
        used = d.state.runs.work_used
        d.status._on_check_click()
        assert not d.state.check_running and d.state.step_check is None
        assert d.status.check_alert.alert_type == "danger"
        assert "limit per run" in shown(d.status.check_alert)
        assert d.state.runs.work_used == used
        monkeypatch.setattr(app_runs, "LIMITS", Limits(max_session_work=used + 10))
        d.status._on_check_click()
        assert "Not checked" in shown(d.status.check_alert)
        monkeypatch.undo()
        d.status._on_check_click()
        assert d.state.wait_idle(60)
        assert d.state.runs.work_used == used + app_jobs.check_work(d.state.scenario)
        assert d.status.check_alert.alert_type in ("success", "warning")
    finally:
        d.state.close()


# ==================================================================== exact curves
def test_exact_curve_for_protocol_none():
    sc = engine.presets.paper_directed(n_paths=50, T=2.0, dt=1e-3, protocol="none")
    d = open_dashboard(sc)
    try:
        data = d.figs.error_exact.data
        assert len(data["xs"]) == sc.n_states
        assert all(label.startswith("exact") for label in data["label"])
        t = np.asarray(data["xs"][0])
        expected = engine.exact_second_moment(sc, t, quantity="component_error")
        for k in range(sc.n_states):
            np.testing.assert_allclose(data["ys"][k], plots._clean(expected[:, k], log=True))
        assert t[0] == 0 and t[-1] == pytest.approx(sc.T)
        assert "exact curves" in d.results.errors_caption.object
        # the same quantity as the simulated curve: where no heavy tail feeds it (noise 0.1),
        # the first component's mean is within the scheme's weak error of it
        d.state.set(noise_scale=0.1)
        assert d.state.wait_idle(60)
        res = d.state.result
        exact = engine.exact_second_moment(res.scenario, res.t, quantity="component_error")
        np.testing.assert_allclose(res.ms_component_error[:, 0], exact[:, 0], rtol=1e-2)
        assert len(d.figs.error_exact.data["xs"]) == sc.n_states
        # a nonlinear protocol has no exact curve
        d.state.set(protocol="unified")
        assert d.state.wait_idle(60)
        assert d.figs.error_exact.data["xs"] == []
        assert d.state.exact_curves is None
        assert "exact" not in d.results.errors_caption.object
    finally:
        d.state.close()


def test_no_exact_curve_for_large_or_nonlinear_closed_loops():
    assert app_jobs.exact_applies(engine.presets.paper_directed(protocol="none"))
    assert not app_jobs.exact_applies(engine.presets.paper_directed())
    W = engine.presets.GRAPHS["ring"](31)  # N·n = 62 > 60
    big = engine.presets.paper_directed(protocol="none").replace(adjacency=W, c0=1.0, x0=None)
    assert not app_jobs.exact_applies(big)
    # undirected with its designed Γ ≠ 0: the engine refuses, the page draws nothing
    d = open_dashboard(engine.presets.paper_undirected(n_paths=8, T=1.0, dt=1e-2))
    try:
        assert d.state.exact_curves is None
        assert d.figs.error_exact.data["xs"] == []
    finally:
        d.state.close()
