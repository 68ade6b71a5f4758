"""A point mass, ``model.kind: point_mass``: the example of a vehicle in one module.

Adding a vehicle is this module plus its line in :data:`lmpc_cli.vehicles.VEHICLES`; the
config, generation, flight, learning and the artifacts need nothing else.

States ``(x, y, z, vx, vy, vz)``, world frame (z up), m and m/s; inputs ``(ax, ay, az)``, the
commanded acceleration, m/s^2, as a deviation from hover (the hover command is ``g`` upward,
``u_hover = (0, 0, g)``), inside the box ``|a_i| <= a_max_i``.

The linear model (29) is the double integrator (hover linearization; drag is quadratic, so it
has no linear term at rest), with G = I:

.. math:: \\dot p = v, \\qquad \\dot v = a + v_d.

The simulator (:class:`Simulator`) is nonlinear: quadratic drag, a constant disturbing
acceleration (both repeatable, what learning is for) and seeded white measurement noise,

.. math:: \\dot p = v, \\qquad \\dot v = \\mathrm{sat}(a) + d - c_d\\,|v|\\,v,

integrated by fixed-step RK4 with the input held over each step.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .. import frames
from ..errors import ConfigError, RunTimeFailure
from ..models import LinearModel, make_model
from ..validate import as_array, check_keys, nonnegative, positive
from .plant import StatePlant, resolved_fields

STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz")
STATE_UNITS = ("m", "m", "m", "m/s", "m/s", "m/s")
INPUT_NAMES = ("ax", "ay", "az")
INPUT_UNITS = ("m/s^2", "m/s^2", "m/s^2")

#: the keys of its ``model`` and ``simulation`` sections (docs/config.md)
MODEL_KEYS = ("kind", "a_max")
SIMULATION_KEYS = ("dt", "drag", "disturbance", "noise_position", "noise_velocity")

#: default acceleration box, m/s^2 per axis
A_MAX = 2.0


def linearize(a_max: np.ndarray) -> LinearModel:
    """The double integrator with the input box ``|a_i| <= a_max_i`` (m/s^2), G = I_6."""
    A = np.zeros((6, 6))
    A[0:3, 3:6] = np.eye(3)
    B = np.zeros((6, 3))
    B[3:6] = np.eye(3)
    a_max = np.asarray(a_max, dtype=float)
    return make_model(A, B, -a_max, a_max, G=np.eye(6), u_hover=[0.0, 0.0, frames.GRAVITY],
                      state_names=list(STATE_NAMES), input_names=list(INPUT_NAMES),
                      state_units=list(STATE_UNITS), input_units=list(INPUT_UNITS), name="point_mass")


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """The ``simulation`` section of the point mass (SI units).

    dt : largest RK4 step, s
    drag : quadratic drag coefficient c_d, 1/m (acceleration -c_d |v| v)
    disturbance : (3,) constant disturbing acceleration d, world frame, m/s^2
    noise_position, noise_velocity : std of the white measurement noise, m and m/s
    """

    dt: float = 1e-3
    drag: float = 0.5
    disturbance: tuple[float, float, float] = (0.2, -0.1, 0.0)
    noise_position: float = 1e-4
    noise_velocity: float = 1e-3

    def resolved(self) -> dict:
        """All fields as plain Python, YAML-ready (the config's resolved section)."""
        return resolved_fields(self, ("disturbance",))


class Simulator(StatePlant):
    """The nonlinear point mass (see the module); ``seed`` seeds the measurement noise."""

    def __init__(self, model: LinearModel, cfg: SimConfig, seed: int = 0) -> None:
        self.model, self.cfg = model, cfg
        self._d = np.asarray(cfg.disturbance, dtype=float)
        self.noise_std = np.repeat([cfg.noise_position, cfg.noise_velocity], 3)
        self.rng = np.random.default_rng(seed)
        self.reset()

    def reset(self, x0: np.ndarray | None = None) -> None:
        self._start(x0, 6, 3)

    def _rhs(self, x: np.ndarray, a: np.ndarray) -> np.ndarray:
        v = x[3:6]
        return np.concatenate([v, a + self._d - self.cfg.drag * np.linalg.norm(v) * v])

    def step(self, u_dev: np.ndarray, Ts: float) -> None:
        """Hold the acceleration command ``u_dev`` (3,) over ``Ts`` s (clipped to the box)."""
        self._u = np.clip(np.asarray(u_dev, dtype=float), self.model.u_min, self.model.u_max)
        n_sub = max(1, int(math.ceil(Ts / self.cfg.dt - 1e-9)))
        h = Ts / n_sub
        x, a = self._x, self._u
        for _ in range(n_sub):
            k1 = self._rhs(x, a)
            k2 = self._rhs(x + 0.5 * h * k1, a)
            k3 = self._rhs(x + 0.5 * h * k2, a)
            k4 = self._rhs(x + h * k3, a)
            x = x + h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)
        self._t += Ts
        if not np.all(np.isfinite(x)):
            raise RunTimeFailure(f"point mass at t = {self._t:.3f} s: state became non-finite")
        self._x = x



class PointMass:
    """The point mass as a :class:`lmpc_cli.vehicles.Vehicle`."""

    kind = "point_mass"
    #: position errors weigh most; inputs in m/s^2
    default_weights = ([100.0, 100.0, 100.0, 1.0, 1.0, 1.0], [0.01, 0.01, 0.01])
    model_keys = MODEL_KEYS
    simulation_keys = SIMULATION_KEYS

    def parse_model(self, section: Mapping[str, Any], base_dir: Path | None = None,
                    where: str = "model") -> tuple[LinearModel, dict]:
        """``kind`` and ``a_max`` (m/s^2: one number for the three axes, or three)."""
        check_keys(section, MODEL_KEYS, where, extra=" for a point mass")
        raw = section.get("a_max", A_MAX)
        if isinstance(raw, (int, float)) and not isinstance(raw, bool):
            a_max = np.full(3, positive(raw, f"{where}.a_max"))
        else:
            a_max = as_array(raw, f"{where}.a_max", (3,))
            for i in range(3):
                positive(float(a_max[i]), f"{where}.a_max[{i}]")
        return linearize(a_max), {"kind": self.kind, "a_max": a_max.tolist()}

    def parse_simulation(self, section: Mapping[str, Any], model: LinearModel) -> SimConfig:
        check_keys(section, SIMULATION_KEYS, "simulation", extra=" for a point mass")
        base = SimConfig()
        kw: dict[str, Any] = {}
        for name in ("dt", "drag", "noise_position", "noise_velocity"):
            v = section.get(name, getattr(base, name))
            kw[name] = positive(v, f"simulation.{name}") if name == "dt" else nonnegative(v, f"simulation.{name}")
        kw["disturbance"] = tuple(as_array(section.get("disturbance", base.disturbance),
                                           "simulation.disturbance", (3,)).tolist())
        return SimConfig(**kw)

    def make_plant(self, section: Mapping[str, Any], model: LinearModel, simulation: SimConfig,
                   Ts: float, seed: int = 0, ideal: bool = False) -> Simulator:
        """The simulator (``ideal``: no drag, no disturbance, no noise: the model itself)."""
        if ideal:
            simulation = SimConfig(dt=simulation.dt, drag=0.0, disturbance=(0.0, 0.0, 0.0),
                                   noise_position=0.0, noise_velocity=0.0)
        return Simulator(model, simulation, seed=seed)


VEHICLE = PointMass()
