"""Deprecated alias of :mod:`tunnelpark_gym.expert.recovery` (the expert's recover rung moved
into the expert package; this name goes in a later release)."""

import importlib
import sys
import warnings

warnings.warn(
    "tunnelpark_gym.recovery is deprecated; import tunnelpark_gym.expert.recovery instead",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = importlib.import_module("tunnelpark_gym.expert.recovery")
