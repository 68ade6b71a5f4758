"""The trial chain of Section V as ``lmpc learn`` wires it, recomputed by hand.

Two flights are written as artifacts and learned with :func:`lmpc_cli.stages.run_learn`
(trial 1 from the prior P0, trial 2 from trial 1's file). The test recomputes, with its own
matrices and the paper's formulas written literally (explicit inverses):

* the ZOH discretization (32) from the exponential of the augmented matrix,
* the measurements z[k] = x[k+1] - A_d x[k] - B_d u[k] (below (34)),
* the prediction (34) at trial 2, P_p = P_m + Q_KF, and the updates (35)-(36),
* the last sample's treatment (it has no z: its posterior is its prior, and for the fit (38)
  its estimate is held from the sample before, README "Design choices"),
* the fit (37)-(39) per piece of length T_v, with J_v and the regularizer integrated by
  Gauss-Legendre quadrature (not the Lyapunov equation the code uses), and the ZOH
  projection integrated exactly per hold interval,
* the shift (27) of the fitted coefficients used by (40)/(41).

Tolerances: the filter involves matrices with condition numbers below ~1e3 (P0 = I,
G_d^T R_KF^-1 G_d ~ 10), so 1e-9 relative covers rounding; the fit compares two
quadratures of the same integrals, exact to ~1e-13, and a normal matrix of condition ~1e6.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from lmpc_cli import artifacts as art
from lmpc_cli import basis, learn, stages
from lmpc_cli.config import load_config
from tests.helpers import CONFIGS

K = 150  # 1.5 s at 100 Hz: two pieces of T_v = 1 s, the second one 0.5 s long


@pytest.fixture(scope="module")
def cfg():
    return load_config(CONFIGS / "circle.yaml")


def _zoh(A, B, G, Ts):
    n, m, nv = A.shape[0], B.shape[1], G.shape[1]
    Z = np.zeros((n + m + nv, n + m + nv))
    Z[:n, :n], Z[:n, n:n + m], Z[:n, n + m:] = A, B, G
    E = scipy.linalg.expm(Z * Ts)
    return E[:n, :n], E[:n, n:n + m], E[:n, n + m:]


def _flight(cfg, x, u, trial):
    model = cfg.model
    t = np.arange(K) * cfg.controller.Ts
    zeros = np.zeros(K)
    return art.Flight(plan_sha256="0" * 64, plant="linear", controller="pmpc", solver="gfdg", seed=trial,
                      trial=trial, status="completed", status_reason="", t=t, x=x, u=u,
                      x_ref=np.zeros_like(x), u_ref=np.zeros_like(u), x_true=None, solve_s=zeros,
                      iterations=np.ones(K, dtype=np.int64), step_s=zeros,
                      deadline_miss=np.zeros(K, dtype=bool), converged=np.ones(K, dtype=bool),
                      config_yaml=cfg.to_yaml(), model=model)


def _simulate(cfg, v, rng):
    """States of the discretized model (32) driven by random inputs and the disturbance v."""
    model = cfg.model
    Ad, Bd, Gd = _zoh(model.A, model.B, model.G, cfg.controller.Ts)
    u = 0.05 * rng.standard_normal((K, model.m))
    x = np.zeros((K, model.n))
    x[0] = 1e-3 * rng.standard_normal(model.n)
    x[0, :3] += [0.3, -0.2, 1.0]  # an absolute position: z is unchanged by it (learn.measurements)
    for k in range(K - 1):
        x[k + 1] = Ad @ x[k] + Bd @ u[k] + Gd @ v[k] + 1e-4 * rng.standard_normal(model.n)
    return x, u


def _kf_by_hand(v_p, P_p, z, Gd, R):
    """(35)-(36) written literally; the last sample (no z) keeps its prior."""
    Ri = np.linalg.inv(R)
    v_m, P_m = v_p.copy(), P_p.copy()
    for k in range(z.shape[0]):
        P_m[k] = np.linalg.inv(np.linalg.inv(P_p[k]) + Gd.T @ Ri @ Gd)
        v_m[k] = v_p[k] + P_m[k] @ Gd.T @ Ri @ (z[k] - Gd @ v_p[k])
    return v_m, P_m


def _fit_by_hand(v, Ts, T_v, r, s, lam):
    """(37)-(39) per piece and component: quadrature for J_v and the regularizer."""
    M = basis.M_lambda(s, lam)
    Kv = v.shape[0]
    T_end = Kv * Ts
    N_v = int(np.ceil(T_end / T_v - 1e-9))
    xg, wg = np.polynomial.legendre.leggauss(60)
    out = []
    for j in range(N_v):
        T_j = min((j + 1) * T_v, T_end) - j * T_v
        tq = 0.5 * T_j * (xg + 1.0)
        tau_q = basis.tau(tq, s, lam)  # (Q, s)
        dtau_q = tau_q @ M.T  # d tau / dt = M tau, eq. (3)
        w = 0.5 * T_j * wg
        Jv = (tau_q * w[:, None]).T @ tau_q  # (39)
        Jd = (dtau_q * w[:, None]).T @ dtau_q  # int tau' tau'^T, the regularizer of (37)
        rhs = np.zeros((v.shape[1], s))
        for k in range(Kv):
            a, b = k * Ts - j * T_v, (k + 1) * Ts - j * T_v
            a, b = max(a, 0.0), min(b, T_j)
            if b <= a + 1e-12:
                continue
            # int_a^b tau dt = M^-1 (tau(b) - tau(a)), from (3)
            rhs += np.outer(v[k], np.linalg.solve(M, basis.tau(b, s, lam) - basis.tau(a, s, lam)))
        eta = np.linalg.solve(Jv + r * Jd, rhs.T).T  # (38), one row per component
        out.append(eta.reshape(-1))
    return np.array(out)


@pytest.fixture(scope="module")
def two_trials(cfg, tmp_path_factory):
    rng = np.random.default_rng(13)
    nv = cfg.model.nv
    t = np.arange(K) * cfg.controller.Ts
    v1 = 0.2 * np.sin(2 * np.pi * t[:, None] / 1.3 + np.arange(nv)[None, :])
    v2 = v1 + 0.05 * np.cos(2 * np.pi * t[:, None] / 0.7)[:, [0] * nv]  # the disturbance changes a little
    d = tmp_path_factory.mktemp("learn")
    x1, u1 = _simulate(cfg, v1, rng)
    x2, u2 = _simulate(cfg, v2, rng)
    art.write_flight(d / "f1.h5", _flight(cfg, x1, u1, 1), cfg.model)
    art.write_flight(d / "f2.h5", _flight(cfg, x2, u2, 2), cfg.model)
    l1 = stages.run_learn(d / "f1.h5", d / "l1.h5")
    l2 = stages.run_learn(d / "f2.h5", d / "l2.h5", prior=d / "l1.h5")
    return (x1, u1), (x2, u2), l1, l2, art.read_learned(d / "l2.h5")


def test_two_trials_by_hand(cfg, two_trials):
    """(32)-(36) over two trials: trial 1 from N(0, P0), trial 2 from the prediction (34)."""
    (x1, u1), (x2, u2), l1, l2, l2_file = two_trials
    model, lc = cfg.model, cfg.learning
    Ad, Bd, Gd = _zoh(model.A, model.B, model.G, cfg.controller.Ts)
    nv = model.nv
    z1 = x1[1:] - x1[:-1] @ Ad.T - u1[:-1] @ Bd.T
    z2 = x2[1:] - x2[:-1] @ Ad.T - u2[:-1] @ Bd.T
    # trial 1: the prior is N(0, P0) itself, not passed through (34)
    v_p1 = np.zeros((K, nv))
    P_p1 = np.broadcast_to(lc.P0, (K, nv, nv)).copy()
    v_m1, P_m1 = _kf_by_hand(v_p1, P_p1, z1, Gd, lc.R_KF)
    assert l1.trial == 1
    np.testing.assert_allclose(l1.v_mean, v_m1, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(l1.v_var, P_m1, rtol=1e-9, atol=1e-15)
    # trial 2: the prediction (34) v_p = v_m, P_p = P_m + Q_KF, then (35)-(36)
    v_m2, P_m2 = _kf_by_hand(v_m1, P_m1 + lc.Q_KF[None], z2, Gd, lc.R_KF)
    assert l2.trial == 2
    np.testing.assert_allclose(l2.v_mean, v_m2, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(l2.v_var, P_m2, rtol=1e-9, atol=1e-15)
    # the last sample has no measurement: it carries the predicted prior
    np.testing.assert_allclose(l2.v_var[-1], lc.P0 + lc.Q_KF, rtol=1e-12)
    np.testing.assert_allclose(l2.v_mean[-1], 0.0, atol=0.0)
    # what was written is what was returned
    np.testing.assert_allclose(l2_file.v_mean, l2.v_mean, rtol=0, atol=0)
    np.testing.assert_allclose(l2_file.eta_v, l2.eta_v, rtol=0, atol=0)


def test_prediction_matters_at_trial_2(cfg, two_trials):
    """The hand chain is discriminative: without (34) the trial-2 estimate would differ a lot."""
    (x1, u1), (x2, u2), l1, l2, _ = two_trials
    model, lc = cfg.model, cfg.learning
    Ad, Bd, Gd = _zoh(model.A, model.B, model.G, cfg.controller.Ts)
    z2 = x2[1:] - x2[:-1] @ Ad.T - u2[:-1] @ Bd.T
    v_skip, _ = _kf_by_hand(l1.v_mean, l1.v_var, z2, Gd, lc.R_KF)
    assert np.max(np.abs(v_skip - l2.v_mean)) > 1e-3


def test_fit_holds_the_last_sample(cfg, two_trials):
    """(37)-(39) on the posterior mean with its last sample held from the one before."""
    _, _, l1, l2, _ = two_trials
    lc, b = cfg.learning, cfg.basis
    for lr in (l1, l2):
        v_fit = lr.v_mean.copy()
        v_fit[-1] = v_fit[-2]
        want = _fit_by_hand(v_fit, cfg.controller.Ts, lc.T_v, lc.r, b.s, b.lam)
        assert lr.eta_v.shape == want.shape == (2, cfg.model.nv * b.s)
        np.testing.assert_allclose(lr.eta_v, want, rtol=1e-7, atol=1e-9 * np.max(np.abs(want)))
        # keeping the prior (zero mean) at the last sample would change the last piece visibly
        v_prior = lr.v_mean.copy()
        other = _fit_by_hand(v_prior, cfg.controller.Ts, lc.T_v, lc.r, b.s, b.lam)
        assert np.max(np.abs(other[1] - want[1])) > 1e3 * 1e-9 * np.max(np.abs(want))


def test_fit_of_a_basis_function_is_exact_without_regularization():
    """(38) with r = 0 reproduces a signal in the span of the basis (up to the ZOH error).

    A held sample of tau(t)^T c over 1 ms differs from it by O(Ts |d/dt|): 1e-3 relative here.
    """
    s, lam, Ts = 5, 5.0, 1e-4
    c = np.array([0.3, -0.2, 0.1, 0.05, -0.02])
    t = np.arange(10000) * Ts + 0.5 * Ts  # midpoints: the hold error is then O(Ts^2)
    v = (basis.tau(t, s, lam) @ c)[:, None]
    eta = learn.fit_disturbance(v, Ts, 1.0, 0.0, s, lam)
    np.testing.assert_allclose(eta[0], c, atol=1e-6)


def test_disturbance_at_is_the_shift_27():
    """eta_v(t) = (I_nv kron expm(M^T (t - p T_v))) eta_v,p, p = floor(t / T_v)."""
    s, lam, T_v, nv = 4, 5.0, 1.0, 3
    rng = np.random.default_rng(1)
    eta = rng.standard_normal((3, nv * s))
    M = basis.M_lambda(s, lam)
    for t in (0.0, 0.37, 1.0, 1.999, 2.5, 3.4):  # 3.4: beyond the fit, the last piece continues
        p = min(int(np.floor(t / T_v + 1e-12)), 2)
        want = np.kron(np.eye(nv), scipy.linalg.expm(M.T * (t - p * T_v))) @ eta[p]
        np.testing.assert_allclose(learn.disturbance_at(eta, T_v, t, s, lam), want, rtol=1e-12, atol=1e-14)
        # and its value now is the fitted signal (30) at t
        np.testing.assert_allclose(np.kron(np.eye(nv), basis.tau0(s, lam)) @ want,
                                   learn.evaluate_fit(eta, T_v, t, s, lam), rtol=1e-10, atol=1e-12)
