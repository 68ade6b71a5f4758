"""Issue 15: ``lmpc fly PLAN --config OTHER`` refuses a config that does not describe the plan
(basis, T, model, trajectory), naming the difference in one line (exit 2); ``lmpc report``
tables only the current loop: after a 5-trial run, a config change and a 4-trial run, trials 1-4."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from lmpc_cli import artifacts as art
from lmpc_cli import stages
from lmpc_cli.cli import app
from lmpc_cli.config import load_config
from lmpc_cli.generate import generate
from tests.helpers import CONFIGS, write_config

runner = CliRunner()
SHORT = {"kind": "circle", "diameter": 0.2, "period": 1.0, "direction": "ccw", "lead_in": 0.2, "lead_out": 0.2}


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("match")
    cfg_path = write_config(tmp, CONFIGS / "circle.yaml", trajectory=SHORT)
    plan_path = tmp / "plan.h5"
    art.write_plan(plan_path, generate(load_config(cfg_path)))
    return tmp, cfg_path, plan_path


def _one_line_error(r):
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    return lines[0]


@pytest.mark.parametrize("change, says", [
    ({"basis": {"s": 6}}, "basis.s is 6, the plan's 5"),
    ({"basis": {"lambda": 6.0}}, "basis.lambda is 6 1/s, the plan's 5 1/s"),
    ({"basis": {"t_constraints": "gauss-radau"}}, "basis.t_constraints is gauss-radau"),
    ({"generation": {"T": 0.1}}, "generation.T is 0.1 s, the plan's 0.05 s"),
    ({"trajectory": {**SHORT, "diameter": 0.3}}, "trajectory: the desired y differs by 0.1 m at t = "),
    ({"trajectory": {**SHORT, "lead_out": 1.0}}, "trajectory: 2.2 s long, the plan's 1.4 s"),
    ({"trajectory": {**SHORT, "specify_yaw": False}}, "trajectory: specifies x, y, z, the plan x, y, z, yaw"),
    ({"model": {"overrides": {"mass": 3.1}}}, "plan was made for another model"),
])
def test_fly_refuses_a_config_that_does_not_match_the_plan(planned, tmp_path, change, says):
    _, cfg_path, plan_path = planned
    other = write_config(tmp_path, cfg_path, **change)
    out = tmp_path / "flight.h5"
    msg = _one_line_error(runner.invoke(app, ["fly", str(plan_path), "-o", str(out), "--config", str(other), "-q"]))
    assert says in msg, msg
    assert not out.exists()


def test_fly_takes_a_config_that_differs_only_where_the_plan_does_not_care(planned, tmp_path):
    """Another simulation, controller tuning or generation weight: the plan is still the config's."""
    _, cfg_path, plan_path = planned
    other = write_config(tmp_path, cfg_path, simulation={"disturbance_scale": 0.5}, controller={"s": 10},
                         generation={"beta": 2.0})
    stages.check_config_matches(art.read_plan(plan_path), load_config(other), plan_path, other)


def _make_loop(run_dir, cfg_path, trials):
    """The trial loop as make trials runs it (generate, fly, learn), through the stages."""
    prior = None
    for k in range(1, trials + 1):
        d = run_dir / f"trial_{k}"
        d.mkdir(parents=True, exist_ok=True)
        for name in ("plan.h5", "flight.h5", "learned.h5"):
            (d / name).unlink(missing_ok=True)
        stages.run_generate(cfg_path, d / "plan.h5", disturbance=prior)
        stages.run_fly(d / "plan.h5", d / "flight.h5", trial=k)
        stages.run_learn(d / "flight.h5", d / "learned.h5", prior=prior)
        prior = d / "learned.h5"


def test_report_tables_only_the_current_loop(tmp_path, monkeypatch):
    monkeypatch.setattr(stages, "plot_report", lambda *a, **k: [])  # the table is the point here
    cfg_path = write_config(tmp_path, CONFIGS / "circle.yaml", trajectory=SHORT)
    run_dir = tmp_path / "run"
    _make_loop(run_dir, cfg_path, 5)
    s5 = stages.run_report(run_dir)
    assert [r["trial"] for r in s5["trials"]] == [1, 2, 3, 4, 5] and "ignored" not in s5
    # a config change, then 4 trials: trial_5/ is left from the 5-trial run
    write_config(tmp_path, CONFIGS / "circle.yaml", trajectory={**SHORT, "diameter": 0.25})
    _make_loop(run_dir, cfg_path, 4)
    s4 = stages.run_report(run_dir)
    assert [r["trial"] for r in s4["trials"]] == [1, 2, 3, 4]
    assert [r["trial"] for r in s4["ignored"]] == [5] and "earlier loop" in s4["ignored"][0]["reason"]
    assert s4["ratio_last_to_first_rms"] == s4["trials"][3]["rms_xy_mm"] / s4["trials"][0]["rms_xy_mm"]
    md = (run_dir / "summary.md").read_text()
    table = [ln for ln in md.splitlines() if ln.startswith("| ") and ln[2].isdigit()]
    assert {ln.split("|")[1].strip() for ln in table} == {"1", "2", "3", "4"}
    assert "Ignored: trial_5/" in md
    assert json.loads((run_dir / "summary.json").read_text())["ignored"][0]["trial"] == 5
    # five trials of the new config: all in the table again
    _make_loop(run_dir, cfg_path, 5)
    assert [r["trial"] for r in stages.run_report(run_dir)["trials"]] == [1, 2, 3, 4, 5]
    # then four again, same config: trial 5 was planned from another trial_4/learned.h5
    _make_loop(run_dir, cfg_path, 4)
    s4b = stages.run_report(run_dir)
    assert [r["trial"] for r in s4b["trials"]] == [1, 2, 3, 4]
    assert "another trial_4/learned.h5" in s4b["ignored"][0]["reason"]
    # with the loop's TRIALS given (make trials): only trials 1..TRIALS
    s3 = stages.run_report(run_dir, trials=3)
    assert [r["trial"] for r in s3["trials"]] == [1, 2, 3]
    assert [r["trial"] for r in s3["ignored"]] == [4, 5] and "beyond the 3 trials" in s3["ignored"][0]["reason"]
