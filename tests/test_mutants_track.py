"""Mutation-testing tests of lmpc_cli.track (issue 13): zero-padding, the counter and offsets,
the offset-free branch of data/step (target x_s, u_s moving b_0, the bounds and the applied
input), commanded, reset and the warm start, each against the formula written out here.
Fast: one short plan, a handful of solves.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lmpc_cli import basis, estimate
from lmpc_cli.errors import ConfigError
from lmpc_cli.generate import generate
from lmpc_cli.track import Tracker, pad_coefficients
from tests.helpers import circle_variant


@pytest.fixture(scope="module")
def cfg(tmp_path_factory):
    return circle_variant(tmp_path_factory.mktemp("mut_track"), period=1.0, lead_in=0.3, lead_out=0.2)


@pytest.fixture(scope="module")
def plan(cfg):
    p = generate(cfg)
    rng = np.random.default_rng(13)
    return dataclasses.replace(p, eta_v=0.02 * rng.standard_normal(p.eta_v.shape),
                               x_b=p.x_b + 0.01 * rng.standard_normal(p.x_b.shape))


def test_pad_coefficients_represents_the_same_signal():
    s_from, s_to, lam = 3, 5, 4.0
    rng = np.random.default_rng(1)
    eta = rng.standard_normal(2 * s_from)
    out = pad_coefficients(eta.tolist(), s_from, s_to)
    assert out.shape == (2 * s_to,)
    np.testing.assert_array_equal(out, np.r_[eta[:3], 0, 0, eta[3:], 0, 0])
    t = np.array([0.0, 0.1, 0.7])
    np.testing.assert_allclose(basis.evaluate(out, t, s_to, lam), basis.evaluate(eta, t, s_from, lam),
                               atol=1e-13)
    stack = np.stack([eta, -eta, 2 * eta])
    out3 = pad_coefficients(stack, s_from, s_to)
    assert out3.shape == (3, 2 * s_to)
    np.testing.assert_array_equal(out3[1], -out)
    assert pad_coefficients([1, 2], 2, 2).dtype == float  # integers become floats
    assert pad_coefficients([1, 2], 2, 3).dtype == float
    same = pad_coefficients(eta, s_from, s_from)
    np.testing.assert_array_equal(same, eta)
    assert same is not eta  # a copy: the tracker's arrays do not alias the plan's
    with pytest.raises(ConfigError, match="controller.s"):
        pad_coefficients(eta, s_from, s_from - 1)


def test_counter_offsets_and_attributes(plan, cfg):
    c = cfg.controller
    tr = Tracker(plan, c.Q, c.R, solver="gfdg")
    steps = int(round(plan.T / plan.Ts))
    assert tr.steps == steps and tr.K == plan.t.size
    k = np.arange(plan.t.size)
    j = np.minimum(k // steps, plan.N - 1)
    np.testing.assert_array_equal(tr.j, j)
    np.testing.assert_array_equal(tr.x_b, plan.x_b[j])
    assert tr.solver_name == "gfdg" and tr.s == plan.s
    assert tr.t_constraints_rule == plan.t_constraints_rule
    assert tr.estimator is None and tr.offset_free is False


def test_without_disturbance_b_dyn_has_no_G_v_term(plan, cfg):
    c = cfg.controller
    with_v = Tracker(plan, c.Q, c.R)
    without = Tracker(plan, c.Q, c.R, use_disturbance=False)
    qp = with_v.qp
    for k in (0, 9, plan.t.size - 1):
        np.testing.assert_allclose(without.b_dyn[k],
                                   -(qp.A_x @ with_v.eta_x_ref[k] + qp.B_u @ with_v.eta_u_ref[k]), atol=1e-10)
    assert np.max(np.abs(without.b_dyn - with_v.b_dyn)) > 1e-4


def test_explicit_instants_of_the_plan_and_given_rule(plan, cfg):
    c = cfg.controller
    t_c = [0.0, 0.05, 0.1, 0.2, 0.35, 0.5]
    p2 = dataclasses.replace(plan, t_constraints_rule="explicit", t_constraints=np.array(t_c))
    tr = Tracker(p2, c.Q, c.R, solver="cvxpy")
    assert tr.t_constraints_rule == "explicit"
    np.testing.assert_array_equal(tr.qp.basis.t_c, t_c)
    tr2 = Tracker(plan, c.Q, c.R, t_constraints="gauss-radau", s=plan.s + 2)
    assert tr2.t_constraints_rule == "gauss-radau" and tr2.s == plan.s + 2 and tr2.qp.s == plan.s + 2
    assert tr2.qp.basis.t_c[0] == 0.0


def test_offset_free_v_plan_gain_and_target_in_data(plan, cfg):
    c = cfg.controller
    tr = Tracker(plan, c.Q, c.R, offset_free=True, estimate_gain=0.3)
    assert tr.offset_free is True and isinstance(tr.estimator, estimate.OffsetFree)
    assert tr.estimator.gain == 0.3
    # v(t_k) of the plan: the plan's eta_v,j evaluated at t_k - j T
    k = np.arange(plan.t.size)
    j = tr.j
    delta = k * plan.Ts - j * plan.T
    v_ref = np.stack([basis.evaluate(plan.eta_v[j[i]], delta[i], plan.s, plan.lam) for i in k])
    np.testing.assert_allclose(tr.estimator.v_plan, v_ref, atol=1e-10)
    assert np.max(np.abs(v_ref)) > 1e-3
    nodist = Tracker(plan, c.Q, c.R, offset_free=True, use_disturbance=False)
    assert nodist.estimator.v_plan.shape == v_ref.shape
    np.testing.assert_array_equal(nodist.estimator.v_plan, np.zeros_like(v_ref))
    assert Tracker(plan, c.Q, c.R, offset_free=True).estimator.gain == estimate.DEFAULT_GAIN
    # data with a target (x_s, u_s): b_0 and the bounds move, the rest does not
    plain = Tracker(plan, c.Q, c.R)
    rng = np.random.default_rng(2)
    x_s = 0.01 * rng.standard_normal(plan.model.n)
    u_s = 0.1 * rng.standard_normal(plan.model.m)
    tr.estimator.target = (x_s, u_s)
    for kk in (0, 17):
        x0 = plan.x[kk] + 0.01 * rng.standard_normal(plan.model.n)
        d, d0 = tr.data(kk, x0), plain.data(kk, x0)
        np.testing.assert_allclose(d.b_0, d0.b_0 - x_s, atol=1e-12)
        u_s_c = np.repeat(u_s, tr.qp.s_c)
        np.testing.assert_allclose(d.lb, d0.lb - u_s_c, atol=1e-12)
        np.testing.assert_allclose(d.ub, d0.ub - u_s_c, atol=1e-12)
        np.testing.assert_array_equal(d.b_dyn, d0.b_dyn)
        np.testing.assert_array_equal(d.eta_x_ref, d0.eta_x_ref)
        np.testing.assert_array_equal(d.eta_u_ref, d0.eta_u_ref)


def test_offset_free_step_applies_target_plus_u0_and_records_it(plan, cfg):
    c = cfg.controller
    tr = Tracker(plan, c.Q, c.R, offset_free=True)
    qp = tr.qp
    rng = np.random.default_rng(4)
    u_s = np.where(np.arange(plan.model.m) % 2 == 0, 1.0, -1.0) * 0.6 * (qp.u_max - qp.u_min)
    x_s = 0.01 * rng.standard_normal(plan.model.n)
    k = 11
    x0 = plan.x[k] + 0.02 * rng.standard_normal(plan.model.n)
    tr.reset()
    tr.estimator.target = (x_s, u_s)  # observe() at a first step keeps it (no previous step)
    res = tr.step(k, x0)
    ref = tr.solver.solve(tr.data(k, x0), warm=None)  # the same QP, cold
    np.testing.assert_allclose(res.eta_u, ref.eta_u, atol=1e-6)
    raw = qp.U0 @ res.eta_u + u_s
    np.testing.assert_allclose(res.u0_raw, raw, atol=1e-12)
    np.testing.assert_allclose(res.u0, np.clip(raw, qp.u_min, qp.u_max), atol=1e-12)
    assert np.any(raw > qp.u_max) or np.any(raw < qp.u_min)  # the clip matters here
    np.testing.assert_allclose(tr.commanded(res), raw, atol=1e-12)
    prev_k, prev_x, prev_u = tr.estimator._prev
    assert prev_k == k
    np.testing.assert_array_equal(prev_x, x0)
    np.testing.assert_array_equal(prev_u, res.u0)
    # the next step observes k: the estimate moves from the one-step error
    tr.step(k + 1, plan.x[k + 1])
    assert tr.estimator._prev[0] == k + 1
    assert np.max(np.abs(tr.estimator.w)) > 0
    tr.reset()
    assert tr._warm is None and tr.estimator._prev is None
    np.testing.assert_array_equal(tr.estimator.target[1], np.zeros(plan.model.m))


def test_plain_step_commanded_and_warm_start(plan, cfg):
    c = cfg.controller
    tr = Tracker(plan, c.Q, c.R)
    k = 5
    x0 = plan.x[k] + 0.03
    res = tr.step(k, x0)
    assert getattr(res, "u0_raw", None) is None
    np.testing.assert_allclose(tr.commanded(res), tr.qp.U0 @ res.eta_u, atol=1e-12)
    assert tr._shift_dt == plan.Ts
    expected = tr.solver.shift_warm(res.dual, plan.Ts)
    np.testing.assert_array_equal(tr._warm, expected)
    tr.reset()
    assert tr._warm is None


def test_defaults_and_the_plan_kept(plan, cfg):
    c = cfg.controller
    tr = Tracker(plan, c.Q, c.R)
    assert tr.plan is plan
    assert tr.solver.tol == 1e-6 and tr.solver.max_iter == 2000
    tr2 = Tracker(plan, c.Q, c.R, tol=1e-8, max_iter=50)
    assert tr2.solver.tol == 1e-8 and tr2.solver.max_iter == 50


def test_online_basis_errors_name_the_controller_section(plan, cfg):
    c = cfg.controller
    with pytest.raises(ConfigError, match=r"^controller\.s: must be a positive integer"):
        Tracker(plan, c.Q, c.R, s=0)
    with pytest.raises(ConfigError, match=r"^controller\.t_constraints: expected"):
        Tracker(plan, c.Q, c.R, t_constraints="radau")


def test_b_dyn_of_a_plan_that_does_not_meet_its_dynamics(plan, cfg):
    """For a plan meeting (20)/(40) the term A_x eta_x + B_u eta_u of b_dyn is ~0 whatever its
    sign; with eta_x perturbed it is not, and b_dyn must still be -(A_x exr + B_u eur + G_v evr)."""
    rng = np.random.default_rng(8)
    p2 = dataclasses.replace(plan, eta_x=plan.eta_x + 0.01 * rng.standard_normal(plan.eta_x.shape))
    c = cfg.controller
    tr = Tracker(p2, c.Q, c.R)
    s, lam = p2.s, p2.lam
    M = basis.M_lambda(s, lam)
    model = p2.model
    A_x = np.kron(model.A, np.eye(s)) - np.kron(np.eye(model.n), M.T)
    B_u, G_v = np.kron(model.B, np.eye(s)), np.kron(model.G, np.eye(s))
    steps = int(round(p2.T / p2.Ts))
    for k in (0, 3, steps + 1, p2.t.size - 1):
        j = min(k // steps, p2.N - 1)
        Sm = np.kron(np.eye(model.n), basis.shift(s, lam, k * p2.Ts - j * p2.T))
        Su = np.kron(np.eye(model.m), basis.shift(s, lam, k * p2.Ts - j * p2.T))
        Sv = np.kron(np.eye(model.nv), basis.shift(s, lam, k * p2.Ts - j * p2.T))
        ref = -(A_x @ Sm @ p2.eta_x[j] + B_u @ Su @ p2.eta_u[j] + G_v @ Sv @ p2.eta_v[j])
        np.testing.assert_allclose(tr.b_dyn[k], ref, atol=1e-9)
        assert np.max(np.abs(ref)) > 1e-3


def test_steps_past_the_plans_end_stay_in_the_last_interval(plan, cfg):
    K = plan.t.size
    p2 = dataclasses.replace(plan, t=np.arange(K + 7) * plan.Ts)
    tr = Tracker(p2, cfg.controller.Q, cfg.controller.R)
    assert tr.K == K + 7
    assert np.all(tr.j[K:] == plan.N - 1)
    np.testing.assert_array_equal(tr.x_b[-1], plan.x_b[-1])


@pytest.mark.parametrize("kw", [{}, {"s": 7, "t_constraints": "gauss-laguerre"}])
def test_decision_variables_count_the_qp_of_28(plan, cfg, kw):
    """The size of (28)/(41) that `lmpc compare` and `lmpc bench` print: eta_x and eta_u,
    n s + m s variables; n s equalities of the dynamics (6)/(41) plus the n of the initial
    condition (7); m s_c two-sided bounds (8), s_c the constraint instants. Counted here from
    the model's dimensions and the basis size asked for (the plan's s by default; s_c = s for
    the Gauss rules)."""
    c = cfg.controller
    tr = Tracker(plan, c.Q, c.R, **kw)
    n, m = plan.model.n, plan.model.m
    s = kw.get("s", plan.s)             # the plan's basis when no online basis is asked for
    assert tr.qp.s == s and tr.qp.s_c == s
    assert tr.decision_variables() == {"variables": (n + m) * s, "equalities": n * s + n,
                                       "inequalities": m * s}
