"""`ExplorerState`: everything one browser session knows, in one ``param.Parameterized``.

Inputs are plain parameters (matrix texts, graph weights, sliders, advanced settings); from
them the state builds a validated ``engine.Scenario``, checks the theorems (cheap, at once),
and hands the simulation and the γ comparison to two background :class:`~app.runner.Runner`\\ s
(the dt check and the exact curves of linear closed loops have one each).
Outputs (the current ``Result``, the comparison, messages) are parameters too, so every view
is built from this object and nothing else. No Panel or Bokeh here.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

import numpy as np
import param

import engine

from . import plots
from .runner import Runner, result_cache
from .serving import LIMITS, Limits, release_memory
from .textmatrix import MatrixTextError, format_matrix, parse_matrix, resize_matrix

log = logging.getLogger(__name__)

__all__ = ["CHECK_PATHS", "EXACT_MAX_STATES", "LIVE_WORK_LIMIT", "ExplorerState", "check_caps",
           "check_work", "describe_error", "exact_applies"]

#: Runs with paths × steps at most this follow a slider while it is dragged.
LIVE_WORK_LIMIT = 2e5
#: Partial results are sent to the page at most this often (s); the first and the last always.
#: Each delivery repaints several figures, which is what costs time in the browser.
PARTIAL_INTERVAL = 0.5

#: Parameters that, together with the base scenario, define the scenario.
SCENARIO_INPUTS = (
    "A_text", "B_text", "C_text", "weights", "noise_scale", "gamma", "mu", "k1", "k2", "c0",
    "T", "dt", "n_paths", "seed", "scheme", "protocol", "noise",
)
#: The numeric fields copied one to one into the Scenario.
_DIRECT_FIELDS = ("noise_scale", "gamma", "mu", "k1", "k2", "T", "dt", "n_paths", "seed",
                  "scheme", "protocol", "noise")
#: Inputs whose sliders may be dragged (throttled for long runs).
SLIDER_FIELDS = ("noise_scale", "gamma", "mu", "k1", "k2")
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
    """Agent-path-steps of ``engine.check_step``: the paths at dt and twice as many steps at
    dt/2, so three runs of ``n_paths`` paths."""
    return 3 * scenario.n_agents * n_paths * scenario.n_steps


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


class ExplorerState(param.Parameterized):
    """The state of one dashboard session."""

    # ---------------------------------------------------------------- inputs: dynamics
    A_text = param.String(default="", doc="A (n×n), e.g. '-0.5 0.1; 0 -20'")
    B_text = param.String(default="", doc="B (n×m)")
    C_text = param.String(default="", doc="C (n×n), multiplied by the noise intensity")
    # ---------------------------------------------------------------- inputs: graph
    weights = param.Array(default=None, doc="W (N×N), W[i, j] > 0: agent i receives from j")
    positions = param.Array(default=None, allow_None=True, doc="node layout (N×2) or None")
    # ---------------------------------------------------------------- inputs: sliders
    # No bounds on the numbers: the engine's validation is the one rule for every input path
    # (widget, link, upload), and its message, with the allowed range, is shown by the field.
    noise_scale = param.Number(1.0, softbounds=(0.0, 3.0), label="Noise intensity (× C)")
    gamma = param.Number(0.0, softbounds=(0.0, 3.0), label="γ")
    mu = param.Number(1.0, softbounds=(1.0, 5.0), label="μ")
    k1 = param.Number(1.0, softbounds=(0.1, 5.0), label="k₁")
    k2 = param.Number(1.0, softbounds=(0.1, 5.0), label="k₂")
    # ---------------------------------------------------------------- inputs: advanced
    c0 = param.Number(1.0, softbounds=(0.1, 10.0), label="c(0)")
    T = param.Number(10.0, softbounds=(1.0, 30.0), label="T (horizon)")
    dt = param.Number(1e-3, label="dt")
    n_paths = param.Integer(100, label="Paths")
    seed = param.Integer(0, label="Seed")
    scheme = param.Selector(default=engine.DEFAULT_SCHEME, objects=list(engine.SCHEMES),
                            label="Scheme")
    protocol = param.Selector(default="unified", objects=list(engine.PROTOCOLS),
                              label="Protocol")
    noise = param.Selector(default="common", objects=["common", "independent"],
                           label="Noise model")
    # ---------------------------------------------------------------- inputs: comparison
    compare_gammas = param.String("0, 0.5, 1", label="γ values to compare")
    compare_enabled = param.Boolean(True, label="Run the γ comparison")

    # ---------------------------------------------------------------- outputs
    scenario = param.ClassSelector(class_=engine.Scenario, default=None, allow_None=True)
    graph = param.Parameter(default=None, doc="engine.GraphAnalysis of `weights`")
    report = param.Parameter(default=None, doc="engine.TheoremReport of the scenario")
    preview_report = param.Parameter(default=None, doc="report while a slider is dragged")
    preview_values = param.Dict(default={}, doc="the dragged values behind preview_report")
    result = param.Parameter(default=None, doc="the newest (partial) engine.Result")
    comparison = param.Dict(default={}, doc="γ -> engine.Result of the comparison")
    comparison_fits = param.Dict(default={}, doc="γ -> engine.RateFit (or None)")
    field_errors = param.Dict(default={}, doc="input name -> plain-language error")
    graph_error = param.String("")
    run_error = param.String("", doc="why the last simulation could not run")
    compare_error = param.String("")
    theorem_error = param.String("")
    notice = param.String("", doc="a one-off information (preset loaded, sizes changed)")
    upload_error = param.String("")
    running = param.Boolean(False)
    progress = param.Number(0.0, bounds=(0.0, 1.0))
    compare_running = param.Boolean(False)
    compare_progress = param.Number(0.0, bounds=(0.0, 1.0))
    preset_key = param.String("")
    preset_title = param.String("")
    preset_description = param.String("")
    generation = param.Integer(0, doc="bumped whenever a new simulation is requested")
    # ---------------------------------------------------------------- outputs: trust
    step_check = param.Parameter(default=None, doc="engine.StepCheck of the current scenario")
    check_running = param.Boolean(False, doc="the dt check runs")
    check_error = param.String("", doc="why the dt check could not run")
    exact_curves = param.Parameter(default=None, doc="dict(scenario, t, component_error) of "
                                                     "engine.exact_second_moment, or None")

    def __init__(self, scenario: engine.Scenario | None = None, *, schedule=None,
                 autorun: bool = True, **params):
        super().__init__(**params)
        self._base: engine.Scenario = scenario if scenario is not None else engine.Scenario()
        self._loaded_c0: float | None = None
        self._suspend = 0
        self._autorun = autorun
        self._compare_key: str | None = None
        self._graph_memo: tuple[tuple, object] | None = None
        self._lock = threading.RLock()
        self.work_used = 0.0  # agent-path-steps this session has asked for (session budget)
        self.runner = Runner(self._on_main_result, self._on_main_error, self._on_main_done,
                             schedule=schedule, name="simulation")
        self.compare_runner = Runner(self._on_compare_result, self._on_compare_error,
                                     self._on_compare_done, schedule=schedule,
                                     name="comparison")
        self.check_runner = Runner(self._on_check_result, self._on_check_error,
                                   self._on_check_done, schedule=schedule, name="check_step")
        self.exact_runner = Runner(self._on_exact_result, self._on_exact_error,
                                   schedule=schedule, name="exact")
        self._check_for: engine.Scenario | None = None  # the scenario the dt check belongs to
        self._exact_for: engine.Scenario | None = None
        self.param.watch(self._on_scenario_trust, ["scenario"])
        self._load(self._base)
        self.param.watch(self._on_inputs, list(SCENARIO_INPUTS))
        self.param.watch(self._on_compare_inputs, ["compare_gammas", "compare_enabled"])
        self.refresh(run=autorun)

    # ================================================================ loading scenarios
    def _load(self, scenario: engine.Scenario, positions=None) -> None:
        """Set every input from ``scenario`` (one batch, no intermediate rebuilds)."""
        self._base = scenario
        c0 = np.asarray(scenario.c0, dtype=float)
        c0_scalar = float(c0.mean()) if c0.size else 1.0
        self._loaded_c0 = c0_scalar
        W = np.asarray(_dense(scenario.adjacency), dtype=float)
        values = dict(
            A_text=format_matrix(scenario.A), B_text=format_matrix(scenario.B),
            C_text=format_matrix(scenario.C), weights=W,
            positions=None if positions is None else np.asarray(positions, dtype=float),
            c0=c0_scalar,
        )
        for name in _DIRECT_FIELDS:
            values[name] = getattr(scenario, name)
        values["n_paths"] = int(values["n_paths"])
        values["seed"] = int(values["seed"])
        self._suspend += 1
        try:
            self.param.update(**values)
        finally:
            self._suspend -= 1

    def load_scenario(self, scenario: engine.Scenario, *, positions=None, title: str = "",
                      description: str = "", key: str = "", compare_gammas: str | None = None,
                      run: bool = True) -> None:
        """Replace the whole scenario (preset, upload, shared link) and rerun.

        Raises ``EngineError`` (and changes nothing) when the server does not take it."""
        check_loadable(scenario)
        self._load(scenario, positions)
        self._suspend += 1
        try:
            self.param.update(preset_key=key, preset_title=title,
                              preset_description=description, field_errors={}, upload_error="",
                              **({} if compare_gammas is None
                                 else {"compare_gammas": compare_gammas}))
        finally:
            self._suspend -= 1
        self.refresh(run=run)

    def load_json(self, text: str | bytes) -> bool:
        """Load a scenario file; a bad file sets ``upload_error`` and changes nothing else."""
        try:
            if isinstance(text, bytes):
                text = text.decode("utf-8")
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

    # ================================================================ building
    def _parse_matrices(self) -> tuple[dict, dict]:
        mats, errors = {}, {}
        for name in ("A", "B", "C"):
            try:
                mats[name] = parse_matrix(getattr(self, f"{name}_text"), name)
            except MatrixTextError as exc:
                errors[name] = str(exc)
        if "A" in mats and mats["A"].shape[0] != mats["A"].shape[1]:
            errors["A"] = f"A: must be square (n×n), found {_shape(mats['A'])}."
        return mats, errors

    def build_scenario(self) -> engine.Scenario:
        """The Scenario the inputs describe; raises ``ScenarioError`` (field, message)."""
        mats, errors = self._parse_matrices()
        if errors:
            field = next(iter(errors))
            raise _InputErrors(errors, field)
        base = self._base
        A, B, C = mats["A"], mats["B"], mats["C"]
        W = np.asarray(self.weights, dtype=float)
        n, m, N = A.shape[0], B.shape[1], W.shape[0]
        changes: dict = dict(A=A, B=B, C=C, adjacency=W)
        for name in _DIRECT_FIELDS:
            changes[name] = getattr(self, name)
        # c(0): keep a per-agent vector from the loaded scenario unless the user changed it.
        c0_base = np.asarray(base.c0, dtype=float)
        if (self._loaded_c0 is not None and math.isclose(self.c0, self._loaded_c0)
                and c0_base.shape == (N,)):
            changes["c0"] = c0_base
        else:
            changes["c0"] = float(self.c0)
        # Fields that depend on the sizes: drop them when the sizes change.
        if base.x0 is not None and np.shape(base.x0) != (N, n):
            changes["x0"] = None
        if base.P is not None and np.shape(base.P) != (n, n):
            changes["P"] = None
        if base.K is not None and np.shape(base.K) != (m, n):
            changes["K"] = None
        if base.Gamma is not None and np.shape(base.Gamma) != (n, n):
            changes["Gamma"] = None
        if base.record_every is not None:
            steps = max(1, int(round(self.T / self.dt))) if self.dt > 0 else 1
            if base.record_every > steps:
                changes["record_every"] = None
        scenario = base.replace(**changes)
        check_caps(scenario)
        return scenario

    @property
    def is_small(self) -> bool:
        """Whether the run is cheap enough to follow a slider while it is dragged."""
        sc = self.scenario
        if sc is None:
            return True
        return sc.n_paths * sc.n_steps <= LIVE_WORK_LIMIT

    # ================================================================ reacting to inputs
    def _resize_for_A(self) -> None:
        """A changed size: resize B (new rows 1) and C (new entries 0); x0 is redrawn."""
        try:
            A = parse_matrix(self.A_text, "A")
            B = parse_matrix(self.B_text, "B")
            C = parse_matrix(self.C_text, "C")
        except MatrixTextError:
            return
        n = A.shape[0]
        if A.shape != (n, n) or (B.shape[0] == n and C.shape == (n, n)):
            return
        self._suspend += 1
        try:
            self.param.update(B_text=format_matrix(resize_matrix(B, n, B.shape[1], fill=1.0)),
                              C_text=format_matrix(resize_matrix(C, n, n, fill=0.0)))
        finally:
            self._suspend -= 1
        self.notice = (f"A is now {n}×{n}: B and C were resized to {n} rows (new entries of B "
                       "are 1, of C 0) and the initial states are drawn at random.")

    def _on_inputs(self, *events) -> None:
        if self._suspend:
            return
        if any(e.name == "A_text" for e in events):
            self._resize_for_A()
        self.refresh(run=self._autorun)

    def _on_compare_inputs(self, *events) -> None:
        if self._suspend:
            return
        self._run_comparison()

    def refresh(self, run: bool = True) -> None:
        """Rebuild the scenario, graph read-outs and theorem report; start the runs."""
        try:
            self._refresh(run)
        except Exception as exc:  # never let a callback raise into the server
            log.warning("refresh failed: %s: %s", type(exc).__name__, exc)
            log.debug("details", exc_info=True)
            self.run_error = describe_error(exc)[1]

    def _refresh(self, run: bool) -> None:
        # graph read-outs do not need a valid scenario
        try:
            self.graph = self._analyze(self.weights)
            self.graph_error = ""
        except engine.EngineError as exc:
            self.graph = None
            self.graph_error = describe_error(exc)[1]
        try:
            scenario = self.build_scenario()
        except _InputErrors as exc:
            self.param.update(field_errors=dict(exc.errors), preview_report=None,
                              preview_values={})
            self._invalidate_runs()
            return
        except engine.ScenarioError as exc:
            field, msg = describe_error(exc)
            self.param.update(field_errors={field: msg}, preview_report=None,
                              preview_values={})
            self._invalidate_runs()
            return
        self.field_errors = {}
        self.scenario = scenario
        # one update: the theorem panel redraws once (no flapping back to the old report)
        self.param.update(report=self._check(scenario), preview_report=None, preview_values={})
        if run:
            self.run()

    def _analyze(self, weights):
        """``engine.analyze_graph``, remembered for the last graph: a slider move (γ, μ, noise)
        leaves the graph alone and should not pay for its eigenvalues again."""
        W = np.asarray(_dense(weights), dtype=float)
        key = (W.shape, W.tobytes())
        memo = self._graph_memo
        if memo is not None and memo[0] == key:
            return memo[1]
        graph = engine.analyze_graph(W)
        self._graph_memo = (key, graph)
        return graph

    def _check(self, scenario):
        try:
            report = engine.check_theorems(scenario, graph=self._analyze(scenario.adjacency))
            self.theorem_error = ""
            return report
        except engine.EngineError as exc:
            self.theorem_error = describe_error(exc)[1]
        except Exception as exc:
            log.warning("check_theorems failed: %s: %s", type(exc).__name__, exc)
            self.theorem_error = describe_error(exc)[1]
        return None

    def preview(self, **changes) -> None:
        """Theorem report for the scenario with ``changes`` (a slider being dragged)."""
        if self.scenario is None:
            return
        try:
            sc = self.scenario.replace(**changes)
        except engine.ScenarioError:
            return
        self.param.update(preview_report=self._check(sc), preview_values=dict(changes))

    def _invalidate_runs(self) -> None:
        self.runner.invalidate()
        self.compare_runner.invalidate()
        self.running = False
        self.compare_running = False

    # ================================================================ running
    def run(self) -> None:
        """(Re)start the simulation of the current scenario and, if needed, the comparison."""
        scenario = self.scenario
        if scenario is None:
            return
        refusal = self._refusal(scenario)
        if refusal:
            self.runner.invalidate()
            self.param.update(run_error=refusal, running=False)
            return
        self.run_error = ""
        self.running = True
        self.progress = 0.0
        self.work_used += engine.work(scenario)
        self.generation = self.runner.submit(_simulation_job(scenario, id(self)))
        self._run_comparison()

    def _refusal(self, scenario, count: int = 1) -> str:
        """Why ``count`` runs of ``scenario`` cannot start (the operator's budgets), or ""."""
        try:
            engine.check_budget(scenario, LIMITS.max_run_work)
        except engine.BudgetError as exc:
            return describe_error(exc)[1] + " The plots show the previous run."
        needed = count * engine.work(scenario)
        if self.work_used + needed > LIMITS.max_session_work:
            return (f"Not run: this page has used {self.work_used:.3g} of the "
                    f"{LIMITS.max_session_work:.3g} agent-path-steps one page may ask of this "
                    "server (CONSENSUS_MAX_SESSION_WORK). Reload the page to start afresh.")
        return ""

    def rerun(self) -> None:
        """Run again even if nothing changed (button)."""
        self.refresh(run=True)

    def stop(self) -> None:
        """Stop both runs (within a time step of the kernels); keep the paths already finished."""
        self.runner.stop()
        self.compare_runner.stop()

    def _run_comparison(self) -> None:
        scenario = self.scenario
        if scenario is None:
            return
        if not self.compare_enabled:
            self.compare_runner.invalidate()
            self.compare_running = False
            self._compare_key = None
            return
        try:
            gammas = plots.parse_gamma_list(self.compare_gammas, LIMITS.max_gammas)
        except ValueError as exc:
            self.compare_error = str(exc)
            self.compare_runner.invalidate()
            self.compare_running = False
            self._compare_key = None
            return
        try:
            key = scenario.replace(gamma=0.0).to_json() + repr(gammas)
        except engine.ScenarioError as exc:
            self.compare_error = describe_error(exc)[1]
            return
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
        self.compare_error = ""
        self.compare_running = True
        self.compare_progress = 0.0
        self.compare_runner.submit(_comparison_job(scenario, gammas, id(self)))

    # ================================================================ results (page thread)
    def _on_main_result(self, result) -> None:
        self.param.update(result=result, progress=float(min(1.0, result.progress)))

    def _on_main_error(self, exc: BaseException) -> None:
        field, msg = describe_error(exc)
        if isinstance(exc, engine.ScenarioError):
            self.field_errors = {**self.field_errors, field: msg}
        self.run_error = msg

    def _on_main_done(self, cancelled: bool) -> None:
        self.running = False

    def _on_compare_result(self, payload) -> None:
        results, fits, fraction = payload
        self.param.update(comparison=dict(results), comparison_fits=dict(fits),
                          compare_progress=float(fraction))

    def _on_compare_error(self, exc: BaseException) -> None:
        self.compare_error = describe_error(exc)[1]

    def _on_compare_done(self, cancelled: bool) -> None:
        self.compare_running = False
        if cancelled:
            self._compare_key = None  # incomplete: recompute next time

    # ================================================================ trust: dt check, exact
    def check_dt(self) -> None:
        """Start ``engine.check_step`` on the current scenario in the background."""
        scenario = self.scenario
        if scenario is None:
            self.check_error = "Fix the highlighted inputs first: there is no scenario to check."
            return
        refusal = self._check_refusal(scenario)
        if refusal:
            self.check_runner.invalidate()
            self.param.update(check_error=refusal, step_check=None, check_running=False)
            return
        self.work_used += check_work(scenario)
        self._check_for = scenario
        self.param.update(check_error="", step_check=None, check_running=True)
        self.check_runner.submit(_check_job(scenario))

    def _check_refusal(self, scenario) -> str:
        """Why the dt check cannot run under this server's budgets, or ""."""
        needed = check_work(scenario)
        if needed > LIMITS.max_run_work:
            return (f"The dt check re-runs {CHECK_PATHS} paths at dt and at dt/2 "
                    f"({needed:.3g} agent-path-steps), above this server's limit per run of "
                    f"{LIMITS.max_run_work:.3g} (CONSENSUS_MAX_RUN_WORK): check a shorter "
                    "horizon T or a larger dt.")
        if self.work_used + needed > LIMITS.max_session_work:
            return (f"Not checked: this page has used {self.work_used:.3g} of the "
                    f"{LIMITS.max_session_work:.3g} agent-path-steps one page may ask of this "
                    "server (CONSENSUS_MAX_SESSION_WORK). Reload the page to start afresh.")
        return ""

    def apply_step_suggestion(self, what: str) -> None:
        """Take the dt check's suggestion: ``what`` is ``"dt"`` or ``"scheme"``."""
        check = self.step_check
        if check is None:
            return
        if what == "scheme" and check.suggested_scheme:
            self.scheme = check.suggested_scheme
            self.notice = (f"Scheme set to '{check.suggested_scheme}' as the dt check "
                           "suggested; press “Check dt” to check again.")
        elif what == "dt" and check.suggested_dt:
            dt = float(f"{check.suggested_dt:.1g}")
            self.dt = dt
            self.notice = (f"dt set to {dt:g} as the dt check suggested; press “Check dt” to "
                           "check again.")

    def _on_scenario_trust(self, event) -> None:
        scenario = event.new
        if scenario != self._check_for:  # the check (done or running) is of another scenario
            self._check_for = None
            self.check_runner.invalidate()
            if self.step_check is not None or self.check_running or self.check_error:
                self.param.update(step_check=None, check_running=False, check_error="")
        self._start_exact(scenario)

    def _start_exact(self, scenario) -> None:
        if scenario is not None and scenario == self._exact_for:
            return
        self._exact_for = scenario
        if not exact_applies(scenario):
            self.exact_runner.invalidate()
            if self.exact_curves is not None:
                self.exact_curves = None
            return
        self.exact_runner.submit(_exact_job(scenario))

    def _on_check_result(self, payload) -> None:
        scenario, check = payload
        if scenario == self.scenario:
            self.step_check = check

    def _on_check_error(self, exc: BaseException) -> None:
        self.check_error = "The dt check failed: " + describe_error(exc)[1]

    def _on_check_done(self, cancelled: bool) -> None:
        self.check_running = False

    def _on_exact_result(self, payload) -> None:
        self.exact_curves = payload

    def _on_exact_error(self, exc: BaseException) -> None:
        # not a linear closed loop after all (Γ ≠ 0): no exact curve, nothing to report
        log.debug("no exact curve: %s", exc)
        self.exact_curves = None

    # ================================================================ derived read-outs
    @property
    def busy(self) -> bool:
        return (self.runner.busy or self.compare_runner.busy or self.check_runner.busy
                or self.exact_runner.busy)

    def wait_idle(self, timeout: float = 120.0) -> bool:
        """Block until every run has finished and delivered (for tests and notebooks)."""
        return (self.runner.wait_idle(timeout) and self.compare_runner.wait_idle(timeout)
                and self.check_runner.wait_idle(timeout)
                and self.exact_runner.wait_idle(timeout))

    def divergence_message(self) -> str:
        res = self.result
        if res is None or not res.n_diverged:
            return ""
        t = res.first_divergence_time
        when = f", the first at t = {t:.3g}" if t is not None else ""
        if res.n_paths_used == 0:
            return (f"All {res.n_diverged} simulated paths diverged{when}: the states blew up, so "
                    "there is nothing to average. The protocol does not achieve consensus here "
                    "(or dt is too large for the scheme): lower the noise, or try dt smaller / "
                    "the 'tamed' or 'implicit' scheme.")
        return (f"{res.n_diverged} of {res.n_paths_done} paths diverged{when}. They are left out: "
                f"every statistic is over the remaining {res.n_paths_used} paths.")

    def status_text(self) -> str:
        res = self.result
        if self.scenario is None:
            return "Fix the highlighted inputs to run."
        total = self.scenario.n_paths
        if self.running:
            done = res.n_paths_done if res is not None and res.scenario == self.scenario else 0
            return f"Running… {done} / {total} paths"
        if res is None:
            return "Waiting for the first result…"
        if res.cancelled:
            return f"Stopped: {res.n_paths_done} / {res.scenario.n_paths} paths"
        return f"Done: {res.n_paths_done} paths in {res.elapsed:.2f} s"

    def close(self) -> None:
        """The session ended: stop and forget the runs, release its results and cache."""
        self.runner.close()
        self.compare_runner.close()
        self.check_runner.close()
        self.exact_runner.close()
        with param.discard_events(self):  # the page is gone: nothing to redraw
            self.param.update(result=None, comparison={}, comparison_fits={})
        result_cache.release(id(self))
        release_memory()

    def set_schedule(self, schedule: Callable | None) -> None:
        self.runner.set_schedule(schedule)
        self.compare_runner.set_schedule(schedule)
        self.check_runner.set_schedule(schedule)
        self.exact_runner.set_schedule(schedule)


# ==================================================================== jobs (worker threads)
def _run_to_end(scenario, cancel, emit=None, owner=None, interval: float = PARTIAL_INTERVAL):
    """Run (or fetch from the cache) one scenario; ``emit`` the first, some partial and the
    final result (partials no more often than every ``interval`` seconds).

    Large runs take the engine's background-priority threads; a run still going after the
    server's time limit is stopped (its last partial result is emitted) with ``RunTimeLimit``.
    """
    cached = result_cache.get(scenario, owner)
    if cached is not None:
        if emit is not None:
            emit(cached)
        return cached
    last = None
    last_emit = None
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


def _simulation_job(scenario, owner=None):
    def job(cancel, emit):
        _run_to_end(scenario, cancel, emit, owner)
    return job


def _comparison_job(scenario, gammas, owner=None):
    def job(cancel, emit):
        results, fits = {}, {}
        for j, g in enumerate(gammas):
            if cancel.is_set():
                return
            res = _run_to_end(scenario.replace(gamma=g), cancel, owner=owner)
            if res is None or cancel.is_set():
                return
            results[g] = res
            try:
                fits[g] = engine.fit_rate(res)
            except Exception:  # too short / all diverged: no fit, curve still shown
                fits[g] = None
            emit((dict(results), dict(fits), (j + 1) / len(gammas)))
    return job


def _check_job(scenario):
    def job(cancel, emit):
        if cancel.is_set():
            return
        # not cancellable inside; small (CHECK_PATHS paths), and a stale result is dropped
        emit((scenario, engine.check_step(scenario, n_paths=CHECK_PATHS)))
    return job


def _exact_job(scenario):
    def job(cancel, emit):
        if cancel.is_set():
            return
        horizon = scenario.n_steps * scenario.dt
        t = np.linspace(0.0, horizon, EXACT_POINTS)
        values = engine.exact_second_moment(scenario, t, quantity="component_error")
        emit({"scenario": scenario, "t": t, "component_error": values})
    return job


class _InputErrors(engine.ScenarioError):
    """Several matrix texts failed to parse at once."""

    def __init__(self, errors: dict, field: str):
        self.errors = errors
        super().__init__(field, errors[field])


def _dense(W):
    return W.toarray() if hasattr(W, "toarray") else np.asarray(W)


def _shape(M) -> str:
    return "×".join(str(k) for k in np.shape(M))
