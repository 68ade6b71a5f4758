"""Hostile inputs and outputs (issue 16, items 2, 4 and 7).

Artifacts are data from elsewhere: the readers must follow no indirection (links,
external storage, virtual datasets), check types, shapes and declared sizes before
reading any data, and refuse with one line naming the file and the field. Outputs must
never replace an input or a special file. YAML must not expand aliases without bound.
Every class is tried with several instances; the hostile HDF5 files are also generated
by hypothesis for every reader.
"""

from __future__ import annotations

import contextlib
import importlib
import inspect
import os
import resource
import shutil
import subprocess
import sys
import threading
import tracemalloc
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from lmpc_cli import artifacts as art
from lmpc_cli import safe_yaml
from lmpc_cli.cli import app
from lmpc_cli.errors import ArtifactError, ConfigError, LmpcError
from lmpc_cli.models import make_model
from tests.helpers import CONFIGS, ROOT

runner = CliRunner()
LMPC = Path(sys.executable).with_name("lmpc")


# ----------------------------------------------------------------------------- tiny valid artifacts

MODEL = make_model([[0.0, 1.0], [0.0, -1.0]], [[0.0], [1.0]], [-1.0], [1.0], G=[[0.0], [1.0]])
S, N, K = 3, 4, 20
RNG = np.random.default_rng(0)


def tiny_plan() -> art.Plan:
    t = np.arange(K) * 0.01
    return art.Plan(MODEL, S, 5.0, np.array([0.1, 0.3, 0.6]), "gauss-laguerre", 0.05, 5, 0.01,
                    RNG.normal(size=(N, 2 * S)), RNG.normal(size=(N, S)), np.zeros((N, S)), RNG.normal(size=(N, 2)),
                    t, RNG.normal(size=(K, 2)), RNG.normal(size=(K, 1)), t.copy(), RNG.normal(size=(K, 2)),
                    np.ones(2), "name: tiny\n",
                    {"dynamics_residual": 1e-14, "t_task_start": 0.0, "learned": False, "rms_fit_states": "x1,x2",
                     "rms_fit": np.zeros(2), "intervals_with_active_box": 0})


def tiny_flight() -> art.Flight:
    return art.Flight("0" * 64, "linear", "pmpc", "gfdg", 7, 1, "completed", "", np.arange(K) * 0.01,
                      RNG.normal(size=(K, 2)), RNG.normal(size=(K, 1)), RNG.normal(size=(K, 2)),
                      RNG.normal(size=(K, 1)), RNG.normal(size=(K, 2)), np.full(K, 1e-5), np.ones(K, int),
                      np.full(K, 2e-5), np.zeros(K, bool), np.ones(K, bool), "name: tiny\n", MODEL,
                      {"ideal": False, "wall_time_s": 0.1, "link_stats": "{}"}, RNG.normal(size=(K, 1)))


def tiny_learned() -> art.Learned:
    return art.Learned(1, 1.0, 0.1, "1" * 64, MODEL.G, RNG.normal(size=(K, 1)), np.ones((K, 1, 1)),
                       RNG.normal(size=(1, S)), S, 5.0, 0.01, MODEL.fingerprint(), "name: tiny\n", "k" * 16)


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> dict:
    """The valid tiny artifacts, a 'secret' HDF5 file holding the same paths (what a link
    would reach), a local file of bytes and a FIFO (what external storage would read)."""
    d = tmp_path_factory.mktemp("hostile_base")
    files = {"plan": d / "plan.h5", "flight": d / "flight.h5", "learned": d / "learned.h5"}
    art.write_plan(files["plan"], tiny_plan())
    art.write_flight(files["flight"], tiny_flight(), MODEL)
    art.write_learned(files["learned"], tiny_learned())
    secret = d / "secret.h5"
    with h5py.File(secret, "w") as s:
        for kind, p in files.items():
            with h5py.File(p, "r") as f:
                for name in f:
                    f.copy(name, s, name=f"{kind}/{name}")
    raw = d / "secret.bin"
    raw.write_bytes(b"SECRET-LOCAL-FILE " * 4096)
    fifo = d / "fifo"
    os.mkfifo(fifo)
    return {**files, "secret": secret, "raw": raw, "fifo": fifo, "dir": d}


def _copy(base: dict, kind: str, dest: Path) -> Path:
    shutil.copyfile(base[kind], dest)
    return dest


READERS = {"plan": [art.read_plan], "flight": [art.read_flight], "learned": [art.read_learned]}


def _describe(path):
    from lmpc_cli.stages import describe

    return describe(path)


def _refused(fn, path: Path, field: str | None = None) -> str:
    with pytest.raises(LmpcError) as exc:
        fn(path)
    msg = str(exc.value)
    assert "\n" not in msg, msg
    assert str(path) in msg, msg
    if field is not None:
        assert field in msg, msg
    return msg


@contextlib.contextmanager
def fifo_unblocker(fifo: Path, after: float = 5.0):
    """If anything opens ``fifo`` for reading and blocks, open it for writing after ``after`` s
    (and close it: the reader sees end of file), so a failing test fails instead of hanging.

    The test fails iff that open succeeded, i.e. a reader held the FIFO open (a non-blocking
    open for writing fails with ENXIO while no one reads): not on how long the block took, so
    a slow machine cannot fail it."""
    done, opened = threading.Event(), threading.Event()

    def watch():
        if done.wait(after):
            return
        while not done.is_set():
            try:
                os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
            except OSError:
                pass
            else:
                opened.set()
            done.wait(0.05)

    th = threading.Thread(target=watch, daemon=True)
    th.start()
    try:
        yield
    finally:
        done.set()
        th.join()
    assert not opened.is_set(), "a reader blocked on the FIFO"


def within(timeout: float, fn, *args):
    """``fn(*args)`` in a thread: its value, or its exception re-raised here; the test fails if
    it still runs after ``timeout`` s. A hang guard, generous on purpose (a reader that expands
    a bomb or reads a huge file runs for hours), not a timing claim."""
    out: dict = {}

    def run():
        try:
            out["value"] = fn(*args)
        except BaseException as exc:  # re-raised in the test's thread
            out["exc"] = exc

    th = threading.Thread(target=run, daemon=True)
    th.start()
    th.join(timeout)
    assert not th.is_alive(), f"{getattr(fn, '__name__', fn)} still running after {timeout:g} s"
    if "exc" in out:
        raise out["exc"]
    return out.get("value")


@contextlib.contextmanager
def bounded_memory(limit_bytes: int = 200 * 2**20):
    """Python-level allocations (numpy's included) stay below ``limit_bytes``; and the
    address space may grow by at most 2 GiB, so a reader that tries to allocate a huge
    dataset fails with MemoryError instead of taking the machine."""
    with open("/proc/self/statm") as fh:
        vm = int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    cap = vm + 2 * 2**30
    resource.setrlimit(resource.RLIMIT_AS, (cap if hard == resource.RLIM_INFINITY else min(cap, hard), hard))
    tracemalloc.start()
    try:
        yield
        peak = tracemalloc.get_traced_memory()[1]
        assert peak < limit_bytes, f"{peak / 2**20:.0f} MiB allocated"
    finally:
        tracemalloc.stop()
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


# ----------------------------------------------------------------------------- mutations

def _replace(f: h5py.File, target: str, make) -> None:
    del f[target]
    make(f, target)


def external_link(base, kind):
    return lambda f, t: f.__setitem__(t, h5py.ExternalLink(str(base["secret"]), f"/{kind}/{t}"))


def make_soft(f: h5py.File, target: str, dangling: bool) -> None:
    if not dangling:
        f.copy(target, f, name=f"/{target.replace('/', '_')}_copy")
    del f[target]
    f[target] = h5py.SoftLink("/nowhere" if dangling else f"/{target.replace('/', '_')}_copy")


def make_external_storage(f: h5py.File, target: str, source: Path) -> None:
    d = f[target]
    shape, nbytes = d.shape, d.size * 8
    del f[target]
    f.create_dataset(target, shape=shape, dtype="f8", external=[(str(source), 0, max(nbytes, 8))])


def make_virtual(f: h5py.File, target: str, secret: Path, kind: str) -> None:
    d = f[target]
    shape, dt = d.shape, d.dtype
    del f[target]
    layout = h5py.VirtualLayout(shape=shape, dtype=dt)
    layout[...] = h5py.VirtualSource(str(secret), f"/{kind}/{target}", shape=shape)
    f.create_virtual_dataset(target, layout)


HUGE_ROWS = 2**31  # x 8 bytes: 16 GiB per column


def make_huge(f: h5py.File, target: str, how: str) -> None:
    d = f[target]
    shape = (HUGE_ROWS,) + d.shape[1:]
    del f[target]
    if how == "contiguous":  # never written: the file stays small
        f.create_dataset(target, shape=shape, dtype="f8")
    elif how == "gzip":  # one chunk written, the rest declared
        g = f.create_dataset(target, shape=shape, dtype="f8", chunks=(64,) + shape[1:], compression="gzip")
        g[0] = 1.0
    else:  # a fill value, nothing stored
        f.create_dataset(target, shape=shape, dtype="f8", chunks=(1024,) + shape[1:], fillvalue=7.0)


def _wrong_data(dtype_name: str, shape: tuple) -> tuple:
    size = int(np.prod(shape))
    if dtype_name == "string":
        return np.array(["1.5"] * size, dtype=h5py.string_dtype()).reshape(shape), None
    if dtype_name == "bytes":
        return np.array([b"1.5"] * size, dtype="S3").reshape(shape), None
    if dtype_name == "compound":
        return np.zeros(shape, dtype=[("a", "f8"), ("b", "f8")]), None
    if dtype_name == "complex":
        return np.zeros(shape, dtype=complex), None
    if dtype_name == "bool":
        return np.zeros(shape, dtype=bool), None
    if dtype_name == "float":
        return np.full(shape, 0.5), None
    if dtype_name == "array":
        return np.zeros(shape, dtype=("f8", (2,))), None
    if dtype_name == "vlen":
        return None, h5py.vlen_dtype(np.float64)
    return None, h5py.ref_dtype  # "reference"


def make_wrong_dtype(f: h5py.File, target: str, dtype_name: str) -> None:
    shape = f[target].shape
    del f[target]
    data, dt = _wrong_data(dtype_name, shape)
    if data is not None:
        f.create_dataset(target, data=data)
    else:
        f.create_dataset(target, shape=shape, dtype=dt)


ATTR_VALUES = {
    "int": ["five", 5.5, np.array([1, 2]), np.bool_(True), 1 + 2j, "empty", "compound"],
    "float": ["1.0", np.array([1.0, 2.0]), np.bool_(True), 1 + 2j, "empty", "compound"],
    "str": [5, 1.5, np.array(["a", "b"], dtype=h5py.string_dtype()), "empty", "compound", np.bytes_(b"\xff\xfe")],
    "strs": [np.array([1, 2]), 5.0, np.array([["a", "b"], ["c", "d"]], dtype=h5py.string_dtype()), "empty",
             "compound"],
    "bool": ["yes", 1.5, np.array([True, False]), 1 + 2j, np.int64(2), "empty"],
}


def set_attr(obj, name: str, value) -> None:
    if name in obj.attrs:
        del obj.attrs[name]
    if isinstance(value, str) and value == "empty":
        obj.attrs[name] = h5py.Empty("f8")
    elif isinstance(value, str) and value == "compound":
        obj.attrs.create(name, np.zeros((), dtype=[("a", "f8"), ("b", "i4")]))
    else:
        obj.attrs[name] = value


# What each reader reads: datasets (path, kind), groups, attributes (object, name, kind).
DATASETS = {
    "plan": ["model/A", "model/B", "model/G", "model/u_min", "model/u_max", "model/u_hover", "basis/t_constraints",
             "plan/eta_x", "plan/eta_u", "plan/eta_v", "plan/x_b", "plan/t", "plan/x", "plan/u", "desired/t",
             "desired/x", "desired/weight"],
    "flight": ["t", "x", "u", "u_commanded", "x_ref", "u_ref", "x_true", "timing/solve_s", "timing/iterations",
               "timing/step_s", "timing/deadline_miss", "converged", "model/A", "model/u_hover"],
    "learned": ["model/G", "kf/v_mean", "kf/v_var", "eta_v"],
}
GROUPS = {"plan": ["model", "basis", "plan", "desired", "plan/stats"], "flight": ["timing", "model"],
          "learned": ["model", "kf"]}
ATTRS = {
    "plan": [("/", "schema", "str"), ("/", "schema_version", "int"), ("/", "config", "str"), ("basis", "s", "int"),
             ("basis", "lambda", "float"), ("basis", "t_constraints_rule", "str"), ("plan", "T", "float"),
             ("plan", "N_pred", "int"), ("plan", "Ts", "float"), ("model", "state_names", "strs"),
             ("model", "input_names", "strs"), ("model", "state_units", "strs"), ("model", "name", "str"),
             ("plan/stats", "dynamics_residual", "float"), ("plan/stats", "t_task_start", "float"),
             ("plan/stats", "learned", "bool"), ("plan/stats", "intervals_with_active_box", "int")],
    "flight": [("/", "schema", "str"), ("/", "config", "str"), ("/", "plan_sha256", "str"), ("/", "status", "str"),
               ("/", "status_reason", "str"), ("/", "seed", "int"), ("/", "trial", "int"),
               ("model", "input_units", "strs")],
    "learned": [("/", "schema_version", "int"), ("/", "trial", "int"), ("/", "T_v", "float"), ("/", "r", "float"),
                ("/", "s", "int"), ("/", "lambda", "float"), ("/", "Ts", "float"), ("/", "flight_sha256", "str"),
                ("/", "model_fingerprint", "str"), ("/", "trajectory_key", "str"), ("/", "config", "str")],
}
DATASET_KINDS = {"timing/iterations": "int", "timing/deadline_miss": "bool", "converged": "bool"}
WRONG_DTYPES = {"float": ["string", "bytes", "compound", "complex", "bool", "array", "vlen", "reference"],
                "int": ["string", "compound", "float", "complex", "vlen", "reference"],
                "bool": ["string", "compound", "float", "complex", "vlen", "reference"]}


def mutation(base: dict, kind: str, draw) -> tuple:
    """(what, target, field named in the error, function mutating an open file)."""
    what = draw(st.sampled_from(["external_link", "soft_link", "dangling_link", "external_file", "external_fifo",
                                 "virtual", "huge", "dtype", "attr", "group_external", "group_soft"]))
    if what == "attr":
        obj, name, akind = draw(st.sampled_from(ATTRS[kind]))
        value = draw(st.sampled_from(ATTR_VALUES[akind]))
        return what, f"{obj}@{name}", f"{name!r}", lambda f: set_attr(f[obj], name, value)
    if what.startswith("group"):
        g = draw(st.sampled_from(GROUPS[kind]))
        if what == "group_external":
            return what, g, f"{g!r}", lambda f: _replace(f, g, external_link(base, kind))
        return what, g, f"{g!r}", lambda f: make_soft(f, g, dangling=False)
    target = draw(st.sampled_from(DATASETS[kind]))
    field = f"{target!r}"
    if what == "external_link":
        return what, target, field, lambda f: _replace(f, target, external_link(base, kind))
    if what in ("soft_link", "dangling_link"):
        return what, target, field, lambda f: make_soft(f, target, dangling=what == "dangling_link")
    if what == "external_file":
        return what, target, field, lambda f: make_external_storage(f, target, base["raw"])
    if what == "external_fifo":
        return what, target, field, lambda f: make_external_storage(f, target, base["fifo"])
    if what == "virtual":
        return what, target, field, lambda f: make_virtual(f, target, base["secret"], kind)
    if what == "huge":
        how = draw(st.sampled_from(["contiguous", "gzip", "fill"]))
        return f"huge/{how}", target, field, lambda f: make_huge(f, target, how)
    dt = draw(st.sampled_from(WRONG_DTYPES[DATASET_KINDS.get(target, "float")]))
    return f"dtype/{dt}", target, field, lambda f: make_wrong_dtype(f, target, dt)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_hostile_artifacts_are_refused_by_every_reader(base, tmp_path, data):
    kind = data.draw(st.sampled_from(["plan", "flight", "learned"]))
    what, target, field, mutate = mutation(base, kind, data.draw)
    p = tmp_path / f"hostile_{kind}.h5"
    _copy(base, kind, p)
    with h5py.File(p, "a") as f:
        mutate(f)
    assert os.path.getsize(p) < 2 * 2**20  # tiny files, whatever they declare
    for reader in READERS[kind] + [_describe, art.schema_of]:
        if reader is art.schema_of and target != "/@schema":
            continue  # schema_of reads only the schema attribute
        with fifo_unblocker(base["fifo"]), bounded_memory():
            _refused(reader, p, field)


# ----------------------------------------------------------------------------- explicit instances


@pytest.mark.parametrize("kind,target", [("flight", "t"), ("flight", "x"), ("plan", "plan/eta_x"),
                                         ("learned", "kf/v_mean")])
def test_local_file_bytes_never_reach_an_artifact(base, tmp_path, kind, target):
    """External raw storage on a local file: h5py would return the file's bytes as data."""
    p = _copy(base, kind, tmp_path / "x.h5")
    with h5py.File(p, "a") as f:
        make_external_storage(f, target, base["raw"])
    with h5py.File(p, "r") as f:  # what a plain reader gets
        assert b"SECRET" in f[target][()].tobytes()
    msg = _refused(READERS[kind][0], p, f"{target!r}")
    assert "external" in msg


@pytest.mark.parametrize("kind,target", [("flight", "t"), ("plan", "desired/x"), ("learned", "eta_v")])
def test_links_to_other_files_are_not_followed(base, tmp_path, kind, target):
    p = _copy(base, kind, tmp_path / "x.h5")
    with h5py.File(p, "a") as f:
        _replace(f, target, external_link(base, kind))
    assert "external link" in _refused(READERS[kind][0], p, f"{target!r}")
    p2 = _copy(base, kind, tmp_path / "y.h5")
    with h5py.File(p2, "a") as f:
        make_virtual(f, target, base["secret"], kind)
    assert "virtual" in _refused(READERS[kind][0], p2, f"{target!r}")


def _lmpc(*args, timeout=60) -> subprocess.CompletedProcess:
    return subprocess.run([str(LMPC), *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT)


def _one_line(r: subprocess.CompletedProcess, code: int = 2) -> str:
    assert r.returncode == code, (r.stdout, r.stderr)
    lines = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    return lines[0]


def test_a_fifo_does_not_hang_lmpc_info(base, tmp_path):
    """External storage on a FIFO, and the artifact itself a FIFO: `lmpc info` returns at
    once with exit code 2 (a subprocess, with a timeout: a hang fails the test)."""
    p = _copy(base, "flight", tmp_path / "fifo_backed.h5")
    with h5py.File(p, "a") as f:
        make_external_storage(f, "t", base["fifo"])
    with fifo_unblocker(base["fifo"], after=30.0):
        msg = _one_line(_lmpc("info", p, timeout=30))
    assert str(p) in msg and "'t'" in msg
    with fifo_unblocker(base["fifo"], after=30.0):
        msg = _one_line(_lmpc("info", base["fifo"], timeout=30))
    assert "FIFO" in msg


@pytest.mark.parametrize("how", ["contiguous", "gzip", "fill"])
@pytest.mark.parametrize("kind,target", [("flight", "t"), ("flight", "x"), ("plan", "plan/t"),
                                         ("learned", "kf/v_var")])
def test_huge_declared_datasets_are_refused_before_reading(base, tmp_path, how, kind, target):
    """A small file declaring 16 GiB or more: refused from its header, in bounded memory."""
    p = _copy(base, kind, tmp_path / "huge.h5")
    with h5py.File(p, "a") as f:
        make_huge(f, target, how)
    assert os.path.getsize(p) < 2**20
    with bounded_memory(20 * 2**20):
        within(30.0, _refused, READERS[kind][0], p, f"{target!r}")


def test_unwritten_data_is_refused_even_when_small(base, tmp_path):
    p = _copy(base, "flight", tmp_path / "unwritten.h5")
    with h5py.File(p, "a") as f:
        del f["timing/step_s"]
        f.create_dataset("timing/step_s", shape=(K,), dtype="f8")  # declared, never written
    assert "never written" in _refused(art.read_flight, p, "'timing/step_s'")


def test_the_total_read_from_a_file_is_bounded(base, tmp_path, monkeypatch):
    p = _copy(base, "flight", tmp_path / "x.h5")
    monkeypatch.setattr(art, "MAX_READ_BYTES", 1000)  # the tiny flight holds ~2.6 kB of data
    assert "in all" in _refused(art.read_flight, p)


def test_a_filter_plugin_is_not_loaded(base, tmp_path):
    p = _copy(base, "plan", tmp_path / "x.h5")
    with h5py.File(p, "a") as f:
        x = f["plan/x"][()]
        del f["plan/x"]
        f.create_dataset("plan/x", data=x, chunks=True, compression="lzf")  # built in: fine
    art.read_plan(p)
    with h5py.File(p, "a") as f:
        dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
        dcpl.set_chunk((4, 2))
        dcpl.set_filter(32001, h5py.h5z.FLAG_OPTIONAL)  # blosc: a plugin, optional so HDF5 writes it
        del f["plan/x"]
        h5py.h5d.create(f.id, b"plan/x", h5py.h5t.IEEE_F64LE, h5py.h5s.create_simple(x.shape), dcpl=dcpl)
        f["plan/x"][...] = x
    assert "filter 32001" in _refused(art.read_plan, p, "'plan/x'")


@pytest.mark.parametrize("obj,name,value,field", [
    ("basis", "s", "five", "'s'"), ("basis", "s", 5.5, "'s'"), ("plan", "T", "abc", "'T'"),
    ("plan", "N_pred", np.array([25, 25]), "'N_pred'"), ("/", "schema_version", "1", "'schema_version'"),
    ("basis", "s", 10**6, "'s'"), ("plan", "Ts", -0.01, "'Ts'"), ("plan", "T", float("nan"), "'T'"),
])
def test_wrong_attributes_are_one_line_errors_of_lmpc_info(base, tmp_path, obj, name, value, field):
    p = _copy(base, "plan", tmp_path / "bad_attr.h5")
    with h5py.File(p, "a") as f:
        set_attr(f[obj], name, value)
    r = runner.invoke(app, ["info", str(p)], catch_exceptions=False)
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "internal error" not in lines[0], r.output
    assert str(p) in lines[0] and field in lines[0]


@pytest.mark.parametrize("kind,obj,name,value", [("flight", "/", "seed", 1.5), ("flight", "/", "trial", "one"),
                                                 ("learned", "/", "s", np.bool_(True)),
                                                 ("learned", "/", "T_v", "1 s")])
def test_wrong_attributes_of_flights_and_estimates(base, tmp_path, kind, obj, name, value):
    p = _copy(base, kind, tmp_path / "bad_attr.h5")
    with h5py.File(p, "a") as f:
        set_attr(f[obj], name, value)
    _refused(READERS[kind][0], p, f"{name!r}")


def test_good_tiny_artifacts_read_back_exactly(base):
    p, fl, lr = art.read_plan(base["plan"]), art.read_flight(base["flight"]), art.read_learned(base["learned"])
    assert p.s == S and p.N == N and p.t.size == K and p.model.fingerprint() == MODEL.fingerprint()
    assert p.stats["learned"] is False and p.stats["rms_fit_states"] == "x1,x2" and p.stats["rms_fit"].shape == (2,)
    assert fl.seed == 7 and fl.iterations.dtype == np.int64 and fl.converged.dtype == bool
    assert fl.extra == {"ideal": False, "wall_time_s": 0.1, "link_stats": "{}"}
    assert lr.trajectory_key == "k" * 16 and lr.v_var.shape == (K, 1, 1)
    for path in (base["plan"], base["flight"], base["learned"]):
        r = runner.invoke(app, ["info", str(path)], catch_exceptions=False)
        assert r.exit_code == 0, r.output


# ----------------------------------------------------------------------------- outputs (item 7)


@pytest.fixture
def an_input(tmp_path) -> Path:
    p = tmp_path / "in" / "plan.h5"
    p.parent.mkdir()
    p.write_bytes(b"precious input")
    return p


def test_the_output_may_not_be_an_input(tmp_path, an_input):
    spellings = [an_input, tmp_path / "in" / "." / "plan.h5", tmp_path / "in" / ".." / "in" / "plan.h5"]
    link = tmp_path / "link.h5"
    link.symlink_to(an_input)
    hard = tmp_path / "hard.h5"
    os.link(an_input, hard)
    for out in spellings + [link, hard]:
        with pytest.raises(ArtifactError, match="is also an input") as exc:
            art.check_output(out, inputs=[None, tmp_path / "other.yaml", an_input])
        assert str(out) in str(exc.value) and "\n" not in str(exc.value)
    cwd = os.getcwd()
    try:  # a relative spelling
        os.chdir(an_input.parent)
        with pytest.raises(ArtifactError, match="is also an input"):
            art.check_output("plan.h5", inputs=[an_input])
    finally:
        os.chdir(cwd)
    with pytest.raises(ArtifactError, match="is also an input"):
        art.write_text_atomic(link, "x", inputs=[an_input])
    assert an_input.read_bytes() == b"precious input" and link.is_symlink()


def test_special_files_are_refused_as_outputs(tmp_path):
    fifo = tmp_path / "out.fifo"
    os.mkfifo(fifo)
    cases = {fifo: "FIFO", Path("/dev/null"): "/dev", Path("/proc/self/fd/1"): "/proc", tmp_path: "directory",
             Path("/dev/stdout"): "/dev"}
    for out, what in cases.items():
        with pytest.raises(ArtifactError, match=what) as exc:
            art.check_output(out)
        assert str(out) in str(exc.value)
    link = tmp_path / "to_fifo.h5"
    link.symlink_to(fifo)
    with pytest.raises(ArtifactError, match="FIFO"):
        art.write_plan(link, tiny_plan())
    with pytest.raises(ArtifactError, match="FIFO"):
        art.write_text_atomic(fifo, "text")
    assert fifo.is_fifo() and link.is_symlink()
    assert sorted(q.name for q in tmp_path.iterdir()) == ["out.fifo", "to_fifo.h5"]  # no temporary left
    notdir = tmp_path / "file"
    notdir.write_text("x")
    with pytest.raises(ArtifactError, match="[Nn]ot a directory"):
        art.check_output(notdir / "sub" / "plan.h5")


def test_a_symlink_output_is_written_through(tmp_path):
    target = tmp_path / "real.h5"
    target.write_bytes(b"old")
    link = tmp_path / "link.h5"
    link.symlink_to(target)
    art.write_plan(link, tiny_plan())
    assert link.is_symlink() and art.read_plan(link).N == N and art.read_plan(target).N == N


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_outputs_follow_the_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        art.write_plan(tmp_path / "plan.h5", tiny_plan())
        art.write_text_atomic(tmp_path / "summary.md", "# x\n")
        art.write_learned(tmp_path / "sub" / "learned.h5", tiny_learned())
    finally:
        os.umask(old)
    for name in ("plan.h5", "summary.md", "sub/learned.h5"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o666 & ~umask, name


@pytest.fixture
def cli_inputs(tmp_path, base) -> dict:
    """A config, a plan, a flight and an estimate as inputs of the stages; plus links to them."""
    from tests.helpers import write_config

    d = {"cfg": write_config(tmp_path, CONFIGS / "circle.yaml")}
    for kind in ("plan", "flight", "learned"):
        d[kind] = _copy(base, kind, tmp_path / f"{kind}.h5")
    d["fifo"] = tmp_path / "out.fifo"
    os.mkfifo(d["fifo"])
    d["hard"] = tmp_path / "hard.h5"
    os.link(d["plan"], d["hard"])
    d["soft"] = tmp_path / "soft.yaml"
    d["soft"].symlink_to(d["cfg"])
    d["alias"] = tmp_path / "." / "flight.h5"
    return d


@pytest.mark.parametrize("args", [
    ["generate", "{cfg}", "-o", "{cfg}"], ["generate", "{cfg}", "-o", "{soft}"],
    ["generate", "{cfg}", "-o", "/dev/null"], ["generate", "{cfg}", "-o", "{fifo}"],
    ["generate", "{cfg}", "--disturbance", "{learned}", "-o", "{learned}"],
    ["fly", "{plan}", "-o", "{hard}"], ["fly", "{plan}", "-o", "/proc/self/fd/1"],
    ["fly", "{plan}", "--config", "{cfg}", "-o", "{soft}"],
    ["learn", "{flight}", "-o", "{alias}"], ["learn", "{flight}", "--prior", "{learned}", "-o", "{learned}"],
    ["learn", "{flight}", "-o", "/dev/stdout"],
])
def test_cli_refuses_bad_outputs_before_any_work(cli_inputs, args, monkeypatch):
    import lmpc_cli.artifacts as a

    before = {k: v.read_bytes() for k, v in cli_inputs.items() if k not in ("fifo",)}
    for reader in ("read_plan", "read_flight", "read_learned"):  # work starts with reading the inputs
        monkeypatch.setattr(a, reader, lambda *x, **k: pytest.fail("work started"))
    r = runner.invoke(app, [x.format(**cli_inputs) for x in args], catch_exceptions=False)
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    assert {k: v.read_bytes() for k, v in cli_inputs.items() if k != "fifo"} == before
    assert cli_inputs["fifo"].is_fifo()


@pytest.mark.parametrize("where", ["top", "model"])
def test_a_bomb_in_an_embedded_config_is_refused_quickly(base, tmp_path, where):
    from lmpc_cli.stages import config_of

    p = _copy(base, "plan", tmp_path / "bomb.h5")
    with h5py.File(p, "a") as f:
        f.attrs["config"] = laughs(9, 10, where)
    def load():
        with pytest.raises(LmpcError, match="aliases expand") as exc:
            config_of(p, art.read_plan(p).config_yaml)
        return exc

    with bounded_memory(50 * 2**20):
        exc = within(30.0, load)
    assert str(p) in str(exc.value)


# ----------------------------------------------------------------------------- YAML (item 4)


def laughs(width: int, depth: int, where: str = "top") -> str:
    lines = [f"a0: &a0 [{', '.join(['lol'] * width)}]"]
    for i in range(1, depth):
        lines.append(f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * width)}]")
    if where == "top":
        return "\n".join(lines) + "\n"
    return "name: x\nmodel:\n  kind: linear\n  A:\n" + "".join(f"    {ln}\n" for ln in lines)


@pytest.mark.parametrize("doc", [laughs(9, 10), laughs(10, 9, "model"), laughs(3, 30),
                                 "a: &a {x: 1, y: 2, z: 3}\n" + "".join(f"b{i}: &b{i} [*{'a' if i == 0 else f'b{i - 1}'}, *{'a' if i == 0 else f'b{i - 1}'}]\n" for i in range(40))])
def test_alias_bombs_are_refused_quickly(doc):
    assert len(doc) < 4000

    def load():
        with pytest.raises(ConfigError, match=r"^c\.yaml: YAML at line \d+: aliases expand to more than") as exc:
            safe_yaml.load(doc, "c.yaml")
        return exc

    with bounded_memory(50 * 2**20):
        exc = within(30.0, load)
    assert "\n" not in str(exc.value)


def test_small_aliases_are_fine():
    doc = "base: &b {Ts: 0.01, Q: [1, 2, 3]}\ncontroller:\n  <<: *b\n  Ts: 0.02\nother: [*b, *b]\n"
    assert safe_yaml.load(doc, "c.yaml") == yaml.safe_load(doc)


@pytest.mark.parametrize("doc,line", [("x: " + "[" * 200, 1), ("x: " + "{a: " * 100, 1),
                                      ("x:\n" + "".join("  " * i + "- \n" for i in range(1, 80)), 51),
                                      ("a: &a " + "[" * 30 + "1" + "]" * 30 + "\nb: " + "[" * 30 + "*a" + "]" * 30, 2)])
def test_deep_nesting_is_refused(doc, line):
    with pytest.raises(ConfigError, match=rf"^c\.yaml: YAML at line {line}: nesting deeper than 50"):
        safe_yaml.load(doc, "c.yaml")


@pytest.mark.parametrize("doc,tag", [("x: !!set {a, b}", "!!set"), ("x: !!binary aGVsbG8=", "!!binary"),
                                     ("x: !!timestamp 2001-12-14", "!!timestamp"), ("x: !!omap [a: 1]", "!!omap"),
                                     ("x: !!pairs [a: 1]", "!!pairs"), ("x: !!python/tuple [1]", "!!python/tuple"),
                                     ("x:\n  y: !local 3", "!local")])
def test_non_plain_tags_are_refused(doc, tag):
    with pytest.raises(ConfigError, match=r"^c\.yaml: YAML at line \d: tag .* is not allowed: a config holds "
                                          "only mappings, lists, strings") as exc:
        safe_yaml.load(doc, "c.yaml")
    assert tag in str(exc.value)


@pytest.mark.parametrize("doc,match", [("x: &a [1, *a]", "recursive"), ("a: 1\nb: 2\na: 3", "line 3: duplicate key 'a'"),
                                       ("n: " + "9" * 5000, "cannot read the value"),
                                       ("[1, 2", "syntax error"), ("x: *nope", "syntax error"),
                                       ("a: 1\nb: \x1f", "line 2: unacceptable character #x001f")])
def test_other_refusals_name_the_source_and_line(doc, match):
    with pytest.raises(ConfigError, match=match) as exc:
        safe_yaml.load(doc, "c.yaml")
    assert str(exc.value).startswith("c.yaml: YAML") and "\n" not in str(exc.value)


def test_dates_stay_strings():
    assert safe_yaml.load("name: 2024-01-01\nwhen: 2001-12-14t21:59:43.10-05:00\neq: =", "c") == \
        {"name": "2024-01-01", "when": "2001-12-14t21:59:43.10-05:00", "eq": "="}


def test_the_configs_load_as_before(base):
    """Every YAML file of the repository, and a resolved config as embedded in artifacts,
    loads exactly as yaml.safe_load loads it."""
    files = sorted(CONFIGS.rglob("*.yaml")) + sorted((ROOT / "tests").rglob("*.yaml"))
    assert files
    for p in files:
        text = p.read_text()
        assert safe_yaml.load(text, str(p)) == yaml.safe_load(text), p
    from lmpc_cli.config import load_config

    text = load_config(CONFIGS / "circle.yaml").to_yaml()
    assert safe_yaml.load(text, "embedded") == yaml.safe_load(text)


@settings(max_examples=40, deadline=None)
@given(width=st.integers(1, 12), depth=st.integers(1, 12))
def test_alias_budget_property(width, depth):
    """A document of aliases loads iff its expansion fits the budget, and returns (the largest
    ones expand to 12**12 nodes: a budget not kept is a hang, caught by a 30 s guard)."""
    doc = laughs(width, depth)
    size = [1 + width]  # nodes of a_i expanded: the list and what it holds
    for _ in range(1, depth):
        size.append(1 + width * size[-1])
    added = sum(width * size[i - 1] for i in range(1, depth))  # each *a_(i-1) in a_i adds a copy
    def load():
        try:
            return safe_yaml.load(doc, "c.yaml"), None
        except ConfigError as exc:
            return None, exc

    out, exc = within(30.0, load)
    if exc is not None:
        assert "aliases expand" in str(exc) and added > safe_yaml.MAX_ALIAS_NODES
    else:
        assert out == yaml.safe_load(doc) and added <= safe_yaml.MAX_ALIAS_NODES


def _touched(base: type, method: str):
    """A subclass of ``base`` whose ``method`` (``__iter__`` or ``items``) counts the items it
    yields in ``count[0]``: what anything iterating over it looked at."""

    def counted(self):
        for v in getattr(base, method)(self):
            self.count[0] += 1
            yield v

    def init(self, items, count):
        base.__init__(self, items)
        self.count = count

    return type(f"_Touched{base.__name__}", (base,), {"__init__": init, method: counted})


_Touched = _touched(list, "__iter__")
_TouchedDict = _touched(dict, "items")


def test_brief_is_bounded():
    """brief's work is bounded by its limit, not by the value: it returns on values whose full
    text would take hours (a 30 s hang guard each) and, counted deterministically, looks at no
    more items of a container than the limit needs."""
    bomb = yaml.safe_load(laughs(9, 10))  # plain PyYAML: 9**10 leaves through shared lists
    cyclic: list = []
    cyclic.append(cyclic)
    for value in (bomb, 10 ** 20000, "x\n" * 10 ** 6, np.zeros(10 ** 7), cyclic, {i: [i] * 10 for i in range(10 ** 5)},
                  b"\xff" * 10 ** 6, object()):
        text = within(30.0, safe_yaml.brief, value, 80)
        assert len(text) <= 80 and "\n" not in text
    count = [0]
    leaf = _Touched(range(10 ** 5), count)
    nested = _Touched([leaf] * 10 ** 3, count)  # 10**8 leaves, shared
    assert len(safe_yaml.brief(nested, 80)) <= 80 and 0 < count[0] <= 80
    count[0] = 0
    wide = _TouchedDict({i: _Touched([i] * 10, count) for i in range(10 ** 4)}, count)
    assert len(safe_yaml.brief(wide, 80)) <= 80 and 0 < count[0] <= 80
    assert safe_yaml.brief([1, "a", None, 2.5]) == "[1, 'a', None, 2.5]"
    assert safe_yaml.brief({"a": (1, 2)}) == "{'a': (1, 2)}"


def _has_date(x) -> bool:
    import datetime

    if isinstance(x, (datetime.date, datetime.datetime)):
        return True
    if isinstance(x, dict):
        return any(_has_date(k) or _has_date(v) for k, v in x.items())
    return isinstance(x, list) and any(_has_date(v) for v in x)


@settings(max_examples=200, deadline=None)
@given(text=st.text(alphabet="[]{}:,&*!-?<= \n'\"ab01.#|>%@", max_size=60))
def test_random_yaml_loads_as_pyyaml_or_is_a_config_error(text):
    try:
        got = safe_yaml.load(text, "c.yaml")
    except ConfigError as exc:
        assert str(exc).startswith("c.yaml: ") and "\n" not in str(exc)
        return
    try:
        expected = yaml.safe_load(text)
    except (yaml.YAMLError, RecursionError, ValueError):
        return  # PyYAML fails where this loader reads plain strings (`=`, dates)
    if not _has_date(expected):
        assert repr(got) == repr(expected)


def test_other_hdf5_files_get_the_same_refusals(base, tmp_path):
    """open_hdf5/read_dataset, for HDF5 inputs that are not artifacts (a trajectory file)."""
    p = tmp_path / "path.h5"
    with h5py.File(p, "w") as f:
        f["t"] = np.linspace(0, 1, 11)
        f["x"] = h5py.ExternalLink(str(base["secret"]), "/flight/x")
        f.create_dataset("y", shape=(11,), dtype="f8", external=[(str(base["raw"]), 0, 88)])
        f["name"] = np.array(["a"] * 11, dtype=h5py.string_dtype())
    with art.open_hdf5(p) as f:
        assert sorted(art.dataset_names(f, p)) == ["name", "t", "x", "y"]
        np.testing.assert_array_equal(art.read_dataset(f, "t", p, (None,)), np.linspace(0, 1, 11))
        assert art.read_dataset(f, "z", p, required=False) is None
        for name, what in (("x", "external link"), ("y", "external files"), ("name", "holds strings")):
            with pytest.raises(ArtifactError, match=what):
                art.read_dataset(f, name, p, (11,))
    with pytest.raises(ArtifactError, match="FIFO"):
        with art.open_hdf5(base["fifo"]):
            pass
