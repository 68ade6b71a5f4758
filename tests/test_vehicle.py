"""Tests of the Flying Platform (lmpc_cli.vehicles.flying_platform): parameters, trim, hover linearization."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings, strategies as st

from lmpc_cli import frames
from lmpc_cli.errors import ConfigError
from lmpc_cli.vehicles import model_from_mapping
from lmpc_cli.vehicles.flying_platform import params as vehicle
from lmpc_cli.vehicles.flying_platform import sim as fpsim

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
VEHICLE_YAML = CONFIGS / "flying_platform.yaml"


def _variant() -> vehicle.FPParams:
    """A deliberately asymmetric vehicle: products of inertia, uneven fan azimuths
    and flap axes, so that no term of the linearization vanishes by symmetry."""
    J = np.array([[0.045, 0.002, -0.001], [0.002, 0.038, 0.0015], [-0.001, 0.0015, 0.072]])
    return vehicle.FPParams(mass=2.7, inertia=J, nozzle_height=0.06,
                            fan_azimuths=[0.1, 2.2, 4.1], flap_axes=[0.3, 2.0, 4.5])


# -- configuration ------------------------------------------------------------

def test_config_file_equals_defaults():
    data = yaml.safe_load(VEHICLE_YAML.read_text())
    assert set(data) == {f.name for f in dataclasses.fields(vehicle.FPParams)}
    assert data == vehicle.params_to_dict(vehicle.default_params())
    params, _ = vehicle.params_from_mapping(
        {"kind": "flying_platform", "vehicle": "flying_platform.yaml"}, base_dir=CONFIGS)
    assert params == vehicle.default_params()


def test_overrides_and_round_trip():
    cfg = {"kind": "flying_platform", "vehicle": "flying_platform.yaml",
           "overrides": {"mass": 2.7, "nozzle_height": 0.05}}
    params, resolved = vehicle.params_from_mapping(cfg, base_dir=CONFIGS)
    assert params.mass == 2.7 and params.nozzle_height == 0.05
    assert resolved["kind"] == "flying_platform"
    assert set(resolved) == {"kind", "params"}
    again, resolved2 = vehicle.params_from_mapping(resolved)
    assert again == params and resolved2 == resolved
    # through YAML text, as artifacts store it
    again, _ = vehicle.params_from_mapping(yaml.safe_load(yaml.safe_dump(resolved)))
    assert again == params


def test_no_vehicle_key_gives_builtin_defaults():
    params, resolved = vehicle.params_from_mapping({"kind": "flying_platform"})
    assert params == vehicle.default_params()
    _, model, resolved_m = model_from_mapping({"kind": "flying_platform"})
    assert resolved_m == resolved
    np.testing.assert_array_equal(model.B, vehicle.default_model().B)


def test_params_are_frozen():
    p = vehicle.default_params()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.mass = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        p.inertia[0, 0] = 1.0


@pytest.mark.parametrize("cfg, match", [
    ({"kind": "flying_platform", "vehical": "x.yaml"}, r"unknown key 'vehical'"),
    ({"kind": "linear_thing"}, r"model\.kind"),
    ({"overrides": {"mas": 3.0}}, r"overrides: unknown parameter 'mas'"),
    ({"overrides": {"mass": "heavy"}}, r"model\.mass: expected a positive number"),
    ({"overrides": {"mass": -1.0}}, r"model\.mass: must be positive"),
    ({"overrides": {"mass": True}}, r"model\.mass"),
    ({"overrides": {"tau_fan": 0}}, r"model\.tau_fan: must be positive"),
    ({"overrides": {"nozzle_height": -0.1}}, r"model\.nozzle_height: must be >= 0"),
    ({"overrides": {"inertia": [[1, 0], [0, 1]]}}, r"expected model\.inertia of shape \(3, 3\)"),
    ({"overrides": {"inertia": [[0.04, 0, 0], [0, -0.04, 0], [0, 0, 0.07]]}},
     r"model\.inertia: must be positive definite"),
    ({"overrides": {"inertia": [[0.04, 0.01, 0], [0, 0.04, 0], [0, 0, 0.07]]}},
     r"model\.inertia: must be symmetric"),
    ({"overrides": {"inertia": [[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.07]]}},
     r"model\.inertia: .*triangle inequality"),
    ({"overrides": {"inertia": "diag"}}, r"model\.inertia: expected a numeric array"),
    ({"overrides": {"fan_azimuths": [0, 1]}}, r"expected model\.fan_azimuths of shape \(3,\)"),
    ({"overrides": {"thrust_min": 25.0}}, r"model\.thrust_min: .* must be below thrust_max"),
    ({"overrides": {"mass": 7.0}}, r"model\.thrust_max: hover needs fan thrusts"),
    ({"overrides": {"flap_max": 1.6}}, r"model\.flap_max: must be below pi/2"),
    ({"overrides": [1, 2]}, r"model\.overrides: expected a mapping"),
    ({"params": {"g": float("nan")}}, r"model\.g: must be positive and finite"),
    ({"vehicle": "flying_platform.yaml", "params": {}}, r"either 'vehicle'"),
    ({"vehicle": "does_not_exist.yaml"}, r"model\.vehicle: cannot read"),
    ({"vehicle": 3}, r"model\.vehicle: expected a file path"),
])
def test_params_from_mapping_errors_name_the_field(cfg, match):
    with pytest.raises(ConfigError, match=match):
        vehicle.params_from_mapping(cfg, base_dir=CONFIGS)


def test_bad_vehicle_file_content(tmp_path):
    (tmp_path / "v.yaml").write_text("mass: 3.0\nwings: 2\n")
    with pytest.raises(ConfigError, match=r"vehicle \(v\.yaml\): unknown parameter 'wings'"):
        vehicle.params_from_mapping({"vehicle": "v.yaml"}, base_dir=tmp_path)
    (tmp_path / "w.yaml").write_text("mass: [3.0\n")
    with pytest.raises(ConfigError, match=r"model\.vehicle \(.*w\.yaml\): YAML syntax error at line 2"):
        vehicle.params_from_mapping({"vehicle": "w.yaml"}, base_dir=tmp_path)


def test_where_prefixes_messages():
    with pytest.raises(ConfigError, match=r"^circle\.yaml: model\.mass"):
        vehicle.params_from_mapping({"overrides": {"mass": 0}}, where="circle.yaml: model")


# -- trim and linearization -----------------------------------------------------

@pytest.mark.parametrize("params", [vehicle.default_params(), _variant()], ids=["default", "asym"])
def test_hover_trim_balances_gravity(params):
    u_h = vehicle.hover_input(params)
    w = vehicle.wrench_matrix(params) @ u_h
    np.testing.assert_allclose(w, [0, 0, params.mass * params.g, 0, 0, 0],
                               atol=1e-12 * params.mass * params.g)


def test_default_trim_is_equal_share():
    p = vehicle.default_params()
    np.testing.assert_array_equal(vehicle.hover_input(p), np.tile([0.0, 0.0, p.mass * p.g / 3], 3))


def test_default_model_structure():
    p = vehicle.default_params()
    model = vehicle.default_model()
    assert model.name == "flying_platform"
    assert model.state_names == frames.STATE_NAMES and model.input_names == frames.INPUT_NAMES
    assert model.state_units == frames.STATE_UNITS and model.input_units == frames.INPUT_UNITS
    np.testing.assert_array_equal(model.G, np.eye(12))
    A_expected = np.zeros((12, 12))
    A_expected[0:3, 3:6] = np.eye(3)
    A_expected[frames.IVX, frames.IPITCH] = p.g  # x'' = g theta
    A_expected[frames.IVY, frames.IROLL] = -p.g  # y'' = -g phi
    A_expected[6:9, 9:12] = np.eye(3)
    np.testing.assert_allclose(model.A, A_expected, atol=1e-15)
    # inputs act only on accelerations; the flap forces on translation directly
    assert np.all(model.B[frames.POSITION] == 0) and np.all(model.B[frames.ATTITUDE] == 0)
    np.testing.assert_allclose(model.B[frames.IVX, 0], 1 / p.mass)  # fan 1 radial = body x
    np.testing.assert_allclose(model.B[frames.IVZ, 2::3], 1 / p.mass)
    np.testing.assert_array_equal(model.offset_states(), [0, 1, 2, 8])


@pytest.mark.parametrize("params", [vehicle.default_params(), _variant()], ids=["default", "asym"])
def test_B_spans_all_forces_and_moments(params):
    B = vehicle.linearize(params).B
    rows = np.r_[3:6, 9:12]
    assert np.linalg.matrix_rank(B[rows]) == 6


def test_input_box():
    p = vehicle.default_params()
    model = vehicle.default_model()
    flap = p.mass * p.g / 3 * math.tan(p.flap_max)
    for i in range(3):
        for k in (0, 1):
            assert model.u_max[3 * i + k] == pytest.approx(flap)
            assert model.u_min[3 * i + k] == pytest.approx(-flap)
        assert model.u_min[3 * i + 2] == pytest.approx(p.thrust_min - p.mass * p.g / 3)
        assert model.u_max[3 * i + 2] == pytest.approx(p.thrust_max - p.mass * p.g / 3)
    np.testing.assert_allclose(model.u_hover[2::3].sum(), p.mass * p.g)


def _numerical_jacobian(params):
    """Central differences of the simulator's state derivative at hover, with the
    actuators at the steady state of the command (lags removed)."""
    u_h = vehicle.hover_input(params)

    def f(x, u):
        T, delta = fpsim.actuator_targets(params, u_h + u)
        return fpsim.state_derivative(params, x, fpsim.fan_forces(T, delta))

    x0, u0 = np.zeros(12), np.zeros(9)
    # hover is an equilibrium, to roundoff: accelerations are sums of terms up to ~g (m/s^2)
    # and torque / inertia ~ 10^2 rad/s^2, so 1e-16 relative leaves ~1e-13 (seen: 2.4e-13)
    np.testing.assert_allclose(f(x0, u0), 0.0, atol=1e-11)
    hx, hu = 1e-6, 1e-5
    A = np.column_stack([(f(x0 + hx * e, u0) - f(x0 - hx * e, u0)) / (2 * hx) for e in np.eye(12)])
    B = np.column_stack([(f(x0, u0 + hu * e) - f(x0, u0 - hu * e)) / (2 * hu) for e in np.eye(9)])
    return A, B


@pytest.mark.parametrize("params", [vehicle.default_params(), _variant()], ids=["default", "asym"])
def test_linearization_equals_numerical_jacobian_of_simulator(params):
    model = vehicle.linearize(params)
    A_num, B_num = _numerical_jacobian(params)
    # central differences: truncation O(h^2) ~ 1e-11, round-off ~ eps/h ~ 1e-10
    np.testing.assert_allclose(A_num, model.A, rtol=0, atol=1e-6 * np.max(np.abs(model.A)))
    np.testing.assert_allclose(B_num, model.B, rtol=0, atol=1e-6 * np.max(np.abs(model.B)))


def test_wrench_matrix_lever_arms():
    """Closed form for fan 1 of the default geometry (on the body x axis, x radial)."""
    p = vehicle.default_params()
    W = vehicle.wrench_matrix(p)
    a, h = p.arm, p.nozzle_height
    np.testing.assert_allclose(a, 0.3 / math.sqrt(3))
    np.testing.assert_allclose(W[:, 0], [1, 0, 0, 0, -h, 0], atol=1e-15)  # Tx1: radial
    np.testing.assert_allclose(W[:, 1], [0, 1, 0, h, 0, a], atol=1e-15)  # Ty1: tangential
    np.testing.assert_allclose(W[:, 2], [0, 0, 1, 0, -a, 0], atol=1e-15)  # Tz1


def test_com_offset_moment():
    """Thrust balancing gravity about a displaced CoM c leaves M = -c x (0, 0, m g)."""
    p = vehicle.default_params()
    c = np.array([0.01, -0.008, 0.003])
    u_h = vehicle.hover_input(p)
    dw = (vehicle.wrench_matrix(p, c) - vehicle.wrench_matrix(p)) @ u_h
    mg = p.mass * p.g
    np.testing.assert_allclose(dw, [0, 0, 0, -c[1] * mg, c[0] * mg, 0], atol=1e-14)


@settings(max_examples=15, deadline=None)
@given(mass=st.floats(2.0, 4.0), h=st.floats(0.0, 0.15), d_az=st.floats(-0.3, 0.3),
       d_ax=st.floats(-1.0, 1.0), jxy=st.floats(-0.003, 0.003))
def test_linearization_matches_jacobian_for_random_geometry(mass, h, d_az, d_ax, jxy):
    J = np.array([[0.04, jxy, 0.0], [jxy, 0.042, 0.0], [0.0, 0.0, 0.07]])
    p = vehicle.FPParams(mass=mass, inertia=J, nozzle_height=h,
                         fan_azimuths=[0.0, 2.0943951023931953 + d_az, 4.1887902047863905],
                         flap_axes=[d_ax, 2.0943951023931953, 4.1887902047863905 - d_ax])
    model = vehicle.linearize(p)
    A_num, B_num = _numerical_jacobian(p)
    np.testing.assert_allclose(A_num, model.A, rtol=0, atol=1e-6 * np.max(np.abs(model.A)))
    np.testing.assert_allclose(B_num, model.B, rtol=0, atol=1e-6 * np.max(np.abs(model.B)))
    again, _ = vehicle.params_from_mapping({"params": vehicle.params_to_dict(p)})
    assert again == p
