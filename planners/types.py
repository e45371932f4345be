"""Deprecated alias of :mod:`planners.datatypes` (renamed in 0.2; this name goes in 0.3)."""

import importlib
import sys
import warnings

warnings.warn(
    "planners.types is deprecated; import planners.datatypes instead",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = importlib.import_module("planners.datatypes")
