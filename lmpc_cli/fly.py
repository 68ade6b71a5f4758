"""The closed-loop flight in-process: a plan tracked by the controller against a plant.

A plant offers ``reset(x0)``, ``step(u_dev, Ts)``, ``measure()``,
``true_state`` and ``applied_input`` (see :mod:`lmpc_cli.vehicles.plant`). The step, its
safety checks and its record are those of :mod:`lmpc_cli.flight` (shared with the
real-time loop, :func:`lmpc_cli.realtime.fly_udp`); this loop adds the plant's step, the
true state (``x_true``) and the fault injection ``--hold``. The flight ends with status
``aborted`` and a reason when the state leaves the safety box, becomes non-finite or
implausible (:func:`lmpc_cli.flight.state_fault`, ``safety.state_limits``), the solver
fails for too many consecutive steps (:class:`lmpc_cli.flight.Monitor`), the plant
reports a failure, any run-time fault arises in the controller or the plant
(:func:`lmpc_cli.flight.fault_reason`), or the user interrupts; the log up to that point
is kept.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from . import controllers, vehicles
from .artifacts import Flight, Plan
from .config import ExperimentConfig
from .errors import ConfigError, RunTimeFailure
from .flight import FlyOptions, Guard, Monitor, Record, held_steps, open_flight, signal_reason


def make_plant(cfg: ExperimentConfig, plan: Plan, opts: FlyOptions):
    """The plant named by ``opts.plant`` for this config and plan (:func:`lmpc_cli.vehicles.make_plant`):
    ``sim`` the config's vehicle, ``linear`` the plan's linear model itself."""
    if opts.plant not in ("sim", "linear"):
        raise ConfigError(f"--plant: expected 'sim' or 'linear', got {opts.plant!r}")
    return vehicles.make_plant(cfg, plan.model, plan.Ts, seed=opts.seed, ideal=opts.ideal,
                               linear=opts.plant == "linear")


CONTROLLERS = controllers.NAMES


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
    tracker, solver, plant, fault = open_flight(
        plan, plan_sha256, cfg, opts, controller, make_controller,
        lambda: plant if plant is not None else make_plant(cfg, plan, opts))
    if fault is not None:
        return fault
    K, m, Ts = plan.t.size, plan.model.m, plan.Ts
    rec = Record(plan, tracker, x_true=True)
    U, Xt, step_s = rec.u, rec.x_true, rec.step_s
    held = held_steps(opts.hold, Ts, K)
    safety = Monitor(cfg, plan)
    reason = ""
    plant.reset(plan.x[0])
    wall0 = time.perf_counter()
    perf = time.perf_counter
    with Guard(rec, Ts) as guard:
        caught = guard.caught
        for k in range(K):
            if caught["signal"] is not None:
                reason = signal_reason(caught["signal"], f"at t = {k * Ts:.2f} s")
                break
            x0 = plant.measure()
            t0 = perf()  # the step runs from the estimate's arrival to the command's departure
            reason = safety.estimate(x0, k)
            if reason is not None:
                break
            if held[k]:  # a stalled controller: the last command (or the trim) stays applied
                u = U[k - 1] if k > 0 else np.zeros(m)
                rec.hold(k, x0, u)
            else:
                u, t1 = rec.solve(k, x0)
                step_s[k] = t1 - t0
            Xt[k] = plant.true_state
            rec.k_done = k + 1
            reason = safety.solved(x0, rec.converged[k], k)
            if reason is not None:
                break
            try:
                plant.step(u, Ts)
            except RunTimeFailure as exc:
                reason = f"plant failure at t = {k * Ts:.2f} s: {exc}"
                break
            if progress is not None:
                progress(k + 1, K)
    reason = guard.reason or reason or ""
    wall = time.perf_counter() - wall0
    extra = {"ideal": bool(opts.ideal), "wall_time_s": wall,
             "realtime_factor": (rec.k_done * Ts) / wall if wall > 0 else float("inf")}
    hold = {} if opts.hold is None else {"hold_t0_s": float(opts.hold[0]), "hold_periods": int(opts.hold[1])}
    return rec.log(plan, plan_sha256, cfg, opts, plant=getattr(plant, "name", opts.plant), solver=solver,
                   reason=reason, extra=extra, extra_after=hold)
