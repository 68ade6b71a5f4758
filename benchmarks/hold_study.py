"""How the disturbed vehicle takes a held command: in-process flights with one stall.

The flight of ``lmpc fly --hold T0:N`` (simulated vehicle, same seed): the
controller is silent for N periods from T0 and the command in force stays
applied, as when the controller's process or the link stalls. Prints the RMS
xy error against the plan, its excess over the unheld flight, and the largest
distance between the held and the unheld flight over the last second, per
(controller, T0, N).

With the paper's online law (``--s 5 --t-constraints gauss-laguerre``), a
stall right after the start, before the controller has leaned into the
disturbance, put the disturbed Flying Platform of ``configs/circle.yaml``
into a second equilibrium ~150 mm off the path; with the default online
basis (README, "Design choices") it recovers like the baselines.

    .venv/bin/python benchmarks/hold_study.py configs/circle.yaml
    .venv/bin/python benchmarks/hold_study.py configs/circle.yaml --t0 0.01 --hold 12 \\
        --controller pmpc lqr dmpc-osqp
    .venv/bin/python benchmarks/hold_study.py configs/circle.yaml --s 5 --t-constraints gauss-laguerre
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from lmpc_cli.controllers import make as make_controller
from lmpc_cli.config import load_config
from lmpc_cli.flight import FlyOptions
from lmpc_cli.fly import fly
from lmpc_cli.generate import generate


def flight(plan, cfg, controller: str, seed: int, hold, pmpc_opts: dict, ideal: bool = False):
    """One in-process flight (sim plant) with the fault ``hold`` = (T0, N) or None."""
    ctrl = make_controller(controller, plan, cfg, **(pmpc_opts if controller == "pmpc" else {}))
    opts = FlyOptions(controller=controller, seed=seed, ideal=ideal, hold=hold)
    return fly(plan, "0" * 64, cfg, opts, controller=ctrl)


def xy_error(fl, plan) -> np.ndarray:
    """(K,) xy distance of the flown path from the plan, m."""
    x = fl.x_flown
    return np.hypot(x[:, 0] - plan.x[:x.shape[0], 0], x[:, 1] - plan.x[:x.shape[0], 1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", type=Path)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--t0", type=float, nargs="+", default=[0.01, 0.03, 0.1, 1.0, 4.5])
    ap.add_argument("--hold", type=int, nargs="+", default=[8, 12, 15])
    ap.add_argument("--controller", nargs="+", default=["pmpc"],
                    help="pmpc and/or the baselines of lmpc fly --controller (dmpc-osqp, lqr)")
    ap.add_argument("--s", type=int, default=None, help="pmpc's online basis size (default: the config's)")
    ap.add_argument("--t-constraints", default=None, help="pmpc's online instants (default: the config's)")
    ap.add_argument("--ideal", action="store_true", help="the vehicle without disturbances and noise")
    args = ap.parse_args()
    cfg = load_config(args.config)
    plan = generate(cfg)
    pmpc_opts = {k: v for k, v in (("s", args.s), ("t_constraints", args.t_constraints)) if v is not None}
    K1 = int(round(1.0 / plan.Ts))
    print(f"{args.config}, seed {args.seed}, pmpc options {pmpc_opts or 'from the config'}")
    print("| controller | hold at T0 (s) | periods | RMS xy vs plan (mm) | excess over unheld (mm) "
          "| last second: max distance from unheld (mm) | error at the end (mm) |")
    print("|---|---|---|---|---|---|---|")
    for controller in args.controller:
        ref = flight(plan, cfg, controller, args.seed, None, pmpc_opts, args.ideal)
        e_ref = xy_error(ref, plan)
        rms_ref = float(np.sqrt(np.mean(e_ref ** 2)))
        print(f"| {controller} | - | 0 | {1e3 * rms_ref:.2f} | 0 | 0 | {1e3 * e_ref[-1]:.2f} |", flush=True)
        for t0 in args.t0:
            for n in args.hold:
                fl = flight(plan, cfg, controller, args.seed, (t0, n), pmpc_opts, args.ideal)
                e = xy_error(fl, plan)
                rms = float(np.sqrt(np.mean(e ** 2)))
                kk = min(e.size, e_ref.size)
                last = np.max(np.linalg.norm(fl.x_flown[kk - K1:kk, :3] - ref.x_flown[kk - K1:kk, :3], axis=1))
                status = "" if fl.status == "completed" else " (aborted)"
                print(f"| {controller}{status} | {t0:g} | {n} | {1e3 * rms:.2f} | {1e3 * (rms - rms_ref):.2f} "
                      f"| {1e3 * last:.2f} | {1e3 * e[-1]:.2f} |", flush=True)


if __name__ == "__main__":
    main()
