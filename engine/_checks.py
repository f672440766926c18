"""Is the time step small enough? :func:`check_step` re-runs paths at dt/2 on the same noise.

The run at dt draws two normals per step from each path's stream and uses
ΔW = √(dt/2)(z_1 + z_2) (``substeps=2`` of :func:`engine._kernels.simulate_batch`); the run at
dt/2 uses √(dt/2) z_1 and √(dt/2) z_2 on its two half steps. The coarse increments are thus
exactly the pairwise sums of the fine ones: both runs follow the same Brownian paths, and what
differs is the discretisation alone (no Monte Carlo noise in the difference). For a scheme of
strong order p the difference shrinks like dt^p, and the error of the run at dt is about
difference / (1 − 2^−p) (Richardson).
"""

from __future__ import annotations

import collections
import importlib
import math
from dataclasses import dataclass

import numpy as np

from .errors import EngineError
from .scenario import Scenario
from .schemes import SCHEMES

#: Records compared (at most), and the cap on paths × records × N × n kept for the comparison.
CHECK_RECORDS = 100
CHECK_MAX_FLOATS = 4_000_000
#: Schemes that blow up at large steps on stiff drift, and the one to suggest instead.
EXPLICIT_SCHEMES = ("euler", "milstein", "tamed")
ROBUST_SCHEME = "implicit"


@dataclass(frozen=True, eq=False)
class StepCheck:
    """What changes when the time step is halved on the same Brownian paths.

    Attributes
    ----------
    ok : bool  no path diverges at dt or dt/2 and every relative difference is ≤ ``rtol``.
    message : str  one line: "dt looks fine (…)" or "dt is too large (…): try …".
    dt, scheme, n_paths, rtol : the step checked, its scheme, the paths re-run, the tolerance.
    t : (R,)  common record times.
    state_difference : (R,)  RMS over paths of ‖x_dt(t) − x_dt/2(t)‖ (all agents and states).
    state_scale : (R,)  RMS over paths of ‖x_dt/2(t)‖.
    gain_difference, gain_scale : (R,)  the same for the gains c = (c_1, …, c_N).
    disagreement_change : (R,)  |E_dt|ϑ|² − E_dt/2|ϑ|²| / E_dt/2|ϑ|² over the same paths.
    gain_change : (R,)  largest over agents of |E_dt c_i − E_dt/2 c_i| / E_dt/2 c_i.
    relative_state_difference, relative_gain_difference : float  largest over t of the
        difference over the scale (strong, path by path).
    curve_change : float  largest over t of the two ensemble curves' changes.
    n_diverged_coarse, n_diverged_fine : int  paths that diverged at dt and at dt/2 (left out
        of the comparisons).
    suggested_dt : float or None  a step expected to pass (None when ok).
    suggested_scheme : str or None  a scheme to try instead (None when none is needed).
    """

    ok: bool
    message: str
    dt: float
    scheme: str
    n_paths: int
    rtol: float
    t: np.ndarray
    state_difference: np.ndarray
    state_scale: np.ndarray
    gain_difference: np.ndarray
    gain_scale: np.ndarray
    disagreement_change: np.ndarray
    gain_change: np.ndarray
    relative_state_difference: float
    relative_gain_difference: float
    curve_change: float
    n_diverged_coarse: int
    n_diverged_fine: int
    suggested_dt: float | None
    suggested_scheme: str | None

    @property
    def difference(self) -> float:
        """The largest of the relative differences the verdict compares with ``rtol``."""
        return max(self.relative_state_difference, self.relative_gain_difference,
                   self.curve_change)


def _run(scenario: Scenario, substeps: int, n_sample: int):
    simulate_module = importlib.import_module("engine.simulate")
    flag = np.zeros(1, dtype=np.uint8)
    results = simulate_module._simulate_iter(scenario, None, None, False, flag, "normal",
                                             substeps=substeps, n_sample=n_sample,
                                             every_batch=False)
    return collections.deque(results, maxlen=1)[0]


def _largest_ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """num/den, 0 where both are 0, inf where only den is."""
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(den > 0.0, num / np.where(den > 0.0, den, 1.0),
                         np.where(num > 0.0, np.inf, 0.0))
    return ratio


def _round_down(value: float) -> float:
    """``value`` rounded down to one significant digit (3.7e-4 -> 3e-4)."""
    exponent = math.floor(math.log10(value))
    return math.floor(value / 10.0 ** exponent) * 10.0 ** exponent


def check_step(scenario: Scenario, *, n_paths: int = 64, rtol: float = 0.05) -> StepCheck:
    """Re-run ``n_paths`` paths of ``scenario`` at dt and dt/2 on the same Brownian paths.

    Parameters
    ----------
    scenario : Scenario
        The scenario whose ``dt`` and ``scheme`` are checked (its seed, x(0) and noise model
        are kept; paths 0 … n_paths − 1 are re-run, on at most 100 common records).
    n_paths : int
        Paths re-run (≥ 2); the cost is about 3 × n_paths / scenario.n_paths of the run.
    rtol : float
        Largest relative difference accepted (default 5 %): path by path for the states and
        gains (RMS difference over RMS size at each record), and for the ensemble curves
        E|ϑ|² and E c_i.

    Returns
    -------
    StepCheck
        ``ok`` is False when a path diverges at either step or a difference exceeds ``rtol``;
        the message then suggests the implicit scheme (explicit schemes with divergences) and
        a dt expected to pass, dt · (rtol / (2 · difference))^(1/p) with p the scheme's strong
        order (at most dt/2, one significant digit). It is conservative where the difference
        is set by the gains' ODE in a deterministic transient, which converges at order 1.
    """
    if int(n_paths) != n_paths or n_paths < 2:
        raise EngineError(f"`n_paths` must be an integer ≥ 2, found {n_paths!r}")
    if not (0.0 < rtol < 1.0):
        raise EngineError(f"`rtol` must be in (0, 1), found {rtol!r}")
    n_paths = int(n_paths)
    steps = scenario.n_steps
    N, n = scenario.n_agents, scenario.n_states
    records = max(2, min(CHECK_RECORDS, CHECK_MAX_FLOATS // (n_paths * N * (n + 1))))
    every = max(1, steps // (records - 1))
    horizon = steps * scenario.dt
    coarse = scenario.replace(T=horizon, n_paths=n_paths, record_every=every, n_sample_paths=0)
    fine = coarse.replace(dt=scenario.dt / 2, record_every=2 * every)
    if fine.n_steps != 2 * steps:  # pragma: no cover - guarded by T = steps · dt
        raise EngineError("the halved step does not give twice the steps")
    at_dt = _run(coarse, 2, n_paths)
    at_half = _run(fine, 1, n_paths)
    bad_coarse = np.isin(np.arange(n_paths), at_dt.diverged_paths)
    bad_fine = np.isin(np.arange(n_paths), at_half.diverged_paths)
    keep = ~(bad_coarse | bad_fine)
    xc, xf = at_dt.sample_x[keep], at_half.sample_x[keep]
    cc, cf = at_dt.sample_gain[keep], at_half.sample_gain[keep]
    R = at_dt.t.size
    if keep.any():
        state_difference = np.sqrt(((xc - xf) ** 2).sum(axis=(2, 3)).mean(axis=0))
        state_scale = np.sqrt((xf ** 2).sum(axis=(2, 3)).mean(axis=0))
        gain_difference = np.sqrt(((cc - cf) ** 2).sum(axis=2).mean(axis=0))
        gain_scale = np.sqrt((cf ** 2).sum(axis=2).mean(axis=0))

        def disagreement(x):
            return ((x - x.mean(axis=2, keepdims=True)) ** 2).sum(axis=(2, 3)).mean(axis=0)

        dc, df = disagreement(xc), disagreement(xf)
        disagreement_change = _largest_ratio(np.abs(dc - df), df)
        gain_change = _largest_ratio(np.abs(cc.mean(axis=0) - cf.mean(axis=0)),
                                     np.abs(cf.mean(axis=0))).max(axis=1)
    else:
        state_difference = state_scale = gain_difference = gain_scale = np.full(R, np.nan)
        disagreement_change = gain_change = np.full(R, np.nan)
    relative_state = float(np.nanmax(_largest_ratio(state_difference, state_scale),
                                     initial=0.0))
    relative_gain = float(np.nanmax(_largest_ratio(gain_difference, gain_scale), initial=0.0))
    curve = float(max(np.nanmax(disagreement_change, initial=0.0),
                      np.nanmax(gain_change, initial=0.0)))
    n_bad_coarse, n_bad_fine = int(bad_coarse.sum()), int(bad_fine.sum())
    worst = max(relative_state, relative_gain, curve)
    diverged = n_bad_coarse + n_bad_fine > 0
    ok = not diverged and worst <= rtol
    dt = scenario.dt
    order = SCHEMES[scenario.scheme].strong_order
    suggested_dt = suggested_scheme = None
    if ok:
        message = (f"dt looks fine (difference {worst:.2%} between dt = {dt:g} and dt/2 on "
                   f"{n_paths} paths, below {rtol:.0%})")
    else:
        if diverged and scenario.scheme in EXPLICIT_SCHEMES:
            suggested_scheme = ROBUST_SCHEME
        if math.isfinite(worst) and worst > rtol:
            suggested_dt = _round_down(min(dt / 2, dt * (rtol / (2 * worst)) ** (1 / order)))
        else:
            suggested_dt = _round_down(dt / 2)
        found = []
        if math.isfinite(worst) and keep.any():
            found.append(f"difference {worst:.1%} between dt = {dt:g} and dt/2")
        if diverged:
            found.append(f"{n_bad_coarse} of {n_paths} paths diverge at dt, {n_bad_fine} at "
                         f"dt/2")
        tries = []
        if suggested_scheme:
            tries.append(f"scheme '{suggested_scheme}'")
        if suggested_dt:
            tries.append(f"dt ≤ {suggested_dt:.1g}")
        if scenario.scheme == "euler" and not diverged and np.any(scenario.noise_matrix):
            tries.append("scheme 'milstein' (strong order 1)")
        message = f"dt is too large ({'; '.join(found)}): try {' or '.join(tries)}"
    return StepCheck(
        ok=ok, message=message, dt=dt, scheme=scenario.scheme, n_paths=n_paths, rtol=rtol,
        t=at_dt.t.copy(), state_difference=state_difference, state_scale=state_scale,
        gain_difference=gain_difference, gain_scale=gain_scale,
        disagreement_change=disagreement_change, gain_change=gain_change,
        relative_state_difference=relative_state, relative_gain_difference=relative_gain,
        curve_change=curve, n_diverged_coarse=n_bad_coarse, n_diverged_fine=n_bad_fine,
        suggested_dt=suggested_dt, suggested_scheme=suggested_scheme,
    )
