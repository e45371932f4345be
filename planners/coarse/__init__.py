"""The coarse stage: hybrid A* for the rear-axle point P (Section III-B of the paper, step 1).

The search runs over continuous poses (x, y, theta) binned into cells of ``xy_resolution``
metres by ``2 pi / heading_bins`` radians. Each expansion drives every motion primitive —
``n_steer`` constant steering angles within Phi_max, forward and backward, ``step`` metres of
travel — and keeps those whose swept poses are free; a primitive cut short by an obstacle
still yields its free part when that is at least ``min_step`` long. Costs count travel
(reversing times ``reverse_cost``), gear changes, steering and steering changes. The heuristic
(weighted by ``heuristic_weight``) is the larger of

* an obstacle-aware one: an 8-connected grid distance from the target for the reference point,
  over cells where the car fits sideways (a "guide" grid; see :class:`GridHeuristic`),
  computed once per target with a Dijkstra search; a looser grid over the cells P can occupy at
  all proves "no corridor" (NO_COARSE_PATH at once, e.g. for a walled-in goal); and
* a non-holonomic one: the obstacle-free Reeds-Shepp length, evaluated lazily when a node is
  popped (one evaluation per node).

Reeds-Shepp analytic expansion connects nodes to the target (and to staging poses straight in
front of or behind it, so that a slot is entered along its axis); a connection must be
collision free. With ``direction=AUTO`` two searches run interleaved: the first rooted at the
tighter end (smaller clearance), the second at the other end after ``solo_expansions``; each
also tries Reeds-Shepp bridges to the other's nearest nodes (in position and heading), which
joins the two trees where neither reaches the far end alone (TPCAP Case19). A search that
gives up quickly because its root is boxed in (TPCAP Case7: 0.17 m beside, 0.3 m ahead and
0.2 m behind the car) is rerun with fine cells, short finely sampled primitives, a smaller
margin and a pull towards clearance wherever the car is tight (``escape_*``, ``fine_*``,
``tight_*``).

Collision model: the exact car rectangle grown by ``margin``. Poses are checked at a travel
step derived from the margin (see :func:`sample_step`) so that the swept body
between samples stays clear. A cheap pre-test on a distance field with bounded error
(:class:`DistanceField`) settles most poses: when the car's circumscribing circle or a
three-disc cover is certainly free the pose is free; when a disc inscribed in the body
certainly touches an obstacle the pose collides; only the rest reach the exact edge test.

Along the final path :class:`CoarsePath` records where the paper's two-disc cover fits
(``ObstacleMap.discs_fit``), which the tunnel stage needs. Lengths in metres, angles in
radians, times in seconds.

Rooms: ``config`` (settings), ``path`` (CoarsePath, SearchResult), ``collision``
(DistanceField, CarChecker), ``primitives``, ``heuristic``, ``analytic`` (Reeds-Shepp
connections), ``assembly`` (pieces -> CoarsePath), ``shortcut`` (post-processing), ``search``
(the loop of one rooted search), ``astar`` (HybridAStar: both ends, escape reruns),
``reeds_shepp`` (the Reeds-Shepp paths) and ``time_course`` (Traj_P: the minimum-time speed
profile along the path, the optimiser's initial guess).
"""

from .astar import HybridAStar, hybrid_astar
from .collision import CarChecker, DistanceField
from .config import HybridAStarConfig, SearchDirection
from .heuristic import GridDistance, GridHeuristic
from .path import CoarsePath, SearchResult
from .primitives import arc, primitives, sample_step
from .time_course import GridProfile, SpeedProfile, TimeCourse, min_time, time_course

__all__ = [
    "SearchDirection",
    "HybridAStarConfig",
    "CoarsePath",
    "SearchResult",
    "DistanceField",
    "CarChecker",
    "HybridAStar",
    "hybrid_astar",
    "GridDistance",
    "GridHeuristic",
    "arc",
    "primitives",
    "sample_step",
    "GridProfile",
    "SpeedProfile",
    "TimeCourse",
    "min_time",
    "time_course",
]
