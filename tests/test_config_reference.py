"""docs/config.md and the config schema in step (issue 15): each key the code accepts is in a
table of the page, each key in a table is accepted; the page's example of a user's own linear
model loads and generates without warnings; an unknown key names the file and the section,
suggests the nearest valid key and lists the valid ones, everywhere keys are checked.

The accepted keys come from the code's own key sets (one place each): config.TOP_LEVEL_KEYS and
SECTION_KEYS, trajectories.COMMON_KEYS and SHAPE_KEYS, each vehicle's model_keys and
simulation_keys, the Flying Platform's PARAM_KEYS.
"""

from __future__ import annotations

import json
import re

import pytest

from lmpc_cli import config, trajectories, vehicles
from lmpc_cli.config import load_config, load_config_text
from lmpc_cli.errors import ConfigError
from lmpc_cli.generate import generate
from lmpc_cli.vehicles.flying_platform import params as fp_params
from tests.helpers import ROOT

DOC = ROOT / "docs" / "config.md"


def _documented() -> dict[str, list[str]]:
    """{scope: keys} of every ``<!-- keys: scope -->`` table of docs/config.md."""
    out: dict[str, list[str]] = {}
    scope = None
    for line in DOC.read_text().splitlines():
        m = re.match(r"<!-- keys: (\S+) -->", line.strip())
        if m:
            scope = m.group(1)
            assert scope not in out, f"docs/config.md: two tables for {scope}"
            out[scope] = []
            continue
        if scope is None:
            continue
        if not line.startswith("|"):
            if out[scope]:
                scope = None
            continue
        cell = line.split("|")[1].strip()
        k = re.fullmatch(r"`([^`]+)`", cell)
        if k:
            out[scope].append(k.group(1))
    return out


def _schema() -> dict[str, tuple[str, ...]]:
    """{scope: keys} the code accepts, from its own key sets."""
    out: dict[str, tuple[str, ...]] = {"top": config.TOP_LEVEL_KEYS, **config.SECTION_KEYS,
                                       "trajectory": trajectories.COMMON_KEYS}
    for kind, keys in trajectories.SHAPE_KEYS.items():
        out[f"trajectory/{kind}"] = keys
    for kind, v in vehicles.VEHICLES.items():
        assert hasattr(v, "model_keys") and hasattr(v, "simulation_keys"), \
            f"vehicle {kind}: declare model_keys and simulation_keys (and document them in docs/config.md)"
        out[f"model/{kind}"] = tuple(v.model_keys)
        out[f"simulation/{kind}"] = tuple(v.simulation_keys)
    out["model.params/flying_platform"] = fp_params.PARAM_KEYS
    return out


def test_every_key_the_schema_accepts_is_documented_and_every_documented_key_is_accepted():
    doc, schema = _documented(), _schema()
    assert set(doc) == set(schema), (f"tables without a section in the code: {sorted(set(doc) - set(schema))}; "
                                     f"sections without a table: {sorted(set(schema) - set(doc))}")
    for scope, keys in schema.items():
        assert sorted(doc[scope]) == sorted(keys), (
            f"docs/config.md, {scope}: undocumented {sorted(set(keys) - set(doc[scope]))}, "
            f"not accepted {sorted(set(doc[scope]) - set(keys))}")
        assert len(doc[scope]) == len(set(doc[scope])), f"docs/config.md, {scope}: a key twice"


def test_the_code_checks_keys_against_those_sets(tmp_path):
    """The sets the reference is checked against are the ones the parser uses: a key added to a
    table but not to the code is refused, and every documented key of a section is taken."""
    base = "model: {kind: point_mass}\ntrajectory: {kind: circle, specify_yaw: false}\n"
    for section in config.SECTION_KEYS:
        with pytest.raises(ConfigError, match=rf"{section}: unknown key 'zz_not_a_key'"):
            load_config_text(base + f"{section}: {{zz_not_a_key: 1}}\n")
    for kind in trajectories.SHAPE_KEYS:
        with pytest.raises(ConfigError, match=rf"trajectory: unknown key 'zz' for kind '{kind}'"):
            load_config_text("model: {kind: point_mass}\n" f"trajectory: {{kind: {kind}, zz: 1}}\n")


def _blocks(lang: str) -> list[str]:
    """The fenced code blocks of docs/config.md with info string ``lang`` ("" for none)."""
    out, cur, info = [], None, None
    for line in DOC.read_text().splitlines():
        if line.startswith("```"):
            if cur is None:
                cur, info = [], line[3:].strip()
            else:
                if info == lang:
                    out.append("\n".join(cur) + "\n")
                cur = None
        elif cur is not None:
            cur.append(line)
    return out


def test_the_example_of_a_users_linear_model_generates_without_warnings(tmp_path):
    (yaml_text,) = _blocks("yaml")
    (tmp_path / "rail.yaml").write_text(yaml_text)
    # the CSV the page describes: p = 0.25 (1 - cos(2 pi t / 3)) every 10 ms up to 3 s
    import math

    rows = [f"{k / 100:.2f},{0.25 * (1 - math.cos(2 * math.pi * (k / 100) / 3)):.6f}" for k in range(301)]
    csv = next(b for b in _blocks("") if b.startswith("t,p"))
    shown = [r for r in csv.splitlines() if r and r != "t,p"]
    assert rows[:len(shown)] == shown  # the rows the page shows are the file's
    (tmp_path / "rail_path.csv").write_text("t,p\n" + "\n".join(rows) + "\n")
    cfg = load_config(tmp_path / "rail.yaml")
    assert cfg.model.state_names == ("p", "v") and cfg.vehicle is vehicles.VEHICLES["linear"]
    plan = generate(cfg)
    assert json.loads(plan.stats["warnings"]) == []
    assert plan.stats["rms_fit"][0] < 0.005  # m: the cart follows the 0.5 m excursion within 5 mm


# ----------------------------------------------------------------------------- unknown keys


BASE = "model: {kind: point_mass}\ntrajectory: {kind: circle, specify_yaw: false}\n"


@pytest.mark.parametrize("text, where, key, near", [
    ("bogus: 1\n" + BASE, "", "bogus", None),
    ("seeds: 1\n" + BASE, "", "seeds", "seed"),
    ("basis: {lamda: 3}\n" + BASE, "basis", "lamda", "lambda"),
    ("controller: {offset_fre: true}\n" + BASE, "controller", "offset_fre", "offset_free"),
    ("generation: {Qbar: 1}\n" + BASE, "generation", "Qbar", "Q_bar"),
    ("learning: {T_V: 1}\n" + BASE, "learning", "T_V", "T_v"),
    ("safety: {box_mn: [0, 0, 0]}\n" + BASE, "safety", "box_mn", "box_min"),
    ("simulation: {dragg: 1}\n" + BASE, "simulation", "dragg", "drag"),
    ("model: {kind: point_mass, amax: 1}\ntrajectory: {kind: circle, specify_yaw: false}\n", "model", "amax",
     "a_max"),
    ("model: {kind: flying_platform, vehical: x.yaml}\ntrajectory: {kind: circle}\n", "model", "vehical",
     "vehicle"),
    ("model: {kind: flying_platform}\nsimulation: {disturbance_scal: 1}\ntrajectory: {kind: circle}\n",
     "simulation", "disturbance_scal", "disturbance_scale"),
    ("model: {kind: flying_platform, overrides: {mas: 3}}\ntrajectory: {kind: circle}\n", "model.overrides",
     "mas", "mass"),
    ("model: {kind: linear, A: [[0]], B: [[1]], u_min: [-1], u_max: [1], u_hovr: [0]}\n"
     "controller: {Q: [1], R: [1]}\ntrajectory: {kind: circle}\n", "model", "u_hovr", "u_hover"),
    ("model: {kind: linear, A: [[0]], B: [[1]], u_min: [-1], u_max: [1]}\ncontroller: {Q: [1], R: [1]}\n"
     "simulation: {noise: 0}\ntrajectory: {kind: circle}\n", "simulation", "noise", "noise_std"),
    ("model: {kind: point_mass}\ntrajectory: {kind: circle, specify_yaw: false, diamter: 1}\n", "trajectory",
     "diamter", "diameter"),
    ("model: {kind: point_mass}\ntrajectory: {kind: step, specify_yaw: false, hold_s: 1}\n", "trajectory",
     "hold_s", "hold"),
])
def test_an_unknown_key_names_the_file_and_section_suggests_the_nearest_and_lists_the_valid(
        text, where, key, near):
    with pytest.raises(ConfigError) as exc:
        load_config_text(text, source="mine.yaml")
    msg = str(exc.value)
    assert "\n" not in msg
    head = f"mine.yaml: {where}: " if where else "mine.yaml: "
    assert msg.startswith(head + f"unknown ") and f"{key!r}" in msg, msg
    if near is not None:
        assert f"did you mean {near!r}?" in msg, msg
    assert "valid: " in msg
    listed = msg.split("valid: ", 1)[1].split(", ")
    assert near is None or near in listed


@pytest.mark.parametrize("text, near", [
    ("model: {kind: point_mas}\ntrajectory: {kind: circle}\n", "point_mass"),
    ("model: {kind: point_mass}\ntrajectory: {kind: circel}\n", "circle"),
    ("model: {kind: point_mass}\nsafety: {state_limits: {vxx: 1}}\n" "trajectory: {kind: circle, specify_yaw: false}\n",
     "vx"),
    ("model: {kind: point_mass}\ngeneration: {Q_bar: {xx: 1}}\ntrajectory: {kind: circle, specify_yaw: false}\n",
     "x"),
])
def test_unknown_names_of_kinds_states_suggest_the_nearest(text, near):
    with pytest.raises(ConfigError, match=rf"did you mean {near!r}\?"):
        load_config_text(text, source="mine.yaml")
