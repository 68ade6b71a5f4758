r"""``lmpc codegen``: the tracking controller of a plan as a dependency-free C99 library.

What is exported is the controller ``lmpc fly`` runs (``pmpc``, :class:`lmpc_cli.track.Tracker`
with the GFDG solver, tuned from the config's controller section): the reference shift (27),
the stage data of (28)/(41), the GFDG solve with its active-set finish, the warm start (the
last dual, ``warm="keep"``), the clipping and, with ``controller.offset_free``, the in-flight
estimate of :class:`lmpc_cli.estimate.OffsetFree` (compiled in only then: ``LMPC_OFFSET_FREE``). The files (docs/codegen.md):

- ``lmpc.h``: the sizes (fixed by the plan and the tuning), the API
  (``lmpc_init``, ``lmpc_reset``, ``lmpc_step``, ``lmpc_reference``; ``lmpc_estimate`` with the
  offset-free estimate), the status codes;
- ``lmpc.c``: the solver and the tracker (:data:`lmpc_cli.codegen.csrc.SOLVER_C`);
- ``lmpc_data.c``: the constant data, ``static const`` arrays (flash); the plan either as
  per-interval coefficients plus the shift matrices of (27) (``compact``) or as every step's
  stage data (``full``, the Tracker's own arrays); ``auto`` takes the smaller;
- ``main.c`` (the example: states on stdin, inputs on stdout), ``Makefile``,
  ``lmpc_codegen.json`` (sizes, footprint, the fingerprint of the plan and tuning).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from .. import __version__, basis
from ..artifacts import Plan
from ..errors import ConfigError
from ..problem import dynamics_matrices
from ..track import make_pmpc
from .csrc import MAIN_C, MAKEFILE, SOLVER_C

#: the files ``generate`` writes
FILES = ("lmpc.h", "lmpc.c", "lmpc_data.c", "main.c", "Makefile", "lmpc_codegen.json")

#: the strict flags of the issue (and of the tests)
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-O2"]

PRECISIONS = ("double", "float")
TABLES = ("auto", "compact", "full")


def fingerprint(plan: Plan, cfg) -> str:
    """sha256 (16 hex) of what the generated code depends on: the plan's model, basis and
    coefficients, and the controller tuning (Q, R, s, t_constraints, tol, max_iter; offset_free and
    its gain when the estimate is on)."""
    h = hashlib.sha256()
    m = plan.model
    for a in (m.A, m.B, m.G, m.u_min, m.u_max, plan.eta_x, plan.eta_u, plan.eta_v, plan.x_b,
              np.asarray(plan.t_constraints, dtype=float)):
        arr = np.ascontiguousarray(np.asarray(a, dtype=float))
        h.update(str(arr.shape).encode())
        h.update(arr.tobytes())
    c = cfg.controller
    tune = {"s_plan": plan.s, "lam": plan.lam, "T": plan.T, "Ts": plan.Ts, "rule": plan.t_constraints_rule,
            "Q": np.asarray(c.Q, dtype=float).tolist(), "R": np.asarray(c.R, dtype=float).tolist(),
            "s": c.s, "t_constraints": c.t_constraints, "tol": c.tol, "max_iter": c.max_iter}
    if c.offset_free:  # (only then: the fingerprints of the libraries without the estimate are unchanged)
        tune.update(offset_free=True, offset_free_gain=float(c.offset_free_gain))
    h.update(json.dumps(tune, sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


def make_tracker(plan: Plan, cfg):
    """The Python controller the C code translates (``pmpc`` with GFDG), or a ConfigError saying why
    this tuning cannot be exported."""
    c = cfg.controller
    if c.solver != "gfdg":
        raise ConfigError(f"controller.solver: lmpc codegen exports the gfdg solver, the config has "
                          f"{c.solver!r}; set it to gfdg")
    tr = make_pmpc(plan, cfg, solver="gfdg")
    sv = tr.solver
    if getattr(sv, "warm_mode", "keep") != "keep":  # pragma: no cover - the config cannot change it
        raise ConfigError("solver.warm: lmpc codegen exports warm='keep' only")
    return tr


# ----------------------------------------------------------------------------- C text


class _Writer:
    def __init__(self, real: str):
        self.real = real
        self.parts: list[str] = []
        self.sizes: dict[str, int] = {}

    def _num(self, v: float) -> str:
        if not np.isfinite(v):
            raise ConfigError(f"codegen: a non-finite constant ({v}) in the controller's data")
        if self.real == "float":
            if abs(v) < 1e-30:  # no subnormal constants (slow on most FPUs; zero to float precision)
                v = 0.0
            s = repr(float(np.float32(v)))
            return s + ("f" if ("e" in s or "." in s) else ".0f")
        s = repr(float(v))
        return s if ("e" in s or "." in s or "inf" in s) else s + ".0"

    def array(self, name: str, a: np.ndarray, ctype: str = "lmpc_real") -> None:
        flat = np.asarray(a).ravel()
        if flat.size == 0:
            flat = np.zeros(1)  # C has no empty arrays
        if ctype == "lmpc_real":
            items = [self._num(v) for v in flat]
            width = 4 if self.real == "float" else 8
        else:
            items = [str(int(v)) for v in flat]
            width = {"int32_t": 4, "uint16_t": 2}[ctype]
        self.sizes[name] = width * flat.size
        lines = [", ".join(items[i:i + 6]) for i in range(0, len(items), 6)]
        body = ",\n    ".join(lines)
        self.parts.append(f"const {ctype} {name}[{flat.size}] = {{\n    {body}\n}};\n")

    def csr(self, name: str, AT: np.ndarray) -> None:
        """The operator ``AT^T`` (as the solver's ``_mvT(AT, ...)`` applies it) compressed by rows."""
        AT = np.asarray(AT, dtype=float).T
        rows, cols = AT.shape
        ptr = [0]
        idx: list[int] = []
        val: list[float] = []
        for i in range(rows):
            nz = np.flatnonzero(AT[i] != 0.0)
            idx.extend(nz.tolist())
            val.extend(AT[i, nz].tolist())
            ptr.append(len(idx))
        itype = "uint16_t" if cols < 65536 else "int32_t"
        self.array(f"{name}_ptr", np.array(ptr), "int32_t")
        self.array(f"{name}_idx", np.array(idx, dtype=np.int64), itype)
        self.array(f"{name}_val", np.array(val))
        self.parts.append(f"const lmpc_csr {name} = {{{rows}, {cols}, {name}_ptr, {name}_idx, {name}_val}};\n")

    def text(self) -> str:
        return "".join(self.parts)


#: a block of L^{-1} (state i's rows against state l's) whose entries are all at most this
#: times max |L^{-1}| is stored as zero: an exact zero of the structure, up to rounding (the
#: Flying Platform's axes decouple in the dual metric: those blocks are at most 4e-17 relative,
#: the smallest other block 8e-4); dropping it changes the products by less than their rounding
BLOCK_TINY = 1e-12


def linv_components(Linv: np.ndarray, n: int, s: int) -> list[np.ndarray]:
    """The states grouped by the block structure of ``L^{-1}`` (symmetric, ``n s + n`` square;
    state i owns the rows ``i s .. i s + s - 1``, its coefficients, and ``n s + i``, its initial
    condition): the connected components of the graph with an edge (i, l) where a block of
    L^{-1} between i's rows and l's is above :data:`BLOCK_TINY`. Every block between two
    components is below it (stored as zero); within a component the blocks are stored dense.
    A list of arrays of states (increasing), ordered by their first state."""
    own = np.r_[np.repeat(np.arange(n), s), np.arange(n)]
    big = np.abs(Linv).max()
    mag = np.zeros((n, n))
    np.maximum.at(mag, (own[:, None].repeat(own.size, 1), own[None, :].repeat(own.size, 0)), np.abs(Linv))
    nz = (mag > BLOCK_TINY * big) | np.eye(n, dtype=bool)
    label = -np.ones(n, dtype=int)
    for i in range(n):
        if label[i] < 0:
            stack, label[i] = [i], i
            while stack:
                a = stack.pop()
                for b in np.flatnonzero(nz[a] | nz[:, a]):
                    if label[b] < 0:
                        label[b] = i
                        stack.append(b)
    return [np.flatnonzero(label == r) for r in sorted(set(label.tolist()))]


def linv_blocks(M: np.ndarray, n: int, s: int, R: int, comps) -> np.ndarray:
    """``M`` (``n s + n`` rows: L^{-1} times a matrix of R columns per state, n R columns) by the
    components of :func:`linv_components`, in the order ``bsp_acc`` reads it: for each component
    (c states), for each of its states t: the (c R) x s block of t's coefficient rows (row k R + l:
    M's column p_k R + l, p_k the component's k-th state); then for each of its states t the
    row n s + t (its initial condition) on the same c R columns."""
    nx = n * s
    out = []
    for st in comps:
        cols = np.concatenate([np.arange(p * R, (p + 1) * R) for p in st])
        for t in st:
            out.append(M[t * s:(t + 1) * s, cols].T.ravel())
        out.append(M[np.ix_(nx + st, cols)].ravel())
    return np.concatenate(out) if out else np.zeros(0)


def _header(d: dict, real: str, itype: str, externs: list[str]) -> str:
    defs = "\n".join(f"#define LMPC_{k} {v}" for k, v in d.items())
    ext = "\n".join(externs)
    return f"""/* lmpc.h: the parametrized MPC (28)/(41) of one plan, generated by lmpc codegen {__version__}.
 * Plan and tuning fingerprint {d['FINGERPRINT']}. C99; link with -lm. One controller state per
 * program (static): lmpc_init() once, lmpc_reset() before a new flight, lmpc_step() every Ts. */
#ifndef LMPC_H
#define LMPC_H
#include <stdint.h>

{defs}

typedef {real} lmpc_real;

/* status codes of lmpc_step */
#define LMPC_OPTIMAL 0        /* converged: the tolerance met */
#define LMPC_NOT_CONVERGED 1  /* iteration budget spent: u_out is the last iterate's input (within the box) */
#define LMPC_INFEASIBLE 2     /* the active-set phase certified that (28) has no solution; u_out as above */
#define LMPC_BAD_INPUT 3      /* k outside [0, LMPC_K), a NULL pointer or a non-finite state: u_out not written */

typedef struct {{
    int status;                  /* as returned */
    int iterations;              /* equality-constrained solves + GFDG steps */
    lmpc_real residual;          /* ||A_eq z - b||_inf of the returned point */
    lmpc_real u_raw[LMPC_M];     /* the first input before clipping */
}} lmpc_info;

void lmpc_init(void);
void lmpc_reset(void);  /* forget the warm start (and the offset-free estimate) */
/* k: the step (t_k = k Ts); x: the state estimate (absolute); u_out: the input to apply
 * (deviation from hover, clipped to the box); info may be NULL. Returns the status. */
int lmpc_step(int k, const lmpc_real x[LMPC_N], lmpc_real u_out[LMPC_M], lmpc_info *info);
/* optional: the part of step k that does not depend on the state (the stage data, the shifted
 * reference's products, the warm start), e.g. right after step k - 1's input is sent; lmpc_step(k)
 * then does only the rest. Without it lmpc_step does both (the same result). 0 or LMPC_BAD_INPUT */
int lmpc_prepare(int k);
/* the reference state (absolute) and input (deviation) at step k: 0, or LMPC_BAD_INPUT */
int lmpc_reference(int k, lmpc_real x_ref[LMPC_N], lmpc_real u_ref[LMPC_M]);
#if LMPC_OFFSET_FREE
/* the offset-free estimate after the last lmpc_step: the steady-state target x_s (subtracted from b_0),
 * u_s (added to the input) and the filtered one-step model error w; any pointer may be NULL */
void lmpc_estimate(lmpc_real x_s[LMPC_N], lmpc_real u_s[LMPC_M], lmpc_real w[LMPC_N]);
#endif

#ifdef LMPC_INTERNAL
typedef struct {{ int rows, cols; const int32_t *ptr; const {itype} *idx; const lmpc_real *val; }} lmpc_csr;
{ext}
#endif
#endif
"""


def generate(plan: Plan, cfg, out_dir: str | Path, precision: str = "double", tables: str = "auto",
             tracker=None) -> dict:
    """Write the C library of ``plan``'s controller into ``out_dir`` (created if missing).

    Parameters
    ----------
    plan : the plan; cfg : its config (the controller section: Q, R, s, t_constraints, tol, max_iter)
    precision : ``double`` or ``float`` (lmpc_real)
    tables : ``auto`` (the smaller), ``compact`` (per-interval coefficients + shift matrices of
        (27)) or ``full`` (every step's stage data)
    tracker : the Python Tracker of (plan, cfg), if already built

    Returns
    -------
    The report also written to ``lmpc_codegen.json``: sizes, the tables chosen, the bytes of
    each constant array (``const_bytes``) and of the static work arrays (``ram_bytes``).

    Raises
    ------
    ConfigError : an option, a tuning that cannot be exported (another solver), or
        an unwritable ``out_dir``.
    """
    if precision not in PRECISIONS:
        raise ConfigError(f"--precision: expected double or float, got {precision!r}")
    if tables not in TABLES:
        raise ConfigError(f"--tables: expected auto, compact or full, got {tables!r}")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=out, prefix=".lmpc-probe-", delete=True)
        probe.close()
    except OSError as exc:
        raise ConfigError(f"-o: cannot write to {out}: {exc.strerror or exc}") from None
    tr = tracker if tracker is not None else make_tracker(plan, cfg)
    qp, sv = tr.qp, tr.solver
    n, m, s, sp = qp.n, qp.m, qp.s, plan.s
    nv = qp.model.G.shape[1]
    nx, nw, ny = n * s, m * s, n * s + n
    K, steps, NI = tr.K, tr.steps, plan.N
    # the shift matrices of (27), one per offset within an interval (as the Tracker keys them)
    k = np.arange(K)
    jk = np.minimum(k // steps, NI - 1)
    dk = np.round(k * plan.Ts - jk * plan.T, 12)
    shifts = []
    for d in range(steps):
        keys = np.unique(dk[(k - jk * steps) == d])
        if keys.size != 1:  # pragma: no cover - a plan grid is k Ts (check_plan)
            raise ConfigError("codegen: the plan's steps do not fall on a regular grid of each interval")
        shifts.append(basis.shift(s, plan.lam, float(keys[0]))[:, :sp])
    real_bytes = 4 if precision == "float" else 8
    # the state-block pattern of L^{-1}: its products skip the zero blocks (docs/codegen.md)
    comps = linv_components(sv.Linv, n, s)
    nblk = int(sum(len(c) ** 2 for c in comps))
    compact_n = NI * (2 * n * sp + m * sp + n) + steps * (s + 1 + qp.s_c + nblk * (s + 1)) * sp
    full_n = K * (nx + n + nw + m + ny)
    form = tables if tables != "auto" else ("compact" if compact_n <= full_n else "full")
    hx_diag = bool(sv._hx_is_diag)
    wr = _Writer(precision)
    # --- the solver's constant matrices
    wr.array("lmpc_cmp_ptr", np.r_[0, np.cumsum([len(c) for c in comps])], "int32_t")
    wr.array("lmpc_cmp_st", np.concatenate(comps), "int32_t")
    # L^{-1} by its nonzero state blocks: the columns of the x rows (s per state) and of the E0 rows
    wr.array("lmpc_linvx", linv_blocks(sv.Linv[:, :nx], n, s, s, comps))
    wr.array("lmpc_linv0", linv_blocks(sv.Linv[:, nx:], n, s, 1, comps))
    wr.array("lmpc_G", sv.G)
    wr.array("lmpc_PT", np.ascontiguousarray(sv.P.T))
    # the factors of A_eq (A_x = A kron I_s - I_n kron M^T, A_w = B kron T_c^{-1}, E0 = I_n kron tau(0)^T)
    Tci = np.linalg.inv(qp.T_c)
    if not np.allclose(sv.Aw[:nx], np.kron(qp.model.B, Tci), rtol=1e-12, atol=1e-12 * np.max(np.abs(sv.Aw))):
        raise ConfigError("codegen: A_w is not B kron T_c^{-1} (internal)")  # pragma: no cover
    wr.array("lmpc_A", qp.model.A)
    wr.array("lmpc_B", qp.model.B)
    wr.array("lmpc_tau0", basis.tau0(s, plan.lam))
    wr.array("lmpc_Tci", Tci)
    wr.array("lmpc_TciT", Tci.T)
    wr.csr("lmpc_U0FT", sv._U0FT)
    wr.array("lmpc_hw", sv.hw)
    wr.array("lmpc_hwi", 1.0 / sv.hw)
    # 1 / (u_max - u_min) of each input (the scale of a bound's violation, per constraint instant)
    wr.array("lmpc_rngi", np.repeat(1.0 / (qp.u_max - qp.u_min), qp.s_c))
    # the nonzeros of B (A_w = B kron T_c^{-1}): by input (column), and by state (row)
    Bm = np.asarray(qp.model.B, dtype=float)
    bi, bl = np.nonzero(Bm.T)
    wr.array("lmpc_Bc_ptr", np.r_[0, np.cumsum(np.count_nonzero(Bm, axis=0))], "int32_t")
    wr.array("lmpc_Bc_row", bl, "int32_t")
    wr.array("lmpc_Bc_val", Bm[bl, bi])
    bl2, bi2 = np.nonzero(Bm)
    wr.array("lmpc_Br_ptr", np.r_[0, np.cumsum(np.count_nonzero(Bm, axis=1))], "int32_t")
    wr.array("lmpc_Br_col", bi2, "int32_t")
    wr.array("lmpc_Br_val", Bm[bl2, bi2])
    # the nonzeros of A (A_x = A kron I_s - I_n kron M^T), by row and by column
    Am = np.asarray(qp.model.A, dtype=float)
    ai, al = np.nonzero(Am)
    wr.array("lmpc_Ar_ptr", np.r_[0, np.cumsum(np.count_nonzero(Am, axis=1))], "int32_t")
    wr.array("lmpc_Ar_col", al, "int32_t")
    wr.array("lmpc_Ar_val", Am[ai, al])
    al2, ai2 = np.nonzero(Am.T)
    wr.array("lmpc_Ac_ptr", np.r_[0, np.cumsum(np.count_nonzero(Am, axis=0))], "int32_t")
    wr.array("lmpc_Ac_row", ai2, "int32_t")
    wr.array("lmpc_Ac_val", Am[ai2, al2])
    if hx_diag:
        wr.array("lmpc_hx", sv._hx_diag)
        wr.array("lmpc_hxi", 1.0 / sv._hx_diag)
    else:
        Hxi = np.linalg.inv(sv.Hx)
        wr.array("lmpc_Hx", sv.Hx)
        wr.array("lmpc_Hxi", 0.5 * (Hxi + Hxi.T))
    wr.array("lmpc_u_min", qp.u_min)
    wr.array("lmpc_u_max", qp.u_max)
    externs = ["extern const lmpc_real lmpc_linvx[], lmpc_linv0[], lmpc_G[], lmpc_PT[], lmpc_hw[], lmpc_hwi[], "
               "lmpc_rngi[], lmpc_u_min[], lmpc_u_max[];",
               "extern const int32_t lmpc_cmp_ptr[], lmpc_cmp_st[], lmpc_Bc_ptr[], lmpc_Bc_row[], lmpc_Br_ptr[], "
               "lmpc_Br_col[], lmpc_Ar_ptr[], lmpc_Ar_col[], lmpc_Ac_ptr[], lmpc_Ac_row[];",
               "extern const lmpc_real lmpc_A[], lmpc_B[], lmpc_Bc_val[], lmpc_Br_val[], lmpc_Ar_val[], lmpc_Ac_val[], "
               "lmpc_tau0[], lmpc_Tci[], lmpc_TciT[];",
               "extern const lmpc_csr lmpc_U0FT;",
               "extern const lmpc_real lmpc_hx[], lmpc_hxi[];" if hx_diag else
               "extern const lmpc_real lmpc_Hx[], lmpc_Hxi[];"]
    # --- the offset-free estimate (lmpc_cli.estimate.OffsetFree): the model (32) discretized, G_d^+,
    # the steady-state map of the KKT system and the plan's v at every step (when not all zero)
    est = tr.estimator
    of_v = False
    if est is not None:
        # transposed (row-major A^T: mvT applies A, each entry summed in numpy's order of the columns)
        wr.array("lmpc_of_AdT", est.Ad.T)
        wr.array("lmpc_of_BdT", est.Bd.T)
        wr.array("lmpc_of_GdpT", est.Gd_pinv.T)
        wr.array("lmpc_of_mapT", est.map.T)
        of_v = bool(np.any(est.v_plan != 0.0))
        externs.append("extern const lmpc_real lmpc_of_AdT[], lmpc_of_BdT[], lmpc_of_GdpT[], lmpc_of_mapT[];")
        if of_v:
            wr.array("lmpc_of_GdT", est.Gd.T)
            wr.array("lmpc_of_v", est.v_plan)
            externs.append("extern const lmpc_real lmpc_of_GdT[], lmpc_of_v[];")
    # --- the plan
    if form == "compact":
        A_x, B_u, G_v = dynamics_matrices(qp.model, sp, plan.lam)   # (10), (31) in the plan's basis
        terms = (plan.eta_x @ A_x.T, plan.eta_u @ B_u.T, plan.eta_v @ G_v.T)
        r = -(terms[0] + terms[1]) - terms[2]
        if precision == "float":  # zero what float cannot tell from zero (the difference of the terms)
            scale = np.max(np.stack([np.abs(t).max(axis=1) for t in terms]), axis=0)
            r = np.where(np.abs(r) <= np.finfo(np.float32).eps * scale[:, None], 0.0, r)
        t0 = basis.tau0(s, plan.lam)
        wr.array("lmpc_eta_x", plan.eta_x)
        wr.array("lmpc_eta_u", plan.eta_u)
        wr.array("lmpc_x_b", plan.x_b)
        wr.array("lmpc_r", r)
        wr.array("lmpc_shift", np.stack([S.T for S in shifts]))
        wr.array("lmpc_tau_d", np.stack([t0 @ S for S in shifts]))
        wr.array("lmpc_phi_d", np.stack([(qp.T_c @ S).T for S in shifts]))
        # L^{-1} restricted to the b_dyn of offset d: L^{-1}_{:,x} (I_n kron S_d) (n s + n, n s_p),
        # by the nonzero state blocks of L^{-1} (I_n kron S_d keeps the pattern)
        wr.array("lmpc_lam_d", np.stack([linv_blocks(sv.Linv[:, :nx] @ np.kron(np.eye(n), S), n, s, sp, comps)
                                  for S in shifts]))
        externs.append("extern const lmpc_real lmpc_eta_x[], lmpc_eta_u[], lmpc_x_b[], lmpc_r[], lmpc_shift[], "
                       "lmpc_tau_d[], lmpc_phi_d[], lmpc_lam_d[];")
    else:
        wr.array("lmpc_bdyn", tr.b_dyn)
        wr.array("lmpc_c0", tr.c0)
        wr.array("lmpc_urc", tr.eta_u_ref @ qp.F.T)
        wr.array("lmpc_ur0", tr.u_ref)
        wr.array("lmpc_cdyn", tr.b_dyn @ sv.Linv[:nx, :])  # L^{-1}_{:,x} b_dyn of every step
        externs.append("extern const lmpc_real lmpc_bdyn[], lmpc_c0[], lmpc_urc[], lmpc_ur0[], lmpc_cdyn[];")
    fp = fingerprint(plan, cfg)
    sizes = {"N": n, "M": m, "NV": nv, "S": s, "SP": sp, "SC": qp.s_c, "NX": "(LMPC_N * LMPC_S)",
             "NY": "(LMPC_NX + LMPC_N)", "NW": "(LMPC_M * LMPC_SC)", "K": K, "NI": NI, "STEPS": steps,
             "MAX_ITER": sv.max_iter, "MAX_AS": sv.max_as, "TOL": wr._num(sv.tol),
             "PIVOT_TOL": wr._num(1e-10), "RESTART": int(sv.restart), "HX_DIAG": int(hx_diag),
             "COMPACT": int(form == "compact"), "NBLK": nblk, "NCMP": len(comps), "USE_FLOAT": int(precision == "float"),
             "OFFSET_FREE": int(est is not None), "OF_V": int(of_v),
             "OF_GAIN": wr._num(est.gain if est is not None else 0.0),
             "TS": wr._num(plan.Ts), "LAMBDA": wr._num(plan.lam), "FINGERPRINT": f'"{fp}"'}
    itype = "uint16_t" if max(ny, nx + nw, nw) < 65536 else "int32_t"
    header = _header(sizes, "float" if precision == "float" else "double", itype, externs)
    data_c = ("/* lmpc_data.c: the constant data of one plan and tuning (generated by lmpc codegen). */\n"
              "#define LMPC_INTERNAL 1\n#include \"lmpc.h\"\n\n" + wr.text())
    # the static work arrays of lmpc.c (bss): 6 of NY, 24 of NW, 5 of NX, the packed factor NW (NW + 1) / 2, ...
    ram = (real_bytes * (6 * ny + 24 * nw + nw * (nw + 1) // 2 + 5 * nx + (0 if hx_diag else nx) + n + m
                         + m * s) + 4 * nw + nw + m + 4)
    if est is not None:  # the estimate: w, x_s, u_s, the last state and input, the prepared products
        ram += real_bytes * (6 * n + 2 * m) + 3 * 4
    report = {
        "lmpc_version": __version__, "fingerprint": fp, "precision": precision, "tables": form,
        "sizes": {"n": n, "m": m, "nv": nv, "s": s, "s_plan": sp, "s_c": qp.s_c, "K": K, "intervals": NI,
                  "steps_per_interval": steps, "Ts": plan.Ts},
        "tuning": {"tol": sv.tol, "max_iter": sv.max_iter, "max_active_set": sv.max_as},
        "offset_free": ({"gain": est.gain, "plan_v": of_v,
                         "const_bytes": int(sum(v for k_, v in wr.sizes.items() if k_.startswith("lmpc_of_")))}
                        if est is not None else False),
        "const_bytes": dict(wr.sizes), "const_bytes_total": int(sum(wr.sizes.values())),
        "plan_bytes": {"compact": real_bytes * compact_n, "full": real_bytes * full_n},
        "ram_bytes_static": int(ram),
    }
    files = {"lmpc.h": header, "lmpc.c": SOLVER_C, "lmpc_data.c": data_c, "main.c": MAIN_C,
             "Makefile": MAKEFILE, "lmpc_codegen.json": json.dumps(report, indent=2) + "\n"}
    try:
        for name, text in files.items():
            tmp = out / (name + ".tmp")
            tmp.write_text(text)
            os.replace(tmp, out / name)
        for stale in ("liblmpc.so", "example"):
            (out / stale).unlink(missing_ok=True)
    except OSError as exc:
        raise ConfigError(f"-o: cannot write to {out}: {exc.strerror or exc}") from None
    return report


# ----------------------------------------------------------------------------- build


def compiler() -> str | None:
    """The C compiler: $CC, else cc or gcc on PATH (None if none)."""
    cc = os.environ.get("CC")
    if cc:
        return cc
    return shutil.which("cc") or shutil.which("gcc")


def build(out_dir: str | Path, target: str = "liblmpc.so", cflags: list[str] | None = None,
          cc: str | None = None) -> Path:
    """Compile ``target`` (``liblmpc.so`` or ``example``) in ``out_dir`` with the strict flags (plus
    ``cflags``); returns its path. ConfigError with the compiler's first error line on failure."""
    out = Path(out_dir)
    cc = cc or compiler()
    if cc is None:
        raise ConfigError("codegen: no C compiler found (set CC)")
    flags = STRICT + list(cflags or [])
    srcs = ["lmpc.c", "lmpc_data.c"]
    if target == "example":
        cmd = [cc, *flags, "-o", "example", "main.c", *srcs, "-lm"]
    else:
        cmd = [cc, *flags, "-fPIC", "-shared", "-o", target, *srcs, "-lm"]
    try:
        p = subprocess.run(cmd, cwd=out, capture_output=True, text=True, timeout=600)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise ConfigError(f"codegen: {cc} failed to run: {exc}") from None
    if p.returncode != 0:
        first = next((ln for ln in p.stderr.splitlines() if "error" in ln), p.stderr.strip()[:200])
        raise ConfigError(f"codegen: {out}: compilation failed: {first}")
    return out / target


def stack_usage(out_dir: str | Path, cc: str | None = None, cflags: list[str] | None = None) -> dict:
    """Per-function stack bytes of lmpc.c (gcc ``-fstack-usage``) and their sum along the deepest
    call chain (lmpc_step -> solve -> the deepest helper; no recursion)."""
    out = Path(out_dir)
    cc = cc or compiler()
    with tempfile.TemporaryDirectory() as tmp:
        obj = Path(tmp) / "lmpc.o"
        p = subprocess.run([cc, *STRICT, *(cflags or []), "-fstack-usage", "-c", "lmpc.c", "-o", str(obj)],
                           cwd=out, capture_output=True, text=True, timeout=600)
        if p.returncode != 0:
            raise ConfigError(f"codegen: {out}: compilation failed: {p.stderr.strip()[:200]}")
        su = obj.with_suffix(".su").read_text()
    frames = {}
    for line in su.splitlines():
        parts = line.split("\t")
        if len(parts) >= 2:
            frames[parts[0].rsplit(":", 1)[-1]] = int(parts[1])
    top = [f for f in ("lmpc_step", "solve") if f in frames]
    helpers = [v for f, v in frames.items() if f not in ("lmpc_step", "solve", "lmpc_reference", "main")]
    chain = sum(frames[f] for f in top) + (max(helpers) if helpers else 0) + frames.get("stage", 0)
    return {"functions": frames, "deepest_chain_bytes": int(chain)}


def object_sizes(out_dir: str | Path, cc: str | None = None, cflags: list[str] | None = None,
                 size_tool: str = "size") -> dict:
    """text/data/bss bytes of lmpc.o and lmpc_data.o (``size``), compiled with ``cc`` and ``cflags``."""
    out = Path(out_dir)
    cc = cc or compiler()
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        for src in ("lmpc.c", "lmpc_data.c"):
            obj = Path(tmp) / src.replace(".c", ".o")
            p = subprocess.run([cc, *STRICT, *(cflags or []), "-c", src, "-o", str(obj)], cwd=out,
                               capture_output=True, text=True, timeout=600)
            if p.returncode != 0:
                raise ConfigError(f"codegen: {out}: {cc} failed: {p.stderr.strip()[:300]}")
            q = subprocess.run([size_tool, str(obj)], capture_output=True, text=True, timeout=60)
            nums = re.split(r"\s+", q.stdout.strip().splitlines()[-1].strip())
            res[obj.name] = {"text": int(nums[0]), "data": int(nums[1]), "bss": int(nums[2])}
    return res
