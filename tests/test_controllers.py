"""The controller and solver registries (lmpc_cli.controllers, lmpc_cli.solvers).

Adding a controller or a solver is one module plus one registry line: here a toy controller
(feed-forward of the plan's input) and a toy solver (the equality-constrained KKT system of
(28)/(41), bounds ignored) are registered at run time and used by the flight loop and the
parametrized MPC exactly as the shipped ones are.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lmpc_cli import controllers, fly, solvers
from lmpc_cli.controllers.common import StepResult
from lmpc_cli.errors import ConfigError
from lmpc_cli.generate import generate
from lmpc_cli.problem import SolveResult
from lmpc_cli.solvers import gfdg
from lmpc_cli.solvers.gfdg import GFDGSolver
from lmpc_cli.track import Tracker
from tests.helpers import circle_variant


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    cfg = circle_variant(tmp_path_factory.mktemp("controllers"), period=1.0, lead_in=0.3, lead_out=0.3)
    return cfg, generate(cfg)


# ----------------------------------------------------------------------------- a toy controller


class FeedForward:
    """u = clip(u_ref[k]): the plan's input, no feedback (the toy of the registry test)."""

    solver_name = "none"

    def __init__(self, plan, scale: float = 1.0):
        self.x_ref, self.u_ref = plan.x, plan.u
        self.u_min, self.u_max = plan.model.u_min, plan.model.u_max
        self.scale = scale

    def step(self, k, x0):
        raw = self.scale * self.u_ref[min(k, len(self.u_ref) - 1)]
        return StepResult("law", np.clip(raw, self.u_min, self.u_max), 0, raw)

    def reset(self):
        pass

    def decision_variables(self):
        return {"variables": 0, "equalities": 0, "inequalities": 0}


def make_feedforward(plan, cfg, solver=None, **opts):
    """Feed-forward of the plan's input.

    The toy controller of tests/test_controllers.py (no feedback).
    """
    return FeedForward(plan, **opts)


def test_registry_names_and_errors(short):
    cfg, plan = short
    assert controllers.NAMES == tuple(controllers.CONTROLLERS) == ("pmpc", "dmpc", "dmpc-osqp", "lqr")
    assert fly.CONTROLLERS == controllers.NAMES
    for bad in ("mpc", None, ["pmpc"]):
        with pytest.raises(ConfigError, match=r"^--controller: expected one of pmpc, dmpc, dmpc-osqp, lqr, got "):
            controllers.make(bad, plan, cfg)
    with pytest.raises(ConfigError, match=r"^--controller: expected one of pmpc, dmpc, dmpc-osqp, lqr, got 'x'$"):
        fly.make_controller("x", plan, cfg)
    for name in ("pmpc", "dmpc-osqp", "lqr"):
        c = controllers.make(name, plan, cfg)
        assert isinstance(c, controllers.Controller), name
        assert set(controllers.decision_variables(c)) == {"variables", "equalities", "inequalities"}
    assert [controllers.summary(n) for n in controllers.NAMES] == [
        "The parametrized MPC (28)/(41)", "Discrete finite-horizon MPC, cvxpy/OSQP", "The same QP, OSQP directly",
        "Clipped LQR"]
    pm = controllers.make("pmpc", plan, cfg)
    assert isinstance(pm, Tracker) and pm.solver_name == cfg.controller.solver
    assert controllers.make("pmpc", plan, cfg, solver="cvxpy").solver_name == "cvxpy"
    assert controllers.make("pmpc", plan, cfg, s=7).s == 7  # opts reach the constructor
    with pytest.raises(ConfigError, match="unknown controller type"):
        controllers.decision_variables(object())


def test_a_controller_registered_at_run_time_flies(short, monkeypatch):
    cfg, plan = short
    monkeypatch.setitem(controllers.CONTROLLERS, "feedforward", make_feedforward)
    c = controllers.make("feedforward", plan, cfg, scale=1.0)
    assert controllers.summary("feedforward") == "Feed-forward of the plan's input"
    assert isinstance(c, controllers.Controller)
    fl = fly.fly(plan, "0" * 64, cfg, fly.FlyOptions(plant="linear", controller="feedforward", ideal=True))
    assert fl.status == "completed" and fl.controller == "feedforward" and fl.solver == "none"
    np.testing.assert_array_equal(fl.u, np.clip(plan.u, plan.model.u_min, plan.model.u_max))


# ----------------------------------------------------------------------------- a toy solver


class EqualityKKT:
    """(28)/(41) in the w-form without the bounds (8): one dense KKT solve; ``optimal`` only
    when the minimizer happens to respect the sampled box (else ``max_iter``, w clipped)."""

    name = "kkt"

    def __init__(self, qp, tol: float = 1e-6, max_iter: int = 1):
        self.qp, self.tol = qp, float(tol)
        nz, ne = qp.Aeq.shape[1], qp.Aeq.shape[0]
        nx = qp.n * qp.s
        H = np.zeros((nz, nz))
        H[:nx, :nx] = qp.Hx
        H[nx:, nx:] = np.diag(qp.hw)
        self.K = np.block([[H, qp.Aeq.T], [qp.Aeq, np.zeros((ne, ne))]])
        self.nx, self.nz = nx, nz

    def solve(self, data, warm=None):
        qp = self.qp
        b = np.concatenate([data.b_dyn, data.b_0])
        z = np.linalg.solve(self.K, np.concatenate([np.zeros(self.nz), b]))[:self.nz]
        w = z[self.nx:]
        inside = bool(np.all(w >= data.lb - self.tol) and np.all(w <= data.ub + self.tol))
        w = np.clip(w, data.lb, data.ub)
        eta_u = qp.Finv @ w + data.eta_u_ref
        u0 = np.clip(qp.U0 @ eta_u, qp.u_min, qp.u_max)
        res = float(np.max(np.abs(qp.Aeq @ np.concatenate([z[:self.nx], w]) - b)))
        return SolveResult("optimal" if inside else "max_iter", z[:self.nx] + data.eta_x_ref, eta_u, u0, 1,
                           res, None)

    def shift_warm(self, dual, dt):
        return None


def test_a_solver_registered_at_run_time_serves_the_tracker(short, monkeypatch):
    cfg, plan = short
    assert solvers.SOLVERS == tuple(solvers.REGISTRY) == ("gfdg", "cvxpy", "daqp")
    monkeypatch.setitem(solvers.REGISTRY, "kkt", EqualityKKT)
    kkt = controllers.make("pmpc", plan, cfg, solver="kkt")
    ref = controllers.make("pmpc", plan, cfg, solver="gfdg")
    assert isinstance(kkt.solver, EqualityKKT) and isinstance(kkt.solver, solvers.Solver)
    assert isinstance(ref.solver, solvers.Solver)
    n_free = 0
    for k in range(0, plan.t.size, 7):
        x0 = plan.x[k] + 1e-3 * np.cos(np.arange(plan.model.n) + k)
        a, b = kkt.step(k, x0), ref.step(k, x0)
        if a.status == "optimal":  # no bound active: the same point as GFDG's
            n_free += 1
            assert b.status == "optimal"
            np.testing.assert_allclose(a.eta_u, b.eta_u, atol=1e-6 * max(1.0, np.max(np.abs(b.eta_u))))
            np.testing.assert_allclose(a.u0, b.u0, atol=1e-6)
    assert n_free >= 3
    with pytest.raises(ConfigError, match="^solver: unknown name 'nope'; choose one of gfdg, cvxpy, daqp, kkt$"):
        solvers.make_solver("nope", kkt.qp)


def test_gfdg_compiles_for_its_own_types_only(short):
    """The compiled kernel is called with one argument type (converted otherwise): odd inputs
    neither compile a new specialization nor change the numbers; nothing is disabled."""
    cfg, plan = short
    tr = controllers.make("pmpc", plan, cfg)
    s = tr.solver
    if s.backend != "numba":  # pragma: no cover - numba missing
        pytest.skip("numba not installed")
    n_sig = len(gfdg._solve_compiled.signatures)
    d = tr.data(3, plan.x[3] + 0.01)
    r0 = s.solve(d)
    odd = dataclasses.replace(d, b_0=np.repeat(d.b_0, 2)[::2], lb=np.asfortranarray(d.lb[:, None])[:, 0],
                              ub=d.ub.astype(">f8"))
    odd.ub.flags.writeable = False
    r1 = s.solve(odd, warm=None)
    assert len(gfdg._solve_compiled.signatures) == n_sig
    assert r1.status == r0.status
    np.testing.assert_array_equal(r1.eta_u, r0.eta_u)
    np.testing.assert_array_equal(r1.u0, r0.u0)
    other = GFDGSolver(s.qp, tol=1e-9)  # a second solver of other options: its own warm-up, same types
    assert len(gfdg._solve_compiled.signatures) == n_sig
    assert other.solve(d).status == "optimal"
