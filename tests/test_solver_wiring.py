"""The GFDG solver's duals, stopping rule and warm-start iteration counts (lmpc_cli/solvers/gfdg.py).

* Duals: the returned y (multipliers of (6)-(7) in the stage form of (28)) is checked by the
  KKT conditions written here with np.kron matrices of (7), (9), (10): stationarity in eta_x
  exactly, and in eta_u with bound multipliers of the right sign and complementary to the box
  (8); and against the duals of a cvxpy problem of the same stage stated here. cvxpy's
  equality duals enter its Lagrangian as f + nu^T (lhs - rhs), the convention of GFDG's
  L(z, y) = f(z) + y^T (A_eq z - b) (gfdg.py docstring), so y = nu.
* Stopping rule (gfdg.py docstring): "optimal" only when the residual ||A_eq z - b||_inf <=
  tol max(1, ||b||_inf) *and* the duality gap |y^T (A_eq z - b)| <= tol max(1, f(z)). A problem
  with a tight box and large weights, solved by plain GFDG (max_active_set=0), stops its
  iterations on the residual while the gap is still too large: the status must say so.
* Warm closed loop (Sec. IV at 100 Hz, "keep" warm start): a step whose active set is the
  previous step's is one equality-constrained solve (the warm working set is exact and its
  multiplier signs confirm it), and warm starting saves most of the cold iterations.

Iteration counts are deterministic (seeded states, no timing).
"""

from __future__ import annotations

import dataclasses

import cvxpy as cp
import numpy as np
import pytest
import scipy.linalg

from lmpc_cli import basis, problem
from lmpc_cli.bench import _STATE_SCALE
from tests.helpers import Q_PAPER, R_PAPER
from lmpc_cli.solvers.gfdg import GFDGSolver

TOL = 1e-6  # the solver's default tolerance


def _paper(qp):
    """A_x, B_u of (10), E0 of (7), F of (9) (input-major), Q kron I_s, R kron I_s: built here."""
    model, s, lam = qp.model, qp.s, qp.basis.lam
    M = basis.M_lambda(s, lam)
    I_s = np.eye(s)
    A_x = np.kron(model.A, I_s) - np.kron(np.eye(model.n), M.T)
    B_u = np.kron(model.B, I_s)
    E0 = np.kron(np.eye(model.n), basis.tau(0.0, s, lam)[None, :])
    F = np.kron(np.eye(model.m), np.atleast_2d(basis.tau(qp.basis.t_c, s, lam)))
    return A_x, B_u, E0, F, np.kron(qp.Q, I_s), np.kron(qp.R, I_s)


def _states(qp, count, seed, lo=-0.6, hi=0.3):
    rng = np.random.default_rng(seed)
    return [10 ** rng.uniform(lo, hi) * _STATE_SCALE * rng.standard_normal(qp.n) for _ in range(count)]


@pytest.mark.parametrize("backend", ["auto", "numpy"])
def test_duals_satisfy_kkt_and_match_cvxpy(qp, backend):
    """y = (y_dyn, y_0): H_x dx + A_x^T y_dyn + E0^T y_0 = 0; H_u du + B_u^T y_dyn + F^T mu = 0 with
    mu >= 0 at upper bounds, <= 0 at lower ones, 0 where inactive; y equal to cvxpy's duals."""
    A_x, B_u, E0, F, Hx, Hu = _paper(qp)
    g = GFDGSolver(qp, backend=backend)
    n_act = 0
    for x0 in [1e-2 * _STATE_SCALE] + _states(qp, 5, 11):
        d = problem.stage_data(qp, x0)
        r = g.solve(d)
        assert r.status == "optimal"
        nx = A_x.shape[0]
        y_dyn, y_0 = r.dual[:nx], r.dual[nx:]
        dx, du = r.eta_x - d.eta_x_ref, r.eta_u - d.eta_u_ref
        ys = max(1.0, np.max(np.abs(r.dual)))
        # stationarity in eta_x (no bounds on the states): rounding of products of size |H| |dx|
        np.testing.assert_allclose(Hx @ dx + A_x.T @ y_dyn + E0.T @ y_0, 0.0, atol=1e-7 * ys)
        mu = -np.linalg.solve(F.T, Hu @ du + B_u.T @ y_dyn)  # bound multipliers of (8)
        w = F @ du
        up, low = np.isclose(w, d.ub, atol=1e-9), np.isclose(w, d.lb, atol=1e-9)
        free = ~(up | low)
        # the solver's tolerance 1e-6 on the gap, in units of the multipliers
        assert np.all(mu[up] >= -1e-6 * ys) and np.all(mu[low] <= 1e-6 * ys)
        np.testing.assert_allclose(mu[free], 0.0, atol=1e-6 * ys)
        n_act += int(up.sum() + low.sum())
        # the same stage in cvxpy, with the duals of its equalities
        ex, eu = cp.Variable(nx), cp.Variable(du.size)
        cons = [A_x @ ex + B_u @ eu == d.b_dyn, E0 @ ex == d.b_0, F @ eu >= d.lb, F @ eu <= d.ub]
        prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(ex, Hx) + 0.5 * cp.quad_form(eu, Hu)), cons)
        prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
        assert prob.status == cp.OPTIMAL
        nu = np.concatenate([cons[0].dual_value, cons[1].dual_value])
        # Clarabel at 1e-10 and GFDG at 1e-6 agreed to 1e-10 relative when measured; 1e-6 is the
        # tolerance of the looser of the two
        np.testing.assert_allclose(r.dual, nu, atol=1e-6 * max(1.0, np.max(np.abs(nu))))
    assert n_act >= 10  # saturated stages: the bound multipliers were actually tested


@pytest.fixture(scope="module")
def tight_qp(model):
    """Box 1000 times tighter, weights 1e6 times larger: b is small (residual threshold absolute,
    loose) while f(z) > 1 (gap threshold relative, strict)."""
    m2 = dataclasses.replace(model, u_min=1e-3 * model.u_min, u_max=1e-3 * model.u_max)
    return problem.build(m2, problem.make_basis(5, 5.0), 1e6 * Q_PAPER, 1e6 * R_PAPER)


@pytest.mark.parametrize("backend", ["auto", "numpy"])
def test_optimal_needs_residual_and_gap(tight_qp, backend):
    """Status "optimal" iff both tests of the stopping rule hold, recomputed here."""
    qp = tight_qp
    A_x, B_u, E0, _, Hx, Hu = _paper(qp)
    g = GFDGSolver(qp, max_active_set=0, backend=backend, max_iter=1500)
    seen = {"res only": 0, "both": 0}
    for x0 in _states(qp, 6, 3, lo=-3.0, hi=-2.5) + [1e-5 * _STATE_SCALE]:
        d = problem.stage_data(qp, x0)
        r = g.solve(d)
        dx, du = r.eta_x - d.eta_x_ref, r.eta_u - d.eta_u_ref
        resid = np.r_[A_x @ dx + B_u @ du - d.b_dyn, E0 @ dx - d.b_0]
        f = 0.5 * (dx @ Hx @ dx + du @ Hu @ du)
        res_ok = np.max(np.abs(resid)) <= TOL * max(1.0, np.max(np.abs(d.b)))
        gap_ok = abs(r.dual @ resid) <= TOL * max(1.0, f)
        assert (r.status == "optimal") == (res_ok and gap_ok), (r.status, res_ok, gap_ok)
        assert r.residual == pytest.approx(np.max(np.abs(resid)), rel=1e-6, abs=1e-15)
        seen["res only"] += res_ok and not gap_ok
        seen["both"] += res_ok and gap_ok
    # the discriminating case (residual met, gap not) occurs, and so does a plain optimal one
    assert seen["res only"] >= 2 and seen["both"] >= 1, seen


def test_warm_closed_loop_iterations(qp):
    """Regulation of the linear Flying Platform at 100 Hz (Sec. VI), "keep" warm start.

    Where the active set at the sampling instants is unchanged from the previous step the solve is
    one equality-constrained solve (gfdg.py: "in closed loop the warm set is right and a solve is
    one step"); the total is a fraction of the cold iterations (measured 2580 against 15038 on
    these 10 runs: a band with margin); and the p99 is the README's 5 (measured 4).
    """
    model, n, m = qp.model, qp.n, qp.m
    Ts = 0.01
    Mz = np.zeros((n + m, n + m))
    Mz[:n, :n], Mz[:n, n:] = model.A, model.B
    E = scipy.linalg.expm(Mz * Ts)
    Ad, Bd = E[:n, :n], E[:n, n:]
    warm_s, cold_s = GFDGSolver(qp), GFDGSolver(qp)
    it_warm, it_cold, unchanged = [], [], []
    for x in _states(qp, 10, 5):
        warm, W_prev = None, None
        for _ in range(200):
            d = problem.stage_data(qp, x)
            r = warm_s.solve(d, warm=warm)
            warm = warm_s.shift_warm(r.dual, Ts)
            assert r.status == "optimal"
            it_cold.append(cold_s.solve(d).iterations)
            w = qp.F @ (r.eta_u - d.eta_u_ref)
            W = (tuple(np.flatnonzero(np.isclose(w, d.lb, atol=1e-9))),
                 tuple(np.flatnonzero(np.isclose(w, d.ub, atol=1e-9))))
            if W_prev is not None:
                it_warm.append(r.iterations)
                if W == W_prev:
                    unchanged.append(r.iterations)
            W_prev = W
            x = Ad @ x + Bd @ r.u0
    assert len(unchanged) > 1000 and set(unchanged) == {1}
    assert np.percentile(it_warm, 99) <= 5
    assert sum(it_warm) <= 0.35 * sum(it_cold)
