"""The circle flown over the UDP link against ``lmpc sitl``, as a user runs it: two processes.

For each repetition: start ``lmpc sitl`` on a free port, run ``lmpc fly PLAN
--plant udp://...`` with the same seed as an in-process ``lmpc fly`` of the same
plan, and print, per flight, its status, deadline misses (% of steps), wake-up
jitter (median, p99, max), step time (median, p99, max), states lost, and the
tracking RMS against the plan relative to the in-process flight. A bare 100 Hz
sleep loop runs beside each flight in a third process (the *canary*): the share
of its wake-ups more than a period late is what this machine does to a loop
that computes nothing.

    .venv/bin/python benchmarks/link_study.py configs/circle.yaml --runs 5
    .venv/bin/python benchmarks/link_study.py configs/circle.yaml --runs 3 --loss 0.05
    .venv/bin/python benchmarks/link_study.py configs/circle.yaml --runs 5 --tolerance 20
    .venv/bin/python benchmarks/link_study.py configs/circle.yaml --runs 3 --kill-after 3
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lmpc_cli import artifacts as art
from lmpc_cli.config import write_config_variant
from lmpc_cli.metrics import tracking_errors
from lmpc_cli.realtime import canary
from lmpc_cli.sitl import spawn

LMPC = [sys.executable, "-c", "from lmpc_cli.cli import entry; entry()"]

def _pinned(cpu: int | None):
    """A preexec_fn putting the child on one CPU (None: no pinning)."""
    return None if cpu is None else (lambda: os.sched_setaffinity(0, {cpu}))


def one_flight(plan_path: Path, config: Path, seed: int, out: Path, extra: list[str], fly_extra: list[str],
               cpu: int | None = None, kill_after: float | None = None) -> dict:
    """One flight; with ``kill_after``, the vehicle process is killed (SIGKILL) that many seconds
    after ``lmpc fly`` started, and ``kill_latency_s`` is the time from the kill to its exit."""
    sitl, url = spawn(config, "--seed", str(seed), *extra, preexec_fn=_pinned(cpu))
    plan = art.read_plan(plan_path)
    duration = plan.t.size * plan.Ts + 2.0
    kill_latency = None
    try:
        with canary(duration, plan.Ts) as host:
            fly = subprocess.Popen([*LMPC, "fly", str(plan_path), "--plant", url, "-o", str(out), "--seed",
                                    str(seed), "-q", *fly_extra], stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True, preexec_fn=_pinned(cpu))
            if kill_after is not None:
                try:
                    fly.wait(kill_after)
                except subprocess.TimeoutExpired:
                    sitl.kill()
                    t_kill = time.monotonic()
                    fly.wait()
                    kill_latency = time.monotonic() - t_kill
            fly.communicate()
    finally:
        if sitl.poll() is None:
            sitl.terminate()
        sitl_out, _ = sitl.communicate(timeout=10)
    late = host["late"]
    fl = art.read_flight(out)
    e = tracking_errors(fl)
    x = fl.extra
    return {"rc": fly.returncode, "status": fl.status, "reason": fl.status_reason, "steps": int(fl.t.size),
            "miss_pct": 100.0 * float(np.mean(fl.deadline_miss)) if fl.t.size else 100.0,
            "skipped": int(x.get("steps_skipped", 0)),
            "jitter_us": [1e6 * float(x[k]) for k in ("jitter_median_s", "jitter_p99_s", "jitter_max_s")],
            "step_us": [1e6 * float(x[k]) for k in ("step_median_s", "step_p99_s", "step_max_s")],
            "lost": int(x.get("packets_missing", 0)), "received": int(x.get("packets_received", 0)),
            "predicted": int(x.get("states_predicted", 0)), "rms_mm": 1e3 * e["rms_ref_m"],
            "canary_late_pct": 100.0 * late, "sitl": _sitl_stats(sitl_out), "kill_latency_s": kill_latency}


def _sitl_stats(out: str) -> dict:
    """The SITL's closing JSON line (its ticks, overruns, failsafe events, ...)."""
    try:
        return json.loads(out)
    except ValueError:
        return {}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", type=Path)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--loss", type=float, default=0.0)
    ap.add_argument("--delay", type=float, default=0.0)
    ap.add_argument("--jitter", type=float, default=0.0)
    ap.add_argument("--rt-priority", type=int, default=None, help="SCHED_FIFO priority of both loops")
    ap.add_argument("--tolerance", type=int, default=None,
                    help="the controller's state timeout and the vehicle's failsafe, in periods (default: 3 each)")
    ap.add_argument("--pin", type=int, default=None, help="run the vehicle and the controller on this CPU")
    ap.add_argument("--kill-after", type=float, default=None,
                    help="kill the vehicle process this many s into the flight; report how soon lmpc fly exits")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--verbose", action="store_true", help="also the SITL's statistics")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="lmpc-link-"))
    plan = tmp / "plan.h5"
    if args.tolerance is not None:  # both sides' timeouts, in periods
        args.config = write_config_variant(args.config, tmp / "config.yaml",
                                           safety={"state_timeout_periods": args.tolerance})
    subprocess.run([*LMPC, "generate", str(args.config), "-o", str(plan), "-q"], check=True, capture_output=True)
    subprocess.run([*LMPC, "fly", str(plan), "-o", str(tmp / "inproc.h5"), "--seed", str(args.seed), "-q"],
                   check=True, capture_output=True)
    ref_mm = 1e3 * tracking_errors(art.read_flight(tmp / "inproc.h5"))["rms_ref_m"]
    extra = ["--loss", str(args.loss), "--delay", str(args.delay), "--jitter", str(args.jitter)]
    fly_extra = []
    if args.tolerance is not None:
        extra += ["--failsafe-periods", str(args.tolerance)]
    if args.rt_priority is not None:
        extra += ["--rt-priority", str(args.rt_priority)]
        fly_extra += ["--rt-priority", str(args.rt_priority)]
    rows = []
    for i in range(args.runs):
        row = one_flight(plan, args.config, args.seed, tmp / f"link_{i}.h5", extra, fly_extra, args.pin,
                         args.kill_after)
        row["rms_ratio"] = row["rms_mm"] / ref_mm
        row["load_1min"] = os.getloadavg()[0]
        rows.append(row)
        if not args.json:
            if i == 0:
                print(f"in-process flight, same plan and seed {args.seed}: RMS vs plan {ref_mm:.3f} mm")
                print("| run | status | rc | misses % | skipped | jitter med/p99/max (us) | step med/p99/max (us)"
                      " | lost/received | RMS (mm) | ratio | canary late % | load |")
                print("|---|---|---|---|---|---|---|---|---|---|---|---|")
            j, s = row["jitter_us"], row["step_us"]
            status = row["status"] + (f" ({row['reason']})" if row["reason"] else "")
            print(f"| {i + 1} | {status} | {row['rc']} | {row['miss_pct']:.2f} | {row['skipped']} | "
                  f"{j[0]:.0f} / {j[1]:.0f} / {j[2]:.0f} | {s[0]:.0f} / {s[1]:.0f} / {s[2]:.0f} | "
                  f"{row['lost']}/{row['received']} | {row['rms_mm']:.3f} | {row['rms_ratio']:.3f} | "
                  f"{row['canary_late_pct']:.2f} | {row['load_1min']:.2f} |", flush=True)
            if row["kill_latency_s"] is not None:
                print(f"    vehicle killed {args.kill_after:g} s in: lmpc fly exited {row['rc']} after "
                      f"{1e3 * row['kill_latency_s']:.0f} ms, log {row['status']}, {row['steps']} steps", flush=True)
        if args.verbose:
            v = row["sitl"]
            print("    sitl: " + ", ".join(f"{k} {v.get(k)}" for k in (
                "ticks", "overruns", "failsafe_events", "session_ends", "latency_median_s", "latency_p99_s",
                "latency_max_s")), flush=True)
    if args.json:
        print(json.dumps({"ref_mm": ref_mm, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
