"""Parameter sweeps: a grid of scenarios run as Dask tasks (one per cell, small cells batched),
results in a zarr store.

:func:`sweep` takes a base :class:`~engine.Scenario` and ``axes`` (Scenario field → values),
builds and validates every cell's scenario up front, runs the cells on a Dask distributed
cluster (an in-process :class:`distributed.LocalCluster` of worker processes by default) and
returns an :class:`xarray.Dataset` with one dimension per axis plus ``seed``.

Cell k's numbers are those of ``engine.simulate(cell_scenario)`` bit for bit, whatever the number
of workers, the batching of cells into tasks or the order they finish in: a task receives only
its cells' scenario JSON, and the engine's paths depend on (seed, path index) alone. With
``store=`` finished cells are written to a zarr store as they arrive (at most every
:data:`STORE_WRITE_SECONDS`; their numbers' chunks, then their ``done`` flags'), so an
interrupted sweep resumes from the store without recomputing a stored cell. The store is the
returned Dataset itself (``engine._sweep_store``): ``xarray.open_zarr(store)`` gives it back.

distributed, xarray and zarr are imported lazily: ``import engine`` stays fast.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import hashlib
import itertools
import json
import math
import os
import signal
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._sweep_store import (  # noqa: F401  (STORE_FORMAT, THEOREM_KEYS, open_store: API)
    STORE_FORMAT,
    THEOREM_KEYS,
    Store,
    dataset,
    empty_table,
    open_store,
    theorem_code,
)
from .errors import EngineError, ScenarioError
from .scenario import Scenario

#: Scenario fields that hold arrays or pairs, so they cannot be a sweep axis.
NON_SCALAR_FIELDS = ("A", "B", "C", "adjacency", "x0", "x0_range", "K", "Gamma", "P")
#: The graph-family axis: N agents of the generator named by ``graph`` (engine.presets.GRAPHS).
GRAPH_AXIS = "n_agents"
#: Default tolerance on |ϑ(T)|² for ``consensus_fraction``.
DEFAULT_TOLERANCE = 1e-6
#: Upper bound on ``seeds`` and on the number of cells.
MAX_SEEDS = 100_000
MAX_CELLS = 200_000
#: Work of a task, in agent-path-steps, below which small cells are batched into one task:
#: a default cell's (6 agents × 100 paths × 10,000 steps), so that Dask's few milliseconds per
#: task stay a few per cent of a task.
TASK_WORK = 6_000_000
#: At most this many cells per task, and at least this many tasks per worker.
MAX_TASK_CELLS = 64
TASKS_PER_WORKER = 4
#: Least time between two writes of finished cells to the store (a write rewrites one chunk of
#: every variable); a cancel, Ctrl-C, an error or the end writes what is left at once.
STORE_WRITE_SECONDS = 0.25
#: Numba threads per task on LocalCluster workers (one worker process per core, one thread
#: each: workers × threads = cores). Read by the task, which sets it for its own thread; a
#: ``NUMBA_NUM_THREADS`` set by the Nanny would come too late (see :func:`_limit_numba_threads`).
THREADS_ENV = "ENGINE_SWEEP_NUMBA_THREADS"
WORKER_ENV = {THREADS_ENV: "1"}


# ---- metrics --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Metric:
    """One per-cell quantity of a sweep: its name, meaning, and whether it needs a run."""

    name: str
    description: str
    needs_run: bool = True
    units: str = "1"


#: E|ϑ(0)|² / E|ϑ(T)|² at or above this: "the agents agree" (the explorer's verdict,
#: app.summary.AGREE = 1e-2 on the inverse ratio).
AGREE_FALL = 100.0

METRICS: dict[str, Metric] = {m.name: m for m in (
    Metric("fall", "E|ϑ(0)|² / E|ϑ(T)|², the factor by which the mean-square disagreement "
                   f"falls over the horizon (≥ {AGREE_FALL:g}: the agents agree, the "
                   "explorer's verdict)"),
    Metric("rate", "fitted decay rate of E|ϑ|² (engine.fit_rate(result).rate)",
           units="1/model time unit"),
    Metric("ms_ratio", "E|ϑ(T)|² / E|ϑ(0)|² (ms_disagreement[-1] / ms_disagreement[0])"),
    Metric("consensus_fraction", "fraction of paths with |ϑ(T)|² < tolerance (diverged paths "
                                 "count as not reaching it)"),
    Metric("final_gain", "mean over agents of E c_i(T) (mean_gain[-1].mean())"),
    Metric("max_input", "largest |u_i| over agents, recorded times and non-diverged paths"),
    Metric("diverged_fraction", "n_diverged / n_paths_done"),
    Metric("theorem", "theorems of the paper whose every condition holds ('+'-joined keys, "
                      "'none')", needs_run=False),
    Metric("delta", "guaranteed m.s. rate δ = 1/λmax(P) where Theorem 3.2 applies, else NaN",
           needs_run=False, units="1/model time unit"),
    Metric("rate_low", "lower end of the 95 % interval of `rate` (engine.fit_rate(result)"
                       ".rate_low; NaN where it does not exist)", units="1/model time unit"),
    Metric("rate_high", "upper end of the 95 % interval of `rate` (fit_rate(result).rate_high)",
           units="1/model time unit"),
    Metric("heavy_tail_share", "share of the records at which the sample flags E|ϑ|² or a "
                               "component's mean-square error as heavy-tailed "
                               "(result.heavy_tail_share)"),
    Metric("tail_warning", "analytic heavy-tail verdict, whatever the sample: 2 lottery (a "
                           "mode's E|ϑ|² grows while its paths decay), 1 interval (its variance "
                           "of |ϑ|² grows while paths decay), 0 none (engine.analyze_tails)",
           needs_run=False),
)}
#: The metric a sweep's heat map and summary show first.
DEFAULT_METRIC = "fall"
#: Codes of ``tail_warning``.
TAIL_LEVEL_CODES = {None: 0, "interval": 1, "lottery": 2}


def _tail_code(scenario: Scenario, K) -> float:
    """``tail_warning`` of a cell; NaN where the SARE has no solution (no gains to judge)."""
    from ._tails import analyze_tails
    from .errors import SareError

    try:
        return float(TAIL_LEVEL_CODES[analyze_tails(scenario, K).level])
    except SareError:
        return math.nan



def cell_metrics(result, report, metrics: Sequence[str], tolerance: float,
                 scenario: Scenario | None = None) -> dict[str, float]:
    """The sweep's metrics of one run.

    Parameters
    ----------
    result : engine.Result or None
        ``engine.simulate(cell)``; None when no requested metric needs a run.
    report : engine.TheoremReport
        ``engine.check_theorems(cell)``.
    metrics : sequence of str
        Names from :data:`METRICS`.
    tolerance : float
        Threshold on |ϑ(T)|² for ``consensus_fraction``.
    scenario : engine.Scenario, optional
        The cell (needed by ``tail_warning`` when ``result`` is None).

    Returns
    -------
    dict
        name → float (``theorem`` as an integer bitmask over :data:`THEOREM_KEYS`, which
        the Dataset turns into one boolean variable per theorem).
    """
    out: dict[str, float] = {}
    fit = None
    for name in metrics:
        if name == "fall":
            with np.errstate(divide="ignore", invalid="ignore"):
                out[name] = float(np.float64(result.ms_disagreement[0])
                                  / np.float64(result.ms_disagreement[-1]))
        elif name in ("rate", "rate_low", "rate_high"):
            if fit is None:
                from .theory import fit_rate

                fit = fit_rate(result)
            out[name] = float(getattr(fit, name))
        elif name == "heavy_tail_share":
            share = result.heavy_tail_share
            out[name] = math.nan if share is None else float(share)
        elif name == "tail_warning":
            out[name] = _tail_code(result.scenario if scenario is None else scenario,
                                   None if result is None else result.gains.K)
        elif name == "ms_ratio":
            with np.errstate(divide="ignore", invalid="ignore"):
                out[name] = float(np.float64(result.ms_disagreement[-1])
                                  / np.float64(result.ms_disagreement[0]))
        elif name == "consensus_fraction":
            final = np.asarray(result.final_disagreement)
            # NaN (diverged) compares False: a diverged path did not reach consensus
            out[name] = float(np.count_nonzero(final < tolerance) / final.size)
        elif name == "final_gain":
            out[name] = float(result.mean_gain[-1].mean())
        elif name == "max_input":
            peaks = np.asarray(result.max_input_norm)
            finite = peaks[~np.isnan(peaks)]
            out[name] = float(finite.max()) if finite.size else math.nan
        elif name == "diverged_fraction":
            out[name] = result.n_diverged / result.n_paths_done
        elif name == "theorem":
            out[name] = theorem_code(report.applicable)
        elif name == "delta":
            guaranteed = report.rate_guaranteed and report.delta is not None
            out[name] = float(report.delta) if guaranteed else math.nan
        else:  # pragma: no cover - names are validated by SweepSpec
            raise KeyError(name)
    return out


def _limit_numba_threads() -> int:
    """Set the calling (task) thread's numba thread count to ``$ENGINE_SWEEP_NUMBA_THREADS``
    (LocalCluster workers: 1); return the count the engine will use.

    Not ``NUMBA_NUM_THREADS``: a Nanny sets its ``env`` only after spawning the worker, and
    spawn first re-imports the parent's ``__main__`` (``python -m engine ...`` imports numba).
    numba would then have read its thread count before the variable was set, and would refuse
    the changed variable at its next compilation ("Cannot set NUMBA_NUM_THREADS to a different
    value once the threads have been launched"). ``numba.set_num_threads`` is per thread and
    leaves numba's configuration alone.
    """
    import numba

    wanted = os.environ.get(THREADS_ENV, "")
    if wanted.isdigit() and 1 <= int(wanted) < numba.get_num_threads():
        numba.set_num_threads(int(wanted))
    return numba.get_num_threads()


def _run_cell(cell_json: str, metrics: tuple[str, ...], tolerance: float) -> dict[str, float]:
    """Simulate one cell (given as Scenario JSON) and return its metric dict."""
    from ._simulate import simulate
    from .theory import check_theorems

    _limit_numba_threads()
    scenario = Scenario.from_json(cell_json)
    needs_run = any(METRICS[name].needs_run for name in metrics)
    result = simulate(scenario) if needs_run else None
    return cell_metrics(result, check_theorems(scenario), metrics, tolerance, scenario)


def _run_cells(cells_json: tuple[str, ...], metrics: tuple[str, ...],
               tolerance: float) -> list[dict[str, float]]:
    """Dask task: :func:`_run_cell` on each cell of a batch (one cell, or several small ones)."""
    return [_run_cell(cell, metrics, tolerance) for cell in cells_json]


def plan_tasks(cells: Sequence[Scenario], todo: Sequence[int], n_workers: int,
               max_cells: int = MAX_TASK_CELLS) -> list[list[int]]:
    """Group the cells ``todo`` (in order) into tasks.

    A cell of at least :data:`TASK_WORK` agent-path-steps (a default cell's work) is a task of
    its own; smaller consecutive cells share a task until their work reaches it, at most
    ``max_cells`` cells, and never so many that there are fewer than
    ``TASKS_PER_WORKER × n_workers`` tasks (the workers must stay balanced to the end).
    Batching only changes which process runs a cell, never its numbers.
    """
    cap = max(1, min(max_cells, len(todo) // max(1, TASKS_PER_WORKER * n_workers)))
    tasks: list[list[int]] = []
    current: list[int] = []
    work = 0
    for k in todo:
        cell = cells[k]
        cost = cell.n_agents * cell.n_paths * cell.n_steps
        if cost >= TASK_WORK:
            if current:
                tasks.append(current)
                current, work = [], 0
            tasks.append([k])
            continue
        current.append(k)
        work += cost
        if work >= TASK_WORK or len(current) >= cap:
            tasks.append(current)
            current, work = [], 0
    if current:
        tasks.append(current)
    return tasks


# ---- the spec -------------------------------------------------------------------------------
def derive_seeds(base_seed: int, count: int) -> tuple[int, ...]:
    """``count`` distinct seeds from ``SeedSequence(base_seed).spawn(...)``.

    Child j gives ``generate_state(1, uint32)[0] >> 1`` (31 bits: they fit NetCDF-3's int32);
    a value equal to an earlier one (probability ~count²/2³²) is skipped for the next child,
    so the seeds of ``count`` are always a prefix of those of ``count + 1``.
    """
    root = np.random.SeedSequence(base_seed)
    seeds: list[int] = []
    while len(seeds) < count:
        for child in root.spawn(count - len(seeds)):
            value = int(child.generate_state(1, np.uint32)[0] >> 1)
            if value not in seeds:
                seeds.append(value)
    return tuple(seeds[:count])


def _scalar(axis: str, value: Any) -> int | float | str:
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise ScenarioError(axis, f"axis values must be numbers or strings, found {value!r:.80}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ScenarioError(axis, f"axis values must be finite, found {value}")
    return value


def _axis_values(axis: str, values: Any) -> tuple:
    if isinstance(values, (str, bytes, Mapping)) or not isinstance(values, (Sequence,
                                                                             np.ndarray)):
        raise ScenarioError(axis, f"must be a list of values, found {values!r:.80}")
    out = tuple(_scalar(axis, v) for v in values)
    if not out:
        raise ScenarioError(axis, "must have at least one value, found an empty list")
    kinds = {isinstance(v, str) for v in out}
    if len(kinds) > 1:
        raise ScenarioError(axis, "values must be all numbers or all strings")
    seen: set = set()
    for v in out:
        if v in seen:
            raise ScenarioError(axis, f"value {v!r} appears twice (coordinates must be unique)")
        seen.add(v)
    return out


@dataclass(frozen=True, eq=False)
class SweepSpec:
    """A validated sweep: base scenario, axes, seeds, metrics; every cell built.

    Build with :meth:`build` (keyword arguments of :func:`sweep`) or :meth:`from_dict` (the CLI's
    JSON). Dimensions are the axes in the given order, then ``seed``; cell k is the k-th entry
    of the grid in C order.
    """

    scenario: Scenario
    axes: dict[str, tuple]
    seeds: int
    metrics: tuple[str, ...]
    graph: str | None
    tolerance: float
    seed_values: tuple[int, ...]
    cells: tuple[Scenario, ...]

    @property
    def dims(self) -> tuple[str, ...]:
        """Dimension names: the axes, then ``seed``."""
        return (*self.axes, "seed")

    @property
    def shape(self) -> tuple[int, ...]:
        """Grid shape, one entry per dimension."""
        return (*(len(v) for v in self.axes.values()), self.seeds)

    @property
    def n_cells(self) -> int:
        return len(self.cells)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready spec (the CLI's file format); :meth:`from_dict` reads it back."""
        return {"scenario": self.scenario.to_dict(), "axes": {k: list(v) for k, v in
                                                              self.axes.items()},
                "seeds": self.seeds, "metrics": list(self.metrics), "graph": self.graph,
                "tolerance": self.tolerance}

    def tag(self) -> str:
        """Short hash of the spec (names the Dask keys of its cells)."""
        text = json.dumps(self.to_dict(), sort_keys=True)
        return hashlib.sha1(text.encode()).hexdigest()[:12]

    @classmethod
    def from_dict(cls, data: Any) -> SweepSpec:
        """Validate the CLI's spec object ``{"scenario", "axes", "seeds", "metrics", "graph",
        "tolerance"}`` (only ``axes`` is required); errors name the field."""
        if not isinstance(data, dict):
            raise ScenarioError("spec", f"must be a JSON object, found {type(data).__name__}")
        known = ("scenario", "axes", "seeds", "metrics", "graph", "tolerance")
        for key in data:
            if key not in known:
                raise ScenarioError(str(key), f"is not a key of a sweep spec (expected "
                                              f"{', '.join(known)})")
        if "axes" not in data:
            raise ScenarioError("axes", "is missing from the spec")
        try:
            scenario = Scenario.from_dict(data.get("scenario", {}))
        except ScenarioError as exc:
            if exc.field == "scenario":
                raise
            raise ScenarioError(f"scenario.{exc.field}", _message(exc)) from exc
        return cls.build(scenario, data["axes"], seeds=data.get("seeds", 1),
                         metrics=data.get("metrics"), graph=data.get("graph"),
                         tolerance=data.get("tolerance", DEFAULT_TOLERANCE))

    @classmethod
    def build(cls, scenario: Scenario, axes: Mapping[str, Sequence], *, seeds: int = 1,
              metrics: Sequence[str] | None = None, graph: str | None = None,
              tolerance: float = DEFAULT_TOLERANCE) -> SweepSpec:
        """Validate everything, in a fixed order, and build every cell's Scenario."""
        if not isinstance(scenario, Scenario):
            raise ScenarioError("scenario", f"must be an engine.Scenario, found "
                                            f"{type(scenario).__name__}")
        if not isinstance(axes, Mapping):
            raise ScenarioError("axes", f"must map Scenario field names to lists of values, "
                                        f"found {type(axes).__name__}")
        fields = [f.name for f in dataclasses.fields(Scenario)]
        sweepable = [f for f in fields if f not in NON_SCALAR_FIELDS and f != "seed"]
        clean: dict[str, tuple] = {}
        for axis, values in axes.items():
            if axis == "seed":
                raise ScenarioError("seed", "cannot be an axis: use `seeds` (seeds derived from "
                                            "the scenario's seed form the `seed` dimension)")
            if axis in NON_SCALAR_FIELDS:
                raise ScenarioError(axis, f"holds an array, so it cannot be a sweep axis; "
                                          f"sweep the graph family with `{GRAPH_AXIS}` and "
                                          f"`graph`")
            if axis not in sweepable and axis != GRAPH_AXIS:
                raise ScenarioError(axis, f"is not a sweepable Scenario field (expected one of "
                                          f"{', '.join(sweepable)}, or {GRAPH_AXIS})")
            clean[axis] = _axis_values(axis, values)
        if graph is not None:
            from .presets import GRAPHS

            if graph not in GRAPHS:
                raise ScenarioError("graph", f"must be one of {', '.join(map(repr, GRAPHS))}; "
                                             f"found {graph!r:.80}")
            if GRAPH_AXIS not in clean:
                raise ScenarioError("graph", f"names the generator of the `{GRAPH_AXIS}` axis, "
                                             f"but the axes have no `{GRAPH_AXIS}`")
        elif GRAPH_AXIS in clean:
            raise ScenarioError(GRAPH_AXIS, "needs `graph`, the name of a generator in "
                                            "engine.presets.GRAPHS (e.g. 'ring')")
        if GRAPH_AXIS in clean:
            for n in clean[GRAPH_AXIS]:
                if not isinstance(n, int) or n < 2:
                    raise ScenarioError(GRAPH_AXIS, f"values must be integers ≥ 2, found {n!r}")
        if isinstance(seeds, bool) or not isinstance(seeds, (int, np.integer)) or not (
                1 <= seeds <= MAX_SEEDS):
            raise ScenarioError("seeds", f"must be an integer between 1 and {MAX_SEEDS}, "
                                         f"found {seeds!r:.80}")
        seeds = int(seeds)
        if metrics is None:
            names = tuple(METRICS)
        else:
            if isinstance(metrics, str) or not isinstance(metrics, Sequence):
                raise ScenarioError("metrics", f"must be a list of metric names, found "
                                               f"{metrics!r:.80}")
            names = tuple(metrics)
            if not names:
                raise ScenarioError("metrics", "must name at least one metric")
            for name in names:
                if name not in METRICS:
                    raise ScenarioError("metrics", f"unknown metric {name!r:.80}; expected "
                                                   f"some of {', '.join(METRICS)}")
            if len(set(names)) != len(names):
                raise ScenarioError("metrics", "names a metric twice")
        if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float)) or not (
                math.isfinite(tolerance) and tolerance > 0):
            raise ScenarioError("tolerance", f"must be a finite number > 0, found "
                                             f"{tolerance!r:.80}")
        n_cells = math.prod(len(v) for v in clean.values()) * seeds
        if n_cells > MAX_CELLS:
            raise ScenarioError("axes", f"the grid has {n_cells} cells; at most {MAX_CELLS} "
                                        f"are allowed")
        seed_values = derive_seeds(scenario.seed, seeds)
        cells = _build_cells(scenario, clean, graph, seed_values)
        return cls(scenario=scenario, axes=clean, seeds=seeds, metrics=names, graph=graph,
                   tolerance=float(tolerance), seed_values=seed_values, cells=cells)


def _message(exc: ScenarioError) -> str:
    """The message of a ScenarioError without its "`field`: " prefix."""
    text = str(exc)
    prefix = f"`{exc.field}`: "
    return text[len(prefix):] if text.startswith(prefix) else text


def _changes(base: dict, point: Mapping[str, Any], graph: str | None) -> dict:
    data = dict(base)
    for axis, value in point.items():
        if axis == GRAPH_AXIS:
            from .presets import GRAPHS

            W = np.asarray(GRAPHS[graph](value), dtype=float)
            if W.shape != (value, value):
                raise ScenarioError(GRAPH_AXIS, f"graph {graph!r} has a fixed size "
                                                f"{W.shape[0]}, found n_agents = {value}")
            data["adjacency"] = W.tolist()
        else:
            data[axis] = value
    return data


def _try_cell(base: dict, point: Mapping[str, Any], graph: str | None) -> Scenario:
    from ._simulate import protocol_gains
    from .errors import SareError

    scenario = Scenario.from_dict(_changes(base, point, graph))
    try:
        protocol_gains(scenario)
    except SareError as exc:
        # a cell the simulator would refuse: found now, before any work is sent
        raise ScenarioError("scenario", f"the SARE has no solution: {exc}") from exc
    return scenario


def _build_cells(base: Scenario, axes: dict[str, tuple], graph: str | None,
                 seed_values: tuple[int, ...]) -> tuple[Scenario, ...]:
    """Every cell's Scenario in C order; a refused cell raises ScenarioError naming the axis
    (the one whose value alone is refused, else the first) and the value."""
    data = base.to_dict()
    cells = []
    names = list(axes)
    for combo in itertools.product(*axes.values()):
        point = dict(zip(names, combo, strict=True))
        try:
            cell = _try_cell(data, point, graph)
        except (ScenarioError, EngineError) as exc:
            raise _blame(data, point, graph, exc) from exc
        for seed in seed_values:
            cells.append(cell.replace(seed=seed))
    return tuple(cells)


def _blame(data: dict, point: dict, graph: str | None, exc: Exception) -> ScenarioError:
    inner = f"`{exc.field}`: {_message(exc)}" if isinstance(exc, ScenarioError) else str(exc)
    culprit = next(iter(point))
    if isinstance(exc, ScenarioError) and exc.field in point:
        culprit = exc.field
    else:
        for axis, value in point.items():
            try:
                _try_cell(data, {axis: value}, graph)
            except (ScenarioError, EngineError):
                culprit = axis
                break
    where = ", ".join(f"{k} = {v!r}" for k, v in point.items())
    return ScenarioError(culprit, f"value {point[culprit]!r} is refused (cell {where}): {inner}")


# ---- running --------------------------------------------------------------------------------
def worker_count() -> int:
    """Cores this process may use (the LocalCluster's number of worker processes)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def dask_setup(worker) -> None:
    """Preload hook of LocalCluster workers: Ctrl-C reaches the whole process group, and the
    client, not the worker, handles it (it stops the sweep and closes the cluster)."""
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the process's main thread: keep the default
        pass


#: Dask settings of the LocalCluster: its diagnostics poll less often (event-loop tick every
#: 20 ms, system and memory monitors every 0.5 s and 0.1 s by default), which halves the CPU
#: an idle cluster takes (measured ~14 % -> ~7 % of a core for 2 workers), CPU the cells use.
QUIET_CLUSTER = {"distributed.admin.tick.interval": "1s",
                 "distributed.admin.system-monitor.interval": "2s",
                 "distributed.worker.memory.monitor-interval": "1s"}


#: Where a LocalCluster listens: every port (scheduler, its HTTP server, workers, nannies) on
#: the loopback interface only, so a server started with ``--address 0.0.0.0`` exposes none of
#: them; no dashboard. The scheduler keeps its HTTP server (health checks) on a free port.
LOOPBACK_CLUSTER = {"host": "127.0.0.1", "dashboard_address": None,
                    "scheduler_kwargs": {"dashboard_address": "127.0.0.1:0"}}


def local_cluster(n_workers: int | None = None, preload: Sequence[str] = ()):
    """A LocalCluster of ``n_workers`` worker processes (default: one per core), one thread
    and one numba thread each, listening on 127.0.0.1 only (:data:`LOOPBACK_CLUSTER`);
    ``preload`` adds worker preloads to this module's."""
    import dask
    from distributed import LocalCluster

    with dask.config.set(QUIET_CLUSTER):  # read when the scheduler and nannies are created
        return LocalCluster(n_workers=n_workers or worker_count(), threads_per_worker=1,
                            processes=True, env=dict(WORKER_ENV),
                            preload=[__name__, *preload], **copy.deepcopy(LOOPBACK_CLUSTER))


@contextlib.contextmanager
def _connect(client, n_cells: int):
    """Yield a distributed Client: ``client`` itself, one to an address, or a LocalCluster's."""
    import dask
    from distributed import Client

    if isinstance(client, Client):
        yield client
        return
    address = client if isinstance(client, str) else dask.config.get("scheduler-address",
                                                                      None)
    if client is not None and not isinstance(client, str):
        raise ScenarioError("client", f"must be None, a scheduler address or a "
                                      f"distributed.Client, found {type(client).__name__}")
    if address:
        try:
            own = Client(address)  # waits distributed.comm.timeouts.connect (Dask config)
        except (OSError, TimeoutError) as exc:
            raise ScenarioError("client", f"cannot reach the Dask scheduler at {address!r}: "
                                          f"{exc}") from exc
        with own:
            yield own
        return
    with local_cluster(min(worker_count(), max(1, n_cells))) as cluster, Client(cluster) as own:
        yield own


def run_sweep(spec: SweepSpec, *, client=None, store: str | os.PathLike | None = None,
              progress: Callable[[int, int], None] | None = None, cancel=None,
              max_task_cells: int = MAX_TASK_CELLS):
    """Run a validated :class:`SweepSpec` (see :func:`sweep`) and return its Dataset.

    ``max_task_cells`` bounds the small cells batched into one Dask task (see
    :func:`plan_tasks`; 1 gives one task per cell).
    """
    start = time.perf_counter()
    book = Store.open(store, spec) if store is not None else None  # refuses another spec
    table = book.table if book is not None else empty_table(spec)
    todo = [k for k, row in enumerate(table.reshape(spec.n_cells, -1)) if row[0] != 1.0]
    if progress is not None:
        progress(spec.n_cells - len(todo), spec.n_cells)
    ds = None
    try:
        if todo and not (cancel is not None and cancel.is_set()):
            with _connect(client, len(todo)) as dask_client:
                if store is not None and book is None:
                    # created once a cluster is there: a failed connection leaves no store
                    book = Store.create(store, spec)
                    table = book.table
                # a view (table is C-contiguous): row k is cell k
                rows = table.reshape(spec.n_cells, -1)
                _execute(dask_client, spec, todo, rows, book, progress, cancel,
                         max_task_cells)
        elif store is not None and book is None:
            book = Store.create(store, spec)
        ds = dataset(spec, table, elapsed=time.perf_counter() - start)
    finally:
        if book is not None:  # the store's attributes say what it holds, even after an error
            book.finish(ds if ds is not None else dataset(spec, table))
    return ds


def _execute(client, spec, todo, rows, book, progress, cancel, max_task_cells) -> None:
    from distributed import as_completed

    tag = spec.tag()
    n_workers = max(1, sum(client.nthreads().values()))  # task slots of the cluster
    tasks = plan_tasks(spec.cells, todo, n_workers, max_task_cells)
    keys = [f"engine-sweep-{tag}-{task[0]}-{len(task)}" for task in tasks]
    by_key = dict(zip(keys, tasks, strict=True))
    # a task receives its cells' Scenario JSON (a few kB each) and returns small metric dicts
    futures = client.map(_run_cells, [tuple(spec.cells[k].to_json() for k in task)
                                      for task in tasks],
                         metrics=spec.metrics, tolerance=spec.tolerance, key=keys, pure=False)
    pending = as_completed(futures)
    del futures  # as_completed holds them; a task's future is dropped once it is stored
    n_done = spec.n_cells - len(todo)
    wait = 0.001
    unwritten: list[int] = []  # finished cells not in the store yet
    last_write = -math.inf  # the first batch is written at once
    try:
        while not pending.is_empty():
            if cancel is not None and cancel.is_set():
                break
            batch = pending.next_batch(block=False)
            if not batch:
                # polled (not a blocking next()) so that `cancel` is seen while cells run
                time.sleep(wait)
                wait = min(2 * wait, 0.02)
                continue
            wait = 0.001
            done_now = [f for f in batch if f.status == "finished"]
            failed = [f for f in batch if f.status != "finished"]
            finished = []
            # one request for the whole batch's results, not one per task
            for future, outcomes in zip(done_now, client.gather(done_now), strict=True):
                for k, outcome in zip(by_key[future.key], outcomes, strict=True):
                    rows[k, 1:] = [outcome[name] for name in spec.metrics]
                    rows[k, 0] = 1.0
                    finished.append(k)
            n_done += len(finished)
            unwritten += finished
            if book is not None and unwritten and (
                    failed or pending.is_empty()
                    or time.monotonic() - last_write >= STORE_WRITE_SECONDS):
                book.write(unwritten)  # before any error below: the batch's good cells stay
                unwritten, last_write = [], time.monotonic()
            if failed:
                failed[0].result()  # re-raises the cell's exception with its traceback
                raise EngineError(f"sweep task {failed[0].key} ended with status "
                                  f"{failed[0].status!r}")
            if progress is not None:
                progress(n_done, spec.n_cells)
    finally:
        if book is not None and unwritten:  # a cancel, Ctrl-C or error: store what finished
            book.write(unwritten)
        with pending.lock:
            unfinished = list(pending.futures)
        if unfinished:
            client.cancel(unfinished)
        pending.clear()


def sweep(scenario: Scenario, axes: Mapping[str, Sequence], *, seeds: int = 1,
          metrics: Sequence[str] | None = None, graph: str | None = None,
          tolerance: float = DEFAULT_TOLERANCE, client=None,
          store: str | os.PathLike | None = None,
          progress: Callable[[int, int], None] | None = None, cancel=None):
    """Run a grid of scenarios on Dask distributed and return their metrics.

    Every cell's Scenario is built and validated first; then the cells run as Dask tasks (one
    per cell, small cells batched, see :func:`plan_tasks`), each receiving its cells' Scenario
    JSON and returning one small metric dict per cell. Cell k's numbers equal those of
    ``engine.simulate(cell_k)`` bit for bit.

    Example::

        >>> ds = sweep(engine.Scenario(T=5.0), {"gamma": [0.0, 1.0], "noise_scale": [0.5, 1.5]},
        ...            seeds=4, store="gamma-noise.zarr")          # doctest: +SKIP
        >>> (ds["fall"] >= AGREE_FALL).mean("seed")               # doctest: +SKIP

    Parameters
    ----------
    scenario : engine.Scenario
        The base scenario; every cell is ``scenario`` with the axis values (and a seed) set.
    axes : mapping of str to list
        Scenario field → values, e.g. ``{"gamma": [0, 1, 2], "noise_scale": [0.5, 1.0]}``.
        Any scalar field (``gamma``, ``mu``, ``k1``, ``k2``, ``c0``, ``noise_scale``, ``T``,
        ``dt``, ``n_paths``, ``scheme``, ``protocol``, ``noise``, ...) except ``seed``; plus
        ``"n_agents"``, the graph family axis, whose cells use ``graph``'s generator.
    seeds : int
        Seeds per grid point: ``derive_seeds(scenario.seed, seeds)`` (SeedSequence spawn).
    metrics : list of str or None
        Names from :data:`METRICS` (None: all).
    graph : str or None
        Name in ``engine.presets.GRAPHS`` (e.g. ``"ring"``); required with an ``n_agents``
        axis, refused without one.
    tolerance : float
        ``consensus_fraction`` counts paths with |ϑ(T)|² < ``tolerance``.
    client : None, str or distributed.Client
        None: ``DASK_SCHEDULER_ADDRESS`` (Dask's ``scheduler-address`` config) if set, else an
        in-process LocalCluster of one worker process per core (one thread, one numba thread
        each), closed at the end. A str is a scheduler address (``"tcp://host:8786"``).
    store : path or None
        A zarr store (directory). Finished cells are written as they arrive (at most every
        :data:`STORE_WRITE_SECONDS`, all of them when the sweep ends or stops); if the store
        exists with the same spec, its finished cells are kept and only the others are run;
        a different spec raises :class:`~engine.ScenarioError` (field ``"store"``).
    progress : callable or None
        ``progress(done_cells, total_cells)`` after every batch of finished cells.
    cancel : object with ``is_set()`` or None
        When set, unfinished cells are cancelled and the partial Dataset is returned.

    Returns
    -------
    xarray.Dataset
        Dimensions: the axes in order, then ``seed`` (coordinate: the seeds used), with
        ``long_name`` and ``units``. Variables (shape = the grid): the metrics (float64, with
        ``long_name`` and ``units``), the metric ``theorem`` as one boolean ``applies_<key>``
        per key of :data:`THEOREM_KEYS`, and ``done`` (bool). Attributes: ``format``,
        ``spec`` (JSON), ``graph``, ``tolerance``, ``n_cells``, ``n_done``, ``complete``
        (0/1), ``elapsed`` (s).

    Raises
    ------
    engine.ScenarioError
        Before any work, for an unknown or non-scalar axis, an empty or non-scalar value list,
        a cell the Scenario (or the SARE) refuses — naming the axis and value —, a bad
        ``seeds``, ``metrics``, ``graph`` or ``tolerance``, or a store of another spec.
    """
    spec = SweepSpec.build(scenario, axes, seeds=seeds, metrics=metrics, graph=graph,
                           tolerance=tolerance)
    return run_sweep(spec, client=client, store=store, progress=progress, cancel=cancel)
