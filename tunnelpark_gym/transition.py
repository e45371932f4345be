"""The per-step math that the single env and the vector env share: observation and reward.

:func:`observe` turns the car's state and the goal pose into the normalised observation (and
the achieved goal of ``TunnelParkGoal-v0``); :func:`reward_terms` is the one reward, with its
weights (:class:`RewardConfig`) and success test (:class:`SuccessCriteria`). ``observe`` is
written with nothing but arithmetic and ``math`` on floats: ``TunnelParkEnv`` calls it as is,
and :mod:`tunnelpark_gym.vector.kernels` compiles the same function with numba for N cars, so
both envs compute the same numbers the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from planners.validation import check_number

__all__ = [
    "OBS_DISTANCE_SCALE",
    "OBS_DISTANCE_BOUND",
    "DESIRED_GOAL",
    "RewardConfig",
    "SuccessCriteria",
    "observe",
    "reward_terms",
    "goal_distance",
]

OBS_DISTANCE_SCALE = 20.0  # m: goal offsets are observed divided by this
OBS_DISTANCE_BOUND = 5.0  # ... and clipped to +-5 (100 m)
DESIRED_GOAL = (0.0, 0.0, 1.0, 0.0)  # the goal pose in its own frame


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the reward (see :func:`reward_terms`); all per step, dimensionless.

    The largest per-step cost is ``position + heading + time`` (0.11 by default); with a
    discount of 0.995 or less its discounted sum over any horizon stays below
    ``collision`` (25), so ending an episode by crashing never pays.
    """

    position: float = 0.08  # weight of d / (d + distance_ref)
    heading: float = 0.02  # weight of (1 - cos(heading error)) / 2
    distance_ref: float = 5.0  # m: distance at which the position term is half its weight
    time: float = 0.01  # cost of every step
    success: float = 20.0  # bonus on the step that parks
    collision: float = 25.0  # penalty on the step that collides

    def __post_init__(self) -> None:
        for name in ("position", "heading", "time", "success", "collision"):
            value = check_number("RewardConfig", name, getattr(self, name), lo=0.0)
            object.__setattr__(self, name, value)
        value = check_number("RewardConfig", "distance_ref", self.distance_ref, lo=0, lo_open=True)
        object.__setattr__(self, "distance_ref", value)


@dataclass(frozen=True)
class SuccessCriteria:
    """When the car is parked: P within ``position`` m of the goal's P, heading within
    ``heading`` rad of the goal's, and ``|v| <= speed`` m/s, without a collision."""

    position: float = 0.25
    heading: float = 0.10
    speed: float = 0.20

    def __post_init__(self) -> None:
        for name in ("position", "heading", "speed"):
            value = check_number("SuccessCriteria", name, getattr(self, name), lo=0, lo_open=True)
            object.__setattr__(self, name, value)
        if self.heading >= math.pi:
            raise ValueError(f"SuccessCriteria.heading must be below pi rad, got {self.heading!r}")

    @property
    def cos_heading(self) -> float:
        return math.cos(self.heading)


def observe(x, y, th, v, phi, gx, gy, gc, gs, inv_vmax, inv_phimax):
    """The observation's first six entries and the achieved goal, for one car.

    ``(x, y, th, v, phi)`` is the state, ``(gx, gy)`` the goal's P and ``(gc, gs)`` the cosine
    and sine of its heading. Returns 10 floats: v / v_max, phi / Phi_max, the goal's P in the
    car frame / 20 m (clipped to +-5), cos and sin of (theta_goal - theta); then the car's pose
    in the goal frame [x / 20 m, y / 20 m (clipped), cos, sin] (the achieved goal).
    """
    c = math.cos(th)
    s = math.sin(th)
    dxw = gx - x
    dyw = gy - y
    k = 1.0 / OBS_DISTANCE_SCALE
    b = OBS_DISTANCE_BOUND
    ac = c * gc + s * gs  # cos(theta - theta_goal)
    as_ = s * gc - c * gs  # sin(theta - theta_goal)
    ax = -(gc * dxw + gs * dyw) * k
    ay = (gs * dxw - gc * dyw) * k
    ox = (c * dxw + s * dyw) * k
    oy = (c * dyw - s * dxw) * k
    return (
        v * inv_vmax,
        phi * inv_phimax,
        -b if ox < -b else (b if ox > b else ox),
        -b if oy < -b else (b if oy > b else oy),
        ac,
        -as_,
        -b if ax < -b else (b if ax > b else ax),
        -b if ay < -b else (b if ay > b else ay),
        ac,
        as_,
    )


def goal_distance(achieved, desired):
    """``(distance (m), cos of the heading error)`` between goal arrays (..., 4), element-wise
    on the last axis given as four floats or arrays each: [x / 20 m, y / 20 m, cos, sin]."""
    ax, ay, ac, as_ = achieved
    dx, dy, dc, ds = desired
    ex = ax - dx
    ey = ay - dy
    return OBS_DISTANCE_SCALE * (ex * ex + ey * ey) ** 0.5, ac * dc + as_ * ds


def reward_terms(
    distance, cos_heading_error, speed, collision, reward: RewardConfig, success: SuccessCriteria
):
    """The one reward of both env variants, element-wise on floats or arrays.

    ``distance`` (m) between the car's P and the goal's P, ``cos_heading_error`` the cosine of
    the heading difference, ``speed`` = |v| (m/s), ``collision`` a bool. Returns
    ``(reward, is_success)`` with::

        is_success = distance <= tol_p and cos_heading_error >= cos(tol_h)
                     and speed <= tol_v and not collision
        reward = - w_p * distance / (distance + d_ref)            # dense pull to the goal pose
                 - w_h * (1 - cos_heading_error) / 2
                 - w_t                                            # time cost
                 + R_success * is_success - R_collision * collision

    The dense terms are bounded potentials of the goal pose (0 at the goal), so the reward is
    a function of the current state and goal only, as hindsight relabelling requires.
    """
    ok = (
        (distance <= success.position)
        & (cos_heading_error >= success.cos_heading)
        & (speed <= success.speed)
        & (collision == 0)
    )
    value = (
        -reward.position * distance / (distance + reward.distance_ref)
        - reward.heading * 0.5 * (1.0 - cos_heading_error)
        - reward.time
        + reward.success * ok
        - reward.collision * collision
    )
    return value, ok
