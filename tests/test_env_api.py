"""Gymnasium/SB3 conventions, determinism, pickling, options, reward and episode end."""

import math
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import tunnelpark_gym  # noqa: F401  (registers the ids)
from planners.cases import benchmark_dir, list_cases
from planners.datatypes import Configuration, Scenario
from planners.vehicle import VehicleParams
from tunnelpark_gym.env import OBS_DISTANCE_SCALE, RewardConfig, SuccessCriteria, reward_terms
from tunnelpark_gym.world import LidarSpec

IDS = ["TunnelPark-v0", "TunnelParkGoal-v0"]
VEH = VehicleParams()


def lot(obstacles=(), goal=(12.0, 0.0, 0.0)):
    return Scenario(
        Configuration(0, 0, 0), Configuration(*goal), tuple(obstacles), (-30, -15, 40, 15)
    )


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env(env_id):
    env = gym.make(env_id, family="parallel")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's warnings are failures here...
        # ...but for the note that the made env has wrappers, which is what is checked here
        warnings.filterwarnings("ignore", message=".*is different from the unwrapped version")
        gym_check_env(env, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_check_env(env_id):
    from stable_baselines3.common.env_checker import check_env

    env = gym.make(env_id, family="perpendicular")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, warn=True)


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_rollout(env_id):
    def rollout(seed):
        env = gym.make(env_id, family="mixed")
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(0)
        out = [obs]
        for _ in range(60):
            obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
            out.append((obs, r, term, info["state"], info["scenario"]))
            if term or trunc:
                obs, _ = env.reset()
        return out

    a, b, c = rollout(7), rollout(7), rollout(8)
    assert repr(a) == repr(b)
    assert repr(a) != repr(c)


@pytest.mark.parametrize("env_id", IDS)
def test_pickle_round_trip_mid_episode(env_id):
    env = gym.make(env_id, family="angled")
    env.reset(seed=3)
    for _ in range(5):
        env.step(np.array([0.3, 0.2], dtype=np.float32))
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(10):
        a = np.array([0.5, -0.3], dtype=np.float32)
        o1, r1, t1, _, i1 = env.step(a)
        o2, r2, t2, _, i2 = clone.step(a)
        assert repr(o1) == repr(o2) and r1 == r2 and t1 == t2
        np.testing.assert_array_equal(i1["state"], i2["state"])


def test_bad_actions_and_options_raise_clearly():
    env = gym.make("TunnelPark-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0], dtype=np.float32))
    env.step([0.1, 0.2])  # a list of the right shape is fine
    with pytest.raises(ValueError, match="'colour'"):
        env.reset(options={"colour": "red"})
    with pytest.raises(ValueError, match="'diagonal'"):
        env.reset(options={"family": "diagonal"})
    with pytest.raises(ValueError, match="difficulty"):
        env.reset(options={"difficulty": -0.1})
    with pytest.raises(ValueError, match="scenario"):
        env.reset(options={"scenario": 42})
    with pytest.raises(ValueError, match="collides"):
        env.reset(options={"scenario": lot([np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])])})
    with pytest.raises(ValueError, match="'diagonal'"):
        gym.make("TunnelPark-v0", family="diagonal")
    with pytest.raises(ValueError, match="render_mode"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium warns about the mode before the env raises
        gym.make("TunnelPark-v0", render_mode="ascii")
    with pytest.raises(ValueError, match="substeps"):
        gym.make("TunnelPark-v0", substeps=0)
    with pytest.raises(ValueError, match="RewardConfig.collision"):
        RewardConfig(collision=-1.0)
    with pytest.raises(ValueError, match="SuccessCriteria.position"):
        SuccessCriteria(position=0.0)


def test_configs_as_mappings_keep_the_spec_json():
    env = gym.make(
        "TunnelPark-v0",
        lidar={"n_rays": 16, "range": 8.0},
        vehicle="tpcap",
        reward={"success": 5.0},
    )
    u = env.unwrapped
    assert env.observation_space.shape == (22,)
    assert u.lidar_spec == LidarSpec(n_rays=16, range=8.0) and u.vehicle == VehicleParams.tpcap()
    assert u.reward_config.success == 5.0
    assert '"n_rays": 16' in env.spec.to_json()
    with pytest.raises(ValueError, match="'rays'"):
        gym.make("TunnelPark-v0", lidar={"rays": 16})
    with pytest.raises(ValueError, match="LidarSpec"):
        gym.make("TunnelPark-v0", lidar=16)


def test_scenario_injection_by_object_and_by_file():
    env = gym.make("TunnelPark-v0")
    scen = lot()
    _, info = env.reset(seed=0, options={"scenario": scen})
    assert env.unwrapped.scenario is scen and info["family"] == "custom"
    case = list_cases(benchmark_dir("tpcap"))[0]
    _, info = env.reset(options={"scenario": str(case)})
    s = env.unwrapped.scenario
    assert info["scenario"] == case.stem
    assert (s.start.x, s.start.y) == (0.0, 0.0)  # local frame; the file frame is in origin
    _, info = env.reset(options={"scenario": scen, "start": [1.0, 2.0, 0.5]})
    np.testing.assert_array_equal(info["state"], [1.0, 2.0, 0.5, 0.0, 0.0])
    _, info = env.reset(options={"family": "cluttered", "difficulty": 1.0})
    assert info["family"] == "cluttered" and info["scenario"].startswith("cluttered")


def test_observation_matches_its_table():
    env = gym.make("TunnelPark-v0", lidar=LidarSpec(n_rays=4, range=10.0))
    scen = lot([np.array([[8.0, -20], [9.0, -20], [9.0, 20], [8.0, 20]])], goal=(5.0, 3.0, 1.0))
    obs, _ = env.reset(seed=0, options={"scenario": scen, "start": [0.0, 0.0, 0.3, 1.5, -0.35]})
    th = 0.3
    dx, dy = 5.0, 3.0
    expected = [
        1.5 / VEH.v_max,
        -0.35 / VEH.phi_max,
        (math.cos(th) * dx + math.sin(th) * dy) / OBS_DISTANCE_SCALE,
        (-math.sin(th) * dx + math.cos(th) * dy) / OBS_DISTANCE_SCALE,
        math.cos(1.0 - th),
        math.sin(1.0 - th),
    ]
    np.testing.assert_allclose(obs[:6], expected, rtol=1e-6, atol=1e-7)
    assert obs.dtype == np.float32 and obs.shape == (10,)
    assert np.all((obs[6:] >= 0) & (obs[6:] <= 1))
    assert env.observation_space.contains(obs)


def test_success_terminates_with_the_bonus():
    env = gym.make("TunnelPark-v0")
    scen = lot(goal=(12.0, 0.0, 0.0))
    # start 0.1 m short of the goal, still: one idle step parks
    env.reset(seed=0, options={"scenario": scen, "start": [11.9, 0.0, 0.05, 0.0, 0.0]})
    obs, r, term, trunc, info = env.step(np.zeros(2, dtype=np.float32))
    assert term and not trunc and info["is_success"] and not info["collision"]
    cfg = RewardConfig()
    d = 0.1
    dense = -cfg.position * d / (d + cfg.distance_ref) - cfg.heading * 0.5 * (1 - math.cos(0.05))
    assert r == pytest.approx(dense - cfg.time + cfg.success, abs=1e-5)
    # too fast at the goal pose: not parked
    env.reset(options={"scenario": scen, "start": [11.9, 0.0, 0.0, 1.0, 0.0]})
    _, r, term, _, info = env.step(np.zeros(2, dtype=np.float32))
    assert not info["is_success"] and not term


def test_collision_terminates_with_the_penalty_and_time_limit_truncates():
    wall = np.array([[6.0, -20], [7.0, -20], [7.0, 20], [6.0, 20]])
    env = gym.make("TunnelPark-v0", max_episode_steps=200)
    env.reset(seed=0, options={"scenario": lot([wall]), "start": [0.0, 0.0, 0.0, 3.0, 0.0]})
    for _ in range(200):
        _, r, term, trunc, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
        if term:
            break
    assert term and info["collision"] and not info["is_success"]
    assert r < -RewardConfig().collision + 1e-9
    front = info["state"][0] + VEH.wheelbase + VEH.front_hang
    assert 6.0 <= front <= 6.0 + 0.31  # within one step of travel past the wall face
    env = gym.make("TunnelPark-v0", max_episode_steps=5)
    env.reset(seed=0, options={"scenario": lot()})
    for _ in range(5):
        _, _, term, trunc, _ = env.step(np.zeros(2, dtype=np.float32))
    assert trunc and not term


def test_reward_terms_formula_and_bounds():
    cfg, tol = RewardConfig(), SuccessCriteria()
    r, ok = reward_terms(5.0, 1.0, 0.0, False, cfg, tol)
    assert r == pytest.approx(-cfg.position * 0.5 - cfg.time) and not ok
    r, ok = reward_terms(0.0, 1.0, 0.0, False, cfg, tol)
    assert r == pytest.approx(-cfg.time + cfg.success) and ok
    r, ok = reward_terms(0.0, 1.0, 0.0, True, cfg, tol)  # parked but hit something: not parked
    assert r == pytest.approx(-cfg.time - cfg.collision) and not ok
    worst = reward_terms(1e9, -1.0, 3.0, False, cfg, tol)[0]
    assert worst >= -(cfg.position + cfg.heading + cfg.time) - 1e-9
    # crashing never pays: the discounted worst-case cost stays below the penalty
    assert (cfg.position + cfg.heading + cfg.time) / (1 - 0.995) < cfg.collision
    d = np.array([0.0, 0.2, 0.3, 0.2])
    c = np.array([1.0, 1.0, 1.0, math.cos(0.2)])
    r, ok = reward_terms(d, c, np.zeros(4), np.zeros(4, bool), cfg, tol)
    assert ok.tolist() == [True, True, False, False] and r.shape == (4,)


def test_goal_env_compute_reward_is_the_step_reward_and_vectorised():
    env = gym.make("TunnelParkGoal-v0", family="parallel")
    obs, _ = env.reset(seed=1)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    np.testing.assert_array_equal(obs["desired_goal"], [0, 0, 1, 0])
    np.testing.assert_array_equal(obs["observation"][2:6], obs["achieved_goal"])
    u = env.unwrapped
    rewards, ags, infos = [], [], []
    for _ in range(20):
        obs, r, term, _, info = env.step(np.array([0.4, 0.1], dtype=np.float32))
        assert r == u.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        rewards.append(r)
        ags.append(obs["achieved_goal"])
        infos.append(info)
        if term:
            break
    batch = u.compute_reward(np.array(ags), np.tile([0, 0, 1, 0], (len(ags), 1)), np.array(infos))
    np.testing.assert_array_equal(batch, rewards)
    # relabelled: a reached pose as the goal, standing still there, is a success
    still = dict(infos[0], speed=0.0, collision=False)
    relabelled = u.compute_reward(ags[3], ags[3], still)
    assert relabelled == pytest.approx(-RewardConfig().time + RewardConfig().success)
    with pytest.raises(ValueError, match="copy_info_dict"):
        u.compute_reward(np.array(ags), np.array(ags), [{} for _ in ags])
    with pytest.raises(ValueError, match="last axis"):
        u.compute_reward(np.zeros(3), np.zeros(3), still)


def test_goal_frame_pose_is_the_car_pose_relative_to_the_goal():
    env = gym.make("TunnelParkGoal-v0")
    scen = lot(goal=(5.0, 3.0, 1.0))
    obs, _ = env.reset(seed=0, options={"scenario": scen, "start": [1.0, -2.0, -0.5]})
    c, s = math.cos(1.0), math.sin(1.0)
    rx, ry = 1.0 - 5.0, -2.0 - 3.0
    expected = [(c * rx + s * ry) / 20, (-s * rx + c * ry) / 20, math.cos(-1.5), math.sin(-1.5)]
    np.testing.assert_allclose(obs["achieved_goal"], expected, rtol=1e-6, atol=1e-7)


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_make_without_prior_import_and_without_casadi():
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'casadi' or name.startswith('casadi.'):\n"
        "            raise ImportError('casadi is blocked in this test')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import gymnasium as gym, numpy as np\n"
        "env = gym.make('tunnelpark_gym:TunnelPark-v0', family='perpendicular')\n"
        "env.reset(seed=0)\n"
        "for _ in range(5): env.step(np.zeros(2, dtype=np.float32))\n"
        "env = gym.make('tunnelpark_gym:TunnelParkGoal-v0')\n"
        "env.reset(seed=0)\n"
        "assert 'casadi' not in sys.modules\n"
        "print('ok')\n"
    )
    res = _run(code)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "ok"


def test_import_registers_only():
    res = _run(
        "import sys, tunnelpark_gym, gymnasium as gym\n"
        "assert 'TunnelPark-v0' in gym.registry and 'TunnelParkGoal-v0' in gym.registry\n"
        "assert gym.registry['TunnelPark-v0'].max_episode_steps == 600\n"
        "assert 'tunnelpark_gym.env' not in sys.modules and 'matplotlib' not in sys.modules\n"
        "print('ok')\n"
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout == "ok\n"


@pytest.mark.parametrize("env_id", IDS)
def test_env_spec_round_trips_through_json(env_id):
    from gymnasium.envs.registration import EnvSpec

    env = gym.make(env_id, family="parallel", lidar={"n_rays": 16})
    again = gym.make(EnvSpec.from_json(env.spec.to_json()))
    o1, _ = env.reset(seed=4)
    o2, _ = again.reset(seed=4)
    assert repr(o1) == repr(o2)
    assert hasattr(again, "compute_reward") == (env_id == "TunnelParkGoal-v0")
