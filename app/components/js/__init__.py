"""The page's JavaScript, one ``.js`` file per snippet (a JS linter can read them), each read
once at import by the component that sends it to the browser."""

from __future__ import annotations

from pathlib import Path

__all__ = ["read_js"]

_HERE = Path(__file__).resolve().parent


def read_js(name: str) -> str:
    """The text of ``app/components/js/<name>``."""
    return (_HERE / name).read_text(encoding="utf-8")
