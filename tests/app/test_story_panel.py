"""StoryPanel without a browser: a real ExplorerState (autorun=False, runs recorded, not run)
walked through every story of assets/stories.json. Each step loads the scenario the story
has reached there; an action the user must do is asked for, blocks Next until the scenario
shows it done and is then marked done; presses call rerun / reseed; Back, Leave; story text
with markup is shown as text."""

from __future__ import annotations

import json

import pytest

from app.components.story_panel import FOCUS_SELECTORS, StoryPanel, step_scenario
from app.state.presets import load_presets
from app.state.state import ExplorerState
from app.state.stories import FOCI, delete_edge, load_stories
from engine.graphs import to_dense

HOSTILE = "<img src=x onerror=alert(1)> *bold* [link](http://x)"


@pytest.fixture(scope="module")
def presets():
    return load_presets()


@pytest.fixture(scope="module")
def stories(presets):
    return load_stories(presets=presets)


class Recorder:
    """Stands in for the state's runs: records what was asked."""

    def __init__(self, state: ExplorerState):
        self.calls: list[str] = []
        self.state = state
        state.run = lambda live=False: self.calls.append("run")
        reseed, rerun = state.reseed, state.rerun
        state.reseed = lambda: (self.calls.append("reseed"), reseed())
        state.rerun = lambda: (self.calls.append("rerun"), rerun())


@pytest.fixture
def state(presets):
    s = ExplorerState(presets["paper_directed"].build(), autorun=False)
    s.recorder = Recorder(s)
    yield s
    s.close()


def _do_as_user(state, action) -> None:
    """What a user does on the page for ``action`` (the editor, a slider)."""
    if action.kind == "delete_edge":
        state.set_graph(to_dense(delete_edge(state.scenario.adjacency, *action.edge)))
    else:
        lo, hi = action.target
        state.set(**{action.field: lo + 0.25 * (hi - lo)})


@pytest.mark.parametrize("key", sorted(load_stories()))
def test_walking_every_story_loads_each_steps_scenario(key, state, presets, stories):
    story = stories[key]
    panel = StoryPanel(state, presets, stories)
    panel.start(key)
    dragged = False
    for k, step in enumerate(story.steps):
        assert panel.active and panel.step_index == k
        assert f"step {k + 1} of {len(story)}" in panel.step_html.object
        assert panel.focus == step.focus
        assert panel.focuser.target == FOCUS_SELECTORS[step.focus]
        assert state.preset_key == key
        expected = step_scenario(story, k, state.scenario)
        assert state.scenario == expected
        action = step.action
        user_action = action is not None and action.kind in ("delete_edge", "drag")
        if not user_action and not dragged:
            assert state.scenario == story.scenario_at(k)  # what the story says, exactly
        if user_action:
            assert not action.satisfied_by(state.scenario)
            assert not panel.done and panel.next_button.disabled
            assert "not yet" in panel.task_html.object
            if action.kind == "delete_edge":
                assert panel.highlight_edge == action.edge
            panel.next()
            assert panel.step_index == k  # Next waits for the action
            _do_as_user(state, action)
            assert panel.done and "done ✓" in panel.task_html.object
            assert panel.highlight_edge is None
            dragged = dragged or action.kind == "drag"
        elif action is not None:  # a press
            before = list(state.recorder.calls)
            seed = state.scenario.seed
            panel.do_it()
            assert state.recorder.calls[len(before)] == action.button
            if action.button == "reseed":
                assert state.scenario.seed == seed + 1
            assert "done ✓" in panel.task_html.object
        assert panel.back_button.disabled == (k == 0)
        last = k == len(story) - 1
        assert panel.next_button.disabled == last
        panel.next()
        assert panel.step_index == k if last else k + 1
    panel.leave()
    assert not panel.active and panel.focus == "" and panel.focuser.target == ""


def test_delete_edge_step_is_done_after_set_graph_without_that_edge(state, presets, stories):
    panel = StoryPanel(state, presets, stories)
    panel.start("network_matters")
    panel.goto(2)
    step = panel.step
    assert step.action.kind == "delete_edge" and step.action.edge == (0, 3)
    assert not panel.done and panel.act_button.visible and not panel.act_button.disabled
    W = to_dense(state.scenario.adjacency).copy()
    assert W[3, 0] > 0
    W[3, 0] = 0.0
    state.set_graph(W)
    assert panel.done and not panel.next_button.disabled
    # greyed, not hidden: the buttons below it stay where the pointer is
    assert panel.act_button.visible and panel.act_button.disabled
    assert panel.act_button.label == "Done ✓"
    # undone again (the edge back): not done any more
    W[3, 0] = 1.0
    state.set_graph(W)
    assert not panel.done and panel.next_button.disabled
    assert not panel.act_button.disabled and panel.act_button.label == "Do it for me"
    assert panel.highlight_edge == (0, 3)


def test_do_it_for_me_does_the_action(state, presets, stories):
    panel = StoryPanel(state, presets, stories)
    panel.start("gamma_speeds_adaptation")
    panel.goto(2)
    assert panel.step.action.kind == "drag"
    assert "between 0.8 and 1.2" in panel.task_html.object
    panel.do_it()
    assert state.scenario.gamma == pytest.approx(1.0) and panel.done
    panel.next()
    assert panel.step_index == 3 and state.scenario.gamma == pytest.approx(1.0)


def test_a_dragged_value_is_kept_by_the_next_steps(state, presets, stories):
    panel = StoryPanel(state, presets, stories)
    panel.start("gamma_speeds_adaptation")
    panel.goto(2)
    state.set(gamma=0.9)
    panel.next()
    assert state.scenario.gamma == 0.9
    panel.back()  # the drag step again: entered before its action
    assert state.scenario.gamma == 0.0 and not panel.done


def test_back_loads_the_earlier_step_and_leave_keeps_the_scenario(state, presets, stories):
    story = stories["effect_of_mu"]
    panel = StoryPanel(state, presets, stories)
    panel.start("effect_of_mu")
    panel.next()
    assert state.scenario.mu == 1.0
    panel.back()
    assert panel.step_index == 0 and state.scenario == story.scenario_at(0)
    panel.next()
    state.set(k1=2.0)  # the user explores within the story
    kept = state.scenario
    panel.leave()
    assert state.scenario == kept and not panel.step_box.visible
    assert panel.highlight_edge is None


def test_an_unchanged_scenario_is_not_loaded_again(state, presets, stories):
    panel = StoryPanel(state, presets, stories)
    panel.start("network_matters")
    state.recorder.calls.clear()
    revision = state.revision
    panel.next()  # step 2 has the same scenario as step 1
    assert state.recorder.calls == [] and state.revision == revision


def test_every_focus_has_a_selector():
    assert set(FOCUS_SELECTORS) == set(FOCI)
    assert all(sel.startswith(".") for sel in FOCUS_SELECTORS.values())


def test_markup_in_a_story_file_shows_as_text(state, presets, tmp_path):
    data = {"stories": {"effect_of_mu": {"title": HOSTILE, "steps": [
        {"title": HOSTILE, "text": HOSTILE, "focus": "effort"},
        {"title": "two", "text": "Set μ = 1 " + HOSTILE, "set": {"mu": 1.0}, "focus": "effort"},
        {"title": "three", "text": "x", "focus": "gains"}]}}}
    path = tmp_path / "stories.json"
    path.write_text(json.dumps(data))
    stories = load_stories(path, presets=presets)
    panel = StoryPanel(state, presets, stories)
    assert HOSTILE in panel.select.options  # a widget option: shown as text by the browser
    panel.start("effect_of_mu")
    shown = panel.step_html.object
    assert "<img" not in shown and "&lt;img src=x onerror=alert(1)&gt;" in shown
    assert "<a " not in shown
    panel.next()
    assert "<img" not in panel.step_html.object


def test_no_stories_disables_the_selector(state, presets):
    panel = StoryPanel(state, presets, stories={})
    assert panel.select.disabled and panel.start_button.disabled
    with pytest.raises(KeyError, match="no story"):
        panel.start("network_matters")
