"""The xy paths of several controllers over the desired path (:func:`plot_compare`)."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Mapping

import numpy as np


from ..artifacts import Flight, Plan, read_flight, read_plan
from ..errors import ArtifactError
from ..metrics import display_unit, error_groups, flight_state_errors, state_units_of, tracking_errors
from .style import (DESIRED, DOUBLE, PALETTE, SINGLE, label_time_axes, legend_above, make_outdir, mark_start,
                    new_figure, panel_grid, pretty, save, set_xy_axes, style_context, xy_index, xy_scale)

#: dash patterns of the controllers, in turn
CONTROLLER_STYLES = ("-", (0, (4, 1.5)), "-", (0, (1.2, 1.2)), (0, (6, 1.5, 1.2, 1.5)), (0, (3, 1.2)))


def controller_style(c: int, count: int) -> dict:
    """Colour, dash pattern and width of the c-th of ``count`` controllers (0-based): each its
    own dash pattern, the first drawn the widest and lowest, so that a controller whose path
    coincides with a later one's (dmpc-osqp under lqr) still shows around it."""
    return {"color": PALETTE[c % len(PALETTE)], "ls": CONTROLLER_STYLES[c % len(CONTROLLER_STYLES)],
            "lw": 0.9 + 0.5 * (count - 1 - c), "zorder": 3 + c / 10,
            "alpha": 0.8 if c < count - 1 else 1.0}


def plot_compare(results: Mapping[str, Mapping[str, Any]], outdir: str | os.PathLike,
                 pdf: bool = False) -> list[Path]:
    """xy paths of several controllers over the desired path.

    Parameters
    ----------
    results : mapping controller name -> ``{"plan": plan_path, "trial_1": flight_path,
        "trial_6": flight_path or None, ...}``. Every ``trial_<K>`` key with a
        path becomes one panel (sorted by K), showing each controller's flight
        of that trial; legend entries carry the RMS xy error against the
        desired path over the task window, or against the plan (``x_ref``)
        when no plan is given (:func:`lmpc_cli.metrics.tracking_errors`).
    outdir : output folder, created if needed
    pdf : also write a PDF next to the PNG

    Writes ``compare_xy.png``. Returns the list of files written.
    """
    if not results:
        raise ArtifactError("plot_compare: no results given")
    plans: dict[str, Plan | None] = {}
    trial_keys: set[int] = set()
    for name, entry in results.items():
        plan_path = entry.get("plan")
        plans[name] = read_plan(plan_path) if plan_path is not None else None
        for key, val in entry.items():
            mt = re.fullmatch(r"trial_(\d+)", str(key))
            if mt and val is not None:
                trial_keys.add(int(mt.group(1)))
    ref_plan = next((p for p in plans.values() if p is not None), None)
    if not trial_keys:
        raise ArtifactError("plot_compare: no flight paths given (keys trial_<K>)")
    ks = sorted(trial_keys)
    out = make_outdir(outdir)
    flights: dict[tuple[str, int], Flight] = {}
    for name, entry in results.items():
        for k in ks:
            p = entry.get(f"trial_{k}")
            if p is None:
                continue
            fl = read_flight(p)
            if ref_plan is None and fl.model is None:
                raise ArtifactError(f"{p}: no model group and no plan given: its x and y states are unknown")
            flights[(name, k)] = fl
    ij = xy_index((ref_plan or next(iter(flights.values()))).model.state_names)
    if ij is None:
        if ref_plan is None:
            raise ArtifactError("plot_compare: the model has no states named 'x' and 'y', and no plan "
                                "names the specified states")
        return _compare_states(results, flights, plans, ref_plan, ks, out, pdf)
    ix, iy = ij
    paths = {key: fl.x_flown[:, [ix, iy]] for key, fl in flights.items()}
    with style_context():
        ncol = min(len(ks), 2)
        nrow = -(-len(ks) // ncol)
        fig = new_figure(SINGLE if ncol == 1 else DOUBLE, (0.75 + 0.25 * len(results) + 2.9) * nrow)
        axes = fig.subplots(nrow, ncol, sharex=True, sharey=True, squeeze=False).ravel()
        for ax in axes[len(ks):]:
            ax.set_visible(False)
        scale, du = xy_scale(*paths.values(),
                             *([ref_plan.desired_x[:, [ix, iy]]] if ref_plan is not None else []))
        for ax, k in zip(axes, ks):
            if ref_plan is not None:
                ax.plot(scale * ref_plan.desired_x[:, ix], scale * ref_plan.desired_x[:, iy], **DESIRED,
                        label="desired", zorder=5)
            for c, name in enumerate(results):
                sty = controller_style(c, len(results))
                color = sty["color"]
                if (name, k) not in flights:  # keep every panel's legend the same size
                    ax.plot([], [], color=color, lw=1.0, alpha=0.4, label=f"{name}: not flown")
                    continue
                plan = plans[name] or ref_plan
                e = tracking_errors(flights[(name, k)], plan)
                if plan is None:
                    err = f"RMS vs plan {1e3 * e['rms_ref_m']:.2g} mm"
                else:
                    err = f"RMS {1e3 * e['rms_des_m']:.2g} mm" if "rms_des_m" in e else "no error samples"
                p = paths[(name, k)]
                ax.plot(scale * p[:, 0], scale * p[:, 1], label=f"{name}: {err}", **sty)
            if ref_plan is not None:
                mark_start(ax, scale * ref_plan.desired_x[:, ix], scale * ref_plan.desired_x[:, iy])
            set_xy_axes(ax, du)
            ax.set_aspect("equal", adjustable="box")
            legend_above(ax, 1, title=f"trial {k}", alignment="left")
        written = save(fig, out, "compare_xy", pdf)
    return written


def _compare_states(results, flights, plans, ref_plan, ks, out, pdf) -> list[Path]:
    """compare_states.png (a model without x and y): each specified state over time, one row of
    panels per trial, every controller's flight over the desired trajectory; legend entries carry
    the RMS error against the desired trajectory (:func:`lmpc_cli.metrics.flight_state_errors`)."""
    names = ref_plan.model.state_names
    units = state_units_of(names, ref_plan.model.state_units)
    groups = error_groups(names, np.any(np.isfinite(ref_plan.desired_x), axis=0))
    idx = [i for _, g in groups for i in g]
    if not idx:
        raise ArtifactError("plot_compare: the plan specifies no state")
    with style_context():
        fig, axes = panel_grid(len(ks) * len(idx), len(idx), 0.7, 1.6)
        for r, k in enumerate(ks):
            for col, i in enumerate(idx):
                ax = axes[r, col]
                scale, du = display_unit(units[i])
                ax.plot(ref_plan.desired_t, scale * ref_plan.desired_x[:, i], **DESIRED, label="desired")
                for c, name in enumerate(results):
                    sty = controller_style(c, len(results))
                    fl = flights.get((name, k))
                    if fl is None:
                        ax.plot([], [], color=sty["color"], lw=1.0, alpha=0.4, label=f"{name}: not flown")
                        continue
                    e = flight_state_errors(fl, plans[name] or ref_plan).get(names[i], {})
                    err = f"RMS {scale * e['rms_des']:.3g} {du}" if "rms_des" in e else "no error samples"
                    ax.plot(fl.t, scale * fl.x_flown[:, i], label=f"{name}: {err}", **sty)
                ax.set_ylabel(f"{pretty(names[i])} ({du})" if du else pretty(names[i]))
                legend_above(ax, 1, title=f"trial {k}", alignment="left")
        label_time_axes(fig, axes, len(ks) * len(idx), ref_plan.desired_t)
        return save(fig, out, "compare_states", pdf)
