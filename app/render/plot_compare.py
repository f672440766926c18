"""The γ comparison's source data: the curves per γ, their fitted lines, and the curves seen
relative to the first γ. Pure functions, no Panel, no Bokeh models.

When the compared curves span ten or more decades, a factor of 2 between two γ values is a
hair's width on the log axis. The relative view divides every curve by the curve of the
first (smallest) γ of the comparison, so the first γ's own curve is the flat line 1 and a
factor of 2 is a visible step on a log axis centred on 1.

Everything here takes engine objects (or plain arrays) and returns plain ``dict`` columns or
arrays, like :mod:`app.render.plots`; ``app.components.comparison_panel`` assigns them to the
figure's sources.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from app.render import plots

__all__ = [
    "MIN_HALF_DECADES",
    "VIEWS",
    "comparison_fit_lines",
    "comparison_lines",
    "comparison_quantity",
    "darken",
    "fit_lines",
    "quantity_label",
    "ratio_curve",
    "ratio_label",
    "reference_gamma",
    "relative_bounds",
    "relative_lines",
    "view_options",
]

#: The views of the comparison: the curves as they are, or each divided by the first γ's.
VIEWS = ("as_is", "relative")

#: The relative view shows at least 10^±0.1 (0.79 … 1.26) around 1: curves that agree to a
#: few per cent are drawn as the flat lines they are, not as magnified noise.
MIN_HALF_DECADES = 0.1

#: How much darker the fitted lines are than their curves (0 = the same colour, 1 = black).
FIT_DARKEN = 0.45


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
    data = plots.empty_lines(("gamma", "rate", "paths"))
    fits = fits or {}
    for j, g in enumerate(sorted(results)):
        res = results[g]
        t = np.asarray(res.t, dtype=float)
        fit = fits.get(g)
        rate = fit.rate if fit is not None else None
        rate_txt = (f", fitted rate {rate:.3f}" if rate is not None and math.isfinite(rate)
                    else "")
        data["xs"].append(t)
        data["ys"].append(plots._clean(comparison_quantity(res, component), log=True))
        data["color"].append(plots.GAMMA_PALETTE[j % len(plots.GAMMA_PALETTE)])
        data["label"].append(f"γ = {g:g}{rate_txt}")
        data["gamma"].append(float(g))
        data["rate"].append(float(rate) if rate is not None else math.nan)
        data["paths"].append(int(res.n_paths_used))
    return data


def comparison_fit_lines(results: Mapping[float, object], fits: Mapping[float, object]) -> dict:
    """Dashed fitted lines exp(intercept − rate·t) over each fit window."""
    data = plots.empty_lines(("gamma",))
    for j, g in enumerate(sorted(results)):
        fit = fits.get(g)
        if fit is None:
            continue
        rate, intercept, t0, t1 = fit.rate, fit.intercept, fit.t_start, fit.t_end
        if None in (rate, intercept, t0, t1) or not all(
            math.isfinite(v) for v in (rate, intercept, t0, t1)
        ):
            continue
        tt = np.linspace(t0, t1, 30)
        data["xs"].append(tt)
        data["ys"].append(plots._clean(np.exp(intercept - rate * tt), log=True))
        data["color"].append(plots.GAMMA_PALETTE[j % len(plots.GAMMA_PALETTE)])
        data["label"].append(f"fit γ = {g:g}")
        data["gamma"].append(float(g))
    return data


def ratio_curve(y, reference, t=None, t_reference=None) -> np.ndarray:
    """``y / reference`` as floats, NaN wherever it cannot be drawn on a log axis.

    Parameters
    ----------
    y, reference : array_like, shape (R,) and (R_ref,)
        The curve and the reference curve (values ≥ 0: mean squares).
    t, t_reference : array_like, optional
        Their time grids; needed only when they differ, then the reference is interpolated
        (linearly, in log space) onto ``t`` and is NaN outside its own grid.

    Returns
    -------
    numpy.ndarray, shape (R,)
        The ratio; NaN where the reference is 0, negative or not finite, where ``y`` is not
        finite, and where the ratio is 0 (a log axis cannot draw it). Never ±inf.
    """
    y = np.array(y, dtype=float)
    ref = np.array(reference, dtype=float)
    if ref.shape != y.shape:
        if t is None or t_reference is None:
            raise ValueError(f"`reference` has shape {ref.shape} but `y` has {y.shape}; "
                             "pass both time grids to interpolate it")
        tr = np.asarray(t_reference, dtype=float)
        good = np.isfinite(ref) & (ref > 0)
        log_ref = np.full_like(ref, np.nan)
        log_ref[good] = np.log(ref[good])
        ref = np.exp(np.interp(np.asarray(t, dtype=float), tr, log_ref,
                               left=np.nan, right=np.nan))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        out = y / ref
    bad = ~np.isfinite(ref) | (ref <= 0) | ~np.isfinite(out) | (out <= 0)
    out[bad] = np.nan
    return out


def reference_gamma(results: Mapping[float, object], gammas=()) -> float | None:
    """The γ every curve is divided by: the smallest γ of the results, else of ``gammas``."""
    pool = list(results) or list(gammas)
    return float(min(pool)) if pool else None


def view_options(reference: float | None) -> dict:
    """Labels -> values of the view switch: ``{"as is": "as_is", "relative to γ = 0": ...}``."""
    ref = "the first γ" if reference is None else f"γ = {reference:g}"
    return {"as is": "as_is", f"relative to {ref}": "relative"}


def quantity_label(component: int | None) -> str:
    """The compared quantity: ``E|ϑ|²`` or ``Σᵢ E|xᵢₖ − x₀ₖ|²``."""
    if component is None:
        return "E|ϑ|²"
    s = plots._sub(component + 1)
    return f"Σᵢ E|xᵢ{s} − x₀{s}|²"


def ratio_label(component: int | None, reference: float | None) -> str:
    """The relative view's axis label: ``E|ϑ|²(γ) / E|ϑ|²(γ = 0)``, or for a component (a
    longer name, said once to fit the axis) ``Σᵢ E|xᵢ₁ − x₀₁|²(γ) / (γ = 0)``."""
    q = quantity_label(component)
    ref = "first γ" if reference is None else f"γ = {reference:g}"
    return f"{q}(γ) / {q}({ref})" if component is None else f"{q}(γ) / ({ref})"


def relative_lines(results: Mapping[float, object], fits: Mapping[float, object] | None = None,
                   component: int | None = None) -> dict:
    """The columns of :func:`comparison_lines`, each curve divided by the
    first γ's.

    The reference (smallest γ) is the flat line 1 where it can be divided by, its label says
    it is the reference; the others are :func:`ratio_curve` of their quantity and the
    reference's (:func:`comparison_quantity`).
    """
    data = comparison_lines(results, fits, component)
    if not results:
        return data
    g0 = min(results)
    ref = results[g0]
    ref_y = comparison_quantity(ref, component)
    ref_t = np.asarray(ref.t, dtype=float)
    ys, labels = [], []
    for g, label in zip(sorted(results), data["label"], strict=True):
        res = results[g]
        ys.append(ratio_curve(comparison_quantity(res, component), ref_y,
                              np.asarray(res.t, dtype=float), ref_t))
        labels.append(f"{label} (reference)" if g == g0 else label)
    data["ys"], data["label"] = ys, labels
    return data


def relative_bounds(lines: Mapping, min_half_decades: float = MIN_HALF_DECADES) -> dict:
    """Two points ``y = 10^∓h`` that centre a log axis on 1 around every drawable ratio.

    ``h`` is the largest |log10 ratio| of ``lines["ys"]`` (at least ``min_half_decades``);
    the x column is the lines' first time (the points are never drawn, only ranged on).
    """
    h = float(min_half_decades)
    x0 = 0.0
    for xs, ys in zip(lines.get("xs", []), lines.get("ys", []), strict=True):
        y = np.asarray(ys, dtype=float)
        good = np.isfinite(y) & (y > 0)
        if good.any():
            h = max(h, float(np.max(np.abs(np.log10(y[good])))))
        if len(xs):
            x0 = float(np.asarray(xs, dtype=float)[0])
    return {"x": [x0, x0], "y": [10.0 ** -h, 10.0 ** h]}


def darken(color: str, amount: float = FIT_DARKEN) -> str:
    """``#rrggbb`` moved ``amount`` of the way to black (anything else is returned as is)."""
    c = color.lstrip("#")
    if len(c) != 6:
        return color
    try:
        rgb = [int(c[i:i + 2], 16) for i in (0, 2, 4)]
    except ValueError:
        return color
    scale = 1.0 - min(max(float(amount), 0.0), 1.0)
    return "#" + "".join(f"{int(math.floor(v * scale + 0.5)):02x}" for v in rgb)


def fit_lines(results: Mapping[float, object], fits: Mapping[float, object]) -> dict:
    """:func:`comparison_fit_lines` in a darker shade of each γ's colour.

    A fitted line lies on the curve it fits: in the curve's own colour it disappears under
    it; a darker dash over the lighter curve is seen and still says which γ it belongs to.
    """
    data = comparison_fit_lines(results, fits)
    data["color"] = [darken(c) for c in data["color"]]
    return data
