"""Equilibria of the closed loop at hover under a constant disturbance: a fixed-point search.

The stationary closed loop of the parametrized MPC on the linear model (29)
with a constant disturbance v_c in G's channel,

    x+ = F(x) = A_d x + B_d sat(u(x)) + G_d v_c,

where u(x) is the tracker's applied input for the state estimate x at a
mid-plan step of a hover plan (cold-started, so u depends on x alone). A
fixed point x* = F(x*) is an equilibrium of the loop. v_c is the constant
that the in-flight estimate (lmpc_cli.estimate.OffsetFree) finds on the
simulated Flying Platform of the config in hover, times ``--factor``.

The search: scipy.optimize.root (hybr) on F(x) - x from ``--starts``
perturbed initial states (positions up to 0.3 m off, tilts up to 0.3 rad,
rates and velocities), plus the equilibria that the closed loop itself
reaches when simulated from the same states for ``--seconds``. Distinct
solutions (1 mm apart) are printed with the largest |eigenvalue| of F's
Jacobian there (< 1: attracting).

    .venv/bin/python benchmarks/fixed_points.py configs/circle.yaml
    .venv/bin/python benchmarks/fixed_points.py configs/circle.yaml --s 5 --t-constraints gauss-laguerre
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import scipy.optimize

from lmpc_cli.controllers import make as make_controller
from lmpc_cli.config import load_config, write_config_variant
from lmpc_cli.flight import FlyOptions
from lmpc_cli.fly import fly
from lmpc_cli.generate import generate
from lmpc_cli.models import discretize

HOVER = {"kind": "step", "dx": 0.0, "hold": 6.0, "lead_in": 0.0, "lead_out": 0.0}


def hover_setup(config: Path, tmp: Path):
    """(cfg, plan) of a 6 s hover with the config's tuning and vehicle."""
    cfg = load_config(write_config_variant(config, tmp / "hover.yaml", trajectory=HOVER))
    return cfg, generate(cfg)


def constant_disturbance(cfg, plan, seed: int = 7) -> np.ndarray:
    """(nv,) the disturbance the offset-free estimate settles on in a hover of the simulated vehicle."""
    ctrl = make_controller("pmpc", plan, cfg, offset_free=True)
    fly(plan, "0" * 64, cfg, FlyOptions(seed=seed), controller=ctrl)
    return ctrl.estimator.d.copy()


def closed_loop_map(cfg, plan, v_c: np.ndarray, pmpc_opts: dict, k_mid: int | None = None):
    """F(x) of the module docstring, and the tracker behind it."""
    tr = make_controller("pmpc", plan, cfg, **pmpc_opts)
    mdl = plan.model
    Ad, Bd, Gd = discretize(mdl.A, mdl.B, mdl.G, plan.Ts)
    k = plan.t.size // 2 if k_mid is None else k_mid
    w = Gd @ v_c

    def F(x: np.ndarray) -> np.ndarray:
        tr.reset()
        u = np.clip(tr.step(k, x).u0, mdl.u_min, mdl.u_max)
        return Ad @ x + Bd @ u + w

    return F, tr


def starts(n: int, seed: int, x_eq: np.ndarray) -> np.ndarray:
    """(n, 12) perturbed initial states around x_eq (package state order, lmpc_cli.frames)."""
    rng = np.random.default_rng(seed)
    scale = np.array([0.3, 0.3, 0.1, 0.3, 0.3, 0.1, 0.3, 0.3, 0.2, 1.0, 1.0, 0.5])
    return x_eq + scale * rng.uniform(-1, 1, size=(n, 12))


def search(F, x0s: np.ndarray, seconds: float, Ts: float) -> list[tuple[np.ndarray, str]]:
    """Fixed points found from each start: by root finding, and by simulating the loop."""
    found = []
    for x0 in x0s:
        sol = scipy.optimize.root(lambda x: F(x) - x, x0, method="hybr", options={"xtol": 1e-12})
        if sol.success and np.max(np.abs(F(sol.x) - sol.x)) < 1e-9:
            found.append((sol.x, "root"))
        x = x0.copy()
        for _ in range(int(round(seconds / Ts))):
            x = F(x)
            if not np.all(np.isfinite(x)) or np.max(np.abs(x[:3])) > 5.0:
                break
        else:
            if np.max(np.abs(F(x) - x)) < 1e-7:
                found.append((x, "simulated"))
    return found


def jacobian_radius(F, x: np.ndarray, h: float = 1e-7) -> float:
    """Largest |eigenvalue| of F's Jacobian at x (central differences)."""
    J = np.empty((x.size, x.size))
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = h
        J[:, i] = (F(x + e) - F(x - e)) / (2 * h)
    return float(np.max(np.abs(np.linalg.eigvals(J))))


def distinct(found: list[tuple[np.ndarray, str]], tol: float = 1e-3) -> list[tuple[np.ndarray, set]]:
    out: list[tuple[np.ndarray, set]] = []
    for x, how in found:
        for y, hows in out:
            if np.max(np.abs(x - y)) < tol:
                hows.add(how)
                break
        else:
            out.append((x, {how}))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", type=Path)
    ap.add_argument("--s", type=int, default=None)
    ap.add_argument("--t-constraints", default=None)
    ap.add_argument("--factor", type=float, default=1.0, help="multiplies the estimated disturbance")
    ap.add_argument("--starts", type=int, default=40)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    pmpc_opts = {k: v for k, v in (("s", args.s), ("t_constraints", args.t_constraints)) if v is not None}
    with tempfile.TemporaryDirectory() as td:
        cfg, plan = hover_setup(args.config, Path(td))
    v_c = args.factor * constant_disturbance(cfg, plan)
    F, tr = closed_loop_map(cfg, plan, v_c, pmpc_opts)
    print(f"{args.config}: online s = {tr.qp.s}, instants {tr.qp.basis.rule}; v_c = "
          f"{np.array2string(v_c, precision=3)} (G's channel, {args.factor:g} x the simulator's)")
    found = search(F, starts(args.starts, args.seed, np.zeros(12)), args.seconds, plan.Ts)
    print(f"{len(found)} solutions from {args.starts} starts (root finding and simulation)")
    print("| equilibrium | found by | xy off the path (mm) | roll, pitch (rad) | applied input at the box "
          "| spectral radius of dF/dx |")
    print("|---|---|---|---|---|---|")
    mdl = plan.model
    for i, (x, hows) in enumerate(distinct(found)):
        tr.reset()
        u = tr.step(plan.t.size // 2, x).u0
        rng = mdl.u_max - mdl.u_min
        at = int(np.sum((u <= mdl.u_min + 1e-6 * rng) | (u >= mdl.u_max - 1e-6 * rng)))
        print(f"| {i + 1} | {', '.join(sorted(hows))} | {1e3 * np.hypot(x[0], x[1]):.2f} "
              f"| {x[6]:.3f}, {x[7]:.3f} | {at} of {mdl.m} | {jacobian_radius(F, x):.4f} |")


if __name__ == "__main__":
    main()
