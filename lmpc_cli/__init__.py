"""lmpc: Laguerre-parametrized infinite-horizon MPC with iterative learning.

Implements Sferrazza, Muehlebach and D'Andrea, "Trajectory Tracking and
Iterative Learning on an Unmanned Aerial Vehicle using Parametrized Model
Predictive Control" (the paper). Equation numbers in docstrings refer to it.
"""

__version__ = "0.1.0"
