"""Laguerre basis functions of Section II: eqs. (1)-(4), (17)-(18), (25)-(27).

All functions are pure and work on numpy arrays. ``s`` is the number of basis
functions, ``lam`` the exponential decay lambda in 1/s, times are in s.

Coefficient vectors are state-major as in eq. (1): for ``n`` signals,
``eta = (eta_1, ..., eta_n)`` with ``eta_i`` in R^s, so that
``x_i(t) = tau(t)^T eta_i``, i.e. ``x(t) = (I_n kron tau(t))^T eta``.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from .errors import ConfigError


def _check(s: int, lam: float) -> None:
    if int(s) != s or s < 1:
        raise ConfigError(f"basis.s: must be a positive integer, got {s}")
    if not np.isfinite(lam) or lam <= 0:
        raise ConfigError(f"basis.lambda: must be positive and finite, got {lam}")


def M_lambda(s: int, lam: float) -> np.ndarray:
    r"""The generator of the basis, eq. (4).

    .. math:: \dot\tau(t) = M_\lambda \tau(t), \quad
              (M_\lambda)_{ii} = -\lambda,\; (M_\lambda)_{ij} = -2\lambda \ (i > j)

    Returns
    -------
    (s, s) lower-triangular array, 1/s.
    """
    _check(s, lam)
    return -lam * np.eye(s) - 2.0 * lam * np.tril(np.ones((s, s)), -1)


def tau0(s: int, lam: float) -> np.ndarray:
    r"""tau(0) = sqrt(2 lambda) (1, ..., 1), from eq. (2). Shape (s,)."""
    _check(s, lam)
    return np.sqrt(2.0 * lam) * np.ones(s)  # pragma: no mutate


def tau(t: np.ndarray | float, s: int, lam: float) -> np.ndarray:
    r"""The Laguerre functions of eq. (2), vectorized over ``t``.

    .. math:: \tau_i(t) = \sqrt{2\lambda} e^{-\lambda t}
              \sum_{k=0}^{i-1} \binom{i-1}{k} \frac{(-1)^k}{k!} (2\lambda t)^k
              = \sqrt{2\lambda} e^{-\lambda t} L_{i-1}(2\lambda t)

    evaluated with the three-term recurrence of the Laguerre polynomials
    ``L_k``, which is stable for the moderate ``s`` used here.

    Parameters
    ----------
    t : float or (K,) array, s
        Times t >= 0 (negative times are evaluated by the same formula).
    s : int
        Number of basis functions.
    lam : float, 1/s
        Exponential decay.

    Returns
    -------
    (s,) for scalar ``t``, else (K, s).
    """
    _check(s, lam)
    t_arr = np.asarray(t, dtype=float)  # pragma: no mutate
    x = 2.0 * lam * t_arr
    out = np.empty(t_arr.shape + (s,))
    L_prev = np.ones_like(x)  # pragma: no mutate
    out[..., 0] = L_prev
    if s > 1:
        L_cur = 1.0 - x
        out[..., 1] = L_cur
        for k in range(1, s - 1):
            L_next = ((2 * k + 1 - x) * L_cur - k * L_prev) / (k + 1)
            out[..., k + 1] = L_next
            L_prev, L_cur = L_cur, L_next
    out *= (np.sqrt(2.0 * lam) * np.exp(-lam * t_arr))[..., None]
    return out


def shift(s: int, lam: float, dt: float) -> np.ndarray:
    r"""The time shift of eqs. (25)-(27).

    .. math:: \tau(t + \delta)^T \eta = \tau(t)^T e^{M_\lambda^T \delta} \eta

    Returns the (s, s) matrix ``expm(M_lambda^T dt)``; apply it to each
    signal's block of coefficients (``I_n kron shift``) with :func:`shift_coeffs`.
    """
    return scipy.linalg.expm(M_lambda(s, lam).T * float(dt))


def shift_coeffs(eta: np.ndarray, S: np.ndarray) -> np.ndarray:
    r"""Apply ``(I_n kron S)`` to a state-major coefficient vector, eq. (27).

    Parameters
    ----------
    eta : (n s,) or (N, n s) array
    S : (s, s) array, e.g. from :func:`shift`.
    """
    s = S.shape[0]  # pragma: no mutate
    eta = np.asarray(eta, dtype=float)  # pragma: no mutate
    blocks = eta.reshape(eta.shape[:-1] + (-1, s))  # pragma: no mutate
    return (blocks @ S.T).reshape(eta.shape)


def evaluate(eta: np.ndarray, t: np.ndarray | float, s: int, lam: float) -> np.ndarray:
    r"""Evaluate ``(I_n kron tau(t))^T eta`` of eq. (1).

    Parameters
    ----------
    eta : (n s,) array, state-major coefficients
    t : float or (K,) array, s

    Returns
    -------
    (n,) for scalar ``t``, else (K, n).
    """
    E = np.asarray(eta, dtype=float).reshape(-1, s)  # (n, s)  # pragma: no mutate
    return tau(t, s, lam) @ E.T


def gramian(s: int, lam: float, T: float = np.inf, beta: float = 0.0) -> np.ndarray:
    r"""Weighted Gramian of the basis over [0, T], eqs. (17)-(18) and (39).

    .. math:: J = \int_0^T e^{-2\beta t} \tau(t)\tau(t)^T dt

    solves the Lyapunov equation below eq. (18) with ``M_lambda - beta I`` in
    place of ``M_lambda`` and ``e^{-beta T} tau(T)`` in place of ``tau(T)``
    (see docs/generation.md):

    .. math:: (M_\lambda-\beta I) J + J (M_\lambda-\beta I)^T
              = e^{-2\beta T}\tau(T)\tau(T)^T - \tau(0)\tau(0)^T

    Over [0, inf) with beta = 0 the basis is orthonormal and J = I.

    Parameters
    ----------
    T : float, s
        Upper limit, ``np.inf`` allowed.
    beta : float, 1/s
        Weight exponent, >= 0.
    """
    M = M_lambda(s, lam) - beta * np.eye(s)
    t0 = tau0(s, lam)
    if np.isinf(T):
        rhs = -np.outer(t0, t0)
    else:
        tT = np.exp(-beta * T) * tau(float(T), s, lam)
        rhs = np.outer(tT, tT) - np.outer(t0, t0)
    J = scipy.linalg.solve_continuous_lyapunov(M, rhs)
    return 0.5 * (J + J.T)


def integral(s: int, lam: float, a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    r"""Exact integral of the basis between ``a`` and ``b``.

    .. math:: \int_a^b \tau(t) dt = M_\lambda^{-1} (\tau(b) - \tau(a))

    since d tau/dt = M_lambda tau (eq. 3). Vectorized: returns (s,) or (K, s).
    """
    M = M_lambda(s, lam)
    d = tau(b, s, lam) - tau(a, s, lam)
    return np.linalg.solve(M, d.T).T if d.ndim > 1 else np.linalg.solve(M, d)  # pragma: no mutate


def piecewise_linear_projection(
    t: np.ndarray, y: np.ndarray, s: int, lam: float, beta: float = 0.0
) -> np.ndarray:
    r"""Exact projection of a piecewise-linear signal on the (weighted) basis.

    .. math:: c = \int_{t_0}^{t_{K-1}} e^{-2\beta t} y(t)\, \tau(t)\, dt

    where ``y`` is linear between the samples ``(t_k, y_k)``. The weighted
    basis ``phi(t) = e^{-2 beta t} tau(t)`` obeys ``phi' = M_2 phi`` with
    ``M_2 = M_lambda - 2 beta I``, so on a segment ``y = y_k + g (t - t_k)``
    integration by parts gives, exactly,

    .. math:: \int y\,\phi\, dt = M_2^{-1}[y\,\phi]_{t_k}^{t_{k+1}} - g\, M_2^{-2}[\phi]_{t_k}^{t_{k+1}}

    This is the linear term of eq. (16) for a sampled desired trajectory.

    Parameters
    ----------
    t : (K,) increasing sample times, s
    y : (K,) or (K, n) samples
    beta : float, 1/s, weight exponent (0: the paper's unweighted fit)

    Returns
    -------
    (s,) or (n, s): one row of coefficients per signal.
    """
    t = np.asarray(t, dtype=float)  # pragma: no mutate
    y = np.asarray(y, dtype=float)  # pragma: no mutate
    scalar = y.ndim == 1
    Y = y[:, None] if scalar else y
    keep = np.concatenate([[True], np.diff(t) > 0])  # zero-length segments contribute nothing
    t, Y = t[keep], Y[keep]
    M2inv = np.linalg.inv(M_lambda(s, lam) - 2.0 * beta * np.eye(s))
    phi = tau(t, s, lam) * np.exp(-2.0 * beta * t)[:, None]  # (K, s)
    g = np.diff(Y, axis=0) / np.diff(t)[:, None]  # (K-1, n) slopes
    yphi = Y[:, :, None] * phi[:, None, :]  # (K, n, s)
    first = (yphi[-1] - yphi[0]) @ M2inv.T  # telescoping sum of [y phi]
    second = g.T @ (np.diff(phi, axis=0) @ (M2inv @ M2inv).T)  # (n, s)
    c = first - second
    return c[0] if scalar else c


def zoh_projection(t_edges: np.ndarray, v: np.ndarray, s: int, lam: float) -> np.ndarray:
    r"""Exact projection of a zero-order-hold signal on the basis, for eq. (38).

    .. math:: \int_{t_0}^{t_K} v(t)\tau(t)\,dt = \sum_k v_k M_\lambda^{-1}(\tau(t_{k+1}) - \tau(t_k))

    Parameters
    ----------
    t_edges : (K+1,) increasing hold edges, s (times relative to the fit interval)
    v : (K,) or (K, nv) held values

    Returns
    -------
    (s,) or (nv, s).
    """
    t_edges = np.asarray(t_edges, dtype=float)  # pragma: no mutate
    v = np.asarray(v, dtype=float)  # pragma: no mutate
    scalar = v.ndim == 1  # pragma: no mutate
    V = v[:, None] if scalar else v
    I = integral(s, lam, t_edges[:-1], t_edges[1:])  # (K, s)
    c = V.T @ I  # (nv, s)
    return c[0] if scalar else c


def gauss_laguerre_instants(s: int, lam: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Constraint instants t_i of eqs. (8)-(9) and their quadrature weights.

    t_i = x_i / (2 lambda) with x_i the s Gauss-Laguerre nodes, and
    W_i = w_i e^{x_i} / (2 lambda). Because tau_i tau_j is e^{-2 lambda t}
    times a polynomial of degree <= 2s - 2, the rule is exact:

    .. math:: \sum_i W_i \tau(t_i)\tau(t_i)^T = \int_0^\infty \tau\tau^T dt = I

    (docs/solver.md, section 2).

    Returns
    -------
    t_i : (s,) s
    W_i : (s,) s
    """
    _check(s, lam)
    x, w = np.polynomial.laguerre.laggauss(s)
    return x / (2.0 * lam), w * np.exp(x) / (2.0 * lam)
