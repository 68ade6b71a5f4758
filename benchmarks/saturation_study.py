"""Where the input box binds: the parametrized MPC against dmpc-osqp and LQR, trial 1.

Each case is ``configs/circle.yaml`` (or ``--config``) with one change; every
controller flies the same plan on the simulated vehicle with the same seed
(``seed * 1000 + 1``, as ``lmpc fly --trial 1``). Printed: the RMS xy error
against the desired path over the task (mm), pmpc's ratio to dmpc-osqp, and
pmpc's box figures (share of steps with an applied input at the box, the
largest violation of the commanded input before clipping).

    .venv/bin/python benchmarks/saturation_study.py
    .venv/bin/python benchmarks/saturation_study.py --cases fast-circle step-y --offset-free
    .venv/bin/python benchmarks/saturation_study.py --s 5 --t-constraints gauss-laguerre   # the paper's online law

``--s``, ``--t-constraints`` and ``--offset-free`` override the config's
controller section for pmpc only. Baseline results are cached in
``--cache`` (by case and seed) since they do not depend on those options.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from lmpc_cli import artifacts as art
from lmpc_cli.compare import Recorded, flight_stats
from lmpc_cli.config import load_config, write_config_variant
from lmpc_cli.controllers import make as make_controller
from lmpc_cli.flight import FlyOptions
from lmpc_cli.fly import fly
from lmpc_cli.generate import generate
from lmpc_cli.stages import flight_seed

ROOT = Path(__file__).resolve().parents[1]

FAST = {"kind": "circle", "diameter": 0.6, "period": 2.0, "lead_in": 1.0, "lead_out": 1.5}
STEP = {"hold": 2.0, "lead_in": 1.0, "lead_out": 1.0}
TILT = {"max_tilt": 1.2}

#: name -> sections changed in the base config
CASES: dict[str, dict] = {
    "circle": {},
    "fast-circle": {"trajectory": FAST},
    "step-x": {"trajectory": {"kind": "step", "dx": 0.5, **STEP}, "safety": TILT},
    "step-y": {"trajectory": {"kind": "step", "dy": 0.5, **STEP}, "safety": TILT},
    "step-z": {"trajectory": {"kind": "step", "dz": 0.5, **STEP}, "safety": TILT},
    "circle-scale-1.0": {"simulation": {"disturbance_scale": 1.0}},
    "circle-scale-1.5": {"simulation": {"disturbance_scale": 1.5}},
    "circle-scale-2.0": {"simulation": {"disturbance_scale": 2.0}},
    "circle-scale-2.5": {"simulation": {"disturbance_scale": 2.5}},
    "fast-circle-scale-2.5": {"trajectory": FAST, "simulation": {"disturbance_scale": 2.5}},
}
DEFAULT_CASES = ["circle", "fast-circle", "step-x", "step-y", "circle-scale-1.0", "circle-scale-1.5",
                 "circle-scale-2.0", "circle-scale-2.5"]


def fly_case(config: Path, case: str, controller: str, seed: int, pmpc_opts: dict, tmp: Path) -> dict:
    """Generate the case's plan and fly it once with ``controller``; the flight's figures."""
    path = write_config_variant(config, tmp / f"{case}.yaml", **CASES[case])
    cfg = load_config(path)
    plan = generate(cfg)
    opts = pmpc_opts if controller == "pmpc" else {}
    ctrl = Recorded(make_controller(controller, plan, cfg, **opts), controller)
    fl = fly(plan, "0" * 64, cfg, FlyOptions(controller=controller, seed=seed, trial=1), controller=ctrl)
    st = flight_stats(fl, plan, ctrl)
    return {k: st.get(k) for k in ("status", "rms_des_mm", "max_des_mm", "steps_at_box_pct",
                                   "commanded_violation", "solve_median_us", "solve_p99_us")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "circle.yaml")
    ap.add_argument("--cases", nargs="+", default=DEFAULT_CASES, choices=sorted(CASES))
    ap.add_argument("--seed", type=int, default=None, help="noise seed (default: config seed * 1000 + 1)")
    ap.add_argument("--baselines", nargs="*", default=["dmpc-osqp", "lqr"])
    ap.add_argument("--s", type=int, default=None, help="pmpc's online basis size (default: the config's)")
    ap.add_argument("--t-constraints", default=None, help="pmpc's online instants (default: the config's)")
    ap.add_argument("--offset-free", action="store_true", default=None, help="pmpc with the in-trial estimate")
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "lmpc_saturation_cache.json")
    args = ap.parse_args()
    cfg0 = load_config(args.config)
    seed = flight_seed(cfg0, 1) if args.seed is None else args.seed
    pmpc_opts = {k: v for k, v in (("s", args.s), ("t_constraints", args.t_constraints),
                                   ("offset_free", args.offset_free)) if v is not None}
    cache = json.loads(args.cache.read_text()) if args.cache.exists() else {}
    cols = ["pmpc"] + args.baselines
    print(f"config {args.config}, seed {seed}, pmpc options {pmpc_opts or 'from the config'}")
    print("| case | " + " | ".join(f"{c} RMS (mm)" for c in cols)
          + " | pmpc / dmpc-osqp | pmpc at box (%) | pmpc commanded viol. (N) |")
    print("|---|" + "---|" * len(cols) + "---|---|---|")
    with tempfile.TemporaryDirectory() as td:
        for case in args.cases:
            row = {}
            for c in cols:
                key = f"{args.config.resolve()}|{case}|{c}|{seed}"
                if c != "pmpc" and key in cache:
                    row[c] = cache[key]
                    continue
                row[c] = fly_case(args.config, case, c, seed, pmpc_opts, Path(td))
                if c != "pmpc":
                    cache[key] = row[c]
                    args.cache.write_text(json.dumps(cache))
            p, d = row["pmpc"], row.get("dmpc-osqp")
            ratio = p["rms_des_mm"] / d["rms_des_mm"] if d else float("nan")
            cells = [f"{row[c]['rms_des_mm']:.2f}" + ("" if row[c]["status"] == "completed" else " (aborted)")
                     for c in cols]
            print(f"| {case} | " + " | ".join(cells) + f" | {ratio:.2f} | {p['steps_at_box_pct']:.1f} "
                  f"| {p.get('commanded_violation') or 0:.3g} |", flush=True)


if __name__ == "__main__":
    main()
