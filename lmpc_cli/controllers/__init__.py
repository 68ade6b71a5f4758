"""The controllers that fly a plan, by name: the one registry :data:`CONTROLLERS`.

``pmpc`` is the parametrized MPC of Section IV, (28)/(41) (:class:`lmpc_cli.track.Tracker`);
``dmpc`` (finite-horizon discrete MPC through cvxpy + OSQP), ``dmpc-osqp`` (the same QP,
OSQP called directly) and ``lqr`` (clipped discrete LQR) are the baselines it is compared
with (:mod:`.dmpc`, :mod:`.lqr`, what they share in :mod:`.common`).

Adding a controller is one module with a class following :class:`Controller` and a factory
``make_x(plan, cfg, solver=None, **opts)`` (its docstring's first line is the controller's
:func:`summary`), plus one line in :data:`CONTROLLERS`; the CLI's ``--controller``,
``lmpc compare`` and :func:`make` take the names from here.
"""

from __future__ import annotations

from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

from ..artifacts import Plan
from ..codegen import PREFIX as C_PREFIX
from ..codegen import make_c
from ..errors import ConfigError
from ..track import make_pmpc
from .dmpc import make_dmpc, make_dmpc_osqp
from .lqr import make_lqr


@runtime_checkable
class Controller(Protocol):
    """What a flight loop (:mod:`lmpc_cli.fly`, :mod:`lmpc_cli.realtime`) needs of a controller.

    Attributes
    ----------
    x_ref : (K, n) the reference state at each step of the plan (absolute)
    u_ref : (K, m) the reference input at each step (deviation from hover)
    solver_name : recorded in the flight log (``gfdg``, ``osqp``, ``dare``, ...)

    ``step(k, x0)`` returns the step's result: ``u0`` (m,) the input to apply (deviation from
    hover, within the box), ``iterations``, ``converged`` and, optionally, ``u0_raw`` (the
    controller's own input before clipping). ``reset()`` forgets the warm start and any
    in-flight state. Optional: ``commanded(res)`` (the input before clipping, when the result
    does not carry ``u0_raw``), ``qp`` (the online problem's structure, recorded in the log)
    and ``decision_variables()`` (:func:`decision_variables`).
    """

    x_ref: np.ndarray
    u_ref: np.ndarray
    solver_name: str

    def step(self, k: int, x0: np.ndarray) -> Any: ...

    def reset(self) -> None: ...


#: ``factory(plan, cfg, solver=None, **opts) -> Controller``
Factory = Callable[..., Controller]

#: the controllers by name (the one list of names: the CLI, compare and the flight loops use it)
CONTROLLERS: dict[str, Factory] = {
    "pmpc": make_pmpc,
    "dmpc": make_dmpc,
    "dmpc-osqp": make_dmpc_osqp,
    "lqr": make_lqr,
}

#: the names of :data:`CONTROLLERS`, in the registry's order
NAMES: tuple[str, ...] = tuple(CONTROLLERS)


def make(name: str, plan: Plan, cfg, solver: str | None = None, **opts: Any) -> Controller:
    """The controller called ``name`` for ``plan``, tuned from the config's controller section.

    Parameters
    ----------
    name : one of :data:`NAMES`, or ``c:DIR`` (the C library ``lmpc codegen`` wrote to DIR,
        :class:`lmpc_cli.codegen.CController`)
    plan : the plan to track
    cfg : an :class:`lmpc_cli.config.ExperimentConfig` (its controller section)
    solver : the online solver, overriding the config's (used by ``pmpc``; the baselines
        have their own)
    **opts : passed to the controller's constructor (e.g. ``horizon`` for dmpc,
        ``offset_free`` for pmpc)

    Raises
    ------
    ConfigError : unknown name (naming ``--controller`` and listing the names).
    """
    if isinstance(name, str) and name.startswith(C_PREFIX):  # the C library of lmpc codegen in DIR
        return make_c(plan, cfg, solver=solver, lib_dir=name[len(C_PREFIX):], **opts)
    factory = CONTROLLERS.get(name) if isinstance(name, str) else None
    if factory is None:
        raise ConfigError(f"--controller: expected one of {', '.join(CONTROLLERS)}, got {name!r}")
    return factory(plan, cfg, solver=solver, **opts)


def summary(name: str) -> str:
    """What the controller ``name`` is, in a few words (for the CLI help): the first line of its
    factory's docstring, without the final period (``""`` if it has none)."""
    doc = (CONTROLLERS[name].__doc__ or "").strip()
    first = doc.splitlines()[0].strip() if doc else ""
    return first[:-1] if first.endswith(".") else first


def decision_variables(controller: Any) -> dict:
    """Size of the QP a controller solves per step (its ``decision_variables()``).

    A wrapper exposing the controller as ``.inner`` (``compare.Recorded``) is unwrapped.

    Returns
    -------
    dict(variables=int, equalities=int, inequalities=int)

    Raises
    ------
    ConfigError : the controller does not report its size.
    """
    c = controller
    while hasattr(c, "inner"):
        c = c.inner
    count = getattr(c, "decision_variables", None)
    if not callable(count):
        raise ConfigError(f"decision_variables: unknown controller type {type(c).__name__}")
    return count()
