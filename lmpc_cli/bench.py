r"""The benchmark behind ``lmpc bench``: GFDG against the reference solvers.

Two scenarios on the same problem (28) (s, lambda, Q, R; default the Flying
Platform's hover model and the tuning of Section VI-C):

* ``closed_loop``: regulation of the linear model (29), discretized exactly
  with a zero-order hold at 100 Hz (``expm`` of the augmented matrix), from
  ``n_closed`` random initial offsets of mixed size (about half of them
  saturate the inputs at first), for ``duration`` s each. GFDG's input
  drives the loop and its states are recorded; each other solver then
  replays the same sequence of stage data in its own pass (no solver runs
  in the caches of another), warm-started its own way (GFDG: the previous
  dual through :meth:`shift_warm`, default ``keep``; DAQP: its own working
  set; cvxpy/Clarabel: none). cvxpy is timed on every ``cvxpy_every``-th
  step only, as it is slow. GFDG's three warm-start modes are compared on
  the first ``warm_modes`` runs.
* ``cold``: ``n_cold`` cold solves from random states, most of them
  saturating; cvxpy on the first ``cvxpy_cold`` only.

Every solve is timed with ``time.perf_counter_ns`` around ``solve``. States
whose first problem is infeasible (no input within the box meets (6)-(7))
are redrawn. Timing depends on the machine and its load: see ``machine``.
"""

from __future__ import annotations

import os
import platform
import time
from typing import Any, Callable, Sequence

import numpy as np

from . import problem
from .config import online_s_default
from .errors import ConfigError
from .metrics import median_p99
from .models import LinearModel, discretize
from .solvers import SOLVERS, make_solver
from .vehicles.flying_platform import PAPER_Q, PAPER_R
from .vehicles.flying_platform.params import default_model

#: Section VI-C tuning
Q_PAPER = np.diag(PAPER_Q).astype(float)  # Section VI-C
R_PAPER = np.diag(PAPER_R)

#: typical offset of each Flying Platform state (m, m/s, rad, rad/s) for the random draws
_STATE_SCALE = np.array([1.0, 1, 1, 1, 1, 1, 0.3, 0.3, 0.3, 1, 1, 1])


def _stats(ns: Sequence[int]) -> dict[str, Any]:
    a = np.asarray(ns, dtype=float) * 1e-9
    if a.size == 0:
        return {"median_s": float("nan"), "p99_s": float("nan"), "max_s": float("nan"), "n": 0}
    median, p99 = median_p99(a)
    return {"median_s": median, "p99_s": p99, "max_s": float(np.max(a)), "n": int(a.size)}


def _iter_stats(its: Sequence[int]) -> dict[str, float]:
    a = np.asarray(its, dtype=float)
    if a.size == 0:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _machine(solvers: dict) -> dict[str, Any]:
    info: dict[str, Any] = {"python": platform.python_version(), "numpy": np.__version__,
                            "platform": platform.platform(), "processor": platform.processor()}
    try:
        with open("/proc/cpuinfo") as fh:
            names = [ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")]
        info["cpu"] = names[0] if names else ""
        info["cores"] = len(names)
    except OSError:
        pass
    try:
        info["load_average"] = list(os.getloadavg())
    except (OSError, AttributeError):
        pass
    for mod in ("scipy", "cvxpy", "numba", "daqp"):
        try:
            info[mod] = __import__(mod).__version__
        except (ImportError, AttributeError):
            info[mod] = None
    if "gfdg" in solvers:
        info["gfdg_backend"] = solvers["gfdg"].backend
    return info


def _draw_states(rng: np.random.Generator, k: int, qp, feasible: Callable) -> list[np.ndarray]:
    """k random offsets of mixed size, log-uniform over two decades, feasible ones only."""
    out: list[np.ndarray] = []
    n = qp.n
    scale = _STATE_SCALE if n == 12 else np.ones(n)
    tries = 0
    while len(out) < k:
        tries += 1
        if tries > 50 * k + 100:
            raise ConfigError("bench: could not draw feasible initial states for this model")
        x0 = 10.0 ** rng.uniform(-1.7, 0.3) * scale * rng.standard_normal(n)
        if feasible(x0):
            out.append(x0)
    return out


def config_setup(cfg) -> dict[str, Any]:
    """:func:`run_bench`'s problem from an experiment config (``lmpc bench --config``): its model,
    the online problem of its controller section (s, constraint instants, Q, R, Ts, tolerance)
    and its basis's lambda."""
    c = cfg.controller
    return {"model": cfg.model, "s": c.s, "lam": cfg.basis.lam, "t_constraints": c.t_constraints,
            "Q": c.Q, "R": c.R, "Ts": c.Ts, "tol": c.tol}


def run_bench(model: LinearModel | None = None, *, s: int | None = None, lam: float = 5.0,
              t_constraints: Any = "gauss-radau",
              Q: np.ndarray | None = None, R: np.ndarray | None = None, n_closed: int = 100,
              duration: float = 2.0, n_cold: int = 1000,
              solvers: Sequence[str] = ("gfdg", "gfdg_plain", "cvxpy", "daqp"), seed: int = 0,
              progress: Callable[[int, int], None] | None = None, Ts: float = 0.01,
              cvxpy_every: int = 10, cvxpy_cold: int = 200, tol: float = 1e-6,
              warm_modes: int = 20) -> dict[str, Any]:
    """Time the solvers on closed-loop regulation and on cold solves.

    Parameters
    ----------
    model : linear model (default: the Flying Platform,
        :func:`lmpc_cli.vehicles.flying_platform.params.default_model`)
    s, lam : online basis size (default: the config default for the paper's plan,
        :func:`lmpc_cli.config.online_s_default` of 5, i.e. 12) and decay lambda (1/s)
    t_constraints : the online constraint instants (default Gauss-Radau, the config default)
    Q, R : weights of (28) (default: Section VI-C; R must match the model's m)
    n_closed : number of closed-loop runs, each ``duration`` s at 1/Ts Hz
    n_cold : number of cold solves
    solvers : names among ``gfdg``, ``gfdg_plain`` (GFDG without its active-set
        finish), ``cvxpy``, ``daqp``; daqp is skipped with a note when not installed
    seed : seed of the random initial states
    progress : optional ``callable(done, total)``
    Ts : sampling time, s
    cvxpy_every, cvxpy_cold : cvxpy is timed on every cvxpy_every-th closed-loop
        step and on the first cvxpy_cold cold solves
    tol : solver tolerance
    warm_modes : closed-loop runs (of the first ones) repeated with GFDG's
        warm start ``shift``, ``keep`` and ``zero`` (0 to skip)

    Returns
    -------
    dict with ``closed_loop`` and ``cold`` (per solver: median_s, p99_s, max_s,
    n, iterations, status counts), ``ratios``, ``accuracy``, ``warm_modes``,
    ``setup`` and ``machine``. Times in s.
    """
    if model is None:
        model = default_model()
    Q = Q_PAPER if Q is None else np.asarray(Q, dtype=float)
    R = R_PAPER if R is None else np.asarray(R, dtype=float)
    for nm in solvers:
        if nm not in SOLVERS + ("gfdg_plain",):
            raise ConfigError(f"bench: unknown solver {nm!r}; choose among {', '.join(SOLVERS)}")
    s = online_s_default(5) if s is None else s
    b = problem.make_basis(s, lam, t_constraints)
    qp = problem.build(model, b, Q, R)
    notes: list[str] = []
    sol: dict[str, Any] = {}
    for nm in solvers:
        try:
            if nm == "gfdg_plain":  # GFDG alone: momentum and adaptive restart, no active-set finish
                sol[nm] = make_solver("gfdg", qp, tol=tol, max_active_set=0, max_iter=50000)
                continue
            sol[nm] = make_solver(nm, qp, tol=tol)
        except ConfigError as exc:
            if nm == "gfdg":
                raise
            notes.append(f"{nm} skipped: {exc}")
    if "gfdg" not in sol:
        raise ConfigError("bench: the gfdg solver is required (it drives the closed loop)")
    gf = sol["gfdg"]
    rng = np.random.default_rng(seed)
    steps = int(round(duration / Ts))
    # warm-up: numba compilation / cache load and cvxpy's first canonicalization
    d0 = problem.stage_data(qp, 0.01 * np.ones(qp.n))
    for nm, sv in sol.items():
        sv.solve(d0)
    total = n_closed + n_cold
    done = 0

    def feasible(x0: np.ndarray) -> bool:
        return gf.solve(problem.stage_data(qp, x0)).status == "optimal"

    Ad, Bd, _ = discretize(model.A, model.B, model.G, Ts)
    x0s = _draw_states(rng, n_closed, qp, feasible)
    xc = _draw_states(rng, n_cold, qp, feasible)
    perf = time.perf_counter_ns

    def closed_loop(sv, x_init, every=1, record=None):
        """One run driven by sv's input, or replaying the states ``record``."""
        ts, its, sts = [], [], []
        x, wst = x_init.copy(), None
        xs = []
        for k in range(steps):
            if record is not None:
                x = record[k]
            d = problem.stage_data(qp, x)
            if k % every == 0 or record is None:
                t0 = perf()
                rr = sv.solve(d, warm=wst)
                t1 = perf()
                wst = sv.shift_warm(rr.dual, Ts)
                ts.append(t1 - t0)
                its.append(rr.iterations)
                sts.append((rr.status, d, rr))
            if record is None:
                xs.append(x)
                x = Ad @ x + Bd @ rr.u0
        return ts, its, sts, xs

    # (a) closed loop: GFDG drives and records the states; the others replay them,
    # each in its own pass (so that no solver runs with the caches of another)
    cl_t: dict[str, list[int]] = {nm: [] for nm in sol}
    cl_it: dict[str, list[int]] = {nm: [] for nm in sol}
    cl_st: dict[str, dict[str, int]] = {nm: {} for nm in sol}
    acc_cl: list[float] = []
    sat_steps = 0
    sat_first = 0
    for x_init in x0s:
        runs = {}
        ts, its, sts, xs = closed_loop(gf, x_init)
        runs["gfdg"] = (ts, its, sts)
        for nm, sv in sol.items():
            if nm != "gfdg":
                every = cvxpy_every if nm == "cvxpy" else 1
                runs[nm] = closed_loop(sv, x_init, every=every, record=xs)[:3]
        for nm, (ts, its, sts) in runs.items():
            cl_t[nm] += ts
            cl_it[nm] += its
            for st, _, _ in sts:
                cl_st[nm][st] = cl_st[nm].get(st, 0) + 1
        for k, (_, d, g) in enumerate(runs["gfdg"][2]):
            w = qp.F @ (g.eta_u - d.eta_u_ref)
            sat = bool(np.any(w <= d.lb + 1e-9) or np.any(w >= d.ub - 1e-9))
            sat_steps += sat
            sat_first += sat and k == 0
        if "cvxpy" in runs:
            for j, (st, d, rc) in enumerate(runs["cvxpy"][2]):
                g = runs["gfdg"][2][j * cvxpy_every][2]
                if st == "optimal":
                    c_ref = problem.cost(qp, rc.eta_x, rc.eta_u, d)
                    acc_cl.append(abs(problem.cost(qp, g.eta_x, g.eta_u, d) - c_ref)
                                  / max(abs(c_ref), 1e-300))
        done += 1
        if progress is not None:
            progress(done, total)
    # GFDG warm-start variants, measured on the first runs
    wm: dict[str, Any] = {}
    if warm_modes > 0 and n_closed > 0:
        for mode in ("shift", "keep", "zero"):
            sv = make_solver("gfdg", qp, tol=tol, warm=mode)
            ts, its = [], []
            for x_init in x0s[:warm_modes]:
                a, b_, _, _ = closed_loop(sv, x_init)
                ts += a
                its += b_
            wm[mode] = {**_stats(ts), "iterations": _iter_stats(its)}
    # (b) cold solves, each solver in its own pass over the same states
    co_t: dict[str, list[int]] = {nm: [] for nm in sol}
    co_it: dict[str, list[int]] = {nm: [] for nm in sol}
    co_st: dict[str, dict[str, int]] = {nm: {} for nm in sol}
    datas = [problem.stage_data(qp, x0) for x0 in xc]
    results: dict[str, list] = {}
    for nm, sv in sol.items():
        lim = min(cvxpy_cold, n_cold) if nm == "cvxpy" else n_cold
        results[nm] = []
        for i in range(lim):
            t0 = perf()
            rr = sv.solve(datas[i])
            t1 = perf()
            co_t[nm].append(t1 - t0)
            co_it[nm].append(rr.iterations)
            co_st[nm][rr.status] = co_st[nm].get(rr.status, 0) + 1
            results[nm].append(rr)
            if nm == "gfdg":
                done += 1
                if progress is not None and (done % 50 == 0 or done == total):
                    progress(done, total)
    n_sat = []
    for d, g in zip(datas, results["gfdg"]):
        w = qp.F @ (g.eta_u - d.eta_u_ref)
        n_sat.append(int(np.sum(w <= d.lb + 1e-9) + np.sum(w >= d.ub - 1e-9)))
    acc_co: list[float] = []
    for d, g, rc in zip(datas, results["gfdg"], results.get("cvxpy", [])):
        if rc.status == "optimal":
            c_ref = problem.cost(qp, rc.eta_x, rc.eta_u, d)
            acc_co.append(abs(problem.cost(qp, g.eta_x, g.eta_u, d) - c_ref) / max(abs(c_ref), 1e-300))
    if progress is not None and done < total:
        progress(total, total)

    def block(t, it, st):
        return {nm: {**_stats(t[nm]), "iterations": _iter_stats(it[nm]), "status": st[nm]}
                for nm in sol}

    cl, co = block(cl_t, cl_it, cl_st), block(co_t, co_it, co_st)
    ratios: dict[str, Any] = {}
    for scen, blk in (("closed_loop", cl), ("cold", co)):
        rs = {}
        for ref in ("cvxpy", "daqp"):
            if ref in blk and blk["gfdg"]["n"] and blk[ref]["n"]:
                rs[f"{ref}_over_gfdg_median"] = blk[ref]["median_s"] / blk["gfdg"]["median_s"]
                rs[f"{ref}_over_gfdg_p99"] = blk[ref]["p99_s"] / blk["gfdg"]["p99_s"]
        ratios[scen] = rs
    n_steps = n_closed * steps
    return {
        "closed_loop": cl,
        "cold": co,
        "ratios": ratios,
        "accuracy": {"closed_loop_max_rel_cost_diff_vs_cvxpy": max(acc_cl) if acc_cl else None,
                     "cold_max_rel_cost_diff_vs_cvxpy": max(acc_co) if acc_co else None},
        "warm_modes": wm,
        "setup": {"model": model.name, "n": qp.n, "m": qp.m, "s": s, "t_constraints": b.rule, "lambda": lam,
                  "Ts": Ts,
                  "rate_hz": 1.0 / Ts, "n_closed": n_closed, "duration_s": duration,
                  "closed_loop_steps": n_steps, "n_cold": n_cold, "tol": tol, "seed": seed,
                  "cvxpy_every": cvxpy_every, "cvxpy_cold": min(cvxpy_cold, n_cold),
                  "closed_loop_saturated_step_fraction": sat_steps / max(n_steps, 1),
                  "closed_loop_saturated_first_step_fraction": sat_first / max(n_closed, 1),
                  "cold_saturated_fraction": float(np.mean(np.asarray(n_sat) > 0)) if n_sat else 0.0,
                  "cold_active_bounds_median": float(np.median(n_sat)) if n_sat else 0.0,
                  "cold_active_bounds_max": int(max(n_sat)) if n_sat else 0,
                  "notes": notes},
        "machine": _machine(sol),
    }


def format_bench(result: dict[str, Any]) -> str:
    """A human-readable table of :func:`run_bench`'s result (times in microseconds)."""
    su = result["setup"]
    lines = [f"lmpc bench: {su['model']} (n={su['n']}, m={su['m']}), s={su['s']} "
             f"({su.get('t_constraints', 'gauss-laguerre')} instants), "
             f"lambda={su['lambda']:g} 1/s, tol={su['tol']:g}, seed={su['seed']}"]
    mc = result.get("machine", {})
    lines.append(f"machine: {mc.get('cpu', '?')} x{mc.get('cores', '?')}, python {mc.get('python')}, "
                 f"numba {mc.get('numba')}, gfdg backend {mc.get('gfdg_backend')}, "
                 f"load {', '.join(f'{v:.2f}' for v in mc.get('load_average', []))}")
    scen_txt = {
        "closed_loop": (f"closed loop: {su['n_closed']} runs x {su['duration_s']:g} s at "
                        f"{su['rate_hz']:g} Hz, warm-started; saturated steps "
                        f"{100 * su['closed_loop_saturated_step_fraction']:.1f}% "
                        f"(first step {100 * su['closed_loop_saturated_first_step_fraction']:.0f}%); "
                        f"cvxpy on every {su['cvxpy_every']}th step"),
        "cold": (f"cold: {su['n_cold']} solves, saturating "
                 f"{100 * su['cold_saturated_fraction']:.0f}% (active bounds median "
                 f"{su['cold_active_bounds_median']:g}, max {su['cold_active_bounds_max']}); "
                 f"cvxpy on the first {su['cvxpy_cold']}"),
    }
    for scen in ("closed_loop", "cold"):
        lines.append("")
        lines.append(scen_txt[scen])
        lines.append(f"  {'solver':<8}{'n':>7}{'median us':>12}{'p99 us':>11}{'max us':>11}"
                     f"{'iter med':>10}{'iter p99':>10}{'iter max':>10}  status")
        for nm, r in result[scen].items():
            it = r["iterations"]
            st = ", ".join(f"{k} {v}" for k, v in sorted(r["status"].items()))
            lines.append(f"  {nm:<8}{r['n']:>7}{1e6 * r['median_s']:>12.1f}{1e6 * r['p99_s']:>11.1f}"
                         f"{1e6 * r['max_s']:>11.1f}{it['median']:>10.0f}{it['p99']:>10.0f}"
                         f"{it['max']:>10.0f}  {st}")
        rs = result["ratios"].get(scen, {})
        if rs:
            lines.append("  ratios: " + ", ".join(f"{k.replace('_over_gfdg', '/gfdg')} {v:.1f}x"
                                                 for k, v in rs.items()))
    wm = result.get("warm_modes") or {}
    if wm:
        lines.append("")
        lines.append("gfdg warm start after the shift of eq. (27) (closed loop, first runs):")
        for mode, r in wm.items():
            lines.append(f"  {mode:<6} median {1e6 * r['median_s']:8.1f} us  p99 {1e6 * r['p99_s']:8.1f} us"
                         f"  iterations median {r['iterations']['median']:.0f}, p99 {r['iterations']['p99']:.0f}")
    acc = result.get("accuracy", {})
    lines.append("")
    lines.append("accuracy: max relative cost difference gfdg vs cvxpy: closed loop "
                 f"{_fmt(acc.get('closed_loop_max_rel_cost_diff_vs_cvxpy'))}, cold "
                 f"{_fmt(acc.get('cold_max_rel_cost_diff_vs_cvxpy'))}")
    for note in su.get("notes", []):
        lines.append(f"note: {note}")
    return "\n".join(lines)


def _fmt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.1e}"
