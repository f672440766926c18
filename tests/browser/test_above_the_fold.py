"""What a first visitor sees without scrolling (1600×1000 and 1280×800): the hint of what to do
first, which closes and stays closed on reload, and the one-line result of the run."""

from __future__ import annotations

import pytest
from test_dashboard import open_app

pytestmark = pytest.mark.browser


@pytest.mark.parametrize("width, height", [(1600, 1000), (1280, 800)])
def test_hint_and_result_line_above_the_fold(page, app_server, width, height):
    page.set_viewport_size({"width": width, "height": height})
    app = open_app(page, app_server)
    hint = page.locator(".first-visit-hint .hint-box")
    app.wait(lambda: hint.is_visible(), "the first-visit hint", 30)
    assert "New here?" in hint.inner_text()
    line = page.locator(".result-summary")
    app.wait(lambda: "the agents agree" in app.text(".result-summary"), "the result line", 60)
    res = app.state.result
    d = res.ms_disagreement
    assert f"{d[0]:.3g} → {d[-1]:.3g}" in app.text(".result-summary")
    box = line.bounding_box()
    assert box is not None and box["y"] + box["height"] <= height, box  # above the fold
    app.shot(f"above_the_fold_{width}x{height}")

    page.locator(".hint-close").click()
    app.wait(lambda: not hint.is_visible(), "the hint to close", 10)
    app = open_app(page, app_server)  # a reload: the browser remembers the hint was closed
    app.wait(lambda: app.text(".result-summary"), "the result line after the reload", 60)
    hint = page.locator(".first-visit-hint .hint-box")
    app.wait(lambda: hint.count() > 0, "the hint's element (rendered, closed)", 30)
    assert not hint.is_visible()
    assert app.errors() == []
