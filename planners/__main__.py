"""Command line: ``python -m planners plan CASE.csv [options]``.

Plans one TPCAP-format case and prints a summary (one JSON object with ``--json``). Exit status
0 when the planner ran (whether it found a trajectory or reported a failure status), 2 with a
one-line message on stderr for unusable input (missing or malformed file, bad options).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .cases import load_case, write_trajectory_csv
from .pipeline import STAGES, PlannerConfig, plan, result_summary
from .vehicle import PRESETS, preset


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not v > 0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite positive number, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m planners",
        description="Tunnel-based optimal-control parking planner (Li et al.).",
    )
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser(
        "plan",
        help="plan one case file (TPCAP flat CSV format)",
        description="Plan one TPCAP-format case. Exit 0 when the planner ran (success or a "
        "failure status), 2 for unusable input.",
    )
    p.add_argument("case", type=Path, help="case file (TPCAP flat CSV)")
    p.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default="paper",
        help="vehicle limits: Table I of the paper or the TPCAP competition's (default paper)",
    )
    p.add_argument(
        "--stage", choices=STAGES, default="full", help="how far to plan (default: full)"
    )
    p.add_argument(
        "--out", type=Path, help="write the trajectory here (CSV t,x,y,theta,v,phi,a,omega)"
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--time-budget", type=_positive, default=None, help="wall-clock limit of the plan (s)"
    )
    return ap


def _fail(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.command != "plan":  # pragma: no cover - argparse enforces the choice
        return _fail(f"unknown command {args.command!r}")
    if args.out is not None and args.out.exists() and not args.overwrite:
        return _fail(f"{args.out} exists; pass --overwrite to replace it")
    try:
        scenario = load_case(args.case)
    except ValueError as exc:
        return _fail(str(exc).replace("\n", " "))
    except OSError as exc:
        return _fail(f"cannot read {args.case}: {exc}")
    vehicle = preset(args.preset)
    try:
        result = plan(
            scenario, vehicle, PlannerConfig(), stage=args.stage, time_budget=args.time_budget
        )
    except ValueError as exc:  # e.g. the full stage without its module
        return _fail(str(exc))
    summary = {"case": str(args.case), "preset": args.preset, "stage": args.stage}
    summary.update(result_summary(result))
    summary["trajectory_csv"] = None
    if args.out is not None and result.trajectory is not None:
        write_trajectory_csv(
            result.trajectory, args.out, origin=scenario.origin, overwrite=args.overwrite
        )
        summary["trajectory_csv"] = str(args.out)
    if args.json:
        print(json.dumps(summary))
    else:
        t = summary["times"]
        print(
            f"{args.case}: {summary['status']}" + (f" ({result.message})" if result.message else "")
        )
        if result.success:
            print(
                f"  tf {summary['tf']:.3f} s, path {summary['path_length']:.2f} m, "
                f"{summary['gear_changes']} gear changes, min clearance "
                f"{summary['min_clearance']:.3f} m"
            )
        print("  times: " + ", ".join(f"{k} {v:.3f} s" for k, v in t.items()))
        if summary["trajectory_csv"]:
            print(f"  trajectory written to {summary['trajectory_csv']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
