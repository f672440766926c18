"""A lecture never gets stuck: each state a refused input or a failed run leaves behind clears.

Each test drives the page as a user would and reads what the browser shows (the computed
style of the plots, the editor's edges, the facts and theorem cards), not the server's state.
"""

from __future__ import annotations

import pytest
from test_dashboard import open_app

pytestmark = pytest.mark.browser

#: What the user sees of the time plots: their computed opacity and filter.
JS_LOOK = "(e) => { const s = getComputedStyle(e); return [s.opacity, s.filter]; }"


def _plots_look(page) -> list[str]:
    return page.locator(".plots-box").first.evaluate(JS_LOOK)


def test_the_plots_come_back_after_a_failed_run(page, app_server):
    # waits of 120 s: each step is a page redraw and a SARE check, which took over 30 s in a
    # CI run on a loaded 2-core machine (it takes about 5 s on a quiet one)
    app = open_app(page, app_server)
    assert _plots_look(page) == ["1", "none"]
    page.locator(".preset-noise_too_strong button").click()
    app.wait(lambda: app.state.preset_key == "noise_too_strong", "the preset", 120)
    app.wait(lambda: page.locator(".stale-results").is_visible(), "the stale banner", 120)
    opacity, filt = _plots_look(page)
    assert float(opacity) < 0.5 and "grayscale" in filt  # dimmed while they are not current
    page.locator(".preset-step_too_large button").click()
    app.wait(lambda: app.state.preset_key == "step_too_large", "the next preset", 120)
    app.wait_idle()
    app.wait(lambda: not page.locator(".stale-results").is_visible(), "the banner gone", 120)
    app.wait(lambda: _plots_look(page) == ["1", "none"],
             f"the plots shown in full again (they look {_plots_look(page)})", 120)
    assert app.errors() == []


def test_the_status_row_fits_a_1024_by_768_window(page, app_server):
    page.set_viewport_size({"width": 1024, "height": 768})
    app = open_app(page, app_server)
    width = page.evaluate("() => document.documentElement.clientWidth")
    for css in (".run-status", ".stop-button", ".rerun-button", ".reseed-button",
                ".check-dt-button"):
        box = page.locator(css).first.bounding_box()
        assert box is not None and box["width"] > 0, css
        assert 0 <= box["x"] and box["x"] + box["width"] <= width, (css, box, width)
    assert app.errors() == []
