"""Presets: the engine's scenarios plus assets/presets/*.json, each valid and explained."""

import json

import engine
from app.presets import PRESET_DIR, load_presets


def test_every_preset_builds_a_valid_scenario_with_a_one_line_explanation():
    presets = load_presets()
    for key in ("paper_directed", "paper_undirected", "paper_gamma_comparison",
                "noise_too_strong", "no_spanning_tree", "effect_of_mu", "step_too_large"):
        assert key in presets
    for p in presets.values():
        assert isinstance(p.build(), engine.Scenario)
        assert p.label and p.explanation and "\n" not in p.explanation
    assert presets["paper_gamma_comparison"].compare_gammas == "0, 0.5, 1"
    assert presets["step_too_large"].build().scheme == "euler"


def test_json_presets_in_assets_are_well_formed():
    files = sorted(PRESET_DIR.glob("*.json"))
    assert files
    for f in files:
        spec = json.loads(f.read_text())
        assert {"key", "label", "explanation"} <= set(spec)


def test_a_broken_preset_file_is_skipped(tmp_path):
    (tmp_path / "bad.json").write_text('{"key": "bad", "label": "x", "explanation": "y", '
                                       '"base": "paper_directed", "changes": {"dt": -1}}')
    (tmp_path / "good.json").write_text('{"key": "good", "label": "x", "explanation": "y", '
                                        '"scenario": {"gamma": 0.5}}')
    presets = load_presets(tmp_path)
    assert "bad" not in presets and "good" in presets
    assert presets["good"].build().gamma == 0.5


def test_the_step_too_large_preset_really_loses_paths():
    sc = load_presets()["step_too_large"].build().replace(n_paths=32)
    res = engine.simulate(sc)
    assert 0 < res.n_diverged < 32  # some, not all: the page reports them
