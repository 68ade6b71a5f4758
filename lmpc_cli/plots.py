"""Paper figures from the HDF5 artifacts (plan, flight, trial-loop folders).

Every figure is drawn with matplotlib's object-oriented API on an Agg canvas
(no display, no pyplot state), inside a :func:`matplotlib.rc_context` so that
the caller's rcParams are never changed. Figures are sized for a paper
(3.5 in single column, 7 in double column), saved at 300 dpi as PNG (and as
PDF next to it when ``pdf=True``), and written atomically: to a temporary file
in the output folder, then renamed over the final name.

Figures and the paper:

* :func:`plot_plan` -- Fig. 2 (a specified state, desired vs feasible, and an
  unspecified state of the feasible trajectory), the xy path and the inputs.
* :func:`plot_flight` -- one flight: xy path, states, inputs, solver timing.
* :func:`plot_report` -- Fig. 4 (xy paths of all trials of the learning loop)
  and the xy error per trial.
* :func:`plot_compare` -- xy paths of several controllers.

Display units (conversion happens only here; artifacts stay SI): lengths in
mm when the motion stays within 1 m (else m), angles in deg, angular rates in
deg/s, solver times in microseconds. State order and names are those of
:mod:`lmpc_cli.frames` unless the plan's ``model`` attributes say otherwise.

Input files are read with h5py against the contract of
``../shared/ARTIFACTS.md`` (schema version 1); a file that does not follow it
raises :class:`lmpc_cli.errors.ArtifactError` naming the file and the item.
"""

from __future__ import annotations

import dataclasses
import os
import re
import tempfile
from pathlib import Path
from typing import Any, Mapping, Sequence

import h5py
import numpy as np
from cycler import cycler
from matplotlib import colormaps, rc_context
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from . import __version__, frames
from .errors import ArtifactError

__all__ = ["plot_plan", "plot_flight", "plot_report", "plot_compare", "xy_errors"]

# ----------------------------------------------------------------------------
# Style
# ----------------------------------------------------------------------------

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

_STYLE = {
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
# Reading artifacts
# ----------------------------------------------------------------------------


@dataclasses.dataclass
class _Plan:
    path: Path
    t: np.ndarray  # (K,) s
    x: np.ndarray  # (K, n) feasible (parametrized) trajectory
    u: np.ndarray  # (K, m) input deviation
    des_t: np.ndarray  # (K,)
    des_x: np.ndarray  # (K, n), NaN where not specified
    u_min: np.ndarray  # (m,)
    u_max: np.ndarray  # (m,)
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    state_units: tuple[str, ...]
    input_units: tuple[str, ...]
    T: float | None
    Ts: float | None
    t_task: tuple[float, float] | None = None  # the task without lead-in/out, from plan/stats


@dataclasses.dataclass
class _Flight:
    path: Path
    t: np.ndarray  # (K,)
    x: np.ndarray  # (K, n): x_true if present, else the estimate x
    x_ref: np.ndarray | None
    u: np.ndarray
    u_ref: np.ndarray | None
    solve_s: np.ndarray | None
    step_s: np.ndarray | None
    iterations: np.ndarray | None
    converged: np.ndarray | None  # bool, from timing/converged or iterations vs max
    deadline_miss: np.ndarray | None
    has_truth: bool
    controller: str
    trial: int | None
    status: str
    status_reason: str
    state_names: tuple[str, ...] | None  # only if the flight file carries them


def _str(value: Any) -> str:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.ndarray) and value.shape == ():
        return _str(value[()])
    return str(value)


def _strs(value: Any) -> tuple[str, ...] | None:
    if value is None:
        return None
    if isinstance(value, (str, bytes)):
        return (_str(value),)
    return tuple(_str(v) for v in np.atleast_1d(value))


class _Reader:
    """An opened artifact that names itself in every error."""

    def __init__(self, path: str | os.PathLike, schema: str):
        self.path = Path(path)
        if not self.path.is_file():
            raise ArtifactError(f"{self.path}: no such file (expected an {schema} artifact)")
        try:
            self.f = h5py.File(self.path, "r")
        except OSError as exc:
            raise ArtifactError(f"{self.path}: not a readable HDF5 file ({exc})") from None
        try:
            got = self.f.attrs.get("schema")
            if got is None:
                raise ArtifactError(f"{self.path}: missing root attribute 'schema' (expected {schema!r})")
            if _str(got) != schema:
                raise ArtifactError(f"{self.path}: schema attribute is {_str(got)!r}, expected {schema!r}")
            ver = self.f.attrs.get("schema_version")
            if ver is None:
                raise ArtifactError(f"{self.path}: missing root attribute 'schema_version'")
            if int(np.asarray(ver)) != 1:
                raise ArtifactError(f"{self.path}: schema_version {int(np.asarray(ver))} is not supported "
                                    f"(this reader knows version 1)")
        except BaseException:
            self.f.close()
            raise

    def __enter__(self) -> "_Reader":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.f.close()

    def has(self, name: str) -> bool:
        return name in self.f and isinstance(self.f[name], h5py.Dataset)

    def ds(self, name: str, shape: Sequence[int | None] | None = None, optional: bool = False,
           dtype: Any = float) -> np.ndarray | None:
        if name not in self.f:
            if optional:
                return None
            raise ArtifactError(f"{self.path}: missing dataset '{name}'")
        obj = self.f[name]
        if not isinstance(obj, h5py.Dataset):
            raise ArtifactError(f"{self.path}: '{name}' is a group, expected a dataset")
        arr = np.asarray(obj[()], dtype=dtype)
        if shape is not None:
            ok = arr.ndim == len(shape) and all(e is None or e == a for e, a in zip(shape, arr.shape))
            if not ok:
                want = "(" + ", ".join("*" if e is None else str(e) for e in shape) + ")"
                raise ArtifactError(f"{self.path}: dataset '{name}' has shape {arr.shape}, expected {want}")
        return arr

    def attr(self, group: str, name: str, default: Any = None) -> Any:
        obj = self.f.get(group) if group not in ("", "/") else self.f
        if obj is None:
            return default
        return obj.attrs.get(name, default)


def _default_state_names(n: int) -> tuple[str, ...]:
    return frames.STATE_NAMES if n == len(frames.STATE_NAMES) else tuple(f"x{i + 1}" for i in range(n))


def _default_input_names(m: int) -> tuple[str, ...]:
    return frames.INPUT_NAMES if m == len(frames.INPUT_NAMES) else tuple(f"u{i + 1}" for i in range(m))


def _units_for(names: Sequence[str], given: tuple[str, ...] | None, known: Sequence[str],
               known_units: Sequence[str]) -> tuple[str, ...]:
    if given is not None and len(given) == len(names):
        return tuple("" if u in ("-", "None") else u for u in given)
    table = dict(zip(known, known_units))
    return tuple(table.get(nm, "") for nm in names)


def _names_attr(r: _Reader, key: str, size: int, default: tuple[str, ...]) -> tuple[str, ...]:
    names = _strs(r.attr("model", key))
    if names is None:
        return default
    if len(names) != size:
        raise ArtifactError(f"{r.path}: model attribute '{key}' has {len(names)} names, expected {size}")
    return names


def _read_plan(path: str | os.PathLike) -> _Plan:
    with _Reader(path, "lmpc.plan") as r:
        t = r.ds("plan/t", (None,))
        K = t.shape[0]
        x = r.ds("plan/x", (K, None))
        n = x.shape[1]
        u = r.ds("plan/u", (K, None))
        m = u.shape[1]
        des_t = r.ds("desired/t", (None,))
        des_x = r.ds("desired/x", (des_t.shape[0], n))
        u_min = r.ds("model/u_min", (m,))
        u_max = r.ds("model/u_max", (m,))
        snames = _names_attr(r, "state_names", n, _default_state_names(n))
        inames = _names_attr(r, "input_names", m, _default_input_names(m))
        sunits = _units_for(snames, _strs(r.attr("model", "state_units")), frames.STATE_NAMES,
                            frames.STATE_UNITS)
        iunits = _units_for(inames, _strs(r.attr("model", "input_units")), frames.INPUT_NAMES,
                            frames.INPUT_UNITS)
        T = r.attr("plan", "T")
        Ts = r.attr("plan", "Ts")
        t0, t1 = r.attr("plan/stats", "t_task_start"), r.attr("plan/stats", "t_task_end")
        task = (float(t0), float(t1)) if t0 is not None and t1 is not None else None
        return _Plan(r.path, t, x, u, des_t, des_x, u_min, u_max, snames, inames, sunits, iunits,
                     None if T is None else float(T), None if Ts is None else float(Ts), task)


def _read_flight(path: str | os.PathLike) -> _Flight:
    with _Reader(path, "lmpc.flight") as r:
        t = r.ds("t", (None,))
        K = t.shape[0]
        x_est = r.ds("x", (K, None))
        n = x_est.shape[1]
        u = r.ds("u", (K, None))
        m = u.shape[1]
        x_true = r.ds("x_true", (K, n), optional=True)
        x_ref = r.ds("x_ref", (K, n), optional=True)
        u_ref = r.ds("u_ref", (K, m), optional=True)
        solve = r.ds("timing/solve_s", (K,), optional=True)
        step = r.ds("timing/step_s", (K,), optional=True)
        iters = r.ds("timing/iterations", (K,), optional=True)
        miss = r.ds("timing/deadline_miss", (K,), optional=True, dtype=bool)
        # Convergence is not in contract v1: use timing/converged when a
        # writer adds it, else iterations against a max_iterations attribute.
        conv = r.ds("timing/converged", (K,), optional=True, dtype=bool)
        if conv is None and iters is not None:
            max_it = r.attr("timing/iterations", "max_iterations", r.attr("", "max_iterations"))
            if max_it is not None:
                conv = iters < float(np.asarray(max_it))
        trial = r.attr("", "trial")
        snames = _strs(r.attr("", "state_names"))
        return _Flight(
            r.path, t, x_est if x_true is None else x_true, x_ref, u, u_ref, solve, step, iters, conv,
            miss, x_true is not None, _str(r.attr("", "controller", "")),
            None if trial is None else int(np.asarray(trial)), _str(r.attr("", "status", "")),
            _str(r.attr("", "status_reason", "")),
            snames if snames is not None and len(snames) == n else None)


def _flight_names(fl: _Flight, plan: _Plan | None) -> tuple[str, ...]:
    n = fl.x.shape[1]
    if plan is not None and len(plan.state_names) == n:
        return plan.state_names
    return fl.state_names or _default_state_names(n)


def _xy_index(names: Sequence[str]) -> tuple[int, int] | None:
    if "x" in names and "y" in names:
        return names.index("x"), names.index("y")
    return None


# ----------------------------------------------------------------------------
# Errors against the desired path
# ----------------------------------------------------------------------------


def _desired_at(des_t: np.ndarray, des_col: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Desired values linearly interpolated at ``t``; NaN outside [des_t[0], des_t[-1]]
    and wherever either neighbouring desired sample is NaN."""
    out = np.full(t.shape, np.nan)
    if des_t.size == 0:
        return out
    if des_t.size == 1:
        out[np.isclose(t, des_t[0])] = des_col[0]
        return out
    inside = (t >= des_t[0]) & (t <= des_t[-1])
    tt = t[inside]
    hi = np.clip(np.searchsorted(des_t, tt, side="left"), 1, des_t.size - 1)
    lo = hi - 1
    w = (tt - des_t[lo]) / np.where(des_t[hi] > des_t[lo], des_t[hi] - des_t[lo], 1.0)
    a, b = des_col[lo], des_col[hi]
    val = np.where(w <= 0.0, a, np.where(w >= 1.0, b, (1.0 - w) * a + w * b))
    ok = np.isfinite(a) & np.isfinite(b)
    val[~ok] = np.nan
    out[inside] = val
    return out


def _errors(fl: _Flight, plan: _Plan | None, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray, str]:
    """Per-sample xy error (m), its sample times, and what it is measured against."""
    ij = _xy_index(names)
    if ij is None:
        raise ArtifactError(f"{fl.path}: the model has no states named 'x' and 'y'; no xy error")
    ix, iy = ij
    if plan is not None:
        dx = _desired_at(plan.des_t, plan.des_x[:, ix], fl.t)
        dy = _desired_at(plan.des_t, plan.des_x[:, iy], fl.t)
        against = "desired"
    elif fl.x_ref is not None:
        dx, dy, against = fl.x_ref[:, ix], fl.x_ref[:, iy], "x_ref"
    else:
        raise ArtifactError(f"{fl.path}: no plan given and missing dataset 'x_ref'")
    ex, ey = fl.x[:, ix] - dx, fl.x[:, iy] - dy
    ok = np.isfinite(ex) & np.isfinite(ey)
    if plan is not None and plan.t_task is not None:  # the task proper, as lmpc report tabulates it
        ok &= (fl.t >= plan.t_task[0] - 1e-9) & (fl.t <= plan.t_task[1] + 1e-9)
    return np.hypot(ex[ok], ey[ok]), fl.t[ok], against


def xy_errors(flight_path: str | os.PathLike, plan_path: str | os.PathLike | None = None) -> dict:
    r"""Horizontal position error of a flight against the desired path.

    .. math::

        e_k = \left\| \begin{pmatrix} x(t_k) - x_{\mathrm{des}}(t_k) \\
              y(t_k) - y_{\mathrm{des}}(t_k) \end{pmatrix} \right\|_2, \quad
        \mathrm{rms} = \sqrt{\tfrac{1}{n} \textstyle\sum_k e_k^2}, \quad
        \max = \max_k e_k

    The flown path is the flight's ``x_true`` when present (simulated plants),
    else the controller's estimate ``x``; both are sampled at the flight's
    controller times ``t`` (s, same time origin as the plan). The desired path
    is the plan's ``desired/x`` (states named ``x`` and ``y``), **linearly
    interpolated** from ``desired/t`` to each flight time ``t_k``
    (``numpy.interp``-style, no extrapolation). A sample ``k`` counts only if
    ``t_k`` lies within ``[desired/t[0], desired/t[-1]]``, both desired
    samples bracketing it are finite (desired is NaN where a state is not
    specified), the flown position is finite and, when the plan records its
    task window (``plan/stats`` attributes ``t_task_start``, ``t_task_end``),
    ``t_k`` lies within it: lead-in and lead-out hovers are not counted, as in
    ``lmpc report``'s table (:func:`lmpc_cli.fly.tracking_errors`).

    Parameters
    ----------
    flight_path : path of an ``lmpc.flight`` file
    plan_path : path of the ``lmpc.plan`` file flown, optional.
        When omitted, ``plan.h5`` next to the flight is used if it exists;
        otherwise the error is taken against the flight's ``x_ref`` (the
        feasible plan, not the desired path) and ``against`` says so.

    Returns
    -------
    dict with ``rms_m`` and ``max_m`` (float, m; NaN when ``n == 0``),
    ``n`` (int, number of samples used) and ``against`` (``"desired"`` or
    ``"x_ref"``).

    Raises
    ------
    ArtifactError : a file breaks the contract or the model has no x/y states.
    """
    fl = _read_flight(flight_path)
    if plan_path is None:
        sibling = Path(flight_path).with_name("plan.h5")
        plan_path = sibling if sibling.is_file() else None
    plan = _read_plan(plan_path) if plan_path is not None else None
    e, _, against = _errors(fl, plan, _flight_names(fl, plan))
    if e.size == 0:
        return {"rms_m": float("nan"), "max_m": float("nan"), "n": 0, "against": against}
    return {"rms_m": float(np.sqrt(np.mean(e ** 2))), "max_m": float(np.max(e)), "n": int(e.size),
            "against": against}


# ----------------------------------------------------------------------------
# Units, labels, saving
# ----------------------------------------------------------------------------

_PRETTY = {
    "x": "$x$", "y": "$y$", "z": "$z$",
    "vx": "$v_x$", "vy": "$v_y$", "vz": "$v_z$",
    "roll": r"roll $\phi$", "pitch": r"pitch $\theta$", "yaw": r"yaw $\psi$",
    "wx": r"$\omega_x$", "wy": r"$\omega_y$", "wz": r"$\omega_z$",
}


def _pretty(name: str) -> str:
    if name in _PRETTY:
        return _PRETTY[name]
    mt = re.fullmatch(r"([A-Z])([xyz])(\d+)", name)  # Tx1 -> T_{x,1}
    if mt:
        return f"${mt.group(1)}_{{{mt.group(2)},{mt.group(3)}}}$"
    return name.replace("$", r"\$")


def _display(unit: str, values: np.ndarray | None = None) -> tuple[float, str]:
    """(scale, display unit) for a SI unit; lengths in mm when |values| < 1 m."""
    if unit == "m":
        big = values is not None and np.any(np.isfinite(values)) and np.nanmax(np.abs(values)) >= 1.0
        return (1.0, "m") if big else (1e3, "mm")
    if unit == "rad":
        return 180.0 / np.pi, "deg"
    if unit == "rad/s":
        return 180.0 / np.pi, "deg/s"
    return 1.0, unit


def _label(name: str, unit: str) -> str:
    return f"{_pretty(name)} ({unit})" if unit else _pretty(name)


def _new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    fig.get_layout_engine().set(w_pad=0.02, h_pad=0.02, wspace=0.04, hspace=0.04)
    return fig


def _save(fig: Figure, outdir: Path, stem: str, pdf: bool) -> list[Path]:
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


def _outdir(outdir: str | os.PathLike) -> Path:
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    return out


def _legend_above(ax: Any, ncol: int, **kw: Any) -> Any:
    """A legend in a row above the axes, so it never covers data."""
    kw.setdefault("handlelength", 2.0)
    # (mode="expand" would be neater, but breaks constrained layout on a
    # second savefig of the same figure: PNG then PDF.)
    return ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.01), ncol=max(1, ncol),
                     borderaxespad=0.0, **kw)


def _mark_start(ax: Any, x: np.ndarray, y: np.ndarray, color: str = "0.15") -> None:
    ok = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
    if ok.size:
        ax.plot(x[ok[0]], y[ok[0]], "o", ms=3.5, mfc="white", mec=color, mew=0.8, zorder=5)


def _mark_direction(ax: Any, x: np.ndarray, y: np.ndarray, color: str = "0.15", frac: float = 0.12) -> None:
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


def _xy_scale(*arrays: np.ndarray) -> tuple[float, str]:
    vals = [a for a in arrays if a is not None and a.size]
    return _display("m", np.concatenate([np.ravel(a) for a in vals]) if vals else None)


def _set_xy_axes(ax: Any, unit: str) -> None:
    ax.set_xlabel(f"$x$ ({unit})")
    ax.set_ylabel(f"$y$ ({unit})")
    ax.set_aspect("equal", adjustable="datalim")


# ----------------------------------------------------------------------------
# Inputs (plan and flight share one figure builder)
# ----------------------------------------------------------------------------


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
            return [(_pretty(k + "0").replace(",0", "") if re.fullmatch(r"[A-Z][xyz]", k) else k, v)
                    for k, v in groups.items()]
    return [(_pretty(nm), [i]) for i, nm in enumerate(names)]


def _inputs_figure(t: np.ndarray, u: np.ndarray, names: Sequence[str], units: Sequence[str],
                   u_min: np.ndarray | None, u_max: np.ndarray | None,
                   u_ref: np.ndarray | None = None) -> Figure:
    """Inputs over time, one panel per group; ``u_ref`` dashed; the box shaded.

    Panel legends name the group's members; one legend above the figure
    explains the line styles (applied / plan / bounds)."""
    groups = _input_groups(names)
    ncol = min(3, len(groups))
    nrow = -(-len(groups) // ncol)
    fig = _new_figure(DOUBLE if ncol > 1 else SINGLE, 0.55 + 1.8 * nrow)
    axes = fig.subplots(nrow, ncol, sharex=True, squeeze=False)
    for ax in axes.flat[len(groups):]:
        ax.set_visible(False)
    any_box = False
    for g, (title, idx) in enumerate(groups):
        ax = axes.flat[g]
        unit = units[idx[0]] if all(units[i] == units[idx[0]] for i in idx) else ""
        data = [u[:, idx]] + ([u_ref[:, idx]] if u_ref is not None else [])
        for c, i in enumerate(idx):
            color = PALETTE[c % len(PALETTE)]
            ax.plot(t, u[:, i], color=color, lw=0.9, label=_pretty(names[i]), zorder=3)
            if u_ref is not None:
                ax.plot(t, u_ref[:, i], color=color, lw=0.7, ls=_DASH, alpha=0.9, zorder=4)
        if u_min is not None and u_max is not None:
            any_box |= _draw_box(ax, u_min[idx], u_max[idx], np.concatenate([np.ravel(d) for d in data]),
                                 unit)
        if len(idx) > 1:
            _legend_above(ax, len(idx), handlelength=1.6)
        ax.set_ylabel(_label(names[idx[0]], unit) if len(idx) == 1 else (f"{title} ({unit})" if unit else title))
        if t.size > 1:
            ax.set_xlim(t[0], t[-1])
    for ax in axes.flat[max(0, len(groups) - ncol):len(groups)]:
        ax.set_xlabel("time (s)")
        ax.xaxis.set_tick_params(labelbottom=True)
    fig.align_ylabels(axes[:, 0])
    handles, labels = [], []
    if u_ref is not None:
        handles += [Line2D([], [], color="0.3", lw=0.9), Line2D([], [], color="0.3", lw=0.7, ls=_DASH)]
        labels += ["applied", "plan"]
    if any_box:
        handles.append(Line2D([], [], **_BOUND))
        labels.append("bounds (deviation from hover)")
    if handles:
        fig.legend(handles, labels, loc="outside upper center", ncol=len(handles))
    return fig


_DASH = (0, (3, 1.5))
_BOUND = dict(color="0.35", lw=0.7, ls=(0, (1, 1.2)))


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
            ax.axhline(vals[0], **_BOUND, zorder=2)
            ax.axhspan(min(vals[0], edge), max(vals[0], edge), color="0.9", lw=0, zorder=0)
        else:
            for c, v in enumerate(vals):
                ax.axhline(v, color=PALETTE[c % len(PALETTE)], lw=0.7, ls=_BOUND["ls"], zorder=2)
    ax.set_ylim(y0, y1)
    return True


# ----------------------------------------------------------------------------
# Plan figures (Fig. 2)
# ----------------------------------------------------------------------------


def _fig2_states(plan: _Plan) -> tuple[int | None, int | None]:
    names = plan.state_names
    spec = np.any(np.isfinite(plan.des_x), axis=0)
    unspec_all = ~spec
    upper = names.index("x") if "x" in names else (int(np.flatnonzero(spec)[0]) if spec.any() else None)
    if "pitch" in names:
        lower = names.index("pitch")
    elif unspec_all.any():
        lower = int(np.flatnonzero(unspec_all)[0])
    else:
        partial = np.flatnonzero(np.any(~np.isfinite(plan.des_x), axis=0))
        others = [i for i in partial if i != upper] or [i for i in range(len(names)) if i != upper]
        lower = int(others[0]) if others else None
    return upper, lower


def _interval_lines(ax: Any, plan: _Plan) -> None:
    """Faint vertical lines at the interval boundaries jT (as in Fig. 1), if few."""
    if plan.T is None or plan.T <= 0 or plan.t.size < 2:
        return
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
    plan = _read_plan(plan_path)
    out = _outdir(outdir)
    written: list[Path] = []
    with rc_context(_STYLE):
        upper, lower = _fig2_states(plan)
        panels = [i for i in (upper, lower) if i is not None]
        if panels:
            fig = _new_figure(SINGLE, 1.15 + 1.2 * len(panels))
            axes = np.atleast_1d(fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0])
            for k, (ax, i) in enumerate(zip(axes, panels)):
                name, unit = plan.state_names[i], plan.state_units[i]
                scale, du = _display(unit, np.concatenate([plan.x[:, i], plan.des_x[:, i]]))
                des = plan.des_x[:, i]
                if np.any(np.isfinite(des)):
                    ax.plot(plan.des_t, scale * des, **DESIRED, label="desired", zorder=3)
                ax.plot(plan.t, scale * plan.x[:, i], color=BLUE, label="feasible (parametrized)", zorder=2)
                _interval_lines(ax, plan)
                ax.set_ylabel(_label(name, du))
                if k == 0:
                    _legend_above(ax, 2)
                elif not np.any(np.isfinite(des)):
                    ax.text(0.02, 0.95, "not specified", transform=ax.transAxes, ha="left", va="top",
                            fontsize=6.5, color="0.35")
            axes[-1].set_xlabel("time (s)")
            axes[-1].set_xlim(plan.t[0], plan.t[-1])
            fig.align_ylabels(axes)
            written += _save(fig, out, "plan_fig2", pdf)

        ij = _xy_index(plan.state_names)
        if ij is not None:
            ix, iy = ij
            scale, du = _xy_scale(plan.x[:, [ix, iy]], plan.des_x[:, [ix, iy]])
            fig = _new_figure(SINGLE, SINGLE)
            ax = fig.subplots()
            ax.plot(scale * plan.des_x[:, ix], scale * plan.des_x[:, iy], **DESIRED, label="desired", zorder=4)
            ax.plot(scale * plan.x[:, ix], scale * plan.x[:, iy], color=BLUE, lw=1.3,
                    label="feasible (parametrized)", zorder=3)
            _mark_start(ax, scale * plan.x[:, ix], scale * plan.x[:, iy])
            _mark_direction(ax, scale * plan.x[:, ix], scale * plan.x[:, iy], color=BLUE)
            _set_xy_axes(ax, du)
            _legend_above(ax, 2)
            written += _save(fig, out, "plan_xy", pdf)

        fig = _inputs_figure(plan.t, plan.u, plan.input_names, plan.input_units, plan.u_min, plan.u_max)
        written += _save(fig, out, "plan_inputs", pdf)
    return written


# ----------------------------------------------------------------------------
# Flight figures
# ----------------------------------------------------------------------------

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
    groups += [(_pretty(nm), [i]) for i, nm in enumerate(names) if i not in used]
    return groups


def _flight_units(names: Sequence[str], plan: _Plan | None) -> tuple[str, ...]:
    if plan is not None and len(plan.state_units) == len(names):
        return plan.state_units
    return _units_for(names, None, frames.STATE_NAMES, frames.STATE_UNITS)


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
      ``timing/step_s`` (us) with median and 99th percentile (only when
      timing data are present).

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
    fl = _read_flight(flight_path)
    plan = _read_plan(plan_path) if plan_path is not None else None
    if plan is not None and plan.x.shape[1] != fl.x.shape[1]:
        raise ArtifactError(f"{fl.path}: {fl.x.shape[1]} states, but plan {plan.path} has {plan.x.shape[1]}")
    names = _flight_names(fl, plan)
    units = _flight_units(names, plan)
    m = fl.u.shape[1]
    out = _outdir(outdir)
    flown = "flown (true)" if fl.has_truth else "flown (estimate)"
    written: list[Path] = []
    with rc_context(_STYLE):
        ij = _xy_index(names)
        if ij is not None:
            ix, iy = ij
            cols = [ix, iy]
            scale, du = _xy_scale(fl.x[:, cols], None if fl.x_ref is None else fl.x_ref[:, cols])
            fig = _new_figure(SINGLE, SINGLE)
            ax = fig.subplots()
            if plan is not None:
                ax.plot(scale * plan.des_x[:, ix], scale * plan.des_x[:, iy], **DESIRED, label="desired",
                        zorder=5)
            if fl.x_ref is not None:
                ax.plot(scale * fl.x_ref[:, ix], scale * fl.x_ref[:, iy], color=SKY, lw=1.6,
                        label="plan (feasible)", zorder=3)
            status = "" if fl.status in ("", "completed") else f", {fl.status}"
            ax.plot(scale * fl.x[:, ix], scale * fl.x[:, iy], color=VERMILLION, lw=0.9,
                    label=flown[:-1] + status + ")", zorder=4)
            _mark_start(ax, scale * fl.x[:, ix], scale * fl.x[:, iy], VERMILLION)
            _mark_direction(ax, scale * fl.x[:, ix], scale * fl.x[:, iy], VERMILLION)
            _set_xy_axes(ax, du)
            _legend_above(ax, len(ax.get_lines()))
            written += _save(fig, out, "flight_xy", pdf)

        written += _save(_states_figure(fl, names, units, flown), out, "flight_states", pdf)

        inames = plan.input_names if plan is not None else _default_input_names(m)
        iunits = (plan.input_units if plan is not None
                  else _units_for(inames, None, frames.INPUT_NAMES, frames.INPUT_UNITS))
        fig = _inputs_figure(fl.t, fl.u, inames, iunits, None if plan is None else plan.u_min,
                             None if plan is None else plan.u_max, u_ref=fl.u_ref)
        written += _save(fig, out, "flight_inputs", pdf)

        if fl.solve_s is not None or fl.step_s is not None:
            written += _save(_timing_figure(fl, None if plan is None else plan.Ts), out, "flight_timing", pdf)
    return written


def _states_figure(fl: _Flight, names: Sequence[str], units: Sequence[str], flown: str) -> Figure:
    groups = _state_groups(names)
    ncol = 2 if len(groups) > 1 else 1
    nrow = -(-len(groups) // ncol)
    fig = _new_figure(DOUBLE if ncol > 1 else SINGLE, 0.65 + 1.55 * nrow)
    axes = fig.subplots(nrow, ncol, sharex=True, squeeze=False)
    for ax in axes.flat[len(groups):]:
        ax.set_visible(False)
    for g, (title, idx) in enumerate(groups):
        ax = axes.flat[g]
        unit = units[idx[0]] if all(units[i] == units[idx[0]] for i in idx) else ""
        vals = fl.x[:, idx] if fl.x_ref is None else np.concatenate([fl.x[:, idx], fl.x_ref[:, idx]])
        scale, du = _display(unit, vals)
        for c, i in enumerate(idx):
            color = PALETTE[c % len(PALETTE)]
            ax.plot(fl.t, scale * fl.x[:, i], color=color, lw=0.9, label=_pretty(names[i]), zorder=3)
            if fl.x_ref is not None:
                ax.plot(fl.t, scale * fl.x_ref[:, i], color=color, lw=0.8, ls=_DASH, alpha=0.9, zorder=4)
        if len(idx) > 1:
            _legend_above(ax, len(idx), handlelength=1.6)
        ylabel = title if len(idx) > 1 else _pretty(names[idx[0]])
        ax.set_ylabel(f"{ylabel} ({du})" if du else ylabel)
        if fl.t.size > 1:
            ax.set_xlim(fl.t[0], fl.t[-1])
    for ax in axes.flat[max(0, len(groups) - ncol):len(groups)]:
        ax.set_xlabel("time (s)")
        ax.xaxis.set_tick_params(labelbottom=True)
    fig.align_ylabels(axes[:, 0])
    handles = [Line2D([], [], color="0.3", lw=0.9)]
    labels = [flown]
    if fl.x_ref is not None:
        handles.append(Line2D([], [], color="0.3", lw=0.8, ls=_DASH))
        labels.append("reference (plan)")
    fig.legend(handles, labels, loc="outside upper center", ncol=len(handles))
    return fig


def _fmt_time(us: float) -> str:
    """A duration given in microseconds, in us below 1 ms, else in ms or s."""
    if us < 1e3:
        return f"{us:.3g} \u00b5s"
    if us < 1e6:
        return f"{us / 1e3:.3g} ms"
    return f"{us / 1e6:.3g} s"


def _timing_figure(fl: _Flight, Ts: float | None) -> Figure:
    """Histograms of solver and control-step times with median and p99.

    Log-spaced bins on a log axis when the times spread over more than a
    factor 10 (a few saturated solves among fast ones); the controller period
    ``Ts`` is marked on the step-time panel when it is within reach."""
    series = [(lbl, d) for lbl, d in (("solver time", fl.solve_s), ("control step time", fl.step_s))
              if d is not None]
    fig = _new_figure(DOUBLE if len(series) > 1 else SINGLE, 2.45)
    axes = np.atleast_1d(fig.subplots(1, len(series), squeeze=False)[0])
    K = fl.t.size
    notes = [f"{K} steps"]
    if fl.converged is not None:
        notes.append(f"{int(np.count_nonzero(~fl.converged))} not converged")
    if fl.iterations is not None:
        it = fl.iterations[np.isfinite(fl.iterations)]
        if it.size:
            notes.append(f"iterations median {np.median(it):.0f}, max {np.max(it):.0f}")
    if fl.deadline_miss is not None:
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
        ax.axvline(p99, color=VERMILLION, lw=1.0, ls=_DASH, label=f"p99 {_fmt_time(p99)}", zorder=3)
        ncol = 2
        if label == "control step time" and Ts is not None and Ts > 0:
            period = 1e6 * Ts
            if period <= 3.0 * us.max():
                ax.axvline(period, color="0.2", lw=0.9, ls=(0, (1, 1)), label=f"period {_fmt_time(period)}")
                ncol = 3
            else:
                ax.plot([], [], " ", label=f"max {100 * us.max() / period:.2g} % of the {_fmt_time(period)} period")
                ncol = 3
        _legend_above(ax, ncol, handlelength=1.6)
    return fig


# ----------------------------------------------------------------------------
# Trial loop (Fig. 4)
# ----------------------------------------------------------------------------


def _trial_dirs(run_dir: Path) -> list[tuple[int, Path]]:
    trials = []
    for p in run_dir.iterdir() if run_dir.is_dir() else ():
        mt = re.fullmatch(r"trial_(\d+)", p.name)
        if mt and p.is_dir():
            trials.append((int(mt.group(1)), p))
    return sorted(trials)


def _trial_colors(count: int) -> list:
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
    against its own plan's desired path (they are the same task) as in
    :func:`xy_errors`. ``summary.json`` is not needed.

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
    trials = _trial_dirs(run)
    if not trials:
        raise ArtifactError(f"{run}: no trial_<K> folders found")
    out = _outdir(run if outdir is None else outdir)
    flights, plans = [], []
    for k, d in trials:
        fpath = d / "flight.h5"
        if not fpath.is_file():
            raise ArtifactError(f"{d}: missing flight.h5")
        flights.append((k, _read_flight(fpath)))
        plans.append(_read_plan(d / "plan.h5") if (d / "plan.h5").is_file() else None)
    first_plan = next((p for p in plans if p is not None), None)
    if first_plan is None:
        raise ArtifactError(f"{trials[0][1]}: missing plan.h5 (needed for the desired path)")
    names = first_plan.state_names
    ij = _xy_index(names)
    if ij is None:
        return []
    ix, iy = ij
    stats = []
    for (k, fl), p in zip(flights, plans):
        e, te, _ = _errors(fl, p if p is not None else first_plan, names)
        stats.append((k, e, te))

    written: list[Path] = []
    with rc_context(_STYLE):
        des = first_plan.des_x[:, [ix, iy]]
        scale, du = _xy_scale(des, *[fl.x[:, [ix, iy]] for _, fl in flights])
        colors = _trial_colors(len(flights))
        fig = _new_figure(DOUBLE, 3.35)
        ax, az = fig.subplots(1, 2, gridspec_kw=dict(width_ratios=(1.0, 1.0)))
        for a in (ax, az):
            a.plot(scale * des[:, 0], scale * des[:, 1], **DESIRED, zorder=4)
            for (k, fl), c in zip(flights, colors):
                a.plot(scale * fl.x[:, ix], scale * fl.x[:, iy], color=c, lw=1.0, zorder=3)
        _mark_start(ax, scale * des[:, 0], scale * des[:, 1])
        _mark_direction(ax, scale * des[:, 0], scale * des[:, 1], frac=0.2)
        _set_xy_axes(ax, du)
        az.set_xlabel(f"$x$ ({du})")
        az.set_ylabel(f"$y$ ({du})")
        ax.set_title("(a) all trials", loc="left")
        # zoom where trial 1 departs farthest from the desired path
        win = _zoom_window(flights[0][1].x[:, [ix, iy]], des)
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
        handles = [Line2D([], [], **DESIRED)] + [Line2D([], [], color=c, lw=1.2) for c in colors]
        labels = ["desired"] + [
            f"trial {k}" + ("" if fl.status in ("", "completed") else f" ({fl.status})") for k, fl in flights]
        fig.legend(handles, labels, loc="outside upper center", ncol=min(len(labels), 8), handlelength=2.0)
        written += _save(fig, out, "fig4_paths", pdf)

        fig = _new_figure(SINGLE, 2.4)
        ax = fig.subplots()
        ks = np.array([k for k, _, _ in stats])
        rms = np.array([np.sqrt(np.mean(e ** 2)) if e.size else np.nan for _, e, _ in stats])
        mx = np.array([np.max(e) if e.size else np.nan for _, e, _ in stats])
        escale, eu = (1e3, "mm") if np.nanmax(np.concatenate([mx, [0.0]])) < 1.0 else (1.0, "m")
        ax.plot(ks, escale * rms, "o-", color=BLUE, lw=0.9, ms=3.5, label="RMS", zorder=3)
        ax.plot(ks, escale * mx, "s-", color=VERMILLION, lw=0.9, ms=3.5, label="maximum", zorder=3)
        ax.set_xlabel("trial")
        ax.set_ylabel(f"$xy$ position error ({eu})")
        ax.set_xticks(ks if ks.size <= 12 else ks[:: int(np.ceil(ks.size / 12))])
        ax.set_xlim(ks.min() - 0.4, ks.max() + 0.4)
        top = np.nanmax(np.concatenate([escale * mx, [0.0]]))
        ax.set_ylim(0.0, 1.08 * top if top > 0 else 1.0)
        _legend_above(ax, 2)
        written += _save(fig, out, "error_per_trial", pdf)
    return written


# ----------------------------------------------------------------------------
# Controller comparison
# ----------------------------------------------------------------------------


def plot_compare(results: Mapping[str, Mapping[str, Any]], outdir: str | os.PathLike,
                 pdf: bool = False) -> list[Path]:
    """xy paths of several controllers over the desired path.

    Parameters
    ----------
    results : mapping controller name -> ``{"plan": plan_path, "trial_1": flight_path,
        "trial_6": flight_path or None, ...}``. Every ``trial_<K>`` key with a
        path becomes one panel (sorted by K), showing each controller's flight
        of that trial; legend entries carry the RMS xy error against the
        desired path (:func:`xy_errors`).
    outdir : output folder, created if needed
    pdf : also write a PDF next to the PNG

    Writes ``compare_xy.png``. Returns the list of files written.
    """
    if not results:
        raise ArtifactError("plot_compare: no results given")
    plans: dict[str, _Plan | None] = {}
    trial_keys: set[int] = set()
    for name, entry in results.items():
        plan_path = entry.get("plan")
        plans[name] = _read_plan(plan_path) if plan_path is not None else None
        for key, val in entry.items():
            mt = re.fullmatch(r"trial_(\d+)", str(key))
            if mt and val is not None:
                trial_keys.add(int(mt.group(1)))
    ref_plan = next((p for p in plans.values() if p is not None), None)
    if not trial_keys:
        raise ArtifactError("plot_compare: no flight paths given (keys trial_<K>)")
    ks = sorted(trial_keys)
    out = _outdir(outdir)
    flights: dict[tuple[str, int], _Flight] = {}
    for name, entry in results.items():
        for k in ks:
            p = entry.get(f"trial_{k}")
            if p is not None:
                flights[(name, k)] = _read_flight(p)
    names = ref_plan.state_names if ref_plan is not None else _flight_names(next(iter(flights.values())), None)
    ij = _xy_index(names)
    if ij is None:
        raise ArtifactError("plot_compare: the model has no states named 'x' and 'y'")
    ix, iy = ij
    with rc_context(_STYLE):
        ncol = min(len(ks), 2)
        nrow = -(-len(ks) // ncol)
        fig = _new_figure(SINGLE if ncol == 1 else DOUBLE, (0.75 + 0.25 * len(results) + 2.9) * nrow)
        axes = fig.subplots(nrow, ncol, sharex=True, sharey=True, squeeze=False).ravel()
        for ax in axes[len(ks):]:
            ax.set_visible(False)
        scale, du = _xy_scale(*[fl.x[:, [ix, iy]] for fl in flights.values()],
                              *([ref_plan.des_x[:, [ix, iy]]] if ref_plan is not None else []))
        for ax, k in zip(axes, ks):
            if ref_plan is not None:
                ax.plot(scale * ref_plan.des_x[:, ix], scale * ref_plan.des_x[:, iy], **DESIRED,
                        label="desired", zorder=5)
            for c, name in enumerate(results):
                color = PALETTE[c % len(PALETTE)]
                fl = flights.get((name, k))
                if fl is None:  # keep every panel's legend the same size
                    ax.plot([], [], color=color, lw=1.0, alpha=0.4, label=f"{name}: not flown")
                    continue
                e, _, against = _errors(fl, plans[name] or ref_plan, names)
                what = "RMS" if against == "desired" else "RMS vs plan"
                err = f"{what} {1e3 * np.sqrt(np.mean(e ** 2)):.2g} mm" if e.size else "no error samples"
                ax.plot(scale * fl.x[:, ix], scale * fl.x[:, iy], color=color, lw=1.0,
                        label=f"{name}: {err}", zorder=3 + c / 10)
            if ref_plan is not None:
                _mark_start(ax, scale * ref_plan.des_x[:, ix], scale * ref_plan.des_x[:, iy])
            _set_xy_axes(ax, du)
            ax.set_aspect("equal", adjustable="box")
            _legend_above(ax, 1, title=f"trial {k}", alignment="left")
        written = _save(fig, out, "compare_xy", pdf)
    return written
