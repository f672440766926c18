"""Is the time step small enough? :func:`check_step` estimates the run's error from dt and dt/2.

The run at dt draws two normals per step from each path's stream and uses
ΔW = √(dt/2)(z_1 + z_2) (``substeps=2`` of :func:`engine.kernels.batch.simulate_batch`); the run at
dt/2 uses √(dt/2) z_1 and √(dt/2) z_2 on its two half steps. The coarse increments are thus
exactly the pairwise sums of the fine ones: both runs follow the same Brownian paths, and what
differs is the discretisation, up to the Monte Carlo noise of the paths' own differences.

The mean curves E|ϑ|² and E c_i have a weak error e(h) ≈ k·h^p (p the weak order, 1 for every
scheme of the engine), so their change between dt and dt/2, d = e(dt) − e(dt/2), gives
Richardson's estimate e(dt) ≈ d·2^p/(2^p − 1), here 2d. Its Monte Carlo standard error comes
from the spread of the per-path differences (paired: the same paths at both steps). The verdict
compares estimate + 2 standard errors with the tolerance; a failing step is followed by smaller
ones (from the weak order, one significant digit) until one passes or the work bound is spent.
"""

from __future__ import annotations

import collections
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
#: Weak order of each scheme's mean curves (Kloeden & Platen, *Numerical Solution of SDEs*,
#: Springer 1992, §14.1 and §12.2: Euler–Maruyama, Milstein and drift-implicit Euler have weak
#: order 1; taming changes the drift by O(h²) per step). Schemes not listed are taken as order 1.
WEAK_ORDER = {"euler": 1.0, "milstein": 1.0, "tamed": 1.0, "implicit": 1.0}
#: Standard errors added to the estimate before it is compared with the tolerance.
MC_MARGIN = 2.0
#: Steps checked at most (dt and smaller ones), and the work of all of them together at most
#: this many times the work of checking dt alone.
MAX_STEPS_TRIED = 5
WORK_FACTOR = 16
#: A smaller step is aimed at this share of the tolerance (the estimate is itself uncertain),
#: and is at most this many times smaller than the step before it.
AIM = 0.5
MAX_DROP = 10.0


@dataclass(frozen=True)
class StepTrial:
    """One step checked against its half: the estimated relative weak error of the mean curves
    (largest over records and curves, with its Monte Carlo standard error, NaN where every
    path diverged), the estimate + MC_MARGIN standard errors that the verdict reads, the
    diverged paths at the step and its half, and whether it passed."""

    dt: float
    weak_error: float
    weak_error_se: float
    weak_error_bound: float
    n_diverged_coarse: int
    n_diverged_fine: int
    passed: bool


@dataclass(frozen=True, eq=False)
class StepCheck:
    """The estimated error of a run at its time step, from the same Brownian paths at dt/2.

    Attributes
    ----------
    ok : bool  no path diverges at dt or dt/2 and the estimated weak error of the mean curves
        plus two Monte Carlo standard errors is ≤ ``rtol``.
    message : str  one line: "dt looks fine (…)", "dt may be too large (…)" (the estimate is
        below ``rtol`` but not by two standard errors), "dt is too large (…)" or, where a mean
        curve is 0 at dt/2 only, "dt could not be checked (…)", then what to try.
    dt, scheme, n_paths, rtol : the step checked, its scheme, the paths re-run, the tolerance.
    weak_order, strong_order : float  the scheme's orders used for the estimates.
    t : (R,)  common record times of the check of dt.
    disagreement_error, disagreement_error_se : (R,)  Richardson estimate of the relative weak
        error (E_dt|ϑ|² − E|ϑ|²)/E|ϑ|² of the run at dt, and its Monte Carlo standard error.
    gain_error, gain_error_se : (R,)  the same for the mean gains E c_i, at each record for the
        agent whose estimate + 2 standard errors is largest.
    weak_error, weak_error_se : float  the largest |estimate| over records and curves, and its
        standard error; weak_error_bound : float  the largest |estimate| + 2 standard errors.
    path_error : float  Richardson estimate of the paths' own (strong) relative error,
        relative_state_difference / (1 − 2^−p), p the strong order; reported, not judged.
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
    tried : tuple of StepTrial  every step checked, dt first, then smaller ones while they fail.
    suggested_dt : float or None  None when ok; else the largest tried step that passed, or,
        when none did, a step below every tried one expected to pass (not checked).
    suggested_dt_checked : bool  whether ``suggested_dt`` passed a check itself.
    suggested_scheme : str or None  a scheme to try instead (None when none is needed).
    """

    ok: bool
    message: str
    dt: float
    scheme: str
    n_paths: int
    rtol: float
    weak_order: float
    strong_order: float
    t: np.ndarray
    disagreement_error: np.ndarray
    disagreement_error_se: np.ndarray
    gain_error: np.ndarray
    gain_error_se: np.ndarray
    weak_error: float
    weak_error_se: float
    weak_error_bound: float
    path_error: float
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
    tried: tuple[StepTrial, ...]
    suggested_dt: float | None
    suggested_dt_checked: bool
    suggested_scheme: str | None

    @property
    def difference(self) -> float:
        """The largest raw relative difference between dt and dt/2 (paths and curves); the
        verdict reads ``weak_error_bound`` instead."""
        return max(self.relative_state_difference, self.relative_gain_difference,
                   self.curve_change)


def _run(scenario: Scenario, substeps: int, n_sample: int):
    from . import _simulate as simulate_module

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
    return float(f"{math.floor(value / 10.0 ** exponent + 1e-9)}e{exponent}")


def _relative_change(coarse: np.ndarray, fine: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """r = mean(coarse)/mean(fine) − 1 over paths (axis 0) and its standard error by the delta
    method on the paired values, sd(coarse − (1 + r)·fine)/(√P · mean(fine)); 0 ± 0 where
    both means are 0, NaN where only the fine one is."""
    P = coarse.shape[0]
    mc, mf = coarse.mean(axis=0), fine.mean(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(mf != 0.0, mc / np.where(mf != 0.0, mf, 1.0), np.nan)
        change = np.where((mf == 0.0) & (mc == 0.0), 0.0, ratio - 1.0)
        residual = coarse - np.where(np.isfinite(ratio), ratio, 0.0) * fine
        spread = residual.std(axis=0, ddof=1) if P > 1 else np.zeros_like(mf)
        se = np.where(mf != 0.0, spread / (math.sqrt(P) * np.abs(np.where(mf != 0.0, mf, 1.0))),
                      np.where(mc == 0.0, 0.0, np.nan))
    return change, se


@dataclass
class _Pair:
    """The comparison of one step with its half (see :func:`_compare`)."""

    trial: StepTrial
    t: np.ndarray
    arrays: dict
    floats: dict


def _steps(scenario: Scenario, dt: float) -> int:
    """``scenario.replace(dt=dt).n_steps`` without building (and validating) that scenario:
    its own ``record_every`` may not fit the smaller step."""
    return max(1, int(round(scenario.T / dt)))


def _records(scenario: Scenario, n_paths: int, steps: int) -> int:
    N, n = scenario.n_agents, scenario.n_states
    records = max(2, min(CHECK_RECORDS, CHECK_MAX_FLOATS // (n_paths * N * (n + 1))))
    return max(1, steps // (records - 1))


def _compare(scenario: Scenario, dt: float, n_paths: int, rtol: float, factor: float) -> _Pair:
    """Run ``n_paths`` paths at ``dt`` and dt/2 on the same Brownian paths and estimate the
    run at dt's weak error (Richardson, ``factor`` = 2^p/(2^p − 1))."""
    steps = _steps(scenario, dt)
    every = _records(scenario, n_paths, steps)
    # one replace: the check's own recording, never the user's record_every at a new dt
    coarse = scenario.replace(dt=dt, T=steps * dt, n_paths=n_paths, record_every=every,
                              n_sample_paths=0)
    fine = coarse.replace(dt=dt / 2, record_every=2 * every)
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
    nan = np.full(R, np.nan)
    if keep.sum() >= 2:
        state_difference = np.sqrt(((xc - xf) ** 2).sum(axis=(2, 3)).mean(axis=0))
        state_scale = np.sqrt((xf ** 2).sum(axis=(2, 3)).mean(axis=0))
        gain_difference = np.sqrt(((cc - cf) ** 2).sum(axis=2).mean(axis=0))
        gain_scale = np.sqrt((cf ** 2).sum(axis=2).mean(axis=0))

        def disagreement(x):
            return ((x - x.mean(axis=2, keepdims=True)) ** 2).sum(axis=(2, 3))

        dis_change, dis_se = _relative_change(disagreement(xc), disagreement(xf))
        gain_rel, gain_rel_se = _relative_change(cc, cf)               # (R, N)
        worst_agent = np.argmax(np.nan_to_num(np.abs(gain_rel) + MC_MARGIN * gain_rel_se,
                                              nan=np.inf), axis=1)
        rows = np.arange(R)
        dis_error, dis_error_se = factor * dis_change, factor * dis_se
        gain_error = factor * gain_rel[rows, worst_agent]
        gain_error_se = factor * gain_rel_se[rows, worst_agent]
        disagreement_change = np.abs(dis_change)
        gain_change = np.abs(gain_rel).max(axis=1)
        size = np.abs(np.concatenate([dis_error, gain_error]))
        spread = np.concatenate([dis_error_se, gain_error_se])
        bound = np.nan_to_num(size + MC_MARGIN * spread, nan=np.inf)
        at = int(np.argmax(bound))
        weak, weak_se, weak_bound = float(size[at]), float(spread[at]), float(bound[at])
    else:
        state_difference = state_scale = gain_difference = gain_scale = nan
        disagreement_change = gain_change = nan
        dis_error = dis_error_se = gain_error = gain_error_se = nan
        weak = weak_se = weak_bound = math.nan
    n_bad_coarse, n_bad_fine = int(bad_coarse.sum()), int(bad_fine.sum())
    passed = n_bad_coarse + n_bad_fine == 0 and weak_bound <= rtol
    trial = StepTrial(dt=dt, weak_error=weak, weak_error_se=weak_se, weak_error_bound=weak_bound,
                      n_diverged_coarse=n_bad_coarse, n_diverged_fine=n_bad_fine,
                      passed=bool(passed))
    relative_state = float(np.nanmax(_largest_ratio(state_difference, state_scale),
                                     initial=0.0))
    relative_gain = float(np.nanmax(_largest_ratio(gain_difference, gain_scale), initial=0.0))
    curve = float(max(np.nanmax(disagreement_change, initial=0.0),
                      np.nanmax(gain_change, initial=0.0)))
    arrays = dict(disagreement_error=dis_error, disagreement_error_se=dis_error_se,
                  gain_error=gain_error, gain_error_se=gain_error_se,
                  state_difference=state_difference, state_scale=state_scale,
                  gain_difference=gain_difference, gain_scale=gain_scale,
                  disagreement_change=disagreement_change, gain_change=gain_change)
    floats = dict(relative_state_difference=relative_state, relative_gain_difference=relative_gain,
                  curve_change=curve)
    return _Pair(trial=trial, t=at_dt.t.copy(), arrays=arrays, floats=floats)


def _next_step(trial: StepTrial, rtol: float, order: float) -> float:
    """A step below ``trial.dt`` aimed at AIM·rtol from its estimate (halved where it has none,
    e.g. paths diverged), between a tenth and half of it, rounded down to one significant
    digit (far from the tolerance the error need not follow its order)."""
    target = trial.dt / 2
    bound = trial.weak_error_bound
    if trial.n_diverged_coarse + trial.n_diverged_fine == 0 and math.isfinite(bound) \
            and bound > 0:
        aimed = trial.dt * (AIM * rtol / bound) ** (1.0 / order)
        target = min(target, max(trial.dt / MAX_DROP, aimed))
    return _round_down(target)


def _work(scenario: Scenario, dt: float, n_paths: int) -> float:
    """Agent-path-steps of checking ``dt``: n_paths paths at dt and at dt/2 (3 runs' worth)."""
    return 3.0 * scenario.n_agents * n_paths * _steps(scenario, dt)


def check_work(scenario: Scenario, n_paths: int = 64) -> int:
    """The most agent-path-steps :func:`check_step` can take: WORK_FACTOR times checking dt."""
    return int(WORK_FACTOR * _work(scenario, scenario.dt, n_paths))


def _percent(value: float) -> str:
    return f"{value:.2%}" if value < 0.1 else f"{value:.1%}"


def _describe(trial: StepTrial, n_paths: int) -> str:
    parts = []
    if math.isfinite(trial.weak_error):
        parts.append(f"weak error ≈ {_percent(trial.weak_error)} ± "
                     f"{_percent(trial.weak_error_se)}")
    diverged = trial.n_diverged_coarse + trial.n_diverged_fine
    if not diverged and not math.isfinite(trial.weak_error):
        parts.append("no estimate: a mean curve is 0 at dt/2 but not at dt")
    if diverged:
        parts.append(f"{trial.n_diverged_coarse} of {n_paths} paths diverge at dt = "
                     f"{trial.dt:g}, {trial.n_diverged_fine} at dt/2")
    return "; ".join(parts)


def check_step(scenario: Scenario, *, n_paths: int = 64, rtol: float = 0.05) -> StepCheck:
    """Estimate the error of ``scenario``'s step from ``n_paths`` paths at dt and dt/2.

    Parameters
    ----------
    scenario : Scenario
        The scenario whose ``dt`` and ``scheme`` are checked (its seed, x(0) and noise model
        are kept; paths 0 … n_paths − 1 are re-run, on at most 100 common records).
    n_paths : int
        Paths re-run (≥ 2). Checking dt costs about 3 × n_paths / scenario.n_paths of the run;
        a failing dt is followed by smaller steps, all together at most WORK_FACTOR (16) times
        that (:func:`check_work`).
    rtol : float
        Largest relative weak error of the mean curves E|ϑ|² and E c_i accepted (default 5 %).

    Returns
    -------
    StepCheck
        ``ok`` is True when no path diverges at dt or dt/2 and the Richardson estimate of the
        relative weak error of every mean curve at every record, plus two Monte Carlo standard
        errors, is at most ``rtol``. Otherwise smaller steps are checked in turn (each aimed
        at half the tolerance from the previous estimate and the weak order, at most half the
        previous one, one significant digit; halved where paths diverge), at most
        MAX_STEPS_TRIED (5) steps in all and within the work bound, until one passes: that
        one is ``suggested_dt``. If none does, ``suggested_dt`` is the next step of that
        sequence, below every tried one and not checked (``suggested_dt_checked`` False). The
        implicit scheme is suggested where an explicit scheme's paths diverge.
    """
    if int(n_paths) != n_paths or n_paths < 2:
        raise EngineError(f"`n_paths` must be an integer ≥ 2, found {n_paths!r}")
    if not (0.0 < rtol < 1.0):
        raise EngineError(f"`rtol` must be in (0, 1), found {rtol!r}")
    n_paths = int(n_paths)
    dt = scenario.dt
    weak_order = WEAK_ORDER.get(scenario.scheme, 1.0)
    strong_order = SCHEMES[scenario.scheme].strong_order
    factor = 2.0 ** weak_order / (2.0 ** weak_order - 1.0)
    first = _compare(scenario, dt, n_paths, rtol, factor)
    trials = [first.trial]
    budget = check_work(scenario, n_paths) - _work(scenario, dt, n_paths)
    suggested_dt: float | None = None
    checked = False
    if not first.trial.passed:
        step = _next_step(first.trial, rtol, weak_order)
        while True:
            cost = _work(scenario, step, n_paths)
            if len(trials) >= MAX_STEPS_TRIED or cost > budget:
                suggested_dt = step  # below every tried step: never one just shown to fail
                break
            budget -= cost
            trial = _compare(scenario, step, n_paths, rtol, factor).trial
            trials.append(trial)
            if trial.passed:
                suggested_dt, checked = step, True
                break
            step = _next_step(trial, rtol, weak_order)
    head = first.trial
    ok = head.passed
    diverged = head.n_diverged_coarse + head.n_diverged_fine > 0
    ever_diverged = any(t.n_diverged_coarse + t.n_diverged_fine for t in trials)
    suggested_scheme = (ROBUST_SCHEME if ever_diverged and scenario.scheme in EXPLICIT_SCHEMES
                        else None)
    found = _describe(head, n_paths)
    if ok:
        message = (f"dt looks fine ({found} for the mean curves at dt = {dt:g}, from dt/2 on "
                   f"the same {n_paths} paths; below {rtol:.0%})")
    else:
        if diverged:
            verdict = f"dt is too large ({found})"
        elif not math.isfinite(head.weak_error):
            verdict = f"dt could not be checked ({found})"
        elif head.weak_error > rtol:
            verdict = f"dt is too large ({found}, above {rtol:.0%})"
        else:
            verdict = (f"dt may be too large ({found}: up to "
                       f"{_percent(head.weak_error_bound)} within the Monte Carlo error of "
                       f"{n_paths} paths, above {rtol:.0%})")
        tries = []
        if suggested_scheme:
            tries.append(f"scheme '{suggested_scheme}'")
        if checked:
            last = trials[-1]
            tries.append(f"dt = {suggested_dt:g}, which passes ({_describe(last, n_paths)})")
        else:
            tested = ", ".join(f"{t.dt:g}" for t in trials)
            tries.append(f"dt ≤ {suggested_dt:g} (no tried step passes: {tested}; expected "
                         f"from the weak order {weak_order:g}, not checked)")
        if verdict.startswith("dt may be"):
            tries.append(f"a check with more paths (n_paths = {4 * n_paths})")
        message = f"{verdict}: try {' or '.join(tries)}"
    return StepCheck(
        ok=ok, message=message, dt=dt, scheme=scenario.scheme, n_paths=n_paths, rtol=rtol,
        weak_order=weak_order, strong_order=strong_order, t=first.t,
        weak_error=head.weak_error, weak_error_se=head.weak_error_se,
        weak_error_bound=head.weak_error_bound,
        path_error=first.floats["relative_state_difference"] / (1.0 - 2.0 ** -strong_order),
        n_diverged_coarse=head.n_diverged_coarse, n_diverged_fine=head.n_diverged_fine,
        tried=tuple(trials), suggested_dt=suggested_dt, suggested_dt_checked=checked,
        suggested_scheme=suggested_scheme, **first.arrays, **first.floats,
    )
