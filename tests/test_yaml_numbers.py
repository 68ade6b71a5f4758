"""Numbers in configs as engineers write them: YAML 1.2 exponents (``15e-3``) are floats."""

import pytest

from lmpc_cli import safe_yaml
from lmpc_cli.config import load_config_text
from tests.helpers import CONFIGS


@pytest.mark.parametrize("text, value", [("15e-3", 0.015), ("1E6", 1e6), ("-2e+3", -2000.0), ("+3e0", 3.0),
                                         ("1.5e-3", 0.0015), ("1_000e2", 1e5)])
def test_exponents_without_a_dot_are_floats(text, value):
    got = safe_yaml.load(f"a: {text}", "s")["a"]
    assert isinstance(got, float) and got == value


@pytest.mark.parametrize("text", ["x1e3", "1e", "e5", "1e3x", "'15e-3'"])
def test_other_strings_stay_strings(text):
    assert isinstance(safe_yaml.load(f"a: {text}", "s")["a"], str)


def test_a_config_with_such_weights_loads_as_the_shipped_one():
    text = (CONFIGS / "circle.yaml").read_text()
    alt = text.replace("15.0e-3", "15e-3")
    assert alt != text
    a = load_config_text(text, base_dir=CONFIGS)
    b = load_config_text(alt, base_dir=CONFIGS)
    assert (a.controller.R == b.controller.R).all()
