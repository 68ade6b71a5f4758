"""Deadline misses and tracking of ``lmpc fly --plant mavlink://`` against ``lmpc sitl
--protocol mavlink``, with a bare 100 Hz canary beside (issue 17's real-time figures).

For each run: the simulated vehicle (``sitl_mavlink.spawn``, PX4 or ArduPilot personality,
``--loss`` datagram loss, ``--rt-priority``), then ``lmpc fly PLAN --plant mavlink://...`` in a
subprocess, with :func:`lmpc_cli.realtime.canary` running in this process for the flight's
duration. Printed per run, one JSON line: the share of the flight's steps that missed their
deadline (``deadline_miss_pct``) beside the share of the canary's wake-ups a period late
(``canary_late_pct``, what the host does to a loop that computes nothing), the load average
before and after, the RMS error against the plan (``rms_ref_m``), whether SCHED_FIFO was
granted (``rt_priority_log``, -1 refused), the step and solve medians and p99, wake-up jitter.

    .venv/bin/lmpc generate configs/px4_quadrotor.yaml -o /tmp/px4/plan.h5
    .venv/bin/python benchmarks/mavlink_timing.py /tmp/px4/plan.h5 [--rt 50] [--autopilot ardupilot]
        [--loss 0.05] [--runs 3] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from lmpc_cli import artifacts as art
from lmpc_cli import sitl_mavlink
from lmpc_cli.metrics import tracking_errors
from lmpc_cli.realtime import canary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("plan")
    ap.add_argument("--config", default="configs/px4_quadrotor.yaml", help="the vehicle's config (the SITL)")
    ap.add_argument("--rt", type=int, default=None, help="SCHED_FIFO priority of both loops")
    ap.add_argument("--autopilot", default="px4", choices=("px4", "ardupilot"))
    ap.add_argument("--loss", type=float, default=0.0, help="datagram loss of the SITL, both ways")
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--out", default=None, help="folder of the flight logs (default: a temporary one)")
    a = ap.parse_args()
    out_dir = Path(a.out or tempfile.mkdtemp(prefix="lmpc-mavlink-timing-"))
    out_dir.mkdir(parents=True, exist_ok=True)
    rt = ["--rt-priority", str(a.rt)] if a.rt else []
    duration = float(art.read_plan(a.plan).t[-1]) + 4.0  # the flight, its handshake and the end
    for r in range(a.runs):
        sargs = ["--autopilot", a.autopilot, "--seed", str(r + 1), *rt] + (["--loss", str(a.loss)] if a.loss else [])
        proc, url = sitl_mavlink.spawn(a.config, *sargs)
        out = out_dir / f"flight_{a.autopilot}_rt{a.rt}_loss{a.loss}_{r}.h5"
        load = os.getloadavg()[0]
        try:
            with canary(duration) as c:
                f = subprocess.run([sys.executable, "-m", "lmpc_cli", "fly", a.plan, "-o", str(out), "--plant", url,
                                    "-q", "--autopilot", a.autopilot, *rt], capture_output=True, text=True)
        finally:
            proc.terminate()
            proc.communicate(timeout=10)
        fl = art.read_flight(out)
        ex, n = fl.extra, fl.t.size
        print(json.dumps({
            "autopilot": a.autopilot, "rt": a.rt, "loss": a.loss, "load1_before": round(load, 2),
            "load1_after": round(os.getloadavg()[0], 2), "status": fl.status, "exit": f.returncode, "steps": n,
            "deadline_miss_pct": round(100 * int(np.sum(fl.deadline_miss)) / max(n, 1), 3),
            "canary_late_pct": round(100 * c["late"], 3),
            "rms_ref_m": round(tracking_errors(fl)["rms_ref_m"], 5),
            "rt_priority_log": int(ex.get("rt_priority", -9)), "steps_skipped": int(ex.get("steps_skipped", -1)),
            "jitter_p99_ms": round(1e3 * ex["jitter_p99_s"], 3), "jitter_max_ms": round(1e3 * ex["jitter_max_s"], 3),
            "step_median_us": round(1e6 * ex["step_median_s"], 1), "step_p99_us": round(1e6 * ex["step_p99_s"], 1),
            "solve_median_us": round(1e6 * float(np.median(fl.solve_s)), 1),
            "packets_missing": int(ex.get("packets_missing", -1))}), flush=True)


if __name__ == "__main__":
    main()
