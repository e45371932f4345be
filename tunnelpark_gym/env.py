"""TunnelPark-v0 and TunnelParkGoal-v0: parking among obstacles with the paper's car model.

The specification is the docstring of :class:`TunnelParkEnv`; :class:`TunnelParkGoalEnv` is
its goal-conditioned variant for hindsight experience replay.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from planners.datatypes import Scenario, Trajectory, Tunnel
from planners.validation import check_choice, check_int, check_number
from planners.vehicle import VehicleParams, preset

from .dynamics import _integrate, integrate_control
from .options import (
    _check_options,
    _config,
    _difficulty,
    _family,
    _info_arrays,
    _start_state,
)
from .scenarios import (
    GOAL_CLEARANCE,
    START_CLEARANCE,
    check_scenario,
    load_scenario,
    sample_scenario,
)
from .transition import (
    DESIRED_GOAL,
    OBS_DISTANCE_BOUND,
    OBS_DISTANCE_SCALE,
    RewardConfig,
    SuccessCriteria,
    observe,
    reward_terms,
)
from .world import BACKENDS, LidarSpec, World

__all__ = [
    "TunnelParkEnv",
    "TunnelParkGoalEnv",
    "GoalEnvCompat",
    "RewardConfig",
    "SuccessCriteria",
    "LidarSpec",
    "integrate_control",
    "reward_terms",
    "OBS_DISTANCE_SCALE",
    "OBS_DISTANCE_BOUND",
]

_TWO_PI = 2.0 * math.pi


# ============================================================================ the env
class TunnelParkEnv(gym.Env):
    """Park a car-like vehicle among obstacles: the setting of Li et al.'s tunnel planner.

    ## Description

    A car with the paper's kinematic bicycle model (eq. 1) and bounds (eq. 2), Table I's
    geometry by default (L_F 0.96, L_W 2.80, L_R 0.929, L_B 1.942 m; a_max 4 m/s^2,
    v_max 3 m/s, Phi_max 0.7 rad, Omega_max 0.5 rad/s), starts at rest and must park in a
    goal pose: a bay in a row of cars, a kerb-side slot, an angled bay, a spot among random
    polygons, or a case of the public TPCAP and LIOM benchmark sets (``family``). The state is
    [x, y, theta, v, phi] of the rear-axle mid-point P. The car is steered by steering *rate*,
    as in the paper, so the planner's trajectories (``planners``) can be executed in this env.

    ## Action space

    ``Box(-1, 1, (2,), float32)``, mapped linearly to the paper's controls and held for one
    control period ``dt`` (default 0.1 s). Out-of-range values are clipped; a wrong shape or a
    non-finite value raises ``ValueError``.

    | index | action | control            | range              |
    |-------|--------|--------------------|--------------------|
    | 0     | u0     | a = a_max u0       | [-4, 4] m/s^2      |
    | 1     | u1     | omega = Omega_max u1 | [-0.5, 0.5] rad/s |

    v and phi saturate at +-v_max and +-Phi_max. Integration: :func:`integrate_control`
    (RK4 on eq. 1, cut exactly where v or phi saturates; 7e-9 m of position error per step at
    the tightest turn and top speed, against the exact arc).

    ## Observation space

    ``Box(float32, (6 + n_rays,))``, all entries normalised, finite bounds:

    | index    | observation                                    | unit / scale      | bounds  |
    |----------|------------------------------------------------|-------------------|---------|
    | 0        | v / v_max                                      | -                 | [-1, 1] |
    | 1        | phi / Phi_max                                  | -                 | [-1, 1] |
    | 2        | goal's P, x in the car frame / 20 m (clipped)  | 20 m              | [-5, 5] |
    | 3        | goal's P, y in the car frame / 20 m (clipped)  | 20 m              | [-5, 5] |
    | 4        | cos(theta_goal - theta)                        | -                 | [-1, 1] |
    | 5        | sin(theta_goal - theta)                        | -                 | [-1, 1] |
    | 6..      | lidar clearance from the body's edge / range   | ``lidar.range`` m | [0, 1]  |

    The car frame has its origin at P and its x axis along the heading. The lidar
    (:class:`LidarSpec`, default 64 rays over 360 deg, 10 m) casts from the body's centre;
    ray k points at body-frame angle ``-pi + 2 pi k / n_rays``; 0 means touching, 1 nothing
    within range. The region's edge counts as an obstacle.

    ## Rewards

    One function of the car's pose against the goal pose plus the step's speed and collision
    flag, :func:`reward_terms` (``TunnelParkGoal-v0``'s ``compute_reward``)::

        r = - 0.08 d / (d + 5 m) - 0.02 (1 - cos dtheta) / 2 - 0.01
            + 20 [parked] - 25 [collision]

    where d is the distance between P and the goal's P (m). Weights: :class:`RewardConfig`.

    ## Starting state

    At rest (v = 0, phi = 0 unless the scenario says otherwise) at the scenario's start, which
    is collision-free with at least 0.4 m of clearance for the generated families. Scenarios
    are sampled from the env's ``np_random`` at every ``reset``.

    ## Episode end

    * ``terminated``: parked (:class:`SuccessCriteria`: P within 0.25 m of the goal's P,
      heading within 0.1 rad, |v| <= 0.2 m/s) or a collision (the exact rectangle overlaps an
      obstacle or leaves the region).
    * ``truncated``: the step limit of the registration (600 steps = 60 s), by
      ``gymnasium.wrappers.TimeLimit``.

    ``info`` on every step and reset: ``is_success`` (bool), ``collision`` (bool), ``state``
    (float64 [x, y, theta, v, phi], the true state), ``t`` (s), ``speed`` (|v|, m/s),
    ``distance`` (m), ``heading_error`` (rad, wrapped to [-pi, pi)), ``scenario`` (its name)
    and ``family``.

    ## Arguments

    ``gym.make("TunnelPark-v0", family="mixed", difficulty=0.5, vehicle=None, dt=0.1,
    substeps=1, lidar=None, reward=None, success=None, backend="numpy", render_mode=None,
    render_size=(480, 480))``

    * ``family``: one of ``perpendicular``, ``parallel``, ``angled``, ``cluttered``,
      ``tpcap``, ``liom``, ``mixed`` (the four generated ones); ``difficulty`` in [0, 1]
      (:mod:`tunnelpark_gym.scenarios` lists the knobs).
    * ``vehicle``: :class:`planners.vehicle.VehicleParams` or a preset name (``"paper"``,
      ``"tpcap"``); ``dt`` control period (s); ``substeps`` RK4 steps per period.
    * ``lidar``: :class:`LidarSpec`; ``reward``: :class:`RewardConfig`; ``success``:
      :class:`SuccessCriteria` (each also as a mapping of its fields, e.g.
      ``lidar={"n_rays": 32}``, so that saved env specs stay JSON; unknown fields raise);
      ``backend``: ``"numpy"`` (exact, fast) or ``"pymunk"`` (the same answers from pymunk
      queries, several times slower).
    * ``reset(seed=..., options={...})`` accepts ``"scenario"`` (a :class:`Scenario`, used
      as is, or a TPCAP case file, loaded in its local frame), ``"family"`` and
      ``"difficulty"`` for this episode, and ``"start"`` (a ``Configuration`` or
      [x, y, theta(, v, phi)]) to start elsewhere, e.g. for DAgger. Unknown keys, unknown
      families and colliding starts raise ``ValueError``.

    For an expert or a planner: ``env.unwrapped`` has ``scenario``, ``vehicle``, ``state``,
    ``dt``, ``time``, ``world`` (collision and lidar queries), ``control_to_action``,
    ``action_to_control`` and ``set_overlay(trajectory=..., tunnels=...)`` (drawn by
    ``render`` until the next reset).

    ## Vector env

    ``gym.make_vec("TunnelPark-v0", num_envs=N, family=..., difficulty=...)`` returns
    :class:`tunnelpark_gym.vector.TunnelParkVectorEnv`, which steps all N cars in one call
    (``TunnelParkGoal-v0``'s batch: :class:`tunnelpark_gym.vector.TunnelParkGoalVectorEnv`).
    Sub-env i makes exactly the transitions of this env reset with seed ``seed + i``: the same
    scenario draws, the same integrator, observation (:func:`tunnelpark_gym.transition.observe`)
    and reward functions, an exact collision and lidar test (compiled with numba where the
    ``[fast]`` extra is installed, else this env's own :class:`World`;
    ``tunnelpark_gym.vector.KERNEL`` says which). ``family`` may be one per sub-env; autoreset
    is ``SAME_STEP`` (the finished episode's last observation and info are in
    ``info["final_obs"]`` / ``info["final_info"]``); ``scene_workers=k`` draws the
    autoresets' scenes ahead in k processes, from the same per-sub-env generators.
    :func:`tunnelpark_gym.vector.sb3.make_vec_env` adapts it to stable-baselines3.

    ## Version history

    * v0: first version.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    def __init__(
        self,
        family: str = "mixed",
        difficulty: float = 0.5,
        vehicle: VehicleParams | str | None = None,
        dt: float = 0.1,
        substeps: int = 1,
        lidar: LidarSpec | None = None,
        reward: RewardConfig | None = None,
        success: SuccessCriteria | None = None,
        backend: str = "numpy",
        render_mode: str | None = None,
        render_size: tuple[int, int] = (480, 480),
    ):
        self.family = _family(family)
        self.difficulty = _difficulty(difficulty)
        if isinstance(vehicle, str):
            vehicle = preset(vehicle)
        vehicle = _config("vehicle", vehicle, VehicleParams)
        self.vehicle = vehicle
        self.dt = check_number("TunnelParkEnv", "dt", dt, lo=0, lo_open=True)
        self.substeps = check_int("TunnelParkEnv", "substeps", substeps, lo=1)
        self.lidar_spec = _config("lidar", lidar, LidarSpec)
        self.reward_config = _config("reward", reward, RewardConfig)
        self.success_criteria = _config("success", success, SuccessCriteria)
        self.backend = check_choice("TunnelParkEnv", "backend", backend, BACKENDS)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"unknown render_mode {render_mode!r}; choose one of {self.metadata['render_modes']}"
            )
        self.render_mode = render_mode
        size = tuple(render_size)
        if len(size) != 2 or not all(
            isinstance(v, (int, np.integer)) and 32 <= v <= 4096 for v in size
        ):
            raise ValueError(f"render_size must be (width, height) in pixels, got {render_size!r}")
        self.render_size = (int(size[0]), int(size[1]))
        self.metadata = dict(self.metadata, render_fps=max(1, round(1.0 / self.dt)))

        n = self.lidar_spec.n_rays
        b = OBS_DISTANCE_BOUND
        low = np.array([-1, -1, -b, -b, -1, -1] + [0] * n, dtype=np.float32)
        high = np.array([1, 1, b, b, 1, 1] + [1] * n, dtype=np.float32)
        self._obs_space = spaces.Box(low, high, dtype=np.float32)
        self.observation_space = self._obs_space
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)

        self._a_max = vehicle.a_max
        self._v_max = vehicle.v_max
        self._phi_max = vehicle.phi_max
        self._wheelbase = vehicle.wheelbase
        self._om_max = vehicle.omega_max
        self._inv_vmax = 1.0 / vehicle.v_max
        self._inv_phimax = 1.0 / vehicle.phi_max
        self._scenario: Scenario | None = None
        self._scenario_family = ""
        self._world: World | None = None
        self._checked_world: World | None = None
        self._state = (0.0, 0.0, 0.0, 0.0, 0.0)
        self._goal = (0.0, 0.0, 0.0, 1.0, 0.0)  # x, y, theta, cos, sin
        self._t = 0.0
        self._steps = 0
        self._overlay: dict[str, Any] = {}
        self._renderer = None
        self._goal_buf = np.zeros(4, dtype=np.float32)

    # ------------------------------------------------------------------ accessors
    @property
    def scenario(self) -> Scenario:
        """The current episode's scenario (after ``reset``)."""
        if self._scenario is None:
            raise gym.error.ResetNeeded("call reset() before reading the scenario")
        return self._scenario

    @property
    def world(self) -> World:
        if self._world is None:
            raise gym.error.ResetNeeded("call reset() before reading the world")
        return self._world

    @property
    def state(self) -> np.ndarray:
        """The true state [x, y, theta, v, phi] (m, m, rad, m/s, rad), a copy."""
        return np.array(self._state)

    @property
    def time(self) -> float:
        """Seconds since the reset."""
        return self._t

    def action_to_control(self, action) -> np.ndarray:
        """The physical controls [a (m/s^2), omega (rad/s)] of a normalised action (clipped)."""
        u = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        return np.stack([self._a_max * u[..., 0], self._om_max * u[..., 1]], axis=-1)

    def control_to_action(self, control) -> np.ndarray:
        """The normalised float32 action of physical controls [a, omega], clipped to [-1, 1]."""
        c = np.asarray(control, dtype=float)
        u = np.stack([c[..., 0] / self._a_max, c[..., 1] / self._om_max], axis=-1)
        return np.clip(u, -1.0, 1.0).astype(np.float32)

    def set_overlay(
        self,
        trajectory: Trajectory | None = None,
        tunnels: Sequence[Tunnel] = (),
        label: str = "",
    ) -> None:
        """Draw a planned trajectory and its tunnels in ``render`` until the next reset."""
        if trajectory is not None and not isinstance(trajectory, Trajectory):
            raise ValueError(f"trajectory must be a Trajectory or None, got {trajectory!r}")
        tunnels = tuple(tunnels)
        for tn in tunnels:
            if not isinstance(tn, Tunnel):
                raise ValueError(f"tunnels must hold Tunnel objects, got {tn!r}")
        self._overlay = {"trajectory": trajectory, "tunnels": tunnels, "label": str(label)}

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | None = None, options: Mapping[str, Any] | None = None):
        super().reset(seed=seed)
        opts = _check_options(options)
        scen = opts.get("scenario")
        if scen is None:
            family = opts.get("family", self.family)
            difficulty = opts.get("difficulty", self.difficulty)
            scen = sample_scenario(
                family, self.np_random, difficulty, self.vehicle, check=self._world_check
            )
            label = scen.name.split(":", 1)[0] if family == "mixed" else family
        else:
            if isinstance(scen, (str, os.PathLike)):
                scen = load_scenario(scen)
            elif not isinstance(scen, Scenario):
                raise ValueError(
                    f'options["scenario"] must be a Scenario or a case-file path, got {scen!r}'
                )
            if scen is not self._scenario:
                check_scenario(scen, self.vehicle)
            label = "custom"
        if self._checked_world is not None and self._checked_world.scenario is scen:
            self._world = self._checked_world  # built by the validity check just now
        elif scen is not self._scenario or self._world is None:
            self._world = World(scen, self.vehicle, self.lidar_spec, self.backend)
        self._checked_world = None
        self._scenario = scen
        self._scenario_family = label
        start = opts.get("start")
        state = scen.start.state if start is None else _start_state(start)
        vmax, pmax = self.vehicle.v_max, self.vehicle.phi_max
        state[3] = min(vmax, max(-vmax, state[3]))
        state[4] = min(pmax, max(-pmax, state[4]))
        self._state = tuple(float(v) for v in state)
        g = scen.goal
        self._goal = (g.x, g.y, g.theta, math.cos(g.theta), math.sin(g.theta))
        self._t = 0.0
        self._steps = 0
        self._overlay = {}
        obs = np.empty(self._obs_space.shape, dtype=np.float32)
        collision = self._world.sense_normalised(*self._state[:3], obs[6:])
        if collision and start is not None:
            raise ValueError(f'options["start"] {list(self._state)} collides with an obstacle')
        goals = self._observe_into(obs)
        info = self._info(goals, collision)
        self._reward_from(goals, info)  # sets info["is_success"]
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _world_check(self, scen: Scenario, vehicle: VehicleParams) -> bool:
        """Exact validity test of a generated scenario with the world the episode will use:
        start and goal footprints grown by their clearances miss everything."""
        world = World(scen, vehicle, self.lidar_spec, "numpy")
        ok = not (
            world.footprint_collides(*scen.start.pose, START_CLEARANCE)
            or world.footprint_collides(*scen.goal.pose, GOAL_CLEARANCE)
        )
        if ok and self.backend == "numpy":
            self._checked_world = world
        return ok

    # ------------------------------------------------------------------ step
    def step(self, action):
        if self._world is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if type(action) is np.ndarray and action.shape == (2,):
            u0, u1 = action.tolist()
        else:
            arr = np.asarray(action, dtype=float)
            if arr.shape != (2,):
                raise ValueError(f"action must have shape (2,), got shape {arr.shape}: {action!r}")
            u0, u1 = arr.tolist()
        if not (math.isfinite(u0) and math.isfinite(u1)):
            raise ValueError(f"action must be finite, got {[u0, u1]}")
        u0 = -1.0 if u0 < -1.0 else (1.0 if u0 > 1.0 else u0)
        u1 = -1.0 if u1 < -1.0 else (1.0 if u1 > 1.0 else u1)
        x, y, th, v, phi = self._state
        self._state = state = _integrate(
            x, y, th, v, phi, self._a_max * u0, self._om_max * u1, self.dt,
            self._v_max, self._phi_max, self._wheelbase, self.substeps,
        )  # fmt: skip
        self._steps += 1
        self._t = self._steps * self.dt
        obs = np.empty(self._obs_space.shape, dtype=np.float32)
        collision = self._world.sense_normalised(state[0], state[1], state[2], obs[6:])
        goals = self._observe_into(obs)
        info = self._info(goals, collision)
        reward, ok = self._reward_from(goals, info)
        if self.render_mode == "human":
            self.render()
        return obs, reward, bool(ok or collision), False, info

    # ------------------------------------------------------------------ helpers
    def _observe_into(self, obs: np.ndarray) -> np.ndarray:
        """Fill ``obs[:6]`` (the lidar part is written by the world); return the car's pose in
        the goal frame as float32 [x / 20 m, y / 20 m, cos, sin] (the achieved goal)."""
        gx, gy, _, gc, gs = self._goal
        x, y, th, v, phi = self._state
        o = observe(x, y, th, v, phi, gx, gy, gc, gs, self._inv_vmax, self._inv_phimax)
        obs[0], obs[1], obs[2], obs[3], obs[4], obs[5] = o[:6]
        goals = self._goal_buf.copy()
        goals[0], goals[1], goals[2], goals[3] = o[6:]
        return goals

    def _info(self, goals: np.ndarray, collision: bool) -> dict[str, Any]:
        x, y, th, v, phi = self._state
        gx, gy, gth, _, _ = self._goal
        distance = math.hypot(x - gx, y - gy)
        herr = (th - gth + math.pi) % _TWO_PI - math.pi
        return {
            "is_success": False,
            "collision": bool(collision),
            "state": np.array(self._state),
            "t": self._t,
            "speed": abs(v),
            "distance": distance,
            "heading_error": herr,
            "scenario": self._scenario.name,
            "family": self._scenario_family,
        }

    def _reward_from(self, goals: np.ndarray, info: dict):
        """The step's reward from the float32 goal arrays, exactly as ``compute_reward``."""
        ax, ay, ac, as_ = goals.tolist()
        dx, dy, dc, ds = DESIRED_GOAL
        ex, ey = ax - dx, ay - dy
        distance = OBS_DISTANCE_SCALE * math.sqrt(ex * ex + ey * ey)
        cos_err = ac * dc + as_ * ds
        reward, ok = reward_terms(
            distance,
            cos_err,
            info["speed"],
            info["collision"],
            self.reward_config,
            self.success_criteria,
        )
        ok = bool(ok)
        info["is_success"] = ok
        return float(reward), ok

    def _goal_reward(self, achieved_goal, desired_goal, info) -> np.ndarray | float:
        """The reward of :func:`reward_terms` for goal arrays (..., 4), vectorised.

        ``achieved_goal`` and ``desired_goal`` are poses [x / 20 m, y / 20 m, cos, sin] in the
        goal frame (as in ``TunnelParkGoal-v0``'s observation); ``info`` is the step's info
        dict, or a sequence / array of them for a batch: ``info["speed"]`` and
        ``info["collision"]`` are needed (for SB3's HER pass
        ``replay_buffer_kwargs={"copy_info_dict": True}``).
        """
        a = np.asarray(achieved_goal, dtype=np.float64)
        d = np.asarray(desired_goal, dtype=np.float64)
        if a.shape[-1:] != (4,) or d.shape[-1:] != (4,):
            raise ValueError(
                f"achieved_goal and desired_goal need a last axis of 4, got {a.shape} and {d.shape}"
            )
        batch = np.broadcast_shapes(a.shape[:-1], d.shape[:-1])
        speed, collision = _info_arrays(info, batch)
        ex = a[..., 0] - d[..., 0]
        ey = a[..., 1] - d[..., 1]
        distance = OBS_DISTANCE_SCALE * np.sqrt(ex * ex + ey * ey)
        cos_err = a[..., 2] * d[..., 2] + a[..., 3] * d[..., 3]
        reward, _ = reward_terms(
            distance, cos_err, speed, collision, self.reward_config, self.success_criteria
        )
        return reward

    # ------------------------------------------------------------------ rendering
    def render(self):
        if self.render_mode is None:
            gym.logger.warn(
                "render() called without a render_mode; pass render_mode='rgb_array' or 'human'"
            )
            return None
        if self._scenario is None:
            raise gym.error.ResetNeeded("call reset() before render()")
        from .rendering import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.render_size, human=self.render_mode == "human")
        x, y, th = self._state[:3]
        _, clear = self._world.sense(x, y, th)
        frame = self._renderer.draw(
            self._scenario,
            self.vehicle,
            self.state,
            rays=self._world.ray_segments(x, y, th, clear),
            t=self._t,
            overlay=self._overlay,
        )
        if self.render_mode == "rgb_array":
            return frame
        self._renderer.show()
        return None

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_renderer"] = None  # matplotlib figures stay with the process that made them
        return state


class GoalEnvCompat(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Outermost wrapper of ``TunnelParkGoal-v0`` that exposes ``compute_reward``.

    Gymnasium 1.x wrappers do not forward attributes, while stable-baselines3's ``check_env``
    and HER call ``env.compute_reward`` on the made env; this passes the call through.
    """

    def __init__(self, env: gym.Env):
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)

    def compute_reward(self, achieved_goal, desired_goal, info):
        return self.env.unwrapped.compute_reward(achieved_goal, desired_goal, info)


class TunnelParkGoalEnv(TunnelParkEnv):
    """TunnelParkGoal-v0: :class:`TunnelParkEnv` as a goal-conditioned env for HER.

    Everything (dynamics, scenarios, reward, episode end, info) is as in ``TunnelPark-v0``;
    the observation is a ``Dict``:

    | key             | content                                                         |
    |-----------------|-----------------------------------------------------------------|
    | observation     | v / v_max, phi / Phi_max, the car's pose in the goal frame      |
    |                 | (x / 20 m, y / 20 m, cos, sin), lidar clearances / range        |
    | achieved_goal   | the car's pose in the goal frame: [x / 20 m, y / 20 m, cos, sin] |
    | desired_goal    | the goal pose in the same frame: [0, 0, 1, 0] (until relabelled) |

    Positions are clipped to [-5, 5] (100 m). The goal frame has its origin at the goal's P and
    its x axis along the goal heading. ``compute_reward(achieved_goal, desired_goal, info)`` is
    vectorised and is the step reward; it reads ``info["speed"]`` and ``info["collision"]``
    (with SB3's HER set ``replay_buffer_kwargs={"copy_info_dict": True}``).

    ## Version history

    * v0: first version.
    """

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        b = OBS_DISTANCE_BOUND
        goal_box = spaces.Box(
            np.array([-b, -b, -1, -1], dtype=np.float32),
            np.array([b, b, 1, 1], dtype=np.float32),
            dtype=np.float32,
        )
        self.observation_space = spaces.Dict(
            {"observation": self._obs_space, "achieved_goal": goal_box, "desired_goal": goal_box}
        )
        self._desired = np.array(DESIRED_GOAL, dtype=np.float32)

    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray | float:
        """The step reward for goal arrays (..., 4) and the steps' info, vectorised.

        ``achieved_goal`` and ``desired_goal`` are poses [x / 20 m, y / 20 m, cos, sin] in the
        goal frame (as in the observation); ``info`` is the step's info dict, or a sequence /
        array of them for a batch: ``info["speed"]`` and ``info["collision"]`` are needed (for
        SB3's HER pass ``replay_buffer_kwargs={"copy_info_dict": True}``). The formula is
        :func:`reward_terms`, the one that ``TunnelPark-v0`` uses too.
        """
        return self._goal_reward(achieved_goal, desired_goal, info)

    def _as_goal_obs(self, obs: np.ndarray, goals: np.ndarray) -> dict[str, np.ndarray]:
        obs[2:6] = goals
        return {"observation": obs, "achieved_goal": goals, "desired_goal": self._desired.copy()}

    def reset(self, *, seed: int | None = None, options: Mapping[str, Any] | None = None):
        obs, info = super().reset(seed=seed, options=options)
        return self._goal_obs_from_last(obs), info

    def _observe_into(self, obs: np.ndarray) -> np.ndarray:
        goals = super()._observe_into(obs)
        self._last_goals = goals
        return goals

    def _goal_obs_from_last(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return self._as_goal_obs(obs, self._last_goals.copy())

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return self._goal_obs_from_last(obs), reward, terminated, truncated, info
