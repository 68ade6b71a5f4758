"""Mutation-testing tests of lmpc_cli.learn (issue 13).

Two kinds: the argument checks name the argument that is wrong and its expected shape (each
check's name and shape is a mutant target, the message is all that shows it), and the
numbers against formulas written out here (quadrature, explicit inverses, the edges of the
tolerances).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate as si

from lmpc_cli import basis, learn
from lmpc_cli.errors import ConfigError
from lmpc_cli.models import discretize

S, LAM = 4, 3.0
_I2 = np.eye(2)
_B = np.ones((2, 1))
_P3 = np.broadcast_to(np.eye(2), (3, 2, 2)).copy()


def _asym_at(k, eps):
    P = _P3.copy()
    P[k, 0, 1] += eps
    return P


def _neg_at(k):
    P = _P3.copy()
    P[k] = -np.eye(2)
    return P


BAD = [
    # discretize
    (lambda: discretize(np.ones(2), _B, _I2, 0.01), r"^expected A of shape \(\*, \*\)"),
    (lambda: discretize(np.ones((2, 3)), _B, _I2, 0.01), r"^expected A of shape \(2, 2\)"),
    (lambda: discretize(_I2, np.ones((3, 1)), _I2, 0.01), r"^expected B of shape \(2, \*\)"),
    (lambda: discretize(_I2, np.ones(2), _I2, 0.01), r"^expected B of shape \(2, \*\)"),
    (lambda: discretize(_I2, _B, np.ones((3, 2)), 0.01), r"^expected G of shape \(2, \*\)"),
    (lambda: discretize(_I2, _B, _I2, 0.0), r"^Ts: must be positive"),
    # measurements
    (lambda: learn.measurements(np.ones((3, 2)), np.ones((3, 1)), np.ones(2), _B), r"^expected Ad of shape \(\*, \*\)"),
    (lambda: learn.measurements(np.ones((3, 2)), np.ones((3, 1)), np.ones((2, 3)), _B), r"^expected Ad of shape \(2, 2\)"),
    (lambda: learn.measurements(np.ones((3, 2)), np.ones((3, 1)), _I2, np.ones((3, 1))), r"^expected Bd of shape \(2, \*\)"),
    (lambda: learn.measurements(np.ones((3, 3)), np.ones((3, 1)), _I2, _B), r"^expected x of shape \(\*, 2\)"),
    (lambda: learn.measurements(np.ones((1, 2)), np.ones((1, 1)), _I2, _B), r"^x: needs at least 2 samples .*got 1$"),
    (lambda: learn.measurements(np.ones((3, 2)), np.ones((3, 2)), _I2, _B), r"^expected u of shape \(3, 1\)"),
    # initial_prior, _cov
    (lambda: learn.initial_prior(0, 2, 1.0), r"^K: must be positive"),
    (lambda: learn.initial_prior(2.5, 2, 1.0), r"^K: expected a positive integer"),
    (lambda: learn.initial_prior(3, 0, 1.0), r"^nv: must be positive"),
    (lambda: learn.initial_prior(3, 1.5, 1.0), r"^nv: expected a positive integer"),
    (lambda: learn.initial_prior(3, 2, [1.0, -1.0]), r"^P0: must be positive semi-definite"),
    (lambda: learn.initial_prior(3, 2, [1.0, 1.0, 1.0]), r"^expected P0 of shape \(2,\)"),
    (lambda: learn.initial_prior(3, 2, "x"), r"^P0: expected a numeric array"),
    # kf_predict, _cov_stack
    (lambda: learn.kf_predict(np.zeros(3), _P3, 1.0), r"^expected v_m of shape \(\*, \*\)"),
    (lambda: learn.kf_predict(np.zeros((3, 2)), np.zeros((3, 2, 3)), 1.0), r"^expected P_m of shape \(3, 2, 2\)"),
    (lambda: learn.kf_predict(np.zeros((3, 2)), _asym_at(1, 1e-8), 1.0), r"^P_m\[1\]: must be symmetric$"),
    (lambda: learn.kf_predict(np.zeros((3, 2)), _neg_at(2), 1.0), r"^P_m\[2\]: must be positive semi-definite \(smallest eigenvalue -1\)$"),
    (lambda: learn.kf_predict(np.zeros((3, 2)), _P3, -1.0), r"^Q_KF: must be positive semi-definite"),
    (lambda: learn.kf_predict(np.zeros((3, 2)), _P3, np.ones(3)), r"^expected Q_KF of shape \(2,\)"),
    # kf_update
    (lambda: learn.kf_update(np.zeros(3), _P3, np.zeros((2, 2)), _I2, 1.0), r"^expected v_p of shape \(\*, \*\)"),
    (lambda: learn.kf_update(np.zeros((3, 2)), _P3, np.zeros((2, 2)), np.ones((2, 3)), 1.0), r"^expected Gd of shape \(\*, 2\)"),
    (lambda: learn.kf_update(np.zeros((3, 2)), _P3, np.zeros((3, 2)), _I2, 1.0), r"^expected z of shape \(2, 2\)"),
    (lambda: learn.kf_update(np.zeros((3, 2)), np.zeros((2, 2, 2)), np.zeros((2, 2)), _I2, 1.0), r"^expected P_p of shape \(3, 2, 2\)"),
    (lambda: learn.kf_update(np.zeros((3, 2)), _asym_at(0, 1e-8), np.zeros((2, 2)), _I2, 1.0), r"^P_p\[0\]: must be symmetric$"),
    (lambda: learn.kf_update(np.zeros((3, 2)), _P3, np.zeros((2, 2)), _I2, 0.0), r"^R_KF: must be positive definite"),
    (lambda: learn.kf_update(np.zeros((3, 2)), _P3, np.zeros((2, 2)), _I2, np.ones(3)), r"^expected R_KF of shape \(2,\)"),
    # kalman_trial
    (lambda: learn.kalman_trial(np.zeros(3), _P3, np.zeros((3, 2)), np.zeros((3, 1)), _I2, _B, _I2, 0.1, 1.0, True),
     r"^expected prior_mean of shape \(\*, \*\)"),
    (lambda: learn.kalman_trial(np.zeros((3, 2)), np.zeros((3, 2, 3)), np.zeros((3, 2)), np.zeros((3, 1)), _I2, _B, _I2, 0.1, 1.0, True),
     r"^expected prior_cov of shape \(3, 2, 2\)"),
    (lambda: learn.kalman_trial(np.zeros((3, 2)), _P3, np.zeros(3), np.zeros((3, 1)), _I2, _B, _I2, 0.1, 1.0, True),
     r"^expected x of shape \(\*, \*\)"),
    (lambda: learn.kalman_trial(np.zeros((3, 2)), _P3, np.zeros((4, 2)), np.zeros((4, 1)), _I2, _B, _I2, 0.1, 1.0, True),
     r"^x: has 4 samples but the prior \(prior_mean\) has 3"),
    (lambda: learn.kalman_trial(np.zeros((3, 2)), _P3, np.zeros((3, 2)), np.zeros((3, 1)), _I2, _B, _I2, -0.1, 1.0, True),
     r"^Q_KF: must be positive semi-definite"),
    (lambda: learn.kalman_trial(np.zeros((3, 2)), _P3, np.zeros((3, 2)), np.zeros((3, 1)), _I2, _B, _I2, -0.1, 1.0, False),
     r"^Q_KF: must be positive semi-definite"),
    # n_pieces, fit_matrix
    (lambda: learn.n_pieces(0, 0.01, 1.0), r"^K: must be positive"),
    (lambda: learn.n_pieces(2.5, 0.01, 1.0), r"^K: expected a positive integer"),
    (lambda: learn.n_pieces(3, 0.0, 1.0), r"^Ts: must be positive"),
    (lambda: learn.n_pieces(3, 0.01, 0.0), r"^T_v: must be positive"),
    (lambda: learn.fit_matrix(0, LAM, 1.0, 0.0), r"^s: must be positive"),
    (lambda: learn.fit_matrix(2.5, LAM, 1.0, 0.0), r"^s: expected a positive integer"),
    (lambda: learn.fit_matrix(S, 0.0, 1.0, 0.0), r"^lam: must be positive"),
    (lambda: learn.fit_matrix(S, LAM, 0.0, 0.0), r"^T_v: must be positive"),
    (lambda: learn.fit_matrix(S, LAM, 1.0, -1.0), r"^r: must be >= 0"),
    # fit_disturbance
    (lambda: learn.fit_disturbance(np.zeros(10), 0.01, 1.0, 0.1, S, LAM), r"^expected v of shape \(\*, \*\)"),
    (lambda: learn.fit_disturbance(np.zeros((0, 1)), 0.01, 1.0, 0.1, S, LAM), r"^v: needs at least one sample and one component, got shape \(0, 1\)"),
    (lambda: learn.fit_disturbance(np.zeros((3, 0)), 0.01, 1.0, 0.1, S, LAM), r"^v: needs at least one sample and one component, got shape \(3, 0\)"),
    (lambda: learn.fit_disturbance(np.zeros((10, 1)), 0.0, 1.0, 0.1, S, LAM), r"^Ts: must be positive"),
    (lambda: learn.fit_disturbance(np.zeros((10, 1)), 0.01, 0.0, 0.1, S, LAM), r"^T_v: must be positive"),
    (lambda: learn.fit_disturbance(np.zeros((10, 1)), 0.01, 1.0, -0.1, S, LAM), r"^r: must be >= 0"),
    (lambda: learn.fit_disturbance(np.zeros((10, 1)), 0.01, 1.0, 0.1, 0, LAM), r"^s: must be positive"),
    (lambda: learn.fit_disturbance(np.zeros((10, 1)), 0.01, 1.0, 0.1, S, 0.0), r"^lam: must be positive"),
    # _fit_args via disturbance_at and evaluate_fit
    (lambda: learn.disturbance_at(np.zeros(8), 1.0, 0.5, S, LAM), r"^expected eta_v of shape \(\*, \*\)"),
    (lambda: learn.disturbance_at(np.zeros((2, 7)), 1.0, 0.5, S, LAM), r"^eta_v: expected shape \(N_v, nv\*4\) with N_v >= 1, got \(2, 7\)$"),
    (lambda: learn.disturbance_at(np.zeros((0, 8)), 1.0, 0.5, S, LAM), r"^eta_v: expected shape"),
    (lambda: learn.disturbance_at(np.zeros((2, 0)), 1.0, 0.5, S, LAM), r"^eta_v: expected shape"),
    (lambda: learn.disturbance_at(np.zeros((2, 8)), 0.0, 0.5, S, LAM), r"^T_v: must be positive"),
    (lambda: learn.disturbance_at(np.zeros((2, 8)), 1.0, "a", S, LAM), r"^t: expected a numeric array"),
    (lambda: learn.evaluate_fit(np.zeros((2, 8)), 1.0, np.zeros((2, 2)), S, LAM), r"^t: expected a scalar or a 1-D array of times, got shape \(2, 2\)$"),
    (lambda: learn.evaluate_fit(np.zeros((2, 8)), 1.0, [0.2, -0.5], S, LAM), r"^t: times must be >= 0 \(the trajectory starts at 0\), got -0.5$"),
    (lambda: learn.evaluate_fit(np.zeros((2, 8)), 1.0, 0.5, 0, LAM), r"^s: must be positive"),
    (lambda: learn.evaluate_fit(np.zeros((2, 8)), 1.0, 0.5, S, -1.0), r"^lam: must be positive"),
]


@pytest.mark.parametrize("i", range(len(BAD)))
def test_each_check_names_its_argument(i):
    call, match = BAD[i]
    with pytest.raises(ConfigError, match=match):
        call()


def test_checks_accept_their_edges():
    learn.measurements(np.ones((2, 2)), np.ones((2, 1)), _I2, _B)  # K = 2 is enough
    v, P = learn.initial_prior(1, 1, 0.0)  # K = nv = 1, P0 = 0 is PSD
    assert v.shape == (1, 1) and P.shape == (1, 1, 1)
    # symmetric and PSD within the tolerances (1e-9 and 1e-10 of the largest entry)
    P_ok = _asym_at(1, 1e-10)
    P_ok[2] = np.diag([1.0, -1e-11])
    v_p, P_p = learn.kf_predict(np.zeros((3, 2)), P_ok, 0.0)
    np.testing.assert_array_equal(P_p, np.swapaxes(P_p, 1, 2))
    np.testing.assert_allclose(P_p[1], [[1.0, 0.5e-10], [0.5e-10, 1.0]], atol=1e-16)
    # an all-zero covariance is symmetric and PSD
    learn.kf_predict(np.zeros((3, 2)), np.zeros((3, 2, 2)), 0.0)
    learn.disturbance_at(np.zeros((1, 4)), 1.0, 0.0, S, LAM)  # t = 0, one piece


def test_initial_prior_values_and_writable():
    v, P = learn.initial_prior(4, 2, 2.0)
    np.testing.assert_array_equal(v, np.zeros((4, 2)))
    np.testing.assert_array_equal(P, np.broadcast_to(2.0 * _I2, (4, 2, 2)))
    P[0, 0, 0] = 5.0  # a copy, not a broadcast view
    assert P[1, 0, 0] == 2.0
    _, Pd = learn.initial_prior(2, 2, [1.0, 3.0])
    np.testing.assert_array_equal(Pd[1], np.diag([1.0, 3.0]))


def test_kf_predict_by_hand():
    rng = np.random.default_rng(0)
    v_m = rng.standard_normal((3, 2))
    v_p, P_p = learn.kf_predict(v_m, _P3, [[0.5, 0.1], [0.1, 0.2]])
    np.testing.assert_array_equal(v_p, v_m)
    assert v_p is not v_m
    np.testing.assert_allclose(P_p, _P3 + np.array([[0.5, 0.1], [0.1, 0.2]]))


def test_kf_update_against_explicit_inverses():
    rng = np.random.default_rng(7)
    K, n, nv = 4, 3, 2
    v_p = rng.standard_normal((K, nv))
    A = rng.standard_normal((K, nv, nv))
    P_p = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(nv)
    Gd = rng.standard_normal((n, nv))
    R = np.diag([0.5, 1.0, 2.0])
    z = rng.standard_normal((K - 1, n))
    v_m, P_m = learn.kf_update(v_p, P_p, z, Gd, [0.5, 1.0, 2.0])
    Ri = np.linalg.inv(R)
    for k in range(K - 1):
        Pm = np.linalg.inv(np.linalg.inv(P_p[k]) + Gd.T @ Ri @ Gd)  # (35)
        np.testing.assert_allclose(P_m[k], Pm, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(v_m[k], v_p[k] + Pm @ Gd.T @ Ri @ (z[k] - Gd @ v_p[k]), rtol=1e-9, atol=1e-12)  # (36)
    np.testing.assert_array_equal(v_m[-1], v_p[-1])
    np.testing.assert_allclose(P_m[-1], P_p[-1])
    # one sample: no measurement, the prior (symmetrized), as copies
    v1, P1 = learn.kf_update(v_p[:1], P_p[:1], np.zeros((0, n)), Gd, 1.0)
    np.testing.assert_array_equal(v1, v_p[:1])
    assert v1 is not v_p and np.shares_memory(v1, v_p) is False
    np.testing.assert_allclose(P1, P_p[:1])


def test_kalman_trial_first_and_later():
    rng = np.random.default_rng(3)
    K, n = 4, 2
    A, B, G = np.array([[0.0, 1.0], [-1.0, -0.3]]), np.array([[0.0], [1.0]]), np.eye(2)
    Ad, Bd, Gd = discretize(A, B, G, 0.05)
    x = rng.standard_normal((K, n))
    u = rng.standard_normal((K, 1))
    prior = (rng.standard_normal((K, 2)), _P3[:1].repeat(K, axis=0) * 0.3)
    z = learn.measurements(x, u, Ad, Bd)
    np.testing.assert_allclose(z, x[1:] - x[:-1] @ Ad.T - u[:-1] @ Bd.T)
    first = learn.kalman_trial(*prior, x, u, Ad, Bd, Gd, 0.2, 0.5, True)
    ref1 = learn.kf_update(*prior, z, Gd, 0.5)
    np.testing.assert_allclose(first[0], ref1[0])
    later = learn.kalman_trial(*prior, x, u, Ad, Bd, Gd, 0.2, 0.5, False)
    ref2 = learn.kf_update(*learn.kf_predict(*prior, 0.2), z, Gd, 0.5)
    np.testing.assert_allclose(later[0], ref2[0])
    np.testing.assert_allclose(later[1], ref2[1])
    assert np.max(np.abs(later[1] - first[1])) > 1e-3


def test_discretize_blocks():
    A = np.array([[0.0, 1.0], [-2.0, -0.5]])
    B = np.array([[0.0], [1.0]])
    G = np.array([[1.0, 0.0, 2.0], [0.0, 1.0, 0.0]])
    Ts = 0.1
    Ad, Bd, Gd = discretize(A, B, G, Ts)
    import scipy.linalg
    np.testing.assert_allclose(Ad, scipy.linalg.expm(A * Ts), rtol=1e-12)
    integ = si.quad_vec(lambda t: scipy.linalg.expm(A * t), 0.0, Ts, epsabs=1e-14)[0]
    np.testing.assert_allclose(Bd, integ @ B, atol=1e-12)
    np.testing.assert_allclose(Gd, integ @ G, atol=1e-12)


def test_n_pieces_edges():
    assert learn.n_pieces(100, 0.01, 0.5) == 2
    assert learn.n_pieces(3, 0.1, 0.1) == 3  # 0.30000000000000004 / 0.1: an integer
    assert learn.n_pieces(5, 0.1, 0.2) == 3  # 2.5 -> 3
    assert learn.n_pieces(1, 0.01, 1.0) == 1
    assert learn.n_pieces(1, 1000.0000005, 1.0) == 1000  # relative 5e-10 of 1000: the integer
    assert learn.n_pieces(1, 1000.00001, 1.0) == 1001
    assert learn.n_pieces(1, 1.0000000005, 1.0) == 1
    assert learn.n_pieces(1, 1.00001, 1.0) == 2


def _tau(t, s, lam):
    return basis.tau(float(t), s, lam)


def test_fit_matrix_and_solve_psd():
    T, r = 0.4, 0.02
    H = learn.fit_matrix(S, LAM, T, r)
    M = basis.M_lambda(S, LAM)
    J = si.quad_vec(lambda t: np.outer(_tau(t, S, LAM), _tau(t, S, LAM)), 0, T, epsabs=1e-14)[0]
    Jd = si.quad_vec(lambda t: np.outer(M @ _tau(t, S, LAM), M @ _tau(t, S, LAM)), 0, T, epsabs=1e-13)[0]
    np.testing.assert_allclose(H, J + r * Jd, atol=1e-10)
    np.testing.assert_array_equal(H, H.T)
    x = learn._solve_psd(np.diag([2.0, 1e-14]), np.array([[4.0], [1.0]]))
    np.testing.assert_allclose(x, [[2.0], [0.0]])
    x = learn._solve_psd(np.diag([2.0, 1e-12]), np.array([[4.0], [1.0]]))
    np.testing.assert_allclose(x, [[2.0], [1e12]])
    x = learn._solve_psd(np.diag([1e-14, 2.0]), np.array([[1.0, 1.0], [4.0, 2.0]]))
    np.testing.assert_allclose(x, [[0.0, 0.0], [2.0, 1.0]])


@pytest.mark.parametrize("r", [0.0, 0.01])
def test_fit_disturbance_against_quadrature(r):
    """Pieces that cut hold intervals (T_v = 0.25, Ts = 0.1), a short last piece (0.2 s)."""
    K, Ts, T_v = 7, 0.1, 0.25
    rng = np.random.default_rng(11)
    v = rng.standard_normal((K, 2))
    eta = learn.fit_disturbance(v, Ts, T_v, r, S, LAM)
    assert eta.shape == (3, 2 * S)
    M = basis.M_lambda(S, LAM)
    for j in range(3):
        t0, t1 = j * T_v, min((j + 1) * T_v, K * Ts)
        L = t1 - t0
        pts = [k * Ts - t0 for k in range(K + 1) if 0 < k * Ts - t0 < L]
        J = si.quad_vec(lambda t: np.outer(_tau(t, S, LAM), _tau(t, S, LAM)), 0, L, epsabs=1e-14, points=pts or None)[0]
        Jd = si.quad_vec(lambda t: np.outer(M @ _tau(t, S, LAM), M @ _tau(t, S, LAM)), 0, L, epsabs=1e-13)[0]
        for i in range(2):
            rhs = si.quad_vec(lambda t: v[min(int(np.floor((t + t0) / Ts + 1e-12)), K - 1), i] * _tau(t, S, LAM),
                              0, L, epsabs=1e-14, points=pts or None)[0]
            ref = np.linalg.solve(J + r * Jd, rhs)
            np.testing.assert_allclose(eta[j, i * S:(i + 1) * S], ref, rtol=1e-6, atol=1e-6 * np.max(np.abs(ref)))


def test_fit_disturbance_exact_piece_boundaries_and_constant():
    # K Ts = 1.0 = 4 T_v: four full pieces; a constant is fitted the same on each
    v = np.full((10, 1), 0.7)
    eta = learn.fit_disturbance(v, 0.1, 0.25, 0.0, S, LAM)
    assert eta.shape == (4, S)
    for j in range(1, 4):
        np.testing.assert_allclose(eta[j], eta[0], rtol=1e-9)
    np.testing.assert_allclose(learn.evaluate_fit(eta, 0.25, 0.1, S, LAM), [0.7], atol=0.05)


def test_disturbance_at_and_evaluate_fit_by_hand():
    rng = np.random.default_rng(5)
    T_v = 0.5
    eta = rng.standard_normal((3, 2 * S))
    for t in (0.0, 0.2, 0.5, 0.7, 1.2, 2.0):
        p = min(int(np.floor(t / T_v + 1e-12)), 2)
        dt = t - p * T_v
        Sm = basis.shift(S, LAM, dt)
        ref = np.concatenate([Sm @ eta[p, :S], Sm @ eta[p, S:]])
        np.testing.assert_allclose(learn.disturbance_at(eta, T_v, t, S, LAM), ref, atol=1e-12)
        val = np.array([_tau(dt, S, LAM) @ eta[p, :S], _tau(dt, S, LAM) @ eta[p, S:]])
        np.testing.assert_allclose(learn.evaluate_fit(eta, T_v, t, S, LAM), val, atol=1e-12)
    ts = np.array([0.1, 0.6, 0.6, 1.4])
    out = learn.disturbance_at(eta, T_v, ts, S, LAM)
    assert out.shape == (4, 2 * S)
    for i, t in enumerate(ts):
        np.testing.assert_allclose(out[i], learn.disturbance_at(eta, T_v, float(t), S, LAM), atol=1e-13)
    ev = learn.evaluate_fit(eta, T_v, ts, S, LAM)
    assert ev.shape == (4, 2)
    # just below a boundary, within the relative tolerance: the next piece, shifted by 0
    t_b = 0.5 * (1 - 1e-12)
    np.testing.assert_allclose(learn.evaluate_fit(eta, T_v, t_b, S, LAM),
                               [_tau(0.0, S, LAM) @ eta[1, :S], _tau(0.0, S, LAM) @ eta[1, S:]], atol=1e-9)
    t_c = 0.5 * (1 - 1e-6)  # further below: still piece 0
    np.testing.assert_allclose(learn.evaluate_fit(eta, T_v, t_c, S, LAM),
                               [_tau(t_c, S, LAM) @ eta[0, :S], _tau(t_c, S, LAM) @ eta[0, S:]], atol=1e-9)


def test_cov_stack_tolerances_are_relative_per_sample():
    P = _P3.copy()
    P[0] *= 1e6
    P[1] *= 1e-3
    P[1, 0, 1] += 1e-8  # 1e-5 of P[1]'s scale: asymmetric, whatever P[0] is
    with pytest.raises(ConfigError, match=r"^P_m\[1\]: must be symmetric$"):
        learn.kf_predict(np.zeros((3, 2)), P, 0.0)
    tiny = 1e-12 * _P3.copy()
    tiny[2, 1, 0] += 1e-20  # 1e-8 relative: asymmetric although tiny in absolute terms
    with pytest.raises(ConfigError, match=r"^P_m\[2\]: must be symmetric$"):
        learn.kf_predict(np.zeros((3, 2)), tiny, 0.0)
    big = 1e3 * _P3.copy()
    big[0, 0, 1] += 1e-7  # 1e-10 relative: symmetric enough
    big[1] = np.diag([1e3, -1e-8])  # -1e-11 relative: PSD enough
    learn.kf_predict(np.zeros((3, 2)), big, 0.0)


def test_posteriors_are_exactly_symmetric():
    rng = np.random.default_rng(21)
    K, n, nv = 6, 3, 3
    A = rng.standard_normal((K, nv, nv))
    P_p = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(nv)
    Gd = rng.standard_normal((n, nv))
    v_m, P_m = learn.kf_update(rng.standard_normal((K, nv)), P_p, rng.standard_normal((K - 1, n)), Gd, 0.7)
    np.testing.assert_array_equal(P_m, np.swapaxes(P_m, 1, 2))
    P1 = np.array([[[1.0, 0.3 + 1e-11], [0.3, 2.0]]])  # within the symmetry tolerance
    _, P1m = learn.kf_update(np.zeros((1, 2)), P1, np.zeros((0, 2)), _I2, 1.0)
    np.testing.assert_array_equal(P1m, np.swapaxes(P1m, 1, 2))


def test_more_edges():
    assert learn.n_pieces(1, 1.0000000015, 1.0) == 2  # 1.5e-9 above 1: beyond TIME_RTOL
    x = learn._solve_psd(np.diag([3.0, 1.0, 2.5e-13]), np.array([[3.0], [2.0], [1.0]]))
    np.testing.assert_allclose(x, [[1.0], [2.0], [0.0]])  # 2.5e-13 < 1e-13 x 3: dropped
    x = learn._solve_psd(np.diag([2.0, 1.5e-13]), np.array([[4.0], [1.0]]))
    np.testing.assert_allclose(x, [[2.0], [0.0]])
    eta = learn.fit_disturbance(np.ones((1, 1)), 0.1, 1.0, 0.0, S, LAM)  # one sample is enough
    assert eta.shape == (1, S) and np.all(np.isfinite(eta))
    out = learn.disturbance_at(np.ones((2, 1)), 1.0, 0.5, 1, LAM)  # s = 1: width 1 is valid
    np.testing.assert_allclose(out, [np.exp(-LAM * 0.5)])
