"""Paper figures from the HDF5 artifacts (plan, flight, trial-loop folders).

Figures and the paper, one module each:

* :func:`plot_plan` (:mod:`.plan`) -- Fig. 2 (a specified state, desired vs
  feasible, and an unspecified state of the feasible trajectory), the xy path
  and the inputs.
* :func:`plot_flight` (:mod:`.flight`) -- one flight: xy path, states,
  inputs, solver timing.
* :func:`plot_report` (:mod:`.report`) -- Fig. 4 (xy paths of all trials of
  the learning loop) and the xy error per trial.
* :func:`plot_compare` (:mod:`.compare`) -- xy paths of several controllers.

:mod:`.style` holds what every figure shares (palette, rc style, sizes,
labels, display units, atomic saving) and :mod:`.inputs` the inputs figure of
plans and flights. Artifacts are read only through :mod:`lmpc_cli.artifacts`
(a file that breaks the contract raises its
:class:`lmpc_cli.errors.ArtifactError`, naming the file and the item), and
tracking errors are those of :func:`lmpc_cli.metrics.tracking_errors`.
"""

from .compare import plot_compare
from .flight import plot_flight
from .plan import plot_plan
from .report import plot_report

__all__ = ["plot_plan", "plot_flight", "plot_report", "plot_compare"]
