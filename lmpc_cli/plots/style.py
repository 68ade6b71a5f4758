"""The look of every figure: palette, rc style, sizes, labels, display units, saving.

Figures are drawn with matplotlib's object-oriented API on an Agg canvas (no
display, no pyplot state), inside ``matplotlib.rc_context(STYLE)`` so that the
caller's rcParams are never changed. They are sized for a paper (3.5 in
single column, 7 in double column), saved at 300 dpi as PNG (and as PDF next
to it on request), and written atomically: to a temporary file in the output
folder, then renamed over the final name.

Display units (conversion happens only here; artifacts stay SI): lengths in
mm when the motion stays within 1 m (else m), angles in deg, angular rates in
deg/s. A model that declares no unit for a state (``-``, the default of
:func:`lmpc_cli.models.make_model`) is drawn in the units of
:mod:`lmpc_cli.frames` for the state names found there, unitless otherwise.
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple, Sequence

import numpy as np
from cycler import cycler

from .. import __version__, frames
from ..models import LinearModel

if TYPE_CHECKING:  # matplotlib itself is imported on first use (it costs ``lmpc --help`` ~0.5 s)
    from matplotlib.figure import Figure

#: figure widths, in
SINGLE = 3.5
DOUBLE = 7.0
DPI = 300

#: Okabe-Ito colour-blind-safe palette
BLUE, VERMILLION, GREEN, ORANGE = "#0072B2", "#D55E00", "#009E73", "#E69F00"
PURPLE, SKY, YELLOW, BLACK = "#CC79A7", "#56B4E9", "#F0E442", "#000000"
PALETTE = (BLUE, VERMILLION, GREEN, ORANGE, PURPLE, SKY, BLACK)
DESIRED = dict(color="0.15", ls=(0, (4, 2)), lw=0.9)  # desired trajectory: dark dashed
TRIAL_CMAP = "Blues"  # sequential: trial 1 light -> last trial dark
DASH = (0, (3, 1.5))  # a reference (plan) next to a solid measured line
BOUND = dict(color="0.35", lw=0.7, ls=(0, (1, 1.2)))  # the input box

STYLE = {
    "font.family": "serif",
    "font.serif": ["STIXGeneral", "DejaVu Serif"],  # STIX ships with matplotlib
    "mathtext.fontset": "stix",
    "font.size": 8,
    "axes.labelsize": 8,
    "axes.titlesize": 8,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "legend.fontsize": 7,
    "legend.title_fontsize": 7,
    "axes.linewidth": 0.6,
    "axes.grid": True,
    "axes.axisbelow": True,
    "axes.prop_cycle": cycler(color=PALETTE),
    "grid.linewidth": 0.35,
    "grid.color": "0.75",
    "grid.alpha": 0.6,
    "lines.linewidth": 1.1,
    "lines.markersize": 3.5,
    "xtick.direction": "in",
    "ytick.direction": "in",
    "xtick.major.width": 0.6,
    "ytick.major.width": 0.6,
    "xtick.major.size": 2.5,
    "ytick.major.size": 2.5,
    "legend.frameon": False,
    "legend.handlelength": 2.0,
    "legend.borderaxespad": 0.3,
    "legend.columnspacing": 1.2,
    "figure.dpi": 100,
    "savefig.dpi": DPI,
    "pdf.fonttype": 42,  # embed TrueType, editable text in the PDF
    "ps.fonttype": 42,
}

# ----------------------------------------------------------------------------
# Names, units, labels
# ----------------------------------------------------------------------------

_STATE_UNITS = dict(zip(frames.STATE_NAMES, frames.STATE_UNITS))
_INPUT_UNITS = dict(zip(frames.INPUT_NAMES, frames.INPUT_UNITS))


def _default_names(size: int, known: tuple[str, ...], prefix: str) -> tuple[str, ...]:
    return known if size == len(known) else tuple(f"{prefix}{i + 1}" for i in range(size))


def _units(names: Sequence[str], units: Sequence[str], known: dict[str, str]) -> tuple[str, ...]:
    """``units`` with each undeclared one (``-``) taken from ``known`` by name, else ``""``."""
    return tuple(known.get(nm, "") if u in ("-", "None") else u for nm, u in zip(names, units))


class Names(NamedTuple):
    """State and input names of a model with their display-ready SI units."""

    states: tuple[str, ...]
    state_units: tuple[str, ...]
    inputs: tuple[str, ...]
    input_units: tuple[str, ...]


def names_of(model: LinearModel | None, n: int, m: int) -> Names:
    """Names and units of the ``n`` states and ``m`` inputs of ``model``.

    Without a model (a flight file without its ``model`` group), the Flying
    Platform's order of :mod:`lmpc_cli.frames` when the sizes are its own
    (12 states, 9 inputs), else ``x1 .. xn`` and ``u1 .. um``."""
    if model is not None and (model.n, model.m) == (n, m):
        states, state_units = model.state_names, model.state_units
        inputs, input_units = model.input_names, model.input_units
    else:
        states, inputs = _default_names(n, frames.STATE_NAMES, "x"), _default_names(m, frames.INPUT_NAMES, "u")
        state_units, input_units = ("-",) * n, ("-",) * m
    return Names(states, _units(states, state_units, _STATE_UNITS), inputs,
                 _units(inputs, input_units, _INPUT_UNITS))


def xy_index(names: Sequence[str]) -> tuple[int, int] | None:
    """Indices of the states named ``x`` and ``y``, if the model has both."""
    if "x" in names and "y" in names:
        return names.index("x"), names.index("y")
    return None


_PRETTY = {
    "x": "$x$", "y": "$y$", "z": "$z$",
    "vx": "$v_x$", "vy": "$v_y$", "vz": "$v_z$",
    "roll": r"roll $\phi$", "pitch": r"pitch $\theta$", "yaw": r"yaw $\psi$",
    "wx": r"$\omega_x$", "wy": r"$\omega_y$", "wz": r"$\omega_z$",
}


def pretty(name: str) -> str:
    """A state or input name as typeset on an axis (``Tx1`` -> :math:`T_{x,1}`)."""
    if name in _PRETTY:
        return _PRETTY[name]
    mt = re.fullmatch(r"([A-Z])([xyz])(\d+)", name)  # Tx1 -> T_{x,1}
    if mt:
        return f"${mt.group(1)}_{{{mt.group(2)},{mt.group(3)}}}$"
    return name.replace("$", r"\$")


def display(unit: str, values: np.ndarray | None = None) -> tuple[float, str]:
    """(scale, display unit) for a SI unit; lengths in mm when |values| < 1 m."""
    if unit == "m":
        big = values is not None and np.any(np.isfinite(values)) and np.nanmax(np.abs(values)) >= 1.0
        return (1.0, "m") if big else (1e3, "mm")
    if unit == "rad":
        return 180.0 / np.pi, "deg"
    if unit == "rad/s":
        return 180.0 / np.pi, "deg/s"
    return 1.0, unit


def axis_label(name: str, unit: str) -> str:
    """An axis label: the typeset name and its unit in parentheses."""
    return f"{pretty(name)} ({unit})" if unit else pretty(name)


# ----------------------------------------------------------------------------
# Figures, axes, saving
# ----------------------------------------------------------------------------


def style_context() -> Any:
    """``matplotlib.rc_context(STYLE)``: every figure is drawn inside it, so that the caller's
    rcParams are never changed."""
    import matplotlib

    return matplotlib.rc_context(STYLE)


def line_handle(**kw: Any) -> Any:
    """A legend handle: a line with no data, styled by ``kw``."""
    from matplotlib.lines import Line2D

    return Line2D([], [], **kw)


def new_figure(width: float, height: float) -> Figure:
    """A constrained-layout figure of ``width`` x ``height`` in on an Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    fig.get_layout_engine().set(w_pad=0.02, h_pad=0.02, wspace=0.04, hspace=0.04)
    return fig


def panel_grid(count: int, ncol: int, height: float, row_height: float) -> tuple[Figure, np.ndarray]:
    """A figure of ``count`` panels over time in rows of ``ncol``, sharing the time axis.

    Double column wide (single for one column), ``height + row_height * rows``
    in high; cells left over are hidden. Returns the figure and the (rows,
    ncol) array of axes; finish it with :func:`label_time_axes`."""
    nrow = -(-count // ncol)
    fig = new_figure(DOUBLE if ncol > 1 else SINGLE, height + row_height * nrow)
    axes = fig.subplots(nrow, ncol, sharex=True, squeeze=False)
    for ax in axes.flat[count:]:
        ax.set_visible(False)
    return fig, axes


def label_time_axes(fig: Figure, axes: np.ndarray, count: int, t: np.ndarray) -> None:
    """Time limits ``t[0] .. t[-1]`` (s) on the panels of :func:`panel_grid`, the time
    label under the lowest panel of each column, and the y labels aligned."""
    if t.size > 1:
        for ax in axes.flat[:count]:
            ax.set_xlim(t[0], t[-1])
    for ax in axes.flat[max(0, count - axes.shape[1]):count]:
        ax.set_xlabel("time (s)")
        ax.xaxis.set_tick_params(labelbottom=True)
    fig.align_ylabels(axes[:, 0])


def save(fig: Figure, outdir: Path, stem: str, pdf: bool) -> list[Path]:
    """Write ``stem.png`` (and ``stem.pdf``) atomically into ``outdir``."""
    written = []
    for ext in ("png", "pdf") if pdf else ("png",):
        final = outdir / f"{stem}.{ext}"
        fd, tmp = tempfile.mkstemp(dir=outdir, prefix=f".{stem}.", suffix=f".{ext}.tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                meta = ({"Creator": f"lmpc {__version__}", "CreationDate": None} if ext == "pdf"
                        else {"Software": f"lmpc {__version__} (matplotlib)"})
                fig.savefig(fh, format=ext, dpi=DPI, bbox_inches="tight", pad_inches=0.03, metadata=meta)
            os.chmod(tmp, 0o644)
            os.replace(tmp, final)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        written.append(final)
    return written


def make_outdir(outdir: str | os.PathLike) -> Path:
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    return out


def legend_above(ax: Any, ncol: int, **kw: Any) -> Any:
    """A legend in a row above the axes, so it never covers data."""
    kw.setdefault("handlelength", 2.0)
    # (mode="expand" would be neater, but breaks constrained layout on a
    # second savefig of the same figure: PNG then PDF.)
    return ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.01), ncol=max(1, ncol),
                     borderaxespad=0.0, **kw)


def mark_start(ax: Any, x: np.ndarray, y: np.ndarray, color: str = "0.15") -> None:
    """An open circle on the first finite point of a path."""
    ok = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
    if ok.size:
        ax.plot(x[ok[0]], y[ok[0]], "o", ms=3.5, mfc="white", mec=color, mew=0.8, zorder=5)


def mark_direction(ax: Any, x: np.ndarray, y: np.ndarray, color: str = "0.15", frac: float = 0.12) -> None:
    """A small arrowhead along the path at fraction ``frac`` of its samples."""
    ok = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
    if ok.size < 50:  # too short a path for an arrow to read well
        return
    k = ok[int(frac * (ok.size - 1))]
    k2 = min(k + max(1, ok.size // 100), ok[-1])
    if k2 == k or (x[k2] == x[k] and y[k2] == y[k]):
        return
    ax.annotate("", xy=(x[k2], y[k2]), xytext=(x[k], y[k]),
                arrowprops=dict(arrowstyle="-|>", color=color, lw=0.8, mutation_scale=9,
                                shrinkA=0, shrinkB=0), zorder=7)


def xy_scale(*arrays: np.ndarray | None) -> tuple[float, str]:
    """(scale, unit) shared by xy paths given in m: mm unless one leaves the 1 m box."""
    vals = [a for a in arrays if a is not None and a.size]
    return display("m", np.concatenate([np.ravel(a) for a in vals]) if vals else None)


def set_xy_axes(ax: Any, unit: str) -> None:
    ax.set_xlabel(f"$x$ ({unit})")
    ax.set_ylabel(f"$y$ ({unit})")
    ax.set_aspect("equal", adjustable="datalim")
