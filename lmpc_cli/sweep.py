"""Studies of the trial loop on Dask: ``lmpc sweep SWEEP.yaml -o DIR``.

A sweep file names a base config, the values to sweep (a ``grid`` of dotted config keys
and/or random ``samples`` of them), the controllers and the number of trials
(docs/sweep.md). :func:`load_sweep` validates it whole before anything runs: every run's
config is built and loaded by :func:`lmpc_cli.config.load_config_text`, so a key the config
does not know or a value it refuses is one :class:`~lmpc_cli.errors.ConfigError` naming the
sweep file, the run's values and the key.

Each run is one trial loop, the same stages as ``make trials`` (:func:`trial_loop`:
:func:`~lmpc_cli.stages.run_generate` -> :func:`~lmpc_cli.stages.run_fly` ->
:func:`~lmpc_cli.stages.run_learn` -> ... -> :func:`~lmpc_cli.stages.run_report`), writing the
usual artifacts under ``DIR/runs/<run id>/``. The run id is a hash of the run's resolved
config (the ``config.yaml`` written there), its controller and plant: a rerun skips the
finished runs and resumes the others from the artifacts they have.

The runs are Dask tasks (:func:`execute_run`), on a ``LocalCluster`` of this machine or on an
existing cluster by its scheduler's address. A run that fails is recorded with its error
(``result.json``) and does not stop the sweep; a worker lost mid-run has its run rescheduled
by Dask, which resumes it from its artifacts. At the end: ``results.csv`` and ``results.h5``
(a row per run and trial), ``summary.md`` and ``error_vs_<key>.png``.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import dataclasses
import hashlib
import io
import itertools
import json
import logging
import math
import os
import signal
import socket
import threading
import time
import traceback
import uuid
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import h5py
import numpy as np
import yaml

from . import __version__, safe_yaml
from .artifacts import check_output, json_default, write_text_atomic
from .config import load_config_text
from .controllers import NAMES as CONTROLLERS
from .errors import ConfigError
from .plots import style
from .safe_yaml import brief
from .stages import aborted_path, run_fly, run_generate, run_learn, run_report

#: the keys of a sweep file
SWEEP_KEYS = ("base", "trials", "controllers", "plant", "set", "grid", "samples")
#: the keys of its ``samples`` section, and the distributions of a sampled key
SAMPLE_KEYS = ("count", "seed", "keys")
DISTRIBUTIONS = ("uniform", "loguniform", "integers", "choice")
PLANTS = ("sim", "linear")

#: the table's columns: the run, its swept values (between), the trial and its figures
ID_COLUMNS = ("run_id", "controller")
TRIAL_COLUMNS = ("trial", "status", "error")
METRIC_COLUMNS = ("rms_xy_mm", "max_xy_mm", "rms_xy_vs_plan_mm", "plan_fit_rms_xy_mm", "nonconverged")
#: the columns that measure time: the only ones that differ between two sweeps of one file
TIMING_COLUMNS = ("solve_median_us", "solve_p99_us", "step_median_us", "run_wall_s")

#: the status of a run that is finished (a rerun skips it); "failed" runs are run again
FINISHED = ("completed", "aborted")

#: the Dask event topic on which workers announce the runs they start
TOPIC = "lmpc-sweep"

RESULT = "result.json"


# ----------------------------------------------------------------------------- the sweep file


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: a config (resolved YAML text), a controller, a plant, ``trials``."""

    index: int
    run_id: str
    controller: str
    plant: str
    trials: int
    values: dict
    config_yaml: str

    def label(self) -> str:
        vals = ", ".join(f"{k}={_short(v)}" for k, v in self.values.items())
        return f"{self.controller}" + (f", {vals}" if vals else "")


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A validated sweep file: the base config, the swept keys and every run."""

    source: str
    text: str
    base: Path
    trials: int
    controllers: tuple[str, ...]
    plant: str
    keys: tuple[str, ...]
    runs: tuple[RunSpec, ...]


def run_id(config_yaml: str, controller: str, plant: str) -> str:
    """The id of a run: 16 hex digits of the SHA-256 of its resolved config, controller and plant.

    The number of trials is not part of it: a sweep of more trials extends the runs of
    an earlier one, as ``make trials TRIALS=...`` extends a trial loop.
    """
    text = f"controller: {controller}\nplant: {plant}\n---\n{config_yaml}"
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file; every error is one ConfigError naming the file and key."""
    path = Path(path)
    src = str(path)
    text = safe_yaml.read_text(path)
    raw = safe_yaml.load(text, src)
    if raw is None:
        raise ConfigError(f"{src}: file is empty")
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{src}: expected a mapping of {', '.join(SWEEP_KEYS)} at the top level")
    try:
        return _build(raw, text, src, path.resolve().parent)
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(src) else f"{src}: {msg}") from None


def _build(raw: Mapping, text: str, src: str, here: Path) -> Sweep:
    unknown = [k for k in raw if k not in SWEEP_KEYS]
    if unknown:
        raise ConfigError(f"unknown key {brief(unknown[0])} (expected {', '.join(SWEEP_KEYS)})")
    if "base" not in raw:
        raise ConfigError("base: missing (the config file the runs start from)")
    if not isinstance(raw["base"], str) or not raw["base"]:
        raise ConfigError(f"base: expected a config file name, got {brief(raw['base'])}")
    base = Path(raw["base"])
    base = base if base.is_absolute() else (here / base).resolve()
    base_text = safe_yaml.read_text(base, "base")
    base_raw = safe_yaml.load(base_text, str(base))
    if not isinstance(base_raw, Mapping):
        raise ConfigError(f"base: {base}: expected a mapping of sections")

    trials = raw.get("trials", 6)
    if isinstance(trials, bool) or not isinstance(trials, int) or not 1 <= trials <= 1000:
        raise ConfigError(f"trials: expected an integer from 1 to 1000, got {brief(trials)}")
    controllers = raw.get("controllers", ["pmpc"])
    if isinstance(controllers, str):
        controllers = [controllers]
    if not isinstance(controllers, list) or not controllers:
        raise ConfigError(f"controllers: expected a non-empty list of {', '.join(CONTROLLERS)}, "
                          f"got {brief(controllers)}")
    for c in controllers:
        if c not in CONTROLLERS:
            raise ConfigError(f"controllers: {brief(c)} is not one of {', '.join(CONTROLLERS)}")
    if len(set(controllers)) != len(controllers):
        raise ConfigError("controllers: each controller at most once")
    plant = raw.get("plant", "sim")
    if plant not in PLANTS:
        raise ConfigError(f"plant: expected {' or '.join(repr(p) for p in PLANTS)}, got {brief(plant)}")

    fixed = _mapping(raw, "set")
    grid = _mapping(raw, "grid")
    if "grid" in raw and not grid:
        raise ConfigError("grid: empty (give at least one key with a list of values)")
    for key, values in grid.items():
        if not isinstance(values, list):
            raise ConfigError(f"grid.{key}: expected a list of values, got {brief(values)}")
        if not values:
            raise ConfigError(f"grid.{key}: empty list of values")
    sampled, samples = _samples(raw)
    if not grid and not samples:
        raise ConfigError("nothing to sweep: give a grid or samples")
    keys_seen: list[tuple[str, str]] = []
    for where, sec in (("set", fixed), ("grid", grid), ("samples.keys", sampled)):
        for key in sec:
            _check_key(key, f"{where}.{key}")
            try:  # the path goes through mappings of the base (the value is set per run)
                _assign(copy.deepcopy(dict(base_raw)), key, None)
            except ConfigError as exc:
                raise ConfigError(f"{where}.{exc}") from None
            for other_where, other in keys_seen:
                if key == other or key.startswith(other + ".") or other.startswith(key + "."):
                    raise ConfigError(f"{where}.{key}: overlaps {other_where}.{other}")
            keys_seen.append((where, key))
    swept = tuple(grid) + tuple(sampled)
    for key in swept:
        if key in ID_COLUMNS + TRIAL_COLUMNS + METRIC_COLUMNS + TIMING_COLUMNS:
            raise ConfigError(f"{key}: is a column of the results table; sweep the keys inside it")

    grid_points = [dict(zip(grid, combo)) for combo in itertools.product(*grid.values())] if grid else [{}]
    points = [{**g, **s} for g in grid_points for s in (samples or [{}])]
    runs: list[RunSpec] = []
    seen: dict[str, str] = {}
    for point in points:
        cfg_raw = copy.deepcopy(dict(base_raw))
        for key, value in {**fixed, **point}.items():
            _assign(cfg_raw, key, value)
        desc = ", ".join(f"{k}={_short(v)}" for k, v in point.items())
        try:
            cfg = load_config_text(yaml.safe_dump(cfg_raw, sort_keys=False), source=str(base),
                                   base_dir=base.parent)
        except ConfigError as exc:
            raise ConfigError(f"run {desc}: {exc}") from None
        config_yaml = cfg.to_yaml()
        for c in controllers:
            rid = run_id(config_yaml, c, plant)
            if rid in seen:
                raise ConfigError(f"runs {seen[rid]} and {desc} are the same configuration (run {rid})")
            seen[rid] = desc
            runs.append(RunSpec(len(runs), rid, c, plant, trials, dict(point), config_yaml))
    return Sweep(src, text, base, trials, tuple(controllers), plant, swept, tuple(runs))


def _mapping(raw: Mapping, name: str) -> dict:
    sec = {} if raw.get(name) is None else raw[name]
    if not isinstance(sec, Mapping):
        raise ConfigError(f"{name}: expected a mapping of dotted config keys, got {brief(sec)}")
    return dict(sec)


def _samples(raw: Mapping) -> tuple[dict, list[dict]]:
    """The sampled keys and the drawn points (numpy's default_rng of ``samples.seed``)."""
    if "samples" not in raw:
        return {}, []
    sec = _mapping(raw, "samples")
    unknown = [k for k in sec if k not in SAMPLE_KEYS]
    if unknown:
        raise ConfigError(f"samples: unknown key {brief(unknown[0])} (expected {', '.join(SAMPLE_KEYS)})")
    count = sec.get("count")
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ConfigError(f"samples.count: expected a positive integer, got {brief(count)}")
    seed = sec.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"samples.seed: expected a non-negative integer, got {brief(seed)}")
    keys = sec.get("keys")
    if not isinstance(keys, Mapping) or not keys:
        raise ConfigError("samples.keys: expected a non-empty mapping of dotted config keys to distributions")
    rng = np.random.default_rng(seed)
    draws: dict[str, list] = {}
    for key, dist in keys.items():
        where = f"samples.keys.{key}"
        if not isinstance(dist, Mapping) or len(dist) != 1 or next(iter(dist)) not in DISTRIBUTIONS:
            raise ConfigError(f"{where}: expected one of {{uniform: [low, high]}}, {{loguniform: [low, high]}}, "
                              f"{{integers: [low, high]}}, {{choice: [values]}}; got {brief(dist)}")
        kind, arg = next(iter(dist.items()))
        if kind == "choice":
            if not isinstance(arg, list) or not arg:
                raise ConfigError(f"{where}.choice: expected a non-empty list, got {brief(arg)}")
            draws[key] = [arg[i] for i in rng.integers(0, len(arg), count)]
            continue
        ok = isinstance(arg, list) and len(arg) == 2 and all(
            isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in arg)
        if not ok or not arg[0] < arg[1] or (kind == "integers" and not all(isinstance(a, int) for a in arg)) \
                or (kind == "loguniform" and arg[0] <= 0):
            what = "integers low < high" if kind == "integers" else \
                "0 < low < high" if kind == "loguniform" else "numbers low < high"
            raise ConfigError(f"{where}.{kind}: expected [low, high], {what}; got {brief(arg)}")
        lo, hi = arg
        if kind == "uniform":
            draws[key] = [float(v) for v in rng.uniform(lo, hi, count)]
        elif kind == "loguniform":
            draws[key] = [float(v) for v in np.exp(rng.uniform(math.log(lo), math.log(hi), count))]
        else:
            draws[key] = [int(v) for v in rng.integers(lo, hi, count, endpoint=True)]
    return dict(keys), [{k: draws[k][i] for k in keys} for i in range(count)]


def _check_key(key: Any, where: str) -> None:
    if not isinstance(key, str) or not key or any(not part.strip() for part in key.split(".")):
        raise ConfigError(f"{where}: expected a dotted config key such as simulation.disturbance_scale, "
                          f"got {brief(key)}")


def _assign(cfg: dict, key: str, value: Any) -> None:
    """Set the dotted ``key`` of the raw config mapping ``cfg`` (creating mappings on the way)."""
    parts = key.split(".")
    node = cfg
    for i, part in enumerate(parts[:-1]):
        nxt = node.get(part)
        if nxt is None:
            nxt = node[part] = {}
        elif not isinstance(nxt, dict):
            raise ConfigError(f"{key}: {'.'.join(parts[:i + 1])} is not a mapping in the base config "
                              f"({brief(nxt)})")
        node = nxt
    node[parts[-1]] = copy.deepcopy(value)


def _short(v: Any) -> str:
    return json.dumps(v, default=str) if not isinstance(v, str) else v


# ----------------------------------------------------------------------------- one run (a Dask task)


def trial_loop(run_dir: str | Path, config: str | Path, trials: int, controller: str = "pmpc",
               plant: str = "sim") -> list[dict]:
    """``make trials``: trial_1 .. trial_<trials> under ``run_dir`` (plan, flight, learned), each
    stage skipped when its output is there (files are written atomically, so one that is there
    is whole). An aborted flight goes to ``flight.aborted.h5`` and ends the loop.

    Returns [{"trial": k, "status": ..., "reason": ...}] of the trials flown.
    """
    run_dir = Path(run_dir)
    prior: Path | None = None
    out: list[dict] = []
    for k in range(1, trials + 1):
        d = run_dir / f"trial_{k}"
        d.mkdir(parents=True, exist_ok=True)
        plan = d / "plan.h5"
        if not plan.exists():
            run_generate(config, plan, disturbance=prior)
        flight = d / "flight.h5"
        if not flight.exists():
            fl = run_fly(plan, flight, plant=plant, controller=controller, trial=k,
                         aborted_out=aborted_path(flight))
            if fl.status != "completed":
                out.append({"trial": k, "status": fl.status, "reason": fl.status_reason})
                break
        learned = d / "learned.h5"
        if not learned.exists():
            run_learn(flight, learned, prior=prior)
        prior = learned
        out.append({"trial": k, "status": "completed", "reason": ""})
    return out


def read_result(run_dir: str | Path) -> dict | None:
    """A run's ``result.json``, or None (none yet, or unreadable)."""
    try:
        return json.loads((Path(run_dir) / RESULT).read_text())
    except (OSError, ValueError):
        return None


def is_finished(result: dict | None, trials: int) -> bool:
    """A run that a rerun skips: completed all ``trials`` (or more), or aborted (a result too)."""
    if result is None or result.get("status") not in FINISHED:
        return False
    return result["status"] == "aborted" or int(result.get("trials", 0)) >= trials


def execute_run(out_dir: str, spec: RunSpec) -> dict:
    """One run, on a Dask worker: the trial loop and ``lmpc report`` of ``DIR/runs/<run id>``.

    A finished run (:func:`is_finished`) is returned as it is. Every error of the run is
    caught and recorded (status ``failed``, the error's line in ``error``, its traceback in
    ``error.txt``); the result is written to ``result.json`` and returned.
    """
    d = Path(out_dir) / "runs" / spec.run_id
    prev = read_result(d)
    if is_finished(prev, spec.trials):
        return prev
    t0 = time.perf_counter()
    d.mkdir(parents=True, exist_ok=True)
    where = _announce(spec.run_id)
    with open(d / "attempts.log", "a") as fh:  # one line per start: a lost worker's run has two
        fh.write(f"{_now()} start pid={os.getpid()} host={socket.gethostname()} worker={where}\n")
    (d / "error.txt").unlink(missing_ok=True)
    config = d / "config.yaml"
    if not config.exists() or config.read_text() != spec.config_yaml:
        write_text_atomic(config, spec.config_yaml)
    result = {"run_id": spec.run_id, "index": spec.index, "controller": spec.controller, "plant": spec.plant,
              "trials": spec.trials, "values": spec.values, "status": "failed", "error": "", "rows": []}
    try:
        flown = trial_loop(d, config, spec.trials, spec.controller, spec.plant)
        summary = run_report(d, trials=spec.trials) if any(t["status"] == "completed" for t in flown) \
            else {"trials": []}
        result["status"] = "completed" if all(t["status"] == "completed" for t in flown) else "aborted"
        result["rows"] = _trial_rows(flown, summary["trials"], spec.trials)
        if result["status"] == "aborted":
            result["error"] = f"trial {flown[-1]['trial']} {flown[-1]['status']}: {flown[-1]['reason']}"
    except Exception as exc:  # recorded: a failed run does not stop the sweep
        result["error"] = _one_line(exc)
        write_text_atomic(d / "error.txt", traceback.format_exc())
    result["wall_s"] = time.perf_counter() - t0
    result["finished_utc"] = _now()
    result["worker"] = where
    write_text_atomic(d / RESULT, json.dumps(result, indent=2, default=json_default) + "\n")
    return result


def _trial_rows(flown: list[dict], report_rows: list[dict], trials: int) -> list[dict]:
    """One row per trial 1..trials: the report's figures of a completed trial, else the status."""
    by_trial = {r["trial"]: r for r in report_rows}
    rows = []
    for k in range(1, trials + 1):
        f = next((t for t in flown if t["trial"] == k), None)
        if f is None:
            last = flown[-1]
            rows.append({"trial": k, "status": "not flown",
                         "error": f"trial {last['trial']} {last['status']}"})
        elif f["status"] == "completed" and k in by_trial:
            r = by_trial[k]
            rows.append({"trial": k, "status": "completed", "error": "",
                         **{c: r.get(c) for c in METRIC_COLUMNS + TIMING_COLUMNS if c in r}})
        else:
            rows.append({"trial": k, "status": f["status"], "error": f["reason"]})
    return rows


def _announce(run: str) -> str:
    """Tell the client that ``run`` starts (a Dask event); the worker's address, or ''."""
    try:
        from distributed import get_worker

        worker = get_worker()
    except (ImportError, ValueError):  # not on a Dask worker
        return ""
    worker.log_event(TOPIC, {"run": run, "event": "start", "worker": worker.address})
    return str(worker.address)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


# ----------------------------------------------------------------------------- the sweep (the client)


@dataclasses.dataclass
class SweepProgress:
    """What the progress bar shows: runs done (completed or aborted), failed, running, to run."""

    total: int
    done: int = 0
    failed: int = 0
    running: int = 0
    skipped: int = 0
    elapsed_s: float = 0.0

    @property
    def eta_s(self) -> float | None:
        """Seconds left at the pace so far (None before the first run ends)."""
        finished = self.done + self.failed
        left = self.total - finished
        if finished == 0:
            return None if left else 0.0
        return self.elapsed_s / finished * left

    def line(self) -> str:
        eta = self.eta_s
        return (f"{self.done + self.failed}/{self.total} runs: {self.done} done, {self.failed} failed, "
                f"{self.running} running, ETA {'?' if eta is None else _duration(eta)}")


def _duration(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def default_workers() -> int:
    """The LocalCluster's workers by default: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def run_sweep(sweep: Sweep | str | Path, out_dir: str | Path, scheduler: str | None = None,
              workers: int | None = None, progress: Callable[[SweepProgress], None] | None = None,
              log: Callable[[str], None] | None = None, plots: bool = True, client: Any = None,
              connect_timeout_s: float = 30.0, wait_timeout_s: float = 600.0) -> dict:
    """Run a sweep on Dask; write the table, summary.md and the plots; return the summary.

    Parameters
    ----------
    sweep : a :class:`Sweep` or a sweep file (validated first: nothing runs on a bad file)
    out_dir : DIR: ``runs/<run id>/``, ``results.csv``, ``results.h5``, ``summary.md``, plots
    scheduler : a Dask scheduler's address (``tcp://HOST:8786``); None: a LocalCluster
    workers : the LocalCluster's worker processes (one thread each; default: the cores); with
        ``scheduler``, wait until the cluster has this many workers
    progress : called with a :class:`SweepProgress` as runs start and end
    log : called with one line per event (runs to do, each run's end)
    plots : draw ``error_vs_<key>.png``
    client : an existing ``distributed.Client`` to use (then scheduler and workers are ignored)
    connect_timeout_s, wait_timeout_s : how long to try to reach the scheduler, and to wait for
        ``workers`` workers on it, before a ConfigError

    Returns
    -------
    dict, as written to ``summary.json``: counts (runs, skipped, ran, completed, aborted,
    failed), wall time, the files written.
    """
    sw = sweep if isinstance(sweep, Sweep) else load_sweep(sweep)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"--workers: expected a positive integer, got {workers!r}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a directory; give a folder for -o")
    (out / "runs").mkdir(parents=True, exist_ok=True)
    for name in ("sweep.yaml", "results.csv", "results.h5", "summary.md", "summary.json"):
        check_output(out / name)
    write_text_atomic(out / "sweep.yaml", sw.text)
    log = log or (lambda msg: None)
    t0 = time.perf_counter()
    results: dict[str, dict] = {}
    todo: list[RunSpec] = []
    for spec in sw.runs:
        prev = read_result(out / "runs" / spec.run_id)
        if is_finished(prev, spec.trials):
            results[spec.run_id] = prev
        else:
            todo.append(spec)
    state = SweepProgress(total=len(todo), skipped=len(sw.runs) - len(todo))
    log(f"sweep {sw.source}: {len(sw.runs)} runs, {state.skipped} finished before (skipped), {len(todo)} to run")
    if todo:
        _execute(todo, out, scheduler, workers, client, (connect_timeout_s, wait_timeout_s), state, results,
                 progress, log, t0)
    rows = results_table(sw, results)
    written = write_table(rows, out, sw)
    counts = {s: sum(1 for r in sw.runs if results[r.run_id]["status"] == s) for s in ("completed", "aborted",
                                                                                         "failed")}
    summary = {"sweep": sw.source, "base": str(sw.base), "runs": len(sw.runs), "skipped": state.skipped,
               "ran": len(todo), **counts, "wall_s": math.nan, "keys": list(sw.keys),
               "controllers": list(sw.controllers), "trials": sw.trials}
    figures = plot_sweep(rows, sw, out) if plots else []
    summary["wall_s"] = time.perf_counter() - t0
    summary["files"] = [str(p) for p in written + figures]
    write_text_atomic(out / "summary.md", summary_markdown(rows, sw, summary, figures))
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2, default=json_default) + "\n")
    return summary


def _execute(todo: list[RunSpec], out: Path, scheduler: str | None, workers: int | None, client: Any,
             timeouts: tuple[float, float], state: SweepProgress, results: dict, progress, log, t0: float) -> None:
    """Submit the runs, follow them to the end (the progress), collect their results."""
    connect_timeout_s, wait_timeout_s = timeouts
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:
        raise ConfigError(f"lmpc sweep needs Dask ({_one_line(exc)}): pip install 'dask[distributed]'") from None

    running: dict[str, str] = {}
    owned: list[Any] = []
    futures: dict[Any, RunSpec] = {}

    def on_event(event) -> None:  # in the client's event loop thread
        msg = event[1] if isinstance(event, tuple) else event
        if isinstance(msg, dict) and msg.get("event") == "start":
            running[msg["run"]] = msg.get("worker", "")

    try:
        if client is None:
            if scheduler is not None:
                try:
                    client = Client(scheduler, timeout=connect_timeout_s)
                except (OSError, TimeoutError, ValueError) as exc:
                    raise ConfigError(f"--scheduler: cannot connect to {scheduler} ({_one_line(exc)})") from None
                owned.append(client)
                if workers is not None:
                    log(f"waiting for {workers} workers on {scheduler}")
                    try:
                        client.wait_for_workers(workers, timeout=wait_timeout_s)
                    except TimeoutError:
                        have = len(client.scheduler_info().get("workers", {}))
                        raise ConfigError(f"--workers: {scheduler} has {have} of {workers} workers after "
                                          f"{wait_timeout_s:g} s") from None
            else:
                n = workers or default_workers()
                with _sigint_ignored():  # the workers inherit it: Ctrl-C stops the client, which stops them
                    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                           dashboard_address=":0", silence_logs=logging.ERROR)
                owned.append(cluster)
                client = Client(cluster)
                owned.append(client)
        _check_workers(client, out, log)
        client.subscribe_topic(TOPIC, on_event)
        token = uuid.uuid4().hex[:8]
        futures = {client.submit(execute_run, str(out.resolve()), spec, key=f"lmpc-run-{spec.run_id}-{token}",
                                 pure=False): spec for spec in todo}
        pending = set(futures)
        shown = None
        while pending:
            ready = [f for f in pending if f.done()]
            for f in ready:
                pending.discard(f)
                spec = futures[f]
                try:
                    res = f.result()
                except Exception as exc:  # Dask's: a run whose workers kept dying (KilledWorker), ...
                    res = _failed(spec, exc, out)
                results[spec.run_id] = res
                running.pop(spec.run_id, None)
                if res["status"] == "failed":
                    state.failed += 1
                else:
                    state.done += 1
                log(f"run {spec.run_id} ({spec.label()}): {res['status']}"
                    + (f": {res['error']}" if res.get("error") else "") + f" ({res.get('wall_s', 0):.1f} s)")
            state.running = sum(1 for r in running if r in {futures[f].run_id for f in pending})
            state.elapsed_s = time.perf_counter() - t0
            now = (state.done, state.failed, state.running)
            if progress is not None and (ready or now != shown):
                progress(state)
                shown = now
            if not ready:
                time.sleep(0.2)
        client.unsubscribe_topic(TOPIC)
    except KeyboardInterrupt:
        if client is not None:
            try:
                client.cancel(list(futures))
            except Exception:  # noqa: BLE001 - best effort while stopping
                pass
        raise
    finally:
        for obj in reversed(owned):
            try:
                obj.close()
            except Exception:  # noqa: BLE001 - closing a cluster that is already gone
                pass


#: the variables that hold numpy's BLAS to one thread: a run's last bits depend on the thread count
#: (Dask's nanny sets them to 1 in every worker it starts, distributed.nanny.pre-spawn-environ)
BLAS_THREADS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def worker_facts(out_dir: str) -> dict:
    """What a worker says of itself before the runs: its lmpc version, whether it sees DIR and
    whether its BLAS is held to one thread."""
    return {"version": __version__, "sees_out": os.path.isdir(out_dir), "host": socket.gethostname(),
            "one_blas_thread": all(os.environ.get(v) == "1" for v in BLAS_THREADS)}


def _check_workers(client: Any, out: Path, log: Callable[[str], None]) -> None:
    """Each worker can import this lmpc (else a ConfigError before any run) and should see DIR."""
    try:
        facts = client.run(worker_facts, str(out.resolve()))
    except Exception as exc:  # a worker without the package cannot even read the function
        raise ConfigError(f"the Dask workers cannot run lmpc ({_one_line(exc)}); install this lmpc-cli on "
                          "every worker (docs/sweep.md)") from None
    log(f"dask: {client.scheduler.address}, {len(facts)} workers")
    for addr, f in facts.items():
        if f["version"] != __version__:
            log(f"warning: worker {addr} runs lmpc {f['version']}, this is {__version__}: results may differ")
        if not f.get("one_blas_thread", True):
            log(f"warning: worker {addr} may run BLAS on several threads ({', '.join(BLAS_THREADS)} not 1): "
                "its results may differ in the last bits from another worker's; start workers with a nanny "
                "(the default of dask worker) or with those variables set to 1")
        if not f["sees_out"]:
            log(f"warning: worker {addr} ({f['host']}) does not see {out.resolve()}: its runs' artifacts stay on "
                "its disk and a rerun cannot skip them; give -o a folder shared by all workers")


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored while the LocalCluster starts its worker processes (in the main thread):
    an ignored signal stays ignored in the processes started meanwhile, so a Ctrl-C reaches the
    client only (``error: interrupted``), which closes the cluster, instead of printing a
    traceback from every worker."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _failed(spec: RunSpec, exc: BaseException, out: Path) -> dict:
    """The result of a run that Dask could not run (its workers died, ...), also in result.json."""
    res = {"run_id": spec.run_id, "index": spec.index, "controller": spec.controller, "plant": spec.plant,
           "trials": spec.trials, "values": spec.values, "status": "failed", "error": _one_line(exc),
           "rows": [], "finished_utc": _now(), "worker": ""}
    d = out / "runs" / spec.run_id
    try:
        d.mkdir(parents=True, exist_ok=True)
        write_text_atomic(d / RESULT, json.dumps(res, indent=2, default=json_default) + "\n")
    except OSError:
        pass
    return res


# ----------------------------------------------------------------------------- results


def columns(sw: Sweep) -> list[str]:
    """The table's columns, in order; :data:`TIMING_COLUMNS` last."""
    return list(ID_COLUMNS) + list(sw.keys) + list(TRIAL_COLUMNS) + list(METRIC_COLUMNS) + list(TIMING_COLUMNS)


def results_table(sw: Sweep, results: Mapping[str, dict]) -> list[dict]:
    """A row per run and trial, in the sweep's order (runs, then trials)."""
    rows = []
    for spec in sw.runs:
        res = results.get(spec.run_id) or {"status": "not run", "error": "", "rows": []}
        given = {r["trial"]: r for r in res.get("rows", [])}
        for k in range(1, spec.trials + 1):
            r = given.get(k) or {"status": res["status"], "error": res.get("error", "")}
            row = {"run_id": spec.run_id, "controller": spec.controller, **{key: spec.values[key] for key in sw.keys},
                   "trial": k, "status": r["status"], "error": r.get("error", "") or ""}
            for c in METRIC_COLUMNS + TIMING_COLUMNS:
                row[c] = r.get(c, math.nan)
            row["run_wall_s"] = res.get("wall_s", math.nan)
            rows.append(row)
    return rows


def _cell(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float, str)):
        return str(v) if not isinstance(v, float) else repr(v)
    return json.dumps(v, default=json_default)


def write_table(rows: list[dict], out: Path, sw: Sweep) -> list[Path]:
    """``results.csv`` and ``results.h5`` (a dataset per column in ``/results``), atomically."""
    cols = columns(sw)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in cols])
    write_text_atomic(out / "results.csv", buf.getvalue())
    h5 = out / "results.h5"
    tmp = out / f".results.h5.{uuid.uuid4().hex[:8]}.tmp"
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["schema"] = "lmpc.sweep_results"
            f.attrs["sweep_yaml"] = sw.text
            f.attrs["timing_columns"] = list(TIMING_COLUMNS)
            g = f.create_group("results")
            g.attrs["columns"] = cols
            for c in cols:
                g.create_dataset(c, data=_column(r.get(c) for r in rows))
        os.replace(tmp, h5)
    finally:
        tmp.unlink(missing_ok=True)
    return [out / "results.csv", h5]


def _column(values) -> np.ndarray:
    vals = list(values)
    if vals and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in vals):
        return np.asarray(vals, dtype=np.int64)
    if vals and all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
                    or v is None for v in vals):
        return np.asarray([math.nan if v is None else float(v) for v in vals], dtype=np.float64)
    return np.asarray([_cell(v) for v in vals], dtype=h5py.string_dtype())


def read_table(path: str | Path) -> list[dict]:
    """The rows of ``results.csv`` as dicts of strings."""
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def same_results(a: str | Path, b: str | Path, ignore: Sequence[str] = TIMING_COLUMNS) -> list[str]:
    """The differences between two ``results.csv`` apart from the ``ignore`` columns ([] if none)."""
    ra, rb = read_table(a), read_table(b)
    if len(ra) != len(rb):
        return [f"{len(ra)} rows against {len(rb)}"]
    diffs = []
    for i, (x, y) in enumerate(zip(ra, rb)):
        if list(x) != list(y):
            return [f"columns differ: {list(x)} against {list(y)}"]
        for c in x:
            if c not in ignore and x[c] != y[c]:
                diffs.append(f"row {i + 1} {c}: {x[c]} against {y[c]}")
    return diffs


# ----------------------------------------------------------------------------- summary.md and plots


def _groups(rows: list[dict], sw: Sweep) -> dict[tuple, list[dict]]:
    """Rows by (controller, the swept values but the seed, trial): the spread is over seeds."""
    keys = [k for k in sw.keys if k != "seed"]
    out: dict[tuple, list[dict]] = {}
    for r in rows:
        g = (r["controller"], *(_short(r[k]) for k in keys), r["trial"])
        out.setdefault(g, []).append(r)
    return out


def _stats(vals: list[float]) -> tuple[float, float, float]:
    a = np.asarray([v for v in vals if isinstance(v, (int, float)) and math.isfinite(v)], dtype=float)
    if a.size == 0:
        return math.nan, math.nan, math.nan
    return float(np.mean(a)), float(np.min(a)), float(np.max(a))


def _f(v: float, spec: str = ".2f") -> str:
    return "-" if v is None or not math.isfinite(v) else format(v, spec)


def summary_markdown(rows: list[dict], sw: Sweep, summary: dict, figures: Sequence[Path] = ()) -> str:
    """The sweep's summary: counts, errors per swept value and trial (spread over seeds), failures."""
    keys = [k for k in sw.keys if k != "seed"]
    spread = "seeds" if "seed" in sw.keys else "runs"
    lines = [f"# Sweep: {sw.source}", "",
             f"Base config {sw.base}; controllers {', '.join(sw.controllers)}; {sw.trials} trials per run "
             f"(trial 1 without learning); plant {sw.plant}; swept: {', '.join(sw.keys)}.", "",
             f"{summary['runs']} runs: {summary['completed']} completed, {summary['aborted']} aborted, "
             f"{summary['failed']} failed; {summary['ran']} run now, {summary['skipped']} finished before. "
             f"Wall time {summary['wall_s']:.1f} s.", "",
             f"## Tracking error per trial (mean and range over {spread})", "",
             "| controller | " + "".join(f"{k} | " for k in keys) + f"trial | {spread} completed "
             "| RMS xy mean (mm) | RMS xy min-max (mm) | max xy mean (mm) | solve median (us) | solve p99 (us) |",
             "|---|" + "---|" * len(keys) + "---|---|---|---|---|---|---|"]
    for g, rs in _groups(rows, sw).items():
        ok = [r for r in rs if r["status"] == "completed"]
        rms = _stats([r["rms_xy_mm"] for r in ok])
        mx = _stats([r["max_xy_mm"] for r in ok])
        sm = _stats([r["solve_median_us"] for r in ok])
        sp = _stats([r["solve_p99_us"] for r in ok])
        lines.append(f"| {g[0]} | " + "".join(f"{v} | " for v in g[1:-1]) + f"{g[-1]} | {len(ok)}/{len(rs)} "
                     f"| {_f(rms[0])} | {_f(rms[1])}-{_f(rms[2])} | {_f(mx[0])} | {_f(sm[0], '.1f')} "
                     f"| {_f(sp[0], '.1f')} |")
    notdone, seen = [], set()
    for row in rows:
        if row["status"] in ("aborted", "failed") and (row["run_id"], row["status"]) not in seen:
            seen.add((row["run_id"], row["status"]))  # a failed run's rows all carry its one error
            notdone.append(row)
    if notdone:
        specs = {spec.run_id: spec for spec in sw.runs}
        lines += ["", "## Runs not completed", "", "| run | controller | values | trial | status | error |",
                  "|---|---|---|---|---|---|"]
        for row in notdone:
            spec = specs[row["run_id"]]
            vals = ", ".join(f"{k}={_short(v)}" for k, v in spec.values.items())
            trial = row["trial"] if row["status"] == "aborted" else "-"
            lines.append(f"| {spec.run_id} | {spec.controller} | {vals} | {trial} | {row['status']} "
                         f"| {row['error'].replace('|', '/')} |")
    lines += ["", "Solve times are wall times of one controller step in the flight loop (median and p99 of "
              "each flight; the table's mean over the runs). The table: results.csv, results.h5 (a row per run "
              "and trial); each run's artifacts: runs/<run id>/ (config.yaml, trial_K/, summary.md)."]
    if figures:
        lines += [""] + [f"![{Path(p).stem}]({Path(p).name})" for p in figures]
    return "\n".join(lines) + "\n"


def _numeric(values: list) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def plot_sweep(rows: list[dict], sw: Sweep, out: Path) -> list[Path]:
    """``error_vs_<key>.png`` for each swept key but the seed (the seed alone if only it is swept):
    per controller a panel, per trial a line of the median RMS xy error over the other values
    (seeds and other keys) with their min-max band."""
    keys = [k for k in sw.keys if k != "seed"] or list(sw.keys)
    ok = [r for r in rows if r["status"] == "completed" and math.isfinite(r["rms_xy_mm"])]
    written: list[Path] = []
    if not ok:
        return written
    with style.style_context():
        for key in keys:
            values = []
            for r in rows:
                if _short(r[key]) not in [_short(v) for v in values]:
                    values.append(r[key])
            numeric = _numeric(values)
            if numeric:
                values = sorted(values)
            labels = [_short(v) for v in values]
            xs = values if numeric else list(range(len(values)))
            ctrls = list(sw.controllers)
            fig = style.new_figure(style.SINGLE * min(len(ctrls), 2) + 0.3, 2.6 * -(-len(ctrls) // 2))
            axes = np.atleast_1d(fig.subplots(-(-len(ctrls) // 2), min(len(ctrls), 2), squeeze=False)).ravel()
            for ax in axes[len(ctrls):]:
                ax.set_visible(False)
            import matplotlib

            cmap = matplotlib.colormaps[style.TRIAL_CMAP]
            for ax, c in zip(axes, ctrls):
                for k in range(1, sw.trials + 1):
                    med, lo, hi, xk = [], [], [], []
                    for x, lab in zip(xs, labels):
                        a = [r["rms_xy_mm"] for r in ok if r["controller"] == c and r["trial"] == k
                             and _short(r[key]) == lab]
                        if a:
                            xk.append(x)
                            med.append(float(np.median(a)))
                            lo.append(min(a))
                            hi.append(max(a))
                    if not xk:
                        continue
                    color = cmap(0.35 + 0.65 * (k - 1) / max(sw.trials - 1, 1))
                    ax.fill_between(xk, lo, hi, color=color, alpha=0.2, lw=0)
                    ax.plot(xk, med, marker="o", ms=3, color=color, label=f"trial {k}")
                ax.set_title(c)
                ax.set_xlabel(key)
                ax.set_ylabel("RMS xy error (mm)")
                if not numeric:
                    ax.set_xticks(xs, labels)
                ax.legend(fontsize="small")
            stem = "error_vs_" + "".join(ch if ch.isalnum() or ch in "._-" else "_" for ch in key)
            written += style.save(fig, out, stem, pdf=False)
    return written
