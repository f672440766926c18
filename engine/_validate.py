"""The one validator of the engine's matrices and weight matrices.

The scenario (`engine.scenario`), the SARE solver (`engine.riccati`), the graph analysis
(`engine.graphs`) and the app's network editor (through :func:`engine.validate_weights`) all
check their matrices here, so one bad matrix gets one kind of error: a
:class:`~engine.errors.ScenarioError` whose ``field`` names the matrix. A caller passes its own
subclass as ``error`` (``GraphError`` for the graph analysis, ``SareInputError`` for the
solver), so that code catching the older, narrower type keeps working.

Every function returns a fresh float64 array (the caller's input is never modified or kept).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from .errors import ScenarioError

__all__ = ["array", "as_float_array", "has_rows", "short", "square_matrix", "system",
           "validate_weights", "weights"]

Error = type[ScenarioError]


def short(value: Any) -> str:
    """``repr(value)`` cut to 80 characters (a huge integer is named by its digit count)."""
    if isinstance(value, int) and abs(value) > 10**80:
        return f"an integer of {len(str(abs(value)))} digits"
    try:
        text = repr(value)
    except ValueError:  # an integer beyond Python's digit limit
        return "a number too long to show"
    return text if len(text) <= 80 else text[:77] + "..."


def as_float_array(name: str, value: Any, *, error: Error = ScenarioError) -> np.ndarray:
    """``value`` as a new real float64 array of any shape (entries may still be NaN/inf)."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged nested lists and the like
        raise error(name, f"must be a numeric array, found {short(value)}") from exc
    except OverflowError as exc:
        raise error(name, "has an entry too large for a float (above 1e308)") from exc
    if np.iscomplexobj(arr):
        raise error(name, "must be real, found complex entries")
    if arr.dtype.kind not in "biufO":  # text, dates, bytes: never numbers by accident
        raise error(name, f"must be a numeric array, found {short(value)} (dtype {arr.dtype})")
    try:
        return np.array(arr, dtype=np.float64)
    except OverflowError as exc:
        raise error(name, "has an entry too large for a float (above 1e308)") from exc
    except (TypeError, ValueError) as exc:  # an object array holding None, text, complex ...
        raise error(name, f"must be a numeric array, found {short(value)}") from exc


def array(name: str, value: Any, *, ndim: int = 2, error: Error = ScenarioError) -> np.ndarray:
    """A new, non-empty, finite real float64 array with ``ndim`` dimensions."""
    arr = as_float_array(name, value, error=error)
    if arr.ndim != ndim:
        raise error(name, f"must be {ndim}-dimensional, found shape {arr.shape}")
    if arr.size == 0:
        raise error(name, f"must not be empty, found shape {arr.shape}")
    finite = np.isfinite(arr)
    if not finite.all():
        bad = tuple(int(i) for i in np.argwhere(~finite)[0])
        raise error(name, f"all entries must be finite, found {arr[bad]} at {bad}")
    return arr


def square_matrix(name: str, value: Any, n: int | None = None, *, of: str | None = None,
                  error: Error = ScenarioError) -> np.ndarray:
    """A finite real n×n matrix (any n when ``n`` is None); ``of`` names the matrix whose
    shape it must share, for the message."""
    M = array(name, value, error=error)
    if n is None:
        if M.shape[0] != M.shape[1]:
            raise error(name, f"must be square, found shape {M.shape}")
    elif M.shape != (n, n):
        like = f"the shape of `{of}` " if of else "shape "
        raise error(name, f"must have {like}({n}, {n}), found {M.shape}")
    return M


def has_rows(name: str, M: np.ndarray, n: int, *, of: str,
             error: Error = ScenarioError) -> np.ndarray:
    """``M`` unchanged if it has ``n`` rows (as many as the matrix ``of``)."""
    if M.shape[0] != n:
        raise error(name, f"must have as many rows as `{of}` ({n}), found shape {M.shape}")
    return M


def system(A: Any, B: Any, C: Any, *,
           error: Error = ScenarioError) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The agent dynamics dx = (Ax + Bu) dt + Cx dw: A n×n, B n×m, C n×n, all finite."""
    A = square_matrix("A", A, error=error)
    n = A.shape[0]
    B = has_rows("B", array("B", B, error=error), n, of="A", error=error)
    C = square_matrix("C", C, n, of="A", error=error)
    return A, B, C


def _where(labels: list[Any] | None, i: int, j: int) -> str:
    if labels is None:
        return ""
    if i == j:
        return f" (node {labels[i]!r})"
    return f" (arrow {labels[j]!r} -> {labels[i]!r})"


def _more(count: int, what: str) -> str:
    if count <= 1:
        return ""
    return f" ({count - 1} more {what} {'entry' if count == 2 else 'entries'})"


def _check_entries(name: str, rows: np.ndarray, cols: np.ndarray, vals: np.ndarray,
                   labels: list[Any] | None, error: Error) -> None:
    """Raise on the first (row-major) non-finite, then negative, then diagonal entry.

    ``rows, cols, vals`` list entries of W (at least every offending one).
    """
    checks = (
        (~np.isfinite(vals), "is not finite: weights must be finite numbers", "non-finite"),
        (vals < 0, "is negative: weights must be ≥ 0", "negative"),
        ((rows == cols) & (vals != 0), ": self loops are not allowed (the diagonal of W must be 0)",
         "diagonal"),
    )
    for mask, message, what in checks:
        if mask.any():
            k = np.flatnonzero(mask)
            first = k[np.lexsort((cols[k], rows[k]))[0]]
            i, j, v = int(rows[first]), int(cols[first]), float(vals[first])
            sep = "" if message.startswith(":") else " "
            raise error(name, f"W[{i}, {j}] = {v:g}{sep}{message}{_where(labels, i, j)}"
                              f"{_more(k.size, what)}")


def _square_shape(name: str, shape: tuple[int, ...], error: Error) -> None:
    if len(shape) != 2 or shape[0] != shape[1]:
        raise error(name, f"must be a square N×N matrix, found shape {shape}")
    if shape[0] == 0:
        raise error(name, f"is empty (shape {shape}): a topology needs at least one agent")


def weights(name: str, value: Any, *, labels: list[Any] | None = None,
            error: Error = ScenarioError) -> np.ndarray | sp.csr_array:
    """A weight matrix W (``W[i, j] > 0``: agent i receives from agent j): square, non-empty,
    real, finite, ≥ 0, with a zero diagonal.

    Returns a new dense float64 array, or for scipy sparse input a new ``csr_array`` with
    duplicates summed and explicit zeros removed. ``labels`` (node names of a networkx graph)
    name the offending arrow in the message; the first bad entry (row-major) is named, and how
    many more there are.
    """
    if sp.issparse(value):
        _square_shape(name, tuple(value.shape), error)
        if np.iscomplexobj(value.data):
            raise error(name, "must be real, found complex entries")
        # a copy: sum_duplicates/eliminate_zeros work in place, and a Scenario's W is read-only
        W = sp.csr_array(value, dtype=np.float64, copy=True)
        W.sum_duplicates()
        d = W.data
        if not (np.isfinite(d).all() and (d >= 0).all() and not W.diagonal().any()):
            coo = W.tocoo()
            _check_entries(name, coo.row, coo.col, coo.data, labels, error)
        W.eliminate_zeros()
        return W
    W = as_float_array(name, value, error=error)
    _square_shape(name, W.shape, error)
    bad = ~np.isfinite(W) | (W < 0)
    bad.flat[:: W.shape[0] + 1] |= W.flat[:: W.shape[0] + 1] != 0  # the diagonal
    if bad.any():
        rows, cols = np.nonzero(bad)
        _check_entries(name, rows, cols, W[rows, cols], labels, error)
    return W


def validate_weights(W: Any, name: str = "weights") -> np.ndarray | sp.csr_array:
    """Check a weight matrix W as the engine does, and return it as a new float array.

    Raises :class:`~engine.errors.ScenarioError` with ``field == name`` when W is not a square,
    non-empty, real, finite, non-negative matrix with a zero diagonal; the message names the
    first offending entry, e.g. ``"W[2, 3] = -1 is negative: weights must be ≥ 0"``.
    """
    return weights(name, W)
