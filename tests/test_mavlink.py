"""The MAVLink plant (issue 17): frames, the wire, PX4's offboard rules in the SITL, the
flight loop over it. Everything on 127.0.0.1."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from lmpc_cli import frames, sitl_mavlink  # noqa: E402
from lmpc_cli.artifacts import read_plan, sha256, write_flight, read_flight  # noqa: E402
from lmpc_cli.config import load_config  # noqa: E402
from lmpc_cli.errors import ConfigError  # noqa: E402
from lmpc_cli.flight import FlyOptions  # noqa: E402
from lmpc_cli.mavlink_flight import fly_mavlink  # noqa: E402
from lmpc_cli.metrics import tracking_errors  # noqa: E402
from lmpc_cli.plants import mavlink as mv  # noqa: E402
from lmpc_cli.frames import rotation  # noqa: E402

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "px4_quadrotor.yaml"
VEH = ("127.0.0.1", 14580)


# ----------------------------------------------------------------------------- frames

def test_constants_match_pymavlink():
    from pymavlink.dialects.v20 import common as m
    for name in ("MAV_FRAME_LOCAL_NED", "MAV_FRAME_BODY_FRD", "MAV_CMD_NAV_LAND", "MAV_CMD_DO_SET_MODE",
                 "MAV_CMD_COMPONENT_ARM_DISARM", "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED", "MAV_MODE_FLAG_SAFETY_ARMED",
                 "MAV_RESULT_ACCEPTED", "MAV_RESULT_TEMPORARILY_REJECTED", "MAV_RESULT_DENIED",
                 "MAV_TYPE_QUADROTOR", "MAV_TYPE_ONBOARD_CONTROLLER", "MAV_AUTOPILOT_PX4",
                 "MAV_AUTOPILOT_ARDUPILOTMEGA", "MAV_ESTIMATOR_TYPE_AUTOPILOT", "MAV_STATE_ACTIVE",
                 "MAV_CMD_SET_MESSAGE_INTERVAL", "MAV_RESULT_FAILED", "MAV_RESULT_UNSUPPORTED",
                 "MAV_PARAM_TYPE_INT32"):
        assert getattr(mv, name) == getattr(m, name), name
    assert mv.TYPE_MASK == (m.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                            | m.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)
    assert mv.TYPE_MASK_ARDUPILOT == mv.TYPE_MASK | m.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
    assert (mv.THROTTLE_IGNORE, mv.ATTITUDE_IGNORE) == (m.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE,
                                                        m.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
    assert (mv.MSG_ID_LOCAL_POSITION_NED, mv.MSG_ID_ATTITUDE_QUATERNION) == (
        m.MAVLINK_MSG_ID_LOCAL_POSITION_NED, m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)


def test_mode_numbers_from_the_autopilots_sources():
    # PX4 px4_custom_mode.h: main mode in byte 2, sub mode in byte 3 of custom_mode
    assert mv.PX4.custom_mode("offboard") == 6 << 16
    assert mv.PX4.custom_mode("hold") == (4 << 16) | (3 << 24) and mv.PX4.custom_mode("land") == (4 << 16) | (6 << 24)
    assert mv.PX4.set_mode_params("offboard") == (1, 6, 0) and mv.PX4.set_mode_params("land") == (1, 4, 6)
    # ArduCopter mode.h: the mode number is custom_mode; DO_SET_MODE param2
    assert mv.ARDUPILOT.custom_mode("guided_nogps") == 20 and mv.ARDUPILOT.custom_mode("land") == 9
    assert mv.ARDUPILOT.custom_mode("hold") == 5 and mv.ARDUPILOT.set_mode_params("guided_nogps") == (1, 20)
    assert mv.ARDUPILOT.mode_name(20) == "guided_nogps" and mv.PX4.mode_name(6 << 16) == "offboard"
    # ArduPilot's throttle is raised by the angle boost 1/cos(tilt): we send it pre-multiplied
    assert mv.ARDUPILOT.thrust(0.0, 0.5, 0.2, 0.1) == pytest.approx(0.5 * math.cos(0.2) * math.cos(0.1))
    assert mv.PX4.thrust(0.0, 0.5, 0.2, 0.1) == 0.5
    with pytest.raises(ConfigError, match="--autopilot"):
        mv.autopilot("inav")


def test_known_displacement_each_way():
    # the package's (x, y, z up) = (North, West, Up)
    np.testing.assert_array_equal(mv.vector_to_ned([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])
    np.testing.assert_array_equal(mv.vector_from_ned([1.0, -2.0, -3.0]), [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(mv.vector_to_ned([0.0, 0.0, 1.0]), [0.0, 0.0, -1.0])  # up is -down


def test_known_rotations_each_way():
    # yaw +90 deg in the package (nose to +y = West) is yaw -90 deg in NED
    q = mv.attitude_to_ned(0.0, 0.0, math.pi / 2)
    np.testing.assert_allclose(q, [math.cos(math.pi / 4), 0, 0, -math.sin(math.pi / 4)], atol=1e-15)
    np.testing.assert_allclose(mv.attitude_from_ned(q), (0.0, 0.0, math.pi / 2), atol=1e-12)
    # pitch +0.1 (nose down, thrust to +x) is FRD pitch -0.1 (nose down); roll keeps its sign
    np.testing.assert_allclose(frames.quaternion_to_euler(mv.attitude_to_ned(0.2, 0.1, 0.0)), (0.2, -0.1, 0.0),
                               atol=1e-12)
    # the thrust axis: package pitch +0.1 tilts body up toward +x = North; in NED body z (down)
    # points toward -North: R_ned @ (0, 0, -1) has a +North component
    R = frames.quaternion_to_matrix(mv.attitude_to_ned(0.0, 0.1, 0.0))
    assert (R @ [0, 0, -1.0])[0] == pytest.approx(math.sin(0.1))
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform([-1, -1, -3], [1, 1, 3])
        Rn = frames.quaternion_to_matrix(mv.attitude_to_ned(*a))
        np.testing.assert_allclose(Rn, mv.P @ rotation(*a) @ mv.P, atol=1e-12)
        np.testing.assert_allclose(mv.attitude_from_ned(mv.attitude_to_ned(*a)), a, atol=1e-12)


def test_state_through_odometry_both_velocity_frames():
    x = np.array([1.0, -0.5, 2.0, 0.3, -0.2, 0.1, 0.05, -0.1, 3.0])
    a, b = mv.Codec(1, 1), mv.Codec(245, 191)
    for body in (True, False):
        (msg,), bad = b.decode(a.odometry(x, 123, body_velocity=body))
        assert bad == 0 and msg.frame_id == mv.MAV_FRAME_LOCAL_NED
        got = mv.state_from_ned([msg.x, msg.y, msg.z], [msg.vx, msg.vy, msg.vz], msg.q, 3.0, msg.child_frame_id)
        np.testing.assert_allclose(got, x, atol=1e-6)  # float32 on the wire
    # facing West (package yaw +90 deg), moving North at 1 m/s: FRD body velocity is to the right
    (msg,), _ = b.decode(a.odometry([0, 0, 0, 1.0, 0, 0, 0, 0, math.pi / 2], 1))
    np.testing.assert_allclose([msg.vx, msg.vy, msg.vz], [0.0, 1.0, 0.0], atol=1e-6)


def test_yaw_unwrapped_and_thrust_mapping():
    assert mv.unwrap(-math.pi + 0.01, math.pi - 0.01) == pytest.approx(math.pi + 0.01)
    assert mv.thrust_to_normalized(0.0, 0.5) == 0.5
    assert mv.thrust_to_normalized(mv.G, 0.5) == 1.0 and mv.thrust_to_normalized(-2 * mv.G, 0.5) == 0.0
    assert mv.thrust_from_normalized(mv.thrust_to_normalized(1.3, 0.45), 0.45) == pytest.approx(1.3)


def test_setpoint_round_trip():
    a, b = mv.Codec(245, 191), mv.Codec(1, 1)
    (msg,), _ = b.decode(a.attitude_target(0.1, -0.2, 0.3, 0.4, 0.55, 1, 1))
    assert msg.type_mask == mv.TYPE_MASK and msg.target_system == 1
    np.testing.assert_allclose(mv.attitude_setpoint_from(msg), (0.1, -0.2, 0.3, 0.4, 0.55), atol=1e-6)


def test_url():
    assert mv.parse_url("mavlink://127.0.0.1:14580") == ("127.0.0.1", 14580, 1, 1)
    assert mv.parse_url("mavlink://:14540?sysid=2") == ("", 14540, 2, 1)
    assert mv.parse_url("mavlink://127.0.0.1:14540?listen=1") == ("@127.0.0.1", 14540, 1, 1)
    for bad in ("udp://x:1", "mavlink://h", "mavlink://h:1?sysid=0", "mavlink://h:1?sysid=x",
                "mavlink://h:1?listen=yes"):
        with pytest.raises(ConfigError, match="--plant"):
            mv.parse_url(bad)


# ----------------------------------------------------------------------------- the controller's link

@pytest.fixture
def link():
    v = mv.MavlinkVehicle(f"mavlink://{VEH[0]}:{VEH[1]}", 0.5, 0.01)
    yield v
    v.close()


def _from(codec_sys, comp=1):
    return mv.Codec(codec_sys, comp)


def test_garbage_and_foreign_messages_ignored_and_counted(link):
    veh = _from(1)
    x = np.zeros(9)
    assert link.handle(veh.heartbeat(mv.OFFBOARD_MODE, True), VEH, 0.0) is None
    assert link.mode == "offboard" and link.armed
    assert link.handle(b"\x00garbage" * 5, VEH, 0.1) is None
    assert link.handle(veh.odometry(x, 10)[:-3], VEH, 0.1) is None  # truncated
    bad_crc = bytearray(veh.odometry(x, 11))
    bad_crc[20] ^= 0xFF
    assert link.handle(bytes(bad_crc), VEH, 0.1) is None
    from pymavlink.dialects.v20 import common as m
    assert link.handle(veh.pack(m.MAVLink_system_time_message(1, 2)), VEH, 0.1) is None  # a foreign type
    assert link.dropped["garbage"] == 3 and link.dropped["ignored"] == 1
    assert link.latest is None
    st = link.handle(veh.odometry(x, 12), VEH, 0.2)
    assert st is not None and link.received["odometry"] == 1
    assert link.handle(veh.odometry(x, 12), VEH, 0.3) is None and link.dropped["out_of_order"] == 1


def test_spoofed_sender_not_accepted(link):
    x = np.ones(9) * 0.1
    assert link.handle(_from(7).heartbeat(mv.OFFBOARD_MODE, True), VEH, 0.0) is None  # another system id
    assert link.handle(_from(7).odometry(x, 5), VEH, 0.0) is None
    assert link.handle(_from(1, 2).odometry(x, 5), VEH, 0.0) is None  # another component
    assert link.handle(_from(1).odometry(x, 5), ("127.0.0.1", VEH[1] + 1), 0.0) is None  # another port
    assert link.handle(_from(1).odometry(x, 5), ("127.0.0.2", VEH[1]), 0.0) is None  # another host
    assert link.dropped["foreign_system"] == 3 and link.dropped["foreign_address"] == 2
    assert link.custom_mode is None and link.latest is None


def test_state_from_local_position_and_attitude_quaternion(link):
    from pymavlink.dialects.v20 import common as m
    veh = _from(1)
    x = np.array([0.5, -0.25, 1.5, 0.1, 0.2, -0.3, 0.05, -0.04, 0.3])
    p, v, q = mv.state_to_ned(x)
    link.handle(veh.heartbeat(mv.OFFBOARD_MODE, True), VEH, 0.0)
    assert link.handle(veh.pack(m.MAVLink_local_position_ned_message(10, *p, *v)), VEH, 0.0) is None
    st = link.handle(veh.pack(m.MAVLink_attitude_quaternion_message(10, *q, 0.0, 0.0, 0.0)), VEH, 0.0)
    np.testing.assert_allclose(st.x, x, atol=1e-6)


def test_listen_mode_takes_the_vehicle_from_its_heartbeat():
    import socket
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    v = mv.MavlinkVehicle(f"mavlink://127.0.0.1:{port}?listen=1", 0.5, 0.01)
    other, veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        other.sendto(_from(9).heartbeat(mv.OFFBOARD_MODE, True), ("127.0.0.1", port))  # not system 1
        veh.sendto(_from(1).heartbeat(mv.OFFBOARD_MODE, False), ("127.0.0.1", port))
        veh.sendto(_from(1).odometry(np.zeros(9), 5), ("127.0.0.1", port))
        other.sendto(_from(1).odometry(np.ones(9), 6), ("127.0.0.1", port))  # right id, wrong address
        t_end = time.monotonic() + 2
        while v.received["odometry"] < 1 and time.monotonic() < t_end:
            v.wait(0.1)
            v.poll()
        assert v.address == ("127.0.0.1", veh.getsockname()[1])
        assert v.dropped["foreign_system"] == 1 and v.latest is not None and v.latest.x[0] == 0.0
        while v.dropped["foreign_address"] < 1 and time.monotonic() < t_end:
            v.wait(0.1)
            v.poll()
        assert v.dropped["foreign_address"] == 1 and v.latest.x[0] == 0.0
    finally:
        other.close(), veh.close(), v.close()


# ----------------------------------------------------------------------------- PX4's rules

@pytest.fixture
def ep():
    cfg = load_config(CONFIG)
    return sitl_mavlink.make_endpoint(cfg, ideal=True)


GCS = ("127.0.0.1", 40000)


def _cmd(ep, t, command, *params, sysid=1):
    c = mv.Codec(245, 191)
    (reply, _), = ep.on_datagram(c.command_long(command, params, sysid, 1), GCS, t)
    (ack,), _ = c.decode(reply)
    return ack.result


def _stream(ep, t0, t1, rate=100.0, sysid=1):
    c = mv.Codec(245, 191)
    t = t0
    while t < t1:
        ep.on_datagram(c.attitude_target(0, 0, 0, 0, 0.5, sysid, 1), GCS, t)
        t += 1.0 / rate
    return t


def test_offboard_handshake_refused_out_of_order(ep):
    R = mv
    assert _cmd(ep, 0.0, R.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_DENIED  # arm before offboard
    assert _cmd(ep, 0.0, R.MAV_CMD_DO_SET_MODE, 1, 6, 0) == R.MAV_RESULT_TEMPORARILY_REJECTED  # no stream
    t = _stream(ep, 0.0, 0.5)
    assert _cmd(ep, t, R.MAV_CMD_DO_SET_MODE, 1, 6, 0) == R.MAV_RESULT_TEMPORARILY_REJECTED  # 0.5 s only
    t = _stream(ep, t, 1.2, rate=1.5)  # below 2 Hz: gaps over 0.5 s restart the stream
    assert _cmd(ep, t, R.MAV_CMD_DO_SET_MODE, 1, 6, 0) == R.MAV_RESULT_TEMPORARILY_REJECTED
    _stream(ep, t, t + 1.0, rate=1.5)
    assert ep.refused["offboard_without_setpoint_stream"] == 3 and ep.refused["arm_without_offboard"] == 1
    t = _stream(ep, 3.0, 4.05)
    assert _cmd(ep, t, R.MAV_CMD_DO_SET_MODE, 1, 6, 0) == R.MAV_RESULT_ACCEPTED and ep.mode == "offboard"
    assert not ep.armed
    assert _cmd(ep, t, R.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_ACCEPTED and ep.armed
    assert _cmd(ep, t, 12345) == R.MAV_RESULT_DENIED  # an unknown command


def test_failsafe_after_com_of_loss_t(ep):
    t = _stream(ep, 0.0, 1.05)
    _cmd(ep, t, mv.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    _cmd(ep, t, mv.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    last = t - 0.01
    ep.on_tick(last + 0.95)
    assert ep.mode == "offboard" and ep.failsafe_events == 0
    out = ep.on_tick(last + 1.05)  # COM_OF_LOSS_T (1 s): the failsafe, Hold for COM_FAIL_ACT_T (5 s)
    assert ep.mode == "hold" and ep.armed and ep.failsafe_events == 1
    hb = [mv.Codec(245, 191).decode(d)[0][0] for d, _, is_state in out if not is_state]
    assert hb and mv.px4_mode_name(hb[0].custom_mode) == "hold"
    ep.on_tick(last + 5.9)
    assert ep.mode == "hold"
    out = ep.on_tick(last + 6.05)  # then the action, COM_OBL_RC_ACT (land here)
    assert ep.mode == "land" and ep.armed
    hb = [mv.Codec(245, 191).decode(d)[0][0] for d, _, is_state in out if not is_state]
    assert hb and mv.px4_mode_name(hb[0].custom_mode) == "land"
    z0 = ep.plant.true_state[2]
    for k in range(1, 400):
        ep.on_tick(last + 6.05 + 0.01 * k)
    assert ep.plant.true_state[2] < z0 - 0.5  # descending
    # setpoints do not bring it back to offboard: the stream must be re-established and the mode requested
    _stream(ep, 11.0, 11.2)
    assert ep.mode in ("land",)


def test_failsafe_action_at_once_without_com_fail_act_t():
    ep = sitl_mavlink.make_endpoint(load_config(CONFIG), ideal=True, com_fail_act_t=0.0, failsafe="hold")
    t = _stream(ep, 0.0, 1.05)
    _cmd(ep, t, mv.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    _cmd(ep, t, mv.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    ep.on_tick(t + 1.0)
    assert ep.mode == "hold" and ep.failsafe_events == 1


def test_foreign_setpoints_and_garbage_ignored_by_the_vehicle(ep):
    t = _stream(ep, 0.0, 1.05, sysid=2)  # addressed to another system
    assert ep.dropped["foreign_system"] > 90
    assert _cmd(ep, t, mv.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mv.MAV_RESULT_TEMPORARILY_REJECTED
    assert ep.on_datagram(b"\xfd\x09garbage!!", GCS, t) == []
    assert ep.dropped["garbage"] == 1


# ----------------------------------------------------------------------------- the flight loop

@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    import subprocess
    import sys
    d = tmp_path_factory.mktemp("mav")
    subprocess.run([sys.executable, "-m", "lmpc_cli", "generate", str(CONFIG), "-o", str(d / "plan.h5"), "-q"],
                   check=True, capture_output=True)
    return load_config(CONFIG), read_plan(d / "plan.h5"), sha256(d / "plan.h5"), d


class SimClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t

    def sleep(self, d):
        self.t += max(0.0, d)


class LoopbackVehicle(mv.MavlinkVehicle):
    """The controller's link wired to a Px4Endpoint on a simulated clock: deterministic."""

    def __init__(self, ep, clock, Ts, die_at=None):
        super().__init__(f"mavlink://{VEH[0]}:{VEH[1]}", ep.hover_thrust, Ts, clock=clock)
        self.ep, self.inbox, self.die_at = ep, [], die_at
        self.next_tick = clock() + 0.3 * Ts

    def _alive(self):
        return self.die_at is None or self.clock() < self.die_at

    def _send(self, data, kind):
        self.sent[kind] += 1
        if self._alive():
            self.inbox += [d for d, _ in self.ep.on_datagram(data, GCS, self.clock())]

    def _ticks(self, until):
        while self.next_tick <= until and (self.die_at is None or self.next_tick < self.die_at):
            self.inbox += [d for d, _, _ in self.ep.on_tick(self.next_tick)]
            self.next_tick += self.Ts

    def poll(self):
        self._ticks(self.clock())
        newest = None
        inbox, self.inbox = self.inbox, []
        for d in inbox:
            st = self.handle(d, VEH, self.clock())
            if st is not None:
                newest = st
                self.latest, self.latest_time = st, self.clock()
        return newest

    def wait(self, timeout):
        if self.inbox:
            return True
        target = self.clock() + max(0.0, timeout)
        if self.next_tick <= target and self._alive():
            self.clock.t = self.next_tick
            self._ticks(self.clock.t)
            return True
        self.clock.t = target
        return False


def _fly_loopback(planned, die_at=None, **kw):
    cfg, plan, sha, _ = planned
    clock = SimClock()
    ep = sitl_mavlink.make_endpoint(cfg, seed=3)
    veh = LoopbackVehicle(ep, clock, plan.Ts, die_at=None if die_at is None else clock.t + die_at)
    fl = fly_mavlink(plan, sha, cfg, FlyOptions(seed=3), "mavlink://127.0.0.1:14580", vehicle=veh, clock=clock,
                     sleep=clock.sleep, **kw)
    veh.close()
    return fl, ep


def test_flight_over_mavlink_deterministic(planned, tmp_path):
    fl, ep = _fly_loopback(planned)
    assert fl.status == "completed", fl.status_reason
    assert fl.extra["deadline_misses"] == 0 and fl.extra["states_fresh"] >= fl.t.size - 1  # tick 0 flies the lock-in state
    assert '"offboard": "accepted"' in fl.extra["acks"] and '"arm": "accepted"' in fl.extra["acks"]
    assert ep.mode == "hold" and ep.armed  # handed to hold, never disarmed in the air
    assert [m for _, m, _ in ep.mode_log][:2] == ["offboard", "offboard"]
    assert tracking_errors(fl)["rms_ref_m"] < 0.03
    again, _ = _fly_loopback(planned)
    np.testing.assert_array_equal(again.x, fl.x)  # the same flight, bit for bit
    write_flight(tmp_path / "f.h5", fl, fl.model)
    assert read_flight(tmp_path / "f.h5").status == "completed"


def test_vehicle_death_aborts_to_safe_mode(planned, tmp_path):
    fl, ep = _fly_loopback(planned, die_at=5.0)
    assert fl.status == "aborted" and "no fresh state" in fl.status_reason
    assert fl.extra["safe_mode"] == "land" and '"safe_mode_land": "no answer"' in fl.extra["acks"]
    write_flight(tmp_path / "f.h5", fl, fl.model)
    assert read_flight(tmp_path / "f.h5").status == "aborted"


def test_vehicle_far_from_start_refused(planned):
    cfg, plan, sha, _ = planned
    clock = SimClock()
    ep = sitl_mavlink.make_endpoint(cfg, seed=3)
    ep.plant.reset(np.array([1.0, 0, 0, 0, 0, 0, 0, 0, 0]))
    veh = LoopbackVehicle(ep, clock, plan.Ts)
    fl = fly_mavlink(plan, sha, cfg, FlyOptions(), "mavlink://127.0.0.1:14580", vehicle=veh, clock=clock,
                     sleep=clock.sleep)
    assert fl.status == "aborted" and "from the plan's start" in fl.status_reason
    assert ep.mode == "position" and not ep.armed and fl.extra["safe_mode"] == "none"  # never taken over


def test_safety_box_abort_lands(planned):
    cfg, plan, sha, _ = planned
    import dataclasses
    tight = dataclasses.replace(cfg, safety=dataclasses.replace(cfg.safety, box_max=np.array([0.2, 2.0, 1.0])))
    clock = SimClock()
    ep = sitl_mavlink.make_endpoint(cfg, seed=3)
    veh = LoopbackVehicle(ep, clock, plan.Ts)
    fl = fly_mavlink(plan, sha, tight, FlyOptions(), "mavlink://127.0.0.1:14580", vehicle=veh, clock=clock,
                     sleep=clock.sleep)
    assert fl.status == "aborted" and "safety box" in fl.status_reason
    assert ep.mode == "land" and '"safe_mode_land": "accepted"' in fl.extra["acks"]


def test_not_a_px4_model_is_refused(planned):
    cfg, plan, sha, _ = planned
    other = load_config(CONFIG.parent / "point_mass.yaml")
    with pytest.raises(ConfigError, match="px4_quadrotor"):
        fly_mavlink(plan, sha, other, FlyOptions(), "mavlink://127.0.0.1:14580")


@pytest.mark.realtime
@pytest.mark.flaky(reruns=2, reruns_delay=1)  # a host that stalls the loop for tenths of a second
@pytest.mark.parametrize("loss", [0.0, 0.05])
def test_real_sockets_against_the_sitl(planned, loss):
    """Over 127.0.0.1 in real time: tracks within 1.5x of the same plan flown in-process (no
    timing figure asserted: the issue 17 report has them, with the canary)."""
    from lmpc_cli.fly import fly
    cfg, plan, sha, _ = planned
    ev, info, stats = threading.Event(), {}, {}
    th = threading.Thread(target=lambda: stats.update(sitl_mavlink.serve(
        cfg, 0, stop_event=ev, loss=loss, seed=1, ready=lambda h, p: info.update(url=f"mavlink://{h}:{p}"))),
        daemon=True)
    th.start()
    t_end = time.monotonic() + 10
    while "url" not in info and time.monotonic() < t_end:
        time.sleep(0.01)
    try:
        fl = fly_mavlink(plan, sha, cfg, FlyOptions(seed=1), info["url"])
    finally:
        ev.set()
        th.join(5)
    assert fl.status == "completed", fl.status_reason
    ref = fly(plan, sha, cfg, FlyOptions(seed=1))
    rms, rms_sim = tracking_errors(fl)["rms_ref_m"], tracking_errors(ref)["rms_ref_m"]
    assert rms <= 1.5 * rms_sim, (rms, rms_sim)
    assert stats["refused"] == {} and stats["failsafe_events"] == 0
    if loss:  # the states lost on the way are counted as missing (stamp gaps; a late tick of the
        # SITL, which skips the ticks it missed, leaves a gap too)
        assert 0 < fl.extra["packets_missing"] <= stats["states_lost_injected"] + stats["overruns"] + 2


class _Faulty:
    """A controller that raises at step ``k_fault`` (a solver fault mid-flight)."""

    def __init__(self, inner, k_fault):
        self.inner, self.k_fault = inner, k_fault

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def step(self, k, x0):
        if k == self.k_fault and k > 0:
            raise FloatingPointError("the solver blew up")
        return self.inner.step(k, x0)


def test_solver_fault_and_ctrl_c_land(planned, monkeypatch):
    import os
    import signal
    from lmpc_cli.controllers import make
    cfg, plan, sha, _ = planned
    clock = SimClock()
    ep = sitl_mavlink.make_endpoint(cfg, seed=3)
    veh = LoopbackVehicle(ep, clock, plan.Ts)
    ctl = _Faulty(make("pmpc", plan, cfg), 200)
    fl = fly_mavlink(plan, sha, cfg, FlyOptions(), "mavlink://127.0.0.1:14580", vehicle=veh, clock=clock,
                     sleep=clock.sleep, controller=ctl)
    assert fl.status == "aborted" and "FloatingPointError" in fl.status_reason and fl.t.size == 200
    assert ep.mode == "land" and '"safe_mode_land": "accepted"' in fl.extra["acks"]

    clock = SimClock()
    ep = sitl_mavlink.make_endpoint(cfg, seed=3)
    veh = LoopbackVehicle(ep, clock, plan.Ts)
    t_int = clock.t + 4.0
    poll = veh.poll

    def poll_then_interrupt():
        if clock.t >= t_int and not getattr(veh, "_sent_sigint", False):
            veh._sent_sigint = True
            os.kill(os.getpid(), signal.SIGINT)
        return poll()

    monkeypatch.setattr(veh, "poll", poll_then_interrupt)
    fl = fly_mavlink(plan, sha, cfg, FlyOptions(), "mavlink://127.0.0.1:14580", vehicle=veh, clock=clock,
                     sleep=clock.sleep, safe_mode="hold")
    assert fl.status == "aborted" and "interrupted by the user" in fl.status_reason
    assert ep.mode == "hold" and fl.extra["safe_mode"] == "hold"


@pytest.mark.realtime
@pytest.mark.flaky(reruns=2, reruns_delay=1)
def test_cli_vehicle_killed_mid_flight(planned):
    """lmpc sitl --protocol mavlink as a process, lmpc fly --plant mavlink:// against it; the
    vehicle killed mid-flight: exit 1, an aborted, readable log (the time to exit is in the
    issue 17 report, not asserted here)."""
    import subprocess
    import sys
    cfg, plan, sha, d = planned
    p, url = sitl_mavlink.spawn(CONFIG)
    out = d / "killed.h5"
    try:
        f = subprocess.Popen([sys.executable, "-m", "lmpc_cli", "fly", str(d / "plan.h5"), "-o", str(out),
                              "--plant", url, "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # lmpc fly's start-up (imports, warm-up), 1.2 s of setpoints, offboard, arm, then a few s
        # of the 8.5 s flight (a loaded 2-core host included)
        time.sleep(10.0)
        p.kill()
        _, err = f.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
        p.communicate()
    assert f.returncode == 1, err
    assert "flight aborted: no fresh state" in err
    fl = read_flight(out)
    assert fl.status == "aborted" and 0 < fl.t.size < plan.t.size



# ----------------------------------------------------------------------------- ArduPilot GUIDED_NOGPS

@pytest.fixture
def ap_ep():
    return sitl_mavlink.make_endpoint(load_config(CONFIG), ideal=True, autopilot="ardupilot")


def _ap_setpoints(ep, t0, t1, type_mask=mv.TYPE_MASK_ARDUPILOT, thrust=0.5, rate=100.0):
    c = mv.Codec(245, 191)
    t = t0
    while t < t1:
        ep.on_datagram(c.attitude_target(0.05, 0, 0, 0, thrust, 1, 1, type_mask=type_mask), GCS, t)
        t += 1.0 / rate
    return t


def test_ardupilot_handshake_in_order_and_out_of_order(ap_ep):
    ep, R = ap_ep, mv
    assert ep.mode == "alt_hold" and not ep.armed
    t = _ap_setpoints(ep, 0.0, 0.2)  # outside GUIDED: ignored, counted
    assert ep.refused["setpoint_outside_guided"] == 20 and not ep.u.any()
    assert _cmd(ep, t, R.MAV_CMD_DO_SET_MODE, 1, 9) == R.MAV_RESULT_ACCEPTED and ep.mode == "land"
    assert _cmd(ep, t, R.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_FAILED and not ep.armed  # not in LAND
    assert _cmd(ep, t, R.MAV_CMD_DO_SET_MODE, 1, 17) == R.MAV_RESULT_ACCEPTED and ep.mode == "brake"
    assert _cmd(ep, t, R.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_FAILED and not ep.armed  # nor in BRAKE
    assert _cmd(ep, t, R.MAV_CMD_DO_SET_MODE, 1, 99) == R.MAV_RESULT_FAILED  # no such mode
    assert _cmd(ep, t, R.MAV_CMD_DO_SET_MODE, 0, 20) == R.MAV_RESULT_UNSUPPORTED  # custom-mode flag missing
    # no state stream until asked for (ArduPilot sends no ODOMETRY)
    assert [d for d, _, st in ep.on_tick(t) if st] == []
    assert _cmd(ep, t, R.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 10000) == R.MAV_RESULT_ACCEPTED
    assert _cmd(ep, t, R.MAV_CMD_SET_MESSAGE_INTERVAL, 31, 10000) == R.MAV_RESULT_ACCEPTED
    (state, _, _), = [o for o in ep.on_tick(t + 0.01) if o[2]]
    msgs, bad = mv.Codec(245, 191).decode(state)
    assert bad == 0 and [m.get_type() for m in msgs] == ["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"]
    # in order: GUIDED_NOGPS at once (no stream needed), arm, setpoints taken
    assert _cmd(ep, t, R.MAV_CMD_DO_SET_MODE, 1, 20) == R.MAV_RESULT_ACCEPTED and ep.mode == "guided_nogps"
    assert _cmd(ep, t, R.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_ACCEPTED and ep.armed
    t = _ap_setpoints(ep, t, t + 0.1)
    assert ep.u[0] == pytest.approx(0.05, abs=1e-6)
    # ill-defined setpoints refused: partly ignored body rates (PX4's mask), thrust ignored
    _ap_setpoints(ep, t, t + 0.05, type_mask=mv.TYPE_MASK)
    _ap_setpoints(ep, t, t + 0.05, type_mask=mv.TYPE_MASK_ARDUPILOT | mv.THROTTLE_IGNORE)
    assert ep.refused["setpoint_ill_defined"] == 10
    # GUID_OPTIONS read back as ArduPilot encodes integers (the value as a float)
    c = mv.Codec(245, 191)
    (reply, _), = ep.on_datagram(c.param_request_read("GUID_OPTIONS", 1, 1), GCS, t)
    (pv,), _ = c.decode(reply)
    assert pv.param_id.rstrip("\x00") == "GUID_OPTIONS" and pv.param_value == 8.0


def test_ardupilot_guid_timeout_levels_and_keeps_the_mode(ap_ep):
    ep = ap_ep
    _cmd(ep, 0.0, mv.MAV_CMD_DO_SET_MODE, 1, 20)
    _cmd(ep, 0.0, mv.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    last = _ap_setpoints(ep, 0.0, 1.0) - 0.01
    ep.on_tick(last + 2.9)
    assert not ep.timed_out and ep.plant.true_state[6] > 0.02  # rolling on the setpoint
    ep.on_tick(last + 3.05)  # GUID_TIMEOUT (3 s): level, climb rate 0, still GUIDED_NOGPS and armed
    assert ep.timed_out and ep.guided_timeouts == 1 and ep.mode == "guided_nogps" and ep.armed
    for k in range(1, 150):
        ep.on_tick(last + 3.05 + 0.01 * k)
    assert abs(ep.plant.true_state[6]) < 0.01 and abs(ep.plant.true_state[5]) < 0.05
    _ap_setpoints(ep, last + 5.0, last + 5.1)  # a new setpoint takes over again
    assert not ep.timed_out


def test_ardupilot_thrust_as_climb_rate_refused_by_the_flight(planned):
    cfg, plan, sha, _ = planned
    clock = SimClock()
    ep = sitl_mavlink.make_endpoint(cfg, seed=3, autopilot="ardupilot", guid_options=0)
    veh = LoopbackVehicle(ep, clock, plan.Ts)
    fl = fly_mavlink(plan, sha, cfg, FlyOptions(), "mavlink://127.0.0.1:14580", vehicle=veh, clock=clock,
                     sleep=clock.sleep, autopilot="ardupilot")
    assert fl.status == "aborted" and "GUID_OPTIONS is 0" in fl.status_reason
    assert not ep.armed and ep.mode == "alt_hold" and fl.extra["safe_mode"] == "none"


def test_wrong_autopilot_named_from_the_heartbeat(planned):
    cfg, plan, sha, _ = planned
    clock = SimClock()
    ep = sitl_mavlink.make_endpoint(cfg, seed=3, autopilot="ardupilot")
    veh = LoopbackVehicle(ep, clock, plan.Ts)
    fl = fly_mavlink(plan, sha, cfg, FlyOptions(), "mavlink://127.0.0.1:14580", vehicle=veh, clock=clock,
                     sleep=clock.sleep)  # px4 expected
    assert fl.status == "aborted" and "--autopilot ardupilot" in fl.status_reason


def test_flight_through_the_ardupilot_personality(planned):
    cfg, plan, sha, _ = planned
    clock = SimClock()
    ep = sitl_mavlink.make_endpoint(cfg, seed=3, autopilot="ardupilot")
    veh = LoopbackVehicle(ep, clock, plan.Ts)
    fl = fly_mavlink(plan, sha, cfg, FlyOptions(seed=3), "mavlink://127.0.0.1:14580", vehicle=veh, clock=clock,
                     sleep=clock.sleep, autopilot="ardupilot")
    assert fl.status == "completed", fl.status_reason
    assert '"guided_nogps": "accepted"' in fl.extra["acks"] and fl.extra["autopilot"] == "ardupilot"
    assert ep.mode == "hold" and ep.armed and ep.refused == {}  # handed to LOITER
    assert tracking_errors(fl)["rms_ref_m"] < 0.05


def test_mavlink_options_one_line_errors():
    from lmpc_cli.mavlink_flight import check_options
    for kw, opt in ((dict(safe_mode="rtl"), "--safe-mode"), (dict(start_tolerance_m=0.0), "--start-tolerance"),
                    (dict(start_tolerance_m=math.nan), "--start-tolerance"), (dict(prestream_s=-1.0), "--pre-stream"),
                    (dict(start_tolerance_m=101.0), "--start-tolerance"), (dict(prestream_s=61.0), "--pre-stream"),
                    (dict(start_tolerance_m="1"), "--start-tolerance"), (dict(prestream_s=True), "--pre-stream"),
                    (dict(autopilot="apm"), "--autopilot")):
        args = dict(safe_mode="land", start_tolerance_m=0.5, prestream_s=None, autopilot="px4") | kw
        with pytest.raises(ConfigError, match=opt):
            check_options(**args)


@pytest.mark.realtime
@pytest.mark.flaky(reruns=2, reruns_delay=1)
def test_real_sockets_against_the_ardupilot_sitl(planned):
    """A reduced flight (the plan through the ArduPilot personality over 127.0.0.1)."""
    cfg, plan, sha, _ = planned
    ev, info, stats = threading.Event(), {}, {}
    th = threading.Thread(target=lambda: stats.update(sitl_mavlink.serve(
        cfg, 0, stop_event=ev, seed=1, autopilot="ardupilot",
        ready=lambda h, p: info.update(url=f"mavlink://{h}:{p}"))), daemon=True)
    th.start()
    t_end = time.monotonic() + 10
    while "url" not in info and time.monotonic() < t_end:
        time.sleep(0.01)
    try:
        fl = fly_mavlink(plan, sha, cfg, FlyOptions(seed=1), info["url"], autopilot="ardupilot")
    finally:
        ev.set()
        th.join(5)
    assert fl.status == "completed", fl.status_reason
    assert stats["refused"] == {} and stats["guided_timeouts"] == 0 and stats["mode"] == "hold"
    assert tracking_errors(fl)["rms_ref_m"] < 0.05


def test_rt_priority_recorded_and_refusal_said(planned, monkeypatch):
    from lmpc_cli import mavlink_flight
    cfg, plan, sha, d = planned
    for granted, want in ((("policy", "param"), 20), (None, -1)):
        monkeypatch.setattr(mavlink_flight, "set_realtime_priority", lambda p, g=granted: g)
        monkeypatch.setattr(mavlink_flight, "restore_priority", lambda old: None)
        clock = SimClock()
        ep = sitl_mavlink.make_endpoint(cfg, seed=3)
        fl = fly_mavlink(plan, sha, cfg, FlyOptions(), "mavlink://127.0.0.1:14580", vehicle=LoopbackVehicle(
            ep, clock, plan.Ts), clock=clock, sleep=clock.sleep, rt_priority=20)
        assert fl.extra["rt_priority"] == want
    # the command line says so when SCHED_FIFO is refused (here: no vehicle, a short handshake)
    from typer.testing import CliRunner
    from lmpc_cli.cli import app
    res = CliRunner().invoke(app, ["fly", str(d / "plan.h5"), "-o", str(d / "rt.h5"), "--plant",
                                   "mavlink://127.0.0.1:9", "--handshake-timeout", "0.2", "--rt-priority", "20"])
    assert res.exit_code == 1
    assert "--rt-priority 20: SCHED_FIFO was not permitted" in res.output
