"""Generation time (Section III) against the trajectory's duration.

Generates the plan of ``configs/circle.yaml`` with its trajectory section
replaced by the same 20 cm circle flown for longer (several revolutions of
the 6 s period, the config's lead-in and lead-out kept), for total durations
of 30, 60, 120, 240 and 600 s, in one process, one after another. Prints the
generation time, the number of intervals, intervals per second and the
log-log slope of time against duration (1 = linear growth). Run:

    .venv/bin/python benchmarks/generation_time.py [--durations 30 60 120 240 600] [--json]

Targets (issue 16): a slope of at most 1 and at least 500 intervals per second.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from lmpc_cli.config import load_config, write_config_variant
from lmpc_cli.generate import generate

ROOT = Path(__file__).resolve().parents[1]
LEAD_IN, LEAD_OUT, PERIOD = 1.0, 1.5, 6.0


def circle_of_duration(base: Path, duration: float, folder: Path) -> Path:
    """A copy of ``base`` whose circle lasts ``duration`` s in total (leads included)."""
    revolutions = (duration - LEAD_IN - LEAD_OUT) / PERIOD
    section = {"kind": "circle", "diameter": 0.2, "period": PERIOD, "revolutions": revolutions,
               "direction": "ccw", "lead_in": LEAD_IN, "lead_out": LEAD_OUT}
    return write_config_variant(base, folder / f"circle_{duration:g}s.yaml", trajectory=section)


def measure(base: Path, durations: list[float]) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="lmpc-gen-bench-") as tmp:
        for d in durations:
            cfg = load_config(circle_of_duration(base, d, Path(tmp)))
            t0 = time.perf_counter()
            plan = generate(cfg, max_intervals=None)
            wall = time.perf_counter() - t0
            rows.append({"duration_s": d, "intervals": plan.N, "time_s": wall,
                         "intervals_per_s": plan.N / wall,
                         "dynamics_residual": float(plan.stats["dynamics_residual"])})
    return rows


def slope(rows: list[dict]) -> float:
    """Least-squares slope of log(time) against log(duration)."""
    x = np.log([r["duration_s"] for r in rows])
    y = np.log([r["time_s"] for r in rows])
    return float(np.polyfit(x, y, 1)[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "circle.yaml")
    ap.add_argument("--durations", type=float, nargs="+", default=[30, 60, 120, 240, 600])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = measure(args.config, args.durations)
    result = {"config": str(args.config), "rows": rows, "loglog_slope": slope(rows) if len(rows) > 1 else None}
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"generation time of {args.config.name}'s circle flown for longer (T = 0.05 s)")
    print("| duration (s) | intervals | time (s) | intervals/s | dynamics residual |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['duration_s']:g} | {r['intervals']} | {r['time_s']:.2f} | {r['intervals_per_s']:.0f} "
              f"| {r['dynamics_residual']:.1e} |")
    if result["loglog_slope"] is not None:
        print(f"log-log slope of time against duration: {result['loglog_slope']:.2f} (1 = linear)")


if __name__ == "__main__":
    main()
