"""Deprecated alias of :mod:`planners.tunnel_stage` (renamed in 0.2; this name goes in 0.3)."""

import importlib
import sys
import warnings

warnings.warn(
    "planners.tunnel_planner is deprecated; import planners.tunnel_stage instead",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = importlib.import_module("planners.tunnel_stage")
