"""What a plant is (:class:`Plant`), and the bookkeeping of one that integrates its own state
vector (:class:`StatePlant`: :class:`lmpc_cli.vehicles.linear.LinearPlant`, the point mass)."""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol

import numpy as np

from ..errors import LmpcError


class Plant(Protocol):
    """What a flight loop steps (the state and input in the model's order, units, deviations)."""

    def reset(self, x0: Any = None) -> None: ...

    def step(self, u_dev: Any, Ts: float) -> None: ...

    def measure(self) -> Any: ...

    @property
    def true_state(self) -> Any: ...

    @property
    def applied_input(self) -> Any: ...


class StatePlant:
    """A plant whose state is ``_x`` (n,), applied input ``_u`` (m,) and time ``_t`` (s), measured
    with white noise of std ``noise_std`` (n,) drawn from ``rng``; subclasses set them and step."""

    _x: np.ndarray
    _u: np.ndarray
    _t: float
    noise_std: np.ndarray
    rng: np.random.Generator

    def _start(self, x0: Any, n: int, m: int) -> None:
        """Reset to ``x0`` ((n,), zeros if None) with no input at t = 0; LmpcError for another shape."""
        self._x = np.zeros(n) if x0 is None else np.array(x0, dtype=float)
        if self._x.shape != (n,):
            raise LmpcError(f"expected x0 of shape ({n},), got {self._x.shape}")
        self._u = np.zeros(m)
        self._t = 0.0

    def measure(self) -> np.ndarray:
        """The state plus white noise, the state's units."""
        return self._x + self.noise_std * self.rng.standard_normal(self._x.size)

    @property
    def true_state(self) -> np.ndarray:
        return self._x.copy()

    @property
    def applied_input(self) -> np.ndarray:
        """The input the plant applied (after its box), deviation from hover."""
        return self._u.copy()

    @property
    def t(self) -> float:
        """Time since reset, s."""
        return self._t


def resolved_fields(settings: Any, vectors: tuple[str, ...] = ()) -> dict:
    """A simulation section's dataclass as plain Python, YAML-ready (the config's resolved
    section): the fields named in ``vectors`` as lists, every other as a float."""
    return {f.name: (list(getattr(settings, f.name)) if f.name in vectors else float(getattr(settings, f.name)))
            for f in dataclasses.fields(settings)}
