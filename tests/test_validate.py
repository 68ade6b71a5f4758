"""lmpc_cli.validate directly: each check's accepted and refused inputs, and its messages,
which name the field (the ``name`` argument) and the problem."""

from __future__ import annotations

import numpy as np
import pytest

from lmpc_cli.errors import ConfigError
from lmpc_cli.validate import MAX_ARRAY_DEPTH, as_array, nonnegative, positive, weight_matrix

# ----------------------------------------------------------------------------- as_array


@pytest.mark.parametrize("value, shape, expect", [
    (3, None, np.array(3.0)),
    ([1, 2.5], (2,), np.array([1.0, 2.5])),
    ([[1, 2], [3, 4]], (2, 2), np.array([[1.0, 2.0], [3.0, 4.0]])),
    ([[1, 2, 3]], (None, 3), np.array([[1.0, 2.0, 3.0]])),
    (np.arange(4, dtype=np.int32), (4,), np.arange(4.0)),
    ((0.5, -1), (2,), np.array([0.5, -1.0])),
])
def test_as_array_accepts_finite_numbers(value, shape, expect):
    arr = as_array(value, "model.A", shape)
    assert arr.dtype == float
    np.testing.assert_array_equal(arr, expect)


@pytest.mark.parametrize("value, shape, message", [
    ("1", None, r"^model\.A: expected a numeric array, got str '1' \(not a number\)$"),
    ([1, True], None, r"^model\.A: expected a numeric array, got bool True \(not a number\)$"),
    ([1, None], None, r"^model\.A: expected a numeric array, got NoneType None \(not a number\)$"),
    ({"a": 1}, None, r"^model\.A: expected a numeric array, got dict \{'a': 1\} \(not a number\)$"),
    (np.array(["a"]), None, r"^model\.A: expected a numeric array, got an array of <U1 values$"),
    (np.array([True]), None, r"^model\.A: expected a numeric array, got an array of bool values$"),
    ([[1, 2], [3]], None, r"^model\.A: expected a numeric array \(rows of equal length\), got list "),
    ([[1, 2], [3, 4]], (2, 3), r"^expected model\.A of shape \(2, 3\), got \(2, 2\)$"),
    ([1, 2], (None, 2), r"^expected model\.A of shape \(\*, 2\), got \(2,\)$"),
    ([1, 2, 3], (2,), r"^expected model\.A of shape \(2,\), got \(3,\)$"),
    ([1.0, float("nan")], None, r"^model\.A: contains NaN or infinite values$"),
    ([1.0, float("inf")], (2,), r"^model\.A: contains NaN or infinite values$"),
    ([1e308 * 10], None, r"^model\.A: contains NaN or infinite values$"),
])
def test_as_array_refuses_with_the_field_named(value, shape, message):
    with pytest.raises(ConfigError, match=message):
        as_array(value, "model.A", shape)


def test_as_array_nesting_limit():
    ok = 0.0
    for _ in range(MAX_ARRAY_DEPTH):
        ok = [ok]
    assert as_array(ok, "x").ndim == MAX_ARRAY_DEPTH
    with pytest.raises(ConfigError, match=rf"^deep: expected a numeric array, got lists nested more than "
                                          rf"{MAX_ARRAY_DEPTH} deep$"):
        as_array([ok], "deep")


def test_as_array_deep_structure_costs_no_stack():
    """A structure far deeper than the recursion limit is refused with the message, not a
    RecursionError."""
    v: list = []
    for _ in range(100_000):
        v = [v]
    with pytest.raises(ConfigError, match="nested more than"):
        as_array(v, "deep")


def test_as_array_long_value_is_abbreviated():
    with pytest.raises(ConfigError) as e:
        as_array("x" * 100, "f")
    msg = str(e.value)
    assert msg.startswith("f: expected a numeric array, got str 'xxx") and "..." in msg and len(msg) < 100


def test_config_error_is_a_value_error():
    with pytest.raises(ValueError):
        as_array("1", "f")


# ----------------------------------------------------------------------------- positive


@pytest.mark.parametrize("value, expect", [(1, 1.0), (0.5, 0.5), (np.float64(2.0), 2.0), (np.int64(3), 3.0),
                                           (1e-300, 1e-300)])
def test_positive_accepts(value, expect):
    v = positive(value, "basis.lambda")
    assert v == expect and isinstance(v, float)


@pytest.mark.parametrize("value, expect", [(5, 5), (5.0, 5), (np.int32(7), 7)])
def test_positive_integer_accepts(value, expect):
    v = positive(value, "basis.s", integer=True)
    assert v == expect and type(v) is int


@pytest.mark.parametrize("value, message", [
    ("5", r"^basis\.lambda: expected a positive number, got str '5'$"),
    (True, r"^basis\.lambda: expected a positive number, got bool True$"),
    (None, r"^basis\.lambda: expected a positive number, got NoneType None$"),
    (b"5", r"^basis\.lambda: expected a positive number, got bytes b'5'$"),
    ([1], r"^basis\.lambda: expected a positive number, got list \[1\]$"),
    (0, r"^basis\.lambda: must be positive and finite, got 0$"),
    (-1.5, r"^basis\.lambda: must be positive and finite, got -1\.5$"),
    (float("inf"), r"^basis\.lambda: must be positive and finite, got inf$"),
    (float("nan"), r"^basis\.lambda: must be positive and finite, got nan$"),
])
def test_positive_refuses(value, message):
    with pytest.raises(ConfigError, match=message):
        positive(value, "basis.lambda")


@pytest.mark.parametrize("value, message", [
    (5.5, r"^basis\.s: expected a positive integer, got float 5\.5$"),
    ("5", r"^basis\.s: expected a positive number, got str '5'$"),
    (False, r"^basis\.s: expected a positive number, got bool False$"),
    (0, r"^basis\.s: must be positive, got 0$"),
    (-3, r"^basis\.s: must be positive, got -3$"),
    (-2.0, r"^basis\.s: must be positive, got -2$"),
    (float("inf"), r"^basis\.s: expected a positive integer, got float inf$"),
])
def test_positive_integer_refuses(value, message):
    with pytest.raises(ConfigError, match=message):
        positive(value, "basis.s", integer=True)


# ----------------------------------------------------------------------------- nonnegative


@pytest.mark.parametrize("value, expect", [(0, 0.0), (0.0, 0.0), (2, 2.0), (np.float32(0.25), 0.25)])
def test_nonnegative_accepts(value, expect):
    v = nonnegative(value, "generation.beta")
    assert v == expect and isinstance(v, float)


@pytest.mark.parametrize("value, message", [
    ("0", r"^generation\.beta: expected a number >= 0, got str '0'$"),
    (True, r"^generation\.beta: expected a number >= 0, got bool True$"),
    (None, r"^generation\.beta: expected a number >= 0, got NoneType None$"),
    ({}, r"^generation\.beta: expected a number >= 0, got dict \{\}$"),
    (-1e-9, r"^generation\.beta: must be >= 0 and finite, got -1e-09$"),
    (float("inf"), r"^generation\.beta: must be >= 0 and finite, got inf$"),
    (float("nan"), r"^generation\.beta: must be >= 0 and finite, got nan$"),
])
def test_nonnegative_refuses(value, message):
    with pytest.raises(ConfigError, match=message):
        nonnegative(value, "generation.beta")


# ----------------------------------------------------------------------------- weight_matrix


def test_weight_matrix_from_a_diagonal():
    np.testing.assert_array_equal(weight_matrix([1, 2, 3], "controller.Q", 3, True), np.diag([1.0, 2.0, 3.0]))


def test_weight_matrix_full_is_symmetrized():
    A = np.array([[2.0, 1.0], [1.0 + 1e-12, 2.0]])  # asymmetric within the tolerance
    W = weight_matrix(A, "controller.R", 2, True)
    np.testing.assert_array_equal(W, W.T)
    np.testing.assert_allclose(W, A, rtol=0, atol=1e-12)


def test_weight_matrix_near_the_largest_double():
    """Weights above half the largest double (2^1023 = 8.99e307, the value hypothesis found at
    controller.Q) are symmetrized without overflow: the same matrix back, not inf and a LinAlgError
    from the eigenvalue test."""
    big = 2.0 ** 1023
    np.testing.assert_array_equal(weight_matrix([big, big / 4, big], "controller.Q", 3, True),
                                  np.diag([big, big / 4, big]))
    full = np.array([[big, 2.0 ** 1021], [2.0 ** 1021, big]])
    np.testing.assert_array_equal(weight_matrix(full, "controller.Q", 2, True), full)
    with pytest.raises(ConfigError, match=r"^controller\.Q: must be positive definite"):
        weight_matrix(np.array([[big, big], [big, big]]), "controller.Q", 2, True)
    # the baselines symmetrize the weights they are given the same way
    from types import SimpleNamespace

    from lmpc_cli.controllers.common import weights

    Q, R = weights(SimpleNamespace(model=SimpleNamespace(n=2, m=1)), full, [[big]])
    np.testing.assert_array_equal(Q, full)
    np.testing.assert_array_equal(R, [[big]])


def test_weight_matrix_semi_definite_allowed_when_not_definite():
    W = weight_matrix([1, 0, 2], "generation.Q_bar", 3, False)
    np.testing.assert_array_equal(np.diag(W), [1.0, 0.0, 2.0])


@pytest.mark.parametrize("value, size, definite, message", [
    ([1, 2], 3, True, r"^expected controller\.Q of shape \(3,\), got \(2,\)$"),
    ([[1, 0], [0, 1]], 3, True, r"^expected controller\.Q of shape \(3, 3\), got \(2, 2\)$"),
    ([[1, 2], [0, 1]], 2, True, r"^controller\.Q: must be symmetric$"),
    ([1, 0, 2], 3, True, r"^controller\.Q: must be positive definite \(smallest eigenvalue 0\)$"),
    ([1, -1, 2], 3, True, r"^controller\.Q: must be positive definite \(smallest eigenvalue -1\)$"),
    ([1, -1, 2], 3, False, r"^controller\.Q: must be positive semi-definite \(smallest eigenvalue -1\)$"),
    ([[1, 2], [2, 1]], 2, False, r"^controller\.Q: must be positive semi-definite \(smallest eigenvalue -1\)$"),
    ("diag", 3, True, r"^controller\.Q: expected a numeric array, got str 'diag' \(not a number\)$"),
    ([1, float("nan"), 1], 3, True, r"^controller\.Q: contains NaN or infinite values$"),
    ([[[1.0]]], 1, True, r"^expected controller\.Q of shape \(1, 1\), got \(1, 1, 1\)$"),
])
def test_weight_matrix_refuses(value, size, definite, message):
    with pytest.raises(ConfigError, match=message):
        weight_matrix(value, "controller.Q", size, definite)


def test_weight_matrix_tolerances_scale_with_the_entries():
    """Symmetry and definiteness are judged relative to the largest entry: a matrix of huge
    weights with a round-off asymmetry passes, a tiny negative eigenvalue relative to it too
    for semi-definiteness."""
    big = 1e12 * np.array([[2.0, 1.0], [1.0, 2.0]])
    big[0, 1] += 1.0  # 1e-12 relative
    weight_matrix(big, "Q", 2, True)
    weight_matrix(np.diag([1e6, -1e-8]), "Q_bar", 2, False)
    with pytest.raises(ConfigError, match=r"^Q_bar: must be positive semi-definite"):
        weight_matrix(np.diag([1e6, -1e-3]), "Q_bar", 2, False)
