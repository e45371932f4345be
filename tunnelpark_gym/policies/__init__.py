"""Learned TunnelPark policies shipped with the package (trained from the planner expert).

``bc.zip`` (behaviour cloning), ``dagger.zip`` (DAgger), ``rl.zip`` (PPO from scratch) and
``generalist.zip`` (DAgger over all five generated families) are vanilla stable-baselines3
``PPO`` models of ``TunnelPark-v0`` (flat observations, normalised actions; the observation
standardisation is folded into their first layers), so ``PPO.load(path)`` gives them back.
``generalist_shield.zip`` is ``generalist.zip`` with the lidar shield inside its policy class
(:mod:`tunnelpark_gym.learning.shielded_policy`): the same weights, and ``PPO.load(path).predict``
brakes for what the lidar sees when given SB3's ``state`` and ``episode_start``. ``rl_ft.zip``
is the generalist fine-tuned by PPO on parallel and perpendicular, with the same shield inside.
Each has a JSON file beside it with the command and seed that produced it and its measured
figures; ``README.md`` in this folder sums them up.

    >>> from tunnelpark_gym.policies import load_shipped
    >>> model = load_shipped("dagger")          # doctest: +SKIP
    >>> action, _ = model.predict(obs, deterministic=True)  # doctest: +SKIP

Nothing here imports torch or stable-baselines3 until :func:`load_shipped` is called.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

__all__ = ["SHIPPED", "shipped_path", "shipped_info", "load_shipped"]

#: names of the shipped checkpoints
SHIPPED = ("bc", "dagger", "rl", "rl_ft", "generalist", "generalist_shield")


def _check(name: str) -> str:
    if name not in SHIPPED:
        raise ValueError(f"unknown shipped policy {name!r}; choose one of {SHIPPED}")
    return name


def shipped_path(name: str) -> Path:
    """The file of shipped policy ``name`` (one of :data:`SHIPPED`)."""
    path = Path(str(resources.files(__name__) / f"{_check(name)}.zip"))
    if not path.is_file():
        raise FileNotFoundError(
            f"the shipped policy {name!r} is missing ({path}); reinstall the package or train "
            "one with experiments.train_bc / experiments.train_dagger"
        )
    return path


def shipped_info(name: str) -> dict[str, Any]:
    """The JSON record of shipped policy ``name``: command, seed, data, measured figures."""
    path = shipped_path(name).with_suffix(".json")
    return json.loads(path.read_text())


def load_shipped(name: str, device: str = "cpu"):
    """``stable_baselines3.PPO.load`` of shipped policy ``name`` (``dagger.zip`` names its
    features extractor by the deprecated path ``tunnelpark_gym.features``; loading it here does
    not warn)."""
    from stable_baselines3 import PPO

    from tunnelpark_gym.learning.model import quiet_alias_warnings

    with quiet_alias_warnings():
        return PPO.load(shipped_path(name), device=device)
