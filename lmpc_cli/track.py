r"""Online trajectory tracking, Section IV: eqs. (25)-(28), with (41).

At step k (time t_k = k Ts) a counter gives the interval j = floor(t_k / T);
the plan's eta_ref,j and the disturbance eta_v,j are shifted to t_k by (27),

.. math:: \eta_{ref,d,j} = (I_{n+m}\otimes e^{M_\lambda^T (t_k - jT)})\eta_{ref,j},

and the problem (28) (with the equality of (41)) is solved for the current
state estimate x_0 relative to the offset x_b,j. The first input
``u(0) = (I_m kron tau(0))^T eta_u`` is applied, clipped to the box.

Two options beyond the paper (README, "Design choices"):

- **An online basis richer than the plan's** (``s`` > the plan's s, same
  lambda, and its own constraint instants). The Laguerre functions of one
  lambda are nested (``tau_i`` does not depend on s) and M_lambda is lower
  triangular, so the plan's coefficients zero-padded to s represent the same
  reference exactly, satisfy the dynamics of (10) in the larger basis, and
  are shifted by (27) exactly (:func:`pad_coefficients`). The extra
  functions give the online problem the freedom to shape a saturated input.
- **An offset-free in-trial estimate** (``offset_free=True``): a constant
  disturbance d in the channel G of (29), estimated from the filtered
  one-step model error (:mod:`lmpc_cli.estimate`, with the plan's learned
  v in the prediction so the two do not count the same disturbance twice),
  and a steady-state target (x_s, u_s) that cancels it
  (:func:`lmpc_cli.estimate.steady_state_map`). The QP is unchanged: x_s
  shifts the initial condition, u_s the sampled bounds and the applied input.

Everything that does not depend on x_0 is computed once per plan, before the
flight: the shifted references, the right-hand side of the dynamics
constraint and the shifted input bounds for every k. A step then costs one
subtraction and one solve (and, with the estimate, a few small products).
"""

from __future__ import annotations

import numpy as np

from . import basis, estimate, problem
from .artifacts import Plan
from .errors import ConfigError, RunTimeFailure
from .problem import QPStructure, SolveResult, StageData
from .solvers import make_solver


def pad_coefficients(eta: np.ndarray, s_from: int, s_to: int) -> np.ndarray:
    r"""Coefficients of s_from Laguerre functions per signal, zero-padded to s_to.

    .. math:: \eta_i \mapsto (\eta_i, 0_{s_{to} - s_{from}}),\qquad
              \tau_{s_{to}}(t)^T(\eta_i, 0) = \tau_{s_{from}}(t)^T\eta_i

    exact because tau_1..tau_{s_from} of eq. (2) do not depend on s.

    Parameters
    ----------
    eta : (..., p s_from) state-major coefficients of p signals
    s_from, s_to : basis sizes, s_to >= s_from

    Returns
    -------
    (..., p s_to) array.
    """
    eta = np.asarray(eta, dtype=float)
    if s_to < s_from:
        raise ConfigError(f"controller.s: the online basis ({s_to}) must be at least the plan's s ({s_from})")
    if s_to == s_from:
        return eta.copy()
    p = eta.shape[-1] // s_from
    blocks = eta.reshape(eta.shape[:-1] + (p, s_from))
    out = np.zeros(eta.shape[:-1] + (p, s_to))
    out[..., :s_from] = blocks
    return out.reshape(eta.shape[:-1] + (p * s_to,))


class Tracker:
    """The parametrized MPC (28)/(41) for one plan.

    Parameters
    ----------
    plan : the ``lmpc.plan`` content (model, basis, coefficients, offsets)
    Q : (n, n) state weight of (28); R : (m, m) input weight of (28)
    solver : ``gfdg``, ``cvxpy`` or ``daqp``
    tol, max_iter : solver options
    use_disturbance : include the plan's eta_v in (41) (default True)
    s : online basis size (default: the plan's s); at least the plan's
    t_constraints : online constraint instants, as ``basis.t_constraints``
        (default: the plan's rule)
    offset_free : estimate a constant disturbance in the flight and cancel it
    estimate_gain : gain g of the one-step-error filter (time constant ~1/g periods)
    """

    def __init__(self, plan: Plan, Q: np.ndarray, R: np.ndarray, solver: str = "gfdg",
                 tol: float = 1e-6, max_iter: int = 2000, use_disturbance: bool = True,
                 s: int | None = None, t_constraints=None, offset_free: bool = False,
                 estimate_gain: float = estimate.DEFAULT_GAIN):
        self.plan = plan
        s_on = plan.s if s is None else int(s)
        if t_constraints is None:
            t_constraints = (plan.t_constraints_rule if plan.t_constraints_rule != "explicit"
                             else np.asarray(plan.t_constraints, dtype=float).tolist())
        b = problem.make_basis(s_on, plan.lam, t_constraints, where="controller")
        self.qp: QPStructure = problem.build(plan.model, b, Q, R)
        self.solver = make_solver(solver, self.qp, tol=tol, max_iter=max_iter)
        self.solver_name = solver
        self.s, self.t_constraints_rule = s_on, b.rule
        lam, T, Ts = plan.lam, plan.T, plan.Ts
        self.steps = int(round(T / Ts))
        self.K = plan.t.size
        k = np.arange(self.K)
        j = np.minimum(k // self.steps, plan.N - 1)
        delta = k * Ts - j * T  # time since the interval's start (>= T only past the plan's end)
        eta_x = pad_coefficients(plan.eta_x, plan.s, s_on)
        eta_u = pad_coefficients(plan.eta_u, plan.s, s_on)
        eta_v = pad_coefficients(plan.eta_v, plan.s, s_on)
        S = {d: basis.shift(s_on, lam, d) for d in np.unique(np.round(delta, 12))}  # pragma: no mutate
        exr = np.empty((self.K, eta_x.shape[1]))
        eur = np.empty((self.K, eta_u.shape[1]))
        evr = np.empty((self.K, eta_v.shape[1]))
        for i in range(self.K):
            Si = S[np.round(delta[i], 12)]  # pragma: no mutate
            exr[i] = basis.shift_coeffs(eta_x[j[i]], Si)
            eur[i] = basis.shift_coeffs(eta_u[j[i]], Si)
            evr[i] = basis.shift_coeffs(eta_v[j[i]], Si)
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
        self.offset_free = bool(offset_free)
        if self.offset_free:
            # v of the plan at each step, (I_nv kron tau(0))^T of its shifted coefficients (30)
            v_plan = evr.reshape(self.K, -1, s_on) @ basis.tau0(s_on, lam)  # pragma: no mutate
            if not use_disturbance:
                v_plan = np.zeros_like(v_plan)
            self.estimator = estimate.OffsetFree(plan.model, Q, R, Ts, v_plan, gain=estimate_gain)
        else:
            self.estimator = None

    def data(self, k: int, x0: np.ndarray) -> StageData:
        """The per-step data of (28)/(41) at step k for the state estimate x0 (absolute)."""
        if self.estimator is None:
            return StageData(self.b_dyn[k], x0 - self.c0[k], self.lb[k], self.ub[k],
                             self.eta_x_ref[k], self.eta_u_ref[k])
        x_s, u_s = self.estimator.target
        u_s_c = np.repeat(u_s, self.qp.s_c)
        return StageData(self.b_dyn[k], x0 - self.c0[k] - x_s, self.lb[k] - u_s_c, self.ub[k] - u_s_c,
                         self.eta_x_ref[k], self.eta_u_ref[k])

    def step(self, k: int, x0: np.ndarray) -> SolveResult:
        """Solve (28)/(41) at step k, warm-started from the previous step's dual.

        A non-finite ``x0`` raises :class:`RunTimeFailure` and changes nothing: neither the
        warm start nor the in-flight estimate (which would otherwise keep the NaN)."""
        if self.estimator is not None:
            if not np.isfinite(x0).all():
                raise RunTimeFailure("tracker: the state estimate is not finite (NaN or inf); "
                                     "the in-flight estimate is left as it was")
            self.estimator.observe(k, x0)
        res = self.solver.solve(self.data(k, x0), warm=self._warm)
        self._warm = self.solver.shift_warm(res.dual, self._shift_dt) if res.dual is not None else None  # pragma: no mutate
        if self.estimator is not None:  # the input in force is u_s + u(0), the QP's bounds shifted by u_s
            res.u0_raw = self.qp.U0 @ res.eta_u + self.estimator.target[1]
            res.u0 = np.clip(res.u0_raw, self.qp.u_min, self.qp.u_max)
            self.estimator.applied(k, x0, res.u0)
        return res

    def commanded(self, res: SolveResult) -> np.ndarray:
        """(m,) the first input before clipping, ``(I_m kron tau(0))^T eta_u`` (+ u_s)."""
        raw = getattr(res, "u0_raw", None)  # pragma: no mutate
        return self.qp.U0 @ res.eta_u if raw is None else raw

    def reset(self) -> None:
        """Forget the warm start and the in-flight estimate (e.g. before a new flight)."""
        self._warm = None
        if self.estimator is not None:
            self.estimator.reset()

    def decision_variables(self) -> dict:
        """``eta_x, eta_u``: n s + m s variables; n s equalities (6)/(41) plus n of (7);
        m s_c two-sided bounds (8)."""
        qp = self.qp
        n, m, s = qp.n, qp.m, qp.s
        return {"variables": n * s + m * s, "equalities": n * s + n, "inequalities": m * qp.s_c}


def make_pmpc(plan: Plan, cfg, solver: str | None = None, **opts) -> Tracker:
    """The parametrized MPC (28)/(41).

    ``pmpc`` of the controller registry: a :class:`Tracker` tuned from ``cfg.controller``.

    Parameters
    ----------
    plan : the plan to track
    cfg : an :class:`lmpc_cli.config.ExperimentConfig` (its Q, R, solver, tol, max_iter, s,
        t_constraints, offset_free, offset_free_gain)
    solver : overrides the config's solver when given (``lmpc fly --solver``)
    **opts : override the Tracker's keyword arguments (e.g. ``offset_free``, ``s``)
    """
    c = cfg.controller
    kw = {"solver": solver or c.solver, "tol": c.tol, "max_iter": c.max_iter, "s": c.s,
          "t_constraints": c.t_constraints, "offset_free": c.offset_free,
          "estimate_gain": c.offset_free_gain, **opts}
    return Tracker(plan, c.Q, c.R, **kw)
