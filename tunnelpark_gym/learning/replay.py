"""Replay of failed training scenes for the lean PPO loop (:mod:`tunnelpark_gym.learning.ppo`):
a simple form of prioritised level replay (Jiang, Grefenstette, Rocktaschel, 2021).

A batched env draws each car's next scene from that car's own generator
(:class:`tunnelpark_gym.vector.TunnelParkVectorEnv`), so a scene is named exactly by the
generator state it was drawn from. :class:`_SceneReplay` keeps each car's current scene as that
state; a fresh episode that fails puts its scene into a buffer, and a share of the cars that
begin a new episode draw a scene from the buffer instead of a fresh one (the car's generator is
set to the scene's state for the draw, at the difficulty the scene was drawn at, and put back
after it, so its own sequence of fresh scenes goes on unchanged). A replayed scene may start
near its goal, as any episode may (the start curriculum of
:mod:`~tunnelpark_gym.learning.curricula`). A replayed scene that parks leaves the buffer; one
that fails goes back in until it has been tried ``tries`` times. A policy that parks most scenes
sees its failures a share of the time rather than a few per cent of it. The env's reward,
``is_success`` and scenes are unchanged: only which of them a car meets, and how often.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np
from gymnasium.utils import seeding

from planners.validation import check_int, check_number

__all__ = ["SceneReplay"]


@dataclass(frozen=True)
class SceneReplay:
    """``share``: the chance that a car beginning a new episode replays a failed scene (0: off;
    none while the buffer is empty); ``capacity``: the most failed scenes kept (the oldest
    leave first); ``tries``: replays of one scene before it is dropped."""

    share: float = 0.0
    capacity: int = 4096
    tries: int = 4

    def __post_init__(self) -> None:
        check_number("SceneReplay", "share", self.share, 0.0, 1.0)
        check_int("SceneReplay", "capacity", self.capacity, lo=1)
        check_int("SceneReplay", "tries", self.tries, lo=1)


class _SceneReplay:
    """The state of a :class:`SceneReplay` during a run over ``env``, whose cars were just reset
    with the per-car ``seeds``."""

    def __init__(self, spec: SceneReplay, env, seeds, seed: int):
        if getattr(env, "scene_workers", 0):
            raise ValueError("scene replay needs an env that draws its scenes itself (no workers)")
        self.spec = spec
        n = env.num_envs
        self.rng = np.random.default_rng([int(seed), 11])
        # the generator state each car's current scene was drawn from, and its state now
        self.scene = [seeding.np_random(int(s))[0].bit_generator.state for s in seeds]
        self.next = [g.bit_generator.state for g in env.np_random_list]
        self.replaying = np.zeros(n, dtype=bool)
        self.tried = np.zeros(n, dtype=np.int64)  # replays of each car's current scene so far
        self.level = np.full(n, float(env.difficulty))  # the difficulty each scene was drawn at
        self.buffer: collections.deque = collections.deque(maxlen=spec.capacity)
        self.replays = 0
        self.replay_successes = 0

    def finished(self, done: np.ndarray, success: np.ndarray, fresh: np.ndarray) -> None:
        """Cars ``done`` ended their episodes (``success``); ``fresh`` marks those that were on
        the env's own scene from its own start (not a near-goal start): their failures, and the
        failed replays with tries left, go into the buffer."""
        for i in np.flatnonzero(done):
            if self.replaying[i]:
                self.replays += 1
                self.replay_successes += int(success[i])
                if not success[i] and self.tried[i] < self.spec.tries:
                    self.buffer.append((self.scene[i], self.level[i], int(self.tried[i])))
            elif fresh[i] and not success[i]:
                self.buffer.append((self.scene[i], self.level[i], 0))

    def began(self, env, mask: np.ndarray) -> None:
        """Cars ``mask`` began fresh episodes (an autoreset or a masked reset): their scenes'
        states, and the difficulty they were drawn at."""
        gens = env.np_random_list
        for i in np.flatnonzero(mask):
            self.scene[i] = self.next[i]
            self.next[i] = gens[i].bit_generator.state
        self.level[mask] = env.difficulty
        self.replaying[mask] = False
        self.tried[mask] = 0

    def restart(self, env, mask: np.ndarray):
        """Give a share of the cars ``mask`` (which just began fresh episodes) a failed scene
        from the buffer instead; returns (the env's observation and info after it, or None,
        None when no car replays, and the mask of cars that replay)."""
        cand = np.flatnonzero(mask)
        chosen = np.zeros(mask.shape, dtype=bool)
        if self.spec.share <= 0 or not self.buffer or not cand.size:
            return None, None, chosen
        cand = cand[self.rng.random(cand.size) < self.spec.share][: len(self.buffer)]
        if not cand.size:
            return None, None, chosen
        gens = env.np_random_list
        picks = []
        for i in cand:
            j = int(self.rng.integers(len(self.buffer)))
            self.buffer.rotate(-j)  # take element j out in O(j)
            picks.append(self.buffer.popleft())
            self.buffer.rotate(j)
            gens[i].bit_generator.state = picks[-1][0]
        chosen[cand] = True
        levels = np.array([p[1] for p in picks])
        now = env.difficulty
        try:  # each scene drawn again at its own difficulty, as an autoreset draws
            for level in np.unique(levels):
                part = np.zeros(mask.shape, dtype=bool)
                part[cand[levels == level]] = True
                env.difficulty = float(level)
                obs, info = env.reset(options={"reset_mask": part})
        finally:
            env.difficulty = now
        for i, (state, level, tried) in zip(cand, picks, strict=True):
            gens[i].bit_generator.state = self.next[i]  # the car's own sequence goes on
            self.scene[i], self.level[i], self.tried[i] = state, level, tried + 1
        self.replaying[cand] = True
        return obs, info, chosen

    @property
    def success_rate(self) -> float:
        """Share of the replays so far that parked (nan before the first)."""
        return self.replay_successes / self.replays if self.replays else float("nan")


#: the info keys the lean loop reads for a new episode (its potential)
_START_KEYS = ("distance", "heading_error", "speed", "state")


def with_replays(obs, info, r_obs, r_info, replayed: np.ndarray):
    """``obs`` and ``info`` (a step's) with the rows of the cars ``replayed`` taken from the
    replay's reset (``r_obs``, ``r_info``): copies, the inputs unchanged."""
    obs = obs.copy()
    obs[replayed] = r_obs[replayed]
    info = dict(info)
    for key in _START_KEYS:
        info[key] = np.array(info[key], copy=True)
        info[key][replayed] = r_info[key][replayed]
    return obs, info
