"""Planner-expert demonstrations in TunnelPark-v0 as a Minari dataset (the command line of
:func:`tunnelpark_gym.learning.demos.generate`, whose docstring says what is kept and written).

    python -m experiments.generate_demos --family F --episodes N --seed S --out DIR
        [--workers K] [--ray ADDRESS] [--difficulty 0.5] [--noise SIGMA] [--keep-failed]
        [--plan-margins M [M ...]] [--speed-cap V] [--coarse-margins] [--episode-timeout 300]
        [--near-goal R] [--overwrite] [--resume] [--config FILE] [--no-progress]

Episode i is the expert in ``gym.make("TunnelPark-v0", family=F, difficulty=D)`` reset with
seed S + i, whatever the number of workers (``--workers K`` processes on this machine, or Ray
actors with ``--ray ADDRESS``: ``local`` starts Ray here, and without ``--workers`` every CPU
is used). ``--noise SIGMA``: DART noise on the executed actions (the labels stay the expert's
clean actions, ``infos["expert_action"]``). ``--plan-margins``, ``--speed-cap`` and
``--coarse-margins`` set the expert's :class:`~tunnelpark_gym.expert.ExpertConfig`.
``--near-goal R``: each episode starts at rest R/2..R m (along a drivable path) from its goal
instead of at the scene's start: how the expert finishes from near the goal, where a learner
tends to stop short or misaligned.

Ctrl-C or SIGTERM: the workers stop, the finished episodes are written to DIR as a valid
dataset, one line says how many were kept, and the exit code is 130 (SIGINT) or 143
(SIGTERM). ``--resume --out DIR`` continues such a run (its ``settings.toml`` gives the
settings; flags may raise ``--episodes``) up to the requested count without repeating a seed.
``--config FILE``: settings from a TOML file (flags override it); the resolved settings are
written to ``DIR/settings.toml``.
"""

from __future__ import annotations

import argparse
import shlex
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from tunnelpark_gym.learning.config import (
    add_config_argument,
    add_expert_arguments,
    expert_config,
    parse_args,
    write_settings,
)
from tunnelpark_gym.learning.demos import (
    DEMO_FAMILIES,
    DemoReport,
    DemosInterrupted,
    generate,
    load_demos,
)
from tunnelpark_gym.learning.workers import interruptible

__all__ = ["build_parser", "main", "generate", "load_demos"]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.generate_demos",
        description="Planner-expert demonstrations in TunnelPark-v0 as a Minari dataset.",
    )
    ap.add_argument("--family", required=True, help=f"scenario family: {DEMO_FAMILIES}")
    ap.add_argument("--episodes", type=int, required=True, help="episodes to run")
    ap.add_argument("--seed", type=int, default=0, help="episode i uses seed SEED + i")
    ap.add_argument("--out", type=Path, required=True, help="dataset folder (must not exist)")
    ap.add_argument(
        "--workers", type=int, default=None,
        help="worker processes (default 1), or Ray actors (default: every CPU)",
    )  # fmt: skip
    ap.add_argument("--ray", metavar="ADDRESS", help="run on Ray ('local' starts one here)")
    ap.add_argument("--difficulty", type=float, default=0.5, help="scenario difficulty in [0, 1]")
    ap.add_argument(
        "--noise", type=float, default=0.0,
        help="DART: std of Gaussian noise on the executed actions (normalised units); "
        "the labels (infos expert_action) stay the expert's clean actions",
    )  # fmt: skip
    ap.add_argument(
        "--near-goal", type=float, default=0.0, metavar="R",
        help="m: start every episode at rest at the end of a drivable walk of R/2..R m out of "
        "its goal (demonstrations of finishing from near the goal; 0: the scenes' starts)",
    )  # fmt: skip
    add_expert_arguments(ap, "the expert's")
    ap.add_argument("--keep-failed", action="store_true", help="also keep collisions and time-outs")
    ap.add_argument(
        "--episode-timeout", type=float, default=300.0, metavar="S",
        help="with workers: an episode running longer than S seconds is stopped (its worker "
        "killed) and rejected as an error",
    )  # fmt: skip
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    ap.add_argument(
        "--resume", action="store_true",
        help="continue the interrupted run in --out (its settings.toml) to --episodes",
    )  # fmt: skip
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_argument(ap)
    return ap


def _resume_base(argv: Sequence[str] | None) -> str | None:
    """The settings.toml of the run that ``--resume --out DIR`` continues (if it has one)."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--resume", action="store_true")
    pre.add_argument("--out", type=Path)
    known, _ = pre.parse_known_args(argv)
    if known.resume and known.out is not None and (known.out / "settings.toml").is_file():
        return str(known.out / "settings.toml")
    return None


def _summary(report: DemoReport, workers) -> str:
    per_min = report["episodes_per_minute"] or 0.0
    per_min_total = report["episodes_per_minute_total"] or 0.0
    return (
        f"{report['family']}: kept {report['kept']} of {report['requested']} episodes "
        f"({report['steps']} steps); rejected {report['rejected'] or 'none'}; "
        f"plan success {report['plan_success']:.1%}, closed-loop success among planned "
        f"{report['success_among_planned']:.1%}; {report['seconds']:.1f} s, "
        f"{per_min:.1f} episodes/min with {workers} worker(s) "
        f"({report['seconds_total']:.1f} s, {per_min_total:.1f} "
        "episodes/min with start-up and writing); "
        f"wrote {report['dataset']}"
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parse_args(parser, argv, base=_resume_base(argv))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    command = "python -m experiments.generate_demos " + " ".join(
        shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv)
    )
    if args.workers is not None and args.workers < 1:
        print(f"error: --workers must be >= 1, got {args.workers}", file=sys.stderr)
        return 2
    workers = args.workers if (args.workers is not None or args.ray) else 1
    if args.resume and not args.out.exists():
        print(f"error: --resume: {str(args.out)!r} does not exist", file=sys.stderr)
        return 2
    try:
        with interruptible():
            report = generate(
                args.family,
                args.episodes,
                args.seed,
                args.out,
                workers=workers,
                ray=args.ray,
                difficulty=args.difficulty,
                noise=args.noise,
                keep_failed=args.keep_failed,
                overwrite=args.overwrite,
                progress=not args.no_progress,
                expert_config=expert_config(args),
                command=command,
                resume=args.resume,
                episode_timeout=args.episode_timeout,
                near_goal=args.near_goal,
            )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except DemosInterrupted as stop:
        r = stop.report
        write_settings(args.out / "settings.toml", parser, args, note=command)
        print(
            f"interrupted ({r['interrupted']}): kept {r['kept']} episodes in {args.out} "
            f"({r['remaining']} of {r['requested']} seeds not run); resume with: "
            f"python -m experiments.generate_demos --resume --out {shlex.quote(str(args.out))}",
            file=sys.stderr,
        )
        return 128 + stop.signum
    except KeyboardInterrupt as exc:  # stopped before generate could take over
        signum = getattr(exc, "signum", signal.SIGINT)
        print(
            f"interrupted ({signal.Signals(signum).name}) before any episode ran", file=sys.stderr
        )
        return 128 + signum
    write_settings(args.out / "settings.toml", parser, args, note=command)
    print(_summary(report, report["workers"]))
    for seed, msg in list(report["errors"].items())[:5]:
        print(f"note: seed {seed} failed: {msg}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
