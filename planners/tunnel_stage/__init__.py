"""The optimisation stage after the coarse path: tunnels, the OCP, exact check, recovery, refinement.

``optimise`` takes the coarse trajectory Traj_P (the minimum-time course along the hybrid A*
path) and returns an optimised trajectory that has passed the exact check of
``planners.geometry.verify_trajectory`` (the car rectangle against every obstacle at samples no
more than 2 cm of travel apart, between the OCP nodes as well as at them) — or a failure status.
A candidate that fails the check is never returned as a success.

Pipeline (each step timed in ``OptimiseOutcome.times``)::

    Traj_P (+ steering waits, + a one-element start wait)
           ─► tunnels (Algorithm 1: the exact footprint by default; the paper's discs in
              the "discs" form, or where they fit in the "mixed" form)
           ─► OCP (5) with constraints (7) ─► verify ─┬─ ok ─► refine (item 7) ─► outcome
                                                      └─ unsafe / failed ─► recovery ladder

Recovery ladder (``OptimiserConfig.recovery``, walked in order and applied cumulatively): after
each failure the next remaining step that can help against that kind of failure is applied:

- ``"consecutive"`` (unsafe between nodes): both ends of every element in one box;
- ``"margin"`` (unsafe): every box keeps ``recovery_margin`` more clearance (dilation margin);
- ``"denser"`` (unsafe, OCP failed): twice the finite elements and twice the boxes. Explicit
  Euler holds the heading of a node over its whole element, which makes the car's corners lag
  the curved reference by about ``kappa v dt / 2`` rad times their reach; in tight footprint
  boxes that alone can make the OCP infeasible at N_fe = 60;
- ``"footprint"`` (OCP or tunnel failed): the exact-footprint form at every node;
- ``"more_discs"`` (tunnel failed, unsafe): one more disc (smaller radius: more nodes fit).

A step that turns an unsafe-but-solvable variant into an unsolvable one is undone before the
next step. An OCP that does not converge can first be retried with ``fallback_solver``.

Refinement (beyond the paper, item 7): the tunnels are re-grown around the optimised
trajectory — first re-timed by the steering-aware minimum-time course along its path, which
redistributes the evenly timed nodes along it, else as it is — and the OCP re-solved from it,
while t_f improves by more than ``refine_tol`` (relative). The best candidate is then verified
(walking back to earlier ones if it fails); the unrefined solution was verified already.

Rooms: ``config`` (OptimiserConfig, OptimiseOutcome, tpcap_cost), ``attempts`` (one attempt,
the recovery ladder, the clock), ``reference`` (dwells, re-timing), ``solvers``
(prepare_solvers) and ``stage`` (optimise). Every name stays importable from
``planners.tunnel_stage``.

Units: metres, seconds, radians.
"""

from .attempts import attempt_max_iter, attempt_settings, solve_on_tunnels
from .config import (
    FORM_CHOICES,
    RECOVERY_STEPS,
    REFINE_MODES,
    TUNNEL_SOLVER,
    OptimiseOutcome,
    OptimiserConfig,
    tpcap_cost,
)
from .reference import steering_aware_retime, with_start_dwell, with_steering_dwells
from .solvers import prepare_solvers
from .stage import optimise

__all__ = [
    "OptimiserConfig",
    "OptimiseOutcome",
    "optimise",
    "solve_on_tunnels",
    "tpcap_cost",
    "prepare_solvers",
    "with_start_dwell",
    "with_steering_dwells",
    "steering_aware_retime",
    "FORM_CHOICES",
    "RECOVERY_STEPS",
    "REFINE_MODES",
    "TUNNEL_SOLVER",
    "attempt_max_iter",
    "attempt_settings",
]
