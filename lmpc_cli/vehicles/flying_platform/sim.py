"""The simulated Flying Platform: nonlinear 6-DOF rigid body with fan and flap lags.

This plant is deliberately *not* the controller's linear model
(:func:`lmpc_cli.vehicles.flying_platform.params.linearize`): it has full rigid-body rotation,
gyroscopic terms, first-order actuator lags, saturation at the physical limits
and configurable repeatable disturbances and random noise.

State (output, package order of :mod:`lmpc_cli.frames`)
--------------------------------------------------------
``(x, y, z, vx, vy, vz, roll, pitch, yaw, wx, wy, wz)``: position and velocity
of the body reference point (the nominal centre of mass = fan centroid, the
point motion capture tracks) in the world frame (z up), m and m/s; ZYX Euler
angles (``R = Rz(yaw) Ry(pitch) Rx(roll)``, body -> world), rad; and the body
angular rates as a gyroscope measures them (body axes), rad/s.

The linear model's frame is the yaw-fixed body frame: world axes rotated by the
yaw set-point, with rates resolved in that frame. At yaw = 0 (the experiment)
positions, velocities and angles are identical; the body rates differ from the
yaw-fixed-frame rates by terms of second order (angle x rate), which vanish in
the linearization.

Dynamics (true centre of mass :math:`p_c = p + R c`, offset c in body axes)
---------------------------------------------------------------------------

.. math::
    m \\ddot p_c = R\\,F + m g (0, 0, -1)^T + F_{gust} + F_{jet}(p_c) - c_d \\dot p_c, \\qquad
    J \\dot\\omega = M - \\omega\\times J\\omega, \\qquad
    \\dot{(\\phi,\\theta,\\psi)} = E(\\phi,\\theta)\\,\\omega,

with :math:`(F, M) = W(c) f` (:func:`lmpc_cli.vehicles.flying_platform.params.wrench_matrix`), fan i's
force :math:`f_i = (1+k_i) T_i\\,(\\tan\\delta_{x,i}, \\tan\\delta_{y,i}, 1)` and
the actuator lags :math:`\\tau_{fan}\\dot T_i = T_i^* - T_i`,
:math:`\\tau_{flap}\\dot\\delta = \\delta^* - \\delta`. The targets come from the
command :math:`u = u_{hover} + u_{dev}`:
:math:`T^*_i = \\mathrm{sat}(T_{z,i})`,
:math:`\\delta^*_{x,i} = \\mathrm{sat}(\\arctan(T_{x,i}/T^*_i) + b_{x,i})`, with
the saturations at the *physical* thrust range and flap limit.

Repeatable disturbances that are not constant (the kind the paper's learning is
for: they depend on where the vehicle is and how fast it flies, so an
in-flight estimate of a constant lags them, and a trial repeats them):
linear aerodynamic drag :math:`-c_d \\dot p_c` and a fixed wind jet, a
Gaussian region of world-frame force
:math:`F_{jet}(p) = F_j \\exp(-|p - p_j|^2 / (2 r_j^2))` that the path
crosses. Both are evaluated at the start of each period and held over it.

Integration: inputs are held over each controller period Ts; the linear lags
are solved exactly, the rigid body by fixed-step RK4 with step
``Ts / ceil(Ts / dt)``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import numpy as np

from ... import frames
from ...errors import ConfigError, LmpcError, RunTimeFailure
from ...validate import as_array, check_keys, nonnegative, positive
from .params import FPParams, fields_equal, hover_input, wrench_matrix

__all__ = ["SimConfig", "sim_config_from_mapping", "Simulator", "state_derivative",
           "actuator_targets", "fan_forces"]


def _ro(x: Any) -> np.ndarray:
    arr = np.array(x, dtype=float)
    arr.flags.writeable = False
    return arr


# Default repeatable disturbance (before ``disturbance_scale``). Sized so that a
# discrete LQR with the paper's Q, R at Ts = 0.01 s that ignores it (hover
# feedforward only) misses the 20 cm / 6 s circle by 10.7 mm RMS in xy on its
# first trial (1.4 mm with SimConfig.ideal()); the CoM offset dominates.
_COM_OFFSET = (0.010, -0.008, 0.0)
_GAIN_ERROR = (0.020, -0.015, -0.005)
_FLAP_BIAS = ((0.0087, -0.0044), (0.0, 0.0087), (-0.0044, 0.0))


@dataclasses.dataclass(frozen=True, eq=False)
class SimConfig:
    """Settings of the simulated vehicle (SI units).

    Attributes
    ----------
    dt : float
        Largest RK4 step, s (default 1e-3: 1 kHz, 10 substeps per 100 Hz period).
    disturbance_scale : float
        Multiplies all repeatable disturbances below (0 removes them).
    com_offset : (3,) array
        Offset c of the true centre of mass from the fan centroid, body axes, m.
        Default (10, -8, 0) mm (12.8 mm): the paper's suspected cause, e.g. the
        0.6 kg battery strapped 6 cm off centre; the fans must then balance a
        constant gravity moment of m g |c| = 0.38 N m.
    thrust_gain_error : (3,) array
        Relative error k_i of each fan's thrust (and its vectored force), -.
        Default (+2.0, -1.5, -0.5) %: spread of EDF thrust per ESC command
        after a bench calibration (battery sag, fan-to-fan variation).
    flap_bias : (3, 2) array
        Neutral-position error of each fan's (x, y) flap, rad. Default 0.25 to
        0.5 deg on four of the six flaps: servo horn and linkage tolerance.
    noise_position : float
        Std of white noise on the measured position (motion capture), m.
        Default 0.3 mm.
    noise_velocity : float
        Std of white noise on the velocity estimate (off-board), m/s. Default 5 mm/s.
    noise_attitude : float
        Std of white noise on the measured Euler angles (motion capture), rad.
        Default 1 mrad.
    noise_rate : float
        Std of white noise on the gyroscope rates, rad/s. Default 5 mrad/s.
    gust_force : float
        Std of each world-frame component of a gust force, N (default 0:
        indoor flight); first-order Gauss-Markov noise held over each Ts.
    gust_tau : float
        Correlation time of the gust force, s.
    drag : float
        Linear drag coefficient c_d of the world-frame velocity of the centre
        of mass, N s/m (default 0). 0.5 N s/m costs 0.15 N at 0.3 m/s, a few
        per cent of the horizontal force authority.
    jet_force : (3,) array
        Peak world-frame force F_j of the wind jet, N (default 0: no jet).
    jet_center : (3,) array
        Centre p_j of the jet, world frame, m.
    jet_radius : float
        Radius r_j (standard deviation) of the jet's Gaussian region, m.
    drag and jet_force scale with disturbance_scale like the others.
    """

    dt: float = 1e-3
    disturbance_scale: float = 1.0
    com_offset: np.ndarray = dataclasses.field(default_factory=lambda: _ro(_COM_OFFSET))
    thrust_gain_error: np.ndarray = dataclasses.field(default_factory=lambda: _ro(_GAIN_ERROR))
    flap_bias: np.ndarray = dataclasses.field(default_factory=lambda: _ro(_FLAP_BIAS))
    noise_position: float = 3e-4
    noise_velocity: float = 5e-3
    noise_attitude: float = 1e-3
    noise_rate: float = 5e-3
    gust_force: float = 0.0
    gust_tau: float = 0.5
    drag: float = 0.0
    jet_force: np.ndarray = dataclasses.field(default_factory=lambda: _ro((0.0, 0.0, 0.0)))
    jet_center: np.ndarray = dataclasses.field(default_factory=lambda: _ro((0.0, 0.0, 0.0)))
    jet_radius: float = 0.05

    def __post_init__(self) -> None:
        for name, shape in _SIM_ARRAYS.items():
            object.__setattr__(self, name, _ro(np.reshape(getattr(self, name), shape)))

    @classmethod
    def ideal(cls) -> "SimConfig":
        """No repeatable disturbance, no noise, no gusts."""
        return cls(com_offset=np.zeros(3), thrust_gain_error=np.zeros(3),
                   flap_bias=np.zeros((3, 2)), noise_position=0.0, noise_velocity=0.0,
                   noise_attitude=0.0, noise_rate=0.0, gust_force=0.0, drag=0.0,
                   jet_force=np.zeros(3))

    def replace(self, **changes: Any) -> "SimConfig":
        return dataclasses.replace(self, **changes)

    # effective (scaled) repeatable disturbances
    @property
    def c(self) -> np.ndarray:
        """Scaled CoM offset, (3,) m."""
        return self.disturbance_scale * self.com_offset

    @property
    def k(self) -> np.ndarray:
        """Scaled thrust gain errors, (3,)."""
        return self.disturbance_scale * self.thrust_gain_error

    @property
    def b(self) -> np.ndarray:
        """Scaled flap biases, (3, 2) rad."""
        return self.disturbance_scale * self.flap_bias

    def resolved(self) -> dict:
        """All fields as plain Python (floats and nested lists), YAML-ready: the config's
        resolved ``simulation`` section; :func:`sim_config_from_mapping` reads it back."""
        return {n: (np.asarray(getattr(self, n)).tolist() if n in _SIM_ARRAYS else float(getattr(self, n)))
                for n in _SIM_FIELDS}

    def __eq__(self, other: object) -> bool:
        return fields_equal(self, other)

    __hash__ = None  # type: ignore[assignment]


_SIM_ARRAYS = {"com_offset": (3,), "thrust_gain_error": (3,), "flap_bias": (3, 2), "jet_force": (3,),
               "jet_center": (3,)}
_SIM_FIELDS = tuple(f.name for f in dataclasses.fields(SimConfig))
#: the keys of the ``simulation`` section (docs/config.md)
SIMULATION_KEYS = ("ideal",) + _SIM_FIELDS


def sim_config_from_mapping(cfg: Mapping[str, Any] | None,
                            where: str = "simulation") -> tuple[SimConfig, dict]:
    """Build a :class:`SimConfig` from a config's ``simulation`` section.

    Keys are the field names of :class:`SimConfig`; missing keys take the
    defaults; ``None`` gives the defaults. ``ideal: true`` starts from
    :meth:`SimConfig.ideal` instead. Returns the config and the resolved
    mapping (all fields), which round-trips.
    """
    if cfg is None:
        cfg = {}
    if not isinstance(cfg, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(cfg).__name__}")
    check_keys({str(k): None for k in cfg}, SIMULATION_KEYS, where, extra=" for a flying_platform")
    ideal = cfg.get("ideal", False)
    if not isinstance(ideal, bool):
        raise ConfigError(f"{where}.ideal: expected true or false, got {ideal!r}")
    base = SimConfig.ideal() if ideal else SimConfig()
    kw: dict[str, Any] = {}
    for name in _SIM_FIELDS:
        fw = f"{where}.{name}"
        if name not in cfg:
            kw[name] = getattr(base, name)
            continue
        v = cfg[name]
        if name in _SIM_ARRAYS:
            if isinstance(v, (str, bytes, bool, Mapping)):
                raise ConfigError(f"{fw}: expected a numeric array of shape {_SIM_ARRAYS[name]}, "
                                  f"got {type(v).__name__}")
            kw[name] = as_array(v, fw, _SIM_ARRAYS[name])
        elif name in ("dt", "gust_tau", "jet_radius"):
            kw[name] = positive(v, fw)
        else:
            kw[name] = nonnegative(v, fw)
    if kw["dt"] > 0.01:
        raise ConfigError(f"{where}.dt: RK4 step must be at most 0.01 s, got {kw['dt']:g}")
    if np.any(np.abs(kw["thrust_gain_error"]) * kw["disturbance_scale"] >= 0.5):
        raise ConfigError(f"{where}.thrust_gain_error: scaled gain errors must be within "
                          "(-0.5, 0.5)")
    sc = SimConfig(**kw)
    return sc, sc.resolved()


# ---------------------------------------------------------------------------
# pure model functions (shared by the simulator and the tests)
# ---------------------------------------------------------------------------

def actuator_targets(params: FPParams, u_abs: np.ndarray, flap_bias: np.ndarray | None = None,
                     gain_error: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state actuator outputs for an absolute command, with physical saturation.

    .. math::
        T_i^* = \\mathrm{sat}_{[T_{min},T_{max}]}\\big((1+k_i)\\,\\mathrm{sat}(T_{z,i})\\big),\\quad
        \\delta^*_{j,i} = \\mathrm{sat}_{\\pm\\delta_{max}}\\big(\\arctan(T_{j,i}/\\mathrm{sat}(T_{z,i})) + b_{j,i}\\big)

    Parameters
    ----------
    u_abs : (9,) absolute command (Tx1, Ty1, Tz1, ...), N
    flap_bias : (3, 2) flap neutral errors b, rad (default 0)
    gain_error : (3,) relative thrust errors k (default 0)

    Returns
    -------
    T : (3,) fan thrusts, N;  delta : (3, 2) flap angles (x, y) per fan, rad
    """
    u = np.asarray(u_abs, dtype=float).reshape(3, 3)
    tz = np.clip(u[:, 2], params.thrust_min, params.thrust_max)
    k = np.zeros(3) if gain_error is None else np.asarray(gain_error, dtype=float)
    b = np.zeros((3, 2)) if flap_bias is None else np.asarray(flap_bias, dtype=float)
    T = np.clip((1.0 + k) * tz, params.thrust_min, params.thrust_max)
    delta = np.clip(np.arctan2(u[:, 0:2], tz[:, None]) + b, -params.flap_max, params.flap_max)
    return T, delta


def fan_forces(T: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Fan force components from thrusts and flap angles.

    .. math:: f_i = T_i\\,(\\tan\\delta_{x,i}, \\tan\\delta_{y,i}, 1)

    Parameters
    ----------
    T : (3, ...) thrusts, N;  delta : (3, 2, ...) flap angles, rad

    Returns
    -------
    f : (9, ...) forces ordered (Tx1, Ty1, Tz1, ...), N
    """
    T = np.asarray(T, dtype=float)
    tan = np.tan(np.asarray(delta, dtype=float))
    f = np.empty((3, 3) + T.shape[1:])
    f[:, 0] = T * tan[:, 0]
    f[:, 1] = T * tan[:, 1]
    f[:, 2] = T
    return f.reshape((9,) + T.shape[1:])


def _make_rhs(params: FPParams):
    """Scalar rigid-body right-hand side (plain floats: ~10x faster than numpy for n = 12)."""
    m = float(params.mass)
    g = float(params.g)
    J = [float(v) for v in np.asarray(params.inertia).ravel()]
    Ji = [float(v) for v in np.linalg.inv(params.inertia).ravel()]
    inv_m = 1.0 / m
    J0, J1, J2, J3, J4, J5, J6, J7, J8 = J
    K0, K1, K2, K3, K4, K5, K6, K7, K8 = Ji
    sin, cos = math.sin, math.cos

    def rhs(x, Fx, Fy, Fz, Mx, My, Mz, Gx, Gy, Gz):
        ph, th, ps = x[6], x[7], x[8]
        wx, wy, wz = x[9], x[10], x[11]
        sf, cf = sin(ph), cos(ph)
        st, ct = sin(th), cos(th)
        sp, cp = sin(ps), cos(ps)
        # R = Rz(psi) Ry(theta) Rx(phi)
        r00 = cp * ct
        r01 = cp * st * sf - sp * cf
        r02 = cp * st * cf + sp * sf
        r10 = sp * ct
        r11 = sp * st * sf + cp * cf
        r12 = sp * st * cf - cp * sf
        r20 = -st
        r21 = ct * sf
        r22 = ct * cf
        ax = (r00 * Fx + r01 * Fy + r02 * Fz + Gx) * inv_m
        ay = (r10 * Fx + r11 * Fy + r12 * Fz + Gy) * inv_m
        az = (r20 * Fx + r21 * Fy + r22 * Fz + Gz) * inv_m - g
        q = (sf * wy + cf * wz) / ct
        dph = wx + q * st
        dth = cf * wy - sf * wz
        # J w and the gyroscopic term w x J w
        hx = J0 * wx + J1 * wy + J2 * wz
        hy = J3 * wx + J4 * wy + J5 * wz
        hz = J6 * wx + J7 * wy + J8 * wz
        tx = Mx - (wy * hz - wz * hy)
        ty = My - (wz * hx - wx * hz)
        tz = Mz - (wx * hy - wy * hx)
        return (x[3], x[4], x[5], ax, ay, az, dph, dth, q,
                K0 * tx + K1 * ty + K2 * tz, K3 * tx + K4 * ty + K5 * tz,
                K6 * tx + K7 * ty + K8 * tz)

    return rhs


def state_derivative(params: FPParams, x: np.ndarray, f: np.ndarray, com_offset: Any = None,
                     force_world: Any = None) -> np.ndarray:
    """Rigid-body state derivative of the simulator (same code as its RK4).

    .. math::
        \\dot p_c = v_c,\\quad m\\dot v_c = R F + m g (0,0,-1)^T + F_{gust},\\quad
        \\dot\\alpha = E(\\alpha)\\omega,\\quad J\\dot\\omega = M - \\omega\\times J\\omega

    Parameters
    ----------
    params : FPParams
    x : (12,) state of the centre of mass (position, velocity in world; ZYX
        angles; body rates), SI units
    f : (9,) fan force components (Tx1, Ty1, Tz1, ...), N (absolute)
    com_offset : (3,) CoM offset c, body axes, m (default 0)
    force_world : (3,) extra world-frame force, N (default 0)

    Returns
    -------
    dx : (12,) SI units per s
    """
    x = as_array(x, "x", (12,))
    f = as_array(f, "f", (9,))
    wrench = wrench_matrix(params, com_offset) @ f
    gw = np.zeros(3) if force_world is None else as_array(force_world, "force_world", (3,))
    rhs = _make_rhs(params)
    return np.array(rhs(x.tolist(), *wrench.tolist(), *gw.tolist()))


def _cross(a, b) -> np.ndarray:
    """3-vector cross product without np.cross's overhead (hot path)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


#: |cos(pitch)| below which the Euler-angle integration stops (pitch beyond 85 deg)
_COS_PITCH_MAX = math.cos(math.radians(85.0))


# ---------------------------------------------------------------------------
# the simulator
# ---------------------------------------------------------------------------

class Simulator:
    """Nonlinear simulated Flying Platform.

    Parameters
    ----------
    params : FPParams
        The true vehicle (may differ from the controller's model).
    cfg : SimConfig
        Step size, disturbances, noise, gusts.
    seed : int
        Seed of the numpy Generator driving measurement noise and gusts
        (two independent streams). Equal seeds and call sequences give equal
        runs; :meth:`reset` does not reseed, so successive trials of one
        simulator see fresh noise.
    """

    def __init__(self, params: FPParams, cfg: SimConfig, seed: int = 0) -> None:
        if not isinstance(params, FPParams):
            raise LmpcError(f"Simulator: params must be FPParams, got {type(params).__name__}")
        if not isinstance(cfg, SimConfig):
            raise LmpcError(f"Simulator: cfg must be SimConfig, got {type(cfg).__name__}")
        self.params = params
        self.cfg = cfg
        ss = np.random.SeedSequence(int(seed))
        noise_ss, gust_ss = ss.spawn(2)
        self._rng_noise = np.random.default_rng(noise_ss)
        self._rng_gust = np.random.default_rng(gust_ss)
        self.u_hover = hover_input(params)
        self._c = np.array(cfg.c, dtype=float)
        self._k = np.array(cfg.k, dtype=float)
        self._b = np.array(cfg.b, dtype=float)
        self._has_c = bool(np.any(self._c != 0))
        self._drag = cfg.disturbance_scale * float(cfg.drag)
        self._jet = cfg.disturbance_scale * np.asarray(cfg.jet_force, dtype=float)
        self._has_field = self._drag > 0 or bool(np.any(self._jet != 0))
        self._W = wrench_matrix(params, self._c)
        self._rhs = _make_rhs(params)
        self._noise_std = np.repeat([cfg.noise_position, cfg.noise_velocity, cfg.noise_attitude,
                                     cfg.noise_rate], 3)
        self._cache: dict[float, tuple] = {}
        self.reset()

    # -- state -------------------------------------------------------------
    def reset(self, x0: np.ndarray | None = None) -> None:
        """Put the vehicle at ``x0`` (12,) (reference-point state, SI units; default
        rest at the origin) with the actuators settled at the hover trim, time 0."""
        x0 = np.zeros(12) if x0 is None else np.array(x0, dtype=float)
        if x0.shape != (12,):
            raise LmpcError(f"expected x0 of shape (12,), got {x0.shape}")
        if not np.all(np.isfinite(x0)):
            raise LmpcError("x0: contains NaN or infinite values")
        R = frames.rotation(*x0[6:9])
        w = x0[9:12]
        s = x0.copy()
        s[0:3] = x0[0:3] + R @ self._c
        s[3:6] = x0[3:6] + R @ _cross(w, self._c)
        self._s = s.tolist()
        self._T, self._delta = actuator_targets(self.params, self.u_hover, self._b, self._k)
        self._gust = np.zeros(3)
        self._t = 0.0

    @property
    def t(self) -> float:
        """Simulated time since reset, s."""
        return self._t

    @property
    def true_state(self) -> np.ndarray:
        """(12,) true state of the reference point (see module docstring), SI units."""
        out = np.array(self._s)
        if self._has_c:
            R = frames.rotation(*self._s[6:9])
            out[0:3] -= R @ self._c
            out[3:6] -= R @ _cross(self._s[9:12], self._c)
        return out

    @property
    def applied_input(self) -> np.ndarray:
        """(9,) actual fan forces (after lag, saturation, gain error, bias) minus u_hover, N."""
        return fan_forces(self._T, self._delta) - self.u_hover

    def measure(self) -> np.ndarray:
        """(12,) state estimate: true state plus white noise (motion capture on
        position and attitude, off-board velocity estimate, gyroscope rates)."""
        x = self.true_state
        if np.any(self._noise_std > 0):
            x = x + self._noise_std * self._rng_noise.standard_normal(12)
        return x

    def field_force(self) -> np.ndarray:
        """(3,) world-frame drag and jet force on the centre of mass now, N (scaled)."""
        p = np.array(self._s[0:3])
        v = np.array(self._s[3:6])
        f = -self._drag * v
        if np.any(self._jet != 0):
            d2 = float(np.sum((p - self.cfg.jet_center) ** 2))
            f = f + self._jet * math.exp(-0.5 * d2 / self.cfg.jet_radius ** 2)
        return f

    # -- integration ---------------------------------------------------------
    def _tables(self, Ts: float) -> tuple:
        hit = self._cache.get(Ts)
        if hit is None:
            n_sub = max(1, int(math.ceil(Ts / self.cfg.dt - 1e-9)))
            h = Ts / n_sub
            tt = 0.5 * h * np.arange(2 * n_sub + 1)
            hit = (n_sub, h, np.exp(-tt / self.params.tau_fan), np.exp(-tt / self.params.tau_flap))
            if len(self._cache) < 16:
                self._cache[Ts] = hit
        return hit

    def step(self, u_dev: np.ndarray, Ts: float) -> None:
        """Hold the input deviation ``u_dev`` (9,) N over ``Ts`` s and integrate.

        Raises
        ------
        RunTimeFailure
            If the command or the state becomes non-finite, or the vehicle has
            flipped: pitch beyond 85 deg (the ZYX Euler angles integrated here
            become singular at 90 deg) or the thrust axis pointing down.
        """
        u_dev = np.asarray(u_dev, dtype=float)
        if u_dev.shape != (9,):
            raise LmpcError(f"expected u_dev of shape (9,), got {u_dev.shape}")
        if not np.all(np.isfinite(u_dev)):
            raise RunTimeFailure(f"simulator at t = {self._t:.3f} s: non-finite input command "
                                 f"{u_dev.tolist()}")
        Ts = float(Ts)
        if not (Ts > 0 and math.isfinite(Ts)):
            raise LmpcError(f"Ts: must be positive and finite, got {Ts}")
        n_sub, h, ef, ed = self._tables(Ts)
        T_tgt, d_tgt = actuator_targets(self.params, self.u_hover + u_dev, self._b, self._k)
        # exact first-order lags at every RK4 stage time t0 + j h / 2
        T = T_tgt[:, None] + (self._T - T_tgt)[:, None] * ef[None, :]
        D = d_tgt[:, :, None] + (self._delta - d_tgt)[:, :, None] * ed[None, None, :]
        wrench = (self._W @ fan_forces(T, D)).T.tolist()  # (2 n_sub + 1, 6)
        if self.cfg.gust_force > 0:
            a = math.exp(-Ts / self.cfg.gust_tau)
            self._gust = a * self._gust + self.cfg.gust_force * math.sqrt(1 - a * a) * \
                self._rng_gust.standard_normal(3)
        G = self._gust.tolist() if not self._has_field else (self._gust + self.field_force()).tolist()
        rhs = self._rhs
        s = self._s
        h2, h6 = 0.5 * h, h / 6.0
        rng12 = range(12)
        cos = math.cos
        try:
            for j in range(n_sub):
                w0, w1, w2 = wrench[2 * j], wrench[2 * j + 1], wrench[2 * j + 2]
                k1 = rhs(s, *w0, *G)
                k2 = rhs([s[i] + h2 * k1[i] for i in rng12], *w1, *G)
                k3 = rhs([s[i] + h2 * k2[i] for i in rng12], *w1, *G)
                k4 = rhs([s[i] + h * k3[i] for i in rng12], *w2, *G)
                s = [s[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]) for i in rng12]
                if abs(cos(s[7])) < _COS_PITCH_MAX:
                    break
        except (ValueError, ZeroDivisionError, OverflowError):
            # math.sin(inf) and 1/cos(pi/2) end here
            s = [math.nan] * 12
        self._T = T[:, -1].copy()
        self._delta = D[:, :, -1].copy()
        self._t += Ts
        if not all(math.isfinite(v) for v in s):
            raise RunTimeFailure(f"simulator at t = {self._t:.3f} s: state became non-finite "
                                 "(the vehicle diverged)")
        if abs(math.cos(s[7])) < _COS_PITCH_MAX:
            raise RunTimeFailure(
                f"simulator at t = {self._t:.3f} s: pitch reached {math.degrees(s[7]):.1f} deg, "
                "near the ZYX Euler singularity (the vehicle has flipped)")
        if math.cos(s[6]) * math.cos(s[7]) <= 0.0:
            raise RunTimeFailure(f"simulator at t = {self._t:.3f} s: the vehicle is upside down "
                                 f"(roll {math.degrees(s[6]):.1f} deg, pitch "
                                 f"{math.degrees(s[7]):.1f} deg)")
        self._s = s
