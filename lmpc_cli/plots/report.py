"""Figures of a trial loop: the paper's Fig. 4 and the error per trial (:func:`plot_report`)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..artifacts import read_flight, read_plan, trial_dirs
from ..errors import ArtifactError
from ..metrics import tracking_errors
from .style import (BLUE, DESIRED, DOUBLE, SINGLE, TRIAL_CMAP, VERMILLION, legend_above, line_handle,
                    make_outdir, mark_direction, mark_start, new_figure, save, set_xy_axes, style_context,
                    xy_index, xy_scale)


def _trial_colors(count: int) -> list:
    """Colours of ``count`` trials, light (first) to dark (last)."""
    from matplotlib import colormaps

    cmap = colormaps[TRIAL_CMAP]
    if count == 1:
        return [cmap(0.85)]
    return [cmap(v) for v in np.linspace(0.38, 1.0, count)]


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
    * ``error_per_trial.png`` -- RMS and maximum xy error per trial.

    Both need states ``x`` and ``y``; for other models nothing is written.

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
    ij = xy_index(first_plan.model.state_names)
    if ij is None:
        return []
    ix, iy = ij
    paths = [fl.x_flown[:, [ix, iy]] for _, fl in flights]
    errors = [tracking_errors(fl, p if p is not None else first_plan) for (_, fl), p in zip(flights, plans)]

    from matplotlib.patches import Rectangle

    written: list[Path] = []
    with style_context():
        des = first_plan.desired_x[:, [ix, iy]]
        scale, du = xy_scale(des, *paths)
        colors = _trial_colors(len(flights))
        fig = new_figure(DOUBLE, 3.35)
        ax, az = fig.subplots(1, 2, gridspec_kw=dict(width_ratios=(1.0, 1.0)))
        for a in (ax, az):
            a.plot(scale * des[:, 0], scale * des[:, 1], **DESIRED, zorder=4)
            for p, c in zip(paths, colors):
                a.plot(scale * p[:, 0], scale * p[:, 1], color=c, lw=1.0, zorder=3)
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
        handles = [line_handle(**DESIRED)] + [line_handle(color=c, lw=1.2) for c in colors]
        labels = ["desired"] + [
            f"trial {k}" + ("" if fl.status in ("", "completed") else f" ({fl.status})") for k, fl in flights]
        fig.legend(handles, labels, loc="outside upper center", ncol=min(len(labels), 8), handlelength=2.0)
        written += save(fig, out, "fig4_paths", pdf)

        fig = new_figure(SINGLE, 2.4)
        ax = fig.subplots()
        ks = np.array([k for k, _ in flights])
        rms = np.array([e.get("rms_des_m", np.nan) for e in errors])
        mx = np.array([e.get("max_des_m", np.nan) for e in errors])
        escale, eu = (1e3, "mm") if np.nanmax(np.concatenate([mx, [0.0]])) < 1.0 else (1.0, "m")
        ax.plot(ks, escale * rms, "o-", color=BLUE, lw=0.9, ms=3.5, label="RMS", zorder=3)
        ax.plot(ks, escale * mx, "s-", color=VERMILLION, lw=0.9, ms=3.5, label="maximum", zorder=3)
        ax.set_xlabel("trial")
        ax.set_ylabel(f"$xy$ position error ({eu})")
        ax.set_xticks(ks if ks.size <= 12 else ks[:: int(np.ceil(ks.size / 12))])
        ax.set_xlim(ks.min() - 0.4, ks.max() + 0.4)
        top = np.nanmax(np.concatenate([escale * mx, [0.0]]))
        ax.set_ylim(0.0, 1.08 * top if top > 0 else 1.0)
        legend_above(ax, 2)
        written += save(fig, out, "error_per_trial", pdf)
    return written
