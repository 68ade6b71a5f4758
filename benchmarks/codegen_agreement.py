"""The C controller (lmpc codegen) against the Python controller, on a whole flight (issue 19).

For a config (default configs/circle.yaml; ``--scale`` overrides simulation.disturbance_scale,
``--case`` takes one of benchmarks/saturation_study.py's cases): generate the plan, fly it with
the Python controller (pmpc, gfdg) on the simulator (seed 1, trial 1), then

1. on the same states, the C controller's inputs at every step against Python's, in units of
   each input's range (max over steps and inputs), with the iteration counts and statuses;
2. a closed-loop flight with the C controller (``--controller c:DIR`` in the CLI): the inputs and
   the tracking figures against the Python flight's.

    .venv/bin/python benchmarks/codegen_agreement.py configs/circle.yaml
    .venv/bin/python benchmarks/codegen_agreement.py configs/circle.yaml --scale 2.5 --tables full
    .venv/bin/python benchmarks/codegen_agreement.py configs/circle.yaml --case step-y
    .venv/bin/python benchmarks/codegen_agreement.py configs/circle_wind.yaml   # offset-free

With ``controller.offset_free`` the C library carries the in-flight estimate (docs/codegen.md);
the commanded input compared is u_s + u(0) before clipping (the flight log's ``u_commanded``).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from lmpc_cli import codegen
from lmpc_cli.config import load_config, write_config_variant
from lmpc_cli.flight import FlyOptions
from lmpc_cli.fly import fly
from lmpc_cli.generate import generate
from lmpc_cli.metrics import tracking_errors

sys.path.insert(0, str(Path(__file__).resolve().parent))
from saturation_study import CASES  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default="configs/circle.yaml")
    ap.add_argument("--scale", type=float, default=None, help="simulation.disturbance_scale")
    ap.add_argument("--case", choices=sorted(CASES), default=None, help="a saturation_study case")
    ap.add_argument("--tables", choices=("auto", "compact", "full"), default="auto")
    ap.add_argument("--precision", choices=("double", "float"), default="double")
    a = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="lmpc-agree-"))
    sections = dict(CASES[a.case]) if a.case else {}
    if a.scale is not None:
        sections["simulation"] = {"disturbance_scale": a.scale}
    cfg_path = write_config_variant(a.config, tmp / "config.yaml", **sections) if sections else Path(a.config)
    cfg = load_config(cfg_path)
    plan = generate(cfg)
    tr = codegen.make_tracker(plan, cfg)
    rep = codegen.generate(plan, cfg, tmp / "c", precision=a.precision, tables=a.tables, tracker=tr)
    opts = FlyOptions(plant="sim", controller="pmpc", seed=1, trial=1)
    fp = fly(plan, "py", cfg, opts, controller=tr)
    m = plan.model
    rng = m.u_max - m.u_min
    ctl = codegen.CController(tmp / "c", plan, cfg)
    du, dcmd, same_it, same_status = [], [], 0, 0
    for k, x in enumerate(fp.x):
        r = ctl.step(k, x)
        du.append(float(np.max(np.abs(r.u0 - fp.u[k]) / rng)))
        dcmd.append(float(np.max(np.abs(r.u0_raw - fp.u_cmd[k]) / rng)))
        same_it += r.iterations == fp.iterations[k]
        same_status += r.converged == bool(fp.converged[k])
    K = fp.t.size
    sat = int(np.sum(np.any((fp.u >= m.u_max - 1e-12) | (fp.u <= m.u_min + 1e-12), axis=1)))
    of = rep["offset_free"]
    print(f"{a.config}{' case ' + a.case if a.case else ''}{f' scale {a.scale:g}' if a.scale else ''}: "
          f"{K} steps, {sat} with an input at the box; {rep['precision']}, {rep['tables']} tables"
          + (f"; offset-free (gain {of['gain']:g}, {of['const_bytes']} B of tables)" if of else ""))
    if of:
        us = np.max(np.abs(fp.u_cmd - np.clip(fp.u_cmd, m.u_min, m.u_max)) > 0, axis=1)
        print(f"  the estimate: max |u_s| = {np.abs(tr.estimator.target[1]).max():.3g} at the end; "
              f"{int(us.sum())} steps with the commanded u_s + u(0) outside the box")
    print(f"same states: max |u_C - u_py| / range = {max(du):.2e} (step {int(np.argmax(du))}), commanded "
          f"(before clipping) {max(dcmd):.2e}; iterations equal {same_it}/{K}, convergence equal {same_status}/{K}")
    fc = fly(plan, "c", cfg, opts, controller=ctl)
    print(f"closed loop: {fc.status} (Python {fp.status}), max |u_C - u_py| / range = "
          f"{float(np.max(np.abs(fc.u - fp.u) / rng)):.2e}, commanded {float(np.max(np.abs(fc.u_cmd - fp.u_cmd) / rng)):.2e}")
    ep, ec = tracking_errors(fp, plan), tracking_errors(fc, plan)
    for key in ep:
        print(f"  {key:10s} Python {1e3 * ep[key]:.9f} mm   C {1e3 * ec[key]:.9f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
