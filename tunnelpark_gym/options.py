"""Parsing of the envs' constructor arguments and reset options (both envs, single and
batched, take the same ones): config dataclasses from mappings, families, difficulty, the
``reset`` options, ``options["start"]`` and the info dicts that ``compute_reward`` reads."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from planners.datatypes import Configuration
from planners.validation import check_number

from .scenarios import FAMILIES


def _config(name: str, value, cls):
    """``value`` as a ``cls`` instance: None gives the defaults; a mapping gives ``cls(**value)``
    (so that ``gym.make`` kwargs and saved env specs can stay JSON); unknown keys raise."""
    if value is None:
        return cls()
    if isinstance(value, cls):
        return value
    if isinstance(value, Mapping):
        fields = set(cls.__dataclass_fields__)
        unknown = sorted(set(value) - fields)
        if unknown:
            raise ValueError(
                f"{name}: unknown {cls.__name__} field(s) {unknown}; known: {sorted(fields)}"
            )
        return cls(**value)
    raise ValueError(f"{name} must be a {cls.__name__} or a mapping of its fields, got {value!r}")


_OPTION_KEYS = ("scenario", "family", "difficulty", "start")


def _difficulty(d) -> float:
    return check_number("TunnelParkEnv", "difficulty", d, lo=0.0, hi=1.0)


def _family(family) -> str:
    if not isinstance(family, str) or family not in FAMILIES:
        raise ValueError(f"unknown scenario family {family!r}; choose one of {FAMILIES}")
    return family


def _check_options(options: Mapping[str, Any] | None) -> dict[str, Any]:
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ValueError(f"reset options must be a mapping, got {type(options).__name__}")
    unknown = sorted(set(options) - set(_OPTION_KEYS))
    if unknown:
        raise ValueError(f"unknown reset option(s) {unknown}; known: {list(_OPTION_KEYS)}")
    opts = dict(options)
    if "family" in opts:
        _family(opts["family"])
    if "difficulty" in opts:
        opts["difficulty"] = _difficulty(opts["difficulty"])
    if "scenario" in opts and ("family" in opts or "difficulty" in opts):
        raise ValueError('reset options "scenario" and "family"/"difficulty" exclude each other')
    return opts


def _start_state(start) -> np.ndarray:
    if isinstance(start, Configuration):
        return start.state
    try:
        arr = np.array(start, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(
            f'options["start"] must be a Configuration or numbers, got {start!r}'
        ) from None
    if arr.shape not in ((3,), (5,)) or not np.all(np.isfinite(arr)):
        raise ValueError(
            f'options["start"] must be finite [x, y, theta] or [x, y, theta, v, phi], got {start!r}'
        )
    return np.concatenate([arr, np.zeros(5 - len(arr))])


def _info_arrays(info, batch: tuple[int, ...]):
    """``(speed, collision)`` from one info dict or a batch of them."""
    hint = (
        'compute_reward needs info["speed"] and info["collision"] of each transition; with '
        'stable-baselines3 HER pass replay_buffer_kwargs={"copy_info_dict": True}'
    )
    if isinstance(info, Mapping):
        try:
            speed, collision = float(info["speed"]), bool(info["collision"])
        except KeyError:
            raise ValueError(hint) from None
        if batch == ():
            return speed, collision
        return np.full(batch, speed), np.full(batch, collision)
    infos = list(np.asarray(info, dtype=object).reshape(-1)) if info is not None else []
    if len(infos) != math.prod(batch):
        raise ValueError(f"compute_reward got {len(infos)} info dicts for a batch of shape {batch}")
    try:
        speed = np.array([float(i["speed"]) for i in infos]).reshape(batch)
        collision = np.array([bool(i["collision"]) for i in infos]).reshape(batch)
    except (KeyError, TypeError):
        raise ValueError(hint) from None
    return speed, collision
