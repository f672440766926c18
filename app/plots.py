"""Pure functions turning an ``engine.Result`` into data for Bokeh ColumnDataSources.

No state and no Bokeh models here: every function takes engine objects (or plain arrays) and
returns a ``dict`` of columns, so it can be tested without a browser and the dashboard only
assigns ``source.data = ...``. Many curves always go into ONE ``multi_line`` (columns ``xs``,
``ys`` of equal-length lists), never one glyph per curve.

Diverged sample paths are never drawn and never set the axes: the sample-path views
(relative states, gains and effort of one path, the agents' replay) draw the recorded paths
that did not diverge (:func:`drawable_paths`, :func:`drawable_path`); only when every recorded
path diverged is one drawn, ended at its last sound record (:func:`sample_health`). Non-finite
values and values beyond :data:`ABSURD_FACTOR` times the healthy paths' scale never reach the
plot data.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "ABSURD_FACTOR",
    "AGENT_PALETTE",
    "CI_LABEL",
    "COMPONENT_PALETTE",
    "GAMMA_PALETTE",
    "HEAVY_MIN_FRACTION",
    "HeavyTail",
    "agent_bounds",
    "agent_color",
    "SampleHealth",
    "agent_snapshot",
    "comparison_fit_lines",
    "comparison_lines",
    "drawable_path",
    "drawable_paths",
    "effort_lines",
    "empty_band",
    "empty_lines",
    "empty_points",
    "error_agent_lines",
    "error_bands",
    "error_ci_bands",
    "error_main_lines",
    "error_mean_lines",
    "exact_error_lines",
    "fit_heavy_fraction",
    "gain_bands",
    "gain_ci_bands",
    "gain_mean_lines",
    "gain_sample_lines",
    "heavy_stretches",
    "heavy_tail_note",
    "heavy_tails",
    "parse_gamma_list",
    "rate_guide",
    "rate_text",
    "relative_state_lines",
    "run_summary",
    "same_data",
    "same_samples",
    "sample_health",
]

# Category10 without the grey, then Dark2: distinguishable on light and dark backgrounds.
AGENT_PALETTE = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#bcbd22",
    "#17becf", "#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e", "#e6ab02", "#a6761d",
)
COMPONENT_PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf")
GAMMA_PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
                 "#17becf")
_DASHES = ("solid", "dashed", "dotted", "dotdash", "dashdot")

#: Floor for values drawn on a logarithmic axis (exact zeros cannot be drawn there).
LOG_FLOOR = 1e-300
#: On a log axis a band is cut off this far below its own top: a lower quantile that is
#: exactly 0 or 1e-33 on some records would otherwise set the axis to 30 decades.
LOG_BAND_DECADES = 1e-12


def agent_color(i: int) -> str:
    return AGENT_PALETTE[i % len(AGENT_PALETTE)]


def _clean(y, log: bool = False) -> np.ndarray:
    """A float array with non-finite values (and non-positive ones on a log axis) as NaN.

    Arrays (not lists) so that Bokeh sends them to the browser as binary buffers.
    """
    y = np.array(y, dtype=float)
    bad = ~np.isfinite(y)
    if log:
        bad |= y <= 0
    y[bad] = np.nan
    return y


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
    diverged = np.asarray(getattr(result, "sample_diverged", np.zeros(S, dtype=bool)),
                          dtype=bool).reshape(-1)
    if diverged.shape != (S,):
        diverged = np.zeros(S, dtype=bool)
    mags = [_magnitude(v, S, R) for v in (x, getattr(result, "sample_gain", None),
                                          getattr(result, "sample_input_norm", None))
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


def empty_lines(extra: Sequence[str] = ()) -> dict:
    """Columns of an empty multi_line source (``xs``, ``ys``, ``color``, ``label`` + extra)."""
    data = {"xs": [], "ys": [], "color": [], "label": []}
    for key in extra:
        data[key] = []
    return data


def empty_band() -> dict:
    """Columns of an empty ``patches`` source."""
    return {"xs": [], "ys": [], "color": [], "label": []}


def empty_points() -> dict:
    return {"x": [], "y": [], "color": [], "label": []}


# --------------------------------------------------------------------------- relative states
def relative_state_lines(result, component: int, max_paths: int = 3) -> dict:
    """x_ik(t) − x_1k(t) of up to ``max_paths`` recorded sample paths, every agent.

    The paths are :func:`drawable_paths` (diverged ones left out); one line per (path, agent);
    the first path is drawn opaque, further ones fainter.
    """
    data = empty_lines(("agent", "path", "alpha", "dash"))
    x = np.asarray(result.sample_x)  # (S, R, N, n)
    if x.ndim != 4 or x.shape[0] == 0 or component >= x.shape[3]:
        return data
    t = np.asarray(result.t, dtype=float)
    path_index = np.asarray(getattr(result, "sample_path_index", np.arange(x.shape[0])))
    health = sample_health(result)
    N = x.shape[2]
    for rank, s in enumerate(_drawable(health, max_paths)):
        k = int(health.lengths[s])
        rel = x[s, :k, :, component] - x[s, :k, 0:1, component]  # (k, N)
        for i in range(N):
            data["xs"].append(t[:k])
            data["ys"].append(_clean(rel[:, i]))
            data["color"].append(agent_color(i))
            p = int(path_index[s]) if s < len(path_index) else s
            data["label"].append(f"agent {i}, path {p}")
            data["agent"].append(i)
            data["path"].append(p)
            data["alpha"].append(0.9 if rank == 0 else 0.35)
            data["dash"].append("solid" if rank == 0 else "dashed")
    return data


# --------------------------------------------------------------------------- adaptive gains
def gain_mean_lines(result) -> dict:
    """Mean over (non-diverged) paths of c_i(t), one line per agent."""
    data = empty_lines(("agent",))
    g = np.asarray(result.mean_gain, dtype=float)  # (R, N)
    if g.ndim != 2:
        return data
    t = np.asarray(result.t, dtype=float)
    for i in range(g.shape[1]):
        data["xs"].append(t)
        data["ys"].append(_clean(g[:, i]))
        data["color"].append(agent_color(i))
        data["label"].append(f"agent {i} (mean)")
        data["agent"].append(i)
    return data


def _band_patch(t: np.ndarray, low: np.ndarray, high: np.ndarray, log: bool = False):
    """Closed polygon (xs, ys) of the region between ``low`` and ``high`` (finite part only)."""
    low = np.asarray(low, dtype=float)
    high = np.asarray(high, dtype=float)
    ok = np.isfinite(low) & np.isfinite(high)
    if log:
        ok &= high > 0
        top = float(np.max(high[ok])) if ok.any() else 1.0
        low = np.maximum(low, max(LOG_FLOOR, LOG_BAND_DECADES * top))
    if not ok.any():
        return None
    tt, lo, hi = t[ok], low[ok], high[ok]
    xs = np.concatenate([tt, tt[::-1]])
    ys = np.concatenate([lo, hi[::-1]])
    return xs, ys


def gain_bands(result) -> dict:
    """10–90 % quantile band of c_i(t) over paths for the first Nb agents (``patches``)."""
    data = empty_band()
    q = np.asarray(result.gain_quantiles, dtype=float)  # (3, R, Nb)
    if q.ndim != 3 or q.shape[0] < 3:
        return data
    t = np.asarray(result.t, dtype=float)
    for i in range(q.shape[2]):
        patch = _band_patch(t, q[0, :, i], q[-1, :, i])
        if patch is None:
            continue
        data["xs"].append(patch[0])
        data["ys"].append(patch[1])
        data["color"].append(agent_color(i))
        data["label"].append(f"agent {i}: 10–90 % of paths")
    return data


def _sample_agent_lines(result, values, path: int, label, log: bool = False) -> dict:
    """One line per agent of ``values`` (S, R, N) along recorded sample path
    :func:`drawable_path` (``path`` unless it diverged), up to its last sound record."""
    data = empty_lines(("agent",))
    v = np.asarray(values, dtype=float)
    if v.ndim != 3 or v.shape[0] <= path:
        return data
    chosen, k = _one_path(result, path)
    if chosen is None:
        return data
    t = np.asarray(result.t, dtype=float)[:k]
    for i in range(v.shape[2]):
        data["xs"].append(t)
        data["ys"].append(_clean(v[chosen, :k, i], log=log))
        data["color"].append(agent_color(i))
        data["label"].append(label(i))
        data["agent"].append(i)
    return data


def gain_sample_lines(result, path: int = 0) -> dict:
    """c_i(t) along one recorded sample path (:func:`drawable_path`), one line per agent."""
    return _sample_agent_lines(result, result.sample_gain, path,
                               lambda i: f"agent {i} (one path)")


# --------------------------------------------------------------------------- m.s. errors
def error_totals(result) -> dict:
    """Σ_i E|x_ik − x_1k|² for every state component k (log axis: non-positive -> gap)."""
    data = empty_lines(("component",))
    e = np.asarray(result.ms_relative_error, dtype=float)  # (R, N, n)
    if e.ndim != 3:
        return data
    t = np.asarray(result.t, dtype=float)
    total = e.sum(axis=1)  # (R, n)
    for k in range(total.shape[1]):
        data["xs"].append(t)
        data["ys"].append(_clean(total[:, k], log=True))
        data["color"].append(COMPONENT_PALETTE[k % len(COMPONENT_PALETTE)])
        data["label"].append(f"Σᵢ E|xᵢ{_sub(k + 1)} − x₀{_sub(k + 1)}|²")
        data["component"].append(k + 1)
    return data


def error_agent_lines(result) -> dict:
    """E|x_ik − x_1k|² for every agent i ≥ 2 and component k (thin lines, dash = component)."""
    data = empty_lines(("agent", "component", "dash"))
    e = np.asarray(result.ms_relative_error, dtype=float)
    if e.ndim != 3:
        return data
    t = np.asarray(result.t, dtype=float)
    for k in range(e.shape[2]):
        for i in range(1, e.shape[1]):
            data["xs"].append(t)
            data["ys"].append(_clean(e[:, i, k], log=True))
            data["color"].append(agent_color(i))
            data["label"].append(f"E|x{_sub(i)},{_sub(k + 1)} − x₀,{_sub(k + 1)}|²")
            data["agent"].append(i)
            data["component"].append(k + 1)
            data["dash"].append(_DASHES[k % len(_DASHES)])
    return data


def error_bands(result) -> dict:
    """10–90 % quantile band over paths of Σ_i (x_ik − x_1k)², one patch per component."""
    data = empty_band()
    q = np.asarray(result.component_error_quantiles, dtype=float)  # (3, R, n)
    if q.ndim != 3 or q.shape[0] < 3:
        return data
    t = np.asarray(result.t, dtype=float)
    for k in range(q.shape[2]):
        patch = _band_patch(t, q[0, :, k], q[-1, :, k], log=True)
        if patch is None:
            continue
        data["xs"].append(patch[0])
        data["ys"].append(patch[1])
        data["color"].append(COMPONENT_PALETTE[k % len(COMPONENT_PALETTE)])
        data["label"].append(f"component {k + 1}: 10–90 % of paths")
    return data


def rate_guide(result, delta: float | None, n_points: int = 60) -> dict:
    """The guaranteed m.s. rate e^{−δt} of Theorem 3.2 drawn through the initial total error.

    It shows the guaranteed *slope* on the log axis (the theorem bounds E ϑᵀ(L⊗P)ϑ by
    C₃e^{−δt}); empty when ``delta`` is None (the theorem does not apply).
    """
    data = {"x": [], "y": []}
    if delta is None or not math.isfinite(delta) or delta <= 0:
        return data
    e = np.asarray(result.ms_relative_error, dtype=float)
    if e.ndim != 3 or e.shape[0] == 0:
        return data
    t = np.asarray(result.t, dtype=float)
    start = float(np.nansum(e[0]))
    if not math.isfinite(start) or start <= 0:
        return data
    tt = np.linspace(float(t[0]), float(t[-1]), n_points)
    yy = start * np.exp(-delta * (tt - tt[0]))
    data["x"] = tt
    data["y"] = _clean(yy, log=True)
    return data


# --------------------------------------------------------------------------- control effort
def effort_lines(result, path: int = 0) -> dict:
    """|u_i(t)| along one recorded sample path (:func:`drawable_path`), one line per agent
    (log axis: 0 -> gap)."""
    return _sample_agent_lines(result, result.sample_input_norm, path,
                               lambda i: f"|u{_sub(i)}|", log=True)


# --------------------------------------------------------------------------- animation
def agent_snapshot(result, record: int, path: int = 0, trail: int = 40) -> tuple[dict, dict]:
    """Agents of one sample path at record ``record``: points and their recent trails.

    The path is :func:`drawable_path` (``path`` unless it diverged); past its last sound
    record the points are NaN and the trails end there. The plane is (x_i1, x_i2) for two or
    more state components, (t, x_i1) for one.
    """
    points = empty_points()
    trails = empty_lines(("agent",))
    x = np.asarray(result.sample_x, dtype=float)  # (S, R, N, n)
    if x.ndim != 4 or x.shape[0] <= path or x.shape[1] == 0:
        return points, trails
    path, k = _one_path(result, path)
    if path is None:
        return points, trails
    R, N, n = x.shape[1], x.shape[2], x.shape[3]
    r = int(min(max(record, 0), R - 1))
    lo = max(0, r - trail)
    hi = min(r + 1, k)
    t = np.asarray(result.t, dtype=float)
    for i in range(N):
        if n >= 2:
            px, py = (x[path, r, i, 0], x[path, r, i, 1]) if r < k else (math.nan, math.nan)
            tx, ty = x[path, lo:hi, i, 0], x[path, lo:hi, i, 1]
        else:
            px, py = (t[r], x[path, r, i, 0]) if r < k else (math.nan, math.nan)
            tx, ty = t[lo:hi], x[path, lo:hi, i, 0]
        points["x"].append(float(px) if math.isfinite(px) else math.nan)
        points["y"].append(float(py) if math.isfinite(py) else math.nan)
        points["color"].append(agent_color(i))
        points["label"].append(str(i))
        trails["xs"].append(_clean(tx))
        trails["ys"].append(_clean(ty))
        trails["color"].append(agent_color(i))
        trails["label"].append(f"agent {i}")
        trails["agent"].append(i)
    return points, trails


def agent_bounds(result, path: int = 0, pad: float = 0.06) -> tuple[float, float, float, float]:
    """Fixed view (x0, x1, y0, y1) of :func:`agent_snapshot` over the whole recorded path
    (its sound part, on the same :func:`drawable_path`).

    Fixed so that the axes do not jump while the replay runs.
    """
    x = np.asarray(result.sample_x, dtype=float)
    if x.ndim != 4 or x.shape[0] <= path or x.shape[1] == 0:
        return -1.0, 1.0, -1.0, 1.0
    chosen, k = _one_path(result, path)
    if chosen is None:
        return -1.0, 1.0, -1.0, 1.0
    n = x.shape[3]
    if n >= 2:
        xs, ys = x[chosen, :k, :, 0], x[chosen, :k, :, 1]
    else:
        t = np.asarray(result.t, dtype=float)[:k]
        xs, ys = np.broadcast_to(t[:, None], (k, x.shape[2])), x[chosen, :k, :, 0]

    def span(v):
        v = v[np.isfinite(v)]
        if v.size == 0:
            return -1.0, 1.0
        lo, hi = float(v.min()), float(v.max())
        width = max(hi - lo, 1e-9 + 1e-6 * max(abs(lo), abs(hi)))
        return lo - pad * width, hi + pad * width

    return (*span(xs), *span(ys))


# --------------------------------------------------------------------------- comparison
def comparison_quantity(result, component: int | None = None) -> np.ndarray:
    """The curve compared across γ values, shape (R,).

    ``component=None``: E|ϑ(t)|², the m.s. disagreement, which ``engine.fit_rate`` fits (so
    the fitted lines lie on it). ``component=k``: Σ_i E|x_ik − x_0k|², the paper's Figures
    9 (k = 0) and 10 (k = 1).
    """
    if component is None:
        return np.asarray(result.ms_disagreement, dtype=float)
    e = np.asarray(result.ms_relative_error, dtype=float)
    if e.ndim != 3 or component >= e.shape[2]:
        return np.full(len(result.t), np.nan)
    return e[:, :, component].sum(axis=1)


def comparison_lines(results: Mapping[float, object], fits: Mapping[float, object] | None = None,
                     component: int | None = None) -> dict:
    """One curve per γ (sorted), colour per γ, the fitted rate of E|ϑ|² in the legend."""
    data = empty_lines(("gamma", "rate", "paths"))
    fits = fits or {}
    for j, g in enumerate(sorted(results)):
        res = results[g]
        t = np.asarray(res.t, dtype=float)
        fit = fits.get(g)
        rate = getattr(fit, "rate", None) if fit is not None else None
        rate_txt = (f", fitted rate {rate:.3f}" if rate is not None and math.isfinite(rate)
                    else "")
        data["xs"].append(t)
        data["ys"].append(_clean(comparison_quantity(res, component), log=True))
        data["color"].append(GAMMA_PALETTE[j % len(GAMMA_PALETTE)])
        data["label"].append(f"γ = {g:g}{rate_txt}")
        data["gamma"].append(float(g))
        data["rate"].append(float(rate) if rate is not None else math.nan)
        data["paths"].append(int(getattr(res, "n_paths_used", 0)))
    return data


def comparison_fit_lines(results: Mapping[float, object], fits: Mapping[float, object]) -> dict:
    """Dashed fitted lines exp(intercept − rate·t) over each fit window."""
    data = empty_lines(("gamma",))
    for j, g in enumerate(sorted(results)):
        fit = fits.get(g)
        if fit is None:
            continue
        rate, intercept = getattr(fit, "rate", None), getattr(fit, "intercept", None)
        t0, t1 = getattr(fit, "t_start", None), getattr(fit, "t_end", None)
        if None in (rate, intercept, t0, t1) or not all(
            math.isfinite(v) for v in (rate, intercept, t0, t1)
        ):
            continue
        tt = np.linspace(t0, t1, 30)
        data["xs"].append(tt)
        data["ys"].append(_clean(np.exp(intercept - rate * tt), log=True))
        data["color"].append(GAMMA_PALETTE[j % len(GAMMA_PALETTE)])
        data["label"].append(f"fit γ = {g:g}")
        data["gamma"].append(float(g))
    return data


def parse_gamma_list(text: str, max_values: int = 8) -> list[float]:
    """``"0, 0.5, 1"`` -> ``[0.0, 0.5, 1.0]`` (sorted, duplicates removed).

    Raises ``ValueError`` with a plain-language message on bad input.
    """
    parts = [p for p in (text or "").replace(";", ",").replace(" ", ",").split(",") if p]
    if not parts:
        raise ValueError("Enter at least one γ value, e.g. '0, 0.5, 1'.")
    values = []
    for p in parts:
        try:
            v = float(p)
        except ValueError:
            raise ValueError(f"'{p}' is not a number; use a list like '0, 0.5, 1'.") from None
        if not math.isfinite(v) or v < 0:
            raise ValueError(f"γ must be a finite number ≥ 0, got {p}.")
        values.append(v)
    values = sorted(set(values))
    if len(values) > max_values:
        raise ValueError(f"At most {max_values} γ values at once, got {len(values)}.")
    return values


# --------------------------------------------------------------------------- trust read-outs
#: Legend entry of the bands drawn from ``Result.*_ci``.
CI_LABEL = "95 % interval of the mean"
#: A curve gets the heavy-tail note when its flag is set on at least this share of the records
#: after t = 0. The flag is per record and noisy near its threshold (docs/TRUST.md: a heavy
#: stretch is flagged on about three records in four with 100 paths, a light curve on none), so
#: a share, not a single record, decides.
HEAVY_MIN_FRACTION = 0.2


def _ci_patches(t, ci, columns, color, label, log: bool, hide=None) -> dict:
    """One closed patch per column of a (2, R, k) interval array (lower row first); with
    ``hide`` (column -> boolean mask over records), one patch per stretch left visible."""
    data = empty_band()
    for j in columns:
        mask = None if hide is None else hide.get(j)
        if mask is None or not mask.any():
            pieces = [slice(None)]
        else:
            keep = np.flatnonzero(~mask)
            if keep.size == 0:
                continue
            cuts = np.flatnonzero(np.diff(keep) > 1)
            starts = np.concatenate([[keep[0]], keep[cuts + 1]])
            ends = np.concatenate([keep[cuts], [keep[-1]]])
            pieces = [slice(a, b + 1) for a, b in zip(starts, ends, strict=True)]
        for piece in pieces:
            patch = _band_patch(t[piece], ci[0, piece, j], ci[1, piece, j], log=log)
            if patch is None:
                continue
            data["xs"].append(patch[0])
            data["ys"].append(patch[1])
            data["color"].append(color(j))
            data["label"].append(label(j))
    return data


def error_ci_bands(result, findings: Sequence | None = None) -> dict:
    """95 % interval of Σ_i E(x_ik − x_1k)² (``Result.component_error_ci``), one patch per k.

    With ``findings`` (:func:`heavy_tails`), a heavy-tailed component's interval is left out
    over its flagged stretches (:func:`heavy_stretches`): it means nothing there, and on a
    log axis its lower end keeps dropping to 0. Empty when the result has no intervals (read
    from an older file).
    """
    ci = getattr(result, "component_error_ci", None)
    if ci is None or np.ndim(ci) != 3 or np.shape(ci)[0] != 2:
        return empty_band()
    ci = np.asarray(ci, dtype=float)
    t = np.asarray(result.t, dtype=float)
    hide = None
    if findings:
        strips = heavy_stretches(result, findings)
        hide = {}
        for x0, x1, k in zip(strips["x0"], strips["x1"], strips["component"], strict=True):
            inside = (t >= x0) & (t <= x1)
            hide[k - 1] = hide.get(k - 1, np.zeros(len(t), dtype=bool)) | inside
    return _ci_patches(t, ci, range(ci.shape[2]),
                       lambda k: COMPONENT_PALETTE[k % len(COMPONENT_PALETTE)],
                       lambda k: CI_LABEL, log=True, hide=hide)


def gain_ci_bands(result, max_agents: int = 8) -> dict:
    """95 % interval of E c_i (``Result.mean_gain_ci``) for the first ``max_agents`` agents
    (the agents that have a quantile band too); empty when the result has none."""
    ci = getattr(result, "mean_gain_ci", None)
    if ci is None or np.ndim(ci) != 3 or np.shape(ci)[0] != 2:
        return empty_band()
    ci = np.asarray(ci, dtype=float)
    return _ci_patches(np.asarray(result.t, dtype=float), ci,
                       range(min(ci.shape[2], max_agents)), agent_color,
                       lambda i: CI_LABEL, log=False)


def _median_row(result) -> int:
    levels = list(getattr(result, "quantile_levels", (0.1, 0.5, 0.9)))
    return levels.index(0.5) if 0.5 in levels else len(levels) // 2


def error_main_lines(result, median: bool = False) -> dict:
    """The thick curves of the errors plot: the means (:func:`error_totals`) or, with
    ``median``, the median over paths of Σ_i (x_ik − x_1k)² (``component_error_quantiles``)."""
    if not median:
        return error_totals(result)
    data = empty_lines(("component",))
    q = np.asarray(result.component_error_quantiles, dtype=float)  # (3, R, n)
    if q.ndim != 3:
        return data
    t = np.asarray(result.t, dtype=float)
    row = _median_row(result)
    for k in range(q.shape[2]):
        data["xs"].append(t)
        data["ys"].append(_clean(q[row, :, k], log=True))
        data["color"].append(COMPONENT_PALETTE[k % len(COMPONENT_PALETTE)])
        data["label"].append(f"median of Σᵢ|xᵢ{_sub(k + 1)} − x₀{_sub(k + 1)}|²")
        data["component"].append(k + 1)
    return data


def error_mean_lines(result) -> dict:
    """The means drawn thin and dashed beside the median (labels say "mean")."""
    data = error_totals(result)
    data["label"] = [f"mean Σᵢ E|xᵢ{_sub(k)} − x₀{_sub(k)}|²" for k in data["component"]]
    return data


def _darker(color: str, factor: float = 0.55) -> str:
    """``#rrggbb`` mixed with black (the exact curves stand out on the simulated ones)."""
    r, g, b = (int(color[i:i + 2], 16) for i in (1, 3, 5))
    return "#" + "".join(f"{int(v * factor):02x}" for v in (r, g, b))


def exact_error_lines(t, component_error) -> dict:
    """The exact Σ_i E(x_ik − x_1k)² (``engine.exact_second_moment(..., "component_error")``,
    shape (R, n)) at the times ``t``, one line per component."""
    data = empty_lines(("component",))
    e = np.asarray(component_error, dtype=float)
    if e.ndim != 2 or e.shape[0] != len(t):
        return data
    t = np.asarray(t, dtype=float)
    for k in range(e.shape[1]):
        data["xs"].append(t)
        data["ys"].append(_clean(e[:, k], log=True))
        data["color"].append(_darker(COMPONENT_PALETTE[k % len(COMPONENT_PALETTE)]))
        data["label"].append(f"exact Σᵢ E|xᵢ{_sub(k + 1)} − x₀{_sub(k + 1)}|²")
        data["component"].append(k + 1)
    return data


@dataclass(frozen=True)
class HeavyTail:
    """A mean curve whose heavy-tail flag is set on a large share of its records.

    ``component`` is the state component k (0-based) of Σ_i (x_ik − x_1k)², None for |ϑ|².
    ``top_share`` is the largest share of the sum over paths held by one path on a flagged
    record, at time ``t_top``, where Hill's tail index is ``tail_index``.
    """

    curve: str
    component: int | None
    fraction: float
    n_flagged: int
    n_records: int
    top_share: float
    t_top: float
    tail_index: float
    t_first: float
    t_last: float
    n_paths: int


def _heavy_columns(result):
    """(name, component, flags (R,), top share (R,), tail index (R,)) of every flagged curve."""
    out = []
    comp = getattr(result, "component_heavy_tailed", None)
    if comp is not None and np.ndim(comp) == 2:
        share = np.asarray(result.component_top_share, dtype=float)
        alpha = np.asarray(result.component_tail_index, dtype=float)
        for k in range(np.shape(comp)[1]):
            out.append((f"Σᵢ(xᵢ{_sub(k + 1)} − x₀{_sub(k + 1)})²", k,
                        np.asarray(comp[:, k], dtype=bool), share[:, k], alpha[:, k]))
    dis = getattr(result, "disagreement_heavy_tailed", None)
    if dis is not None and np.ndim(dis) == 1:
        out.append(("|ϑ|²", None, np.asarray(dis, dtype=bool),
                    np.asarray(result.disagreement_top_share, dtype=float),
                    np.asarray(result.disagreement_tail_index, dtype=float)))
    return out


def heavy_tails(result, min_fraction: float = HEAVY_MIN_FRACTION) -> list[HeavyTail]:
    """The mean curves flagged heavy-tailed on at least ``min_fraction`` of the records after
    t = 0 (``Result.*_heavy_tailed``); empty when the result has no flags."""
    t = np.asarray(result.t, dtype=float)
    after = t > 0
    n_records = int(after.sum())
    if n_records == 0:
        return []
    found = []
    for name, k, flags, share, alpha in _heavy_columns(result):
        if flags.shape != t.shape:
            continue
        hit = flags & after
        n_hit = int(hit.sum())
        if n_hit == 0 or n_hit < min_fraction * n_records:
            continue
        shares = np.where(hit & np.isfinite(share), share, -1.0)
        r = int(np.argmax(shares))
        idx = np.flatnonzero(hit)
        found.append(HeavyTail(
            curve=name, component=k, fraction=n_hit / n_records, n_flagged=n_hit,
            n_records=n_records, top_share=float(max(shares[r], 0.0)), t_top=float(t[r]),
            tail_index=float(alpha[r]), t_first=float(t[idx[0]]), t_last=float(t[idx[-1]]),
            n_paths=int(result.n_paths_used)))
    return found


def _percent(x: float) -> str:
    if 0.995 <= x < 1.0:
        return "over 99 %"  # not "100 %": other paths hold something
    return f"{100 * x:.0f} %"


def heavy_tail_note(findings: Sequence[HeavyTail]) -> str:
    """Plain text (no markup) saying which means are set by a few paths, or ""."""
    lines = []
    for f in findings:
        who = "one" if f.top_share >= 0.5 else "a few"
        where = "" if f.component is not None else " (the curve the γ comparison fits)"
        alpha = (f"; Hill's tail index {f.tail_index:.2g} < 2 there: an infinite variance"
                 if math.isfinite(f.tail_index) else "")
        lines.append(
            f"Heavy tail in the mean of {f.curve}{where}, on {_percent(f.fraction)} of the "
            f"records (t = {f.t_first:.3g} … {f.t_last:.3g}): this mean is set by {who} of "
            f"its {f.n_paths:,} paths (the largest path holds {_percent(f.top_share)} of the "
            f"sum at t = {f.t_top:.3g}{alpha}), and its 95 % interval means nothing there. "
            "The median is the reliable figure here.")
    return "\n".join(lines)


def heavy_stretches(result, findings: Sequence[HeavyTail], merge_gap: int | None = None) -> dict:
    """Time intervals (``x0``, ``x1``) where the curves of ``findings`` drawn on the errors
    plot (the components) are flagged, for background strips.

    Runs of flagged records separated by at most ``merge_gap`` unflagged ones (default
    max(2, R/50)) are merged: the flag is noisy near its threshold.
    """
    data = {"x0": [], "x1": [], "color": [], "label": [], "component": []}
    t = np.asarray(result.t, dtype=float)
    R = len(t)
    gap = max(2, R // 50) if merge_gap is None else int(merge_gap)
    wanted = {f.component for f in findings if f.component is not None}
    for _name, k, flags, _share, _alpha in _heavy_columns(result):
        if k not in wanted or flags.shape != t.shape:
            continue
        idx = np.flatnonzero(flags & (t > 0))
        if idx.size == 0:
            continue
        breaks = np.flatnonzero(np.diff(idx) > gap + 1)
        starts = np.concatenate([[idx[0]], idx[breaks + 1]])
        ends = np.concatenate([idx[breaks], [idx[-1]]])
        for a, b in zip(starts, ends, strict=True):
            data["x0"].append(float(t[max(a - 1, 0)] + t[a]) / 2 if a > 0 else float(t[a]))
            data["x1"].append(float(t[b] + t[b + 1]) / 2 if b + 1 < R else float(t[b]))
            data["color"].append(COMPONENT_PALETTE[k % len(COMPONENT_PALETTE)])
            data["label"].append("heavy tail: mean set by a few paths")
            data["component"].append(k + 1)
    return data


def fit_heavy_fraction(result, fit) -> float:
    """Share of the fit window's records where E|ϑ|² is flagged heavy-tailed (NaN if unknown)."""
    flags = getattr(result, "disagreement_heavy_tailed", None)
    if flags is None or fit is None:
        return math.nan
    t = np.asarray(result.t, dtype=float)
    t0, t1 = getattr(fit, "t_start", math.nan), getattr(fit, "t_end", math.nan)
    window = (t >= t0) & (t <= t1)
    if not window.any():
        return math.nan
    return float(np.asarray(flags, dtype=bool)[window].mean())


def rate_text(fit) -> str:
    """A fitted rate with its 95 % interval: "0.998 [0.951, 1.045]"; "—" without a fit."""
    rate = getattr(fit, "rate", math.nan) if fit is not None else math.nan
    if not math.isfinite(rate):
        return "—"
    low = getattr(fit, "rate_low", math.nan)
    high = getattr(fit, "rate_high", math.nan)
    if not (math.isfinite(low) and math.isfinite(high)):
        return f"{rate:.3f}"
    # enough decimals to show the interval's width (two significant digits of it)
    half = (high - low) / 2
    digits = 3 if not half > 0 else min(8, max(3, 1 - math.floor(math.log10(half))))
    return f"{rate:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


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
        u, v = getattr(a, name, None), getattr(b, name, None)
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


# --------------------------------------------------------------------------- summary
def run_summary(result) -> dict:
    """Plain numbers describing how much of the run is behind the plots."""
    total = int(result.scenario.n_paths) if getattr(result, "scenario", None) else 0
    return {
        "n_paths_done": int(result.n_paths_done),
        "n_paths_total": total,
        "n_paths_used": int(result.n_paths_used),
        "n_diverged": int(result.n_diverged),
        "first_divergence_time": result.first_divergence_time,
        "complete": bool(result.complete),
        "cancelled": bool(result.cancelled),
        "elapsed": float(getattr(result, "elapsed", 0.0) or 0.0),
    }


_SUBSCRIPTS = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")


def _sub(k: int) -> str:
    return str(k).translate(_SUBSCRIPTS)
