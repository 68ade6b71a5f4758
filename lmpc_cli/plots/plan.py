"""Figures of a plan: the paper's Fig. 2, the xy path and the inputs (:func:`plot_plan`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ..artifacts import Plan, read_plan
from .inputs import inputs_figure
from .style import (BLUE, DESIRED, SINGLE, axis_label, display, legend_above, make_outdir,
                    mark_direction, mark_start, names_of, new_figure, save, set_xy_axes,
                    style_context, xy_index, xy_scale)


def _fig2_states(plan: Plan) -> tuple[int | None, int | None]:
    """The states of the upper and lower axes of ``plan_fig2.png`` (see :func:`plot_plan`)."""
    names = plan.model.state_names
    spec = np.any(np.isfinite(plan.desired_x), axis=0)
    unspec_all = ~spec
    upper = names.index("x") if "x" in names else (int(np.flatnonzero(spec)[0]) if spec.any() else None)
    if "pitch" in names:
        lower = names.index("pitch")
    elif unspec_all.any():
        lower = int(np.flatnonzero(unspec_all)[0])
    else:
        partial = np.flatnonzero(np.any(~np.isfinite(plan.desired_x), axis=0))
        others = [i for i in partial if i != upper] or [i for i in range(len(names)) if i != upper]
        lower = int(others[0]) if others else None
    return upper, lower


def _interval_lines(ax: Any, plan: Plan) -> None:
    """Faint vertical lines at the interval boundaries jT (as in Fig. 1), if few."""
    edges = np.arange(plan.t[0] + plan.T, plan.t[-1], plan.T)
    if 0 < edges.size <= 30:
        for e in edges:
            ax.axvline(e, color="0.8", lw=0.4, zorder=0)


def plot_plan(plan_path: str | os.PathLike, outdir: str | os.PathLike, pdf: bool = False) -> list[Path]:
    """Figures of a generated plan (an ``lmpc.plan`` file).

    Writes

    * ``plan_fig2.png`` -- the analogue of the paper's Fig. 2: upper axes the
      desired and the feasible (parametrized) trajectory of ``x`` (else the
      first state with a specified desired trajectory); lower axes the
      feasible ``pitch`` (else the first state left unspecified, NaN in
      ``desired/x``), which the generation (19)-(24) was free to choose.
    * ``plan_xy.png`` -- desired and feasible xy path, equal aspect (only if
      the model has states ``x`` and ``y``).
    * ``plan_inputs.png`` -- ``plan/u`` (deviation from hover) with the input
      box ``[model/u_min, model/u_max]``; inputs named like ``Tx1..Tx3`` are
      grouped by component.

    Parameters
    ----------
    plan_path : path of the plan
    outdir : output folder, created if needed
    pdf : also write a PDF next to each PNG

    Returns
    -------
    list of Path : the files written.
    """
    plan = read_plan(plan_path)
    names = names_of(plan.model, plan.x.shape[1], plan.u.shape[1])
    des_t, des_x = plan.desired_t, plan.desired_x
    out = make_outdir(outdir)
    written: list[Path] = []
    with style_context():
        upper, lower = _fig2_states(plan)
        panels = [i for i in (upper, lower) if i is not None]
        if panels:
            fig = new_figure(SINGLE, 1.15 + 1.2 * len(panels))
            axes = np.atleast_1d(fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0])
            for k, (ax, i) in enumerate(zip(axes, panels)):
                name, unit = names.states[i], names.state_units[i]
                scale, du = display(unit, np.concatenate([plan.x[:, i], des_x[:, i]]))
                des = des_x[:, i]
                if np.any(np.isfinite(des)):
                    ax.plot(des_t, scale * des, **DESIRED, label="desired", zorder=3)
                ax.plot(plan.t, scale * plan.x[:, i], color=BLUE, label="feasible (parametrized)", zorder=2)
                _interval_lines(ax, plan)
                ax.set_ylabel(axis_label(name, du))
                if k == 0:
                    legend_above(ax, 2)
                elif not np.any(np.isfinite(des)):
                    ax.text(0.02, 0.95, "not specified", transform=ax.transAxes, ha="left", va="top",
                            fontsize=6.5, color="0.35")
            axes[-1].set_xlabel("time (s)")
            axes[-1].set_xlim(plan.t[0], plan.t[-1])
            fig.align_ylabels(axes)
            written += save(fig, out, "plan_fig2", pdf)

        ij = xy_index(names.states)
        if ij is not None:
            ix, iy = ij
            scale, du = xy_scale(plan.x[:, [ix, iy]], des_x[:, [ix, iy]])
            fig = new_figure(SINGLE, SINGLE)
            ax = fig.subplots()
            ax.plot(scale * des_x[:, ix], scale * des_x[:, iy], **DESIRED, label="desired", zorder=4)
            ax.plot(scale * plan.x[:, ix], scale * plan.x[:, iy], color=BLUE, lw=1.3,
                    label="feasible (parametrized)", zorder=3)
            mark_start(ax, scale * plan.x[:, ix], scale * plan.x[:, iy])
            mark_direction(ax, scale * plan.x[:, ix], scale * plan.x[:, iy], color=BLUE)
            set_xy_axes(ax, du)
            legend_above(ax, 2)
            written += save(fig, out, "plan_xy", pdf)

        fig = inputs_figure(plan.t, plan.u, names.inputs, names.input_units, plan.model.u_min,
                            plan.model.u_max)
        written += save(fig, out, "plan_inputs", pdf)
    return written
