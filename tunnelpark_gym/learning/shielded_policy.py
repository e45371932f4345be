"""The lidar shield inside an SB3 checkpoint: ``PPO.load(path).predict`` is the shielded policy.

:class:`ShieldedActorCriticPolicy` is SB3's ``ActorCriticPolicy`` (the same networks, the same
weights, the same training) whose ``predict`` puts the actions through
:class:`~tunnelpark_gym.learning.shield.LidarShield` and, when a car stands still, draws them
from the policy's own distribution for a while
(:class:`~tunnelpark_gym.learning.shield.StallRecovery`). What each car remembers travels in
SB3's recurrent ``state``: a :class:`~tunnelpark_gym.learning.shield.ShieldRun`, created on the
first call and handed back, and cleared per car on SB3's ``episode_start`` — the protocol of
``evaluate_policy`` and of ``RecurrentPPO``::

    model = PPO.load("generalist_shield.zip")
    state, start = None, np.ones(n_envs, bool)
    action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)

Called without ``state``, each call is a shield without memory (one frame) and without
recovery. Training (``PPO.learn``, the BC fits) goes through ``forward`` and
``evaluate_actions``, which this class leaves alone: the shield acts only in ``predict``.

:func:`shield_checkpoint` writes a shielded copy of a PPO checkpoint (``generalist_shield.zip``
is ``generalist.zip`` through it, with ``memory=20``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.policies import ActorCriticPolicy

from .shield import LidarShield, ShieldRun, StallRecovery

__all__ = ["ShieldedActorCriticPolicy", "policy_moments", "shield_checkpoint"]


def policy_moments(policy, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mean and std of an SB3 Gaussian ``policy``'s actions at a batch ``obs``."""
    with torch.no_grad():
        tensor, _ = policy.obs_to_tensor(np.asarray(obs, dtype=np.float32))
        dist = policy.get_distribution(tensor).distribution
        return dist.mean.cpu().numpy(), dist.stddev.cpu().numpy()


class ShieldedActorCriticPolicy(ActorCriticPolicy):
    """An ``ActorCriticPolicy`` whose ``predict`` is shielded (module doc).

    ``shield``: ``margin`` (m) and the ``vehicle`` / ``lidar`` / ``dt`` of the env (defaults:
    ``TunnelPark-v0``'s), ``memory`` (frames the shield remembers, default 5) and ``recovery``
    (the fields of :class:`StallRecovery`, or None for none; default ``StallRecovery()``).
    """

    def __init__(self, *args, shield: dict[str, Any] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        cfg = dict(shield or {})
        unknown = set(cfg) - {"margin", "vehicle", "lidar", "dt", "memory", "recovery"}
        if unknown:
            raise ValueError(
                f"ShieldedActorCriticPolicy: unknown shield settings {sorted(unknown)}"
            )
        self.shield = LidarShield(cfg.get("vehicle"), cfg.get("lidar"), cfg.get("dt", 0.1),
                                  margin=cfg.get("margin", 0.05))  # fmt: skip
        rec = cfg.get("recovery", {})
        self.recovery = None if rec is None else StallRecovery(**rec)
        self.memory_frames = int(cfg.get("memory", 5))
        want = 6 + self.shield.lidar.n_rays
        shape = getattr(self.observation_space, "shape", None)
        if shape != (want,):
            raise ValueError(
                f"ShieldedActorCriticPolicy needs flat TunnelPark-v0 observations of shape "
                f"({want},) for a {self.shield.lidar.n_rays}-ray lidar, got {shape}"
            )

    def new_state(self, deterministic: bool = True) -> ShieldRun:
        """A fresh :class:`ShieldRun` (what ``predict`` creates when ``state`` is None)."""
        return ShieldRun(self.memory_frames, self.recovery if deterministic else None)

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = False):
        if state is not None and not isinstance(state, ShieldRun):
            raise ValueError(
                f"ShieldedActorCriticPolicy.predict: state must be None or the ShieldRun an "
                f"earlier call returned, got {type(state).__name__}"
            )
        remember = state is not None or episode_start is not None
        run = state if state is not None else (self.new_state(deterministic) if remember
                                               else ShieldRun(0, None))  # fmt: skip
        actions, _ = super().predict(observation, None, episode_start, deterministic)
        obs = np.atleast_2d(np.asarray(observation, dtype=np.float32))

        def moments(idx):
            return policy_moments(self, obs[idx])

        out, _ = run.step(self.shield, obs, actions, episode_start,
                          moments if deterministic else None)  # fmt: skip
        single = np.asarray(observation).ndim == 1
        return (out[0] if single else out), (run if remember else None)


def shield_checkpoint(src: str | Path, dst: str | Path, **shield) -> Path:
    """Write ``dst``: the PPO checkpoint ``src`` with :class:`ShieldedActorCriticPolicy` (the
    ``shield`` settings of its doc) in place of its policy class; the weights are copied
    unchanged. Refuses to overwrite ``dst``."""
    from .model import load_ppo

    dst = Path(dst)
    if dst.suffix != ".zip":
        dst = dst.with_suffix(".zip")
    if dst.exists():
        raise FileExistsError(f"{str(dst)!r} exists; give a new path")
    model = load_ppo(src)
    kwargs = {**model.policy_kwargs, "shield": shield}
    policy = ShieldedActorCriticPolicy(model.observation_space, model.action_space,
                                       model.lr_schedule, **kwargs)  # fmt: skip
    policy.load_state_dict(model.policy.state_dict())
    model.policy, model.policy_class, model.policy_kwargs = (
        policy,
        ShieldedActorCriticPolicy,
        kwargs,
    )
    dst.parent.mkdir(parents=True, exist_ok=True)
    model.save(dst)
    return dst
