"""Generation with a learned disturbance (Section III and (40)), checked from the paper's formulas.

A plan of the Flying Platform is generated with a learned disturbance eta_v (a Learned
artifact with random smooth coefficients). The test rebuilds, independently of generate.py:

* the disturbance of each interval: the fit's piece p = floor(jT / T_v) shifted by (27);
* (40) with A_x, B_u and G_v = G kron I_s written here from the model's A, B, G;
* (12)/(29) exactly: integrating dx/dt = A x + B u~(t) + G v~(t) over an interval with the
  matrix exponential of the augmented system (x, tau), tau' = M_lambda tau, reaches the plan's
  state at the interval's end, without the Kronecker identities of (10);
* (24) and the continuity (21)-(22) with matrices built here, and the offsets x_b,j of
  Section III (x_des at the end of window j for the states with A x_e = 0);
* the fit (19) on the first intervals: the KKT system of (19) subject to (40) and (24) or
  (21)-(22), with J_s of (17) and the linear term of (16) computed by Gauss-Legendre
  quadrature on every 1 ms piece of the (piecewise-linear) desired trajectory, with the
  start weight e^{-2 beta t} (README "Design choices"), has the plan's interval as solution.

Tolerances: residuals are relative to the largest coefficient and rounding-level (1e-9); the
exponential integration and the quadrature are exact to ~1e-12; the KKT comparison is limited
by the conditioning of (19) (weights 1e4 against 1e-4), 1e-6 relative.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from lmpc_cli import artifacts as art
from lmpc_cli import basis
from lmpc_cli.generate import generate
from tests.helpers import circle_variant


@pytest.fixture(scope="module")
def cfg(tmp_path_factory):
    return circle_variant(tmp_path_factory.mktemp("gen"), period=2.0, lead_in=0.2, lead_out=0.3)


@pytest.fixture(scope="module")
def learned(cfg):
    model, b, Ts = cfg.model, cfg.basis, cfg.controller.Ts
    d = cfg.trajectory.desired(model.state_names)
    N = int(np.ceil(d.duration / cfg.generation.T - 1e-9))
    K = N * int(round(cfg.generation.T / Ts))
    T_v = cfg.learning.T_v
    N_v = int(np.ceil(K * Ts / T_v - 1e-9))
    rng = np.random.default_rng(40)
    eta_v = 0.05 * rng.standard_normal((N_v, model.nv * b.s))
    return art.Learned(trial=1, T_v=T_v, r=cfg.learning.r, flight_sha256="0" * 64, G=model.G,
                       v_mean=np.zeros((K, model.nv)), v_var=np.zeros((K, model.nv, model.nv)),
                       eta_v=eta_v, s=b.s, lam=b.lam, Ts=Ts, model_fingerprint=model.fingerprint(),
                       config_yaml=cfg.to_yaml())


@pytest.fixture(scope="module")
def plan(cfg, learned):
    return generate(cfg, learned=learned)


def _mats(model, s, lam):
    M = basis.M_lambda(s, lam)
    I_s = np.eye(s)
    A_x = np.kron(model.A, I_s) - np.kron(np.eye(model.n), M.T)
    return M, A_x, np.kron(model.B, I_s), np.kron(model.G, I_s)


def test_disturbance_of_each_interval_is_the_shifted_fit(plan, learned):
    """eta_v,j = (I_nv kron expm(M^T (jT - p T_v))) eta_v,p, p = floor(jT / T_v): (27) for (40)."""
    M = basis.M_lambda(plan.s, plan.lam)
    nv = plan.model.nv
    for j in range(plan.N):
        t = j * plan.T
        p = min(int(np.floor(t / learned.T_v + 1e-9)), learned.eta_v.shape[0] - 1)
        want = np.kron(np.eye(nv), scipy.linalg.expm(M.T * (t - p * learned.T_v))) @ learned.eta_v[p]
        np.testing.assert_allclose(plan.eta_v[j], want, rtol=1e-10, atol=1e-13)


def test_dynamics_40_with_G_written_out(plan, learned):
    """A_x eta_x,j + B_u eta_u,j + (G kron I_s) eta_v,j = 0 for every interval, eq. (40)."""
    model = plan.model
    _, A_x, B_u, G_v = _mats(model, plan.s, plan.lam)
    assert np.max(np.abs(plan.eta_v)) > 1e-2  # the disturbance is there and matters
    for j in range(plan.N):
        r = A_x @ plan.eta_x[j] + B_u @ plan.eta_u[j] + G_v @ plan.eta_v[j]
        assert np.max(np.abs(r)) <= 1e-9 * max(np.max(np.abs(plan.eta_x[j])), 1e-3)
        # without the disturbance term the residual is large: (20) alone does not hold
        assert np.max(np.abs(G_v @ plan.eta_v[j])) > 1e3 * np.max(np.abs(r))


def test_interval_integrates_the_ode_29(plan):
    """x(T) of dx/dt = A x + B u~ + G v~ from x(0), integrated exactly, is the plan's x at T.

    With u~ = E_u tau, v~ = E_v tau (E the (m, s), (nv, s) coefficient blocks) and tau' = M tau,
    (x, tau) obeys a linear ODE: exp([[A, B E_u + G E_v], [0, M]] T) maps (x(0), tau(0)).
    """
    model, s, lam, T = plan.model, plan.s, plan.lam, plan.T
    n = model.n
    M = basis.M_lambda(s, lam)
    for j in (0, 5, plan.N // 2, plan.N - 1):
        Eu = plan.eta_u[j].reshape(model.m, s)
        Ev = plan.eta_v[j].reshape(model.nv, s)
        Ex = plan.eta_x[j].reshape(n, s)
        Z = np.zeros((n + s, n + s))
        Z[:n, :n], Z[:n, n:], Z[n:, n:] = model.A, model.B @ Eu + model.G @ Ev, M
        x0 = Ex @ basis.tau(0.0, s, lam)
        xT = (scipy.linalg.expm(Z * T) @ np.r_[x0, basis.tau(0.0, s, lam)])[:n]
        np.testing.assert_allclose(xT, Ex @ basis.tau(T, s, lam), atol=1e-10 * max(1.0, np.max(np.abs(Ex))))


def test_start_continuity_and_offsets(plan, cfg):
    """(24) at j = 0, (21)-(22) for j >= 1, and x_b,j = x_des((j + N_pred) T) on the offset states."""
    model, s, lam, T = plan.model, plan.s, plan.lam, plan.T
    n, m = model.n, model.m
    t0, tT = basis.tau(0.0, s, lam), basis.tau(T, s, lam)
    E0, ET = np.kron(np.eye(n), t0[None, :]), np.kron(np.eye(n), tT[None, :])
    U0, UT = np.kron(np.eye(m), t0[None, :]), np.kron(np.eye(m), tT[None, :])
    d = cfg.trajectory.desired(model.state_names)
    x_des0 = np.nan_to_num(d.x[0])
    np.testing.assert_allclose(E0 @ plan.eta_x[0], x_des0 - plan.x_b[0], atol=1e-10)  # (24)
    for j in range(1, plan.N):
        np.testing.assert_allclose(E0 @ plan.eta_x[j] + plan.x_b[j], ET @ plan.eta_x[j - 1] + plan.x_b[j - 1],
                                   atol=1e-9)  # (21)
        np.testing.assert_allclose(U0 @ plan.eta_u[j], UT @ plan.eta_u[j - 1], atol=1e-9)  # (22)
    # offsets: states with A x_e = 0 that are specified (x, y, z, yaw of the Flying Platform)
    names = model.state_names
    off = [names.index(c) for c in ("x", "y", "z", "yaw")]
    assert all(np.allclose(model.A[:, i], 0.0) for i in off)
    W = plan.N_pred * T
    for j in range(plan.N):
        np.testing.assert_allclose(plan.x_b[j, off], d.at(np.array([j * T + W]))[0, off], atol=1e-12)
        others = np.setdiff1d(np.arange(n), off)
        np.testing.assert_allclose(plan.x_b[j, others], 0.0, atol=0.0)


def _fit_terms(cfg, d, t_j, x_b, s, lam):
    """J_s of (17) and the linear term of (16), weighted by e^{-2 beta t}, by quadrature."""
    gen = cfg.generation
    W, beta = gen.N_pred * gen.T, gen.beta
    xg, wg = np.polynomial.legendre.leggauss(4)
    edges = np.unique(np.r_[0.0, d.t[(d.t > t_j) & (d.t < t_j + W)] - t_j, W])
    a, b = edges[:-1, None], edges[1:, None]
    tq = (0.5 * (b - a) * (xg[None, :] + 1) + a).ravel()
    wq = (0.5 * (b - a) * wg[None, :]).ravel() * np.exp(-2 * beta * tq)
    tau_q = basis.tau(tq, s, lam)
    J = (tau_q * wq[:, None]).T @ tau_q
    xbar = d.at(tq + t_j) - x_b[None, :]
    spec = d.specified
    Qb = gen.Q_bar.copy()
    Qb[~spec, :] = 0.0
    Qb[:, ~spec] = 0.0
    xbar[:, ~spec] = 0.0
    c = ((xbar @ Qb.T * wq[:, None]).T @ tau_q).reshape(-1)  # state-major: (Q_bar xbar)_i tau
    return J, c, Qb


@pytest.mark.parametrize("j", [0, 1, 2])
def test_fit_19_with_disturbance_is_the_kkt_solution(plan, cfg, j):
    """The plan's interval j solves (19) s.t. (40) and (24) (j = 0) or (21)-(22) (given j - 1)."""
    model, s, lam, T = plan.model, plan.s, plan.lam, plan.T
    n, m = model.n, model.m
    _, A_x, B_u, G_v = _mats(model, s, lam)
    d = cfg.trajectory.desired(model.state_names)
    J, c, Qb = _fit_terms(cfg, d, j * T, plan.x_b[j], s, lam)
    t0, tT = basis.tau(0.0, s, lam), basis.tau(T, s, lam)
    E0, ET = np.kron(np.eye(n), t0[None, :]), np.kron(np.eye(n), tT[None, :])
    U0, UT = np.kron(np.eye(m), t0[None, :]), np.kron(np.eye(m), tT[None, :])
    nx, nu = n * s, m * s
    H = scipy.linalg.block_diag(np.kron(Qb, J), np.kron(cfg.generation.R_bar, J))
    C = [np.hstack([A_x, B_u])]
    dd = [-G_v @ plan.eta_v[j]]
    if j == 0:
        C.append(np.hstack([E0, np.zeros((n, nu))]))
        dd.append(np.nan_to_num(d.x[0]) - plan.x_b[0])
    else:
        C += [np.hstack([E0, np.zeros((n, nu))]), np.hstack([np.zeros((m, nx)), U0])]
        dd += [ET @ plan.eta_x[j - 1] + plan.x_b[j - 1] - plan.x_b[j], UT @ plan.eta_u[j - 1]]
    C, dd = np.vstack(C), np.concatenate(dd)
    # the box (23) must be inactive here for the equality-constrained KKT system to apply
    Tc = np.atleast_2d(basis.tau(plan.t_constraints, s, lam))
    w = np.kron(np.eye(m), Tc) @ plan.eta_u[j]
    assert np.all(w < np.repeat(model.u_max, Tc.shape[0]) - 1e-6)
    assert np.all(w > np.repeat(model.u_min, Tc.shape[0]) + 1e-6)
    Kkt = np.block([[H, C.T], [C, np.zeros((C.shape[0], C.shape[0]))]])
    lin = np.r_[c, np.zeros(nu)]  # the linear term of (16) is in eta_x only
    z = np.linalg.solve(Kkt, np.r_[lin, dd])[:nx + nu]
    z_plan = np.r_[plan.eta_x[j], plan.eta_u[j]]
    assert np.max(np.abs(C @ z_plan - dd)) <= 1e-9
    # (19) is badly conditioned in the input directions (cond(KKT) ~ 1e11: R_bar = 1e-4 against
    # Q_bar = 1e4), so the coefficients are compared through the objective: for feasible z_plan,
    # f(z_plan) - f(z*) = 1/2 (z_plan - z*)^T H (z_plan - z*) >= 0, the H-weighted distance.
    # Both points reach the optimum to rounding (~1e-15 relative measured); 1e-11 leaves margin.
    f = lambda v: 0.5 * v @ H @ v - lin @ v  # noqa: E731
    assert abs(f(z_plan) - f(z)) <= 1e-11 * abs(f(z))
    # and the fitted trajectory of the specified states agrees (weighted by Q_bar, 1e-7 relative)
    dx = (z_plan - z)[:nx]
    assert dx @ np.kron(Qb, J) @ dx <= 1e-14 * (z[:nx] @ np.kron(Qb, J) @ z[:nx])
