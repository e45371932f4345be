"""Decision times of the planner expert when tracking and when answering from off-plan states.

    python -m experiments.bench_expert [--family F ...] [--episodes 20] [--seed 0]
        [--push-at 15] [--push-steps 4] [--push-scale 0.5] [--workers 1] [--json]

Each episode: the expert drives; at step ``--push-at`` a "learner" takes over for
``--push-steps`` steps with uniform random actions of at most ``--push-scale`` (normalised;
drawn from ``np.random.default_rng(seed)``), as DAgger's rollouts do; then the expert answers
from wherever the car is. Printed per family: the decision times (ms) of tracking decisions,
of checks (closed-loop predictions from a deviated state) and of re-solves (median / p95 /
max; re-solves also split by whether the car was moving, faster than 0.05 m/s, or standing),
of both together (every decision from an off-plan state), which re-solve rung answered
(and the share answered by the certified rungs keep / rejoin / recover / slow, without an OCP), the
median time of each rung's attempts by outcome, and how often the expert still parked (among
episodes whose first plan succeeded and whose push itself did not end the episode).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from collections.abc import Sequence

import numpy as np

from tunnelpark_gym.learning.workers import TaskError, run_tasks

__all__ = ["main", "push_episode"]


def _init(difficulty):
    import gymnasium as gym

    import tunnelpark_gym  # noqa: F401
    from tunnelpark_gym.expert import PlannerExpert

    PlannerExpert.prepare()
    return {"gym": gym, "difficulty": difficulty, "envs": {}}


def push_episode(state, payload) -> dict:
    """One pushed episode (see the module docstring): decision kinds/times, rungs, outcome."""
    from tunnelpark_gym.expert import PlannerExpert

    family, seed, push_at, push_steps, scale = payload
    envs = state["envs"]
    if family not in envs:
        envs[family] = state["gym"].make(
            "TunnelPark-v0", family=family, difficulty=state["difficulty"]
        )
    env = envs[family]
    expert = PlannerExpert(env)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    kinds, times, rungs, errs, why = [], [], [], [], []
    outcome, pushed_end = "timeout", False
    speeds = []
    for k in range(600):
        speeds.append(abs(float(env.unwrapped.state[3])))
        action, _ = expert.predict(obs)
        ei = expert.info
        kinds.append(ei["decision"])
        times.append(ei["decision_time"])
        if ei["decision"] == "replan":
            rungs.append(ei["rung"] or "failed")
            why.extend((r, w, dt) for r, w, dt in expert.attempts())
        if ei["expert_failed"]:
            outcome = "expert_failure"
            break
        errs.append(ei["tracking_error"])
        if push_at <= k < push_at + push_steps:
            action = rng.uniform(-scale, scale, 2).astype(np.float32)
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            outcome = (
                "success"
                if info["is_success"]
                else ("collision" if info["collision"] else "timeout")
            )
            pushed_end = k < push_at + push_steps
            break
    return {
        "family": family,
        "seed": seed,
        "outcome": outcome,
        "ended_in_push": pushed_end,
        "kinds": kinds,
        "times": times,
        "speeds": speeds[: len(kinds)],
        "rungs": rungs,
        "attempts": why,
        "tracking_error": float(np.nanmean(errs)) if errs else float("nan"),
    }


def _stats(values: Sequence[float]) -> dict:
    arr = np.asarray(values, float) * 1e3
    if arr.size == 0:
        return {"n": 0}
    return {
        "n": int(arr.size),
        "median_ms": float(np.median(arr)),
        "p95_ms": float(np.percentile(arr, 95)),
        "max_ms": float(arr.max()),
    }


def _attempt_ms(attempts) -> dict:
    """Median wall time (ms) of each (rung, outcome) of the re-solve attempts."""
    by: dict[str, list[float]] = {}
    for rung, what, dt in attempts:
        by.setdefault(f"{rung}: {what}", []).append(dt)
    return {k: round(float(np.median(v)) * 1e3, 1) for k, v in sorted(by.items())}


def _share(rungs: Sequence[str], which: Sequence[str]) -> float:
    """The fraction of re-solve decisions answered by one of ``which`` (NaN if none)."""
    return sum(r in which for r in rungs) / len(rungs) if rungs else float("nan")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.bench_expert", description=__doc__.split("\n")[0]
    )
    ap.add_argument(
        "--family", nargs="+", default=["perpendicular", "parallel", "angled", "cluttered"]
    )
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--difficulty", type=float, default=0.5)
    ap.add_argument("--push-at", type=int, default=15, help="step at which the push starts")
    ap.add_argument("--push-steps", type=int, default=4, help="steps of random actions")
    ap.add_argument("--push-scale", type=float, default=0.5, help="largest |action| of the push")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--json", action="store_true", help="one JSON line per family")
    args = ap.parse_args(argv)
    payloads = [
        (f, s, args.push_at, args.push_steps, args.push_scale)
        for f in args.family
        for s in range(args.seed, args.seed + args.episodes)
    ]
    from tqdm.auto import tqdm

    with tqdm(total=len(payloads), desc="pushed episodes", file=sys.stderr) as bar:
        res = run_tasks(push_episode, payloads, _init, (args.difficulty,), args.workers, None, bar)
    for fam in args.family:
        rs = [r for r in res if not isinstance(r, TaskError) and r["family"] == fam]
        by_kind: dict[str, list[float]] = {}
        for r in rs:
            for k, t, v in zip(r["kinds"], r["times"], r["speeds"], strict=True):
                by_kind.setdefault(k, []).append(t)
                if k == "replan":
                    by_kind.setdefault(
                        "replan_moving" if v > 0.05 else "replan_at_rest", []
                    ).append(t)
        eligible = [r for r in rs if r["outcome"] != "expert_failure" and not r["ended_in_push"]]
        row = {
            "family": fam,
            "episodes": len(rs),
            "errors": sum(isinstance(r, TaskError) for r in res),
            "track": _stats(by_kind.get("track", [])),
            "check": _stats(by_kind.get("check", [])),
            "replan": _stats(by_kind.get("replan", [])),
            "replan_moving": _stats(by_kind.get("replan_moving", [])),
            "replan_at_rest": _stats(by_kind.get("replan_at_rest", [])),
            "plan": _stats(by_kind.get("plan", [])),
            "rungs": dict(Counter(x for r in rs for x in r["rungs"])),
            "attempts": dict(Counter(f"{a[0]}: {a[1]}" for r in rs for a in r["attempts"])),
            "attempt_ms": _attempt_ms([a for r in rs for a in r["attempts"]]),
            "certified_share": _share(
                [x for r in rs for x in r["rungs"]], ("keep", "rejoin", "slow", "recover")
            ),
            "off_plan": _stats(by_kind.get("check", []) + by_kind.get("replan", [])),
            "recovered": sum(r["outcome"] == "success" for r in eligible),
            "eligible": len(eligible),
            "ended_in_push": sum(r["ended_in_push"] for r in rs),
            "mean_tracking_error": float(np.nanmean([r["tracking_error"] for r in rs])),
        }
        if args.json:
            print(json.dumps(row))
        else:

            def fmt(s):
                return (
                    "-"
                    if not s.get("n")
                    else f"{s['median_ms']:.2f} / {s['p95_ms']:.1f} / {s['max_ms']:.0f} ms (n={s['n']})"
                )

            print(
                f"{fam}: track {fmt(row['track'])}; check {fmt(row['check'])}; "
                f"re-solve {fmt(row['replan'])} (moving {fmt(row['replan_moving'])}, "
                f"standing {fmt(row['replan_at_rest'])}); off-plan (check or re-solve) {fmt(row['off_plan'])}; "
                f"rungs {row['rungs']} ({row['certified_share']:.0%} without an OCP); "
                f"attempts (median ms) {row['attempt_ms']}; parked after the push "
                f"{row['recovered']}/{row['eligible']} (push itself ended {row['ended_in_push']})"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
