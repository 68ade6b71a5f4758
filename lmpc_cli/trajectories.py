"""Desired trajectories x_des(t) of Section III, sampled on a time grid.

A desired trajectory is a pair ``(t, x)``: sample times (K,) in s starting at
0, and states (K, n) in the model's state order and units, NaN where a state
is not specified (its weight in Q-bar is then zero, as Section III says).
Between samples the trajectory is linear (that is how the generation
integrals (16) are computed, exactly); after the last sample it is held.

The ``trajectory`` section of a config is validated once, into a :class:`Trajectory`
(:func:`trajectory_from_mapping`, by :mod:`lmpc_cli.config`); :meth:`Trajectory.desired`
samples it for a model's states.

Built-in shapes (they need states named x, y, z, and yaw unless ``specify_yaw: false``):
``circle`` (the paper's experiment: 20 cm diameter in 6 s, counter-clockwise,
starting from the origin), ``figure8``, ``pulse`` (the sinusoidal x-pulse of
Fig. 2), ``step`` (a hover step) and ``file`` (CSV or HDF5 samples of any
subset of the states). Every shape may have a hover ``lead_in`` and
``lead_out`` (s), during which the vehicle is asked to hold its position.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from . import artifacts as art
from .errors import ConfigError, LmpcError
from .validate import check_keys, nearest

#: sample period of the built-in shapes; the generation integrals are exact
#: for the piecewise-linear interpolant, whose error is O(dt^2 |x''|) (~1e-8 m here)
DT_FINE = 1e-3
#: the shortest period of a circle or figure eight: PERIOD_SAMPLES samples of DT_FINE per period
#: (fewer alias the shape into a few points; below 1e-308 s, 2 pi / period overflows to NaN samples)
PERIOD_SAMPLES = 10


@dataclasses.dataclass(frozen=True)
class Desired:
    """A sampled desired trajectory.

    Attributes
    ----------
    t : (K,) sample times, s, strictly increasing, t[0] = 0
    x : (K, n) desired states (NaN where not specified)
    t_task : (2,) start and end of the task proper (without lead-in/out), s
    """

    t: np.ndarray
    x: np.ndarray
    t_task: tuple[float, float]

    @property
    def specified(self) -> np.ndarray:
        """(n,) bool: states given (finite) at every sample."""
        return np.all(np.isfinite(self.x), axis=0)

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def at(self, t: np.ndarray) -> np.ndarray:
        """Linear interpolation at times ``t`` (held beyond the ends): (len(t), n)."""
        t = np.asarray(t, dtype=float)
        out = np.full((t.size, self.x.shape[1]), np.nan)
        for i in np.flatnonzero(self.specified):
            out[:, i] = np.interp(t, self.t, self.x[:, i])
        return out


#: the keys of each trajectory ``kind`` (besides :data:`COMMON_KEYS`); docs/config.md documents each
SHAPE_KEYS = {
    "circle": ("diameter", "period", "revolutions", "direction"),
    "figure8": ("size", "period"),
    "pulse": ("amplitude", "duration", "axis"),
    "step": ("dx", "dy", "dz", "hold"),
    "file": ("path",),
}
#: the keys every trajectory kind accepts
COMMON_KEYS = ("kind", "lead_in", "lead_out", "specify_z", "specify_yaw")


#: most samples a desired trajectory may have (built-in shapes with their leads, at DT_FINE:
#: 3 h; a trajectory file is bounded by its readers). Above, a ConfigError, not an allocation.
MAX_SAMPLES = 10_000_000


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """A validated ``trajectory`` section: what :meth:`desired` samples.

    kind : a built-in shape (``circle``, ``figure8``, ``pulse``, ``step``) or ``file``
    shape : the shape's parameters, validated, with their defaults (s, m, or a word)
    lead_in, lead_out : hover before and after the task, s
    specify_z, specify_yaw : whether z and yaw are given (else NaN: zero weight)
    path : the samples' file (``kind: file``), else None; read by :meth:`desired`
    section : the section as given (a file's path made absolute by the config): the resolved
        YAML written into the artifacts, :meth:`resolved`
    where : the section's name in error messages
    """

    kind: str
    shape: Mapping[str, Any]
    lead_in: float
    lead_out: float
    specify_z: bool
    specify_yaw: bool
    path: Path | None
    section: Mapping[str, Any]
    where: str = "trajectory"

    def resolved(self) -> dict:
        """The section as written into the artifacts."""
        return dict(self.section)

    def desired(self, state_names: tuple[str, ...], source: str | None = None) -> Desired:
        """The desired trajectory sampled for a model's states (a file's samples read now).

        ``source`` (the config file) prefixes every error message, a trajectory file's too.
        """
        return _prefixed(source, lambda: self._desired(state_names))

    def _desired(self, state_names: tuple[str, ...]) -> Desired:
        where = self.where
        if self.path is not None:
            t, x = load_samples(self.path, state_names)
        else:
            needed = ("x", "y", "z", "yaw") if self.specify_yaw else ("x", "y", "z")
            if not set(needed) <= set(state_names):
                raise ConfigError(f"{where}.kind: built-in shape {self.kind!r} needs states named "
                                  f"{', '.join(needed[:-1])} and {needed[-1]}; use kind 'file' for this model")
            t, pos = _shape(self.kind, self.shape)
            x = np.full((t.size, len(state_names)), np.nan)
            names = list(state_names)
            for col, name in enumerate(("x", "y")):
                x[:, names.index(name)] = pos[:, col]
            if self.specify_z:
                x[:, names.index("z")] = pos[:, 2]
            if self.specify_yaw:
                x[:, names.index("yaw")] = 0.0
        _check_samples(float(t[-1] - t[0]) + self.lead_in + self.lead_out, where)
        return with_leads(t, x, self.lead_in, self.lead_out)


def trajectory_from_mapping(cfg: Any, base_dir: Path | None = None, where: str = "trajectory") -> Trajectory:
    """Validate a config's ``trajectory`` section (a file's path relative to ``base_dir``).

    Everything but the samples of a trajectory file (read by :meth:`Trajectory.desired`)
    and the model's state names is checked here.
    """
    if not isinstance(cfg, Mapping):
        raise ConfigError(f"{where}: expected a mapping")
    kind = cfg.get("kind")
    if not isinstance(kind, str) or kind not in SHAPE_KEYS:
        raise ConfigError(f"{where}.kind: expected one of {sorted(SHAPE_KEYS)}, got {kind!r}"
                          + nearest(kind, SHAPE_KEYS))
    check_keys({str(k): None for k in cfg}, COMMON_KEYS + SHAPE_KEYS[kind], where, extra=f" for kind {kind!r}")
    lead_in = _nonneg(cfg.get("lead_in", 0.0), f"{where}.lead_in")
    lead_out = _nonneg(cfg.get("lead_out", 0.0), f"{where}.lead_out")
    specify_z = _flag(cfg.get("specify_z", True), f"{where}.specify_z")
    specify_yaw = _flag(cfg.get("specify_yaw", True), f"{where}.specify_yaw")
    for key, lead in (("lead_in", lead_in), ("lead_out", lead_out)):
        _check_samples(lead, f"{where}.{key}")
    path = None
    shape: dict[str, Any] = {}
    if kind == "file":
        if "path" not in cfg:
            raise ConfigError(f"{where}: missing key 'path'")
        if not isinstance(cfg["path"], str) or not cfg["path"]:
            raise ConfigError(f"{where}.path: expected a file name, got {cfg['path']!r}")
        path = Path(cfg["path"])
        if base_dir is not None and not path.is_absolute():
            path = base_dir / path
    else:
        shape = _shape_params(kind, cfg, where)
        _check_samples(_shape_duration(kind, shape) + lead_in + lead_out, where)
    return Trajectory(kind, shape, lead_in, lead_out, specify_z, specify_yaw, path, dict(cfg), where)


def desired_from_mapping(cfg: Mapping[str, Any], state_names: tuple[str, ...],
                         base_dir: Path | None = None, where: str = "trajectory",
                         source: str | None = None) -> Desired:
    """The desired trajectory of a ``trajectory`` section given as a mapping:
    :func:`trajectory_from_mapping`, then :meth:`Trajectory.desired`.

    ``source`` (the config file) prefixes every error message, a trajectory file's too.
    """
    return _prefixed(source, lambda: trajectory_from_mapping(cfg, base_dir, where).desired(state_names))


def _prefixed(source: str | None, build: Callable[[], Desired]) -> Desired:
    """``build()``, its errors prefixed by ``source`` (once) and raised as ConfigError."""
    if source is None:
        return build()
    try:
        return build()
    except LmpcError as exc:  # a trajectory file's refusals (ArtifactError) too
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(str(source)) else f"{source}: {msg}") from None


def _flag(value: Any, where: str) -> bool:
    """A YAML boolean (true/false); ``"no"``, 0 or 1 are refused, not read as truthy."""
    if not isinstance(value, bool):
        raise ConfigError(f"{where}: expected true or false, got {value!r}")
    return value


def _check_samples(duration: float, where: str) -> None:
    """Refuse a duration (s) that needs more than :data:`MAX_SAMPLES` samples at DT_FINE."""
    if duration / DT_FINE > MAX_SAMPLES:
        raise ConfigError(f"{where}: {duration:g} s of trajectory is more than the {MAX_SAMPLES} samples of "
                          f"{DT_FINE * 1e3:g} ms a desired trajectory may have ({MAX_SAMPLES * DT_FINE:g} s)")


def with_leads(t: np.ndarray, x: np.ndarray, lead_in: float, lead_out: float) -> Desired:
    """Prepend and append hovers at the first/last sample (NaN states stay NaN)."""
    t = np.asarray(t, dtype=float) - float(t[0])
    parts_t, parts_x = [], []
    if lead_in > 0:
        k = max(int(round(lead_in / DT_FINE)), 1)
        parts_t.append(np.linspace(0.0, lead_in, k, endpoint=False))
        parts_x.append(np.repeat(x[:1], k, axis=0))
    parts_t.append(t + lead_in)
    parts_x.append(x)
    if lead_out > 0:
        k = max(int(round(lead_out / DT_FINE)), 1)
        parts_t.append(t[-1] + lead_in + np.linspace(lead_out / k, lead_out, k))
        parts_x.append(np.repeat(x[-1:], k, axis=0))
    return Desired(np.concatenate(parts_t), np.concatenate(parts_x),
                   (float(lead_in), float(lead_in + t[-1])))


def _shape_params(kind: str, cfg: Mapping[str, Any], where: str) -> dict[str, Any]:
    """The validated parameters of a built-in shape, with their defaults; the samples a shape
    needs are checked (:func:`_check_samples`), before any is allocated."""
    if kind == "circle":
        out = {"diameter": _pos(cfg.get("diameter", 0.2), f"{where}.diameter"),
               "period": _period(cfg.get("period", 6.0), f"{where}.period"),
               "revolutions": _pos(cfg.get("revolutions", 1.0), f"{where}.revolutions")}
        direction = cfg.get("direction", "ccw")
        if direction not in ("ccw", "cw"):
            raise ConfigError(f"{where}.direction: expected 'ccw' or 'cw', got {direction!r}")
        out["direction"] = direction
        _check_samples(out["period"] * out["revolutions"], f"{where}.revolutions")
    elif kind == "figure8":
        out = {"size": _pos(cfg.get("size", 0.2), f"{where}.size"),
               "period": _period(cfg.get("period", 8.0), f"{where}.period")}
        _check_samples(out["period"], f"{where}.period")
    elif kind == "pulse":
        out = {"amplitude": _num(cfg.get("amplitude", 0.1), f"{where}.amplitude"),
               "duration": _pos(cfg.get("duration", 2.0), f"{where}.duration")}
        axis = cfg.get("axis", "x")
        if axis not in ("x", "y", "z"):
            raise ConfigError(f"{where}.axis: expected 'x', 'y' or 'z', got {axis!r}")
        out["axis"] = axis
        _check_samples(out["duration"], f"{where}.duration")
    else:  # step
        out = {"hold": _pos(cfg.get("hold", 2.0), f"{where}.hold")}
        out.update({k: _num(cfg.get(k, 0.0), f"{where}.{k}") for k in ("dx", "dy", "dz")})
        _check_samples(out["hold"], f"{where}.hold")
    return out


def _shape_duration(kind: str, p: Mapping[str, Any]) -> float:
    """The duration of a built-in shape's samples, s (:func:`_grid` ends there exactly)."""
    key = {"circle": "period", "figure8": "period", "pulse": "duration", "step": "hold"}[kind]
    return float(p[key] * (p["revolutions"] if kind == "circle" else 1.0))


def _shape(kind: str, p: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """(t, positions (K, 3)) of a built-in shape (validated parameters ``p``), starting at
    the origin at t = 0."""
    if kind == "circle":
        d, period, revs = p["diameter"], p["period"], p["revolutions"]
        t = _grid(period * revs)
        r, w = d / 2.0, 2.0 * np.pi / period
        sign = 1.0 if p["direction"] == "ccw" else -1.0
        # centre at (0, sign r): leaves the origin along +x, counter-clockwise for ccw
        pos = np.stack([r * np.sin(w * t), sign * r * (1.0 - np.cos(w * t)), 0.0 * t], axis=1)
    elif kind == "figure8":
        a, period = p["size"], p["period"]
        t = _grid(period)
        w = 2.0 * np.pi / period
        pos = np.stack([0.5 * a * np.sin(w * t), 0.25 * a * np.sin(2 * w * t), 0.0 * t], axis=1)
    elif kind == "pulse":
        amp, dur, axis = p["amplitude"], p["duration"], p["axis"]
        t = _grid(dur)
        pos = np.zeros((t.size, 3))
        pos[:, "xyz".index(axis)] = 0.5 * amp * (1.0 - np.cos(2.0 * np.pi * t / dur))
    else:  # step
        step = np.array([p[k] for k in ("dx", "dy", "dz")])
        t = _grid(p["hold"])
        pos = np.repeat(step[None, :], t.size, axis=0)
        pos[0] = 0.0  # at the origin at t = 0, at the new position one DT_FINE later
    return t, pos


def load_samples(path: Path, state_names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Read time-stamped samples of any subset of the states.

    CSV: a header row with ``t`` and state names (any subset, any order);
    HDF5: datasets ``t`` (K,) and either ``x`` (K, n) with NaN for unspecified
    states, or one (K,) dataset per named state. Times must be strictly
    increasing, finite, with at least 2 samples; specified values finite.
    """
    if not path.is_file():
        raise ConfigError(f"{path}: trajectory file not found")
    names = list(state_names)
    if path.suffix.lower() in (".h5", ".hdf5"):
        # the artifact readers' refusals: no link, external storage, virtual dataset, filter
        # plugin; numbers only; sizes bounded before any data is read
        with art.open_hdf5(path) as f:
            members = art.dataset_names(f, path)
            if "t" not in members:
                raise ConfigError(f"{path}: no dataset 't'")
            t = art.read_dataset(f, "t", path, (None,))
            if "x" in members:
                x = art.read_dataset(f, "x", path, (t.size, len(names)))
            else:
                x = np.full((t.size, len(names)), np.nan)
                found = [k for k in members if k in names]
                if not found:
                    raise ConfigError(f"{path}: no dataset named after a state ({', '.join(names)})")
                for k in found:
                    x[:, names.index(k)] = art.read_dataset(f, k, path, (t.size,))
    else:
        try:
            with open(path, newline="", encoding="utf-8-sig") as fh:  # a BOM is not part of the header
                header = fh.readline().strip()
                cols = [c.strip() for c in header.split(",")]
                data = np.loadtxt(fh, delimiter=",", ndmin=2)
        except (OSError, ValueError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{path}: malformed CSV ({str(exc).splitlines()[0]})") from None
        if "t" not in cols:
            raise ConfigError(f"{path}: header has no column 't'")
        dup = sorted({c for c in cols if cols.count(c) > 1})
        if dup:
            raise ConfigError(f"{path}: header names column {dup[0]!r} more than once")
        if data.shape[1] != len(cols):
            raise ConfigError(f"{path}: header has {len(cols)} columns, rows have {data.shape[1]}")
        unknown = [c for c in cols if c != "t" and c not in names]
        if unknown:
            raise ConfigError(f"{path}: column {unknown[0]!r} is not a state of the model")
        t = data[:, cols.index("t")]
        x = np.full((t.size, len(names)), np.nan)
        for c_i, c in enumerate(cols):
            if c != "t":
                x[:, names.index(c)] = data[:, c_i]
    if t.ndim != 1 or t.size < 2:
        raise ConfigError(f"{path}: needs at least 2 samples, got {t.size}")
    if not np.all(np.isfinite(t)):
        raise ConfigError(f"{path}: times contain NaN or infinity")
    if np.any(np.diff(t) <= 0):
        k = int(np.flatnonzero(np.diff(t) <= 0)[0])
        what = "duplicate" if t[k + 1] == t[k] else "unsorted"
        raise ConfigError(f"{path}: {what} times at rows {k + 1} and {k + 2} (t = {t[k]:g}, {t[k + 1]:g})")
    given = [i for i in range(len(names)) if np.any(np.isfinite(x[:, i]))]
    if not given:
        raise ConfigError(f"{path}: no state is specified")
    for i in given:
        if not np.all(np.isfinite(x[:, i])):
            raise ConfigError(f"{path}: state {names[i]!r} has NaN or infinite samples")
    return t, x


def _grid(duration: float, where: str = "trajectory") -> np.ndarray:
    """Samples every DT_FINE over [0, duration] (s); at most :data:`MAX_SAMPLES`."""
    _check_samples(duration, where)
    k = max(int(round(duration / DT_FINE)), 2)
    return np.linspace(0.0, duration, k + 1)


def _num(value: Any, where: str) -> float:
    """A finite real number; strings (YAML ``"1e7"``), booleans and None are refused."""
    if isinstance(value, (bool, str, bytes)) or value is None:
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise ConfigError(f"{where}: expected a number, got {value!r}") from None
    if not np.isfinite(v):
        raise ConfigError(f"{where}: must be finite, got {value!r}")
    return v


def _pos(value: Any, where: str) -> float:
    v = _num(value, where)
    if v <= 0:
        raise ConfigError(f"{where}: must be positive, got {value!r}")
    return v


def _period(value: Any, where: str) -> float:
    """A periodic shape's period, s: at least :data:`PERIOD_SAMPLES` samples of :data:`DT_FINE`."""
    v = _pos(value, where)
    if v < PERIOD_SAMPLES * DT_FINE:
        raise ConfigError(f"{where}: {v:g} s is shorter than {PERIOD_SAMPLES} samples of {DT_FINE * 1e3:g} ms "
                          f"({PERIOD_SAMPLES * DT_FINE:g} s): the shape cannot be sampled")
    return v


def _nonneg(value: Any, where: str) -> float:
    v = _num(value, where)
    if v < 0:
        raise ConfigError(f"{where}: must be >= 0, got {value!r}")
    return v
