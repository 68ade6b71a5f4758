"""Continuous-time linear models, eq. (29): dx/dt = A x + B u + G v, and their
zero-order-hold discretization, eq. (32).

A :class:`LinearModel` comes from a vehicle of :data:`lmpc_cli.vehicles.VEHICLES`:
given by the user in YAML (``kind: linear``, :mod:`lmpc_cli.vehicles.linear`) or
derived from a vehicle's physical parameters (e.g. ``kind: flying_platform``,
:mod:`lmpc_cli.vehicles.flying_platform`). Inputs are deviations from the hover
input ``u_hover``; ``u_min``/``u_max`` bound the deviation.
"""

from __future__ import annotations

import dataclasses
import hashlib
from typing import Any

import numpy as np
import scipy.linalg

from .errors import ConfigError
from .validate import as_array, positive


@dataclasses.dataclass(frozen=True)
class LinearModel:
    """A continuous-time linear model with a box on the inputs.

    Attributes
    ----------
    A : (n, n) system matrix, 1/s
    B : (n, m) input matrix, state units per input unit per s
    G : (n, nv) disturbance matrix of eq. (29)
    u_min, u_max : (m,) input box, deviations from hover, input units
    u_hover : (m,) absolute hover (trim) input, input units
    state_names, input_names, state_units, input_units : tuples of str
    name : str, a label for logs and plots
    """

    A: np.ndarray
    B: np.ndarray
    G: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    u_hover: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    state_units: tuple[str, ...]
    input_units: tuple[str, ...]
    name: str = "linear"

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    @property
    def nv(self) -> int:
        return self.G.shape[1]

    def offset_states(self, tol: float = 1e-12) -> np.ndarray:
        """Indices of the states whose constant values are equilibria.

        A constant offset ``x_b = c e_i`` is an equilibrium of (29) with
        ``u = 0, v = 0`` iff ``A e_i = 0``, i.e. column i of A vanishes. These
        are the states that may carry the offsets x_b,j of Section III (for
        the Flying Platform: position and yaw).
        """
        scale = max(float(np.max(np.abs(self.A))), 1.0)
        return np.flatnonzero(np.max(np.abs(self.A), axis=0) <= tol * scale)

    def fingerprint(self) -> str:
        """A short hash of (A, B, G, bounds) used to match artifacts to models."""
        h = hashlib.sha256()
        for arr in (self.A, self.B, self.G, self.u_min, self.u_max):
            h.update(np.ascontiguousarray(np.round(arr, 12), dtype="<f8").tobytes())
            h.update(str(arr.shape).encode())
        return h.hexdigest()[:16]


#: largest magnitude of an entry of A (1/s), B and G (state units per input unit per s): beyond it
#: the Laguerre dynamics (10) and the discretization overflow or lose all precision
MAX_MATRIX_ENTRY = 1e9
#: largest magnitude of the input box and the hover input, input units
MAX_INPUT = 1e12


def _bounded(arr: np.ndarray, where: str, limit: float) -> np.ndarray:
    """``arr`` if every entry is at most ``limit`` in magnitude, else a ConfigError naming ``where``."""
    if arr.size and float(np.max(np.abs(arr))) > limit:
        i = np.unravel_index(int(np.argmax(np.abs(arr))), arr.shape)
        at = ", ".join(str(int(k)) for k in i)
        raise ConfigError(f"{where}: entry [{at}] = {arr[i]:.3g} is beyond {limit:g} in magnitude; "
                          "rescale the model's units")
    return arr


def check_laguerre(model: "LinearModel", lam: float, where: str = "model.A") -> None:
    """Refuse a model whose A has an eigenvalue at -lambda (1/s): A_x = A kron I_s - I_n kron
    M_lambda^T of (10) has the eigenvalues eig(A) + lambda, so it would be singular (no plan,
    no online problem). ConfigError naming ``where`` and the eigenvalue."""
    try:
        eig = np.linalg.eigvals(model.A)
    except np.linalg.LinAlgError:
        raise ConfigError(f"{where}: its eigenvalues cannot be computed (numerically unusable matrix)") from None
    gap = np.abs(eig + lam)
    i = int(np.argmin(gap))
    if gap[i] <= 1e-9 * max(float(lam), float(np.max(np.abs(eig)))):
        raise ConfigError(f"{where}: has the eigenvalue {eig[i]:.6g} at -basis.lambda = {-lam:g}; the Laguerre "
                          "dynamics (10) are then singular: choose another basis.lambda")


def make_model(
    A: Any,
    B: Any,
    u_min: Any,
    u_max: Any,
    G: Any = None,
    u_hover: Any = None,
    state_names: Any = None,
    input_names: Any = None,
    state_units: Any = None,
    input_units: Any = None,
    name: str = "linear",
    where: str = "model",
) -> LinearModel:
    """Validate the pieces of a linear model and build it.

    ``where`` prefixes error messages (e.g. ``"quad.yaml: model"``).
    """
    A = as_array(A, f"{where}.A", (None, None))
    n = A.shape[0]
    A = as_array(A, f"{where}.A", (n, n))
    B = as_array(B, f"{where}.B", (n, None))
    m = B.shape[1]
    if m < 1:
        raise ConfigError(f"{where}.B: needs at least one input column")
    G = np.eye(n) if G is None else as_array(G, f"{where}.G", (n, None))
    for key, arr in (("A", A), ("B", B), ("G", G)):
        _bounded(arr, f"{where}.{key}", MAX_MATRIX_ENTRY)
    if G.shape[1] < 1:
        raise ConfigError(f"{where}.G: needs at least one disturbance column")
    u_min = as_array(u_min, f"{where}.u_min", (m,))
    u_max = as_array(u_max, f"{where}.u_max", (m,))
    _bounded(u_min, f"{where}.u_min", MAX_INPUT)
    _bounded(u_max, f"{where}.u_max", MAX_INPUT)
    bad = np.flatnonzero(u_min >= u_max)
    if bad.size:
        i = int(bad[0])
        raise ConfigError(f"{where}: u_min[{i}] = {u_min[i]:g} is not below u_max[{i}] = {u_max[i]:g}")
    bad = np.flatnonzero((u_min > 0) | (u_max < 0))
    if bad.size:
        i = int(bad[0])
        raise ConfigError(
            f"{where}: hover input outside the bounds at input {i}: the box on the deviation "
            f"[{u_min[i]:g}, {u_max[i]:g}] must contain 0"
        )
    u_hover = np.zeros(m) if u_hover is None else as_array(u_hover, f"{where}.u_hover", (m,))
    _bounded(u_hover, f"{where}.u_hover", MAX_INPUT)
    state_names = _names(state_names, n, "x", f"{where}.state_names")
    input_names = _names(input_names, m, "u", f"{where}.input_names")
    state_units = _names(state_units, n, None, f"{where}.state_units")
    input_units = _names(input_units, m, None, f"{where}.input_units")
    return LinearModel(A, B, G, u_min, u_max, u_hover, state_names, input_names, state_units,
                       input_units, str(name))


def _names(value: Any, size: int, prefix: str | None, where: str) -> tuple[str, ...]:
    if value is None:
        return tuple(f"{prefix}{i + 1}" if prefix else "-" for i in range(size))
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{where}: expected a list of {size} strings")
    if len(value) != size:
        raise ConfigError(f"{where}: expected {size} names, got {len(value)}")
    if prefix is not None and len(set(value)) != len(value):
        raise ConfigError(f"{where}: names must be unique")
    return tuple(value)


def discretize(A: Any, B: Any, G: Any, Ts: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""Zero-order-hold discretization (32) of the augmented model (29).

    .. math::
        \exp\left(\begin{bmatrix} A & B & G \\ 0 & 0 & 0 \end{bmatrix} T_s\right)
        = \begin{bmatrix} A_d & B_d & G_d \\ 0 & I & 0 \\ 0 & 0 & I\end{bmatrix},
        \qquad x[k+1] = A_d x[k] + B_d u[k] + G_d v[k],

    exact for inputs u and disturbances v held constant over each period.

    Parameters
    ----------
    A : (n, n) system matrix, 1/s
    B : (n, m) input matrix
    G : (n, nv) disturbance matrix of (29)
    Ts : float, s, sampling period

    Returns
    -------
    Ad : (n, n), Bd : (n, m), Gd : (n, nv)
    """
    A = as_array(A, "A", (None, None))
    n = A.shape[0]
    A = as_array(A, "A", (n, n))
    B = as_array(B, "B", (n, None))
    G = as_array(G, "G", (n, None))
    Ts = positive(Ts, "Ts")
    m, nv = B.shape[1], G.shape[1]
    Z = np.zeros((n + m + nv, n + m + nv))
    Z[:n, :n] = A
    Z[:n, n:n + m] = B
    Z[:n, n + m:] = G
    E = scipy.linalg.expm(Z * Ts)
    return E[:n, :n].copy(), E[:n, n:n + m].copy(), E[:n, n + m:].copy()


def disturbance_matrix(spec: Any, model: LinearModel, where: str) -> np.ndarray:
    """G of eq. (29) from a config: a matrix (n, nv), ``identity`` (the paper's choice,
    Section VI-C) or ``actuated`` (the rows that B reaches: disturbance forces and
    torques enter the velocity and body-rate equations of a rigid body)."""
    n = model.n
    if isinstance(spec, str):
        if spec == "identity":
            return np.eye(n)
        if spec == "actuated":
            rows = np.flatnonzero(np.any(np.abs(model.B) > 0, axis=1))
            return np.eye(n)[:, rows]
        raise ConfigError(f"{where}: expected a matrix, 'identity' or 'actuated', got {spec!r}")
    G = as_array(spec, where, (n, None))
    if G.shape[1] < 1:
        raise ConfigError(f"{where}: needs at least one column")
    return G
