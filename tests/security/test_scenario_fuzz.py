"""Mutated scenario JSON: every case ends in a ``ScenarioError`` or a valid scenario, quickly and
in bounded memory.

Valid scenario files (dense and sparse graphs, given x0, c0, K, P, Γ, record_every) are
mutated one to three times at a random place of their JSON tree: a value replaced by one from
a hostile pool (huge or fractional sizes, non-finite numbers, wrong types, ragged and deep
lists), a key dropped or added, a list lengthened, cut, wrapped or made ragged. The cases are
drawn from a seeded ``random.Random``, so a failure names a case that can be replayed.
"""

from __future__ import annotations

import copy
import json
import random
import signal
import tracemalloc

import numpy as np
import pytest
import scipy.sparse as sp

import engine
from engine import Scenario, ScenarioError

SECONDS_PER_CASE = 2
BYTES_PER_CASE = 200 * 2**20


def _valid_files() -> list[dict]:
    ring = engine.presets.GRAPHS["ring"](8)
    files = [
        Scenario(),
        Scenario(adjacency=sp.csr_array(ring), T=0.5, n_paths=20),
        Scenario(x0=np.linspace(-1, 1, 12).reshape(6, 2), c0=[1.0, 2.0, 0.5, 1.0, 1.0, 3.0],
                 record_every=10, scheme="tamed", noise="independent"),
        Scenario(protocol="undirected", adjacency=ring, K=[[-1.0, -2.0]],
                 Gamma=[[1.0, 0.5], [0.5, 2.0]], P=[[2.0, 0.1], [0.1, 1.0]], x0_range=(-1, 3)),
    ]
    return [json.loads(s.to_json()) for s in files]


VALID = _valid_files()

HOSTILE = [
    0, 1, -1, 2, 7, 10**6, 10**9, 10**18, 10**30, 2**63, 10**400, -(10**9), 0.5, -0.5, 1e-320,
    1e9, 1e308, 1e400, float("nan"), float("inf"), -float("inf"), True, False, None, "", "coo",
    "x" * 200, [], {}, [[]], [0], [1, 2, 3], [[1, 2], [3]], [[1, [2]], [3, 4]], [[[[[1]]]]],
    [1e9, 1e9], [10**9, 10**9], [10**6, 10**6], [0, 0], [-3, -3], [3, 4], [2.5, 2.5],
    {"format": "coo"}, {"format": "coo", "shape": [10**9, 10**9], "row": [0], "col": [1],
                        "data": [1.0]},
    {"format": "coo", "shape": [3, 3], "row": [0, 1], "col": [1], "data": [1.0]},
    {"format": "coo", "shape": [3, 3], "row": [0.5], "col": [1], "data": [1.0]},
    {"format": "coo", "shape": [3, 3], "row": [[0]], "col": [[1]], "data": [[1.0]]},
    {"a": 1}, [None], ["1"], [float("nan")], [[0.0, 1.0], [1.0, 0.0]],
]


def _places(node, path=()):
    """Every (path, value) of the JSON tree, the root excluded."""
    items = (node.items() if isinstance(node, dict)
             else enumerate(node) if isinstance(node, list) else ())
    for key, child in items:
        yield path + (key,), child
        yield from _places(child, path + (key,))


def _set(root, path, value):
    node = root
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


def _mutate(doc: dict, rng: random.Random) -> None:
    places = list(_places(doc))
    path, value = rng.choice(places)
    kind = rng.randrange(10)
    if kind <= 3:
        _set(doc, path, copy.deepcopy(rng.choice(HOSTILE)))
    elif kind == 4:
        parent = doc
        for key in path[:-1]:
            parent = parent[key]
        del parent[path[-1]]
    elif kind == 5:
        doc[rng.choice(["extra", "N", "n_agents", "adjacency ", ""])] = rng.choice(HOSTILE[:12])
    elif kind == 6 and isinstance(value, list) and value:
        value.extend(copy.deepcopy(value[-1:]) * rng.choice([1, 2, 50]))   # longer (ragged?)
    elif kind == 7 and isinstance(value, list) and value:
        del value[rng.randrange(len(value)):]                                # cut
    elif kind == 8:
        _set(doc, path, [copy.deepcopy(value)] * rng.choice([1, 2, 3]))      # wrapped
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        _set(doc, path, rng.choice([value * 1e6, -value, value + 0.5, value * 10**12, 0]))
    else:
        _set(doc, path, copy.deepcopy(rng.choice(places)[1]))                # another subtree


def case(seed: int) -> str:
    rng = random.Random(seed)
    doc = copy.deepcopy(rng.choice(VALID))
    for _ in range(rng.choice([1, 1, 2, 3])):
        _mutate(doc, rng)
    return json.dumps(doc)


class _TooSlow(Exception):
    pass


def _alarm(signum, frame):
    raise _TooSlow


def run_cases(seeds) -> dict[str, int]:
    """Every case through ``Scenario.from_json``; returns counts, raises on the first failure."""
    counts = {"refused": 0, "valid": 0}
    fields: set[str] = set()
    previous = signal.signal(signal.SIGALRM, _alarm)
    tracemalloc.start()
    try:
        for seed in seeds:
            text = case(seed)
            tracemalloc.reset_peak()
            signal.alarm(SECONDS_PER_CASE)  # a hang guard, not a speed figure
            try:
                scenario = Scenario.from_json(text)
                assert Scenario.from_json(scenario.to_json()) == scenario, f"case {seed}"
                counts["valid"] += 1
            except ScenarioError as exc:
                assert exc.field and str(exc).startswith(f"`{exc.field}`"), f"case {seed}"
                fields.add(exc.field)
                counts["refused"] += 1
            except _TooSlow:
                pytest.fail(f"case {seed} took more than {SECONDS_PER_CASE} s: {text[:300]}")
            except Exception as exc:
                pytest.fail(f"case {seed} crashed with {type(exc).__name__}: {exc!s:.200}\n"
                            f"{text[:300]}")
            finally:
                signal.alarm(0)
            peak = tracemalloc.get_traced_memory()[1]
            assert peak <= BYTES_PER_CASE, f"case {seed} took {peak / 2**20:.0f} MB: {text[:300]}"
    finally:
        tracemalloc.stop()
        signal.signal(signal.SIGALRM, previous)
    counts["fields"] = len(fields)
    return counts


def test_the_valid_files_are_valid():
    for doc in VALID:
        Scenario.from_dict(doc)


@pytest.mark.parametrize("text, field", [
    (json.dumps({"adjacency": {"format": "coo", "shape": [10**9, 10**9], "row": [0],
                               "col": [1], "data": [1.0]}}), "adjacency"),
    (json.dumps({"adjacency": [[0, 1], [1]]}), "adjacency"),
    (json.dumps({"adjacency": [[0, [1]], [1, 0]]}), "adjacency"),
    (json.dumps({"c0": [[1.0, 2.0], [3.0]]}), "c0"),
    (json.dumps({"x0_range": [10**400, 1]}), "x0_range"),
    (json.dumps({"adjacency": {"format": "coo", "shape": [3, 3], "row": [0.5], "col": [1],
                               "data": [1.0]}}), "adjacency"),
    (json.dumps({"record_every": 1, "T": 1000.0, "dt": 1e-5}), "record_every"),
    (json.dumps({"B": [[1.0] * 21, [1.0] * 21]}), "B"),
])
def test_the_known_crashes_are_refused_naming_the_field(text, field):
    tracemalloc.start()
    try:
        with pytest.raises(ScenarioError) as info:
            Scenario.from_json(text)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert info.value.field == field
    assert peak < 10 * 2**20  # refused before anything of the announced size was built


def test_fuzz_300_mutated_scenarios_are_refused_or_valid():
    counts = run_cases(range(300))
    # the mutations reach both outcomes and many fields (else the fuzz tests little)
    assert counts["refused"] > 100 and counts["valid"] > 20 and counts["fields"] >= 10, counts


@pytest.mark.slow
def test_fuzz_5000_mutated_scenarios_are_refused_or_valid():
    counts = run_cases(range(10_000, 15_000))
    assert counts["refused"] > 2000 and counts["valid"] > 300 and counts["fields"] >= 15, counts
