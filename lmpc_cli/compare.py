r"""Controller comparison: the parametrized MPC against conventional baselines.

:func:`run_compare` flies one configuration's task with each controller
(:data:`lmpc_cli.controllers.NAMES`: ``pmpc``, ``dmpc``, ``dmpc-osqp``, ``lqr``) through
the trial loop of :mod:`lmpc_cli.stages`, generate -> fly -> learn -> generate
with the learned disturbance -> ..., with the same seeds for every controller
(``seed = cfg.seed * 1000 + trial``, as ``lmpc fly``: :func:`lmpc_cli.stages.flight_seed`). The learned disturbance
enters every controller's plan (40); pmpc also uses it in its online
constraint (41), dmpc in its prediction (``G_d v``), and LQR only through the
replanned feedforward ``u_ref``. Each controller learns from its own flights.

Outputs in ``out_dir``: ``<controller>/trial_<K>/{plan,flight,learned}.h5``,
``compare.json``, ``compare.md`` and ``compare_xy.png``
(:func:`lmpc_cli.plots.plot_compare`).

Box violations reported (inputs are deviations from hover, box
``[u_min, u_max]`` of the model):

- applied: of the inputs sent to the plant (every controller clips, so this
  is 0 up to rounding);
- commanded: of the controller's own first input before clipping (the LQR
  law, the dmpc solution's u_0, and pmpc's ``u(0) = (I kron tau(0))^T eta_u``,
  which the sampled constraint (8) does not bound: the first Gauss-Laguerre
  instant is t_1 = 0.026 s);
- pmpc between the instants: the largest violation of the predicted input
  ``u(t) = (I kron tau(t))^T eta_u`` over a grid of [0, 2.5] s, every step.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from . import artifacts as art
from . import basis
from .config import ExperimentConfig, load_config
from .controllers import NAMES, decision_variables, make
from .errors import ConfigError
from .flight import FlyOptions
from .fly import fly
from .metrics import box_violation, median_p99, tracking_errors
from .plots import plot_compare
from .stages import flight_seed, report_errors, run_generate, run_learn

Progress = Callable[[int, int], None] | None

#: grid for the predicted pmpc input between the constraint instants, s
T_CHECK = np.linspace(0.0, 2.5, 1001)


# ----------------------------------------------------------------------------- the recording wrapper


class Recorded:
    """A controller with the Tracker interface that records what fly.py does not log.

    Per step: the solver's own time (``solver_time``, NaN if none), the
    status, and for pmpc the input coefficients ``eta_u`` (to check the box
    between the instants afterwards, outside the timed step). ``inner`` is the
    wrapped controller; other attributes are the inner controller's.
    """

    def __init__(self, inner: Any, name: str):
        self.inner = inner
        self.name = name
        self.solver_name = getattr(inner, "solver_name", None) or name
        self.x_ref = inner.x_ref
        self.u_ref = inner.u_ref
        self.solver_time: list[float] = []
        self.status: list[str] = []
        self.eta_u: list[np.ndarray] = []

    def __getattr__(self, name: str) -> Any:  # qp, commanded, offset_free, ... of the inner controller
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def step(self, k: int, x0: np.ndarray):
        res = self.inner.step(k, x0)
        if hasattr(self.inner, "commanded"):  # pmpc: its input coefficients
            self.eta_u.append(res.eta_u)
        self.solver_time.append(getattr(res, "solver_time", float("nan")))
        self.status.append(res.status)
        return res

    def reset(self) -> None:
        self.inner.reset()
        self.solver_time.clear()
        self.status.clear()
        self.eta_u.clear()


# ----------------------------------------------------------------------------- flying a controller


def fly_controller(plan: art.Plan, plan_sha256: str, cfg: ExperimentConfig, opts, controller: Any,
                   progress: Progress = None, plant: Any = None) -> art.Flight:
    """Fly ``plan`` with ``controller`` (Tracker interface): reset it, then :func:`lmpc_cli.fly.fly`."""
    controller.reset()
    return fly(plan, plan_sha256, cfg, opts, progress=progress, plant=plant, controller=controller)


# ----------------------------------------------------------------------------- box checks


def between_instants_violation(eta_u: np.ndarray, s: int, lam: float, u_min: np.ndarray,
                               u_max: np.ndarray, t: np.ndarray = T_CHECK) -> np.ndarray:
    r"""The pmpc predicted input's largest box violation over a time grid, per step.

    .. math:: \max_{t \in grid}\ \mathrm{viol}\big((I_m\otimes\tau(t))^T\eta_u\big)

    Parameters
    ----------
    eta_u : (K, m s) absolute input coefficients of each step's solution
    t : (G,) grid, s

    Returns
    -------
    (K,) violations, input units.
    """
    eta_u = np.atleast_2d(eta_u)
    K = eta_u.shape[0]
    m = eta_u.shape[1] // s
    taus = basis.tau(t, s, lam)  # (G, s)
    out = np.zeros(K)
    for a in range(0, K, 100):
        E = eta_u[a:a + 100].reshape(-1, m, s)
        u = np.einsum("kms,gs->kgm", E, taus)  # (k, G, m)
        out[a:a + 100] = np.max(box_violation(u, u_min, u_max), axis=1)
    return out


def flight_stats(fl: art.Flight, plan: art.Plan, rec: Recorded | None = None) -> dict:
    """Errors, timing and box figures of one flight (units: mm, us, input units)."""
    m = plan.model
    out: dict[str, Any] = {"trial": int(fl.trial), "status": fl.status, "status_reason": fl.status_reason,
                           "steps": int(fl.t.size), "nonconverged": fl.n_nonconverged}
    if fl.t.size == 0:
        return out
    err = tracking_errors(fl, plan) if {"x", "y"} <= set(m.state_names) else {}
    out["rms_des_mm"] = 1e3 * err.get("rms_des_m", np.nan)
    out["max_des_mm"] = 1e3 * err.get("max_des_m", np.nan)
    out["rms_ref_mm"] = 1e3 * err.get("rms_ref_m", np.nan)
    out["errors"] = report_errors(fl, plan)  # per specified state, in its display unit
    solve_median, solve_p99 = median_p99(fl.solve_s)
    out["solve_median_us"] = 1e6 * solve_median
    out["solve_p99_us"] = 1e6 * solve_p99
    out["iterations_median"] = float(np.median(fl.iterations))
    out["iterations_max"] = int(np.max(fl.iterations))
    rng = m.u_max - m.u_min
    for key in ("online_s", "online_t_constraints", "offset_free", "applied_violation", "commanded_violation",
                "steps_at_box_pct", "steps_clipped_pct"):
        if key in fl.extra:  # the flight log's own figures (lmpc_cli.metrics.box_figures)
            out[key] = fl.extra[key]
    if rec is not None:
        st = np.asarray(rec.solver_time, dtype=float)[:fl.t.size]
        if np.any(np.isfinite(st)):
            internal_median, internal_p99 = median_p99(st, ignore_nan=True)
            out["solver_internal_median_us"] = 1e6 * internal_median
            out["solver_internal_p99_us"] = 1e6 * internal_p99
        if rec.eta_u:
            qp = rec.inner.qp  # the online basis, which may be larger than the plan's
            b = between_instants_violation(np.asarray(rec.eta_u)[:fl.t.size], qp.s, qp.basis.lam,
                                           m.u_min, m.u_max)
            out["between_instants_violation"] = float(np.max(b))
            out["steps_violating_between_pct"] = 100.0 * float(np.mean(b > 1e-6 * np.max(rng)))
    return out


# ----------------------------------------------------------------------------- configs


# ----------------------------------------------------------------------------- the comparison


def _trial_loop(name: str, config_path: Path, cfg: ExperimentConfig, out: Path, trials: int, plant: str,
                ctrl_opts: dict, log: Callable[[str], None], plan1: Path) -> dict:
    rows: list[dict] = []
    flights: dict[int, Path] = {}
    sizes: dict | None = None
    prior: Path | None = None
    solve_all: list[np.ndarray] = []
    internal_all: list[np.ndarray] = []
    for k in range(1, trials + 1):
        d = out / name / f"trial_{k}"
        d.mkdir(parents=True, exist_ok=True)
        ppath = d / "plan.h5"
        if k == 1:
            shutil.copyfile(plan1, ppath)
            plan = art.read_plan(ppath)
        else:
            plan = run_generate(config_path, ppath, disturbance=prior)
        ctrl = Recorded(make(name, plan, cfg, **ctrl_opts), name)
        sizes = decision_variables(ctrl)
        opts = FlyOptions(plant=plant, controller=name, seed=flight_seed(cfg, k), trial=k)
        t0 = time.perf_counter()
        fl = fly_controller(plan, art.sha256(ppath), cfg, opts, ctrl)
        fpath = d / "flight.h5"
        art.write_flight(fpath, fl, plan.model)
        flights[k] = fpath
        st = flight_stats(fl, plan, ctrl)
        st["wall_s"] = time.perf_counter() - t0
        rows.append(st)
        solve_all.append(fl.solve_s)
        internal_all.append(np.asarray(ctrl.solver_time, dtype=float))
        log(f"{name} trial {k}: {fl.status}, RMS {st.get('rms_des_mm', np.nan):.2f} mm, "
            f"solve median {st.get('solve_median_us', np.nan):.0f} us ({st['wall_s']:.1f} s)")
        if fl.status != "completed":
            break
        if k < trials:
            lpath = d / "learned.h5"
            run_learn(fpath, lpath, prior=prior)
            prior = lpath
    solve = np.concatenate(solve_all) if solve_all else np.zeros(0)
    internal = np.concatenate(internal_all) if internal_all else np.zeros(0)
    summary: dict[str, Any] = {"controller": name, "sizes": sizes, "trials": rows,
                               "solver": getattr(ctrl, "solver_name", name)}
    for key in ("online_s", "online_t_constraints", "offset_free"):
        if rows and key in rows[0]:
            summary[key] = rows[0][key]
    if solve.size:
        solve_median, solve_p99 = median_p99(solve)
        summary["solve_median_us"] = 1e6 * solve_median
        summary["solve_p99_us"] = 1e6 * solve_p99
        summary["solve_max_us"] = 1e6 * float(np.max(solve))
    if internal.size and np.any(np.isfinite(internal)):
        internal_median, internal_p99 = median_p99(internal, ignore_nan=True)
        summary["solver_internal_median_us"] = 1e6 * internal_median
        summary["solver_internal_p99_us"] = 1e6 * internal_p99
    for key in ("applied_violation", "commanded_violation", "between_instants_violation"):
        vals = [r[key] for r in rows if key in r]
        if vals:
            summary[key] = float(np.max(vals))
    for key in ("steps_at_box_pct", "steps_clipped_pct", "steps_violating_between_pct"):
        vals = [r[key] for r in rows if key in r]
        if vals:
            summary[key] = float(np.mean(vals))
    summary["flights"] = {f"trial_{k}": str(p) for k, p in flights.items()}
    return summary


def run_compare(config_path: str | Path, out_dir: str | Path, trials: int = 6,
                controllers: Sequence[str] = ("pmpc", "dmpc", "lqr"), progress: Progress = None,
                plant: str = "sim", controller_options: dict | None = None,
                log: Callable[[str], None] | None = None, plot: bool = True, merge: bool = True) -> dict:
    """Fly a config's task with each controller, without and with learning; tabulate.

    Parameters
    ----------
    config_path : experiment config (e.g. ``configs/circle.yaml``)
    out_dir : output folder (created)
    trials : trials per controller (>= 1); trial 1 has no learned disturbance
    controllers : names from :data:`lmpc_cli.controllers.NAMES`
    progress : optional callable(done, total), called after each flight
    plant : ``sim`` or ``linear`` (as ``lmpc fly --plant``)
    controller_options : optional {name: kwargs} for :func:`lmpc_cli.controllers.make`
    log : optional callable(str) for one line per flight
    plot : write ``compare_xy.png`` with :func:`lmpc_cli.plots.plot_compare`
    merge : keep the other controllers of an existing ``compare.json`` in ``out_dir`` made
        with the same config file, trials and plant (so long runs can be split by controller)

    Returns
    -------
    dict, as written to ``compare.json``: per controller its QP size, timing,
    per-trial errors and box figures, and the pmpc-to-dmpc ratios when both ran.
    """
    config_path = Path(config_path)
    out = Path(out_dir)
    if plant not in ("sim", "linear"):
        raise ConfigError(f"plant: expected 'sim' or 'linear', got {plant!r}")
    if isinstance(trials, bool) or int(trials) != trials or int(trials) < 1:
        raise ConfigError(f"trials: expected a positive integer, got {trials!r}")
    trials = int(trials)
    controllers = list(controllers)
    if not controllers:
        raise ConfigError("controllers: give at least one")
    for c in controllers:
        if c not in NAMES:
            raise ConfigError(f"controllers: {c!r} is not one of {', '.join(NAMES)}")
    if len(set(controllers)) != len(controllers):
        raise ConfigError("controllers: each controller at most once")
    cfg = load_config(config_path)
    out.mkdir(parents=True, exist_ok=True)
    log = log or (lambda msg: None)
    opts = controller_options or {}
    plan1 = out / "plan_trial_1.h5"
    run_generate(config_path, plan1)
    total, done = len(controllers), 0
    results: dict[str, dict] = {}
    for name in controllers:
        results[name] = _trial_loop(name, config_path, cfg, out, trials, plant, dict(opts.get(name, {})),
                                    log, plan1)
        done += 1
        if progress is not None:
            progress(done, total)
    old = _previous(out / "compare.json", config_path, trials, plant) if merge else {}
    merged = {**{k: v for k, v in old.items() if k not in results}, **results}
    results = dict(sorted(merged.items(), key=lambda kv: NAMES.index(kv[0])))
    summary: dict[str, Any] = {"config": str(config_path), "trials": trials, "plant": plant,
                               "trajectory": cfg.resolved["trajectory"], "seed": cfg.seed,
                               "Ts": cfg.controller.Ts, "controllers": results}
    summary["ratios"] = _ratios(results, trials)
    figs: list[str] = []
    if plot:
        entries = {}
        for name, r in results.items():
            e = {"plan": str(plan1), "trial_1": r["flights"].get("trial_1")}
            if trials > 1:
                e[f"trial_{trials}"] = r["flights"].get(f"trial_{trials}")
            entries[name] = e
        figs = [str(p) for p in plot_compare(entries, out)]
    summary["figures"] = figs
    art.write_text_atomic(out / "compare.json", json.dumps(summary, indent=2, default=art.json_default) + "\n")
    art.write_text_atomic(out / "compare.md", compare_markdown(summary))
    return summary


def _previous(path: Path, config_path: Path, trials: int, plant: str) -> dict:
    """The controllers of an earlier compare.json of the same config, trials and plant."""
    if not path.exists():
        return {}
    try:
        old = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    if old.get("config") != str(config_path) or old.get("trials") != trials or old.get("plant") != plant:
        return {}
    return {k: v for k, v in old.get("controllers", {}).items()
            if all(Path(p).exists() for p in v.get("flights", {}).values())}


def _ratios(results: dict, trials: int) -> dict:
    out: dict[str, float] = {}
    base = results.get("pmpc")
    if base is None:
        return out
    for other in ("dmpc", "dmpc-osqp", "lqr"):
        r = results.get(other)
        if r is None:
            continue
        if other != "lqr" and "solve_median_us" in r and base.get("solve_median_us"):
            out[f"{other}_over_pmpc_solve_median"] = r["solve_median_us"] / base["solve_median_us"]
            out[f"{other}_over_pmpc_solve_p99"] = r["solve_p99_us"] / base["solve_p99_us"]
        for k in sorted({1, trials}):
            a = _trial_row(base, k)
            b = _trial_row(r, k)
            if a and b and "rms_des_mm" in a and "rms_des_mm" in b:
                out[f"pmpc_over_{other}_rms_trial_{k}"] = a["rms_des_mm"] / b["rms_des_mm"]
                out[f"pmpc_over_{other}_max_trial_{k}"] = a["max_des_mm"] / b["max_des_mm"]
    return out


def _trial_row(r: dict, k: int) -> dict | None:
    for row in r["trials"]:
        if row["trial"] == k:
            return row
    return None


def _fmt(v: Any, spec: str = ".2f") -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return format(v, spec)


def compare_markdown(summary: dict) -> str:
    """The comparison table of :func:`run_compare` as markdown."""
    K = summary["trials"]
    traj = summary.get("trajectory", {})
    desc = ", ".join(f"{k}={v}" for k, v in traj.items())
    lines = [f"# Controller comparison: {summary['config']}", "",
             f"Trajectory: {desc}. Plant: {summary['plant']}. Trials: {K} (trial 1 without learning). "
             f"Seeds: config seed {summary['seed']} x 1000 + trial, the same for every controller.", "",
             "| controller | solver | variables | equalities | bounds | solve median (us) | solve p99 (us) "
             "| RMS trial 1 (mm) | max trial 1 (mm) "
             + (f"| RMS trial {K} (mm) | max trial {K} (mm) " if K > 1 else "")
             + "| applied viol. | commanded viol. | between instants viol. | steps at box (%) | non-conv. |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|" + ("---|---|" if K > 1 else "")]
    for name, r in summary["controllers"].items():
        sz = r.get("sizes") or {}
        a = _trial_row(r, 1) or {}
        b = _trial_row(r, K) or {}
        nc = sum(row.get("nonconverged", 0) for row in r["trials"])
        status = "" if all(row["status"] == "completed" for row in r["trials"]) and len(r["trials"]) == K \
            else " (aborted)"
        solver = r.get("solver", "")
        if "online_s" in r:  # pmpc: its online basis, instants and in-flight estimate
            solver += (f" (s = {r['online_s']}, {r['online_t_constraints']}"
                       + (", offset-free" if r.get("offset_free") else "") + ")")
        lines.append(
            f"| {name}{status} | {solver} | {sz.get('variables', '-')} | {sz.get('equalities', '-')} "
            f"| {sz.get('inequalities', '-')} | {_fmt(r.get('solve_median_us'), '.1f')} "
            f"| {_fmt(r.get('solve_p99_us'), '.1f')} | {_fmt(a.get('rms_des_mm'))} | {_fmt(a.get('max_des_mm'))} "
            + (f"| {_fmt(b.get('rms_des_mm'))} | {_fmt(b.get('max_des_mm'))} " if K > 1 else "")
            + f"| {_fmt(r.get('applied_violation'), '.2g')} | {_fmt(r.get('commanded_violation'), '.3g')} "
            f"| {_fmt(r.get('between_instants_violation'), '.3g')} | {_fmt(r.get('steps_at_box_pct'), '.1f')} "
            f"| {nc} |")
    lines += ["", "Solve times: wall time of one controller step in the flight loop, pooled over all trials "
              "(for lqr: the clipped law). Violations in input units (N), over all trials: applied = inputs "
              "sent to the plant; commanded = the controller's first input before clipping; between instants "
              "= pmpc's predicted input u(t) on a 2.5 ms grid over [0, 2.5] s. Steps at box: mean share of "
              "steps with an applied input on a bound."]
    internal = [(n, r) for n, r in summary["controllers"].items() if "solver_internal_median_us" in r]
    if internal:
        lines += ["", "QP solver's own time (OSQP `solve_time`): " + "; ".join(
            f"{n}: median {r['solver_internal_median_us']:.0f} us, p99 {r['solver_internal_p99_us']:.0f} us"
            for n, r in internal) + "."]
    if summary.get("ratios"):
        lines += ["", "Ratios: " + ", ".join(f"{k} = {v:.3g}" for k, v in summary["ratios"].items()) + "."]
    lines += ["", "## Per trial", "", "| controller | trial | status | RMS (mm) | max (mm) | RMS vs plan (mm) "
              "| solve median (us) | solve p99 (us) | iterations max | commanded viol. | steps clipped (%) |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in summary["controllers"].items():
        for row in r["trials"]:
            lines.append(f"| {name} | {row['trial']} | {row['status']} | {_fmt(row.get('rms_des_mm'))} "
                         f"| {_fmt(row.get('max_des_mm'))} | {_fmt(row.get('rms_ref_mm'))} "
                         f"| {_fmt(row.get('solve_median_us'), '.1f')} | {_fmt(row.get('solve_p99_us'), '.1f')} "
                         f"| {row.get('iterations_max', '-')} | {_fmt(row.get('commanded_violation'), '.3g')} "
                         f"| {_fmt(row.get('steps_clipped_pct'), '.1f')} |")
    groups: dict[str, str] = {}
    for r in summary["controllers"].values():
        for row in r["trials"]:
            for g, e in row.get("errors", {}).items():
                groups.setdefault(g, e["unit"])
    if groups:
        lines += ["", "## Tracking error per state", "", "Against the desired trajectory over the task "
                  "(xy: the distance in the plane).", "",
                  "| controller | trial " + "".join(f"| {g} RMS ({u}) | {g} max ({u}) " for g, u in groups.items())
                  + "|", "|---|---" + "|---|---" * len(groups) + "|"]
        for name, r in summary["controllers"].items():
            for row in r["trials"]:
                cells = []
                for g, u in groups.items():
                    e = row.get("errors", {}).get(g, {})
                    spec = ".2f" if u == "mm" else ".3g"
                    cells += [_fmt(e.get("rms"), spec), _fmt(e.get("max"), spec)]
                lines.append(f"| {name} | {row['trial']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
