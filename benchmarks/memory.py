"""(5) Memory: peak RSS of ``engine.simulate`` runs, one subprocess per case.

The parent polls the child's RSS with psutil; the child itself reports the kernel's exact
high-water mark (``VmHWM`` in /proc/self/status) of the run alone: after imports and a warm-up
it resets the mark (``echo 5 > /proc/self/clear_refs``, Linux >= 4.0) and reads it afterwards.

Child usage (internal): ``python -m benchmarks.memory --child PATHS STEPS SCHEME``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from .machine import REPO

POLL_S = 0.01
SCHEME = "euler"


def _status_kb(field: str) -> int | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def child(n_paths: int, n_steps: int, scheme: str) -> dict[str, Any]:
    import psutil

    import engine

    proc = psutil.Process()
    engine.simulate(engine.Scenario(n_paths=8, T=0.01, scheme=scheme))  # compile / load cache
    baseline = proc.memory_info().rss
    reset = False
    try:
        Path("/proc/self/clear_refs").write_text("5")
        reset = True
    except OSError:
        pass
    sc = engine.Scenario(n_paths=n_paths, T=n_steps * 1e-3, dt=1e-3, scheme=scheme)
    t0 = time.perf_counter()
    result = engine.simulate(sc)
    wall = time.perf_counter() - t0
    hwm = _status_kb("VmHWM")
    return {"paths": n_paths, "steps": sc.n_steps, "scheme": scheme,
            "baseline_rss_mb": baseline / 2**20,
            "peak_rss_mb": hwm / 1024 if hwm is not None else None,
            "peak_is_run_only": reset, "wall_s": wall,
            "n_records": int(len(result.t)), "n_diverged": int(result.n_diverged)}


def measure_case(n_paths: int, n_steps: int, scheme: str = SCHEME,
                 timeout: float = 3600.0) -> dict[str, Any]:
    import psutil

    cmd = [sys.executable, "-m", "benchmarks.memory", "--child", str(n_paths), str(n_steps),
           scheme]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    ps = psutil.Process(proc.pid)
    polled = 0
    while proc.poll() is None:
        try:
            polled = max(polled, ps.memory_info().rss)
        except psutil.Error:
            break
        if time.perf_counter() - t0 > timeout:
            proc.kill()
            break
        time.sleep(POLL_S)
    out, err = proc.communicate()
    if proc.returncode != 0:
        return {"paths": n_paths, "steps": n_steps, "scheme": scheme,
                "error": (err.strip().splitlines() or ["killed"])[-1]}
    data = json.loads(out.strip().splitlines()[-1])
    data["polled_peak_rss_mb"] = polled / 2**20
    data["process_wall_s"] = time.perf_counter() - t0
    return data


def memory(paths: tuple[int, ...], steps: int, quick: bool, log) -> dict[str, Any]:
    log(f"(5) memory: {', '.join(map(str, paths))} paths x {steps} steps, one process each")
    rows = []
    for P in paths:
        r = measure_case(P, steps)
        rows.append(r)
        if "error" in r:
            log(f"  {P} paths: {r['error']}")
        else:
            log(f"  {P:7d} paths x {r['steps']} steps: peak {r['peak_rss_mb']:.0f} MB "
                f"(baseline {r['baseline_rss_mb']:.0f} MB, polled {r['polled_peak_rss_mb']:.0f}"
                f" MB), run {r['wall_s']:.1f} s")
    notes = [f"engine.Scenario() defaults except n_paths, T = steps x 1e-3 and scheme "
             f"{SCHEME!r} (the scheme changes only small per-block work arrays; Euler is the "
             "fastest to run).",
             "peak = VmHWM of the child during engine.simulate only (reset after imports and "
             "a warm-up); baseline = RSS after imports and warm-up; polled = max RSS seen by "
             f"the parent with psutil every {1e3 * POLL_S:.0f} ms over the whole child."]
    if quick:
        notes.append(f"Scaled down: {steps} steps instead of 10,000. The peak depends on the "
                     "step count: the number of records (about 500 from 500 steps up, one per "
                     "step below) and the engine's batch size, which it picks from measured "
                     "speed (shorter paths, bigger batches). Only 10,000-step runs measure "
                     "the case asked for.")
    return {"rows": rows, "notes": notes, "steps": steps}


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--child":
        print(json.dumps(child(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])))
    else:
        sys.exit("usage: python -m benchmarks.memory --child PATHS STEPS SCHEME")
