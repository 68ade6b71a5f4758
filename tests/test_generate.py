"""Trajectory generation (Section III): residuals of (20)-(24), fit accuracy, replanning (40)."""

import dataclasses

import numpy as np
import pytest

from lmpc_cli import artifacts as art
from lmpc_cli import basis
from lmpc_cli.config import load_config
from lmpc_cli.errors import ConfigError, InfeasibleError
from lmpc_cli.generate import generate, sample_plan, verify_plan
from lmpc_cli.problem import dynamics_matrices
from tests.helpers import write_config


@pytest.fixture(scope="module")
def circle_plan():
    from tests.helpers import CONFIGS

    return generate(load_config(CONFIGS / "circle.yaml"))


def _check_residuals(plan):
    st = verify_plan(plan)
    assert st["dynamics_residual"] <= 1e-8
    assert st["state_continuity"] <= 1e-8 and st["input_continuity"] <= 1e-8
    assert st["box_violation_instants"] <= 1e-8
    assert st["sampling_error"] <= 1e-12
    return st


def test_circle_plan_satisfies_the_constraints(circle_plan):
    _check_residuals(circle_plan)
    # residual of (20) recomputed independently, interval by interval, scaled by the largest coefficient
    A_x, B_u, G_v = dynamics_matrices(circle_plan.model, circle_plan.s, circle_plan.lam)
    for j in range(circle_plan.N):
        r = A_x @ circle_plan.eta_x[j] + B_u @ circle_plan.eta_u[j] + G_v @ circle_plan.eta_v[j]
        assert np.max(np.abs(r)) <= 1e-8 * np.max(np.abs(circle_plan.eta_x[j]))


def test_circle_plan_meets_the_millimetre_fit(circle_plan):
    st = circle_plan.stats
    assert st["rms_xy_task_m"] <= 1e-3
    # the plan starts at the desired initial state (24) and at rest
    np.testing.assert_allclose(circle_plan.x[0], 0.0, atol=1e-9)


def test_paper_unweighted_fit_is_several_millimetres_off(tmp_path, circle_config):
    """beta = 0 is the paper's fit (13); docs/generation.md reports ~6 mm."""
    plan = generate(load_config(write_config(tmp_path, circle_config, generation={"beta": 0.0})))
    _check_residuals(plan)
    assert 3e-3 < plan.stats["rms_xy_task_m"] < 10e-3


def test_offsets_zero_the_window_end(circle_plan):
    """x_b,j equals the desired position at the end of window j (Section III)."""
    p = circle_plan
    W = p.N_pred * p.T
    for j in (0, 40, 100):
        t_end = min(j * p.T + W, p.desired_t[-1])
        k = int(round(t_end / p.Ts))
        np.testing.assert_allclose(p.x_b[j, :2], p.desired_x[min(k, p.t.size - 1), :2], atol=2e-4)


def test_plan_equals_coefficients_between_samples(circle_plan):
    p = circle_plan
    t = np.array([0.0123, 3.4567, 6.789])
    x, u = sample_plan(p.eta_x, p.eta_u, p.x_b, p.T, t, p.s, p.lam)
    j = np.floor(t / p.T).astype(int)
    for i in range(t.size):
        np.testing.assert_allclose(x[i], basis.evaluate(p.eta_x[j[i]], t[i] - j[i] * p.T, p.s, p.lam) + p.x_b[j[i]])


def test_user_model_with_csv_trajectory(quad_config):
    plan = generate(load_config(quad_config))
    _check_residuals(plan)
    assert plan.model.m == 4
    assert plan.stats["rms_xy_task_m"] <= 1e-3
    assert np.isnan(plan.desired_x[:, plan.model.state_names.index("pitch")]).all()
    assert plan.desired_weight[plan.model.state_names.index("pitch")] == 0.0


def test_active_input_box_is_respected(quad_config):
    """A torque box that binds on many intervals: (20)-(23) still hold to rounding error."""
    c = load_config(quad_config)
    tight = dataclasses.replace(c.model, u_min=np.array([-5, -0.005, -0.005, -0.1]),
                                u_max=np.array([5, 0.005, 0.005, 0.1]))
    plan = generate(dataclasses.replace(c, model=tight))
    st = _check_residuals(plan)
    assert plan.stats["intervals_with_active_box"] > 10
    assert st["box_violation_instants"] <= 1e-8
    assert plan.stats["rms_xy_task_m"] <= 1e-3  # the fit survives the saturation


def test_infeasible_interval_names_j_and_the_constraint(tmp_path, circle_config):
    c = load_config(circle_config)
    tiny = dataclasses.replace(c.model, u_min=np.full(9, -1e-4), u_max=np.full(9, 1e-4))
    with pytest.raises(InfeasibleError, match=r"interval j=\d+ .*(input box \(23\)|continuity)"):
        generate(dataclasses.replace(c, model=tiny))


def test_replanning_with_a_disturbance_satisfies_eq40(tmp_path, circle_config):
    from lmpc_cli.learn import fit_disturbance

    cfg = load_config(write_config(tmp_path, circle_config,
                                   trajectory={"kind": "circle", "period": 2.0, "lead_in": 0.5, "lead_out": 0.5}))
    base = generate(cfg)
    K, nv, s = base.t.size, cfg.model.nv, cfg.basis.s
    t = base.t
    v = np.zeros((K, nv))
    v[:, nv - 1] = 0.3 * np.sin(2 * np.pi * t / 2.0)  # a rate-equation (torque) disturbance
    v[:, 0] = 0.05  # a constant force along x
    eta_v = fit_disturbance(v, cfg.controller.Ts, cfg.learning.T_v, cfg.learning.r, s, cfg.basis.lam)
    lr = art.Learned(1, cfg.learning.T_v, cfg.learning.r, "0" * 64, cfg.model.G, v, np.zeros((K, nv, nv)),
                     eta_v, s, cfg.basis.lam, cfg.controller.Ts, cfg.model.fingerprint(), cfg.to_yaml())
    plan = generate(cfg, learned=lr)
    assert np.any(plan.eta_v != 0)
    _check_residuals(plan)  # includes G_v eta_v in the dynamics residual
    assert not np.allclose(plan.u, base.u)


def test_learned_for_another_model_is_refused(tmp_path, circle_config, quad_config):
    from lmpc_cli.errors import ArtifactError

    cfg = load_config(circle_config)
    q = load_config(quad_config)
    lr = art.Learned(1, 1.0, 0.1, "0" * 64, q.model.G, np.zeros((10, 12)), np.zeros((10, 12, 12)),
                     np.zeros((1, 60)), 5, 5.0, 0.01, q.model.fingerprint(), q.to_yaml())
    with pytest.raises(ArtifactError, match="another model"):
        generate(cfg, learned=lr)


@pytest.mark.parametrize("rows,match", [
    ("t,x\n0,0\n0.2,0.1\n0.1,0\n", "unsorted times"),
    ("t,x\n0,0\n0.1,0.1\n0.1,0\n", "duplicate times"),
    ("t,x\n0,0\n", "at least 2 samples"),
    ("t,x\n0,0\n0.1,nan\n", "NaN"),
    ("t,q\n0,0\n0.1,1\n", "column 'q' is not a state"),
    ("x,y\n0,0\n0.1,1\n", "no column 't'"),
    ("t,x\n0,0,1\n0.1,1,2\n", "columns"),
])
def test_bad_trajectory_files(tmp_path, quad_config, rows, match):
    csv = tmp_path / "path.csv"
    csv.write_text(rows)
    p = write_config(tmp_path, quad_config, trajectory={"kind": "file", "path": str(csv)})
    with pytest.raises(ConfigError, match=match):
        generate(load_config(p))


def test_plan_round_trip(tmp_path, circle_plan):
    path = tmp_path / "plan.h5"
    art.write_plan(path, circle_plan)
    back = art.read_plan(path)
    for name in ("eta_x", "eta_u", "eta_v", "x_b", "t", "x", "u", "desired_weight"):
        np.testing.assert_array_equal(getattr(back, name), getattr(circle_plan, name))
    np.testing.assert_array_equal(np.isnan(back.desired_x), np.isnan(circle_plan.desired_x))
    assert back.model.fingerprint() == circle_plan.model.fingerprint()
    assert back.stats["rms_xy_task_m"] == circle_plan.stats["rms_xy_task_m"]


@pytest.mark.parametrize("traj", [
    {"kind": "figure8", "size": 0.2, "period": 4.0},
    {"kind": "pulse", "amplitude": 0.1, "duration": 2.0, "axis": "x"},
    {"kind": "step", "dx": 0.05, "dy": 0.0, "dz": 0.02, "hold": 2.0},
])
def test_other_built_in_shapes(tmp_path, circle_config, traj):
    plan = generate(load_config(write_config(tmp_path, circle_config, trajectory={**traj, "lead_in": 0.5,
                                                                                   "lead_out": 1.0})))
    _check_residuals(plan)
    if traj["kind"] != "step":  # a step cannot be followed exactly; smooth shapes can
        assert plan.stats["rms_xy_task_m"] <= 2e-3


# ----------------------------------------------------------------------------- cost and size (issue 16)


@pytest.mark.parametrize("case", ["circle", "irregular"])
def test_window_lookup_matches_the_desired_trajectory(case):
    """The per-interval lookup gives exactly what Desired.at and the sample mask give."""
    from lmpc_cli.generate import _WindowLookup
    from lmpc_cli.trajectories import Desired, desired_from_mapping

    names = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "wx", "wy", "wz")
    if case == "circle":
        d = desired_from_mapping({"kind": "circle", "period": 3.0, "lead_in": 0.5, "lead_out": 0.7}, names)
    else:  # irregular samples, a NaN (unspecified) state
        rng = np.random.default_rng(3)
        t = np.concatenate([[0.0], np.cumsum(rng.uniform(1e-4, 0.2, 400))])
        x = rng.normal(size=(t.size, 12))
        x[:, 5] = np.nan
        d = Desired(t, x, (0.0, float(t[-1])))
    lk = _WindowLookup(d)
    np.testing.assert_array_equal(lk.specified, d.specified)
    probe = np.concatenate([np.linspace(-1.0, d.duration + 1.0, 997), d.t[::37]])
    np.testing.assert_array_equal(lk.at(probe), d.at(probe))
    for a in np.linspace(-0.5, d.duration + 0.5, 41):
        for w in (1e-6, 0.05, 1.25, 10.0):
            np.testing.assert_array_equal(lk.inside(a, a + w), d.t[(d.t > a) & (d.t < a + w)])


def test_generation_touches_the_whole_trajectory_a_fixed_number_of_times(tmp_path, circle_config, monkeypatch):
    """Per-interval work must not scan every desired sample (that made generation quadratic in the
    duration: 30 s took 2.2 s, 240 s 104 s). Whole-trajectory scans are counted for two durations;
    they must not grow with N. Times are measured by benchmarks/generation_time.py."""
    from lmpc_cli import trajectories

    calls = {"at": 0, "specified": 0}
    at, spec = trajectories.Desired.at, trajectories.Desired.specified.fget

    def counted_at(self, t):
        calls["at"] += 1
        return at(self, t)

    def counted_spec(self):
        calls["specified"] += 1
        return spec(self)

    monkeypatch.setattr(trajectories.Desired, "at", counted_at)
    monkeypatch.setattr(trajectories.Desired, "specified", property(counted_spec))
    counts = []
    for revs in (0.5, 2.0):
        cfg = load_config(write_config(tmp_path, circle_config, trajectory={
            "kind": "circle", "period": 2.0, "revolutions": revs, "lead_in": 0.2, "lead_out": 0.2}))
        calls.update(at=0, specified=0)
        plan = generate(cfg)
        counts.append((plan.N, dict(calls)))
    (n1, c1), (n2, c2) = counts
    assert n2 > 3 * n1
    assert c1 == c2, counts


@pytest.mark.parametrize("limit", [1, 10, 169])
def test_too_many_intervals_are_refused_before_any_work(circle_config, monkeypatch, limit):
    """The circle has 170 intervals: any smaller limit is a one-line ConfigError naming the config."""
    import lmpc_cli.generate as gen

    monkeypatch.setattr(gen, "_solve_interval", lambda *a: pytest.fail("work started"))
    with pytest.raises(ConfigError, match=rf"circle\.yaml: trajectory: 170 intervals .* limit of {limit} "
                                          r"intervals.*generation\.max_intervals") as exc:
        generate(load_config(circle_config), max_intervals=limit)
    assert "\n" not in str(exc.value)


def test_the_default_limit_refuses_a_long_trajectory(tmp_path, circle_config, monkeypatch):
    import lmpc_cli.generate as gen

    monkeypatch.setattr(gen, "_solve_interval", lambda *a: pytest.fail("work started"))
    cfg = load_config(write_config(tmp_path, circle_config, trajectory={
        "kind": "pulse", "duration": gen.MAX_INTERVALS * 0.05 + 1.0}))
    with pytest.raises(ConfigError, match=f"limit of {gen.MAX_INTERVALS} intervals"):
        generate(cfg)


def test_progress_is_reported_from_start_to_end_and_bounded(tmp_path, circle_config, monkeypatch):
    import lmpc_cli.generate as gen

    monkeypatch.setattr(gen, "PROGRESS_STEPS", 7)
    seen = []
    plan = generate(load_config(circle_config), progress=lambda done, total: seen.append((done, total)))
    assert seen[0] == (-(-plan.N // 7), plan.N) and seen[-1] == (plan.N, plan.N)
    assert all(t == plan.N for _, t in seen) and all(a < b for (a, _), (b, _) in zip(seen, seen[1:]))
    assert len(seen) <= 7 + 1


def test_the_limit_comes_from_the_config_when_it_has_one(circle_config, monkeypatch):
    """generation.max_intervals (once config.py has the key) is the default limit."""
    import lmpc_cli.generate as gen

    cfg = load_config(circle_config)
    g = cfg.generation
    fields = {f.name: getattr(g, f.name) for f in dataclasses.fields(g)}
    with_key = type("G", (), {**fields, "max_intervals": 100})
    monkeypatch.setattr(gen, "_solve_interval", lambda *a: pytest.fail("work started"))
    with pytest.raises(ConfigError, match="limit of 100 intervals"):
        generate(dataclasses.replace(cfg, generation=with_key))
