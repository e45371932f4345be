"""The stage after the coarse path: tunnels, the OCP, exact verification, recovery, refinement.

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

Units: metres, seconds, radians.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .geometry import ObstacleMap, verify_trajectory
from .kinematics import bound_violation
from .optim import (
    SOLVERS,
    OcpSolution,
    OcpWeights,
    SolverSettings,
    box_constraints,
    euler_defects,
    solve_tunnel_ocp,
    tunnel_problem,
)
from .tunnels import TunnelConfig, TunnelSet, build_tunnels
from .datatypes import PlanStatus, Scenario, Trajectory, Tunnel
from .vehicle import VehicleParams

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
    "TUNNEL_SOLVER",
    "attempt_max_iter",
    "attempt_settings",
]

FORM_CHOICES = ("mixed", "discs", "footprint")
# The stage's NLP solver settings: fatrop from Traj_P, a warm start (small initial barrier),
# stopped at a KKT error of 1e-4 with constraints (dynamics, boxes) met to 1e-6. Measured on
# the public cases against SolverSettings(): 10-25 % fewer iterations, t_f within 0.1 %, the
# same solves converged and verified. At most 100 iterations: converged first solves took
# 16-60 on the TPCAP cases; the solves that fail run into fatrop's restoration phase, which
# counts against max_iter and had taken up to 1.8 s with 500 (fatrop cannot be stopped by
# the clock, so max_iter is what bounds a solve in time). Denser attempts get more
# (attempt_max_iter).
TUNNEL_SOLVER = SolverSettings(max_iter=100, tol=1e-4, mu_init=1e-2, constr_viol_tol=1e-6)
RECOVERY_STEPS = ("consecutive", "margin", "denser", "footprint", "more_discs")


# ---------------------------------------------------------------------------------- config
@dataclass(frozen=True)
class OptimiserConfig:
    """Everything the optimisation stage can be told.

    ``form``: "footprint" (default: the exact car rectangle in a box at every node), "mixed"
    (the paper's discs at every node where they fit with ``tunnel.fit_margin`` to spare, the
    exact footprint where not) or "discs" (the paper's pure form; a node the discs cannot fit
    gives TUNNEL_FAILED). Measured on the 135 public cases, "footprint" and "mixed" both
    succeed wherever the coarse stage does; "footprint" has the lower t_f in most cases (the
    disc cover bulges 0.55 m past the sides) at the same cost, hence the default.
    ``n_fe``: finite elements N_fe (60). ``weights``: w1, w2 of cost (4). ``solver``: the NLP
    solver and its limits (default :data:`TUNNEL_SOLVER`); ``fallback_solver``: tried when it does not converge (None, the
    default: on the public cases ipopt never rescued a failed fatrop solve and cost up to its
    time limit each time).
    ``verify_step`` (m): travel between samples of the exact check; ``verify_margin`` (m): the
    clearance the check demands. ``recovery``: the ladder of fixes tried, in order, when a
    candidate fails (see the module docstring); ``recovery_margin`` (m) is the dilation added by
    "margin". ``steering_dwells``: let Traj_P wait for the steering where it stands still (see
    :func:`with_steering_dwells`). ``refine_modes``: how each refinement step makes its
    reference from the last solution, tried in order until one improves t_f: "retime" (its
    path with the minimum time course, :func:`steering_aware_retime`) or "regrow" (the
    solution itself). ``time_budget`` (s): the stage's own limit (with the caller's
    ``deadline``, the earlier counts). ``refine``: item 7 on/off, at most ``refine_iters``
    steps, stopping when t_f improves by less than ``refine_tol`` (relative); no refinement
    solve starts once the refinement has run ``refine_time`` seconds (None: no such limit;
    measured on the public cases its median is 0.3 s and the 1 s limit binds on a handful
    of cases, whose t_f it leaves at the best verified so far). ``refine_mu_init``: the
    initial barrier parameter of the "regrow" solves, whose guess is an optimum already (None:
    the solver's own; measured: 12 instead of 14 iterations, the same t_f).
    ``repair_rounds``: when the exact check finds the car cutting across an obstacle between
    two nodes, the elements around each collision get the midpoint constraint (the pose
    halfway through the element in the boxes of both its nodes; see
    :func:`planners.optim.box_constraints`) and the OCP is solved again on the same tunnels,
    at most this many times, before the recovery ladder takes over.
    """

    tunnel: TunnelConfig = field(default_factory=TunnelConfig)
    form: str = "footprint"
    n_fe: int = 60
    weights: OcpWeights = field(default_factory=OcpWeights)
    solver: SolverSettings = field(default_factory=lambda: TUNNEL_SOLVER)
    fallback_solver: str | None = None
    verify_step: float = 0.02
    verify_margin: float = 0.0
    recovery: tuple[str, ...] = ("margin", "denser", "consecutive", "denser", "footprint")
    recovery_margin: float = 0.05
    refine: bool = True
    refine_iters: int = 4
    refine_tol: float = 0.01
    refine_modes: tuple[str, ...] = ("retime", "regrow")
    refine_time: float | None = 1.0
    refine_mu_init: float | None = 1e-3
    steering_dwells: bool = True
    time_budget: float | None = 10.0
    repair_rounds: int = 3

    def __post_init__(self) -> None:
        if not isinstance(self.tunnel, TunnelConfig):
            raise ValueError(f"OptimiserConfig.tunnel must be a TunnelConfig, got {self.tunnel!r}")
        if not isinstance(self.weights, OcpWeights):
            raise ValueError(f"OptimiserConfig.weights must be OcpWeights, got {self.weights!r}")
        if not isinstance(self.solver, SolverSettings):
            raise ValueError(f"OptimiserConfig.solver must be SolverSettings, got {self.solver!r}")
        if self.form not in FORM_CHOICES:
            raise ValueError(
                f"OptimiserConfig.form must be one of {FORM_CHOICES}, got {self.form!r}"
            )
        if not (isinstance(self.n_fe, (int, np.integer)) and self.n_fe >= 2):
            raise ValueError(f"OptimiserConfig.n_fe must be an integer >= 2, got {self.n_fe!r}")
        if self.fallback_solver is not None and self.fallback_solver not in SOLVERS:
            raise ValueError(
                f"OptimiserConfig.fallback_solver must be one of {SOLVERS} or None, got {self.fallback_solver!r}"
            )
        if self.refine_mu_init is not None and not (
            isinstance(self.refine_mu_init, (int, float)) and self.refine_mu_init > 0
        ):
            raise ValueError(
                f"OptimiserConfig.refine_mu_init must be positive or None, got {self.refine_mu_init!r}"
            )
        if self.refine_time is not None and not (
            isinstance(self.refine_time, (int, float)) and self.refine_time > 0
        ):
            raise ValueError(
                f"OptimiserConfig.refine_time must be positive seconds or None, got {self.refine_time!r}"
            )
        for name in ("verify_step", "refine_tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"OptimiserConfig.{name} must be positive, got {v!r}")
        for name in ("verify_margin", "recovery_margin"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"OptimiserConfig.{name} must be >= 0, got {v!r}")
        rec = tuple(self.recovery)
        for r in rec:
            if r not in RECOVERY_STEPS:
                raise ValueError(
                    f"OptimiserConfig.recovery entries must be among {RECOVERY_STEPS}, got {r!r}"
                )
        object.__setattr__(self, "recovery", rec)
        modes = tuple(self.refine_modes)
        if not modes or any(m not in ("retime", "regrow") for m in modes):
            raise ValueError(
                f"OptimiserConfig.refine_modes must be a non-empty subset of ('retime', 'regrow'), got {self.refine_modes!r}"
            )
        object.__setattr__(self, "refine_modes", modes)
        if self.time_budget is not None and not (
            isinstance(self.time_budget, (int, float)) and self.time_budget > 0
        ):
            raise ValueError(
                f"OptimiserConfig.time_budget must be positive seconds or None, got {self.time_budget!r}"
            )
        for name in ("refine_iters", "repair_rounds"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 0):
                raise ValueError(f"OptimiserConfig.{name} must be an integer >= 0, got {v!r}")

    @classmethod
    def paper(cls, **changes) -> OptimiserConfig:
        """The paper's pure form: two discs everywhere, Table I, no refinement, no footprint."""
        base = cls(
            form="discs", refine=False, recovery=("consecutive", "margin", "denser", "denser")
        )
        return replace(base, **changes)

    def with_(self, **changes) -> OptimiserConfig:
        return replace(self, **changes)


# ---------------------------------------------------------------------------------- outcome
@dataclass(frozen=True, eq=False)
class OptimiseOutcome:
    """Result of :func:`optimise` (data, never an exception for a planning failure).

    ``status``: OK with a verified ``trajectory``; TUNNEL_FAILED, OCP_FAILED, UNSAFE_AFTER_VERIFY
    or TIMEOUT otherwise, with ``failed_stage`` ("tunnel", "ocp", "verify"). ``tunnels``: the
    tunnels of the returned (or last tried) solution, ``tunnel_set`` their details. ``times``
    (s): "tunnel", "ocp", "verify" summed over every attempt including refinement, "refine"
    the wall time of the refinement loop, "optimise" the whole call, "solver_build" the part of
    "ocp" spent building solvers of sizes not seen before in this process (a one-time cost; see
    :func:`prepare_solvers`). ``info``: see :func:`optimise`.
    """

    status: PlanStatus
    trajectory: Trajectory | None
    tunnels: tuple[Tunnel, ...] = ()
    tunnel_set: TunnelSet | None = None
    failed_stage: str | None = None
    message: str = ""
    times: Mapping[str, float] = field(default_factory=dict)
    info: Mapping[str, Any] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.status is PlanStatus.OK

    @property
    def tf(self) -> float | None:
        return None if self.trajectory is None else self.trajectory.duration


# ------------------------------------------------------------------------------ TPCAP cost
def tpcap_cost(traj: Trajectory) -> float:
    """TPCAP's score: ``100 tf + 10 int(a^2 + (v omega)^2) dt + 10 int phi^2 dt + 5 gear changes``.

    The integrals use the element-wise constant controls of explicit Euler and the states at
    the left node of each element (the rectangle rule of the discretisation).
    """
    dt = np.diff(traj.t)
    a = traj.a[:-1]
    om = traj.omega[:-1]
    v = traj.v[:-1]
    phi = traj.phi[:-1]
    return float(
        100.0 * traj.duration
        + 10.0 * np.sum((a**2 + (v * om) ** 2) * dt)
        + 10.0 * np.sum(phi**2 * dt)
        + 5.0 * traj.gear_changes()
    )


# ------------------------------------------------------------------------------ attempts
@dataclass(frozen=True)
class _Attempt:
    form: str
    n_discs: int
    margin: float
    consecutive: bool
    n_fe: int
    n_boxes: int
    solver: str

    def as_dict(self) -> dict:
        return {
            "form": self.form,
            "n_discs": self.n_discs,
            "margin": self.margin,
            "consecutive": self.consecutive,
            "n_fe": self.n_fe,
            "n_boxes": self.n_boxes,
            "solver": self.solver,
        }


def _first_attempt(config: OptimiserConfig) -> _Attempt:
    return _Attempt(
        config.form,
        config.tunnel.n_discs,
        config.tunnel.margin,
        False,
        config.n_fe,
        config.tunnel.n_boxes,
        config.solver.name,
    )


# which recovery steps can help against which failure
_HELPS = {
    PlanStatus.UNSAFE_AFTER_VERIFY: {"consecutive", "margin", "denser", "footprint", "more_discs"},
    PlanStatus.OCP_FAILED: {"denser", "footprint"},
    PlanStatus.TUNNEL_FAILED: {"footprint", "more_discs"},
}


def _recover(
    a: _Attempt, failure: PlanStatus, steps: list[str], config: OptimiserConfig
) -> _Attempt | None:
    """The next attempt after ``failure``: apply the first remaining step that can help.

    ``steps`` (the remaining ladder) is consumed in place. Returns None when nothing is left.
    """
    helps = _HELPS.get(failure, set())
    while steps:
        step = steps.pop(0)
        if step not in helps:
            continue
        if step == "consecutive" and not a.consecutive:
            return replace(a, consecutive=True)
        if step == "margin":
            return replace(a, margin=a.margin + config.recovery_margin)
        if step == "denser":  # twice the elements and, the paper's N_R = N_fe, twice the boxes
            return replace(a, n_fe=2 * a.n_fe, n_boxes=2 * (a.n_boxes - 1) + 1)
        if step == "footprint" and a.form != "footprint":
            return replace(a, form="footprint")
        if step == "more_discs" and a.form != "footprint":
            return replace(a, n_discs=a.n_discs + 1)
    return None


@dataclass
class _Clock:
    """The stage's deadline, its time accounts, and how long a solver iteration takes here.

    fatrop cannot be stopped from CasADi (no time limit, no iteration callback), so an OCP solve
    is only started when even ``max_iter`` iterations would end before the deadline, at the
    speed measured so far in this call (``rate``: seconds per iteration, finite element and
    stage width — 6 states, 2 controls and the stage's path rows, so that a solve with the
    repair's midpoint rows does not make a plain one look slower — from a conservative prior
    until the first solve has been timed).
    """

    deadline: float | None
    times: dict = field(default_factory=lambda: {"tunnel": 0.0, "ocp": 0.0, "verify": 0.0})
    rate: float = 1.25e-6
    timed: bool = False

    def left(self) -> float:
        return math.inf if self.deadline is None else self.deadline - time.perf_counter()

    def add(self, key: str, dt: float) -> None:
        self.times[key] = self.times.get(key, 0.0) + dt

    @staticmethod
    def width(rows: int) -> int:
        return 8 + int(rows)

    def worst_solve(self, n_fe: int, max_iter: int, rows: int = 8) -> float:
        return 1.5 * self.rate * n_fe * self.width(rows) * max_iter

    def learn(self, sol: OcpSolution | None, n_fe: int, max_iter: int | None = None) -> None:
        """Update ``rate`` from a timed solve. A solve that did not converge may have spent
        iterations in fatrop's restoration phase, which its iteration count leaves out but
        ``max_iter`` bounds: it is counted as ``max_iter`` iterations."""
        if sol is None or sol.iterations <= 0 or sol.solve_time <= 0:
            return
        iters = sol.iterations
        if not sol.success and max_iter is not None:
            iters = max(iters, int(max_iter))
        rows = int(sol.extra.get("n_rows", 8)) + int(sol.extra.get("n_mid_rows", 0))
        r = sol.solve_time / (iters * n_fe * self.width(rows))
        self.rate = r if not self.timed else max(r, 0.5 * (self.rate + r))
        self.timed = True


@dataclass(frozen=True)
class _Candidate:
    status: PlanStatus
    stage: str | None
    trajectory: Trajectory | None
    tunnel_set: TunnelSet | None
    solution: OcpSolution | None
    report: Any
    message: str
    attempt: _Attempt
    solves: tuple = ()  # every OcpSolution computed for this candidate (repairs included)
    repaired: int = 0  # elements given the midpoint constraint


def attempt_max_iter(max_iter: int, n_fe: int, base_n_fe: int) -> int:
    """The iteration limit of a solve on ``n_fe`` elements when ``max_iter`` is that of
    ``base_n_fe``: scaled by ``sqrt(n_fe / base_n_fe)`` for denser grids (a "denser" recovery
    needs more iterations: on TPCAP Case7 with the tpcap preset, 126 at N_fe = 240), never
    below ``max_iter``."""
    if n_fe <= base_n_fe:
        return int(max_iter)
    return int(math.ceil(max_iter * math.sqrt(n_fe / base_n_fe)))


def attempt_settings(config: OptimiserConfig, n_fe: int, solver: str | None = None):
    """The solver settings of an attempt on ``n_fe`` elements with NLP solver ``solver``
    (default ``config.solver.name``): the configured ones with :func:`attempt_max_iter`."""
    s = config.solver
    name = s.name if solver is None else solver
    mi = attempt_max_iter(s.max_iter, n_fe, config.n_fe)
    return s if (name == s.name and mi == s.max_iter) else replace(s, name=name, max_iter=mi)


def solve_on_tunnels(
    scenario: Scenario,
    reference: Trajectory,
    guess: Trajectory,
    vehicle: VehicleParams,
    omap: ObstacleMap,
    config: OptimiserConfig,
    form: str | None = None,
    n_discs: int | None = None,
    margin: float | None = None,
    consecutive: bool = False,
    n_fe: int | None = None,
    solver: str | None = None,
    time_limit: float | None = None,
    n_boxes: int | None = None,
    midpoints: bool | np.ndarray = False,
    tunnel_set: TunnelSet | None = None,
) -> tuple[TunnelSet, OcpSolution | None, float, float]:
    """One tunnel build around ``reference`` and one OCP solve from ``guess`` (no verification).

    The building block of :func:`optimise`, public for experiments (e.g. Fig. 12's sweep over
    N_R). ``midpoints``: also hold the pose halfway through every element in the boxes of both
    its nodes (see :func:`planners.optim.box_constraints`). ``tunnel_set``: reuse these tunnels
    instead of growing new ones around ``reference``. Returns ``(tunnel set, solution or None
    when the tunnels are unusable, tunnel time, OCP wall time)``.
    """
    form = config.form if form is None else form
    tcfg = replace(
        config.tunnel,
        n_discs=config.tunnel.n_discs if n_discs is None else n_discs,
        margin=config.tunnel.margin if margin is None else margin,
        n_boxes=config.tunnel.n_boxes if n_boxes is None else n_boxes,
    )
    t0 = time.perf_counter()
    ts = (
        build_tunnels(reference, omap, vehicle, tcfg, form=form)
        if tunnel_set is None
        else tunnel_set
    )
    t_tun = time.perf_counter() - t0
    if not ts.ok:
        return ts, None, t_tun, 0.0
    n = config.n_fe if n_fe is None else n_fe
    bc = box_constraints(
        ts.tunnels, n, active=ts.active, consecutive=consecutive, midpoints=midpoints
    )
    settings = config.solver if solver is None else replace(config.solver, name=solver)
    t1 = time.perf_counter()
    sol = solve_tunnel_ocp(
        guess, scenario.start, scenario.goal, bc, vehicle, config.weights, settings, time_limit
    )
    return ts, sol, t_tun, time.perf_counter() - t1


def _try(
    scenario: Scenario,
    reference: Trajectory,
    guess: Trajectory,
    vehicle: VehicleParams,
    omap: ObstacleMap,
    config: OptimiserConfig,
    attempt: _Attempt,
    clock: _Clock,
    verify: bool = True,
) -> _Candidate:
    """Tunnels around ``reference``, the OCP from ``guess``, the exact check, and the local
    repair of between-node collisions (``config.repair_rounds``)."""
    settings = attempt_settings(config, attempt.n_fe, attempt.solver)
    if settings != config.solver:
        config = config.with_(solver=settings)

    def timed_out(what: str) -> _Candidate:
        return _Candidate(PlanStatus.TIMEOUT, what, None, None, None, None, "deadline", attempt)

    def solve_limit() -> float | None:
        left = clock.left()
        limit = settings.time_limit
        return left if limit is None else min(limit, left) if math.isfinite(left) else limit

    if clock.left() <= 0 or (
        settings.name == "fatrop"
        and clock.left()
        < clock.worst_solve(attempt.n_fe, settings.max_iter, 16 if attempt.consecutive else 8)
    ):
        return timed_out("tunnel")
    kw = dict(
        form=attempt.form,
        n_discs=attempt.n_discs,
        margin=attempt.margin,
        consecutive=attempt.consecutive,
        n_fe=attempt.n_fe,
        solver=attempt.solver,
        n_boxes=attempt.n_boxes,
    )
    ts, sol, t_tun, t_ocp = solve_on_tunnels(
        scenario, reference, guess, vehicle, omap, config, time_limit=solve_limit(), **kw
    )
    clock.add("tunnel", t_tun)
    clock.add("ocp", t_ocp)
    clock.learn(sol, attempt.n_fe, settings.max_iter)
    if sol is None:
        bad = np.nonzero(~ts.core_ok)[0]
        msg = (
            f"{ts.form} tunnel: the core of {len(bad)} box(es) misses the required clearance "
            f"(nodes {bad[:8].tolist()}{'...' if len(bad) > 8 else ''})"
        )
        return _Candidate(PlanStatus.TUNNEL_FAILED, "tunnel", None, ts, None, None, msg, attempt)
    solves = [sol]
    if not sol.success:
        return _Candidate(
            sol.status, "ocp", sol.trajectory, ts, sol, None, sol.message, attempt, tuple(solves)
        )
    c = _Candidate(PlanStatus.OK, None, sol.trajectory, ts, sol, None, "", attempt, tuple(solves))
    if not verify:
        return c
    c = _verify(c, vehicle, omap, config, clock)
    mask = np.zeros(attempt.n_fe, bool)
    for _ in range(config.repair_rounds):
        if c.status is not PlanStatus.UNSAFE_AFTER_VERIFY:
            break
        bad = _colliding_elements(c.trajectory, omap, vehicle, config.verify_step)
        grown = mask.copy()
        for k in bad:
            grown[max(0, k - 1) : k + 2] = True
        if np.array_equal(grown, mask) or clock.left() < clock.worst_solve(
            attempt.n_fe, settings.max_iter, rows=24 if not attempt.consecutive else 32
        ):
            break
        mask = grown
        _, sol2, _, t2 = solve_on_tunnels(
            scenario,
            reference,
            guess,
            vehicle,
            omap,
            config,
            time_limit=solve_limit(),
            midpoints=mask,
            tunnel_set=ts,
            **kw,
        )
        clock.add("ocp", t2)
        clock.learn(sol2, attempt.n_fe, settings.max_iter)
        solves.append(sol2)
        if sol2 is None or not sol2.success:
            break  # keep the unsafe candidate: the ladder decides what comes next
        c = _Candidate(
            PlanStatus.OK,
            None,
            sol2.trajectory,
            ts,
            sol2,
            None,
            "",
            attempt,
            tuple(solves),
            int(mask.sum()),
        )
        c = _verify(c, vehicle, omap, config, clock)
    return replace(c, solves=tuple(solves))


def _colliding_elements(
    traj: Trajectory, omap: ObstacleMap, vehicle: VehicleParams, step: float
) -> np.ndarray:
    """The finite elements (indices) in which the exact check finds the car in an obstacle."""
    reach = float(np.hypot(vehicle.wheelbase + vehicle.front_hang, vehicle.width / 2.0))
    reach = max(reach, float(np.hypot(vehicle.rear_hang, vehicle.width / 2.0)))
    times, poses = traj.densified_poses(step, reach)
    _, hit = omap.rects_clearance_and_collide(poses, np.array(vehicle.body_box()))
    n = len(traj) - 1
    k = np.searchsorted(traj.t, times[hit], side="right") - 1
    return np.unique(np.clip(k, 0, n - 1))


def _verify(
    c: _Candidate, vehicle: VehicleParams, omap: ObstacleMap, config: OptimiserConfig, clock: _Clock
) -> _Candidate:
    """The exact check of a solved candidate: OK stays OK only if it passes."""
    t0 = time.perf_counter()
    rep = verify_trajectory(
        c.trajectory, omap, vehicle, max_step=config.verify_step, margin=config.verify_margin
    )
    clock.add("verify", time.perf_counter() - t0)
    if not rep.ok:
        msg = f"exact check failed: min clearance {rep.min_clearance:.4f} m at t = {rep.worst_time:.3f} s"
        return replace(
            c, status=PlanStatus.UNSAFE_AFTER_VERIFY, stage="verify", report=rep, message=msg
        )
    return replace(c, report=rep)


# ------------------------------------------------------------------------ start dwell
def with_start_dwell(traj: Trajectory, n_fe: int) -> Trajectory:
    """Traj_P delayed by one element: the car waits at the start for ``t~_f / (N_fe - 1)``.

    With the car at rest and ``a(0) = 0``, explicit Euler pins the state at node 1 to the
    start (``u_0`` is fixed by eq. (3)), so the optimum cannot move during the first element.
    Delaying the reference by exactly one element of the new horizon makes the boxes and the
    initial guess agree with that: node k of the OCP meets Traj_P's node k - 1.
    """
    if n_fe < 2:
        raise ValueError(f"n_fe must be >= 2, got {n_fe!r}")
    delta = traj.duration / (n_fe - 1)
    t = np.concatenate([[traj.t[0]], traj.t + delta])
    states = np.concatenate([traj.states[:1], traj.states])
    controls = np.concatenate([traj.controls[:1], traj.controls])
    states[0, 3] = 0.0
    controls[0] = 0.0
    return Trajectory(t, states, controls)


def with_steering_dwells(
    traj: Trajectory, phi_start: float, phi_goal: float, vehicle: VehicleParams
) -> Trajectory:
    """Traj_P with the car waiting for its steering wherever it stands still.

    The minimum-time course treats the steering angle as free to jump, but |omega| <= Omega_max:
    at the start (phi(0) is fixed by eq. (3)), at every stop between gears and at the goal, a
    change of phi by dphi takes dphi / Omega_max. This inserts those waits (pose held, v = 0,
    phi ramped at Omega_max), so that the reference's timing — which decides the box of every
    OCP node — leaves the optimum the time it needs. Where nothing changes it returns ``traj``.
    """
    t = np.asarray(traj.t, float)
    st = traj.states
    w = vehicle.omega_max
    n = len(t)
    # stops: the ends and interior samples at rest (the time course stops at every gear change)
    stop = np.nonzero(np.abs(st[:, 3]) < 1e-9)[0]
    inserts = []  # (sample index, phi before, phi after)
    for k in stop:
        if k == 0:
            before, after = phi_start, st[0, 4]
        elif k == n - 1:
            before, after = st[k - 1, 4] if n > 1 else st[k, 4], phi_goal
        else:
            before, after = st[k - 1, 4], st[k, 4]
        if abs(after - before) > 1e-9:
            inserts.append((int(k), float(before), float(after)))
    if not inserts:
        return traj
    ts, ss, us = [], [], []
    shift = 0.0
    last = 0
    for k, before, after in inserts:
        # samples before the stop, shifted
        ts.append(t[last:k] + shift)
        ss.append(st[last:k])
        us.append(traj.controls[last:k])
        dur = abs(after - before) / w
        ramp_t = np.array([t[k] + shift, t[k] + shift + dur])
        pose = np.repeat(st[k : k + 1], 2, axis=0)
        pose[:, 3] = 0.0
        pose[:, 4] = [before, after]
        ctrl = np.array([[0.0, np.sign(after - before) * w], traj.controls[k]])
        ts.append(ramp_t)
        ss.append(pose)
        us.append(ctrl)
        shift += dur
        last = k + 1
    ts.append(t[last:] + shift)
    ss.append(st[last:])
    us.append(traj.controls[last:])
    t_new = np.concatenate(ts)
    s_new = np.concatenate(ss)
    u_new = np.concatenate(us)
    # the final insert ends at the goal with phi_goal; the terminal control is the goal's
    if inserts[-1][0] == n - 1:
        u_new[-1] = traj.controls[-1]
    keep = np.concatenate([[True], np.diff(t_new) > 1e-12])
    return Trajectory(t_new[keep], s_new[keep], u_new[keep])


def prepare_solvers(
    config: OptimiserConfig | None = None, max_denser: int = 2, compile: bool = False
) -> float:
    """Build (and cache) the OCP solvers the stage may need, before timing anything.

    Solvers are cached per (N_fe, rows per node, midpoint rows, settings); the first use of a
    size pays its build (about 0.5 s at N_fe = 60, several seconds at 240). This builds the
    sizes of the first attempt and of up to ``max_denser`` "denser" recoveries, for the row
    counts of each form (2 discs or 4 pruned corners: 8 rows; "consecutive" doubles them) and,
    at the first two sizes, those of the local repair (8 node rows with 16 midpoint rows:
    the boxes of both ends of an element). ``compile``: also compile the NLP functions of the
    sizes that lack a library in the on-disk cache (:mod:`planners.optim.codegen`; tens of
    seconds each, once per machine; without a C compiler the solvers stay uncompiled).
    Returns the seconds spent.
    """
    from .optim.tunnel_ocp import row_problem

    config = OptimiserConfig() if config is None else config
    t0 = time.perf_counter()
    names = {config.solver.name} | ({config.fallback_solver} if config.fallback_solver else set())
    n_slot = {config.tunnel.n_discs, 4, 2 * config.tunnel.n_discs, 8}
    for d in range(max_denser + 1):
        n = config.n_fe * 2**d
        for name in names:
            settings = attempt_settings(config, n, name)
            probs = [tunnel_problem(n, s, settings)[0] for s in sorted(n_slot)]
            if d < 2:
                probs.append(row_problem(n, 8, settings, ends_free=True, n_mid=16)[0])
            if d < 2 and config.refine and config.refine_mu_init is not None:
                warm = attempt_settings(_refine_config(config, "regrow"), n, name)
                probs.append(tunnel_problem(n, 2, warm)[0])
                probs.append(row_problem(n, 8, warm, ends_free=True, n_mid=16)[0])
            if compile:
                for prob in probs:
                    prob.use_compiled(compile=True)
    return time.perf_counter() - t0


def steering_aware_retime(traj: Trajectory, vehicle: VehicleParams) -> Trajectory:
    """The minimum-time course along ``traj``'s path with the steering rate respected.

    Same samples of (x, y, theta, phi) and the same gears; a new timing: bang-bang in ``a``
    (``|a| <= a_max``, ``|v| <= v_max``, at rest at the ends and at every gear change) with the
    interval from sample k to k+1 crossed in at least ``|phi_{k+1} - phi_k| / Omega_max``.
    Used by the refinement: the OCP's nodes are evenly spaced in time, so the reference's
    timing decides how many nodes each part of the path gets; re-timing the optimised path
    this way gives slow, tightly steered parts more nodes and open parts fewer.
    """
    st = traj.states
    ds = np.hypot(np.diff(st[:, 0]), np.diff(st[:, 1]))
    n = len(ds)
    gear = np.sign(st[:-1, 3] + st[1:, 3])
    for k in range(n - 1, -1, -1):  # an interval at rest takes the gear of the next one
        if gear[k] == 0:
            gear[k] = gear[k + 1] if k + 1 < n else 1.0
    t_steer = np.abs(np.diff(st[:, 4])) / vehicle.omega_max
    with np.errstate(divide="ignore", invalid="ignore"):
        v_int = np.minimum(np.where(t_steer > 0, ds / t_steer, np.inf), vehicle.v_max)
    vn = np.full(n + 1, vehicle.v_max)
    vn[:-1] = np.minimum(vn[:-1], v_int)
    vn[1:] = np.minimum(vn[1:], v_int)
    cusp = np.nonzero(gear[1:] != gear[:-1])[0] + 1
    vn[[0, -1]] = 0.0
    vn[cusp] = 0.0
    a2 = 2.0 * vehicle.a_max
    for k in range(n):  # forward and backward passes: v^2 changes by at most 2 a_max ds
        vn[k + 1] = min(vn[k + 1], math.sqrt(vn[k] ** 2 + a2 * ds[k]))
    for k in range(n - 1, -1, -1):
        vn[k] = min(vn[k], math.sqrt(vn[k + 1] ** 2 + a2 * ds[k]))
    vsum = vn[:-1] + vn[1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        dt = np.where(vsum > 1e-12, 2.0 * ds / vsum, 2.0 * np.sqrt(ds / vehicle.a_max))
    dt = np.maximum(dt, t_steer)
    keep = np.concatenate([[True], dt > 1e-12])
    t = np.concatenate([[0.0], np.cumsum(dt)])[keep]
    states = st.copy()
    states[:, 3] = vn * np.concatenate([gear[:1], gear])
    states = states[keep]
    dtk = np.diff(t)
    a = np.clip(np.diff(states[:, 3]) / dtk, -vehicle.a_max, vehicle.a_max)
    om = np.clip(np.diff(states[:, 4]) / dtk, -vehicle.omega_max, vehicle.omega_max)
    controls = np.column_stack(
        [np.append(a, traj.controls[-1, 0]), np.append(om, traj.controls[-1, 1])]
    )
    return Trajectory(t, states, controls)


# --------------------------------------------------------------------------------- optimise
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
    recorded. ``omap`` defaults to ``ObstacleMap(scenario)``. ``deadline`` is an absolute
    ``time.perf_counter()`` value; past it the stage returns TIMEOUT (or, during refinement, the
    best verified trajectory so far).

    ``info`` holds: ``form`` (discs/mixed/footprint actually used), ``n_discs``,
    ``n_footprint_nodes``, ``solver``, ``solver_status``, ``iterations`` (final solve),
    ``iterations_total``, ``ocp_time_first`` (s, the first solve), ``solve_times`` (s, wall),
    ``solve_cpu_times`` (s, CPU), ``solve_iterations`` and ``solve_n_fe`` (one entry per OCP solve in call order: first
    attempt, repairs, recoveries, refinement), ``n_solves``, ``compiled`` (whether the final
    solve ran compiled NLP functions), ``tf``, ``tf_before_refine``,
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
    omap = ObstacleMap(scenario) if omap is None else omap
    if config.time_budget is not None:
        own = t_start + config.time_budget
        deadline = own if deadline is None else min(deadline, own)
    clock = _Clock(deadline)
    attempts_log: list[dict] = []
    iters_total = 0
    ocp_first = None
    build_total = 0.0
    solve_log: list[tuple[float, int, int, float]] = []  # (wall s, iterations, N_fe, CPU s)

    def log(c: _Candidate) -> None:
        nonlocal iters_total, ocp_first, build_total
        d = c.attempt.as_dict()
        d.update(status=c.status.value, message=c.message)
        for sol in c.solves:
            if sol is None:
                continue
            iters_total += max(sol.iterations, 0)
            build_total += sol.build_time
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
        )

    # ------------------------------------------------------------------ refinement (item 7)
    tf_hist = [best.trajectory.duration]
    t_ref = time.perf_counter()
    n_ref = 0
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
    )


def _refine_config(config: OptimiserConfig, mode: str) -> OptimiserConfig:
    """The configuration of a refinement solve: "regrow" starts from an optimum, so its barrier
    starts at ``refine_mu_init``."""
    if mode != "regrow" or config.refine_mu_init is None:
        return config
    return config.with_(solver=replace(config.solver, mu_init=config.refine_mu_init))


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
