"""The optimisation stage's entry point: :func:`optimise` (first solution down the recovery
ladder, then the refinement) and the assembly of its :class:`OptimiseOutcome`."""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import numpy as np

from ..datatypes import PlanStatus, Scenario, Trajectory
from ..geometry import ObstacleMap, obstacle_map
from ..kinematics import bound_violation
from ..optim import euler_defects
from ..vehicle import VehicleParams
from .attempts import _Attempt, _Candidate, _Clock, _first_attempt, _recover, _refine_config, _try
from .config import OptimiseOutcome, OptimiserConfig, tpcap_cost
from .reference import steering_aware_retime, with_start_dwell, with_steering_dwells

__all__ = ["optimise"]

#: a refinement's re-timed reference longer than this times the current solution is skipped
_RETIME_MAX = 3.0


def optimise(
    scenario: Scenario,
    coarse_traj: Trajectory,
    coarse_path: Any = None,
    vehicle: VehicleParams | None = None,
    omap: ObstacleMap | None = None,
    config: OptimiserConfig | None = None,
    deadline: float | None = None,
) -> OptimiseOutcome:
    """Optimise Traj_P into a verified trajectory (the paper's Sections II-III, plus recovery).

    ``scenario`` is in the local frame; ``coarse_traj`` is Traj_P in that frame (the initial
    guess and the reference of the first tunnels); ``coarse_path`` (the hybrid A* path) is only
    recorded. ``omap`` defaults to ``obstacle_map(scenario)``. ``deadline`` is an absolute
    ``time.perf_counter()`` value; past it the stage returns TIMEOUT (or, during refinement, the
    best verified trajectory so far).

    ``info`` holds: ``form`` (discs/mixed/footprint actually used), ``n_discs``,
    ``n_footprint_nodes``, ``solver``, ``solver_status``, ``iterations`` (final solve),
    ``iterations_total``, ``ocp_time_first`` (s, the first solve), ``solve_times`` (s, wall),
    ``solve_cpu_times`` (s, CPU), ``solve_iterations`` and ``solve_n_fe`` (one entry per OCP solve in call order: first
    attempt, repairs, recoveries, refinement), ``n_solves``, ``compiled`` (whether the final
    solve ran compiled NLP functions), ``compiled_solves`` (``{"ocp": [k, n], "refine": [k, n]}``:
    k of the n solves of the first solution and of the refinement ran compiled code), ``tf``, ``tf_before_refine``,
    ``refine_iterations``, ``tf_history``, ``recoveries``, ``attempts`` (each tried variant and
    its outcome), ``min_clearance`` (m), ``cost`` (objective (4)), ``tpcap_cost``,
    ``max_defect`` (Euler defect), ``bound_violation``, ``n_fe``.
    """
    t_start = time.perf_counter()
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if not isinstance(coarse_traj, Trajectory):
        raise ValueError(f"coarse_traj must be a Trajectory, got {type(coarse_traj).__name__}")
    vehicle = VehicleParams() if vehicle is None else vehicle
    config = OptimiserConfig() if config is None else config
    omap = obstacle_map(scenario) if omap is None else omap
    if config.time_budget is not None:
        own = t_start + config.time_budget
        deadline = own if deadline is None else min(deadline, own)
    clock = _Clock(deadline)
    attempts_log: list[dict] = []
    iters_total = 0
    ocp_first = None
    build_total = 0.0
    solve_log: list[tuple[float, int, int, float]] = []  # (wall s, iterations, N_fe, CPU s)
    # per phase ("ocp": the first solution, "refine"): [solves on compiled code, solves]
    compiled = {"ocp": [0, 0], "refine": [0, 0]}
    phase = "ocp"

    def log(c: _Candidate) -> None:
        nonlocal iters_total, ocp_first, build_total
        d = c.attempt.as_dict()
        d.update(status=c.status.value, message=c.message)
        for sol in c.solves:
            if sol is None:
                continue
            iters_total += max(sol.iterations, 0)
            build_total += sol.build_time
            compiled[phase][0] += bool(sol.extra.get("compiled"))
            compiled[phase][1] += 1
            solve_log.append(
                (
                    sol.solve_time,
                    sol.iterations,
                    c.attempt.n_fe,
                    sol.extra.get("cpu_time", math.nan),
                )
            )
            if ocp_first is None:
                ocp_first = sol.solve_time
        if c.solution is not None:
            d.update(
                iterations=c.solution.iterations,
                solve_time=c.solution.solve_time,
                tf=c.solution.tf,
                solver_status=c.solution.return_status,
                n_solves=len(c.solves),
                repaired_elements=c.repaired,
            )
        if c.report is not None:
            d["min_clearance"] = c.report.min_clearance
        attempts_log.append(d)

    # the first element cannot move a car that starts at rest (a(0) = 0 is fixed by eq. (3))
    at_rest = scenario.start.v == 0.0 and scenario.start.a == 0.0
    if config.steering_dwells:
        coarse_traj = with_steering_dwells(
            coarse_traj, scenario.start.phi, scenario.goal.phi, vehicle
        )

    # ------------------------------------------------------------------ first solution
    best: _Candidate | None = None
    last: _Candidate | None = None
    att: _Attempt | None = _first_attempt(config)
    feasible: _Attempt | None = None
    steps = list(config.recovery)
    while att is not None:
        ref = with_start_dwell(coarse_traj, att.n_fe) if at_rest else coarse_traj
        c = _try(scenario, ref, ref, vehicle, omap, config, att, clock)
        log(c)
        last = c
        if c.status is PlanStatus.OCP_FAILED and config.fallback_solver not in (None, att.solver):
            alt = replace(att, solver=config.fallback_solver)
            c2 = _try(scenario, ref, ref, vehicle, omap, config, alt, clock)
            log(c2)
            if c2.status is not PlanStatus.OCP_FAILED:
                c = last = c2
        if c.status is PlanStatus.OK:
            best = c
            break
        if c.status is PlanStatus.TIMEOUT and clock.left() <= 0:
            break
        failure = PlanStatus.OCP_FAILED if c.status is PlanStatus.TIMEOUT else c.status
        if (
            c.status is PlanStatus.TUNNEL_FAILED
            and config.form == "discs"
            and ("more_discs" not in steps)
        ):
            break  # the paper's pure form: nothing else may make the discs fit
        if failure is PlanStatus.UNSAFE_AFTER_VERIFY:
            feasible = att  # the last variant whose OCP could be solved
        elif feasible is not None and failure in (PlanStatus.OCP_FAILED, PlanStatus.TUNNEL_FAILED):
            # the step taken after an unsafe solution made the problem unsolvable: undo it and
            # go on down the ladder from the variant that could be solved
            att, failure = feasible, PlanStatus.UNSAFE_AFTER_VERIFY
        att = _recover(att, failure, steps, config)

    n_first = len(attempts_log)
    clock.times["solver_build"] = build_total
    if best is None:
        assert last is not None
        return _outcome(
            last,
            vehicle,
            clock,
            t_start,
            attempts_log,
            iters_total,
            ocp_first,
            [],
            0,
            n_first,
            coarse_path,
            solve_log,
            compiled,
        )

    # ------------------------------------------------------------------ refinement (item 7)
    tf_hist = [best.trajectory.duration]
    t_ref = time.perf_counter()
    n_ref = 0
    phase = "refine"
    if config.refine:
        # Each step grows new tunnels around a reference made from the last verified solution
        # and solves again from it; a candidate counts only once it has passed the exact check
        # (with the local repair of between-node collisions, as for the first solution).
        cur = best
        for _ in range(config.refine_iters):
            found = None
            for mode in config.refine_modes:
                if clock.left() <= 0 or (
                    config.refine_time is not None
                    and time.perf_counter() - t_ref >= config.refine_time
                ):
                    break
                ref = cur.trajectory
                if mode == "retime":
                    ref = steering_aware_retime(ref, vehicle)
                    if ref.duration > _RETIME_MAX * cur.trajectory.duration:
                        continue  # a guess this slow cannot shorten t_f (and may stall a solver)
                    if at_rest:
                        ref = with_start_dwell(ref, best.attempt.n_fe)
                c = _try(
                    scenario,
                    ref,
                    ref,
                    vehicle,
                    omap,
                    _refine_config(config, mode),
                    best.attempt,
                    clock,
                )
                log(c)
                n_ref += 1
                if c.status is PlanStatus.OK and c.trajectory.duration < cur.trajectory.duration:
                    if found is None or c.trajectory.duration < found.trajectory.duration:
                        found = c
                    if c.trajectory.duration < cur.trajectory.duration * (1.0 - config.refine_tol):
                        break  # a real improvement: no need to try the other modes
            if found is None:
                break
            gain = 1.0 - found.trajectory.duration / cur.trajectory.duration
            cur = found
            tf_hist.append(cur.trajectory.duration)
            if gain < config.refine_tol:
                break  # better, but t_f has stopped improving
        best = cur
    clock.times["refine"] = time.perf_counter() - t_ref
    clock.times["solver_build"] = build_total
    return _outcome(
        best,
        vehicle,
        clock,
        t_start,
        attempts_log,
        iters_total,
        ocp_first,
        tf_hist,
        n_ref,
        n_first,
        coarse_path,
        solve_log,
        compiled,
    )


def _outcome(
    c: _Candidate,
    vehicle: VehicleParams,
    clock: _Clock,
    t_start: float,
    attempts_log: list,
    iters_total: int,
    ocp_first: float | None,
    tf_hist: list,
    n_ref: int,
    n_first: int,
    coarse_path: Any,
    solve_log: list | None = None,
    compiled_solves: dict | None = None,
) -> OptimiseOutcome:
    times = dict(clock.times)
    times.setdefault("refine", 0.0)
    times["optimise"] = time.perf_counter() - t_start
    ts = c.tunnel_set
    info: dict[str, Any] = {
        "form": None if ts is None else ts.form,
        "n_discs": c.attempt.n_discs,
        "n_footprint_nodes": None if ts is None else ts.n_footprint_nodes,
        "n_fe": c.attempt.n_fe,
        "solver": c.attempt.solver,
        "solver_status": None if c.solution is None else c.solution.return_status,
        "iterations": None if c.solution is None else c.solution.iterations,
        "iterations_total": iters_total,
        "ocp_time_first": ocp_first,
        "attempts": attempts_log,
        "recoveries": max(0, n_first - 1),
        "solve_times": [float(e[0]) for e in solve_log or ()],
        "solve_iterations": [int(e[1]) for e in solve_log or ()],
        "solve_n_fe": [int(e[2]) for e in solve_log or ()],
        "solve_cpu_times": [float(e[3]) for e in solve_log or ()],
        "n_solves": len(solve_log or ()),
        "compiled": None if c.solution is None else c.solution.extra.get("compiled"),
        "compiled_solves": {k: list(v) for k, v in (compiled_solves or {}).items()},
    }
    if coarse_path is not None and hasattr(coarse_path, "disc_fit_fraction"):
        info["coarse_disc_fit_fraction"] = float(coarse_path.disc_fit_fraction)
    traj = c.trajectory if c.status is PlanStatus.OK else None
    if traj is not None:
        info.update(
            tf=traj.duration,
            tf_before_refine=tf_hist[0] if tf_hist else traj.duration,
            refine_iterations=n_ref,
            tf_history=list(tf_hist),
            min_clearance=c.report.min_clearance,
            cost=c.solution.objective,
            tpcap_cost=tpcap_cost(traj),
            max_defect=float(np.abs(euler_defects(traj, vehicle.wheelbase)).max()),
            bound_violation=bound_violation(traj.states, traj.controls[:-1], vehicle),
        )
    return OptimiseOutcome(
        status=c.status,
        trajectory=traj,
        tunnels=() if ts is None else ts.tunnels,
        tunnel_set=ts,
        failed_stage=c.stage if c.status is not PlanStatus.OK else None,
        message=c.message,
        times=times,
        info=info,
    )
