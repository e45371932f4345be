"""Settings and result of the optimisation stage: :class:`OptimiserConfig`,
:class:`OptimiseOutcome`, and the TPCAP score of a trajectory (:func:`tpcap_cost`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..datatypes import Outcome, PlanStatus, Trajectory, Tunnel
from ..optim import SOLVERS, OcpWeights, SolverSettings
from ..tunnels import TunnelConfig, TunnelSet
from ..validation import check_choice, check_int, check_number, check_type

__all__ = [
    "OptimiserConfig",
    "OptimiseOutcome",
    "tpcap_cost",
    "FORM_CHOICES",
    "RECOVERY_STEPS",
    "REFINE_MODES",
    "TUNNEL_SOLVER",
]

FORM_CHOICES = ("mixed", "discs", "footprint")
# The stage's NLP solver settings: fatrop from Traj_P, a warm start (small initial barrier),
# stopped at a KKT error of 1e-4 with constraints (dynamics, boxes) met to 1e-6, at most 100
# iterations (fatrop cannot be stopped by the clock, so max_iter is what bounds a solve in
# time); denser attempts get more (attempt_max_iter). See docs/notes/planners.md.
TUNNEL_SOLVER = SolverSettings(max_iter=100, tol=1e-4, mu_init=1e-2, constr_viol_tol=1e-6)
RECOVERY_STEPS = ("consecutive", "margin", "denser", "footprint", "more_discs")
REFINE_MODES = ("retime", "regrow")
_OWNER = "OptimiserConfig"


@dataclass(frozen=True)
class OptimiserConfig:
    """Everything the optimisation stage can be told.

    ``form``: "footprint" (default: the exact car rectangle in a box at every node), "mixed"
    (the paper's discs at every node where they fit with ``tunnel.fit_margin`` to spare, the
    exact footprint where not) or "discs" (the paper's pure form; a node the discs cannot fit
    gives TUNNEL_FAILED). "footprint" is the default because the disc cover bulges 0.55 m
    past the car's sides (see docs/notes/planners.md).
    ``n_fe``: finite elements N_fe (60). ``weights``: w1, w2 of cost (4). ``solver``: the NLP
    solver and its limits (default :data:`TUNNEL_SOLVER`); ``fallback_solver``: tried when it
    does not converge (None, the default: none).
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
    where it binds, t_f stays at the best verified so far — so t_f depends on the machine's
    speed there). ``refine_mu_init``: the initial barrier parameter of the "regrow" solves,
    whose guess is an optimum already (None: the solver's own).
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
        check_type(_OWNER, "tunnel", self.tunnel, TunnelConfig)
        check_type(_OWNER, "weights", self.weights, OcpWeights)
        check_type(_OWNER, "solver", self.solver, SolverSettings)
        check_choice(_OWNER, "form", self.form, FORM_CHOICES)
        check_int(_OWNER, "n_fe", self.n_fe, lo=2)
        check_choice(_OWNER, "fallback_solver", self.fallback_solver, (*SOLVERS, None))
        for name in ("refine_mu_init", "refine_time", "time_budget"):  # positive or None
            if getattr(self, name) is not None:
                check_number(_OWNER, name, getattr(self, name), lo=0, lo_open=True)
        for name in ("verify_step", "refine_tol"):
            check_number(_OWNER, name, getattr(self, name), lo=0, lo_open=True)
        for name in ("verify_margin", "recovery_margin"):
            check_number(_OWNER, name, getattr(self, name), lo=0)
        rec = tuple(self.recovery)
        for r in rec:
            check_choice(_OWNER, "recovery", r, RECOVERY_STEPS)
        object.__setattr__(self, "recovery", rec)
        modes = tuple(self.refine_modes)
        if not modes:
            raise ValueError(f"{_OWNER}.refine_modes must not be empty")
        for m in modes:
            check_choice(_OWNER, "refine_modes", m, REFINE_MODES)
        object.__setattr__(self, "refine_modes", modes)
        for name in ("refine_iters", "repair_rounds"):
            check_int(_OWNER, name, getattr(self, name), lo=0)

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
class OptimiseOutcome(Outcome):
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
