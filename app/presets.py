"""The one-click presets: the engine's (paper §5 and teaching cases) plus ``assets/presets/*.json``.

A JSON preset names a base engine preset and the fields to change, or gives a whole scenario::

    {"key": "...", "label": "Teaching: ...", "explanation": "one line",
     "base": "paper_directed", "changes": {"dt": 0.01},    # or "scenario": {...to_dict()...}
     "compare_gammas": "0, 0.5, 1"}                          # optional

Files that do not validate are skipped (with a log message), never half-loaded.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import engine

log = logging.getLogger(__name__)

__all__ = ["PRESET_DIR", "AppPreset", "load_presets"]

PRESET_DIR = Path(__file__).resolve().parent.parent / "assets" / "presets"


@dataclass(frozen=True)
class AppPreset:
    """A named scenario with a one-line explanation (and, optionally, a γ list to compare)."""

    key: str
    label: str
    explanation: str
    build: Callable[[], engine.Scenario]
    compare_gammas: str | None = None


def _engine_presets() -> list[AppPreset]:
    out = []
    for key, p in engine.presets.PRESETS.items():
        gammas = None
        if key == "paper_gamma_comparison":
            gammas = ", ".join(f"{g:g}" for g in engine.paper.GAMMA_COMPARISON_VALUES)
        out.append(AppPreset(key, p.label, p.explanation, p.build, gammas))
    return out


def _json_preset(path: Path) -> AppPreset:
    spec = json.loads(path.read_text())
    key, label, text = spec["key"], spec["label"], spec["explanation"]
    if "scenario" in spec:
        data = spec["scenario"]

        def build(data=data):
            return engine.Scenario.from_dict(data)
    else:
        base = engine.presets.PRESETS[spec["base"]].build
        changes = dict(spec.get("changes", {}))

        def build(base=base, changes=changes):
            return base().replace(**changes) if changes else base()
    build()  # validate now: a broken file must not become a broken button
    return AppPreset(str(key), str(label), str(text), build, spec.get("compare_gammas"))


def load_presets(directory: Path = PRESET_DIR) -> dict[str, AppPreset]:
    """Engine presets first, then the JSON ones (sorted by file name)."""
    presets = {p.key: p for p in _engine_presets()}
    for path in sorted(directory.glob("*.json")) if directory.is_dir() else []:
        try:
            p = _json_preset(path)
        except (OSError, KeyError, TypeError, ValueError) as exc:
            log.warning("preset %s skipped: %s", path.name, exc)
            continue
        presets[p.key] = p
    return presets
