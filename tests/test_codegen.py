"""lmpc codegen (issue 19): the tracking controller as C99, against the Python controller.

Short plans only: a Flying Platform circle of 1 s (the paper's tuning, configs/circle.yaml,
with a disturbance that saturates the flaps), the same circle with configs/circle_wind.yaml (the
offset-free estimate) and a user's linear model written here. The
C compiler is needed (skipped without one); the Cortex-M4 build only when
arm-none-eabi-gcc is installed.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from lmpc_cli import artifacts as art
from typer.testing import CliRunner

from lmpc_cli import codegen
from lmpc_cli.cli import app
from lmpc_cli.config import load_config, write_config_variant
from lmpc_cli.errors import ArtifactError, ConfigError, RunTimeFailure
from lmpc_cli.flight import FlyOptions
from lmpc_cli.fly import fly
from lmpc_cli.generate import generate
from lmpc_cli.metrics import tracking_errors
from lmpc_cli.solvers.gfdg import GFDGSolver
from tests.helpers import USER_YAML

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(codegen.compiler() is None, reason="no C compiler")

SHORT = {"kind": "circle", "diameter": 0.2, "period": 1.0, "direction": "ccw", "lead_in": 0.3, "lead_out": 0.3}



class Case:
    def __init__(self, cfg_path: Path, out: Path, **gen):
        self.cfg_path = cfg_path
        self.cfg = load_config(cfg_path)
        self.plan = generate(self.cfg)
        self.plan_path = out / "plan.h5"
        art.write_plan(self.plan_path, self.plan)
        self.tracker = codegen.make_tracker(self.plan, self.cfg)
        self.dir = out / "c"
        self.report = codegen.generate(self.plan, self.cfg, self.dir, tracker=self.tracker, **gen)
        opts = FlyOptions(plant="sim", controller="pmpc", seed=1, trial=1)
        self.opts = opts
        self.flight = fly(self.plan, "py", self.cfg, opts, controller=self.tracker)
        m = self.plan.model
        self.range = m.u_max - m.u_min

    def states_text(self, extra: str = "") -> str:
        return "".join(f"{k} " + " ".join(repr(float(v)) for v in x) + "\n"
                       for k, x in enumerate(self.flight.x)) + extra


@pytest.fixture(scope="module")
def fp(tmp_path_factory) -> Case:
    """The Flying Platform with the paper's tuning on a 1 s circle, disturbance scale 2.5."""
    tmp = tmp_path_factory.mktemp("fp")
    cfg = write_config_variant(ROOT / "configs" / "circle.yaml", tmp / "circle.yaml", trajectory=SHORT,
                               simulation={"disturbance_scale": 2.5})
    return Case(cfg, tmp, tables="compact")


@pytest.fixture(scope="module")
def user(tmp_path_factory) -> Case:
    """A user's linear model from YAML, full tables (every step's stage data)."""
    tmp = tmp_path_factory.mktemp("user")
    p = tmp / "di.yaml"
    p.write_text(USER_YAML.replace("MAXIT", "2000"))
    return Case(p, tmp, tables="full")


@pytest.fixture(scope="module")
def wind(tmp_path_factory) -> Case:
    """configs/circle_wind.yaml (the offset-free estimate, the jet, drag) on a 1 s circle, compact tables."""
    tmp = tmp_path_factory.mktemp("wind")
    cfg = write_config_variant(ROOT / "configs" / "circle_wind.yaml", tmp / "wind.yaml", trajectory=SHORT)
    return Case(cfg, tmp, tables="compact")


def saturated(case: Case) -> int:
    m = case.plan.model
    u = case.flight.u
    return int(np.sum(np.any((u >= m.u_max - 1e-12) | (u <= m.u_min + 1e-12), axis=1)))


def agree_on_states(case: Case, ctl) -> np.ndarray:
    """max over inputs of |u_C - u_py| / range at each step, on the Python flight's states."""
    ctl.reset()
    du = np.empty(case.flight.t.size)
    for k, x in enumerate(case.flight.x):
        r = ctl.step(k, x)
        du[k] = np.max(np.abs(r.u0 - case.flight.u[k]) / case.range)
        assert r.converged == bool(case.flight.converged[k])
        assert r.iterations == case.flight.iterations[k]
    return du


# ----------------------------------------------------------------------------- generation


@pytest.mark.parametrize("name", ["fp", "user"])
def test_generation_writes_the_library(name, request):
    case = request.getfixturevalue(name)
    for f in codegen.FILES:
        assert (case.dir / f).is_file()
    meta = json.loads((case.dir / "lmpc_codegen.json").read_text())
    assert meta["fingerprint"] == codegen.fingerprint(case.plan, case.cfg)
    assert meta["sizes"]["n"] == case.plan.model.n and meta["sizes"]["K"] == case.plan.t.size
    assert meta["const_bytes_total"] == sum(meta["const_bytes"].values()) > 0
    c_src = (case.dir / "lmpc.c").read_text() + (case.dir / "lmpc_data.c").read_text()
    assert "malloc" not in c_src and "#include <stdlib.h>" not in c_src  # no dynamic allocation
    includes = {ln.split()[1] for ln in c_src.splitlines() if ln.startswith("#include")}
    assert includes <= {"<math.h>", '"lmpc.h"'}
    assert meta["tables"] == ("compact" if name == "fp" else "full")


def test_auto_tables_take_the_smaller(fp, tmp_path):
    rep = codegen.generate(fp.plan, fp.cfg, tmp_path, tracker=fp.tracker)
    pb = rep["plan_bytes"]
    assert rep["tables"] == ("compact" if pb["compact"] <= pb["full"] else "full")


@pytest.mark.parametrize("name,expected", [("fp", 4), ("user", 3)])
def test_linv_components_drop_only_zero_blocks(name, expected, request):
    """The products with L^{-1} skip the blocks between components: those are zero up to rounding,
    and the components partition the states (the Flying Platform's four decoupled axes, the user
    model's three double integrators)."""
    from lmpc_cli.codegen.generator import BLOCK_TINY, linv_components
    case = request.getfixturevalue(name)
    sv, qp = case.tracker.solver, case.tracker.qp
    n, s = qp.n, qp.s
    comps = linv_components(sv.Linv, n, s)
    assert sorted(np.concatenate(comps).tolist()) == list(range(n))
    assert len(comps) == expected
    own = np.r_[np.repeat(np.arange(n), s), np.arange(n)]
    label = np.empty(n, dtype=int)
    for g, st in enumerate(comps):
        label[st] = g
    across = label[own][:, None] != label[own][None, :]
    assert np.abs(sv.Linv[across]).max(initial=0.0) <= BLOCK_TINY * np.abs(sv.Linv).max()
    meta = json.loads((case.dir / "lmpc_codegen.json").read_text())
    assert meta["const_bytes"]["lmpc_linvx"] == 8 * sum(len(c) ** 2 for c in comps) * s * (s + 1)


# ----------------------------------------------------------------------------- agreement


def test_flying_platform_agrees_on_a_saturating_flight(fp):
    assert saturated(fp) > 0, "the case must saturate the box"
    du = agree_on_states(fp, codegen.CController(fp.dir, fp.plan, fp.cfg))
    assert du.max() <= 1e-9


def test_closed_loop_flight_with_the_c_controller(fp):
    ctl = codegen.CController(fp.dir, fp.plan, fp.cfg)
    fc = fly(fp.plan, "c", fp.cfg, fp.opts, controller=ctl)
    assert fc.status == "completed"
    assert np.max(np.abs(fc.u - fp.flight.u) / fp.range) <= 1e-9
    np.testing.assert_allclose(ctl.x_ref, fp.tracker.x_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ctl.u_ref, fp.tracker.u_ref, rtol=0, atol=1e-12)
    a, b = tracking_errors(fp.flight, fp.plan), tracking_errors(fc, fp.plan)
    for key in a:
        assert b[key] == pytest.approx(a[key], rel=1e-9)


def test_prepare_then_step_is_the_same_step(fp):
    ctl = codegen.CController(fp.dir, fp.plan, fp.cfg)
    ctl.reset()
    plain = [ctl.step(k, x).u0 for k, x in enumerate(fp.flight.x)]
    ctl.reset()
    for k, x in enumerate(fp.flight.x):
        ctl.prepare(k)
        if k == 3:
            ctl.prepare(k + 1)  # a stale preparation is redone by lmpc_step
        np.testing.assert_array_equal(ctl.step(k, x).u0, plain[k])
    with pytest.raises(ConfigError):
        ctl.prepare(fp.plan.t.size)


def test_user_model_agrees(user):
    assert saturated(user) > 0
    du = agree_on_states(user, codegen.CController(user.dir, user.plan, user.cfg))
    assert du.max() <= 1e-9


def test_gfdg_phase_agrees(user, tmp_path):
    """With an active-set budget of one bound the GFDG phase (momentum, restart) does the rest."""
    tr = codegen.make_tracker(user.plan, user.cfg)
    tr.solver = GFDGSolver(tr.qp, tol=user.cfg.controller.tol, max_iter=user.cfg.controller.max_iter,
                           max_active_set=1)
    codegen.generate(user.plan, user.cfg, tmp_path, tracker=tr)
    fl = fly(user.plan, "py", user.cfg, user.opts, controller=tr)
    assert fl.iterations.max() > 20  # the GFDG phase ran
    ctl = codegen.CController(tmp_path)
    for k, x in enumerate(fl.x):
        r = ctl.step(k, x)
        assert np.max(np.abs(r.u0 - fl.u[k]) / user.range) <= 1e-9
        assert r.iterations == fl.iterations[k]


def test_float_precision(fp, tmp_path):
    codegen.generate(fp.plan, fp.cfg, tmp_path, precision="float", tracker=fp.tracker)
    ctl = codegen.CController(tmp_path, fp.plan, fp.cfg)
    ctl.reset()
    worst = max(np.max(np.abs(ctl.step(k, x).u0 - fp.flight.u[k]) / fp.range)
                for k, x in enumerate(fp.flight.x))
    assert worst <= 1e-4  # single precision: the inputs, not the status, are what is checked


def test_offset_free_float_precision(wind, tmp_path):
    codegen.generate(wind.plan, wind.cfg, tmp_path, precision="float", tracker=wind.tracker)
    ctl = codegen.CController(tmp_path, wind.plan, wind.cfg)
    worst = max(np.max(np.abs(ctl.step(k, x).u0 - wind.flight.u[k]) / wind.range)
                for k, x in enumerate(wind.flight.x))
    assert worst <= 1e-4


def test_forced_non_convergence_status_codes(tmp_path):
    p = tmp_path / "di.yaml"
    p.write_text(USER_YAML.replace("MAXIT", "1"))
    case = Case(p, tmp_path)
    assert not case.flight.converged.all()
    ctl = codegen.CController(case.dir, case.plan, case.cfg)
    du = agree_on_states(case, ctl)  # the same status at every step
    assert du.max() <= 1e-9
    out = run_example(build_example(case.dir), case.states_text())
    assert {int(r[0]) for r in out} >= {1}
    assert [int(r[0]) == 0 for r in out] == list(case.flight.converged)


def test_infeasible_status(user):
    """10 m off the reference the box cannot bring the state back within the basis' decay:
    the active-set phase certifies that (28) has no solution, in C as in Python."""
    ctl = codegen.CController(user.dir, user.plan, user.cfg)
    tr = codegen.make_tracker(user.plan, user.cfg)
    x = tr.x_ref[0].copy()
    x[0] += 10.0
    x[4] -= 10.0
    for k in range(3):
        r, rc = tr.step(k, x), ctl.step(k, x)
        assert r.status == rc.status == "infeasible"
        assert rc.iterations == r.iterations
        assert np.max(np.abs(rc.u0 - r.u0) / user.range) <= 1e-9
    out = run_example(build_example(user.dir), "0 " + " ".join(repr(float(v)) for v in x) + "\n")
    assert int(out[0][0]) == 2


@pytest.mark.parametrize("scale", [1e300, 1e306, 1e307, 1e308])
def test_overflowing_state_agrees(user, scale):
    """A state off the reference by 1e300-1e308 (finite): the stage data's products overflow
    (inf - inf gives NaN in the solver's iterates). C and Python (the loop kernel C translates)
    take the same path: the same status and iteration count, and u0 in the box and equal. (The
    residuals are not compared: the two sum A_eq z - b in different orders, and near the largest
    double one order overflows to NaN where the other does not.)"""
    ctl = codegen.CController(user.dir, user.plan, user.cfg)
    tr = codegen.make_tracker(user.plan, user.cfg)
    m = user.plan.model
    for d in ([1, 0, 0, 0, 0, 0], [1, -1, 0.5, 0, 0, 0], [0, 0, 0, 1, -1, 0]):
        x = tr.x_ref[0] + scale * np.array(d, float)
        with np.errstate(all="ignore"):
            r = tr.step(0, x)
        rc = ctl.step(0, x)
        assert rc.status == r.status != "optimal"
        assert rc.iterations == r.iterations
        assert np.all(rc.u0 >= m.u_min) and np.all(rc.u0 <= m.u_max)
        assert np.max(np.abs(rc.u0 - r.u0) / user.range) <= 1e-9


# ----------------------------------------------------------------------------- the offset-free estimate


def agree_with_the_estimate(plan, cfg, tracker, lib_dir, states, ks=None) -> float:
    """Python's Tracker and the C library stepped side by side on ``states`` (steps ``ks``, default
    0, 1, ...): the inputs, the commanded inputs, the iterations and the estimate (x_s, u_s, w) at
    every step; returns the largest input difference in units of each input's range."""
    ctl = codegen.CController(lib_dir, plan, cfg)
    rng = plan.model.u_max - plan.model.u_min
    tracker.reset()
    ctl.reset()
    worst = 0.0
    for k, x in zip(range(len(states)) if ks is None else ks, states):
        r, rc = tracker.step(int(k), x), ctl.step(int(k), x)
        worst = max(worst, np.max(np.abs(rc.u0 - r.u0) / rng), np.max(np.abs(rc.u0_raw - tracker.commanded(r)) / rng))
        assert rc.iterations == r.iterations and rc.converged == r.converged
        xs, us, w = ctl.estimate()
        est = tracker.estimator
        np.testing.assert_allclose(xs, est.target[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(us, est.target[1], rtol=0, atol=1e-12)
        np.testing.assert_allclose(w, est.w, rtol=0, atol=1e-12)
    return worst


def test_offset_free_generation(wind, fp):
    meta = json.loads((wind.dir / "lmpc_codegen.json").read_text())
    assert meta["offset_free"]["gain"] == wind.cfg.controller.offset_free_gain
    assert meta["offset_free"]["plan_v"] is False  # a first trial: the plan has no learned v
    of = {k: v for k, v in meta["const_bytes"].items() if k.startswith("lmpc_of_")}
    assert set(of) == {"lmpc_of_AdT", "lmpc_of_BdT", "lmpc_of_GdpT", "lmpc_of_mapT"}
    assert sum(of.values()) == meta["offset_free"]["const_bytes"]
    assert "#define LMPC_OFFSET_FREE 1" in (wind.dir / "lmpc.h").read_text()
    assert "#define LMPC_OFFSET_FREE 0" in (fp.dir / "lmpc.h").read_text()
    assert json.loads((fp.dir / "lmpc_codegen.json").read_text())["offset_free"] is False
    with pytest.raises(ConfigError, match="offset-free"):
        codegen.CController(fp.dir).estimate()


def test_offset_free_agrees(wind):
    """The wind flight's states: the inputs, iterations and the estimate of C and Python at every step."""
    assert wind.tracker.estimator is not None
    du = agree_on_states(wind, codegen.CController(wind.dir, wind.plan, wind.cfg))
    assert du.max() <= 1e-9
    assert agree_with_the_estimate(wind.plan, wind.cfg, wind.tracker, wind.dir, wind.flight.x) <= 1e-9
    assert np.abs(wind.tracker.estimator.target[1]).max() > 0.1  # the estimate is at work


def test_offset_free_with_the_plans_v(wind, tmp_path):
    """A plan with a learned disturbance v (here made up, large enough to saturate): the
    prediction of the estimate has G_d v in it (the table lmpc_of_v), full tables."""
    rng = np.random.default_rng(0)
    plan = dataclasses.replace(wind.plan, eta_v=0.3 * rng.standard_normal(wind.plan.eta_v.shape))
    tr = codegen.make_tracker(plan, wind.cfg)
    rep = codegen.generate(plan, wind.cfg, tmp_path, tracker=tr, tables="full")
    assert rep["offset_free"]["plan_v"] is True and "lmpc_of_v" in rep["const_bytes"]
    fl = fly(plan, "py", wind.cfg, wind.opts, controller=tr)
    m = plan.model
    assert np.any((fl.u >= m.u_max - 1e-12) | (fl.u <= m.u_min + 1e-12))
    assert agree_with_the_estimate(plan, wind.cfg, tr, tmp_path, fl.x) <= 1e-9


def test_offset_free_skipped_steps_keep_the_estimate(wind):
    """Steps that do not follow each other (a held command) leave the estimate as it is, in C as in Python."""
    ks = [k for k in range(wind.flight.t.size) if k % 7 not in (3, 4)]
    assert agree_with_the_estimate(wind.plan, wind.cfg, wind.tracker, wind.dir, wind.flight.x[ks], ks) <= 1e-9


def test_lmpc_reset_forgets_the_estimate(wind):
    ctl = codegen.CController(wind.dir, wind.plan, wind.cfg)
    first = [ctl.step(k, x).u0 for k, x in enumerate(wind.flight.x)]
    assert np.abs(ctl.estimate()[1]).max() > 0.1
    ctl.reset()
    for a in ctl.estimate():
        assert np.all(a == 0.0)
    again = [ctl.step(k, x).u0 for k, x in enumerate(wind.flight.x)]
    np.testing.assert_array_equal(np.array(again), np.array(first))  # a new flight, bit for bit the first


def test_offset_free_prepare_then_step_is_the_same_step(wind):
    ctl = codegen.CController(wind.dir, wind.plan, wind.cfg)
    plain = [ctl.step(k, x).u0 for k, x in enumerate(wind.flight.x)]
    ctl.reset()
    for k, x in enumerate(wind.flight.x):
        ctl.prepare(k)
        np.testing.assert_array_equal(ctl.step(k, x).u0, plain[k])


def test_offset_free_cli_codegen_and_closed_loop_flight(wind, tmp_path):
    """lmpc codegen accepts the offset-free config; lmpc fly --controller c:DIR flies it: the inputs,
    the commanded inputs (u_s + u(0) before clipping) and the tracking figures of the Python flight."""
    out = tmp_path / "c"
    res = cli("codegen", wind.plan_path, "-o", out)
    assert res.exit_code == 0, res.output
    flight = tmp_path / "flight.h5"
    res = cli("fly", wind.plan_path, "-o", flight, "--controller", f"c:{out}", "-q")
    assert res.exit_code == 0, res.output
    fl = art.read_flight(flight)
    assert fl.status == "completed" and fl.solver == "gfdg-c"
    assert np.max(np.abs(fl.u - wind.flight.u) / wind.range) <= 1e-9
    assert np.max(np.abs(fl.u_cmd - wind.flight.u_cmd) / wind.range) <= 1e-9
    a, b = tracking_errors(wind.flight, wind.plan), tracking_errors(fl, wind.plan)
    for key in a:
        assert b[key] == pytest.approx(a[key], rel=1e-9)


def test_offset_free_sanitizers(wind):
    exe = build_example(wind.dir, ["-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all"])
    nan_line = f"{wind.plan.t.size // 2} " + " ".join(["nan"] * wind.plan.model.n) + "\n"
    out = run_example(exe, wind.states_text(nan_line))
    K = wind.flight.t.size
    u = np.array([r[2:] for r in out[:K]])
    assert np.max(np.abs(u - wind.flight.u) / wind.range) <= 1e-9
    assert int(out[K][0]) == 3


# ----------------------------------------------------------------------------- compilation


def build_example(d: Path, extra: list[str] = ()) -> Path:
    return codegen.build(d, "example", list(extra))


def run_example(exe: Path, text: str) -> list[list[float]]:
    p = subprocess.run([str(exe)], input=text, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stderr == "", p.stderr
    return [[float(v) for v in ln.split()] for ln in p.stdout.splitlines()]


def test_strict_flags_and_sanitizers(fp):
    exe = build_example(fp.dir, ["-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all"])
    nan_line = f"{fp.plan.t.size // 2} " + " ".join(["nan"] * fp.plan.model.n) + "\n"
    late_line = f"{fp.plan.t.size} " + " ".join(["0"] * fp.plan.model.n) + "\n"
    out = run_example(exe, fp.states_text(nan_line + late_line))
    K = fp.flight.t.size
    u = np.array([r[2:] for r in out[:K]])
    assert np.max(np.abs(u - fp.flight.u) / fp.range) <= 1e-9
    assert [int(r[0]) for r in out[K:]] == [3, 3]  # a NaN state, a step past the plan: bad input


def test_warm_start_reuse_is_the_same_step(fp, tmp_path):
    """After a solve that returned y = -c (no multiplier, no refinement) the next warm start
    A_w^T y is -e, kept instead of recomputed: the steps are those of the library that recomputes
    it (-DLMPC_REUSE_WARM=0), bit for bit, on a flight with and without active bounds."""
    d = tmp_path / "lib"
    shutil.copytree(fp.dir, d)
    text = fp.states_text()
    assert run_example(build_example(fp.dir), text) == run_example(build_example(d, ["-DLMPC_REUSE_WARM=0"]), text)


def test_makefile_builds(fp, tmp_path):
    if shutil.which("make") is None:
        pytest.skip("no make")
    d = tmp_path / "lib"
    shutil.copytree(fp.dir, d)
    p = subprocess.run(["make", "-s", "example", "stack"], cwd=d, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert (d / "example").exists() and "lmpc_step" in p.stdout


def test_footprint(fp):
    su = codegen.stack_usage(fp.dir)
    assert "lmpc_step" in su["functions"] and 0 < su["deepest_chain_bytes"] < 4096
    sizes = codegen.object_sizes(fp.dir)
    assert sizes["lmpc_data.o"]["text"] + sizes["lmpc_data.o"]["data"] >= fp.report["const_bytes_total"]
    assert sizes["lmpc.o"]["bss"] >= fp.report["ram_bytes_static"] * 0.9


CROSS = [("arm-none-eabi-gcc", ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"], "float"),
         ("aarch64-linux-gnu-gcc", ["-mcpu=cortex-a53"], "double")]


@pytest.mark.parametrize("name", ["fp", "wind"])
@pytest.mark.parametrize("cc,flags,precision", CROSS, ids=["cortex-m4", "cortex-a53"])
def test_cross_compile(name, tmp_path, cc, flags, precision, request):
    if shutil.which(cc) is None:
        pytest.skip(f"no {cc}")
    case = request.getfixturevalue(name)
    codegen.generate(case.plan, case.cfg, tmp_path, precision=precision, tracker=case.tracker)
    size_tool = cc[:-3] + "size"
    sizes = codegen.object_sizes(tmp_path, cc=cc, cflags=flags, size_tool=size_tool)
    assert sizes["lmpc.o"]["text"] > 0 and sizes["lmpc_data.o"]["text"] > 0
    assert codegen.stack_usage(tmp_path, cc=cc, cflags=flags)["deepest_chain_bytes"] < 4096


# ----------------------------------------------------------------------------- bad input


def test_unwritable_dir(fp, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ConfigError, match="cannot write"):
        codegen.generate(fp.plan, fp.cfg, blocker / "sub", tracker=fp.tracker)


def test_library_of_another_plan_is_refused(fp, user):
    with pytest.raises(ArtifactError, match="another plan"):
        codegen.CController(fp.dir, user.plan, user.cfg)
    with pytest.raises(ConfigError, match="no generated library"):
        codegen.CController(fp.dir / "missing", fp.plan, fp.cfg)


def test_nonfinite_state_raises_like_python(fp):
    ctl = codegen.CController(fp.dir, fp.plan, fp.cfg)
    x = fp.flight.x[0].copy()
    x[0] = np.nan
    with pytest.raises(RunTimeFailure):
        ctl.step(0, x)
    with pytest.raises(RunTimeFailure):
        fp.tracker.step(0, x)


# ----------------------------------------------------------------------------- the command line


def cli(*args):
    return CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)


def one_line_error(r) -> str:
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    return lines[0]


def test_cli_codegen_and_fly_with_the_c_controller(fp, tmp_path):
    out = tmp_path / "c"
    res = cli("codegen", fp.plan_path, "-o", out)
    assert res.exit_code == 0, res.output
    assert "wrote" in res.output and (out / "lmpc.h").exists()
    flight = tmp_path / "flight.h5"
    res = cli("fly", fp.plan_path, "-o", flight, "--controller", f"c:{out}", "-q")
    assert res.exit_code == 0, res.output
    fl = art.read_flight(flight)
    assert fl.status == "completed" and fl.solver == "gfdg-c" and fl.controller == f"c:{out}"
    assert np.max(np.abs(fl.u - fp.flight.u) / fp.range) <= 1e-9


def test_cli_codegen_bad_input(fp, tmp_path):
    flight = tmp_path / "flight.h5"
    assert cli("fly", fp.plan_path, "-o", flight, "-q").exit_code == 0
    assert "lmpc.flight" in one_line_error(cli("codegen", flight, "-o", tmp_path / "c"))
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert "cannot write" in one_line_error(cli("codegen", fp.plan_path, "-o", blocker / "sub"))
    assert "--precision" in one_line_error(cli("codegen", fp.plan_path, "-o", tmp_path / "c", "--precision", "half"))
    assert "no generated library" in one_line_error(
        cli("fly", fp.plan_path, "-o", tmp_path / "f2.h5", "--controller", f"c:{tmp_path / 'nothing'}", "-q"))
