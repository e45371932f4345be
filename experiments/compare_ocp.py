"""Tunnel OCP against the full collision-avoidance OCP, side by side, on a folder of cases.

The paper's claim (Section IV-B, Fig. 12): replacing collision avoidance against every obstacle
by within-tunnel constraints makes the OCP much faster and its size independent of the map,
at some cost in optimality. For each case both OCPs start from the same initial guess (Traj_P
with the start and steering waits the tunnel stage uses) at the same N_fe; the tunnel side also
reports its t_f after the refinement of item 7.

Per-case CSV columns (seconds, metres):
``case, n_obstacles, tunnel_status, tunnel_form, tunnel_solve_first`` (first OCP solve),
``tunnel_tf_first`` (first verified t_f), ``tunnel_tf_refined``, ``tunnel_total`` (whole stage),
``full_status, full_tf, full_solve, full_build, full_iterations, full_pieces, full_verified``
(the exact check between nodes), ``solve_ratio`` (tunnel_solve_first / full_solve),
``gap_first``, ``gap_refined`` ((tunnel t_f - full t_f) / full t_f).

Command line::

    python -m experiments.compare_ocp --cases DIR [--cases DIR ...] --out OUTDIR [--preset tpcap]

The comparison itself lives in :mod:`planners.comparison` (``compare_case``, ``run``,
``summarise``); this program parses the flags, runs it and prints the summary.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

from planners.cases import list_cases
from planners.comparison import (
    COLUMNS,
    compare_case,
    full_ocp_fields,
    initial_guess,
    run,
    summarise,
)
from planners.optim.full_ocp import FULL_OCP_SETTINGS
from planners.tunnel_stage import OptimiserConfig
from planners.vehicle import preset

# (the library's names stay importable from here for older callers)
__all__ = [
    "COLUMNS",
    "compare_case",
    "full_ocp_fields",
    "initial_guess",
    "summarise",
    "run",
    "main",
]


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m experiments.compare_ocp",
        description="Tunnel OCP vs full collision-avoidance OCP on the same cases and guesses.",
    )
    p.add_argument("--cases", type=Path, action="append", required=True, help="folder of case CSVs")
    p.add_argument(
        "--out", type=Path, required=True, help="output folder (compare.csv, summary.md)"
    )
    p.add_argument("--preset", choices=("paper", "tpcap"), default="paper")
    p.add_argument("--form", choices=("mixed", "discs", "footprint"), default="footprint")
    p.add_argument("--limit", type=int, default=None, help="only the first N cases of each folder")
    p.add_argument(
        "--full-time-limit",
        type=float,
        default=FULL_OCP_SETTINGS.time_limit,
        help="wall-clock limit of each full OCP solve [s]",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    args = p.parse_args(argv)
    if args.out.exists() and not args.overwrite:
        p.error(f"{args.out} exists; pass --overwrite to replace it")
    files: list[Path] = []
    for d in args.cases:
        try:
            fs = list_cases(d)
        except ValueError as exc:
            p.error(str(exc))
        files += fs[: args.limit] if args.limit else fs
    vehicle = preset(args.preset)
    full = FULL_OCP_SETTINGS.__class__(
        name=FULL_OCP_SETTINGS.name,
        max_iter=FULL_OCP_SETTINGS.max_iter,
        time_limit=args.full_time_limit,
    )
    t0 = time.perf_counter()
    rows = run(files, args.out, vehicle, OptimiserConfig(form=args.form), full)
    print((args.out / "summary.md").read_text())
    print(
        f"{len(rows)} cases in {time.perf_counter() - t0:.0f} s; per-case rows in {args.out / 'compare.csv'}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
