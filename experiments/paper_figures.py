"""Figures in the style of the paper's Figs. 8-13, for any benchmark case.

- Figs. 8-10: the optimised trajectory with the car's footprints;
- Fig. 11: the profiles v(t), phi(t) (and a(t), omega(t)) with their bounds (2);
- Fig. 12: the coarse path against the tunnel solutions for N_R in {40, 60, 200} and the full
  collision-avoidance OCP;
- Fig. 13: the tunnels (front-disc boxes blue, rear-disc boxes green; footprint boxes orange).

The plotting lives in :mod:`planners.figures`; this program plans the case's coarse stage,
calls :func:`planners.figures.figures_for_case` and lists the PNGs written. Command line::

    python -m experiments.paper_figures CASE.csv --out DIR [--preset paper|tpcap] [--no-full]

Units on every axis: metres, seconds, radians.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from planners.cases import load_case
from planners.figures import (
    coarse_stage,
    draw_footprints,
    draw_scenario,
    figures_for_case,
    plot_nr_sweep,
    plot_profiles,
    plot_trajectory,
    plot_tunnels,
)
from planners.tunnel_stage import OptimiserConfig
from planners.vehicle import preset

# (the library's names stay importable from here for older callers)
__all__ = [
    "draw_scenario",
    "draw_footprints",
    "plot_trajectory",
    "plot_profiles",
    "plot_tunnels",
    "plot_nr_sweep",
    "figures_for_case",
    "main",
]


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m experiments.paper_figures",
        description="Plan one case and write the paper-style Figs. 8-13 as PNGs.",
    )
    p.add_argument("case", type=Path, help="a TPCAP-format case CSV")
    p.add_argument("--out", type=Path, required=True, help="output folder (created)")
    p.add_argument("--preset", choices=("paper", "tpcap"), default="paper", help="vehicle limits")
    p.add_argument(
        "--form",
        choices=("mixed", "discs", "footprint"),
        default="mixed",
        help="tunnel form (mixed: the paper's discs where they fit, so Fig. 13 shows them)",
    )
    p.add_argument("--no-full", action="store_true", help="skip the full collision-avoidance OCP")
    p.add_argument("--overwrite", action="store_true", help="write into an existing folder")
    args = p.parse_args(argv)
    if args.out.exists() and not args.overwrite:
        p.error(f"{args.out} exists; pass --overwrite to write into it")
    try:
        scenario = load_case(args.case).to_local()
    except ValueError as exc:
        p.error(str(exc))
    vehicle = preset(args.preset)
    coarse, why = coarse_stage(scenario, vehicle)
    if coarse is None:
        print(f"no coarse path for {args.case}: {why}", file=sys.stderr)
        return 1
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    cfg = OptimiserConfig(form=args.form)
    written = figures_for_case(scenario, vehicle, coarse, args.out, cfg, full=not args.no_full)
    for name, path in written.items():
        print(f"{name}: {path}")
    print(f"done in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
