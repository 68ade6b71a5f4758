"""Every command survives bad input: clean one-line errors, exit code 2, nothing damaged.

Property-based: random malformed configs and random bytes as HDF5 files are fed
to each command; only clean errors may come out.
"""

import h5py
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from lmpc_cli.cli import app

runner = CliRunner()
SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _clean(result, out_path=None, before=None):
    """The outcome is success or a one-line error with exit code 2 (bad input), never a traceback."""
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise AssertionError(f"uncaught {type(result.exception).__name__}: {result.exception}")
    assert "Traceback" not in result.output and "internal error" not in result.output, result.output
    if result.exit_code != 0:
        assert result.exit_code == 2, result.output
        lines = [ln for ln in result.output.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error: "), result.output
        if out_path is not None and before is not None:
            assert out_path.read_bytes() == before


scalars = st.one_of(st.none(), st.booleans(), st.integers(-5, 5), st.floats(allow_nan=True, allow_infinity=True),
                    st.text(max_size=5))
values = st.recursive(scalars, lambda c: st.one_of(st.lists(c, max_size=4),
                                                   st.dictionaries(st.text(max_size=4), c, max_size=3)),
                      max_leaves=8)


@SETTINGS
@given(section=st.sampled_from(["model", "basis", "controller", "generation", "trajectory", "learning",
                                "simulation", "safety", "seed"]),
       key=st.sampled_from(["s", "lambda", "Ts", "Q", "R", "T", "N_pred", "Q_bar", "kind", "A", "B", "u_min",
                            "diameter", "T_v", "r", "box_min", "disturbance_scale", "bogus"]),
       value=values)
def test_random_malformed_configs_give_clean_errors(tmp_path, circle_config, section, key, value):
    cfg = yaml.safe_load(circle_config.read_text())
    cfg["model"]["vehicle"] = str((circle_config.parent / cfg["model"]["vehicle"]).resolve())
    if section == "seed":
        cfg["seed"] = value
    else:
        sec = cfg.get(section)
        if not isinstance(sec, dict):
            sec = {}
        sec[key] = value
        cfg[section] = sec
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "plan.h5"
    out.write_bytes(b"existing")
    r = runner.invoke(app, ["generate", str(p), "-o", str(out), "-q"])
    _clean(r, out, b"existing")


@SETTINGS
@given(text=st.text(max_size=200))
def test_random_yaml_text(tmp_path, text):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    r = runner.invoke(app, ["generate", str(p), "-o", str(tmp_path / "plan.h5"), "-q"])
    _clean(r)
    assert r.exit_code == 2


@SETTINGS
@given(data=st.binary(max_size=2048), cmd=st.sampled_from(["fly", "learn", "plot", "info", "generate-dist"]))
def test_random_bytes_as_hdf5(tmp_path, circle_config, data, cmd):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(data)
    out = tmp_path / "out.h5"
    out.write_bytes(b"existing")
    if cmd == "fly":
        args = ["fly", str(junk), "-o", str(out), "-q"]
    elif cmd == "learn":
        args = ["learn", str(junk), "-o", str(out)]
    elif cmd == "plot":
        args = ["plot", str(junk), "-o", str(tmp_path / "fig")]
    elif cmd == "info":
        args = ["info", str(junk)]
    else:
        args = ["generate", str(circle_config), "--disturbance", str(junk), "-o", str(out), "-q"]
    r = runner.invoke(app, args)
    _clean(r, out, b"existing")
    assert r.exit_code == 2


@pytest.mark.parametrize("schema", ["lmpc.plan", "lmpc.flight", "lmpc.learned", "something.else"])
def test_hdf5_with_our_schema_but_no_content(tmp_path, schema):
    p = tmp_path / "empty.h5"
    with h5py.File(p, "w") as f:
        f.attrs["schema"] = schema
        f.attrs["schema_version"] = 1
        f.attrs["config"] = "x: 1"
    for args in (["fly", str(p), "-o", str(tmp_path / "o.h5")], ["learn", str(p), "-o", str(tmp_path / "o.h5")],
                 ["info", str(p)], ["plot", str(p), "-o", str(tmp_path / "fig")]):
        r = runner.invoke(app, args)
        _clean(r)
        assert r.exit_code == 2


def test_debug_shows_the_traceback(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("model: [")
    r = runner.invoke(app, ["--debug", "generate", str(p), "-o", str(tmp_path / "x.h5")])
    assert r.exit_code != 0 and r.exception is not None and not isinstance(r.exception, SystemExit)


def test_directory_and_unreadable_inputs(tmp_path):
    r = runner.invoke(app, ["fly", str(tmp_path), "-o", str(tmp_path / "o.h5")])
    _clean(r)
    assert r.exit_code == 2 and "directory" in r.output
    r = runner.invoke(app, ["generate", str(tmp_path), "-o", str(tmp_path / "o.h5")])
    _clean(r)
    assert r.exit_code == 2


@pytest.fixture(scope="module")
def long_plan(tmp_path_factory):
    """A plan long enough (61 s, a few seconds to fly) to interrupt a flight of it in the middle."""
    import subprocess
    import sys

    from tests.helpers import CONFIGS, write_config

    tmp = tmp_path_factory.mktemp("long")
    cfg = write_config(tmp, CONFIGS / "circle.yaml", trajectory={"kind": "circle", "period": 60.0,
                                                                "lead_in": 0.5, "lead_out": 0.5})
    plan = tmp / "plan.h5"
    subprocess.run([sys.executable, "-m", "lmpc_cli.cli", "generate", str(cfg), "-o", str(plan), "-q"],
                   check=True, capture_output=True, timeout=300)
    return plan


def _start_fly(plan, out):
    """Start `lmpc fly` and return once its flight loop is running (the progress bar's label)."""
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-m", "lmpc_cli.cli", "fly", str(plan), "-o", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = ""
    while "fly" not in seen:
        chunk = proc.stderr.read(1)
        if not chunk:
            break
        seen += chunk
    time.sleep(0.3)
    return proc


def test_ctrl_c_during_a_flight_writes_an_aborted_log(tmp_path, long_plan):
    import signal

    from lmpc_cli import artifacts as art

    out = tmp_path / "flight.h5"
    proc = _start_fly(long_plan, out)
    assert proc.poll() is None, "the flight ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    assert "Traceback" not in err and "aborted" in err
    fl = art.read_flight(out)
    assert fl.status == "aborted" and "interrupted" in fl.status_reason and 0 < fl.t.size < 6100


def test_killed_flight_leaves_no_partial_file_and_keeps_the_old_one(tmp_path, long_plan):
    import signal

    out = tmp_path / "flight.h5"
    out.write_bytes(b"previous flight")
    proc = _start_fly(long_plan, out)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert out.read_bytes() == b"previous flight"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".flight")) == []


@pytest.mark.parametrize("args,match", [
    (["sitl", "--port", "-1", "--config", "configs/circle.yaml"], "--port"),
    (["fly"], "Missing argument"),
    (["generate", "configs/circle.yaml"], "Missing option"),
    (["fly", "x.h5", "-o", "y.h5", "--seed", "-3"], "--seed"),
    (["nonsense"], "No such command"),
])
def test_usage_errors_of_the_console_script_are_one_line(args, match):
    """Option parsing errors (typer's own) come out as one line with exit code 2 as well."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, "-c", "from lmpc_cli.cli import entry; entry()", *args],
                       capture_output=True, text=True, cwd=root, timeout=120)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and match in lines[0], r.stderr
