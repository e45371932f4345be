"""The lean PPO loop (tunnelpark_gym.learning.ppo) and the batched env's ``restart`` hook."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch

import tunnelpark_gym  # noqa: F401  (registers the envs)
from tunnelpark_gym.learning.curricula import _NearStarts, scene_kind
from tunnelpark_gym.learning.model import PolicySpec, make_ppo
from tunnelpark_gym.learning.ppo import (
    LeanPPOConfig,
    Shaping,
    StartCurriculum,
    _gaussian_kl,
    evaluate_batched,
    train_lean_ppo,
)
from tunnelpark_gym.learning.ppo_rollout import final_rows as _final_rows
from tunnelpark_gym.vector import TunnelParkVectorEnv

ENV_ID = "tunnelpark_gym:TunnelPark-v0"


def _model(seed=0, arch=(16,)):
    env = gym.make(ENV_ID)
    return make_ppo(env.observation_space, env.action_space, PolicySpec(arch, "tanh", -0.5), seed)


# ------------------------------------------------------------------ restart
def test_restart_starts_a_new_episode_where_asked_and_refuses_collisions():
    env = TunnelParkVectorEnv(3, family="perpendicular", difficulty=0.5)
    env.reset(seed=11)
    for _ in range(5):
        env.step(np.full((3, 2), 0.5))
    goal = env.goals_pose[0]
    inside = [goal[0], goal[1], env.goal_theta[0], 0.0, 0.0]  # the goal pose is free
    far = env.state[2].copy()
    far[:2] = env.regions[2, :2] - 50.0  # far outside the region: a collision
    before = env.state[2].copy(), env.steps[2]
    obs, ok = env.restart([0, 2], [inside, far])
    assert ok.tolist() == [True, False]
    np.testing.assert_allclose(env.state[0], inside)
    assert env.steps[0] == 0
    np.testing.assert_array_equal(env.state[2], before[0])  # refused: unchanged
    assert env.steps[2] == before[1] and not env.collision[2]
    # the observation is the single env's at that start in the same scene
    single = gym.make(ENV_ID).unwrapped
    o1, _ = single.reset(options={"scenario": env.scenarios[0], "start": inside})
    np.testing.assert_allclose(obs[0], o1, atol=1e-6)
    with pytest.raises(ValueError, match="finite"):
        env.restart([1], [[np.nan, 0, 0, 0, 0]])
    with pytest.raises(ValueError, match="indices"):
        env.restart([5], [inside])


# ------------------------------------------------------------------ pieces
def test_shaping_potential_by_hand():
    s = Shaping(scale=1.0, position=2.0, heading=0.5, speed=1.0)
    phi = s.potential(np.array([3.0, 0.0]), np.array([-0.4, 0.2]), np.array([1.0, 0.5]))
    np.testing.assert_allclose(phi, [-(6.0 + 0.2 + 0.25), -(0.0 + 0.1 + 0.5)])
    with pytest.raises(ValueError, match="Shaping.scale"):
        Shaping(scale=-1.0)


def test_reeds_shepp_term_is_the_manoeuvre_a_car_still_has_to_drive():
    """The path length from the car's pose to its goal's at turning radius r: a car 2 m
    straight behind its goal drives 2 m; one on the goal 0.16 rad off turns 0.16 r; one 0.3 m
    to the side needs a manoeuvre far longer than 0.3 m; the goal's own pose costs nothing."""
    r = 3.3
    goal = np.array([[5.0, -1.0, 0.0, 1.0]] * 4)  # heading +y
    state = np.array([[5.0, -3.0, math.pi / 2], [5.0, -1.0, math.pi / 2 + 0.16],
                      [5.3, -1.0, math.pi / 2], [5.0, -1.0, math.pi / 2]])  # fmt: skip
    path = Shaping.path_length(state, goal, r)
    np.testing.assert_allclose(path[[0, 1, 3]], [2.0, 0.16 * r, 0.0], atol=1e-9)
    assert path[2] > 2.0
    s = Shaping(position=0.0, heading=0.0, speed=0.0, reeds_shepp=2.0)
    np.testing.assert_allclose(s.potential(np.zeros(4), np.zeros(4), np.zeros(4), 0.0, path),
                               -2.0 * path)  # fmt: skip
    assert Shaping().potential(1.0, 0.0, 0.0, 0.0, 99.0) == -1.0  # off by default
    with pytest.raises(ValueError, match="Shaping.reeds_shepp"):
        Shaping(reeds_shepp=-1.0)


def test_gaussian_kl_matches_torch():
    mu_p, ls_p = torch.tensor([[0.1, -0.3]]), torch.tensor([[-1.0, -0.5]])
    mu_q, ls_q = torch.tensor([[0.4, 0.2]]), torch.tensor([[-0.7, -1.2]])
    p = torch.distributions.Normal(mu_p, ls_p.exp())
    q = torch.distributions.Normal(mu_q, ls_q.exp())
    want = torch.distributions.kl_divergence(p, q).sum(-1)
    torch.testing.assert_close(_gaussian_kl(mu_p, ls_p, mu_q, ls_q), want)


def test_start_curriculum_grows_the_radius_and_fades_out():
    spec = StartCurriculum(fraction=0.8, radius_start=1.0, radius_step=1.0, threshold=0.5,
                           fade=0.25)  # fmt: skip
    assert spec.share(1, 100) == pytest.approx(0.8)
    assert spec.share(76, 100) == pytest.approx(0.8)
    assert spec.share(88, 100) == pytest.approx(0.8 * 13 / 25)
    assert StartCurriculum().share(1, 10) == 0.0
    near = _NearStarts(spec, 4, seed=0)
    near.near[:] = True
    for _ in range(50):  # 200 near-goal episodes, 3 in 4 parked: the radius steps up
        near.finished(np.ones(4, bool), np.array([1, 1, 1, 0], bool))
        near.near[:] = True
    assert near.radius == 2.0 and near.last_rate == 0.75
    for _ in range(50):  # then 1 in 4: it stays
        near.finished(np.ones(4, bool), np.array([1, 0, 0, 0], bool))
        near.near[:] = True
    assert near.radius == 2.0 and near.last_rate == 0.25
    with pytest.raises(ValueError, match="fraction"):
        StartCurriculum(fraction=1.5)


def test_lateral_shaping_pays_for_lining_up_with_the_goal_axis():
    goal = np.array([[1.0, 2.0, 0.0, 1.0]])  # at (1, 2), heading +y
    # 1 m to the goal's right (-x in the world) is y = +1 in the goal frame
    assert Shaping.lateral_offset(np.array([[0.0, 2.0]]), goal)[0] == pytest.approx(1.0)
    assert Shaping.lateral_offset(np.array([[1.0, -3.0]]), goal)[0] == pytest.approx(0.0)
    shp = Shaping(lateral=2.0)
    # the same distance, on the axis or beside it: the potential differs by lateral |y|
    on_axis = shp.potential(1.0, 0.0, 0.0, 0.0)
    beside = shp.potential(1.0, 0.0, 0.0, 1.0)
    assert on_axis - beside == pytest.approx(2.0)
    assert Shaping().potential(1.0, 0.0, 0.0, 5.0) == Shaping().potential(1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="lateral"):
        Shaping(lateral=-1.0)


def test_lead_axle_lateral_offset_is_the_front_axles_in_bays_entered_forwards():
    names = ["perpendicular:forward:bay=2.99m:aisle=7.00m", "perpendicular:reverse:bay=3.1m",
             "parallel:slot=6.9m"]  # fmt: skip
    assert Shaping().lateral_ahead(names, 2.8).tolist() == [0.0, 0.0, 0.0]
    ahead = Shaping(lateral=1.0, lateral_lead=True).lateral_ahead(names, 2.8)
    assert ahead.tolist() == [2.8, 0.0, 0.0]
    goal = np.array([[0.0, 0.0, 0.0, 1.0]] * 3)  # at the origin, heading +y
    # P on the goal's axis, turned 0.1 rad to the left: the front axle is 2.8 sin 0.1 m to the
    # goal frame's left (+y there is world -x), P itself is on the axis
    state = np.array([[0.0, -3.0, math.pi / 2 + 0.1, 0.0, 0.0]] * 3)
    y = Shaping.lateral_offset(state, goal, ahead)
    assert y[0] == pytest.approx(2.8 * math.sin(0.1)) and y[1] == y[2] == pytest.approx(0.0)
    with pytest.raises(ValueError, match="lateral_lead"):
        Shaping(lateral_lead=1)


def test_each_family_has_its_own_start_radius():
    near = _NearStarts(StartCurriculum(fraction=1.0, radius_start=1.0), 4, seed=0,
                       groups=[0, 1, 0, 1])  # fmt: skip
    for _ in range(100):  # 200 episodes per group: group 0 parks, group 1 does not
        near.near[:] = True
        near.finished(np.ones(4, bool), np.array([1, 0, 1, 0], bool))
    np.testing.assert_array_equal(near.radii, [2.0, 1.0])
    assert near.radius == 1.0 and near.last_rate == 0.0  # the one holding back
    with pytest.raises(ValueError, match="groups"):
        _NearStarts(StartCurriculum(), 4, seed=0, groups=[0, 1])
    # with shrink_below, a family that stops parking gets nearer starts again
    spec = StartCurriculum(fraction=1.0, radius_start=1.0, threshold=0.6, shrink_below=0.3)
    near = _NearStarts(spec, 2, seed=0)
    near.radius = 3.0
    for _ in range(100):
        near.near[:] = True
        near.finished(np.ones(2, bool), np.array([1, 0], bool))  # 50 %: between, it stays
    assert near.radius == 3.0
    for _ in range(200):  # 400 episodes at 0 %: two batches, two steps in
        near.near[:] = True
        near.finished(np.ones(2, bool), np.zeros(2, bool))
    assert near.radius == 1.0
    for _ in range(100):
        near.near[:] = True
        near.finished(np.ones(2, bool), np.zeros(2, bool))
    assert near.radius == 1.0  # never below the first radius
    with pytest.raises(ValueError, match="shrink_below"):
        StartCurriculum(threshold=0.5, shrink_below=0.6)


def test_scene_kind_splits_forward_and_reverse_bays_only():
    assert scene_kind("perpendicular:forward:bay=2.99m:aisle=7.58m") == "perpendicular:forward"
    assert scene_kind("perpendicular:reverse:bay=2.94m") == "perpendicular:reverse"
    assert scene_kind("parallel:slot=6.92m:road=5.75m") == "parallel"
    assert scene_kind("angled:alpha=53deg:bay=3.09m") == "angled"
    assert scene_kind("lot") == "lot" and scene_kind("Case1.csv") == "Case1.csv"


def test_per_kind_start_radius_follows_the_scene_each_car_started_in():
    env = TunnelParkVectorEnv(24, family=["perpendicular"] * 12 + ["parallel"] * 12,
                              difficulty=0.5)  # fmt: skip
    env.reset(seed=5)
    kinds = [scene_kind(x) for x in env.scenario_names]
    assert {"perpendicular:forward", "perpendicular:reverse", "parallel"} == set(kinds)
    spec = StartCurriculum(fraction=1.0, radius_start=1.0, mode="walk", per_kind=True)
    near = _NearStarts(spec, 24, seed=0, groups=[0] * 12 + [1] * 12, labels=["a", "b"])
    assert near.labels == [] and near.radius == 1.0 and math.isnan(near.last_rate)
    near.restart(env, np.ones(24, bool), 1.0)
    assert sorted(near.labels) == sorted(set(kinds))
    assert [near.labels[g] for g in near.group] == kinds
    # forward-in cars park, the others do not: only forward-in bays get farther starts
    fwd = np.array([k == "perpendicular:forward" for k in kinds])
    for _ in range(400):
        near.near[:] = True
        near.finished(np.ones(24, bool), fwd)
    radii = dict(zip(near.labels, near.radii, strict=True))
    assert radii["perpendicular:forward"] > 1.0
    assert radii["perpendicular:reverse"] == radii["parallel"] == 1.0
    assert near.radius == 1.0 and near.last_rate == 0.0


def test_near_starts_lie_near_the_goal_and_are_collision_free():
    env = TunnelParkVectorEnv(16, family="perpendicular", difficulty=0.5)
    env.reset(seed=3)
    spec = StartCurriculum(fraction=1.0, radius_start=1.0, mode="cone")
    near = _NearStarts(spec, 16, seed=1)
    obs, moved, d0, h0 = near.restart(env, np.ones(16, bool), 1.0)
    # some are refused (deeper into the bay than its end, or within 0.2 m of the goal)
    assert 4 <= moved.size < 16
    for i, d, h in zip(moved, d0, h0, strict=True):
        dx, dy = env.state[i, :2] - env.goals_pose[i, :2]
        assert math.hypot(dx, dy) == pytest.approx(d) and d <= 1.0 * math.hypot(1, 0.25)
        assert abs(h) <= 0.15 * d + 1e-9 and not env.collision[i]
    np.testing.assert_array_equal(obs[moved], env.obs[moved])
    assert near.near[moved].all()


def test_walk_starts_are_drivable_paths_out_of_the_goal():
    env = TunnelParkVectorEnv(32, family="perpendicular", difficulty=0.5)
    env.reset(seed=4)
    own = env.state.copy()
    near = _NearStarts(StartCurriculum(fraction=1.0, mode="walk"), 32, seed=2)
    near.radius = 8.0
    obs, moved, d0, h0 = near.restart(env, np.ones(32, bool), 1.0)
    assert moved.size >= 16
    for i, d, h in zip(moved, d0, h0, strict=True):
        dx, dy = env.state[i, :2] - env.goals_pose[i, :2]
        # a path of at most 8 m: no farther than that, never within 0.2 m, standing, free
        assert math.hypot(dx, dy) == pytest.approx(d) and 0.2 < d <= 8.0 + 1e-9
        assert env.state[i, 3] == 0.0 and env.state[i, 4] == 0.0 and not env.collision[i]
        wrapped = (env.state[i, 2] - env.goal_theta[i] + math.pi) % (2 * math.pi) - math.pi
        assert wrapped == pytest.approx(h)
    # what the cone never gives: starts out of the bay, turned towards the aisle
    assert ((d0 > 3.0) & (np.abs(h0) > 0.5)).any()
    rest = np.setdiff1d(np.arange(32), moved)
    np.testing.assert_array_equal(env.state[rest], own[rest])  # refused: the scene's start
    np.testing.assert_array_equal(obs[moved], env.obs[moved])
    with pytest.raises(ValueError, match="mode"):
        StartCurriculum(mode="spiral")


# ------------------------------------------------------------------ evaluation
def test_batched_evaluation_matches_single_env_episodes():
    model = _model(seed=4)
    seeds = [5, 6, 7]
    res = evaluate_batched(model.policy, ["parallel"], 0.5, seeds, max_steps=30)
    outcomes = []
    for s in seeds:
        env = gym.make(ENV_ID, family="parallel", difficulty=0.5, max_episode_steps=30)
        obs, _ = env.reset(seed=s)
        total = 0.0
        while True:
            a, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, info = env.step(a)
            total += r
            if term or trunc:
                break
        outcomes.append(("ok" if info["is_success"] else "col" if info["collision"] else "to",
                         total))  # fmt: skip
    p = res["parallel"]
    assert p["episodes"] == 3
    assert p["collision"] == pytest.approx(sum(o == "col" for o, _ in outcomes) / 3)
    assert p["timeout"] == pytest.approx(sum(o == "to" for o, _ in outcomes) / 3)
    assert p["mean_reward"] == pytest.approx(np.mean([t for _, t in outcomes]), rel=1e-5)


# ------------------------------------------------------------------ the loop
def _cfg(**kw):
    base = dict(total_steps=4 * 16 * 2, n_envs=4, n_steps=16, epochs=1, minibatch=32,
                eval_every=1, eval_episodes=1, threads=1)  # fmt: skip
    base.update(kw)
    return LeanPPOConfig(**base)


def test_lean_ppo_writes_its_files_and_logs(tmp_path):
    from stable_baselines3 import PPO

    model = _model()
    s = train_lean_ppo(model, _cfg(starts=StartCurriculum(fraction=0.5)), ("perpendicular",),
                       0.5, tmp_path, seed=0, val_seeds=[123], progress=False)  # fmt: skip
    assert s["timesteps"] == 128 and s["updates"] == 2
    assert [r["timesteps"] for r in s["eval"]] == [0, 64, 128]
    for name in ("model.zip", "best.zip", "eval.csv", "run.json", "success_vs_steps.png"):
        assert (tmp_path / name).is_file(), name
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["config"]["starts"]["fraction"] == 0.5 and run["trainer"] == "lean"
    assert PPO.load(tmp_path / "model.zip").num_timesteps == 128


def test_lean_ppo_logs_one_start_radius_per_scene_kind(tmp_path):
    starts = StartCurriculum(fraction=1.0, mode="walk", per_kind=True)
    s = train_lean_ppo(_model(), _cfg(starts=starts), ("perpendicular",), 0.5, tmp_path,
                       seed=0, val_seeds=[123], max_episode_steps=4, progress=False)  # fmt: skip
    assert s["config"]["starts"]["per_kind"] is True
    header = (tmp_path / "eval.csv").read_text().splitlines()[0].split(",")
    kinds = {c for c in header if c.startswith("start_radius_perpendicular_")}
    assert kinds and kinds <= {"start_radius_perpendicular_forward",
                               "start_radius_perpendicular_reverse"}  # fmt: skip


@pytest.mark.parametrize("ring", [False, True])
def test_value_warmup_moves_the_value_net_only(tmp_path, ring):
    """Also with a features extractor that has weights and is shared by the policy and the
    value net (RingLidar): the value-only updates must not move it."""
    if ring:
        env = gym.make(ENV_ID)
        spec = PolicySpec((16,), "tanh", -0.5, goal_zoom=0.5, lidar_conv=(4, 4), lidar_kernel=3)
        model = make_ppo(env.observation_space, env.action_space, spec, 1)
    else:
        model = _model(seed=1)
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    train_lean_ppo(model, _cfg(value_warmup=2, lr=1e-2), ("parallel",), 0.5, tmp_path, seed=0,
                   val_seeds=[1], progress=False)  # fmt: skip
    after = model.policy.state_dict()
    for k in before:
        same = torch.equal(before[k], after[k])
        if k.startswith(("value_net", "mlp_extractor.value_net")):
            assert not same, k
        else:
            assert same, k


def test_anchor_keeps_the_policy_near_its_start(tmp_path):
    drift = {}
    for coef in (0.0, 100.0):
        model = _model(seed=2)
        w0 = model.policy.action_net.weight.detach().clone()
        out = tmp_path / f"a{coef}"
        out.mkdir()
        train_lean_ppo(model, _cfg(anchor_coef=coef, lr=3e-3, epochs=4), ("parallel",), 0.5,
                       out, seed=0, val_seeds=[1], progress=False)  # fmt: skip
        drift[coef] = float((model.policy.action_net.weight - w0).abs().sum())
    assert drift[100.0] < drift[0.0]


def test_bc_term_pulls_the_policy_to_the_experts_actions(tmp_path):
    """On demonstration states labelled (0.5, -0.5), the policy's mean action ends nearer the
    label with the BC term than without it; no demonstrations with a BC weight is refused."""
    from tunnelpark_gym.learning.data import Demonstrations

    env = gym.make(ENV_ID)
    obs = np.stack([env.reset(seed=s)[0] for s in range(64)])
    label = np.tile(np.array([[0.5, -0.5]], dtype=np.float32), (64, 1))
    demos = Demonstrations(obs, label, np.arange(64))
    err = {}
    for coef in (0.0, 2.0):
        model = _model(seed=3)
        out = tmp_path / f"b{coef}"
        out.mkdir()
        train_lean_ppo(model, _cfg(bc_coef=coef, lr=3e-3, epochs=4), ("parallel",), 0.5, out,
                       seed=0, val_seeds=[1], progress=False, demos=demos)  # fmt: skip
        with torch.no_grad():
            mean = model.policy.get_distribution(torch.as_tensor(obs)).distribution.mean
        err[coef] = float(((mean - torch.as_tensor(label)) ** 2).sum(1).mean())
    assert err[2.0] < 0.5 * err[0.0]
    with pytest.raises(ValueError, match="bc_coef > 0 needs demonstrations"):
        train_lean_ppo(_model(), _cfg(bc_coef=1.0), ("parallel",), 0.5, tmp_path, seed=0,
                       val_seeds=[1], progress=False)  # fmt: skip


def _constant_policy(model, action):
    """Make ``model`` act ``action`` (normalised) in every state, with no noise to speak of."""
    with torch.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.copy_(torch.as_tensor(action, dtype=torch.float32))
        model.policy.log_std.fill_(-20.0)
    return model


def test_stall_cut_ends_the_episodes_of_cars_that_stand_and_only_those(tmp_path):
    """A car standing still is cut every K steps (4 cars x 32 steps, K = 5: 6 cuts each);
    cars that drive off, or a run without the option, are never cut."""
    runs = {"stand_cut": ([0.0, 0.0], 5), "stand_off": ([0.0, 0.0], 0), "drive": ([0.6, 0.0], 5)}
    cuts = {}
    for name, (action, k) in runs.items():
        out = tmp_path / name
        out.mkdir()
        model = _constant_policy(_model(seed=3), action)
        cfg = _cfg(stall_cut=k, lr=1e-12)  # the policy must not move
        s = train_lean_ppo(model, cfg, ("perpendicular",), 0.5, out, seed=0, val_seeds=[1],
                           max_episode_steps=600, progress=False)  # fmt: skip
        cuts[name] = s["stall_cuts"]
    assert cuts == {"stand_cut": 4 * 6, "stand_off": 0, "drive": 0}
    # cuts in the same steps as other cars' time limits (whose final observations bootstrap)
    s = train_lean_ppo(_model(seed=4), _cfg(n_envs=8, stall_cut=4, stall_radius=0.02),
                       ("parallel",), 0.5, tmp_path, seed=0, val_seeds=[1], max_episode_steps=6,
                       progress=False)  # fmt: skip
    assert s["stall_cuts"] > 0
    with pytest.raises(ValueError, match="stall_cut"):
        _cfg(stall_cut=-1)
    with pytest.raises(ValueError, match="stall_radius"):
        _cfg(stall_cut=5, stall_radius=0.0)


def test_training_behind_the_shield_drives_the_cars_as_the_shielded_policy_does(monkeypatch):
    """``shield=True``: the shield is part of the training env's dynamics. Full-throttle cars
    all collide without it; with it each car's first episode ends as the per-episode
    ``ShieldedPolicy`` ends on the same scene (most stop short; the shield is no guarantee),
    and the buffers keep the policy's own unshielded actions, which PPO scores."""
    from tunnelpark_gym.learning.data import train_env_seed
    from tunnelpark_gym.learning.policy import Policy
    from tunnelpark_gym.learning.ppo_rollout import Rollouts
    from tunnelpark_gym.learning.rollout import run_episode
    from tunnelpark_gym.learning.shield import ShieldedPolicy

    first: dict[int, str] = {}
    real = TunnelParkVectorEnv.step

    def step(self, actions):
        out = real(self, actions)
        fin = out[4].get("final_info", {})
        for i in np.flatnonzero(out[2] | out[3]):
            first.setdefault(int(i), "collision" if fin["collision"][i] else "timeout")
        return out

    monkeypatch.setattr(TunnelParkVectorEnv, "step", step)
    policy = _constant_policy(_model(seed=3), [1.0, 0.0]).policy
    ends = {}
    for shield in (False, True):
        first.clear()
        roll = Rollouts(_cfg(n_steps=150, shield=shield), ("perpendicular",), 0.5, seed=0,
                        limit=150)  # fmt: skip
        roll.collect(policy, 0.0)
        ends[shield] = [first[i] for i in range(4)]
        assert torch.allclose(roll.act_buf, torch.tensor([1.0, 0.0]))
    assert ends[False] == ["collision"] * 4
    assert roll.braked > 0

    class Throttle(Policy):
        def act(self, obs):
            return np.array([1.0, 0.0], np.float32)

    env = gym.make("TunnelPark-v0", family="perpendicular", difficulty=0.5, max_episode_steps=150)
    alone = [run_episode(env, ShieldedPolicy(name="s", inner=Throttle(name="t")),
                         seed=train_env_seed(0) + i).outcome for i in range(4)]  # fmt: skip
    assert ends[True] == alone and alone.count("timeout") >= 3
    with pytest.raises(ValueError, match="shield"):
        _cfg(shield=1)


def test_ctrl_c_keeps_the_model_and_the_log(tmp_path, monkeypatch):
    calls = {"n": 0}
    real = TunnelParkVectorEnv.step

    def step(self, actions):
        if self.num_envs == 4:  # the training env (validation runs one car)
            calls["n"] += 1
            if calls["n"] == 40:  # inside the third update's rollout
                raise KeyboardInterrupt
        return real(self, actions)

    monkeypatch.setattr(TunnelParkVectorEnv, "step", step)
    with pytest.raises(KeyboardInterrupt):
        train_lean_ppo(_model(), _cfg(total_steps=4 * 16 * 5), ("parallel",), 0.5, tmp_path,
                       seed=0, val_seeds=[2], progress=False)  # fmt: skip
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["interrupted"] and (tmp_path / "model.zip").is_file()
    assert run["timesteps"] >= 64


# ------------------------------------------------------------------ shipped value nets
def _returns_to_go(model, family: str, seeds, gamma: float = 0.995):
    """(V(s_t), shaped discounted return-to-go) over deterministic episodes of ``model``."""
    shp = Shaping()
    env = TunnelParkVectorEnv(len(seeds), family=family, difficulty=0.5, max_episode_steps=600)
    obs, info = env.reset(seed=list(seeds))
    phi = shp.potential(info["distance"], info["heading_error"], info["speed"])
    live = np.ones(len(seeds), bool)
    vals, rews, alive, dones = [], [], [], []
    while live.any():
        with torch.no_grad():
            v = model.policy.predict_values(torch.as_tensor(obs)).squeeze(-1).numpy()
        act, _ = model.predict(obs, deterministic=True)
        obs, rew, term, trunc, info = env.step(act)
        done = term | trunc
        nxt = [_final_rows(info, k, done, info[k]) for k in ("distance", "heading_error", "speed")]
        nphi = shp.potential(*nxt)
        vals.append(v)
        rews.append(rew + nphi - phi)
        alive.append(live.copy())
        dones.append(done)
        phi = shp.potential(info["distance"], info["heading_error"], info["speed"])
        live &= ~done
    vals, rews, alive, dones = (np.array(x) for x in (vals, rews, alive, dones))
    g = np.zeros(len(seeds))
    ret = np.zeros_like(rews)
    for t in reversed(range(len(rews))):
        g = rews[t] + gamma * g * (1.0 - dones[t])
        ret[t] = g
    return vals[alive], ret[alive]


@pytest.mark.parametrize("name", ["bc", "dagger", "rl_ft", "generalist"])
def test_shipped_value_nets_are_trained(name):
    """A value net fitted to the policy's returns predicts them: its values correlate with the
    shaped return-to-go of the policy's own episodes (an untrained head does not). Not ``rl``:
    from the env's own starts its episodes nearly all time out with like returns, so there is
    little to correlate with (its critic is PPO's own, trained with it)."""
    from tunnelpark_gym.policies import SHIPPED, load_shipped

    if name not in SHIPPED:
        pytest.skip(f"{name} is not shipped")
    model = load_shipped(name)
    corr = []
    for family in ("parallel", "perpendicular"):
        v, g = _returns_to_go(model, family, range(900_000, 900_016))
        corr.append(np.corrcoef(v, g)[0, 1])
    assert np.mean(corr) > 0.5, corr
    fresh = _model(seed=0, arch=(8,))
    v0, g0 = _returns_to_go(fresh, "parallel", range(900_000, 900_004))
    assert not np.corrcoef(v0, g0)[0, 1] > 0.5  # the test can fail: a random head fails it


def test_line_starts_lie_between_the_goal_and_the_scene_start():
    env = TunnelParkVectorEnv(16, family="parallel", difficulty=0.5)
    env.reset(seed=8)
    start = env.state.copy()
    near = _NearStarts(StartCurriculum(fraction=1.0, radius_start=3.0), 16, seed=2)
    obs, moved, d0, h0 = near.restart(env, np.ones(16, bool), 1.0)
    assert moved.size >= 4
    for i, d in zip(moved, d0, strict=True):
        g = env.goals_pose[i, :2]
        seg = start[i, :2] - g
        lam = d / np.hypot(*seg)
        np.testing.assert_allclose(env.state[i, :2], g + lam * seg, atol=1e-9)
        assert 0.2 < d <= 3.0 and 0 < lam <= 1
    near.radius = 1e3  # past the scene's start: the start itself at most
    _, moved, d0, _ = near.restart(env, np.ones(16, bool), 1.0)
    assert (d0 <= np.hypot(*(start[moved, :2] - env.goals_pose[moved, :2]).T) + 1e-9).all()


def test_training_scenes_never_come_from_evaluation_seeds(tmp_path, monkeypatch):
    from tunnelpark_gym.learning.data import DATA_SEED_BASE, data_seeds, train_env_seed

    seen = []
    real = TunnelParkVectorEnv.reset

    def reset(self, *, seed=None, options=None):
        if self.num_envs == 4:  # the training cars (validation uses its own seeds)
            seen.append(seed)
        return real(self, seed=seed, options=options)

    monkeypatch.setattr(TunnelParkVectorEnv, "reset", reset)
    train_lean_ppo(_model(), _cfg(total_steps=64), ("parallel",), 0.5, tmp_path, seed=2,
                   val_seeds=[5], progress=False)  # fmt: skip
    first = train_env_seed(2)
    assert seen == [[first + i for i in range(4)]]  # car i: seed first + i
    cars = set(range(first, first + 480_000))
    assert first >= DATA_SEED_BASE and not cars & set(data_seeds(2, 980, 1000))
