"""The Sweep tab's grid, its caps and its theory: pure functions that hold no state.

A :class:`Grid` is what the tab's boxes describe (two axes, their values, seeds, the base
scenario); :func:`check_work` holds it against the server's caps. :func:`grid_theory` finds,
per grid point, whether the SARE has a solution (a point without one cannot be simulated, so
``engine.sweep`` would refuse the grid) and Theorem 3.2's γ window. :func:`swept_axes` drops
the axis values where no point has a solution and returns the axes ``engine.sweep`` runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

import engine

__all__ = ["AXES", "Grid", "GridTheory", "axis_values", "check_work", "default_range",
           "grid_theory", "swept_axes"]

#: Scenario fields offered as axes: label, and whether the values are integers.
AXES = {"gamma": ("γ", False), "noise_scale": ("noise scale", False), "mu": ("μ", False),
        "k1": ("k1", False), "k2": ("k2", False), "c0": ("c_i(0)", False),
        "T": ("horizon T", False), "dt": ("step dt", False), "n_paths": ("paths", True)}


@dataclass(frozen=True)
class Grid:
    """The tab's request: ``base`` with ``x_axis`` over ``xs`` and ``y_axis`` over ``ys``."""

    base: engine.Scenario
    x_axis: str
    xs: tuple
    y_axis: str
    ys: tuple
    seeds: int

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.xs), len(self.ys)

    @classmethod
    def build(cls, base: engine.Scenario, seeds: int, *axes: tuple) -> Grid:
        """The grid of two ``(axis, from_text, to_text, count)``; refuses text that is not a
        number naming the box (``"gamma from"``) and a value the Scenario refuses naming the
        field."""
        (xa, *x), (ya, *y) = axes
        grid = cls(base, xa, axis_values(xa, *x), ya, axis_values(ya, *y), seeds)
        for axis, values in ((grid.x_axis, grid.xs), (grid.y_axis, grid.ys)):
            for v in values:  # each value alone: the Scenario's own error names the field
                base.replace(**{axis: v})
        return grid

    def point(self, i: int, j: int) -> engine.Scenario:
        """The scenario of grid point (i, j), with the base's seed (validated)."""
        return self.base.replace(**{self.x_axis: self.xs[i], self.y_axis: self.ys[j]})


def default_range(scenario: engine.Scenario, axis: str) -> tuple[str, str]:
    """(from, to) texts around the scenario's value of ``axis`` (for γ on the undirected
    protocol: 0 to twice the top of Theorem 3.2's window, so that the window is inside)."""
    value = float(np.min(scenario.c0)) if axis == "c0" else float(getattr(scenario, axis))
    if axis == "gamma" and scenario.protocol == "undirected":
        window = engine.check_theorems(scenario).gamma_window
        if window is not None:
            return "0", f"{2 * window[1]:.3g}"
    if axis == "n_paths":
        return str(max(1, int(value) // 2)), str(int(value) * 2)
    if value == 0:
        return "0", "1"
    return f"{value / 2:.3g}", f"{value * 1.5:.3g}"


def axis_values(axis: str, start: str, stop: str, count: int) -> tuple:
    """``count`` evenly spaced values from the texts ``start`` to ``stop`` (integers for an
    integer field, repeated values dropped)."""
    ends = []
    for key, text in (("from", start), ("to", stop)):
        text = text.strip()
        try:
            value = float(text)
        except ValueError:
            raise engine.ScenarioError(f"{axis} {key}", f"cannot read {text[:40]!r} as a "
                                                        f"number") from None
        if not math.isfinite(value):
            raise engine.ScenarioError(f"{axis} {key}", f"must be a finite number, found "
                                                        f"{text!r}")
        ends.append(value)
    values = np.linspace(ends[0], ends[1], count) if count > 1 else np.array(ends[:1])
    if AXES[axis][1]:
        return tuple(dict.fromkeys(int(round(v)) for v in values))
    return tuple(dict.fromkeys(float(f"{v:.12g}") for v in values))


def check_work(grid: Grid, limits, work_used: float) -> int:
    """The grid's work in agent-path-steps (agents × paths × steps summed over cells).

    Raises ScenarioError above ``limits.max_sweep_cells`` and BudgetError above
    ``limits.max_run_work`` for one cell, ``max_sweep_work`` for the sweep, or what is left of
    ``max_sweep_session_work`` after ``work_used``; the message names the field to change
    (``seeds``, ``points``) and a size that fits.
    """
    nx, ny = grid.shape
    n_cells = nx * ny * grid.seeds
    if n_cells > limits.max_sweep_cells:
        most = limits.max_sweep_cells // (nx * ny)
        field, fit = (("seeds", f"{most} seed{'s' * (most > 1)} would fit") if most else
                      ("points", f"{math.isqrt(limits.max_sweep_cells)} points per axis with "
                                 f"1 seed would fit"))
        raise engine.ScenarioError(field, f"the sweep has {n_cells} cells ({nx} × {ny} points "
                                          f"× {grid.seeds} seeds), more than the "
                                          f"{limits.max_sweep_cells} this server allows "
                                          f"(CONSENSUS_MAX_SWEEP_CELLS); {fit}.")
    base = grid.base
    per_point = []
    for x in grid.xs:
        for y in grid.ys:
            f = {grid.x_axis: x, grid.y_axis: y}
            paths, T, dt = (f.get(k, getattr(base, k)) for k in ("n_paths", "T", "dt"))
            per_point.append(base.n_agents * paths * max(1, int(round(T / dt))))
    if max(per_point) > limits.max_run_work:
        i, j = np.unravel_index(int(np.argmax(per_point)), grid.shape)
        engine.check_budget(grid.point(int(i), int(j)), limits.max_run_work)
    needed = sum(per_point) * grid.seeds
    left = limits.max_sweep_session_work - work_used
    cap, name = ((limits.max_sweep_work, "CONSENSUS_MAX_SWEEP_WORK") if
                 limits.max_sweep_work <= left else (left, "CONSENSUS_MAX_SWEEP_SESSION_WORK"))
    if needed <= cap:
        return needed
    seeds_fit = int(cap // sum(per_point))
    if seeds_fit >= 1:
        field, fit = "seeds", f"{seeds_fit} seed{'s' * (seeds_fit > 1)} would fit"
    else:
        side = math.isqrt(max(0, int(cap // (sum(per_point) / len(per_point)))))
        field, fit = "points", (f"{side} × {side} points with 1 seed would fit" if side else
                                "even one cell does not fit: fewer paths or a shorter "
                                "horizon in the explorer")
    what = ("one sweep may use on this server" if name == "CONSENSUS_MAX_SWEEP_WORK" else
            f"this page has left of its {limits.max_sweep_session_work:.3g}")
    raise engine.BudgetError(needed, cap, (
        f"`{field}`: this sweep needs {needed:.3g} agent-path-steps ({nx} × {ny} points × "
        f"{grid.seeds} seeds), more than the {max(cap, 0):.3g} {what} ({name}); {fit}."))


@dataclass(frozen=True)
class GridTheory:
    """Per grid point: ``solvable`` (the SARE has a solution, or the protocol needs none) and
    Theorem 3.2's window ``window_lo`` ≤ γ < ``window_hi`` (NaN without P), shape (nx, ny);
    ``boundaries``: (axis, value) where solvability changes between grid values."""

    solvable: np.ndarray
    window_lo: np.ndarray
    window_hi: np.ndarray
    boundaries: tuple[tuple[str, float], ...]


def _solvable(scenario: engine.Scenario) -> tuple[bool, float]:
    """(the protocol's gains exist, λmax(P) of the SARE or NaN)."""
    try:
        lam = engine.protocol_gains(scenario.replace(protocol="unified")).lambda_max_P
    except engine.SareError:
        lam = math.nan
    if scenario.protocol == "none" or scenario.P is not None:
        return True, lam
    return not math.isnan(lam), lam


def _bisect(grid: Grid, axis: str, lo: float, hi: float, fixed: dict, steps: int = 30) -> float:
    ok_lo = _solvable(grid.base.replace(**fixed, **{axis: lo}))[0]
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        if _solvable(grid.base.replace(**fixed, **{axis: mid}))[0] == ok_lo:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def grid_theory(grid: Grid, cancel=None) -> GridTheory:
    """SARE solvability and Theorem 3.2's γ window at every grid point (a SARE solve each,
    cached by the engine per noise matrix)."""
    nx, ny = grid.shape
    solvable = np.ones((nx, ny), dtype=bool)
    lam = np.full((nx, ny), np.nan)
    for i in range(nx):
        if cancel is not None and cancel.is_set():
            break
        for j in range(ny):
            solvable[i, j], lam[i, j] = _solvable(grid.point(i, j))
    boundaries = []
    for axis, values, rows in ((grid.x_axis, grid.xs, solvable),
                               (grid.y_axis, grid.ys, solvable.T)):
        if AXES[axis][1]:
            continue
        other = grid.y_axis if axis == grid.x_axis else grid.x_axis
        other_values = grid.ys if axis == grid.x_axis else grid.xs
        for k in range(len(values) - 1):
            if rows[k].all() != rows[k + 1].all() and (rows[k].all() or not rows[k].any()) \
                    and (rows[k + 1].all() or not rows[k + 1].any()):
                fixed = {other: other_values[0]}
                boundaries.append((axis, _bisect(grid, axis, values[k], values[k + 1], fixed)))
    with np.errstate(divide="ignore"):
        return GridTheory(solvable, 1.0 / lam, 1.5 / lam, tuple(boundaries))


def swept_axes(grid: Grid, theory: GridTheory) -> tuple[dict, np.ndarray, np.ndarray]:
    """The axes for ``engine.sweep``: the grid less the values at which no point has a SARE
    solution; and the kept indices along x and y.

    Raises ScenarioError when the points without a solution do not fill whole rows or
    columns (the sweep's grid is rectangular), or when no point has one.
    """
    keep_x = np.flatnonzero(theory.solvable.any(axis=1))
    keep_y = np.flatnonzero(theory.solvable.any(axis=0))
    if keep_x.size == 0:
        raise engine.ScenarioError(grid.x_axis, "the SARE has no solution at any point of the "
                                                "grid: no protocol gains exist there")
    inner = theory.solvable[np.ix_(keep_x, keep_y)]
    if not inner.all():
        i, j = np.argwhere(~inner)[0]
        raise engine.ScenarioError(
            grid.y_axis, f"the SARE has no solution at {grid.x_axis} = {grid.xs[keep_x[i]]:g}, "
                         f"{grid.y_axis} = {grid.ys[keep_y[j]]:g} but has one elsewhere in that "
                         f"row and column; narrow the ranges so that the points without a "
                         f"solution fill whole rows or columns")
    axes = {grid.x_axis: [grid.xs[i] for i in keep_x], grid.y_axis: [grid.ys[j] for j in keep_y]}
    return axes, keep_x, keep_y
