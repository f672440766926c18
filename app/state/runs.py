"""The runs of one session: the simulation (live previews while a slider is dragged), the γ
comparison, the dt check and the exact curves, each on its own cancellable
:class:`~app.state.runner.Runner`, and the read-outs that say what they are of.

An object its :class:`~app.state.state.ExplorerState` owns (``state.runs``): the state decides
*what* the current inputs are, ``Runs`` decides what runs for them. It reads the state's scenario
and errors and writes the run parameters the state declares, where the views watch them.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

import param

import engine
from app.render import plots
from app.server.serving import LIMITS, release_memory
from app.state.jobs import (
    CHECK_PATHS,
    Working,
    check_job,
    check_work,
    comparison_job,
    describe_error,
    exact_applies,
    exact_job,
    simulation_job,
)
from app.state.runner import Runner, result_cache
from app.state.scheduler import PREVIEW_WORK, SCHEDULER

log = logging.getLogger(__name__)

__all__ = ["LIVE_WORK", "Runs"]

#: The coarse ensemble: at most this many agent-path-steps, the first paths of the full run
#: (path p's noise depends only on (seed, p)). While a slider is dragged only it runs, for
#: each position under the thumb; a settled change runs it first, then every path.
LIVE_WORK = PREVIEW_WORK


class Runs:
    """What runs for the current inputs of one ``ExplorerState``, and the session's budget."""

    def __init__(self, state, schedule=None) -> None:
        self._state = state
        self._owner = id(state)  # the result cache's key for this session
        self.work_used = 0.0  # agent-path-steps this session has asked for (session budget)
        self._compare_key = None
        self._full_pending = False  # a drag preview ran; the full run waits for the rest
        self._check_for: engine.Scenario | None = None  # what the dt check is of
        self._preview_memo: tuple | None = None  # (scenario, its coarse ensemble)
        self._schedule = schedule  # the page's next tick (None: call at once)
        self._pending_live: object | None = None  # a drag's run waiting for the next tick
        self._coarse_gate: tuple | None = None  # (coarse scenario, Event set once it is drawn)
        self.runner = Runner(self._on_result, self._on_run_error, self._on_run_done,
                             schedule=schedule, name="simulation")
        self.compare_runner = Runner(self._on_compare, self._on_compare_error,
                                     self._on_compare_done, schedule=schedule,
                                     name="comparison")
        self.check_runner = Runner(self._on_check, self._on_check_error, self._on_check_done,
                                   schedule=schedule, name="check_step")
        self.exact_runner = Runner(self._on_exact, self._on_exact_error, schedule=schedule,
                                   name="exact")

    @property
    def runners(self) -> tuple[Runner, ...]:
        return self.runner, self.compare_runner, self.check_runner, self.exact_runner

    def preview_of(self, scenario: engine.Scenario) -> engine.Scenario | None:
        """The coarse ensemble of ``scenario`` (its first paths that fit ``LIVE_WORK``), or
        None when it is small enough to run whole (remembered for the last scenario asked)."""
        memo = self._preview_memo
        if memo is not None and memo[0] is scenario:
            return memo[1]
        per_path = scenario.n_agents * scenario.n_steps
        k = max(1, int(LIVE_WORK // max(per_path, 1)))
        preview = None if k >= scenario.n_paths else scenario.replace(
            n_paths=k, n_sample_paths=min(scenario.n_sample_paths, k))
        self._preview_memo = (scenario, preview)
        return preview

    def run(self, live: bool = False) -> None:
        """(Re)start the simulation of the current inputs: while dragged (``live``) only the
        coarse ensemble; else the coarse ensemble, then every path, and the comparison.

        A drag's run starts on the page's next tick: a key press delivers the value and the
        thumb's rest in one message, and the settled run then replaces it before it starts."""
        self._pending_live = None
        st = self._state
        if not st.runnable:
            return
        scenario = st.scenario
        preview = self.preview_of(scenario)
        target = preview if live and preview is not None else scenario
        self._full_pending = target is not scenario
        refusal = self._refusal(target)
        if refusal:
            self.runner.invalidate()
            st.param.update(run_error=refusal, running=False, live=False)
            return
        self.work_used += engine.work(target) + (engine.work(preview) if preview is not None
                                                 and not live else 0)
        st.param.update(run_error="", running=True, live=self._full_pending, progress=0.0,
                        activity="")
        if live:
            job = simulation_job(target, self._owner)
            if self._schedule is None:
                self.runner.submit(job)
                return
            token = self._pending_live = object()
            self._schedule(lambda: self._submit_live(token, job))
            return
        drawn = None
        if preview is not None:  # the full run waits until the coarse picture is drawn
            drawn = threading.Event()
            self._coarse_gate = (preview, drawn)
        self.runner.submit(simulation_job(target, self._owner, preview, drawn))
        self.run_comparison()

    def settled(self) -> None:
        """The slider rests on runnable inputs: run in full what ran as a preview (drags run
        the main simulation only, so else only the comparison)."""
        if self._full_pending:
            self.run()
        else:
            self.run_comparison()

    def _submit_live(self, token, job) -> None:
        if token is self._pending_live:
            self._pending_live = None
            self.runner.submit(job)

    def _refusal(self, scenario, count: int = 1) -> str:
        """Why ``count`` runs of ``scenario`` cannot start (the operator's budgets), or ""."""
        try:
            engine.check_budget(scenario, LIMITS.max_run_work)
        except engine.BudgetError as exc:
            return "Not run. " + describe_error(exc)[1]
        needed = count * engine.work(scenario)
        if self.work_used + needed > LIMITS.max_session_work:
            return (f"Not run: this page has used {self.work_used:.3g} of the "
                    f"{LIMITS.max_session_work:.3g} agent-path-steps one page may ask of this "
                    "server (CONSENSUS_MAX_SESSION_WORK). Reload the page to start afresh.")
        return ""

    def rerun(self) -> None:
        """Run again even if nothing changed (button)."""
        self._compare_key = None
        self.run()

    def stop(self) -> None:
        """Stop both runs (within a time step of the kernels); keep the paths already finished."""
        self._full_pending = False
        self._pending_live = None
        self.runner.stop()
        self.compare_runner.stop()

    def cancel(self) -> None:
        """The page's connection is gone (page or browser closed, or idle): every run stops
        at its kernel's next step check, whatever channel it is on."""
        self._full_pending = False
        self._pending_live = None
        for r in self.runners:
            r.cancel()

    def invalidate(self) -> None:
        """Some input is refused: nothing runs, nothing claims to (the views mark the plots)."""
        self._full_pending = False
        self._pending_live = None
        for r in (self.runner, self.compare_runner, self.check_runner):
            r.invalidate()
        self._state.param.update(running=False, live=False, compare_running=False,
                                 check_running=False)

    def run_comparison(self) -> None:
        st = self._state
        scenario = st.scenario
        if not st.compare_enabled:
            self.compare_runner.invalidate()
            st.param.update(compare_running=False, compare_error="")
            self._compare_key = None
            return
        try:
            gammas = plots.parse_gamma_list(st.compare_gammas, LIMITS.max_gammas)
        except ValueError as exc:
            self.compare_runner.invalidate()
            st.param.update(compare_error=str(exc), compare_running=False)
            self._compare_key = None
            return
        base = scenario.replace(gamma=0.0)
        key = (base, tuple(gammas))
        if key == self._compare_key:
            return  # only γ changed: the comparison does not depend on it
        refusal = self._refusal(scenario, len(gammas))
        if refusal:
            self.compare_runner.invalidate()
            st.param.update(compare_error=refusal, compare_running=False)
            self._compare_key = None
            return
        self.work_used += len(gammas) * engine.work(scenario)
        self._compare_key = key
        st.param.update(compare_error="", compare_running=True, compare_progress=0.0)
        self.compare_runner.submit(comparison_job(scenario, gammas, self._owner, base))

    # ================================================================ results (page thread)
    def _on_result(self, result) -> None:
        st = self._state
        if isinstance(result, Working):  # nothing new to draw: say what the run is doing
            if result.scenario == st.scenario or result.scenario == self.preview_of(
                    st.scenario):
                fraction = st.progress if result.fraction is None else result.fraction
                st.param.update(activity=result.text, progress=float(min(1.0, fraction)))
            return
        if st.activity:
            st.activity = ""
        gate = self._coarse_gate
        if gate is not None and result.scenario == gate[0]:
            self._coarse_gate = None
            # set after this tick, once the coarse picture has been sent to the page
            (self._schedule or (lambda fn: fn()))(gate[1].set)
        full = result.scenario == st.scenario
        st.param.update(result=result,
                        progress=float(min(1.0, result.progress)) if full else 0.0)

    def _on_run_error(self, exc: BaseException) -> None:
        self._state.run_error = describe_error(exc)[1]

    def _on_run_done(self, cancelled: bool) -> None:
        self._state.param.update(running=False, activity="",
                                 **({"live": False} if not self._full_pending else {}))

    def _on_compare(self, payload) -> None:
        results, fits, fraction, base = payload
        self._state.param.update(comparison=dict(results), comparison_fits=dict(fits),
                                 compare_progress=float(fraction), comparison_base=base)

    def _on_compare_error(self, exc: BaseException) -> None:
        self._state.compare_error = describe_error(exc)[1]

    def _on_compare_done(self, cancelled: bool) -> None:
        self._state.compare_running = False
        if cancelled:
            self._compare_key = None  # incomplete: recompute next time

    # ================================================================ trust: dt check, exact
    def check_dt(self) -> None:
        """Start ``engine.check_step`` on the current scenario in the background."""
        st = self._state
        if not st.runnable:
            st.check_error = "Fix the inputs marked in red first: there is nothing to check."
            return
        scenario = st.scenario
        needed = check_work(scenario)
        refusal = ""
        if needed > LIMITS.max_run_work:
            refusal = (f"The dt check re-runs {CHECK_PATHS} paths at dt and at dt/2, and at "
                       f"smaller steps while they fail (up to {needed:.3g} agent-path-steps), "
                       f"above this server's limit per run of "
                       f"{LIMITS.max_run_work:.3g} (CONSENSUS_MAX_RUN_WORK): check a shorter "
                       "horizon T or a larger dt.")
        elif self.work_used + needed > LIMITS.max_session_work:
            refusal = (f"Not checked: this page has used {self.work_used:.3g} of the "
                       f"{LIMITS.max_session_work:.3g} agent-path-steps one page may ask of "
                       "this server (CONSENSUS_MAX_SESSION_WORK). Reload the page to start "
                       "afresh.")
        if refusal:
            self.check_runner.invalidate()
            st.param.update(check_error=refusal, step_check=None, check_running=False)
            return
        self.work_used += needed
        self._check_for = scenario
        st.param.update(check_error="", step_check=None, check_running=True)
        self.check_runner.submit(check_job(scenario))

    def follow(self, scenario) -> None:
        """``scenario`` is the truth now: drop the dt check of another one, start its exact
        curves (when it is a linear closed loop)."""
        st = self._state
        if self._check_for is not None and self._check_for != scenario:
            self._check_for = None  # the check (done or running) is of another scenario
            self.check_runner.invalidate()
            st.param.update(step_check=None, check_running=False, check_error="")
        exact = st.exact_curves
        if exact is not None and exact["scenario"] == scenario:
            return
        if not exact_applies(scenario):
            self.exact_runner.invalidate()
            if exact is not None:
                st.exact_curves = None
            return
        self.exact_runner.submit(exact_job(scenario))

    def _on_check(self, payload) -> None:
        scenario, check = payload
        if scenario == self._state.scenario:
            self._state.step_check = check

    def _on_check_error(self, exc: BaseException) -> None:
        self._state.check_error = "The dt check failed: " + describe_error(exc)[1]

    def _on_check_done(self, cancelled: bool) -> None:
        self._state.check_running = False

    def _on_exact(self, payload) -> None:
        self._state.exact_curves = payload

    def _on_exact_error(self, exc: BaseException) -> None:
        log.debug("no exact curve: %s", exc)  # not a linear closed loop after all (Γ ≠ 0)
        self._state.exact_curves = None

    # ================================================================ read-outs for views
    @property
    def busy(self) -> bool:
        return any(r.busy for r in self.runners)

    def wait_idle(self, timeout: float = 120.0) -> bool:
        """Block until every run has finished and delivered (for tests and notebooks)."""
        return all(r.wait_idle(timeout) for r in self.runners)

    def divergence_message(self) -> str:
        st = self._state
        res = st.result
        if res is None or not res.n_diverged or not st.result_is_current:
            return ""
        t = res.first_divergence_time
        when = f", the first at t = {t:.3g}" if t is not None else ""
        if res.n_paths_used == 0:
            return (f"All {res.n_diverged} simulated paths diverged{when}: the states blew up, "
                    "so there is nothing to average. The protocol does not achieve consensus "
                    "here (or dt is too large for the scheme): lower the noise, or try dt "
                    "smaller / the 'tamed' or 'implicit' scheme.")
        return (f"{res.n_diverged} of {res.n_paths_done} paths diverged{when}. They are left "
                f"out (and not drawn): every statistic is over the remaining "
                f"{res.n_paths_used} paths.")

    def status(self) -> tuple[str, str]:
        """``(kind, text)`` of the status line; kind is one of "invalid", "failed",
        "running", "done", "stopped". Never "done" for a run that is not of the current
        inputs."""
        st = self._state
        if st.errors:
            names = ", ".join(sorted(st.errors))
            return "invalid", (f"Not run: the input{'s' if len(st.errors) > 1 else ''} "
                               f"{names} {'are' if len(st.errors) > 1 else 'is'} not valid "
                               "(see the message by the field).")
        total = st.scenario.n_paths
        res = st.result
        current = st.result_is_current
        preview = self.preview_of(st.scenario)
        if st.running:  # no path count here: the text changes only when the phase does
            if st.activity:  # compiling, or a long run's seconds (once a second at most)
                return "running", st.activity
            if st.live:
                return "running", (f"Live preview: the first {preview.n_paths:,} of "
                                   f"{total:,} paths…")
            return "running", f"Running {total:,} paths…"
        if st.run_error:
            return "failed", st.run_error
        if not current:
            return "failed", "Not run yet for these inputs."
        if res.cancelled:  # the coarse ensemble's paths are the first of the full run
            asked = total if res.scenario == preview else res.scenario.n_paths
            return "stopped", f"Stopped: {res.n_paths_done} / {asked} paths"
        if res.scenario != st.scenario:
            return "stopped", (f"Preview: the first {res.n_paths_done:,} of {total:,} paths "
                               "(release the slider or press Run again for all of them)")
        return "done", f"Done: {res.n_paths_done} paths in {res.elapsed:.2f} s"

    def close(self) -> None:
        """The session ended: stop and forget the runs, release its results and cache."""
        for r in self.runners:
            r.close()
        with param.discard_events(self._state):  # the page is gone: nothing to redraw
            self._state.param.update(result=None, comparison={}, comparison_fits={})
        result_cache.release(self._owner)
        SCHEDULER.forget(self._owner)
        log.info("page closed; result cache: %s", result_cache.describe())
        release_memory()

    def set_schedule(self, schedule: Callable | None) -> None:
        self._schedule = schedule
        for r in self.runners:
            r.set_schedule(schedule)
