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
    # a name from YAML that is not a string (a list, a mapping: unhashable) is refused the same way
    for bad in (["gfdg"], {"name": "gfdg"}, 3):
        with pytest.raises(ConfigError, match=r"^solver: unknown name "):
            make_solver(bad, qp)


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


# ---------------------------------------------------------------------------------------------
# second round (issue 13): the status mapping, DAQP's model calls and fallbacks, the registry


class _Problem:
    """Stands in for the cvxpy problem after a real solve: reports a given status."""

    def __init__(self, status, iters=None, fail=False, stats=True):
        import types

        self.status, self.fail, self.kw = status, fail, None
        self.solver_stats = types.SimpleNamespace(num_iters=iters) if stats else None

    def solve(self, **kw):
        import cvxpy as cp

        self.kw = kw
        if self.fail:
            raise cp.error.SolverError("stub")


def test_cvxpy_status_mapping(qp):
    """cvxpy's statuses as the reference maps them: OPTIMAL_INACCURATE keeps the point but is
    not "optimal"; (in)feasible-inaccurate are "infeasible" with no point and no dual; any other
    status and a SolverError are "max_iter"; iterations are cvxpy's count, 0 when unknown."""
    import cvxpy as cp

    c = CvxpySolver(qp, tol=1e-9)
    d = _data(qp, [0.2, -0.1], 1)
    good = c.solve(d)
    assert good.status == "optimal" and good.iterations >= 1
    real = c._prob
    c._prob = _Problem(cp.OPTIMAL_INACCURATE, iters=None)
    r = c.solve(d)
    assert c._prob.kw == c._opts
    assert r.status == "max_iter" and r.iterations == 0
    np.testing.assert_array_equal(r.eta_u, good.eta_u)
    np.testing.assert_array_equal(r.dual, good.dual)
    c._prob = _Problem(cp.OPTIMAL, iters=7)
    r = c.solve(d)
    assert r.status == "optimal" and r.iterations == 7
    for st, want in ((cp.INFEASIBLE, "infeasible"), (cp.INFEASIBLE_INACCURATE, "infeasible"),
                     (cp.UNBOUNDED, "max_iter"), (cp.UNBOUNDED_INACCURATE, "max_iter"),
                     (cp.USER_LIMIT, "max_iter")):
        c._prob = _Problem(st, iters=5)   # the variables still hold the last point
        r = c.solve(d)
        assert r.status == want and r.dual is None and r.iterations == 5
        np.testing.assert_array_equal(r.eta_x, d.eta_x_ref)
        np.testing.assert_array_equal(r.eta_u, d.eta_u_ref)
    fresh = CvxpySolver(qp)
    fresh._prob = _Problem(cp.OPTIMAL, fail=True, stats=False)  # no solver stats at all
    r = fresh.solve(d)
    assert r.status == "max_iter" and r.dual is None and r.iterations == 0
    c._prob = real
    assert c.solve(d).status == "optimal"


def test_u0_clipped_above_in_both_references(qp):
    """From x0 = (-1, -0.5) the optimal input at t = 0 lies above u_max (the bounds hold at
    the sampling instants only): u0 is clipped to u_max, eta_u is not."""
    d = _data(qp, [-1.0, -0.5])
    ref = GFDGSolver(qp, backend="numpy", tol=1e-10).solve(d)
    assert (qp.U0 @ ref.eta_u)[0] > qp.u_max[0] + 0.5
    for s in (CvxpySolver(qp, tol=1e-9), DAQPSolver(qp, tol=1e-10)):
        r = s.solve(d)
        _check_solution(qp, d, r, ref, atol=1e-5)
        assert r.u0[0] == qp.u_max[0]


def test_daqp_warm_and_cold_iterations():
    """DAQP's model keeps its working set: a warm solve of data already solved takes exactly
    one iteration; a cold solve after any other solve takes as many iterations as a new
    model's first solve (the explicit sense resets the working set); warm solves of new data
    (new f, bounds and equality right-hand side) give GFDG's solution."""
    qp = problem.build(_model(), problem.make_basis(4, 3.0), np.diag([5.0, 1.0]), [[0.3]])
    g = GFDGSolver(qp, backend="numpy", tol=1e-10)
    pts = [([0.2, -0.1], None), ([1.5, 0.0], 1), ([-0.5, 0.5], 2), ([-1.0, -0.5], None), ([-0.5, -0.5], 4)]
    datas = [_data(qp, *p) for p in pts]
    fresh = [DAQPSolver(qp, tol=1e-10).solve(d).iterations for d in datas]
    assert max(fresh) >= 3
    s = DAQPSolver(qp, tol=1e-10)
    n_differ = 0
    for d1 in datas:
        for d2, it in zip(datas, fresh):
            s.solve(d1)
            assert s.solve(d1, warm=np.zeros(1)).iterations == 1
            assert s.solve(d2).iterations == it
            s.solve(d1)
            w = s.solve(d2, warm=np.zeros(1))
            _check_solution(qp, d2, w, g.solve(d2))
            n_differ += w.iterations != it
    assert n_differ >= 5


class _Model:
    """Stands in for daqp.Model: records the calls, returns what it is told."""

    def __init__(self, x=None, flag=1, info=None, setup_flag=1):
        self.x, self.flag, self.info, self.setup_flag = x, flag, info or {}, setup_flag
        self.calls, self.settings = [], None

    def setup(self, *args):
        self.calls.append(("setup", tuple(np.array(a, copy=True) for a in args)))
        return self.setup_flag, 0.0

    def update(self, **kw):
        self.calls.append(("update", {k: np.array(v, copy=True) for k, v in kw.items()}))

    def solve(self):
        return self.x, 0.0, self.flag, self.info


def test_daqp_model_calls(qp):
    """What the reference passes to DAQP: setup(H_c, f, C, bu, bl, sense) with the bounds of w'
    followed by the equality rows (bu = bl = b_0 - E0 A_x^-1 b_dyn, sense 5: active and
    immutable), f = K^T H_x A_x^-1 b_dyn; a cold solve updates f, both bounds and the sense,
    a warm one f and both bounds only. A setup flag >= 0 is a success."""
    nw, n = qp.m * qp.s, qp.n
    s = DAQPSolver(qp)
    Axi = np.linalg.inv(qp.A_x)
    K = -Axi @ qp.B_u @ qp.Finv
    s._model = _Model(x=np.zeros(nw), info={"iterations": 4, "lam": np.arange(nw + n, dtype=float)}, setup_flag=0)
    d1, d2 = _data(qp, [0.2, -0.1], 1), _data(qp, [-0.5, 0.5], 2)

    def bounds(d):
        beq = d.b_0 - qp.E0 @ Axi @ d.b_dyn
        return np.concatenate([d.ub, beq]), np.concatenate([d.lb, beq]), K.T @ qp.Hx @ Axi @ d.b_dyn

    r = s.solve(d1)
    (kind, args), = s._model.calls
    assert kind == "setup"
    H, f, C, bu, bl, sense = args
    np.testing.assert_allclose(H, K.T @ qp.Hx @ K + np.diag(qp.hw), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(C, qp.E0 @ K, rtol=1e-12, atol=1e-12)
    want_bu, want_bl, want_f = bounds(d1)
    np.testing.assert_allclose(f, want_f, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(bu, want_bu, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(bl, want_bl, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(sense, [0] * nw + [5] * n)
    assert s._model.settings == {"primal_tol": 1e-6, "dual_tol": 1e-6, "iter_limit": 2000}
    assert r.status == "optimal" and r.iterations == 4
    np.testing.assert_array_equal(r.dual, np.arange(nw + n))
    for warm, d in ((None, d2), (np.zeros(1), d1), (None, d1), (np.zeros(1), d2)):
        s.solve(d, warm=warm)
        kind, kw = s._model.calls[-1]
        assert kind == "update"
        want_bu, want_bl, want_f = bounds(d)
        assert set(kw) == ({"f", "bupper", "blower"} | ({"sense"} if warm is None else set()))
        np.testing.assert_allclose(kw["f"], want_f, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(kw["bupper"], want_bu, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(kw["blower"], want_bl, rtol=1e-12, atol=1e-12)
        if warm is None:
            np.testing.assert_array_equal(kw["sense"], [0] * nw + [5] * n)
    assert len(s._model.calls) == 5


def test_daqp_exit_flags_and_fallbacks(qp):
    """DAQP's exit flags (1, 2: optimal; -1: infeasible; others: max_iter); a non-finite or
    wrong-size x is replaced by zero, and the point is clipped into the box; with no "lam" or
    "iterations" in its info the dual is empty and the count 0."""
    nw, n = qp.m * qp.s, qp.n
    d = _data(qp, [0.3, 0.1], 3)
    assert np.all(d.lb < 0) and np.all(d.ub > 0)
    s = DAQPSolver(qp)
    s.solve(d)
    Axi = np.linalg.inv(qp.A_x)
    K = -Axi @ qp.B_u @ qp.Finv
    for flag, want in ((1, "optimal"), (2, "optimal"), (-1, "infeasible"), (-2, "max_iter"),
                       (-4, "max_iter"), (0, "max_iter"), (3, "max_iter")):
        s._model = _Model(x=np.zeros(nw), flag=flag, info={"iterations": 2, "lam": np.ones(nw + n)})
        assert s.solve(d).status == want
    for x in (np.full(nw, np.nan), np.r_[np.ones(nw - 1), np.inf], np.ones(nw - 1), np.ones(nw + 1)):
        s._model = _Model(x=x, flag=-4, info={})
        r = s.solve(d)
        assert r.status == "max_iter" and r.iterations == 0
        assert r.dual.shape == (0,) and r.dual.dtype == float
        np.testing.assert_allclose(r.eta_u, d.eta_u_ref, atol=1e-15)   # w' = 0 inside the box
        np.testing.assert_allclose(r.eta_x, Axi @ d.b_dyn + d.eta_x_ref, rtol=1e-12, atol=1e-14)
    for scale in (10.0, -10.0):
        s._model = _Model(x=scale * np.ones(nw), flag=1, info={"iterations": 1, "lam": np.zeros(nw + n)})
        r = s.solve(d)
        w = d.ub if scale > 0 else d.lb
        np.testing.assert_allclose(qp.F @ (r.eta_u - d.eta_u_ref), w, rtol=1e-10, atol=1e-12)
        dx = Axi @ d.b_dyn + K @ w
        np.testing.assert_allclose(r.eta_x, dx + d.eta_x_ref, rtol=1e-10, atol=1e-12)
        assert r.residual == pytest.approx(np.max(np.abs(qp.E0 @ dx - d.b_0)), rel=1e-9, abs=1e-14)


def test_registry_passes_options(qp):
    g = make_solver("gfdg", qp, backend="numpy", tol=1e-8, max_iter=77, warm="shift")
    assert g.tol == 1e-8 and g.max_iter == 77 and g.warm_mode == "shift" and g.backend == "numpy"
    dq = make_solver("daqp", qp, tol=1e-9, max_iter=9)
    assert isinstance(dq, DAQPSolver) and dq.tol == 1e-9 and dq.max_iter == 9
    c = make_solver("cvxpy", qp, method="osqp", max_iter=33)
    assert c.method == "osqp" and c.max_iter == 33
