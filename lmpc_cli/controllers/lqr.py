r"""The clipped infinite-horizon discrete LQR (a baseline for Section IV).

``u = u_ref[k] - K (x0 - x_ref[k])``, clipped to the box, with the gain of the
same discrete Riccati equation as the dmpc's terminal cost
(:func:`lmpc_cli.controllers.common.dare_terminal`; the model and cost are
described in :mod:`lmpc_cli.controllers.common`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..artifacts import Plan
from ..errors import RunTimeFailure
from ..models import discretize
from .common import StepResult, dare_terminal, weights


class LQR:
    r"""Clipped infinite-horizon discrete LQR tracking the plan.

    .. math:: u[k] = \mathrm{clip}(u_{ref}[k] - K (x_0 - x_{ref}[k]),\ u_{min},\ u_{max})

    Parameters
    ----------
    plan : the ``lmpc.plan`` to track (model, Ts, plan.x, plan.u)
    Q : (n, n), R : (m, m) the weights of (28)

    Attributes
    ----------
    K : (m, n) gain; P : (n, n) DARE solution (stage cost scaled by Ts)
    x_ref : (K, n) = plan.x; u_ref : (K, m) = plan.u
    """

    name = "lqr"
    solver_name = "dare"

    def __init__(self, plan: Plan, Q: Any, R: Any):
        model = plan.model
        self.plan = plan
        self.Q, self.R = weights(plan, Q, R)
        self.Ts = plan.Ts
        self.Ad, self.Bd, self.Gd = discretize(model.A, model.B, model.G, plan.Ts)
        self.P, self.K = dare_terminal(self.Ad, self.Bd, self.Q, self.R, plan.Ts)
        self.x_ref = plan.x
        self.u_ref = plan.u
        self.u_min, self.u_max = model.u_min, model.u_max
        self._K_last = plan.t.size - 1

    def step(self, k: int, x0: np.ndarray) -> StepResult:
        """The clipped law at step k for the state estimate x0 (absolute, state units)."""
        k = min(int(k), self._K_last)
        raw = self.u_ref[k] - self.K @ (np.asarray(x0, dtype=float) - self.x_ref[k])
        if not np.all(np.isfinite(raw)):
            raise RunTimeFailure("lqr: the state estimate is not finite")
        return StepResult("law", np.clip(raw, self.u_min, self.u_max), 0, raw)

    def reset(self) -> None:
        """Stateless; present for the Controller interface."""

    def decision_variables(self) -> dict:
        """No optimization: 0 variables, 0 equalities, 0 inequalities."""
        return {"variables": 0, "equalities": 0, "inequalities": 0}


def make_lqr(plan: Plan, cfg, solver: str | None = None, **opts: Any) -> LQR:
    """Clipped LQR.

    ``lqr`` of the registry: the config's Q and R (``solver`` is not used: no QP).
    """
    c = cfg.controller
    return LQR(plan, c.Q, c.R, **opts)
