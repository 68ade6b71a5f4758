"""Problem assembly, eqs. (5)-(10), (27)-(28), (31): closed-form properties."""

from __future__ import annotations

import numpy as np
import pytest

from lmpc_cli import basis, problem
from tests.helpers import Q_PAPER, R_PAPER
from lmpc_cli.errors import ConfigError
from lmpc_cli.models import make_model


@pytest.mark.parametrize("dt", [0.01, 0.05, 0.37])
def test_A_x_commutes_with_the_shift(qp, dt):
    """(I_n kron S) A_x = A_x (I_n kron S), S = expm(M^T dt): eq. (27) keeps (6) satisfied."""
    S = basis.shift(qp.s, qp.basis.lam, dt)
    IS = np.kron(np.eye(qp.n), S)
    lhs, rhs = IS @ qp.A_x, qp.A_x @ IS
    assert np.max(np.abs(lhs - rhs)) <= 1e-12 * np.max(np.abs(qp.A_x))


def _consistent_reference(qp, rng):
    eta_u = rng.standard_normal(qp.m * qp.s)
    eta_x = -np.linalg.solve(qp.A_x, qp.B_u @ eta_u)
    return eta_x, eta_u


def test_consistent_reference_gives_zero_b_dyn(qp):
    rng = np.random.default_rng(3)
    exr, eur = _consistent_reference(qp, rng)
    d = problem.stage_data(qp, rng.standard_normal(qp.n), eta_x_ref=exr, eta_u_ref=eur)
    assert np.max(np.abs(d.b_dyn)) <= 1e-12 * max(1.0, np.max(np.abs(qp.B_u @ eur)))
    # and it stays consistent after the shift (27)
    S = basis.shift(qp.s, qp.basis.lam, 0.2)
    d2 = problem.stage_data(qp, np.zeros(qp.n), eta_x_ref=basis.shift_coeffs(exr, S),
                            eta_u_ref=basis.shift_coeffs(eur, S))
    assert np.max(np.abs(d2.b_dyn)) <= 1e-11 * max(1.0, np.max(np.abs(qp.B_u @ eur)))
    # the initial-condition right-hand side is the offset from the reference state
    x0 = rng.standard_normal(qp.n)
    d3 = problem.stage_data(qp, x0, eta_x_ref=exr, eta_u_ref=eur)
    np.testing.assert_allclose(d3.b_0, x0 - basis.evaluate(exr, 0.0, qp.s, qp.basis.lam), atol=1e-12)


@pytest.mark.parametrize("rule", ["gauss-laguerre", "gauss-radau"])
@pytest.mark.parametrize("s", [1, 3, 5, 8])
def test_w_form_identities(model, rule, s):
    qp = problem.build(model, problem.make_basis(s, 4.0, rule), Q_PAPER, R_PAPER)
    assert qp.Finv is not None and qp.hw is not None and qp.Aeq is not None
    ms = qp.m * s
    np.testing.assert_allclose(qp.Finv @ qp.F, np.eye(ms), atol=1e-10)
    Hw = qp.Finv.T @ qp.Hu @ qp.Finv
    np.testing.assert_allclose(qp.hw, np.diag(Hw), rtol=1e-10)
    off = Hw - np.diag(np.diag(Hw))
    assert np.max(np.abs(off)) <= 1e-10 * np.max(np.abs(Hw))
    # the quadrature rule behind it: sum_i W_i tau(t_i) tau(t_i)^T = I
    if rule == "gauss-laguerre":
        t_c, W = basis.gauss_laguerre_instants(s, 4.0)
    else:
        t_c, W = problem.gauss_radau_instants(s, 4.0)
        assert t_c[0] == 0.0
    T = basis.tau(t_c, s, 4.0).reshape(len(t_c), s)
    np.testing.assert_allclose(T.T @ (W[:, None] * T), np.eye(s), atol=1e-10)
    # Aeq in z = (eta_x', w') reproduces the constraints (6)-(7) with w = F eta_u
    rng = np.random.default_rng(s)
    ex, eu = rng.standard_normal(qp.n * s), rng.standard_normal(ms)
    z = np.concatenate([ex, qp.F @ eu])
    np.testing.assert_allclose(qp.Aeq @ z, np.concatenate([qp.A_x @ ex + qp.B_u @ eu, qp.E0 @ ex]),
                               atol=1e-9)


def test_explicit_instants_or_dense_R_have_no_diagonal_w_form(model):
    qp = problem.build(model, problem.make_basis(5, 5.0, [0.0, 0.1, 0.2, 0.4, 0.8]), Q_PAPER, R_PAPER)
    assert qp.Finv is not None and qp.hw is None
    qp = problem.build(model, problem.make_basis(5, 5.0, [0.0, 0.2, 0.5]), Q_PAPER, R_PAPER)
    assert qp.s_c == 3 and qp.Finv is None and qp.hw is None
    R = R_PAPER + 1e-4 * (np.ones((9, 9)) - np.eye(9))
    qp = problem.build(model, problem.make_basis(5, 5.0), Q_PAPER, R)
    assert qp.Finv is not None and qp.hw is None


def test_build_rejects_eigenvalue_at_minus_lambda():
    A = np.array([[-2.0, 1.0], [0.0, -1.0]])
    model = make_model(A, np.array([[0.0], [1.0]]), [-1.0], [1.0])
    with pytest.raises(ConfigError, match="eigenvalue at -lambda"):
        problem.build(model, problem.make_basis(3, 2.0), np.eye(2), np.eye(1))
    problem.build(model, problem.make_basis(3, 2.5), np.eye(2), np.eye(1))  # fine otherwise


def test_cost_is_the_integral_11(qp):
    """The cost (5) equals the integral (11) over [0, inf) (orthonormal basis)."""
    rng = np.random.default_rng(1)
    ex, eu = rng.standard_normal(qp.n * qp.s), rng.standard_normal(qp.m * qp.s)
    d = problem.stage_data(qp, np.zeros(qp.n))
    t, wq = np.polynomial.laguerre.laggauss(30)
    t = t / (2 * qp.basis.lam)
    x = basis.evaluate(ex, t, qp.s, qp.basis.lam)
    u = basis.evaluate(eu, t, qp.s, qp.basis.lam)
    integrand = 0.5 * (np.einsum("ki,ij,kj->k", x, qp.Q, x) + np.einsum("ki,ij,kj->k", u, qp.R, u))
    integral = np.sum(wq * np.exp(2 * qp.basis.lam * t) * integrand) / (2 * qp.basis.lam)
    assert problem.cost(qp, ex, eu, d) == pytest.approx(integral, rel=1e-10)
