"""Compile (or load from numba's cache) every kernel variant that real runs use.

numba compiles one machine-code variant per *type signature* of a call, and an array's type
includes its layout: the kernel's per-path traces are a C-contiguous buffer for runs of one
block of paths or of more than :data:`~engine._simulate.EXACT_QUANTILE_MAX_PATHS` paths, but a
non-contiguous view (layout 'A') of the exact quantile store for every run in between (the
page's default 100 paths, a 200-path run). The incremental :func:`~engine.simulate_iter` (the
page) calls a kernel that :func:`~engine.simulate` does not (the per-batch top values), and
runs above 1,000 paths use the histogram kernels, and those past the quantile pilot the
window's kernels. A warm-up of 2-path runs through
``simulate`` compiled only the first of these, so a server's first real run compiled the
others, for minutes, while serving.

:func:`warm` runs tiny scenarios through every such code path (both entry points, each
layout, the histogram path, the dt check, every protocol, scheme and noise model, n = 2 with
m = 1 and a general n), so that after it no run compiles. It is shared by
``python -m engine warm`` and the server's start (``app/app_hooks.py``).
"""

from __future__ import annotations

import importlib
import pkgutil
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import kernels, presets
from ._checks import check_step
from ._simulate import (
    LANE_CHOICES,
    QUANTILE_PILOT_PATHS,
    brownian_increments,
    simulate,
    simulate_iter,
)
from .protocols import PROTOCOLS
from .scenario import NOISE_MODELS, Scenario
from .schemes import SCHEMES

__all__ = ["WarmReport", "dispatchers", "kernel_counts", "warm", "warm_scenarios"]

#: Steps of every warm-up run: enough to record, nothing to wait for.
_STEPS = 4
_DT = 1e-3


@dataclass(frozen=True)
class WarmReport:
    """What :func:`warm` did: kernel variants compiled and loaded from the cache, seconds."""

    compiled: int
    loaded: int
    variants: int
    seconds: float

    def describe(self) -> str:
        return (f"{self.variants} kernel variants ready in {self.seconds:.1f} s "
                f"({self.compiled} compiled, {self.loaded} loaded from the numba cache)")


def dispatchers() -> dict[str, object]:
    """The engine's numba dispatchers by name (the kernels a run calls from Python and the
    functions they call; the inlined helpers never get a signature of their own)."""
    modules = [importlib.import_module(f"{kernels.__name__}.{info.name}")
               for info in pkgutil.iter_modules(kernels.__path__)]
    return {f"{module.__name__}.{name}": obj for module in modules
            for name, obj in vars(module).items()
            if hasattr(obj, "signatures") and hasattr(obj, "stats")
            and obj.__module__ == module.__name__}


def kernel_counts() -> dict[str, int]:
    """Totals over the engine's dispatchers: ``signatures`` (variants in this process),
    ``compiled`` (cache misses: compiled here) and ``loaded`` (cache hits)."""
    signatures = compiled = loaded = 0
    for d in dispatchers().values():
        signatures += len(d.signatures)
        compiled += sum(d.stats.cache_misses.values())
        loaded += sum(d.stats.cache_hits.values())
    return {"signatures": signatures, "compiled": compiled, "loaded": loaded}


def _tiny(scenario: Scenario, n_paths: int, **changes) -> Scenario:
    return scenario.replace(T=_STEPS * _DT, dt=_DT, n_paths=n_paths, record_every=None,
                            **changes)


def warm_scenarios() -> list[tuple[str, Scenario, str]]:
    """``(label, scenario, how)`` of every warm-up run; ``how`` is ``"iter"`` (the page's
    :func:`simulate_iter`), ``"run"`` (:func:`simulate`: CLI, stories, sweeps) or ``"check"``
    (the dt check)."""
    directed = presets.paper_directed()
    undirected = presets.paper_undirected()
    one_block = 2
    blocks = 2 * max(LANE_CHOICES) + 1  # several blocks, exact quantiles: layout 'A'
    # beyond the pilot blocks: the quantile window's kernels (1,001 paths are all pilot)
    many = 2 * QUANTILE_PILOT_PATHS + 1
    runs: list[tuple[str, Scenario, str]] = []
    for how in ("iter", "run"):
        for paths in (one_block, blocks, many):
            runs.append((f"{how} {paths} paths", _tiny(directed, paths), how))
    # every protocol, scheme and noise model, on n = 2, m = 1 (the paper) and a general n
    general = Scenario(A=-np.eye(3), B=np.eye(3)[:, :2], C=0.1 * np.eye(3),
                       adjacency=presets.undirected_six())
    for base, label in ((directed, "n=2"), (undirected, "n=2 undirected"), (general, "n=3")):
        for protocol in PROTOCOLS:
            for scheme in SCHEMES:
                for noise in NOISE_MODELS:
                    s = _tiny(base, one_block, protocol=protocol, scheme=scheme, noise=noise)
                    runs.append((f"{label} {protocol} {scheme} {noise}", s, "iter"))
    # user gains (overrides given as arrays)
    gains = directed.replace(K=np.array([[-1.0, -1.0]]), Gamma=np.eye(2), P=np.eye(2))
    runs.append(("gain overrides", _tiny(gains, blocks), "iter"))
    runs.append(("dt check", _tiny(directed, 64), "check"))
    return runs


def warm(progress: Callable[[int, int, str], None] | None = None) -> WarmReport:
    """Run every :func:`warm_scenarios` case once; ``progress(done, total, label)`` after
    each. The first call of a process compiles or loads the variants, later calls are quick."""
    start = time.perf_counter()
    before = kernel_counts()
    runs = warm_scenarios()
    for k, (label, scenario, how) in enumerate(runs):
        if how == "iter":
            for _ in simulate_iter(scenario):
                pass
        elif how == "run":
            simulate(scenario)
        else:
            check_step(scenario, n_paths=scenario.n_paths)
        if progress is not None:
            progress(k + 1, len(runs), label)
    brownian_increments(_tiny(presets.paper_directed(), 2), [0, 1])
    after = kernel_counts()
    return WarmReport(compiled=after["compiled"] - before["compiled"],
                      loaded=after["loaded"] - before["loaded"],
                      variants=after["signatures"],
                      seconds=time.perf_counter() - start)
