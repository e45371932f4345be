"""The tunnel OCP against the full collision-avoidance OCP on the same cases and guesses.

The paper's claim (Section IV-B, Fig. 12): replacing collision avoidance against every obstacle
by within-tunnel constraints makes the OCP much faster and its size independent of the map,
at some cost in optimality. For each case both OCPs start from the same initial guess (Traj_P
with the start and steering waits the tunnel stage uses) at the same N_fe; the tunnel side also
reports its t_f after the refinement of item 7.

Per-case columns (:data:`COLUMNS`; seconds, metres):
``case, n_obstacles, tunnel_status, tunnel_form, tunnel_solve_first`` (first OCP solve),
``tunnel_tf_first`` (first verified t_f), ``tunnel_tf_refined``, ``tunnel_total`` (whole stage),
``full_status, full_tf, full_solve, full_build, full_iterations, full_pieces, full_verified``
(the exact check between nodes), ``solve_ratio`` (tunnel_solve_first / full_solve),
``gap_first``, ``gap_refined`` ((tunnel t_f - full t_f) / full t_f).

:func:`compare_case` is the per-case function (``experiments.compare_ocp`` and
``experiments.benchmark --compare full-ocp``), :func:`run` the loop over case files,
:func:`summarise` the Markdown table. Imports CasADi (the optimisers).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from .cases import load_case
from .coarse import hybrid_astar
from .coarse.time_course import time_course
from .datatypes import Scenario, Trajectory
from .geometry import ObstacleMap, obstacle_map, verify_trajectory
from .optim import SolverSettings
from .optim.full_ocp import FULL_OCP_SETTINGS, solve_full_ocp
from .tunnel_stage import (
    OptimiserConfig,
    optimise,
    prepare_solvers,
    with_start_dwell,
    with_steering_dwells,
)
from .vehicle import VehicleParams

__all__ = [
    "COLUMNS",
    "coarse_trajectory",
    "compare_case",
    "full_ocp_fields",
    "initial_guess",
    "summarise",
    "run",
]

COLUMNS = (
    "case",
    "n_obstacles",
    "tunnel_status",
    "tunnel_form",
    "tunnel_solve_first",
    "tunnel_tf_first",
    "tunnel_tf_refined",
    "tunnel_total",
    "full_status",
    "full_tf",
    "full_solve",
    "full_build",
    "full_iterations",
    "full_pieces",
    "full_verified",
    "solve_ratio",
    "gap_first",
    "gap_refined",
)


def initial_guess(
    scenario: Scenario, coarse: Trajectory, vehicle: VehicleParams, config: OptimiserConfig
):
    """The guess both OCPs start from: Traj_P with the stage's start and steering waits."""
    ref = coarse
    if config.steering_dwells:
        ref = with_steering_dwells(ref, scenario.start.phi, scenario.goal.phi, vehicle)
    if scenario.start.v == 0.0 and scenario.start.a == 0.0:
        ref = with_start_dwell(ref, config.n_fe)
    return ref


def full_ocp_fields(
    scenario: Scenario,
    guess: Trajectory,
    vehicle: VehicleParams,
    config: OptimiserConfig,
    omap: ObstacleMap,
    full_settings: SolverSettings | None = None,
    tunnel_solve_first: float | None = None,
    tunnel_tf_first: float | None = None,
    tunnel_tf_refined: float | None = None,
) -> dict[str, Any]:
    """The full OCP from ``guess`` (local frame) and its comparison with a tunnel result.

    Returns ``full_status, full_tf`` (None unless the solver converged), ``full_solve`` (s),
    ``full_build`` (s), ``full_iterations``, ``full_pieces`` (convex obstacle pieces),
    ``full_verified`` (the exact check between nodes; None without a trajectory),
    ``solve_ratio`` (``tunnel_solve_first / full_solve``) and ``gap_first`` / ``gap_refined``
    (``(tunnel t_f - full t_f) / full t_f``; None where either side is missing).
    """
    full_settings = FULL_OCP_SETTINGS if full_settings is None else full_settings
    full = solve_full_ocp(scenario, guess, vehicle, config.weights, full_settings, n_fe=config.n_fe)
    verified = None
    if full.trajectory is not None:
        verified = verify_trajectory(full.trajectory, omap, vehicle, max_step=config.verify_step).ok
    row: dict[str, Any] = dict(
        full_status=full.status.value,
        full_tf=full.tf if full.success else None,
        full_solve=full.solve_time,
        full_build=full.build_time,
        full_iterations=full.iterations,
        full_pieces=full.extra.get("n_pieces"),
        full_verified=verified,
    )
    fs = row["full_solve"]
    row["solve_ratio"] = tunnel_solve_first / fs if tunnel_solve_first is not None and fs else None
    for key, tf in (("gap_first", tunnel_tf_first), ("gap_refined", tunnel_tf_refined)):
        row[key] = (
            (tf - row["full_tf"]) / row["full_tf"] if tf is not None and row["full_tf"] else None
        )
    return row


def compare_case(
    scenario: Scenario,
    coarse: Trajectory,
    vehicle: VehicleParams,
    config: OptimiserConfig | None = None,
    full_settings: SolverSettings | None = None,
    omap: ObstacleMap | None = None,
) -> dict[str, Any]:
    """One row of the comparison for a scenario (local frame) and its Traj_P ``coarse``."""
    config = OptimiserConfig() if config is None else config
    omap = obstacle_map(scenario) if omap is None else omap
    row: dict[str, Any] = {"case": scenario.name, "n_obstacles": len(scenario.obstacles)}
    out = optimise(scenario, coarse, None, vehicle, omap, config)
    info = out.info
    row.update(
        tunnel_status=out.status.value,
        tunnel_form=info.get("form"),
        tunnel_solve_first=info.get("ocp_time_first"),
        tunnel_tf_first=info.get("tf_before_refine"),
        tunnel_tf_refined=info.get("tf"),
        tunnel_total=out.times.get("optimise"),
    )
    guess = initial_guess(scenario, coarse, vehicle, config)
    row.update(
        full_ocp_fields(
            scenario,
            guess,
            vehicle,
            config,
            omap,
            full_settings,
            row["tunnel_solve_first"],
            row["tunnel_tf_first"],
            row["tunnel_tf_refined"],
        )
    )
    return row


def _median(xs):
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return (float(np.median(xs)), len(xs)) if xs else (float("nan"), 0)


def summarise(rows: Sequence[dict[str, Any]], heading: str | None = "#") -> str:
    """A markdown summary: solve-time ratios and t_f gaps, overall and for >= 10 obstacles.

    Rows need ``tunnel_status``, ``full_status``, ``n_obstacles``, ``full_verified``,
    ``solve_ratio``, ``gap_first`` and ``gap_refined``. The gaps are given twice: over every
    case both OCPs solved, and over those whose full-OCP solution also passes the exact check
    (the full OCP avoids the obstacles at its nodes only). ``heading``: the markdown level of
    the title (None: no title).
    """
    lines = [f"{heading} Tunnel OCP vs full collision-avoidance OCP", ""] if heading else []
    both = [r for r in rows if r.get("tunnel_status") == "ok" and r.get("full_status") == "ok"]
    n_ver = sum(bool(r.get("full_verified")) for r in rows if r.get("full_status") == "ok")
    lines.append(
        f"Cases: {len(rows)}; tunnel OK {sum(r.get('tunnel_status') == 'ok' for r in rows)}, "
        f"full OK {sum(r.get('full_status') == 'ok' for r in rows)}, both {len(both)}; full OCP "
        f"solutions passing the exact check between nodes: {n_ver}."
    )
    lines += [
        "",
        "| subset | n | median solve ratio | max solve ratio | median gap (first) | "
        "median gap (refined) | max gap (refined) | within 3 % (refined) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, sel in (
        ("all", both),
        (">= 10 obstacles", [r for r in both if r["n_obstacles"] >= 10]),
        ("< 10 obstacles", [r for r in both if r["n_obstacles"] < 10]),
        ("full OCP verified", [r for r in both if r.get("full_verified")]),
        (
            "full OCP verified, >= 10 obstacles",
            [r for r in both if r.get("full_verified") and r["n_obstacles"] >= 10],
        ),
    ):
        if not sel:
            lines.append(f"| {name} | 0 | | | | | | |")
            continue
        ratio = [r["solve_ratio"] for r in sel if r.get("solve_ratio") is not None]
        g1 = [r["gap_first"] for r in sel if r.get("gap_first") is not None]
        g2 = [r["gap_refined"] for r in sel if r.get("gap_refined") is not None]
        within = sum(1 for g in g2 if g <= 0.03)
        lines.append(
            f"| {name} | {len(sel)} | {_median(ratio)[0]:.4f} | {max(ratio, default=math.nan):.4f} | "
            f"{100 * _median(g1)[0]:+.2f} % | {100 * _median(g2)[0]:+.2f} % | "
            f"{100 * max(g2, default=math.nan):+.2f} % | {within}/{len(sel)} |"
        )
    lines += [
        "",
        "Gap = (tunnel t_f - full t_f) / full t_f; negative: the tunnel OCP found the "
        "better local optimum. Ratio = first tunnel OCP solve / full OCP solve (build times "
        "excluded, same N_fe and initial guess).",
    ]
    return "\n".join(lines) + "\n"


def coarse_trajectory(scenario: Scenario, vehicle: VehicleParams) -> Trajectory | None:
    """Traj_P of the project's coarse stage (hybrid A* + minimum-time course), None without
    a coarse path."""
    res = hybrid_astar(scenario, vehicle)
    return time_course(res.path, vehicle).trajectory() if res.success else None


def run(
    case_files: Sequence[Path],
    out_dir: Path,
    vehicle: VehicleParams,
    config: OptimiserConfig | None = None,
    full_settings: SolverSettings | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Compare on every case file; writes ``compare.csv`` and ``summary.md`` into ``out_dir``."""
    config = OptimiserConfig() if config is None else config
    prepare_solvers(config, max_denser=1)
    rows = []
    out_dir.mkdir(parents=True, exist_ok=True)
    for f in tqdm(case_files, desc="compare", disable=not progress):
        scenario = load_case(f).to_local()
        coarse = coarse_trajectory(scenario, vehicle)
        if coarse is None:
            rows.append(
                {
                    "case": scenario.name,
                    "n_obstacles": len(scenario.obstacles),
                    "tunnel_status": "no_coarse_path",
                    "full_status": "no_coarse_path",
                }
            )
            continue
        rows.append(compare_case(scenario, coarse, vehicle, config, full_settings))
        with (out_dir / "compare.csv").open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
            w.writeheader()
            for r in rows:
                w.writerow({k: r.get(k) for k in COLUMNS})
    (out_dir / "summary.md").write_text(summarise([r for r in rows if "solve_ratio" in r]))
    return rows
