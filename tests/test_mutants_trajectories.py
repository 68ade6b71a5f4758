"""Mutation-testing tests of lmpc_cli.trajectories (issue 13): every check names its key, the
source prefix, the size limits, non-default shape parameters, and trajectory files (CSV and
HDF5, both layouts) with each of their refusals.
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from lmpc_cli import trajectories as tr
from lmpc_cli.errors import ConfigError, LmpcError

NAMES = ("x", "y", "z", "yaw", "vx", "vy", "vz")


def _d(cfg, **kw):
    return tr.desired_from_mapping(cfg, NAMES, **kw)


BAD = [
    ({"kind": "circle", "diameter": 0}, r"^traj\.diameter: must be positive"),
    ({"kind": "circle", "diameter": -1.0}, r"^traj\.diameter: must be positive"),
    ({"kind": "circle", "period": 0.0}, r"^traj\.period: must be positive"),
    # below 10 samples of 1 ms a period cannot be sampled; below 1e-308 s, 2 pi / period overflowed to NaN
    ({"kind": "circle", "period": 1e-310}, r"^traj\.period: 1e-310 s is shorter than 10 samples of 1 ms \(0\.01 s\): "
                                           r"the shape cannot be sampled$"),
    ({"kind": "circle", "period": 0.0099}, r"^traj\.period: 0\.0099 s is shorter than 10 samples"),
    ({"kind": "figure8", "period": 1e-300}, r"^traj\.period: 1e-300 s is shorter than 10 samples"),
    ({"kind": "circle", "revolutions": 0}, r"^traj\.revolutions: must be positive"),
    ({"kind": "circle", "period": 1e5}, r"^traj\.revolutions: 100000 s of trajectory is more than"),
    ({"kind": "figure8", "size": 0}, r"^traj\.size: must be positive"),
    ({"kind": "figure8", "period": "8"}, r"^traj\.period: expected a number"),
    ({"kind": "figure8", "period": 1e5}, r"^traj\.period: 100000 s of trajectory"),
    ({"kind": "pulse", "amplitude": "a"}, r"^traj\.amplitude: expected a number"),
    ({"kind": "pulse", "duration": 0}, r"^traj\.duration: must be positive"),
    ({"kind": "pulse", "duration": 1e5}, r"^traj\.duration: 100000 s of trajectory"),
    ({"kind": "step", "hold": 0}, r"^traj\.hold: must be positive"),
    ({"kind": "step", "hold": 1e5}, r"^traj\.hold: 100000 s of trajectory"),
    ({"kind": "step", "dx": "1"}, r"^traj\.dx: expected a number"),
    ({"kind": "step", "dy": None}, r"^traj\.dy: expected a number"),
    ({"kind": "step", "dz": float("nan")}, r"^traj\.dz: must be finite"),
    ({"kind": "circle", "lead_in": -1.0}, r"^traj\.lead_in: must be >= 0"),
    ({"kind": "circle", "lead_out": "x"}, r"^traj\.lead_out: expected a number"),
    ({"kind": "circle", "lead_in": 1e5}, r"^traj\.lead_in: 100000 s of trajectory"),
    ({"kind": "circle", "lead_out": 1e5}, r"^traj\.lead_out: 100000 s of trajectory"),
    ({"kind": "circle", "specify_z": "no"}, r"^traj\.specify_z: expected true or false"),
    ({"kind": "circle", "specify_yaw": 1}, r"^traj\.specify_yaw: expected true or false"),
    ({"kind": "bogus"}, r"^traj\.kind: expected one of"),
    ({"kind": 3}, r"^traj\.kind: expected one of"),
    ({}, r"^traj\.kind: expected one of"),
    ({"kind": "circle", "foo": 1}, r"^traj: unknown key 'foo' for kind 'circle'"),
    ({"kind": "file"}, r"^traj: missing key 'path'"),
    ({"kind": "file", "path": 5}, r"^traj\.path: expected a file name"),
    ({"kind": "file", "path": ""}, r"^traj\.path: expected a file name"),
]


@pytest.mark.parametrize("i", range(len(BAD)))
def test_each_check_names_its_key(i):
    cfg, match = BAD[i]
    with pytest.raises(ConfigError, match=match):
        _d(cfg, where="traj")


def test_default_where_and_source_prefix(tmp_path):
    with pytest.raises(ConfigError, match=r"^trajectory\.diameter: must be positive"):
        _d({"kind": "circle", "diameter": 0})
    with pytest.raises(ConfigError, match=r"^cfg\.yaml: traj\.diameter: must be positive"):
        _d({"kind": "circle", "diameter": 0}, where="traj", source="cfg.yaml")
    with pytest.raises(ConfigError, match=r"^trajectory: expected a mapping"):
        _d([1, 2])
    # a message that already starts with the source is not prefixed twice
    missing = tmp_path / "none.csv"
    with pytest.raises(ConfigError) as e:
        _d({"kind": "file", "path": str(missing)}, source=str(tmp_path))
    assert str(e.value) == f"{missing}: trajectory file not found"
    ok = _d({"kind": "circle"}, source="cfg.yaml")
    assert ok.duration == pytest.approx(6.0)


def test_the_whole_duration_is_bounded(tmp_path):
    p = tmp_path / "long.csv"
    p.write_text("t,x\n0,0\n600,1\n10500,2\n")
    with pytest.raises(ConfigError, match=r"^traj: 10500 s of trajectory"):
        _d({"kind": "file", "path": str(p)}, where="traj")
    p.write_text("t,x\n2000,0\n10000,1\n")  # 8000 s: within, wherever it starts
    assert _d({"kind": "file", "path": str(p)}, where="traj").duration == pytest.approx(8000.0)
    p.write_text("t,x\n0,0\n9000,1\n")
    with pytest.raises(ConfigError, match=r"^traj: 10200 s of trajectory"):
        _d({"kind": "file", "path": str(p), "lead_in": 600, "lead_out": 600}, where="traj")


def test_non_default_shape_parameters():
    f8 = _d({"kind": "figure8", "size": 0.6, "period": 4.0})
    assert f8.duration == pytest.approx(4.0)
    ix, iy = NAMES.index("x"), NAMES.index("y")
    assert np.max(f8.x[:, ix]) == pytest.approx(0.3, rel=1e-6)
    assert np.max(f8.x[:, iy]) == pytest.approx(0.15, rel=1e-6)
    p = _d({"kind": "pulse", "amplitude": 0.4, "duration": 3.0, "axis": "y"})
    assert p.duration == pytest.approx(3.0)
    assert np.max(p.x[:, iy]) == pytest.approx(0.4, rel=1e-9)
    np.testing.assert_array_equal(p.x[:, ix], 0.0)
    c = _d({"kind": "circle", "diameter": 0.5, "period": 2.0, "revolutions": 2})
    assert c.duration == pytest.approx(4.0)
    assert np.max(c.x[:, ix]) == pytest.approx(0.25, rel=1e-6)
    for kind in ("circle", "figure8"):  # the shortest period: 10 samples, every one finite
        short = _d({"kind": kind, "period": 0.01})
        assert short.t.size == 11 and np.all(np.isfinite(short.x[:, [ix, iy]]))
    tiny = _d({"kind": "step", "hold": 0.001, "dx": 0.1})
    assert tiny.t.size == 3  # at least 2 intervals on the grid
    s = _d({"kind": "step", "hold": 1.0, "dx": 0.1, "dy": -0.2, "dz": 0.3})
    np.testing.assert_allclose(s.x[-1, :3], [0.1, -0.2, 0.3])
    only = tr.desired_from_mapping({"kind": "circle"}, ("x", "y", "z", "yaw"))  # exactly the needed states
    assert only.x.shape[1] == 4
    with pytest.raises(ConfigError, match=r"^trajectory\.kind: built-in shape 'circle' needs states"):
        tr.desired_from_mapping({"kind": "circle"}, ("x", "y", "z"))


def _csv(tmp_path, text, name="traj.csv"):
    p = tmp_path / name
    p.write_bytes(text.encode("utf-8"))
    return p


def test_csv_files(tmp_path, monkeypatch):
    p = _csv(tmp_path, "\ufeffvy,t,x\n1.0,0.0,0.5\n2.0,0.5,0.7\n")  # BOM, any column order
    t, x = tr.load_samples(p, NAMES)
    np.testing.assert_array_equal(t, [0.0, 0.5])
    np.testing.assert_array_equal(x[:, NAMES.index("x")], [0.5, 0.7])
    np.testing.assert_array_equal(x[:, NAMES.index("vy")], [1.0, 2.0])
    assert np.all(np.isnan(x[:, NAMES.index("y")]))
    one_row = _csv(tmp_path, "t,x\n0.0,1.0\n", "one.csv")
    with pytest.raises(ConfigError, match=r"needs at least 2 samples, got 1$"):
        tr.load_samples(one_row, NAMES)
    # a relative path: against base_dir, or the working directory without one
    d = _d({"kind": "file", "path": "traj.csv"}, base_dir=tmp_path)
    assert d.duration == pytest.approx(0.5)
    d = _d({"kind": "file", "path": "traj.csv"}, base_dir=tmp_path, source="cfg.yaml")
    assert d.duration == pytest.approx(0.5)
    monkeypatch.chdir(tmp_path)
    assert _d({"kind": "file", "path": "traj.csv"}).duration == pytest.approx(0.5)


CSV_BAD = [
    ("x,y\n0,1\n1,2\n", r"header has no column 't'$"),
    ("t,x,x\n0,1,1\n1,2,2\n", r"header names column 'x' more than once$"),
    ("t,x,y,x\n0,1,1,1\n1,2,2,2\n", r"header names column 'x' more than once$"),
    ("t,x\n0,1,5\n1,2,6\n", r"header has 2 columns, rows have 3$"),
    ("t,q\n0,1\n1,2\n", r"column 'q' is not a state of the model$"),
    ("t,x\n0,1\nzz,2\n", r"malformed CSV"),
    ("t,x\n0,1\n1,2\n1,3\n", r"duplicate times at rows 2 and 3 \(t = 1, 1\)$"),
    ("t,x\n0,1\n2,2\n1,3\n", r"unsorted times at rows 2 and 3 \(t = 2, 1\)$"),
    ("t,x\n0,1\n1,2\n3,2\n3,3\n", r"duplicate times at rows 3 and 4 \(t = 3, 3\)$"),
    ("t,x\n0,1\nnan,2\n", r"times contain NaN or infinity$"),
    ("t,x\n0,1\n1,nan\n", r"state 'x' has NaN or infinite samples$"),
]


@pytest.mark.parametrize("i", range(len(CSV_BAD)))
def test_csv_refusals(tmp_path, i):
    text, match = CSV_BAD[i]
    p = _csv(tmp_path, text)
    with pytest.raises(ConfigError, match=match) as e:
        tr.load_samples(p, NAMES)
    assert str(e.value).startswith(str(p))


def test_no_state_specified(tmp_path):
    p = _csv(tmp_path, "t,x\n0,nan\n1,nan\n")
    with pytest.raises(ConfigError, match=r"no state is specified$"):
        tr.load_samples(p, NAMES)


@pytest.mark.parametrize("suffix", [".h5", ".hdf5", ".H5"])
def test_hdf5_with_x(tmp_path, suffix):
    p = tmp_path / f"traj{suffix}"
    x = np.full((3, len(NAMES)), np.nan)
    x[:, 0] = [0.0, 0.1, 0.3]
    with h5py.File(p, "w") as f:
        f["t"] = [0.0, 0.5, 1.0]
        f["x"] = x
    t, xs = tr.load_samples(p, NAMES)
    np.testing.assert_array_equal(t, [0.0, 0.5, 1.0])
    np.testing.assert_array_equal(xs[:, 0], [0.0, 0.1, 0.3])
    assert np.all(np.isnan(xs[:, 1:]))


def test_hdf5_per_state_and_refusals(tmp_path):
    p = tmp_path / "traj.h5"
    with h5py.File(p, "w") as f:
        f["t"] = [0.0, 0.5, 1.0]
        f["z"] = [1.0, 1.1, 1.2]
        f["vx"] = [0.0, 0.2, 0.0]
        f["other"] = [9.0, 9.0, 9.0]
    t, x = tr.load_samples(p, NAMES)
    np.testing.assert_array_equal(x[:, NAMES.index("z")], [1.0, 1.1, 1.2])
    np.testing.assert_array_equal(x[:, NAMES.index("vx")], [0.0, 0.2, 0.0])
    assert np.all(np.isnan(x[:, NAMES.index("x")]))
    q = tmp_path / "not.h5"
    with h5py.File(q, "w") as f:
        f["x"] = np.zeros((2, len(NAMES)))
    with pytest.raises(ConfigError, match=r"no dataset 't'$"):
        tr.load_samples(q, NAMES)
    r = tmp_path / "nostate.h5"
    with h5py.File(r, "w") as f:
        f["t"] = [0.0, 1.0]
        f["other"] = [1.0, 2.0]
    with pytest.raises(ConfigError, match=r"no dataset named after a state \(x, y, z, yaw, vx, vy, vz\)$"):
        tr.load_samples(r, NAMES)
    w = tmp_path / "wrong.h5"
    with h5py.File(w, "w") as f:
        f["t"] = [0.0, 1.0]
        f["x"] = np.zeros((3, len(NAMES)))
    with pytest.raises(LmpcError, match=str(w)):
        tr.load_samples(w, NAMES)
    v = tmp_path / "wrongz.h5"
    with h5py.File(v, "w") as f:
        f["t"] = [0.0, 1.0]
        f["z"] = [0.0, 1.0, 2.0]
    with pytest.raises(LmpcError, match=r"dataset 'z' has shape \(3,\), expected \(2\)"):
        tr.load_samples(v, NAMES)
    u = tmp_path / "t2d.h5"
    with h5py.File(u, "w") as f:
        f["t"] = np.zeros((2, 2))
        f["z"] = [0.0, 1.0]
    with pytest.raises(LmpcError, match=r"dataset 't' has shape \(2, 2\)"):
        tr.load_samples(u, NAMES)


#: the longest trajectory accepted, s: MAX_SAMPLES samples of DT_FINE (10 000 s)
LIMIT = tr.MAX_SAMPLES * tr.DT_FINE


def test_the_size_limit_counts_revolutions_and_both_leads():
    """The sample limit is checked on the section, before any sample exists
    (``trajectory_from_mapping`` alone): a shape's duration is its period times its revolutions
    for a circle, its period, duration or hold otherwise, plus both leads; exactly the limit
    (1e7 samples: 10000 / 1e-3 is 1e7 in floating point) is accepted, anything above refused
    under the section's name (the key's for a shape alone past it)."""
    assert LIMIT == 10000.0 and LIMIT / tr.DT_FINE == tr.MAX_SAMPLES
    ok = tr.trajectory_from_mapping({"kind": "figure8", "period": LIMIT})       # exactly the limit
    assert ok.shape["period"] == LIMIT
    # a circle's revolutions count: 100 s x 99 = 9900 s, + 60 s + 60 s of leads = 10020 s
    circ = {"kind": "circle", "period": 100.0, "revolutions": 99}
    assert tr.trajectory_from_mapping(dict(circ, lead_in=50.0, lead_out=50.0)).lead_out == 50.0
    for leads in ({"lead_in": 60.0, "lead_out": 60.0}, {"lead_in": 0.0, "lead_out": 120.0},
                  {"lead_in": 120.0, "lead_out": 0.0}):
        with pytest.raises(ConfigError, match=r"^trajectory: 10020 s of trajectory is more than the "
                                               r"10000000 samples"):
            tr.trajectory_from_mapping(dict(circ, **leads))
    # the shape alone past the limit: named by the key that makes it long
    with pytest.raises(ConfigError, match=r"^traj\.revolutions: 12000 s of trajectory"):
        tr.trajectory_from_mapping({"kind": "circle", "period": 200.0, "revolutions": 60}, where="traj")
    # the other shapes count once: 6000 s + 3000 s + 1000 s of leads is the limit
    for kind, key in (("figure8", "period"), ("pulse", "duration"), ("step", "hold")):
        t = tr.trajectory_from_mapping({"kind": kind, key: 6000.0, "lead_in": 3000.0, "lead_out": 1000.0})
        assert t.kind == kind
        with pytest.raises(ConfigError, match=r"^trajectory: 10000\.5 s of trajectory"):
            tr.trajectory_from_mapping({"kind": kind, key: 6000.5, "lead_in": 3000.0, "lead_out": 1000.0})


def test_a_built_in_shape_without_yaw_needs_no_yaw_state(tmp_path):
    """``specify_yaw: false``: a model whose states are x, y, z and velocities (no yaw, like a
    user's double integrator) flies a built-in shape; with yaw specified it is refused, and the
    refusal of ``Trajectory.desired`` carries its source's prefix."""
    names = ("x", "y", "z", "vx", "vy", "vz")
    d = tr.desired_from_mapping({"kind": "circle", "specify_yaw": False}, names)
    assert d.x.shape[1] == 6 and np.all(np.isnan(d.x[:, 3:]))
    assert np.all(np.isfinite(d.x[:, :3]))
    t = tr.trajectory_from_mapping({"kind": "circle"})
    with pytest.raises(ConfigError, match=r"^cfg\.yaml: trajectory\.kind: built-in shape 'circle' needs "
                                          r"states named x, y, z and yaw"):
        t.desired(names, source="cfg.yaml")


def test_trajectory_from_mapping_names_the_section_by_default():
    """Called without ``where`` (as config.py does), refusals name the section ``trajectory``."""
    with pytest.raises(ConfigError, match=r"^trajectory\.kind: expected one of"):
        tr.trajectory_from_mapping({"kind": "spiral"})
    with pytest.raises(ConfigError, match=r"^trajectory: 11000 s of trajectory"):
        tr.trajectory_from_mapping({"kind": "step", "hold": 5000.0, "lead_in": 3000.0, "lead_out": 3000.0})
