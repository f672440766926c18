"""What runs off the page's thread, and what the state needs to judge a scenario first.

The job factories (simulation, γ comparison, dt check, exact curves) run on the shared pool of
:mod:`app.state.runner`; ``describe_error`` turns the engine's exceptions into plain language with
the field they concern; ``check_caps`` / ``check_loadable`` are this server's limits (the
engine's Python API has none). No Panel, no Bokeh, no page state here.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import numpy as np
from numba.core import event as numba_event

import engine
from app.server.serving import LIMITS, Limits
from app.state.runner import result_cache
from app.state.scheduler import PREVIEW_WORK, SCHEDULER
from app.state.warmup import COMPILING, KERNELS

log = logging.getLogger(__name__)

__all__ = ["CHECK_PATHS", "COMPILING", "EXACT_MAX_STATES", "INTERACTIVE_WORK", "KERNELS",
           "RunTimeLimit", "Working", "check_caps", "check_loadable", "check_work",
           "comparison_job", "describe_error", "exact_applies", "exact_job", "check_job",
           "run_to_end", "simulation_job"]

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
    return engine.check_work(scenario, n_paths)


def exact_applies(scenario: engine.Scenario | None) -> bool:
    """Whether the page asks ``engine.exact_second_moment`` for this scenario (a linear closed
    loop is possible and the stacked state is small); the engine decides the rest (Γ = 0)."""
    return (scenario is not None and scenario.protocol in ("none", "undirected")
            and scenario.n_agents * scenario.n_states <= EXACT_MAX_STATES)


class RunTimeLimit(engine.EngineError):
    """A run was stopped by the server's time limit."""


#: A run with nothing new to draw says how long it has been going at least this often (s).
TICK = 1.0


@dataclass(frozen=True)
class Working:
    """What a run is doing while it has no (new) result to draw: ``text`` for the status
    line, ``fraction`` (0–1) for the progress bar or None when unknown."""

    scenario: engine.Scenario
    text: str
    fraction: float | None = None


class _CompileWatch(numba_event.Listener):
    """numba's compile events (a variant the warm-up missed, compiled by whichever thread
    calls it first; the others wait for numba's compiler lock): while any compile is going,
    runs say that they compile rather than just that they run."""

    _lock = threading.Lock()
    active = 0
    since: float | None = None

    def on_start(self, ev) -> None:
        with self._lock:
            if _CompileWatch.active == 0:
                _CompileWatch.since = time.monotonic()
            _CompileWatch.active += 1

    def on_end(self, ev) -> None:
        with self._lock:
            _CompileWatch.active = max(0, _CompileWatch.active - 1)
            if _CompileWatch.active == 0:
                _CompileWatch.since = None

    @classmethod
    def compiling_since(cls) -> float | None:
        """``time.monotonic()`` when the compiles going on began, or None."""
        return cls.since


class _Ticker:
    """While a run has nothing new to draw for :data:`TICK` seconds, ``emit`` a
    :class:`Working` saying how long it has been going (or, while numba compiles anything,
    that the kernels compile), so that a long run is never a silent "Running…"."""

    def __init__(self, scenario, emit):
        self.scenario, self.emit = scenario, emit
        self.start = time.monotonic()
        self.last = self.start
        self.fraction = 0.0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        threading.Thread(target=self._loop, name="run-ticker", daemon=True).start()

    def emitted(self, fraction: float) -> None:
        with self._lock:
            self.last, self.fraction = time.monotonic(), fraction

    def stop(self) -> None:
        with self._lock:
            self._stop.set()

    def _loop(self) -> None:
        while not self._stop.wait(TICK / 4):
            with self._lock:
                now = time.monotonic()
                if self._stop.is_set() or now - self.last < TICK:
                    continue
                self.last = now
                seconds = now - self.start
                compiling = _CompileWatch.compiling_since()
                if compiling is not None:
                    text = f"{COMPILING} {now - compiling:.0f} s"
                    fraction = None
                else:
                    text = (f"Running {self.scenario.n_paths:,} paths… {seconds:.0f} s "
                            f"(this server stops a run at {LIMITS.max_run_seconds:g} s)")
                    fraction = self.fraction
                self.emit(Working(self.scenario, text, fraction))


numba_event.register("numba:compile", _CompileWatch())


def _wait_for_kernels(scenario, cancel, emit) -> None:
    """If the server's warm-up is still going, wait for it, saying so every :data:`TICK`."""
    while KERNELS.pending and not cancel.is_set():
        if emit is not None:
            emit(Working(scenario, KERNELS.text(), KERNELS.fraction()))
        KERNELS.wait(TICK)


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
    if isinstance(exc, engine.GraphError):
        return "adjacency", f"The communication graph is not valid: {exc.reason}"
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
    if isinstance(exc, engine.BudgetError):
        return None, (f"Too large for this server: {exc}. The limit per run is set by the "
                      "server's operator (CONSENSUS_MAX_RUN_WORK).")
    if isinstance(exc, RunTimeLimit):
        return None, str(exc)
    if isinstance(exc, engine.EngineError):
        return None, f"The engine refused this scenario: {exc}"
    return None, f"The simulation failed unexpectedly ({type(exc).__name__}: {exc})."


class _Deadline:
    """The server's time limit of one job (a coarse run and then the full one share it),
    counted from :meth:`start`, once the kernels are ready: it sets the job's cancel flag."""

    def __init__(self, cancel):
        self.cancel = cancel
        self.expired = threading.Event()
        self._timer: threading.Timer | None = None

    def start(self) -> None:
        if self._timer is None:
            self._timer = threading.Timer(LIMITS.max_run_seconds, self._expire)
            self._timer.daemon = True
            self._timer.start()

    def _expire(self) -> None:
        self.expired.set()
        self.cancel.set()

    def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()


def run_to_end(scenario, cancel, emit=None, owner=None, interval: float = PARTIAL_INTERVAL,
               first: bool = True, deadline: _Deadline | None = None, of=None):
    """Run (or fetch from the cache) one scenario; ``emit`` the first (unless ``first`` is
    False: a coarse picture is already up), some partial and the final result (partials no
    more often than every ``interval`` seconds: each one repaints the plots). While there is
    nothing new to draw, :class:`Working` notices say what goes on (kernels compiling, the
    seconds run so far).

    Every batch is one slice of :data:`~app.state.scheduler.SCHEDULER` (``owner``'s queue;
    a run of at most ``PREVIEW_WORK`` goes first). Large runs take the engine's
    background-priority threads and the scheduler's background lane; a run still going after
    the server's time limit (counted once the kernels are ready, waiting for slices included;
    ``deadline``, when one job makes several runs) is stopped (its last partial result is
    emitted) with ``RunTimeLimit``, whose message counts the paths of ``of`` (the scenario
    asked for; default ``scenario``).
    """
    cached = result_cache.lookup(scenario, owner)
    if cached is not None:
        if emit is not None:
            emit(cached)
        return cached
    _wait_for_kernels(scenario, cancel, emit)  # cancelled meanwhile: the run stops at once
    last = None
    last_emit = None if first else time.monotonic()
    of = scenario if of is None else of
    own = deadline is None
    deadline = _Deadline(cancel) if own else deadline
    deadline.start()
    ticker = _Ticker(of, emit) if emit is not None else None
    work = engine.work(scenario)
    priority = "background" if work > INTERACTIVE_WORK else "normal"
    urgent = work <= PREVIEW_WORK
    page = owner if owner is not None else cancel
    runs = engine.simulate_iter(scenario, cancel=cancel, priority=priority,
                                max_work=LIMITS.max_run_work)
    try:
        while True:
            # one batch per slice; cancelled while waiting: the batch stops at its first step
            with SCHEDULER.slice(page, cancel, urgent, lane=priority):
                partial = next(runs, None)
            if partial is None:
                break
            last = partial
            now = time.monotonic()
            final = partial.complete or partial.cancelled
            if emit is not None and (final or last_emit is None or now - last_emit >= interval):
                if final and ticker is not None:
                    ticker.stop()  # nothing may follow the final result
                emit(partial)
                last_emit = now
                if ticker is not None:
                    ticker.emitted(partial.progress)
    finally:
        runs.close()
        if own:
            deadline.close()
        if ticker is not None:
            ticker.stop()
    if deadline.expired.is_set():
        done = last.n_paths_done if last is not None and scenario is of else 0
        raise RunTimeLimit(f"Stopped after {LIMITS.max_run_seconds:g} s, this server's time "
                           f"limit per run (CONSENSUS_MAX_RUN_SECONDS): {done:,} of "
                           f"{of.n_paths:,} paths were finished. Use fewer paths or a "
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
            deadline = _Deadline(cancel)  # one limit for the coarse and the full run
            try:
                run_to_end(coarse, cancel, emit, owner, deadline=deadline, of=scenario)
                if drawn is not None:
                    drawn.wait(COARSE_WAIT)
                if cancel.is_set():
                    return
                run_to_end(scenario, cancel, emit, owner, first=False, deadline=deadline)
            finally:
                deadline.close()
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


