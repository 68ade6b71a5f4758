"""Figures of a flight: its inputs against the box (8), its xy tracking errors, the solve-time
figures; one place for the flight log, ``lmpc fly``/``report``/``compare`` and the studies.

Inputs are deviations from hover (or trim), in input units, the box
``[u_min, u_max]`` of the model. Core layer: functions on arrays (:func:`tracking_errors`
reads a flight log's and a plan's arrays by attribute, importing neither).
"""

from __future__ import annotations

import numpy as np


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
