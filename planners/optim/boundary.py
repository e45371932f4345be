"""Boundary values and initial guesses of problem (5): eq. (3) with headings unwrapped to a
guess (:func:`boundary_from`), the guess resampled and made consistent (:func:`prepare_guess`),
and the explicit-Euler defects of a trajectory (:func:`euler_defects`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..datatypes import Configuration, Trajectory
from ..vehicle import VehicleParams

__all__ = ["Boundary", "boundary_from", "euler_defects", "prepare_guess"]


@dataclass(frozen=True)
class Boundary:
    """Boundary values of eq. (3) with the headings unwrapped to match an initial guess."""

    start_state: np.ndarray  # (5,) x, y, theta, v, phi
    start_control: np.ndarray  # (2,) a, omega
    goal_state: np.ndarray
    goal_control: np.ndarray


def _unwrap_to(theta: float, reference: float) -> float:
    return float(theta + 2.0 * math.pi * round((reference - theta) / (2.0 * math.pi)))


def boundary_from(start: Configuration, goal: Configuration, guess: Trajectory) -> Boundary:
    """Eq. (3) values; start and goal headings are shifted by multiples of 2 pi to the guess's."""
    th = np.unwrap(guess.theta)
    s = start.state.copy()
    g = goal.state.copy()
    s[2] = _unwrap_to(s[2], float(th[0]))
    g[2] = _unwrap_to(g[2], float(th[-1]))
    return Boundary(s, start.control, g, goal.control)


def euler_defects(traj: Trajectory, wheelbase: float) -> np.ndarray:
    """``s_{k+1} - (s_k + dt f(s_k, u_k))`` for each element (N, 5): zero for an exact solution."""
    from ..kinematics import euler_step

    s = traj.states.copy()
    s[:, 2] = np.unwrap(s[:, 2])
    dt = np.diff(traj.t)[:, None]
    pred = euler_step(s[:-1], traj.controls[:-1], 1.0, wheelbase)  # dt = 1 gives s + f
    pred = s[:-1] + dt * (pred - s[:-1])
    return s[1:] - pred


def prepare_guess(
    guess: Trajectory, n: int, boundary: Boundary, vehicle: VehicleParams
) -> tuple[np.ndarray, np.ndarray, float]:
    """The initial guess on ``n + 1`` nodes, made consistent where that is free to do.

    ``guess`` is resampled evenly in time (heading unwrapped). Then the speed and steering
    profiles are made to satisfy their own Euler equations within the bounds (2): ``phi`` is
    rate-limited to ``Omega_max`` forward from ``phi(0)`` and backward from ``phi(t_f)``, ``v``
    follows ``a(0)`` over the first element, and ``a``, ``omega`` are the resulting differences.
    The path (x, y, theta) is kept. Returns states (n+1, 5), controls (n+1, 2) and t_f.
    """
    g = guess.resampled(n)
    tf = float(guess.duration)
    dt = tf / n
    st = g.states.copy()
    st[:, 2] = np.unwrap(st[:, 2])
    st[0] = boundary.start_state
    st[-1] = boundary.goal_state
    # steering: rate-limited towards the guess, from both ends
    dphi = vehicle.omega_max * dt
    phi = np.clip(st[:, 4], -vehicle.phi_max, vehicle.phi_max)
    fwd = phi.copy()
    fwd[0] = boundary.start_state[4]
    if n >= 1:
        fwd[1] = fwd[0] + dt * float(
            np.clip(boundary.start_control[1], -vehicle.omega_max, vehicle.omega_max)
        )
    f = fwd.tolist()
    ph = phi.tolist()
    for k in range(1, n):
        f[k + 1] = min(max(ph[k + 1], f[k] - dphi), f[k] + dphi)
    f[n] = float(boundary.goal_state[4])
    for k in range(n - 1, 0, -1):
        f[k] = min(max(f[k], f[k + 1] - dphi), f[k + 1] + dphi)
    st[:, 4] = np.clip(np.array(f), -vehicle.phi_max, vehicle.phi_max)
    # speed: the first element follows a(0)
    v = np.clip(st[:, 3], -vehicle.v_max, vehicle.v_max)
    v[0] = boundary.start_state[3]
    v[1] = v[0] + dt * float(np.clip(boundary.start_control[0], -vehicle.a_max, vehicle.a_max))
    v[n] = boundary.goal_state[3]
    st[:, 3] = v
    controls = np.zeros((n + 1, 2))
    controls[:n, 0] = np.clip(np.diff(v) / dt, -vehicle.a_max, vehicle.a_max)
    controls[:n, 1] = np.clip(np.diff(st[:, 4]) / dt, -vehicle.omega_max, vehicle.omega_max)
    controls[0] = boundary.start_control
    controls[n] = boundary.goal_control
    return st, controls, tf
