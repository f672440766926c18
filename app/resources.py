"""Where the app's stylesheets, JSON presets and stories are read from: one path, ``ASSETS``.

A checkout (editable install or ``PYTHONPATH=.``) keeps them in the top-level ``assets/``
folder; a wheel carries that folder as the package ``app._assets`` (pyproject.toml maps it).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["ASSETS"]


def _assets_dir() -> Path:
    here = Path(__file__).resolve().parent
    for candidate in (here / "_assets", here.parent / "assets"):
        if candidate.is_dir():
            return candidate
    # Neither: the readers log the missing file and carry on without it.
    return here.parent / "assets"


ASSETS = _assets_dir()
