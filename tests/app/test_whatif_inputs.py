"""The what-if inputs a lecturer needs (#20): x(0) and its range typed in the sidebar, checked
like every other field, and carried by the share link."""

from __future__ import annotations

import html
import re

import numpy as np

import engine
from app.components.controls import Controls
from app.server.sharing import decode_view, encode_view
from app.state.state import ExplorerState


def shown(alert) -> str:
    """The text an alert displays (its object is escaped Markdown)."""
    return html.unescape(re.sub(r"\\(.)", r"\1", alert.object))


def _controls(scenario=None):
    state = ExplorerState(scenario or engine.presets.paper_directed(n_paths=8, T=1.0),
                          autorun=False)
    return state, Controls(state)


def test_the_range_sets_the_drawn_initial_states():
    state, c = _controls()
    c.inputs["x0_range"].value = "0, 5"
    assert state.scenario.x0_range == (0.0, 5.0) and state.errors == {}
    x0 = state.scenario.initial_state()
    # the engine's own draw, checked against the bounds typed (a uniform draw on [0, 5])
    assert x0.shape == (6, 2) and x0.min() >= 0.0 and x0.max() <= 5.0 and x0.max() > 2.0


def test_a_bad_range_is_refused_by_its_field_and_nothing_runs():
    state, c = _controls()
    for text, words in (("3, 1", "low < high"), ("1", "two numbers"), ("a, b", "two numbers")):
        c.inputs["x0_range"].value = text
        assert "x0_range" in state.errors and not state.runnable
        alert = c.field_errors["x0_range"]
        assert alert.visible and shown(alert).startswith("x(0) range (") and words in shown(alert)
        assert c.inputs["x0_range"].value == text  # kept beside its message
        assert state.scenario.x0_range == (-2.0, 2.0)
    c.inputs["x0_range"].value = "-1 1"
    assert state.errors == {} and state.scenario.x0_range == (-1.0, 1.0)
    assert not c.field_errors["x0_range"].visible


def test_x0_typed_row_by_row_and_emptied_back_to_the_draw():
    state, c = _controls()
    c.inputs["x0"].value = "1 2; 3 4"  # 2 rows for 6 agents
    assert "(6, 2)" in state.errors["x0"] and c.field_errors["x0"].visible
    c.inputs["x0"].value = "; ".join(f"{k} {-k}" for k in range(6))
    expected = np.array([[k, -k] for k in range(6)], dtype=float)
    assert state.errors == {} and np.array_equal(state.scenario.x0, expected)
    assert np.array_equal(state.scenario.initial_state(), expected)
    c.inputs["x0"].value = ""
    assert state.scenario.x0 is None


def test_x0_and_its_range_travel_in_the_link():
    state, c = _controls()
    c.inputs["x0_range"].value = "0.5, 3"
    token = encode_view(state.scenario)
    other, _pos, _g = decode_view(token)
    assert other.x0_range == (0.5, 3.0)
    state2, c2 = _controls()
    state2.load_scenario(other)
    assert c2.inputs["x0_range"].value == "0.5, 3" and c2.inputs["x0"].value == ""
    c.inputs["x0"].value = "; ".join(f"{k / 4} 1" for k in range(6))
    back, _pos, _g = decode_view(encode_view(state.scenario))
    assert np.array_equal(back.x0, state.scenario.x0)
    state2.load_scenario(back)
    assert np.array_equal(state2.scenario.initial_state(), state.scenario.initial_state())
    assert c2.inputs["x0"].value.startswith("0 1; 0.25 1")
