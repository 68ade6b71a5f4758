"""A simulated PX4 vehicle behind MAVLink 2: ``lmpc sitl --protocol mavlink``.

The plant is the config's ``px4_quadrotor`` simulator (:mod:`lmpc_cli.vehicles.px4_quadrotor`:
the nonlinear quadrotor with PX4's inner attitude loop and thrust mapping), integrated in
real time; the wire is :mod:`lmpc_cli.plants.mavlink`. It accepts only what PX4 accepts
(:class:`Px4Endpoint`, no sockets):

* it starts disarmed in ``position`` mode at the local origin (the plan's start; a real
  vehicle would be hovering there under PX4's position control);
* ``MAV_CMD_DO_SET_MODE`` to offboard is refused (``MAV_RESULT_TEMPORARILY_REJECTED``)
  unless ``SET_ATTITUDE_TARGET`` setpoints have arrived above 2 Hz (no gap over 0.5 s)
  for at least ``prestream_s`` (1 s); hold (auto-loiter) and land are always accepted;
* arming (``MAV_CMD_COMPONENT_ARM_DISARM``) is refused (``MAV_RESULT_DENIED``) unless in
  offboard; disarming is accepted;
* in offboard and armed, each setpoint is applied at its arrival and held; after
  ``com_of_loss_t`` s (PX4's ``COM_OF_LOSS_T``, default 1 s) without one it fails safe:
  Hold for ``com_fail_act_t`` s (``COM_FAIL_ACT_T``, default 5 s), then ``failsafe``
  (``COM_OBL_RC_ACT``: ``land`` or ``hold``);
* in hold and land its own position loop flies (a PD on position through the same inner
  loop; land descends at 0.5 m/s and disarms ``land_depth`` m below where it started);
* it sends ``ODOMETRY`` (velocity in ``MAV_FRAME_BODY_FRD``, as PX4) every Ts and a
  ``HEARTBEAT`` (mode, armed) every ``heartbeat_s``, to the address of the newest valid
  message addressed to it (as PX4's UDP link learns its partner), and answers every
  command with ``COMMAND_ACK``;
* messages for another system, of unused types, or not MAVLink at all are counted and
  ignored; the outgoing states (and with ``impair_commands`` the incoming messages) suffer
  the seeded loss/delay/jitter of :func:`lmpc_cli.sitl.impair`.

:class:`ArduPilotEndpoint` is ArduPilot Copter's GUIDED_NOGPS instead (``autopilot="ardupilot"``).
"""

from __future__ import annotations

import gc
import math
import subprocess
import time
from collections import Counter
from typing import Callable

import numpy as np

from . import vehicles
from .config import ExperimentConfig
from .errors import ConfigError, RunTimeFailure
from .plants import mavlink as mv
from .plants.link import restore_priority, set_realtime_priority
from .sitl import (_check, _sendto, catch_signals, impair_command, open_socket, restore_signals, serve_loop,
                   spawn_listening)

SETPOINT_MAX_GAP_S = 0.5  # PX4: setpoints above 2 Hz


class Px4Endpoint:
    """The vehicle side: PX4's offboard rules, the plant, the replies (see the module)."""

    autopilot = mv.PX4
    initial_mode = "position"

    def __init__(self, plant, hover_thrust: float, Ts: float, *, com_of_loss_t: float = 1.0,
                 com_fail_act_t: float = 5.0, prestream_s: float = 1.0, failsafe: str = "land",
                 land_depth: float = 1.0, heartbeat_s: float = 1.0, system: int = mv.VEHICLE_SYSTEM,
                 component: int = mv.VEHICLE_COMPONENT):
        if failsafe not in mv.SAFE_MODES:
            raise ConfigError(f"sitl: failsafe must be one of {', '.join(mv.SAFE_MODES)}, got {failsafe!r}")
        self.plant, self.hover_thrust, self.Ts = plant, float(hover_thrust), float(Ts)
        self.com_of_loss_t, self.prestream_s, self.failsafe = float(com_of_loss_t), float(prestream_s), failsafe
        self.com_fail_act_t = float(com_fail_act_t)
        self._failsafe_action_at: float | None = None  # PX4 holds COM_FAIL_ACT_T s before the action
        self.land_depth, self.heartbeat_s = float(land_depth), float(heartbeat_s)
        self.system, self.component = system, component
        self.codec = mv.Codec(system, component)
        self.mode = self.initial_mode
        self.armed = False
        self.peer: tuple[str, int] | None = None
        self.u = np.zeros(4)
        self.plant.reset(np.zeros(9))
        self.hold_point = np.zeros(3)
        self._pos_i = np.zeros(3)
        self.z_start = 0.0
        self._t_int: float | None = None  # the plant is integrated up to this time (when armed)
        self._last_sp = -math.inf
        self._stream_start = -math.inf
        self._last_hb = -math.inf
        self._t0: float | None = None
        self.received: Counter = Counter()
        self.dropped: Counter = Counter()
        self.refused: Counter = Counter()
        self.acks_sent: Counter = Counter()
        self.failsafe_events = 0
        self.failsafe_log: list[tuple[float, float]] = []  # (last setpoint, failsafe), s
        self.mode_log: list[tuple[float, str, bool]] = []
        self.armed_s = 0.0
        self._out: list[tuple[bytes, tuple[str, int]]] = []

    # -- the plant
    def _integrate_to(self, t: float) -> None:
        if self._t_int is None:
            self._t_int = t
            return
        while t - self._t_int > 1e-7:
            dt = min(t - self._t_int, self.Ts)
            u = self._input(dt)
            try:
                self.plant.step(u, dt)
            except RunTimeFailure:
                self._set(t, "position", False)
                self.dropped["vehicle_crashed"] += 1
                return
            self.armed_s += dt
            self._t_int += dt
            if self.mode == "land" and self.plant.true_state[2] <= self.z_start - self.land_depth:
                self._set(self._t_int, "land", False)  # landed: PX4 disarms
                return

    def _input(self, dt: float) -> np.ndarray:
        """The plant's input over the next ``dt``: the setpoint in force, or the own loops'."""
        return self.u if self.mode == self.autopilot.flight_mode else self._position_loop(dt)

    def _position_loop(self, dt: float) -> np.ndarray:
        """PX4's hold/land flown here: a PID on position through the inner loop (deviation input;
        the integral, like PX4's, takes out the wind and the hover-thrust error)."""
        x = self.plant.true_state
        p, v, yaw = x[0:3], x[3:6], x[8]
        e = self.hold_point - p
        self._pos_i = np.clip(self._pos_i + e * dt, -2.0, 2.0)
        a = 2.5 * e - 2.8 * v + 1.5 * self._pos_i
        if self.mode == "land":
            a[2] = 2.0 * (-0.5 - v[2])
        c, s = math.cos(yaw), math.sin(yaw)
        ab = np.array([c * a[0] + s * a[1], -s * a[0] + c * a[1]])  # yaw-fixed frame
        return np.array([np.clip(-ab[1] / mv.G, -0.3, 0.3), np.clip(ab[0] / mv.G, -0.3, 0.3),
                         np.clip(-yaw, -0.5, 0.5), np.clip(a[2], -4.0, 4.0)])

    def _set(self, now: float, mode: str, armed: bool) -> None:
        if mode != self.mode or armed != self.armed:
            self.mode_log.append((now, mode, armed))
        if mode in ("hold", "land") and self.mode not in ("hold", "land"):
            self.hold_point = self.plant.true_state[0:3].copy()  # the integral persists (PX4's trim)
        self.mode, self.armed = mode, armed
        if not armed:
            self._t_int = None
        self._last_hb = -math.inf  # announce the change at once

    @property
    def custom_mode(self) -> int:
        return self.autopilot.custom_mode(self.mode)

    def stream_ok(self, now: float) -> bool:
        """Setpoints above 2 Hz for at least ``prestream_s``, the newest within 0.5 s."""
        return now - self._last_sp <= SETPOINT_MAX_GAP_S and now - self._stream_start >= self.prestream_s

    # -- events
    def on_datagram(self, data: bytes, addr, now: float) -> list[tuple[bytes, tuple[str, int]]]:
        """Act on one datagram at ``now`` (s); the replies to send."""
        msgs, bad = self.codec.decode(data)
        if bad:
            self.dropped["garbage"] += bad
        addr = (addr[0], addr[1])
        out = []
        for msg in msgs:
            kind = msg.get_type()
            target = getattr(msg, "target_system", None)
            if kind == "HEARTBEAT":
                self.received["heartbeat"] += 1
                self.peer = addr  # PX4's UDP link answers the newest sender
                continue
            if kind not in self.accepted_messages:
                self.dropped["ignored"] += 1
                continue
            if target != self.system or getattr(msg, "target_component", 0) not in (0, self.component):
                self.dropped["foreign_system"] += 1
                continue
            self.peer = addr
            self.received[kind.lower()] += 1
            if kind == "SET_ATTITUDE_TARGET":
                self._setpoint(msg, now)
            elif kind == "PARAM_REQUEST_READ":
                out += [(d, addr) for d in self._param(msg)]
            else:
                out.append((self._command(msg, now), addr))
        return out

    accepted_messages = ("SET_ATTITUDE_TARGET", "COMMAND_LONG")

    def _param(self, msg) -> list[bytes]:
        return []

    def _setpoint(self, msg, now: float) -> None:
        roll, pitch, _, yaw_rate, thrust = mv.attitude_setpoint_from(msg)
        vals = np.array([roll, pitch, yaw_rate, thrust])
        if not np.all(np.isfinite(vals)):
            self.dropped["nonfinite"] += 1
            return
        if now - self._last_sp > SETPOINT_MAX_GAP_S:
            self._stream_start = now
        self._last_sp = now
        if self.mode == "offboard" and self.armed:
            self._integrate_to(now)
        self.u = np.array([roll, pitch, yaw_rate, mv.thrust_from_normalized(thrust, self.hover_thrust)])

    def _command(self, msg, now: float) -> bytes:
        cmd, result = int(msg.command), mv.MAV_RESULT_ACCEPTED
        if self.armed:
            self._integrate_to(now)
        if cmd == mv.MAV_CMD_DO_SET_MODE:
            main, sub = int(msg.param2), int(msg.param3)
            if not int(msg.param1) & mv.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = mv.MAV_RESULT_DENIED
            elif main == mv.PX4_MAIN_OFFBOARD:
                self._failsafe_action_at = None
                if self.stream_ok(now):
                    self._set(now, "offboard", self.armed)
                else:
                    result = mv.MAV_RESULT_TEMPORARILY_REJECTED
                    self.refused["offboard_without_setpoint_stream"] += 1
            elif (main, sub) == mv.SAFE_MODES["hold"]:
                self._set(now, "hold", self.armed)
            elif (main, sub) == mv.SAFE_MODES["land"]:
                self._set(now, "land", self.armed)
            elif main == mv.PX4_MAIN_POSCTL:
                self._set(now, "position", self.armed)
            else:
                result = mv.MAV_RESULT_DENIED
        elif cmd == mv.MAV_CMD_NAV_LAND:
            self._set(now, "land", self.armed)
        elif cmd == mv.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 >= 0.5:
                if self.mode != "offboard":
                    result = mv.MAV_RESULT_DENIED
                    self.refused["arm_without_offboard"] += 1
                elif not self.armed:
                    self.z_start = float(self.plant.true_state[2])
                    self._set(now, "offboard", True)
                    self._t_int = now
            else:
                self._set(now, self.mode, False)
        else:
            result = mv.MAV_RESULT_DENIED
        if cmd == mv.MAV_CMD_DO_SET_MODE and result == mv.MAV_RESULT_ACCEPTED:
            self._failsafe_action_at = None  # a mode the user asked for ends the failsafe's delay
        self.acks_sent[(cmd, result)] += 1
        return self.codec.command_ack(cmd, result, msg.get_srcSystem(), msg.get_srcComponent())

    def _failsafe(self, now: float) -> None:
        """PX4's offboard loss: no setpoint for COM_OF_LOSS_T -> Hold (the failsafe), then after
        COM_FAIL_ACT_T (default 5 s, commander_params.yaml) the action COM_OBL_RC_ACT
        (``failsafe``); with COM_FAIL_ACT_T = 0 the action at once."""
        if self.mode == "offboard" and now - self._last_sp > self.com_of_loss_t:
            t_fs = self._last_sp + self.com_of_loss_t
            self._integrate_to(t_fs)
            self.failsafe_events += 1
            self.failsafe_log.append((self._last_sp, now))
            if self.com_fail_act_t > 0 and self.failsafe != "hold":
                self._set(now, "hold", True)
                self._failsafe_action_at = t_fs + self.com_fail_act_t
            else:
                self._set(now, self.failsafe, True)
        if self._failsafe_action_at is not None and now >= self._failsafe_action_at:
            self._failsafe_action_at = None
            if self.mode == "hold":
                self._integrate_to(now)
                self._set(now, self.failsafe, True)

    def state_message(self, x, now: float) -> bytes:
        """The state as this autopilot streams it: PX4's ODOMETRY (velocity in body FRD)."""
        return self.codec.odometry(x, int((now - self._t0) * 1e6) + 1)

    def on_tick(self, now: float) -> list[tuple[bytes, tuple[str, int], bool]]:
        """Advance to ``now``, apply the offboard-loss failsafe; (data, address, is_state) to send."""
        if self._t0 is None:
            self._t0 = now
        if self.armed:
            self._failsafe(now)
            if self.armed:
                self._integrate_to(now)
        out = []
        if self.peer is None:
            return out
        if now - self._last_hb >= self.heartbeat_s:
            self._last_hb = now
            status = mv.MAV_STATE_CRITICAL if self.failsafe_events and self.mode == self.failsafe else None
            out.append((self.codec.heartbeat(self.custom_mode, self.armed, status=status,
                                             autopilot_id=self.autopilot.mav_autopilot), self.peer, False))
        x = self.plant.measure()
        if np.all(np.isfinite(x)) and self.streaming(now):
            out.append((self.state_message(x, now), self.peer, True))
        return out

    def streaming(self, now: float) -> bool:
        return True


class ArduPilotEndpoint(Px4Endpoint):
    """ArduPilot Copter's GUIDED_NOGPS as the simulated vehicle (docs/ardupilot.md), each rule
    from ArduPilot's source:

    * it starts disarmed in ALT_HOLD; ``DO_SET_MODE`` (param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
      param2 = the mode number of ArduCopter/mode.h) to GUIDED_NOGPS (20), LAND (9), LOITER (5:
      hold, needs the position estimate it has from the motion capture), BRAKE, ALT_HOLD,
      STABILIZE is accepted at once, no setpoint stream needed; any other number fails
      (``MAV_RESULT_FAILED``), a base mode without the custom-mode flag is unsupported
      (GCS_Common.cpp ``_set_mode_common``);
    * arming is accepted in every one of these modes but LAND and BRAKE (their
      ``allows_arming`` is false in ArduCopter/mode.h), refused (``MAV_RESULT_FAILED``) there;
    * ``SET_ATTITUDE_TARGET`` is ignored outside GUIDED/GUIDED_NOGPS, and refused with the thrust
      ignored, the body rates partly ignored or a non-unit quaternion
      (GCS_MAVLink_Copter.cpp handle_message_set_attitude_target); its ``thrust`` is the
      throttle with the angle boost when ``GUID_OPTIONS`` has bit 3 (8), else a climb rate
      (0.5 = hold altitude, 0/1 = WPNAV_SPEED_DN/UP);
    * ``GUID_TIMEOUT`` (3 s) after the last setpoint it levels at the current yaw and holds its
      altitude on a climb rate of 0 (mode_guided.cpp angle_control_run): the mode does not
      change, the vehicle drifts with the wind;
    * it streams ``LOCAL_POSITION_NED`` + ``ATTITUDE_QUATERNION`` (no ``ODOMETRY``) only once
      ``MAV_CMD_SET_MESSAGE_INTERVAL`` asked for them, answers ``PARAM_REQUEST_READ`` of
      GUID_OPTIONS and GUID_TIMEOUT with ``PARAM_VALUE``.
    """

    autopilot = mv.ARDUPILOT
    initial_mode = "alt_hold"
    accepted_messages = ("SET_ATTITUDE_TARGET", "COMMAND_LONG", "PARAM_REQUEST_READ")
    WPNAV_SPEED_UP, WPNAV_SPEED_DN = 2.5, 1.5  # m/s, ArduCopter's defaults (AC_WPNav)

    def __init__(self, plant, hover_thrust: float, Ts: float, *, guid_timeout: float = 3.0,
                 guid_options: int = mv.GUID_OPTIONS_THRUST_AS_THRUST, **kw):
        kw.pop("com_of_loss_t", None), kw.pop("failsafe", None), kw.pop("com_fail_act_t", None)
        super().__init__(plant, hover_thrust, Ts, **kw)
        self.guid_timeout, self.guid_options = float(guid_timeout), int(guid_options)
        self.intervals: dict[int, float] = {}  # message id -> interval, s
        self.timed_out = False
        self.guided_timeouts = 0
        self._climb_rate = 0.0
        self._next_state = -math.inf

    def _input(self, dt: float) -> np.ndarray:
        if self.mode == "guided_nogps" and not self.timed_out and self.guid_options & mv.GUID_OPTIONS_THRUST_AS_THRUST:
            return self.u
        if self.mode == "guided_nogps":  # level, the commanded (or zero) climb rate, its own vertical loop
            x = self.plant.true_state
            roll, pitch = (0.0, 0.0) if self.timed_out else (self.u[0], self.u[1])
            climb = 0.0 if self.timed_out else self._climb_rate
            return np.array([roll, pitch, 0.0 if self.timed_out else self.u[2],
                             np.clip(2.0 * (climb - x[5]), -4.0, 4.0)])
        return self._position_loop(dt)

    def _setpoint(self, msg, now: float) -> None:
        if self.mode not in ("guided", "guided_nogps"):
            self.refused["setpoint_outside_guided"] += 1
            return
        tm = int(msg.type_mask)
        rates = tm & (mv.ROLL_RATE_IGNORE | mv.PITCH_RATE_IGNORE | mv.YAW_RATE_IGNORE)
        q = np.asarray(msg.q, dtype=float)
        if (tm & mv.THROTTLE_IGNORE or rates not in (0, 7) or not np.all(np.isfinite(q))
                or (not tm & mv.ATTITUDE_IGNORE and abs(np.linalg.norm(q) - 1.0) > 1e-3)):
            self.refused["setpoint_ill_defined"] += 1
            return
        if self.armed:
            self._integrate_to(now)
        roll, pitch, _, _, thrust = mv.attitude_setpoint_from(msg)
        yaw_rate = 0.0 if rates == 7 else -float(msg.body_yaw_rate)
        x = self.plant.true_state
        if self.guid_options & mv.GUID_OPTIONS_THRUST_AS_THRUST:  # throttle with the angle boost
            boost = 1.0 / max(0.1, math.cos(x[6]) * math.cos(x[7]))
            t_dev = mv.G * min(1.0, max(-1.0, thrust)) * boost / self.hover_thrust - mv.G
        else:  # a climb rate (ArduCopter's conversion)
            t = min(1.0, max(0.0, thrust))
            self._climb_rate = (t - 0.5) * 2 * (self.WPNAV_SPEED_UP if t > 0.5 else self.WPNAV_SPEED_DN)
            t_dev = 0.0
        # the setpoint's yaw (no rate feed-forward): the plant's yaw-rate input steers to it
        yaw_sp = mv.unwrap(mv.attitude_from_ned(msg.q)[2], x[8])
        self.u = np.array([roll, pitch, yaw_rate if rates == 0 else np.clip(2.0 * (yaw_sp - x[8]), -1.0, 1.0),
                           t_dev])
        self._last_sp = now
        self.timed_out = False

    def _param(self, msg) -> list[bytes]:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        values = {"GUID_OPTIONS": self.guid_options, "GUID_TIMEOUT": self.guid_timeout}
        if name not in values:
            self.dropped["unknown_param"] += 1
            return []
        return [self.codec.param_value(name, values[name])]

    def _command(self, msg, now: float) -> bytes:
        cmd, result = int(msg.command), mv.MAV_RESULT_ACCEPTED
        if self.armed:
            self._integrate_to(now)
        if cmd == mv.MAV_CMD_DO_SET_MODE:
            number = int(msg.param2)
            if not int(msg.param1) & mv.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = mv.MAV_RESULT_UNSUPPORTED  # GCS_Common.cpp _set_mode_common: custom modes only
            elif number not in mv.AP_MODE_NAMES:
                result = mv.MAV_RESULT_FAILED       # set_mode() refused
            else:
                mode = mv.AP_MODE_NAMES[number]
                if mode == "guided_nogps" and self.mode != "guided_nogps":
                    self.u = np.zeros(4)  # angle_control_start: level, current yaw, climb rate 0
                    self._climb_rate, self._last_sp, self.timed_out = 0.0, now, False
                self._set(now, mode, self.armed)
        elif cmd == mv.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, interval_us = int(msg.param1), float(msg.param2)
            if mid not in (mv.MSG_ID_LOCAL_POSITION_NED, mv.MSG_ID_ATTITUDE_QUATERNION):
                result = mv.MAV_RESULT_FAILED
            elif interval_us < 0:
                self.intervals.pop(mid, None)
            else:
                self.intervals[mid] = interval_us * 1e-6 if interval_us > 0 else 0.1
        elif cmd == mv.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 >= 0.5:
                if self.mode in ("land", "brake"):  # ModeLand/ModeBrake::allows_arming() is false
                    result = mv.MAV_RESULT_FAILED
                    self.refused[f"arm_in_{self.mode}"] += 1
                elif not self.armed:
                    self.z_start = float(self.plant.true_state[2])
                    self._set(now, self.mode, True)
                    self._t_int = now
            else:
                self._set(now, self.mode, False)
        else:
            result = mv.MAV_RESULT_UNSUPPORTED
        self.acks_sent[(cmd, result)] += 1
        return self.codec.command_ack(cmd, result, msg.get_srcSystem(), msg.get_srcComponent())

    def _failsafe(self, now: float) -> None:
        if self.mode == "guided_nogps" and not self.timed_out and now - self._last_sp > self.guid_timeout:
            self._integrate_to(self._last_sp + self.guid_timeout)
            self.timed_out = True
            self.guided_timeouts += 1
            self.failsafe_events += 1
            self.failsafe_log.append((self._last_sp, now))

    def streaming(self, now: float) -> bool:
        if len(self.intervals) < 2 or now < self._next_state - 1e-4:
            return False
        self._next_state = max(self._next_state + max(self.intervals.values()), now)
        return True

    def state_message(self, x, now: float) -> bytes:
        return self.codec.local_position_attitude(x, int((now - self._t0) * 1e3) + 1)


def make_endpoint(cfg: ExperimentConfig, seed: int = 0, ideal: bool = False, autopilot: str = "px4",
                  **kw) -> Px4Endpoint:
    """The endpoint of a ``px4_quadrotor`` config (ConfigError for another vehicle), with the
    rules of ``autopilot`` (``px4`` or ``ardupilot``)."""
    if cfg.resolved["model"].get("kind") != "px4_quadrotor":
        raise ConfigError("sitl --protocol mavlink: the config's model.kind must be px4_quadrotor, got "
                          f"{cfg.resolved['model'].get('kind')!r}")
    cls = {"px4": Px4Endpoint, "ardupilot": ArduPilotEndpoint}[mv.autopilot(autopilot).name]
    plant = vehicles.make_plant(cfg, cfg.model, cfg.controller.Ts, seed=seed, ideal=ideal)
    return cls(plant, cfg.resolved["model"]["hover_thrust"], cfg.controller.Ts, **kw)


def serve(cfg: ExperimentConfig, port: int, host: str = "127.0.0.1", seed: int = 0, loss: float = 0.0,
          delay: float = 0.0, jitter: float = 0.0, duration: float | None = None, ideal: bool = False,
          stop_event=None, *, impair_commands: bool = False, com_of_loss_t: float = 1.0, failsafe: str = "land",
          com_fail_act_t: float = 5.0, autopilot: str = "px4", guid_timeout: float = 3.0,
          guid_options: int = mv.GUID_OPTIONS_THRUST_AS_THRUST, rt_priority: int | None = None,
          ready: Callable[[str, int], None] | None = None) -> dict:
    """Run the simulated PX4 (or ArduPilot, ``autopilot``) vehicle on ``mavlink://host:port``
    in real time; its statistics. ``rt_priority``: SCHED_FIFO if permitted."""
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ConfigError(f"sitl: port must be an integer in 0..65535, got {port!r}")
    loss = _check(loss, "loss", 0.0, 1.0, hi_open=True)
    delay = _check(delay, "delay", 0.0, 10.0)
    jitter = _check(jitter, "jitter", 0.0, 10.0)
    com_of_loss_t = _check(com_of_loss_t, "com_of_loss_t", 0.0, 60.0)   # PX4's range (commander_params.yaml)
    com_fail_act_t = _check(com_fail_act_t, "com_fail_act_t", 0.0, 25.0)
    guid_timeout = _check(guid_timeout, "guid_timeout", 0.1, 5.0)       # ArduCopter's GUID_TIMEOUT range
    if isinstance(guid_options, bool) or not isinstance(guid_options, int) or guid_options < 0:
        raise ConfigError(f"sitl: guid_options must be a non-negative integer, got {guid_options!r}")
    ap = mv.autopilot(autopilot, "sitl: autopilot")
    if duration is not None:
        duration = _check(duration, "duration", 0.0, math.inf)
    Ts = cfg.controller.Ts
    kw = (dict(com_of_loss_t=com_of_loss_t, failsafe=failsafe, com_fail_act_t=com_fail_act_t) if ap.name == "px4"
          else dict(guid_timeout=guid_timeout, guid_options=guid_options))
    ep = make_endpoint(cfg, seed=seed, ideal=ideal, autopilot=ap.name, **kw)
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(7,)))
    sock = open_socket(host, port)
    bound = sock.getsockname()
    flag = {"stop": None}
    old = catch_signals(flag)
    st: Counter = Counter()
    clock = time.perf_counter
    gc.collect()

    def receive(in_q: list, counter: int) -> int:
        while True:  # drain
            try:
                data, addr = sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                ep.dropped["refused"] += 1
                continue
            t = clock()
            if impair_commands:
                taken, counter = impair_command(rng, loss, delay, jitter, in_q, st, counter,
                                                lambda d, c: (t + d, c, data, addr))
                if taken:
                    continue
            for reply, to in ep.on_datagram(data, addr, t):
                _sendto(sock, reply, to, st)
        return counter

    def deliver(entry: tuple) -> None:
        t_due, _, data, addr = entry
        for reply, to in ep.on_datagram(data, addr, t_due):
            _sendto(sock, reply, to, st)

    old_sched = set_realtime_priority(rt_priority)
    try:
        t0 = serve_loop(sock, ep, Ts, ready, flag, stop_event, duration, rng, loss, delay, jitter, st, receive, deliver)
    finally:
        restore_priority(old_sched)
        sock.close()
        restore_signals(old)
    return {
        "protocol": "mavlink", "autopilot": ap.name, "host": bound[0], "port": int(bound[1]), "Ts": Ts,
        "ticks": st["ticks"], "overruns": st["overruns"], "states_sent": st["states_sent"],
        "states_lost_injected": st["states_lost_injected"], "commands_lost_injected": st["commands_lost_injected"],
        "send_errors": st["send_errors"], "received": dict(ep.received), "dropped": dict(ep.dropped),
        "refused": dict(ep.refused), "acks": {f"{c}:{r}": n for (c, r), n in ep.acks_sent.items()},
        "failsafe_events": ep.failsafe_events, "mode": ep.mode, "armed": ep.armed,
        "failsafe_after_last_setpoint_s": [round(b - a, 4) for a, b in ep.failsafe_log],
        "modes": [[round(t - t0, 3), m, a] for t, m, a in ep.mode_log], "armed_s": ep.armed_s,
        "duration_s": clock() - t0, "stopped_by": flag["stop"],
        "guided_timeouts": getattr(ep, "guided_timeouts", 0),
        "rt_priority": rt_priority if old_sched is not None else None,
    }


def spawn(config, *args: str, timeout: float = 30.0, **popen) -> tuple[subprocess.Popen, str]:
    """Start ``lmpc sitl --protocol mavlink --config CONFIG --port 0 ARGS`` as its own process;
    (process, ``mavlink://HOST:PORT``) once it listens (its stdout: the statistics, JSON)."""
    return spawn_listening(["--protocol", "mavlink", "--config", str(config), "--port", "0", *args], "mavlink",
                           "lmpc sitl --protocol mavlink", timeout, popen)
