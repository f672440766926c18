"""`python -m engine` as a user runs it."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd

import engine


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "engine", *args], capture_output=True,
                          text=True, timeout=600, cwd=cwd)


def test_run_writes_exactly_the_named_files(tmp_path):
    # np.savez appends ".npz" to a bare name; the CLI must write (and report) the name given
    scenario = engine.Scenario(n_paths=4, T=0.05)
    (tmp_path / "s.json").write_text(scenario.to_json())
    out = run_cli("run", "s.json", "--out", "result", "--csv", "stats.txt", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "result", "s.json", "stats.txt", "stats.txt-metadata.json"]
    assert "wrote result\n" in out.stdout and "wrote stats.txt\n" in out.stdout
    assert "wrote stats.txt-metadata.json\n" in out.stdout
    back = engine.Result.from_npz(tmp_path / "result")
    np.testing.assert_array_equal(back.ms_disagreement, engine.simulate(scenario).ms_disagreement)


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
    # a header line and one row per record: pandas reads it as it stands
    assert (tmp_path / "r.csv").read_text().count("\n") == direct.t.size + 1
    table = pd.read_csv(tmp_path / "r.csv")
    np.testing.assert_allclose(table["ms_disagreement"], direct.ms_disagreement, rtol=1e-9)
    meta = json.loads((tmp_path / "r.csv-metadata.json").read_text())
    assert engine.Scenario.from_dict(meta["run"]["scenario"]) == scenario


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


# records every attempt to import app, panel or bokeh (and refuses it)
BLOCK_PLOTTING_AND_APP = (
    "import sys\n"
    "TRIED = []\n"
    "class Block:\n"
    "    def find_spec(self, name, path=None, target=None):\n"
    "        if name.split('.')[0] in ('app', 'panel', 'bokeh'):\n"
    "            TRIED.append(name)\n"
    "            raise ImportError('blocked ' + name)\n"
    "sys.meta_path.insert(0, Block())\n"
)


def test_reproduce_writes_data_then_app_report_draws_the_figures(tmp_path):
    # engine side: data only, with app, panel and bokeh unimportable
    code = BLOCK_PLOTTING_AND_APP + (
        "from engine.cli import main\n"
        f"rc = main(['reproduce', '--out', {str(tmp_path)!r}, '--paths', '8', '--T', '1'])\n"
        "print('tried to import:', TRIED)\n"
        "sys.exit(rc)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    assert "tried to import: []" in out.stdout
    assert not list(tmp_path.glob("*.html"))
    summary = json.loads((tmp_path / "summary.json").read_text())
    P = np.array(summary["P"])
    s = engine.presets.paper_directed()
    assert engine.sare_residual(s.A, s.B, s.C, P) < 1e-10
    assert summary["printed"]["sare_residual"] > 1e-3  # the printed P does not solve the SARE
    assert summary["directed"]["theorems_applicable"] == ["theorem_4_1"]
    assert set(summary["gamma_comparison"]) == {"0", "0.5", "1"}
    assert "t=1" in summary["directed"]["ms_relative_error"]
    # the stored results are the experiments themselves (same seeds, same numbers)
    from engine.reproduce import load_experiments, run_experiments
    stored = load_experiments(tmp_path)
    fresh = run_experiments(n_paths=8, T=1.0)
    np.testing.assert_array_equal(stored.directed.ms_relative_error,
                                  fresh.directed.ms_relative_error)
    np.testing.assert_array_equal(stored.undirected.mean_gain, fresh.undirected.mean_gain)
    assert list(stored.gamma_comparison) == list(fresh.gamma_comparison) == [0.0, 0.5, 1.0]
    for g, r in fresh.gamma_comparison.items():
        np.testing.assert_array_equal(stored.gamma_comparison[g].ms_disagreement,
                                      r.ms_disagreement)
    # app side: the figures from the data
    figs = subprocess.run([sys.executable, "-m", "app.report", str(tmp_path)],
                          capture_output=True, text=True, timeout=600)
    assert figs.returncode == 0, figs.stderr
    html = sorted(p.name for p in tmp_path.glob("*.html"))
    assert len(html) == 7 and "fig7_8_gamma_comparison.html" in html
    assert "Bokeh" in (tmp_path / "fig3_gains_directed.html").read_text()
    assert figs.stdout.count("wrote ") == 7


def test_app_report_without_data_is_one_error_line(tmp_path):
    out = subprocess.run([sys.executable, "-m", "app.report", str(tmp_path / "none")],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "experiments.json" in lines[0]
    assert "python -m engine reproduce" in lines[0]



def test_check_and_run_print_the_analytic_warning(tmp_path):
    # the paper's second state: E x² grows while paths decay (2a + c² = 2.25 > 0 > a − c²/2)
    for noise, warned in ((0.1, False), (1.0, True)):
        scenario = engine.presets.paper_directed(n_paths=40, T=0.5, noise_scale=noise)
        (tmp_path / "s.json").write_text(scenario.to_json())
        out = run_cli("check", str(tmp_path / "s.json"))
        assert out.returncode == 0, out.stderr
        assert ("warning: analytic:" in out.stdout) is warned
        assert ("2a + c² = 2.25 > 0" in out.stdout) is warned
    # noise × 1 (the quiet run is tested in-process in test_trust_outputs.py)
    out = run_cli("run", str(tmp_path / "s.json"), "--out", str(tmp_path / "r.npz"))
    assert out.returncode == 0, out.stderr
    assert "warning: analytic:" in out.stderr
    summary = out.stdout.splitlines()[0]
    assert "E|ϑ(T)|² = " in summary and "fitted decay rate" in summary
    assert "warning: analytic:" in summary
