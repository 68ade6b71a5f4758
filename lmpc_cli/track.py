r"""Online trajectory tracking, Section IV: eqs. (25)-(28), with (41).

At step k (time t_k = k Ts) a counter gives the interval j = floor(t_k / T);
the plan's eta_ref,j and the disturbance eta_v,j are shifted to t_k by (27),

.. math:: \eta_{ref,d,j} = (I_{n+m}\otimes e^{M_\lambda^T (t_k - jT)})\eta_{ref,j},

and the problem (28) (with the equality of (41)) is solved for the current
state estimate x_0 relative to the offset x_b,j. The first input
``u(0) = (I_m kron tau(0))^T eta_u`` is applied, clipped to the box.

Everything that does not depend on x_0 is computed once per plan, before the
flight: the shifted references, the right-hand side of the dynamics
constraint and the shifted input bounds for every k. A step then costs one
subtraction and one solve.
"""

from __future__ import annotations

import numpy as np

from . import basis, problem
from .artifacts import Plan
from .problem import QPStructure, SolveResult, StageData
from .solvers import make_solver


class Tracker:
    """The parametrized MPC (28)/(41) for one plan.

    Parameters
    ----------
    plan : the ``lmpc.plan`` content (model, basis, coefficients, offsets)
    Q : (n, n) state weight of (28); R : (m, m) input weight of (28)
    solver : ``gfdg``, ``cvxpy`` or ``daqp``
    tol, max_iter : solver options
    use_disturbance : include the plan's eta_v in (41) (default True)
    """

    def __init__(self, plan: Plan, Q: np.ndarray, R: np.ndarray, solver: str = "gfdg",
                 tol: float = 1e-6, max_iter: int = 2000, use_disturbance: bool = True):
        self.plan = plan
        b = problem.Basis(plan.s, plan.lam, np.asarray(plan.t_constraints, dtype=float),
                          plan.t_constraints_rule)
        self.qp: QPStructure = problem.build(plan.model, b, Q, R)
        self.solver = make_solver(solver, self.qp, tol=tol, max_iter=max_iter)
        self.solver_name = solver
        s, lam, T, Ts = plan.s, plan.lam, plan.T, plan.Ts
        self.steps = int(round(T / Ts))
        self.K = plan.t.size
        k = np.arange(self.K)
        j = np.minimum(k // self.steps, plan.N - 1)
        delta = k * Ts - j * T  # time since the interval's start (>= T only past the plan's end)
        S = {d: basis.shift(s, lam, d) for d in np.unique(np.round(delta, 12))}
        exr = np.empty((self.K, plan.eta_x.shape[1]))
        eur = np.empty((self.K, plan.eta_u.shape[1]))
        evr = np.empty((self.K, plan.eta_v.shape[1]))
        for i in range(self.K):
            Si = S[np.round(delta[i], 12)]
            exr[i] = basis.shift_coeffs(plan.eta_x[j[i]], Si)
            eur[i] = basis.shift_coeffs(plan.eta_u[j[i]], Si)
            evr[i] = basis.shift_coeffs(plan.eta_v[j[i]], Si)
        qp = self.qp
        self.j = j
        self.eta_x_ref, self.eta_u_ref = exr, eur
        self.b_dyn = -(exr @ qp.A_x.T + eur @ qp.B_u.T)
        if use_disturbance:
            self.b_dyn -= evr @ qp.G_v.T
        self.x_b = plan.x_b[j]
        self.c0 = self.x_b + exr @ qp.E0.T  # x_b,j + x_ref(t_k) - x_b,j = the reference state
        u_ref_c = eur @ qp.F.T
        self.lb = qp.lb_w[None, :] - u_ref_c
        self.ub = qp.ub_w[None, :] - u_ref_c
        self.x_ref = self.c0
        self.u_ref = eur @ qp.U0.T
        self._warm = None
        self._shift_dt = Ts

    def data(self, k: int, x0: np.ndarray) -> StageData:
        """The per-step data of (28)/(41) at step k for the state estimate x0 (absolute)."""
        return StageData(self.b_dyn[k], x0 - self.c0[k], self.lb[k], self.ub[k],
                         self.eta_x_ref[k], self.eta_u_ref[k])

    def step(self, k: int, x0: np.ndarray) -> SolveResult:
        """Solve (28)/(41) at step k, warm-started from the previous step's dual."""
        res = self.solver.solve(self.data(k, x0), warm=self._warm)
        self._warm = self.solver.shift_warm(res.dual, self._shift_dt) if res.dual is not None else None
        return res

    def reset(self) -> None:
        """Forget the warm start (e.g. before a new flight)."""
        self._warm = None
