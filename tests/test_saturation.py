"""Where the input box binds (the saturation issue): the online basis, the offset-free
estimate, the simulator's non-constant disturbances, the hold fault and the second
equilibrium of the paper's online law.

Independent computations are written here from the paper: the kron matrices of (10),
the shift (27) as a matrix exponential, the steady-state target's KKT conditions.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

from lmpc_cli import basis
from lmpc_cli.controllers import make as make_controller
from lmpc_cli.config import load_config
from lmpc_cli.errors import ConfigError
from lmpc_cli.estimate import OffsetFree, steady_state_map
from lmpc_cli.flight import FlyOptions, held_steps, parse_hold
from lmpc_cli.fly import fly
from lmpc_cli.generate import generate
from lmpc_cli.metrics import tracking_errors
from lmpc_cli.models import discretize
from lmpc_cli.vehicles.flying_platform.sim import SimConfig, Simulator
from lmpc_cli.vehicles.linear import LinearPlant
from lmpc_cli.track import pad_coefficients
from lmpc_cli.vehicles.flying_platform.params import default_params
from tests.helpers import CONFIGS, write_config

#: the paper's online law (Section IV): the plan's basis and the Gauss-Laguerre instants
PAPER_LAW = {"s": 5, "t_constraints": "gauss-laguerre"}


@pytest.fixture(scope="module")
def circle(tmp_path_factory):
    """configs/circle.yaml and its plan (the paper's experiment)."""
    cfg = load_config(CONFIGS / "circle.yaml")
    return cfg, generate(cfg)


def _dyn_matrices(A, B, G, s, lam):
    """A_x, B_u, G_v of eq. (10)/(31), written out with kron."""
    M = -lam * np.eye(s) - 2 * lam * np.tril(np.ones((s, s)), -1)  # eq. (4)
    n = A.shape[0]
    return np.kron(A, np.eye(s)) - np.kron(np.eye(n), M.T), np.kron(B, np.eye(s)), np.kron(G, np.eye(s))


# ----------------------------------------------------------------------------- padding


def test_padded_plan_satisfies_the_dynamics_in_the_online_basis(circle):
    """The plan's coefficients zero-padded from s = 5 to 8 and 12: the residual of (10) with
    the disturbance of (31), in the larger basis, is the roundoff of the plan's own."""
    _, plan = circle
    mdl = plan.model
    for s_on in (8, 12):
        A_x, B_u, G_v = _dyn_matrices(mdl.A, mdl.B, mdl.G, s_on, plan.lam)
        ex = pad_coefficients(plan.eta_x, plan.s, s_on)
        eu = pad_coefficients(plan.eta_u, plan.s, s_on)
        ev = pad_coefficients(plan.eta_v, plan.s, s_on)
        res = ex @ A_x.T + eu @ B_u.T + ev @ G_v.T
        scale = max(np.max(np.abs(plan.eta_x)), np.max(np.abs(plan.eta_u)))
        assert np.max(np.abs(res)) / scale < 1e-12


def test_padding_represents_the_same_signal_and_commutes_with_the_shift(circle):
    """tau_8(t)^T (eta, 0) = tau_5(t)^T eta on a grid, and (27) in the larger basis applied to
    padded coefficients equals the padded shift in the plan's basis."""
    _, plan = circle
    s, lam = plan.s, plan.lam
    eta = plan.eta_x[40]
    t = np.linspace(0.0, 2.0, 201)
    n = plan.model.n
    x5 = np.einsum("ts,ns->tn", basis.tau(t, s, lam), eta.reshape(n, s))
    x8 = np.einsum("ts,ns->tn", basis.tau(t, 8, lam), pad_coefficients(eta, s, 8).reshape(n, 8))
    assert np.max(np.abs(x8 - x5)) <= 1e-12 * max(1.0, np.max(np.abs(x5)))
    for d in (0.01, 0.03, 0.05):
        M5 = -lam * np.eye(s) - 2 * lam * np.tril(np.ones((s, s)), -1)
        M8 = -lam * np.eye(8) - 2 * lam * np.tril(np.ones((8, 8)), -1)
        S5 = np.kron(np.eye(n), scipy.linalg.expm(M5.T * d))  # (27) per signal
        S8 = np.kron(np.eye(n), scipy.linalg.expm(M8.T * d))
        assert np.allclose(S8 @ pad_coefficients(eta, s, 8), pad_coefficients(S5 @ eta, s, 8), atol=1e-13)


def test_tracker_reference_is_the_plan_whatever_the_online_basis(circle):
    """The tracker's reference x_ref(t_k), u_ref(t_k) with s = 12 equals the plan's samples."""
    cfg, plan = circle
    tr = make_controller("pmpc", plan, cfg)
    assert tr.qp.s == 12 and tr.qp.basis.rule == "gauss-radau"
    assert np.max(np.abs(tr.x_ref - plan.x)) < 1e-10
    assert np.max(np.abs(tr.u_ref - plan.u)) < 1e-10


def test_padding_below_the_plan_is_refused():
    with pytest.raises(ConfigError, match="controller.s"):
        pad_coefficients(np.zeros((2, 10)), 5, 4)


# ----------------------------------------------------------------------------- config


def test_controller_options_are_validated_and_recorded(tmp_path):
    cfg = load_config(CONFIGS / "circle.yaml")
    c = cfg.resolved["controller"]
    assert (c["s"], c["t_constraints"], c["offset_free"]) == (12, "gauss-radau", False)
    bare = write_config(tmp_path, CONFIGS / "quadrotor.yaml")
    q = load_config(bare)
    assert q.controller.s == max(12, q.basis.s) and q.controller.t_constraints == "gauss-radau"  # defaults
    bad = [({"s": 4}, "controller.s: the online basis must be at least basis.s = 5"),
           ({"s": 0}, "controller.s: must be a positive integer"),
           ({"t_constraints": "gauss"}, "controller.t_constraints"),
           ({"offset_free": "yes"}, "controller.offset_free: expected true or false"),
           ({"offset_free_gain": 1.5}, r"controller.offset_free_gain: must be in \(0, 1\]"),
           ({"offset_free_gain": 0}, "controller.offset_free_gain")]
    for section, msg in bad:
        path = write_config(tmp_path, CONFIGS / "circle.yaml", controller=section)
        with pytest.raises(ConfigError, match=msg):
            load_config(path)


def test_flight_log_records_the_online_problem_and_the_box(tmp_path, short_circle):
    """lmpc fly writes the online s, instant rule, estimate flag, box figures and the hold."""
    from typer.testing import CliRunner

    from lmpc_cli import artifacts as art
    from lmpc_cli.cli import app

    plan = tmp_path / "plan.h5"
    out = tmp_path / "flight.h5"
    r = CliRunner().invoke(app, ["generate", str(short_circle), "-o", str(plan), "-q"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(app, ["fly", str(plan), "-o", str(out), "-q", "--hold", "0.5:7"])
    assert r.exit_code == 0, r.output
    fl = art.read_flight(out)
    ex = fl.extra
    assert (ex["online_s"], ex["online_t_constraints"], bool(ex["offset_free"])) == (12, "gauss-radau", False)
    assert ex["hold_t0_s"] == 0.5 and ex["hold_periods"] == 7
    assert 0 <= ex["steps_at_box_pct"] <= 100 and ex["commanded_violation"] >= 0
    k0 = 50
    assert np.all(fl.iterations[k0:k0 + 7] == 0) and fl.iterations[k0 - 1] > 0 and fl.iterations[k0 + 7] > 0
    assert np.all(fl.u[k0:k0 + 7] == fl.u[k0 - 1])  # the command in force, held
    assert np.all(fl.u_cmd[k0:k0 + 7] == fl.u[k0 - 1])  # and logged as the command of the held steps
    assert not np.all(fl.u[k0 + 7] == fl.u[k0 - 1])
    r = CliRunner().invoke(app, ["fly", str(plan), "-o", str(tmp_path / "f2.h5"), "--hold", "0.5"])
    assert r.exit_code == 2 and "--hold: expected T0:N" in r.output


def test_hold_parsing_and_steps():
    assert parse_hold("0.01:12") == (0.01, 12)
    for bad in ("1", "a:b", "-1:3", "0.1:0", "nan:2"):
        with pytest.raises(ConfigError, match="--hold"):
            parse_hold(bad)
    h = held_steps((0.03, 4), 0.01, 10)
    assert h.tolist() == [False, False, False, True, True, True, True, False, False, False]
    assert not held_steps(None, 0.01, 5).any()


# ----------------------------------------------------------------------------- offset-free estimate


@pytest.mark.parametrize("config", ["circle.yaml", "quadrotor.yaml"])
def test_steady_state_target_solves_its_kkt_conditions(config):
    """(x_s, u_s) = argmin 1/2 x'Qx + 1/2 u'Ru s.t. A x + B u + G d = 0: feasibility, and the
    gradient (Q x_s, R u_s) in the row space of [A B] (stationarity), for random d."""
    cfg = load_config(CONFIGS / config)
    mdl, Q, R = cfg.model, cfg.controller.Q, cfg.controller.R
    Mss = steady_state_map(mdl.A, mdl.B, mdl.G, Q, R)
    rng = np.random.default_rng(0)
    C = np.hstack([mdl.A, mdl.B])
    for _ in range(5):
        d = rng.normal(size=mdl.nv)
        z = Mss @ d
        x_s, u_s = z[:mdl.n], z[mdl.n:]
        if np.linalg.matrix_rank(C) == mdl.n:  # every d can be cancelled
            assert np.max(np.abs(mdl.A @ x_s + mdl.B @ u_s + mdl.G @ d)) < 1e-9 * (1 + np.max(np.abs(d)))
        grad = np.concatenate([Q @ x_s, R @ u_s])
        mu = np.linalg.lstsq(C.T, -grad, rcond=None)[0]
        assert np.max(np.abs(C.T @ mu + grad)) < 1e-8 * (1 + np.max(np.abs(grad)))


def test_estimate_converges_to_the_constant_and_counts_the_plan_once():
    """On the exact linear model with a constant v: the filtered one-step error gives
    d -> v when the plan knows nothing, and d -> 0 when the plan's v is the true one."""
    model = load_config(CONFIGS / "circle.yaml").model  # G on the actuated rows, nv = 6
    Ts = 0.01
    Ad, Bd, Gd = discretize(model.A, model.B, model.G, Ts)
    v = np.array([0.05, -0.02, 0.1, 3.0, -2.0, 0.5])
    Q, R = np.eye(model.n), 1e-3 * np.eye(model.m)
    for v_plan, expect in ((np.zeros(model.nv), v), (v, np.zeros(model.nv))):
        est = OffsetFree(model, Q, R, Ts, np.tile(v_plan, (1000, 1)), gain=0.05)
        x = np.zeros(model.n)
        rng = np.random.default_rng(1)
        for k in range(600):
            est.observe(k, x)
            u = 0.01 * rng.normal(size=model.m)
            est.applied(k, x, u)
            x = Ad @ x + Bd @ u + Gd @ v
        # geometric convergence (1 - g)^k: 0.95^600 = 4e-14
        assert np.allclose(est.d, expect, atol=1e-9)


def test_estimate_skips_steps_that_do_not_follow(model):  # the paper's G = I_12
    est = OffsetFree(model, np.eye(model.n), np.eye(model.m), 0.01, np.zeros((10, model.nv)))
    est.applied(3, np.zeros(model.n), np.zeros(model.m))
    est.observe(5, np.ones(model.n))  # two periods later: nothing learned
    assert not np.any(est.w)
    est.observe(4, np.ones(model.n))
    assert np.any(est.w)


def test_offset_free_removes_the_steady_error_of_a_constant_disturbance(tmp_path):
    """Hover on the linear model with a constant disturbance in G's channel: the paper's law
    keeps a steady offset; with the estimate the error goes to zero."""
    path = write_config(tmp_path, CONFIGS / "circle.yaml",
                        trajectory={"kind": "step", "dx": 0.0, "hold": 4.0, "lead_in": 0.0, "lead_out": 0.0})
    cfg = load_config(path)
    plan = generate(cfg)
    v = np.array([0.2, -0.1, 0.0, 2.0, -1.5, 0.2])
    end = {}
    for of in (False, True):
        ctrl = make_controller("pmpc", plan, cfg, offset_free=of)
        plant = LinearPlant(plan.model, plan.Ts, v=v)
        fl = fly(plan, "0" * 64, cfg, FlyOptions(plant="linear"), plant=plant, controller=ctrl)
        end[of] = float(np.linalg.norm(fl.x_true[-1, :3]))
    assert end[False] > 1e-3  # a visible offset without the estimate (m)
    assert end[True] < 1e-5 * end[False] + 1e-7


# ----------------------------------------------------------------------------- the simulator's fields


def test_drag_and_jet_forces_in_closed_form():
    p = default_params()
    cfg = SimConfig.ideal().replace(drag=2.0, jet_force=np.array([1.0, -2.0, 0.5]),
                                    jet_center=np.array([0.1, 0.0, 0.0]), jet_radius=0.05, disturbance_scale=1.5)
    sim = Simulator(p, cfg)
    sim.reset(np.array([0.1, 0, 0, 0.2, 0, -0.1, 0, 0, 0, 0, 0, 0]))
    f = sim.field_force()
    assert np.allclose(f, 1.5 * np.array([1.0, -2.0, 0.5]) - 1.5 * 2.0 * np.array([0.2, 0, -0.1]), atol=1e-12)
    sim.reset(np.array([0.1, 0.05, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]))  # one radius from the centre
    assert np.allclose(sim.field_force(), 1.5 * np.exp(-0.5) * np.array([1.0, -2.0, 0.5]), atol=1e-12)
    # the force accelerates the vehicle: one period at the trim, F/m Ts in velocity
    sim.reset(np.array([0.1, 0.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]))
    sim.step(np.zeros(9), 0.01)
    dv = sim.true_state[3:6]
    assert np.allclose(dv, 1.5 * np.array([1.0, -2.0, 0.5]) / p.mass * 0.01, rtol=2e-2, atol=1e-6)


def test_fields_are_config_keys(tmp_path):
    path = write_config(tmp_path, CONFIGS / "circle.yaml", simulation={"jet_force": [1, 2]})
    with pytest.raises(ConfigError, match="simulation.jet_force"):
        load_config(path)
    path = write_config(tmp_path, CONFIGS / "circle.yaml", simulation={"jet_radius": -1})
    with pytest.raises(ConfigError, match="simulation.jet_radius"):
        load_config(path)
    cfg = load_config(CONFIGS / "circle_wind.yaml")
    assert cfg.simulation.drag > 0 and np.any(cfg.simulation.jet_force)
    assert cfg.controller.offset_free


# ----------------------------------------------------------------------------- closed loop where the box binds


def test_saturating_fast_circle_tracks_within_1_2x_of_dmpc(tmp_path):
    """A reduced fast circle (0.6 m in 2 s) that drives the flaps into the box: the default
    online law within 1.2x of dmpc-osqp (the issue's target), the paper's law far worse."""
    path = write_config(tmp_path, CONFIGS / "circle.yaml",
                        trajectory={"kind": "circle", "diameter": 0.6, "period": 2.0, "lead_in": 0.5,
                                    "lead_out": 0.5})
    cfg = load_config(path)
    plan = generate(cfg)
    rms = {}
    for name, opts in (("pmpc", {}), ("paper", PAPER_LAW), ("dmpc-osqp", {})):
        ctrl = make_controller("dmpc-osqp" if name == "dmpc-osqp" else "pmpc", plan, cfg, **opts)
        fl = fly(plan, "0" * 64, cfg, FlyOptions(seed=1), controller=ctrl)
        assert fl.status == "completed"
        rms[name] = tracking_errors(fl, plan)["rms_des_m"]
        if name == "pmpc":
            assert fl.extra["steps_at_box_pct"] > 5  # the box does bind
        if name == "paper":  # Gauss-Laguerre instants leave u(0) unconstrained: clipped commands
            _check_commanded_input(fl, plan, tmp_path / "fast.h5")
    assert rms["pmpc"] <= 1.2 * rms["dmpc-osqp"], rms
    assert rms["paper"] > 2 * rms["dmpc-osqp"], rms


def _check_commanded_input(fl, plan, path):
    """The log's commanded input u_commanded (the controller's u(0) before clipping): the applied
    input is it clipped to the box, it leaves the box on the steps the summary counts, its largest
    violation is the summary's, and it survives the HDF5 round trip bit for bit."""
    from lmpc_cli import artifacts as art
    lo, hi = plan.model.u_min, plan.model.u_max
    # the solver's u0 and the Tracker's (I_m kron tau(0))^T eta_u are two roundings of one product
    np.testing.assert_allclose(fl.u, np.clip(fl.u_cmd, lo, hi), rtol=0, atol=1e-12)
    outside = np.any((fl.u_cmd < lo - 1e-9 * np.max(hi - lo)) | (fl.u_cmd > hi + 1e-9 * np.max(hi - lo)), axis=1)
    assert outside.any()
    assert fl.extra["steps_clipped_pct"] == pytest.approx(100 * outside.mean())
    viol = np.max(np.maximum(fl.u_cmd - hi, lo - fl.u_cmd))
    assert fl.extra["commanded_violation"] == pytest.approx(viol)
    art.write_flight(path, fl, plan.model)
    np.testing.assert_array_equal(art.read_flight(path).u_cmd, fl.u_cmd)


def test_early_stall_costs_little_and_leaves_no_second_equilibrium(circle):
    """--hold 0.01:12 on the paper's circle: at most 5 mm RMS over the unheld flight and the
    last second within 1 mm of it; the paper's law ends > 100 mm off the plan after it."""
    cfg, plan = circle

    def run(opts, hold):
        ctrl = make_controller("pmpc", plan, cfg, **opts)
        return fly(plan, "0" * 64, cfg, FlyOptions(seed=7, hold=hold), controller=ctrl)

    def err(fl):
        return np.hypot(fl.x_flown[:, 0] - plan.x[:, 0], fl.x_flown[:, 1] - plan.x[:, 1])

    ref, held = run({}, None), run({}, (0.01, 12))
    e_ref, e = err(ref), err(held)
    assert np.sqrt(np.mean(e ** 2)) - np.sqrt(np.mean(e_ref ** 2)) <= 5e-3
    last = slice(-100, None)
    assert np.max(np.linalg.norm(held.x_flown[last, :3] - ref.x_flown[last, :3], axis=1)) <= 1e-3
    paper = run(PAPER_LAW, (0.01, 12))
    assert err(paper)[-1] > 0.1


def test_the_paper_laws_second_fixed_point_no_longer_exists(tmp_path):
    """The stationary hover loop x+ = A_d x + B_d u(x) + G_d v_c on the linear model with the
    constant v_c that the in-flight estimate finds on the simulated vehicle at scale 1.5
    (benchmarks/fixed_points.py; rounded): root finding from near the paper's law's second
    equilibrium (151 mm off, tilted 0.15 rad, found by that script) finds it with that law; with the default
    online law the same search, and the loop itself, end near the path."""
    path = write_config(tmp_path, CONFIGS / "circle.yaml",
                        trajectory={"kind": "step", "dx": 0.0, "hold": 6.0, "lead_in": 0.0, "lead_out": 0.0})
    cfg = load_config(path)
    plan = generate(cfg)
    mdl = plan.model
    Ad, Bd, Gd = discretize(mdl.A, mdl.B, mdl.G, plan.Ts)
    v_c = np.array([0.019, -0.046, 0.004, 8.37, 8.85, 0.066])
    x_bad = np.zeros(12)
    x_bad[[0, 1, 6, 7, 8]] = [0.13, -0.077, 0.152, 0.138, 0.108]
    k = plan.t.size // 2

    def loop_map(opts):
        tr = make_controller("pmpc", plan, cfg, **opts)

        def F(x):
            tr.reset()
            return Ad @ x + Bd @ np.clip(tr.step(k, x).u0, mdl.u_min, mdl.u_max) + Gd @ v_c
        return F

    F_paper, F_new = loop_map(PAPER_LAW), loop_map({})
    sol = scipy.optimize.root(lambda x: F_paper(x) - x, x_bad, method="hybr", options={"xtol": 1e-12})
    assert sol.success and np.hypot(*sol.x[:2]) > 0.1  # the second equilibrium exists
    sol = scipy.optimize.root(lambda x: F_new(x) - x, x_bad, method="hybr", options={"xtol": 1e-12})
    if sol.success and np.max(np.abs(F_new(sol.x) - sol.x)) < 1e-9:
        assert np.hypot(*sol.x[:2]) < 0.02
    x = x_bad.copy()
    for _ in range(500):
        x = F_new(x)
    assert np.hypot(*x[:2]) < 0.02  # the loop leaves that state for the one near the path


def test_learning_earns_its_place_beside_the_offset_free_estimate(tmp_path):
    """configs/circle_wind.yaml (a wind jet across the path and drag; the offset-free estimate
    on): the estimate cannot anticipate the jet, the learned disturbance of trial 1 can. Six
    trials end at 0.39 of the first (README); here the second trial must be below 0.6 of it."""
    from lmpc_cli.stages import run_fly, run_generate, run_learn

    cfg_path = CONFIGS / "circle_wind.yaml"
    rms = []
    prior = None
    for k in (1, 2):
        plan = run_generate(cfg_path, tmp_path / f"plan{k}.h5", disturbance=prior)
        fl = run_fly(tmp_path / f"plan{k}.h5", tmp_path / f"flight{k}.h5", trial=k)
        assert fl.status == "completed" and fl.extra["offset_free"]
        rms.append(tracking_errors(fl, plan)["rms_des_m"])
        if k == 1:
            run_learn(tmp_path / "flight1.h5", tmp_path / "learned1.h5")
            prior = tmp_path / "learned1.h5"
    assert rms[0] > 2e-3  # the jet is felt in trial 1 (2.6 mm RMS in the six-trial run)
    assert rms[1] < 0.6 * rms[0], rms


def test_offset_free_input_is_the_target_plus_u0_inside_the_box(circle):
    """With a target u_s the QP bounds w' by [u_min - u_s - u_ref, u_max - u_s - u_ref]; with
    Gauss-Radau instants (t_1 = 0) the input in force u_s + (I_m kron tau(0))^T eta_u is then
    inside the box itself, and is what is applied, unclipped (a target of either sign)."""
    cfg, plan = circle
    tr = make_controller("pmpc", plan, cfg, offset_free=True)
    m, s_on = plan.model.m, tr.qp.s
    U0 = np.kron(np.eye(m), np.sqrt(2 * plan.lam) * np.ones((1, s_on)))  # I_m kron tau(0)^T
    rng = np.random.default_rng(3)
    span = plan.model.u_max - plan.model.u_min
    for sign in (1.0, -1.0):
        tr.reset()
        u_s = sign * 0.3 * span * rng.uniform(0.5, 1.0, size=m)
        tr.estimator.target = (np.zeros(plan.model.n), u_s)
        tr.estimator.observe = lambda k, x: None  # keep the target fixed for this step
        res = tr.step(100, plan.x[100] + 0.01 * rng.normal(size=plan.model.n))
        raw = U0 @ res.eta_u + u_s
        np.testing.assert_allclose(res.u0_raw, raw, atol=1e-12)
        assert np.all(raw >= plan.model.u_min - 1e-9) and np.all(raw <= plan.model.u_max + 1e-9)
        np.testing.assert_allclose(res.u0, np.clip(raw, plan.model.u_min, plan.model.u_max), atol=1e-12)
        assert np.max(np.abs(res.u0 - raw)) < 1e-9


def test_a_non_finite_state_leaves_the_offset_free_estimate_untouched(circle):
    """A NaN state is refused (RunTimeFailure) before the estimate (34)-like filter sees it:
    the next finite steps give bit for bit what a tracker that never saw the NaN gives (the C
    export, lmpc_step's LMPC_BAD_INPUT, behaves the same way)."""
    from lmpc_cli.errors import RunTimeFailure
    cfg, plan = circle
    a = make_controller("pmpc", plan, cfg, offset_free=True)
    b = make_controller("pmpc", plan, cfg, offset_free=True)
    rng = np.random.default_rng(5)
    xs = plan.x[:30] + 0.02 * rng.normal(size=(30, plan.model.n))
    for k in range(20):
        a.step(k, xs[k])
        b.step(k, xs[k])
    bad = xs[20].copy()
    bad[3] = np.nan
    with pytest.raises(RunTimeFailure, match="not finite"):
        a.step(20, bad)
    assert np.all(np.isfinite(a.estimator.w))
    for k in range(20, 30):
        ra, rb = a.step(k, xs[k]), b.step(k, xs[k])
        np.testing.assert_array_equal(ra.u0, rb.u0)
