"""Rendering: frames of the right shape and dtype, overlays, human mode headless, RecordVideo."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from matplotlib.figure import Figure

import tunnelpark_gym  # noqa: F401  (registers the ids)
from planners.datatypes import Trajectory, Tunnel
from tunnelpark_gym.rendering import draw_scene


def test_rgb_array_frames_and_overlays():
    env = gym.make(
        "TunnelPark-v0", family="perpendicular", render_mode="rgb_array", render_size=(320, 240)
    )
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    env.step(np.array([1.0, 1.0], dtype=np.float32))
    moved = env.render()
    assert np.any(moved != frame)  # the car moved
    s = env.unwrapped.scenario
    t = np.linspace(0.0, 5.0, 11)
    states = np.column_stack(
        [
            np.linspace(s.start.x, s.goal.x, 11),
            np.linspace(s.start.y, s.goal.y, 11),
            np.zeros((11, 3)),
        ]
    )
    traj = Trajectory(t, states, np.zeros((11, 2)))
    box = np.array([[[0, 0], [1, 0], [1, 1], [0, 1]]], dtype=float) + s.goal.pose[:2]
    env.unwrapped.set_overlay(trajectory=traj, tunnels=[Tunnel(box)], label="expert")
    with_overlay = env.render()
    assert with_overlay.shape == frame.shape and np.any(with_overlay != moved)
    with pytest.raises(ValueError, match="Trajectory"):
        env.unwrapped.set_overlay(trajectory="path")
    env.reset(seed=1)  # overlays end with the episode
    assert env.unwrapped._overlay == {}
    env.close()


def test_human_mode_headless_warns_and_returns_none():
    env = gym.make("TunnelPark-v0", render_mode="human")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env.reset(seed=0)
        assert env.render() is None
    assert any("interactive matplotlib backend" in str(w.message) for w in caught)
    env.close()


def test_draw_scene_on_an_axes():
    env = gym.make("TunnelPark-v0", family="angled")
    env.reset(seed=2)
    fig = Figure()
    ax = fig.add_subplot()
    u = env.unwrapped
    x, y, th = u.state[:3]
    draw_scene(
        ax,
        u.scenario,
        u.vehicle,
        u.state,
        rays=u.world.ray_segments(x, y, th, u.world.lidar(x, y, th)),
    )
    assert len(ax.patches) >= 3 and len(ax.collections) >= 2


def test_record_video(tmp_path):
    pytest.importorskip("moviepy")
    env = gym.make("TunnelPark-v0", family="parallel", render_mode="rgb_array", max_episode_steps=8)
    out = tmp_path / "videos"
    env = gym.wrappers.RecordVideo(
        env, str(out), episode_trigger=lambda e: True, disable_logger=True
    )
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(np.array([0.5, 0.0], dtype=np.float32))
        done = term or trunc
    env.close()
    assert list(out.glob("*.mp4"))


def test_gymnasium_render_check():
    from gymnasium.utils.env_checker import check_env

    env = gym.make("TunnelPark-v0", family="parallel", render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the wrapped-env note, and human mode shows nothing here
        check_env(env)  # also renders in every mode of metadata["render_modes"]
