"""Benchmark the planner over folders of TPCAP-format cases.

    python -m experiments.benchmark --cases DIR [--cases DIR2 ...] --stage coarse|full \\
        [--preset paper|tpcap] [--form footprint|mixed|paper] [--compare full-ocp] \\
        --out OUTDIR [--overwrite] [--workers K] [--time-budget S] [--figures K] [--compile]

Writes ``OUTDIR/results.csv`` (one row per case), ``OUTDIR/summary.md`` and
``OUTDIR/sheet_<folder>.png`` (every case in its local frame, start at the origin: obstacles,
start and goal footprints, the coarse path coloured by gear). Times are wall seconds measured
inside the worker around :func:`planners.pipeline.plan`; every worker first plans a small
synthetic case once and, for the full stage, builds the OCP solvers it may need
(:func:`planners.tunnel_stage.prepare_solvers`), so that one-off imports and solver builds
are not charged to a case.

``--stage full`` adds, per case: the tunnel form used, the TPCAP cost, per-solve OCP times
(``ocp_first``: the first solve; ``ocp_median``: the median over the case's solves at the
configured N_fe; ``ocp_median_cpu``: the same in CPU time, less sensitive to other load on a
shared machine; ``ocp_max``: the slowest solve of any size) and iterations, the number of
solves, the number of discs, t_f before refinement; ``--form`` picks the tunnel form
("paper": the paper's pure two-disc form without refinement, which cannot fit some TPCAP
slots). ``--compare full-ocp`` also solves the full collision-avoidance OCP from the same
initial guess (``full_*`` columns, ``solve_ratio`` = ``ocp_first / full_solve``, ``gap_first``
and ``gap_refined`` = relative t_f difference before and after refinement, ``full_verified``:
the full OCP's solution passes the exact check between its nodes). The summary then gives
per-solve OCP medians/maxima, the ratio on the cases with >= 10 obstacles and the t_f gaps
(over verified full-OCP solutions separately). ``--figures K`` writes the paper-style Figs.
8-13 (:mod:`planners.figures`) for K cases into ``OUTDIR/figures``.

``--transforms K --transform-seed S`` plans every case as given and in K seeded rigid
transforms (any rotation, every second copy mirrored, a shift of up to 1 km, headings off by
whole turns; written to ``OUTDIR/transformed/<folder>/<case>~t<j>.csv``); the summary then
compares the success sets and gives the ratio of the copies' median time to the originals'.
``--cold`` plans each case in its own ``python -m planners plan --json`` process, as a user
runs it (``t_process``: the wall time of the whole process; ``compiled_ocp`` / ``solves_ocp``
and ``compiled_refine`` / ``solves_refine``: how many of the first solution's and the
refinement's OCP solves ran compiled NLP functions, which ``python -m planners prepare``
compiles once per machine; the summary counts them). ``--clearance M`` plans with
``PlannerConfig.clearance = M``. The summary breaks the time down by stage.

Columns: the common ones (folder, case, status, success, failed_stage, tf, the stage's times)
and the stage's own metrics in ``STAGE_COLUMNS`` — add an entry there (and its times in
``STAGE_TIMES``) for a new stage.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from planners.benchmark_modes import (
    COLD_COLUMNS,
    TRANSFORM_SEP,
    compiled_section,
    invariance_section,
    run_case_cold,
    stage_section,
    transformed_cases,
)
from planners.benchmarking import (
    COMPARES,
    FORMS,
    BenchSettings,
    CaseRow,
    columns,
    draw_sheet,
    group_by_folder,
    run_case,
    summarise,
    warm_up,
    worker_init,
    write_csv,
    write_figures,
)
from planners.cases import list_cases
from planners.pipeline import STAGES
from planners.vehicle import PRESETS, preset

__all__ = ["BenchSettings", "CaseRow", "main", "run_case", "summarise", "build_parser"]

_columns = columns  # the tests' name


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.benchmark", description="Benchmark the planner on case folders."
    )
    ap.add_argument(
        "--cases",
        type=Path,
        action="append",
        required=True,
        help="folder of *.csv cases (repeatable)",
    )
    ap.add_argument("--stage", choices=STAGES, default="coarse")
    ap.add_argument("--preset", choices=sorted(PRESETS), default="paper")
    ap.add_argument(
        "--form",
        choices=FORMS,
        default="footprint",
        help="tunnel form of the full stage (paper: two discs, no refinement; default footprint)",
    )
    ap.add_argument(
        "--compare",
        choices=COMPARES,
        default=None,
        help="also solve the full collision-avoidance OCP from the same guess (full stage)",
    )
    ap.add_argument(
        "--full-time-limit",
        type=float,
        default=60.0,
        help="wall-clock limit of each full-OCP solve with --compare (s, default 60)",
    )
    ap.add_argument("--out", type=Path, required=True, help="output folder (must not exist)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out folder")
    ap.add_argument(
        "--workers", type=int, default=1, help="parallel processes (default 1: timings)"
    )
    ap.add_argument("--time-budget", type=float, default=10.0, help="per-case budget (s)")
    ap.add_argument("--limit", type=int, default=None, help="first N cases of each folder only")
    ap.add_argument(
        "--compile",
        action="store_true",
        help="compile the OCP's NLP functions missing from the on-disk cache before timing "
        "(tens of seconds per problem size, once per machine; full stage)",
    )
    ap.add_argument(
        "--figures",
        type=int,
        default=3,
        help="paper-style figures for this many cases into OUTDIR/figures (full stage; 0: none)",
    )
    ap.add_argument(
        "--clearance",
        type=float,
        default=0.0,
        help="clearance (m) every plan must keep from the obstacles (default 0)",
    )
    ap.add_argument(
        "--transforms",
        type=int,
        default=0,
        help="also plan K rigidly transformed copies of every case (frame invariance)",
    )
    ap.add_argument("--transform-seed", type=int, default=0, help="seed of the transformed copies")
    ap.add_argument(
        "--cold",
        action="store_true",
        help="plan each case in a fresh `python -m planners plan` process (as a user does)",
    )
    return ap


def _load_text() -> str:
    try:
        return "{:.2f} {:.2f} {:.2f}".format(*os.getloadavg())
    except OSError:  # pragma: no cover - not on every platform
        return "n/a"


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.workers < 1:
        print(f"error: --workers must be >= 1, got {args.workers}", file=sys.stderr)
        return 2
    if args.figures < 0:
        print(f"error: --figures must be >= 0, got {args.figures}", file=sys.stderr)
        return 2
    if args.transforms < 0:
        print(f"error: --transforms must be >= 0, got {args.transforms}", file=sys.stderr)
        return 2
    if args.cold and args.compare:
        print("error: --cold does not take --compare", file=sys.stderr)
        return 2
    try:
        settings = BenchSettings(
            stage=args.stage,
            preset=args.preset,
            time_budget=args.time_budget,
            form=args.form,
            compare=args.compare,
            full_time_limit=args.full_time_limit,
            clearance=args.clearance,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    jobs = []
    try:
        for d in args.cases:
            files = list_cases(d)
            if args.limit is not None:
                files = files[: args.limit]
            jobs += [(str(f), d.name) for f in files]
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.out.exists():
        if not args.overwrite:
            print(f"error: {args.out} exists; pass --overwrite to replace it", file=sys.stderr)
            return 2
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    if args.transforms:
        jobs = [
            (f, folder)
            for f, folder, _ in transformed_cases(
                jobs, args.transforms, args.transform_seed, args.out / "transformed"
            )
        ]

    from tqdm import tqdm

    load_start = _load_text()
    rows: list[CaseRow] = []
    if args.cold:
        warm = math.nan
        t0 = time.perf_counter()
        for f, folder in tqdm(jobs, desc="cases (one process each)", unit="case"):
            rows.append(run_case_cold(f, folder, settings))
    elif args.workers == 1:
        warm = warm_up(settings, args.compile)
        t0 = time.perf_counter()
        for f, folder in tqdm(jobs, desc="cases", unit="case"):
            rows.append(run_case(f, folder, settings))
    else:
        warm = math.nan
        t0 = time.perf_counter()
        with ProcessPoolExecutor(
            max_workers=args.workers, initializer=worker_init, initargs=(settings, args.compile)
        ) as pool:
            futs = [pool.submit(run_case, f, folder, settings) for f, folder in jobs]
            for fut in tqdm(futs, desc="cases", unit="case"):
                rows.append(fut.result())
    wall = time.perf_counter() - t0

    write_csv(rows, settings, args.out / "results.csv", COLD_COLUMNS if args.cold else ())
    text = summarise(rows, settings)
    text += "\n".join(stage_section(rows, settings, cold=args.cold)) + "\n"
    if args.cold and settings.stage == "full":
        text += "\n".join(compiled_section(rows)) + "\n"
    if args.transforms:
        text += "\n".join(invariance_section(rows)) + "\n"
    text += (
        f"\nWall time {wall:.1f} s with "
        + ("one process per case" if args.cold else f"{args.workers} worker(s)")
        + f" on {os.cpu_count()} CPUs"
        + (f" (+ {warm:.1f} s warm-up and solver builds)" if math.isfinite(warm) else "")
        + f"; load average (1, 5, 15 min) {load_start} at the start, {_load_text()} at the end.\n"
    )
    (args.out / "summary.md").write_text(text, encoding="utf-8")
    vehicle = preset(args.preset)
    originals = [r for r in rows if TRANSFORM_SEP not in r.case]
    for folder, rs in group_by_folder(originals).items():
        draw_sheet(rs, vehicle, args.out / f"sheet_{folder}.png", cols=5 if len(rs) <= 30 else 10)
    figs = write_figures(originals, settings, args.out / "figures", args.figures)
    print(text)
    if figs:
        print(f"{len(figs)} figures in {args.out / 'figures'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
