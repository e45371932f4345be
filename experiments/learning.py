"""Shared pieces of behaviour cloning, DAgger and the RL baselines on TunnelPark-v0.

* :class:`Demonstrations`: (observation, expert action, episode id) arrays, split by episode,
  saved as ``.npz``; :func:`load_minari` reads a Minari dataset (``experiments.generate_demos``)
  into one.
* :class:`PolicySpec` and :func:`make_ppo`: the learner, an SB3 ``PPO`` whose
  ``ActorCriticPolicy`` is a plain ``MlpPolicy`` (Gaussian actions, state-independent std).
* :class:`ObsNormalizer`: per-feature standardisation learned from the demonstrations. The
  learner is trained on standardised observations; :func:`export_ppo` folds the standardisation
  into the first linear layers (``W' = W / std``, ``b' = b - W' mean``), so that the saved
  model is a vanilla ``PPO`` zip that ``PPO.load`` gives back and that acts on raw env
  observations (with no custom class to import unless :attr:`PolicySpec.goal_zoom` adds
  :class:`tunnelpark_gym.features.GoalZoom`, which ships with the env).
* :class:`BCConfig` and :func:`train_bc`: our supervised loop (the ``imitation`` library cannot
  be installed beside gymnasium 1.x): negative log-likelihood of the expert's action under the
  policy's Gaussian (``loss="nll"``) or squared error of its mean (``loss="mse"``); the weights
  of the best validation epoch are kept.
* :func:`rollout_episode` and :func:`collect`: episodes driven by the learner, the expert or a
  per-step mixture (DAgger's beta), optionally with Gaussian noise on the executed action
  (DART), where every visited state is labelled with the planner expert's action from that
  state; :func:`collect` spreads episodes over worker processes.

Seeds: every random draw comes from ``np.random.Generator`` / seeded torch. Data episodes use
env seeds from :func:`data_seeds` (>= 10**6); evaluation and report seeds below that are never
used for data.

Units: observations and actions are the env's normalised ones (see
:class:`tunnelpark_gym.env.TunnelParkEnv`); times in seconds.
"""

from __future__ import annotations

import copy
import functools
import json
import math
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = [
    "ENV_ID",
    "DATA_SEED_BASE",
    "Demonstrations",
    "load_minari",
    "mirror_observations",
    "mirror_actions",
    "with_mirror",
    "ObsNormalizer",
    "PolicySpec",
    "BCConfig",
    "add_fit_arguments",
    "fit_settings",
    "BCHistory",
    "make_ppo",
    "export_ppo",
    "fold_normalizer",
    "unfold_normalizer",
    "attach_normalizer",
    "widen_for_goal_zoom",
    "load_ppo",
    "load_for_training",
    "train_bc",
    "action_mse",
    "EpisodeRecord",
    "RolloutSettings",
    "rollout_episode",
    "collect",
    "Collector",
    "records_to_demos",
    "data_seeds",
    "seed_everything",
    "plot_curves",
    "check_out_dir",
]

ENV_ID = "tunnelpark_gym:TunnelPark-v0"
#: env seeds of data episodes start here; evaluation seeds below it are held out
DATA_SEED_BASE = 1_000_000


# ============================================================================ utilities
def seed_everything(seed: int) -> np.random.Generator:
    """Seed torch (CPU) and return ``np.random.default_rng(seed)``; no global numpy state."""
    import torch

    torch.manual_seed(int(seed))
    return np.random.default_rng(int(seed))


def data_seeds(seed: int, stage: int, n: int) -> list[int]:
    """Env seeds of ``n`` data episodes for run ``seed`` and ``stage`` (e.g. a DAgger round and
    family): ``DATA_SEED_BASE * (1 + seed) + 1_000 * stage + i``. Distinct across seeds and
    stages for ``n <= 1000`` and ``stage < 1000``, and never below ``DATA_SEED_BASE``, so
    evaluation seeds below it are never used for data."""
    if not (0 <= n <= 1000 and 0 <= stage < 1000 and seed >= 0):
        raise ValueError(
            f"data_seeds needs seed >= 0, 0 <= stage < 1000 and 0 <= n <= 1000, got "
            f"seed={seed}, stage={stage}, n={n}"
        )
    base = DATA_SEED_BASE * (1 + int(seed)) + 1_000 * int(stage)
    return [base + i for i in range(n)]


def check_out_dir(path: str | os.PathLike, overwrite: bool) -> Path:
    """``path`` as a fresh (or, with ``overwrite``, reusable) output folder; raises if it exists."""
    p = Path(path)
    if p.exists() and not overwrite:
        raise FileExistsError(f"output {str(p)!r} exists; pass --overwrite to replace it")
    return p


def _check_int(owner: str, name: str, value, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ValueError(f"{owner}.{name} must be an integer >= {lo}, got {value!r}")
    return int(value)


def _check_float(owner: str, name: str, value, lo: float, hi: float, strict_lo: bool = True):
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    if ok:
        value = float(value)
        ok = math.isfinite(value) and (value > lo if strict_lo else value >= lo) and value <= hi
    if not ok:
        rel = ">" if strict_lo else ">="
        raise ValueError(f"{owner}.{name} must be a number {rel} {lo} and <= {hi}, got {value!r}")
    return value


# ============================================================================ data
@dataclass(frozen=True)
class Demonstrations:
    """Labelled states: ``observations (N, D)`` float32 env observations, ``actions (N, 2)``
    float32 expert actions in [-1, 1], ``episodes (N,)`` int64 episode ids (one per episode,
    consecutive steps of an episode are contiguous), ``seeds`` the env seed of each episode id
    (-1 where unknown)."""

    observations: np.ndarray
    actions: np.ndarray
    episodes: np.ndarray
    seeds: dict[int, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        obs = np.ascontiguousarray(self.observations, dtype=np.float32)
        act = np.ascontiguousarray(self.actions, dtype=np.float32)
        ep = np.ascontiguousarray(self.episodes, dtype=np.int64)
        if obs.ndim != 2:
            raise ValueError(f"Demonstrations.observations must be (N, D), got {obs.shape}")
        if act.ndim != 2 or act.shape[0] != obs.shape[0]:
            raise ValueError(
                f"Demonstrations.actions must be (N, A) with N = {obs.shape[0]}, got {act.shape}"
            )
        if ep.shape != (obs.shape[0],):
            raise ValueError(f"Demonstrations.episodes must be ({obs.shape[0]},), got {ep.shape}")
        if not (np.isfinite(obs).all() and np.isfinite(act).all()):
            raise ValueError("Demonstrations hold non-finite observations or actions")
        object.__setattr__(self, "observations", obs)
        object.__setattr__(self, "actions", act)
        object.__setattr__(self, "episodes", ep)
        object.__setattr__(self, "seeds", {int(k): int(v) for k, v in self.seeds.items()})

    def __len__(self) -> int:
        return self.observations.shape[0]

    @property
    def episode_ids(self) -> np.ndarray:
        return np.unique(self.episodes)

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ids)

    def select(self, episode_ids: Iterable[int]) -> Demonstrations:
        ids = np.asarray(list(episode_ids), dtype=np.int64)
        mask = np.isin(self.episodes, ids)
        return Demonstrations(
            self.observations[mask],
            self.actions[mask],
            self.episodes[mask],
            {k: v for k, v in self.seeds.items() if k in set(ids.tolist())},
        )

    def split(self, val_fraction: float, rng: np.random.Generator):
        """(train, validation) by EPISODE: ``round(val_fraction * n_episodes)`` whole episodes
        (at least one when ``val_fraction > 0`` and there are two or more) go to validation."""
        _check_float("split", "val_fraction", val_fraction, 0.0, 0.9, strict_lo=False)
        ids = self.episode_ids
        n_val = int(round(val_fraction * len(ids)))
        if val_fraction > 0 and len(ids) >= 2:
            n_val = max(1, min(n_val, len(ids) - 1))
        perm = rng.permutation(ids)
        return self.select(np.sort(perm[n_val:])), self.select(np.sort(perm[:n_val]))

    def split_by_seed(self, val_fraction: float, key: int = 0):
        """(train, validation) by EPISODE, decided per episode from its env seed (and ``key``)
        alone: an episode stays on the same side however the set grows (DAgger's rounds).
        Episodes without a known seed are decided by their id."""
        _check_float("split", "val_fraction", val_fraction, 0.0, 0.9, strict_lo=False)
        ids = self.episode_ids
        val = [
            int(e)
            for e in ids.tolist()
            if _mix(key, self.seeds.get(int(e), -1 - int(e)) % 2**62) / 2**32 < val_fraction
        ]
        if val_fraction > 0 and not val and len(ids) >= 2:
            val = [int(ids[-1])]
        if len(val) == len(ids) and len(ids) >= 2:
            val = val[1:]
        rest = sorted(set(ids.tolist()) - set(val))
        return self.select(rest), self.select(val)

    def concat(self, other: Demonstrations) -> Demonstrations:
        """Both sets; ``other``'s episode ids are shifted past this one's."""
        if len(self) and len(other) and self.observations.shape[1] != other.observations.shape[1]:
            raise ValueError(
                f"cannot join observations of width {self.observations.shape[1]} and "
                f"{other.observations.shape[1]}"
            )
        if len(other) == 0:
            return self
        shift = int(self.episodes.max()) + 1 if len(self) else 0
        seeds = dict(self.seeds)
        seeds.update({k + shift: v for k, v in other.seeds.items()})
        if not len(self):
            return Demonstrations(other.observations, other.actions, other.episodes + shift, seeds)
        return Demonstrations(
            np.concatenate([self.observations, other.observations]),
            np.concatenate([self.actions, other.actions]),
            np.concatenate([self.episodes, other.episodes + shift]),
            seeds,
        )

    @staticmethod
    def empty(obs_dim: int, act_dim: int = 2) -> Demonstrations:
        return Demonstrations(
            np.zeros((0, obs_dim), np.float32), np.zeros((0, act_dim), np.float32), np.zeros(0)
        )

    def save(self, path: str | os.PathLike) -> None:
        """Write an ``.npz`` (observations, actions, episodes, seeds)."""
        keys = np.array(sorted(self.seeds), dtype=np.int64)
        np.savez_compressed(
            path,
            observations=self.observations,
            actions=self.actions,
            episodes=self.episodes,
            seed_keys=keys,
            seed_values=np.array([self.seeds[k] for k in keys.tolist()], dtype=np.int64),
        )

    @staticmethod
    def load(path: str | os.PathLike) -> Demonstrations:
        try:
            with np.load(path) as f:
                seeds = dict(zip(f["seed_keys"].tolist(), f["seed_values"].tolist(), strict=True))
                return Demonstrations(f["observations"], f["actions"], f["episodes"], seeds)
        except (OSError, KeyError, ValueError) as exc:
            raise ValueError(f"{str(path)!r} is not a Demonstrations .npz file: {exc}") from exc


def mirror_observations(obs: np.ndarray) -> np.ndarray:
    """TunnelPark-v0 observations of the left-right mirrored world (reflected across the car's
    axis): ``[v, -phi, gx, -gy, cos, -sin, rays reversed]``; ray k (body angle
    ``-pi + 2 pi k / n``) becomes ray ``(n - k) mod n`` (angle ``-alpha``). Shape (..., 6 + n)."""
    o = np.asarray(obs, dtype=np.float32)
    n = o.shape[-1] - 6
    if n < 1:
        raise ValueError(f"observations of width {o.shape[-1]} have no lidar part to mirror")
    out = o.copy()
    out[..., 1] = -o[..., 1]
    out[..., 3] = -o[..., 3]
    out[..., 5] = -o[..., 5]
    idx = (n - np.arange(n)) % n
    out[..., 6:] = o[..., 6:][..., idx]
    return out


def mirror_actions(actions: np.ndarray) -> np.ndarray:
    """Actions of the mirrored world: ``[a, -omega]`` (normalised)."""
    a = np.asarray(actions, dtype=np.float32).copy()
    a[..., 1] = -a[..., 1]
    return a


def with_mirror(demos: Demonstrations) -> Demonstrations:
    """``demos`` and their left-right mirror images (:func:`mirror_observations`): the task is
    symmetric, so every labelled state gives a second one. The mirrored episodes get new ids
    (the same seeds)."""
    if len(demos) == 0:
        return demos
    twin = Demonstrations(
        mirror_observations(demos.observations),
        mirror_actions(demos.actions),
        demos.episodes,
        demos.seeds,
    )
    return demos.concat(twin)


def _minari_data_path(path: Path) -> Path:
    for candidate in (path, path / "data"):
        if (candidate / "metadata.json").is_file():
            return candidate
    raise ValueError(
        f"{str(path)!r} is not a Minari dataset (no metadata.json in it or in its data/ folder)"
    )


def load_minari(
    path: str | os.PathLike, success_only: bool = True
) -> tuple[Demonstrations, dict[str, Any]]:
    """Read a Minari dataset of ``TunnelPark-v0`` (flat ``Box`` observations) into arrays.

    ``path`` is the dataset's folder (the one holding ``data/``) or its ``data/`` folder. Each
    episode's observations ``o_0 .. o_{T-1}`` are paired with its actions ``a_0 .. a_{T-1}``
    (the final observation has no action). With ``success_only`` an episode is kept when its
    last ``infos["is_success"]`` is true (episodes without that info are kept when they
    terminated); expert failures (a failed plan, a crash) never teach. The labels are the
    episode's actions, or, where the infos hold ``expert_action`` (demonstrations recorded
    with executed-action noise, ``generate_demos --noise``), the expert's clean actions:
    ``infos["expert_action"][k + 1]`` labels observation k. Returns the arrays and a summary
    dict (``episodes``, ``kept``, ``dropped``, ``steps``, ``labelled_by_expert_action`` (the
    kept episodes labelled that way), ``env_spec``).
    """
    import minari
    from gymnasium import spaces

    root = Path(path)
    if not root.exists():
        raise FileNotFoundError(f"dataset {str(root)!r} does not exist")
    data_path = _minari_data_path(root)
    try:
        ds = minari.MinariDataset(data_path)
    except Exception as exc:  # corrupt metadata or storage
        raise ValueError(f"cannot read Minari dataset {str(root)!r}: {exc}") from exc
    if not isinstance(ds.observation_space, spaces.Box) or len(ds.observation_space.shape) != 1:
        raise ValueError(
            f"dataset {str(root)!r} has observation space {ds.observation_space}; behaviour "
            "cloning here needs TunnelPark-v0's flat Box observations"
        )
    obs_list, act_list, ep_list = [], [], []
    seeds: dict[int, int] = {}
    kept = dropped = noisy = 0
    meta = list(ds.storage.get_episode_metadata(ds.episode_indices))
    for k, episode in enumerate(ds.iterate_episodes()):
        n = len(episode)
        if n == 0:
            continue
        ok = bool(episode.terminations[-1])
        succ = episode.infos.get("is_success") if isinstance(episode.infos, dict) else None
        if succ is not None:
            ok = bool(np.asarray(succ).reshape(-1)[-1])
        if success_only and not ok:
            dropped += 1
            continue
        obs = np.asarray(episode.observations, dtype=np.float32)[:n]
        obs_list.append(obs)
        labels = episode.infos.get("expert_action") if isinstance(episode.infos, dict) else None
        if labels is not None:  # DART data: executed actions are noisy, labels are clean
            act = np.asarray(labels, dtype=np.float32).reshape(n + 1, -1)[1:]
            noisy += 1
        else:
            act = np.asarray(episode.actions, dtype=np.float32).reshape(n, -1)
        act_list.append(act)
        ep_list.append(np.full(n, kept, dtype=np.int64))
        seed = meta[k].get("seed") if k < len(meta) else None
        seeds[kept] = -1 if seed is None else int(np.asarray(seed).reshape(-1)[0])
        kept += 1
    if kept == 0:
        raise ValueError(f"dataset {str(root)!r} has no usable (successful) episodes")
    demos = Demonstrations(
        np.concatenate(obs_list), np.concatenate(act_list), np.concatenate(ep_list), seeds
    )
    spec = ds.spec.env_spec
    summary = {
        "episodes": kept + dropped,
        "kept": kept,
        "dropped": dropped,
        "steps": len(demos),
        "labelled_by_expert_action": noisy,
        "env_spec": None if spec is None else spec.to_json(),
    }
    return demos, summary


# ============================================================================ policy
@dataclass(frozen=True)
class ObsNormalizer:
    """``(obs - mean) / std`` per feature; ``std`` is floored at ``min_std`` (features that
    hardly vary in the data, e.g. lidar rays that never see anything, are not blown up)."""

    mean: np.ndarray
    std: np.ndarray

    def __post_init__(self) -> None:
        m = np.asarray(self.mean, dtype=np.float64).reshape(-1)
        s = np.asarray(self.std, dtype=np.float64).reshape(-1)
        if m.shape != s.shape or not (np.isfinite(m).all() and np.isfinite(s).all()):
            raise ValueError(f"ObsNormalizer: mean {m.shape} and std {s.shape} must match, finite")
        if (s <= 0).any():
            raise ValueError(f"ObsNormalizer.std must be positive, got min {s.min()!r}")
        object.__setattr__(self, "mean", m)
        object.__setattr__(self, "std", s)

    @staticmethod
    def fit(observations: np.ndarray, min_std: float = 0.05) -> ObsNormalizer:
        obs = np.asarray(observations, dtype=np.float64)
        return ObsNormalizer(obs.mean(axis=0), np.maximum(obs.std(axis=0), min_std))

    @staticmethod
    def identity(dim: int) -> ObsNormalizer:
        return ObsNormalizer(np.zeros(dim), np.ones(dim))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return ((np.asarray(obs, dtype=np.float64) - self.mean) / self.std).astype(np.float32)

    def to_dict(self) -> dict[str, list[float]]:
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}


_ACTIVATIONS = ("tanh", "relu")


@dataclass(frozen=True)
class PolicySpec:
    """The learner's network: ``net_arch`` hidden sizes (the same for the policy and the value
    net), ``activation`` in ("tanh", "relu"), ``log_std_init`` (log of the Gaussian's initial
    std, in normalised action units), ``goal_zoom`` (m; > 0: the network also reads
    ``tanh(goal offset / goal_zoom)``, :class:`tunnelpark_gym.features.GoalZoom`; 0: the
    observation only)."""

    net_arch: tuple[int, ...] = (256, 256)
    activation: str = "relu"
    log_std_init: float = -1.0
    goal_zoom: float = 0.0

    def __post_init__(self) -> None:
        arch = tuple(self.net_arch)
        if not arch or not all(
            isinstance(h, (int, np.integer)) and not isinstance(h, bool) and 1 <= h <= 4096
            for h in arch
        ):
            raise ValueError(f"PolicySpec.net_arch must be 1..4096 units per layer, got {arch!r}")
        object.__setattr__(self, "net_arch", tuple(int(h) for h in arch))
        if self.activation not in _ACTIVATIONS:
            raise ValueError(
                f"PolicySpec.activation must be one of {_ACTIVATIONS}, got {self.activation!r}"
            )
        _check_float("PolicySpec", "log_std_init", self.log_std_init, -20.0, 5.0)
        if self.goal_zoom != 0:
            _check_float("PolicySpec", "goal_zoom", self.goal_zoom, 0.0, 100.0)

    def policy_kwargs(self) -> dict[str, Any]:
        import torch

        act = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[self.activation]
        arch = list(self.net_arch)
        kwargs = {
            "net_arch": {"pi": arch, "vf": list(arch)},
            "activation_fn": act,
            "log_std_init": float(self.log_std_init),
        }
        if self.goal_zoom:
            from tunnelpark_gym.features import GoalZoom

            kwargs["features_extractor_class"] = GoalZoom
            kwargs["features_extractor_kwargs"] = {"zoom": float(self.goal_zoom)}
        return kwargs


class _SpacesEnv(gym.Env):
    """An env with the given spaces only (to build an SB3 model without a simulator)."""

    def __init__(self, observation_space: gym.Space, action_space: gym.Space):
        self.observation_space = observation_space
        self.action_space = action_space

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, True, False, {}


def make_ppo(
    observation_space: gym.Space,
    action_space: gym.Space,
    spec: PolicySpec,
    seed: int,
    env=None,
    device: str = "cpu",
    **ppo_kwargs,
):
    """An SB3 ``PPO`` with an ``MlpPolicy`` of ``spec`` for the given spaces (``env`` may be
    None: a placeholder env of those spaces is used, e.g. to train it by behaviour cloning)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    if env is None:
        env = DummyVecEnv([lambda: _SpacesEnv(observation_space, action_space)])
    return PPO(
        "MlpPolicy",
        env,
        policy_kwargs=spec.policy_kwargs(),
        seed=int(seed),
        device=device,
        verbose=0,
        **ppo_kwargs,
    )


def _first_linears(policy) -> list:
    """The linear layers that read the policy's (flattened) features directly."""
    import torch

    out = []
    for net in (policy.mlp_extractor.policy_net, policy.mlp_extractor.value_net):
        layers = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
        if not layers:
            raise ValueError("the policy needs at least one hidden layer to fold a normaliser into")
        out.append(layers[0])
    return out


def _padded(normalizer: ObsNormalizer, width: int):
    """``(mean, std)`` as float32 tensors of the first layers' input width: the observation's
    entries, then 0 and 1 for the features an extractor appends (already in their units)."""
    import torch

    n = normalizer.mean.shape[0]
    if width < n:
        raise ValueError(f"the policy's first layer reads {width} features, the normaliser {n}")
    mean = torch.zeros(width)
    std = torch.ones(width)
    mean[:n] = torch.as_tensor(normalizer.mean, dtype=torch.float32)
    std[:n] = torch.as_tensor(normalizer.std, dtype=torch.float32)
    return mean, std


def attach_normalizer(policy, normalizer: ObsNormalizer | None) -> None:
    """Tell ``policy``'s features extractor what its input is: ``normalizer``'s output (the
    policy is being trained on standardised observations) or, with None, raw observations.
    Only :class:`tunnelpark_gym.features.GoalZoom` needs to know; others are left alone."""
    from tunnelpark_gym.features import GOAL_INDEX, GoalZoom

    ext = policy.features_extractor
    if not isinstance(ext, GoalZoom):
        return
    if normalizer is None:
        ext.set_input_map(np.zeros(len(GOAL_INDEX)), np.ones(len(GOAL_INDEX)))
    else:
        idx = list(GOAL_INDEX)
        ext.set_input_map(normalizer.mean[idx], normalizer.std[idx])


def fold_normalizer(policy, normalizer: ObsNormalizer) -> None:
    """Make ``policy`` act on raw observations as it did on ``normalizer``'s output (in place)."""
    import torch

    with torch.no_grad():
        for lin in _first_linears(policy):
            mean, std = _padded(normalizer, lin.in_features)
            w = lin.weight / std[None, :]
            lin.bias -= w @ mean
            lin.weight.copy_(w)
    attach_normalizer(policy, None)


def unfold_normalizer(policy, normalizer: ObsNormalizer) -> None:
    """The inverse of :func:`fold_normalizer` (in place): ``W = W' std``, ``b = b' + W' mean``,
    so that ``policy`` acts on ``normalizer``'s output as it did on raw observations."""
    import torch

    with torch.no_grad():
        for lin in _first_linears(policy):
            mean, std = _padded(normalizer, lin.in_features)
            lin.bias += lin.weight @ mean
            lin.weight.mul_(std[None, :])
    attach_normalizer(policy, normalizer)


def widen_for_goal_zoom(model, normalizer: ObsNormalizer, zoom: float, seed: int):
    """A copy of ``model`` (trained on ``normalizer``'s output, without a goal zoom) that also
    reads :class:`~tunnelpark_gym.features.GoalZoom`'s features, acting exactly as ``model``
    did: every weight is copied and the first layers' weights on the new features are 0, so
    that training (e.g. a DAgger round) starts from ``model``'s behaviour and learns to use
    them. Raises ``ValueError`` when ``model`` has a features extractor of its own."""
    import torch
    from stable_baselines3.common.torch_layers import FlattenExtractor

    if not isinstance(model.policy.features_extractor, FlattenExtractor):
        name = type(model.policy.features_extractor).__name__
        raise ValueError(f"widen_for_goal_zoom: the model already has a {name} extractor")
    old = model.policy
    arch = old.net_arch if isinstance(old.net_arch, dict) else {"pi": old.net_arch}
    act = {torch.nn.Tanh: "tanh", torch.nn.ReLU: "relu"}.get(old.activation_fn)
    if act is None:
        raise ValueError(f"widen_for_goal_zoom: unknown activation {old.activation_fn!r}")
    spec = PolicySpec(tuple(arch["pi"]), act, float(old.log_std.detach().mean()), goal_zoom=zoom)
    new = make_ppo(model.observation_space, model.action_space, spec, seed)
    src = old.state_dict()
    dst = new.policy.state_dict()
    n = model.observation_space.shape[0]
    with torch.no_grad():
        for key, value in src.items():
            target = dst[key]
            if target.shape == value.shape:
                target.copy_(value)
            elif target.dim() == 2 and target.shape[0] == value.shape[0] and value.shape[1] == n:
                target.zero_()
                target[:, :n] = value  # a first layer: the new features start unweighted
            else:
                raise ValueError(f"widen_for_goal_zoom: {key} {tuple(value.shape)} does not fit")
    new.policy.load_state_dict(dst)
    attach_normalizer(new.policy, normalizer)
    return new


def load_for_training(path: str | os.PathLike, device: str = "cpu"):
    """``(model, normalizer)`` of a model written by :func:`export_ppo` (``train_bc``,
    ``train_dagger``), with the standardisation taken out of its first layers again
    (:func:`unfold_normalizer`, using the ``normalizer`` of its JSON), so that training can go
    on exactly where it stopped (e.g. DAgger rounds from a BC checkpoint). Raises
    ``ValueError`` when the JSON beside it has no normaliser."""
    path = Path(path)
    meta_path = path.with_suffix(".json")
    try:
        meta = json.loads(meta_path.read_text())
        normalizer = ObsNormalizer(meta["normalizer"]["mean"], meta["normalizer"]["std"])
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(
            f"{str(path)!r} cannot be trained further: its JSON {str(meta_path)!r} gives no "
            f"observation normaliser ({exc})"
        ) from None
    model = load_ppo(path, device=device)
    if model.observation_space.shape != normalizer.mean.shape:
        raise ValueError(
            f"{str(path)!r}: normaliser of width {normalizer.mean.shape[0]} for observations of "
            f"shape {model.observation_space.shape}"
        )
    unfold_normalizer(model.policy, normalizer)
    return model, normalizer


def export_ppo(model, normalizer: ObsNormalizer, path: str | os.PathLike, metadata: dict) -> Path:
    """Save a copy of ``model`` with ``normalizer`` folded in as a vanilla PPO zip at ``path``
    (``.zip`` added if missing) and ``metadata`` as JSON beside it (``<path>.json``; with the
    ``normalizer`` it folded in, for :func:`load_for_training`)."""
    path = Path(path)
    if path.suffix != ".zip":
        path = path.with_name(path.name + ".zip")
    path.parent.mkdir(parents=True, exist_ok=True)
    env = model.env
    model.env = None  # the placeholder env is not deep-copied
    try:
        out = copy.deepcopy(model)
    finally:
        model.env = env
    fold_normalizer(out.policy, normalizer)
    out.save(path, exclude=["env", "rollout_buffer", "_last_obs", "_last_episode_starts"])
    meta = {"algo": "PPO", "env_id": "TunnelPark-v0", **metadata}
    meta.setdefault("model", path.name)
    meta.setdefault("normalizer", normalizer.to_dict())  # folded in; load_for_training unfolds
    path.with_suffix(".json").write_text(json.dumps(meta, indent=2, default=_json_default) + "\n")
    return path


def _json_default(obj):
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def load_ppo(path: str | os.PathLike, device: str = "cpu"):
    """``PPO.load`` with a clear error for a missing or unreadable file."""
    from stable_baselines3 import PPO

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"policy file {str(p)!r} does not exist")
    try:
        return PPO.load(p, device=device)
    except Exception as exc:
        raise ValueError(f"cannot load {str(p)!r} as an SB3 PPO model: {exc}") from exc


# ============================================================================ behaviour cloning
_LOSSES = ("nll", "mse")


@dataclass(frozen=True)
class BCConfig:
    """Supervised training: ``epochs`` passes over the training split in minibatches of
    ``batch_size`` states, Adam with learning rate ``lr`` (cosine-decayed to 5 % over the
    epochs) and ``weight_decay``, gradient norm clipped at ``grad_clip``; ``loss`` "nll"
    (negative log-likelihood of the expert action under the policy's Gaussian; trains the
    std too) or "mse" (squared error of the mean action). ``val_fraction`` of the EPISODES is
    held out for validation; the weights of the epoch with the lowest validation action MSE
    are kept. ``mirror``: train on every state and its left-right mirror image
    (:func:`with_mirror`; the task is symmetric), doubling the data."""

    epochs: int = 60
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 0.0
    grad_clip: float = 5.0
    loss: str = "nll"
    val_fraction: float = 0.1
    seed: int = 0
    mirror: bool = True

    def __post_init__(self) -> None:
        own = "BCConfig"
        if not isinstance(self.mirror, bool):
            raise ValueError(f"{own}.mirror must be a bool, got {self.mirror!r}")
        _check_int(own, "epochs", self.epochs, 1)
        _check_int(own, "batch_size", self.batch_size, 1)
        _check_int(own, "seed", self.seed, 0)
        _check_float(own, "lr", self.lr, 0.0, 1.0)
        _check_float(own, "weight_decay", self.weight_decay, 0.0, 1.0, strict_lo=False)
        _check_float(own, "grad_clip", self.grad_clip, 0.0, 1e6)
        _check_float(own, "val_fraction", self.val_fraction, 0.0, 0.9, strict_lo=False)
        if self.loss not in _LOSSES:
            raise ValueError(f"{own}.loss must be one of {_LOSSES}, got {self.loss!r}")


@dataclass
class BCHistory:
    """Per-epoch figures: the training objective, validation objective and validation MSE of
    the mean action (normalised action units squared), wall seconds per epoch."""

    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    val_mse: list[float] = field(default_factory=list)
    train_mse: list[float] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    best_epoch: int = -1

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _loss(policy, obs, act, kind: str):
    dist = policy.get_distribution(obs)
    mean = dist.distribution.mean
    mse = ((mean - act) ** 2).sum(dim=1).mean()
    if kind == "mse":
        return mse, mse
    return -dist.log_prob(act).mean(), mse


def action_mse(policy, normalizer: ObsNormalizer, demos: Demonstrations, batch: int = 8192):
    """Mean over states of the squared error (summed over the 2 action entries) between the
    policy's mean action on normalised observations and the labels."""
    import torch

    if len(demos) == 0:
        return math.nan
    total = 0.0
    with torch.no_grad():
        for i in range(0, len(demos), batch):
            obs = torch.as_tensor(normalizer(demos.observations[i : i + batch]))
            act = torch.as_tensor(demos.actions[i : i + batch])
            mean = policy.get_distribution(obs).distribution.mean
            total += float(((mean - act) ** 2).sum())
    return total / len(demos)


def train_bc(
    policy,
    normalizer: ObsNormalizer,
    train: Demonstrations,
    val: Demonstrations,
    config: BCConfig,
    progress: bool = True,
    desc: str = "BC",
) -> BCHistory:
    """Fit ``policy`` (an SB3 ``ActorCriticPolicy``, acting on normalised observations) to the
    labels of ``train``; validation on ``val`` after every epoch (skipped when empty). Keeps
    the best validation epoch's weights (the last epoch's without validation)."""
    import torch
    from tqdm import tqdm

    if len(train) == 0:
        raise ValueError("train_bc: the training set is empty")
    if config.mirror:
        train = with_mirror(train)
    gen = torch.Generator().manual_seed(config.seed)
    obs_t = torch.as_tensor(normalizer(train.observations))
    act_t = torch.as_tensor(train.actions)
    val_obs = torch.as_tensor(normalizer(val.observations)) if len(val) else None
    val_act = torch.as_tensor(val.actions) if len(val) else None
    params = [p for n, p in policy.named_parameters() if not n.startswith(("value_net",))]
    opt = torch.optim.Adam(params, lr=config.lr, weight_decay=config.weight_decay)
    n = len(train)
    steps_per_epoch = max(1, math.ceil(n / config.batch_size))
    total_steps = steps_per_epoch * config.epochs
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt,
        lambda k: 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(k, total_steps) / total_steps)),
    )
    hist = BCHistory()
    best, best_state = math.inf, None
    policy.set_training_mode(True)
    bar = tqdm(range(config.epochs), desc=desc, disable=not progress, file=sys.stderr)
    for epoch in bar:
        t0 = time.perf_counter()
        perm = torch.randperm(n, generator=gen)
        run_loss = run_mse = 0.0
        for k in range(steps_per_epoch):
            idx = perm[k * config.batch_size : (k + 1) * config.batch_size]
            loss, mse = _loss(policy, obs_t[idx], act_t[idx], config.loss)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
            opt.step()
            sched.step()
            run_loss += float(loss.detach()) * len(idx)
            run_mse += float(mse.detach()) * len(idx)
        hist.train_loss.append(run_loss / n)
        hist.train_mse.append(run_mse / n)
        if val_obs is not None:
            policy.set_training_mode(False)
            with torch.no_grad():
                vl, vm = _loss(policy, val_obs, val_act, config.loss)
            policy.set_training_mode(True)
            hist.val_loss.append(float(vl))
            hist.val_mse.append(float(vm))
            score = float(vm)
        else:
            score = -epoch  # keep the last
        if score < best:
            best = score
            hist.best_epoch = epoch
            best_state = copy.deepcopy(policy.state_dict())
        hist.seconds.append(time.perf_counter() - t0)
        post = {"loss": f"{hist.train_loss[-1]:.4f}"}
        if hist.val_mse:
            post["val_mse"] = f"{hist.val_mse[-1]:.4f}"
        bar.set_postfix(post)
    if best_state is not None:
        policy.load_state_dict(best_state)
    policy.set_training_mode(False)
    return hist


def plot_curves(history: BCHistory, path: str | os.PathLike, title: str, loss_name: str) -> None:
    """Training / validation loss and validation action MSE per epoch, as a PNG."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3.6), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    ep = np.arange(1, len(history.train_loss) + 1)
    ax1.plot(ep, history.train_loss, label="train")
    if history.val_loss:
        ax1.plot(ep, history.val_loss, label="validation")
    ax1.set_xlabel("epoch")
    ax1.set_ylabel("NLL of expert action" if loss_name == "nll" else "action MSE")
    ax1.set_title(f"{title}: objective ({loss_name})")
    ax1.legend()
    ax1.grid(alpha=0.3)
    ax2.semilogy(ep, history.train_mse, label="train")
    if history.val_mse:
        ax2.semilogy(ep, history.val_mse, label="validation")
        if history.best_epoch >= 0:
            ax2.axvline(history.best_epoch + 1, color="k", ls=":", lw=1, label="kept")
    ax2.set_xlabel("epoch")
    ax2.set_ylabel("mean-action squared error")
    ax2.set_title("action error (normalised units)")
    ax2.legend()
    ax2.grid(alpha=0.3, which="both")
    fig.savefig(path, dpi=110)


# ============================================================================ rollouts
@dataclass(frozen=True)
class RolloutSettings:
    """How the executed action is chosen at each step: the expert's with probability ``beta``
    (else the learner's; without a learner always the expert's), plus Gaussian noise of std
    ``noise`` (normalised action units, then clipped to [-1, 1]) with probability 1 (DART).
    ``family`` and ``difficulty`` of the episode (env reset options). ``label_budget`` (s):
    the episode is cut (its labelled states kept) once the expert has spent that much wall
    time on it: re-solving from the states of a lost learner can take seconds per step."""

    family: str = "parallel"
    difficulty: float = 0.5
    beta: float = 1.0
    noise: float = 0.0
    label_budget: float = 60.0

    def __post_init__(self) -> None:
        from tunnelpark_gym.scenarios import FAMILIES

        if self.family not in FAMILIES:
            raise ValueError(f"unknown scenario family {self.family!r}; choose one of {FAMILIES}")
        _check_float("RolloutSettings", "difficulty", self.difficulty, 0.0, 1.0, strict_lo=False)
        _check_float("RolloutSettings", "beta", self.beta, 0.0, 1.0, strict_lo=False)
        _check_float("RolloutSettings", "noise", self.noise, 0.0, 2.0, strict_lo=False)
        _check_float("RolloutSettings", "label_budget", self.label_budget, 0.0, math.inf)


@dataclass
class EpisodeRecord:
    """One labelled episode: ``observations (T, D)``, ``labels (T, 2)`` (the expert's action at
    each visited state), ``executed (T, 2)`` (what was applied), the outcome flags and the
    expert's figures (``expert_failed``: its first plan failed, the labels are brakes and are
    not used; ``label_seconds``: wall time spent in the expert; ``cut``: stopped early by the
    label budget; ``label_counts``: the labeller's ``counts`` of the episode, when it keeps them,
    e.g. :class:`~tunnelpark_gym.labeller.PlanFollowLabeller`'s labels of each kind)."""

    seed: int
    family: str
    observations: np.ndarray
    labels: np.ndarray
    executed: np.ndarray
    success: bool
    collision: bool
    truncated: bool
    expert_failed: bool
    plan_status: str
    n_replans: int
    label_seconds: float
    error: str = ""
    cut: bool = False
    label_counts: dict[str, int] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return int(self.labels.shape[0])


def rollout_episode(
    env: gym.Env,
    expert,
    seed: int,
    settings: RolloutSettings,
    learner=None,
    rng: np.random.Generator | None = None,
) -> EpisodeRecord:
    """Run one episode of ``env`` (reset with ``seed`` and ``settings.family``) and label every
    visited state with ``expert.predict(obs)`` (the expert follows the env from any state it is
    in). ``learner`` is anything with SB3's ``predict(obs, deterministic=True)``; the executed
    action is chosen as :class:`RolloutSettings` says, with draws from ``rng``."""
    rng = np.random.default_rng(seed) if rng is None else rng
    obs, info = env.reset(
        seed=int(seed), options={"family": settings.family, "difficulty": settings.difficulty}
    )
    obs_l, lab_l, exe_l = [], [], []
    label_s = 0.0
    terminated = truncated = False
    einfo: dict[str, Any] = {}
    failed = cut = False
    while not (terminated or truncated):
        if label_s > settings.label_budget:
            cut = True
            break
        t0 = time.perf_counter()
        label, _ = expert.predict(obs, deterministic=True)
        label_s += time.perf_counter() - t0
        einfo = getattr(expert, "info", {}) or {}
        if einfo.get("expert_failed", False):
            failed = True
            break
        label = np.clip(np.asarray(label, dtype=np.float32).reshape(-1), -1.0, 1.0)
        use_expert = learner is None or rng.random() < settings.beta
        if use_expert:
            act = label.copy()
        else:
            act, _ = learner.predict(obs, deterministic=True)
            act = np.asarray(act, dtype=np.float32).reshape(-1)
        if settings.noise > 0:
            act = act + rng.normal(0.0, settings.noise, size=act.shape).astype(np.float32)
        act = np.clip(act, -1.0, 1.0).astype(np.float32)
        obs_l.append(np.asarray(obs, dtype=np.float32))
        lab_l.append(label)
        exe_l.append(act)
        obs, _, terminated, truncated, info = env.step(act)
    d = env.observation_space.shape[0]
    return EpisodeRecord(
        seed=int(seed),
        family=settings.family,
        observations=np.array(obs_l, dtype=np.float32).reshape(-1, d),
        labels=np.array(lab_l, dtype=np.float32).reshape(-1, 2),
        executed=np.array(exe_l, dtype=np.float32).reshape(-1, 2),
        success=bool(info.get("is_success", False)) and not failed and not cut,
        collision=bool(info.get("collision", False)),
        truncated=bool(truncated),
        expert_failed=failed,
        plan_status=str(einfo.get("plan_status", "none")),
        n_replans=int(einfo.get("n_replans", 0)),
        label_seconds=label_s,
        cut=cut,
        label_counts=_counts_of(expert),
    )


def _counts_of(expert) -> dict[str, int]:
    counts = getattr(expert, "counts", None)
    return {str(k): int(v) for k, v in counts.items()} if isinstance(counts, dict) else {}


def records_to_demos(records: Sequence[EpisodeRecord]) -> Demonstrations:
    """The labelled states of the records whose expert did not fail (one episode id each)."""
    obs, lab, ep = [], [], []
    seeds = {}
    k = 0
    for r in records:
        if r.expert_failed or r.steps == 0 or r.error:
            continue
        obs.append(r.observations)
        lab.append(r.labels)
        ep.append(np.full(r.steps, k, dtype=np.int64))
        seeds[k] = r.seed
        k += 1
    if not obs:
        d = max((r.observations.shape[1] for r in records if r.observations.ndim == 2), default=0)
        return Demonstrations.empty(d)
    return Demonstrations(np.concatenate(obs), np.concatenate(lab), np.concatenate(ep), seeds)


# ------------------------------------------------------------------ worker processes
def _default_expert(env, **expert):
    """The planner expert with the :class:`~tunnelpark_gym.expert.ExpertConfig` fields
    ``expert`` (e.g. ``plan_margins``, ``speed_cap``, ``coarse_margins``; picklable, for
    :class:`Collector`)."""
    from tunnelpark_gym.expert import ExpertConfig, PlannerExpert

    config = ExpertConfig(**expert)
    PlannerExpert.prepare(config)
    return PlannerExpert(env, config)


def follow_labeller(env, replan_every: int = 0, restart: bool = False, **expert):
    """The time-free labeller (:class:`tunnelpark_gym.labeller.PlanFollowLabeller`): the
    expert's tracking law at the plan point nearest the car, on a plan made afresh from the
    car's state every ``replan_every`` labels (0: the episode's first plan) and, with
    ``restart``, where the car leaves the tube or stands where the plan moves;
    ``expert``: the expert's :class:`~tunnelpark_gym.expert.ExpertConfig` fields (picklable,
    for :class:`Collector`)."""
    from tunnelpark_gym.expert import ExpertConfig
    from tunnelpark_gym.labeller import LabellerConfig, PlanFollowLabeller

    config = ExpertConfig(**expert)
    PlanFollowLabeller.prepare(config)
    labeller = LabellerConfig(replan_every=replan_every, restart=restart)
    return PlanFollowLabeller(env, config, labeller)


#: labels per fresh plan of the "replan" labeller
REPLAN_EVERY = 5


#: DAgger's labellers by name (``factory(env, **expert_config_fields)``): the expert as it
#: drives (time-indexed tracking, re-solves off the plan) or its tracking law at the plan point
#: nearest the car (:mod:`tunnelpark_gym.labeller`), on the episode's first plan, on a fresh
#: plan every few labels, or on a fresh plan where the car leaves the tube or stands
LABELLERS: dict[str, Callable] = {
    "expert": _default_expert,
    "follow": follow_labeller,
    "replan": functools.partial(follow_labeller, replan_every=REPLAN_EVERY),
    "restart": functools.partial(follow_labeller, restart=True),
}


class _Worker:
    """A worker's env, labeller and the learner it last loaded (by path and mtime)."""

    def __init__(self, env_kwargs: dict[str, Any], expert_factory: Callable | None):
        self.env = gym.make(ENV_ID, **env_kwargs)
        self.expert = (expert_factory or _default_expert)(self.env)
        self.learner = None
        self.learner_key: tuple[str, float] | None = None

    def episode(
        self, seed: int, settings: RolloutSettings, rng_seed: int, learner_path: str | None
    ) -> EpisodeRecord:
        try:
            if learner_path is None:
                learner = None
            else:
                key = (learner_path, os.path.getmtime(learner_path))
                if key != self.learner_key:
                    self.learner = load_ppo(learner_path)
                    self.learner_key = key
                learner = self.learner
            rng = np.random.default_rng(rng_seed)
            return rollout_episode(self.env, self.expert, seed, settings, learner, rng)
        except Exception as exc:  # one episode lost, reported; the run goes on
            return _error_record(seed, settings.family, f"{type(exc).__name__}: {exc}")


def _error_record(seed: int, family: str, message: str) -> EpisodeRecord:
    z = np.zeros((0, 2), np.float32)
    return EpisodeRecord(
        int(seed), family, np.zeros((0, 0), np.float32), z, z,
        False, False, False, False, "none", 0, 0.0, error=message,
    )  # fmt: skip


def _process_main(conn, env_kwargs, expert_factory) -> None:
    """A collection worker: build the env and expert, say ready, then run the episodes sent."""
    import torch

    torch.set_num_threads(1)
    try:
        worker = _Worker(env_kwargs, expert_factory)
    except BaseException as exc:  # set-up failed: tell the parent and stop
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", None))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        idx, (seed, settings, rng_seed, path) = msg
        conn.send((idx, worker.episode(seed, settings, rng_seed, path)))


class _Proc:
    def __init__(self, ctx, env_kwargs, expert_factory):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_process_main, args=(child, env_kwargs, expert_factory), daemon=True
        )
        self.proc.start()
        child.close()
        self.ready = False
        self.task: int | None = None
        self.since = 0.0

    def stop(self, kill: bool = False) -> None:
        if kill:
            self.proc.kill()
        else:
            try:
                self.conn.send(None)
            except (OSError, BrokenPipeError):
                pass
        self.proc.join(timeout=10)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout=5)
        self.conn.close()


class Collector:
    """Labelled rollouts (:func:`rollout_episode`) in ``workers`` processes (1: this process).

    ``Collector(workers, env_kwargs=None, expert_factory=None, task_timeout=300)``; use as a
    context manager or call :meth:`close`. The worker processes (``spawn``) are started once and
    keep their env, expert (and its built solvers) across :meth:`run` calls; each takes one
    episode at a time. An episode that runs longer than ``task_timeout`` seconds of wall time
    (a solver call of the expert that does not return) has its worker killed and replaced: it
    is lost and reported (``error``), the others go on. ``expert_factory(env)`` builds the
    labeller (default: :class:`tunnelpark_gym.expert.PlannerExpert`); with ``workers > 1`` it
    must be picklable (a module-level function).
    """

    def __init__(
        self,
        workers: int = 1,
        env_kwargs: dict[str, Any] | None = None,
        expert_factory: Callable | None = None,
        task_timeout: float = 300.0,
    ):
        self.workers = _check_int("Collector", "workers", workers, 1)
        self.env_kwargs = dict(env_kwargs or {})
        self.expert_factory = expert_factory
        self.task_timeout = _check_float("Collector", "task_timeout", task_timeout, 0.0, math.inf)
        self._local: _Worker | None = None
        self._procs: list[_Proc] = []
        self._ctx = mp.get_context("spawn")

    def __enter__(self) -> Collector:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for p in self._procs:
            p.stop()
        self._procs = []
        if self._local is not None:
            self._local.env.close()
            self._local = None

    def run(
        self,
        tasks: Sequence[tuple[int, RolloutSettings]],
        learner_path: str | os.PathLike | None = None,
        rng_seed: int = 0,
        progress: bool = True,
        desc: str = "rollouts",
    ) -> list[EpisodeRecord]:
        """The episodes ``tasks`` = [(env seed, settings), ...] with the learner saved at
        ``learner_path`` (None: the expert drives), each episode's draws from a generator
        seeded by ``(rng_seed, env seed)``. Records in the order of ``tasks``; an episode that
        raised, timed out or whose worker died has ``error`` set and no steps."""
        from tqdm import tqdm

        path = None if learner_path is None else str(learner_path)
        if path is not None and not os.path.isfile(path):
            raise FileNotFoundError(f"learner {path!r} does not exist")
        payloads = [(seed, st, _mix(rng_seed, seed), path) for seed, st in tasks]
        out: list[EpisodeRecord | None] = [None] * len(tasks)
        bar = tqdm(total=len(tasks), desc=desc, disable=not progress, file=sys.stderr)
        try:
            if self.workers == 1:
                if self._local is None:
                    self._local = _Worker(self.env_kwargs, self.expert_factory)
                for i, pl in enumerate(payloads):
                    out[i] = self._local.episode(*pl)
                    bar.update()
            else:
                self._run_pool(payloads, out, tasks, bar)
        finally:
            bar.close()
        return [r for r in out if r is not None]

    def _run_pool(self, payloads, out, tasks, bar) -> None:
        from multiprocessing.connection import wait

        todo = list(range(len(payloads)))[::-1]
        pending = len(payloads)
        restarts = 4 * self.workers + len(payloads) // 10
        while len(self._procs) < self.workers:
            self._procs.append(_Proc(self._ctx, self.env_kwargs, self.expert_factory))

        def lose(p: _Proc, why: str) -> None:
            nonlocal pending, restarts
            if p.task is not None:
                seed, st = tasks[p.task]
                out[p.task] = _error_record(seed, st.family, why)
                pending -= 1
                bar.update()
            p.stop(kill=True)
            self._procs.remove(p)
            if restarts > 0 and (todo or pending):
                restarts -= 1
                self._procs.append(_Proc(self._ctx, self.env_kwargs, self.expert_factory))

        def assign(p: _Proc) -> None:
            p.task = None
            if todo:
                p.task = todo.pop()
                p.since = time.perf_counter()
                p.conn.send((p.task, payloads[p.task]))

        for p in self._procs:  # workers kept from an earlier run are ready and idle
            if p.ready and p.task is None:
                assign(p)
        while pending > 0:
            if not self._procs:
                for i in todo:
                    seed, st = tasks[i]
                    out[i] = _error_record(seed, st.family, "no worker could be started")
                break
            conns = {p.conn: p for p in self._procs}
            sentinels = {p.proc.sentinel: p for p in self._procs}
            ready = wait(list(conns) + list(sentinels), timeout=1.0)
            for obj in ready:
                p = conns.get(obj) or sentinels.get(obj)
                if p not in self._procs:
                    continue
                if obj is p.conn:
                    try:
                        idx, res = p.conn.recv()
                    except (EOFError, OSError):
                        lose(p, "worker died")
                        continue
                    if idx == "ready":
                        p.ready = True
                    elif idx == "failed":
                        lose(p, f"worker set-up failed: {res}")
                        continue
                    else:
                        out[idx] = res
                        pending -= 1
                        bar.update()
                    assign(p)
                elif not p.proc.is_alive():
                    lose(p, f"worker died (exit code {p.proc.exitcode})")
            now = time.perf_counter()
            for p in list(self._procs):
                if p.task is not None and now - p.since > self.task_timeout:
                    lose(p, f"timed out after {self.task_timeout:.0f} s (worker killed)")
            if not todo:  # idle workers wait for the next run
                continue


def collect(
    tasks: Sequence[tuple[int, RolloutSettings]],
    learner_path: str | os.PathLike | None = None,
    workers: int = 1,
    env_kwargs: dict[str, Any] | None = None,
    rng_seed: int = 0,
    expert_factory: Callable | None = None,
    progress: bool = True,
    desc: str = "rollouts",
) -> list[EpisodeRecord]:
    """One :meth:`Collector.run` with a collector made for it (see :class:`Collector`)."""
    with Collector(workers, env_kwargs, expert_factory) as c:
        return c.run(tasks, learner_path, rng_seed, progress, desc)


def _mix(a: int, b: int) -> int:
    return int(np.random.SeedSequence([int(a), int(b)]).generate_state(1)[0])


# ============================================================================ CLI options
def add_expert_arguments(
    parser, whose: str, plan_margins: Sequence[float] | None = None, speed_cap: float | None = None
) -> None:
    """``--plan-margins``, ``--speed-cap`` and ``--coarse-margins``: the
    :class:`~tunnelpark_gym.expert.ExpertConfig` fields of ``whose`` expert ("the expert's",
    "the labelling expert's"), with these defaults (None: the option is unset)."""
    parser.add_argument(
        "--plan-margins", type=float, nargs="+", metavar="M",
        default=None if plan_margins is None else list(plan_margins),
        help=f"extra clearance (m) of {whose} first plan, tried in turn until one succeeds "
        "(ExpertConfig.plan_margins; default 0: the paper's tunnels)",
    )  # fmt: skip
    parser.add_argument(
        "--speed-cap", type=float, default=speed_cap, metavar="V",
        help=f"{whose} plans' speed limit in m/s (ExpertConfig.speed_cap; default 0: the car's "
        "v_max)",
    )  # fmt: skip
    parser.add_argument(
        "--coarse-margins", action="store_true",
        help=f"the hybrid A* search of {whose} plan grows the car by the plan margin too "
        "(ExpertConfig.coarse_margins: the plans then keep margins the 5 cm search path cannot)",
    )  # fmt: skip


def add_fit_arguments(parser) -> None:
    """The options of the supervised fit (:class:`BCConfig` less epochs and seed) and of the
    network (:class:`PolicySpec`), shared by ``train_bc`` and ``train_dagger``."""
    d, s = BCConfig(), PolicySpec()
    parser.add_argument("--batch-size", type=int, default=d.batch_size)
    parser.add_argument("--lr", type=float, default=d.lr)
    parser.add_argument("--weight-decay", type=float, default=d.weight_decay)
    parser.add_argument("--val-fraction", type=float, default=d.val_fraction)
    parser.add_argument("--loss", choices=("nll", "mse"), default=d.loss)
    parser.add_argument("--net-arch", type=int, nargs="+", default=list(s.net_arch))
    parser.add_argument("--activation", choices=("relu", "tanh"), default=s.activation)
    parser.add_argument("--log-std-init", type=float, default=s.log_std_init)
    parser.add_argument(
        "--goal-zoom", type=float, default=s.goal_zoom, metavar="M",
        help="> 0: the network also reads tanh(goal offset / M metres), a magnified view of the "
        "last metre (tunnelpark_gym.features.GoalZoom); with train_dagger --init-model of a "
        "model without it, the model is widened with zero weights on the new inputs (0: off)",
    )  # fmt: skip
    parser.add_argument(
        "--no-mirror", action="store_true",
        help="do not add the left-right mirror image of every training state",
    )  # fmt: skip
    parser.add_argument(
        "--threads", type=int, default=0, help="torch threads for training (0: torch's default)"
    )


def fit_settings(args, **bc_fields) -> tuple[BCConfig, PolicySpec]:
    """``(BCConfig, PolicySpec)`` from the options of :func:`add_fit_arguments`; ``bc_fields``
    adds the rest (e.g. ``epochs``, ``seed``). Raises ValueError naming a bad value."""
    config = BCConfig(
        batch_size=args.batch_size,
        lr=args.lr,
        weight_decay=args.weight_decay,
        val_fraction=args.val_fraction,
        loss=args.loss,
        mirror=not args.no_mirror,
        **bc_fields,
    )
    spec = PolicySpec(tuple(args.net_arch), args.activation, args.log_std_init, args.goal_zoom)
    return config, spec
