"""The natively batched vector env: the single env's transitions, its API and bad input."""

import pickle

import gymnasium as gym
import numpy as np
import pytest

import tunnelpark_gym  # noqa: F401  (registers the ids)
from tunnelpark_gym.vector import HAVE_NUMBA, KERNEL
from tunnelpark_gym.vector.env import TunnelParkGoalVectorEnv, TunnelParkVectorEnv

FAMILIES = ["parallel", "perpendicular", "angled", "cluttered", "tpcap", "liom"]
KERNELS = ["numpy", "numba"] if HAVE_NUMBA else ["numpy"]
INFO_FLOATS = ("t", "speed", "distance", "heading_error")


def _assert_info_row(vinfo, i, sinfo):
    assert vinfo["is_success"][i] == sinfo["is_success"]
    assert vinfo["collision"][i] == sinfo["collision"]
    assert vinfo["scenario"][i] == sinfo["scenario"] and vinfo["family"][i] == sinfo["family"]
    np.testing.assert_allclose(vinfo["state"][i], sinfo["state"], rtol=0, atol=1e-9)
    for key in INFO_FLOATS:
        assert abs(vinfo[key][i] - sinfo[key]) <= 1e-9, key


def _run_against_singles(venv, singles, steps, seed, rng):
    """Step the batch and the singles with the same actions; count how episodes ended."""
    obs, info = venv.reset(seed=seed)
    for i, env in enumerate(singles):
        o, inf = env.reset(seed=seed + i)
        np.testing.assert_allclose(obs[i], o, rtol=0, atol=1e-9)
        _assert_info_row(info, i, inf)
    ends = {"collision": 0, "parked": 0, "truncated": 0}
    for t in range(steps):
        actions = rng.uniform(-1.3, 1.3, (venv.num_envs, 2)).astype(np.float32)
        obs, reward, term, trunc, info = venv.step(actions)
        for i, env in enumerate(singles):
            o, r, te, tr, inf = env.step(actions[i])
            assert abs(reward[i] - r) <= 1e-9 and term[i] == te and trunc[i] == tr, (t, i)
            if te or tr:
                assert info["_final_obs"][i] and info["_final_info"][i]
                np.testing.assert_allclose(info["final_obs"][i], o, rtol=0, atol=1e-9)
                _assert_info_row(info["final_info"], i, inf)
                ends["parked"] += inf["is_success"]
                ends["collision"] += inf["collision"]
                ends["truncated"] += tr
                o, inf = env.reset()
            else:
                assert not info.get("_final_obs", np.zeros(venv.num_envs, bool))[i]
            np.testing.assert_allclose(obs[i], o, rtol=0, atol=1e-9)
            _assert_info_row(info, i, inf)
    return ends


@pytest.mark.parametrize("kernel", KERNELS)
def test_same_transitions_as_separate_envs_all_families(kernel):
    steps = 40
    venv = TunnelParkVectorEnv(
        num_envs=len(FAMILIES), family=FAMILIES, kernel=kernel, max_episode_steps=steps
    )
    singles = [gym.make("TunnelPark-v0", family=f, max_episode_steps=steps) for f in FAMILIES]
    ends = _run_against_singles(venv, singles, 260, 11, np.random.default_rng(0))
    assert ends["collision"] > 0 and ends["truncated"] > 0


@pytest.mark.parametrize("kernel", KERNELS)
def test_parks_and_resets_mid_batch_match(kernel):
    n = 3
    scen = gym.make("TunnelPark-v0", family="parallel").unwrapped
    scen.reset(seed=5)
    fixed = scen.scenario
    venv = TunnelParkVectorEnv(num_envs=n, family="parallel", kernel=kernel)
    singles = [gym.make("TunnelPark-v0", family="parallel") for _ in range(n)]
    venv.reset(seed=0, options={"scenario": fixed})
    for i, env in enumerate(singles):
        env.reset(seed=0 + i, options={"scenario": fixed})  # sub-env i is seeded seed + i
    goal = fixed.goal.pose
    obs, info = venv.reset(options={"scenario": fixed, "start": goal})
    assert info["is_success"].all() and list(info["family"]) == ["custom"] * n
    for env in singles:
        env.reset(options={"scenario": fixed, "start": goal})
    obs, reward, term, trunc, info = venv.step(np.zeros((n, 2), np.float32))
    assert term.all() and info["final_info"]["is_success"].all()
    for i, env in enumerate(singles):
        o, r, te, _, inf = env.step(np.zeros(2, np.float32))
        assert te and inf["is_success"] and abs(reward[i] - r) <= 1e-9
        np.testing.assert_allclose(info["final_obs"][i], o, rtol=0, atol=1e-9)
        o, inf = env.reset()  # the autoreset draws from the generator as the single env does
        np.testing.assert_allclose(obs[i], o, rtol=0, atol=1e-9)
        _assert_info_row(info, i, inf)


def test_make_vec_returns_the_native_batch():
    venv = gym.make_vec("TunnelPark-v0", num_envs=4, family="angled", difficulty=0.3)
    assert isinstance(venv.unwrapped, TunnelParkVectorEnv)
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    assert venv.unwrapped.max_episode_steps == 600 and venv.unwrapped.difficulty == 0.3
    single = gym.make("TunnelPark-v0")
    assert venv.single_observation_space == single.observation_space
    assert venv.single_action_space == single.action_space
    assert venv.observation_space.shape == (4, 70) and venv.action_space.shape == (4, 2)
    obs, info = venv.reset(seed=[7, 8, 9, 10])
    assert venv.observation_space.contains(obs)
    obs, *_ = venv.step(venv.action_space.sample())
    assert venv.observation_space.contains(obs)
    # gymnasium's vector wrappers work on it
    rec = gym.wrappers.vector.RecordEpisodeStatistics(
        TunnelParkVectorEnv(num_envs=2, family="parallel", max_episode_steps=5)
    )
    rec.reset(seed=0)
    for _ in range(5):
        _, _, _, trunc, info = rec.step(np.zeros((2, 2), np.float32))
    assert trunc.all() and info["_episode"].all() and list(info["episode"]["l"]) == [5, 5]
    venv.close()


def test_kernel_is_reported_and_numpy_is_the_fallback():
    assert KERNEL in ("numba", "numpy") and (KERNEL == "numba") == HAVE_NUMBA
    assert TunnelParkVectorEnv(num_envs=1).kernel == KERNEL
    assert TunnelParkVectorEnv(num_envs=1, kernel="numpy").kernel == "numpy"


def test_goal_vector_env_matches_the_goal_env():
    venv = TunnelParkGoalVectorEnv(num_envs=2, family="perpendicular")
    singles = [gym.make("TunnelParkGoal-v0", family="perpendicular") for _ in range(2)]
    rng = np.random.default_rng(1)
    # compare step by step from a fresh start
    obs, _ = venv.reset(seed=3)
    for i, env in enumerate(singles):
        o, _ = env.reset(seed=3 + i)
        for key in o:
            np.testing.assert_array_equal(obs[key][i], o[key])
    a = rng.uniform(-1, 1, (2, 2)).astype(np.float32)
    obs, reward, _, _, info = venv.step(a)
    for i, env in enumerate(singles):
        o, r, _, _, inf = env.step(a[i])
        for key in o:
            np.testing.assert_array_equal(obs[key][i], o[key])
        assert r == reward[i]
    infos = [{"speed": info["speed"][i], "collision": info["collision"][i]} for i in range(2)]
    again = venv.compute_reward(obs["achieved_goal"], obs["desired_goal"], infos)
    np.testing.assert_allclose(again, reward, rtol=0, atol=1e-12)


def _state(venv):
    return (
        venv.state.copy(), venv.obs.copy(), venv.steps.copy(),
        [r.bit_generator.state for r in venv.np_random_list], list(venv._scenarios),
    )  # fmt: skip


def _same_state(a, b):
    for x, y in zip(a[:3], b[:3], strict=True):
        np.testing.assert_array_equal(x, y)
    assert a[3] == b[3] and all(p is q for p, q in zip(a[4], b[4], strict=True))


@pytest.mark.parametrize(
    "actions, match",
    [
        (np.zeros((3, 2)), "shape"),
        (np.zeros(2), "shape"),
        (np.array([[0.0, 0.0], [np.nan, 0.0]]), "finite"),
        (np.array([[0.0, np.inf], [0.0, 0.0]]), "finite"),
    ],
)
def test_bad_actions_raise_and_leave_no_state_behind(actions, match):
    venv = TunnelParkVectorEnv(num_envs=2, family="parallel")
    venv.reset(seed=0)
    venv.step(np.full((2, 2), 0.5, np.float32))
    before = _state(venv)
    with pytest.raises(ValueError, match=match):
        venv.step(actions)
    _same_state(before, _state(venv))


@pytest.mark.parametrize("num_envs", [0, -3, 2.5, True])
def test_bad_num_envs_raise(num_envs):
    with pytest.raises(ValueError, match="num_envs"):
        TunnelParkVectorEnv(num_envs=num_envs)


def test_unknown_family_raises_and_a_failed_reset_leaves_no_state_behind():
    with pytest.raises(ValueError, match="family"):
        TunnelParkVectorEnv(num_envs=2, family="diagonal")
    with pytest.raises(ValueError, match="family"):
        TunnelParkVectorEnv(num_envs=2, family=["parallel", "diagonal"])
    with pytest.raises(ValueError, match="2 sub-envs"):
        TunnelParkVectorEnv(num_envs=2, family=["parallel"])
    venv = TunnelParkVectorEnv(num_envs=2, family="parallel")
    venv.reset(seed=0)
    before = _state(venv)
    with pytest.raises(ValueError, match="family"):
        venv.reset(options={"family": "diagonal"})
    _same_state(before, _state(venv))
    with pytest.raises(ValueError, match="collides"):  # the second sub-env's start fails
        venv.reset(options={"start": [0.0, 0.0, 0.0]})
    _same_state(before, _state(venv))


def test_pickle_close_and_render_sub_env_0():
    venv = TunnelParkVectorEnv(num_envs=2, family="parallel", render_mode="rgb_array")
    venv.reset(seed=0)
    venv.step(np.full((2, 2), 0.3, np.float32))
    frame = venv.render()
    assert frame.ndim == 3 and frame.shape[2] == 3
    clone = pickle.loads(pickle.dumps(venv))
    a = np.full((2, 2), -0.2, np.float32)
    np.testing.assert_array_equal(clone.step(a)[0], venv.step(a)[0])
    venv.close()
    clone.close()


def test_sb3_adapter_with_vec_normalize_and_ppo():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from tunnelpark_gym.vector.sb3 import make_vec_env

    raw = make_vec_env(4, seed=0, family="parallel", max_episode_steps=6)
    raw.reset()
    for _ in range(6):
        obs, rewards, dones, infos = raw.step(np.zeros((4, 2), np.float32))
    assert dones.all() and rewards.dtype == np.float32
    assert all("is_success" in i and "episode" in i for i in infos)
    assert all(i["terminal_observation"].shape == (70,) for i in infos)
    assert all(i["TimeLimit.truncated"] for i in infos)
    venv = VecNormalize(make_vec_env(4, seed=0, family="parallel", max_episode_steps=20))
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, seed=0, verbose=0)
    model.learn(64)
    assert model.num_timesteps == 64
    venv.close()


def test_scenes_drawn_ahead_by_a_worker_are_the_single_envs():
    n, steps = 3, 12
    fams = ["mixed", "parallel", "cluttered"]
    venv = TunnelParkVectorEnv(num_envs=n, family=fams, max_episode_steps=steps, scene_workers=1)
    singles = [gym.make("TunnelPark-v0", family=f, max_episode_steps=steps) for f in fams]
    try:
        ends = _run_against_singles(venv, singles, 120, 4, np.random.default_rng(2))
        assert ends["truncated"] + ends["collision"] >= 2 * n
        # an explicit reset drops the scenes drawn ahead and rewinds the generators
        obs, _ = venv.reset()
        for i, env in enumerate(singles):
            np.testing.assert_array_equal(obs[i], env.reset()[0])
        clone = pickle.loads(pickle.dumps(venv))
        np.testing.assert_array_equal(clone.reset()[0], venv.reset()[0])
        clone.close()
    finally:
        venv.close()


@pytest.mark.parametrize("workers", [0, 1])
def test_a_masked_reset_begins_new_episodes_for_the_masked_cars_only(workers):
    """``options["reset_mask"]`` (Gymnasium's partial reset): a masked car draws the scene its
    autoreset would have drawn; the others keep their episodes, bit for bit."""
    n, cut = 3, 5
    kw = dict(family="perpendicular", difficulty=0.5, scene_workers=workers)
    limited = TunnelParkVectorEnv(n, max_episode_steps=cut, **kw)
    masked = TunnelParkVectorEnv(n, **kw)
    try:
        limited.reset(seed=10)
        masked.reset(seed=10)
        zero = np.zeros((n, 2))
        for t in range(cut):
            o_lim, *_, i_lim = limited.step(zero)  # every car's time limit: autoreset
            if t < cut - 1:
                masked.step(zero)
        o_all, i_all = masked.reset(options={"reset_mask": np.ones(n, dtype=bool)})
        np.testing.assert_array_equal(o_all, o_lim)
        assert list(i_all["scenario"]) == list(i_lim["scenario"])
        assert masked.steps.tolist() == [0] * n
        masked.step(np.full((n, 2), 0.5))
        keep = masked.state[[0, 2]].copy(), masked.steps[[0, 2]].copy()
        o1, i1 = masked.reset(options={"reset_mask": np.array([False, True, False])})
        np.testing.assert_array_equal(masked.state[[0, 2]], keep[0])
        np.testing.assert_array_equal(masked.steps[[0, 2]], keep[1])
        assert masked.steps[1] == 0 and i1["scenario"][1] != i_all["scenario"][1]
        # with a seed, the masked car starts as a fresh env with that seed does
        o2, i2 = masked.reset(
            seed=[None, 99, None], options={"reset_mask": np.eye(n, dtype=bool)[1]}
        )
        single = TunnelParkVectorEnv(1, **kw)
        o_s, i_s = single.reset(seed=99)
        single.close()
        np.testing.assert_array_equal(o2[1], o_s[0])
        assert i2["scenario"][1] == i_s["scenario"][0]
        np.testing.assert_array_equal(o2[[0, 2]], o1[[0, 2]])
    finally:
        limited.close()
        masked.close()


def test_bad_reset_masks_raise_and_change_nothing():
    env = TunnelParkVectorEnv(2, family="parallel")
    with pytest.raises(gym.error.ResetNeeded):
        env.reset(options={"reset_mask": np.array([True, False])})
    env.reset(seed=3)
    before = env.state.copy()
    for mask, err, match in [
        ([True, False], TypeError, "numpy array"),
        (np.array([1, 0]), TypeError, "dtype bool"),
        (np.ones(3, dtype=bool), ValueError, "shape"),
        (np.zeros(2, dtype=bool), ValueError, "at least one"),
    ]:
        with pytest.raises(err, match=match):
            env.reset(options={"reset_mask": mask})
    np.testing.assert_array_equal(env.state, before)


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed")
@pytest.mark.parametrize(
    "lidar",
    [{"n_rays": 64}, {"n_rays": 7}, {"n_rays": 1}, {"n_rays": 0}, {"n_rays": 24, "fov": 2.0}],
    ids=["64", "7", "1", "0", "fov2"],
)
def test_compiled_lidar_and_collision_equal_the_single_envs_on_random_poses(lidar):
    """The compiled kernel culls edges and rays; the numpy kernel runs the single env's
    World: on random poses near the goals (many touching or inside obstacles) both agree."""
    from tunnelpark_gym.vector import kernels

    n = 48
    families = [FAMILIES[i % len(FAMILIES)] for i in range(n)]
    fast = TunnelParkVectorEnv(num_envs=n, family=families, kernel="numba", lidar=lidar)
    slow = TunnelParkVectorEnv(num_envs=n, family=families, kernel="numpy", lidar=lidar)
    fast.reset(seed=21)
    slow.reset(seed=21)
    rng = np.random.default_rng(4)
    hits = 0
    for spread in (0.5, 1.5, 3.0, 6.0):
        state = np.zeros((n, 5))
        state[:, :2] = fast.goals_pose[:, :2] + rng.normal(0.0, spread, (n, 2))
        state[:, 2] = rng.uniform(-4.0, 4.0, n)
        for env in (fast, slow):
            env.state[:] = state
            kernels.step_cars(env, env._all, False)
        np.testing.assert_array_equal(fast.collision, slow.collision)
        np.testing.assert_allclose(fast.obs, slow.obs, rtol=0, atol=1e-9)
        hits += int(fast.collision.sum())
    assert 0 < hits < 4 * n  # both outcomes exercised


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed")
def test_cars_split_over_threads_give_the_one_thread_numbers(monkeypatch):
    """A batch of >= PARALLEL_MIN cars is stepped on numba's threads: the same bits as one."""
    from tunnelpark_gym.vector import kernels

    n, steps = max(kernels.PARALLEL_MIN, 80), 120
    runs = []
    for threshold in (kernels.PARALLEL_MIN, 10**9):
        monkeypatch.setattr(kernels, "PARALLEL_MIN", threshold)
        venv = TunnelParkVectorEnv(num_envs=n, family="mixed", max_episode_steps=50)
        rng = np.random.default_rng(3)
        obs, _ = venv.reset(seed=11)
        out = [obs.copy()]
        for _ in range(steps):
            obs, rew, term, trunc, _ = venv.step(rng.uniform(-1, 1, (n, 2)))
            out += [obs.copy(), rew.copy(), term.copy(), trunc.copy()]
        venv.close()
        runs.append(out)
    assert any(t.any() for t in runs[0][3::4]) and any(t.any() for t in runs[0][4::4])
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(a, b)
