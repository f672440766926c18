"""Every story of assets/stories.json walked in Chromium, step by step, with the buttons a
lecturer presses; and presenter mode at 1280×720 and at 150 % zoom.

The stories run on tests/browser/story_page.py (the dashboard's views with the StoryPanel and
the PresenterToggle in the sidebar), served in this process so a test can read the session's
state beside the page. A walk picks the story in the sidebar and presses Start, then Next,
and where a step asks for an action it presses the step's own button ("Do it for me", "New
random realisation"). After each step it checks that

* the step's text is shown, the view the step names is outlined (``story-focus``) and
  scrolled to, and no other view is outlined;
* the page holds the step's scenario (the session's ``state.scenario`` is the story's
  scenario at that step) and the plots hold its complete run: the browser's ``run_info``
  has the session's newest generation, the comparison's curves are the session's;
* what the step's text claims holds on the numbers the page holds: the plotted data read
  from the browser's Bokeh document (``Bokeh.documents[0].get_model_by_name(NAME).data``)
  and, where the page draws no number for it, the session's result. Each claim's margin is
  written beside it and comes from the words of the story, not from a run.

A walk writes one screenshot per story to test-artifacts/story-<key>.png and the numbers it
measured to test-artifacts/story-<key>.json. A story without a walk here fails (the test is
parametrised over the keys of assets/stories.json).

Presenter mode at 1280×720 shows the graph and the errors plot side by side, nothing else in
the main area, larger; at 150 % zoom everything stays on the page. That test serves the page
with ``panel serve tests/browser/story_page.py``, the command a user runs. Screenshots go to
test-artifacts/; ``make screenshots`` also copies story.png and presenter.png to assets/ (the
README's pictures).
"""

from __future__ import annotations

import json
import logging
import math
import re
import time
from pathlib import Path

import numpy as np
import pytest
from _support import (
    ARTIFACTS,
    JS_PANE_TEXT,
    REPO,
    free_port,
    open_page,
    panel_serve,
    readme_image,
    wait_for,
    wait_for_port,
)

import engine
from app.state.presets import load_presets
from app.state.stories import load_stories

PAGE = Path(__file__).with_name("story_page.py")
ASSETS = REPO / "assets"
STORIES_JSON = ASSETS / "stories.json"
#: One walk per story of the file (a new story without a walk fails below).
STORY_KEYS = list(json.loads(STORIES_JSON.read_text())["stories"])
#: A step's ``focus`` → the CSS class of the view that shows it (the views' own classes).
VIEWS = {"graph": ".graph-card", "relative": ".block-relative", "errors": ".block-errors",
         "gains": ".block-gains", "effort": ".block-effort", "comparison": ".comparison-card",
         "theorem": ".theorem-card", "replay": ".agents-card"}

#: Every column of a source as plain arrays (the data may be a Map); arrays of arrays as
#: lists; non-finite numbers as null.
JS_DATA = """(name) => {
  const doc = window.Bokeh && Bokeh.documents[0];
  const m = doc && doc.get_model_by_name(name);
  if (!m) { return null; }
  const d = m.data;
  const keys = d instanceof Map ? Array.from(d.keys()) : Object.keys(d);
  const plain = (x) => (x != null && typeof x === 'object') ? Array.from(x, plain)
                     : (typeof x === 'number' && !Number.isFinite(x)) ? null : x;
  const out = {};
  for (const k of keys) { out[k] = Array.from(d instanceof Map ? d.get(k) : d[k], plain); }
  return out;
}"""
#: The text of a Bokeh model (a Label) by name.
JS_MODEL_TEXT = """(name) => { const m = Bokeh.documents[0].get_model_by_name(name);
  return m ? m.text : null; }"""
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


# =============================================================================== servers
@pytest.fixture(scope="module")
def served():
    """``panel serve tests/browser/story_page.py`` in a subprocess: its URL."""
    with panel_serve(PAGE) as port:
        yield f"http://127.0.0.1:{port}/{PAGE.stem}"


class StoryServer:
    """story_page served in this process: its URL, each session's (state, StoryPanel) and
    the view callbacks that failed in it (``state.ui_error``, with the logged traceback)."""

    def __init__(self, url: str):
        self.url = url
        self.sessions: list[tuple] = []
        self.failures: dict[int, list[str]] = {}  # id(state) -> messages
        self.tracebacks: list[str] = []

    def session_after(self, count: int, timeout: float = 60.0) -> tuple:
        deadline = time.monotonic() + timeout
        while len(self.sessions) <= count:
            assert time.monotonic() < deadline, "no new session was created"
            time.sleep(0.05)
        return self.sessions[count]


@pytest.fixture(scope="module")
def story_server():
    import panel as pn
    import story_page

    from app import app_hooks

    app_hooks.on_server_loaded(None)  # compile / load the kernels before the first page
    pn.extension("tabulator", notifications=False)
    port = free_port()
    server = StoryServer(f"http://127.0.0.1:{port}/story_page")

    class Tracebacks(logging.Handler):
        def emit(self, record):
            if record.exc_info:
                server.tracebacks.append(self.format(record))

    handler = Tracebacks(level=logging.ERROR)
    handler.setFormatter(logging.Formatter("%(name)s: %(message)s"))
    logging.getLogger("app").addHandler(handler)

    def session():
        template = story_page.page()
        state, story, _presenter, _figs = pn.state.curdoc.story_page
        failures = server.failures.setdefault(id(state), [])
        state.param.watch(lambda e: failures.append(e.new) if e.new else None, "ui_error")
        server.sessions.append((state, story))
        return template

    handle = pn.serve({"story_page": session}, port=port, address="127.0.0.1", threaded=True,
                      show=False, websocket_origin=[f"127.0.0.1:{port}"])
    wait_for_port(port)
    yield server
    for state, _story in server.sessions:
        state.close()
    handle.stop()
    logging.getLogger("app").removeHandler(handler)


@pytest.fixture(scope="module")
def stories():
    return load_stories(presets=load_presets())


# =============================================================================== page helpers
def data(page, name: str) -> dict | None:
    return page.evaluate(JS_DATA, name)


def column(page, name, col):
    d = data(page, name)
    return None if d is None else d.get(col)


def run_info(page) -> tuple:
    gen, done = column(page, "run_info", "generation"), column(page, "run_info", "complete")
    return (gen[0], done[0]) if gen and done else (None, False)


def wait_for_run_after(page, generation):
    """The generation of the first complete run newer than ``generation``."""
    def newer():
        gen, done = run_info(page)
        return gen if gen is not None and gen != generation and done else None
    return wait_for(page, newer, "a complete new run")


def click(page, css: str) -> None:
    page.locator(f"{css} button").click()


def probe(page, sel):
    return page.evaluate(JS_PROBE, sel)


def pane_text(page, css: str) -> str:
    return page.locator(css).first.evaluate(JS_PANE_TEXT) or ""


def floats(values) -> np.ndarray:
    return np.array([math.nan if v is None else v for v in values], dtype=float)


# =============================================================================== a walk
class Walk:
    """One story walked on one page: the buttons, the waits, and what the page holds."""

    def __init__(self, page, server: StoryServer, story, artifacts: Path):
        self.page, self.story, self.artifacts = page, story, artifacts
        self.n = len(story)
        self.k = 0  # the step shown (1-based), 0 before Start
        self.numbers: dict[str, object] = {}
        self.timing: dict[str, float] = {}
        self.t0 = time.monotonic()
        count = len(server.sessions)
        self.dialogs = open_page(page, server.url)
        self.state, self.panel = server.session_after(count)
        self.server = server
        self.expected = self.state.scenario
        self.settle()

    # ------------------------------------------------------------ moving through the story
    def start(self) -> None:
        self.page.locator(".story-select select").select_option(label=self.story.title)
        click(self.page, ".story-start")
        self._enter(1)

    def next(self) -> None:
        assert self.k < self.n, "the story has no further step"
        click(self.page, ".story-next")
        self._enter(self.k + 1)

    def _enter(self, k: int) -> None:
        step = self.story.steps[k - 1]
        wait_for(self.page, lambda: f"step {k} of {self.n}" in self.step_text(),
                 f"step {k}", timeout=30)
        assert step.title in self.step_text()
        self.k = k
        self.expected = self._entering(k - 1)
        self.settle()
        self.expect_focus(VIEWS[step.focus])
        action = step.action
        if action is not None and action.kind in ("delete_edge", "drag"):
            # asked for, not done: Next waits for it
            assert "not yet" in self.task_text(), self.task_text()
            wait_for(self.page, lambda: self.page.locator(".story-next button").is_disabled(),
                     "Next disabled until the action is done", 10)
        elif k == self.n:
            # the button's state arrives with (or just after) the step's text
            wait_for(self.page, lambda: self.page.locator(".story-next button").is_disabled(),
                     "Next disabled on the last step", 10)

    def _entering(self, i: int) -> engine.Scenario:
        """The scenario step ``i`` (0-based) loads: the story's scenario there, except that a
        step asking the user to delete an edge or drag a slider is entered before it."""
        step, story = self.story.steps[i], self.story
        if step.action is not None and step.action.kind in ("delete_edge", "drag"):
            before = story.base() if i == 0 else story.scenario_at(i - 1, perform_drags=True)
            return before.replace(**step.set) if step.set else before
        return story.scenario_at(i, perform_drags=True)

    def do_it(self) -> None:
        """Press the step's button: "Do it for me" for an edge or a slider, the named button
        for a press; wait for what it leads to."""
        step = self.story.steps[self.k - 1]
        action = step.action
        assert action is not None, f"step {self.k} asks for nothing"
        button = self.page.locator(".story-act button")
        if action.kind == "press":
            assert button.inner_text().strip() == {"reseed": "New random realisation",
                                                   "rerun": "Run again"}[action.button]
            seed = self.state.scenario.seed
            button.click()
            if action.button == "reseed":
                self.expected = self.expected.replace(seed=seed + 1)
                wait_for(self.page, lambda: self.state.scenario.seed == seed + 1,
                         "the new seed", 10)
        else:
            assert button.inner_text().strip() == "Do it for me"
            button.click()
            wait_for(self.page, lambda: "done ✓" in self.task_text(), "the step marked done")
            # greyed in place, not hidden: nothing below it moves
            wait_for(self.page, lambda: button.is_disabled() and button.is_visible(),
                     "the step's button greyed", 10)
            assert button.inner_text().strip() == "Done ✓"
            self.expected = self.story.scenario_at(self.k - 1, perform_drags=True)
            if self.k < self.n:
                wait_for(self.page,
                         lambda: not self.page.locator(".story-next button").is_disabled(),
                         "Next enabled once the action is done", 10)
        self.settle()

    def drag_slider(self, field: str) -> float:
        """Do a drag step as a user does: focus the slider's handle and press → (or ←) until
        the value it shows is inside the step's window (each press is a move and a rest)."""
        action = self.story.steps[self.k - 1].action
        assert action is not None and action.kind == "drag" and action.field == field
        lo, hi = action.target
        handle = self.page.locator(f".slider-{field} [role=slider]").first

        def shown() -> float:  # the slider's own text (aria-valuenow is rounded to 0.1)
            return float(handle.get_attribute("aria-valuetext"))
        handle.focus()
        for _ in range(100):
            value = shown()
            if lo <= value <= hi:
                break
            handle.press("ArrowRight" if value < lo else "ArrowLeft")
            wait_for(self.page, lambda v=value: shown() != v, "the slider to move", 10)
        value = shown()
        assert lo <= value <= hi, value
        wait_for(self.page, lambda: "done ✓" in self.task_text(),
                 f"the step marked done (the slider at {value}, the session's "
                 f"{field} {getattr(self.state.scenario, field)!r})", 30)
        self.expected = self.story.scenario_at(self.k - 2, perform_drags=True).replace(
            **{field: getattr(self.state.scenario, field)})
        assert getattr(self.expected, field) == pytest.approx(value, abs=1e-9)
        self.settle()
        return value

    def finish(self) -> None:
        assert self.k == self.n, f"walked {self.k} of {self.n} steps"
        assert not self.dialogs
        failures = self.server.failures.get(id(self.state))
        assert not failures, (failures, self.server.tracebacks[-3:])
        (self.artifacts / f"story-{self.story.key}.json").write_text(
            json.dumps({"numbers": self.numbers, "seconds": self.timing}, indent=1,
                       default=float))

    def screenshot(self) -> Path:
        path = self.artifacts / f"story-{self.story.key}.png"
        self.page.screenshot(path=str(path), animations="disabled")
        return path

    def note(self, label: str, value) -> None:
        """Record a measured number for the report (test-artifacts/story-<key>.json)."""
        self.numbers[f"step {self.k}: {label}"] = value

    # ------------------------------------------------------------ waiting for the page
    def settle(self, timeout: float = 90.0) -> None:
        """Wait until the session holds the expected scenario and the page every run of it:
        the main run complete in the browser's plots, the γ comparison of it drawn."""
        s, page = self.state, self.page
        wait_for(page, lambda: s.scenario == self.expected, "the step's scenario", 30)

        def ready():
            if s.running or s.compare_running:
                return False
            report = s.report
            if report is not None and not report.sare_ok:
                return True  # nothing runs: the walk checks what the page says
            res = s.result
            if res is None or res.scenario != s.scenario or not res.complete:
                return False
            if run_info(page) != (s.runs.runner.generation, True):
                return False
            if s.compare_enabled:
                if not s.comparison_is_current:
                    return False
                drawn = data(page, "comparison_lines")
                want = {g: r.ms_disagreement[-1] for g, r in s.comparison.items()}
                if drawn is None or sorted(drawn["gamma"]) != sorted(want):
                    return False
                ends = {g: floats(y)[-1] for g, y in zip(drawn["gamma"], drawn["ys"], strict=True)}
                if any(not np.isclose(ends[g], want[g], rtol=1e-12) for g in want):
                    return False
            return True
        wait_for(page, ready, f"step {self.k}'s runs on the page", timeout)
        label = f"step {self.k} settled"
        while label in self.timing:
            label += "'"
        self.timing[label] = round(time.monotonic() - self.t0, 2)

    def expect_focus(self, sel: str) -> None:
        """``sel`` outlined (nothing else) and scrolled to the upper part of the window."""
        page = self.page
        height = page.viewport_size["height"]

        def shown():
            found, outlined, _display, rect = probe(page, sel)
            return found and outlined and -5 < rect[1] < 0.6 * height
        wait_for(page, shown, f"{sel} outlined and scrolled to", timeout=15)
        for other in VIEWS.values():
            if other != sel:
                assert not probe(page, other)[1], f"{other} still outlined"

    # ------------------------------------------------------------ what the page holds
    def step_text(self) -> str:
        return pane_text(self.page, ".story-step-pane")

    def task_text(self) -> str:
        return pane_text(self.page, ".story-task-pane")

    def text(self, css: str) -> str:
        return pane_text(self.page, css)

    def totals(self) -> np.ndarray:
        """The errors plot's thick curves summed over components: Σ_ik E|x_ik − x_0k|², (R,)."""
        ys = column(self.page, "error_totals", "ys")
        return np.nansum(np.array(ys, dtype=float), axis=0)

    def times(self) -> np.ndarray:
        return floats(column(self.page, "error_totals", "xs")[0])

    def comparison(self) -> dict[float, np.ndarray]:
        """γ → the comparison's curve E|ϑ(t)|² as drawn."""
        d = data(self.page, "comparison_lines")
        return {float(g): floats(y) for g, y in zip(d["gamma"], d["ys"], strict=True)}

    def comparison_rates(self) -> dict[float, float]:
        d = data(self.page, "comparison_lines")
        return {float(g): float(r) for g, r in zip(d["gamma"], d["rate"], strict=True)}

    def gains(self) -> np.ndarray:
        """The gains plot's mean curves E c_i(t), (N, R)."""
        return np.array([floats(y) for y in column(self.page, "gain_mean", "ys")])

    def effort(self) -> np.ndarray:
        """The effort plot's |u_i(t)| on its sample path, (N, R) (NaN where 0)."""
        return np.array([floats(y) for y in column(self.page, "effort_lines", "ys")])

    def relative(self, component: int = 1) -> dict:
        return data(self.page, f"relative_states_x{component}")

    def network(self) -> tuple[set, dict]:
        """The drawn arrows {(source, target)} and the nodes' columns."""
        edges = data(self.page, "network_edges")
        arrows = set(zip(edges["source"], edges["target"], strict=True))
        return arrows, data(self.page, "network_nodes")

    def run(self) -> dict:
        d = data(self.page, "run_info")
        return {k: v[0] for k, v in d.items()}

    def replay_frame(self, which: str) -> tuple[np.ndarray, np.ndarray]:
        """Press the player's first/last button; the agents' points (N, 2) and trails."""
        state, page = self.state, self.page
        record = 0 if which == "first" else len(state.result.t) - 1
        page.locator(f".agents-player button.{which}").click()
        wait_for(page, lambda: self.model_text("agents_time_label")
                 == f"t = {float(state.result.t[record]):.2f}", f"the replay's {which} frame")
        points = data(page, "agent_points")
        trails = data(page, "agent_trails")
        xy = np.column_stack([floats(points["x"]), floats(points["y"])])
        paths = [np.column_stack([floats(x), floats(y)])
                 for x, y in zip(trails["xs"], trails["ys"], strict=True)]
        return xy, np.array(paths)

    def model_text(self, name: str) -> str | None:
        return self.page.evaluate(JS_MODEL_TEXT, name)


def reached(sources: set, arrows: set) -> set:
    """The agents the arrows lead to from ``sources`` (one or more arrows on)."""
    seen, todo = set(), set(sources)
    while todo:
        todo = {t for s, t in arrows if s in todo} - seen
        seen |= todo
    return seen


def ratio_end(curve: np.ndarray) -> float:
    return float(curve[-1] / curve[0])


def ratio_min(curve: np.ndarray) -> float:
    return float(np.nanmin(curve) / curve[0])


def rms_size(x: np.ndarray) -> float:
    """RMS of |x_i| over the paths and agents of x (..., N, n)."""
    return float(np.sqrt(np.mean(np.sum(x ** 2, axis=-1))))


def expect_no_theorem_for_sare(w: Walk) -> str:
    """The theorem card says the SARE has no solution and that nothing is simulated; no run
    of these inputs is on the plots (they are marked as an earlier scenario's)."""
    want = "the SARE has no positive definite solution"
    wait_for(w.page, lambda: want in w.text(".no-theorem-alert"), "the no-SARE verdict", 15)
    assert "nothing is simulated" in w.text(".no-theorem-alert")
    assert not w.state.report.sare_ok and not w.state.result_is_current
    wait_for(w.page, lambda: "earlier scenario" in w.text(".stale-results"),
             "the plots marked as an earlier scenario's", 15)
    return w.text(".no-theorem-alert")


# =============================================================================== the walks
def walk_network_matters(w: Walk) -> None:
    page = w.page
    w.start()
    # 1 "Six oscillators … would circle forever on its own. … agents 0, 1 and 2 form the
    #   root cycle": six nodes; A = [[0, 1], [−1, 0]] has eigenvalues ±i (no decay, no
    #   growth); the arrows 0 → 1 → 2 → 0 are drawn and nothing outside {0, 1, 2} reaches
    #   them, which makes {0, 1, 2} the leader set (the nodes' role).
    edges, nodes = w.network()
    assert len(nodes["x"]) == 6
    sc = w.state.scenario
    np.testing.assert_array_equal(sc.A, [[0, 1], [-1, 0]])  # ẋ₁ = x₂, ẋ₂ = −x₁ + u
    np.testing.assert_array_equal(np.ravel(sc.B), [0, 1])
    eig = np.linalg.eigvals(sc.A)
    np.testing.assert_allclose(sorted(eig.imag), [-1, 1], atol=1e-12)
    np.testing.assert_allclose(eig.real, 0, atol=1e-12)
    assert {(0, 1), (1, 2), (2, 0)} <= edges
    assert not {(s, t) for s, t in edges if t in (0, 1, 2) and s not in (0, 1, 2)}
    assert [i for i, r in enumerate(nodes["role"]) if r == "leader"] == [0, 1, 2]
    w.note("arrows", sorted(edges))
    # 2 "… a directed spanning tree. The relative states x_i − x_0 die out within a few
    #   periods": the graph read-out says so; on the plotted paths, the largest |x_i1 − x_01|
    #   over the last tenth of the run is below a tenth of the largest over the first tenth;
    #   the errors plot falls a hundredfold (step 4 says it "no longer" does).
    w.next()
    assert "has a directed spanning tree" in w.text(".graph-facts-pane")
    lines = [np.abs(floats(y)) for y in w.relative(1)["ys"]]
    start = max(np.nanmax(y[: len(y) // 10]) for y in lines)
    end = max(np.nanmax(y[-len(y) // 10:]) for y in lines)
    tree = w.totals()
    w.note("relative states: max |x_i1 - x_01| last tenth / first tenth", end / start)
    w.note("errors plot E(T)/E(0)", ratio_end(tree))
    assert end < 0.1 * start, (start, end)
    assert ratio_end(tree) <= 1e-2
    # 3 "Delete the edge 0 → 3. Agent 3 now hears nobody: two roots, {0, 1, 2} and {3}, and no
    #   spanning tree": asked for (Next waits); done through the step's button: one arrow
    #   less, none into 3, and the graph read-out names the two groups.
    w.next()
    edges_before, _ = w.network()
    w.do_it()
    edges, nodes = w.network()
    assert edges == edges_before - {(0, 3)}
    assert not [s for s, t in edges if t == 3] and nodes["receives_from"][3] == "—"
    facts = w.text(".graph-facts-pane")
    assert "no directed spanning tree" in facts and "{0, 1, 2}, {3}" in facts, facts
    # 4 "Agent 3 keeps its own phase and agents 4 and 5 are pulled both ways. E|ϑ|² no
    #   longer falls a hundredfold: it stays above 10 % of its start": on every plotted path
    #   |x_31 − x_01| over the last tenth reaches at least a tenth of its largest over the
    #   first tenth (it does not die out, unlike step 2); both roots, {0, 1, 2} and {3},
    #   reach 4 and 5 along the drawn arrows; on the errors plot (and the session's E|ϑ|²)
    #   the minimum over t is ≥ 0.1 of the start.
    w.next()
    rel = w.relative(1)
    kept = []
    for ys, agent in zip(rel["ys"], rel["agent"], strict=True):
        if agent == 3:
            y = np.abs(floats(ys))
            kept.append(np.nanmax(y[-len(y) // 10:]) / np.nanmax(y[: len(y) // 10]))
    w.note("agent 3: max |x_31 - x_01| last tenth / first tenth, per path", kept)
    assert kept and min(kept) >= 0.1, kept
    edges, _ = w.network()
    for root in ({0, 1, 2}, {3}):
        assert {4, 5} <= reached(root, edges), (root, edges)
    cut = w.totals()
    w.note("errors plot min/E(0)", ratio_min(cut))
    w.note("E|theta|^2 min/start", ratio_min(w.state.result.ms_disagreement))
    assert ratio_min(cut) >= 0.1 and ratio_end(cut) > 1e-2
    assert ratio_min(w.state.result.ms_disagreement) >= 0.1
    page.screenshot(path=str(ARTIFACTS / "story.png"), animations="disabled")
    readme_image(ARTIFACTS / "story.png", "story.png")
    # 5 "Draw a new random realisation: E|ϑ|² still stays up. No theorem of the paper applies
    #   without a spanning tree": the next seed, new curves, the minimum still ≥ 0.1 of the
    #   start; the theorem card says no theorem covers it.
    w.next()
    w.do_it()
    again = w.totals()
    w.note("new seed: errors plot min/E(0)", ratio_min(again))
    assert not np.allclose(again, cut)
    assert ratio_min(again) >= 0.1
    assert ratio_min(w.state.result.ms_disagreement) >= 0.1
    assert "No theorem of the paper covers this scenario" in w.text(".no-theorem-alert")
    w.screenshot()
    # leave: the scenario stays (no new run), nothing outlined
    gen = w.run()["generation"]
    click(page, ".story-leave")
    wait_for(page, lambda: not probe(page, ".block-errors")[1], "the outline removed")
    assert w.state.scenario == w.expected and w.run()["generation"] == gen


def walk_no_spanning_tree(w: Walk) -> None:
    w.start()
    # 1 "Agent 3 hears nobody and agents 0, 1, 2 hear only each other": no arrow into 3, the
    #   arrows into 0, 1, 2 come from 0, 1, 2 only, and none leaves {0, 1, 2, 3} towards them.
    edges, nodes = w.network()
    assert not [s for s, t in edges if t == 3] and nodes["receives_from"][3] == "—"
    into_root = {s for s, t in edges if t in (0, 1, 2)}
    assert into_root and into_root <= {0, 1, 2}, into_root
    assert "no directed spanning tree" in w.text(".graph-facts-pane")
    # 2 "E|ϑ|² never falls below 10 % of its start": the errors plot's minimum ≥ 0.1 of its
    #   start, and the session's E|ϑ|² too.
    w.next()
    stay = w.totals()
    w.note("errors plot min/E(0)", ratio_min(stay))
    w.note("E|theta|^2 min/start", ratio_min(w.state.result.ms_disagreement))
    assert ratio_min(stay) >= 0.1
    assert ratio_min(w.state.result.ms_disagreement) >= 0.1
    # 3 "Every theorem of the paper needs a directed spanning tree": the card says no
    #   theorem covers this scenario, and the hypothesis that fails is the graph's.
    w.next()
    assert "No theorem of the paper covers this scenario" in w.text(".no-theorem-alert")
    assert not w.state.report.applicable and w.state.report.sare_ok
    w.screenshot()
    # 4 "With the edge 0 → 3 back … E|ϑ|² now falls by more than a hundredfold": the arrow
    #   is drawn again, and the errors plot's E(T)/E(0) ≤ 1e-2 (the session's E|ϑ|² too).
    w.next()
    edges, _ = w.network()
    assert (0, 3) in edges
    back = w.totals()
    w.note("edge back: errors plot E(T)/E(0)", ratio_end(back))
    w.note("edge back: E|theta|^2 T/0", ratio_end(w.state.result.ms_disagreement))
    assert ratio_end(back) <= 1e-2
    assert ratio_end(w.state.result.ms_disagreement) <= 1e-2


def walk_consensus_not_stability(w: Walk) -> None:
    w.start()
    # 1 "Replay one path: the agents gather into one group that keeps circling around 0, and
    #   it never stops": at the first frame the agents are spread (their RMS distance from
    #   their centre, s0); at the last frame that spread is below a twentieth of s0
    #   (gathered), and the group is further from 0 than ten times its spread (not at rest at
    #   0); its centre's trail (the last frames) turns about 0 clockwise at the oscillators'
    #   angular speed 1: the angle swept is between half and one and a half times the trail's
    #   duration.
    xy0, _ = w.replay_frame("first")
    spread0 = rms_size(xy0 - xy0.mean(axis=0))
    xy1, trails = w.replay_frame("last")
    centre = xy1.mean(axis=0)
    spread1 = rms_size(xy1 - centre)
    trail = trails.mean(axis=0)  # (records, 2): the group's centre over the trail
    angle = np.unwrap(np.arctan2(trail[:, 1], trail[:, 0]))
    t = np.asarray(w.state.result.t)
    duration = (len(trail) - 1) * float(t[1] - t[0])
    swept = float(angle[0] - angle[-1])  # clockwise: ẋ₁ = x₂, ẋ₂ = −x₁
    w.note("replay: spread first/last frame", [spread0, spread1])
    w.note("replay: distance of the group from 0 at T", float(np.hypot(*centre)))
    w.note("replay: angle swept / trail duration", swept / duration)
    assert spread1 < spread0 / 20
    assert np.hypot(*centre) > 10 * spread1
    assert 0.5 * duration <= swept <= 1.5 * duration, (swept, duration)
    # 2 "The relative states x_i − x_0 go to zero while the states themselves keep
    #   oscillating": the largest plotted |x_i1 − x_01| over the last tenth is below a
    #   twentieth of that over the first tenth; every recorded path's x_01 changes sign within
    #   the last period 2π (the session's sample paths).
    w.next()
    lines = [np.abs(floats(y)) for y in w.relative(1)["ys"]]
    start = max(np.nanmax(y[: len(y) // 10]) for y in lines)
    end = max(np.nanmax(y[-len(y) // 10:]) for y in lines)
    w.note("relative: last tenth / first tenth", end / start)
    assert end < start / 20
    res = w.state.result
    last = np.asarray(res.t) >= res.t[-1] - 2 * math.pi
    for path in np.asarray(res.sample_x):
        x01 = path[last, 0, 0]
        assert x01.min() < 0 < x01.max(), "x_01 did not change sign in the last period"
    # 3 "With u = 0 … E|ϑ|² never falls by more than a tenth and ends above its start": the
    #   effort plot is empty (u = 0), the errors plot's minimum ≥ 0.9 of its start and its
    #   end above the start; the session's E|ϑ|² likewise.
    w.next()
    assert w.state.scenario.protocol == "none"
    off = w.totals()
    d = w.state.result.ms_disagreement
    w.note("u = 0: errors plot min/E(0), E(T)/E(0)", [ratio_min(off), ratio_end(off)])
    w.note("u = 0: E|theta|^2 min/start, T/start", [ratio_min(d), ratio_end(d)])
    assert ratio_min(off) >= 0.9 and ratio_end(off) > 1
    assert ratio_min(d) >= 0.9 and ratio_end(d) > 1
    assert np.all(np.isnan(w.effort())), "a control effort is drawn with u = 0"
    # 4 "With the protocol E|ϑ|² falls by more than 10⁴ while |x_i| does not shrink": E(T)/E(0)
    #   < 1e-4 on the errors plot and on the session's E|ϑ|²; the RMS of |x_i| over the
    #   recorded paths and agents at T is at least that at t = 0.
    w.next()
    on = w.totals()
    d = w.state.result.ms_disagreement
    x = np.asarray(w.state.result.sample_x)
    w.note("on: errors plot E(T)/E(0)", ratio_end(on))
    w.note("on: E|theta|^2 T/0", ratio_end(d))
    w.note("on: RMS |x_i| at 0, T", [rms_size(x[:, 0]), rms_size(x[:, -1])])
    assert ratio_end(on) < 1e-4 and ratio_end(d) < 1e-4
    assert rms_size(x[:, -1]) >= rms_size(x[:, 0])
    w.screenshot()


def walk_gamma_speeds_adaptation(w: Walk) -> None:
    w.start()
    # 1 "The gains start at c_i(0) = 0.01 and the agents start close together … At γ = 0 the
    #   gains stay far below 1 over the whole run": every plotted mean gain starts at 0.01;
    #   every plotted |x_i − x_0| at t = 0 is below 0.25 (a quarter of a unit); every mean
    #   gain stays below 0.25 ("far below 1") up to T.
    c = w.gains()
    w.note("gamma 0: mean gains at T", list(c[:, -1]))
    np.testing.assert_allclose(c[:, 0], 0.01, rtol=1e-12)
    for k in (1, 2):
        first = [abs(floats(y)[0]) for y in w.relative(k)["ys"]]
        assert max(first) < 0.25, (k, first)
    assert np.nanmax(c) < 0.25
    slow_c = c
    # 2 "… the oscillators pull on each other only weakly, so E|ϑ|² falls slowly": it falls
    #   (E(T) < E(0)) but less than a hundredfold over the run (E(T)/E(0) > 1e-2), on the
    #   errors plot and on the session's E|ϑ|².
    w.next()
    slow = w.totals()
    d = w.state.result.ms_disagreement
    w.note("gamma 0: errors plot E(T)/E(0)", ratio_end(slow))
    w.note("gamma 0: E|theta|^2 T/0", ratio_end(d))
    assert 1e-2 < ratio_end(slow) < 1 and 1e-2 < ratio_end(d) < 1
    # 3 "Drag γ to about 1 … lets the gains catch up within a few time units": asked for; the
    #   step's button moves the slider into [0.8, 1.2]; then the mean gain (over agents)
    #   passes the γ = 0 run's final mean gain before t = 3 ("a few time units" of T = 10),
    #   and ends above it.
    w.next()
    w.do_it()
    assert 0.8 <= w.state.scenario.gamma <= 1.2
    slider = w.page.locator(".slider-gamma [role=slider]").first
    assert 0.8 <= float(slider.get_attribute("aria-valuetext")) <= 1.2
    fast_c = w.gains()
    t = w.times()
    target = float(np.mean(slow_c[:, -1]))
    mean = np.mean(fast_c, axis=0)
    caught = float(t[np.argmax(mean >= target)]) if (mean >= target).any() else math.inf
    w.note("gamma 1: t where the mean gain passes gamma 0's final mean gain", caught)
    w.note("gamma 1: mean gain at T", float(mean[-1]))
    assert caught <= 3.0 and mean[-1] > target
    # 4 "The comparison runs γ = 0, 0.5 and 1 on the same noise. At T, E|ϑ|² at γ = 1 is over
    #   a thousand times below γ = 0": the comparison's curves are γ = 0, 0.5, 1 of the seed
    #   of the page; their ends: γ = 0 over 1000× γ = 1.
    w.next()
    cmp = w.comparison()
    assert sorted(cmp) == [0.0, 0.5, 1.0]
    seeds = {r.scenario.seed for r in w.state.comparison.values()}
    assert seeds == {w.state.scenario.seed}
    w.note("comparison E(T) at gamma 0, 0.5, 1", [float(cmp[g][-1]) for g in (0, 0.5, 1)])
    assert cmp[0.0][-1] > 1000 * cmp[1.0][-1]
    w.screenshot()
    # 5 "Draw new noise: the order of the three curves stays the same": the next seed, new
    #   curves, and γ = 0 above γ = 0.5 above γ = 1 at every record of the run's second half
    #   (and at T).
    w.next()
    w.do_it()
    again = w.comparison()
    assert not np.allclose(again[1.0], cmp[1.0])
    half = len(again[0.0]) // 2
    w.note("new seed: comparison E(T) at gamma 0, 0.5, 1",
           [float(again[g][-1]) for g in (0, 0.5, 1)])
    assert np.all(again[0.0][half:] > again[0.5][half:])
    assert np.all(again[0.5][half:] > again[1.0][half:])


def walk_effect_of_mu(w: Walk) -> None:
    w.start()
    # 1 "With μ = 3 the first control effort |u_i| is in the thousands (log axis)": the
    #   largest plotted |u_i(0)| is in [1000, 10000).
    assert w.state.scenario.mu == 3.0
    kick3 = float(np.nanmax(w.effort()[:, 0]))
    gains3 = w.gains()
    w.note("mu 3: largest |u_i(0)|", kick3)
    assert 1000 <= kick3 < 10000
    # 2 "With μ = 1 the first kick is more than a hundred times smaller".
    w.next()
    assert w.state.scenario.mu == 1.0
    kick1 = float(np.nanmax(w.effort()[:, 0]))
    w.note("mu 1: largest |u_i(0)|", kick1)
    assert kick3 > 100 * kick1
    # 3 "With μ = 1 the adaptive gains c_i must grow about three times as much as with
    #   μ = 3": the mean over agents of the plotted c_i(T) − c_i(0) is between 2 and 4 times
    #   (about three) that of μ = 3 (step 1's plot).
    w.next()
    gains1 = w.gains()
    grow1 = float(np.mean(gains1[:, -1] - gains1[:, 0]))
    grow3 = float(np.mean(gains3[:, -1] - gains3[:, 0]))
    w.note("gain growth mu 1, mu 3, ratio", [grow1, grow3, grow1 / grow3])
    assert 2 <= grow1 / grow3 <= 4
    errors1 = w.totals()
    d1 = w.state.result.ms_disagreement
    w.screenshot()
    # 4 "Yet μ = 3 ends no closer to agreement. Once σ_i is small, Σ_i is close to 1 for
    #   both": back at μ = 3 the gains are step 1's again; the errors plot at T (and the
    #   session's E|ϑ|²(T)) is not below μ = 1's; Σ_i → k1·k2^μ = 1 as σ_i → 0.
    w.next()
    sc = w.state.scenario
    assert sc.mu == 3.0
    np.testing.assert_allclose(w.gains(), gains3, rtol=1e-12)
    errors3, d3 = w.totals(), w.state.result.ms_disagreement
    w.note("errors plot E(T) mu 3, mu 1", [float(errors3[-1]), float(errors1[-1])])
    assert errors3[-1] >= errors1[-1] and d3[-1] >= d1[-1]
    assert sc.k1 * sc.k2 ** 3 == pytest.approx(1) and sc.k1 * sc.k2 ** 1 == pytest.approx(1)


def walk_noise_too_strong(w: Walk) -> None:
    w.start()
    # 1 "At noise scale 1 the Riccati equation has no solution, so there are no gains and
    #   nothing runs": the theorem card says so; the plots are marked as an earlier one's.
    assert w.state.scenario.noise_scale == 1.0
    w.note("no SARE", expect_no_theorem_for_sare(w))
    # 2 "x₁ decays at rate 0.5 on its own but no input reaches it, and its noise 1.5·s·x₁ dw
    #   makes E x₁² grow once 2·(−0.5) + (1.5 s)² > 0. That is every noise scale s above
    #   2/3": A's first row is (−0.5, 0, 0), B's first row 0, C's first row (1.5, 0, 0); the
    #   margin √(2·0.5)/1.5 is 2/3, and the largest noise scale for which the SARE solves is
    #   2/3 within 0.5 %.
    w.next()
    sc = w.state.scenario
    np.testing.assert_array_equal(sc.A[0], [-0.5, 0, 0])
    np.testing.assert_array_equal(np.asarray(sc.B)[0], 0)
    np.testing.assert_array_equal(sc.C[0], [1.5, 0, 0])
    assert math.sqrt(-2 * sc.A[0, 0]) / sc.C[0, 0] == pytest.approx(2 / 3, rel=1e-12)
    margin = engine.presets.sare_noise_margin(sc)
    w.note("SARE noise margin", margin)
    assert margin == pytest.approx(2 / 3, rel=5e-3)
    assert "the SARE has no positive definite solution" in w.text(".no-theorem-alert")
    # 3 "At noise scale 0.6, below the margin 2/3, the SARE has its solution and the protocol
    #   runs": the card names a theorem, no alert; a complete run at noise scale 0.6 is on the
    #   plots (the browser's run_info).
    w.next()
    wait_for(w.page, lambda: w.text(".theorem-panel").startswith("Applies: Theorem"),
             "a theorem named", 15)
    w.note("noise 0.6: theorem card", w.text(".theorem-panel").splitlines()[0])
    assert w.state.report.sare_ok and w.text(".no-theorem-alert").strip() == ""
    run = w.run()
    assert run["noise_scale"] == 0.6 and run["complete"] and run["n_paths_used"] > 0
    # 4 "Below the margin the agents reach agreement: E|ϑ|² falls by more than a hundredfold".
    w.next()
    agree = w.totals()
    w.note("noise 0.6: errors plot E(T)/E(0)", ratio_end(agree))
    w.note("noise 0.6: E|theta|^2 T/0", ratio_end(w.state.result.ms_disagreement))
    assert ratio_end(agree) <= 1e-2 and ratio_end(w.state.result.ms_disagreement) <= 1e-2
    # 5 "Drag the noise scale above 2/3: the solution is gone again": → pressed on the noise
    #   slider's handle (as a user drags it) until it is in [0.7, 1.0]; the card says there is
    #   no SARE solution again.
    w.next()
    value = w.drag_slider("noise_scale")
    w.note("noise scale dragged to", value)
    assert w.state.scenario.noise_scale == pytest.approx(value)
    expect_no_theorem_for_sare(w)
    w.screenshot()


def walk_step_too_large(w: Walk) -> None:
    w.start()
    # 1 "Explicit Euler at dt = 0.01 on the stiff paper model: 43 of the 100 paths overflow,
    #   the first at t = 0.06. They are counted and left out, never drawn": run_info counts
    #   43 diverged of 100; the page's divergence note says "43 of 100", "t = 0.06"; the
    #   session's first divergence is within half a step of 0.06; the relative-state plots
    #   draw only paths that did not diverge, every value finite.
    sc = w.state.scenario
    assert (sc.scheme, sc.dt, sc.n_paths) == ("euler", 0.01, 100)
    np.testing.assert_array_equal(sc.A, engine.presets.paper_directed().A)  # the paper's
    run = w.run()
    assert (run["n_diverged"], run["n_paths_done"]) == (43, 100)
    note = w.text(".divergence-alert")
    assert "43 of 100 paths diverged" in note and "t = 0.06" in note, note
    res = w.state.result
    assert abs(res.first_divergence_time - 0.06) <= sc.dt / 2
    lost = set(np.asarray(res.diverged_paths).tolist())
    for k in (1, 2):
        drawn = w.relative(k)
        assert drawn["ys"] and not set(drawn["path"]) & lost, (set(drawn["path"]), k)
        assert all(np.isfinite(floats(y)).all() for y in drawn["ys"])
    w.note("diverged paths, first time", [run["n_diverged"], res.first_divergence_time])
    w.note("drawn sample paths", sorted(set(w.relative(1)["path"])))
    euler_lost = run["n_diverged"]
    # 2 "The mean-square curves are over the surviving paths only, and the summary says how
    #   many were lost": the errors plot's label counts 57 paths and 43 diverged; its curves
    #   are finite at every record (one overflowed path in a mean would make it infinite).
    w.next()
    label = w.model_text("errors_paths_label")
    assert re.search(r"\b57 paths\b", label) and re.search(r"\b43 diverged\b", label), label
    assert np.isfinite(w.totals()).all()
    w.screenshot()
    # 3 "The drift-implicit scheme … at the same dt, and no path is lost".
    w.next()
    assert (w.state.scenario.scheme, w.state.scenario.dt) == ("implicit", 0.01)
    assert w.run()["n_diverged"] == 0 and w.run()["n_paths_used"] == 100
    implicit_end = float(w.state.result.ms_disagreement[-1])
    implicit_plot = float(w.totals()[-1])
    # 4 "Explicit Euler again at dt = 0.01: the paths blow up again": as many as in step 1.
    w.next()
    assert w.state.scenario.scheme == "euler"
    assert w.run()["n_diverged"] == euler_lost > 0
    # 5 "At dt = 0.0025 explicit Euler keeps every path, and E|ϑ|²(T) agrees with the implicit
    #   scheme's within 10 %": no path lost; the session's E|ϑ|²(T) and the errors plot at T
    #   within 10 % of step 3's.
    w.next()
    assert (w.state.scenario.scheme, w.state.scenario.dt) == ("euler", 0.0025)
    assert w.run()["n_diverged"] == 0 and w.run()["n_paths_used"] == 100
    quarter_end = float(w.state.result.ms_disagreement[-1])
    w.note("E|theta|^2(T) implicit dt 0.01, euler dt 0.0025", [implicit_end, quarter_end])
    assert abs(quarter_end / implicit_end - 1) <= 0.1
    assert abs(float(w.totals()[-1]) / implicit_plot - 1) <= 0.1


def walk_paper_gamma_comparison(w: Walk) -> None:
    w.start()
    # 1 "The paper's comparison of γ = 0, 0.5 and 1: the curves lie on top of each other,
    #   with fitted rates 1.000": three curves, which differ by under 1 % at every record
    #   (indistinguishable on the log axis); each fitted rate rounds to 1.000 (|r − 1| <
    #   5e-4), also in the legend.
    cmp = w.comparison()
    assert sorted(cmp) == [0.0, 0.5, 1.0]
    curves = np.array([cmp[g] for g in sorted(cmp)])
    spread = float(np.max((curves.max(0) - curves.min(0)) / curves.min(0)))
    rates = w.comparison_rates()
    w.note("largest relative spread of the three curves", spread)
    w.note("fitted rates", rates)
    assert spread < 0.01
    assert all(abs(r - 1) < 5e-4 for r in rates.values()), rates
    labels = column(w.page, "comparison_lines", "label")
    assert all("fitted rate 1.000" in lab for lab in labels), labels
    w.screenshot()
    # 2 "In the paper's example A is stable and E|ϑ|² decays at rate 1 = 2 · 0.5, the rate of
    #   the agents' own slowest mode": A's eigenvalues are negative, the largest −0.5; the
    #   errors plot's log-slope over the last three quarters of the run is −1 within 1 %, as
    #   is that of the session's E|ϑ|².
    #   The input reaches x₁ only through 0.1·x₂: B's first row is 0 and A's is (−0.5, 0.1).
    w.next()
    sc = w.state.scenario
    eig = np.linalg.eigvals(sc.A).real
    assert eig.max() == pytest.approx(-0.5) and (eig < 0).all()
    np.testing.assert_array_equal(sc.A[0], [-0.5, 0.1])
    np.testing.assert_array_equal(np.asarray(sc.B)[0], 0)
    t, tot = w.times(), w.totals()
    i = len(t) // 4
    slope = -(math.log(tot[-1]) - math.log(tot[i])) / (t[-1] - t[i])
    d = w.state.result.ms_disagreement
    slope_d = -(math.log(d[-1]) - math.log(d[i])) / (t[-1] - t[i])
    w.note("decay rate of the errors plot, of E|theta|^2", [slope, slope_d])
    assert slope == pytest.approx(1, rel=0.01) and slope_d == pytest.approx(1, rel=0.01)
    # 3 "Draw new noise: the three curves still coincide": the next seed, new curves, under
    #   1 % apart at every record.
    w.next()
    w.do_it()
    again = w.comparison()
    assert not np.allclose(again[0.0], cmp[0.0])
    curves = np.array([again[g] for g in sorted(again)])
    spread = float(np.max((curves.max(0) - curves.min(0)) / curves.min(0)))
    w.note("new seed: largest relative spread", spread)
    assert spread < 0.01


WALKS = {
    "network_matters": walk_network_matters,
    "no_spanning_tree": walk_no_spanning_tree,
    "consensus_not_stability": walk_consensus_not_stability,
    "gamma_speeds_adaptation": walk_gamma_speeds_adaptation,
    "effect_of_mu": walk_effect_of_mu,
    "noise_too_strong": walk_noise_too_strong,
    "step_too_large": walk_step_too_large,
    "paper_gamma_comparison": walk_paper_gamma_comparison,
}


@pytest.mark.slow
@pytest.mark.parametrize("key", STORY_KEYS)
def test_walk_the_story(page, story_server, stories, artifacts, key):
    assert key in WALKS, f"story {key!r} of assets/stories.json has no browser walk here"
    page.set_viewport_size({"width": 1280, "height": 800})
    walk = Walk(page, story_server, stories[key], artifacts)
    WALKS[key](walk)
    walk.finish()


# =============================================================================== presenter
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
    page.screenshot(path=str(ARTIFACTS / "presenter.png"), animations="disabled")
    readme_image(ARTIFACTS / "presenter.png", "presenter.png")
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
    # the large plot whole on the first screen, sized to the window, beside the open sidebar
    sidebar_hidden = "document.getElementById('sidebar').classList.contains('hidden')"
    assert not page.evaluate(sidebar_hidden)
    whole = """() => { const doc = Bokeh.documents[0];
      const v = Bokeh.index.find_one(doc.get_model_by_name('errors_figure'));
      const r = v.el.getBoundingClientRect();
      return [r.top, r.bottom, r.height, window.scrollY, window.innerHeight]; }"""
    wait_for(page, lambda: (lambda f: f[0] >= 0 and f[1] <= f[4] and f[2] >= 190)(
        page.evaluate(whole)), "the errors plot whole in the 480 px window", timeout=60)
    for sel in (".rerun-button", ".reseed-button"):  # nothing cut at the window's edge
        box = page.locator(f"{sel} button").first.bounding_box()
        assert box is not None and box["x"] + box["width"] <= 853 + 1, (sel, box)
    page.screenshot(path=str(ARTIFACTS / "presenter-150.png"), animations="disabled")
    page.locator("#sidebar-button").click()  # the template's button closes it, and opens it
    wait_for(page, lambda: page.evaluate(sidebar_hidden), "the sidebar closed")
    page.locator("#sidebar-button").click()
    wait_for(page, lambda: not page.evaluate(sidebar_hidden), "the sidebar open again")
    ctx.close()
