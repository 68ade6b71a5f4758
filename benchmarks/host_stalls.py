"""What this host does to a 100 Hz loop that computes nothing.

Runs one bare periodic loop per CPU at the same time, each pinned to its CPU,
first sleeping to each deadline (as ``lmpc fly --plant udp://`` does), then
spinning on the clock (never giving the CPU up). Prints, per loop, the share
of wake-ups more than a period late (a deadline miss for a loop with no work),
the lateness median, p99 and maximum, and how many of the stalls longer than
5 ms the loops saw at the same instant (within 12 ms): stalls common to all
CPUs are the host stalling the whole virtual machine, not the guest's own
scheduling.

    .venv/bin/python benchmarks/host_stalls.py --seconds 8
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

LOOP = """
import json, os, sys, time
cpu, mode, D, T = int(sys.argv[1]), sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
os.sched_setaffinity(0, {cpu})
n, late, stalls = int(D / T), [], []
t0 = time.perf_counter()
for k in range(1, n + 1):
    d = t0 + k * T
    if mode == "sleep":
        time.sleep(max(0.0, d - time.perf_counter()))
    else:
        while time.perf_counter() < d:
            pass
    e = time.perf_counter() - d
    late.append(e)
    if e > 0.005:
        stalls.append(d)
print(json.dumps({"late": late, "stalls": stalls}))
"""


def run(mode: str, seconds: float, Ts: float, cpus: list[int]) -> list[dict]:
    procs = [subprocess.Popen([sys.executable, "-c", LOOP, str(c), mode, str(seconds), str(Ts)],
                              stdout=subprocess.PIPE, text=True) for c in cpus]
    return [json.loads(p.communicate()[0]) for p in procs]


def _q(a: list[float], p: float) -> float:
    s = sorted(a)
    return s[min(len(s) - 1, int(p / 100 * len(s)))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--Ts", type=float, default=0.01)
    args = ap.parse_args()
    cpus = sorted(os.sched_getaffinity(0))
    print(f"{len(cpus)} CPUs, load average {os.getloadavg()[0]:.2f}, {args.seconds:g} s per loop, "
          f"period {1e3 * args.Ts:g} ms")
    print("| loop | CPU | late > 1 period % | lateness median / p99 / max (ms) | stalls > 5 ms | "
          "of them also on another CPU |")
    print("|---|---|---|---|---|---|")
    for mode in ("sleep", "spin"):
        res = run(mode, args.seconds, args.Ts, cpus)
        for c, r in zip(cpus, res):
            others = [t for c2, r2 in zip(cpus, res) if c2 != c for t in r2["stalls"]]
            common = sum(any(abs(t - u) < 0.012 for u in others) for t in r["stalls"])
            late = r["late"]
            miss = 100.0 * sum(e > args.Ts for e in late) / len(late)
            print(f"| {mode} | {c} | {miss:.2f} | {1e3 * _q(late, 50):.2f} / {1e3 * _q(late, 99):.1f} / "
                  f"{1e3 * max(late):.1f} | {len(r['stalls'])} | {common} |", flush=True)


if __name__ == "__main__":
    main()
