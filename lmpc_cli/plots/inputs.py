"""The inputs figure, shared by plans (``plan_inputs.png``) and flights (``flight_inputs.png``).

Inputs are deviations from hover, drawn against the input box
``[u_min, u_max]`` of the model; inputs named like ``Tx1 .. Tx3`` are grouped
by component, one panel each.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from .style import (BOUND, DASH, PALETTE, axis_label, label_time_axes, legend_above, line_handle, panel_grid,
                    pretty)

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def _input_groups(names: Sequence[str]) -> list[tuple[str, list[int]]]:
    """Group inputs sharing a prefix and differing by a trailing number
    (Tx1, Tx2, Tx3 -> "Tx"), if every input fits and there are >= 2 groups of
    equal size >= 2; else one group per input."""
    found = [re.fullmatch(r"(.*?\D)(\d+)", nm) for nm in names]
    if all(found):
        groups: dict[str, list[int]] = {}
        for i, mt in enumerate(found):
            groups.setdefault(mt.group(1), []).append(i)
        sizes = {len(v) for v in groups.values()}
        if len(groups) >= 2 and len(sizes) == 1 and sizes.pop() >= 2:
            return [(pretty(k + "0").replace(",0", "") if re.fullmatch(r"[A-Z][xyz]", k) else k, v)
                    for k, v in groups.items()]
    return [(pretty(nm), [i]) for i, nm in enumerate(names)]


def inputs_figure(t: np.ndarray, u: np.ndarray, names: Sequence[str], units: Sequence[str],
                  u_min: np.ndarray | None, u_max: np.ndarray | None,
                  u_ref: np.ndarray | None = None) -> Figure:
    """Inputs over time, one panel per group; ``u_ref`` dashed; the box shaded.

    Panel legends name the group's members; one legend above the figure
    explains the line styles (applied / plan / bounds)."""
    groups = _input_groups(names)
    fig, axes = panel_grid(len(groups), min(3, len(groups)), 0.55, 1.8)
    any_box = False
    for g, (title, idx) in enumerate(groups):
        ax = axes.flat[g]
        unit = units[idx[0]] if all(units[i] == units[idx[0]] for i in idx) else ""
        data = [u[:, idx]] + ([u_ref[:, idx]] if u_ref is not None else [])
        for c, i in enumerate(idx):
            color = PALETTE[c % len(PALETTE)]
            ax.plot(t, u[:, i], color=color, lw=0.9, label=pretty(names[i]), zorder=3)
            if u_ref is not None:
                ax.plot(t, u_ref[:, i], color=color, lw=0.7, ls=DASH, alpha=0.9, zorder=4)
        if u_min is not None and u_max is not None:
            any_box |= _draw_box(ax, u_min[idx], u_max[idx], np.concatenate([np.ravel(d) for d in data]),
                                 unit)
        if len(idx) > 1:
            legend_above(ax, len(idx), handlelength=1.6)
        ax.set_ylabel(axis_label(names[idx[0]], unit) if len(idx) == 1
                      else (f"{title} ({unit})" if unit else title))
    label_time_axes(fig, axes, len(groups), t)
    handles, labels = [], []
    if u_ref is not None:
        handles += [line_handle(color="0.3", lw=0.9), line_handle(color="0.3", lw=0.7, ls=DASH)]
        labels += ["applied", "plan"]
    if any_box:
        handles.append(line_handle(**BOUND))
        labels.append("bounds (deviation from hover)")
    if handles:
        fig.legend(handles, labels, loc="outside upper center", ncol=len(handles))
    return fig


def _draw_box(ax: Any, lo: np.ndarray, hi: np.ndarray, data: np.ndarray, unit: str) -> bool:
    """Draw the input box [lo, hi] on ``ax``, shading the region outside it.

    If showing the box would flatten the data (they would span less than 12 %
    of the axis), zoom on the data instead and state the box in a corner.
    Returns whether the bounds were drawn on-axis."""
    data = data[np.isfinite(data)]
    dmin, dmax = (float(data.min()), float(data.max())) if data.size else (0.0, 0.0)
    same = bool(np.allclose(lo, lo[0]) and np.allclose(hi, hi[0]))
    blo = float(np.min(lo)) if np.all(np.isfinite(lo)) else None
    bhi = float(np.max(hi)) if np.all(np.isfinite(hi)) else None
    if blo is None and bhi is None:
        return False
    lo_ax = min(dmin, blo if blo is not None else dmin)
    hi_ax = max(dmax, bhi if bhi is not None else dmax)
    if hi_ax - lo_ax <= 0 or (dmax - dmin) < 0.12 * (hi_ax - lo_ax):
        lo_txt = "\u2212\u221e" if blo is None else f"{blo:.3g}".replace("-", "\u2212")
        hi_txt = "\u221e" if bhi is None else f"{bhi:.3g}".replace("-", "\u2212")
        txt = ("per-input " if not same else "") + f"box [{lo_txt}, {hi_txt}]"
        txt += (f" {unit}" if unit else "") + ", off-axis"
        ax.text(0.98, 0.03, txt, transform=ax.transAxes, ha="right", va="bottom", fontsize=6, color="0.3",
                bbox=dict(fc="white", ec="none", alpha=0.8, pad=1.0), zorder=6)
        return False
    pad = 0.08 * (hi_ax - lo_ax)
    ax.set_ylim(lo_ax - pad, hi_ax + pad)
    y0, y1 = ax.get_ylim()
    for vals, edge in ((lo, y0), (hi, y1)):
        if not np.all(np.isfinite(vals)):
            continue
        if same:
            ax.axhline(vals[0], **BOUND, zorder=2)
            ax.axhspan(min(vals[0], edge), max(vals[0], edge), color="0.9", lw=0, zorder=0)
        else:
            for c, v in enumerate(vals):
                ax.axhline(v, color=PALETTE[c % len(PALETTE)], lw=0.7, ls=BOUND["ls"], zorder=2)
    ax.set_ylim(y0, y1)
    return True
