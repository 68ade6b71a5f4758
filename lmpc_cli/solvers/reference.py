r"""Reference solvers of (28)/(41) on the very same problem as :mod:`.gfdg`.

:class:`CvxpySolver` states the problem in the paper's variables, with
nothing taken from the w-form, so that it also checks the change of
variables and works for any R and any constraint instants:

.. math::
    \min \tfrac12 \eta_x'^T (Q\otimes I_s)\eta_x' + \tfrac12 \eta_u'^T (R\otimes I_s)\eta_u'
    \quad\text{s.t.}\quad A_x\eta_x' + B_u\eta_u' = b_{dyn},\quad
    (I_n\otimes\tau(0)^T)\eta_x' = b_0,\quad l \le F\eta_u' \le u.

It is a parametrized cvxpy problem (DPP): built once, re-solved with new
values of the parameters ``b_dyn, b_0, l, u``. Clarabel (default, tight
tolerances) or OSQP.

:class:`DAQPSolver` gives the QP in the w-form (``z = (eta_x', w')``, a
diagonal Hessian, the equalities ``A_eq z = b`` and simple bounds on w') to
DAQP's dual active-set method through a persistent ``daqp.Model``, which
keeps its working set from one solve to the next (its own warm start).
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError, RunTimeFailure
from ..problem import QPStructure, SolveResult, StageData


def _check_finite(data: StageData, who: str) -> None:
    for name in ("b_dyn", "b_0", "lb", "ub"):
        if not np.all(np.isfinite(getattr(data, name))):
            raise RunTimeFailure(f"solver {who}: the stage data are not finite ({name})")


class CvxpySolver:
    """cvxpy reference for (28)/(41), parametrized and built once.

    Parameters
    ----------
    qp : problem structure from :func:`lmpc_cli.problem.build`
    tol : float, solver tolerance (Clarabel: gap and feasibility tolerances
        are ``min(tol, 1e-9)``, i.e. tight; OSQP: ``eps_abs = eps_rel = tol``)
    max_iter : int, iteration limit passed to the solver
    method : ``"clarabel"`` (default) or ``"osqp"``
    """

    name = "cvxpy"

    def __init__(self, qp: QPStructure, tol: float = 1e-6, max_iter: int = 10000, *,
                 method: str = "clarabel"):
        import cvxpy as cp

        method = str(method).lower()
        if method not in ("clarabel", "osqp"):
            raise ConfigError(f"solver cvxpy: method must be 'clarabel' or 'osqp', got {method!r}")
        self.qp, self.tol, self.max_iter, self.method = qp, float(tol), int(max_iter), method
        n, m, s = qp.n, qp.m, qp.s
        nx, nu, nc = n * s, m * s, m * qp.s_c
        self._ex = cp.Variable(nx, name="eta_x_p")  # pragma: no mutate
        self._eu = cp.Variable(nu, name="eta_u_p")  # pragma: no mutate
        self._b_dyn = cp.Parameter(nx, name="b_dyn")  # pragma: no mutate
        self._b_0 = cp.Parameter(n, name="b_0")  # pragma: no mutate
        self._lb = cp.Parameter(nc, name="lb")  # pragma: no mutate
        self._ub = cp.Parameter(nc, name="ub")  # pragma: no mutate
        # 0.5 z^T H z = 0.5 ||C z||^2 with H = C^T C (Cholesky), better scaled for conic solvers
        Cx = np.linalg.cholesky(qp.Hx).T
        Cu = np.linalg.cholesky(qp.Hu).T
        obj = 0.5 * cp.sum_squares(Cx @ self._ex) + 0.5 * cp.sum_squares(Cu @ self._eu)
        Fu = qp.F @ self._eu
        self._cons = [qp.A_x @ self._ex + qp.B_u @ self._eu == self._b_dyn,
                      qp.E0 @ self._ex == self._b_0, Fu >= self._lb, Fu <= self._ub]
        self._prob = cp.Problem(cp.Minimize(obj), self._cons)
        if not self._prob.is_dpp():  # pragma: no cover - the construction above is DPP
            raise RunTimeFailure("solver cvxpy: the parametrized problem is not DPP")
        if method == "clarabel":
            t = min(self.tol, 1e-9)
            self._opts = dict(solver="CLARABEL", tol_gap_abs=t, tol_gap_rel=t, tol_feas=t,
                              max_iter=self.max_iter)
        else:
            self._opts = dict(solver="OSQP", eps_abs=self.tol, eps_rel=self.tol,
                              max_iter=self.max_iter, warm_start=True)
        self._cp = cp

    def solve(self, data: StageData, warm: np.ndarray | None = None) -> SolveResult:
        """Solve (28)/(41) for one step; ``warm`` is ignored (OSQP warm-starts itself)."""
        _check_finite(data, "cvxpy")
        cp, qp = self._cp, self.qp
        self._b_dyn.value, self._b_0.value = data.b_dyn, data.b_0
        self._lb.value, self._ub.value = data.lb, data.ub
        try:
            self._prob.solve(**self._opts)
            st = self._prob.status
        except cp.error.SolverError:
            st = "solver_error"  # pragma: no mutate
        it = int(self._prob.solver_stats.num_iters or 0) if self._prob.solver_stats else 0
        if st in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and self._ex.value is not None:
            status = "optimal" if st == cp.OPTIMAL else "max_iter"
            dx, du = np.asarray(self._ex.value), np.asarray(self._eu.value)
            dual = np.concatenate([np.asarray(self._cons[0].dual_value),
                                   np.asarray(self._cons[1].dual_value)])
        else:
            status = "infeasible" if st in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE) else "max_iter"
            dx, du, dual = np.zeros(qp.n * qp.s), np.zeros(qp.m * qp.s), None
        res = float(max(np.max(np.abs(qp.A_x @ dx + qp.B_u @ du - data.b_dyn)),
                        np.max(np.abs(qp.E0 @ dx - data.b_0))))
        eta_u = du + data.eta_u_ref
        u0 = np.clip(qp.U0 @ eta_u, qp.u_min, qp.u_max)
        return SolveResult(status, dx + data.eta_x_ref, eta_u, u0, it, res, dual)

    def shift_warm(self, dual: np.ndarray | None, dt: float) -> None:
        """cvxpy keeps its own state (OSQP warm start); nothing to pass on."""
        return None


class DAQPSolver:
    r"""DAQP (dual active-set, C) on the condensed w-form QP, through a persistent model.

    The state coefficients are eliminated with the invertible A_x:
    ``eta_x' = A_x^{-1}(b_dyn - B_u F^{-1} w')``, leaving

    .. math::
        \min_{w'} \tfrac12 w'^T H_c w' + f^T w' \quad\text{s.t.}\quad
        C w' = b_0 - E_0 A_x^{-1} b_{dyn}, \quad l \le w' \le u,

    with ``K = -A_x^{-1} B_u F^{-1}``, ``H_c = K^T H_x K + H_w``,
    ``f = K^T H_x A_x^{-1} b_dyn``, ``C = E_0 K`` (m s variables, n equalities,
    m s bounds). DAQP's model keeps its working set between solves (its warm
    start); a cold solve resets it. (The uncondensed form with its n s + n
    equalities was measured about 15x slower through DAQP's model update.)

    Parameters
    ----------
    qp : problem structure; needs the w-form (``qp.Finv``; ``qp.hw`` or,
        for a non-diagonal R, the dense ``Finv^T Hu Finv``)
    tol : float, DAQP's primal and dual tolerance
    max_iter : int, DAQP's iteration limit
    """

    name = "daqp"

    def __init__(self, qp: QPStructure, tol: float = 1e-6, max_iter: int = 2000):
        try:
            import daqp
        except ImportError:
            raise ConfigError("solver daqp: the daqp package is not installed "
                              "(pip install daqp, or: pip install 'lmpc[compare]')") from None
        if qp.Finv is None:
            raise ConfigError(f"solver daqp needs s constraint instants for s = {qp.s} "
                              f"(got {qp.s_c}); use solver 'cvxpy'")
        self.qp, self.tol, self.max_iter = qp, float(tol), int(max_iter)
        n, m, s = qp.n, qp.m, qp.s
        nw = m * s
        Hw = np.diag(qp.hw) if qp.hw is not None else qp.Finv.T @ qp.Hu @ qp.Finv
        Axi = np.linalg.inv(qp.A_x)
        K = -Axi @ qp.B_u @ qp.Finv
        Hc = K.T @ qp.Hx @ K + Hw
        self._Hc = np.ascontiguousarray(0.5 * (Hc + Hc.T))
        self._Mf = np.ascontiguousarray(K.T @ qp.Hx @ Axi)      # f = Mf b_dyn
        self._C = np.ascontiguousarray(qp.E0 @ K)
        self._E0Axi = np.ascontiguousarray(qp.E0 @ Axi)
        self._K, self._Axi = K, Axi
        self._bu = np.concatenate([qp.ub_w, np.zeros(n)])
        self._bl = np.concatenate([qp.lb_w, np.zeros(n)])
        self._sense = np.concatenate([np.zeros(nw, dtype=np.int32), np.full(n, 5, dtype=np.int32)])
        self._nw = nw
        self._model = daqp.Model()
        self._set = False

    def solve(self, data: StageData, warm: np.ndarray | None = None) -> SolveResult:
        """Solve (28)/(41) for one step; ``warm=None`` resets DAQP's working set."""
        _check_finite(data, "daqp")
        qp, nw = self.qp, self._nw
        f = self._Mf @ data.b_dyn
        beq = data.b_0 - self._E0Axi @ data.b_dyn
        self._bu[:nw], self._bl[:nw] = data.ub, data.lb
        self._bu[nw:], self._bl[nw:] = beq, beq
        if not self._set:
            flag, _ = self._model.setup(self._Hc, f, self._C, self._bu, self._bl, self._sense)
            if flag < 0:
                raise RunTimeFailure(f"solver daqp: setup failed (exit flag {flag})")
            self._model.settings = {"primal_tol": self.tol, "dual_tol": self.tol,
                                    "iter_limit": self.max_iter}
            self._set = True
        elif warm is None:        # cold: an explicit sense resets the working set
            self._model.update(f=f, bupper=self._bu, blower=self._bl, sense=self._sense)
        else:                     # warm: DAQP reuses its previous working set
            self._model.update(f=f, bupper=self._bu, blower=self._bl)
        x, _fval, flag, info = self._model.solve()
        w = np.asarray(x, dtype=float)  # pragma: no mutate
        if flag in (1, 2):
            status = "optimal"
        elif flag == -1:
            status = "infeasible"
        else:
            status = "max_iter"
        if w.size != nw or not np.all(np.isfinite(w)):
            w = np.zeros(nw)
        w = np.clip(w, data.lb, data.ub)
        dx = self._Axi @ data.b_dyn + self._K @ w
        res = float(np.max(np.abs(qp.E0 @ dx - data.b_0)))
        eta_u = qp.Finv @ w + data.eta_u_ref
        u0 = np.clip(qp.U0 @ eta_u, qp.u_min, qp.u_max)
        lam = np.asarray(info.get("lam", np.zeros(0)), dtype=float)
        return SolveResult(status, dx + data.eta_x_ref, eta_u, u0, int(info.get("iterations", 0)),
                           res, lam if lam.size else np.zeros(0))

    def shift_warm(self, dual: np.ndarray | None, dt: float) -> np.ndarray | None:
        """DAQP keeps its working set itself; a non-None value only signals "warm"."""
        return dual
