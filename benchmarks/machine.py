"""What the numbers were measured on: CPU, cores, load, library versions, compiler, commit."""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent


def _run(cmd: list[str]) -> str:
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=10,
                              cwd=REPO).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def lscpu() -> dict[str, str]:
    out: dict[str, str] = {}
    for line in _run(["lscpu"]).splitlines():
        key, sep, value = line.partition(":")
        if sep:
            out[key.strip()] = value.strip()
    return out


def _version(module: str) -> str:
    try:
        mod = __import__(module)
    except Exception:
        return "not installed"
    return str(getattr(mod, "__version__", "?"))


def load_average() -> str:
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "?"


def _engine_changes() -> str:
    """Whether engine/ differs from HEAD (the numbers then belong to a working copy)."""
    out = _run(["git", "status", "--porcelain", "--", "engine"])
    files = [line.split(maxsplit=1)[-1] for line in out.splitlines() if line.strip()]
    return "none" if not files else f"{len(files)} file(s): {', '.join(files[:6])}"


def machine_info() -> dict[str, Any]:
    cpu = lscpu()
    try:
        cores = int(cpu.get("Core(s) per socket", "0")) * int(cpu.get("Socket(s)", "1"))
    except ValueError:
        cores = 0
    try:
        import psutil

        mem_gb = round(psutil.virtual_memory().total / 2**30, 1)
    except Exception:
        mem_gb = None
    import numba

    from . import c_loop

    cc = c_loop.compiler()
    return {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "cpu_model": cpu.get("Model name", platform.processor() or "?"),
        "cores": cores or os.cpu_count(),
        "logical_cpus": os.cpu_count(),
        "threads_per_core": cpu.get("Thread(s) per core", "?"),
        "hypervisor": cpu.get("Hypervisor vendor", ""),
        "memory_gb": mem_gb,
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "numpy": _version("numpy"),
        "numba": _version("numba"),
        "scipy": _version("scipy"),
        "sdeint": _version("sdeint"),
        "bokeh": _version("bokeh"),
        "panel": _version("panel"),
        "jax": _version("jax"),
        "numba_threads_max": numba.config.NUMBA_NUM_THREADS,
        "numba_threading_layer": str(numba.config.THREADING_LAYER),
        "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default"),
        "compiler": (_run([cc, "--version"]).splitlines() or ["?"])[0] if cc else "none",
        "c_flags": " ".join(c_loop.CFLAGS),
        "git_commit": _run(["git", "rev-parse", "--short", "HEAD"]) or "?",
        "engine_uncommitted": _engine_changes(),
        "load_average_start": load_average(),
    }
