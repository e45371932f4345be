"""Deprecated alias of :mod:`tunnelpark_gym.learning.policy` (moved in 0.2; this name goes in 0.3)."""

import importlib
import sys
import warnings

warnings.warn(
    "experiments.policies is deprecated; import tunnelpark_gym.learning.policy instead",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = importlib.import_module("tunnelpark_gym.learning.policy")
