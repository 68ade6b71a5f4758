"""The loop kernel's non-finite fallback made observable (issue 13, after the fifth round).

The fallback (``_solve_loops``, after the GFDG phase, when u is not finite) returns
q = 0, i.e. the dual y = P q - L^{-1} b = -L^{-1} b, its eta_x' and w' = clip(e / h_w). On the
2-state data of ``test_gfdg_survivors._overflowing_data`` every entry of L^{-1} b is about
1e307, so a q of ones instead of zeros moves y and eta_x' by O(1), below the spacing of the
doubles there (mutant ``x__solve_loops__mutmut_776`` survived). Here the problem is two
decoupled copies of that 2-state problem (A, B, Q, R block diagonal: 4 states, 2 inputs), the
overflowing b in the first copy's rows and b = 0 in the second's. L = A_eq H^{-1} A_eq^T and
its inverse are then block diagonal with exact zeros, so L^{-1} b is exactly 0 in the second
copy's rows, and so is the fallback's dual there; any nonzero q of the second copy shows.

Orderings (problem.py): eta_x' state-major (``I_n kron tau``), so copy 1 is eta_x'[0:8] and
copy 2 eta_x'[8:16]; w' input-major, copy 1 w'[0:4], copy 2 w'[4:8]; y = (dynamics rows, as
eta_x', then the n rows of (7)), so copy 1 is y[0:8] and y[16:18], copy 2 y[8:16] and y[18:20].
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import yaml

from lmpc_cli import problem
from lmpc_cli.models import LinearModel, make_model
from lmpc_cli.solvers import gfdg
from tests.helpers import USER_YAML, two_state_model
from tests.test_gfdg_paths import PATHS, _qp, _solver
from tests.test_gfdg_survivors import _overflowing_data

S = 4                                   # the basis size of test_gfdg_paths._qp
ROWS = (np.r_[0:8, 16:18], np.r_[8:16, 18:20])   # rows of A_eq (entries of y, b) per copy
COLS = (np.r_[0:8, 16:20], np.r_[8:16, 20:24])   # columns of A_eq (entries of z) per copy
W1, W2 = np.r_[0:4], np.r_[4:8]         # w' per copy
X2 = np.r_[8:16]                        # eta_x' of copy 2

#: 2^-1000: b (up to 1e308) times this is about 1e7, and the scaling is exact both ways
SCALE = 2.0 ** -1000


def _two_copies():
    """The 2-state, 1-input stage QP of ``test_gfdg_paths._qp`` twice, decoupled: A, B, Q, R
    block diagonal (Q = diag(5, 1), R = 0.3 in each copy, the same Laguerre basis)."""
    m2 = two_state_model()
    Z = np.zeros((2, 2))
    z1 = np.zeros((2, 1))
    m4 = LinearModel(A=np.block([[m2.A, Z], [Z, m2.A]]), B=np.block([[m2.B, z1], [z1, m2.B]]),
                     G=np.eye(4), u_min=np.tile(m2.u_min, 2), u_max=np.tile(m2.u_max, 2),
                     u_hover=np.zeros(2), state_names=("p", "v", "p2", "v2"),
                     input_names=("f", "f2"), state_units=("m", "m/s") * 2, input_units=("N", "N"))
    return problem.build(m4, problem.make_basis(S, 3.0), np.diag([5.0, 1.0, 5.0, 1.0]), np.diag([0.3, 0.3]))


def _data(qp, qp2):
    """Stage data of the two copies: copy 1 the overflowing b and widened box of
    ``_overflowing_data`` (for the 2-state problem qp2), copy 2 b = 0 and the default box."""
    d2, b2 = _overflowing_data(qp2, gfdg.GFDGSolver(qp2, backend="numpy"))
    b = np.zeros(qp.Aeq.shape[0])
    b[ROWS[0]] = b2
    d = problem.stage_data(qp, np.zeros(qp.n))
    lb, ub = d.lb.copy(), d.ub.copy()
    lb[W1], ub[W1] = d2.lb, d2.ub
    nx = qp.n * qp.s
    return problem.StageData(b[:nx], b[nx:], lb, ub, d.eta_x_ref, d.eta_u_ref), b


def _expected(qp, b):
    """y = -L^{-1} b and its primal point, from ``qp.Aeq``, ``qp.Hx``, ``qp.hw`` alone:
    L = A_eq diag(H)^{-1} A_eq^T (H_x = Q kron I_s is diagonal here), eta_x'(y) = -H_x^{-1} A_x^T y,
    w_hat(y) = -(A_w^T y) / h_w. The solve and the products run on b 2^-1000 (so nothing
    overflows) and are scaled back; the scaling by a power of two is exact."""
    nx = qp.n * qp.s
    hx = np.diag(qp.Hx)
    assert np.array_equal(qp.Hx, np.diag(hx))
    L = (qp.Aeq / np.r_[hx, qp.hw]) @ qp.Aeq.T
    ys = -np.linalg.solve(L, b * SCALE)
    ex = -(qp.Aeq[:, :nx].T @ ys) / hx
    wh = -(qp.Aeq[:, nx:].T @ ys) / qp.hw
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # e / h_w overflows at two instants
        return L, ys / SCALE, ex / SCALE, wh / SCALE


def test_the_two_copies_reach_the_fallback_and_decouple():
    """The data do what the fallback test below needs, checked on the matrices of problem.py:

    * A_eq is block diagonal in the two copies (exact zeros across), each block exactly the
      2-state A_eq, h_w the 2-state h_w twice; then L and L^{-1} are block diagonal with
      exact zeros (L^{-1} through np.linalg.inv), and y = -L^{-1} b is exactly 0 in copy 2;
    * b finite, y = -L^{-1} b finite, e = A_w^T L^{-1} b finite, w_hat = e / h_w +inf at
      copy 1's instants 0 and 3, finite at 1 and 2 (+-1e307, on the box widened to +-1e307 up
      to rounding), exactly 0 in copy 2 (inside its box [-1, 1.5]);
    * the first gradient step from q = 0: q_n = clip(w_hat) - w_hat is -inf at instants 0 and 3,
      finite at 1 and 2 (0 or a rounding of 1e307, at most 1e295) and 0 in copy 2, so the
      gradient A_w q_n has an infinite entry (a row of A_w with the same sign at 0 and 3:
      inf + inf; with the NaN entries that 0 * inf gives in copy 2's rows the kernel's running
      max is inf or NaN, and the step is not taken as converged either way), and u = G q_n - e has a NaN
      (a row of G = A_w^T L^{-1} A_w with opposite signs at 0 and 3: inf - inf), the
      non-finite u that sends the loop kernel to its fallback."""
    qp, qp2 = _two_copies(), _qp()
    nx = qp.n * qp.s
    r1, r2 = ROWS
    c1, c2 = COLS
    assert np.all(qp.Aeq[np.ix_(r1, c2)] == 0.0) and np.all(qp.Aeq[np.ix_(r2, c1)] == 0.0)
    assert np.array_equal(qp.Aeq[np.ix_(r1, c1)], qp2.Aeq) and np.array_equal(qp.Aeq[np.ix_(r2, c2)], qp2.Aeq)
    assert np.array_equal(qp.hw, np.tile(qp2.hw, 2))
    d, b = _data(qp, qp2)
    L, y, ex, wh = _expected(qp, b)
    Li = np.linalg.inv(L)
    assert np.all(L[np.ix_(r1, r2)] == 0.0) and np.all(Li[np.ix_(r1, r2)] == 0.0)
    assert np.all(Li[np.ix_(r2, r1)] == 0.0)
    assert np.all(b[r2] == 0.0) and np.all(y[r2] == 0.0) and np.all(ex[X2] == 0.0)
    assert np.all(np.isfinite(b)) and np.all(np.isfinite(y)) and np.all(np.isfinite(ex))
    assert np.max(np.abs(y)) > 1e307                       # the O(1) change of copy 1 is lost
    Aw = qp.Aeq[:, nx:]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        e = -(Aw.T @ (y * SCALE)) / SCALE
    assert np.all(np.isfinite(e))
    assert np.array_equal(np.isinf(wh), [True, False, False, True] + [False] * 4)
    assert wh[0] > 0 and wh[3] > 0
    # at 1 and 2 the LP's bound |e_i / h_w,i| <= 1e307 is active: w_hat sits on the widened
    # box +-1e307, up to rounding (one of them 4e293 beyond it)
    assert np.all(np.abs(wh[1:3]) > 1e306) and np.all(np.abs(wh[1:3]) <= 1e307 * (1 + 1e-12))
    assert np.array_equal(d.ub[1:3], [1e307] * 2) and np.array_equal(d.lb[1:3], [-1e307] * 2)
    assert np.all(wh[W2] == 0.0) and np.all((d.lb[W2] < 0.0) & (d.ub[W2] > 0.0))
    # the first gradient step (q = 0, beta = 0): q_n = w - w_hat
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        qn = np.clip(wh, d.lb, d.ub) - wh
    assert np.array_equal(qn[[0, 3]], [-np.inf] * 2)
    assert np.all(np.abs(qn[1:3]) <= 1e-12 * 1e307) and np.array_equal(qn[W2], [0.0] * 4)
    G = Aw.T @ Li @ Aw
    assert np.any(Aw[:, 0] * Aw[:, 3] > 0.0)    # an infinite gradient entry
    assert np.any(G[:, 0] * G[:, 3] < 0.0)      # a NaN in u


@pytest.mark.parametrize("path", PATHS)
def test_fallback_dual_is_exactly_zero_in_the_decoupled_copy(monkeypatch, path):
    """Two decoupled copies, b overflowing in copy 1 and 0 in copy 2 (checked above), gradient
    phase only (``max_active_set=0``): the first step's u is NaN and the kernel falls back to
    q = 0. Checked against y = -L^{-1} b and its primal point, computed in ``_expected``:

    * every kernel: status "max_iter", finite eta_x, eta_u, dual; u0 in its box; w' = F eta_u'
      in [l, u] up to the rounding of F F^{-1} on entries of 1e306 (1e-12 of |F| |eta_u'|);
      the dual = -L^{-1} b: exactly 0 in copy 2 (q = 1 would put P's rows there, O(0.1-0.4)),
      to 1e-12 relative in copy 1;
    * eta_x' = -H_x^{-1} A_x^T y, exactly 0 in copy 2, and w' = clip(-(A_w^T y) / h_w): copy 1
      at its upper bounds at 0 and 3, about 1e307 at 1 and 2, copy 2 at 0, compared through
      eta_u = F^{-1} w' (exactly 0 in copy 2); 2 iterations (the unconstrained solve and the
      one gradient step whose restart product is not finite). Every kernel since finding 6 of
      docs/testing.md was mended (the numpy kernel returned w' = clip(0) and left the gradient
      phase only on a non-finite u)."""
    qp, qp2 = _two_copies(), _qp()
    s = _solver(monkeypatch, qp, path, max_active_set=0, max_iter=50)
    d, b = _data(qp, qp2)
    _, y, ex, wh = _expected(qp, b)
    r1, r2 = ROWS
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        r = s.solve(d)
    assert r.status == "max_iter"
    assert np.all(np.isfinite(r.dual)) and np.all(np.isfinite(r.eta_x)) and np.all(np.isfinite(r.eta_u))
    assert np.all(r.u0 >= qp.u_min) and np.all(r.u0 <= qp.u_max)
    assert 1 <= r.iterations <= s.max_iter
    du = r.eta_u - d.eta_u_ref
    w = qp.F @ du
    slack = 1e-12 * (np.abs(qp.F) @ np.abs(du))
    assert np.all(w >= d.lb - slack) and np.all(w <= d.ub + slack)
    np.testing.assert_array_equal(r.dual[r2], 0.0)
    # 1e-12: two factorizations of L (the solver's Cholesky, np.linalg.solve here); measured
    # 1.3e-13 relative
    np.testing.assert_allclose(r.dual[r1], y[r1], rtol=1e-12)
    assert r.iterations == 2
    ex_r = r.eta_x - d.eta_x_ref
    np.testing.assert_array_equal(ex_r[X2], 0.0)
    # the same two factorizations; measured 4e-15 of the largest entry
    np.testing.assert_allclose(ex_r, ex, rtol=1e-12, atol=1e-12 * np.abs(ex).max())
    w_y = np.clip(wh, d.lb, d.ub)
    np.testing.assert_array_equal(w_y[[0, 3]], d.ub[[0, 3]])
    np.testing.assert_array_equal(w_y[W2], 0.0)
    np.testing.assert_array_equal(du[W2], 0.0)
    np.testing.assert_allclose(du, qp.Finv @ w_y, rtol=1e-12,
                               atol=1e-12 * np.abs(qp.Finv).max() * np.abs(w_y).max())


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("max_as", [0, None])
def test_fallback_where_e_itself_is_nan_keeps_zero_in_the_box(monkeypatch, path, max_as):
    """The 2-state problem with the weights times 1e6 (|P| = |A_w^T L^{-1}| up to 3e5) and every
    entry of b at 1e308: the products P^T b overflow with both signs, so e = A_w^T L^{-1} b is NaN
    in every entry (computed here both ways the kernels do: P^T b summed in order, and
    A_w^T (L^{-1} b)). The fallback's primal point clip(e / h_w) is then undefined; the kernels
    return clip(0) = 0 there (0 lies in the box [-1, 1.5]), a finite eta_u, and no "optimal"."""
    qp = _qp(Q=(5e6, 1e6), R=3e5)
    s = _solver(monkeypatch, qp, path, max_active_set=max_as, max_iter=50)
    nx = qp.n * qp.s
    b = np.full(qp.Aeq.shape[0], 1e308)
    d0 = problem.stage_data(qp, np.array([0.3, -0.2]))
    d = problem.StageData(b[:nx], b[nx:], d0.lb, d0.ub, d0.eta_x_ref, d0.eta_u_ref)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        e_seq = np.zeros(qp.m * qp.s)
        for c in range(b.size):
            e_seq = e_seq + s.P[c] * b[c]
        e_np = s.Aw.T @ (s.Linv @ b)
        assert np.all(np.isnan(e_seq)) and np.all(np.isnan(e_np))
        r = s.solve(d)
    assert r.status != "optimal"
    assert np.all(np.isfinite(r.eta_u)) and np.all(r.u0 >= qp.u_min) and np.all(r.u0 <= qp.u_max)
    assert np.all((d.lb < 0.0) & (d.ub > 0.0))
    np.testing.assert_array_equal(r.eta_u - d.eta_u_ref, 0.0)   # w' = 0: eta_u = F^{-1} 0


def _double_integrator_qp():
    """The stage QP of tests/helpers.py's USER_YAML (the user's model of tests/test_codegen.py:
    three decoupled damped double integrators, x'' = -0.5 x' + u, |u| <= 1; its basis, Q, R)."""
    cfg = yaml.safe_load(USER_YAML)
    spec = {k: v for k, v in cfg["model"].items() if k != "kind"}
    c = cfg["controller"]
    return problem.build(make_model(**spec), problem.make_basis(cfg["basis"]["s"], cfg["basis"]["lambda"]),
                         np.diag(c["Q"]).astype(float), np.diag(c["R"]))


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("scale", [1e306, 1e307])
def test_an_active_set_answer_left_non_finite_goes_to_the_fallback(monkeypatch, path, scale):
    """A state 1e306-1e307 off the origin of the double integrators (b finite): overflows in the
    active-set phase can end it with no violated bound found (NaN comparisons are false) at a
    non-finite point; that point must not be returned as the working set's solution (the C
    export did so once, NaN u0: tests/test_codegen.py::test_overflowing_state_agrees). Every
    kernel: w' in the box, eta_u finite, u0 clipped, not "optimal"."""
    qp = _double_integrator_qp()
    s = _solver(monkeypatch, qp, path)
    for direction in ([1, 0, 0, 0, 0, 0], [1, -1, 0.5, 0, 0, 0]):
        d = problem.stage_data(qp, scale * np.array(direction, float))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            r = s.solve(d)
        assert r.status != "optimal"
        assert np.all(np.isfinite(r.eta_u))
        assert np.all(r.u0 >= qp.u_min) and np.all(r.u0 <= qp.u_max)
        w = qp.F @ (r.eta_u - d.eta_u_ref)
        slack = 1e-9 * (d.ub - d.lb)
        assert np.all(w >= d.lb - slack) and np.all(w <= d.ub + slack)
