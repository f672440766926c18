"""Inputs a user, a program or the machine hands the engine: large sparse graphs, bad CLI
files, arguments and output paths, no writable numba cache.

A large sparse topology must be analysed without a dense N×N matrix; every bad CLI input must
end in one ``error: ...`` line and exit status 2 (never a traceback), before any simulation;
``import engine`` must work when numba has nowhere to write its cache.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tracemalloc
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp
from _graphs import digraph_with_tree

import engine
import engine.cli
import engine.reproduce
from engine.graphs import DENSE_LIMIT

N_LARGE = 5000
# a dense float N×N matrix at N_LARGE: 200 MB; the sparse path needs a few tens of MB at most
DENSE_BYTES = N_LARGE * N_LARGE * 8


# ------------------------------------------------------------------------------------------
# Large sparse topologies
# ------------------------------------------------------------------------------------------


def flow_graph(W: sp.csr_array) -> nx.DiGraph:
    """Reference flow graph: an arrow j -> i for every W[i, j] > 0, built by networkx."""
    G = nx.DiGraph()
    G.add_nodes_from(range(W.shape[0]))
    coo = sp.coo_array(W)
    G.add_edges_from((int(j), int(i)) for i, j, w in zip(coo.row, coo.col, coo.data,
                                                          strict=True) if w > 0)
    return G


def ring(n: int) -> sp.csr_array:
    return sp.csr_array(nx.to_scipy_sparse_array(nx.cycle_graph(n), dtype=float, format="csr"))


def two_rings(n: int) -> sp.csr_array:
    half = n // 2
    G = nx.union(nx.cycle_graph(half), nx.cycle_graph(range(half, n)))
    return sp.csr_array(nx.to_scipy_sparse_array(G, nodelist=range(n), dtype=float,
                                                 format="csr"))


def random_digraph(n: int, seed: int) -> sp.csr_array:
    """Uniform random arrows, mean in-degree 3: many source components, no spanning tree."""
    W = sp.random_array((n, n), density=3.0 / n, format="csr", rng=np.random.default_rng(seed))
    W.setdiag(0.0)
    W.eliminate_zeros()
    return sp.csr_array(W)


def assert_structure_matches_networkx(g: engine.GraphAnalysis, W: sp.csr_array) -> None:
    G = flow_graph(W)
    n = W.shape[0]
    assert g.n_agents == n
    assert g.connected == nx.is_weakly_connected(G)
    # spanning tree iff some node reaches every node; the leaders are exactly those nodes
    if g.has_spanning_tree:
        v = g.leader_set[0]
        assert nx.descendants(G, v) | {v} == set(range(n))
        assert set(g.leader_set) == nx.ancestors(G, v) | {v}
        assert set(g.follower_set) == set(range(n)) - set(g.leader_set)
    else:
        assert g.leader_set == () and g.follower_set == ()
    C = nx.condensation(G)
    sources = sorted((tuple(sorted(C.nodes[c]["members"])) for c in C if C.in_degree(c) == 0),
                     key=lambda c: c[0])
    assert g.condensation_roots == tuple(sources)
    assert g.has_spanning_tree == (len(sources) == 1)


@pytest.mark.parametrize("make, protocol, tree, connected", [
    pytest.param(ring, "undirected", True, True, id="ring"),
    pytest.param(two_rings, "undirected", False, False, id="two_rings"),
    pytest.param(lambda n: digraph_with_tree(n, 3), "unified", True, True, id="digraph_tree"),
    pytest.param(lambda n: random_digraph(n, 4), "unified", False, False, id="random_digraph"),
])
def test_large_sparse_graph_analysis_is_fast_sparse_and_matches_networkx(make, protocol, tree,
                                                                        connected):
    assert N_LARGE > DENSE_LIMIT  # the sparse path, not dense LAPACK
    W = make(N_LARGE)
    scenario = engine.Scenario(adjacency=W, protocol=protocol, scheme="tamed")
    report = engine.check_theorems(scenario)
    g = engine.analyze_graph(scenario.adjacency)
    # its cost is bounded by memory (the test below), not asserted in seconds
    assert isinstance(g.weights, sp.csr_array) and isinstance(g.laplacian, sp.csr_array)
    assert g.has_spanning_tree is tree
    assert g.connected is connected
    assert_structure_matches_networkx(g, W)
    directed_tree = "theorem_4_1" in report.applicable
    undirected_connected = "theorem_3_1" in report.applicable
    assert (directed_tree or undirected_connected) == tree
    assert report.graph_summary == g.summary()


@pytest.mark.parametrize("make", [
    pytest.param(lambda n: digraph_with_tree(n, 5), id="digraph_tree"),
    pytest.param(lambda n: engine.graphs.ring_with_chords(n, 4, seed=6, sparse=True),
                 id="ring_with_chords"),
])
def test_large_sparse_graph_never_allocates_a_dense_matrix(make):
    W = make(N_LARGE)
    scenario = engine.Scenario(adjacency=W, protocol="unified", scheme="tamed")
    tracemalloc.start()
    try:
        report = engine.check_theorems(scenario)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert report.applicable == ("theorem_4_1",)
    assert peak < DENSE_BYTES / 4, f"peak {peak / 1e6:.0f} MB"


# ------------------------------------------------------------------------------------------
# Command line: bad input files and arguments
# ------------------------------------------------------------------------------------------

BAD_FILES = {
    # name: (file bytes, what the one-line message must say besides the file name)
    "non_utf8": (b'\xff\xfe{"T": 1.0}', "not UTF-8"),
    "invalid_json": (b'{"T": 1.0,', "not valid JSON"),
    "deep_nesting": (b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
    "huge_integer": (b'{"n_paths": ' + b"9" * 5000 + b"}", "digits"),
    "integer_too_large_for_a_float": (b'{"T": ' + b"9" * 4000 + b"}", "too large"),
    "unknown_key": (b'{"bogus_field": 1}', "`bogus_field`: is not a field"),
    "out_of_range": (b'{"dt": -0.5}', "`dt`: must be > 0"),
    "not_an_object": (b"[1, 2, 3]", "must be a JSON object"),
    "wrong_shape": (b'{"A": [[1, 2, 3]]}', "`A`"),
}


def run_cli(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "engine", *args], capture_output=True,
                          text=True, timeout=300, cwd=cwd)


def assert_one_error_line(stderr: str, *needles: str) -> str:
    lines = stderr.splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("error: ") and "Traceback" not in stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


@pytest.fixture
def no_simulation(monkeypatch):
    """Fail the test if the CLI starts a simulation (bad input must be refused first)."""
    def refuse(*args, **kwargs):
        raise AssertionError("the CLI simulated before refusing its input")
    monkeypatch.setattr(engine._simulate, "simulate", refuse)
    monkeypatch.setattr(sys.modules["engine.reproduce"], "simulate", refuse)


# in a fresh interpreter: its own recursion limit, integer-digit limit and exit path
@pytest.mark.parametrize("case", ["non_utf8", "deep_nesting", "huge_integer", "out_of_range"])
def test_bad_scenario_file_is_one_error_line_in_a_real_process(tmp_path, case):
    content, needle = BAD_FILES[case]
    path = tmp_path / f"{case}.json"
    path.write_bytes(content)
    out = run_cli("check", str(path))
    assert out.returncode == 2 and out.stdout == ""
    assert_one_error_line(out.stderr, str(path), needle)


@pytest.mark.parametrize("command", ["run", "check"])
@pytest.mark.parametrize("case", sorted(BAD_FILES) + ["missing_file", "directory", "dev_zero"])
def test_bad_scenario_file_every_command(tmp_path, capsys, no_simulation, command, case):
    if case == "missing_file":
        path, needle = tmp_path / "missing.json", "No such file"
    elif case == "directory":
        path, needle = tmp_path, "Is a directory"
    elif case == "dev_zero":
        path, needle = Path("/dev/zero"), "larger than"  # endless: the read must be bounded
    else:
        content, needle = BAD_FILES[case]
        path = tmp_path / "scenario.json"
        path.write_bytes(content)
    extra = ["--out", str(tmp_path / "r.npz")] if command == "run" else []
    assert engine.cli.main([command, str(path), *extra]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert_one_error_line(captured.err, str(path), needle)
    assert not (tmp_path / "r.npz").exists()


@pytest.mark.parametrize("argv, needles", [
    ([], ["required: command"]),
    (["simulate"], ["invalid choice: 'simulate'"]),
    (["run"], ["python -m engine run", "required: scenario, --out"]),
    (["check", "a.json", "b.json"], ["unrecognized arguments: b.json"]),
    (["warm", "--fast"], ["unrecognized arguments: --fast"]),
    (["reproduce"], ["required: --out"]),
    (["reproduce", "--out", "d", "--paths", "many"], ["--paths", "invalid int value"]),
    (["reproduce", "--out", "d", "--paths", "9" * 5000], ["--paths", "…"]),
    (["reproduce", "--out", "d", "--paths", "0"], ["--paths", "`n_paths`"]),
    (["reproduce", "--out", "d", "--T", "nan"], ["--T", "finite"]),
    (["reproduce", "--out", "d", "--seed", "-1"], ["--seed", "`seed`"]),
])
def test_bad_arguments_are_one_error_line(tmp_path, monkeypatch, capsys, no_simulation, argv,
                                          needles):
    monkeypatch.chdir(tmp_path)
    assert engine.cli.main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    line = assert_one_error_line(captured.err, *needles)
    assert len(line) <= 610  # a 5,000-digit argument is not echoed whole
    assert not (tmp_path / "d").exists()  # refused before the output directory is made


def test_bad_arguments_in_a_real_process_exit_2_without_usage_block():
    out = run_cli("run")
    assert out.returncode == 2 and out.stdout == ""
    assert_one_error_line(out.stderr, "--out")


# ------------------------------------------------------------------------------------------
# Command line: output paths are checked before simulating
# ------------------------------------------------------------------------------------------


def unwritable_paths(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """Paths root cannot write either (chmod does not stop root), with the expected reason."""
    regular = tmp_path / "regular_file"
    regular.write_text("x")
    directory = tmp_path / "a_directory"
    directory.mkdir()
    return {
        "parent_is_a_file": (regular / "out.npz", "is not a directory"),
        "is_a_directory": (directory, "is a directory"),
        "parent_missing": (tmp_path / "missing" / "out.npz", "does not exist"),
        "under_proc": (Path("/proc/engine-test-output.npz"), "cannot be written"),
    }


@pytest.mark.parametrize("option", ["--out", "--csv"])
@pytest.mark.parametrize("case", ["parent_is_a_file", "is_a_directory", "parent_missing",
                                  "under_proc"])
def test_run_refuses_an_unwritable_output_before_simulating(tmp_path, capsys, no_simulation,
                                                             option, case):
    scenario = tmp_path / "s.json"
    scenario.write_text(engine.Scenario(n_paths=4, T=0.05).to_json())
    bad, reason = unwritable_paths(tmp_path)[case]
    good = {"--out": tmp_path / "ok.npz", "--csv": tmp_path / "ok.csv"}
    paths = {**good, option: bad}
    argv = ["run", str(scenario), "--out", str(paths["--out"]), "--csv", str(paths["--csv"])]
    assert engine.cli.main(argv) == 2  # no_simulation: failing here would mean it simulated
    captured = capsys.readouterr()
    assert_one_error_line(captured.err, f"{option} {bad}", reason)
    assert not good["--out"].exists() and not good["--csv"].exists()


def test_run_refuses_out_and_csv_naming_the_same_file(tmp_path, capsys, no_simulation):
    scenario = tmp_path / "s.json"
    scenario.write_text(engine.Scenario(n_paths=4, T=0.05).to_json())
    same = str(tmp_path / "r.out")
    assert engine.cli.main(["run", str(scenario), "--out", same, "--csv", same]) == 2
    assert_one_error_line(capsys.readouterr().err, "same file")


def test_unwritable_output_in_a_real_process_fails_fast(tmp_path):
    # the scenario would take minutes: the refusal must come before it starts
    scenario = tmp_path / "s.json"
    scenario.write_text(engine.Scenario(n_paths=100_000, T=100.0).to_json())
    # a run that started would outlast run_cli's timeout: the refusal comes first or this fails
    out = run_cli("run", str(scenario), "--out", str(tmp_path))
    assert out.returncode == 2
    assert_one_error_line(out.stderr, f"--out {tmp_path}", "is a directory")


@pytest.mark.parametrize("case", ["parent_is_a_file", "under_proc"])
def test_reproduce_refuses_an_unwritable_directory_before_simulating(tmp_path, capsys,
                                                                     no_simulation, case):
    bad, _ = unwritable_paths(tmp_path)[case]
    assert engine.cli.main(["reproduce", "--out", str(bad), "--paths", "2"]) == 2
    assert_one_error_line(capsys.readouterr().err, f"--out {bad}")


# ------------------------------------------------------------------------------------------
# numba with nowhere to write its cache
# ------------------------------------------------------------------------------------------


@pytest.mark.slow  # compiles every kernel it runs from scratch: 15 s idle, a minute loaded
def test_import_engine_works_when_no_cache_location_is_writable():
    # every locator fails (as root, permissions would not stop writes: refuse in numba itself)
    code = (
        "import json\n"
        "import numba.core.caching as caching\n"
        "def refuse(self):\n"
        "    raise OSError(30, 'Read-only file system', self.get_cache_path())\n"
        "caching._CacheLocator.ensure_cache_path = refuse\n"
        "import engine\n"
        "r = engine.simulate(engine.Scenario(n_paths=4, T=0.1))\n"
        "print(json.dumps({'status': engine._numba_cache.cache_status(),\n"
        "                  'complete': r.complete, 'ms': r.ms_disagreement.tolist()}))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=600, env=env)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report["status"] == "disabled" and report["complete"]
    # compiled without a cache, the kernels give the same numbers as the cached ones here
    expected = engine.simulate(engine.Scenario(n_paths=4, T=0.1)).ms_disagreement
    np.testing.assert_array_equal(report["ms"], expected)
    assert out.stderr.count("NumbaCacheWarning") == 1, out.stderr
    assert "NUMBA_CACHE_DIR" in out.stderr and "without a cache" in out.stderr


def test_unwritable_cache_locations_fall_back_to_a_temporary_cache(tmp_path):
    # the real thing, no monkeypatch: NUMBA_CACHE_DIR and the user cache directory below a
    # regular file, and a copy of the engine whose __pycache__ is a regular file
    blocker = tmp_path / "regular_file"
    blocker.write_text("not a directory")
    site = tmp_path / "site"
    shutil.copytree(Path(engine.__file__).parent, site / "engine",
                    ignore=shutil.ignore_patterns("__pycache__"))
    (site / "engine" / "__pycache__").write_text("not a directory")
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}
    env.update(NUMBA_CACHE_DIR=str(blocker / "numba"), XDG_CACHE_HOME=str(blocker / "xdg"),
               HOME=str(blocker / "home"), PYTHONPATH=str(site), TMPDIR=str(scratch),
               PYTHONDONTWRITEBYTECODE="1")
    code = (
        "import json, os, pathlib, numba\n"
        "import engine\n"
        "from engine import _numba_cache\n"
        "probe = numba.njit(cache=True)(_numba_cache._probe)\n"
        "assert probe() == 0\n"  # compiled and saved where numba now caches
        "cache = os.environ['NUMBA_CACHE_DIR']\n"
        "print(json.dumps({'engine': engine.__file__, 'status': _numba_cache.cache_status(),\n"
        "                  'cache': cache,\n"
        "                  'files': [p.suffix for p in pathlib.Path(cache).rglob('*.nb?')]}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=600, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report["engine"].startswith(str(site))
    assert report["status"] == "temporary"
    assert Path(report["cache"]).parent == scratch
    assert {".nbi", ".nbc"} <= set(report["files"])
    assert not Path(report["cache"]).exists()  # removed when the process exited
    assert out.stderr.count("NumbaCacheWarning") == 1, out.stderr
    assert str(blocker / "numba") in out.stderr and "temporary cache" in out.stderr


def test_a_writable_cache_needs_no_fallback_and_no_warning():
    code = ("import warnings\nwarnings.simplefilter('error')\nimport engine\n"
            "print(engine._numba_cache.cache_status())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "default" and "NumbaCacheWarning" not in out.stderr
