"""Guided stories: each teaching preset told in 3–6 steps, read from ``assets/stories.json``.

Stories are data. The file holds ``{"stories": {preset_key: {"title": ..., "steps": [...]}}}``;
each step is ::

    {"title": "Delete one edge",                  # short heading
     "text": "One or two sentences.",
     "set": {"gamma": 1.0},                        # optional: Scenario fields to change
     "action": {"kind": "delete_edge", "edge": [0, 3]},   # optional, one of the kinds below
     "focus": "graph"}                             # the view that shows the point

Actions ask the user for one thing:

* ``{"kind": "delete_edge", "edge": [source, target]}``: delete the edge source → target (the
  arrow of the graph view, ``W[target, source]``; both directions on an undirected graph);
* ``{"kind": "drag", "field": "gamma", "target": [lo, hi]}``: move a slider into [lo, hi];
* ``{"kind": "press", "button": "rerun" | "reseed"}``: press a button.

:func:`load_stories` validates everything up front and raises :class:`StoryError` naming the
story, the step (counted from 1) and the field. :meth:`Story.scenario_at` is the scenario a
user who followed the story reaches at a step: the preset's scenario with every ``set`` and
every ``delete_edge`` up to that step applied (drags too with ``perform_drags=True``, at the
middle of their window; presses change nothing in the scenario).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import scipy.sparse as sp

import engine
from app.server.resources import ASSETS
from app.state.presets import AppPreset, load_presets

__all__ = ["ACTION_KINDS", "BUTTONS", "FOCI", "STORIES_PATH", "Action", "Step", "Story",
           "StoryError", "delete_edge", "load_stories"]

STORIES_PATH = ASSETS / "stories.json"

#: The views a step can point at.
FOCI = ("graph", "relative", "errors", "gains", "effort", "comparison", "theorem", "replay")
ACTION_KINDS = ("delete_edge", "drag", "press")
BUTTONS = ("rerun", "reseed")
STEP_KEYS = ("title", "text", "set", "action", "focus")
MIN_STEPS, MAX_STEPS = 3, 6
_SCENARIO_FIELDS = tuple(f.name for f in dataclasses.fields(engine.Scenario))


class StoryError(ValueError):
    """A story that does not validate; ``story``, ``step`` (1-based, None for the story
    itself) and ``field`` say where."""

    def __init__(self, story: str, step: int | None, field: str | None, message: str):
        self.story, self.step, self.field = story, step, field
        where = f"story {story!r}"
        if step is not None:
            where += f", step {step}"
        if field is not None:
            where += f", `{field}`"
        super().__init__(f"{where}: {message}")


@dataclass(frozen=True)
class Action:
    """What a step asks the user to do (only the attributes of its ``kind`` are set)."""

    kind: str
    edge: tuple[int, int] | None = None
    field: str | None = None
    target: tuple[float, float] | None = None
    button: str | None = None

    def satisfied_by(self, scenario: engine.Scenario) -> bool | None:
        """Whether ``scenario`` shows the action done: the edge gone, the field inside the
        window; None for a press (nothing in the scenario shows it)."""
        if self.kind == "delete_edge":
            source, target = self.edge
            return not _has_edge(scenario.adjacency, source, target)
        if self.kind == "drag":
            lo, hi = self.target
            return lo <= float(getattr(scenario, self.field)) <= hi
        return None


@dataclass(frozen=True)
class Step:
    """One step: a heading, one or two sentences, the view to look at, and optionally fields
    to set and one action."""

    title: str
    text: str
    focus: str
    set: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    action: Action | None = None

    @property
    def changes_scenario(self) -> bool:
        """True when following the step changes the scenario (a ``set``, an edge deleted or
        a slider dragged)."""
        return bool(self.set) or (self.action is not None
                                  and self.action.kind in ("delete_edge", "drag"))

    def apply(self, scenario: engine.Scenario, *, perform_drags: bool = False) -> engine.Scenario:
        """``scenario`` after this step: its ``set``, then a ``delete_edge`` (and a drag, to
        the middle of its window, with ``perform_drags``)."""
        if self.set:
            scenario = scenario.replace(**self.set)
        if self.action is not None:
            if self.action.kind == "delete_edge":
                scenario = scenario.replace(
                    adjacency=delete_edge(scenario.adjacency, *self.action.edge))
            elif self.action.kind == "drag" and perform_drags:
                lo, hi = self.action.target
                scenario = scenario.replace(**{self.action.field: 0.5 * (lo + hi)})
        return scenario


@dataclass(frozen=True, eq=False)
class Story:
    """The story of one preset: ``key`` (the preset's), a title and 3–6 steps."""

    key: str
    title: str
    steps: tuple[Step, ...]
    base: Callable[[], engine.Scenario]

    def __len__(self) -> int:
        return len(self.steps)

    def scenario_at(self, step_index: int, *, perform_drags: bool = False) -> engine.Scenario:
        """The preset's scenario with steps 0 … ``step_index`` (0-based) applied."""
        if not 0 <= step_index < len(self.steps):
            raise IndexError(f"story {self.key!r} has steps 0 … {len(self.steps) - 1}, "
                             f"asked for {step_index}")
        scenario = self.base()
        for step in self.steps[: step_index + 1]:
            scenario = step.apply(scenario, perform_drags=perform_drags)
        return scenario


# --------------------------------------------------------------------------- graph edits
def _has_edge(W, source: int, target: int) -> bool:
    return bool(W[target, source] > 0)


def delete_edge(W, source: int, target: int):
    """A copy of the weights ``W`` without the edge source → target (W[target, source]),
    and without target → source too when ``W`` is symmetric (an undirected graph)."""
    if sp.issparse(W):
        symmetric = (abs(W - W.T) > 0).nnz == 0
        out = sp.lil_array(W, copy=True)
    else:
        out = np.array(W, dtype=float, copy=True)
        symmetric = np.array_equal(out, out.T)
    out[target, source] = 0.0
    if symmetric:
        out[source, target] = 0.0
    return sp.csr_array(out) if sp.issparse(W) else out


# --------------------------------------------------------------------------- validation
def _text(value: Any, story: str, step: int | None, name: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise StoryError(story, step, name, f"must be a non-empty string, found {value!r:.60}")
    return value


def _integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _number(value: Any) -> bool:
    return (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value))


def _action(spec: Any, scenario: engine.Scenario, story: str, step: int) -> Action:
    if not isinstance(spec, dict):
        raise StoryError(story, step, "action", f"must be an object, found {spec!r:.60}")
    kind = spec.get("kind")
    if kind not in ACTION_KINDS:
        raise StoryError(story, step, "action.kind",
                         f"must be one of {', '.join(map(repr, ACTION_KINDS))}, found "
                         f"{kind!r:.60}")
    allowed = {"delete_edge": {"kind", "edge"}, "drag": {"kind", "field", "target"},
               "press": {"kind", "button"}}[kind]
    unknown = sorted(set(spec) - allowed)
    if unknown:
        raise StoryError(story, step, f"action.{unknown[0]}",
                         f"is not a field of a {kind!r} action (it takes "
                         f"{', '.join(sorted(allowed))})")
    if kind == "delete_edge":
        edge = spec.get("edge")
        N = scenario.n_agents
        if not (isinstance(edge, list) and len(edge) == 2 and all(map(_integer, edge))):
            raise StoryError(story, step, "action.edge",
                             f"must be [source, target], two agent indices; found {edge!r:.60}")
        source, target = edge
        if not (0 <= source < N and 0 <= target < N) or source == target:
            raise StoryError(story, step, "action.edge",
                             f"must name two different agents in 0 … {N - 1}, found {edge}")
        if not _has_edge(scenario.adjacency, source, target):
            raise StoryError(story, step, "action.edge",
                             f"there is no edge {source} → {target} to delete at this step")
        return Action("delete_edge", edge=(source, target))
    if kind == "drag":
        name = spec.get("field")
        if name not in _SCENARIO_FIELDS:
            raise StoryError(story, step, "action.field",
                             f"must be a field of Scenario, found {name!r:.60}")
        if not _number(getattr(scenario, name)):
            raise StoryError(story, step, "action.field",
                             f"{name!r} is not a number a slider can move")
        window = spec.get("target")
        if not (isinstance(window, list) and len(window) == 2 and all(map(_number, window))
                and window[0] < window[1]):
            raise StoryError(story, step, "action.target",
                             f"must be [lo, hi] with lo < hi, found {window!r:.60}")
        for value in window:
            try:
                scenario.replace(**{name: value})
            except engine.ScenarioError as exc:
                raise StoryError(story, step, "action.target", str(exc)) from exc
        return Action("drag", field=name, target=(float(window[0]), float(window[1])))
    button = spec.get("button")
    if button not in BUTTONS:
        raise StoryError(story, step, "action.button",
                         f"must be one of {', '.join(map(repr, BUTTONS))}, found {button!r:.60}")
    return Action("press", button=button)


def _step(spec: Any, scenario: engine.Scenario, story: str, number: int) -> Step:
    if not isinstance(spec, dict):
        raise StoryError(story, number, None, f"must be an object, found {spec!r:.60}")
    unknown = sorted(set(spec) - set(STEP_KEYS))
    if unknown:
        raise StoryError(story, number, unknown[0],
                         f"is not a field of a step (a step has {', '.join(STEP_KEYS)})")
    title = _text(spec.get("title"), story, number, "title")
    text = _text(spec.get("text"), story, number, "text")
    focus = spec.get("focus")
    if focus not in FOCI:
        raise StoryError(story, number, "focus",
                         f"must be one of {', '.join(map(repr, FOCI))}, found {focus!r:.60}")
    changes = spec.get("set", {})
    if not isinstance(changes, dict):
        raise StoryError(story, number, "set", f"must be an object of Scenario fields, found "
                                               f"{changes!r:.60}")
    for name in changes:
        if name not in _SCENARIO_FIELDS:
            raise StoryError(story, number, f"set.{name}", "is not a field of Scenario")
    try:
        scenario = scenario.replace(**changes) if changes else scenario
    except engine.ScenarioError as exc:
        if exc.field in changes:
            raise StoryError(story, number, f"set.{exc.field}", str(exc)) from exc
        raise StoryError(story, number, "set", f"these changes leave the scenario invalid: "
                                               f"{exc}") from exc
    action = None if spec.get("action") is None else _action(spec["action"], scenario, story,
                                                             number)
    return Step(title, text, focus, MappingProxyType(dict(changes)), action)


def _story(key: str, spec: Any, preset: AppPreset) -> Story:
    if not isinstance(spec, dict):
        raise StoryError(key, None, None, f"must be an object, found {spec!r:.60}")
    unknown = sorted(set(spec) - {"title", "steps"})
    if unknown:
        raise StoryError(key, None, unknown[0], "is not a field of a story (title, steps)")
    title = _text(spec.get("title"), key, None, "title")
    raw = spec.get("steps")
    if not isinstance(raw, list) or not MIN_STEPS <= len(raw) <= MAX_STEPS:
        count = len(raw) if isinstance(raw, list) else raw
        raise StoryError(key, None, "steps", f"must be a list of {MIN_STEPS}–{MAX_STEPS} steps, "
                                             f"found {count!r:.60}")
    scenario = preset.build()
    steps = []
    for number, item in enumerate(raw, start=1):
        step = _step(item, scenario, key, number)
        try:
            scenario = step.apply(scenario, perform_drags=True)
        except (engine.EngineError, ValueError) as exc:  # e.g. a graph edit the engine refuses
            raise StoryError(key, number, "action", str(exc)) from exc
        steps.append(step)
    story = Story(key, title, tuple(steps), preset.build)
    for index in range(len(steps)):  # the path of a user who skips the drags, too
        try:
            story.scenario_at(index)
        except (engine.EngineError, ValueError) as exc:
            raise StoryError(key, index + 1, getattr(exc, "field", None),
                             f"without its drags the story reaches an invalid scenario: "
                             f"{exc}") from exc
    return story


def load_stories(path: Path | str = STORIES_PATH,
                 presets: Mapping[str, AppPreset] | None = None) -> dict[str, Story]:
    """Every story of ``path``, by preset key, each validated against its preset.

    Raises
    ------
    StoryError
        A story names no preset, or a story or step does not validate (the message names the
        story, the step and the field).
    OSError, json.JSONDecodeError
        The file cannot be read or is not JSON.
    """
    data = json.loads(Path(path).read_text())
    if not isinstance(data, dict) or not isinstance(data.get("stories"), dict):
        raise StoryError(str(path), None, "stories", "the file must hold {\"stories\": {...}}")
    presets = load_presets() if presets is None else presets
    stories = {}
    for key, spec in data["stories"].items():
        if key not in presets:
            raise StoryError(key, None, None, f"names no preset (presets: "
                                              f"{', '.join(sorted(presets))})")
        stories[key] = _story(key, spec, presets[key])
    return stories
