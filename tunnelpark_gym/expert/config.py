"""The planner expert's settings: :class:`ExpertConfig`, the planner and optimiser settings it
derives for its first plan, dense retries and window re-solves, and the names of its modes,
rungs and decisions."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from planners import session
from planners.datatypes import PlanStatus
from planners.session import PlannerConfig, TunnelConfig
from planners.validation import check_choice, check_int, check_number, check_type
from planners.vehicle import VehicleParams

from .recovery import RecoveryConfig

__all__ = [
    "ExpertConfig",
    "FEEDBACK_MODES",
    "DECISIONS",
    "PLAN_STATUS_CODES",
    "REPLAN_RUNGS",
    "SOLVE_RUNGS",
    "REFERENCE_VARIANTS",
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
#: how a plan is laid on the env's grid (:func:`tunnelpark_gym.expert.executable_reference`)
REFERENCE_VARIANTS = ("smooth", "nodes")
#: integer codes of the planner statuses (for numeric dataset infos); -1: no plan yet
PLAN_STATUS_CODES = {s.value: i for i, s in enumerate(PlanStatus)}


def _window_solver():
    return session.SolverSettings(max_iter=100, time_limit=0.2)


@dataclass(frozen=True)
class ExpertConfig:
    """Settings of :class:`~tunnelpark_gym.expert.PlannerExpert` (frozen; a bad value raises
    ``ValueError``).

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
    ``window_element_time`` s and at most the plan's own element length), ``window_tunnel``
    (its boxes; ``n_boxes`` is set to elements + 1), ``window_solver`` (its own cached solvers;
    fatrop is bounded by ``max_iter``). ``remaining_budget`` / ``full_budget`` (s): time limits
    of the other rungs.

    ``recovery``: the settings of the recover rung (:class:`tunnelpark_gym.expert.recovery.
    RecoveryConfig`). Where it finds that no braking manoeuvre stays clear (the car moves too
    fast towards an obstacle to stop in front of it), the optimiser rungs are skipped unless
    ``solve_when_doomed``: such a collision is less than a second away, and an answer that
    takes seconds of computing comes too late on a real car. The cheaper rungs (``slow`` keeps
    driving along the plan) are still tried.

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

    ``window_solver`` is a :class:`planners.session.SolverSettings`; its default is made when a
    config is made (that imports the OCP modules, and CasADi with them).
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
    window_solver: session.SolverSettings = field(default_factory=_window_solver)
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

        def put(name, value):
            object.__setattr__(self, name, value)

        check_type(own, "planner", self.planner, PlannerConfig)
        check_choice(own, "feedback", self.feedback, FEEDBACK_MODES)
        for name in ("q_position", "q_heading", "q_speed", "q_steer", "hold"):
            put(name, check_number(own, name, getattr(self, name), lo=0.0))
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
            put(name, check_number(own, name, getattr(self, name), lo=0.0, lo_open=True))
        check_number(own, "authority", self.authority, lo=0.0, hi=1.0, lo_open=True)
        for name in ("rejoin_heading_weight", "rejoin_speed_weight"):
            put(name, check_number(own, name, getattr(self, name), lo=0.0))
        put("replan_cooldown", check_int(own, "replan_cooldown", self.replan_cooldown, lo=0))
        put("rejoin_candidates", check_int(own, "rejoin_candidates", self.rejoin_candidates, lo=1))
        put(
            "slow_factors",
            tuple(
                check_number(own, "slow_factors", f, lo=0.0, hi=1.0, lo_open=True, hi_open=True)
                for f in self.slow_factors
            ),
        )
        sizes = tuple(
            sorted(check_int(own, "window_elements", n, lo=2) for n in self.window_elements)
        )
        if not sizes:
            raise ValueError(f"{own}.window_elements must name at least one size")
        put("window_elements", sizes)
        rungs = tuple(self.rungs)
        if any(r not in REPLAN_RUNGS for r in rungs) or len(set(rungs)) != len(rungs):
            raise ValueError(
                f"{own}.rungs must be distinct entries of {REPLAN_RUNGS}, got {self.rungs!r}"
            )
        put("rungs", rungs)
        refs = tuple(self.references)
        if not refs or any(r not in REFERENCE_VARIANTS for r in refs):
            raise ValueError(
                f"{own}.references must be a non-empty subset of {REFERENCE_VARIANTS}, "
                f"got {self.references!r}"
            )
        put("references", refs)
        margins = tuple(self.plan_margins)
        if not margins:
            raise ValueError(f"{own}.plan_margins must name at least one margin (m)")
        put("plan_margins", tuple(check_number(own, "plan_margins", m, lo=0.0) for m in margins))
        put("speed_cap", check_number(own, "speed_cap", self.speed_cap, lo=0.0))
        for name in ("check_execution", "dense_retry", "solve_when_doomed", "coarse_margins"):
            check_type(own, name, getattr(self, name), bool)
        check_type(own, "window_tunnel", self.window_tunnel, TunnelConfig)
        check_type(own, "recovery", self.recovery, RecoveryConfig)
        check_type(own, "window_solver", self.window_solver, session.SolverSettings)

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
    def optimiser(self) -> session.OptimiserConfig:
        """The first plan's optimiser settings (the planner's, or the defaults)."""
        opt = self.planner.optimiser
        return session.OptimiserConfig() if opt is None else opt

    def window_optimiser(
        self, duration: float | None = None, element_time: float | None = None
    ) -> session.OptimiserConfig:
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
