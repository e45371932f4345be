"""Demonstration data: labelled states as arrays, their seeds, mirroring, and reading datasets.

* :class:`Demonstrations`: (observation, expert action, episode id) arrays, split by episode,
  saved as ``.npz``; :func:`load_minari` reads a Minari dataset (written by
  :func:`tunnelpark_gym.learning.demos.generate`) into one; :func:`load_datasets` joins Minari
  folders and ``.npz`` files.
* :func:`with_mirror`: the left-right mirror image of every labelled state (the task is
  symmetric).
* :func:`data_seeds`: env seeds of data episodes (>= :data:`DATA_SEED_BASE`); evaluation and
  report seeds below that are never used for data.

Units: observations and actions are the env's normalised ones (see
:class:`tunnelpark_gym.env.TunnelParkEnv`).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planners.validation import check_number

__all__ = [
    "ENV_ID",
    "DATA_SEED_BASE",
    "data_seeds",
    "mix_seed",
    "Demonstrations",
    "mirror_observations",
    "mirror_actions",
    "with_mirror",
    "load_minari",
    "load_datasets",
]

ENV_ID = "tunnelpark_gym:TunnelPark-v0"
#: env seeds of data episodes start here; evaluation seeds below it are held out
DATA_SEED_BASE = 1_000_000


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


def train_env_seed(seed: int) -> int:
    """The first env seed of RL run ``seed``'s training cars (car i: this + i, its later
    episodes from that generator): ``DATA_SEED_BASE * (1 + seed) + 500_000``, so no training
    scene is drawn from an evaluation seed (below ``DATA_SEED_BASE``) nor from the run's
    validation seeds (stage 980+ of :func:`data_seeds`) for fewer than 480,000 cars."""
    if seed < 0:
        raise ValueError(f"train_env_seed needs seed >= 0, got {seed}")
    return DATA_SEED_BASE * (1 + int(seed)) + 500_000


def mix_seed(a: int, b: int) -> int:
    """One 32-bit seed from two (``np.random.SeedSequence([a, b])``)."""
    return int(np.random.SeedSequence([int(a), int(b)]).generate_state(1)[0])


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
        check_number("split", "val_fraction", val_fraction, 0.0, 0.9)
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
        check_number("split", "val_fraction", val_fraction, 0.0, 0.9)
        ids = self.episode_ids
        val = [
            int(e)
            for e in ids.tolist()
            if mix_seed(key, self.seeds.get(int(e), -1 - int(e)) % 2**62) / 2**32 < val_fraction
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


def load_datasets(paths, success_only: bool = True) -> tuple[Demonstrations, list[dict]]:
    """All ``paths`` (Minari folders or ``.npz`` files) joined, with one summary per path."""
    demos: Demonstrations | None = None
    summaries = []
    for p in paths:
        path = Path(p)
        if path.suffix == ".npz":
            if not path.is_file():
                raise FileNotFoundError(f"dataset {str(path)!r} does not exist")
            d = Demonstrations.load(path)
            summary = {"path": str(path), "kind": "npz", "kept": d.n_episodes, "steps": len(d)}
        else:
            d, summary = load_minari(path, success_only=success_only)
            summary = {"path": str(path), "kind": "minari", **summary}
        summaries.append(summary)
        demos = d if demos is None else demos.concat(d)
    if demos is None:
        raise ValueError("no dataset given")
    return demos, summaries
