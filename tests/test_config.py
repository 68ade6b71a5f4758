"""Configuration loading: defaults from the paper, and errors that name the field."""

import numpy as np
import pytest
import yaml

from lmpc_cli.config import load_config, load_config_text
from lmpc_cli.vehicles.flying_platform import PAPER_Q, PAPER_R
from lmpc_cli.errors import ConfigError
from tests.helpers import CONFIGS, write_config


def test_circle_config_is_the_paper(circle_config):
    cfg = load_config(circle_config)
    assert cfg.model.name == "flying_platform" and (cfg.model.n, cfg.model.m) == (12, 9)
    assert (cfg.basis.s, cfg.basis.lam) == (5, 5.0)
    np.testing.assert_allclose(np.diag(cfg.controller.Q), PAPER_Q)
    np.testing.assert_allclose(np.diag(cfg.controller.R), PAPER_R)
    assert cfg.controller.Ts == 0.01 and cfg.generation.T == 0.05 and cfg.generation.N_pred == 25
    assert cfg.learning.T_v == 1.0 and cfg.learning.r == 0.1
    # G on the actuated rows (velocities and body rates): nv = 6; Q_KF = 0.1 I_nv as in Section VI-C
    assert cfg.model.G.shape == (12, 6)
    np.testing.assert_array_equal(np.flatnonzero(cfg.model.G.any(axis=1)), [3, 4, 5, 9, 10, 11])
    np.testing.assert_allclose(cfg.learning.Q_KF, 0.1 * np.eye(6))
    np.testing.assert_allclose(cfg.learning.R_KF, 1e-5 * np.eye(12))
    # the offsets of Section III: position and yaw, derived from the model
    assert list(cfg.model.offset_states()) == [0, 1, 2, 8]


def test_resolved_config_round_trips(circle_config):
    cfg = load_config(circle_config)
    again = load_config_text(cfg.to_yaml())
    assert again.model.fingerprint() == cfg.model.fingerprint()
    assert again.to_yaml() == cfg.to_yaml()


def test_user_model(quad_config):
    cfg = load_config(quad_config)
    assert (cfg.model.n, cfg.model.m) == (12, 4) and cfg.model.input_names == ("T", "Mx", "My", "Mz")


BAD = [
    ("model: {kind: linear, A: [[0]], B: [[1]], u_min: [-1], u_max: [1]}\ntrajectory: {kind: circle}\n"
     "controller: {Q: [1], R: [1]}\nbogus: 1\n", "unknown section 'bogus'"),
    ("model: [1, 2", "YAML syntax error"),
    ("", "file is empty"),
    ("model: {kind: linear, A: [[0, 1]], B: [[1]], u_min: [-1], u_max: [1]}\ntrajectory: {kind: circle}",
     r"expected model.A of shape"),
    ("model: {kind: linear, A: [[.nan]], B: [[1]], u_min: [-1], u_max: [1]}\ntrajectory: {kind: circle}",
     "model.A: contains NaN"),
    ("model: {kind: linear, A: [[0]], B: [[1]], u_min: [1], u_max: [-1]}\ntrajectory: {kind: circle}",
     "u_min.* is not below u_max"),
    ("model: {kind: linear, A: [[0]], B: [[1]], u_min: [0.5], u_max: [1]}\ntrajectory: {kind: circle}",
     "hover input outside the bounds"),
    ("model: {kind: linear, A: [[0]], B: [[1]], u_min: [-1], u_max: [1], C: 3}\ntrajectory: {kind: circle}",
     "unknown key 'C'"),
    ("model: {kind: linear, B: [[1]], u_min: [-1], u_max: [1]}\ntrajectory: {kind: circle}", "missing key 'A'"),
    ("model: {kind: spaceship}\ntrajectory: {kind: circle}", "model.kind"),
]


@pytest.mark.parametrize("text,match", BAD)
def test_bad_configs_name_the_problem(tmp_path, text, match):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=match) as info:
        load_config(p)
    assert str(p) in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("section,value,match", [
    ("basis", {"s": 0}, "basis.s"),
    ("basis", {"s": -3}, "basis.s"),
    ("basis", {"lambda": 0}, "basis.lambda"),
    ("controller", {"Ts": -0.01}, "controller.Ts"),
    ("generation", {"T": 0}, "generation.T"),
    ("generation", {"T": 0.055}, "whole multiple of controller.Ts"),
    ("generation", {"N_pred": 0}, "generation.N_pred"),
    ("controller", {"Q": [[1, 2], [3, 4]]}, "controller.Q"),
    ("controller", {"Q": [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, -1]}, "positive definite"),
    ("controller", {"R": np.diag([1.0] * 8 + [0.0]).tolist()}, "controller.R: must be positive definite"),
    ("controller", {"solver": "magic"}, "controller.solver"),
    ("generation", {"Q_bar": {"nonsense": 1}}, "not one of"),
    ("learning", {"T_v": -1}, "learning.T_v"),
    ("learning", {"r": -0.1}, "learning.r"),
    ("basis", {"t_constraints": [0.3, 0.1]}, "strictly increasing"),
])
def test_bad_values_name_the_field(tmp_path, circle_config, section, value, match):
    p = write_config(tmp_path, circle_config, **{section: value})
    with pytest.raises(ConfigError, match=match):
        load_config(p)


def test_non_symmetric_weight(tmp_path, circle_config):
    Q = np.eye(12)
    Q[0, 1] = 0.5
    p = write_config(tmp_path, circle_config, controller={"Q": Q.tolist()})
    with pytest.raises(ConfigError, match="controller.Q: must be symmetric"):
        load_config(p)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_config(tmp_path / "nope.yaml")


def test_top_level_not_mapping(tmp_path):
    p = tmp_path / "list.yaml"
    p.write_text(yaml.safe_dump([1, 2, 3]))
    with pytest.raises(ConfigError, match="expected a mapping"):
        load_config(p)


def test_a_config_variant_that_does_not_load_is_not_written(tmp_path):
    from lmpc_cli.config import write_config_variant

    out = tmp_path / "variant.yaml"
    with pytest.raises(ConfigError, match=str(out)):
        write_config_variant(CONFIGS / "circle.yaml", out, controller={"Ts": -1.0})
    assert not out.exists()
    good = write_config_variant(CONFIGS / "circle.yaml", out, controller={"Ts": 0.005})
    assert load_config(good).controller.Ts == 0.005
