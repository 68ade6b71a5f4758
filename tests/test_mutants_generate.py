"""Mutation-testing tests of lmpc_cli.generate's helpers (issue 13): sample_plan, verify_plan,
fit_errors, check_size, the window lookup and projection, and the KKT solve, against formulas
written out here (explicit basis evaluation, quadrature, np.linalg.solve) on one short plan;
generate() on small configs; and the branches of _solve_interval, _kkt, _ill_conditioned and
_diagnose on QPs built with a known optimum (KKT certificates, cvxpy as an independent solver).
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
from tests.helpers import CONFIGS, circle_variant, laguerre_tau, write_config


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


def test_sample_plan_takes_a_boundary_from_the_interval_starting_there():
    """t = jT belongs to interval j (jT <= t < (j+1)T), also where t / T rounds below j (0.15 /
    0.05 = 2.9999999999999996): on a plan whose intervals do not join (random coefficients and
    offsets), x(jT) is interval j's start tau(0)^T eta_x,j + x_b,j, not interval j-1's end."""
    rng = np.random.default_rng(5)
    N, n, m, s, lam, T = 4, 2, 1, 3, 5.0, 0.05
    eta_x, eta_u, x_b = rng.standard_normal((N, n * s)), rng.standard_normal((N, m * s)), rng.standard_normal((N, n))
    assert 0.15 / T < 3.0
    t = np.array([0.0, 0.05, 0.1, 0.15, 0.17, 0.2, 0.31])
    j = np.array([0, 1, 2, 3, 3, 3, 3])  # times past the last interval use the last one
    x, u = gen.sample_plan(eta_x, eta_u, x_b, T, t, s, lam)
    for i in range(t.size):
        tau = laguerre_tau(t[i] - j[i] * T, s, lam)[0]  # (2)
        np.testing.assert_allclose(x[i], eta_x[j[i]].reshape(n, s) @ tau + x_b[j[i]], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(u[i], eta_u[j[i]].reshape(m, s) @ tau, rtol=1e-12, atol=1e-12)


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


def _hand_plan(names, t, x, desired_x):
    """What fit_errors reads of a plan: the model's state names, t, x and desired_x."""
    from types import SimpleNamespace

    return SimpleNamespace(model=SimpleNamespace(state_names=names), t=t, x=x, desired_x=desired_x)


def test_fit_errors_task_edges_models_without_xy_and_no_specified_state():
    """Samples within 1e-9 s of the task's edges are inside it (here exactly 1e-9 s outside); a
    model with x but no y (the rail of configs/rail_1d.yaml), or y but no x, has no xy figures;
    a trajectory that specifies no state has an empty fit."""
    t = np.array([0.0, 1.0 - 1e-9, 1.5, 2.0 + 1e-9, 3.0])
    err = np.array([5.0, 1.0, 2.0, 3.0, 7.0])  # x - x_des of the first state
    des = np.stack([np.zeros(5), np.full(5, np.nan)], axis=1)
    x = des + np.stack([err, np.zeros(5)], axis=1)
    for names in (("x", "vx"), ("vy", "y")):
        out = gen.fit_errors(_hand_plan(names, t, x, des), Desired(t, des, (1.0, 2.0)))
        assert not any(k.startswith("rms_xy") or k.startswith("max_xy") for k in out), out
        assert out["rms_fit_states"] == names[0]
        np.testing.assert_allclose(out["rms_fit"], [np.sqrt((1.0 + 4.0 + 9.0) / 3.0)], rtol=1e-15)
    xy = np.stack([err, np.zeros(5)], axis=1)
    out = gen.fit_errors(_hand_plan(("x", "y"), t, xy, np.zeros((5, 2))), Desired(t, np.zeros((5, 2)), (1.0, 2.0)))
    assert out["max_xy_task_m"] == 3.0 and out["rms_xy_task_m"] == pytest.approx(np.sqrt(14.0 / 3.0), rel=1e-15)
    none = np.full((5, 2), np.nan)
    out = gen.fit_errors(_hand_plan(("x", "vx"), t, x, none), Desired(t, none, (1.0, 2.0)))
    assert out["rms_fit_states"] == "" and out["rms_fit"].shape == (0,) and out["rms_fit"].dtype == float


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


# ----------------------------------------------------------------------------- generate() itself
# Every test below generates its own plan: mutmut runs, for a mutant, only the tests that called
# the mutated function, and a module fixture counts as called by its first test only.


def _mats(model, s, lam):
    """A_x, B_u, G_v of (10)/(31), E0/ET/U0/UT of (7), written here from the model."""
    M = basis.M_lambda(s, lam)
    n, m = model.n, model.m
    A_x = np.kron(model.A, np.eye(s)) - np.kron(np.eye(n), M.T)
    t0, tT = basis.tau(0.0, s, lam), basis.tau
    return A_x, np.kron(model.B, np.eye(s)), np.kron(model.G, np.eye(s)), t0, tT


def test_file_trajectory_shorter_than_T_relative_path_no_offset_state(tmp_path, monkeypatch):
    """A CSV beside the config (relative path, resolved against the config's folder, not the
    working directory), 0.04 s long (< T: one interval), specifying only vx (no offset state:
    x_b = 0) and moving from the first sample on: (24) starts at its first sample."""
    (tmp_path / "cfgdir").mkdir()
    (tmp_path / "cfgdir" / "v.csv").write_text("t,vx\n0,0.1\n0.02,0.2\n0.04,0.15\n")
    p = write_config(tmp_path / "cfgdir", CONFIGS / "circle.yaml",
                     trajectory={"kind": "file", "path": "v.csv", "lead_in": 0.0, "lead_out": 0.0},
                     generation={"Q_bar": {"vx": 1.0e4}})
    cfg = load_config(p)
    monkeypatch.chdir(tmp_path)  # v.csv is not in the working directory
    plan = gen.generate(cfg)
    model, s, lam, T = plan.model, plan.s, plan.lam, plan.T
    assert plan.N == 1  # ceil(0.04 / 0.05) = 1
    assert plan.t.size == int(round(T / plan.Ts)) and plan.t[-1] == pytest.approx(T - plan.Ts)
    np.testing.assert_array_equal(plan.x_b, 0.0)
    ivx = model.state_names.index("vx")
    # (24): x(0) = x_des(0) with x_des = 0 for the unspecified states
    x0 = np.zeros(model.n)
    x0[ivx] = 0.1
    np.testing.assert_allclose(plan.eta_x[0].reshape(model.n, s) @ basis.tau(0.0, s, lam), x0, atol=1e-10)
    w = np.zeros(model.n)
    w[ivx] = 1.0e4
    np.testing.assert_array_equal(plan.desired_weight, w)
    assert np.isnan(plan.desired_x[:, 0]).all() and plan.desired_x[0, ivx] == 0.1


def test_duration_a_multiple_of_T_and_explicit_instants(tmp_path):
    """N = ceil(duration / T) for a duration of exactly 4 T (no extra interval from rounding);
    explicit constraint instants (3 of them for s = 5) give the box (23) at those instants."""
    t_c = [0.0, 0.02, 0.045]
    (tmp_path / "p.csv").write_text("t,x,y\n0,0,0\n0.1,0.002,0.001\n0.2,0.003,0.0\n")
    cfg = load_config(write_config(tmp_path, CONFIGS / "circle.yaml",
                                   trajectory={"kind": "file", "path": str(tmp_path / "p.csv"),
                                               "lead_in": 0.0, "lead_out": 0.0},
                                   basis={"t_constraints": t_c}))
    import time

    t0 = time.perf_counter()
    plan = gen.generate(cfg)
    assert 0.0 < plan.stats["generation_time_s"] <= time.perf_counter() - t0
    assert plan.N == 4 and plan.t.size == 20
    np.testing.assert_allclose(plan.t, np.arange(20) * 0.01, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(plan.t_constraints, t_c)
    assert plan.t_constraints_rule == "explicit"
    assert plan.T == 0.05 and plan.N_pred == 25 and plan.Ts == 0.01 and plan.s == 5 and plan.lam == 5.0
    assert plan.config_yaml == cfg.to_yaml()
    np.testing.assert_array_equal(plan.desired_t, plan.t)
    assert plan.desired_t is not plan.t
    np.testing.assert_allclose(plan.desired_x[:, :2], np.stack([np.interp(plan.t, [0, 0.1, 0.2], [0, 0.002, 0.003]),
                                                                 np.interp(plan.t, [0, 0.1, 0.2], [0, 0.001, 0])], 1))
    assert np.isnan(plan.desired_x[:, 2:]).all()
    st = plan.stats
    assert st["box_violation_instants"] <= 1e-12
    assert (st["t_task_start"], st["t_task_end"]) == (0.0, pytest.approx(0.2))
    assert st["learned"] is False and st["beta"] == cfg.generation.beta


def _learned_for(cfg, seed=40, scale=0.05):
    from lmpc_cli import artifacts as art

    model, b, Ts = cfg.model, cfg.basis, cfg.controller.Ts
    d = cfg.trajectory.desired(model.state_names)
    N = int(np.ceil(d.duration / cfg.generation.T - 1e-9))
    K = N * int(round(cfg.generation.T / Ts))
    N_v = int(np.ceil(K * Ts / cfg.learning.T_v - 1e-9))
    eta_v = scale * np.random.default_rng(seed).standard_normal((N_v, model.nv * b.s))
    return art.Learned(trial=1, T_v=cfg.learning.T_v, r=cfg.learning.r, flight_sha256="0" * 64, G=model.G,
                       v_mean=np.zeros((K, model.nv)), v_var=np.zeros((K, model.nv, model.nv)),
                       eta_v=eta_v, s=b.s, lam=b.lam, Ts=Ts, model_fingerprint=model.fingerprint(),
                       config_yaml=cfg.to_yaml())


def test_plan_with_a_learned_disturbance_meets_40_24_21_22(tmp_path):
    """One plan with a learned eta_v, all in one test: eta_v,j the fit shifted by (27), (40) with
    G kron I_s, (24) at j = 0 with the disturbance's share, (21)-(22), offsets, stats."""
    import scipy.linalg

    cfg = circle_variant(tmp_path, period=1.5, lead_in=0.2, lead_out=0.2)
    lr = _learned_for(cfg)
    seen = []
    plan = gen.generate(cfg, learned=lr, progress=lambda a, b: seen.append((a, b)))
    model, s, lam, T, N = plan.model, plan.s, plan.lam, plan.T, plan.N
    n, m, nv = model.n, model.m, model.nv
    assert N < gen.PROGRESS_STEPS and seen == [(k, N) for k in range(1, N + 1)]  # every interval
    A_x, B_u, G_v, t0, tau = _mats(model, s, lam)
    M = basis.M_lambda(s, lam)
    for j in range(N):
        p = min(int(np.floor(j * T / lr.T_v + 1e-9)), lr.eta_v.shape[0] - 1)
        want = np.kron(np.eye(nv), scipy.linalg.expm(M.T * (j * T - p * lr.T_v))) @ lr.eta_v[p]
        np.testing.assert_allclose(plan.eta_v[j], want, rtol=1e-10, atol=1e-13)
        r = A_x @ plan.eta_x[j] + B_u @ plan.eta_u[j] + G_v @ plan.eta_v[j]
        assert np.max(np.abs(r)) <= 1e-9 * max(np.max(np.abs(plan.eta_x[j])), 1e-3)
    E0, ET = np.kron(np.eye(n), t0[None, :]), np.kron(np.eye(n), tau(T, s, lam)[None, :])
    U0, UT = np.kron(np.eye(m), t0[None, :]), np.kron(np.eye(m), tau(T, s, lam)[None, :])
    assert np.max(np.abs(E0 @ (G_v @ plan.eta_v[0]))) > 1e-3  # the disturbance moves x(0) in (24)
    np.testing.assert_allclose(E0 @ plan.eta_x[0] + plan.x_b[0], 0.0, atol=1e-10)  # (24): starts at rest
    for j in range(1, N):
        np.testing.assert_allclose(E0 @ plan.eta_x[j] + plan.x_b[j], ET @ plan.eta_x[j - 1] + plan.x_b[j - 1],
                                   atol=1e-9)
        np.testing.assert_allclose(U0 @ plan.eta_u[j], UT @ plan.eta_u[j - 1], atol=1e-9)
    W = plan.N_pred * T
    d = cfg.trajectory.desired(model.state_names)
    off = [model.state_names.index(c) for c in ("x", "y", "z", "yaw")]
    for j in range(N):
        np.testing.assert_allclose(plan.x_b[j, off], d.at(np.array([j * T + W]))[0, off], atol=1e-12)
    assert plan.stats["learned"] is True


def test_intervals_with_active_box_are_counted(tmp_path):
    """stats['intervals_with_active_box']: the intervals whose sampled input (23) touches a bound
    (a 1 s circle: the box binds on both sides, on a few intervals; the bounds hold there)."""
    cfg = circle_variant(tmp_path, period=1.0, lead_in=0.2, lead_out=0.2)
    plan = gen.generate(cfg)
    m = cfg.model.m
    F = np.kron(np.eye(m), np.atleast_2d(basis.tau(cfg.basis.t_c, cfg.basis.s, cfg.basis.lam)))
    w = plan.eta_u @ F.T
    lb, ub = np.repeat(cfg.model.u_min, F.shape[0] // m), np.repeat(cfg.model.u_max, F.shape[0] // m)
    assert np.all(w <= ub + 1e-9) and np.all(w >= lb - 1e-9)
    at_lb, at_ub = np.abs(w - lb) <= 1e-7, np.abs(w - ub) <= 1e-7
    assert np.any(at_lb) and np.any(at_ub)  # both sides bind
    count = int(np.sum(np.any(at_lb | at_ub, axis=1)))
    assert 0 < count < plan.N
    assert plan.stats["intervals_with_active_box"] == count
    st = gen.verify_plan(plan)
    assert st["box_violation_instants"] <= 1e-9 and st["state_continuity"] <= 1e-9


# ----------------------------------------------------------------------------- check_learned


def test_check_learned_refuses_each_mismatch_alone(tmp_path):
    from lmpc_cli.errors import ArtifactError
    cfg = circle_variant(tmp_path, period=1.5, lead_in=0.2, lead_out=0.2)
    lr = _learned_for(cfg)
    K = lr.v_mean.shape[0]
    gen.check_learned(lr, cfg, K)  # the matching estimate is accepted
    rep = dataclasses.replace
    G2 = lr.G.copy()
    G2[0, 0] += 1e-3
    for bad in (rep(lr, model_fingerprint="0" * 16),  # another model, same G
                rep(lr, G=G2),  # same fingerprint, G changed
                rep(lr, G=np.hstack([lr.G, np.zeros((lr.G.shape[0], 1))]))):  # G of another shape
        with pytest.raises(ArtifactError, match=r"^disturbance: learned for another model"):
            gen.check_learned(bad, cfg, K)
    with pytest.raises(ArtifactError, match=r"^disturbance: learned with s=4, lambda=5; this config has s=5"):
        gen.check_learned(rep(lr, s=4), cfg, K)
    with pytest.raises(ArtifactError, match=r"^disturbance: learned with s=5, lambda=5\.5; this config has s=5, "
                                            r"lambda=5$"):
        gen.check_learned(rep(lr, lam=5.5), cfg, K)
    gen.check_learned(rep(lr, lam=5.0 * (1 + 1e-12)), cfg, K)  # isclose, not equality
    with pytest.raises(ArtifactError, match=r"^disturbance: learned at Ts=0\.02, this config has Ts=0\.01$"):
        gen.check_learned(rep(lr, Ts=0.02), cfg, K)
    with pytest.raises(ArtifactError, match=rf"^disturbance: learned on a trajectory of {K} samples, this plan "
                                            rf"has {K + 1}$"):
        gen.check_learned(lr, cfg, K + 1)
    # generate() passes K = N T / Ts samples: one sample fewer is refused there
    short = rep(lr, v_mean=lr.v_mean[:-1], v_var=lr.v_var[:-1])
    with pytest.raises(ArtifactError, match=rf"of {K - 1} samples, this plan has {K}$"):
        gen.generate(cfg, learned=short)


# ----------------------------------------------------------------------------- _diagnose


class _Names:
    input_names = ("ux", "uy")
    input_units = ("N", "Nm")


def _box4():
    # 2 inputs x 2 instants, F = [I_4 0] (5 coefficients, 4 rows): entry k = (input, instant) =
    # divmod(k, 2); box [-1, 3]
    return np.hstack([np.eye(4), np.zeros((4, 1))]), np.full(4, -1.0), np.full(4, 3.0), np.array([0.0123, 0.4567])


@pytest.mark.parametrize("k,dk,msg", [
    (1, 5.0, "ux at t_i = 0.457 s needs 2 N beyond u_max"),
    (2, -4.0, "uy at t_i = 0.012 s needs 3 Nm beyond u_min"),
    (3, 3.5, "uy at t_i = 0.457 s needs 0.5 Nm beyond u_max"),
    (None, 5.0, "ux at t_i = 0.012 s needs 0.5 N beyond u_max"),
])
def test_diagnose_names_the_binding_input_instant_and_side(k, dk, msg):
    """min sum(slack) s.t. C x = d, lb - slack <= F x <= ub + slack: the entry needing slack is named."""
    F, lb, ub, t_c = _box4()
    # k None: x0 + x1 / 2 = 5 couples two entries; only non-negative slacks make x1 = u_max and
    # x0 0.5 beyond it the cheapest (a free slack would reward centring x1 and report 1.5)
    C = np.eye(5)[k:k + 1] if k is not None else np.array([[1.0, 0.5, 0.0, 0.0, 0.0]])
    out = gen._diagnose(C, np.array([dk]), F, lb, ub, 7, 0.35, _Names, t_c, np.eye(5))
    assert out == f"interval j=7 (t = 0.350 s) is infeasible: the input box (23) binds: {msg}"


def test_diagnose_continuity_and_ill_conditioning():
    F, lb, ub, t_c = _box4()
    C = np.vstack([np.eye(5)[0], np.eye(5)[0]])
    out = gen._diagnose(C, np.array([0.0, 1.0]), F, lb, ub, 2, 0.1, _Names, t_c, np.eye(5))
    assert out == ("interval j=2 (t = 0.100 s) is infeasible: the continuity constraints (21)-(22)/(24) "
                   "cannot be met by the model")
    H = np.diag([1.0, 1e3, 1.0, 2.0, 1.0])
    ill = ("interval j=3 (t = 0.150 s): the fit (19) is numerically ill-conditioned (Hessian "
           "condition number 1.0e+03); reduce basis.s or generation.beta")
    assert gen._diagnose(np.eye(5)[:1], np.array([2.5]), F, lb, ub, 3, 0.15, _Names, t_c, H) == ill
    # the slack counted as rounding is 1e-8 times the widest box, at least 1e-8: 3e-8 beyond a box
    # of width 4 is rounding, 1.7e-8 beyond one of width 0.7 is not
    assert gen._diagnose(np.eye(5)[3:4], np.array([3.0 + 3e-8]), F, lb, ub, 3, 0.15, _Names, t_c, H) == ill
    out = gen._diagnose(np.eye(5)[3:4], np.array([0.5 + 1.7e-8]), F, np.full(4, -0.2), np.full(4, 0.5), 3, 0.15,
                        _Names, t_c, H)
    assert out.startswith("interval j=3 (t = 0.150 s) is infeasible: the input box (23) binds: uy at t_i = 0.457 s")


# ----------------------------------------------------------------------------- _solve_interval


def _qp_optimum(H, f, C, d, F, lb, ub):
    """The box-constrained QP solved by enumerating active sets: the cheapest feasible KKT point."""
    import itertools

    best = None
    for act in itertools.product((0, 1, 2), repeat=F.shape[0]):
        rows, rhs = [C], [d]
        for i, a in enumerate(act):
            if a:
                rows.append(F[i:i + 1])
                rhs.append((lb if a == 1 else ub)[i:i + 1])
        A, b = np.vstack(rows), np.concatenate(rhs)
        if A.shape[0] > H.shape[0] or np.linalg.matrix_rank(A) < A.shape[0]:
            continue
        k = A.shape[0]
        sol = np.linalg.solve(np.block([[H, A.T], [A, np.zeros((k, k))]]), np.r_[-f, b])
        e, mult = sol[:H.shape[0]], sol[H.shape[0] + C.shape[0]:]
        w = F @ e
        if np.all(w <= ub + 1e-12) and np.all(w >= lb - 1e-12):
            c = 0.5 * e @ H @ e + f @ e
            if best is None or c < best[0] - 1e-14:
                free = np.array([a == 0 for a in act])
                slack = np.minimum(ub - w, w - lb)[free]
                margin = min(np.min(np.abs(mult), initial=1.0), np.min(slack, initial=1.0))
                best = (c, e, margin)
    return best[1], best[2]  # the optimum, and how far it is from a degenerate active set


def _random_qps(n_problems=12, seed=1):
    rng = np.random.default_rng(seed)
    for i in range(n_problems):
        A = rng.standard_normal((5, 5))
        H = A @ A.T + np.eye(5)
        f = (0.3 if i % 2 else 3.0) * rng.standard_normal(5)
        Qo = np.linalg.qr(rng.standard_normal((5, 5)))[0]  # [C; F] well conditioned
        F, C, d = Qo[:4], Qo[4:] + 0.3 * Qo[:1], rng.standard_normal(1)
        yield H, f, C, d, F, -rng.uniform(0.2, 1.0, 4), rng.uniform(0.2, 1.0, 4)


def test_solve_interval_is_the_exact_box_qp_optimum(monkeypatch):
    """Against the active-set enumeration: the polished solution is exact (1e-10), meets C e = d
    and the box; with the box inactive it is the single KKT solve of the docstring."""
    calls = []
    kkt = gen._kkt
    monkeypatch.setattr(gen, "_kkt", lambda *a: calls.append(1) or kkt(*a))
    n_active = n_small = 0
    for H, f, C, d, F, lb, ub in _random_qps(16):
        ref, margin = _qp_optimum(H, f, C, d, F, lb, ub)
        if margin < 1e-2:
            continue  # a bound active with a zero multiplier: the polish may miss it
        e0 = np.linalg.solve(np.block([[H, C.T], [C, np.zeros((1, 1))]]), np.r_[-f, d])[:5]
        v0 = max(np.max(F @ e0 - ub), np.max(lb - F @ e0))
        n_active += v0 > 0
        n_small += 0 < v0 < 0.9
        calls.clear()
        e = gen._solve_interval(H, f, C, d, F, lb, ub)
        np.testing.assert_allclose(e, ref, rtol=0, atol=1e-10 * max(1.0, np.max(np.abs(ref))))
        np.testing.assert_allclose(C @ e, d, atol=1e-12)
        assert np.all(F @ e <= ub + 1e-12) and np.all(F @ e >= lb - 1e-12)
        if v0 < 0:
            assert len(calls) == 1  # one KKT solve, no QP solver
    assert n_active >= 8 and n_small >= 2
    # a box wide enough, or met with equality by the KKT solution: that solution, one KKT solve
    # and no QP solver
    import cvxpy

    monkeypatch.setattr(cvxpy.Problem, "solve", lambda *a, **k: pytest.fail("QP solver called"))
    H, f, C, d, F, lb, ub = next(_random_qps())
    e0 = np.linalg.solve(np.block([[H, C.T], [C, np.zeros((1, 1))]]), np.r_[-f, d])[:5]
    w0 = F @ e0
    for lo, hi in ((lb - 100.0, ub + 100.0), (np.r_[w0[0], lb[1:] - 100], np.r_[w0[0] + 1, ub[1:] + 100]),
                   (np.r_[w0[0] - 1, lb[1:] - 100], np.r_[w0[0], ub[1:] + 100])):
        calls.clear()
        e = gen._solve_interval(H, f, C, d, F, lo, hi)
        np.testing.assert_allclose(e, e0, rtol=1e-12)
        assert len(calls) == 1


def test_solve_interval_inconsistent_equalities_give_none():
    H, f, C, d, F, lb, ub = next(_random_qps())
    C2 = np.vstack([C, C])
    assert gen._solve_interval(H, f, C2, np.array([d[0], d[0] + 0.5]), F, lb, ub) is None


def test_solve_interval_without_the_polish_stays_feasible(monkeypatch):
    """When the polishing KKT solve fails, the QP solver's point is kept: C e = d exactly, and a
    point the solver left slightly outside the box is moved onto it along the null space of C."""
    import cvxpy

    kkt = gen._kkt
    calls = []

    def first_only(*a):
        calls.append(1)
        return kkt(*a) if len(calls) == 1 else None

    solve = cvxpy.Problem.solve

    def pushed_out(self, *a, **k):  # the solver's answer moved 1e-7 outward on every bound it meets
        r = solve(self, *a, **k)
        y = self.variables()[0]
        y.value = y.value + 1e-7 * np.sign(y.value)
        return r

    for push in (False, True):
        monkeypatch.setattr(gen, "_kkt", first_only)
        if push:
            monkeypatch.setattr(cvxpy.Problem, "solve", pushed_out)
        for H, f, C, d, F, lb, ub in list(_random_qps(6, seed=3)):
            calls.clear()
            ref = _qp_optimum(H, f, C, d, F, lb, ub)[0]
            e = gen._solve_interval(H, f, C, d, F, lb, ub)
            np.testing.assert_allclose(C @ e, d, atol=1e-12)
            assert np.all(F @ e <= ub + 1e-12) and np.all(F @ e >= lb - 1e-12)
            np.testing.assert_allclose(e, ref, atol=1e-5)


@pytest.mark.parametrize("side,by", [("ub", 1e-6), ("lb", 1e-6), ("none", None)])
def test_an_answer_outside_the_box_is_never_kept(tmp_path, monkeypatch, side, by):
    """generate() checks the interval's solution against (23) itself: a solver answer 1e-6 above
    u_max (or below u_min) at one instant, or no answer, at interval 3 is an InfeasibleError."""
    from lmpc_cli.errors import InfeasibleError
    cfg = circle_variant(tmp_path, period=1.5, lead_in=0.2, lead_out=0.2)
    real = gen._solve_interval
    calls = []

    def answer(H, f, C, d, F, lb, ub):
        calls.append(1)
        e = real(H, f, C, d, F, lb, ub)
        if len(calls) < 4:
            return e
        if side == "none":
            return None
        w = F @ e
        w[5] = ub[5] + by if side == "ub" else lb[5] - by
        return np.linalg.solve(F, w)  # F square (Gauss instants): only entry 5 leaves the box

    monkeypatch.setattr(gen, "_solve_interval", answer)
    with pytest.raises(InfeasibleError, match=r"^interval j=3 \(t = 0\.150 s\)"):
        gen.generate(cfg)
    assert len(calls) == 4


# ----------------------------------------------------------------------------- verify_plan on plans written out
# A one-interval plan of the two-state model with s = 2, written down from the closed form of the
# basis (2): tau_1(t) = sqrt(2 lam) e^{-lam t}, tau_2(t) = sqrt(2 lam) e^{-lam t} (1 - 2 lam t).


def _tau2(t, lam):
    """tau(t) and d tau / dt for s = 2 from eq. (2), by hand (no basis module)."""
    t = np.asarray(t, dtype=float)
    g = np.sqrt(2 * lam) * np.exp(-lam * t)
    tau = np.stack([g, g * (1 - 2 * lam * t)], axis=-1)
    dtau = np.stack([-lam * g, -lam * g * (1 - 2 * lam * t) - 2 * lam * g], axis=-1)
    return tau, dtau


def _plan2(eta_x, eta_u, lam=2.0, T=1.0, t_constraints=(0.0,)):
    """A SimpleNamespace with what verify_plan reads: one interval, x_b = 0, eta_v = 0, x and u
    sampled every 0.25 s from the closed form (so sampling_error is 0)."""
    import types

    from tests.helpers import two_state_model

    model = two_state_model()
    eta_x, eta_u = np.atleast_2d(eta_x).astype(float), np.atleast_2d(eta_u).astype(float)
    t = np.arange(0.0, T, 0.25)
    tau = _tau2(t, lam)[0]
    x = np.stack([tau @ eta_x[0, 2 * i:2 * i + 2] for i in range(model.n)], axis=1)
    u = (tau @ eta_u[0])[:, None]
    return types.SimpleNamespace(model=model, s=2, lam=lam, T=T, N=1, eta_x=eta_x, eta_u=eta_u,
                                 eta_v=np.zeros((1, 2 * model.nv)), x_b=np.zeros((1, model.n)),
                                 t_constraints=np.array(t_constraints), t=t, x=x, u=u)


def _dyn_coefficients(p):
    """The coefficients of the residual r(t) = A x + B u + G v - dx/dt of (20), from r at two times
    (r is in the span of tau_1, tau_2 for each state): the time-domain meaning of
    A_x eta_x + B_u eta_u + G_v eta_v, with no Kronecker product or M_lambda."""
    tq = np.array([0.1, 0.7])
    tau, dtau = _tau2(tq, p.lam)
    ex = p.eta_x[0].reshape(p.model.n, 2)
    x, dx = tau @ ex.T, dtau @ ex.T
    u = (tau @ p.eta_u[0])[:, None]
    r = x @ p.model.A.T + u @ p.model.B.T - dx  # v = 0
    return np.linalg.solve(tau, r).T.reshape(-1)  # (n s,), state-major


def test_verify_plan_dynamics_residual_is_scaled_by_the_largest_coefficient():
    """dynamics_residual = max|A_x eta_x + B_u eta_u + G_v eta_v| / max(max|eta_x|, max|eta_u|) (20):
    the scale counts eta_x (a plan with eta_u = 0 gives a residual of order 1, not 1e300), has no
    floor of 1 (coefficients of 1e-4 keep a residual of order 1) and is 0, not 0/0, for the zero plan."""
    rng = np.random.default_rng(11)
    ex = rng.uniform(-1.0, 1.0, (1, 4))
    p = _plan2(ex, np.zeros((1, 2)))
    r = gen.verify_plan(p)
    dyn = _dyn_coefficients(p)
    assert np.max(np.abs(dyn)) > 0.1  # not a trajectory of the model: a residual to scale
    assert r["dynamics_residual"] == pytest.approx(np.max(np.abs(dyn)) / np.max(np.abs(ex)), rel=1e-9)
    assert r["sampling_error"] <= 1e-12
    # all coefficients below 1e-3: the ratio, not max|dyn| itself
    ex, eu = 1e-4 * rng.uniform(-1.0, 1.0, (1, 4)), 1e-4 * np.array([[0.3, -0.8]])
    p = _plan2(ex, eu)
    dyn = _dyn_coefficients(p)
    r = gen.verify_plan(p)
    assert r["dynamics_residual"] == pytest.approx(np.max(np.abs(dyn)) / max(np.max(np.abs(ex)), 0.8e-4),
                                                   rel=1e-9)
    assert r["dynamics_residual"] > 0.1
    # the zero plan: every residual 0.0 (no division 0 / 0)
    r = gen.verify_plan(_plan2(np.zeros((1, 4)), np.zeros((1, 2))))
    assert r == {"dynamics_residual": 0.0, "state_continuity": 0.0, "input_continuity": 0.0,
                 "box_violation_instants": 0.0, "box_violation_between": 0.0, "sampling_error": 0.0}


def test_verify_plan_box_between_instants_on_the_1ms_grid():
    """box_violation_between is the largest violation of (23) over [0, T) on a 1 ms grid, 0 when
    the input stays inside: u = b (tau_2 - tau_1) = -2 lam b sqrt(2 lam) t e^{-lam t} is 0 at the
    only instant t_1 = 0 (no violation there) and peaks at t = 1/lam = 0.5 s (on the grid) at
    -2 b sqrt(2 lam) / e; with lam = 2, b = -1.5 that is 6/e = 2.207 > u_max = 1.5."""
    lam, b = 2.0, -1.5
    p = _plan2(np.zeros((1, 4)), np.array([[-b, b]]), lam=lam)
    tt = np.linspace(0.0, 1.0, 2001)
    u = -2 * lam * b * np.sqrt(2 * lam) * tt * np.exp(-lam * tt)
    np.testing.assert_allclose(_tau2(tt, lam)[0] @ p.eta_u[0], u, atol=1e-12)  # the closed form
    peak = -2 * b * np.sqrt(2 * lam) / np.e
    assert peak == pytest.approx(6 / np.e) and peak > p.model.u_max[0]
    r = gen.verify_plan(p)
    assert r["box_violation_instants"] == 0.0
    assert r["box_violation_between"] == pytest.approx(peak - p.model.u_max[0], abs=1e-9)
    # scaled to a peak of 1.2 < u_max (and u >= 0 > u_min): inside the box everywhere
    q = _plan2(np.zeros((1, 4)), 1.2 / peak * p.eta_u, lam=lam)
    r = gen.verify_plan(q)
    assert r["box_violation_between"] == 0.0 and r["box_violation_instants"] == 0.0


# ----------------------------------------------------------------------------- _solve_interval: the branches


def _assert_box_qp_optimum(H, f, C, d, F, lb, ub, e, tol=1e-9):
    """e is the optimum of min 1/2 e^T H e + f^T e s.t. C e = d, lb <= F e <= ub (H > 0): it is
    feasible and meets the KKT conditions, H e + f + C^T nu + F_u^T mu_u - F_l^T mu_l = 0 with
    mu >= 0 on the bounds it meets (a certificate: no other point is cheaper)."""
    w = F @ e
    np.testing.assert_allclose(C @ e, d, rtol=1e-12, atol=1e-12)
    assert np.all(w <= ub + tol) and np.all(w >= lb - tol)
    up, lo = np.abs(w - ub) <= tol, np.abs(w - lb) <= tol
    A = np.vstack([C, F[up], -F[lo]])
    g = H @ e + f
    mult = np.linalg.lstsq(A.T, -g, rcond=None)[0]
    np.testing.assert_allclose(A.T @ mult, -g, atol=1e-9 * max(1.0, np.max(np.abs(g))))
    assert np.all(mult[C.shape[0]:] >= -1e-9)
    return up | lo


def _decoupled_qp(d_scale):
    """A QP whose equalities fix the row space of C and whose box acts in its null space only:
    C (2 x 5) and Z (5 x 3) orthonormal and orthogonal, H = [C; Z^T]^T diag(h) [C; Z^T], F = B Z^T,
    f = -Z h_z y_free. Then e = C^T d + Z y with y the box QP min 1/2 y^T diag(h_z) y - (h_z
    y_free)^T y s.t. lb <= B y <= ub, whatever |d|; y_free = (2, -1, 0.5) leaves the box."""
    Qo = np.linalg.qr(np.random.default_rng(5).standard_normal((5, 5)))[0]
    C, Z = Qo[:, :2].T, Qo[:, 2:]
    h = np.array([1.0, 2.0, 3.0, 1.5, 0.5])
    H = Qo @ np.diag(h) @ Qo.T
    H = 0.5 * (H + H.T)
    B = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, -1.0]])
    y_free = np.array([2.0, -1.0, 0.5])
    f = -Z @ (h[2:] * y_free)
    d = d_scale * np.array([1.0, -0.7])
    return H, f, C, d, B @ Z.T, np.full(2, -0.5), np.full(2, 0.5), (Z, B, h[2:], y_free)


def test_solve_interval_large_equality_right_hand_side_is_consistent(monkeypatch):
    """The particular solution e_p of C e = d is refused only if its residual exceeds 1e-8
    max(1, |d|): with |d| = 1e6 the least-squares rounding (~1e-10) is far below 1e-2 and the box
    QP is solved, its optimum e = C^T d + Z y* (y* from cvxpy on the reduced QP, an independent
    solve, and the KKT certificate of the full QP)."""
    import cvxpy

    H, f, C, d, F, lb, ub, (Z, B, hz, y_free) = _decoupled_qp(1e6)
    e_p = np.linalg.lstsq(C, d, rcond=None)[0]
    res = np.max(np.abs(C @ e_p - d))
    assert 1e-8 / 1e6 < res < 1e-8 * 1e6  # a rounding residual, larger than 1e-8 / |d|
    e_free = C.T @ d + Z @ y_free  # the KKT point without the box: outside it
    assert np.max(np.abs(F @ e_free)) > 1.0
    y = cvxpy.Variable(3)
    cvxpy.Problem(cvxpy.Minimize(0.5 * cvxpy.sum(cvxpy.multiply(hz, cvxpy.square(y))) - (hz * y_free) @ y),
                  [B @ y <= ub, B @ y >= lb]).solve(solver=cvxpy.CLARABEL)
    ref = C.T @ d + Z @ y.value
    solves = []
    real = cvxpy.Problem.solve
    monkeypatch.setattr(cvxpy.Problem, "solve", lambda self, *a, **k: solves.append(1) or real(self, *a, **k))
    e = gen._solve_interval(H, f, C, d, F, lb, ub)
    assert e is not None and solves == [1]  # past the e_p check, one QP solve
    np.testing.assert_allclose(e, ref, rtol=0, atol=1e-7)
    act = _assert_box_qp_optimum(H, f, C, d, F, lb, ub, e)
    assert np.all(act)  # both bounds bind


def test_solve_interval_inconsistent_equalities_by_3e_8_give_none(monkeypatch):
    """Two equal rows of C asking for values 3e-8 apart (|d| < 1): no e meets both within
    1e-8 max(1, |d|) (the best misses each by 1.5e-8), so no plan for the interval, even though a
    QP solver would happily return a point; the KKT fast path fails first (same rows)."""
    rng = np.random.default_rng(7)
    A = rng.standard_normal((5, 5))
    H, f = A @ A.T + np.eye(5), 0.2 * rng.uniform(-1, 1, 5)
    c = np.array([0.3, -0.6, 0.2, 0.5, -0.1])
    C, d = np.vstack([c, c]), np.array([0.4, 0.4 + 3e-8])
    F = np.eye(5)[:2]
    lb, ub = np.full(2, -0.05), np.full(2, 0.05)
    kkt = gen._kkt
    first = []
    monkeypatch.setattr(gen, "_kkt", lambda *a: first.append(kkt(*a)) or first[-1])
    assert gen._solve_interval(H, f, C, d, F, lb, ub) is None
    assert len(first) == 1 and first[0] is None  # the KKT solve refused it: the e_p check decided


def _widen_of(prob, lb, ub):
    """How far a QP of _solve_interval widens the box: its constraints are Fr y <= ub - c0 + w and
    Fr y >= lb - c0 - w (cvxpy keeps them as Fr y <= ub - c0 + w and lb - c0 - w <= Fr y), so the
    two constants differ by ub - lb + 2 w."""
    upper, lower = prob.constraints
    up, lo = upper.args[1].value, lower.args[0].value
    return 0.5 * ((up - lo) - (ub - lb))


def test_solve_interval_retries_with_a_box_widened_by_1e_9(monkeypatch):
    """If Clarabel fails on the exact box, the QP is solved once more with the box widened by 1e-9
    times its range (at least 1e-9), and the polished answer is still the exact optimum of the
    exact box: the same as an independent solve, within the box to 1e-9."""
    import cvxpy

    H, f, C, d, F, lb, ub = list(_random_qps(16))[6]  # three bounds active at the optimum
    x = cvxpy.Variable(5)
    cvxpy.Problem(cvxpy.Minimize(0.5 * cvxpy.quad_form(x, cvxpy.psd_wrap(H)) + f @ x),
                  [C @ x == d, F @ x <= ub, F @ x >= lb]).solve(solver=cvxpy.CLARABEL)
    ref = x.value
    np.testing.assert_allclose(ref, _qp_optimum(H, f, C, d, F, lb, ub)[0], atol=1e-7)
    real = cvxpy.Problem.solve
    widen = []

    def fail_first(self, *a, **k):
        widen.append(_widen_of(self, lb, ub))
        if len(widen) == 1:
            raise cvxpy.error.SolverError("made to fail")
        return real(self, *a, **k)

    monkeypatch.setattr(cvxpy.Problem, "solve", fail_first)
    e = gen._solve_interval(H, f, C, d, F, lb, ub)
    assert len(widen) == 2
    np.testing.assert_allclose(widen[0], 0.0, atol=1e-12)  # the exact box first
    np.testing.assert_allclose(widen[1], 1e-9 * max(1.0, np.max(ub - lb)), rtol=1e-3)
    np.testing.assert_allclose(e, ref, atol=1e-7)
    assert np.all(F @ e <= ub + 1e-9) and np.all(F @ e >= lb - 1e-9)
    assert np.sum(_assert_box_qp_optimum(H, f, C, d, F, lb, ub, e)) == 3


def _one_bound_qp(side):
    """A QP with a known optimum e*: row 0 of the box [-0.75, 0.75]^2 binds at e* (on ``side``,
    multiplier 1), row 1 is 1.75e-6 inside u_max there; f is made from the KKT conditions
    H e* + f + C^T nu + mu F_0^T = 0 (mu = 1 at u_max, -1 at u_min)."""
    rng = np.random.default_rng(2)
    A = rng.standard_normal((5, 5))
    H = A @ A.T + np.eye(5)
    C, F = rng.standard_normal((1, 5)), rng.standard_normal((2, 5))
    lb, ub = np.full(2, -0.75), np.full(2, 0.75)
    b0 = ub[0] if side == "ub" else lb[0]
    e_star = np.linalg.lstsq(np.vstack([C, F]), np.r_[0.3, b0, ub[1] - 1.75e-6], rcond=None)[0]
    f = -H @ e_star - 0.4 * C[0] - (1.0 if side == "ub" else -1.0) * F[0]
    return H, f, C, C @ e_star, F, lb, ub, e_star


@pytest.mark.parametrize("side", ["ub", "lb"])
def test_solve_interval_polish_fixes_the_bounds_within_1e_6_of_the_range(monkeypatch, side):
    """The polish treats a bound as active when the QP solver's point is within 1e-6 max(1,
    max(ub - lb)) of it: here 1.5e-6 (a range of 1.5). With the solver's answer replaced by a point
    1.25e-6 inside the binding bound, the bound is fixed and the exact optimum e* comes back; with a
    point exactly on it and 1.75e-6 inside the other bound (where e* is, inactive), only the first
    is fixed: e* again, not the point with both bounds fixed."""
    import cvxpy

    H, f, C, d, F, lb, ub, e_star = _one_bound_qp(side)
    _assert_box_qp_optimum(H, f, C, d, F, lb, ub, e_star, tol=1e-12)
    e_free = np.linalg.solve(np.block([[H, C.T], [C, np.zeros((1, 1))]]), np.r_[-f, d])[:5]
    assert (F @ e_free)[0] > ub[0] if side == "ub" else (F @ e_free)[0] < lb[0]  # the QP solver is called
    real = cvxpy.Problem.solve
    b0, inward = (ub[0], -1.0) if side == "ub" else (lb[0], 1.0)

    def answer(target):
        def solve(self, *a, **k):  # the solver's point moved so that F e = target
            r = real(self, *a, **k)
            con = self.constraints[0]
            Fr, c0 = con.args[0].args[0].value, ub - con.args[1].value
            y = self.variables()[0]
            y.value = y.value + np.linalg.lstsq(Fr, target - (c0 + Fr @ y.value), rcond=None)[0]
            return r
        return solve

    seen = []
    kkt = gen._kkt
    monkeypatch.setattr(gen, "_kkt", lambda H, f, Ca, da: seen.append(Ca.shape[0]) or kkt(H, f, Ca, da))
    for target in (np.array([b0 + inward * 1.25e-6, 0.0]), np.array([b0, ub[1] - 1.75e-6])):
        monkeypatch.setattr(cvxpy.Problem, "solve", answer(target))
        seen.clear()
        e = gen._solve_interval(H, f, C, d, F, lb, ub)
        assert seen == [1, 2]  # the KKT solve without the box, then with C and the one fixed bound
        np.testing.assert_allclose(e, e_star, rtol=0, atol=1e-10)
        np.testing.assert_allclose((F @ e)[0], b0, atol=1e-12)


# ----------------------------------------------------------------------------- _kkt: tolerance and fallback


def test_kkt_tolerance_scales_with_the_right_hand_side():
    """The KKT residual is accepted up to 1e-8 max(1, |rhs|): a well-conditioned system with
    |rhs| = 1e6 (rounding residual ~1e-10, far above 1e-8 / 1e6) is solved, and the answer meets
    C e = d and H e + f in the row space of C^T (stationarity), relative to 1e6."""
    rng = np.random.default_rng(3)
    A = rng.standard_normal((4, 4))
    H = A @ A.T + np.eye(4)
    f, C, d = 1e6 * rng.standard_normal(4), rng.standard_normal((2, 4)), 1e6 * rng.standard_normal(2)
    K = np.block([[H, C.T], [C, np.zeros((2, 2))]])
    rhs = np.r_[-f, d]
    assert np.max(np.abs(K @ np.linalg.solve(K, rhs) - rhs)) > 1e-8 / np.max(np.abs(rhs))
    e = gen._kkt(H, f, C, d)
    assert e is not None
    np.testing.assert_allclose(C @ e, d, rtol=1e-12, atol=1e-12 * 1e6)
    g = H @ e + f
    nu = np.linalg.lstsq(C.T, -g, rcond=None)[0]
    np.testing.assert_allclose(C.T @ nu, -g, atol=1e-12 * 1e6 * np.linalg.cond(K))


def test_kkt_least_squares_fallback_for_a_singular_system():
    """Equal rows of C make the KKT matrix exactly singular (np.linalg.solve raises): the least-
    squares fallback returns the solution when the rows agree (C e = d, stationarity with the
    multipliers of either row) and None when they ask for values 3e-8 apart (the best point misses
    each by 1.5e-8 > 1e-8 = the tolerance for |rhs| <= 1)."""
    H, f = np.eye(3), np.array([-0.1, -0.2, 0.3])
    c = np.array([0.3, -1.2, 0.7])
    C = np.vstack([c, c])
    K = np.block([[H, C.T], [C, np.zeros((2, 2))]])
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.solve(K, np.r_[-f, 0.5, 0.5])
    e = gen._kkt(H, f, C, np.array([0.5, 0.5]))
    assert e is not None
    # closed form: min 1/2 |e|^2 + f^T e s.t. c^T e = 0.5 is e = -f + c (0.5 + c^T f) / |c|^2
    np.testing.assert_allclose(e, -f + c * (0.5 + c @ f) / (c @ c), atol=1e-12)
    assert gen._kkt(H, f, C, np.array([0.5, 0.5 + 3e-8])) is None
    assert gen._kkt(H, f, C, np.array([0.5, 0.5 + 1e-8])) is not None  # 5e-9 each: within 1e-8


def test_kkt_residual_equal_to_the_tolerance_is_accepted():
    """The tolerance is inclusive: min 1/2 e_1^2 + e_1 + 1e-8 e_2 s.t. e_1 = -1 has H singular in
    e_2 (np.linalg.solve raises) and a gradient of exactly 1e-8 = 1e-8 max(1, |rhs|) there, a zero
    row of K whose residual is exactly 1e-8 whatever the least-squares solution: accepted, e_1 = -1."""
    H, f = np.diag([1.0, 0.0]), np.array([1.0, 1e-8])
    C, d = np.array([[1.0, 0.0]]), np.array([-1.0])
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.solve(np.block([[H, C.T], [C, np.zeros((1, 1))]]), np.r_[-f, d])
    e = gen._kkt(H, f, C, d)
    assert e is not None
    np.testing.assert_allclose(e, [-1.0, 0.0], atol=1e-12)


# ----------------------------------------------------------------------------- _ill_conditioned, _diagnose


def _gramian_quadrature(s, lam, W, beta):
    """int_0^W e^{-2 beta t} tau(t) tau(t)^T dt by Gauss-Legendre (4 x 80 nodes, exact to rounding
    for e^{-2 (lam + beta) t} times a polynomial of degree 2 s - 2), tau from eq. (2) with scipy's
    Laguerre polynomials."""
    x, w = np.polynomial.legendre.leggauss(80)
    G = np.zeros((s, s))
    edges = np.linspace(0.0, W, 5)
    for a, b in zip(edges[:-1], edges[1:]):
        t = 0.5 * (b - a) * x + 0.5 * (a + b)
        wt = 0.5 * (b - a) * w * np.exp(-2 * beta * t)
        tau = laguerre_tau(t, s, lam)
        G += (tau * wt[:, None]).T @ tau
    return G


def test_ill_conditioned_blames_lambda_only_for_the_unweighted_gramian():
    """The basis is blamed (basis.lambda too slow) when the unweighted Gramian of the window is
    worse conditioned than 1e10, whatever beta: s = 7, lambda = 0.2 1/s, W = 10 s has an unweighted
    Gramian of condition 8.7e7 but, with beta = 1, a weighted one of 2.8e12 (the weight shortens
    the window): the Hessian message; s = 7, lambda = 0.1 1/s, W = 10 s (6.6e11): the lambda message."""
    H = np.diag([1.0, 1e3, 2.0])
    c0, c1 = (np.linalg.cond(_gramian_quadrature(7, 0.2, 10.0, beta)) for beta in (0.0, 1.0))
    assert c0 < 1e9 and c1 > 1e11
    out = gen._ill_conditioned(3, 0.15, H, (7, 0.2, 10.0, 1.0))
    assert out == ("interval j=3 (t = 0.150 s): the fit (19) is numerically ill-conditioned (Hessian "
                   "condition number 1.0e+03); reduce basis.s or generation.beta")
    c0 = np.linalg.cond(_gramian_quadrature(7, 0.1, 10.0, 0.0))
    assert c0 > 1e11
    out = gen._ill_conditioned(3, 0.15, H, (7, 0.1, 10.0, 0.0))
    assert out.startswith("basis.lambda: 0.1 1/s is too slow for the window N_pred T = 10 s (lambda N_pred T = "
                          "1): its 7 Laguerre functions are nearly linearly dependent there (Gramian condition "
                          "number ")
    assert float(out.split("condition number ")[1].split(")")[0]) == pytest.approx(c0, rel=0.02)


def test_diagnose_when_the_slack_lp_fails(monkeypatch):
    """A solver failure on the slack LP (cvxpy's SolverError) is reported as the continuity
    constraints (21)-(22)/(24) failing, not raised."""
    import cvxpy

    def fail(self, *a, **k):
        raise cvxpy.error.SolverError("made to fail")

    F, lb, ub, t_c = _box4()
    monkeypatch.setattr(cvxpy.Problem, "solve", fail)
    out = gen._diagnose(np.eye(5)[:1], np.array([5.0]), F, lb, ub, 4, 0.2, _Names, t_c, np.eye(5))
    assert out == ("interval j=4 (t = 0.200 s) is infeasible: the continuity constraints (21)-(22)/(24) "
                   "cannot be met by the model")
