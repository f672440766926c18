"""Matrices as short text, the way a control researcher types them.

``"-0.5 0.1; 0 -20"`` is the 2×2 matrix [[-0.5, 0.1], [0, -20]]: rows are separated by ``;`` or
new lines, entries by spaces or commas; brackets are ignored. Pure functions, no state.
"""

from __future__ import annotations

import math
import re

import numpy as np

__all__ = ["MatrixTextError", "format_matrix", "parse_matrix", "resize_matrix"]

_ROW_SEP = re.compile(r"[;\n]+")
_ENTRY_SEP = re.compile(r"[,\s]+")


class MatrixTextError(ValueError):
    """The text does not describe a rectangular matrix of finite numbers."""


def parse_matrix(text: str, name: str = "matrix") -> np.ndarray:
    """Parse ``"a b; c d"`` into a 2-D float array.

    Raises :class:`MatrixTextError` with a message that names the matrix, the row and the
    entry at fault, e.g. ``"B: row 2 has 1 entry but row 1 has 2."``.
    """
    if text is None:
        raise MatrixTextError(f"{name}: enter a matrix, e.g. '-0.5 0.1; 0 -20'.")
    cleaned = text.replace("[", " ").replace("]", " ;").strip()
    rows_text = [r.strip(" ,") for r in _ROW_SEP.split(cleaned)]
    rows_text = [r for r in rows_text if r.strip()]
    if not rows_text:
        raise MatrixTextError(f"{name}: enter a matrix, e.g. '-0.5 0.1; 0 -20'.")
    rows: list[list[float]] = []
    for r, row_text in enumerate(rows_text, start=1):
        entries = [e for e in _ENTRY_SEP.split(row_text.strip()) if e]
        values = []
        for c, entry in enumerate(entries, start=1):
            try:
                value = float(entry)
            except ValueError:
                raise MatrixTextError(
                    f"{name}: '{entry}' (row {r}, entry {c}) is not a number."
                ) from None
            if not math.isfinite(value):
                raise MatrixTextError(f"{name}: entry {c} of row {r} must be finite, got {entry}.")
            values.append(value)
        rows.append(values)
    width = len(rows[0])
    for r, values in enumerate(rows[1:], start=2):
        if len(values) != width:
            raise MatrixTextError(
                f"{name}: row {r} has {_entries(len(values))} but row 1 has {width}; "
                "every row needs the same number of entries."
            )
    return np.array(rows, dtype=float)


def _entries(k: int) -> str:
    return f"{k} entry" if k == 1 else f"{k} entries"


def format_matrix(M) -> str:
    """The inverse of :func:`parse_matrix`: ``[[-0.5, 0.1], [0, -20]]`` -> ``"-0.5 0.1; 0 -20"``."""
    M = np.atleast_2d(np.asarray(M, dtype=float))
    return "; ".join(" ".join(_fmt(v) for v in row) for row in M)


def _fmt(v: float) -> str:
    if v == 0:
        return "0"
    return f"{v:.6g}"


def resize_matrix(M, rows: int, cols: int, fill: float = 0.0, eye: bool = False) -> np.ndarray:
    """Cut or pad ``M`` to ``rows × cols``, keeping the top-left block.

    New entries are ``fill``; with ``eye=True`` new diagonal entries are 1 (so an enlarged
    ``A`` stays well posed).
    """
    M = np.atleast_2d(np.asarray(M, dtype=float))
    out = np.full((rows, cols), float(fill))
    r, c = min(rows, M.shape[0]), min(cols, M.shape[1])
    out[:r, :c] = M[:r, :c]
    if eye:
        for k in range(min(rows, cols)):
            if k >= r or k >= c:
                out[k, k] = 1.0
    return out
