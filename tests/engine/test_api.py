"""The public surface: import hygiene, presets, Result export round trips."""

from __future__ import annotations

import ast
import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import engine

ENGINE_DIR = Path(engine.__file__).parent


def test_engine_source_never_imports_plotting_libraries_or_the_app():
    for path in ENGINE_DIR.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            for name in names:
                # app imports engine: an engine -> app import would be a cycle
                assert name.split(".")[0] not in {"panel", "bokeh", "holoviews", "app"}, (
                    path, name)


def test_engine_imports_and_runs_with_panel_bokeh_and_app_blocked():
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('panel', 'bokeh', 'app'):\n"
        "            raise ImportError('blocked ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "import engine\n"
        "r = engine.simulate(engine.Scenario(n_paths=2, T=0.01))\n"
        "assert r.complete\n"
        "assert not any(m.split('.')[0] in ('panel', 'bokeh', 'app') for m in sys.modules)\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")


@pytest.mark.parametrize("name", sorted(engine.presets.PRESETS))
def test_every_preset_builds_a_valid_scenario_with_an_explanation(name):
    preset = engine.presets.PRESETS[name]
    scenario = preset.build()
    assert isinstance(scenario, engine.Scenario)
    assert preset.explanation and preset.label
    # JSON round trip of every preset
    assert engine.Scenario.from_json(scenario.to_json()) == scenario


def test_paper_presets_match_section_5():
    d = engine.presets.paper_directed()
    assert (d.protocol, d.mu, d.k1, d.k2, d.gamma, d.n_paths) == ("unified", 1.0, 1.0, 1.0, 0.0,
                                                                   100)
    assert np.all(d.c0 == 1.0) and d.x0 is None and d.x0_range == (-2.0, 2.0)
    x0 = d.initial_state()
    assert x0.shape == (6, 2) and np.all(np.abs(x0) <= 2.0)
    graph = engine.analyze_graph(d.adjacency)
    assert graph.directed and graph.has_spanning_tree
    assert len(graph.leader_set) >= 2 and len(graph.follower_set) >= 2
    u = engine.presets.paper_undirected()
    assert u.protocol == "undirected" and u.gamma == 1.0
    ug = engine.analyze_graph(u.adjacency)
    assert not ug.directed and ug.connected
    comparison = engine.presets.gamma_comparison(engine.presets.paper_gamma_comparison())
    assert [s.gamma for s in comparison] == [0.0, 0.5, 1.0]
    expected_x0 = np.array([-10, -20, -1.5, -15, -0.5, -5, 0.1, 1, 10, 10, 2, 2]).reshape(6, 2)
    for s in comparison:
        np.testing.assert_array_equal(s.initial_state(), expected_x0)


def test_teaching_presets_show_what_they_claim():
    tree = engine.analyze_graph(engine.presets.no_spanning_tree().adjacency)
    assert not tree.has_spanning_tree
    report = engine.check_theorems(engine.presets.noise_too_strong())
    assert not report.sare_ok and "mean-square" in report.sare_message
    with pytest.raises(engine.SareError):
        engine.simulate(engine.presets.noise_too_strong(n_paths=2, T=0.01))


@pytest.fixture(scope="module")
def small_result():
    scenario = engine.presets.paper_directed(n_paths=12, T=0.5, record_every=10)
    return engine.simulate(scenario)


def test_npz_round_trip_preserves_every_array(tmp_path, small_result):
    path = small_result.to_npz(tmp_path / "r.npz")
    back = engine.Result.from_npz(path)
    for name in engine.Result._ARRAYS + engine.Result._OPTIONAL_ARRAYS:
        assert getattr(small_result, name) is not None, name
        np.testing.assert_array_equal(getattr(back, name), getattr(small_result, name))
    assert back.tail_k == small_result.tail_k
    assert back.scenario == small_result.scenario
    np.testing.assert_array_equal(back.gains.P, small_result.gains.P)
    assert back.n_paths_used == small_result.n_paths_used == 12


def test_csv_has_one_row_per_record_and_the_documented_columns(tmp_path, small_result):
    text = small_result.to_csv(tmp_path / "r.csv")
    rows = list(csv.reader(text.splitlines()))
    header, body = rows[0], rows[1:]
    assert len(body) == small_result.t.size
    assert header[:2] == ["t", "ms_disagreement"]
    col = header.index("ms_rel_err_agent2_x1")  # agents and components from 0, as the API
    values = np.array([float(r[col]) for r in body])
    np.testing.assert_allclose(values, small_result.ms_relative_error[:, 2, 1], rtol=1e-9)
    assert (tmp_path / "r.csv").read_text() == text
