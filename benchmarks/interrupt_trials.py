"""Interrupt ``make trials`` at random points, rerun it, and check the loop is complete and consistent.

    .venv/bin/python benchmarks/interrupt_trials.py [--rounds 10] [--seed 0] [--trials 3] [--out DIR]

A reduced config (the circle of configs/circle.yaml, 1 s period, 0.2 s lead-in, 4 s lead-out: a flight loop of about 0.6 s) is written to the
work folder. A clean run gives the reference figures. Then each round invalidates the loop from a
random trial on (removes ``trial_K`` .. ``trial_TRIALS``; trial 1 rounds remove everything), starts
``make trials CONFIG=... TRIALS=... OUT=...`` in its own process group, interrupts it after a random
time (every other round: within 0.3 s of a flight loop's start, seen by its progress bar) with SIGINT or SIGTERM to the process group (as Ctrl-C or a supervisor would) or SIGKILL of
the group (a crash: nothing runs a handler), then reruns make to completion and checks:

* make exits 0 and ``summary.json`` lists every trial, completed, and nothing incomplete;
* each ``flight.h5`` is ``completed`` and flew the ``plan.h5`` beside it (``plan_sha256``);
* each ``learned.h5`` learned that flight (``flight_sha256``) as trial K, and each plan of trial
  K > 1 was generated with a disturbance (the chain trial_K-1/learned.h5 -> trial_K/plan.h5);
* the summary's figures equal the clean run's to the bit (flights are seeded per trial, so an
  interrupted and resumed loop must give the same numbers);
* any aborted log kept as ``flight.aborted.h5`` is readable and ``aborted``.

Prints one line per round and a final tally; exit code 1 if any round failed.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lmpc_cli import artifacts as art  # noqa: E402

SIGNALS = {"SIGINT": signal.SIGINT, "SIGTERM": signal.SIGTERM, "SIGKILL": signal.SIGKILL}
TRAJ = {"kind": "circle", "diameter": 0.2, "period": 1.0, "direction": "ccw", "lead_in": 0.2, "lead_out": 4.0}
FIGURES = ("rms_xy_mm", "max_xy_mm", "rms_xy_vs_plan_mm", "nonconverged")


def reduced_config(folder: Path) -> Path:
    """The circle config with a 1 s circle: a three-trial loop takes about 25 s here."""
    from lmpc_cli.config import write_config_variant

    return write_config_variant(ROOT / "configs" / "circle.yaml", folder / "short_circle.yaml", trajectory=TRAJ)


def make_cmd(config: Path, trials: int, out: Path) -> list[str]:
    return ["make", "-s", "-C", str(ROOT), "trials", f"CONFIG={config}", f"TRIALS={trials}", f"OUT={out}"]


def run_make(config: Path, trials: int, out: Path, timeout: float = 900) -> tuple[int, float, str]:
    t0 = time.perf_counter()
    r = subprocess.run(make_cmd(config, trials, out), capture_output=True, text=True, timeout=timeout)
    return r.returncode, time.perf_counter() - t0, r.stderr


def interrupt(config: Path, trials: int, out: Path, after: float, sig: signal.Signals,
              in_flight: bool = False) -> tuple[str, int | None]:
    """Start make in its own process group, send ``sig`` to the group after ``after`` s (with
    ``in_flight``: ``after`` s after a flight loop has started, seen by its progress bar on
    stderr). Returns what happened and make's exit code."""
    cmd = make_cmd(config, trials, out) + (["LMPC_FLAGS="] if in_flight else [])
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE if in_flight else subprocess.DEVNULL,
                         start_new_session=True)
    if in_flight:
        seen = threading.Event()

        def watch():
            tail = b""
            for chunk in iter(lambda: p.stderr.read1(4096), b""):
                tail = (tail + chunk)[-16:]
                if b"fly" in tail:
                    seen.set()
            seen.set()

        threading.Thread(target=watch, daemon=True).start()
        seen.wait(timeout=300)
    try:
        p.wait(timeout=after)
        return "finished before the signal", p.returncode
    except subprocess.TimeoutExpired:
        pass
    os.killpg(p.pid, sig)
    try:
        rc = p.wait(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        rc = p.wait()
        return "did not stop within 120 s (killed)", rc
    if _group_alive(p.pid):
        time.sleep(2.0)  # a child may still be writing after make left (SIGINT, SIGTERM)
    return "interrupted", rc


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


def check(out: Path, trials: int, reference: dict | None) -> list[str]:
    """The loop's problems, [] if complete and consistent (see the module docstring)."""
    problems = []
    try:
        summary = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError) as exc:
        return [f"summary.json unreadable: {exc}"]
    rows = {r["trial"]: r for r in summary["trials"]}
    if sorted(rows) != list(range(1, trials + 1)):
        problems.append(f"summary lists trials {sorted(rows)}")
    if summary.get("incomplete"):
        problems.append(f"summary lists incomplete trials {summary['incomplete']}")
    for k in range(1, trials + 1):
        d = out / f"trial_{k}"
        try:
            plan = art.read_plan(d / "plan.h5")
            fl = art.read_flight(d / "flight.h5")
            lr = art.read_learned(d / "learned.h5")
        except Exception as exc:  # noqa: BLE001 - any failure is a finding
            problems.append(f"trial {k}: {exc}")
            continue
        if fl.status != "completed":
            problems.append(f"trial {k}: flight {fl.status} ({fl.status_reason})")
        if fl.plan_sha256 != art.sha256(d / "plan.h5"):
            problems.append(f"trial {k}: flight.h5 did not fly plan.h5")
        if lr.flight_sha256 != art.sha256(d / "flight.h5"):
            problems.append(f"trial {k}: learned.h5 was not learned from flight.h5")
        if lr.trial != k or fl.trial != k:
            problems.append(f"trial {k}: learned trial {lr.trial}, flight trial {fl.trial}")
        if bool(plan.stats.get("learned", False)) != (k > 1):
            problems.append(f"trial {k}: plan generated {'without' if k > 1 else 'with'} a disturbance")
        ab = d / "flight.aborted.h5"
        if ab.exists():
            try:
                a = art.read_flight(ab)
                if a.status != "aborted":
                    problems.append(f"trial {k}: flight.aborted.h5 is {a.status}")
            except Exception as exc:  # noqa: BLE001
                problems.append(f"trial {k}: flight.aborted.h5 unreadable: {exc}")
        if reference is not None and k in rows:
            for key in FIGURES:
                if rows[k][key] != reference[k][key]:
                    problems.append(f"trial {k}: {key} {rows[k][key]} != clean run {reference[k][key]}")
    return problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--out", type=Path, default=None, help="work folder (default: a temporary one, removed)")
    args = ap.parse_args(argv)
    rng = random.Random(args.seed)
    work = args.out or Path(tempfile.mkdtemp(prefix="interrupt_trials_"))
    work.mkdir(parents=True, exist_ok=True)
    config = reduced_config(work)
    out = work / "run"
    shutil.rmtree(out, ignore_errors=True)
    rc, clean_s, err = run_make(config, args.trials, out)
    if rc != 0:
        print(f"clean run failed (exit {rc}): {err.strip()[-400:]}")
        return 1
    reference = {r["trial"]: r for r in json.loads((out / "summary.json").read_text())["trials"]}
    problems = check(out, args.trials, None)
    print(f"clean run: {clean_s:.1f} s, RMS xy per trial (mm) "
          + ", ".join(f"{reference[k]['rms_xy_mm']:.3f}" for k in sorted(reference))
          + ("" if not problems else f"; PROBLEMS: {problems}"))
    clean_failed = bool(problems)
    failed = 0
    names = list(SIGNALS)
    for i in range(1, args.rounds + 1):
        first = rng.randint(1, args.trials)
        for k in range(first, args.trials + 1):
            shutil.rmtree(out / f"trial_{k}", ignore_errors=True)
        if first == 1:
            shutil.rmtree(out, ignore_errors=True)
        redo = clean_s * (args.trials - first + 1) / args.trials
        in_flight = i % 2 == 0  # every other round: during a flight (python start-up included)
        after = rng.uniform(0.0, 0.3) if in_flight else rng.uniform(0.5, max(1.0, redo))
        sig_name = names[(i - 1) % len(names)] if args.rounds >= len(names) else rng.choice(names)
        t_round = time.time()
        what, rc_int = interrupt(config, args.trials, out, after, SIGNALS[sig_name], in_flight)
        aborted = sorted(p.parent.name for p in out.glob("trial_*/flight.aborted.h5")
                         if p.stat().st_mtime >= t_round)
        temps = sorted(p.name for p in out.glob("trial_*/.*.tmp"))
        rc, rerun_s, err = run_make(config, args.trials, out)
        problems = ([f"rerun exit {rc}: {err.strip()[-300:]}"] if rc != 0 else []) + check(out, args.trials, reference)
        failed += bool(problems)
        when = f"{after:4.2f} s into a flight" if in_flight else f"after {after:5.1f} s"
        print(f"round {i:2d}: removed trial_{first}.., {sig_name:7s} {when}: {what} (make exit "
              f"{rc_int}); aborted logs written: {aborted or 'none'}; temporary files left: {len(temps)}; "
              f"rerun {rerun_s:5.1f} s: " + ("complete and consistent" if not problems else f"PROBLEMS: {problems}"))
    print(f"{args.rounds - failed} of {args.rounds} rounds complete and consistent after the rerun"
          + (f"; {failed} failed" if failed else "") + ("; the clean run had problems" if clean_failed else ""))
    if args.out is None:
        shutil.rmtree(work, ignore_errors=True)
    return 1 if failed or clean_failed else 0


if __name__ == "__main__":
    sys.exit(main())
