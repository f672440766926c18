"""The one-line result above the fold: its numbers are the result's, its verdict follows the
fall of E|ϑ|², and it never describes a run that is not the complete run of the inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

import engine
from app.components.summary import AGREE, AGREE_NOT, summary_text, verdict
from app.state.state import ExplorerState


def test_the_verdict_thresholds():
    assert verdict(AGREE)[0] == "agree" and verdict(AGREE / 10)[0] == "agree"
    assert verdict(AGREE_NOT)[0] == "disagree" and verdict(3.0)[0] == "disagree"
    assert verdict(math.sqrt(AGREE * AGREE_NOT))[0] == "slow"
    assert verdict(math.nan)[0] == "none"


def _numbers(text: str) -> list[float]:
    import re
    return [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?", text)]


@pytest.mark.parametrize("preset, kind", [("network_matters", "agree"),
                                          ("no_spanning_tree", "disagree")])
def test_the_line_quotes_the_result_and_judges_the_fall(preset, kind):
    sc = getattr(engine.presets, preset)(n_paths=20, seed=3)
    res = engine.simulate(sc)
    d = np.asarray(res.ms_disagreement)
    got, text = summary_text(res, engine.fit_rate(res), engine.check_theorems(sc))
    assert got == kind  # the teaching claims (tests/engine) say which side each preset is on
    numbers = _numbers(text)
    assert any(abs(x - d[0]) <= 1e-3 * d[0] for x in numbers)  # start, 3 significant digits
    assert any(abs(x - d[-1]) <= 1e-3 * d[-1] for x in numbers)
    assert f"{res.n_paths_used:,} paths" in text
    c = np.asarray(res.mean_gain)[-1]
    assert f"{c.min():.3g}–{c.max():.3g}" in text
    fall = d[0] / d[-1]
    if kind == "agree":
        assert fall >= 1 / AGREE and f"falls {fall:.3g}×" in text


def test_guaranteed_rate_only_where_a_theorem_gives_one():
    und = engine.presets.paper_undirected(n_paths=10, T=2.0, dt=1e-2)
    rep = engine.check_theorems(und)
    res = engine.simulate(und)
    text = summary_text(res, engine.fit_rate(res), rep)[1]
    assert ("guaranteed δ" in text) == bool(rep.rate_guaranteed)
    if rep.rate_guaranteed:
        assert f"guaranteed δ = {rep.delta:.3g}" in text


def test_the_line_shows_only_the_complete_run_of_the_current_inputs():
    from app.components.summary import ResultSummary

    s = ExplorerState(engine.presets.paper_directed(n_paths=8, T=1.0, dt=1e-2))
    view = ResultSummary(s)
    assert s.wait_idle(60)
    assert view.pane.visible and "E|ϑ|²" in view.pane.object
    s.set_matrix("A", "1 2; x 4")  # refused: the plotted run is no longer of the inputs
    assert not view.pane.visible
    s.set_matrix("A", "-0.5 0.1; 0 -20")
    assert s.wait_idle(60)
    assert view.pane.visible
    s.set(n_paths=40_000, T=5.0)  # large: a stopped run is partial, not a result to quote
    s.stop()
    assert s.wait_idle(120)
    assert not s.result.complete and not view.pane.visible
    s.close()
