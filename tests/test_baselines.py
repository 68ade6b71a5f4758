"""Baseline controllers (lmpc_cli.controllers: dmpc, lqr), the registry and the comparison (lmpc_cli.compare).

Layers: closed forms (dmpc with no active bound and the DARE terminal cost is
the LQR law; the LQR gain is scipy's DARE gain), a cross-method check (dmpc's
first input against the same QP written out here and solved by Clarabel),
box checks, QP sizes, the flight-loop copy against fly.fly, error paths and a
tiny end-to-end comparison.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import scipy.linalg

from lmpc_cli import basis
from lmpc_cli.controllers import decision_variables, make as make_controller
from lmpc_cli.controllers.dmpc import DMPC, horizon_steps, plan_disturbance
from lmpc_cli.controllers.lqr import LQR
from lmpc_cli.compare import Recorded, between_instants_violation, fly_controller, run_compare
from lmpc_cli.config import write_config_variant
from lmpc_cli.config import load_config
from lmpc_cli.errors import ConfigError
from lmpc_cli.flight import FlyOptions
from lmpc_cli.fly import fly
from lmpc_cli.generate import generate
from lmpc_cli.models import discretize
from lmpc_cli.track import Tracker
from tests.helpers import CONFIGS

SHORT = {"kind": "circle", "diameter": 0.2, "period": 1.0, "lead_in": 0.3, "lead_out": 0.3}


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("baselines")
    path = write_config_variant(CONFIGS / "circle.yaml", tmp / "short.yaml", trajectory=SHORT)
    cfg = load_config(path)
    return path, cfg, generate(cfg)


def _consistent_reference(d: DMPC, x_start: np.ndarray, rng: np.random.Generator):
    """A reference that satisfies the discrete dynamics exactly: x_{i+1} = Ad x_i + Bd u_i."""
    N, m = d.N, d.plan.model.m
    Ur = 0.01 * rng.standard_normal((N, m))
    Xr = np.empty((N + 1, d.plan.model.n))
    Xr[0] = x_start
    for i in range(N):
        Xr[i + 1] = d.Ad @ Xr[i] + d.Bd @ Ur[i]
    return Xr, Ur, np.zeros((N, d.plan.model.n))


def test_lqr_gain_is_scipys_dare_gain(short):
    _, cfg, plan = short
    c = cfg.controller
    lqr = LQR(plan, c.Q, c.R)
    Ad, Bd, _ = discretize(plan.model.A, plan.model.B, plan.model.G, plan.Ts)
    P = scipy.linalg.solve_discrete_are(Ad, Bd, c.Q, c.R)  # unscaled: the gain does not depend on the Ts scaling
    K = np.linalg.solve(c.R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    np.testing.assert_allclose(lqr.K, K, rtol=1e-8, atol=1e-10 * np.max(np.abs(K)))
    np.testing.assert_allclose(lqr.P, plan.Ts * P, rtol=1e-8, atol=1e-10 * np.max(np.abs(P)))
    x0 = plan.x[10] + 1e-4
    res = lqr.step(10, x0)
    np.testing.assert_allclose(res.u0_raw, plan.u[10] - K @ (x0 - plan.x[10]), rtol=1e-10, atol=1e-12)
    assert res.converged and res.iterations == 0


@pytest.mark.parametrize("backend", ["cvxpy", "osqp"])
def test_unconstrained_dmpc_is_the_lqr_law(short, backend):
    """No active bound, DARE terminal cost, dynamically consistent reference: u0 = u_r0 - K (x0 - x_r0)."""
    _, cfg, plan = short
    c = cfg.controller
    # tight OSQP tolerances plus polishing: the polished solution solves the KKT system directly
    d = DMPC(plan, c.Q, c.R, horizon=30, backend=backend, eps_abs=1e-9, eps_rel=1e-9, max_iter=50000)
    rng = np.random.default_rng(1)
    Xr, Ur, W = _consistent_reference(d, plan.x[0], rng)
    x0 = Xr[0] + 1e-3 * rng.standard_normal(plan.model.n)
    res = d.solve(x0, Xr, Ur, W)
    expected = Ur[0] - d.K_lqr @ (x0 - Xr[0])
    assert np.all(np.abs(res.u0_raw) < 0.5 * plan.model.u_max)  # no bound active
    np.testing.assert_allclose(res.u0_raw, expected, atol=1e-6)
    assert res.converged


def _written_out(d: DMPC, x0, Xr, Ur, W) -> np.ndarray:
    """The dmpc QP stated independently (loops over stages), solved by Clarabel tightly."""
    import cvxpy as cp

    n, m, N, Ts = d.plan.model.n, d.plan.model.m, d.N, d.Ts
    x = [cp.Variable(n) for _ in range(N + 1)]
    u = [cp.Variable(m) for _ in range(N)]
    cost = 0
    cons = [x[0] == x0]
    for i in range(N):
        cost += 0.5 * Ts * (cp.quad_form(x[i] - Xr[i], d.Q) + cp.quad_form(u[i] - Ur[i], d.R))
        cons += [x[i + 1] == d.Ad @ x[i] + d.Bd @ u[i] + W[i], u[i] >= d.u_min, u[i] <= d.u_max]
    cost += 0.5 * cp.quad_form(x[N] - Xr[N], cp.psd_wrap(d.P))
    cp.Problem(cp.Minimize(cost), cons).solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10,
                                              tol_feas=1e-10)
    return np.asarray(u[0].value)


@pytest.mark.parametrize("backend", ["cvxpy", "osqp"])
def test_saturated_dmpc_matches_the_qp_written_out(short, backend):
    _, cfg, plan = short
    c = cfg.controller
    d = DMPC(plan, c.Q, c.R, horizon=15, backend=backend, eps_abs=1e-8, eps_rel=1e-8, max_iter=50000)
    k = 40
    x0 = plan.x[k].copy()
    x0[:2] += 0.3  # 30 cm off: the inputs saturate
    x0[6:8] += 0.1
    Xr, Ur, W = d.window(k)
    W = W + 0.05  # a disturbance in the prediction, as with a learned plan
    res = d.solve(x0, Xr, Ur, W)
    ref = _written_out(d, x0, Xr, Ur, W)
    m = plan.model
    assert np.any(np.isclose(ref, m.u_min, atol=1e-6) | np.isclose(ref, m.u_max, atol=1e-6))  # really saturated
    # loosened: OSQP's polished point against an interior point at 1e-10, relative to the input range
    assert np.max(np.abs(res.u0_raw - ref) / (m.u_max - m.u_min)) <= 1e-5


def test_inputs_never_leave_the_box(short):
    _, cfg, plan = short
    m = plan.model
    far = plan.x[5].copy()
    far[:3] += np.array([1.0, -1.0, 0.5])
    far[6:8] += 0.3
    for name, opts in (("lqr", {}), ("dmpc-osqp", {"horizon": 10}), ("pmpc", {})):
        ctrl = make_controller(name, plan, cfg, **opts)
        res = ctrl.step(5, far)
        assert np.all(res.u0 >= m.u_min - 1e-12) and np.all(res.u0 <= m.u_max + 1e-12), name
    lqr = make_controller("lqr", plan, cfg)
    assert np.any(np.abs(lqr.step(5, far).u0_raw) > m.u_max)  # the law itself leaves the box; u0 is clipped


def test_decision_variable_counts(short):
    _, cfg, plan = short
    c = cfg.controller
    tr = Tracker(plan, c.Q, c.R)
    assert (plan.model.n, plan.model.m, plan.s) == (12, 9, 5)
    assert decision_variables(tr) == {"variables": 105, "equalities": 72, "inequalities": 45}
    assert decision_variables(Recorded(tr, "pmpc")) == decision_variables(tr)  # a wrapper is unwrapped
    d = DMPC(plan, c.Q, c.R, horizon=7, backend="osqp")
    assert decision_variables(d) == {"variables": 8 * 12 + 7 * 9, "equalities": 8 * 12, "inequalities": 7 * 9}
    assert decision_variables(LQR(plan, c.Q, c.R)) == {"variables": 0, "equalities": 0, "inequalities": 0}
    assert horizon_steps(plan) == 125  # Table I: N_pred T / Ts = 25 * 0.05 / 0.01
    with pytest.raises(ConfigError, match="unknown controller type"):
        decision_variables(object())


def test_plan_disturbance_evaluates_eta_v_along_the_plan(short):
    _, _, plan = short
    assert np.all(plan_disturbance(plan) == 0.0)  # a first trial has none
    rng = np.random.default_rng(2)
    noisy = dataclasses.replace(plan, eta_v=rng.standard_normal(plan.eta_v.shape))
    v = plan_disturbance(noisy)
    steps = int(round(plan.T / plan.Ts))
    for k in (0, 3, steps, 2 * steps + 1, plan.t.size - 1):
        j = min(k // steps, plan.N - 1)
        expect = basis.evaluate(noisy.eta_v[j], k * plan.Ts - j * plan.T, plan.s, plan.lam)
        np.testing.assert_allclose(v[k], expect, rtol=1e-12, atol=1e-12)


def test_between_instants_check_finds_a_violation():
    s, lam = 5, 5.0
    u_min, u_max = -np.ones(1), np.ones(1)
    eta = np.zeros((1, s))
    eta[0, 0] = 2.0 / np.sqrt(2 * lam)  # u(t) = 2 exp(-lam t): 1 above the bound at t = 0
    np.testing.assert_allclose(between_instants_violation(eta, s, lam, u_min, u_max), [1.0], rtol=1e-12)


def test_a_given_controller_flies_like_fly(short):
    """fly.fly with a recorded Tracker passed in reproduces its own pmpc flight exactly."""
    _, cfg, plan = short
    c = cfg.controller
    a = fly(plan, "0" * 64, cfg, FlyOptions(seed=4))
    tr = Recorded(Tracker(plan, c.Q, c.R, solver=c.solver, tol=c.tol, max_iter=c.max_iter, s=c.s,
                          t_constraints=c.t_constraints), "pmpc")
    b = fly_controller(plan, "0" * 64, cfg, FlyOptions(seed=4), tr)
    assert b.status == a.status == "completed"
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u, b.u)
    assert len(tr.status) == plan.t.size and len(tr.eta_u) == plan.t.size
    assert a.extra["commanded_violation"] == b.extra["commanded_violation"]
    assert b.controller == "pmpc" and b.solver == c.solver


def test_fly_builds_the_baselines_by_name(short):
    """fly.fly's make_controller routes dmpc and lqr through the registry (controllers.make)."""
    _, cfg, plan = short
    fl = fly(plan, "0" * 64, cfg, FlyOptions(seed=4, controller="lqr"))
    assert fl.status == "completed" and fl.controller == "lqr" and fl.solver == "dare"
    m = plan.model
    assert np.all(fl.u >= m.u_min - 1e-12) and np.all(fl.u <= m.u_max + 1e-12)
    d = make_controller("dmpc", plan, cfg)  # flying it at N = 125 through cvxpy would take ~10 s here
    assert isinstance(d, DMPC) and d.N == 125 and d.backend == "cvxpy"
    with pytest.raises(ConfigError, match="^--controller: expected one of pmpc, dmpc, dmpc-osqp, lqr, got 'mpc'"):
        make_controller("mpc", plan, cfg)


def test_bad_options_name_the_culprit(short, tmp_path):
    path, cfg, plan = short
    c = cfg.controller
    with pytest.raises(ConfigError, match="backend"):
        DMPC(plan, c.Q, c.R, backend="qpoases")
    with pytest.raises(ConfigError, match="horizon"):
        DMPC(plan, c.Q, c.R, horizon=0)
    with pytest.raises(ConfigError, match="expected Q of shape|controller.Q"):
        LQR(plan, np.eye(3), c.R)
    with pytest.raises(ConfigError, match="'mpc' is not one of"):
        run_compare(path, tmp_path / "x", trials=1, controllers=("mpc",))
    with pytest.raises(ConfigError, match="trials"):
        run_compare(path, tmp_path / "x", trials=0)


def test_tiny_compare_writes_the_table(short, tmp_path):
    path, _, _ = short
    out = tmp_path / "cmp"
    s = run_compare(path, out, trials=2, controllers=("pmpc", "dmpc"),
                    controller_options={"dmpc": {"horizon": 10}})  # a short horizon keeps the test fast
    for f in ("compare.md", "compare.json", "compare_xy.png"):
        assert (out / f).is_file(), f
    back = json.loads((out / "compare.json").read_text())
    assert list(back["controllers"]) == ["pmpc", "dmpc"]
    for name in ("pmpc", "dmpc"):
        r = back["controllers"][name]
        assert [row["trial"] for row in r["trials"]] == [1, 2]
        assert all(row["status"] == "completed" for row in r["trials"])
        assert r["applied_violation"] <= 1e-12
        assert (out / name / "trial_2" / "flight.h5").is_file() and (out / name / "trial_1" / "learned.h5").is_file()
    assert back["controllers"]["pmpc"]["sizes"]["variables"] == (12 + 9) * 12  # (n + m) s, online s = 12
    assert back["controllers"]["dmpc"]["sizes"]["variables"] == 11 * 12 + 10 * 9
    assert "between_instants_violation" in back["controllers"]["pmpc"]
    assert "dmpc_over_pmpc_solve_median" in s["ratios"]
    md = (out / "compare.md").read_text()
    # (n + m) s variables, n s + n equalities, m s bounds at the online s = 12 with Gauss-Radau instants
    assert "| pmpc | gfdg (s = 12, gauss-radau) | 252 | 156 | 108 |" in md and "| dmpc | cvxpy-osqp | 222 |" in md
