"""``plan_warnings`` (issue 15) at each of its thresholds, with its exact wording (issue 13).

``tests/test_plan_warnings.py`` checks which warnings real generations raise; the mutation run of
``generate.py`` showed that it pins neither the thresholds nor the numbers in the messages. Here
``plan_warnings`` gets hand-made inputs: a 3-state model (a, b in m, c in rad; inputs f, g in N),
a desired trajectory sampled every 0.5 s over 3 s with the task from 1 to 2 s, and the fit
figures chosen in each test. Every expected line is written out in full, its numbers worked by
hand from the definitions in ``lmpc_cli/generate.py`` (the ``WARN_*`` constants) and
docs/config.md ("What generate warns about"):

- the task is [t0, t1] if t1 > t0, else the whole trajectory; a sample within 1e-9 s of an edge
  is inside it;
- the box (23) is active in too many intervals when n_box > 0.5 N;
- a state's excursion is max - min of its desired samples over the task; a state that does not
  move there is measured against the largest excursion of the others;
- "the box binds" when the fit is more than 10 times the free fit (without the box) and more
  than 1% of the excursion; otherwise "the plan misses" when the fit is more than 10% of a
  non-zero excursion (each state named once);
- the inputs, evaluated from (2) on a 1 ms grid over [0, T) of every interval, may leave the box
  between the instants by at most 5% of the input's range.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from lmpc_cli.generate import plan_warnings
from lmpc_cli.models import LinearModel
from lmpc_cli.trajectories import Desired

T_GRID = np.arange(0.0, 3.5, 0.5)  # 0, 0.5, ..., 3 s
TASK = (1.0, 2.0)  # samples 2, 3, 4


def _model(u_min=(-1.0, -1.0), u_max=(1.0, 1.0)) -> LinearModel:
    return LinearModel(A=np.zeros((3, 3)), B=np.zeros((3, 2)), G=np.eye(3), u_min=np.array(u_min),
                       u_max=np.array(u_max), u_hover=np.zeros(2), state_names=("a", "b", "c"),
                       input_names=("f", "g"), state_units=("m", "m", "rad"), input_units=("N", "N"))


def _desired_x(a=(-5.0, -4.0, 0.0, 0.3, 1.0, 6.0, 7.0), b=None, c=None) -> np.ndarray:
    """(7, 3) desired samples on T_GRID; b and c constant 0 unless given (NaN: unspecified)."""
    x = np.zeros((T_GRID.size, 3))
    x[:, 0] = a
    if b is not None:
        x[:, 1] = b
    if c is not None:
        x[:, 2] = c
    return x


def _warn(dx=None, rms_fit=(0.0, 0.0, 0.0), free_fit=None, *, t=T_GRID, t_task=TASK, T=0.5, N_pred=2, N=6,
          n_box=0, stats=None, s=1, lam=2.0, eta_u=None, model=None, Q=(1.0, 1.0, 1.0), Q_bar=(1.0, 1.0, 1.0)):
    """plan_warnings on hand-made inputs (only the attributes it reads)."""
    dx = _desired_x() if dx is None else dx
    model = _model() if model is None else model
    eta_u = np.zeros((N, model.m * s)) if eta_u is None else np.asarray(eta_u, dtype=float)
    plan = SimpleNamespace(N=N, t=t, desired_x=dx, T=T, s=s, lam=lam, eta_u=eta_u)
    cfg = SimpleNamespace(generation=SimpleNamespace(T=T, N_pred=N_pred, Q_bar=np.diag(Q_bar)), model=model,
                          controller=SimpleNamespace(Q=np.diag(Q)))
    stats = {"rms_fit": np.array(rms_fit), "intervals_with_active_box": n_box} if stats is None else stats
    return plan_warnings(plan, cfg, Desired(t=t, x=dx, t_task=t_task), stats,
                         None if free_fit is None else np.array(free_fit))


def test_the_baseline_warns_of_nothing():
    """The inputs every test starts from: interval 0.5 s in a 1 s task, window 1 s in 3 s, no box
    activity, a perfect fit, inputs zero, all weights 1."""
    assert _warn() == []


@pytest.mark.parametrize("T, t_task, expected", [
    (1.0, TASK, []),  # T equal to the task: not longer
    (1.25, TASK, ["generation.T: one interval (1.25 s) is longer than the task (1 s)"]),
    (0.5, (1.0, 1.0), []),  # no task proper (t1 = t0): the whole 3 s trajectory is the task
    (3.5, (1.0, 1.0), ["generation.T: one interval (3.5 s) is longer than the task (3 s)"]),
    (0.5, (2.0, 1.0), []),  # t1 < t0: the whole trajectory too
])
def test_an_interval_against_the_task(T, t_task, expected):
    assert _warn(T=T, N_pred=1, t_task=t_task) == expected


@pytest.mark.parametrize("N_pred, expected", [
    (6, []),  # N_pred T = 3 s, the whole trajectory: not longer
    (7, ["generation.N_pred: the window N_pred T = 7 x 0.5 s = 3.5 s is longer than the whole trajectory "
         "(3 s with lead-in and lead-out)"]),
])
def test_a_window_against_the_whole_trajectory(N_pred, expected):
    assert _warn(N_pred=N_pred) == expected


def _box_line(n_box, N, pct):
    return (f"model.u_min/u_max: the input box (23) is active in {n_box} of {N} intervals ({pct}%, above 50%): "
            "the trajectory asks for more than the inputs give")


@pytest.mark.parametrize("N, n_box, expected", [
    (4, 1, []),
    (4, 2, []),  # exactly half: not more than half
    (4, 3, [_box_line(3, 4, 75)]),
    (1, 1, [_box_line(1, 1, 100)]),
    (1, None, []),  # stats without the count (none recorded): no box activity
])
def test_the_share_of_intervals_with_an_active_box(N, n_box, expected):
    stats = {"rms_fit": np.zeros(3)}
    if n_box is not None:
        stats["intervals_with_active_box"] = n_box
    assert _warn(N=N, stats=stats) == expected


def _off_line(state, fit, pct, exc, unit="m"):
    return (f"trajectory: the plan misses {state} by {fit} {unit} RMS over the task, {pct}% of the {exc} {unit} the "
            f"desired {state} spans (above 10%)")


def _binds_line(state, fit, ratio, free, exc, unit="m"):
    return (f"trajectory: the plan misses {state} by {fit} {unit} RMS over the task, {ratio} the {free} {unit} the "
            f"basis fits without the input box (the box binds; the desired {state} spans {exc} {unit})")


def test_the_excursion_is_taken_over_the_task_only():
    """a over the task (1, 1.5, 2 s) is 0, 0.3, 1: excursion 1 m; the lead-in (-5, -4) and lead-out
    (6, 7) samples, and the task's own end samples, each change it if taken in or left out."""
    assert _warn(rms_fit=(0.5, 0.0, 0.0)) == [_off_line("a", "0.5", 50, "1")]
    assert _warn(rms_fit=(0.5, 0.0, 0.0), free_fit=(0.01, 0.0, 0.0)) == [_binds_line("a", "0.5", "50x", "0.01", "1")]


def test_samples_within_1e9_s_of_the_task_edges_are_inside():
    t = np.array([0.0, 1.0 - 1e-9, 1.5, 2.0 + 1e-9, 3.0])
    dx = np.zeros((5, 3))
    dx[:, 0] = [-5.0, 0.0, 0.4, 1.0, 7.0]  # over the task: 0, 0.4, 1
    assert _warn(dx, rms_fit=(0.5, 0.0, 0.0), t=t) == [_off_line("a", "0.5", 50, "1")]


def test_a_task_between_two_samples_has_no_excursion():
    """No sample inside the task (1.1-1.2 s): every excursion is 0, so only the box-binds test,
    against a scale of 0, can warn (and the interval is longer than the task)."""
    w = _warn(rms_fit=(0.5, 0.0, 0.0), free_fit=(0.01, 0.0, 0.0), t_task=(1.1, 1.2))
    assert w == ["generation.T: one interval (0.5 s) is longer than the task (0.1 s)",
                 _binds_line("a", "0.5", "50x", "0.01", "0")]
    assert _warn(rms_fit=(0.5, 0.0, 0.0), t_task=(1.1, 1.2))[1:] == []


def _ramp(E):
    """Only a specified, 0 .. E over the task (and within it outside)."""
    a = np.array([0.0, 0.0, 0.0, 0.5, 1.0, 1.0, 1.0]) * E
    dx = _desired_x(a)
    dx[:, 1:] = np.nan
    return dx


@pytest.mark.parametrize("E, fit, free, expected", [
    (50.0, 1.0, 0.1, []),  # fit exactly 10 times the free fit: not more
    (100.0, 1.0, 0.01, []),  # fit exactly 1% of the excursion: not more
    (200.0, 1.0, 0.01, []),  # 100 times the free fit, but only 0.5% of the excursion
    (50.0, 1.0, 0.01, [_binds_line("a", "1", "100x", "0.01", "50")]),
    (50.0, 1.0, 2.0 / 30.0, [_binds_line("a", "1", "15x", "0.0667", "50")]),  # ratio rounded to units
    (50.0, 1.0, 0.0, [_binds_line("a", "1", "far above", "0", "50")]),  # nothing to divide by
    (1.0, 0.5, 0.01, [_binds_line("a", "0.5", "50x", "0.01", "1")]),  # also 50% of the excursion: named once
    (1.0, 0.5, None, [_off_line("a", "0.5", 50, "1")]),  # box never active: no free fit
    (1.0, 0.1, None, []),  # exactly 10% of the excursion: not more
])
def test_the_fit_thresholds(E, fit, free, expected):
    assert _warn(_ramp(E), rms_fit=(fit,), free_fit=None if free is None else (free,)) == expected


def test_a_state_that_does_not_move_is_measured_against_the_largest_excursion():
    """Excursions over the task: a 0.2 m, b 0.8 m, c 0 (constant 5 rad). Each moving state is
    measured against its own excursion (a warns at 0.005 m > 1% of 0.2 m, though below 1% of
    0.8 m); c against 0.8 (0.005 rad is not more than 1% of 0.8; 0.009 rad is)."""
    dx = _desired_x(a=[9.0, 9.0, 0.0, 0.2, 0.1, -9.0, -9.0], b=[0.0, 0.0, 0.0, 0.8, 0.4, 0.0, 0.0], c=5.0)
    line_a = _binds_line("a", "0.005", "50x", "0.0001", "0.2")
    assert _warn(dx, rms_fit=(0.005, 0.0, 0.005), free_fit=(1e-4, 0.0, 1e-4)) == [line_a]
    assert _warn(dx, rms_fit=(0.005, 0.0, 0.009), free_fit=(1e-4, 0.0, 1e-4)) == [
        line_a, _binds_line("c", "0.009", "90x", "0.0001", "0", unit="rad")]


def _between_line(name, viol, pct):
    return (f"basis.t_constraints: the plan's {name} leaves the box by up to {viol} N between the constraint "
            f"instants ({pct}% of its range, above 5%)")


def test_inputs_between_the_instants_on_a_1_ms_grid():
    """s = 2, lambda = 2 1/s, T = 1 s: by (2), tau_1 = 2 e^{-2t} and tau_2 = 2 e^{-2t} (1 - 4t), so
    eta = (-1, 1) gives u(t) = -8 t e^{-2t}: 0 at t = 0 (an instant), least at t = 1/2 s, -4/e N.
    For g in [-1, 1] N that leaves the box by 4/e - 1 = 0.4715 N, 24% of its 2 N range. f, with
    eta = (0.5, -0.5), peaks at 2/e = 0.74 N, inside its box."""
    eta_u = np.array([[0.5, -0.5, -1.0, 1.0]])  # (N, m s): f's coefficients, then g's
    w = _warn(T=1.0, N_pred=1, N=1, s=2, lam=2.0, eta_u=eta_u)
    assert 4.0 / np.e - 1.0 == pytest.approx(0.4715, abs=1e-4)
    assert w == [_between_line("g", "0.472", 24)]


@pytest.mark.parametrize("eta, expected", [
    (0.5625, []),  # u(0) = 2 x 0.5625 = 1.125 N: 0.125 N over u_max, exactly 5% of the 2.5 N range
    (0.563, [_between_line("f", "0.126", 5)]),
])
def test_the_between_threshold(eta, expected):
    """s = 1, lambda = 2 1/s: tau_1(t) = 2 e^{-2t}, largest at t = 0, where it is exactly 2."""
    model = _model(u_min=(-1.5, -1.0), u_max=(1.0, 1.0))
    assert _warn(T=1.0, N_pred=1, N=1, s=1, lam=2.0, eta_u=[[eta, 0.0]], model=model) == expected


def test_zero_weights_on_specified_states():
    """Q_bar (the plan's fit) and Q (the tracker's) each named for the specified states they
    leave unweighted; an unspecified state's zero weight is no reason to warn."""
    assert _warn(Q=(1.0, 0.0, 0.0), Q_bar=(1.0, 1.0, 0.0)) == [
        "generation.Q_bar: zero weight on the specified state(s) c: the plan ignores the desired trajectory there",
        "controller.Q: zero weight on the specified state(s) b, c: the tracker ignores the plan there"]
    dx = _desired_x()
    dx[:, 1] = np.nan
    assert _warn(dx, rms_fit=(0.0, 0.0), Q=(1.0, 0.0, 1.0), Q_bar=(1.0, 0.0, 1.0)) == []
