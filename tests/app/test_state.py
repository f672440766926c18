"""ExplorerState: inputs -> scenario -> theorems at once -> real background runs -> outputs."""

import json

import numpy as np
import pytest

import engine
from app.state.state import ExplorerState


@pytest.fixture
def state(small):
    s = ExplorerState(small(), compare_gammas="0, 1")
    assert s.wait_idle(120)
    yield s
    s.close()


def test_initial_run_and_comparison(state):
    assert state.result is not None and state.result.complete
    assert state.result.scenario == state.scenario
    assert not state.running and state.progress == 1.0
    assert sorted(state.comparison) == [0.0, 1.0]
    assert state.report.applicable == ("theorem_4_1",)
    assert state.status_text().startswith("Done: 8 paths")


def test_gamma_change_reruns_and_theorem_updates_before_the_run(state):
    state.runs.runner.invalidate()  # nothing from before may land
    state.set(gamma=0.5)
    # the theorem report is synchronous: it already reflects γ
    assert "theorem_4_1" not in state.report.applicable
    assert state.wait_idle(60)
    assert state.result.scenario.gamma == 0.5
    assert state.result.complete


def test_only_gamma_does_not_rerun_the_comparison(state):
    before = dict(state.comparison)
    gen = state.runs.compare_runner.generation
    state.set(gamma=0.25)
    assert state.wait_idle(60)
    assert state.runs.compare_runner.generation == gen
    assert state.comparison == before
    state.set(mu=2.0)
    assert state.wait_idle(60)
    assert state.runs.compare_runner.generation == gen + 1
    assert all(r.scenario.mu == 2.0 for r in state.comparison.values())


def test_invalid_matrix_is_reported_inline_and_nothing_runs(state):
    old = state.result
    assert not state.set_matrix("A", "-0.5 0.1; 0")
    assert "A" in state.errors
    assert "row 2 has 1 entry" in state.errors["A"]
    assert state.wait_idle(10)
    assert state.result is old and not state.running
    assert not state.result_is_current and state.status()[0] == "invalid"
    assert state.set_matrix("A", "-0.5 0.1; 0 -20")
    assert state.errors == {}
    assert state.wait_idle(60)
    assert state.result.complete


def test_b_shape_error_comes_from_the_engine(state):
    state.set_matrix("B", "0 1")
    assert state.errors.keys() == {"B"}
    assert "rows" in state.errors["B"]


def test_changing_the_size_of_A_resizes_B_and_C(state):
    state.set_matrix("A", "-1 0 0; 0 -2 0; 0 0 -3")
    assert state.errors == {}
    np.testing.assert_array_equal(state.scenario.B, [[0], [1], [1]])
    np.testing.assert_array_equal(state.scenario.C, [[0, 0, 0], [0, 6.5, 0], [0, 0, 0]])
    assert "3×3" in state.notice
    assert state.wait_idle(60)
    assert state.result.sample_x.shape[-1] == 3


def test_non_stabilizable_system_gives_a_plain_message(state):
    state.load_scenario(engine.presets.noise_too_strong(n_paths=4, T=0.5, dt=1e-2))
    assert not state.report.sare_ok and state.report.applicable == ()
    assert state.wait_idle(60)
    assert "not mean-square stabilizable" in state.run_error
    assert "Traceback" not in state.run_error
    assert state.status()[0] == "failed" and not state.result_is_current


def test_graph_without_spanning_tree(state):
    W = engine.presets.directed_without_spanning_tree()
    state.set_graph(W)
    assert not state.graph.has_spanning_tree
    assert state.report.applicable == ()
    W2 = W.copy()
    W2[3, 0] = 1.0  # the edge 0 -> 3 restores a spanning tree
    state.set_graph(W2)
    assert state.graph.has_spanning_tree
    assert state.report.applicable == ("theorem_4_1",)
    assert state.wait_idle(60)


def test_diverged_paths_are_reported(small, state):
    state.load_scenario(small(dt=0.2, T=2.0, scheme="euler"))
    assert state.wait_idle(60)
    res = state.result
    assert res.n_diverged > 0
    msg = state.divergence_message()
    assert f"{res.n_diverged}" in msg and "diverged" in msg and "t = " in msg


def test_upload_good_and_bad(small, state):
    before = state.scenario
    assert not state.load_json(b"{not json")
    assert "not a valid scenario" in state.upload_error
    assert state.scenario == before
    assert not state.load_json(json.dumps({"gamma": -1}))
    assert "gamma" in state.upload_error
    assert state.scenario == before
    target = small(gamma=0.3, n_paths=5)
    assert state.load_json(target.to_json().encode())
    assert state.scenario == target and state.upload_error == ""
    assert state.wait_idle(60)
    assert state.result.scenario == target


def test_setting_a_field_to_its_value_does_nothing(state):
    gen, rev = state.runs.runner.generation, state.revision
    assert state.set(gamma=state.scenario.gamma)
    assert state.runs.runner.generation == gen and state.revision == rev


def test_a_refused_field_keeps_the_scenario_and_blocks_runs_until_fixed(state):
    before = state.scenario
    assert not state.set(dt=0.0)
    assert state.scenario == before and "dt" in state.errors
    gen = state.runs.runner.generation
    state.set(gamma=0.5)  # another field still applies, but nothing runs
    assert state.scenario.gamma == 0.5 and state.runs.runner.generation == gen
    assert state.status()[0] == "invalid"
    assert state.set(dt=1e-2)
    assert state.errors == {} and state.runs.runner.generation > gen
    assert state.wait_idle(60) and state.result.scenario == state.scenario


def test_stop_keeps_partial_results(small):
    s = ExplorerState(small(n_paths=4000, T=2.0), compare_gammas="0", autorun=True)
    s.stop()
    assert s.wait_idle(120)
    assert s.result is not None
    assert s.result.cancelled or s.result.complete
    assert s.status_text().startswith(("Stopped", "Done"))
    s.close()


def test_per_agent_c0_is_kept_until_changed(small):
    sc = small(c0=np.linspace(1, 2, 6))
    s = ExplorerState(sc, autorun=False)
    assert np.allclose(s.scenario.c0, np.linspace(1, 2, 6))
    s.set(c0=3.0)
    assert np.allclose(s.scenario.c0, 3.0)
    s.close()


def test_x0_is_dropped_when_n_agents_changes():
    sc = engine.presets.paper_gamma_comparison(n_paths=4, T=0.5, dt=1e-2)
    s = ExplorerState(sc, autorun=False)
    assert s.scenario.x0 is not None
    s.set_graph(engine.graphs.ring_graph(5))
    assert s.scenario.x0 is None and s.scenario.n_agents == 5
    s.close()
