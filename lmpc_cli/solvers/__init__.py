"""Solvers of the online problem (28)/(41): a registry by name.

``gfdg`` (default, :mod:`.gfdg`) is the online solver; ``cvxpy`` and ``daqp``
(:mod:`.reference`) solve the very same problem for comparison. Every solver
has ``solve(data, warm=None) -> SolveResult`` and ``shift_warm(dual, dt)``.
"""

from __future__ import annotations

from typing import Any

from ..errors import ConfigError
from ..problem import QPStructure

#: the names accepted by :func:`make_solver`
SOLVERS = ("gfdg", "cvxpy", "daqp")


def make_solver(name: str, qp: QPStructure, **opts: Any):
    """Build the solver called ``name`` for the problem structure ``qp``.

    Parameters
    ----------
    name : ``"gfdg"``, ``"cvxpy"`` or ``"daqp"``
    qp : from :func:`lmpc_cli.problem.build`
    **opts : passed to the solver's constructor (``tol``, ``max_iter``, ...)

    Raises
    ------
    ConfigError : unknown name, or daqp requested but not installed.
    """
    if name == "gfdg":
        from .gfdg import GFDGSolver

        return GFDGSolver(qp, **opts)
    if name == "cvxpy":
        from .reference import CvxpySolver

        return CvxpySolver(qp, **opts)
    if name == "daqp":
        from .reference import DAQPSolver

        return DAQPSolver(qp, **opts)
    raise ConfigError(f"solver: unknown name {name!r}; choose one of {', '.join(SOLVERS)}")
