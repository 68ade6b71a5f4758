"""Issue 15: tracking metrics over whichever states the trajectory specifies (any model), the trial
loop's dependencies on the files a config reads, ``bench --config``, the README's examples, and
the small fixes (units of ``learn``, booleans of ``info``, the figures' styles, Fig. 2 in the loop).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from lmpc_cli import artifacts as art
from lmpc_cli import metrics, stages
from lmpc_cli.cli import app
from lmpc_cli.config import load_config
from lmpc_cli.plots.compare import controller_style
from lmpc_cli.plots.report import trial_style
from tests.helpers import CONFIGS, ROOT

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


# ----------------------------------------------------------------------------- metrics, pure


def test_error_groups_xy_combined_then_each_specified_state():
    names = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw")
    spec = np.array([1, 1, 1, 0, 0, 0, 0, 0, 1], dtype=bool)
    assert metrics.error_groups(names, spec) == [("xy", (0, 1)), ("z", (2,)), ("yaw", (8,))]
    # only x of the pair specified: x alone; a model without x, y: each state alone
    assert metrics.error_groups(names, np.eye(9, dtype=bool)[0]) == [("x", (0,))]
    assert metrics.error_groups(("p", "v"), np.array([True, False])) == [("p", (0,))]
    assert metrics.error_groups(("p", "v"), np.array([False, False])) == []


def test_state_errors_match_xy_errors_and_each_state_in_its_unit():
    rng = np.random.default_rng(3)
    K = 200
    t = 0.01 * np.arange(K)
    names = ("x", "y", "z", "yaw")
    x_ref = rng.normal(size=(K, 4))
    x = x_ref + 0.01 * rng.normal(size=(K, 4))
    des = x_ref + 0.02 * rng.normal(size=(K, 4))
    des[:, 3] = np.nan  # yaw not specified
    task = (0.3, 1.5)
    got = metrics.state_errors(x, x_ref, names, ("m", "m", "m", "rad"), t, des, task)
    assert list(got) == ["xy", "z"]
    xy = metrics.xy_errors(x, x_ref, names, t, des, task)
    assert got["xy"]["rms_ref"] == pytest.approx(xy["rms_ref_m"], rel=1e-14)
    assert got["xy"]["max_des"] == pytest.approx(xy["max_des_m"], rel=1e-14)
    m = (t >= 0.3 - 1e-9) & (t <= 1.5 + 1e-9)
    assert got["z"]["rms_des"] == pytest.approx(np.sqrt(np.mean((x[m, 2] - des[m, 2]) ** 2)), rel=1e-14)
    assert got["z"]["max_ref"] == pytest.approx(np.max(np.abs(x[:, 2] - x_ref[:, 2])), rel=1e-14)
    assert got["z"]["unit"] == "m" and got["xy"]["states"] == ["x", "y"]
    # undeclared units come from lmpc_cli.frames by name; none known: unitless
    assert metrics.state_units_of(("z", "yaw", "q"), ("-", "-", "-")) == ("m", "rad", "")
    assert metrics.display_unit("m") == (1e3, "mm") and metrics.display_unit("rad")[1] == "deg"
    assert metrics.display_unit("m/s") == (1.0, "m/s")
    # no sample of the desired trajectory in the window: against the plan only
    far = metrics.state_errors(x, x_ref, names, None, t, des, (5.0, 6.0))
    assert "rms_des" not in far["z"] and "rms_ref" in far["z"]


def test_disturbance_units_per_channel():
    names, units = ("x", "vx"), ("m", "m/s")
    assert metrics.disturbance_units(np.array([[0.0], [1.0]]), names, units) == ("m/s^2",)
    assert metrics.disturbance_units(np.eye(2), names, units) == ("m/s", "m/s^2")
    assert metrics.derivative_unit("rad/s") == "rad/s^2" and metrics.derivative_unit("") == "1/s"
    assert metrics.derivative_unit("m/s^2") == "m/s^3"
    fp = load_config(CONFIGS / "circle.yaml").model  # G actuated: 3 accelerations, 3 angular
    u = metrics.disturbance_units(fp.G, fp.state_names, fp.state_units)
    assert u == ("m/s^2",) * 3 + ("rad/s^2",) * 3
    v = np.array([[0.1, -0.3, 0.2, 5.0, -14.0, 1.0]])
    assert metrics.disturbance_figures(v, u) == [("v1-v3", 0.3, "m/s^2"), ("v4-v6", 14.0, "rad/s^2")]


def test_summary_markdown_keeps_the_xy_table_and_adds_one_per_state():
    row = {"trial": 1, "status": "completed", "rms_xy_mm": 11.687683971978341, "max_xy_mm": 13.581357714988458,
           "rms_xy_vs_plan_mm": 11.432156956225219, "solve_median_us": 34.55, "solve_p99_us": 73.96,
           "step_median_us": 42.86, "nonconverged": 0, "plan_fit_rms_xy_mm": 0.45,
           "errors": {"xy": {"unit": "mm", "rms": 11.687683971978341, "max": 13.581357714988458,
                             "rms_vs_plan": 11.432156956225219},
                      "z": {"unit": "mm", "rms": 3.27, "max": 4.09, "rms_vs_plan": 3.15},
                      "yaw": {"unit": "deg", "rms": 0.0474, "max": 0.192, "rms_vs_plan": 0.0589}}}
    md = stages.summary_markdown({"run": "r", "trials": [row]})
    assert ("| trial | RMS xy error (mm) | max xy error (mm) | RMS vs plan (mm) | solve median (us) "
            "| solve p99 (us) | step median (us) | non-converged | status |") in md
    assert "| 1 | 11.69 | 13.58 | 11.43 | 34.5 | 74.0 | 42.9 | 0 | completed |" in md
    assert "| trial | xy RMS (mm) | xy max (mm) | xy RMS vs plan (mm) | z RMS (mm) |" in md
    assert "| yaw RMS (deg) | yaw max (deg) | yaw RMS vs plan (deg) |" in md
    assert "| 1 | 11.69 | 13.58 | 11.43 | 3.27 | 4.09 | 3.15 | 0.0474 | 0.192 | 0.0589 |" in md


# ----------------------------------------------------------------------------- the trial loop, any model


def _rail(tmp_path: Path, duration: float = 1.0) -> Path:
    """configs/rail_1d.yaml (states x, vx, no y) with a shorter trajectory file, in tmp_path."""
    t = np.round(np.arange(0.0, duration + 1e-9, 0.01), 2)
    (tmp_path / "path.csv").write_text("t,x\n" + "".join(
        f"{a:.2f},{0.05 * (1 - np.cos(2 * np.pi * a / duration)):.6f}\n" for a in t))
    text = (CONFIGS / "rail_1d.yaml").read_text()
    text = text.replace("path: ../data/rail_1d_path.csv", "path: path.csv")
    text = re.sub(r"lead_in: 0.5.*\n", "lead_in: 0.2\n", text).replace("lead_out: 1.0", "lead_out: 0.3")
    cfg = tmp_path / "rail.yaml"
    cfg.write_text(text)
    return cfg


@pytest.mark.skipif(shutil.which("make") is None, reason="no make")
def test_make_trials_for_a_model_without_x_y_and_its_trajectory_file(tmp_path):
    """A reduced loop (2 trials of a 1.5 s task) of the 1-D rail through ``make trials``: per-state
    figures in fly's line, summary.md, summary.json and the figures; learn's units; Fig. 2; and an
    edit of the trajectory CSV reruns the loop (CONFIG_DEPS), a rerun without one does nothing."""
    cfg = _rail(tmp_path)
    out = tmp_path / "out"
    lmpc = ROOT / ".venv" / "bin" / "lmpc"
    if not lmpc.exists():
        pytest.skip("no .venv/bin/lmpc (make setup)")

    def make():
        r = subprocess.run(["make", "-o", ".venv/.installed", "trials", f"CONFIG={cfg}", "TRIALS=2", f"OUT={out}"],
                           cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stdout + r.stderr
        return r.stdout

    log = make()
    assert "RMS error vs plan: x " in log and " mm" in log  # lmpc fly's line
    assert re.search(r"max \|v\| [0-9.e+-]+ m/s\^2", log)  # lmpc learn's, in the channel's unit
    summary = json.loads((out / "summary.json").read_text())
    rows = summary["trials"]
    assert [r["trial"] for r in rows] == [1, 2]
    for r in rows:
        assert list(r["errors"]) == ["x"] and r["errors"]["x"]["unit"] == "mm"
        assert 0 < r["errors"]["x"]["rms"] <= r["errors"]["x"]["max"]
        assert np.isnan(r["rms_xy_mm"])  # the xy keys stay, without figures
    assert rows[1]["errors"]["x"]["rms"] < rows[0]["errors"]["x"]["rms"]  # learning helps
    assert "ratio_last_to_first_rms" not in summary and "x" in summary["ratio_last_to_first_rms_by_state"]
    md = (out / "summary.md").read_text()
    assert "| trial | x RMS (mm) | x max (mm) | x RMS vs plan (mm) |" in md
    assert f"| 2 | {rows[1]['errors']['x']['rms']:.2f} |" in md
    for name in ("fig4_states.png", "error_per_trial.png", "trial_1/plan_fig2.png"):
        assert (out / name).stat().st_size > 1000
    assert not (out / "fig4_paths.png").exists()
    # info: booleans as true/false
    r = run("info", out / "trial_1/flight.h5")
    assert r.exit_code == 0 and '"offset_free": false' in r.output

    # rerun: nothing to do; edit the trajectory file: everything reruns
    plan1 = out / "trial_1/plan.h5"
    before = plan1.stat().st_mtime_ns
    log = make()
    assert "generate" not in log and plan1.stat().st_mtime_ns == before
    time.sleep(0.01)
    csv = tmp_path / "path.csv"
    csv.write_text(csv.read_text().replace(",0.000000\n", ",0.000001\n"))
    log = make()
    assert "changed: trials rerun" in log and "lmpc generate" in log
    assert plan1.stat().st_mtime_ns != before


def test_config_inputs_names_every_file_a_config_reads(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    assert stages.config_inputs("configs/circle.yaml") == ["configs/flying_platform.yaml"]
    assert stages.config_inputs("configs/quadrotor.yaml") == ["data/quadrotor_path.csv"]
    assert stages.config_inputs("configs/rail_1d.yaml") == ["data/rail_1d_path.csv"]
    assert stages.config_inputs("configs/planar.yaml") == ["data/planar_path.csv"]
    assert stages.config_inputs("configs/point_mass.yaml") == []
    cfg = _rail(tmp_path)
    assert stages.config_inputs(cfg) == [str(tmp_path / "path.csv")]
    # the Makefile asks for them
    mk = (ROOT / "Makefile").read_text()
    assert "config_inputs" in mk and "$(OUT)/trial_1/plan_fig2.png" in mk.split("trials:", 1)[1].split("\n")[0]


# ----------------------------------------------------------------------------- bench --config


def test_bench_config_benchmarks_the_users_model_quickly():
    t0 = time.perf_counter()
    r = run("bench", "--config", CONFIGS / "rail_1d.yaml", "--quick", "--json")
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    su = d["setup"]
    assert (su["model"], su["n"], su["m"], su["s"], su["t_constraints"]) == ("rail_1d", 2, 1, 12, "gauss-radau")
    assert su["config"].endswith("rail_1d.yaml") and su["n_closed"] == 10 and su["n_cold"] == 100
    assert d["closed_loop"]["gfdg"]["n"] == 10 * 100
    assert time.perf_counter() - t0 < 300
    r = run("bench", "--config", CONFIGS / "rail_1d.yaml", "--scaling", "--quick")
    assert r.exit_code == 2 and "--config: not with --scaling" in r.output


# ----------------------------------------------------------------------------- figures' styles


def test_trials_and_controllers_are_told_apart():
    styles = [trial_style(i, 6) for i in range(6)]
    assert len({str(s["ls"]) for s in styles}) == 6 and len({s["marker"] for s in styles}) == 6
    # a controller drawn under a later one is wider (dmpc-osqp under lqr shows around it)
    names = ("pmpc", "dmpc", "dmpc-osqp", "lqr")
    st = [controller_style(c, len(names)) for c in range(len(names))]
    assert st[2]["lw"] > st[3]["lw"] and st[2]["zorder"] < st[3]["zorder"]
    assert str(st[2]["ls"]) != str(st[3]["ls"]) and st[2]["color"] != st[3]["color"]


# ----------------------------------------------------------------------------- README


def test_readme_options_are_those_of_the_command_they_belong_to():
    text = (ROOT / "README.md").read_text()
    for opt in ("--tolerance", "--kill-after"):
        for m in re.finditer(re.escape(opt), text):
            assert "link_study.py " + opt in text[max(0, m.start() - 20):m.end()], opt
    # the --trajectory example is the saturation study's fast circle, leads included
    ex = re.search(r"--trajectory '(\{[^']*\})'", text)
    study = (ROOT / "benchmarks/saturation_study.py").read_text()
    fast = re.search(r"FAST = (\{[^}]*\})", study).group(1)
    assert json.loads(ex.group(1)) == json.loads(fast)
    assert "FAST_FIGURES" not in text


def test_compare_for_a_model_without_x_y(tmp_path):
    """lmpc compare on the rail: per-state errors in compare.json/compare.md, compare_states.png
    (no xy paths to draw)."""
    cfg = _rail(tmp_path)
    r = run("compare", cfg, "-o", tmp_path / "cmp", "--trials", 1, "--controllers", "pmpc,lqr")
    assert r.exit_code == 0, r.output
    d = json.loads((tmp_path / "cmp/compare.json").read_text())
    for name in ("pmpc", "lqr"):
        e = d["controllers"][name]["trials"][0]["errors"]
        assert list(e) == ["x"] and e["x"]["unit"] == "mm" and e["x"]["rms"] > 0
    assert [Path(p).name for p in d["figures"]] == ["compare_states.png"]
    md = (tmp_path / "cmp/compare.md").read_text()
    assert "| controller | trial | x RMS (mm) | x max (mm) |" in md


def test_generate_prints_the_fit_of_each_specified_state_for_a_model_without_x_y(tmp_path):
    """lmpc generate's line names each specified state's fit in its unit when there is no xy pair:
    the figure equals the RMS of plan.x - desired_x over the task, computed here."""
    cfg = _rail(tmp_path)
    out = tmp_path / "plan.h5"
    r = run("generate", cfg, "-o", out, "-q")
    assert r.exit_code == 0, r.output
    plan = art.read_plan(out)
    t0, t1 = plan.stats["t_task_start"], plan.stats["t_task_end"]
    task = (plan.t >= t0 - 1e-9) & (plan.t <= t1 + 1e-9)
    ix = plan.model.state_names.index("x")
    rms_mm = 1e3 * np.sqrt(np.mean((plan.x[task, ix] - plan.desired_x[task, ix]) ** 2))
    m = re.search(r"fit RMS x ([0-9.e+-]+) mm", r.output)
    assert m, r.output
    assert float(m.group(1)) == pytest.approx(rms_mm, rel=5e-3) and "fit RMS xy" not in r.output


def test_report_trials_lists_only_the_first_n(tmp_path):
    """lmpc report --trials N (make trials passes TRIALS): trials beyond N of an earlier, longer
    loop with the same config are listed as ignored, not tabled."""
    cfg = _rail(tmp_path, duration=0.6)
    out = tmp_path / "loop"
    prev = None
    for k in (1, 2, 3):
        d = out / f"trial_{k}"
        assert run("generate", cfg, "-o", d / "plan.h5", "-q", *(["--disturbance", prev] if prev else [])).exit_code == 0
        assert run("fly", d / "plan.h5", "-o", d / "flight.h5", "--trial", k, "-q").exit_code == 0
        assert run("learn", d / "flight.h5", "-o", d / "learned.h5",
                   *(["--prior", prev] if prev else [])).exit_code == 0
        prev = d / "learned.h5"
    r = run("report", out, "--trials", 2)
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert [t["trial"] for t in s["trials"]] == [1, 2]
    assert [i["trial"] for i in s.get("ignored", [])] == [3]
    assert run("report", out, "--trials", 0).exit_code == 2
