r"""Scaling benchmark: GFDG solve time against the basis size s, dmpc against its horizon N.

``lmpc bench --scaling`` (``--quick``: :data:`QUICK`, a smaller run). One run
(:func:`scaling_bench`) on one recorded closed-loop state trajectory: the paper's
circle (``configs/circle.yaml``, shipped with the package as :data:`DEFAULT_CONFIG`) flown by pmpc (s = 5, GFDG) on the
simulated vehicle with its default disturbances and the given seed. Every
solver configuration then solves its own problem along that same sequence of
state estimates, in order, warm started as in flight (the Tracker's shifted
dual for GFDG; OSQP's previous solution, shifted by one step in the direct
path), so all timings see the same states and the same saturation episodes.

- pmpc / GFDG, for each s: a plan generated with that s (same config
  otherwise), a :class:`lmpc_cli.track.Tracker`, all K steps replayed ``reps``
  times; per step the fastest of the replays (removes other processes' noise
  on a shared machine), then median and p99 over the steps.
- dmpc, for each horizon N: :class:`lmpc_cli.controllers.dmpc.DMPC` through cvxpy +
  OSQP and OSQP directly, on the first ``dmpc_steps`` steps (default 425: the
  1 s hover lead-in with its disturbance transient and 3.25 s of the circle),
  once; GFDG's median and p99 over the same steps are reported beside its
  figures over the whole flight.

The growth rate is the least-squares slope of log(median time) against
log(s) (GFDG), log(N) (dmpc), and against log(decision variables) for both.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .. import __version__
from ..config import load_config, write_config_variant
from ..controllers import decision_variables
from ..controllers.dmpc import DMPC
from ..errors import ConfigError, LmpcError
from ..flight import FlyOptions
from ..fly import fly
from ..generate import generate
from ..metrics import median_p99, tracking_errors
from ..track import Tracker

Progress = Callable[[int, int], None] | None

#: the paper's experiment: ``configs/circle.yaml`` and its vehicle file, package data of
#: ``lmpc_cli.benchmarks`` (links to configs/ in the repository, copies in a wheel)
DEFAULT_CONFIG = Path(__file__).with_name("circle.yaml")
DEFAULT_HORIZONS = (25, 50, 75, 100, 125, 150, 200)

#: ``lmpc bench --scaling --quick``: two basis sizes, two short horizons, one replay, 30 dmpc steps
QUICK = {"s_values": (4, 5), "horizons": (10, 20), "reps": 1, "dmpc_steps": 30}


def _slope(x: Sequence[float], y: Sequence[float]) -> float:
    """Least-squares slope of log y against log x (NaN with fewer than two points)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    if np.count_nonzero(ok) < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def _replay(controller: Any, X: np.ndarray, steps: int, reps: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Per-step fastest wall time over ``reps`` in-order replays; iterations; non-converged count."""
    perf = time.perf_counter
    best = np.full(steps, np.inf)
    iters = np.zeros(steps, dtype=np.int64)
    nonconv = 0
    for _ in range(reps):
        controller.reset()
        nonconv = 0
        for k in range(steps):
            t0 = perf()
            res = controller.step(k, X[k])
            dt = perf() - t0
            if dt < best[k]:
                best[k] = dt
            iters[k] = res.iterations
            nonconv += not res.converged
    return best, iters, nonconv


def scaling_bench(s_values: Sequence[int] = range(3, 11), horizons: Sequence[int] = DEFAULT_HORIZONS,
                  seed: int = 0, progress: Progress = None, config: str | Path = DEFAULT_CONFIG,
                  reps: int = 3, dmpc_steps: int | None = 425,
                  dmpc_backends: Sequence[str] = ("cvxpy", "osqp")) -> dict:
    """Solve time of GFDG as s grows and of dmpc as its horizon grows (module docstring).

    Parameters
    ----------
    s_values : basis sizes for the GFDG part (each needs a generated plan)
    horizons : dmpc horizons N, steps
    seed : seed of the recording flight's plant noise
    progress : optional callable(done, total), one call per configuration timed
    config : the experiment config (default: the paper's circle)
    reps : in-order replays per GFDG configuration (the fastest per step is kept)
    dmpc_steps : steps of the trajectory replayed for dmpc (None: all)
    dmpc_backends : ``"cvxpy"`` and/or ``"osqp"`` (see :class:`lmpc_cli.controllers.dmpc.DMPC`)

    Returns
    -------
    dict with ``gfdg`` (rows per s), ``dmpc`` (rows per backend and N), the
    fitted slopes, and the recording flight's facts; all times in us.
    """
    s_values = [int(s) for s in s_values]
    horizons = [int(N) for N in horizons]
    if not s_values and not horizons:
        raise ConfigError("scaling_bench: nothing to time (no s values and no horizons)")
    if any(s < 1 for s in s_values) or any(N < 1 for N in horizons):
        raise ConfigError("scaling_bench: s values and horizons must be positive")
    if reps < 1:
        raise ConfigError(f"scaling_bench: reps must be >= 1, got {reps}")
    for b in dmpc_backends:
        if b not in ("cvxpy", "osqp"):
            raise ConfigError(f"scaling_bench: dmpc backend must be 'cvxpy' or 'osqp', got {b!r}")
    t_start = time.perf_counter()
    cfg = load_config(config)
    total = len(s_values) + len(horizons) * len(dmpc_backends) + 1
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    # the recording flight: pmpc with the config's own basis
    plan0 = generate(cfg)
    fl = fly(plan0, "0" * 64, cfg, FlyOptions(seed=seed))
    if fl.status != "completed":
        raise LmpcError(f"scaling_bench: the recording flight was {fl.status} ({fl.status_reason})")
    X = fl.x
    K = X.shape[0]
    err = tracking_errors(fl, plan0)
    m = plan0.model
    rng = m.u_max - m.u_min
    at_box = np.any((fl.u <= m.u_min + 1e-6 * rng) | (fl.u >= m.u_max - 1e-6 * rng), axis=1)
    rec = {"config": str(config), "seed": seed, "steps": K, "s": plan0.s,
           "rms_des_mm": 1e3 * err.get("rms_des_m", np.nan), "steps_at_box_pct": 100.0 * float(np.mean(at_box))}
    tick()

    c = cfg.controller
    gfdg_rows = []
    with tempfile.TemporaryDirectory(prefix="lmpc_scaling_") as tmp:
        for s in s_values:
            if s == plan0.s:
                plan = plan0
            else:
                pth = write_config_variant(config, Path(tmp) / f"s{s}.yaml", basis={"s": s})
                plan = generate(load_config(pth))
            tr = Tracker(plan, c.Q, c.R, solver="gfdg", tol=c.tol, max_iter=c.max_iter)
            tr.step(0, X[0])  # load the compiled kernel outside the timing
            best, iters, nonconv = _replay(tr, X, K, reps)
            sz = decision_variables(tr)
            win = best[:K if dmpc_steps is None else min(int(dmpc_steps), K)]
            median, p99 = median_p99(best)
            median_win, p99_win = median_p99(win)
            gfdg_rows.append({"s": s, **sz, "median_us": 1e6 * median,
                              "median_window_us": 1e6 * median_win,
                              "p99_window_us": 1e6 * p99_win,
                              "p99_us": 1e6 * p99,
                              "max_us": 1e6 * float(np.max(best)),
                              "iterations_median": float(np.median(iters)), "iterations_max": int(np.max(iters)),
                              "nonconverged": int(nonconv)})
            tick()

    steps = K if dmpc_steps is None else min(int(dmpc_steps), K)
    dmpc_rows = []
    for backend in dmpc_backends:
        for N in horizons:
            d = DMPC(plan0, c.Q, c.R, horizon=N, backend=backend)
            t, iters, nonconv = _replay(d, X, steps, 1)
            it_ok = iters[iters > 0]
            median, p99 = median_p99(t)
            dmpc_rows.append({"backend": backend, "N": N, **decision_variables(d),
                              "median_us": 1e6 * median, "p99_us": 1e6 * p99,
                              "max_us": 1e6 * float(np.max(t)),
                              "iterations_median": float(np.median(it_ok)) if it_ok.size else 0.0,
                              "iterations_max": int(np.max(iters)), "nonconverged": int(nonconv)})
            tick()

    slopes: dict[str, float] = {}
    if gfdg_rows:
        slopes["gfdg_median_vs_s"] = _slope([r["s"] for r in gfdg_rows], [r["median_us"] for r in gfdg_rows])
        slopes["gfdg_p99_vs_s"] = _slope([r["s"] for r in gfdg_rows], [r["p99_us"] for r in gfdg_rows])
        slopes["gfdg_median_vs_variables"] = _slope([r["variables"] for r in gfdg_rows],
                                                    [r["median_us"] for r in gfdg_rows])
    for backend in dmpc_backends:
        rows = [r for r in dmpc_rows if r["backend"] == backend]
        if rows:
            slopes[f"dmpc_{backend}_median_vs_N"] = _slope([r["N"] for r in rows], [r["median_us"] for r in rows])
            slopes[f"dmpc_{backend}_p99_vs_N"] = _slope([r["N"] for r in rows], [r["p99_us"] for r in rows])
            slopes[f"dmpc_{backend}_median_vs_variables"] = _slope([r["variables"] for r in rows],
                                                                   [r["median_us"] for r in rows])
    return {"recording": rec, "reps": reps, "dmpc_steps": steps, "gfdg": gfdg_rows, "dmpc": dmpc_rows,
            "slopes": slopes, "wall_s": time.perf_counter() - t_start,
            "lmpc_version": __version__}


def format_scaling(result: dict) -> str:
    """The tables and fitted slopes of :func:`scaling_bench` as markdown."""
    rec = result["recording"]
    lines = ["# Scaling benchmark", "",
             f"State sequence: {rec['config']}, pmpc (s = {rec['s']}) on the simulated vehicle, seed {rec['seed']}, "
             f"{rec['steps']} steps, RMS xy error {rec['rms_des_mm']:.2f} mm, an input on the box in "
             f"{rec['steps_at_box_pct']:.1f} % of the steps.", ""]
    if result["gfdg"]:
        lines += [f"## pmpc, GFDG, against s (all {rec['steps']} steps, fastest of {result['reps']} replays per step)",
                  "", f"| s | variables | equalities | bounds | median (us) | p99 (us) | max (us) "
                  f"| median, first {result['dmpc_steps']} steps (us) | p99, first {result['dmpc_steps']} steps (us) "
                  "| iterations median | iterations max | non-converged |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in result["gfdg"]:
            lines.append(f"| {r['s']} | {r['variables']} | {r['equalities']} | {r['inequalities']} "
                         f"| {r['median_us']:.1f} | {r['p99_us']:.1f} | {r['max_us']:.1f} "
                         f"| {r['median_window_us']:.1f} | {r['p99_window_us']:.1f} "
                         f"| {r['iterations_median']:.0f} | {r['iterations_max']} | {r['nonconverged']} |")
        lines.append("")
    if result["dmpc"]:
        lines += [f"## dmpc against the horizon N (first {result['dmpc_steps']} steps, one pass)", "",
                  "| backend | N | variables | equalities | bounds | median (us) | p99 (us) | max (us) "
                  "| OSQP iterations median | max | non-converged |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in result["dmpc"]:
            lines.append(f"| {r['backend']} | {r['N']} | {r['variables']} | {r['equalities']} | {r['inequalities']} "
                         f"| {r['median_us']:.0f} | {r['p99_us']:.0f} | {r['max_us']:.0f} "
                         f"| {r['iterations_median']:.0f} | {r['iterations_max']} | {r['nonconverged']} |")
        lines.append("")
    if result["slopes"]:
        lines += ["## Fitted growth (slope of log time against log size)", ""]
        lines += [f"- {k}: {v:.2f}" for k, v in result["slopes"].items()]
        lines.append("")
    lines.append(f"Wall time of the benchmark: {result['wall_s']:.0f} s.")
    return "\n".join(lines) + "\n"


def plot_scaling(result: dict, path: str | Path) -> Path:
    """Log-log figure of median and p99 solve time against decision variables (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 4.0), constrained_layout=True)
    g = result["gfdg"]
    if g:
        v = [r["variables"] for r in g]
        ax.loglog(v, [r["median_us"] for r in g], "o-", color="C0", label="pmpc GFDG median (s = %d..%d)"
                  % (g[0]["s"], g[-1]["s"]))
        ax.loglog(v, [r["p99_us"] for r in g], "o--", color="C0", alpha=0.5, label="pmpc GFDG p99")
    for i, backend in enumerate(sorted({r["backend"] for r in result["dmpc"]})):
        rows = [r for r in result["dmpc"] if r["backend"] == backend]
        v = [r["variables"] for r in rows]
        col = f"C{i + 1}"
        ax.loglog(v, [r["median_us"] for r in rows], "s-", color=col,
                  label=f"dmpc {backend} median (N = {rows[0]['N']}..{rows[-1]['N']})")
        ax.loglog(v, [r["p99_us"] for r in rows], "s--", color=col, alpha=0.5, label=f"dmpc {backend} p99")
    ax.axhline(1e4, color="0.5", lw=0.8, ls=":")
    ax.text(ax.get_xlim()[0] * 1.1, 1.1e4, "Ts = 10 ms", color="0.4", fontsize=8)
    ax.set_xlabel("decision variables per solve")
    ax.set_ylabel("solve time (us)")
    ax.legend(fontsize=7, loc="upper left")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return path
