"""A lecturer's whole session in presenter mode (#20, "Done when"): every story walked step by
step (Back, Next, Leave) and then every preset picked from the sidebar, in ONE page with no
reload, at 1280×720 and at 150 % zoom of it (853×480 CSS px at 1.5 device px per px, as
test_story_browser's presenter test does).

After each step and each preset the test waits on the session (the server-side ``Dashboard``
of ``app_server``: the story's step, the run finished) and then checks what the lecturer
sees:

* the view the step points at is the one shown: for a plot, presenter mode's large plot is it
  and its Bokeh figure is whole inside the window (x-axis included); for the graph, the
  replay or the theorems, that view is visible with its figure (or top) in the window;
* the story's Back / Next / Leave buttons are whole and inside the window;
* the status row's visible buttons are not cut (text inside the button, button inside the
  window's width);
* no plot is left grey: with a current result, the plots box's computed opacity is 1 and its
  filter none;
* the run reaches a final status (done, or the refusal of invalid inputs), never stays on
  "Running".

The page may log no console error and raise no page error; the app_server fixture's lag
monitor fails the test on a server loop stall over 1 s. Each size writes the screenshot of its
worst moment (the least room left around the shown figure) to
test-artifacts/presenter-walk-<size>.png.
"""

from __future__ import annotations

import dataclasses
import threading

import numpy as np
import pytest
from _support import ARTIFACTS
from test_dashboard import open_app
from test_story_browser import VIEWS

from app.components.presenter import PLOTS
from app.components.story_panel import step_scenario
from app.state.presets import load_presets
from app.state.stories import load_stories

pytestmark = [pytest.mark.browser, pytest.mark.slow]

SIZES = {
    "1280x720": {"viewport": {"width": 1280, "height": 720}},
    "150pct": {"viewport": {"width": 853, "height": 480}, "device_scale_factor": 1.5},
}
#: A step's focus → the Bokeh figure that shows it (None: the view itself, the theorems).
FIGURES = {"errors": "errors_figure", "gains": "gains_figure", "effort": "effort_figure",
           "comparison": "comparison_figure", "relative": "relative_states_figure_x1",
           "graph": "network_figure", "replay": "agents_figure", "theorem": None}
#: Final statuses: a result, or the refusal of inputs that cannot run (invalid inputs, a
#: SARE with no solution: "failed" with its message, never "Not run yet").
FINAL = ("done", "invalid", "failed")
STORY_BUTTONS = (".story-back", ".story-next", ".story-leave")

#: [left, top, right, bottom, rendered] of a named figure's view, or null.
JS_FIGURE = """(name) => {
  const m = Bokeh.documents[0].get_model_by_name(name);
  const v = m && Bokeh.index.find_one(m);
  if (!v) { return null; }
  const r = v.el.getBoundingClientRect();
  return [r.left, r.top, r.right, r.bottom, v.el.checkVisibility()];
}"""
#: [left, top, right, bottom, rendered] of the first element matching a selector, found
#: through every shadow root, or null.
JS_ELEMENT = """(sel) => {
  const queue = [document];
  while (queue.length) {
    const root = queue.shift();
    const el = root.querySelector(sel);
    if (el) {
      const r = el.getBoundingClientRect();
      return [r.left, r.top, r.right, r.bottom, el.checkVisibility()];
    }
    for (const e of root.querySelectorAll('*')) { if (e.shadowRoot) queue.push(e.shadowRoot); }
  }
  return null;
}"""
#: Every rendered button of the status row: [text, left, right, text cut].
JS_STATUS_BUTTONS = """() => {
  const out = [];
  const queue = [document];
  while (queue.length) {
    const root = queue.shift();
    for (const e of root.querySelectorAll('*')) {
      if (e.shadowRoot) queue.push(e.shadowRoot);
      if (e.tagName === 'BUTTON' && e.checkVisibility() && e.closest && inStatus(e)) {
        const r = e.getBoundingClientRect();
        out.push([e.textContent.trim(), r.left, r.right, e.scrollWidth > e.clientWidth + 1]);
      }
    }
  }
  return out;
  function inStatus(el) {  // climb out through the shadow hosts to .status-row
    for (let n = el; n; n = n.parentNode || n.host) {
      if (n.classList && n.classList.contains('status-row')) { return true; }
    }
    return false;
  }
}"""
#: What the page holds of presenter mode: the bridge models' (active, plot, applied) and the
#: body's classes (a failure then says whether the change reached the page and was applied).
JS_BRIDGE = """() => {
  const out = [];
  for (const m of Bokeh.documents[0].all_models) {
    const d = m.data;
    if (d && d.window_height !== undefined && d.applied !== undefined && d.plot !== undefined) {
      out.push([d.active, d.plot, d.applied]);
    }
  }
  return {bridges: out, body: document.body.className};
}"""
#: The plots box's computed [opacity, filter].
JS_GREY = """(e) => { const s = getComputedStyle(e); return [s.opacity, s.filter]; }"""


def changed(state) -> str:
    """Which fields of the scenario differ from the plotted result's (a stuck status)."""
    res = state.result
    if res is None:
        return "no result"
    fields = [f.name for f in dataclasses.fields(state.scenario)
              if not _same(getattr(state.scenario, f.name), getattr(res.scenario, f.name))]
    return f"the scenario differs from the result's in {fields}"


def _same(a, b) -> bool:
    try:
        return bool(np.array_equal(a, b)) if hasattr(a, "shape") else bool(a == b)
    except (TypeError, ValueError):
        return a is b


class Lecturer:
    """One presenter-mode page of the dashboard and what it must show after each move."""

    def __init__(self, app, size: str):
        self.app, self.page, self.dash = app, app.page, app.dash
        self.width = SIZES[size]["viewport"]["width"]
        self.height = SIZES[size]["viewport"]["height"]
        self.size = size
        self.worst = None  # (room, where) of the tightest moment so far
        self.seen = 0
        self.failures: list[str] = []
        ARTIFACTS.mkdir(exist_ok=True)
        self.log = ARTIFACTS / f"presenter-walk-{size}.log"
        self.log.write_text("")

    # ---------------------------------------------------------------- waiting on the session
    def settled(self, where: str) -> None:
        """The session's runs finished with a final status, and the page shows that status."""
        app, state = self.app, self.dash.state

        def looks_final() -> bool:
            kind, text = state.status()
            if state.busy or kind not in FINAL or (kind == "failed" and not state.run_error):
                return False
            return app.text(".run-status").startswith(text[:12])

        def final() -> bool:
            # read across threads: in the middle of a step's commit on the server's loop the
            # status is still the previous one (a SARE failure), and the page shows it too,
            # until the run the commit starts; so it is read again once the loop has run a
            # callback queued now (cc9 read "noise too strong" step 3 there)
            if not looks_final():
                return False
            self.loop_turned(where)
            return looks_final()
        try:
            app.wait(final, f"{where}: a final status", 120)
        except AssertionError:
            raise AssertionError(f"{where}: the run never reached a final status shown in the "
                                 f"page: the session says {state.status()}, the page "
                                 f"{app.text('.run-status')!r}; {changed(state)}") from None
        assert not app.text(".run-status").startswith("Running"), where

    def loop_turned(self, where: str) -> None:
        """Wait until the session's event loop has run a callback queued now: what the loop
        was doing when it was queued is then done."""
        turned = threading.Event()
        self.dash.state.runs._schedule(turned.set)  # the page's next tick
        self.app.wait(turned.is_set, f"{where}: the server's loop", 60)

    # ---------------------------------------------------------------- what the lecturer sees
    def problems(self, focus: str) -> list[str]:
        """What is wrong on the page now for a step that points at ``focus``."""
        page, out = self.page, []
        presenter = self.dash.presenter
        if focus in PLOTS and presenter.plot != focus:
            out.append(f"the large plot is {presenter.plot!r}, the step shows {focus!r}")
        if self.dash.presenter.bridge.applied.split()[:1] != ["presenter"]:
            out.append(f"presenter classes not applied: {presenter.bridge.applied!r}")
        name = FIGURES[focus]
        state = self.dash.state
        view = VIEWS[focus]
        if state.status()[0] != "done" and focus not in ("graph", "theorem", "replay"):
            # refused inputs: no plot of them to show; the refusal must be in sight instead
            name, view = None, ".run-status"
        box = (page.evaluate(JS_FIGURE, name) if name else page.evaluate(JS_ELEMENT, view))
        if box is None or not box[4]:
            out.append(f"the {focus} view is not shown (server: plot {presenter.plot!r}, "
                       f"bridge plot {presenter.bridge.plot!r}, applied "
                       f"{presenter.bridge.applied!r}; page: {page.evaluate(JS_BRIDGE)})")
        else:
            left, top, right, bottom = box[:4]
            if name is None:  # a card (or message) taller than the window: its top on screen
                bottom = min(bottom, top + 100)
            if left < -1 or top < -1 or right > self.width + 1 or bottom > self.height + 1:
                out.append(f"the {focus} view is not whole in the "
                           f"{self.width}×{self.height} window: {[round(v) for v in box[:4]]}")
            room = min(top, self.height - bottom, left, self.width - right)
            self._room = room
        if self.dash.story.active:
            for css in STORY_BUTTONS:
                button = page.locator(f"{css} button").first
                b = button.bounding_box()
                cut = button.evaluate("(b) => b.scrollWidth > b.clientWidth + 1")
                if (b is None or cut or b["x"] < -1 or b["y"] < -1
                        or b["x"] + b["width"] > self.width + 1
                        or b["y"] + b["height"] > self.height + 1):
                    out.append(f"{css} not whole in the window: {b}, text cut {cut}")
        for text, left, right, cut in page.evaluate(JS_STATUS_BUTTONS):
            if cut or left < -1 or right > self.width + 1:
                out.append(f"status button {text!r} cut: {left:.0f}–{right:.0f} px, text cut {cut}")
        if state.result_is_current:
            grey = page.locator(".plots-box").first.evaluate(JS_GREY)
            if grey != ["1", "none"]:
                out.append(f"the plots stay grey with a current result: {grey}")
        return out

    def check(self, focus: str, where: str) -> None:
        """Wait (at most 20 s) for the page to show ``focus`` properly, else fail."""
        found: list[str] = []
        self._room = None

        def fine():
            found[:] = self.problems(focus)
            return not found
        try:
            self.app.wait(fine, where, 15)
        except AssertionError:  # noted, and the walk goes on: the report lists every one
            if not self.failures:
                self.shot(where, force=True)
            self.failures.append(f"{where}: " + "; ".join(found))
            with self.log.open("a") as out:  # to follow a long walk as it goes
                out.write(self.failures[-1] + "\n")
        assert self.app.errors() == [], f"{where}: {self.app.errors()}"
        self.seen += 1
        if self._room is not None and (self.worst is None or self._room < self.worst[0]):
            self.worst = (self._room, where)
            self.shot(where)

    def shot(self, where: str, force: bool = False) -> None:
        suffix = "-failed" if force else ""
        self.page.screenshot(path=str(ARTIFACTS / f"presenter-walk-{self.size}{suffix}.png"),
                             animations="disabled")
        (ARTIFACTS / f"presenter-walk-{self.size}{suffix}.txt").write_text(where + "\n")

    # ---------------------------------------------------------------- the moves
    def click(self, css: str) -> None:
        self.page.locator(f"{css} button").first.click()

    def enter(self, story, index: int, why: str) -> None:
        app, panel = self.app, self.dash.story
        app.wait(lambda: panel.active and panel.story_key == story.key
                 and panel.step_index == index, f"{story.key} step {index + 1} ({why})", 30)
        where = f"{story.key} step {index + 1}/{len(story)} ({why})"
        state = self.dash.state
        app.wait(lambda: state.scenario == step_scenario(story, index, state.scenario),
                 f"{where}: the step's scenario", 30)
        self.settled(where)
        self.check(story.steps[index].focus, where)

    def advance(self, story, k: int, why: str) -> None:
        """From step k (1-based) to step k + 1: the step's own button does what it asks."""
        panel = self.dash.story
        if story.steps[k - 1].action is not None:
            self.click(".story-act")
            self.app.wait(lambda: panel.done, f"{story.key} step {k}: its action done", 30)
            self.settled(f"{story.key} step {k} after its action")
        self.click(".story-next")
        self.enter(story, k, why)

    def walk_story(self, story) -> None:
        panel = self.dash.story
        self.page.locator(".story-select select").select_option(label=story.title)
        self.click(".story-start")
        self.enter(story, 0, "Start")
        for k in range(1, len(story)):
            self.advance(story, k, "Next")
            if k == 1:
                self.click(".story-back")
                self.enter(story, 0, "Back")
                self.advance(story, 1, "Next again")
        self.click(".story-leave")
        self.app.wait(lambda: not panel.active, f"{story.key}: left", 30)
        self.check(self.dash.presenter.plot, f"{story.key}: after Leave")

    def pick_preset(self, preset) -> None:
        state = self.dash.state
        self.click(f".preset-{preset.key}")
        self.app.wait(lambda: state.preset_key == preset.key and state.scenario == preset.build(),
                      f"preset {preset.key}", 30)
        where = f"preset {preset.key}"
        self.settled(where)
        self.check(self.dash.presenter.plot, where)


#: The sizes the suite walks. At 150 % the last two moments that failed were presets picked
#: after a story: the main area kept the story's scroll, so the refusal of "noise too strong"
#: was above the window and the comparison of "time step too large" below it (the page now
#: reveals a preset's large plot, or its refusal, once its run settles), and the status row
#: ran past the window's right edge (Bokeh's least width for it, the sum of its buttons').
WALKED = ("1280x720", "150pct")


@pytest.mark.parametrize("size", WALKED)
def test_a_lecturer_walks_every_story_and_preset(browser, app_server, size):
    presets = load_presets()
    stories = load_stories(presets=presets)
    ctx = browser.new_context(**SIZES[size])
    try:
        page = ctx.new_page()
        app = open_app(page, app_server, query="?presenter=1")
        lecturer = Lecturer(app, size)
        lecturer.settled("the first page")
        lecturer.check("errors", "the first page")
        for story in stories.values():
            lecturer.walk_story(story)
        for preset in presets.values():
            lecturer.pick_preset(preset)
        steps = sum(len(s) + 2 for s in stories.values())  # Back and Next again at step 2
        assert lecturer.seen == 1 + steps + len(stories) + len(presets)
        assert lecturer.failures == [], "\n".join(lecturer.failures)
        assert app.errors() == []
        print(f"{size}: {lecturer.seen} checks; tightest: {lecturer.worst}")
    finally:
        ctx.close()
