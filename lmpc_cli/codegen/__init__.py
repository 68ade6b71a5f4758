r"""The tracking controller as dependency-free C99 (``lmpc codegen``, docs/codegen.md).

:func:`generate` writes the library of a plan's controller; :class:`CController` flies a
compiled library through ctypes and follows :class:`lmpc_cli.controllers.Controller`, so
``lmpc fly --controller c:DIR`` runs every simulator and link feature with the C code.
"""

from __future__ import annotations

import ctypes
import dataclasses
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ..artifacts import Plan
from ..errors import ArtifactError, ConfigError, RunTimeFailure
from .generator import (FILES, STRICT, build, compiler, fingerprint, generate, make_tracker, object_sizes,
                        stack_usage)

__all__ = ["CController", "CResult", "FILES", "STRICT", "build", "compiler", "export", "fingerprint", "generate",
           "make_c", "make_tracker", "object_sizes", "stack_usage", "PREFIX"]

#: ``--controller c:DIR``
PREFIX = "c:"

#: lmpc_step's status codes
STATUS = {0: "optimal", 1: "max_iter", 2: "infeasible", 3: "bad_input"}


@dataclasses.dataclass
class CResult:
    """One step of the C controller: as :class:`lmpc_cli.problem.SolveResult` where a flight needs it."""

    status: str
    u0: np.ndarray
    u0_raw: np.ndarray
    iterations: int
    residual: float

    @property
    def converged(self) -> bool:
        return self.status == "optimal"


class _Info(ctypes.Structure):
    pass


class CController:
    """The generated library in ``lib_dir`` as a controller (step, reset, x_ref, u_ref, solver_name).

    Parameters
    ----------
    lib_dir : the output of :func:`generate` (``liblmpc.so`` is compiled there when missing)
    plan, cfg : when given, checked against the fingerprint the library was generated for

    Each instance loads its own copy of the library (the C state is static: one per load).
    A non-finite state raises :class:`lmpc_cli.errors.RunTimeFailure`, as the Python controller.
    """

    solver_name = "gfdg-c"

    def __init__(self, lib_dir: str | Path, plan: Plan | None = None, cfg=None):
        d = Path(lib_dir)
        meta_path = d / "lmpc_codegen.json"
        try:
            meta = json.loads(meta_path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"--controller c:{d}: no generated library there (no lmpc_codegen.json); "
                              "run lmpc codegen PLAN -o DIR first") from None
        except (OSError, ValueError) as exc:
            raise ConfigError(f"--controller c:{d}: unreadable lmpc_codegen.json ({exc})") from None
        if plan is not None and cfg is not None and meta.get("fingerprint") != fingerprint(plan, cfg):
            raise ArtifactError(f"--controller c:{d}: the library was generated for another plan or tuning "
                                f"(fingerprint {meta.get('fingerprint')}); run lmpc codegen again")
        if meta.get("precision") not in ("double", "float"):
            raise ConfigError(f"--controller c:{d}: lmpc_codegen.json has no valid precision")
        self.meta = meta
        self.real = ctypes.c_float if meta["precision"] == "float" else ctypes.c_double
        npd = np.float32 if meta["precision"] == "float" else np.float64
        sz = meta["sizes"]
        self.n, self.m, self.K = int(sz["n"]), int(sz["m"]), int(sz["K"])
        lib = d / "liblmpc.so"
        srcs = [d / f for f in ("lmpc.h", "lmpc.c", "lmpc_data.c")]
        if not lib.exists() or any(s.stat().st_mtime > lib.stat().st_mtime for s in srcs if s.exists()):
            build(d)
        self._tmp = tempfile.mkdtemp(prefix="lmpc-c-")
        priv = Path(self._tmp) / "liblmpc.so"
        shutil.copyfile(lib, priv)
        try:
            self._lib = ctypes.CDLL(str(priv))
        except OSError as exc:
            raise ConfigError(f"--controller c:{d}: cannot load liblmpc.so ({exc})") from None
        finally:
            os.unlink(priv)
            os.rmdir(self._tmp)

        class Info(ctypes.Structure):
            _fields_ = [("status", ctypes.c_int), ("iterations", ctypes.c_int), ("residual", self.real),
                        ("u_raw", self.real * self.m)]

        self._info = Info()
        arr_n, arr_m = self.real * self.n, self.real * self.m
        self._x, self._u, self._xr, self._ur = arr_n(), arr_m(), arr_n(), arr_m()
        try:
            self._lib.lmpc_step.argtypes = [ctypes.c_int, arr_n, arr_m, ctypes.POINTER(Info)]
            self._lib.lmpc_step.restype = ctypes.c_int
            self._lib.lmpc_reference.argtypes = [ctypes.c_int, arr_n, arr_m]
            self._lib.lmpc_reference.restype = ctypes.c_int
            self._lib.lmpc_prepare.argtypes = [ctypes.c_int]
            self._lib.lmpc_prepare.restype = ctypes.c_int
        except AttributeError as exc:
            raise ConfigError(f"--controller c:{d}: liblmpc.so lacks a function of this lmpc ({exc}); "
                              "run lmpc codegen again") from None
        #: the library carries the offset-free estimate (controller.offset_free)
        self.offset_free = bool(meta.get("offset_free"))
        if self.offset_free:
            try:
                self._lib.lmpc_estimate.argtypes = [arr_n, arr_m, arr_n]
                self._lib.lmpc_estimate.restype = None
            except AttributeError as exc:
                raise ConfigError(f"--controller c:{d}: liblmpc.so lacks lmpc_estimate ({exc}); "
                                  "run lmpc codegen again") from None
        self._lib.lmpc_init()
        self._npd = npd
        xr = np.empty((self.K, self.n))
        ur = np.empty((self.K, self.m))
        for k in range(self.K):
            self._lib.lmpc_reference(k, self._xr, self._ur)
            xr[k] = np.frombuffer(self._xr, dtype=npd)
            ur[k] = np.frombuffer(self._ur, dtype=npd)
        self.x_ref, self.u_ref = xr, ur
        self._xv = np.frombuffer(self._x, dtype=npd)
        self._uv = np.frombuffer(self._u, dtype=npd)
        self._rawv = np.frombuffer(self._info.u_raw, dtype=npd)

    def step(self, k: int, x0: np.ndarray) -> CResult:
        """``lmpc_step(k, x0)``: the input (deviation from hover) within the box."""
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (self.n,):
            raise ConfigError(f"c controller: state of shape {x0.shape}, expected ({self.n},)")
        if not np.all(np.isfinite(x0)):
            raise RunTimeFailure("c controller: the state estimate is not finite (NaN or inf)")
        if not 0 <= int(k) < self.K:
            raise ConfigError(f"c controller: step {k} outside the plan's 0..{self.K - 1}")
        self._xv[:] = x0
        code = self._lib.lmpc_step(int(k), self._x, self._u, ctypes.byref(self._info))
        if code == 3:
            raise RunTimeFailure(f"c controller: lmpc_step({k}) refused its input (status 3)")
        return CResult(STATUS[code], self._uv.astype(float), self._rawv.astype(float),
                       int(self._info.iterations), float(self._info.residual))

    def prepare(self, k: int) -> None:
        """``lmpc_prepare(k)``: the state-independent part of step k, ahead of :meth:`step`."""
        if self._lib.lmpc_prepare(int(k)) != 0:
            raise ConfigError(f"c controller: step {k} outside the plan's 0..{self.K - 1}")

    def reset(self) -> None:
        """Forget the warm start and the offset-free estimate (``lmpc_reset``)."""
        self._lib.lmpc_reset()

    def estimate(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``lmpc_estimate``: the offset-free target (x_s (n,), u_s (m,)) and the filtered model error
        w (n,) after the last step (as :class:`lmpc_cli.estimate.OffsetFree`'s ``target`` and ``w``).
        ConfigError for a library without the estimate."""
        if not self.offset_free:
            raise ConfigError("c controller: the library has no offset-free estimate (controller.offset_free)")
        xs, us, w = (self.real * self.n)(), (self.real * self.m)(), (self.real * self.n)()
        self._lib.lmpc_estimate(xs, us, w)
        npd = self._npd
        return (np.frombuffer(xs, dtype=npd).astype(float), np.frombuffer(us, dtype=npd).astype(float),
                np.frombuffer(w, dtype=npd).astype(float))

    def decision_variables(self) -> dict:
        """The same QP as pmpc's: n s + m s variables, n s + n equalities, m s_c bounds."""
        sz = self.meta["sizes"]
        n, m, s = sz["n"], sz["m"], sz["s"]
        return {"variables": n * s + m * s, "equalities": n * s + n, "inequalities": m * sz["s_c"]}


def export(plan: Plan, cfg, out_dir: str | Path, plan_path: str | Path = "plan", precision: str = "double",
           tables: str = "auto") -> dict:
    """``lmpc codegen``: the C library of ``plan``'s controller tuned by ``cfg`` (a checked plan, see
    ``stages.check_plan``), after checking that ``cfg`` is the plan's model and sampling time.

    Returns the report of :func:`generate`. ArtifactError when the config does not match the plan.
    """
    if cfg.model.fingerprint() != plan.model.fingerprint():
        raise ArtifactError(f"{plan_path}: plan was made for another model than the configuration describes "
                            f"({plan.model.name}, n={plan.model.n}, m={plan.model.m}); regenerate it")
    if not np.isclose(cfg.controller.Ts, plan.Ts):
        raise ArtifactError(f"{plan_path}: plan made for Ts={plan.Ts:g}, the configuration has "
                            f"Ts={cfg.controller.Ts:g}")
    return generate(plan, cfg, out_dir, precision=precision, tables=tables)


def make_c(plan: Plan, cfg, solver: str | None = None, lib_dir: str | Path | None = None, **opts) -> CController:
    """The generated C controller (lmpc codegen), from DIR of ``--controller c:DIR``."""
    if lib_dir is None:
        raise ConfigError("--controller c:DIR: give the directory lmpc codegen wrote")
    if solver not in (None, "gfdg"):
        raise ConfigError(f"--solver: the C controller runs gfdg, not {solver!r}")
    if opts:
        raise ConfigError(f"c controller: options {sorted(opts)} are not supported")
    return CController(lib_dir, plan, cfg)
