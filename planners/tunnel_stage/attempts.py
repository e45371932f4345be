"""Attempts of the optimisation stage: one tunnel build + OCP solve + exact check + local repair
(:func:`solve_on_tunnels`, ``_try``), the recovery ladder between attempts (``_recover``), the
stage's clock, and the solver settings of an attempt."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .._numeric import unique
from ..datatypes import PlanStatus, Scenario, Trajectory
from ..geometry import ObstacleMap, verify_trajectory
from ..optim import OcpSolution, box_constraints, solve_tunnel_ocp
from ..tunnels import TunnelSet, build_tunnels
from ..vehicle import VehicleParams
from .config import OptimiserConfig

__all__ = ["solve_on_tunnels", "attempt_max_iter", "attempt_settings"]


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
    needs more iterations), never below ``max_iter``."""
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
    return unique(np.clip(k, 0, n - 1))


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


def _refine_config(config: OptimiserConfig, mode: str) -> OptimiserConfig:
    """The configuration of a refinement solve: "regrow" starts from an optimum, so its barrier
    starts at ``refine_mu_init``."""
    if mode != "regrow" or config.refine_mu_init is None:
        return config
    return config.with_(solver=replace(config.solver, mu_init=config.refine_mu_init))
