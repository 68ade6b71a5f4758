"""Validation at the edges: one shape checker and numeric checks whose
messages name the culprit (``expected Q of shape (12, 12), got (12, 11)``).

All checks raise :class:`lmpc_cli.errors.ConfigError` (a ``ValueError``);
none uses ``assert``, which vanishes under ``python -O``.
"""

from __future__ import annotations

import difflib
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from .errors import ConfigError


def as_array(value: Any, name: str, shape: Sequence[int | None] | None = None) -> np.ndarray:
    """Convert ``value`` to a finite float array and check its shape.

    Parameters
    ----------
    value : array_like
        Nested lists, a scalar or an array.
    name : str
        Name used in error messages (for example ``"model.A"``).
    shape : sequence of int or None, optional
        Expected shape; ``None`` entries match any length.
    """
    bad = _non_number(value)
    if bad is not None:
        raise ConfigError(f"{name}: expected a numeric array, got {bad}")
    try:
        with np.errstate(all="ignore"):
            arr = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError, RecursionError):
        raise ConfigError(f"{name}: expected a numeric array (rows of equal length), got {_describe(value)}") from None
    if shape is not None:
        expected = tuple(shape)
        ok = arr.ndim == len(expected) and all(
            e is None or e == a for e, a in zip(expected, arr.shape)
        )
        if not ok:
            shown = tuple("*" if e is None else e for e in expected)
            raise ConfigError(f"expected {name} of shape {_shape_str(shown)}, got {_shape_str(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name}: contains NaN or infinite values")
    return arr


#: deepest nesting of lists an array may have (a matrix: 2)
MAX_ARRAY_DEPTH = 8


def _non_number(value: Any) -> str | None:
    """What makes ``value`` not an array of real numbers (None if nothing does): a string,
    boolean, None, mapping or other object anywhere in it, nesting deeper than
    :data:`MAX_ARRAY_DEPTH`, an array of strings, booleans, objects or a compound type.
    Walked without recursion, so a deep structure costs no stack."""
    stack = [(value, 0)]
    while stack:
        v, depth = stack.pop()
        if isinstance(v, np.ndarray):
            if v.dtype.kind not in "iuf" or v.dtype.fields is not None:
                return f"an array of {v.dtype} values"
            continue
        if isinstance(v, (list, tuple)):
            if depth >= MAX_ARRAY_DEPTH:
                return f"lists nested more than {MAX_ARRAY_DEPTH} deep"
            stack.extend((x, depth + 1) for x in v)
            continue
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
            return f"{_describe(v)} (not a number)"
    return None


def positive(value: Any, name: str, integer: bool = False) -> float | int:
    """Check a strictly positive finite scalar (an int if ``integer``); a string, a boolean
    or None is not a number (YAML ``"5"`` is refused, ``5`` accepted)."""
    if isinstance(value, (bool, str, bytes, np.bool_)) or value is None:
        raise ConfigError(f"{name}: expected a positive number, got {_describe(value)}")
    if integer:
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if not isinstance(value, (int, np.integer)):
            raise ConfigError(f"{name}: expected a positive integer, got {_describe(value)}")
        if value <= 0:
            raise ConfigError(f"{name}: must be positive, got {value}")
        return int(value)
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise ConfigError(f"{name}: expected a positive number, got {_describe(value)}") from None
    if not np.isfinite(v) or v <= 0:
        raise ConfigError(f"{name}: must be positive and finite, got {value}")
    return v


def nonnegative(value: Any, name: str) -> float:
    """Check a finite scalar >= 0 (a string, a boolean or None is not a number)."""
    if isinstance(value, (bool, str, bytes, np.bool_)) or value is None:
        raise ConfigError(f"{name}: expected a number >= 0, got {_describe(value)}")
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise ConfigError(f"{name}: expected a number >= 0, got {_describe(value)}") from None
    if not np.isfinite(v) or v < 0:
        raise ConfigError(f"{name}: must be >= 0 and finite, got {value}")
    return v


def symmetric_part(arr: np.ndarray) -> np.ndarray:
    """0.5 W + 0.5 W^T: the symmetric part of a square array, without the overflow of
    0.5 (W + W^T) for entries from half the largest double up (bit-identical otherwise)."""
    return 0.5 * arr + 0.5 * arr.T


def weight_matrix(value: Any, name: str, size: int, definite: bool) -> np.ndarray:
    """A weight matrix given as a full matrix or as its diagonal.

    Checks shape, finiteness, symmetry (relative tolerance 1e-10 of the
    largest entry) and positive definiteness (``definite=True``) or positive
    semi-definiteness, with eigenvalue tolerance scaled by the largest entry.
    """
    arr = as_array(value, name)  # one conversion: ragged or non-numeric input is a ConfigError
    if arr.ndim == 1:
        arr = as_array(arr, name, (size,))
        arr = np.diag(arr)
    else:
        arr = as_array(arr, name, (size, size))
    scale = max(float(np.max(np.abs(arr))), 1e-300)
    if np.max(np.abs(arr - arr.T)) > 1e-10 * scale:
        raise ConfigError(f"{name}: must be symmetric")
    sym = symmetric_part(arr)
    eig = np.linalg.eigvalsh(sym)
    if definite and eig.min() <= 1e-12 * scale:
        raise ConfigError(f"{name}: must be positive definite (smallest eigenvalue {eig.min():.3g})")
    if not definite and eig.min() < -1e-12 * scale:
        raise ConfigError(f"{name}: must be positive semi-definite (smallest eigenvalue {eig.min():.3g})")
    return sym


def nearest(name: Any, valid: Iterable[str]) -> str:
    """``"; did you mean 'x'?"`` for the valid name nearest ``name`` (:func:`difflib.get_close_matches`),
    or ``""``."""
    near = difflib.get_close_matches(str(name), [str(v) for v in valid], n=1) if isinstance(name, str) else []
    return f"; did you mean {near[0]!r}?" if near else ""


def unknown_name(where: str, name: Any, valid: Iterable[str], what: str = "key", extra: str = "") -> str:
    """The one-line message for an unknown key (or section, state, parameter, kind): it names
    ``where`` and the key, suggests the nearest valid one (:func:`difflib.get_close_matches`)
    and lists the valid ones, in the order given (a set: sorted)."""
    valid = sorted(valid) if isinstance(valid, (set, frozenset)) else list(valid)
    hint = nearest(name, valid) or ";"
    head = f"{where}: " if where else ""
    return f"{head}unknown {what} {name!r}{extra}{hint} valid: {', '.join(str(v) for v in valid)}"


def check_keys(section: Mapping, valid: Iterable[str], where: str, what: str = "key", extra: str = "") -> None:
    """Refuse a key of ``section`` not in ``valid`` (the first in sorted order), with
    :func:`unknown_name`'s message."""
    ordered = sorted(valid) if isinstance(valid, (set, frozenset)) else tuple(valid)
    unknown = sorted((k for k in section if k not in ordered), key=str)
    if unknown:
        raise ConfigError(unknown_name(where, unknown[0], ordered, what, extra))


def _shape_str(shape: Sequence[Any]) -> str:
    if len(shape) == 1:
        return f"({shape[0]},)"
    return "(" + ", ".join(str(s) for s in shape) + ")"


def _describe(value: Any) -> str:
    text = repr(value)
    if len(text) > 40:
        text = text[:37] + "..."
    return f"{type(value).__name__} {text}"
