"""Figures of a flight: xy path, states, inputs and solver timing (:func:`plot_flight`).

Solver and step times are shown in microseconds.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from ..artifacts import Flight, read_flight, read_plan
from ..errors import ArtifactError
from .inputs import inputs_figure
from .style import (BLUE, DASH, DESIRED, DOUBLE, PALETTE, SINGLE, SKY, VERMILLION, display,
                    label_time_axes, legend_above, line_handle, make_outdir, mark_direction, mark_start,
                    names_of, new_figure, panel_grid, pretty, save, set_xy_axes, style_context, xy_index,
                    xy_scale)

if TYPE_CHECKING:
    from matplotlib.figure import Figure


_STATE_GROUPS = (
    ("position", ("x", "y", "z")),
    ("velocity", ("vx", "vy", "vz")),
    ("attitude", ("roll", "pitch", "yaw")),
    ("body rates", ("wx", "wy", "wz")),
)


def _state_groups(names: Sequence[str]) -> list[tuple[str, list[int]]]:
    groups, used = [], set()
    for title, members in _STATE_GROUPS:
        idx = [names.index(nm) for nm in members if nm in names]
        if len(idx) >= 2:
            groups.append((title, idx))
            used.update(idx)
    groups += [(pretty(nm), [i]) for i, nm in enumerate(names) if i not in used]
    return groups


def plot_flight(flight_path: str | os.PathLike, outdir: str | os.PathLike,
                plan_path: str | os.PathLike | None = None, pdf: bool = False) -> list[Path]:
    """Figures of one flight (an ``lmpc.flight`` file), optionally with its plan.

    Writes

    * ``flight_xy.png`` -- xy path flown (``x_true`` if present, else the
      estimate ``x``) against the plan at the flight times (``x_ref``) and,
      with a plan, the desired path (``desired/x``); only for models with
      states ``x`` and ``y``.
    * ``flight_states.png`` -- states over time (solid) with ``x_ref``
      (dashed), grouped into position, velocity, attitude and body rates.
    * ``flight_inputs.png`` -- applied inputs ``u`` with ``u_ref``, and the box
      ``[u_min, u_max]`` when a plan is given.
    * ``flight_timing.png`` -- histograms of ``timing/solve_s`` and
      ``timing/step_s`` (us) with median and 99th percentile.

    Names and units of states and inputs are the plan's model's, else the
    flight's ``model`` group's, else those of :mod:`lmpc_cli.frames`.

    Parameters
    ----------
    flight_path : path of the flight
    outdir : output folder, created if needed
    plan_path : path of the plan flown (for desired path, names and bounds), optional
    pdf : also write a PDF next to each PNG

    Returns
    -------
    list of Path : the files written.
    """
    fl = read_flight(flight_path)
    plan = read_plan(plan_path) if plan_path is not None else None
    n, m = fl.x.shape[1], fl.u.shape[1]
    if plan is not None and (plan.model.n, plan.model.m) != (n, m):
        raise ArtifactError(f"{flight_path}: {n} states and {m} inputs, but plan {plan_path} has "
                            f"{plan.model.n} and {plan.model.m}")
    names = names_of(plan.model if plan is not None else fl.model, n, m)
    x = fl.x_flown
    out = make_outdir(outdir)
    flown = "flown (true)" if fl.x_true is not None else "flown (estimate)"
    written: list[Path] = []
    with style_context():
        ij = xy_index(names.states)
        if ij is not None:
            ix, iy = ij
            cols = [ix, iy]
            scale, du = xy_scale(x[:, cols], fl.x_ref[:, cols])
            fig = new_figure(SINGLE, SINGLE)
            ax = fig.subplots()
            if plan is not None:
                ax.plot(scale * plan.desired_x[:, ix], scale * plan.desired_x[:, iy], **DESIRED,
                        label="desired", zorder=5)
            ax.plot(scale * fl.x_ref[:, ix], scale * fl.x_ref[:, iy], color=SKY, lw=1.6,
                    label="plan (feasible)", zorder=3)
            status = "" if fl.status in ("", "completed") else f", {fl.status}"
            ax.plot(scale * x[:, ix], scale * x[:, iy], color=VERMILLION, lw=0.9,
                    label=flown[:-1] + status + ")", zorder=4)
            mark_start(ax, scale * x[:, ix], scale * x[:, iy], VERMILLION)
            mark_direction(ax, scale * x[:, ix], scale * x[:, iy], VERMILLION)
            set_xy_axes(ax, du)
            legend_above(ax, len(ax.get_lines()))
            written += save(fig, out, "flight_xy", pdf)

        written += save(_states_figure(fl, names.states, names.state_units, flown), out, "flight_states", pdf)

        fig = inputs_figure(fl.t, fl.u, names.inputs, names.input_units,
                            None if plan is None else plan.model.u_min,
                            None if plan is None else plan.model.u_max, u_ref=fl.u_ref)
        written += save(fig, out, "flight_inputs", pdf)

        written += save(_timing_figure(fl, None if plan is None else plan.Ts), out, "flight_timing", pdf)
    return written


def _states_figure(fl: Flight, names: Sequence[str], units: Sequence[str], flown: str) -> Figure:
    """States over time, flown (solid) and ``x_ref`` (dashed), one panel per group."""
    x = fl.x_flown
    groups = _state_groups(names)
    fig, axes = panel_grid(len(groups), 2 if len(groups) > 1 else 1, 0.65, 1.55)
    for g, (title, idx) in enumerate(groups):
        ax = axes.flat[g]
        unit = units[idx[0]] if all(units[i] == units[idx[0]] for i in idx) else ""
        scale, du = display(unit, np.concatenate([x[:, idx], fl.x_ref[:, idx]]))
        for c, i in enumerate(idx):
            color = PALETTE[c % len(PALETTE)]
            ax.plot(fl.t, scale * x[:, i], color=color, lw=0.9, label=pretty(names[i]), zorder=3)
            ax.plot(fl.t, scale * fl.x_ref[:, i], color=color, lw=0.8, ls=DASH, alpha=0.9, zorder=4)
        if len(idx) > 1:
            legend_above(ax, len(idx), handlelength=1.6)
        ylabel = title if len(idx) > 1 else pretty(names[idx[0]])
        ax.set_ylabel(f"{ylabel} ({du})" if du else ylabel)
    label_time_axes(fig, axes, len(groups), fl.t)
    handles = [line_handle(color="0.3", lw=0.9), line_handle(color="0.3", lw=0.8, ls=DASH)]
    labels = [flown, "reference (plan)"]
    fig.legend(handles, labels, loc="outside upper center", ncol=len(handles))
    return fig


def _fmt_time(us: float) -> str:
    """A duration given in microseconds, in us below 1 ms, else in ms or s."""
    if us < 1e3:
        return f"{us:.3g} \u00b5s"
    if us < 1e6:
        return f"{us / 1e3:.3g} ms"
    return f"{us / 1e6:.3g} s"


def _timing_figure(fl: Flight, Ts: float | None) -> Figure:
    """Histograms of solver and control-step times with median and p99.

    Log-spaced bins on a log axis when the times spread over more than a
    factor 10 (a few saturated solves among fast ones); the controller period
    ``Ts`` is marked on the step-time panel when it is within reach."""
    series = (("solver time", fl.solve_s), ("control step time", fl.step_s))
    fig = new_figure(DOUBLE, 2.45)
    axes = fig.subplots(1, len(series))
    notes = [f"{fl.t.size} steps", f"{fl.n_nonconverged} not converged"]
    if fl.iterations.size:
        notes.append(f"iterations median {np.median(fl.iterations):.0f}, max {np.max(fl.iterations):.0f}")
    notes.append(f"{int(np.count_nonzero(fl.deadline_miss))} deadline misses")
    fig.suptitle(", ".join(notes), fontsize=7.5)
    for ax, (label, sec) in zip(axes, series):
        ax.set_xlabel(f"{label} (\u00b5s)")
        ax.set_ylabel("steps")
        us = 1e6 * sec[np.isfinite(sec)]
        if us.size == 0:
            ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center")
            continue
        pos = us[us > 0]
        log = pos.size == us.size and pos.size > 1 and pos.max() / pos.min() > 10
        if log:
            bins = np.geomspace(pos.min() / 1.02, pos.max() * 1.02, 48)
            ax.set_xscale("log")
            ax.grid(axis="x", which="minor", linewidth=0.2, alpha=0.5)
        else:
            lo, hi = float(us.min()), float(us.max())
            bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 40)
        ax.hist(us, bins=bins, color=SKY, edgecolor="white", linewidth=0.3, zorder=2)
        med, p99 = float(np.median(us)), float(np.percentile(us, 99))
        ax.axvline(med, color=BLUE, lw=1.0, label=f"median {_fmt_time(med)}", zorder=3)
        ax.axvline(p99, color=VERMILLION, lw=1.0, ls=DASH, label=f"p99 {_fmt_time(p99)}", zorder=3)
        ncol = 2
        if label == "control step time" and Ts is not None and Ts > 0:
            period = 1e6 * Ts
            if period <= 3.0 * us.max():
                ax.axvline(period, color="0.2", lw=0.9, ls=(0, (1, 1)), label=f"period {_fmt_time(period)}")
                ncol = 3
            else:
                ax.plot([], [], " ", label=f"max {100 * us.max() / period:.2g} % of the {_fmt_time(period)} period")
                ncol = 3
        legend_above(ax, ncol, handlelength=1.6)
    return fig
