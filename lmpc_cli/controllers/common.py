r"""What the baseline controllers (:mod:`.dmpc`, :mod:`.lqr`) share: their step result,
their weights and the discrete Riccati terminal cost.

Discretization. The continuous model (29) is sampled with a zero-order hold
at the controller period Ts (:func:`lmpc_cli.models.discretize`):

.. math:: x[k+1] = A_d x[k] + B_d u[k] + G_d v[k].

Cost. The stage cost is scaled by Ts, so that the sum approximates the same
integral cost (11) that the parametrized problem (5) evaluates exactly:

.. math::
    J = \sum_{i=0}^{N-1} \frac{T_s}{2}\{(x_i - x_{r,i})^T Q (x_i - x_{r,i})
        + (u_i - u_{r,i})^T R (u_i - u_{r,i})\}
        + \frac12 (x_N - x_{r,N})^T P (x_N - x_{r,N}),

with P the stabilizing solution of the discrete algebraic Riccati equation
for ``(A_d, B_d, Ts Q, Ts R)`` (``scipy.linalg.solve_discrete_are``), i.e. the
infinite-horizon cost-to-go of the unconstrained LQR that takes over after
the horizon. (Scaling Q and R together by Ts leaves the LQR gain unchanged;
it only makes P comparable with the stage costs.)
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import scipy.linalg

from ..artifacts import Plan
from ..errors import ConfigError
from ..validate import as_array, symmetric_part


@dataclasses.dataclass
class StepResult:
    """Outcome of one step of a baseline controller (the fields of ``SolveResult`` fly.py uses).

    Attributes
    ----------
    status : ``"optimal"``, ``"inaccurate"``, ``"max_iter"``, ``"failed"`` or ``"law"`` (LQR)
    u0 : (m,) input to apply now, deviation from hover, clipped to the box
    iterations : int, solver iterations (0 for the LQR law)
    u0_raw : (m,) the controller's own first input before clipping
    solver_time : float, s, time inside the QP solver as it reports it (NaN if none)
    """

    status: str
    u0: np.ndarray
    iterations: int
    u0_raw: np.ndarray
    solver_time: float = float("nan")

    @property
    def converged(self) -> bool:
        return self.status in ("optimal", "law")


def dare_terminal(Ad: np.ndarray, Bd: np.ndarray, Q: np.ndarray, R: np.ndarray,
                  Ts: float) -> tuple[np.ndarray, np.ndarray]:
    r"""P and K of the discrete LQR with the stage cost scaled by Ts.

    .. math::
        P = A_d^T P A_d - A_d^T P B_d (T_s R + B_d^T P B_d)^{-1} B_d^T P A_d + T_s Q,
        \qquad K = (T_s R + B_d^T P B_d)^{-1} B_d^T P A_d

    Parameters
    ----------
    Ad : (n, n), Bd : (n, m) the ZOH model; Q : (n, n), R : (m, m) the weights of (28); Ts : s

    Returns
    -------
    P : (n, n) cost-to-go matrix; K : (m, n) gain, ``u = -K x``
    """
    try:
        P = scipy.linalg.solve_discrete_are(Ad, Bd, Ts * Q, Ts * R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ConfigError(f"baselines: the discrete Riccati equation has no stabilizing solution ({exc})") from None
    P = 0.5 * (P + P.T)
    K = np.linalg.solve(Ts * R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    return P, K


def weights(plan: Plan, Q: Any, R: Any) -> tuple[np.ndarray, np.ndarray]:
    """Q (n, n) and R (m, m) of the controller section, checked and symmetrized."""
    n, m = plan.model.n, plan.model.m
    Q = as_array(Q, "controller.Q", (n, n))
    R = as_array(R, "controller.R", (m, m))
    return symmetric_part(Q), symmetric_part(R)
