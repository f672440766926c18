"""`python -m engine` as a user runs it."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

import engine


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "engine", *args], capture_output=True,
                          text=True, timeout=600, cwd=cwd)


def test_run_writes_npz_and_csv_that_match_the_api(tmp_path):
    scenario = engine.presets.paper_directed(n_paths=6, T=0.2, seed=3)
    (tmp_path / "s.json").write_text(scenario.to_json(indent=2))
    out = run_cli("run", str(tmp_path / "s.json"), "--out", str(tmp_path / "r.npz"),
                  "--csv", str(tmp_path / "r.csv"))
    assert out.returncode == 0, out.stderr
    assert "wrote" in out.stdout
    from_cli = engine.Result.from_npz(tmp_path / "r.npz")
    direct = engine.simulate(scenario)
    np.testing.assert_array_equal(from_cli.ms_relative_error, direct.ms_relative_error)
    assert (tmp_path / "r.csv").read_text().count("\n") == direct.t.size + 2


def test_run_with_a_bad_scenario_names_the_field_and_exits_2(tmp_path):
    data = engine.Scenario().to_dict()
    data["dt"] = -1.0
    (tmp_path / "bad.json").write_text(json.dumps(data))
    out = run_cli("run", str(tmp_path / "bad.json"), "--out", str(tmp_path / "r.npz"))
    assert out.returncode == 2
    assert "`dt`" in out.stderr and "Traceback" not in out.stderr


def test_check_prints_the_theorem_report(tmp_path):
    (tmp_path / "s.json").write_text(engine.presets.paper_undirected(gamma=0.45).to_json())
    out = run_cli("check", str(tmp_path / "s.json"))
    assert out.returncode == 0, out.stderr
    assert "Covered by Theorem 3.2" in out.stdout
    assert "✓ γ window" in out.stdout


def test_reproduce_writes_figures_and_a_summary(tmp_path):
    out = run_cli("reproduce", "--out", str(tmp_path), "--paths", "8", "--T", "1")
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    P = np.array(summary["P"])
    s = engine.presets.paper_directed()
    assert engine.sare_residual(s.A, s.B, s.C, P) < 1e-10
    assert summary["printed"]["sare_residual"] > 1e-3  # the printed P does not solve the SARE
    assert summary["directed"]["theorems_applicable"] == ["theorem_4_1"]
    assert set(summary["gamma_comparison"]) == {"0", "0.5", "1"}
    assert "t=1" in summary["directed"]["ms_relative_error"]
    html = sorted(p.name for p in tmp_path.glob("*.html"))
    assert len(html) == 7 and "fig7_8_gamma_comparison.html" in html
    assert "Bokeh" in (tmp_path / "fig3_gains_directed.html").read_text()
