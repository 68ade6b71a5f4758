"""The UDP vehicle link (docs/protocol.md): wire protocol, the SITL vehicle, the real-time loop.

Layers: pure packing and validation (round trips, every rejection reason,
property-based fuzzing with hypothesis); the sequence filter; the sockets
of each side in-process; then flights of a short circle (2 s circle, 0.5 s
lead-in and lead-out) through the link against ``python -m lmpc_cli sitl``
in a separate process. Every socket is on 127.0.0.1; every wait is bounded.

Wall time decides no outcome here, except in the tests marked ``realtime``.
The loop's behaviour in time (the handshake's timeout, the safety rules'
counts of ticks, stalls of the controller's own process, flights with ten
blind periods, Ctrl-C) is tested on a simulated clock: a scripted vehicle
passed as ``vehicle=`` to :func:`realtime.fly_udp`, with ``clock=``/``sleep=``
a :class:`_Clock` that advances only when the loop sleeps or the script says
the process stalled; the vehicle's side on :class:`sitl.VehicleEndpoint`
with explicit times. The in-process socket tests wait on conditions (a hang
guard of 10 s, never a sleep that must be long enough). Only the flights
through real sockets against the SITL process (and the CLI end to end) are
real time: marked ``realtime`` (``make test`` runs them; ``-m "not
realtime"`` leaves them out), they assert no timing figure (latency, deadline
misses, loop period: ``benchmarks/link_timing.py`` prints those, median and
p99), and may rerun twice (pytest-rerunfailures).

Why reruns: the shared 2-core test machine's host stalls the virtual
machine, mostly both CPUs at once, sometimes one alone, for 10-100 ms,
several times a second (even a process under SCHED_FIFO). The flights
through real sockets give both sides 20 periods (0.2 s) instead of the
default 3, because one CPU of this machine alone can stall the vehicle's
process for longer than 3 periods while the controller runs: a silent
vehicle, which the default rightly aborts on. (And with the default
failsafe, such a silence puts the disturbed vehicle on its hover trim, an
upset that costs several times the tracking error: a property of the
vehicle, not of the link.)
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import select
import socket
import struct
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lmpc_cli import artifacts as art
from lmpc_cli import realtime, sitl
from lmpc_cli.config import load_config
from lmpc_cli.errors import ConfigError, LmpcError
from lmpc_cli.flight import FlyOptions
from lmpc_cli.fly import fly, make_plant
from lmpc_cli.generate import generate
from lmpc_cli.metrics import tracking_errors
from lmpc_cli.plants import link
from lmpc_cli.plants.link import (FLAG_ARMED, FLAG_FAILSAFE, HEADER_SIZE, REJECT_REASONS, MsgType,
                                  SequenceFilter, UdpVehicle, pack, pack_command, pack_heartbeat,
                                  pack_state, unpack)
from tests.helpers import CONFIGS, write_config



def REALTIME(test):
    """Marks a test of real time over real sockets (the ``realtime`` marker of pyproject.toml):
    on a shared machine a process can be descheduled for tens of milliseconds, long enough to
    trip the safety timeouts, so these tests may rerun twice (pytest-rerunfailures; a rerun is
    reported in the summary). They assert no timing figure (benchmarks/link_timing.py)."""
    return pytest.mark.realtime(pytest.mark.flaky(reruns=2, reruns_delay=1)(test))


class _Hang(BaseException):
    """A simulated clock ran past its limit: the loop under test does not end (not an
    Exception, so fly_udp's fault handling cannot turn it into an aborted flight)."""


class _Clock:
    """A simulated monotonic clock for ``fly_udp(clock=, sleep=)``: ``clock()`` is the time, s;
    only ``sleep`` (the loop's, or a scripted stall) advances it. Past ``limit`` s, or read more
    than ``max_reads`` times (a loop spinning on a clock that no sleep advances), it raises
    :class:`_Hang`, so a loop that would run for ever fails the test instead."""

    def __init__(self, t0: float = 1000.0, limit: float = 600.0, max_reads: int = 10 ** 6):
        self.t, self.end, self.reads, self.max_reads = t0, t0 + limit, 0, max_reads

    def __call__(self) -> float:
        self.reads += 1
        if self.reads > self.max_reads:
            raise _Hang(f"the simulated clock was read {self.max_reads} times")
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += max(0.0, dt)
        if self.t > self.end:
            raise _Hang(f"the simulated clock passed {self.end:g} s")


def _fly_scripted(plan, cfg, vehicle, opts=None, **kw):
    """``realtime.fly_udp`` against a scripted ``vehicle`` on its simulated clock."""
    return realtime.fly_udp(plan, "f" * 64, cfg, opts or FlyOptions(seed=3), "udp://127.0.0.1:9",
                            vehicle=vehicle, clock=vehicle.clock, sleep=vehicle.clock.sleep, **kw)

LOCAL = "127.0.0.1"
N, M = 12, 9
#: the vehicle's command failsafe, as tolerant as the test configs' state timeout (module docstring)
TOLERANT = ("--failsafe-periods", "20")


def _reseal(data: bytes) -> bytes:
    """Recompute the CRC of a tampered datagram (so a check after the checksum is reached)."""
    return data[:-4] + struct.pack("<I", zlib.crc32(data[:-4]))


def _poke(data: bytes, offset: int, fmt: str, value) -> bytes:
    b = bytearray(data)
    struct.pack_into(fmt, b, offset, value)
    return _reseal(bytes(b))


def _state(seq=1, stamp=0.5, x=None, flags=0, ack=0) -> bytes:
    x = np.arange(N, dtype=float) * 0.1 if x is None else x
    return pack_state(seq, stamp, x, M, flags, ack)


# ----------------------------------------------------------------------------- protocol


def test_state_command_heartbeat_round_trip():
    x = np.linspace(-1, 1, N)
    msg, why = unpack(pack_state(7, 12.25, x, M, FLAG_ARMED | FLAG_FAILSAFE, ack=5), N, M)
    assert why == "" and msg.type == MsgType.STATE
    assert (msg.seq, msg.ack, msg.stamp, msg.n, msg.m) == (7, 5, 12.25, N, M)
    assert msg.armed and msg.failsafe
    np.testing.assert_array_equal(msg.values, x)

    u = np.linspace(-0.5, 0.5, M)
    msg, why = unpack(pack_command(8, 1.0, u, N, armed=True, ack=7), N, M)
    assert why == "" and msg.type == MsgType.COMMAND and msg.armed and not msg.failsafe
    np.testing.assert_array_equal(msg.values, u)
    msg, _ = unpack(pack_command(9, 1.0, u, N, armed=False), N, M)
    assert not msg.armed

    msg, why = unpack(pack_heartbeat(10, 2.0, N, M), N, M)
    assert why == "" and msg.type == MsgType.HEARTBEAT and msg.values.shape == (0,)
    msg, why = unpack(pack_heartbeat(11, 2.0, N, M, x_init=x), N, M)
    assert why == "" and msg.values.shape == (N,)


def test_layout_is_fixed_little_endian():
    """The byte layout of docs/protocol.md, checked field by field."""
    data = pack_state(0x01020304, 1.5, np.ones(N), M, FLAG_ARMED, ack=0x0A0B0C0D)
    assert len(data) == HEADER_SIZE + 8 * N + 4 == 128
    assert data[0:4] == b"LMPC" and data[4] == 1 and data[5] == 1 and data[6] == N and data[7] == M
    assert struct.unpack_from("<HHIId", data, 8) == (8 * N, FLAG_ARMED, 0x01020304, 0x0A0B0C0D, 1.5)
    assert struct.unpack_from(f"<{N}d", data, 28) == (1.0,) * N
    assert struct.unpack_from("<I", data, len(data) - 4)[0] == zlib.crc32(data[:-4])


GOOD = _state()


@pytest.mark.parametrize("data, n, m, reason", [
    (GOOD[:-1] + bytes([GOOD[-1] ^ 0xFF]), N, M, "checksum"),         # corrupted checksum
    (GOOD[:40] + bytes([GOOD[40] ^ 0x01]) + GOOD[41:], N, M, "checksum"),  # a flipped payload bit
    (b"XMPC" + GOOD[4:], N, M, "magic"),
    (_poke(GOOD, 4, "<B", 2), N, M, "version"),
    (_poke(GOOD, 5, "<B", 9), N, M, "type"),
    (_poke(GOOD, 8, "<H", 8 * N - 8), N, M, "length"),                # declares less than it carries
    (_reseal(GOOD[:-4] + b"\x00" * 8 + GOOD[-4:]), N, M, "length"),  # carries more than declared
    (_poke(GOOD, 6, "<B", N - 1), None, None, "length"),              # n inconsistent with the payload
    (_poke(GOOD, 8, "<H", 8 * N + 8), N, M, "truncated"),             # declares more than it carries
    (GOOD[:-1], N, M, "truncated"),
    (GOOD[:HEADER_SIZE], N, M, "truncated"),
    (b"", N, M, "truncated"),
    (_poke(GOOD, 10, "<H", 0x0004), N, M, "header"),                  # a reserved flag bit
    (_poke(GOOD, 12, "<I", 0), N, M, "header"),                       # seq 0 is never sent
    (_poke(GOOD, 28, "<d", float("nan")), N, M, "nonfinite"),
    (_poke(GOOD, 20, "<d", float("inf")), N, M, "nonfinite"),         # the stamp
    (GOOD, 4, M, "dimension"),                                        # the receiver's model has n = 4
    (GOOD, N, 4, "dimension"),                                        # ... or m = 4
    (pack_command(1, 0.0, np.zeros(4), N, True), N, M, "dimension"),
])
def test_malformed_datagrams_are_rejected_with_the_reason(data, n, m, reason):
    assert unpack(data, n, m) == (None, reason)


def test_pack_refuses_bad_fields():
    with pytest.raises(LmpcError, match="seq must be"):
        pack_state(0, 0.0, np.zeros(N), M)
    with pytest.raises(LmpcError, match="carries 9 values, got 8"):
        pack(MsgType.COMMAND, 1, 0.0, N, M, np.zeros(8))
    with pytest.raises(LmpcError, match="NaN or infinite"):
        pack_state(1, 0.0, np.full(N, np.nan), M)
    with pytest.raises(LmpcError, match="flags"):
        pack(MsgType.HEARTBEAT, 1, 0.0, N, M, flags=FLAG_ARMED)
    with pytest.raises(LmpcError, match="n must be"):
        pack_state(1, 0.0, np.zeros(256), M)


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_raise_and_are_always_rejected(data):
    msg, reason = unpack(data, N, M)
    assert msg is None and reason in REJECT_REASONS


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_behind_a_valid_magic_and_version_are_rejected(tail):
    """Gets the fuzzing past the first checks, into length, checksum and the payload."""
    msg, reason = unpack(b"LMPC\x01" + tail, N, M)
    assert msg is None and reason in REJECT_REASONS


@settings(max_examples=300, deadline=None)
@given(st.integers(0, len(GOOD) - 1), st.integers(1, 255))
def test_any_single_byte_error_is_rejected(pos, xor):
    """CRC32 detects every error burst up to 32 bits; the header checks catch the rest first."""
    b = bytearray(GOOD)
    b[pos] ^= xor
    msg, reason = unpack(bytes(b), N, M)
    assert msg is None and reason in REJECT_REASONS


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 2 ** 32 - 1), st.integers(0, 2 ** 32 - 1),
       st.floats(-1e9, 1e9, allow_nan=False), st.integers(1, 20), st.integers(1, 20), st.data())
def test_round_trip_any_fields(seq, ack, stamp, n, m, data):
    x = np.array(data.draw(st.lists(st.floats(-1e12, 1e12, allow_nan=False), min_size=n, max_size=n)))
    msg, reason = unpack(pack_state(seq, stamp, x, m, ack=ack), n, m)
    assert reason == "" and (msg.seq, msg.ack, msg.stamp) == (seq, ack, stamp)
    np.testing.assert_array_equal(msg.values, x)


def test_sequence_filter_drops_duplicates_out_of_order_and_stale():
    f = SequenceFilter(max_age_s=0.02)
    # (seq, stamp, arrival): one-way delay 1 ms + unknown clock offset 100 s
    events = [(1, 0.00, 100.001), (2, 0.01, 100.011), (2, 0.01, 100.011), (1, 0.00, 100.015),
              (5, 0.04, 100.041), (3, 0.02, 100.042), (6, 0.05, 100.090), (7, 0.06, 100.062)]
    got = [f.check(*e) for e in events]
    assert got == ["", "", "duplicate", "out_of_order", "", "out_of_order", "stale", ""]
    assert f.last_seq == 7 and f.missing == 2  # 3 and 4 were skipped (3 came later)
    f.reset()
    assert f.check(1, 0.0, 5.0) == ""


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(1, 60), max_size=80))
def test_sequence_filter_accepts_a_strictly_increasing_subsequence(seqs):
    f = SequenceFilter(max_age_s=1.0)
    accepted, dropped = [], 0
    for s in seqs:
        if f.check(s, 0.0, 0.0) == "":
            accepted.append(s)
        else:
            dropped += 1
    assert all(a < b for a, b in zip(accepted, accepted[1:]))
    assert len(accepted) + dropped == len(seqs)
    assert accepted == sorted(set(accepted)) and (not seqs or accepted[0] == seqs[0])


def test_parse_url():
    assert link.parse_url("udp://127.0.0.1:9000") == ("127.0.0.1", 9000)
    for bad in ("tcp://127.0.0.1:9000", "udp://127.0.0.1", "udp://:9000", "127.0.0.1:9000",
                "udp://127.0.0.1:99999", "udp://127.0.0.1:9000/x"):
        with pytest.raises(ConfigError, match="--plant"):
            link.parse_url(bad)


# ----------------------------------------------------------------------------- the sockets, in-process


@contextlib.contextmanager
def _udp():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LOCAL, 0))
    try:
        yield s
    finally:
        s.close()


def _poll_until(vehicle: UdpVehicle, cond, timeout: float = 10.0):
    """Poll until cond(state) holds for a received state; that state, or None after timeout
    (a hang guard: the condition decides, as soon as it holds)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        vehicle.wait(0.02)
        s = vehicle.poll()
        if s is not None and cond(s):
            return s
    return None


def _drain_until(vehicle: UdpVehicle, cond, timeout: float = 10.0) -> bool:
    """Poll until ``cond()`` holds (e.g. on the counters); False after the hang guard ``timeout``."""
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            return False
        vehicle.wait(0.02)
        vehicle.poll()
    return True


def test_client_counts_garbage_foreign_and_reordered_datagrams():
    with _udp() as fake, _udp() as stranger:
        url = f"udp://{LOCAL}:{fake.getsockname()[1]}"
        # freshness is SequenceFilter's (tested above): here a stall of this process between
        # two sends must not make a state stale
        with UdpVehicle(url, N, M, 0.01, max_age_s=60.0) as v:
            me = v.local_address
            now = time.perf_counter()
            for d in (_state(1, now), b"garbage", GOOD[:-1] + b"\x00", b"XMPC" + GOOD[4:],
                      pack_state(2, now, np.zeros(4), M)):
                fake.sendto(d, me)
            stranger.sendto(_state(3, now), me)   # valid, but not from the vehicle
            s = _poll_until(v, lambda s: True)
            assert s is not None and s.seq == 1
            fake.sendto(_state(1, now), me)         # duplicate
            fake.sendto(_state(4, now + 0.01), me)
            fake.sendto(_state(3, now), me)         # older than 4
            s = _poll_until(v, lambda s: s.seq == 4)
            # the last datagram (3, sent after 4) read too: 7 drops and 2 states in all
            assert _drain_until(v, lambda: sum(v.dropped.values()) + v.received["state"] >= 9)
            st_ = v.stats()
            assert st_["received"] == {"state": 2}
            assert st_["dropped"] == {"truncated": 1, "checksum": 1, "magic": 1, "dimension": 1,
                                      "foreign": 1, "duplicate": 1, "out_of_order": 1}
            assert v.peer_dims == (4, M) and st_["missing"] == 2
            # what the client sends is valid protocol
            v.send_heartbeat(np.zeros(N))
            v.send_command(np.ones(M), armed=True)
            got = []
            for _ in range(2):
                select.select([fake], [], [], 1.0)
                got.append(unpack(fake.recv(4096), N, M)[0])
            assert [g.type for g in got] == [MsgType.HEARTBEAT, MsgType.COMMAND]
            assert got[1].armed and got[1].seq == got[0].seq + 1 and got[1].ack == 4


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    """A 2 s circle (0.5 s lead-in and lead-out): config path, config, plan."""
    tmp = tmp_path_factory.mktemp("link")
    path = write_config(tmp, CONFIGS / "circle.yaml",
                        trajectory={"kind": "circle", "diameter": 0.2, "period": 2.0, "direction": "ccw",
                                    "lead_in": 0.5, "lead_out": 0.5},
                        safety={"state_timeout_periods": 20})
    cfg = load_config(path)
    return path, cfg, generate(cfg)


@contextlib.contextmanager
def _sitl_thread(cfg, **kw):
    """sitl.serve in a thread of this process; yields (url, stats dict filled at exit)."""
    stop, ready, out = threading.Event(), threading.Event(), {}

    def run():
        out.update(sitl.serve(cfg, 0, stop_event=stop, ready=lambda h, p: (out.update(port=p), ready.set()),
                              **kw))

    th = threading.Thread(target=run, daemon=True)
    th.start()
    assert ready.wait(10), "sitl did not start"
    try:
        yield f"udp://{LOCAL}:{out['port']}", out
    finally:
        stop.set()
        th.join(5)
        assert not th.is_alive()


def test_the_vehicle_session_goes_failsafe_then_ends_when_commands_stop(short):
    """The vehicle's endpoint on explicit times: a heartbeat opens the session and puts the
    plant in x_init; commands every period keep it armed; 3 periods (and ticks) without one put
    it in FAILSAFE (armed, hover trim); past ``disarm_after_s`` the session ends ("command
    timeout") and the stream of states stops."""
    _, cfg, _ = short
    Ts = cfg.controller.Ts
    ep = sitl.VehicleEndpoint(sitl.make_vehicle(cfg, ideal=True), N, M, Ts, failsafe_periods=3,
                              disarm_after_s=0.3)
    peer, t0 = (LOCAL, 40000), 100.0
    x0 = np.zeros(N)
    x0[2] = 0.25
    ep.on_datagram(pack_heartbeat(1, t0, N, M, x_init=x0), peer, t0, arrival=t0)
    (data, to, is_state), = ep.on_tick(t0 + 0.5 * Ts)
    msg, _ = unpack(data, N, M)
    assert to == peer and is_state and msg.ack == 1 and not msg.armed and msg.values[2] == 0.25

    def flags(t):
        out = ep.on_tick(t)
        return [(m.armed, m.failsafe) for m in (unpack(d, N, M)[0] for d, _, _ in out)]

    seq = 1
    for j in range(1, 11):  # commands every period: armed, following them
        seq += 1
        t = t0 + j * Ts
        ep.on_datagram(pack_command(seq, t, np.zeros(M), N, armed=True), peer, t, arrival=t)
        assert flags(t + 0.5 * Ts) == [(True, False)]
    t_last = t0 + 10 * Ts
    got = [flags(t_last + (j + 0.5) * Ts) for j in range(1, 40)]
    assert got[:2] == [[(True, False)]] * 2 and got[2] == [(True, True)]  # the third tick: FAILSAFE
    assert ep.failsafe_events == 1
    ends = [j for j, g in enumerate(got, 1) if not g]  # ticks with no state sent
    assert ends and (ends[0] + 0.5) * Ts > 0.3 >= (ends[0] - 0.5) * Ts  # the first tick past 0.3 s
    assert ends == list(range(ends[0], 40)) and all(g == [(True, True)] for g in got[2:ends[0] - 1])
    assert ep.session_ends == {"command timeout": 1} and ep.sessions == 1 and ep.mode == sitl.WAITING


@REALTIME
def test_sitl_failsafe_then_disarm_when_commands_stop(short):
    """The same through sitl.serve's socket loop, in real time."""
    _, cfg, _ = short
    with _sitl_thread(cfg, ideal=True, disarm_after_s=0.3) as (url, stats):
        with UdpVehicle(url, N, M, 0.01) as v:
            x0 = np.zeros(N)
            x0[2] = 0.25
            v.send_heartbeat(x0)
            s = _poll_until(v, lambda s: s.ack > 0)
            assert s is not None and not s.armed and abs(s.values[2] - 0.25) < 1e-12  # put in x_init
            seen = set()
            for _ in range(10):  # commands every period: armed, following them
                v.send_command(np.zeros(M), armed=True)
                time.sleep(0.01)
                s = v.poll()
                if s is not None:
                    seen.add((s.armed, s.failsafe))
            assert (True, False) in seen
            assert _poll_until(v, lambda s: s.failsafe) is not None  # > 3 periods without commands
            time.sleep(0.6)  # past disarm_after_s: the session ends and the stream stops
            v.poll()
            assert v.wait(0.1) is False
    assert stats["session_ends"] == {"command timeout": 1} and stats["sessions"] == 1
    assert stats["failsafe_events"] >= 1  # more if this thread stalled 30 ms between commands


def test_sitl_counts_and_ignores_garbage_and_foreign_commands(short):
    _, cfg, _ = short
    with _sitl_thread(cfg, ideal=True) as (url, stats):
        port = int(url.rsplit(":", 1)[1])
        with UdpVehicle(url, N, M, 0.01) as v, _udp() as stranger:
            v.send_heartbeat(np.zeros(N))
            assert _poll_until(v, lambda s: s.ack > 0) is not None
            for d in (b"", b"\x00" * 64, GOOD[:-1] + b"\x00", _poke(GOOD, 4, "<B", 7), GOOD):
                stranger.sendto(d, (LOCAL, port))
            stranger.sendto(pack_command(1, time.perf_counter(), np.ones(M), N, True), (LOCAL, port))
            stranger.sendto(pack_command(1, time.perf_counter(), np.ones(4), N, True), (LOCAL, port))
            # a second heartbeat behind them: a state acknowledging it comes after the SITL read
            # (in order, from its one socket) everything the stranger sent
            v.send_heartbeat()
            s = _poll_until(v, lambda s: s.ack == 2)
            assert s is not None and not s.armed  # nothing armed it
    assert stats["dropped"] == {"truncated": 1, "magic": 1, "checksum": 1, "version": 1,
                                "unexpected_type": 1, "foreign": 1, "dimension": 1}
    assert stats["received"] == {"heartbeat": 2} and stats["session_ends"] == {}


class _SilentVehicle:
    """A vehicle that never answers, on a simulated clock: ``wait(timeout)`` passes the timeout."""

    def __init__(self):
        self.clock = _Clock()
        self.heartbeats, self.disarms, self.latest, self.latest_time = [], 0, None, -float("inf")
        self.dropped, self.peer_dims = {}, None

    def send_heartbeat(self, x_init=None):
        self.heartbeats.append(self.clock())

    def wait(self, timeout):
        self.clock.sleep(timeout)
        return False

    def poll(self):
        return None

    def send_command(self, u, armed=True):
        assert not armed, "a command before any state"
        self.disarms += 1

    def stats(self):
        return {"received": {}, "dropped": {}, "sent": {"heartbeat": len(self.heartbeats)},
                "missing": 0, "superseded": 0, "send_errors": 0}

    def close(self):
        pass


def test_handshake_timeout_aborts_with_an_empty_log(short, tmp_path):
    """A vehicle that never answers: a heartbeat every period until the timeout on the
    controller's clock, then aborted with an empty log (and the disarms sent)."""
    _, cfg, plan = short
    v = _SilentVehicle()
    t0 = v.clock()
    fl = _fly_scripted(plan, cfg, v, FlyOptions(), handshake_timeout_s=0.3)
    assert fl.status == "aborted", fl.status_reason
    assert fl.status_reason == "no state from vehicle at udp://127.0.0.1:9 within 0.3 s"
    assert v.clock() == pytest.approx(t0 + 0.3, abs=1e-9)  # gave up at the timeout, not later
    hb = np.array(v.heartbeats) - t0
    # one a period from t = 0 (the 31st, at 0.3 s itself, is on the edge: rounding decides)
    assert 30 <= hb.size <= 31 and np.allclose(np.diff(hb), plan.Ts) and hb[0] == 0.0
    assert v.disarms == realtime.DISARM_REPEAT
    assert fl.t.size == 0 and fl.plant == "udp://127.0.0.1:9" and fl.x_true is None
    art.write_flight(tmp_path / "f.h5", fl, plan.model)
    assert art.read_flight(tmp_path / "f.h5").status == "aborted"


def test_a_vehicle_of_other_dimensions_is_named(short):
    _, cfg, plan = short
    quad = load_config(CONFIGS / "quadrotor.yaml")  # the SITL flies a model with n = 12, m = 4
    with _sitl_thread(quad) as (url, stats):
        with UdpVehicle(url, N, M, plan.Ts) as v:
            # a first heartbeat, answered with the SITL's dimensions before the handshake: what
            # the reason names then does not depend on the SITL answering within its timeout
            v.send_heartbeat(plan.x[0])
            assert _drain_until(v, lambda: v.peer_dims is not None)
            fl = realtime.fly_udp(plan, "0" * 64, cfg, FlyOptions(), url, handshake_timeout_s=0.3, vehicle=v)
    assert fl.status == "aborted"
    assert "the vehicle's model has n=12, m=4, the plan's n=12, m=9" in fl.status_reason
    assert stats["dropped"].get("dimension", 0) >= 1


def test_impairment_is_seeded_and_has_the_asked_statistics():
    def draw(seed):
        rng = np.random.default_rng(seed)
        return [sitl.impair(rng, 0.05, 0.002, 0.001) for _ in range(20000)]

    a = draw(1)
    assert a == draw(1) and a != draw(2)
    d = np.array([v for v in a if v is not None])
    assert abs((len(a) - d.size) / len(a) - 0.05) < 0.006  # 5 % lost, +- 2 sigma
    assert d.min() >= 0.001 and d.max() <= 0.003 and abs(d.mean() - 0.002) < 2e-5


def test_sitl_process_reports_bad_options_in_one_line(short):
    """``python -m lmpc_cli sitl`` is ``lmpc sitl``: a bad option is one error line, exit 2."""
    path, _, _ = short
    r = subprocess.run([sys.executable, "-m", "lmpc_cli", "sitl", "--config", str(path), "--port", "0",
                        "--loss", "2"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stdout == "", (r.returncode, r.stdout, r.stderr)
    assert r.stderr.startswith("error: lmpc sitl: ") and "--loss" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    with pytest.raises(ConfigError, match=r"sitl: loss must be in \[0, 1\), got 2.0"):
        sitl.serve(load_config(path), 0, loss=2.0)


@pytest.mark.parametrize("controller, how", [("pmpc", "signal"), ("lqr", "signal"), ("pmpc", "exception")])
def test_ctrl_c_aborts_and_disarms_the_vehicle(short, controller, how):
    """A real SIGINT to this process (caught as a flag, acted on at the next tick), or a
    KeyboardInterrupt raised from inside the loop: either way an aborted log and a disarmed
    vehicle (a scripted one, on the controller's clock; the CLI's Ctrl-C over real sockets is
    test_lmpc_fly_over_udp_aborts_writes_the_log_and_exits_1)."""
    import os
    import signal

    _, cfg, plan = short

    def progress(done, total):
        if done >= 30:
            if how == "exception":
                raise KeyboardInterrupt
            if done < 40:
                os.kill(os.getpid(), signal.SIGINT)

    v = _ScriptedVehicle(plan)
    fl = _fly_scripted(plan, cfg, v, FlyOptions(controller=controller), progress=progress)
    assert fl.status == "aborted" and fl.status_reason.startswith("interrupted by the user at t = 0."), \
        fl.status_reason
    assert 30 <= fl.t.size < 40 and fl.controller == controller
    assert v.commands == fl.t.size and v.disarms == realtime.DISARM_REPEAT  # then disarmed


@REALTIME
def test_a_user_model_of_other_dimensions_flies_through_the_link():
    """The quadrotor of configs/quadrotor.yaml (n = 12, m = 4) against the SITL's linear
    vehicle, over the first 2 s of its plan: tracks like the in-process linear plant."""
    quad = load_config(CONFIGS / "quadrotor.yaml")
    quad = _with_timeout(quad, 20)
    full = generate(quad)
    K = 200
    plan = dataclasses.replace(full, t=full.t[:K], x=full.x[:K], u=full.u[:K])
    ref = tracking_errors(fly(plan, "0" * 64, quad, FlyOptions()))["rms_ref_m"]
    with _sitl_process(CONFIGS / "quadrotor.yaml", *TOLERANT) as (proc, url, stats):
        fl = realtime.fly_udp(plan, "0" * 64, quad, FlyOptions(), url)
    assert fl.status == "completed", fl.status_reason
    assert fl.u.shape == (K, 4) and fl.x.shape == (K, 12)
    assert tracking_errors(fl)["rms_ref_m"] <= 1.5 * ref + 1e-3
    # every command sent arrived (loopback), plus the first of the three disarms
    late = sum(stats["dropped"].get(r, 0) for r in ("stale", "out_of_order"))
    assert stats["received"]["command"] + late == fl.extra["commands_sent"] + 1


def test_bad_url_or_controller_is_a_config_error(short):
    _, cfg, plan = short
    with pytest.raises(ConfigError, match="udp://HOST:PORT"):
        realtime.fly_udp(plan, "0" * 64, cfg, FlyOptions(), "udp:/nowhere")
    with pytest.raises(ConfigError, match="--controller"):
        realtime.fly_udp(plan, "0" * 64, cfg, FlyOptions(controller="pid"), f"udp://{LOCAL}:9")


# ----------------------------------------------------------------------------- flights against a SITL process


class _ScriptedVehicle:
    """A vehicle object for :func:`realtime.fly_udp` (the interface of :class:`UdpVehicle`) that
    answers every poll at once with a fresh armed state, the plan's reference at that tick,
    except where the script says otherwise. Deterministic: no sockets, no second process, and
    its time is ``clock`` (a :class:`_Clock`), the one the loop under test runs on (pass it
    with :func:`_fly_scripted`).

    stall : {poll number: seconds} the clock advances inside that poll (the controller's process
        was not scheduled) before answering; silent : poll numbers answered with no state (a
        datagram that never came), any container.
    """

    def __init__(self, plan, stall=None, silent=(), clock=None):
        self.plan, self.stall, self.silent = plan, dict(stall or {}), silent
        self.clock = clock if clock is not None else _Clock()
        self.polls, self.commands, self.disarms = 0, 0, 0
        self.disarm_times: list[float] = []
        self.latest, self.latest_time = None, -float("inf")
        self.dropped, self.peer_dims, self._seq = {}, None, 0
        self._session = False

    def _answer(self, x: np.ndarray, armed: bool, stamp: float):
        """The state message ``x`` (n,) stamped ``stamp``, remembered as the newest (as UdpVehicle)."""
        self._seq += 1
        msg = link.Message(MsgType.STATE, self._seq, 1, stamp, FLAG_ARMED if armed else 0, N, M, x)
        self.latest, self.latest_time = msg, self.clock()
        return msg

    def _state(self, armed: bool):
        k = min(max(self.commands - 1, 0), self.plan.t.size - 1)
        return self._answer(self.plan.x[k].copy(), armed, self.clock())

    def send_heartbeat(self, x_init=None):
        self._session = True

    def wait(self, timeout):
        return self._session

    def poll(self):
        if not self.commands:  # handshake
            return self._state(armed=False)
        self.polls += 1
        if self.polls in self.stall:
            self.clock.sleep(self.stall[self.polls])
        return None if self.polls in self.silent else self._state(armed=True)

    def send_command(self, u, armed=True):
        if armed:
            self.commands += 1
        else:
            self.disarms += 1
            self.disarm_times.append(self.clock())

    def stats(self):
        return {"received": {"state": self._seq}, "dropped": {}, "sent": {"command": self.commands},
                "missing": 0, "superseded": 0, "send_errors": 0}

    def close(self):
        pass


def test_the_model_error_filter_learns_a_constant_disturbance_and_the_prediction_uses_it(short):
    """On the linear model (29) with a constant v: w_hat converges to the one-period image
    G_d v (geometrically, by 1 - g a period), and 20 predicted periods then follow the true
    states exactly, where the model alone drifts by the disturbance's effect."""
    from lmpc_cli.models import discretize

    _, cfg, plan = short
    mdl = plan.model
    Ad, Bd, Gd = discretize(mdl.A, mdl.B, mdl.G, plan.Ts)
    rng = np.random.default_rng(0)
    v = rng.normal(0.0, 0.2, mdl.nv)
    x, w = plan.x[0].copy(), np.zeros(mdl.n)
    for k in range(200):
        u = rng.normal(0.0, 0.1, mdl.m)
        x_next = Ad @ x + Bd @ u + Gd @ v
        w = realtime.update_model_error(w, x_next, x, u, Ad, Bd)
        x = x_next
    np.testing.assert_allclose(w, Gd @ v, atol=1e-8 * np.abs(Gd @ v).max())
    xp, xt, xm = x.copy(), x.copy(), x.copy()
    for _ in range(20):
        u = rng.normal(0.0, 0.1, mdl.m)
        xt = Ad @ xt + Bd @ u + Gd @ v
        xp = realtime.predict_state(Ad, Bd, xp, u, w)
        xm = realtime.predict_state(Ad, Bd, xm, u, np.zeros(mdl.n))
    assert np.abs(xp - xt).max() <= 1e-6 * np.abs(xt - xm).max()


class _PlantVehicle(_ScriptedVehicle):
    """A scripted vehicle with the simulated plant of ``lmpc fly --plant sim`` inside. Its clock
    is the controller's ticks: each poll integrates the plant, one period at a time with the last
    command received, up to the tick due now (a tick the loop skipped is a period the command
    was held), then answers with the measurement, stamped on the vehicle's clock. ``blind``
    (tick, count): from that tick on, the next ``count`` polls are answered with nothing."""

    def __init__(self, plan, cfg, seed, blind=(0, 0)):
        super().__init__(plan)  # a clock of its own
        self.blind_from, self.blind_left = blind
        self.plant = make_plant(cfg, plan, FlyOptions(seed=seed))
        self.plant.reset(plan.x[0])
        self.u, self.ticks, self.t0, self.x_true = np.zeros(M), 0, None, []

    def _state(self, armed: bool):
        return self._answer(self.plant.measure(), armed, self.ticks * self.plan.Ts)

    def poll(self):
        if not self.commands:
            return self._state(armed=False)
        self.polls += 1
        Ts = self.plan.Ts
        if self.t0 is None:  # the first tick after the first command
            self.t0 = self.clock() - 1.5 * Ts
        while self.ticks < int((self.clock() - self.t0) // Ts):
            self.plant.step(self.u, Ts)
            self.ticks += 1
            self.x_true.append(self.plant.true_state)
        if self.ticks >= self.blind_from and self.blind_left > 0:
            self.blind_left -= 1
            return None
        return self._state(armed=True)

    def send_command(self, u, armed=True):
        super().send_command(u, armed)
        if armed:
            self.u = np.array(u, dtype=float)


def _rms_true(vehicle: _PlantVehicle, plan) -> float:
    """RMS xy error (m) of the plant's true states against the plan, tick by tick."""
    xt = np.array(vehicle.x_true)
    k = np.arange(1, xt.shape[0] + 1).clip(max=plan.t.size - 1)  # tick j ends period j - 1
    return float(np.sqrt(np.mean(np.sum((xt[:, :2] - plan.x[k, :2]) ** 2, axis=1))))


@pytest.mark.parametrize("law, corrected", [("default", True), ("paper", True), ("paper", False)])
def test_ten_blind_periods_are_flown_on_the_corrected_prediction(short, law, corrected, monkeypatch):
    """Ten periods with no state (tolerated by a 20-period timeout): the loop predicts the
    estimate with the model and its filtered one-step error, and tracks within 1.5x of the
    flight that saw every state. With the plain model prediction (the disturbance left out) the
    commands flown blind upset the vehicle under the paper's online law (s = 5, Gauss-Laguerre
    instants, which has a second equilibrium far off the path): the test shows that case fails
    the bound. (The default online law recovers even from the plain prediction.)"""
    _, cfg, plan = short
    if law == "paper":
        cfg = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, s=5,
                                                                      t_constraints="gauss-laguerre"))
    if not corrected:
        monkeypatch.setattr(realtime, "update_model_error", lambda w, *a, **k: w)
    cfg20 = _with_timeout(cfg, 20)
    every = _PlantVehicle(plan, cfg, seed=3)
    _fly_scripted(plan, cfg20, every)
    blind = _PlantVehicle(plan, cfg, seed=3, blind=(120, 10))
    fl = _fly_scripted(plan, cfg20, blind)
    assert fl.status == "completed", fl.status_reason
    assert fl.extra["states_predicted"] >= 10
    ref, got = _rms_true(every, plan), _rms_true(blind, plan)
    assert (got <= 1.5 * ref) == corrected, (got, ref)


def _with_timeout(cfg, periods: int):
    """``cfg`` with ``safety.state_timeout_periods = periods`` (3 is the default)."""
    return dataclasses.replace(cfg, safety=dataclasses.replace(cfg.safety, state_timeout_periods=periods))


def test_a_stall_of_the_controller_itself_is_not_a_silent_link(short):
    """The default timeout of 3 periods is counted on the loop's own ticks too: a 100 ms stall
    of the controller's process (here: inside a poll) after which the first poll holds nothing
    fresh (the vehicle's host stalled with it) is bridged by the model's prediction; the steps
    the stall swallowed are logged as deadline misses, and the flight completes."""
    _, cfg, plan = short
    v = _ScriptedVehicle(plan, stall={50: 0.1}, silent={51})
    fl = _fly_scripted(plan, _with_timeout(cfg, 3), v, FlyOptions(seed=1))
    assert fl.status == "completed", fl.status_reason
    assert fl.t.size == plan.t.size and v.disarms == realtime.DISARM_REPEAT
    # on the loop's clock, exactly: step 50 overran by the stall, the loop woke 9 periods late
    # at step 51 and skipped to step 60; nothing else missed (no host here to stall it)
    assert fl.extra["steps_skipped"] == 9 and fl.extra["late_wakeups"] == 1
    assert np.flatnonzero(fl.deadline_miss).tolist() == list(range(50, 60))
    # every skipped step is a miss; the rest are the computed steps that overran
    assert fl.extra["states_predicted"] == 1  # poll 51, the first after the stall, held nothing
    assert fl.extra["deadline_misses"] == fl.extra["steps_skipped"] + fl.extra["deadline_misses_overrun"]


@pytest.mark.parametrize("stall", [0.0, 0.1])
def test_a_vehicle_silent_for_three_ticks_aborts_the_flight(short, stall):
    """Three polls in a row with nothing fresh, the loop running (after a stall of its own, or
    not): aborted at the third, 'no fresh state', the vehicle told (disarm)."""
    _, cfg, plan = short
    v = _ScriptedVehicle(plan, stall={40: stall}, silent={40, 41, 42})
    fl = _fly_scripted(plan, _with_timeout(cfg, 3), v, FlyOptions(seed=1))
    assert fl.status == "aborted" and "no fresh state" in fl.status_reason, fl.status_reason
    assert v.polls == 42 and v.disarms == realtime.DISARM_REPEAT
    assert fl.t.size < plan.t.size and np.all(np.isfinite(fl.x))


def test_the_vehicle_failsafe_counts_its_own_ticks(short):
    """After a stall of the vehicle's process (no tick for 60 ms, no command read), its first
    tick holds the last command; only after 3 of its own ticks with no command does it fall
    back to the hover trim (FAILSAFE), and the next command re-arms it."""
    _, cfg, _ = short
    ep = sitl.VehicleEndpoint(sitl.make_vehicle(cfg, ideal=True), N, M, cfg.controller.Ts, failsafe_periods=3)
    peer = (LOCAL, 40000)
    t0, Ts = 100.0, cfg.controller.Ts
    ep.on_datagram(pack_heartbeat(1, t0, N, M), peer, t0, arrival=t0)
    u = np.full(M, 0.01)
    ep.on_datagram(pack_command(2, t0, u, N, armed=True), peer, t0, arrival=t0)
    assert ep.mode == sitl.ARMED
    ep.on_tick(t0 + 0.06)  # the first tick after the stall: 6 periods on the clock, 1 tick
    assert ep.mode == sitl.ARMED and np.array_equal(ep.u, u)
    ep.on_tick(t0 + 0.06 + Ts)
    assert ep.mode == sitl.ARMED
    ep.on_tick(t0 + 0.06 + 2 * Ts)  # the third tick without a command
    assert ep.mode == sitl.FAILSAFE and not np.any(ep.u) and ep.failsafe_events == 1
    ep.on_datagram(pack_command(3, t0 + 0.09, u, N, armed=True), peer, t0 + 0.09, arrival=t0 + 0.09)
    assert ep.mode == sitl.ARMED
    # no stall: 3 periods and 3 ticks without a command, as before
    for j in range(1, 4):
        ep.on_tick(t0 + 0.09 + j * 1.05 * Ts)
    assert ep.mode == sitl.FAILSAFE and ep.failsafe_events == 2


@contextlib.contextmanager
def _sitl_process(config: Path, *args: str):
    """``lmpc sitl`` on a free port (:func:`sitl.spawn`); yields (process, url, stats filled at exit)."""
    p, url = sitl.spawn(config, *args)
    stats: dict = {}
    try:
        yield p, url, stats
    finally:
        if p.poll() is None:
            p.terminate()
        try:
            out, err = p.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            out, err = p.communicate()
        if p.returncode == 0:
            stats.update(json.loads(out))
        stats["returncode"] = p.returncode


def _garbage_sender(targets, stop: threading.Event) -> threading.Thread:
    """Every 50 ms one malformed datagram to each target, from a socket of its own."""
    kinds = [b"", b"noise" * 9, GOOD[:-1] + b"\x00", b"XMPC" + GOOD[4:], _poke(GOOD, 4, "<B", 9)]

    def run():
        with _udp() as s:
            i = 0
            while not stop.wait(0.05):
                for t in targets:
                    s.sendto(kinds[i % len(kinds)], t)
                i += 1

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


@REALTIME
def test_circle_through_the_link_tracks_like_the_in_process_flight(short, tmp_path):
    """Same plan, same seed: the real-time flight over UDP against the SITL process tracks
    within 1.5x (+ 1 mm) of fly.fly. The slack: the logged estimate carries the 0.3 mm
    position noise, and the link adds up to a period of delay. Garbage datagrams sent to
    both sides during the flight are counted and change nothing. (Its deadline misses
    against a bare 100 Hz loop's, and the jitter: ``benchmarks/link_timing.py``.)"""
    path, cfg, plan = short
    seed = 11
    ref = tracking_errors(fly(plan, "0" * 64, cfg, FlyOptions(seed=seed)))["rms_ref_m"]
    with _sitl_process(path, "--seed", str(seed), *TOLERANT) as (proc, url, vstats):
        port = int(url.rsplit(":", 1)[1])
        with UdpVehicle(url, N, M, plan.Ts) as v:
            stop = threading.Event()
            th = _garbage_sender([v.local_address, (LOCAL, port)], stop)
            try:
                fl = realtime.fly_udp(plan, "a" * 64, cfg, FlyOptions(seed=seed), url, vehicle=v)
            finally:
                stop.set()
                th.join(2)
    assert fl.status == "completed", fl.status_reason
    assert fl.t.size == plan.t.size and fl.plant == url and fl.x_true is None
    rms = tracking_errors(fl)["rms_ref_m"]
    figures = {k: v for k, v in fl.extra.items() if k != "link_stats"}
    assert rms <= 1.5 * ref + 1e-3, (rms, ref, figures, vstats)
    # the bookkeeping of misses (their number is a timing figure: benchmarks/link_timing.py)
    assert fl.extra["deadline_misses"] == int(np.sum(fl.deadline_miss))
    ran = fl.solve_s > 0  # the others were skipped after a late wake-up, and count as misses
    assert np.all(fl.step_s[ran] >= fl.solve_s[ran]) and np.all(fl.deadline_miss[~ran])
    assert fl.extra["steps_skipped"] == int(np.sum(~ran))
    # garbage: counted on both sides, by reason
    dropped = json.loads(fl.extra["link_stats"])["dropped"]
    kinds = ("truncated", "magic", "checksum", "version")
    assert sum(dropped.get(r, 0) for r in kinds) >= 20, dropped
    assert sum(vstats["dropped"].get(r, 0) for r in kinds) >= 20, vstats["dropped"]
    assert vstats["returncode"] == 0 and vstats["stopped_by"] == "SIGTERM"
    assert vstats["session_ends"] == {"disarmed by the controller": 1}
    # the log carries the real-time figures
    p = tmp_path / "flight.h5"
    art.write_flight(p, fl, plan.model)
    with h5py.File(p, "r") as f:
        assert f.attrs["plant"] == url and "x_true" not in f
        for k in ("deadline_misses", "jitter_max_s", "jitter_p99_s", "packets_received", "packets_dropped"):
            assert k in f.attrs
        assert f["timing/deadline_miss"].shape == (plan.t.size,)


@REALTIME
def test_five_percent_loss_still_completes_and_the_log_counts_it(short, tmp_path):
    path, cfg, plan = short
    args = ("--seed", "5", "--loss", "0.05", "--delay", "0.002", "--jitter", "0.001", *TOLERANT)
    with _sitl_process(path, *args) as (proc, url, vstats):
        fl = realtime.fly_udp(plan, "b" * 64, cfg, FlyOptions(seed=5), url)
    assert fl.status == "completed", fl.status_reason
    lost, got = fl.extra["packets_missing"], fl.extra["packets_received"]
    assert 0.01 <= lost / (lost + got) <= 0.12, (lost, got)
    # every gap the controller saw was an injected loss, or a pair reordered by the jitter
    # (after a stall the SITL may tick twice within a millisecond)
    reordered = json.loads(fl.extra["link_stats"])["dropped"].get("out_of_order", 0)
    assert lost <= vstats["states_lost_injected"] + reordered
    assert fl.extra["states_predicted"] >= 1
    art.write_flight(tmp_path / "lossy.h5", fl, plan.model)
    with h5py.File(tmp_path / "lossy.h5", "r") as f:
        assert f.attrs["packets_missing"] == lost


def test_a_vehicle_gone_silent_is_noticed_after_the_state_timeout_on_the_controllers_clock(short):
    """The deterministic half of "killing the vehicle aborts within half a second": with the
    test configs' timeout of 20 periods, a vehicle silent from tick 100 on is noticed at the
    20th silent tick, and the disarm goes out 0.2 s (on the loop's clock) after the last state
    came. (How soon that is in real time, a process killed: ``benchmarks/link_timing.py``.)"""
    _, cfg, plan = short
    v = _ScriptedVehicle(plan, silent=range(100, plan.t.size + 1))
    fl = _fly_scripted(plan, _with_timeout(cfg, 20), v, FlyOptions(seed=2))
    assert fl.status == "aborted" and "no fresh state" in fl.status_reason, fl.status_reason
    assert "at 20 consecutive ticks" in fl.status_reason and "20.0 periods old" in fl.status_reason
    assert v.polls == 119 and fl.t.size == 119 and v.disarms == realtime.DISARM_REPEAT
    assert v.disarm_times[0] - v.latest_time == pytest.approx(20 * plan.Ts, abs=1e-9)
    assert fl.extra["states_predicted"] == 19 and fl.extra["deadline_misses"] == 0


@REALTIME
def test_killing_the_vehicle_aborts_the_flight_with_a_log(short, tmp_path):
    """With the test configs' state timeout of 20 periods (0.2 s); see the module docstring.
    (The latency from the kill to the abort: ``benchmarks/link_timing.py``.)"""
    path, cfg, plan = short
    killed = {}
    with _sitl_process(path, "--seed", "2") as (proc, url, _):
        def progress(done, total):
            if done >= 100 and not killed:
                proc.kill()
                killed["at"] = done

        fl = realtime.fly_udp(plan, "c" * 64, cfg, FlyOptions(seed=2), url, progress=progress)
    assert killed["at"] == 100
    assert fl.status == "aborted" and "no fresh state" in fl.status_reason, fl.status_reason
    assert 100 <= fl.t.size < plan.t.size
    p = tmp_path / "aborted.h5"
    art.write_flight(p, fl, plan.model)
    back = art.read_flight(p)
    assert back.status == "aborted" and back.t.size == fl.t.size and np.all(np.isfinite(back.x))


def _cli_flight_running(plan_path: Path, out: Path, url: str) -> tuple[subprocess.Popen, bytes]:
    """``lmpc fly PLAN --plant URL`` through the console script's entry point, returned once its
    flight loop runs (its progress bar's label, then 0.3 s), with what it wrote to stderr."""
    import os

    lmpc = [sys.executable, "-c", "from lmpc_cli.cli import entry; entry()"]  # the console script
    proc = subprocess.Popen([*lmpc, "fly", str(plan_path), "-o", str(out), "--plant", url],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    seen, end = b"", time.perf_counter() + 60
    while b"fly" not in seen and time.perf_counter() < end:
        r, _, _ = select.select([proc.stderr], [], [], 1.0)
        chunk = os.read(proc.stderr.fileno(), 4096) if r else b""  # unbuffered: select stays true
        if r and not chunk:
            break
        seen += chunk
    time.sleep(0.3)
    assert proc.poll() is None, f"the flight ended before the test could act: {seen!r}"
    return proc, seen


@REALTIME
@pytest.mark.parametrize("event, reason", [("SIGINT", "interrupted by the user"),
                                           ("vehicle killed", "no fresh state")])
def test_lmpc_fly_over_udp_aborts_writes_the_log_and_exits_1(short, tmp_path, event, reason):
    """The CLI end to end: ``lmpc fly PLAN --plant udp://...`` against the SITL process, and
    once its flight loop runs, Ctrl-C (SIGINT) or the SITL process killed (noticed after the
    test config's 20 silent periods): exit 1, no traceback, an aborted log with the reason.
    (How soon it exits, 0.5 s at most since the interpreter's teardown is skipped by
    ``cli._exit``: ``benchmarks/link_timing.py``; here only a 30 s hang guard.)"""
    import signal

    path, cfg, plan = short
    plan_path, out = tmp_path / "plan.h5", tmp_path / "flight.h5"
    art.write_plan(plan_path, plan)
    with _sitl_process(path, *TOLERANT) as (vehicle_proc, url, vstats):
        proc, seen = _cli_flight_running(plan_path, out, url)
        try:
            if event == "SIGINT":
                proc.send_signal(signal.SIGINT)
            else:
                vehicle_proc.kill()
            proc.wait(timeout=30)
            err = (seen + proc.stderr.read()).decode()
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.communicate()
    assert proc.returncode == 1, err
    assert "Traceback" not in err and f"flight aborted: {reason}" in err, err
    fl = art.read_flight(out)
    assert fl.status == "aborted" and reason in fl.status_reason and fl.plant == url
    assert 0 < fl.t.size < plan.t.size
    if event == "SIGINT":
        assert vstats["session_ends"] == {"disarmed by the controller": 1}


def test_the_udp_log_records_the_online_problem_and_the_box(short):
    """The real-time loop's log carries the same figures as the in-process one (docs/ARTIFACTS.md)."""
    _, cfg, plan = short
    vehicle = _PlantVehicle(plan, cfg, seed=3)
    fl = _fly_scripted(plan, _with_timeout(cfg, 20), vehicle)
    ex = fl.extra
    assert (ex["online_s"], ex["online_t_constraints"], bool(ex["offset_free"])) == \
        (cfg.controller.s, cfg.controller.t_constraints, False)
    assert ex["applied_violation"] <= 1e-9 and ex["commanded_violation"] >= 0
    assert 0 <= ex["steps_at_box_pct"] <= 100 and 0 <= ex["steps_clipped_pct"] <= 100
