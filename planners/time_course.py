"""Deprecated alias of :mod:`planners.coarse.time_course` (moved in 0.2; this name goes in 0.3)."""

import importlib
import sys
import warnings

warnings.warn(
    "planners.time_course is deprecated; import planners.coarse.time_course instead",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = importlib.import_module("planners.coarse.time_course")
