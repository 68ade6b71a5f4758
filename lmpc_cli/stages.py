"""The pipeline's stages: read artifacts, call the library, write artifacts.

Each function here is what one CLI command does; the CLI only parses options
and reports. Stages meet only through the HDF5 artifacts of
:mod:`lmpc_cli.artifacts`, so each can be run, tested and replaced alone.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np

from . import artifacts as art
from . import learn, safe_yaml
from .artifacts import trial_dirs
from .config import ExperimentConfig, load_config, load_config_text
from .errors import ArtifactError, ConfigError, LmpcError
from .flight import FlyOptions, parse_hold
from .fly import fly
from .generate import generate, plan_intervals, sample_plan
from .metrics import display_unit, flight_state_errors, median_p99, tracking_errors
from .models import discretize
from .plots import plot_report
from .problem import dynamics_matrices
from .mavlink_flight import check_options as check_mavlink_options
from .mavlink_flight import fly_mavlink
from .realtime import fly_udp

Progress = Callable[[int, int], None] | None


def config_of(path: str | Path, yaml_text: str) -> ExperimentConfig:
    """The configuration embedded in an artifact, validated again."""
    try:
        return load_config_text(yaml_text, source=f"{path} (embedded config)")
    except ConfigError as exc:
        raise ArtifactError(str(exc)) from None


def trajectory_key(cfg: ExperimentConfig, K: int) -> str:
    """Identifies a trajectory across trials: the desired trajectory, T, Ts and length."""
    key = {"trajectory": cfg.resolved["trajectory"], "T": cfg.generation.T, "Ts": cfg.controller.Ts, "K": K}
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------- generate


def run_generate(config: str | Path, out: str | Path, disturbance: str | Path | None = None,
                 progress: Progress = None, strict: bool = False,
                 warn: Callable[[str], None] | None = None) -> art.Plan:
    """``lmpc generate``: Section III, (40) with a learned disturbance.

    The plan's implausible settings (:func:`lmpc_cli.generate.plan_warnings`, recorded in its
    stats as ``warnings``) go to ``warn``, one line each, naming the config; with ``strict`` the
    first is a ConfigError and no plan is written.
    """
    art.check_output(out, inputs=(config, disturbance))
    cfg = load_config(config)
    learned = art.read_learned(disturbance) if disturbance is not None else None
    if learned is not None:
        K_plan = _plan_length(cfg)
        key = trajectory_key(cfg, K_plan)
        if not learned.trajectory_key:
            raise ArtifactError(f"{disturbance}: has no attribute 'trajectory_key', so it cannot be matched to "
                                f"the trajectory {config} describes; learn it again with this lmpc")
        if learned.trajectory_key != key:
            raise ArtifactError(f"{disturbance}: learned on another trajectory than {config} describes")
    try:
        plan = generate(cfg, learned=learned, progress=progress)
    except LmpcError as exc:  # the trajectory's errors (a shape's key, a trajectory file) name the config
        msg = str(exc)
        raise type(exc)(msg if msg.startswith(cfg.source) else f"{cfg.source}: {msg}") from None
    found = json.loads(plan.stats.get("warnings", "[]"))
    if strict and found:
        more = f" (and {len(found) - 1} more)" if len(found) > 1 else ""
        raise ConfigError(f"{cfg.source}: {found[0]}{more}; --strict: no plan written")
    if warn is not None:
        for w in found:
            warn(f"{cfg.source}: {w}")
    if disturbance is not None:  # which trial's estimate this plan was made with (lmpc report's loop)
        plan.stats["disturbance_sha256"] = art.sha256(disturbance)
    art.write_plan(out, plan, inputs=(config, disturbance))
    return plan


def _plan_length(cfg: ExperimentConfig) -> int:
    """K, the samples of the plan ``cfg`` describes (:func:`lmpc_cli.generate.plan_intervals`)."""
    d = cfg.trajectory.desired(cfg.model.state_names, source=cfg.source)
    return plan_intervals(d.duration, cfg.generation.T) * int(round(cfg.generation.T / cfg.controller.Ts))


# ----------------------------------------------------------------------------- fly


#: largest seed and trial number a flight log records (an HDF5 int64 attribute)
MAX_SEED = 2**63 - 1

#: a flight's default noise seed is SEED_PER_TRIAL x the config's seed + the trial number
SEED_PER_TRIAL = 1000


def check_count(value, name: str, low: int, high: int = MAX_SEED) -> int:
    """An integer option (``--seed``, ``--trial``) in [low, high], else a ConfigError naming it."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= int(value) <= high:
        raise ConfigError(f"{name}: expected an integer from {low} to {high}, got {value!r}")
    return int(value)


def flight_seed(cfg: ExperimentConfig, trial: int) -> int:
    """The default seed of trial ``trial``'s flight: 1000 x the config's seed + trial (``lmpc fly``
    without ``--seed``, ``lmpc compare``: the same seeds for every controller)."""
    return check_count(SEED_PER_TRIAL * cfg.seed + trial, "--seed (1000 seed + trial)", 0)


def aborted_path(out: str | Path) -> Path:
    """Where ``make trials`` keeps an aborted flight: ``flight.aborted.h5`` beside ``flight.h5``."""
    out = Path(out)
    return out.with_name(out.stem + ".aborted" + (out.suffix or ".h5"))


#: relative tolerance of the plan checks before a flight (valid plans: about 1e-13)
PLAN_TOL = 1e-8


def check_plan(plan: art.Plan, path: str | Path) -> None:
    """Refuse a plan that is not what docs/ARTIFACTS.md says a plan is (ArtifactError naming the field).

    Checked: T a whole multiple of Ts; K = N T / Ts samples; plan/t = k Ts; desired/t of K samples;
    the dynamics (40), A_x eta_x + B_u eta_u + G_v eta_v = 0 for every interval, to
    :data:`PLAN_TOL` of the size of its terms; plan/x and plan/u the coefficients sampled at
    plan/t (x(t) = (I_n kron tau(t - jT))^T eta_x[j] + x_b[j]), to :data:`PLAN_TOL` of their size.
    An edited basis (s, lambda), edited coefficients or samples fail one of these.
    """
    ratio = plan.T / plan.Ts
    steps = int(round(ratio))
    if steps < 1 or abs(ratio - steps) > 1e-9 * ratio:
        raise ArtifactError(f"{path}: attribute 'T' of /plan ({plan.T:g} s) is not a whole multiple of "
                            f"'Ts' ({plan.Ts:g} s)")
    K = plan.t.size
    if K != plan.N * steps:
        raise ArtifactError(f"{path}: plan/t has {K} samples, expected N T / Ts = {plan.N} x {steps} = "
                            f"{plan.N * steps}")
    grid = np.arange(K) * plan.Ts
    if np.max(np.abs(plan.t - grid)) > 1e-9 * max(1.0, grid[-1]):
        raise ArtifactError(f"{path}: plan/t is not the grid k Ts (Ts = {plan.Ts:g} s)")
    if plan.desired_t.size != K:
        raise ArtifactError(f"{path}: desired/t has {plan.desired_t.size} samples, plan/t {K}")
    with np.errstate(all="ignore"):
        A_x, B_u, G_v = dynamics_matrices(plan.model, plan.s, plan.lam)
        terms = (plan.eta_x @ A_x.T, plan.eta_u @ B_u.T, plan.eta_v @ G_v.T)
        scale = max(max(float(np.max(np.abs(a))) for a in terms), 1e-300)
        dyn = float(np.max(np.abs(terms[0] + terms[1] + terms[2]))) / scale
        if not dyn <= PLAN_TOL:
            raise ArtifactError(f"{path}: plan/eta_x, eta_u, eta_v violate the dynamics (40) "
                                f"(relative residual {dyn:.2g}; basis s = {plan.s}, lambda = {plan.lam:g})")
        xs, us = sample_plan(plan.eta_x, plan.eta_u, plan.x_b, plan.T, plan.t, plan.s, plan.lam)
        for name, got, want in (("plan/x", plan.x, xs), ("plan/u", plan.u, us)):
            size = max(float(np.max(np.abs(want))), float(np.max(np.abs(got))), 1.0)
            err = float(np.max(np.abs(got - want))) / size
            if not err <= PLAN_TOL:
                raise ArtifactError(f"{path}: {name} is not the plan's coefficients sampled at plan/t "
                                    f"(relative difference {err:.2g})")


def check_config_matches(plan: art.Plan, cfg: ExperimentConfig, plan_path: str | Path,
                         config: str | Path) -> None:
    """Refuse a config (``lmpc fly --config``) that does not describe the plan: another basis
    (s, lambda, constraint instants), interval T, model or desired trajectory. One line naming
    the first difference (the model's fingerprint is checked by the caller)."""
    def refuse(what: str) -> None:
        raise ConfigError(f"{config}: does not match the plan {plan_path}: {what}; fly the plan without "
                          "--config, or regenerate it from this config")

    b = cfg.basis
    if b.s != plan.s:
        refuse(f"basis.s is {b.s}, the plan's {plan.s}")
    if not np.isclose(b.lam, plan.lam, rtol=1e-12, atol=0.0):
        refuse(f"basis.lambda is {b.lam:g} 1/s, the plan's {plan.lam:g} 1/s")
    if b.t_c.shape != plan.t_constraints.shape or not np.allclose(b.t_c, plan.t_constraints, rtol=1e-12, atol=1e-15):
        refuse(f"basis.t_constraints is {b.rule} {np.round(b.t_c, 6).tolist()} s, the plan's "
               f"{plan.t_constraints_rule} {np.round(plan.t_constraints, 6).tolist()} s")
    if not np.isclose(cfg.generation.T, plan.T, rtol=1e-12, atol=0.0):
        refuse(f"generation.T is {cfg.generation.T:g} s, the plan's {plan.T:g} s")
    names = cfg.model.state_names
    if tuple(names) != tuple(plan.model.state_names):
        refuse(f"model.state_names are {', '.join(names)}, the plan's {', '.join(plan.model.state_names)}")
    desired = cfg.trajectory.desired(names, source=cfg.source)
    K = plan.t.size
    if plan_intervals(desired.duration, plan.T) * int(round(plan.T / plan.Ts)) != K:
        refuse(f"trajectory: {desired.duration:g} s long, the plan's {K * plan.Ts:g} s")
    want = desired.at(plan.t)
    have = plan.desired_x[:K]
    spec_c, spec_p = np.isfinite(want).all(axis=0), np.isfinite(have).all(axis=0)
    if not np.array_equal(spec_c, spec_p):
        refuse(f"trajectory: specifies {', '.join(n for n, f in zip(names, spec_c) if f) or 'no state'}, the plan "
               f"{', '.join(n for n, f in zip(names, spec_p) if f) or 'no state'}")
    if spec_c.any():
        diff = np.abs(want[:, spec_c] - have[:, spec_c])
        scale = max(1.0, float(np.max(np.abs(have[:, spec_c]))))
        if float(np.max(diff)) > 1e-9 * scale:
            k, i = np.unravel_index(int(np.argmax(diff)), diff.shape)
            name = [n for n, f in zip(names, spec_c) if f][i]
            unit = cfg.model.state_units[names.index(name)]
            refuse(f"trajectory: the desired {name} differs by {diff[k, i]:.3g} {unit} at t = {plan.t[k]:.2f} s")


def run_fly(plan_path: str | Path, out: str | Path, plant: str = "sim", controller: str = "pmpc",
            solver: str | None = None, seed: int | None = None, trial: int = 1,
            config: str | Path | None = None, ideal: bool = False, progress: Progress = None,
            rt_priority: int | None = None, handshake_timeout_s: float = 3.0,
            hold: str | None = None, aborted_out: str | Path | None = None, *,
            safe_mode: str | None = None, start_tolerance_m: float | None = None,
            prestream_s: float | None = None, autopilot: str | None = None) -> art.Flight:
    """``lmpc fly``: Section IV in closed loop; writes the flight log even when aborted.

    Bad input (options, plan, config, an unusable output path) is refused before the
    vehicle is armed. With ``aborted_out``, an aborted flight's log is written there
    instead of to ``out``, and a file at ``out`` is removed: ``out`` then only ever holds
    a completed flight of this plan (``make trials`` relies on that).
    """
    hold_opt = parse_hold(hold) if hold is not None else None
    mav_opts = {"safe_mode": safe_mode, "start_tolerance_m": start_tolerance_m, "prestream_s": prestream_s,
                "autopilot": autopilot}
    if plant.startswith("mavlink://"):
        mav_opts = {k: v for k, v in mav_opts.items() if v is not None}
        check_mavlink_options(**mav_opts)  # before the plan is read
    else:
        given = {"safe_mode": "--safe-mode", "start_tolerance_m": "--start-tolerance", "prestream_s": "--pre-stream",
                 "autopilot": "--autopilot"}
        for k, opt in given.items():
            if mav_opts[k] is not None:
                raise ConfigError(f"{opt}: only for --plant mavlink://HOST:PORT, not {plant!r}")
    if hold_opt is not None and plant.startswith(("udp://", "mavlink://")):
        raise ConfigError("--hold: fault injection is for the in-process plants (sim, linear), not udp:// or mavlink://")
    trial = check_count(trial, "--trial", 1)
    if seed is not None:
        seed = check_count(seed, "--seed", 0)
    art.check_output(out, inputs=(plan_path, config))  # before the vehicle is armed
    if aborted_out is not None:
        if Path(os.path.realpath(aborted_out)) == Path(os.path.realpath(out)):
            raise ConfigError(f"--aborted-out: {aborted_out} is the output -o itself; give another path")
        art.check_output(aborted_out, inputs=(plan_path, config, out))
    plan = art.read_plan(plan_path)
    check_plan(plan, plan_path)
    if config is not None:
        cfg = load_config(config)
        if cfg.model.fingerprint() != plan.model.fingerprint():
            raise ArtifactError(f"{plan_path}: plan was made for another model than {config} describes "
                                f"({plan.model.name}, n={plan.model.n}, m={plan.model.m}); regenerate it")
        check_config_matches(plan, cfg, plan_path, config)
    else:
        cfg = config_of(plan_path, plan.config_yaml)
        if cfg.model.fingerprint() != plan.model.fingerprint():
            raise ArtifactError(f"{plan_path}: the plan's model does not match its embedded configuration")
    if not np.isclose(cfg.controller.Ts, plan.Ts):
        raise ArtifactError(f"{plan_path}: plan made for Ts={plan.Ts:g}, the configuration has "
                            f"Ts={cfg.controller.Ts:g}")
    seed = flight_seed(cfg, trial) if seed is None else seed
    opts = FlyOptions(plant=plant, controller=controller, solver=solver, seed=seed, trial=trial, ideal=ideal,
                      hold=hold_opt)
    sha = art.sha256(plan_path)
    if plant.startswith("udp://"):
        flight = fly_udp(plan, sha, cfg, opts, plant, progress=progress, rt_priority=rt_priority,
                         handshake_timeout_s=handshake_timeout_s)
    elif plant.startswith("mavlink://"):
        flight = fly_mavlink(plan, sha, cfg, opts, plant, progress=progress, handshake_timeout_s=handshake_timeout_s,
                             rt_priority=rt_priority, **mav_opts)
    else:
        flight = fly(plan, sha, cfg, opts, progress=progress)
    if flight.status != "completed" and aborted_out is not None:
        art.write_flight(aborted_out, flight, plan.model, inputs=(plan_path, config))
        with contextlib.suppress(FileNotFoundError):
            os.unlink(out)  # a log of an earlier flight: never taken for this one
    else:
        art.write_flight(out, flight, plan.model, inputs=(plan_path, config))
    return flight


# ----------------------------------------------------------------------------- learn


def run_learn(flight_path: str | Path, out: str | Path, prior: str | Path | None = None) -> art.Learned:
    """``lmpc learn``: Algorithm 1, the Kalman filter (33)-(36) and the fit (37)-(39)."""
    art.check_output(out, inputs=(flight_path, prior))
    fl = art.read_flight(flight_path)
    if fl.model is None:
        raise ArtifactError(f"{flight_path}: flight log has no model group")
    if fl.status != "completed":
        raise ArtifactError(f"{flight_path}: flight was {fl.status} ({fl.status_reason}); "
                            "learning needs a completed trial")
    cfg = config_of(flight_path, fl.config_yaml)
    model, Ts, K = fl.model, cfg.controller.Ts, fl.t.size
    key = trajectory_key(cfg, K)
    flight_sha = art.sha256(flight_path)
    Ad, Bd, Gd = discretize(model.A, model.B, model.G, Ts)
    lc = cfg.learning
    if prior is not None:
        pr = art.read_learned(prior)
        if pr.model_fingerprint != model.fingerprint():
            raise ArtifactError(f"{prior}: prior was learned for another model")
        if pr.v_mean.shape[0] != K:
            raise ArtifactError(f"{prior}: prior covers {pr.v_mean.shape[0]} samples, the flight {K}: "
                                "another trajectory length")
        if not pr.trajectory_key:
            raise ArtifactError(f"{prior}: has no attribute 'trajectory_key', so it cannot be matched to the "
                                f"trajectory of {flight_path}; learn it again with this lmpc")
        if pr.trajectory_key != key:
            raise ArtifactError(f"{prior}: prior was learned on another trajectory than {flight_path}")
        if pr.flight_sha256 == flight_sha:
            raise ArtifactError(f"{prior}: already contains {flight_path}; learning it twice would "
                                "double-count the trial")
        v_m, P_m = learn.kalman_trial(pr.v_mean, pr.v_var, fl.x, fl.u, Ad, Bd, Gd, lc.Q_KF, lc.R_KF,
                                      first_trial=False)
        trial = pr.trial + 1
    else:
        v0, P0 = learn.initial_prior(K, model.nv, lc.P0)
        v_m, P_m = learn.kalman_trial(v0, P0, fl.x, fl.u, Ad, Bd, Gd, lc.Q_KF, lc.R_KF, first_trial=True)
        trial = 1
    # the last sample has no measurement (z needs x[k+1]); hold the last measured estimate over it
    v_fit = v_m.copy()
    if K >= 2:
        v_fit[-1] = v_m[-2]
    eta_v = learn.fit_disturbance(v_fit, Ts, lc.T_v, lc.r, cfg.basis.s, cfg.basis.lam)
    lr = art.Learned(trial=trial, T_v=lc.T_v, r=lc.r, flight_sha256=flight_sha, G=model.G,
                     v_mean=v_m, v_var=P_m, eta_v=eta_v, s=cfg.basis.s, lam=cfg.basis.lam, Ts=Ts,
                     model_fingerprint=model.fingerprint(), config_yaml=cfg.to_yaml(), trajectory_key=key)
    art.write_learned(out, lr, inputs=(flight_path, prior))
    return lr


# ----------------------------------------------------------------------------- report


def run_report(run_dir: str | Path, pdf: bool = False, trials: int | None = None) -> dict:
    """``lmpc report``: summary.json, summary.md and the figures of a trial loop.

    Only the current loop (:func:`current_loop`) and, with ``trials`` (``make trials``'
    TRIALS), only its trials 1..trials: the folders beyond are listed as ``ignored``.
    """
    run_dir = Path(run_dir)
    for name in ("summary.json", "summary.md"):
        art.check_output(run_dir / name)
    if not trial_dirs(run_dir):
        raise ConfigError(f"{run_dir}: no trial_K folders with flights")
    if trials is not None:
        trials = check_count(trials, "--trials", 1)
    found, ignored = current_loop(trial_dirs(run_dir))
    if trials is not None:
        ignored = [{"trial": k, "reason": f"beyond the {trials} trials of this loop"} for k, _ in found
                   if k > trials] + ignored
        found = [(k, d) for k, d in found if k <= trials]
    trials = found
    rows, missing = [], []
    for k, d in trials:
        fpath = d / "flight.h5"
        ppath = d / "plan.h5"
        if not fpath.exists():
            why = "flight aborted (flight.aborted.h5)" if aborted_path(fpath).exists() else "not flown yet"
            missing.append({"trial": k, "reason": why})
            continue
        fl = art.read_flight(fpath)
        if not ppath.exists():
            missing.append({"trial": k, "reason": "flight.h5 without its plan.h5"})
            continue
        if fl.plan_sha256 != art.sha256(ppath):
            missing.append({"trial": k, "reason": "flight.h5 is of another plan than plan.h5 (plan regenerated, "
                                                  "not flown yet)"})
            continue
        plan = art.read_plan(ppath)
        names = plan.model.state_names
        err = tracking_errors(fl, plan) if {"x", "y"} <= set(names) else {}
        solve_median, solve_p99 = median_p99(fl.solve_s)
        rows.append({
            "trial": k, "status": fl.status,
            "rms_xy_mm": 1e3 * err.get("rms_des_m", np.nan), "max_xy_mm": 1e3 * err.get("max_des_m", np.nan),
            "rms_xy_vs_plan_mm": 1e3 * err.get("rms_ref_m", np.nan),
            "solve_median_us": 1e6 * solve_median,
            "solve_p99_us": 1e6 * solve_p99,
            "step_median_us": 1e6 * float(np.median(fl.step_s)),
            "nonconverged": fl.n_nonconverged,
            "plan_fit_rms_xy_mm": 1e3 * float(plan.stats.get("rms_xy_task_m", np.nan)),
            "errors": report_errors(fl, plan),
        })
    if not rows:
        raise ConfigError(f"{run_dir}: no completed trial with its plan in any trial folder"
                          + (f" ({missing[0]['reason']} in trial_{missing[0]['trial']})" if missing else ""))
    summary = {"run": str(run_dir), "trials": rows}
    if missing:
        summary["incomplete"] = missing
    if ignored:
        summary["ignored"] = ignored
    if len(rows) > 1:
        if np.isfinite(rows[0]["rms_xy_mm"]):  # the paper's figure: xy (a model with x and y)
            summary["ratio_last_to_first_rms"] = rows[-1]["rms_xy_mm"] / rows[0]["rms_xy_mm"]
        first, last = rows[0]["errors"], rows[-1]["errors"]
        summary["ratio_last_to_first_rms_by_state"] = {
            g: last[g]["rms"] / first[g]["rms"] for g in first
            if g in last and first[g].get("rms") is not None and last[g].get("rms") is not None
            and first[g]["rms"] > 0}
    art.write_text_atomic(run_dir / "summary.json", json.dumps(summary, indent=2, default=float) + "\n")
    art.write_text_atomic(run_dir / "summary.md", summary_markdown(summary))
    if not missing and not ignored:
        summary["figures"] = [str(p) for p in plot_report(run_dir, run_dir, pdf=pdf)]
        return summary
    # a half-finished loop: draw the trials in the table only (links to them in a scratch folder)
    with tempfile.TemporaryDirectory(prefix="lmpc_report_") as tmp:
        for r in rows:
            d = Path(tmp) / f"trial_{r['trial']}"
            d.mkdir()
            for name in ("plan.h5", "flight.h5"):
                (d / name).symlink_to((run_dir / f"trial_{r['trial']}" / name).resolve())
        summary["figures"] = [str(p) for p in plot_report(Path(tmp), run_dir, pdf=pdf)]
    return summary


def report_errors(fl: art.Flight, plan: art.Plan) -> dict:
    """A trial's tracking error per specified state (group), in its display unit
    (:func:`lmpc_cli.metrics.flight_state_errors`, :func:`lmpc_cli.metrics.display_unit`): per
    group ``unit``, ``rms``, ``max`` (against the desired trajectory over the task; None when it
    has no sample there), ``rms_vs_plan``, ``max_vs_plan`` (against the plan, the whole flight)
    and ``plan_fit_rms`` (the plan's own distance from the desired trajectory over the task)."""
    fit = dict(zip(str(plan.stats.get("rms_fit_states", "")).split(","),
                   np.atleast_1d(np.asarray(plan.stats.get("rms_fit", []), dtype=float)).tolist()))
    out = {}
    for group, e in flight_state_errors(fl, plan).items():
        scale, unit = display_unit(e["unit"])
        f = plan.stats.get("rms_xy_task_m") if group == "xy" else fit.get(group)
        out[group] = {"unit": unit,
                      "rms": scale * e["rms_des"] if "rms_des" in e else None,
                      "max": scale * e["max_des"] if "max_des" in e else None,
                      "rms_vs_plan": scale * e["rms_ref"] if "rms_ref" in e else None,
                      "max_vs_plan": scale * e["max_ref"] if "max_ref" in e else None,
                      "plan_fit_rms": scale * float(f) if f is not None else None}
    return out


def current_loop(trials: list[tuple[int, Path]]) -> tuple[list[tuple[int, Path]], list[dict]]:
    """The trial folders of the current loop, and those left from an earlier one.

    Trial 1 starts the loop. Trial k > 1 belongs to it while its plan was generated with
    trial k-1's ``learned.h5`` as it is now (the plan's ``disturbance_sha256``) and from the same
    configuration as trial 1's plan; from the first that was not (a run of more trials before a
    config change: its trial 5 was planned from another trial 4), the trials are ignored.
    Trials without a plan are kept (``run_report`` lists them as incomplete).
    """
    if not trials or trials[0][0] != 1:
        return trials, []
    first = trials[0][1] / "plan.h5"
    config1 = art.read_plan(first).config_yaml if first.exists() else None
    for pos, (k, d) in enumerate(trials[1:], start=1):
        ppath, prev = d / "plan.h5", trials[pos - 1][1] / "learned.h5"
        if not ppath.exists():
            continue
        plan = art.read_plan(ppath)
        why = None
        if config1 is not None and plan.config_yaml != config1:
            why = "planned from another configuration than trial 1"
        elif trials[pos - 1][0] != k - 1:
            why = f"no trial_{k - 1} folder before it"
        else:
            used = plan.stats.get("disturbance_sha256")
            if isinstance(used, str) and prev.exists() and used != art.sha256(prev):
                why = f"planned from another trial_{k - 1}/learned.h5 than the one there now"
        if why is not None:
            return trials[:pos], [{"trial": j, "reason": f"from an earlier loop ({why})" if j == k else
                                   f"from an earlier loop (after trial {k})"} for j, _ in trials[pos:]]
    return trials, []


def _cell(v, spec: str = ".2f") -> str:
    """A table cell: ``-`` for a missing or non-finite figure."""
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return format(v, spec)


def _error_cell(v, unit: str) -> str:
    """An error in its display unit: two decimals in mm (as the xy columns), three digits else."""
    return _cell(v, ".2f" if unit == "mm" else ".3g")


def summary_markdown(summary: dict) -> str:
    """The per-trial tables of a run as markdown: the trial table (xy columns when the model
    has x and y) and the tracking error per specified state (group)."""
    rows = summary["trials"]
    has_xy = any(np.isfinite(r.get("rms_xy_mm", np.nan)) for r in rows)
    lines = [f"# Trial loop: {summary['run']}", ""]
    if has_xy:
        lines += ["| trial | RMS xy error (mm) | max xy error (mm) | RMS vs plan (mm) | solve median (us) "
                  "| solve p99 (us) | step median (us) | non-converged | status |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {r['trial']} | {r['rms_xy_mm']:.2f} | {r['max_xy_mm']:.2f} "
                         f"| {r['rms_xy_vs_plan_mm']:.2f} "
                         f"| {r['solve_median_us']:.1f} | {r['solve_p99_us']:.1f} | {r['step_median_us']:.1f} "
                         f"| {r['nonconverged']} | {r['status']} |")
    else:
        lines += ["| trial | solve median (us) | solve p99 (us) | step median (us) | non-converged | status |",
                  "|---|---|---|---|---|---|"]
        for r in rows:
            lines.append(f"| {r['trial']} | {r['solve_median_us']:.1f} | {r['solve_p99_us']:.1f} "
                         f"| {r['step_median_us']:.1f} | {r['nonconverged']} | {r['status']} |")
    if "ratio_last_to_first_rms" in summary:
        lines += ["", f"RMS error of the last trial / first trial: {summary['ratio_last_to_first_rms']:.3f}"]
    groups: dict[str, str] = {}
    for r in rows:
        for g, e in r.get("errors", {}).items():
            groups.setdefault(g, e["unit"])
    if groups:
        head = "".join(f"| {g} RMS ({u}) | {g} max ({u}) | {g} RMS vs plan ({u}) " for g, u in groups.items())
        lines += ["", "## Tracking error per state", "",
                  "Against the desired trajectory over the task (lead-in and lead-out excluded); vs plan: "
                  "against the plan over the whole flight. xy: the distance in the plane.", "",
                  "| trial " + head + "|", "|---" * (1 + 3 * len(groups)) + "|"]
        for r in rows:
            cells = []
            for g, u in groups.items():
                e = r.get("errors", {}).get(g, {})
                cells += [_error_cell(e.get("rms"), u), _error_cell(e.get("max"), u),
                          _error_cell(e.get("rms_vs_plan"), u)]
            lines.append(f"| {r['trial']} | " + " | ".join(cells) + " |")
        ratios = summary.get("ratio_last_to_first_rms_by_state", {})
        if ratios:
            lines += ["", "RMS error of the last trial / first trial, per state: "
                      + ", ".join(f"{g} {v:.3f}" for g, v in ratios.items())]
    incomplete = summary.get("incomplete", [])
    if incomplete:
        lines += [""] + [f"trial {r['trial']}: not in the table: {r['reason']}" for r in incomplete]
    ignored = summary.get("ignored", [])
    if ignored:
        lines += ["", "Ignored: " + "; ".join(f"trial_{r['trial']}/ {r['reason']}" for r in ignored)]
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- inputs


def config_inputs(config: str | Path) -> list[str]:
    """The files a config reads besides itself: its vehicle file (``model.vehicle``) and its
    trajectory file (``trajectory: {kind: file}``), in that order, relative to the current folder
    when inside it (``make trials`` depends on each: ``CONFIG_DEPS``). The config is validated
    first (a ConfigError naming the field)."""
    config = Path(config)
    cfg = load_config(config)
    raw = safe_yaml.load(config.read_text(), str(config))
    found: list[Path] = []
    vehicle = raw.get("model", {}).get("vehicle") if isinstance(raw.get("model"), dict) else None
    if isinstance(vehicle, str) and vehicle:
        p = Path(vehicle)
        found.append(p if p.is_absolute() else config.parent / p)
    if cfg.trajectory.path is not None:
        found.append(Path(cfg.trajectory.path))
    here = Path.cwd().resolve()
    out = []
    for p in found:
        a = Path(os.path.abspath(p))
        out.append(str(a.relative_to(here)) if a.is_relative_to(here) else str(a))
    return list(dict.fromkeys(out))


# ----------------------------------------------------------------------------- info


def describe(path: str | Path) -> dict:
    """Key facts of any lmpc artifact (for ``lmpc info``)."""
    path = Path(path)
    schema = art.schema_of(path)
    if schema == art.PLAN:
        p = art.read_plan(path)
        out = {"schema": schema, "model": p.model.name, "n": p.model.n, "m": p.model.m, "N": p.N,
               "K": p.t.size, "T": p.T, "Ts": p.Ts, "N_pred": p.N_pred, "s": p.s, "lambda": p.lam}
        out.update({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in p.stats.items()})
        return out
    if schema == art.FLIGHT:
        fl = art.read_flight(path)
        solve_median, solve_p99 = median_p99(fl.solve_s)
        out = {"schema": schema, "status": fl.status, "status_reason": fl.status_reason, "trial": fl.trial,
               "seed": fl.seed, "solver": fl.solver, "plant": fl.plant, "K": fl.t.size,
               "nonconverged": fl.n_nonconverged,
               "solve_median_us": 1e6 * solve_median if fl.t.size else None,
               "solve_p99_us": 1e6 * solve_p99 if fl.t.size else None,
               "step_median_us": 1e6 * float(np.median(fl.step_s)) if fl.t.size else None,
               "iterations_median": float(np.median(fl.iterations)) if fl.t.size else None,
               "iterations_max": int(np.max(fl.iterations)) if fl.t.size else None}
        if fl.t.size and fl.model is not None and {"x", "y"} <= set(fl.model.state_names):
            out.update(tracking_errors(fl))
        out.update({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in fl.extra.items()})
        return out
    if schema == art.LEARNED:
        lr = art.read_learned(path)
        return {"schema": schema, "trial": lr.trial, "T_v": lr.T_v, "r": lr.r, "K": lr.v_mean.shape[0],
                "N_v": lr.eta_v.shape[0], "nv": lr.G.shape[1],
                "v_mean_abs_max": float(np.max(np.abs(lr.v_mean)))}
    raise ArtifactError(f"{path}: unknown schema {schema!r}")
