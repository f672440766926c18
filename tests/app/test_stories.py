"""Stories (assets/stories.json): every story loads and every step's scenario validates; a
step that changes the scenario shows the change on the view it points at, in the engine's
numbers (each preset at its own size and seed); bad files are refused naming the story, the
step and the field."""

from __future__ import annotations

import copy
import json
import re

import numpy as np
import pytest

import engine
from app.state import stories as st
from app.state.presets import load_presets
from app.state.stories import StoryError, load_stories


@pytest.fixture(scope="module")
def presets():
    return load_presets()


@pytest.fixture(scope="module")
def stories(presets):
    return load_stories(presets=presets)


_RUNS: dict = {}


def _simulate(scenario):
    """engine.simulate, None when the SARE has no solution (memoised on the scenario)."""
    if scenario not in _RUNS:
        try:
            _RUNS[scenario] = engine.simulate(scenario)
        except engine.SareError:
            _RUNS[scenario] = None
    return _RUNS[scenario]


def _gammas(story, presets):
    text = presets[story.key].compare_gammas or "0, 0.5, 1"
    return [float(g) for g in text.split(",")]


def _measure(focus, scenario, gammas):
    """The number(s) the view ``focus`` shows for ``scenario``."""
    if focus == "graph":
        g = engine.analyze_graph(scenario.adjacency)
        return (g.has_spanning_tree, g.connected, int(np.count_nonzero(g.laplacian)))
    if focus == "theorem":
        report = engine.check_theorems(scenario)
        return (report.sare_ok, report.applicable)
    if focus == "comparison":
        runs = [_simulate(s) for s in engine.presets.gamma_comparison(scenario, gammas)]
        return None if None in runs else np.array([r.ms_disagreement[-1] for r in runs])
    result = _simulate(scenario)
    if result is None:
        return None
    if focus in ("relative", "errors", "replay"):
        d = result.ms_disagreement
        return (result.n_diverged, d[-1] / d[0])
    if focus == "gains":
        return float((result.mean_gain[-1] - np.asarray(scenario.c0)).mean())
    if focus == "effort":
        return float(np.nanmax(result.sample_input_norm[0]))
    raise AssertionError(focus)


def _ratio(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.maximum(a / b, b / a)))


def _visibly_different(focus, before, after) -> bool:
    """A change a class can see on that view."""
    if before is None or after is None:
        return (before is None) != (after is None)
    if focus in ("graph", "theorem"):
        return before != after
    if focus in ("relative", "errors", "replay"):
        return (before[0] > 0) != (after[0] > 0) or _ratio(before[1], after[1]) >= 10
    if focus == "gains":
        return _ratio(before, after) >= 1.5
    return _ratio(before, after) >= 10  # effort, comparison


def _alike(focus, a, b) -> bool:
    """What a new random realisation must leave alone (within a factor 3)."""
    if a is None or b is None:
        return a is None and b is None
    if focus in ("graph", "theorem"):
        return a == b
    if focus in ("relative", "errors", "replay"):
        return (a[0] > 0) == (b[0] > 0) and _ratio(a[1], b[1]) < 3
    return _ratio(a, b) < 3


# --------------------------------------------------------------------------- the file
def test_every_teaching_preset_has_a_story_of_three_to_six_steps(stories, presets):
    teaching = {k for k in presets if not k.startswith("paper_")}
    assert teaching <= set(stories)
    assert "paper_gamma_comparison" in stories  # where γ does not help, beside where it does
    for story in stories.values():
        assert 3 <= len(story) <= 6 and story.title
        for step in story.steps:
            assert step.focus in st.FOCI and step.title and len(step.title) <= 40
            sentences = re.findall(r"[.!?](?:\s|$)", step.text.strip())
            assert 1 <= len(sentences) <= 2, (story.key, step.title, step.text)


def test_every_step_reaches_a_valid_scenario(stories, presets):
    for story in stories.values():
        base = presets[story.key].build()
        assert story.scenario_at(0) == story.steps[0].apply(base)
        for i in range(len(story)):
            for drags in (False, True):
                assert isinstance(story.scenario_at(i, perform_drags=drags), engine.Scenario)
        with pytest.raises(IndexError):
            story.scenario_at(len(story))


# --------------------------------------------------------------------------- the numbers
def test_each_change_shows_on_the_view_the_step_points_at(stories, presets):
    checked = 0
    for key, story in sorted(stories.items()):
        gammas = _gammas(story, presets)
        for i, step in enumerate(story.steps):
            if not step.changes_scenario:
                continue
            before = (presets[key].build() if i == 0
                      else story.scenario_at(i - 1, perform_drags=True))
            after = story.scenario_at(i, perform_drags=True)
            assert after != before, (key, i)
            a, b = _measure(step.focus, before, gammas), _measure(step.focus, after, gammas)
            assert _visibly_different(step.focus, a, b), (key, i + 1, step.title, a, b)
            if step.action is not None:
                assert step.action.satisfied_by(after) and not step.action.satisfied_by(before)
            checked += 1
    assert checked >= 8


def test_a_deleted_edge_breaks_the_spanning_tree_and_the_agreement(stories):
    story = stories["network_matters"]
    index = next(i for i, s in enumerate(story.steps)
                 if s.action is not None and s.action.kind == "delete_edge")
    assert story.steps[index].action.edge == (0, 3)
    before, after = story.scenario_at(index - 1), story.scenario_at(index)
    np.testing.assert_array_equal(after.adjacency,
                                  engine.presets.directed_six_without_edge(0, 3))
    assert engine.analyze_graph(before.adjacency).has_spanning_tree
    assert not engine.analyze_graph(after.adjacency).has_spanning_tree
    d0, d1 = _simulate(before).ms_disagreement, _simulate(after).ms_disagreement
    assert d1[-1] > 1000 * d0[-1]  # the disagreement at T grows
    assert "No theorem" in engine.check_theorems(after).summary()


def test_a_new_realisation_keeps_what_the_step_shows(stories, presets):
    """A 'reseed' step says the point survives new noise: the same numbers within a factor 3
    at another seed."""
    pressed = 0
    for key, story in sorted(stories.items()):
        for i, step in enumerate(story.steps):
            if step.action is None or step.action.button != "reseed":
                continue
            scenario = story.scenario_at(i, perform_drags=True)
            gammas = _gammas(story, presets)
            here = _measure(step.focus, scenario, gammas)
            there = _measure(step.focus, scenario.replace(seed=scenario.seed + 1), gammas)
            assert _alike(step.focus, here, there), (key, i + 1, here, there)
            pressed += 1
    assert pressed >= 3


def test_drag_and_press_actions(stories):
    gamma = stories["gamma_speeds_adaptation"]
    i = next(i for i, s in enumerate(gamma.steps) if s.action and s.action.kind == "drag")
    drag = gamma.steps[i].action
    assert drag.field == "gamma" and drag.target == (0.8, 1.2)
    assert gamma.scenario_at(i).gamma == 0.0  # the user has not dragged yet
    assert gamma.scenario_at(i, perform_drags=True).gamma == pytest.approx(1.0)
    assert not drag.satisfied_by(gamma.scenario_at(i))
    assert drag.satisfied_by(gamma.scenario_at(i).replace(gamma=0.9))
    press = st.Action("press", button="rerun")
    assert press.satisfied_by(gamma.scenario_at(0)) is None


def test_delete_edge_on_an_undirected_graph_removes_both_directions():
    W = engine.presets.undirected_six()
    out = st.delete_edge(W, 0, 1)
    assert out[0, 1] == out[1, 0] == 0 and W[0, 1] == 1  # a copy
    assert np.count_nonzero(W) - np.count_nonzero(out) == 2
    D = engine.presets.directed_six()
    out = st.delete_edge(D, 0, 1)
    assert out[1, 0] == 0 and np.count_nonzero(D) - np.count_nonzero(out) == 1
    import scipy.sparse as sp

    sparse = st.delete_edge(sp.csr_array(W), 0, 1)
    np.testing.assert_array_equal(sparse.toarray(), st.delete_edge(W, 0, 1))


# --------------------------------------------------------------------------- refusals
GOOD = {"stories": {"network_matters": {"title": "t", "steps": [
    {"title": "a", "text": "One.", "focus": "graph"},
    {"title": "b", "text": "Two.", "focus": "errors", "set": {"gamma": 0.5}},
    {"title": "c", "text": "Three.", "focus": "graph",
     "action": {"kind": "delete_edge", "edge": [0, 3]}},
]}}}


def _write(tmp_path, change):
    data = copy.deepcopy(GOOD)
    change(data)
    path = tmp_path / "stories.json"
    path.write_text(json.dumps(data))
    return path


def _steps_of(data):
    return data["stories"]["network_matters"]["steps"]


@pytest.mark.parametrize("change, step, field, words", [
    (lambda d: _steps_of(d)[0].update(focus="plot"), 1, "focus", "must be one of"),
    (lambda d: _steps_of(d)[1].update(set={"gama": 1}), 2, "set.gama", "not a field"),
    (lambda d: _steps_of(d)[1].update(set={"dt": -1.0}), 2, "set.dt", "must be > 0"),
    (lambda d: _steps_of(d)[1].update(set={"adjacency": [[0, 1], [1, 0]]}), 2,
     "set", "invalid: `c0`"),
    (lambda d: _steps_of(d)[2]["action"].update(kind="remove"), 3, "action.kind",
     "must be one of"),
    (lambda d: _steps_of(d)[2]["action"].update(edge=[3, 0]), 3, "action.edge",
     "no edge 3 → 0"),
    (lambda d: _steps_of(d)[2]["action"].update(edge=[0, 9]), 3, "action.edge", "0 … 5"),
    (lambda d: _steps_of(d)[2].update(action={"kind": "drag", "field": "gamma",
                                             "target": [1, 0]}), 3, "action.target", "lo < hi"),
    (lambda d: _steps_of(d)[2].update(action={"kind": "drag", "field": "gamma",
                                             "target": [0, 99]}), 3, "action.target", "gamma"),
    (lambda d: _steps_of(d)[2].update(action={"kind": "drag", "field": "protocol",
                                             "target": [0, 1]}), 3, "action.field", "number"),
    (lambda d: _steps_of(d)[2].update(action={"kind": "press", "button": "stop"}), 3,
     "action.button", "'rerun', 'reseed'"),
    (lambda d: _steps_of(d)[2].update(action={"kind": "press", "button": "rerun",
                                             "edge": [0, 3]}), 3, "action.edge", "not a field"),
    (lambda d: _steps_of(d)[0].update(note="x"), 1, "note", "not a field of a step"),
    (lambda d: _steps_of(d)[0].update(text=""), 1, "text", "non-empty"),
    (lambda d: _steps_of(d).pop(), None, "steps", "3–6 steps"),
])
def test_a_bad_story_is_refused_naming_story_step_and_field(tmp_path, presets, change, step,
                                                            field, words):
    with pytest.raises(StoryError) as info:
        load_stories(_write(tmp_path, change), presets=presets)
    err = info.value
    assert (err.story, err.step, err.field) == ("network_matters", step, field)
    assert "story 'network_matters'" in str(err) and words in str(err)
    if step is not None:
        assert f"step {step}" in str(err)


def test_a_story_must_name_a_preset(tmp_path, presets):
    def rename(d):
        d["stories"]["nope"] = d["stories"].pop("network_matters")

    with pytest.raises(StoryError, match="'nope': names no preset"):
        load_stories(_write(tmp_path, rename), presets=presets)


def test_the_good_example_loads(tmp_path, presets):
    story = load_stories(_write(tmp_path, lambda d: None), presets=presets)["network_matters"]
    assert [s.focus for s in story.steps] == ["graph", "errors", "graph"]
    assert story.scenario_at(1).gamma == 0.5 and story.scenario_at(2).gamma == 0.5
    assert story.scenario_at(2).adjacency[3, 0] == 0 and story.scenario_at(1).adjacency[3, 0] == 1
    with pytest.raises(TypeError):
        story.steps[1].set["gamma"] = 1.0  # read-only
