"""`ExplorerState`: one browser session's single source of truth, and the runs it starts.

The truth is the current :class:`engine.Scenario` (``scenario``) plus view-only state (node
``positions``, the γ list, the preset it came from). A widget replaces only its own field
(:meth:`ExplorerState.set`: one ``Scenario.replace``, one validation); an input the engine
refuses is kept in ``errors`` (field → message), and while ``errors`` is not empty the
current inputs are *not runnable*: nothing runs and every view says so. Everything else
(graph facts, theorem report, results, comparison, the dt check) is derived from ``scenario``
and tagged with the scenario it belongs to, so a view can always tell "of the current inputs"
from "of an earlier scenario". No Panel or Bokeh here.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
import param

import engine

from . import plots
from .jobs import (
    CHECK_PATHS,
    RunTimeLimit,
    check_caps,
    check_job,
    check_loadable,
    check_work,
    comparison_job,
    describe_error,
    exact_applies,
    exact_job,
    simulation_job,
)
from .runner import Runner, result_cache
from .serving import LIMITS, release_memory
from .textmatrix import MatrixTextError, parse_matrix, resize_matrix

log = logging.getLogger(__name__)

__all__ = ["LIVE_WORK", "SLIDER_FIELDS", "ExplorerState", "RunTimeLimit", "check_caps",
           "check_loadable", "describe_error"]

#: The fields the sliders drag.
SLIDER_FIELDS = ("noise_scale", "gamma", "mu", "k1", "k2")
#: While a slider is dragged, each position runs at most this many agent-path-steps (the
#: first paths of the full run: path p's noise depends only on (seed, p)); the full run
#: starts when the thumb rests.
LIVE_WORK = 2e7


def _dense(W) -> np.ndarray:
    return W.toarray() if hasattr(W, "toarray") else np.asarray(W)


def fit_sizes(base: engine.Scenario, changes: dict) -> dict:
    """``changes`` plus what a change of N or n makes necessary: per-agent c(0) becomes its
    mean, and x(0), P, K, Γ of the wrong shape are dropped (x(0) is then drawn at random)."""
    out = dict(changes)
    A = np.asarray(out.get("A", base.A))
    B = np.asarray(out.get("B", base.B))
    N = _dense(out.get("adjacency", base.adjacency)).shape[0]
    n = A.shape[0] if A.ndim == 2 else base.n_states
    m = B.shape[1] if B.ndim == 2 else base.n_inputs
    c0 = np.asarray(out.get("c0", base.c0), dtype=float)
    if c0.ndim == 1 and c0.shape != (N,):
        out["c0"] = float(c0.mean())
    if base.x0 is not None and "x0" not in out and np.shape(base.x0) != (N, n):
        out["x0"] = None
    for name, shape in (("P", (n, n)), ("K", (m, n)), ("Gamma", (n, n))):
        if getattr(base, name) is not None and name not in out and \
                np.shape(getattr(base, name)) != shape:
            out[name] = None
    return out


class ExplorerState(param.Parameterized):
    """The state of one dashboard session."""

    # ---------------------------------------------------------------- the truth
    scenario = param.ClassSelector(class_=engine.Scenario, doc="the current inputs")
    errors = param.Dict(default={}, doc="field -> why the value typed there was refused")
    positions = param.Array(default=None, allow_None=True, doc="node layout (N×2) or None")
    compare_gammas = param.String("0, 0.5, 1", label="γ values to compare")
    compare_enabled = param.Boolean(True, label="Run the γ comparison")
    preset_key = param.String("")
    preset_title = param.String("")
    preset_text = param.String("")
    preset_scenario = param.ClassSelector(class_=engine.Scenario, allow_None=True,
                                          doc="the scenario as the preset (or link) set it")
    revision = param.Integer(0, doc="bumped once per settled change (history, link)")
    # ---------------------------------------------------------------- derived at once
    graph = param.Parameter(default=None, doc="engine.GraphAnalysis of the adjacency")
    graph_error = param.String("")
    report = param.Parameter(default=None, doc="engine.TheoremReport of `scenario`")
    theorem_error = param.String("")
    # ---------------------------------------------------------------- runs
    result = param.Parameter(default=None, doc="the newest (partial) engine.Result")
    running = param.Boolean(False)
    live = param.Boolean(False, doc="the run in progress is a drag preview (fewer paths)")
    progress = param.Number(0.0, bounds=(0.0, 1.0))
    run_error = param.String("", doc="why the current inputs did not run")
    comparison = param.Dict(default={}, doc="γ -> engine.Result")
    comparison_fits = param.Dict(default={}, doc="γ -> engine.RateFit (or None)")
    comparison_base = param.Parameter(default=None, doc="scenario (γ = 0) the comparison is of")
    compare_running = param.Boolean(False)
    compare_progress = param.Number(0.0, bounds=(0.0, 1.0))
    compare_error = param.String("")
    step_check = param.Parameter(default=None, doc="engine.StepCheck of the current scenario")
    check_running = param.Boolean(False)
    check_error = param.String("")
    exact_curves = param.Parameter(default=None, doc="dict(scenario, t, component_error)")
    notice = param.String("", doc="a one-off information (preset loaded, sizes changed)")
    upload_error = param.String("")
    ui_error = param.String("", doc="a view's callback failed (a bug): said in plain words")

    def __init__(self, scenario: engine.Scenario | None = None, *, schedule=None,
                 autorun: bool = True, **params):
        super().__init__(scenario=scenario if scenario is not None else engine.Scenario(),
                         **params)
        self._autorun = autorun
        self._graph_memo: tuple[bytes, object] | None = None
        self._compare_key = None
        self._full_pending = False  # a drag preview ran; the full run waits for the rest
        self._check_for: engine.Scenario | None = None  # what the dt check is of
        self.work_used = 0.0  # agent-path-steps this session has asked for (session budget)
        self.runner = Runner(self._on_result, self._on_run_error, self._on_run_done,
                             schedule=schedule, name="simulation")
        self.compare_runner = Runner(self._on_compare, self._on_compare_error,
                                     self._on_compare_done, schedule=schedule,
                                     name="comparison")
        self.check_runner = Runner(self._on_check, self._on_check_error, self._on_check_done,
                                   schedule=schedule, name="check_step")
        self.exact_runner = Runner(self._on_exact, self._on_exact_error, schedule=schedule,
                                   name="exact")
        self.param.watch(self._on_compare_inputs, ["compare_gammas", "compare_enabled"])
        self.param.update(**self._derive(self.scenario))
        self._trust_follow(self.scenario)
        if autorun:
            self.run()

    def start(self) -> None:
        """Run from now on whenever the inputs change (the views are listening), and now."""
        self._autorun = True
        self.run()

    # ================================================================ changing the truth
    def set(self, **changes) -> bool:
        """Replace scenario fields (a settled change); False when the engine refuses one.

        The refused field keeps its message in ``errors`` and the scenario stays as it was
        (the current inputs are then not runnable); fields set successfully clear theirs."""
        return self._set(changes, live=False)

    def drag(self, name: str, value: float) -> bool:
        """A slider moved under the thumb: the same change, run as a live preview."""
        return self._set({name: value}, live=True)

    def settle(self) -> None:
        """The thumb rests: run in full what ran as a preview, and record the change."""
        if self.runnable:
            if self._full_pending:
                self.run()
            else:
                self._run_comparison()  # drags run the main simulation only
        self.revision += 1

    def set_matrix(self, name: str, text: str) -> bool:
        """A, B or C typed as text; a new size of A resizes B and C (with a notice)."""
        try:
            M = parse_matrix(text, name)
        except MatrixTextError as exc:
            self.errors = {**self.errors, name: str(exc)}
            self._not_runnable()
            return False
        changes: dict = {name: M}
        sc = self.scenario
        n = M.shape[0]
        if name == "A" and M.shape == (n, n) and n != sc.n_states:
            changes["B"] = resize_matrix(sc.B, n, sc.n_inputs, fill=1.0)
            changes["C"] = resize_matrix(sc.C, n, n, fill=0.0)
        if not self.set(**changes):
            return False
        if "B" in changes and name == "A":
            self.notice = (f"A is now {n}×{n}: B and C were resized to {n} rows (new entries "
                           "of B are 1, of C 0) and the initial states are drawn at random.")
        return True

    def set_graph(self, weights, positions=None) -> bool:
        """A new communication graph (the editor, a graph preset)."""
        W = np.asarray(weights, dtype=float)
        if positions is not None:
            self.positions = np.asarray(positions, dtype=float)
        return self.set(adjacency=W)

    def _set(self, changes: dict, live: bool) -> bool:
        sc = self.scenario
        try:
            new = sc.replace(**fit_sizes(sc, changes))
            check_caps(new)
        except engine.ScenarioError as exc:
            field, msg = describe_error(exc)
            self.errors = {**{k: v for k, v in self.errors.items() if k not in changes},
                           field: msg}
            self._not_runnable()
            return False
        was_blocked = bool(self.errors)
        cleared = {k: v for k, v in self.errors.items() if k not in changes}
        if new == sc and not was_blocked:
            return True  # the value it already has (a widget following the state)
        self._commit(new, live, errors=cleared)
        return True

    def _commit(self, scenario: engine.Scenario, live: bool, **changes) -> None:
        """Make ``scenario`` the truth: its graph facts and theorem report in the same update
        (views never see a scenario with an older report), then its runs."""
        derived = self._derive(scenario)
        self.param.update(scenario=scenario, **derived, **changes)
        self._trust_follow(scenario)
        if self._autorun and self.runnable:
            self.run(live=live)
        if not live:
            self.revision += 1

    def load_scenario(self, scenario: engine.Scenario, *, positions=None, title: str = "",
                      description: str = "", key: str = "", compare_gammas: str | None = None,
                      run: bool = True) -> None:
        """Replace the whole scenario (preset, upload, shared link) and rerun.

        Raises ``EngineError`` (and changes nothing) when the server does not take it."""
        check_loadable(scenario)
        changes = dict(errors={}, upload_error="", preset_key=key, preset_title=title,
                       preset_text=description, preset_scenario=scenario,
                       positions=None if positions is None else np.asarray(positions, float))
        if compare_gammas is not None:
            changes["compare_gammas"] = compare_gammas
        autorun = self._autorun
        self._autorun = run
        try:
            self._commit(scenario, live=False, **changes)
        finally:
            self._autorun = autorun

    def load_json(self, text: str | bytes) -> bool:
        """Load a scenario file; a bad file sets ``upload_error`` and changes nothing else."""
        try:
            if isinstance(text, bytes):
                text = text.decode("utf-8")
            if not text.strip():
                self.upload_error = "That file is empty: upload a scenario .json file."
                return False
            if len(text) > LIMITS.upload_mb * 1e6:
                self.upload_error = (f"That file is {len(text) / 1e6:.1f} MB; this server takes "
                                     f"scenario files of at most {LIMITS.upload_mb:g} MB.")
                return False
            scenario = engine.Scenario.from_json(text)
            check_loadable(scenario)
        except UnicodeDecodeError:
            self.upload_error = "That file is not text: upload a scenario .json file."
            return False
        except engine.EngineError as exc:
            field, msg = describe_error(exc)
            where = f" (field '{field}')" if field and field != "scenario" else ""
            self.upload_error = f"That file is not a valid scenario{where}: {msg}"
            return False
        except Exception as exc:  # malformed beyond what the engine expects
            self.upload_error = f"That file is not a valid scenario: {exc}"
            return False
        self.load_scenario(scenario, title="Uploaded scenario",
                           description="Loaded from a scenario JSON file.", key="upload")
        self.notice = "Scenario loaded from the uploaded file."
        return True

    # ================================================================ derived read-outs
    @property
    def runnable(self) -> bool:
        """Whether the current inputs are all valid (so the scenario is what the page shows)."""
        return not self.errors

    @property
    def preset_edited(self) -> bool:
        return self.preset_scenario is not None and self.scenario != self.preset_scenario

    @property
    def result_is_current(self) -> bool:
        """The plotted result is of the current inputs (possibly a drag preview)."""
        res = self.result
        if res is None or not self.runnable:
            return False
        sc = self.scenario
        return res.scenario == sc or (self.live and res.scenario == self.preview_of(sc))

    @property
    def comparison_is_current(self) -> bool:
        base = self.comparison_base
        return (bool(self.comparison) and self.runnable and self.compare_enabled
                and base is not None and base == self.scenario.replace(gamma=0.0))

    def _derive(self, scenario) -> dict:
        """Graph facts and theorem report of ``scenario`` (cheap: done at once)."""
        W = _dense(scenario.adjacency)
        memo_key = W.shape, W.tobytes()
        graph_error = ""
        if self._graph_memo is not None and self._graph_memo[0] == memo_key:
            graph = self._graph_memo[1]
        else:
            try:
                graph = engine.analyze_graph(W)
                self._graph_memo = (memo_key, graph)
            except engine.EngineError as exc:
                graph, graph_error = None, describe_error(exc)[1]
        report, theorem_error = None, ""
        try:
            report = engine.check_theorems(scenario, graph=graph)
        except engine.EngineError as exc:
            theorem_error = describe_error(exc)[1]
        return dict(graph=graph, graph_error=graph_error, report=report,
                    theorem_error=theorem_error)

    def _not_runnable(self) -> None:
        """Some input is refused: nothing runs, nothing claims to (the views mark the plots)."""
        self._full_pending = False
        for r in (self.runner, self.compare_runner, self.check_runner):
            r.invalidate()
        self.param.update(running=False, live=False, compare_running=False,
                          check_running=False)

    # ================================================================ running
    @staticmethod
    def preview_of(scenario: engine.Scenario) -> engine.Scenario | None:
        """The first paths of ``scenario`` that fit ``LIVE_WORK``, or None if all of them do."""
        per_path = scenario.n_agents * scenario.n_steps
        k = int(LIVE_WORK // max(per_path, 1))
        if k >= scenario.n_paths:
            return None
        k = max(1, k)
        return scenario.replace(n_paths=k, n_sample_paths=min(scenario.n_sample_paths, k))

    def run(self, live: bool = False) -> None:
        """(Re)start the simulation of the current inputs and, when settled, the comparison."""
        if not self.runnable:
            return
        scenario = self.scenario
        preview = self.preview_of(scenario) if live else None
        target = preview if preview is not None else scenario
        self._full_pending = preview is not None
        refusal = self._refusal(target)
        if refusal:
            self.runner.invalidate()
            self.param.update(run_error=refusal, running=False, live=False)
            return
        self.work_used += engine.work(target)
        self.param.update(run_error="", running=True, live=preview is not None, progress=0.0)
        self.runner.submit(simulation_job(target, id(self)))
        if not live:
            self._run_comparison()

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

    def reseed(self) -> None:
        """A fresh random realisation: the next seed."""
        self.set(seed=self.scenario.seed + 1)

    def stop(self) -> None:
        """Stop both runs (within a time step of the kernels); keep the paths already finished."""
        self._full_pending = False
        self.runner.stop()
        self.compare_runner.stop()

    def _on_compare_inputs(self, *events) -> None:
        self.revision += 1
        if self.runnable:
            self._run_comparison()

    def _run_comparison(self) -> None:
        scenario = self.scenario
        if not self.compare_enabled:
            self.compare_runner.invalidate()
            self.param.update(compare_running=False, compare_error="")
            self._compare_key = None
            return
        try:
            gammas = plots.parse_gamma_list(self.compare_gammas, LIMITS.max_gammas)
        except ValueError as exc:
            self.compare_runner.invalidate()
            self.param.update(compare_error=str(exc), compare_running=False)
            self._compare_key = None
            return
        base = scenario.replace(gamma=0.0)
        key = (base, tuple(gammas))
        if key == self._compare_key:
            return  # only γ changed: the comparison does not depend on it
        refusal = self._refusal(scenario, len(gammas))
        if refusal:
            self.compare_runner.invalidate()
            self.param.update(compare_error=refusal, compare_running=False)
            self._compare_key = None
            return
        self.work_used += len(gammas) * engine.work(scenario)
        self._compare_key = key
        self.param.update(compare_error="", compare_running=True, compare_progress=0.0)
        self.compare_runner.submit(comparison_job(scenario, gammas, id(self), base))

    # ================================================================ results (page thread)
    def _on_result(self, result) -> None:
        self.param.update(result=result, progress=float(min(1.0, result.progress)))

    def _on_run_error(self, exc: BaseException) -> None:
        self.run_error = describe_error(exc)[1]

    def _on_run_done(self, cancelled: bool) -> None:
        self.param.update(running=False, **({"live": False} if not self._full_pending else {}))

    def _on_compare(self, payload) -> None:
        results, fits, fraction, base = payload
        self.param.update(comparison=dict(results), comparison_fits=dict(fits),
                          compare_progress=float(fraction), comparison_base=base)

    def _on_compare_error(self, exc: BaseException) -> None:
        self.compare_error = describe_error(exc)[1]

    def _on_compare_done(self, cancelled: bool) -> None:
        self.compare_running = False
        if cancelled:
            self._compare_key = None  # incomplete: recompute next time

    # ================================================================ trust: dt check, exact
    def check_dt(self) -> None:
        """Start ``engine.check_step`` on the current scenario in the background."""
        if not self.runnable:
            self.check_error = "Fix the inputs marked in red first: there is nothing to check."
            return
        scenario = self.scenario
        needed = check_work(scenario)
        refusal = ""
        if needed > LIMITS.max_run_work:
            refusal = (f"The dt check re-runs {CHECK_PATHS} paths at dt and at dt/2 "
                       f"({needed:.3g} agent-path-steps), above this server's limit per run of "
                       f"{LIMITS.max_run_work:.3g} (CONSENSUS_MAX_RUN_WORK): check a shorter "
                       "horizon T or a larger dt.")
        elif self.work_used + needed > LIMITS.max_session_work:
            refusal = (f"Not checked: this page has used {self.work_used:.3g} of the "
                       f"{LIMITS.max_session_work:.3g} agent-path-steps one page may ask of "
                       "this server (CONSENSUS_MAX_SESSION_WORK). Reload the page to start "
                       "afresh.")
        if refusal:
            self.check_runner.invalidate()
            self.param.update(check_error=refusal, step_check=None, check_running=False)
            return
        self.work_used += needed
        self._check_for = scenario
        self.param.update(check_error="", step_check=None, check_running=True)
        self.check_runner.submit(check_job(scenario))

    def apply_step_suggestion(self, what: str) -> None:
        """Take the dt check's suggestion: ``what`` is ``"dt"`` or ``"scheme"``."""
        check = self.step_check
        if check is None:
            return
        if what == "scheme" and check.suggested_scheme:
            self.set(scheme=check.suggested_scheme)
            self.notice = (f"Scheme set to '{check.suggested_scheme}' as the dt check "
                           "suggested; press “Check dt” to check again.")
        elif what == "dt" and check.suggested_dt:
            dt = float(f"{check.suggested_dt:.1g}")
            self.set(dt=dt)
            self.notice = (f"dt set to {dt:g} as the dt check suggested; press “Check dt” to "
                           "check again.")

    def _trust_follow(self, scenario) -> None:
        if self._check_for is not None and self._check_for != scenario:
            self._check_for = None  # the check (done or running) is of another scenario
            self.check_runner.invalidate()
            self.param.update(step_check=None, check_running=False, check_error="")
        exact = self.exact_curves
        if exact is not None and exact["scenario"] == scenario:
            return
        if not exact_applies(scenario):
            self.exact_runner.invalidate()
            if exact is not None:
                self.exact_curves = None
            return
        self.exact_runner.submit(exact_job(scenario))

    def _on_check(self, payload) -> None:
        scenario, check = payload
        if scenario == self.scenario:
            self.step_check = check

    def _on_check_error(self, exc: BaseException) -> None:
        self.check_error = "The dt check failed: " + describe_error(exc)[1]

    def _on_check_done(self, cancelled: bool) -> None:
        self.check_running = False

    def _on_exact(self, payload) -> None:
        self.exact_curves = payload

    def _on_exact_error(self, exc: BaseException) -> None:
        log.debug("no exact curve: %s", exc)  # not a linear closed loop after all (Γ ≠ 0)
        self.exact_curves = None

    # ================================================================ read-outs for views
    @property
    def busy(self) -> bool:
        return any(r.busy for r in self._runners)

    @property
    def _runners(self) -> tuple[Runner, ...]:
        return self.runner, self.compare_runner, self.check_runner, self.exact_runner

    def wait_idle(self, timeout: float = 120.0) -> bool:
        """Block until every run has finished and delivered (for tests and notebooks)."""
        return all(r.wait_idle(timeout) for r in self._runners)

    def divergence_message(self) -> str:
        res = self.result
        if res is None or not res.n_diverged or not self.result_is_current:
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
        if self.errors:
            names = ", ".join(sorted(self.errors))
            return "invalid", (f"Not run: the input{'s' if len(self.errors) > 1 else ''} "
                               f"{names} {'are' if len(self.errors) > 1 else 'is'} not valid "
                               "(see the message by the field).")
        total = self.scenario.n_paths
        res = self.result
        current = self.result_is_current
        if self.running:
            done = res.n_paths_done if current and res is not None else 0
            if self.live:
                k = self.preview_of(self.scenario).n_paths
                return "running", f"Live preview… {min(done, k)} of the first {k} / {total} paths"
            return "running", f"Running… {done} / {total} paths"
        if self.run_error:
            return "failed", self.run_error
        if not current:
            return "failed", "Not run yet for these inputs."
        if res.cancelled:
            return "stopped", f"Stopped: {res.n_paths_done} / {res.scenario.n_paths} paths"
        if self.live:
            return "stopped", (f"Live preview: {res.n_paths_done} of {total} paths (release "
                               "the slider for all of them)")
        return "done", f"Done: {res.n_paths_done} paths in {res.elapsed:.2f} s"

    def status_text(self) -> str:
        return self.status()[1]

    def close(self) -> None:
        """The session ended: stop and forget the runs, release its results and cache."""
        for r in self._runners:
            r.close()
        with param.discard_events(self):  # the page is gone: nothing to redraw
            self.param.update(result=None, comparison={}, comparison_fits={})
        result_cache.release(id(self))
        release_memory()

    def set_schedule(self, schedule: Callable | None) -> None:
        for r in self._runners:
            r.set_schedule(schedule)
