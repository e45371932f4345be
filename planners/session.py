"""One scene's planning and checking, as a client of the planner (the expert) needs them.

A :class:`PlanningSession` is made once per scene (``PlanningSession(scenario, vehicle)``) and
holds what planning from that scene and checking poses in it share: the scene's cached
obstacle map (:func:`planners.geometry.obstacle_map`), its distance field (built on first
use) and the exact car-rectangle checkers on it. Its methods are the planner's entry points
for a closed-loop user:

* :meth:`~PlanningSession.plan`: the whole pipeline (hybrid A*, tunnels, OCP, exact check)
  from the scene's start or from another state;
* :meth:`~PlanningSession.reoptimise`: a plan's own coarse path optimised again with other
  settings (the hybrid A* search is deterministic, so it is not run again);
* :meth:`~PlanningSession.optimise_from`: the OCP stage (tunnels, OCP, its recovery ladder,
  exact check) from a state on a given initial guess;
* :meth:`~PlanningSession.solve_window`: one tunnel build and one OCP solve per guess between
  two given states (no recovery, no verification);
* :meth:`~PlanningSession.verify`, :meth:`~PlanningSession.collides`,
  :meth:`~PlanningSession.screen`, :meth:`~PlanningSession.sweep_collides`: exact and
  pre-tested collision checks of the car;
* :meth:`PlanningSession.prepare`: build the OCP solvers of a configuration ahead of time.

It also re-exports the configuration types a client sets (:class:`PlannerConfig`,
:class:`OptimiserConfig`, :class:`TunnelConfig`, :class:`SolverSettings`) and the curve tools
of the coarse stage that the expert's recovery manoeuvres use (:func:`rs_batch`,
:func:`relative_pose`, :class:`GridProfile`), so that such a client imports from the planner
only this module and the plain types (:mod:`planners.datatypes`, :mod:`planners.vehicle`,
:mod:`planners.kinematics`).

Importing this module does not import CasADi: the OCP modules (and with them
``OptimiserConfig`` and ``SolverSettings``, which live there) are imported on first use.

Units: metres, seconds, radians.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from .coarse import CarChecker, DistanceField
from .coarse.reeds_shepp import relative_pose, rs_batch
from .coarse.time_course import GridProfile
from .datatypes import Configuration, PlanResult, Scenario, Trajectory, Tunnel
from .geometry import ObstacleMap, VerifyReport, obstacle_map, verify_trajectory
from .pipeline import PlannerConfig, plan
from .tunnels import TunnelConfig
from .vehicle import VehicleParams

if TYPE_CHECKING:
    from .optim import SolverSettings
    from .tunnel_stage import OptimiseOutcome, OptimiserConfig

__all__ = [
    "PlanningSession",
    "WindowSolution",
    "PlannerConfig",
    "OptimiserConfig",
    "TunnelConfig",
    "SolverSettings",
    "VerifyReport",
    "ObstacleMap",
    "CarChecker",
    "DistanceField",
    "GridProfile",
    "relative_pose",
    "rs_batch",
]

#: names served on first access (their modules import CasADi)
_DEFERRED = {"OptimiserConfig": "planners.tunnel_stage", "SolverSettings": "planners.optim"}


def __getattr__(name: str) -> Any:
    if name in _DEFERRED:
        import importlib

        value = getattr(importlib.import_module(_DEFERRED[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True, eq=False)
class WindowSolution:
    """What :meth:`PlanningSession.solve_window` found: ``status`` ``"ok"``, ``"tunnel
    failed"`` (no guess gave usable tunnels) or ``"ocp <planner status>"``; ``trajectory``
    (None unless ok) and the ``tunnels`` it was solved in."""

    status: str
    trajectory: Trajectory | None = None
    tunnels: tuple[Tunnel, ...] = ()

    @property
    def success(self) -> bool:
        return self.status == "ok"


class PlanningSession:
    """Planning and checking in one scene (see the module docstring).

    ``scenario``: the scene (its obstacles and region; its start and goal are the defaults of
    :meth:`plan`); ``vehicle``: the car whose body the checks test (a check may name another
    car, e.g. one of the same body with other control limits).
    """

    def __init__(
        self,
        scenario: Scenario,
        vehicle: VehicleParams,
        *,
        omap: ObstacleMap | None = None,
        field: DistanceField | None = None,
    ):
        if not isinstance(scenario, Scenario):
            raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
        if not isinstance(vehicle, VehicleParams):
            raise ValueError(f"vehicle must be VehicleParams, got {type(vehicle).__name__}")
        if omap is not None and not isinstance(omap, ObstacleMap):
            raise ValueError(f"omap must be an ObstacleMap or None, got {type(omap).__name__}")
        if field is not None and not isinstance(field, DistanceField):
            raise ValueError(f"field must be a DistanceField or None, got {type(field).__name__}")
        self.scenario = scenario
        self.vehicle = vehicle
        #: the scene's obstacle map (``omap`` when given, else the cached one of the scene)
        self.omap: ObstacleMap = obstacle_map(scenario) if omap is None else omap
        self._field = field
        self._checkers: dict[tuple[VehicleParams, float], CarChecker] = {}

    @classmethod
    def of_map(
        cls, omap: ObstacleMap, vehicle: VehicleParams, field: DistanceField | None = None
    ) -> PlanningSession:
        """A session on an existing obstacle map (and distance field) of ``omap.scenario``."""
        if not isinstance(omap, ObstacleMap):
            raise ValueError(f"omap must be an ObstacleMap, got {type(omap).__name__}")
        return cls(omap.scenario, vehicle, omap=omap, field=field)

    # ---------------------------------------------------------------- the scene
    @property
    def field(self) -> DistanceField:
        """The scene's distance field (bounds on the distance to the obstacles; built once)."""
        if self._field is None:
            self._field = DistanceField(self.scenario)
        return self._field

    def task(
        self, start: Configuration | None = None, goal: Configuration | None = None
    ) -> Scenario:
        """The scene with ``start`` and / or ``goal`` replaced (the scene itself for neither)."""
        changes = {}
        if start is not None:
            changes["start"] = start
        if goal is not None:
            changes["goal"] = goal
        return replace(self.scenario, **changes) if changes else self.scenario

    # ---------------------------------------------------------------- planning
    def plan(
        self,
        vehicle: VehicleParams,
        config: PlannerConfig,
        *,
        start: Configuration | None = None,
        stage: str = "full",
        time_budget: float | None = None,
    ) -> PlanResult:
        """:func:`planners.pipeline.plan` of the scene (from ``start`` when given) for the car
        ``vehicle`` (whose limits the plan obeys) with ``config``."""
        return plan(self.task(start), vehicle, config, stage=stage, time_budget=time_budget)

    def reoptimise(
        self,
        result: PlanResult,
        vehicle: VehicleParams,
        config: PlannerConfig,
        *,
        start: Configuration | None = None,
        name: str = "reoptimise",
    ) -> PlanResult:
        """``result``'s coarse path optimised again with ``config``'s optimiser and its whole
        time budget (a :meth:`plan` from scratch where ``result`` has no coarse path).

        ``start``: the start ``result`` was planned from (default: the scene's). The returned
        result's ``times`` add the new call (under ``name``) to ``result``'s, and its ``info``
        has ``name: True``."""
        from .tunnel_stage import optimise

        task = self.task(start)
        if result.coarse is None:
            return plan(task, vehicle, config, stage="full")
        t0 = time.perf_counter()
        # in the planner's own local frame (start at the origin), as plan() does
        local = task.to_local()
        dx, dy = task.start.x, task.start.y
        out = optimise(
            local,
            result.coarse.shifted(-dx, -dy),
            vehicle=vehicle,
            config=config.optimiser_config(),
            deadline=t0 + config.time_budget,
        )
        spent = time.perf_counter() - t0
        shift = np.array([dx, dy])
        times = dict(result.times)
        times[name] = times.get(name, 0.0) + spent
        times["total"] = float(result.times.get("total", 0.0)) + spent
        return replace(
            result,
            status=out.status,
            trajectory=None if out.trajectory is None else out.trajectory.shifted(dx, dy),
            tunnels=tuple(Tunnel(t.vertices + shift, t.label, t.offset) for t in out.tunnels),
            failed_stage=out.failed_stage,
            message=out.message,
            times=times,
            info={**dict(result.info), name: True},
        )

    def optimise_from(
        self,
        start: Configuration,
        guess: Trajectory,
        vehicle: VehicleParams,
        config: OptimiserConfig,
    ) -> OptimiseOutcome:
        """The OCP stage (:func:`planners.tunnel_stage.optimise`: tunnels grown around
        ``guess``, the OCP from it, the stage's recovery ladder, the exact check) from ``start``
        to the scene's goal, in the scene's frame."""
        from .tunnel_stage import optimise

        return optimise(self.task(start), guess, vehicle=vehicle, omap=self.omap, config=config)

    def solve_window(
        self,
        start: Configuration,
        goal: Configuration,
        guesses: tuple[Trajectory, ...] | list[Trajectory],
        vehicle: VehicleParams,
        config: OptimiserConfig,
    ) -> WindowSolution:
        """One OCP between two states: for each of ``guesses`` in turn, tunnels grown around it
        and one solve from it (:func:`planners.tunnel_stage.solve_on_tunnels`), until a guess
        gives usable tunnels. A guess from a start at rest (v = a = 0) is first delayed by
        one element (:func:`planners.tunnel_stage.with_start_dwell`). Not verified."""
        from .tunnel_stage import solve_on_tunnels, with_start_dwell

        task = self.task(start, goal)
        ts = sol = None
        for guess in guesses:
            if start.v == 0.0 and start.a == 0.0:
                guess = with_start_dwell(guess, config.n_fe)
            ts, sol, _, _ = solve_on_tunnels(task, guess, guess, vehicle, self.omap, config)
            if sol is not None:
                break
        if sol is None:
            return WindowSolution("tunnel failed")
        if not sol.success:
            return WindowSolution(f"ocp {sol.status.value}", None, tuple(ts.tunnels))
        return WindowSolution("ok", sol.trajectory, tuple(ts.tunnels))

    @staticmethod
    def prepare(config: OptimiserConfig | None = None, max_denser: int = 2) -> float:
        """Build (and cache) the OCP solvers ``config`` may need
        (:func:`planners.tunnel_stage.prepare_solvers`). Returns the seconds spent."""
        from .tunnel_stage import prepare_solvers

        return prepare_solvers(config, max_denser=max_denser)

    # ---------------------------------------------------------------- checking
    def verify(
        self,
        trajectory: Trajectory,
        *,
        vehicle: VehicleParams | None = None,
        max_step: float = 0.02,
        margin: float = 0.0,
    ) -> VerifyReport:
        """The exact check of ``trajectory`` (:func:`planners.geometry.verify_trajectory`)."""
        veh = self.vehicle if vehicle is None else vehicle
        return verify_trajectory(trajectory, self.omap, veh, max_step=max_step, margin=margin)

    def checker(self, margin: float = 0.0, vehicle: VehicleParams | None = None) -> CarChecker:
        """The car rectangle grown by ``margin`` (m) on the scene's distance field: a pre-test
        (``classify``) and the exact test (``exact``) of poses (one per car and margin)."""
        veh = self.vehicle if vehicle is None else vehicle
        key = (veh, float(margin))
        chk = self._checkers.get(key)
        if chk is None:
            chk = self._checkers[key] = CarChecker(self.omap, self.field, veh, margin)
        return chk

    def collides(
        self, poses: np.ndarray, margin: float = 0.0, vehicle: VehicleParams | None = None
    ) -> np.ndarray:
        """Exact test of poses (K, 3) [x, y, theta]: (K,) True where the car rectangle grown by
        ``margin`` (m) touches an obstacle or leaves the region."""
        veh = self.vehicle if vehicle is None else vehicle
        return self.omap.rects_collide(poses, np.array(veh.body_box(margin)))

    def screen(
        self, poses: np.ndarray, margin: float = 0.0, vehicle: VehicleParams | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The distance-field pre-test of poses (K, 3): (certainly colliding, undecided) masks
        (K,); the rest are certainly clear."""
        return self.checker(margin, vehicle).classify(poses)

    def sweep_collides(self, poses: np.ndarray, vehicle: VehicleParams | None = None) -> bool:
        """Does the car rectangle touch anything at any of poses (K, 3)? The pre-test decides
        the poses far from everything, the exact test the rest."""
        certain, undecided = self.screen(poses, 0.0, vehicle)
        if np.any(certain):
            return True
        return bool(np.any(undecided) and np.any(self.collides(poses[undecided], 0.0, vehicle)))
