"""``lmpc generate`` warns of implausible settings (issue 15): one line each on stderr naming the
config key, recorded in the plan's stats (``warnings``, a JSON list); ``--strict`` makes them an
error (exit 2, one line, no plan). The shipped configs warn of nothing. ``basis.lambda: 0.004``
is named as the cause of its failure, with no cvxpy warning leaking out."""

from __future__ import annotations

import json
import warnings

import h5py
import pytest
from typer.testing import CliRunner

from lmpc_cli import artifacts as art
from lmpc_cli.cli import app
from lmpc_cli.config import load_config
from lmpc_cli.errors import InfeasibleError
from lmpc_cli.generate import WARN_BETWEEN_SHARE, WARN_BOX_SHARE, generate
from tests.helpers import CONFIGS, write_config

runner = CliRunner()
SHORT = {"kind": "circle", "diameter": 0.2, "period": 2.0, "lead_in": 0.3, "lead_out": 0.3}


def _warnings(cfg_path):
    return json.loads(generate(load_config(cfg_path)).stats["warnings"])


@pytest.mark.parametrize("name", ["circle", "circle_wind", "point_mass", "quadrotor"])
def test_the_shipped_configs_generate_without_warnings(name):
    assert _warnings(CONFIGS / f"{name}.yaml") == []


def test_an_interval_longer_than_the_task(tmp_path):
    w = _warnings(write_config(tmp_path, CONFIGS / "circle.yaml", generation={"T": 4.0}, trajectory=SHORT))
    assert any(x.startswith("generation.T: one interval (4 s) is longer than the task (2 s)") for x in w), w
    # and so the plan is far off the circle
    assert any(x.startswith("trajectory: the plan misses y by") for x in w), w


def test_a_window_longer_than_the_whole_trajectory(tmp_path):
    w = _warnings(write_config(tmp_path, CONFIGS / "circle.yaml", generation={"N_pred": 60}, trajectory=SHORT))
    assert any(x.startswith("generation.N_pred: the window N_pred T = 60 x 0.05 s = 3 s is longer than the "
                            "whole trajectory (2.6 s") for x in w), w


def test_a_zero_fit_weight_on_a_specified_state(tmp_path):
    w = _warnings(write_config(tmp_path, CONFIGS / "circle.yaml", generation={"Q_bar": 0}, trajectory=SHORT))
    assert "generation.Q_bar: zero weight on the specified state(s) x, y, z, yaw: the plan ignores the desired " \
           "trajectory there" in w
    w = _warnings(write_config(tmp_path, CONFIGS / "circle.yaml", generation={"Q_bar": {"x": 1e4, "y": 1e4, "z": 1e4}},
                               trajectory=SHORT))
    assert any(x.startswith("generation.Q_bar: zero weight on the specified state(s) yaw:") for x in w), w


def test_a_box_active_in_most_intervals_a_far_fit_and_violations_between_the_instants(tmp_path):
    """A point mass asked for a 30 cm circle in 0.8 s with one constraint instant per interval:
    the box binds in most intervals, the plan misses the circle, and its inputs leave the box
    between the instants."""
    p = write_config(tmp_path, CONFIGS / "point_mass.yaml", basis={"t_constraints": [0.025]},
                     trajectory={"kind": "circle", "diameter": 0.3, "period": 0.8, "specify_yaw": False,
                                 "lead_in": 0.5, "lead_out": 0.5})
    plan = generate(load_config(p))
    w = json.loads(plan.stats["warnings"])
    n_box = plan.stats["intervals_with_active_box"]
    assert n_box > WARN_BOX_SHARE * plan.N
    assert f"model.u_min/u_max: the input box (23) is active in {n_box} of {plan.N} intervals" in " ".join(w)
    assert any(x.startswith("trajectory: the plan misses x by") for x in w), w
    between = [x for x in w if x.startswith("basis.t_constraints: the plan's ")]
    assert len(between) == 1 and "between the constraint instants" in between[0]
    assert plan.stats["box_violation_between"] > WARN_BETWEEN_SHARE * 4.0  # of the 4 m/s^2 range


def test_the_cli_warns_on_stderr_records_them_and_strict_refuses(tmp_path):
    cfg = write_config(tmp_path, CONFIGS / "circle.yaml", generation={"Q_bar": 0}, trajectory=SHORT)
    out = tmp_path / "plan.h5"
    r = runner.invoke(app, ["generate", str(cfg), "-o", str(out), "-q"])
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert f"warning: {cfg}: generation.Q_bar: zero weight on the specified state(s) x, y, z, yaw: the " \
           "plan ignores the desired trajectory there" in lines
    assert all(ln.startswith(f"warning: {cfg}: ") for ln in lines)
    recorded = json.loads(art.read_plan(out).stats["warnings"])
    assert recorded == [ln.split(f"{cfg}: ", 1)[1] for ln in lines]
    with h5py.File(out) as f:  # a JSON list attribute of plan/stats
        assert isinstance(json.loads(f["plan/stats"].attrs["warnings"]), list)
    out.unlink()
    r = runner.invoke(app, ["generate", str(cfg), "-o", str(out), "-q", "--strict"])
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"error: {cfg}: {recorded[0]}"), r.output
    assert f"(and {len(recorded) - 1} more); --strict: no plan written" in lines[0] and not out.exists()
    # a plan without warnings: nothing on stderr, an empty list recorded, --strict writes it
    cfg = write_config(tmp_path, CONFIGS / "circle.yaml", trajectory=SHORT)
    r = runner.invoke(app, ["generate", str(cfg), "-o", str(out), "-q", "--strict"])
    assert r.exit_code == 0 and r.stderr.strip() == "", r.output
    assert json.loads(art.read_plan(out).stats["warnings"]) == []


def test_a_slow_lambda_is_named_as_the_cause_without_a_solver_warning(tmp_path):
    cfg = load_config(write_config(tmp_path, CONFIGS / "circle.yaml", basis={"lambda": 0.004}, trajectory=SHORT))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(InfeasibleError) as exc:
            generate(cfg)
    msg = str(exc.value)
    assert msg.startswith("basis.lambda: 0.004 1/s is too slow for the window N_pred T = 1.25 s"), msg
    assert "basis.s" in msg and "generation.beta" not in msg and "\n" not in msg
    assert not [w for w in caught if issubclass(w.category, UserWarning)], [str(w.message) for w in caught]


def test_a_lambda_too_fast_to_evaluate_is_named_not_an_internal_error(tmp_path):
    from lmpc_cli.errors import ConfigError

    cfg = load_config(write_config(tmp_path, CONFIGS / "circle.yaml", basis={"lambda": 7.2e76}, trajectory=SHORT))
    with pytest.raises(ConfigError, match=r"^basis\.lambda: 7\.2e\+76 1/s is too fast for the window"):
        generate(cfg)
    # an absurd window is a warning, not this error (lambda N_pred T = 5000: the basis still evaluates)
    w = _warnings(write_config(tmp_path, CONFIGS / "circle.yaml", generation={"T": 40.0}))
    assert w[0] == "generation.T: one interval (40 s) is longer than the task (6 s)"


@pytest.mark.parametrize("s, lam, W, refused", [
    (16, 5e19, 1.0, False),  # 2 lambda W = 1e20: 15 x 20 = 300 digits, the limit itself
    (16, 5e18, 100.0, True),  # 2 lambda W = 1e21: 315 digits
    (1000, 0.5, 1.0, False),  # 2 lambda W = 1: the polynomials stay small whatever s
    (1000, 0.25, 1.0, False),
    (1, 1e300, 1.0, False),  # s = 1: tau_1 has no polynomial factor
])
def test_the_basis_range_check_at_its_limit(s, lam, W, refused):
    """``check_basis_range``: refused when (s - 1) log10(max(2 lambda W, 1)) exceeds 300, the
    decimal digits of the largest double (the powers of ten used here are exact doubles)."""
    import math

    from lmpc_cli.errors import ConfigError
    from lmpc_cli.generate import check_basis_range

    assert math.log10(1e20) == 20.0 and 2.0 * 5e19 * 1.0 == 1e20 and 2.0 * 5e18 * 100.0 == 1e21
    if not refused:
        check_basis_range(s, lam, W)
        return
    with pytest.raises(ConfigError) as exc:
        check_basis_range(s, lam, W)
    assert str(exc.value) == (
        "basis.lambda: 5e+18 1/s is too fast for the window N_pred T = 100 s (lambda N_pred T = 5e+20): its 16 "
        "Laguerre functions cannot be evaluated over it (the polynomials of 2 lambda t reach 1e300); lower "
        "basis.lambda (the paper: 5 1/s for a 1.25 s window)")


def test_the_box_binds_line_compares_with_the_same_plan_without_the_box(tmp_path):
    """A 30 cm circle in 1.2 s for the point mass (a_max 2 m/s^2): the box binds in most
    intervals and y is missed by more than 10 times what the basis resolves. The free fit the
    line quotes is the fit of the same generation with a box that never binds (a_max 1e6, where
    every interval takes the exact KKT solve, as generate's free fit does)."""
    traj = {"kind": "circle", "diameter": 0.3, "period": 1.2, "specify_yaw": False, "lead_in": 0.5,
            "lead_out": 0.5}
    plan = generate(load_config(write_config(tmp_path, CONFIGS / "point_mass.yaml", trajectory=traj)))
    free = generate(load_config(write_config(tmp_path, CONFIGS / "point_mass.yaml", trajectory=traj,
                                             model={"kind": "point_mass", "a_max": 1e6})))
    assert free.stats["intervals_with_active_box"] == 0 and plan.stats["intervals_with_active_box"] > 0
    fit, free_fit = plan.stats["rms_fit"][1], free.stats["rms_fit"][1]  # y
    assert fit > 10 * free_fit and fit > 0.01 * 0.3
    w = json.loads(plan.stats["warnings"])
    assert f"trajectory: the plan misses y by {fit:.3g} m RMS over the task, {fit / free_fit:.0f}x the " \
           f"{free_fit:.3g} m the basis fits without the input box (the box binds; the desired y spans 0.3 m)" in w, w
