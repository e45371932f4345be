"""Deprecated alias of :mod:`planners.coarse` (the coarse search became a package in 0.2; this
name goes in 0.3). Re-exports the names this module had, the private ones included."""

import warnings

from .coarse.astar import HybridAStar, hybrid_astar
from .coarse.collision import CarChecker, DistanceField
from .coarse.config import HybridAStarConfig, SearchDirection
from .coarse.path import CoarsePath, SearchResult
from .coarse.primitives import arc as _arc
from .coarse.search import Node as _Node
from .coarse.search import Tree as _Tree
from .coarse.shortcut import _CHECK_CHUNK, _SPARSE_STEP

warnings.warn(
    "planners.hybrid_astar is deprecated; import planners.coarse instead",
    DeprecationWarning,
    stacklevel=2,
)

__all__ = [
    "SearchDirection",
    "HybridAStarConfig",
    "CoarsePath",
    "SearchResult",
    "DistanceField",
    "CarChecker",
    "HybridAStar",
    "hybrid_astar",
    "_arc",
    "_Node",
    "_Tree",
    "_CHECK_CHUNK",
    "_SPARSE_STEP",
]
