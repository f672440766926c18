"""The in-process benchmark sections: (1) throughput, (2) dashboard latency, (4) scaling.

Every section returns a plain dict (JSON-ready) with ``rows`` and ``notes``; the harness prints
and renders them. Engine-dependent parts are written against docs/ARCHITECTURE.md and are
reported as skipped, with the reason, while the engine lacks what they need.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from . import c_loop, crosscheck, simd_loop
from .model import Model, directed_weights, paper_model, undirected_model
from .model import ring_with_chords_weights as fallback_ring_with_chords
from .numpy_reference import simulate_numpy
from .peers import jax_available, make_jax_simulator, simulate_sdeint, time_jax_on_cores
from .timing import Timing, measure, measure_interleaved

Log = Callable[[str], None]

DT = 1e-3
SEED = 1
#: Records every 20 steps in every engine throughput case (the automatic choice at 10,000
#: steps), so that cases with fewer steps do not pay for denser recording.
RECORD_EVERY = 20


@dataclasses.dataclass(frozen=True)
class Config:
    """Sizes of one run; :meth:`quick_config` is the < 1 min smoke configuration."""

    quick: bool = False
    repeats: int = 3
    sizes: tuple[tuple[int, int], ...] = ((100, 10_000), (10_000, 500))
    sdeint_size: tuple[int, int] = (100, 1_000)
    stats_size: tuple[int, int] = (4_000, 1_000)
    threads: tuple[int, ...] = (1, 2)
    #: Cost of statistics: default recording against 2 records at these paths x steps.
    recording_paths: tuple[int, ...] = (100, 1_000, 10_000)
    recording_steps: tuple[int, ...] = (500, 10_000)
    #: 2 threads against 1 (default recording) at these path counts (and recording_steps).
    thread_paths: tuple[int, ...] = (1_000, 10_000)
    dashboard_repeats: int = 5
    scaling_N: tuple[int, ...] = (10, 100, 1_000, 10_000)
    scaling_steps: int = 1_000
    scaling_paths: int = 64  # the same at every N: like-for-like blocks (2 x 32 lanes)
    big_case: tuple[int, int, int] = (1_000, 100, 1_000)  # agents, paths, steps
    memory_paths: tuple[int, ...] = (100, 100_000)
    memory_steps: int = 10_000
    startup_repeats: int = 3
    startup_cold: bool = True

    @classmethod
    def quick_config(cls) -> Config:
        return cls(quick=True, sizes=((100, 200), (1_000, 50)), sdeint_size=(5, 100),
                   recording_paths=(100, 1_000), recording_steps=(50, 200),
                   thread_paths=(1_000,),
                   stats_size=(500, 100), dashboard_repeats=3, scaling_steps=50,
                   scaling_paths=32, big_case=(1_000, 100, 20), memory_steps=20,
                   startup_repeats=1, startup_cold=False)


# ----------------------------------------------------------------------------- helpers

def engine_status() -> tuple[bool, str]:
    """Whether ``engine.simulate`` and ``engine.Scenario`` exist (and why not)."""
    try:
        import engine
    except Exception as exc:  # noqa: BLE001 - any import failure means "not ready"
        return False, f"`import engine` failed: {exc!r}"
    missing = [name for name in ("simulate", "Scenario") if not hasattr(engine, name)]
    if missing:
        return False, f"engine lacks {', '.join('engine.' + m for m in missing)}"
    return True, "engine.simulate available"


@contextlib.contextmanager
def kernel_timer() -> Iterator[list[float]]:
    """Accumulate the seconds spent inside ``engine.kernels.simulate_batch`` calls.

    The engine calls the kernel through its module attribute, so wrapping the attribute for the
    duration of a measurement shows how much of a run is the compiled loop and how much the
    Python-side batching and statistics.
    """
    spent: list[float] = []
    try:
        from engine import kernels as _kernels
    except Exception:  # noqa: BLE001
        yield spent
        return
    original = getattr(_kernels, "simulate_batch", None)
    if original is None:
        yield spent
        return

    def timed(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            spent.append(time.perf_counter() - t0)

    _kernels.simulate_batch = timed
    try:
        yield spent
    finally:
        _kernels.simulate_batch = original


#: The engine's compiled passes, timed separately by :func:`stage_timer` (the engine calls
#: each through its ``engine.kernels`` module attribute).
STAGES = {"simulate_batch": "kernel (steps + in-kernel recording)",
          "accumulate_log_histogram": "quantile histograms",
          "merge_top_values": "top values (tail index)",
          "accumulate_groups": "path-group sums"}


@contextlib.contextmanager
def stage_timer() -> Iterator[dict[str, float]]:
    """Seconds spent in each of the :data:`STAGES` functions while the block runs (summed over
    calls and worker threads, so with 2 threads the sum can exceed the wall time)."""
    from engine import kernels as _kernels

    spent = dict.fromkeys(STAGES, 0.0)
    originals = {name: getattr(_kernels, name) for name in STAGES}

    def wrap(name, fn):
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[name] += time.perf_counter() - t0
        return timed

    for name, fn in originals.items():
        setattr(_kernels, name, wrap(name, fn))
    try:
        yield spent
    finally:
        for name, fn in originals.items():
            setattr(_kernels, name, fn)


def breakdown(sc) -> dict[str, float]:
    """Shares of one (warm) engine.simulate(sc) run's wall time by stage; 'rest' = Python-side
    merging, the exact bands' sort (<= 1,000 paths) and the result."""
    import engine

    with stage_timer() as spent:
        t0 = time.perf_counter()
        engine.simulate(sc)
        wall = time.perf_counter() - t0
    out = {name: spent[name] / wall for name in STAGES}
    out["rest"] = max(0.0, 1.0 - sum(out.values()))
    out["wall_s"] = wall
    return out


def _breakdown_text(b: dict[str, float]) -> str:
    short = {"simulate_batch": "kernel", "accumulate_log_histogram": "histograms",
             "merge_top_values": "top values",
             "accumulate_groups": "groups",
             "rest": "rest"}
    return ", ".join(f"{label} {100 * b[k]:.0f}%" for k, label in short.items()
                     if b.get(k, 0.0) >= 0.005)


@contextlib.contextmanager
def numba_threads(n: int) -> Iterator[None]:
    import numba

    before = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        yield
    finally:
        numba.set_num_threads(before)


def max_threads() -> int:
    import numba

    return int(numba.config.NUMBA_NUM_THREADS)


def row(implementation: str, protocol: str, scheme: str, threads: Any, paths: int, steps: int,
        timing: Timing | None, note: str = "") -> dict[str, Any]:
    r: dict[str, Any] = {"implementation": implementation, "protocol": protocol,
                         "scheme": scheme, "threads": threads, "paths": paths, "steps": steps,
                         "best_s": None, "median_s": None, "rate": None, "ratio_c": None,
                         "rate_cpu": None, "ratio_c_cpu": None, "note": note}
    if timing is not None:
        r.update(best_s=timing.best, median_s=timing.median, times=timing.times,
                 cpu_times=timing.cpu_times, warmup=timing.warmup,
                 rate=paths * steps / timing.best,
                 rate_cpu=paths * steps / timing.best_cpu if timing.best_cpu > 0 else None)
    return r


def _error_note(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}"
    return text if len(text) < 200 else text[:197] + "..."


PROTOCOL_LABELS = {"unified": "directed, unified mu=1 gamma=0",
                   "undirected": "undirected, gamma=1"}


def models() -> dict[str, Model]:
    return {"unified": paper_model(), "undirected": undirected_model()}


# ----------------------------------------------------------------------------- (1) throughput

def run_checks(cfg: Config, log: Log, engine_ok: bool) -> list[dict[str, Any]]:
    """Cross-checks before timing: identical increments, then statistics."""
    out = []
    for protocol, model in models().items():
        label = PROTOCOL_LABELS[protocol]
        chk = crosscheck.check_trajectories(model)
        out.append({"name": f"C (file mode) vs NumPy vs sdeint, {label}",
                    "passed": chk.passed, "summary": chk.summary(), "values": chk.max_rel})
        log(f"  check: {out[-1]['name']}: {chk.summary()}")
        if engine_ok:
            try:
                chk = crosscheck.check_engine_trajectories(model)
                out.append({"name": f"engine euler vs C on engine.brownian_increments, {label}",
                            "passed": chk.passed, "summary": chk.summary(),
                            "values": chk.max_rel})
            except Exception as exc:  # noqa: BLE001
                out.append({"name": f"engine euler vs C, {label}", "passed": False,
                            "summary": f"could not run: {_error_note(exc)}"})
            log(f"  check: {out[-1]['name']}: {out[-1]['summary']}")
        P, S = cfg.stats_size
        st = crosscheck.check_c_statistics(model, n_paths=P, n_steps=S, dt=DT, seed=SEED)
        out.append({"name": f"C run mode vs NumPy statistics, {label}", "passed": st.passed,
                    "summary": st.summary()})
        log(f"  check: {out[-1]['name']}: {st.summary()}")
        st = crosscheck.check_c_statistics(model, n_paths=P, n_steps=S, dt=DT, seed=SEED,
                                           simd=True)
        out.append({"name": f"SIMD C run mode vs NumPy statistics, {label}",
                    "passed": st.passed, "summary": st.summary()})
        log(f"  check: {out[-1]['name']}: {st.summary()}")
        out.append(_simd_vs_c_run(model, P, S, label))
        log(f"  check: {out[-1]['name']}: {out[-1]['summary']}")
        if jax_available():
            try:
                st = crosscheck.check_jax_statistics(model, n_paths=P, n_steps=S, dt=DT,
                                                     seed=SEED)
                out.append({"name": f"JAX (own normals) vs NumPy statistics, {label}",
                            "passed": st.passed, "summary": st.summary()})
            except Exception as exc:  # noqa: BLE001
                out.append({"name": f"JAX statistics, {label}", "passed": False,
                            "summary": f"could not run: {_error_note(exc)}"})
            log(f"  check: {out[-1]['name']}: {out[-1]['summary']}")
    if not np.array_equal(paper_model().W, directed_weights()):
        out.append({"name": "directed graph", "passed": False,
                    "summary": "the engine's directed preset differs from the graph built "
                               "into the C loop's run mode: its timings use a different graph"})
    return out


#: Relative agreement of the two C loops' run-mode checksums (the same xoshiro streams per
#: path; libmvec's log/cos/sin and -ffast-math contractions differ from libm by a few ulp).
SIMD_RUN_RTOL = 1e-9


def _simd_vs_c_run(model: Model, P: int, S: int, label: str) -> dict[str, Any]:
    a = c_loop.run(P, S, DT, SEED, protocol=model.protocol, gamma=model.gamma)
    b = simd_loop.run(P, S, DT, SEED, protocol=model.protocol, gamma=model.gamma)
    keys = ("mean_final_xi2", "mean_final_log_xi2", "mean_final_c")
    rel = {k: abs(a[k] - b[k]) / max(abs(a[k]), 1e-300) for k in keys}
    passed = all(np.isfinite(v) and v <= SIMD_RUN_RTOL for v in rel.values())
    parts = ", ".join(f"{k}: {a[k]:.10g} vs {b[k]:.10g} (rel {rel[k]:.1e})" for k in keys)
    return {"name": f"SIMD C vs C run mode (same streams per path), {label}", "passed": passed,
            "summary": f"{'PASS' if passed else 'FAIL'} ({P} paths x {S} steps, rel tol "
                       f"{SIMD_RUN_RTOL:g}: {parts})", "values": rel}


def _time_c(protocol: str, P: int, S: int, repeats: int, simd: bool = False) -> Timing:
    runner = simd_loop.run if simd else c_loop.run

    def once():
        out = runner(P, S, DT, SEED, protocol=protocol)
        return out["elapsed_s"], out.get("cpu_s", out["elapsed_s"])

    return measure(once, repeats=repeats, self_timed=True)


def _thread_cost_text(rows: list[dict[str, Any]]) -> str:
    """What the CPU time of the 2-thread rows says: more CPU for the same work means the
    workers slow each other down; the rest is the one-threaded bookkeeping between batches."""
    rises = [100.0 * (t["cpu_2t"] / t["cpu_1t"] - 1.0) for t in rows
             if t.get("cpu_1t") and t.get("cpu_2t")]
    tail = ("the kernel and the statistics passes are split over both workers (blocks, "
            "record ranges); Python's bookkeeping between batches (merging, assembling the "
            "partial result) runs on one thread.")
    if not rises:
        return tail
    lo, hi = min(rises), max(rises)
    spread = f"{lo:.0f}%" if round(lo) == round(hi) else f"{lo:.0f}-{hi:.0f}%"
    return (f"the same run takes {spread} more CPU seconds on two threads than on one (the "
            "two workers slow each other down); " + tail)


def throughput(cfg: Config, log: Log) -> dict[str, Any]:
    engine_ok, engine_msg = engine_status()
    notes = [
        f"dt = {DT:g}; C loop compiled as `{c_loop.compile_command()}`; C time is its own "
        "integration loop (process start-up excluded).",
        "NumPy: one process thread (OPENBLAS_NUM_THREADS=1), paths in blocks of 2048.",
        f"sdeint runs only {cfg.sdeint_size[0]} paths x {cfg.sdeint_size[1]} steps (it calls "
        "Python drift/diffusion functions every step); its rate is per path-step like the "
        "others, compared with the C loop at the same size.",
        "Sizes (paths x steps): " + ", ".join(f"{P:,} x {S:,}" for P, S in cfg.sizes)
        + "; the large-path case runs fewer steps to keep the suite short (the cost per "
        "path-step does not depend on the step count at a fixed record density).",
        f"Engine: engine.simulate wall time with x0 fixed (the C loop's), record_every = "
        f"{RECORD_EVERY}; warm-up = one run of the same scenario with {WARM_LABEL} "
        "(same compiled kernel); 'kernel' = share of the time inside the numba kernel.",
        f"SIMD C: `{simd_loop.compile_command()}`; 16 paths in lockstep, structure of arrays, "
        "lane loops innermost, glibc's libmvec log/cos/sin; the same xoshiro256++ stream per "
        "path as the plain C loop. " + _vec_note(),
        "ratio to C / ratio to SIMD C = path-steps/s divided by the plain / SIMD C loop's at "
        "the same protocol and size (both are Euler only: for other schemes the ratio is to "
        "C Euler). The headline ratio is engine (1 thread) / SIMD C.",
        "JAX: 'XLA default' runs in this process (XLA may use both cores); '1 core' runs in a "
        "subprocess pinned to one CPU (sched_setaffinity before JAX starts), the same core "
        "count as the engine's 1-thread rows. JIT compile excluded (first call = warm-up).",
        "per CPU-s = path-steps per second of process CPU time (all threads; best repeat): "
        "steadier than wall time when other jobs share the machine, and for 2 threads it "
        "shows the parallel overhead (ideal: equal to the 1-thread value).",
        "Targets that compare two engine runs (recording, 2 threads vs 1, schemes vs Euler) "
        "time the two in turns (a, b, a, b, ...; benchmarks.timing.measure_interleaved) and "
        "compare their best repeats: the shared host's speed drifts for minutes at a time, "
        "and rows timed one after the other gave scheme ratios of 1.0-1.6x for the same "
        "code.",
    ]
    if not engine_ok:
        notes.append(f"Engine rows skipped: {engine_msg}.")
    log("(1) throughput: cross-checks")
    checks = run_checks(cfg, log, engine_ok)
    rows: list[dict[str, Any]] = []
    c_rates: dict[tuple[str, int, int], tuple[float, float]] = {}
    simd_rates: dict[tuple[str, int, int], tuple[float, float]] = {}
    for protocol, model in models().items():
        sizes = list(cfg.sizes)
        for P, S in [*sizes, cfg.sdeint_size]:
            t = _time_c(protocol, P, S, cfg.repeats)
            r = row("C loop", protocol, "euler", 1, P, S, t)
            c_rates[(protocol, P, S)] = (r["rate"], r["rate_cpu"])
            rows.append(r)
            log(f"  C          {protocol:10s} {P:6d} x {S:6d}: {r['rate']:.3e} path-steps/s")
        for P, S in sizes:
            t = _time_c(protocol, P, S, cfg.repeats, simd=True)
            r = row("SIMD C (16 lanes, libmvec)", protocol, "euler", 1, P, S, t)
            simd_rates[(protocol, P, S)] = (r["rate"], r["rate_cpu"])
            rows.append(r)
            log(f"  SIMD C     {protocol:10s} {P:6d} x {S:6d}: {r['rate']:.3e} path-steps/s")
        for P, S in sizes:
            t = measure(lambda m=model, P=P, S=S: simulate_numpy(m, P, S, DT, seed=SEED),
                        repeats=cfg.repeats)
            rows.append(row("NumPy (vectorised)", protocol, "euler", 1, P, S, t))
            log(f"  NumPy      {protocol:10s} {P:6d} x {S:6d}: {rows[-1]['rate']:.3e}")
        P, S = cfg.sdeint_size
        t = measure(lambda m=model, P=P, S=S: simulate_sdeint(m, P, S, DT, seed=SEED),
                    repeats=cfg.repeats,
                    warmup=lambda m=model, S=S: simulate_sdeint(m, 1, S, DT, seed=SEED),
                    warmup_label="1 path")
        rows.append(row("sdeint itoEuler", protocol, "euler", 1, P, S, t,
                        note="per-path Python loop; fewer paths/steps"))
        log(f"  sdeint     {protocol:10s} {P:6d} x {S:6d}: {rows[-1]['rate']:.3e}")
        rows += _jax_rows(cfg, model, protocol, log)
        if engine_ok:
            rows += _engine_rows(cfg, model, protocol, log)
    for r in rows:
        c = c_rates.get((r["protocol"], r["paths"], r["steps"]))
        if r["rate"] and c:
            r["ratio_c"] = r["rate"] / c[0]
            if r["rate_cpu"] and c[1]:
                r["ratio_c_cpu"] = r["rate_cpu"] / c[1]
        v = simd_rates.get((r["protocol"], r["paths"], r["steps"]))
        if r["rate"] and v:
            r["ratio_simd"] = r["rate"] / v[0]
            if r["rate_cpu"] and v[1]:
                r["ratio_simd_cpu"] = r["rate_cpu"] / v[1]
    ceiling_value = None
    try:
        ceiling = c_loop.parallel_ceiling(2000, 2000 if not cfg.quick else 200, DT)
        ceiling_value = ceiling["ceiling"]
        notes.append(
            "Two-core ceiling of this machine: two copies of the C loop started together take "
            f"{ceiling['pair_s']:.3f} s against {ceiling['alone_s']:.3f} s for one alone, so "
            f"a perfectly parallel 2-thread program can reach {ceiling['ceiling']:.2f}x its "
            "1-thread speed here (the engine's 2-thread rows are bounded by this).")
        log(f"  two-core ceiling (2 C loops at once): {ceiling['ceiling']:.2f}x")
    except Exception as exc:  # noqa: BLE001
        notes.append(f"Two-core ceiling not measured: {_error_note(exc)}")
    try:
        normals = c_loop.rng_rate(20_000_000 if not cfg.quick else 2_000_000)
        notes.append(f"C generator alone (xoshiro256++ + Box-Muller): {normals:.3e} normals/s.")
    except Exception as exc:  # noqa: BLE001
        notes.append(f"C generator rate not measured: {_error_note(exc)}")
    targets: list[dict[str, Any]] = []
    if engine_ok:
        log("(1) throughput: cost of statistics, threads, targets")
        targets = _targets(cfg, rows, ceiling_value, log)
    return {"rows": rows, "checks": checks, "notes": notes, "engine": engine_msg,
            "targets": targets, "repeats": cfg.repeats,
            "target_notes": blocker_notes(targets, ceiling_value)}


def _jax_rows(cfg: Config, model: Model, protocol: str, log: Log) -> list[dict[str, Any]]:
    if not jax_available():
        return [row("JAX (lax.scan + vmap)", protocol, "euler", "-", 0, 0, None,
                    note="not installed")]
    out = []
    for P, S in cfg.sizes:
        try:
            run = make_jax_simulator(model, S, DT)
            t = measure(lambda run=run, P=P: run(SEED, P), repeats=cfg.repeats,
                        warmup_label="same call (includes jit compile)")
            out.append(row("JAX (lax.scan + vmap)", protocol, "euler", "XLA default", P, S, t))
            log(f"  JAX        {protocol:10s} {P:6d} x {S:6d}: {out[-1]['rate']:.3e}")
        except Exception as exc:  # noqa: BLE001
            out.append(row("JAX (lax.scan + vmap)", protocol, "euler", "-", P, S, None,
                           note=_error_note(exc)))
        try:
            res = time_jax_on_cores(protocol, P, S, DT, SEED, cfg.repeats, cores=1)
            t = Timing(res["times"], res["cpu_times"], "same call (includes jit compile)")
            out.append(row("JAX (lax.scan + vmap)", protocol, "euler", "1 core", P, S, t,
                           note="subprocess pinned to 1 CPU"))
            log(f"  JAX 1 core {protocol:10s} {P:6d} x {S:6d}: {out[-1]['rate']:.3e}")
        except Exception as exc:  # noqa: BLE001
            out.append(row("JAX (lax.scan + vmap)", protocol, "euler", "1 core", P, S, None,
                           note=_error_note(exc)))
    return out


def _vec_note() -> str:
    try:
        v = simd_loop.vectorisation()
    except Exception as exc:  # noqa: BLE001
        return f"(vectorisation report unavailable: {_error_note(exc)})"
    return (f"gcc -fopt-info-vec: {v['vectorised_loops']} loops vectorised "
            f"({'/'.join(v['vector_bytes'])}-byte vectors); libmvec functions called: "
            f"{', '.join(v['libmvec']) or 'NONE (not vectorised)'}.")


#: The warm-up of every engine timing: the same scenario, smaller (same compiled kernel).
WARM_LABEL = "16 paths x 100 steps"


def _warm(sc):
    """:data:`WARM_LABEL`'s run of ``sc``."""
    return sc.replace(n_paths=min(sc.n_paths, 16), T=min(sc.n_steps, 100) * sc.dt)


def _recording_pair(model: Model, P: int, S: int, repeats: int
                    ) -> tuple[Timing, Timing, int, dict[str, float], dict[str, float]]:
    """Default recording against 2 records on 1 thread, timed in turns; returns both timings,
    the default's record count and each run's breakdown."""
    import engine
    from engine._simulate import recording_step

    sc = crosscheck.engine_scenario_for(model, n_paths=P, n_steps=S, dt=DT, seed=SEED)
    two = sc.replace(record_every=S)
    with numba_threads(1):
        t_def, t_two = measure_interleaved(
            [lambda: engine.simulate(sc), lambda: engine.simulate(two)], repeats=repeats,
            warmups=[lambda: engine.simulate(_warm(sc))], warmup_label=WARM_LABEL)
        parts, parts_two = breakdown(sc), breakdown(two)
    return t_def, t_two, S // recording_step(sc) + 1, parts, parts_two


def _thread_pair(model: Model, P: int, S: int, repeats: int) -> tuple[Timing, Timing]:
    """The default-recording run on 1 and on 2 threads, timed in turns."""
    import engine

    sc = crosscheck.engine_scenario_for(model, n_paths=P, n_steps=S, dt=DT, seed=SEED)

    def on(threads: int):
        def run():
            with numba_threads(threads):
                return engine.simulate(sc)
        return run
    return tuple(measure_interleaved([on(1), on(2)], repeats=repeats,
                                     warmups=[lambda: engine.simulate(_warm(sc))],
                                     warmup_label=WARM_LABEL))


def _scheme_pair(model: Model, scheme: str, P: int, S: int,
                 repeats: int) -> tuple[Timing, Timing]:
    """Euler and ``scheme`` on 1 thread (the engine rows' recording), timed in turns."""
    import engine

    euler = crosscheck.engine_scenario_for(model, n_paths=P, n_steps=S, dt=DT, seed=SEED,
                                           record_every=RECORD_EVERY)
    other = euler.replace(scheme=scheme)
    with numba_threads(1):
        return tuple(measure_interleaved(
            [lambda: engine.simulate(euler), lambda: engine.simulate(other)], repeats=repeats,
            warmups=[lambda: engine.simulate(_warm(euler)), lambda: engine.simulate(_warm(other))],
            warmup_label=WARM_LABEL))


def blocker_notes(targets: list[dict[str, Any]], ceiling: float | None) -> list[str]:
    """What blocks each missed target, from the measurements themselves."""
    notes = []
    rec = [t for t in targets if t["name"].startswith("recording cost") and "default_s" in t]
    missed = [t for t in rec if t["holds"] is False]
    if missed:
        worst = max(missed, key=lambda t: t["value"])
        P, S, R = worst["paths"], worst["steps"], worst["records"]
        step_ns = 1e9 * worst["two_s"] / (P * S)
        record_ns = 1e9 * (worst["default_s"] - worst["two_s"]) / (P * max(R - 2, 1))
        b, b2 = worst["breakdown"], worst["breakdown_two"]
        kernel_rec = (b["simulate_batch"] * b["wall_s"] - b2["simulate_batch"] * b2["wall_s"])
        kernel_rec_ns = 1e9 * kernel_rec / (P * max(R - 2, 1))
        hist_ns = 1e9 * b.get("accumulate_log_histogram", 0.0) * b["wall_s"] / (P * R * 9)
        notes.append(
            f"Recording cost (missed at {', '.join(t['name'].split(', ')[1] for t in missed)}): "
            f"the default keeps about 500 records whatever the step count, so at {S:,} steps "
            f"it records every {'' if S // max(R - 1, 1) <= 1 else f'{S // (R - 1)}th '}step. "
            "A record costs "
            f"{record_ns:.0f} ns per path (9 per-path values: |theta|^2, the n components, "
            "the banded gains, each then binned into the quantile histograms (sorted for the "
            "exact bands up to 1,000 paths) and merged into the top values; the moments are "
            "summed in the record loop) "
            f"against {step_ns:.0f} ns for an Euler step "
            f"({P:,} paths x {S:,} steps). Of the extra {worst['default_s'] - worst['two_s']:.2f}"
            f" s, {kernel_rec:.2f} s are the kernel's own record loop and the rest the "
            f"separate passes ({_breakdown_text(b)}). Reaching 1.3x at one record per step "
            f"would need a record below {0.3 * step_ns:.0f} ns per path."
            + (f" The histogram binning alone took {hist_ns:.1f} ns per value here "
               f"({9 * hist_ns:.0f} ns per path-record), "
               + ("so binning inside the kernel (values still in cache) would not reach it "
                  "either." if 9 * hist_ns >= 0.3 * step_ns else
                  f"within that; the kernel's record loop ({kernel_rec_ns:.0f} ns per "
                  "path-record) alone is not.")
               if hist_ns else "")
            + " Fewer records at short horizons would, and would change what the plots "
            "show: by decision the default keeps a record per step there (README, \"What "
            "blocks the missed targets\"); a run that needs the speed sets record_every.")
    all_thr = [t for t in targets if t["name"].startswith("2 threads")]
    thr = [t for t in all_thr if t["holds"] is False]
    if thr:
        values = ", ".join(f"{t['value']:.2f}x" for t in thr)
        notes.append(
            f"2 threads >= 1.8x: missed at {len(thr)} of {len(all_thr)} sizes "
            f"({values}); the machine's own two-core "
            f"ceiling in this run (two copies of the C loop at once) was "
            f"{'-' if ceiling is None else f'{ceiling:.2f}x'}"
            + (", so another job held the second core and no 2-thread program could reach "
               "1.8x here. Re-measure on an idle machine (ceiling near 2) before reading "
               "these rows." if ceiling is not None and ceiling < 1.8 else
               ": the machine allowed it, so the engine itself is the blocker: "
               + _thread_cost_text(thr)))
    simd = [t for t in targets if t["name"].startswith("engine Euler / SIMD C")
            and t["holds"] is False]
    two = {(t["paths"], t["steps"]): t for t in rec}
    for t in simd:
        sizes = t["name"].split(", ")[1]
        P, S = (int(v.replace(",", "")) for v in sizes.replace(" paths", "").replace(
            " steps", "").split(" x "))
        r2 = two.get((P, S))
        extra = ""
        if r2:
            kernel_rate = P * S / (r2["two_s"] * r2["breakdown_two"]["simulate_batch"])
            simd_rate = t.get("simd_rate")
            share = f" = {kernel_rate / simd_rate:.2f}x SIMD C" if simd_rate else ""
            kernel_short = simd_rate is not None and kernel_rate / simd_rate < 0.6
            extra = (f"; the engine's kernel alone (2 records, Python passes excluded) runs "
                     f"{kernel_rate:.3g} path-steps/s{share}: "
                     + ("the compiled step alone is below the target (numba/LLVM with "
                        "series ln/cos/sin against gcc -O3 -ffast-math with libmvec); "
                        f"recording every {RECORD_EVERY} steps and the passes after the "
                        "kernel add the rest" if kernel_short else
                        "the kernel meets the target; recording every "
                        f"{RECORD_EVERY} steps and the passes after the kernel are the gap"))
        notes.append(f"Euler >= 0.6x SIMD C at {sizes}: {t['value']:.2f}x{extra}.")
    return notes


def _cpu_ratio(a: dict[str, Any], b: dict[str, Any]) -> str:
    """rate_cpu(a) / rate_cpu(b), i.e. CPU time of b over CPU time of a (steadier than wall
    time when other jobs share the machine)."""
    if a.get("rate_cpu") and b.get("rate_cpu"):
        return f"{a['rate_cpu'] / b['rate_cpu']:.2f}x"
    return "-"


def _find(rows: list[dict[str, Any]], **match) -> dict[str, Any] | None:
    for r in rows:
        if all(r.get(k) == v for k, v in match.items()) and r.get("rate"):
            return r
    return None


def _target(name: str, value: float | None, target: str, ok: bool | None,
            detail: str) -> dict[str, Any]:
    return {"name": name, "value": value, "target": target,
            "holds": None if value is None else bool(ok), "detail": detail}


def _targets(cfg: Config, rows: list[dict[str, Any]], ceiling: float | None,
             log: Log) -> list[dict[str, Any]]:
    """The issue's targets (paper example, directed, unified mu = 1, Euler unless named):
    cost of statistics (default recording vs 2 records), 2 threads vs 1, engine vs SIMD C and
    JAX, and the schemes against Euler. Ratios of best wall times (the CPU-time ratio beside
    it in the detail); the engine-against-engine ratios time their two runs in turns."""
    model = paper_model()
    out: list[dict[str, Any]] = []
    for S in cfg.recording_steps:
        for P in cfg.recording_paths:
            try:
                t_def, t_two, n_rec, parts, parts_two = _recording_pair(model, P, S,
                                                                        cfg.repeats)
            except Exception as exc:  # noqa: BLE001
                out.append(_target(f"recording cost, {P:,} paths x {S:,} steps", None,
                                   "<= 1.3x", None, _error_note(exc)))
                continue
            ratio = t_def.best / t_two.best
            out.append(_target(
                f"recording cost, {P:,} paths x {S:,} steps, 1 thread", ratio, "<= 1.3x",
                ratio <= 1.3,
                f"default recording ({n_rec} records) {P * S / t_def.best:.3g} path-steps/s "
                f"vs 2 records {P * S / t_two.best:.3g}; CPU ratio "
                f"{t_def.best_cpu / t_two.best_cpu:.2f}x; time of a default run: "
                f"{_breakdown_text(parts)}; of a 2-record run: {_breakdown_text(parts_two)}"))
            out[-1].update(breakdown=parts, breakdown_two=parts_two, paths=P, steps=S,
                           records=n_rec, default_s=t_def.best, two_s=t_two.best)
            log(f"  {out[-1]['name']}: {ratio:.2f}x ({out[-1]['detail']})")
    if max_threads() >= 2:
        for S in cfg.recording_steps:
            for P in cfg.thread_paths:
                try:
                    t1, t2 = _thread_pair(model, P, S, cfg.repeats)
                except Exception as exc:  # noqa: BLE001
                    out.append(_target(f"2 threads vs 1, {P:,} paths x {S:,} steps", None,
                                       ">= 1.8x", None, _error_note(exc)))
                    continue
                speedup = t1.best / t2.best
                out.append(_target(
                    f"2 threads vs 1, {P:,} paths x {S:,} steps, default recording", speedup,
                    ">= 1.8x", speedup >= 1.8,
                    f"1 thread {P * S / t1.best:.3g}, 2 threads {P * S / t2.best:.3g} "
                    f"path-steps/s; CPU-s per run 1T {t1.best_cpu:.3g}, 2T {t2.best_cpu:.3g}"
                    + (f"; machine's two-core ceiling {ceiling:.2f}x" if ceiling else "")))
                out[-1].update(cpu_1t=t1.best_cpu, cpu_2t=t2.best_cpu)
                log(f"  {out[-1]['name']}: {speedup:.2f}x")
    for P, S in cfg.sizes:
        eng = _find(rows, implementation="engine", protocol="unified", scheme="euler",
                    threads=1, paths=P, steps=S)
        simd = _find(rows, implementation="SIMD C (16 lanes, libmvec)", protocol="unified",
                     paths=P, steps=S)
        if eng and simd:
            ratio = eng["rate"] / simd["rate"]
            out.append(_target(
                f"engine Euler / SIMD C, {P:,} paths x {S:,} steps, 1 thread", ratio,
                ">= 0.6x" + ("" if P >= 10_000 else " (target set at 10,000 paths)"),
                ratio >= 0.6,
                f"engine {eng['rate']:.3g} (record_every {RECORD_EVERY}) vs SIMD C "
                f"{simd['rate']:.3g} path-steps/s; CPU ratio "
                f"{(eng['rate_cpu'] or 0) / (simd['rate_cpu'] or 1):.2f}x"))
            out[-1]["simd_rate"] = simd["rate"]
        jax1 = _find(rows, implementation="JAX (lax.scan + vmap)", protocol="unified",
                     threads="1 core", paths=P, steps=S)
        if eng and jax1:
            ratio = eng["rate"] / jax1["rate"]
            out.append(_target(f"engine / JAX, {P:,} paths x {S:,} steps, 1 core", ratio,
                               ">= 3x", ratio >= 3.0,
                               f"engine {eng['rate']:.3g} vs JAX {jax1['rate']:.3g} "
                               f"path-steps/s; CPU-time ratio {_cpu_ratio(eng, jax1)}"))
        for scheme, bound in (("milstein", 1.2), ("tamed", 1.2), ("implicit", 2.0)):
            name = f"{scheme} time / Euler time, {P:,} paths x {S:,} steps"
            try:
                t_euler, t_other = _scheme_pair(model, scheme, P, S, cfg.repeats)
            except Exception as exc:  # noqa: BLE001
                out.append(_target(name, None, f"<= {bound:g}x", None, _error_note(exc)))
                continue
            ratio = t_other.best / t_euler.best
            out.append(_target(name, ratio, f"<= {bound:g}x", ratio <= bound,
                               f"{scheme} {P * S / t_other.best:.3g} vs Euler "
                               f"{P * S / t_euler.best:.3g} path-steps/s (record_every "
                               f"{RECORD_EVERY}, 1 thread, timed in turns); CPU-time ratio "
                               f"{t_other.best_cpu / t_euler.best_cpu:.2f}x"))
            log(f"  {name}: {ratio:.2f}x")
    return out


def _engine_case(model: Model, scheme: str, P: int, S: int, repeats: int,
                 **extra) -> tuple[Timing, float, int]:
    """Time engine.simulate; returns (timing, kernel share of the best run, diverged paths)."""

    sc = crosscheck.engine_scenario_for(model, n_paths=P, n_steps=S, dt=DT, scheme=scheme,
                                        seed=SEED, record_every=RECORD_EVERY, **extra)
    return _time_engine(sc, _warm(sc), WARM_LABEL, repeats)


def _time_engine(sc, warm, warm_label: str, repeats: int) -> tuple[Timing, float, int]:
    """Time engine.simulate(sc) after one run of ``warm``; returns (timing, kernel share of
    the best run, most diverged paths in any run)."""
    import engine

    shares: list[float] = []
    diverged = [0]

    def once():
        with kernel_timer() as spent:
            t0 = time.perf_counter()
            result = engine.simulate(sc)
            wall = time.perf_counter() - t0
        shares.append(sum(spent) / wall if spent else float("nan"))
        diverged[0] = max(diverged[0], int(result.n_diverged))
        return result

    timing = measure(once, repeats=repeats, warmup=lambda: engine.simulate(warm),
                     warmup_label=warm_label)
    return timing, shares[int(np.argmin(timing.times))], diverged[0]


def _engine_rows(cfg: Config, model: Model, protocol: str, log: Log) -> list[dict[str, Any]]:
    import engine

    out = []
    threads = [t for t in cfg.threads if t <= max_threads()]
    for scheme in engine.SCHEMES:
        for n_threads in threads:
            for P, S in cfg.sizes:
                try:
                    with numba_threads(n_threads):
                        t, share, diverged = _engine_case(model, scheme, P, S, cfg.repeats)
                    note = f"kernel {100 * share:.0f}%"
                    if diverged:
                        note += f"; {diverged} paths DIVERGED (stopped early: rate inflated)"
                    out.append(row("engine", protocol, scheme, n_threads, P, S, t, note))
                    log(f"  engine     {protocol:10s} {scheme:9s} {n_threads}T {P:6d} x {S:6d}: "
                        f"{out[-1]['rate']:.3e} ({note})")
                except Exception as exc:  # noqa: BLE001
                    out.append(row("engine", protocol, scheme, n_threads, P, S, None,
                                   note=_error_note(exc)))
                    log(f"  engine     {protocol} {scheme} {n_threads}T {P} x {S}: "
                        f"{_error_note(exc)}")
    return out


# ----------------------------------------------------------------------------- (2) dashboard

BROWSER_LATENCY_FILE = "browser_latency.json"


def read_browser_latency(out_dir: Path) -> dict[str, Any] | None:
    """The browser-side numbers another engineer writes to ``out/browser_latency.json``."""
    path = Path(out_dir) / BROWSER_LATENCY_FILE
    if not path.exists():
        return None
    try:
        return {"path": str(path), "data": json.loads(path.read_text())}
    except (OSError, ValueError) as exc:
        return {"path": str(path), "error": _error_note(exc)}


def dashboard(cfg: Config, log: Log, out_dir: Path) -> dict[str, Any]:
    """Parameter change -> result ready, engine side, for the default scenario (warm)."""
    browser = read_browser_latency(out_dir)
    ok, msg = engine_status()
    if not ok:
        return {"skipped": msg, "rows": [], "notes": [], "browser": browser}
    import engine

    base = engine.Scenario()
    log(f"(2) dashboard latency: default scenario {base!r}")
    engine.simulate(base)  # warm: compiled kernel, cached SARE
    k1_values = itertools.cycle([1.05, 1.1, 1.15, 1.2, 1.25, 1.3, 1.35])
    c_scales = itertools.count(1)
    rows = []

    def change_k1():
        return engine.simulate(base.replace(k1=next(k1_values)))

    def change_noise():  # a new C: the SARE is solved again (its cache misses)
        return engine.simulate(base.replace(C=base.C * (1.0 + 1e-6 * next(c_scales))))

    def first_partial():
        it = engine.simulate_iter(base.replace(k1=next(k1_values)))
        first = next(it)
        it.close()
        return first

    cases = [
        ("k1 changed -> simulate() complete", change_k1),
        ("C changed (SARE re-solved) -> simulate() complete", change_noise),
        ("k1 changed -> first partial result of simulate_iter()", first_partial),
    ]
    if cfg.quick:
        del cases[1]
    for label, fn in cases:
        try:
            # the default run above is the warm-up of every case (same compiled kernel)
            t = measure(fn, repeats=cfg.dashboard_repeats, warmup=lambda: None,
                        warmup_label="one default run before the first case")
            rows.append({"case": label, "scheme": base.scheme, "paths": base.n_paths,
                         "steps": base.n_steps, "threads": max_threads(),
                         "best_s": t.best, "median_s": t.median, "times": t.times})
            log(f"  {label}: best {1e3 * t.best:.0f} ms, median {1e3 * t.median:.0f} ms")
        except Exception as exc:  # noqa: BLE001
            rows.append({"case": label, "error": _error_note(exc)})
            log(f"  {label}: {_error_note(exc)}")
    notes = [f"engine.Scenario() defaults: scheme {base.scheme!r}, {base.n_paths} paths x "
             f"{base.n_steps} steps, {max_threads()} numba threads; warm (kernel compiled, "
             f"one default run before timing); best/median of "
             f"{max(3, cfg.dashboard_repeats)}." + (" --quick: the SARE re-solve case is "
                                                    "skipped." if cfg.quick else ""),
             "Each repeat changes the parameter again (a fresh validated Scenario), as a "
             "slider move would."]
    return {"rows": rows, "notes": notes, "browser": browser}


# ----------------------------------------------------------------------------- (4) scaling

def scaling_graph(n_agents: int) -> tuple[Any, str]:
    try:
        from engine import graphs

        W = graphs.ring_with_chords(n_agents, sparse=n_agents >= 1000)
        return W, "engine.graphs.ring_with_chords (mean degree 4, seed 0)"
    except Exception as exc:  # noqa: BLE001
        return (fallback_ring_with_chords(n_agents, sparse=n_agents >= 1000),
                f"own ring + chords (engine.graphs.ring_with_chords unavailable: {exc!r})")


def fit_exponent(N: list[int], cost: list[float], low: int = 100,
                 high: int = 10_000) -> float | None:
    """Least-squares slope of log cost against log N over low <= N <= high."""
    pts = [(n, c) for n, c in zip(N, cost, strict=True)
           if low <= n <= high and c and c > 0]
    if len(pts) < 2:
        return None
    x = np.log([p[0] for p in pts])
    y = np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


def scaling(cfg: Config, log: Log) -> dict[str, Any]:
    ok, msg = engine_status()
    if not ok:
        return {"skipped": msg, "rows": [], "notes": []}
    import engine

    log("(4) scaling in N (engine, scheme euler, 1 thread)")
    rows = []
    graph_source = ""
    for N in cfg.scaling_N:
        W, graph_source = scaling_graph(N)
        S = cfg.scaling_steps
        P = cfg.scaling_paths
        sc = engine.Scenario(adjacency=W, scheme="euler", n_paths=P, T=S * DT, dt=DT,
                             x0_range=(-0.1, 0.1), record_every=RECORD_EVERY, seed=SEED)
        try:
            with numba_threads(1):
                t, share, diverged = _time_engine(sc, sc.replace(n_paths=8, T=min(S, 20) * DT),
                                                  "8 paths x 20 steps", cfg.repeats)
        except Exception as exc:  # noqa: BLE001
            rows.append({"agents": N, "paths": P, "steps": S, "error": _error_note(exc)})
            log(f"  N={N}: {_error_note(exc)}")
            continue
        per_path_step = t.best / (P * S)
        rows.append({"agents": N, "paths": P, "steps": S, "threads": 1, "best_s": t.best,
                     "median_s": t.median, "s_per_path_step": per_path_step,
                     "s_per_agent_step": per_path_step / N,
                     "cpu_s_per_path_step": t.best_cpu / (P * S), "diverged": diverged,
                     "kernel_share": share})
        log(f"  N={N:6d}: {P} paths x {S} steps, {per_path_step:.3e} s/path-step, "
            f"{per_path_step / N:.3e} s/agent-step" + (f", {diverged} DIVERGED"
                                                     if diverged else ""))
    good = [r for r in rows if "s_per_path_step" in r]
    exponent = fit_exponent([r["agents"] for r in good], [r["s_per_path_step"] for r in good])
    exponent_cpu = fit_exponent([r["agents"] for r in good],
                                [r["cpu_s_per_path_step"] for r in good])
    big = _big_case(cfg, log)
    notes = [f"Graph: {graph_source}; x0 uniform on [-0.1, 0.1] (an explicit step stays stable "
             "for every N), unified protocol mu = 1, dt = 1e-3, record_every = "
             f"{RECORD_EVERY}, numba threads = 1; {cfg.scaling_paths} paths at every N, so "
             "every N runs the same blocks (engine._simulate.block_lanes: 2 x 32 lanes for 64 "
             "paths) and the exponent compares like with like. With more paths small graphs "
             "get wider blocks and run faster per agent-step (N = 100: about 7 ns with 256 "
             "paths against 9 ns with 64), which raised the exponent fitted in earlier runs "
             "(1.13 with 256 paths at N = 100 and 64 at N = 10,000).",
             "Fitted exponent: least-squares slope of log(s per path-step) against log N for "
             "N = 100 ... 10,000 (1 = linear in N), from wall time and from process CPU "
             "time (steadier on a shared machine)."]
    return {"rows": rows, "exponent": exponent, "exponent_cpu": exponent_cpu, "big_case": big,
            "notes": notes}


def _big_case(cfg: Config, log: Log) -> dict[str, Any]:
    import engine

    N, P, S = cfg.big_case
    W, _ = scaling_graph(N)
    sc = engine.Scenario(adjacency=W, scheme="euler", n_paths=P, T=S * DT, dt=DT,
                         x0_range=(-0.1, 0.1), record_every=RECORD_EVERY, seed=SEED)
    try:
        t = measure(lambda: engine.simulate(sc), repeats=cfg.repeats,
                    warmup=lambda: engine.simulate(sc.replace(n_paths=8, T=20 * DT)),
                    warmup_label="8 paths x 20 steps")
    except Exception as exc:  # noqa: BLE001
        return {"agents": N, "paths": P, "steps": S, "error": _error_note(exc)}
    log(f"  {N} agents x {P} paths x {S} steps ({max_threads()} threads): best {t.best:.2f} s")
    return {"agents": N, "paths": P, "steps": S, "threads": max_threads(), "best_s": t.best,
            "median_s": t.median}


def scaling_plot(result: dict[str, Any], path: Path) -> Path | None:
    """Bokeh standalone HTML (resources inline: opens offline) of cost against N."""
    good = [r for r in result.get("rows", []) if "s_per_path_step" in r]
    if not good:
        return None
    from bokeh.embed import file_html
    from bokeh.layouts import row as bk_row
    from bokeh.models import ColumnDataSource, HoverTool
    from bokeh.plotting import figure
    from bokeh.resources import INLINE

    N = np.array([r["agents"] for r in good], dtype=float)
    per_path = np.array([r["s_per_path_step"] for r in good])
    source = ColumnDataSource({"N": N, "per_path_us": 1e6 * per_path,
                               "per_agent_ns": 1e9 * per_path / N,
                               "paths": [r["paths"] for r in good],
                               "steps": [r["steps"] for r in good]})
    hover = HoverTool(tooltips=[("N", "@N{0,0}"), ("us / path-step", "@per_path_us{0.000}"),
                                ("ns / agent-step", "@per_agent_ns{0.0}"),
                                ("paths x steps", "@paths x @steps")])
    exponent = result.get("exponent")
    title = "engine cost per path-step vs agents"
    if exponent is not None:
        title += f" (fitted exponent {exponent:.2f}, N = 100 ... 10,000)"
    p1 = figure(title=title, x_axis_type="log", y_axis_type="log", width=560, height=400,
                x_axis_label="agents N", y_axis_label="microseconds per path-step",
                tools="pan,wheel_zoom,box_zoom,reset,save")
    p1.add_tools(hover)
    p1.line("N", "per_path_us", source=source, line_width=2)
    p1.scatter("N", "per_path_us", source=source, size=9)
    if exponent is not None:
        sel = (N >= 100) & (N <= 10_000)
        coef = np.polyfit(np.log(N[sel]), np.log(per_path[sel]), 1)
        xs = np.array([N.min(), N.max()])
        p1.line(xs, 1e6 * np.exp(np.polyval(coef, np.log(xs))), line_dash="dashed",
                color="gray", legend_label=f"fit: N^{coef[0]:.2f}")
        p1.legend.location = "top_left"
    p2 = figure(title="cost per agent-step", x_axis_type="log", width=560, height=400,
                x_axis_label="agents N", y_axis_label="nanoseconds per agent-step",
                tools="pan,wheel_zoom,box_zoom,reset,save")
    p2.line("N", "per_agent_ns", source=source, line_width=2, color="darkorange")
    p2.scatter("N", "per_agent_ns", source=source, size=9, color="darkorange")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(file_html(bk_row(p1, p2), INLINE, "benchmarks: scaling"), encoding="utf-8")
    return path


__all__ = ["Config", "dashboard", "engine_status", "scaling", "scaling_plot", "throughput"]
