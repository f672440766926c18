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

import numpy as np
import param

import engine
from app.render.textmatrix import MatrixTextError, parse_matrix, resize_matrix
from app.server.serving import LIMITS
from app.state.jobs import (
    RunTimeLimit,
    check_caps,
    check_loadable,
    describe_error,
)
from app.state.runs import LIVE_WORK, Runs

log = logging.getLogger(__name__)

__all__ = ["LIVE_WORK", "SLIDER_FIELDS", "ExplorerState", "RunTimeLimit", "check_caps",
           "check_loadable", "describe_error"]

#: The fields the sliders drag.
SLIDER_FIELDS = ("noise_scale", "gamma", "mu", "k1", "k2")


def _same_graph(a, b) -> bool:
    A, B = engine.graphs.to_dense(a), engine.graphs.to_dense(b)
    return A.shape == B.shape and np.array_equal(A, B)


def fit_sizes(base: engine.Scenario, changes: dict) -> dict:
    """``changes`` plus what a change of N or n makes necessary: per-agent c(0) becomes its
    mean, and x(0), P, K, Γ of the wrong shape are dropped (x(0) is then drawn at random)."""
    out = dict(changes)
    A = np.asarray(out.get("A", base.A))
    B = np.asarray(out.get("B", base.B))
    N = engine.graphs.to_dense(out.get("adjacency", base.adjacency)).shape[0]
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
    """The state of one dashboard session; ``runs`` (a :class:`~app.state.runs.Runs` it owns)
    runs the current inputs and writes the run parameters declared here."""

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
    activity = param.String("", doc="what the run in progress does while it has nothing new "
                                    "to draw (compiling the kernels, seconds so far)")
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
        self._graph_memo: tuple[object, object] | None = None  # (adjacency, its analysis)
        self.runs = Runs(self, schedule)
        self.param.watch(self._on_compare_inputs, ["compare_gammas", "compare_enabled"])
        self.param.update(**self._derive(self.scenario))
        self.runs.follow(self.scenario)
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

    def settle(self, name: str | None = None, value: float | None = None) -> None:
        """The thumb rests (at ``value`` of field ``name``, when given): run in full what ran
        as a preview, and record the change.

        One browser message may hold the rest and the last move, in either order: the rest
        takes the slider's newest value itself, so a move handled after it is a no-op."""
        if name is not None:
            before = self.scenario
            if not self._set({name: value}, live=False) or self.scenario is not before:
                return  # refused, or a new settled change (run in full, recorded)
        if self.runnable:
            self.runs.settled()
        self.revision += 1

    def refuse(self, name: str, message: str) -> None:
        """The value typed for ``name`` is not even of the field's kind (an empty number box):
        say ``message`` by the field; nothing runs until it is fixed."""
        self.errors = {**self.errors, name: message}
        self._not_runnable()

    def set_matrix(self, name: str, text: str) -> bool:
        """A, B or C typed as text; a new size of A resizes B and C (with a notice)."""
        try:
            M = parse_matrix(text, name)
        except MatrixTextError as exc:
            self.refuse(name, str(exc))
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
        self.runs.follow(scenario)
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
        return res.scenario == sc or res.scenario == self.preview_of(sc)

    @property
    def comparison_is_current(self) -> bool:
        base = self.comparison_base
        return (bool(self.comparison) and self.runnable and self.compare_enabled
                and base is not None and base == self.scenario.replace(gamma=0.0))

    def _derive(self, scenario) -> dict:
        """Graph facts and theorem report of ``scenario`` (cheap: done at once)."""
        adjacency = scenario.adjacency
        graph_error = ""
        memo = self._graph_memo
        if memo is not None and (memo[0] is adjacency or _same_graph(memo[0], adjacency)):
            graph = memo[1]
        else:
            try:
                graph = engine.analyze_graph(engine.graphs.to_dense(adjacency))
                self._graph_memo = (adjacency, graph)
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
        self.runs.invalidate()

    def _on_compare_inputs(self, *events) -> None:
        self.revision += 1
        if self.runnable:
            self.runs.run_comparison()

    # ================================================================ the page's run actions
    def run(self, live: bool = False) -> None:
        """(Re)start the runs of the current inputs (see :meth:`Runs.run`)."""
        self.runs.run(live=live)

    def rerun(self) -> None:
        """Run again even if nothing changed (button)."""
        self.runs.rerun()

    def reseed(self) -> None:
        """A fresh random realisation: the next seed."""
        self.set(seed=self.scenario.seed + 1)

    def stop(self) -> None:
        """Stop the simulation and the comparison; keep the paths already finished."""
        self.runs.stop()

    def cancel_runs(self) -> None:
        """The page's connection is gone: every run stops at its kernel's next step check."""
        self.runs.cancel()

    def check_dt(self) -> None:
        """Start ``engine.check_step`` on the current scenario in the background."""
        self.runs.check_dt()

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

    def preview_of(self, scenario: engine.Scenario) -> engine.Scenario | None:
        return self.runs.preview_of(scenario)

    def status(self) -> tuple[str, str]:
        return self.runs.status()

    def status_text(self) -> str:
        return self.runs.status()[1]

    def divergence_message(self) -> str:
        return self.runs.divergence_message()

    @property
    def busy(self) -> bool:
        return self.runs.busy

    def wait_idle(self, timeout: float = 120.0) -> bool:
        """Block until every run has finished and delivered (for tests and notebooks)."""
        return self.runs.wait_idle(timeout)

    def close(self) -> None:
        """The session ended: stop and forget the runs, release its results and cache."""
        self.runs.close()
