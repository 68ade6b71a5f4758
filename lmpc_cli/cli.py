"""The ``lmpc`` command line: parse, validate, call one stage, report.

Exit codes: 0 success; 2 bad input (config, model, trajectory or artifact),
with a one-line ``error:`` message naming the file, the field and the
problem; 1 a failure at run time (an aborted flight, a numerical fault).
``lmpc --debug CMD`` shows the traceback as well.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Annotated, Callable, Optional

import numpy as np
import typer

from . import __version__
from . import artifacts as art
from . import codegen as cg
from . import plots
from .bench import config_setup, format_bench, run_bench
from .benchmarks.scaling import QUICK as SCALING_QUICK
from .benchmarks.scaling import format_scaling, plot_scaling, scaling_bench
from .compare import compare_markdown, run_compare
from .config import load_config, write_config_variant
from .controllers import NAMES as CONTROLLERS
from .controllers import summary
from .errors import ConfigError, LmpcError, RunTimeFailure
from .metrics import (disturbance_figures, disturbance_units, display_unit, flight_state_errors, median_p99,
                      state_units_of)
from .export import FORMATS as EXPORT_FORMATS
from .export import export as run_export
from .sitl import serve
from .plants import mavlink as mv
from .sitl_mavlink import serve as serve_mavlink
from .sweep import SweepProgress, run_sweep
from .solvers import SOLVERS
from .stages import check_plan, config_of, describe, run_fly, run_generate, run_learn, run_report

try:  # recent typer carries its own copy of click
    from typer._click.exceptions import UsageError
except ImportError:  # pragma: no cover - typer on click
    from click.exceptions import UsageError

app = typer.Typer(
    name="lmpc",
    help="Laguerre-parametrized infinite-horizon MPC with iterative learning "
         "(Sferrazza, Muehlebach, D'Andrea). Stages: generate -> fly -> learn -> generate.",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)

_state = {"debug": False}


def _version(value: bool) -> None:
    if value:
        typer.echo(f"lmpc {__version__}")
        raise typer.Exit(0)


@app.callback()
def main(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks on errors.")] = False,
) -> None:
    """lmpc: parametrized MPC trajectory tracking with iterative learning."""
    _state["debug"] = debug


def _run(fn: Callable[[], object]) -> object:
    """Run a stage; turn the project's errors into one line and an exit code."""
    try:
        return fn()
    except (LmpcError, RunTimeFailure) as exc:  # bad input: 2; a failure at run time: 1
        if _state["debug"]:
            raise
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2 if isinstance(exc, LmpcError) else 1)
    except KeyboardInterrupt:
        typer.echo("error: interrupted", err=True)
        raise typer.Exit(130)
    except OSError as exc:
        if _state["debug"]:
            raise
        where = f"{exc.filename}: " if exc.filename else ""
        typer.echo(f"error: {where}{exc.strerror or exc}", err=True)
        raise typer.Exit(2)
    except Exception as exc:  # a bug of ours: still one line, the traceback with --debug
        if _state["debug"]:
            raise
        typer.echo(f"error: internal error ({type(exc).__name__}: {exc}); rerun with --debug and report it",
                   err=True)
        raise typer.Exit(1)


class _Bar:
    """A progress bar on stderr (silent when ``quiet``)."""

    def __init__(self, label: str, quiet: bool = False):
        self.label, self.quiet, self.bar, self.done = label, quiet, None, 0

    def __call__(self, done: int, total: int) -> None:
        if self.quiet:
            return
        if self.bar is None:
            self.bar = typer.progressbar(length=total, label=self.label, file=sys.stderr)
            self.bar.__enter__()
        self.bar.update(done - self.done)
        self.done = done
        if done >= total:
            self.close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None


Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")]


def _either(names: list[str], last: str) -> str:
    """'a', 'b' <last> 'c'."""
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} {last} {names[-1]}"


def _controller_help() -> str:
    """``lmpc fly --controller``'s help: the names of :data:`lmpc_cli.controllers.NAMES`, each with
    its :func:`lmpc_cli.controllers.summary`; the first is the paper's, the others its baselines."""
    def said(name: str) -> str:
        what = summary(name)
        what = what[:1].lower() + what[1:] if what[1:2].islower() else what
        return f"'{name}'" + (f" ({what})" if what else "")

    first, *rest = [said(n) for n in CONTROLLERS]
    return f"{first}, or the baselines {_either(rest, 'and')}." if rest else f"{first}."


CONTROLLER_HELP = _controller_help() + " Or c:DIR, the C library lmpc codegen wrote to DIR."
SOLVER_HELP = f"{_either([repr(n) for n in SOLVERS], 'or')} (default: config)."


@app.command()
def generate(
    config: Annotated[Path, typer.Argument(help="Experiment config (YAML).")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Plan file to write (lmpc.plan, HDF5).")],
    disturbance: Annotated[Optional[Path], typer.Option(
        "--disturbance", help="Learned disturbance (lmpc.learned) to replan with, eq. (40).")] = None,
    strict: Annotated[bool, typer.Option(help="Refuse implausible settings (the warnings of docs/config.md): "
                                              "exit 2, no plan written.")] = False,
    quiet: Quiet = False,
) -> None:
    """Turn a desired trajectory into a feasible plan (Section III, eqs. 13-24; 40)."""
    bar = _Bar("generate", quiet)
    plan = _run(lambda: run_generate(config, out, disturbance, progress=bar, strict=strict,
                                     warn=lambda w: (bar.close(), typer.echo(f"warning: {w}", err=True))))
    bar.close()
    st = plan.stats
    msg = (f"wrote {out}: {plan.N} intervals, K={plan.t.size} samples, "
           f"dynamics residual {st['dynamics_residual']:.1e}, generation {st['generation_time_s']:.2f} s")
    if "rms_xy_task_m" in st:
        msg += f", fit RMS xy {1e3 * st['rms_xy_task_m']:.3f} mm (max {1e3 * st['max_xy_task_m']:.3f} mm)"
    else:  # a model without x, y: the fit of each specified state, in its unit
        msg += _fit_figures(plan)
    typer.echo(msg)


def _fit_figures(plan: art.Plan) -> str:
    """``, fit RMS p 0.12 mm, v 3.4 mm/s`` from a plan's ``rms_fit`` (per specified state, SI)."""
    names = [n for n in str(plan.stats.get("rms_fit_states", "")).split(",") if n]
    rms = np.atleast_1d(np.asarray(plan.stats.get("rms_fit", []), dtype=float))
    if not names or rms.size != len(names):
        return ""
    model = plan.model
    units = dict(zip(model.state_names, state_units_of(model.state_names, model.state_units)))
    parts = []
    for name, r in zip(names, rms):
        scale, unit = display_unit(units.get(name, ""))
        parts.append(f"{name} {scale * r:.3g}{' ' + unit if unit else ''}")
    return ", fit RMS " + ", ".join(parts)


@app.command()
def fly(
    plan: Annotated[Path, typer.Argument(help="Plan file (lmpc.plan).")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Flight log to write (lmpc.flight, HDF5).")],
    plant: Annotated[str, typer.Option(help="'sim' (simulated vehicle), 'linear' (the model itself), "
                                            "udp://HOST:PORT (a vehicle on the network link, docs/protocol.md) "
                                            "or mavlink://HOST:PORT (a PX4 vehicle, docs/px4.md).")] = "sim",
    controller: Annotated[str, typer.Option(help=CONTROLLER_HELP)] = "pmpc",
    solver: Annotated[Optional[str], typer.Option(help=SOLVER_HELP)] = None,
    seed: Annotated[Optional[int], typer.Option(min=0, max=2**63 - 1, help="Seed of the noise (default: "
                                                                          "1000 seed + trial).")] = None,
    trial: Annotated[int, typer.Option(min=1, max=2**63 - 1, help="Trial number recorded in the log.")] = 1,
    config: Annotated[Optional[Path], typer.Option(
        help="Config for the simulator and controller (default: the one embedded in the plan).")] = None,
    ideal: Annotated[bool, typer.Option(help="No repeatable disturbance and no noise.")] = False,
    rt_priority: Annotated[Optional[int], typer.Option(min=1, max=99, help="SCHED_FIFO priority of the "
                                                                             "udp:// or mavlink:// loop, if "
                                                                             "permitted (recorded in the log).")] = None,
    handshake_timeout: Annotated[float, typer.Option(min=0.1, help="Seconds to wait for the vehicle's "
                                                                    "first state (udp://).")] = 3.0,
    hold: Annotated[Optional[str], typer.Option(
        help="Fault injection T0:N: the controller stalls at T0 (s) for N periods and the command in "
             "force stays applied; recorded in the log.")] = None,
    aborted_out: Annotated[Optional[Path], typer.Option(
        help="Write the log of an aborted flight here instead of to -o, and remove -o: -o then only "
             "ever holds a completed flight (make trials: flight.aborted.h5).")] = None,
    autopilot: Annotated[Optional[str], typer.Option(help="mavlink://: 'px4' (offboard, docs/px4.md) or "
                                                          "'ardupilot' (GUIDED_NOGPS, docs/ardupilot.md); "
                                                          "default px4.")] = None,
    safe_mode: Annotated[Optional[str], typer.Option(help="mavlink://: the mode an aborted flight commands, "
                                                          "'land' or 'hold'; default land.")] = None,
    start_tolerance: Annotated[Optional[float], typer.Option(help="mavlink://: how far (m) the vehicle may be "
                                                                  "from the plan's start; default 0.5.")] = None,
    pre_stream: Annotated[Optional[float], typer.Option(help="mavlink://: seconds of hover setpoints before the "
                                                             "mode switch; default 1.2 (px4), 0 (ardupilot: none needed).")]
    = None,
    quiet: Quiet = False,
) -> None:
    """Track a plan in closed loop with the parametrized MPC (Section IV, eqs. 25-28, 41)."""
    bar = _Bar("fly", quiet)
    fl = _run(lambda: run_fly(plan, out, plant=plant, controller=controller, solver=solver, seed=seed,
                              trial=trial, config=config, ideal=ideal, progress=bar,
                              rt_priority=rt_priority, handshake_timeout_s=handshake_timeout, hold=hold,
                              aborted_out=aborted_out, safe_mode=safe_mode, start_tolerance_m=start_tolerance,
                              prestream_s=pre_stream, autopilot=autopilot))
    bar.close()
    written = aborted_out if fl.status != "completed" and aborted_out is not None else out
    msg = f"wrote {written}: {fl.status}, {fl.t.size} steps"
    if fl.t.size:
        msg += _errors_vs_plan(fl, plan)
        solve_median, solve_p99 = median_p99(fl.solve_s)
        msg += (f", solve median {1e6 * solve_median:.0f} us p99 "
                f"{1e6 * solve_p99:.0f} us, non-converged {fl.n_nonconverged}")
        if plant.startswith(("udp://", "mavlink://")):
            ex = fl.extra
            msg += (f", deadline misses {int(np.sum(fl.deadline_miss))}, jitter p99 "
                    f"{1e3 * float(ex.get('jitter_p99_s', float('nan'))):.2f} ms, packets missing "
                    f"{ex.get('packets_missing', 'n/a')}")
    typer.echo(msg)
    if rt_priority is not None and plant.startswith(("udp://", "mavlink://")) and int(fl.extra.get("rt_priority", -1)) < 0:
        typer.echo(f"warning: --rt-priority {rt_priority}: SCHED_FIFO was not permitted (it needs root or "
                   "CAP_SYS_NICE, and an RT budget in a container); the loop ran at normal priority", err=True)
    if fl.status != "completed":
        typer.echo(f"error: flight aborted: {fl.status_reason}", err=True)
        raise typer.Exit(1)


def _errors_vs_plan(fl, plan_path: Path) -> str:
    """``, RMS error vs plan: xy 11.43 mm, z 3.2 mm, yaw 0.05 deg``: per state the trajectory
    specifies (lmpc_cli.metrics.flight_state_errors), in its display unit."""
    try:
        errors = flight_state_errors(fl, art.read_plan(plan_path))
    except LmpcError:
        return ""
    parts = []
    for group, e in errors.items():
        if "rms_ref" in e:
            scale, unit = display_unit(e["unit"])
            value = f"{scale * e['rms_ref']:.2f}" if unit == "mm" else f"{scale * e['rms_ref']:.3g}"
            parts.append(f"{group} {value}" + (f" {unit}" if unit else ""))
    return f", RMS error vs plan: {', '.join(parts)}" if parts else ""


@app.command("codegen")
def codegen_cmd(
    plan: Annotated[Path, typer.Argument(help="Plan file (lmpc.plan).")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Directory to write the C library to (created).")],
    config: Annotated[Optional[Path], typer.Option(
        help="Config for the controller's tuning (default: the one embedded in the plan).")] = None,
    precision: Annotated[str, typer.Option(help="'double' or 'float' (the C type lmpc_real).")] = "double",
    tables: Annotated[str, typer.Option(help="The plan's data: 'compact' (per-interval coefficients and the "
                                             "shift matrices of (27)), 'full' (every step's) or 'auto' "
                                             "(the smaller).")] = "auto",
) -> None:
    """Export the tracking controller as dependency-free C99 (docs/codegen.md); fly it with --controller c:DIR."""
    def run() -> dict:
        p = art.read_plan(plan)
        check_plan(p, plan)
        cfg = load_config(config) if config is not None else config_of(plan, p.config_yaml)
        return cg.export(p, cfg, out, plan_path=plan, precision=precision, tables=tables)

    rep = _run(run)
    typer.echo(f"wrote {out}: lmpc.h, lmpc.c, lmpc_data.c, main.c, Makefile ({rep['precision']}, {rep['tables']} "
               f"tables, {rep['const_bytes_total']} B of constant data, {rep['ram_bytes_static']} B of static RAM); "
               f"build with make -C {out}")


@app.command()
def learn(
    flight: Annotated[Path, typer.Argument(help="Flight log (lmpc.flight).")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Estimate to write (lmpc.learned, HDF5).")],
    prior: Annotated[Optional[Path], typer.Option(help="Previous trial's estimate (lmpc.learned).")] = None,
) -> None:
    """Update the trial-domain Kalman filter and fit eta_v (Section V, eqs. 29-39)."""
    lr = _run(lambda: run_learn(flight, out, prior))
    model = art.read_flight(flight).model
    units = disturbance_units(lr.G, model.state_names, model.state_units)
    figs = ", ".join(f"{v:.3g}" + (f" {u}" if u else "") + (f" ({ch})" if len(units) > 1 else "")
                     for ch, v, u in disturbance_figures(lr.v_mean, units))
    typer.echo(f"wrote {out}: trial {lr.trial}, {lr.eta_v.shape[0]} pieces of {lr.T_v:g} s, max |v| {figs}")


@app.command()
def plot(
    artifact: Annotated[Path, typer.Argument(help="A plan or flight file.")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Folder for the PNG files.")],
    plan: Annotated[Optional[Path], typer.Option(help="The plan of a flight (for the desired path).")] = None,
    pdf: Annotated[bool, typer.Option(help="Also write PDF files.")] = False,
) -> None:
    """Draw a plan (Figure 2 analogue, xy path, inputs) or a flight (paths, states, inputs, timing)."""
    def go():
        schema = art.schema_of(artifact)
        if schema == art.PLAN:
            art.read_plan(artifact)
            return plots.plot_plan(artifact, out, pdf=pdf)
        if schema == art.FLIGHT:
            art.read_flight(artifact)
            return plots.plot_flight(artifact, out, plan_path=plan, pdf=pdf)
        raise LmpcError(f"{artifact}: lmpc plot draws plans and flights, not {schema}")

    paths = _run(go)
    for p in paths:
        typer.echo(str(p))


@app.command()
def report(
    run_dir: Annotated[Path, typer.Argument(help="Trial-loop folder with trial_K/ subfolders.")],
    pdf: Annotated[bool, typer.Option(help="Also write PDF files.")] = False,
    trials: Annotated[Optional[int], typer.Option(
        min=1, help="Only trials 1..N (make trials passes its TRIALS): later trial folders of an "
                    "earlier, longer loop are listed as ignored.")] = None,
) -> None:
    """Summarize a trial loop: summary.json, summary.md, Figure 4 analogue and error per trial."""
    summary = _run(lambda: run_report(run_dir, pdf=pdf, trials=trials))
    typer.echo((run_dir / "summary.md").read_text())
    for p in summary["figures"]:
        typer.echo(p)


@app.command()
def info(artifact: Annotated[Path, typer.Argument(help="Any lmpc artifact.")]) -> None:
    """Print the key facts and checks of an artifact as JSON."""
    d = _run(lambda: describe(artifact))
    typer.echo(json.dumps(d, indent=2, default=_json_value))


def _json_value(v):
    """numpy scalars and arrays as JSON: booleans as true/false (not 0.0), integers as integers."""
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.ndarray):
        return v.tolist()
    return float(v)


@app.command()
def bench(
    json_out: Annotated[bool, typer.Option("--json", help="Machine-readable output.")] = False,
    quick: Annotated[bool, typer.Option(help="A smaller run (for smoke tests).")] = False,
    scaling: Annotated[bool, typer.Option(help="GFDG time as s grows (3-10) and dmpc time as its horizon "
                                                "grows, with the fitted growth rates.")] = False,
    seed: Annotated[int, typer.Option(min=0)] = 0,
    s: Annotated[Optional[int], typer.Option("--s", min=1, max=30, help="Online basis size (default 12, the "
                                                                      "config default for the paper's s = 5).")] = None,
    t_constraints: Annotated[Optional[str], typer.Option(help="Online constraint instants: gauss-radau "
                                                              "(default) or gauss-laguerre (the paper's).")] = None,
    config: Annotated[Optional[Path], typer.Option(
        help="Benchmark this experiment's model and online problem (its controller section: s, "
             "t_constraints, Q, R, Ts, tol; --s and --t-constraints override) instead of the Flying "
             "Platform's.")] = None,
    out: Annotated[Optional[Path], typer.Option(
        "-o", "--out", help="With --scaling: also write scaling.json, scaling.md and scaling.png "
                            "into this folder.")] = None,
    quiet: Quiet = False,
) -> None:
    """Time GFDG against the reference solvers (closed-loop regulation and cold solves)."""
    bar = _Bar("bench", quiet or json_out)
    if scaling and config is not None:
        typer.echo("error: --config: not with --scaling (the scaling study is the paper's circle)", err=True)
        raise typer.Exit(2)
    if scaling:
        res = _run(lambda: scaling_bench(seed=seed, progress=bar, **(SCALING_QUICK if quick else {})))
        bar.close()
        text = format_scaling(res)
        typer.echo(json.dumps(res, indent=2, default=float) if json_out else text)
        if out is not None:
            def write() -> Path:
                out.mkdir(parents=True, exist_ok=True)
                art.write_text_atomic(out / "scaling.json", json.dumps(res, indent=2, default=float) + "\n")
                art.write_text_atomic(out / "scaling.md", text)
                return plot_scaling(res, out / "scaling.png")

            typer.echo(str(_run(write)), err=True)
        return
    if out is not None:
        typer.echo("error: --out: only with --scaling", err=True)
        raise typer.Exit(2)
    kw = dict(n_closed=10, duration=1.0, n_cold=100, cvxpy_cold=20, warm_modes=5) if quick else {}

    def go():
        setup = config_setup(load_config(config)) if config is not None else {}
        if s is not None:
            setup["s"] = s
        if t_constraints is not None or "t_constraints" not in setup:
            setup["t_constraints"] = t_constraints or "gauss-radau"
        res = run_bench(seed=seed, progress=bar, **setup, **kw)
        if config is not None:
            res["setup"]["config"] = str(config)
        return res

    res = _run(go)
    bar.close()
    typer.echo(json.dumps(res, indent=2, default=float) if json_out else format_bench(res))


@app.command()
def sitl(
    port: Annotated[int, typer.Option(min=0, max=65535, help="UDP port to listen on (0: any free port).")],
    config: Annotated[Path, typer.Option(help="Config naming the vehicle and simulation.")],
    host: Annotated[str, typer.Option(help="Address to bind.")] = "127.0.0.1",
    seed: Annotated[int, typer.Option(min=0, help="Seed of the noise and the link impairments.")] = 0,
    loss: Annotated[float, typer.Option(min=0.0, max=0.99, help="Fraction of datagrams dropped.")] = 0.0,
    delay: Annotated[float, typer.Option(min=0.0, help="Added one-way delay, s.")] = 0.0,
    jitter: Annotated[float, typer.Option(min=0.0, help="Half-width of the uniform delay jitter, s.")] = 0.0,
    impair_commands: Annotated[bool, typer.Option(help="Also impair the incoming commands.")] = False,
    failsafe_periods: Annotated[int, typer.Option(min=1, help="Periods without a command before the "
                                                              "vehicle holds hover trim.")] = 3,
    disarm_after: Annotated[float, typer.Option(min=0.0, help="Seconds without a command before it "
                                                               "disarms.")] = 0.5,
    duration: Annotated[Optional[float], typer.Option(min=0.0, help="Stop after this many s.")] = None,
    ideal: Annotated[bool, typer.Option(help="No repeatable disturbance and no noise.")] = False,
    rt_priority: Annotated[Optional[int], typer.Option(min=1, max=99, help="SCHED_FIFO priority, if "
                                                                             "permitted.")] = None,
    protocol: Annotated[str, typer.Option(help="'udp' (docs/protocol.md) or 'mavlink' (a simulated PX4, "
                                               "docs/px4.md).")] = "udp",
    com_of_loss_t: Annotated[float, typer.Option(min=0.0, help="mavlink: seconds without setpoints before "
                                                               "the failsafe (PX4's COM_OF_LOSS_T).")] = 1.0,
    failsafe: Annotated[str, typer.Option(help="mavlink, px4: COM_OBL_RC_ACT, 'land' or 'hold'.")] = "land",
    com_fail_act_t: Annotated[float, typer.Option(min=0.0, help="mavlink, px4: seconds in Hold before the "
                                                                "failsafe action (PX4's COM_FAIL_ACT_T).")] = 5.0,
    autopilot: Annotated[str, typer.Option(help="mavlink: the simulated autopilot, 'px4' (offboard) or "
                                                "'ardupilot' (Copter GUIDED_NOGPS).")] = "px4",
    guid_timeout: Annotated[float, typer.Option(help="mavlink, ardupilot: GUID_TIMEOUT, s (0.1-5).")] = 3.0,
    guid_options: Annotated[int, typer.Option(min=0, help="mavlink, ardupilot: GUID_OPTIONS (bit 3, 8: "
                                                          "SET_ATTITUDE_TARGET thrust is thrust).")] = 8,
) -> None:
    """Run the simulated vehicle as a separate real-time process speaking the UDP protocol or MAVLink."""
    def go():
        cfg = load_config(config)
        if protocol not in ("udp", "mavlink"):
            raise ConfigError(f"--protocol: expected 'udp' or 'mavlink', got {protocol!r}")
        if protocol == "mavlink":
            mv.autopilot(autopilot)
            if not 0.1 <= guid_timeout <= 5.0:
                raise ConfigError(f"--guid-timeout: ArduPilot's GUID_TIMEOUT range is 0.1..5 s, got {guid_timeout:g}")
        elif autopilot != "px4":
            raise ConfigError("--autopilot: only for --protocol mavlink")
        if protocol == "mavlink":
            return serve_mavlink(cfg, port, host=host, seed=seed, loss=loss, delay=delay, jitter=jitter,
                                 duration=duration, ideal=ideal, impair_commands=impair_commands,
                                 com_of_loss_t=com_of_loss_t, failsafe=failsafe, com_fail_act_t=com_fail_act_t,
                                 autopilot=autopilot, guid_timeout=guid_timeout, guid_options=guid_options,
                                 rt_priority=rt_priority,
                                 ready=lambda h, p: typer.echo(f"lmpc sitl: listening on mavlink://{h}:{p} "
                                                               "(Ctrl-C to stop)", err=True))
        return serve(cfg, port, host=host, seed=seed, loss=loss, delay=delay, jitter=jitter,
                     duration=duration, ideal=ideal, impair_commands=impair_commands,
                     failsafe_periods=failsafe_periods, disarm_after_s=disarm_after, rt_priority=rt_priority,
                     ready=lambda h, p: typer.echo(f"lmpc sitl: listening on udp://{h}:{p} (Ctrl-C to stop)",
                                                   err=True))

    stats = _run(go)
    typer.echo(json.dumps(stats, indent=2, default=str))


@app.command()
def export(
    artifact: Annotated[Path, typer.Argument(help="A flight, plan or learned file (HDF5).")],
    out: Annotated[Path, typer.Option("-o", "--out", help="File to write (.mcap or .csv).")],
    fmt: Annotated[str, typer.Option("--format", help=f"{' or '.join(EXPORT_FORMATS)}: MCAP with JSON-schema "
                                                      "channels (Foxglove), or CSV (PlotJuggler, spreadsheets).")] = "mcap",
) -> None:
    """Export an artifact's time series to MCAP (Foxglove) or CSV."""
    res = _run(lambda: run_export(artifact, out, fmt))
    counts = res.get("channels")
    what = (f"{len(counts)} channels, {sum(counts.values())} messages" if counts is not None
            else f"{res['rows']} rows, {res['columns']} columns")
    typer.echo(f"wrote {res['out']}: {what}")


@app.command()
def compare(
    config: Annotated[Path, typer.Argument(help="Experiment config (YAML).")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Folder for compare.md, compare.json and plots.")],
    trials: Annotated[int, typer.Option(min=1, help="Trials with learning per controller.")] = 6,
    controllers: Annotated[str, typer.Option(help=f"Comma-separated: {', '.join(CONTROLLERS)}.")] = "pmpc,dmpc,lqr",
    plant: Annotated[str, typer.Option(help="'sim' or 'linear', as lmpc fly --plant.")] = "sim",
    trajectory: Annotated[Optional[str], typer.Option(
        help="JSON mapping replacing the config's trajectory section; the variant config is written "
             "to OUT/config.yaml.")] = None,
    plot: Annotated[bool, typer.Option(help="Write compare_xy.png.")] = True,
) -> None:
    """Fly the experiment with each controller, without and with learning, and tabulate."""
    def go():
        path = config
        if trajectory is not None:
            try:
                section = json.loads(trajectory)
            except json.JSONDecodeError as exc:
                raise ConfigError(f"--trajectory: not JSON: {exc}") from None
            if not isinstance(section, dict):
                raise ConfigError(f"--trajectory: expected a JSON mapping, got {trajectory!r}")
            out.mkdir(parents=True, exist_ok=True)
            art.check_output(out / "config.yaml", inputs=(config,))
            path = write_config_variant(config, out / "config.yaml", trajectory=section)
        names = tuple(c.strip() for c in controllers.split(",") if c.strip())
        return run_compare(path, out, trials=trials, controllers=names, plant=plant, plot=plot,
                           log=lambda msg: typer.echo(msg, err=True))

    typer.echo(compare_markdown(_run(go)))


class _SweepBar:
    """The sweep's progress on stderr: a bar of the runs to run, with the runs done, failed
    and running and the time left (:class:`lmpc_cli.sweep.SweepProgress`); silent when ``quiet``
    but for warnings."""

    def __init__(self, quiet: bool = False):
        self.quiet, self.bar, self.shown = quiet, None, 0

    def __call__(self, state: SweepProgress) -> None:
        if self.quiet:
            return
        if self.bar is None:
            self.bar = typer.progressbar(length=max(state.total, 1), label="sweep", file=sys.stderr,
                                         show_eta=False, item_show_func=lambda line: line)
            self.bar.__enter__()
        finished = state.done + state.failed
        self.bar.current_item = state.line()  # shown after the bar (item_show_func)
        if finished > self.shown:
            self.bar.update(finished - self.shown)
        else:  # a run started: the same bar, other counts
            self.bar.render_progress()
        self.shown = finished

    def log(self, msg: str) -> None:
        if self.quiet and not msg.startswith("warning"):
            return
        if self.bar is not None and sys.stderr.isatty():
            sys.stderr.write("\r\033[K")  # the line above the bar
        typer.echo(msg, err=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None


@app.command()
def sweep(
    sweep_file: Annotated[Path, typer.Argument(help="Sweep file (YAML): base config, grid and/or samples of "
                                                    "config keys, controllers, trials (docs/sweep.md).")],
    out: Annotated[Path, typer.Option("-o", "--out", help="Folder for runs/<run id>/, results.csv, results.h5, "
                                                          "summary.md and the plots.")],
    scheduler: Annotated[Optional[str], typer.Option(
        help="A running Dask scheduler, tcp://HOST:8786 (default: a LocalCluster on this machine).")] = None,
    workers: Annotated[Optional[int], typer.Option(
        min=1, help="Worker processes of the LocalCluster, one thread each (default: the cores); with "
                    "--scheduler, wait until the cluster has this many.")] = None,
    plots: Annotated[bool, typer.Option(help="Write error_vs_<key>.png.")] = True,
    quiet: Quiet = False,
) -> None:
    """Run a study of the trial loop on Dask: every run one generate -> fly -> learn loop; reruns resume."""
    bar = _SweepBar(quiet)
    try:
        summary = _run(lambda: run_sweep(sweep_file, out, scheduler=scheduler, workers=workers, progress=bar,
                                         log=bar.log, plots=plots))
    finally:
        bar.close()
    typer.echo(f"wrote {out / 'results.csv'}, results.h5, summary.md: {summary['runs']} runs, "
               f"{summary['completed']} completed, {summary['aborted']} aborted, {summary['failed']} failed "
               f"({summary['skipped']} finished before), {summary['wall_s']:.1f} s")
    if summary["failed"]:
        typer.echo(f"error: {summary['failed']} runs failed (their errors: {out / 'summary.md'})", err=True)
        raise typer.Exit(1)


def entry(prog_name: str | None = None) -> None:
    """The ``lmpc`` console script: click's usage errors (a bad option value, a
    missing argument) become one ``error:`` line with exit code 2, like ours.
    ``prog_name`` names the program in messages (default: from ``sys.argv[0]``)."""
    try:
        code = app(standalone_mode=False, prog_name=prog_name)
    except UsageError as exc:
        ctx = getattr(exc, "ctx", None)
        where = f"{ctx.command_path}: " if ctx is not None else ""
        typer.echo(f"error: {where}{exc.format_message()}", err=True)
        _exit(2)
    except (typer.Abort, KeyboardInterrupt):
        typer.echo("error: interrupted", err=True)
        _exit(130)
    except typer.Exit as exc:
        _exit(getattr(exc, "exit_code", 1))
    _exit(code if isinstance(code, int) else 0)


def _exit(code: int) -> None:
    """Flush the standard streams and leave at once, skipping the interpreter's teardown.

    Every artifact is closed (and renamed into place) before a command returns; what is
    left is tearing down numpy, scipy, cvxpy and numba, about 0.4 s here: it would hold
    ``lmpc fly``'s exit after an abort past the half second a supervisor may allow.
    """
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe (``| head``) or a closed stream
            pass
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    entry()
