"""Mutation-testing tests of lmpc_cli.problem (issue 13): the assembly of (5)-(10), (28), (41)
against matrices written out here with np.kron, and the validation edges of make_basis.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.special as sp

from lmpc_cli import basis, problem
from lmpc_cli.errors import ConfigError
from lmpc_cli.models import LinearModel


def _lm(A, B, G, u_min, u_max):
    n, m = B.shape
    return LinearModel(A=A, B=B, G=G, u_min=np.asarray(u_min, float), u_max=np.asarray(u_max, float),
                       u_hover=np.zeros(m), state_names=tuple(f"x{i}" for i in range(n)),
                       input_names=tuple(f"u{i}" for i in range(m)), state_units=("-",) * n,
                       input_units=("-",) * m)


def _small_model(A=None):
    A = np.array([[0.0, 1.0], [-2.0, -0.5]]) if A is None else A
    B = np.array([[0.0], [1.0]])
    G = np.array([[1.0, 0.0], [0.0, 2.0]])
    return _lm(A, B, G, [-1.5], [2.0])


def test_make_basis_edges():
    b = problem.make_basis(1, 2.0)
    assert (b.s, b.lam, b.rule) == (1, 2.0, "gauss-laguerre")
    assert isinstance(b.s, int) and isinstance(b.lam, float)
    assert problem.make_basis(30, 1.0).s == 30
    assert problem.make_basis(np.int64(4), "3.5").lam == 3.5
    for bad in (0, -2, 31, True, 2.0, "4"):
        with pytest.raises(ConfigError, match=r"\.s"):
            problem.make_basis(bad, 1.0, where="ctl")
    for bad in (0.0, -1.0, np.inf, np.nan, "x", None, True):
        with pytest.raises(ConfigError, match="lambda"):
            problem.make_basis(3, bad)
    for rule in (None, "auto", "gauss-laguerre"):
        b = problem.make_basis(3, 2.0, rule)
        assert b.rule == "gauss-laguerre"
        np.testing.assert_allclose(b.t_c, basis.gauss_laguerre_instants(3, 2.0)[0])
    with pytest.raises(ConfigError, match="t_constraints"):
        problem.make_basis(3, 2.0, "radau")


def test_make_basis_explicit_instants():
    b = problem.make_basis(3, 2.0, [0.0, 0.1, 0.4, 0.9])
    assert b.rule == "explicit" and b.t_c.dtype == float
    np.testing.assert_array_equal(b.t_c, [0.0, 0.1, 0.4, 0.9])
    assert problem.make_basis(3, 2.0, [0.2]).t_c.shape == (1,)
    for bad in ([], [-0.1, 0.2], [0.1, 0.1], [0.3, 0.2]):
        with pytest.raises(ConfigError, match="t_constraints"):
            problem.make_basis(3, 2.0, bad)


@pytest.mark.parametrize("s", [1, 2, 4, 6])
def test_gauss_radau_instants_closed_form(s):
    lam = 2.5
    t, W = problem.gauss_radau_instants(s, lam)
    assert t.shape == W.shape == (s,)
    assert t[0] == 0.0
    if s > 1:
        xi = sp.roots_genlaguerre(s - 1, 1.0)[0]
        np.testing.assert_allclose(t[1:], xi / (2 * lam), rtol=1e-12)
    # exact for tau_i tau_j: sum_i W_i tau(t_i) tau(t_i)^T = I
    Tc = basis.tau(t, s, lam)
    np.testing.assert_allclose(Tc.T @ (W[:, None] * Tc), np.eye(s), atol=1e-9)
    assert problem.make_basis(s, lam, "gauss-radau").rule == "gauss-radau"
    np.testing.assert_allclose(problem.make_basis(s, lam, "gauss-radau").t_c, t)


def test_build_matrices_are_the_kronecker_products():
    model = _small_model()
    s, lam = 3, 2.0
    b = problem.make_basis(s, lam)
    Q = np.diag([2.0, 3.0])
    R = np.array([[0.7]])
    qp = problem.build(model, b, Q.tolist(), R.tolist())
    M = basis.M_lambda(s, lam)
    I = np.eye(s)
    np.testing.assert_allclose(qp.A_x, np.kron(model.A, I) - np.kron(np.eye(2), M.T))
    np.testing.assert_allclose(qp.B_u, np.kron(model.B, I))
    np.testing.assert_allclose(qp.G_v, np.kron(model.G, I))
    t0 = np.full(s, np.sqrt(2 * lam))
    np.testing.assert_allclose(qp.E0, np.kron(np.eye(2), t0[None, :]))
    np.testing.assert_allclose(qp.U0, t0[None, :])
    Tc = basis.tau(b.t_c, s, lam)
    np.testing.assert_allclose(qp.T_c, Tc)
    np.testing.assert_allclose(qp.F, Tc)
    np.testing.assert_allclose(qp.Hx, np.kron(Q, I))
    np.testing.assert_allclose(qp.Hu, np.kron(R, I))
    np.testing.assert_array_equal(qp.u_min, [-1.5])
    np.testing.assert_array_equal(qp.u_max, [2.0])
    assert qp.u_min is not model.u_min and qp.u_max is not model.u_max
    assert (qp.n, qp.m, qp.s, qp.s_c) == (2, 1, 3, 3)
    np.testing.assert_array_equal(qp.lb_w, [-1.5] * 3)
    np.testing.assert_array_equal(qp.ub_w, [2.0] * 3)
    # w-form: F invertible, diagonal input Hessian R kron diag(W), Aeq = [[A_x, B_u Finv], [E0, 0]]
    np.testing.assert_allclose(qp.Finv, np.linalg.inv(Tc), rtol=1e-10)
    W = basis.gauss_laguerre_instants(s, lam)[1]
    np.testing.assert_allclose(qp.hw, 0.7 * W, rtol=1e-9)
    Aeq = np.block([[qp.A_x, qp.B_u @ np.linalg.inv(Tc)], [qp.E0, np.zeros((2, s))]])
    np.testing.assert_allclose(qp.Aeq, Aeq, rtol=1e-10, atol=1e-12)


def test_build_with_two_inputs_orders_F_input_major():
    A = np.array([[-1.0, 0.0], [0.0, -3.0]])
    model = _lm(A, np.eye(2), np.eye(2), [-1.0, -2.0], [1.0, 3.0])
    s, lam = 2, 1.5
    b = problem.make_basis(s, lam, [0.0, 0.2, 0.5])
    qp = problem.build(model, b, np.eye(2), np.diag([1.0, 4.0]))
    Tc = basis.tau(b.t_c, s, lam)
    np.testing.assert_allclose(qp.F, np.kron(np.eye(2), Tc))
    np.testing.assert_allclose(qp.U0, np.kron(np.eye(2), np.full((1, s), np.sqrt(2 * lam))))
    assert qp.s_c == 3 and qp.Finv is None and qp.hw is None and qp.Aeq is None
    np.testing.assert_array_equal(qp.lb_w, [-1, -1, -1, -2, -2, -2])
    np.testing.assert_array_equal(qp.ub_w, [1, 1, 1, 3, 3, 3])
    # a single explicit instant: T_c is one row, F is m x m s
    qp1 = problem.build(model, problem.make_basis(s, lam, [0.3]), np.eye(2), np.eye(2))
    assert qp1.T_c.shape == (1, s) and qp1.F.shape == (2, 2 * s)


def test_dense_R_has_Finv_but_no_diagonal_hw():
    A = np.array([[-1.0, 0.0], [0.0, -3.0]])
    model = _lm(A, np.eye(2), np.eye(2), -np.ones(2), np.ones(2))
    qp = problem.build(model, problem.make_basis(3, 2.0), np.eye(2), [[1.0, 0.3], [0.3, 1.0]])
    assert qp.Finv is not None and qp.Aeq is not None and qp.hw is None
    qp_r = problem.build(model, problem.make_basis(3, 2.0, "gauss-radau"), np.eye(2), np.eye(2))
    W = problem.gauss_radau_instants(3, 2.0)[1]
    np.testing.assert_allclose(qp_r.hw, np.concatenate([W, W]), rtol=1e-9)


def test_build_refuses_an_eigenvalue_near_minus_lambda_only():
    lam = 2.0
    with pytest.raises(ConfigError, match="lambda"):
        problem.build(_small_model(np.diag([-lam, -1.0])), problem.make_basis(2, lam), np.eye(2), [[1.0]])
    with pytest.raises(ConfigError, match="lambda"):
        problem.build(_small_model(np.diag([-lam + 1e-10, -1.0])), problem.make_basis(2, lam), np.eye(2), [[1.0]])
    with pytest.raises(ConfigError, match="lambda"):  # the threshold is 1e-9 lambda for lambda > 1
        problem.build(_small_model(np.diag([-lam + 1.5e-9, -1.0])), problem.make_basis(2, lam), np.eye(2), [[1.0]])
    problem.build(_small_model(np.diag([-lam + 1e-6, -1.0])), problem.make_basis(2, lam), np.eye(2), [[1.0]])
    # small lambda: the threshold is 1e-9 absolute
    problem.build(_small_model(np.diag([-0.01 + 1.5e-9, -1.0])), problem.make_basis(2, 0.01), np.eye(2), [[1.0]])
    with pytest.raises(ConfigError, match="shape"):
        problem.build(_small_model(), problem.make_basis(2, lam), np.eye(3), [[1.0]])
    with pytest.raises(ConfigError, match="shape"):
        problem.build(_small_model(), problem.make_basis(2, lam), np.eye(2), np.eye(2))


def test_stage_data_and_residuals_by_hand():
    model = _small_model()
    s, lam = 3, 2.0
    qp = problem.build(model, problem.make_basis(s, lam), np.eye(2), [[1.0]])
    rng = np.random.default_rng(5)
    x0, x_b = np.array([0.3, -0.2]), np.array([0.1, 0.05])
    exr, eur, ev = rng.standard_normal(2 * s), rng.standard_normal(s), rng.standard_normal(2 * s)
    d = problem.stage_data(qp, x0, x_b, exr, eur, ev)
    np.testing.assert_allclose(d.b_dyn, -(qp.A_x @ exr + qp.B_u @ eur) - qp.G_v @ ev)
    np.testing.assert_allclose(d.b_0, x0 - x_b - qp.E0 @ exr)
    np.testing.assert_allclose(d.lb, -1.5 - qp.F @ eur)
    np.testing.assert_allclose(d.ub, 2.0 - qp.F @ eur)
    np.testing.assert_allclose(d.b, np.concatenate([d.b_dyn, d.b_0]))
    d0 = problem.stage_data(qp, [1.0, 2.0])
    np.testing.assert_array_equal(d0.b_dyn, np.zeros(2 * s))
    np.testing.assert_array_equal(d0.b_0, [1.0, 2.0])
    np.testing.assert_array_equal(d0.eta_x_ref, np.zeros(2 * s))
    np.testing.assert_array_equal(d0.eta_u_ref, np.zeros(s))
    np.testing.assert_array_equal(d0.lb, [-1.5] * 3)
    d1 = problem.stage_data(qp, x0, x_b, exr, eur)
    np.testing.assert_allclose(d1.b_dyn, -(qp.A_x @ exr + qp.B_u @ eur))
    # residuals and cost at a point
    ex = exr + rng.standard_normal(2 * s)
    eu = eur + np.array([10.0, 0.0, 0.0])  # violates the upper bound
    r = problem.residuals(qp, ex, eu, d)
    dx, du = ex - exr, eu - eur
    assert r["dynamics"] == pytest.approx(np.max(np.abs(qp.A_x @ dx + qp.B_u @ du - d.b_dyn)))
    assert r["initial"] == pytest.approx(np.max(np.abs(qp.E0 @ dx - d.b_0)))
    w = qp.F @ du
    assert r["bounds"] == pytest.approx(max(np.max(w - d.ub), np.max(d.lb - w), 0.0))
    assert r["bounds"] > 0
    eu_low = eur - np.array([10.0, 0.0, 0.0])
    w = qp.F @ (eu_low - eur)
    assert problem.residuals(qp, ex, eu_low, d)["bounds"] == pytest.approx(np.max(d.lb - w))
    assert problem.residuals(qp, ex, eur, d)["bounds"] == 0.0
    assert problem.cost(qp, ex, eu, d) == pytest.approx(0.5 * (dx @ dx + du @ du))


def test_solve_result_converged():
    r = problem.SolveResult("optimal", np.zeros(1), np.zeros(1), np.zeros(1), 1, 0.0)
    assert r.converged and r.dual is None and r.u0_raw is None
    assert not problem.SolveResult("max_iter", np.zeros(1), np.zeros(1), np.zeros(1), 1, 0.0).converged


def test_messages_name_the_section():
    with pytest.raises(ConfigError, match=r"^basis\.s: must be a positive integer"):
        problem.make_basis(0, 1.0)
    for lam in (-1.0, 0.0):  # refused by make_basis itself, not later by basis.py
        with pytest.raises(ConfigError, match=r"^ctl\.lambda: must be positive and finite"):
            problem.make_basis(3, lam, where="ctl")
    with pytest.raises(ConfigError, match=r"^expected ctl\.t_constraints of shape \(\*,\)"):
        problem.make_basis(3, 2.0, [[0.0, 0.1]], where="ctl")
    with pytest.raises(ConfigError, match=r"^ctl\.t_constraints: expected a numeric array"):
        problem.make_basis(3, 2.0, ["a"], where="ctl")
    model = _small_model()
    b = problem.make_basis(2, 2.0)
    with pytest.raises(ConfigError, match=r"^expected controller\.Q of shape \(2, 2\)"):
        problem.build(model, b, np.eye(3), [[1.0]])
    with pytest.raises(ConfigError, match=r"^expected controller\.R of shape \(1, 1\)"):
        problem.build(model, b, np.eye(2), np.eye(2))


def test_build_keeps_the_weights_and_a_large_R_stays_diagonal_in_w():
    model = _small_model()
    Q = np.diag([2.0, 3.0])
    qp = problem.build(model, problem.make_basis(4, 2.0), Q, [[1e4]])
    np.testing.assert_array_equal(qp.Q, Q)
    np.testing.assert_array_equal(qp.R, [[1e4]])
    # the diagonal test is relative to the largest entry of the Hessian in w
    W = basis.gauss_laguerre_instants(4, 2.0)[1]
    assert qp.hw is not None
    np.testing.assert_allclose(qp.hw, 1e4 * W, rtol=1e-9)


def test_dynamics_residual_of_a_point_meeting_the_dynamics():
    model = _small_model()
    qp = problem.build(model, problem.make_basis(3, 2.0), np.eye(2), [[1.0]])
    rng = np.random.default_rng(9)
    exr, eur = rng.standard_normal(6), rng.standard_normal(3)
    d = problem.stage_data(qp, [0.2, 0.1], None, exr, eur)
    du = rng.standard_normal(3)
    dx = np.linalg.solve(qp.A_x, d.b_dyn - qp.B_u @ du)
    r = problem.residuals(qp, exr + dx, eur + du, d)
    assert r["dynamics"] <= 1e-12
    assert np.max(np.abs(qp.B_u @ du)) > 0.1
