"""Evaluation: every policy on the same seeded scenarios, the rates and means of each
(policy, family), the evaluation table and the output files.

:func:`evaluate` runs the episodes on the task runner (:mod:`tunnelpark_gym.learning.workers`,
local processes or Ray) through the one episode runner
(:func:`tunnelpark_gym.learning.rollout.run_episode`); :func:`summarise` turns the episodes of
one (policy, family) into a row; :func:`markdown_table` and :func:`write_outputs` write them
(the pictures: :mod:`tunnelpark_gym.learning.plots`).
"""

from __future__ import annotations

import csv
import math
import shutil
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..scenarios import FAMILIES
from .policy import Policy, load_policy
from .rollout import OUTCOMES, EpisodeResult, failed_episode, run_episode
from .workers import TaskError, run_tasks

__all__ = [
    "EVAL_FAMILIES",
    "SUMMARY_FIELDS",
    "evaluate",
    "summarise",
    "summary_rows",
    "success_rate",
    "markdown_table",
    "json_ready",
    "write_outputs",
    "prepare_out",
    "check_family",
    "make_env",
]

EVAL_FAMILIES = FAMILIES  # every scenario family of the env


def make_env(policy: Policy, family: str, difficulty: float = 0.5, render_mode=None):
    """The env ``policy`` acts in for ``family`` (its env id and kwargs)."""
    import gymnasium as gym

    import tunnelpark_gym  # noqa: F401  (registers the ids)

    kwargs = dict(policy.env_kwargs)
    kwargs.update(family=family, difficulty=difficulty)
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    return gym.make(policy.env_id, **kwargs)


# ------------------------------------------------------------------------------ running
class _State:
    """A worker's policies and envs, made on first use."""

    def __init__(self, policies, difficulty: float):
        self.specs = list(policies)
        self.difficulty = difficulty
        self.policies: dict[int, Policy] = {}
        self.envs: dict[tuple[int, str], Any] = {}

    def policy(self, i: int) -> Policy:
        if i not in self.policies:
            spec = self.specs[i]
            self.policies[i] = load_policy(spec) if isinstance(spec, str) else spec
        return self.policies[i]

    def env(self, i: int, family: str):
        key = (i, family)
        if key not in self.envs:
            self.envs[key] = make_env(self.policy(i), family, self.difficulty)
        return self.envs[key]


def _init(policies, difficulty):
    return _State(policies, difficulty)


def _episode(state: _State, payload) -> EpisodeResult:
    i, family, seed, keep = payload
    pol = state.policy(i)
    return run_episode(state.env(i, family), pol, seed, family=family, keep_states=keep)


def evaluate(
    policies: Sequence[str | Policy],
    families: Sequence[str],
    seeds: Sequence[int],
    difficulty: float = 0.5,
    workers: int = 1,
    ray: str | None = None,
    keep_states: int = 4,
    progress: bool = False,
) -> list[EpisodeResult]:
    """Every policy on every family and seed; results in (policy, family, seed) order.

    ``policies``: specs for :func:`tunnelpark_gym.learning.policy.load_policy` (or :class:`Policy`
    objects; with ``workers > 1`` these reach the workers by fork, with Ray by pickling).
    ``keep_states``: the first that many seeds of each (policy, family) keep their states (for
    the trajectory pictures). An episode that raised or whose worker died is an ``error``.
    """
    for fam in families:
        check_family(fam)
    seeds = [int(s) for s in seeds]
    payloads = [
        (i, fam, s, k < keep_states)
        for i in range(len(policies))
        for fam in families
        for k, s in enumerate(seeds)
    ]
    names = [p if isinstance(p, str) else p.name for p in policies]
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(payloads), desc="episodes", unit="ep", file=sys.stderr)
    try:
        raw = run_tasks(_episode, payloads, _init, (list(policies), difficulty), workers, ray, bar)
    finally:
        if bar is not None:
            bar.close()
    out = []
    for (i, fam, s, _), res in zip(payloads, raw, strict=True):
        if isinstance(res, TaskError):
            res = failed_episode(names[i], fam, s, res.message)
        out.append(res)
    return out


def summary_rows(results: Sequence[EpisodeResult]) -> list[dict[str, Any]]:
    """:func:`summarise` of each (policy, family), in first-seen order."""
    groups: dict[tuple[str, str], list[EpisodeResult]] = {}
    for r in results:
        groups.setdefault((r.policy, r.family), []).append(r)
    return [summarise(g) for g in groups.values()]


def success_rate(
    policy: str | Policy,
    family: str,
    seeds: Sequence[int],
    difficulty: float = 0.5,
    workers: int = 1,
) -> float:
    """The fraction of ``seeds`` on which ``policy`` parks (for training scripts' validation)."""
    res = evaluate([policy], [family], seeds, difficulty, workers, keep_states=0)
    return summarise(res)["success_rate"]


def check_family(family: str) -> None:
    if family not in EVAL_FAMILIES:
        raise ValueError(f"unknown scenario family {family!r}; choose from {EVAL_FAMILIES}")


#: the columns of the evaluation table, in order (see :func:`summarise`)
SUMMARY_FIELDS = (
    "policy",
    "family",
    "episodes",
    "success_rate",
    "collision_rate",
    "timeout_rate",
    "expert_failure_rate",
    "error_rate",
    "mean_time_to_park",
    "mean_path_length",
    "mean_gear_changes",
    "mean_final_position_error",
    "mean_final_heading_error",
    "decision_ms_median",
    "decision_ms_p95",
    "track_ms_median",
    "replan_ms_p95",
    "plan_s_median",
    "mean_tracking_error",
    "success_among_planned",
)


def _mean(values: Iterable[float]) -> float:
    arr = np.array([v for v in values if v is not None and math.isfinite(v)], float)
    return float(arr.mean()) if arr.size else math.nan


def _pct(values: Sequence[float], q: float, scale: float = 1e3) -> float:
    arr = np.asarray(values, float)
    return float(np.percentile(arr, q) * scale) if arr.size else math.nan


def summarise(episodes: Sequence[EpisodeResult]) -> dict[str, Any]:
    """Rates and means over the episodes of one (policy, family).

    Rates are fractions of all episodes (errors included, so the five rates sum to 1). Means of
    time to park are over successes; path length, gear changes and final errors over episodes
    that ran (no error, no expert failure). ``decision_ms_*``: every decision's wall time (ms);
    for the expert also ``track_ms_median`` (tracking decisions), ``replan_ms_p95``
    (re-solves), ``plan_s_median`` (first plans, s), ``mean_tracking_error`` (m) and
    ``success_among_planned`` (successes over episodes whose first plan succeeded).
    """
    if not episodes:
        raise ValueError("summarise needs at least one episode")
    pol = {e.policy for e in episodes}
    fam = {e.family for e in episodes}
    if len(pol) != 1 or len(fam) != 1:
        raise ValueError(
            f"summarise takes one policy and family, got {sorted(pol)} / {sorted(fam)}"
        )
    n = len(episodes)
    counts = {o: sum(e.outcome == o for e in episodes) for o in OUTCOMES}
    ran = [e for e in episodes if e.outcome in ("success", "collision", "timeout")]
    dts = [d for e in episodes for d in e.decision_times]
    by_kind: dict[str, list[float]] = {}
    for e in episodes:
        for d, k in zip(e.decision_times, e.decision_kinds, strict=False):
            by_kind.setdefault(k, []).append(d)
    planned = [e for e in episodes if e.plan_status == "ok"]
    out = {
        "policy": pol.pop(),
        "family": fam.pop(),
        "episodes": n,
        "success_rate": counts["success"] / n,
        "collision_rate": counts["collision"] / n,
        "timeout_rate": counts["timeout"] / n,
        "expert_failure_rate": counts["expert_failure"] / n,
        "error_rate": counts["error"] / n,
        "mean_time_to_park": _mean(e.time_to_park for e in episodes if e.outcome == "success"),
        "mean_path_length": _mean(e.path_length for e in ran),
        "mean_gear_changes": _mean(float(e.gear_changes) for e in ran),
        "mean_final_position_error": _mean(e.final_position_error for e in ran),
        "mean_final_heading_error": _mean(e.final_heading_error for e in ran),
        "decision_ms_median": _pct(dts, 50),
        "decision_ms_p95": _pct(dts, 95),
        "track_ms_median": _pct(by_kind.get("track", []), 50),
        "replan_ms_p95": _pct(by_kind.get("replan", []), 95),
        "plan_s_median": _pct(by_kind.get("plan", []), 50, scale=1.0),
        "mean_tracking_error": _mean(e.tracking_error for e in episodes),
        "success_among_planned": (
            sum(e.outcome == "success" for e in planned) / len(planned) if planned else math.nan
        ),
    }
    return out


# ------------------------------------------------------------------------------ reporting
_TABLE = (
    ("policy", "policy", "{}"),
    ("family", "family", "{}"),
    ("episodes", "episodes", "{}"),
    ("success_rate", "success", "{:.1%}"),
    ("collision_rate", "collision", "{:.1%}"),
    ("timeout_rate", "time-out", "{:.1%}"),
    ("expert_failure_rate", "expert fail", "{:.1%}"),
    ("mean_time_to_park", "time to park (s)", "{:.2f}"),
    ("mean_path_length", "path (m)", "{:.2f}"),
    ("mean_gear_changes", "gear changes", "{:.2f}"),
    ("mean_final_position_error", "final pos err (m)", "{:.3f}"),
    ("mean_final_heading_error", "final head err (rad)", "{:.3f}"),
    ("decision_ms_median", "decision ms (median)", "{:.3f}"),
    ("decision_ms_p95", "decision ms (p95)", "{:.2f}"),
)


def _fmt(fmt: str, value) -> str:
    if isinstance(value, float) and not math.isfinite(value):
        return "-"
    return fmt.format(value)


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    """The evaluation table in markdown (the planner rows first, as the reference)."""
    head = "| " + " | ".join(h for _, h, _ in _TABLE) + " |"
    rule = (
        "|" + "|".join("---" if k in ("policy", "family") else "---:" for k, _, _ in _TABLE) + "|"
    )
    lines = [head, rule]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(f, r.get(k, math.nan)) for k, _, f in _TABLE) + " |")
    expert = [r for r in rows if r["policy"] in ("planner", "expert")]
    if expert:
        lines.append("")
        lines.append(
            "Planner expert: "
            + "; ".join(
                f"{r['family']}: success among planned {_fmt('{:.1%}', r['success_among_planned'])}, "
                f"tracking error {_fmt('{:.3f}', r['mean_tracking_error'])} m, "
                f"tracking {_fmt('{:.3f}', r['track_ms_median'])} ms (median), "
                f"re-solve {_fmt('{:.1f}', r['replan_ms_p95'])} ms (p95), "
                f"first plan {_fmt('{:.2f}', r['plan_s_median'])} s (median)"
                for r in expert
            )
        )
    return "\n".join(lines)


def json_ready(row: dict[str, Any]) -> dict[str, Any]:
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()
    }


def _write_csv(path: Path, rows: Sequence[dict[str, Any]], fields: Sequence[str]) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(fields), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)


def write_outputs(
    out: Path,
    rows: Sequence[dict[str, Any]],
    results: Sequence[EpisodeResult],
    policies: Sequence[Policy],
    difficulty: float,
) -> None:
    """results.md, results.csv, episodes.csv, rates.png and trajectories_<family>.png."""
    (out / "results.md").write_text(markdown_table(rows) + "\n")
    _write_csv(out / "results.csv", rows, SUMMARY_FIELDS)
    ep_rows = [r.as_row() for r in results]
    _write_csv(out / "episodes.csv", ep_rows, list(ep_rows[0]) if ep_rows else ["policy"])
    from .plots import plot_rates, plot_trajectories

    plot_rates(out / "rates.png", rows)
    for fam in dict.fromkeys(r.family for r in results):
        plot_trajectories(out / f"trajectories_{fam}.png", fam, results, policies, difficulty)


def prepare_out(out: Path | None, overwrite: bool) -> None:
    if out is None:
        return
    if out.exists():
        if not overwrite:
            raise ValueError(f"output folder {str(out)!r} exists; pass --overwrite to replace it")
        shutil.rmtree(out)
    out.mkdir(parents=True)
