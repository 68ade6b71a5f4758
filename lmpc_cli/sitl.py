"""The simulated vehicle on the UDP link (software in the loop): ``lmpc sitl``.

:func:`serve` runs the plant of a configuration (the nonlinear simulator of
:mod:`lmpc_cli.vehicles.flying_platform.sim` for the Flying Platform, the linear model (29)
otherwise) in real time and speaks the wire protocol of ``docs/protocol.md``
(:mod:`lmpc_cli.plants.link`) like a vehicle would:

* every controller period Ts (paced by ``time.perf_counter``) it sends its
  state estimate (``measure()``) to the controller it has a session with;
* a session starts with a valid heartbeat, which also puts the vehicle in the
  heartbeat's initial state (when it carries one) and makes its sender the
  controller; the first armed command arms the vehicle and starts the
  integration;
* an armed command is applied the moment it arrives (the plant is integrated
  up to the arrival with the previous one) and held until the next;
* failsafe: after ``failsafe_periods`` periods without a valid command (and
  at least that many of its own ticks since the last one: a stall of this
  process, when the commands sent meanwhile are read at once, is not a silent
  link) the vehicle holds the hover trim (zero deviation) and reports
  FAILSAFE; after
  ``disarm_after_s`` without one, or on a disarm command, the session ends:
  motors off, integration and the state stream stop;
* seeded injection of loss, delay and jitter on its outgoing states (and, with
  ``impair_commands``, on the incoming commands);
* everything is counted: datagrams received by type, dropped by reason
  (:data:`lmpc_cli.plants.link.REJECT_REASONS`, the sequence filter's, and
  ``foreign``, ``unexpected_type``, ``no_session``), lost by injection.

It stops cleanly on SIGINT/SIGTERM (when run in the main thread), when
``stop_event`` is set or after ``duration`` s, and returns its statistics.
``python -m lmpc_cli sitl --config C --port P`` is ``lmpc sitl`` by another name.
"""

from __future__ import annotations

import gc
import heapq
import math
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from typing import Callable

import numpy as np

from . import vehicles
from .config import ExperimentConfig
from .errors import ConfigError, RunTimeFailure
from .metrics import median_p99
from .plants import link
from .plants.link import FLAG_ARMED, FLAG_FAILSAFE, MsgType, SequenceFilter

WAITING, READY, ARMED, FAILSAFE = "waiting", "ready", "armed", "failsafe"


# ----------------------------------------------------------------------------- plants


def make_vehicle(cfg: ExperimentConfig, seed: int = 0, ideal: bool = False):
    """The plant the SITL integrates: the config's vehicle (:func:`lmpc_cli.vehicles.make_plant`,
    as ``lmpc fly --plant sim``), stepped over the intervals between the commands' arrivals."""
    return vehicles.make_plant(cfg, cfg.model, cfg.controller.Ts, seed=seed, ideal=ideal)


# ----------------------------------------------------------------------------- impairment


def impair(rng: np.random.Generator, loss: float, delay: float, jitter: float) -> float | None:
    """One datagram's fate: None if lost (probability ``loss``), else its delay in s,
    uniform in [delay - jitter, delay + jitter], clipped at 0."""
    if loss > 0 and rng.random() < loss:
        return None
    if jitter > 0:
        return max(0.0, delay + jitter * (2.0 * rng.random() - 1.0))
    return delay


# ----------------------------------------------------------------------------- the vehicle


class VehicleEndpoint:
    """The vehicle's side of the protocol: session, failsafe and plant (no sockets).

    Parameters
    ----------
    plant : reset(x0), step(u_dev, dt), measure() (see :func:`make_vehicle`)
    n, m : model dimensions; Ts : period, s
    failsafe_periods : periods without a valid command before holding the hover trim
    disarm_after_s : time without a valid command before the session ends, s
    """

    def __init__(self, plant, n: int, m: int, Ts: float, failsafe_periods: int = 3,
                 disarm_after_s: float = 0.5):
        self.plant, self.n, self.m, self.Ts = plant, n, m, Ts
        self.failsafe_periods = failsafe_periods
        self.failsafe_s = failsafe_periods * Ts
        self.disarm_after_s = disarm_after_s
        self.filter = SequenceFilter(2.0 * Ts)
        self.mode = WAITING
        self.peer: tuple[str, int] | None = None
        self.u = np.zeros(m)
        self.x_init = np.zeros(n)
        self.seq = 0
        self._t_int = 0.0          # plant integrated up to this time (perf_counter s)
        self._last_cmd = 0.0
        self._ticks_since_cmd = 0  # ticks this endpoint ran since the last valid command
        self._announce: tuple[str, int] | None = None
        self._sent = np.zeros((512, 2))  # (seq, time) of recent states, for the latency
        self.received: Counter = Counter()
        self.dropped: Counter = Counter()
        self.session_ends: Counter = Counter()
        self.sessions = 0
        self.failsafe_events = 0
        self.latency: list[float] = []  # state measured -> command using it received, s
        self.armed_s = 0.0
        self.plant.reset(self.x_init)

    # -- integration -----------------------------------------------------------
    @property
    def integrated_to(self) -> float:
        """The plant has been integrated up to this perf_counter time, s (when armed)."""
        return self._t_int

    def _integrate_to(self, t: float) -> None:
        dt = t - self._t_int
        if dt > 1e-7:
            self.plant.step(self.u, dt)
            self.armed_s += dt
            self._t_int = t

    def _end(self, reason: str) -> None:
        self.session_ends[reason] += 1
        self.mode, self.peer = WAITING, None
        self.u = np.zeros(self.m)

    # -- events ----------------------------------------------------------------
    def on_datagram(self, data: bytes, addr, now: float, arrival: float | None = None) -> None:
        """Validate one datagram and act on it (or count why not).

        now : perf_counter time the vehicle acts at, s; arrival : when the
        datagram arrived, on the clock of :func:`lmpc_cli.plants.link.recv_datagram`
        (default: ``time.time()`` now), for the freshness check.
        """
        arrival = time.time() if arrival is None else arrival
        msg, reason = link.unpack(data)
        if msg is not None:
            reason = link.check_dims(msg, self.n, self.m)
            if reason and msg.type == MsgType.HEARTBEAT:
                self._announce = (addr[0], addr[1])  # tell that controller our n, m
        if not reason and msg.type == MsgType.STATE:
            reason = "unexpected_type"
        addr = (addr[0], addr[1])
        if not reason and msg.type == MsgType.HEARTBEAT and self.mode in (WAITING, READY):
            if self.mode == WAITING or addr != self.peer:  # a new session
                self.mode, self.peer = READY, addr
                self.filter.reset()
                self.sessions += 1
            reason = self.filter.check(msg.seq, msg.stamp, arrival)
            if not reason:
                self.received["heartbeat"] += 1
                if msg.values.size:
                    self.x_init = msg.values
                    self.plant.reset(msg.values)
                return
        if not reason and self.mode == WAITING:
            reason = "no_session"
        if not reason and addr != self.peer:
            reason = "foreign"
        if not reason:
            reason = self.filter.check(msg.seq, msg.stamp, arrival)
        if reason:
            self.dropped[reason] += 1
            return
        self.received[msg.type.name.lower()] += 1
        if msg.type != MsgType.COMMAND:
            return
        row = self._sent[msg.ack % self._sent.shape[0]]
        if msg.ack and row[0] == msg.ack:
            self.latency.append(now - row[1])
        try:
            if not msg.armed:
                if self.mode in (ARMED, FAILSAFE):
                    self._integrate_to(now)
                self._end("disarmed by the controller")
                return
            if self.mode == READY:
                self._t_int = now
            else:
                self._integrate_to(now)
        except RunTimeFailure as exc:
            self._end(f"vehicle crashed: {exc}")
            return
        self.u = msg.values
        self._last_cmd = now
        self._ticks_since_cmd = 0
        self.mode = ARMED

    def on_tick(self, now: float) -> list[tuple[bytes, tuple[str, int], bool]]:
        """Advance the plant to ``now``, apply the failsafe; the datagrams to send
        as (data, address, is_state)."""
        try:
            if self.mode in (ARMED, FAILSAFE):
                age = now - self._last_cmd
                self._ticks_since_cmd += 1
                if age > self.disarm_after_s:
                    self._integrate_to(self._last_cmd + self.disarm_after_s)
                    self._end("command timeout")
                else:
                    if (self.mode == ARMED and age > self.failsafe_s
                            and self._ticks_since_cmd >= self.failsafe_periods):
                        self._integrate_to(self._last_cmd + self.failsafe_s)
                        self.u = np.zeros(self.m)  # hover trim
                        self.mode = FAILSAFE
                        self.failsafe_events += 1
                    self._integrate_to(now)
        except RunTimeFailure as exc:
            self._end(f"vehicle crashed: {exc}")
        out = []
        if self._announce is not None:
            self.seq += 1
            out.append((link.pack_heartbeat(self.seq, now, self.n, self.m), self._announce, False))
            self._announce = None
        if self.peer is not None:
            self.seq += 1
            flags = (FLAG_ARMED if self.mode in (ARMED, FAILSAFE) else 0) | \
                (FLAG_FAILSAFE if self.mode == FAILSAFE else 0)
            x = self.plant.measure()
            if np.all(np.isfinite(x)):
                out.append((link.pack_state(self.seq, now, x, self.m, flags, ack=self.filter.last_seq),
                            self.peer, True))
                self._sent[self.seq % self._sent.shape[0]] = (self.seq, now)
        return out


# ----------------------------------------------------------------------------- the server


def _check(value, name: str, lo: float, hi: float, hi_open: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"sitl: {name} must be a number, got {value!r}") from None
    if not (math.isfinite(v) and lo <= v and (v < hi if hi_open else v <= hi)):
        raise ConfigError(f"sitl: {name} must be in [{lo:g}, {hi:g}{')' if hi_open else ']'}, got {value!r}")
    return v


def serve(cfg: ExperimentConfig, port: int, host: str = "127.0.0.1", seed: int = 0, loss: float = 0.0,
          delay: float = 0.0, jitter: float = 0.0, duration: float | None = None, ideal: bool = False,
          stop_event=None, *, impair_commands: bool = False, failsafe_periods: int = 3,
          disarm_after_s: float = 0.5, ready: Callable[[str, int], None] | None = None,
          rt_priority: int | None = None) -> dict:
    """Run the simulated vehicle on ``udp://host:port`` in real time; return its statistics.

    Parameters
    ----------
    cfg : the experiment (model, ``simulation`` section, ``controller.Ts``)
    port : UDP port to listen on (0: any free port, reported to ``ready``)
    host : address to listen on
    seed : seeds the plant's noise and, independently, the link impairment
    loss : probability that an outgoing state is lost, in [0, 1)
    delay, jitter : each outgoing state is delayed by U[delay - jitter, delay + jitter] s (>= 0)
    duration : stop after this many seconds (None: until stopped)
    ideal : no repeatable disturbance and no noise (simulated plants)
    stop_event : a threading/multiprocessing Event; serving stops when it is set
    impair_commands : apply loss, delay and jitter to incoming commands too
    failsafe_periods : periods without a command before holding the hover trim
    disarm_after_s : time without a command before the session ends, s
    ready : called with (host, port) once listening
    rt_priority : run under SCHED_FIFO at this priority (1..99) if the system allows

    Returns
    -------
    dict of plain ints, floats and dicts (JSON-serializable): ticks, overruns,
    states_sent, states_lost_injected, commands_lost_injected, received, dropped,
    sessions, session_ends, failsafe_events, latency_* (state measured -> command
    received), duration_s, stopped_by.
    """
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ConfigError(f"sitl: port must be an integer in 0..65535, got {port!r}")
    loss = _check(loss, "loss", 0.0, 1.0, hi_open=True)
    delay = _check(delay, "delay", 0.0, 10.0)
    jitter = _check(jitter, "jitter", 0.0, 10.0)
    if duration is not None:
        duration = _check(duration, "duration", 0.0, math.inf)
    if isinstance(failsafe_periods, bool) or not isinstance(failsafe_periods, int) or failsafe_periods < 1:
        raise ConfigError(f"sitl: failsafe_periods must be a positive integer, got {failsafe_periods!r}")
    Ts = cfg.controller.Ts
    disarm_after_s = _check(disarm_after_s, "disarm_after_s", failsafe_periods * Ts, math.inf)
    n, m = cfg.model.n, cfg.model.m
    ep = VehicleEndpoint(make_vehicle(cfg, seed=seed, ideal=ideal), n, m, Ts, int(failsafe_periods),
                         disarm_after_s)
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(7,)))
    sock = open_socket(host, port)
    link.enable_rx_timestamps(sock)
    bound = sock.getsockname()

    flag = {"stop": None}
    old = catch_signals(flag)
    st = Counter()
    gc.collect()
    gc.freeze()
    old_sched = link.set_realtime_priority(rt_priority)

    def deliver(entry: tuple) -> None:
        t_due, _, data, addr, arrival = entry
        ep.on_datagram(data, addr, t_due, arrival)

    clock = time.perf_counter
    try:
        t0 = serve_loop(sock, ep, Ts, ready, flag, stop_event, duration, rng, loss, delay, jitter, st,
                   lambda in_q, counter: _drain(sock, ep, rng, impair_commands, loss, delay, jitter, in_q, st,
                                                counter),
                   deliver)
    finally:
        link.restore_priority(old_sched)
        sock.close()
        gc.unfreeze()
        restore_signals(old)
    lat = np.asarray(ep.latency)
    lat_median, lat_p99 = median_p99(lat)
    return {
        "host": bound[0], "port": int(bound[1]), "n": n, "m": m, "Ts": Ts,
        "ticks": st["ticks"], "overruns": st["overruns"], "states_sent": st["states_sent"],
        "states_lost_injected": st["states_lost_injected"],
        "commands_lost_injected": st["commands_lost_injected"], "send_errors": st["send_errors"],
        "received": dict(ep.received), "dropped": dict(ep.dropped), "sessions": ep.sessions,
        "session_ends": dict(ep.session_ends), "failsafe_events": ep.failsafe_events,
        "armed_s": ep.armed_s, "mode": ep.mode,
        "latency_count": int(lat.size),
        "latency_median_s": lat_median if lat.size else None,
        "latency_p99_s": lat_p99 if lat.size else None,
        "latency_max_s": float(np.max(lat)) if lat.size else None,
        "duration_s": clock() - t0, "stopped_by": flag["stop"],
        "rt_priority": rt_priority if old_sched is not None else None,
    }


def open_socket(host: str, port: int) -> socket.socket:
    """A non-blocking UDP socket bound to ``host:port`` (ConfigError, naming why, if it cannot be)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, int(port)))
    except (OSError, OverflowError) as exc:
        sock.close()
        why = getattr(exc, "strerror", None) or exc
        raise ConfigError(f"sitl: cannot listen on {host}:{port}: {why}") from None
    sock.setblocking(False)
    return sock


def catch_signals(flag: dict) -> dict:
    """SIGINT/SIGTERM set ``flag["stop"]`` to the signal's name (main thread only); the old handlers."""
    def _on_signal(signum, frame):
        flag["stop"] = signal.Signals(signum).name

    old = {}
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGINT, signal.SIGTERM):
            old[s] = signal.signal(s, _on_signal)
    return old


def restore_signals(old: dict) -> None:
    for s, h in old.items():
        signal.signal(s, h)


def serve_loop(sock: socket.socket, ep, Ts: float, ready, flag: dict, stop_event, duration: float | None, rng,
               loss: float, delay: float, jitter: float, st: Counter,
               receive: Callable[[list, int], int], deliver: Callable[[tuple], None]) -> float:
    """A simulated vehicle's socket loop (UDP and MAVLink alike), until :func:`should_stop`;
    returns the loop's start time (``time.perf_counter``).

    Each turn: ``receive(in_q, counter) -> counter`` reads the socket first (after a stall of
    this process, the commands that arrived meanwhile take effect at their arrival, before the
    tick's failsafe check; impaired commands are delayed into ``in_q``), then the delayed
    datagrams due are sent (:func:`send_due`), the delayed commands due handed to
    ``deliver(entry)``, the endpoint ticked once a period (:func:`tick`), and the loop waits
    (:func:`wait`). ``ready(host, port)`` is called once before the first turn.
    """
    out_q: list = []
    in_q: list = []
    counter = 0
    clock = time.perf_counter
    if ready is not None:
        host, port = sock.getsockname()[:2]
        ready(host, port)
    t0 = clock()
    next_tick = t0 + Ts
    while not should_stop(flag, stop_event, duration, clock() - t0):
        counter = receive(in_q, counter)
        now = clock()
        send_due(sock, out_q, now, st)
        while in_q and in_q[0][0] <= now:
            deliver(heapq.heappop(in_q))
        if now >= next_tick:
            next_tick, counter = tick(sock, ep, now, next_tick, Ts, rng, loss, delay, jitter, out_q, st, counter)
            continue
        wait(sock, next_tick, out_q, in_q, now)
    return t0


def should_stop(flag: dict, stop_event, duration: float | None, elapsed: float) -> bool:
    """Whether the loop ends (a signal, ``stop_event`` set, ``duration`` s elapsed: ``flag["stop"]`` says which)."""
    if flag["stop"] is None:
        if stop_event is not None and stop_event.is_set():
            flag["stop"] = "stop_event"
        elif duration is not None and elapsed >= duration:
            flag["stop"] = "duration"
    return flag["stop"] is not None


def send_due(sock: socket.socket, out_q: list, now: float, st: Counter) -> None:
    """Send the delayed datagrams due by ``now``."""
    while out_q and out_q[0][0] <= now:
        _, _, data, addr = heapq.heappop(out_q)
        _sendto(sock, data, addr, st)


def tick(sock: socket.socket, ep, now: float, next_tick: float, Ts: float, rng, loss: float, delay: float,
         jitter: float, out_q: list, st: Counter, counter: int) -> tuple[float, int]:
    """One tick of the endpoint: its datagrams sent (states impaired: lost, delayed into ``out_q``);
    the next tick's time (missed ticks skipped, counted as overruns) and the queue counter."""
    for data, addr, is_state in ep.on_tick(now):
        if not is_state:
            _sendto(sock, data, addr, st)
            continue
        st["states_sent"] += 1
        d = impair(rng, loss, delay, jitter)
        if d is None:
            st["states_lost_injected"] += 1
        elif d > 0:
            counter += 1
            heapq.heappush(out_q, (now + d, counter, data, addr))
        else:
            _sendto(sock, data, addr, st)
    st["ticks"] += 1
    next_tick += Ts
    if next_tick <= now:  # woke more than a period late: skip the missed ticks
        skipped = int((now - next_tick) // Ts) + 1
        st["overruns"] += skipped
        next_tick += skipped * Ts
    return next_tick, counter


def wait(sock: socket.socket, next_tick: float, out_q: list, in_q: list, now: float) -> None:
    """Sleep until a datagram arrives, the next tick or the first delayed datagram is due."""
    wake = next_tick
    if out_q:
        wake = min(wake, out_q[0][0])
    if in_q:
        wake = min(wake, in_q[0][0])
    try:
        select.select([sock], [], [], max(0.0, wake - now))
    except InterruptedError:  # pragma: no cover (PEP 475 retries)
        pass


def _drain(sock: socket.socket, ep: VehicleEndpoint, rng, impair_commands: bool, loss: float,
           delay: float, jitter: float, in_q: list, st: Counter, counter: int) -> int:
    """Read every waiting datagram; each acts at its arrival time (the kernel's stamp mapped to
    perf_counter, no earlier than the plant's integration); impaired ones are queued."""
    offset = time.time() - time.perf_counter()  # CLOCK_REALTIME - perf_counter, s
    while True:
        try:
            data, addr, arrival = link.recv_datagram(sock)
        except (BlockingIOError, InterruptedError):
            return counter
        except OSError:  # ECONNREFUSED: ICMP error for an earlier send
            ep.dropped["refused"] += 1
            continue
        t = min(max(arrival - offset, ep.integrated_to), time.perf_counter())
        if impair_commands:
            taken, counter = impair_command(rng, loss, delay, jitter, in_q, st, counter,
                                            lambda d, c: (t + d, c, data, addr, arrival + d))
            if taken:
                continue
        ep.on_datagram(data, addr, t, arrival)


def impair_command(rng, loss: float, delay: float, jitter: float, in_q: list, st: Counter, counter: int,
                   entry: Callable[[float, int], tuple]) -> tuple[bool, int]:
    """A received command impaired (:func:`impair`): lost (counted), or delayed by d into ``in_q``
    as ``entry(d, counter)``; returns (taken, counter): taken if it does not act now."""
    d = impair(rng, loss, delay, jitter)
    if d is None:
        st["commands_lost_injected"] += 1
        return True, counter
    if d > 0:
        counter += 1
        heapq.heappush(in_q, entry(d, counter))
        return True, counter
    return False, counter


def _sendto(sock: socket.socket, data: bytes, addr, st: Counter) -> None:
    try:
        sock.sendto(data, addr)
    except OSError:
        st["send_errors"] += 1


# ----------------------------------------------------------------------------- as a process


def spawn(config, *args: str, timeout: float = 30.0, **popen) -> tuple[subprocess.Popen, str]:
    """Start ``lmpc sitl --config CONFIG --port 0 ARGS`` as a process of its own.

    Returns (process, URL) once it listens; its stdout (text) carries its
    statistics as JSON when it stops (SIGTERM or SIGINT: exit code 0). ``popen``
    goes to :class:`subprocess.Popen` (e.g. ``preexec_fn``).

    Raises
    ------
    RunTimeFailure
        When it does not listen within ``timeout`` s, with what it wrote to stderr.
    """
    return spawn_listening(["--config", str(config), "--port", "0", *args], "udp", "lmpc sitl", timeout, popen)


def spawn_listening(cli: list[str], scheme: str, what: str, timeout: float, popen: dict
                    ) -> tuple[subprocess.Popen, str]:
    """Start ``lmpc sitl CLI``; (process, ``SCHEME://HOST:PORT``) once its stderr says it listens
    there (RunTimeFailure, naming ``what`` and quoting its stderr, if not within ``timeout`` s)."""
    p = subprocess.Popen([sys.executable, "-m", "lmpc_cli", "sitl", *cli],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)
    seen, end = "", time.monotonic() + timeout
    while "\n" not in seen.partition(f"listening on {scheme}://")[2]:  # the whole line
        left = end - time.monotonic()
        r, _, _ = select.select([p.stderr], [], [], max(0.0, left))
        chunk = os.read(p.stderr.fileno(), 4096).decode() if r else ""
        seen += chunk
        if left <= 0 or (r and not chunk):
            p.kill()
            p.communicate()
            raise RunTimeFailure(f"{what} did not start: {seen.strip()!r}")
    url = next(w for w in seen.split() if w.startswith(f"{scheme}://"))
    return p, url
