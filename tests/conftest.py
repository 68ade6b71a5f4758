"""Shared fixtures: config files of the repository and reduced variants."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"

# Property-based tests explore new examples on every local run; in CI (CI=true) they draw the
# same examples every time, so that a landing is never decided by a fresh draw.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


@pytest.fixture(scope="module")
def model():
    """The Flying Platform's hover linearization (12 states, 9 inputs)."""
    from lmpc_cli import vehicle

    return vehicle.default_model()


@pytest.fixture(scope="module")
def qp(model):
    """The problem (28) for the Flying Platform with the paper's s, lambda, Q and R."""
    from lmpc_cli import problem
    from lmpc_cli.bench import Q_PAPER, R_PAPER

    return problem.build(model, problem.make_basis(5, 5.0), Q_PAPER, R_PAPER)


@pytest.fixture
def circle_config() -> Path:
    return CONFIGS / "circle.yaml"


@pytest.fixture
def quad_config() -> Path:
    return CONFIGS / "quadrotor.yaml"


def write_config(tmp_path: Path, base: Path, **sections) -> Path:
    """A copy of ``base`` with sections changed, in tmp_path, not yet validated (see
    :func:`lmpc_cli.config.write_config_variant`): error-path tests load it themselves."""
    from lmpc_cli.config import write_config_variant

    return write_config_variant(base, tmp_path / f"{base.stem}_test.yaml", validate=False, **sections)


def circle_variant(tmp_dir: Path, period: float, lead_in: float, lead_out: float):
    """The paper's circle config with a shorter circle (20 cm, ``period`` s) and leads, loaded."""
    from lmpc_cli.config import load_config

    return load_config(write_config(tmp_dir, CONFIGS / "circle.yaml",
                                    trajectory={"kind": "circle", "diameter": 0.2, "period": period,
                                                "lead_in": lead_in, "lead_out": lead_out}))


@pytest.fixture
def short_circle(tmp_path: Path, circle_config: Path) -> Path:
    """The paper's circle tuning on a shorter task (2 s circle), for fast loops."""
    return write_config(tmp_path, circle_config,
                        trajectory={"kind": "circle", "diameter": 0.2, "period": 2.0, "direction": "ccw",
                                    "lead_in": 0.5, "lead_out": 0.5})
