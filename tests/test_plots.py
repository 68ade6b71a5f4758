"""Tests of lmpc_cli.plots on synthetic, contract-conforming artifacts.

The files hold what the contract (docs/ARTIFACTS.md, schema version 1)
requires and few of lmpc 0.1's additions (no units, no ``plan/stats``, a
flight without its ``model`` group unless asked for), so the figures are
shown to work from the contract alone; they are read by lmpc_cli.artifacts.
"""

from __future__ import annotations

import datetime
from pathlib import Path

import h5py
import matplotlib
import matplotlib.image as mpimg
import numpy as np
import pytest

from lmpc_cli import artifacts as art
from lmpc_cli import frames, plots, stages
from lmpc_cli.errors import ArtifactError
from lmpc_cli.metrics import tracking_errors
from lmpc_cli.plots.plan import _fig2_states

TS = 0.01  # s, controller period
DURATION = 6.0  # s, the paper's circle
RADIUS = 0.1  # m, 20 cm diameter
S, LAMBDA, T_INT, N_PRED = 5, 5.0, 0.05, 25


# ----------------------------------------------------------------------------
# Synthetic artifacts
# ----------------------------------------------------------------------------


def _root_attrs(f: h5py.File, schema: str) -> None:
    f.attrs["schema"] = schema
    f.attrs["schema_version"] = 1
    f.attrs["lmpc_version"] = "0.1.0"
    f.attrs["config"] = "model: {kind: flying_platform}\n"
    f.attrs["created"] = datetime.datetime(2024, 1, 1, tzinfo=datetime.timezone.utc).isoformat()


def circle(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Counter-clockwise circle of 20 cm diameter starting from the origin (Fig. 4)."""
    w = 2 * np.pi / DURATION
    return RADIUS * np.sin(w * t), RADIUS * (1 - np.cos(w * t))


def fp_trajectories(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(desired (K,12) with NaN where unspecified, feasible (K,12), inputs (K,9))."""
    K = t.size
    w = 2 * np.pi / DURATION
    x, y = circle(t)
    des = np.full((K, 12), np.nan)
    des[:, frames.IX], des[:, frames.IY], des[:, frames.IZ], des[:, frames.IYAW] = x, y, 0.0, 0.0
    feas = np.zeros((K, 12))
    lag = 1.0 - np.exp(-t / 0.15)  # the feasible plan starts from rest
    feas[:, frames.IX], feas[:, frames.IY] = x * lag, y * lag
    feas[:, frames.IVX] = np.gradient(feas[:, frames.IX], t)
    feas[:, frames.IVY] = np.gradient(feas[:, frames.IY], t)
    ax_, ay_ = np.gradient(feas[:, frames.IVX], t), np.gradient(feas[:, frames.IVY], t)
    feas[:, frames.IPITCH] = ax_ / frames.GRAVITY
    feas[:, frames.IROLL] = -ay_ / frames.GRAVITY
    feas[:, frames.IWX] = np.gradient(feas[:, frames.IROLL], t)
    feas[:, frames.IWY] = np.gradient(feas[:, frames.IPITCH], t)
    u = np.zeros((K, 9))
    for fan in range(3):
        phase = 2 * np.pi * fan / 3
        u[:, 3 * fan] = 0.05 * np.sin(w * t + phase) * lag
        u[:, 3 * fan + 1] = 0.04 * np.cos(w * t + phase) * lag
        u[:, 3 * fan + 2] = 0.3 * np.sin(2 * w * t + phase) * lag
    return des, feas, u


def write_plan(path: Path, *, names=frames.STATE_NAMES, inputs=frames.INPUT_NAMES, des=None, feas=None,
               u=None, t=None, drop: str | None = None, schema: str = "lmpc.plan") -> Path:
    if t is None:
        t = np.arange(0.0, DURATION + TS / 2, TS)
    if des is None:
        des, feas, u = fp_trajectories(t)
    n, m = feas.shape[1], u.shape[1]
    nv = n
    N = int(round(DURATION / T_INT))
    with h5py.File(path, "w") as f:
        _root_attrs(f, schema)
        g = f.create_group("model")
        g["A"], g["B"], g["G"] = np.zeros((n, n)), np.zeros((n, m)), np.eye(n, nv)
        g["u_min"] = np.tile([-0.2, -0.2, -0.8], m // 3 + 1)[:m]
        g["u_max"] = np.tile([0.2, 0.2, 0.8], m // 3 + 1)[:m]
        g["u_hover"] = np.full(m, 1.0)
        g.attrs["state_names"] = list(names)
        g.attrs["input_names"] = list(inputs)
        b = f.create_group("basis")
        b.attrs["s"], b.attrs["lambda"] = S, LAMBDA
        b["t_constraints"] = np.array([0.026, 0.141, 0.360, 0.709, 1.264])
        p = f.create_group("plan")
        p.attrs["T"], p.attrs["N_pred"], p.attrs["Ts"] = T_INT, N_PRED, TS
        p["eta_x"], p["eta_u"] = np.zeros((N, n * S)), np.zeros((N, m * S))
        p["eta_v"], p["x_b"] = np.zeros((N, nv * S)), np.zeros((N, n))
        p["t"], p["x"], p["u"] = t, feas, u
        d = f.create_group("desired")
        d["t"], d["x"] = t, des
        d["weight"] = np.where(np.any(np.isfinite(des), axis=0), 1.0, 0.0)
        if drop is not None:
            del f[drop]
    return path


def write_flight(path: Path, plan_path: Path, *, trial: int = 1, offset=(0.0, 0.0), noise: float = 0.0,
                 seed: int = 0, with_truth: bool = True, with_model: bool = False) -> Path:
    """A flight whose true path is the plan's feasible path shifted by ``offset`` (m);
    ``with_model`` copies the plan's ``model`` group into it, as lmpc 0.1 writes."""
    rng = np.random.default_rng(seed)
    with h5py.File(plan_path, "r") as pf:
        t, x_ref, u_ref = pf["plan/t"][()], pf["plan/x"][()], pf["plan/u"][()]
        names = [str(v) for v in pf["model"].attrs["state_names"]]
    K, n = x_ref.shape
    x_true = x_ref.copy()
    if "x" in names:
        ix, iy = names.index("x"), names.index("y")
        x_true[:, ix] += offset[0]
        x_true[:, iy] += offset[1]
    # a smooth, repeatable tracking error of amplitude ``noise`` (m, rad, ...)
    w = 2 * np.pi / DURATION
    phase = rng.uniform(0, 2 * np.pi, n)
    x_true += noise * np.sin(3 * w * t[:, None] + phase) * (1 - np.exp(-t[:, None] / 0.3))
    with h5py.File(path, "w") as f:
        _root_attrs(f, "lmpc.flight")
        f.attrs.update(plan_sha256="0" * 64, plant="sim", controller="pmpc", solver="gfdg", seed=seed,
                       trial=trial, status="completed", status_reason="")
        f["t"], f["x"] = t, x_true + 1e-4 * rng.standard_normal(x_true.shape)
        f["u"] = u_ref + 0.01 * rng.standard_normal(u_ref.shape)
        f["x_ref"], f["u_ref"] = x_ref, u_ref
        if with_truth:
            f["x_true"] = x_true
        solve = 25e-6 * np.exp(0.4 * rng.standard_normal(K))
        solve[rng.integers(0, K, 5)] *= 40.0  # a few saturated solves
        f["timing/solve_s"], f["timing/step_s"] = solve, solve + 60e-6
        f["timing/iterations"] = np.where(solve > 2e-4, 500, 1).astype(np.int64)
        f["timing/deadline_miss"] = np.zeros(K, dtype=bool)
        f["converged"] = solve <= 2e-4  # the saturated solves hit the iteration limit
        if with_model:
            with h5py.File(plan_path, "r") as pf:
                pf.copy("model", f)
    return path


def write_learned(path: Path, trial: int, n: int = 12) -> Path:
    with h5py.File(path, "w") as f:
        _root_attrs(f, "lmpc.learned")
        f.attrs.update(trial=trial, T_v=T_INT, r=1e-3, flight_sha256="0" * 64)
        f["model/G"] = np.eye(n)
        K = int(round(DURATION / TS)) + 1
        f["kf/v_mean"], f["kf/v_var"] = np.zeros((K, n)), np.tile(np.eye(n), (K, 1, 1))
        f["eta_v"] = np.zeros((int(round(DURATION / T_INT)), n * S))
    return path


def make_run(root: Path, n_trials: int = 2) -> Path:
    """run/trial_K/{plan,flight,learned}.h5 with errors shrinking over trials."""
    for k in range(1, n_trials + 1):
        d = root / f"trial_{k}"
        d.mkdir(parents=True)
        plan = write_plan(d / "plan.h5")
        write_flight(d / "flight.h5", plan, trial=k, offset=(0.006 / k, -0.004 / k), noise=0.002 / k, seed=k)
        write_learned(d / "learned.h5", k)
    return root


def assert_png(path: Path, min_px: int = 400) -> None:
    assert path.is_file() and path.suffix == ".png", path
    img = mpimg.imread(path)
    assert img.ndim == 3 and min(img.shape[:2]) >= min_px, (path, img.shape)
    rgb = img[..., :3].reshape(-1, 3)
    assert np.ptp(rgb, axis=0).max() > 0.5, f"{path} is (nearly) a single colour"
    # a real plot: a fair amount of non-white ink, but not a filled canvas
    ink = np.mean(np.any(rgb < 0.9, axis=1))
    assert 0.005 < ink < 0.6, (path, ink)


@pytest.fixture(scope="module")
def fp_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("fp")
    plan = write_plan(d / "plan.h5")
    flight = write_flight(d / "flight.h5", plan, offset=(0.003, 0.0), noise=0.001)
    return plan, flight


# ----------------------------------------------------------------------------
# Tests
# ----------------------------------------------------------------------------


def test_plot_plan_writes_figures(fp_files, tmp_path):
    plan, _ = fp_files
    before = dict(matplotlib.rcParams)
    paths = plots.plot_plan(plan, tmp_path / "out")
    assert [p.name for p in paths] == ["plan_fig2.png", "plan_xy.png", "plan_inputs.png"]
    for p in paths:
        assert_png(p)
    assert dict(matplotlib.rcParams) == before, "rcParams changed"
    assert not list((tmp_path / "out").glob(".*tmp")), "temporary file left behind"


def test_plot_plan_pdf(fp_files, tmp_path):
    plan, _ = fp_files
    paths = plots.plot_plan(plan, tmp_path, pdf=True)
    assert sorted(p.name for p in paths) == sorted(
        ["plan_fig2.png", "plan_fig2.pdf", "plan_xy.png", "plan_xy.pdf", "plan_inputs.png", "plan_inputs.pdf"])
    for p in paths:
        if p.suffix == ".pdf":
            assert p.read_bytes()[:5] == b"%PDF-"


def test_plot_flight_with_plan(fp_files, tmp_path):
    plan, flight = fp_files
    paths = plots.plot_flight(flight, tmp_path, plan_path=plan)
    assert [p.name for p in paths] == ["flight_xy.png", "flight_states.png", "flight_inputs.png",
                                       "flight_timing.png"]
    for p in paths:
        assert_png(p)


def test_plot_flight_without_plan(fp_files, tmp_path):
    _, flight = fp_files
    paths = plots.plot_flight(flight, tmp_path)
    assert {p.name for p in paths} == {"flight_xy.png", "flight_states.png", "flight_inputs.png",
                                       "flight_timing.png"}


def test_plot_report_two_trials(tmp_path):
    run = make_run(tmp_path / "run", 2)
    paths = plots.plot_report(run)
    assert [p.name for p in paths] == ["fig4_paths.png", "fig4_states.png", "error_per_trial.png"]
    assert all(p.parent == run for p in paths)
    for p in paths:
        assert_png(p)


def test_plot_report_sorts_trials_numerically(tmp_path):
    run = make_run(tmp_path / "run", 2)
    (run / "trial_2").rename(run / "trial_10")
    assert [k for k, _ in stages.trial_dirs(run)] == [1, 10]  # the listing plot_report uses
    paths = plots.plot_report(run, tmp_path / "elsewhere")
    assert all(p.parent == tmp_path / "elsewhere" for p in paths)


def test_plot_compare(tmp_path):
    run = make_run(tmp_path / "run", 2)
    other = tmp_path / "lqr"
    other.mkdir()
    plan = write_plan(other / "plan.h5")
    lqr = write_flight(other / "flight.h5", plan, offset=(0.01, 0.005))
    results = {
        "pmpc": {"trial_1": run / "trial_1/flight.h5", "trial_6": run / "trial_2/flight.h5",
                 "plan": run / "trial_1/plan.h5"},
        "lqr": {"trial_1": lqr, "trial_6": None, "plan": plan},
    }
    paths = plots.plot_compare(results, tmp_path / "cmp")
    assert [p.name for p in paths] == ["compare_xy.png"]
    assert_png(paths[0])


def errors(flight: Path, plan: Path | None = None) -> dict:
    """The xy errors the report and compare figures show (lmpc_cli.metrics.tracking_errors)."""
    return tracking_errors(art.read_flight(flight), None if plan is None else art.read_plan(plan))


def test_errors_constant_offset(tmp_path):
    # flown path = desired + 3 mm in x, exactly: rms = max = 3 mm, against desired and plan
    t = np.arange(0.0, DURATION + TS / 2, TS)
    des, _, u = fp_trajectories(t)
    feas = np.nan_to_num(des)  # feasible = desired on x, y
    plan = write_plan(tmp_path / "plan.h5", des=des, feas=feas, u=u, t=t)
    flight = write_flight(tmp_path / "flight.h5", plan, offset=(0.003, 0.0))
    res = errors(flight, plan)
    assert res["rms_des_m"] == pytest.approx(0.003, abs=1e-12)
    assert res["max_des_m"] == pytest.approx(0.003, abs=1e-12)
    assert res["rms_ref_m"] == pytest.approx(0.003, abs=1e-12)


def test_errors_skip_unspecified(tmp_path):
    # desired NaN over the second half: only the first half counts (else the error would be NaN)
    t = np.arange(0.0, 2.0 + TS / 2, TS)
    des = np.full((t.size, 12), np.nan)
    des[:, 0], des[:, 1] = 0.05 * t, 0.0
    des[t > 1.0 + 1e-9, :2] = np.nan
    feas = np.nan_to_num(des)
    feas[t > 1.0 + 1e-9, 0] = 0.05 * t[t > 1.0 + 1e-9]
    u = np.zeros((t.size, 9))
    plan = write_plan(tmp_path / "plan.h5", des=des, feas=feas, u=u, t=t)
    flight = write_flight(tmp_path / "flight.h5", plan, offset=(0.0, 0.002))
    res = errors(flight, plan)
    assert res["rms_des_m"] == pytest.approx(0.002, abs=1e-12)
    assert res["max_des_m"] == pytest.approx(0.002, abs=1e-12)


def test_errors_count_the_task_window_only(tmp_path):
    # 2 mm off during the task (plan/stats t_task_start..t_task_end), 10 mm off in the lead-in/out
    t = np.arange(0.0, DURATION + TS / 2, TS)
    des, _, u = fp_trajectories(t)
    plan = write_plan(tmp_path / "plan.h5", des=des, feas=np.nan_to_num(des), u=u, t=t)
    with h5py.File(plan, "a") as f:
        f["plan"].create_group("stats").attrs.update(t_task_start=1.0, t_task_end=5.0)
    flight = write_flight(tmp_path / "flight.h5", plan, offset=(0.002, 0.0))
    with h5py.File(flight, "a") as f:
        x = f["x_true"][()]
        x[(t < 1.0 - 1e-9) | (t > 5.0 + 1e-9), frames.IX] += 0.008
        f["x_true"][...] = x
    res = errors(flight, plan)
    assert res["rms_des_m"] == pytest.approx(0.002, abs=1e-12)
    assert res["max_des_m"] == pytest.approx(0.002, abs=1e-12)
    assert res["max_ref_m"] == pytest.approx(0.010, abs=1e-12)  # against the plan: every sample


def test_without_plan_errors_are_against_x_ref(tmp_path):
    plan = write_plan(tmp_path / "p.h5")
    flight = write_flight(tmp_path / "flight.h5", plan, offset=(0.0, 0.004), with_model=True)
    res = errors(flight)
    assert "rms_des_m" not in res
    assert res["rms_ref_m"] == pytest.approx(0.004, abs=1e-12)
    # compare without plans: the flights' model groups name the states, errors are against x_ref
    paths = plots.plot_compare({"pmpc": {"trial_1": flight}}, tmp_path / "cmp")
    assert [p.name for p in paths] == ["compare_xy.png"]
    assert_png(paths[0])
    bare = write_flight(tmp_path / "bare.h5", plan)  # no model group, no plan: the states are unknown
    with pytest.raises(ArtifactError, match=r"bare\.h5: no model group and no plan given"):
        plots.plot_compare({"pmpc": {"trial_1": bare}}, tmp_path / "cmp")


def test_user_model_without_x_y_pitch(tmp_path):
    t = np.arange(0.0, 3.0 + TS / 2, TS)
    feas = np.stack([np.sin(t), np.cos(2 * t), 0.1 * t], axis=1)
    des = feas.copy()
    des[:, 1:] = np.nan  # only the first state is specified
    u = np.stack([np.sin(3 * t), 0.5 * np.cos(t)], axis=1)
    plan = write_plan(tmp_path / "plan.h5", names=("angle", "rate", "drift"), inputs=("torque", "brake"),
                      des=des, feas=feas, u=u, t=t)
    paths = plots.plot_plan(plan, tmp_path / "out")
    assert [p.name for p in paths] == ["plan_fig2.png", "plan_inputs.png"]
    for p in paths:
        assert_png(p)
    assert _fig2_states(art.read_plan(plan)) == (0, 1)
    flight = write_flight(tmp_path / "flight.h5", plan)
    paths = plots.plot_flight(flight, tmp_path / "out", plan_path=plan)
    assert [p.name for p in paths] == ["flight_states.png", "flight_inputs.png", "flight_timing.png"]
    for p in paths:
        assert_png(p, min_px=300)
    other = write_plan(tmp_path / "fp.h5")  # the Flying Platform's plan is not this flight's
    with pytest.raises(ArtifactError, match=r"flight\.h5: 3 states and 2 inputs, but plan .*fp\.h5 has 12 and 9$"):
        plots.plot_flight(flight, tmp_path / "out", plan_path=other)


def test_missing_dataset_raises(tmp_path):
    plan = write_plan(tmp_path / "plan.h5", drop="desired/x")
    with pytest.raises(ArtifactError, match=r"plan\.h5.*missing dataset 'desired/x'"):
        plots.plot_plan(plan, tmp_path)


def test_wrong_schema_raises(tmp_path):
    plan = write_plan(tmp_path / "plan.h5", schema="lmpc.flight")
    with pytest.raises(ArtifactError, match=r"plan\.h5: is an lmpc\.flight file, expected lmpc\.plan$"):
        plots.plot_plan(plan, tmp_path)
    good = write_plan(tmp_path / "good.h5")
    with pytest.raises(ArtifactError, match=r"good\.h5: is an lmpc\.plan file, expected lmpc\.flight$"):
        plots.plot_flight(good, tmp_path)


def test_missing_flight_dataset_and_bad_shape(tmp_path):
    plan = write_plan(tmp_path / "plan.h5")
    flight = write_flight(tmp_path / "flight.h5", plan)
    with h5py.File(flight, "a") as f:
        del f["u"]
    with pytest.raises(ArtifactError, match=r"flight\.h5: missing dataset 'u'"):
        plots.plot_flight(flight, tmp_path, plan_path=plan)
    with h5py.File(flight, "a") as f:
        f["u"] = np.zeros((3, 9))
    with pytest.raises(ArtifactError, match=r"dataset 'u' has shape \(3, 9\), expected \(601, \*\)"):
        plots.plot_flight(flight, tmp_path)


def test_report_without_trials_raises(tmp_path):
    with pytest.raises(ArtifactError, match="no trial_<K> folders"):
        plots.plot_report(tmp_path)


def test_aborted_short_flight_still_plots(tmp_path):
    plan = write_plan(tmp_path / "plan.h5")
    full = write_flight(tmp_path / "full.h5", plan, offset=(0.002, 0.0))
    short = tmp_path / "flight.h5"
    with h5py.File(full, "r") as src, h5py.File(short, "w") as dst:
        dst.attrs.update(dict(src.attrs))
        dst.attrs["status"], dst.attrs["status_reason"] = "aborted", "position bound exceeded"
        for name in ("t", "x", "u", "x_ref", "u_ref", "x_true", "converged", "timing/solve_s", "timing/step_s",
                     "timing/iterations", "timing/deadline_miss"):
            dst[name] = src[name][:50]
    # the error of the task flown so far
    res = errors(short, plan)
    assert np.isfinite(res["rms_des_m"]) and res["max_des_m"] >= res["rms_des_m"] > 0
    with h5py.File(short, "a") as f:
        f["x_true"][40:] = np.nan  # the plant diverged: non-finite samples are not drawn
    paths = plots.plot_flight(short, tmp_path / "out", plan_path=plan)
    assert [p.name for p in paths] == ["flight_xy.png", "flight_states.png", "flight_inputs.png",
                                       "flight_timing.png"]
    for p in paths:
        assert_png(p, min_px=300)
    # in a trial loop: paths and errors of the other trials are drawn
    run = make_run(tmp_path / "run", 2)
    short.replace(run / "trial_2/flight.h5")
    paths = plots.plot_report(run)
    assert [p.name for p in paths] == ["fig4_paths.png", "fig4_states.png", "error_per_trial.png"]
    for p in paths:
        assert_png(p)
