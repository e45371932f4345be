"""Parts shared by the tunnel OCP and the full collision-avoidance OCP, under their old module
path: the settings (:mod:`.settings`), boundary values and guesses (:mod:`.boundary`) and the
NLP itself (:mod:`.stage_problem`). New code imports from those rooms or :mod:`planners.optim`.
"""

from .boundary import Boundary, boundary_from, euler_defects, prepare_guess
from .settings import SOLVERS, OcpSolution, OcpWeights, SolverSettings
from .stage_problem import NU, NX, StageProblem

__all__ = [
    "SOLVERS",
    "SolverSettings",
    "OcpWeights",
    "OcpSolution",
    "StageProblem",
    "Boundary",
    "boundary_from",
    "euler_defects",
    "prepare_guess",
    "NX",
    "NU",
]
