"""(8) The dashboard's own cost: what a slider move costs the app, and what the user waits.

* App-side cost of one γ move at N = 6, 100 and 400 agents: the widget's event through the
  state (one ``Scenario.replace``, the theorem report) to every view, with the engine run
  replaced by a no-op (``Runner.submit``), and separately the drawing of one result into the
  plots' sources. Run in a subprocess, so this server's agent cap can be raised to 400
  (``CONSENSUS_MAX_AGENTS``) without touching the process's other sections.
* In headless Chromium: keydown → repainted plot for the default scenario (``panel serve app``)
  beside a trivial Panel slider round trip measured in the same run, and the plotted values per
  second during one continuous drag (``benchmarks/app_latency.py``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
AGENTS = (6, 100, 400)
TARGETS = {"move_ms_400": 5.0, "paint_ms": 200.0, "above_trivial_ms": 80.0, "drag_per_s": 4.0}

_CHILD = r"""
import json, statistics, sys, time
import numpy as np
import engine
from app.components.dashboard import create_app

out = {}
for N in json.loads(sys.argv[1]):
    W = engine.presets.directed_six() if N == 6 else engine.graphs.ring_with_chords(N)
    sc = engine.Scenario(adjacency=W, n_paths=8, T=1.0, dt=1e-2, scheme="tamed")
    dash = create_app(sc).dashboard
    s = dash.state
    s.wait_idle(120)
    result = s.result
    # the engine run is not app-side cost
    s.runs.runner.submit = lambda job: s.runs.runner.generation
    s.runs.compare_runner.submit = lambda job: 0
    s.runs.exact_runner.submit = lambda job: 0
    slider = dash.controls.sliders["gamma"]
    moves, draws = [], []
    for k in range(1, 41):
        t0 = time.perf_counter()
        slider.value = round(0.01 * k, 2)
        moves.append(time.perf_counter() - t0)
    for k in range(10):
        t0 = time.perf_counter()
        dash.results._on_result()
        dash.replay._on_result()
        draws.append(time.perf_counter() - t0)
    out[N] = {"move_ms": 1e3 * statistics.median(moves[5:]),
              "move_p90_ms": 1e3 * sorted(moves[5:])[int(0.9 * len(moves[5:]))],
              "draw_ms": 1e3 * statistics.median(draws)}
    s.close()
print(json.dumps(out))
"""


def app_side_cost(agents=AGENTS) -> dict[str, Any]:
    env = {**os.environ, "CONSENSUS_MAX_AGENTS": str(max(agents)), "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(list(agents))], env=env,
                          cwd=REPO, capture_output=True, text=True, timeout=900)
    if proc.returncode:
        return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr else "failed"}
    return {str(k): v for k, v in json.loads(proc.stdout.strip().splitlines()[-1]).items()}


def browser(quick: bool) -> dict[str, Any]:
    from . import app_latency as lat

    for sub in ("tests", "tests/browser"):  # tests/browser/_support imports tests/_servers
        if str(REPO / sub) not in sys.path:
            sys.path.insert(0, str(REPO / sub))
    from _support import free_port, start_server, stop_server, wait_for_port  # noqa: PLC0415

    port = free_port()
    exe = Path(sys.executable).with_name("panel")
    # stop_server reads back the log of a server started by start_server
    server = start_server(
        [str(exe), "serve", "app", "--port", str(port), "--address", "127.0.0.1",
         f"--allow-websocket-origin=127.0.0.1:{port}"], cwd=REPO)
    try:
        wait_for_port(port, timeout=120)
        url = f"http://127.0.0.1:{port}/app"
        n = 10 if quick else 30
        trivial = lat.trivial_round_trip(n)
        page = lat.slider_to_plot(url, n=n, **lat.DASHBOARD)
        trivial_drag = lat.trivial_drag_rate(3.0)
        drag = lat.drag_rate(url, seconds=3.0, **lat.DASHBOARD)
        # where the browser's time goes: long tasks and the JS profiler, both pages
        with lat.probes.serve_trivial() as turl:
            trivial_prof = lat.profiled(turl, lat.probes.TRIVIAL_HANDLE,
                                        lat.probes.TRIVIAL_SOURCE, lat.probes.TRIVIAL_SOURCE,
                                        lat.probes.TRIVIAL_COLUMN, n=5, top=6)
        prof = lat.profiled(url, n=5, top=10, **lat.DASHBOARD)
    finally:
        stop_server(server)
    return {"trivial": trivial, "page": page, "trivial_drag": trivial_drag, "drag": drag,
            "trivial_profile": trivial_prof, "profile": prof}


def app_benchmark(quick: bool, log) -> dict[str, Any]:
    t0 = time.perf_counter()
    log("(8) app: cost of a slider move, and slider -> plot in Chromium")
    cost = app_side_cost()
    for N, row in cost.items():
        if isinstance(row, dict):
            log(f"  N = {N}: move {row['move_ms']:.2f} ms, draw one result {row['draw_ms']:.1f} ms")
    try:
        b = browser(quick)
        log(f"  slider -> plot median {b['page']['paint_ms']['median']:.0f} ms; trivial "
            f"{b['trivial']['paint_ms']['median']:.0f} ms; drag {b['drag']['distinct_per_s']:.1f} "
            "values/s")
    except Exception as exc:  # noqa: BLE001 - reported in RESULTS.md, never hidden
        b = {"error": f"{type(exc).__name__}: {exc}"}
    return {"cost": cost, "browser": b, "seconds": time.perf_counter() - t0}


def format_report(res: dict[str, Any]) -> str:
    cost, b = res.get("cost", {}), res.get("browser", {})
    lines = ["| N agents | one γ move, app side (median / p90) | drawing one result |",
             "|---|---|---|"]
    if "error" in cost:
        lines.append(f"| — | failed: {cost['error']} | |")
    for N, row in cost.items():
        if isinstance(row, dict):
            lines.append(f"| {N} | {row['move_ms']:.2f} / {row['move_p90_ms']:.2f} ms | "
                         f"{row['draw_ms']:.1f} ms |")
    lines.append("")
    if "error" in b:
        lines.append(f"Browser measurement failed: {b['error']}")
        return "\n".join(lines)
    page, trivial = b["page"]["paint_ms"], b["trivial"]["paint_ms"]
    diff = page["median"] - trivial["median"]
    drag, tdrag = b["drag"], b["trivial_drag"]
    move400 = cost.get("400", {}).get("move_ms")
    lines += [
        "| headless Chromium, same run | median | p90 |", "|---|---|---|",
        f"| trivial Panel slider → line repainted | {trivial['median']:.0f} ms | "
        f"{trivial['p90']:.0f} ms |",
        f"| dashboard γ key press → plots repainted with that γ | {page['median']:.0f} ms | "
        f"{page['p90']:.0f} ms |",
        f"| difference (what this project controls) | {diff:.0f} ms | |", "",
        f"During a {drag['seconds']:.1f} s mouse drag of γ the plots showed "
        f"{drag['distinct_per_s']:.1f} distinct γ per second ({drag['matching_per_s']:.1f}/s "
        f"equal to the thumb's value when painted; the thumb passed "
        f"{drag['thumb_distinct']} values); the trivial app {tdrag['distinct_per_s']:.1f}/s. "
        f"After release: {drag['release_ms']:.0f} ms to the final value.", "",
        "Targets: app-side move ≤ 5 ms at N = 400 "
        f"({'met' if move400 is not None and move400 <= 5 else 'missed'}); slider → plot "
        f"≤ 200 ms or ≤ 80 ms above the trivial round trip "
        f"({'met' if page['median'] <= 200 or diff <= 80 else 'missed'}); ≥ 4 repaints/s "
        f"while dragging ({'met' if drag['distinct_per_s'] >= 4 else 'missed'}).",
    ]
    if "profile" in b:
        lines += ["", *_profile_report(b["profile"], b["trivial_profile"])]
    return "\n".join(lines)


def _profile_report(prof: dict[str, Any], trivial: dict[str, Any]) -> list[str]:
    """The browser's long tasks per update and the JS profile's top entries."""
    def ms(summary: dict[str, Any], key: str = "median") -> str:
        return f"{summary[key]:.0f} ms" if summary.get("n") else "none"

    lines = [
        "Long tasks (main-thread tasks over 50 ms, PerformanceObserver), 5 key steps and one "
        "3 s drag with Chromium's JS profiler running:", "",
        "| | dashboard | trivial app |", "|---|---|---|",
        f"| long tasks per key step, summed (median / max) | {ms(prof['long_ms'])} / "
        f"{ms(prof['long_ms'], 'max')} | {ms(trivial['long_ms'])} / "
        f"{ms(trivial['long_ms'], 'max')} |",
        f"| longest task of a key step (median) | {ms(prof['longest_ms'])} | "
        f"{ms(trivial['longest_ms'])} |",
        f"| long tasks during the drag: count, median | {prof['drag_long_ms'].get('n', 0)}, "
        f"{ms(prof['drag_long_ms'])} | {trivial['drag_long_ms'].get('n', 0)}, "
        f"{ms(trivial['drag_long_ms'])} |",
        f"| long-task time per plotted update during the drag | "
        f"{prof['drag_long_ms_per_update']:.0f} ms | "
        f"{trivial['drag_long_ms_per_update']:.0f} ms |", "",
        "The dashboard's profile, top entries by self time (a built-in is named with the "
        "script functions that called it):", "", "| self time | share | function | where |",
        "|---|---|---|---|"]
    for row in prof["profile"]:
        where = row["where"].replace("|", "/")
        lines.append(f"| {row['self_ms']:.0f} ms | {100 * row['share']:.1f} % | "
                     f"`{row['function']}` | {where} |")
    return lines


if __name__ == "__main__":
    result = app_benchmark("--quick" in sys.argv, print)
    print(format_report(result))
    print(json.dumps({k: v for k, v in result.items() if k != "browser"}, indent=1,
                     default=float))
