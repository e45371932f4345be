"""The optimisers of problem (5): tunnel OCP and the full collision-avoidance baseline.

The only package of ``planners`` that imports CasADi.
"""

from .boundary import Boundary, boundary_from, euler_defects
from .settings import SOLVERS, OcpSolution, OcpWeights, SolverSettings
from .tunnel_ocp import BoxConstraints, box_constraints, box_index, solve_tunnel_ocp, tunnel_problem

__all__ = [
    "SOLVERS",
    "Boundary",
    "BoxConstraints",
    "OcpSolution",
    "OcpWeights",
    "SolverSettings",
    "box_constraints",
    "box_index",
    "boundary_from",
    "euler_defects",
    "solve_tunnel_ocp",
    "tunnel_problem",
]
