"""Timing figures of the UDP link that tests/test_link.py used to assert, printed instead.

The tests keep what does not depend on how fast this machine is (the flight
completed, every step has a command, the abort's reason, the log); the
timing claims are measured here over ``--runs`` repetitions, with the median,
p99 and max, against the bound the tests held them to:

* ``kill -> abort``: ``realtime.fly_udp`` in this process against ``lmpc sitl``,
  the vehicle process killed (SIGKILL) at step 100; time from the kill to
  fly_udp's return (aborted, "no fresh state"). Bound 0.5 s, with the test
  config's state timeout of 20 periods (0.2 s of it is that timeout).
* ``lmpc fly exit after SIGINT`` / ``after vehicle killed``: the CLI end to end,
  ``lmpc fly PLAN --plant udp://...``, once its loop runs; time from the event to
  the process's exit (code 1, the log written). Bound 0.5 s.
* ``deadline misses %`` of a whole flight against ``canary late %``: the share
  of the steps whose command went out more than a period after its deadline,
  and the share of a bare 100 Hz sleep loop's wake-ups a period late during
  the same flight (what the host does to a loop that computes nothing). Bound
  misses <= 5 % + 2 x canary.

The flights: the test configs' short circle (2 s circle, 0.5 s lead-in and
lead-out, 20-period timeouts on both sides), built from ``config``.

    .venv/bin/python benchmarks/link_timing.py configs/circle.yaml --runs 5
"""

from __future__ import annotations

import argparse
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lmpc_cli import artifacts as art
from lmpc_cli import realtime
from lmpc_cli.config import load_config, write_config_variant
from lmpc_cli.flight import FlyOptions
from lmpc_cli.generate import generate
from lmpc_cli.sitl import spawn

LMPC = [sys.executable, "-c", "from lmpc_cli.cli import entry; entry()"]
TOLERANT = ("--failsafe-periods", "20")


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.terminate()
    try:
        p.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        p.kill()
        p.communicate()


def kill_to_abort(config: Path, plan, cfg) -> float:
    """Seconds from killing the vehicle process (at step 100) to fly_udp's return."""
    sitl, url = spawn(config, "--seed", "2")
    killed: dict = {}

    def progress(done, total):
        if done >= 100 and not killed:
            sitl.kill()
            killed["t"] = time.perf_counter()

    try:
        fl = realtime.fly_udp(plan, "c" * 64, cfg, FlyOptions(seed=2), url, progress=progress)
        latency = time.perf_counter() - killed["t"]
    finally:
        _stop(sitl)
    if fl.status != "aborted" or "no fresh state" not in fl.status_reason:
        print(f"    (unexpected end: {fl.status} {fl.status_reason})", file=sys.stderr)
    return latency


def cli_exit(config: Path, plan_path: Path, out: Path, event: str) -> float:
    """Seconds from ``event`` (SIGINT to lmpc fly, or the vehicle killed) to lmpc fly's exit."""
    sitl, url = spawn(config, *TOLERANT)
    proc = subprocess.Popen([*LMPC, "fly", str(plan_path), "-o", str(out), "--plant", url],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        seen, end = b"", time.monotonic() + 60
        while b"fly" not in seen and time.monotonic() < end:  # its progress bar: the loop runs
            r, _, _ = select.select([proc.stderr], [], [], 1.0)
            chunk = os.read(proc.stderr.fileno(), 4096) if r else b""
            if r and not chunk:
                break
            seen += chunk
        time.sleep(0.3)
        if event == "SIGINT":
            proc.send_signal(signal.SIGINT)
        else:
            sitl.kill()
        t = time.perf_counter()
        proc.wait(timeout=60)
        latency = time.perf_counter() - t
        proc.communicate()
        if proc.returncode != 1:
            print(f"    (lmpc fly exited {proc.returncode})", file=sys.stderr)
        return latency
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        _stop(sitl)


def misses_and_canary(config: Path, plan, cfg, seed: int) -> tuple[float, float]:
    """(deadline misses %, canary late %) of one whole flight against ``lmpc sitl``."""
    sitl, url = spawn(config, "--seed", str(seed), *TOLERANT)
    try:
        with realtime.canary(plan.t.size * plan.Ts + 1.0, plan.Ts) as host:
            fl = realtime.fly_udp(plan, "a" * 64, cfg, FlyOptions(seed=seed), url)
    finally:
        _stop(sitl)
    if fl.status != "completed":
        print(f"    (flight {fl.status}: {fl.status_reason})", file=sys.stderr)
    return 100.0 * float(np.mean(fl.deadline_miss)) if fl.t.size else 100.0, 100.0 * host["late"]


def _row(name: str, values: list[float], unit: str, scale: float, bound: str) -> str:
    a = scale * np.asarray(values, dtype=float)
    return (f"| {name} | {a.size} | {np.median(a):.1f} | {np.percentile(a, 99):.1f} | {a.max():.1f} | {unit} "
            f"| {bound} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", type=Path)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--seed", type=int, default=11)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="lmpc-link-timing-"))
    config = write_config_variant(args.config, tmp / "short.yaml",
                                  trajectory={"kind": "circle", "diameter": 0.2, "period": 2.0, "direction": "ccw",
                                              "lead_in": 0.5, "lead_out": 0.5},
                                  safety={"state_timeout_periods": 20})
    cfg = load_config(config)
    plan = generate(cfg)
    plan_path = tmp / "plan.h5"
    art.write_plan(plan_path, plan)
    kill, sigint, vkill, misses, late = [], [], [], [], []
    for i in range(args.runs):
        kill.append(kill_to_abort(config, plan, cfg))
        sigint.append(cli_exit(config, plan_path, tmp / f"sigint_{i}.h5", "SIGINT"))
        vkill.append(cli_exit(config, plan_path, tmp / f"vkill_{i}.h5", "vehicle killed"))
        m, c = misses_and_canary(config, plan, cfg, args.seed)
        misses.append(m)
        late.append(c)
        print(f"run {i + 1}: kill->abort {1e3 * kill[-1]:.0f} ms, SIGINT->exit {1e3 * sigint[-1]:.0f} ms, "
              f"vehicle killed->exit {1e3 * vkill[-1]:.0f} ms, misses {m:.2f} % (canary {c:.2f} %)", flush=True)
    print(f"\nlink timing, {args.runs} runs, load {os.getloadavg()[0]:.2f}")
    print("| figure | runs | median | p99 | max | unit | test bound |")
    print("|---|---|---|---|---|---|---|")
    print(_row("kill -> abort (fly_udp)", kill, "ms", 1e3, "< 500"))
    print(_row("lmpc fly exit after SIGINT", sigint, "ms", 1e3, "< 500"))
    print(_row("lmpc fly exit after vehicle killed", vkill, "ms", 1e3, "< 500"))
    print(_row("deadline misses", misses, "%", 1.0, "<= 5 + 2 x canary"))
    print(_row("canary late", late, "%", 1.0, "-"))
    over = sum(m > 5.0 + 2 * c for m, c in zip(misses, late))
    print(f"flights over the misses bound: {over} of {args.runs}")


if __name__ == "__main__":
    main()
