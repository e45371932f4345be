"""The policy interface that the episode runner drives, and loading policies by name or path:
the planner expert (clean or with DART noise), a random policy and stable-baselines3 models.

:func:`load_policy` turns a name or a path into a :class:`Policy`:

==================  ==========================================================================
spec                policy
==================  ==========================================================================
``planner``         :class:`tunnelpark_gym.expert.PlannerExpert` (the reference row)
``random``          uniform actions in [-1, 1]^2 from ``np.random.default_rng(seed)`` per episode
``bc``, ``dagger``  the checkpoints shipped in :mod:`tunnelpark_gym.policies`
                    (:func:`tunnelpark_gym.policies.shipped_path`); missing ones raise
                    :class:`PolicyUnavailable`
``SPEC+shield``     the policy ``SPEC`` behind :class:`tunnelpark_gym.learning.shield.LidarShield`
                    (brakes where the lidar says the next action would hit)
``PATH.zip``        a stable-baselines3 model: an algorithm archive (``model.save``: PPO, A2C,
                    SAC, TD3, DDPG, DQN; the algorithm is read from the archive's ``data``) or
                    a bare policy (``model.policy.save``); ``PATH.json`` beside it may give
                    ``"algo"``, ``"policy_class"`` (``module:Class``) and ``"env_kwargs"``
==================  ==========================================================================

More names: :func:`register_policy`. The env a policy runs in follows from it: Dict
observation spaces get ``TunnelParkGoal-v0``, Box ones ``TunnelPark-v0``, with the model's
``env_kwargs`` (from its JSON) merged into the evaluation's. Caller mistakes (unknown name,
missing file, a file that is not a model) raise ``ValueError`` naming them.

Nothing here imports torch or stable-baselines3 until a model is loaded.
"""

from __future__ import annotations

import json
import math
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .model import quiet_alias_warnings

__all__ = [
    "Policy",
    "ExpertPolicy",
    "NoisyExpertPolicy",
    "NOISE_STREAM",
    "RandomPolicy",
    "SB3Policy",
    "PolicyUnavailable",
    "load_policy",
    "register_policy",
    "policy_names",
    "detect_sb3_algorithm",
    "load_sb3",
    "ENV_FLAT",
    "ENV_GOAL",
]

ENV_FLAT = "TunnelPark-v0"
ENV_GOAL = "TunnelParkGoal-v0"
#: second entry of the DART noise generator's seed (the first is the episode's env seed)
NOISE_STREAM = 0xDA27


class PolicyUnavailable(ValueError):
    """A named policy whose checkpoint is not there (e.g. a shipped one not trained yet)."""


@dataclass
class Policy:
    """What :func:`tunnelpark_gym.learning.rollout.run_episode` drives.

    ``name`` labels the rows; ``env_id`` / ``env_kwargs`` say which env it acts in.
    ``bind(env)`` is called before each episode with the env it will act in, ``reset(seed)``
    after the env's reset, ``act(obs)`` returns a float32 action in [-1, 1]^2,
    ``step_info()`` the numbers of the last decision (the expert's info; {} otherwise),
    ``gave_up()`` whether the policy cannot go on (the expert after a failed first plan),
    ``dataset_info(info)`` the numeric per-step infos a demonstration dataset keeps.
    """

    name: str
    env_id: str = ENV_FLAT
    env_kwargs: dict[str, Any] = field(default_factory=dict)

    def bind(self, env) -> None:
        pass

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, obs) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def step_info(self) -> dict[str, Any]:
        return {}

    def gave_up(self) -> bool:
        return False

    def dataset_info(self, info: dict[str, Any] | None) -> dict[str, Any]:
        return {}


class ExpertPolicy(Policy):
    """The planner expert (:class:`tunnelpark_gym.expert.PlannerExpert`) as a :class:`Policy`.

    ``config``: an :class:`tunnelpark_gym.expert.ExpertConfig` (None: defaults). The solvers
    are built once per process (``PlannerExpert.prepare``) before the first episode.
    """

    _prepared: set = set()

    def __init__(self, name: str = "planner", config=None):
        super().__init__(name=name)
        self.config = config
        self._expert = None
        self._env = None

    def bind(self, env) -> None:
        from tunnelpark_gym.expert import ExpertConfig, PlannerExpert

        if self._env is not env:
            cfg = self.config if self.config is not None else ExpertConfig()
            key = id(cfg) if self.config is not None else "default"
            if key not in ExpertPolicy._prepared:
                PlannerExpert.prepare(cfg)
                ExpertPolicy._prepared.add(key)
            self._expert = PlannerExpert(env, cfg)
            self._env = env

    def reset(self, seed: int | None = None) -> None:
        self._expert.reset()

    @property
    def expert(self):
        """The bound :class:`tunnelpark_gym.expert.PlannerExpert` (None before ``bind``)."""
        return self._expert

    def act(self, obs) -> np.ndarray:
        action, _ = self._expert.predict(obs, episode_start=None, deterministic=True)
        return action

    def step_info(self) -> dict[str, Any]:
        return self._expert.info

    def gave_up(self) -> bool:
        return bool(self._expert.info.get("expert_failed", False))

    def dataset_info(self, info: dict[str, Any] | None) -> dict[str, Any]:
        from tunnelpark_gym.expert import DECISIONS

        info = info or {}
        decision = info.get("decision")
        return {
            "planned_tf": float(info.get("planned_tf", math.nan)),
            "plan_status": int(info.get("plan_status_code", -1)),
            "plan_time": float(info.get("plan_time", math.nan)),
            "expert_decision": DECISIONS.index(decision) if decision in DECISIONS else -1,
            "expert_tracking_error": float(info.get("tracking_error", math.nan)),
            "expert_replans": int(info.get("n_replans", 0)),
            "expert_decision_time": float(info.get("decision_time", math.nan)),
        }


class NoisyExpertPolicy(ExpertPolicy):
    """The planner expert whose executed action carries Gaussian noise (DART).

    ``act(obs)`` returns ``clip(expert action + N(0, noise^2 I), -1, 1)`` (normalised action
    units); the clean expert action of that decision is kept in :attr:`label` and written to
    the dataset's infos as ``expert_action``. ``noise = 0`` gives the expert itself (and
    ``expert_action`` equal to the executed action). ``reset(seed)`` reseeds the noise from the
    episode's seed (:data:`NOISE_STREAM`).
    """

    def __init__(self, noise: float, name: str = "planner", config=None):
        noise = float(noise)
        if not (np.isfinite(noise) and 0.0 <= noise <= 2.0):
            raise ValueError(f"noise must be a number in [0, 2], got {noise!r}")
        super().__init__(name=name, config=config)
        self.noise = noise
        self.label = np.zeros(2, np.float32)
        self._rng = np.random.default_rng([0, NOISE_STREAM])

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._rng = np.random.default_rng([int(seed or 0), NOISE_STREAM])
        self.label = np.zeros(2, np.float32)

    def act(self, obs) -> np.ndarray:
        clean = np.asarray(super().act(obs), np.float32).reshape(-1)
        self.label = clean.copy()
        if self.noise == 0.0:
            return clean
        noisy = clean + self._rng.normal(0.0, self.noise, clean.shape)
        return np.clip(noisy, -1.0, 1.0).astype(np.float32)

    def dataset_info(self, info):
        row = super().dataset_info(info)
        row["expert_action"] = self.label.astype(np.float64).copy()
        return row


class RandomPolicy(Policy):
    """Uniform actions in [-1, 1]^2, drawn from ``np.random.default_rng(seed)`` of each episode."""

    def __init__(self, name: str = "random"):
        super().__init__(name=name)
        self._rng = np.random.default_rng(0)

    def reset(self, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(seed)

    def act(self, obs) -> np.ndarray:
        return self._rng.uniform(-1.0, 1.0, 2).astype(np.float32)


class SB3Policy(Policy):
    """A stable-baselines3 model or bare policy: anything with ``predict(obs, deterministic)``."""

    def __init__(self, name: str, model, env_id: str, env_kwargs: dict | None = None):
        super().__init__(name=name, env_id=env_id, env_kwargs=dict(env_kwargs or {}))
        self.model = model
        self._space = getattr(model, "observation_space", None)
        self._state, self._start = None, True  # SB3's recurrent state and episode_start

    def bind(self, env) -> None:
        want = self._space
        if want is not None and getattr(want, "shape", None) is not None:
            have = env.observation_space
            if getattr(have, "shape", None) != want.shape:
                raise ValueError(
                    f"policy {self.name!r} expects observations of shape {want.shape}, the env "
                    f"gives {have.shape}; give the model's env_kwargs in {self.name}.json"
                )

    def reset(self, seed: int | None = None) -> None:
        self._state, self._start = None, True

    def act(self, obs) -> np.ndarray:
        # state and episode_start as SB3's evaluate_policy passes them: a recurrent or a
        # shielded policy (tunnelpark_gym.learning.shielded_policy) carries its memory in state
        action, self._state = self.model.predict(
            obs, state=self._state, episode_start=np.array([self._start]), deterministic=True
        )
        self._start = False
        return np.clip(np.asarray(action, np.float32).reshape(2), -1.0, 1.0)


# ------------------------------------------------------------------------------ loading
_REGISTRY: dict[str, Callable[[str], Policy]] = {}


def register_policy(name: str, factory: Callable[[str], Policy]) -> None:
    """Make ``load_policy(name)`` return ``factory(name)`` (a name may not shadow a file)."""
    if not name or "/" in name or name.endswith(".zip"):
        raise ValueError(f"policy names are plain words, got {name!r}")
    _REGISTRY[name] = factory


def policy_names() -> tuple[str, ...]:
    """The registered names (``planner``, ``random``, ``bc``, ``dagger``, ...)."""
    return tuple(_REGISTRY)


def _shipped(name: str) -> Policy:
    from tunnelpark_gym.policies import shipped_path

    try:
        path = shipped_path(name)
    except FileNotFoundError as exc:
        raise PolicyUnavailable(str(exc)) from None
    return load_sb3(path, name=name)


register_policy("planner", lambda name: ExpertPolicy(name))
register_policy("expert", lambda name: ExpertPolicy(name))
register_policy("random", lambda name: RandomPolicy(name))
register_policy("bc", _shipped)
register_policy("dagger", _shipped)
register_policy("rl", _shipped)
register_policy("rl_ft", _shipped)
register_policy("generalist", _shipped)
register_policy("generalist_shield", _shipped)


def load_policy(spec: str) -> Policy:
    """The :class:`Policy` of a name or a model path (see the module docstring)."""
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"a policy is a name or a path, got {spec!r}")
    if spec in _REGISTRY:
        return _REGISTRY[spec](spec)
    if spec.endswith("+shield") and len(spec) > len("+shield"):
        from .shield import ShieldedPolicy

        inner = load_policy(spec[: -len("+shield")])
        if isinstance(inner, ExpertPolicy):
            raise ValueError(f"{spec!r}: the shield is for learned policies, not the planner")
        return ShieldedPolicy(name=spec, inner=inner)
    path = Path(spec)
    if not path.exists() and path.suffix != ".zip" and Path(spec + ".zip").exists():
        path = Path(spec + ".zip")
    if not path.exists():
        raise ValueError(
            f"unknown policy {spec!r}: not one of {sorted(_REGISTRY)} and no such file"
        )
    return load_sb3(path)


_ALGOS = ("PPO", "A2C", "SAC", "TD3", "DDPG", "DQN")


def detect_sb3_algorithm(path: str | Path) -> str | None:
    """The SB3 algorithm of a model archive (``model.save``), from its ``data`` entry, or None
    for a bare policy file (``policy.save``). Raises ``ValueError`` for a file that is neither."""
    path = Path(path)
    if not zipfile.is_zipfile(path):
        raise ValueError(f"policy file {str(path)!r} is not a stable-baselines3 model (not a zip)")
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            if "data" not in names:
                if any(n.endswith("data.pkl") for n in names):
                    return None  # torch.save of a bare policy
                raise ValueError(f"policy file {str(path)!r} is a zip without SB3's 'data' entry")
            data = json.loads(zf.read("data").decode("utf-8"))
    except (zipfile.BadZipFile, json.JSONDecodeError, UnicodeDecodeError, OSError) as exc:
        raise ValueError(f"policy file {str(path)!r} is corrupt: {exc}") from None
    module = str((data.get("policy_class") or {}).get("__module__", ""))
    if ".sac." in module:
        return "SAC"
    if ".td3." in module:
        return "DDPG" if data.get("policy_delay") == 1 and "target_noise_clip" in data else "TD3"
    if ".dqn." in module:
        return "DQN"
    if "clip_range" in data:
        return "PPO"
    if "normalize_advantage" in data or "rms_prop_eps" in data:
        return "A2C"
    raise ValueError(f"cannot tell the SB3 algorithm of {str(path)!r} (policy module {module!r})")


def _sidecar(path: Path) -> dict[str, Any]:
    side = path.with_suffix(".json")
    if not side.is_file():
        return {}
    try:
        meta = json.loads(side.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"model metadata {str(side)!r} is not valid JSON: {exc}") from None
    if not isinstance(meta, dict):
        raise ValueError(f"model metadata {str(side)!r} must be a JSON object")
    return meta


def _import(spec: str):
    import importlib

    module, _, attr = spec.partition(":")
    if not attr:
        raise ValueError(f"policy_class must be 'module:Class', got {spec!r}")
    return getattr(importlib.import_module(module), attr)


def load_sb3(path: str | Path, name: str | None = None, device: str = "cpu") -> SB3Policy:
    """Load a stable-baselines3 model archive or bare policy (see the module docstring)."""
    path = Path(path)
    meta = _sidecar(path)
    name = name or path.stem
    algo = meta.get("algo")
    if algo is None:
        algo = detect_sb3_algorithm(path)
    else:
        detect_sb3_algorithm(path)  # still refuses files that are not models
    try:
        if algo is not None:
            import stable_baselines3 as sb3

            if algo not in _ALGOS:
                raise ValueError(f"model {str(path)!r}: unknown algorithm {algo!r}")
            with quiet_alias_warnings():
                model = getattr(sb3, algo).load(path, device=device)
        else:
            with quiet_alias_warnings():
                model = _load_bare_policy(path, meta, device)
    except ValueError:
        raise
    except Exception as exc:  # torch / SB3 errors of a damaged file
        raise ValueError(f"cannot load model {str(path)!r}: {type(exc).__name__}: {exc}") from None
    from gymnasium import spaces

    env_id = ENV_GOAL if isinstance(model.observation_space, spaces.Dict) else ENV_FLAT
    env_kwargs = meta.get("env_kwargs") or {}
    if not isinstance(env_kwargs, dict):
        raise ValueError(f"model metadata of {str(path)!r}: env_kwargs must be an object")
    return SB3Policy(name, model, meta.get("env_id", env_id), env_kwargs)


def _load_bare_policy(path: Path, meta: dict, device: str):
    if "policy_class" in meta:
        return _import(str(meta["policy_class"])).load(path, device=device)
    from stable_baselines3.common.policies import ActorCriticPolicy, MultiInputActorCriticPolicy
    from stable_baselines3.sac.policies import MultiInputPolicy as SACMulti
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import MultiInputPolicy as TD3Multi
    from stable_baselines3.td3.policies import TD3Policy

    errors = []
    for cls in (
        ActorCriticPolicy,
        MultiInputActorCriticPolicy,
        SACPolicy,
        SACMulti,
        TD3Policy,
        TD3Multi,
    ):
        try:
            return cls.load(path, device=device)
        except Exception as exc:  # the wrong class: try the next
            errors.append(f"{cls.__name__}: {type(exc).__name__}")
    raise ValueError(f"cannot load {str(path)!r} as an SB3 policy ({'; '.join(errors)})")
