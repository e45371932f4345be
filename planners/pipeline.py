"""The planning pipeline: scenario -> hybrid A* -> time course -> (optimiser) -> exact check.

:func:`plan` moves the scenario into its planning frame (:class:`planners.frames.PlanningFrame`:
the start at the origin, since TPCAP cases 13-15 lie about 1e9 m from it, where a float64
keeps only ~1e-7 m; the goal's heading along x), plans there and returns every trajectory in
the scenario's own frame. A result is a success only after the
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
from .datatypes import PlanResult, PlanStatus, Scenario, Trajectory, wrap_angle
from .frames import PlanningFrame
from .geometry import obstacle_map, verify_trajectory
from .validation import check_choice, check_int, check_number, check_type
from .vehicle import VehicleParams

__all__ = ["PlannerConfig", "plan", "result_summary", "STAGES", "STAY_DURATION"]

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

    ``clearance`` (m, default 0: the paper's collision-free): the least distance the returned
    trajectory keeps from every obstacle under the exact check (the car rectangle grown by
    ``clearance``, between nodes too). Every stage plans for the car grown by it
    (:meth:`VehicleParams.grown`); the final exact check is of the real car with that margin.
    A plan that cannot keep it ends with ``PlanStatus.CLEARANCE_UNMET`` (an end pose closer
    than that to an obstacle, no coarse path that keeps it, or a trajectory that does not),
    never with a smaller margin.

    ``align_frame`` (default True): plan in the frame of :class:`planners.frames.PlanningFrame`
    (start at the origin, the goal's heading along x for a scenario with an inferred region),
    so that the outcome does not depend on the world frame; False: only shift the start to the
    origin.
    """

    search: HybridAStarConfig = field(default_factory=HybridAStarConfig)
    time_budget: float = 10.0
    verify_step: float | None = None
    n_fe: int | None = None
    optimiser: Any = None
    clearance: float = 0.0
    align_frame: bool = True

    def __post_init__(self) -> None:
        check_type("PlannerConfig", "search", self.search, HybridAStarConfig)
        check_number("PlannerConfig", "time_budget", self.time_budget, lo=0, lo_open=True)
        check_number("PlannerConfig", "clearance", self.clearance, lo=0.0)
        check_type("PlannerConfig", "align_frame", self.align_frame, bool)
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
    seconds ("coarse", "time_course", "verify", "total", and "first_frame": the wall time of a
    failed plan in the aligned frame when the stages' times are those of the retry in the
    scenario's own frame, else 0); ``info`` holds ``path_length`` (m),
    ``gear_changes``, ``min_clearance`` (m, of the verified trajectory), ``expansions``,
    ``disc_fit_fraction`` and ``coarse_path`` (the :class:`CoarsePath`, scenario frame).
    Infeasible tasks are results (START_IN_COLLISION, GOAL_IN_COLLISION, NO_COARSE_PATH,
    TIMEOUT, UNSAFE_AFTER_VERIFY, CLEARANCE_UNMET), wrong arguments raise ``ValueError``.
    A goal pose equal to the start pose gives a success that stays put
    (:data:`STAY_DURATION` long).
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

    frame = PlanningFrame.for_scenario(scenario, align=config.align_frame)
    aligned = frame.rotation != 0.0 or frame.mirror
    # an aligned frame gets a share of the time: what is left is for the scenario's own frame
    first_end = t_start + _FIRST_SHARE * (end - t_start) if aligned else end
    res = _plan_in(frame, scenario, vehicle, config, stage, t_start, first_end)
    if aligned and res.status in _RETRY_STATUSES and end - time.perf_counter() > _RETRY_MIN_LEFT:
        # rare: the canonical frame failed; the scenario's own frame (only shifted) may not
        second = _plan_in(
            PlanningFrame.for_scenario(scenario, align=False),
            scenario,
            vehicle,
            config,
            stage,
            t_start,
            end,
        )
        info = dict(second.info)
        info["first_frame"] = {"status": res.status.value, "total": res.times.get("total")}
        # the stages' times are the second frame's; the first frame's wall time is its own entry
        return replace(second, info=info, times=dict(second.times, first_frame=res.times["total"]))
    return replace(res, times=dict(res.times, first_frame=0.0))


#: failures after which :func:`plan` tries the scenario's own frame (time permitting)
_RETRY_STATUSES = (
    PlanStatus.NO_COARSE_PATH,
    PlanStatus.TUNNEL_FAILED,
    PlanStatus.OCP_FAILED,
    PlanStatus.UNSAFE_AFTER_VERIFY,
    PlanStatus.TIMEOUT,
)
_FIRST_SHARE = 0.6  # of the time budget, for the plan in the aligned frame
_RETRY_MIN_LEFT = 0.5  # s: the least time left for a plan in the second frame


def _plan_in(frame, scenario, vehicle, config, stage, t_start, end) -> PlanResult:
    """The pipeline in one planning frame; the result in the scenario's frame."""
    clearance = float(config.clearance)
    # the car the stages plan for: the real one grown by the clearance asked for (the same
    # kinematics), so every stage's own collision test keeps that clearance
    grown = vehicle.grown(clearance)

    # ------------------------------------------------------------ local frame
    local = frame.to_local(scenario)
    times: dict[str, float] = {}
    info: dict = {"clearance": clearance, "frame": frame}

    def result(status, failed_stage=None, message="", trajectory=None, coarse=None):
        times["total"] = time.perf_counter() - t_start
        return PlanResult(
            status,
            trajectory=None if trajectory is None else frame.trajectory_back(trajectory),
            coarse=None if coarse is None else frame.trajectory_back(coarse),
            failed_stage=failed_stage,
            message=message,
            times=dict(times),
            info=dict(info),
        )

    # ------------------------------------------------------------ both ends
    same = _same_pose(local.start, local.goal)
    if clearance > 0 or same:
        t0 = time.perf_counter()
        ends = np.stack([local.start.pose, local.goal.pose])
        omap = obstacle_map(local)
        hit = omap.collides(ends, vehicle)
        clear = omap.clearance(ends, vehicle)
        times["coarse"] = time.perf_counter() - t0
        if hit[0]:
            return result(PlanStatus.START_IN_COLLISION, "coarse", "the start pose collides")
        if hit[1]:
            return result(PlanStatus.GOAL_IN_COLLISION, "coarse", "the goal pose collides")
        for k, which in enumerate(("start", "goal")):
            if clear[k] < clearance:
                return result(
                    PlanStatus.CLEARANCE_UNMET,
                    "coarse",
                    f"the {which} pose is {clear[k]:.3f} m from an obstacle, less than the "
                    f"clearance asked for ({clearance:g} m)",
                )
        if same:
            return _stay(local, vehicle, config, info, times, t_start, frame)

    # ------------------------------------------------------------ coarse path
    t0 = time.perf_counter()
    search_cfg = config.search.with_(time_budget=max(1e-3, end - t0))
    searcher = HybridAStar(local, grown, search_cfg)
    found = searcher.search(deadline=end)
    times["coarse"] = time.perf_counter() - t0
    info["expansions"] = found.expansions
    info["search"] = dict(found.info)
    if not found.success:
        if clearance > 0 and found.status is PlanStatus.NO_COARSE_PATH:
            return result(
                PlanStatus.CLEARANCE_UNMET,
                "coarse",
                f"no path keeps the clearance asked for ({clearance:g} m): {found.message}",
            )
        return result(found.status, "coarse", found.message)
    path: CoarsePath = found.path
    info["path_length"] = path.length
    info["gear_changes"] = path.n_gear_changes
    info["disc_fit_fraction"] = path.disc_fit_fraction
    info["coarse_path"] = frame.path_back(path)

    # ------------------------------------------------------------ time course
    t0 = time.perf_counter()
    if stage == "full":
        # The optimiser's initial guess is the paper's Traj_P: the minimum-time speed profile
        # with the path's steer held per primitive (its steering rate is unbounded at steer
        # changes; the OCP enforces eq. (2)); see docs/notes/planners.md for why not the
        # steering-rate-limited course.
        course = TimeCourse(path, grown, limit_steer_rate=False)
    else:
        # The coarse stage's own result keeps every bound of eq. (2), omega included, and the
        # steer of the boundary conditions (3) at both ends.
        course = TimeCourse(path, grown, phi_start=local.start.phi, phi_end=local.goal.phi)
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
            vehicle=grown,
            omap=omap,
            config=config.optimiser_config(),
            deadline=end,
        )
        times.update({k: float(v) for k, v in outcome.times.items()})
        info.update(dict(outcome.info))
        status, failed, message = outcome.status, outcome.failed_stage, outcome.message
        traj = outcome.trajectory
        if traj is not None and clearance > 0:
            status, failed, message = _check_clearance(
                traj, omap, vehicle, config, clearance, info, times
            )
            if status is not PlanStatus.OK:
                traj = None
        elif status is not PlanStatus.OK and clearance > 0:
            message = f"{message} (planning with a clearance of {clearance:g} m)"
        times["total"] = time.perf_counter() - t_start
        return PlanResult(
            status,
            trajectory=None if traj is None else frame.trajectory_back(traj),
            coarse=frame.trajectory_back(traj_p),
            tunnels=tuple(frame.tunnel_back(t) for t in outcome.tunnels),
            failed_stage=failed,
            message=message,
            times=dict(times),
            info=dict(info),
        )

    # ------------------------------------------------------------ exact check
    t0 = time.perf_counter()
    omap = obstacle_map(local)
    report = verify_trajectory(traj_p, omap, grown, max_step=config.coarse_verify_step)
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
    if clearance > 0:
        status, failed, message = _check_clearance(
            traj_p, omap, vehicle, config, clearance, info, times
        )
        if status is not PlanStatus.OK:
            return result(status, failed, message, coarse=traj_p)
    return result(PlanStatus.OK, trajectory=traj_p, coarse=traj_p)


def _same_pose(a, b, tol: float = 1e-9) -> bool:
    """Whether two configurations put the car at the same pose (heading modulo 2 pi)."""
    return (
        abs(a.x - b.x) <= tol
        and abs(a.y - b.y) <= tol
        and abs(float(wrap_angle(a.theta - b.theta))) <= tol
    )


#: duration (s) of the trajectory returned when the goal is the start: the car stays put
STAY_DURATION = 1e-3


def _stay(local, vehicle, config, info, times, t_start, frame) -> PlanResult:
    """The plan when the goal pose is the start pose: two samples at the start, no motion
    (verified like any other trajectory; the caller has checked that both ends are free)."""
    t0 = time.perf_counter()
    st = np.array([local.start.x, local.start.y, local.start.theta, 0.0, local.start.phi])
    traj = Trajectory(np.array([0.0, STAY_DURATION]), np.stack([st, st]), np.zeros((2, 2)))
    report = verify_trajectory(
        traj, obstacle_map(local), vehicle, config.coarse_verify_step, margin=config.clearance
    )
    times["verify"] = time.perf_counter() - t0
    info.update(
        min_clearance=report.min_clearance,
        verify=report.as_dict(),
        path_length=0.0,
        gear_changes=0,
        expansions=0,
    )
    times["total"] = time.perf_counter() - t_start
    status = PlanStatus.OK if report.ok else PlanStatus.CLEARANCE_UNMET
    out = frame.trajectory_back(traj)
    return PlanResult(
        status,
        trajectory=out if report.ok else None,
        coarse=out,
        failed_stage=None if report.ok else "verify",
        message="the goal is the start: the car stays where it is",
        times=dict(times),
        info=dict(info),
    )


def _check_clearance(traj, omap, vehicle, config, clearance, info, times):
    """The exact check of the real car with the clearance asked for: (status, stage, message).

    The stages planned for the car grown by ``clearance``; this checks the real rectangle at
    the same sample spacing and replaces ``info["min_clearance"]`` with its figure."""
    t0 = time.perf_counter()
    rep = verify_trajectory(
        traj, omap, vehicle, max_step=config.coarse_verify_step, margin=clearance
    )
    times["verify"] = times.get("verify", 0.0) + time.perf_counter() - t0
    info["min_clearance"] = rep.min_clearance
    info["verify_clearance"] = rep.as_dict()
    if rep.ok:
        return PlanStatus.OK, None, ""
    if rep.first_collision_time is not None:
        return (
            PlanStatus.UNSAFE_AFTER_VERIFY,
            "verify",
            f"the trajectory touches an obstacle at t = {rep.first_collision_time}",
        )
    return (
        PlanStatus.CLEARANCE_UNMET,
        "verify",
        f"the trajectory passes {rep.min_clearance:.3f} m from an obstacle at "
        f"t = {rep.worst_time:.3f} s, less than the clearance asked for ({clearance:g} m)",
    )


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
        "min_clearance": _num(res.min_clearance),
        "clearance": _num(info.get("clearance")),
        "path_length": _num(info.get("path_length")),
        "gear_changes": info.get("gear_changes"),
        "expansions": info.get("expansions"),
        "disc_fit_fraction": _num(info.get("disc_fit_fraction")),
        # the optimisation stage: [solves on compiled NLP functions, solves] per phase
        "compiled_solves": info.get("compiled_solves"),
    }


def _num(v):
    return None if v is None else float(np.asarray(v))
