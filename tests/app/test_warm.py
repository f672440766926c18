"""After the warm-up, nothing that serving or the command line runs compiles a kernel.

numba compiles one variant per type signature (array layouts included), so a warm-up that
misses one leaves a compile of minutes for the first real run. Run with a fresh, empty
``NUMBA_CACHE_DIR`` in subprocesses: the first warms, then runs the first run of every preset
(as the page does: its coarse ensemble, then all paths, incrementally), every story step,
the same through ``simulate`` (command line, sweeps), a 200-path and a 1,001-path run and the
dt check, counting the engine's dispatchers' signatures and compiles before and after. The
second is a new process on the same cache: the warm-up loads every variant (cache hits) and
compiles none, and no file of the cache is written again.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.slow

FIRST = r"""
import json
import engine
from engine import _warm
from app.state.presets import load_presets
from app.state.runs import LIVE_WORK
from app.state.stories import load_stories

report = _warm.warm()
before = _warm.kernel_counts()

def first_run(s):
    per_path = s.n_agents * s.n_steps
    k = max(1, int(LIVE_WORK // per_path))
    runs = [s.replace(n_paths=k, n_sample_paths=min(s.n_sample_paths, k))] if k < s.n_paths else []
    for r in runs + [s]:
        try:
            for _ in engine.simulate_iter(r):
                pass
            engine.simulate(r)
        except engine.EngineError:  # the SARE preset: refused before any kernel
            pass

scenarios = []
for preset in load_presets().values():
    scenarios.append(preset.build())
    if preset.variant is not None:
        scenarios.append(preset.build_variant())
for story in load_stories().values():
    scenarios += [story.scenario_at(i) for i in range(len(story))]
for s in scenarios:
    first_run(s)
paper = engine.presets.paper_undirected()
first_run(paper.replace(n_paths=200))
first_run(paper.replace(n_paths=2001, T=0.5))  # past the quantile pilot
engine.check_step(paper, n_paths=64)
after = _warm.kernel_counts()
print(json.dumps({"report": report.__dict__, "before": before, "after": after,
                  "scenarios": len(scenarios)}))
"""

SECOND = r"""
import json
import engine
from engine import _warm
report = _warm.warm()
for _ in engine.simulate_iter(engine.presets.paper_undirected(n_paths=200)):
    pass
print(json.dumps({"report": report.__dict__, "after": _warm.kernel_counts()}))
"""


def _run(script: str, cache: Path) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONPATH": str(REPO),
           "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-c", script], cwd=REPO, env=env, text=True,
                          capture_output=True, timeout=1800)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def _files(cache: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(cache)): (p.stat().st_mtime_ns, p.stat().st_size)
            for p in cache.rglob("*") if p.is_file()}


def test_warm_covers_every_run_that_serving_and_the_cli_make(tmp_path):
    cache = tmp_path / "numba-cache"
    first = _run(FIRST, cache)
    assert first["scenarios"] >= 9
    assert first["report"]["compiled"] > 0  # a fresh cache: the warm-up compiled
    # nothing compiled after the warm-up, and no new variant was needed
    assert first["after"]["signatures"] == first["before"]["signatures"], first
    assert first["after"]["compiled"] == first["before"]["compiled"], first
    written = _files(cache)
    assert any(name.endswith(".nbi") for name in written)  # numba's index files
    second = _run(SECOND, cache)
    assert second["report"]["compiled"] == 0, second
    assert second["report"]["loaded"] > 0, second
    assert second["after"]["compiled"] == 0, second
    assert _files(cache) == written  # found again, not written again
