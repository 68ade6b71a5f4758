"""The closed-loop flight: a plan tracked by the controller against a plant.

A plant offers ``reset(x0)``, ``step(u_dev, Ts)``, ``measure()``,
``true_state`` and ``applied_input`` (see :mod:`lmpc_cli.plants`). The loop
records everything the ``lmpc.flight`` contract asks for, and ends the flight
with status ``aborted`` and a reason when the state leaves the safety box,
becomes non-finite or implausible (:func:`state_fault`, ``safety.state_limits``),
the solver fails for too many consecutive steps, any run-time fault arises in
the controller or the plant (:func:`fault_reason`), or the user interrupts; the
log up to that point is kept.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import threading
import time
from typing import Callable, Iterator

import numpy as np

from . import controllers, vehicles
from .artifacts import Flight, Plan
from .config import ExperimentConfig
from .errors import ConfigError, LmpcError, RunTimeFailure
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


def make_plant(cfg: ExperimentConfig, plan: Plan, opts: FlyOptions):
    """The plant named by ``opts.plant`` for this config and plan (:func:`lmpc_cli.vehicles.make_plant`):
    ``sim`` the config's vehicle, ``linear`` the plan's linear model itself."""
    if opts.plant not in ("sim", "linear"):
        raise ConfigError(f"--plant: expected 'sim' or 'linear', got {opts.plant!r}")
    return vehicles.make_plant(cfg, plan.model, plan.Ts, seed=opts.seed, ideal=opts.ideal,
                               linear=opts.plant == "linear")


CONTROLLERS = controllers.NAMES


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
    fault: no command is computed from such a state. Used by the in-process loop
    (:func:`fly`) and the real-time loop (:func:`lmpc_cli.realtime.fly_udp`) alike.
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


def make_controller(name: str, plan: Plan, cfg: ExperimentConfig, solver: str | None = None):
    """The per-step controller named ``name`` for a plan.

    The names and the factories are those of :data:`lmpc_cli.controllers.CONTROLLERS`
    (``pmpc``: the parametrized MPC of Section IV; ``dmpc``, ``dmpc-osqp``, ``lqr``: the
    baselines); every controller follows :class:`lmpc_cli.controllers.Controller`.
    ``solver`` overrides the config's online solver (pmpc). ConfigError naming
    ``--controller`` for an unknown name.
    """
    return controllers.make(name, plan, cfg, solver=solver)


def fly(plan: Plan, plan_sha256: str, cfg: ExperimentConfig, opts: FlyOptions,
        progress: Callable[[int, int], None] | None = None, plant=None, controller=None) -> Flight:
    """Fly ``plan`` in closed loop and return the flight log.

    ``controller`` overrides the one named by ``opts.controller`` (see
    :func:`make_controller`). The returned log's status is ``completed`` or
    ``aborted`` (with the reason); an abort is not an exception, so the log is
    always written.
    """
    solver = opts.solver or cfg.controller.solver
    K, n, m, Ts = plan.t.size, plan.model.n, plan.model.m, plan.Ts
    try:
        tracker = controller if controller is not None else make_controller(opts.controller, plan, cfg, solver)
        if controller is not None and hasattr(controller, "reset"):
            controller.reset()  # a controller object may have flown before: no stale warm start
        if opts.controller != "pmpc":
            solver = getattr(tracker, "solver_name", opts.controller)
        plant = plant if plant is not None else make_plant(cfg, plan, opts)
    except LmpcError:
        raise  # bad input: a one-line error before anything flies
    except Exception as exc:  # a run-time fault while the controller or the plant is set up
        return setup_fault_flight(plan, plan_sha256, cfg, opts, solver, exc)
    X = np.full((K, n), np.nan)
    Xt = np.full((K, n), np.nan)
    U = np.full((K, m), np.nan)
    solve_s = np.zeros(K)
    step_s = np.zeros(K)
    iters = np.zeros(K, dtype=np.int64)
    conv = np.zeros(K, dtype=bool)
    U_cmd = np.full((K, m), np.nan)
    held = held_steps(opts.hold, Ts, K)
    status, reason = "completed", ""
    safety = cfg.safety
    names = plan.model.state_names
    pos = [names.index(c) for c in ("x", "y", "z")] if {"x", "y", "z"} <= set(names) else []
    tilt = [names.index(c) for c in ("roll", "pitch")] if {"roll", "pitch"} <= set(names) else []
    limits = state_limits(cfg, n)
    plant.reset(plan.x[0])
    wall0 = time.perf_counter()
    consecutive = 0
    k_done = 0
    perf = time.perf_counter
    stop = contextlib.ExitStack()
    caught = stop.enter_context(signals_as_flag())
    try:
        for k in range(K):
            if caught["signal"] is not None:
                status, reason = "aborted", signal_reason(caught["signal"], f"at t = {k * Ts:.2f} s")
                break
            x0 = plant.measure()
            t0 = perf()  # the step runs from the estimate's arrival to the command's departure
            fault = state_fault(x0, limits, names, f"at t = {k * Ts:.2f} s")
            if fault is not None:
                status, reason = "aborted", fault
                break
            if held[k]:  # a stalled controller: the last command (or the trim) stays applied
                u = U[k - 1] if k > 0 else np.zeros(m)
                X[k], U[k], U_cmd[k], conv[k] = x0, u, u, True
            else:
                ts = perf()
                res = tracker.step(k, x0)
                solve_s[k] = perf() - ts
                u = res.u0
                step_s[k] = perf() - t0
                X[k], U[k], iters[k], conv[k] = x0, u, res.iterations, res.converged
                U_cmd[k] = commanded_input(tracker, res)
            Xt[k] = plant.true_state
            k_done = k + 1
            consecutive = 0 if conv[k] else consecutive + 1
            if consecutive >= safety.max_nonconverged:
                status, reason = "aborted", (f"solver did not converge for {consecutive} consecutive steps "
                                             f"(t = {k * Ts:.2f} s)")
                break
            if pos and (np.any(x0[pos] < safety.box_min) or np.any(x0[pos] > safety.box_max)):
                status, reason = "aborted", f"position left the safety box at t = {k * Ts:.2f} s"
                break
            if tilt and np.any(np.abs(x0[tilt]) > safety.max_tilt):
                status, reason = "aborted", f"tilt exceeded {safety.max_tilt:g} rad at t = {k * Ts:.2f} s"
                break
            try:
                plant.step(u, Ts)
            except RunTimeFailure as exc:
                status, reason = "aborted", f"plant failure at t = {k * Ts:.2f} s: {exc}"
                break
            if progress is not None:
                progress(k + 1, K)
    except KeyboardInterrupt:  # outside the main thread, or before the handler was set
        status, reason = "aborted", f"interrupted by the user at t = {k_done * Ts:.2f} s"
    except Exception as exc:  # a fault of the controller or the plant: the log so far is kept
        status, reason = "aborted", fault_reason(exc, f"at t = {k_done * Ts:.2f} s")
    finally:
        stop.close()
    wall = time.perf_counter() - wall0
    sl = slice(0, k_done)
    extra = {"ideal": bool(opts.ideal), "wall_time_s": wall,
             "realtime_factor": (k_done * Ts) / wall if wall > 0 else float("inf"),
             **controller_facts(tracker),
             **box_figures(U[sl], U_cmd[sl], plan.model.u_min, plan.model.u_max)}
    if opts.hold is not None:
        extra.update(hold_t0_s=float(opts.hold[0]), hold_periods=int(opts.hold[1]))
    return Flight(
        plan_sha256=plan_sha256, plant=getattr(plant, "name", opts.plant), controller=opts.controller,
        solver=solver, seed=opts.seed, trial=opts.trial, status=status, status_reason=reason,
        t=plan.t[sl].copy(), x=X[sl], u=U[sl], x_ref=tracker.x_ref[sl].copy(), u_ref=tracker.u_ref[sl].copy(),
        x_true=Xt[sl], solve_s=solve_s[sl], iterations=iters[sl], step_s=step_s[sl],
        deadline_miss=np.zeros(k_done, dtype=bool), converged=conv[sl], config_yaml=cfg.to_yaml(),
        model=plan.model, extra=extra)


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
        model=plan.model, extra={"ideal": bool(opts.ideal)})


def controller_facts(controller) -> dict:
    """What the flight log records of the online problem: basis size, instant rule, estimate."""
    while hasattr(controller, "inner"):  # a recording wrapper (lmpc_cli.compare.Recorded)
        controller = controller.inner
    qp = getattr(controller, "qp", None)
    if qp is None or not hasattr(qp, "basis"):
        return {}
    return {"online_s": int(qp.s), "online_t_constraints": str(qp.basis.rule),
            "offset_free": bool(getattr(controller, "offset_free", False))}


def tracking_errors(fl: Flight, plan: Plan | None = None) -> dict:
    """RMS and maximum xy position error of a flight, in m.

    Against the plan (``x_ref``) and, when the plan is given, against the
    desired path over the task (where desired x, y are finite and inside
    the task window). The flown path is ``x_true`` when recorded (simulated
    plants), else the estimate ``x``.
    """
    names = fl.model.state_names if fl.model is not None else plan.model.state_names
    ix, iy = names.index("x"), names.index("y")
    xf = fl.x_flown
    e_ref = np.hypot(xf[:, ix] - fl.x_ref[:, ix], xf[:, iy] - fl.x_ref[:, iy])
    out = {"rms_ref_m": float(np.sqrt(np.mean(e_ref ** 2))), "max_ref_m": float(np.max(e_ref))}
    if plan is not None:
        K = fl.t.size
        d = plan.desired_x[:K]
        t0 = float(plan.stats.get("t_task_start", 0.0))
        t1 = float(plan.stats.get("t_task_end", plan.t[-1]))
        mask = np.isfinite(d[:, ix]) & np.isfinite(d[:, iy]) & (fl.t >= t0 - 1e-9) & (fl.t <= t1 + 1e-9)
        e_des = np.hypot(xf[mask, ix] - d[mask, ix], xf[mask, iy] - d[mask, iy])
        if e_des.size:
            out["rms_des_m"] = float(np.sqrt(np.mean(e_des ** 2)))
            out["max_des_m"] = float(np.max(e_des))
    return out
