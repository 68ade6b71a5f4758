"""lmpc export: the MCAP read back with the mcap reader (every channel, its schema, values equal
to the HDF5 log's) and the CSV."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lmpc_cli.artifacts import read_flight, read_plan
from lmpc_cli.export import export

mcap_reader = pytest.importorskip("mcap.reader")

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "px4_quadrotor.yaml"


def _lmpc(*args):
    subprocess.run([sys.executable, "-m", "lmpc_cli", *map(str, args)], check=True, capture_output=True)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    _lmpc("generate", CONFIG, "-o", d / "plan.h5", "-q")
    _lmpc("fly", d / "plan.h5", "-o", d / "flight.h5", "-q")
    return d


def _read(path):
    with open(path, "rb") as f:
        r = mcap_reader.make_reader(f)
        out = {}
        for schema, channel, message in r.iter_messages(log_time_order=True):
            out.setdefault(channel.topic, {"schema": json.loads(schema.data), "encoding": schema.encoding,
                                           "message_encoding": channel.message_encoding, "msgs": []})
            out[channel.topic]["msgs"].append((message.log_time, json.loads(message.data)))
    return out


def _col(msgs, name):
    return np.array([np.nan if m[name] is None else m[name] for _, m in msgs], dtype=float)


def test_flight_channels_schemas_and_values(flight):
    out = flight / "flight.mcap"
    export(flight / "flight.h5", out)
    fl = read_flight(flight / "flight.h5")
    ch = _read(out)
    expect = {"/state", "/state/true", "/reference", "/input/applied", "/input/commanded", "/input/reference", "/pose",
              "/reference/pose", "/timing", "/link", "/flight"}
    assert set(ch) == expect
    for topic, c in ch.items():
        assert c["encoding"] == "jsonschema" and c["message_encoding"] == "json"
        assert c["schema"]["type"] == "object"
        for _, msg in c["msgs"]:  # every message has the schema's declared fields
            assert set(c["schema"].get("properties", {})) <= set(msg), topic
    K = fl.t.size
    times = [t for t, _ in ch["/state"]["msgs"]]
    assert times == [int(round(t * 1e9)) for t in fl.t]
    assert ch["/state"]["msgs"][5][1]["timestamp"] == {"sec": int(fl.t[5]), "nsec": int(round(fl.t[5] * 1e9)) % 10**9}
    for topic, arr, names in (("/state", fl.x, fl.model.state_names), ("/state/true", fl.x_true, fl.model.state_names),
                              ("/reference", fl.x_ref, fl.model.state_names),
                              ("/input/applied", fl.u, fl.model.input_names),
                              ("/input/commanded", fl.u_cmd, fl.model.input_names),
                              ("/input/reference", fl.u_ref, fl.model.input_names)):
        assert len(ch[topic]["msgs"]) == K
        for i, n in enumerate(names):
            np.testing.assert_array_equal(_col(ch[topic]["msgs"], n), arr[:, i])  # bit for bit (JSON repr)
    tm = ch["/timing"]["msgs"]
    np.testing.assert_array_equal(_col(tm, "solve_s"), fl.solve_s)
    np.testing.assert_array_equal(_col(tm, "step_s"), fl.step_s)
    assert [m["iterations"] for _, m in tm] == fl.iterations.tolist()
    assert [m["deadline_miss"] for _, m in tm] == fl.deadline_miss.tolist()
    assert [m["converged"] for _, m in tm] == fl.converged.tolist()
    pose = ch["/pose"]["msgs"][100][1]["pose"]
    assert [pose["position"][c] for c in "xyz"] == fl.x_true[100, :3].tolist()
    q = pose["orientation"]
    assert math.isclose(q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2, 1.0)
    assert ch["/reference/pose"]["schema"]["title"] == "foxglove.PoseInFrame"
    info = ch["/flight"]["msgs"][0][1]
    assert info["status"] == fl.status and info["plant"] == "sim" and info["config_yaml"] == fl.config_yaml
    link = ch["/link"]["msgs"][0][1]
    assert link["wall_time_s"] == fl.extra["wall_time_s"] and "steps_clipped_pct" in link


def test_plan_channels(flight):
    out = flight / "plan.mcap"
    export(flight / "plan.h5", out)
    plan = read_plan(flight / "plan.h5")
    ch = _read(out)
    assert set(ch) == {"/plan/state", "/plan/input", "/plan/desired"}
    np.testing.assert_array_equal(_col(ch["/plan/state"]["msgs"], "x"), plan.x[:, 0])
    np.testing.assert_array_equal(_col(ch["/plan/desired"]["msgs"], "vx"), plan.desired_x[:, 3])  # NaN <-> null


def test_csv(flight):
    out = flight / "flight.csv"
    r = export(flight / "flight.h5", out, "csv")
    fl = read_flight(flight / "flight.h5")
    rows = list(csv.DictReader(open(out)))
    assert len(rows) == fl.t.size == r["rows"]
    assert [float(row["state.x"]) for row in rows] == fl.x[:, 0].tolist()
    assert [float(row["input.applied.thrust"]) for row in rows] == fl.u[:, 3].tolist()


def test_refuses_input_as_output_and_unknown_format(flight):
    from lmpc_cli.errors import LmpcError
    with pytest.raises(LmpcError):
        export(flight / "flight.h5", flight / "flight.h5")
    with pytest.raises(LmpcError, match="--format"):
        export(flight / "flight.h5", flight / "x.bin", "bin")


def test_learned_channels(tmp_path):
    from lmpc_cli.artifacts import read_learned
    from lmpc_cli.stages import run_learn
    d = tmp_path
    _lmpc("generate", CONFIG, "-o", d / "plan.h5", "-q")
    _lmpc("fly", d / "plan.h5", "-o", d / "flight.h5", "-q")
    run_learn(d / "flight.h5", d / "learned.h5")
    export(d / "learned.h5", d / "learned.mcap")
    lr = read_learned(d / "learned.h5")
    ch = _read(d / "learned.mcap")
    assert set(ch) == {"/learned/disturbance", "/learned/disturbance_std"}
    for j in range(lr.v_mean.shape[1]):
        np.testing.assert_array_equal(_col(ch["/learned/disturbance"]["msgs"], f"v{j}"), lr.v_mean[:, j])
