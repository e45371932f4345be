"""The planning pipeline: scenario -> hybrid A* -> time course -> (optimiser) -> exact check.

:func:`plan` shifts the scenario into a local frame (its start at the origin: TPCAP cases
13-15 lie about 1e9 m from the origin, where a float64 keeps only ~1e-7 m), plans there and
returns every trajectory in the scenario's own frame. A result is a success only after the
exact footprint check (:func:`planners.geometry.verify_trajectory`, samples <= 2 cm of travel
apart) has passed.

Stages: ``"coarse"`` returns the verified Traj_P of Section III-B; ``"full"`` goes on to the
tunnel-based optimal control problem (``planners.tunnel_stage``).
"""

from __future__ import annotations

import importlib.util
import sys
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .coarse import CoarsePath, HybridAStar, HybridAStarConfig
from .coarse.time_course import TimeCourse
from .datatypes import PlanResult, PlanStatus, Scenario, Tunnel
from .geometry import obstacle_map, verify_trajectory
from .validation import check_choice, check_int, check_number, check_type
from .vehicle import VehicleParams

__all__ = ["PlannerConfig", "plan", "result_summary", "STAGES"]

STAGES = ("coarse", "full")


@dataclass(frozen=True)
class PlannerConfig:
    """Settings of the whole pipeline.

    ``search`` configures the hybrid A*; ``time_budget`` (s) bounds the whole plan (the search
    gets what is left of it). ``optimiser``: the settings of the "full" stage, a
    :class:`planners.tunnel_stage.OptimiserConfig` (None: its defaults; typed loosely so that
    importing this module does not import casadi).

    ``n_fe`` (the number of finite elements of the OCP grid) and ``verify_step`` (m, the
    largest travel between the poses of the exact check) are handed on to the optimiser: a
    value given here overrides the optimiser's own; None (the default) keeps the optimiser's
    (60 elements, 0.02 m unless ``optimiser`` says otherwise). The coarse stage's exact check
    uses the same ``verify_step``. :meth:`optimiser_config` is the optimiser configuration
    the full stage runs with.
    """

    search: HybridAStarConfig = field(default_factory=HybridAStarConfig)
    time_budget: float = 10.0
    verify_step: float | None = None
    n_fe: int | None = None
    optimiser: Any = None

    def __post_init__(self) -> None:
        check_type("PlannerConfig", "search", self.search, HybridAStarConfig)
        check_number("PlannerConfig", "time_budget", self.time_budget, lo=0, lo_open=True)
        if self.verify_step is not None:
            check_number("PlannerConfig", "verify_step", self.verify_step, lo=0, lo_open=True)
        if self.n_fe is not None:
            check_int("PlannerConfig", "n_fe", self.n_fe, lo=2)
        if self.optimiser is not None:
            # an OptimiserConfig exists only once its module is imported: look it up there
            # (importing it here would import casadi)
            mod = sys.modules.get("planners.tunnel_stage")
            if mod is None or not isinstance(self.optimiser, mod.OptimiserConfig):
                raise ValueError(
                    "PlannerConfig.optimiser must be a planners.tunnel_stage.OptimiserConfig "
                    f"or None, got {type(self.optimiser).__name__}"
                )

    @property
    def coarse_verify_step(self) -> float:
        """The exact check's step (m) of the coarse stage: ``verify_step``, else the
        optimiser's, else 0.02."""
        if self.verify_step is not None:
            return float(self.verify_step)
        if self.optimiser is not None:
            return float(self.optimiser.verify_step)
        return _DEFAULT_VERIFY_STEP

    def optimiser_config(self):
        """The :class:`~planners.tunnel_stage.OptimiserConfig` of the full stage, with
        ``n_fe`` and ``verify_step`` of this config handed on where they are set (imports
        casadi)."""
        from .tunnel_stage import OptimiserConfig

        opt = OptimiserConfig() if self.optimiser is None else self.optimiser
        changes = {}
        if self.n_fe is not None and self.n_fe != opt.n_fe:
            changes["n_fe"] = int(self.n_fe)
        if self.verify_step is not None and self.verify_step != opt.verify_step:
            changes["verify_step"] = float(self.verify_step)
        return opt.with_(**changes) if changes else opt

    def with_(self, **changes) -> PlannerConfig:
        return replace(self, **changes)


_DEFAULT_VERIFY_STEP = 0.02


def _tunnel_stage_available() -> bool:
    return importlib.util.find_spec("planners.tunnel_stage") is not None


def plan(
    scenario: Scenario,
    vehicle: VehicleParams | None = None,
    config: PlannerConfig | None = None,
    stage: str = "full",
    time_budget: float | None = None,
    deadline: float | None = None,
) -> PlanResult:
    """Plan a parking manoeuvre for ``scenario``.

    ``stage``: ``"coarse"`` (hybrid A* + minimum-time course, verified) or ``"full"`` (then the
    tunnel OCP). ``time_budget`` (s, default ``config.time_budget``) and ``deadline`` (an
    absolute ``time.perf_counter()`` value) bound the whole call; the earlier one wins.

    Returns a :class:`PlanResult` in the scenario's own frame. ``times`` holds per-stage wall
    seconds ("coarse", "time_course", "verify", "total"); ``info`` holds ``path_length`` (m),
    ``gear_changes``, ``min_clearance`` (m, of the verified trajectory), ``expansions``,
    ``disc_fit_fraction`` and ``coarse_path`` (the :class:`CoarsePath`, scenario frame).
    Infeasible tasks are results (START_IN_COLLISION, GOAL_IN_COLLISION, NO_COARSE_PATH,
    TIMEOUT, UNSAFE_AFTER_VERIFY), wrong arguments raise ``ValueError``.
    """
    t_start = time.perf_counter()
    check_choice("plan", "stage", stage, STAGES)
    check_type("plan", "scenario", scenario, Scenario)
    vehicle = vehicle or VehicleParams()
    check_type("plan", "vehicle", vehicle, VehicleParams)
    config = config or PlannerConfig()
    check_type("plan", "config", config, PlannerConfig)
    if time_budget is not None:
        check_number("plan", "time_budget", time_budget, lo=0, lo_open=True)
    if stage == "full" and not _tunnel_stage_available():
        raise ValueError("stage 'full' needs planners.tunnel_stage, which is not installed")
    budget = config.time_budget if time_budget is None else float(time_budget)
    end = t_start + budget
    if deadline is not None:
        end = min(end, float(deadline))

    # ------------------------------------------------------------ local frame
    local = scenario.to_local()
    dx, dy = scenario.start.x, scenario.start.y  # local + (dx, dy) = scenario frame
    times: dict[str, float] = {}
    info: dict = {}

    def result(status, failed_stage=None, message="", trajectory=None, coarse=None):
        times["total"] = time.perf_counter() - t_start
        return PlanResult(
            status,
            trajectory=None if trajectory is None else trajectory.shifted(dx, dy),
            coarse=None if coarse is None else coarse.shifted(dx, dy),
            failed_stage=failed_stage,
            message=message,
            times=dict(times),
            info=dict(info),
        )

    # ------------------------------------------------------------ coarse path
    t0 = time.perf_counter()
    search_cfg = config.search.with_(time_budget=max(1e-3, end - t0))
    searcher = HybridAStar(local, vehicle, search_cfg)
    found = searcher.search(deadline=end)
    times["coarse"] = time.perf_counter() - t0
    info["expansions"] = found.expansions
    info["search"] = dict(found.info)
    if not found.success:
        return result(found.status, "coarse", found.message)
    path: CoarsePath = found.path
    info["path_length"] = path.length
    info["gear_changes"] = path.n_gear_changes
    info["disc_fit_fraction"] = path.disc_fit_fraction
    info["coarse_path"] = path.shifted(dx, dy)

    # ------------------------------------------------------------ time course
    t0 = time.perf_counter()
    if stage == "full":
        # The optimiser's initial guess is the paper's Traj_P: the minimum-time speed profile
        # with the path's steer held per primitive (its steering rate is unbounded at steer
        # changes; the OCP enforces eq. (2)); see docs/notes/planners.md for why not the
        # steering-rate-limited course.
        course = TimeCourse(path, vehicle, limit_steer_rate=False)
    else:
        # The coarse stage's own result keeps every bound of eq. (2), omega included, and the
        # steer of the boundary conditions (3) at both ends.
        course = TimeCourse(path, vehicle, phi_start=local.start.phi, phi_end=local.goal.phi)
    traj_p = course.trajectory()
    times["time_course"] = time.perf_counter() - t0

    if stage == "full":
        # ======================================================================
        # CALL SITE of the optimiser (Sections III-C/D and II): the tunnel OCP.
        # Inputs are in the LOCAL frame; its outcome is shifted back here.
        # (Imported here: casadi stays out of `import planners.pipeline`.)
        # ======================================================================
        from . import tunnel_stage

        omap = obstacle_map(local)
        outcome = tunnel_stage.optimise(
            local,
            traj_p,
            path,
            vehicle=vehicle,
            omap=omap,
            config=config.optimiser_config(),
            deadline=end,
        )
        times.update({k: float(v) for k, v in outcome.times.items()})
        info.update(dict(outcome.info))
        times["total"] = time.perf_counter() - t_start
        return PlanResult(
            outcome.status,
            trajectory=None if outcome.trajectory is None else outcome.trajectory.shifted(dx, dy),
            coarse=traj_p.shifted(dx, dy),
            tunnels=tuple(
                Tunnel(t.vertices + np.array([dx, dy]), t.label, t.offset) for t in outcome.tunnels
            ),
            failed_stage=outcome.failed_stage,
            message=outcome.message,
            times=dict(times),
            info=dict(info),
        )

    # ------------------------------------------------------------ exact check
    t0 = time.perf_counter()
    report = verify_trajectory(
        traj_p, obstacle_map(local), vehicle, max_step=config.coarse_verify_step
    )
    times["verify"] = time.perf_counter() - t0
    info["min_clearance"] = report.min_clearance
    info["verify"] = report.as_dict()
    if not report.ok:
        return result(
            PlanStatus.UNSAFE_AFTER_VERIFY,
            "verify",
            f"the coarse trajectory touches an obstacle at t = {report.first_collision_time}",
            coarse=traj_p,
        )
    return result(PlanStatus.OK, trajectory=traj_p, coarse=traj_p)


def result_summary(res: PlanResult) -> dict:
    """A JSON-ready summary of a result (the CLI's and the benchmark's fields)."""
    info = res.info
    return {
        "success": res.success,
        "status": res.status.value,
        "failed_stage": res.failed_stage,
        "message": res.message,
        "tf": res.tf,
        "times": {k: float(v) for k, v in res.times.items()},
        "min_clearance": _num(info.get("min_clearance")),
        "path_length": _num(info.get("path_length")),
        "gear_changes": info.get("gear_changes"),
        "expansions": info.get("expansions"),
        "disc_fit_fraction": _num(info.get("disc_fit_fraction")),
    }


def _num(v):
    return None if v is None else float(np.asarray(v))
