"""Evaluation: every policy on the same seeded scenarios and on the same case files, the rates
and means of each (policy, family), the evaluation table and the output files.

:func:`evaluate` runs the episodes on the task runner (:mod:`tunnelpark_gym.learning.workers`,
local processes or Ray) through the one episode runner
(:func:`tunnelpark_gym.learning.rollout.run_episode`); :func:`summarise` turns the episodes of
one (policy, family) into a row; :func:`markdown_table` and :func:`write_outputs` write them
(the pictures: :mod:`tunnelpark_gym.learning.plots`). :func:`evaluate_batched` runs one
policy's deterministic episodes all at once in the batched env, for validation inside training
loops (the lean PPO loop, DAgger's rounds): the same episodes, without the task runner.

Case files (TPCAP format, :func:`planners.cases.load_case`) are evaluated like a family: a
:class:`CaseSet` (:func:`case_sets` makes them from folders, files or shipped set names) is a
family label and its cases; every policy drives each case once, from the case's start (the
env's ``reset`` option ``"scenario"``: the case in its local frame), case k of a set with
seed ``case_seed + k``; the episodes' ``scenario`` is the case's file name.
"""

from __future__ import annotations

import csv
import math
import os
import shutil
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from planners.cases import SHIPPED_SETS, benchmark_dir, list_cases
from planners.datatypes import Scenario

from .. import MAX_EPISODE_STEPS
from ..scenarios import FAMILIES, PUBLIC_FAMILIES, load_scenario, public_cases
from .policy import Policy, load_policy
from .rollout import OUTCOMES, EpisodeResult, failed_episode, run_episode
from .workers import TaskError, run_tasks

__all__ = [
    "EVAL_FAMILIES",
    "CASE_SET_NAMES",
    "SUMMARY_FIELDS",
    "CaseSet",
    "case_sets",
    "evaluate",
    "evaluate_batched",
    "summarise",
    "summary_rows",
    "success_rate",
    "markdown_table",
    "json_ready",
    "write_outputs",
    "write_csv",
    "write_trajectories",
    "prepare_out",
    "check_family",
    "make_env",
]

EVAL_FAMILIES = FAMILIES  # every scenario family of the env


def make_env(
    policy: Policy,
    family: str | None,
    difficulty: float = 0.5,
    render_mode=None,
    max_episode_steps: int | None = None,
):
    """The env ``policy`` acts in for ``family`` (its env id and kwargs; ``family`` None: the
    env's default, for episodes whose scenario is given at reset). ``max_episode_steps``: the
    step limit (None: the registration's, 600)."""
    import gymnasium as gym

    import tunnelpark_gym  # noqa: F401  (registers the ids)

    kwargs = dict(policy.env_kwargs)
    kwargs["difficulty"] = difficulty
    if family is not None:
        kwargs["family"] = family
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = int(max_episode_steps)
    return gym.make(policy.env_id, **kwargs)


# ------------------------------------------------------------------------------ case files
#: shipped case sets that :func:`case_sets` takes by name ("liom" is the folder "liom115")
CASE_SET_NAMES = tuple(dict.fromkeys(PUBLIC_FAMILIES + SHIPPED_SETS))


@dataclass(frozen=True)
class CaseSet:
    """Case files evaluated like a family: ``label`` (the family column) and ``cases`` (case
    file paths, or :class:`~planners.datatypes.Scenario` objects used as they are)."""

    label: str
    cases: tuple[str | Scenario, ...]

    def __post_init__(self) -> None:
        if not self.label or not isinstance(self.label, str):
            raise ValueError(f"a case set needs a label, got {self.label!r}")
        if not self.cases:
            raise ValueError(f"case set {self.label!r} holds no cases")

    def names(self) -> list[str]:
        """The scenario column of each case: the file's name (the path as given where two
        files of the set share a name; a Scenario's own name)."""
        base = [Path(c).name if isinstance(c, str) else c.name for c in self.cases]
        twice = {n for n in base if base.count(n) > 1}
        return [
            (str(c) if isinstance(c, str) else f"{n}#{k}") if n in twice else n
            for k, (n, c) in enumerate(zip(base, self.cases, strict=True))
        ]


def _check_case(path: str) -> None:
    """Parse the case file now (cached for the episodes); errors name the file."""
    try:
        load_scenario(path)
    except OSError as exc:
        raise ValueError(f"case file {path!r} cannot be read: {exc.strerror or exc}") from None


def case_sets(
    specs: Sequence[str | os.PathLike | Scenario], taken: Sequence[str] = ()
) -> list[CaseSet]:
    """Case sets from ``specs``: a folder is a set of every ``*.csv`` in it (natural order),
    labelled by the folder's name; files (and Scenario objects) given one by one form the set
    ``"cases"``; a word of :data:`CASE_SET_NAMES` that is not a path is a shipped set
    (``"tpcap"``, ``"liom"``, ``"liom115"``, ``"lot"``), labelled by that word. A label that is
    in ``taken`` (the families of the same evaluation) or repeats gets ``-cases`` / ``-2``.

    Every file is read here: a missing path, an empty folder or an unreadable case file raise
    ``ValueError`` naming it (the messages of :func:`planners.cases.load_case`)."""
    groups: list[tuple[str, list]] = []
    loose: list = []
    for spec in specs:
        if isinstance(spec, Scenario):
            if not loose:
                groups.append(("cases", loose))
            loose.append(spec)
            continue
        text = os.fspath(spec)
        p = Path(text)
        if p.is_dir():
            files = [str(f) for f in list_cases(p)]
            groups.append((p.resolve().name, files))
        elif not p.exists() and text in CASE_SET_NAMES:
            found = (
                public_cases(text) if text in PUBLIC_FAMILIES else list_cases(benchmark_dir(text))
            )
            groups.append((text, [str(f) for f in found]))
        else:
            if not loose:
                groups.append(("cases", loose))
            loose.append(text)
    used = set(taken)
    out = []
    for label, items in groups:
        for c in items:
            if isinstance(c, str):
                _check_case(c)
        base = label if label not in used else f"{label}-cases"
        lab, n = base, 2
        while lab in used:
            lab, n = f"{base}-{n}", n + 1
        used.add(lab)
        out.append(CaseSet(lab, tuple(items)))
    return out


def _as_case_sets(cases, families: Sequence[str]) -> list[CaseSet]:
    sets = [c for c in cases if isinstance(c, CaseSet)]
    rest = [c for c in cases if not isinstance(c, CaseSet)]
    taken = list(families) + [c.label for c in sets]
    if len(set(taken)) != len(taken):
        raise ValueError(f"family and case set labels must differ, got {taken}")
    return sets + (case_sets(rest, taken) if rest else [])


# ------------------------------------------------------------------------------ running
class _State:
    """A worker's policies and envs, made on first use."""

    def __init__(self, policies, difficulty: float, max_episode_steps: int | None = None):
        self.specs = list(policies)
        self.difficulty = difficulty
        self.max_episode_steps = max_episode_steps
        self.policies: dict[int, Policy] = {}
        self.envs: dict[tuple[int, str | None], Any] = {}

    def policy(self, i: int) -> Policy:
        if i not in self.policies:
            spec = self.specs[i]
            self.policies[i] = load_policy(spec) if isinstance(spec, str) else spec
        return self.policies[i]

    def env(self, i: int, family: str | None):
        """Policy ``i``'s env of ``family`` (None: the env that case episodes reset into)."""
        key = (i, family)
        if key not in self.envs:
            self.envs[key] = make_env(
                self.policy(i), family, self.difficulty, max_episode_steps=self.max_episode_steps
            )
        return self.envs[key]


def _init(policies, difficulty, max_episode_steps=None):
    return _State(policies, difficulty, max_episode_steps)


def _episode(state: _State, payload) -> EpisodeResult:
    """``(policy index, family label, seed, keep states, case, name)``: ``case`` None draws a
    scenario of the family; else the case (path or Scenario) is the episode's scenario, from
    its start, and ``name`` its scenario column."""
    i, family, seed, keep, case, name = payload
    pol = state.policy(i)
    if case is None:
        return run_episode(state.env(i, family), pol, seed, family=family, keep_states=keep)
    res = run_episode(
        state.env(i, None), pol, seed, family=family, options={"scenario": case},
        keep_states=keep,
    )  # fmt: skip
    res.scenario = name
    return res


def evaluate(
    policies: Sequence[str | Policy],
    families: Sequence[str],
    seeds: Sequence[int],
    difficulty: float = 0.5,
    workers: int = 1,
    ray: str | None = None,
    keep_states: int = 4,
    progress: bool = False,
    cases: Sequence[CaseSet | str | os.PathLike | Scenario] = (),
    case_seed: int | None = None,
    max_episode_steps: int | None = None,
) -> list[EpisodeResult]:
    """Every policy on every family and seed, then on every case; results in (policy,
    family, seed) order, each policy's case sets after its families.

    ``policies``: specs for :func:`tunnelpark_gym.learning.policy.load_policy` (or :class:`Policy`
    objects; with ``workers > 1`` these reach the workers by fork, with Ray by pickling).
    ``cases``: :class:`CaseSet` objects, or folders / files / shipped set names / Scenario
    objects for :func:`case_sets`; each case once per policy, from its start, case k of a set
    with seed ``case_seed + k`` (default: the first of ``seeds``, else 0).
    ``keep_states``: the first that many seeds of each (policy, family) (cases of each case
    set) keep their states (for the trajectory pictures). ``max_episode_steps``: the step
    limit of every episode (None: the registration's, 600). An episode that raised or whose
    worker died is an ``error``.
    """
    for fam in families:
        check_family(fam)
    if max_episode_steps is not None and (
        isinstance(max_episode_steps, bool) or int(max_episode_steps) != max_episode_steps
        or max_episode_steps < 1
    ):  # fmt: skip
        raise ValueError(f"max_episode_steps must be an integer >= 1, got {max_episode_steps!r}")
    sets = _as_case_sets(cases, families)
    seeds = [int(s) for s in seeds]
    if case_seed is None:
        case_seed = seeds[0] if seeds else 0
    payloads = []
    for i in range(len(policies)):
        for fam in families:
            payloads += [(i, fam, s, k < keep_states, None, "") for k, s in enumerate(seeds)]
        for cs in sets:
            payloads += [
                (i, cs.label, int(case_seed) + k, k < keep_states, case, name)
                for k, (case, name) in enumerate(zip(cs.cases, cs.names(), strict=True))
            ]
    names = [p if isinstance(p, str) else p.name for p in policies]
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(payloads), desc="episodes", unit="ep", file=sys.stderr)
    init_args = (list(policies), difficulty, max_episode_steps)
    try:
        raw = run_tasks(_episode, payloads, _init, init_args, workers, ray, bar)
    finally:
        if bar is not None:
            bar.close()
    out = []
    for (i, fam, s, _, _, name), res in zip(payloads, raw, strict=True):
        if isinstance(res, TaskError):
            res = failed_episode(names[i], fam, s, res.message)
            res.scenario = name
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


def write_csv(path: Path, rows: Sequence[dict[str, Any]], fields: Sequence[str]) -> None:
    """``rows`` as CSV with the columns ``fields`` (other keys left out)."""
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
    cases: Sequence[CaseSet] = (),
) -> None:
    """results.md, results.csv, episodes.csv, rates.png and trajectories_<family>.png (case
    sets ``cases`` included: their label is the family)."""
    (out / "results.md").write_text(markdown_table(rows) + "\n")
    write_csv(out / "results.csv", rows, SUMMARY_FIELDS)
    ep_rows = [r.as_row() for r in results]
    write_csv(out / "episodes.csv", ep_rows, list(ep_rows[0]) if ep_rows else ["policy"])
    from .plots import plot_rates

    plot_rates(out / "rates.png", rows)
    write_trajectories(out, results, policies, difficulty, cases)


def write_trajectories(
    out: Path,
    results: Sequence[EpisodeResult],
    policies: Sequence[Policy],
    difficulty: float,
    cases: Sequence[CaseSet] = (),
    suffix: str = "",
) -> list[Path]:
    """``trajectories_<family><suffix>.png`` for each family of ``results`` (each case set of
    ``cases`` too: its first cases); labels that are neither are skipped. Returns the paths."""
    from .plots import plot_case_trajectories, plot_trajectories

    by_label = {c.label: c for c in cases}
    written = []
    for fam in dict.fromkeys(r.family for r in results):
        path = out / f"trajectories_{_safe(fam)}{suffix}.png"
        if fam in by_label:
            plot_case_trajectories(path, by_label[fam], results, policies)
        elif fam in EVAL_FAMILIES:
            plot_trajectories(path, fam, results, policies, difficulty)
        else:
            continue
        if path.is_file():
            written.append(path)
    return written


def _safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)


def prepare_out(out: Path | None, overwrite: bool) -> None:
    if out is None:
        return
    if out.exists():
        if not overwrite:
            raise ValueError(f"output folder {str(out)!r} exists; pass --overwrite to replace it")
        shutil.rmtree(out)
    out.mkdir(parents=True)


def evaluate_batched(
    policy, families, difficulty: float, seeds, max_steps: int = MAX_EPISODE_STEPS
) -> dict:
    """Deterministic episodes of ``policy`` (an SB3 policy) on the given seeds, one batched env
    car per (family, seed): episode ``j`` of family ``f`` resets with ``seeds[j]``, exactly as
    ``experiments.evaluate`` does with one env each. Returns success / collision / time-out
    rates per family and overall."""
    import torch

    from tunnelpark_gym.vector import TunnelParkVectorEnv

    fams = [f for f in families for _ in seeds]
    all_seeds = [int(s) for _ in families for s in seeds]
    env = TunnelParkVectorEnv(len(fams), family=fams, difficulty=difficulty,
                              max_episode_steps=max_steps)  # fmt: skip
    obs, _ = env.reset(seed=all_seeds)
    n = len(fams)
    outcome = np.zeros(n, dtype=np.int64)  # 0 running, 1 parked, 2 collision, 3 time-out
    returns = np.zeros(n)
    start = np.ones(n, dtype=bool)  # SB3's episode_start: True on an episode's first step
    state = None  # SB3's recurrent state, handed back (a shielded checkpoint's memory)
    while (outcome == 0).any():
        with torch.no_grad():
            act, state = policy.predict(obs, state=state, episode_start=start, deterministic=True)
        obs, rew, term, trunc, info = env.step(act)
        returns += np.where(outcome == 0, rew, 0.0)
        start = term | trunc
        done = start & (outcome == 0)
        if done.any():
            fin = info["final_info"]
            ok = np.asarray(fin["is_success"], dtype=bool)
            col = np.asarray(fin["collision"], dtype=bool)
            outcome[done & ok] = 1
            outcome[done & ~ok & col] = 2
            outcome[done & ~ok & ~col] = 3
    env.close()
    res: dict[str, Any] = {}
    fam_arr = np.array(fams)
    for f in [*families, "all"]:
        m = np.ones(n, bool) if f == "all" else fam_arr == f
        k = int(m.sum())
        res[f] = {
            "episodes": k,
            "success": float((outcome[m] == 1).mean()),
            "collision": float((outcome[m] == 2).mean()),
            "timeout": float((outcome[m] == 3).mean()),
            "mean_reward": float(returns[m].mean()),
        }
    return res
