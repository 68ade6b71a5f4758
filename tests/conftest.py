"""Shared fixtures: config files of the repository and reduced variants."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

from lmpc_cli import problem
from lmpc_cli.vehicles.flying_platform.params import default_model
from tests.helpers import CONFIGS, Q_PAPER, R_PAPER, write_config

# Property-based tests explore new examples on every local run; in CI (CI=true) they draw the
# same examples every time, so that a landing is never decided by a fresh draw.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


@pytest.fixture(scope="module")
def model():
    """The Flying Platform's hover linearization (12 states, 9 inputs)."""
    return default_model()


@pytest.fixture(scope="module")
def qp(model):
    """The problem (28) for the Flying Platform with the paper's s, lambda, Q and R."""
    return problem.build(model, problem.make_basis(5, 5.0), Q_PAPER, R_PAPER)


@pytest.fixture
def circle_config() -> Path:
    return CONFIGS / "circle.yaml"


@pytest.fixture
def quad_config() -> Path:
    return CONFIGS / "quadrotor.yaml"


@pytest.fixture
def short_circle(tmp_path: Path, circle_config: Path) -> Path:
    """The paper's circle tuning on a shorter task (2 s circle), for fast loops."""
    return write_config(tmp_path, circle_config,
                        trajectory={"kind": "circle", "diameter": 0.2, "period": 2.0, "direction": "ccw",
                                    "lead_in": 0.5, "lead_out": 0.5})
