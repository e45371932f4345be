"""Replay of failed training scenes (tunnelpark_gym.learning.replay) in the lean PPO loop."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from tunnelpark_gym.learning.model import PolicySpec, make_ppo
from tunnelpark_gym.learning.ppo import LeanPPOConfig, train_lean_ppo
from tunnelpark_gym.learning.replay import SceneReplay, _SceneReplay
from tunnelpark_gym.vector import TunnelParkVectorEnv

SEEDS = [501, 502, 503]


def _scene(env, i):
    return (str(env.scenario_names[i]), tuple(np.round(env.goals_pose[i], 9)))


def _plain_sequences(steps, limit):
    """Each car's scenes, in order, without replay: every episode times out after ``limit``."""
    env = TunnelParkVectorEnv(len(SEEDS), family="perpendicular", max_episode_steps=limit)
    env.reset(seed=SEEDS)
    seq = [[_scene(env, i)] for i in range(len(SEEDS))]
    for _ in range(steps):
        *_, term, trunc, _ = env.step(np.zeros((len(SEEDS), 2)))
        for i in np.flatnonzero(term | trunc):
            seq[i].append(_scene(env, i))
    return seq


@pytest.mark.parametrize("tries", [1, 3])
def test_a_replay_is_the_failed_scene_and_the_cars_own_scenes_go_on(tries):
    """Every episode times out (fails). A replayed episode is a scene that failed before, on the
    car it is replayed on; the fresh episodes are the car's own sequence without replay, less
    the draws a replay took the place of; a scene is replayed at most ``tries`` times."""
    steps, limit, n = 40, 3, len(SEEDS)
    plain = _plain_sequences(steps, limit)
    env = TunnelParkVectorEnv(n, family="perpendicular", max_episode_steps=limit)
    env.reset(seed=SEEDS)
    rep = _SceneReplay(SceneReplay(share=0.6, tries=tries), env, SEEDS, seed=0)
    failed = {}  # scene's generator state -> the scene it drew
    draws = [0] * n  # fresh draws of each car so far
    times = {}
    fresh_seen = replays = 0
    for i in range(n):
        failed_key = json.dumps(rep.scene[i], sort_keys=True, default=int)
        assert _scene(env, i) == plain[i][0]
        failed[failed_key] = _scene(env, i)
    for _ in range(steps):
        *_, term, trunc, _ = env.step(np.zeros((n, 2)))
        done = term | trunc
        if not done.any():
            continue
        rep.finished(done, np.zeros(n, dtype=bool), done)
        rep.began(env, done)
        for i in np.flatnonzero(done):
            draws[i] += 1
        _, _, replayed = rep.restart(env, done)
        for i in np.flatnonzero(done):
            key = json.dumps(rep.scene[i], sort_keys=True, default=int)
            if replayed[i]:
                replays += 1
                assert _scene(env, i) == failed[key]  # the very scene that failed
                times[key] = times.get(key, 0) + 1
                assert times[key] <= tries
            else:
                fresh_seen += 1
                assert _scene(env, i) == plain[i][draws[i]]
                failed[key] = _scene(env, i)
    assert replays > 5 and fresh_seen > 5
    assert rep.replays == replays - int(rep.replaying.sum())  # the ones still running not yet
    assert rep.success_rate == 0.0


def test_no_replay_before_a_failure_and_none_at_share_zero():
    env = TunnelParkVectorEnv(2, family="parallel", max_episode_steps=2)
    env.reset(seed=[7, 8])
    rep = _SceneReplay(SceneReplay(share=1.0), env, [7, 8], seed=0)
    done = np.ones(2, dtype=bool)
    rep.finished(done, np.ones(2, dtype=bool), done)  # both parked: nothing to replay
    rep.began(env, done)
    assert rep.restart(env, done)[0] is None and not rep.buffer
    off = _SceneReplay(SceneReplay(share=0.0), env, [7, 8], seed=0)
    off.finished(done, np.zeros(2, dtype=bool), done)
    assert len(off.buffer) == 2 and off.restart(env, done)[0] is None
    assert np.isnan(off.success_rate)


def test_scene_replay_settings_are_checked():
    for bad in (dict(share=-0.1), dict(share=1.5), dict(capacity=0), dict(tries=0)):
        with pytest.raises(ValueError, match="SceneReplay"):
            SceneReplay(**bad)


def test_the_lean_loop_replays_failed_scenes(tmp_path):
    env = gym.make("tunnelpark_gym:TunnelPark-v0")
    model = make_ppo(env.observation_space, env.action_space, PolicySpec((16,), "tanh", -0.5), 0)
    cfg = LeanPPOConfig(total_steps=4 * 16 * 2, n_envs=4, n_steps=16, epochs=1, minibatch=32,
                        eval_every=2, eval_episodes=1, threads=1,
                        replay=SceneReplay(share=0.5))  # fmt: skip
    s = train_lean_ppo(model, cfg, ("perpendicular", "parallel"), 0.5, tmp_path, seed=0,
                       val_seeds=[123], max_episode_steps=4, progress=False)  # fmt: skip
    assert s["replays"] > 0
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["config"]["replay"]["share"] == 0.5 and run["replays"] == s["replays"]


def test_a_scene_is_replayed_at_the_difficulty_it_was_drawn_at():
    env = TunnelParkVectorEnv(1, family="perpendicular", difficulty=0.1, max_episode_steps=2)
    env.reset(seed=[41])
    first = _scene(env, 0)
    rep = _SceneReplay(SceneReplay(share=1.0), env, [41], seed=0)
    done = np.ones(1, dtype=bool)
    rep.finished(done, np.zeros(1, dtype=bool), done)
    env.difficulty = 0.9  # a curriculum step
    env.reset(options={"reset_mask": done})
    rep.began(env, done)
    _, _, replayed = rep.restart(env, done)
    assert replayed[0] and _scene(env, 0) == first and env.difficulty == 0.9
