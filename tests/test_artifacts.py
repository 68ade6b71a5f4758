"""The HDF5 contract: schema checks, atomic writes, refusal of foreign and damaged files."""

import os

import h5py
import numpy as np
import pytest

from lmpc_cli import artifacts as art
from lmpc_cli.config import load_config
from lmpc_cli.errors import ArtifactError
from lmpc_cli.generate import generate
from tests.helpers import write_config


@pytest.fixture(scope="module")
def small_plan(tmp_path_factory):
    from tests.helpers import CONFIGS

    tmp = tmp_path_factory.mktemp("plan")
    cfg = load_config(write_config(tmp, CONFIGS / "circle.yaml",
                                   trajectory={"kind": "circle", "period": 1.0, "lead_in": 0.2, "lead_out": 0.2}))
    return generate(cfg)


def test_root_attributes_and_units(tmp_path, small_plan):
    p = tmp_path / "plan.h5"
    art.write_plan(p, small_plan)
    with h5py.File(p, "r") as f:
        assert f.attrs["schema"] == "lmpc.plan" and f.attrs["schema_version"] == 1
        for k in ("lmpc_version", "config", "created"):
            assert k in f.attrs
        assert f["plan/t"].attrs["unit"] == "s"
        n, s = small_plan.model.n, small_plan.s
        assert f["plan/eta_x"].shape == (small_plan.N, n * s)
        assert f["basis"].attrs["s"] == 5 and f["basis"].attrs["lambda"] == 5.0
        assert f["plan"].attrs["T"] == 0.05 and f["plan"].attrs["N_pred"] == 25
        assert list(f["model"].attrs["state_names"])[:3] == ["x", "y", "z"]


def test_failed_write_keeps_existing_file(tmp_path, small_plan):
    p = tmp_path / "plan.h5"
    art.write_plan(p, small_plan)
    before = p.read_bytes()
    with pytest.raises(RuntimeError):
        with art.atomic_h5(p, art.PLAN, "x: 1") as f:
            f.create_dataset("junk", data=np.zeros(3))
            raise RuntimeError("crash in the middle of writing")
    assert p.read_bytes() == before
    assert [q.name for q in tmp_path.iterdir()] == ["plan.h5"]  # no temporary left behind


def test_truncated_file_is_refused(tmp_path, small_plan):
    p = tmp_path / "plan.h5"
    art.write_plan(p, small_plan)
    data = p.read_bytes()
    q = tmp_path / "cut.h5"
    q.write_bytes(data[: len(data) // 2])
    with pytest.raises(ArtifactError, match="truncated|unreadable|missing"):
        art.read_plan(q)


def test_foreign_and_wrong_schema_files(tmp_path, small_plan):
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["data"] = np.arange(3)
    with pytest.raises(ArtifactError, match="not an lmpc artifact"):
        art.read_plan(foreign)
    text = tmp_path / "text.h5"
    text.write_text("hello")
    with pytest.raises(ArtifactError, match="not a readable HDF5"):
        art.read_plan(text)
    p = tmp_path / "plan.h5"
    art.write_plan(p, small_plan)
    with pytest.raises(ArtifactError, match="is an lmpc.plan file, expected lmpc.flight"):
        art.read_flight(p)
    with pytest.raises(ArtifactError, match="file not found"):
        art.read_plan(tmp_path / "missing.h5")


def test_newer_schema_is_refused(tmp_path, small_plan):
    p = tmp_path / "plan.h5"
    art.write_plan(p, small_plan)
    with h5py.File(p, "a") as f:
        f.attrs["schema_version"] = 2
    with pytest.raises(ArtifactError, match="schema version 2 is newer"):
        art.read_plan(p)


def test_damaged_datasets_are_named(tmp_path, small_plan):
    p = tmp_path / "plan.h5"
    art.write_plan(p, small_plan)
    with h5py.File(p, "a") as f:
        del f["plan/x_b"]
    with pytest.raises(ArtifactError, match="missing dataset 'plan/x_b'"):
        art.read_plan(p)
    art.write_plan(p, small_plan)
    with h5py.File(p, "a") as f:
        d = f["plan/eta_u"]
        bad = d[()]
        bad[0, 0] = np.nan
        d[...] = bad
    with pytest.raises(ArtifactError, match="plan/eta_u contains NaN"):
        art.read_plan(p)
    art.write_plan(p, small_plan)
    with h5py.File(p, "a") as f:
        x = f["plan/x"][()]
        del f["plan/x"]
        f["plan/x"] = x[:, :5]
    with pytest.raises(ArtifactError, match=r"dataset 'plan/x' has shape \(\d+, 5\), expected \(\d+, 12\)"):
        art.read_plan(p)


def test_atomic_write_leaves_no_temp_on_success(tmp_path, small_plan):
    p = tmp_path / "sub" / "plan.h5"
    art.write_plan(p, small_plan)
    assert sorted(os.listdir(p.parent)) == ["plan.h5"]
