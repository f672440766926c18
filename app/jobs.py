"""What runs off the page's thread, and what the state needs to judge a scenario first.

The job factories (simulation, γ comparison, dt check, exact curves) run on the shared pool of
:mod:`app.runner`; ``describe_error`` turns the engine's exceptions into plain language with
the field they concern; ``check_caps`` / ``check_loadable`` are this server's limits (the
engine's Python API has none). No Panel, no Bokeh, no page state here.
"""

from __future__ import annotations

import threading
import time

import numpy as np

import engine
from engine import _checks as engine_checks

from .runner import result_cache
from .serving import LIMITS, Limits

__all__ = ["CHECK_PATHS", "EXACT_MAX_STATES", "INTERACTIVE_WORK", "RunTimeLimit", "check_caps",
           "check_loadable", "check_work", "comparison_job", "describe_error", "exact_applies",
           "exact_job", "check_job", "run_to_end", "simulation_job"]

#: Partial results are sent to the page at most this often (s); the first and the last always.
#: Each delivery repaints several figures, which is what costs time in the browser.
PARTIAL_INTERVAL = 0.4
#: Runs above this many agent-path-steps (about 0.4 s here) run on the engine's
#: background-priority threads, so other sessions' small runs are answered first.
INTERACTIVE_WORK = 5e7

#: Paths the dt check re-runs (``engine.check_step``'s default, as measured in docs/TRUST.md).
CHECK_PATHS = 64
#: Exact curves are computed for stacked states of at most this size (N·n): vec E[XXᵀ] has
#: (N·n)² entries; 60 takes about 0.2 s on 201 times, off the event loop.
EXACT_MAX_STATES = 60
#: Times at which the exact curves are evaluated (they are smooth).
EXACT_POINTS = 201


def check_work(scenario: engine.Scenario, n_paths: int = CHECK_PATHS) -> int:
    """Agent-path-steps ``engine.check_step`` may take at most: the paths at dt and at dt/2
    (three runs' worth), and smaller steps while they fail, within the engine's work bound."""
    return engine_checks.check_work(scenario, n_paths)


def exact_applies(scenario: engine.Scenario | None) -> bool:
    """Whether the page asks ``engine.exact_second_moment`` for this scenario (a linear closed
    loop is possible and the stacked state is small); the engine decides the rest (Γ = 0)."""
    return (scenario is not None and scenario.protocol in ("none", "undirected")
            and scenario.n_agents * scenario.n_states <= EXACT_MAX_STATES)


class RunTimeLimit(engine.EngineError):
    """A run was stopped by the server's time limit."""


def check_caps(scenario: engine.Scenario, limits: Limits = LIMITS) -> None:
    """Raise ``ScenarioError`` (naming the field) for what this server does not take: more
    agents or sample paths than the operator allows. The engine's API has no such caps."""
    if scenario.n_agents > limits.max_agents:
        raise engine.ScenarioError(
            "adjacency", f"has {scenario.n_agents:,} agents; this server takes graphs of at most "
                         f"{limits.max_agents:,} agents (the engine's Python API and command line "
                         "have no such limit)")
    if scenario.n_sample_paths > limits.max_sample_paths:
        raise engine.ScenarioError(
            "n_sample_paths", f"asks for {scenario.n_sample_paths:,} full sample paths; this "
                              f"server keeps at most {limits.max_sample_paths}")


def check_loadable(scenario: engine.Scenario, limits: Limits = LIMITS) -> None:
    """What a link or an upload must pass to be loaded at all (whole, or not at all)."""
    check_caps(scenario, limits)
    engine.check_budget(scenario, limits.max_run_work)


def describe_error(exc: BaseException) -> tuple[str | None, str]:
    """``(field, plain-language message)`` for an exception raised by the engine."""
    if isinstance(exc, engine.ScenarioError):
        text = str(exc)
        prefix = f"`{exc.field}`: "
        if text.startswith(prefix):
            text = text[len(prefix):]
        return exc.field, text
    if isinstance(exc, engine.SareError):
        return None, (
            "The agent dynamics (A, B, noise·C) are not mean-square stabilizable: the SARE "
            "AᵀP + PA − PBBᵀP + CᵀPC + I = 0 has no positive definite solution, so the "
            f"protocol's gains K and Γ cannot be designed. ({exc}) Try a weaker noise "
            "intensity, a more stable A, or a B that actuates the noisy states."
        )
    if isinstance(exc, engine.GraphError):
        return "adjacency", f"The communication graph is not valid: {exc}"
    if isinstance(exc, engine.BudgetError):
        return None, (f"Too large for this server: {exc}. The limit per run is set by the "
                      "server's operator (CONSENSUS_MAX_RUN_WORK).")
    if isinstance(exc, RunTimeLimit):
        return None, str(exc)
    if isinstance(exc, engine.EngineError):
        return None, f"The engine refused this scenario: {exc}"
    return None, f"The simulation failed unexpectedly ({type(exc).__name__}: {exc})."


def run_to_end(scenario, cancel, emit=None, owner=None, interval: float = PARTIAL_INTERVAL,
               first: bool = True):
    """Run (or fetch from the cache) one scenario; ``emit`` the first (unless ``first`` is
    False: a coarse picture is already up), some partial and the final result (partials no
    more often than every ``interval`` seconds: each one repaints the plots).

    Large runs take the engine's background-priority threads; a run still going after the
    server's time limit is stopped (its last partial result is emitted) with ``RunTimeLimit``.
    """
    cached = result_cache.get(scenario, owner)
    if cached is not None:
        if emit is not None:
            emit(cached)
        return cached
    last = None
    last_emit = None if first else time.monotonic()
    timed_out = threading.Event()

    def time_up() -> None:
        timed_out.set()
        cancel.set()

    timer = threading.Timer(LIMITS.max_run_seconds, time_up)
    timer.daemon = True
    timer.start()
    priority = "background" if engine.work(scenario) > INTERACTIVE_WORK else "normal"
    try:
        for partial in engine.simulate_iter(scenario, cancel=cancel, priority=priority,
                                            max_work=LIMITS.max_run_work):
            last = partial
            now = time.monotonic()
            final = partial.complete or partial.cancelled
            if emit is not None and (final or last_emit is None or now - last_emit >= interval):
                emit(partial)
                last_emit = now
    finally:
        timer.cancel()
    if timed_out.is_set():
        done = last.n_paths_done if last is not None else 0
        raise RunTimeLimit(f"Stopped after {LIMITS.max_run_seconds:g} s, this server's time "
                           f"limit per run (CONSENSUS_MAX_RUN_SECONDS): {done:,} of "
                           f"{scenario.n_paths:,} paths were finished. Use fewer paths or a "
                           "shorter horizon.")
    if last is not None and last.complete and not last.cancelled:
        result_cache.put(scenario, last, owner)
    return last


#: How long the full run waits for the coarse picture to be drawn at most (s).
COARSE_WAIT = 0.5


def simulation_job(scenario, owner=None, coarse=None, drawn=None):
    """Run ``scenario``; with ``coarse`` (its first paths), that first, for a quick picture,
    and (``drawn``, an Event) the full run only once the page has sent it: the full run's
    threads would otherwise compete with the page's event loop while it sends the picture."""
    def job(cancel, emit):
        if coarse is not None and result_cache.get(scenario, owner) is None:
            run_to_end(coarse, cancel, emit, owner)
            if drawn is not None:
                drawn.wait(COARSE_WAIT)
            if cancel.is_set():
                return
            run_to_end(scenario, cancel, emit, owner, first=False)
            return
        run_to_end(scenario, cancel, emit, owner)
    return job


def comparison_job(scenario, gammas, owner=None, base=None):
    """Run ``scenario`` at each γ; emits ``(results, fits, fraction done, base)``."""
    def job(cancel, emit):
        results, fits = {}, {}
        for j, g in enumerate(gammas):
            if cancel.is_set():
                return
            res = run_to_end(scenario.replace(gamma=g), cancel, owner=owner)
            if res is None or cancel.is_set():
                return
            results[g] = res
            try:
                fits[g] = engine.fit_rate(res)
            except Exception:  # too short / all diverged: no fit, curve still shown
                fits[g] = None
            emit((dict(results), dict(fits), (j + 1) / len(gammas), base))
    return job


def check_job(scenario):
    def job(cancel, emit):
        if cancel.is_set():
            return
        # not cancellable inside; small (CHECK_PATHS paths), and a stale result is dropped
        emit((scenario, engine.check_step(scenario, n_paths=CHECK_PATHS)))
    return job


def exact_job(scenario):
    def job(cancel, emit):
        if cancel.is_set():
            return
        horizon = scenario.n_steps * scenario.dt
        t = np.linspace(0.0, horizon, EXACT_POINTS)
        values = engine.exact_second_moment(scenario, t, quantity="component_error")
        emit({"scenario": scenario, "t": t, "component_error": values})
    return job


