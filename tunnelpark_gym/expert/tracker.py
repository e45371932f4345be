"""The tunnel OCP planner as a closed-loop expert policy for TunnelPark (the env's only planner user).

:class:`PlannerExpert` plans the env's scenario with the full planner
(:func:`planners.pipeline.plan`, ``stage="full"``: hybrid A*, tunnels, OCP, exact check) at the
first decision of an episode, then answers every step with the env's normalised action

    u_k = u_ff(t_k) - K_k (s_k - s_ref(t_k))          (physical [a, omega], then normalised)

* ``s_ref``: the plan laid on the env's control grid as a smooth car drives it
  (:func:`executable_reference`: the plan is explicit Euler, whose element values of v, theta
  and phi belong to the middle of each element; read at the nodes they lead the positions by
  half an element, 0.25 m after 3 s of acceleration);
* ``u_ff``: the controls that take v and phi from one reference step to the next;
* ``K_k``: time-varying LQR gains of the env's one-step map (RK4 over ``dt`` of eq. 1,
  :mod:`planners.kinematics`) linearised along the reference, from the finite-horizon Riccati
  recursion over the plan and a hold at the goal (``feedback="lqr"``, the default).

The plan is made for the car with ``authority`` (0.8) of its a_max and Omega_max, so that the
feedback keeps a fifth of the controls. Before a plan is adopted, the tracker's closed loop on
it is rolled out with the env's own integrator and checked exactly (:meth:`_Tracker.
predict_execution`): the explicit-Euler plan that the planner verified is not exactly what a car
can drive (its node headings lead the smooth path's tangent by half an element's turn, which
turns the front corners by up to ~0.1 m at the plan's clearances of a few cm). When neither
reference variant stays clear, the plan is optimised again on twice the elements with
each of ``retry_margins`` of clearance (:meth:`ExpertConfig.retry_planner_for`), from the first plan's own
coarse stage (its hybrid A* path is not searched again).

Off the plan (a disturbance, or a DAgger query from the learner's state): when the deviation
passes ``check_*`` the closed loop from the current state is predicted again, and when that
prediction fails or the deviation passes ``replan_*``, the expert answers along a ladder of
rungs, cheapest first. Every accepted answer is certified the same way: the tracker's closed
loop on it, rolled out from the car's state with the env's own integrator, parks and the exact
car rectangle stays clear of every obstacle (at <= ``check_step`` of travel). The env then
reproduces that prediction step for step, so while the car is where the accepted prediction
has it (``certified_tolerance``) nothing is checked or re-solved, however far from the plan.

1. **keep**: the plan as it is (the prediction from here is clear and parks; about 2-10 ms);
2. **rejoin**: the same reference re-timed by whole control periods so that the tracker aims at
   one of the reference steps nearest the car (:meth:`_Tracker.rejoin_steps`; the arrays and
   LQR gains are shared, a few ms per candidate);
3. **recover**: brake to rest, then a drivable Reeds-Shepp shot back to a state of the
   reference, which is followed from there (:mod:`tunnelpark_gym.recovery`; for the states
   from which the plan has no continuation, e.g. pushed at speed into a turn at full lock:
   the answer needs a new gear sequence, found here without a search or an optimiser, the
   reference's own tail, gains and cost-to-go reused; ~25-40 ms);
4. **slow**: the plan's path from a little before the car on, driven slower
   (:func:`time_scaled` by each of ``slow_factors``: the same verified path, more time for the
   steering to catch up; a new reference and gains, ~5 ms each);
5. **window**: a small OCP (20 or 40 elements, its own cached solvers, elements no longer than
   the plan's own) from the current state to the plan's node ``window`` s ahead (its five
   states fixed there), warm-started from the plan's nodes spliced onto the state (where
   their tunnel cannot be grown: from the predicted closed loop), tunnels re-grown around that
   guess; the rest of the plan is kept;
6. **remaining**: :func:`planners.tunnel_stage.optimise` from the current state to the goal
   on the remaining plan spliced onto the current state (tunnels re-grown, the optimiser's
   recovery ladder, no refinement);
7. **full**: :func:`planners.pipeline.plan` from the current state (hybrid A* again).

The first four need no optimiser; :meth:`PlannerExpert.replan` (an explicit re-solve) uses the
last three by default.

When every rung fails the expert keeps tracking its old plan, counts a re-solve failure and
waits ``replan_cooldown`` steps before it tries again. When the first plan of an episode fails
the expert cannot act: it brakes, reports ``expert_failed`` with the planner's status in
``plan_status``, and the episode is an expert failure (never hidden: :attr:`PlannerExpert.info`).

``feedback="replan"`` is the alternative without LQR (the feed-forward alone, re-solving when
the smaller ``replan_*_ff`` thresholds pass); ``feedback="none"`` is open loop (tests).

Seeing the env: the expert is constructed with the env (or several, for a vector env) and reads
``env.unwrapped``'s ``scenario``, ``state``, ``time``, ``vehicle``, ``dt``, ``substeps`` and
``success_criteria`` (documented in :class:`tunnelpark_gym.env.TunnelParkEnv`); ``obs`` is used
only for its batch shape. A new episode is recognised from a new scenario object, time running
backwards or a different state at the same time. It draws its plan and tunnels with
``env.set_overlay``. Importing :mod:`tunnelpark_gym` does not import this module (casadi stays
out of the env core).

Units: metres, seconds, radians; m/s, m/s^2, rad/s.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from planners.geometry import ObstacleMap, verify_trajectory
from planners.hybrid_astar import CarChecker, DistanceField
from planners.kinematics import rk4_step
from planners.optim import SolverSettings
from planners.pipeline import PlannerConfig, plan
from planners.tunnel_stage import (
    OptimiserConfig,
    optimise,
    prepare_solvers,
    solve_on_tunnels,
    with_start_dwell,
)
from planners.tunnels import TunnelConfig
from planners.datatypes import Configuration, PlanResult, PlanStatus, Scenario, Trajectory, Tunnel
from planners.vehicle import VehicleParams

from .dynamics import integrate_control
from .recovery import RecoveryConfig, clear_stops, joint_steps, recovery_shots

__all__ = [
    "ExpertConfig",
    "PlannerExpert",
    "Reference",
    "FEEDBACK_MODES",
    "DECISIONS",
    "PLAN_STATUS_CODES",
    "REPLAN_RUNGS",
    "SOLVE_RUNGS",
    "REFERENCE_VARIANTS",
    "lqr_gains",
    "executable_reference",
    "linearise",
    "splice",
    "time_scaled",
]

FEEDBACK_MODES = ("lqr", "replan", "none")
#: what a decision did: first plan of the episode, track the plan, track after predicting the
#: closed loop from a deviated state, re-solve, or nothing (failed)
DECISIONS = ("plan", "track", "check", "replan", "failed")
REPLAN_RUNGS = ("keep", "rejoin", "recover", "slow", "window", "remaining", "full")
#: the rungs that solve an OCP (a new plan from the car's state); ``keep``, ``rejoin`` and
#: ``slow`` only certify the tracker's closed loop on (a re-timing of) the plan it has,
#: ``recover`` on a stop and a Reeds-Shepp shot back onto it
SOLVE_RUNGS = ("window", "remaining", "full")
#: how a plan is laid on the env's grid (:func:`executable_reference`)
REFERENCE_VARIANTS = ("smooth", "nodes")
#: integer codes of the planner statuses (for numeric dataset infos); -1: no plan yet
PLAN_STATUS_CODES = {s.value: i for i, s in enumerate(PlanStatus)}


def _num(owner: str, name: str, value, lo: float = 0.0, strict: bool = True) -> float:
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    if ok:
        value = float(value)
        ok = math.isfinite(value) and (value > lo if strict else value >= lo)
    if not ok:
        rel = ">" if strict else ">="
        raise ValueError(f"{owner}.{name} must be a finite number {rel} {lo}, got {value!r}")
    return value


def _int(owner: str, name: str, value, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ValueError(f"{owner}.{name} must be an integer >= {lo}, got {value!r}")
    return int(value)


# ------------------------------------------------------------------------------ configuration
@dataclass(frozen=True)
class ExpertConfig:
    """Settings of :class:`PlannerExpert` (frozen; a bad value raises ``ValueError``).

    Planning: ``planner`` (the first plan of an episode, ``stage="full"``; its
    ``time_budget`` bounds it). Feedback: ``feedback`` in :data:`FEEDBACK_MODES`; LQR weights
    on the state error ``q_position`` (1/m^2, on x and y), ``q_heading`` (1/rad^2),
    ``q_speed`` (s^2/m^2), ``q_steer`` (1/rad^2) and on the normalised controls ``r_accel``,
    ``r_steer_rate`` (controls divided by a_max and Omega_max); ``terminal_factor`` scales Q at
    the horizon's end; ``hold`` (s) of goal holding appended to the reference.

    Re-solving is triggered when the position of P is more than ``replan_position`` (m) from
    the reference, the heading more than ``replan_heading`` (rad), or the speed more than
    ``replan_speed`` (m/s); with ``feedback="replan"`` the ``replan_*_ff`` thresholds apply
    instead. After a failed re-solve the expert tracks the old plan for ``replan_cooldown``
    steps before it tries again. Rungs tried, in order: ``rungs`` (:data:`REPLAN_RUNGS`).

    Window rung: the plan is rejoined at its node ``window`` s ahead (at the goal when less
    than ``window_lead`` s would be left), warm-started from the predicted closed loop;
    ``window_elements`` (OCP sizes, the fewest with elements of at most
    ``window_element_time`` s and at most the plan's own element length), ``window_tunnel`` (its boxes; ``n_boxes`` is set to elements
    + 1), ``window_solver`` (its own cached solvers; fatrop is bounded by ``max_iter``).
    ``remaining_budget`` / ``full_budget`` (s): time limits of the other rungs.

    ``recovery``: the settings of the recover rung (:class:`tunnelpark_gym.recovery.
    RecoveryConfig`). Where it finds that no braking manoeuvre stays clear (the car moves too
    fast towards an obstacle to stop in front of it), the optimiser rungs are skipped unless
    ``solve_when_doomed``: such a collision is less than a second away, an answer that takes
    1-3 s of computing comes too late on a real car, and on the expert benchmark's pushes (200
    episodes) those rungs found an answer from none of these states. The cheaper rungs (``slow``
    keeps driving along the plan) are still tried.

    Certified rungs (no OCP): ``keep`` accepts the current plan when the tracker's predicted
    closed loop from the car's state parks clear of everything; ``rejoin`` re-times the plan so
    that the tracker aims at one of its ``rejoin_candidates`` reference steps nearest the car
    within ``rejoin_span`` s of now (distance of P in m plus ``rejoin_heading_weight`` m/rad
    times the heading error plus ``rejoin_speed_weight`` s times the speed error) and accepts the
    first whose predicted closed loop parks clear; ``slow`` does the same on the plan's path
    driven slower, time-scaled by each of ``slow_factors`` (speeds times kappa, a times kappa^2,
    omega times kappa: the same verified path, more time for the steering to catch up), from the
    current and the best rejoin step. While the car is where an accepted prediction
    says (within ``certified_tolerance`` in m, rad, m/s and rad of every state entry) the
    prediction still holds and no check or re-solve is made.

    Between the tracking and the re-solve thresholds: once the deviation passes
    ``check_position`` (m) or ``check_heading`` (rad), the closed loop from the current state
    is predicted (as below) and a failing prediction triggers a re-solve; the next check waits
    until the deviation has grown by the factor ``check_growth``.

    Execution: plans are made for the car with ``authority`` times its a_max and Omega_max
    (:meth:`planning_vehicle`; the feedback keeps the rest). Before a plan is adopted the
    tracker's closed loop on it is rolled out with the env's integrator and checked exactly
    (``check_execution``; car rectangle at <= ``check_step`` m of travel): the first of the
    ``references`` variants (:data:`REFERENCE_VARIANTS`) that stays clear and parks is kept;
    if none does, the first plan of an episode is made again on twice the elements with each of
    ``retry_margins`` (m) of clearance in turn (``dense_retry``, :meth:`retry_planner_for`),
    and a re-solve goes on to its next rung.

    ``plan_margins`` (m): extra clearance of the first plan (tunnels and exact check,
    :meth:`planner_for_margin`), tried in turn until a plan succeeds (its coarse path reused);
    the dense retries add ``retry_margins`` to the margin that succeeded. The default (0,) is
    the paper's tunnels; a larger first margin leaves a learner that imitates the expert room
    for its errors (the default scenarios' slots leave ~5-8 cm a side). ``speed_cap`` (m/s,
    0: none): the plans' speed limit below the car's v_max (slower demonstrations for a learner).
    ``coarse_margins``: the hybrid A* search of each of ``plan_margins`` also grows the car by
    that margin (its own coarse path, not the 0-margin one): the tunnels can only keep the
    clearance that the coarse path has, so without it a plan margin above the search's own
    (``HybridAStarConfig.margin``, 5 cm) succeeds only where the optimiser can move the path.
    """

    planner: PlannerConfig = field(default_factory=PlannerConfig)
    feedback: str = "lqr"
    q_position: float = 100.0
    q_heading: float = 100.0
    q_speed: float = 30.0
    q_steer: float = 30.0
    r_accel: float = 1.0
    r_steer_rate: float = 1.0
    terminal_factor: float = 10.0
    hold: float = 3.0
    replan_position: float = 0.25
    replan_heading: float = 0.15
    replan_speed: float = 0.75
    replan_position_ff: float = 0.05
    replan_heading_ff: float = 0.05
    replan_speed_ff: float = 0.25
    replan_cooldown: int = 5
    rungs: tuple[str, ...] = REPLAN_RUNGS
    window: float = 3.0
    window_lead: float = 1.0
    window_elements: tuple[int, ...] = (20, 40)
    window_element_time: float = 0.15
    window_tunnel: TunnelConfig = field(default_factory=lambda: TunnelConfig(l_limit=2.0))
    window_solver: SolverSettings = field(
        default_factory=lambda: SolverSettings(max_iter=100, time_limit=0.2)
    )
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    solve_when_doomed: bool = False
    remaining_budget: float = 1.0
    full_budget: float = 3.0
    rejoin_span: float = 3.0
    rejoin_candidates: int = 3
    slow_factors: tuple[float, ...] = (0.8, 0.6)
    rejoin_heading_weight: float = 2.0
    rejoin_speed_weight: float = 0.5
    certified_tolerance: float = 1e-3
    references: tuple[str, ...] = REFERENCE_VARIANTS
    authority: float = 0.8
    check_execution: bool = True
    check_step: float = 0.05
    check_position: float = 0.05
    check_heading: float = 0.03
    check_growth: float = 1.5
    dense_retry: bool = True
    retry_margins: tuple[float, ...] = (0.03, 0.06)
    plan_margins: tuple[float, ...] = (0.0,)
    speed_cap: float = 0.0
    coarse_margins: bool = False

    def __post_init__(self) -> None:
        own = "ExpertConfig"
        if not isinstance(self.planner, PlannerConfig):
            raise ValueError(f"{own}.planner must be a PlannerConfig, got {self.planner!r}")
        if self.feedback not in FEEDBACK_MODES:
            raise ValueError(
                f"{own}.feedback must be one of {FEEDBACK_MODES}, got {self.feedback!r}"
            )
        for name in ("q_position", "q_heading", "q_speed", "q_steer", "hold"):
            object.__setattr__(self, name, _num(own, name, getattr(self, name), strict=False))
        for name in (
            "r_accel",
            "r_steer_rate",
            "terminal_factor",
            "replan_position",
            "replan_heading",
            "replan_speed",
            "replan_position_ff",
            "replan_heading_ff",
            "replan_speed_ff",
            "window",
            "window_lead",
            "window_element_time",
            "check_step",
            "check_position",
            "check_heading",
            "check_growth",
            "remaining_budget",
            "full_budget",
            "rejoin_span",
            "certified_tolerance",
        ):
            object.__setattr__(self, name, _num(own, name, getattr(self, name)))
        if not (0.0 < _num(own, "authority", self.authority) <= 1.0):
            raise ValueError(f"{own}.authority must be in (0, 1], got {self.authority!r}")
        for name in ("rejoin_heading_weight", "rejoin_speed_weight"):
            object.__setattr__(self, name, _num(own, name, getattr(self, name), strict=False))
        object.__setattr__(
            self, "replan_cooldown", _int(own, "replan_cooldown", self.replan_cooldown, 0)
        )
        object.__setattr__(
            self, "rejoin_candidates", _int(own, "rejoin_candidates", self.rejoin_candidates, 1)
        )
        factors = tuple(self.slow_factors)
        if any(not (0.0 < _num(own, "slow_factors", f) < 1.0) for f in factors):
            raise ValueError(f"{own}.slow_factors must lie in (0, 1), got {self.slow_factors!r}")
        object.__setattr__(self, "slow_factors", tuple(float(f) for f in factors))
        sizes = tuple(sorted(_int(own, "window_elements", n, 2) for n in self.window_elements))
        if not sizes:
            raise ValueError(f"{own}.window_elements must name at least one size")
        object.__setattr__(self, "window_elements", sizes)
        rungs = tuple(self.rungs)
        if any(r not in REPLAN_RUNGS for r in rungs) or len(set(rungs)) != len(rungs):
            raise ValueError(
                f"{own}.rungs must be distinct entries of {REPLAN_RUNGS}, got {self.rungs!r}"
            )
        object.__setattr__(self, "rungs", rungs)
        refs = tuple(self.references)
        if not refs or any(r not in REFERENCE_VARIANTS for r in refs):
            raise ValueError(
                f"{own}.references must be a non-empty subset of {REFERENCE_VARIANTS}, got {self.references!r}"
            )
        object.__setattr__(self, "references", refs)
        margins = tuple(self.plan_margins)
        if not margins or any(
            isinstance(m, bool) or not isinstance(m, (int, float)) or not math.isfinite(m) or m < 0
            for m in margins
        ):
            raise ValueError(
                f"{own}.plan_margins must be a non-empty sequence of finite numbers >= 0 (m), "
                f"got {self.plan_margins!r}"
            )
        object.__setattr__(self, "plan_margins", tuple(float(m) for m in margins))
        cap = self.speed_cap
        if isinstance(cap, bool) or not isinstance(cap, (int, float)) or not 0 <= cap < math.inf:
            raise ValueError(f"{own}.speed_cap must be a finite number >= 0 (m/s), got {cap!r}")
        object.__setattr__(self, "speed_cap", float(cap))
        for name in ("check_execution", "dense_retry", "solve_when_doomed", "coarse_margins"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{own}.{name} must be a bool, got {getattr(self, name)!r}")
        if not isinstance(self.window_tunnel, TunnelConfig):
            raise ValueError(
                f"{own}.window_tunnel must be a TunnelConfig, got {self.window_tunnel!r}"
            )
        if not isinstance(self.recovery, RecoveryConfig):
            raise ValueError(f"{own}.recovery must be a RecoveryConfig, got {self.recovery!r}")
        if not isinstance(self.window_solver, SolverSettings):
            raise ValueError(
                f"{own}.window_solver must be SolverSettings, got {self.window_solver!r}"
            )

    def with_(self, **changes) -> ExpertConfig:
        return replace(self, **changes)

    @property
    def thresholds(self) -> tuple[float, float, float]:
        """(position m, heading rad, speed m/s) deviations that trigger a re-solve."""
        if self.feedback == "lqr":
            return self.replan_position, self.replan_heading, self.replan_speed
        return self.replan_position_ff, self.replan_heading_ff, self.replan_speed_ff

    def planning_vehicle(self, vehicle: VehicleParams) -> VehicleParams:
        """The car the planner is given: ``vehicle`` with ``authority`` times its a_max and
        Omega_max, so that the feed-forward leaves the feedback that share of the controls, and
        its v_max lowered to ``speed_cap`` when that is set (> 0)."""
        v_max = vehicle.v_max if self.speed_cap == 0.0 else min(vehicle.v_max, self.speed_cap)
        if self.authority == 1.0 and v_max == vehicle.v_max:
            return vehicle
        return replace(
            vehicle,
            a_max=vehicle.a_max * self.authority,
            omega_max=vehicle.omega_max * self.authority,
            v_max=v_max,
        )

    @property
    def retry_planner(self) -> PlannerConfig:
        """The planner settings of the first dense retry (:meth:`retry_planner_for` the first
        of ``retry_margins``)."""
        return self.retry_planner_for(self.retry_margins[0])

    def planner_for_margin(self, margin: float) -> PlannerConfig:
        """The first plan's settings with ``margin`` (m) of extra clearance in the tunnels and
        in the exact check (``planner`` itself for 0); with ``coarse_margins`` the hybrid A*
        grows the car by ``margin`` too."""
        if margin == 0.0:
            return self.planner
        opt = self.optimiser
        changes = {}
        if self.coarse_margins:
            search = self.planner.search
            changes["search"] = replace(search, margin=search.margin + margin)
        return self.planner.with_(
            optimiser=opt.with_(
                tunnel=replace(opt.tunnel, margin=opt.tunnel.margin + margin),
                verify_margin=opt.verify_margin + margin,
            ),
            **changes,
        )

    def retry_planner_for(self, margin: float) -> PlannerConfig:
        """The planner settings of a dense retry: twice the elements and boxes, and ``margin``
        (m) of clearance in the tunnels and in the exact check."""
        opt = self.optimiser
        return self.planner.with_(
            optimiser=opt.with_(
                n_fe=2 * opt.n_fe,
                tunnel=replace(
                    opt.tunnel,
                    n_boxes=2 * (opt.tunnel.n_boxes - 1) + 1,
                    margin=opt.tunnel.margin + margin,
                ),
                verify_margin=opt.verify_margin + margin,
            )
        )

    @property
    def optimiser(self) -> OptimiserConfig:
        opt = self.planner.optimiser
        return OptimiserConfig() if opt is None else opt

    def window_optimiser(
        self, duration: float | None = None, element_time: float | None = None
    ) -> OptimiserConfig:
        """The optimiser settings of the window rung for a piece of ``duration`` s: the fewest
        of ``window_elements`` with elements no longer than ``window_element_time`` or
        ``element_time`` (s; the plan's own element length), whichever is shorter (else the
        most), no fallback solver, no refinement."""
        sizes = self.window_elements
        n = sizes[-1]
        h = self.window_element_time
        if element_time is not None and element_time > 0.0:
            h = min(h, float(element_time))
        if duration is not None:
            n = next((k for k in sizes if k * h >= duration - 1e-9), sizes[-1])
        return self.optimiser.with_(
            n_fe=n,
            tunnel=replace(self.window_tunnel, n_boxes=n + 1),
            solver=self.window_solver,
            fallback_solver=None,
            refine=False,
        )


# ------------------------------------------------------------------------------ linear algebra
def linearise(
    states: np.ndarray, controls: np.ndarray, dt: float, wheelbase: float, h: float = 1e-6
) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of the one-step RK4 map ``s+ = F(s, u)`` over ``dt`` s at each (s_k, u_k).

    ``states`` (M, 5), ``controls`` (M, 2). Central differences of
    :func:`planners.kinematics.rk4_step` in one batched call. Returns A (M, 5, 5), B (M, 5, 2).
    """
    s = np.asarray(states, float)
    u = np.asarray(controls, float)
    m = s.shape[0]
    eye = np.eye(7) * h
    # 14 perturbed copies of every (s, u): + and - along each of the 7 inputs
    su = np.concatenate([s, u], axis=1)  # (M, 7)
    pert = np.concatenate([su[:, None, :] + eye[None], su[:, None, :] - eye[None]], axis=1)
    pert = pert.reshape(-1, 7)
    out = rk4_step(pert[:, :5], pert[:, 5:], dt, wheelbase).reshape(m, 2, 7, 5)
    jac = (out[:, 0] - out[:, 1]) / (2.0 * h)  # (M, 7 inputs, 5 outputs)
    jac = np.transpose(jac, (0, 2, 1))  # (M, 5, 7)
    return jac[:, :, :5], jac[:, :, 5:]


def lqr_gains(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    Qf: np.ndarray,
    return_cost: bool = False,
):
    """Finite-horizon discrete LQR: gains K (M, m, n) of ``u_k = -K_k e_k``.

    Minimises ``sum_k (e_k' Q e_k + du_k' R du_k) + e_M' Qf e_M`` subject to
    ``e_{k+1} = A_k e_k + B_k du_k`` by the backward Riccati recursion
    ``K_k = (R + B'PB)^-1 B'PA``, ``P <- Q + A'P(A - B K_k)``. With ``return_cost`` also the
    cost-to-go matrices P (M+1, n, n) (``P_M = Qf``).
    """
    m = A.shape[0]
    nu = B.shape[2]
    K = np.empty((m, nu, A.shape[1]))
    P = np.array(Qf, float)
    costs = np.empty((m + 1, *P.shape)) if return_cost else None
    if return_cost:
        costs[m] = P
    at = np.transpose(A, (0, 2, 1))
    bt = np.transpose(B, (0, 2, 1))
    for k in range(m - 1, -1, -1):
        btp = bt[k] @ P
        s = R + btp @ B[k]
        if nu == 2:  # the common case, without LAPACK's per-call overhead
            det = s[0, 0] * s[1, 1] - s[0, 1] * s[1, 0]
            inv = np.array([[s[1, 1], -s[0, 1]], [-s[1, 0], s[0, 0]]]) / det
            gain = inv @ (btp @ A[k])
        else:
            gain = np.linalg.solve(s, btp @ A[k])
        K[k] = gain
        P = Q + at[k] @ (P @ (A[k] - B[k] @ gain))
        P = 0.5 * (P + P.T)
        if return_cost:
            costs[k] = P
    return (K, costs) if return_cost else K


# ------------------------------------------------------------------------------ the reference
@dataclass(frozen=True, eq=False)
class Reference:
    """A plan laid on the env's control grid: what the tracker follows.

    ``trajectory``: the verified plan (its own clock, from 0); ``t0``: the env time (s) at which
    the plan's clock reads 0; ``dt``: control period (s); ``states`` (M+1, 5): the reference at
    ``t0 + j dt`` (:func:`executable_reference` of ``variant``; the goal state after t_f,
    heading unwrapped); ``controls`` (M, 2): the feed-forward [a, omega] from step j to j+1
    (0 after t_f); ``gains`` (M, 2, 5) LQR gains or None; ``tunnels`` drawn as an overlay;
    ``source``: which call made it ("plan", "plan (dense)", a rung name); ``cost_to_go``
    (M+1, 5, 5): the LQR's Riccati matrices (None without LQR), so that a reference that ends
    in this one can reuse its tail (:meth:`from_states` with ``tail``).
    """

    trajectory: Trajectory
    t0: float
    dt: float
    states: np.ndarray
    controls: np.ndarray
    gains: np.ndarray | None
    tunnels: tuple[Tunnel, ...]
    source: str
    variant: str = "smooth"
    cost_to_go: np.ndarray | None = None

    @property
    def n_steps(self) -> int:
        return int(self.controls.shape[0])

    def index(self, t: float) -> int:
        """The control-grid step of env time ``t`` (clipped to the reference)."""
        j = int(round((t - self.t0) / self.dt))
        return min(max(j, 0), self.n_steps - 1)

    @classmethod
    def build(
        cls,
        traj: Trajectory,
        t0: float,
        dt: float,
        vehicle: VehicleParams,
        config: ExpertConfig,
        tunnels: Sequence[Tunnel] = (),
        source: str = "plan",
        variant: str = "smooth",
    ) -> Reference:
        """Lay ``traj`` on the grid ``t0 + j dt`` (:func:`executable_reference`), with the
        feed-forward controls between consecutive reference states and, for LQR, the gains."""
        dt_last = float(traj.t[-1] - traj.t[-2])
        t_end = traj.duration + 0.5 * dt_last  # theta, v, phi settle half an element after t_f
        m = int(math.ceil(t_end / dt - 1e-9)) + max(1, int(math.ceil(config.hold / dt)))
        tau = np.arange(m + 1) * dt
        states = executable_reference(traj, tau, variant)
        return cls.from_states(traj, t0, dt, states, vehicle, config, tunnels, source, variant)

    @classmethod
    def from_states(
        cls,
        traj: Trajectory,
        t0: float,
        dt: float,
        states: np.ndarray,
        vehicle: VehicleParams,
        config: ExpertConfig,
        tunnels: Sequence[Tunnel] = (),
        source: str = "plan",
        variant: str = "smooth",
        tail: tuple[Reference, int] | None = None,
    ) -> Reference:
        """A reference of given ``states`` (M+1, 5) at ``t0 + j dt`` (``traj``: what it draws
        and what later re-solves start from), with the feed-forward and, for LQR, the gains.

        ``tail = (ref, j)``: the reference goes on as ``ref`` from its step ``j`` (on the same
        grid): ``states`` is then only the head, its last state ``ref.states[j]``; the tail's
        states, controls, gains and cost-to-go are ``ref``'s own, and the head's gains come from
        the Riccati recursion started at ``ref``'s cost-to-go at step ``j`` (the same gains a
        recursion over the whole reference gives)."""
        states = np.asarray(states, float)
        # feed-forward: the controls that take v and phi from one reference step to the next
        controls = np.diff(states[:, 3:5], axis=0) / dt
        controls[:, 0] = np.clip(controls[:, 0], -vehicle.a_max, vehicle.a_max)
        controls[:, 1] = np.clip(controls[:, 1], -vehicle.omega_max, vehicle.omega_max)
        gains = costs = None
        lqr = config.feedback == "lqr"
        if lqr:
            Q = np.diag(
                [
                    config.q_position,
                    config.q_position,
                    config.q_heading,
                    config.q_speed,
                    config.q_steer,
                ]
            )
            R = np.diag(
                [config.r_accel / vehicle.a_max**2, config.r_steer_rate / vehicle.omega_max**2]
            )
        if tail is not None:
            old, j = tail
            if old.cost_to_go is None and lqr:
                raise ValueError("from_states: the tail reference has no cost-to-go")
            head_states = states
            states = np.concatenate([head_states[:-1], old.states[j:]])
            controls = np.concatenate([controls, old.controls[j:]])
            if lqr:
                A, B = linearise(head_states[:-1], controls[: len(head_states) - 1], dt,
                                 vehicle.wheelbase)  # fmt: skip
                g, c = lqr_gains(A, B, Q, R, old.cost_to_go[j], return_cost=True)
                gains = np.concatenate([g, old.gains[j:]])
                costs = np.concatenate([c[:-1], old.cost_to_go[j:]])
        elif lqr:
            A, B = linearise(states[:-1], controls, dt, vehicle.wheelbase)
            gains, costs = lqr_gains(A, B, Q, R, config.terminal_factor * Q, return_cost=True)
        return cls(
            traj, float(t0), float(dt), states, controls, gains, tuple(tunnels), source, variant,
            costs,
        )  # fmt: skip


def executable_reference(
    traj: Trajectory, times: np.ndarray, variant: str = "smooth", substeps: int = 8
) -> np.ndarray:
    """States [x, y, theta, v, phi] (len(times), 5) of a smooth car that drives the Euler plan.

    On element k an explicit-Euler plan moves on the chord from node k to node k+1 with the
    element's heading theta_k, speed v_k and steering phi_k held; a real car cannot (its v,
    theta and phi are continuous), and reading all five at the nodes is inconsistent by half
    an element (v leads the positions by ``a dt / 2``, 0.25 m of position after 3 s of
    acceleration at t_f / N_fe = 0.17 s; the heading leads the path's tangent by half an
    element's turn). The car that follows the plan's polyline smoothly has instead

    * v (signed): the element speeds at the element midpoints, linear in between;
    * x, y: the polyline at the distance ``D(t) = int_0^t |v|`` travelled (scaled so that it
      ends at the polyline's length; at the nodes ``D(t_k)`` differs from the polyline's
      length to node k by ``O(a dt^2)``);
    * theta: the chord headings at the chord midpoints (the tangent of an arc at the middle of
      its chord), linear in distance, the plan's end headings at its ends;
    * phi: at node k+1 the steering phi_k that made the plan's turn there (one element
      late; as rate-limited as the plan's own profile), linear in time in between, the goal's
      phi one element after t_f. (The exact chord-to-chord steering of the smooth path,
      ``atan(L_W dtheta / distance between chord midpoints)``, changes faster than Omega_max
      near gear changes; tracking it saturates the steering rate.)

    ``variant="nodes"`` keeps the plan's poses instead: x, y and theta linear in time between
    the nodes (the poses the planner verified), v and phi at the element midpoints as above
    (v consistent with the positions; theta then leads the path's tangent by half an
    element's turn: about 0.07 rad at 3 m/s and full lock with 0.17 s elements, which turns the
    front corners 0.25 m away from where the smooth car has them).

    Units: m, rad, m/s, s.
    """
    if variant not in REFERENCE_VARIANTS:
        raise ValueError(f"variant must be one of {REFERENCE_VARIANTS}, got {variant!r}")
    times = np.asarray(times, float)
    t = traj.t
    st = traj.states
    n = len(t) - 1
    th = np.unwrap(st[:, 2])
    dt = np.diff(t)
    mid = t[:-1] + 0.5 * dt
    # speed: v_k at the element midpoints
    v_t = np.concatenate([[t[0]], mid, [t[-1] + 0.5 * dt[-1]]])
    v_v = np.concatenate([st[:1, 3], st[:-1, 3], st[-1:, 3]])
    v_ref = np.interp(times, v_t, v_v)
    if variant == "nodes":
        out = np.empty((len(times), 5))
        for i, col in enumerate((st[:, 0], st[:, 1], th)):
            out[:, i] = np.interp(times, t, col)
        out[:, 3] = v_ref
        out[:, 4] = np.interp(times, v_t, np.concatenate([st[:1, 4], st[:-1, 4], st[-1:, 4]]))
        return out
    fine = np.union1d(np.linspace(t[0], v_t[-1], substeps * (n + 1)), v_t)
    speed = np.abs(np.interp(fine, v_t, v_v))
    d_fine = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(fine))])
    chord = np.hypot(np.diff(st[:, 0]), np.diff(st[:, 1]))
    c = np.concatenate([[0.0], np.cumsum(chord)])
    if d_fine[-1] > 0:
        d_fine *= c[-1] / d_fine[-1]
    d = np.interp(times, fine, d_fine)
    out = np.empty((len(times), 5))
    out[:, 0] = np.interp(d, c, st[:, 0])
    out[:, 1] = np.interp(d, c, st[:, 1])
    # heading: chord headings at chord midpoints (the Euler element's theta is its chord's)
    c_mid = 0.5 * (c[1:] + c[:-1])
    th_d = np.concatenate([[0.0], c_mid, [c[-1]]])
    th_v = np.concatenate([th[:1], th[:-1], th[-1:]])
    out[:, 2] = np.interp(d, th_d, th_v)
    out[:, 3] = v_ref
    # steering: the Euler phi_k of the chord before node k+1 (the steering that made the turn
    # at that node), reached at the node: phi one element late, as rate-limited as the plan's
    p_t = np.concatenate([t, [t[-1] + dt[-1]]])
    knots = np.concatenate([st[:1, 4], st[:-1, 4], st[-1:, 4]])
    out[:, 4] = np.interp(times, p_t, knots)
    return out


def splice(
    traj: Trajectory,
    state: np.ndarray,
    tau: float,
    until: float | None = None,
    lead: float = 0.3,
    control: np.ndarray | None = None,
) -> Trajectory:
    """An initial guess: ``state`` now, then ``traj`` from plan time ``tau + lead`` on.

    The result's clock starts at 0 at ``state`` and runs as ``traj``'s minus ``tau``; it ends
    at plan time ``until`` (interpolated; default t_f). ``lead`` (s) leaves the guess time to
    get from ``state`` back to the plan. ``control`` [a, omega] is the guess's first control.
    """
    tf = traj.duration
    until = tf if until is None else min(float(until), tf)
    t_first = min(tau + lead, until)
    inner = (traj.t > t_first + 1e-6) & (traj.t < until - 1e-6)
    end_s, end_u = traj.sample([until])
    first = np.zeros(2) if control is None else np.asarray(control, float)
    t = np.concatenate([[tau], traj.t[inner], [until]]) - tau
    if t[-1] - t[0] < 1e-3:  # nothing left of the plan: a short hop to its end
        t = np.array([0.0, max(t[-1], 0.1)])
        return Trajectory(t, np.stack([state, end_s[0]]), np.stack([first, end_u[0]]))
    states = np.concatenate([np.asarray(state, float)[None], traj.states[inner], end_s])
    controls = np.concatenate([first[None], traj.controls[inner], end_u])
    return Trajectory(t, states, controls)


def time_scaled(traj: Trajectory, tau: float, kappa: float) -> tuple[Trajectory, float]:
    """The part of ``traj`` from its last node at or before plan time ``tau`` on, driven
    ``kappa`` times as fast (0 < kappa): times divided by kappa (from 0), v times kappa, a times
    kappa^2, omega times kappa; x, y, theta and phi (the path and its steering) unchanged, so an
    explicit-Euler plan stays one. Returns (the piece, the plan time of its first node)."""
    if not kappa > 0.0:
        raise ValueError(f"kappa must be positive, got {kappa!r}")
    k0 = max(0, int(np.searchsorted(traj.t, tau, side="right")) - 1)
    k0 = min(k0, len(traj.t) - 2)
    t = (traj.t[k0:] - traj.t[k0]) / kappa
    states = traj.states[k0:].copy()
    states[:, 3] *= kappa
    controls = traj.controls[k0:].copy()
    controls[:, 0] *= kappa**2
    controls[:, 1] *= kappa
    return Trajectory(t, states, controls), float(traj.t[k0])


def _reach(vehicle: VehicleParams) -> float:
    """Distance (m) from P to the farthest point of the car body."""
    front = math.hypot(vehicle.wheelbase + vehicle.front_hang, vehicle.width / 2.0)
    return max(front, math.hypot(vehicle.rear_hang, vehicle.width / 2.0))


def _join(first: Trajectory, rest: Trajectory, tau: float) -> Trajectory:
    """``first`` followed by ``rest`` after its plan time ``tau`` (``first`` ends at rest(tau))."""
    keep = rest.t > tau + 1e-6
    if not np.any(keep):
        return first
    t = np.concatenate([first.t, rest.t[keep] - tau + first.t[-1]])
    states = np.concatenate([first.states, rest.states[keep]])
    k0 = int(np.argmax(keep))  # the element of rest that holds tau
    ctrl_join = rest.controls[max(k0 - 1, 0)]
    controls = np.concatenate([first.controls[:-1], ctrl_join[None], rest.controls[keep]])
    ok = np.concatenate([[True], np.diff(t) > 1e-9])
    return Trajectory(t[ok], states[ok], controls[ok])


def _held(traj: Trajectory, at: float, pad: float) -> Trajectory:
    """``traj`` with its state at time ``at`` (a node, the car at rest) held ``pad`` s longer."""
    if pad <= 1e-9:
        return traj
    k = int(np.searchsorted(traj.t, at - 1e-9))
    t = np.concatenate([traj.t[: k + 1], [traj.t[k] + pad], traj.t[k + 1 :] + pad])
    states = np.concatenate([traj.states[: k + 1], traj.states[k : k + 1], traj.states[k + 1 :]])
    controls = np.concatenate([traj.controls[:k], [[0.0, 0.0]], traj.controls[k:]])
    return Trajectory(t, states, controls)


# ------------------------------------------------------------------------------ one env
class _Tracker:
    """The expert's per-env state: the current reference, its episode and counters."""

    def __init__(self, env, config: ExpertConfig):
        self.env = env
        self.base = env.unwrapped
        self.config = config
        self.scenario: Scenario | None = None
        self.omap: ObstacleMap | None = None
        self.field: DistanceField | None = None
        self._checker: CarChecker | None = None
        self.ref: Reference | None = None
        self.result: PlanResult | None = None
        self.failed = False
        self.last_t: float | None = None
        self.last_state: np.ndarray | None = None
        self.last_action: np.ndarray | None = None
        self.cooldown = 0
        self.n_replans = 0
        self.n_replan_failures = 0
        self.rung_counts = dict.fromkeys(REPLAN_RUNGS, 0)
        self.margin = 0.0  # the first plan's extra clearance (of plan_margins)
        self.predicted_safe = False
        self.attempts: list[tuple[str, str, float]] = []
        self.checked_dev = 0.0
        #: whether the last re-solve found that no braking manoeuvre stays clear
        self.doomed = False
        #: the last accepted closed-loop prediction: (env time of its first state, states)
        self.certified: tuple[float, np.ndarray] | None = None
        self._prediction: tuple[float, np.ndarray] | None = None
        self.info: dict[str, Any] = {}

    # ---------------------------------------------------------------- episode
    def _new_episode(self, scen: Scenario, state: np.ndarray, t: float) -> None:
        self.scenario = scen
        self.omap = ObstacleMap(scen)
        self.field = None  # the distance field of the recover rung's screening (built on use)
        self.ref = None
        self.result = None
        self.failed = False
        self.predicted_safe = False
        self.certified = None
        self.cooldown = 0
        self.n_replans = 0
        self.n_replan_failures = 0
        self.rung_counts = dict.fromkeys(REPLAN_RUNGS, 0)
        vehicle = self.base.vehicle
        task = scen
        if not np.allclose(state, scen.start.state, atol=1e-9):
            task = replace(scen, start=Configuration(*state))
        cfg = self.config
        res = None
        for extra in cfg.plan_margins:  # the first margin whose plan succeeds
            pc = cfg.planner_for_margin(extra)
            if res is None or res.coarse is None or cfg.coarse_margins:
                res = plan(task, cfg.planning_vehicle(vehicle), pc, stage="full")
            else:  # the same coarse path (the hybrid A* search is deterministic)
                res = self._reoptimise(task, res, pc, "margin")
            if res.success:
                break
        self.margin = extra
        self.result = res
        if not res.success:
            self.failed = True
            return
        best = self._commit(res.trajectory, t, res.tunnels, "plan", state)
        if best is not None and cfg.dense_retry:
            # the closed loop would not stay clear of this plan: plan again on twice the elements
            # (the Euler chords' headings then differ half as much from the smooth car's) and
            # with each of retry_margins of clearance in the tunnels and the exact check
            for margin in cfg.retry_margins:
                res2 = self._dense_retry(task, res, extra + margin)
                if res2.success:
                    best2 = self._commit(res2.trajectory, t, res2.tunnels, "plan (dense)", state)
                    if best2 is None:
                        self.result = res2
                        return
        if best is not None:  # nothing better: track it and say so
            self._adopt(best)

    def _dense_retry(
        self, task: Scenario, res: PlanResult, margin: float | None = None
    ) -> PlanResult:
        """The plan again with :meth:`ExpertConfig.retry_planner_for`'s optimiser (twice the
        elements, ``margin`` of clearance, default the first of ``retry_margins``) from the first plan's own coarse stage (the
        hybrid A* search is deterministic: the same task gives the same Traj_P, so it is not run
        again), with the planner's whole time budget of its own (as a second plan() call would
        have). Returns a PlanResult whose times add up both calls."""
        cfg = self.config
        dense = cfg.retry_planner_for(cfg.retry_margins[0] if margin is None else margin)
        return self._reoptimise(task, res, dense, "dense_retry")

    def _reoptimise(
        self, task: Scenario, res: PlanResult, pc: PlannerConfig, name: str
    ) -> PlanResult:
        """``res``'s coarse path optimised again with the settings ``pc`` (a plan() from
        scratch where ``res`` has no coarse path), with ``pc``'s whole time budget; the
        PlanResult's times add up both calls (the new one under ``name``)."""
        cfg = self.config
        if res.coarse is None:
            return plan(task, cfg.planning_vehicle(self.base.vehicle), pc, stage="full")
        t0 = time.perf_counter()
        # in the planner's own local frame (start at the origin), as plan() does
        local = task.to_local()
        dx, dy = task.start.x, task.start.y
        out = optimise(
            local,
            res.coarse.shifted(-dx, -dy),
            vehicle=cfg.planning_vehicle(self.base.vehicle),
            config=pc.optimiser_config(),
            deadline=t0 + pc.time_budget,
        )
        spent = time.perf_counter() - t0
        shift = np.array([dx, dy])
        times = dict(res.times)
        times[name] = times.get(name, 0.0) + spent
        times["total"] = float(res.times.get("total", 0.0)) + spent
        return replace(
            res,
            status=out.status,
            trajectory=None if out.trajectory is None else out.trajectory.shifted(dx, dy),
            tunnels=tuple(Tunnel(t.vertices + shift, t.label, t.offset) for t in out.tunnels),
            failed_stage=out.failed_stage,
            message=out.message,
            times=times,
            info={**dict(res.info), name: True},
        )

    # ---------------------------------------------------------------- plans
    def _commit(self, traj: Trajectory, t0: float, tunnels, source: str, state) -> Reference | None:
        """Adopt ``traj`` if the tracker's predicted closed loop from ``state`` on one of the
        reference variants stays clear and parks; else return the safest variant (not adopted)."""
        cfg = self.config
        best, best_clear = None, -math.inf
        for variant in cfg.references:
            ref = Reference.build(
                traj, t0, self.base.dt, self.base.vehicle, cfg, tunnels, source, variant
            )
            if not cfg.check_execution:
                self._adopt(ref, True)
                return None
            ok, clearance = self.predict_execution(ref, state, t0)
            if ok:
                self._adopt(ref, True)
                return None
            if clearance > best_clear:
                best, best_clear = ref, clearance
        return best

    def _adopt(self, ref: Reference, safe: bool = False) -> None:
        self.ref = ref
        self.checked_dev = 0.0
        self.predicted_safe = safe
        self.certified = self._prediction if safe else None
        self.base.set_overlay(
            trajectory=ref.trajectory, tunnels=ref.tunnels, label=f"planner expert ({ref.source})"
        )

    def closed_loop(
        self, ref: Reference, state: np.ndarray, t: float, steps: int | None = None
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """The tracker's closed loop on ``ref`` from ``state`` at env time ``t``, integrated with
        the env's own step (:func:`tunnelpark_gym.dynamics.integrate_control`: the numbers the env
        will produce), for ``steps`` steps or to the reference's end, stopping once parked
        (the env's success criteria). Returns states (K+1, 5), controls (K, 2), parked."""
        base = self.base
        veh = base.vehicle
        dt = base.dt
        goal = self.scenario.goal
        crit = base.success_criteria
        cos_h = math.cos(crit.heading)
        a_max, om_max = veh.a_max, veh.omega_max
        x = tuple(float(v) for v in state)
        xs, us = [x], []
        parked = False
        gains = ref.gains
        j0 = ref.index(t)
        j1 = ref.n_steps if steps is None else min(ref.n_steps, j0 + int(steps))
        for j in range(j0, j1):
            r = ref.states[j]
            u0, u1 = ref.controls[j]
            if gains is not None:
                e0, e1, e3, e4 = x[0] - r[0], x[1] - r[1], x[3] - r[3], x[4] - r[4]
                e2 = (x[2] - r[2] + math.pi) % (2.0 * math.pi) - math.pi
                k = gains[j]
                u0 -= k[0, 0] * e0 + k[0, 1] * e1 + k[0, 2] * e2 + k[0, 3] * e3 + k[0, 4] * e4
                u1 -= k[1, 0] * e0 + k[1, 1] * e1 + k[1, 2] * e2 + k[1, 3] * e3 + k[1, 4] * e4
            u0 = min(max(u0, -a_max), a_max)
            u1 = min(max(u1, -om_max), om_max)
            x = integrate_control(x, u0, u1, dt, veh, base.substeps)
            xs.append(x)
            us.append((u0, u1))
            if (
                abs(x[3]) <= crit.speed
                and math.hypot(x[0] - goal.x, x[1] - goal.y) <= crit.position
                and math.cos(x[2] - goal.theta) >= cos_h
            ):
                parked = True
                break
        return np.array(xs), np.array(us).reshape(-1, 2), parked

    def predict_execution(
        self, ref: Reference, state: np.ndarray, t: float, clearance: bool = True
    ) -> tuple[bool, float]:
        """Will tracking ``ref`` from ``state`` at env time ``t`` park without touching
        anything? The closed loop (:meth:`closed_loop`) checked exactly (the car rectangle
        against every obstacle at <= ``check_step`` m of travel, between the steps too: the test
        of :func:`planners.geometry.verify_trajectory` with no margin). Returns (clear and
        parked, least clearance in m); the clearance is only computed where the loop fails and
        ``clearance`` is asked for (else it is ``inf``). The prediction is kept (see
        :meth:`_adopt`: an adopted one certifies the states it predicts)."""
        states, _, parked = self.closed_loop(ref, state, t)
        self._prediction = (float(t), states)
        if len(states) < 2:
            return parked, math.inf
        run = Trajectory(np.arange(len(states)) * self.base.dt, states, np.zeros((len(states), 2)))
        veh = self.base.vehicle
        box = np.array(veh.body_box())
        _, poses = run.densified_poses(self.config.check_step, _reach(veh))
        # the distance-field pre-test decides the poses far from everything; the rest exactly
        certain, undecided = self.checker().classify(poses)
        hit = bool(np.any(certain)) or bool(
            np.any(undecided) and np.any(self.omap.rects_collide(poses[undecided], box))
        )
        if not hit and parked:
            return True, math.inf
        if not clearance:
            return False, math.inf
        rep = verify_trajectory(run, self.omap, veh, max_step=self.config.check_step)
        return False, float(rep.min_clearance)

    def checker(self) -> CarChecker:
        """The exact car rectangle's pre-test on this episode's distance field (built once)."""
        if self.field is None:
            self.field = DistanceField(self.scenario)
        if self._checker is None or self._checker.field is not self.field:
            self._checker = CarChecker(self.omap, self.field, self.base.vehicle, 0.0)
        return self._checker

    def on_certified(self, state: np.ndarray, t: float) -> bool:
        """Is the car where the last accepted closed-loop prediction has it at env time ``t``?
        (Then that prediction, checked clear and parking, still holds from here.)"""
        if self.certified is None:
            return False
        t0, states = self.certified
        i = int(round((t - t0) / self.base.dt))
        if not 0 <= i < len(states):
            return False
        d = np.asarray(state, float) - states[i]
        d[2] = (d[2] + math.pi) % (2.0 * math.pi) - math.pi
        return bool(np.max(np.abs(d)) <= self.config.certified_tolerance)

    # ---------------------------------------------------------------- decision
    def decide(self, episode_start: bool) -> np.ndarray:
        t_start = time.perf_counter()
        base = self.base
        scen = base.scenario
        state = base.state
        t = float(base.time)
        same_t = self.last_t is not None and abs(t - self.last_t) < 1e-9
        same_state = self.last_state is not None and np.array_equal(state, self.last_state)
        new = (
            self.scenario is not scen
            or self.last_t is None
            or t < self.last_t - 1e-9
            or (same_t and not same_state)
        )
        if not new and same_t and same_state and self.last_action is not None:
            return self.last_action  # the same query again
        if not new and episode_start and t < 1e-9 and self.ref is not None:
            new = self.ref.t0 != 0.0 or not np.allclose(self.ref.states[0], state)
        decision = "track"
        rung = None
        if new:
            self._new_episode(scen, state, t)
            decision = "plan"
        if self.failed:
            action = self._brake(state)
            decision = "failed"
        else:
            ref = self.ref
            j = ref.index(t)
            err = state - ref.states[j]
            err[2] = (err[2] + math.pi) % (2.0 * math.pi) - math.pi
            pos_err = math.hypot(err[0], err[1])
            cfg = self.config
            lim_p, lim_h, lim_v = cfg.thresholds
            # where an accepted prediction has the car, that prediction (checked clear and
            # parking) still holds: nothing to check or re-solve, however far from the plan
            active = (
                cfg.feedback != "none" and decision == "track" and not self.on_certified(state, t)
            )
            off = active and (pos_err > lim_p or abs(err[2]) > lim_h or abs(err[3]) > lim_v)
            # a smaller deviation: will the tracker still park clear from here? (checked again
            # when the deviation has grown by check_growth)
            dev = max(pos_err / cfg.check_position, abs(err[2]) / cfg.check_heading)
            checked = False
            if active and not off and cfg.check_execution and dev > max(1.0, self.checked_dev):
                decision = "check"
                self.checked_dev = dev * cfg.check_growth
                checked = True
                off = not self.predict_execution(ref, state, t, clearance=False)[0]
                if not off:
                    self.certified = self._prediction
            if off and self.cooldown <= 0:
                # a failed check has just predicted the plan as it is: no "keep" rung again
                skip = ("keep",) if checked else ()
                rung = self.replan(state, t, tuple(r for r in cfg.rungs if r not in skip))
                decision = "replan"
                if rung is not None:
                    ref = self.ref
                    j = ref.index(t)
                    err = state - ref.states[j]
                    err[2] = (err[2] + math.pi) % (2.0 * math.pi) - math.pi
                    pos_err = math.hypot(err[0], err[1])
                else:
                    self.cooldown = cfg.replan_cooldown
            elif self.cooldown > 0:
                self.cooldown -= 1
            u = ref.controls[j].copy()
            if ref.gains is not None:
                u -= ref.gains[j] @ err
            action = base.control_to_action(u)
            self.info = self._info(decision, rung, pos_err, abs(err[2]), j)
        if self.failed:
            self.info = self._info(decision, None, math.nan, math.nan, 0)
        self.info["decision_time"] = time.perf_counter() - t_start
        self.last_t, self.last_state, self.last_action = t, state, action
        return action

    def _brake(self, state: np.ndarray) -> np.ndarray:
        v = float(state[3])
        a = -math.copysign(min(abs(v) / self.base.dt, self.base.vehicle.a_max), v) if v else 0.0
        return self.base.control_to_action(np.array([a, 0.0]))

    def _info(self, decision, rung, pos_err, head_err, j) -> dict[str, Any]:
        res = self.result
        status = "none" if res is None else res.status.value
        return {
            "decision": decision,
            "rung": rung,
            "plan_status": status,
            "plan_status_code": PLAN_STATUS_CODES.get(status, -1),
            "planned_tf": math.nan if res is None or res.tf is None else float(res.tf),
            "plan_time": math.nan if res is None else float(res.times.get("total", math.nan)),
            "plan_margin": float(self.margin),
            "expert_failed": self.failed,
            "tracking_error": float(pos_err),
            "heading_error": float(head_err),
            "reference_step": int(j),
            "n_replans": self.n_replans,
            "n_replan_failures": self.n_replan_failures,
            "source": None if self.ref is None else self.ref.source,
            "reference": None if self.ref is None else self.ref.variant,
            "predicted_safe": bool(self.predicted_safe),
        }

    # ---------------------------------------------------------------- re-solving
    def nearest_plan_time(self, state: np.ndarray, t: float, span: float = 2.0) -> float:
        """The plan time near ``t`` whose pose is nearest ``state`` (1 m per 1 rad of heading)."""
        ref = self.ref
        traj = ref.trajectory
        tau = t - ref.t0
        grid = np.arange(max(0.0, tau - span), min(traj.duration, tau + span) + 1e-9, 0.02)
        if len(grid) == 0:
            return min(max(tau, 0.0), traj.duration)
        poses, _ = traj.sample(grid)
        dth = (poses[:, 2] - state[2] + math.pi) % (2.0 * math.pi) - math.pi
        d = np.hypot(poses[:, 0] - state[0], poses[:, 1] - state[1]) + np.abs(dth)
        return float(grid[int(np.argmin(d))])

    def replan(self, state: np.ndarray, t: float, rungs: Sequence[str] | None = None) -> str | None:
        """Answer from ``state`` at env time ``t`` along ``rungs`` (default: the configured
        ladder); the rung that succeeded, or None (the old plan is kept)."""
        self.n_replans += 1
        cfg = self.config
        rungs = cfg.rungs if rungs is None else tuple(rungs)
        traj = self.ref.trajectory
        tau = self.nearest_plan_time(state, t)
        j = self.ref.index(t)
        u0 = self._first_control(state, self.ref.controls[j])
        self.attempts = []
        self.doomed = False
        for rung in rungs:
            t0 = time.perf_counter()
            if self.doomed and rung in SOLVE_RUNGS and not cfg.solve_when_doomed:
                self.attempts.append((rung, "skipped: cannot stop clear", 0.0))
                continue
            if rung == "keep":
                ok = self.predict_execution(self.ref, state, t, clearance=False)[0]
                if ok:
                    self._adopt(self.ref, True)
                out = "ok" if ok else "closed loop unsafe"
            elif rung == "rejoin":
                out = self._rejoin(state, t)
            elif rung == "slow":
                out = self._slow(state, t)
            elif rung == "recover":
                out = self._recover(state, t)
            elif rung == "window":
                out = self._window(state, t, u0)
            elif rung == "remaining":
                out = self._remaining(state, tau, u0, traj)
            else:
                out = self._full(state, u0)
            if out == "ok":
                self.attempts.append((rung, "ok", time.perf_counter() - t0))
                self.rung_counts[rung] += 1
                return rung
            if isinstance(out, str):
                self.attempts.append((rung, out, time.perf_counter() - t0))
                continue
            new_traj, tunnels = out
            if self._commit(new_traj, t, tunnels, rung, state) is None:
                self.attempts.append((rung, "ok", time.perf_counter() - t0))
                self.rung_counts[rung] += 1
                return rung
            self.attempts.append((rung, "execution unsafe", time.perf_counter() - t0))
        self.n_replan_failures += 1
        return None

    def rejoin_steps(self, state: np.ndarray, t: float) -> list[int]:
        """Reference steps (of the current plan) to re-time the plan to, best first: local
        minima of the distance to ``state`` within ``rejoin_span`` s of now (position of P in m
        plus weighted heading and speed errors, see :class:`ExpertConfig`), at least 3 steps
        apart, the current step excluded; at most ``rejoin_candidates``."""
        cfg = self.config
        ref = self.ref
        j = ref.index(t)
        span = int(math.ceil(cfg.rejoin_span / ref.dt))
        lo, hi = max(0, j - span), min(ref.n_steps - 1, j + span)
        rs = ref.states[lo : hi + 1]
        dth = (rs[:, 2] - state[2] + math.pi) % (2.0 * math.pi) - math.pi
        d = (
            np.hypot(rs[:, 0] - state[0], rs[:, 1] - state[1])
            + cfg.rejoin_heading_weight * np.abs(dth)
            + cfg.rejoin_speed_weight * np.abs(rs[:, 3] - state[3])
        )
        out: list[int] = []
        for k in np.argsort(d, kind="stable"):
            i = int(k) + lo
            if i == j or any(abs(i - o) < 3 for o in out):
                continue
            out.append(i)
            if len(out) >= cfg.rejoin_candidates:
                break
        return out

    def _rejoin(self, state: np.ndarray, t: float):
        """Rejoin rung: the current plan re-timed (the same reference, states and gains, its
        clock shifted by whole control periods) so that the tracker aims at a reference step
        near the car (:meth:`rejoin_steps`); adopted when its predicted closed loop parks clear."""
        ref = self.ref
        for i in self.rejoin_steps(state, t):
            cand = replace(ref, t0=float(t) - i * ref.dt, source="rejoin")
            if self.predict_execution(cand, state, t, clearance=False)[0]:
                self._adopt(cand, True)
                return "ok"
        return "closed loop unsafe"

    def _first_control(self, state: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The first control of a re-solve (eq. 3 fixes it): ``u`` kept inside what the bounds
        on v and phi allow over a few periods (the OCP holds it over its first element)."""
        veh = self.base.vehicle
        span = 3.0 * self.base.dt
        v, phi = float(state[3]), float(state[4])
        a = min(max(u[0], (-veh.v_max - v) / span), (veh.v_max - v) / span)
        om = min(max(u[1], (-veh.phi_max - phi) / span), (veh.phi_max - phi) / span)
        return np.array([a, om])

    def _start(self, state: np.ndarray, u0: np.ndarray) -> Configuration:
        return Configuration(*state, a=float(u0[0]), omega=float(u0[1]))

    def _slow(self, state: np.ndarray, t: float):
        """Slow rung: the plan's path from a little before the car on, time-scaled by each of
        ``slow_factors`` (:func:`time_scaled`), laid on the grid (:meth:`Reference.build`) and
        re-timed so that the tracker aims at the current or the best rejoin step (in path
        terms); adopted when its predicted closed loop parks clear."""
        cfg = self.config
        ref = self.ref
        dt = ref.dt
        steps = [ref.index(t)] + self.rejoin_steps(state, t)[:2]
        tau_lo = max(0.0, min(steps) * dt - 1.0)
        for kappa in cfg.slow_factors:
            piece, tau0 = time_scaled(ref.trajectory, tau_lo, kappa)
            if len(piece) < 2:
                continue
            slow = None
            for i in steps:
                js = int(round((i * dt - tau0) / kappa / dt))
                t0 = float(t) - js * dt
                if slow is None:
                    slow = Reference.build(
                        piece, t0, dt, self.base.vehicle, cfg, ref.tunnels, "slow", ref.variant
                    )
                cand = replace(slow, t0=t0)
                if self.predict_execution(cand, state, t, clearance=False)[0]:
                    self._adopt(cand, True)
                    return "ok"
        return "closed loop unsafe"

    def _recover(self, state: np.ndarray, t: float):
        """Recover rung: stop, then a drivable Reeds-Shepp shot to the state of the current
        reference at one of its steps (:func:`tunnelpark_gym.recovery.recovery_shots`, made for
        the planning car), the reference itself from there on (its states, controls, gains and
        cost-to-go; the stop is held a fraction of a period so that the shot ends on the
        reference's grid); the first candidate whose predicted closed loop parks clear is
        adopted."""
        cfg = self.config
        rcfg = cfg.recovery
        ref = self.ref
        dt = self.base.dt
        veh = self.base.vehicle
        j_now = ref.index(t)
        steps = joint_steps(ref.states, j_now - int(round(rcfg.behind / dt)), rcfg.joint_spacing)
        travel = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(ref.states[:, :2], axis=0).T))])
        rest = travel[steps[-1]] - travel[steps]
        self.checker()  # the distance field, built once per episode
        pveh = cfg.planning_vehicle(veh)
        stops = clear_stops(state, self.omap, pveh, rcfg)
        if not stops:
            self.doomed = True
            return "cannot stop clear"
        tried = 0
        shots = recovery_shots(
            state, ref.states[steps], rest, self.omap, pveh, rcfg, self.field, stops
        )
        for shot in shots:
            tried += 1
            head = shot.trajectory
            n_head = int(math.ceil(head.duration / dt - 1e-9))
            pad = n_head * dt - head.duration  # held at rest after the stop
            tj = np.arange(n_head + 1) * dt
            tj = np.where(tj <= shot.t_stop, tj, np.maximum(tj - pad, shot.t_stop))
            head_states = head.sample(tj)[0]
            j = int(steps[shot.joint])
            turns = round((ref.states[j, 2] - head_states[-1, 2]) / (2.0 * math.pi))
            head_states[:, 2] += 2.0 * math.pi * turns  # on the reference's branch
            head_states[-1] = ref.states[j]
            new = Reference.from_states(
                _join(_held(head, shot.t_stop, pad), ref.trajectory, j * dt), t, dt, head_states,
                veh, cfg, (), "recover", ref.variant, tail=(ref, j),
            )  # fmt: skip
            if self.predict_execution(new, state, t, clearance=False)[0]:
                self._adopt(new, True)
                return "ok"
        return "closed loop unsafe" if tried else "no drivable shot"

    def _window(self, state, t, u0):
        """Window rung: rejoin the plan at its node about ``window`` s ahead (or at the goal,
        when less than ``window_lead`` s would be left after it).

        The plan is minimum-time: along most of it a, omega and phi sit at their bounds, and it
        is feasible for explicit Euler at *its own* element length. The window's elements are
        therefore never longer than the plan's (:meth:`ExpertConfig.window_optimiser`): on
        coarser elements the heading answers the steering half an element later, the same
        saturated turn can no longer reach the joined node (fixed in x, y, theta, v, phi) and
        the window OCP is infeasible even from a state on the plan. The warm start and the
        tunnels around it: the plan's own verified nodes spliced onto the state (the boxes then
        have the clearance the plan had); the tracker's predicted closed loop (consistent with
        the car's actual dynamics) only where that tunnel cannot be grown."""
        cfg = self.config
        ref = self.ref
        traj = ref.trajectory
        dt = self.base.dt
        now = min(max(t - ref.t0, 0.0), traj.duration)  # the plan time the tracker aims at
        k = int(np.searchsorted(traj.t, now + cfg.window))
        until = traj.duration if k >= len(traj.t) - 1 else float(traj.t[k])
        if traj.duration - until < cfg.window_lead:
            until = traj.duration
        span = until - now
        if span < 2.0 * dt:
            return "too little left of the plan"
        steps = max(2, int(round(span / dt)))
        pred, ctrl, _ = self.closed_loop(ref, state, t, steps)
        if len(pred) < 3:
            return "too little left of the plan"
        end_s, end_u = traj.sample([until])
        states = pred.copy()
        states[-1] = end_s[0]
        controls = np.concatenate([ctrl, end_u])
        controls[0] = u0
        predicted = Trajectory(np.linspace(0.0, span, len(states)), states, controls)
        plan_h = traj.duration / max(len(traj.t) - 1, 1)
        ocfg = cfg.window_optimiser(span, plan_h)
        goal = Configuration(*end_s[0], a=float(end_u[0, 0]), omega=float(end_u[0, 1]))
        start = self._start(state, u0)
        task = replace(self.scenario, start=start, goal=goal)
        veh = self.base.vehicle
        pveh = cfg.planning_vehicle(veh)
        # the plan's own (verified) nodes spliced onto the state; where their tunnel cannot be
        # grown, the predicted closed loop (a second OCP after a failed one would double the
        # cost of the states that need a new gear sequence, and rescued none measured)
        for guess in (splice(traj, state, now, until, control=u0), predicted):
            if start.v == 0.0 and start.a == 0.0:
                guess = with_start_dwell(guess, ocfg.n_fe)
            ts, sol, _, _ = solve_on_tunnels(task, guess, guess, pveh, self.omap, ocfg)
            if sol is not None:
                break
        if sol is None:
            return "tunnel failed"
        if not sol.success:
            return f"ocp {sol.status.value}"
        rep = verify_trajectory(sol.trajectory, self.omap, veh, max_step=ocfg.verify_step)
        if not rep.ok:
            return "unsafe after verify"
        return _join(sol.trajectory, traj, until), ts.tunnels

    def _remaining(self, state, tau, u0, traj):
        cfg = self.config
        guess = splice(traj, state, tau, control=u0)
        task = replace(self.scenario, start=self._start(state, u0))
        ocfg = cfg.optimiser.with_(refine=False, time_budget=cfg.remaining_budget)
        pveh = cfg.planning_vehicle(self.base.vehicle)
        out = optimise(task, guess, vehicle=pveh, omap=self.omap, config=ocfg)
        if not out.success:
            return out.status.value
        return out.trajectory, out.tunnels

    def _full(self, state, u0):
        cfg = self.config
        task = replace(self.scenario, start=self._start(state, u0))
        pveh = cfg.planning_vehicle(self.base.vehicle)
        res = plan(task, pveh, cfg.planner, stage="full", time_budget=cfg.full_budget)
        if not res.success:
            return res.status.value
        return res.trajectory, res.tunnels


# ------------------------------------------------------------------------------ the policy
class PlannerExpert:
    """The full tunnel OCP planner as a policy of ``TunnelPark-v0`` / ``TunnelParkGoal-v0``.

    ``PlannerExpert(env, config=None)``: ``env`` is a made env (any wrappers; the expert reads
    ``env.unwrapped``), a sequence of envs, or a vector env holding its envs in ``.envs``
    (gymnasium's ``SyncVectorEnv``, SB3's ``DummyVecEnv``); envs in other processes cannot be
    seen and raise ``ValueError``.

    ``predict(obs, state=None, episode_start=None, deterministic=True) -> (action, state)`` as
    in stable-baselines3: ``obs`` of one env gives one action (2,), a batch (n_envs, ...) gives
    (n_envs, 2), float32 in [-1, 1]. ``state`` is passed through (None). The expert plans at
    the first call of an episode (about a second), then tracks (microseconds) and re-solves
    when the car is off its plan (tens of milliseconds). :attr:`info` (one env) / :attr:`infos`
    hold what the last decision did: ``decision`` (:data:`DECISIONS`), ``rung``,
    ``plan_status`` (the episode's first plan: ``"ok"`` or the planner's failure status),
    ``plan_status_code``, ``planned_tf`` (s), ``plan_time`` (s), ``plan_margin`` (m, the
    first plan's extra clearance, of ``plan_margins``), ``expert_failed``,
    ``tracking_error`` (m, P against the reference now), ``heading_error`` (rad),
    ``n_replans``, ``n_replan_failures``, ``decision_time`` (s, wall clock of this decision).
    """

    def __init__(self, env, config: ExpertConfig | None = None):
        self.config = ExpertConfig() if config is None else config
        if not isinstance(self.config, ExpertConfig):
            raise ValueError(f"config must be an ExpertConfig, got {type(config).__name__}")
        envs = _envs_of(env)
        self._trackers = [_Tracker(e, self.config) for e in envs]
        self.n_envs = len(self._trackers)

    @staticmethod
    def prepare(config: ExpertConfig | None = None) -> float:
        """Build the CasADi solvers the expert may use (the planner's and the window's sizes),
        so that no decision pays a first build. Returns the seconds spent."""
        config = ExpertConfig() if config is None else config
        t0 = time.perf_counter()
        prepare_solvers(config.optimiser, max_denser=1)
        for n in config.window_elements:
            prepare_solvers(config.window_optimiser(n * config.window_element_time), max_denser=0)
        return time.perf_counter() - t0

    # ---------------------------------------------------------------- SB3 interface
    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """The expert's normalised action(s) for the envs' current states (see the class doc)."""
        batched = _is_batched(observation, self.n_envs)
        if not batched and self.n_envs != 1:
            raise ValueError(
                f"an expert of {self.n_envs} envs needs a batch of {self.n_envs} observations"
            )
        starts = np.zeros(self.n_envs, bool)
        if episode_start is not None:
            starts[:] = np.asarray(episode_start, bool).reshape(-1)[: self.n_envs]
        actions = np.stack(
            [tr.decide(bool(s)) for tr, s in zip(self._trackers, starts, strict=True)]
        )
        return (actions if batched else actions[0]), state

    def __call__(self, observation):
        """``predict(observation)[0]``: the expert as a plain callable policy."""
        return self.predict(observation)[0]

    def reset(self) -> None:
        """Forget the current episodes (the next decision plans afresh)."""
        self._trackers = [_Tracker(tr.env, self.config) for tr in self._trackers]

    def replan(self, index: int = 0, rungs: Sequence[str] | None = None) -> str | None:
        """Re-solve now from env ``index``'s current state (e.g. after moving the car), without
        waiting for a threshold: a new plan from the car's state along ``rungs`` (default: the
        configured ladder's :data:`SOLVE_RUNGS`; name ``"keep"`` / ``"rejoin"`` to allow the
        certified rungs). Returns the rung that succeeded or None."""
        tr = self._trackers[index]
        if tr.ref is None:
            raise ValueError("no plan to re-solve yet: call predict() first")
        if rungs is None:
            rungs = tuple(r for r in self.config.rungs if r in SOLVE_RUNGS)
        bad = [r for r in rungs if r not in REPLAN_RUNGS]
        if bad:
            raise ValueError(f"rungs must be among {REPLAN_RUNGS}, got {bad!r}")
        return tr.replan(tr.base.state, float(tr.base.time), rungs)

    # ---------------------------------------------------------------- state
    @property
    def info(self) -> dict[str, Any]:
        """What the last decision of env 0 did (see the class doc)."""
        return self._trackers[0].info

    @property
    def infos(self) -> list[dict[str, Any]]:
        return [tr.info for tr in self._trackers]

    def plan_result(self, index: int = 0) -> PlanResult | None:
        """The planner's result for env ``index``'s episode (None before the first decision)."""
        return self._trackers[index].result

    def reference(self, index: int = 0) -> Reference | None:
        """The reference env ``index`` is tracking (the latest plan)."""
        return self._trackers[index].ref

    def rung_counts(self, index: int = 0) -> dict[str, int]:
        """How often each re-solve rung succeeded this episode."""
        return dict(self._trackers[index].rung_counts)

    def attempts(self, index: int = 0) -> list[tuple[str, str, float]]:
        """The rungs the last re-solve of env ``index`` tried: (rung, "ok" or why it failed,
        wall time in s), in order."""
        return list(self._trackers[index].attempts)


def _envs_of(env) -> list:
    from .env import TunnelParkEnv

    def is_env(e) -> bool:
        return isinstance(getattr(e, "unwrapped", None), TunnelParkEnv)

    if is_env(env) and not hasattr(env, "num_envs"):
        return [env]
    inner = getattr(env, "envs", None)
    if inner is None and isinstance(env, Sequence) and not isinstance(env, (str, bytes)):
        inner = list(env)
    if not inner:
        raise ValueError(
            "PlannerExpert needs a TunnelPark env, a sequence of them, or a vector env with "
            f"its envs in this process (.envs); got {type(env).__name__}"
        )
    for e in inner:
        if not is_env(e):
            raise ValueError(f"PlannerExpert: {e!r} is not a TunnelPark env")
    return list(inner)


def _is_batched(obs, n_envs: int) -> bool:
    if isinstance(obs, dict):
        obs = obs["observation"]
    if obs is None:
        return n_envs > 1
    arr = np.asarray(obs)
    return arr.ndim == 2
