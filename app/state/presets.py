"""The one-click presets: the engine's (paper §5 and teaching cases) plus ``assets/presets/*.json``.

A JSON preset names a base engine preset and the fields to change, or gives a whole scenario::

    {"key": "...", "label": "Teaching: ...", "explanation": "one line",
     "claim": "one sentence the engine's numbers bear out",
     "base": "paper_directed", "changes": {"dt": 0.01},    # or "scenario": {...to_dict()...}
     "compare_gammas": "0, 0.5, 1",                        # optional
     "variant": {"scheme": "implicit"},                    # optional: the contrasting run
     "variant_label": "implicit scheme"}                   # optional

Files that do not validate are skipped (with a log message), never half-loaded.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

import engine
from app.server.resources import ASSETS

log = logging.getLogger(__name__)

__all__ = ["PRESET_DIR", "AppPreset", "load_presets"]

PRESET_DIR = ASSETS / "presets"


def _frozen(changes: Mapping[str, Any]) -> Mapping[str, Any]:
    """A read-only copy of scenario changes (arrays copied and made read-only)."""
    out = {}
    for name, value in changes.items():
        if isinstance(value, np.ndarray):
            value = value.copy()
            value.setflags(write=False)
        out[name] = value
    return MappingProxyType(out)


@dataclass(frozen=True, eq=False)
class AppPreset:
    """A named scenario with a one-line explanation and the claim it teaches.

    ``compare_gammas`` is a γ list for the comparison pane ("0, 0.5, 1") or None. ``variant``
    holds the Scenario fields of the contrasting run the claim speaks of (the graph without an
    edge, μ = 1 beside μ = 3, the implicit scheme …), named by ``variant_label``;
    :meth:`build_variant` builds it.
    """

    key: str
    label: str
    explanation: str
    build: Callable[[], engine.Scenario]
    compare_gammas: str | None = None
    claim: str = ""
    variant: Mapping[str, Any] | None = None
    variant_label: str = ""

    def __post_init__(self) -> None:
        if self.variant is not None:
            object.__setattr__(self, "variant", _frozen(self.variant))

    def build_variant(self) -> engine.Scenario | None:
        """The preset's scenario with :attr:`variant` applied (None without a variant)."""
        if self.variant is None:
            return None
        return self.build().replace(**self.variant)


def _engine_presets() -> list[AppPreset]:
    return [AppPreset(key, p.label, p.explanation, p.build, p.compare_gammas, p.claim,
                      p.variant, p.variant_label)
            for key, p in engine.presets.PRESETS.items()]


def _text(spec: dict, name: str, default: str | None = None) -> str:
    value = spec.get(name, default)
    if not isinstance(value, str):
        raise TypeError(f"`{name}` must be a string, found {value!r:.60}")
    return value


def _json_preset(path: Path) -> AppPreset:
    spec = json.loads(path.read_text())
    if not isinstance(spec, dict):
        raise TypeError(f"must be a JSON object, found {type(spec).__name__}")
    key, label, text = _text(spec, "key"), _text(spec, "label"), _text(spec, "explanation")
    if "scenario" in spec:
        data = spec["scenario"]

        def build(data=data):
            return engine.Scenario.from_dict(data)
    else:
        base = engine.presets.PRESETS[spec["base"]].build
        changes = dict(spec.get("changes", {}))

        def build(base=base, changes=changes):
            return base().replace(**changes) if changes else base()
    variant = spec.get("variant")
    if variant is not None and not isinstance(variant, dict):
        raise TypeError(f"`variant` must be an object of scenario fields, found {variant!r:.60}")
    gammas = spec.get("compare_gammas")
    preset = AppPreset(key, label, text, build, None if gammas is None else str(gammas),
                       _text(spec, "claim", ""), variant, _text(spec, "variant_label", ""))
    # validate now: a broken file must not become a broken button
    preset.build()
    preset.build_variant()
    return preset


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
