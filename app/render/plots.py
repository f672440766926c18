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
from collections.abc import Sequence

import numpy as np

from app.render.plot_health import (  # re-exported: callers read them as plots.*
    ABSURD_FACTOR,
    SampleHealth,
    _drawable,
    _one_path,
    drawable_path,
    drawable_paths,
    same_data,
    same_samples,
    sample_health,
)

__all__ = [
    "ABSURD_FACTOR",
    "AGENT_PALETTE",
    "COMPONENT_PALETTE",
    "GAMMA_PALETTE",
    "agent_bounds",
    "agent_color",
    "SampleHealth",
    "agent_snapshot",
    "drawable_path",
    "drawable_paths",
    "effort_lines",
    "empty_band",
    "empty_lines",
    "empty_points",
    "error_agent_lines",
    "error_bands",
    "gain_bands",
    "gain_mean_lines",
    "gain_sample_lines",
    "parse_gamma_list",
    "rate_guide",
    "relative_state_lines",
    "run_summary",
    "same_data",
    "same_samples",
    "sample_health",
    "y_bounds",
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
    path_index = np.asarray(result.sample_path_index)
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
        low = np.maximum(low, LOG_FLOOR)
        ok &= high > 0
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


# --------------------------------------------------------------------------- axes
def y_bounds(datas: Sequence[dict], log: bool = False,
             pad: float = 0.05) -> tuple[float, float] | None:
    """The y range that fits every finite value of the sources' ``ys`` (lists of lines or
    patches) or ``y`` columns, ``pad`` of its span added on each side (on a log axis in
    decades, and only positive values above :data:`LOG_FLOOR` count); None if there is none.

    Set from the server with the data, so the browser paints an update once: a DataRange1d
    repainted each plot a second time once it had fitted itself to the new data.
    """
    parts = []
    for data in datas:
        cols = data.get("ys", None)
        parts += [np.asarray(c, dtype=float).ravel()
                  for c in (cols if cols is not None else [data.get("y", [])])]
    v = np.concatenate(parts) if parts else np.zeros(0)
    v = v[np.isfinite(v) & (v > 10 * LOG_FLOOR)] if log else v[np.isfinite(v)]
    if not v.size:
        return None
    lo, hi = float(v.min()), float(v.max())
    if log:
        a, b = math.log10(lo), math.log10(hi)
        span = b - a if b > a else 1.0
        return 10.0 ** (a - pad * span), 10.0 ** (b + pad * span)
    span = hi - lo if hi > lo else max(abs(hi), 1.0)
    return lo - pad * span, hi + pad * span


# --------------------------------------------------------------------------- summary
def run_summary(result) -> dict:
    """Plain numbers describing how much of the run is behind the plots."""
    total = int(result.scenario.n_paths)
    return {
        "n_paths_done": int(result.n_paths_done),
        "n_paths_total": total,
        "n_paths_used": int(result.n_paths_used),
        "n_diverged": int(result.n_diverged),
        "first_divergence_time": result.first_divergence_time,
        "complete": bool(result.complete),
        "cancelled": bool(result.cancelled),
        "elapsed": float(result.elapsed),
    }


_SUBSCRIPTS = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")


def _sub(k: int) -> str:
    return str(k).translate(_SUBSCRIPTS)
