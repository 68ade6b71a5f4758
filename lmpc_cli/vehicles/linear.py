"""A user's linear model, ``model.kind: linear``: a vehicle of :data:`lmpc_cli.vehicles.VEHICLES`.

- the ``model`` section: the matrices of (29) and the input box (:meth:`Linear.parse_model`);
- the ``simulation`` section: measurement noise and a constant disturbance
  (:class:`LinearSimulation`);
- the plant: :class:`LinearPlant`, the linear model itself, integrated exactly (zero-order
  hold, eq. (32)) over the controller period or over any interval (the SITL's plant steps
  over the intervals between the commands' arrivals).

A linear model has no nonlinear simulator; :class:`LinearPlant` is also what
``lmpc fly --plant linear`` flies for any vehicle (:func:`lmpc_cli.vehicles.make_plant`).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import scipy.linalg

from ..errors import ConfigError, RunTimeFailure
from ..models import LinearModel, discretize, make_model
from ..validate import as_array, check_keys, nonnegative
from .plant import StatePlant

class LinearPlant(StatePlant):
    """dx/dt = A x + B sat(u) + G v, integrated exactly over each step.

    A step of the period ``Ts`` uses the zero-order-hold matrices (32) of that period. A step
    of any other length (the SITL's, :mod:`lmpc_cli.sitl`: commands arrive at arbitrary
    instants) is a whole number of :attr:`QUANTUM`; the remainder is carried to the next
    step, so the plant's time stays within QUANTUM/2 of the sum of the intervals. The
    transition matrices for up to 2 Ts are tabulated at construction (scipy's ``expm``
    uses multithreaded BLAS, which starves a real-time loop on a small machine); longer
    intervals are composed from the table.

    Parameters
    ----------
    model : the continuous-time model
    Ts : controller period, s (the plant is discretized for this period)
    noise_std : (n,) or float, standard deviation of the measurement noise
    v : (nv,) constant disturbance, default zero
    seed : int, seeds the noise

    Raises
    ------
    ConfigError
        For a noise_std or v that does not broadcast to (n,) or (nv,).
    """

    QUANTUM = 1e-4  # s

    def __init__(self, model: LinearModel, Ts: float, noise_std: float | np.ndarray = 0.0,
                 v: np.ndarray | None = None, seed: int = 0):
        n, m, nv = model.n, model.m, model.nv
        self.noise_std = _broadcast(noise_std, n, "noise_std")
        self.v = np.zeros(nv) if v is None else _broadcast(v, nv, "disturbance")
        self.Ad, self.Bd, self.Gd = discretize(model.A, model.B, model.G, Ts)
        self.model, self.Ts = model, Ts
        self.rng = np.random.default_rng(seed)
        self._x = np.zeros(n)
        self._u = np.zeros(m)
        self._t = 0.0
        self._carry = 0.0
        M = np.zeros((n + m + nv, n + m + nv))
        M[:n, :n], M[:n, n:n + m], M[:n, n + m:] = model.A, model.B, model.G
        # E(q) = expm(M q QUANTUM) for q = 0 .. 2 Ts / QUANTUM, by repeated products of E(1)
        q_max = max(1, int(math.ceil(2.0 * Ts / self.QUANTUM)))
        E1 = scipy.linalg.expm(M * self.QUANTUM)
        self._E = np.empty((q_max + 1,) + M.shape)
        self._E[0] = np.eye(M.shape[0])
        for q in range(1, q_max + 1):
            self._E[q] = self._E[q - 1] @ E1

    def _transition(self, q: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A_d, B_d, G_d v) over q quanta; longer than the table: composed from its entries."""
        q_max = self._E.shape[0] - 1
        E = self._E[min(q, q_max)]
        rest = q - q_max
        while rest > 0:
            E = self._E[min(rest, q_max)] @ E
            rest -= q_max
        n, m = self.model.n, self.model.m
        return E[:n, :n], E[:n, n:n + m], E[:n, n + m:] @ self.v

    def reset(self, x0: np.ndarray | None = None) -> None:
        self._x = np.zeros(self.model.n) if x0 is None else np.array(x0, dtype=float)
        self._t = 0.0
        self._carry = 0.0

    def step(self, u_dev: np.ndarray, Ts: float) -> None:
        """Hold u_dev (m,) over Ts s and integrate exactly (see the class)."""
        if abs(Ts - self.Ts) <= 1e-12:
            self._u = np.clip(u_dev, self.model.u_min, self.model.u_max)
            self._x = self.Ad @ self._x + self.Bd @ self._u + self.Gd @ self.v
            self._t += Ts
        else:
            total = Ts + self._carry
            q = int(round(total / self.QUANTUM))
            self._carry = total - q * self.QUANTUM
            if q <= 0:
                return
            Ad, Bd, w = self._transition(q)
            self._u = np.clip(u_dev, self.model.u_min, self.model.u_max)
            self._x = Ad @ self._x + Bd @ self._u + w
            self._t += q * self.QUANTUM
        if not np.all(np.isfinite(self._x)):
            raise RunTimeFailure("linear plant state became non-finite")


def _broadcast(value, size: int, name: str) -> np.ndarray:
    """``value`` (a number or ``size`` numbers) as a (size,) array; ConfigError naming
    ``simulation.<name>`` otherwise."""
    try:
        return np.broadcast_to(np.asarray(value, dtype=float), (size,)).copy()
    except (TypeError, ValueError):
        shape = f"shape {np.shape(value)}" if not isinstance(value, str) else "a string"
        raise ConfigError(f"simulation.{name}: expected a number or {size} numbers, got {shape}") from None


# ----------------------------------------------------------------------------- the vehicle

#: the keys of a linear model's ``model`` section (docs/config.md)
MODEL_KEYS = ("kind", "name", "A", "B", "G", "u_min", "u_max", "u_hover", "state_names", "input_names",
              "state_units", "input_units")
#: the keys of its ``simulation`` section (:class:`LinearSimulation`)
SIMULATION_KEYS = ("noise_std", "disturbance")


@dataclasses.dataclass(frozen=True)
class LinearSimulation:
    """The ``simulation`` section of a linear model: the plant :class:`LinearPlant`'s settings.

    noise_std : std of the measurement noise, state units: one number for every state, or (n,)
    disturbance : (nv,) constant disturbance v of (29), or None (zero)
    """

    noise_std: float | tuple[float, ...] = 0.0
    disturbance: tuple[float, ...] | None = None

    def resolved(self) -> dict:
        """The resolved section (``disturbance`` only when given)."""
        out: dict = {"noise_std": list(self.noise_std) if isinstance(self.noise_std, tuple) else self.noise_std}
        if self.disturbance is not None:
            out["disturbance"] = list(self.disturbance)
        return out


class Linear:
    """A user's linear model as a :class:`lmpc_cli.vehicles.Vehicle`."""

    kind = "linear"
    #: none: controller.Q and controller.R are required
    default_weights = None
    model_keys = MODEL_KEYS
    simulation_keys = SIMULATION_KEYS

    def parse_model(self, section: Mapping[str, Any], base_dir: Path | None = None,
                    where: str = "model") -> tuple[LinearModel, dict]:
        """The model the section's matrices describe, and the section as resolved."""
        check_keys(section, MODEL_KEYS, where, extra=" for a linear model")
        for key in ("A", "B", "u_min", "u_max"):
            if key not in section:
                raise ConfigError(f"{where}: missing key {key!r}")
        model = make_model(
            section["A"], section["B"], section["u_min"], section["u_max"], G=section.get("G"),
            u_hover=section.get("u_hover"), state_names=section.get("state_names"),
            input_names=section.get("input_names"), state_units=section.get("state_units"),
            input_units=section.get("input_units"), name=section.get("name", "linear"), where=where)
        resolved = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in section.items()}
        resolved["kind"] = "linear"
        return model, resolved

    def parse_simulation(self, section: Mapping[str, Any], model: LinearModel) -> LinearSimulation:
        """Validate the ``simulation`` section used by :class:`LinearPlant`."""
        check_keys(section, SIMULATION_KEYS, "simulation", extra=" for a linear model")
        noise = section.get("noise_std", 0.0)
        if isinstance(noise, (int, float)) and not isinstance(noise, bool):
            noise_std: float | tuple[float, ...] = nonnegative(noise, "simulation.noise_std")
        else:
            arr = as_array(noise, "simulation.noise_std", (model.n,))
            if np.any(arr < 0):
                raise ConfigError("simulation.noise_std: must be >= 0")
            noise_std = tuple(arr.tolist())
        disturbance = None
        if section.get("disturbance") is not None:
            disturbance = tuple(as_array(section["disturbance"], "simulation.disturbance", (model.nv,)).tolist())
        return LinearSimulation(noise_std, disturbance)

    def make_plant(self, section: Mapping[str, Any], model: LinearModel, simulation: LinearSimulation,
                   Ts: float, seed: int = 0, ideal: bool = False) -> LinearPlant:
        """The model itself (``ideal``: without the noise and the disturbance)."""
        if ideal:
            return LinearPlant(model, Ts, seed=seed)
        return LinearPlant(model, Ts, noise_std=np.asarray(simulation.noise_std, dtype=float),
                           v=simulation.disturbance, seed=seed)


VEHICLE = Linear()
