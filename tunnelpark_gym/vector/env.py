"""The natively batched ``TunnelPark-v0`` / ``TunnelParkGoal-v0``: N cars in one ``step`` call.

:class:`TunnelParkVectorEnv` is a :class:`gymnasium.vector.VectorEnv` whose sub-env i makes
exactly the transitions of a separate ``gym.make("TunnelPark-v0", ...)`` reset with seed
``seed + i`` (the tests hold observations, rewards, flags and infos to 1e-9): the same
scenario draws from the same per-sub-env generator, the same integrator and observation
functions, the same reward, an exact collision and lidar test. ``TunnelParkEnv``'s docstring
is the specification; this module only batches it (:mod:`tunnelpark_gym.vector.kernels` does
the per-car work). With the numba kernel a reset draws its scene with the compiled generators
(:mod:`tunnelpark_gym.vector.scenes`, the same scenes) straight into the batch's arrays; the
``Scenario`` object is built only when one is asked for.
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from planners.datatypes import Scenario
from planners.validation import check_int

from .. import MAX_EPISODE_STEPS
from ..env import TunnelParkEnv, TunnelParkGoalEnv
from ..options import _check_options, _family, _start_state
from ..scenarios import check_scenario, load_scenario, sample_scenario
from ..transition import DESIRED_GOAL, OBS_DISTANCE_SCALE, reward_terms
from ..world import World
from . import kernels
from .ahead import SceneAhead, scene_arrays, valid_scene

if kernels.HAVE_NUMBA:
    from . import scenes
else:
    scenes = None

__all__ = ["TunnelParkVectorEnv", "TunnelParkGoalVectorEnv"]

_TWO_PI = 2.0 * math.pi


class TunnelParkVectorEnv(gym.vector.VectorEnv):
    """N ``TunnelPark-v0`` cars stepped together (``gym.make_vec("TunnelPark-v0", num_envs=N)``).

    Arguments are those of :class:`tunnelpark_gym.env.TunnelParkEnv` plus ``num_envs`` and
    ``max_episode_steps`` (the registered 600; ``None``: no step limit); ``family`` may also be
    a sequence of N families, one per sub-env. ``backend`` must be ``"numpy"``.

    * Spaces: ``single_observation_space`` / ``single_action_space`` are the single env's;
      ``observation_space`` / ``action_space`` their batches (N, ...).
    * Seeding: ``reset(seed=s)`` seeds sub-env i with ``s + i`` (a list gives one seed per
      sub-env), as Gymnasium's Sync/Async vector envs do; ``seed=None`` keeps the generators.
    * ``reset(options=...)`` takes the single env's options (``scenario``, ``family``,
      ``difficulty``, ``start``), applied to every sub-env; with ``options["reset_mask"]``
      (a bool array of N, as Gymnasium's vector envs take it) only the masked sub-envs begin
      new episodes (with their seeds and the other options), the rest keep theirs. A masked
      reset without seeds or other options draws each sub-env's next scene, as its autoreset
      would (a training loop cutting episodes short uses it).
    * Autoreset: ``metadata["autoreset_mode"]`` is ``AutoresetMode.SAME_STEP``: a sub-env that
      terminates or truncates is reset inside the same ``step``; the returned observation and
      info are the new episode's, the finished episode's last ones are in
      ``info["final_obs"]`` / ``info["final_info"]`` (masks ``_final_obs`` / ``_final_info``).
    * ``info``: the single env's keys as arrays of N (with all-True ``_key`` masks).
    * ``render()`` draws sub-env 0; ``close()`` closes its window; the env pickles.
    * Bad input (wrong action shape, non-finite actions, ``num_envs < 1``, an unknown family)
      raises ``ValueError`` before any state changes; so does a failing ``reset``.
    """

    metadata = {
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "autoreset_mode": AutoresetMode.SAME_STEP,
    }
    _env_class = TunnelParkEnv

    def __init__(
        self,
        num_envs: int = 1,
        family: str | Sequence[str] = "mixed",
        difficulty: float = 0.5,
        max_episode_steps: int | None = MAX_EPISODE_STEPS,
        backend: str = "numpy",
        kernel: str | None = None,
        scene_workers: int = 0,
        **kwargs,
    ):
        n = check_int("TunnelParkVectorEnv", "num_envs", num_envs, lo=1)
        if isinstance(family, str):
            families = [_family(family)] * n
        else:
            families = [_family(f) for f in family]
            if len(families) != n:
                raise ValueError(
                    f"TunnelParkVectorEnv.family: {len(families)} families for {n} sub-envs"
                )
        if backend != "numpy":
            raise ValueError(f"TunnelParkVectorEnv.backend must be 'numpy', got {backend!r}")
        if max_episode_steps is not None:
            max_episode_steps = check_int(
                "TunnelParkVectorEnv", "max_episode_steps", max_episode_steps, lo=1
            )
        kernel = kernels.KERNEL if kernel is None else kernel
        if kernel not in ("numba", "numpy") or (kernel == "numba" and not kernels.HAVE_NUMBA):
            raise ValueError(
                f"TunnelParkVectorEnv.kernel must be 'numpy'"
                f"{' or numba' if kernels.HAVE_NUMBA else ''}, got {kernel!r}"
            )
        workers = check_int("TunnelParkVectorEnv", "scene_workers", scene_workers, lo=0)
        # the single env checks every other argument and is the sub-envs' template
        self._template = self._env_class(family=families[0], difficulty=difficulty, **kwargs)
        t = self._template
        self.num_envs = n
        self.families = families
        self.difficulty = t.difficulty
        self.max_episode_steps = max_episode_steps
        self.kernel = kernel
        self.vehicle = t.vehicle
        self.dt = t.dt
        self.render_mode = t.render_mode
        self.metadata = dict(self.metadata, render_fps=t.metadata["render_fps"])
        self.single_observation_space = t.observation_space
        self.single_action_space = t.action_space
        self.observation_space = batch_space(t.observation_space, n)
        self.action_space = batch_space(t.action_space, n)
        veh = t.vehicle
        self.params = np.array(
            [veh.a_max, veh.omega_max, t.dt, veh.v_max, veh.phi_max, veh.wheelbase,
             t.substeps, 1.0 / veh.v_max, 1.0 / veh.phi_max]
        )  # fmt: skip
        probe = World(_probe_scenario(), veh, t.lidar_spec)
        lidar = t.lidar_spec
        n_rays = lidar.n_rays
        step = 2.0 * math.pi / max(n_rays, 1)
        self.geom = np.array(
            [veh.centre_offset, probe.half_length, probe.half_width, probe._reach, lidar.range,
             1.0 if lidar.full_circle else 0.0, -math.pi, step]
        )  # fmt: skip
        hl, hw = probe.half_length, probe.half_width
        corners = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
        corners /= np.hypot(corners[:, 0], corners[:, 1])[:, None]
        ang = probe.ray_angles
        self.dirs = np.ascontiguousarray(
            np.concatenate([np.column_stack([np.cos(ang), np.sin(ang)]), corners])
        )
        self.inv_tmax = np.ascontiguousarray(probe._inv_tmax)
        self.exit_n = np.ascontiguousarray(probe._exit_n)
        n_obs = t._obs_space.shape[0]
        self.state = np.zeros((n, 5))
        self.actions = np.zeros((n, 2))
        self.obs = np.zeros((n, n_obs), dtype=np.float32)
        self.goals = np.zeros((n, 4), dtype=np.float32)
        self.collision = np.zeros(n, dtype=bool)
        self.goals_pose = np.zeros((n, 4))  # gx, gy, cos, sin of the goal heading
        self.goal_theta = np.zeros(n)
        self.regions = np.zeros((n, 4))
        self.edges = np.zeros((n, 8, 4))
        self.owner = np.full((n, 8), -1, dtype=np.int64)
        self.n_edges = np.zeros(n, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self.worlds: list[World | None] = [None] * n
        self._scenarios: list[Scenario | None] = [None] * n
        self._labels = [""] * n
        self._names = np.full(n, "", dtype=object)  # info["scenario"] and info["family"]
        self._families = np.full(n, "", dtype=object)
        self._rngs: list[np.random.Generator | None] = [None] * n
        self._checked: tuple | None = None
        self._all = np.arange(n)
        self._desired = np.tile(np.array(DESIRED_GOAL, dtype=np.float32), (n, 1))
        self._render_world: World | None = None
        self.scene_workers = workers
        self._ahead = SceneAhead(workers) if workers else None
        self._pos: list[dict | None] = [None] * n  # generator states after the last scene used
        self.outcome_consts = kernels.outcome_consts(t.reward_config, t.success_criteria)
        self._scene_vehicle = None if scenes is None else scenes.vehicle_arrays(veh)

    # ------------------------------------------------------------------ accessors
    @property
    def scenarios(self) -> list[Scenario]:
        """The current scenario of every sub-env (after ``reset``)."""
        if None in self._scenarios:
            raise gym.error.ResetNeeded("call reset() before reading the scenarios")
        return [self._scenario(i) for i in range(self.num_envs)]

    def _scenario(self, i: int) -> Scenario:
        """Sub-env i's scenario (one drawn as arrays gets its Scenario object now)."""
        scen = self._scenarios[i]
        if scenes is not None and isinstance(scen, scenes.Drawn):
            scen = self._scenarios[i] = scen.scenario()
        return scen

    @property
    def scenario_names(self) -> np.ndarray:
        """The current scenario name of every sub-env (``info["scenario"]``), a copy."""
        return self._names.copy()

    @property
    def np_random_list(self) -> list[np.random.Generator | None]:
        return list(self._rngs)

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | Sequence[int] | None = None, options: Mapping | None = None):
        n = self.num_envs
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"reset seed: {len(seeds)} seeds for {n} sub-envs")
        options = dict(options) if options is not None else None
        mask = None
        if options and "reset_mask" in options:
            mask = _reset_mask(options.pop("reset_mask"), n)
            if self._scenarios[0] is None:
                raise gym.error.ResetNeeded(
                    'call reset() before reset(options={"reset_mask": ...})'
                )
        opts = _check_options(options)
        idx = self._all if mask is None else np.flatnonzero(mask)
        if mask is not None and not opts and all(seeds[i] is None for i in idx):
            info = self._autoreset(idx)
            if self.render_mode == "human":
                self.render()
            return self._observation(), info
        self._drop_ahead()
        saved = self._snapshot()
        try:
            for i in idx.tolist():
                self._reset_one(i, seeds[i], opts)
            kernels.step_cars(self, idx, False)
            if "start" in opts and self.collision[idx].any():
                bad = idx[self.collision[idx]].tolist()
                raise ValueError(
                    f'options["start"] {list(self.state[bad[0]])} collides with an obstacle '
                    f"(sub-envs {bad})"
                )
        except BaseException:
            self._restore(saved)
            raise
        self._refill_all()
        info, _ = self._outcome()
        if self.render_mode == "human":
            self.render()
        return self._observation(), info

    def _autoreset(self, idx: np.ndarray) -> dict[str, Any]:
        """Sub-envs ``idx`` begin their next episodes as an autoreset does (no seed, no
        options: the scenes drawn ahead stay valid); returns every sub-env's info."""
        for i in idx.tolist():
            self._reset_one(i, None, {})
            self._refill(i)
        kernels.step_cars(self, idx, False)
        return self._outcome()[0]

    def _reset_one(self, i: int, seed: int | None, opts: dict) -> None:
        """Sub-env i as ``TunnelParkEnv.reset(seed=seed, options=opts)`` leaves it."""
        if seed is not None:
            self._rngs[i] = seeding.np_random(seed)[0]
            self._pos[i] = None
        elif self._rngs[i] is None:
            self._rngs[i] = seeding.np_random()[0]
        scen = opts.get("scenario")
        ahead = self._ahead.pop(i) if self._ahead is not None and not opts else None
        drawn = None
        if ahead is not None:  # drawn by a worker from this sub-env's generator, in order
            scen, built, self._pos[i] = ahead
            self._checked = (scen, built) if built is not None else None
            family = self.families[i]
            label = scen.name.split(":", 1)[0] if family == "mixed" else family
        elif scen is None:
            family = opts.get("family", self.families[i])
            difficulty = opts.get("difficulty", self.difficulty)
            rng = self._rngs[i]
            if self._pos[i] is not None:
                rng.bit_generator.state = self._pos[i]
            if self.kernel == "numba" and scenes.compiled(family) and scenes.supported(rng):
                drawn = self._draw(family, rng, difficulty)
                label = drawn.name.split(":", 1)[0] if family == "mixed" else family
            else:
                scen = sample_scenario(family, rng, difficulty, self.vehicle, self._check)
                label = scen.name.split(":", 1)[0] if family == "mixed" else family
            if self._ahead is not None:
                self._pos[i] = rng.bit_generator.state
        else:
            if isinstance(scen, (str, os.PathLike)):
                scen = load_scenario(scen)
            elif not isinstance(scen, Scenario):
                raise ValueError(
                    f'options["scenario"] must be a Scenario or a case-file path, got {scen!r}'
                )
            if scen is not self._scenarios[i]:
                check_scenario(scen, self.vehicle)
            label = "custom"
        start = opts.get("start")
        if drawn is not None:
            self._load_drawn(i, drawn)
            if start is None:  # the drawn start, standing (as Configuration.state)
                self.state[i, :3] = drawn.meta[:3]
                self.state[i, 3:] = 0.0
        else:
            self._load_scene(i, scen)
        self._labels[i] = label
        self._names[i] = drawn.name if drawn is not None else scen.name
        self._families[i] = label
        if drawn is None or start is not None:
            state = scen.start.state if start is None else _start_state(start)
            vmax, pmax = self.vehicle.v_max, self.vehicle.phi_max
            state[3] = min(vmax, max(-vmax, state[3]))
            state[4] = min(pmax, max(-pmax, state[4]))
            self.state[i] = [float(v) for v in state]
        self.steps[i] = 0

    def _draw(self, family: str, rng, difficulty: float):
        """A generated scene drawn as arrays by the compiled generators, with the same
        validity test as :meth:`_check` (the same scene ``sample_scenario`` gives)."""
        code = scenes.family_code(family)
        ok, meta, verts, starts, edges, owner = scenes.draw(
            code, rng, difficulty, self._scene_vehicle, self.geom
        )
        if not ok:  # a bug in a generator, not a caller mistake
            fam = scenes.FAMILIES[int(meta[15])]
            raise RuntimeError(f"{fam}: no valid scenario drawn (difficulty {difficulty})")
        return scenes.Drawn(meta, verts, starts, edges, owner, scenes.name(meta))

    def _load_drawn(self, i: int, drawn) -> None:
        """:meth:`_load_scene` for a scene drawn as arrays (numba kernel)."""
        edges = drawn.edges
        e = len(edges)
        if e > self.edges.shape[1]:
            self._grow_edges(e)
        self.edges[i, :e] = edges
        self.owner[i, :e] = drawn.owner
        self.n_edges[i] = e
        meta = drawn.meta
        self.regions[i] = meta[6:10]
        gth = float(meta[5])
        self.goals_pose[i] = (meta[3], meta[4], math.cos(gth), math.sin(gth))
        self.goal_theta[i] = gth
        self._scenarios[i] = drawn

    def _grow_edges(self, e: int) -> None:
        grow = max(e, 2 * self.edges.shape[1]) - self.edges.shape[1]
        self.edges = np.pad(self.edges, ((0, 0), (0, grow), (0, 0)))
        self.owner = np.pad(self.owner, ((0, 0), (0, grow)), constant_values=-1)

    def _check(self, scen: Scenario, vehicle) -> bool:
        """The single env's exact validity test of a generated scenario (keeps what it built
        for :meth:`_load_scene`)."""
        ok, built = valid_scene(scen, vehicle, self.kernel, self.geom, self._template.lidar_spec)
        self._checked = (scen, built) if ok else None
        return ok

    def _load_scene(self, i: int, scen: Scenario) -> None:
        checked = self._checked if self._checked and self._checked[0] is scen else None
        self._checked = None
        if self.kernel == "numpy":
            if checked is not None:
                self.worlds[i] = checked[1]
            elif scen is not self._scenarios[i] or self.worlds[i] is None:
                self.worlds[i] = World(scen, self.vehicle, self._template.lidar_spec)
        else:
            edges, owner, region = checked[1] if checked else scene_arrays(scen)
            e = len(edges)
            if e > self.edges.shape[1]:
                self._grow_edges(e)
            self.edges[i, :e] = edges
            self.owner[i, :e] = owner
            self.n_edges[i] = e
        self.regions[i] = scen.region
        g = scen.goal
        self.goals_pose[i] = (g.x, g.y, math.cos(g.theta), math.sin(g.theta))
        self.goal_theta[i] = g.theta
        self._scenarios[i] = scen

    _STATE_KEYS = ("state", "obs", "goals", "collision", "goals_pose", "goal_theta",
                   "regions", "edges", "owner", "n_edges", "steps", "_names", "_families")  # fmt: skip

    def _snapshot(self) -> dict:
        saved = {k: getattr(self, k).copy() for k in self._STATE_KEYS}
        saved["lists"] = (list(self.worlds), list(self._scenarios), list(self._labels))
        saved["rngs"] = [None if r is None else copy.deepcopy(r) for r in self._rngs]
        saved["pos"] = list(self._pos)
        return saved

    def _restore(self, saved: dict) -> None:
        for k in self._STATE_KEYS:
            setattr(self, k, saved[k])
        self.worlds, self._scenarios, self._labels = (list(v) for v in saved["lists"])
        self._rngs = saved["rngs"]
        self._pos = saved["pos"]
        self._checked = None

    def restart(self, indices, states) -> tuple[np.ndarray, np.ndarray]:
        """Begin a new episode for sub-envs ``indices`` in their current scenes from ``states``
        (k x 5: x, y, theta, v, phi; v and phi are clipped to their bounds): a start
        curriculum's hook (e.g. reverse-curriculum starts near the goal). A start where the
        car collides is refused: that sub-env keeps its state and episode. Returns the
        observations of every sub-env and the mask (k,) of accepted starts."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        st = np.asarray(states, dtype=float).reshape(len(idx), 5)
        if self._scenarios[0] is None:
            raise gym.error.ResetNeeded("call reset() before restart()")
        if idx.size and (idx.min() < 0 or idx.max() >= self.num_envs):
            raise ValueError(f"restart: sub-env indices must lie in [0, {self.num_envs})")
        if not np.isfinite(st).all():
            raise ValueError("restart: states must be finite")
        if not idx.size:
            return self._observation(), np.zeros(0, dtype=bool)
        old_state, old_steps = self.state[idx].copy(), self.steps[idx].copy()
        vmax, pmax = self.vehicle.v_max, self.vehicle.phi_max
        st[:, 3] = np.clip(st[:, 3], -vmax, vmax)
        st[:, 4] = np.clip(st[:, 4], -pmax, pmax)
        self.state[idx] = st
        self.steps[idx] = 0
        kernels.step_cars(self, idx, False)
        bad = self.collision[idx].copy()
        if bad.any():
            back = idx[bad]
            self.state[back] = old_state[bad]
            self.steps[back] = old_steps[bad]
            kernels.step_cars(self, back, False)
        return self._observation(), ~bad

    # ------------------------------------------------------------------ scenes drawn ahead
    def _refill(self, i: int) -> None:
        if self._ahead is None or self._pos[i] is None and self._rngs[i] is None:
            return
        if self._pos[i] is None:
            self._pos[i] = self._rngs[i].bit_generator.state
        t = self._template
        job = (self.families[i], self.difficulty, self.vehicle, self.kernel, self.geom,
               t.lidar_spec)  # fmt: skip
        self._ahead.refill(i, job, self._pos[i])

    def _refill_all(self) -> None:
        for i in range(self.num_envs):
            self._refill(i)

    def _drop_ahead(self) -> None:
        """Forget the scenes drawn ahead; each generator goes back to where its sub-env is."""
        if self._ahead is None:
            return
        self._ahead.drop()
        for i, pos in enumerate(self._pos):
            if pos is not None and self._rngs[i] is not None:
                self._rngs[i].bit_generator.state = pos

    # ------------------------------------------------------------------ step
    def step(self, actions):
        if self._scenarios[0] is None:  # (a reset sets every sub-env's scene, or none)
            raise gym.error.ResetNeeded("call reset() before step()")
        n = self.num_envs
        a = np.asarray(actions, dtype=float)
        if a.shape != (n, 2):
            raise ValueError(f"actions must have shape ({n}, 2), got shape {a.shape}")
        if not np.isfinite(a).all():
            bad = np.flatnonzero(~np.isfinite(a).all(axis=1)).tolist()
            raise ValueError(f"actions must be finite; sub-envs {bad} got {a[bad].tolist()}")
        np.minimum(np.maximum(a, -1.0, out=self.actions), 1.0, out=self.actions)  # clip
        kernels.step_cars(self, self._all, True)
        self.steps += 1
        info, reward = self._outcome()
        terminated = info["is_success"] | self.collision
        if self.max_episode_steps is None:
            truncated = np.zeros(n, dtype=bool)
        else:
            truncated = self.steps >= self.max_episode_steps
        obs = self._observation()
        done = terminated | truncated
        if done.any():
            idx = np.flatnonzero(done)
            final_obs = np.full(n, None, dtype=object)
            for i in idx.tolist():
                final_obs[i] = _row(obs, i)
            final_info = {}
            mask = done.copy()  # one mask for every key
            for key, value in info.items():
                if not key.startswith("_"):
                    final_info[key] = value
                    final_info["_" + key] = mask
            info = self._autoreset(idx)
            obs = self._observation()
            info["final_obs"], info["_final_obs"] = final_obs, mask
            info["final_info"], info["_final_info"] = final_info, mask
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    # ------------------------------------------------------------------ outputs
    def _observation(self):
        return self.obs.copy()

    def _outcome(self) -> tuple[dict[str, Any], np.ndarray]:
        """The single env's info keys for every sub-env, as arrays, and the rewards (from the
        float32 achieved goals, exactly as the single env)."""
        st = self.state
        if self.kernel == "numba":
            speed, distance, herr, reward, ok = kernels.outcome(self)
        else:
            dx = st[:, 0] - self.goals_pose[:, 0]
            dy = st[:, 1] - self.goals_pose[:, 1]
            herr = np.mod(st[:, 2] - self.goal_theta + math.pi, _TWO_PI) - math.pi
            speed = np.abs(st[:, 3])
            distance = np.hypot(dx, dy)
            g = self.goals.astype(np.float64)
            gx, gy, gc, gs = DESIRED_GOAL
            ex = g[:, 0] - gx
            ey = g[:, 1] - gy
            d = OBS_DISTANCE_SCALE * np.sqrt(ex * ex + ey * ey)
            cos_err = g[:, 2] * gc + g[:, 3] * gs
            t = self._template
            reward, ok = reward_terms(
                d, cos_err, speed, self.collision, t.reward_config, t.success_criteria
            )
        info = {
            "is_success": ok,
            "collision": self.collision.copy(),
            "state": st.copy(),
            "t": self.steps * self.dt,
            "speed": speed,
            "distance": distance,
            "heading_error": herr,
            "scenario": self._names.copy(),
            "family": self._families.copy(),
        }
        mask = np.ones(self.num_envs, dtype=bool)
        for key in list(info):
            info["_" + key] = mask
        return info, reward

    # ------------------------------------------------------------------ rendering etc.
    def render(self):
        """Sub-env 0 as ``TunnelParkEnv.render`` draws it."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if self._scenarios[0] is None:
            raise gym.error.ResetNeeded("call reset() before render()")
        t = self._template
        scen = self._scenario(0)
        if self._render_world is None or self._render_world.scenario is not scen:
            self._render_world = World(scen, self.vehicle, t.lidar_spec)
        t._scenario, t._world, t._state = scen, self._render_world, tuple(self.state[0])
        t._t = float(self.steps[0] * self.dt)
        return t.render()

    def close_extras(self, **kwargs):
        """Closes sub-env 0's window and the scene workers (``close()`` calls this once)."""
        if self._ahead is not None:
            self._drop_ahead()
            self._ahead.close()
        self._template.close()

    def __getstate__(self):
        self._drop_ahead()
        state = self.__dict__.copy()
        state["_render_world"] = None
        if self._ahead is not None:
            state["_ahead"] = SceneAhead(self.scene_workers)
        return state


class TunnelParkGoalVectorEnv(TunnelParkVectorEnv):
    """N ``TunnelParkGoal-v0`` cars: :class:`TunnelParkVectorEnv` with the goal env's ``Dict``
    observation and its vectorised ``compute_reward``."""

    _env_class = TunnelParkGoalEnv

    def _observation(self):
        obs = self.obs.copy()
        obs[:, 2:6] = self.goals
        return {
            "observation": obs,
            "achieved_goal": self.goals.copy(),
            "desired_goal": self._desired.copy(),
        }

    def compute_reward(self, achieved_goal, desired_goal, info):
        """``TunnelParkGoal-v0``'s ``compute_reward`` (vectorised, the step reward)."""
        return self._template.compute_reward(achieved_goal, desired_goal, info)


def _reset_mask(mask, n: int) -> np.ndarray:
    """``options["reset_mask"]`` checked as Gymnasium's vector envs check it."""
    if not isinstance(mask, np.ndarray):
        raise TypeError(f'options["reset_mask"] must be a numpy array, got {type(mask).__name__}')
    if mask.shape != (n,):
        raise ValueError(f'options["reset_mask"] must have shape ({n},), got {mask.shape}')
    if mask.dtype != np.bool_:
        raise TypeError(f'options["reset_mask"] must have dtype bool, got {mask.dtype}')
    if not mask.any():
        raise ValueError('options["reset_mask"] must mask at least one sub-env')
    return mask


def _row(obs, i: int):
    if isinstance(obs, dict):
        return {k: v[i].copy() for k, v in obs.items()}
    return obs[i].copy()


def _probe_scenario() -> Scenario:
    from planners.datatypes import Configuration

    return Scenario(Configuration(0, 0, 0), Configuration(1, 0, 0), (), (-50, -50, 50, 50))
