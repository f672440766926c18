"""Build and drive the SIMD C reference (``benchmarks/simd_loop.c``).

16 paths in lockstep, structure of arrays, lane loops innermost, glibc's vector log/cos/sin
(libmvec) under ``-ffast-math``. Compiled at bench time into ``benchmarks/build/`` (git-ignored)
and rebuilt whenever the source is newer than the binary; :func:`vectorisation` says which
loops gcc vectorised and which libmvec functions the binary calls.

Same modes, arguments and input file as the plain C loop (:mod:`benchmarks.c_loop`).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

from . import c_loop
from .c_loop import CBuildError
from .model import Model

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "simd_loop.c"
BUILD_DIR = HERE / "build"
BINARY = BUILD_DIR / "simd_loop"
VEC_REPORT = BUILD_DIR / "simd_loop.vec.txt"
LANES = 16
CFLAGS = ["-O3", "-march=native", "-ffast-math", "-std=c11",
          "--param", "max-completely-peel-times=8"]


def build(force: bool = False) -> Path:
    """Compile the SIMD loop if needed (gcc: libmvec is glibc's) and return the binary's path."""
    if (not force and BINARY.exists() and VEC_REPORT.exists()
            and BINARY.stat().st_mtime >= SOURCE.stat().st_mtime):
        return BINARY
    cc = os.environ.get("SIMD_CC") or ("gcc" if shutil.which("gcc") else None)
    if cc is None:
        raise CBuildError("gcc not found (the SIMD C loop needs gcc and glibc's libmvec)")
    BUILD_DIR.mkdir(parents=True, exist_ok=True)
    tmp = BINARY.with_suffix(f".tmp{os.getpid()}")
    cmd = [cc, *CFLAGS, "-fopt-info-vec-optimized", "-o", str(tmp), str(SOURCE), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise CBuildError(f"{' '.join(cmd)} failed:\n{proc.stderr}")
    VEC_REPORT.write_text(proc.stderr)
    os.replace(tmp, BINARY)
    return BINARY


def compile_command() -> str:
    return " ".join(["gcc", *CFLAGS, "-o", "benchmarks/build/simd_loop",
                     "benchmarks/simd_loop.c", "-lm"])


def vectorisation() -> dict[str, object]:
    """What gcc vectorised (``-fopt-info-vec-optimized``) and the libmvec symbols linked."""
    binary = build()
    report = VEC_REPORT.read_text() if VEC_REPORT.exists() else ""
    loops = sorted({int(m.group(1)) for m in
                    re.finditer(r"simd_loop\.c:(\d+):\d+: optimized: loop vectorized", report)})
    widths = sorted(set(re.findall(r"using (\d+) byte vectors", report)), key=int)
    symbols: list[str] = []
    if shutil.which("nm"):
        out = subprocess.run(["nm", "-D", str(binary)], capture_output=True, text=True).stdout
        symbols = sorted({m.group(0).split("@")[0] for m in re.finditer(r"_ZGV\w+", out)})
    return {"vectorised_loops": len(loops), "lines": loops, "vector_bytes": widths,
            "libmvec": symbols}


def run(n_paths: int, n_steps: int, dt: float, seed: int = 1, protocol: str = "unified",
        gamma: float | None = None) -> dict[str, float]:
    """Run mode: the built-in paper model with the loop's own normals (the same xoshiro256++
    streams per path as the plain C loop). Returns the binary's key=value lines."""
    return c_loop.run_binary(build(), n_paths, n_steps, dt, seed, protocol, gamma)


def run_file(model: Model, dW: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """File mode on the given increments ``dW`` (n_paths, n_steps); returns the final ``x``
    (n_paths, N, n) and ``c`` (n_paths, N)."""
    return c_loop.run_binary_file(build(), model, dW, dt)
