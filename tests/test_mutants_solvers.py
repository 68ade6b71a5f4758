"""Mutation-testing tests of lmpc_cli.solvers.reference and the registry (issue 13): the cvxpy
and DAQP references on a small problem against GFDG and against the KKT conditions, their
statuses, warm/cold handling, options and refusals.
"""

from __future__ import annotations

import numpy as np
import pytest

from lmpc_cli import problem
from lmpc_cli.errors import ConfigError, RunTimeFailure
from lmpc_cli.models import LinearModel
from lmpc_cli.solvers import SOLVERS, make_solver
from lmpc_cli.solvers.gfdg import GFDGSolver
from lmpc_cli.solvers.reference import CvxpySolver, DAQPSolver


def _model(u_min=-1.0, u_max=1.5):
    A = np.array([[0.0, 1.0], [-2.0, -0.5]])
    B = np.array([[0.0], [1.0]])
    return LinearModel(A=A, B=B, G=np.eye(2), u_min=np.array([u_min]), u_max=np.array([u_max]),
                       u_hover=np.zeros(1), state_names=("p", "v"), input_names=("f",),
                       state_units=("m", "m/s"), input_units=("N",))


@pytest.fixture(scope="module")
def qp():
    return problem.build(_model(), problem.make_basis(4, 3.0), np.diag([5.0, 1.0]), [[0.3]])


def _data(qp, x0, seed=None):
    exr = eur = None
    if seed is not None:
        rng = np.random.default_rng(seed)
        eur = 0.3 * rng.standard_normal(qp.m * qp.s)
        exr = -np.linalg.solve(qp.A_x, qp.B_u @ eur)
    ev = None if seed is None else 0.05 * rng.standard_normal(qp.G_v.shape[1])  # b_dyn != 0
    return problem.stage_data(qp, np.asarray(x0, float), eta_x_ref=exr, eta_u_ref=eur, eta_v=ev)


STATES = [([0.2, -0.1], None), ([1.5, 0.0], 1), ([-0.5, 0.5], 2), ([0.0, 0.0], 3), ([1.0, 0.0], None)]


def _check_solution(qp, d, res, ref, atol=1e-6):
    assert res.status == "optimal"
    np.testing.assert_allclose(res.eta_u, ref.eta_u, atol=atol)
    np.testing.assert_allclose(res.eta_x, ref.eta_x, atol=atol)
    np.testing.assert_allclose(res.u0, np.clip(qp.U0 @ res.eta_u, qp.u_min, qp.u_max), atol=1e-12)
    r = problem.residuals(qp, res.eta_x, res.eta_u, d)
    assert r["dynamics"] <= 1e-6 and r["initial"] <= 1e-6 and r["bounds"] <= 1e-7
    assert res.residual == pytest.approx(max(r["dynamics"], r["initial"]), abs=1e-9)


@pytest.mark.parametrize("method", ["clarabel", "osqp"])
def test_cvxpy_matches_gfdg(qp, method):
    g = GFDGSolver(qp, backend="numpy", tol=1e-9)
    c = CvxpySolver(qp, tol=1e-8 if method == "clarabel" else 1e-9, max_iter=200000, method=method.upper())
    assert c.method == method and c.name == "cvxpy"
    for x0, seed in STATES:
        d = _data(qp, x0, seed)
        ref = g.solve(d)
        res = c.solve(d)
        _check_solution(qp, d, res, ref, atol=1e-5 if method == "osqp" else 1e-6)
        assert res.iterations >= 1
        # the duals of the equalities, as many as rows of (A_x; E0)
        assert res.dual.shape == (qp.n * qp.s + qp.n,)
    assert c.shift_warm(res.dual, 0.01) is None


def test_cvxpy_options_and_refusals(qp):
    c = CvxpySolver(qp)
    assert c.tol == 1e-6 and c.max_iter == 10000 and c.method == "clarabel"
    assert c._opts["solver"] == "CLARABEL"
    assert c._opts["tol_gap_abs"] == c._opts["tol_gap_rel"] == c._opts["tol_feas"] == 1e-9
    assert c._opts["max_iter"] == 10000
    c2 = CvxpySolver(qp, tol=1e-12, max_iter=77)
    assert c2._opts["tol_feas"] == 1e-12 and c2._opts["max_iter"] == 77
    o = CvxpySolver(qp, tol=1e-5, max_iter=500, method="osqp")
    assert o._opts == dict(solver="OSQP", eps_abs=1e-5, eps_rel=1e-5, max_iter=500, warm_start=True)
    with pytest.raises(ConfigError, match="method must be 'clarabel' or 'osqp'"):
        CvxpySolver(qp, method="scs")
    d = _data(qp, [0.1, 0.0])
    for field in ("b_dyn", "b_0", "lb", "ub"):
        vals = {k: np.array(getattr(d, k), dtype=float) for k in ("b_dyn", "b_0", "lb", "ub")}
        vals[field][0] = np.inf
        bad = problem.StageData(vals["b_dyn"], vals["b_0"], vals["lb"], vals["ub"], d.eta_x_ref, d.eta_u_ref)
        with pytest.raises(RunTimeFailure, match=rf"^solver cvxpy: the stage data are not finite \({field}\)$"):
            c.solve(bad)
        with pytest.raises(RunTimeFailure, match=rf"^solver daqp: the stage data are not finite \({field}\)$"):
            DAQPSolver(qp).solve(bad)


def test_cvxpy_infeasible(qp):
    c = CvxpySolver(qp)
    d = _data(qp, [0.1, 0.0])
    # an empty box: lb > ub
    bad = problem.StageData(d.b_dyn, d.b_0, d.ub + 1.0, d.ub, d.eta_x_ref, d.eta_u_ref)
    res = c.solve(bad)
    assert res.status == "infeasible" and res.dual is None
    np.testing.assert_array_equal(res.eta_x, d.eta_x_ref)
    np.testing.assert_array_equal(res.eta_u, d.eta_u_ref)


def test_daqp_matches_gfdg_cold_and_warm(qp):
    g = GFDGSolver(qp, backend="numpy", tol=1e-10)
    s = DAQPSolver(qp, tol=1e-10, max_iter=500)
    assert s.name == "daqp" and s.tol == 1e-10 and s.max_iter == 500
    warm = None
    for x0, seed in STATES + STATES[::-1]:
        d = _data(qp, x0, seed)
        ref = g.solve(d)
        cold = s.solve(d)
        _check_solution(qp, d, cold, ref)
        again = s.solve(d, warm=np.zeros(1))  # warm: DAQP's own working set
        _check_solution(qp, d, again, ref)
        assert again.iterations <= cold.iterations
        assert s.shift_warm(again.dual, 0.01) is again.dual
        warm = s.shift_warm(cold.dual, 0.01)
    assert warm is not None


def test_daqp_defaults_settings_and_refusals(qp):
    s = DAQPSolver(qp)
    assert s.tol == 1e-6 and s.max_iter == 2000
    s.solve(_data(qp, [0.1, 0.0]))
    st = s._model.settings
    assert st["primal_tol"] == 1e-6 and st["dual_tol"] == 1e-6 and st["iter_limit"] == 2000
    # explicit instants: no w-form, refused
    qpe = problem.build(_model(), problem.make_basis(4, 3.0, [0.0, 0.1, 0.2, 0.3, 0.5]), np.eye(2), [[1.0]])
    with pytest.raises(ConfigError, match=r"^solver daqp needs s constraint instants for s = 4 \(got 5\)"):
        DAQPSolver(qpe)


def test_daqp_dense_R_in_w(qp):
    """A non-diagonal input Hessian in w (Gauss-Radau instants): DAQP uses Finv^T Hu Finv."""
    qpr = problem.build(_model(), problem.make_basis(4, 3.0, "gauss-radau"), np.diag([5.0, 1.0]), [[0.3]])
    c = CvxpySolver(qpr, tol=1e-9)
    s = DAQPSolver(qpr, tol=1e-10)
    for x0, seed in STATES:
        d = _data(qpr, x0, seed)
        _check_solution(qpr, d, s.solve(d), c.solve(d), atol=1e-5)


def test_daqp_infeasible_and_max_iter(qp):
    s = DAQPSolver(qp)
    d = _data(qp, [0.1, 0.0])
    bad = problem.StageData(d.b_dyn, d.b_0, d.ub + 1.0, d.ub, d.eta_x_ref, d.eta_u_ref)
    with pytest.raises(RunTimeFailure, match=r"^solver daqp: setup failed \(exit flag -1\)$"):
        s.solve(bad)  # infeasible at the first solve: DAQP's setup refuses it
    s2 = DAQPSolver(qp)
    assert s2.solve(d).status == "optimal"
    far = _data(qp, [-0.8, 1.0])  # no input in the box meets (6)-(7) from here (GFDG agrees)
    assert GFDGSolver(qp, backend="numpy").solve(far).status == "infeasible"
    res = s2.solve(far)  # infeasible later: a status, the point clipped into the box
    assert res.status == "infeasible"
    w = qp.F @ (res.eta_u - far.eta_u_ref)
    assert np.all(w >= far.lb - 1e-12) and np.all(w <= far.ub + 1e-12)
    one = DAQPSolver(qp, max_iter=1)
    hard = _data(qp, [1.5, 0.0], 1)
    r1 = one.solve(hard)
    ref = GFDGSolver(qp, backend="numpy").solve(hard)
    if r1.status == "optimal":  # pragma: no cover - depends on DAQP's first working set
        np.testing.assert_allclose(r1.eta_u, ref.eta_u, atol=1e-6)
    else:
        assert r1.status == "max_iter"
        w = qp.F @ (r1.eta_u - hard.eta_u_ref)
        assert np.all(w >= hard.lb - 1e-12) and np.all(w <= hard.ub + 1e-12)  # clipped into the box


def test_registry(qp):
    assert SOLVERS == ("gfdg", "cvxpy", "daqp")
    assert isinstance(make_solver("gfdg", qp, backend="numpy"), GFDGSolver)
    c = make_solver("cvxpy", qp, tol=1e-7)
    assert isinstance(c, CvxpySolver) and c.tol == 1e-7
    assert isinstance(make_solver("daqp", qp, max_iter=9), DAQPSolver)
    with pytest.raises(ConfigError, match=r"^solver: unknown name 'osqp'; choose one of gfdg, cvxpy, daqp$"):
        make_solver("osqp", qp)


def test_daqp_duals_meet_the_condensed_kkt_and_count_iterations(qp):
    """DAQP's dual lam (bounds on w', then the n equalities) satisfies the stationarity of its
    condensed QP, H_c w' + f + lam_w + C^T lam_eq = 0, and the iteration count is DAQP's."""
    s = DAQPSolver(qp, tol=1e-9, max_iter=123)
    nw = qp.m * qp.s
    n_active = 0
    for x0, seed in STATES:
        d = _data(qp, x0, seed)
        r = s.solve(d)
        assert r.status == "optimal"
        assert r.dual.shape == (nw + qp.n,)
        w = qp.F @ (r.eta_u - d.eta_u_ref)
        f = s._Mf @ d.b_dyn
        stat = s._Hc @ w + f + r.dual[:nw] + s._C.T @ r.dual[nw:]
        assert np.max(np.abs(stat)) <= 1e-9 * max(1.0, np.max(np.abs(f)))
        assert r.iterations >= 1
        n_active += int(np.any(r.dual[:nw] != 0))
    assert n_active >= 2
    st = s._model.settings
    assert st["primal_tol"] == 1e-9 and st["dual_tol"] == 1e-9 and st["iter_limit"] == 123


def test_daqp_with_a_dense_input_weight():
    """Two inputs and a non-diagonal R: the input Hessian in w is dense (qp.hw is None) and
    DAQP uses Finv^T Hu Finv; the solution equals cvxpy's."""
    A = np.array([[0.0, 1.0], [-2.0, -0.5]])
    model = LinearModel(A=A, B=np.array([[0.0, 0.5], [1.0, 0.2]]), G=np.eye(2), u_min=np.array([-1.0, -0.5]),
                        u_max=np.array([1.5, 0.5]), u_hover=np.zeros(2), state_names=("p", "v"),
                        input_names=("f", "g"), state_units=("m", "m/s"), input_units=("N", "N"))
    qpd = problem.build(model, problem.make_basis(3, 3.0), np.diag([5.0, 1.0]), [[0.3, 0.1], [0.1, 0.4]])
    assert qpd.hw is None and qpd.Finv is not None
    c, s = CvxpySolver(qpd, tol=1e-9), DAQPSolver(qpd, tol=1e-10)
    for x0, seed in STATES[:3]:
        d = _data(qpd, x0, seed)
        _check_solution(qpd, d, s.solve(d), c.solve(d), atol=1e-5)
