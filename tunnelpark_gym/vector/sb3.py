"""stable-baselines3 ``VecEnv`` over the natively batched TunnelPark env.

SB3 does not take a Gymnasium ``VectorEnv``; :class:`SB3VecEnv` wraps a
:class:`~tunnelpark_gym.vector.env.TunnelParkVectorEnv` (SAME_STEP autoreset, which is SB3's
convention) and hands SB3 what it expects: a list of per-env info dicts with ``is_success``,
``TimeLimit.truncated`` and, on the step that ends an episode, ``terminal_observation``.
``VecMonitor`` and ``VecNormalize`` work on it. :func:`make_vec_env` builds one, monitored.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecMonitor

from .env import TunnelParkGoalVectorEnv, TunnelParkVectorEnv

__all__ = ["SB3VecEnv", "make_vec_env"]


class SB3VecEnv(VecEnv):
    """An SB3 ``VecEnv`` view of a TunnelPark vector env (all sub-envs in one batched call)."""

    def __init__(self, venv: TunnelParkVectorEnv):
        if not isinstance(venv, TunnelParkVectorEnv):
            raise ValueError(f"SB3VecEnv needs a TunnelParkVectorEnv, got {type(venv).__name__}")
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self.render_mode = venv.render_mode
        self._actions: np.ndarray | None = None
        self._seed: int | Sequence[int] | None = None
        self._options: dict[str, Any] = {}

    def reset(self):
        obs, _ = self.venv.reset(seed=self._seed, options=self._options or None)
        self._seed = None
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        done = terminated | truncated
        n = self.num_envs
        infos: list[dict[str, Any]] = [{} for _ in range(n)]
        keys = [k for k in info if not k.startswith("_") and k not in ("final_obs", "final_info")]
        for key in keys:
            values = info[key]
            for i in range(n):
                infos[i][key] = values[i]
        if done.any():
            final = info["final_info"]
            for i in np.flatnonzero(done).tolist():
                for key in keys:
                    infos[i][key] = final[key][i]
                infos[i]["terminal_observation"] = info["final_obs"][i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, reward.astype(np.float32), done, infos

    def close(self) -> None:
        self.venv.close()

    def seed(self, seed: int | None = None):
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def set_options(self, options=None) -> None:
        self._options = dict(options or {})

    def render(self, mode: str | None = None):
        return self.venv.render()

    def get_images(self):
        return [self.venv.render()]

    # attribute access: the batch has one set of attributes for all sub-envs
    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
        method = getattr(self.venv, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]


def make_vec_env(
    n_envs: int,
    seed: int | None = None,
    goal: bool = False,
    monitor: bool = True,
    **env_kwargs,
) -> VecEnv:
    """SB3 ``VecEnv`` of ``n_envs`` TunnelPark cars in one batch (``TunnelParkGoal-v0``'s with
    ``goal=True``), seeded ``seed, seed + 1, ...`` at the first reset and wrapped in
    ``VecMonitor(info_keywords=("is_success",))`` unless ``monitor=False``. ``env_kwargs``
    are the vector env's (``family`` a name or one per env, ``difficulty``,
    ``max_episode_steps``, ...)."""
    cls = TunnelParkGoalVectorEnv if goal else TunnelParkVectorEnv
    venv: VecEnv = SB3VecEnv(cls(num_envs=n_envs, **env_kwargs))
    venv.seed(seed)
    if monitor:
        venv = VecMonitor(venv, info_keywords=("is_success",))
    return venv
