"""A plant that is the linear model itself, discretized exactly (zero-order hold).

Used to fly plans of user-supplied linear models (which have no nonlinear
simulator) and in tests. Optional seeded Gaussian measurement noise and a
constant additive disturbance ``v`` entering through G, eq. (29).
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError, RunTimeFailure
from ..learn import discretize
from ..models import LinearModel


class LinearPlant:
    """dx/dt = A x + B sat(u) + G v, integrated exactly over each period.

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

    def reset(self, x0: np.ndarray | None = None) -> None:
        self._x = np.zeros(self.model.n) if x0 is None else np.array(x0, dtype=float)
        self._t = 0.0

    def step(self, u_dev: np.ndarray, Ts: float) -> None:
        if abs(Ts - self.Ts) > 1e-12:
            raise RunTimeFailure(f"LinearPlant was discretized for Ts={self.Ts:g}, stepped with {Ts:g}")
        self._u = np.clip(u_dev, self.model.u_min, self.model.u_max)
        self._x = self.Ad @ self._x + self.Bd @ self._u + self.Gd @ self.v
        self._t += Ts
        if not np.all(np.isfinite(self._x)):
            raise RunTimeFailure("linear plant state became non-finite")

    def measure(self) -> np.ndarray:
        return self._x + self.noise_std * self.rng.standard_normal(self._x.size)

    @property
    def true_state(self) -> np.ndarray:
        return self._x.copy()

    @property
    def applied_input(self) -> np.ndarray:
        return self._u.copy()

    @property
    def t(self) -> float:
        return self._t


def _broadcast(value, size: int, name: str) -> np.ndarray:
    """``value`` (a number or ``size`` numbers) as a (size,) array; ConfigError naming
    ``simulation.<name>`` otherwise."""
    try:
        return np.broadcast_to(np.asarray(value, dtype=float), (size,)).copy()
    except (TypeError, ValueError):
        shape = f"shape {np.shape(value)}" if not isinstance(value, str) else "a string"
        raise ConfigError(f"simulation.{name}: expected a number or {size} numbers, got {shape}") from None
