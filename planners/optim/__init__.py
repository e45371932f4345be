"""The optimisers of problem (5): tunnel OCP and the full collision-avoidance baseline.

The only package of ``planners`` that imports CasADi — and only when a solver is used: the
settings (:mod:`planners.optim.settings`) import without it, and the names below are loaded
on first access (PEP 562), so configuring a planner does not load CasADi.
"""

import importlib

_HOME = {
    "Boundary": "boundary",
    "boundary_from": "boundary",
    "euler_defects": "boundary",
    "SOLVERS": "settings",
    "OcpSolution": "settings",
    "OcpWeights": "settings",
    "SolverSettings": "settings",
    "BoxConstraints": "tunnel_ocp",
    "box_constraints": "tunnel_ocp",
    "box_index": "tunnel_ocp",
    "solve_tunnel_ocp": "tunnel_ocp",
    "tunnel_problem": "tunnel_ocp",
}


def __getattr__(name: str):
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{home}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + list(_HOME))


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
