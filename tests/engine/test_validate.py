"""The one validator (engine/_validate.py) against hostile matrices, and its callers.

Every bad matrix must raise a ScenarioError whose ``field`` is the name the caller gave and
whose message says what is wrong; the scenario, the SARE solver, the graph analysis and the
app's editor (``engine.validate_weights``) must agree on the type and the field.
"""

from __future__ import annotations

import re

import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp

import engine
from engine import _validate
from engine.errors import GraphError, SareError, SareInputError, ScenarioError

# (hostile value, what the message must say): each is refused by every matrix validator
HOSTILE = [
    pytest.param([[0.0, np.nan], [1.0, 0.0]], r"finite, found nan at \(0, 1\)", id="nan"),
    pytest.param([[0.0, 1.0], [-np.inf, 0.0]], r"finite, found -inf at \(1, 0\)", id="inf"),
    pytest.param([[0.0, 10**400], [1.0, 0.0]], "too large for a float", id="huge-int"),
    pytest.param([[0.0, 1.0], [1.0]], "numeric array", id="ragged"),
    pytest.param([["a", "b"], ["c", "d"]], "numeric array", id="text"),
    pytest.param([[0.0, None], [1.0, 0.0]], r"finite, found nan at \(0, 1\)", id="none"),
    pytest.param([[0.0, 1j], [1.0, 0.0]], "real, found complex", id="complex"),
    pytest.param(np.zeros(3), r"2-dimensional, found shape \(3,\)", id="1-d"),
    pytest.param(np.zeros((2, 2, 2)), r"2-dimensional, found shape \(2, 2, 2\)", id="3-d"),
    pytest.param(np.zeros((0, 0)), "must not be empty", id="empty"),
    pytest.param("abc", "numeric array", id="string"),
    pytest.param({"a": 1}, "numeric array", id="dict"),
]


@pytest.mark.parametrize(("value", "says"), HOSTILE)
def test_array_refuses_hostile_input_naming_the_field(value, says):
    with pytest.raises(ScenarioError, match=re.escape("`M`: ") + ".*" + says) as info:
        _validate.array("M", value)
    assert info.value.field == "M"


@pytest.mark.parametrize(("value", "says"), HOSTILE)
def test_callers_error_type_is_kept(value, says):
    with pytest.raises(SareInputError, match=says) as info:
        _validate.square_matrix("A", value, error=SareInputError)
    assert isinstance(info.value, SareError) and info.value.field == "A"


def test_array_returns_a_new_float_array():
    given = np.array([[1, 2], [3, 4]], dtype=np.int64)
    got = _validate.array("M", given)
    assert got.dtype == np.float64 and np.array_equal(got, given)
    got[0, 0] = 9.0
    assert given[0, 0] == 1
    big = 1e308  # finite: refused only when it overflows
    assert _validate.array("M", [[big]])[0, 0] == big


def test_square_matrix_shapes():
    with pytest.raises(ScenarioError, match=re.escape("`A`: must be square, found shape (2, 3)")):
        _validate.square_matrix("A", np.zeros((2, 3)))
    with pytest.raises(ScenarioError, match=re.escape("`P`: must have shape (3, 3), found (2, 2)")):
        _validate.square_matrix("P", np.eye(2), 3)
    with pytest.raises(ScenarioError, match=re.escape("`C`: must have the shape of `A` (3, 3), "
                                                      "found (3, 2)")):
        _validate.square_matrix("C", np.ones((3, 2)), 3, of="A")
    assert _validate.square_matrix("A", np.eye(3), 3).shape == (3, 3)


def test_system_names_each_matrix():
    with pytest.raises(ScenarioError, match=re.escape("`B`: must have as many rows as `A` (2), "
                                                      "found shape (3, 1)")):
        _validate.system(np.eye(2), np.ones((3, 1)), np.eye(2))
    with pytest.raises(ScenarioError) as info:
        _validate.system(np.eye(2), np.ones((2, 1)), np.eye(3))
    assert info.value.field == "C"


@pytest.mark.parametrize(("value", "says"), HOSTILE[:7] + [
    pytest.param([[0.0, -2.0], [1.0, 0.0]], re.escape("W[0, 1] = -2 is negative: weights must be "
                                                      "≥ 0"), id="negative"),
    pytest.param([[0.0, 1.0], [1.0, 3.0]], re.escape("W[1, 1] = 3: self loops are not allowed"),
                 id="self-loop"),
    pytest.param(np.zeros((2, 3)), re.escape("square N×N matrix, found shape (2, 3)"),
                 id="not-square"),
    pytest.param(np.zeros(4), re.escape("square N×N matrix, found shape (4,)"), id="1-d"),
    pytest.param(np.zeros((0, 0)), "is empty", id="empty"),
])
def test_weights_refuse_hostile_input_naming_the_field(value, says):
    if "finite" in says:  # a weight matrix names the entry as W[i, j]
        says = "is not finite"
    with pytest.raises(ScenarioError, match=says) as info:
        _validate.weights("adjacency", value)
    assert info.value.field == "adjacency"


def test_weights_name_the_first_bad_entry_and_count_the_rest():
    W = np.zeros((4, 4))
    W[2, 1] = W[3, 0] = W[1, 3] = -1.0
    with pytest.raises(ScenarioError, match=re.escape("W[1, 3] = -1 is negative: weights must be "
                                                      "≥ 0 (2 more negative entries)")):
        _validate.weights("W", W)
    W = np.zeros((3, 3))
    W[2, 0], W[0, 1] = -1.0, np.nan  # non-finite is named before negative
    with pytest.raises(ScenarioError, match=re.escape("W[0, 1] = nan is not finite")):
        _validate.weights("W", W)


def test_sparse_weights_are_checked_without_a_dense_copy():
    S = sp.csr_array(([1.0, -3.0, 1.0], ([0, 1, 2], [1, 2, 0])), shape=(3, 3))
    with pytest.raises(ScenarioError, match=re.escape("W[1, 2] = -3 is negative")):
        _validate.weights("adjacency", S)
    dup = sp.coo_array(([1.0, -1.0, 2.0], ([0, 0, 1], [1, 1, 0])), shape=(2, 2))
    got = _validate.weights("adjacency", dup)  # duplicates sum to zero and are dropped
    assert sp.issparse(got) and got.nnz == 1 and got[1, 0] == 2.0
    with pytest.raises(ScenarioError, match="complex"):
        _validate.weights("adjacency", sp.csr_array(np.array([[0, 1j], [0, 0]])))
    with pytest.raises(ScenarioError, match=re.escape("found shape (2, 3)")):
        _validate.weights("adjacency", sp.csr_array((2, 3)))


def test_validate_weights_is_the_public_name():
    W = [[0, 1], [2, 0]]
    got = engine.validate_weights(W)
    assert got.dtype == np.float64 and np.array_equal(got, W)
    with pytest.raises(ScenarioError, match="self loops") as info:
        engine.validate_weights(np.eye(2), "weights")
    assert info.value.field == "weights"


# The same bad matrix, handed to each caller in turn.
BAD_MATRICES = [
    pytest.param(np.array([[0.0, np.nan], [1.0, 0.0]]), "finite", id="nan"),
    pytest.param(np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 1.0]]), "square", id="not-square"),
    pytest.param(np.array([[0.0, 1j], [1.0, 0.0]]), "complex", id="complex"),
    pytest.param([[0.0, "x"], [1.0, 0.0]], "numeric", id="text"),
]


def _raised(call) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        call()
    return info.value


@pytest.mark.parametrize(("M", "says"), BAD_MATRICES)
def test_scenario_solver_graphs_and_editor_agree(M, says):
    scenario_A = _raised(lambda: engine.Scenario(A=M, B=np.ones((2, 1)), C=np.eye(2)))
    solver_A = _raised(lambda: engine.solve_sare(M, np.ones((2, 1)), np.eye(2)))
    scenario_W = _raised(lambda: engine.Scenario(adjacency=M))
    graph_W = _raised(lambda: engine.analyze_graph(M))
    editor_W = _raised(lambda: engine.validate_weights(M, "weights"))
    assert [e.field for e in (scenario_A, solver_A, scenario_W, graph_W, editor_W)] == \
        ["A", "A", "adjacency", "W", "weights"]
    for err in (scenario_A, solver_A, scenario_W, graph_W, editor_W):
        assert says in err.reason and str(err).startswith(f"`{err.field}`: ")
    # the callers' narrower types stay, for code that catches them
    assert isinstance(solver_A, SareError) and isinstance(graph_W, GraphError)
    assert solver_A.reason == scenario_A.reason  # one validator, one message
    assert scenario_W.reason == graph_W.reason == editor_W.reason


def test_networkx_input_names_the_arrow():
    G = nx.DiGraph()
    G.add_edge("a", "b", weight=-1.0)
    err = _raised(lambda: engine.analyze_graph(G))
    assert err.field == "W" and "arrow 'a' -> 'b'" in err.reason

