r"""The finite-horizon discrete MPC ``dmpc`` / ``dmpc-osqp`` (a baseline for Section IV).

It tracks the same plan as :class:`lmpc_cli.track.Tracker` on the same model,
weights and input box, with the same interface (:class:`lmpc_cli.controllers.Controller`):
``step(k, x0) -> result`` (fields ``u0`` clipped to the box, ``iterations``,
``converged``, ``status``), the attributes ``x_ref`` (K, n) and ``u_ref``
(K, m), and ``reset()``. The discretization and the cost (ZOH model, stage
cost scaled by Ts, DARE terminal cost) are in :mod:`lmpc_cli.controllers.common`.

:class:`DMPC`: N = round(N_pred T / Ts)
steps (125 for Table I: the same 1.25 s as the parametrized prediction
window), the box ``u_min <= u_i <= u_max`` at every step, references from the
plan (``plan.x``, ``plan.u`` sampled every Ts, the last sample held beyond
the plan's end) and, when the plan carries a learned disturbance, its
prediction ``G_d v_{k+i}`` with v evaluated from the plan's eta_v along the
horizon (eq. 30, shifted by eq. 27). Solved through cvxpy + OSQP (a DPP
problem built once, warm started; ``dmpc``) or, with ``backend="osqp"``
(``dmpc-osqp``), by OSQP on the
same sparse QP directly, updating only the vectors q, l, u and warm starting
from the previous solution shifted by one step.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from .. import basis
from ..artifacts import Plan
from ..errors import ConfigError, RunTimeFailure
from ..models import discretize
from .common import StepResult, dare_terminal, weights


# ----------------------------------------------------------------------------- helpers


def horizon_steps(plan: Plan) -> int:
    """N = round(N_pred T / Ts): the steps covering the parametrized prediction window."""
    return max(int(round(plan.N_pred * plan.T / plan.Ts)), 1)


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
        self.Q, self.R = weights(plan, Q, R)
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

    def decision_variables(self) -> dict:
        """``x_0..x_N, u_0..u_{N-1}``: (N+1) n + N m variables; (N+1) n equalities (initial
        state and dynamics); N m two-sided bounds."""
        n, m, N = self.plan.model.n, self.plan.model.m, self.N
        return {"variables": (N + 1) * n + N * m, "equalities": (N + 1) * n, "inequalities": N * m}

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


# ----------------------------------------------------------------------------- the registry's factories


def make_dmpc(plan: Plan, cfg, solver: str | None = None, **opts: Any) -> DMPC:
    """Discrete finite-horizon MPC, cvxpy/OSQP.

    ``dmpc`` of the registry: :class:`DMPC` through cvxpy + OSQP, the config's Q and R;
    ``solver`` is not used (the QP solver is OSQP); ``opts`` go to :class:`DMPC` (e.g. ``horizon``).
    """
    c = cfg.controller
    return DMPC(plan, c.Q, c.R, backend="cvxpy", **opts)


def make_dmpc_osqp(plan: Plan, cfg, solver: str | None = None, **opts: Any) -> DMPC:
    """The same QP, OSQP directly.

    ``dmpc-osqp`` of the registry: :class:`DMPC` with OSQP called directly (see :func:`make_dmpc`).
    """
    c = cfg.controller
    return DMPC(plan, c.Q, c.R, backend="osqp", **opts)
