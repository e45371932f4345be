"""Settings and results of the OCP solvers: :class:`SolverSettings` (which NLP solver, its
limits), :class:`OcpWeights` (cost (4)) and :class:`OcpSolution` (the outcome of one solve)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from ..datatypes import Outcome, PlanStatus, Trajectory
from ..validation import check_choice, check_int, check_number

#: how the NLP functions are evaluated (see :mod:`planners.optim.codegen`)
CODEGEN_MODES = ("off", "cached", "compile")

__all__ = ["SOLVERS", "LINEAR_SOLVERS", "SolverSettings", "OcpWeights", "OcpSolution"]

SOLVERS = ("fatrop", "ipopt")
LINEAR_SOLVERS = ("mumps", "spral", "ma27", "ma57")


@dataclass(frozen=True)
class SolverSettings:
    """NLP solver choice and limits.

    ``name``: ``"fatrop"`` (structure-exploiting interior point, default: fastest here) or
    ``"ipopt"`` (with MUMPS). ``time_limit`` (s, wall clock): ipopt is stopped when it passes
    (an iteration callback) and reports TIMEOUT; fatrop cannot be interrupted from CasADi 3.8
    (no time option, no iteration callback) and is bounded by ``max_iter`` instead: a fatrop
    run that converged is kept even past the limit, one that failed past it is a TIMEOUT.
    ``codegen``: compiled NLP functions from the on-disk cache of :mod:`planners.optim.codegen`
    (faster solves): "cached" (default) loads a library compiled earlier for
    the same problem structure and otherwise uses CasADi's virtual machine; "compile" also
    compiles a missing library now (tens of seconds, once per machine and structure; see
    :func:`planners.tunnel_stage.prepare_solvers`); "off" never loads one. ``python -m planners
    prepare`` (:mod:`planners.prepare`) compiles the sizes a typical plan solves, once. The
    library serves every setting of one solver name (its code does not depend on the
    tolerances, limits or ``mu_init``, which are passed when it is loaded).
    ``jit``: CasADi's in-process JIT instead (compiles at every process start, no cache; off).
    ``tol``: the solver's convergence tolerance (on the scaled KKT error); ``constr_viol_tol``:
    the largest constraint violation (dynamics defects, rows; m, rad) it may stop at (None: the
    solver's default, 1e-4 for both). ``mu_init``: the initial barrier parameter (None: the
    solver's default, 0.1); a small one suits a good initial guess.
    """

    name: str = "fatrop"
    max_iter: int = 500
    tol: float = 1e-6
    time_limit: float | None = 2.0
    verbose: bool = False
    linear_solver: str = "mumps"
    mu_init: float | None = None
    jit: bool = False
    codegen: str = "cached"
    constr_viol_tol: float | None = None

    def __post_init__(self) -> None:
        own = "SolverSettings"
        check_choice(own, "name", self.name, SOLVERS)
        check_int(own, "max_iter", self.max_iter, lo=1)
        check_number(own, "tol", self.tol, lo=0, lo_open=True)
        for name in ("time_limit", "mu_init", "constr_viol_tol"):  # positive or None
            if getattr(self, name) is not None:
                check_number(own, name, getattr(self, name), lo=0, lo_open=True)
        check_choice(own, "linear_solver", self.linear_solver, LINEAR_SOLVERS)
        check_choice(own, "codegen", self.codegen, CODEGEN_MODES)

    def build_key(self) -> tuple:
        """What a built solver depends on (the time limit is applied per call; "cached" and
        "compile" share one instance, which :meth:`StageProblem.use_compiled` upgrades)."""
        return (
            self.codegen == "off",
            self.jit,
            self.name,
            int(self.max_iter),
            float(self.tol),
            self.verbose,
            self.linear_solver,
            self.mu_init,
            self.constr_viol_tol,
        )


@dataclass(frozen=True)
class OcpWeights:
    """Weights of cost (4): ``J = t_f + w1 * int a^2 dt + w2 * int omega^2 dt`` (Table I)."""

    w1: float = 0.1
    w2: float = 0.01

    def __post_init__(self) -> None:
        for name in ("w1", "w2"):
            check_number("OcpWeights", name, getattr(self, name), lo=0)


@dataclass(frozen=True, eq=False)
class OcpSolution(Outcome):
    """Outcome of one OCP solve (data, never an exception).

    ``status``: OK (the solver converged), OCP_FAILED (it did not, or raised, or returned
    non-finite numbers) or TIMEOUT (past ``time_limit``). ``trajectory`` is the solver's last
    iterate when it is finite (even on failure, for diagnosis) or None.
    ``solve_time`` is the wall time of the solver call (s); ``build_time`` the time spent
    building the solver for this call (0 when a cached one was reused); ``extra["cpu_time"]``
    the CPU time of this process during the solver call (s; on a shared machine less
    sensitive to other load than the wall time).
    """

    status: PlanStatus
    trajectory: Trajectory | None
    solver: str
    return_status: str
    iterations: int
    solve_time: float
    build_time: float = 0.0
    objective: float | None = None
    message: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
