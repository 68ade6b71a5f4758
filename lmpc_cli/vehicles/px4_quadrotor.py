r"""A quadrotor under PX4 offboard *attitude* control, ``model.kind: px4_quadrotor``.

The controller does not command motors: it commands what PX4's offboard attitude interface
takes (``SET_ATTITUDE_TARGET``): roll and pitch setpoints, a yaw rate and the collective
thrust. PX4's attitude and rate loops (the inner loop) track the attitude setpoint; this
module models that closed inner loop as a first-order response per axis, the model of the
linear MPC of ETH's mav_control_rw (Kamel et al., "Linear vs Nonlinear MPC for Trajectory
Tracking Applied to Rotary Wing Micro Aerial Vehicles", IFAC 2017; the ``mav_linear_mpc``
package).

States ``(x, y, z, vx, vy, vz, roll, pitch, yaw)`` in the package's frames
(:mod:`lmpc_cli.frames`: world x, y horizontal, z up; ZYX Euler angles of the body, x
forward, y left, z up), m, m/s and rad. Inputs ``(roll_cmd, pitch_cmd, yaw_rate_cmd, thrust)``:
rad, rad, rad/s and the collective thrust as an acceleration along the body z axis, m/s^2,
as deviations from hover (``u_hover = (0, 0, 0, g)``). The wire
(:mod:`lmpc_cli.plants.mavlink`) converts them to PX4's NED/FRD quaternion and normalized
thrust ``T_norm = hover_thrust * (g + thrust) / g``.

The linear model (29), the hover linearization at yaw 0:

.. math::

    \dot p = v, \quad
    \dot v_x = g\,\theta - d_x v_x, \quad \dot v_y = -g\,\phi - d_y v_y, \quad
    \dot v_z = T - d_z v_z,

    \dot\phi = (k_\phi \phi_{cmd} - \phi)/\tau_\phi, \quad
    \dot\theta = (k_\theta \theta_{cmd} - \theta)/\tau_\theta, \quad \dot\psi = r_{cmd}.

G = the velocity rows (a force per unit mass, what learning corrects: a thrust-mapping
error, a centre-of-mass offset trimmed by a tilt, drag).

The simulator (:class:`Simulator`, ``--plant sim`` and ``lmpc sitl --protocol mavlink``) is
nonlinear and deliberately not the model: the full rotation of the thrust vector, the
*true* inner loop's time constants and gains (``simulation.tau_*``, ``gain_*``), a yaw rate
that follows its command with a lag, quadratic drag, the thrust mapping with the vehicle's
true hover thrust (``simulation.hover_thrust``, vs the model's ``model.hover_thrust`` that
the wire uses), the normalized thrust clipped to [0, 1], a constant wind acceleration and
seeded measurement noise (motion capture). Fixed-step RK4, input held over each step.

Parameters (``model`` section), with units and where each number comes from:

=============== ======= ====== =====================================================
key             default unit   source
=============== ======= ====== =====================================================
tau_roll        0.20    s      first-order roll fit, the order of mav_control_rw's
                               parameter files (0.2-0.25 s for PX4/AscTec-class
                               vehicles); identify yours from a step log
tau_pitch       0.20    s      as tau_roll
gain_roll       1.0     --     ideal inner loop (the files list 0.9-1.1)
gain_pitch      1.0     --     as gain_roll
drag            [0.01, 0.01, 0.0]  1/s  linear drag per axis (mav_control_rw's
                               ``drag_coefficients`` are of this order)
hover_thrust    0.5     --     PX4's ``MPC_THR_HOVER`` default: the normalized
                               thrust that holds hover; set it from your log
tilt_max        0.35    rad    box on roll/pitch setpoints (20 deg; PX4's
                               ``MPC_TILTMAX_AIR`` default is 45 deg)
yaw_rate_max    1.0     rad/s  box on the yaw-rate input (PX4's ``MPC_YAWRAUTO_MAX``
                               default is 45 deg/s = 0.79 rad/s, manual 150 deg/s)
thrust_max      4.0     m/s^2  box on the thrust deviation, either way (0.6 g..1.4 g
                               is inside [0, 1] normalized at hover_thrust 0.5)
=============== ======= ====== =====================================================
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

STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw")
STATE_UNITS = ("m", "m", "m", "m/s", "m/s", "m/s", "rad", "rad", "rad")
INPUT_NAMES = ("roll_cmd", "pitch_cmd", "yaw_rate_cmd", "thrust")
INPUT_UNITS = ("rad", "rad", "rad/s", "m/s^2")
G = frames.GRAVITY


@dataclasses.dataclass(frozen=True)
class Params:
    """The ``model`` section (see the module's table)."""

    tau_roll: float = 0.20
    tau_pitch: float = 0.20
    gain_roll: float = 1.0
    gain_pitch: float = 1.0
    drag: tuple[float, float, float] = (0.01, 0.01, 0.0)
    hover_thrust: float = 0.5
    tilt_max: float = 0.35
    yaw_rate_max: float = 1.0
    thrust_max: float = 4.0

    def resolved(self) -> dict:
        return {"kind": "px4_quadrotor", **{f.name: (list(getattr(self, f.name)) if f.name == "drag"
                                                    else float(getattr(self, f.name)))
                                           for f in dataclasses.fields(self)}}


def linearize(p: Params) -> LinearModel:
    """The hover linearization (see the module), G = the velocity rows."""
    A = np.zeros((9, 9))
    A[0:3, 3:6] = np.eye(3)
    A[3:6, 3:6] = -np.diag(p.drag)
    A[3, 7] = G       # pitch forward (+) tilts the thrust to +x
    A[4, 6] = -G      # roll right (+, about x forward) tilts it to -y
    A[6, 6] = -1.0 / p.tau_roll
    A[7, 7] = -1.0 / p.tau_pitch
    B = np.zeros((9, 4))
    B[6, 0] = p.gain_roll / p.tau_roll
    B[7, 1] = p.gain_pitch / p.tau_pitch
    B[8, 2] = 1.0
    B[5, 3] = 1.0
    Gd = np.zeros((9, 3))
    Gd[3:6] = np.eye(3)
    u_max = np.array([p.tilt_max, p.tilt_max, p.yaw_rate_max, p.thrust_max])
    return make_model(A, B, -u_max, u_max, G=Gd, u_hover=[0.0, 0.0, 0.0, G],
                      state_names=list(STATE_NAMES), input_names=list(INPUT_NAMES),
                      state_units=list(STATE_UNITS), input_units=list(INPUT_UNITS), name="px4_quadrotor")


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """The ``simulation`` section: the *true* vehicle (SI units).

    dt : largest RK4 step, s
    tau_roll, tau_pitch, gain_roll, gain_pitch : the true inner loop (vs the model's)
    tau_yaw_rate : lag of the yaw rate behind its command, s
    hover_thrust : the true normalized hover thrust (the wire maps with the model's)
    drag_quadratic : quadratic drag, 1/m (acceleration -c |v| v)
    wind : (3,) constant disturbing acceleration, world frame, m/s^2
    noise_position, noise_velocity, noise_attitude : motion-capture noise std, m, m/s, rad
    """

    dt: float = 2e-3
    tau_roll: float = 0.22
    tau_pitch: float = 0.18
    gain_roll: float = 0.95
    gain_pitch: float = 1.05
    tau_yaw_rate: float = 0.05
    hover_thrust: float = 0.52
    drag_quadratic: float = 0.1
    wind: tuple[float, float, float] = (0.3, -0.2, 0.0)
    noise_position: float = 3e-4
    noise_velocity: float = 3e-3
    noise_attitude: float = 1e-3

    def resolved(self) -> dict:
        return resolved_fields(self, ("wind",))


class Simulator(StatePlant):
    """The nonlinear quadrotor with PX4's inner loop (see the module).

    ``step(u_dev, Ts)``: hold the input deviation (m,) over ``Ts`` s; the normalized thrust
    the wire would send, ``hover_thrust_model * (g + T)/g``, is clipped to [0, 1] and gives
    the acceleration ``g * T_norm / hover_thrust_true``. Hidden state: the yaw rate.
    """

    def __init__(self, model: LinearModel, params: Params, cfg: SimConfig, seed: int = 0) -> None:
        self.model, self.params, self.cfg = model, params, cfg
        self._wind = np.asarray(cfg.wind, dtype=float)
        self._drag_lin = np.asarray(params.drag, dtype=float)
        self.noise_std = np.repeat([cfg.noise_position, cfg.noise_velocity, cfg.noise_attitude], 3)
        self.rng = np.random.default_rng(seed)
        self.reset()

    def reset(self, x0: np.ndarray | None = None) -> None:
        self._start(x0, 9, 4)
        self._r = 0.0

    def thrust_acceleration(self, thrust_dev: float) -> float:
        """Body-z acceleration, m/s^2, from a thrust deviation through PX4's normalized thrust."""
        t_norm = min(1.0, max(0.0, self.params.hover_thrust * (G + thrust_dev) / G))
        return G * t_norm / self.cfg.hover_thrust

    def _rhs(self, s: np.ndarray, u: np.ndarray, a_t: float) -> np.ndarray:
        c = self.cfg
        v, roll, pitch, yaw, r = s[3:6], s[6], s[7], s[8], s[9]
        acc = frames.rotation(roll, pitch, yaw)[:, 2] * a_t - np.array([0.0, 0.0, G]) \
            - self._drag_lin * v - c.drag_quadratic * np.linalg.norm(v) * v + self._wind
        return np.concatenate([v, acc, [(c.gain_roll * u[0] - roll) / c.tau_roll,
                                        (c.gain_pitch * u[1] - pitch) / c.tau_pitch,
                                        r, (u[2] - r) / c.tau_yaw_rate]])

    def step(self, u_dev: np.ndarray, Ts: float) -> None:
        self._u = np.clip(np.asarray(u_dev, dtype=float), self.model.u_min, self.model.u_max)
        a_t = self.thrust_acceleration(float(self._u[3]))
        n_sub = max(1, int(math.ceil(Ts / self.cfg.dt - 1e-9)))
        h = Ts / n_sub
        s, u = np.append(self._x, self._r), self._u
        for _ in range(n_sub):
            k1 = self._rhs(s, u, a_t)
            k2 = self._rhs(s + 0.5 * h * k1, u, a_t)
            k3 = self._rhs(s + 0.5 * h * k2, u, a_t)
            k4 = self._rhs(s + h * k3, u, a_t)
            s = s + h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)
        self._t += Ts
        if not np.all(np.isfinite(s)):
            raise RunTimeFailure(f"px4 quadrotor at t = {self._t:.3f} s: state became non-finite")
        self._x, self._r = s[:9], float(s[9])

    @property
    def yaw_rate(self) -> float:
        """The true yaw rate, rad/s (world z)."""
        return self._r


def _floats(section: Mapping[str, Any], base: Any, names: tuple[str, ...], where: str, check) -> dict:
    return {k: float(check(section.get(k, getattr(base, k)), f"{where}.{k}")) for k in names}


class Px4Quadrotor:
    """The PX4 offboard quadrotor as a :class:`lmpc_cli.vehicles.Vehicle`."""

    kind = "px4_quadrotor"
    #: position errors weigh most; attitude mildly; inputs rad, rad/s, m/s^2
    default_weights = ([100.0, 100.0, 100.0, 5.0, 5.0, 5.0, 1.0, 1.0, 1.0], [1.0, 1.0, 0.5, 0.02])
    model_keys = ("kind",) + tuple(f.name for f in dataclasses.fields(Params))
    simulation_keys = tuple(f.name for f in dataclasses.fields(SimConfig))

    def parse_params(self, section: Mapping[str, Any], where: str = "model") -> Params:
        check_keys(section, self.model_keys, where, extra=" for a px4_quadrotor")
        base = Params()
        kw = _floats(section, base, ("tau_roll", "tau_pitch", "gain_roll", "gain_pitch", "tilt_max",
                                     "yaw_rate_max", "thrust_max"), where, positive)
        kw["hover_thrust"] = positive(section.get("hover_thrust", base.hover_thrust), f"{where}.hover_thrust")
        if kw["hover_thrust"] >= 1.0:
            raise ConfigError(f"{where}.hover_thrust: must be in (0, 1) (normalized), got {kw['hover_thrust']}")
        if kw["tilt_max"] >= math.pi / 2:
            raise ConfigError(f"{where}.tilt_max: must be below pi/2 rad, got {kw['tilt_max']}")
        drag = as_array(section.get("drag", base.drag), f"{where}.drag", (3,))
        for i in range(3):
            nonnegative(float(drag[i]), f"{where}.drag[{i}]")
        kw["drag"] = tuple(float(d) for d in drag)
        return Params(**kw)

    def parse_model(self, section: Mapping[str, Any], base_dir: Path | None = None,
                    where: str = "model") -> tuple[LinearModel, dict]:
        p = self.parse_params(section, where)
        return linearize(p), p.resolved()

    def parse_simulation(self, section: Mapping[str, Any], model: LinearModel) -> SimConfig:
        check_keys(section, self.simulation_keys, "simulation", extra=" for a px4_quadrotor")
        base = SimConfig()
        kw = _floats(section, base, ("dt", "tau_roll", "tau_pitch", "gain_roll", "gain_pitch", "tau_yaw_rate",
                                     "hover_thrust"), "simulation", positive)
        kw.update(_floats(section, base, ("drag_quadratic", "noise_position", "noise_velocity", "noise_attitude"),
                          "simulation", nonnegative))
        kw["wind"] = tuple(as_array(section.get("wind", base.wind), "simulation.wind", (3,)).tolist())
        return SimConfig(**kw)

    def make_plant(self, section: Mapping[str, Any], model: LinearModel, simulation: SimConfig,
                   Ts: float, seed: int = 0, ideal: bool = False) -> Simulator:
        """The simulator (``ideal``: the model's own inner loop and thrust mapping, no drag beyond
        the model's, no wind, no noise)."""
        p = self.parse_params(section)
        if ideal:
            simulation = SimConfig(dt=simulation.dt, tau_roll=p.tau_roll, tau_pitch=p.tau_pitch,
                                   gain_roll=p.gain_roll, gain_pitch=p.gain_pitch,
                                   tau_yaw_rate=simulation.tau_yaw_rate, hover_thrust=p.hover_thrust,
                                   drag_quadratic=0.0, wind=(0.0, 0.0, 0.0), noise_position=0.0,
                                   noise_velocity=0.0, noise_attitude=0.0)
        return Simulator(model, p, simulation, seed=seed)


VEHICLE = Px4Quadrotor()
