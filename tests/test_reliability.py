"""Reliability, round two (issue 16, items 1, 3, 5, 8, 9, 10): each class of fault with more
than one instance.

1. an interrupted or aborted flight never stands as a finished trial (``--aborted-out``, the
   Makefile's trial rules, ``lmpc report`` on a half-finished loop);
3. run-time faults end with an aborted, readable log and exit 1; bad options and unusable
   outputs are exit 2 before anything flies;
5. implausible vehicle states abort, naming the state, in both flight loops;
8. bad config and model values are exit 2 naming the field (random values too);
9. inconsistent plans and learned files are refused before flying or generating;
10. trajectory files and sections: BOM, duplicate columns, booleans, sample caps, HDF5 refusals,
    the config named in errors; a failed write names its file.

``benchmarks/interrupt_trials.py`` interrupts ``make trials`` itself (about 5 min: script only).
"""

from __future__ import annotations

import dataclasses
import errno
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from lmpc_cli import artifacts as art
from lmpc_cli.cli import app
from lmpc_cli.config import load_config, load_config_text
from lmpc_cli.errors import ArtifactError, ConfigError, LmpcError
from lmpc_cli.flight import FlyOptions
from lmpc_cli.fly import fly
from lmpc_cli.generate import generate
from tests.helpers import CONFIGS, ROOT, write_config

runner = CliRunner()
LMPC = [sys.executable, "-c", "from lmpc_cli.cli import entry; entry()"]
TRAJ = {"kind": "circle", "diameter": 0.2, "period": 1.0, "direction": "ccw", "lead_in": 0.2, "lead_out": 0.2}


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def one_line_error(r, code=2):
    assert r.exit_code == code, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip() and not ln.startswith("wrote ")]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    assert "Traceback" not in r.output and "internal error" not in r.output, r.output
    return lines[0]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A 1.4 s circle: (folder, config path, config, plan path, plan)."""
    tmp = tmp_path_factory.mktemp("rel")
    path = write_config(tmp, CONFIGS / "circle.yaml", trajectory=TRAJ)
    cfg = load_config(path)
    plan = generate(cfg)
    plan_path = tmp / "plan.h5"
    art.write_plan(plan_path, plan)
    return tmp, path, cfg, plan_path, plan


# ============================================================================ 1. interrupted flights


def test_an_aborted_flight_goes_to_aborted_out_and_removes_the_target(small, tmp_path):
    """Two ways to abort (a safety limit, a solver that never converges): the log lands at
    --aborted-out, readable and aborted; -o (an earlier flight there) is gone; exit 1."""
    _, cfg_path, _, plan_path, _ = small
    for i, safety in enumerate(({"state_limits": {"vx": 0.05}}, {"max_nonconverged": 1})):
        cfg = write_config(tmp_path, cfg_path, safety=safety)
        plan = tmp_path / f"plan{i}.h5"
        r = run("generate", cfg, "-o", plan, "-q")
        assert r.exit_code == 0, r.output
        if i == 1:  # one iteration per solve: no solve converges
            cfg = write_config(tmp_path, cfg_path, safety=safety, controller={"max_iter": 1})
        out, ab = tmp_path / f"flight{i}.h5", tmp_path / f"flight{i}.aborted.h5"
        out.write_bytes(b"an earlier flight")
        r = run("fly", plan, "-o", out, "--aborted-out", ab, "--config", cfg, "-q")
        assert r.exit_code == 1, r.output
        assert "flight aborted" in r.output and str(ab) in r.output
        assert not out.exists()
        fl = art.read_flight(ab)
        assert fl.status == "aborted" and fl.t.size >= 1


def test_aborted_out_is_checked_before_flying(small, tmp_path, monkeypatch):
    _, _, _, plan_path, _ = small
    import lmpc_cli.fly as fly_mod

    monkeypatch.setattr(fly_mod, "fly", lambda *a, **k: pytest.fail("flew"))
    out = tmp_path / "f.h5"
    for bad in (out, tmp_path, plan_path):
        msg = one_line_error(run("fly", plan_path, "-o", out, "--aborted-out", bad, "-q"))
        assert str(bad) in msg or "--aborted-out" in msg


def test_sigterm_and_sigint_of_a_flight_with_aborted_out(small, tmp_path):
    """A flight stopped by SIGTERM or SIGINT (as make forwards them): the aborted log beside
    the target, the target absent, exit 1, no traceback."""
    tmp, cfg_path, _, _, _ = small
    cfg = write_config(tmp_path, cfg_path, trajectory={**TRAJ, "lead_out": 8.0})
    plan = tmp_path / "long.h5"
    assert run("generate", cfg, "-o", plan, "-q").exit_code == 0
    for sig in (signal.SIGTERM, signal.SIGINT):
        out, ab = tmp_path / f"f{sig}.h5", tmp_path / f"f{sig}.aborted.h5"
        p = subprocess.Popen([*LMPC, "fly", str(plan), "-o", str(out), "--aborted-out", str(ab)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT)
        seen = b""
        while b"fly" not in seen:  # the progress bar: the loop runs
            c = p.stderr.read(1)
            if not c:
                break
            seen += c
        p.send_signal(sig)
        _, err = p.communicate(timeout=60)
        assert p.returncode == 1, err
        assert b"Traceback" not in err and not out.exists()
        fl = art.read_flight(ab)
        assert fl.status == "aborted" and fl.t.size < art.read_plan(plan).t.size


def _make(out: Path, config: Path, trials: int = 1) -> subprocess.CompletedProcess:
    return subprocess.run(["make", "-s", "-C", str(ROOT), "trials", f"CONFIG={config}", f"TRIALS={trials}",
                           f"OUT={out}"], capture_output=True, text=True, timeout=600)


def test_make_trials_recovers_from_an_aborted_flight_log(small, tmp_path):
    """An aborted flight.h5 standing as the target (an older lmpc wrote it there): the rerun
    sets it aside as flight.aborted.h5, flies again and finishes the loop by itself; and an
    interrupted trial's flight.aborted.h5 beside a completed flight.h5 is harmless."""
    _, cfg_path, _, _, _ = small
    out = tmp_path / "run"
    r = _make(out, cfg_path)
    assert r.returncode == 0, r.stderr
    fpath = out / "trial_1" / "flight.h5"
    fl = art.read_flight(fpath)
    plan = art.read_plan(out / "trial_1" / "plan.h5")
    aborted = dataclasses.replace(fl, status="aborted", status_reason="interrupted by the user at t = 0.30 s")
    (out / "trial_1" / "learned.h5").unlink()
    art.write_flight(fpath, aborted, plan.model)
    r = _make(out, cfg_path)
    assert r.returncode == 0, r.stderr
    assert art.read_flight(fpath).status == "completed"
    assert art.read_flight(out / "trial_1" / "flight.aborted.h5").status == "aborted"
    lr = art.read_learned(out / "trial_1" / "learned.h5")
    assert lr.flight_sha256 == art.sha256(fpath)
    r = _make(out, cfg_path)  # and then nothing to do
    assert r.returncode == 0 and r.stdout.strip() == "", r.stdout


def test_report_on_a_half_finished_loop_lists_what_is_missing(small, tmp_path):
    """lmpc report after an interruption: a trial with only an aborted flight, a trial whose
    plan was regenerated after its flight (stale), a trial with a plan only; none is tabled."""
    _, cfg_path, cfg, plan_path, plan = small
    run_dir = tmp_path / "run"
    d1, d2, d3, d4 = (run_dir / f"trial_{k}" for k in (1, 2, 3, 4))
    for d in (d1, d2, d3, d4):
        d.mkdir(parents=True)
        shutil.copy(plan_path, d / "plan.h5")
    fl = fly(plan, art.sha256(plan_path), cfg, FlyOptions(seed=1))
    art.write_flight(d1 / "flight.h5", fl, plan.model)
    art.write_flight(d2 / "flight.aborted.h5", dataclasses.replace(fl, status="aborted"), plan.model)
    art.write_flight(d3 / "flight.h5", fl, plan.model)
    with h5py.File(d3 / "plan.h5", "r+") as f:  # regenerated: another file
        f.attrs["created"] = "2030-01-01T00:00:00+00:00"
    r = run("report", run_dir)
    assert r.exit_code == 0, r.output
    import json

    s = json.loads((run_dir / "summary.json").read_text())
    assert [row["trial"] for row in s["trials"]] == [1]
    why = {x["trial"]: x["reason"] for x in s["incomplete"]}
    assert "aborted" in why[2] and "another plan" in why[3] and "not flown" in why[4]
    assert "trial 2: not in the table" in (run_dir / "summary.md").read_text()
    shutil.rmtree(d1)
    msg = one_line_error(run("report", run_dir))
    assert "no completed trial" in msg


# ============================================================================ 3. run-time faults


class _FailingController:
    """The real controller until step ``at``, then ``exc`` from its solver."""

    def __init__(self, inner, at, exc):
        self.inner, self.at, self.exc = inner, at, exc
        self.x_ref, self.u_ref = inner.x_ref, inner.u_ref

    def step(self, k, x0):
        if k >= self.at:
            raise self.exc
        return self.inner.step(k, x0)


@pytest.mark.parametrize("exc", [FloatingPointError("overflow in the dual update"),
                                 np.linalg.LinAlgError("Singular matrix"), ZeroDivisionError("float division"),
                                 ValueError("array must not contain infs or NaNs")])
def test_a_solver_failure_mid_flight_is_an_aborted_log(small, tmp_path, exc):
    from lmpc_cli.fly import make_controller

    _, _, cfg, _, plan = small
    ctl = _FailingController(make_controller("pmpc", plan, cfg), 7, exc)
    fl = fly(plan, "0" * 64, cfg, FlyOptions(seed=1), controller=ctl)
    assert fl.status == "aborted" and "run-time fault" in fl.status_reason
    assert type(exc).__name__ in fl.status_reason and fl.t.size == 7
    p = tmp_path / "f.h5"
    art.write_flight(p, fl, plan.model)
    assert art.read_flight(p).status == "aborted"


def _scaled_plan(src: Path, dst: Path, factor: float) -> None:
    """A plan with every coefficient and sample scaled: still consistent with its dynamics."""
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        for k in ("eta_x", "eta_u", "eta_v", "x_b", "x", "u"):
            f["plan"][k][...] = f["plan"][k][()] * factor


@pytest.mark.parametrize("factor", [1e200, 1e12])
def test_a_plan_of_huge_coefficients_flies_to_an_aborted_log(small, tmp_path, factor):
    _, _, _, plan_path, _ = small
    plan, out = tmp_path / "huge.h5", tmp_path / "f.h5"
    _scaled_plan(plan_path, plan, factor)
    r = run("fly", plan, "-o", out, "-q")
    assert r.exit_code == 1, r.output
    assert "Traceback" not in r.output and "internal error" not in r.output
    fl = art.read_flight(out)
    assert fl.status == "aborted"


@pytest.mark.parametrize("args,field", [(["--seed", str(2**70)], "--seed"), (["--seed", str(2**63)], "--seed"),
                                        (["--trial", str(2**64)], "--trial")])
def test_oversized_seed_or_trial_is_bad_input_before_flying(small, tmp_path, monkeypatch, args, field):
    _, _, _, plan_path, _ = small
    import lmpc_cli.fly as fly_mod

    monkeypatch.setattr(fly_mod, "fly", lambda *a, **k: pytest.fail("flew"))
    out = tmp_path / "f.h5"
    r = subprocess.run([*LMPC, "fly", str(plan_path), "-o", str(out), *args], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert r.returncode == 2 and field in r.stderr and not out.exists(), r.stderr


@pytest.mark.parametrize("seed", [2**70, 2**53 + 1, -1])
def test_config_seed_out_of_range_is_bad_input(small, tmp_path, seed):
    _, cfg_path, _, _, _ = small
    text = yaml.safe_load(Path(cfg_path).read_text())
    text["seed"] = seed
    with pytest.raises(ConfigError, match="seed"):
        load_config_text(yaml.safe_dump(text), source="c.yaml")


def test_unusable_outputs_are_refused_before_arming(small, tmp_path, monkeypatch):
    """-o under a file, -o a directory, -o in a folder without write permission: exit 2 naming
    -o, nothing flown."""
    _, _, _, plan_path, _ = small
    import lmpc_cli.fly as fly_mod

    monkeypatch.setattr(fly_mod, "fly", lambda *a, **k: pytest.fail("flew"))
    (tmp_path / "afile").write_text("x")
    cases = [tmp_path / "afile" / "sub" / "f.h5", tmp_path]
    if os.geteuid() != 0:  # root may write anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        cases.append(ro / "f.h5")
    for out in cases:
        msg = one_line_error(run("fly", plan_path, "-o", out, "-q"))
        assert str(out) in msg


def test_a_missing_output_folder_is_created(small, tmp_path):
    _, _, _, plan_path, _ = small
    out = tmp_path / "new" / "deeper" / "f.h5"
    assert run("fly", plan_path, "-o", out, "-q").exit_code == 0
    assert art.read_flight(out).status == "completed"


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EDQUOT, errno.EIO])
def test_a_failed_write_names_the_file_and_keeps_the_old_one(small, tmp_path, monkeypatch, code):
    """Disk full (and kin) while writing: one line naming the output, exit 1, the old file kept."""
    _, _, _, plan_path, _ = small
    out = tmp_path / "f.h5"
    out.write_bytes(b"old")

    def full(fd):
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(art.os, "fsync", full)
    msg = one_line_error(run("fly", plan_path, "-o", out, "-q"), code=1)
    assert str(out) in msg and os.strerror(code) in msg
    assert out.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.h5"]


# ============================================================================ 5. implausible states


class _PoisonPlant:
    """The linear model flown exactly, but ``measure`` returns ``value`` in state ``i`` from step
    ``at`` on. Counts the inputs applied."""

    name = "linear"

    def __init__(self, plan, i, value, at):
        from lmpc_cli.vehicles.linear import LinearPlant

        self.inner = LinearPlant(plan.model, plan.Ts, seed=0)
        self.i, self.value, self.at, self.k, self.applied = i, value, at, 0, 0

    def reset(self, x0):
        self.inner.reset(x0)

    def step(self, u, Ts):
        self.applied += 1
        self.k += 1
        self.inner.step(u, Ts)

    def measure(self):
        x = self.inner.measure()
        if self.k >= self.at:
            x[self.i] = self.value
        return x

    @property
    def true_state(self):
        return self.inner.true_state


@pytest.mark.parametrize("name,value", [("vx", 1e10), ("yaw", 1e300), ("wz", 1.7e308), ("x", -50.0),
                                        ("vz", float("inf"))])
def test_an_implausible_state_aborts_the_in_process_flight(small, name, value):
    _, _, cfg, _, plan = small
    i = plan.model.state_names.index(name)
    plant = _PoisonPlant(plan, i, value, 5)
    fl = fly(plan, "0" * 64, cfg, FlyOptions(plant="linear"), plant=plant)
    assert fl.status == "aborted" and repr(name) in fl.status_reason, fl.status_reason
    assert fl.t.size == 5 and plant.applied == 5  # no command computed from the bad state


@pytest.mark.parametrize("name,value", [("vy", 1e10), ("yaw", 1e300), ("roll", 1.7e308)])
def test_an_implausible_state_aborts_the_udp_flight(small, name, value):
    from lmpc_cli import realtime
    from tests.test_link import _ScriptedVehicle, _fly_scripted

    _, _, cfg, _, plan = small
    i = plan.model.state_names.index(name)

    class Poisoned(_ScriptedVehicle):
        def _state(self, armed):
            msg = super()._state(armed)
            if self.polls >= 10:
                msg.values[i] = value
            return msg

    v = Poisoned(plan)  # on the controller's simulated clock: no host stall can skip a step
    fl = _fly_scripted(plan, cfg, v, FlyOptions(seed=1))
    assert fl.status == "aborted" and repr(name) in fl.status_reason, fl.status_reason
    # aborted at the first poisoned state (poll 10): no command computed from it
    assert fl.t.size == v.commands == v.polls and 9 <= fl.t.size <= 10 and v.disarms == realtime.DISARM_REPEAT


def test_state_limits_are_configurable_and_checked(small):
    from lmpc_cli.flight import state_fault

    _, cfg_path, _, _, _ = small
    base = yaml.safe_load(Path(cfg_path).read_text())
    cfg = load_config_text(yaml.safe_dump({**base, "safety": {"state_limits": {"vx": 0.5, "yaw": 3.0}}}))
    names = cfg.model.state_names
    lim = dict(zip(names, cfg.safety.state_limits))
    assert lim["vx"] == 0.5 and lim["yaw"] == 3.0 and lim["vy"] == 10.0 and lim["x"] == 2.0 and lim["z"] == 1.0
    assert cfg.resolved["safety"]["state_limits"]["vx"] == 0.5
    x = np.zeros(len(names))
    assert state_fault(x, cfg.safety.state_limits, names, "now") is None
    x[names.index("vx")] = 0.6
    assert "'vx' = 0.6" in state_fault(x, cfg.safety.state_limits, names, "now")
    for bad, match in (({"vq": 1.0}, "vq"), ({"vx": 0}, "state_limits.vx"), ({"vx": "1"}, "state_limits.vx"),
                       ([1, 2], "state_limits"), ({"vx": float("inf")}, "state_limits.vx")):
        with pytest.raises(ConfigError, match=match):
            load_config_text(yaml.safe_dump({**base, "safety": {"state_limits": bad}}), source="c.yaml")


# ============================================================================ 8. bad config and model values


def _quad() -> dict:
    cfg = yaml.safe_load((CONFIGS / "quadrotor.yaml").read_text())
    cfg["trajectory"]["path"] = str((ROOT / "data" / "quadrotor_path.csv").resolve())
    return cfg


def _with_A(A) -> dict:
    cfg = _quad()
    cfg["model"]["A"] = A
    return cfg


A0 = np.array(_quad()["model"]["A"], dtype=float)


@pytest.mark.parametrize("cfg,match", [
    (_with_A((A0 - 5.0 * np.eye(12)).tolist()), "model.A: has the eigenvalue -5"),
    ({**_with_A((A0 - 2.0 * np.eye(12)).tolist()), "basis": {"s": 8, "lambda": 2.0}}, "model.A: has the eigenvalue -2"),
    (_with_A((A0 * 1e300).tolist()), "model.A: entry"),
    (_with_A([["0"] * 12] * 12), "model.A: expected a numeric array"),
    (_with_A([[True] * 12] * 12), "model.A: expected a numeric array"),
    (_with_A([[0] * 12] * 11 + [[0] * 11]), "model.A: expected a numeric array"),
    (_with_A([[[[[[[[[[0]]]]]]]]]]), "model.A: expected a numeric array"),
    (_with_A([[2**2000] * 12] * 12), "model.A"),
    ({**_quad(), "generation": {"T": "0.05"}}, "generation.T"),
    ({**_quad(), "learning": {"r": 10**400}}, "learning.r"),
])
def test_bad_model_and_config_values_are_config_errors(cfg, match):
    with pytest.raises(ConfigError, match=match):
        load_config_text(yaml.safe_dump(cfg), source="q.yaml", base_dir=CONFIGS)


def test_bad_model_values_through_the_cli_are_exit_2(tmp_path):
    for i, A in enumerate(((A0 - 5.0 * np.eye(12)).tolist(), (A0 * 1e300).tolist())):
        p = tmp_path / f"q{i}.yaml"
        p.write_text(yaml.safe_dump(_with_A(A)))
        msg = one_line_error(run("generate", p, "-o", tmp_path / "p.h5", "-q"))
        assert str(p) in msg and "model.A" in msg


SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-3, 3), st.integers(2**60, 2**80),
                    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(["", "no", "1", "1e7", "x"]))
VALUES = st.recursive(SCALARS, lambda c: st.one_of(st.lists(c, max_size=4),
                                                   st.dictionaries(st.sampled_from(["x", "vx", "a", "v1"]), c,
                                                                   max_size=3)), max_leaves=8)
KEYS = {
    "model": ["vehicle", "G", "kind", "name", "overrides", "params"],
    "basis": ["s", "lambda", "t_constraints"],
    "controller": ["Ts", "Q", "R", "solver", "tol", "max_iter", "s", "t_constraints", "offset_free",
                   "offset_free_gain"],
    "generation": ["T", "N_pred", "Q_bar", "R_bar", "beta", "max_intervals"],
    "trajectory": ["kind", "diameter", "period", "revolutions", "direction", "lead_in", "lead_out", "specify_z",
                   "specify_yaw", "size", "amplitude", "duration", "axis", "dx", "hold", "path"],
    "learning": ["Q_KF", "R_KF", "P0", "T_v", "r"],
    "simulation": ["disturbance_scale", "ideal", "dt", "noise_std", "com_offset"],
    "safety": ["box_min", "box_max", "max_tilt", "state_timeout_periods", "max_nonconverged", "state_limits"],
    "": ["seed", "name"],
}
SECTION_KEY = st.sampled_from([(s, k) for s, ks in KEYS.items() for k in ks])


def _load_and_size(cfg: dict) -> None:
    """Load a config and build its desired trajectory (what generate does before any QP)."""
    from lmpc_cli.stages import _plan_length

    c = load_config_text(yaml.safe_dump(cfg), source="c.yaml", base_dir=CONFIGS)
    _plan_length(c)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(section_key=SECTION_KEY, value=st.one_of(SCALARS, VALUES))
@example(section_key=("controller", "Q"), value=2.0 ** 1023)  # found: 0.5 (Q + Q^T) overflowed
def test_random_values_at_every_config_key_are_config_errors_or_accepted(section_key, value):
    section, key = section_key
    cfg = yaml.safe_load((CONFIGS / "circle.yaml").read_text())
    cfg["model"]["vehicle"] = str((CONFIGS / "flying_platform.yaml").resolve())
    if section:
        cfg[section] = {**(cfg.get(section) or {}), key: value}
    else:
        cfg[key] = value
    try:
        _load_and_size(cfg)
    except LmpcError:
        pass


MATRIX_ENTRIES = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-2**70, 2**70),
                           st.sampled_from([-5.0, 5.0, 1e300, "1", None, True]))


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(which=st.sampled_from(["A", "A", "B", "G", "u_min", "u_max", "u_hover"]),
       shape=st.one_of(st.just("model"), st.tuples(st.integers(0, 13), st.integers(0, 13))), fill=MATRIX_ENTRIES,
       shift=st.one_of(st.none(), st.sampled_from([-5.0, -2.0, 0.0, 3.0]), st.floats(-10, 10)),
       ragged=st.booleans())
def test_random_model_matrices_are_config_errors_or_usable(which, shape, fill, shift, ragged):
    """A model of random matrices (random shapes and entries, or the quadrotor's with one entry
    set and its eigenvalues shifted) is a ConfigError, or usable: the Laguerre dynamics (10)
    solve and the discretization is finite."""
    from lmpc_cli.models import discretize
    from lmpc_cli.problem import dynamics_matrices

    cfg = _quad()
    base = np.array(cfg["model"][which], dtype=float) if which in cfg["model"] else None
    if shape == "model" and base is not None:
        M = base.copy() + (shift * np.eye(12) if which == "A" and shift is not None else 0.0)
        M = M.tolist()
        if M and isinstance(M[0], list):
            M[0][-1] = fill
        elif M:
            M[0] = fill
    else:
        rows, cols = (12, 12) if shape == "model" else shape
        M = [[fill] * cols for _ in range(rows)] if which in ("A", "B", "G") else [fill] * cols
        if ragged and which in ("A", "B", "G") and rows:
            M[-1] = M[-1][:-1] if cols else [fill]
    cfg["model"][which] = M
    try:
        c = load_config_text(yaml.safe_dump(cfg), source="q.yaml", base_dir=CONFIGS)
    except LmpcError:
        return
    A_x, B_u, _ = dynamics_matrices(c.model, c.basis.s, c.basis.lam)
    assert np.all(np.isfinite(np.linalg.solve(A_x, B_u)))
    # overflow and invalid operations are faults; underflow to a subnormal or zero (an entry
    # of 2.2e-309 times Ts, found by hypothesis) is not
    with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
        Ad, Bd, Gd = discretize(c.model.A, c.model.B, c.model.G, c.controller.Ts)
    assert np.all(np.isfinite(Ad)) and np.all(np.isfinite(Bd)) and np.all(np.isfinite(Gd))


# ============================================================================ 9. inconsistent plans


def _edit(src: Path, dst: Path, edit) -> Path:
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        edit(f)
    return dst


def _set(path: str, name: str, value):
    def edit(f):
        f[path].attrs[name] = value
    return edit


def _scale_ds(path: str, factor: float, rows=slice(None)):
    def edit(f):
        d = f[path]
        a = d[()]
        a[rows] = a[rows] * factor
        d[...] = a
    return edit


def _add(path: str, delta: float):
    def edit(f):
        f[path][...] = f[path][()] + delta
    return edit


def _resample(f):
    for k in ("plan/t", "plan/x", "plan/u", "desired/t", "desired/x"):
        a = f[k][()][:-1]
        del f[k]
        f[k.split("/")[0]].create_dataset(k.split("/")[1], data=a)


@pytest.mark.parametrize("edit,match", [
    (_set("plan", "T", 0.055), "whole multiple"),
    (_set("plan", "Ts", 0.02), "whole multiple|N T / Ts"),
    (_resample, "N T / Ts"),
    (_set("basis", "lambda", 6.0), "dynamics"),
    (_scale_ds("plan/eta_x", 1.01, rows=3), "dynamics"),
    (_scale_ds("plan/eta_u", 1.0001), "dynamics"),
    (_scale_ds("plan/x", 1.01, rows=slice(60, 61)), "plan/x"),
    (_scale_ds("plan/u", 1.5), "plan/u|dynamics"),
    (_add("plan/x_b", 0.1), "plan/x"),
])
def test_inconsistent_plans_are_refused_before_flying(small, tmp_path, monkeypatch, edit, match):
    import re

    _, _, _, plan_path, _ = small
    import lmpc_cli.fly as fly_mod

    monkeypatch.setattr(fly_mod, "fly", lambda *a, **k: pytest.fail("flew"))
    bad = _edit(plan_path, tmp_path / "bad.h5", edit)
    msg = one_line_error(run("fly", bad, "-o", tmp_path / "f.h5", "-q"))
    assert str(bad) in msg and re.search(match, msg), msg


def test_an_edited_basis_size_is_refused(small, tmp_path):
    """s edited together with reshaped coefficients (zeros appended): the shapes agree, the
    dynamics of the larger basis do not."""
    _, _, _, plan_path, plan = small
    n, m, nv, s = plan.model.n, plan.model.m, plan.model.nv, plan.s

    def grow(f):
        f["basis"].attrs["s"] = s + 1
        for k, d in (("eta_x", n), ("eta_u", m), ("eta_v", nv)):
            a = f["plan"][k][()].reshape(plan.N, d, s)
            a = np.concatenate([a, np.full((plan.N, d, 1), 1e-3)], axis=2).reshape(plan.N, d * (s + 1))
            del f["plan"][k]
            f["plan"].create_dataset(k, data=a)

    bad = _edit(plan_path, tmp_path / "s.h5", grow)
    from lmpc_cli.stages import check_plan

    with pytest.raises(ArtifactError, match="dynamics|plan/x"):
        check_plan(art.read_plan(bad), bad)
    check_plan(art.read_plan(plan_path), plan_path)  # the plan itself is fine


def test_a_learned_file_without_its_trajectory_key_is_refused(small, tmp_path):
    """Generating with, or learning on top of, a learned file that has no trajectory_key (or
    another trajectory's) is refused naming the file."""
    _, cfg_path, cfg, plan_path, plan = small
    fl = tmp_path / "f.h5"
    lr = tmp_path / "l.h5"
    assert run("fly", plan_path, "-o", fl, "-q").exit_code == 0
    assert run("learn", fl, "-o", lr).exit_code == 0
    nokey = _edit(lr, tmp_path / "nokey.h5", lambda f: f.attrs.__delitem__("trajectory_key"))
    msg = one_line_error(run("generate", cfg_path, "--disturbance", nokey, "-o", tmp_path / "p.h5", "-q"))
    assert str(nokey) in msg and "trajectory_key" in msg
    fl2 = tmp_path / "f2.h5"
    assert run("fly", plan_path, "-o", fl2, "--seed", "5", "-q").exit_code == 0
    msg = one_line_error(run("learn", fl2, "--prior", nokey, "-o", tmp_path / "l2.h5"))
    assert str(nokey) in msg and "trajectory_key" in msg
    other = _edit(lr, tmp_path / "other.h5", _set("/", "trajectory_key", "f" * 16))
    msg = one_line_error(run("generate", cfg_path, "--disturbance", other, "-o", tmp_path / "p.h5", "-q"))
    assert "another trajectory" in msg


# ============================================================================ 10. trajectory inputs


def _file_cfg(tmp_path: Path, traj_path: Path, **extra) -> Path:
    cfg = _quad()
    cfg["trajectory"] = {"kind": "file", "path": str(traj_path), **extra}
    p = tmp_path / "q.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


def _desired_of(cfg_path: Path):
    cfg = load_config(cfg_path)
    return cfg.trajectory.desired(cfg.model.state_names, source=cfg.source)


@pytest.mark.parametrize("bom", ["\ufeff", ""])
def test_a_csv_with_or_without_a_bom_reads_the_same(tmp_path, bom):
    p = tmp_path / "path.csv"
    p.write_text(bom + "t,x,y\n0,0,0\n1,0.1,0.2\n2,0.2,0.1\n", encoding="utf-8")
    d = _desired_of(_file_cfg(tmp_path, p))
    assert d.t.size == 3 and d.x[2, 0] == 0.2


@pytest.mark.parametrize("header", ["t,x,x", "t,t,x", "t, y ,y"])
def test_duplicate_csv_columns_are_refused(tmp_path, header):
    p = tmp_path / "path.csv"
    p.write_text(header + "\n0,0,0\n1,0.1,0.2\n")
    with pytest.raises(ConfigError, match="more than once"):
        _desired_of(_file_cfg(tmp_path, p))


@pytest.mark.parametrize("key,value", [("specify_z", "no"), ("specify_z", 0), ("specify_yaw", "false"),
                                       ("specify_yaw", 1)])
def test_trajectory_flags_must_be_yaml_booleans(short_circle, key, value):
    from lmpc_cli.trajectories import desired_from_mapping

    cfg = load_config(short_circle)
    with pytest.raises(ConfigError, match=f"trajectory.{key}: expected true or false"):
        desired_from_mapping({**cfg.trajectory.resolved(), key: value}, cfg.model.state_names)


@pytest.mark.parametrize("traj", [{"kind": "circle", "revolutions": 1e7}, {"kind": "circle", "lead_in": 1e9},
                                  {"kind": "figure8", "period": 1e300}, {"kind": "step", "hold": 2**80},
                                  {"kind": "pulse", "duration": "1e7"}])
def test_huge_built_in_trajectories_are_clean_errors_naming_the_config(tmp_path, traj):
    p = write_config(tmp_path, CONFIGS / "circle.yaml", trajectory=traj)
    msg = one_line_error(run("generate", p, "-o", tmp_path / "p.h5", "-q"))
    assert msg.startswith(f"error: {p}: trajectory"), msg


def test_trajectory_errors_name_the_config_file(tmp_path):
    for traj in ({"kind": "circle", "period": -1}, {"kind": "file", "path": str(tmp_path / "none.csv")}):
        p = write_config(tmp_path, CONFIGS / "quadrotor.yaml", trajectory=traj)
        msg = one_line_error(run("generate", p, "-o", tmp_path / "p.h5", "-q"))
        assert msg.startswith(f"error: {p}: "), msg


def _h5_traj(path: Path, how: str) -> Path:
    with h5py.File(path, "w") as f:
        t = np.linspace(0, 2, 21)
        f["t"] = t
        if how == "soft":  # one (K,) dataset per state: here y
            f["data"] = 0.1 * t
            f["y"] = h5py.SoftLink("/data")
        elif how == "external":
            (path.parent / "raw.bin").write_bytes(np.zeros(21).tobytes())
            f.create_dataset("y", shape=(21,), dtype="<f8", external=[(str(path.parent / "raw.bin"), 0, 168)])
        elif how == "strings":
            f["y"] = np.array([b"1"] * 21)
        elif how == "compound":
            f["y"] = np.zeros(21, dtype=[("a", "<f8"), ("b", "<f8")])
        else:
            f["y"] = 0.1 * t
    return path


@pytest.mark.parametrize("how,match", [("soft", "soft link"), ("external", "external"), ("strings", "strings"),
                                       ("compound", "compound")])
def test_hdf5_trajectory_files_get_the_readers_refusals(tmp_path, how, match):
    p = _h5_traj(tmp_path / "traj.h5", how)
    with pytest.raises(LmpcError, match=match):
        _desired_of(_file_cfg(tmp_path, p))


def test_a_plain_hdf5_trajectory_file_reads(tmp_path):
    p = _h5_traj(tmp_path / "traj.h5", "plain")
    d = _desired_of(_file_cfg(tmp_path, p))
    assert d.t.size == 21 and np.isclose(d.x[-1, 1], 0.2) and np.all(np.isnan(d.x[:, 0]))


@pytest.mark.parametrize("where", ["controller", "plant"])
@pytest.mark.parametrize("exc", [np.linalg.LinAlgError("Schur decomposition failed"), FloatingPointError("overflow")])
def test_a_fault_while_the_flight_is_set_up_is_an_aborted_log_and_exit_1(small, tmp_path, monkeypatch, where, exc):
    """A run-time fault building the controller or the plant (before the first step): an
    aborted, readable, empty log and exit 1, never an internal error; bad input stays exit 2."""
    from lmpc_cli import fly as fly_mod

    _, _, cfg, plan_path, _ = small

    def boom(*a, **k):
        raise exc

    monkeypatch.setattr(fly_mod, "make_controller" if where == "controller" else "make_plant", boom)
    out = tmp_path / "f.h5"
    r = run("fly", plan_path, "-o", out, "-q")
    assert r.exit_code == 1 and "internal error" not in r.output, r.output
    fl = art.read_flight(out)
    assert fl.status == "aborted" and fl.t.size == 0
    assert "while setting up the flight" in fl.status_reason and type(exc).__name__ in fl.status_reason
    monkeypatch.undo()
    monkeypatch.setattr(fly_mod, "make_plant", lambda *a, **k: (_ for _ in ()).throw(ConfigError("simulation.x: bad")))
    one_line_error(run("fly", plan_path, "-o", tmp_path / "g.h5", "-q"))


def test_a_fault_while_the_udp_flight_is_set_up_is_an_aborted_log(small, monkeypatch):
    """The same over udp://: the controller fails to build before the vehicle is contacted."""
    from lmpc_cli import realtime

    _, _, cfg, _, plan = small
    monkeypatch.setattr(realtime, "make_controller",
                        lambda *a, **k: (_ for _ in ()).throw(np.linalg.LinAlgError("no Riccati solution")))
    fl = realtime.fly_udp(plan, "0" * 64, cfg, FlyOptions(), "udp://127.0.0.1:9")
    assert fl.status == "aborted" and fl.t.size == 0
    assert "while setting up the flight" in fl.status_reason and "LinAlgError" in fl.status_reason
