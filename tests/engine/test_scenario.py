"""`Scenario`: validation names the offending field, JSON round trips, immutability."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import engine
from engine import ScenarioError
from engine.schemes import IMPLICIT_MAX_SYSTEM

W6 = engine.paper.directed_six()

BAD_VALUES = [
    # grid and Monte Carlo sizes
    ({"dt": 0.0}, "dt"), ({"dt": -1e-3}, "dt"), ({"dt": 20.0}, "dt"),  # dt > T
    ({"T": 0.0}, "T"), ({"T": float("inf")}, "T"), ({"T": float("nan")}, "T"),
    ({"n_paths": 0}, "n_paths"), ({"n_paths": -3}, "n_paths"), ({"n_paths": 2.5}, "n_paths"),
    ({"seed": -1}, "seed"), ({"record_every": 0}, "record_every"),
    ({"n_sample_paths": -1}, "n_sample_paths"), ({"n_sample_paths": 51}, "n_sample_paths"),
    # protocol parameters
    ({"mu": 0.99}, "mu"), ({"mu": float("nan")}, "mu"), ({"k1": 0.0}, "k1"), ({"k1": -1.0}, "k1"),
    ({"k2": 0.0}, "k2"), ({"gamma": -0.1}, "gamma"), ({"gamma": float("inf")}, "gamma"),
    ({"c0": 0.0}, "c0"), ({"c0": -1.0}, "c0"), ({"c0": [1.0, 1.0, 1.0]}, "c0"),
    ({"c0": [1.0, 1.0, 1.0, 1.0, 1.0, 0.0]}, "c0"), ({"c0": [1.0, 1, 1, 1, 1, np.nan]}, "c0"),
    ({"noise_scale": -1.0}, "noise_scale"), ({"x0_range": (1.0, -1.0)}, "x0_range"),
    ({"x0_range": (0.0, np.inf)}, "x0_range"),
    # matrices: shapes and finiteness
    ({"A": [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]}, "A"), ({"A": np.eye(3)}, "B"),
    ({"A": [[np.nan, 0.0], [0.0, 1.0]]}, "A"), ({"A": [[np.inf, 0.0], [0.0, 1.0]]}, "A"),
    ({"B": np.ones((3, 1))}, "B"), ({"B": [[np.inf], [1.0]]}, "B"),
    ({"C": np.eye(3)}, "C"), ({"C": [[0.0, np.nan], [0.0, 1.0]]}, "C"),
    ({"x0": np.zeros((5, 2))}, "x0"), ({"x0": np.zeros(11)}, "x0"),
    ({"x0": np.full((6, 2), np.nan)}, "x0"),
    ({"K": np.ones((2, 2))}, "K"), ({"K": [[np.nan, 1.0]]}, "K"),
    ({"P": np.ones((3, 3))}, "P"), ({"P": [[1.0, 0.5], [0.0, 1.0]]}, "P"),   # not symmetric
    ({"P": [[1.0, 0.0], [0.0, -1.0]]}, "P"),                                 # not PD
    ({"Gamma": [[1.0, 0.0], [0.0, -0.5]]}, "Gamma"),                         # not PSD
    ({"Gamma": [[1.0, 0.2], [0.0, 1.0]]}, "Gamma"), ({"Gamma": np.eye(3)}, "Gamma"),
    # graph
    ({"adjacency": W6 + np.diag([0, 0, 1.0, 0, 0, 0])}, "adjacency"),          # self loop
    ({"adjacency": np.where(W6 > 0, np.nan, 0.0)}, "adjacency"),
    ({"adjacency": np.ones((6, 5))}, "adjacency"),
    ({"adjacency": sp.csr_array(-W6)}, "adjacency"),
    ({"adjacency": sp.csr_array(W6 + np.eye(6))}, "adjacency"),
    # names
    ({"protocol": "adaptive"}, "protocol"), ({"scheme": "rk4"}, "scheme"),
    ({"noise": "pink"}, "noise"), ({"protocol": None}, "protocol"),
]


@pytest.mark.parametrize(("changes", "field"), BAD_VALUES,
                         ids=[f"{f}-{i}" for i, (_, f) in enumerate(BAD_VALUES)])
def test_bad_value_names_its_field(changes, field):
    with pytest.raises(ScenarioError) as info:
        engine.Scenario(**changes)
    assert info.value.field == field
    assert f"`{field}`" in str(info.value)
    assert isinstance(info.value, ValueError)       # EngineError derives from ValueError


def test_negative_weight_names_adjacency():
    W = W6.copy()
    W[4, 1] = -0.5
    with pytest.raises(ScenarioError, match="negative") as info:
        engine.Scenario(adjacency=W)
    assert info.value.field == "adjacency"


def test_replace_validates_and_refuses_unknown_fields():
    s = engine.Scenario(n_paths=5, T=1.0)
    with pytest.raises(ScenarioError) as info:
        s.replace(dt=-1.0)
    assert info.value.field == "dt"
    with pytest.raises(ScenarioError) as info:
        s.replace(colour="red")
    assert info.value.field == "colour"
    assert s.replace(n_paths=7).n_paths == 7 and s.n_paths == 5


def test_implicit_with_too_large_system_names_scheme():
    """'implicit' solves an N·m system per step: N·m > IMPLICIT_MAX_SYSTEM is refused."""
    n_agents = IMPLICIT_MAX_SYSTEM + 1
    W = engine.graphs.ring_graph(n_agents)
    with pytest.raises(ScenarioError) as info:
        engine.Scenario(adjacency=W, scheme="implicit")
    assert info.value.field == "scheme"
    engine.Scenario(adjacency=W, scheme="tamed")                  # other schemes are fine
    engine.Scenario(adjacency=engine.graphs.ring_graph(IMPLICIT_MAX_SYSTEM), scheme="implicit")
    # m = 2 inputs halve the allowed N
    B2 = np.array([[1.0, 0.0], [0.0, 1.0]])
    with pytest.raises(ScenarioError) as info:
        engine.Scenario(adjacency=engine.graphs.ring_graph(IMPLICIT_MAX_SYSTEM // 2 + 1), B=B2,
                        scheme="implicit")
    assert info.value.field == "scheme"


# Regression (bug found by this suite, fixed in fcfa218): B and x0 used to be converted with
# np.array(..., dtype=float) outside `_matrix`'s try block, so a ragged or non-numeric B or x0
# raised a bare ValueError without a field.
@pytest.mark.parametrize(("changes", "field"), [
    ({"B": [[1.0], [2.0, 3.0]]}, "B"), ({"B": "abc"}, "B"),
    ({"x0": [[1.0, 2.0], [3.0]]}, "x0"), ({"x0": "abc"}, "x0"),
])
def test_malformed_B_and_x0_name_their_field(changes, field):
    with pytest.raises(ScenarioError) as info:
        engine.Scenario(**changes)
    assert info.value.field == field


def test_malformed_matrices_other_than_B_x0_name_their_field():
    for name, value in [("A", [[1.0], [2.0, 3.0]]), ("A", "abc"), ("C", "x"),
                        ("adjacency", [[0, 1], [1]]), ("c0", [1, 2, "a", 4, 5, 6]),
                        ("K", "k"), ("x0_range", (1.0,))]:
        with pytest.raises(ScenarioError) as info:
            engine.Scenario(**{name: value})
        assert info.value.field == name


# ---- JSON round trip -----------------------------------------------------------------------


def _rich_scenario(adjacency) -> engine.Scenario:
    rng = np.random.default_rng(4)
    N = adjacency.shape[0]
    return engine.Scenario(
        A=[[-0.3, 1.0], [-1.0, -0.2]], B=[[0.0], [1.0]], C=[[0.2, 0.1], [0.0, 0.3]],
        adjacency=adjacency, protocol="unified", gamma=0.3, mu=1.5, k1=0.8, k2=1.2,
        c0=rng.uniform(0.5, 2.0, N), x0=rng.uniform(-1, 1, (N, 2)),
        T=0.2, dt=1e-3, n_paths=12, seed=99, scheme="tamed", record_every=10,
        noise="independent", noise_scale=0.7, n_sample_paths=3,
    )


def _assert_same_results(a, b):
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray):
            assert np.array_equal(va, vb, equal_nan=True), f.name


@pytest.mark.parametrize("kind", ["dense", "sparse"])
def test_json_round_trip_gives_equal_scenario_and_identical_output(kind):
    W = engine.graphs.ring_graph(7) * 1.3
    W[0, 3] = 0.4                                    # directed chord
    adjacency = sp.csr_array(W) if kind == "sparse" else W
    s = _rich_scenario(adjacency)
    text = s.to_json()
    json.loads(text)                                 # plain JSON
    back = engine.Scenario.from_json(text)
    assert back == s and back.to_dict() == s.to_dict()
    assert sp.issparse(back.adjacency) == (kind == "sparse")
    W_back = back.adjacency.toarray() if kind == "sparse" else back.adjacency
    assert np.array_equal(W_back, W)
    for name in ("A", "B", "C", "c0", "x0"):
        assert np.array_equal(getattr(back, name), getattr(s, name)), name
    assert back.x0_range == s.x0_range and isinstance(back.x0_range, tuple)
    _assert_same_results(engine.simulate(s), engine.simulate(back))
    # indent changes only the layout
    assert engine.Scenario.from_json(s.to_json(indent=2)) == s
    # equality is by value and sensitive to a change
    assert back != s.replace(seed=100)


def test_default_scenario_round_trip():
    s = engine.Scenario()
    assert engine.Scenario.from_json(s.to_json()) == s
    assert engine.Scenario.from_dict(s.to_dict()) == s
    assert s.scheme == engine.DEFAULT_SCHEME


@pytest.mark.parametrize(("text", "field"), [
    ('{"colour": "red"}', "colour"),
    ('{"dt": 0.1, "n_pahts": 3}', "n_pahts"),
    ('{"dt": ', "scenario"),
    ("not json at all", "scenario"),
    ("[1, 2, 3]", "scenario"),
    ('{"dt": "0.01"}', "dt"),
    ('{"n_paths": "many"}', "n_paths"),
    ('{"mu": null}', "mu"),
    ('{"T": true}', "T"),
    ('{"A": "eye"}', "A"),
    ('{"c0": "one"}', "c0"),
    ('{"protocol": 3}', "protocol"),
    ('{"x0_range": "wide"}', "x0_range"),
    ('{"adjacency": {"format": "csr", "shape": [2, 2]}}', "adjacency"),
    ('{"adjacency": {"format": "coo", "shape": [2, 2], "row": [0], "col": [1]}}', "adjacency"),
    ('{"record_every": 1.5}', "record_every"),
])
def test_from_json_names_the_bad_field(text, field):
    with pytest.raises(ScenarioError) as info:
        engine.Scenario.from_json(text)
    assert info.value.field == field


# ---- immutability --------------------------------------------------------------------------


def test_scenario_is_immutable():
    s = engine.Scenario(x0=np.zeros((6, 2)), K=[[0.0, -1.0]], Gamma=np.eye(2), P=np.eye(2),
                        c0=np.linspace(1, 2, 6))
    for name in ("A", "B", "C", "adjacency", "c0", "x0", "K", "Gamma", "P"):
        arr = getattr(s, name)
        assert isinstance(arr, np.ndarray) and not arr.flags.writeable, name
        with pytest.raises(ValueError):
            arr.flat[0] = 42.0
    for name, value in [("mu", 2.0), ("A", np.eye(2)), ("protocol", "none"), ("n_paths", 3)]:
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(s, name, value)
    # the caller's arrays are copied: changing them afterwards changes nothing
    A = np.array([[-1.0, 0.5], [0.0, -2.0]])
    x0 = np.ones((6, 2))
    t = engine.Scenario(A=A, x0=x0)
    A[0, 0] = 99.0
    x0[:] = 7.0
    assert t.A[0, 0] == -1.0 and np.all(t.x0 == 1.0)


# Regression (bug found by this suite, fixed in fcfa218): `_adjacency` used to share the caller's
# CSR data and call sum_duplicates()/eliminate_zeros() on it in place, so building a Scenario
# rewrote the caller's matrix, later edits to it changed the Scenario, and the data stayed
# writeable.
def test_sparse_adjacency_is_copied_and_read_only():
    W = sp.csr_array(engine.paper.undirected_six())
    W.data[0] = 0.0                                # an explicit zero entry
    nnz = W.nnz
    s = engine.Scenario(adjacency=W, protocol="undirected")
    assert W.nnz == nnz, "constructing a Scenario modified the caller's matrix"
    before = s.adjacency.toarray().copy()
    W.data[1] = 7.0
    assert np.array_equal(s.adjacency.toarray(), before), "Scenario follows the caller's edits"
    for part in (s.adjacency.data, s.adjacency.indices, s.adjacency.indptr):
        assert not part.flags.writeable
    with pytest.raises(ValueError):
        s.adjacency.data[0] = 5.0
    # the Scenario holds the matrix as it was given: the first stored entry, W[0, 1], is 0
    expected = engine.paper.undirected_six()
    expected[0, 1] = 0.0
    assert np.array_equal(before, expected)


# ---- derived quantities --------------------------------------------------------------------


def test_derived_sizes_and_initial_state():
    s = engine.Scenario(T=1.0, dt=0.003, seed=5, x0_range=(-3.0, -1.0))
    assert (s.n_agents, s.n_states, s.n_inputs) == (6, 2, 1)
    assert s.n_steps == round(1.0 / 0.003)
    assert np.array_equal(s.noise_matrix, s.C)
    assert np.array_equal(s.replace(noise_scale=0.5).noise_matrix, 0.5 * s.C)
    x0 = s.initial_state()
    assert x0.shape == (6, 2) and np.all((x0 >= -3.0) & (x0 < -1.0))
    assert np.array_equal(x0, s.replace(n_paths=3, T=2.0).initial_state())   # keyed by seed only
    assert not np.array_equal(x0, s.replace(seed=6).initial_state())
    flat = engine.Scenario(x0=np.arange(12.0))
    assert np.array_equal(flat.initial_state(), np.arange(12.0).reshape(6, 2))
    one_d_B = engine.Scenario(B=[0.0, 1.0])
    assert one_d_B.B.shape == (2, 1)


# ---- hypothesis: random valid scenarios survive the JSON round trip ------------------------

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
positive = st.floats(1e-3, 1e3, allow_nan=False, allow_infinity=False)


@st.composite
def scenarios(draw):
    n = draw(st.integers(1, 3))
    m = draw(st.integers(1, 2))
    N = draw(st.integers(2, 6))
    mat = lambda r, c: np.array(draw(st.lists(finite, min_size=r * c, max_size=r * c))  # noqa: E731
                                ).reshape(r, c)
    weights = np.array(draw(st.lists(st.sampled_from([0.0, 0.0, 0.5, 1.0, 2.5]),
                                     min_size=N * N, max_size=N * N))).reshape(N, N)
    np.fill_diagonal(weights, 0.0)
    adjacency = sp.csr_array(weights) if draw(st.booleans()) else weights
    T = draw(st.floats(1e-2, 100.0))
    dt = draw(st.floats(1e-3, min(1.0, T)))
    n_steps = max(1, int(round(T / dt)))
    kwargs = dict(
        A=mat(n, n), B=mat(n, m), C=mat(n, n), adjacency=adjacency,
        protocol=draw(st.sampled_from(list(engine.PROTOCOLS))),
        scheme=draw(st.sampled_from(list(engine.SCHEMES))),
        noise=draw(st.sampled_from(list(engine.NOISE_MODELS))),
        gamma=draw(st.floats(0.0, 50.0)), mu=draw(st.floats(1.0, 20.0)),
        k1=draw(positive), k2=draw(positive),
        c0=draw(st.one_of(positive, st.lists(positive, min_size=N, max_size=N))),
        x0=mat(N, n) if draw(st.booleans()) else None,
        x0_range=tuple(sorted(draw(st.lists(finite, min_size=2, max_size=2, unique=True)))),
        T=T, dt=dt, n_paths=draw(st.integers(1, 10_000)), seed=draw(st.integers(0, 2**63 - 1)),
        record_every=draw(st.one_of(st.none(), st.integers(1, n_steps))),
        noise_scale=draw(st.floats(0.0, 1e6)), n_sample_paths=draw(st.integers(0, 50)),
    )
    return engine.Scenario(**kwargs)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios())
def test_hypothesis_json_round_trip(s):
    back = engine.Scenario.from_json(s.to_json())
    assert back == s
    assert back.to_json() == s.to_json()
    for name in ("A", "B", "C", "c0"):
        assert np.array_equal(getattr(back, name), getattr(s, name)), name
    assert (back.x0 is None) == (s.x0 is None)
    if s.x0 is not None:
        assert np.array_equal(back.x0, s.x0)
    Wa = s.adjacency.toarray() if sp.issparse(s.adjacency) else s.adjacency
    Wb = back.adjacency.toarray() if sp.issparse(back.adjacency) else back.adjacency
    assert np.array_equal(Wa, Wb)
    assert np.array_equal(back.initial_state(), s.initial_state())
    for name in ("protocol", "scheme", "noise", "gamma", "mu", "k1", "k2", "T", "dt", "n_paths",
                 "seed", "record_every", "noise_scale", "n_sample_paths", "x0_range"):
        assert getattr(back, name) == getattr(s, name), name


def test_replace_hands_the_checked_adjacency_on_and_a_changed_one_is_checked_again():
    sc = engine.Scenario()
    moved = sc.replace(gamma=0.5)
    assert moved.adjacency is sc.adjacency  # not copied and re-validated per slider move
    W = np.array(sc.adjacency)
    W[1, 2] = -1.0
    with pytest.raises(engine.ScenarioError, match="negative"):
        sc.replace(adjacency=W)
    tampered = sc.adjacency
    tampered.setflags(write=True)  # made writable again: no longer trusted
    tampered[0, 1] = -2.0
    with pytest.raises(engine.ScenarioError, match="negative"):
        sc.replace(gamma=0.1)
