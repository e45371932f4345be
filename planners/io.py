"""Deprecated alias of :mod:`planners.cases` (renamed in 0.2; this name goes in 0.3)."""

import importlib
import sys
import warnings

warnings.warn(
    "planners.io is deprecated; import planners.cases instead",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = importlib.import_module("planners.cases")
