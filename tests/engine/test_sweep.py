"""Parameter sweeps on Dask distributed (engine._sweep, engine._sweep_cli).

Every number a sweep returns is checked against ``engine.simulate`` of the same cell, built here
from the base scenario, the axis values and seeds derived with ``numpy.random.SeedSequence``
(not with the sweep's own helpers). All runs use LocalClusters of separate worker processes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import psutil
import pytest
import xarray as xr
import zarr

import engine
from engine import _sweep, _sweep_cli
from engine._sweep import sweep

BASE = engine.Scenario(T=0.5, n_paths=8, scheme="euler")
TOL = 1e-6
ALL_METRICS = ("fall", "rate", "ms_ratio", "consensus_fraction", "final_gain", "max_input",
               "diverged_fraction", "theorem", "delta", "rate_low", "rate_high",
               "heavy_tail_share", "tail_warning")
TAIL_CODES = {None: 0.0, "interval": 1.0, "lottery": 2.0}
THEOREMS = ("theorem_1", "theorem_4_1", "remark", "theorem_3_1", "theorem_3_2")
#: The Dataset's variables: the metrics, the metric "theorem" as one flag per theorem.
FLAGS = tuple(f"applies_{key}" for key in THEOREMS)
ALL_VARIABLES = tuple(n for n in ALL_METRICS if n != "theorem") + FLAGS
REPO = Path(__file__).resolve().parents[2]


def reference(cell: engine.Scenario, tolerance: float = TOL) -> dict:
    """The metrics of one cell, from engine.simulate / check_theorems by their definitions."""
    r = engine.simulate(cell)
    report = engine.check_theorems(cell)
    peaks = r.max_input_norm[~np.isnan(r.max_input_norm)]
    with np.errstate(divide="ignore", invalid="ignore"):
        ms_ratio = r.ms_disagreement[-1] / r.ms_disagreement[0]
        fall = r.ms_disagreement[0] / r.ms_disagreement[-1]
    fit = engine.fit_rate(r)
    flagged = r.disagreement_heavy_tailed | r.component_heavy_tailed.any(axis=1)
    return {
        "fall": fall,
        "rate": fit.rate,
        "rate_low": fit.rate_low,
        "rate_high": fit.rate_high,
        "heavy_tail_share": np.count_nonzero(flagged) / r.t.size,
        "tail_warning": TAIL_CODES[engine.analyze_tails(cell).level],
        "ms_ratio": ms_ratio,
        "consensus_fraction": np.sum(r.final_disagreement < tolerance) / r.n_paths_done,
        "final_gain": r.mean_gain[-1].mean(),
        "max_input": peaks.max() if peaks.size else math.nan,
        "diverged_fraction": r.n_diverged / r.n_paths_done,
        **{f"applies_{key}": key in report.applicable for key in THEOREMS},
        "delta": report.delta if report.rate_guaranteed else math.nan,
    }


def assert_cell(ds: xr.Dataset, where: dict, expected: dict) -> None:
    for name, value in expected.items():
        got = ds[name].sel(where).item()
        if isinstance(value, str):
            assert got == value, (name, where, got, value)
        else:
            # bit for bit: same float, or both NaN
            assert np.array_equal(np.float64(got), np.float64(value), equal_nan=True), (
                name, where, got, value)


def assert_same_numbers(a: xr.Dataset, b: xr.Dataset) -> None:
    assert a.sizes == b.sizes
    for name in ALL_VARIABLES:
        if name in a:
            x, y = a[name].transpose(*b[name].dims).values, b[name].values
            if x.dtype.kind in "USO":
                assert (x == y).all(), name
            else:
                assert np.array_equal(x, y, equal_nan=True), name


# ---- numbers ---------------------------------------------------------------------------------
def test_tasks_run_one_numba_thread(client):
    per_worker = {}
    for worker in client.nthreads():
        per_worker[worker] = client.submit(_sweep._limit_numba_threads, workers=[worker],
                                           pure=False).result()
    assert len(per_worker) == 2 and set(per_worker.values()) == {1}
    pids = client.run(os.getpid)
    assert os.getpid() not in pids.values() and len(set(pids.values())) == 2


def test_one_numba_thread_when_main_imports_numba(tmp_path):
    # as under `python -m engine sweep`: the spawned worker re-imports a __main__ that imports
    # numba before the Nanny applies its environment; the task must still run one numba thread,
    # and numba must still accept a compilation (which re-reads its environment) afterwards
    script = tmp_path / "main.py"
    script.write_text(
        "import engine, numba\n"
        "from distributed import Client\n"
        "from engine import _sweep\n"
        "def task():\n"
        "    threads = _sweep._limit_numba_threads()\n"
        "    numba.config.reload_config()\n"
        "    return threads\n"
        "if __name__ == '__main__':\n"
        "    with _sweep.local_cluster(1) as cluster, Client(cluster) as client:\n"
        "        print(client.submit(task, pure=False).result())\n")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          timeout=120, cwd=REPO)
    assert done.returncode == 0, done.stderr
    assert int(done.stdout) == 1


def test_cells_bit_identical_to_simulate(client, seeds_of):
    base = BASE
    axes = {"gamma": [0.0, 1.5], "dt": [1e-3, 0.01]}  # dt = 0.01: some Euler paths diverge
    ds = sweep(base, axes, seeds=2, client=client)
    seeds = seeds_of(base.seed, 2)
    assert ds["seed"].values.tolist() == seeds
    assert ds.sizes == {"gamma": 2, "dt": 2, "seed": 2}
    assert bool(ds["done"].all())
    diverged = []
    for gamma in axes["gamma"]:
        for dt in axes["dt"]:
            for seed in seeds:
                cell = base.replace(gamma=gamma, dt=dt, seed=seed)
                expected = reference(cell)
                assert_cell(ds, {"gamma": gamma, "dt": dt, "seed": seed}, expected)
                diverged.append(expected["diverged_fraction"])
    # the grid really holds both kinds of cells (the NaN handling is exercised)
    assert min(diverged) == 0 < max(diverged)


def test_numbers_independent_of_workers_and_order(client, seeds_of):
    from distributed import Client

    axes = {"gamma": [0.0, 0.5, 1.0], "scheme": ["euler", "implicit"]}
    two = sweep(BASE, axes, seeds=2, client=client)
    # reversed value lists: the same cells are submitted, and finish, in another order
    flipped = sweep(BASE, {k: v[::-1] for k, v in axes.items()}, seeds=2, client=client)
    with _sweep.local_cluster(1) as cluster, Client(cluster) as single:
        one = sweep(BASE, axes, seeds=2, client=single)
    assert_same_numbers(flipped.sel(gamma=two.gamma, scheme=two.scheme), two)
    assert_same_numbers(one, two)
    cell = BASE.replace(gamma=1.0, scheme="implicit", seed=seeds_of(BASE.seed, 2)[1])
    assert_cell(two, {"gamma": 1.0, "scheme": "implicit", "seed": cell.seed}, reference(cell))


def test_graph_family_axis(client, seeds_of):
    ds = sweep(BASE, {"n_agents": [4, 7]}, graph="ring", seeds=1, client=client,
               metrics=["ms_ratio", "final_gain", "theorem"])
    assert set(ds.data_vars) == {"ms_ratio", "final_gain", *FLAGS, "done"}
    (seed,) = seeds_of(BASE.seed, 1)
    for n in (4, 7):
        # c0 = 1 (a scalar in to_dict) follows the agent count; replace() would keep 6 entries
        cell = engine.Scenario.from_dict({**BASE.to_dict(), "seed": seed,
                                          "adjacency": engine.presets.ring_graph(n)})
        expected = {k: v for k, v in reference(cell).items() if k in ds}
        assert_cell(ds, {"n_agents": n, "seed": seed}, expected)


def test_plan_tasks_batches_small_cells_only():
    default = engine.Scenario()  # 6 agents x 100 paths x 10,000 steps: a task of its own
    small = BASE                 # 6 x 8 x 500
    cells = [default] * 3 + [small] * 1000 + [default]
    todo = list(range(len(cells)))
    tasks = _sweep.plan_tasks(cells, todo, n_workers=2)
    assert [k for task in tasks for k in task] == todo  # every cell once, in order
    assert tasks[:3] == [[0], [1], [2]] and tasks[-1] == [1003]
    sizes = [len(task) for task in tasks[3:-1]]
    assert max(sizes) == _sweep.MAX_TASK_CELLS and sum(sizes) == 1000
    # few cells: at least TASKS_PER_WORKER tasks per worker, to keep the workers busy
    assert len(_sweep.plan_tasks([small] * 16, list(range(16)), n_workers=2)) == 8
    assert _sweep.plan_tasks([small] * 5, [1, 3], n_workers=1, max_cells=1) == [[1], [3]]


def test_seeds_extend_as_a_prefix(seeds_of):
    assert _sweep.derive_seeds(7, 5) == tuple(seeds_of(7, 5))
    assert _sweep.derive_seeds(7, 3) == _sweep.derive_seeds(7, 5)[:3]
    assert len(set(_sweep.derive_seeds(0, 2000))) == 2000


def test_default_client_is_a_local_cluster_and_honours_scheduler_address(client, monkeypatch,
                                                                          seeds_of):
    import dask

    axes = {"gamma": [0.0, 1.0]}
    own = sweep(BASE, axes, metrics=["ms_ratio", "theorem"])  # starts and closes its cluster
    cell = BASE.replace(gamma=1.0, seed=seeds_of(BASE.seed, 1)[0])
    expected = {k: v for k, v in reference(cell).items() if k in own}
    assert_cell(own, {"gamma": 1.0, "seed": cell.seed}, expected)

    def no_local_cluster(*args, **kwargs):
        raise AssertionError("a LocalCluster was started despite scheduler-address")

    monkeypatch.setattr(_sweep, "local_cluster", no_local_cluster)
    with dask.config.set({"scheduler-address": client.scheduler.address}):
        remote = sweep(BASE, axes, metrics=["ms_ratio", "theorem"])
    assert_same_numbers(remote, own)
    by_address = sweep(BASE, axes, metrics=["ms_ratio", "theorem"],
                       client=client.scheduler.address)
    assert_same_numbers(by_address, own)


# ---- the store -----------------------------------------------------------------------------
def test_resume_after_partial_run_recomputes_nothing(client, tmp_path):
    axes = {"gamma": [0.0, 0.5, 1.0, 1.5], "k1": [0.5, 1.0, 2.0]}
    kwargs = dict(seeds=2, client=client)
    full = sweep(BASE, axes, **kwargs)
    store = tmp_path / "sweep.zarr"

    class StopAfter:
        def __init__(self, cells):
            self.cells, self.flag = cells, False

        def __call__(self, done, total):
            self.flag = self.flag or done >= self.cells

        def is_set(self):
            return self.flag

    stop = StopAfter(3)
    partial = sweep(BASE, axes, store=store, progress=stop, cancel=stop, **kwargs)
    n = full.attrs["n_cells"]
    done_before = int(partial["done"].sum())
    assert 3 <= done_before < n and partial.attrs["complete"] == 0
    assert_same_numbers(partial.where(partial["done"]), full.where(partial["done"]))
    # mark every stored cell: a resumed sweep that recomputed one would overwrite its mark
    group = zarr.open_group(str(store), mode="r+")
    stored = np.asarray(group["done"][...])  # one array per variable, as the Dataset's
    assert stored.sum() == done_before
    marks = np.where(stored, 1e6 + np.arange(stored.size).reshape(stored.shape), np.nan)
    group["rate"][...] = np.where(stored, marks, group["rate"][...])

    calls = []
    resumed = sweep(BASE, axes, store=store, progress=lambda d, t: calls.append(d), **kwargs)
    assert calls[0] == done_before and calls[-1] == n
    assert bool(resumed["done"].all()) and resumed.attrs["complete"] == 1
    assert np.array_equal(resumed["rate"].values[stored], marks[stored])
    assert np.array_equal(resumed["rate"].values[~stored], full["rate"].values[~stored])
    assert_same_numbers(resumed.drop_vars("rate"), full.drop_vars("rate"))
    reread = _sweep.open_store(store)
    assert_same_numbers(reread, resumed)


def test_store_refuses_another_spec(client, tmp_path):
    store = tmp_path / "sweep.zarr"
    sweep(BASE, {"gamma": [0.0, 1.0]}, metrics=["ms_ratio"], client=client, store=store)
    with pytest.raises(engine.ScenarioError, match=r"axes\.gamma") as info:
        sweep(BASE, {"gamma": [0.0, 2.0]}, metrics=["ms_ratio"], client=client, store=store)
    assert info.value.field == "store"
    with pytest.raises(engine.ScenarioError, match="seeds") as info:
        sweep(BASE, {"gamma": [0.0, 1.0]}, seeds=2, metrics=["ms_ratio"], client=client,
              store=store)
    assert info.value.field == "store"


def test_worker_killed_mid_sweep_same_numbers(client):
    axes = {"gamma": [0.0, 0.5, 1.0, 1.5], "noise_scale": [0.5, 0.75, 1.0]}
    base = BASE.replace(dt=1e-4)
    reference_ds = sweep(base, axes, seeds=2, client=client)
    pids = client.run(os.getpid)
    killed = []

    def kill_a_busy_worker(done, total):
        if killed or done == 0:
            return
        busy = [w for w, keys in client.processing().items() if keys]
        if busy:
            os.kill(pids[busy[0]], signal.SIGKILL)
            killed.append(pids[busy[0]])

    ds = sweep(base, axes, seeds=2, client=client, progress=kill_a_busy_worker)
    assert killed, "no worker was busy when the first cells came back"
    assert bool(ds["done"].all())
    assert_same_numbers(ds, reference_ds)
    client.wait_for_workers(2, timeout=60)  # the nanny restarted it, for the next tests
    assert killed[0] not in client.run(os.getpid).values()


def _cli(*args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "engine._sweep_cli", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)


def test_client_killed_mid_sweep_then_resume(client, tmp_path, capsys):
    spec = {"scenario": BASE.replace(dt=2e-5).to_dict(),
            "axes": {"gamma": [0.0, 0.5, 1.0], "k2": [0.5, 1.0, 2.0, 4.0]}, "seeds": 2}
    spec_file = tmp_path / "spec.json"
    spec_file.write_text(json.dumps(spec))
    out = tmp_path / "out"
    run = _cli(str(spec_file), "--out", str(out))
    line = ""
    try:
        for line in run.stderr:  # non-tty progress: one line per ~10 %
            if line.startswith("sweep: ") and "%" in line:
                break
        workers = psutil.Process(run.pid).children(recursive=True)
        run.send_signal(signal.SIGKILL)
    finally:
        run.wait(30)
    # its LocalCluster's worker processes notice and exit; end any straggler by pid
    _, alive = psutil.wait_procs(workers, timeout=20)
    for proc in alive:
        proc.kill()
    assert run.returncode == -signal.SIGKILL, line
    partial = _sweep.open_store(out / "sweep.zarr")
    done_before = int(partial["done"].sum())
    assert 0 < done_before < partial.attrs["n_cells"], line

    # without --resume: refused (in-process, it fails before any cluster is started)
    assert _sweep_cli.main([str(spec_file), "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err
    # resumed on the test's cluster: --scheduler, and no second cluster start-up to wait for
    resumed = _cli(str(spec_file), "--out", str(out), "--resume", "--scheduler",
                   client.scheduler.address)
    stdout, stderr = resumed.communicate(timeout=120)
    assert resumed.returncode == 0, stderr
    assert f"{done_before} from the store" in stdout

    expected = _sweep.run_sweep(_sweep.SweepSpec.from_dict(spec), client=client)
    with xr.open_dataset(out / "sweep.nc", engine="scipy") as nc:
        assert_same_numbers(nc.load(), expected)
    assert_same_numbers(_sweep.open_store(out / "sweep.zarr"), expected)
    table = np.genfromtxt(out / "sweep.csv", delimiter=",", names=True, dtype=None,
                          encoding="utf-8")
    assert table.size == expected.attrs["n_cells"]
    flat = expected["ms_ratio"].values.reshape(-1)
    assert np.array_equal(table["ms_ratio"], flat)


# ---- validation ----------------------------------------------------------------------------
def _uncontrolled_noisy_mode() -> engine.Scenario:
    # state 2 is not actuated and mean-square stable only while noise_scale² < 2
    return BASE.replace(A=[[-0.5, 0.0], [0.0, -1.0]], B=[[1.0], [0.0]],
                        C=[[0.0, 0.0], [0.0, 1.0]])


@pytest.mark.parametrize(("axes", "kwargs", "field", "text"), [
    ({"nosuch": [1.0]}, {}, "nosuch", "not a sweepable"),
    ({"A": [1.0]}, {}, "A", "array"),
    ({"seed": [1, 2]}, {}, "seed", "seeds"),
    ({"gamma": []}, {}, "gamma", "at least one"),
    ({"gamma": "0.5"}, {}, "gamma", "list"),
    ({"gamma": [0.5, 0.5]}, {}, "gamma", "twice"),
    ({"gamma": [0.5, None]}, {}, "gamma", "numbers or strings"),
    ({"gamma": [0.5, -1.0]}, {}, "gamma", "-1.0"),
    ({"gamma": [0.5], "dt": [1e-3, 1.0]}, {}, "dt", "1.0"),
    ({"T": [0.5, 1e-4]}, {}, "T", "0.0001"),
    ({"scheme": ["euler", "rk4"]}, {}, "scheme", "'rk4'"),
    ({"n_agents": [4]}, {}, "n_agents", "graph"),
    ({"n_agents": [4]}, {"graph": "nosuch"}, "graph", "'ring'"),
    ({"gamma": [0.5]}, {"graph": "ring"}, "graph", "n_agents"),
    ({"gamma": [0.5]}, {"metrics": ["rate", "nosuch"]}, "metrics", "'nosuch'"),
    ({"gamma": [0.5]}, {"metrics": []}, "metrics", "at least one"),
    ({"gamma": [0.5]}, {"seeds": 0}, "seeds", "0"),
    ({"gamma": [0.5]}, {"tolerance": -1.0}, "tolerance", "-1.0"),
])
def test_bad_specs_fail_before_any_work(tmp_path, axes, kwargs, field, text):
    store = tmp_path / "sweep.zarr"
    # a client that cannot work: the error must come first
    with pytest.raises(engine.ScenarioError) as info:
        sweep(BASE, axes, client=object(), store=store, **kwargs)
    assert info.value.field == field
    assert text in str(info.value)
    assert not store.exists()


def test_unsolvable_sare_cell_fails_up_front(tmp_path):
    base = _uncontrolled_noisy_mode()
    with pytest.raises(engine.ScenarioError, match="value 2.0") as info:
        sweep(base, {"gamma": [0.0, 1.0], "noise_scale": [1.0, 2.0]}, client=object())
    assert info.value.field == "noise_scale"
    assert "SARE" in str(info.value)


def test_cli_parser_registration():
    parser = argparse.ArgumentParser()
    _sweep_cli.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["sweep", "s.json", "--out", "d", "--scheduler", "tcp://h:8786",
                              "--resume"])
    assert args.func is _sweep_cli.cmd_sweep
    assert (args.spec, args.out, args.scheduler, args.resume) == ("s.json", "d",
                                                                    "tcp://h:8786", True)


@pytest.mark.parametrize(("spec", "text"), [
    ({"axes": {"gamma": [-1.0]}}, "`gamma`"),
    ({"axis": {"gamma": [1.0]}}, "`axis`"),
    ({"scenario": {"dt": -1.0}, "axes": {}}, "`scenario.dt`"),
    ({"scenario": {"nosuch": 1}, "axes": {}}, "`scenario.nosuch`"),
    ({"scenario": {}}, "`axes`"),
    ({"axes": {"gamma": [1.0]}, "metrics": ["nope"]}, "`metrics`"),
    ([1, 2], "`spec`"),
])
def test_cli_bad_spec_one_error_line_exit_2(tmp_path, capsys, spec, text):
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(spec))
    assert _sweep_cli.main([str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and text in err, err
    assert not (tmp_path / "out").exists()


def test_cli_unreadable_and_invalid_json(tmp_path, capsys):
    assert _sweep_cli.main([str(tmp_path / "missing.json"), "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith("error: `spec`: cannot read")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert _sweep_cli.main([str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "not valid JSON" in capsys.readouterr().err


def test_unreachable_scheduler_is_one_error_and_leaves_no_store(tmp_path, capsys):
    import dask

    path = tmp_path / "spec.json"
    path.write_text(json.dumps({"scenario": BASE.to_dict(), "axes": {"gamma": [0.0]}}))
    out = tmp_path / "out"
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        code = _sweep_cli.main([str(path), "--out", str(out), "--scheduler", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: `--scheduler`: ") and err.count("\n") == 1, err
    assert not (out / "sweep.zarr").exists()


def test_cli_progress_lines_without_tty():
    class Stream:
        def __init__(self):
            self.text = ""

        def write(self, s):
            self.text += s

        def flush(self):
            pass

        def isatty(self):
            return False

    stream = Stream()
    show = _sweep_cli._progress(stream)
    for done in range(0, 101):
        show(done, 100)
    lines = stream.text.splitlines()
    assert [int(line.split()[1].rstrip("%")) for line in lines] == list(range(10, 101, 10))
