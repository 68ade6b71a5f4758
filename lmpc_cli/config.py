"""Experiment configuration: loaded once from YAML into typed, frozen objects.

A config file has the sections ``model``, ``basis``, ``controller``,
``generation``, ``trajectory``, ``learning``, ``simulation``, ``safety`` and a
top-level ``seed``; every value not given takes the paper's default (Section
VI-C and Table I). Each section is parsed here, once, into a typed object; the
``model`` and ``simulation`` sections by the vehicle ``model.kind`` names
(:data:`lmpc_cli.vehicles.VEHICLES`), the ``trajectory`` section by
:func:`lmpc_cli.trajectories.trajectory_from_mapping`. The fully resolved configuration (vehicle parameters
inlined, paths absolute) is embedded in every artifact as YAML, and
:func:`load_config_text` reads it back, so a plan carries everything needed to
fly it.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from . import safe_yaml, vehicles
from .artifacts import write_text_atomic
from .errors import ConfigError
from .models import LinearModel, check_laguerre
from .problem import Basis, make_basis
from .safe_yaml import brief
from .solvers import SOLVERS
from .trajectories import Trajectory, trajectory_from_mapping
from .validate import as_array, check_keys, nearest, nonnegative, positive, weight_matrix

#: Largest number of intervals N generated unless the config allows more
#: (``generation.max_intervals``): 20 min of trajectory at the paper's T = 0.05 s, about a
#: minute of generation on a small machine (``benchmarks/generation_time.py``). Each
#: interval is one QP of (19)-(23).
MAX_INTERVALS = 24_000

#: largest config seed: a flight's seed 1000 seed + trial must fit the log's int64 attribute
MAX_SEED = 2**53

#: the online basis by default (README, "Design choices", for the measurements behind it)
ONLINE_S = 12


def online_s_default(plan_s: int) -> int:
    """The online basis by default: :data:`ONLINE_S`, or the plan's s where that is larger."""
    return max(ONLINE_S, int(plan_s))


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Online tracking MPC, eq. (28).

    Ts : controller period, s (the paper: 0.01, 100 Hz)
    Q : (n, n) state weight; R : (m, m) input weight, eq. (28)
    solver : one of :data:`lmpc_cli.solvers.SOLVERS` (default ``gfdg``)
    tol : solver tolerance (see lmpc_cli.solvers.gfdg)
    max_iter : iteration cap per solve
    s : size of the online basis, at least ``basis.s`` (the plan's s, zero-padded
        exactly: lmpc_cli.track.pad_coefficients); default :func:`online_s_default`
    t_constraints : the online problem's constraint instants, as ``basis.t_constraints``
        (default ``gauss-radau``: the applied input u(0) is itself constrained)
    offset_free : estimate a constant disturbance in flight and cancel it (default off:
        the paper's controller; lmpc_cli.estimate.OffsetFree)
    offset_free_gain : gain of that estimate's filter, in (0, 1]: a time constant of
        ~1/gain periods
    """

    Ts: float
    Q: np.ndarray
    R: np.ndarray
    solver: str
    tol: float
    max_iter: int
    s: int = 5
    t_constraints: Any = "gauss-radau"
    offset_free: bool = False
    offset_free_gain: float = 0.05


@dataclasses.dataclass(frozen=True)
class GenerationConfig:
    """Trajectory generation, eqs. (13)-(24).

    T : interval length, s (Table I: 0.05)
    N_pred : prediction window in intervals (Table I: 25)
    Q_bar : (n, n) fit weight (states not specified get zero weight)
    R_bar : (m, m) input-effort weight
    beta : start weighting e^{-2 beta t} of the fit (13), 1/s;
        0 is the paper's unweighted fit (docs/generation.md)
    max_intervals : largest number of intervals N a plan may have (:data:`MAX_INTERVALS`)
    """

    T: float
    N_pred: int
    Q_bar: np.ndarray
    R_bar: np.ndarray
    beta: float
    max_intervals: int = MAX_INTERVALS


@dataclasses.dataclass(frozen=True)
class LearningConfig:
    """Iterative learning, eqs. (33)-(39).

    Q_KF : (nv, nv) trial-to-trial process noise of (33)
    R_KF : (n, n) measurement noise of the equation under (34)
    P0 : (nv, nv) prior covariance of the first trial
    T_v : fit interval length, s (Table I: 1)
    r : regularization of (37) (Table I: 0.1)
    """

    Q_KF: np.ndarray
    R_KF: np.ndarray
    P0: np.ndarray
    T_v: float
    r: float


@dataclasses.dataclass(frozen=True)
class SafetyConfig:
    """Flight safety limits.

    box_min, box_max : (3,) allowed position box, m (absolute)
    max_tilt : largest roll or pitch magnitude, rad
    state_timeout_periods : consecutive ticks of the real-time loop (`udp://`) without a fresh state before aborting
    max_nonconverged : consecutive non-converged solves before aborting
    state_limits : (n,) largest plausible |value| of each state, in the state's units, in the
        model's state order (``safety.state_limits``, a {state name: limit} mapping; defaults:
        :func:`default_state_limits`). A state estimate beyond it aborts the flight before
        any command is computed from it (lmpc_cli.flight.state_fault).
    """

    box_min: np.ndarray
    box_max: np.ndarray
    max_tilt: float
    state_timeout_periods: int
    max_nonconverged: int
    state_limits: np.ndarray | None = None


#: default plausibility limits of the states by name (units of the Flying Platform's states):
#: velocities m/s, attitude rad, body rates rad/s; positions come from the safety box
DEFAULT_STATE_LIMITS = {"vx": 10.0, "vy": 10.0, "vz": 10.0, "roll": math.pi / 2, "pitch": math.pi / 2,
                        "yaw": 100.0, "wx": 30.0, "wy": 30.0, "wz": 30.0}
#: the default limit of a state not named above, in its own units
DEFAULT_STATE_LIMIT = 1e6


def default_state_limits(names: tuple[str, ...], box_min: np.ndarray, box_max: np.ndarray) -> dict[str, float]:
    """{state name: largest plausible |value|} by default: x, y, z the largest magnitude of the
    safety box on that axis (m); velocities 10 m/s, roll and pitch pi/2 rad, yaw 100 rad, body
    rates 30 rad/s (:data:`DEFAULT_STATE_LIMITS`); any other state :data:`DEFAULT_STATE_LIMIT`."""
    out = {}
    for name in names:
        if name in ("x", "y", "z"):
            i = "xyz".index(name)
            out[name] = float(max(abs(box_min[i]), abs(box_max[i])))
        else:
            out[name] = float(DEFAULT_STATE_LIMITS.get(name, DEFAULT_STATE_LIMIT))
    return out


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """Everything an experiment needs, validated.

    vehicle : the vehicle ``model.kind`` names (:data:`lmpc_cli.vehicles.VEHICLES`)
    trajectory : the ``trajectory`` section (:class:`lmpc_cli.trajectories.Trajectory`)
    simulation : the ``simulation`` section, typed by the vehicle (its ``parse_simulation``;
        e.g. :class:`lmpc_cli.vehicles.flying_platform.sim.SimConfig`)
    resolved : every section resolved, as plain Python (:meth:`to_yaml`)
    """

    model: LinearModel
    vehicle: vehicles.Vehicle
    basis: Basis
    controller: ControllerConfig
    generation: GenerationConfig
    learning: LearningConfig
    safety: SafetyConfig
    trajectory: Trajectory
    simulation: Any
    seed: int
    resolved: dict
    source: str
    base_dir: Path | None

    def to_yaml(self) -> str:
        """The fully resolved configuration as YAML text (embedded in artifacts)."""
        return yaml.safe_dump(self.resolved, sort_keys=False)


#: the top-level keys of a config file (docs/config.md documents each key of every section;
#: tests/test_config_reference.py keeps the page and these sets in step)
TOP_LEVEL_KEYS = ("name", "seed", "model", "basis", "controller", "generation", "trajectory", "learning",
                  "simulation", "safety")
#: the keys of the sections parsed here (``model`` and ``simulation``: the vehicle's ``model_keys`` and
#: ``simulation_keys``; ``trajectory``: :data:`lmpc_cli.trajectories.SHAPE_KEYS`)
SECTION_KEYS = {
    "basis": ("s", "lambda", "t_constraints"),
    "controller": ("Ts", "Q", "R", "solver", "tol", "max_iter", "s", "t_constraints", "offset_free",
                   "offset_free_gain"),
    "generation": ("T", "N_pred", "Q_bar", "R_bar", "beta", "max_intervals"),
    "learning": ("Q_KF", "R_KF", "P0", "T_v", "r"),
    "safety": ("box_min", "box_max", "max_tilt", "state_timeout_periods", "max_nonconverged", "state_limits"),
}


def load_config(path: str | Path) -> ExperimentConfig:
    """Read and validate a config file. Errors name the file and the field."""
    path = Path(path)
    text = safe_yaml.read_text(path)
    return load_config_text(text, source=str(path), base_dir=path.resolve().parent)


def load_config_text(text: str, source: str = "<config>", base_dir: Path | None = None) -> ExperimentConfig:
    """Parse YAML text and validate it (see :func:`load_config`)."""
    raw = safe_yaml.load(text, source)  # aliases, depth and tags bounded (lmpc_cli.safe_yaml)
    if raw is None:
        raise ConfigError(f"{source}: file is empty")
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{source}: expected a mapping of sections at the top level")
    try:
        return _build(raw, source, base_dir)
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(source) else f"{source}: {msg}") from None


def _section(raw: Mapping, name: str) -> dict:
    sec = raw.get(name, {})
    if sec is None:
        sec = {}
    if not isinstance(sec, Mapping):
        raise ConfigError(f"{name}: expected a mapping, got {type(sec).__name__}")
    check_keys(sec, SECTION_KEYS[name], name)
    return dict(sec)


def _weights(value: Any, names: tuple[str, ...], where: str, definite: bool) -> np.ndarray:
    """A weight given as a full matrix, a diagonal list, or a {name: weight} mapping."""
    if isinstance(value, Mapping):
        diag = np.zeros(len(names))
        for key, w in value.items():
            if key not in names:
                raise ConfigError(f"{where}: {key!r} is not one of {', '.join(names)}" + nearest(key, names))
            diag[names.index(key)] = nonnegative(w, f"{where}.{key}")
        value = diag
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        value = np.full(len(names), as_array(value, where).item())  # a scalar: that multiple of the identity
    return weight_matrix(value, where, len(names), definite)


def _build(raw: Mapping, source: str, base_dir: Path | None) -> ExperimentConfig:
    check_keys(raw, TOP_LEVEL_KEYS, "", what="section")
    if "model" not in raw:
        raise ConfigError("missing section 'model'")
    vehicle, model, model_resolved = vehicles.model_from_mapping(raw["model"], base_dir=base_dir, where="model")
    n, m, nv = model.n, model.m, model.nv

    bsec = _section(raw, "basis")
    b = make_basis(bsec.get("s", 5), bsec.get("lambda", 5.0), bsec.get("t_constraints", "gauss-laguerre"))
    check_laguerre(model, b.lam, "model.A")

    csec = _section(raw, "controller")
    if vehicle.default_weights is None and ("Q" not in csec or "R" not in csec):
        raise ConfigError("controller: Q and R are required for a user model")
    Q_default, R_default = vehicle.default_weights or (None, None)
    Ts = positive(csec.get("Ts", 0.01), "controller.Ts")
    Q = _weights(csec.get("Q", Q_default), model.state_names, "controller.Q", True)
    R = _weights(csec.get("R", R_default), model.input_names, "controller.R", True)
    solver = csec.get("solver", "gfdg")
    if not isinstance(solver, str) or solver not in SOLVERS:
        names = ", ".join(repr(n) for n in SOLVERS[:-1]) + f" or {SOLVERS[-1]!r}"
        raise ConfigError(f"controller.solver: expected {names}, got {solver!r}")
    tol = positive(csec.get("tol", 1e-6), "controller.tol")
    max_iter = positive(csec.get("max_iter", 2000), "controller.max_iter", integer=True)
    s_on = csec.get("s", online_s_default(b.s))
    online = make_basis(s_on, b.lam, csec.get("t_constraints", "gauss-radau"), where="controller")
    if online.s < b.s:
        raise ConfigError(f"controller.s: the online basis must be at least basis.s = {b.s}, got {online.s}")
    offset_free = csec.get("offset_free", False)
    if not isinstance(offset_free, bool):
        raise ConfigError(f"controller.offset_free: expected true or false, got {offset_free!r}")
    of_gain = positive(csec.get("offset_free_gain", 0.05), "controller.offset_free_gain")
    if of_gain > 1:
        raise ConfigError(f"controller.offset_free_gain: must be in (0, 1], got {of_gain:g}")
    t_c_online = online.rule if online.rule != "explicit" else online.t_c.tolist()
    controller = ControllerConfig(Ts, Q, R, solver, tol, max_iter, online.s, t_c_online, offset_free, of_gain)

    gsec = _section(raw, "generation")
    T = positive(gsec.get("T", 0.05), "generation.T")
    ratio = T / Ts
    if abs(ratio - round(ratio)) > 1e-9 * ratio:
        raise ConfigError(f"generation.T: must be a whole multiple of controller.Ts = {Ts:g}, got {T:g}")
    N_pred = positive(gsec.get("N_pred", 25), "generation.N_pred", integer=True)
    Q_bar = _weights(gsec.get("Q_bar", [1e4] * n), model.state_names, "generation.Q_bar", False)
    R_bar = _weights(gsec.get("R_bar", [1e-4] * m), model.input_names, "generation.R_bar", True)
    beta = nonnegative(gsec.get("beta", 0.0), "generation.beta")
    max_intervals = positive(gsec.get("max_intervals", MAX_INTERVALS), "generation.max_intervals", integer=True)
    generation = GenerationConfig(T, N_pred, Q_bar, R_bar, beta, max_intervals)

    lsec = _section(raw, "learning")
    Q_KF = _weights(lsec.get("Q_KF", [0.1] * nv), tuple(f"v{i + 1}" for i in range(nv)), "learning.Q_KF", False)
    R_KF = _weights(lsec.get("R_KF", [1e-5] * n), model.state_names, "learning.R_KF", True)
    P0 = _weights(lsec.get("P0", [1.0] * nv), tuple(f"v{i + 1}" for i in range(nv)), "learning.P0", True)
    T_v = positive(lsec.get("T_v", 1.0), "learning.T_v")
    r = nonnegative(lsec.get("r", 0.1), "learning.r")
    learning = LearningConfig(Q_KF, R_KF, P0, T_v, r)

    ssec = _section(raw, "safety")
    box_min = as_array(ssec.get("box_min", [-2.0, -2.0, -1.0]), "safety.box_min", (3,))
    box_max = as_array(ssec.get("box_max", [2.0, 2.0, 1.0]), "safety.box_max", (3,))
    if np.any(box_min >= box_max):
        raise ConfigError("safety: box_min must be below box_max in every axis")
    max_tilt = positive(ssec.get("max_tilt", 0.6), "safety.max_tilt")
    timeout = positive(ssec.get("state_timeout_periods", 3), "safety.state_timeout_periods", integer=True)
    max_nc = positive(ssec.get("max_nonconverged", 50), "safety.max_nonconverged", integer=True)
    limits = default_state_limits(model.state_names, box_min, box_max)
    given = ssec.get("state_limits", {})
    if given is None:
        given = {}
    if not isinstance(given, Mapping):
        raise ConfigError(f"safety.state_limits: expected a mapping of state names to limits, got {brief(given)}")
    for key, lim in given.items():
        if not isinstance(key, str) or key not in limits:
            raise ConfigError(f"safety.state_limits: {brief(key)} is not one of {', '.join(model.state_names)}"
                              + nearest(key, model.state_names))
        limits[key] = positive(lim, f"safety.state_limits.{key}")
    safety = SafetyConfig(box_min, box_max, max_tilt, timeout, max_nc,
                          np.array([limits[k] for k in model.state_names]))

    traj = raw.get("trajectory")
    if traj is None:
        raise ConfigError("missing section 'trajectory'")
    if not isinstance(traj, Mapping):
        raise ConfigError("trajectory: expected a mapping")
    traj = dict(traj)
    if traj.get("kind") == "file" and "path" in traj and base_dir is not None:
        p = Path(str(traj["path"]))
        traj["path"] = str(p if p.is_absolute() else (base_dir / p).resolve())
    trajectory = trajectory_from_mapping(traj, base_dir=base_dir)

    sim = raw.get("simulation", {}) or {}
    if not isinstance(sim, Mapping):
        raise ConfigError("simulation: expected a mapping")
    simulation = vehicle.parse_simulation(sim, model)

    seed = raw.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise ConfigError(f"seed: expected an integer from 0 to {MAX_SEED}, got {brief(seed)}")

    resolved = {
        "name": str(raw.get("name", Path(source).stem)),
        "model": model_resolved,
        "basis": {"s": b.s, "lambda": b.lam,
                  "t_constraints": b.rule if b.rule != "explicit" else b.t_c.tolist()},
        "controller": {"Ts": Ts, "Q": Q.tolist(), "R": R.tolist(), "solver": solver, "tol": tol,
                       "max_iter": max_iter, "s": online.s, "t_constraints": t_c_online,
                       "offset_free": offset_free, "offset_free_gain": of_gain},
        "generation": {"T": T, "N_pred": N_pred, "Q_bar": Q_bar.tolist(), "R_bar": R_bar.tolist(),
                       "beta": beta, "max_intervals": max_intervals},
        "trajectory": trajectory.resolved(),
        "learning": {"Q_KF": Q_KF.tolist(), "R_KF": R_KF.tolist(), "P0": P0.tolist(), "T_v": T_v, "r": r},
        "simulation": simulation.resolved(),
        "safety": {"box_min": box_min.tolist(), "box_max": box_max.tolist(), "max_tilt": max_tilt,
                   "state_timeout_periods": timeout, "max_nonconverged": max_nc,
                   "state_limits": limits},
        "seed": seed,
    }
    return ExperimentConfig(model, vehicle, b, controller, generation, learning, safety, trajectory,
                            simulation, seed, resolved, source, base_dir)


def write_config_variant(base: str | Path, out: str | Path, validate: bool = True, **sections: Any) -> Path:
    """Write a copy of config ``base`` with some sections changed, to ``out``.

    Relative paths of the base (the vehicle file, a trajectory file) are made
    absolute so the copy works from any folder. A mapping given for
    ``trajectory`` replaces that section whole; for the other sections it is
    merged into the base's; anything else replaces the section. With
    ``validate`` the copy is loaded once, so errors name the new file, and
    nothing is written when it does not load; the file is written atomically.
    """
    base = Path(base)
    cfg = safe_yaml.load(base.read_text(), str(base))
    model = cfg.get("model", {})
    if isinstance(model, dict) and model.get("vehicle") and not Path(str(model["vehicle"])).is_absolute():
        model["vehicle"] = str((base.parent / model["vehicle"]).resolve())
    traj = cfg.get("trajectory", {}) or {}
    if traj.get("kind") == "file" and not Path(str(traj["path"])).is_absolute():
        traj["path"] = str((base.parent / traj["path"]).resolve())
    for key, value in sections.items():
        if key != "trajectory" and isinstance(value, dict) and isinstance(cfg.get(key), dict):
            cfg[key] = {**cfg[key], **value}
        else:
            cfg[key] = value
    out = Path(out)
    text = yaml.safe_dump(cfg, sort_keys=False)
    if validate:  # before writing: a copy that does not load is never left behind
        load_config_text(text, source=str(out), base_dir=out.resolve().parent)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out, text, inputs=(base,))
    return out
