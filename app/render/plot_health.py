"""Which recorded sample paths are sound enough to draw, and whether two results' plot data
are the same by value (so a delivery sends only what changed). Pure functions, as
:mod:`app.render.plots`, which re-exports them."""

from __future__ import annotations

import weakref
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

__all__ = ["ABSURD_FACTOR", "SampleHealth", "drawable_path", "drawable_paths", "same_data",
           "same_samples", "sample_health"]

# --------------------------------------------------------------------------- sound sample paths
#: A recorded value is absurd when its size exceeds this many times the typical size of the
#: same quantity on the healthy recorded paths (or, when none is healthy, at t = 0).
ABSURD_FACTOR = 1e6


@dataclass(frozen=True)
class SampleHealth:
    """Which recorded sample paths may be drawn, and how far.

    ``lengths[s]``: records of path s before its first non-finite or absurd value (of x, c_i
    or |u_i|), so ``t[:lengths[s]]`` is the sound part. ``sound[s]``: path s did not diverge
    and all its records are sound.
    """

    lengths: np.ndarray
    sound: np.ndarray


def _magnitude(values, S: int, R: int) -> np.ndarray:
    """Largest |value| per (path, record), +inf where any value is non-finite; (S, R)."""
    v = np.asarray(values, dtype=float)
    if v.ndim < 2 or v.shape[0] != S or v.shape[1] != R:
        return np.zeros((S, R))
    flat = v.reshape(S, R, int(np.prod(v.shape[2:], dtype=int)))
    with np.errstate(invalid="ignore"):
        mag = np.abs(flat).max(axis=2, initial=0.0)
    mag[~np.all(np.isfinite(flat), axis=2)] = np.inf
    return mag


#: sample_health of the results drawn lately (one delivery asks for it about six times).
_HEALTH: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def sample_health(result) -> SampleHealth:
    """:class:`SampleHealth` of ``result``'s recorded sample paths.

    The scale of a quantity is the median over the healthy paths (``sample_diverged`` false,
    everything finite) of each path's largest value; with no healthy path, the median size at
    t = 0. A path is cut at its first record beyond :data:`ABSURD_FACTOR` times that scale.
    Remembered per result object while it lives (an ``engine.Result`` is immutable: a
    changed result is a new object, e.g. ``dataclasses.replace``).
    """
    try:
        return _HEALTH[result]
    except (KeyError, TypeError):  # TypeError: not weakly referable or not hashable
        pass
    health = _sample_health(result)
    try:
        _HEALTH[result] = health
    except TypeError:
        pass
    return health


def _sample_health(result) -> SampleHealth:
    x = np.asarray(result.sample_x, dtype=float)
    if x.ndim != 4:
        return SampleHealth(np.zeros(0, dtype=int), np.zeros(0, dtype=bool))
    S, R = x.shape[:2]
    if S == 0:
        return SampleHealth(np.zeros(0, dtype=int), np.zeros(0, dtype=bool))
    diverged = np.asarray(result.sample_diverged, dtype=bool).reshape(-1)
    if diverged.shape != (S,):
        diverged = np.zeros(S, dtype=bool)
    mags = [_magnitude(v, S, R) for v in (x, result.sample_gain, result.sample_input_norm)
            if v is not None]
    finite = np.all([np.isfinite(m).all(axis=1) for m in mags], axis=0) if R else ~diverged
    healthy = ~diverged & finite
    lengths = np.full(S, R, dtype=int)
    for mag in mags:
        if R == 0:
            break
        if healthy.any():
            scale = float(np.median(mag[healthy].max(axis=1)))
        else:
            start = mag[:, 0][np.isfinite(mag[:, 0])]
            scale = float(np.median(start)) if start.size else 0.0
        limit = ABSURD_FACTOR * max(scale, 1e-300)
        bad = ~(mag <= limit)  # NaN and inf are bad too
        first = np.where(bad.any(axis=1), bad.argmax(axis=1), R)
        lengths = np.minimum(lengths, first)
    sound = ~diverged & (lengths == R)
    return SampleHealth(lengths, sound)


def _drawable(health: SampleHealth, max_paths: int) -> list[int]:
    sound = [int(s) for s in np.flatnonzero(health.sound)]
    if sound:
        return sound[:max(max_paths, 0)]
    if health.lengths.size == 0 or max_paths <= 0 or health.lengths.max() == 0:
        return []
    return [int(np.argmax(health.lengths))]


def _one_path(result, path: int) -> tuple[int | None, int]:
    """(:func:`drawable_path`, the number of its sound records)."""
    health = sample_health(result)
    if 0 <= path < health.sound.size and health.sound[path]:
        return int(path), int(health.lengths[path])
    chosen = _drawable(health, 1)
    if not chosen:
        return None, 0
    return chosen[0], int(health.lengths[chosen[0]])


def drawable_paths(result, max_paths: int = 3) -> list[int]:
    """Indices (into the recorded sample paths) of up to ``max_paths`` paths to draw: the
    sound ones in order; if none is sound, the one with the longest sound part (it is then
    drawn up to its last sound record), or none when nothing can be drawn."""
    return _drawable(sample_health(result), max_paths)


def drawable_path(result, path: int = 0) -> int | None:
    """The recorded path to draw when ``path`` is asked for: ``path`` itself when it is sound,
    else the first sound path, else the one with the longest sound part (None: nothing)."""
    return _one_path(result, path)[0]


# --------------------------------------------------------------------------- redraw policy
def _same_value(a, b) -> bool:
    if a is b:
        return True
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        # bit for bit (NaN equals the same NaN; 0.0 and -0.0 count as a change: sent again)
        return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape:
            return False
        floats = a.dtype.kind in "fc" and b.dtype.kind in "fc"
        return bool(np.array_equal(a, b, equal_nan=floats))
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        return _same_column(a, b)
    if isinstance(a, (int, float, np.number)) and isinstance(b, (int, float, np.number)):
        return bool(a == b) or bool(np.isnan(a) and np.isnan(b))
    return type(a) is type(b) and bool(a == b)


def _same_column(a, b) -> bool:
    if not (isinstance(a, (list, tuple, np.ndarray)) and isinstance(b, (list, tuple, np.ndarray))):
        return _same_value(a, b)
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        return _same_value(a, b)
    if len(a) != len(b):
        return False
    return all(_same_value(u, v) for u, v in zip(a, b, strict=True))


def same_samples(a, b) -> bool:
    """Whether two results recorded the same sample paths (times, states, gains, inputs,
    divergence flags and path indices equal by value): everything drawn from the sample
    paths (relative states, one path's gains and effort, the agents' replay) is then equal.
    The coarse ensemble's sample paths are the full run's first ones (path p's noise depends
    only on (seed, p)), so a run's coarse and full results usually are."""
    if a is None or b is None:
        return False
    if a is b:
        return True
    for name in ("t", "sample_x", "sample_gain", "sample_input_norm", "sample_diverged",
                 "sample_path_index"):
        u, v = getattr(a, name), getattr(b, name)
        if u is None and v is None:
            continue
        if u is None or v is None:
            return False
        u, v = np.asarray(u), np.asarray(v)
        if not _same_value(u, v):
            return False
    return True


def same_data(a: Mapping, b: Mapping) -> bool:
    """Whether two sources' columns hold the same values (NaN equal to NaN, arrays compared
    by value, not identity). The dashboard assigns ``source.data`` only when this is False:
    each assignment is sent to the browser and repaints the figures drawing that source."""
    if set(a.keys()) != set(b.keys()):
        return False
    return all(_same_column(a[k], b[k]) for k in a)
