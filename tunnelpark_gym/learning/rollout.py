"""The one episode runner: a :class:`~tunnelpark_gym.learning.policy.Policy` driven through one
TunnelPark episode, for demonstrations, DAgger's labelled rollouts and evaluation alike.

:func:`run_episode` drives the planner expert, learned policies and DAgger's labelled mixture
(:class:`LabelledPolicy`: every visited state labelled by the expert, the executed action the
expert's or the learner's, with optional noise) through the same loop; :func:`labelled_episode`
turns such an episode into an :class:`EpisodeRecord`, and :class:`Collector` runs many of them
on the task runner (:mod:`tunnelpark_gym.learning.workers`) with workers that keep their env,
labeller and learner warm.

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
import os
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from planners.validation import check_number, check_type

from .data import ENV_ID, Demonstrations, mix_seed
from .policy import Policy
from .workers import TaskError, TaskPool, reraise_interrupt

__all__ = [
    "OUTCOMES",
    "EpisodeResult",
    "Transitions",
    "run_episode",
    "failed_episode",
    "gear_changes",
    "path_length",
    "RolloutSettings",
    "EpisodeRecord",
    "LabelledPolicy",
    "labelled_episode",
    "records_to_demos",
    "Collector",
    "collect",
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
    truncated: bool = False

    def as_row(self) -> dict[str, Any]:
        """A flat row for CSV/JSON (decision times as median / p95 in ms)."""
        d = asdict(self)
        for key in ("states", "transitions", "decision_times", "decision_kinds", "truncated"):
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

    ``policy`` follows :class:`~tunnelpark_gym.learning.policy.Policy` (``bind``, ``reset``, ``act``,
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
                res.truncated = bool(truncated)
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
        reraise_interrupt(exc)  # ... but a Ctrl-C inside compiled code stays a stop
        res.outcome = "error"
        res.error = f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=4)}"
    res.wall_time = time.perf_counter() - t_wall
    return res


def failed_episode(policy: str, family: str, seed: int, message: str) -> EpisodeResult:
    """The record of an episode whose worker died (or that never ran)."""
    return EpisodeResult(
        policy=policy, family=family, seed=int(seed), outcome="error", error=message
    )


# ------------------------------------------------------------------ DAgger's labelled rollouts
@dataclass(frozen=True)
class RolloutSettings:
    """How the executed action is chosen at each step: the expert's with probability ``beta``
    (else the learner's; without a learner always the expert's), plus Gaussian noise of std
    ``noise`` (normalised action units, then clipped to [-1, 1]) with probability 1 (DART).
    ``family`` and ``difficulty`` of the episode (env reset options). ``label_budget`` (s):
    the episode is cut (its labelled states kept) once the expert has spent that much wall
    time on it: re-solving from the states of a lost learner can take seconds per step.
    ``shield``: the executed action (whoever chose it) goes through
    :class:`~tunnelpark_gym.learning.shield.LidarShield` with its memory, so the rollout
    visits the states a shielded policy does (stopped before an obstacle), and those are
    labelled."""

    family: str = "parallel"
    difficulty: float = 0.5
    beta: float = 1.0
    noise: float = 0.0
    label_budget: float = 60.0
    shield: bool = False

    def __post_init__(self) -> None:
        from tunnelpark_gym.scenarios import FAMILIES

        if self.family not in FAMILIES:
            raise ValueError(f"unknown scenario family {self.family!r}; choose one of {FAMILIES}")
        own = "RolloutSettings"
        check_number(own, "difficulty", self.difficulty, 0.0, 1.0)
        check_number(own, "beta", self.beta, 0.0, 1.0)
        check_number(own, "noise", self.noise, 0.0, 2.0)
        check_number(own, "label_budget", self.label_budget, lo=0, lo_open=True)
        check_type(own, "shield", self.shield, bool)


@dataclass
class EpisodeRecord:
    """One labelled episode: ``observations (T, D)``, ``labels (T, 2)`` (the expert's action at
    each visited state), ``executed (T, 2)`` (what was applied), the outcome flags and the
    expert's figures (``expert_failed``: its first plan failed, the labels are brakes and are
    not used; ``label_seconds``: wall time spent in the expert; ``cut``: stopped early by the
    label budget; ``label_counts``: the labeller's ``counts`` of the episode, when it keeps them,
    e.g. :class:`~tunnelpark_gym.learning.labeller.PlanFollowLabeller`'s labels of each kind)."""

    seed: int
    family: str
    observations: np.ndarray
    labels: np.ndarray
    executed: np.ndarray
    success: bool
    collision: bool
    truncated: bool
    expert_failed: bool
    plan_status: str
    n_replans: int
    label_seconds: float
    error: str = ""
    cut: bool = False
    label_counts: dict[str, int] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return int(self.labels.shape[0])


class LabelledPolicy(Policy):
    """DAgger's rollout policy: every visited state is labelled with ``labeller.predict(obs)``
    (the expert follows the env from any state it is in); the executed action is chosen as
    ``settings`` (:class:`RolloutSettings`) says, with draws from ``rng``. ``learner``: anything
    with SB3's ``predict(obs, deterministic=True)``. Gives up (the episode ends) when the
    expert fails or the label budget is spent; the labelled steps are kept in
    :attr:`observations`, :attr:`labels` and :attr:`executed`."""

    def __init__(self, labeller, settings: RolloutSettings, learner=None, rng=None):
        super().__init__(name="labelled")
        self.labeller = labeller
        self.settings = settings
        self.learner = learner
        self.rng = np.random.default_rng(0) if rng is None else rng
        self._shield = self._memory = None
        self.reset()

    def bind(self, env) -> None:
        if self.settings.shield:
            from .shield import LidarShield

            self._shield = LidarShield.from_env(env)

    def reset(self, seed: int | None = None) -> None:
        if self._shield is not None:
            from .shield import ShieldMemory

            self._memory = ShieldMemory()
        self.observations: list[np.ndarray] = []
        self.labels: list[np.ndarray] = []
        self.executed: list[np.ndarray] = []
        self.label_seconds = 0.0
        self.failed = self.cut = False
        self.expert_info: dict[str, Any] = {}

    def act(self, obs) -> np.ndarray:
        st = self.settings
        if self.label_seconds > st.label_budget:
            self.cut = True
            return np.zeros(2, np.float32)
        t0 = time.perf_counter()
        label, _ = self.labeller.predict(obs, deterministic=True)
        self.label_seconds += time.perf_counter() - t0
        self.expert_info = getattr(self.labeller, "info", {}) or {}
        if self.expert_info.get("expert_failed", False):
            self.failed = True
            return np.zeros(2, np.float32)
        label = np.clip(np.asarray(label, dtype=np.float32).reshape(-1), -1.0, 1.0)
        if self.learner is None or self.rng.random() < st.beta:
            act = label.copy()
        else:
            act, _ = self.learner.predict(obs, deterministic=True)
            act = np.asarray(act, dtype=np.float32).reshape(-1)
        if st.noise > 0:
            act = act + self.rng.normal(0.0, st.noise, size=act.shape).astype(np.float32)
        act = np.clip(act, -1.0, 1.0).astype(np.float32)
        if self._shield is not None:
            act, _ = self._shield.filter(obs, act, self._memory)
        self.observations.append(np.asarray(obs, dtype=np.float32))
        self.labels.append(label)
        self.executed.append(act)
        return act

    def gave_up(self) -> bool:
        return self.failed or self.cut


def _error_record(seed: int, family: str, message: str) -> EpisodeRecord:
    z = np.zeros((0, 2), np.float32)
    return EpisodeRecord(
        int(seed), family, np.zeros((0, 0), np.float32), z, z,
        False, False, False, False, "none", 0, 0.0, error=message,
    )  # fmt: skip


def labelled_episode(env, labeller, seed: int, settings: RolloutSettings, learner=None,
                     rng: np.random.Generator | None = None) -> EpisodeRecord:  # fmt: skip
    """One episode of ``env`` (reset with ``seed`` and ``settings``' family and difficulty)
    under :class:`LabelledPolicy`, as an :class:`EpisodeRecord` (``error`` set if it raised)."""
    rng = np.random.default_rng(seed) if rng is None else rng
    pol = LabelledPolicy(labeller, settings, learner, rng)
    options = {"family": settings.family, "difficulty": settings.difficulty}
    res = run_episode(env, pol, seed, settings.family, options=options, keep_states=False)
    if res.outcome == "error":
        return _error_record(seed, settings.family, (res.error or "").split("\n")[0])
    d = env.observation_space.shape[0]
    einfo = pol.expert_info
    counts = getattr(labeller, "counts", None)
    return EpisodeRecord(
        seed=int(seed),
        family=settings.family,
        observations=np.array(pol.observations, dtype=np.float32).reshape(-1, d),
        labels=np.array(pol.labels, dtype=np.float32).reshape(-1, 2),
        executed=np.array(pol.executed, dtype=np.float32).reshape(-1, 2),
        success=res.outcome == "success",
        collision=res.outcome == "collision",
        truncated=res.truncated,
        expert_failed=pol.failed,
        plan_status=str(einfo.get("plan_status", "none")),
        n_replans=int(einfo.get("n_replans", 0)),
        label_seconds=pol.label_seconds,
        cut=pol.cut,
        label_counts=(
            {str(k): int(v) for k, v in counts.items()} if isinstance(counts, dict) else {}
        ),
    )


def records_to_demos(records: Sequence[EpisodeRecord]) -> Demonstrations:
    """The labelled states of the records whose expert did not fail (one episode id each)."""
    obs, lab, ep = [], [], []
    seeds = {}
    k = 0
    for r in records:
        if r.expert_failed or r.steps == 0 or r.error:
            continue
        obs.append(r.observations)
        lab.append(r.labels)
        ep.append(np.full(r.steps, k, dtype=np.int64))
        seeds[k] = r.seed
        k += 1
    if not obs:
        d = max((r.observations.shape[1] for r in records if r.observations.ndim == 2), default=0)
        return Demonstrations.empty(d)
    return Demonstrations(np.concatenate(obs), np.concatenate(lab), np.concatenate(ep), seeds)


class _LabelWorker:
    """A worker's env, labeller and the learner it last loaded (by path and mtime)."""

    def __init__(self, env_kwargs: dict[str, Any], labeller_factory: Callable | None):
        import multiprocessing as mp

        import gymnasium as gym

        if mp.current_process().name != "MainProcess":  # a worker process: one torch thread
            import torch

            torch.set_num_threads(1)
        self.env = gym.make(ENV_ID, **env_kwargs)
        if labeller_factory is None:
            from .labeller import expert_labeller as labeller_factory
        self.labeller = labeller_factory(self.env)
        self.learner = None
        self.learner_key: tuple[str, float] | None = None

    def learner_at(self, path: str | None):
        if path is None:
            return None
        key = (path, os.path.getmtime(path))
        if key != self.learner_key:
            from .model import load_ppo

            self.learner = load_ppo(path)
            self.learner_key = key
        return self.learner


def _label_init(env_kwargs, labeller_factory) -> _LabelWorker:
    return _LabelWorker(env_kwargs, labeller_factory)


def _label_task(worker: _LabelWorker, payload) -> EpisodeRecord:
    seed, settings, rng_seed, path = payload
    learner = worker.learner_at(path)
    rng = np.random.default_rng(rng_seed)
    return labelled_episode(worker.env, worker.labeller, seed, settings, learner, rng)


class Collector:
    """Labelled rollouts (:func:`labelled_episode`) on ``workers`` workers of the task runner
    (:class:`~tunnelpark_gym.learning.workers.TaskPool`; 1: this process).

    ``Collector(workers, env_kwargs=None, expert_factory=None, task_timeout=300, backend=
    "local", address=None)``; use as a context manager or call :meth:`close`. The workers are
    started once and keep their env, labeller (and its built solvers) across :meth:`run` calls
    (DAgger's rounds). An episode that runs longer than ``task_timeout`` seconds of wall time
    (a solver call of the expert that does not return) has its worker killed and replaced: it
    is lost and reported (``error``), the others go on. ``expert_factory(env)`` builds the
    labeller (default: :class:`tunnelpark_gym.expert.PlannerExpert`); with ``workers > 1`` it
    must be picklable (a module-level function or a ``functools.partial`` of one).
    """

    def __init__(
        self,
        workers: int | None = 1,
        env_kwargs: dict[str, Any] | None = None,
        expert_factory: Callable | None = None,
        task_timeout: float = 300.0,
        backend: str = "local",
        address: str | None = None,
    ):
        self.env_kwargs = dict(env_kwargs or {})
        self.expert_factory = expert_factory
        self.pool = TaskPool(
            _label_init, (self.env_kwargs, expert_factory), workers, backend, address,
            task_timeout,
        )  # fmt: skip
        self.workers = self.pool.workers
        self.task_timeout = task_timeout

    def __enter__(self) -> Collector:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.pool.close()

    def run(
        self,
        tasks: Sequence[tuple[int, RolloutSettings]],
        learner_path: str | os.PathLike | None = None,
        rng_seed: int = 0,
        progress: bool = True,
        desc: str = "rollouts",
    ) -> list[EpisodeRecord]:
        """The episodes ``tasks`` = [(env seed, settings), ...] with the learner saved at
        ``learner_path`` (None: the expert drives), each episode's draws from a generator
        seeded by ``(rng_seed, env seed)``. Records in the order of ``tasks``; an episode that
        raised, timed out or whose worker died has ``error`` set and no steps. Raises
        :class:`~tunnelpark_gym.learning.workers.Interrupted` on SIGINT / SIGTERM."""
        from tqdm import tqdm

        path = None if learner_path is None else str(learner_path)
        if path is not None and not os.path.isfile(path):
            raise FileNotFoundError(f"learner {path!r} does not exist")
        payloads = [(seed, st, mix_seed(rng_seed, seed), path) for seed, st in tasks]
        bar = tqdm(total=len(tasks), desc=desc, disable=not progress, file=sys.stderr)
        try:
            raw = self.pool.map(_label_task, payloads, bar)
        finally:
            bar.close()
        return [
            _error_record(seed, st.family, r.message.split("\n")[0])
            if isinstance(r, TaskError)
            else r
            for (seed, st), r in zip(tasks, raw, strict=True)
        ]


def collect(
    tasks: Sequence[tuple[int, RolloutSettings]],
    learner_path: str | os.PathLike | None = None,
    workers: int = 1,
    env_kwargs: dict[str, Any] | None = None,
    rng_seed: int = 0,
    expert_factory: Callable | None = None,
    progress: bool = True,
    desc: str = "rollouts",
) -> list[EpisodeRecord]:
    """One :meth:`Collector.run` with a collector made for it (see :class:`Collector`)."""
    with Collector(workers, env_kwargs, expert_factory) as c:
        return c.run(tasks, learner_path, rng_seed, progress, desc)
