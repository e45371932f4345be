"""Planner versus policies on the same seeded TunnelPark scenarios.

    python -m experiments.evaluate --policy planner|random|bc|dagger|PATH [...]
        --family F [F ...] --episodes N --seed S [--difficulty 0.5] [--workers K]
        [--ray ADDRESS] [--out DIR] [--json] [--video] [--video-episodes 2] [--overwrite]
        [--config FILE] [--no-progress]

Episode i of every (policy, family) resets the env with seed S + i, so all policies meet the
same scenarios. The planner expert (``planner``) is always evaluated and is the first row: the
reference. Per policy and family: success, collision, time-out and expert-failure rates (the
planner's first plan failed; the episode is an expert failure, never dropped), mean time to
park (s, over successes), path length (m), gear changes, final position (m) and heading (rad)
error, and the compute time per decision (median / p95, ms; for the expert also the tracking
decisions' median, the re-solves' p95 and the first plans' median in s).

Output: a markdown table on stdout (on stderr with ``--json``, which prints one JSON object per
policy and family per line on stdout). With ``--out DIR`` (must not exist unless
``--overwrite``): ``results.md``, ``results.csv`` (the table), ``episodes.csv`` (every
episode), ``rates.png`` (the rates per family) and ``trajectories_<family>.png`` (each policy's
path on the first scenarios), and with ``--video`` ``videos/<policy>/<family>/`` (RecordVideo
MP4s when moviepy is installed, ``pip install 'tunnelpark[video]'``; PNG strips otherwise; the
expert's plan and tunnels are drawn as overlays). An unknown policy, a file that is not a
model, or an unknown family stops the program at once with a message naming it (exit code 2).
``--config FILE``: settings from a TOML file (flags override it); with ``--out`` the resolved
settings go to ``DIR/settings.toml``. The work is :mod:`tunnelpark_gym.learning.evaluation`'s.
"""

from __future__ import annotations

import argparse
import json
import shlex
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from tunnelpark_gym.learning.config import add_config_argument, parse_args, write_settings
from tunnelpark_gym.learning.evaluation import (
    EVAL_FAMILIES,
    check_family,
    evaluate,
    json_ready,
    markdown_table,
    prepare_out,
    success_rate,
    summary_rows,
    write_outputs,
)
from tunnelpark_gym.learning.plots import record_videos
from tunnelpark_gym.learning.policy import PolicyUnavailable, load_policy
from tunnelpark_gym.learning.workers import Interrupted

__all__ = [
    "build_parser",
    "main",
    "evaluate",
    "summary_rows",
    "markdown_table",
    "success_rate",
    "write_outputs",
    "record_videos",
]


def _command(argv: Sequence[str] | None) -> str:
    return "python -m experiments.evaluate " + shlex.join(sys.argv[1:] if argv is None else argv)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.evaluate",
        description="Planner expert versus policies on the same seeded TunnelPark scenarios.",
    )
    ap.add_argument(
        "--policy",
        nargs="+",
        default=["planner"],
        help="planner, random, bc, dagger, or an SB3 model .zip (the planner is always included)",
    )
    ap.add_argument(
        "--family", nargs="+", required=True, help=f"scenario families: {EVAL_FAMILIES}"
    )
    ap.add_argument("--episodes", type=int, required=True, help="episodes per policy and family")
    ap.add_argument("--seed", type=int, default=0, help="episode i uses seed SEED + i")
    ap.add_argument("--difficulty", type=float, default=0.5, help="scenario difficulty in [0, 1]")
    ap.add_argument(
        "--workers", type=int, default=None,
        help="worker processes (default 1), or Ray actors (default: every CPU)",
    )  # fmt: skip
    ap.add_argument("--ray", metavar="ADDRESS", help="run on Ray ('local' starts one here)")
    ap.add_argument("--out", type=Path, help="folder for tables and pictures (must not exist)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out folder")
    ap.add_argument("--json", action="store_true", help="one JSON line per policy and family")
    ap.add_argument("--video", action="store_true", help="record a few episodes (needs --out)")
    ap.add_argument("--video-episodes", type=int, default=2, help="episodes per policy/family")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_argument(ap)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parse_args(parser, argv)
        if args.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
        if args.workers is not None and args.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {args.workers}")
        if not 0.0 <= args.difficulty <= 1.0:
            raise ValueError(f"--difficulty must be in [0, 1], got {args.difficulty}")
        for fam in args.family:
            check_family(fam)
        if args.video and args.out is None:
            raise ValueError("--video needs --out")
        specs = list(dict.fromkeys(["planner", *[p for p in args.policy if p != "expert"]]))
        policies = [load_policy(s) for s in specs]  # fails now for bad names and files
        prepare_out(args.out, args.overwrite)
    except (ValueError, PolicyUnavailable) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    seeds = list(range(args.seed, args.seed + args.episodes))
    workers = args.workers if (args.workers is not None or args.ray) else 1
    try:
        results = evaluate(
            specs,
            args.family,
            seeds,
            args.difficulty,
            workers,
            args.ray,
            progress=not args.no_progress,
        )
    except Interrupted as stop:
        print(
            f"interrupted ({signal.Signals(stop.signum).name}) after {len(stop.done)} episodes; "
            "nothing written",
            file=sys.stderr,
        )
        return 128 + stop.signum
    rows = summary_rows(results)
    table = markdown_table(rows)
    if args.json:
        for r in rows:
            print(json.dumps(json_ready(r)))
        print(table, file=sys.stderr)
    else:
        print(table)
    errors = [r for r in results if r.outcome == "error"]
    for r in errors[:5]:
        first = (r.error or "").splitlines()[0] if r.error else ""
        print(f"note: {r.policy} / {r.family} / seed {r.seed} failed: {first}", file=sys.stderr)
    if args.out is not None:
        write_outputs(args.out, rows, results, policies, args.difficulty)
        if args.video:
            record_videos(
                args.out, policies, args.family, seeds[: args.video_episodes], args.difficulty
            )
        write_settings(args.out / "settings.toml", parser, args, note=_command(argv))
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
