"""Geometry of the desired trajectories x_des(t) of Section III (lmpc_cli/trajectories.py).

Each shape is checked against its definition, not against numbers the code printed:
radius, centre and sense of rotation of the circle (the paper's Fig. 4: counter-clockwise,
starting from the origin; "counter-clockwise" as seen from +z, and frames.py fixes z up,
so a ccw path has a positive z-component of (p - c) x v), start point, period, the hover
lead-in and lead-out, the figure-8's extent and crossing, the pulse of Fig. 2, the step and
samples read from a file. Positions are sampled every DT_FINE = 1 ms and interpolated linearly;
tolerances below are either rounding (1e-12 m) or that interpolation's error, stated where used.
"""

from __future__ import annotations

import numpy as np
import pytest

from lmpc_cli import frames
from lmpc_cli.errors import ConfigError
from lmpc_cli.trajectories import DT_FINE, desired_from_mapping

NAMES = frames.STATE_NAMES
IX, IY, IZ, IYAW = frames.IX, frames.IY, frames.IZ, frames.IYAW
ROUND = 1e-12  # m: rounding of sin/cos on a 0.1 m circle


def _des(**cfg):
    return desired_from_mapping(cfg, NAMES)


def _xy(d, t):
    p = d.at(np.atleast_1d(np.asarray(t, dtype=float)))
    return p[:, [IX, IY]]


@pytest.mark.parametrize("direction, sense", [("ccw", 1.0), ("cw", -1.0)])
def test_circle_radius_centre_sense_and_start(direction, sense):
    """The paper's circle (Sec. VI-C): 20 cm diameter in 6 s, from the origin, ccw by default."""
    lead_in, lead_out, period, diam = 1.0, 1.5, 6.0, 0.2
    d = _des(kind="circle", diameter=diam, period=period, direction=direction,
             lead_in=lead_in, lead_out=lead_out)
    r = diam / 2
    assert d.t[0] == 0.0
    assert d.t_task == pytest.approx((lead_in, lead_in + period), abs=1e-12)
    assert d.duration == pytest.approx(lead_in + period + lead_out, abs=1e-12)
    task = (d.t >= lead_in) & (d.t <= lead_in + period)
    p = d.x[task][:, [IX, IY]]
    # the centre is the mean over one revolution of equally spaced samples (the last sample
    # repeats the first and is left out): independent of where the code puts it
    c = p[:-1].mean(axis=0)
    np.testing.assert_allclose(c, [0.0, sense * r], atol=1e-12)
    np.testing.assert_allclose(np.hypot(*(p - c).T), r, atol=ROUND)
    # sense of rotation: z-component of (p - c) x dp/dt, with z up (frames.py)
    v = np.gradient(p, d.t[task], axis=0)
    cross = (p[:, 0] - c[0]) * v[:, 1] - (p[:, 1] - c[1]) * v[:, 0]
    assert np.all(sense * cross > 0)
    # a full revolution sweeps +-2 pi of angle
    ang = np.unwrap(np.arctan2(p[:, 1] - c[1], p[:, 0] - c[0]))
    assert ang[-1] - ang[0] == pytest.approx(sense * 2 * np.pi, abs=1e-9)
    # starts at the origin, a quarter period later a quarter turn on, back after one period
    np.testing.assert_allclose(_xy(d, lead_in), [[0.0, 0.0]], atol=ROUND)
    np.testing.assert_allclose(_xy(d, lead_in + period / 4), [[r, sense * r]], atol=ROUND)
    np.testing.assert_allclose(_xy(d, lead_in + period / 2), [[0.0, sense * 2 * r]], atol=ROUND)
    np.testing.assert_allclose(_xy(d, lead_in + period), [[0.0, 0.0]], atol=ROUND)
    # the speed on the circle is 2 pi r / period (central differences on a 1 ms grid: error
    # (w dt)^2 / 6 relative, ~1e-6)
    inner = slice(1, -1)
    assert np.allclose(np.hypot(*v[inner].T), 2 * np.pi * r / period, rtol=1e-5)
    # hover lead-in and lead-out: at the start point (the origin), and z, yaw held at 0
    pre, post = d.t < lead_in, d.t > lead_in + period
    assert pre.sum() >= round(lead_in / DT_FINE) - 1 and post.sum() >= round(lead_out / DT_FINE) - 1
    np.testing.assert_allclose(d.x[pre][:, [IX, IY]], 0.0, atol=0.0)
    np.testing.assert_allclose(d.x[post][:, [IX, IY]], 0.0, atol=ROUND)
    np.testing.assert_allclose(d.x[:, [IZ, IYAW]], 0.0, atol=0.0)
    # the other states are not specified (zero weight in Q-bar, Sec. III)
    spec = d.specified
    assert set(np.flatnonzero(spec)) == {IX, IY, IZ, IYAW}


def test_circle_default_is_the_papers():
    """Defaults: 20 cm, 6 s, counter-clockwise (Sec. VI-C and Fig. 4)."""
    d = _des(kind="circle")
    np.testing.assert_allclose(_xy(d, 1.5), [[0.1, 0.1]], atol=ROUND)  # quarter turn ccw at t = 6/4
    assert d.duration == pytest.approx(6.0)


def test_circle_revolutions_repeat_with_the_period():
    d = _des(kind="circle", diameter=0.3, period=2.0, revolutions=2)
    assert d.duration == pytest.approx(4.0)
    t = np.linspace(0.0, 2.0, 37)
    np.testing.assert_allclose(_xy(d, t + 2.0), _xy(d, t), atol=1e-12)
    np.testing.assert_allclose(_xy(d, 0.5), [[0.15, 0.15]], atol=ROUND)


def test_figure8_extent_and_crossing():
    """A figure 8 of width ``size`` and height size/2 (a Lissajous 1:2), crossing at the origin."""
    size, period = 0.2, 8.0
    d = _des(kind="figure8", size=size, period=period, lead_in=0.5)
    task = (d.t >= 0.5) & (d.t <= 0.5 + period)
    p = d.x[task][:, [IX, IY]]
    assert p[:, 0].max() - p[:, 0].min() == pytest.approx(size, abs=1e-9)
    assert p[:, 1].max() - p[:, 1].min() == pytest.approx(size / 2, abs=1e-9)
    # closed, through the origin at the start, the half period and the end
    for t in (0.5, 0.5 + period / 2, 0.5 + period):
        np.testing.assert_allclose(_xy(d, t), [[0.0, 0.0]], atol=ROUND)
    # right lobe first, then the left lobe; the y-motion runs at twice the x-frequency
    first = (d.t > 0.5) & (d.t < 0.5 + period / 2)
    second = (d.t > 0.5 + period / 2) & (d.t < 0.5 + period)
    assert np.all(d.x[first, IX] > 0) and np.all(d.x[second, IX] < 0)
    np.testing.assert_allclose(_xy(d, 0.5 + period / 4), [[size / 2, 0.0]], atol=ROUND)
    np.testing.assert_allclose(_xy(d, 0.5 + period / 8), [[size / 2 * np.sqrt(0.5), size / 4]], atol=ROUND)
    np.testing.assert_allclose(d.x[d.t < 0.5][:, [IX, IY]], 0.0, atol=0.0)


@pytest.mark.parametrize("axis", ["x", "y", "z"])
def test_pulse_of_fig2(axis):
    """The sinusoidal pulse of Fig. 2: 0 -> amplitude -> 0 on one axis, at rest at both ends."""
    amp, dur = -0.1, 2.0
    d = _des(kind="pulse", amplitude=amp, duration=dur, axis=axis, lead_in=0.3, lead_out=0.2)
    col = {"x": IX, "y": IY, "z": IZ}[axis]
    others = [c for c in (IX, IY, IZ) if c != col]
    assert d.duration == pytest.approx(0.3 + dur + 0.2)
    np.testing.assert_allclose(d.x[:, others], 0.0, atol=0.0)
    p = d.at(np.array([0.0, 0.3, 0.3 + dur / 4, 0.3 + dur / 2, 0.3 + dur, d.duration]))[:, col]
    np.testing.assert_allclose(p, [0.0, 0.0, amp / 2, amp, 0.0, 0.0], atol=ROUND)
    seg = d.x[(d.t >= 0.3) & (d.t <= 0.3 + dur), col]
    assert np.min(seg) == pytest.approx(amp, abs=1e-12) and np.max(seg) <= 1e-15
    # at rest at the ends: the first step from the start moves by ~ amp pi^2 (dt/dur)^2 only
    assert abs(seg[1] - seg[0]) < 1e-5 and abs(seg[-1] - seg[-2]) < 1e-5


def test_step_jumps_after_one_sample_and_holds():
    d = _des(kind="step", dx=0.05, dy=-0.02, dz=0.03, hold=1.5, lead_in=0.4, lead_out=0.6)
    assert d.duration == pytest.approx(0.4 + 1.5 + 0.6)
    pos = d.x[:, [IX, IY, IZ]]
    np.testing.assert_allclose(pos[d.t <= 0.4], 0.0, atol=0.0)
    after = pos[d.t >= 0.4 + DT_FINE - 1e-12]
    np.testing.assert_allclose(after, np.broadcast_to([0.05, -0.02, 0.03], after.shape), atol=1e-15)
    np.testing.assert_allclose(d.x[:, IYAW], 0.0, atol=0.0)


def test_specify_flags_leave_z_and_yaw_free():
    d = _des(kind="circle", specify_z=False, specify_yaw=False)
    assert set(np.flatnonzero(d.specified)) == {IX, IY}


def test_file_samples_shifted_by_the_lead_in_and_held(tmp_path):
    """kind 'file': any subset of states, times from 0, linear between samples, held at the end."""
    path = tmp_path / "path.csv"
    path.write_text("t,y,x\n10.0,0.0,1.0\n10.5,0.2,2.0\n11.5,-0.2,0.0\n")
    d = desired_from_mapping({"kind": "file", "path": str(path), "lead_in": 0.25, "lead_out": 0.5}, NAMES)
    assert set(np.flatnonzero(d.specified)) == {IX, IY}
    assert d.t_task == pytest.approx((0.25, 1.75))
    assert d.duration == pytest.approx(2.25)
    got = d.at(np.array([0.0, 0.25, 0.5, 0.75, 1.25, 1.75, 2.25]))[:, [IX, IY]]
    want = [[1.0, 0.0], [1.0, 0.0], [1.5, 0.1], [2.0, 0.2], [1.0, 0.0], [0.0, -0.2], [0.0, -0.2]]
    np.testing.assert_allclose(got, want, atol=1e-12)
    # a relative path is taken relative to the config's folder
    d2 = desired_from_mapping({"kind": "file", "path": "path.csv"}, NAMES, base_dir=tmp_path)
    np.testing.assert_allclose(d2.at(np.array([1.0]))[:, IX], [1.0], atol=1e-12)


def test_bad_direction_is_refused():
    with pytest.raises(ConfigError, match="direction"):
        _des(kind="circle", direction="clockwise")


@pytest.mark.parametrize("kind", ["circle", "figure8", "pulse", "step"])
@pytest.mark.parametrize("lead_in, lead_out", [(0.0, 0.0), (0.25, 0.4), (0.0004, 0.0004)])
def test_time_grid_is_strictly_increasing_with_1ms_leads(kind, lead_in, lead_out):
    """Sample times start at 0, increase strictly (no sample repeated at a lead's edge), are
    DT_FINE apart in the leads (one sample for a lead shorter than DT_FINE / 2), end at the
    duration; z and yaw are 0 (specified) for every built-in shape."""
    d = _des(kind=kind, lead_in=lead_in, lead_out=lead_out)
    assert d.t[0] == 0.0 and np.all(np.diff(d.t) > 0)
    t0, t1 = d.t_task
    assert t0 == pytest.approx(lead_in) and d.duration == pytest.approx(t1 + lead_out)
    n_in = int(np.sum(d.t < t0 - 1e-12))
    n_out = int(np.sum(d.t > t1 + 1e-12))
    assert n_in == (0 if lead_in == 0 else max(round(lead_in / DT_FINE), 1))
    assert n_out == (0 if lead_out == 0 else max(round(lead_out / DT_FINE), 1))
    if n_out > 1:
        np.testing.assert_allclose(np.diff(d.t[-n_out - 1:]), lead_out / n_out, rtol=1e-9)
    np.testing.assert_allclose(d.x[:, [IZ, IYAW]] if kind != "step" else d.x[:, [IYAW]], 0.0, atol=0.0)
    assert {IX, IY, IZ, IYAW} <= set(np.flatnonzero(d.specified))


def test_shape_defaults():
    """Defaults of the built-in shapes (trajectories._shape): figure 8 0.2 m wide in 8 s; pulse
    0.1 m on x in 2 s; step of zero size held 2 s; the circle's are the paper's (see above)."""
    f8 = _des(kind="figure8")
    assert f8.duration == pytest.approx(8.0)
    assert np.ptp(f8.x[:, IX]) == pytest.approx(0.2, abs=1e-9)
    p = _des(kind="pulse")
    assert p.duration == pytest.approx(2.0)
    assert np.max(p.x[:, IX]) == pytest.approx(0.1, abs=1e-12) and np.all(p.x[:, [IY, IZ]] == 0.0)
    s = _des(kind="step", dx=0.1)
    assert s.duration == pytest.approx(2.0)
    np.testing.assert_allclose(s.x[-1, [IX, IY, IZ]], [0.1, 0.0, 0.0], atol=0.0)
