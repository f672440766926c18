"""The Sweep tab in Chromium: `panel serve tests/browser/sweep_page.py` (the tab alone), a 3 × 3
sweep whose cells fill in, the heat map's values equal engine.simulate's, markup typed into a
range box shows as text, and a click on a cell hands that cell's scenario to ``on_load``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from _support import (
    JS_PANE_TEXT,
    open_page,
    panel_serve,
    wait_for,
)

import engine
from engine._sweep import derive_seeds

PAGE = Path(__file__).with_name("sweep_page.py")
HOSTILE = "<img src=x onerror=alert(1)>"
GAMMAS, NOISES = (0.0, 0.5, 1.0), (0.5, 1.0, 1.5)

JS_CELLS = """(col) => {
  const m = Bokeh.documents[0].get_model_by_name('sweep_cells');
  const d = m.data;
  const v = d instanceof Map ? d.get(col) : d[col];
  return Array.from(v, (x) => (typeof x === 'number' && !Number.isFinite(x)) ? null : x);
}"""
#: Every change of the heat map's data, as the number of computed cells at that moment.
JS_WATCH = """() => {
  window.__fills = [];
  const m = Bokeh.documents[0].get_model_by_name('sweep_cells');
  m.connect(m.properties.data.change, () => {
    const d = m.data;
    const s = d instanceof Map ? d.get('status') : d.status;
    window.__fills.push(Array.from(s).filter((x) => x === 'computed').length);
  });
}"""
#: Number of <img> elements inside an element, shadow roots included.
JS_IMAGES = """(el) => {
  let n = 0;
  const walk = (r) => { n += r.querySelectorAll('img').length;
    r.querySelectorAll('*').forEach((e) => e.shadowRoot && walk(e.shadowRoot)); };
  walk(el);
  return n;
}"""
#: Page pixel position of the centre of heat-map cell (x, y) in data coordinates.
JS_CELL_XY = """([x, y]) => {
  const doc = Bokeh.documents[0];
  const view = Bokeh.index.find_one(doc.get_model_by_name('sweep_figure'));
  const box = view.canvas_view.el.getBoundingClientRect();
  return [box.left + view.frame.x_scale.compute(x), box.top + view.frame.y_scale.compute(y)];
}"""


@pytest.fixture(scope="module")
def served():
    with panel_serve(PAGE, "--check-unused-sessions", "500",
                     "--unused-session-lifetime", "500") as port:
        yield f"http://127.0.0.1:{port}/{PAGE.stem}"


def fill(page, css: str, text: str) -> None:
    box = page.locator(f"{css} input")
    box.fill(text)
    box.press("Enter")


def text(page, css: str) -> str:
    return page.locator(css).first.evaluate(JS_PANE_TEXT) or ""


def expected_ms_ratio() -> list[float]:
    """The map's values computed here: engine.simulate of each cell (x-major rows)."""
    from sweep_page import BASE

    seed = derive_seeds(BASE.seed, 1)[0]
    out = []
    for g in GAMMAS:
        for s in NOISES:
            ms = engine.simulate(BASE.replace(gamma=g, noise_scale=s, seed=seed)).ms_disagreement
            out.append(ms[-1] / ms[0])
    return out


def test_sweep_fills_in_holds_the_values_and_loads_a_tapped_cell(page, served, artifacts):
    dialogs = open_page(page, served)
    # markup in a range box is refused as text, and nothing runs
    fill(page, ".sweep-x-from", HOSTILE)
    page.locator(".sweep-run button").click()
    wait_for(page, lambda: "cannot read" in text(page, ".sweep-message"), "the refusal")
    assert f"gamma from`: cannot read '{HOSTILE}' as a number" in text(page, ".sweep-message")
    page.wait_for_timeout(500)  # an onerror handler would have fired by now
    assert dialogs == []
    assert page.locator(".sweep-message").evaluate(JS_IMAGES) == 0  # text, not an <img>
    # a 3 × 3 sweep: γ 0, 0.5, 1 × noise 0.5, 1, 1.5, one seed
    for css, value in ((".sweep-x-from", "0"), (".sweep-x-to", "1"), (".sweep-x-points", "3"),
                       (".sweep-y-from", "0.5"), (".sweep-y-to", "1.5"),
                       (".sweep-y-points", "3")):
        fill(page, css, value)
    page.wait_for_timeout(300)
    page.evaluate(JS_WATCH)
    page.locator(".sweep-run button").click()
    wait_for(page, lambda: "Done" in text(page, ".sweep-status"),
             "the sweep to finish", 180)
    fills = page.evaluate("() => window.__fills")
    # drawn before every cell was done (all pending at first), then filled in
    assert len(fills) >= 2 and fills[0] < 9 and fills[-1] == 9 and fills == sorted(fills), fills
    assert page.evaluate(JS_CELLS, "status") == ["computed"] * 9
    values = page.evaluate(JS_CELLS, "value")
    np.testing.assert_allclose(values, expected_ms_ratio(), rtol=1e-12)
    where = page.evaluate(JS_CELLS, "where")
    assert where[7] == "gamma = 1, noise_scale = 1"
    page.screenshot(path=str(artifacts / "sweep-tab.png"), animations="disabled")
    # a click on the cell γ = 1, noise = 0.5 loads it
    x, y = page.evaluate(JS_CELL_XY, [1.0, 0.5])
    page.mouse.click(x, y)
    seed = derive_seeds(0, 1)[0]
    wait_for(page, lambda: "gamma=1.0" in text(page, ".loaded"), "the loaded scenario", 30)
    assert text(page, ".loaded").strip() == f"gamma=1.0 noise_scale=0.5 seed={seed}"
    assert "Loaded the cell gamma = 1, noise_scale = 0.5" in text(page, ".sweep-message")
    assert dialogs == []
