r"""The MAVLink 2 wire side of a PX4 vehicle under offboard attitude control (pymavlink).

**Frames, in this one place.** The package's frames (:mod:`lmpc_cli.frames`) are a world
frame with z up and a body frame x forward, y left, z up (FLU), with ZYX Euler angles. PX4
uses a local NED world frame and an FRD body frame. This module takes the package's world
axes as (North, West, Up): both conversions are the half turn about x,
:math:`P = \mathrm{diag}(1, -1, -1)`:

.. math::

    p_{NED} = P p, \qquad v_{NED} = P v, \qquad R_{NED \leftarrow FRD} = P R P,

so in Euler angles :math:`(\phi, \theta, \psi)_{FRD/NED} = (\phi, -\theta, -\psi)` (exact:
:math:`P R_z(\psi) P = R_z(-\psi)`, :math:`P R_y(\theta) P = R_y(-\theta)`,
:math:`P R_x(\phi) P = R_x(\phi)`), and body rates :math:`\omega_{FRD} = P\omega_{FLU}`. A
motion-capture system (or PX4's EKF2 fed by it through ``ODOMETRY``) must therefore give
x = North (the mocap's x axis), y = East as seen by PX4; the package sees y = West.

**State** from ``ODOMETRY`` (frame_id ``MAV_FRAME_LOCAL_NED``; velocity in
``MAV_FRAME_LOCAL_NED`` or, as PX4 sends it, in ``MAV_FRAME_BODY_FRD``), or from
``LOCAL_POSITION_NED`` + ``ATTITUDE_QUATERNION`` (a state is complete when both arrived).

**Commands** as ``SET_ATTITUDE_TARGET``: the quaternion of (roll_cmd, pitch_cmd, yaw_sp)
in NED/FRD (yaw_sp: the integral of the yaw-rate input, kept by :class:`MavlinkVehicle`),
``body_yaw_rate`` the yaw-rate input (feed-forward), roll and pitch rates ignored
(``type_mask`` = :data:`TYPE_MASK`) and the collective thrust normalized to [0, 1]:
``T_norm = hover_thrust * (g + T) / g`` (:func:`thrust_to_normalized`; PX4's
``MPC_THR_HOVER``).

**Modes**: PX4's ``custom_mode`` (main mode in bits 16-23, sub mode in bits 24-31):
offboard (6), auto-loiter (4, 3) = hold, auto-land (4, 6); ArduPilot Copter's mode number
(GUIDED_NOGPS 20, LOITER 5 = hold, LAND 9); set with ``COMMAND_LONG``
``MAV_CMD_DO_SET_MODE``, armed with ``MAV_CMD_COMPONENT_ARM_DISARM``; answered by
``COMMAND_ACK``. What differs between the two autopilots is one :class:`Autopilot` each
(:data:`PX4`, :data:`ARDUPILOT`; every number with its source file there and in
docs/px4.md, docs/ardupilot.md).

Everything received is validated: bytes that are not a MAVLink message (``garbage``), a
message from another address (``foreign_address``) or another system/component
(``foreign_system``), a message of a type not used here (``ignored``), a state older than
the newest (``out_of_order``); each is counted and never acted on.
"""

from __future__ import annotations

import dataclasses
import math
import socket
import time
from collections import Counter
from urllib.parse import parse_qs, urlsplit

import numpy as np

from .. import frames
from ..errors import ConfigError
from .link import drain_newest, wait_readable

G = frames.GRAVITY
P = np.diag([1.0, -1.0, -1.0])

# MAVLink constants used here (common.xml; checked against pymavlink in tests/test_mavlink.py)
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_CMD_NAV_LAND = 21
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_RESULT_ACCEPTED, MAV_RESULT_TEMPORARILY_REJECTED, MAV_RESULT_DENIED = 0, 1, 2
MAV_RESULT_UNSUPPORTED, MAV_RESULT_FAILED = 3, 4
MAV_TYPE_QUADROTOR, MAV_TYPE_ONBOARD_CONTROLLER = 2, 18
MAV_AUTOPILOT_PX4, MAV_AUTOPILOT_INVALID, MAV_AUTOPILOT_ARDUPILOTMEGA = 12, 8, 3
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 3, 4, 5
#: PX4's own ODOMETRY stream says MAV_ESTIMATOR_TYPE_AUTOPILOT (src/modules/mavlink/streams/ODOMETRY.hpp)
MAV_ESTIMATOR_TYPE_AUTOPILOT = 8
MAV_PARAM_TYPE_INT32 = 6
MSG_ID_ATTITUDE_QUATERNION, MSG_ID_LOCAL_POSITION_NED = 31, 32
#: SET_ATTITUDE_TARGET type_mask bits (common.xml ATTITUDE_TARGET_TYPEMASK)
ROLL_RATE_IGNORE, PITCH_RATE_IGNORE, YAW_RATE_IGNORE = 1, 2, 4
THRUST_BODY_SET, THROTTLE_IGNORE, ATTITUDE_IGNORE = 32, 64, 128
#: PX4: attitude + thrust, body_yaw_rate as the yaw feed-forward (mavlink_receiver.cpp:
#: handle_message_set_attitude_target takes the quaternion unless bit 7, body_yaw_rate as
#: yaw_sp_move_rate unless bit 2, ``thrust`` as thrust_body[2] = -thrust unless bit 6 or 5)
TYPE_MASK = ROLL_RATE_IGNORE | PITCH_RATE_IGNORE
#: ArduPilot Copter: the three body rates are used together or ignored together, anything
#: else is refused (GCS_MAVLink_Copter.cpp: handle_message_set_attitude_target, "The body
#: rates are ill-defined"); we send the attitude and the thrust, all rates ignored
TYPE_MASK_ARDUPILOT = ROLL_RATE_IGNORE | PITCH_RATE_IGNORE | YAW_RATE_IGNORE

# PX4 modes (src/modules/commander/px4_custom_mode.h: enum PX4_CUSTOM_MAIN_MODE, PX4_CUSTOM_SUB_MODE_AUTO;
# the union px4_custom_mode puts main_mode in byte 2 and sub_mode in byte 3 of HEARTBEAT.custom_mode)
PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD, PX4_MAIN_POSCTL = 4, 6, 3
PX4_SUB_AUTO_LOITER, PX4_SUB_AUTO_LAND = 3, 6
SAFE_MODES = {"hold": (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER), "land": (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND)}

# ArduCopter modes (ArduCopter/mode.h: enum class Mode::Number); HEARTBEAT.custom_mode is the number
AP_STABILIZE, AP_ALT_HOLD, AP_GUIDED, AP_LOITER, AP_LAND, AP_BRAKE, AP_GUIDED_NOGPS = 0, 2, 4, 5, 9, 17, 20
AP_MODE_NAMES = {AP_STABILIZE: "stabilize", AP_ALT_HOLD: "alt_hold", AP_GUIDED: "guided", AP_LOITER: "hold",
                 AP_LAND: "land", AP_BRAKE: "brake", AP_GUIDED_NOGPS: "guided_nogps"}
#: GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is thrust, not a climb rate (ArduCopter/mode.h,
#: ModeGuided::Option::SetAttitudeTarget_ThrustAsThrust = 1 << 3)
GUID_OPTIONS_THRUST_AS_THRUST = 8

#: our identity on the link (an onboard computer) and the vehicle's (autopilot 1 of system 1)
OWN_SYSTEM, OWN_COMPONENT = 245, 191
VEHICLE_SYSTEM, VEHICLE_COMPONENT = 1, 1


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (int(main) << 16) | (int(sub) << 24)


def px4_mode_name(custom_mode: int) -> str:
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    if main == PX4_MAIN_OFFBOARD:
        return "offboard"
    if main == PX4_MAIN_AUTO:
        return {PX4_SUB_AUTO_LOITER: "hold", PX4_SUB_AUTO_LAND: "land"}.get(sub, f"auto.{sub}")
    if main == PX4_MAIN_POSCTL:
        return "position"
    return f"mode.{main}.{sub}"


def ardupilot_mode_name(custom_mode: int) -> str:
    return AP_MODE_NAMES.get(int(custom_mode), f"mode.{int(custom_mode)}")


OFFBOARD_MODE = px4_custom_mode(PX4_MAIN_OFFBOARD)


@dataclasses.dataclass(frozen=True)
class Autopilot:
    """What differs between PX4 offboard and ArduPilot GUIDED_NOGPS (docs/px4.md, docs/ardupilot.md).

    ``modes``: name -> (custom_mode in HEARTBEAT, DO_SET_MODE params 1-3); ``flight_mode``: the
    mode the flight runs in; ``type_mask``: of SET_ATTITUDE_TARGET; ``prestream_s``: default
    setpoint stream before the mode switch; ``mav_autopilot``: HEARTBEAT.autopilot."""

    name: str
    mav_autopilot: int
    flight_mode: str
    type_mask: int
    prestream_s: float
    modes: dict

    def custom_mode(self, mode: str) -> int:
        return self.modes[mode][0]

    def set_mode_params(self, mode: str) -> tuple:
        return self.modes[mode][1]

    def mode_name(self, custom_mode: int) -> str:
        return (px4_mode_name if self.name == "px4" else ardupilot_mode_name)(custom_mode)

    def thrust(self, thrust_dev: float, hover_thrust: float, roll: float, pitch: float) -> float:
        """The ``thrust`` field of a collective thrust deviation (m/s^2 along body z).

        PX4: normalized collective thrust along body z, ``hover * (g + T) / g`` in [0, 1]
        (mavlink_receiver.cpp fill_thrust: thrust_body[2] = -thrust). ArduPilot (GUID_OPTIONS
        bit 3 set): the throttle, which ArduCopter raises by its angle boost 1/cos(tilt)
        (mode_guided.cpp angle_control_run: set_throttle_out(thrust, true, ...)): the
        collective is pre-multiplied by cos(roll) cos(pitch) of the setpoint."""
        t = hover_thrust * (G + thrust_dev) / G
        if self.name == "ardupilot":
            t *= math.cos(roll) * math.cos(pitch)
        return min(1.0, max(0.0, t))


PX4 = Autopilot("px4", MAV_AUTOPILOT_PX4, "offboard", TYPE_MASK, 1.2, {
    "offboard": (OFFBOARD_MODE, (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD, 0)),
    "hold": (px4_custom_mode(*SAFE_MODES["hold"]), (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *SAFE_MODES["hold"])),
    "land": (px4_custom_mode(*SAFE_MODES["land"]), (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *SAFE_MODES["land"])),
    "position": (px4_custom_mode(PX4_MAIN_POSCTL), (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_POSCTL, 0)),
})
#: ArduCopter: DO_SET_MODE param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = the mode number
#: (GCS_Common.cpp handle_command_do_set_mode -> _set_mode_common); hold = LOITER (needs a position
#: estimate: the motion capture fed to EKF3 as ExternalNav gives it); no stream needed before the switch
ARDUPILOT = Autopilot("ardupilot", MAV_AUTOPILOT_ARDUPILOTMEGA, "guided_nogps", TYPE_MASK_ARDUPILOT, 0.0, {
    name: (number, (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)) for number, name in AP_MODE_NAMES.items()
})
AUTOPILOTS = {"px4": PX4, "ardupilot": ARDUPILOT}


def autopilot(name: str, option: str = "--autopilot") -> Autopilot:
    """The Autopilot called ``name``; ConfigError naming ``option`` otherwise."""
    if name not in AUTOPILOTS:
        raise ConfigError(f"{option}: expected one of {', '.join(AUTOPILOTS)}, got {name!r}")
    return AUTOPILOTS[name]


# ----------------------------------------------------------------------------- frames

def vector_to_ned(v) -> np.ndarray:
    """A world vector (position, velocity; package frame) in NED; also FLU -> FRD body vectors."""
    return P @ np.asarray(v, dtype=float)


vector_from_ned = vector_to_ned  # P is its own inverse


def attitude_to_ned(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The quaternion (w, x, y, z) NED <- FRD of the package's attitude (roll, pitch, yaw)."""
    return frames.euler_to_quaternion(roll, -pitch, -yaw)


def attitude_from_ned(q) -> tuple[float, float, float]:
    """The package's (roll, pitch, yaw) of a quaternion (w, x, y, z) NED <- FRD."""
    r, p, y = frames.quaternion_to_euler(q)
    return r, -p, -y


def unwrap(angle: float, near: float) -> float:
    """``angle`` + 2 pi k closest to ``near`` (yaw continuity across +-pi)."""
    return angle + 2 * math.pi * round((near - angle) / (2 * math.pi))


def thrust_to_normalized(thrust_dev: float, hover_thrust: float) -> float:
    """PX4's normalized collective thrust [0, 1] of a thrust deviation from hover, m/s^2."""
    return min(1.0, max(0.0, hover_thrust * (G + thrust_dev) / G))


def thrust_from_normalized(t_norm: float, hover_thrust: float) -> float:
    """The thrust deviation from hover, m/s^2, of PX4's normalized thrust."""
    return G * float(t_norm) / hover_thrust - G


def state_to_ned(x) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position NED, velocity NED, quaternion NED<-FRD) of a package state (9,)
    (x, y, z, vx, vy, vz, roll, pitch, yaw)."""
    x = np.asarray(x, dtype=float)
    return vector_to_ned(x[0:3]), vector_to_ned(x[3:6]), attitude_to_ned(x[6], x[7], x[8])


def state_from_ned(p_ned, v_ned, q, yaw_near: float = 0.0, velocity_frame: int = MAV_FRAME_LOCAL_NED) -> np.ndarray:
    """The package state (9,) of a NED position, a velocity (in ``velocity_frame``: local NED
    or body FRD) and a quaternion NED<-FRD; yaw unwrapped next to ``yaw_near``."""
    v = np.asarray(v_ned, dtype=float)
    if velocity_frame == MAV_FRAME_BODY_FRD:
        v = frames.quaternion_to_matrix(q) @ v
    roll, pitch, yaw = attitude_from_ned(q)
    return np.concatenate([vector_from_ned(p_ned), vector_from_ned(v), [roll, pitch, unwrap(yaw, yaw_near)]])


# ----------------------------------------------------------------------------- the codec

_MAV = None


def mavlink2():
    """pymavlink's MAVLink 2 common dialect (imported on first use: pymavlink is optional)."""
    global _MAV
    if _MAV is None:
        try:
            from pymavlink.dialects.v20 import common
        except ImportError:
            raise ConfigError("the MAVLink plant needs pymavlink: pip install pymavlink") from None
        _MAV = common
    return _MAV


class Codec:
    """Encoder and per-datagram decoder of one MAVLink 2 endpoint (system, component)."""

    def __init__(self, system: int, component: int):
        m = mavlink2()
        self.mav = m.MAVLink(None, srcSystem=system, srcComponent=component)
        self.mav.robust_parsing = True
        self.t0 = time.monotonic()

    def pack(self, msg) -> bytes:
        return bytes(msg.pack(self.mav))

    def boot_ms(self) -> int:
        return int((time.monotonic() - self.t0) * 1000) & 0xFFFFFFFF

    def decode(self, data: bytes) -> tuple[list, int]:
        """The valid messages of one datagram, and the number of bad chunks in it."""
        mav = self.mav
        mav.buf, mav.buf_index, mav.expected_length = bytearray(), 0, 8  # a datagram stands alone
        good, bad = [], 0
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed input even when robust
            return [], 1
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                bad += 1
            else:
                good.append(msg)
        if mav.buf_len() > 0:  # a truncated message at the end
            bad += 1
        return good, bad

    # -- vehicle -> controller
    def heartbeat(self, custom_mode: int, armed: bool, vehicle: bool = True, status: int | None = None,
                  autopilot_id: int = MAV_AUTOPILOT_PX4) -> bytes:
        m = mavlink2()
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        if vehicle:
            st = status if status is not None else (MAV_STATE_ACTIVE if armed else MAV_STATE_STANDBY)
            return self.pack(m.MAVLink_heartbeat_message(MAV_TYPE_QUADROTOR, autopilot_id, base,
                                                         custom_mode, st, 3))
        return self.pack(m.MAVLink_heartbeat_message(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0,
                                                     MAV_STATE_ACTIVE, 3))

    def odometry(self, x, time_usec: int, body_velocity: bool = True) -> bytes:
        """ODOMETRY of a package state (9,), velocity in FRD body (as PX4 sends) or local NED."""
        m = mavlink2()
        p, v, q = state_to_ned(x)
        frame = MAV_FRAME_BODY_FRD if body_velocity else MAV_FRAME_LOCAL_NED
        if body_velocity:
            v = frames.quaternion_to_matrix(q).T @ v
        nan21 = [math.nan] * 21
        return self.pack(m.MAVLink_odometry_message(
            int(time_usec), MAV_FRAME_LOCAL_NED, frame, float(p[0]), float(p[1]), float(p[2]),
            [float(c) for c in q], float(v[0]), float(v[1]), float(v[2]), math.nan, math.nan, math.nan,
            nan21, nan21, 0, MAV_ESTIMATOR_TYPE_AUTOPILOT, 100))

    def local_position_attitude(self, x, time_boot_ms: int) -> bytes:
        """LOCAL_POSITION_NED + ATTITUDE_QUATERNION of a package state (9,) in one datagram
        (what ArduPilot streams; it sends no ODOMETRY)."""
        m = mavlink2()
        p, v, q = state_to_ned(x)
        t = int(time_boot_ms) & 0xFFFFFFFF
        return (self.pack(m.MAVLink_local_position_ned_message(t, *(float(c) for c in p), *(float(c) for c in v)))
                + self.pack(m.MAVLink_attitude_quaternion_message(t, *(float(c) for c in q), 0.0, 0.0, 0.0)))

    def param_value(self, name: str, value: float, index: int = 0, count: int = 1) -> bytes:
        """PARAM_VALUE of an integer parameter, the value as a float (ArduPilot's encoding)."""
        m = mavlink2()
        return self.pack(m.MAVLink_param_value_message(name.encode(), float(value), MAV_PARAM_TYPE_INT32,
                                                       count, index))

    def param_request_read(self, name: str, target_system: int, target_component: int) -> bytes:
        m = mavlink2()
        return self.pack(m.MAVLink_param_request_read_message(target_system, target_component, name.encode(), -1))

    def command_ack(self, command: int, result: int, target_system: int, target_component: int) -> bytes:
        m = mavlink2()
        return self.pack(m.MAVLink_command_ack_message(command, result, 0, 0, target_system, target_component))

    # -- controller -> vehicle
    def attitude_target(self, roll: float, pitch: float, yaw_sp: float, yaw_rate: float, thrust_norm: float,
                        target_system: int, target_component: int, type_mask: int = TYPE_MASK) -> bytes:
        """SET_ATTITUDE_TARGET of a package attitude setpoint (rad), the yaw rate (rad/s, about
        the package's z up) and the normalized thrust."""
        m = mavlink2()
        q = attitude_to_ned(roll, pitch, yaw_sp)
        return self.pack(m.MAVLink_set_attitude_target_message(
            self.boot_ms(), target_system, target_component, type_mask, [float(c) for c in q], 0.0, 0.0,
            0.0 if type_mask & YAW_RATE_IGNORE else float(-yaw_rate), float(thrust_norm)))

    def command_long(self, command: int, params, target_system: int, target_component: int,
                     confirmation: int = 0) -> bytes:
        m = mavlink2()
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        return self.pack(m.MAVLink_command_long_message(target_system, target_component, command, confirmation, *p))


def attitude_setpoint_from(msg) -> tuple[float, float, float, float, float]:
    """(roll_cmd, pitch_cmd, yaw_sp, yaw_rate, thrust_norm) of a SET_ATTITUDE_TARGET, package frames."""
    roll, pitch, yaw = attitude_from_ned(msg.q)
    return roll, pitch, yaw, -float(msg.body_yaw_rate), float(msg.thrust)


# ----------------------------------------------------------------------------- the controller's link

def parse_url(url: str) -> tuple[str, int, int, int]:
    """``mavlink://HOST:PORT[?sysid=S&compid=C]`` -> (host, port, sysid, compid); an empty HOST
    (``mavlink://:14540``) listens on PORT (all interfaces) for the vehicle instead, and
    ``?listen=1`` listens on HOST:PORT (host returned as ``@HOST``). ConfigError otherwise."""
    try:
        parts = urlsplit(str(url))
        port = parts.port
        query = parse_qs(parts.query, strict_parsing=False)
    except ValueError as exc:
        raise ConfigError(f"--plant: invalid URL {url!r} ({exc})") from None
    if parts.scheme != "mavlink" or port is None or parts.path not in ("", "/"):
        raise ConfigError(f"--plant: expected mavlink://HOST:PORT, got {url!r}")
    if not 1 <= port <= 65535:
        raise ConfigError(f"--plant: port must be in 1..65535, got {port}")
    ids = []
    for key, default in (("sysid", VEHICLE_SYSTEM), ("compid", VEHICLE_COMPONENT)):
        try:
            v = int(query.get(key, [default])[-1])
        except ValueError:
            raise ConfigError(f"--plant: {key} must be an integer, got {query[key][-1]!r}") from None
        if not 1 <= v <= 255:
            raise ConfigError(f"--plant: {key} must be in 1..255, got {v}")
        ids.append(v)
    listen = query.get("listen", ["0"])[-1]
    if listen not in ("0", "1"):
        raise ConfigError(f"--plant: listen must be 0 or 1, got {listen!r}")
    host = parts.hostname or ""
    if listen == "1" and host:
        host = "@" + host
    return host, port, ids[0], ids[1]


@dataclasses.dataclass
class VehicleState:
    """The newest state the vehicle reported: ``x`` (9,) package frames, ``stamp`` its clock, s,
    ``time`` when it was read (our clock, s)."""

    x: np.ndarray
    stamp: float
    time: float


class MavlinkVehicle:
    """The controller's end of the MAVLink link to one PX4 vehicle.

    url : ``mavlink://HOST:PORT`` (see :func:`parse_url`); hover_thrust : the model's
    normalized hover thrust; Ts : the setpoint period, s; clock : the loop's clock.
    Only messages from the vehicle's address (once known) and system/component are accepted.
    """

    def __init__(self, url: str, hover_thrust: float, Ts: float, clock=time.perf_counter,
                 autopilot: Autopilot | str = "px4"):
        host, port, self.target_system, self.target_component = parse_url(url)
        self.autopilot = AUTOPILOTS[autopilot] if isinstance(autopilot, str) else autopilot
        self.name, self.hover_thrust, self.Ts, self.clock = str(url), float(hover_thrust), float(Ts), clock
        self.codec = Codec(OWN_SYSTEM, OWN_COMPONENT)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if host.startswith("@"):
                self.address = None  # learnt from the vehicle's first heartbeat
                self.sock.bind((host[1:], port))
            elif host:
                try:
                    addr = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0]
                except socket.gaierror as exc:
                    raise ConfigError(f"--plant: cannot resolve host {host!r} ({exc.strerror})") from None
                self.address: tuple[str, int] | None = (addr, port)
                self.sock.bind(("127.0.0.1" if addr.startswith("127.") else "0.0.0.0", 0))
            else:
                self.address = None  # learnt from the vehicle's first heartbeat
                self.sock.bind(("0.0.0.0", port))
            self.sock.setblocking(False)
        except BaseException:
            self.sock.close()
            raise
        self.received: Counter = Counter()
        self.dropped: Counter = Counter()
        self.sent: Counter = Counter()
        self.send_errors = 0
        self.superseded = 0
        self.missing = 0  # gaps in the vehicle's state stamps, in periods
        self.latest: VehicleState | None = None
        self.latest_time = -math.inf
        self.heartbeat_time = -math.inf  # when the vehicle's newest heartbeat was read
        self.custom_mode: int | None = None
        self.armed: bool | None = None
        self.system_status: int | None = None
        self.acks: dict[int, int] = {}   # command -> newest result
        self.params: dict[str, float] = {}  # PARAM_VALUE received: name -> value
        self.autopilot_id: int | None = None  # HEARTBEAT.autopilot of the vehicle
        self.yaw_sp = 0.0
        self._lpn = None  # LOCAL_POSITION_NED waiting for its ATTITUDE_QUATERNION
        self._stamp = -math.inf

    # -- sending
    def _send(self, data: bytes, kind: str) -> None:
        if self.address is None:
            self.sent[kind + "_unsent"] += 1
            return
        try:
            self.sock.sendto(data, self.address)
            self.sent[kind] += 1
        except OSError:
            self.send_errors += 1

    def send_heartbeat(self) -> None:
        self._send(self.codec.heartbeat(0, False, vehicle=False), "heartbeat")

    def send_setpoint(self, u_dev) -> None:
        """SET_ATTITUDE_TARGET of the input deviation (roll_cmd, pitch_cmd, yaw_rate_cmd, thrust);
        the yaw setpoint integrates the yaw rate over a period."""
        roll, pitch, yaw_rate, thrust = (float(c) for c in u_dev)
        self.yaw_sp += yaw_rate * self.Ts
        ap = self.autopilot
        self._send(self.codec.attitude_target(roll, pitch, self.yaw_sp, yaw_rate,
                                              ap.thrust(thrust, self.hover_thrust, roll, pitch),
                                              self.target_system, self.target_component, ap.type_mask), "setpoint")

    def send_command(self, command: int, *params: float) -> None:
        self.acks.pop(command, None)
        self._send(self.codec.command_long(command, params, self.target_system, self.target_component),
                   f"command_{command}")

    def set_mode(self, mode: str) -> None:
        """DO_SET_MODE to the autopilot's mode called ``mode`` (offboard, guided_nogps, hold, land)."""
        self.send_command(MAV_CMD_DO_SET_MODE, *self.autopilot.set_mode_params(mode))

    def request_interval(self, message_id: int, interval_s: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL: stream ``message_id`` every ``interval_s`` (param2 in us)."""
        self.send_command(MAV_CMD_SET_MESSAGE_INTERVAL, message_id, interval_s * 1e6)

    def request_param(self, name: str) -> None:
        self.params.pop(name, None)
        self._send(self.codec.param_request_read(name, self.target_system, self.target_component), "param_request")

    def arm(self, armed: bool = True) -> None:
        self.send_command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if armed else 0.0)

    # -- receiving
    def handle(self, data: bytes, addr, now: float) -> VehicleState | None:
        msgs, bad = self.codec.decode(data)
        if bad:
            self.dropped["garbage"] += bad
        addr = (addr[0], addr[1])
        newest = None
        for msg in msgs:
            if self.address is not None and addr != self.address:
                self.dropped["foreign_address"] += 1
                continue
            if (msg.get_srcSystem(), msg.get_srcComponent()) != (self.target_system, self.target_component):
                self.dropped["foreign_system"] += 1
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                if self.address is None:
                    self.address = addr
                self.received["heartbeat"] += 1
                self.autopilot_id = int(msg.autopilot)
                self.custom_mode = int(msg.custom_mode)
                self.armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
                self.system_status = int(msg.system_status)
                self.heartbeat_time = now
            elif self.address is None:
                self.dropped["no_heartbeat_yet"] += 1
            elif kind == "COMMAND_ACK":
                if msg.target_system in (0, OWN_SYSTEM):
                    self.received["command_ack"] += 1
                    self.acks[int(msg.command)] = int(msg.result)
                else:
                    self.dropped["foreign_system"] += 1
            elif kind == "PARAM_VALUE":
                self.received["param_value"] += 1
                name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
                self.params[name.rstrip("\x00")] = float(msg.param_value)
            elif kind == "ODOMETRY":
                st = self._state(msg.time_usec * 1e-6, [msg.x, msg.y, msg.z], [msg.vx, msg.vy, msg.vz], msg.q,
                                 int(msg.child_frame_id), now)
                if st is not None:
                    self.received["odometry"] += 1
                    newest = st
            elif kind == "LOCAL_POSITION_NED":
                self._lpn = msg
                self.received["local_position_ned"] += 1
            elif kind == "ATTITUDE_QUATERNION":
                self.received["attitude_quaternion"] += 1
                lpn, self._lpn = self._lpn, None
                if lpn is not None:
                    st = self._state(msg.time_boot_ms * 1e-3, [lpn.x, lpn.y, lpn.z], [lpn.vx, lpn.vy, lpn.vz],
                                     [msg.q1, msg.q2, msg.q3, msg.q4], MAV_FRAME_LOCAL_NED, now)
                    newest = st if st is not None else newest
            else:
                self.dropped["ignored"] += 1
        return newest

    def _state(self, stamp, p, v, q, vframe, now) -> VehicleState | None:
        vals = (*p, *v, *q)
        if not all(math.isfinite(c) for c in vals) or math.fsum(c * c for c in vals[6:]) < 0.25:
            self.dropped["nonfinite"] += 1
            return None
        if vframe not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD):
            self.dropped["frame"] += 1
            return None
        if stamp <= self._stamp:
            self.dropped["out_of_order"] += 1
            return None
        if math.isfinite(self._stamp):  # states the vehicle sent every Ts that never arrived
            self.missing += max(0, int(round((stamp - self._stamp) / self.Ts)) - 1)
        self._stamp = stamp
        yaw_near = self.latest.x[8] if self.latest is not None else 0.0
        x = state_from_ned(p, v, q, yaw_near, vframe)
        return VehicleState(x, stamp, now)

    def poll(self) -> VehicleState | None:
        """Drain the socket; the newest valid state read now, or None."""
        return drain_newest(self, lambda: (*self.sock.recvfrom(4096), None), self.clock,
                            lambda data, addr, arrival, now: self.handle(data, addr, now))

    def wait(self, timeout: float) -> bool:
        return wait_readable(self.sock, timeout)

    @property
    def mode(self) -> str | None:
        return None if self.custom_mode is None else self.autopilot.mode_name(self.custom_mode)

    def stats(self) -> dict:
        return {"received": dict(self.received), "dropped": dict(self.dropped), "sent": dict(self.sent),
                "superseded": int(self.superseded), "missing": int(self.missing),
                "send_errors": int(self.send_errors)}

    def close(self) -> None:
        self.sock.close()
