"""The solvers of (28)/(41): GFDG against cvxpy, exactness, LQR limit, bounds, errors.

No timing here (the machine is shared): timing is in ``lmpc bench``.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest
import scipy.linalg

from lmpc_cli import basis, problem
from lmpc_cli.bench import _STATE_SCALE
from tests.helpers import Q_PAPER, R_PAPER
from lmpc_cli.errors import ConfigError, RunTimeFailure
from lmpc_cli.models import make_model
from lmpc_cli.solvers import make_solver
from lmpc_cli.solvers.gfdg import GFDGSolver


@pytest.fixture(scope="module")
def gfdg(qp):
    return GFDGSolver(qp)


@pytest.fixture(scope="module")
def ref(qp):
    return make_solver("cvxpy", qp)


def _n_active(qp, res, d, tol=1e-7):
    w = qp.F @ (res.eta_u - d.eta_u_ref)
    return int(np.sum(w <= d.lb + tol) + np.sum(w >= d.ub - tol))


@pytest.fixture(scope="module")
def states(qp, ref):
    """200 feasible initial states of the Flying Platform, 100 of them saturating at the optimum."""
    rng = np.random.default_rng(2024)
    sat, free = [], []
    while len(sat) < 100 or len(free) < 100:
        big = len(sat) < 100 and (len(free) >= 100 or rng.random() < 0.5)
        f = 10 ** rng.uniform(-0.6, 0.3) if big else 10 ** rng.uniform(-3, -1.2)
        x0 = f * _STATE_SCALE * rng.standard_normal(qp.n)
        d = problem.stage_data(qp, x0)
        r = ref.solve(d)
        if r.status != "optimal":
            continue  # infeasible draw
        (sat if _n_active(qp, r, d) > 0 else free).append((x0, r))
    return sat[:100] + free[:100]


def _check_against(qp, res, r_ref, d, rel=1e-5):
    c, c_ref = problem.cost(qp, res.eta_x, res.eta_u, d), problem.cost(qp, r_ref.eta_x, r_ref.eta_u, d)
    assert abs(c - c_ref) <= rel * abs(c_ref)
    rs = problem.residuals(qp, res.eta_x, res.eta_u, d)
    assert rs["bounds"] <= 1e-7
    return rs


def _solve_and_check(qp, solver, reference, d):
    """Solve ``d`` with both; None when the reference finds it infeasible, else the solver's
    result, optimal and checked against the reference (:func:`_check_against`)."""
    r_ref = reference.solve(d)
    if r_ref.status != "optimal":
        return None
    r = solver.solve(d)
    assert r.status == "optimal"
    _check_against(qp, r, r_ref, d)
    return r


def test_gfdg_matches_cvxpy_on_200_states(qp, gfdg, states):
    n_sat = 0
    for x0, r_ref in states:
        d = problem.stage_data(qp, x0)
        r = gfdg.solve(d)
        assert r.status == "optimal"
        rs = _check_against(qp, r, r_ref, d)
        # the tolerance of the module docstring, in the units of b
        scale = max(1.0, np.max(np.abs(d.b)))
        assert max(rs["dynamics"], rs["initial"]) <= 1e-6 * scale
        assert r.residual == pytest.approx(max(rs["dynamics"], rs["initial"]), rel=1e-3, abs=1e-12)
        assert np.all(r.u0 >= qp.u_min) and np.all(r.u0 <= qp.u_max)
        n_sat += _n_active(qp, r, d) > 0
    assert n_sat >= 100


def test_numpy_backend_agrees(qp, states):
    s_np = GFDGSolver(qp, backend="numpy")
    s_nb = GFDGSolver(qp)
    for x0, _ in states[::8]:
        d = problem.stage_data(qp, x0)
        a, b = s_np.solve(d), s_nb.solve(d)
        assert a.status == b.status == "optimal"
        np.testing.assert_allclose(a.eta_u, b.eta_u, atol=1e-7)
        np.testing.assert_allclose(a.u0, b.u0, atol=1e-8)


def test_fallback_without_numba_runs():
    """With numba not importable the module falls back to the numpy kernel."""
    code = textwrap.dedent("""
        import sys
        sys.modules["numba"] = None
        import numpy as np
        from lmpc_cli import problem
        from lmpc_cli.vehicles.flying_platform import params as vehicle
        from tests.helpers import Q_PAPER, R_PAPER
        from lmpc_cli.solvers import gfdg
        qp = problem.build(vehicle.default_model(), problem.make_basis(5, 5.0), Q_PAPER, R_PAPER)
        s = gfdg.GFDGSolver(qp)
        r = s.solve(problem.stage_data(qp, np.r_[1.0, -0.5, 0.3, np.zeros(9)]))
        print(gfdg.HAVE_NUMBA, s.backend, r.status)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "numpy", "optimal"]


def test_warm_start_gives_the_same_solution(qp, states):
    """Warm-started (any mode) solves of a closed-loop sequence equal the cold ones."""
    model = qp.model
    Ts = 0.01
    Mz = np.zeros((qp.n + qp.m,) * 2)
    Mz[:qp.n, :qp.n], Mz[:qp.n, qp.n:] = model.A, model.B
    E = scipy.linalg.expm(Mz * Ts)
    Ad, Bd = E[:qp.n, :qp.n], E[:qp.n, qp.n:]
    cold = GFDGSolver(qp)
    for mode in ("keep", "shift"):
        s = GFDGSolver(qp, warm=mode)
        x, warm = states[0][0].copy(), None
        for _ in range(40):
            d = problem.stage_data(qp, x)
            r = s.solve(d, warm=warm)
            warm = s.shift_warm(r.dual, Ts)
            rc = cold.solve(d)
            assert r.status == rc.status == "optimal"
            np.testing.assert_allclose(r.u0, rc.u0, atol=1e-6)
            x = Ad @ x + Bd @ r.u0
    assert GFDGSolver(qp, warm="zero").shift_warm(r.dual, Ts) is None


def test_exactness_eq_12(qp, gfdg, states):
    """dx/dt = A x + B u~(t), x(0) = x0, integrated exactly, reproduces x~(t), eq. (12).

    u~(t) = E_u tau(t) with tau' = M tau, so (x, tau) obeys a linear ODE whose
    solution is a matrix exponential of the augmented matrix.
    """
    lam, s, n, m = qp.basis.lam, qp.s, qp.n, qp.m
    M = basis.M_lambda(s, lam)
    ts = np.linspace(0.0, 3.0 / lam, 13)
    for x0, _ in states[:5] + states[-2:]:
        d = problem.stage_data(qp, x0)
        r = gfdg.solve(d)
        Eu = r.eta_u.reshape(m, s)
        Aug = np.zeros((n + s, n + s))
        Aug[:n, :n], Aug[:n, n:], Aug[n:, n:] = qp.model.A, qp.model.B @ Eu, M
        xi0 = np.concatenate([x0, basis.tau0(s, lam)])
        x_exact = np.array([(scipy.linalg.expm(Aug * t) @ xi0)[:n] for t in ts])
        x_tilde = basis.evaluate(r.eta_x, ts, s, lam)
        assert np.max(np.abs(x_exact - x_tilde)) <= 1e-8 * max(1.0, np.max(np.abs(x0)))


def test_unconstrained_cost_tends_to_lqr():
    """As s grows, the optimal cost of (5) decreases to x0^T P x0 / 2 (CARE) from above."""
    A = np.array([[0.0, 1.0], [-1.0, -0.2]])
    B = np.array([[0.0], [1.0]])
    Q, R = np.diag([3.0, 1.0]), np.array([[0.5]])
    model = make_model(A, B, [-1e6], [1e6])
    x0 = np.array([1.0, -0.5])
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    J_lqr = 0.5 * x0 @ P @ x0
    # s = 1: one input coefficient cannot meet the two initial conditions (7)
    with pytest.raises(ConfigError, match="rank deficient"):
        GFDGSolver(problem.build(model, problem.make_basis(1, 1.5), Q, R))
    costs = []
    for s in range(2, 11):
        qp = problem.build(model, problem.make_basis(s, 1.5), Q, R)
        d = problem.stage_data(qp, x0)
        r = GFDGSolver(qp, tol=1e-10).solve(d)
        assert r.status == "optimal"
        costs.append(problem.cost(qp, r.eta_x, r.eta_u, d))
    costs = np.array(costs)
    assert np.all(costs >= J_lqr * (1 - 1e-10))
    assert np.all(np.diff(costs) <= 1e-10 * J_lqr)
    assert costs[-1] - J_lqr <= 1e-3 * J_lqr
    assert costs[0] - J_lqr > 10 * (costs[-1] - J_lqr)


@pytest.mark.parametrize("max_iter", [1, 2, 5])
def test_bounds_hold_with_max_iter_small(qp, states, max_iter):
    s = GFDGSolver(qp, max_iter=max_iter)
    rng = np.random.default_rng(max_iter)
    for x0, _ in states[:60:3]:
        d = problem.stage_data(qp, x0 * rng.uniform(0.5, 3.0))
        r = s.solve(d, warm=rng.standard_normal(qp.Aeq.shape[0]) if max_iter == 2 else None)
        assert r.iterations <= max_iter
        assert np.all(np.isfinite(r.eta_x)) and np.all(np.isfinite(r.eta_u))
        assert problem.residuals(qp, r.eta_x, r.eta_u, d)["bounds"] <= 1e-12
        assert np.all(r.u0 >= qp.u_min) and np.all(r.u0 <= qp.u_max)


@pytest.mark.parametrize("backend", ["auto", "numpy"])
def test_infeasible_terminates_bounded(qp, backend):
    """x0 so far that no input in the box meets (6)-(7): non-optimal, bounded, finite."""
    s = GFDGSolver(qp, max_iter=300, backend=backend)
    ref = make_solver("cvxpy", qp)
    for f in (30.0, 1e3, 1e6):
        x0 = f * np.r_[1.0, -1.0, 1.0, np.zeros(9)]
        d = problem.stage_data(qp, x0)
        r = s.solve(d)
        assert r.status in ("infeasible", "max_iter")
        assert r.iterations <= 300
        assert np.all(np.isfinite(r.eta_u)) and np.all(np.isfinite(r.eta_x)) and np.all(np.isfinite(r.dual))
        assert problem.residuals(qp, r.eta_x, r.eta_u, d)["bounds"] <= 1e-9
        assert np.all(r.u0 >= qp.u_min) and np.all(r.u0 <= qp.u_max)
        # and a warm start from that dual stays bounded too
        r2 = s.solve(d, warm=s.shift_warm(r.dual, 0.01))
        assert r2.status != "optimal" and np.all(np.isfinite(r2.eta_u))
    assert ref.solve(problem.stage_data(qp, 30.0 * np.r_[1.0, -1.0, 1.0, np.zeros(9)])).status == "infeasible"


def test_non_finite_state_raises(qp, gfdg):
    x0 = np.zeros(qp.n)
    x0[3] = np.nan
    with pytest.raises(RunTimeFailure, match="not finite"):
        gfdg.solve(problem.stage_data(qp, x0))
    with pytest.raises(RunTimeFailure, match="not finite"):
        GFDGSolver(qp, backend="numpy").solve(problem.stage_data(qp, x0))


def test_tracking_data_with_reference_and_disturbance(qp, gfdg, ref):
    """Non-zero reference (shifted by (27)), offset x_b and disturbance eta_v of (41)."""
    rng = np.random.default_rng(5)
    S = basis.shift(qp.s, qp.basis.lam, 0.03)
    for _ in range(10):
        eur = 0.3 * rng.standard_normal(qp.m * qp.s)
        exr = -np.linalg.solve(qp.A_x, qp.B_u @ eur)
        ev = 0.05 * rng.standard_normal(qp.model.nv * qp.s)
        x_b = np.zeros(qp.n)
        x_b[:3] = rng.standard_normal(3)
        x0 = x_b + basis.evaluate(exr, 0.0, qp.s, qp.basis.lam) + 0.3 * _STATE_SCALE * rng.standard_normal(qp.n)
        d = problem.stage_data(qp, x0, x_b, basis.shift_coeffs(exr, S), basis.shift_coeffs(eur, S),
                               basis.shift_coeffs(ev, S))
        r = _solve_and_check(qp, gfdg, ref, d)
        if r is None:
            continue
        u0 = qp.U0 @ r.eta_u
        np.testing.assert_allclose(r.u0, np.clip(u0, qp.u_min, qp.u_max), atol=1e-12)


def test_non_diagonal_Q_and_gauss_radau(model):
    rng = np.random.default_rng(9)
    Z = rng.standard_normal((12, 12))
    Q = Q_PAPER + 2.0 * (Z @ Z.T) / 12
    for rule, Qm in (("gauss-laguerre", Q), ("gauss-radau", Q_PAPER)):
        qp = problem.build(model, problem.make_basis(5, 5.0, rule), Qm, R_PAPER)
        g, c = GFDGSolver(qp), make_solver("cvxpy", qp)
        for k in range(12):
            x0 = 10 ** rng.uniform(-1.5, 0) * _STATE_SCALE * rng.standard_normal(12)
            _solve_and_check(qp, g, c, problem.stage_data(qp, x0))


def test_daqp_and_osqp_references_agree(qp, states):
    pytest.importorskip("daqp")
    dq = make_solver("daqp", qp)
    osqp = make_solver("cvxpy", qp, method="osqp", tol=1e-8, max_iter=20000)
    for x0, r_ref in states[::20]:
        d = problem.stage_data(qp, x0)
        r = dq.solve(d)
        assert r.status == "optimal"
        _check_against(qp, r, r_ref, d, rel=1e-6)
        r2 = dq.solve(d, warm=dq.shift_warm(r.dual, 0.01))
        _check_against(qp, r2, r_ref, d, rel=1e-6)
        ro = osqp.solve(d)
        c, c_ref = problem.cost(qp, ro.eta_x, ro.eta_u, d), problem.cost(qp, r_ref.eta_x, r_ref.eta_u, d)
        assert abs(c - c_ref) <= 1e-3 * c_ref  # OSQP is a first-order method: looser


def test_gfdg_rejects_what_it_cannot_solve(model):
    qp = problem.build(model, problem.make_basis(5, 5.0, [0.0, 0.1, 0.2, 0.4, 0.8]), Q_PAPER, R_PAPER)
    with pytest.raises(ConfigError, match="explicit constraint instants.*use solver 'cvxpy'"):
        GFDGSolver(qp)
    qp = problem.build(model, problem.make_basis(5, 5.0, [0.0, 0.3]), Q_PAPER, R_PAPER)
    with pytest.raises(ConfigError, match="2 constraint instants for s = 5.*use solver 'cvxpy'"):
        make_solver("gfdg", qp)
    # cvxpy handles these
    r = make_solver("cvxpy", qp).solve(problem.stage_data(qp, 0.1 * np.ones(12)))
    assert r.status == "optimal"
    R = R_PAPER + 1e-4 * (np.ones((9, 9)) - np.eye(9))
    qp = problem.build(model, problem.make_basis(5, 5.0), Q_PAPER, R)
    with pytest.raises(ConfigError, match="non-diagonal R"):
        GFDGSolver(qp)
    qp = problem.build(model, problem.make_basis(5, 5.0), Q_PAPER, R_PAPER)
    for bad in (dict(tol=0.0), dict(tol=float("nan")), dict(max_iter=0), dict(warm="later"),
                dict(backend="gpu")):
        with pytest.raises(ConfigError):
            GFDGSolver(qp, **bad)


def test_registry(qp, monkeypatch):
    with pytest.raises(ConfigError, match="unknown name 'ipopt'; choose one of gfdg, cvxpy, daqp"):
        make_solver("ipopt", qp)
    monkeypatch.setitem(sys.modules, "daqp", None)
    with pytest.raises(ConfigError, match="daqp package is not installed"):
        make_solver("daqp", qp)


def test_stage_data_checks(qp, gfdg):
    d = problem.stage_data(qp, 0.1 * np.ones(qp.n))
    bad = problem.StageData(d.b_dyn, d.b_0[:-1], d.lb, d.ub, d.eta_x_ref, d.eta_u_ref)
    for s in (gfdg, GFDGSolver(qp, backend="numpy")):
        with pytest.raises(ConfigError, match="do not match this problem"):
            s.solve(bad)
        with pytest.raises(ConfigError, match="warm start of shape"):
            s.solve(d, warm=np.zeros(3))
    # other dtypes and layouts are converted, not compiled anew
    r0 = gfdg.solve(d)
    lb2 = np.repeat(d.lb, 2)[::2]
    lb2.flags.writeable = False
    odd = problem.StageData(d.b_dyn, np.asarray(d.b_0, dtype=np.float32), lb2, d.ub,
                            d.eta_x_ref, d.eta_u_ref)
    r1 = gfdg.solve(odd, warm=r0.dual)
    assert r1.status == "optimal"
    np.testing.assert_allclose(r1.u0, r0.u0, atol=1e-5)


@pytest.mark.parametrize("backend", ["auto", "numpy"])
def test_gfdg_phase_alone_converges(qp, states, backend):
    """The fallback (plain GFDG with momentum and restart, no active-set finish) reaches the
    tolerance too, only in hundreds of iterations instead of tens."""
    s = GFDGSolver(qp, max_active_set=0, max_iter=50000, backend=backend)
    for x0, r_ref in states[:100:25] + states[100::50]:
        d = problem.stage_data(qp, x0)
        r = s.solve(d)
        assert r.status == "optimal"
        _check_against(qp, r, r_ref, d)


def test_random_small_systems_match_cvxpy():
    """Random (A, B), boxes, weights, rules and references: GFDG agrees with cvxpy
    wherever cvxpy reports optimal, and never leaves the box."""
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(15):
        n, m, s = int(rng.integers(2, 6)), int(rng.integers(1, 4)), int(rng.integers(2, 6))
        A = rng.standard_normal((n, n))
        B = rng.standard_normal((n, m))
        um = rng.uniform(0.2, 3.0, m)
        model = make_model(A, B, -um * rng.uniform(0.3, 1.0, m), um)
        Q, R = np.diag(10 ** rng.uniform(-1, 2, n)), np.diag(10 ** rng.uniform(-3, 0, m))
        rule = ("gauss-laguerre", "gauss-radau")[int(rng.integers(2))]
        try:
            qp = problem.build(model, problem.make_basis(s, float(rng.uniform(1, 8)), rule), Q, R)
            g = GFDGSolver(qp)
        except ConfigError:
            continue  # eigenvalue at -lambda, or m s < n
        c = make_solver("cvxpy", qp)
        warm = None
        for _ in range(4):
            eur = 0.3 * rng.standard_normal(m * s)
            exr = -np.linalg.solve(qp.A_x, qp.B_u @ eur)
            d = problem.stage_data(qp, 10 ** rng.uniform(-2, 0.5) * rng.standard_normal(n),
                                   eta_x_ref=exr, eta_u_ref=eur)
            r = g.solve(d, warm=warm)
            warm = r.dual
            assert problem.residuals(qp, r.eta_x, r.eta_u, d)["bounds"] <= 1e-9
            r_ref = c.solve(d)
            if r_ref.status == "optimal":
                assert r.status == "optimal"
                _check_against(qp, r, r_ref, d)
                checked += 1
    assert checked >= 20
