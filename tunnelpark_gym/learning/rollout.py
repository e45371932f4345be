"""Episodes of TunnelPark under one policy, their outcomes and the metrics of an evaluation.

One loop drives the planner expert and learned policies alike (:func:`run_episode`, through the
:class:`experiments.policies.Policy` interface); :func:`summarise` turns the episodes of one
(policy, family) into the rates and means of the evaluation table. Both the demonstration
generator and the evaluation use them.

Outcomes (:data:`OUTCOMES`), exactly one per episode:

* ``success``: terminated with ``info["is_success"]`` (parked);
* ``collision``: terminated with ``info["collision"]``;
* ``timeout``: truncated by the step limit;
* ``expert_failure``: the policy gave up before acting to the end (the planner expert when its
  first plan fails: the planner's status is kept in ``plan_status``);
* ``error``: the episode raised (or its worker died); the message is kept in ``error``.

Units: metres, seconds, radians.
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "OUTCOMES",
    "EpisodeResult",
    "Transitions",
    "run_episode",
    "failed_episode",
    "summarise",
    "SUMMARY_FIELDS",
    "gear_changes",
    "path_length",
]

OUTCOMES = ("success", "collision", "timeout", "expert_failure", "error")


@dataclass
class Transitions:
    """What a dataset keeps of an episode: N+1 observations, N actions/rewards/flags and N+1
    info rows (the reset's first), each info row a flat dict of numbers."""

    observations: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    rewards: list = field(default_factory=list)
    terminations: list = field(default_factory=list)
    truncations: list = field(default_factory=list)
    infos: list = field(default_factory=list)


@dataclass
class EpisodeResult:
    """One episode of one policy on one seeded scenario (JSON-ready apart from ``states`` and
    ``transitions``).

    ``time_to_park`` (s) is the env time at the parking step (NaN unless ``success``);
    ``path_length`` (m) the travel of P; ``gear_changes`` the sign changes of v (ignoring
    |v| <= 1 mm/s); ``final_position_error`` (m) and ``final_heading_error`` (rad, absolute) at
    the last state; ``decision_times`` (s) the wall time of every ``act`` call;
    ``decision_kinds`` what each decision was for the expert ("plan", "track", "replan",
    "failed"; empty for learned policies); ``tracking_error`` (m) the expert's mean distance
    to its plan; ``plan_status`` / ``planned_tf`` (s) / ``n_replans`` / ``plan_margin`` (m, the
    first plan's extra clearance) for the expert.
    """

    policy: str
    family: str
    seed: int
    outcome: str
    steps: int = 0
    episode_time: float = 0.0
    time_to_park: float = math.nan
    path_length: float = 0.0
    gear_changes: int = 0
    final_position_error: float = math.nan
    final_heading_error: float = math.nan
    episode_return: float = 0.0
    decision_times: list[float] = field(default_factory=list)
    decision_kinds: list[str] = field(default_factory=list)
    tracking_error: float = math.nan
    plan_status: str | None = None
    planned_tf: float = math.nan
    n_replans: int = 0
    plan_margin: float = math.nan
    scenario: str = ""
    error: str | None = None
    wall_time: float = 0.0
    states: np.ndarray | None = None
    transitions: Transitions | None = None

    def as_row(self) -> dict[str, Any]:
        """A flat row for CSV/JSON (decision times as median / p95 in ms)."""
        d = asdict(self)
        for key in ("states", "transitions", "decision_times", "decision_kinds"):
            d.pop(key)
        dts = np.asarray(self.decision_times, float) * 1e3
        d["decision_ms_median"] = float(np.median(dts)) if dts.size else math.nan
        d["decision_ms_p95"] = float(np.percentile(dts, 95)) if dts.size else math.nan
        return d


def path_length(states: np.ndarray) -> float:
    """Travel of P (m) along ``states`` (K, >=2)."""
    s = np.asarray(states, float)
    return float(np.sum(np.hypot(np.diff(s[:, 0]), np.diff(s[:, 1])))) if len(s) > 1 else 0.0


def gear_changes(v: np.ndarray, v_eps: float = 1e-3) -> int:
    """Sign changes of the speed ``v`` (m/s), ignoring samples with ``|v| <= v_eps``."""
    v = np.asarray(v, float)
    s = np.sign(v[np.abs(v) > v_eps])
    return int(np.count_nonzero(s[1:] != s[:-1]))


_INFO_KEYS = ("is_success", "collision", "t", "speed", "distance", "heading_error")


def _info_row(info: dict, extra: dict | None) -> dict[str, Any]:
    row = {k: info[k] for k in _INFO_KEYS}
    row["state"] = np.asarray(info["state"], np.float64)
    if extra:
        row.update(extra)
    return row


def run_episode(
    env,
    policy,
    seed: int,
    family: str = "",
    options: dict | None = None,
    record: bool = False,
    keep_states: bool = True,
    frame_hook=None,
) -> EpisodeResult:
    """Roll ``policy`` out in ``env`` from ``env.reset(seed=seed, options=options)`` to the end.

    ``policy`` follows :class:`experiments.policies.Policy` (``bind``, ``reset``, ``act``,
    ``step_info``, ``gave_up``). ``record`` keeps the :class:`Transitions` (with the expert's
    per-step numbers in the info rows); ``keep_states`` the true states (K, 5);
    ``frame_hook(env)`` is called after the reset and after every step (videos).
    Exceptions inside the episode become an ``error`` outcome; nothing is raised.
    """
    t_wall = time.perf_counter()
    name = getattr(policy, "name", type(policy).__name__)
    res = EpisodeResult(policy=name, family=family, seed=int(seed), outcome="error")
    try:
        policy.bind(env)
        obs, info = env.reset(seed=int(seed), options=options)
        policy.reset(seed=int(seed))
        res.scenario = str(info.get("scenario", ""))
        states = [np.asarray(info["state"], float)]
        trans = Transitions() if record else None
        if trans is not None:
            trans.observations.append(obs)
        if frame_hook is not None:
            frame_hook(env)
        dts, kinds, trk = [], [], []
        first_extra = None
        ret = 0.0
        while True:
            t0 = time.perf_counter()
            action = policy.act(obs)
            dts.append(time.perf_counter() - t0)
            extra = policy.step_info()
            if extra:
                kinds.append(str(extra.get("decision", "")))
                te = extra.get("tracking_error", math.nan)
                if te is not None and math.isfinite(te):
                    trk.append(float(te))
                res.plan_status = extra.get("plan_status", res.plan_status)
                res.planned_tf = float(extra.get("planned_tf", res.planned_tf))
                res.n_replans = int(extra.get("n_replans", res.n_replans))
                res.plan_margin = float(extra.get("plan_margin", res.plan_margin))
            if trans is not None and first_extra is None:
                first_extra = policy.dataset_info(extra)
                trans.infos.append(_info_row(info, first_extra))
            if policy.gave_up():
                res.outcome = "expert_failure"
                break
            obs, reward, terminated, truncated, info = env.step(action)
            ret += float(reward)
            states.append(np.asarray(info["state"], float))
            if trans is not None:
                trans.observations.append(obs)
                trans.actions.append(np.asarray(action, np.float32))
                trans.rewards.append(float(reward))
                trans.terminations.append(bool(terminated))
                trans.truncations.append(bool(truncated))
                trans.infos.append(_info_row(info, policy.dataset_info(policy.step_info())))
            if frame_hook is not None:
                frame_hook(env)
            if terminated or truncated:
                if info["is_success"]:
                    res.outcome = "success"
                    res.time_to_park = float(info["t"])
                elif info["collision"]:
                    res.outcome = "collision"
                else:
                    res.outcome = "timeout" if truncated else "collision"
                break
        st = np.array(states)
        res.steps = len(st) - 1
        res.episode_time = float(info["t"])
        res.path_length = path_length(st)
        res.gear_changes = gear_changes(st[:, 3])
        res.final_position_error = float(info["distance"])
        res.final_heading_error = abs(float(info["heading_error"]))
        res.episode_return = ret
        res.decision_times = dts
        res.decision_kinds = kinds
        res.tracking_error = float(np.mean(trk)) if trk else math.nan
        res.states = st if keep_states else None
        res.transitions = trans
    except Exception as exc:  # an episode that raises is an outcome, reported with its message
        res.outcome = "error"
        res.error = f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=4)}"
    res.wall_time = time.perf_counter() - t_wall
    return res


def failed_episode(policy: str, family: str, seed: int, message: str) -> EpisodeResult:
    """The record of an episode whose worker died (or that never ran)."""
    return EpisodeResult(
        policy=policy, family=family, seed=int(seed), outcome="error", error=message
    )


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
