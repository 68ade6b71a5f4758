"""GFDG's numpy path (``_kernel``, ``GFDGSolver.__init__``, ``_solve_numpy``, ``_final_code``)
against the loop kernel run as plain Python and against an independent KKT check (issue 13,
mutation testing of the numpy kernel).

The loop kernel (``_solve_loops``) is a separate implementation of the same algorithm; on
random states, with small budgets (``max_iter``, ``max_active_set``), restart on and off, cold
and warm, the numpy kernel must give the same status, the same iteration count and the same
point. Optimal results are checked against the KKT conditions of (28) written out here.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from lmpc_cli import problem
from lmpc_cli.errors import ConfigError
from lmpc_cli.solvers import gfdg
from tests.helpers import loop_kernel_as_python, two_state_model


def _qp(m=1):
    if m == 1:
        return problem.build(two_state_model(), problem.make_basis(4, 3.0), np.diag([5.0, 1.0]), [[0.3]])
    return problem.build(two_state_model(2), problem.make_basis(3, 3.0), np.diag([5.0, 1.0]),
                         np.diag([0.3, 0.4]))


def _pair(monkeypatch, qp, **kw):
    """A numpy-kernel solver and a loop-kernel (plain Python) solver with the same options."""
    ref = gfdg.GFDGSolver(qp, backend="numpy", **kw)
    loops = loop_kernel_as_python(monkeypatch, gfdg.GFDGSolver(qp, backend="numpy", **kw))
    return ref, loops


def _data(qp, x0, rng):
    eur = 0.3 * rng.standard_normal(qp.m * qp.s)
    exr = -np.linalg.solve(qp.A_x, qp.B_u @ eur)
    ev = 0.05 * rng.standard_normal(qp.G_v.shape[1])
    return problem.stage_data(qp, np.asarray(x0, float), eta_x_ref=exr, eta_u_ref=eur, eta_v=ev)


def _check_kkt(sol, r, d, tol=1e-6):
    b = np.concatenate((d.b_dyn, d.b_0))
    ex = r.eta_x - d.eta_x_ref
    w = np.linalg.solve(sol.Finv, r.eta_u - d.eta_u_ref)
    nx = ex.size
    Ax, Aw = sol.Aeq[:, :nx], sol.Aeq[:, nx:]
    assert np.max(np.abs(Ax @ ex + Aw @ w - b)) <= tol * max(1.0, np.max(np.abs(b)))
    assert np.all(w >= d.lb - 1e-9) and np.all(w <= d.ub + 1e-9)
    y = r.dual
    # stationarity in x: Hx ex + Ax^T y = 0 ; in w: hw w + Aw^T y = nu, nu sign by bound
    np.testing.assert_allclose(sol.Hx @ ex + Ax.T @ y, 0.0, atol=1e-5 * max(1.0, np.max(np.abs(y))))
    nu = sol.hw * w + Aw.T @ y
    scale = 1e-5 * max(1.0, np.max(np.abs(nu)))
    free = (w > d.lb + 1e-7) & (w < d.ub - 1e-7)
    assert np.all(np.abs(nu[free]) <= scale)
    assert np.all(nu[np.isclose(w, d.ub, atol=1e-7) & ~free] <= scale)
    assert np.all(nu[np.isclose(w, d.lb, atol=1e-7) & ~free] >= -scale)


STATES = [[0.0, 0.0], [0.2, -0.1], [1.5, 0.0], [0.8, 0.3], [0.5, 1.0], [1.0, 1.0], [-1.2, 0.0],
          [-2.0, 3.0], [4.0, -4.0], [-6.0, 1.0], [3.0, 5.0]]


@pytest.mark.parametrize("m", [1, 2])
@pytest.mark.parametrize("restart", [True, False])
def test_numpy_kernel_equals_loop_kernel_under_budgets(monkeypatch, restart, m):
    qp = _qp(m)
    rng = np.random.default_rng(11)
    seen = set()
    for max_iter, max_as in ((1, None), (2, 1), (3, 0), (5, 2), (8, 1), (15, 0), (40, 2), (400, 0), (2000, None)):
        ref, loops = _pair(monkeypatch, qp, max_iter=max_iter, max_active_set=max_as,
                           restart=restart)
        prev = None
        for x0 in STATES:
            d = _data(qp, x0, rng)
            for warm in (None, prev):
                a, b = loops.solve(d, warm=warm), ref.solve(d, warm=warm)
                assert b.status == a.status, (max_iter, max_as, x0)
                assert b.iterations == a.iterations, (max_iter, max_as, x0)
                assert b.iterations <= max_iter
                np.testing.assert_allclose(b.eta_u, a.eta_u, atol=1e-7)
                np.testing.assert_allclose(b.eta_x, a.eta_x, atol=1e-7)
                np.testing.assert_allclose(b.u0, a.u0, atol=1e-8)
                np.testing.assert_allclose(b.dual, a.dual, atol=1e-6 * max(1.0, np.max(np.abs(a.dual))))
                np.testing.assert_allclose(b.residual, a.residual, rtol=1e-6, atol=1e-12)
                np.testing.assert_allclose(
                    b.u0, np.clip(qp.U0 @ b.eta_u, qp.u_min, qp.u_max), atol=1e-12)
                if b.status == "optimal":
                    _check_kkt(ref, b, d)
                seen.add(b.status)
            prev = b.dual
    assert {"optimal", "max_iter", "infeasible"} <= seen


def test_numpy_kernel_direct_outputs():
    """``_kernel`` itself: the working set W, q zero off W, u = G q - e, w in the box and equal
    to the clipped -u / hw off W; a cold start with active bounds takes its active-set steps."""
    qp = _qp()
    s = gfdg.GFDGSolver(qp, backend="numpy")
    rng = np.random.default_rng(3)
    n_active = 0
    for x0 in STATES:
        d = _data(qp, x0, rng)
        b = np.concatenate((d.b_dyn, d.b_0))
        for use_warm in (False, True):
            uw = s.Aw.T @ (0.1 * rng.standard_normal(b.size)) if use_warm else np.zeros(s.hw.size)
            code, q, u, w, it, W = gfdg._kernel(b, d.lb, d.ub, uw, use_warm, s.Linv, s.G, s.Aw,
                                               s.hw, 2000, 100, 1e-9, 1e-6, True)
            r = s.solve(d, warm=None)
            assert it == r.iterations or use_warm
            if code != gfdg._OPTIMAL:
                assert code == gfdg._INFEASIBLE and W is None and r.status == "infeasible"
                assert np.all(w >= d.lb) and np.all(w <= d.ub)
                continue
            e = s.Aw.T @ (s.Linv @ b)
            np.testing.assert_allclose(u, s.G @ q - e, atol=1e-9)
            assert np.all(w >= d.lb) and np.all(w <= d.ub)
            if W is not None:
                off = np.setdiff1d(np.arange(w.size), W)
                assert np.all(q[off] == 0.0)
                np.testing.assert_allclose(w[off], np.clip(-u[off] / s.hw[off], d.lb[off], d.ub[off]))
                n_active += W.size
                # exact solution of W: the equality residual vanishes
                g = s.Aw @ (w - (-u / s.hw) - q)
                assert np.max(np.abs(g)) <= 1e-6
            assert it >= 1
    assert n_active > 0
    # non-finite data: code, zero point, no iterations
    bad = np.full(b.size, np.nan)
    code, q, u, w, it, W = gfdg._kernel(bad, d.lb, d.ub, np.zeros(s.hw.size), False, s.Linv, s.G,
                                        s.Aw, s.hw, 10, 10, 1e-9, 1e-6, True)
    assert code == gfdg._NONFINITE and it == 0 and W is None
    assert np.all(q == 0) and np.all(u == 0)
    np.testing.assert_array_equal(w, np.clip(0.0, d.lb, d.ub))


def test_final_code():
    O, I, M = gfdg._OPTIMAL, gfdg._INFEASIBLE, gfdg._MAXIT
    assert gfdg._final_code(M, 1.0, 1.5, 3.0, 0.5, 2.0) == O      # res = tol bnorm, gap = tol f
    assert gfdg._final_code(M, 1.0 + 1e-12, 0.0, 3.0, 0.5, 2.0) == M
    assert gfdg._final_code(M, 0.0, 1.5 + 1e-12, 3.0, 0.5, 2.0) == M
    assert gfdg._final_code(M, 0.0, 0.5, 0.2, 0.5, 2.0) == O      # gap scale max(1, f) = 1
    assert gfdg._final_code(M, 0.0, 0.5 + 1e-12, 0.2, 0.5, 2.0) == M
    assert gfdg._final_code(I, 0.0, 1.0, 0.0, 0.5, 1.0) == I
    assert gfdg._final_code(I, 0.0, 0.0, 0.0, 0.5, 1.0) == O
    assert gfdg._final_code(O, 2.0, 0.0, 0.0, 0.5, 1.0) == M
    assert gfdg._final_code(gfdg._DEPENDENT, 2.0, 0.0, 0.0, 0.5, 1.0) == M


def test_constructor_options_and_messages():
    qp = _qp()
    s = gfdg.GFDGSolver(qp, backend="numpy")
    nw = qp.m * qp.s
    assert s.tol == 1e-6 and s.max_iter == 2000 and s.restart is True
    assert s.warm_mode == "keep" and s.max_as == 4 * nw and s.backend == "numpy"
    assert s.name == "gfdg"
    s = gfdg.GFDGSolver(qp, tol="1e-4", max_iter=7.0, restart=0, warm="shift", max_active_set=3,
                        backend="numpy")
    assert s.tol == 1e-4 and type(s.tol) is float
    assert s.max_iter == 7 and type(s.max_iter) is int
    assert s.restart is False and s.warm_mode == "shift" and s.max_as == 3 and type(s.max_as) is int
    assert gfdg.GFDGSolver(qp, max_active_set=0, backend="numpy").max_as == 0
    for arr in (s.Aeq, s.Hx, s.hw, s.u_min, s.u_max, s.Linv, s.G, s.P):
        assert arr.dtype == np.float64 and arr.flags.c_contiguous
    # the stored matrices against their definitions
    nx = qp.n * qp.s
    Ax, Aw = qp.Aeq[:, :nx], qp.Aeq[:, nx:]
    L = Ax @ np.linalg.inv(qp.Hx) @ Ax.T + Aw @ np.diag(1.0 / qp.hw) @ Aw.T
    np.testing.assert_allclose(s.Linv @ L, np.eye(L.shape[0]), atol=1e-8)
    np.testing.assert_allclose(s.P, s.Linv @ Aw, atol=1e-10)
    np.testing.assert_allclose(s.G, Aw.T @ s.Linv @ Aw, atol=1e-10)
    np.testing.assert_array_equal(s.u_min, qp.u_min)
    np.testing.assert_array_equal(s.u_max, qp.u_max)
    np.testing.assert_allclose(s._U0F, qp.U0 @ qp.Finv)
    assert s._zeros_u.shape == (nw,) and s._zeros_y.shape == (qp.Aeq.shape[0],)
    for bad, msg in ((dict(max_iter=True), "solver.max_iter: must be a positive integer, got True"),
                     (dict(max_iter=2.5), "solver.max_iter: must be a positive integer, got 2.5"),
                     (dict(backend="gpu"), "solver.backend: expected 'auto', 'numba' or 'numpy'")):
        with pytest.raises(ConfigError, match="^" + re.escape(msg)):
            gfdg.GFDGSolver(qp, **bad)
    if not gfdg.HAVE_NUMBA:
        with pytest.raises(ConfigError, match=r"^solver.backend: 'numba' requested but numba"):
            gfdg.GFDGSolver(qp, backend="numba")
        assert gfdg.GFDGSolver(qp).backend == "numpy"
    else:
        assert gfdg.GFDGSolver(qp, backend="numba").backend == "numba"
    head = "solver gfdg needs a diagonal input Hessian in w, but "
    qpe = problem.build(two_state_model(), problem.make_basis(4, 3.0, [0.0, 0.1, 0.2, 0.5]), np.eye(2), [[1.0]])
    with pytest.raises(ConfigError, match="^" + re.escape(
            head + "explicit constraint instants make the input Hessian in w non-diagonal; "
            "use solver 'cvxpy'") + "$"):
        gfdg.GFDGSolver(qpe)
    qpd = problem.build(two_state_model(2), problem.make_basis(3, 3.0), np.diag([5.0, 1.0]),
                        [[0.3, 0.1], [0.1, 0.4]])
    with pytest.raises(ConfigError, match="^" + re.escape(
            head + "a non-diagonal R makes the input Hessian in w non-diagonal; use solver 'cvxpy'") + "$"):
        gfdg.GFDGSolver(qpd)
    qpf = problem.build(two_state_model(), problem.make_basis(4, 3.0, [0.0, 0.3]), np.eye(2), [[1.0]])
    with pytest.raises(ConfigError, match="^" + re.escape(
            head + "there are 2 constraint instants for s = 4; use solver 'cvxpy'") + "$"):
        gfdg.GFDGSolver(qpf)


def test_refinement_on_the_working_set_matches_the_loop_kernel(monkeypatch):
    """A tolerance below rounding: the exact solution of the working set does not pass the
    stopping test, so both kernels refine it on W (two rounds); same status, point and dual."""
    qp = _qp()
    rng = np.random.default_rng(5)
    ref, loops = _pair(monkeypatch, qp, tol=1e-17)
    tight = gfdg.GFDGSolver(qp, backend="numpy", tol=1e-9)
    for x0 in STATES[:6]:  # the feasible states
        d = _data(qp, x0, rng)
        a, b = loops.solve(d), ref.solve(d)
        assert a.status == b.status  # iteration counts differ: the loop kernel also polishes
        np.testing.assert_allclose(b.eta_u, a.eta_u, atol=1e-9)
        np.testing.assert_allclose(b.eta_x, a.eta_x, atol=1e-9)
        np.testing.assert_allclose(b.dual, a.dual, atol=1e-8 * max(1.0, np.max(np.abs(a.dual))))
        assert a.residual <= 1e-12 and b.residual <= 1e-12
        t = tight.solve(d)
        assert t.status == "optimal"
        np.testing.assert_allclose(b.eta_u, t.eta_u, atol=1e-9)
        np.testing.assert_allclose(b.dual, t.dual, atol=1e-7 * max(1.0, np.max(np.abs(t.dual))))
        assert b.residual <= t.residual + 1e-15
