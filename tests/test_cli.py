"""The command line: stages through CliRunner, error paths, and a reduced trial loop."""

from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from lmpc_cli import __version__
from lmpc_cli import artifacts as art
from lmpc_cli.cli import app
from tests.helpers import write_config

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


def test_version_and_help():
    r = run("--version")
    assert r.exit_code == 0 and __version__ in r.output
    r = run("--help")
    for cmd in ("generate", "fly", "learn", "plot", "report", "bench", "info"):
        assert cmd in r.output


def one_line_error(r, code=2):
    assert r.exit_code == code, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    assert "Traceback" not in r.output
    return lines[0]


def test_generate_bad_config_is_one_line_and_keeps_output(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("model: {kind: linear, A: [[0, 1]], B: [[1]], u_min: [-1], u_max: [1]}\n"
                   "trajectory: {kind: circle}\n")
    out = tmp_path / "plan.h5"
    out.write_bytes(b"precious")
    msg = one_line_error(run("generate", bad, "-o", out))
    assert "bad.yaml" in msg and "model.A" in msg
    assert out.read_bytes() == b"precious"
    msg = one_line_error(run("generate", tmp_path / "none.yaml", "-o", out))
    assert "file not found" in msg


def test_infeasible_generation_writes_nothing(tmp_path, quad_config):
    import yaml

    cfg = yaml.safe_load(quad_config.read_text())
    cfg["model"]["u_min"] = [-5.0, -1e-5, -1e-5, -0.1]
    cfg["model"]["u_max"] = [5.0, 1e-5, 1e-5, 0.1]
    cfg["trajectory"]["path"] = str((quad_config.parent / cfg["trajectory"]["path"]).resolve())
    p = tmp_path / "tight.yaml"
    p.write_text(yaml.safe_dump(cfg))
    msg = one_line_error(run("generate", p, "-o", tmp_path / "plan.h5"))
    assert "interval j=" in msg
    assert not (tmp_path / "plan.h5").exists()
    assert list(tmp_path.iterdir()) == [p]


def test_foreign_file_to_fly_and_learn(tmp_path):
    junk = tmp_path / "junk.h5"
    with h5py.File(junk, "w") as f:
        f["a"] = 1
    assert "not an lmpc artifact" in one_line_error(run("fly", junk, "-o", tmp_path / "f.h5"))
    assert "not an lmpc artifact" in one_line_error(run("learn", junk, "-o", tmp_path / "l.h5"))
    garbage = tmp_path / "garbage.h5"
    garbage.write_bytes(b"\x00\x01garbage" * 10)
    assert "not a readable HDF5" in one_line_error(run("fly", garbage, "-o", tmp_path / "f.h5"))


def _rms(flight: Path, plan: Path) -> float:
    from lmpc_cli.metrics import tracking_errors

    return tracking_errors(art.read_flight(flight), art.read_plan(plan))["rms_des_m"]


def test_reduced_trial_loop_end_to_end(tmp_path, circle_config):
    """Two trials of a 2 s circle through the CLI: generate -> fly -> learn -> generate -> fly -> learn."""
    cfg = write_config(tmp_path, circle_config,
                       trajectory={"kind": "circle", "period": 2.0, "lead_in": 0.5, "lead_out": 1.0})
    d1, d2 = tmp_path / "trial_1", tmp_path / "trial_2"
    r = run("generate", cfg, "-o", d1 / "plan.h5", "-q")
    assert r.exit_code == 0, r.output
    r = run("fly", d1 / "plan.h5", "-o", d1 / "flight.h5", "--trial", 1, "-q")
    assert r.exit_code == 0, r.output
    r = run("learn", d1 / "flight.h5", "-o", d1 / "learned.h5")
    assert r.exit_code == 0, r.output
    r = run("generate", cfg, "--disturbance", d1 / "learned.h5", "-o", d2 / "plan.h5", "-q")
    assert r.exit_code == 0, r.output
    r = run("fly", d2 / "plan.h5", "-o", d2 / "flight.h5", "--trial", 2, "-q")
    assert r.exit_code == 0, r.output
    r = run("learn", d2 / "flight.h5", "--prior", d1 / "learned.h5", "-o", d2 / "learned.h5")
    assert r.exit_code == 0, r.output

    fl = art.read_flight(d2 / "flight.h5")
    assert fl.status == "completed" and fl.trial == 2
    assert fl.plan_sha256 == art.sha256(d2 / "plan.h5")
    lr = art.read_learned(d2 / "learned.h5")
    assert lr.trial == 2 and lr.flight_sha256 == art.sha256(d2 / "flight.h5")
    plan2 = art.read_plan(d2 / "plan.h5")
    assert np.any(plan2.eta_v != 0) and plan2.stats["dynamics_residual"] <= 1e-8
    # applied inputs never leave the box
    m = plan2.model
    assert np.all(fl.u >= m.u_min - 1e-12) and np.all(fl.u <= m.u_max + 1e-12)
    # learning the repeatable disturbance improves the tracking of the desired path
    assert _rms(d2 / "flight.h5", d2 / "plan.h5") < _rms(d1 / "flight.h5", d1 / "plan.h5")

    # the same flight cannot be folded in twice; a prior of another length is refused
    msg = one_line_error(run("learn", d2 / "flight.h5", "--prior", d2 / "learned.h5", "-o", tmp_path / "x.h5"))
    assert "already contains" in msg
    other = write_config(tmp_path, circle_config,
                         trajectory={"kind": "circle", "period": 1.0, "lead_in": 0.2, "lead_out": 0.5})
    (tmp_path / "o").mkdir()
    assert run("generate", other, "-o", tmp_path / "o/plan.h5", "-q").exit_code == 0
    assert run("fly", tmp_path / "o/plan.h5", "-o", tmp_path / "o/flight.h5", "-q").exit_code == 0
    msg = one_line_error(run("learn", tmp_path / "o/flight.h5", "--prior", d2 / "learned.h5",
                             "-o", tmp_path / "o/l.h5"))
    assert "another trajectory" in msg
    msg = one_line_error(run("generate", other, "--disturbance", d2 / "learned.h5", "-o", tmp_path / "o/p2.h5"))
    assert "another trajectory" in msg or "samples" in msg

    # plots, report and info
    r = run("plot", d2 / "plan.h5", "-o", tmp_path / "fig")
    assert r.exit_code == 0 and (tmp_path / "fig/plan_fig2.png").exists()
    r = run("plot", d2 / "flight.h5", "-o", tmp_path / "fig", "--plan", d2 / "plan.h5")
    assert r.exit_code == 0 and (tmp_path / "fig/flight_timing.png").exists()
    (tmp_path / "o").rename(tmp_path / "other")  # not a trial_K folder
    r = run("report", tmp_path)
    assert r.exit_code == 0, r.output
    assert (tmp_path / "summary.json").exists() and (tmp_path / "fig4_paths.png").exists()
    r = run("info", d2 / "flight.h5")
    assert r.exit_code == 0 and '"status": "completed"' in r.output


def test_plan_for_another_model_is_refused(tmp_path, circle_config, quad_config):
    r = run("generate", quad_config, "-o", tmp_path / "quad.h5", "-q")
    assert r.exit_code == 0, r.output
    msg = one_line_error(run("fly", tmp_path / "quad.h5", "--config", circle_config, "-o", tmp_path / "f.h5"))
    assert "another model" in msg
    # the user's model flies against itself
    r = run("fly", tmp_path / "quad.h5", "--plant", "linear", "-o", tmp_path / "f.h5", "-q")
    assert r.exit_code == 0, r.output
    fl = art.read_flight(tmp_path / "f.h5")
    assert fl.u.shape[1] == 4 and fl.status == "completed"


def test_bench_json_structure():
    """`lmpc bench --json`: scenario -> solver -> {median_s, p99_s, n}; no timing is asserted."""
    import json

    r = run("bench", "--quick", "--json")
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    for scenario in ("closed_loop", "cold"):
        for solver in ("gfdg", "cvxpy"):
            entry = d[scenario][solver]
            assert entry["n"] > 0 and entry["median_s"] > 0 and entry["p99_s"] >= entry["median_s"]
    assert d["accuracy"]["closed_loop_max_rel_cost_diff_vs_cvxpy"] <= 1e-5


def test_bench_scaling_quick_honours_quick_and_writes_out(tmp_path):
    """`lmpc bench --scaling --quick`: the smaller grid (lmpc_cli.benchmarks.scaling.QUICK), on the
    circle shipped with the package (not configs/ next to it); -o writes the three files."""
    import json

    from lmpc_cli.benchmarks.scaling import DEFAULT_CONFIG, QUICK

    assert DEFAULT_CONFIG.is_file() and Path(__file__).resolve().parents[1] / "lmpc_cli" in DEFAULT_CONFIG.parents
    r = run("bench", "--scaling", "--quick", "--json", "-o", tmp_path / "sc")
    assert r.exit_code == 0, r.output
    d = json.loads(r.output[:r.output.rindex("}") + 1])
    assert [row["s"] for row in d["gfdg"]] == list(QUICK["s_values"])
    assert sorted({row["N"] for row in d["dmpc"]}) == list(QUICK["horizons"])
    assert d["dmpc_steps"] == QUICK["dmpc_steps"] and d["reps"] == QUICK["reps"]
    assert sorted(p.name for p in (tmp_path / "sc").iterdir()) == ["scaling.json", "scaling.md", "scaling.png"]
    r = run("bench", "-o", tmp_path / "x")
    assert one_line_error(r) == "error: --out: only with --scaling"


@pytest.mark.parametrize("args, message", [
    (("--trajectory", "{bad"), "--trajectory: not JSON"),
    (("--trajectory", "[1, 2]"), "--trajectory: expected a JSON mapping"),
    (("--trajectory", '{"kind": "spiral"}'), "trajectory.kind: expected one of"),
    (("--plant", "moon"), "plant: expected 'sim' or 'linear', got 'moon'"),
])
def test_compare_refuses_bad_options_before_flying(tmp_path, args, message):
    out = tmp_path / "cmp"
    line = one_line_error(run("compare", Path("configs/circle.yaml").resolve(), "-o", out, *args))
    assert message in line, line
    assert not (out / "pmpc").exists() and not (out / "compare.json").exists()
    if "JSON" in message:
        assert not (out / "config.yaml").exists()


def test_module_entry_points_are_the_cli(tmp_path):
    """``python -m lmpc_cli compare`` / ``sitl`` run ``lmpc compare`` / ``lmpc sitl`` (the package's
    ``__main__``, which :func:`lmpc_cli.sitl.spawn` uses)."""
    import subprocess
    import sys

    for cmd in ("compare", "sitl"):
        r = subprocess.run([sys.executable, "-m", "lmpc_cli", cmd, "--help"], capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 0 and f"Usage: lmpc {cmd} " in r.stdout, r.stdout + r.stderr
