"""Command line: ``python -m planners plan CASE.csv [options]`` and ``python -m planners lot``.

``plan`` plans one TPCAP-format case and prints a summary (one JSON object with ``--json``).
Exit status 0 when the planner ran (whether it found a trajectory or reported a failure
status), 2 with a one-line message on stderr for unusable input (missing or malformed file,
bad options).

``prepare [--sizes N:R[:M] ...] [--jobs K]`` compiles the OCP solvers a typical plan uses into
the on-disk cache and byte-compiles the package, once per machine (:mod:`planners.prepare`).

``lot --out DIR [--count N] [--seed S] [--check]`` writes the fixed-seed ``lot`` scene set
(:func:`planners.scenes.write_lot_set`; the shipped ``planners/data/lot`` is ``--count 120
--seed 2026``); ``--check`` then plans every case and exits 1 unless each one passes the
exact check.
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


def _non_negative(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (v >= 0 and v != float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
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
    p.add_argument(
        "--clearance",
        type=_non_negative,
        default=0.0,
        metavar="M",
        help="keep at least M metres from every obstacle (the car rectangle grown by M under "
        "the exact check), or report the status clearance_unmet (default 0)",
    )
    lot = sub.add_parser(
        "lot",
        help="write the fixed-seed set of parking-lot scenes (TPCAP CSVs)",
        description="Write Lot_1.csv .. Lot_N.csv drawn by planners.scenes.lot_scenario; the "
        "same seed gives the same files.",
    )
    lot.add_argument("--out", type=Path, required=True, help="folder to write the cases to")
    lot.add_argument("--count", type=int, default=None, help="number of cases (default 120)")
    lot.add_argument("--seed", type=int, default=None, help="seed of the set (default 2026)")
    lot.add_argument("--overwrite", action="store_true", help="replace existing case files")
    lot.add_argument(
        "--check", action="store_true", help="plan each case (full stage) and verify it"
    )
    from .prepare import add_arguments

    prep = sub.add_parser(
        "prepare",
        help="one-time set-up for fast plans: compile the OCP solvers, write the bytecode",
        description="Compile the OCP's NLP functions for the problem sizes a typical plan "
        "solves into the on-disk cache ($TUNNELPARK_CACHE_DIR, else ~/.cache/tunnelpark), "
        "which every later plan loads, and byte-compile the package. Needs a C compiler ($CC "
        "or cc). Skips what is already compiled; safe to interrupt and run again. Exit 0 when "
        "done, 1 without a compiler or when a compilation failed.",
    )
    add_arguments(prep)
    return ap


def _lot(args) -> int:
    from .geometry import obstacle_map, verify_trajectory
    from .scenes import LOT_COUNT, LOT_SEED, write_lot_set

    count = LOT_COUNT if args.count is None else args.count
    seed = LOT_SEED if args.seed is None else args.seed
    if count < 1:
        return _fail(f"--count must be >= 1, got {count}")
    try:
        files = write_lot_set(args.out, count, seed, overwrite=args.overwrite)
    except FileExistsError as exc:
        return _fail(str(exc))
    print(f"wrote {len(files)} cases to {args.out} (seed {seed})")
    if not args.check:
        return 0
    bad = 0
    vehicle = preset("paper")
    for f in files:
        scen = load_case(f)
        res = plan(scen, vehicle, stage="full")
        ok = res.success and verify_trajectory(res.trajectory, obstacle_map(scen), vehicle).ok
        bad += not ok
        print(f"{f.name}: {res.status.value}{'' if ok else ' FAILED'} {res.times['total']:.2f} s")
    print(f"{len(files) - bad}/{len(files)} planned and verified")
    return 0 if bad == 0 else 1


def _fail(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "lot":
        return _lot(args)
    if args.command == "prepare":
        from .prepare import run

        return run(args)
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
            scenario,
            vehicle,
            PlannerConfig(clearance=args.clearance),
            stage=args.stage,
            time_budget=args.time_budget,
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
