"""Six trials of a config with learning, against the same trials without learning.

Prints, per trial, the RMS xy error against the desired path (mm) of the
learned flight and of trial 1's plan flown with the same noise seed, and their
ratio. Run for the default disturbance and for noise only:

    .venv/bin/python benchmarks/learning_study.py configs/circle.yaml
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from lmpc_cli import artifacts as art
from lmpc_cli.config import write_config_variant
from lmpc_cli.metrics import tracking_errors
from lmpc_cli.stages import run_fly, run_generate, run_learn


def study(config: Path, trials: int, overrides: dict) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="lmpc-study-"))
    path = write_config_variant(config, tmp / "config.yaml", **overrides)
    prev, rows = None, []
    for k in range(1, trials + 1):
        d = tmp / f"trial_{k}"
        plan = run_generate(path, d / "plan.h5", prev)
        fl = run_fly(d / "plan.h5", d / "flight.h5", trial=k, progress=None)
        run_learn(d / "flight.h5", d / "learned.h5", prev)
        prev = d / "learned.h5"
        fu = run_fly(tmp / "trial_1/plan.h5", d / "unlearned.h5", trial=k)
        e = tracking_errors(fl, plan)
        eu = tracking_errors(fu, art.read_plan(tmp / "trial_1/plan.h5"))
        rows.append({"trial": k, "learned_mm": 1e3 * e["rms_des_m"], "unlearned_mm": 1e3 * eu["rms_des_m"],
                     "ratio": e["rms_des_m"] / eu["rms_des_m"]})
    return {"overrides": overrides, "rows": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("config", type=Path)
    ap.add_argument("--trials", type=int, default=6)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    cases = [("default disturbance", {}), ("noise only", {"simulation": {"disturbance_scale": 0.0}}),
             ("default disturbance, paper's G = I", {"model": {"G": "identity"}}),
             ("noise only, paper's G = I", {"simulation": {"disturbance_scale": 0.0}, "model": {"G": "identity"}})]
    out = []
    for name, ov in cases:
        res = study(args.config, args.trials, ov)
        res["case"] = name
        out.append(res)
        if not args.json:
            print(f"\n{name}\n| trial | learned RMS (mm) | unlearned RMS, same seed (mm) | ratio |\n|---|---|---|---|")
            for r in res["rows"]:
                print(f"| {r['trial']} | {r['learned_mm']:.3f} | {r['unlearned_mm']:.3f} | {r['ratio']:.3f} |")
    if args.json:
        print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
