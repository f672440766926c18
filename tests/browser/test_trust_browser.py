"""The trust read-outs in headless Chromium: the interval band and the heavy-tail note on the
default page, the median switch (read through the browser's Bokeh document), "Check dt" with
its verdict and one-click advice. Screenshots of the errors plot go to test-artifacts/.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_dashboard import open_app

pytestmark = pytest.mark.browser


def _as_browser(y) -> list:
    """A float array as the page's data reads back (non-finite values as None)."""
    return [float(v) if np.isfinite(v) else None for v in np.asarray(y, dtype=float)]


def _second(columns: list) -> list:
    """The second curve of a multi-line column (empty while the data has not arrived)."""
    return columns[1] if len(columns) > 1 else []


def _close(got, want, rtol=1e-12) -> bool:
    if len(got) != len(want):
        return False
    return all((a is None and b is None) or (a is not None and b is not None
                                             and abs(a - b) <= rtol * abs(b))
               for a, b in zip(got, want, strict=True))


def test_heavy_tail_note_median_switch_and_check_dt(page, app_server):
    page.set_viewport_size({"width": 1600, "height": 2200})
    app = open_app(page, app_server)  # the paper's directed example: x₂'s mean is heavy-tailed
    res = app.state.result
    n = res.scenario.n_states

    # the 95 % band of the means and the note beside the errors plot
    # "Done" can reach the page a moment before the final result's plot data: wait for it
    app.wait(lambda: len(app.column("error_ci", "xs")) >= n, "the interval bands", 30)
    assert set(app.column("error_ci", "label")) == {"95 % interval of the mean"}
    note = page.locator(".heavy-tail-note")
    app.wait(lambda: note.is_visible(), "the heavy-tail note", 30)
    # the note may first show a partial result's numbers: wait for the final run's
    app.wait(lambda: f"of its {res.n_paths_used:,} paths" in app.text(".heavy-tail-note"),
             "the final run's note", 30)
    text = app.text(".heavy-tail-note")
    assert "Σᵢ(xᵢ₂ − x₀₂)²" in text and "The median is the reliable figure here." in text
    assert app.column("error_heavy", "x0")  # the flagged stretch is marked
    block = page.locator(".block-errors")
    block.scroll_into_view_if_needed()
    page.wait_for_timeout(400)
    app.shot("trust_errors_mean", block)
    app.shot("trust_plots", page.locator(".plots-box"))

    # the median switch: the thick curves become the medians, the means go thin
    mean = res.ms_component_error
    median = res.component_error_quantiles[list(res.quantile_levels).index(0.5)]
    app.wait(lambda: _close(_second(app.column("error_totals", "ys")), _as_browser(mean[:, 1])),
             "the final run's means as the thick curves", 30)
    page.locator(".median-toggle button").click()
    app.wait(lambda: _close(_second(app.column("error_totals", "ys")), _as_browser(median[:, 1])),
             "the medians as the thick curves", 20)
    assert _close(_second(app.column("error_means", "ys")), _as_browser(mean[:, 1]))
    assert all(lab.startswith("median") for lab in app.column("error_totals", "label"))
    page.wait_for_timeout(400)
    app.shot("trust_errors_median", block)
    page.locator(".median-toggle button").click()
    app.wait(lambda: app.column("error_means", "xs") == [], "the means back as thick curves", 20)

    # "Check dt" on the default scenario (implicit, dt = 1e-3)
    page.locator(".check-dt-button button").click()
    app.wait(lambda: "dt looks fine" in app.text(".check-dt-alert"), "the verdict", 120)
    assert not page.locator(".apply-dt-button").is_visible()

    # ... and on the teaching preset whose step is too large for Euler
    page.locator(".preset-step_too_large button").click()
    app.wait(lambda: app.state.preset_key == "step_too_large", "the preset", 30)
    app.wait(lambda: not page.locator(".check-dt-alert").is_visible(),
             "the old verdict to go with its scenario", 20)
    app.wait_idle()
    page.locator(".check-dt-button button").click()
    app.wait(lambda: "dt is too large" in app.text(".check-dt-alert"), "the verdict", 120)
    assert "try scheme 'implicit'" in app.text(".check-dt-alert")
    apply = page.locator(".apply-scheme-button button")
    app.wait(lambda: apply.is_visible(), "the apply button", 10)
    assert "implicit" in apply.inner_text()
    page.mouse.move(5, 5)  # no button tooltip over the advice
    page.locator(".status-row").scroll_into_view_if_needed()
    page.wait_for_timeout(300)
    app.shot("trust_check_dt", page.locator(".status-row"))
    app.shot("trust_check_dt_verdict", page.locator(".check-dt-alert"))
    apply.click()
    app.wait(lambda: app.state.scenario.scheme == "implicit", "the implicit scheme", 20)
    app.wait(lambda: not page.locator(".check-dt-alert").is_visible(), "the verdict to go", 20)
    app.wait_idle()
    assert app.errors() == []


def test_exact_curve_and_rate_interval_in_the_page(page, app_server):
    import engine
    from app.server.sharing import encode_view

    sc = engine.presets.paper_directed(protocol="none", noise_scale=0.1, n_paths=50, T=3.0)
    app = open_app(page, app_server, query=f"?s={encode_view(sc)}")
    app.wait(lambda: app.column("error_exact", "xs"), "the exact curves", 60)
    t = np.asarray(app.column("error_exact", "xs")[0], dtype=float)
    exact = engine.exact_second_moment(sc, t, quantity="component_error")
    assert _close(app.column("error_exact", "ys")[0], _as_browser(exact[:, 0]), rtol=1e-9)
    assert "exact curves" in app.text(".errors-caption")
    app.wait(lambda: not app.state.compare_running, "the comparison", 120)
    app.wait(lambda: "95 % interval" in app.text(".compare-table"), "the rate intervals", 30)
    fit = app.state.comparison_fits[0.0]
    from app.render.plot_trust import rate_text

    assert rate_text(fit) in app.text(".compare-table")
    block = page.locator(".block-errors")
    block.scroll_into_view_if_needed()
    page.wait_for_timeout(400)
    app.shot("trust_errors_exact", block)
    assert app.errors() == []
