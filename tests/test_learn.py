"""Tests of lmpc_cli.learn: Section V, eqs. (32)-(39), Algorithm 1.

Layers: closed forms (scalar Kalman recursions, the batch posterior, the
steady-state Riccati variance); cross-method checks (cont2discrete and
integration, the covariance form of the update, quadrature of (38));
convergence (the zero-order-hold error is first order in Ts); end-to-end
recovery on a simulated linear system; error paths.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st

from lmpc_cli import basis, learn
from lmpc_cli.errors import ConfigError
from lmpc_cli.models import discretize

S, LAM = 5, 5.0


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------

def _cov_form_update(v_p, P_p, z, Gd, R):
    """The textbook covariance form of (35)-(36), for one k."""
    Sm = Gd @ P_p @ Gd.T + R
    Kg = np.linalg.solve(Sm, Gd @ P_p).T
    return v_p + Kg @ (z - Gd @ v_p), P_p - Kg @ Gd @ P_p


def _scalar_x_for_z(z, a, b, u):
    """States x with x[k+1] - a x[k] - b u[k] = z[k] (scalar system)."""
    x = np.zeros(len(z) + 1)
    for k, zk in enumerate(z):
        x[k + 1] = a * x[k] + b * u[k] + zk
    return x[:, None]


def _random_system(rng, n=4, m=2, nv=2):
    A = rng.normal(size=(n, n)) - 2.0 * np.eye(n)
    B = rng.normal(size=(n, m))
    G = rng.normal(size=(n, nv))
    return A, B, G


def _v_true(t):
    return np.stack([np.sin(2.0 * t), 0.5 * np.cos(3.0 * t) + 0.2], axis=1)


# --------------------------------------------------------------------------
# discretization (32)
# --------------------------------------------------------------------------

def test_discretize_matches_cont2discrete_and_simulation():
    rng = np.random.default_rng(0)
    A, B, G = _random_system(rng, n=4, m=3, nv=2)
    Ts = 0.02
    Ad, Bd, Gd = discretize(A, B, G, Ts)
    sysd = scipy.signal.cont2discrete((A, np.hstack([B, G]), np.eye(4), np.zeros((4, 5))), Ts,
                                      method="zoh")
    np.testing.assert_allclose(Ad, sysd[0], rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.hstack([Bd, Gd]), sysd[1], rtol=0, atol=1e-13)

    # a fine simulation with u and v held over the period
    x0, u, v = rng.normal(size=4), rng.normal(size=3), rng.normal(size=2)
    sol = scipy.integrate.solve_ivp(lambda t, x: A @ x + B @ u + G @ v, (0.0, Ts), x0,
                                    method="DOP853", rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(sol.y[:, -1], Ad @ x0 + Bd @ u + Gd @ v, rtol=0, atol=1e-11)


# --------------------------------------------------------------------------
# the Kalman filter (34)-(36): closed forms
# --------------------------------------------------------------------------

def test_kf_scalar_constant_measurements_Q0_equals_batch_posterior():
    # x[k+1] = a x[k] + b u[k] + g v[k] + n; z[k] = c for every k and trial.
    a, b, g = 0.9, 0.3, 0.05
    P0, R, c, K, N = 2.0, 1e-4, 0.02, 6, 7
    rng = np.random.default_rng(1)
    Ad, Bd, Gd = np.array([[a]]), np.array([[b]]), np.array([[g]])
    mean, cov = learn.initial_prior(K, 1, P0)
    for i in range(1, N + 1):
        u = rng.normal(size=(K, 1))
        x = _scalar_x_for_z(np.full(K - 1, c), a, b, u[:, 0])
        mean, cov = learn.kalman_trial(mean, cov, x, u, Ad, Bd, Gd, 0.0, R, first_trial=(i == 1))
        # batch Bayesian posterior after i identical measurements, prior N(0, P0)
        P_i = 1.0 / (1.0 / P0 + i * g * g / R)
        v_i = P_i * i * g * c / R
        np.testing.assert_allclose(cov[:-1, 0, 0], P_i, rtol=1e-12)
        np.testing.assert_allclose(mean[:-1, 0], v_i, rtol=1e-12)
        # the last sample has no measurement: it keeps the prior
        assert mean[-1, 0] == 0.0 and cov[-1, 0, 0] == P0
    # many trials: the posterior tends to the least-squares value c / g
    np.testing.assert_allclose(mean[0, 0], c / g, rtol=1e-2)


def test_kf_scalar_Qpos_riccati_by_hand_and_steady_state():
    g, R, Q, P0 = 0.05, 1e-4, 0.1, 1.0
    Gd = np.array([[g]])
    K = 3
    z = np.array([[0.01], [0.03]])  # K - 1 measurements, the same in every trial
    mean, cov = learn.initial_prior(K, 1, P0)
    m_hand, P_hand = np.zeros(K - 1), np.full(K - 1, P0)
    h = g * g / R
    for i in range(1, 201):
        if i > 1:
            mean, cov = learn.kf_predict(mean, cov, Q)
            P_hand = P_hand + Q  # (34)
        mean, cov = learn.kf_update(mean, cov, z, Gd, R)
        P_new = 1.0 / (1.0 / P_hand + h)  # (35)
        m_hand = m_hand + P_new * g / R * (z[:, 0] - g * m_hand)  # (36)
        P_hand = P_new
        if i <= 5:
            np.testing.assert_allclose(cov[:-1, 0, 0], P_hand, rtol=1e-12)
            np.testing.assert_allclose(mean[:-1, 0], m_hand, rtol=1e-12)
    # steady state: P = 1/(1/(P+Q) + h)  <=>  h P^2 + h Q P - Q = 0
    P_ss = (-h * Q + np.sqrt((h * Q) ** 2 + 4.0 * h * Q)) / (2.0 * h)
    np.testing.assert_allclose(cov[:-1, 0, 0], P_ss, rtol=1e-10)
    np.testing.assert_allclose(mean[:-1, 0], z[:, 0] / g, rtol=1e-10)
    # the last sample: only the predictions, P0 + 199 Q
    np.testing.assert_allclose(cov[-1, 0, 0], P0 + 199 * Q, rtol=1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 4), nv=st.integers(1, 4))
def test_kf_update_equals_covariance_form(seed, n, nv):
    rng = np.random.default_rng(seed)
    K = 4
    Gd = rng.normal(size=(n, nv))
    Rh = rng.normal(size=(n, n))
    R = Rh @ Rh.T + 0.1 * np.eye(n)
    Ph = rng.normal(size=(K, nv, nv))
    P_p = Ph @ np.swapaxes(Ph, 1, 2) + 0.1 * np.eye(nv)
    v_p = rng.normal(size=(K, nv))
    z = rng.normal(size=(K - 1, n))
    v_m, P_m = learn.kf_update(v_p, P_p, z, Gd, R)
    for k in range(K - 1):
        v_ref, P_ref = _cov_form_update(v_p[k], P_p[k], z[k], Gd, R)
        np.testing.assert_allclose(v_m[k], v_ref, rtol=1e-9, atol=1e-9 * np.abs(v_ref).max())
        np.testing.assert_allclose(P_m[k], P_ref, rtol=1e-9, atol=1e-9 * np.abs(P_p[k]).max())
        # the paper's information form (35), where it is well conditioned
        np.testing.assert_allclose(
            P_m[k], np.linalg.inv(np.linalg.inv(P_p[k]) + Gd.T @ np.linalg.solve(R, Gd)),
            rtol=1e-8, atol=1e-9 * np.abs(P_p[k]).max())
    np.testing.assert_array_equal(v_m[-1], v_p[-1])
    np.testing.assert_array_equal(P_m[-1], P_p[-1])


def test_kf_update_singular_information_large_and_singular_prior():
    # nv = 3 disturbances seen through n = 2 states: Gd^T R^-1 Gd is singular.
    rng = np.random.default_rng(2)
    Gd = rng.normal(size=(2, 3))
    R = 1e-6 * np.eye(2)
    K = 2
    null = np.linalg.svd(Gd)[2][-1]  # Gd @ null = 0
    for p in (1.0, 1e6, 1e10):
        v_p, P_p = learn.initial_prior(K, 3, p)
        z = rng.normal(size=(1, 2))
        v_m, P_m = learn.kf_update(v_p, P_p, z, Gd, R)
        assert np.all(np.isfinite(P_m)) and np.linalg.eigvalsh(P_m[0]).min() > -1e-12 * p
        # the unobserved direction keeps its prior variance, relative 1e-9
        np.testing.assert_allclose(null @ P_m[0] @ null, p, rtol=1e-9)
        # the mean explains the measurement (R small against p |Gd|^2)
        np.testing.assert_allclose(Gd @ v_m[0], z[0], rtol=0, atol=1e-5 * np.abs(z).max())
        if p > 1:
            # large prior: minimum-norm least squares
            np.testing.assert_allclose(v_m[0], np.linalg.pinv(Gd) @ z[0], rtol=0, atol=1e-7)
    # accuracy of the observed block when the null space is a coordinate axis (so that no
    # rotation mixes the 1e14 entry into the 1e-6 ones): machine precision, for any p
    Gs = rng.normal(size=(2, 2))
    G_axis = np.hstack([Gs, np.zeros((2, 1))])
    for p in (1.0, 1e6, 1e14):
        v_p, P_p = learn.initial_prior(K, 3, p)
        z = rng.normal(size=(1, 2))
        v_m, P_m = learn.kf_update(v_p, P_p, z, G_axis, R)
        P_obs = np.linalg.inv(Gs.T @ Gs / 1e-6 + np.eye(2) / p)
        np.testing.assert_allclose(P_m[0, :2, :2], P_obs, rtol=1e-12)
        np.testing.assert_allclose(v_m[0, :2], P_obs @ Gs.T @ z[0] / 1e-6, rtol=1e-12)
        assert P_m[0, 2, 2] == pytest.approx(p, rel=1e-14) and v_m[0, 2] == 0.0
    # a singular (PSD) prior: the posterior stays in its range; covariance form agrees
    Lh = rng.normal(size=(3, 2))
    P_sing = np.broadcast_to(Lh @ Lh.T, (K, 3, 3)).copy()
    v_p = rng.normal(size=(K, 3))
    z = rng.normal(size=(1, 2))
    v_m, P_m = learn.kf_update(v_p, P_sing, z, Gd, R)
    v_ref, P_ref = _cov_form_update(v_p[0], P_sing[0], z[0], Gd, R)
    np.testing.assert_allclose(v_m[0], v_ref, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(P_m[0], P_ref, rtol=0, atol=1e-9)


# --------------------------------------------------------------------------
# end to end: a simulated linear system
# --------------------------------------------------------------------------

def _simulate(Ad, Bd, Gd, v, u, rng, R=None):
    K, n = u.shape[0], Ad.shape[0]
    x = np.zeros((K, n))
    x[0] = rng.normal(size=n)
    for k in range(K - 1):
        x[k + 1] = Ad @ x[k] + Bd @ u[k] + Gd @ v[k]
        if R is not None:
            x[k + 1] += rng.multivariate_normal(np.zeros(n), R)
    return x


def test_end_to_end_one_trial_tiny_R_recovers_v():
    rng = np.random.default_rng(3)
    A, B, G = _random_system(rng)
    Ts, K = 0.01, 300
    Ad, Bd, Gd = discretize(A, B, G, Ts)
    v = _v_true(np.arange(K) * Ts)
    u = rng.normal(size=(K, 2))
    x = _simulate(Ad, Bd, Gd, v, u, rng)
    prior = learn.initial_prior(K, 2, 1.0)
    v_m, P_m = learn.kalman_trial(*prior, x, u, Ad, Bd, Gd, 0.1, 1e-14 * np.eye(4), first_trial=True)
    # prior bias ~ R / (|Gd|^2 P0) ~ 1e-10, rounding of z ~ 1e-16 / |Gd| ~ 1e-14
    np.testing.assert_allclose(v_m[:-1], v[:-1], rtol=0, atol=1e-8)
    assert np.all(P_m[:-1] < 1e-8)
    np.testing.assert_array_equal(v_m[-1], 0.0)


def test_noisy_trials_variance_decreases_as_predicted():
    rng = np.random.default_rng(4)
    A, B, G = _random_system(rng)
    Ts, K, P0, n_trials = 0.01, 300, 1.0, 5
    R = 1e-8 * np.eye(4)
    Ad, Bd, Gd = discretize(A, B, G, Ts)
    v = _v_true(np.arange(K) * Ts)
    H = Gd.T @ np.linalg.solve(R, Gd)
    mean, cov = learn.initial_prior(K, 2, P0)
    traces, rms = [], []
    for i in range(1, n_trials + 1):
        u = rng.normal(size=(K, 2))
        x = _simulate(Ad, Bd, Gd, v, u, rng, R=R)
        mean, cov = learn.kalman_trial(mean, cov, x, u, Ad, Bd, Gd, 0.0, R, first_trial=(i == 1))
        # with Q_KF = 0 the information adds up: P_m^i = (P0^-1 I + i H)^-1
        P_pred = np.linalg.inv(np.eye(2) / P0 + i * H)
        np.testing.assert_allclose(cov[:-1], np.broadcast_to(P_pred, (K - 1, 2, 2)), rtol=1e-9)
        traces.append(np.trace(P_pred))
        err = mean[:-1] - v[:-1]
        rms.append(np.sqrt(np.mean(err ** 2)))
        # the errors are consistent with the covariance: NEES ~ chi2(2)/1 on average;
        # 299 samples give a standard deviation of the mean of 0.12, bounds ~4 sigma
        nees = np.mean(np.einsum("ki,ij,kj->k", err, np.linalg.inv(P_pred), err))
        assert 1.5 < nees < 2.5, (i, nees)
    assert np.all(np.diff(traces) < 0)
    # the error shrinks like 1/sqrt(i): from trial 1 to 5 by about sqrt(5)
    assert 1.6 < rms[0] / rms[-1] < 3.2, rms


# --------------------------------------------------------------------------
# the fit (37)-(39)
# --------------------------------------------------------------------------

def _held(v, Ts):
    K = v.shape[0]
    return lambda t: v[min(int(np.floor(t / Ts)), K - 1)]


def test_exact_fit_agrees_with_quadrature():
    # Ts does not divide T_v: piece boundaries fall inside hold intervals;
    # K Ts = 1.2 s gives N_v = 5 pieces, the last 0.2 s long.
    rng = np.random.default_rng(5)
    Ts, T_v, K, nv, r = 0.03, 0.25, 40, 2, 0.05
    v = rng.normal(size=(K, nv))
    eta = learn.fit_disturbance(v, Ts, T_v, r, S, LAM)
    assert eta.shape == (5, nv * S)
    vh = _held(v, Ts)
    M = basis.M_lambda(S, LAM)
    for j in range(5):
        T_j = min((j + 1) * T_v, K * Ts) - j * T_v
        pts = [k * Ts - j * T_v for k in range(K + 1) if 0 < k * Ts - j * T_v < T_j]
        rhs, _ = scipy.integrate.quad_vec(
            lambda t: np.outer(vh(t + j * T_v), basis.tau(t, S, LAM)), 0.0, T_j,
            points=pts, epsabs=1e-15, epsrel=1e-13)
        J, _ = scipy.integrate.quad_vec(lambda t: np.outer(basis.tau(t, S, LAM), basis.tau(t, S, LAM)),
                                        0.0, T_j, epsabs=1e-15, epsrel=1e-13)
        eta_q = np.linalg.solve(J + r * M @ J @ M.T, rhs.T).T.ravel()
        np.testing.assert_allclose(eta[j], eta_q, rtol=0, atol=1e-10 * max(1.0, np.abs(eta_q).max()))


def _zoh_recovery_error(Ts, T_v=1.0, n_pieces=3, seed=6):
    rng = np.random.default_rng(seed)
    nv = 2
    eta_true = rng.normal(size=(n_pieces, nv * S))
    K = int(round(n_pieces * T_v / Ts))
    v = learn.evaluate_fit(eta_true, T_v, np.arange(K) * Ts, S, LAM)
    eta = learn.fit_disturbance(v, Ts, T_v, 0.0, S, LAM)
    return eta, eta_true


def test_zoh_recovery_first_order_in_Ts(capsys):
    Ts = 0.01
    eta1, eta_true = _zoh_recovery_error(Ts)
    eta2, _ = _zoh_recovery_error(Ts / 2)
    e1 = np.abs(eta1 - eta_true).max()
    e2 = np.abs(eta2 - eta_true).max()
    ratio = e1 / e2
    with capsys.disabled():
        print(f"\nZOH recovery: max |eta - eta_true| = {e1:.3e} at Ts = {Ts}, "
              f"{e2:.3e} at Ts/2, ratio {ratio:.3f}")
    assert 1.7 < ratio < 2.3
    # within the zero-order-hold error: |delta|_2 <= |v_held - v|_L2 / sqrt(lambda_min(J_v)),
    # |v_held - v|_L2 <= sqrt(T_v) Ts max|v'| on each piece
    T_v = 1.0
    J = basis.gramian(S, LAM, T_v)
    M = basis.M_lambda(S, LAM)
    tt = np.linspace(0.0, T_v, 2001)
    for j in range(eta_true.shape[0]):
        for i in range(2):
            blk = slice(i * S, (i + 1) * S)
            dv_max = np.abs(basis.tau(tt, S, LAM) @ (M.T @ eta_true[j, blk])).max()
            bound = np.sqrt(T_v) * Ts * dv_max / np.sqrt(np.linalg.eigvalsh(J).min())
            assert np.linalg.norm(eta1[j, blk] - eta_true[j, blk]) <= bound


def _roughness(eta, T_v, K, Ts):
    """Integral of the squared derivative of the fit: sum_j eta^T M J_j M^T eta per component."""
    M = basis.M_lambda(S, LAM)
    total = 0.0
    for j, e in enumerate(eta):
        T_j = min((j + 1) * T_v, K * Ts) - j * T_v
        D = M @ basis.gramian(S, LAM, T_j) @ M.T
        for blk in e.reshape(-1, S):
            total += blk @ D @ blk
    return total


def test_regularized_fit_is_smoother():
    rng = np.random.default_rng(7)
    Ts, T_v, K = 0.01, 0.5, 230
    v = np.sin(np.arange(K) * Ts * 3.0)[:, None] + 0.3 * rng.normal(size=(K, 2))
    eta0 = learn.fit_disturbance(v, Ts, T_v, 0.0, S, LAM)
    eta1 = learn.fit_disturbance(v, Ts, T_v, 0.1, S, LAM)
    rough0, rough1 = _roughness(eta0, T_v, K, Ts), _roughness(eta1, T_v, K, Ts)
    assert rough1 < 0.5 * rough0
    # cross-check the roughness integral with a numerical derivative on one piece
    t = np.linspace(0.0, T_v, 20001)
    d = np.gradient(basis.evaluate(eta1[0], t, S, LAM), t, axis=0)
    D = basis.M_lambda(S, LAM) @ basis.gramian(S, LAM, T_v) @ basis.M_lambda(S, LAM).T
    blocks = eta1[0].reshape(-1, S)
    np.testing.assert_allclose(scipy.integrate.trapezoid(d ** 2, t, axis=0),
                               [b @ D @ b for b in blocks], rtol=1e-4)


def test_disturbance_at_matches_evaluate_fit():
    rng = np.random.default_rng(8)
    Ts, T_v, K = 0.01, 0.7, 250
    v = rng.normal(size=(K, 3))
    eta = learn.fit_disturbance(v, Ts, T_v, 0.1, S, LAM)
    t = np.concatenate([rng.uniform(0.0, K * Ts, 50), np.arange(4) * T_v, [K * Ts + 0.3]])
    shifted = learn.disturbance_at(eta, T_v, t, S, LAM)
    assert shifted.shape == (len(t), 3 * S)
    via_shift = shifted.reshape(len(t), 3, S) @ basis.tau0(S, LAM)
    np.testing.assert_allclose(via_shift, learn.evaluate_fit(eta, T_v, t, S, LAM), rtol=0, atol=1e-11)
    # the shifted coefficients continue the fit: tau(theta)^T eta(t) = v_fit(t + theta) in the piece
    t0, theta = 0.9, 0.3  # both in piece 1 = [0.7, 1.4)
    cont = basis.evaluate(learn.disturbance_at(eta, T_v, t0, S, LAM), theta, S, LAM)
    np.testing.assert_allclose(cont, learn.evaluate_fit(eta, T_v, t0 + theta, S, LAM), atol=1e-11)
    # scalar t
    assert learn.disturbance_at(eta, T_v, 0.3, S, LAM).shape == (3 * S,)
    assert learn.evaluate_fit(eta, T_v, 0.3, S, LAM).shape == (3,)


def test_piece_boundaries():
    rng = np.random.default_rng(9)
    Ts, T_v = 0.01, 1.0
    # K Ts = 6 s exactly (in floating point 6.000000000000001 or so): 6 pieces, not 7
    assert learn.n_pieces(600, Ts, T_v) == 6
    assert learn.n_pieces(650, Ts, T_v) == 7
    assert learn.n_pieces(3, 0.1, 1.0) == 1
    v = rng.normal(size=(650, 2))
    eta = learn.fit_disturbance(v, Ts, T_v, 0.1, S, LAM)
    assert eta.shape == (7, 2 * S)
    # each piece is the fit of its own samples; the last, 0.5 s long, is fitted over 0.5 s
    for j in range(7):
        alone = learn.fit_disturbance(v[100 * j:100 * (j + 1)], Ts, T_v, 0.1, S, LAM)
        np.testing.assert_allclose(eta[j], alone[0], rtol=0, atol=1e-11)
    M = basis.M_lambda(S, LAM)
    J = basis.gramian(S, LAM, 0.5)
    rhs = basis.zoh_projection(np.arange(51) * Ts, v[600:], S, LAM)
    np.testing.assert_allclose(eta[6], np.linalg.solve(J + 0.1 * M @ J @ M.T, rhs.T).T.ravel(),
                               rtol=0, atol=1e-10)
    # at a boundary (also computed as k Ts), the piece starting there, unshifted
    for t in (2.0, 200 * Ts, 300 * Ts, 3.0 - 1e-13):
        np.testing.assert_allclose(learn.disturbance_at(eta, T_v, t, S, LAM),
                                   eta[int(round(t))], rtol=0, atol=1e-9)
    # beyond the end: the last piece, extrapolated
    np.testing.assert_allclose(learn.disturbance_at(eta, T_v, 7.5, S, LAM),
                               basis.shift_coeffs(eta[6], basis.shift(S, LAM, 1.5)), atol=1e-14)


def test_fit_of_a_very_short_last_piece_is_finite():
    # K Ts = 2.002 s with T_v = 1: a 2 ms last piece; J_v is numerically singular there
    v = np.ones((1001, 1))
    eta = learn.fit_disturbance(v, 0.002, 1.0, 0.0, S, LAM)
    assert eta.shape == (3, S) and np.all(np.isfinite(eta))
    np.testing.assert_allclose(learn.evaluate_fit(eta, 1.0, 2.001, S, LAM), [1.0], atol=1e-3)


# --------------------------------------------------------------------------
# error paths
# --------------------------------------------------------------------------

_I2 = np.eye(2)


@pytest.mark.parametrize("call, match", [
    (lambda: discretize(np.ones((2, 3)), np.ones((2, 1)), _I2, 0.01), r"expected A of shape"),
    (lambda: discretize(_I2, np.ones((3, 1)), _I2, 0.01), r"expected B of shape \(2, \*\)"),
    (lambda: discretize(_I2, np.ones((2, 1)), _I2, 0.0), r"Ts: must be positive"),
    (lambda: learn.measurements(np.ones((1, 2)), np.ones((1, 1)), _I2, np.ones((2, 1))), r"x: needs at least 2"),
    (lambda: learn.measurements(np.ones((5, 2)), np.ones((4, 1)), _I2, np.ones((2, 1))), r"expected u of shape \(5, 1\)"),
    (lambda: learn.kf_predict(np.zeros((3, 2)), np.zeros((3, 2, 2)), [[1.0, 0.5], [0.0, 1.0]]), r"Q_KF: must be symmetric"),
    (lambda: learn.kf_predict(np.zeros((3, 2)), np.zeros((3, 2, 2)), -1.0), r"Q_KF: must be positive semi-definite"),
    (lambda: learn.kf_predict(np.zeros((3, 2)), np.zeros((3, 2, 3)), 1.0), r"expected P_m of shape \(3, 2, 2\)"),
    (lambda: learn.kf_update(np.zeros((3, 2)), np.ones((3, 2, 2)) * np.eye(2), np.zeros((2, 2)), _I2, 0.0), r"R_KF: must be positive definite"),
    (lambda: learn.kf_update(np.zeros((3, 2)), np.ones((3, 2, 2)) * np.eye(2), np.zeros((3, 2)), _I2, 1.0), r"expected z of shape \(2, 2\)"),
    (lambda: learn.kf_update(np.zeros((3, 2)), -np.ones((3, 2, 2)) * np.eye(2), np.zeros((2, 2)), _I2, 1.0), r"P_p\[0\]: must be positive semi-definite"),
    (lambda: learn.kf_update(np.zeros((3, 2)), np.ones((3, 2, 2)) * np.eye(2), np.full((2, 2), np.nan), _I2, 1.0), r"z: contains NaN"),
    (lambda: learn.initial_prior(0, 2, 1.0), r"K: must be positive"),
    (lambda: learn.initial_prior(4, 2, [1.0, -1.0]), r"P0: must be positive semi-definite"),
    (lambda: learn.kalman_trial(*learn.initial_prior(4, 2, 1.0), np.zeros((5, 2)), np.zeros((5, 1)), _I2, np.ones((2, 1)), _I2, 0.1, 1.0, True), r"x: has 5 samples"),
    (lambda: learn.fit_disturbance(np.zeros((10, 1)), 0.01, 1.0, -0.1, S, LAM), r"r: must be >= 0"),
    (lambda: learn.fit_disturbance(np.zeros((10, 1)), 0.01, 0.0, 0.1, S, LAM), r"T_v: must be positive"),
    (lambda: learn.fit_disturbance(np.zeros((10, 1)), -0.01, 1.0, 0.1, S, LAM), r"Ts: must be positive"),
    (lambda: learn.fit_disturbance(np.full((10, 1), np.inf), 0.01, 1.0, 0.1, S, LAM), r"v: contains NaN"),
    (lambda: learn.fit_disturbance(np.zeros(10), 0.01, 1.0, 0.1, S, LAM), r"expected v of shape \(\*, \*\)"),
    (lambda: learn.fit_disturbance(np.zeros((10, 1)), 0.01, 1.0, 0.1, 0, LAM), r"s: must be positive"),
    (lambda: learn.disturbance_at(np.zeros((2, 7)), 1.0, 0.5, S, LAM), r"eta_v: expected shape \(N_v, nv\*5\)"),
    (lambda: learn.disturbance_at(np.zeros((2, 10)), 1.0, -0.5, S, LAM), r"t: times must be >= 0"),
    (lambda: learn.evaluate_fit(np.zeros((2, 10)), 1.0, np.zeros((2, 2)), S, LAM), r"t: expected a scalar or a 1-D"),
    (lambda: learn.evaluate_fit(np.zeros((2, 10)), 1.0, 0.5, S, -1.0), r"lam: must be positive"),
])
def test_bad_arguments_raise_config_error(call, match):
    with pytest.raises(ConfigError, match=match):
        call()
