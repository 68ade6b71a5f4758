r"""Iterative learning of repeatable disturbances: Section V, eqs. (29)-(41), Algorithm 1.

The model (29) carries a disturbance ``v(t)`` in R^{nv} that enters through G,

.. math:: \dot x(t) = A x(t) + B u(t) + G v(t),

and is discretized with a zero-order hold (32). Over trials i = 1, 2, ... the
samples ``v[k]`` follow the random walk (33); a Kalman filter, run along the
trial index for every sample k independently (34)-(36), estimates them from
the measurements ``z[k] = x[k+1] - A_d x[k] - B_d u[k]``. The posterior mean,
held with a zero-order hold, is split into N_v pieces of length T_v and each
piece is fitted by the basis with the regularized least squares (37), solved
in closed form (38)-(39). The fitted coefficients enter the plan (40) and the
tracker (41) after the shift (27), see :func:`disturbance_at`.

Everything here is a pure function on numpy arrays; files and the CLI live
elsewhere. Shapes: K samples, n states, m inputs, nv disturbances, s basis
functions. Times in s, sample k at ``t = k Ts``.

Conventions
-----------
- Trials count from 1. The prior of trial 1 is given directly
  (:func:`initial_prior`: zero mean, covariance P0 at every k) and is *not*
  passed through the prediction (34). From trial 2 on, the prior is the
  previous posterior passed through (34). See :func:`kalman_trial`.
- The last sample k = K - 1 has no successor state, hence no measurement: its
  posterior equals its prior (the prediction).
- A disturbance sequence ``v`` of K samples is a zero-order-hold signal on
  [0, K Ts): ``v(t) = v[k]`` for ``t in [k Ts, (k+1) Ts)``.
- Pieces: N_v = ceil(K Ts / T_v) (a ratio within a relative 1e-9 of an
  integer counts as that integer). Piece j covers [j T_v, min((j+1) T_v, K Ts)):
  the last piece may be shorter than T_v and is fitted over its actual length
  (J_v of (39) over the shorter interval).
- Coefficients are state-major as in (1) and (30):
  ``eta_v[j] = (eta_v,j,1, ..., eta_v,j,nv)``, each block in R^s, and
  ``v(t) ~ tau(t - j T_v)^T eta_v,j,i`` for t in piece j.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.linalg

from . import basis
from .errors import ConfigError
from .validate import as_array, nonnegative, positive, weight_matrix

#: Relative tolerance under which two instants (hold edges, piece boundaries)
#: are the same instant, and a ratio K Ts / T_v counts as an integer.
TIME_RTOL = 1e-9

#: Eigenvalues of the normal matrix of (38) below this fraction of the largest
#: are dropped (minimum-norm solution); only matters for a very short last piece.
FIT_RCOND = 1e-13


# --------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------

def _cov(value: Any, name: str, size: int, definite: bool) -> np.ndarray:
    """A covariance given as a scalar (times I), its diagonal, or in full."""
    arr = as_array(value, name)
    if arr.ndim == 0:
        arr = float(arr) * np.eye(size)
    return weight_matrix(arr, name, size, definite)


def _cov_stack(value: Any, name: str, K: int, nv: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check a (K, nv, nv) stack of symmetric PSD matrices.

    Returns the symmetrized stack and its eigen-decomposition (w, V).
    """
    P = as_array(value, name, (K, nv, nv))
    scale = np.maximum(np.max(np.abs(P), axis=(1, 2)), 1e-300)  # (K,)
    asym = np.max(np.abs(P - np.swapaxes(P, 1, 2)), axis=(1, 2))
    bad = np.flatnonzero(asym > 1e-9 * scale)
    if bad.size:
        raise ConfigError(f"{name}[{int(bad[0])}]: must be symmetric")
    P = 0.5 * (P + np.swapaxes(P, 1, 2))
    w, V = np.linalg.eigh(P)
    bad = np.flatnonzero(w[:, 0] < -1e-10 * scale)
    if bad.size:
        k = int(bad[0])
        raise ConfigError(f"{name}[{k}]: must be positive semi-definite (smallest eigenvalue {w[k, 0]:.3g})")
    return P, w, V


def _sym(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def _basis_args(s: Any, lam: Any) -> tuple[int, float]:
    return positive(s, "s", integer=True), positive(lam, "lam")


# --------------------------------------------------------------------------
# measurements, eq. (32) (the discretization: lmpc_cli.models.discretize)
# --------------------------------------------------------------------------

def measurements(x: Any, u: Any, Ad: Any, Bd: Any) -> np.ndarray:
    r"""The measurements of the learning filter, from the measurement equation under (34).

    .. math:: z[k] = x[k+1] - A_d x[k] - B_d u[k] = G_d v[k] + n[k],
              \qquad k = 0, \dots, K-2

    ``x`` may be the absolute state as flown: z is unchanged by any offset
    x_e with A x_e = 0 (then A_d x_e = x_e), e.g. the position and yaw of a
    hover linearization. Other states must be deviations from the
    linearization point.

    Parameters
    ----------
    x : (K, n) states at t = k Ts, K >= 2, state units
    u : (K, m) input deviations applied over [k Ts, (k+1) Ts), input units
        (the last row is not used)
    Ad : (n, n), Bd : (n, m) from :func:`lmpc_cli.models.discretize`

    Returns
    -------
    z : (K - 1, n), state units
    """
    Ad = as_array(Ad, "Ad", (None, None))
    n = Ad.shape[0]
    Ad = as_array(Ad, "Ad", (n, n))
    Bd = as_array(Bd, "Bd", (n, None))
    x = as_array(x, "x", (None, n))
    K = x.shape[0]
    if K < 2:
        raise ConfigError(f"x: needs at least 2 samples to form a measurement, got {K}")
    u = as_array(u, "u", (K, Bd.shape[1]))
    return x[1:] - x[:-1] @ Ad.T - u[:-1] @ Bd.T


# --------------------------------------------------------------------------
# the Kalman filter along trials, eqs. (33)-(36)
# --------------------------------------------------------------------------

def initial_prior(K: Any, nv: Any, P0: Any) -> tuple[np.ndarray, np.ndarray]:
    r"""The prior of the first trial: v[k]^1 ~ N(0, P0) for every k.

    Parameters
    ----------
    K : int, number of samples
    nv : int, number of disturbances
    P0 : float, (nv,) or (nv, nv), symmetric positive semi-definite,
        disturbance units squared (a scalar means P0 I, a vector its diagonal)

    Returns
    -------
    v_p : (K, nv) zeros
    P_p : (K, nv, nv), P0 at every k
    """
    K = positive(K, "K", integer=True)
    nv = positive(nv, "nv", integer=True)
    P0 = _cov(P0, "P0", nv, definite=False)  # pragma: no mutate
    return np.zeros((K, nv)), np.broadcast_to(P0, (K, nv, nv)).copy()


def kf_predict(v_m: Any, P_m: Any, Q_KF: Any) -> tuple[np.ndarray, np.ndarray]:
    r"""Prediction step (34) from trial i to trial i + 1, for all k at once.

    .. math:: \hat v_p[k]^{i+1} = \hat v_m[k]^i, \qquad P_p[k]^{i+1} = P_m[k]^i + Q_{KF}

    Parameters
    ----------
    v_m : (K, nv) posterior means of trial i, disturbance units
    P_m : (K, nv, nv) posterior covariances of trial i, symmetric PSD
    Q_KF : float, (nv,) or (nv, nv), symmetric PSD process noise of (33)

    Returns
    -------
    v_p : (K, nv), P_p : (K, nv, nv)
    """
    v_m = as_array(v_m, "v_m", (None, None))
    K, nv = v_m.shape
    P_m, _, _ = _cov_stack(P_m, "P_m", K, nv)
    Q = _cov(Q_KF, "Q_KF", nv, definite=False)  # pragma: no mutate
    return v_m.copy(), _sym(P_m + Q)


def kf_update(v_p: Any, P_p: Any, z: Any, Gd: Any, R_KF: Any) -> tuple[np.ndarray, np.ndarray]:
    r"""Measurement update (35)-(36) of one trial, for all k at once.

    .. math::
        P_m[k] = \left(P_p[k]^{-1} + G_d^T R_{KF}^{-1} G_d\right)^{-1}, \qquad (35)

        \hat v_m[k] = \hat v_p[k] + P_m[k] G_d^T R_{KF}^{-1}\left(z[k] - G_d \hat v_p[k]\right). \qquad (36)

    Evaluated without forming P_p^{-1} or (G_d^T R^{-1} G_d)^{-1}: with
    ``P_p = L L^T`` (eigen-decomposition), ``R_KF = C C^T`` (Cholesky) and the
    singular value decomposition ``C^{-1} G_d L = U Sigma W^T`` (W square,
    Sigma padded with zeros to nv),

    .. math::
        P_m = (L W)\,(I + \Sigma^T\Sigma)^{-1} (L W)^T, \qquad
        \hat v_m = \hat v_p + L W\, \Sigma^T (I + \Sigma\Sigma^T)^{-1} U^T C^{-1}(z - G_d \hat v_p),

    identical to (35)-(36) by the push-through identity
    ``(P^{-1} + H)^{-1} = L (I + L^T H L)^{-1} L^T``. This is positive
    semi-definite by construction, needs no inverse of anything but the
    triangular C, and stays valid when G_d^T R^{-1} G_d is singular (fewer
    independent measurements than disturbances: the posterior keeps the
    prior in the unobserved directions), when P_p is very large (the update
    tends to the least-squares estimate) and when P_p is singular.

    Parameters
    ----------
    v_p : (K, nv) prior means, disturbance units
    P_p : (K, nv, nv) prior covariances, symmetric PSD
    z : (K - 1, n) measurements from :func:`measurements`; the last sample
        k = K - 1 has none and keeps its prior
    Gd : (n, nv) discrete disturbance matrix from :func:`lmpc_cli.models.discretize`
    R_KF : float, (n,) or (n, n), symmetric positive definite measurement
        noise covariance, state units squared

    Returns
    -------
    v_m : (K, nv), P_m : (K, nv, nv)
    """
    v_p = as_array(v_p, "v_p", (None, None))
    K, nv = v_p.shape
    Gd = as_array(Gd, "Gd", (None, nv))
    n = Gd.shape[0]
    z = as_array(z, "z", (K - 1, n))
    P_p, w, V = _cov_stack(P_p, "P_p", K, nv)
    R = _cov(R_KF, "R_KF", n, definite=True)
    if K == 1:
        return v_p.copy(), P_p.copy()

    C = np.linalg.cholesky(R)
    Gt = scipy.linalg.solve_triangular(C, Gd, lower=True)  # (n, nv) whitened G_d
    e = z - v_p[:-1] @ Gd.T  # (K-1, n) innovations
    et = scipy.linalg.solve_triangular(C, e.T, lower=True).T  # whitened

    L = (V * np.sqrt(np.clip(w, 0.0, None))[:, None, :])[:-1]  # (K-1, nv, nv), P_p = L L^T
    F = np.matmul(Gt, L)  # (K-1, n, nv)
    U, sig, Wt = np.linalg.svd(F, full_matrices=True)  # U (K-1,n,n), sig (K-1,r), Wt (K-1,nv,nv)  # pragma: no mutate
    r = sig.shape[1]
    sig_full = np.zeros((K - 1, nv))
    sig_full[:, :r] = sig
    LW = np.matmul(L, np.swapaxes(Wt, 1, 2))  # (K-1, nv, nv)
    d = 1.0 / (1.0 + sig_full ** 2)  # (K-1, nv) eigenvalues of (I + F^T F)^{-1}

    v_m = v_p.copy()
    P_m = P_p.copy()
    P_m[:-1] = _sym(np.matmul(LW * d[:, None, :], np.swapaxes(LW, 1, 2)))
    Ue = np.einsum("kni,kn->ki", U[:, :, :r], et)  # (K-1, r)  # pragma: no mutate
    gain = np.zeros((K - 1, nv))
    gain[:, :r] = sig / (1.0 + sig ** 2) * Ue
    v_m[:-1] = v_p[:-1] + np.einsum("kij,kj->ki", LW, gain)  # pragma: no mutate
    return v_m, P_m


def kalman_trial(prior_mean: Any, prior_cov: Any, x: Any, u: Any, Ad: Any, Bd: Any, Gd: Any,
                 Q_KF: Any, R_KF: Any, first_trial: bool) -> tuple[np.ndarray, np.ndarray]:
    r"""One trial of Algorithm 1's filter step: (34), then (35)-(36).

    Convention for the prior:

    - ``first_trial=True``: ``(prior_mean, prior_cov)`` *is* the prior of
      v^1 (typically :func:`initial_prior`); no prediction is made and Q_KF
      is only validated.
    - ``first_trial=False``: ``(prior_mean, prior_cov)`` is the posterior
      ``(v_m^{i-1}, P_m^{i-1})`` of the previous trial; it is predicted with
      (34), ``P_p^i = P_m^{i-1} + Q_KF``, and then updated.

    .. math:: z[k]^i = x[k+1]^i - A_d x[k]^i - B_d u[k]^i = G_d v[k]^i + n[k]^i

    Parameters
    ----------
    prior_mean : (K, nv), disturbance units
    prior_cov : (K, nv, nv), symmetric PSD
    x : (K, n) states as flown (see :func:`measurements`), state units
    u : (K, m) applied input deviations, input units
    Ad, Bd, Gd : (n, n), (n, m), (n, nv) from :func:`lmpc_cli.models.discretize`
    Q_KF : float, (nv,) or (nv, nv), symmetric PSD, eq. (33)
    R_KF : float, (n,) or (n, n), symmetric PD
    first_trial : bool

    Returns
    -------
    v_m : (K, nv), P_m : (K, nv, nv) posterior of this trial; the last sample
    k = K - 1 carries the (predicted) prior.
    """
    prior_mean = as_array(prior_mean, "prior_mean", (None, None))
    K, nv = prior_mean.shape
    prior_cov = as_array(prior_cov, "prior_cov", (K, nv, nv))
    x = as_array(x, "x", (None, None))
    if x.shape[0] != K:
        raise ConfigError(f"x: has {x.shape[0]} samples but the prior (prior_mean) has {K}; "
                          "a trial must cover the same sample times as the previous ones")
    z = measurements(x, u, Ad, Bd)
    if first_trial:
        _cov(Q_KF, "Q_KF", nv, definite=False)  # pragma: no mutate
        v_p, P_p = prior_mean, prior_cov
    else:
        v_p, P_p = kf_predict(prior_mean, prior_cov, Q_KF)
    return kf_update(v_p, P_p, z, Gd, R_KF)


# --------------------------------------------------------------------------
# fitting the basis to the estimate, eqs. (37)-(39)
# --------------------------------------------------------------------------

def n_pieces(K: Any, Ts: Any, T_v: Any) -> int:
    """N_v = ceil(K Ts / T_v), a ratio within a relative TIME_RTOL of an integer counting as it."""
    K = positive(K, "K", integer=True)
    Ts = positive(Ts, "Ts")
    T_v = positive(T_v, "T_v")
    ratio = K * Ts / T_v
    near = round(ratio)
    if abs(ratio - near) <= TIME_RTOL * max(ratio, 1.0):
        return max(int(near), 1)
    return max(int(math.ceil(ratio)), 1)


def fit_matrix(s: Any, lam: Any, T: Any, r: Any) -> np.ndarray:
    r"""The normal matrix of (38) over a piece of length T.

    .. math:: J_v + r M_\lambda J_v M_\lambda^T, \qquad J_v = \int_0^{T} \tau\tau^T dt \quad (39)

    The regularizer of (37) integrates to this because
    ``dtau/dt = M_lambda tau`` (3). Returns (s, s).
    """
    s, lam = _basis_args(s, lam)
    T = positive(T, "T_v")
    r = nonnegative(r, "r")
    J = basis.gramian(s, lam, T)
    M = basis.M_lambda(s, lam)
    return 0.5 * ((J + r * M @ J @ M.T) + (J + r * M @ J @ M.T).T)


def _solve_psd(H: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Minimum-norm solution of H X = rhs for symmetric PSD H (eigenvalue cutoff FIT_RCOND)."""
    w, V = np.linalg.eigh(H)
    keep = w > FIT_RCOND * w[-1]
    return V[:, keep] @ ((V[:, keep].T @ rhs) / w[keep, None])


def fit_disturbance(v: Any, Ts: Any, T_v: Any, r: Any, s: Any, lam: Any) -> np.ndarray:
    r"""Algorithm 1's fit: the held estimate split into N_v pieces, each fitted by (37)-(38).

    For every piece j and disturbance component i (independently: the
    regularizer of (37) is per component),

    .. math::
        \eta_{v,j,i} = \arg\min_\eta \int_0^{T_j} \tfrac12\left\{(v_i(t + jT_v) - \tau(t)^T\eta)^2
                       + r\,\eta^T\dot\tau(t)\dot\tau(t)^T\eta\right\}dt \qquad (37)

        \phantom{\eta_{v,j,i}} = (J_v + r M_\lambda J_v M_\lambda^T)^{-1}
                       \int_0^{T_j} v_i(t + jT_v)\,\tau(t)\,dt, \qquad (38)

    with J_v of (39) over [0, T_j] from the Lyapunov equation
    (:func:`lmpc_cli.basis.gramian`), and the right-hand side integrated
    exactly for the zero-order-hold signal (:func:`lmpc_cli.basis.zoh_projection`),
    the hold intervals being split where a piece boundary falls inside them.

    T_j = T_v except for the last piece, j = N_v - 1, which ends at K Ts and
    is fitted over its actual length ``T_j = K Ts - (N_v - 1) T_v`` (its J_v is
    the Gramian over that shorter interval). If that piece is so short that
    the normal matrix is numerically singular, the minimum-norm solution is
    returned (eigenvalues below FIT_RCOND of the largest are dropped).

    Note: the filter's last sample k = K - 1 has no measurement (it carries
    its prior); passing ``v_m[:-1]`` fits over [0, (K-1) Ts) only and leaves
    the last instant to the extrapolation of :func:`disturbance_at`.

    Parameters
    ----------
    v : (K, nv) disturbance samples, held over [k Ts, (k+1) Ts), disturbance units
    Ts : float, s, sampling period
    T_v : float, s, piece length
    r : float >= 0, s^2, regularization of (37)
    s : int, number of basis functions
    lam : float, 1/s, basis decay

    Returns
    -------
    eta_v : (N_v, nv s), N_v = ceil(K Ts / T_v); state-major per (30):
        ``eta_v[j] = (eta_v,j,1, ..., eta_v,j,nv)``.
    """
    v = as_array(v, "v", (None, None))
    K, nv = v.shape
    if K < 1 or nv < 1:
        raise ConfigError(f"v: needs at least one sample and one component, got shape {v.shape}")
    Ts = positive(Ts, "Ts")
    T_v = positive(T_v, "T_v")
    r = nonnegative(r, "r")
    s, lam = _basis_args(s, lam)
    N_v = n_pieces(K, Ts, T_v)
    T_end = K * Ts
    tol = TIME_RTOL * T_end  # pragma: no mutate

    # all instants where the held signal or the piece changes
    edges = np.concatenate([np.arange(K + 1) * Ts, np.arange(1, N_v) * T_v])  # pragma: no mutate
    edges = np.unique(edges)
    keep = np.concatenate([[True], np.diff(edges) > tol])  # pragma: no mutate
    edges = edges[keep]
    mid = 0.5 * (edges[:-1] + edges[1:])
    k_seg = np.clip(np.floor(mid / Ts).astype(int), 0, K - 1)  # pragma: no mutate
    p_seg = np.clip(np.floor(mid / T_v).astype(int), 0, N_v - 1)  # pragma: no mutate

    H_full = fit_matrix(s, lam, T_v, r)
    eta = np.empty((N_v, nv, s))
    for j in range(N_v):
        sel = np.flatnonzero(p_seg == j)
        t0 = j * T_v
        if sel.size == 0:  # cannot happen for N_v from n_pieces; kept for safety
            eta[j] = 0.0  # pragma: no mutate
            continue  # pragma: no mutate
        t_edges = np.concatenate([edges[sel], [edges[sel[-1] + 1]]]) - t0
        rhs = basis.zoh_projection(t_edges, v[k_seg[sel]], s, lam)  # (nv, s)
        T_j = min((j + 1) * T_v, T_end) - t0
        H = H_full if abs(T_j - T_v) <= tol else fit_matrix(s, lam, T_j, r)  # pragma: no mutate
        eta[j] = _solve_psd(H, rhs.T).T
    return eta.reshape(N_v, nv * s)


# --------------------------------------------------------------------------
# using the fit: the shift (27) and evaluation (30)
# --------------------------------------------------------------------------

def _fit_args(eta_v: Any, T_v: Any, t: Any, s: Any, lam: Any):
    s, lam = _basis_args(s, lam)
    eta_v = as_array(eta_v, "eta_v", (None, None))
    N_v, width = eta_v.shape
    if N_v < 1 or width < 1 or width % s:
        raise ConfigError(f"eta_v: expected shape (N_v, nv*{s}) with N_v >= 1, got {eta_v.shape}")
    T_v = positive(T_v, "T_v")
    t_arr = as_array(t, "t")
    if t_arr.ndim > 1:
        raise ConfigError(f"t: expected a scalar or a 1-D array of times, got shape {t_arr.shape}")
    if np.any(t_arr < 0):
        raise ConfigError(f"t: times must be >= 0 (the trajectory starts at 0), got {float(np.min(t_arr)):g}")
    p = np.clip(np.floor(t_arr / T_v + TIME_RTOL).astype(int), 0, N_v - 1)  # pragma: no mutate
    return eta_v, T_v, t_arr, s, lam, p, t_arr - p * T_v


def disturbance_at(eta_v: Any, T_v: Any, t: Any, s: Any, lam: Any) -> np.ndarray:
    r"""The disturbance coefficients to use at time t, shifted with (27).

    With the piece ``p = floor(t / T_v)`` clipped to [0, N_v - 1] (an instant
    within a relative TIME_RTOL below a boundary counts as the boundary),

    .. math:: \eta_v(t) = (I_{n_v} \otimes e^{M_\lambda^T (t - pT_v)})\,\eta_{v,p}, \qquad (27)

    so that ``tau(theta)^T eta_v(t)`` continues the fit of piece p from t on,
    ``theta >= 0``, and ``(I kron tau(0))^T eta_v(t)`` is the fitted value at
    t. These are the eta_v of the plan's interval dynamics (40) and of the
    tracker's per-step constraint (41). Beyond K Ts the last piece is
    extrapolated by its (decaying) basis functions.

    Parameters
    ----------
    eta_v : (N_v, nv s) from :func:`fit_disturbance`
    T_v : float, s, piece length used for the fit
    t : float or (K,) array, s, times >= 0 on the trajectory's axis
    s : int, lam : float 1/s, the basis of the fit

    Returns
    -------
    (nv s,) for scalar t, else (K, nv s).
    """
    eta_v, T_v, t_arr, s, lam, p, dt = _fit_args(eta_v, T_v, t, s, lam)
    p1, dt1 = np.atleast_1d(p), np.atleast_1d(dt)
    out = np.empty((p1.size, eta_v.shape[1]))
    dts, inverse = np.unique(dt1, return_inverse=True)
    for i, d in enumerate(dts):
        rows = np.flatnonzero(inverse == i)
        out[rows] = basis.shift_coeffs(eta_v[p1[rows]], basis.shift(s, lam, d))
    return out[0] if t_arr.ndim == 0 else out


def evaluate_fit(eta_v: Any, T_v: Any, t: Any, s: Any, lam: Any) -> np.ndarray:
    r"""The fitted disturbance signal (30) on the trajectory's time axis.

    .. math:: \tilde v(t) = (I_{n_v}\otimes\tau(t - pT_v))^T \eta_{v,p}, \qquad p = \lfloor t/T_v \rfloor

    with p clipped to [0, N_v - 1] as in :func:`disturbance_at`.

    Parameters
    ----------
    eta_v : (N_v, nv s), T_v : float s, t : float or (K,) s >= 0, s : int, lam : float 1/s

    Returns
    -------
    (nv,) for scalar t, else (K, nv), disturbance units.
    """
    eta_v, T_v, t_arr, s, lam, p, dt = _fit_args(eta_v, T_v, t, s, lam)
    p1, dt1 = np.atleast_1d(p), np.atleast_1d(dt)
    E = eta_v[p1].reshape(p1.size, -1, s)  # (K, nv, s)  # pragma: no mutate
    out = np.einsum("ks,kns->kn", basis.tau(dt1, s, lam), E)  # pragma: no mutate
    return out[0] if t_arr.ndim == 0 else out
