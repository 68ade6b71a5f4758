r"""Assembly of the parametrized MPC problem: eqs. (5)-(10), (28), (31), (41).

The online problem (28) with the disturbance term of (41), after the change of
variables ``eta_x' = eta_x - eta_x,ref``, ``eta_u' = eta_u - eta_u,ref``
(Section IV), reads

.. math::
    \min \tfrac12 \eta_x'^T (Q\otimes I_s)\eta_x' + \tfrac12 \eta_u'^T (R\otimes I_s)\eta_u'
    \quad\text{s.t.}\quad A_x\eta_x' + B_u\eta_u' = -(A_x\eta_{x,ref} + B_u\eta_{u,ref} + G_v\eta_v),

    (I_n\otimes\tau(0)^T)\eta_x' = x_0 - x_{b,j} - (I_n\otimes\tau(0)^T)\eta_{x,ref},
    \qquad u_{min} \le F(\eta_u' + \eta_{u,ref}) \le u_{max}.

The split is into a :class:`QPStructure` (constant for a model and tuning,
built once, offline) and the per-step vectors of :func:`stage_data`.

Input ordering of the sampled constraint: this module orders the rows of F
input-major, ``w[j*s_c + i] = u_j(t_i) = tau(t_i)^T eta_u,j``, i.e.
``F = I_m kron T_c`` with ``T_c[i] = tau(t_i)^T``. The paper's eq. (9) stacks
the same rows instant-major; the two differ by a permutation only.

The "w-form" (docs/solver.md, section 2): when there are s
instants, ``w = F eta_u`` is an invertible change of variables; with the
Gauss-Laguerre instants ``T_c^{-T} T_c^{-1} = diag(W_i)`` and, for diagonal R,
the input cost ``eta_u^T (R kron I_s) eta_u = w^T (R kron diag(W)) w`` is
diagonal in w and the box (8) is a plain bound on w.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import scipy.special

from . import basis
from .errors import ConfigError
from .models import LinearModel
from .validate import as_array


@dataclasses.dataclass(frozen=True)
class Basis:
    """Basis and constraint sampling: eqs. (2) and (8)-(9).

    Attributes
    ----------
    s : int, number of Laguerre functions
    lam : float, exponential decay lambda, 1/s
    t_c : (s_c,) constraint instants t_i, s
    rule : str, ``"gauss-laguerre"``, ``"gauss-radau"`` or ``"explicit"``
    """

    s: int
    lam: float
    t_c: np.ndarray
    rule: str


def gauss_radau_instants(s: int, lam: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Gauss-Radau-Laguerre instants: t_1 = 0 and s - 1 more, with weights.

    The s-point Radau rule on [0, inf) with weight e^{-x} and a node fixed at 0
    is exact for polynomials of degree <= 2s - 2, which is all that
    ``tau_i tau_j`` needs, so ``sum_i W_i tau(t_i) tau(t_i)^T = I`` holds as
    for Gauss-Laguerre, and the input applied at t = 0 is itself constrained.
    Interior nodes are the roots of the generalized Laguerre polynomial
    L_{s-1}^{(1)}; the weights solve the moment equations.
    """
    if s == 1:
        x = np.zeros(1)
    else:
        xi, _ = scipy.special.roots_genlaguerre(s - 1, 1.0)
        x = np.concatenate([[0.0], xi])
    # moment equations: sum_i w_i L_k(x_i) = int e^{-x} L_k = delta_k0, k < s
    V = np.stack([scipy.special.eval_laguerre(k, x) for k in range(s)])
    rhs = np.zeros(s)
    rhs[0] = 1.0
    w = np.linalg.solve(V, rhs)
    return x / (2.0 * lam), w * np.exp(x) / (2.0 * lam)


def make_basis(s: Any, lam: Any, t_constraints: Any = "gauss-laguerre",
               where: str = "basis") -> Basis:
    """Validate the basis section and choose the constraint instants."""
    if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 1:
        raise ConfigError(f"{where}.s: must be a positive integer, got {s!r}")
    if s > 30:
        raise ConfigError(f"{where}.s: {s} basis functions is more than this package supports (30)")
    try:
        lam_f = float(lam)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}.lambda: expected a positive number, got {lam!r}") from None
    if not np.isfinite(lam_f) or lam_f <= 0 or isinstance(lam, bool):
        raise ConfigError(f"{where}.lambda: must be positive and finite, got {lam!r}")
    if t_constraints in (None, "auto", "gauss-laguerre"):
        t_c, _ = basis.gauss_laguerre_instants(int(s), lam_f)
        rule = "gauss-laguerre"
    elif t_constraints == "gauss-radau":
        t_c, _ = gauss_radau_instants(int(s), lam_f)
        rule = "gauss-radau"
    elif isinstance(t_constraints, str):
        raise ConfigError(f"{where}.t_constraints: expected 'gauss-laguerre', 'gauss-radau' or a list "
                          f"of times, got {t_constraints!r}")
    else:
        t_c = as_array(t_constraints, f"{where}.t_constraints", (None,))
        if t_c.size < 1 or np.any(t_c < 0) or np.any(np.diff(t_c) <= 0):
            raise ConfigError(f"{where}.t_constraints: must be non-negative, strictly increasing times")
        rule = "explicit"
    return Basis(int(s), lam_f, np.asarray(t_c, dtype=float), rule)


@dataclasses.dataclass(frozen=True)
class QPStructure:
    """The constant part of the parametrized problem (5)-(10) / (28) / (41).

    Attributes (n states, m inputs, nv disturbances, s basis size, s_c instants)
    -------------------------------------------------------------------------
    A_x : (n s, n s) ``A kron I_s - I_n kron M_lambda^T``, eq. (10)
    B_u : (n s, m s) ``B kron I_s``, eq. (10)
    G_v : (n s, nv s) ``G kron I_s``, eq. (31)
    E0 : (n, n s) ``I_n kron tau(0)^T``, eq. (7)
    T_c : (s_c, s) rows ``tau(t_i)^T``
    F : (m s_c, m s) ``I_m kron T_c`` (input-major rows), eq. (9)
    U0 : (m, m s) ``I_m kron tau(0)^T``: the input applied now
    Hx : (n s, n s) ``Q kron I_s``; Hu : (m s, m s) ``R kron I_s``, eq. (5)
    u_min, u_max : (m,) input box (deviations from hover)
    Finv : (m s, m s) or None, inverse of F when s_c = s (the w-form)
    hw : (m s,) or None, the diagonal of the input Hessian in w when it is diagonal
    Aeq : (n s + n, n s + m s) or None, equalities in z = (eta_x', w')
    """

    model: LinearModel
    basis: Basis
    Q: np.ndarray
    R: np.ndarray
    A_x: np.ndarray
    B_u: np.ndarray
    G_v: np.ndarray
    E0: np.ndarray
    T_c: np.ndarray
    F: np.ndarray
    U0: np.ndarray
    Hx: np.ndarray
    Hu: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    Finv: np.ndarray | None
    hw: np.ndarray | None
    Aeq: np.ndarray | None

    @property
    def n(self) -> int:
        return self.model.n

    @property
    def m(self) -> int:
        return self.model.m

    @property
    def s(self) -> int:
        return self.basis.s

    @property
    def s_c(self) -> int:
        return self.T_c.shape[0]

    @property
    def lb_w(self) -> np.ndarray:
        """(m s_c,) lower bound on w = F eta_u, input-major."""
        return np.repeat(self.u_min, self.s_c)

    @property
    def ub_w(self) -> np.ndarray:
        """(m s_c,) upper bound on w = F eta_u, input-major."""
        return np.repeat(self.u_max, self.s_c)


def dynamics_matrices(model: LinearModel, s: int, lam: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r"""A_x, B_u and G_v of eqs. (10) and (31).

    .. math:: A_x = A\otimes I_s - I_n\otimes M_\lambda^T,\quad
              B_u = B\otimes I_s,\quad G_v = G\otimes I_s
    """
    I_s = np.eye(s)
    M = basis.M_lambda(s, lam)
    A_x = np.kron(model.A, I_s) - np.kron(np.eye(model.n), M.T)
    return A_x, np.kron(model.B, I_s), np.kron(model.G, I_s)


def build(model: LinearModel, b: Basis, Q: np.ndarray, R: np.ndarray) -> QPStructure:
    """Assemble the constant matrices of (28)/(41) for a model and tuning.

    Parameters
    ----------
    Q : (n, n) symmetric positive definite state weight, eq. (5)
    R : (m, m) symmetric positive definite input weight, eq. (5)
    """
    n, m, s = model.n, model.m, b.s
    Q = as_array(Q, "controller.Q", (n, n))
    R = as_array(R, "controller.R", (m, m))
    A_x, B_u, G_v = dynamics_matrices(model, s, b.lam)
    # A_x is invertible iff no eigenvalue of A equals -lambda (eigenvalues a_i + lambda)
    ev = np.linalg.eigvals(model.A)
    if np.min(np.abs(ev + b.lam)) < 1e-9 * max(1.0, b.lam):
        raise ConfigError(f"basis.lambda: A has an eigenvalue at -lambda = {-b.lam:g}; "
                          "choose another decay")
    t0 = basis.tau0(s, b.lam)
    E0 = np.kron(np.eye(n), t0[None, :])
    T_c = basis.tau(b.t_c, s, b.lam)
    if T_c.ndim == 1:
        T_c = T_c[None, :]
    F = np.kron(np.eye(m), T_c)
    U0 = np.kron(np.eye(m), t0[None, :])
    Hx = np.kron(Q, np.eye(s))
    Hu = np.kron(R, np.eye(s))
    Finv = hw = Aeq = None
    if T_c.shape[0] == s and np.linalg.cond(T_c) < 1e12:
        Finv = np.kron(np.eye(m), np.linalg.inv(T_c))
        Hw = Finv.T @ Hu @ Finv
        scale = np.max(np.abs(Hw))
        if np.max(np.abs(Hw - np.diag(np.diag(Hw)))) <= 1e-10 * scale:
            hw = np.diag(Hw).copy()
        Aeq = np.block([[A_x, B_u @ Finv], [E0, np.zeros((n, m * s))]])
    return QPStructure(model, b, Q, R, A_x, B_u, G_v, E0, T_c, F, U0, Hx, Hu,
                       model.u_min.copy(), model.u_max.copy(), Finv, hw, Aeq)


@dataclasses.dataclass(frozen=True)
class StageData:
    """The per-step data of (28)/(41) in the shifted variables.

    Attributes
    ----------
    b_dyn : (n s,) right-hand side of the dynamics constraint
    b_0 : (n,) right-hand side of the initial condition
    lb, ub : (m s_c,) bounds on F eta_u' (input-major)
    eta_x_ref, eta_u_ref : (n s,), (m s,) the (shifted) reference
    """

    b_dyn: np.ndarray
    b_0: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    eta_x_ref: np.ndarray
    eta_u_ref: np.ndarray

    @property
    def b(self) -> np.ndarray:
        """(n s + n,) stacked right-hand side matching ``QPStructure.Aeq``."""
        return np.concatenate([self.b_dyn, self.b_0])


def stage_data(qp: QPStructure, x0: np.ndarray, x_b: np.ndarray | None = None,
               eta_x_ref: np.ndarray | None = None, eta_u_ref: np.ndarray | None = None,
               eta_v: np.ndarray | None = None) -> StageData:
    r"""Right-hand sides and bounds of (28)/(41) for one step.

    Parameters
    ----------
    x0 : (n,) current state estimate, absolute, state units
    x_b : (n,) offset x_b,j of the current interval (zeros if None)
    eta_x_ref, eta_u_ref : (n s,), (m s,) reference coefficients already shifted
        to the current time by (27) (zeros if None: regulation to x_b)
    eta_v : (nv s,) disturbance coefficients shifted likewise (zeros if None)
    """
    n, m, s = qp.n, qp.m, qp.s
    x_b = np.zeros(n) if x_b is None else x_b
    exr = np.zeros(n * s) if eta_x_ref is None else eta_x_ref
    eur = np.zeros(m * s) if eta_u_ref is None else eta_u_ref
    b_dyn = -(qp.A_x @ exr + qp.B_u @ eur)
    if eta_v is not None:
        b_dyn = b_dyn - qp.G_v @ eta_v
    b_0 = np.asarray(x0, dtype=float) - x_b - qp.E0 @ exr
    u_ref_c = qp.F @ eur
    return StageData(b_dyn, b_0, qp.lb_w - u_ref_c, qp.ub_w - u_ref_c, exr, eur)


@dataclasses.dataclass
class SolveResult:
    """Outcome of one solve of (28)/(41).

    Attributes
    ----------
    status : str, ``"optimal"`` (tolerance met), ``"max_iter"`` or ``"infeasible"``
    eta_x, eta_u : (n s,), (m s,) absolute coefficients (reference added back)
    u0 : (m,) input to apply now, ``(I_m kron tau(0))^T eta_u`` clipped to the box
    iterations : int
    residual : float, ||A_eq z - b||_inf of the returned point
    dual : array or None, the dual variables, for warm starts
    u0_raw : (m,) or None, the first input before clipping when it is not
        ``(I_m kron tau(0))^T eta_u`` alone (the offset-free target added)
    """

    status: str
    eta_x: np.ndarray
    eta_u: np.ndarray
    u0: np.ndarray
    iterations: int
    residual: float
    dual: np.ndarray | None = None
    u0_raw: np.ndarray | None = None

    @property
    def converged(self) -> bool:
        return self.status == "optimal"


def cost(qp: QPStructure, eta_x: np.ndarray, eta_u: np.ndarray, data: StageData) -> float:
    """Objective of (28) at absolute coefficients ``eta_x``, ``eta_u``."""
    dx = eta_x - data.eta_x_ref
    du = eta_u - data.eta_u_ref
    return 0.5 * float(dx @ qp.Hx @ dx + du @ qp.Hu @ du)


def residuals(qp: QPStructure, eta_x: np.ndarray, eta_u: np.ndarray, data: StageData) -> dict[str, float]:
    """Constraint residuals of (28)/(41) at absolute coefficients.

    Returns ``dynamics`` (inf-norm of (31)), ``initial`` (inf-norm of (7)) and
    ``bounds`` (largest violation of the sampled box (8)).
    """
    dx = eta_x - data.eta_x_ref
    du = eta_u - data.eta_u_ref
    dyn = qp.A_x @ dx + qp.B_u @ du - data.b_dyn
    ini = qp.E0 @ dx - data.b_0
    w = qp.F @ du
    viol = np.maximum(np.maximum(data.lb - w, w - data.ub), 0.0)
    return {"dynamics": float(np.max(np.abs(dyn))), "initial": float(np.max(np.abs(ini))),
            "bounds": float(np.max(viol)) if viol.size else 0.0}
