"""The planner expert as a policy: :class:`PlannerExpert`, with the stable-baselines3 style
``predict`` interface, over one env, a list of envs or a vector env in this process."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from planners.datatypes import PlanResult
from planners.session import PlanningSession

from .config import REPLAN_RUNGS, SOLVE_RUNGS, ExpertConfig
from .reference import Reference
from .tracker import Tracker

__all__ = ["PlannerExpert"]


class PlannerExpert:
    """The full tunnel OCP planner as a policy of ``TunnelPark-v0`` / ``TunnelParkGoal-v0``.

    ``PlannerExpert(env, config=None)``: ``env`` is a made env (any wrappers; the expert reads
    ``env.unwrapped``), a sequence of envs, or a vector env holding its envs in ``.envs``
    (gymnasium's ``SyncVectorEnv``, SB3's ``DummyVecEnv``); envs in other processes cannot be
    seen and raise ``ValueError``.

    ``predict(obs, state=None, episode_start=None, deterministic=True) -> (action, state)`` as
    in stable-baselines3: ``obs`` of one env gives one action (2,), a batch (n_envs, ...) gives
    (n_envs, 2), float32 in [-1, 1]. ``state`` is passed through (None). The expert plans at
    the first call of an episode, then tracks its plan and re-solves when the car is off it
    (the package docstring). :attr:`info` (one env) / :attr:`infos`
    hold what the last decision did: ``decision`` (:data:`DECISIONS`), ``rung``,
    ``plan_status`` (the episode's first plan: ``"ok"`` or the planner's failure status),
    ``plan_status_code``, ``planned_tf`` (s), ``plan_time`` (s), ``plan_margin`` (m, the
    first plan's extra clearance, of ``plan_margins``), ``expert_failed``,
    ``tracking_error`` (m, P against the reference now), ``heading_error`` (rad),
    ``n_replans``, ``n_replan_failures``, ``decision_time`` (s, wall clock of this decision).
    """

    def __init__(self, env, config: ExpertConfig | None = None):
        self.config = ExpertConfig() if config is None else config
        if not isinstance(self.config, ExpertConfig):
            raise ValueError(f"config must be an ExpertConfig, got {type(config).__name__}")
        envs = _envs_of(env)
        self._trackers = [Tracker(e, self.config) for e in envs]
        self.n_envs = len(self._trackers)

    @staticmethod
    def prepare(config: ExpertConfig | None = None) -> float:
        """Build the CasADi solvers the expert may use (the planner's and the window's sizes),
        so that no decision pays a first build. Returns the seconds spent."""
        config = ExpertConfig() if config is None else config
        t0 = time.perf_counter()
        PlanningSession.prepare(config.optimiser, max_denser=1)
        for n in config.window_elements:
            window = config.window_optimiser(n * config.window_element_time)
            PlanningSession.prepare(window, max_denser=0)
        return time.perf_counter() - t0

    # ---------------------------------------------------------------- SB3 interface
    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """The expert's normalised action(s) for the envs' current states (see the class doc)."""
        batched = _is_batched(observation, self.n_envs)
        if not batched and self.n_envs != 1:
            raise ValueError(
                f"an expert of {self.n_envs} envs needs a batch of {self.n_envs} observations"
            )
        starts = np.zeros(self.n_envs, bool)
        if episode_start is not None:
            starts[:] = np.asarray(episode_start, bool).reshape(-1)[: self.n_envs]
        actions = np.stack(
            [tr.decide(bool(s)) for tr, s in zip(self._trackers, starts, strict=True)]
        )
        return (actions if batched else actions[0]), state

    def __call__(self, observation):
        """``predict(observation)[0]``: the expert as a plain callable policy."""
        return self.predict(observation)[0]

    def reset(self) -> None:
        """Forget the current episodes (the next decision plans afresh)."""
        self._trackers = [Tracker(tr.env, self.config) for tr in self._trackers]

    def replan(self, index: int = 0, rungs: Sequence[str] | None = None) -> str | None:
        """Re-solve now from env ``index``'s current state (e.g. after moving the car), without
        waiting for a threshold: a new plan from the car's state along ``rungs`` (default: the
        configured ladder's :data:`SOLVE_RUNGS`; name ``"keep"`` / ``"rejoin"`` to allow the
        certified rungs). Returns the rung that succeeded or None."""
        tr = self._trackers[index]
        if tr.ref is None:
            raise ValueError("no plan to re-solve yet: call predict() first")
        if rungs is None:
            rungs = tuple(r for r in self.config.rungs if r in SOLVE_RUNGS)
        bad = [r for r in rungs if r not in REPLAN_RUNGS]
        if bad:
            raise ValueError(f"rungs must be among {REPLAN_RUNGS}, got {bad!r}")
        return tr.replan(tr.base.state, float(tr.base.time), rungs)

    # ---------------------------------------------------------------- state
    @property
    def info(self) -> dict[str, Any]:
        """What the last decision of env 0 did (see the class doc)."""
        return self._trackers[0].info

    @property
    def infos(self) -> list[dict[str, Any]]:
        return [tr.info for tr in self._trackers]

    def plan_result(self, index: int = 0) -> PlanResult | None:
        """The planner's result for env ``index``'s episode (None before the first decision)."""
        return self._trackers[index].result

    def reference(self, index: int = 0) -> Reference | None:
        """The reference env ``index`` is tracking (the latest plan)."""
        return self._trackers[index].ref

    def rung_counts(self, index: int = 0) -> dict[str, int]:
        """How often each re-solve rung succeeded this episode."""
        return dict(self._trackers[index].rung_counts)

    def attempts(self, index: int = 0) -> list[tuple[str, str, float]]:
        """The rungs the last re-solve of env ``index`` tried: (rung, "ok" or why it failed,
        wall time in s), in order."""
        return list(self._trackers[index].attempts)


def _envs_of(env) -> list:
    from ..env import TunnelParkEnv

    def is_env(e) -> bool:
        return isinstance(getattr(e, "unwrapped", None), TunnelParkEnv)

    if is_env(env) and not hasattr(env, "num_envs"):
        return [env]
    inner = getattr(env, "envs", None)
    if inner is None and isinstance(env, Sequence) and not isinstance(env, (str, bytes)):
        inner = list(env)
    if not inner:
        raise ValueError(
            "PlannerExpert needs a TunnelPark env, a sequence of them, or a vector env with "
            f"its envs in this process (.envs); got {type(env).__name__}"
        )
    for e in inner:
        if not is_env(e):
            raise ValueError(f"PlannerExpert: {e!r} is not a TunnelPark env")
    return list(inner)


def _is_batched(obs, n_envs: int) -> bool:
    if isinstance(obs, dict):
        obs = obs["observation"]
    if obs is None:
        return n_envs > 1
    arr = np.asarray(obs)
    return arr.ndim == 2
