"""The shield inside an SB3 checkpoint: ``PPO.load(...).predict`` brakes, remembers through SB3's
``state``, draws from the policy's own distribution when a car stands still, and leaves the
networks and training alone."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import tunnelpark_gym  # noqa: F401  (registers the env)
from tunnelpark_gym.learning.shield import LidarShield, ShieldedModel, ShieldRun, StallRecovery
from tunnelpark_gym.learning.shielded_policy import ShieldedActorCriticPolicy, shield_checkpoint

N_RAYS = 64
FRONT = N_RAYS // 2


def _obs(v=0.0, wall=None, width=5):
    """Standing or driving at ``v`` m/s, the rays within ``width`` of straight ahead meeting a
    wall ``wall`` m off (the clearance each ray reports)."""
    obs = np.zeros(6 + N_RAYS, np.float32)
    obs[0] = v / 3.0
    obs[6:] = 1.0
    if wall is not None:
        obs[6 + FRONT - width : 6 + FRONT + width + 1] = wall / 10.0
    return obs


@pytest.fixture(scope="module")
def throttle_zip(tmp_path_factory):
    """A PPO checkpoint whose mean action is full throttle, straight (std e^-1), and its
    shielded copy."""
    from stable_baselines3 import PPO

    env = gym.make("TunnelPark-v0", family="perpendicular")
    model = PPO("MlpPolicy", env, policy_kwargs={"net_arch": [8], "log_std_init": -1.0},
                n_steps=64, batch_size=32, seed=0, device="cpu")  # fmt: skip
    with torch.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.copy_(torch.tensor([1.0, 0.0]))
    d = tmp_path_factory.mktemp("ckpt")
    model.save(d / "plain.zip")
    return d / "plain.zip", shield_checkpoint(d / "plain.zip", d / "shielded.zip")


def test_the_checkpoint_loads_through_ppo_load_with_the_same_weights(throttle_zip):
    from stable_baselines3 import PPO

    plain, shielded = (PPO.load(p) for p in throttle_zip)
    assert isinstance(shielded.policy, ShieldedActorCriticPolicy)
    a, b = plain.policy.state_dict(), shielded.policy.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    free = np.stack([_obs(v=1.0)] * 3)
    np.testing.assert_array_equal(plain.predict(free, deterministic=True)[0],
                                  shielded.predict(free, deterministic=True)[0])  # fmt: skip
    act, state = shielded.predict(_obs(v=2.0, wall=0.3), deterministic=True)
    assert act[0] == -1.0 and state is None  # braked; no state asked for, none kept
    with pytest.raises(FileExistsError, match="exists"):
        shield_checkpoint(throttle_zip[0], throttle_zip[1])


def test_state_carries_the_memory_and_episode_start_clears_it(throttle_zip):
    from stable_baselines3 import PPO

    model = PPO.load(throttle_zip[1])
    wall, blind = _obs(v=2.0, wall=1.0), _obs(v=2.0)
    act, state = model.predict(np.stack([wall, wall]), episode_start=np.array([True, True]),
                               deterministic=True)  # fmt: skip
    assert isinstance(state, ShieldRun) and (act[:, 0] == 1.0).all()  # 1 m off: room to stop
    act, state = model.predict(np.stack([blind, blind]), state=state,
                               episode_start=np.array([False, True]), deterministic=True)  # fmt: skip
    assert act[0, 0] == -1.0 and act[1, 0] == 1.0  # car 0 remembers the wall, car 1 began anew
    act, _ = model.predict(np.stack([blind, blind]), deterministic=True)
    assert (act[:, 0] == 1.0).all()  # without the state: no memory
    with pytest.raises(ValueError, match="state must be None or the ShieldRun"):
        model.predict(blind, state=(np.zeros(3),), deterministic=True)


def test_a_blocked_car_draws_from_its_policy_and_every_draw_is_shielded(throttle_zip):
    """A car standing 7 cm before a wall: its mean action (throttle) is braked every step;
    after the window it draws, and a draw that would drive into the wall is braked too."""
    from stable_baselines3 import PPO

    model = PPO.load(throttle_zip[1])
    rec = model.policy.recovery
    assert rec == StallRecovery()
    blocked = np.stack([_obs(v=0.0, wall=0.07, width=1)] * 4)
    shield = LidarShield()
    assert not shield.unsafe(blocked[:1].astype(np.float64), np.zeros((1, 2))).any()
    state, start, acts = None, np.ones(4, bool), []
    for _ in range(rec.window + rec.moves):
        act, state = model.predict(blocked, state=state, episode_start=start, deterministic=True)
        start = np.zeros(4, bool)
        acts.append(act.copy())
    acts = np.array(acts)  # steps, cars, 2
    assert state.recoveries == 4 and state.braked >= rec.window * 4
    held = acts[: rec.window]
    np.testing.assert_array_equal(held[..., 1], 0.0)  # the mean's steering, kept while braked
    drawn = acts[rec.window :]
    assert np.abs(drawn[..., 1]).max() > 0.05  # draws: the steering varies
    for step in drawn:
        assert not shield.unsafe(blocked.astype(np.float64), step.astype(np.float64)).any()
    # the draws depend on the scene (its first observation), not on the car's place in the batch
    np.testing.assert_array_equal(drawn[:, 0], drawn[:, 3])


def test_it_is_shieldedmodel_without_recovery_on_real_scenes(throttle_zip):
    """Without recovery the shielded checkpoint acts exactly as ShieldedModel on the same
    policy, car for car, over real batched episodes."""
    from stable_baselines3 import PPO

    from tunnelpark_gym.vector import TunnelParkVectorEnv

    plain = PPO.load(throttle_zip[0]).policy
    path = shield_checkpoint(throttle_zip[0], throttle_zip[0].parent / "norec.zip",
                             recovery=None)  # fmt: skip
    inside = PPO.load(path)
    outside = ShieldedModel(plain, LidarShield())
    env = TunnelParkVectorEnv(8, family=["perpendicular", "cluttered"] * 4, difficulty=0.5)
    obs, _ = env.reset(seed=list(range(8)))
    state, start = None, np.ones(8, bool)
    for _ in range(60):
        a, state = inside.predict(obs, state=state, episode_start=start, deterministic=True)
        b, _ = outside.predict(obs, episode_start=start, deterministic=True)
        np.testing.assert_array_equal(a, b)
        obs, _, term, trunc, _ = env.step(a)
        start = term | trunc
    assert outside.braked > 0


def test_sb3_evaluate_policy_runs_it_as_the_per_episode_shield_does(throttle_zip):
    """Under SB3's own ``evaluate_policy`` (state and episode_start handed back), the
    checkpoint without recovery ends each episode as ``ShieldedPolicy`` (the per-episode
    shield) ends it; the bare checkpoint collides in both scenes."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    from tunnelpark_gym.learning.policy import Policy
    from tunnelpark_gym.learning.rollout import run_episode
    from tunnelpark_gym.learning.shield import ShieldedPolicy

    class Throttle(Policy):
        def act(self, obs):
            return np.array([1.0, 0.0], np.float32)

    kw = {"family": "perpendicular", "max_episode_steps": 120}
    norec = throttle_zip[0].parent / "norec.zip"
    if not norec.exists():
        shield_checkpoint(throttle_zip[0], norec, recovery=None)
    ends = {}
    for name, path in (("bare", throttle_zip[0]), ("shielded", norec)):
        venv = make_vec_env("TunnelPark-v0", n_envs=2, seed=3, env_kwargs=kw)
        done = {}

        def note(loc, glob, done=done):
            if loc["done"] and loc["i"] not in done:
                done[loc["i"]] = (bool(loc["info"]["collision"]), round(loc["info"]["t"], 3))

        evaluate_policy(PPO.load(path), venv, n_eval_episodes=2, deterministic=True,
                        callback=note)  # fmt: skip
        ends[name] = [done[0], done[1]]
    env = gym.make("TunnelPark-v0", **kw)
    alone = [run_episode(env, ShieldedPolicy(name="s", inner=Throttle(name="t")), seed=s,
                         family="perpendicular") for s in (3, 4)]  # fmt: skip
    assert [c for c, _ in ends["bare"]] == [True, True]
    assert ends["shielded"] == [(r.outcome == "collision", round(0.1 * (len(r.states) - 1), 3))
                                for r in alone]  # fmt: skip
    assert alone[0].outcome == "timeout"  # the shield stopped it in one of the two


def test_bad_settings_name_the_problem(throttle_zip, tmp_path):
    with pytest.raises(ValueError, match="unknown shield settings"):
        shield_checkpoint(throttle_zip[0], tmp_path / "x.zip", brake=True)
    with pytest.raises(ValueError, match="StallRecovery.window"):
        StallRecovery(window=0)
    with pytest.raises(ValueError, match="StallRecovery.scale"):
        StallRecovery(scale=0.0)
