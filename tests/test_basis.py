"""Closed-form properties of the Laguerre basis (Section II, eqs. 2-4, 17-18, 25-27)."""

import numpy as np
import pytest
import scipy.integrate as si

from lmpc_cli import basis
from lmpc_cli.errors import ConfigError
from lmpc_cli.problem import gauss_radau_instants


@pytest.mark.parametrize("s,lam", [(1, 1.0), (5, 5.0), (8, 2.5)])
def test_orthonormal_over_infinite_horizon(s, lam):
    J = si.quad_vec(lambda t: np.outer(basis.tau(t, s, lam), basis.tau(t, s, lam)), 0, np.inf,
                    epsabs=1e-13)[0]
    np.testing.assert_allclose(J, np.eye(s), atol=1e-10)
    np.testing.assert_allclose(basis.gramian(s, lam), np.eye(s), atol=1e-14)


def test_closed_form_matches_eq2():
    from math import comb, factorial

    s, lam, t = 6, 3.0, np.linspace(0, 2, 9)
    for i in range(1, s + 1):
        ref = np.sqrt(2 * lam) * np.exp(-lam * t) * sum(
            comb(i - 1, k) * (-1) ** k / factorial(k) * (2 * lam * t) ** k for k in range(i))
        np.testing.assert_allclose(basis.tau(t, s, lam)[:, i - 1], ref, rtol=1e-12, atol=1e-14)


def test_derivative_and_exponential_eq3():
    s, lam = 5, 5.0
    M = basis.M_lambda(s, lam)
    t = np.linspace(0.0, 2.0, 11)
    h = 1e-6
    d = (basis.tau(t + h, s, lam) - basis.tau(t - h, s, lam)) / (2 * h)
    np.testing.assert_allclose(d, basis.tau(t, s, lam) @ M.T, atol=1e-7)  # central difference O(h^2)
    for tt in t:
        np.testing.assert_allclose(basis.tau(tt, s, lam), basis.shift(s, lam, tt).T @ basis.tau0(s, lam),
                                   atol=1e-13)
    assert np.allclose(np.triu(M, 1), 0) and np.allclose(np.diag(M), -lam)
    assert np.allclose(M[np.tril_indices(s, -1)], -2 * lam)


@pytest.mark.parametrize("beta", [0.0, 2.0, 4.0])
def test_lyapunov_gramian_equals_quadrature(beta):
    s, lam, T = 5, 5.0, 1.25
    J = basis.gramian(s, lam, T, beta)
    Jq = si.quad_vec(lambda t: np.exp(-2 * beta * t) * np.outer(basis.tau(t, s, lam), basis.tau(t, s, lam)),
                     0, T, epsabs=1e-15)[0]
    np.testing.assert_allclose(J, Jq, atol=1e-14)


def test_shift_eq27_property():
    s, lam = 5, 5.0
    rng = np.random.default_rng(0)
    eta = rng.standard_normal(3 * s)
    S = basis.shift(s, lam, 0.03)
    t = np.linspace(0, 1, 7)
    np.testing.assert_allclose(basis.evaluate(basis.shift_coeffs(eta, S), t, s, lam),
                               basis.evaluate(eta, t + 0.03, s, lam), atol=1e-13)


@pytest.mark.parametrize("rule", [basis.gauss_laguerre_instants, gauss_radau_instants])
def test_constraint_quadrature_is_exact(rule):
    s, lam = 5, 5.0
    t_i, W = rule(s, lam)
    T = basis.tau(t_i, s, lam)
    np.testing.assert_allclose(T.T @ np.diag(W) @ T, np.eye(s), atol=1e-13)
    if rule is basis.gauss_laguerre_instants:  # the instants of the solver note
        np.testing.assert_allclose(t_i, [0.026, 0.141, 0.360, 0.709, 1.264], atol=1e-3)
    else:
        assert t_i[0] == 0.0


def test_exact_integrals_against_quadrature():
    s, lam = 5, 5.0
    np.testing.assert_allclose(basis.integral(s, lam, 0.1, 0.4),
                               si.quad_vec(lambda x: basis.tau(x, s, lam), 0.1, 0.4, epsabs=1e-15)[0], atol=1e-14)
    t = np.linspace(0, 1.25, 60)
    y = np.stack([np.sin(3 * t), t ** 2], axis=1)
    for beta in (0.0, 3.0):
        c = basis.piecewise_linear_projection(t, y, s, lam, beta)
        for i in range(2):
            ref = si.quad_vec(lambda x: np.exp(-2 * beta * x) * np.interp(x, t, y[:, i]) * basis.tau(x, s, lam),
                              0, 1.25, epsabs=1e-14, points=t[1:-1])[0]
            np.testing.assert_allclose(c[i], ref, atol=1e-12)
    edges = np.linspace(0, 1, 11)
    v = np.cos(edges[:-1])
    ref = sum(si.quad_vec(lambda x: v[k] * basis.tau(x, s, lam), edges[k], edges[k + 1], epsabs=1e-15)[0]
              for k in range(10))
    np.testing.assert_allclose(basis.zoh_projection(edges, v, s, lam), ref, atol=1e-14)


def test_bad_basis_arguments():
    with pytest.raises(ConfigError, match="basis.s"):
        basis.M_lambda(0, 5.0)
    with pytest.raises(ConfigError, match="basis.lambda"):
        basis.tau(0.1, 5, -1.0)
