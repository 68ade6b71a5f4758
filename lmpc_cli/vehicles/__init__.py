"""Vehicles: the one registry :data:`VEHICLES` of what a config's ``model.kind`` may name.

A vehicle is one module or folder (its parameters, linearization and simulator) and one
line in :data:`VEHICLES`; nothing else in the package names a vehicle. A vehicle offers
(:class:`Vehicle`):

- ``kind``: its name in ``model.kind``;
- ``parse_model(section, base_dir, where) -> (LinearModel, resolved section)``: the model
  (29) the ``model`` section describes, and the section with everything inlined (the
  artifacts embed it, and parse it again);
- ``parse_simulation(section, model) -> settings``: its typed ``simulation`` section, with
  ``.resolved()`` the section as written into the artifacts;
- ``default_weights``: the controller's (Q, R) diagonals where the config gives none, or
  None (controller.Q and R are then required);
- ``make_plant(resolved section, model, simulation, Ts, seed, ideal) -> plant``: the plant
  flown in simulation, with ``reset(x0)``, ``step(u_dev, Ts)``, ``measure()``,
  ``true_state`` and ``applied_input``.

:func:`make_plant` is the one plant factory (``lmpc fly --plant sim|linear`` and the SITL).

Example, the point mass (:mod:`.point_mass`)::

    VEHICLES = {..., "point_mass": point_mass.VEHICLE}
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Protocol

from ..errors import ConfigError
from ..models import LinearModel
from ..validate import nearest
from . import flying_platform, linear, point_mass, px4_quadrotor
from .linear import LinearPlant, LinearSimulation
from .plant import Plant


class Simulation(Protocol):
    """A vehicle's typed ``simulation`` section."""

    def resolved(self) -> dict: ...


class Vehicle(Protocol):
    """A vehicle of :data:`VEHICLES` (see the module)."""

    kind: str
    default_weights: tuple[list, list] | None
    #: the keys its ``model`` section accepts (docs/config.md documents each)
    model_keys: tuple[str, ...]
    #: the keys its ``simulation`` section accepts (docs/config.md documents each)
    simulation_keys: tuple[str, ...]

    def parse_model(self, section: Mapping[str, Any], base_dir: Path | None,
                    where: str) -> tuple[LinearModel, dict]: ...

    def parse_simulation(self, section: Mapping[str, Any], model: LinearModel) -> Simulation: ...

    def make_plant(self, section: Mapping[str, Any], model: LinearModel, simulation: Any, Ts: float,
                   seed: int, ideal: bool) -> Plant: ...


#: every vehicle a config may name, by ``model.kind``
VEHICLES: dict[str, Vehicle] = {
    "flying_platform": flying_platform.VEHICLE,
    "linear": linear.VEHICLE,
    "point_mass": point_mass.VEHICLE,
    "px4_quadrotor": px4_quadrotor.VEHICLE,
}
NAMES = tuple(VEHICLES)


def get(kind: Any, where: str = "model.kind") -> Vehicle:
    """The vehicle named ``kind``; a ConfigError naming ``where`` and listing :data:`VEHICLES` otherwise."""
    if not isinstance(kind, str) or kind not in VEHICLES:
        raise ConfigError(f"{where}: expected one of {', '.join(repr(n) for n in VEHICLES)}, got {kind!r}"
                          + nearest(kind, VEHICLES))
    return VEHICLES[kind]


def model_from_mapping(section: Any, base_dir: Path | None = None,
                       where: str = "model") -> tuple[Vehicle, LinearModel, dict]:
    """The vehicle a config's ``model`` section names (``kind``, default ``linear``), its model
    and the resolved section (:meth:`Vehicle.parse_model`)."""
    if not isinstance(section, Mapping):
        raise ConfigError(f"{where}: expected a mapping")
    vehicle = get(section.get("kind", "linear"), f"{where}.kind")
    model, resolved = vehicle.parse_model(section, base_dir, where)
    return vehicle, model, resolved


def make_plant(cfg: Any, model: LinearModel, Ts: float, seed: int = 0, ideal: bool = False,
               linear: bool = False) -> Plant:
    """The plant of a config's vehicle, flown at the period ``Ts`` (s).

    ``cfg``: an :class:`lmpc_cli.config.ExperimentConfig` (its ``vehicle``, ``simulation``
    and ``resolved["model"]``); ``model``: the model flown (the plan's); ``seed`` seeds the
    plant's noise; ``ideal``: without repeatable disturbances and noise. ``linear``: the
    linear model itself (:class:`.linear.LinearPlant`) whatever the vehicle, with the
    config's noise and disturbance only when its ``simulation`` section is a linear plant's.
    """
    if linear and not isinstance(cfg.simulation, LinearSimulation):
        return LinearPlant(model, Ts, seed=seed)  # the model itself: no noise, no disturbance
    return cfg.vehicle.make_plant(cfg.resolved["model"], model, cfg.simulation, Ts, seed, ideal)
