"""Figures of a flight: its inputs against the box (8), its xy tracking errors, the solve-time
figures; one place for the flight log, ``lmpc fly``/``report``/``compare`` and the studies.

Inputs are deviations from hover (or trim), in input units, the box
``[u_min, u_max]`` of the model. Core layer: functions on arrays (:func:`tracking_errors`
reads a flight log's and a plan's arrays by attribute, importing neither).
"""

from __future__ import annotations

import re

import numpy as np

from . import frames


def box_violation(u: np.ndarray, u_min: np.ndarray, u_max: np.ndarray) -> np.ndarray:
    r"""Largest violation of the box per row: ``max_j max(u_min,j - u_j, u_j - u_max,j, 0)``.

    Parameters
    ----------
    u : (..., m) inputs, deviation from hover, input units
    u_min, u_max : (m,) the box

    Returns
    -------
    (...) array, input units, >= 0.
    """
    u = np.asarray(u, dtype=float)
    return np.max(np.maximum(np.maximum(u_min - u, u - u_max), 0.0), axis=-1)


def box_figures(u_applied: np.ndarray, u_commanded: np.ndarray, u_min: np.ndarray,
                u_max: np.ndarray) -> dict:
    """How hard a flight pressed on the box.

    Parameters
    ----------
    u_applied : (K, m) inputs sent to the plant (clipped to the box)
    u_commanded : (K, m) the controller's first input before clipping
    u_min, u_max : (m,) the box

    Returns
    -------
    dict with ``applied_violation`` and ``commanded_violation`` (largest, input
    units), ``steps_at_box_pct`` (share of steps with an applied input within
    1e-6 of its range from a bound) and ``steps_clipped_pct`` (share of steps
    whose commanded input left the box), in per cent.
    """
    u_applied = np.asarray(u_applied, dtype=float)
    u_commanded = np.asarray(u_commanded, dtype=float)
    if u_applied.shape[0] == 0:
        return {"applied_violation": 0.0, "commanded_violation": 0.0, "steps_at_box_pct": 0.0,
                "steps_clipped_pct": 0.0}
    rng = np.asarray(u_max, dtype=float) - np.asarray(u_min, dtype=float)
    at_box = np.any((u_applied <= u_min + 1e-6 * rng) | (u_applied >= u_max - 1e-6 * rng), axis=1)
    v = box_violation(u_commanded, u_min, u_max)
    return {"applied_violation": float(np.max(box_violation(u_applied, u_min, u_max))),
            "commanded_violation": float(np.max(v)),
            "steps_at_box_pct": 100.0 * float(np.mean(at_box)),
            "steps_clipped_pct": 100.0 * float(np.mean(v > 1e-9 * np.max(rng)))}


def median_p99(a: np.ndarray, ignore_nan: bool = False) -> tuple[float, float]:
    """Median and 99th percentile of a sample (numpy's default linear interpolation).

    The one rule for the solve-time figures of a flight (``lmpc fly``, ``lmpc info``,
    ``lmpc report``, ``lmpc compare``, ``lmpc bench``). ``ignore_nan``: NaN entries (a
    solver without its own timer) are left out. An empty sample gives (NaN, NaN).
    """
    a = np.asarray(a, dtype=float)
    if a.size == 0:
        return float("nan"), float("nan")
    if ignore_nan:
        return float(np.nanmedian(a)), float(np.nanpercentile(a, 99))
    return float(np.median(a)), float(np.percentile(a, 99))


def xy_errors(x_flown: np.ndarray, x_ref: np.ndarray, names: tuple[str, ...], t: np.ndarray | None = None,
              desired: np.ndarray | None = None, task: tuple[float, float] | None = None) -> dict:
    """RMS and maximum xy position error of a path, in m.

    Parameters
    ----------
    x_flown : (K, n) the states flown; x_ref : (K, n) the plan's states
    names : the states' names (``x`` and ``y`` among them)
    t : (K,) the times, s; desired : (>= K, n) the desired states (NaN where the
        trajectory does not prescribe them); task : (t0, t1) the task window, s. With
        all three, the errors against the desired path over the task window too.

    Returns
    -------
    dict with ``rms_ref_m``, ``max_ref_m`` (against ``x_ref``) and, when desired x, y
    are given and finite somewhere in the window, ``rms_des_m`` and ``max_des_m``.
    """
    ix, iy = names.index("x"), names.index("y")
    xf = x_flown
    e_ref = np.hypot(xf[:, ix] - x_ref[:, ix], xf[:, iy] - x_ref[:, iy])
    out = {"rms_ref_m": float(np.sqrt(np.mean(e_ref ** 2))), "max_ref_m": float(np.max(e_ref))}
    if desired is not None and t is not None and task is not None:
        d = desired[:t.size]
        t0, t1 = task
        mask = np.isfinite(d[:, ix]) & np.isfinite(d[:, iy]) & (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
        e_des = np.hypot(xf[mask, ix] - d[mask, ix], xf[mask, iy] - d[mask, iy])
        if e_des.size:
            out["rms_des_m"] = float(np.sqrt(np.mean(e_des ** 2)))
            out["max_des_m"] = float(np.max(e_des))
    return out


def tracking_errors(fl, plan=None) -> dict:
    """RMS and maximum xy position error of a flight (an ``lmpc.flight`` log), in m.

    Against the plan (``x_ref``) and, when the plan (``lmpc.plan``) is given, against the
    desired path over the task (where desired x, y are finite and inside the task window,
    ``t_task_start``..``t_task_end`` of the plan's stats). The flown path is ``x_true``
    when recorded (simulated plants), else the estimate ``x`` (:func:`xy_errors`).
    """
    names = fl.model.state_names if fl.model is not None else plan.model.state_names
    if plan is None:
        return xy_errors(fl.x_flown, fl.x_ref, names)
    task = (float(plan.stats.get("t_task_start", 0.0)), float(plan.stats.get("t_task_end", plan.t[-1])))
    return xy_errors(fl.x_flown, fl.x_ref, names, fl.t, plan.desired_x, task)


# ----------------------------------------------------------------------------- any model's states

_FRAME_UNITS = dict(zip(frames.STATE_NAMES, frames.STATE_UNITS))


def state_units_of(names: tuple[str, ...], units: tuple[str, ...] | None) -> tuple[str, ...]:
    """The SI unit of each state: the model's, an undeclared one (``-``, ``None``, empty) taken
    from :mod:`lmpc_cli.frames` by name, else ``""``."""
    units = tuple(units) if units is not None else ("-",) * len(names)
    return tuple(_FRAME_UNITS.get(nm, "") if u in ("-", "None", "", None) else str(u)
                 for nm, u in zip(names, units))


def error_groups(names: tuple[str, ...], specified: np.ndarray) -> list[tuple[str, tuple[int, ...]]]:
    """The groups tracking errors are reported for: ``xy`` (the Euclidean distance in the plane)
    when states ``x`` and ``y`` are both specified, then every other specified state alone, in
    state order.

    Parameters
    ----------
    names : the states' names; specified : (n,) bool, the states the trajectory specifies

    Returns
    -------
    list of (group name, state indices), e.g. ``[("xy", (0, 1)), ("z", (2,)), ("yaw", (8,))]``.
    """
    specified = np.asarray(specified, dtype=bool)
    names = tuple(names)
    out: list[tuple[str, tuple[int, ...]]] = []
    xy = ()
    if "x" in names and "y" in names and specified[names.index("x")] and specified[names.index("y")]:
        xy = (names.index("x"), names.index("y"))
        out.append(("xy", xy))
    out += [(names[i], (int(i),)) for i in np.flatnonzero(specified) if i not in xy]
    return out


def display_unit(unit: str) -> tuple[float, str]:
    """(scale, unit) an error in SI ``unit`` is shown in: m as mm, rad as deg, rad/s as deg/s,
    any other unit as it is (``lmpc report``, ``lmpc fly``)."""
    if unit == "m":
        return 1e3, "mm"
    if unit == "rad":
        return 180.0 / np.pi, "deg"
    if unit == "rad/s":
        return 180.0 / np.pi, "deg/s"
    return 1.0, unit


def _rms_max(e: np.ndarray) -> tuple[float, float]:
    return float(np.sqrt(np.mean(e ** 2))), float(np.max(e))


def state_errors(x_flown: np.ndarray, x_ref: np.ndarray, names: tuple[str, ...],
                 units: tuple[str, ...] | None = None, t: np.ndarray | None = None,
                 desired: np.ndarray | None = None, task: tuple[float, float] | None = None,
                 specified: np.ndarray | None = None) -> dict:
    """RMS and maximum tracking error of each specified state (group), in its SI unit.

    Parameters
    ----------
    x_flown : (K, n) the states flown; x_ref : (K, n) the plan's states
    names : the states' names; units : their SI units (undeclared ones from
        :mod:`lmpc_cli.frames`, :func:`state_units_of`)
    t : (K,) the times, s; desired : (>= K, n) the desired states (NaN where the
        trajectory does not prescribe them); task : (t0, t1) the task window, s
    specified : (n,) bool, the states to report; default: those finite somewhere in
        ``desired``, else every state

    Returns
    -------
    dict group name -> ``{"unit", "states", "rms_ref", "max_ref"}`` (against ``x_ref``, the
    whole flight) and, with ``t``, ``desired`` and ``task``, ``"rms_des", "max_des"`` (against
    the desired samples that are finite inside the task window; left out when there are none).
    Groups as :func:`error_groups`; ``xy`` is the Euclidean distance in the plane, so its
    figures are those of :func:`xy_errors`.
    """
    x_flown = np.asarray(x_flown, dtype=float)
    x_ref = np.asarray(x_ref, dtype=float)
    K = x_flown.shape[0]
    names = tuple(names)
    si = state_units_of(names, units)
    if specified is None:
        specified = (np.any(np.isfinite(desired[:K]), axis=0) if desired is not None
                     else np.ones(len(names), dtype=bool))
    out: dict = {}
    for group, idx in error_groups(names, specified):
        cols = list(idx)
        row: dict = {"unit": si[idx[0]], "states": [names[i] for i in idx]}
        if K:
            e = np.sqrt(np.sum((x_flown[:, cols] - x_ref[:, cols]) ** 2, axis=1))
            row["rms_ref"], row["max_ref"] = _rms_max(e)
        if K and desired is not None and t is not None and task is not None:
            d = np.asarray(desired, dtype=float)[:t.size]
            t0, t1 = task
            mask = np.all(np.isfinite(d[:, cols]), axis=1) & (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
            if np.any(mask):
                e = np.sqrt(np.sum((x_flown[mask][:, cols] - d[mask][:, cols]) ** 2, axis=1))
                row["rms_des"], row["max_des"] = _rms_max(e)
        out[group] = row
    return out


def flight_state_errors(fl, plan=None) -> dict:
    """:func:`state_errors` of a flight (an ``lmpc.flight`` log) for the states its plan's
    trajectory specifies: against the plan (``x_ref``) and, with the plan (``lmpc.plan``),
    against the desired trajectory over the task (as :func:`tracking_errors`). Without the
    plan, every state is reported against ``x_ref``."""
    model = fl.model if fl.model is not None else plan.model
    names, units = model.state_names, model.state_units
    if plan is None:
        return state_errors(fl.x_flown, fl.x_ref, names, units)
    task = (float(plan.stats.get("t_task_start", 0.0)), float(plan.stats.get("t_task_end", plan.t[-1])))
    return state_errors(fl.x_flown, fl.x_ref, names, units, fl.t, plan.desired_x, task)


def derivative_unit(unit: str) -> str:
    """The unit of the time derivative of a quantity in ``unit``: ``m`` -> ``m/s``, ``m/s`` ->
    ``m/s^2``, ``rad/s`` -> ``rad/s^2``, ``""`` -> ``1/s``."""
    if not unit:
        return "1/s"
    if unit.endswith("/s"):
        return unit + "^2"
    mt = re.fullmatch(r"(.*)/s\^(\d+)", unit)
    if mt:
        return f"{mt.group(1)}/s^{int(mt.group(2)) + 1}"
    return f"{unit}/s"


def disturbance_units(G: np.ndarray, names: tuple[str, ...], units: tuple[str, ...] | None) -> tuple[str, ...]:
    """The unit of each disturbance channel v_j of (29), dx/dt = A x + B u + G v: the time
    derivative of the unit of the first state column j of G acts on (``""`` for a column of
    zeros)."""
    G = np.asarray(G, dtype=float)
    si = state_units_of(tuple(names), units)
    out = []
    for j in range(G.shape[1]):
        rows = np.flatnonzero(G[:, j])
        out.append(derivative_unit(si[rows[0]]) if rows.size else "")
    return tuple(out)


def disturbance_figures(v: np.ndarray, units: tuple[str, ...]) -> list[tuple[str, float, str]]:
    """Largest |v| over the channels of each unit: a list of (channels, max |v|, unit), the
    channels as ``v1-v3`` or ``v1, v4`` (1-based), in the order the units first appear."""
    v = np.asarray(v, dtype=float).reshape(-1, len(units))
    out = []
    for unit in dict.fromkeys(units):
        idx = [j for j, u in enumerate(units) if u == unit]
        if idx == list(range(idx[0], idx[-1] + 1)) and len(idx) > 1:
            chans = f"v{idx[0] + 1}-v{idx[-1] + 1}"
        else:
            chans = ", ".join(f"v{j + 1}" for j in idx)
        out.append((chans, float(np.max(np.abs(v[:, idx]))) if v.size else 0.0, unit))
    return out
