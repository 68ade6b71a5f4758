r"""Trajectory generation, Section III: eqs. (13)-(24), and replanning (40).

For each interval j = 0, ..., N-1 (length T) the desired trajectory, shifted by
the offsets x_b,j, is fitted over a window of N_pred intervals by feasible
Laguerre trajectories, solving (19) subject to the dynamics (20) (or (40) with
a learned disturbance), the continuity constraints (21)-(22) (replaced by (24)
for j = 0) and the sampled input box (23). Only the first interval of each
window is kept in the plan.

Implementation: since A_x is invertible (no eigenvalue of A at -lambda), the
dynamics constraint (20)/(40) is eliminated exactly,

.. math:: \eta_{x,ref,j} = S_u \eta_{u,ref,j} + S_v \eta_{v,j}, \quad
          S_u = -A_x^{-1} B_u,\; S_v = -A_x^{-1} G_v,

leaving a strictly convex QP in eta_u with (21)/(24), (22) as equalities and
(23) as bounds. Without active bounds it is one KKT solve; otherwise cvxpy
(Clarabel) solves it and the active set it finds is polished by an exact KKT
solve, so all equalities hold to rounding error.

With ``beta > 0`` the integrand of (13) is weighted by e^{-2 beta t}, which
keeps the problem's form (Gramian and projections of the weighted basis; see
docs/generation.md); ``beta = 0`` is the paper's fit.

Cost: every interval touches only the desired samples inside its window
(found by bisection, :class:`_WindowLookup`), so generation time is linear in
the number of intervals N; N above ``max_intervals`` (default
:data:`lmpc_cli.config.MAX_INTERVALS`) is refused before any work.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
import warnings
from typing import Callable

import numpy as np
import scipy.linalg

from . import basis
from .artifacts import Learned, Plan
from .config import MAX_INTERVALS, ExperimentConfig
from .errors import ArtifactError, ConfigError, InfeasibleError
from .learn import disturbance_at
from .problem import dynamics_matrices
from .trajectories import Desired

#: the Laguerre polynomials of 2 lambda t (degree s - 1) must stay below 1e300 over the window, or
#: the basis overflows (lambda of 1e76 1/s): (s - 1) log10(2 lambda N_pred T) <= this
POLY_DIGITS_MAX = 300.0

#: calls of ``progress`` per generation, at most (plus one after the last interval)
PROGRESS_STEPS = 200


def generate(cfg: ExperimentConfig, learned: Learned | None = None,
             progress: Callable[[int, int], None] | None = None,
             max_intervals: int | None | str = "config") -> Plan:
    """Generate the feasible plan of a config, interval by interval.

    Parameters
    ----------
    cfg : the validated experiment configuration
    learned : an ``lmpc.learned`` estimate; its eta_v enters the dynamics as (40)
    progress : optional callable(done, total): called every N / PROGRESS_STEPS intervals
        (rounded up) and after the last one
    max_intervals : refuse plans of more intervals than this (None: no limit); by default
        ``cfg.generation.max_intervals`` (default :data:`lmpc_cli.config.MAX_INTERVALS`)

    Raises
    ------
    ConfigError : the trajectory needs more than ``max_intervals`` intervals
    InfeasibleError : naming the interval and the binding constraint
    """
    t_start = time.perf_counter()
    model, b, gen = cfg.model, cfg.basis, cfg.generation
    n, m, nv, s, lam = model.n, model.m, model.nv, b.s, b.lam
    T, N_pred, Ts = gen.T, gen.N_pred, cfg.controller.Ts
    desired = cfg.trajectory.desired(model.state_names)
    steps = int(round(T / Ts))
    N = plan_intervals(desired.duration, T)
    if max_intervals == "config":
        max_intervals = gen.max_intervals
    check_size(N, T, max_intervals, cfg.source)
    lookup = _WindowLookup(desired)
    spec = lookup.specified
    Q_bar = gen.Q_bar.copy()
    Q_bar[~spec, :] = 0.0
    Q_bar[:, ~spec] = 0.0
    offsets = np.array([i for i in model.offset_states() if spec[i]], dtype=int)

    W = N_pred * T
    check_basis_range(s, lam, W)
    J = basis.gramian(s, lam, W, gen.beta)
    A_x, B_u, G_v = dynamics_matrices(model, s, lam)
    S_u = -np.linalg.solve(A_x, B_u)
    S_v = -np.linalg.solve(A_x, G_v)
    QJ = np.kron(Q_bar, J)
    H = S_u.T @ QJ @ S_u + np.kron(gen.R_bar, J)
    H = 0.5 * (H + H.T)
    E0 = np.kron(np.eye(n), basis.tau0(s, lam)[None, :])
    U0 = np.kron(np.eye(m), basis.tau0(s, lam)[None, :])
    ET = np.kron(np.eye(n), basis.tau(T, s, lam)[None, :])
    UT = np.kron(np.eye(m), basis.tau(T, s, lam)[None, :])
    T_c = np.atleast_2d(basis.tau(b.t_c, s, lam))
    F = np.kron(np.eye(m), T_c)
    lb, ub = np.repeat(model.u_min, T_c.shape[0]), np.repeat(model.u_max, T_c.shape[0])

    eta_v_all = np.zeros((N, nv * s))
    if learned is not None:
        check_learned(learned, cfg, N * steps)
        eta_v_all = np.asarray(disturbance_at(learned.eta_v, learned.T_v, np.arange(N) * T, s, lam))

    x0_des = np.nan_to_num(desired.x[0], nan=0.0)
    every = max(1, -(-N // PROGRESS_STEPS))
    parts = (N, n, m, s, lam, T, W, gen.beta, lookup, offsets, Q_bar, QJ, S_u, S_v, H, E0, U0, ET, UT, F,
             eta_v_all, x0_des, model, b.t_c)
    eta_x, eta_u, x_b, n_box = _intervals(parts, lb, ub, progress, every)

    t = np.arange(N * steps) * Ts
    x, u = sample_plan(eta_x, eta_u, x_b, T, t, s, lam)
    d_x = desired.at(t)
    weight = np.diag(Q_bar).copy()
    plan = Plan(model, s, lam, b.t_c.copy(), b.rule, T, N_pred, Ts, eta_x, eta_u, eta_v_all, x_b, t, x, u,
                t.copy(), d_x, weight, cfg.to_yaml())
    stats = verify_plan(plan)
    stats.update(fit_errors(plan, desired))
    stats["intervals_with_active_box"] = n_box
    stats["generation_time_s"] = time.perf_counter() - t_start
    stats["beta"] = gen.beta
    stats["t_task_start"], stats["t_task_end"] = desired.t_task
    stats["learned"] = learned is not None
    free_fit = None  # the fit without the input box: where the box was active, what the basis resolves
    if n_box:
        try:
            fx, fu, fb, _ = _intervals(parts, np.full_like(lb, -np.inf), np.full_like(ub, np.inf), None, every)
            free = sample_plan(fx, fu, fb, T, t, s, lam)[0]
            free_fit = fit_errors(dataclasses.replace(plan, x=free), desired)["rms_fit"]
        except InfeasibleError:
            free_fit = None
    stats["warnings"] = json.dumps(plan_warnings(plan, cfg, desired, stats, free_fit))
    return Plan(**{**plan.__dict__, "stats": stats})


def _intervals(parts: tuple, lb: np.ndarray, ub: np.ndarray, progress: Callable[[int, int], None] | None,
               every: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The QP of every interval, in order (the loop of :func:`generate`): eta_x, eta_u, x_b and
    the number of intervals with an active input box. ``lb``, ``ub``: the sampled box (23)
    (infinite: the fit without it)."""
    (N, n, m, s, lam, T, W, beta, lookup, offsets, Q_bar, QJ, S_u, S_v, H, E0, U0, ET, UT, F,
     eta_v_all, x0_des, model, t_c) = parts
    eta_x = np.zeros((N, n * s))
    eta_u = np.zeros((N, m * s))
    x_b = np.zeros((N, n))
    n_box = 0
    for j in range(N):
        t_j = j * T
        x_b[j, offsets] = lookup.at(np.array([t_j + W]))[0, offsets]
        Xbar = _window_projection(lookup, t_j, W, x_b[j], s, lam, beta)  # (n, s)
        c_x = (Q_bar @ Xbar).reshape(-1)  # (Q_bar kron I_s) vec(Xbar)
        ev = eta_v_all[j]
        f = S_u.T @ (QJ @ (S_v @ ev) - c_x)
        if j == 0:
            C = E0 @ S_u
            d = x0_des - x_b[0] - E0 @ (S_v @ ev)  # (24)
        else:
            x_end = ET @ eta_x[j - 1] + x_b[j - 1]
            u_end = UT @ eta_u[j - 1]
            C = np.vstack([E0 @ S_u, U0])
            d = np.concatenate([x_end - x_b[j] - E0 @ (S_v @ ev), u_end])  # (21), (22)
        eu = _solve_interval(H, f, C, d, F, lb, ub)
        if eu is None or np.any(F @ eu > ub + 1e-9) or np.any(F @ eu < lb - 1e-9):
            raise InfeasibleError(_diagnose(C, d, F, lb, ub, j, t_j, model, t_c, H, (s, lam, W, beta)))
        n_box += int(np.any(np.isclose(F @ eu, lb, atol=1e-9) | np.isclose(F @ eu, ub, atol=1e-9)))
        eta_u[j] = eu
        eta_x[j] = S_u @ eu + S_v @ ev
        if progress is not None and ((j + 1) % every == 0 or j + 1 == N):
            progress(j + 1, N)
    return eta_x, eta_u, x_b, n_box


#: ``generate`` warns when the input box (23) is active in more than this share of the intervals:
#: the plan then rides the actuator limits most of the time, with no margin left for the tracker
WARN_BOX_SHARE = 0.5
#: ... when a specified state's fit RMS over the task is more than this many times the fit of the
#: same generation without the input box (what the basis and the dynamics resolve) ...
WARN_FIT_RATIO = 10.0
#: ... and more than this share of that state's excursion over the task (max - min of the desired
#: samples): a miss of a tenth of a millimetre on a 20 cm circle is no reason to warn
WARN_FIT_SHARE = 0.01
#: ... or, whatever the cause, when a specified state's fit RMS over the task is more than this share
#: of its excursion: the plan is then not the desired path (a 20 cm circle missed by 2 cm RMS)
WARN_FIT_OFF = 0.1
#: ... when the plan's inputs leave the box between the constraint instants by more than this
#: share of the input's range u_max - u_min (the box holds only at the instants t_i of (23))
WARN_BETWEEN_SHARE = 0.05


def plan_warnings(plan: Plan, cfg: ExperimentConfig, desired: Desired, stats: dict,
                  free_fit: np.ndarray | None = None) -> list[str]:
    """What is implausible about a plan's settings, one line each, naming the config key
    (docs/config.md, "What generate warns about"; ``lmpc generate --strict`` refuses them).

    ``free_fit``: the RMS fit per specified state without the input box (None: the box was
    never active, the fit is the free one).
    """
    out: list[str] = []
    gen, model = cfg.generation, cfg.model
    t0, t1 = desired.t_task
    task = (t1 - t0) if t1 > t0 else desired.duration
    W = gen.N_pred * gen.T
    if gen.T > task:
        out.append(f"generation.T: one interval ({gen.T:g} s) is longer than the task ({task:g} s)")
    elif W > desired.duration:
        out.append(f"generation.N_pred: the window N_pred T = {gen.N_pred} x {gen.T:g} s = {W:g} s is longer "
                   f"than the whole trajectory ({desired.duration:g} s with lead-in and lead-out)")
    n_box = int(stats.get("intervals_with_active_box", 0))
    if n_box > WARN_BOX_SHARE * plan.N:
        out.append(f"model.u_min/u_max: the input box (23) is active in {n_box} of {plan.N} intervals "
                   f"({100 * n_box / plan.N:.0f}%, above {100 * WARN_BOX_SHARE:.0f}%): the trajectory asks "
                   "for more than the inputs give")
    spec = np.flatnonzero(desired.specified)
    names, units = model.state_names, model.state_units
    task_mask = (plan.t >= t0 - 1e-9) & (plan.t <= t1 + 1e-9)
    missed: set[int] = set()
    if free_fit is not None and spec.size:
        fit = np.asarray(stats["rms_fit"], dtype=float)
        d = plan.desired_x[task_mask][:, spec]
        excursion = np.ptp(d, axis=0) if d.size else np.zeros(spec.size)
        scale = np.where(excursion > 0, excursion, max(float(np.max(excursion, initial=0.0)), 0.0))
        for k, i in enumerate(spec):
            if fit[k] > WARN_FIT_RATIO * free_fit[k] and fit[k] > WARN_FIT_SHARE * scale[k]:
                ratio = f"{fit[k] / free_fit[k]:.0f}x" if free_fit[k] > 0 else "far above"
                out.append(f"trajectory: the plan misses {names[i]} by {fit[k]:.3g} {units[i]} RMS over the task, "
                           f"{ratio} the {free_fit[k]:.3g} {units[i]} the basis fits without the input box "
                           f"(the box binds; the desired {names[i]} spans {excursion[k]:.3g} {units[i]})")
                missed.add(i)
    if spec.size:
        fit = np.asarray(stats["rms_fit"], dtype=float)
        d = plan.desired_x[task_mask][:, spec]
        excursion = np.ptp(d, axis=0) if d.size else np.zeros(spec.size)
        for k, i in enumerate(spec):
            if i not in missed and excursion[k] > 0 and fit[k] > WARN_FIT_OFF * excursion[k]:
                out.append(f"trajectory: the plan misses {names[i]} by {fit[k]:.3g} {units[i]} RMS over the task, "
                           f"{100 * fit[k] / excursion[k]:.0f}% of the {excursion[k]:.3g} {units[i]} the desired "
                           f"{names[i]} spans (above {100 * WARN_FIT_OFF:.0f}%)")
    tg = np.arange(0.0, plan.T, 1e-3)
    ug = np.einsum("ks,jms->jkm", basis.tau(tg, plan.s, plan.lam), plan.eta_u.reshape(plan.N, model.m, plan.s))
    viol = np.max(np.maximum(np.maximum(model.u_min - ug, ug - model.u_max), 0.0), axis=(0, 1))  # (m,)
    share = viol / (model.u_max - model.u_min)
    a = int(np.argmax(share))
    if share[a] > WARN_BETWEEN_SHARE:
        out.append(f"basis.t_constraints: the plan's {model.input_names[a]} leaves the box by up to {viol[a]:.3g} "
                   f"{model.input_units[a]} between the constraint instants ({100 * share[a]:.0f}% of its range, "
                   f"above {100 * WARN_BETWEEN_SHARE:.0f}%)")
    zero = [names[i] for i in spec if gen.Q_bar[i, i] == 0.0]
    if zero:
        out.append(f"generation.Q_bar: zero weight on the specified state(s) {', '.join(zero)}: the plan ignores "
                   "the desired trajectory there")
    zero_q = [names[i] for i in spec if cfg.controller.Q[i, i] == 0.0]
    if zero_q:
        out.append(f"controller.Q: zero weight on the specified state(s) {', '.join(zero_q)}: the tracker ignores "
                   "the plan there")
    return out


def check_basis_range(s: int, lam: float, W: float) -> None:
    """Refuse a basis that cannot be evaluated over the window ``W = N_pred T`` (s): the Laguerre
    polynomials of 2 lambda t in (2), of degree s - 1, grow like (2 lambda t)^(s - 1), so
    ``(s - 1) log10(max(2 lambda W, 1)) > POLY_DIGITS_MAX`` means they overflow there (up to
    2 lambda t = 1 they stay below e^(1/2) in magnitude, |L_k(x)| <= e^(x/2), whatever s)."""
    if (s - 1) * math.log10(max(2.0 * lam * W, 1.0)) > POLY_DIGITS_MAX:
        raise ConfigError(f"basis.lambda: {lam:g} 1/s is too fast for the window N_pred T = {W:g} s (lambda N_pred T "
                          f"= {lam * W:.3g}): its {s} Laguerre functions cannot be evaluated over it (the polynomials "
                          f"of 2 lambda t reach 1e{POLY_DIGITS_MAX:.0f}); lower basis.lambda (the paper: 5 1/s for a "
                          "1.25 s window)")


def plan_intervals(duration: float, T: float) -> int:
    """N, the intervals of length T a plan of a ``duration`` s trajectory has (at least one);
    the plan then has K = N T / Ts samples."""
    return max(int(math.ceil(duration / T - 1e-9)), 1)


def check_learned(learned: Learned, cfg: ExperimentConfig, K: int) -> None:
    """Refuse a learned estimate that belongs to another model, basis or trajectory."""
    model = cfg.model
    if learned.model_fingerprint != model.fingerprint() or learned.G.shape != model.G.shape \
            or not np.allclose(learned.G, model.G):
        raise ArtifactError("disturbance: learned for another model (A, B, G or bounds differ)")
    if learned.s != cfg.basis.s or not np.isclose(learned.lam, cfg.basis.lam):
        raise ArtifactError(f"disturbance: learned with s={learned.s}, lambda={learned.lam:g}; "
                            f"this config has s={cfg.basis.s}, lambda={cfg.basis.lam:g}")
    if not np.isclose(learned.Ts, cfg.controller.Ts):
        raise ArtifactError(f"disturbance: learned at Ts={learned.Ts:g}, this config has Ts={cfg.controller.Ts:g}")
    if learned.v_mean.shape[0] != K:
        raise ArtifactError(f"disturbance: learned on a trajectory of {learned.v_mean.shape[0]} samples, "
                            f"this plan has {K}")


def check_size(N: int, T: float, max_intervals: int | None, source: str = "config") -> None:
    """Refuse a plan of more than ``max_intervals`` intervals before any work (None: no limit)."""
    if max_intervals is not None and N > max_intervals:
        raise ConfigError(f"{source}: trajectory: {N} intervals of T = {T:g} s ({N * T:g} s) exceed the "
                          f"limit of {max_intervals} intervals ({max_intervals * T:g} s); shorten the "
                          "trajectory or raise the limit (generation.max_intervals)")


class _WindowLookup:
    """The desired trajectory prepared for one lookup per interval in O(log K + samples used).

    :meth:`Desired.at` scans every sample on each call (the ``specified`` mask, and
    strided columns copied for ``np.interp``), which made generation quadratic in the
    duration. Here the mask and the contiguous columns are computed once; ``at``
    interpolates exactly as :meth:`Desired.at` (the same ``np.interp`` on the same
    values), and ``inside`` bisects for the samples strictly inside a window.
    """

    def __init__(self, desired: Desired):
        self.t = np.ascontiguousarray(desired.t, dtype=float)
        self.n = desired.x.shape[1]
        self.specified = desired.specified
        self.idx = np.flatnonzero(self.specified)
        self.cols = [np.ascontiguousarray(desired.x[:, i], dtype=float) for i in self.idx]

    def at(self, t: np.ndarray) -> np.ndarray:
        """Linear interpolation at times ``t`` (held beyond the ends): (len(t), n), NaN where unspecified."""
        t = np.asarray(t, dtype=float)
        out = np.full((t.size, self.n), np.nan)
        for i, col in zip(self.idx, self.cols):
            out[:, i] = np.interp(t, self.t, col)
        return out

    def inside(self, a: float, b: float) -> np.ndarray:
        """The sample times in the open interval (a, b) (``self.t`` is strictly increasing)."""
        lo = int(np.searchsorted(self.t, a, side="right"))
        hi = int(np.searchsorted(self.t, b, side="left"))
        return self.t[lo:max(lo, hi)]


def _window_projection(desired: _WindowLookup, t_j: float, W: float, x_b: np.ndarray,
                       s: int, lam: float, beta: float) -> np.ndarray:
    r"""(n, s) rows ``int_0^W e^{-2 beta t} xbar_j,i(t) tau(t) dt`` for the specified states, eq. (16).

    ``xbar_j(t) = x_des(t + jT) - x_b,j`` (Section III), linear between the
    desired samples and held after the last one; zero rows for unspecified states.
    """
    eps = 1e-9 * max(1.0, t_j + W)  # keep samples off the ends: t - t_j must stay increasing
    inside = desired.inside(t_j + eps, t_j + W - eps)
    tw = np.concatenate([[t_j], inside, [t_j + W]])
    xw = desired.at(tw)
    out = np.zeros((desired.n, s))
    idx = desired.idx
    if idx.size:
        out[idx] = basis.piecewise_linear_projection(tw - t_j, xw[:, idx] - x_b[idx], s, lam, beta)
    return out


def _solve_interval(H, f, C, d, F, lb, ub) -> np.ndarray | None:
    """Solve min 1/2 e^T H e + f^T e s.t. C e = d, lb <= F e <= ub; None if infeasible.

    Without active bounds: one KKT solve. Otherwise the equalities are
    eliminated on the null space of C (``e = e_p + Z y``, so they hold to
    rounding error whatever the QP solver's accuracy), the box-constrained QP
    in y is solved by cvxpy/Clarabel, and its active set is polished by an
    exact KKT solve.
    """
    e = _kkt(H, f, C, d)
    if e is not None and np.all(F @ e <= ub + 1e-10) and np.all(F @ e >= lb - 1e-10):
        return e
    import cvxpy as cp

    e_p = np.linalg.lstsq(C, d, rcond=None)[0]
    if np.max(np.abs(C @ e_p - d)) > 1e-8 * max(1.0, float(np.max(np.abs(d)))):
        return None
    Z = scipy.linalg.null_space(C)
    Hr = Z.T @ H @ Z
    Hr = 0.5 * (Hr + Hr.T)
    fr = Z.T @ (H @ e_p + f)
    Fr, c0 = F @ Z, F @ e_p
    y = cp.Variable(Z.shape[1])
    scale = max(1.0, float(np.max(np.abs(ub - lb))))
    for widen in (0.0, 1e-9 * scale):  # Clarabel may call a box met to rounding error infeasible
        prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(y, cp.psd_wrap(Hr)) + fr @ y),
                          [Fr @ y <= ub - c0 + widen, Fr @ y >= lb - c0 - widen])
        try:
            with warnings.catch_warnings():  # "Solution may be inaccurate": judged below, not leaked
                warnings.simplefilter("ignore", UserWarning)
                prob.solve(solver=cp.CLARABEL)
        except cp.error.SolverError:
            continue
        if y.value is not None and prob.status in ("optimal", "optimal_inaccurate"):
            break
    else:
        return None
    e = e_p + Z @ np.asarray(y.value)
    # polish: fix the active bounds and solve the KKT system exactly
    w = F @ e
    at_lb = np.abs(w - lb) <= 1e-6 * scale
    at_ub = np.abs(w - ub) <= 1e-6 * scale
    Ca = np.vstack([C, F[at_lb], F[at_ub]])
    da = np.concatenate([d, lb[at_lb], ub[at_ub]])
    ep = _kkt(H, f, Ca, da)
    if ep is not None and np.all(F @ ep <= ub + 1e-10) and np.all(F @ ep >= lb - 1e-10):
        return ep
    # keep the null-space solution, moved the last bit inside the box along Z
    viol = np.maximum(w - ub, lb - w)
    if np.max(viol) <= 0:
        return e
    dy = np.linalg.lstsq(Fr, np.clip(w, lb, ub) - w, rcond=None)[0]
    return e + Z @ dy


def _kkt(H: np.ndarray, f: np.ndarray, C: np.ndarray, d: np.ndarray) -> np.ndarray | None:
    """Exact solution of the equality-constrained QP, or None if C is rank deficient."""
    k = C.shape[0]
    K = np.block([[H, C.T], [C, np.zeros((k, k))]])
    rhs = np.concatenate([-f, d])
    tol = 1e-8 * max(1.0, float(np.max(np.abs(rhs))))
    try:
        sol = np.linalg.solve(K, rhs)
    except np.linalg.LinAlgError:
        sol = None
    if sol is None or not np.all(np.isfinite(sol)) or np.max(np.abs(K @ sol - rhs)) > tol:
        # nearly singular H (large s with a strongly weighted window): least squares
        sol = np.linalg.lstsq(K, rhs, rcond=None)[0]
        if not np.all(np.isfinite(sol)) or np.max(np.abs(K @ sol - rhs)) > tol:
            return None
    return sol[: H.shape[0]]


#: an unweighted Gramian of the basis over the window worse conditioned than this: the Laguerre
#: functions are nearly linearly dependent there (lambda too slow for the window, or s too large)
GRAMIAN_COND_MAX = 1e10


def _ill_conditioned(j: int, t_j: float, H: np.ndarray, basis_of: tuple) -> str:
    """Name the setting behind an ill-conditioned fit: basis.lambda (or s) when the basis itself is
    nearly dependent over the window, else generation.beta or basis.s."""
    s, lam, W, beta = basis_of
    head = f"interval j={j} (t = {t_j:.3f} s): the fit (19) is numerically ill-conditioned"
    cond0 = float(np.linalg.cond(basis.gramian(s, lam, W, 0.0)))
    if cond0 > GRAMIAN_COND_MAX:
        return (f"basis.lambda: {lam:g} 1/s is too slow for the window N_pred T = {W:g} s (lambda N_pred T = "
                f"{lam * W:.3g}): its {s} Laguerre functions are nearly linearly dependent there (Gramian "
                f"condition number {cond0:.1e}); {head}; raise basis.lambda (the paper: 5 1/s for a 1.25 s "
                "window) or lower basis.s")
    return (f"{head} (Hessian condition number {np.linalg.cond(H):.1e}); reduce basis.s or generation.beta")


def _diagnose(C, d, F, lb, ub, j, t_j, model, t_c, H, basis_of: tuple | None = None) -> str:
    """Name the binding constraint of an infeasible interval."""
    import cvxpy as cp

    where = f"interval j={j} (t = {t_j:.3f} s) is infeasible"
    x = cp.Variable(F.shape[1])
    slack = cp.Variable(F.shape[0], nonneg=True)
    prob = cp.Problem(cp.Minimize(cp.sum(slack)), [C @ x == d, F @ x <= ub + slack, F @ x >= lb - slack])
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError:
        prob = None
    if prob is None or prob.status not in ("optimal", "optimal_inaccurate"):
        return f"{where}: the continuity constraints (21)-(22)/(24) cannot be met by the model"
    w = F @ x.value
    k = int(np.argmax(slack.value))
    if slack.value[k] <= 1e-8 * max(1.0, float(np.max(np.abs(ub - lb)))):
        if basis_of is None:
            return (f"interval j={j} (t = {t_j:.3f} s): the fit (19) is numerically ill-conditioned (Hessian "
                    f"condition number {np.linalg.cond(H):.1e}); reduce basis.s or generation.beta")
        return _ill_conditioned(j, t_j, H, basis_of)
    s_c = len(t_c)
    inp, inst = divmod(k, s_c)
    side = "u_max" if w[k] > ub[k] else "u_min"
    return (f"{where}: the input box (23) binds: {model.input_names[inp]} at t_i = {t_c[inst]:.3f} s needs "
            f"{slack.value[k]:.3g} {model.input_units[inp]} beyond {side}")


def sample_plan(eta_x: np.ndarray, eta_u: np.ndarray, x_b: np.ndarray, T: float, t: np.ndarray,
                s: int, lam: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Evaluate a plan at times ``t`` (the plan's meaning in docs/ARTIFACTS.md).

    .. math:: x(t) = (I_n\otimes\tau(t - jT))^T\eta_{x,j} + x_{b,j},\quad
              u(t) = (I_m\otimes\tau(t - jT))^T\eta_{u,j},\quad jT \le t < (j+1)T

    Times past the last interval use the last interval. Returns (K, n), (K, m).
    """
    N = eta_x.shape[0]
    j = np.clip(np.floor(t / T + 1e-9).astype(int), 0, N - 1)
    tau_t = basis.tau(t - j * T, s, lam)  # (K, s)
    n, m = x_b.shape[1], eta_u.shape[1] // s
    x = np.einsum("ks,kns->kn", tau_t, eta_x[j].reshape(-1, n, s)) + x_b[j]
    u = np.einsum("ks,kms->km", tau_t, eta_u[j].reshape(-1, m, s))
    return x, u


def verify_plan(plan: Plan) -> dict:
    """Residuals of a plan: dynamics (20)/(40), continuity (21)-(22), box (23), sampling.

    Returns a dict of floats: ``dynamics_residual`` (inf-norm, scaled by the
    largest coefficient), ``state_continuity``, ``input_continuity``,
    ``box_violation_instants`` (at the t_i), ``box_violation_between`` (the
    largest violation of the box over the kept part [0, T) of every interval,
    on a 1 ms grid) and ``sampling_error`` (plan/x vs the coefficients).
    """
    model, s, lam, T = plan.model, plan.s, plan.lam, plan.T
    A_x, B_u, G_v = dynamics_matrices(model, s, lam)
    scale = max(float(np.max(np.abs(plan.eta_x))), float(np.max(np.abs(plan.eta_u))), 1e-300)
    dyn = (plan.eta_x @ A_x.T + plan.eta_u @ B_u.T + plan.eta_v @ G_v.T)
    n, m = model.n, model.m
    ET = np.kron(np.eye(n), basis.tau(T, s, lam)[None, :])
    E0 = np.kron(np.eye(n), basis.tau0(s, lam)[None, :])
    UT = np.kron(np.eye(m), basis.tau(T, s, lam)[None, :])
    U0 = np.kron(np.eye(m), basis.tau0(s, lam)[None, :])
    sc = (plan.eta_x[1:] @ E0.T + plan.x_b[1:]) - (plan.eta_x[:-1] @ ET.T + plan.x_b[:-1])
    ic = plan.eta_u[1:] @ U0.T - plan.eta_u[:-1] @ UT.T
    T_c = np.atleast_2d(basis.tau(plan.t_constraints, s, lam))
    F = np.kron(np.eye(m), T_c)
    w = plan.eta_u @ F.T
    lbw = np.repeat(model.u_min, T_c.shape[0])
    ubw = np.repeat(model.u_max, T_c.shape[0])
    v_inst = float(np.max(np.maximum(np.maximum(lbw - w, w - ubw), 0.0)))
    tg = np.arange(0.0, T, 1e-3)
    ug = np.einsum("ks,jms->jkm", basis.tau(tg, s, lam), plan.eta_u.reshape(plan.N, m, s))
    v_between = float(np.max(np.maximum(np.maximum(model.u_min - ug, ug - model.u_max), 0.0)))
    xs, us = sample_plan(plan.eta_x, plan.eta_u, plan.x_b, T, plan.t, s, lam)
    return {
        "dynamics_residual": float(np.max(np.abs(dyn)) / scale),
        "state_continuity": float(np.max(np.abs(sc))) if sc.size else 0.0,
        "input_continuity": float(np.max(np.abs(ic))) if ic.size else 0.0,
        "box_violation_instants": v_inst,
        "box_violation_between": v_between,
        "sampling_error": float(max(np.max(np.abs(xs - plan.x)), np.max(np.abs(us - plan.u)))),
    }


def fit_errors(plan: Plan, desired: Desired) -> dict:
    """Distance between the feasible and the desired path in the xy-plane (if x, y exist).

    ``rms_xy_task_m``/``max_xy_task_m`` over the task proper (lead-in/out
    excluded), ``rms_xy_all_m`` over the whole plan; plus ``rms_fit`` per
    specified state over the task, in the state's unit.
    """
    names = plan.model.state_names
    t0, t1 = desired.t_task
    task = (plan.t >= t0 - 1e-9) & (plan.t <= t1 + 1e-9)
    out: dict = {}
    err = plan.x - plan.desired_x
    if "x" in names and "y" in names:
        ix, iy = names.index("x"), names.index("y")
        dxy = np.hypot(err[:, ix], err[:, iy])
        if np.all(np.isfinite(dxy)):
            out["rms_xy_task_m"] = float(np.sqrt(np.mean(dxy[task] ** 2)))
            out["max_xy_task_m"] = float(np.max(dxy[task]))
            out["rms_xy_all_m"] = float(np.sqrt(np.mean(dxy ** 2)))
    spec = np.flatnonzero(desired.specified)
    out["rms_fit_states"] = ",".join(names[i] for i in spec)
    out["rms_fit"] = np.sqrt(np.mean(err[task][:, spec] ** 2, axis=0)) if spec.size else np.zeros(0)
    return out
