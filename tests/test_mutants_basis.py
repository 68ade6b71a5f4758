"""Mutation-testing tests of lmpc_cli.basis (issue 13): closed forms the mutants break.

Each test compares with a formula written out in the tests (scipy.special Laguerre polynomials,
``tests.helpers.laguerre_tau``;
numerical quadrature, the definition of M_lambda), so that a changed constant, operator or
bound in basis.py changes a number the test checks.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate as si
import scipy.special as sp

from lmpc_cli import basis
from lmpc_cli.errors import ConfigError
from tests.helpers import laguerre_tau as _tau_ref


@pytest.mark.parametrize("s", [1, 2, 3, 6])
def test_tau_is_the_laguerre_closed_form_for_every_s(s):
    lam = 1.7
    t = np.array([0.0, 0.05, 0.4, 1.3, 3.0])
    np.testing.assert_allclose(basis.tau(t, s, lam), _tau_ref(t, s, lam), rtol=1e-12, atol=1e-14)
    one = basis.tau(0.4, s, lam)
    assert one.shape == (s,)
    np.testing.assert_allclose(one, _tau_ref(0.4, s, lam)[0], rtol=1e-12)


@pytest.mark.parametrize("s", [1, 3])
def test_M_lambda_and_tau0_entries(s):
    lam = 2.5
    M = basis.M_lambda(s, lam)
    ref = np.array([[-lam if i == j else (-2 * lam if i > j else 0.0) for j in range(s)]
                    for i in range(s)])
    np.testing.assert_array_equal(M, ref)
    np.testing.assert_allclose(basis.tau0(s, lam), np.full(s, np.sqrt(2 * lam)), rtol=1e-15)


def test_check_accepts_the_edges_and_refuses_beyond():
    basis.M_lambda(1, 1e-9)  # s = 1 and a tiny positive lambda are valid
    basis.tau0(1, 0.5)
    for s in (0, -1, 1.5):
        with pytest.raises(ConfigError, match="basis.s"):
            basis.M_lambda(s, 1.0)
    for lam in (0.0, -1.0, np.inf, np.nan):
        with pytest.raises(ConfigError, match="basis.lambda"):
            basis.tau0(2, lam)


@pytest.mark.parametrize("dt", [0.0, 0.03, 0.7])
def test_shift_moves_tau_exactly(dt):
    s, lam = 4, 3.0
    S = basis.shift(s, lam, dt)
    eta = np.array([0.3, -1.0, 0.5, 2.0])
    t = np.array([0.0, 0.2, 1.1])
    np.testing.assert_allclose(_tau_ref(t, s, lam) @ (S @ eta), _tau_ref(t + dt, s, lam) @ eta,
                               rtol=1e-10, atol=1e-12)
    # shift_coeffs applies I_n kron S to a state-major vector, and to a stack of them
    two = np.concatenate([eta, 2 * eta[::-1]])
    np.testing.assert_allclose(basis.shift_coeffs(two, S), np.concatenate([S @ eta, S @ (2 * eta[::-1])]))
    stack = np.stack([two, -two])
    np.testing.assert_allclose(basis.shift_coeffs(stack, S), np.stack([basis.shift_coeffs(two, S),
                                                                      -basis.shift_coeffs(two, S)]))


def test_evaluate_is_state_major():
    s, lam = 3, 2.0
    eta = np.arange(6, dtype=float) - 2.5
    t = np.array([0.1, 0.9])
    ref = _tau_ref(t, s, lam) @ eta.reshape(2, 3).T
    np.testing.assert_allclose(basis.evaluate(eta, t, s, lam), ref, rtol=1e-12)
    np.testing.assert_allclose(basis.evaluate(eta, 0.9, s, lam), ref[1], rtol=1e-12)


@pytest.mark.parametrize("T,beta", [(np.inf, 0.0), (np.inf, 0.8), (0.6, 0.0), (0.6, 1.3)])
def test_gramian_equals_weighted_quadrature(T, beta):
    s, lam = 4, 2.2
    upper = 60.0 if np.isinf(T) else T
    ref = si.quad_vec(lambda x: np.exp(-2 * beta * x) * np.outer(_tau_ref(x, s, lam)[0], _tau_ref(x, s, lam)[0]),
                      0.0, upper, epsabs=1e-13)[0]
    J = basis.gramian(s, lam, T, beta)
    np.testing.assert_allclose(J, ref, atol=1e-10)
    np.testing.assert_array_equal(J, J.T)


def test_integral_is_exact_scalar_and_vector():
    s, lam = 3, 1.5
    a, b = 0.2, 1.4
    ref = si.quad_vec(lambda x: _tau_ref(x, s, lam)[0], a, b, epsabs=1e-14)[0]
    np.testing.assert_allclose(basis.integral(s, lam, a, b), ref, atol=1e-12)
    A, B = np.array([0.0, 0.2]), np.array([0.5, 1.4])
    out = basis.integral(s, lam, A, B)
    assert out.shape == (2, s)
    np.testing.assert_allclose(out[1], ref, atol=1e-12)


@pytest.mark.parametrize("beta", [0.0, 0.9])
def test_piecewise_linear_projection_with_repeated_sample_and_vector_signal(beta):
    s, lam = 4, 2.0
    t = np.array([0.0, 0.3, 0.3, 0.8, 1.5])  # a repeated time: a zero-length segment
    y = np.array([[1.0, -0.5], [2.0, 0.5], [2.0, 0.5], [-1.0, 1.0], [0.5, 0.0]])

    def y_of(x, col):
        keep = np.array([True, True, False, True, True])
        return np.interp(x, t[keep], y[keep, col])

    c = basis.piecewise_linear_projection(t, y, s, lam, beta)
    assert c.shape == (2, s)
    for col in range(2):
        ref = si.quad_vec(lambda x: np.exp(-2 * beta * x) * y_of(x, col) * _tau_ref(x, s, lam)[0],
                          0.0, 1.5, epsabs=1e-14, points=[0.3, 0.8])[0]
        np.testing.assert_allclose(c[col], ref, atol=1e-11)
    c1 = basis.piecewise_linear_projection(t, y[:, 1], s, lam, beta)
    assert c1.shape == (s,)
    np.testing.assert_allclose(c1, c[1], atol=1e-14)


def test_zoh_projection_of_several_signals():
    s, lam = 3, 2.0
    edges = np.array([0.0, 0.1, 0.35, 0.5])
    v = np.array([[1.0, -2.0], [0.5, 0.0], [-1.0, 3.0]])
    c = basis.zoh_projection(edges, v, s, lam)
    assert c.shape == (2, s)
    for col in range(2):
        ref = sum(si.quad_vec(lambda x: v[k, col] * _tau_ref(x, s, lam)[0], edges[k], edges[k + 1],
                              epsabs=1e-15)[0] for k in range(3))
        np.testing.assert_allclose(c[col], ref, atol=1e-13)


@pytest.mark.parametrize("s", [1, 2, 5])
def test_gauss_laguerre_instants_and_weights(s):
    lam = 3.0
    x, w = sp.roots_laguerre(s)
    t, W = basis.gauss_laguerre_instants(s, lam)
    np.testing.assert_allclose(t, x / (2 * lam), rtol=1e-12)
    np.testing.assert_allclose(W, w * np.exp(x) / (2 * lam), rtol=1e-10)
    Tc = _tau_ref(t, s, lam)
    np.testing.assert_allclose(Tc.T @ np.diag(W) @ Tc, np.eye(s), atol=1e-10)


def test_default_beta_is_the_papers_unweighted_fit_and_scalar_shapes():
    s, lam = 3, 2.0
    t = np.array([0.0, 0.4, 1.0])
    y = np.array([1.0, -1.0, 0.5])
    np.testing.assert_array_equal(basis.piecewise_linear_projection(t, y, s, lam),
                                  basis.piecewise_linear_projection(t, y, s, lam, 0.0))
    ref = si.quad_vec(lambda x: np.interp(x, t, y) * _tau_ref(x, s, lam)[0], 0, 1.0, points=[0.4],
                      epsabs=1e-14)[0]
    np.testing.assert_allclose(basis.piecewise_linear_projection(t, y, s, lam), ref, atol=1e-12)
    c = basis.zoh_projection(np.array([0.0, 0.2, 0.5]), np.array([1.0, -2.0]), s, lam)
    assert c.shape == (s,)
