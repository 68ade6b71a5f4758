"""GFDG's pure dual step (Goldfarb-Idnani), checked on its path (issue 13, sixth round).

When the bound j that the active-set phase adds is linearly dependent on the working set W and
the equalities (6)-(7), GFDG takes a pure dual step: the primal point stays, the multiplier of
j grows from 0 along the dependency, and the member of W whose multiplier reaches zero first
leaves. The method recovers from a wrong choice by later additions, so the optimum alone does
not show which bound was dropped; these tests stop the iteration budget right after the dual
step and compare with the equality-constrained QP (EQP) of the new working set, everything
computed here from ``qp.Aeq``, ``qp.Hx``, ``qp.hw`` (problem.py), not from gfdg.py:

* the dependency of the bound normals: ``E_j^T + A_eq^T beta + E_W^T c = 0`` (E_i the row of
  the identity that picks w'_i out of z = (eta_x', w')), solved by least squares with a zero
  residual; along it the multipliers ``mu_i = side_i nu_i`` (nu of the EQP, >= 0 when
  sign-correct) of W move as ``mu_i - t rdep_i``, ``rdep_i = -side_i side_j c_i``, and the
  multiplier of j is t; the step length is the Goldfarb-Idnani ratio
  ``t = min mu_i / rdep_i`` over the members with ``rdep_i > 0`` (those that block), and the
  member d where it is reached is dropped;
* the new working set ``(W \\ {d}) + {j}`` with w'_j held at its value before the step
  (wh_j, the EQP's w'_j), solved as an EQP: its multipliers must be sign-correct with j's equal
  to t, and the EQPs of the other choices of d must not be, so the case tells the choices apart.

The problem is the s = 4 stage QP of ``test_gfdg_paths.py`` (2 degrees of freedom: any three
bounds are dependent). With its default box (a grid of states) and with random boxes (3000
draws), every dual step with two blocking members dropped the one that also had the larger
rdep and the smaller mu rdep / h_w^2, so the ratio test was not separated from those rankings.
The cases are therefore built here: a warm dual whose clipping pattern is a chosen pair W of
bounds, a state x0 that gives W's EQP chosen multipliers, and a box at the
other two instants in which the third bound j is violated (so it is added) and the fourth is
not. The path is then: iteration 1, the EQP of W (sign-correct, nothing released); iteration 2,
j, dependent, the dual step. The cost weights are also scaled by c (a power of 2, so that the
scaling is exact in floating point): the minimizer, rdep and the path do not change, the
multipliers and the dual y are multiplied by c.
"""

from __future__ import annotations

import numpy as np
import pytest

from lmpc_cli import problem
from tests.test_gfdg_paths import PATHS, _dependent_counter, _eqp, _feasible, _qp, _solver, _w

#: the weights of ``_qp`` (Q = diag(5, 1), R = 0.3), scaled by these powers of 2: 2^-30 makes
#: every multiplier far below 1; 2^44 (1.8e13) makes 1e-14 |mu| 0.73 for the non-blocking
#: member of the third case (|rdep| = 0.042) and at most 0.13 for the blocking members (rdep
#: >= 0.107 with 1e-14 |mu| <= 0.047, and 0.73 with 0.13), so that a threshold of 1e-14 |mu| on
#: rdep would change the blocking set there
SCALES = [2.0 ** -30, 1.0, 2.0 ** 44]

#: (W, sides of W, j, side of j, ratios): W at its bounds (side +1 upper, -1 lower), j the
#: third bound, added at the given side; the multipliers of W are mu_i = |rdep_i| ratios_i.
#: Both members of the first W block (rdep = 0.107, 0.233): their ratios mu_i / rdep_i stand
#: as 1 : 1.15, so bound 0 is dropped although its rdep is the smaller and its mu rdep / h_w^2
#: the larger (h_w = 0.042, 0.102), or as 1 : 1 / 1.15, so bound 1 is. In the second W, bound 1
#: does not block (rdep = -0.042) and has the larger multiplier, bound 2 blocks (rdep = 0.727)
CASES = {"two_blocking_drop_first": ([0, 1], [1.0, 1.0], 2, -1.0, (1.0, 1.15)),
         "two_blocking_drop_second": ([0, 1], [1.0, 1.0], 2, -1.0, (1.0, 1 / 1.15)),
         "one_blocking": ([1, 2], [1.0, -1.0], 3, 1.0, (100.0, 1.0))}

#: the active-set threshold of gfdg (1e-3 tol, tol = 1e-6), for the replay's choice of j
TOL_W = 1e-9


def _scaled_qp(scale):
    return _qp(Q=(5.0 * scale, 1.0 * scale), R=0.3 * scale)


def _normals(qp, idx):
    """The rows E_i of the identity that pick w'_i out of z = (eta_x', w')."""
    E = np.zeros((len(idx), qp.Aeq.shape[1]))
    E[np.arange(len(idx)), qp.n * qp.s + np.asarray(idx, int)] = 1.0
    return E


def _dependency(qp, W, j):
    """(beta, c) with E_j^T + A_eq^T beta + E_W^T c = 0, by least squares; the residual must be
    zero (j linearly dependent on W and (6)-(7)) and W alone independent."""
    M = np.vstack((qp.Aeq, _normals(qp, W))).T
    assert np.linalg.matrix_rank(M) == M.shape[1]
    sol, *_ = np.linalg.lstsq(M, -_normals(qp, [j])[0], rcond=None)
    assert np.max(np.abs(M @ sol + _normals(qp, [j])[0])) <= 1e-12
    return sol[:qp.Aeq.shape[0]], sol[qp.Aeq.shape[0]:]


def _values(d, W, sides):
    return np.array([d.ub[i] if sd > 0 else d.lb[i] for i, sd in zip(W, sides)])


def _multipliers(qp, d, W, sides):
    return np.asarray(sides) * _eqp(qp, d, W, _values(d, W, sides))[3]


def _rdep(qp, W, sides, j, side_j):
    return -np.asarray(sides) * side_j * _dependency(qp, W, j)[1]


def _case(qp, W, sides, j, side_j, ratios):
    """Stage data where W's EQP has the multipliers mu = |rdep| ratios (so the ratios
    mu_i / rdep_i of the blocking members are those given) and bound j is violated by a tenth
    of its box at the given side: the multipliers are affine in x0 (b is linear in x0, the
    values of W are the default bounds), solved for x0; the box at j is moved to 0.25 beyond
    w'_j, the fourth instant's box centred on its w' (2.5 wide, the default width)."""
    zero = problem.stage_data(qp, np.zeros(2))
    m0 = _multipliers(qp, zero, W, sides)
    N = np.column_stack([_multipliers(qp, problem.stage_data(qp, e), W, sides) - m0
                         for e in np.eye(2)])
    mu = np.abs(_rdep(qp, W, sides, j, side_j)) * np.asarray(ratios)
    d = problem.stage_data(qp, np.linalg.solve(N, mu - m0))
    w = _eqp(qp, d, W, _values(d, W, sides))[1]
    lb, ub = d.lb.copy(), d.ub.copy()
    width = d.ub[j] - d.lb[j]
    if side_j > 0:
        ub[j] = w[j] - 0.1 * width
        lb[j] = ub[j] - width
    else:
        lb[j] = w[j] + 0.1 * width
        ub[j] = lb[j] + width
    (k,) = set(range(4)) - set(W) - {j}
    lb[k], ub[k] = w[k] - 0.5 * width, w[k] + 0.5 * width
    return problem.StageData(d.b_dyn, d.b_0, lb, ub, d.eta_x_ref, d.eta_u_ref)


def _warm_dual(qp, d, W, sides):
    """A dual y whose clipping pattern is W at the given sides: A_w^T y = -h_w wh with wh half a
    box beyond the bound on W and at the box centre elsewhere (A_w^T has full row rank)."""
    nx = qp.n * qp.s
    span = d.ub - d.lb
    wh = 0.5 * (d.lb + d.ub)
    for i, sd in zip(W, sides):
        wh[i] = d.ub[i] + 0.5 * span[i] if sd > 0 else d.lb[i] - 0.5 * span[i]
    y, *_ = np.linalg.lstsq(qp.Aeq[:, nx:].T, -qp.hw * wh, rcond=None)
    wh_y = -(qp.Aeq[:, nx:].T @ y) / qp.hw
    assert np.array_equal(np.flatnonzero(wh_y >= d.ub), [i for i, sd in zip(W, sides) if sd > 0])
    assert np.array_equal(np.flatnonzero(wh_y <= d.lb), [i for i, sd in zip(W, sides) if sd < 0])
    return y


def _path(qp, d, W, sides):
    """The active-set path from the warm set W, replayed by EQPs: iteration 1 solves W's EQP
    (multipliers sign-correct: nothing is released); iteration 2 adds the most violated free
    bound j, which is dependent, and takes the dual step. Returns the EQP before the step, j,
    its side, the new working set with its values, the step length t and the EQPs of the
    other choices of the dropped bound."""
    v = _values(d, W, sides)
    before = _eqp(qp, d, W, v)
    mu = np.asarray(sides) * before[3]
    assert np.all(mu > 0)
    w = before[1]
    viol = np.maximum(w - d.ub, d.lb - w) / (d.ub - d.lb)
    viol[W] = -np.inf
    j = int(np.argmax(viol))
    assert viol[j] > TOL_W
    side_j = 1.0 if w[j] > d.ub[j] else -1.0
    rdep = _rdep(qp, W, sides, j, side_j)
    blocks = rdep > 0
    assert blocks.any()                          # else (28) has no solution (a certificate)
    ratios = np.where(blocks, mu / np.where(blocks, rdep, 1.0), np.inf)
    drop = int(np.argmin(ratios))
    t = ratios[drop]
    eqps = {}
    for a in range(len(W)):
        keep = [i for b, i in enumerate(W) if b != a]
        W2, v2 = keep + [j], np.r_[v[np.arange(len(W)) != a], w[j]]
        sides2 = np.r_[np.asarray(sides)[np.arange(len(W)) != a], side_j]
        eqps[W[a]] = (W2, v2, sides2, _eqp(qp, d, W2, v2))
    return before, j, side_j, W[drop], t, eqps


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("scale", SCALES, ids=["c2^-30", "c1", "c2^44"])
@pytest.mark.parametrize("case", list(CASES))
def test_budget_cut_after_a_dual_step_gives_the_eqp_of_the_exchanged_set(monkeypatch, path, scale, case):
    """Warm start at W (the case's pair of bounds), budget 1 and budget 2. Budget 1: the EQP of
    W (its dual, eta_x'), no dependent bound met. Budget 2: exactly one dependent bound met and
    the EQP of (W \\ {d}) + {j} with w'_j at wh_j, d the Goldfarb-Idnani ratio's member (all
    computed here on the unscaled problem: the dual is c times it, eta_x' the same). The
    primal point does not move in a dual step: eta_x' is that of W's EQP. Checked on the
    mathematics first: the EQP of the new set has sign-correct multipliers, j's equal to the
    step length t; the EQP of the other choice of d has a negative one and a dual that differs
    by more than 1e-3 of |y|."""
    W, sides, j_case, side_j_case, ratios = CASES[case]
    qp1 = _qp()
    d = _case(qp1, W, sides, j_case, side_j_case, ratios)
    before, j, side_j, dropped, t, eqps = _path(qp1, d, W, sides)
    assert (j, side_j) == (j_case, side_j_case)
    ex0, _, y0, _ = before
    W2, v2, sides2, (ex, w, y, nu) = eqps[dropped]
    mu2 = sides2 * nu
    assert np.all(mu2 >= -1e-12 * np.abs(mu2).max())
    np.testing.assert_allclose(mu2[-1], t, rtol=1e-9)
    np.testing.assert_allclose(ex, ex0, atol=1e-10 * max(1.0, np.abs(ex0).max()))
    for other, (_, _, sides_o, (_, _, y_o, nu_o)) in eqps.items():
        if other != dropped:
            assert np.min(sides_o * nu_o) < -1e-3 * np.abs(nu_o).max()
            assert np.max(np.abs(y_o - y)) > 1e-3 * np.abs(y).max()

    qp = _scaled_qp(scale)
    y_warm = _warm_dual(qp, d, W, sides)
    events = _dependent_counter(monkeypatch, path)
    for budget, (ex_b, y_b, n_dep) in ((1, (ex0, y0, 0)), (2, (ex, y, 1))):
        s = _solver(monkeypatch, qp, path, max_iter=budget)
        n0 = None if events is None else len(events)
        r = s.solve(d, warm=y_warm)
        assert r.status == "max_iter" and r.iterations == budget
        if events is not None:
            assert len(events) - n0 == n_dep
        np.testing.assert_allclose(r.dual, scale * y_b, atol=1e-9 * scale * np.abs(y_b).max())
        np.testing.assert_allclose(r.eta_x - d.eta_x_ref, ex_b, atol=1e-9 * max(1.0, np.abs(ex_b).max()))


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("scale", [2.0 ** -30, 2.0 ** 47, 2.0 ** 50, 2.0 ** 60])
def test_scaled_weights_do_not_make_a_feasible_problem_infeasible(monkeypatch, path, scale):
    """The first case's data, cold, with the weights scaled by a power of 2 (exact in floating
    point): the box and (6)-(7) do not involve Q and R, so the LP still finds a point, and the
    minimizer is that of the unscaled problem. The cold path (replayed by EQPs as in ``_path``:
    two full additions, then bound 2 dependent at iteration 4) meets the first case's dual step,
    W's multipliers (0.107, 0.268) times the scale. Found in the sixth round (docs/testing.md,
    finding 7): the blocking test was rdep > 1e-14 (1 + |mu|), the unit-free rdep against
    multipliers in cost units; from 2^47 on (thresholds 0.15 and 0.38 against rdep 0.107 and
    0.233) no member blocked and both kernels certified "infeasible". The threshold is now a
    unit-free 1e-14."""
    W, sides, j, side_j, ratios = CASES["two_blocking_drop_first"]
    qp1 = _qp()
    d = _case(qp1, W, sides, j, side_j, ratios)
    r1 = _solver(monkeypatch, qp1, path).solve(d)
    assert r1.status == "optimal" and _feasible(qp1, d)
    r = _solver(monkeypatch, _scaled_qp(scale), path).solve(d)
    assert r.status == "optimal"
    np.testing.assert_allclose(_w(qp1, r, d), _w(qp1, r1, d), atol=1e-9)
