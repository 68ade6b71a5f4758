"""The UDP vehicle link: wire protocol (version 1) and the controller-side client.

The protocol is specified in ``docs/protocol.md``; this module is its
reference implementation. Every datagram is

====== ====== =========== ===================================================
offset size   field       meaning
====== ====== =========== ===================================================
0      4      magic       ``b"LMPC"``
4      1      version     :data:`VERSION` (1)
5      1      type        :class:`MsgType`: 1 state, 2 command, 3 heartbeat
6      1      n           number of states of the sender's model (1..255)
7      1      m           number of inputs of the sender's model (1..255)
8      2      length      payload length in bytes
10     2      flags       bit 0 ARMED, bit 1 FAILSAFE; other bits zero
12     4      seq         sender's sequence number (1, 2, ...; per sender)
16     4      ack         newest seq accepted from the peer (0: none yet)
20     8      stamp       sender's monotonic clock at sending, s (any origin)
28     length payload     float64 values: n states, m input deviations, or
                          (heartbeat) nothing or the n-state initial state
28+len 4      crc32       zlib.crc32 of bytes [0, 28 + length)
====== ====== =========== ===================================================

all little-endian. Units are those of the model (SI for the Flying Platform,
:mod:`lmpc_cli.frames`); commands are deviations from the hover input.

Validation is pure (:func:`unpack` never raises on any bytes: it returns the
reason of a rejection); sequence and freshness checks are per sender
(:class:`SequenceFilter`); :class:`UdpVehicle` is the controller's socket.
Every rejected datagram is counted by reason and never acted on.
"""

from __future__ import annotations

import dataclasses
import enum
import ipaddress
import math
import os
import select
import socket
import struct
import sys
import time
import zlib
from collections import Counter
from urllib.parse import urlsplit

import numpy as np

from ..errors import ConfigError, LmpcError

__all__ = [
    "MAGIC", "VERSION", "MsgType", "FLAG_ARMED", "FLAG_FAILSAFE", "HEADER_SIZE", "CRC_SIZE",
    "MAX_DATAGRAM", "REJECT_REASONS", "FILTER_REASONS", "Message", "pack", "pack_state",
    "pack_command", "pack_heartbeat", "unpack", "check_dims", "SequenceFilter", "parse_url",
    "UdpVehicle", "enable_rx_timestamps", "recv_datagram", "set_realtime_priority", "restore_priority",
]

MAGIC = b"LMPC"
VERSION = 1


class MsgType(enum.IntEnum):
    """Message types of protocol version 1."""

    STATE = 1       #: vehicle -> controller: state estimate (n values)
    COMMAND = 2     #: controller -> vehicle: input deviation (m values) and arm flag
    HEARTBEAT = 3   #: either way: liveness; from the controller optionally the initial state


FLAG_ARMED = 0x0001     #: command: act on it; state: the vehicle is following commands
FLAG_FAILSAFE = 0x0002  #: state only: the vehicle lost commands and holds its failsafe input

_ALLOWED_FLAGS = {MsgType.STATE: FLAG_ARMED | FLAG_FAILSAFE, MsgType.COMMAND: FLAG_ARMED,
                  MsgType.HEARTBEAT: 0}

_HEADER = struct.Struct("<4sBBBBHHIId")
_CRC = struct.Struct("<I")
HEADER_SIZE = _HEADER.size  # 28
CRC_SIZE = _CRC.size        # 4
MAX_DIM = 255
MAX_SEQ = 2 ** 32 - 1
#: largest valid datagram (n = 255 states) is 28 + 2040 + 4 bytes; receive buffers are this big
MAX_DATAGRAM = 4096

#: reasons :func:`unpack` / :func:`check_dims` give, in the order they are checked
REJECT_REASONS = ("truncated", "magic", "version", "type", "length", "checksum", "header",
                  "nonfinite", "dimension")
#: reasons :class:`SequenceFilter` gives
FILTER_REASONS = ("duplicate", "out_of_order", "stale")


@dataclasses.dataclass(frozen=True)
class Message:
    """One decoded datagram.

    type : :class:`MsgType`
    seq : sender's sequence number (>= 1)
    ack : newest sequence number the sender accepted from us (0: none yet)
    stamp : sender's monotonic clock at sending, s
    flags : bit field (:data:`FLAG_ARMED`, :data:`FLAG_FAILSAFE`)
    n, m : the sender's model dimensions
    values : (n,) state, (m,) input deviation, or (0,)/(n,) for a heartbeat;
        model units (SI for the Flying Platform)
    """

    type: MsgType
    seq: int
    ack: int
    stamp: float
    flags: int
    n: int
    m: int
    values: np.ndarray

    @property
    def armed(self) -> bool:
        return bool(self.flags & FLAG_ARMED)

    @property
    def failsafe(self) -> bool:
        return bool(self.flags & FLAG_FAILSAFE)


# ----------------------------------------------------------------------------- packing


def _payload_len(mtype: MsgType, n: int, m: int) -> tuple[int, ...]:
    """Allowed payload lengths in bytes for a message type and model size."""
    if mtype == MsgType.STATE:
        return (8 * n,)
    if mtype == MsgType.COMMAND:
        return (8 * m,)
    return (0, 8 * n)


def pack(mtype: MsgType | int, seq: int, stamp: float, n: int, m: int, values=(), flags: int = 0,
         ack: int = 0) -> bytes:
    """Encode one datagram (see the module docstring for the layout).

    Parameters
    ----------
    mtype : message type
    seq : sequence number, 1 .. 2**32 - 1
    stamp : sender's monotonic clock, s (finite)
    n, m : the sender's model dimensions, 1 .. 255
    values : payload, (n,) for a state, (m,) for a command, (0,) or (n,) for a heartbeat
    flags : bit field allowed for the type
    ack : newest sequence number accepted from the peer, 0 .. 2**32 - 1

    Raises
    ------
    LmpcError
        On any field out of range or a payload of the wrong size or non-finite.
    """
    try:
        mtype = MsgType(int(mtype))
    except ValueError:
        raise LmpcError(f"pack: unknown message type {mtype!r}") from None
    for name, v, lo, hi in (("n", n, 1, MAX_DIM), ("m", m, 1, MAX_DIM), ("seq", seq, 1, MAX_SEQ),
                            ("ack", ack, 0, MAX_SEQ)):
        if isinstance(v, bool) or int(v) != v or not lo <= int(v) <= hi:
            raise LmpcError(f"pack: {name} must be an integer in [{lo}, {hi}], got {v!r}")
    if int(flags) & ~_ALLOWED_FLAGS[mtype]:
        raise LmpcError(f"pack: flags {flags:#06x} not allowed on a {mtype.name.lower()} message")
    stamp = float(stamp)
    if not math.isfinite(stamp):
        raise LmpcError(f"pack: stamp must be finite, got {stamp}")
    vals = np.ascontiguousarray(np.asarray(values, dtype="<f8").ravel())
    if vals.nbytes not in _payload_len(mtype, int(n), int(m)):
        want = " or ".join(str(b // 8) for b in _payload_len(mtype, int(n), int(m)))
        raise LmpcError(f"pack: a {mtype.name.lower()} message with n={n}, m={m} carries {want} "
                        f"values, got {vals.size}")
    if not np.all(np.isfinite(vals)):
        raise LmpcError(f"pack: {mtype.name.lower()} payload contains NaN or infinite values")
    body = _HEADER.pack(MAGIC, VERSION, int(mtype), int(n), int(m), vals.nbytes, int(flags), int(seq),
                        int(ack), stamp) + vals.tobytes()
    return body + _CRC.pack(zlib.crc32(body))


def pack_state(seq: int, stamp: float, x: np.ndarray, m: int, flags: int = 0, ack: int = 0) -> bytes:
    """A state message: x (n,) absolute state estimate, model units; m: the vehicle's input count."""
    x = np.asarray(x, dtype=float).ravel()
    return pack(MsgType.STATE, seq, stamp, x.size, m, x, flags, ack)


def pack_command(seq: int, stamp: float, u: np.ndarray, n: int, armed: bool, ack: int = 0) -> bytes:
    """A command message: u (m,) input deviation from hover, model units; ``armed=False`` disarms."""
    u = np.asarray(u, dtype=float).ravel()
    return pack(MsgType.COMMAND, seq, stamp, n, u.size, u, FLAG_ARMED if armed else 0, ack)


def pack_heartbeat(seq: int, stamp: float, n: int, m: int, x_init: np.ndarray | None = None,
                   ack: int = 0) -> bytes:
    """A heartbeat; from the controller, ``x_init`` (n,) is the state it expects the vehicle in."""
    vals = () if x_init is None else np.asarray(x_init, dtype=float).ravel()
    return pack(MsgType.HEARTBEAT, seq, stamp, n, m, vals, 0, ack)


# ----------------------------------------------------------------------------- validation


def unpack(data: bytes, n: int | None = None, m: int | None = None) -> tuple[Message | None, str]:
    """Decode and validate one datagram. Never raises.

    Parameters
    ----------
    data : the datagram's bytes
    n, m : the receiver's model dimensions; None skips that check

    Returns
    -------
    (message, "") when valid, else (None, reason) with reason one of
    :data:`REJECT_REASONS`, checked in that order: ``truncated`` (shorter
    than the header and checksum, or than its declared length), ``magic``,
    ``version``, ``type``, ``length`` (declared length inconsistent with the
    datagram size or with the type and n, m), ``checksum``, ``header``
    (reserved flag bits set, or seq 0), ``nonfinite`` (a NaN or infinite value),
    ``dimension`` (n or m differ from the receiver's).
    """
    try:
        data = bytes(data)
    except (TypeError, ValueError):
        return None, "truncated"
    if len(data) < HEADER_SIZE + CRC_SIZE:
        return None, "truncated"
    magic, version, mtype, dn, dm, length, flags, seq, ack, stamp = _HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        return None, "magic"
    if version != VERSION:
        return None, "version"
    if mtype not in _ALLOWED_FLAGS:
        return None, "type"
    mtype = MsgType(mtype)
    total = HEADER_SIZE + length + CRC_SIZE
    if len(data) < total:
        return None, "truncated"
    if len(data) > total or dn < 1 or dm < 1 or length not in _payload_len(mtype, dn, dm):
        return None, "length"
    (crc,) = _CRC.unpack_from(data, HEADER_SIZE + length)
    if zlib.crc32(data[:HEADER_SIZE + length]) != crc:
        return None, "checksum"
    if flags & ~_ALLOWED_FLAGS[mtype] or seq < 1:
        return None, "header"
    values = np.frombuffer(data, dtype="<f8", count=length // 8, offset=HEADER_SIZE).astype(float)
    if not (math.isfinite(stamp) and np.all(np.isfinite(values))):
        return None, "nonfinite"
    msg = Message(mtype, seq, ack, stamp, flags, dn, dm, values)
    reason = check_dims(msg, n, m)
    return (None, reason) if reason else (msg, "")


def check_dims(msg: Message, n: int | None, m: int | None) -> str:
    """``"dimension"`` when the message's n or m differ from the receiver's, else ``""``."""
    if (n is not None and msg.n != n) or (m is not None and msg.m != m):
        return "dimension"
    return ""


class SequenceFilter:
    """Per-sender ordering and freshness check.

    A message is accepted when its sequence number is above every one
    accepted before (``duplicate``: equal to the newest; ``out_of_order``:
    older) and it is not older than ``max_age_s``: its one-way delay
    ``recv - stamp`` exceeds the smallest delay seen from this sender (which
    absorbs the unknown clock offset and the fixed transport delay) by more
    than ``max_age_s`` (``stale``). A stale message still advances the
    newest sequence number (anything older is staler still).

    Attributes
    ----------
    last_seq : newest sequence number accepted (0: none)
    missing : datagrams never seen, from gaps in the sequence numbers (lost
        in transit, or arriving later and dropped as out of order)
    """

    def __init__(self, max_age_s: float):
        if not (max_age_s > 0 and math.isfinite(max_age_s)):
            raise LmpcError(f"SequenceFilter: max_age_s must be positive and finite, got {max_age_s}")
        self.max_age_s = float(max_age_s)
        self.reset()

    def reset(self) -> None:
        """Forget the sender (a new session)."""
        self.last_seq = 0
        self.missing = 0
        self._offset: float | None = None

    def check(self, seq: int, stamp: float, recv_time: float) -> str:
        """``""`` to accept the message, else the reason to drop it (:data:`FILTER_REASONS`).

        seq : the message's sequence number; stamp : its sender time, s;
        recv_time : when it arrived, s, on one receiver clock for all of this
            sender's messages (:func:`recv_datagram` gives CLOCK_REALTIME).
        """
        if seq == self.last_seq:
            return "duplicate"
        if seq < self.last_seq:
            return "out_of_order"
        if self.last_seq:
            self.missing += seq - self.last_seq - 1
        self.last_seq = seq
        delay = recv_time - stamp
        if self._offset is None or delay < self._offset:
            self._offset = delay
        if delay - self._offset > self.max_age_s:
            return "stale"
        return ""


# ----------------------------------------------------------------------------- sockets

#: Linux SO_TIMESTAMPNS / SCM_TIMESTAMPNS (not exported by the socket module)
_SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@ll")


def enable_rx_timestamps(sock: socket.socket) -> bool:
    """Ask the kernel to stamp every received datagram (Linux); False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
    except OSError:
        return False
    return True


def recv_datagram(sock: socket.socket) -> tuple[bytes, tuple, float]:
    """Read one datagram without blocking: (data, sender address, arrival time).

    The arrival time is the kernel's receive stamp (CLOCK_REALTIME, s) when
    :func:`enable_rx_timestamps` is on, else ``time.time()`` at the read: the
    same clock either way, so a reader that was descheduled does not mistake
    datagrams waiting in its own buffer for datagrams the network delivered
    late. Raises BlockingIOError when nothing is waiting.
    """
    data, anc, _, addr = sock.recvmsg(MAX_DATAGRAM, _ANC_SPACE)
    for level, kind, payload in anc:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(payload)
            return data, addr, sec + 1e-9 * nsec
    return data, addr, time.time()


_ANC_SPACE = socket.CMSG_SPACE(_TIMESPEC.size)


def set_realtime_priority(priority: int | None) -> tuple[int, object] | None:
    """Run the calling process under SCHED_FIFO at ``priority`` (1..99) if allowed.

    Returns the previous (policy, param) to restore with
    :func:`restore_priority`, or None when ``priority`` is None or the system
    refuses (no privilege, not Linux): the caller then runs at normal priority.
    The kernel's RT throttling (``sched_rt_runtime_us``) bounds what a
    runaway real-time loop can take.
    """
    if priority is None or not hasattr(os, "sched_setscheduler"):
        return None
    try:
        old = (os.sched_getscheduler(0), os.sched_getparam(0))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (OSError, ValueError):
        return None
    return old


def restore_priority(old: tuple[int, object] | None) -> None:
    """Undo :func:`set_realtime_priority`."""
    if old is not None:
        try:
            os.sched_setscheduler(0, old[0], old[1])
        except OSError:  # pragma: no cover
            pass


# ----------------------------------------------------------------------------- the client


def parse_url(url: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` -> (host, port). Raises ConfigError naming the problem."""
    try:
        parts = urlsplit(str(url))
        port = parts.port
    except ValueError as exc:
        raise ConfigError(f"--plant: invalid URL {url!r} ({exc})") from None
    if parts.scheme != "udp" or not parts.hostname or port is None or parts.path not in ("", "/"):
        raise ConfigError(f"--plant: expected udp://HOST:PORT, got {url!r}")
    if not 1 <= port <= 65535:
        raise ConfigError(f"--plant: port must be in 1..65535, got {port}")
    return parts.hostname, port


def _resolve(host: str, port: int) -> tuple[str, int]:
    try:
        infos = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise ConfigError(f"--plant: cannot resolve host {host!r} ({exc.strerror})") from None
    return infos[0][4][0], port


def drain_newest(vehicle, recv, clock, handle):
    """Drain ``vehicle``'s socket without blocking; the newest valid state read now, or None.

    ``recv()`` gives ``(data, addr, arrival)``, ``handle(data, addr, arrival, now)`` the valid
    state or None, ``now`` is ``clock()`` after the read. A refused read counts in
    ``vehicle.dropped["refused"]``, a state read after another in this drain in
    ``vehicle.superseded``; the newest sets ``vehicle.latest`` and ``vehicle.latest_time``.
    """
    newest = None
    while True:
        try:
            data, addr, arrival = recv()
        except (BlockingIOError, InterruptedError):
            break
        except OSError:  # ECONNREFUSED: an ICMP error for an earlier send
            vehicle.dropped["refused"] += 1
            continue
        now = clock()
        msg = handle(data, addr, arrival, now)
        if msg is not None:
            if newest is not None:
                vehicle.superseded += 1
            newest = msg
            vehicle.latest, vehicle.latest_time = msg, now
    return newest


def wait_readable(sock: socket.socket, timeout: float) -> bool:
    """Block until ``sock`` is readable or ``timeout`` s pass; False on a closed socket."""
    try:
        r, _, _ = select.select([sock], [], [], max(0.0, timeout))
    except (OSError, ValueError):
        return False
    return bool(r)


class UdpVehicle:
    """The controller's end of the link to one vehicle at ``udp://HOST:PORT``.

    Opens an unconnected, non-blocking UDP socket on an ephemeral port (on
    127.0.0.1 when the vehicle is on the loopback, else on all interfaces).
    :meth:`poll` drains it and returns the newest valid state; everything
    else is counted in :attr:`dropped` by reason and ignored.

    Parameters
    ----------
    url : ``udp://HOST:PORT`` of the vehicle
    n, m : the plan's model dimensions (a vehicle with others is rejected)
    Ts : controller period, s
    max_age_s : a state older than this is stale (default 2 Ts)
    """

    def __init__(self, url: str, n: int, m: int, Ts: float, max_age_s: float | None = None):
        self.name = str(url)
        self.n, self.m, self.Ts = int(n), int(m), float(Ts)
        self.address = _resolve(*parse_url(url))
        loopback = ipaddress.ip_address(self.address[0]).is_loopback
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(("127.0.0.1" if loopback else "0.0.0.0", 0))
            self.sock.setblocking(False)
            self.rx_timestamps = enable_rx_timestamps(self.sock)
        except OSError:
            self.sock.close()
            raise
        self.filter = SequenceFilter(max_age_s if max_age_s is not None else 2.0 * self.Ts)
        self.seq = 0
        self.received: Counter = Counter()   # valid messages accepted, by type name
        self.dropped: Counter = Counter()    # datagrams ignored, by reason
        self.sent: Counter = Counter()       # datagrams sent, by type name
        self.superseded = 0                  # valid states replaced by a newer one in the same drain
        self.send_errors = 0
        self.peer_dims: tuple[int, int] | None = None  # (n, m) a mismatched vehicle announced
        self.latest: Message | None = None   # newest accepted state
        self.latest_time = -math.inf         # when it was read, perf_counter s

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    # -- sending ---------------------------------------------------------------
    def _send(self, data: bytes, kind: str) -> None:
        try:
            self.sock.sendto(data, self.address)
            self.sent[kind] += 1
        except OSError:  # e.g. ECONNREFUSED from an earlier ICMP error, ENOBUFS
            self.send_errors += 1

    def _next_seq(self) -> int:
        self.seq += 1
        return self.seq

    def send_heartbeat(self, x_init: np.ndarray | None = None) -> int:
        """Send a heartbeat carrying the initial state x_init (n,) we expect; returns its seq."""
        seq = self._next_seq()
        self._send(pack_heartbeat(seq, time.perf_counter(), self.n, self.m, x_init,
                                  ack=self.filter.last_seq), "heartbeat")
        return seq

    def send_command(self, u: np.ndarray, armed: bool = True) -> int:
        """Send the input deviation u (m,) (model units); ``armed=False`` disarms. Returns its seq."""
        seq = self._next_seq()
        self._send(pack_command(seq, time.perf_counter(), u, self.n, armed, ack=self.filter.last_seq),
                   "command" if armed else "disarm")
        return seq

    # -- receiving -------------------------------------------------------------
    def handle(self, data: bytes, addr, arrival: float) -> Message | None:
        """Validate one datagram that arrived at ``arrival`` (:func:`recv_datagram`'s clock, s);
        the accepted state, or None (a rejection is counted by reason)."""
        msg, reason = unpack(data)
        if msg is not None:
            reason = check_dims(msg, self.n, self.m)
            if reason:
                self.peer_dims = (msg.n, msg.m)
        if not reason and (addr[0], addr[1]) != self.address:
            reason = "foreign"
        if not reason:
            reason = self.filter.check(msg.seq, msg.stamp, arrival)
        if not reason and msg.type != MsgType.STATE:
            self.received[msg.type.name.lower()] += 1
            return None
        if reason:
            self.dropped[reason] += 1
            return None
        self.received["state"] += 1
        return msg

    def poll(self) -> Message | None:
        """Drain the socket without blocking; the newest valid state read now, or None."""
        return drain_newest(self, lambda: recv_datagram(self.sock), time.perf_counter,
                            lambda data, addr, arrival, now: self.handle(data, addr, arrival))

    def wait(self, timeout: float) -> bool:
        """Block until a datagram is readable or ``timeout`` s pass (handshake only)."""
        return wait_readable(self.sock, timeout)

    def stats(self) -> dict:
        """Counters as plain ints: received/dropped by kind, sent, missing, superseded."""
        return {"received": dict(self.received), "dropped": dict(self.dropped), "sent": dict(self.sent),
                "missing": int(self.filter.missing), "superseded": int(self.superseded),
                "send_errors": int(self.send_errors)}

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> "UdpVehicle":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

