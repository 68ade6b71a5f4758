"""The xy paths of several controllers over the desired path (:func:`plot_compare`)."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Mapping


from ..artifacts import Flight, Plan, read_flight, read_plan
from ..errors import ArtifactError
from ..metrics import tracking_errors
from .style import (DESIRED, DOUBLE, PALETTE, SINGLE, legend_above, make_outdir, mark_start, new_figure,
                    save, set_xy_axes, style_context, xy_index, xy_scale)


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
        raise ArtifactError("plot_compare: the model has no states named 'x' and 'y'")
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
                color = PALETTE[c % len(PALETTE)]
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
                ax.plot(scale * p[:, 0], scale * p[:, 1], color=color, lw=1.0,
                        label=f"{name}: {err}", zorder=3 + c / 10)
            if ref_plan is not None:
                mark_start(ax, scale * ref_plan.desired_x[:, ix], scale * ref_plan.desired_x[:, iy])
            set_xy_axes(ax, du)
            ax.set_aspect("equal", adjustable="box")
            legend_above(ax, 1, title=f"trial {k}", alignment="left")
        written = save(fig, out, "compare_xy", pdf)
    return written
