"""Where the app's stylesheets, JSON presets and stories are read from: one path, ``ASSETS``.

A checkout (editable install or ``PYTHONPATH=.``) keeps them in the top-level ``assets/``
folder; a wheel carries that folder as the package ``app._assets`` (pyproject.toml maps it).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["ASSETS"]


def _assets_dir() -> Path:
    package = Path(__file__).resolve().parents[1]  # app/, this module is app/server/resources.py
    for candidate in (package / "_assets", package.parent / "assets"):
        if candidate.is_dir():
            return candidate
    # Neither: the readers log the missing file and carry on without it.
    return package.parent / "assets"


ASSETS = _assets_dir()
