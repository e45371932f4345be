"""Features extractors for SB3 policies on ``TunnelPark-v0``: the observation plus a magnified
view of the goal offset (:class:`GoalZoom`), and the lidar read as a ring (:class:`RingLidar`).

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

__all__ = ["GoalZoom", "RingLidar", "GOAL_INDEX", "STATE_WIDTH"]

GOAL_INDEX = (2, 3)  # the goal's offset in the car frame, metres / OBS_DISTANCE_SCALE
STATE_WIDTH = 6  # obs[:6]: speed, steering, goal offset, goal heading; obs[6:]: the lidar rays


def _add_input_map(module: torch.nn.Module, width: int) -> None:
    """The buffers ``in_mean`` (zeros) and ``in_std`` (ones) of ``width`` features, saved with
    the model: the affine map ``raw = x * in_std + in_mean`` of an extractor's input."""
    module.register_buffer("in_mean", torch.zeros(width))
    module.register_buffer("in_std", torch.ones(width))


def _set_input_map(module: torch.nn.Module, mean, std) -> None:
    with torch.no_grad():
        module.in_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        module.in_std.copy_(torch.as_tensor(std, dtype=torch.float32))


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
        _add_input_map(self, len(GOAL_INDEX))

    @property
    def input_index(self) -> list[int]:
        """The observation entries :meth:`set_input_map` maps: the goal offset."""
        return list(GOAL_INDEX)

    def set_input_map(self, mean, std) -> None:
        """The affine map from the extractor's input to the env's units for the goal components
        (``raw = x * std + mean``); ``(0, 1)`` for raw observations."""
        _set_input_map(self, mean, std)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        x = observations.float().flatten(1)
        goal = x[:, list(GOAL_INDEX)] * self.in_std + self.in_mean
        return torch.cat([x, torch.tanh(goal * self.gain)], dim=1)


class RingLidar(BaseFeaturesExtractor):
    """``[state, tanh(goal_m / zoom), conv(lidar)]``: the rays (``obs[6:]``, ray k at body angle
    ``-pi + 2 pi k / n``) read by circular 1-D convolutions, so that one filter sees an obstacle
    the same way at every bearing and the ring has no seam behind the car.

    ``channels`` (e.g. ``(16, 32, 32)``): the first convolution keeps the ray count, each later
    one halves it (stride 2); ``kernel`` rays wide (odd), ReLU after each. The state (``obs[:6]``)
    and, with ``zoom > 0`` m, :class:`GoalZoom`'s magnified goal offset are passed beside the
    flattened maps. The extractor reads raw observations: ``in_mean`` / ``in_std`` (buffers
    saved with the model) map its input back to the env's units, the normaliser's statistics
    while it is trained on standardised observations and ``(0, 1)`` once exported
    (:func:`tunnelpark_gym.learning.model.fold_normalizer` sets them, and leaves the linear layers
    alone: the convolutions must see rays in their own units, 0 touching to 1 free)."""

    def __init__(
        self,
        observation_space: gym.spaces.Box,
        channels: tuple[int, ...] = (16, 32, 32),
        kernel: int = 5,
        zoom: float = 0.5,
    ):
        shape = getattr(observation_space, "shape", None)
        if shape is None or len(shape) != 1 or shape[0] < STATE_WIDTH + 8:
            raise ValueError(
                f"RingLidar needs a flat TunnelPark observation with at least 8 lidar rays, "
                f"got shape {shape!r}"
            )
        chans = tuple(channels)
        if not chans or not all(isinstance(c, int) and 1 <= c <= 256 for c in chans):
            raise ValueError(f"RingLidar.channels must be 1..256 each, got {channels!r}")
        if not (isinstance(kernel, int) and kernel % 2 == 1 and 1 <= kernel <= 15):
            raise ValueError(f"RingLidar.kernel must be an odd number of rays in 1..15, got {kernel!r}")
        if not (isinstance(zoom, (int, float)) and 0.0 <= float(zoom) < float("inf")):
            raise ValueError(f"RingLidar.zoom must be >= 0 metres (0: off), got {zoom!r}")
        n = int(shape[0])
        rays = n - STATE_WIDTH
        layers, width, length = [], 1, rays
        for i, c in enumerate(chans):
            stride = 1 if i == 0 else 2
            layers += [
                torch.nn.Conv1d(width, c, kernel, stride=stride, padding=kernel // 2,
                                padding_mode="circular"),
                torch.nn.ReLU(),
            ]  # fmt: skip
            width = c
            length = (length + 2 * (kernel // 2) - kernel) // stride + 1
        n_zoom = len(GOAL_INDEX) if zoom else 0
        super().__init__(observation_space, features_dim=STATE_WIDTH + n_zoom + width * length)
        self.conv = torch.nn.Sequential(*layers)
        self.zoom = float(zoom)
        self.gain = OBS_DISTANCE_SCALE / self.zoom if zoom else 0.0
        _add_input_map(self, n)

    @property
    def input_index(self) -> list[int]:
        """The observation entries :meth:`set_input_map` maps: all of them."""
        return list(range(self.in_mean.shape[0]))

    def set_input_map(self, mean, std) -> None:
        """The affine map from the extractor's input to the env's units, every feature
        (``raw = x * std + mean``); ``(0, 1)`` for raw observations."""
        _set_input_map(self, mean, std)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        raw = observations.float().flatten(1) * self.in_std + self.in_mean
        state = raw[:, :STATE_WIDTH]
        rays = raw[:, None, STATE_WIDTH:] * 2.0 - 1.0  # free -> 1, touching -> -1
        parts = [state]
        if self.zoom:
            parts.append(torch.tanh(raw[:, list(GOAL_INDEX)] * self.gain))
        parts.append(self.conv(rays).flatten(1))
        return torch.cat(parts, dim=1)
