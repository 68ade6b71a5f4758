"""One flight step, shared by the in-process loop (:func:`lmpc_cli.fly.fly`) and the real-time
loop over the UDP link (:func:`lmpc_cli.realtime.fly_udp`).

A loop differs from the other only in its plant: ``plant.step`` in-process, or the link
(pacing, handshake, the prediction while blind, the link figures). Everything else is here,
once:

- :class:`FlyOptions`, :func:`parse_hold`, :func:`held_steps`: what a flight is asked to do;
- :func:`open_flight`: the controller (and the in-process plant) set up; a run-time fault
  there is an aborted, empty log (:func:`setup_fault_flight`), bad input an error;
- :class:`Monitor`: the safety checks, with their reason strings: the estimate
  (:func:`state_fault` against :func:`state_limits`) before the controller sees it; after
  the solve, the consecutive non-converged solves, the position box and the tilt;
- :class:`Record`: the per-step arrays and the controller call (:meth:`Record.solve`: the
  solve timed around ``controller.step`` only, the commanded input before clipping), and
  the flight log it becomes (:meth:`Record.log`: :func:`controller_facts`,
  :func:`lmpc_cli.metrics.box_figures`, the status from the reason);
- :class:`Guard`: SIGINT/SIGTERM as a flag (:func:`signals_as_flag`) and an exception of
  the controller or the plant as the reason that ends the flight (:func:`fault_reason`,
  :func:`signal_reason`), the log so far kept.

The timing points are the loop's: ``step_s`` runs from the estimate in hand to the command
sent (the loop reads the clock at both), ``solve_s`` around ``controller.step`` only.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import threading
import time
from typing import Callable, Iterator

import numpy as np

from .artifacts import Flight, Plan
from .config import ExperimentConfig
from .errors import ConfigError, LmpcError
from .metrics import box_figures


@dataclasses.dataclass(frozen=True)
class FlyOptions:
    """Options of one flight.

    plant : ``sim`` (the nonlinear simulator for the Flying Platform, the
        linear model otherwise) or ``linear`` (always the linear model)
    controller : ``pmpc`` (the parametrized MPC)
    solver : overrides the config's solver when not None
    seed, trial : recorded in the log; the seed drives the plant's noise
    ideal : fly without repeatable disturbances and noise (simulated plants)
    hold : fault injection ``(T0, N)``: the controller stalls at time T0 (s) for N
        periods, computing nothing; the command in force at T0 (the last one sent
        before it, the hover trim at T0 = 0) stays applied. None for no fault
    """

    plant: str = "sim"
    controller: str = "pmpc"
    solver: str | None = None
    seed: int = 0
    trial: int = 1
    ideal: bool = False
    hold: tuple[float, int] | None = None


def parse_hold(text: str) -> tuple[float, int]:
    """``T0:N`` (``lmpc fly --hold``) as (T0 in s, N periods); ConfigError naming --hold."""
    try:
        t0_s, n_s = str(text).split(":")
        t0, n = float(t0_s), int(n_s)
    except ValueError:
        raise ConfigError(f"--hold: expected T0:N (a time in s and a number of periods), got {text!r}") from None
    if not np.isfinite(t0) or t0 < 0 or n < 1:
        raise ConfigError(f"--hold: T0 must be >= 0 and N >= 1, got {text!r}")
    return t0, n


def held_steps(hold: tuple[float, int] | None, Ts: float, K: int) -> np.ndarray:
    """(K,) bool: the steps at which the controller is silent under ``hold`` (see FlyOptions)."""
    out = np.zeros(K, dtype=bool)
    if hold is not None:
        k0 = int(round(hold[0] / Ts))
        out[k0:k0 + int(hold[1])] = True
    return out


def commanded_input(controller, res) -> np.ndarray:
    """(m,) a controller's first input before clipping (pmpc: from its coefficients)."""
    if hasattr(controller, "commanded"):
        return controller.commanded(res)
    raw = getattr(res, "u0_raw", None)
    return res.u0 if raw is None else raw


# ----------------------------------------------------------------------------- set-up

def open_flight(plan: Plan, plan_sha256: str, cfg: ExperimentConfig, opts: FlyOptions, controller,
                make_controller: Callable, make_plant: Callable[[], object] = lambda: None):
    """The controller and the plant of a flight: ``(controller, solver, plant, None)``, or
    ``(None, solver, None, log)`` with the aborted, empty log of a run-time fault while they
    are set up (:func:`setup_fault_flight`). Bad input (:class:`~lmpc_cli.errors.LmpcError`)
    is raised: a one-line error before anything flies.

    controller : a controller object to fly (reset first: it may have flown before, no stale
        warm start), or None for ``make_controller(opts.controller, plan, cfg, solver)``
    make_plant : builds the plant (in-process loops; the real-time loop has none to build)
    solver : the name recorded in the log (the config's or ``opts.solver`` for pmpc, the
        controller's ``solver_name`` for the others)
    """
    solver = opts.solver or cfg.controller.solver
    try:
        tracker = controller if controller is not None else make_controller(opts.controller, plan, cfg, solver)
        if controller is not None and hasattr(controller, "reset"):
            controller.reset()
        if opts.controller != "pmpc":
            solver = getattr(tracker, "solver_name", opts.controller)
        plant = make_plant()
    except LmpcError:
        raise
    except Exception as exc:  # a run-time fault while the controller or the plant is set up
        return None, solver, None, setup_fault_flight(plan, plan_sha256, cfg, opts, solver, exc)
    return tracker, solver, plant, None


def setup_fault_flight(plan: Plan, plan_sha256: str, cfg: ExperimentConfig, opts: FlyOptions, solver: str,
                       exc: BaseException) -> Flight:
    """The aborted, empty log of a flight whose controller or plant failed to set up (a run-time
    fault before the first step, in-process or over ``udp://``)."""
    n, m = plan.model.n, plan.model.m
    empty = np.zeros((0, n))
    return Flight(
        plan_sha256=plan_sha256, plant=opts.plant, controller=opts.controller, solver=solver, seed=opts.seed,
        trial=opts.trial, status="aborted", status_reason=fault_reason(exc, "while setting up the flight"),
        t=plan.t[:0].copy(), x=empty, u=np.zeros((0, m)), x_ref=empty, u_ref=np.zeros((0, m)), x_true=empty,
        solve_s=np.zeros(0), iterations=np.zeros(0, dtype=np.int64), step_s=np.zeros(0),
        deadline_miss=np.zeros(0, dtype=bool), converged=np.zeros(0, dtype=bool), config_yaml=cfg.to_yaml(),
        model=plan.model, extra={"ideal": bool(opts.ideal)}, u_cmd=np.zeros((0, m)))


def controller_facts(controller) -> dict:
    """What the flight log records of the online problem: basis size, instant rule, estimate."""
    while hasattr(controller, "inner"):  # a recording wrapper (lmpc_cli.compare.Recorded)
        controller = controller.inner
    qp = getattr(controller, "qp", None)
    if qp is None or not hasattr(qp, "basis"):
        return {}
    return {"online_s": int(qp.s), "online_t_constraints": str(qp.basis.rule),
            "offset_free": bool(getattr(controller, "offset_free", False))}


# ----------------------------------------------------------------------------- safety

def state_limits(cfg: ExperimentConfig, n: int) -> np.ndarray:
    """(n,) the largest plausible |value| of each state (``safety.state_limits``, resolved by
    :mod:`lmpc_cli.config` with its defaults); infinite where the config has none."""
    lim = cfg.safety.state_limits
    if lim is None or np.shape(lim) != (n,):
        return np.full(n, np.inf)
    return np.asarray(lim, dtype=float)


def state_fault(x: np.ndarray, limits: np.ndarray, names: tuple[str, ...], when: str) -> str | None:
    """Why a state estimate must not be flown, or None if it may.

    x : (n,) the estimate (absolute, the model's units); limits : (n,) largest plausible
    |x_i| (``safety.state_limits``); names : the states' names; when : appended to the
    reason (``at t = 1.20 s``). A non-finite component, or one beyond its limit, is a
    fault: no command is computed from such a state (:meth:`Monitor.estimate`).
    """
    x = np.asarray(x, dtype=float)
    bad = np.flatnonzero(~np.isfinite(x))
    if bad.size:
        return f"non-finite state estimate ({names[bad[0]]!r} = {x[bad[0]]}) {when}"
    over = np.flatnonzero(np.abs(x) > limits)
    if over.size:
        i = int(over[0])
        return (f"implausible state estimate: {names[i]!r} = {x[i]:.6g}, beyond its limit {limits[i]:g} "
                f"(safety.state_limits.{names[i]}) {when}")
    return None


class Monitor:
    """The safety checks of one flight (``cfg.safety``), each giving the reason that ends it.

    :meth:`estimate` before the controller sees the estimate; :meth:`solved` after the step,
    before the command is sent: ``max_nonconverged`` non-converged steps in a row, the
    position (states ``x``, ``y``, ``z``, when the model has them) outside
    ``box_min``/``box_max``, roll or pitch beyond ``max_tilt``. Times in the reasons are
    ``k * Ts``.
    """

    def __init__(self, cfg: ExperimentConfig, plan: Plan):
        safety, names = cfg.safety, plan.model.state_names
        self.Ts, self.names = plan.Ts, names
        self.limits = state_limits(cfg, plan.model.n)
        self.box_min, self.box_max, self.max_tilt = safety.box_min, safety.box_max, safety.max_tilt
        self.max_nonconverged = safety.max_nonconverged
        self.pos = np.array([names.index(c) for c in "xyz"]) if {"x", "y", "z"} <= set(names) else None
        self.tilt = (np.array([names.index(c) for c in ("roll", "pitch")])
                     if {"roll", "pitch"} <= set(names) else None)
        self.consecutive = 0  # non-converged steps in a row

    def estimate(self, x: np.ndarray, k: int) -> str | None:
        """Why the estimate ``x`` at step ``k`` must not be flown (:func:`state_fault`), or None."""
        x = np.asarray(x, dtype=float)
        if np.isfinite(x).all() and not (np.abs(x) > self.limits).any():
            return None
        return state_fault(x, self.limits, self.names, f"at t = {k * self.Ts:.2f} s")

    def solved(self, x: np.ndarray, converged, k: int) -> str | None:
        """After step ``k`` from the estimate ``x`` (a held step counts as converged): why the
        flight ends here, or None."""
        self.consecutive = 0 if converged else self.consecutive + 1
        if self.consecutive >= self.max_nonconverged:
            return (f"solver did not converge for {self.consecutive} consecutive steps "
                    f"(t = {k * self.Ts:.2f} s)")
        pos, tilt = self.pos, self.tilt
        if pos is not None:
            p = x[pos]
            if np.any(p < self.box_min) or np.any(p > self.box_max):
                return f"position left the safety box at t = {k * self.Ts:.2f} s"
        if tilt is not None and np.any(np.abs(x[tilt]) > self.max_tilt):
            return f"tilt exceeded {self.max_tilt:g} rad at t = {k * self.Ts:.2f} s"
        return None


def checked_step(rec: "Record", monitor: Monitor, k: int, x: np.ndarray, t_in: float) -> tuple[np.ndarray, str | None]:
    """Step ``k`` of a real-time loop from the estimate ``x`` in hand since ``t_in`` (the
    clock's time): the estimate checked, the controller's step recorded, the flight's checks
    after it. Returns the input to send and None, or the reason the flight ends here (then
    nothing is to be sent, and ``step_s[k]`` is the time to that decision)."""
    reason = monitor.estimate(x, k)
    if reason is not None:
        return x, reason
    u, _ = rec.solve(k, x)
    rec.k_done = k + 1
    reason = monitor.solved(x, rec.converged[k], k)
    if reason is not None:
        rec.step_s[k] = rec.clock() - t_in
    return u, reason


# ----------------------------------------------------------------------------- the record

class Record:
    """The per-step record of a flight and the controller call.

    Arrays, (K, ...) each, filled by step: ``x`` the estimate flown from, ``u`` the input
    applied, ``u_cmd`` the first input before clipping, ``solve_s``, ``step_s``,
    ``iterations``, ``converged``; ``x_true`` (in-process plants, else None);
    ``deadline_miss`` and ``fresh`` (the real-time loop). ``k_done``: the steps logged.
    """

    def __init__(self, plan: Plan, controller, clock: Callable[[], float] = time.perf_counter,
                 x_true: bool = False):
        K, n, m = plan.t.size, plan.model.n, plan.model.m
        self.controller, self.clock = controller, clock
        self.x = np.full((K, n), np.nan)
        self.x_true = np.full((K, n), np.nan) if x_true else None
        self.u = np.full((K, m), np.nan)
        self.u_cmd = np.full((K, m), np.nan)  # (lmpc_cli.metrics.box_figures)
        self.solve_s = np.zeros(K)
        self.step_s = np.zeros(K)
        self.iterations = np.zeros(K, dtype=np.int64)
        self.converged = np.zeros(K, dtype=bool)
        self.deadline_miss = np.zeros(K, dtype=bool)
        self.fresh = np.zeros(K, dtype=bool)
        self.k_done = 0
        self._commanded = controller.commanded if hasattr(controller, "commanded") else None

    def solve(self, k: int, x: np.ndarray) -> tuple[np.ndarray, float]:
        """Step ``k`` of the controller from the estimate ``x``, recorded; returns the input to
        apply and the clock's time when the controller returned (``solve_s`` is around
        ``controller.step`` alone)."""
        clock = self.clock
        ts = clock()
        res = self.controller.step(k, x)
        t = clock()
        self.solve_s[k] = t - ts
        u = res.u0
        self.x[k], self.u[k], self.iterations[k], self.converged[k] = x, u, res.iterations, res.converged
        if self._commanded is not None:
            self.u_cmd[k] = self._commanded(res)
        else:
            raw = getattr(res, "u0_raw", None)
            self.u_cmd[k] = u if raw is None else raw
        return u, t

    def hold(self, k: int, x: np.ndarray, u: np.ndarray) -> None:
        """Step ``k`` computed nothing (a stalled controller, or a step the real-time loop skipped):
        ``u`` stayed applied; logged as converged with no iterations and no solve time."""
        self.x[k], self.u[k], self.u_cmd[k], self.converged[k] = x, u, u, True

    def log(self, plan: Plan, plan_sha256: str, cfg: ExperimentConfig, opts: FlyOptions, *, plant: str,
            solver: str, reason: str, extra: dict, extra_after: dict | None = None) -> Flight:
        """The flight log of the ``k_done`` steps: status ``completed`` if ``reason`` is empty,
        else ``aborted`` with it; ``extra`` (the loop's figures) then :func:`controller_facts`
        and :func:`~lmpc_cli.metrics.box_figures`, then ``extra_after``."""
        sl = slice(0, self.k_done)
        ctl = self.controller
        extra = {**extra, **controller_facts(ctl),
                 **box_figures(self.u[sl], self.u_cmd[sl], plan.model.u_min, plan.model.u_max),
                 **(extra_after or {})}
        return Flight(
            plan_sha256=plan_sha256, plant=plant, controller=opts.controller, solver=solver, seed=opts.seed,
            trial=opts.trial, status="aborted" if reason else "completed", status_reason=reason,
            t=plan.t[sl].copy(), x=self.x[sl], u=self.u[sl], x_ref=ctl.x_ref[sl].copy(),
            u_ref=ctl.u_ref[sl].copy(), x_true=None if self.x_true is None else self.x_true[sl],
            solve_s=self.solve_s[sl], iterations=self.iterations[sl], step_s=self.step_s[sl],
            deadline_miss=self.deadline_miss[sl], converged=self.converged[sl], config_yaml=cfg.to_yaml(),
            model=plan.model, extra=extra, u_cmd=self.u_cmd[sl])


# ----------------------------------------------------------------------------- ending a flight

def fault_reason(exc: BaseException, when: str) -> str:
    """The status reason of a flight ended by an exception of the controller or the plant."""
    text = " ".join(str(exc).split())
    if len(text) > 200:
        text = text[:197] + "..."
    return f"run-time fault {when}: {type(exc).__name__}: {text}"


@contextlib.contextmanager
def signals_as_flag() -> Iterator[dict]:
    """SIGINT and SIGTERM set ``caught["signal"]`` instead of raising.

    A flight loop checks the flag once per step and ends the flight cleanly: a
    KeyboardInterrupt raised asynchronously inside the compiled solver would
    surface as a SystemError instead. Outside the main thread nothing changes.
    """
    caught: dict = {"signal": None}
    old = {}
    if threading.current_thread() is threading.main_thread():
        def _on_signal(signum, frame):
            caught["signal"] = signum

        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, _on_signal)
    try:
        yield caught
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def signal_reason(signum: int, when: str) -> str:
    """The status reason of a flight ended by a signal."""
    if signum == signal.SIGINT:
        return f"interrupted by the user {when}"
    return f"stopped by {signal.Signals(signum).name} {when}"


class Guard:
    """The flight loop's context: :func:`signals_as_flag` while it runs (``caught``); a
    KeyboardInterrupt (outside the main thread, or before the handler was set) or an
    exception of the controller or the plant ends the flight, ``reason`` then says why
    (:func:`fault_reason`, at ``record.k_done * Ts``) and the log so far is kept."""

    def __init__(self, record: Record, Ts: float):
        self.record, self.Ts, self.reason = record, Ts, ""
        self._stop = contextlib.ExitStack()
        self.caught: dict = {"signal": None}

    def __enter__(self) -> Guard:
        self.caught = self._stop.enter_context(signals_as_flag())
        return self

    def __exit__(self, kind, exc, tb) -> bool:
        try:
            if kind is None:
                return False
            when = f"at t = {self.record.k_done * self.Ts:.2f} s"
            if issubclass(kind, KeyboardInterrupt):
                self.reason = f"interrupted by the user {when}"
                return True
            if issubclass(kind, Exception):
                self.reason = fault_reason(exc, when)
                return True
            return False
        finally:
            self._stop.close()
