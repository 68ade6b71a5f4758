"""GFDG's loop kernel (``gfdg._solve_loops`` and its helpers) run as plain Python, against the
numpy kernel (issue 13, mutation testing).

The compiled path is ``numba.njit(_solve_loops)``; numba cannot compile mutmut's trampolines,
so under mutation testing (numba hidden) the loop kernel would never run. Here the solver's
compiled entry point is replaced by the Python source of the kernel (helpers included, their
``py_func`` when numba is present), on a small problem where pure-Python loops are fast, and
every result is compared with the numpy kernel's: cold, warm, with active bounds, and the
refusals (non-finite data, wrong shapes).
"""

from __future__ import annotations

import numpy as np
import pytest

from lmpc_cli import problem
from lmpc_cli.errors import ConfigError, RunTimeFailure
from lmpc_cli.models import LinearModel
from lmpc_cli.solvers import gfdg

_HELPERS = ("_mvT", "_chol_rows", "_cho_solve_inplace", "_back_solve_inplace", "_u_of_q", "_recon",
            "_check", "_eqp_loops")


def _model():
    A = np.array([[0.0, 1.0], [-2.0, -0.5]])
    B = np.array([[0.0], [1.0]])
    return LinearModel(A=A, B=B, G=np.eye(2), u_min=np.array([-1.0]), u_max=np.array([1.5]),
                       u_hover=np.zeros(1), state_names=("p", "v"), input_names=("f",),
                       state_units=("m", "m/s"), input_units=("N",))


@pytest.fixture
def solvers(monkeypatch):
    qp = problem.build(_model(), problem.make_basis(4, 3.0), np.diag([5.0, 1.0]), [[0.3]])
    ref = gfdg.GFDGSolver(qp, backend="numpy")
    loops = gfdg.GFDGSolver(qp, backend="numpy")
    for name in _HELPERS:
        f = getattr(gfdg, name)
        monkeypatch.setattr(gfdg, name, getattr(f, "py_func", f))
    monkeypatch.setattr(gfdg, "_solve_compiled", getattr(gfdg._solve_loops, "py_func", gfdg._solve_loops))
    loops._cargs = (loops.P, loops.G, loops.AwT, loops.Aw, loops.Linv, loops._XqT, loops._XbT,
                    loops.AeqT, loops.Hx, loops._hx_diag, loops._hx_is_diag, loops.hw,
                    loops._FinvT, loops._U0FT, loops._U0T, loops.u_min, loops.u_max,
                    loops.max_iter, loops.max_as, loops.tol, loops.restart)
    return qp, ref, loops


def _data(qp, x0, rng=None):
    exr = eur = None
    if rng is not None:
        eur = 0.3 * rng.standard_normal(qp.m * qp.s)
        exr = -np.linalg.solve(qp.A_x, qp.B_u @ eur)
    ev = None if rng is None else 0.05 * rng.standard_normal(qp.G_v.shape[1])  # b_dyn != 0
    return problem.stage_data(qp, np.asarray(x0, float), eta_x_ref=exr, eta_u_ref=eur, eta_v=ev)


def _same(a, b, qp, optimal=True):
    assert a.status == b.status
    assert a.status == "optimal" or not optimal
    np.testing.assert_allclose(a.eta_u, b.eta_u, atol=1e-7)
    np.testing.assert_allclose(a.eta_x, b.eta_x, atol=1e-7)
    np.testing.assert_allclose(a.u0, b.u0, atol=1e-8)
    np.testing.assert_allclose(a.dual, b.dual, atol=1e-6 * max(1.0, np.max(np.abs(b.dual))))
    np.testing.assert_allclose(a.residual, b.residual, rtol=1e-6, atol=1e-12)
    assert a.iterations == b.iterations
    np.testing.assert_allclose(a.u0, np.clip(qp.U0 @ a.eta_u, qp.u_min, qp.u_max), atol=1e-12)


def test_loop_kernel_matches_the_numpy_kernel(solvers):
    qp, ref, loops = solvers
    rng = np.random.default_rng(0)
    n_active = n_opt = 0
    states = [[0.0, 0.0], [0.2, -0.1], [1.5, 0.0], [-2.0, 3.0], [4.0, -4.0]]
    for x0 in states:
        for r in (None, rng):
            d = _data(qp, x0, r)
            a, b = loops.solve(d), ref.solve(d)
            _same(a, b, qp, optimal=False)
            if a.status != "optimal":
                continue
            n_opt += 1
            w = qp.F @ (a.eta_u - d.eta_u_ref)
            n_active += int(np.any(np.isclose(w, d.lb, atol=1e-7) | np.isclose(w, d.ub, atol=1e-7)))
            # warm from the other's dual: same solution
            a2, b2 = loops.solve(d, warm=b.dual), ref.solve(d, warm=b.dual)
            _same(a2, b2, qp)
            assert a2.iterations <= a.iterations
    assert n_opt >= 6 and n_active >= 2  # the box binds in some of these


def test_loop_kernel_closed_loop_warm_iterations(solvers):
    qp, ref, loops = solvers
    warm_a = warm_b = None
    x = np.array([0.3, -0.2])
    import scipy.linalg

    Ad = scipy.linalg.expm(qp.model.A * 0.01)
    for _ in range(15):
        d = _data(qp, x)
        a, b = loops.solve(d, warm=warm_a), ref.solve(d, warm=warm_b)
        _same(a, b, qp)
        assert a.iterations == b.iterations
        warm_a, warm_b = loops.shift_warm(a.dual, 0.01), ref.shift_warm(b.dual, 0.01)
        x = Ad @ x + 0.01 * qp.model.B[:, 0] * a.u0[0]


def test_loop_kernel_refusals(solvers):
    qp, ref, loops = solvers
    d = _data(qp, [0.1, 0.0])
    bad = problem.StageData(d.b_dyn.copy(), d.b_0.copy(), d.lb.copy(), d.ub.copy(), d.eta_x_ref, d.eta_u_ref)
    bad.b_0[0] = np.nan
    with pytest.raises(RunTimeFailure):
        loops.solve(bad)
    short = problem.StageData(d.b_dyn[:-1], d.b_0, d.lb, d.ub, d.eta_x_ref, d.eta_u_ref)
    with pytest.raises(ConfigError, match="do not match"):
        loops.solve(short)
    with pytest.raises(ConfigError, match="warm start of shape"):
        loops.solve(d, warm=np.zeros(3))


def _cargs(s):
    return (s.P, s.G, s.AwT, s.Aw, s.Linv, s._XqT, s._XbT, s.AeqT, s.Hx, s._hx_diag, s._hx_is_diag,
            s.hw, s._FinvT, s._U0FT, s._U0T, s.u_min, s.u_max, s.max_iter, s.max_as, s.tol, s.restart)


@pytest.mark.parametrize("Q", [np.diag([5.0, 1.0]), np.array([[5.0, 1.5], [1.5, 1.0]])])
@pytest.mark.parametrize("max_iter", [1, 2, 2000])
def test_loop_kernel_reports_its_own_residual_gap_and_cost(solvers, Q, max_iter):
    """The kernel's (res, gap, f, bnorm) are those of the point it returns, recomputed here."""
    qp = problem.build(_model(), problem.make_basis(4, 3.0), Q, [[0.3]])
    s = gfdg.GFDGSolver(qp, backend="numpy", max_iter=max_iter)
    assert s._hx_is_diag == (Q[0, 1] == 0)
    loops = getattr(gfdg._solve_loops, "py_func", gfdg._solve_loops)
    for x0, seed in (([0.2, -0.1], None), ([1.5, 0.0], 1), ([-0.5, 0.5], 2), ([-0.8, 1.0], None)):
        d = _data(qp, x0, None if seed is None else np.random.default_rng(seed))
        y0 = np.zeros(qp.n * qp.s + qp.n)
        code, it, res, gap, f, bnorm, eta_x, eta_u, u0, y = loops(
            np.array(d.b_dyn), np.array(d.b_0), np.array(d.lb), np.array(d.ub), np.array(d.eta_x_ref),
            np.array(d.eta_u_ref), y0, False, *_cargs(s))
        b = np.concatenate([d.b_dyn, d.b_0])
        ex = eta_x - d.eta_x_ref
        w = qp.F @ (eta_u - d.eta_u_ref)
        g = qp.Aeq @ np.concatenate([ex, w]) - b
        scale = max(1.0, np.max(np.abs(b)))
        assert bnorm == pytest.approx(scale, rel=1e-15)
        assert res == pytest.approx(np.max(np.abs(g)), rel=1e-6, abs=1e-13 * scale)
        assert gap == pytest.approx(abs(y @ g), rel=1e-6, abs=1e-13 * scale * max(1.0, np.max(np.abs(y))))
        assert f == pytest.approx(0.5 * (ex @ qp.Hx @ ex + qp.hw @ (w * w)), rel=1e-9)
        assert f > 1e-3
        np.testing.assert_allclose(u0, np.clip(qp.U0 @ eta_u, qp.u_min, qp.u_max), atol=1e-12)
        ok = res <= s.tol * scale and gap <= s.tol * max(1.0, f)
        assert (code == gfdg._OPTIMAL) == ok
        assert it >= 1 and (it <= max_iter + 4 * qp.m * qp.s + 2)


def _loops_solver(qp, **opts):
    s = gfdg.GFDGSolver(qp, backend="numpy", **opts)
    s._cargs = _cargs(s)
    return s


@pytest.mark.parametrize("restart", [True, False])
def test_loop_kernel_gradient_phase_alone(solvers, restart):
    """max_active_set=0: the GFDG iterations (momentum, restart) without the active-set finish,
    in both kernels: the same iterates, hence the same iteration counts and points."""
    qp = solvers[0]
    ref = gfdg.GFDGSolver(qp, backend="numpy", max_active_set=0, max_iter=20000, restart=restart)
    loops = _loops_solver(qp, max_active_set=0, max_iter=20000, restart=restart)
    rng = np.random.default_rng(4)
    most = 0
    for x0 in ([0.2, -0.1], [1.0, 0.0], [1.5, 0.0], [-0.5, 0.5]):
        d = _data(qp, x0, rng)
        a, b = loops.solve(d), ref.solve(d)
        _same(a, b, qp, optimal=False)
        most = max(most, a.iterations)
        cut = _loops_solver(qp, max_active_set=0, max_iter=3, restart=restart)
        c, e = cut.solve(d), gfdg.GFDGSolver(qp, backend="numpy", max_active_set=0, max_iter=3,
                                            restart=restart).solve(d)
        assert c.status == e.status
        np.testing.assert_allclose(c.eta_u, e.eta_u, atol=1e-9)
        np.testing.assert_allclose(c.dual, e.dual, atol=1e-9 * max(1.0, np.max(np.abs(e.dual))))
    assert most > 20  # some of these need many gradient steps (active bounds)
