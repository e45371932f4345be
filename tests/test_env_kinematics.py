"""The env's step function: eq. (1) as the planner has it, analytic motions, saturation."""

import math

import gymnasium as gym
import numpy as np
import pytest

import tunnelpark_gym  # noqa: F401  (registers the ids)
from planners.datatypes import Configuration, Scenario
from planners.kinematics import rollout
from planners.vehicle import VehicleParams
from tunnelpark_gym.env import integrate_control

VEH = VehicleParams()


def open_env(**kwargs):
    """The env on an empty 200 m x 200 m lot (nothing to hit), and its scenario."""
    env = gym.make("TunnelPark-v0", **kwargs)
    scen = Scenario(Configuration(0, 0, 0), Configuration(30, 30, 1.0), (), (-100, -100, 100, 100))
    return env, scen


@pytest.mark.parametrize("substeps", [1, 2, 5])
def test_integrator_equals_planner_rollout_without_saturation(substeps):
    rng = np.random.default_rng(substeps)
    for _ in range(20):
        s0 = np.concatenate(
            [rng.uniform(-5, 5, 2), rng.uniform(-3, 3, 1), rng.uniform(-1, 1, 2) * [1.0, 0.3]]
        )
        u = rng.uniform(-1, 1, 2) * [1.0, 0.2]  # small enough not to saturate in 0.1 s
        mine = integrate_control(s0, u[0], u[1], 0.1, VEH, substeps)
        ref = rollout(s0, u[None], 0.1, VEH.wheelbase, method="rk4", substeps=substeps)[-1]
        np.testing.assert_allclose(mine, ref, rtol=0, atol=1e-12)


def test_env_step_uses_the_integrator_with_the_paper_controls():
    env, scen = open_env()
    env.reset(seed=0, options={"scenario": scen, "start": [1.0, 2.0, 0.3, 0.5, 0.1]})
    state = env.unwrapped.state
    for u in ([0.5, -0.4], [-1.0, 1.0], [0.2, 0.0]):
        env.step(np.array(u, dtype=np.float32))
        u32 = np.array(u, dtype=np.float32).astype(float)
        state = np.array(integrate_control(state, 4.0 * u32[0], 0.5 * u32[1], 0.1, VEH, 1))
        np.testing.assert_array_equal(env.unwrapped.state, state)


def test_straight_drive_with_speed_saturation():
    # full throttle from rest along theta: v = a t until v_max at t* = 0.75 s (inside a step)
    env, scen = open_env()
    th = 0.4
    env.reset(seed=0, options={"scenario": scen, "start": [0.0, 0.0, th, 0.0, 0.0]})
    for _ in range(20):
        env.step(np.array([1.0, 0.0], dtype=np.float32))
    t, t_star = 2.0, VEH.v_max / VEH.a_max
    d = 0.5 * VEH.a_max * t_star**2 + VEH.v_max * (t - t_star)
    x, y, theta, v, phi = env.unwrapped.state
    assert v == VEH.v_max
    np.testing.assert_allclose(
        [x, y, theta, phi], [d * math.cos(th), d * math.sin(th), th, 0.0], atol=1e-12
    )


def test_reverse_saturates_at_minus_v_max():
    s = (0.0, 0.0, 0.0, -2.9, 0.0)
    x, _, _, v, _ = integrate_control(s, -4.0, 0.0, 0.1, VEH)
    assert v == -VEH.v_max
    t_star = 0.1 / 4.0  # from -2.9 to -3.0 at -4 m/s^2
    np.testing.assert_allclose(
        x, -2.9 * t_star - 2.0 * t_star**2 - 3.0 * (0.1 - t_star), atol=1e-12
    )


def test_constant_steer_arc_against_the_circle():
    env, scen = open_env()
    phi, v = 0.4, 2.0
    env.reset(seed=0, options={"scenario": scen, "start": [0.0, 0.0, 0.0, v, phi]})
    for _ in range(30):
        env.step(np.zeros(2, dtype=np.float32))
    R = VEH.wheelbase / math.tan(phi)
    ang = v * 3.0 / R
    x, y, theta, vv, pp = env.unwrapped.state
    np.testing.assert_allclose(
        [x, y, theta], [R * math.sin(ang), R * (1 - math.cos(ang)), ang], atol=1e-7
    )
    assert (vv, pp) == (v, phi)


def test_steering_rate_saturates_at_phi_max():
    # phi = omega t until Phi_max at t* = 1.4 s; theta = integral of v tan(phi) / L_W
    v, om = 1.0, VEH.omega_max
    s = (0.0, 0.0, 0.0, v, 0.0)
    for _ in range(20):
        s = integrate_control(s, 0.0, om, 0.1, VEH)
    t_star = VEH.phi_max / om
    theta = -v / (VEH.wheelbase * om) * math.log(math.cos(VEH.phi_max))
    theta += v * math.tan(VEH.phi_max) / VEH.wheelbase * (2.0 - t_star)
    assert s[4] == VEH.phi_max
    assert abs(s[2] - theta) < 1e-6


@pytest.mark.parametrize(("substeps", "one_step", "thirty_s"), [(1, 2e-8, 5e-7), (2, 2e-9, 3e-8)])
def test_error_on_the_tightest_fastest_arc_is_as_documented(substeps, one_step, thirty_s):
    phi, v, dt = VEH.phi_max, VEH.v_max, 0.1
    R = VEH.wheelbase / math.tan(phi)

    def exact(t):
        a = v * t / R
        return np.array([R * math.sin(a), R * (1 - math.cos(a))])

    s = (0.0, 0.0, 0.0, v, phi)
    s = integrate_control(s, 0.0, 0.0, dt, VEH, substeps)
    assert np.linalg.norm(np.array(s[:2]) - exact(dt)) < one_step
    for _ in range(299):
        s = integrate_control(s, 0.0, 0.0, dt, VEH, substeps)
    assert np.linalg.norm(np.array(s[:2]) - exact(30.0)) < thirty_s


def test_actions_out_of_range_are_clipped():
    env, scen = open_env()
    env.reset(seed=0, options={"scenario": scen})
    env.step(np.array([5.0, -7.0], dtype=np.float32))
    a = env.unwrapped.state
    env.reset(seed=0, options={"scenario": scen})
    env.step(np.array([1.0, -1.0], dtype=np.float32))
    np.testing.assert_array_equal(a, env.unwrapped.state)


def test_control_and_action_maps_are_inverse():
    env = gym.make("TunnelPark-v0").unwrapped
    u = np.array([[0.25, -0.5], [1.0, 1.0]])
    c = env.action_to_control(u)
    np.testing.assert_allclose(c, [[1.0, -0.25], [4.0, 0.5]])
    np.testing.assert_allclose(env.control_to_action(c), u, atol=1e-7)
