"""C step against the Python/numba step on the same states (issue 19).

Flies the plan once with the Python controller (``pmpc``, gfdg/numba) on the simulator,
records the state estimates, then times, on exactly those states and steps in the same order
(the same warm starts):

- the C step: ``lmpc_step`` in a compiled harness (``clock_gettime`` around each call, no
  Python in the loop; the library built with the strict flags ``-std=c99 -Wall -Wextra -Werror -O2``,
  and again with ``-march=native`` added); and the feedback part alone, ``lmpc_step`` after
  ``lmpc_prepare`` (the state-independent work done before the state arrives: the latency);
- the Python step: ``Tracker.step`` (stage data, the numba kernel, the warm start), timed with
  ``perf_counter_ns``.

Each is repeated ``--repeat`` times over the flight; median and p99 of all steps. With
``--canary`` a 100 Hz canary thread (lmpc_cli.realtime.canary) runs beside and its lateness
is printed (the share of its wake-ups more than a period late), to tell how loaded the machine
was; the load averages (``os.getloadavg``, as ``uptime`` prints them) are printed before and after.

Two tunings, in one run (``--tuning both``, the default): the config's controller section as it
is, and the paper's law (Section VI-C: ``controller.s: 5``, ``controller.t_constraints:
gauss-laguerre``, the override ``lmpc bench --s 5 --t-constraints gauss-laguerre`` applies),
written as a config variant. ``--tuning config`` or ``--tuning paper`` runs one. Usage::

    .venv/bin/python benchmarks/codegen_speed.py configs/circle.yaml [--repeat 5] [--canary] [--tuning both]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lmpc_cli import codegen
from lmpc_cli.config import load_config, write_config_variant
from lmpc_cli.flight import FlyOptions
from lmpc_cli.fly import fly
from lmpc_cli.generate import generate
from lmpc_cli.realtime import canary

#: seconds of the canary (it covers the timed loops of one tuning on a loaded machine)
CANARY_S = 20.0

#: the paper's online law (Section VI-C), as ``lmpc bench --s 5 --t-constraints gauss-laguerre``
PAPER = {"s": 5, "t_constraints": "gauss-laguerre"}

HARNESS = r"""
#include <stdio.h>
#include <time.h>
#include "lmpc.h"
static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec * 1e9 + t.tv_nsec; }
int main(int argc, char **argv)
{
    static int ks[100000]; static lmpc_real xs[100000][LMPC_N];
    int n = 0, i, r, reps = argc > 1 ? atoi(argv[1]) : 1;
    lmpc_real u[LMPC_M]; lmpc_info info;
    while (n < 100000 && scanf("%d", &ks[n]) == 1) {
        for (i = 0; i < LMPC_N; ++i) { double v; if (scanf("%lf", &v) != 1) return 2; xs[n][i] = (lmpc_real)v; }
        ++n;
    }
    int prep = argc > 2;
    lmpc_init();
    for (r = 0; r < reps; ++r) {
        lmpc_reset();
        for (i = 0; i < n; ++i) {
            double t0 = now(), t1;
            if (prep) lmpc_prepare(ks[i]);
            t1 = now();
            lmpc_step(ks[i], xs[i], u, &info);
            printf("%.0f %d %.0f\n", now() - t0, info.iterations, now() - t1);
        }
    }
    return 0;
}
"""


def c_times(lib_dir: Path, ks, X, repeat: int, extra: list[str] = (), prepare: bool = False):
    src = lib_dir / "bench_main.c"
    src.write_text("#define _POSIX_C_SOURCE 199309L\n#include <stdlib.h>\n" + HARNESS)
    cc = codegen.compiler()
    subprocess.run([cc, *codegen.STRICT, *extra, "-o", "bench", "bench_main.c", "lmpc.c", "lmpc_data.c", "-lm"],
                   cwd=lib_dir, check=True)
    inp = "".join(f"{k} " + " ".join(repr(float(v)) for v in x) + "\n" for k, x in zip(ks, X))
    args = [str(lib_dir / "bench"), str(repeat)] + (["prepare"] if prepare else [])
    p = subprocess.run(args, input=inp, capture_output=True, text=True, check=True)
    a = np.array([ln.split() for ln in p.stdout.splitlines()], dtype=float)
    if prepare:
        return a[:, 2] * 1e-9, a[:, 1]   # lmpc_step after lmpc_prepare: the state-to-input latency
    return a[:, 0] * 1e-9, a[:, 1]


def py_times(tracker, ks, X, repeat: int) -> tuple[np.ndarray, np.ndarray]:
    t, it = [], []
    for _ in range(repeat):
        tracker.reset()
        for k, x in zip(ks, X):
            t0 = time.perf_counter_ns()
            r = tracker.step(int(k), x)
            t.append(time.perf_counter_ns() - t0)
            it.append(r.iterations)
    return np.array(t) * 1e-9, np.array(it)


def footprint(lib_dir: Path, rep: dict) -> None:
    """Bytes of constant data, static RAM and stack of the generated library (and for a
    Cortex-M4 when arm-none-eabi-gcc is installed)."""
    big = sorted(rep["const_bytes"].items(), key=lambda kv: -kv[1])[:5]
    print(f"footprint ({rep['precision']}, {rep['tables']} tables): constant data {rep['const_bytes_total']} B "
          f"(largest: {', '.join(f'{k} {v}' for k, v in big)}); plan tables compact "
          f"{rep['plan_bytes']['compact']} B / full {rep['plan_bytes']['full']} B")
    targets = [("x86-64 gcc -O2", None, [], "size")]
    if shutil.which("arm-none-eabi-gcc"):
        targets.append(("Cortex-M4 arm-none-eabi-gcc -O2", "arm-none-eabi-gcc",
                        ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"], "arm-none-eabi-size"))
    if shutil.which("aarch64-linux-gnu-gcc"):
        targets.append(("Cortex-A aarch64-linux-gnu-gcc -O2", "aarch64-linux-gnu-gcc", ["-mcpu=cortex-a53"],
                        "aarch64-linux-gnu-size"))
    for name, cc, flags, size_tool in targets:
        sz = codegen.object_sizes(lib_dir, cc=cc, cflags=flags, size_tool=size_tool)
        su = codegen.stack_usage(lib_dir, cc=cc, cflags=flags)
        print(f"  {name}: lmpc.o text {sz['lmpc.o']['text']} B bss {sz['lmpc.o']['bss']} B, lmpc_data.o "
              f"{sz['lmpc_data.o']['text'] + sz['lmpc_data.o']['data']} B; stack lmpc_step "
              f"{su['functions'].get('lmpc_step')} B, deepest chain {su['deepest_chain_bytes']} B")


def load() -> str:
    return "load average " + ", ".join(f"{v:.2f}" for v in os.getloadavg())


def run_tuning(config: str, label: str, a) -> None:
    """Generate, fly, build and time one tuning; print its figures."""
    cfg = load_config(config)
    plan = generate(cfg)
    tr = codegen.make_tracker(plan, cfg)
    fl = fly(plan, "bench", cfg, FlyOptions(plant="sim", controller="pmpc", seed=1, trial=1), controller=tr)
    ks, X = np.arange(fl.t.size), fl.x
    c = cfg.controller
    print(f"== {label}: controller.s = {c.s}, t_constraints = {c.t_constraints} ({config})")
    with tempfile.TemporaryDirectory() as tmp:
        rep = codegen.generate(plan, cfg, tmp, tracker=tr, precision=a.precision, tables=a.tables)
        footprint(Path(tmp), rep)
        guard = canary(CANARY_S) if a.canary else contextlib.nullcontext({})
        with guard as can:
            tc, itc = c_times(Path(tmp), ks, X, a.repeat)
            tf, _ = c_times(Path(tmp), ks, X, a.repeat, prepare=True)
            tn, _ = c_times(Path(tmp), ks, X, a.repeat, ["-O2", "-march=native"])
            tp, itp = py_times(tr, ks, X, a.repeat)
    q = lambda v: (1e6 * np.median(v), 1e6 * np.percentile(v, 99))  # noqa: E731
    best = lambda v: 1e6 * np.median(v.reshape(a.repeat, -1).min(axis=0))  # noqa: E731
    print(f"{fl.t.size} steps x {a.repeat}, n={plan.model.n} m={plan.model.m} s={tr.s} "
          f"({rep['tables']} tables, {rep['const_bytes_total']} B const)")
    for name, t, it in (("C step (-O2)", tc, itc), ("C feedback after prepare", tf, itc),
                        ("C step (-O2 -march=native)", tn, itc),
                        ("Python step (" + tr.solver.backend + ")", tp, itp)):
        print(f"{name:28s} median {q(t)[0]:7.2f} us  p99 {q(t)[1]:7.2f} us  max {1e6 * t.max():8.1f} us  "
              f"per-step best of {a.repeat}: median {best(t):6.2f} us  iterations p99 {np.percentile(it, 99):.0f}")
    print(f"iterations equal at {100 * np.mean(itc == itp):.1f}% of the steps")
    if a.canary:
        print(f"canary 100 Hz beside ({CANARY_S:g} s): {100 * can.get('late', 1.0):.1f}% of its wake-ups more "
              "than a period late (the host's share of deadline misses)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default="configs/circle.yaml")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--canary", action="store_true", help="run a 100 Hz canary beside (lateness figures)")
    ap.add_argument("--scale", type=float, default=None, help="simulation.disturbance_scale override")
    ap.add_argument("--precision", choices=("double", "float"), default="double")
    ap.add_argument("--tables", choices=("auto", "compact", "full"), default="auto")
    ap.add_argument("--tuning", choices=("both", "config", "paper"), default="both",
                    help="the config's controller section, the paper's law (s 5, gauss-laguerre), or both")
    a = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="lmpc-speed-"))
    base = a.config
    if a.scale is not None:
        base = str(write_config_variant(a.config, tmp / "config.yaml", simulation={"disturbance_scale": a.scale}))
    runs = []
    if a.tuning in ("both", "config"):
        runs.append((base, "the config's tuning"))
    if a.tuning in ("both", "paper"):
        runs.append((str(write_config_variant(base, tmp / "paper.yaml", controller=PAPER)), "the paper's tuning"))
    print(f"{a.config}{f' scale {a.scale:g}' if a.scale is not None else ''}: {load()}")
    for config, label in runs:
        run_tuning(config, label, a)
        print(load())
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
