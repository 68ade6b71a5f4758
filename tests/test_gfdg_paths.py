"""GFDG's rarely taken paths, checked against the mathematics (issue 13, fourth mutation round).

The problem is the 2-state, 1-input stage QP of ``test_mutants_gfdg.py`` (s = 4): 12 unknowns
(eta_x', w'), 10 equalities (6)-(7), so the equalities leave 2 degrees of freedom and at most
two of the four bounds on w' can be active and linearly independent. A third bound that wants
to be active is linearly dependent on the equalities and the working set: that is where
Goldfarb and Idnani's method takes a pure dual step (dropping a bound whose multiplier reaches
zero first) or, when no bound can make way, certifies that (28) has no solution.

Each test runs the numpy kernel (``backend="numpy"``), the loop kernel as plain Python (the
source numba compiles, with its helpers: what mutation testing can reach) and, when numba is
installed, the compiled kernel. What is checked, independently of gfdg.py:

* the KKT point of the active set, solved here as one linear system from ``qp.Aeq``, ``qp.Hx``,
  ``qp.hw`` (problem.py), with bound multipliers of the right sign, and cvxpy's primal and dual;
* feasibility of (28) by a linear program (scipy's HiGHS): "infeasible" exactly when the LP
  has no feasible point;
* the refinement passes on an ill-conditioned problem: the residual before and after each
  pass (recorded at the solver's stopping test), against the tolerance;
* after a budget-cut active-set phase, the returned dual is the multiplier of the
  equality-constrained QP of the working set, solved here;
* huge data: the docstring's promises (w' in the box, u0 clipped, no "optimal" without the
  tests) hold also when the iteration overflows.
"""

from __future__ import annotations

import warnings

import cvxpy as cp
import numpy as np
import pytest
from scipy.optimize import linprog

from lmpc_cli import problem
from lmpc_cli.solvers import gfdg
from tests.helpers import loop_kernel_as_python, two_state_model

PATHS = ["numpy", "loops"] + (["numba"] if gfdg.HAVE_NUMBA else [])

#: per basis size s, states whose solution (m s - n active bounds) is reached through a bound
#: dependent on the others and the equalities (found by scanning a grid; the test asserts that
#: the dependent step is taken): s = 4, two degrees of freedom, a third bound; s = 3, one
#: degree of freedom, a second bound (the dual step drops the first)
DEPENDENT_STATES = {4: [[-1.0, -0.9], [1.2, 0.3], [1.4, 0.3], [1.4, 0.6], [1.6, 0.6], [1.6, 0.9],
                        [1.6, 1.2]],
                    3: [[1.4, -0.7], [1.45, -0.6], [1.5, -0.7]]}


def _qp(Q=(5.0, 1.0), R=0.3, s=4):
    return problem.build(two_state_model(), problem.make_basis(s, 3.0), np.diag(Q), [[R]])


def _solver(monkeypatch, qp, path, **kw):
    """A solver running the numpy kernel, the loop kernel as plain Python, or the compiled one."""
    if path == "numba":
        return gfdg.GFDGSolver(qp, backend="numba", **kw)
    s = gfdg.GFDGSolver(qp, backend="numpy", **kw)
    return loop_kernel_as_python(monkeypatch, s) if path == "loops" else s


def _dependent_counter(monkeypatch, path):
    """A list that gets one entry per failed factorization (a bound found linearly dependent)
    in the numpy or loop kernel; None for the compiled kernel (not observable)."""
    events = []
    if path == "numpy":
        chol = gfdg._chol

        def wrapped(S, h):
            ok, Lc = chol(S, h)
            if not ok:
                events.append(S.shape[0])
            return ok, Lc
        monkeypatch.setattr(gfdg, "_chol", wrapped)
    elif path == "loops":
        rows = gfdg._chol_rows

        def wrapped(Lc, k0, k, G, hw, W):
            kf = rows(Lc, k0, k, G, hw, W)
            if kf < k:
                events.append(k)
            return kf
        monkeypatch.setattr(gfdg, "_chol_rows", wrapped)
    else:
        return None
    return events


def _b(d):
    return np.concatenate((d.b_dyn, d.b_0))


def _w(qp, r, d):
    """w' of a result: eta_u = F^{-1} w' + eta_u_ref."""
    return np.linalg.solve(qp.Finv, r.eta_u - d.eta_u_ref)


def _eqp(qp, d, fixed, values):
    """min 1/2 z^T H z s.t. A_eq z = b, w'_fixed = values: (eta_x', w', y, nu) by one KKT solve."""
    nx = qp.n * qp.s
    H = np.diag(np.concatenate((np.zeros(nx), qp.hw)))
    H[:nx, :nx] = qp.Hx
    Aeq = qp.Aeq
    E = np.zeros((len(fixed), H.shape[0]))
    E[np.arange(len(fixed)), nx + np.asarray(fixed, int)] = 1.0
    C = np.vstack((Aeq, E))
    K = np.block([[H, C.T], [C, np.zeros((C.shape[0], C.shape[0]))]])
    sol = np.linalg.solve(K, np.concatenate((np.zeros(H.shape[0]), _b(d), values)))
    z, lam = sol[:H.shape[0]], sol[H.shape[0]:]
    return z[:nx], z[nx:], lam[:Aeq.shape[0]], lam[Aeq.shape[0]:]


def _cvxpy(qp, d):
    nx = qp.n * qp.s
    ex, w = cp.Variable(nx), cp.Variable(qp.m * qp.s)
    eq = qp.Aeq[:, :nx] @ ex + qp.Aeq[:, nx:] @ w == _b(d)
    prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(ex, qp.Hx) + 0.5 * cp.sum(cp.multiply(qp.hw, w ** 2))),
                      [eq, w >= d.lb, w <= d.ub])
    prob.solve(solver=cp.CLARABEL)
    return prob.status, ex.value, w.value, eq.dual_value


def _exact_kkt(qp, d, w_cvx):
    """The KKT point of the active set that cvxpy's solution shows, solved exactly, with its
    optimality certificate checked: w' in the box, bound multipliers of the right sign."""
    span = d.ub - d.lb
    at_lo = np.flatnonzero(np.abs(w_cvx - d.lb) <= 1e-6 * span)
    at_hi = np.flatnonzero(np.abs(w_cvx - d.ub) <= 1e-6 * span)
    fixed = np.concatenate((at_lo, at_hi))
    ex, w, y, nu = _eqp(qp, d, fixed, np.concatenate((d.lb[at_lo], d.ub[at_hi])))
    assert np.all(w >= d.lb - 1e-12) and np.all(w <= d.ub + 1e-12)
    # L = f + y^T (A_eq z - b) + nu^T (w_A - v_A): nu_i = -(dL/dw_i of the rest) must push into the box
    assert np.all(nu[:at_lo.size] <= 1e-9) and np.all(nu[at_lo.size:] >= -1e-9)
    return ex, w, y, fixed


def _feasible(qp, d):
    """Whether A_eq z = b, lb <= w' <= ub has a point (an LP with a zero objective)."""
    nx = qp.n * qp.s
    bounds = [(None, None)] * nx + list(zip(d.lb, d.ub))
    r = linprog(np.zeros(qp.Aeq.shape[1]), A_eq=qp.Aeq, b_eq=_b(d), bounds=bounds, method="highs")
    assert r.status in (0, 2)
    return r.status == 0


def _promises(qp, r, d, solver):
    """What the docstring promises whatever the status: w' in [l, u], u0 = clip(U0 eta_u)."""
    w = _w(qp, r, d)
    assert np.all(np.isfinite(r.eta_u))
    span = d.ub - d.lb
    assert np.all(w >= d.lb - 1e-9 * span) and np.all(w <= d.ub + 1e-9 * span)
    assert np.all(r.u0 >= qp.u_min) and np.all(r.u0 <= qp.u_max)
    assert 1 <= r.iterations <= solver.max_iter


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("s_basis", [4, 3])
def test_dependent_bound_takes_the_dual_step_to_the_kkt_point(monkeypatch, path, s_basis):
    qp = _qp(s=s_basis)
    dof = qp.Aeq.shape[1] - qp.Aeq.shape[0]    # m s - n
    ref = gfdg.GFDGSolver(qp, backend="numpy")
    events = _dependent_counter(monkeypatch, path)
    s = _solver(monkeypatch, qp, path)
    for x0 in DEPENDENT_STATES[s_basis]:
        d = problem.stage_data(qp, np.array(x0))
        status, ex_c, w_c, y_c = _cvxpy(qp, d)
        assert status == "optimal"
        ex, w, y, fixed = _exact_kkt(qp, d, w_c)
        assert fixed.size == dof        # as many active bounds as degrees of freedom
        n0 = None if events is None else len(events)
        r = s.solve(d)
        if events is not None:
            assert len(events) == n0 + 1  # one dependent bound, one pure dual step
        assert r.status == "optimal"
        np.testing.assert_allclose(_w(qp, r, d), w, atol=1e-8)
        np.testing.assert_allclose(r.eta_x - d.eta_x_ref, ex, atol=1e-8 * max(1.0, np.abs(ex).max()))
        np.testing.assert_allclose(r.dual, y, atol=1e-7 * max(1.0, np.abs(y).max()))
        np.testing.assert_allclose(r.dual, y_c, atol=1e-5 * max(1.0, np.abs(y).max()))
        np.testing.assert_allclose(r.u0, np.clip(qp.U0 @ r.eta_u, qp.u_min, qp.u_max), atol=1e-12)
        assert r.residual <= 1e-6 * max(1.0, np.abs(_b(d)).max())
        # the same algorithm in each kernel: the same count of equality-constrained solves
        assert r.iterations == ref.solve(d).iterations
        # warm from its own dual: the working set of two bounds is right, one solve
        r2 = s.solve(d, warm=r.dual)
        assert r2.status == "optimal" and r2.iterations == 1
        np.testing.assert_allclose(r2.dual, y, atol=1e-7 * max(1.0, np.abs(y).max()))


@pytest.mark.parametrize("path", PATHS)
def test_infeasible_exactly_when_the_constraints_have_no_point(monkeypatch, path):
    qp = _qp()
    ref = gfdg.GFDGSolver(qp, backend="numpy")
    events = _dependent_counter(monkeypatch, path)
    s = _solver(monkeypatch, qp, path)
    kinds = set()
    n_inf = 0
    grid = [[a, v] for a in np.linspace(-2.0, 2.0, 9) for v in np.linspace(-3.0, 3.0, 7)]
    for x0 in grid + [[4.0, -4.0], [-6.0, 1.0], [10.0, 3.0]]:
        d = problem.stage_data(qp, np.array(x0))
        n0 = None if events is None else len(events)
        r = s.solve(d)
        n_dep = None if events is None else len(events) - n0
        _promises(qp, r, d, s)
        feas = _feasible(qp, d)
        assert (r.status == "infeasible") == (not feas), x0
        assert r.status in ("optimal", "infeasible")
        assert r.iterations == ref.solve(d).iterations
        if not feas:
            n_inf += 1
            # the equalities cannot be met in the box: the residual says so
            assert r.residual > 1e-6 * max(1.0, np.abs(_b(d)).max())
            if events is not None:
                assert n_dep >= 1           # the certificate is a dependent bound
                kinds.add(n_dep)
    assert n_inf >= 20
    if events is not None:
        # certificates right away and after a pure dual step that dropped a bound
        assert kinds == {1, 2}


@pytest.mark.parametrize("path", PATHS)
def test_no_freedom_left_unique_point_or_certificate_at_the_first_bound(monkeypatch, path):
    """s = 2: m s = n, A_eq is square and (6)-(7) fix z. The solution is that z when its w' lies
    in the box (no bound active, y from stationarity H z + A_eq^T y = 0), and otherwise (28) has
    no solution: the first bound added is dependent on the equalities alone, and the
    certificate comes after the unconstrained solve and that one attempt (2 iterations)."""
    qp = _qp(s=2)
    assert qp.Aeq.shape[0] == qp.Aeq.shape[1]
    events = _dependent_counter(monkeypatch, path)
    s = _solver(monkeypatch, qp, path)
    nx = qp.n * qp.s
    H = np.zeros((qp.Aeq.shape[1],) * 2)
    H[:nx, :nx] = qp.Hx
    H[nx:, nx:] = np.diag(qp.hw)
    n_opt = n_inf = 0
    for x0 in [[a, v] for a in np.linspace(-0.5, 0.5, 5) for v in np.linspace(-1.0, 1.0, 5)]:
        d = problem.stage_data(qp, np.array(x0))
        z = np.linalg.solve(qp.Aeq, _b(d))
        inside = np.all(z[nx:] >= d.lb) and np.all(z[nx:] <= d.ub)
        n0 = None if events is None else len(events)
        r = s.solve(d)
        _promises(qp, r, d, s)
        if inside:
            n_opt += 1
            assert r.status == "optimal"
            np.testing.assert_allclose(_w(qp, r, d), z[nx:], atol=1e-9)
            np.testing.assert_allclose(r.eta_x - d.eta_x_ref, z[:nx], atol=1e-9)
            y = np.linalg.solve(qp.Aeq.T, -H @ z)
            np.testing.assert_allclose(r.dual, y, atol=1e-8 * max(1.0, np.abs(y).max()))
        else:
            n_inf += 1
            assert r.status == "infeasible" and r.iterations == 2
            if events is not None:
                assert events[n0:] == [1]
    assert n_opt >= 1 and n_inf >= 10


@pytest.mark.parametrize("path", PATHS)
def test_certificate_for_a_box_narrowed_off_the_feasible_set(monkeypatch, path):
    """Boxes of width 1e-3 at three instants around a value the 2-D feasible set of w' does not
    reach: the LP finds no point, and the certificate comes from a dependent bound."""
    qp = _qp()
    events = _dependent_counter(monkeypatch, path)
    s = _solver(monkeypatch, qp, path)
    d = problem.stage_data(qp, np.array([1.0, 0.5]))
    # the feasible set of w' is a 2-D affine set; fix its values at three instants by narrow
    # boxes around a point that is not on it
    lb, ub = d.lb.copy(), d.ub.copy()
    lb[:3], ub[:3] = 0.2, 0.2 + 1e-3
    d2 = problem.StageData(d.b_dyn, d.b_0, lb, ub, d.eta_x_ref, d.eta_u_ref)
    feas = _feasible(qp, d2)
    r = s.solve(d2)
    _promises(qp, r, d2, s)
    assert not feas and r.status == "infeasible"
    if events is not None:
        assert len(events) >= 1


REFINE_QP = dict(Q=(1e6, 1e-4), R=1e-5)   # cond(L) large: the exact working-set solve misses tol


@pytest.mark.parametrize("path", [p for p in PATHS if p != "numba"])
@pytest.mark.parametrize("x0, tol, passes", [([0.2, -0.1], 1e-6, 1), ([-0.5, -0.5], 1e-6, 1),
                                             ([-0.5, -0.5], 1e-13, 2), ([0.8, 0.3], 1e-13, 2)])
def test_refinement_passes_bring_the_residual_below_tol(monkeypatch, path, x0, tol, passes):
    """Iterative refinement on the working set: each pass solves the working set's EQP for the
    residual -(A_eq z - b); the residual falls by orders of magnitude per pass, and the passes
    stop at the first that meets the tolerance (at most two)."""
    qp = _qp(**REFINE_QP)
    seen = []
    final_code = gfdg._final_code

    def rec(code, res, gap, f, tol_, bnorm):
        out = final_code(code, res, gap, f, tol_, bnorm)
        seen.append((res, gap, f, bnorm, out))
        return out
    monkeypatch.setattr(gfdg, "_final_code", rec)
    s = _solver(monkeypatch, qp, path, tol=tol)
    d = problem.stage_data(qp, np.array(x0))
    r = s.solve(d)
    # the checks: the exact solution of W, one per pass, then the status (the last one again)
    assert len(seen) == passes + 2
    assert seen[-1][:4] == seen[-2][:4]
    res = [t[0] for t in seen[:-1]]
    bnorm = seen[0][3]
    assert bnorm == max(1.0, np.abs(_b(d)).max())
    assert res[0] > tol * bnorm                       # the exact solve of W misses tol
    for a, b_ in zip(res, res[1:]):
        assert b_ <= 1e-4 * a                         # each pass gains orders of magnitude
    assert all(t[4] != gfdg._OPTIMAL for t in seen[:-2])
    assert seen[-2][4] == gfdg._OPTIMAL and r.status == "optimal"
    assert r.residual == res[-1]
    # the point is the KKT point (its residual recomputed here, independently of the kernel)
    nx = qp.n * qp.s
    z = np.concatenate((r.eta_x - d.eta_x_ref, _w(qp, r, d)))
    assert np.max(np.abs(qp.Aeq @ z - _b(d))) <= 10 * tol * bnorm
    _refined_is_the_kkt_point(qp, d, r)


@pytest.mark.parametrize("path", [p for p in PATHS if p != "numba"])
@pytest.mark.parametrize("x0", [[0.3, -0.2], [1.0, 1.0], [0.5, 0.5]])
def test_no_refinement_pass_when_the_exact_solution_meets_tol(monkeypatch, path, x0):
    """The well-conditioned 2-state problem: the working set's exact solution meets the
    tolerance, so it is checked once and returned as it is, with no refinement pass (two
    checks: the exact solution of W and the status). Before finding 4 was mended the numpy
    kernel returned its working set only when it met the q-space test; now it always does,
    and the wrapper must not refine a point that is already optimal."""
    qp = _qp()
    seen = []
    final_code = gfdg._final_code

    def rec(code, res, gap, f, tol_, bnorm):
        out = final_code(code, res, gap, f, tol_, bnorm)
        seen.append(out)
        return out
    monkeypatch.setattr(gfdg, "_final_code", rec)
    s = _solver(monkeypatch, qp, path)
    d = problem.stage_data(qp, np.array(x0))
    r = s.solve(d)
    assert r.status == "optimal"
    assert seen == [gfdg._OPTIMAL, gfdg._OPTIMAL]
    if x0 == [1.0, 1.0]:
        _, w_c, _ = _cvxpy(qp, d)[1:]
        assert np.any(np.abs(w_c - d.lb) < 1e-6) or np.any(np.abs(w_c - d.ub) < 1e-6)  # a bound active


def _refined_is_the_kkt_point(qp, d, r):
    """The refined point against the KKT point solved here: without refinement its dual is off
    by ~1e-7 relative and w' by ~1e-6 on this problem; refined, by ~1e-13 and ~1e-14."""
    status, ex_c, w_c, y_c = _cvxpy(qp, d)
    ex, w, y, fixed = _exact_kkt(qp, d, w_c)
    np.testing.assert_allclose(_w(qp, r, d), w, atol=1e-10)
    np.testing.assert_allclose(r.eta_x - d.eta_x_ref, ex, atol=1e-10 * max(1.0, np.abs(ex).max()))
    np.testing.assert_allclose(r.dual, y, atol=1e-11 * np.abs(y).max())


#: states of a grid on REFINE_QP (finding 4's x0 = (1.0, 0.5) of docs/testing.md among them),
#: and those of the grid with a point (LP) that every kernel certifies "infeasible" (finding 3)
_ILL_GRID = [[a, b] for a in (-1.0, -0.5, 0.0, 0.5, 1.0) for b in (-1.0, -0.5, 0.5, 1.0)]
FALSE_CERTIFICATES = [[-1.0, -1.0], [-1.0, -0.5], [1.0, -1.0], [1.0, -0.5]]
ILL_STATES = [x for x in _ILL_GRID if x not in FALSE_CERTIFICATES]


@pytest.mark.parametrize("path", PATHS)
def test_an_ill_conditioned_working_set_is_refined_in_every_kernel(monkeypatch, path):
    """REFINE_QP (cond(L) large), tol 1e-6, a grid of states: wherever (28) has a point (LP),
    every kernel returns "optimal" and the KKT point solved here (cvxpy's active set). Before
    finding 4 was mended, the loop kernel (compiled or not) tested the working set's exact
    solution in the q coordinates first, where rounding alone can miss tol; it then polished
    with GFDG, which stopped on its q-space test at a worse point (x0 = (1.0, 0.5): residual
    6e-5, "max_iter" after 6 iterations, where the numpy kernel, whose sorted working set
    rounds differently, passed that test and refined to 4.6e-11; the numpy kernel failed the
    same way at x0 = (0.5, 1.0))."""
    qp = _qp(**REFINE_QP)
    s = _solver(monkeypatch, qp, path, tol=1e-6)
    n = 0
    for x0 in ILL_STATES:
        d = problem.stage_data(qp, np.array(x0))
        if not _feasible(qp, d):
            continue
        r = s.solve(d)
        assert r.status == "optimal", x0
        bnorm = max(1.0, np.abs(_b(d)).max())
        z = np.concatenate((r.eta_x - d.eta_x_ref, _w(qp, r, d)))
        assert np.max(np.abs(qp.Aeq @ z - _b(d))) <= 1e-6 * bnorm      # recomputed here
        # the KKT point of cvxpy's active set: to rounding for most states (measured 1e-11 of
        # the box), to the tolerance (1e-6 of the box) where the result stopped as soon as it
        # met tol (two states, residuals 5e-7 and 7e-7: w' off by 3.1e-7 and 6.5e-7; the box
        # is 2.5 wide)
        _, w, _, _ = _exact_kkt(qp, d, _cvxpy(qp, d)[2])
        assert np.max(np.abs(_w(qp, r, d) - w)) <= 1e-6 * np.max(d.ub - d.lb), x0
        n += 1
    assert n >= 10


@pytest.mark.xfail(strict=True, reason="finding 3 of docs/testing.md: the pivot test of a bound's "
                   "dependence is relative to h_i and counts a bound dependent under extreme weights")
@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("x0", FALSE_CERTIFICATES)
def test_no_false_certificate_under_extreme_weights(monkeypatch, path, x0):
    """REFINE_QP: states where (28) has a point (LP; cvxpy solves it) but the kernels certify
    "infeasible": the result must be cvxpy's optimum. Expected to fail until finding 3 is
    mended (feasibility depends on A_eq and the box only, not on Q and R)."""
    qp = _qp(**REFINE_QP)
    s = _solver(monkeypatch, qp, path, tol=1e-6)
    d = problem.stage_data(qp, np.array(x0))
    assert _feasible(qp, d) and _cvxpy(qp, d)[0] == "optimal"
    r = s.solve(d)
    assert r.status == "optimal"
    _refined_is_the_kkt_point(qp, d, r)


@pytest.mark.parametrize("path", [p for p in PATHS if p != "numba"])
def test_refinement_with_a_dense_state_weight(monkeypatch, path):
    """The same with a non-diagonal Q (the cost of each pass through the dense H_x)."""
    qp = problem.build(two_state_model(), problem.make_basis(4, 3.0), np.array([[1e6, 1.0], [1.0, 1e-4]]),
                       [[1e-5]])
    seen = []
    final_code = gfdg._final_code

    def rec(code, res, gap, f, tol_, bnorm):
        out = final_code(code, res, gap, f, tol_, bnorm)
        seen.append((res, f, out))
        return out
    monkeypatch.setattr(gfdg, "_final_code", rec)
    s = _solver(monkeypatch, qp, path, tol=1e-13)
    assert not s._hx_is_diag
    n_refined = 0
    for x0 in ([-0.5, -0.5], [0.8, 0.3], [0.2, -0.1]):
        seen.clear()
        d = problem.stage_data(qp, np.array(x0))
        r = s.solve(d)
        if len(seen) < 3:
            continue
        n_refined += 1
        assert r.status == "optimal"
        ex = r.eta_x - d.eta_x_ref
        w = _w(qp, r, d)
        f = 0.5 * (ex @ qp.Hx @ ex + w @ (qp.hw * w))
        np.testing.assert_allclose(seen[-1][1], f, rtol=1e-9)   # the cost with the dense H_x
        _refined_is_the_kkt_point(qp, d, r)
    assert n_refined >= 1


@pytest.mark.parametrize("path", [p for p in PATHS if p != "numba"])
def test_refinement_is_at_most_two_passes(monkeypatch, path):
    """A tolerance below rounding (1e-17): the exact solution of W and two passes miss it, then
    the status says so ("max_iter"); the second pass still does not make the residual worse."""
    qp = _qp(**REFINE_QP)
    seen = []
    final_code = gfdg._final_code

    def rec(code, res, gap, f, tol_, bnorm):
        out = final_code(code, res, gap, f, tol_, bnorm)
        seen.append((res, out))
        return out
    monkeypatch.setattr(gfdg, "_final_code", rec)
    d = problem.stage_data(qp, np.array([-0.5, -0.5]))
    runs = 0
    for tol in (1e-15, 3e-16, 1e-16):
        seen.clear()
        r = _solver(monkeypatch, qp, path, tol=tol).solve(d)
        res = [t[0] for t in seen]
        if len(seen) == 1 or seen[-1][1] == gfdg._OPTIMAL:  # no refinement, or it met tol
            assert len(seen) <= 4
            continue
        runs += 1
        assert len(seen) == 4 and all(t[1] != gfdg._OPTIMAL for t in seen)
        assert res[1] <= 1e-4 * res[0] and res[2] <= max(res[1], 1e-15)
        assert r.status == "max_iter"
    assert runs >= 1


@pytest.mark.parametrize("path", PATHS)
def test_budget_cut_active_set_returns_the_eqp_of_its_working_set(monkeypatch, path):
    """Cold, one active-set solve allowed, no GFDG step left (max_iter = 2): the result is the
    equality-constrained QP with the most violated bound of the unconstrained solution fixed
    at that bound, solved here, and its status is max_iter."""
    qp = _qp()
    s = _solver(monkeypatch, qp, path, max_iter=2, max_active_set=1)
    n_checked = 0
    for x0 in ([0.5, 0.0], [1.0, 0.5], [0.8, 0.3], [-1.0, -0.9], [1.4, 0.3]):
        d = problem.stage_data(qp, np.array(x0))
        ex0, w0, y0, _ = _eqp(qp, d, [], np.zeros(0))
        viol = np.maximum(w0 - d.ub, d.lb - w0) / (d.ub - d.lb)
        if viol.max() <= 0:
            continue
        j = int(np.argmax(viol))
        ex, w, y, _ = _eqp(qp, d, [j], np.array([d.ub[j] if w0[j] > d.ub[j] else d.lb[j]]))
        r = s.solve(d)
        assert r.iterations == 2
        assert r.status == ("optimal" if np.all((w >= d.lb - 1e-9) & (w <= d.ub + 1e-9)) else "max_iter")
        np.testing.assert_allclose(r.dual, y, atol=1e-8 * max(1.0, np.abs(y).max()))
        np.testing.assert_allclose(r.eta_x - d.eta_x_ref, ex, atol=1e-8 * max(1.0, np.abs(ex).max()))
        # w' is the primal point of that dual: clip(-(A_w^T y) / h_w) off the bound, the bound on it
        nx = qp.n * qp.s
        wr = _w(qp, r, d)
        off = np.arange(w.size) != j
        np.testing.assert_allclose(wr[off], np.clip(-(qp.Aeq[:, nx:].T @ y) / qp.hw, d.lb, d.ub)[off],
                                   atol=1e-8)
        _promises(qp, r, d, s)
        n_checked += 1
    assert n_checked >= 4


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("max_as", [0, None])
@pytest.mark.parametrize("scale", [1e306, 1e307, 1e308])
def test_overflow_keeps_the_box_and_the_status(monkeypatch, path, max_as, scale):
    """Finite but huge data (b of 1e306-1e308), with the plain gradient phase alone and with the
    active-set phase: the products overflow. Whatever happens, no exception, w' is in the box,
    u0 is clipped, eta_u is finite, and the status is not "optimal" (the bounds are O(1), so
    (28) has no solution): "infeasible" with the active-set phase (its certificate), "max_iter"
    without (the gradient phase cannot certify). The residual reported is ||A_eq z - b||_inf
    recomputed here from the returned point, NaN where that is NaN (findings 1 and 2 of
    docs/testing.md: the loop kernel returned a NaN w' after a certificate, and reported a NaN
    residual as 0, since Python's, numba's and C's max(0.0, nan) is 0.0)."""
    qp = _qp()
    s = _solver(monkeypatch, qp, path, max_active_set=max_as, max_iter=50)
    n_nan = 0
    for x0 in ([0.3, -0.2], [1.0, 1.0], [-1.0, 0.5]):
        d = problem.stage_data(qp, np.array(x0))
        for d2 in (problem.StageData(d.b_dyn, d.b_0 * scale, d.lb, d.ub, d.eta_x_ref, d.eta_u_ref),
                   problem.StageData(d.b_dyn * scale, d.b_0 * scale, d.lb, d.ub, d.eta_x_ref,
                                     d.eta_u_ref)):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                r = s.solve(d2)
            assert r.status == ("max_iter" if max_as == 0 else "infeasible")
            _promises(qp, r, d2, s)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                z = np.concatenate((r.eta_x - d2.eta_x_ref, _w(qp, r, d2)))
                res = np.max(np.abs(qp.Aeq @ z - _b(d2)))
            np.testing.assert_allclose(r.residual, res, rtol=1e-9)   # NaN only where NaN
            n_nan += np.isnan(res)
    if scale == 1e308:
        assert n_nan >= 2   # the overflow reaches the residual (both phase settings)


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("x_dir", [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.5]])
def test_a_bound_violated_by_1e7_of_its_range_is_made_active(monkeypatch, path, x_dir):
    """The state scaled so that the unconstrained solution passes one bound by 1e-7 of the box
    (above the active-set threshold 1e-3 tol, below tol): the result is the KKT point with that
    bound active (solved here), not the clipped unconstrained point, which differs by ~1e-7."""
    qp = _qp()
    s = _solver(monkeypatch, qp, path)
    d1 = problem.stage_data(qp, np.array(x_dir))
    _, w1, _, _ = _eqp(qp, d1, [], np.zeros(0))     # linear in x0 (no references)
    ratio = np.maximum(w1 / d1.ub, w1 / d1.lb)
    j = int(np.argmax(ratio))
    bound = d1.ub[j] if w1[j] > 0 else d1.lb[j]
    alpha = (bound + np.sign(bound) * 1e-7 * (d1.ub[j] - d1.lb[j])) / w1[j]
    d = problem.stage_data(qp, alpha * np.array(x_dir))
    ex0, w0, _, _ = _eqp(qp, d, [], np.zeros(0))
    assert np.sum((w0 > d.ub) | (w0 < d.lb)) == 1
    ex, w, y, nu = _eqp(qp, d, [j], np.array([bound]))
    assert np.all(w >= d.lb) and np.all(w <= d.ub) and nu[0] * np.sign(bound) >= 0
    r = s.solve(d)
    assert r.status == "optimal" and r.iterations == 2   # the unconstrained solve, one addition
    np.testing.assert_allclose(_w(qp, r, d), w, atol=1e-12)
    np.testing.assert_allclose(r.eta_x - d.eta_x_ref, ex, atol=1e-12)
    np.testing.assert_allclose(r.dual, y, atol=1e-11)
    assert np.max(np.abs(np.clip(w0, d.lb, d.ub) - w)) > 1e-9   # clipping would be seen
