r"""The real-time flight over the UDP link: ``lmpc fly --plant udp://HOST:PORT``.

The loop of :func:`lmpc_cli.fly.fly` (the step, its safety checks and its record are those
of :mod:`lmpc_cli.flight`), but against a vehicle on the wire protocol of
``docs/protocol.md`` and paced by the monotonic clock (``time.perf_counter``) at 1/Ts:

1. *Handshake.* Heartbeats carrying the plan's initial state ``plan.x[0]``
   go out every period until the vehicle's states acknowledge one (timeout:
   aborted, "no state from vehicle"). The vehicle puts itself in that state.
   A few more states fix the phase of the controller's ticks: half a period
   after the earliest arrival phase seen, so arrival jitter of up to Ts/2
   either way never moves a state to the wrong tick.
2. *Each tick k* (deadline :math:`t_0 + k T_s`): sleep to the deadline, drain
   the socket without blocking and take the newest valid state; without one
   this period, predict the estimate one period ahead with the model and its
   filtered one-step error, :math:`\hat x \leftarrow A_d \hat x + B_d u_{k-1} + \hat w`
   (zero-order hold; :func:`predict_state`, :func:`update_model_error`);
   check safety; solve (28)/(41) with the :class:`~lmpc_cli.track.Tracker` (or step a baseline);
   send the command.
3. *Timing.* Per step: ``solve_s``; ``step_s``, from the estimate in hand
   (after the drain) to the command sent, as in :func:`lmpc_cli.fly.fly`;
   and ``deadline_miss``: the command went out more than a period after the
   step's deadline (the step overran its period, or the loop woke a period
   or more late). A loop that wakes that late skips to the step due now, as
   a real-time loop must: the skipped steps are logged as misses with the
   command the vehicle held, the model's prediction of the state and zero
   solve time. Summaries (deadline misses, wake-up lateness = jitter, link
   counters) go to the flight's ``extra``, written as root attributes.

Safety (abort = stop commanding, send a disarm, return the log with status
``aborted`` and the reason): no fresh state at
``cfg.safety.state_timeout_periods`` consecutive ticks of the loop (the
newest state then arrived at least that many periods before: states arrive
half a period before the tick that reads them). Ticks the loop skipped after
a late wake-up do not count: a stall of the controller's own process is not
a silent link, since the states sent meanwhile wait in the socket and are
read at the next tick; the estimate (measured or predicted) is non-finite or beyond
``safety.state_limits`` (:func:`lmpc_cli.flight.state_fault`, checked before the solver sees
it); the estimate leaves the box
``box_min``/``box_max`` or tilts beyond ``max_tilt``; the solver fails
``max_nonconverged`` times in a row; the vehicle reports it disarmed itself;
any exception of the controller (:func:`lmpc_cli.flight.fault_reason`);
Ctrl-C or SIGTERM (caught as a flag and acted on at the next tick, when the
loop runs in the main thread). A completed flight ends with a disarm too (end
of session). The vehicle's true state is unknown here: ``x_true`` is None.
"""

from __future__ import annotations

import contextlib
import gc
import json
import math
import subprocess
import sys
import time
from typing import Callable

import numpy as np

from .artifacts import Flight, Plan
from .config import ExperimentConfig
from .controllers import make as make_controller
from .estimate import predict_state, update_model_error
from .flight import FlyOptions, Guard, Monitor, Record, checked_step, open_flight, signal_reason
from .models import discretize
from .plants.link import VERSION, UdpVehicle, parse_url, restore_priority, set_realtime_priority

#: disarm commands sent at the end of a flight (a lost one would leave the vehicle to its failsafe)
DISARM_REPEAT = 3


#: a bare sleep loop: argv duration, period (s); prints the fraction of wake-ups a period late
_CANARY = """
import sys, time
D, T = float(sys.argv[1]), float(sys.argv[2])
n, late = max(1, int(D / T)), 0
t0 = time.perf_counter()
for k in range(1, n + 1):
    d = t0 + k * T
    time.sleep(max(0.0, d - time.perf_counter()))
    late += time.perf_counter() - d > T
print(late / n, flush=True)
"""


@contextlib.contextmanager
def canary(duration: float, Ts: float = 0.01):
    """A bare sleep loop at 1/Ts in its own process, for ``duration`` s, beside a flight.

    Yields a dict that holds, once the block is left, ``late``: the fraction of
    the loop's wake-ups more than a period late (1.0 if it failed). A loop that
    computes nothing misses only what the host denies it, so this is the share
    of deadline misses the host, not the controller, causes.
    """
    p = subprocess.Popen([sys.executable, "-c", _CANARY, str(duration), str(Ts)], stdout=subprocess.PIPE,
                         text=True)
    out: dict = {}
    try:
        yield out
    finally:
        try:
            out["late"] = float(p.communicate(timeout=duration + 10)[0])
        except (subprocess.TimeoutExpired, ValueError):
            p.kill()
            p.communicate()
            out["late"] = 1.0


def tick_phase(arrivals: np.ndarray, Ts: float) -> float:
    """The earliest arrival phase of a periodic stream, as an absolute time.

    arrivals : (N,) read times of successive states, s (monotonic clock).
    Returns the time t_a such that every arrival is at t_a + j Ts + e with
    e >= 0 the smallest possible (e in [0, Ts/2) for a stream of period Ts).
    """
    a = np.asarray(arrivals, dtype=float)
    r = np.mod(a - a[0] + 0.5 * Ts, Ts) - 0.5 * Ts
    return float(a[0] + np.min(r))


def _handshake(vehicle: UdpVehicle, x_init: np.ndarray, Ts: float, timeout_s: float,
               lock_states: int, stopped: Callable[[], bool] = lambda: False,
               clock: Callable[[], float] = time.perf_counter) -> float | None:
    """Heartbeats until the vehicle acknowledges; the first tick's time on ``clock``, or None
    on timeout (or when ``stopped()``)."""
    perf = clock
    t_end = perf() + timeout_s
    next_hb = perf()
    arrivals: list[float] = []
    while len(arrivals) <= lock_states:
        now = perf()
        if now >= t_end or stopped():
            return None
        if now >= next_hb:
            vehicle.send_heartbeat(x_init)
            next_hb = now + Ts
        if vehicle.wait(min(next_hb, t_end) - now):
            st = vehicle.poll()
            if st is not None and st.ack > 0 and not st.armed:
                arrivals.append(vehicle.latest_time)
    t_a = tick_phase(np.array(arrivals), Ts) + 0.5 * Ts
    return t_a + math.ceil((perf() - t_a) / Ts + 1e-9) * Ts


def _no_state_reason(vehicle: UdpVehicle, url: str, timeout_s: float, n: int, m: int) -> str:
    reason = f"no state from vehicle at {url} within {timeout_s:g} s"
    if vehicle.peer_dims is not None:
        vn, vm = vehicle.peer_dims
        return reason + f": the vehicle's model has n={vn}, m={vm}, the plan's n={n}, m={m}"
    if vehicle.dropped:
        return reason + ": datagrams dropped (" + ", ".join(f"{k}: {v}" for k, v in
                                                           sorted(vehicle.dropped.items())) + ")"
    return reason


def next_tick(k: int, t_first: float, Ts: float, K: int, perf: Callable[[], float],
              sleep: Callable[[float], None], rec: Record, miss: np.ndarray, Ad: np.ndarray,
              Bd: np.ndarray, x_est: np.ndarray, u_prev: np.ndarray, w_hat: np.ndarray,
              stamp_prev: float | None) -> tuple:
    """Sleep to step k's deadline; after a wake-up a period or more late, skip to the step due now.

    Over the skipped periods the vehicle held the last command: they are logged so (``rec.hold``,
    with the state predicted) and counted as missed. Returns ``(k, deadline, wake, lateness,
    x_est, stamp_prev)``: the step to run, its deadline, the wake-up time, how late it was, and
    the estimate and measurement stamp to carry on with (the stamp is None after a skip).
    """
    deadline = t_first + k * Ts
    now = perf()
    if deadline > now:
        sleep(deadline - now)
    wake = perf()
    lateness = wake - deadline
    if lateness >= Ts:
        # woke a period or more late: skip to the step due now; over the skipped
        # periods the vehicle held the last command (logged so, with the prediction)
        k_now = min(int((wake - t_first) // Ts), K - 1)
        for j in range(k, k_now):
            x_est = predict_state(Ad, Bd, x_est, u_prev, w_hat)
            rec.hold(j, x_est, u_prev)
            miss[j] = True
        rec.k_done = k = k_now
        deadline = t_first + k * Ts
        stamp_prev = None
    return k, deadline, wake, lateness, x_est, stamp_prev


def take_state(st, values: np.ndarray | None, k: int, Ts: float, fresh: np.ndarray, Ad: np.ndarray,
               Bd: np.ndarray, x_est: np.ndarray, u_prev: np.ndarray, w_hat: np.ndarray,
               stamp_prev: float | None) -> tuple:
    """Step k's estimate: the state ``st`` polled (its ``values``, marked fresh) or, if None, the prediction.

    The model's one-step error ``w_hat`` is updated when the state follows the previous
    measurement by one period. Returns ``(x_est, w_hat, stamp_prev)``.
    """
    if st is not None:
        if stamp_prev is not None and abs(st.stamp - stamp_prev - Ts) < 0.5 * Ts:
            w_hat = update_model_error(w_hat, values, x_est, u_prev, Ad, Bd)
        fresh[k] = True
        return values.copy(), w_hat, st.stamp
    return predict_state(Ad, Bd, x_est, u_prev, w_hat), w_hat, None


def fly_udp(plan: Plan, plan_sha256: str, cfg: ExperimentConfig, opts: FlyOptions, url: str,
            progress: Callable[[int, int], None] | None = None, *, handshake_timeout_s: float = 3.0,
            lock_states: int = 5, vehicle: UdpVehicle | None = None,
            rt_priority: int | None = None, controller=None,
            clock: Callable[[], float] = time.perf_counter,
            sleep: Callable[[float], None] = time.sleep) -> Flight:
    """Fly ``plan`` in real time against the vehicle at ``url`` (``udp://HOST:PORT``).

    Parameters
    ----------
    plan, plan_sha256, cfg, opts : as :func:`lmpc_cli.fly.fly` (``opts.plant`` is ignored:
        the plant is ``url``; ``opts.seed`` is only recorded; ``opts.controller``
        is any of :data:`lmpc_cli.controllers.CONTROLLERS`)
    url : the vehicle, ``udp://HOST:PORT``
    progress : called with (steps done, K) every 10 steps
    handshake_timeout_s : how long to wait for the vehicle's first state, s
    lock_states : states received after the acknowledgement to fix the tick phase
    vehicle : an open :class:`UdpVehicle` to use instead of opening one (tests)
    rt_priority : run the loop under SCHED_FIFO at this priority (1..99) if the
        system allows (recorded in ``extra["rt_priority"]``, -1 if refused)
    controller : overrides the one named by ``opts.controller``, as in :func:`lmpc_cli.fly.fly`
    clock, sleep : the loop's monotonic clock (s) and its sleep; tests pass a simulated pair with
        a scripted ``vehicle`` (whose ``latest_time`` and ``wait`` must use the same clock), so a
        flight runs on the controller's own ticks, deterministically and faster than real time

    Returns
    -------
    Flight with status ``completed`` or ``aborted`` and the reason; ``plant`` is
    ``url``, ``x_true`` None, ``deadline_miss`` per step, and ``extra`` with the
    timing and link figures (see the module docstring).

    Raises
    ------
    ConfigError
        For a malformed URL or an unknown controller (before anything is sent).
    """
    parse_url(url)
    tracker, solver, _, fault = open_flight(plan, plan_sha256, cfg, opts, controller, make_controller)
    if fault is not None:
        return fault  # a run-time fault before the vehicle is contacted
    safety, model = cfg.safety, plan.model
    K, n, m, Ts = plan.t.size, model.n, model.m, plan.Ts
    Ad, Bd, _ = discretize(model.A, model.B, model.G, Ts)  # the state predictor
    monitor = Monitor(cfg, plan)
    rec = Record(plan, tracker, clock=clock)
    step_s = rec.step_s
    miss, fresh = rec.deadline_miss, rec.fresh
    late = np.zeros(K)
    ran = np.zeros(K, dtype=bool)  # the step was computed (not skipped after a late wake-up)
    reason = ""
    vehicle_armed, failsafe_states, silent = False, 0, 0
    perf = clock
    own = vehicle is None
    vehicle = vehicle if vehicle is not None else UdpVehicle(url, n, m, Ts)
    wall0 = perf()
    t_first = None
    gc_enabled = gc.isenabled()
    old_sched = None
    # SIGINT/SIGTERM only raise a flag the loop checks every tick: an exception raised
    # asynchronously inside the compiled solver would not arrive as KeyboardInterrupt
    guard = Guard(rec, Ts)
    try:
        with guard:
            caught = guard.caught
            tracker.step(0, plan.x[0])  # warm-up: JIT compilation and caches, off the clock
            if hasattr(tracker, "reset"):
                tracker.reset()
            gc.collect()  # before the handshake: a full collection can take longer than a period
            gc.freeze()
            old_sched = set_realtime_priority(rt_priority)
            t_first = _handshake(vehicle, plan.x[0], Ts, handshake_timeout_s, lock_states,
                                 stopped=lambda: caught["signal"] is not None, clock=clock)
            if caught["signal"] is not None:
                reason = signal_reason(caught["signal"], "before the flight started")
            elif t_first is None:
                reason = _no_state_reason(vehicle, url, handshake_timeout_s, n, m)
            else:
                x_est, u_prev = vehicle.latest.values.copy(), np.zeros(m)
                w_hat = np.zeros(n)  # the model's one-step error, for the prediction (see predict_state)
                stamp_prev = None    # the stamp of the state x_est is, when it is a measurement
                gc.disable()  # no collector pauses inside the loop (it allocates no reference cycles)
                wall0 = perf()
                k, next_report = 0, 10
                while k < K:
                    k, deadline, wake, lateness, x_est, stamp_prev = next_tick(
                        k, t_first, Ts, K, perf, sleep, rec, miss, Ad, Bd, x_est, u_prev, w_hat, stamp_prev)
                    if caught["signal"] is not None:
                        reason = signal_reason(caught["signal"], f"at t = {k * Ts:.2f} s")
                        break
                    late[k], ran[k] = lateness, True
                    st = vehicle.poll()
                    t_in = perf()  # the estimate is in hand
                    t_k = k * Ts
                    x_est, w_hat, stamp_prev = take_state(st, st.values if st is not None else None, k, Ts,
                                                          fresh, Ad, Bd, x_est, u_prev, w_hat, stamp_prev)
                    if st is not None:
                        if st.armed:
                            vehicle_armed = True
                        elif vehicle_armed:
                            reason = f"the vehicle disarmed itself at t = {t_k:.2f} s"
                            break
                        failsafe_states += st.failsafe
                        silent = 0
                    else:
                        silent += 1
                    age = wake - vehicle.latest_time
                    if silent >= safety.state_timeout_periods:
                        reason = (f"no fresh state from the vehicle at {silent} consecutive ticks (the newest is "
                                  f"{age / Ts:.1f} periods old) at t = {t_k:.2f} s")
                        break
                    u, reason = checked_step(rec, monitor, k, x_est, t_in)
                    if reason is not None:
                        break
                    vehicle.send_command(u, armed=True)
                    t_out = perf()
                    step_s[k] = t_out - t_in
                    miss[k] = t_out - deadline > Ts
                    u_prev = u
                    k += 1
                    if progress is not None and (k >= next_report or k == K):
                        progress(k, K)
                        next_report = k + 10
    finally:  # after the guard has set a fault's reason and restored the signal handlers
        restore_priority(old_sched)
        if gc_enabled:
            gc.enable()
        gc.unfreeze()
        for _ in range(DISARM_REPEAT):
            vehicle.send_command(np.zeros(m), armed=False)
        link_stats = vehicle.stats()
        if own:
            vehicle.close()
    reason = guard.reason or reason or ""
    wall = perf() - wall0
    k_done = rec.k_done
    sl = slice(0, k_done)
    extra = loop_figures(late, step_s, rec.solve_s, miss, fresh, ran, Ts, k_done, wall, opts.ideal)
    extra.update({
        "protocol_version": VERSION, "vehicle_failsafe_states": int(failsafe_states),
        "rt_priority": -1 if rt_priority is None or old_sched is None else int(rt_priority),
    })
    extra.update(link_figures(link_stats, "state", "command"))
    dropped = {f"packets_dropped_{r}": int(c) for r, c in link_stats["dropped"].items()}
    return rec.log(plan, plan_sha256, cfg, opts, plant=str(url), solver=solver, reason=reason, extra=extra,
                   extra_after=dropped)


def link_figures(link_stats: dict, state_kind: str, command_kind: str) -> dict:
    """The link counters of a flight's ``extra`` from the vehicle's ``stats()``: states received
    (messages of ``state_kind``), datagrams dropped, missing and superseded, commands
    (``command_kind``) and heartbeats sent, and the whole ``link_stats`` as JSON."""
    return {
        "packets_received": int(link_stats["received"].get(state_kind, 0)),
        "packets_dropped": int(sum(link_stats["dropped"].values())),
        "packets_missing": int(link_stats["missing"]),
        "packets_superseded": int(link_stats["superseded"]),
        "commands_sent": int(link_stats["sent"].get(command_kind, 0)),
        "heartbeats_sent": int(link_stats["sent"].get("heartbeat", 0)),
        "link_stats": json.dumps(link_stats, sort_keys=True),
    }


def loop_figures(late: np.ndarray, step_s: np.ndarray, solve_s: np.ndarray, miss: np.ndarray,
                 fresh: np.ndarray, ran: np.ndarray, Ts: float, k_done: int, wall: float, ideal: bool) -> dict:
    """The timing figures (:func:`_figures`) of the first ``k_done`` steps, then ``ideal``,
    ``wall_time_s`` (``wall``) and ``realtime_factor`` (flight time over wall time)."""
    sl = slice(0, k_done)
    extra = _figures(late[sl], step_s[sl], solve_s[sl], miss[sl], fresh[sl], ran[sl], Ts)
    extra.update({
        "ideal": bool(ideal), "wall_time_s": wall,
        "realtime_factor": (k_done * Ts) / wall if wall > 0 and k_done else 0.0,
    })
    return extra


def _figures(late: np.ndarray, step_s: np.ndarray, solve_s: np.ndarray, miss: np.ndarray,
             fresh: np.ndarray, ran: np.ndarray, Ts: float) -> dict:
    """Timing summaries of a flight (s, except counts); lateness and step times over the
    steps computed, ``ran`` (K,) bool, the others were skipped after a late wake-up."""
    late, step_s, solve_s = late[ran], step_s[ran], solve_s[ran]

    def q(a: np.ndarray, p: float) -> float:
        return float(np.percentile(a, p)) if a.size else 0.0

    return {
        "deadline_misses": int(np.sum(miss)), "deadline_misses_overrun": int(np.sum(miss[ran])),
        "late_wakeups": int(np.sum(late >= Ts)),
        "steps_skipped": int(ran.size - np.sum(ran)),
        "jitter_median_s": q(late, 50), "jitter_p99_s": q(late, 99),
        "jitter_max_s": float(np.max(late)) if late.size else 0.0,
        "step_median_s": q(step_s, 50), "step_p99_s": q(step_s, 99),
        "step_max_s": float(np.max(step_s)) if step_s.size else 0.0,
        "solve_p99_s": q(solve_s, 99),
        "states_fresh": int(np.sum(fresh)), "states_predicted": int(np.sum(ran) - np.sum(fresh)),
    }
