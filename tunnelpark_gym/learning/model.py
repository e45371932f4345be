"""The learner's network: an SB3 ``PPO`` with a plain ``MlpPolicy``, its observation
standardisation, and saving / loading it.

* :class:`PolicySpec` and :func:`make_ppo`: the learner, an SB3 ``PPO`` whose
  ``ActorCriticPolicy`` is a plain ``MlpPolicy`` (Gaussian actions, state-independent std),
  optionally reading :class:`~tunnelpark_gym.learning.features.GoalZoom`'s features.
* :class:`ObsNormalizer`: per-feature standardisation learned from the demonstrations. The
  learner is trained on standardised observations; :func:`export_ppo` folds the standardisation
  into the first linear layers (``W' = W / std``, ``b' = b - W' mean``), so that the saved
  model is a vanilla ``PPO`` zip that ``PPO.load`` gives back and that acts on raw env
  observations; :func:`load_for_training` takes it out again to train further.

torch and stable-baselines3 are imported inside the functions that use them.
"""

from __future__ import annotations

import contextlib
import copy
import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from planners.validation import check_choice, check_number

__all__ = [
    "ObsNormalizer",
    "PolicySpec",
    "make_ppo",
    "export_ppo",
    "fold_normalizer",
    "unfold_normalizer",
    "attach_normalizer",
    "widen_for_goal_zoom",
    "load_ppo",
    "load_for_training",
    "quiet_alias_warnings",
]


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
    ``tanh(goal offset / goal_zoom)``, :class:`~tunnelpark_gym.learning.features.GoalZoom`; 0: the
    observation only), ``lidar_conv`` (channels of circular convolutions over the lidar ring,
    ``lidar_kernel`` rays wide, :class:`~tunnelpark_gym.learning.features.RingLidar`; empty: the
    rays are flat inputs of the MLP)."""

    net_arch: tuple[int, ...] = (256, 256)
    activation: str = "relu"
    log_std_init: float = -1.0
    goal_zoom: float = 0.0
    lidar_conv: tuple[int, ...] = ()
    lidar_kernel: int = 5

    def __post_init__(self) -> None:
        arch = tuple(self.net_arch)
        if not arch or not all(
            isinstance(h, (int, np.integer)) and not isinstance(h, bool) and 1 <= h <= 4096
            for h in arch
        ):
            raise ValueError(f"PolicySpec.net_arch must be 1..4096 units per layer, got {arch!r}")
        object.__setattr__(self, "net_arch", tuple(int(h) for h in arch))
        check_choice("PolicySpec", "activation", self.activation, _ACTIVATIONS)
        check_number("PolicySpec", "log_std_init", self.log_std_init, -20.0, 5.0, lo_open=True)
        if self.goal_zoom != 0:
            check_number("PolicySpec", "goal_zoom", self.goal_zoom, 0.0, 100.0, lo_open=True)
        conv = tuple(self.lidar_conv)
        if not all(isinstance(c, (int, np.integer)) and not isinstance(c, bool) and 1 <= c <= 256
                   for c in conv):  # fmt: skip
            raise ValueError(f"PolicySpec.lidar_conv must be 1..256 channels each, got {conv!r}")
        object.__setattr__(self, "lidar_conv", tuple(int(c) for c in conv))
        k = self.lidar_kernel
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k % 2 != 1 or not 1 <= k <= 15:
            raise ValueError(f"PolicySpec.lidar_kernel must be an odd number in 1..15, got {k!r}")
        object.__setattr__(self, "lidar_kernel", int(k))

    def policy_kwargs(self) -> dict[str, Any]:
        import torch

        act = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[self.activation]
        arch = list(self.net_arch)
        kwargs = {
            "net_arch": {"pi": arch, "vf": list(arch)},
            "activation_fn": act,
            "log_std_init": float(self.log_std_init),
        }
        if self.lidar_conv:
            from .features import RingLidar

            kwargs["features_extractor_class"] = RingLidar
            kwargs["features_extractor_kwargs"] = {
                "channels": self.lidar_conv,
                "kernel": self.lidar_kernel,
                "zoom": float(self.goal_zoom),
            }
        elif self.goal_zoom:
            from .features import GoalZoom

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


def _reads_raw_inside(policy) -> bool:
    """Whether ``policy``'s extractor maps its whole input back to raw units itself."""
    from .features import RingLidar

    return isinstance(policy.features_extractor, RingLidar)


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
    Only extractors with an input map (``input_index``: the observation entries it maps back to
    the env's units; :class:`~tunnelpark_gym.learning.features.GoalZoom`,
    :class:`~tunnelpark_gym.learning.features.RingLidar`) need to know; others are left alone."""
    ext = policy.features_extractor
    index = getattr(ext, "input_index", None)
    if index is None:
        return
    if normalizer is None:
        ext.set_input_map(np.zeros(len(index)), np.ones(len(index)))
    else:
        ext.set_input_map(normalizer.mean[index], normalizer.std[index])


def fold_normalizer(policy, normalizer: ObsNormalizer) -> None:
    """Make ``policy`` act on raw observations as it did on ``normalizer``'s output (in place).
    A :class:`~tunnelpark_gym.learning.features.RingLidar` policy reads raw units inside its
    extractor, so only the extractor's input map changes."""
    import torch

    if _reads_raw_inside(policy):
        attach_normalizer(policy, None)
        return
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

    if _reads_raw_inside(policy):
        attach_normalizer(policy, normalizer)
        return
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
        with quiet_alias_warnings():
            return PPO.load(p, device=device)
    except Exception as exc:
        raise ValueError(f"cannot load {str(p)!r} as an SB3 PPO model: {exc}") from exc


@contextlib.contextmanager
def quiet_alias_warnings():
    """A context in which loading a checkpoint that names a deprecated alias module (the
    shipped ``dagger.zip`` names ``tunnelpark_gym.features.GoalZoom``) does not warn."""
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message=r"tunnelpark_gym\.features is deprecated", category=DeprecationWarning
        )
        yield
