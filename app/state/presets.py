"""The one-click presets: the engine's registry (:func:`engine.presets.load_presets`: paper §5
and teaching cases) plus the JSON presets in ``assets/presets/*.json`` (their format is
:meth:`engine.presets.Preset.from_spec`). Files that do not validate are skipped (with a log
message), never half-loaded.
"""

from __future__ import annotations

from pathlib import Path

import engine
from app.server.resources import ASSETS

__all__ = ["PRESET_DIR", "AppPreset", "load_presets"]

PRESET_DIR = ASSETS / "presets"

#: The app's presets are the engine's: one registry, one type.
AppPreset = engine.presets.Preset


def load_presets(directory: Path = PRESET_DIR) -> dict[str, AppPreset]:
    """Engine presets first, then the JSON ones (sorted by file name)."""
    return engine.presets.load_presets(directory)
