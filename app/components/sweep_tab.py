"""The dashboard's Sweep tab: two axes of the explorer's scenario as a grid, run with
``engine.sweep`` on the server's Dask cluster, shown as a heat map that fills in as cells finish.

Dask: one process-wide ``LocalCluster`` of worker *processes*, created on the first sweep of
the server process (or, when ``DASK_SCHEDULER_ADDRESS`` is set, the operator's cluster), shared
by every session; each session talks to it through its own ``Client``. On this 2-core machine
the cluster has one worker process per core, one thread and one numba thread each (as
``engine.local_cluster``), and the workers run at nice +10. Why processes rather than
threads in the server process: a cell is not only numba (which releases the GIL) but also
Python (scenario parsing, the SARE solve, the rate fit, Dask's own task bookkeeping), which
in-process would hold the GIL against the Tornado loop that serves every page; a worker that
crashes or runs out of memory is restarted by its nanny instead of taking the server down; and
the engine measured 2 worker processes at 1.53x a plain loop where its own 2 threads gave 1.27x
(benchmarks/RESULTS.md, section 7). Why nice +10: the sweep then takes only the CPU the
interactive pages leave idle. Measured here (a busy 2-core machine, load ~10): an explorer run
of 0.15 s took 0.14 s during a sweep on niced workers and 0.60 s on workers at nice 0. The
cost is ~260 MB per worker process and a few seconds for the first sweep while they start,
and on a machine kept busy by other processes a sweep only gets the CPU they leave.
Separate clients keep one session's Stop from cancelling another session's identical cells
(Dask keys a cell by its spec, so equal sweeps share tasks; a client cancels only its own).

Every cell runs ``engine.simulate`` unchanged, so a cell's numbers are those the explorer shows
for it; clicking a cell hands that cell's scenario (its first seed) to ``on_load``.
"""

from __future__ import annotations

import atexit
import functools
import logging
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np
import panel as pn
import param
from bokeh.events import Tap

import engine
from app.render import sweep_plot as sp
from app.render.text import as_markdown
from app.server.serving import LIMITS, Limits
from app.state.runner import Runner

log = logging.getLogger(__name__)

__all__ = ["SweepTab", "dask_address"]

#: Preload of the cluster's workers: lower their priority (threads inherit it).
NICE_PRELOAD = "import os\n\ndef dask_setup(worker):\n    os.nice(10)\n"
#: Least time between two redraws of a running sweep (the store is read for each).
PROGRESS_SECONDS = 0.3
MAX_POINTS = 50  # per axis

_CLUSTER = None
_CLUSTER_LOCK = threading.Lock()
_CLOSER = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sweep-close")


def dask_address() -> str:
    """Scheduler address of the server's Dask cluster (the LocalCluster started on first use)."""
    import dask

    global _CLUSTER
    address = dask.config.get("scheduler-address", None)
    if address:
        return address
    with _CLUSTER_LOCK:
        if _CLUSTER is None:
            # every port on 127.0.0.1, whatever address the page is served on
            _CLUSTER = engine.local_cluster(engine.worker_count(), preload=[NICE_PRELOAD])
            atexit.register(_CLUSTER.close)
            log.info("sweep cluster started: %s", _CLUSTER.scheduler_address)
        return _CLUSTER.scheduler_address


@dataclass(frozen=True)
class Progress:
    """What a running sweep has to show: the grid, its theory, the table so far, the result."""

    grid: sp.Grid
    theory: sp.GridTheory
    keep: tuple
    table: np.ndarray | None = None
    columns: tuple = ()
    n_done: int = 0
    n_total: int = 0
    dataset: object = None


def _read_table(store: str):
    found = engine.read_table(store)
    return (None, ()) if found is None else found


def _safe(method):
    """A page callback: a failure shows as a message, never reaches the server."""
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except Exception as exc:  # shown in the page, in plain words
            log.debug("sweep tab callback failed", exc_info=True)
            self._say(_plain(exc), "danger")
    return wrapper


def _plain(exc: Exception) -> str:
    if isinstance(exc, engine.EngineError):
        return str(exc)
    return f"The sweep failed ({type(exc).__name__}: {exc})."


class SweepTab(pn.viewable.Viewer):
    """Two axes of the explorer's scenario over a grid, run on Dask, shown as a heat map.

    Parameters
    ----------
    scenario : engine.Scenario
        The explorer's current scenario (the base of the next sweep).
    on_load : callable(engine.Scenario)
        Called with a cell's scenario when the user clicks the cell.
    schedule : callable(fn) or None
        Runs ``fn`` on the page's thread (None: directly; tests).
    limits : app.server.serving.Limits, optional
        The caps (default: the server's).
    client : None, str or distributed.Client
        Where sweeps run (default: :func:`dask_address`).
    """

    scenario = param.ClassSelector(class_=engine.Scenario)
    x_axis = param.Selector(objects=list(sp.AXES), default="gamma")
    x_from = param.String("0")
    x_to = param.String("1")
    x_points = param.Integer(5, bounds=(1, MAX_POINTS))
    y_axis = param.Selector(objects=list(sp.AXES), default="noise_scale")
    y_from = param.String("0")
    y_to = param.String("1")
    y_points = param.Integer(5, bounds=(1, MAX_POINTS))
    seeds = param.Integer(1, bounds=(1, 100))
    metric = param.Selector(objects=list(sp.METRIC_LABELS), default=engine.DEFAULT_METRIC)

    def __init__(self, scenario: engine.Scenario, *, on_load: Callable[[engine.Scenario], None],
                 schedule=None, limits: Limits | None = None, client=None, **params):
        super().__init__(scenario=scenario, **params)
        self.on_load = on_load
        self.limits = limits or LIMITS
        self.work_used = 0
        self._charge = 0
        self.progress: Progress | None = None
        self._client_arg = client
        self._client = None
        self._client_lock = threading.Lock()
        self._closed = False
        self.runner = Runner(self._on_result, self._on_error, self._on_done, schedule=schedule,
                             name="sweep")
        self._build()
        self.reset_ranges()

    # ------------------------------------------------------------------ layout
    def _build(self) -> None:
        p = self.param
        options = {f"{label} ({name})": name for name, (label, _) in sp.AXES.items()}
        row = {}
        for a in ("x", "y"):
            row[a] = pn.Column(
                pn.widgets.Select.from_param(p[f"{a}_axis"], label=f"{a} axis", options=options,
                                             css_classes=[f"sweep-{a}-axis"]),
                pn.Row(*(pn.widgets.TextInput.from_param(p[f"{a}_{k}"], label=k, width=90,
                                                         css_classes=[f"sweep-{a}-{k}"])
                         for k in ("from", "to")),
                       pn.widgets.IntInput.from_param(p[f"{a}_points"], label="points", width=80,
                                                      css_classes=[f"sweep-{a}-points"])))
        self.run_button = pn.widgets.Button(label="Run sweep", color="primary",
                                            css_classes=["sweep-run"])
        self.stop_button = pn.widgets.Button(label="Stop", disabled=True,
                                             css_classes=["sweep-stop"])
        self.reset_button = pn.widgets.Button(label="Ranges around the scenario",
                                              css_classes=["sweep-reset"])
        self.run_button.on_click(lambda _e: self.run())
        self.stop_button.on_click(lambda _e: self.stop())
        self.reset_button.on_click(lambda _e: self.reset_ranges())
        self.message = pn.pane.Alert("", alert_type="info", visible=False,
                                     css_classes=["sweep-message"], sizing_mode="stretch_width")
        self.status = pn.pane.Markdown("", css_classes=["sweep-status"])
        self.bar = pn.indicators.Progress(value=0, max=1, active=False, width=200,
                                          css_classes=["sweep-progress"])
        (self.figure, self.cells, self.window, self.boundary,
         self.colorbars) = sp.make_heatmap()
        self.figure.on_event(Tap, self._on_tap_event)
        self.download_nc = pn.widgets.FileDownload(
            callback=self._netcdf, filename="sweep.nc", label="Dataset (NetCDF)",
            disabled=True, css_classes=["sweep-download-nc"])
        self.download_csv = pn.widgets.FileDownload(
            callback=self._csv, filename="sweep.csv", label="Cells (CSV)", disabled=True,
            css_classes=["sweep-download-csv"])
        legend = pn.pane.Markdown(
            "Bold black outline: a theorem of the paper applies to the cell (hover says which). "
            "Grey with ╱: the SARE has no solution, no gains, not simulated. Dark red with ✕: "
            "every path diverged. Dotted: some paths diverged. Light grey: not computed yet. "
            "A value is the mean over the seeds. Click a cell to load it into the explorer.",
            css_classes=["sweep-legend"], sizing_mode="stretch_width")
        controls = pn.Column(
            row["x"], row["y"],
            pn.widgets.IntInput.from_param(p.seeds, label="seeds per point", width=120,
                                           css_classes=["sweep-seeds"]),
            pn.widgets.Select.from_param(p.metric, label="metric shown",
                                         options={v: k for k, v in sp.METRIC_LABELS.items()},
                                         css_classes=["sweep-metric"]),
            pn.Row(self.run_button, self.stop_button), self.reset_button,
            pn.Row(self.download_nc, self.download_csv), width=340)
        self._layout = pn.Row(controls, pn.Column(
            self.message, pn.Row(self.bar, self.status), pn.pane.Bokeh(self.figure),
            legend, sizing_mode="stretch_width"), sizing_mode="stretch_width")

    def __panel__(self):
        return self._layout

    # ------------------------------------------------------------------ ranges, the grid
    @param.depends("x_axis", watch=True)
    @_safe
    def _x_axis_changed(self) -> None:
        self.x_from, self.x_to = sp.default_range(self.scenario, self.x_axis)

    @param.depends("y_axis", watch=True)
    @_safe
    def _y_axis_changed(self) -> None:
        self.y_from, self.y_to = sp.default_range(self.scenario, self.y_axis)

    @_safe
    def reset_ranges(self) -> None:
        """Both ranges around the explorer's current scenario."""
        self._x_axis_changed()
        self._y_axis_changed()

    def grid(self) -> sp.Grid:
        """The grid the boxes describe; refuses bad values naming the box."""
        if self.x_axis == self.y_axis:
            raise engine.ScenarioError("y axis", f"must differ from the x axis "
                                                 f"({self.x_axis})")
        return sp.Grid.build(self.scenario, self.seeds, *(
            (getattr(self, f"{a}_axis"), getattr(self, f"{a}_from"), getattr(self, f"{a}_to"),
             getattr(self, f"{a}_points")) for a in ("x", "y")))

    def check_work(self, grid: sp.Grid) -> int:
        """The grid's work in agent-path-steps; raises above the caps (naming a size that
        fits)."""
        return sp.check_work(grid, self.limits, self.work_used)

    # ------------------------------------------------------------------ running
    def _dask_client(self):
        from distributed import Client

        with self._client_lock:  # a new run may start while the stopped one winds down
            if self._client is None:
                target = self._client_arg
                if target is None or isinstance(target, str):
                    target = Client(target or dask_address(), set_as_default=False)
                self._client = target
            return self._client

    @_safe
    def run(self) -> None:
        """Check the boxes and the caps, then start the sweep in the background."""
        if self._closed:
            return
        grid = self.grid()
        needed = self.check_work(grid)
        self.work_used += needed
        self._charge = needed  # given back if the sweep is refused before any cell runs
        self._say("")
        self.run_button.disabled, self.stop_button.disabled = True, False
        self.bar.param.update(value=0, max=grid.shape[0] * grid.shape[1] * grid.seeds,
                              active=True)
        self.status.object = as_markdown("Checking the theorems at every point…")
        self.runner.submit(functools.partial(self._job, grid))

    def _job(self, grid: sp.Grid, cancel, emit) -> None:
        theory = sp.grid_theory(grid, cancel)
        if cancel.is_set():
            return
        axes, kx, ky = sp.swept_axes(grid, theory)
        state = Progress(grid, theory, (kx, ky), n_total=kx.size * ky.size * grid.seeds)
        emit(state)
        folder = tempfile.mkdtemp(prefix="consensus-sweep-")
        store = os.path.join(folder, "sweep.zarr")
        last = [0.0]

        def progress(done: int, total: int) -> None:
            if time.monotonic() - last[0] < PROGRESS_SECONDS and done < total:
                return
            table, columns = _read_table(store)
            if table is not None:
                last[0] = time.monotonic()
                emit(replace(state, table=table, columns=columns, n_done=done))

        try:
            client = self._dask_client()
            # not client.as_current(): it sets dask's scheduler config process-wide, and two
            # pages' sweeps restored it out of order, which broke NetCDF export afterwards
            ds = engine.sweep(grid.base, axes, seeds=grid.seeds, client=client, store=store,
                              progress=progress, cancel=cancel)
            table, columns = _read_table(store)
            emit(replace(state, table=table, columns=columns, n_done=int(ds.attrs["n_done"]),
                         dataset=ds))
        finally:
            shutil.rmtree(folder, ignore_errors=True)

    def stop(self) -> None:
        """Cancel the cells not finished yet (a running cell ends first); keep what is done."""
        self.runner.stop()
        self.stop_button.disabled = True

    def close(self) -> None:
        """The session ended: cancel the sweep, close this session's Dask client."""
        self._closed = True
        self.runner.close()
        client, self._client = self._client, None
        if client is not None and client is not self._client_arg:
            _CLOSER.submit(client.close)

    # ------------------------------------------------------------------ results
    def _on_result(self, progress: Progress) -> None:
        self.progress = progress
        if progress.dataset is not None:
            self.download_nc.disabled = self.download_csv.disabled = False
        elif progress.table is None:
            self.download_nc.disabled = self.download_csv.disabled = True
        self.bar.value = progress.n_done
        self.bar.max = max(1, progress.n_total)
        self.status.object = as_markdown(f"{progress.n_done} of {progress.n_total} cells done")
        self._draw()

    def _on_error(self, exc: Exception) -> None:
        if isinstance(exc, engine.ScenarioError):  # refused up front: nothing was run
            self.work_used -= self._charge
            self._charge = 0
        self._say(_plain(exc), "danger")

    def _on_done(self, cancelled: bool) -> None:
        self.run_button.disabled, self.stop_button.disabled = False, True
        self.bar.active = False
        p = self.progress
        if p is None or p.grid is None:
            self.status.object = ""
            return
        if cancelled:
            self.status.object = as_markdown(f"Stopped: {p.n_done} of {p.n_total} cells "
                                             f"computed, the others cancelled.")
        elif p.dataset is not None:
            self.status.object = as_markdown(f"Done: {p.n_total} cells in "
                                             f"{p.dataset.attrs.get('elapsed', 0):.1f} s.")

    @param.depends("metric", watch=True)
    @_safe
    def _draw(self) -> None:
        p = self.progress
        if p is None:
            return
        columns = list(p.columns) or ["done", "diverged_fraction", "theorem", self.metric]
        data, (lo, hi) = sp.heatmap_data(p.grid, p.theory, p.keep, p.table, columns,
                                         self.metric)
        (x0, x1), (y0, y1) = sp.ranges(p.grid)
        fig = self.figure
        fig.x_range.update(start=x0, end=x1)
        fig.y_range.update(start=y0, end=y1)
        fig.xaxis.axis_label = f"{sp.AXES[p.grid.x_axis][0]} ({p.grid.x_axis})"
        fig.yaxis.axis_label = f"{sp.AXES[p.grid.y_axis][0]} ({p.grid.y_axis})"
        fig.title.text = sp.METRIC_LABELS[self.metric]
        sp.show_colorbar(self.colorbars, self.metric, lo, hi)
        self.cells.data = data
        self.window.data = sp.window_segments(p.grid, p.theory)
        self.boundary.data = sp.boundary_segments(p.grid, p.theory)
        sp.show_lines(fig)

    # ------------------------------------------------------------------ clicks, export
    def _on_tap_event(self, event) -> None:
        p = self.progress
        if p is None or event.x is None or event.y is None:
            return
        hit = sp.cell_index(p.grid, event.x, event.y)
        if hit is not None:
            self._on_tap(hit[0] * p.grid.shape[1] + hit[1])

    def cell_scenario(self, i: int, j: int) -> engine.Scenario:
        """Grid point (i, j)'s cell with the sweep's first seed (the cell the map shows first)."""
        grid = self.progress.grid
        return grid.point(i, j).replace(seed=engine.derive_seeds(grid.base.seed, 1)[0])

    @_safe
    def _on_tap(self, index: int) -> None:
        """The cell at source row ``index`` was clicked: load its scenario into the explorer."""
        p = self.progress
        if p is None:
            return
        i, j = divmod(int(index), p.grid.shape[1])
        where = f"{p.grid.x_axis} = {p.grid.xs[i]:g}, {p.grid.y_axis} = {p.grid.ys[j]:g}"
        if not p.theory.solvable[i, j]:
            self._say(f"The SARE has no solution at {where}: nothing to load.", "warning")
            return
        self.on_load(self.cell_scenario(i, j))
        self._say(f"Loaded the cell {where} (first seed) into the explorer.", "success")

    def _netcdf(self):
        return sp.to_netcdf_bytes(self.progress.dataset)

    def _csv(self):
        return sp.to_csv_bytes(self.progress.dataset)

    def _say(self, text: str, kind: str = "info") -> None:
        self.message.param.update(object=as_markdown(text) if text else "", visible=bool(text),
                                  alert_type=kind)
