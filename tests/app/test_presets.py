"""Presets: the engine's scenarios plus assets/presets/*.json, each valid and explained."""

import json

import numpy as np

import engine
from app.render import plots
from app.state.presets import PRESET_DIR, load_presets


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


def test_every_preset_carries_its_claim_and_its_variant_builds():
    presets = load_presets()
    for key in ("network_matters", "consensus_not_stability", "gamma_speeds_adaptation"):
        assert key in presets
    for p in presets.values():
        assert p.claim and "\n" not in p.claim, p.key
        if p.compare_gammas is not None:
            assert plots.parse_gamma_list(p.compare_gammas)[0] == 0.0
        variant = p.build_variant()
        if p.variant is None:
            assert variant is None and not p.variant_label
            continue
        assert isinstance(variant, engine.Scenario) and p.variant_label
        assert variant != p.build()
        for name, value in p.variant.items():
            assert np.array_equal(getattr(variant, name), value)
    engine_side = engine.presets.PRESETS
    for key, p in engine_side.items():
        assert presets[key].claim == p.claim and presets[key].compare_gammas == p.compare_gammas
    assert presets["gamma_speeds_adaptation"].compare_gammas == "0, 0.5, 1"
    assert presets["step_too_large"].build_variant().scheme == "implicit"
    assert presets["effect_of_mu"].build_variant().mu == 1.0


def test_a_preset_file_with_a_bad_variant_is_skipped(tmp_path):
    (tmp_path / "bad.json").write_text('{"key": "bad", "label": "x", "explanation": "y", '
                                       '"claim": "c.", "base": "paper_directed", '
                                       '"variant": {"mu": 0.5}}')
    (tmp_path / "odd.json").write_text('{"key": "odd", "label": "x", "explanation": "y", '
                                       '"base": "paper_directed", "variant": [1]}')
    (tmp_path / "ok.json").write_text('{"key": "ok", "label": "x", "explanation": "y", '
                                      '"claim": "c.", "base": "paper_directed", '
                                      '"variant": {"mu": 2.0}, "variant_label": "μ = 2"}')
    presets = load_presets(tmp_path)
    assert "bad" not in presets and "odd" not in presets
    assert presets["ok"].build_variant().mu == 2.0 and presets["ok"].claim == "c."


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
