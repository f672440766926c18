"""Matrix text parsing: what a researcher types becomes the right array, or a clear message."""

import numpy as np
import pytest

from app.render.textmatrix import MatrixTextError, format_matrix, parse_matrix, resize_matrix


@pytest.mark.parametrize("text, expected", [
    ("-0.5 0.1; 0 -20", [[-0.5, 0.1], [0.0, -20.0]]),
    ("0\n1", [[0.0], [1.0]]),
    ("[[1, 2], [3, 4]]", [[1.0, 2.0], [3.0, 4.0]]),
    ("1,2;3,4;", [[1.0, 2.0], [3.0, 4.0]]),
    ("  7  ", [[7.0]]),
    ("1e-3 -2E2", [[1e-3, -200.0]]),
])
def test_parse(text, expected):
    np.testing.assert_array_equal(parse_matrix(text), np.array(expected))


@pytest.mark.parametrize("text, fragment", [
    ("", "enter a matrix"),
    ("1 2; 3", "row 2 has 1 entry but row 1 has 2"),
    ("1 x; 3 4", "'x' (row 1, entry 2) is not a number"),
    ("1 inf", "must be finite"),
    ("nan", "must be finite"),
])
def test_parse_errors_name_the_matrix_and_the_place(text, fragment):
    with pytest.raises(MatrixTextError) as info:
        parse_matrix(text, "B")
    assert str(info.value).startswith("B:")
    assert fragment in str(info.value)


def test_format_round_trip():
    M = np.array([[-0.5, 0.1], [0.0, -20.0]])
    assert format_matrix(M) == "-0.5 0.1; 0 -20"
    np.testing.assert_array_equal(parse_matrix(format_matrix(M)), M)
    R = np.random.default_rng(0).normal(size=(3, 2))
    np.testing.assert_allclose(parse_matrix(format_matrix(R)), R, rtol=1e-5)


def test_resize_keeps_the_top_left_block():
    B = np.array([[0.0], [1.0]])
    np.testing.assert_array_equal(resize_matrix(B, 3, 1, fill=1.0), [[0.0], [1.0], [1.0]])
    np.testing.assert_array_equal(resize_matrix(B, 1, 1), [[0.0]])
    A = np.array([[2.0]])
    np.testing.assert_array_equal(resize_matrix(A, 2, 2, eye=True), [[2.0, 0.0], [0.0, 1.0]])
