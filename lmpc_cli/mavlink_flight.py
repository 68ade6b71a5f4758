r"""The real-time flight over MAVLink 2 against PX4: ``lmpc fly --plant mavlink://HOST:PORT``
(or ArduPilot Copter in GUIDED_NOGPS, ``--autopilot ardupilot``: the state requested with
``MAV_CMD_SET_MESSAGE_INTERVAL`` as LOCAL_POSITION_NED + ATTITUDE_QUATERNION, ``GUID_OPTIONS``
read and bit 3 required, no setpoint stream needed before the mode switch; docs/ardupilot.md).

The loop of :func:`lmpc_cli.realtime.fly_udp` (the step, its safety checks, its record and
its log are those of :mod:`lmpc_cli.flight`; the pacing, the tick phase, the prediction
while blind and the timing figures are the UDP loop's), with PX4's offboard sequence
around it (:mod:`lmpc_cli.plants.mavlink` is the wire):

1. *Connect.* Our ``HEARTBEAT`` every ``heartbeat_s`` until the vehicle's heartbeat and a
   state (``ODOMETRY``) arrive (timeout: aborted). The vehicle must be within
   ``start_tolerance_m`` of the plan's start ``plan.x[0]``.
2. *Setpoint stream.* Hover setpoints (zero deviation: level, hover thrust, the measured
   yaw) every Ts for ``prestream_s`` (> 1 s: PX4 refuses offboard before a stream of more
   than 2 Hz for 1 s).
3. *Offboard, then arm*: ``COMMAND_LONG`` ``DO_SET_MODE`` (offboard) and, unless the
   vehicle is already armed, ``COMPONENT_ARM_DISARM``; each resent up to
   :data:`COMMAND_TRIES` times until its ``COMMAND_ACK`` (refused or unanswered: aborted),
   the setpoints still streaming. A few more states fix the ticks' phase.
4. *Each tick*: as the UDP loop; the command is a ``SET_ATTITUDE_TARGET``; our heartbeat
   every ``heartbeat_s``. The vehicle leaving offboard, disarming, or falling silent
   (no heartbeat for ``vehicle_heartbeat_timeout_s``) ends the flight.

*Every end commands a safe mode* once offboard was requested (before that the vehicle stays
in the pilot's mode, ``safe_mode`` = ``none`` in the log): an aborted flight (stale state, safety box, tilt, the
vehicle's own mode change, Ctrl-C/SIGTERM, a solver fault) sends ``DO_SET_MODE``
``safe_mode`` (``land``, or ``hold`` = auto-loiter) :data:`SAFE_MODE_REPEAT` times and waits
up to ``safe_mode_ack_s`` for the acknowledgement (recorded); a completed flight hands the
vehicle to ``hold``. The vehicle is never disarmed in the air by this loop. If this process
dies, PX4 itself fails safe after ``COM_OF_LOSS_T`` without setpoints.
"""

from __future__ import annotations

import gc
import json
import math
import time
from typing import Callable

import numpy as np

from .artifacts import Flight, Plan
from .config import ExperimentConfig
from .controllers import make as make_controller
from .errors import ConfigError
from .flight import FlyOptions, Guard, Monitor, Record, checked_step, open_flight, signal_reason
from .models import discretize
from .plants import mavlink as mv
from .plants.link import restore_priority, set_realtime_priority
from .realtime import link_figures, loop_figures, next_tick, take_state, tick_phase
from .validate import nonnegative, positive

COMMAND_TRIES = 3
SAFE_MODE_REPEAT = 3
#: the defaults of the MAVLink flight's options (fly_mavlink and check_options)
SAFE_MODE, START_TOLERANCE_M, AUTOPILOT = "land", 0.5, "px4"
RESULTS = {0: "accepted", 1: "temporarily rejected", 2: "denied", 3: "unsupported", 4: "failed",
           5: "in progress", 6: "cancelled"}


def hover_thrust_of(cfg: ExperimentConfig) -> float:
    """The model's normalized hover thrust; ConfigError for a model that is not a PX4 quadrotor."""
    model = cfg.resolved.get("model", {})
    if model.get("kind") != "px4_quadrotor":
        raise ConfigError("--plant mavlink://: the plan's model must be a px4_quadrotor (inputs roll, pitch, "
                          f"yaw rate, thrust: configs/px4_quadrotor.yaml), got model.kind {model.get('kind')!r}")
    return float(model["hover_thrust"])


class _Session:
    """The offboard sequence's bookkeeping: paced setpoints, heartbeats, waiting on acks."""

    def __init__(self, vehicle: mv.MavlinkVehicle, Ts: float, heartbeat_s: float, clock, sleep, stopped):
        self.v, self.Ts, self.heartbeat_s, self.clock, self.sleep, self.stopped = \
            vehicle, Ts, heartbeat_s, clock, sleep, stopped
        self.next_hb = -math.inf
        self.next_sp = -math.inf
        self.arrivals: list[float] = []
        self.periodic: list[Callable[[], None]] = []  # sent with each heartbeat (stream and parameter requests)

    def heartbeat(self, now: float) -> None:
        if now >= self.next_hb:
            self.v.send_heartbeat()
            for send in self.periodic:
                send()
            self.next_hb = now + self.heartbeat_s

    def run(self, until: Callable[[], bool], timeout_s: float, setpoints: bool) -> bool:
        """Stream (hover setpoints when ``setpoints``) and heartbeats until ``until()`` or timeout."""
        t_end = self.clock() + timeout_s
        while True:
            now = self.clock()
            if until():
                return True
            if now >= t_end or self.stopped():
                return False
            self.heartbeat(now)
            if setpoints and now >= self.next_sp:
                self.v.send_setpoint(np.zeros(4))
                self.next_sp = max(self.next_sp + self.Ts, now)
            nxt = min(self.next_hb, self.next_sp if setpoints else math.inf, t_end)
            if self.v.wait(max(0.0, nxt - self.clock())):
                if self.v.poll() is not None:
                    self.arrivals.append(self.v.latest_time)

    def command(self, send: Callable[[], None], command: int, timeout_s: float) -> int | None:
        """Send a command (resent up to COMMAND_TRIES times) while streaming; its result or None."""
        for _ in range(COMMAND_TRIES):
            send()
            if self.run(lambda: command in self.v.acks, timeout_s, True):
                return self.v.acks[command]
            if self.stopped():
                return None
        return None


def check_options(safe_mode: str = SAFE_MODE, start_tolerance_m: float = START_TOLERANCE_M,
                  prestream_s: float | None = None, autopilot: str = AUTOPILOT) -> mv.Autopilot:
    """The MAVLink flight's options checked (ConfigError naming the option), the defaults
    :func:`fly_mavlink`'s; the Autopilot."""
    ap = mv.autopilot(autopilot)
    if safe_mode not in mv.SAFE_MODES:
        raise ConfigError(f"--safe-mode: expected one of {', '.join(mv.SAFE_MODES)}, got {safe_mode!r}")
    if positive(start_tolerance_m, "--start-tolerance") > 100.0:
        raise ConfigError(f"--start-tolerance: expected a number in (0, 100] m, got {start_tolerance_m!r}")
    if prestream_s is not None and nonnegative(prestream_s, "--pre-stream") > 60.0:
        raise ConfigError(f"--pre-stream: expected a number in [0, 60] s, got {prestream_s!r}")
    return ap


def fly_mavlink(plan: Plan, plan_sha256: str, cfg: ExperimentConfig, opts: FlyOptions, url: str,
                progress: Callable[[int, int], None] | None = None, *, handshake_timeout_s: float = 3.0,
                prestream_s: float | None = None, ack_timeout_s: float = 0.5, lock_states: int = 5,
                safe_mode: str = SAFE_MODE, start_tolerance_m: float = START_TOLERANCE_M, heartbeat_s: float = 0.5,
                vehicle_heartbeat_timeout_s: float = 3.0, safe_mode_ack_s: float = 0.1,
                autopilot: str = AUTOPILOT, rt_priority: int | None = None,
                vehicle: mv.MavlinkVehicle | None = None, controller=None,
                clock: Callable[[], float] = time.perf_counter,
                sleep: Callable[[float], None] = time.sleep) -> Flight:
    """Fly ``plan`` in real time against the PX4 vehicle at ``url`` (``mavlink://HOST:PORT``).

    As :func:`lmpc_cli.realtime.fly_udp` (same arguments, log and figures), plus the offboard
    sequence of the module docstring: ``prestream_s`` of setpoints before offboard,
    ``ack_timeout_s`` per command try, ``safe_mode`` (``land`` or ``hold``) on an abort,
    ``start_tolerance_m`` from the plan's start, ``vehicle``: an open
    :class:`~lmpc_cli.plants.mavlink.MavlinkVehicle` (tests). Raises ConfigError for a bad URL,
    a model that is not a PX4 quadrotor, or an unknown safe mode, before anything is sent.
    """
    mv.parse_url(url)
    hover_thrust = hover_thrust_of(cfg)
    ap = check_options(safe_mode, start_tolerance_m, prestream_s, autopilot)
    prestream_s = ap.prestream_s if prestream_s is None else float(prestream_s)
    tracker, solver, _, fault = open_flight(plan, plan_sha256, cfg, opts, controller, make_controller)
    if fault is not None:
        return fault
    safety, model = cfg.safety, plan.model
    K, n, m, Ts = plan.t.size, model.n, model.m, plan.Ts
    Ad, Bd, _ = discretize(model.A, model.B, model.G, Ts)
    monitor = Monitor(cfg, plan)
    rec = Record(plan, tracker, clock=clock)
    step_s, miss, fresh = rec.step_s, rec.deadline_miss, rec.fresh
    late = np.zeros(K)
    ran = np.zeros(K, dtype=bool)
    reason, phase = "", "connect"
    perf = clock
    own = vehicle is None
    vehicle = vehicle if vehicle is not None else mv.MavlinkVehicle(url, hover_thrust, Ts, clock=clock, autopilot=ap)
    vehicle.autopilot = ap
    old_sched = None
    acks: dict[str, str] = {}
    wall0 = perf()
    gc_enabled = gc.isenabled()
    guard = Guard(rec, Ts)
    try:
        with guard:
            caught = guard.caught
            stopped = lambda: caught["signal"] is not None  # noqa: E731
            tracker.step(0, plan.x[0])  # warm-up, off the clock
            if hasattr(tracker, "reset"):
                tracker.reset()
            gc.collect()
            gc.freeze()
            old_sched = set_realtime_priority(rt_priority)
            ses = _Session(vehicle, Ts, heartbeat_s, clock, sleep, stopped)
            ardupilot = ap.name == "ardupilot"
            if ardupilot:  # ArduPilot streams no ODOMETRY: ask for the state messages, read GUID_OPTIONS
                ses.periodic += [lambda: vehicle.request_interval(mv.MSG_ID_LOCAL_POSITION_NED, Ts),
                                 lambda: vehicle.request_interval(mv.MSG_ID_ATTITUDE_QUATERNION, Ts),
                                 lambda: vehicle.request_param("GUID_OPTIONS") if "GUID_OPTIONS" not in
                                 vehicle.params else None]
            ok = ses.run(lambda: vehicle.latest is not None and vehicle.custom_mode is not None
                         and (not ardupilot or "GUID_OPTIONS" in vehicle.params), handshake_timeout_s, False)
            ses.periodic = []
            x0 = vehicle.latest.x if vehicle.latest is not None else None
            if stopped():
                reason = signal_reason(caught["signal"], "before the flight started")
            elif vehicle.autopilot_id is not None and vehicle.autopilot_id != ap.mav_autopilot:
                other = {v.mav_autopilot: k for k, v in mv.AUTOPILOTS.items()}.get(vehicle.autopilot_id)
                reason = (f"the vehicle's heartbeat says autopilot {vehicle.autopilot_id}"
                          + (f" ({other}): fly it with --autopilot {other}" if other else "")
                          + f", not {ap.name} ({ap.mav_autopilot})")
            elif not ok and x0 is not None and vehicle.custom_mode is not None:
                reason = (f"no PARAM_VALUE of GUID_OPTIONS from the vehicle at {url} within "
                          f"{handshake_timeout_s:g} s")
            elif not ok:
                got = "a heartbeat" if vehicle.custom_mode is not None else "no heartbeat"
                reason = (f"no state from the vehicle at {url} within {handshake_timeout_s:g} s ({got}; "
                          + ", ".join(f"{k}: {v}" for k, v in sorted(vehicle.dropped.items())) + ")").replace(
                    "; )", ")")
            elif ardupilot and not int(vehicle.params["GUID_OPTIONS"]) & mv.GUID_OPTIONS_THRUST_AS_THRUST:
                reason = (f"the vehicle's GUID_OPTIONS is {int(vehicle.params['GUID_OPTIONS'])}: set bit 3 "
                          f"(add {mv.GUID_OPTIONS_THRUST_AS_THRUST}) so that SET_ATTITUDE_TARGET's thrust is "
                          "thrust, not a climb rate (docs/ardupilot.md)")
            elif np.linalg.norm(x0[0:3] - plan.x[0, 0:3]) > start_tolerance_m:
                reason = (f"the vehicle is {np.linalg.norm(x0[0:3] - plan.x[0, 0:3]):.2f} m from the plan's "
                          f"start (more than {start_tolerance_m:g} m): fly it there first")
            if not reason:
                phase = "setpoint stream"
                vehicle.yaw_sp = float(x0[8])
                ses.run(lambda: False, prestream_s, True)
                phase = "offboard"
                res = ses.command(lambda: vehicle.set_mode(ap.flight_mode), mv.MAV_CMD_DO_SET_MODE,
                                  ack_timeout_s)
                acks[ap.flight_mode] = RESULTS.get(res, "no answer") if res is not None else "no answer"
                if res != mv.MAV_RESULT_ACCEPTED:
                    reason = f"the vehicle refused {ap.flight_mode} ({acks[ap.flight_mode]})"
                elif not vehicle.armed:
                    phase = "arm"
                    res = ses.command(vehicle.arm, mv.MAV_CMD_COMPONENT_ARM_DISARM, ack_timeout_s)
                    acks["arm"] = RESULTS.get(res, "no answer") if res is not None else "no answer"
                    if res != mv.MAV_RESULT_ACCEPTED:
                        reason = f"the vehicle refused to arm ({acks['arm']})"
                if stopped():
                    reason = signal_reason(caught["signal"], "before the flight started")
            if not reason:
                phase = "flight"
                ses.arrivals = []
                # PX4's heartbeat (1 Hz) may report the new mode up to a second after the ack
                ses.run(lambda: len(ses.arrivals) > lock_states and vehicle.mode == ap.flight_mode and vehicle.armed,
                        max(1.5, 2 * heartbeat_s + 20 * lock_states * Ts), True)
                if len(ses.arrivals) <= lock_states:
                    reason = "no state stream from the vehicle after arming"
                elif vehicle.mode != ap.flight_mode or not vehicle.armed:
                    reason = (f"the vehicle acknowledged but reports {vehicle.mode}, "
                              f"{'armed' if vehicle.armed else 'disarmed'}")
            if not reason:
                t_a = tick_phase(np.array(ses.arrivals), Ts) + 0.5 * Ts
                t_first = t_a + math.ceil((perf() - t_a) / Ts + 1e-9) * Ts
                x_est, u_prev = vehicle.latest.x.copy(), np.zeros(m)
                w_hat = np.zeros(n)
                stamp_prev = None
                silent = 0
                gc.disable()
                wall0 = perf()
                k, next_report = 0, 10
                while k < K:
                    k, deadline, wake, lateness, x_est, stamp_prev = next_tick(
                        k, t_first, Ts, K, perf, sleep, rec, miss, Ad, Bd, x_est, u_prev, w_hat, stamp_prev)
                    t_k = k * Ts
                    if caught["signal"] is not None:
                        reason = signal_reason(caught["signal"], f"at t = {t_k:.2f} s")
                        break
                    late[k], ran[k] = lateness, True
                    st = vehicle.poll()
                    t_in = perf()
                    x_est, w_hat, stamp_prev = take_state(st, st.x if st is not None else None, k, Ts,
                                                          fresh, Ad, Bd, x_est, u_prev, w_hat, stamp_prev)
                    silent = 0 if st is not None else silent + 1
                    if silent >= safety.state_timeout_periods:
                        reason = (f"no fresh state from the vehicle at {silent} consecutive ticks (the newest is "
                                  f"{(wake - vehicle.latest_time) / Ts:.1f} periods old) at t = {t_k:.2f} s")
                        break
                    if vehicle.mode != ap.flight_mode or not vehicle.armed:
                        reason = (f"the vehicle left {ap.flight_mode} (now {vehicle.mode}, "
                                  f"{'armed' if vehicle.armed else 'disarmed'}) at t = {t_k:.2f} s")
                        break
                    if wake - vehicle.heartbeat_time > vehicle_heartbeat_timeout_s:
                        reason = f"no heartbeat from the vehicle for {vehicle_heartbeat_timeout_s:g} s at t = {t_k:.2f} s"
                        break
                    u, reason = checked_step(rec, monitor, k, x_est, t_in)
                    if reason is not None:
                        break
                    vehicle.send_setpoint(u)
                    t_out = perf()
                    step_s[k] = t_out - t_in
                    miss[k] = t_out - deadline > Ts
                    u_prev = u
                    ses.heartbeat(t_out)
                    k += 1
                    if progress is not None and (k >= next_report or k == K):
                        progress(k, K)
                        next_report = k + 10
    finally:
        restore_priority(old_sched)
        if gc_enabled:
            gc.enable()
        gc.unfreeze()
        reason = guard.reason or reason or ""
        end_mode = safe_mode if reason else "hold"
        if phase not in ("offboard", "arm", "flight"):
            end_mode = "none"  # offboard never requested: the vehicle stays in the pilot's hands
        else:
            for _ in range(SAFE_MODE_REPEAT):
                vehicle.set_mode(end_mode)
            t_end = perf() + safe_mode_ack_s
            while mv.MAV_CMD_DO_SET_MODE not in vehicle.acks and perf() < t_end:
                if vehicle.wait(t_end - perf()):
                    vehicle.poll()
            res = vehicle.acks.get(mv.MAV_CMD_DO_SET_MODE)
            acks[f"safe_mode_{end_mode}"] = RESULTS.get(res, "no answer") if res is not None else "no answer"
        link_stats = vehicle.stats()
        vehicle_mode = vehicle.mode
        if own:
            vehicle.close()
    wall = perf() - wall0
    k_done = rec.k_done
    extra = loop_figures(late, step_s, rec.solve_s, miss, fresh, ran, Ts, k_done, wall, opts.ideal)
    extra.update({
        "protocol": "mavlink2", "autopilot": ap.name, "phase_ended": phase, "safe_mode": end_mode,
        "rt_priority": -1 if rt_priority is None or old_sched is None else int(rt_priority),
        "acks": json.dumps(acks, sort_keys=True), "vehicle_mode_at_end": str(vehicle_mode),
        **link_figures(link_stats, "odometry", "setpoint"),
        "heartbeats_received": int(link_stats["received"].get("heartbeat", 0)),
    })
    dropped = {f"packets_dropped_{r}": int(c) for r, c in link_stats["dropped"].items()}
    return rec.log(plan, plan_sha256, cfg, opts, plant=str(url), solver=solver, reason=reason, extra=extra,
                   extra_after=dropped)
