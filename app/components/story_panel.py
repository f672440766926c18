"""Guided stories on the page: pick a story, step through it, leave it at any step.

A story (:mod:`app.state.stories`, ``assets/stories.json``) is a preset told in 3–6 steps. Entering
step k loads the scenario a user who followed the story has reached there
(:func:`step_scenario`): the preset's scenario with every earlier step applied and this step's
``set``. A step whose action the user must do (delete an edge, drag a slider) does *not* do it:
it asks for it, and says whether it is done (``Action.satisfied_by`` of the current scenario,
re-checked on every change of ``state.scenario``); Next waits for it, or "Do it for me" does
it. A press (run again, new random realisation) is a button in the step. Leaving keeps the
current scenario: the user keeps exploring from there.

The step's ``focus`` names a view; :data:`FOCUS_SELECTORS` maps it to that view's CSS class
and :class:`StoryFocus`, a small JS component inside the panel, scrolls the element into view
and outlines it (it finds the element through Panel's shadow roots and adopts
``assets/story.css`` into the root that holds it). For a delete-edge step ``highlight_edge``
holds the edge (source, target) for the network editor to highlight.
"""

from __future__ import annotations

import logging

import panel as pn
import param
from panel.custom import JSComponent

import engine
from app.components.controls import FIELD_LABELS
from app.components.js import read_js
from app.components.widgets import ASSETS, CSS, alert, callback, invisible, set_alert
from app.render.text import as_html
from app.state.state import ExplorerState
from app.state.stories import Story, delete_edge, load_stories

log = logging.getLogger(__name__)

__all__ = ["FOCUS_SELECTORS", "STORY_CSS", "StoryFocus", "StoryPanel", "step_scenario"]

#: A step's ``focus`` → the CSS selector of the view that shows its point.
FOCUS_SELECTORS = {
    "graph": ".graph-card", "relative": ".block-relative", "errors": ".block-errors",
    "gains": ".block-gains", "effort": ".block-effort", "comparison": ".comparison-card",
    "theorem": ".theorem-card", "replay": ".agents-card",
}
#: Actions the user does on the page (the others are done by a button of the step).
USER_ACTIONS = ("delete_edge", "drag")
PRESS_LABELS = {"rerun": "Run again", "reseed": "New random realisation"}


def _read(name: str) -> str:
    try:
        return (ASSETS / name).read_text()
    except OSError:
        log.warning("assets/%s is missing: stories show without highlight", name)
        return ""


#: The highlight of the focused view and the story card's own styles.
STORY_CSS = _read("story.css")


def step_scenario(story: Story, index: int, current: engine.Scenario | None = None
                  ) -> engine.Scenario:
    """The scenario entering step ``index`` (0-based) loads.

    ``story.scenario_at(index)`` with earlier drags done — at the value the user dragged to
    when ``current`` has it inside the window, else at the window's middle — except that a
    step whose own action the user must do (delete an edge, drag) is entered *before* that
    action: only its ``set`` is applied."""
    step = story.steps[index]
    scenario = story.base() if index == 0 else story.scenario_at(index - 1, perform_drags=True)
    if step.action is not None and step.action.kind in USER_ACTIONS:
        scenario = scenario.replace(**step.set) if step.set else scenario
    else:
        scenario = step.apply(scenario, perform_drags=True)
    if current is not None:
        kept = {}
        for earlier in story.steps[:index]:
            action = earlier.action
            if action is not None and action.kind == "drag" and action.satisfied_by(current):
                kept[action.field] = getattr(current, action.field)
        if kept:
            scenario = scenario.replace(**kept)
    return scenario


class StoryFocus(JSComponent):
    """Invisible: scrolls ``target`` (a CSS selector, found through every shadow root) into
    view and gives it the class ``story-focus``; an empty target removes the class. Each
    change of ``pulse`` does it again (the same view, a new step)."""

    target = param.String(default="", doc="server → browser: CSS selector of the view")
    pulse = param.Integer(default=0, doc="server → browser: bump to scroll again")
    css = param.String(default="", doc="the highlight stylesheet (assets/story.css)")
    found = param.String(default="", doc="browser → server: '<pulse> <selector>' once shown")

    _esm = read_js("story_focus.js")

    def __init__(self, **params):
        super().__init__(**invisible(params, STORY_CSS))


class StoryPanel(pn.viewable.Viewer):
    """The story selector and, while a story is on, its current step."""

    state = param.ClassSelector(class_=ExplorerState)
    active = param.Boolean(False, doc="a story is on")
    story_key = param.String("", doc="the preset key of the story that is on")
    step_index = param.Integer(-1, doc="0-based step of the story that is on (-1: none)")
    focus = param.String("", doc="the view the step points at (a key of FOCUS_SELECTORS)")
    highlight_edge = param.Parameter(None, doc="(source, target) to highlight on the graph")
    done = param.Boolean(False, doc="the step's action is done (True without an action)")

    def __init__(self, state: ExplorerState, presets: dict, stories: dict | None = None,
                 selectors: dict | None = None, **params):
        super().__init__(state=state, **params)
        self.presets = presets
        self.selectors = dict(FOCUS_SELECTORS if selectors is None else selectors)
        self.load_error = alert("danger", "story-load-error")
        if stories is None:
            try:
                stories = load_stories(presets=presets)
            except (OSError, ValueError) as exc:  # StoryError, JSONDecodeError
                log.warning("stories not loaded: %s", exc)
                set_alert(self.load_error, f"The stories could not be read: {exc}")
                stories = {}
        self.stories: dict[str, Story] = dict(stories)
        self._pressed = False
        self.select = pn.widgets.Select(
            label="Stories", options={s.title: k for k, s in self.stories.items()},
            sizing_mode="stretch_width", css_classes=["story-select"],
            disabled=not self.stories)
        self.start_button = pn.widgets.Button(label="Start", color="primary", width=80,
                                              align="end", css_classes=["story-start"],
                                              disabled=not self.stories)
        self.step_html = self._html("story-step-pane")
        self.task_html = self._html("story-task-pane")
        self.act_button = pn.widgets.Button(label="", color="warning", visible=False,
                                            sizing_mode="stretch_width",
                                            css_classes=["story-act"], margin=(2, 10))
        self.back_button = pn.widgets.Button(label="◀ Back", width=80, css_classes=["story-back"])
        self.next_button = pn.widgets.Button(label="Next ▶", color="primary", width=80,
                                             css_classes=["story-next"])
        self.leave_button = pn.widgets.Button(label="Leave", width=80,
                                              css_classes=["story-leave"])
        self.focuser = StoryFocus()
        self.start_button.on_click(self._on_start)
        self.back_button.on_click(self._on_back)
        self.next_button.on_click(self._on_next)
        self.leave_button.on_click(self._on_leave)
        self.act_button.on_click(self._on_act)
        self.step_box = pn.Column(self.step_html, self.task_html, self.act_button,
                                  # wraps: in a narrow sidebar (150 % zoom) a Row cut "Leave"
                                  pn.FlexBox(self.back_button, self.next_button,
                                             self.leave_button, flex_wrap="wrap",
                                             margin=(4, 5), css_classes=["story-nav"]),
                                  visible=False, sizing_mode="stretch_width",
                                  css_classes=["story-box"])
        state.param.watch(self._on_scenario, ["scenario"])

    @staticmethod
    def _html(css: str) -> pn.pane.HTML:
        return pn.pane.HTML("", stylesheets=[CSS, STORY_CSS], css_classes=[css],
                            sizing_mode="stretch_width", margin=(0, 10))

    def __panel__(self):
        return pn.Column(pn.Row(self.select, self.start_button, sizing_mode="stretch_width"),
                         self.load_error, self.step_box, self.focuser,
                         sizing_mode="stretch_width", css_classes=["story-panel"])

    # ---------------------------------------------------------------- read-outs
    @property
    def story(self) -> Story | None:
        return self.stories.get(self.story_key) if self.active else None

    @property
    def step(self):
        story = self.story
        return None if story is None else story.steps[self.step_index]

    # ---------------------------------------------------------------- moving through a story
    def start(self, key: str) -> None:
        """Start the story of preset ``key`` at its first step."""
        if key not in self.stories:
            raise KeyError(f"no story {key!r} (stories: {', '.join(self.stories)})")
        self.param.update(active=True, story_key=key, step_index=-1)
        self.goto(0)

    def goto(self, index: int) -> None:
        """Enter step ``index`` (0-based) of the story that is on."""
        story = self.story
        if story is None:
            return
        index = max(0, min(int(index), len(story) - 1))
        s = self.state
        target = step_scenario(story, index, s.scenario)
        self._pressed = False
        self.step_index = index
        if target != s.scenario or s.errors:
            preset = self.presets.get(story.key)
            keep = s.positions is not None and len(s.positions) == target.n_agents
            s.notice = ""
            s.load_scenario(target, positions=s.positions if keep else None,
                            title=preset.label if preset else story.title,
                            description=preset.explanation if preset else "", key=story.key,
                            compare_gammas=preset.compare_gammas if preset else None)
        self._show()
        self.focus = story.steps[index].focus
        self.focuser.param.update(target=self.selectors.get(self.focus, ""),
                                  pulse=self.focuser.pulse + 1)

    def next(self) -> None:
        if self.story is not None and self.done and self.step_index < len(self.story) - 1:
            self.goto(self.step_index + 1)

    def back(self) -> None:
        if self.story is not None and self.step_index > 0:
            self.goto(self.step_index - 1)

    def leave(self) -> None:
        """End the story; the scenario stays as it is."""
        self.param.update(active=False, story_key="", step_index=-1, focus="",
                          highlight_edge=None, done=False)
        self.focuser.target = ""
        self.step_box.visible = False

    def do_it(self) -> None:
        """Do the step's action: delete the edge, move the slider, press the button."""
        step, s = self.step, self.state
        if step is None or step.action is None:
            return
        action = step.action
        if action.kind == "delete_edge":
            s.set_graph(engine.graphs.to_dense(delete_edge(s.scenario.adjacency, *action.edge)),
                        positions=s.positions)
        elif action.kind == "drag":
            lo, hi = action.target
            s.set(**{action.field: 0.5 * (lo + hi)})
        elif action.button == "rerun":
            s.rerun()
            self._pressed = True
        else:
            s.reseed()
            self._pressed = True
        self._show()

    # ---------------------------------------------------------------- drawing
    def _show(self) -> None:
        story, step = self.story, self.step
        if story is None:
            return
        k, n = self.step_index, len(story)
        self.step_html.object = (
            f'<div class="story-step"><div class="story-count">{as_html(story.title)} · step '
            f'{k + 1} of {n}</div><h4>{as_html(step.title)}</h4><p>{as_html(step.text)}</p>'
            "</div>")
        action = step.action
        done = True
        task, button = "", ""
        if action is not None:
            satisfied = action.satisfied_by(self.state.scenario)
            if action.kind == "delete_edge":
                source, target = action.edge
                task = (f"Your turn: delete the edge {source} → {target} on the graph (the "
                        "editor's delete mode, then click the highlighted arrow).")
                button = "Do it for me"
            elif action.kind == "drag":
                lo, hi = action.target
                name = FIELD_LABELS.get(action.field, action.field)
                now = float(getattr(self.state.scenario, action.field))
                task = (f"Your turn: drag the {name} slider to between {lo:g} and {hi:g} "
                        f"(now {now:g}).")
                button = "Do it for me"
            else:
                satisfied = self._pressed
                task = f"Press “{PRESS_LABELS[action.button]}”."
                button = PRESS_LABELS[action.button]
            done = bool(satisfied) or action.kind == "press"
            mark = "done ✓" if satisfied else "not yet"
            self.task_html.object = (f'<div class="story-task{" done" if satisfied else ""}">'
                                     f'{as_html(task)} <span class="state">{mark}</span></div>')
            # a done step greys its button rather than hiding it: the row below must not
            # jump from under a pointer on its way to "Leave" or "Next"
            finished = bool(satisfied) and action.kind != "press"
            self.act_button.param.update(label="Done ✓" if finished else button,
                                         disabled=finished, visible=True)
        else:
            self.task_html.object = ""
            self.act_button.visible = False
        edge = (action.edge if action is not None and action.kind == "delete_edge"
                and not done else None)
        self.param.update(done=done, highlight_edge=edge)
        self.back_button.disabled = k == 0
        self.next_button.disabled = not done or k == n - 1
        self.step_box.visible = True

    # ---------------------------------------------------------------- callbacks
    @callback
    def _on_start(self, event=None) -> None:
        if self.select.value:
            self.start(self.select.value)

    @callback
    def _on_next(self, event=None) -> None:
        self.next()

    @callback
    def _on_back(self, event=None) -> None:
        self.back()

    @callback
    def _on_leave(self, event=None) -> None:
        self.leave()

    @callback
    def _on_act(self, event=None) -> None:
        self.do_it()

    @callback
    def _on_scenario(self, *events) -> None:
        if self.story is not None:
            self._show()
