"""Figures of a flight's inputs against the box (8): one place for the flight log,
``lmpc compare`` and the studies.

Inputs are deviations from hover (or trim), in input units, the box
``[u_min, u_max]`` of the model.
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
