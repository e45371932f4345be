"""Solver preparation for the optimisation stage: build (and optionally compile) the OCP
solvers of every size an optimisation may need, before anything is timed."""

from __future__ import annotations

import time

from ..optim import tunnel_problem
from .attempts import _refine_config, attempt_settings
from .config import OptimiserConfig

__all__ = ["prepare_solvers"]


def prepare_solvers(
    config: OptimiserConfig | None = None, max_denser: int = 2, compile: bool = False
) -> float:
    """Build (and cache) the OCP solvers the stage may need, before timing anything.

    Solvers are cached per (N_fe, rows per node, midpoint rows, settings); the first use of a
    size pays its build (longer for larger N_fe). This builds the
    sizes of the first attempt and of up to ``max_denser`` "denser" recoveries, for the row
    counts of each form (2 discs or 4 pruned corners: 8 rows; "consecutive" doubles them) and,
    at the first two sizes, those of the local repair (8 node rows with 16 midpoint rows:
    the boxes of both ends of an element). ``compile``: also compile the NLP functions of the
    sizes that lack a library in the on-disk cache (:mod:`planners.optim.codegen`; tens of
    seconds each, once per machine; without a C compiler the solvers stay uncompiled).
    Returns the seconds spent.
    """
    from ..optim.tunnel_ocp import row_problem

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
