"""Deprecated alias of :mod:`planners.coarse.reeds_shepp` (moved in 0.2; this name goes in 0.3)."""

import importlib
import sys
import warnings

warnings.warn(
    "planners.reeds_shepp is deprecated; import planners.coarse.reeds_shepp instead",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = importlib.import_module("planners.coarse.reeds_shepp")
