"""Deprecated alias of :mod:`tunnelpark_gym.learning.features` (moved in 0.2).

Kept while checkpoints name it: SB3 stores :class:`GoalZoom` by its import path, and the
shipped ``dagger.zip`` says ``tunnelpark_gym.features.GoalZoom`` (the library's loaders hide
this warning when they load such a file).
"""

import importlib
import sys
import warnings

warnings.warn(
    "tunnelpark_gym.features is deprecated; import tunnelpark_gym.learning.features instead",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = importlib.import_module("tunnelpark_gym.learning.features")
