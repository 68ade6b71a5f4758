"""The trial loop of Sections V-VI at reduced size: learning removes the repeatable
disturbance, and does no harm when there is none.

The full experiment (six trials of the 6 s circle) is ``make demo``; these tests
fly a 3 s circle for three trials to keep the suite fast.
"""

import numpy as np

from lmpc_cli import artifacts as art
from lmpc_cli.metrics import tracking_errors
from lmpc_cli.stages import run_fly, run_generate, run_learn
from tests.helpers import write_config


def _loop(tmp_path, config, trials, unlearned=False):
    """RMS xy error (m) per trial; with ``unlearned``, also trial 1's plan flown with each trial's seed."""
    prev, learned, plain = None, [], []
    for k in range(1, trials + 1):
        d = tmp_path / f"trial_{k}"
        plan = run_generate(config, d / "plan.h5", prev)
        fl = run_fly(d / "plan.h5", d / "flight.h5", trial=k)
        run_learn(d / "flight.h5", d / "learned.h5", prev)
        prev = d / "learned.h5"
        learned.append(tracking_errors(fl, plan)["rms_des_m"])
        if unlearned:
            fu = run_fly(tmp_path / "trial_1/plan.h5", d / "flight_unlearned.h5", trial=k)
            plain.append(tracking_errors(fu, art.read_plan(tmp_path / "trial_1/plan.h5"))["rms_des_m"])
    return np.array(learned), np.array(plain)


TRAJ = {"kind": "circle", "diameter": 0.2, "period": 3.0, "direction": "ccw", "lead_in": 0.5, "lead_out": 1.0}


def test_learning_removes_the_repeatable_disturbance(tmp_path, circle_config):
    cfg = write_config(tmp_path, circle_config, trajectory=TRAJ)
    rms, _ = _loop(tmp_path, cfg, 3)
    assert rms[0] > 4e-3  # the default disturbance is visible
    assert rms[1] < rms[0] and rms[2] <= rms[0] / 3


def test_learning_does_no_harm_without_a_repeatable_disturbance(tmp_path, circle_config):
    """Noise only: each learned trial within 10% of the unlearned flight with the same noise seed."""
    cfg = write_config(tmp_path, circle_config, trajectory=TRAJ, simulation={"disturbance_scale": 0.0})
    learned, plain = _loop(tmp_path, cfg, 3, unlearned=True)
    assert np.all(learned <= 1.10 * plain), (learned, plain)
