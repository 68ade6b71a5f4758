"""The tracker (Section IV, lmpc_cli/track.py) against the paper's formulas written in the test.

For a plan of the Flying Platform (a short circle, with a random disturbance eta_v and random
offsets x_b,j put in so that every term of (28)/(41) matters), at *every* step k:

* the interval j = floor(k Ts / T) (clipped to the last) and the shift (27),
  eta_ref,d = (I kron expm(M_lambda^T (k Ts - j T))) eta_ref,j, applied to the plan's
  coefficients zero-padded to the online basis size (Laguerre functions of one lambda are
  nested: tau_1..tau_s do not depend on s, so padding represents the same reference);
* the stage data of (28)/(41) in the shifted variables: b_dyn = -(A_x eta_x,ref + B_u eta_u,ref
  + G_v eta_v) with A_x, B_u, G_v of (10), (31) built here with np.kron; b_0 = x0 - x_b,j -
  (I_n kron tau(0))^T eta_x,ref; the sampled box (8) moved by the reference, input-major;
* the reference state and input the flight log records (x_b,j + x_ref(t_k), u_ref(t_k))
  against the plan's own samples;
* a solve: its point meets (41) and the initial condition of (28) with these matrices, its
  cost equals that of a cvxpy problem of (28)/(41) stated here in the absolute variables, and
  the applied input is u(0) = (I_m kron tau(0))^T eta_u, clipped to the box.

The default tracker configuration is tested (no offset-free estimate). Tolerances: the stage
data are sums of a few products of O(1)-O(100) numbers, 1e-9 absolute covers rounding; the
cost comparison uses the solver tolerance 1e-6 (relative, gfdg.py docstring) with margin.
"""

from __future__ import annotations

import dataclasses

import cvxpy as cp
import numpy as np
import pytest
import scipy.linalg
import scipy.special

from lmpc_cli import basis
from lmpc_cli.controllers import make as make_controller
from lmpc_cli.generate import generate
from lmpc_cli.track import Tracker
from tests.helpers import circle_variant

@pytest.fixture(scope="module")
def cfg(tmp_path_factory):
    return circle_variant(tmp_path_factory.mktemp("track"), period=1.0, lead_in=0.3, lead_out=0.2)


@pytest.fixture(scope="module")
def plan(cfg):
    return generate(cfg)


@pytest.fixture(scope="module")
def disturbed_plan(plan):
    """The plan with a random learned disturbance and random offsets: the tracker only wires them."""
    rng = np.random.default_rng(27)
    return dataclasses.replace(plan, eta_v=0.02 * rng.standard_normal(plan.eta_v.shape),
                               x_b=plan.x_b + 0.01 * rng.standard_normal(plan.x_b.shape))


def _pad(eta, s_from, s_to):
    blocks = eta.reshape(-1, s_from)
    out = np.zeros((blocks.shape[0], s_to))
    out[:, :s_from] = blocks
    return out.reshape(-1)


def _tracker(plan, cfg, s_online):
    """The plan's own basis (None), an online s, or the config's online law ("config")."""
    c = cfg.controller
    if s_online == "config":
        return make_controller("pmpc", plan, cfg)
    if s_online is None:
        return Tracker(plan, c.Q, c.R)
    return Tracker(plan, c.Q, c.R, s=s_online)


def _expected_s(plan, cfg, s_online):
    return {None: plan.s, "config": cfg.controller.s}.get(s_online, s_online)


class Paper:
    """The matrices of (1), (9), (10), (31) for the tracker's online basis, built here."""

    def __init__(self, plan, tracker):
        model = plan.model
        self.n, self.m, self.nv = model.n, model.m, model.nv
        self.s = s = tracker.qp.s
        self.lam = lam = tracker.qp.basis.lam
        self.t_c = np.asarray(tracker.qp.basis.t_c)
        M = basis.M_lambda(s, lam)
        self.M = M
        I_s = np.eye(s)
        self.A_x = np.kron(model.A, I_s) - np.kron(np.eye(self.n), M.T)  # (10)
        self.B_u = np.kron(model.B, I_s)
        self.G_v = np.kron(model.G, I_s)  # (31)
        t0 = basis.tau(0.0, s, lam)
        self.E0 = np.kron(np.eye(self.n), t0[None, :])  # (7)
        self.U0 = np.kron(np.eye(self.m), t0[None, :])  # u(0) of eq. (1)
        Tc = np.atleast_2d(basis.tau(self.t_c, s, lam))
        self.F = np.kron(np.eye(self.m), Tc)  # (9), input-major rows
        self.Hx = np.kron(np.asarray(tracker.qp.Q), I_s)  # (5)
        self.Hu = np.kron(np.asarray(tracker.qp.R), I_s)
        self.u_min, self.u_max = model.u_min, model.u_max

    def shifted(self, plan, k):
        """(j, eta_x,ref, eta_u,ref, eta_v) at step k: the counter and (27), on padded coefficients."""
        steps = int(round(plan.T / plan.Ts))
        j = min(k // steps, plan.N - 1)
        S = scipy.linalg.expm(self.M.T * (k * plan.Ts - j * plan.T))
        out = []
        for eta, p in ((plan.eta_x[j], self.n), (plan.eta_u[j], self.m), (plan.eta_v[j], self.nv)):
            out.append(np.kron(np.eye(p), S) @ _pad(eta, plan.s, self.s))
        return (j, *out)


@pytest.mark.parametrize("s_online", [None, 7, "config"])
def test_stage_data_at_every_step(disturbed_plan, cfg, s_online):
    """References, offsets x_b,j and bounds of (28)/(41) at every step, against (27) and (8)-(10)."""
    plan = disturbed_plan
    tr = _tracker(plan, cfg, s_online)
    P = Paper(plan, tr)
    assert P.s == _expected_s(plan, cfg, s_online)
    if s_online == "config":  # Gauss-Radau: t = 0 and the roots of L^(1)_(s-1), over 2 lambda
        x = np.concatenate([[0.0], scipy.special.roots_genlaguerre(P.s - 1, 1.0)[0]])
        np.testing.assert_allclose(P.t_c, x / (2 * P.lam), rtol=1e-12, atol=1e-15)
    rng = np.random.default_rng(0)
    lbw, ubw = np.repeat(P.u_min, P.t_c.size), np.repeat(P.u_max, P.t_c.size)
    for k in range(plan.t.size):
        j, exr, eur, evr = P.shifted(plan, k)
        x0 = plan.x[k] + 1e-2 * rng.standard_normal(P.n)
        d = tr.data(k, x0)
        np.testing.assert_allclose(d.eta_x_ref, exr, atol=1e-9, err_msg=f"k={k}")
        np.testing.assert_allclose(d.eta_u_ref, eur, atol=1e-9, err_msg=f"k={k}")
        np.testing.assert_allclose(d.b_dyn, -(P.A_x @ exr + P.B_u @ eur + P.G_v @ evr), atol=1e-9,
                                   err_msg=f"k={k}")
        np.testing.assert_allclose(d.b_0, x0 - plan.x_b[j] - P.E0 @ exr, atol=1e-9, err_msg=f"k={k}")
        np.testing.assert_allclose(d.lb, lbw - P.F @ eur, atol=1e-9, err_msg=f"k={k}")
        np.testing.assert_allclose(d.ub, ubw - P.F @ eur, atol=1e-9, err_msg=f"k={k}")
        # the references the flight log records: x_b,j + x_ref(t_k) and u_ref(t_k)
        np.testing.assert_allclose(tr.x_ref[k], plan.x_b[j] + P.E0 @ exr, atol=1e-9)
        np.testing.assert_allclose(tr.u_ref[k], P.U0 @ eur, atol=1e-9)


@pytest.mark.parametrize("s_online", [None, 7, "config"])
def test_references_are_the_plan(plan, cfg, s_online):
    """Without changes to the plan, the tracker's reference at t_k is the plan sampled at t_k."""
    tr = _tracker(plan, cfg, s_online)
    np.testing.assert_allclose(tr.x_ref, plan.x, atol=1e-10)
    np.testing.assert_allclose(tr.u_ref, plan.u, atol=1e-10)


def _cvxpy_28(P, exr, eur, evr, x0, x_b):
    """(28) with the equality of (41), in the absolute coefficients, stated here."""
    ex, eu = cp.Variable(P.n * P.s), cp.Variable(P.m * P.s)
    Cx = np.linalg.cholesky(P.Hx).T
    Cu = np.linalg.cholesky(P.Hu).T
    obj = 0.5 * cp.sum_squares(Cx @ (ex - exr)) + 0.5 * cp.sum_squares(Cu @ (eu - eur))
    cons = [P.A_x @ ex + P.B_u @ eu + P.G_v @ evr == 0, P.E0 @ ex == x0 - x_b,
            P.F @ eu >= np.repeat(P.u_min, P.t_c.size), P.F @ eu <= np.repeat(P.u_max, P.t_c.size)]
    prob = cp.Problem(cp.Minimize(obj), cons)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    return prob.value, eu.value


def test_step_solves_28_41_and_applies_u_at_0(disturbed_plan, cfg):
    """A tracker step: feasible for (41) and (28)'s initial condition, optimal, u0 = u(t = 0)."""
    plan = disturbed_plan
    tr = _tracker(plan, cfg, None)
    P = Paper(plan, tr)
    rng = np.random.default_rng(41)
    n_sat = 0
    for k in (0, 7, 33, 64, plan.t.size - 1):
        j, exr, eur, evr = P.shifted(plan, k)
        x0 = plan.x[k] + np.r_[0.05 * rng.standard_normal(3), 0.05 * rng.standard_normal(P.n - 3)]
        tr.reset()
        res = tr.step(k, x0)
        assert res.status == "optimal"
        scale = max(1.0, np.max(np.abs(P.A_x @ exr)), np.max(np.abs(x0)))
        assert np.max(np.abs(P.A_x @ res.eta_x + P.B_u @ res.eta_u + P.G_v @ evr)) <= 1e-6 * scale  # (41)
        np.testing.assert_allclose(P.E0 @ res.eta_x, x0 - plan.x_b[j], atol=1e-6 * scale)  # (28)
        w = P.F @ res.eta_u
        assert np.all(w >= np.repeat(P.u_min, P.t_c.size) - 1e-9)
        assert np.all(w <= np.repeat(P.u_max, P.t_c.size) + 1e-9)
        cost = 0.5 * ((res.eta_x - exr) @ P.Hx @ (res.eta_x - exr) + (res.eta_u - eur) @ P.Hu @ (res.eta_u - eur))
        ref_cost, _ = _cvxpy_28(P, exr, eur, evr, x0, plan.x_b[j])
        assert cost == pytest.approx(ref_cost, rel=1e-5, abs=1e-9)
        # the applied input is u(0) of eq. (1), clipped; it differs from u at t_1 (not what is applied)
        u0 = P.U0 @ res.eta_u
        np.testing.assert_allclose(res.u0, np.clip(u0, P.u_min, P.u_max), atol=1e-9)
        u_t1 = np.kron(np.eye(P.m), basis.tau(P.t_c[0], P.s, P.lam)[None, :]) @ res.eta_u
        assert np.max(np.abs(u_t1 - u0)) > 1e-4
        n_sat += int(np.any(np.isclose(w, np.repeat(P.u_min, P.t_c.size), atol=1e-7)
                            | np.isclose(w, np.repeat(P.u_max, P.t_c.size), atol=1e-7)))
    assert n_sat >= 1  # at least one of these steps has an active bound: the box matters


def test_tracker_passes_the_warm_start_on(plan, cfg):
    """Each step is warm-started from the previous step's dual (track.py: step): along the plan,
    after the first step, the active set barely changes and most solves are one equality-
    constrained solve (gfdg.py docstring); cold solves of the same steps need more."""
    tr = _tracker(plan, cfg, None)
    cold = _tracker(plan, cfg, None)
    offset = 5e-2 * np.random.default_rng(3).standard_normal(plan.model.n)  # saturates some bounds
    warm_it, cold_it = [], []
    for k in range(plan.t.size):
        x0 = plan.x[k] + offset  # consecutive problems differ little, as in closed loop
        warm_it.append(tr.step(k, x0).iterations)
        cold.reset()
        cold_it.append(cold.step(k, x0).iterations)
    assert np.median(warm_it[1:]) == 1
    assert sum(warm_it) < sum(cold_it)
