r"""In-flight estimates from the model's one-step error.

Two users: the real-time loop predicts the state over periods with no fresh
estimate (:func:`predict_state`), and the tracker's offset-free option
estimates a constant disturbance and a steady-state target that cancels it
(:class:`OffsetFree`).

The one-step error of the discretized model (32), with the input u_{k-1}
held over the period and the plan's disturbance v_{k-1} of (30),

.. math:: r_k = x_k - A_d x_{k-1} - B_d u_{k-1} - G_d v_{k-1},

is low-pass filtered, :math:`\hat w \leftarrow \hat w + g (r_k - \hat w)`
(:func:`update_model_error`). For a constant extra disturbance d entering
like v in (29), :math:`\hat w \to G_d d`. Measurement noise of std sigma
enters r_k differenced (``n_k - A_d n_{k-1}``, with A_d close to I), so the
filtered error keeps only about g sigma of it.
"""

from __future__ import annotations

import numpy as np

from .models import LinearModel, discretize

#: gain of the model-error filter of the real-time predictor: a time constant of ~10 periods
MODEL_ERROR_GAIN = 0.1
#: gain of the offset-free estimate's filter (controller.offset_free_gain): ~20 periods
DEFAULT_GAIN = 0.05


def predict_state(Ad: np.ndarray, Bd: np.ndarray, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    r"""The estimate one period ahead when no state arrived: :math:`A_d \hat x + B_d u + \hat w`.

    Ad (n, n), Bd (n, m): the model (29) discretized with zero-order hold at Ts;
    x (n,) the estimate, u (m,) the input held over the period, w (n,) the
    model's one-step error (:func:`update_model_error`). Without ``w`` the
    prediction leaves out the disturbance v of (29), which on the circle tilts
    the vehicle 0.15 rad: ten blind periods then put the estimate so far off
    that the commands flown on it upset the vehicle for good.
    """
    return Ad @ x + Bd @ u + w


def update_model_error(w: np.ndarray, z: np.ndarray, x_prev: np.ndarray, u_prev: np.ndarray,
                       Ad: np.ndarray, Bd: np.ndarray, gain: float = MODEL_ERROR_GAIN) -> np.ndarray:
    r"""Low-pass filter of the model's one-step error :math:`z_k - (A_d z_{k-1} + B_d u_{k-1})`.

    w (n,) the filter state; z (n,) a state received one period after the
    received state x_prev (n,), with u_prev (m,) applied in between. Returns
    :math:`\hat w + g (r - \hat w)`: for a constant disturbance, :math:`\hat w \to
    G_d v` (the ZOH image of v over a period) with time constant ~1/g periods;
    white noise of std sigma on z leaves about g sigma in it (differenced).
    """
    return w + gain * (z - Ad @ x_prev - Bd @ u_prev - w)


def steady_state_map(A: np.ndarray, B: np.ndarray, G: np.ndarray, Q: np.ndarray,
                     R: np.ndarray) -> np.ndarray:
    r"""The linear map from a constant disturbance d to the cheapest steady state that cancels it.

    .. math::
        (x_s, u_s) = \arg\min \tfrac12 x_s^T Q x_s + \tfrac12 u_s^T R u_s
        \quad\text{s.t.}\quad A x_s + B u_s + G d = 0,

    the target calculation of offset-free MPC, solved through its KKT system
    (least squares where d cannot be cancelled exactly).

    Parameters
    ----------
    A : (n, n), B : (n, m), G : (n, nv) the model (29); Q (n, n), R (m, m) the weights of (28)

    Returns
    -------
    (n + m, nv): rows 0..n-1 give x_s, rows n.. give u_s, per unit of d.
    """
    n, m = B.shape
    nv = G.shape[1]
    K = np.block([[Q, np.zeros((n, m)), A.T],
                  [np.zeros((m, n)), R, B.T],
                  [A, B, np.zeros((n, n))]])
    rhs = np.vstack([np.zeros((n + m, nv)), -G])
    sol = np.linalg.lstsq(K, rhs, rcond=None)[0]
    return sol[:n + m]


class OffsetFree:
    r"""A constant disturbance estimated in flight, and the steady state that cancels it.

    Parameters
    ----------
    model : the linear model (29): A, B, G
    Q, R : the weights of (28), for the target (:func:`steady_state_map`)
    Ts : controller period, s
    v_plan : (K, nv) the plan's disturbance v(k Ts) (30), zeros when it has none
    gain : filter gain g of :func:`update_model_error`

    After :meth:`observe` at step k, :attr:`target` is (x_s (n,), u_s (m,)) with
    :math:`\hat d = G_d^+ \hat w`, the least-squares disturbance in G's channel.
    Steps that do not follow each other (a held command, a lost estimate)
    leave the estimate as it is.
    """

    def __init__(self, model: LinearModel, Q: np.ndarray, R: np.ndarray, Ts: float, v_plan: np.ndarray,
                 gain: float = DEFAULT_GAIN):
        self.Ad, self.Bd, self.Gd = discretize(model.A, model.B, model.G, Ts)
        self.Gd_pinv = np.linalg.pinv(self.Gd)
        self.map = steady_state_map(model.A, model.B, model.G, np.asarray(Q, float), np.asarray(R, float))
        self.v_plan = np.asarray(v_plan, dtype=float)
        self.n, self.m = model.n, model.m
        self.gain = float(gain)
        self.reset()

    def reset(self) -> None:
        """Back to no estimate (before a flight)."""
        self.w = np.zeros(self.n)
        self.d = np.zeros(self.Gd.shape[1])
        self.target = (np.zeros(self.n), np.zeros(self.m))
        self._prev: tuple[int, np.ndarray, np.ndarray] | None = None

    def observe(self, k: int, x: np.ndarray) -> None:
        """Update with the estimate x (n,) of step k, if the previous call was step k - 1."""
        if self._prev is None or self._prev[0] != k - 1:
            return
        _, x_prev, u_prev = self._prev
        v = self.v_plan[min(k - 1, self.v_plan.shape[0] - 1)]
        self.w = update_model_error(self.w, x - self.Gd @ v, x_prev, u_prev, self.Ad, self.Bd, self.gain)
        self.d = self.Gd_pinv @ self.w
        xs_us = self.map @ self.d
        self.target = (xs_us[:self.n], xs_us[self.n:])

    def applied(self, k: int, x: np.ndarray, u: np.ndarray) -> None:
        """Record the estimate x (n,) and the input u (m,) applied at step k."""
        self._prev = (k, np.array(x, dtype=float), np.array(u, dtype=float))
