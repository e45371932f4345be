"""Planner versus policies on the same seeded TunnelPark scenarios and on your own case files.

    python -m experiments.evaluate --policy planner|random|bc|dagger|generalist|PATH[+shield] [...]
        [--family F [F ...] --episodes N] [--cases DIR_OR_FILE [...]] --seed S
        [--difficulty 0.5] [--max-episode-steps 600] [--workers K] [--ray ADDRESS]
        [--out DIR] [--json] [--video] [--video-episodes 2] [--overwrite] [--config FILE]
        [--no-progress]

Episode i of every (policy, family) resets the env with seed S + i, so all policies meet the
same scenarios. ``--cases``: TPCAP-format case files (a folder: every ``*.csv`` in it, in
natural order; files; or a shipped set by name, ``tpcap``, ``liom``, ``lot``), each case
driven once by every policy from the case's start (case k of a set with seed S + k); a
folder's cases are a "family" named after the folder, files given one by one the family
``cases``, and each episode's ``scenario`` is its file's name. ``--family``, ``--cases`` or
both. ``--max-episode-steps N``: the step limit of every episode (default: the registration's
600, 60 s; long episodes in big lots need more). The planner expert (``planner``) is always
evaluated and is the first row: the reference. Per policy and family: success, collision, time-out and expert-failure rates (the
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
model, an unknown family, or a missing, empty or unreadable case path stops the program at
once with one line naming it (exit code 2). Videos cover the ``--family`` episodes.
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
    case_sets,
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
        help="planner, random, bc, dagger, rl, rl_ft, generalist, generalist_shield, or an SB3 model .zip (the "
        "planner is always included); NAME+shield puts a learned policy behind the lidar "
        "braking shield (tunnelpark_gym.learning.shield)",
    )
    ap.add_argument("--family", nargs="+", help=f"scenario families: {EVAL_FAMILIES}")
    ap.add_argument(
        "--cases", nargs="+", metavar="DIR_OR_FILE",
        help="TPCAP-format case files: folders (every *.csv), files, or the shipped sets "
        "tpcap, liom, lot; each case once per policy, from its start",
    )  # fmt: skip
    ap.add_argument("--episodes", type=int, help="episodes per policy and family (--family)")
    ap.add_argument("--seed", type=int, default=0, help="episode i (case i) uses seed SEED + i")
    ap.add_argument("--difficulty", type=float, default=0.5, help="scenario difficulty in [0, 1]")
    ap.add_argument(
        "--max-episode-steps", type=int, default=None, metavar="N",
        help="step limit of every episode (default: the registration's 600)",
    )  # fmt: skip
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
        if not args.family and not args.cases:
            raise ValueError("give --family, --cases or both")
        if args.family and args.episodes is None:
            raise ValueError("--family needs --episodes")
        if args.episodes is not None and args.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
        if args.max_episode_steps is not None and args.max_episode_steps < 1:
            raise ValueError(f"--max-episode-steps must be >= 1, got {args.max_episode_steps}")
        if args.workers is not None and args.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {args.workers}")
        if not 0.0 <= args.difficulty <= 1.0:
            raise ValueError(f"--difficulty must be in [0, 1], got {args.difficulty}")
        families = list(args.family or [])
        for fam in families:
            check_family(fam)
        sets = case_sets(args.cases, taken=families) if args.cases else []
        if args.video and args.out is None:
            raise ValueError("--video needs --out")
        specs = list(dict.fromkeys(["planner", *[p for p in args.policy if p != "expert"]]))
        policies = [load_policy(s) for s in specs]  # fails now for bad names and files
        prepare_out(args.out, args.overwrite)
    except (ValueError, PolicyUnavailable) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    seeds = list(range(args.seed, args.seed + args.episodes)) if families else []
    workers = args.workers if (args.workers is not None or args.ray) else 1
    try:
        results = evaluate(
            specs,
            families,
            seeds,
            args.difficulty,
            workers,
            args.ray,
            progress=not args.no_progress,
            cases=sets,
            case_seed=args.seed,
            max_episode_steps=args.max_episode_steps,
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
    case_labels = {c.label for c in sets}
    for r in errors[:5]:
        first = (r.error or "").splitlines()[0] if r.error else ""
        where = r.scenario if r.family in case_labels else f"seed {r.seed}"
        print(f"note: {r.policy} / {r.family} / {where} failed: {first}", file=sys.stderr)
    if args.out is not None:
        write_outputs(args.out, rows, results, policies, args.difficulty, sets)
        if args.video and families:
            record_videos(
                args.out, policies, families, seeds[: args.video_episodes], args.difficulty
            )
        write_settings(args.out / "settings.toml", parser, args, note=_command(argv))
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
