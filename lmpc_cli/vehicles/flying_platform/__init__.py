"""The Flying Platform (Sec. VI-B), ``model.kind: flying_platform``: a vehicle of
:data:`lmpc_cli.vehicles.VEHICLES`.

- :mod:`.params`: the physical parameters (``configs/flying_platform.yaml``), the trim and
  the hover linearization (29);
- :mod:`.sim`: the nonlinear simulator (6-DOF rigid body, fan and flap lags, saturation,
  repeatable disturbances, seeded noise) and its ``simulation`` section (:class:`.sim.SimConfig`).

The ``model`` section: ``kind``, ``vehicle`` (a parameter file), ``params`` (inline),
``overrides`` and ``G`` (eq. (29): a matrix, ``identity`` or ``actuated``,
:func:`lmpc_cli.models.disturbance_matrix`; the controller's model, not the vehicle's).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Mapping

from ...models import LinearModel, disturbance_matrix
from ...validate import check_keys
from . import params, sim

#: Section VI-C of the paper: the controller's weights Q (states) and R (inputs), diagonal
PAPER_Q = [200, 200, 30, 10, 10, 10, 40, 40, 10, 10, 10, 5]
PAPER_R = [1e-3 * v for v in (1.7, 0.85, 15, 1.7, 0.85, 15, 1.7, 0.85, 15)]


class FlyingPlatform:
    """The Flying Platform as a :class:`lmpc_cli.vehicles.Vehicle`."""

    kind = "flying_platform"
    #: the paper's weights, where the config gives none
    default_weights = (PAPER_Q, PAPER_R)
    #: the ``model`` section: the parameter keys of :mod:`.params` and G
    model_keys = params._MODEL_KEYS + ("G",)
    simulation_keys = sim.SIMULATION_KEYS

    def parse_model(self, section: Mapping[str, Any], base_dir: Path | None = None,
                    where: str = "model") -> tuple[LinearModel, dict]:
        """The hover linearization of the parameters the section names, and the resolved
        section (every parameter inlined, and G when given)."""
        if isinstance(section, Mapping):
            check_keys({str(k): None for k in section}, self.model_keys, where, extra=" for a flying_platform")
        rest = {k: v for k, v in section.items() if k != "G"}
        p, resolved = params.params_from_mapping(rest, base_dir=base_dir, where=where)
        model = params.linearize(p)
        if "G" in section:
            G = disturbance_matrix(section["G"], model, f"{where}.G")
            model = dataclasses.replace(model, G=G)
            resolved = {**resolved, "G": G.tolist()}
        return model, resolved

    def parse_simulation(self, section: Mapping[str, Any], model: LinearModel) -> sim.SimConfig:
        """The simulator's settings (:func:`.sim.sim_config_from_mapping`)."""
        return sim.sim_config_from_mapping(section)[0]

    def make_plant(self, section: Mapping[str, Any], model: LinearModel, simulation: sim.SimConfig,
                   Ts: float, seed: int = 0, ideal: bool = False) -> sim.Simulator:
        """The simulator of the vehicle the resolved ``model`` section describes (``ideal``:
        without repeatable disturbances and noise, :meth:`.sim.SimConfig.ideal`)."""
        rest = {k: v for k, v in section.items() if k != "G"}  # G is the model's, not the vehicle's
        p, _ = params.params_from_mapping(rest)
        return sim.Simulator(p, sim.SimConfig.ideal() if ideal else simulation, seed=seed)


VEHICLE = FlyingPlatform()
