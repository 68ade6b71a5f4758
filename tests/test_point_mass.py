"""The example vehicle, lmpc_cli.vehicles.point_mass: one module and one registry line are all
a vehicle needs. The trial loop generate -> fly -> learn -> generate -> fly through the stages,
and the registry as the only place that names it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from lmpc_cli import stages, vehicles
from lmpc_cli.config import load_config, load_config_text
from lmpc_cli.errors import ConfigError
from lmpc_cli.generate import verify_plan
from lmpc_cli.metrics import tracking_errors
from lmpc_cli.vehicles import point_mass
from tests.helpers import CONFIGS

CONFIG = CONFIGS / "point_mass.yaml"
ROOT = Path(vehicles.__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def trials(tmp_path_factory):
    """Two trials of the point mass's circle: the second planned with what the first learned."""
    d = tmp_path_factory.mktemp("pm")
    p1 = stages.run_generate(CONFIG, d / "plan1.h5")
    f1 = stages.run_fly(d / "plan1.h5", d / "flight1.h5", trial=1)
    lr = stages.run_learn(d / "flight1.h5", d / "learned1.h5")
    p2 = stages.run_generate(CONFIG, d / "plan2.h5", disturbance=d / "learned1.h5")
    f2 = stages.run_fly(d / "plan2.h5", d / "flight2.h5", trial=2)
    return d, (p1, f1, lr, p2, f2)


def test_the_config_is_the_point_mass(tmp_path):
    cfg = load_config(CONFIG)
    assert cfg.vehicle is vehicles.VEHICLES["point_mass"]
    assert cfg.model.state_names == ("x", "y", "z", "vx", "vy", "vz") and cfg.model.input_names == ("ax", "ay", "az")
    np.testing.assert_array_equal(cfg.model.u_max, [2.0, 2.0, 2.0])
    np.testing.assert_array_equal(cfg.model.u_hover, [0.0, 0.0, 9.81])
    # the vehicle's default weights and its typed simulation section
    np.testing.assert_array_equal(np.diag(cfg.controller.Q), point_mass.VEHICLE.default_weights[0])
    assert isinstance(cfg.simulation, point_mass.SimConfig) and cfg.simulation.disturbance == (0.2, -0.1, 0.0)
    # the resolved config reads back to the same config
    again = load_config_text(cfg.to_yaml())
    assert again.to_yaml() == cfg.to_yaml() and again.model.fingerprint() == cfg.model.fingerprint()


def test_the_plans_meet_their_dynamics(trials):
    _, (p1, _, _, p2, _) = trials
    for plan in (p1, p2):
        st = verify_plan(plan)
        assert st["dynamics_residual"] <= 1e-8 and st["box_violation_instants"] <= 1e-8
        assert st["state_continuity"] <= 1e-8 and st["input_continuity"] <= 1e-8
    assert np.any(p2.eta_v != 0) and not np.any(p1.eta_v != 0)  # the second plan carries the learned v


def test_learning_finds_the_disturbance_and_the_second_trial_tracks_better(trials):
    _, (p1, f1, lr, p2, f2) = trials
    assert f1.status == f2.status == "completed"
    # the constant disturbing acceleration (0.2, -0.1, 0) m/s^2, less a little drag, on the velocity rows
    v = np.mean(lr.v_mean[50:-50], axis=0)
    np.testing.assert_allclose(v[3:6], [0.2, -0.1, 0.0], atol=0.03)
    e1, e2 = tracking_errors(f1, p1), tracking_errors(f2, p2)
    assert e2["rms_ref_m"] < 0.5 * e1["rms_ref_m"]
    assert e2["rms_des_m"] < e1["rms_des_m"]


def test_the_artifacts_record_the_point_mass(trials):
    d, (p1, f1, lr, p2, f2) = trials
    for art_ in (p1, f1, lr, p2, f2):
        assert yaml.safe_load(art_.config_yaml)["model"] == {"kind": "point_mass", "a_max": [2.0, 2.0, 2.0]}
    assert p1.model.name == f2.model.name == "point_mass"
    assert stages.describe(d / "flight2.h5")["plant"] == "sim"


def test_an_unknown_kind_lists_the_registry(monkeypatch):
    with pytest.raises(ConfigError, match=r"model\.kind: expected one of 'flying_platform', 'linear', "
                                          r"'point_mass', 'px4_quadrotor', got 'hovercraft'"):
        load_config_text("model: {kind: hovercraft}\ntrajectory: {kind: circle}\n")
    # a registry entry is all a vehicle needs: the config then takes the new kind
    monkeypatch.setitem(vehicles.VEHICLES, "hovercraft", point_mass.VEHICLE)
    cfg = load_config_text("model: {kind: hovercraft}\ntrajectory: {kind: circle, specify_yaw: false}\n")
    assert cfg.vehicle is point_mass.VEHICLE and cfg.model.n == 6


def test_the_point_mass_is_named_only_by_its_module_and_the_registry():
    """No module but its own and the registry names the point mass: config, generation, flight,
    learning and the artifacts reach it through VEHICLES."""
    named = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "lmpc_cli").rglob("*.py") if "point_mass" in p.read_text())
    assert named == ["lmpc_cli/vehicles/__init__.py", "lmpc_cli/vehicles/point_mass.py"]
    assert vehicles.VEHICLES["point_mass"] is point_mass.VEHICLE and point_mass.VEHICLE.kind == "point_mass"
