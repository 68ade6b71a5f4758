"""GFDG's loop kernel (``gfdg._solve_loops`` and its helpers) run as plain Python, against the
numpy kernel (issue 13, mutation testing).

The compiled path is ``numba.njit(_solve_loops)``; numba cannot compile mutmut's trampolines,
so under mutation testing (numba hidden) the loop kernel would never run. Here the solver's
compiled entry point is replaced by the Python source of the kernel (helpers included, their
``py_func`` when numba is present), on a small problem where pure-Python loops are fast, and
every result is compared with the numpy kernel's: cold, warm, with active bounds, and the
refusals (non-finite data, wrong shapes).
"""

from __future__ import annotations

import numpy as np
import pytest

from lmpc_cli import problem
from lmpc_cli.errors import ConfigError, RunTimeFailure
from lmpc_cli.models import LinearModel
from lmpc_cli.solvers import gfdg
from tests.helpers import loop_kernel_as_python, two_state_model


@pytest.fixture
def solvers(monkeypatch):
    qp = problem.build(two_state_model(), problem.make_basis(4, 3.0), np.diag([5.0, 1.0]), [[0.3]])
    ref = gfdg.GFDGSolver(qp, backend="numpy")
    loops = loop_kernel_as_python(monkeypatch, gfdg.GFDGSolver(qp, backend="numpy"))
    return qp, ref, loops


def _data(qp, x0, rng=None):
    exr = eur = None
    if rng is not None:
        eur = 0.3 * rng.standard_normal(qp.m * qp.s)
        exr = -np.linalg.solve(qp.A_x, qp.B_u @ eur)
    ev = None if rng is None else 0.05 * rng.standard_normal(qp.G_v.shape[1])  # b_dyn != 0
    return problem.stage_data(qp, np.asarray(x0, float), eta_x_ref=exr, eta_u_ref=eur, eta_v=ev)


def _same(a, b, qp, optimal=True):
    assert a.status == b.status
    assert a.status == "optimal" or not optimal
    np.testing.assert_allclose(a.eta_u, b.eta_u, atol=1e-7)
    np.testing.assert_allclose(a.eta_x, b.eta_x, atol=1e-7)
    np.testing.assert_allclose(a.u0, b.u0, atol=1e-8)
    np.testing.assert_allclose(a.dual, b.dual, atol=1e-6 * max(1.0, np.max(np.abs(b.dual))))
    np.testing.assert_allclose(a.residual, b.residual, rtol=1e-6, atol=1e-12)
    assert a.iterations == b.iterations
    np.testing.assert_allclose(a.u0, np.clip(qp.U0 @ a.eta_u, qp.u_min, qp.u_max), atol=1e-12)


def test_loop_kernel_matches_the_numpy_kernel(solvers):
    qp, ref, loops = solvers
    rng = np.random.default_rng(0)
    n_active = n_opt = 0
    states = [[0.0, 0.0], [0.2, -0.1], [1.5, 0.0], [-2.0, 3.0], [4.0, -4.0]]
    for x0 in states:
        for r in (None, rng):
            d = _data(qp, x0, r)
            a, b = loops.solve(d), ref.solve(d)
            _same(a, b, qp, optimal=False)
            if a.status != "optimal":
                continue
            n_opt += 1
            w = qp.F @ (a.eta_u - d.eta_u_ref)
            n_active += int(np.any(np.isclose(w, d.lb, atol=1e-7) | np.isclose(w, d.ub, atol=1e-7)))
            # warm from the other's dual: same solution
            a2, b2 = loops.solve(d, warm=b.dual), ref.solve(d, warm=b.dual)
            _same(a2, b2, qp)
            assert a2.iterations <= a.iterations
    assert n_opt >= 6 and n_active >= 2  # the box binds in some of these


def test_loop_kernel_closed_loop_warm_iterations(solvers):
    qp, ref, loops = solvers
    warm_a = warm_b = None
    x = np.array([0.3, -0.2])
    import scipy.linalg

    Ad = scipy.linalg.expm(qp.model.A * 0.01)
    for _ in range(15):
        d = _data(qp, x)
        a, b = loops.solve(d, warm=warm_a), ref.solve(d, warm=warm_b)
        _same(a, b, qp)
        assert a.iterations == b.iterations
        warm_a, warm_b = loops.shift_warm(a.dual, 0.01), ref.shift_warm(b.dual, 0.01)
        x = Ad @ x + 0.01 * qp.model.B[:, 0] * a.u0[0]


def test_loop_kernel_refusals(solvers):
    qp, ref, loops = solvers
    d = _data(qp, [0.1, 0.0])
    bad = problem.StageData(d.b_dyn.copy(), d.b_0.copy(), d.lb.copy(), d.ub.copy(), d.eta_x_ref, d.eta_u_ref)
    bad.b_0[0] = np.nan
    with pytest.raises(RunTimeFailure):
        loops.solve(bad)
    short = problem.StageData(d.b_dyn[:-1], d.b_0, d.lb, d.ub, d.eta_x_ref, d.eta_u_ref)
    with pytest.raises(ConfigError, match="do not match"):
        loops.solve(short)
    with pytest.raises(ConfigError, match="warm start of shape"):
        loops.solve(d, warm=np.zeros(3))


@pytest.mark.parametrize("Q", [np.diag([5.0, 1.0]), np.array([[5.0, 1.5], [1.5, 1.0]])])
@pytest.mark.parametrize("max_iter", [1, 2, 2000])
def test_loop_kernel_reports_its_own_residual_gap_and_cost(solvers, Q, max_iter):
    """The kernel's (res, gap, f, bnorm) are those of the point it returns, recomputed here."""
    qp = problem.build(two_state_model(), problem.make_basis(4, 3.0), Q, [[0.3]])
    s = gfdg.GFDGSolver(qp, backend="numpy", max_iter=max_iter)
    assert s._hx_is_diag == (Q[0, 1] == 0)
    loops = getattr(gfdg._solve_loops, "py_func", gfdg._solve_loops)
    for x0, seed in (([0.2, -0.1], None), ([1.5, 0.0], 1), ([-0.5, 0.5], 2), ([-0.8, 1.0], None)):
        d = _data(qp, x0, None if seed is None else np.random.default_rng(seed))
        y0 = np.zeros(qp.n * qp.s + qp.n)
        code, it, res, gap, f, bnorm, eta_x, eta_u, u0, y = loops(
            np.array(d.b_dyn), np.array(d.b_0), np.array(d.lb), np.array(d.ub), np.array(d.eta_x_ref),
            np.array(d.eta_u_ref), y0, False, *s._kernel_args())
        b = np.concatenate([d.b_dyn, d.b_0])
        ex = eta_x - d.eta_x_ref
        w = qp.F @ (eta_u - d.eta_u_ref)
        g = qp.Aeq @ np.concatenate([ex, w]) - b
        scale = max(1.0, np.max(np.abs(b)))
        assert bnorm == pytest.approx(scale, rel=1e-15)
        assert res == pytest.approx(np.max(np.abs(g)), rel=1e-6, abs=1e-13 * scale)
        assert gap == pytest.approx(abs(y @ g), rel=1e-6, abs=1e-13 * scale * max(1.0, np.max(np.abs(y))))
        assert f == pytest.approx(0.5 * (ex @ qp.Hx @ ex + qp.hw @ (w * w)), rel=1e-9)
        assert f > 1e-3
        np.testing.assert_allclose(u0, np.clip(qp.U0 @ eta_u, qp.u_min, qp.u_max), atol=1e-12)
        ok = res <= s.tol * scale and gap <= s.tol * max(1.0, f)
        assert (code == gfdg._OPTIMAL) == ok
        assert it >= 1 and (it <= max_iter + 4 * qp.m * qp.s + 2)


def _loops_solver(qp, **opts):
    s = gfdg.GFDGSolver(qp, backend="numpy", **opts)
    s._cargs = s._kernel_args()
    return s


@pytest.mark.parametrize("restart", [True, False])
def test_loop_kernel_gradient_phase_alone(solvers, restart):
    """max_active_set=0: the GFDG iterations (momentum, restart) without the active-set finish,
    in both kernels: the same iterates, hence the same iteration counts and points."""
    qp = solvers[0]
    ref = gfdg.GFDGSolver(qp, backend="numpy", max_active_set=0, max_iter=20000, restart=restart)
    loops = _loops_solver(qp, max_active_set=0, max_iter=20000, restart=restart)
    rng = np.random.default_rng(4)
    most = 0
    for x0 in ([0.2, -0.1], [1.0, 0.0], [1.5, 0.0], [-0.5, 0.5]):
        d = _data(qp, x0, rng)
        a, b = loops.solve(d), ref.solve(d)
        _same(a, b, qp, optimal=False)
        most = max(most, a.iterations)
        cut = _loops_solver(qp, max_active_set=0, max_iter=3, restart=restart)
        c, e = cut.solve(d), gfdg.GFDGSolver(qp, backend="numpy", max_active_set=0, max_iter=3,
                                            restart=restart).solve(d)
        assert c.status == e.status
        np.testing.assert_allclose(c.eta_u, e.eta_u, atol=1e-9)
        np.testing.assert_allclose(c.dual, e.dual, atol=1e-9 * max(1.0, np.max(np.abs(e.dual))))
    assert most > 20  # some of these need many gradient steps (active bounds)


# ---------------------------------------------------------------------------------------------
# the loop kernel's helpers one by one, against numpy/scipy written out here (issue 13, round 3)


def _py(name):
    f = getattr(gfdg, name)
    return getattr(f, "py_func", f)


def test_mvT_is_the_transposed_product():
    rng = np.random.default_rng(1)
    AT = rng.standard_normal((5, 3))
    x = np.array([0.7, 0.0, 1.0, -2.0, 0.0])   # zeros are skipped; 1.0 is not
    out = np.full(3, 99.0)                      # overwritten, not accumulated
    _py("_mvT")(AT, x, out)
    np.testing.assert_allclose(out, AT.T @ x, rtol=1e-15, atol=1e-15)
    out2 = np.full(5, -3.0)
    _py("_mvT")(AT.T.copy(), np.array([1.0, 0.0, -0.5]), out2)
    np.testing.assert_allclose(out2, AT @ np.array([1.0, 0.0, -0.5]), rtol=1e-15, atol=1e-15)


def _spd_case(nw=6, seed=2):
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((nw, nw))
    G = B @ B.T
    hw = np.diag(G) + 1.0 + rng.random(nw)     # S = diag(hw) - G_WW is not PD in general...
    S = 0.5 * np.eye(nw) + rng.standard_normal((nw, nw)) * 0.1
    S = S @ S.T + np.eye(nw)                   # ...so build G from a PD S: G = diag(hw) - S
    G = np.diag(hw) - S
    return G, hw, S


def test_chol_rows_full_partial_and_dependent():
    G, hw, S = _spd_case()
    W = np.array([4, 1, 5, 0, 2, 3])
    k = 4
    SW = S[np.ix_(W[:k], W[:k])]
    L = np.linalg.cholesky(SW)
    Lc = np.full((6, 6), np.nan)
    assert _py("_chol_rows")(Lc, 0, k, G, hw, W) == k
    np.testing.assert_allclose(np.tril(Lc[:k, :k]), L, rtol=1e-12, atol=1e-14)
    Lc2 = np.full((6, 6), np.nan)                          # rows 0..1, then 2..3 appended
    assert _py("_chol_rows")(Lc2, 0, 2, G, hw, W) == 2
    assert _py("_chol_rows")(Lc2, 2, k, G, hw, W) == k
    np.testing.assert_allclose(np.tril(Lc2[:k, :k]), L, rtol=1e-12, atol=1e-14)
    # a singular S: row W[2] a combination of rows W[0], W[1] -> the factor stops at row 2
    rng = np.random.default_rng(3)
    V = rng.standard_normal((6, 6))
    V[W[2]] = 0.6 * V[W[0]] - 1.3 * V[W[1]]
    Sd = V @ V.T
    hwd = np.diag(Sd) + 2.0
    Gd = np.diag(hwd) - Sd
    Lc3 = np.full((6, 6), np.nan)
    assert _py("_chol_rows")(Lc3, 0, k, Gd, hwd, W) == 2
    # a pivot exactly at the threshold _PIVOT_TOL h_i is dependent too (h = 1e10: exact floats)
    hw1 = np.array([2.0, 1e10])
    d = gfdg._PIVOT_TOL * hw1[1]
    assert d == 1.0
    G1 = np.diag(hw1) - np.diag([1.0, d])
    assert _py("_chol_rows")(np.zeros((2, 2)), 0, 2, G1, hw1, np.array([0, 1])) == 1
    G1 = np.diag(hw1) - np.diag([1.0, 2 * d])
    Lc4 = np.zeros((2, 2))
    assert _py("_chol_rows")(Lc4, 0, 2, G1, hw1, np.array([0, 1])) == 2
    np.testing.assert_allclose(np.diag(Lc4), np.sqrt([1.0, 2 * d]), rtol=1e-12)


def test_triangular_solves():
    import scipy.linalg

    rng = np.random.default_rng(5)
    n, k = 6, 4
    Lc = np.tril(rng.standard_normal((n, n))) + 3.0 * np.eye(n)
    Lc[np.triu_indices(n, 1)] = np.nan          # only the lower triangle is read
    L = np.tril(np.nan_to_num(Lc))[:k, :k]
    z = rng.standard_normal(n)
    x = np.full(n, 7.0)
    _py("_back_solve_inplace")(Lc, k, z, x)
    np.testing.assert_allclose(x[:k], scipy.linalg.solve_triangular(L.T, z[:k], lower=False), rtol=1e-12)
    assert np.all(x[k:] == 7.0)
    x = np.full(n, 7.0)
    _py("_cho_solve_inplace")(Lc, k, z, x)
    np.testing.assert_allclose(x[:k], np.linalg.solve(L @ L.T, z[:k]), rtol=1e-12)
    assert np.all(x[k:] == 7.0)


def test_u_of_q_and_eqp_loops():
    G, hw, S = _spd_case(seed=6)
    rng = np.random.default_rng(7)
    nw = 6
    e = rng.standard_normal(nw)
    val = rng.standard_normal(nw)
    W = np.array([3, 0, 5, 1, 2, 4])
    k = 3
    qW = rng.standard_normal(nw)
    u = np.full(nw, 5.0)
    _py("_u_of_q")(G, e, W, k, qW, u)
    np.testing.assert_allclose(u, G[:, W[:k]] @ qW[:k] - e, rtol=1e-12, atol=1e-14)
    Lc, r, qW, u = np.zeros((nw, nw)), np.zeros(nw), np.zeros(nw), np.zeros(nw)
    assert _py("_eqp_loops")(G, hw, e, W, k, val, Lc, r, qW, u) is True
    SW = S[np.ix_(W[:k], W[:k])]
    want_r = hw[W[:k]] * val[W[:k]] - e[W[:k]]
    np.testing.assert_allclose(r[:k], want_r, rtol=1e-12)
    np.testing.assert_allclose(qW[:k], np.linalg.solve(SW, want_r), rtol=1e-10)
    np.testing.assert_allclose(u, G[:, W[:k]] @ qW[:k] - e, rtol=1e-10, atol=1e-12)
    # on W: -u_i / h_i = val_i - q_i (S q = h val - e)
    np.testing.assert_allclose(-u[W[:k]] / hw[W[:k]], val[W[:k]] - qW[:k], rtol=1e-10, atol=1e-12)
    Gd = G.copy()
    Gd[W[1], W[1]] = hw[W[1]]                   # S_ii = 0 with S_i,others... make row dependent
    Gd[W[1], :] = Gd[:, W[1]] = 0.0
    Gd[W[1], W[1]] = hw[W[1]]
    assert _py("_eqp_loops")(Gd, hw, e, W, k, val, Lc, r, qW, u) is False


def test_recon_and_check():
    rng = np.random.default_rng(8)
    nx, nw, ny = 5, 3, 7
    XqT, XbT = rng.standard_normal((nw, nx)), rng.standard_normal((ny, nx))
    P, Linv = rng.standard_normal((ny, nw)), rng.standard_normal((ny, ny))
    b = rng.standard_normal(ny)
    q = np.array([1.0, 0.0, -0.4])
    eta_x, y = np.full(nx, 9.0), np.full(ny, 9.0)
    _py("_recon")(b, q, XqT, XbT, P, Linv, eta_x, y)
    np.testing.assert_allclose(eta_x, XqT.T @ q + XbT.T @ b, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(y, P @ q - Linv.T @ b, rtol=1e-12, atol=1e-14)
    AeqT = rng.standard_normal((nx + nw, ny))
    hw = 1.0 + rng.random(nw)
    w = rng.standard_normal(nw)
    Hd = np.diag(1.0 + rng.random(nx))
    B = rng.standard_normal((nx, nx))
    Hf = B @ B.T + np.eye(nx)
    for H, diag in ((Hd, True), (Hf, False)):
        z, g = np.full(nx + nw, 3.0), np.full(ny, 3.0)
        res, gap, f = _py("_check")(eta_x, w, y, b, AeqT, H, np.diag(H).copy(), diag, hw, z, g)
        want_g = AeqT.T @ np.concatenate([eta_x, w]) - b
        np.testing.assert_allclose(z, np.concatenate([eta_x, w]), rtol=0, atol=0)
        np.testing.assert_allclose(g, want_g, rtol=1e-12, atol=1e-13)
        assert res == pytest.approx(np.max(np.abs(want_g)), rel=1e-12)
        assert gap == pytest.approx(abs(y @ want_g), rel=1e-12)
        assert f == pytest.approx(0.5 * (eta_x @ H @ eta_x + hw @ (w * w)), rel=1e-12)
    # |gap|: a negative y^T g is reported positive
    res, gap, f = _py("_check")(eta_x, w, -y, b, AeqT, Hd, np.diag(Hd).copy(), True, hw, z, g)
    assert gap == pytest.approx(abs(y @ want_g), rel=1e-12)


def test_compile_for_warms_up_with_the_solve_signature(monkeypatch):
    """_compile_for calls the compiled kernel once per solver with arguments of the types of a
    real solve (float64 vectors of the problem's sizes, a bool, the constant arguments), and
    disables nothing (no module-wide state: a second solver warms up again)."""
    qp = problem.build(two_state_model(), problem.make_basis(4, 3.0), np.diag([5.0, 1.0]), [[0.3]])
    s = _loops_solver(qp)
    calls = []

    class Kernel:
        def __call__(self, *args):
            calls.append(args)

    monkeypatch.setattr(gfdg, "_solve_compiled", Kernel())
    gfdg._compile_for(s)
    (args,) = calls
    nx, nw, n = qp.n * qp.s, qp.m * qp.s, qp.n
    want = [np.zeros(nx), np.zeros(n), -np.ones(nw), np.ones(nw), np.zeros(nx), np.zeros(nw),
            np.zeros(nx + n)]
    assert len(args) == 8 + len(s._cargs)
    for a, v in zip(args[:7], want):
        assert isinstance(a, np.ndarray) and a.dtype == np.float64 and gfdg._kernel_arrays((a,))
        np.testing.assert_array_equal(a, v)
    assert args[7] is False
    assert all(a is c for a, c in zip(args[8:], s._cargs))
    gfdg._compile_for(s)
    assert len(calls) == 2 and not hasattr(gfdg, "_COMPILED")
    # the kernel accepts exactly these arguments (lb < ub, a zero problem): optimal at zero
    out = getattr(gfdg._solve_loops, "py_func", gfdg._solve_loops)(*args)
    assert out[0] == gfdg._OPTIMAL
    np.testing.assert_array_equal(out[7], np.zeros(nw))


def _two_input_qp():
    model = LinearModel(A=np.array([[0.0, 1.0], [-2.0, -0.5]]), B=np.array([[0.0, 0.5], [1.0, 0.2]]),
                        G=np.eye(2), u_min=np.array([-1.0, -0.5]), u_max=np.array([1.5, 0.5]),
                        u_hover=np.zeros(2), state_names=("p", "v"), input_names=("f", "g"),
                        state_units=("m", "m/s"), input_units=("N", "N"))
    return problem.build(model, problem.make_basis(3, 3.0), np.diag([5.0, 1.0]), np.diag([0.3, 0.4]))


@pytest.mark.parametrize("opts", [{}, {"max_iter": 2}, {"max_iter": 4}, {"max_iter": 7},
                                  {"max_active_set": 1, "max_iter": 60}, {"max_active_set": 3, "restart": False, "max_iter": 60},
                                  {"tol": 1e-10}])
@pytest.mark.parametrize("two_inputs", [False, True])
def test_loop_kernel_random_states_warm_duals_and_budgets(solvers, opts, two_inputs):
    """Random states (many infeasible: the box cannot meet (6)-(7)), random references and
    warm starts from arbitrary duals (wrong-sign multipliers to release, dependent working
    sets, the Goldfarb-Idnani dual step), under small iteration and active-set budgets, one
    and two inputs: the loop kernel gives the numpy kernel's status, point, dual and count."""
    qp = _two_input_qp() if two_inputs else solvers[0]
    ref = gfdg.GFDGSolver(qp, backend="numpy", **opts)
    loops = _loops_solver(qp, **opts)
    rng = np.random.default_rng(11 + two_inputs)
    seen = set()
    for trial in range(24):
        d = _data(qp, rng.uniform(-2, 2, 2), rng if trial % 2 else None)
        warm = None if trial % 3 == 0 else rng.standard_normal(qp.n * qp.s + qp.n) * 10 ** rng.uniform(-2, 1)
        a, b = loops.solve(d, warm=warm), ref.solve(d, warm=warm)
        _same(a, b, qp, optimal=False)
        seen.add(b.status)
    if not opts:
        assert seen == {"optimal", "infeasible"}
    if opts.get("max_iter", 100) <= 4:
        assert "max_iter" in seen


def test_loop_kernel_iterative_refinement(solvers):
    """tol = 1e-15: the active-set finish leaves a residual of a few 1e-15 (rounding), above
    tol * bnorm; both kernels refine on the working set to meet it (optimal), to the same point."""
    qp = solvers[0]
    ref = gfdg.GFDGSolver(qp, backend="numpy", tol=1e-15, max_iter=50)
    loops = _loops_solver(qp, tol=1e-15, max_iter=50)
    coarse = _loops_solver(qp, tol=1e-13, max_iter=50)
    rng = np.random.default_rng(0)
    n_refined = 0
    for _ in range(6):
        d = _data(qp, rng.uniform(-0.5, 0.5, 2), rng)
        a, b, c = loops.solve(d), ref.solve(d), coarse.solve(d)
        assert a.status == b.status == c.status == "optimal"
        bnorm = max(1.0, np.max(np.abs(np.concatenate([d.b_dyn, d.b_0]))))
        assert a.residual <= 1e-15 * bnorm
        r = problem.residuals(qp, a.eta_x, a.eta_u, d)
        assert max(r["dynamics"], r["initial"]) <= 1e-14 * bnorm
        n_refined += c.residual > 1e-15 * bnorm
        for x, y in ((a, b), (a, c)):
            np.testing.assert_allclose(x.eta_u, y.eta_u, atol=1e-9)
            np.testing.assert_allclose(x.eta_x, y.eta_x, atol=1e-9)
            np.testing.assert_allclose(x.dual, y.dual, atol=1e-8 * max(1.0, np.max(np.abs(y.dual))))
        assert a.iterations == b.iterations == c.iterations
    assert n_refined >= 4


def test_compiled_entry_converts_arrays_of_another_type(solvers, monkeypatch):
    """The compiled kernel is only ever called with arrays of the type it was compiled for
    (float64, 1-D, C-contiguous, aligned, writable): solve() converts the stage data and the
    warm start first (:func:`gfdg._kernel_arrays`): the same result as for float arrays."""
    qp, ref, loops = solvers
    kernel = gfdg._solve_compiled
    n_odd = []

    def strict(*args):
        for a in args[:7]:
            if not (type(a) is np.ndarray and a.dtype == np.float64 and a.ndim == 1 and a.flags.c_contiguous
                    and a.flags.writeable and a.flags.aligned):
                n_odd.append(1)
        assert args[7] in (True, False)
        return kernel(*args)

    monkeypatch.setattr(gfdg, "_solve_compiled", strict)
    d = _data(qp, [1.5, 0.0], np.random.default_rng(1))
    b = ref.solve(d)
    ro = np.array(d.b_0)
    ro.flags.writeable = False
    odd = problem.StageData(np.repeat(d.b_dyn, 2)[::2], ro, list(d.lb), (d.lb * 0 + d.ub).astype(">f8"),
                            d.eta_x_ref.astype(np.float32).astype(float), d.eta_u_ref)
    a = loops.solve(odd)
    _same(a, b, qp)
    wint = np.round(b.dual * 1000).astype(np.int64)
    a2, b2 = loops.solve(d, warm=wint), ref.solve(d, warm=wint.astype(float))
    _same(a2, b2, qp)
    a3 = loops.solve(odd, warm=None)
    _same(a3, b, qp)
    assert n_odd == []
    good = np.zeros(3)
    assert gfdg._kernel_arrays((good, good.copy())) and gfdg._kernel_arrays(())
    for bad in (np.zeros(6)[::2], ro, [0.0, 1.0], np.zeros(3, dtype=np.float32), np.zeros(3, dtype=">f8"),
                np.zeros((3, 1)), np.zeros(3, dtype=np.int64), np.frombuffer(bytes(25), dtype=np.uint8)[1:].view(np.float64)):
        assert not gfdg._kernel_arrays((good, bad)) and not gfdg._kernel_arrays((bad, good))


@pytest.mark.parametrize("field", ["b_dyn", "b_0", "lb", "ub", "eta_x_ref", "eta_u_ref"])
def test_loop_kernel_refuses_each_wrong_length_and_non_finite_bound(solvers, field):
    """Each stage vector checked alone: one too short is a ConfigError (not an IndexError or a
    result); a NaN in one bound alone (lb or ub) is a RunTimeFailure."""
    qp, ref, loops = solvers
    d = _data(qp, [0.1, 0.0])
    vals = {k: np.array(getattr(d, k), dtype=float) for k in ("b_dyn", "b_0", "lb", "ub", "eta_x_ref", "eta_u_ref")}
    vals[field] = vals[field][:-1]
    with pytest.raises(ConfigError, match="^solver gfdg: stage data of shapes"):
        loops.solve(problem.StageData(**vals))
    if field in ("lb", "ub"):
        vals[field] = np.array(getattr(d, field), dtype=float)
        vals[field][1] = np.nan
        with pytest.raises(RunTimeFailure, match="^solver gfdg: the stage data are not finite"):
            loops.solve(problem.StageData(**vals))


def test_shift_warm_against_its_formula_for_two_sampling_times():
    """warm="shift": y+ = L^-1 A_eq T H^-1 A_eq^T y, T = diag(I_n kron S, F (I_m kron S) F^-1),
    S = basis.shift(s, lambda, dt), H = diag(H_x, h_w), L = A_eq H^-1 A_eq^T, written out here;
    two sampling times in turn, each with its own matrix (the cache is keyed by dt)."""
    import scipy.linalg

    from lmpc_cli import basis

    qp = problem.build(two_state_model(), problem.make_basis(4, 3.0), np.array([[5.0, 1.5], [1.5, 1.0]]), [[0.3]])
    s = gfdg.GFDGSolver(qp, backend="numpy", warm="shift")
    H = scipy.linalg.block_diag(qp.Hx, np.diag(qp.hw))
    Hi = np.linalg.inv(H)
    L = qp.Aeq @ Hi @ qp.Aeq.T
    y = np.random.default_rng(9).standard_normal(qp.Aeq.shape[0])
    for dt in (0.01, 0.05, 0.01, 0.05):
        S = basis.shift(qp.s, qp.basis.lam, dt)
        T = scipy.linalg.block_diag(np.kron(np.eye(qp.n), S), qp.F @ np.kron(np.eye(qp.m), S) @ qp.Finv)
        want = np.linalg.solve(L, qp.Aeq @ T @ Hi @ qp.Aeq.T @ y)
        np.testing.assert_allclose(s.shift_warm(y, dt), want, rtol=1e-9, atol=1e-9 * np.max(np.abs(want)))
    assert s.shift_warm(None, 0.01) is None
