"""Demonstration: plan a TPCAP case and draw it, then the planner expert and the shipped policies.

The expert (and the shipped learned policies, when present) run on a few seeded TunnelPark
episodes, with the evaluation table.

    python -m experiments.demo --out DIR [--overwrite] [--stage full|coarse] [--preset paper|tpcap]
        [--case Case1] [--family parallel perpendicular] [--episodes 3] [--seed 1000]
        [--policy bc dagger rl rl_ft generalist] [--skip-episodes]

Writes ``DIR/case1.png`` (obstacles, start and goal, the coarse path coloured by gear, car
footprints along the trajectory) and ``DIR/case1.csv`` (the trajectory) and prints the JSON
summary of the plan; then runs the expert and each of ``--policy`` (the shipped ``bc`` and
``dagger`` checkpoints, the RL ones, ``rl`` and ``rl_ft``, and the ``generalist``, by default; a missing one is skipped with a note) on ``--episodes``
seeded episodes of each ``--family`` and prints the evaluation table
(:mod:`tunnelpark_gym.learning.evaluation`), also written to ``DIR/episodes.md`` with ``DIR/rates.png`` and
``DIR/trajectories_<family>.png``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from planners.cases import benchmark_dir, load_case, write_trajectory_csv
from planners.pipeline import STAGES, PlannerConfig, plan, result_summary
from planners.vehicle import PRESETS, preset


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.demo", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--out", type=Path, required=True, help="output folder (must not exist)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out folder")
    ap.add_argument("--stage", choices=STAGES, default="full", help="planner stage (default: full)")
    ap.add_argument("--preset", choices=sorted(PRESETS), default="paper")
    ap.add_argument("--case", default="Case1", help="TPCAP case name (default Case1)")
    ap.add_argument(
        "--family", nargs="+", default=["parallel", "perpendicular"], help="episode families"
    )
    ap.add_argument("--episodes", type=int, default=3, help="episodes per family and policy")
    ap.add_argument("--seed", type=int, default=1000, help="episode i uses seed SEED + i")
    ap.add_argument(
        "--policy",
        nargs="*",
        default=["bc", "dagger", "rl", "rl_ft", "generalist"],
        help="learned policies beside the expert",
    )
    ap.add_argument("--skip-episodes", action="store_true", help="only plan and draw the case")
    args = ap.parse_args(argv)
    if args.out.exists():
        if not args.overwrite:
            print(f"error: {args.out} exists; pass --overwrite to replace it", file=sys.stderr)
            return 2
        shutil.rmtree(args.out)
    file = benchmark_dir("tpcap") / f"{args.case}.csv"
    try:
        scenario = load_case(file)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    vehicle = preset(args.preset)
    try:
        result = plan(scenario, vehicle, PlannerConfig(), stage=args.stage)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True)
    summary = {"case": args.case, "preset": args.preset, "stage": args.stage}
    summary.update(result_summary(result))

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from planners.plotting import plot_coarse_path, plot_footprints, plot_scenario

    fig = Figure(figsize=(9, 7))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    title = f"TPCAP {args.case}, {args.stage} stage: {result.status.value}"
    if result.trajectory is not None:
        title += f", t_f = {result.trajectory.t[-1]:.2f} s"
    plot_scenario(ax, scenario, vehicle, title=title)
    if result.trajectory is not None:
        plot_footprints(ax, result.trajectory, vehicle, every=1.0)
    path = result.info.get("coarse_path")
    if path is not None:
        plot_coarse_path(ax, path)
    if result.trajectory is not None and args.stage == "full":
        xy = result.trajectory.states[:, :2]
        ax.plot(xy[:, 0], xy[:, 1], "k-", lw=1.2, label="optimised P")
    if path is not None or args.stage == "full":
        ax.legend(loc="best", fontsize=8)
    stem = args.case.lower()
    fig.savefig(args.out / f"{stem}.png", dpi=120)
    summary["figure"] = str(args.out / f"{stem}.png")
    if result.trajectory is not None:
        write_trajectory_csv(result.trajectory, args.out / f"{stem}.csv", origin=scenario.origin)
        summary["trajectory_csv"] = str(args.out / f"{stem}.csv")
    print(json.dumps(summary, indent=2))
    if args.skip_episodes:
        return 0
    return _episodes(args)


def _episodes(args) -> int:
    from tunnelpark_gym.learning.evaluation import (
        EVAL_FAMILIES,
        evaluate,
        markdown_table,
        summary_rows,
        write_outputs,
    )
    from tunnelpark_gym.learning.policy import PolicyUnavailable, load_policy

    for fam in args.family:
        if fam not in EVAL_FAMILIES:
            print(f"error: unknown scenario family {fam!r}; choose from {EVAL_FAMILIES}")
            return 2
    specs = ["planner"]
    policies = [load_policy("planner")]
    for name in args.policy:
        try:
            policies.append(load_policy(name))
            specs.append(name)
        except PolicyUnavailable as exc:
            print(f"note: skipping policy {name!r}: {exc}", file=sys.stderr)
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    seeds = list(range(args.seed, args.seed + args.episodes))
    results = evaluate(policies, args.family, seeds, keep_states=len(seeds))
    rows = summary_rows(results)
    table = markdown_table(rows)
    print(table)
    write_outputs(args.out, rows, results, policies, 0.5)
    (args.out / "episodes.md").write_text(table + "\n")
    (args.out / "results.md").unlink(missing_ok=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
