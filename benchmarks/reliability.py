"""Section 6, reliability: what one session's large request costs the others.

Measured on the sessions' own state objects in this process (as the served app runs them):

* the default scenario's run in session B (a slider move: state change to complete result),
  idle and while session A runs about the largest run the server allows;
* time from Stop, and from closing A's page, until the process is idle again (CPU time);
* resident memory across 100 page cycles (dashboard built, run, closed), and after three
  large scenarios (as many agents as the page takes, up to 250, and the most sample paths),
  with the result cache's bytes.
"""

from __future__ import annotations

import gc
import statistics
import time
from collections.abc import Callable
from typing import Any

import psutil

import engine


def _rows(*rows: tuple[str, float, str, bool | None]) -> list[dict[str, Any]]:
    return [{"measure": m, "value": v, "target": t, "met": ok} for m, v, t, ok in rows]


def _move_latency(state, values: list[float]) -> list[float]:
    """Seconds from a γ change to the complete result of the new scenario, per value."""
    out = []
    for g in values:
        t0 = time.perf_counter()
        state.gamma = g
        state.wait_idle(120)
        out.append(time.perf_counter() - t0)
        res = state.result
        if state.run_error or res is None or not res.complete or res.scenario.gamma != g:
            raise RuntimeError(f"the run for γ = {g} did not complete: {state.run_error!r}")
    return out


def _until_idle(process: psutil.Process, quiet: float = 0.005, step: float = 0.05,
                timeout: float = 10.0) -> float:
    """Seconds until the process burns less than ``quiet`` s of CPU per ``step`` s."""
    t0 = time.perf_counter()
    last = sum(process.cpu_times()[:2])
    while time.perf_counter() - t0 < timeout:
        time.sleep(step)
        now = sum(process.cpu_times()[:2])
        if now - last < quiet:
            return time.perf_counter() - t0 - step
        last = now
    return float("inf")


def _big_scenario(limits) -> engine.Scenario:
    """About the largest run the server allows: the default graph, as many paths as fit."""
    base = engine.Scenario(T=100.0, dt=1e-3, scheme="euler")
    paths = int(limits.max_run_work // (base.n_agents * base.n_steps))
    return base.replace(n_paths=max(1, paths))


def reliability(quick: bool, log: Callable[[str], None]) -> dict[str, Any]:
    from app.components.dashboard import create_app
    from app.server.serving import LIMITS
    from app.state.runner import result_cache
    from app.state.state import ExplorerState

    process = psutil.Process()
    moves = [0.1, 0.2, 0.3] if quick else [0.05 * k for k in range(1, 9)]
    b = ExplorerState(engine.Scenario(), compare_gammas="0", autorun=True)
    b.compare_enabled = False
    b.wait_idle(120)
    idle = _move_latency(b, moves)
    log(f"  slider move, idle: median {statistics.median(idle) * 1e3:.0f} ms")
    big = _big_scenario(LIMITS)
    a = ExplorerState(big, compare_gammas="0", autorun=False)
    a.compare_enabled = False
    a.run()
    time.sleep(1.0)
    loaded = _move_latency(b, [g + 0.01 for g in moves])
    a_running = a.runs.runner.busy
    log(f"  slider move while another session runs {engine.work(big):.2g} agent-path-steps: "
        f"median {statistics.median(loaded) * 1e3:.0f} ms")
    t0 = time.perf_counter()
    a.stop()
    a.runs.runner.wait_idle(30)
    stop_seconds = max(time.perf_counter() - t0, _until_idle(process))
    a.rerun()
    time.sleep(1.0)
    t0 = time.perf_counter()
    a.close()
    a.runs.runner.wait_idle(30)
    close_seconds = max(time.perf_counter() - t0, _until_idle(process))
    b.close()
    log(f"  stop -> idle {stop_seconds * 1e3:.0f} ms, close -> idle {close_seconds * 1e3:.0f} ms")

    cycles = 10 if quick else 100
    small = engine.Scenario(n_paths=20, T=1.0)
    for _ in range(3):  # warm: first pages build caches that stay
        d = create_app(small).dashboard
        d.state.wait_idle(60)
        d.state.close()
    gc.collect()
    rss0 = process.memory_info().rss
    for k in range(cycles):
        d = create_app(small.replace(seed=k)).dashboard
        d.state.wait_idle(60)
        d.state.close()
        del d
    gc.collect()
    growth = (process.memory_info().rss - rss0) / 1e6
    log(f"  {cycles} page cycles: RSS growth {growth:.0f} MB")

    rss1 = process.memory_info().rss
    states, peak_cache = [], 0
    for k in range(3):
        W = engine.presets.GRAPHS["ring"](min(250, LIMITS.max_agents))
        sc = engine.Scenario(adjacency=W, n_paths=50, T=2.0, seed=k,
                             n_sample_paths=LIMITS.max_sample_paths)
        s = ExplorerState(sc, compare_gammas="0", autorun=False)
        s.compare_enabled = False
        s.run()
        s.wait_idle(300)
        if s.result is None or not s.result.complete:
            raise RuntimeError(f"the large scenario did not run: {s.run_error or s.field_errors}")
        states.append(s)
        peak_cache = max(peak_cache, result_cache.nbytes)
    for s in states:
        s.close()
    states.clear()
    gc.collect()
    large_growth = (process.memory_info().rss - rss1) / 1e6
    cap_mb = result_cache.max_bytes / 1e6
    log(f"  three large scenarios: cache peak {peak_cache / 1e6:.0f} MB (cap {cap_mb:.0f}), "
        f"RSS growth after their pages closed {large_growth:.0f} MB")
    ratio = statistics.median(loaded) / statistics.median(idle)
    return {
        "largest_run": {"paths": big.n_paths, "steps": big.n_steps,
                        "work": engine.work(big), "still_running": a_running},
        "rows": _rows(
            ("slider move (default run), idle: median s", statistics.median(idle), "", None),
            ("same, while another session runs the largest allowed job: median s",
             statistics.median(loaded), "", None),
            ("ratio loaded / idle", ratio, "<= 2", ratio <= 2.0),
            ("Stop -> idle CPU, s", stop_seconds, "<= 0.5", stop_seconds <= 0.5),
            ("page close -> idle CPU, s", close_seconds, "<= 0.5", close_seconds <= 0.5),
            (f"RSS growth over {cycles} page cycles, MB", growth, "<= 50", growth <= 50),
            ("result cache peak with three large scenarios, MB", peak_cache / 1e6,
             f"<= {cap_mb:.0f} (cap)", peak_cache <= result_cache.max_bytes),
            ("RSS growth after the three large pages closed, MB", large_growth, "<= 50",
             large_growth <= 50),
        ),
    }


if __name__ == "__main__":
    import json

    print(json.dumps(reliability(False, print), indent=1, default=float))
