"""The γ comparison's view switch in headless Chromium: "as is" and "relative to γ = 0".

The preset is the teaching case where γ matters (``gamma_speeds_adaptation``): its curves
differ by a factor of thousands at T. The ratios are read from the browser's Bokeh document
and checked against the server's results divided with NumPy; screenshots of both views go
to test-artifacts/.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_dashboard import ARTIFACTS, open_app

pytestmark = pytest.mark.browser

JS_MODEL = """([name, attr]) => {
  const m = Bokeh.documents[0].get_model_by_name(name);
  return m == null ? null : m[attr];
}"""

#: The comparison figure's y range as the browser computed it.
JS_Y_RANGE = """() => {
  const r = Bokeh.documents[0].get_model_by_name('comparison_figure').y_range;
  return [r.start, r.end];
}"""


def _ratio(num, den) -> np.ndarray:
    num, den = np.asarray(num, float), np.asarray(den, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = num / den
    r[~np.isfinite(r) | (den <= 0) | (r <= 0)] = np.nan
    return r


def _as_array(values) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=float)


def test_the_view_switch_draws_ratios_to_the_first_gamma(page, app_server):
    page.set_viewport_size({"width": 1600, "height": 1400})
    app = open_app(page, app_server)
    page.locator(".preset-gamma_speeds_adaptation button").click()
    app.wait(lambda: app.state.preset_key == "gamma_speeds_adaptation", "the preset", 30)
    app.wait_idle()
    app.wait(lambda: not app.state.compare_running and app.state.comparison_is_current,
             "the preset's comparison", 180)
    results = app.state.comparison
    assert sorted(results) == [0.0, 0.5, 1.0]
    app.wait(lambda: app.column("comparison_lines", "gamma") == [0.0, 0.5, 1.0],
             "three curves in the browser", 30)
    card = page.locator(".comparison-card")
    card.scroll_into_view_if_needed()

    # as is: the curves, and a fitted line for each
    app.wait(lambda: len(app.column("comparison_fits", "xs") or []) == 3, "three fits", 30)
    assert app.column("comparison_fits", "label") == ["fit γ = 0", "fit γ = 0.5", "fit γ = 1"]
    np.testing.assert_allclose(_as_array(app.column("comparison_lines", "ys")[2]),
                               np.asarray(results[1.0].ms_disagreement, float), rtol=1e-12)
    assert page.evaluate(JS_MODEL, ["comparison_unity", "visible"]) is False
    page.wait_for_timeout(400)
    app.shot("comparison_as_is", card)

    # relative to γ = 0
    page.locator(".compare-view button", has_text="relative to γ = 0").click()
    app.wait(lambda: app.column("comparison_fits", "xs") == [], "the fits hidden", 20)
    app.wait(lambda: page.evaluate(JS_MODEL, ["comparison_unity", "visible"]),
             "the line at 1", 20)
    ys = app.column("comparison_lines", "ys")
    reference = results[0.0].ms_disagreement
    for j, g in enumerate((0.0, 0.5, 1.0)):
        expected = _ratio(results[g].ms_disagreement, reference)
        got = _as_array(ys[j])
        np.testing.assert_array_equal(np.isnan(got), np.isnan(expected))
        np.testing.assert_allclose(got, expected, rtol=1e-12)
    assert np.nanmax(np.abs(_as_array(ys[0]) - 1.0)) == 0.0  # γ = 0 is the flat line 1
    assert _as_array(ys[2])[-1] < 0.01  # γ = 1 ends far below γ = 0 (the preset's claim)
    labels = app.column("comparison_lines", "label")
    assert labels[0].endswith("(reference)")
    # the browser's axis is centred on 1 (in log) and holds every ratio
    app.wait(lambda: (lambda r: r[0] and r[1] and abs(np.log10(r[0] * r[1])) < 1e-6)(
        page.evaluate(JS_Y_RANGE)), "a y range centred on 1", 20)
    lo, hi = page.evaluate(JS_Y_RANGE)
    finite = np.concatenate([_as_array(y) for y in ys])
    finite = finite[np.isfinite(finite)]
    assert lo <= finite.min() and finite.max() <= hi
    assert page.evaluate(JS_MODEL, ["comparison_figure", "y_scale"]) is not None
    page.wait_for_timeout(400)
    app.shot("comparison_relative", card)

    # per component: Σ_i E|x_i1 − x_01|² relative to γ = 0
    page.locator(".compare-quantity button", has_text="x₁").click()
    e = {g: results[g].ms_relative_error[:, :, 0].sum(axis=1) for g in results}
    app.wait(lambda: np.allclose(_as_array(app.column("comparison_lines", "ys")[1]),
                                 _ratio(e[0.5], e[0.0]), rtol=1e-12, equal_nan=True),
             "the x₁ ratios", 20)
    page.wait_for_timeout(400)
    app.shot("comparison_relative_x1", card)

    # and back: the curves as they are, with their fits
    page.locator(".compare-quantity button", has_text="E|ϑ|²").click()
    page.locator(".compare-view button", has_text="as is").click()
    app.wait(lambda: len(app.column("comparison_fits", "xs") or []) == 3, "the fits back", 20)
    np.testing.assert_allclose(_as_array(app.column("comparison_lines", "ys")[1]),
                               np.asarray(results[0.5].ms_disagreement, float), rtol=1e-12)
    assert page.evaluate(JS_MODEL, ["comparison_unity", "visible"]) is False
    assert (ARTIFACTS / "comparison_relative.png").exists()
    assert app.errors() == []


def test_gammas_that_agree_are_flat_lines_at_one(page, app_server):
    """The opening page (the paper's directed example): γ does not change E|ϑ|² much, and
    the relative view says so with flat lines on an axis of at least 10^±0.1 around 1."""
    app = open_app(page, app_server)
    app.wait(lambda: not app.state.compare_running and app.state.comparison_is_current,
             "the comparison", 180)
    results = app.state.comparison
    card = page.locator(".comparison-card")
    card.scroll_into_view_if_needed()
    page.locator(".compare-view button", has_text="relative to γ = 0").click()
    app.wait(lambda: app.column("comparison_fits", "xs") == [], "the relative view", 20)
    ys = app.column("comparison_lines", "ys")
    g0 = min(results)
    for j, g in enumerate(sorted(results)):
        expected = _ratio(results[g].ms_disagreement, results[g0].ms_disagreement)
        np.testing.assert_allclose(_as_array(ys[j]), expected, rtol=1e-12)
    app.wait(lambda: (lambda r: r[0] and r[1] and abs(np.log10(r[0] * r[1])) < 1e-6)(
        page.evaluate(JS_Y_RANGE)), "a y range centred on 1", 20)
    lo, hi = page.evaluate(JS_Y_RANGE)
    assert hi >= 10 ** 0.1 and lo <= 10 ** -0.1
    page.wait_for_timeout(400)
    app.shot("comparison_relative_flat", card)
    assert app.errors() == []
