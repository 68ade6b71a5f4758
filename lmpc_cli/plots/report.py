"""Figures of a trial loop: the paper's Fig. 4 and the error per trial (:func:`plot_report`)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..artifacts import read_flight, read_plan, trial_dirs
from ..errors import ArtifactError
from ..metrics import display_unit, error_groups, flight_state_errors, state_units_of
from .style import (BLUE, DESIRED, DOUBLE, SINGLE, TRIAL_CMAP, VERMILLION, label_time_axes, legend_above,
                    line_handle, make_outdir, mark_direction, mark_start, new_figure, panel_grid, pretty,
                    save, set_xy_axes, style_context, xy_index, xy_scale)

#: line styles of the trials, in turn (told apart in print, where the colours are greys)
#: (none close to the desired path's dashes, DESIRED)
TRIAL_STYLES = ("-", (0, (1.2, 1.2)), (0, (7, 1.5, 1.2, 1.5)), (0, (7, 1.2, 1.2, 1.2, 1.2, 1.2)),
                (0, (10, 2.5)), (0, (1.2, 2.5)))
#: markers of the trials in the zoom, in turn
TRIAL_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")


def _trial_colors(count: int) -> list:
    """Colours of ``count`` trials, light (first) to dark (last)."""
    from matplotlib import colormaps

    cmap = colormaps[TRIAL_CMAP]
    if count == 1:
        return [cmap(0.85)]
    return [cmap(v) for v in np.linspace(0.38, 1.0, count)]


def trial_style(i: int, count: int) -> dict:
    """Line style and marker of the i-th of ``count`` trials (0-based): each trial its own dash
    pattern and marker, so that neighbouring trials are told apart in the zoom and in print."""
    return {"ls": TRIAL_STYLES[i % len(TRIAL_STYLES)], "marker": TRIAL_MARKERS[i % len(TRIAL_MARKERS)]}


def _distance_to_path(p: np.ndarray, path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each point p[k] (K, 2): distance to the nearest sample of ``path``
    (M, 2) and the index of that sample (geometric, not time-aligned)."""
    dist = np.empty(p.shape[0])
    near = np.empty(p.shape[0], dtype=int)
    for a in range(0, p.shape[0], 1024):
        d2 = np.sum((p[a:a + 1024, None, :] - path[None, :, :]) ** 2, axis=2)
        near[a:a + 1024] = np.argmin(d2, axis=1)
        dist[a:a + 1024] = np.sqrt(d2[np.arange(d2.shape[0]), near[a:a + 1024]])
    return dist, near


def _zoom_window(flown: np.ndarray, desired: np.ndarray) -> tuple[float, float, float] | None:
    """Centre and half-width (m) of a square window on the flown path's largest
    geometric departure from the desired path (both (K, 2), m)."""
    flown = flown[np.all(np.isfinite(flown), axis=1)]
    desired = desired[np.all(np.isfinite(desired), axis=1)]
    if flown.shape[0] == 0 or desired.shape[0] == 0:
        return None
    dist, near = _distance_to_path(flown, desired)
    k = int(np.argmax(dist))
    cx, cy = 0.5 * (flown[k] + desired[near[k]])
    extent = float(np.max(np.ptp(desired, axis=0)))
    half = max(0.09 * extent, 2.0 * float(dist[k]))
    if extent > 0:
        half = min(half, 0.3 * extent)
    return float(cx), float(cy), max(half, 1e-6)


def plot_report(run_dir: str | os.PathLike, outdir: str | os.PathLike | None = None,
                pdf: bool = False) -> list[Path]:
    """Figures of a trial-loop folder ``run_dir/trial_<K>/{plan,flight,learned}.h5``.

    Trials are sorted by K. The desired path is trial 1's ``desired/x`` (the
    first trial with a plan if trial 1 has none); each trial's error is taken
    against its own plan's desired path (they are the same task) over the
    task window, by :func:`lmpc_cli.metrics.tracking_errors` as in ``lmpc
    report``'s table. ``summary.json`` is not needed.

    Writes

    * ``fig4_paths.png`` -- the analogue of the paper's Fig. 4: (a) the xy
      paths flown in all trials over the desired path, coloured from light
      (trial 1) to dark (last trial); (b) a zoom on the part of the path where
      trial 1 is farthest from the desired path.
    * ``fig4_states.png`` -- each specified state outside the xy plane (z, yaw; every
      specified state of a model without x and y) over time, all trials over the desired
      trajectory.
    * ``error_per_trial.png`` -- RMS and maximum error per trial, one panel per specified
      state (x and y combined as the distance in the plane), each in its unit
      (:func:`lmpc_cli.metrics.flight_state_errors`).

    ``fig4_paths.png`` needs states ``x`` and ``y``, both specified.

    Parameters
    ----------
    run_dir : the trial-loop folder
    outdir : output folder (default ``run_dir``), created if needed
    pdf : also write a PDF next to each PNG

    Returns
    -------
    list of Path : the files written.
    """
    run = Path(run_dir)
    trials = trial_dirs(run)
    if not trials:
        raise ArtifactError(f"{run}: no trial_<K> folders found")
    out = make_outdir(run if outdir is None else outdir)
    flights, plans = [], []
    for k, d in trials:
        fpath = d / "flight.h5"
        if not fpath.is_file():
            raise ArtifactError(f"{d}: missing flight.h5")
        flights.append((k, read_flight(fpath)))
        plans.append(read_plan(d / "plan.h5") if (d / "plan.h5").is_file() else None)
    first_plan = next((p for p in plans if p is not None), None)
    if first_plan is None:
        raise ArtifactError(f"{trials[0][1]}: missing plan.h5 (needed for the desired path)")
    names = first_plan.model.state_names
    units = state_units_of(names, first_plan.model.state_units)
    specified = np.any(np.isfinite(first_plan.desired_x), axis=0)
    groups = error_groups(names, specified)
    errors = [flight_state_errors(fl, p if p is not None else first_plan) for (_, fl), p in zip(flights, plans)]
    colors = _trial_colors(len(flights))
    labels = ["desired"] + [
        f"trial {k}" + ("" if fl.status in ("", "completed") else f" ({fl.status})") for k, fl in flights]
    written: list[Path] = []
    with style_context():
        ij = xy_index(names)
        if ij is not None and any(g == "xy" for g, _ in groups):
            written += _fig4_paths(flights, first_plan, ij, colors, labels, out, pdf)
        singles = [idx[0] for g, idx in groups if g != "xy"]
        if singles:
            written += _fig4_states(flights, first_plan, singles, names, units, colors, labels, out, pdf)
        if groups:
            written += _error_figure(flights, errors, groups, units, out, pdf)
    return written


def _fig4_paths(flights, first_plan, ij, colors, labels, out, pdf) -> list[Path]:
    """fig4_paths.png: the xy paths of all trials and a zoom where trial 1 departs most."""
    from matplotlib.patches import Rectangle

    ix, iy = ij
    paths = [fl.x_flown[:, [ix, iy]] for _, fl in flights]
    des = first_plan.desired_x[:, [ix, iy]]
    scale, du = xy_scale(des, *paths)
    n = len(flights)
    fig = new_figure(DOUBLE, 3.35)
    ax, az = fig.subplots(1, 2, gridspec_kw=dict(width_ratios=(1.0, 1.0)))
    for a in (ax, az):
        a.plot(scale * des[:, 0], scale * des[:, 1], **DESIRED, zorder=4)
    for i, (p, c) in enumerate(zip(paths, colors)):
        st = trial_style(i, n)
        ax.plot(scale * p[:, 0], scale * p[:, 1], color=c, lw=1.0, ls=st["ls"], zorder=3)
    mark_start(ax, scale * des[:, 0], scale * des[:, 1])
    mark_direction(ax, scale * des[:, 0], scale * des[:, 1], frac=0.2)
    set_xy_axes(ax, du)
    az.set_xlabel(f"$x$ ({du})")
    az.set_ylabel(f"$y$ ({du})")
    ax.set_title("(a) all trials", loc="left")
    # zoom where trial 1 departs farthest from the desired path
    win = _zoom_window(paths[0], des)
    if win is not None:
        cx, cy, half = (scale * v for v in win)
        for i, (p, c) in enumerate(zip(paths, colors)):
            st = trial_style(i, n)
            inside = np.flatnonzero((np.abs(scale * p[:, 0] - cx) <= half) & (np.abs(scale * p[:, 1] - cy) <= half))
            every = max(1, inside.size // 5)  # about five markers of each trial in the window
            marks = inside[(i * every) // max(n, 1)::every] if inside.size else []
            az.plot(scale * p[:, 0], scale * p[:, 1], color=c, lw=1.1, ls=st["ls"], marker=st["marker"],
                    markevery=list(marks), ms=3.6, mfc="white", mec=c, mew=0.9, zorder=3 + i / 10)
        az.set_xlim(cx - half, cx + half)
        az.set_ylim(cy - half, cy + half)
        az.set_aspect("equal", adjustable="box")
        ax.add_patch(Rectangle((cx - half, cy - half), 2 * half, 2 * half, fill=False, ec="0.3",
                               lw=0.6, zorder=8))
        ax.annotate("(b)", (cx + half, cy + half), xytext=(2, 2), textcoords="offset points",
                    fontsize=7, color="0.3")
        az.set_title(f"(b) zoom where trial {flights[0][0]} departs most", loc="left")
    else:
        az.set_visible(False)
    handles = [line_handle(**DESIRED)] + [
        line_handle(color=c, lw=1.2, ls=trial_style(i, n)["ls"], marker=trial_style(i, n)["marker"], ms=3.6,
                    mfc="white", mec=c, mew=0.9) for i, c in enumerate(colors)]
    fig.legend(handles, labels, loc="outside upper center", ncol=min(len(labels), 8), handlelength=2.6)
    return save(fig, out, "fig4_paths", pdf)


def _fig4_states(flights, first_plan, idx, names, units, colors, labels, out, pdf) -> list[Path]:
    """fig4_states.png: each specified state outside the xy plane over time, all trials over the
    desired trajectory (the Fig. 4 of a model without x and y, and z, yaw of the circle)."""
    n = len(flights)
    fig, axes = panel_grid(len(idx), 2 if len(idx) > 1 else 1, 0.75, 1.6)
    t_all = first_plan.desired_t
    for a, i in zip(axes.flat, idx):
        des = first_plan.desired_x[:, i]
        scale, du = display_unit(units[i])
        a.plot(first_plan.desired_t, scale * des, **DESIRED, zorder=4)
        for j, ((_, fl), c) in enumerate(zip(flights, colors)):
            a.plot(fl.t, scale * fl.x_flown[:, i], color=c, lw=1.0, ls=trial_style(j, n)["ls"], zorder=3)
        a.set_ylabel(f"{pretty(names[i])} ({du})" if du else pretty(names[i]))
    label_time_axes(fig, axes, len(idx), t_all)
    handles = [line_handle(**DESIRED)] + [line_handle(color=c, lw=1.2, ls=trial_style(i, n)["ls"])
                                          for i, c in enumerate(colors)]
    fig.legend(handles, labels, loc="outside upper center", ncol=min(len(labels), 8), handlelength=2.6)
    return save(fig, out, "fig4_states", pdf)


def _error_figure(flights, errors, groups, units, out, pdf) -> list[Path]:
    """error_per_trial.png: RMS and maximum error per trial, one panel per specified state (group)."""
    ks = np.array([k for k, _ in flights])
    count = len(groups)
    if count == 1:
        fig = new_figure(SINGLE, 2.4)
        axes = np.array([[fig.subplots()]])
    else:
        fig, axes = panel_grid(count, 1 if count <= 3 else 2, 0.55, 1.45)
    for a, (g, idx) in zip(axes.flat, groups):
        rms = np.array([e.get(g, {}).get("rms_des", np.nan) for e in errors])
        mx = np.array([e.get(g, {}).get("max_des", np.nan) for e in errors])
        unit = units[idx[0]]
        if unit == "m":  # as before: mm below 1 m
            escale, eu = (1e3, "mm") if np.nanmax(np.concatenate([mx, [0.0]])) < 1.0 else (1.0, "m")
        else:
            escale, eu = display_unit(unit)
        a.plot(ks, escale * rms, "o-", color=BLUE, lw=0.9, ms=3.5, label="RMS", zorder=3)
        a.plot(ks, escale * mx, "s-", color=VERMILLION, lw=0.9, ms=3.5, label="maximum", zorder=3)
        what = "$xy$ position" if g == "xy" else pretty(g)
        a.set_ylabel(f"{what} error ({eu})" if eu else f"{what} error")
        a.set_xticks(ks if ks.size <= 12 else ks[:: int(np.ceil(ks.size / 12))])
        a.set_xlim(ks.min() - 0.4, ks.max() + 0.4)
        top = np.nanmax(np.concatenate([escale * mx, [0.0]]))
        a.set_ylim(0.0, 1.08 * top if top > 0 else 1.0)
        if count == 1:
            legend_above(a, 2)
    if count == 1:
        axes[0, 0].set_xlabel("trial")
    else:
        for a in axes.flat[max(0, count - axes.shape[1]):count]:
            a.set_xlabel("trial")
            a.xaxis.set_tick_params(labelbottom=True)
        fig.align_ylabels(axes[:, 0])
        fig.legend([line_handle(color=BLUE, marker="o", lw=0.9, ms=3.5),
                    line_handle(color=VERMILLION, marker="s", lw=0.9, ms=3.5)], ["RMS", "maximum"],
                   loc="outside upper center", ncol=2)
    return save(fig, out, "error_per_trial", pdf)
