"""Shared fixtures: config files of the repository and reduced variants."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"


@pytest.fixture
def circle_config() -> Path:
    return CONFIGS / "circle.yaml"


@pytest.fixture
def quad_config() -> Path:
    return CONFIGS / "quadrotor.yaml"


def write_config(tmp_path: Path, base: Path, **sections) -> Path:
    """A copy of ``base`` with sections merged (``trajectory`` replaced whole), written into tmp_path.

    Relative paths of the base config are made absolute so the copy works
    from tmp_path.
    """
    cfg = yaml.safe_load(base.read_text())
    if cfg["model"].get("vehicle"):
        cfg["model"]["vehicle"] = str((base.parent / cfg["model"]["vehicle"]).resolve())
    traj = cfg.get("trajectory", {})
    if traj.get("kind") == "file" and not Path(traj["path"]).is_absolute():
        traj["path"] = str((base.parent / traj["path"]).resolve())
    for key, value in sections.items():
        if key != "trajectory" and isinstance(value, dict) and isinstance(cfg.get(key), dict):
            cfg[key] = {**cfg[key], **value}
        else:
            cfg[key] = value
    path = tmp_path / f"{base.stem}_test.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


@pytest.fixture
def short_circle(tmp_path: Path, circle_config: Path) -> Path:
    """The paper's circle tuning on a shorter task (2 s circle), for fast loops."""
    return write_config(tmp_path, circle_config,
                        trajectory={"kind": "circle", "diameter": 0.2, "period": 2.0, "direction": "ccw",
                                    "lead_in": 0.5, "lead_out": 0.5})
