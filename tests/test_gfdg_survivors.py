"""GFDG paths that the fourth mutation round left untested (issue 13, fifth round).

The problem and the three kernels are those of ``test_gfdg_paths.py`` (its helpers are reused):
the numpy kernel, the loop kernel as plain Python, and the compiled kernel when numba is
installed. What is checked is computed here, independently of gfdg.py:

* the loop kernel's non-finite fallback: data whose ``e = A_w^T L^{-1} b`` is finite but whose
  ``e / h_w`` overflows at two instants, so that the first gradient step gives infinite q and a
  NaN u (inf - inf in G q); the result is then the primal point of the dual y = -L^{-1} b;
* a partial primal step of the active-set phase (Goldfarb-Idnani: the added bound moved only
  part of the way to its target because a working-set multiplier reaches zero first), stopped
  by the iteration budget right after it: the result is the equality-constrained QP with the
  added bound at its intermediate value, the step length and that value solved here.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.optimize import linprog

from lmpc_cli import problem
from tests.test_gfdg_paths import PATHS, _b, _eqp, _promises, _qp, _solver, _w


def _overflowing_data(qp, solver):
    """Stage data with |b| <= 1e308 and |L^{-1} b| <= 1e308 (finite) that maximize the smaller
    of e_0 / h_w,0 and e_3 / h_w,3, e = A_w^T L^{-1} b, with |e_i / h_w,i| <= 1e307 at the
    other two instants (a linear program): both exceed the largest double, so the first
    gradient step's w_hat = e / h_w is +inf at instants 0 and 3 and finite at 1 and 2, where
    the box is widened to +-1e307 (the LP's bound is active there, so w_hat lies on that widened
    box up to rounding, within 1e-14 relative: w' there is w_hat or the bound next to it)."""
    d = problem.stage_data(qp, np.array([0.3, -0.2]))
    D = (solver.Aw.T @ solver.Linv) / qp.hw[:, None]
    nb = D.shape[1]
    A_ub = [np.r_[-D[0], 1.0], np.r_[-D[3], 1.0]]
    A_ub += [np.r_[sg * row, 0.0] for row in (10 * D[1], 10 * D[2], *solver.Linv) for sg in (1.0, -1.0)]
    b_ub = [0.0, 0.0] + [1.0] * (len(A_ub) - 2)
    lp = linprog(np.r_[np.zeros(nb), -1.0], A_ub=np.array(A_ub), b_ub=b_ub,
                 bounds=[(-1.0, 1.0)] * nb + [(0.0, None)], method="highs")
    assert lp.status == 0 and -lp.fun > 1.85   # 1.85e308 > the largest double
    b = lp.x[:nb] * 1e308
    nx = qp.n * qp.s
    lb, ub = d.lb.copy(), d.ub.copy()
    lb[1:3], ub[1:3] = -1e307, 1e307
    return problem.StageData(b[:nx], b[nx:], lb, ub, d.eta_x_ref, d.eta_u_ref), b


@pytest.mark.parametrize("path", PATHS)
def test_overflow_in_the_first_gradient_step_falls_back_to_the_dual_of_q_zero(monkeypatch, path):
    """b finite, c = L^{-1} b and e = A_w^T c finite, e / h_w infinite at instants 0 and 3: the
    gradient phase's first step makes q infinite and u NaN (products inf - inf). The loop
    kernel falls back to q = 0: the returned dual is y = -L^{-1} b and w' is the primal point of
    that y, clip(-(A_w^T y) / h_w), a corner of the box; the numpy kernel alike (its fallback
    returned clip(0) before finding 6 of docs/testing.md was mended)."""
    qp = _qp()
    s = _solver(monkeypatch, qp, path, max_active_set=0, max_iter=50)
    d, b = _overflowing_data(qp, s)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        y0 = -(s.Linv @ b)
        e = s.Aw.T @ (s.Linv @ b)
        wh = e / qp.hw
        assert np.all(np.isfinite(b)) and np.all(np.isfinite(y0)) and np.all(np.isfinite(e))
        assert np.array_equal(np.isinf(wh), [True, False, False, True])
        assert e[0] > 0 and e[3] > 0
        r = s.solve(d)
    assert r.status == "max_iter"
    assert np.all(np.isfinite(r.dual)) and np.all(np.isfinite(r.eta_x)) and np.all(np.isfinite(r.eta_u))
    assert np.all(r.u0 >= qp.u_min) and np.all(r.u0 <= qp.u_max)
    assert 1 <= r.iterations <= s.max_iter
    np.testing.assert_allclose(r.dual, y0, rtol=1e-12)
    nx = qp.n * qp.s
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        w_of_y = np.clip(-(qp.Aeq[:, nx:].T @ r.dual) / qp.hw, d.lb, d.ub)
    # w' = +inf clipped at instants 0 and 3, e / h_w (about 1e307, on the widened box up to
    # rounding) at 1 and 2;
    # compared through eta_u = F^{-1} w' + eta_u_ref (solving back for w' would lose the
    # O(1) entries beside the 1e307 ones)
    np.testing.assert_array_equal(w_of_y[[0, 3]], d.ub[[0, 3]])
    np.testing.assert_allclose(w_of_y[1:3], wh[1:3], rtol=1e-12)
    assert np.all(np.abs(w_of_y[1:3]) > 1e300) and np.all(np.abs(w_of_y[1:3]) <= 1e307)
    np.testing.assert_allclose(r.eta_u, qp.Finv @ w_of_y + d.eta_u_ref, rtol=1e-12,
                               atol=1e-12 * np.abs(qp.Finv).max() * 1e307)


def _violation(d, w):
    return np.maximum(w - d.ub, d.lb - w) / (d.ub - d.lb)


def _two_additions(qp, d):
    """Goldfarb-Idnani's first two additions from the unconstrained solution, computed here by
    equality-constrained QPs: j1 the most violated bound of the unconstrained point (a full
    step: nothing else is in the working set), j2 the most violated of the EQP with j1 at its
    bound. The multiplier of j1 (sign made >= 0 for the right side: +nu at an upper bound, -nu
    at a lower one) is affine in the value t of w'_j2 moved from its current value wh_j2 to its
    target; when it changes sign before t reaches the target, the step is partial, tau its
    zero crossing, and j1 leaves the working set with w'_j2 held at wh_j2 + tau (target - wh_j2).
    Returns (j1, j2, tau, that value); tau = None for a full step."""
    _, w0, _, _ = _eqp(qp, d, [], np.zeros(0))
    v0 = _violation(d, w0)
    j1 = int(np.argmax(v0))
    assert v0[j1] > 0
    side1 = 1.0 if w0[j1] > d.ub[j1] else -1.0
    t1 = d.ub[j1] if side1 > 0 else d.lb[j1]
    _, w1, _, nu1 = _eqp(qp, d, [j1], np.array([t1]))
    assert side1 * nu1[0] > 0
    v1 = _violation(d, w1)
    v1[j1] = -np.inf
    j2 = int(np.argmax(v1))
    assert v1[j2] > 0
    t2 = d.ub[j2] if w1[j2] > d.ub[j2] else d.lb[j2]
    m = [side1 * _eqp(qp, d, [j1, j2], np.array([t1, t]))[3][0] for t in (w1[j2], t2)]
    np.testing.assert_allclose(m[0], side1 * nu1[0], rtol=1e-9)   # t = wh_j2: j2 inactive
    if m[1] >= 0:
        return j1, j2, None, t2
    tau = m[0] / (m[0] - m[1])
    return j1, j2, tau, w1[j2] + tau * (t2 - w1[j2])


#: states whose second addition is a partial step (found on a grid with _two_additions); in
#: the last two the first bound's multiplier before the step is below 1 in w' units
#: (|nu| / h_w = 0.32 and 0.38), where the ratio max(m0, 0) / (m0 - m1) differs from
#: max(m0, 1) / (m0 - m1)
PARTIAL_STATES = [[-2.0, -0.9], [-1.8, -0.3], [-1.6, 0.0], [-1.4, -0.6], [1.2, -0.5], [-0.8, -0.1]]


@pytest.mark.parametrize("path", PATHS)
def test_budget_cut_right_after_a_partial_step(monkeypatch, path):
    """Cold, iteration budget 3: the unconstrained solve, the first addition (a full step) and
    the second addition, a partial step that drops the first bound. The result is the EQP with
    only the second bound fixed, at its intermediate value wh_j2 + tau (target - wh_j2), tau the
    zero crossing of the first bound's multiplier (all solved here): its dual and eta_x', and
    w' = clip(-(A_w^T y) / h_w) off that bound."""
    qp = _qp()
    nx = qp.n * qp.s
    s = _solver(monkeypatch, qp, path, max_iter=3)
    for x0 in PARTIAL_STATES:
        d = problem.stage_data(qp, np.array(x0))
        j1, j2, tau, val = _two_additions(qp, d)
        assert tau is not None and 0.05 < tau < 0.95
        ex, w, y, nu = _eqp(qp, d, [j2], np.array([val]))
        r = s.solve(d)
        assert r.status == "max_iter" and r.iterations == 3
        np.testing.assert_allclose(r.dual, y, atol=1e-9 * max(1.0, np.abs(y).max()))
        np.testing.assert_allclose(r.eta_x - d.eta_x_ref, ex, atol=1e-9 * max(1.0, np.abs(ex).max()))
        off = np.arange(w.size) != j2
        np.testing.assert_allclose(_w(qp, r, d)[off],
                                   np.clip(-(qp.Aeq[:, nx:].T @ y) / qp.hw, d.lb, d.ub)[off], atol=1e-9)
        _promises(qp, r, d, s)
