"""Build and drive the hand-written C reference (``c_reference/euler_loop.c``).

The binary is compiled at bench time with ``cc -O3 -march=native`` into ``benchmarks/build/``
(git-ignored) and rebuilt whenever the source is newer than the binary.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from .model import Model

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "c_reference" / "euler_loop.c"
BUILD_DIR = HERE / "build"
BINARY = BUILD_DIR / "euler_loop"
CFLAGS = ["-O3", "-march=native", "-std=c99"]


class CBuildError(RuntimeError):
    """The C reference could not be compiled (no C compiler, or a compile error)."""


def compiler() -> str | None:
    """The C compiler to use: ``$CC``, else ``cc``, else ``gcc``."""
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and shutil.which(name):
            return name
    return None


def build(force: bool = False) -> Path:
    """Compile the C loop if needed and return the binary's path."""
    if (not force and BINARY.exists()
            and BINARY.stat().st_mtime >= SOURCE.stat().st_mtime):
        return BINARY
    cc = compiler()
    if cc is None:
        raise CBuildError("no C compiler found (tried $CC, cc, gcc)")
    BUILD_DIR.mkdir(parents=True, exist_ok=True)
    tmp = BINARY.with_suffix(f".tmp{os.getpid()}")
    cmd = [cc, *CFLAGS, "-o", str(tmp), str(SOURCE), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise CBuildError(f"{' '.join(cmd)} failed:\n{proc.stderr}")
    os.replace(tmp, BINARY)  # atomic: concurrent builders never see a half-written binary
    return BINARY


def compile_command() -> str:
    return " ".join([compiler() or "cc", *CFLAGS, "-o", "benchmarks/build/euler_loop",
                     "benchmarks/c_reference/euler_loop.c", "-lm"])


def _parse(stdout: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for line in stdout.splitlines():
        key, sep, value = line.partition("=")
        if sep:
            out[key.strip()] = float(value)
    return out


PROTOCOL_CODES = {"unified": 0, "undirected": 1}


def run(n_paths: int, n_steps: int, dt: float, seed: int = 1, protocol: str = "unified",
        gamma: float | None = None) -> dict[str, float]:
    """Run mode: the built-in paper model with the C loop's own normals.

    ``protocol="unified"`` uses the directed preset (``gamma`` default 0), ``"undirected"`` the
    ring-with-chord graph (``gamma`` default 1).

    Returns the key=value lines printed by the binary (``elapsed_s``, ``path_steps_per_s``,
    ``mean_final_xi2``, ``mean_final_log_xi2``, ``mean_final_c``, ``n_nonfinite``).
    """
    return run_binary(build(), n_paths, n_steps, dt, seed, protocol, gamma)


def run_binary(binary: Path, n_paths: int, n_steps: int, dt: float, seed: int = 1,
               protocol: str = "unified", gamma: float | None = None) -> dict[str, float]:
    """Run mode of a reference binary (``binary run P S dt seed protocol gamma``): its
    key=value lines (see :func:`run`)."""
    if protocol not in PROTOCOL_CODES:
        raise ValueError(f"`protocol` must be one of {sorted(PROTOCOL_CODES)}, found {protocol!r}")
    if gamma is None:
        gamma = 1.0 if protocol == "undirected" else 0.0
    proc = subprocess.run([str(binary), "run", str(n_paths), str(n_steps), repr(float(dt)),
                           str(seed), protocol, repr(float(gamma))],
                          capture_output=True, text=True, check=True)
    return _parse(proc.stdout)


def parallel_ceiling(n_paths: int, n_steps: int, dt: float, repeats: int = 3) -> dict[str, float]:
    """What two cores give two independent copies of the C loop: best-of-``repeats`` elapsed
    time alone and with a second copy started at the same moment. ``ceiling`` = 2·alone/pair is
    the speed-up a perfectly parallel two-thread program could reach on this machine."""
    binary = build()
    cmd = [str(binary), "run", str(n_paths), str(n_steps), repr(float(dt)), "1"]
    alone, pair = [], []
    for _ in range(repeats):
        alone.append(_parse(subprocess.run(cmd, capture_output=True, text=True,
                                           check=True).stdout)["elapsed_s"])
        procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True) for _ in range(2)]
        outs = [p.communicate()[0] for p in procs]
        pair.append(max(_parse(o)["elapsed_s"] for o in outs))
    best_alone, best_pair = min(alone), min(pair)
    return {"alone_s": best_alone, "pair_s": best_pair, "ceiling": 2.0 * best_alone / best_pair}


def rng_rate(n_draws: int = 10_000_000, seed: int = 1) -> float:
    """Normals per second of the C loop's xoshiro256++ / Box–Muller generator alone."""
    proc = subprocess.run([str(build()), "rng", str(n_draws), str(seed)],
                          capture_output=True, text=True, check=True)
    return _parse(proc.stdout)["normals_per_s"]


def write_input(path: Path, model: Model, dW: np.ndarray, dt: float) -> None:
    """Write the file-mode input (layout documented at the top of euler_loop.c)."""
    n_paths, n_steps = dW.shape
    N, n, m = model.n_agents, model.n_states, model.n_inputs
    with open(path, "wb") as f:
        np.array([N, n, m, n_paths, n_steps, PROTOCOL_CODES[model.protocol]],
                 dtype=np.int64).tofile(f)
        np.array([dt, model.gamma, model.mu, model.k1, model.k2], dtype=np.float64).tofile(f)
        for arr in (model.A, model.B, model.C, model.P, model.K, model.Gamma, model.W,
                    model.x0, model.c0, dW):
            np.ascontiguousarray(arr, dtype=np.float64).tofile(f)


def run_file(model: Model, dW: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """File mode: the C loop on the given increments ``dW`` (n_paths, n_steps).

    Returns the final ``x`` (n_paths, N, n) and ``c`` (n_paths, N).
    """
    return run_binary_file(build(), model, dW, dt)


def run_binary_file(binary: Path, model: Model, dW: np.ndarray,
                    dt: float) -> tuple[np.ndarray, np.ndarray]:
    """File mode of a reference binary (``binary file IN OUT``, the format of
    :func:`write_input`): the final ``x`` (n_paths, N, n) and ``c`` (n_paths, N)."""
    n_paths = dW.shape[0]
    N, n = model.n_agents, model.n_states
    with tempfile.TemporaryDirectory(prefix=f"{binary.name}_") as tmp:
        src, dst = Path(tmp) / "in.bin", Path(tmp) / "out.bin"
        write_input(src, model, np.asarray(dW, dtype=np.float64), dt)
        subprocess.run([str(binary), "file", str(src), str(dst)], capture_output=True,
                       text=True, check=True)
        raw = np.fromfile(dst, dtype=np.float64)
    nx = n_paths * N * n
    if raw.size != nx + n_paths * N:
        raise RuntimeError(f"{binary.name} wrote {raw.size} values, expected "
                           f"{nx + n_paths * N}")
    return raw[:nx].reshape(n_paths, N, n), raw[nx:].reshape(n_paths, N)
