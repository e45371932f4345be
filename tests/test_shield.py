"""The lidar braking shield: it brakes for what the lidar sees, leaves free driving alone, and
keeps a car that drives at full throttle from ever colliding in the real env."""

import json

import gymnasium as gym
import numpy as np
import pytest

from tunnelpark_gym.learning.policy import Policy, load_policy
from tunnelpark_gym.learning.rollout import run_episode
from tunnelpark_gym.learning.shield import LidarShield, ShieldedModel, ShieldedPolicy, ShieldMemory

N_RAYS = 64
FRONT, REAR = N_RAYS // 2, 0  # ray k points at -pi + 2 pi k / n: k = 32 is straight ahead


def _obs(v=0.0, phi=0.0, lidar=None):
    obs = np.zeros(6 + N_RAYS, np.float32)
    obs[0], obs[1] = v / 3.0, phi / 0.7
    obs[6:] = 1.0 if lidar is None else lidar
    return obs


def _wall(ray: int, clearance_m: float, width: int = 5):
    lid = np.ones(N_RAYS, np.float32)
    for k in range(ray - width, ray + width + 1):
        lid[k % N_RAYS] = clearance_m / 10.0
    return lid


def test_nothing_in_range_leaves_every_action_alone():
    shield = LidarShield()
    rng = np.random.default_rng(0)
    obs = np.stack([_obs(v=float(v)) for v in rng.uniform(-3, 3, 32)])
    act = rng.uniform(-1, 1, (32, 2)).astype(np.float32)
    out, braked = shield.filter(obs, act)
    assert not braked.any()
    np.testing.assert_array_equal(out, act)


def test_it_brakes_for_an_obstacle_ahead_and_not_for_one_behind():
    shield = LidarShield()
    ahead = np.stack([_obs(v=2.0, lidar=_wall(FRONT, 0.5)), _obs(v=2.0, lidar=_wall(REAR, 0.5))])
    out, braked = shield.filter(ahead, np.array([[1.0, 0.3], [1.0, 0.3]], np.float32))
    assert braked.tolist() == [True, False]
    assert out[0, 0] == -1.0 and out[0, 1] == pytest.approx(0.3)  # full brake, steering kept
    np.testing.assert_allclose(out[1], [1.0, 0.3])
    # reversing toward the obstacle behind is braked too (u0 > 0 slows a reversing car)
    rev, b = shield.filter(_obs(v=-2.0, lidar=_wall(REAR, 0.5)), np.array([-1.0, 0.0]))
    assert b.tolist() == [True] and rev[0] == 1.0


def test_far_enough_obstacles_leave_room_to_stop():
    """Stopping from 2 m/s takes 0.5 m plus the period's own travel: 3 m ahead is safe."""
    shield = LidarShield()
    _, braked = shield.filter(_obs(v=2.0, lidar=_wall(FRONT, 3.0)), np.array([0.0, 0.0]))
    assert not braked.any()
    _, braked = shield.filter(_obs(v=2.0, lidar=_wall(FRONT, 0.4)), np.array([0.0, 0.0]))
    assert braked.all()


def test_bad_observations_name_the_problem():
    with pytest.raises(ValueError, match=r"\(N, 70\)"):
        LidarShield().filter(np.zeros((3, 20)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="n_rays = 0"):
        from tunnelpark_gym.world import LidarSpec

        LidarShield(lidar=LidarSpec(n_rays=0))


class _FullThrottle(Policy):
    def act(self, obs):
        return np.array([1.0, 0.0], np.float32)


@pytest.mark.parametrize("family", ["perpendicular", "cluttered"])
def test_a_full_throttle_car_collides_without_the_shield_and_never_with_it(family):
    env = gym.make("TunnelPark-v0", family=family, max_episode_steps=150)
    plain = run_episode(env, _FullThrottle(name="throttle"), seed=3, family=family)
    assert plain.outcome == "collision"
    pol = ShieldedPolicy(name="throttle+shield", inner=_FullThrottle(name="throttle"))
    shielded = run_episode(env, pol, seed=3, family=family)
    assert shielded.outcome == "timeout"
    assert pol.braked > 0
    assert abs(shielded.states[-1][3]) < 0.05  # it came to rest in front of what it met


def test_shielded_model_filters_batched_predictions():
    class Model:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.tile([1.0, 0.0], (len(obs), 1)).astype(np.float32), state

    m = ShieldedModel(Model(), LidarShield())
    obs = np.stack([_obs(v=2.0, lidar=_wall(FRONT, 0.3)), _obs(v=2.0)])
    act, _ = m.predict(obs, deterministic=True)
    assert act[0, 0] == -1.0 and act[1, 0] == 1.0 and (m.braked, m.actions) == (1, 2)


def test_load_policy_takes_the_shield_suffix():
    pol = load_policy("random+shield")
    assert isinstance(pol, ShieldedPolicy) and pol.name == "random+shield"
    with pytest.raises(ValueError, match="learned policies"):
        load_policy("planner+shield")
    with pytest.raises(ValueError, match="unknown policy"):
        load_policy("nonsense+shield")


def test_its_points_lie_on_the_obstacles_and_its_motion_is_the_envs():
    from shapely.geometry import Point, Polygon, box
    from shapely.ops import unary_union

    env = gym.make("TunnelPark-v0", family="perpendicular")
    obs, info = env.reset(seed=0)
    base = env.unwrapped
    shield = LidarShield.from_env(env)
    sc = base.scenario
    edges = unary_union([Polygon(p) for p in sc.obstacles]).boundary.union(box(*sc.region).boundary)
    off = base.vehicle.centre_offset
    rng = np.random.default_rng(1)
    n_checked = 0
    for _ in range(40):
        x, y, th = info["state"][:3]
        cx, cy = x + off * np.cos(th), y + off * np.sin(th)
        px, py, ok = shield.points(obs[None].astype(np.float64))
        for k in np.flatnonzero(ok[0, :N_RAYS]):  # the rays' own hits
            wx = cx + np.cos(th) * px[0, k] - np.sin(th) * py[0, k]
            wy = cy + np.sin(th) * px[0, k] + np.cos(th) * py[0, k]
            assert edges.distance(Point(wx, wy)) < 1e-4
            n_checked += 1
        a = rng.uniform(-1, 1, 2)
        dx, dy, dth = (m[0] for m in shield.motion(obs[None].astype(np.float64), a[None]))
        obs, _, term, trunc, info = env.step(a)
        x2, y2, th2 = info["state"][:3]
        want = (x2 + off * np.cos(th2), y2 + off * np.sin(th2))
        got = (cx + np.cos(th) * dx - np.sin(th) * dy, cy + np.sin(th) * dx + np.cos(th) * dy)
        assert np.hypot(want[0] - got[0], want[1] - got[1]) < 5e-3
        assert abs((th + dth - th2 + np.pi) % (2 * np.pi) - np.pi) < 5e-3
        if term or trunc:
            break
    assert n_checked > 500


def test_memory_carries_points_into_the_new_frame_and_forgets_new_episodes():
    mem = ShieldMemory(frames=3)
    pts = (np.array([[5.0]]), np.array([[0.0]]), np.array([[True]]))
    mem.recall(pts)
    mem.moved((np.array([1.0]), np.array([0.0]), np.array([np.pi / 2])))  # 1 m on, turn left
    px, py, ok = mem.recall((np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1), bool)))
    # the point was 4 m ahead; after a quarter turn to the left it is 4 m to the right
    np.testing.assert_allclose([px[0, 1], py[0, 1]], [0.0, -4.0], atol=1e-12)
    assert ok.tolist() == [[False, True]]
    mem.clear(np.array([True]))
    assert not mem.recall((np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1), bool)))[2].any()


def test_a_wall_seen_once_still_stops_the_car_when_the_rays_lose_it():
    shield, mem = LidarShield(), ShieldMemory(frames=5)
    wall = _obs(v=2.0, lidar=_wall(FRONT, 1.0))
    _, braked = shield.filter(wall, np.array([-1.0, 0.0]), mem)  # braking already: left alone
    assert not braked.any()
    blind = _obs(v=2.0)  # the next frame sees nothing: only memory knows the wall, 0.82 m off
    _, braked = shield.filter(blind, np.array([1.0, 0.0]), mem)
    assert braked.all()
    _, braked = shield.filter(blind, np.array([1.0, 0.0]))
    assert not braked.any()


def test_bench_shield_counts_bare_and_shielded_collisions(capsys):
    from experiments import bench_shield

    bare, shielded, runs = bench_shield.collisions("perpendicular", 2.0, [3], [0.0], 5, 0.05)
    assert runs == 2 and bare == 2 and shielded < bare  # forward and reverse, both crash bare
    assert bench_shield.main(["--family", "parallel", "--scenes", "1", "--speed", "1",
                              "--steering", "0", "--json"]) == 0  # fmt: skip
    row = json.loads(capsys.readouterr().out.strip())
    assert row["runs"] == 2 and row["bare"] >= row["shielded"]
    with pytest.raises(SystemExit):
        bench_shield.main(["--speed", "5"])


def test_shielded_model_forgets_a_car_s_points_when_its_episode_starts():
    class Model:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.tile([1.0, 0.0], (len(obs), 1)).astype(np.float32), state

    wall = np.stack([_obs(v=2.0, lidar=_wall(FRONT, 1.0))] * 2)
    blind = np.stack([_obs(v=2.0)] * 2)
    m = ShieldedModel(Model(), LidarShield())
    m.predict(wall, episode_start=np.array([True, True]))
    act, _ = m.predict(blind, episode_start=np.array([False, True]))  # car 1 began anew
    assert act[0, 0] == -1.0 and act[1, 0] == 1.0  # car 0 still knows the wall; car 1 does not


class _ThrottleModel:
    """An SB3-style learner that always asks for full throttle."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.array([1.0, 0.0], np.float32), state


class _BrakeLabeller:
    """A stand-in expert whose every label is a full brake (no planning in a unit test)."""

    info: dict = {}

    def predict(self, obs, deterministic=True):
        return np.array([-1.0, 0.0], np.float32), None


def test_dagger_rollouts_behind_the_shield_stop_where_the_bare_learner_collides():
    from tunnelpark_gym.learning.rollout import RolloutSettings, labelled_episode

    env = gym.make("TunnelPark-v0", family="perpendicular", max_episode_steps=150)
    runs = {}
    for shield in (False, True):
        st = RolloutSettings("perpendicular", 0.5, beta=0.0, shield=shield)
        runs[shield] = labelled_episode(env, _BrakeLabeller(), 3, st, _ThrottleModel())
    assert runs[False].collision and not runs[True].collision
    assert runs[True].truncated and runs[True].steps == 150
    executed = runs[True].executed
    assert (executed[:, 0] == 1.0).any() and (executed[:, 0] < 1.0).any()  # it drove, then braked
    np.testing.assert_array_equal(runs[True].labels[:, 0], -1.0)  # the labels stay the expert's
    with pytest.raises(ValueError, match="shield"):
        RolloutSettings("perpendicular", 0.5, shield=1)


def test_the_compiled_test_answers_as_the_numpy_code_on_real_scenes():
    """``LidarShield.unsafe``'s numba loop (where numba is installed) and its numpy code agree
    car for car, on the observations of real scenes with remembered points and random actions."""
    from tunnelpark_gym.learning.shield import _unsafe_jit
    from tunnelpark_gym.vector import TunnelParkVectorEnv

    if _unsafe_jit is None:
        pytest.skip("numba is not installed: only the numpy code runs")
    fams = ["perpendicular", "parallel", "cluttered", "lot"] * 8
    env = TunnelParkVectorEnv(len(fams), family=fams, difficulty=0.5)
    obs, _ = env.reset(seed=list(range(len(fams))))
    fast, slow = LidarShield.from_env(env), LidarShield.from_env(env)
    slow.compiled = False
    memory = ShieldMemory()
    rng = np.random.default_rng(0)
    braked = 0
    for _ in range(40):
        act = rng.uniform(-1, 1, (len(fams), 2))
        pts = memory.recall(fast.points(obs.astype(np.float64)))
        a = fast.unsafe(obs.astype(np.float64), act, pts)
        b = slow.unsafe(obs.astype(np.float64), act, pts)
        np.testing.assert_array_equal(a, b)
        braked += int(a.sum())
        act[a, 0] = fast._braking(obs[a, 0] * fast.vehicle.v_max)
        memory.moved(fast.motion(obs.astype(np.float64), act))
        obs, _, term, trunc, _ = env.step(act.astype(np.float32))
        memory.clear(term | trunc)
    assert 0 < braked < 40 * len(fams)  # both answers occur
