"""Tests of the nonlinear simulator lmpc_cli.vehicles.flying_platform.sim."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla
import yaml

from lmpc_cli.vehicles.flying_platform import params as vehicle
from lmpc_cli.errors import ConfigError, LmpcError, RunTimeFailure
from lmpc_cli.vehicles.flying_platform.sim import SimConfig, Simulator, sim_config_from_mapping

P = vehicle.default_params()
TS = 0.01


def _quiet(cfg: SimConfig) -> SimConfig:
    return cfg.replace(noise_position=0.0, noise_velocity=0.0, noise_attitude=0.0,
                       noise_rate=0.0)


def test_hover_is_equilibrium():
    sim = Simulator(P, SimConfig.ideal())
    for _ in range(200):
        sim.step(np.zeros(9), TS)
        assert np.max(np.abs(sim.true_state)) < 1e-9
    assert sim.t == pytest.approx(2.0)
    np.testing.assert_allclose(sim.applied_input, 0.0, atol=1e-12)
    np.testing.assert_array_equal(sim.measure(), sim.true_state)  # ideal: no noise


def test_hover_is_equilibrium_away_from_origin():
    x0 = np.zeros(12)
    x0[[0, 1, 2, 8]] = [1.0, -2.0, 0.5, 0.7]  # position and yaw are free
    sim = Simulator(P, SimConfig.ideal())
    sim.reset(x0)
    for _ in range(100):
        sim.step(np.zeros(9), TS)
    np.testing.assert_allclose(sim.true_state, x0, atol=1e-9)


def _augmented(params, Ts):
    """Linear model plus the actuator lags, discretized exactly (ZOH)."""
    mdl = vehicle.linearize(params)
    tau = np.array([params.tau_flap, params.tau_flap, params.tau_fan] * 3)
    Ac = np.zeros((21, 21))
    Ac[:12, :12], Ac[:12, 12:], Ac[12:, 12:] = mdl.A, mdl.B, -np.diag(1 / tau)
    Bc = np.zeros((21, 9))
    Bc[12:] = np.diag(1 / tau)
    M = np.zeros((30, 30))
    M[:21, :21], M[:21, 21:] = Ac, Bc
    E = sla.expm(M * Ts)
    return E[:21, :21], E[:21, 21:]


def test_small_signal_response_matches_linear_model():
    Ad, Bd = _augmented(P, TS)
    sim = Simulator(P, SimConfig.ideal())
    rng = np.random.default_rng(3)
    z = np.zeros(21)
    err = mag = 0.0
    for _ in range(50):  # 0.5 s
        u = 1e-3 * rng.standard_normal(9)
        sim.step(u, TS)
        z = Ad @ z + Bd @ u
        err = max(err, np.max(np.abs(sim.true_state - z[:12])))
        mag = max(mag, np.max(np.abs(z[:12])))
        np.testing.assert_allclose(sim.applied_input, z[12:], atol=1e-3 * 1e-3)
    # the mismatch is second order in the amplitude (~3e-5 relative at 1 mN)
    assert err < 1e-3 * mag


def test_rk4_step_converged():
    """Halving the RK4 step changes a 1 s manoeuvre by far less than noise."""
    u = 0.2 * np.array([0.2, -0.1, 0.5, -0.3, 0.2, -0.4, 0.1, 0.3, 0.2])
    out = []
    for dt in (1e-3, 2.5e-4):
        sim = Simulator(P, SimConfig.ideal().replace(dt=dt))
        for _ in range(100):
            sim.step(u, TS)
        out.append(sim.true_state)
    assert np.max(np.abs(out[1][6:9])) > 0.1  # a large, nonlinear manoeuvre
    np.testing.assert_allclose(out[0], out[1], rtol=0, atol=1e-9 * max(1.0, np.max(np.abs(out[1]))))


def test_torque_free_rotation_conserves_momentum_and_energy():
    """With the hover trim and no CoM offset the fans make no moment: the body spins
    freely, and |J w| and w.J w are conserved (checks the gyroscopic term)."""
    J = np.array([[0.045, 0.002, -0.001], [0.002, 0.038, 0.0015], [-0.001, 0.0015, 0.072]])
    p = P.replace(inertia=J)
    sim = Simulator(p, SimConfig.ideal())
    x0 = np.zeros(12)
    x0[9:12] = [0.3, -0.2, 1.0]
    sim.reset(x0)
    L0, E0 = np.linalg.norm(J @ x0[9:12]), x0[9:12] @ J @ x0[9:12]
    for _ in range(100):
        sim.step(np.zeros(9), TS)
    w = sim.true_state[9:12]
    assert not np.allclose(w, x0[9:12], atol=1e-3)  # the rates did precess
    assert np.linalg.norm(J @ w) == pytest.approx(L0, rel=1e-9)
    assert w @ J @ w == pytest.approx(E0, rel=1e-9)


def test_physical_saturation_for_huge_commands():
    cfg = _quiet(SimConfig()).replace(disturbance_scale=3.0)  # biases push flaps further
    sim = Simulator(P, cfg)
    rng = np.random.default_rng(0)
    flap = P.thrust_max * math.tan(P.flap_max)
    for _ in range(5):
        sim.step(1e4 * rng.standard_normal(9), TS)
        f = sim.applied_input + sim.u_hover
        assert np.all(f[2::3] >= P.thrust_min - 1e-12) and np.all(f[2::3] <= P.thrust_max + 1e-12)
        assert np.all(np.abs(f[0::3]) <= flap + 1e-12) and np.all(np.abs(f[1::3]) <= flap + 1e-12)
        # the flap angle itself, recovered from the force ratio
        assert np.all(np.abs(np.arctan(f[0::3] / f[2::3])) <= P.flap_max + 1e-12)
    # long enough for the lags to settle (20 fan time constants): the limits are
    # reached, not just approached; a fan with a negative gain error falls short.
    # (A symmetric command and no CoM offset or flap bias, so the vehicle climbs
    # and spins about z instead of flipping.)
    cfg = SimConfig.ideal().replace(thrust_gain_error=np.array([0.02, -0.015, 0.0]))
    sim = Simulator(P, cfg)
    for _ in range(100):
        sim.step(np.tile([1e4, -1e4, 1e4], 3), TS)
    f = sim.applied_input + sim.u_hover
    np.testing.assert_allclose(f[2::3], np.minimum((1 + cfg.k) * P.thrust_max, P.thrust_max),
                               rtol=1e-8)
    np.testing.assert_allclose(np.arctan(f[0::3] / f[2::3]), P.flap_max, rtol=1e-8)
    np.testing.assert_allclose(np.arctan(f[1::3] / f[2::3]), -P.flap_max, rtol=1e-8)


def test_com_offset_gives_expected_constant_moment():
    c = np.array([0.01, -0.008, 0.0])
    cfg = SimConfig.ideal().replace(com_offset=c)
    sim = Simulator(P, cfg)
    np.testing.assert_allclose(sim.true_state, 0.0, atol=1e-15)  # reset places the reference point
    h = 1e-3
    sim.step(np.zeros(9), h)
    mg = P.mass * P.g
    M = np.array([-c[1] * mg, c[0] * mg, 0.0])
    wdot = np.linalg.solve(P.inertia, M)
    # w(h) = wdot h to first order; the gyroscopic term is O(h^2)
    np.testing.assert_allclose(sim.true_state[9:12] / h, wdot, rtol=1e-3, atol=1e-9)


def test_disturbance_scale_zero_is_ideal():
    a = Simulator(P, _quiet(SimConfig()).replace(disturbance_scale=0.0))
    b = Simulator(P, SimConfig.ideal())
    u = np.full(9, 0.05)
    for _ in range(20):
        a.step(u, TS)
        b.step(u, TS)
    np.testing.assert_array_equal(a.true_state, b.true_state)


def test_seeded_runs_reproducible_and_seeds_differ():
    cfg = SimConfig().replace(gust_force=0.3)

    def run(seed):
        sim = Simulator(P, cfg, seed=seed)
        ms = []
        for k in range(30):
            ms.append(sim.measure())
            sim.step(-0.5 * ms[-1][:9], TS)
        return np.array(ms), sim.true_state

    m1, x1 = run(7)
    m2, x2 = run(7)
    m3, x3 = run(8)
    np.testing.assert_array_equal(m1, m2)
    np.testing.assert_array_equal(x1, x2)
    assert not np.allclose(m1, m3)
    assert not np.allclose(x1, x3)  # gusts differ, hence the true motion


def test_measurement_noise_levels():
    cfg = SimConfig()
    sim = Simulator(P, cfg, seed=1)
    e = np.array([sim.measure() - sim.true_state for _ in range(4000)])
    std = e.std(axis=0)
    expected = np.repeat([cfg.noise_position, cfg.noise_velocity, cfg.noise_attitude,
                          cfg.noise_rate], 3)
    np.testing.assert_allclose(std, expected, rtol=0.08)  # 4000 samples: ~1.1 % std error


def test_reset_restores_initial_state():
    sim = Simulator(P, _quiet(SimConfig()))
    for _ in range(10):
        sim.step(np.full(9, 0.1), TS)
    x0 = np.zeros(12)
    x0[6] = 0.05
    sim.reset(x0)
    assert sim.t == 0.0
    np.testing.assert_allclose(sim.true_state, x0, atol=1e-15)
    with pytest.raises(LmpcError, match=r"x0 of shape \(12,\)"):
        sim.reset(np.zeros(3))


def test_non_finite_raises_run_time_failure():
    sim = Simulator(P, SimConfig.ideal())
    with pytest.raises(RunTimeFailure, match="non-finite input"):
        sim.step(np.full(9, np.nan), TS)
    x0 = np.zeros(12)
    x0[9:12] = 1e200
    sim.reset(x0)
    with pytest.raises(RunTimeFailure, match="non-finite"):
        sim.step(np.zeros(9), TS)
    with pytest.raises(LmpcError, match=r"u_dev of shape \(9,\)"):
        sim.step(np.zeros(8), TS)


def test_flip_raises_run_time_failure():
    sim = Simulator(P, SimConfig.ideal())
    x0 = np.zeros(12)
    x0[7] = 1.5
    x0[10:12] = [5.0, 1.0]  # pitching through 90 deg while yawing: ZYX Euler singularity
    sim.reset(x0)
    with pytest.raises(RunTimeFailure, match="pitch reached"):
        for _ in range(50):
            sim.step(np.zeros(9), TS)
    x0 = np.zeros(12)
    x0[6], x0[9] = 1.5, 5.0  # rolling over
    sim.reset(x0)
    with pytest.raises(RunTimeFailure, match="upside down"):
        for _ in range(50):
            sim.step(np.zeros(9), TS)


def test_sim_config_round_trip_and_defaults():
    cfg, resolved = sim_config_from_mapping(None)
    assert cfg == SimConfig()
    again, resolved2 = sim_config_from_mapping(yaml.safe_load(yaml.safe_dump(resolved)))
    assert again == cfg and resolved2 == resolved
    cfg, resolved = sim_config_from_mapping({"ideal": True, "noise_rate": 0.01, "dt": 5e-4})
    assert cfg == SimConfig.ideal().replace(noise_rate=0.01, dt=5e-4)
    assert sim_config_from_mapping(resolved)[0] == cfg
    cfg, _ = sim_config_from_mapping({"disturbance_scale": 0.5,
                                      "flap_bias": [[0, 0], [0.01, 0], [0, 0]]})
    np.testing.assert_allclose(cfg.b, [[0, 0], [0.005, 0], [0, 0]])


@pytest.mark.parametrize("cfg, match", [
    ({"dtt": 1e-3}, r"simulation: unknown key 'dtt'"),
    ({"dt": 0}, r"simulation\.dt: must be positive"),
    ({"dt": 0.05}, r"simulation\.dt: RK4 step must be at most"),
    ({"com_offset": [0.01, 0]}, r"expected simulation\.com_offset of shape \(3,\)"),
    ({"flap_bias": [0, 0, 0]}, r"expected simulation\.flap_bias of shape \(3, 2\)"),
    ({"com_offset": "left"}, r"simulation\.com_offset: expected a numeric array"),
    ({"noise_position": -1}, r"simulation\.noise_position: must be >= 0"),
    ({"disturbance_scale": "big"}, r"simulation\.disturbance_scale"),
    ({"thrust_gain_error": [0.6, 0, 0]}, r"simulation\.thrust_gain_error"),
    ({"ideal": "yes"}, r"simulation\.ideal"),
    ([1, 2], r"simulation: expected a mapping"),
])
def test_sim_config_errors_name_the_field(cfg, match):
    with pytest.raises(ConfigError, match=match):
        sim_config_from_mapping(cfg)


# -- closed loop: the size of the default repeatable disturbance -------------------

def _lqr_first_trial_rms(cfg: SimConfig, seed: int = 0) -> float:
    """Discrete LQR with the paper's Q, R (Sec. VI-C) at 100 Hz, hover feedforward
    only, tracking the 20 cm circle in 6 s (x = r sin wt, y = r (1 - cos wt));
    returns the RMS xy error of the true position, m."""
    model = vehicle.default_model()
    n, m = model.n, model.m
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = model.A, model.B
    E = sla.expm(M * TS)
    Ad, Bd = E[:n, :n], E[:n, n:]
    Q = np.diag([200, 200, 30, 10, 10, 10, 40, 40, 10, 10, 10, 5.0])
    R = 1e-3 * np.diag([1.7, 0.85, 15] * 3)
    Pr = sla.solve_discrete_are(Ad, Bd, Q, R)
    K = np.linalg.solve(R + Bd.T @ Pr @ Bd, Bd.T @ Pr @ Ad)
    sim = Simulator(P, cfg, seed=seed)
    r, w = 0.1, 2 * np.pi / 6.0
    err2 = []
    for k in range(600):
        t = k * TS
        x_ref = np.zeros(12)
        x_ref[[0, 1, 3, 4]] = [r * np.sin(w * t), r * (1 - np.cos(w * t)),
                               r * w * np.cos(w * t), r * w * np.sin(w * t)]
        err2.append(np.sum((sim.true_state[:2] - x_ref[:2]) ** 2))
        u = np.clip(-K @ (sim.measure() - x_ref), model.u_min, model.u_max)
        sim.step(u, TS)
    return float(np.sqrt(np.mean(err2)))


def test_default_disturbance_gives_first_trial_error_of_5_to_20_mm():
    ideal = _lqr_first_trial_rms(SimConfig.ideal())
    disturbed = _lqr_first_trial_rms(SimConfig())
    assert ideal < 3e-3  # measured 1.4 mm: the lag of a feedback-only tracker
    assert 5e-3 <= disturbed <= 20e-3  # measured 10.7 mm (seed 0)
