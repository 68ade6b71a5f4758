"""Solvers of the online problem (28)/(41): the one registry by name.

``gfdg`` (default, :mod:`.gfdg`) is the online solver; ``cvxpy`` and ``daqp``
(:mod:`.reference`) solve the very same problem for comparison. Every solver
follows :class:`Solver`: ``solve(data, warm=None) -> SolveResult`` and
``shift_warm(dual, dt)``.

Adding a solver is one module with a class ``X(qp, tol=..., max_iter=..., **opts)``
following :class:`Solver`, plus one line in :data:`REGISTRY`; the config's
``controller.solver`` check, the CLI help and :func:`make_solver` take the names from
:data:`SOLVERS`.
"""

from __future__ import annotations

from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

from ..errors import ConfigError
from ..problem import QPStructure, SolveResult, StageData
from .gfdg import GFDGSolver
from .reference import CvxpySolver, DAQPSolver


@runtime_checkable
class Solver(Protocol):
    """A solver of (28)/(41) for one problem structure ``qp`` (:func:`lmpc_cli.problem.build`).

    ``solve(data, warm)``: one step's solution for the per-step vectors ``data``
    (:func:`lmpc_cli.problem.stage_data`), warm-started from ``warm`` (what
    ``shift_warm`` returned, or None). ``shift_warm(dual, dt)``: the warm start of the
    next solve, ``dt`` s later, from this solve's ``dual`` (None: solve cold).
    """

    name: str

    def solve(self, data: StageData, warm: np.ndarray | None = None) -> SolveResult: ...

    def shift_warm(self, dual: np.ndarray | None, dt: float) -> np.ndarray | None: ...


#: the solvers by name: ``factory(qp, **opts) -> Solver``
REGISTRY: dict[str, Callable[..., Solver]] = {
    "gfdg": GFDGSolver,
    "cvxpy": CvxpySolver,
    "daqp": DAQPSolver,
}

#: the names accepted by :func:`make_solver` (the one list: config, CLI and bench use it)
SOLVERS: tuple[str, ...] = tuple(REGISTRY)


def make_solver(name: str, qp: QPStructure, **opts: Any) -> Solver:
    """Build the solver called ``name`` for the problem structure ``qp``.

    Parameters
    ----------
    name : one of :data:`SOLVERS` (``"gfdg"``, ``"cvxpy"`` or ``"daqp"``)
    qp : from :func:`lmpc_cli.problem.build`
    **opts : passed to the solver's constructor (``tol``, ``max_iter``, ...)

    Raises
    ------
    ConfigError : unknown name, or daqp requested but not installed.
    """
    factory = REGISTRY.get(name) if isinstance(name, str) else None
    if factory is None:
        raise ConfigError(f"solver: unknown name {name!r}; choose one of {', '.join(REGISTRY)}")
    return factory(qp, **opts)
