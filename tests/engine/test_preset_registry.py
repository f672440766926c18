"""One preset registry: engine.presets.load_presets reads the JSON presets (the format of
Preset.from_spec) next to the engine's own, and each builds what its spec says."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

import engine
from engine.presets import PRESETS, Preset, load_presets

ASSET_PRESETS = Path(__file__).resolve().parents[2] / "assets" / "presets"


def test_the_engine_presets_come_first_and_unchanged():
    loaded = load_presets(ASSET_PRESETS)
    assert list(loaded)[:len(PRESETS)] == list(PRESETS)
    assert all(loaded[k] is p for k, p in PRESETS.items())
    assert load_presets() == PRESETS and load_presets() is not PRESETS


def test_each_asset_preset_builds_its_base_with_its_changes():
    files = sorted(ASSET_PRESETS.glob("*.json"))
    assert files
    loaded = load_presets(ASSET_PRESETS)
    for f in files:
        spec = json.loads(f.read_text())
        p = loaded[spec["key"]]
        assert isinstance(p, Preset) and p.key == p.name == spec["key"]
        assert (p.label, p.explanation, p.claim) == (spec["label"], spec["explanation"],
                                                     spec["claim"])
        base = PRESETS[spec["base"]].build()
        expected = base.replace(**spec.get("changes", {}))
        assert p.build() == expected
        if "variant" in spec:
            assert p.build_variant() == expected.replace(**spec["variant"])


def test_from_spec_builds_with_more_changes_on_top():
    p = Preset.from_spec({"key": "k", "label": "L", "explanation": "e", "claim": "c.",
                          "base": "paper_directed", "changes": {"dt": 0.01, "gamma": 0.5}})
    assert p.build().dt == 0.01 and p.build().gamma == 0.5
    sc = p.build(gamma=1.0, n_paths=7)  # a call's changes win over the file's
    assert (sc.dt, sc.gamma, sc.n_paths) == (0.01, 1.0, 7)
    whole = Preset.from_spec({"key": "w", "label": "L", "explanation": "e",
                              "scenario": engine.Scenario(mu=2.0).to_dict(),
                              "variant": {"mu": 3.0}, "variant_label": "μ = 3"})
    assert whole.build().mu == 2.0 and whole.build(mu=4.0).mu == 4.0
    assert whole.build_variant().mu == 3.0
    assert np.array_equal(whole.build().A, engine.Scenario().A)


@pytest.mark.parametrize(("spec", "error"), [
    ([1, 2], TypeError),
    ({"key": "k", "label": "L", "explanation": "e", "base": "nope"}, KeyError),
    ({"key": 3, "label": "L", "explanation": "e", "base": "paper_directed"}, TypeError),
    ({"key": "k", "label": "L", "explanation": "e", "base": "paper_directed",
      "changes": {"dt": -1}}, engine.ScenarioError),
    ({"key": "k", "label": "L", "explanation": "e", "base": "paper_directed",
      "variant": {"mu": 0.5}}, engine.ScenarioError),
    ({"key": "k", "label": "L", "explanation": "e", "base": "paper_directed",
      "variant": [1]}, TypeError),
])
def test_a_bad_spec_fails_when_read(spec, error):
    with pytest.raises(error):
        Preset.from_spec(spec)


def test_a_bad_file_is_skipped_with_a_log_line(tmp_path, caplog):
    (tmp_path / "a_bad.json").write_text('{"key": "bad", "label": "x", "explanation": "y", '
                                         '"base": "paper_directed", "changes": {"mu": 0}}')
    (tmp_path / "b_text.json").write_text("not json")
    (tmp_path / "c_ok.json").write_text('{"key": "ok", "label": "x", "explanation": "y", '
                                        '"scenario": {"gamma": 0.5}}')
    with caplog.at_level(logging.WARNING, logger="engine.presets"):
        loaded = load_presets(tmp_path)
    assert "bad" not in loaded and loaded["ok"].build().gamma == 0.5
    assert "a_bad.json" in caplog.text and "b_text.json" in caplog.text
