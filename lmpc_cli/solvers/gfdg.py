r"""The generalized fast dual gradient (GFDG) solver of (28)/(41), with an exact
active-set finish.

The problem, in the w-form of :mod:`lmpc_cli.problem` (``z = (eta_x', w')``,
``w' = F eta_u'``), is

.. math::
    \min_z \tfrac12 \eta_x'^T H_x \eta_x' + \tfrac12 w'^T \mathrm{diag}(h_w) w'
    \quad\text{s.t.}\quad A_{eq} z = b, \qquad l \le w' \le u,

with ``H_x = Q kron I_s`` (any SPD Q) and ``h_w`` the diagonal of the input
Hessian in w (diagonal R and s Gauss-Laguerre or Gauss-Radau instants).

Dual. Only ``A_eq z = b`` is dualized (multiplier y, shape (n s + n,)). The
inner problem is separable,

.. math::
    \eta_x'(y) = -H_x^{-1} A_x^T y, \qquad
    w'(y) = \mathrm{clip}(-(A_w^T y) / h_w,\; l,\; u),

and ``g(y) = A_eq z(y) - b`` is the gradient of the concave dual d(y), which is
smooth in the metric ``L = A_eq H^{-1} A_eq^T`` (factored once, offline).

The reduced coordinates q. With ``P = L^{-1} A_w``, ``G = A_w^T L^{-1} A_w``
and, per solve, ``c = L^{-1} b``, ``e = A_w^T c``, every iterate of this module
is of the form ``y = P q - c`` with ``q`` in R^{m s}; then

.. math::
    A_w^T y = G q - e, \qquad
    y + L^{-1} g(y) = P\,(w'(y) - \hat w(y)) - c, \qquad
    g(y) = A_w\,(w'(y) - \hat w(y) - q),

where ``hat w(y) = -(A_w^T y)/h_w`` is the unclipped minimizer. So the GFDG
step ``y <- y + L^{-1} g`` is ``q <- w' - hat w``: one (m s, m s) product per
iteration instead of three products with (n s + n)-sized matrices.

Algorithm of :meth:`GFDGSolver.solve`:

1. Active-set phase (the exact finish on the active set identified by the
   dual iterates). The working set W (bounds held active, with their sides)
   starts from the bounds that the warm-start dual y_0 clips; cold, W is
   empty and the first solve is the GFDG step from y = 0 (exact when no
   bound is active). The equality-constrained QP with ``w'_W`` fixed at
   ``v_W`` is solved exactly through the Schur complement
   ``S = diag(h_W) - G_WW`` (a Woodbury downdate of L, size |W|, Cholesky
   factor extended by one row per added bound):

   .. math:: q_W = S^{-1}(\mathrm{diag}(h_W) v_W - e_W), \qquad q_{F} = 0,

   whose bound multipliers are ``-side_i h_i q_i`` (>= 0 required: the KKT
   sign check). Bounds of the warm set with wrong-sign multipliers are
   released; then, as in Goldfarb and Idnani's dual method, the most
   violated free bound is added along a path that keeps every multiplier
   sign-correct (releasing the one that reaches zero first). A bound that is
   linearly dependent on the working set and (6)-(7) takes a pure dual step;
   when no bound can make way, that is a certificate that (28) has no
   solution (status ``"infeasible"``). Each equality-constrained solve
   counts as one iteration. The phase ends at the exact optimum when no
   free w' violates its bound, after about as many solves as there are
   active bounds cold, and after one solve in closed loop when the warm set
   is right.
2. GFDG phase (fallback). If the active-set phase meets rounding trouble or
   its budget ``max_active_set`` (or an overflow leaves its point
   non-finite), plain GFDG with Nesterov momentum and gradient-based
   adaptive restart (O'Donoghue and Candes) continues from the last point,
   in the q coordinates, until the tolerance or ``max_iter``.
3. Refinement. When the active-set phase ends at the exact solution of its
   working set but rounding (an ill-conditioned L) leaves that point short
   of the tolerance below, at most two passes of iterative refinement on
   the working set (the equality-constrained QP of W for the right-hand
   side -(A_eq z - b), w'_W held) bring it there; GFDG does not polish it
   (its q-space test is no sharper than the rounding it would fight).

Tolerance (``tol``, default 1e-6). The returned point is "optimal" when

.. math::
    \|A_{eq} z - b\|_\infty \le tol \cdot \max(1, \|b\|_\infty)
    \quad\text{and}\quad
    |y^T (A_{eq} z - b)| \le tol \cdot \max(1, f(z)).

The first is primal feasibility of (6)-(7) in the units of b (the same
quantity ``problem.residuals`` reports); the second is the duality gap
``f(z) - d(y)`` relative to the cost: since z(y) minimizes the Lagrangian
exactly, these two are the whole KKT residual of the dual iterate.

Whatever the status, the returned ``w'`` lies in [l, u] (the box (8) at the
sampling instants holds exactly, up to the rounding of ``F F^{-1}``), and
``u0`` is clipped to ``[u_min, u_max]``. Non-finite stage data (a NaN state
estimate) raises :class:`lmpc_cli.errors.RunTimeFailure` before any work.

Compiled kernel: with numba importable, a whole solve (including the
products that assemble eta_x, eta_u, u0, y and the residual) is one call of
a kernel compiled with ``njit(cache=True)``, written with loops over
preallocated buffers. Without numba, or with ``backend="numpy"``, the same
algorithm runs as array-style numpy code. Measured on the Flying Platform
(``lmpc bench``, 2-core Xeon, loaded): numba 11-14 us median in closed
loop and 14-35 us cold (p99 about 0.1-0.2 ms); numpy 75-120 us and
0.4-0.7 ms (p99 0.8-0.9 ms and 4 ms). First compilation takes about 8 s,
then it is cached next to the module.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from .. import basis
from ..errors import ConfigError, RunTimeFailure
from ..problem import QPStructure, SolveResult, StageData

try:  # pragma: no cover - exercised by the numba-less test in a subprocess
    import numba as _numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    _numba = None
    HAVE_NUMBA = False

#: codes returned by the kernel
_OPTIMAL, _MAXIT, _DEPENDENT, _NONFINITE, _INFEASIBLE, _BADSHAPE = 0, 1, 2, 3, 4, 5

#: a Cholesky pivot below this fraction of h_i is taken as linear dependence
_PIVOT_TOL = 1e-10


# --------------------------------------------------------------------------
# the status rule (both kernels)


def _final_code(code, res, gap, f, tol, bnorm):
    """The stopping test of the module docstring on the returned point: ``_OPTIMAL`` if
    ``res <= tol max(1, ||b||_inf)`` (``bnorm``) and ``gap <= tol max(1, f)``, else
    ``_INFEASIBLE`` if the active-set phase certified it, else ``_MAXIT``."""
    if res <= tol * bnorm and gap <= tol * max(1.0, f):
        return _OPTIMAL
    return _INFEASIBLE if code == _INFEASIBLE else _MAXIT


def _status_name(code):
    """The ``SolveResult.status`` of a final code."""
    if code == _OPTIMAL:
        return "optimal"
    return "infeasible" if code == _INFEASIBLE else "max_iter"


# --------------------------------------------------------------------------
# the numpy implementation (fallback without numba, and backend="numpy")


def _chol(S, hw_W):
    try:
        Lc = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return False, S
    if S.shape[0] and np.any(np.diag(Lc) ** 2 <= _PIVOT_TOL * hw_W):
        return False, Lc
    return True, Lc


def _cho_solve(Lc, r):
    """Solve (Lc Lc^T) x = r for one or several right-hand sides (LAPACK potrs)."""
    return scipy.linalg.cho_solve((Lc, True), r, check_finite=False)


# --------------------------------------------------------------------------
# the numpy kernel: active-set phase, then GFDG in the q coordinates


def _eqp(G, hw, e, idx, val):
    """Equality-constrained QP with w'_idx = val_idx: returns ok, q_W, u = A_w^T y."""
    S = np.diag(hw[idx]) - G[np.ix_(idx, idx)]
    ok, Lc = _chol(S, hw[idx])
    if not ok:
        return False, Lc, np.zeros(0), np.zeros(0)
    qW = _cho_solve(Lc, hw[idx] * val[idx] - e[idx])
    u = G[:, idx] @ qW - e
    return True, Lc, qW, u


def _kernel(b, lb, ub, u_warm, use_warm, Linv, G, Aw, hw, max_iter, max_as, tol_w, tol_g, restart):
    """One solve in the q coordinates; see the module docstring.

    Returns (code, q, u, w, iterations, W): W is the working set when the
    result is its exact solution (else None).
    """
    nw = hw.shape[0]
    w = np.minimum(np.maximum(np.zeros(nw), lb), ub)
    q = np.zeros(nw)
    if not (np.isfinite(b).all() and np.isfinite(lb).all() and np.isfinite(ub).all()):
        return _NONFINITE, q, q.copy(), w, 0, None
    c = Linv @ b
    e = Aw.T @ c
    rng = ub - lb
    # ---- active-set phase -------------------------------------------------
    inW = np.zeros(nw, dtype=np.bool_)
    side = np.zeros(nw)
    val = np.zeros(nw)
    if use_warm:
        wh0 = -u_warm / hw
        hi = wh0 >= ub
        lo = ~hi & (wh0 <= lb)
        inW = hi | lo
        side = hi.astype(float) - lo.astype(float)
        val = np.where(hi, ub, np.where(lo, lb, 0.0))
    it = 0
    code = _MAXIT
    u = -e
    idx = np.flatnonzero(inW)
    qW = np.zeros(0)
    # release wrong-sign multipliers of the warm set until it is dual feasible
    while idx.size > 0 and it < max_iter:
        it += 1
        ok, Lc, qW, u = _eqp(G, hw, e, idx, val)
        if not ok:
            inW[:] = False
            idx = np.flatnonzero(inW)
            u = -e
            qW = np.zeros(0)
            break
        wrong = side[idx] * qW > 0.0
        if not wrong.any():
            break
        inW[idx[wrong]] = False
        idx = np.flatnonzero(inW)
        if idx.size == 0:
            u = -e
            qW = np.zeros(0)
    if it == 0:
        it = 1  # the unconstrained solve (empty working set) = one GFDG step from y = 0
    n_as = 0
    while it < max_iter and n_as < max_as:
        wh = -u / hw
        viol = np.maximum(wh - ub, lb - wh) / rng
        viol[idx] = -1.0
        j = int(np.argmax(viol))
        if viol[j] <= tol_w:
            code = _OPTIMAL
            break
        target = ub[j] if wh[j] > ub[j] else lb[j]
        inW[j] = True
        side[j] = 1.0 if wh[j] > ub[j] else -1.0
        val[j] = wh[j]
        added = False
        first = True
        while it < max_iter:
            it += 1
            n_as += 1
            idx = np.flatnonzero(inW)
            S = np.diag(hw[idx]) - G[np.ix_(idx, idx)]
            ok, Lc = _chol(S, hw[idx])
            if not ok:
                if not first:
                    code = _DEPENDENT  # rounding trouble: leave to the GFDG phase
                    break
                # bound j is linearly dependent on the working set and the
                # equalities: pure dual step along the dependency (Goldfarb-
                # Idnani). The null vector of S' is xi = (S_W^{-1} G_Wj, 1).
                inW[j] = False
                idx = np.flatnonzero(inW)
                if idx.size == 0:
                    code = _INFEASIBLE
                    break
                SW = np.diag(hw[idx]) - G[np.ix_(idx, idx)]
                okW, LW = _chol(SW, hw[idx])
                if not okW:
                    code = _DEPENDENT
                    break
                xi = _cho_solve(LW, G[idx, j].copy())
                rdep = -side[j] * side[idx] * hw[idx] * xi / hw[j]
                mu = -side[idx] * hw[idx] * qW
                # rdep is unit-free (a ratio of h's times xi = S_W^{-1} G_Wj): its threshold
                # must not grow with the multipliers, which are in cost units
                blocks = rdep > 1e-14
                drop = -1
                if blocks.any():
                    tt = np.where(blocks, np.maximum(mu, 0.0) / np.where(blocks, rdep, 1.0), np.inf)
                    p = int(np.argmin(tt))
                    if tt[p] < np.inf:      # an infinite ratio (an overflow) makes no way either
                        drop, tdual = p, tt[p]
                if drop < 0:
                    code = _INFEASIBLE  # no bound can make way: (28) has no solution
                    break
                keep = np.arange(idx.size) != drop
                qW = (-(mu - tdual * rdep) / (side[idx] * hw[idx]))[keep]
                inW[idx[drop]] = False
                inW[j] = True
                idx = np.flatnonzero(inW)
                continue
            first = False
            r0 = hw[idx] * val[idx] - e[idx]
            pj = int(np.searchsorted(idx, j))
            r01 = np.empty((idx.size, 2))
            r01[:, 0] = r0
            r01[:, 1] = r0
            r01[pj, 1] = hw[j] * target - e[j]
            q01 = _cho_solve(Lc, r01)
            q0, q1 = q01[:, 0], q01[:, 1]
            m0 = -side[idx] * q0
            m1 = -side[idx] * q1
            tau = 1.0
            drop = -1
            blocks = (m1 < 0.0) & (m1 < m0)
            blocks[pj] = False
            if blocks.any():
                tt = np.where(blocks, np.maximum(m0, 0.0) / np.where(blocks, m0 - m1, 1.0), np.inf)
                p = int(np.argmin(tt))
                if tt[p] < 1.0:
                    tau, drop = float(tt[p]), p
            if drop < 0:
                val[j] = target
                qW = q1
                added = True
                break
            val[j] = val[j] + tau * (target - val[j])
            inW[idx[drop]] = False
            idx = np.flatnonzero(inW)
            qW = (1.0 - tau) * q0 + tau * q1
            qW = qW[np.arange(qW.size) != drop]
            u = G[:, idx] @ qW - e
        if code == _DEPENDENT or code == _INFEASIBLE:
            break
        if added:
            u = G[:, idx] @ qW - e
    if code != _OPTIMAL and idx.size > 0:
        # make (q, u) the exact solution of the final working set
        ok, Lc, qW, u = _eqp(G, hw, e, idx, val)
        if not ok:
            idx = np.zeros(0, dtype=np.int64)
            qW = np.zeros(0)
            u = -e
    q = np.zeros(nw)
    q[idx] = qW
    # primal point of the working set: fixed values on W, clipped elsewhere
    wh = -u / hw
    w = np.minimum(np.maximum(wh, lb), ub)
    if code == _OPTIMAL:
        # the exact solution of the working set W: the caller checks it and refines it on W
        # (an overflow can leave it non-finite: then the GFDG phase and its fallback below)
        w[idx] = np.minimum(np.maximum(val[idx], lb[idx]), ub[idx])
        if np.isfinite(w).all():
            return _OPTIMAL, q, u, w, it, idx
    # ---- GFDG phase, Nesterov momentum with adaptive restart ---------------
    q_prev = q.copy()
    u_prev = u.copy()
    k = 0
    found = False
    while it < max_iter and code != _INFEASIBLE:
        it += 1
        beta = k / (k + 3.0)
        qb = q + beta * (q - q_prev)
        ubar = u + beta * (u - u_prev)
        wh = -ubar / hw
        w = np.minimum(np.maximum(wh, lb), ub)
        qn = w - wh
        r = qn - qb
        g = Aw @ r
        if np.max(np.abs(g)) <= tol_g:
            q, u = qb, ubar
            found = True
            break
        un = G @ qn - e
        dot = (un - ubar) @ (qn - q)
        if restart and dot < 0.0:
            k = 0
        else:
            k += 1
        q_prev, u_prev = q, u
        q, u = qn, un
        if not np.isfinite(dot):
            break
    if not found:
        # the last evaluated point, or, if an overflow left it non-finite, the primal point
        # of q = 0 (y = -L^{-1} b): clip(e / h_w), clip(0) where e / h_w is NaN
        wh = -u / hw
        w = np.minimum(np.maximum(wh, lb), ub)
        if not np.isfinite(w).all():
            w0 = e / hw
            w = np.minimum(np.maximum(np.where(np.isnan(w0), 0.0, w0), lb), ub)
            q = np.zeros(nw)
            u = -e
        return (code if code != _OPTIMAL else _MAXIT), q, u, w, it, None
    return _OPTIMAL, q, u, w, it, None


# --------------------------------------------------------------------------
# the compiled kernel: the same algorithm as _kernel, written with loops and
# preallocated buffers (no temporaries), plus the post-processing of solve()


def _mvT(AT, x, out):
    """out = AT^T x for a C-contiguous AT (the transpose of the operator)."""
    m, n = AT.shape
    for j in range(n):
        out[j] = 0.0
    for i in range(m):
        xi = x[i]
        if xi != 0.0:
            for j in range(n):
                out[j] += AT[i, j] * xi


def _eqp_loops(G, hw, e, W, k, val, Lc, r, qW, u):
    """EQP of the working set W[:k] (values val): qW[:k], u = G q - e. False if dependent."""
    if _chol_rows(Lc, 0, k, G, hw, W) < k:
        return False
    for a in range(k):
        r[a] = hw[W[a]] * val[W[a]] - e[W[a]]
    _cho_solve_inplace(Lc, k, r, qW)
    _u_of_q(G, e, W, k, qW, u)
    return True


def _u_of_q(G, e, W, k, qW, u):
    nw = e.shape[0]
    for i in range(nw):
        u[i] = -e[i]
    for a in range(k):
        qa = qW[a]
        row = W[a]
        for i in range(nw):
            u[i] += G[row, i] * qa


def _chol_rows(Lc, k0, k, G, hw, W):
    """Rows k0..k-1 of the Cholesky factor of S = diag(h_W) - G_WW, rows < k0 given.

    Returns the number of valid rows (k, or the row whose pivot fell below
    ``_PIVOT_TOL h_i``: linear dependence). Appending a bound costs O(k^2).
    """
    for a in range(k0, k):
        ia = W[a]
        for c in range(a):
            sac = -G[ia, W[c]]
            for p in range(c):
                sac -= Lc[a, p] * Lc[c, p]
            Lc[a, c] = sac / Lc[c, c]
        d = hw[ia] - G[ia, ia]
        for p in range(a):
            d -= Lc[a, p] * Lc[a, p]
        if d <= _PIVOT_TOL * hw[ia]:
            return a
        Lc[a, a] = math.sqrt(d)
    return k


def _back_solve_inplace(Lc, k, z, x):
    """x = Lc^{-T} z (rows/cols < k)."""
    for i in range(k - 1, -1, -1):
        a = z[i]
        for p in range(i + 1, k):
            a -= Lc[p, i] * x[p]
        x[i] = a / Lc[i, i]


def _cho_solve_inplace(Lc, k, r, x):
    for i in range(k):
        a = r[i]
        for p in range(i):
            a -= Lc[i, p] * x[p]
        x[i] = a / Lc[i, i]
    for i in range(k - 1, -1, -1):
        a = x[i]
        for p in range(i + 1, k):
            a -= Lc[p, i] * x[p]
        x[i] = a / Lc[i, i]


def _recon(b, q, XqT, XbT, P, Linv, eta_x, y):
    """eta_x' = Xq q + Xb b and y = P q - L^{-1} b (q is mostly zero)."""
    nx = eta_x.shape[0]
    ny = y.shape[0]
    _mvT(XbT, b, eta_x)
    _mvT(Linv, b, y)
    for i in range(ny):
        y[i] = -y[i]
    for i in range(q.shape[0]):
        qi = q[i]
        if qi != 0.0:
            for c in range(nx):
                eta_x[c] += XqT[i, c] * qi
            for c in range(ny):
                y[c] += P[c, i] * qi


def _absmax(a, x):
    """max(a, |x|), NaN-propagating: a NaN x (or a) gives NaN. Python's, numba's and C's
    ``max(0.0, nan)`` is 0.0, which would report a NaN residual as 0 and pass the stopping
    tests on a NaN gradient; ``np.max`` propagates NaN, and so must the loop kernel."""
    ax = abs(x)
    if ax > a or ax != ax:
        return ax
    return a


def _check(eta_x, w, y, b, AeqT, Hx, hx_diag, hx_is_diag, hw, z, g):
    """g = A_eq z - b (into g); returns ||g||_inf, |y^T g| and the cost f(z)."""
    nx = eta_x.shape[0]
    nw = w.shape[0]
    ny = y.shape[0]
    for i in range(nx):
        z[i] = eta_x[i]
    for i in range(nw):
        z[nx + i] = w[i]
    _mvT(AeqT, z, g)
    res = 0.0
    gap = 0.0
    for i in range(ny):
        g[i] -= b[i]
        res = _absmax(res, g[i])
        gap += y[i] * g[i]
    f = 0.0
    if hx_is_diag:
        for i in range(nx):
            f += hx_diag[i] * eta_x[i] * eta_x[i]
    else:
        hxe = np.empty(nx)
        _mvT(Hx, eta_x, hxe)
        for i in range(nx):
            f += eta_x[i] * hxe[i]
    for i in range(nw):
        f += hw[i] * w[i] * w[i]
    return res, abs(gap), 0.5 * f


def _fallback_w(ei, hwi, lbi, ubi):
    """w'_i of the non-finite fallback: the primal point clip(e_i / h_w,i) of q = 0, or
    clip(0) where e_i / h_w,i is NaN (e itself overflowed), so that w' stays in [l, u]."""
    wi = ei / hwi
    if wi != wi:
        wi = 0.0
    return min(max(wi, lbi), ubi)


def _solve_loops(b_dyn, b_0, lb, ub, exr, eur, y_warm, use_warm,
                 P, G, AwT, Aw, Linv, XqT, XbT, AeqT, Hx, hx_diag, hx_is_diag, hw,
                 FinvT, U0FT, U0T, u_min, u_max, max_iter, max_as, tol, restart):
    """One complete solve (compiled path). See :func:`_kernel` and GFDGSolver.solve."""
    nw = hw.shape[0]
    ny = P.shape[0]
    nx = XqT.shape[1]
    nbd = b_dyn.shape[0]
    m = u_min.shape[0]
    eta_x = np.zeros(nx)
    eta_u = np.zeros(nw)
    u0 = np.zeros(m)
    y = np.zeros(ny)
    if (nbd != nx or b_0.shape[0] != ny - nx or lb.shape[0] != nw
            or ub.shape[0] != nw or exr.shape[0] != nx or eur.shape[0] != nw
            or y_warm.shape[0] != ny):
        return _BADSHAPE, 0, np.inf, np.inf, np.inf, np.inf, eta_x, eta_u, u0, y
    b = np.empty(ny)
    finite = True
    bmax = 0.0
    for i in range(nbd):
        b[i] = b_dyn[i]
    for i in range(ny - nbd):
        b[nbd + i] = b_0[i]
    for i in range(ny):
        if not math.isfinite(b[i]):
            finite = False
        elif abs(b[i]) > bmax:
            bmax = abs(b[i])
    for i in range(nw):
        if not (math.isfinite(lb[i]) and math.isfinite(ub[i])):
            finite = False
    if not finite:
        return _NONFINITE, 0, np.inf, np.inf, np.inf, np.inf, eta_x, eta_u, u0, y
    bnorm = max(1.0, bmax)
    tol_g = tol * bnorm
    tol_w = 1e-3 * tol
    e = np.empty(nw)
    _mvT(P, b, e)                      # e = A_w^T L^{-1} b
    u = np.empty(nw)
    w = np.empty(nw)
    wh = np.empty(nw)
    q = np.zeros(nw)
    W = np.empty(nw, dtype=np.int64)
    inW = np.zeros(nw, dtype=np.bool_)
    side = np.zeros(nw)
    val = np.zeros(nw)
    Lc = np.empty((nw, nw))
    r0 = np.empty(nw)
    q0 = np.empty(nw)
    q1 = np.empty(nw)
    qW = np.empty(nw)
    k = 0
    if use_warm:
        _mvT(Aw, y_warm, u)            # u = A_w^T y_warm
        for i in range(nw):
            whi = -u[i] / hw[i]
            if whi >= ub[i]:
                W[k] = i
                k += 1
                side[i] = 1.0
                val[i] = ub[i]
            elif whi <= lb[i]:
                W[k] = i
                k += 1
                side[i] = -1.0
                val[i] = lb[i]
    for i in range(nw):
        u[i] = -e[i]
    it = 0
    kf = 0          # rows of Lc that factor S of W[:kf]
    code = _MAXIT
    # ---- warm working set: release wrong-sign multipliers -----------------
    while k > 0 and it < max_iter:
        it += 1
        if not _eqp_loops(G, hw, e, W, k, val, Lc, r0, qW, u):
            k = 0
            for i in range(nw):
                u[i] = -e[i]
            break
        kk = 0
        for a in range(k):
            if side[W[a]] * qW[a] <= 0.0:
                W[kk] = W[a]
                qW[kk] = qW[a]
                kk += 1
        if kk == k:
            kf = k
            break
        k = kk
        if k == 0:
            for i in range(nw):
                u[i] = -e[i]
    for a in range(k):
        inW[W[a]] = True
    if it == 0:
        it = 1  # the unconstrained solve (empty working set) = one GFDG step from y = 0
    # ---- Goldfarb-Idnani additions ------------------------------------------
    n_as = 0
    while it < max_iter and n_as < max_as:
        j = -1
        vmax = tol_w
        for i in range(nw):
            if not inW[i]:
                whi = -u[i] / hw[i]
                v = max(whi - ub[i], lb[i] - whi) / (ub[i] - lb[i])
                if v > vmax:
                    vmax = v
                    j = i
        if j < 0:
            code = _OPTIMAL
            break
        whj = -u[j] / hw[j]
        target = ub[j] if whj > ub[j] else lb[j]
        side[j] = 1.0 if whj > ub[j] else -1.0
        val[j] = whj
        inW[j] = True
        W[k] = j
        qW[k] = 0.0      # at its unconstrained value, bound j has a zero multiplier
        k += 1
        first = True
        added = False
        while it < max_iter:
            it += 1
            n_as += 1
            # factor S for W[:k] (j is W[k-1]), from the rows still valid
            kf = _chol_rows(Lc, min(kf, k), k, G, hw, W)
            if kf < k:
                if not first or kf < k - 1:
                    code = _DEPENDENT
                    break
                # dependent: pure dual step along xi = (S_W^{-1} G_Wj, 1);
                # the factor of S_W (rows < k - 1) is still valid
                k -= 1
                inW[j] = False
                if k == 0:
                    code = _INFEASIBLE
                    break
                for a in range(k):
                    r0[a] = G[W[a], j]
                _cho_solve_inplace(Lc, k, r0, q0)   # q0 = xi_W
                tdual = np.inf
                drop = -1
                for a in range(k):
                    ia = W[a]
                    rdep = -side[j] * side[ia] * hw[ia] * q0[a] / hw[j]
                    mu = -side[ia] * hw[ia] * qW[a]
                    if rdep > 1e-14:          # unit-free, as in _kernel
                        t = max(mu, 0.0) / rdep
                        if t < tdual:
                            tdual = t
                            drop = a
                if drop < 0:
                    code = _INFEASIBLE
                    break
                kk = 0
                for a in range(k):
                    ia = W[a]
                    if a != drop:
                        rdep = -side[j] * side[ia] * hw[ia] * q0[a] / hw[j]
                        mu = -side[ia] * hw[ia] * qW[a] - tdual * rdep
                        W[kk] = ia
                        qW[kk] = -mu / (side[ia] * hw[ia])
                        kk += 1
                    else:
                        inW[ia] = False
                k = kk
                kf = min(kf, drop)
                W[k] = j
                qW[k] = -tdual / (side[j] * hw[j])   # its multiplier after the dual step
                k += 1
                inW[j] = True
                continue
            first = False
            # q0 = qW solves the EQP at the current val_j; moving val_j to the
            # target adds delta S^{-1} e_k, one back substitution (L e_k = e_k / L_kk)
            for a in range(k - 1):
                r0[a] = 0.0
            r0[k - 1] = 1.0 / Lc[k - 1, k - 1]
            _back_solve_inplace(Lc, k, r0, q1)
            delta = hw[j] * (target - val[j])
            for a in range(k):
                q0[a] = qW[a]
                q1[a] = qW[a] + delta * q1[a]
            tau = 1.0
            drop = -1
            for a in range(k - 1):
                sa = side[W[a]]
                m0 = -sa * q0[a]
                m1 = -sa * q1[a]
                if m1 < 0.0 and m1 < m0:
                    t = max(m0, 0.0) / (m0 - m1)
                    if t < tau:
                        tau = t
                        drop = a
            if drop < 0:
                val[j] = target
                for a in range(k):
                    qW[a] = q1[a]
                added = True
                break
            val[j] = val[j] + tau * (target - val[j])
            inW[W[drop]] = False
            kk = 0
            for a in range(k):
                if a != drop:
                    W[kk] = W[a]
                    qW[kk] = (1.0 - tau) * q0[a] + tau * q1[a]
                    kk += 1
            k = kk               # j stays last
            kf = min(kf, drop)
            _u_of_q(G, e, W, k, qW, u)
        if code == _DEPENDENT or code == _INFEASIBLE:
            break
        if added:
            _u_of_q(G, e, W, k, qW, u)
    if code == _OPTIMAL and k > 0 and kf == k:
        # (q, u) were updated along the way: recompute them from the factor
        for a in range(k):
            r0[a] = hw[W[a]] * val[W[a]] - e[W[a]]
        _cho_solve_inplace(Lc, k, r0, qW)
        _u_of_q(G, e, W, k, qW, u)
    elif k > 0:
        # make (q, u) the exact solution of the final working set
        if not _eqp_loops(G, hw, e, W, k, val, Lc, r0, qW, u):
            k = 0
            for i in range(nw):
                u[i] = -e[i]
    for i in range(nw):
        q[i] = 0.0
    for a in range(k):
        q[W[a]] = qW[a]
    for i in range(nw):
        wh[i] = -u[i] / hw[i]
        w[i] = min(max(wh[i], lb[i]), ub[i])
    done = False
    exact = False   # done with the exact solution of the working set W[:k] (factor in Lc)
    gbuf = np.empty(ny)
    rbuf = np.empty(nw)
    un_ref = np.empty(nw)
    if code == _OPTIMAL:
        # the exact solution of the working set W[:k] (factor in Lc): checked and, if rounding
        # leaves it short of the tolerance, refined on W below (not polished by GFDG)
        # (an overflow can leave it non-finite: then the GFDG phase and its fallback)
        for a in range(k):
            ia = W[a]
            w[ia] = min(max(val[ia], lb[ia]), ub[ia])
        done = True
        for i in range(nw):
            if not math.isfinite(w[i]):
                done = False
        exact = done
    # ---- GFDG phase --------------------------------------------------------
    if not done and code != _INFEASIBLE:
        q_prev = q.copy()
        u_prev = u.copy()
        qb = np.empty(nw)
        ubar = np.empty(nw)
        qn = np.empty(nw)
        un = np.empty(nw)
        kmom = 0
        while it < max_iter:
            it += 1
            beta = kmom / (kmom + 3.0)
            for i in range(nw):
                qb[i] = q[i] + beta * (q[i] - q_prev[i])
                ubar[i] = u[i] + beta * (u[i] - u_prev[i])
                wh[i] = -ubar[i] / hw[i]
                w[i] = min(max(wh[i], lb[i]), ub[i])
                qn[i] = w[i] - wh[i]
                rbuf[i] = qn[i] - qb[i]
            _mvT(AwT, rbuf, gbuf)
            gmax = 0.0
            for i in range(ny):
                gmax = _absmax(gmax, gbuf[i])
            if gmax <= tol_g:
                for i in range(nw):
                    q[i] = qb[i]
                    u[i] = ubar[i]
                done = True
                break
            _mvT(G, qn, un)
            dot = 0.0
            for i in range(nw):
                un[i] -= e[i]
                dot += (un[i] - ubar[i]) * (qn[i] - q[i])
            if restart and dot < 0.0:
                kmom = 0
            else:
                kmom += 1
            for i in range(nw):
                q_prev[i] = q[i]
                u_prev[i] = u[i]
                q[i] = qn[i]
                u[i] = un[i]
            if not math.isfinite(dot):
                break
    if not done:
        # the last point, or, if an overflow left it non-finite (also after a certificate of
        # the active-set phase), the primal point of q = 0 (y = -L^{-1} b)
        fin = True
        for i in range(nw):
            wh[i] = -u[i] / hw[i]
            w[i] = min(max(wh[i], lb[i]), ub[i])
            if not math.isfinite(w[i]):
                fin = False
        if not fin:
            for i in range(nw):
                q[i] = 0.0
                u[i] = -e[i]
                w[i] = _fallback_w(e[i], hw[i], lb[i], ub[i])
    # ---- outputs: eta_x' = Xq q + Xb b, y = P q - L^{-1} b, honest residual ----
    _recon(b, q, XqT, XbT, P, Linv, eta_x, y)
    z = np.empty(nx + nw)
    res, gap, f = _check(eta_x, w, y, b, AeqT, Hx, hx_diag, hx_is_diag, hw, z, gbuf)
    if done and exact and _final_code(code, res, gap, f, tol, bnorm) != _OPTIMAL:
        # iterative refinement on the working set (rounding of an ill-conditioned
        # problem): the EQP of W for the right-hand side -(A_eq z - b), w'_W held
        bneg = np.empty(ny)
        e2 = np.empty(nw)
        q2 = np.zeros(nw)
        dx = np.empty(nx)
        dy = np.empty(ny)
        for _ in range(2):
            for i in range(ny):
                bneg[i] = -gbuf[i]
            _mvT(P, bneg, e2)
            for a in range(k):
                r0[a] = -e2[W[a]]
            _cho_solve_inplace(Lc, k, r0, qW)
            _u_of_q(G, e2, W, k, qW, un_ref)
            for i in range(nw):
                q2[i] = 0.0
            for a in range(k):
                q2[W[a]] = qW[a]
            for i in range(nw):
                if not inW[i]:
                    w[i] = min(max(w[i] - un_ref[i] / hw[i], lb[i]), ub[i])
            _recon(bneg, q2, XqT, XbT, P, Linv, dx, dy)
            for i in range(nx):
                eta_x[i] += dx[i]
            for i in range(ny):
                y[i] += dy[i]
            res, gap, f = _check(eta_x, w, y, b, AeqT, Hx, hx_diag, hx_is_diag, hw, z, gbuf)
            if _final_code(code, res, gap, f, tol, bnorm) == _OPTIMAL:
                break
    code = _final_code(code, res, gap, f, tol, bnorm)
    _mvT(FinvT, w, eta_u)
    _mvT(U0FT, w, u0)
    ur = np.empty(m)
    _mvT(U0T, eur, ur)
    for i in range(m):
        u0[i] = min(max(u0[i] + ur[i], u_min[i]), u_max[i])
    for i in range(nx):
        eta_x[i] += exr[i]
    for i in range(nw):
        eta_u[i] += eur[i]
    return code, it, res, gap, f, bnorm, eta_x, eta_u, u0, y


#: the helpers the loop kernel calls, compiled with it (the tests run them as plain Python)
LOOP_HELPERS = ("_mvT", "_chol_rows", "_cho_solve_inplace", "_back_solve_inplace", "_u_of_q", "_recon",
                "_absmax", "_fallback_w", "_check", "_eqp_loops", "_final_code")

if HAVE_NUMBA:
    for _name in LOOP_HELPERS:
        globals()[_name] = _numba.njit(cache=True)(globals()[_name])
    _solve_compiled = _numba.njit(cache=True)(_solve_loops)
else:  # pragma: no cover
    _solve_compiled = None


class GFDGSolver:
    r"""GFDG with an exact active-set finish for (28)/(41) in the w-form.

    Parameters
    ----------
    qp : the problem structure from :func:`lmpc_cli.problem.build`; needs
        ``qp.hw`` (diagonal R and s Gauss-Laguerre or Gauss-Radau instants)
    tol : float, relative tolerance of the stopping test (module docstring)
    max_iter : int, total iterations (equality-constrained solves + GFDG steps)
    restart : bool, adaptive restart of the momentum (default True)
    warm : ``"keep"`` (default), ``"shift"`` or ``"zero"``: what :meth:`shift_warm` does
    max_active_set : int or None, budget of active-set solves (default 4 m s)
    backend : ``"auto"`` (compiled if numba is importable, else numpy),
        ``"numba"`` (compiled, error without numba) or ``"numpy"``

    Raises
    ------
    ConfigError : no diagonal w-form (``qp.hw is None``), rank-deficient
        equalities, or bad options.
    """

    name = "gfdg"

    def __init__(self, qp: QPStructure, tol: float = 1e-6, max_iter: int = 2000, *,
                 restart: bool = True, warm: str = "keep", max_active_set: int | None = None,
                 backend: str = "auto"):
        if qp.hw is None or qp.Finv is None or qp.Aeq is None:
            if qp.Finv is None:
                why = f"there are {qp.s_c} constraint instants for s = {qp.s}"
            elif qp.basis.rule == "explicit":
                why = "explicit constraint instants make the input Hessian in w non-diagonal"
            else:
                why = "a non-diagonal R makes the input Hessian in w non-diagonal"
            raise ConfigError(f"solver gfdg needs a diagonal input Hessian in w, but {why}; "
                              "use solver 'cvxpy'")
        try:
            tol = float(tol)
        except (TypeError, ValueError):
            raise ConfigError(f"solver.tol: expected a positive number, got {tol!r}") from None
        if not (math.isfinite(tol) and tol > 0):
            raise ConfigError(f"solver.tol: must be positive and finite, got {tol!r}")
        if isinstance(max_iter, bool) or int(max_iter) != max_iter or int(max_iter) < 1:
            raise ConfigError(f"solver.max_iter: must be a positive integer, got {max_iter!r}")
        if warm not in ("shift", "keep", "zero"):
            raise ConfigError(f"solver.warm: expected 'shift', 'keep' or 'zero', got {warm!r}")
        if backend not in ("auto", "numba", "numpy"):
            raise ConfigError(f"solver.backend: expected 'auto', 'numba' or 'numpy', got {backend!r}")
        if backend == "numba" and not HAVE_NUMBA:
            raise ConfigError("solver.backend: 'numba' requested but numba is not installed "
                              "(pip install numba, or use backend 'numpy')")
        self.qp = qp
        self.tol = tol
        self.max_iter = int(max_iter)
        self.restart = bool(restart)
        self.warm_mode = warm
        n, m, s = qp.n, qp.m, qp.s
        nx, nw = n * s, m * s
        self.max_as = int(4 * nw if max_active_set is None else max_active_set)
        self.backend = "numba" if (backend != "numpy" and HAVE_NUMBA) else "numpy"
        C = np.ascontiguousarray
        Aeq = C(qp.Aeq, dtype=float)
        Ax, Aw = Aeq[:, :nx], C(Aeq[:, nx:])
        Hx = C(qp.Hx, dtype=float)
        self._hx_is_diag = bool(np.count_nonzero(Hx - np.diag(np.diag(Hx))) == 0)
        if self._hx_is_diag:
            Hxi = np.diag(1.0 / np.diag(Hx))
        else:
            Hxi = np.linalg.inv(Hx)
            Hxi = 0.5 * (Hxi + Hxi.T)
        hw = C(qp.hw, dtype=float)
        # the metric L = A_eq H^{-1} A_eq^T of the dual, factored once
        L = Ax @ Hxi @ Ax.T + (Aw / hw) @ Aw.T
        # A_eq needs full row rank, else (6)-(7) have no solution for most x0
        # (e.g. n s + n > n s + m s, i.e. m s < n); scaled so that the test is unit-free
        dL = 1.0 / np.sqrt(np.diag(L))
        Ls = dL[:, None] * L * dL[None, :]
        try:
            cf = scipy.linalg.cho_factor(0.5 * (L + L.T), lower=True)
            rank_ok = np.linalg.cond(Ls) < 1e12
        except np.linalg.LinAlgError:
            rank_ok = False
        if not rank_ok:
            raise ConfigError(f"solver gfdg: the equality constraints (6)-(7) are rank deficient "
                              f"({Aeq.shape[0]} rows, {Aeq.shape[1]} unknowns): the problem has no "
                              f"solution for most x0; increase basis.s (m s >= n at least)")
        Linv = scipy.linalg.cho_solve(cf, np.eye(L.shape[0]))
        self.Linv = C(0.5 * (Linv + Linv.T))
        self.P = C(self.Linv @ Aw)                      # L^{-1} A_w
        G = Aw.T @ self.P                               # A_w^T L^{-1} A_w
        self.G = C(0.5 * (G + G.T))
        self.Aw, self.AwT = Aw, C(Aw.T)
        self.hw = hw
        self.Aeq, self.AeqT = Aeq, C(Aeq.T)
        self.Hx, self._hx_diag = Hx, C(np.diag(Hx))
        Xq = -Hxi @ Ax.T @ self.P                       # eta_x' = Xq q + Xb b
        Xb = Hxi @ Ax.T @ self.Linv
        self._Xq, self._XqT = C(Xq), C(Xq.T)
        self._Xb, self._XbT = C(Xb), C(Xb.T)
        self.Finv, self._FinvT = C(qp.Finv), C(qp.Finv.T)
        U0F = qp.U0 @ qp.Finv
        self._U0F, self._U0FT = C(U0F), C(U0F.T)
        self._U0, self._U0T = C(qp.U0), C(qp.U0.T)
        self.u_min, self.u_max = C(qp.u_min, dtype=float), C(qp.u_max, dtype=float)
        self._shift_cache: dict[float, np.ndarray] = {}
        self._zeros_y = np.zeros(Aeq.shape[0])
        self._zeros_u = np.zeros(nw)
        self._cargs = None
        if self.backend == "numba":
            self._cargs = self._kernel_args()
            _compile_for(self)
        self._sizes = (nx, n, nw, nw, nx, nw)

    # ------------------------------------------------------------------
    def solve(self, data: StageData, warm: np.ndarray | None = None) -> SolveResult:
        r"""Solve (28)/(41) for one step.

        Parameters
        ----------
        data : per-step vectors from :func:`lmpc_cli.problem.stage_data`
        warm : (n s + n,) dual y of a previous solve (see :meth:`shift_warm`), or None

        Returns
        -------
        SolveResult with absolute ``eta_x``, ``eta_u``; ``dual`` is the
        multiplier y of ``A_eq z = b``; ``residual`` is ``||A_eq z - b||_inf``;
        ``iterations`` counts equality-constrained solves plus GFDG steps.

        Raises
        ------
        RunTimeFailure : the stage data contain NaN or inf.
        """
        arrs = (data.b_dyn, data.b_0, data.lb, data.ub, data.eta_x_ref, data.eta_u_ref)
        if self._cargs is not None:
            use = warm is not None
            wv = warm if use else self._zeros_y
            if not _kernel_arrays(arrs + (wv,)):
                # only the type the kernel was compiled for in __init__: no compilation in the loop
                self._check_shapes(arrs, warm)
                arrs = tuple(np.array(a, dtype=np.float64) for a in arrs)
                wv = np.array(wv, dtype=np.float64)
            out = _solve_compiled(*arrs, wv, use, *self._cargs)
            code, it, res, gap, f, bnorm, eta_x, eta_u, u0, y = out
            if code == _BADSHAPE:
                self._check_shapes(arrs, warm)
            if code == _NONFINITE:
                raise RunTimeFailure(_NONFINITE_MSG)
            return SolveResult(_status_name(code), eta_x, eta_u, u0, it, res, y)
        self._check_shapes(arrs, warm)
        return self._solve_numpy(data, warm)

    def _kernel_args(self) -> tuple:
        """The loop kernel's arguments after the stage data and the warm start: the problem's
        matrices and the options (``_solve_loops``' signature from ``P`` on)."""
        return (self.P, self.G, self.AwT, self.Aw, self.Linv, self._XqT, self._XbT, self.AeqT, self.Hx,
                self._hx_diag, self._hx_is_diag, self.hw, self._FinvT, self._U0FT, self._U0T,
                self.u_min, self.u_max, self.max_iter, self.max_as, self.tol, self.restart)

    def _check_shapes(self, arrs: tuple, warm: np.ndarray | None) -> None:
        sizes = self._sizes
        if any(np.shape(a) != (nsz,) for a, nsz in zip(arrs, sizes)):
            raise ConfigError(f"solver gfdg: stage data of shapes {[np.shape(x) for x in arrs]} "
                              f"do not match this problem (expected lengths {list(sizes)})")
        if warm is not None and np.shape(warm) != self._zeros_y.shape:
            raise ConfigError(f"solver gfdg: warm start of shape {np.shape(warm)}, expected "
                              f"{self._zeros_y.shape} (the dual of a solve of the same problem)")

    def _status(self, code: int, res: float, gap: float, f: float, bnorm: float) -> str:
        return _status_name(_final_code(code, res, gap, f, self.tol, bnorm))

    def _solve_numpy(self, data: StageData, warm: np.ndarray | None) -> SolveResult:
        b = np.concatenate((data.b_dyn, data.b_0))
        use_warm = warm is not None
        u_warm = self.Aw.T @ warm if use_warm else self._zeros_u
        bnorm = max(1.0, float(np.max(np.abs(b)))) if np.all(np.isfinite(b)) else np.inf
        code, q, u, w, it, W = _kernel(
            b, data.lb, data.ub, u_warm, use_warm, self.Linv, self.G, self.Aw,
            self.hw, self.max_iter, self.max_as, 1e-3 * self.tol, self.tol * bnorm, self.restart)
        if code == _NONFINITE:
            raise RunTimeFailure(_NONFINITE_MSG)

        def recon(bv, qv):
            return self._Xq @ qv + self._Xb @ bv, self.P @ qv - self.Linv @ bv

        def check(eta_x, w, y):
            g = self.Aeq @ np.concatenate((eta_x, w)) - b
            f = 0.5 * float(eta_x @ (self.Hx @ eta_x) + (self.hw * w) @ w)
            return g, float(np.max(np.abs(g))), abs(float(y @ g)), f

        eta_x, y = recon(b, q)
        g, res, gap, f = check(eta_x, w, y)
        if W is not None and self._status(code, res, gap, f, bnorm) != "optimal":
            # iterative refinement on the working set, as in the compiled kernel
            free = np.ones(w.size, dtype=bool)
            free[W] = False
            S = np.diag(self.hw[W]) - self.G[np.ix_(W, W)]
            for _ in range(2):
                e2 = self.P.T @ (-g)
                q2 = np.zeros_like(q)
                if W.size:
                    q2[W] = np.linalg.solve(S, -e2[W])
                u2 = self.G @ q2 - e2
                w = w.copy()
                w[free] = np.clip(w[free] - u2[free] / self.hw[free], data.lb[free], data.ub[free])
                dx, dy = recon(-g, q2)
                eta_x, y = eta_x + dx, y + dy
                g, res, gap, f = check(eta_x, w, y)
                if self._status(code, res, gap, f, bnorm) == "optimal":
                    break
        u0 = np.clip(self._U0F @ w + self._U0 @ data.eta_u_ref, self.u_min, self.u_max)
        return SolveResult(self._status(code, res, gap, f, bnorm), eta_x + data.eta_x_ref,
                           self.Finv @ w + data.eta_u_ref, u0, int(it), res, y)

    def shift_warm(self, dual: np.ndarray | None, dt: float) -> np.ndarray | None:
        r"""The warm start after time advances by ``dt`` s.

        Parameters
        ----------
        dual : (n s + n,) the ``dual`` of the previous :class:`SolveResult`, or None
        dt : float, s, the time between the two solves (the sampling time)

        Modes (``warm=`` of the constructor):

        * ``"keep"`` (default): y unchanged. Its clipping pattern under the
          new bounds is the first working set of the next solve.
        * ``"shift"``: y mapped so that the inner minimizer follows the
          primal shift of eq. (27), ``z -> T z`` with ``T = diag(I_n kron S,
          F (I_m kron S) F^{-1})``, ``S = expm(M_lambda^T dt)``, in the least
          squares sense of the metric H^{-1} (exact when no bound is active):

          .. math:: y^+ = L^{-1} A_{eq} T H^{-1} A_{eq}^T y

        * ``"zero"``: None (every solve cold).

        Measured (``lmpc bench``, Flying Platform regulation at 100 Hz, 20
        runs of 2 s, a third of the steps saturated; times on a loaded 2-core
        machine): keep 5 iterations p99 (about 10-13 us median, 50-90 us p99
        when the machine is quiet); shift 27 iterations p99; zero 29. The
        active set at the sampling instants changes little in 10 ms, while
        the least-squares shift of y misplaces the bounds that are active,
        so ``keep`` is the default.
        """
        if dual is None or self.warm_mode == "zero":
            return None
        if self.warm_mode == "keep":
            return dual
        key = round(float(dt), 12)
        W = self._shift_cache.get(key)
        if W is None:
            W = self._shift_matrix(float(dt))
            self._shift_cache[key] = W
        return W @ dual

    def _shift_matrix(self, dt: float) -> np.ndarray:
        qp = self.qp
        n, m, s = qp.n, qp.m, qp.s
        nx = n * s
        S = basis.shift(s, qp.basis.lam, dt)
        Tx = np.kron(np.eye(n), S)
        Tw = qp.F @ np.kron(np.eye(m), S) @ qp.Finv
        T = scipy.linalg.block_diag(Tx, Tw)
        Hxi = np.linalg.inv(qp.Hx)
        HinvAT = np.vstack([Hxi @ self.Aeq[:, :nx].T, self.Aw.T / self.hw[:, None]])
        return np.ascontiguousarray(self.Linv @ self.Aeq @ T @ HinvAT)


_NONFINITE_MSG = ("solver gfdg: the stage data are not finite "
                  "(NaN or inf in the state estimate or the reference)")


_FLOAT64 = np.dtype(np.float64)


def _kernel_arrays(arrs: tuple) -> bool:
    """Whether every array of ``arrs`` is of the one type the compiled kernel is called with:
    1-D float64, C-contiguous, aligned, writable (numba types arrays by dtype, layout,
    alignment and writability; any other would make it compile a new specialization)."""
    for a in arrs:
        if type(a) is not np.ndarray or a.dtype != _FLOAT64 or a.ndim != 1 or not a.flags.carray:
            return False
    return True


def _compile_for(solver: GFDGSolver) -> None:
    """Compile (or load from numba's cache, or find in memory) the kernel for this solver's
    argument types now, by one solve of zero data.

    A first solve in the control loop would otherwise pay the compilation (about 8 s, once
    per machine; loading the cache takes a fraction of a second, once per process).
    :meth:`GFDGSolver.solve` then calls the kernel with arrays of these types only
    (:func:`_kernel_arrays`; it converts any other), so no compilation happens later.
    Nothing is disabled: other callers of ``_solve_compiled`` are not affected.
    """
    qp = solver.qp
    nx, nw = qp.n * qp.s, qp.m * qp.s
    z = np.zeros
    _solve_compiled(z(nx), z(qp.n), -np.ones(nw), np.ones(nw), z(nx), z(nw), solver._zeros_y,
                    False, *solver._cargs)
