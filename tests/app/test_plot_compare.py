"""The γ comparison's relative view: ratios against NumPy on real engine runs, and the panel.

The scenario is the teaching preset where γ matters (``gamma_speeds_adaptation``: the gains
start at 0.01 and e^{γt} lets them grow), shortened: E|ϑ|² at γ = 1 falls below γ = 0's.
"""

from types import SimpleNamespace

import numpy as np
import pytest

import engine
from app.components.comparison_panel import ComparisonPanel
from app.render import plot_compare
from app.render.figures import TimeFigures
from app.state.state import ExplorerState


def teaching(**changes):
    base = dict(n_paths=12, T=3.0, dt=1e-2)
    base.update(changes)
    return engine.presets.gamma_speeds_adaptation(**base)


@pytest.fixture(scope="module")
def runs():
    sc = teaching()
    results = {g: engine.simulate(sc.replace(gamma=g)) for g in (0.0, 1.0)}
    fits = {g: engine.fit_rate(r) for g, r in results.items()}
    return results, fits


def _fake(result, ms_disagreement):
    """``result`` with another E|ϑ|² curve (everything the comparison reads)."""
    return SimpleNamespace(t=result.t, ms_disagreement=np.asarray(ms_disagreement, float),
                           ms_relative_error=result.ms_relative_error,
                           n_paths_used=result.n_paths_used, scenario=result.scenario)


# ------------------------------------------------------------------ the ratio itself
def test_ratio_curve_is_the_quotient_with_gaps_never_inf():
    y = np.array([2.0, 3.0, 1.0, np.inf, 5.0, 0.0, 4.0])
    ref = np.array([1.0, 0.0, np.nan, 2.0, -1.0, 2.0, 8.0])
    r = plot_compare.ratio_curve(y, ref)
    expected = np.array([2.0, np.nan, np.nan, np.nan, np.nan, np.nan, 0.5])
    np.testing.assert_array_equal(r, expected)
    assert not np.isinf(r).any()


def test_ratio_curve_interpolates_a_reference_on_another_grid():
    t = np.linspace(0.0, 2.0, 21)
    t_ref = np.linspace(0.0, 1.0, 6)
    ref = np.exp(-3.0 * t_ref)  # log-linear: log interpolation is exact
    y = np.exp(-t)
    r = plot_compare.ratio_curve(y, ref, t, t_ref)
    inside = t <= 1.0 + 1e-12
    np.testing.assert_allclose(r[inside], np.exp(2.0 * t[inside]), rtol=1e-12)
    assert np.isnan(r[~inside]).all()  # beyond the reference's grid: not drawn
    with pytest.raises(ValueError, match="`reference` has shape"):
        plot_compare.ratio_curve(y, ref)


# ------------------------------------------------------------------ on simulated runs
def test_relative_lines_are_the_ratio_to_the_first_gamma(runs):
    results, fits = runs
    d = plot_compare.relative_lines(results, fits)
    assert d["gamma"] == [0.0, 1.0]
    r0, r1 = results[0.0].ms_disagreement, results[1.0].ms_disagreement
    with np.errstate(divide="ignore", invalid="ignore"):
        expected = np.asarray(r1, float) / np.asarray(r0, float)
    np.testing.assert_allclose(d["ys"][1], expected, rtol=1e-12)
    np.testing.assert_array_equal(d["ys"][0], np.ones(len(r0)))  # the reference: flat 1
    np.testing.assert_array_equal(d["xs"][1], results[1.0].t)
    # γ matters here: by T the γ = 1 curve is well below the γ = 0 one
    assert d["ys"][1][-1] < 0.8
    assert d["label"][0].endswith("(reference)") and "(reference)" not in d["label"][1]
    assert "fitted rate" in d["label"][1]
    # the same colours as the curves as they are
    assert d["color"] == plot_compare.comparison_lines(results, fits)["color"]


def test_relative_lines_per_component(runs):
    results, fits = runs
    for k in range(results[0.0].scenario.n_states):
        d = plot_compare.relative_lines(results, fits, component=k)
        e0 = results[0.0].ms_relative_error[:, :, k].sum(axis=1)
        e1 = results[1.0].ms_relative_error[:, :, k].sum(axis=1)
        np.testing.assert_allclose(d["ys"][1], e1 / e0, rtol=1e-12)


def test_relative_lines_leave_gaps_where_the_reference_is_zero(runs):
    results, fits = runs
    ref = np.array(results[0.0].ms_disagreement, dtype=float)
    ref[[5, 6, 20]] = 0.0
    ref[30] = np.nan
    faked = {0.0: _fake(results[0.0], ref), 1.0: results[1.0]}
    d = plot_compare.relative_lines(faked, fits)
    y1 = np.asarray(results[1.0].ms_disagreement, float)
    for i in range(len(ref)):
        if i in (5, 6, 20, 30):
            assert np.isnan(d["ys"][1][i]) and np.isnan(d["ys"][0][i])
        else:
            assert d["ys"][1][i] == pytest.approx(y1[i] / ref[i], rel=1e-12)
    assert not any(np.isinf(y).any() for y in d["ys"])


def test_relative_lines_empty_and_single():
    assert plot_compare.relative_lines({}, {})["xs"] == []
    sc = teaching(n_paths=4, T=0.5)
    res = engine.simulate(sc)
    d = plot_compare.relative_lines({0.5: res}, {})
    assert d["gamma"] == [0.5]
    np.testing.assert_array_equal(d["ys"][0], np.ones(len(res.t)))


def test_relative_bounds_centre_the_axis_on_one(runs):
    results, fits = runs
    d = plot_compare.relative_lines(results, fits)
    b = plot_compare.relative_bounds(d)
    lo, hi = b["y"]
    assert lo * hi == pytest.approx(1.0)  # symmetric in log around 1
    finite = np.concatenate([y[np.isfinite(y)] for y in d["ys"]])
    assert lo <= finite.min() and finite.max() <= hi
    assert hi == pytest.approx(max(1 / finite.min(), finite.max()))
    flat = plot_compare.relative_bounds({"xs": [np.arange(3.0)], "ys": [np.ones(3)]})
    assert flat["y"][1] == pytest.approx(10 ** plot_compare.MIN_HALF_DECADES)
    assert plot_compare.relative_bounds({"xs": [], "ys": []})["y"][0] < 1


# ------------------------------------------------------------------ fits and labels
def test_fit_lines_are_the_fits_in_a_darker_shade(runs):
    results, fits = runs
    base = plot_compare.comparison_fit_lines(results, fits)
    f = plot_compare.fit_lines(results, fits)
    assert len(f["xs"]) == 2 and f["label"] == ["fit γ = 0", "fit γ = 1"]
    for a, b in zip(f["ys"], base["ys"], strict=True):
        np.testing.assert_array_equal(a, b)
    for dark, own in zip(f["color"], base["color"], strict=True):
        assert dark != own
        d = [int(dark[i:i + 2], 16) for i in (1, 3, 5)]
        o = [int(own[i:i + 2], 16) for i in (1, 3, 5)]
        assert all(x <= y for x, y in zip(d, o, strict=True)) and sum(d) < sum(o)
    assert plot_compare.darken("#ffffff", 0.5) == "#808080"
    assert plot_compare.darken("red") == "red"


def test_labels():
    assert plot_compare.ratio_label(None, 0.0) == "E|ϑ|²(γ) / E|ϑ|²(γ = 0)"
    assert plot_compare.ratio_label(1, 0.5) == "Σᵢ E|xᵢ₂ − x₀₂|²(γ) / (γ = 0.5)"
    assert plot_compare.view_options(0.0) == {"as is": "as_is", "relative to γ = 0": "relative"}
    assert plot_compare.reference_gamma({}, [0.5, 2.0]) == 0.5
    assert plot_compare.reference_gamma({}, []) is None


# ------------------------------------------------------------------ the panel
@pytest.fixture(scope="module")
def panel():
    state = ExplorerState(teaching(n_paths=8, T=2.0), compare_gammas="0, 1")
    assert state.wait_idle(180)
    figs = TimeFigures()
    yield ComparisonPanel(state, figs), state, figs
    state.close()


def test_the_switch_draws_ratios_and_back(panel):
    cmp, state, figs = panel
    assert cmp.compare_view.value == "as_is"
    assert dict(cmp.compare_view.options) == {"as is": "as_is",
                                              "relative to γ = 0": "relative"}
    as_is = figs.comparison_lines.data
    r0 = np.asarray(state.comparison[0.0].ms_disagreement, float)
    r1 = np.asarray(state.comparison[1.0].ms_disagreement, float)
    np.testing.assert_allclose(as_is["ys"][1], r1)
    assert len(figs.comparison_fits.data["xs"]) == 2  # the fits are drawn as they are
    assert not figs.comparison_unity.visible

    cmp.compare_view.value = "relative"
    d = figs.comparison_lines.data
    assert d["gamma"] == [0.0, 1.0]
    np.testing.assert_allclose(d["ys"][1], r1 / r0, rtol=1e-12)
    np.testing.assert_array_equal(d["ys"][0], np.ones_like(r0))
    assert figs.comparison_fits.data["xs"] == []  # hidden in the relative view
    assert figs.comparison_unity.visible and figs.comparison_unity.location == 1.0
    assert figs.comparison.yaxis[0].axis_label == "E|ϑ|²(γ) / E|ϑ|²(γ = 0)"
    assert type(figs.comparison.y_scale).__name__ == "LogScale"
    lo, hi = figs.comparison_bounds.data["y"]
    assert lo * hi == pytest.approx(1.0) and lo <= np.nanmin(d["ys"][1])
    assert list(figs.comparison.y_range.renderers) == [figs.comparison_bounds_renderer]

    cmp.compare_quantity.value = "x₁"
    d = figs.comparison_lines.data
    e0 = state.comparison[0.0].ms_relative_error[:, :, 0].sum(axis=1)
    e1 = state.comparison[1.0].ms_relative_error[:, :, 0].sum(axis=1)
    np.testing.assert_allclose(d["ys"][1], e1 / e0, rtol=1e-12)
    assert figs.comparison.yaxis[0].axis_label.endswith("(γ = 0)")

    cmp.compare_quantity.value = "E|ϑ|²"
    cmp.compare_view.value = "as_is"
    np.testing.assert_allclose(figs.comparison_lines.data["ys"][1], r1)
    assert len(figs.comparison_fits.data["xs"]) == 2
    assert not figs.comparison_unity.visible and list(figs.comparison.y_range.renderers) == []
    assert figs.comparison.yaxis[0].axis_label == "E|ϑ(t)|²"
    assert state.ui_error == ""


def test_fits_have_legend_entries_and_a_visible_style(panel):
    _cmp, _state, figs = panel
    legend = figs.comparison.legend[0]
    fit_items = [i for i in legend.items if figs.comparison_fit_renderer in i.renderers]
    assert len(fit_items) == 1 and fit_items[0].label.field == "label"
    assert figs.comparison_fits.data["label"] == ["fit γ = 0", "fit γ = 1"]
    glyph = figs.comparison_fit_renderer.glyph
    assert glyph.line_dash != figs.comparison_curve_renderer.glyph.line_dash
    # darker than the curve it lies on
    assert set(figs.comparison_fits.data["color"]).isdisjoint(
        figs.comparison_lines.data["color"])


def test_the_reference_follows_the_first_gamma_and_the_choice_is_kept(panel):
    cmp, state, figs = panel
    cmp.compare_view.value = "relative"
    state.compare_gammas = "2, 0.5"
    assert state.wait_idle(180)
    assert sorted(state.comparison) == [0.5, 2.0]
    assert cmp.compare_view.value == "relative"
    assert "relative to γ = 0.5" in cmp.compare_view.options
    d = figs.comparison_lines.data
    r05 = np.asarray(state.comparison[0.5].ms_disagreement, float)
    r2 = np.asarray(state.comparison[2.0].ms_disagreement, float)
    np.testing.assert_allclose(d["ys"][1], r2 / r05, rtol=1e-12)
    assert figs.comparison.yaxis[0].axis_label == "E|ϑ|²(γ) / E|ϑ|²(γ = 0.5)"
    state.compare_gammas = "zero"  # refused: the drawn curves (and their reference) stay
    assert cmp.compare_view.value == "relative" and "relative to γ = 0.5" in \
        cmp.compare_view.options
    assert state.ui_error == ""


def test_the_table_reuses_the_pages_graph_analysis(panel, monkeypatch):
    """A redraw of the γ table checks each row's theorems on the event loop: with the page's
    graph analysis, not a fresh one per row (tens of ms each, more at large N)."""
    import engine.theory

    cmp, state, figs = panel
    calls = []
    real = engine.theory.analyze_graph
    monkeypatch.setattr(engine.theory, "analyze_graph",
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    cmp._draw()
    assert len(state.comparison) >= 2
    assert all(f"γ = {g:g}</td>" in cmp.compare_table.object for g in state.comparison)
    assert calls == []
    # the guarantee column is the report of each row's own scenario
    for g in state.comparison:
        rep = engine.check_theorems(state.comparison[g].scenario)
        want = f"δ = {rep.delta:.3g} (Thm 3.2)" if rep.rate_guaranteed else "none"
        assert want in cmp.compare_table.object
