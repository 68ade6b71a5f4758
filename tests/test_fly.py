"""Closed-loop flights (Section IV): accuracy, bounds, solver agreement, aborts with a log."""

import dataclasses

import numpy as np
import pytest

from lmpc_cli import artifacts as art
from lmpc_cli.config import load_config
from lmpc_cli.flight import FlyOptions
from lmpc_cli.fly import fly
from lmpc_cli.generate import generate
from lmpc_cli.metrics import tracking_errors
from tests.helpers import write_config


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    from tests.helpers import CONFIGS

    tmp = tmp_path_factory.mktemp("fly")
    cfg = load_config(write_config(tmp, CONFIGS / "circle.yaml",
                                   trajectory={"kind": "circle", "period": 3.0, "lead_in": 0.5, "lead_out": 0.5}))
    return cfg, generate(cfg)


def test_ideal_flight_follows_the_plan(short):
    cfg, plan = short
    fl = fly(plan, "0" * 64, cfg, FlyOptions(ideal=True))
    assert fl.status == "completed" and fl.t.size == plan.t.size
    err = tracking_errors(fl, plan)
    assert err["rms_ref_m"] <= 2e-3
    assert fl.n_nonconverged == 0


def test_disturbed_flight_is_visibly_worse_and_inputs_stay_in_the_box(short):
    cfg, plan = short
    ideal = tracking_errors(fly(plan, "0" * 64, cfg, FlyOptions(ideal=True)), plan)
    fl = fly(plan, "0" * 64, cfg, FlyOptions(seed=3))
    err = tracking_errors(fl, plan)
    assert err["rms_ref_m"] > 3 * ideal["rms_ref_m"]
    m = plan.model
    assert np.all(fl.u >= m.u_min - 1e-12) and np.all(fl.u <= m.u_max + 1e-12)


def test_gfdg_and_cvxpy_fly_the_same_inputs(short):
    """Same plan and seed: inputs within 1e-3 of each input's range at every step."""
    cfg, plan = short
    a = fly(plan, "0" * 64, cfg, FlyOptions(seed=5, solver="gfdg"))
    b = fly(plan, "0" * 64, cfg, FlyOptions(seed=5, solver="cvxpy"))
    rng = plan.model.u_max - plan.model.u_min
    assert np.max(np.abs(a.u - b.u) / rng) <= 1e-3


def test_seeded_flights_are_reproducible(short):
    cfg, plan = short
    a = fly(plan, "0" * 64, cfg, FlyOptions(seed=7))
    b = fly(plan, "0" * 64, cfg, FlyOptions(seed=7))
    c = fly(plan, "0" * 64, cfg, FlyOptions(seed=8))
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(a.x, c.x)


def test_leaving_the_safety_box_aborts_with_a_log(short, tmp_path):
    cfg, plan = short
    tight = dataclasses.replace(cfg, safety=dataclasses.replace(
        cfg.safety, box_min=np.array([-0.01, -0.01, -0.5]), box_max=np.array([0.02, 0.02, 0.5])))
    fl = fly(plan, "0" * 64, tight, FlyOptions())
    assert fl.status == "aborted" and "safety box" in fl.status_reason
    assert 0 < fl.t.size < plan.t.size
    p = tmp_path / "aborted.h5"
    art.write_flight(p, fl, plan.model)
    back = art.read_flight(p)
    assert back.status == "aborted" and back.t.size == fl.t.size


class _ExplodingPlant:
    """A plant whose state turns non-finite after a few steps."""

    name = "sim"

    def __init__(self, n, m):
        self.x, self.k, self.m = np.zeros(n), 0, m

    def reset(self, x0):
        self.x = np.array(x0, dtype=float)

    def step(self, u, Ts):
        self.k += 1
        if self.k > 5:
            self.x = self.x * np.nan

    def measure(self):
        return self.x.copy()

    @property
    def true_state(self):
        return self.x.copy()


def test_non_finite_state_aborts(short):
    cfg, plan = short
    fl = fly(plan, "0" * 64, cfg, FlyOptions(), plant=_ExplodingPlant(plan.model.n, plan.model.m))
    assert fl.status == "aborted" and "non-finite" in fl.status_reason and fl.t.size == 6


class _NeverConverges:
    """Wraps the real controller but reports every solve as not converged."""

    def __init__(self, inner):
        self.inner, self.x_ref, self.u_ref = inner, inner.x_ref, inner.u_ref

    def step(self, k, x0):
        res = self.inner.step(k, x0)
        res.status = "max_iter"
        return res


def test_solver_failing_for_many_steps_aborts(short):
    from lmpc_cli.fly import make_controller

    cfg, plan = short
    strict = dataclasses.replace(cfg, safety=dataclasses.replace(cfg.safety, max_nonconverged=3))
    ctrl = _NeverConverges(make_controller("pmpc", plan, cfg))
    fl = fly(plan, "0" * 64, strict, FlyOptions(seed=1), controller=ctrl)
    assert fl.status == "aborted" and "did not converge for 3 consecutive steps" in fl.status_reason
    assert fl.t.size == 3 and fl.n_nonconverged == 3


def test_non_converged_solves_still_apply_bounded_inputs(short):
    """A one-iteration cap on a saturating start: inputs stay in the box, the count is logged."""
    cfg, plan = short
    ctrl = dataclasses.replace(cfg.controller, max_iter=1)
    c1 = dataclasses.replace(cfg, controller=ctrl)
    from lmpc_cli.fly import make_controller

    tracker = make_controller("pmpc", plan, c1)
    x0 = plan.x[0].copy()
    x0[:2] += 0.3  # 30 cm off: the first solves saturate
    res = tracker.step(0, x0)
    m = plan.model
    assert np.all(res.u0 >= m.u_min - 1e-12) and np.all(res.u0 <= m.u_max + 1e-12)
