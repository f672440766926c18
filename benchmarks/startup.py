"""(3) Start-up: ``panel serve app`` until the first page is served (HTTP 200 on /app).

The server is started as a subprocess on 127.0.0.1 and polled with urllib; the websocket and
rendering part of a page load is the browser's and is measured elsewhere. "Cold" runs point
``NUMBA_CACHE_DIR`` at a fresh empty directory (every kernel is compiled); "warm" runs reuse the
directory a cold run filled.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

from .machine import REPO

POLL_S = 0.05
TIMEOUT_S = 240.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def panel_command(port: int) -> list[str]:
    exe = Path(sys.executable).with_name("panel")
    base = [str(exe)] if exe.exists() else [sys.executable, "-m", "panel"]
    cmd = [*base, "serve", "app", "--port", str(port), "--address", "127.0.0.1",
           "--allow-websocket-origin", f"127.0.0.1:{port}"]
    if (REPO / "assets").is_dir():
        cmd += ["--static-dirs", "assets=./assets"]
    return cmd


def _get(url: str, timeout: float) -> int:
    try:
        with urllib.request.urlopen(url, timeout=timeout) as resp:  # noqa: S310 - localhost
            resp.read()
            return int(resp.status)
    except urllib.error.HTTPError as exc:
        return int(exc.code)


def _stop(proc: subprocess.Popen) -> None:
    """Stop the server we started (its own process group), politely first."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=10)
    except (subprocess.TimeoutExpired, ProcessLookupError, PermissionError):
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        proc.wait(timeout=10)


def serve_once(cache_dir: Path | None, timeout: float = TIMEOUT_S) -> dict[str, Any]:
    """One server start: seconds to the port accepting, to HTTP 200 on /app, and a 2nd page.

    ``cache_dir`` None keeps numba's default cache (beside the engine's sources).
    """
    port = free_port()
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = str(cache_dir)
    url = f"http://127.0.0.1:{port}/app"
    log = tempfile.TemporaryFile()
    t0 = time.perf_counter()
    proc = subprocess.Popen(panel_command(port), cwd=REPO, env=env, stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)
    out: dict[str, Any] = {"port": port}
    try:
        status = None
        while time.perf_counter() - t0 < timeout:
            if proc.poll() is not None:
                break
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=1):
                    out.setdefault("listening_s", time.perf_counter() - t0)
                status = _get(url, timeout=max(1.0, timeout - (time.perf_counter() - t0)))
                if status == 200:
                    out["http_200_s"] = time.perf_counter() - t0
                    break
                out["last_status"] = status
            except (ConnectionError, OSError):
                pass
            time.sleep(POLL_S)
        if "http_200_s" in out:
            t1 = time.perf_counter()
            if _get(url, timeout=60) == 200:
                out["second_page_s"] = time.perf_counter() - t1
        else:
            out["error"] = ("server exited" if proc.poll() is not None
                            else f"no HTTP 200 within {timeout:.0f} s") + (
                f" (last status {status})" if status else "")
    finally:
        _stop(proc)
        log.seek(0)
        tail = log.read().decode(errors="replace").strip().splitlines()[-8:]
        log.close()
        if "error" in out:
            out["server_log_tail"] = tail
    return out


def startup(repeats: int, cold: bool, log) -> dict[str, Any]:
    if not (REPO / "app").is_dir():
        return {"skipped": "no app/ directory", "rows": []}
    main_py = REPO / "app" / "main.py"
    shown = " ".join(panel_command(0)).replace(" --port 0", " --port PORT").replace(
        "127.0.0.1:0", "127.0.0.1:PORT").replace(str(REPO) + "/", "")
    notes = [f"`{shown}` from the "
             "repository root, polled with urllib on 127.0.0.1 every "
             f"{1e3 * POLL_S:.0f} ms; times from Popen to the event.",
             "cold: NUMBA_CACHE_DIR = a fresh empty temporary directory (all kernels compile);"
             " warm: the directory a previous run filled.",
             "second page: a second GET /app on the running server (a new session)."]
    if not main_py.exists():
        notes.append("app/main.py does not exist (yet): the server may not serve /app.")
    rows: list[dict[str, Any]] = []

    def record(kind: str, r: dict[str, Any]) -> None:
        rows.append({"cache": kind, **r})
        if "error" in r:
            log(f"  {kind}: {r['error']}")
        else:
            log(f"  {kind}: listening {r.get('listening_s', float('nan')):.2f} s, "
                f"HTTP 200 {r['http_200_s']:.2f} s, second page "
                f"{r.get('second_page_s', float('nan')):.2f} s")

    warm_dir = Path(tempfile.mkdtemp(prefix="bench_numba_warm_"))
    try:
        log("(3) start-up: panel serve app")
        if cold:
            # fills warm_dir; this first run is itself a cold start
            record("cold", serve_once(warm_dir))
            for _ in range(repeats - 1):
                cold_dir = Path(tempfile.mkdtemp(prefix="bench_numba_cold_"))
                try:
                    record("cold", serve_once(cold_dir))
                finally:
                    shutil.rmtree(cold_dir, ignore_errors=True)
        for _ in range(repeats):
            record("warm", serve_once(warm_dir if cold else None))
    finally:
        shutil.rmtree(warm_dir, ignore_errors=True)
    if not cold:
        notes.append("cold start not run (--quick): only warm starts, with numba's default "
                     "cache beside the engine (filled by the sections run before).")
    summary = {}
    for kind in ("cold", "warm"):
        vals = [r["http_200_s"] for r in rows if r["cache"] == kind and "http_200_s" in r]
        if vals:
            summary[kind] = {"best_s": min(vals), "median_s": statistics.median(vals),
                             "runs": len(vals)}
    return {"rows": rows, "summary": summary, "notes": notes}
