"""The one flight step both loops use (lmpc_cli.flight): safety monitor, record, guard, set-up.

On stand-ins (a plan and a config with only the fields the step reads, a scripted controller
and clock): no plan is generated and nothing flies; the loops themselves are tested in
test_fly.py (in-process) and test_link.py (real time over the link).
"""

from __future__ import annotations

import signal
import threading
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lmpc_cli.errors import ConfigError
from lmpc_cli.flight import (FlyOptions, Guard, Monitor, Record, commanded_input, fault_reason, open_flight,
                             signal_reason, state_fault, state_limits)
from lmpc_cli.metrics import tracking_errors, xy_errors

NAMES = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw")
N, M, K, TS = len(NAMES), 3, 20, 0.01


def _cfg(limits=None, max_nonconverged=3):
    safety = SimpleNamespace(state_limits=limits, box_min=np.array([-1.0, -1.0, -0.5]),
                             box_max=np.array([1.0, 1.0, 2.0]), max_tilt=0.5, max_nonconverged=max_nonconverged)
    return SimpleNamespace(safety=safety, controller=SimpleNamespace(solver="gfdg"), to_yaml=lambda: "yaml: 1\n")


def _plan(names=NAMES):
    model = SimpleNamespace(state_names=names, n=len(names), m=M, u_min=-np.ones(M), u_max=np.ones(M))
    return SimpleNamespace(model=model, Ts=TS, t=np.arange(K) * TS, x=np.zeros((K, len(names))))


class _Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        self.t += 0.25
        return self.t


class _Controller:
    """Steps of a scripted controller: input k/10 clipped at 1, converged unless told."""

    def __init__(self, fail_at=(), raw=False):
        self.fail_at, self.raw, self.steps = set(fail_at), raw, []
        self.x_ref, self.u_ref = np.ones((K, N)), np.zeros((K, M))
        self.resets = 0

    def step(self, k, x0):
        self.steps.append(k)
        u_raw = np.full(M, k / 10)
        return SimpleNamespace(u0=np.minimum(u_raw, 1.0), iterations=k + 1, converged=k not in self.fail_at,
                               u0_raw=u_raw if self.raw else None)

    def reset(self):
        self.resets += 1


# ----------------------------------------------------------------------------- the monitor

def test_the_estimate_check_gives_state_fault_reasons():
    mon = Monitor(_cfg(limits=np.full(N, 10.0)), _plan())
    assert mon.estimate(np.zeros(N), 3) is None
    x = np.zeros(N)
    x[4] = np.nan
    assert mon.estimate(x, 12) == "non-finite state estimate ('vy' = nan) at t = 0.12 s"
    x[4] = 11.0
    assert mon.estimate(x, 7) == ("implausible state estimate: 'vy' = 11, beyond its limit 10 "
                                  "(safety.state_limits.vy) at t = 0.07 s")
    assert Monitor(_cfg(), _plan()).estimate(x, 7) is None  # no limits: infinite
    np.testing.assert_array_equal(state_limits(_cfg(), N), np.full(N, np.inf))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from([0.0, 0.5, -3.0, 9.99, 10.0, 10.01, 1e300, np.inf, -np.inf, np.nan]),
                min_size=N, max_size=N), st.integers(0, 10 ** 6))
def test_the_estimate_check_is_state_fault(values, k):
    """The monitor's quick path answers as :func:`state_fault` on every state."""
    limits = np.full(N, 10.0)
    x = np.array(values)
    assert Monitor(_cfg(limits=limits), _plan()).estimate(x, k) == state_fault(x, limits, NAMES,
                                                                               f"at t = {k * TS:.2f} s")


def test_after_the_step_non_convergence_box_and_tilt_end_the_flight():
    mon = Monitor(_cfg(max_nonconverged=3), _plan())
    x = np.zeros(N)
    assert [mon.solved(x, c, k) for k, c in enumerate([False, False, True, False, False])] == [None] * 5
    assert mon.solved(x, False, 5) == "solver did not converge for 3 consecutive steps (t = 0.05 s)"
    mon = Monitor(_cfg(), _plan())
    out = x.copy()
    out[2] = 2.5
    assert mon.solved(out, True, 150) == "position left the safety box at t = 1.50 s"
    out[:3], out[7] = 0.0, -0.6
    assert mon.solved(out, True, 8) == "tilt exceeded 0.5 rad at t = 0.08 s"
    # a model without a position or attitude: only the solver's rule
    mon = Monitor(_cfg(max_nonconverged=1), _plan(names=("a", "b")))
    assert mon.solved(np.array([1e9, 1e9]), True, 0) is None
    assert "did not converge for 1 consecutive steps" in mon.solved(np.zeros(2), False, 1)


# ----------------------------------------------------------------------------- the record

def test_the_record_times_the_solve_alone_and_logs_the_commanded_input():
    clock, ctl = _Clock(), _Controller(raw=True)
    rec = Record(_plan(), ctl, clock=clock)
    x = np.arange(N, dtype=float)
    u, t = rec.solve(12, x)
    assert t == clock.t and rec.solve_s[12] == 0.25  # two clock reads, around controller.step
    np.testing.assert_array_equal(u, np.ones(M))
    np.testing.assert_array_equal(rec.u_cmd[12], np.full(M, 1.2))  # before clipping
    np.testing.assert_array_equal(rec.x[12], x)
    assert rec.iterations[12] == 13 and rec.converged[12]
    rec.hold(13, x, u)
    assert rec.converged[13] and rec.iterations[13] == 0 and rec.solve_s[13] == 0.0
    np.testing.assert_array_equal(rec.u_cmd[13], u)
    assert rec.x_true is None and Record(_plan(), ctl, x_true=True).x_true.shape == (K, N)


def test_the_commanded_input_is_the_controllers_own_when_it_has_one():
    class WithCommanded(_Controller):
        def commanded(self, res):
            return res.u0 * 7

    rec = Record(_plan(), WithCommanded(), clock=_Clock())
    rec.solve(5, np.zeros(N))
    np.testing.assert_array_equal(rec.u_cmd[5], np.full(M, 3.5))
    rec = Record(_plan(), _Controller(raw=False), clock=_Clock())
    rec.solve(15, np.zeros(N))
    np.testing.assert_array_equal(rec.u_cmd[15], np.ones(M))  # no u0_raw: the input itself
    res = _Controller(raw=True).step(15, None)
    np.testing.assert_array_equal(commanded_input(_Controller(), res), res.u0_raw)


def test_the_log_has_the_steps_done_and_the_status_from_the_reason():
    plan, ctl = _plan(), _Controller()
    rec = Record(plan, ctl, clock=_Clock(), x_true=True)
    for k in range(4):
        rec.solve(k, np.zeros(N))
        rec.k_done = k + 1
    fl = rec.log(plan, "0" * 64, _cfg(), FlyOptions(seed=4, trial=2), plant="sim", solver="gfdg", reason="",
                 extra={"first": 1}, extra_after={"last": 2})
    assert fl.status == "completed" and fl.status_reason == "" and fl.t.size == 4 and fl.x_true.shape == (4, N)
    assert list(fl.extra)[0] == "first" and list(fl.extra)[-1] == "last" and "steps_clipped_pct" in fl.extra
    assert fl.seed == 4 and fl.trial == 2 and not fl.deadline_miss.any() and fl.deadline_miss.size == 4
    fl = Record(plan, ctl).log(plan, "0" * 64, _cfg(), FlyOptions(), plant="udp://h:1", solver="gfdg",
                               reason="why", extra={})
    assert fl.status == "aborted" and fl.status_reason == "why" and fl.t.size == 0 and fl.x_true is None


# ----------------------------------------------------------------------------- the guard

def test_the_guard_turns_a_fault_into_the_reason_and_keeps_going():
    rec = Record(_plan(), _Controller())
    rec.k_done = 12
    with Guard(rec, TS) as g:
        raise np.linalg.LinAlgError("Singular   matrix\n here")
    assert g.reason == "run-time fault at t = 0.12 s: LinAlgError: Singular matrix here"
    assert g.reason == fault_reason(np.linalg.LinAlgError("Singular matrix here"), "at t = 0.12 s")
    with Guard(rec, TS) as g:
        raise KeyboardInterrupt
    assert g.reason == "interrupted by the user at t = 0.12 s"
    with Guard(rec, TS) as g:
        pass
    assert g.reason == ""
    with pytest.raises(SystemExit):  # not a fault of the flight: passes
        with Guard(rec, TS):
            raise SystemExit(3)


@pytest.mark.skipif(threading.current_thread() is not threading.main_thread(), reason="signals: main thread")
def test_the_guard_takes_signals_as_a_flag_and_restores_the_handlers():
    before = signal.getsignal(signal.SIGTERM)
    with Guard(Record(_plan(), _Controller()), TS) as g:
        signal.raise_signal(signal.SIGTERM)
        assert g.caught["signal"] == signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is before
    assert signal_reason(signal.SIGTERM, "at t = 1.00 s") == "stopped by SIGTERM at t = 1.00 s"
    assert signal_reason(signal.SIGINT, "at t = 1.00 s") == "interrupted by the user at t = 1.00 s"


# ----------------------------------------------------------------------------- set-up

def test_open_flight_resets_a_given_controller_and_names_the_solver():
    plan, cfg, ctl = _plan(), _cfg(), _Controller()
    ctl.solver_name = "osqp"
    tracker, solver, plant, fault = open_flight(plan, "0" * 64, cfg, FlyOptions(), ctl, None, lambda: "p")
    assert tracker is ctl and ctl.resets == 1 and solver == "gfdg" and plant == "p" and fault is None
    _, solver, _, _ = open_flight(plan, "0" * 64, cfg, FlyOptions(controller="dmpc"), ctl, None)
    assert solver == "osqp"
    made = []
    _, solver, _, _ = open_flight(plan, "0" * 64, cfg, FlyOptions(solver="daqp"), None,
                                  lambda *a: made.append(a) or ctl)
    assert made == [("pmpc", plan, cfg, "daqp")] and solver == "daqp"


def test_open_flight_logs_a_run_time_fault_and_raises_bad_input():
    plan, cfg = _plan(), _cfg()

    def boom():
        raise FloatingPointError("overflow")

    tracker, solver, plant, fl = open_flight(plan, "0" * 64, cfg, FlyOptions(), _Controller(), None, boom)
    assert tracker is None and plant is None and fl.status == "aborted" and fl.t.size == 0
    assert fl.status_reason == "run-time fault while setting up the flight: FloatingPointError: overflow"

    def bad(*a):
        raise ConfigError("--controller: no such controller")

    with pytest.raises(ConfigError):
        open_flight(plan, "0" * 64, cfg, FlyOptions(), None, bad)


# ----------------------------------------------------------------------------- tracking errors

def test_tracking_errors_against_the_plan_and_the_desired_path():
    t = np.arange(5) * 0.5
    x_ref = np.zeros((5, 2))
    x = x_ref.copy()
    x[:, 0] = [0.0, 3.0, 4.0, 0.0, 0.0]
    desired = np.full((6, 2), np.nan)
    desired[1:3] = 0.0
    out = xy_errors(x, x_ref, ("x", "y"), t, desired, (0.5, 2.0))
    assert out["max_ref_m"] == 4.0 and out["rms_ref_m"] == pytest.approx(np.sqrt(25 / 5))
    assert out["max_des_m"] == 4.0 and out["rms_des_m"] == pytest.approx(np.sqrt(25 / 2))
    model = SimpleNamespace(state_names=("x", "y"))
    fl = SimpleNamespace(model=model, x_flown=x, x_ref=x_ref, t=t)
    plan = SimpleNamespace(model=model, desired_x=desired, t=t, stats={"t_task_start": 0.5, "t_task_end": 2.0})
    assert tracking_errors(fl, plan) == out
    assert tracking_errors(fl) == {"rms_ref_m": out["rms_ref_m"], "max_ref_m": 4.0}
    assert "rms_des_m" not in xy_errors(x, x_ref, ("x", "y"), t, desired, (3.0, 4.0))  # empty window
