"""How the disturbed vehicle takes a held command: the in-process flight with one stall.

The flight of ``lmpc fly`` (simulated vehicle, same seed), except that from
step k0 on the controller is silent for H periods and the vehicle holds the
last command, as it does when the controller's process or the link stalls.
Prints the RMS xy error against the plan and the error at the end, per
(k0, H). A stall of the same length costs little mid-flight, but right after
the start, before the controller has leaned into the disturbance, a long one
puts the disturbed Flying Platform of ``configs/circle.yaml`` into a second
equilibrium ~150 mm off the path, where it stays. The baselines (clipped LQR,
dmpc) recover from the same stall, and without the disturbance (``--ideal``)
the parametrized MPC does too.

    .venv/bin/python benchmarks/hold_study.py configs/circle.yaml
    .venv/bin/python benchmarks/hold_study.py configs/circle.yaml --k0 1 --hold 0 12 \
        --controller pmpc lqr dmpc-osqp
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from lmpc_cli.config import load_config
from lmpc_cli.fly import FlyOptions, make_controller, make_plant
from lmpc_cli.generate import generate


def flight_with_hold(plan, cfg, k0: int, hold: int, seed: int, controller: str = "pmpc",
                     ideal: bool = False) -> tuple[float, float]:
    """(RMS, final) xy error against the plan (m) with the command held over steps k0 .. k0+hold-1."""
    plant = make_plant(cfg, plan, FlyOptions(seed=seed, ideal=ideal))
    tracker = make_controller(controller, plan, cfg, cfg.controller.solver)
    plant.reset(plan.x[0])
    u = np.zeros(plan.model.m)
    err = np.empty(plan.t.size)
    for k in range(plan.t.size):
        x = plant.measure()
        if not k0 <= k < k0 + hold:
            u = tracker.step(k, x).u0
        plant.step(u, plan.Ts)
        xt = plant.true_state
        err[k] = np.hypot(xt[0] - plan.x[k, 0], xt[1] - plan.x[k, 1])
    return float(np.sqrt(np.mean(err ** 2))), float(err[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", type=Path)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--k0", type=int, nargs="+", default=[1, 3, 10, 100, 450])
    ap.add_argument("--hold", type=int, nargs="+", default=[0, 8, 12, 15])
    ap.add_argument("--controller", nargs="+", default=["pmpc"],
                    help="pmpc and/or the baselines of lmpc fly --controller (dmpc-osqp, lqr)")
    ap.add_argument("--ideal", action="store_true", help="the vehicle without disturbances and noise")
    args = ap.parse_args()
    cfg = load_config(args.config)
    plan = generate(cfg)
    print("| controller | stall starts at step | held for (periods) | RMS xy vs plan (mm) | error at the end (mm) |")
    print("|---|---|---|---|---|")
    for controller in args.controller:
        for k0 in args.k0:
            for hold in args.hold:
                rms, end = flight_with_hold(plan, cfg, k0, hold, args.seed, controller, args.ideal)
                print(f"| {controller} | {k0} | {hold} | {1e3 * rms:.2f} | {1e3 * end:.2f} |", flush=True)


if __name__ == "__main__":
    main()
