"""The tunnel OCP planner as a closed-loop expert policy for TunnelPark (the env's only planner user).

:class:`PlannerExpert` plans the env's scenario with the full planner (hybrid A*, tunnels, OCP,
exact check; through :class:`planners.session.PlanningSession`) at the first decision of an
episode, then answers every step with the env's normalised action

    u_k = u_ff(t_k) - K_k (s_k - s_ref(t_k))          (physical [a, omega], then normalised)

* ``s_ref``: the plan laid on the env's control grid as a smooth car drives it
  (:func:`executable_reference`: the plan is explicit Euler, whose element values of v, theta
  and phi belong to the middle of each element; read at the nodes they lead the positions by
  half an element);
* ``u_ff``: the controls that take v and phi from one reference step to the next;
* ``K_k``: time-varying LQR gains of the env's one-step map (RK4 over ``dt`` of eq. 1,
  :mod:`planners.kinematics`) linearised along the reference, from the finite-horizon Riccati
  recursion over the plan and a hold at the goal (``feedback="lqr"``, the default).

The plan is made for the car with ``authority`` (0.8) of its a_max and Omega_max, so that the
feedback keeps a fifth of the controls. Before a plan is adopted, the tracker's closed loop on
it is rolled out with the env's own integrator and checked exactly: the explicit-Euler plan
that the planner verified is not exactly what a car can drive (its node headings lead the
smooth path's tangent by half an element's turn, which turns the front corners by up to
~0.1 m at the plan's clearances of a few cm). When neither reference variant stays clear, the
plan is optimised again on twice the elements with each of ``retry_margins`` of clearance
(:meth:`ExpertConfig.retry_planner_for`), from the first plan's own coarse stage (its hybrid
A* path is not searched again).

Off the plan (a disturbance, or a DAgger query from the learner's state): when the deviation
passes ``check_*`` the closed loop from the current state is predicted again, and when that
prediction fails or the deviation passes ``replan_*``, the expert answers along a ladder of
rungs, cheapest first. Every accepted answer is certified the same way: the tracker's closed
loop on it, rolled out from the car's state with the env's own integrator, parks and the exact
car rectangle stays clear of every obstacle (at <= ``check_step`` of travel). The env then
reproduces that prediction step for step, so while the car is where the accepted prediction
has it (``certified_tolerance``) nothing is checked or re-solved, however far from the plan.

1. **keep**: the plan as it is (the prediction from here is clear and parks);
2. **rejoin**: the same reference re-timed by whole control periods so that the tracker aims at
   one of the reference steps nearest the car (the arrays and LQR gains are shared);
3. **recover**: brake to rest, then a drivable Reeds-Shepp shot back to a state of the
   reference, which is followed from there (:mod:`tunnelpark_gym.expert.recovery`; for the
   states from which the plan has no continuation, e.g. pushed at speed into a turn at full
   lock: the answer needs a new gear sequence, found here without a search or an optimiser,
   the reference's own tail, gains and cost-to-go reused);
4. **slow**: the plan's path from a little before the car on, driven slower
   (:func:`time_scaled` by each of ``slow_factors``: the same verified path, more time for the
   steering to catch up; a new reference and gains);
5. **window**: a small OCP (20 or 40 elements, its own cached solvers, elements no longer than
   the plan's own) from the current state to the plan's node ``window`` s ahead (its five
   states fixed there), warm-started from the plan's nodes spliced onto the state (where
   their tunnel cannot be grown: from the predicted closed loop), tunnels re-grown around that
   guess; the rest of the plan is kept;
6. **remaining**: the OCP stage from the current state to the goal on the remaining plan
   spliced onto the current state (tunnels re-grown, the optimiser's recovery ladder, no
   refinement);
7. **full**: the whole planner from the current state (hybrid A* again).

The first four need no optimiser; :meth:`PlannerExpert.replan` (an explicit re-solve) uses the
last three by default. When every rung fails the expert keeps tracking its old plan, counts a
re-solve failure and waits ``replan_cooldown`` steps before it tries again. When the first
plan of an episode fails the expert cannot act: it brakes, reports ``expert_failed`` with the
planner's status in ``plan_status``, and the episode is an expert failure (never hidden:
:attr:`PlannerExpert.info`). ``feedback="replan"`` is the alternative without LQR (the
feed-forward alone, re-solving when the smaller ``replan_*_ff`` thresholds pass);
``feedback="none"`` is open loop (tests).

What the expert reads from the env: it is constructed with the env (or several, for a vector
env holding them in ``.envs``) and uses only ``env.unwrapped``'s public attributes
(documented in :class:`tunnelpark_gym.env.TunnelParkEnv`): ``scenario``, ``state``, ``time``,
``vehicle``, ``dt``, ``substeps`` and ``success_criteria`` to see the car,
``control_to_action`` to answer, and ``set_overlay`` to draw its plan and tunnels; ``obs`` is
used only for its batch shape. A new episode is recognised from a new scenario object, time
running backwards or a different state at the same time. The closed loop is predicted with
:func:`tunnelpark_gym.dynamics.integrate_control` (the env's integrator, which lives below
both). The env never imports the expert, and importing :mod:`tunnelpark_gym` does not import
this package; importing this package does not import CasADi or torch (CasADi comes with the
first :class:`ExpertConfig`, whose window solver settings live in the OCP modules).

The rooms: :mod:`~tunnelpark_gym.expert.config` (settings and names),
:mod:`~tunnelpark_gym.expert.lqr` (linearisation, Riccati recursion),
:mod:`~tunnelpark_gym.expert.reference` (the plan on the control grid and trajectory
surgery), :mod:`~tunnelpark_gym.expert.tracker` (one env's state and decision loop) with its
pieces :mod:`~tunnelpark_gym.expert.planning` (the first plan and adoption),
:mod:`~tunnelpark_gym.expert.prediction` (closed-loop certification) and
:mod:`~tunnelpark_gym.expert.rungs` (the re-solve ladder), :mod:`~tunnelpark_gym.expert.
recovery` (the recover rung's manoeuvre), :mod:`~tunnelpark_gym.expert.policy` (the policy).

Units: metres, seconds, radians; m/s, m/s^2, rad/s.
"""

from .config import (
    DECISIONS,
    FEEDBACK_MODES,
    PLAN_STATUS_CODES,
    REFERENCE_VARIANTS,
    REPLAN_RUNGS,
    SOLVE_RUNGS,
    ExpertConfig,
)
from .lqr import linearise, lqr_gains
from .policy import PlannerExpert
from .recovery import RecoveryConfig
from .reference import Reference, executable_reference, splice, time_scaled

__all__ = [
    "ExpertConfig",
    "PlannerExpert",
    "Reference",
    "RecoveryConfig",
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
