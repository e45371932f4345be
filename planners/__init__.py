"""TunnelPark planners: the tunnel-based optimal-control parking planner of Li et al.

Pure numpy/shapely; CasADi is imported only by the optimiser modules (``planners.optim``),
and gymnasium never.
"""

from .datatypes import Configuration, PlanResult, PlanStatus, Scenario, Trajectory, Tunnel
from .vehicle import VehicleParams, preset

__all__ = [
    "Configuration",
    "PlanResult",
    "PlanStatus",
    "Scenario",
    "Trajectory",
    "Tunnel",
    "VehicleParams",
    "preset",
]
