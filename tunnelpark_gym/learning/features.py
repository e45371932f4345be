"""A features extractor for SB3 policies on ``TunnelPark-v0``: the observation plus a magnified
view of the goal offset.

The env observes the goal in the car's frame divided by 20 m (``obs[2:4]``, see
:data:`tunnelpark_gym.env.OBS_DISTANCE_SCALE`), so that the whole car park fits in a few units.
Near the goal that makes the offsets a parking policy has to act on tiny: a car 0.3 m to the
side of the bay's centre line (outside the 0.25 m success tolerance, so it must manoeuvre) and
one 0.05 m to the side (parked) differ by 0.0125 in the observation, and a network fitted by
regression on such inputs learns "stand still" for both (``docs/notes/learning.md``).
:class:`GoalZoom` appends ``tanh(offset / zoom)`` for both components
(``zoom`` in metres, e.g. 0.5: 0.3 m reads 0.54, 0.05 m reads 0.1, 2 m and more about 1).

The extractor holds an affine map of its input (``in_mean``, ``in_std`` for the two goal
components, buffers saved with the model): trained on standardised observations it first maps
them back to the env's units; once the standardisation is folded into the first linear layers
(:func:`tunnelpark_gym.learning.model.fold_normalizer`) the map is the identity and the saved model acts
on raw observations. SB3 stores the class by its import path, so a saved model loads wherever
``tunnelpark_gym`` is installed (the shipped ``dagger.zip`` names the old path
``tunnelpark_gym.features``, a deprecated alias of this module). Importing this module imports
torch and stable-baselines3: :mod:`tunnelpark_gym.learning` imports it only on first use.
"""

from __future__ import annotations

import gymnasium as gym
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from tunnelpark_gym.env import OBS_DISTANCE_SCALE

__all__ = ["GoalZoom", "GOAL_INDEX"]

GOAL_INDEX = (2, 3)  # the goal's offset in the car frame, metres / OBS_DISTANCE_SCALE


class GoalZoom(BaseFeaturesExtractor):
    """``[obs, tanh(goal_m / zoom)]`` with ``goal_m`` the goal offset in the car frame in metres
    (module doc); ``zoom`` in metres, positive."""

    def __init__(self, observation_space: gym.spaces.Box, zoom: float = 0.5):
        shape = getattr(observation_space, "shape", None)
        if shape is None or len(shape) != 1 or shape[0] <= max(GOAL_INDEX):
            raise ValueError(f"GoalZoom needs a flat TunnelPark observation space, got {shape!r}")
        if not (isinstance(zoom, (int, float)) and 0.0 < float(zoom) < float("inf")):
            raise ValueError(f"GoalZoom.zoom must be a positive number of metres, got {zoom!r}")
        super().__init__(observation_space, features_dim=int(shape[0]) + len(GOAL_INDEX))
        self.zoom = float(zoom)
        self.gain = OBS_DISTANCE_SCALE / self.zoom
        self.register_buffer("in_mean", torch.zeros(len(GOAL_INDEX)))
        self.register_buffer("in_std", torch.ones(len(GOAL_INDEX)))

    def set_input_map(self, mean, std) -> None:
        """The affine map from the extractor's input to the env's units for the goal components
        (``raw = x * std + mean``); ``(0, 1)`` for raw observations."""
        with torch.no_grad():
            self.in_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
            self.in_std.copy_(torch.as_tensor(std, dtype=torch.float32))

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        x = observations.float().flatten(1)
        goal = x[:, list(GOAL_INDEX)] * self.in_std + self.in_mean
        return torch.cat([x, torch.tanh(goal * self.gain)], dim=1)
