"""What the page says to a lecturer (#20): the graph facts speak of disagreement only where A
allows it, the failing hypotheses are shown open when no theorem applies, a cached result says
so, and "Run again" is offered only where it can change something."""

from __future__ import annotations

import html
import re

import numpy as np
import pytest

import engine
from app.components.graph_panel import GraphPanel
from app.components.status_bar import StatusBar
from app.components.theorem_panel import TheoremPanel
from app.render import views
from app.state.runner import result_cache
from app.state.state import ExplorerState

OSCILLATOR = [[0.0, 1.0], [-1.0, 0.0]]  # eigenvalues ±i: not Hurwitz


def _without_0_to_3(scenario):
    W = np.array(scenario.adjacency, dtype=float)
    W[3, 0] = 0.0
    return scenario.replace(adjacency=W)


def _facts_text(panel) -> str:
    return re.sub(r"<[^>]+>", "", panel.graph_facts.object)


def test_a_hurwitz_A_on_a_split_graph_decays_to_zero_anyway():
    sc = _without_0_to_3(engine.presets.paper_directed(n_paths=8, T=1.0))
    assert np.linalg.eigvals(np.asarray(sc.A)).real.max() < 0  # the paper's A: −0.5, −20
    state = ExplorerState(sc, autorun=False)
    panel = GraphPanel(state)
    text = _facts_text(panel)
    assert "no directed spanning tree" in text
    assert "decay to 0 anyway" in text and "do not all agree" not in text
    state.set(A=OSCILLATOR)  # the same graph, agents that circle on their own
    text = _facts_text(panel)
    assert "do not all agree" in text and "decay to 0" not in text


def test_an_undirected_split_graph_names_the_consequence():
    two = np.kron(np.eye(2), engine.graphs.ring_graph(3))
    graph = engine.analyze_graph(two)
    assert "decay to 0 anyway" in views.graph_html(graph, A=[[-1.0]])
    assert "do not all agree" in views.graph_html(graph, A=OSCILLATOR)
    assert "agree" not in views.graph_html(engine.analyze_graph(engine.graphs.ring_graph(6)),
                                           A=OSCILLATOR)


def _open_keys(text: str) -> set[str]:
    return set(re.findall(r'data-key="([a-z_0-9]+)" open', text))


def test_with_no_theorem_applying_the_protocols_theorems_are_open():
    sc = engine.presets.no_spanning_tree(n_paths=8, T=1.0)
    report = engine.check_theorems(sc)
    assert report.applicable == () and report.sare_ok
    panel = TheoremPanel(ExplorerState(sc, autorun=False))
    assert "see the ✗ below" in panel.no_theorem_alert.object
    opened = _open_keys(panel.theorem_pane.object)
    # the unified protocol's own theorems (1 and 4.1), each with a failing hypothesis in view
    assert opened == {"theorem_1", "theorem_4_1"}
    failing = {t.key for t in report.theorems if any(not c.passed for c in t.conditions)}
    assert opened <= failing


def test_an_applying_theorem_alone_is_open():
    sc = engine.presets.paper_directed(n_paths=8, T=1.0)
    panel = TheoremPanel(ExplorerState(sc, autorun=False))
    assert _open_keys(panel.theorem_pane.object) == set(engine.check_theorems(sc).applicable)


@pytest.fixture
def fresh_scenario():
    # a seed no other test runs: the first session computes it, the second is served
    sc = engine.presets.paper_directed(n_paths=8, T=1.0, dt=1e-2, seed=987_654)
    result_cache.clear()
    yield sc
    result_cache.clear()


def test_a_cached_result_says_it_came_from_the_cache(fresh_scenario):
    first = ExplorerState(fresh_scenario)
    bar = StatusBar(first)
    assert first.wait_idle(120)
    bar._on_running()
    own = re.sub(r"<[^>]+>", "", bar.status.object)
    assert own.startswith("Done: 8 paths in ") and "cache" not in own
    second = ExplorerState(fresh_scenario)
    bar2 = StatusBar(second)
    try:
        assert second.wait_idle(120)
        assert second.result is result_cache.get(fresh_scenario)  # served, not run
        bar2._on_running()
        text = html.unescape(re.sub(r"<[^>]+>", "", bar2.status.object))
        assert text.startswith("Done: 8 paths, from the cache (run before in ")
        assert f"{second.result.elapsed:.2f} s" in text
    finally:
        first.close()
        second.close()


def test_run_again_is_offered_only_where_it_can_change_something(fresh_scenario):
    state = ExplorerState(fresh_scenario)
    bar = StatusBar(state)
    try:
        assert state.wait_idle(120)
        bar._on_running()
        assert bar.rerun_button.disabled  # the same inputs and seed: the same numbers
        assert "New realisation" in bar.rerun_button.description
        assert not bar.reseed_button.disabled
        state.set(k1=-1.0)  # refused input: nothing can run
        bar._on_running()
        assert bar.rerun_button.disabled and bar.reseed_button.disabled
    finally:
        state.close()
