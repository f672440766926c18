"""A story and presenter mode in Chromium: `panel serve tests/browser/story_page.py` (the
dashboard's views with the StoryPanel and the PresenterToggle in the sidebar).

"The network matters" is walked step by step with the buttons a lecturer presses: each step
outlines and scrolls to the view it names, and the plot it points at shows what the step says,
in the engine's numbers (the errors plot's curves equal engine.simulate's of the scenario the
story reached). Presenter mode at 1280×720 shows the graph and the errors plot side by side,
nothing else in the main area, larger; at 150 % zoom everything stays on the page. Screenshots:
assets/story.png and assets/presenter.png (for the README).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _support import JS_PANE_TEXT, free_port, our_tracebacks, stop_server, wait_for_port

import engine
from app.presets import load_presets
from app.stories import load_stories

REPO = Path(__file__).resolve().parents[2]
PAGE = Path(__file__).with_name("story_page.py")
ASSETS = REPO / "assets"
WS_OPEN = "Websocket connection 0 is now open"
STORY = "network_matters"

#: Source column as a plain array (the data may be a Map); arrays of arrays as lists.
JS_COLUMN = """([name, col]) => {
  const doc = window.Bokeh && Bokeh.documents[0];
  const m = doc && doc.get_model_by_name(name);
  if (!m) { return null; }
  const d = m.data;
  const v = d instanceof Map ? d.get(col) : d[col];
  return Array.from(v, (x) => (x != null && typeof x === 'object') ? Array.from(x)
                              : (typeof x === 'number' && !Number.isFinite(x)) ? null : x);
}"""
#: Walk every shadow root for a selector: [found, has story-focus, rendered, rect].
JS_PROBE = """(sel) => {
  const queue = [document];
  while (queue.length) {
    const root = queue.shift();
    const el = root.querySelector(sel);
    if (el) {
      const r = el.getBoundingClientRect();
      return [true, el.classList.contains('story-focus'), el.checkVisibility(),
              [r.left, r.top, r.width, r.height]];
    }
    for (const e of root.querySelectorAll('*')) { if (e.shadowRoot) queue.push(e.shadowRoot); }
  }
  return [false, false, null, null];
}"""
JS_FIG = """(name) => { const f = Bokeh.documents[0].get_model_by_name(name);
  return [f.height, f.below[0].major_label_text_font_size]; }"""


@pytest.fixture(scope="module")
def served():
    port = free_port()
    exe = Path(sys.executable).with_name("panel")
    cmd = [str(exe), "serve", str(PAGE), "--port", str(port), "--address", "127.0.0.1",
           "--allow-websocket-origin", f"127.0.0.1:{port}"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        wait_for_port(port, timeout=120)
        yield f"http://127.0.0.1:{port}/{PAGE.stem}"
    finally:
        out = stop_server(proc)
    assert not our_tracebacks(out), out[-3000:]


@pytest.fixture(scope="module")
def story():
    return load_stories(presets=load_presets())[STORY]


def open_page(page, url: str) -> list[str]:
    console: list[str] = []
    dialogs: list[str] = []
    page.on("console", lambda m: console.append(m.text))
    page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
    page.goto(url, timeout=120_000)
    wait_for(page, lambda: any(WS_OPEN in t for t in console), "the websocket")
    return dialogs


def wait_for(page, predicate, what: str, timeout: float = 120.0):
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        page.wait_for_timeout(100)


def column(page, name, col):
    return page.evaluate(JS_COLUMN, [name, col])


def run_info(page) -> tuple:
    gen, done = column(page, "run_info", "generation"), column(page, "run_info", "complete")
    return (gen[0], done[0]) if gen and done else (None, False)


def wait_for_run_after(page, generation):
    """The generation of the first complete run newer than ``generation``."""
    def newer():
        gen, done = run_info(page)
        return gen if gen is not None and gen != generation and done else None
    return wait_for(page, newer, "a complete new run")


def error_totals(page) -> np.ndarray:
    """The errors plot's thick curves summed over components: Σ_ik E|x_ik − x_0k|², (R,)."""
    ys = column(page, "error_totals", "ys")
    return np.nansum(np.array(ys, dtype=float), axis=0)


def expected_totals(scenario) -> np.ndarray:
    res = engine.simulate(scenario)
    return np.asarray(res.ms_relative_error, dtype=float).sum(axis=(1, 2))


def click(page, css: str) -> None:
    page.locator(f"{css} button").click()


def probe(page, sel):
    return page.evaluate(JS_PROBE, sel)


def expect_focus(page, sel):
    """``sel`` outlined (nothing else) and scrolled to the upper part of the window."""
    height = page.viewport_size["height"]

    def shown():
        found, outlined, _display, rect = probe(page, sel)
        return found and outlined and -5 < rect[1] < 0.6 * height
    wait_for(page, shown, f"{sel} outlined and scrolled to", timeout=15)
    for other in (".graph-card", ".block-relative", ".block-errors"):
        if other != sel:
            assert not probe(page, other)[1], f"{other} still outlined"


def pane_text(page, css: str) -> str:
    return page.locator(css).first.evaluate(JS_PANE_TEXT) or ""


def next_step(page, k: int, n: int = 5) -> None:
    """Press Next and wait for step ``k`` (1-based) to show."""
    click(page, ".story-next")
    wait_for(page, lambda: f"step {k} of {n}" in pane_text(page, ".story-step-pane"),
             f"step {k}", timeout=30)


def task_text(page) -> str:
    return pane_text(page, ".story-task-pane")


def test_walk_the_network_story(page, served, story):
    page.set_viewport_size({"width": 1280, "height": 800})
    dialogs = open_page(page, served)
    gen = wait_for_run_after(page, None)
    click(page, ".story-start")
    # 1: the graph, six oscillators with a spanning tree
    expect_focus(page, ".graph-card")
    assert "step 1 of 5" in pane_text(page, ".story-step-pane")
    assert len(column(page, "network_nodes", "x")) == 6
    tree = expected_totals(story.scenario_at(1))
    np.testing.assert_allclose(error_totals(page), tree, rtol=1e-9)
    # 2: they agree (the relative states die out: the errors fall a hundredfold)
    next_step(page, 2)
    expect_focus(page, ".block-relative")
    assert tree[-1] < tree[0] / 100
    lines = [np.abs(np.array(y, dtype=float)) for y in column(page, "relative_states_x1", "ys")]
    start = max(np.nanmax(y[: len(y) // 10]) for y in lines)
    end = max(np.nanmax(y[-len(y) // 10:]) for y in lines)
    assert end < 0.1 * start, (start, end)
    # 3: delete 0 → 3: asked for, the edge's ends highlighted, Next waits
    next_step(page, 3)
    expect_focus(page, ".graph-card")
    assert "not yet" in task_text(page)
    wait_for(page, lambda: page.locator(".story-next button").is_disabled(),
             "Next disabled until the edge is deleted", 10)
    edges = len(column(page, "network_edges", "x0"))
    page.locator(".story-act button").click()  # "Do it for me"
    wait_for(page, lambda: "done ✓" in task_text(page), "the step marked done")
    assert len(column(page, "network_edges", "x0")) == edges - 1
    gen = wait_for_run_after(page, gen)
    cut = expected_totals(story.scenario_at(2))
    np.testing.assert_allclose(error_totals(page), cut, rtol=1e-9)
    assert cut.min() >= 0.1 * cut[0] and cut[-1] > 100 * tree[-1]
    # 4: no agreement, on the errors plot
    next_step(page, 4)
    expect_focus(page, ".block-errors")
    page.screenshot(path=str(ASSETS / "story.png"), animations="disabled")
    # 5: a new realisation: the errors still stay up
    next_step(page, 5)
    # the last step: the button's state arrives with (or just after) the step's text
    wait_for(page, lambda: page.locator(".story-next button").is_disabled(),
             "Next disabled on the last step", 10)
    page.locator(".story-act button").click()  # "New random realisation"
    gen = wait_for_run_after(page, gen)
    again = expected_totals(story.scenario_at(4).replace(seed=1))
    np.testing.assert_allclose(error_totals(page), again, rtol=1e-9)
    assert again.min() >= 0.1 * again[0]
    assert not np.allclose(again, cut)
    # leave: the scenario stays (no new run), nothing outlined
    click(page, ".story-leave")
    wait_for(page, lambda: not probe(page, ".block-errors")[1], "the outline removed")
    page.wait_for_timeout(500)
    assert run_info(page)[0] == gen
    assert not dialogs


def test_presenter_mode_at_1280x720_and_150_percent(browser, served):
    ctx = browser.new_context(viewport={"width": 1280, "height": 720})
    page = ctx.new_page()
    open_page(page, served)
    wait_for_run_after(page, None)
    plain = page.evaluate(JS_FIG, "errors_figure")
    page.locator(".presenter-toggle button").click()
    wait_for(page, lambda: page.evaluate("document.body.className").split()
             == ["presenter", "presenter-errors"], "the body classes")
    wait_for(page, lambda: not probe(page, ".theorem-card")[2], "the theorems hidden")
    for hidden in (".block-gains", ".block-relative", ".block-effort", ".agents-card",
                   ".comparison-card", ".ne-weights-table"):
        assert not probe(page, hidden)[2], hidden
    big = page.evaluate(JS_FIG, "errors_figure")
    assert big[0] > plain[0] and float(big[1][:-2]) >= 1.35 * float(plain[1][:-2])
    page.wait_for_timeout(800)  # Bokeh re-lays out
    graph, errors = probe(page, ".graph-card")[3], probe(page, ".block-errors")[3]
    assert graph[0] + graph[2] <= errors[0] + 1, "graph and plot not side by side"
    assert abs(graph[1] - errors[1]) < 80 and errors[0] + errors[2] <= 1281
    figure = page.evaluate("""() => { const doc = Bokeh.documents[0];
      const v = Bokeh.index.find_one(doc.get_model_by_name('errors_figure'));
      const r = v.el.getBoundingClientRect(); return [r.width, r.height, r.bottom]; }""")
    assert figure[0] > 450 and figure[1] > 400 and figure[2] <= 720 + 10, figure
    page.screenshot(path=str(ASSETS / "presenter.png"), animations="disabled")
    # another plot: the gains, the errors go
    page.locator(".presenter-plot select").select_option("gains")
    wait_for(page, lambda: not probe(page, ".block-errors")[2], "errors hidden")
    assert probe(page, ".block-gains")[2]
    # off again: everything back
    page.locator(".presenter-toggle button").click()
    wait_for(page, lambda: probe(page, ".theorem-card")[2], "theorems back")
    assert page.evaluate(JS_FIG, "errors_figure") == plain
    ctx.close()
    # 150 % browser zoom of a 1280×720 window: a CSS viewport of 853×480 at 1.5 px per px;
    # the URL flag turns presenter mode on at load
    ctx = browser.new_context(viewport={"width": 853, "height": 480}, device_scale_factor=1.5)
    page = ctx.new_page()
    open_page(page, served + "?presenter=1")
    wait_for(page, lambda: "presenter" in page.evaluate("document.body.className"), "flag")
    wait_for_run_after(page, None)
    page.wait_for_timeout(800)
    width = page.evaluate("document.documentElement.scrollWidth")
    assert width <= 853 + 1, f"the page scrolls sideways at 150 %: {width}"
    for sel in (".graph-card", ".block-errors"):
        box = probe(page, sel)[3]
        assert box[2] > 250 and box[0] >= 0 and box[0] + box[2] <= 854, (sel, box)
    page.screenshot(path="/tmp/presenter-150.png", animations="disabled")
    ctx.close()
