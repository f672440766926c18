"""Cancellation inside the kernel, the work budget, priorities and the per-path read-outs."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import scipy.sparse as sp

import engine
from engine._simulate import block_lanes, check_budget, work

SMALL = engine.Scenario(n_paths=40, T=0.5, dt=1e-3, n_sample_paths=3)


def test_a_token_set_before_the_run_does_no_work():
    token = engine.CancelToken()
    token.set()
    result = engine.simulate(SMALL, cancel=token)
    assert result.cancelled and not result.complete
    assert result.n_paths_done == 0
    assert np.isnan(result.final_disagreement).all()
    assert np.isnan(result.sample_x).all()


@pytest.mark.parametrize("cancel_type", ["token", "event"])
def test_cancel_stops_a_single_block_long_before_its_end(cancel_type):
    # one block of 16 paths over 1e7 steps: about ten minutes of work if nothing stopped it
    huge = engine.Scenario(n_paths=16, T=1e4, dt=1e-3, scheme="euler")
    cancel = engine.CancelToken() if cancel_type == "token" else threading.Event()
    out = {}
    runner = threading.Thread(target=lambda: out.setdefault(
        "result", engine.simulate(huge, cancel=cancel)))
    runner.start()
    threading.Timer(0.3, cancel.set).start()
    runner.join(timeout=60)
    assert not runner.is_alive(), "the kernel did not notice the cancel flag"
    result = out["result"]
    assert result.cancelled and result.n_paths_done == 0


def test_a_cancelled_run_keeps_whole_blocks_and_consistent_statistics():
    scenario = engine.Scenario(n_paths=2000, T=2.0, dt=1e-3, scheme="euler")
    token = engine.CancelToken()
    seen = []
    for partial in engine.simulate_iter(scenario, cancel=token):
        seen.append(partial)
        if len(seen) == 2:
            token.set()
    last = seen[-1]
    assert last.cancelled
    done = last.n_paths_done
    assert 0 < done < scenario.n_paths
    assert done % block_lanes(scenario) == 0
    finals = last.final_disagreement
    assert np.isfinite(finals[:done]).all() and np.isnan(finals[done:]).all()
    # E|ϑ(T)|² of the result is the mean of the per-path values that stand behind it
    np.testing.assert_allclose(last.ms_disagreement[-1], finals[:done].mean(), rtol=1e-12)


def test_per_path_readouts_match_the_sample_paths():
    result = engine.simulate(SMALL)
    for p in range(result.sample_x.shape[0]):
        x = result.sample_x[p, -1]                       # (N, n) at T
        theta = x - x.mean(axis=0)
        np.testing.assert_allclose(result.final_disagreement[p], np.sum(theta ** 2),
                                   rtol=1e-12)
        np.testing.assert_allclose(result.max_input_norm[p],
                                   result.sample_input_norm[p].max(), rtol=1e-12)
    np.testing.assert_allclose(result.ms_disagreement[-1], result.final_disagreement.mean(),
                               rtol=1e-12)


def test_background_priority_gives_the_same_numbers():
    normal = engine.simulate(SMALL)
    background = engine.simulate(SMALL, priority="background")
    np.testing.assert_array_equal(normal.ms_relative_error, background.ms_relative_error)
    np.testing.assert_array_equal(normal.final_disagreement, background.final_disagreement)
    with pytest.raises(ValueError, match="priority"):
        engine.simulate(SMALL, priority="urgent")


def test_the_budget_refuses_and_its_hints_fit():
    big = engine.Scenario(n_paths=100_000, T=100.0, dt=1e-4)
    assert work(big) == 6 * 100_000 * 1_000_000
    budget = 5e9
    with pytest.raises(engine.BudgetError) as info:
        engine.simulate(big, max_work=budget)
    err = info.value
    assert err.work == work(big) and err.budget == budget
    text = str(err)
    assert "agent-path-steps" in text and "paths" in text
    paths = int(text.split("at most ")[1].split(" paths")[0].replace(",", ""))
    check_budget(big.replace(n_paths=paths), budget)            # the hint fits
    with pytest.raises(engine.BudgetError):
        check_budget(big.replace(n_paths=paths + 1000), budget)
    check_budget(big, None)                                    # no budget: anything goes


def test_equal_scenarios_hash_equal_and_differ_when_a_field_does():
    a, b = engine.Scenario(), engine.Scenario()
    assert a == b and hash(a) == hash(b)
    assert a != a.replace(gamma=0.25)
    assert a.replace(gamma=0.25) == b.replace(gamma=0.25)
    assert len({a, b, a.replace(seed=3)}) == 2
    W = sp.csr_array(engine.paper.directed_six())
    s = engine.Scenario(adjacency=W)
    back = engine.Scenario.from_json(s.to_json())
    assert s == back and hash(s) == hash(back)


@pytest.mark.parametrize("text, words", [
    ("[" * 100_000, "nested too deeply"),
    ('{"n_paths": ' + "9" * 5000 + "}", "not valid JSON"),
    ('{"n_paths": 1e999}', "n_paths"),
    ("\udcff", "not valid JSON"),
])
def test_hostile_json_gives_a_scenario_error(text, words):
    with pytest.raises(engine.ScenarioError, match=words):
        engine.Scenario.from_json(text)
