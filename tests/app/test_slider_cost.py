"""What one slider move costs on the page's event loop (#19 item 5): it validates the scenario
once (the changed copy) and parses no text box that did not change, while the boxes still
follow every change of the scenario they show."""

from __future__ import annotations

import collections

import numpy as np
import param
import pytest

import engine
from app.components import controls as controls_module
from app.components.controls import Controls
from app.render.textmatrix import format_matrix, parse_matrix
from app.state.state import ExplorerState


@pytest.fixture
def counted(monkeypatch):
    """Counts of Scenario validations and of the matrix boxes' parses from now on."""
    counts = collections.Counter()
    validate = engine.Scenario.__post_init__

    def post_init(self, *args, **kwargs):
        counts["validations"] += 1
        return validate(self, *args, **kwargs)

    def parse(*args, **kwargs):
        counts["parses"] += 1
        return parse_matrix(*args, **kwargs)

    monkeypatch.setattr(engine.Scenario, "__post_init__", post_init)
    monkeypatch.setattr(controls_module, "parse_matrix", parse)
    return counts


def _page(scenario=None):
    state = ExplorerState(scenario or engine.presets.paper_directed(n_paths=8, T=0.5),
                          compare_enabled=False, autorun=False)
    return state, Controls(state)


@pytest.mark.parametrize("name, value", [("gamma", 0.3), ("noise_scale", 1.5), ("k1", 2.0)])
def test_a_slider_move_validates_once_and_parses_no_box(counted, name, value):
    state, c = _page()
    counted.clear()
    c.sliders[name].value = value  # the thumb moves: the live preview's path
    assert getattr(state.scenario, name) == pytest.approx(value)
    assert counted["validations"] == 1, counted
    assert counted["parses"] == 0, counted
    counted.clear()
    with param.edit_constant(c.sliders[name]):  # the thumb rests: run in full
        c.sliders[name].value_throttled = value
    assert counted["validations"] <= 1 and counted["parses"] == 0, counted
    state.close()


def test_the_matrix_boxes_still_follow_the_scenario(counted):
    state, c = _page()
    A = np.array([[0.0, 1.0], [-2.0, -0.5]])
    state.load_scenario(state.scenario.replace(A=A), title="other A")
    assert np.array_equal(parse_matrix(c.inputs["A"].value, "A"), A)
    c.sliders["gamma"].value = 0.4  # the box is not re-checked, and still shows A
    assert c.inputs["A"].value == format_matrix(A)
    # text typed with other spacing for the same matrix is left as the user typed it
    c.inputs["A"].value = "0 1 ;  -2   -0.5"
    c.sliders["gamma"].value = 0.6
    assert c.inputs["A"].value == "0 1 ;  -2   -0.5"
    assert np.array_equal(state.scenario.A, A)
    state.close()


def test_the_theorem_check_gives_the_sare_verdict_whatever_the_protocol():
    # protocol "none" needs no gains, but the SARE row of the report still says whether the
    # SARE is solvable: the strong-noise preset's has no solution
    bad = engine.presets.noise_too_strong(n_paths=4, T=0.2)
    for protocol in ("none", "unified"):
        report = engine.check_theorems(bad.replace(protocol=protocol))
        assert not report.sare_ok, protocol
    good = engine.presets.paper_directed()
    assert engine.check_theorems(good.replace(protocol="none")).sare_ok
