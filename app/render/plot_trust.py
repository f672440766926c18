"""Source data for the trust read-outs (docs/TRUST.md): the 95 % intervals of the means, the
heavy-tail findings and their note, the median as the main curve, the exact curves of linear
closed loops and the fitted rates' text. Pure functions, as :mod:`app.render.plots`."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from app.render.plots import (
    COMPONENT_PALETTE,
    _band_patch,
    _clean,
    _sub,
    agent_color,
    empty_band,
    empty_lines,
    error_totals,
)

__all__ = [
    "CI_LABEL",
    "HEAVY_MIN_FRACTION",
    "HeavyTail",
    "error_ci_bands",
    "error_main_lines",
    "error_mean_lines",
    "exact_error_lines",
    "fit_heavy_fraction",
    "gain_ci_bands",
    "heavy_stretches",
    "heavy_tail_note",
    "heavy_tails",
    "rate_text",
]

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
    ci = result.component_error_ci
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
    ci = result.mean_gain_ci
    if ci is None or np.ndim(ci) != 3 or np.shape(ci)[0] != 2:
        return empty_band()
    ci = np.asarray(ci, dtype=float)
    return _ci_patches(np.asarray(result.t, dtype=float), ci,
                       range(min(ci.shape[2], max_agents)), agent_color,
                       lambda i: CI_LABEL, log=False)


def _median_row(result) -> int:
    levels = list(result.quantile_levels)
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
    comp = result.component_heavy_tailed
    if comp is not None and np.ndim(comp) == 2:
        share = np.asarray(result.component_top_share, dtype=float)
        alpha = np.asarray(result.component_tail_index, dtype=float)
        for k in range(np.shape(comp)[1]):
            out.append((f"Σᵢ(xᵢ{_sub(k + 1)} − x₀{_sub(k + 1)})²", k,
                        np.asarray(comp[:, k], dtype=bool), share[:, k], alpha[:, k]))
    dis = result.disagreement_heavy_tailed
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
    flags = result.disagreement_heavy_tailed
    if flags is None or fit is None:
        return math.nan
    t = np.asarray(result.t, dtype=float)
    t0, t1 = fit.t_start, fit.t_end
    window = (t >= t0) & (t <= t1)
    if not window.any():
        return math.nan
    return float(np.asarray(flags, dtype=bool)[window].mean())


def rate_text(fit) -> str:
    """A fitted rate with its 95 % interval: "0.998 [0.951, 1.045]"; "—" without a fit."""
    rate = fit.rate if fit is not None else math.nan
    if not math.isfinite(rate):
        return "—"
    low, high = fit.rate_low, fit.rate_high
    if not (math.isfinite(low) and math.isfinite(high)):
        return f"{rate:.3f}"
    # enough decimals to show the interval's width (two significant digits of it)
    half = (high - low) / 2
    digits = 3 if not half > 0 else min(8, max(3, 1 - math.floor(math.log10(half))))
    return f"{rate:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"
