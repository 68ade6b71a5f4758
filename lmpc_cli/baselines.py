r"""Baseline controllers for comparison with the parametrized MPC (Section IV).

Two conventional controllers track the same plan as :class:`lmpc_cli.track.Tracker`
on the same model, weights and input box, with exactly its interface:
``step(k, x0) -> result`` (fields ``u0`` clipped to the box, ``iterations``,
``converged``, ``status``), the attributes ``x_ref`` (K, n) and ``u_ref``
(K, m), and ``reset()``. So a flight loop can use any of them.

Discretization. The continuous model (29) is sampled with a zero-order hold
at the controller period Ts (:func:`lmpc_cli.learn.discretize`):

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

:class:`DMPC` is the finite-horizon discrete MPC: N = round(N_pred T / Ts)
steps (125 for Table I: the same 1.25 s as the parametrized prediction
window), the box ``u_min <= u_i <= u_max`` at every step, references from the
plan (``plan.x``, ``plan.u`` sampled every Ts, the last sample held beyond
the plan's end) and, when the plan carries a learned disturbance, its
prediction ``G_d v_{k+i}`` with v evaluated from the plan's eta_v along the
horizon (eq. 30, shifted by eq. 27). Solved through cvxpy + OSQP (a DPP
problem built once, warm started) or, with ``backend="osqp"``, by OSQP on the
same sparse QP directly, updating only the vectors q, l, u and warm starting
from the previous solution shifted by one step.

:class:`LQR` is the infinite-horizon discrete LQR with the same DARE:
``u = u_ref[k] - K (x0 - x_ref[k])``, clipped to the box.

:func:`decision_variables` counts the QP solved per step by each controller.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from . import basis
from .artifacts import Plan
from .errors import ConfigError, RunTimeFailure
from .learn import discretize
from .validate import as_array

#: names accepted by :func:`make_controller`
CONTROLLERS = ("pmpc", "dmpc", "dmpc-osqp", "lqr")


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


# ----------------------------------------------------------------------------- helpers


def horizon_steps(plan: Plan) -> int:
    """N = round(N_pred T / Ts): the steps covering the parametrized prediction window."""
    return max(int(round(plan.N_pred * plan.T / plan.Ts)), 1)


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


def plan_disturbance(plan: Plan) -> np.ndarray:
    r"""The plan's disturbance v(k Ts) on the plan's grid, from its eta_v (eqs. 27, 30).

    Step k lies in interval ``j = min(k // (T/Ts), N - 1)``; the plan's
    ``eta_v[j]`` holds the coefficients at the interval's start, so

    .. math:: v(kT_s) = (I_{n_v}\otimes\tau(kT_s - jT))^T \eta_{v,j}.

    Returns
    -------
    (K, nv) disturbance, zeros when the plan has none (a first trial).
    """
    K, nv, s = plan.t.size, plan.model.nv, plan.s
    if not np.any(plan.eta_v):
        return np.zeros((K, nv))
    steps = int(round(plan.T / plan.Ts))
    k = np.arange(K)
    j = np.minimum(k // steps, plan.N - 1)
    delta = k * plan.Ts - j * plan.T
    taus = basis.tau(delta, s, plan.lam)  # (K, s)
    E = plan.eta_v[j].reshape(K, nv, s)
    return np.einsum("ks,kns->kn", taus, E)


def _padded(a: np.ndarray, extra: int) -> np.ndarray:
    """``a`` with its last row repeated ``extra`` times (hold beyond the plan's end)."""
    return np.vstack([a, np.repeat(a[-1:], extra, axis=0)])


def _weights(plan: Plan, Q: Any, R: Any) -> tuple[np.ndarray, np.ndarray]:
    n, m = plan.model.n, plan.model.m
    Q = as_array(Q, "controller.Q", (n, n))
    R = as_array(R, "controller.R", (m, m))
    return 0.5 * (Q + Q.T), 0.5 * (R + R.T)


# ----------------------------------------------------------------------------- LQR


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
        self.Q, self.R = _weights(plan, Q, R)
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
        """Stateless; present for the Tracker interface."""


# ----------------------------------------------------------------------------- DMPC


class DMPC:
    r"""Finite-horizon discrete MPC tracking the plan (module docstring for the QP).

    Parameters
    ----------
    plan : the ``lmpc.plan`` to track
    Q : (n, n), R : (m, m) the weights of (28), scaled by Ts in the stage cost
    horizon : int or None, steps N (default :func:`horizon_steps`: 125 for Table I)
    backend : ``"cvxpy"`` (cvxpy DPP problem, OSQP, its warm start) or ``"osqp"``
        (OSQP directly on the same sparse QP; vectors updated, shifted warm start)
    use_disturbance : predict with ``G_d v`` from the plan's eta_v (default True)
    eps_abs, eps_rel, max_iter : OSQP tolerances (cvxpy's OSQP defaults: 1e-5, 1e-5, 10000)
    polishing : OSQP's solution polishing (default True: without it, u_0 at eps 1e-5 was off by up
        to 1.7 % of the input range against a tight interior-point solution on the circle)
    osqp_settings : further OSQP settings (e.g. ``rho``, ``check_termination``), both backends

    Attributes
    ----------
    N : horizon, steps; P : (n, n) terminal weight; K_lqr : (m, n) the DARE's gain
    x_ref : (K, n) = plan.x; u_ref : (K, m) = plan.u
    """

    name = "dmpc"

    def __init__(self, plan: Plan, Q: Any, R: Any, horizon: int | None = None, backend: str = "cvxpy",
                 use_disturbance: bool = True, eps_abs: float = 1e-5, eps_rel: float = 1e-5,
                 max_iter: int = 10000, polishing: bool = True, osqp_settings: dict | None = None):
        if backend not in ("cvxpy", "osqp"):
            raise ConfigError(f"dmpc: backend must be 'cvxpy' or 'osqp', got {backend!r}")
        N = horizon_steps(plan) if horizon is None else horizon
        if isinstance(N, bool) or int(N) != N or int(N) < 1:
            raise ConfigError(f"dmpc: horizon must be a positive integer, got {horizon!r}")
        model = plan.model
        self.plan, self.N, self.backend = plan, int(N), backend
        self.name = "dmpc" if backend == "cvxpy" else "dmpc-osqp"
        self.solver_name = "cvxpy-osqp" if backend == "cvxpy" else "osqp"
        self.Q, self.R = _weights(plan, Q, R)
        self.Ts = plan.Ts
        self.Ad, self.Bd, self.Gd = discretize(model.A, model.B, model.G, plan.Ts)
        self.P, self.K_lqr = dare_terminal(self.Ad, self.Bd, self.Q, self.R, plan.Ts)
        self.u_min, self.u_max = model.u_min.astype(float), model.u_max.astype(float)
        self.opts = {"eps_abs": float(eps_abs), "eps_rel": float(eps_rel), "max_iter": int(max_iter),
                     "polishing": bool(polishing), **(osqp_settings or {})}
        self.x_ref, self.u_ref = plan.x, plan.u
        self.use_disturbance = bool(use_disturbance)
        v = plan_disturbance(plan) if use_disturbance else np.zeros((plan.t.size, model.nv))
        self.v = v
        self._K_last = plan.t.size - 1
        self._Xr = _padded(plan.x, self.N + 1)
        self._Ur = _padded(plan.u, self.N)
        self._W = _padded(v @ self.Gd.T, self.N)
        self.has_disturbance = bool(np.any(self._W))
        if backend == "cvxpy":
            self._build_cvxpy()
        else:
            self._build_osqp()

    # ---------------------------------------------------------------- the QP, stated for any backend
    def window(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """References and disturbance over the horizon from step k.

        Returns ``Xr`` (N+1, n), ``Ur`` (N, m), ``W`` (N, n) = G_d v.
        """
        k = min(int(k), self._K_last)
        N = self.N
        return self._Xr[k:k + N + 1], self._Ur[k:k + N], self._W[k:k + N]

    def solve(self, x0: np.ndarray, Xr: np.ndarray, Ur: np.ndarray, W: np.ndarray) -> StepResult:
        """Solve the QP for the initial state x0 and the given windows (module docstring)."""
        x0 = np.asarray(x0, dtype=float)
        if not np.all(np.isfinite(x0)):
            raise RunTimeFailure("dmpc: the state estimate is not finite")
        if self.backend == "cvxpy":
            return self._solve_cvxpy(x0, Xr, Ur, W)
        return self._solve_osqp(x0, Xr, Ur, W)

    def step(self, k: int, x0: np.ndarray) -> StepResult:
        """Solve at step k for the state estimate x0 (absolute) and return the first input."""
        return self.solve(x0, *self.window(k))

    def reset(self) -> None:
        """Forget the warm start."""
        if self.backend == "cvxpy":
            self._cprob._solver_cache = {}  # cvxpy keeps OSQP's last solution there
        else:
            self._z = None
            self._y = None
            self._solver.warm_start(x=np.zeros(self._nz), y=np.zeros(self._nc))

    def _fallback(self, Ur: np.ndarray, status: str, it: int, t: float) -> StepResult:
        raw = Ur[0].copy()
        return StepResult(status, np.clip(raw, self.u_min, self.u_max), it, raw, t)

    # ---------------------------------------------------------------- cvxpy
    def _build_cvxpy(self) -> None:
        import cvxpy as cp

        n, m, N, Ts = self.plan.model.n, self.plan.model.m, self.N, self.Ts
        Lq = np.linalg.cholesky(self.Q)
        Lr = np.linalg.cholesky(self.R)
        Lp = np.linalg.cholesky(self.P + 1e-12 * np.trace(self.P) / n * np.eye(n))
        X = cp.Variable((N + 1, n), name="x")
        U = cp.Variable((N, m), name="u")
        self._cx0 = cp.Parameter(n, name="x0")
        self._cXr = cp.Parameter((N + 1, n), name="x_ref")
        self._cUr = cp.Parameter((N, m), name="u_ref")
        self._cW = cp.Parameter((N, n), name="Gd_v")
        cost = (0.5 * Ts) * (cp.sum_squares((X[:N] - self._cXr[:N]) @ Lq) + cp.sum_squares((U - self._cUr) @ Lr)) \
            + 0.5 * cp.sum_squares(Lp.T @ (X[N] - self._cXr[N]))
        cons = [X[0] == self._cx0,
                X[1:] == X[:N] @ self.Ad.T + U @ self.Bd.T + self._cW,
                U >= np.tile(self.u_min, (N, 1)), U <= np.tile(self.u_max, (N, 1))]
        self._cprob = cp.Problem(cp.Minimize(cost), cons)
        if not self._cprob.is_dpp():  # pragma: no cover - the construction above is DPP
            raise RunTimeFailure("dmpc: the parametrized problem is not DPP")
        self._cU = U
        # compile the parametrized problem now (about a second at N = 125), not in the first step
        self._solve_cvxpy(self.x_ref[0], *self.window(0))
        self._cprob._solver_cache = {}

    def _solve_cvxpy(self, x0, Xr, Ur, W) -> StepResult:
        import cvxpy as cp

        self._cx0.value, self._cXr.value, self._cUr.value, self._cW.value = x0, Xr, Ur, W
        o = self.opts
        try:
            self._cprob.solve(solver=cp.OSQP, warm_start=True, verbose=False, **o)
        except cp.error.SolverError:
            return self._fallback(Ur, "failed", 0, float("nan"))
        st = self._cprob.solver_stats
        it = int(st.num_iters or 0) if st is not None else 0
        t = float(st.solve_time) if st is not None and st.solve_time is not None else float("nan")
        status = self._cprob.status
        if self._cU.value is None:
            return self._fallback(Ur, "failed", it, t)
        raw = np.array(self._cU.value[0], dtype=float)
        ok = {"optimal": "optimal", "optimal_inaccurate": "inaccurate", "user_limit": "max_iter"}
        return StepResult(ok.get(status, "failed"), np.clip(raw, self.u_min, self.u_max), it, raw, t)

    # ---------------------------------------------------------------- OSQP directly
    def _build_osqp(self) -> None:
        import osqp

        n, m, N, Ts = self.plan.model.n, self.plan.model.m, self.N, self.Ts
        nx, nu = (N + 1) * n, N * m
        self._nx, self._nz = nx, nx + nu
        # z = (x_0, ..., x_N, u_0, ..., u_{N-1})
        Hdiag_x = sp.block_diag([sp.kron(sp.eye(N), Ts * self.Q), sp.csc_matrix(self.P)])
        H = sp.block_diag([Hdiag_x, sp.kron(sp.eye(N), Ts * self.R)], format="csc")
        # equalities: -x_0 = -x0;  A_d x_i - x_{i+1} + B_d u_i = -w_i
        Ax = sp.kron(sp.eye(N + 1), -sp.eye(n)) + sp.kron(sp.eye(N + 1, k=-1), sp.csc_matrix(self.Ad))
        Bu = sp.kron(sp.vstack([sp.csc_matrix((1, N)), sp.eye(N)]), sp.csc_matrix(self.Bd))
        Aeq = sp.hstack([Ax, Bu])
        Ain = sp.hstack([sp.csc_matrix((nu, nx)), sp.eye(nu)])
        A = sp.vstack([Aeq, Ain], format="csc")
        self._nc = A.shape[0]
        self._neq = nx
        self._lin = np.tile(self.u_min, N)
        self._uin = np.tile(self.u_max, N)
        self._TsQ, self._TsR = Ts * self.Q, Ts * self.R
        l = np.concatenate([np.zeros(nx), self._lin])
        u = np.concatenate([np.zeros(nx), self._uin])
        o = self.opts
        self._solver = osqp.OSQP()
        self._solver.setup(P=sp.triu(H, format="csc"), q=np.zeros(self._nz), A=A, l=l, u=u, verbose=False,
                           warm_starting=True, **o)
        self._l, self._u = l, u
        self._z = None
        self._y = None

    def _solve_osqp(self, x0, Xr, Ur, W) -> StepResult:
        n, m, N = self.plan.model.n, self.plan.model.m, self.N
        q = np.concatenate([(Xr[:N] @ self._TsQ).ravel(), self.P @ Xr[N], (Ur @ self._TsR).ravel()])
        np.negative(q, out=q)
        b = np.concatenate([-x0, -W.ravel()])
        self._l[:self._neq] = b
        self._u[:self._neq] = b
        self._solver.update(q=q, l=self._l, u=self._u)
        if self._z is not None:  # shift the previous solution by one step
            z, y = self._z, self._y
            nx = self._nx
            xs = z[:nx].reshape(N + 1, n)
            us = z[nx:].reshape(N, m)
            zs = np.concatenate([xs[1:].ravel(), xs[-1], us[1:].ravel(), us[-1]])
            ye = y[:nx].reshape(N + 1, n)
            yb = y[nx:].reshape(N, m)
            ys = np.concatenate([ye[1:].ravel(), ye[-1], yb[1:].ravel(), yb[-1]])
            self._solver.warm_start(x=zs, y=ys)
        r = self._solver.solve(raise_error=False)
        info = r.info
        status_val = int(info.status_val)
        it, t = int(info.iter), float(info.solve_time)
        if r.x is None or not np.all(np.isfinite(r.x)) or status_val not in (1, 2, 7):
            self._z = None
            return self._fallback(Ur, "failed", it, t)
        self._z, self._y = r.x.copy(), r.y.copy()
        raw = r.x[self._nx:self._nx + m].copy()
        status = {1: "optimal", 2: "inaccurate", 7: "max_iter"}[status_val]
        return StepResult(status, np.clip(raw, self.u_min, self.u_max), it, raw, t)


# ----------------------------------------------------------------------------- factory and counts


def make_controller(name: str, plan: Plan, cfg, **opts: Any):
    """The controller called ``name`` for ``plan``, tuned from the config's controller section.

    Parameters
    ----------
    name : ``"pmpc"`` (:class:`lmpc_cli.track.Tracker` with the config's solver),
        ``"dmpc"`` (:class:`DMPC`, cvxpy), ``"dmpc-osqp"`` (:class:`DMPC`, OSQP directly)
        or ``"lqr"`` (:class:`LQR`)
    cfg : an :class:`lmpc_cli.config.ExperimentConfig` (its Q, R, solver, tol, max_iter)
    **opts : passed to the constructor (e.g. ``horizon`` for dmpc, ``solver`` for pmpc)
    """
    c = cfg.controller
    if name == "pmpc":
        from .track import Tracker

        kw = {"solver": c.solver, "tol": c.tol, "max_iter": c.max_iter, "s": c.s,
              "t_constraints": c.t_constraints, "offset_free": c.offset_free,
              "estimate_gain": c.offset_free_gain, **opts}
        return Tracker(plan, c.Q, c.R, **kw)
    if name == "dmpc":
        return DMPC(plan, c.Q, c.R, backend="cvxpy", **opts)
    if name == "dmpc-osqp":
        return DMPC(plan, c.Q, c.R, backend="osqp", **opts)
    if name == "lqr":
        return LQR(plan, c.Q, c.R, **opts)
    raise ConfigError(f"controller: expected one of {', '.join(CONTROLLERS)}, got {name!r}")


def make_baseline(name: str, plan: Plan, cfg, **opts: Any):
    """A baseline (``dmpc``, ``dmpc-osqp`` or ``lqr``) for ``plan``, refusing ``pmpc``."""
    if name not in ("dmpc", "dmpc-osqp", "lqr"):
        raise ConfigError(f"controller: expected a baseline (dmpc, dmpc-osqp, lqr), got {name!r}")
    return make_controller(name, plan, cfg, **opts)


def decision_variables(controller: Any) -> dict:
    """Size of the QP a controller solves per step.

    - pmpc (:class:`lmpc_cli.track.Tracker`): ``eta_x, eta_u``: n s + m s
      variables; n s equalities (6)/(41) plus n of (7); m s_c two-sided bounds (8).
    - :class:`DMPC`: ``x_0..x_N, u_0..u_{N-1}``: (N+1) n + N m variables;
      (N+1) n equalities (initial state and dynamics); N m two-sided bounds.
    - :class:`LQR`: no optimization (0, 0, 0).

    A wrapper exposing the controller as ``.inner`` is unwrapped.

    Returns
    -------
    dict(variables=int, equalities=int, inequalities=int)
    """
    c = controller
    while hasattr(c, "inner"):
        c = c.inner
    if isinstance(c, LQR):
        return {"variables": 0, "equalities": 0, "inequalities": 0}
    if isinstance(c, DMPC):
        n, m, N = c.plan.model.n, c.plan.model.m, c.N
        return {"variables": (N + 1) * n + N * m, "equalities": (N + 1) * n, "inequalities": N * m}
    qp = getattr(c, "qp", None)
    if qp is not None and hasattr(qp, "s_c"):
        n, m, s = qp.n, qp.m, qp.s
        return {"variables": n * s + m * s, "equalities": n * s + n, "inequalities": m * qp.s_c}
    raise ConfigError(f"decision_variables: unknown controller type {type(c).__name__}")


def solve_timed(controller: Any, k: int, x0: np.ndarray) -> tuple[Any, float]:
    """One ``step`` and its wall time in s (for benchmarks)."""
    t0 = time.perf_counter()
    res = controller.step(k, x0)
    return res, time.perf_counter() - t0
