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
  ``com_of_loss_t`` s (PX4's ``COM_OF_LOSS_T``, default 1 s) without one it fails safe to
  ``failsafe`` (``land``, PX4's usual ``COM_OBL_RC_ACT`` without RC, or ``hold``);
* in hold and land its own position loop flies (a PD on position through the same inner
  loop; land descends at 0.5 m/s and disarms ``land_depth`` m below where it started);
* it sends ``ODOMETRY`` (velocity in ``MAV_FRAME_BODY_FRD``, as PX4) every Ts and a
  ``HEARTBEAT`` (mode, armed) every ``heartbeat_s``, to the address of the newest valid
  message addressed to it (as PX4's UDP link learns its partner), and answers every
  command with ``COMMAND_ACK``;
* messages for another system, of unused types, or not MAVLink at all are counted and
  ignored; the outgoing states (and with ``impair_commands`` the incoming messages) suffer
  the seeded loss/delay/jitter of :func:`lmpc_cli.sitl.impair`.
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
from .sitl import (_check, _sendto, catch_signals, impair_command, open_socket, restore_signals, serve_loop,
                   spawn_listening)

SETPOINT_MAX_GAP_S = 0.5  # PX4: setpoints above 2 Hz


class Px4Endpoint:
    """The vehicle side: PX4's offboard rules, the plant, the replies (see the module)."""

    def __init__(self, plant, hover_thrust: float, Ts: float, *, com_of_loss_t: float = 1.0,
                 prestream_s: float = 1.0, failsafe: str = "land", land_depth: float = 1.0,
                 heartbeat_s: float = 1.0, system: int = mv.VEHICLE_SYSTEM, component: int = mv.VEHICLE_COMPONENT):
        if failsafe not in mv.SAFE_MODES:
            raise ConfigError(f"sitl: failsafe must be one of {', '.join(mv.SAFE_MODES)}, got {failsafe!r}")
        self.plant, self.hover_thrust, self.Ts = plant, float(hover_thrust), float(Ts)
        self.com_of_loss_t, self.prestream_s, self.failsafe = float(com_of_loss_t), float(prestream_s), failsafe
        self.land_depth, self.heartbeat_s = float(land_depth), float(heartbeat_s)
        self.system, self.component = system, component
        self.codec = mv.Codec(system, component)
        self.mode = "position"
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
            u = self.u if self.mode == "offboard" else self._position_loop(dt)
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
        if self.mode == "offboard":
            return mv.OFFBOARD_MODE
        if self.mode in mv.SAFE_MODES:
            return mv.px4_custom_mode(*mv.SAFE_MODES[self.mode])
        return mv.px4_custom_mode(mv.PX4_MAIN_POSCTL)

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
            if kind not in ("SET_ATTITUDE_TARGET", "COMMAND_LONG"):
                self.dropped["ignored"] += 1
                continue
            if target != self.system or getattr(msg, "target_component", 0) not in (0, self.component):
                self.dropped["foreign_system"] += 1
                continue
            self.peer = addr
            self.received[kind.lower()] += 1
            if kind == "SET_ATTITUDE_TARGET":
                self._setpoint(msg, now)
            else:
                out.append((self._command(msg, now), addr))
        return out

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
        self.acks_sent[(cmd, result)] += 1
        return self.codec.command_ack(cmd, result, msg.get_srcSystem(), msg.get_srcComponent())

    def on_tick(self, now: float) -> list[tuple[bytes, tuple[str, int], bool]]:
        """Advance to ``now``, apply the offboard-loss failsafe; (data, address, is_state) to send."""
        if self._t0 is None:
            self._t0 = now
        if self.armed:
            if self.mode == "offboard" and now - self._last_sp > self.com_of_loss_t:
                self._integrate_to(self._last_sp + self.com_of_loss_t)
                self.failsafe_events += 1
                self.failsafe_log.append((self._last_sp, now))
                self._set(now, self.failsafe, True)
            if self.armed:
                self._integrate_to(now)
        out = []
        if self.peer is None:
            return out
        if now - self._last_hb >= self.heartbeat_s:
            self._last_hb = now
            status = mv.MAV_STATE_CRITICAL if self.failsafe_events and self.mode == self.failsafe else None
            out.append((self.codec.heartbeat(self.custom_mode, self.armed, status=status), self.peer, False))
        x = self.plant.measure()
        if np.all(np.isfinite(x)):
            out.append((self.codec.odometry(x, int((now - self._t0) * 1e6) + 1), self.peer, True))
        return out


def make_endpoint(cfg: ExperimentConfig, seed: int = 0, ideal: bool = False, **kw) -> Px4Endpoint:
    """The endpoint of a ``px4_quadrotor`` config (ConfigError for another vehicle)."""
    if cfg.resolved["model"].get("kind") != "px4_quadrotor":
        raise ConfigError("sitl --protocol mavlink: the config's model.kind must be px4_quadrotor, got "
                          f"{cfg.resolved['model'].get('kind')!r}")
    plant = vehicles.make_plant(cfg, cfg.model, cfg.controller.Ts, seed=seed, ideal=ideal)
    return Px4Endpoint(plant, cfg.resolved["model"]["hover_thrust"], cfg.controller.Ts, **kw)


def serve(cfg: ExperimentConfig, port: int, host: str = "127.0.0.1", seed: int = 0, loss: float = 0.0,
          delay: float = 0.0, jitter: float = 0.0, duration: float | None = None, ideal: bool = False,
          stop_event=None, *, impair_commands: bool = False, com_of_loss_t: float = 1.0, failsafe: str = "land",
          ready: Callable[[str, int], None] | None = None) -> dict:
    """Run the simulated PX4 vehicle on ``mavlink://host:port`` in real time; its statistics."""
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ConfigError(f"sitl: port must be an integer in 0..65535, got {port!r}")
    loss = _check(loss, "loss", 0.0, 1.0, hi_open=True)
    delay = _check(delay, "delay", 0.0, 10.0)
    jitter = _check(jitter, "jitter", 0.0, 10.0)
    com_of_loss_t = _check(com_of_loss_t, "com_of_loss_t", 0.0, 60.0)
    if duration is not None:
        duration = _check(duration, "duration", 0.0, math.inf)
    Ts = cfg.controller.Ts
    ep = make_endpoint(cfg, seed=seed, ideal=ideal, com_of_loss_t=com_of_loss_t, failsafe=failsafe)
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

    try:
        t0 = serve_loop(sock, ep, Ts, ready, flag, stop_event, duration, rng, loss, delay, jitter, st, receive, deliver)
    finally:
        sock.close()
        restore_signals(old)
    return {
        "protocol": "mavlink", "host": bound[0], "port": int(bound[1]), "Ts": Ts,
        "ticks": st["ticks"], "overruns": st["overruns"], "states_sent": st["states_sent"],
        "states_lost_injected": st["states_lost_injected"], "commands_lost_injected": st["commands_lost_injected"],
        "send_errors": st["send_errors"], "received": dict(ep.received), "dropped": dict(ep.dropped),
        "refused": dict(ep.refused), "acks": {f"{c}:{r}": n for (c, r), n in ep.acks_sent.items()},
        "failsafe_events": ep.failsafe_events, "mode": ep.mode, "armed": ep.armed,
        "failsafe_after_last_setpoint_s": [round(b - a, 4) for a, b in ep.failsafe_log],
        "modes": [[round(t - t0, 3), m, a] for t, m, a in ep.mode_log], "armed_s": ep.armed_s,
        "duration_s": clock() - t0, "stopped_by": flag["stop"],
    }


def spawn(config, *args: str, timeout: float = 30.0, **popen) -> tuple[subprocess.Popen, str]:
    """Start ``lmpc sitl --protocol mavlink --config CONFIG --port 0 ARGS`` as its own process;
    (process, ``mavlink://HOST:PORT``) once it listens (its stdout: the statistics, JSON)."""
    return spawn_listening(["--protocol", "mavlink", "--config", str(config), "--port", "0", *args], "mavlink",
                           "lmpc sitl --protocol mavlink", timeout, popen)
