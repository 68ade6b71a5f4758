"""The HDF5 contract between the stages (../shared/ARTIFACTS.md, schema version 1).

Three schemas: ``lmpc.plan`` (``lmpc generate``), ``lmpc.flight``
(``lmpc fly``) and ``lmpc.learned`` (``lmpc learn``). Every file carries the
root attributes ``schema``, ``schema_version``, ``lmpc_version``, ``config``
(the resolved configuration as YAML) and ``created`` (ISO 8601), and units as
dataset attributes. Files are written atomically: to a temporary file in the
target's directory, flushed, then renamed over the target, so a crash, a kill
or Ctrl-C never leaves a partial file under the real name.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import hashlib
import os
import tempfile
from pathlib import Path
from typing import Any, Iterator

import h5py
import numpy as np

from . import __version__
from .errors import ArtifactError
from .models import LinearModel, make_model

SCHEMA_VERSION = 1
PLAN, FLIGHT, LEARNED = "lmpc.plan", "lmpc.flight", "lmpc.learned"


# ----------------------------------------------------------------------------- writing


@contextlib.contextmanager
def atomic_h5(path: str | Path, schema: str, config_yaml: str) -> Iterator[h5py.File]:
    """Open a temporary HDF5 file next to ``path``; rename it to ``path`` on success.

    On any exception (including KeyboardInterrupt) the temporary file is
    removed and an existing file at ``path`` is left untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["schema"] = schema
            f.attrs["schema_version"] = SCHEMA_VERSION
            f.attrs["lmpc_version"] = __version__
            f.attrs["config"] = config_yaml
            f.attrs["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
            yield f
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write a text file (a summary, a table) atomically: temporary file, then rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _ds(group: h5py.Group, name: str, data: Any, unit: str | None = None, **attrs: Any) -> h5py.Dataset:
    d = group.create_dataset(name, data=np.asarray(data))
    if unit is not None:
        d.attrs["unit"] = unit
    for k, v in attrs.items():
        d.attrs[k] = v
    return d


def sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes (identifies the plan flown, the flight learned from)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _write_model(f: h5py.File, model: LinearModel) -> None:
    g = f.create_group("model")
    _ds(g, "A", model.A, "1/s")
    _ds(g, "B", model.B)
    _ds(g, "G", model.G)
    _ds(g, "u_min", model.u_min, ",".join(model.input_units))
    _ds(g, "u_max", model.u_max, ",".join(model.input_units))
    _ds(g, "u_hover", model.u_hover, ",".join(model.input_units))
    g.attrs["state_names"] = list(model.state_names)
    g.attrs["input_names"] = list(model.input_names)
    g.attrs["state_units"] = list(model.state_units)
    g.attrs["input_units"] = list(model.input_units)
    g.attrs["name"] = model.name
    g.attrs["fingerprint"] = model.fingerprint()


def _read_model(f: h5py.File, path: Path) -> LinearModel:
    g = _group(f, "model", path)
    try:
        return make_model(
            g["A"][()], g["B"][()], g["u_min"][()], g["u_max"][()], G=g["G"][()], u_hover=g["u_hover"][()],
            state_names=_strs(g.attrs["state_names"]), input_names=_strs(g.attrs["input_names"]),
            state_units=_strs(g.attrs.get("state_units")) if "state_units" in g.attrs else None,
            input_units=_strs(g.attrs.get("input_units")) if "input_units" in g.attrs else None,
            name=str(g.attrs.get("name", "linear")), where=f"{path}: model")
    except KeyError as exc:
        raise ArtifactError(f"{path}: model is missing {exc.args[0]!r}") from None


def _strs(value: Any) -> list[str] | None:
    if value is None:
        return None
    return [v.decode() if isinstance(v, bytes) else str(v) for v in np.atleast_1d(value)]


# ----------------------------------------------------------------------------- reading


def schema_of(path: str | Path) -> str:
    """The schema of an lmpc artifact (``lmpc.plan``, ...).

    Raises :class:`ArtifactError` for a missing, unreadable (truncated, not
    HDF5) or foreign file (no lmpc schema attribute).
    """
    path = Path(path)
    if not path.exists():
        raise ArtifactError(f"{path}: file not found")
    if path.is_dir():
        raise ArtifactError(f"{path}: is a directory, expected an HDF5 file")
    try:
        with h5py.File(path, "r") as f:
            found = f.attrs.get("schema")
    except OSError:
        raise ArtifactError(f"{path}: not a readable HDF5 file (truncated or not HDF5)") from None
    if isinstance(found, bytes):
        found = found.decode()
    if found is None or not str(found).startswith("lmpc."):
        raise ArtifactError(f"{path}: not an lmpc artifact (no lmpc schema attribute)")
    return str(found)


def open_artifact(path: str | Path, schema: str) -> h5py.File:
    """Open an artifact for reading after checking it is one of ours, of ``schema``.

    Raises :class:`ArtifactError` naming the problem: missing, not HDF5 or
    truncated, foreign (no lmpc schema), another schema, or a newer version.
    """
    path = Path(path)
    found = schema_of(path)  # missing, unreadable or foreign files
    if found != schema:
        raise ArtifactError(f"{path}: is an {found} file, expected {schema}")
    f = h5py.File(path, "r")
    try:
        version = int(f.attrs.get("schema_version", -1))
        if version > SCHEMA_VERSION:
            raise ArtifactError(f"{path}: schema version {version} is newer than this lmpc "
                                f"({__version__}) reads (version {SCHEMA_VERSION}); upgrade lmpc")
        if version < 1:
            raise ArtifactError(f"{path}: invalid schema_version {version}")
    except BaseException:
        f.close()
        raise
    return f


def _group(f: h5py.File, name: str, path: Path) -> h5py.Group:
    if name not in f or not isinstance(f[name], h5py.Group):
        raise ArtifactError(f"{path}: missing group {name!r}")
    return f[name]


def _get(f: h5py.Group, name: str, path: Path, shape: tuple | None = None) -> np.ndarray:
    """Dataset ``name`` of group ``f``, checked against ``shape`` (None: any size).

    Errors name the dataset by its path in the file (``desired/x``)."""
    full = f"{f.name.rstrip('/')}/{name}".lstrip("/")
    if name not in f:
        raise ArtifactError(f"{path}: missing dataset {full!r}")
    try:
        arr = f[name][()]
    except (OSError, KeyError, TypeError):
        raise ArtifactError(f"{path}: dataset {full!r} is unreadable (truncated file?)") from None
    arr = np.asarray(arr)
    if shape is not None:
        ok = arr.ndim == len(shape) and all(e is None or e == a for e, a in zip(shape, arr.shape))
        if not ok:
            want = ", ".join("*" if e is None else str(e) for e in shape)
            raise ArtifactError(f"{path}: dataset {full!r} has shape {arr.shape}, expected ({want})")
    return arr


def _attr(obj: h5py.HLObject, name: str, path: Path) -> Any:
    if name not in obj.attrs:
        raise ArtifactError(f"{path}: missing attribute {name!r} on {obj.name}")
    v = obj.attrs[name]
    return v.decode() if isinstance(v, bytes) else v


# ----------------------------------------------------------------------------- plan


@dataclasses.dataclass(frozen=True)
class Plan:
    """The content of an ``lmpc.plan`` file (see ../shared/ARTIFACTS.md).

    eta_x (N, n s), eta_u (N, m s), eta_v (N, nv s), x_b (N, n): per interval;
    t (K,), x (K, n), u (K, m): the plan sampled every Ts;
    desired_t (K,), desired_x (K, n) with NaN where unspecified;
    desired_weight (n,): diagonal of Q-bar.
    """

    model: LinearModel
    s: int
    lam: float
    t_constraints: np.ndarray
    t_constraints_rule: str
    T: float
    N_pred: int
    Ts: float
    eta_x: np.ndarray
    eta_u: np.ndarray
    eta_v: np.ndarray
    x_b: np.ndarray
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    desired_t: np.ndarray
    desired_x: np.ndarray
    desired_weight: np.ndarray
    config_yaml: str
    stats: dict = dataclasses.field(default_factory=dict)

    @property
    def N(self) -> int:
        return self.eta_x.shape[0]


def write_plan(path: str | Path, plan: Plan) -> None:
    """Write an ``lmpc.plan`` file atomically."""
    with atomic_h5(path, PLAN, plan.config_yaml) as f:
        _write_model(f, plan.model)
        g = f.create_group("basis")
        g.attrs["s"] = plan.s
        g.attrs["lambda"] = plan.lam
        g.attrs["t_constraints_rule"] = plan.t_constraints_rule
        _ds(g, "t_constraints", plan.t_constraints, "s")
        g = f.create_group("plan")
        g.attrs["T"] = plan.T
        g.attrs["N_pred"] = plan.N_pred
        g.attrs["Ts"] = plan.Ts
        _ds(g, "eta_x", plan.eta_x, description="eta_x,ref,j of (19), state-major per (1)")
        _ds(g, "eta_u", plan.eta_u, description="eta_u,ref,j of (19)")
        _ds(g, "eta_v", plan.eta_v, description="disturbance coefficients of (40) at each interval's start")
        _ds(g, "x_b", plan.x_b, ",".join(plan.model.state_units))
        _ds(g, "t", plan.t, "s")
        _ds(g, "x", plan.x, ",".join(plan.model.state_units))
        _ds(g, "u", plan.u, ",".join(plan.model.input_units), description="deviation from hover")
        st = g.create_group("stats")
        for k, v in plan.stats.items():
            st.attrs[k] = v
        g = f.create_group("desired")
        _ds(g, "t", plan.desired_t, "s")
        _ds(g, "x", plan.desired_x, ",".join(plan.model.state_units), description="NaN: not specified")
        _ds(g, "weight", plan.desired_weight, description="diagonal of Q-bar")


def read_plan(path: str | Path) -> Plan:
    """Read and check an ``lmpc.plan`` file (shapes, finiteness, dynamics)."""
    path = Path(path)
    with open_artifact(path, PLAN) as f:
        model = _read_model(f, path)
        n, m, nv = model.n, model.m, model.nv
        b = _group(f, "basis", path)
        s = int(_attr(b, "s", path))
        lam = float(_attr(b, "lambda", path))
        t_c = _get(b, "t_constraints", path, (None,)).astype(float)
        rule = str(b.attrs.get("t_constraints_rule", "explicit"))
        p = _group(f, "plan", path)
        T, N_pred, Ts = float(_attr(p, "T", path)), int(_attr(p, "N_pred", path)), float(_attr(p, "Ts", path))
        eta_x = _get(p, "eta_x", path, (None, n * s)).astype(float)
        N = eta_x.shape[0]
        eta_u = _get(p, "eta_u", path, (N, m * s)).astype(float)
        eta_v = _get(p, "eta_v", path, (N, nv * s)).astype(float)
        x_b = _get(p, "x_b", path, (N, n)).astype(float)
        t = _get(p, "t", path, (None,)).astype(float)
        K = t.size
        x = _get(p, "x", path, (K, n)).astype(float)
        u = _get(p, "u", path, (K, m)).astype(float)
        stats = dict(p["stats"].attrs) if "stats" in p else {}
        d = _group(f, "desired", path)
        dt_ = _get(d, "t", path, (None,)).astype(float)
        dx = _get(d, "x", path, (dt_.size, n)).astype(float)
        dw = _get(d, "weight", path, (n,)).astype(float)
        config_yaml = str(_attr(f, "config", path))
    for name, arr in (("plan/eta_x", eta_x), ("plan/eta_u", eta_u), ("plan/eta_v", eta_v),
                      ("plan/x_b", x_b), ("plan/x", x), ("plan/u", u)):
        if not np.all(np.isfinite(arr)):
            raise ArtifactError(f"{path}: {name} contains NaN or infinite values")
    if N < 1 or K < 2 or not (T > 0 and Ts > 0 and s >= 1 and lam > 0):
        raise ArtifactError(f"{path}: plan attributes are inconsistent (N={N}, K={K}, T={T}, Ts={Ts})")
    return Plan(model, s, lam, t_c, rule, T, N_pred, Ts, eta_x, eta_u, eta_v, x_b, t, x, u, dt_, dx, dw,
                config_yaml, stats)


# ----------------------------------------------------------------------------- flight


@dataclasses.dataclass
class Flight:
    """The content of an ``lmpc.flight`` file (see ../shared/ARTIFACTS.md)."""

    plan_sha256: str
    plant: str
    controller: str
    solver: str
    seed: int
    trial: int
    status: str
    status_reason: str
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray
    x_true: np.ndarray | None
    solve_s: np.ndarray
    iterations: np.ndarray
    step_s: np.ndarray
    deadline_miss: np.ndarray
    converged: np.ndarray
    config_yaml: str
    model: LinearModel | None = None
    extra: dict = dataclasses.field(default_factory=dict)

    @property
    def n_nonconverged(self) -> int:
        return int(np.sum(~self.converged))

    @property
    def x_flown(self) -> np.ndarray:
        """(K, n) the states flown: ``x_true`` when recorded (simulated plants), else the estimate ``x``."""
        return self.x_true if self.x_true is not None else self.x


def write_flight(path: str | Path, fl: Flight, model: LinearModel) -> None:
    """Write an ``lmpc.flight`` file atomically."""
    with atomic_h5(path, FLIGHT, fl.config_yaml) as f:
        for k in ("plan_sha256", "plant", "controller", "solver", "status", "status_reason"):
            f.attrs[k] = str(getattr(fl, k))
        f.attrs["seed"] = int(fl.seed)
        f.attrs["trial"] = int(fl.trial)
        f.attrs["n_nonconverged"] = fl.n_nonconverged
        for k, v in fl.extra.items():
            f.attrs[k] = v
        units_x = ",".join(model.state_units)
        units_u = ",".join(model.input_units)
        _ds(f, "t", fl.t, "s")
        _ds(f, "x", fl.x, units_x, description="state estimate used by the controller (absolute)")
        _ds(f, "u", fl.u, units_u, description="input deviation from hover applied")
        _ds(f, "x_ref", fl.x_ref, units_x)
        _ds(f, "u_ref", fl.u_ref, units_u)
        if fl.x_true is not None:
            _ds(f, "x_true", fl.x_true, units_x, description="true state (simulated plant)")
        _ds(f, "converged", fl.converged.astype(bool))
        g = f.create_group("timing")
        _ds(g, "solve_s", fl.solve_s, "s")
        _ds(g, "iterations", fl.iterations.astype(np.int64))
        _ds(g, "step_s", fl.step_s, "s")
        _ds(g, "deadline_miss", fl.deadline_miss.astype(bool))
        _write_model(f, model)


def read_flight(path: str | Path) -> Flight:
    """Read and check an ``lmpc.flight`` file."""
    path = Path(path)
    with open_artifact(path, FLIGHT) as f:
        attrs = {k: _attr(f, k, path) for k in ("plan_sha256", "plant", "controller", "solver", "status",
                                                 "status_reason", "seed", "trial")}
        t = _get(f, "t", path, (None,)).astype(float)
        K = t.size
        x = _get(f, "x", path, (K, None)).astype(float)
        n = x.shape[1]
        u = _get(f, "u", path, (K, None)).astype(float)
        m = u.shape[1]
        x_ref = _get(f, "x_ref", path, (K, n)).astype(float)
        u_ref = _get(f, "u_ref", path, (K, m)).astype(float)
        x_true = _get(f, "x_true", path, (K, n)).astype(float) if "x_true" in f else None
        g = _group(f, "timing", path)
        solve_s = _get(g, "solve_s", path, (K,)).astype(float)
        iters = _get(g, "iterations", path, (K,)).astype(np.int64)
        step_s = _get(g, "step_s", path, (K,)).astype(float)
        miss = _get(g, "deadline_miss", path, (K,)).astype(bool)
        conv = _get(f, "converged", path, (K,)).astype(bool) if "converged" in f else np.ones(K, bool)
        model = _read_model(f, path) if "model" in f else None
        config_yaml = str(_attr(f, "config", path))
        standard = {"schema", "schema_version", "lmpc_version", "config", "created", "plan_sha256", "plant",
                    "controller", "solver", "status", "status_reason", "seed", "trial", "n_nonconverged"}
        extra = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items() if k not in standard}
    return Flight(str(attrs["plan_sha256"]), str(attrs["plant"]), str(attrs["controller"]),
                  str(attrs["solver"]), int(attrs["seed"]), int(attrs["trial"]), str(attrs["status"]),
                  str(attrs["status_reason"]), t, x, u, x_ref, u_ref, x_true, solve_s, iters, step_s, miss,
                  conv, config_yaml, model, extra)


# ----------------------------------------------------------------------------- learned


@dataclasses.dataclass(frozen=True)
class Learned:
    """The content of an ``lmpc.learned`` file (see ../shared/ARTIFACTS.md)."""

    trial: int
    T_v: float
    r: float
    flight_sha256: str
    G: np.ndarray
    v_mean: np.ndarray
    v_var: np.ndarray
    eta_v: np.ndarray
    s: int
    lam: float
    Ts: float
    model_fingerprint: str
    config_yaml: str
    trajectory_key: str = ""


def write_learned(path: str | Path, lr: Learned) -> None:
    """Write an ``lmpc.learned`` file atomically."""
    with atomic_h5(path, LEARNED, lr.config_yaml) as f:
        f.attrs["trial"] = int(lr.trial)
        f.attrs["T_v"] = float(lr.T_v)
        f.attrs["r"] = float(lr.r)
        f.attrs["flight_sha256"] = lr.flight_sha256
        f.attrs["s"] = int(lr.s)
        f.attrs["lambda"] = float(lr.lam)
        f.attrs["Ts"] = float(lr.Ts)
        f.attrs["model_fingerprint"] = lr.model_fingerprint
        f.attrs["trajectory_key"] = lr.trajectory_key
        g = f.create_group("model")
        _ds(g, "G", lr.G)
        g = f.create_group("kf")
        _ds(g, "v_mean", lr.v_mean, description="posterior mean of v[k], eq. (36)")
        _ds(g, "v_var", lr.v_var, description="posterior covariance of v[k], eq. (35)")
        _ds(f, "eta_v", lr.eta_v, description="fitted coefficients per piece of length T_v, eq. (38)")


def read_learned(path: str | Path) -> Learned:
    """Read and check an ``lmpc.learned`` file."""
    path = Path(path)
    with open_artifact(path, LEARNED) as f:
        trial = int(_attr(f, "trial", path))
        T_v, r = float(_attr(f, "T_v", path)), float(_attr(f, "r", path))
        sha = str(_attr(f, "flight_sha256", path))
        G = _get(_group(f, "model", path), "G", path, (None, None)).astype(float)
        n, nv = G.shape
        kf = _group(f, "kf", path)
        v_mean = _get(kf, "v_mean", path, (None, nv)).astype(float)
        v_var = _get(kf, "v_var", path, (v_mean.shape[0], nv, nv)).astype(float)
        s = int(_attr(f, "s", path))
        eta_v = _get(f, "eta_v", path, (None, nv * s)).astype(float)
        lam, Ts = float(_attr(f, "lambda", path)), float(_attr(f, "Ts", path))
        fp = str(_attr(f, "model_fingerprint", path))
        key = f.attrs.get("trajectory_key", "")
        key = key.decode() if isinstance(key, bytes) else str(key)
        config_yaml = str(_attr(f, "config", path))
    for name, arr in (("kf/v_mean", v_mean), ("kf/v_var", v_var), ("eta_v", eta_v)):
        if not np.all(np.isfinite(arr)):
            raise ArtifactError(f"{path}: {name} contains NaN or infinite values")
    return Learned(trial, T_v, r, sha, G, v_mean, v_var, eta_v, s, lam, Ts, fp, config_yaml, key)
