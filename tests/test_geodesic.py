"""The obstacle-aware axle distances of the geodesic shaping term (learning/geodesic.py)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

import tunnelpark_gym.learning.geodesic as geodesic
from tunnelpark_gym.learning.geodesic import AxleDistances

L = 2.8  # wheelbase


def _scene():
    """A 20 x 10 m region with a wall (owner 0) across x 9..11 from y 0 to 7, a gap above it;
    the goal's P at (5, 2), heading +x (its F at (7.8, 2))."""
    wall = np.array([[9, 0, 11, 0], [11, 0, 11, 7], [11, 7, 9, 7], [9, 7, 9, 0]], float)
    border = np.array([[0, 0, 20, 0], [20, 0, 20, 10], [20, 10, 0, 10], [0, 10, 0, 0]], float)
    edges = np.concatenate([wall, border])[None]
    return SimpleNamespace(
        regions=np.array([[0.0, 0.0, 20.0, 10.0]]),
        edges=edges,
        owner=np.array([[0] * 4 + [-1] * 4]),
        n_edges=np.array([8]),
        goals_pose=np.array([[5.0, 2.0, 1.0, 0.0]]),
    )


def _axles(**kw):
    a = AxleDistances(1, L, **kw)
    a.refresh(_scene())
    return a


def test_axle_distance_is_zero_at_the_goal_and_straight_in_the_open():
    a = _axles()
    np.testing.assert_allclose(a.distance(np.array([[5.0, 2.0, 0.0]])), [0.0], atol=1e-12)
    # 2 m to the side, aligned: both axles 2 m off (grid distances along an axis are exact)
    np.testing.assert_allclose(a.distance(np.array([[5.0, 4.0, 0.0]])), [2.0], atol=0.05)
    # 1.5 m straight behind: the straight line
    np.testing.assert_allclose(a.distance(np.array([[3.5, 2.0, 0.0]])), [1.5], atol=0.05)


def test_a_car_parked_the_wrong_way_round_costs_a_wheelbase():
    """P where F belongs and F where P belongs: each axle a wheelbase from its goal point."""
    a = _axles()
    wrong = np.array([[5.0 + L, 2.0, math.pi]])
    np.testing.assert_allclose(a.distance(wrong), [L], atol=0.05)
    turned = np.array([[5.0, 2.0, 0.16]])  # heading off: F swings by about L * 0.16
    assert 0.5 * L * 0.16 * 0.9 < a.distance(turned)[0] < 0.5 * L * 0.16 * 1.1


def test_distances_go_round_obstacles_not_through_them():
    a = _axles()
    p = np.array([[15.0, 2.0]])  # behind the wall: 10 m straight, the way round is ~15 m
    d = a.point_distance(p, np.array([0]), 0)[0]
    way_round = math.hypot(5.0, 7.0 - 2.0 + 0.6) + math.hypot(15.0 - 10.0, 7.6 - 2.0)
    assert d > 0.95 * way_round > 10.0 * 1.3
    # without the wall the same point is the straight line away
    free = _scene()
    free.edges, free.owner, free.n_edges = free.edges[:, 4:], free.owner[:, 4:], np.array([4])
    b = AxleDistances(1, L)
    b.refresh(free)
    assert b.point_distance(p, np.array([0]), 0)[0] == pytest.approx(10.0, abs=0.1)
    # a point inside the wall (beyond the margin of its edges) costs more than the way round
    inside = a.point_distance(np.array([[10.0, 3.0]]), np.array([0]), 0)[0]
    assert inside > math.hypot(5.0, 1.0) + 1.0


def test_refresh_rebuilds_only_the_cars_asked_for_and_bad_settings_raise():
    two = _scene()
    for k in ("regions", "edges", "owner", "n_edges", "goals_pose"):
        setattr(two, k, np.concatenate([getattr(two, k)] * 2))
    a = AxleDistances(2, L)
    a.refresh(two)
    before = a.fields.copy()
    two.goals_pose[1] = (15.0, 2.0, -1.0, 0.0)  # car 1's next scene: the goal behind the wall
    a.refresh(two, [1])
    np.testing.assert_array_equal(a.fields[0], before[0])
    st = np.array([[15.0, 2.0, math.pi]] * 2)
    d = a.distance(st)
    assert d[1] == pytest.approx(0.0, abs=1e-12) and d[0] > 10.0
    np.testing.assert_allclose(a.distance(st[1:], [1]), d[1:])
    for kw, name in (({"resolution": 0.0}, "resolution"), ({"penalty": 0.5}, "penalty"),
                     ({"margin": -1.0}, "margin"), ({"reach": 0.0}, "reach")):  # fmt: skip
        with pytest.raises(ValueError, match=f"AxleDistances.{name}"):
            AxleDistances(1, L, **kw)


def test_the_lean_loop_keeps_every_cars_fields_on_its_current_scene(tmp_path, monkeypatch):
    """Episodes of 4 steps: every car changes scene several times; at the end the loop's
    fields are those a fresh build on the env's scenes gives, and the potential used them."""
    import gymnasium as gym

    from tunnelpark_gym.learning.model import PolicySpec, make_ppo
    from tunnelpark_gym.learning.ppo import LeanPPOConfig, Shaping, train_lean_ppo

    made = []

    class Recording(AxleDistances):
        def __init__(self, *args, **kw):
            super().__init__(*args, **kw)
            made.append(self)

        def refresh(self, env, idx=None):
            self.env = env
            super().refresh(env, idx)

    monkeypatch.setattr(geodesic, "AxleDistances", Recording)
    env = gym.make("tunnelpark_gym:TunnelPark-v0")
    model = make_ppo(env.observation_space, env.action_space, PolicySpec((16,), "tanh", -0.5), 0)
    cfg = LeanPPOConfig(total_steps=4 * 16 * 2, n_envs=4, n_steps=16, epochs=1, minibatch=32,
                        eval_every=2, eval_episodes=1, threads=1,
                        shaping=Shaping(position=0.0, geodesic=1.0))  # fmt: skip
    train_lean_ppo(model, cfg, ("perpendicular", "parallel"), 0.5, tmp_path, seed=0,
                   val_seeds=[123], max_episode_steps=4, progress=False)  # fmt: skip
    (a,) = made
    fresh = AxleDistances(a.n, a.wheelbase)
    fresh.refresh(a.env)
    np.testing.assert_array_equal(a.shape, fresh.shape)
    for i in range(a.n):
        nx, ny = a.shape[i]
        np.testing.assert_array_equal(a.fields[i, :, :ny, :nx], fresh.fields[i, :, :ny, :nx])
