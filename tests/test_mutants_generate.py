"""Mutation-testing tests of lmpc_cli.generate's helpers (issue 13): sample_plan, verify_plan,
fit_errors, check_size, the window lookup and projection, and the KKT solve, against formulas
written out here (explicit basis evaluation, quadrature, np.linalg.solve) on one short plan.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.integrate as si

from lmpc_cli import basis
from lmpc_cli import generate as gen
from lmpc_cli.config import load_config
from lmpc_cli.errors import ConfigError
from lmpc_cli.trajectories import Desired
from tests.helpers import CONFIGS, write_config


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    d = tmp_path_factory.mktemp("mut_gen")
    cfg = load_config(write_config(d, CONFIGS / "circle.yaml",
                                   trajectory={"kind": "circle", "diameter": 0.2, "period": 1.0,
                                               "lead_in": 0.3, "lead_out": 0.2}))
    return gen.generate(cfg)


def test_sample_plan_by_hand(plan):
    s, lam, T = plan.s, plan.lam, plan.T
    n, m = plan.model.n, plan.model.m
    t = np.array([0.0, 0.5 * T, T, T * (1 - 1e-12), 2.5 * T, plan.N * T + 0.3])
    x, u = gen.sample_plan(plan.eta_x, plan.eta_u, plan.x_b, T, t, s, lam)
    for i, ti in enumerate(t):
        j = min(int(np.floor(ti / T + 1e-9)), plan.N - 1)
        tau = basis.tau(ti - j * T, s, lam)
        np.testing.assert_allclose(x[i], plan.eta_x[j].reshape(n, s) @ tau + plan.x_b[j], atol=1e-12)
        np.testing.assert_allclose(u[i], plan.eta_u[j].reshape(m, s) @ tau, atol=1e-12)


def test_verify_plan_measures_each_residual(plan):
    base = gen.verify_plan(plan)
    assert base["sampling_error"] <= 1e-12 and base["dynamics_residual"] <= 1e-9
    s, lam, T = plan.s, plan.lam, plan.T
    n, m = plan.model.n, plan.model.m
    # a kink in the states at the start of interval 2: state continuity
    ex = plan.eta_x.copy()
    ex[2] += 0.01 * np.repeat(np.eye(n)[0], s)
    p1 = dataclasses.replace(plan, eta_x=ex)
    r1 = gen.verify_plan(p1)
    E0 = np.kron(np.eye(n), basis.tau0(s, lam)[None, :])
    ET = np.kron(np.eye(n), basis.tau(T, s, lam)[None, :])
    sc = (ex[1:] @ E0.T + plan.x_b[1:]) - (ex[:-1] @ ET.T + plan.x_b[:-1])
    assert r1["state_continuity"] == pytest.approx(np.max(np.abs(sc)), rel=1e-12)
    assert r1["state_continuity"] > 1e-3
    A_x = np.kron(plan.model.A, np.eye(s)) - np.kron(np.eye(n), basis.M_lambda(s, lam).T)
    B_u, G_v = np.kron(plan.model.B, np.eye(s)), np.kron(plan.model.G, np.eye(s))
    dyn = ex @ A_x.T + plan.eta_u @ B_u.T + plan.eta_v @ G_v.T
    scale = max(np.max(np.abs(ex)), np.max(np.abs(plan.eta_u)))
    assert r1["dynamics_residual"] == pytest.approx(np.max(np.abs(dyn)) / scale, rel=1e-9)
    assert r1["sampling_error"] > 1e-4  # plan.x no longer the coefficients' samples
    # inputs scaled up: input continuity and the box at the instants and between them
    eu = 3.0 * plan.eta_u
    r2 = gen.verify_plan(dataclasses.replace(plan, eta_u=eu))
    U0 = np.kron(np.eye(m), basis.tau0(s, lam)[None, :])
    UT = np.kron(np.eye(m), basis.tau(T, s, lam)[None, :])
    ic = eu[1:] @ U0.T - eu[:-1] @ UT.T
    assert r2["input_continuity"] == pytest.approx(np.max(np.abs(ic)), rel=1e-12, abs=1e-15)
    F = np.kron(np.eye(m), np.atleast_2d(basis.tau(plan.t_constraints, s, lam)))
    w = eu @ F.T
    lbw, ubw = np.repeat(plan.model.u_min, F.shape[0] // m), np.repeat(plan.model.u_max, F.shape[0] // m)
    v_inst = max(np.max(lbw - w), np.max(w - ubw), 0.0)
    assert r2["box_violation_instants"] == pytest.approx(v_inst, rel=1e-12)
    tg = np.arange(0.0, T, 1e-3)
    ug = np.einsum("ks,jms->jkm", basis.tau(tg, s, lam), eu.reshape(plan.N, m, s))
    v_b = max(np.max(plan.model.u_min - ug), np.max(ug - plan.model.u_max), 0.0)
    assert r2["box_violation_between"] == pytest.approx(v_b, rel=1e-12)
    assert v_inst > 0 and v_b >= v_inst - 1e-12
    # the lower side of the box, and the scale of the dynamics residual from eta_x
    eu = -3.0 * plan.eta_u
    ex4 = 5.0 * plan.eta_x
    r4 = gen.verify_plan(dataclasses.replace(plan, eta_u=eu, eta_x=ex4))
    w = eu @ F.T
    assert r4["box_violation_instants"] == pytest.approx(max(np.max(lbw - w), np.max(w - ubw), 0.0), rel=1e-12)
    ug = np.einsum("ks,jms->jkm", basis.tau(tg, s, lam), eu.reshape(plan.N, m, s))
    assert r4["box_violation_between"] == pytest.approx(
        max(np.max(plan.model.u_min - ug), np.max(ug - plan.model.u_max), 0.0), rel=1e-12)
    dyn = ex4 @ A_x.T + eu @ B_u.T + plan.eta_v @ G_v.T
    scale = max(np.max(np.abs(ex4)), np.max(np.abs(eu)))
    assert r4["dynamics_residual"] == pytest.approx(np.max(np.abs(dyn)) / scale, rel=1e-9)
    # a single interval: no continuity to check
    one = dataclasses.replace(plan, eta_x=plan.eta_x[:1], eta_u=plan.eta_u[:1], eta_v=plan.eta_v[:1],
                              x_b=plan.x_b[:1])
    r3 = gen.verify_plan(dataclasses.replace(one, t=plan.t[:5], x=plan.x[:5], u=plan.u[:5]))
    assert r3["state_continuity"] == 0.0 and r3["input_continuity"] == 0.0


def test_fit_errors_by_hand(plan):
    names = plan.model.state_names
    ix, iy = names.index("x"), names.index("y")
    t0, t1 = 0.3, 1.3
    K = plan.t.size
    x_des = plan.desired_x.copy()
    desired = Desired(plan.t, np.where(np.isfinite(x_des), x_des, np.nan), (t0, t1))
    out = gen.fit_errors(plan, desired)
    err = plan.x - plan.desired_x
    task = (plan.t >= t0 - 1e-9) & (plan.t <= t1 + 1e-9)
    d = np.hypot(err[:, ix], err[:, iy])
    assert out["rms_xy_task_m"] == pytest.approx(np.sqrt(np.mean(d[task] ** 2)), rel=1e-12)
    assert out["max_xy_task_m"] == pytest.approx(np.max(d[task]), rel=1e-12)
    assert out["rms_xy_all_m"] == pytest.approx(np.sqrt(np.mean(d ** 2)), rel=1e-12)
    assert out["rms_xy_all_m"] != out["rms_xy_task_m"]
    spec = np.flatnonzero(desired.specified)
    assert out["rms_fit_states"] == ",".join(names[i] for i in spec)
    np.testing.assert_allclose(out["rms_fit"], np.sqrt(np.mean(err[task][:, spec] ** 2, axis=0)), rtol=1e-12)
    assert K > task.sum()


def test_check_size_edges():
    gen.check_size(10, 0.5, 10)
    gen.check_size(10**9, 0.5, None)
    with pytest.raises(ConfigError, match=r"^cfg\.yaml: trajectory: 11 intervals of T = 0\.5 s \(5\.5 s\) exceed "
                                          r"the limit of 10 intervals \(5 s\)"):
        gen.check_size(11, 0.5, 10, "cfg.yaml")
    with pytest.raises(ConfigError, match=r"^config: trajectory: 3 intervals"):
        gen.check_size(3, 1.0, 2)


def test_window_lookup_and_projection():
    t = np.array([0.0, 0.1, 0.25, 0.4, 0.7])
    x = np.stack([np.sin(3 * t), np.full(5, np.nan), t ** 2], axis=1)
    look = gen._WindowLookup(Desired(t, x, (0.0, 0.7)))
    np.testing.assert_array_equal(look.idx, [0, 2])
    np.testing.assert_array_equal(look.inside(0.1, 0.4), [0.25])  # open interval
    np.testing.assert_array_equal(look.inside(0.05, 0.7), [0.1, 0.25, 0.4])
    assert look.inside(0.3, 0.2).size == 0
    q = np.array([0.05, 0.3, 1.0, -0.1])
    a = look.at(q)
    np.testing.assert_allclose(a[:, 0], np.interp(q, t, x[:, 0]))
    np.testing.assert_allclose(a[:, 2], np.interp(q, t, x[:, 2]))
    assert np.all(np.isnan(a[:, 1])) and a.shape == (4, 3)
    s, lam, W, t_j, beta = 4, 3.0, 0.5, 0.15, 0.4
    x_b = np.array([0.2, 0.0, -0.1])
    P = gen._window_projection(look, t_j, W, x_b, s, lam, beta)
    assert P.shape == (3, s)
    np.testing.assert_array_equal(P[1], 0.0)
    for i in (0, 2):
        ref = si.quad_vec(lambda r: np.exp(-2 * beta * r) * (np.interp(r + t_j, t, x[:, i]) - x_b[i])
                          * basis.tau(float(r), s, lam), 0.0, W, points=[0.1, 0.25, 0.55 - t_j],
                          epsabs=1e-14)[0]
        np.testing.assert_allclose(P[i], ref, atol=1e-11)


def test_kkt_solve_and_rank_deficiency():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((5, 5))
    H = A @ A.T + np.eye(5)
    f = rng.standard_normal(5)
    C = rng.standard_normal((2, 5))
    d = rng.standard_normal(2)
    e = gen._kkt(H, f, C, d)
    K = np.block([[H, C.T], [C, np.zeros((2, 2))]])
    np.testing.assert_allclose(e, np.linalg.solve(K, np.concatenate([-f, d]))[:5], rtol=1e-10)
    # dependent, inconsistent rows: no solution
    C2 = np.vstack([C[0], C[0]])
    assert gen._kkt(H, f, C2, np.array([1.0, 2.0])) is None
    # dependent but consistent rows: the least-squares fallback solves it
    e2 = gen._kkt(H, f, C2, np.array([1.0, 1.0]))
    assert e2 is not None
    np.testing.assert_allclose(C2 @ e2, [1.0, 1.0], atol=1e-9)
    np.testing.assert_allclose((H @ e2 + f) - C2.T @ np.linalg.lstsq(C2.T, H @ e2 + f, rcond=None)[0], 0, atol=1e-8)
