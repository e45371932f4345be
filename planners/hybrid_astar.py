"""Hybrid A* for the rear-axle point P (Section III-B of the paper, step 1).

The search runs over continuous poses (x, y, theta) binned into cells of ``xy_resolution``
metres by ``2 pi / heading_bins`` radians. Each expansion drives every motion primitive —
``n_steer`` constant steering angles within Phi_max, forward and backward, ``step`` metres of
travel — and keeps those whose swept poses are free; a primitive cut short by an obstacle
still yields its free part when that is at least ``min_step`` long. Costs count travel
(reversing times ``reverse_cost``), gear changes, steering and steering changes. The heuristic
(weighted by ``heuristic_weight``) is the larger of

* an obstacle-aware one: an 8-connected grid distance from the target for the reference point,
  over cells where the car fits sideways (a "guide" grid; see :meth:`HybridAStar._heuristic_grid`),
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
step derived from the margin (see :meth:`HybridAStar._sample_step`) so that the swept body
between samples stays clear. A cheap pre-test on a distance field with bounded error
(:class:`DistanceField`) settles most poses: when the car's circumscribing circle or a
three-disc cover is certainly free the pose is free; when a disc inscribed in the body
certainly touches an obstacle the pose collides; only the rest reach the exact edge test.

Along the final path :class:`CoarsePath` records where the paper's two-disc cover fits
(``ObstacleMap.discs_fit``), which the tunnel stage needs. Lengths in metres, angles in
radians, times in seconds.
"""

from __future__ import annotations

import enum
import heapq
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from .geometry import ObstacleMap
from .reeds_shepp import RSPath, rs_batch, rs_length, rs_length_one
from .datatypes import PlanStatus, Scenario, wrap_angle
from .vehicle import VehicleParams

__all__ = [
    "SearchDirection",
    "HybridAStarConfig",
    "CoarsePath",
    "SearchResult",
    "DistanceField",
    "CarChecker",
    "HybridAStar",
    "hybrid_astar",
]


class SearchDirection(enum.Enum):
    """Which end roots the search: the tighter one (AUTO), the start, or the goal."""

    AUTO = "auto"
    FROM_START = "from_start"
    FROM_GOAL = "from_goal"


def _check(name: str, value, lo=None, hi=None, integer=False, lo_open=False) -> None:
    ok = (
        isinstance(value, (int, np.integer))
        if integer
        else isinstance(value, (int, float, np.integer, np.floating))
    )
    if ok and not integer:
        ok = math.isfinite(float(value))
    if ok and lo is not None:
        ok = value > lo if lo_open else value >= lo
    if ok and hi is not None:
        ok = value <= hi
    if not ok:
        rng = []
        if lo is not None:
            rng.append(f"{'>' if lo_open else '>='} {lo}")
        if hi is not None:
            rng.append(f"<= {hi}")
        kind = "an integer" if integer else "a finite number"
        raise ValueError(
            f"HybridAStarConfig.{name} must be {kind} {' and '.join(rng)}, got {value!r}"
        )


@dataclass(frozen=True)
class HybridAStarConfig:
    """Settings of the hybrid A* (lengths in metres, times in seconds).

    Costs are in metres of equivalent forward travel.
    """

    xy_resolution: float = 0.5  # cell size of the search grid [m]
    heading_bins: int = 72  # heading cells over 2 pi (5 degrees)
    step: float = 1.0  # travel of P per motion primitive [m]
    n_steer: int = 5  # steering samples over [-Phi_max, Phi_max] (odd: includes 0)
    reverse_cost: float = 1.0  # multiplier on backward travel (1: the OCP times both alike)
    gear_change_cost: float = 1.5  # per change of direction [m]
    steer_cost: float = 0.1  # per metre of travel at full steer [m/m]
    steer_change_cost: float = 0.3  # per change of steer by Phi_max [m]
    heuristic_weight: float = 3.0  # f = g + w h
    margin: float = 0.05  # growth of the car rectangle in the collision test [m]
    path_step: float = 0.1  # largest travel of P between samples of the output path [m]
    field_resolution: float = 0.1  # cell of the distance field of the pre-test [m]
    heuristic_resolution: float = 0.5  # cell of the 2-D heuristic grid [m]
    passage_slack: float = 0.1  # the 2-D guide needs L_B/2 + margin + this of clearance [m]
    detour_penalty: float = 10.0  # added where only narrower passages lead on [m]
    rs_heuristic_radius: float = math.inf  # Reeds-Shepp heuristic within this distance [m]
    analytic_every: int = 5  # Reeds-Shepp connection tried every k expansions...
    analytic_radius: float = 8.0  # ...and at every expansion within this distance [m]
    analytic_candidates: int = 6  # candidate connections collision-checked per attempt
    analytic_detour: float = 1.3  # ...when the grid distance is at most this times the straight one
    bridge_radius: float = 8.0  # AUTO: connect to the other search's nodes within this [m]
    bridge_candidates: int = 6  # nearest nodes of the other search tried per attempt
    bridge_close: float = 2.5  # ...at every expansion when one is this close in pose [m]
    min_step: float = 0.2  # shortest move kept when a primitive is cut short by an obstacle [m]
    min_stretch: float = 0.3  # Reeds-Shepp connections: shortest stretch beside a gear change [m]
    tight_clearance: float = 0.0  # poses this close to obstacles use fine cells (0: never) [m]
    escape_clearance: float = 0.3  # ...in a rerun after a search from a boxed-in end (0: none)
    escape_margin: float = 0.01  # collision margin of that rerun [m]
    escape_after: int = 300  # ...when the search gave up within this many expansions
    fine_xy_resolution: float = 0.03  # cell size where the car is tight [m]
    fine_heading_bins: int = 1200  # heading cells over 2 pi where the car is tight
    fine_step: float = 0.5  # primitive length where the car is tight [m]
    fine_n_steer: int = 5  # steering samples there
    tight_pull: float = 200.0  # heuristic per metre of clearance missing in tight places
    tight_gear_change_cost: float = 0.3  # gear change cost in tight places [m]
    fine_sample_step: float = 0.02  # their sampling (the shortest move) [m]
    shuffle_moves: int = 14  # moves per back-and-forth sequence out of a tight root
    shuffle_length: float = 2.0  # longest move of such a sequence [m]
    staging_offsets: tuple[float, ...] = (1.5, 3.0, 4.5, 6.0)  # straight approach lengths [m]
    time_budget: float = 5.0  # wall-clock limit of one search [s]
    max_expansions: int = 100_000
    direction: SearchDirection = SearchDirection.AUTO
    # deprecated: 0 disables the post-processing; any positive value leaves it on (it is
    # bounded by `shortcut_evaluations`, never by the clock, so that it is deterministic)
    shortcut_time: float = 0.15
    shortcut_max_cusps: int = 80  # Reeds-Shepp shortcuts on paths with at most this many cusps
    shortcut_evaluations: int = 600  # Reeds-Shepp shortcut trials after a search (0: none)
    shortcut_window: int = 40  # a shortcut reaches at most this many knots ahead
    shortcut_candidates: int = 64  # most-saving Reeds-Shepp words collision-checked per knot
    shortcut_spacing: float = 1.0  # merging: knots every this much travel, and the cusps [m]
    smooth_spacing: float = 0.0  # smoothing: the same (0: only at cusps and steering changes)
    shortcut_passes: int = 3  # sweeps that merge gear changes, while they find any
    smooth_passes: int = 2  # then sweeps that shorten and smooth, while they improve
    shortcut_reach: float = 40.0  # a shortcut replaces at most this much travel [m]
    shortcut_min_saving: float = 0.05  # ...and saves at least this much cost [m]
    smooth_steering: bool = True  # knots at the steering changes too
    solo_expansions: int = 150  # AUTO: expansions from the tighter end before the other joins
    slice_expansions: int = 10  # expansions per turn when both directions run

    def __post_init__(self) -> None:
        _check("xy_resolution", self.xy_resolution, 0, lo_open=True)
        _check("heading_bins", self.heading_bins, 4, integer=True)
        _check("step", self.step, 0, lo_open=True)
        _check("n_steer", self.n_steer, 1, integer=True)
        _check("reverse_cost", self.reverse_cost, 1.0)
        _check("gear_change_cost", self.gear_change_cost, 0.0)
        _check("steer_cost", self.steer_cost, 0.0)
        _check("steer_change_cost", self.steer_change_cost, 0.0)
        _check("heuristic_weight", self.heuristic_weight, 1.0)
        _check("margin", self.margin, 0, lo_open=True)
        _check("path_step", self.path_step, 0, lo_open=True)
        _check("field_resolution", self.field_resolution, 0, lo_open=True)
        _check("heuristic_resolution", self.heuristic_resolution, 0, lo_open=True)
        _check("passage_slack", self.passage_slack, 0.0)
        _check("detour_penalty", self.detour_penalty, 0.0)
        if not (self.rs_heuristic_radius >= 0):
            raise ValueError(
                "HybridAStarConfig.rs_heuristic_radius must be >= 0, "
                f"got {self.rs_heuristic_radius!r}"
            )
        _check("analytic_every", self.analytic_every, 1, integer=True)
        _check("analytic_radius", self.analytic_radius, 0.0)
        _check("analytic_candidates", self.analytic_candidates, 1, integer=True)
        _check("analytic_detour", self.analytic_detour, 1.0)
        _check("bridge_radius", self.bridge_radius, 0.0)
        _check("bridge_candidates", self.bridge_candidates, 1, integer=True)
        _check("bridge_close", self.bridge_close, 0.0)
        _check("min_step", self.min_step, 0, lo_open=True)
        _check("min_stretch", self.min_stretch, 0.0)
        _check("tight_clearance", self.tight_clearance, 0.0)
        _check("escape_clearance", self.escape_clearance, 0.0)
        _check("escape_margin", self.escape_margin, 0, lo_open=True)
        _check("escape_after", self.escape_after, 0, integer=True)
        _check("fine_xy_resolution", self.fine_xy_resolution, 0, lo_open=True)
        _check("fine_heading_bins", self.fine_heading_bins, 4, integer=True)
        _check("fine_step", self.fine_step, 0, lo_open=True)
        _check("fine_n_steer", self.fine_n_steer, 1, integer=True)
        _check("tight_pull", self.tight_pull, 0.0)
        _check("tight_gear_change_cost", self.tight_gear_change_cost, 0.0)
        _check("fine_sample_step", self.fine_sample_step, 0, lo_open=True)
        _check("shuffle_moves", self.shuffle_moves, 0, integer=True)
        _check("shuffle_length", self.shuffle_length, 0, lo_open=True)
        _check("time_budget", self.time_budget, 0, lo_open=True)
        _check("max_expansions", self.max_expansions, 1, integer=True)
        _check("solo_expansions", self.solo_expansions, 0, integer=True)
        _check("shortcut_time", self.shortcut_time, 0.0)
        _check("shortcut_max_cusps", self.shortcut_max_cusps, 0, integer=True)
        _check("shortcut_evaluations", self.shortcut_evaluations, 0, integer=True)
        _check("shortcut_window", self.shortcut_window, 2, integer=True)
        _check("shortcut_candidates", self.shortcut_candidates, 1, integer=True)
        _check("shortcut_spacing", self.shortcut_spacing, 0.0)
        _check("smooth_spacing", self.smooth_spacing, 0.0)
        _check("shortcut_passes", self.shortcut_passes, 0, integer=True)
        _check("smooth_passes", self.smooth_passes, 0, integer=True)
        _check("shortcut_reach", self.shortcut_reach, 0, lo_open=True)
        _check("shortcut_min_saving", self.shortcut_min_saving, 0.0)
        if not isinstance(self.smooth_steering, bool):
            raise ValueError(
                f"HybridAStarConfig.smooth_steering must be a bool, got {self.smooth_steering!r}"
            )
        _check("slice_expansions", self.slice_expansions, 1, integer=True)
        if self.n_steer % 2 == 0:
            raise ValueError(
                f"HybridAStarConfig.n_steer must be odd (straight included), got {self.n_steer}"
            )
        if self.step < math.sqrt(2.0) * self.xy_resolution:
            raise ValueError(
                f"HybridAStarConfig.step ({self.step}) must be at least sqrt(2) * xy_resolution "
                f"({math.sqrt(2.0) * self.xy_resolution:.3f}) so that every primitive leaves its cell"
            )
        offs = tuple(float(v) for v in self.staging_offsets)
        for v in offs:
            _check("staging_offsets", v, 0, lo_open=True)
        object.__setattr__(self, "staging_offsets", offs)
        if not isinstance(self.direction, SearchDirection):
            raise ValueError(
                f"HybridAStarConfig.direction must be a SearchDirection, got {self.direction!r}"
            )

    def with_(self, **changes) -> HybridAStarConfig:
        return replace(self, **changes)


# ------------------------------------------------------------------------------- the path
@dataclass(frozen=True, eq=False)
class CoarsePath:
    """The hybrid A* path of P, densely sampled (every ``path_step`` metres of travel or less).

    ``poses`` (M, 3) as (x, y, theta) with theta continuous; ``directions`` (M,) +1/-1, the gear
    of the motion from sample i to i+1 (the last repeats); ``phi`` (M,) steering angle of that
    motion [rad]; ``s`` (M,) travel of P from the start [m], non-decreasing; ``discs_fit`` (M,)
    whether the paper's two-disc cover misses the obstacles at that pose; ``gear_changes``:
    indices of the samples where the direction changes (cusps, where the car stops).
    """

    poses: np.ndarray
    directions: np.ndarray
    phi: np.ndarray
    s: np.ndarray
    discs_fit: np.ndarray
    gear_changes: tuple[int, ...] = field(default=())

    def __post_init__(self) -> None:
        poses = np.array(self.poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 3 or poses.shape[0] < 2:
            raise ValueError(f"CoarsePath.poses must be (M >= 2, 3), got {poses.shape}")
        m = poses.shape[0]
        d = np.array(self.directions, dtype=int)
        phi = np.array(self.phi, dtype=float)
        s = np.array(self.s, dtype=float)
        fit = np.array(self.discs_fit, dtype=bool)
        for name, arr in (("directions", d), ("phi", phi), ("s", s), ("discs_fit", fit)):
            if arr.shape != (m,):
                raise ValueError(f"CoarsePath.{name} must have shape ({m},), got {arr.shape}")
        if not np.all(np.isin(d, (-1, 1))):
            raise ValueError(f"CoarsePath.directions must be +1 or -1, got {np.unique(d)}")
        if not (np.all(np.isfinite(poses)) and np.all(np.isfinite(phi)) and np.all(np.isfinite(s))):
            raise ValueError("CoarsePath holds non-finite values")
        if np.any(np.diff(s) < -1e-12):
            raise ValueError("CoarsePath.s must be non-decreasing")
        gc = tuple(int(i) for i in np.nonzero(d[1:] != d[:-1])[0] + 1)
        for arr in (poses, d, phi, s, fit):
            arr.setflags(write=False)
        object.__setattr__(self, "poses", poses)
        object.__setattr__(self, "directions", d)
        object.__setattr__(self, "phi", phi)
        object.__setattr__(self, "s", s)
        object.__setattr__(self, "discs_fit", fit)
        object.__setattr__(self, "gear_changes", gc)

    def __len__(self) -> int:
        return self.poses.shape[0]

    @property
    def length(self) -> float:
        """Total travel of P [m]."""
        return float(self.s[-1] - self.s[0])

    @property
    def n_gear_changes(self) -> int:
        return len(self.gear_changes)

    @property
    def disc_fit_fraction(self) -> float:
        return float(np.mean(self.discs_fit))

    def segments(self) -> list[tuple[int, int, int]]:
        """Stretches of one gear: (first sample, last sample, direction), cusps shared."""
        cuts = [0, *self.gear_changes, len(self) - 1]
        return [(a, b, int(self.directions[a])) for a, b in zip(cuts, cuts[1:], strict=False)]

    def shifted(self, dx: float, dy: float) -> CoarsePath:
        p = self.poses.copy()
        p[:, 0] += dx
        p[:, 1] += dy
        return CoarsePath(p, self.directions, self.phi, self.s, self.discs_fit)

    def __repr__(self) -> str:
        return (
            f"CoarsePath(M={len(self)}, length={self.length:.3f}, "
            f"gear_changes={self.n_gear_changes}, disc_fit={self.disc_fit_fraction:.2f})"
        )


@dataclass(frozen=True, eq=False)
class SearchResult:
    """Outcome of one hybrid A* search: ``status`` OK with a ``path``, or a failure status."""

    status: PlanStatus
    path: CoarsePath | None
    expansions: int
    message: str = ""
    info: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.status is PlanStatus.OK


# ------------------------------------------------------------------------ distance field
class DistanceField:
    """Bounds on the distance from points to the obstacles and the region edge.

    The obstacles are rasterised on cells of ``resolution`` h (every cell that holds a
    boundary point, sampled every h/4, or whose centre lies inside a polygon) and a Euclidean
    distance transform gives, for the cell centre g nearest to a point p, the distance E(g) to
    the nearest occupied centre. Then ``E(g) - (sqrt(2) + 1/8) h <= d(p) <= E(g) + sqrt(2) h``
    for the distance d(p) from p to the obstacles; the region edge is added exactly.
    """

    def __init__(self, scenario: Scenario, resolution: float = 0.1):
        from scipy import ndimage

        h = float(resolution)
        self.h = h
        self._inv_h = 1.0 / h
        x0, y0, x1, y1 = scenario.region
        self.region = (x0, y0, x1, y1)
        nx = max(1, math.ceil((x1 - x0) / h))
        ny = max(1, math.ceil((y1 - y0) / h))
        self.shape = (ny, nx)
        occ = np.zeros((ny, nx), dtype=bool)
        for poly in scenario.obstacles:
            self._rasterise(occ, poly)
        if occ.any():
            self.edt = ndimage.distance_transform_edt(~occ) * h
        else:
            self.edt = np.full((ny, nx), np.inf)
        self.lo_err = (math.sqrt(2.0) + 0.125) * h
        self.hi_err = math.sqrt(2.0) * h

    def _cell(self, pts):
        x0, y0 = self.region[0], self.region[1]
        # (minimum/maximum: np.clip's wrapper costs more than the work at these sizes)
        ix = ((pts[..., 0] - x0) * self._inv_h).astype(np.int64)
        iy = ((pts[..., 1] - y0) * self._inv_h).astype(np.int64)
        ix = np.minimum(np.maximum(ix, 0), self.shape[1] - 1)
        iy = np.minimum(np.maximum(iy, 0), self.shape[0] - 1)
        return iy, ix

    def _rasterise(self, occ: np.ndarray, poly: np.ndarray) -> None:
        h = self.h
        x0, y0 = self.region[0], self.region[1]
        ny, nx = occ.shape
        a = poly
        b = np.roll(poly, -1, axis=0)
        # boundary: samples every h/4 along each edge
        seg = np.hypot(*(b - a).T)
        n = np.maximum(1, np.ceil(seg / (0.25 * h)).astype(int))
        t = np.concatenate([np.arange(k + 1) / k for k in n])
        ea = np.repeat(a, n + 1, axis=0)
        eb = np.repeat(b, n + 1, axis=0)
        pts = ea + t[:, None] * (eb - ea)
        ix = np.floor((pts[:, 0] - x0) / h).astype(np.int64)
        iy = np.floor((pts[:, 1] - y0) / h).astype(np.int64)
        ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        occ[iy[ok], ix[ok]] = True
        # interior: scanline parity over cell centres
        r0 = max(0, math.floor((poly[:, 1].min() - y0) / h - 0.5))
        r1 = min(ny - 1, math.ceil((poly[:, 1].max() - y0) / h - 0.5))
        if r1 < r0:
            return
        yc = y0 + (np.arange(r0, r1 + 1) + 0.5) * h
        ay, by = a[:, 1][None, :], b[:, 1][None, :]
        cross = (ay > yc[:, None]) != (by > yc[:, None])
        with np.errstate(divide="ignore", invalid="ignore"):
            xi = a[:, 0][None, :] + (yc[:, None] - ay) * (b[:, 0] - a[:, 0])[None, :] / (by - ay)
        rows, cols = np.nonzero(cross)
        if len(rows) == 0:
            return
        col = np.clip(np.floor((xi[rows, cols] - x0) / h - 0.5).astype(np.int64) + 1, 0, nx)
        tog = np.zeros((r1 - r0 + 1, nx + 1), dtype=np.int64)
        np.add.at(tog, (rows, col), 1)
        inside = (np.cumsum(tog, axis=1)[:, :nx] % 2) == 1
        occ[r0 : r1 + 1] |= inside

    def _region_distance(self, pts):
        x0, y0, x1, y1 = self.region
        return np.minimum(
            np.minimum(pts[..., 0] - x0, x1 - pts[..., 0]),
            np.minimum(pts[..., 1] - y0, y1 - pts[..., 1]),
        )

    def bounds(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) bounds on the distance of points (..., 2) to obstacles or region edge."""
        iy, ix = self._cell(pts)
        e = self.edt[iy, ix]
        dreg = self._region_distance(pts)
        return np.minimum(e - self.lo_err, dreg), np.minimum(e + self.hi_err, dreg)


# --------------------------------------------------------------------------- the search
_CHECK_CHUNK = 16  # shortcut candidates collision-checked together (one trial)
_SPARSE_STEP = 0.5  # sample step of their pre-test [m]


class CarChecker:
    """Collision test of the car rectangle (grown by ``margin``): pre-test, then exact."""

    def __init__(self, omap: ObstacleMap, field: DistanceField, vehicle: VehicleParams, margin):
        self.omap = omap
        self.field = field
        self.vehicle = vehicle
        self.margin = margin
        width = vehicle.width
        c = vehicle.centre_offset
        cover = vehicle.disc_offsets(3)
        r_in = 0.5 * width
        inscribed = np.linspace(
            -vehicle.rear_hang + r_in, vehicle.wheelbase + vehicle.front_hang - r_in, 3
        )
        self.offsets = np.concatenate([[c], cover, inscribed])  # 7 points on the axis
        self.r_circ = vehicle.half_diagonal + margin
        self.r_cover = vehicle.disc_radius(3) + margin
        self.r_in = r_in + margin
        self.box = vehicle.body_box(margin)
        x0, x1, y0, y1 = self.box
        self._cx = np.array([x0, x1, x1, x0])
        self._cy = np.array([y0, y0, y1, y1])
        self.reach = math.hypot(max(abs(x0), abs(x1)), max(abs(y0), abs(y1)))
        self.n_exact = 0
        self.n_checked = 0

    def classify(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pre-test of poses (K, 3): (certainly colliding, undecided) masks (K,)."""
        k = poses.shape[0]
        self.n_checked += k
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        pts = np.empty((k, 7, 2))
        pts[..., 0] = poses[:, 0, None] + c[:, None] * self.offsets
        pts[..., 1] = poses[:, 1, None] + s[:, None] * self.offsets
        lo, hi = self.field.bounds(pts)
        free = (lo[:, 0] >= self.r_circ) | np.all(lo[:, 1:4] >= self.r_cover, axis=1)
        hit = np.any(hi[:, 4:] < self.r_in, axis=1) & ~free
        return hit, ~free & ~hit

    def tight(self, poses: np.ndarray, slack: float) -> np.ndarray:
        """Poses (K, 3) where the three-disc cover is not certainly ``slack`` clear (K,)."""
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        off = self.offsets[1:4]
        pts = np.empty((poses.shape[0], 3, 2))
        pts[..., 0] = poses[:, 0, None] + c[:, None] * off
        pts[..., 1] = poses[:, 1, None] + s[:, None] * off
        lo, _ = self.field.bounds(pts)
        return ~np.all(lo >= self.r_cover + slack, axis=1)

    def clearance_estimate(self, poses: np.ndarray) -> np.ndarray:
        """Distance-field estimate (about +-h) of the car's clearance at poses (K, 3)."""
        v = self.vehicle
        x0, x1, y0, y1 = v.body_box()
        bx = np.array(
            [
                x0,
                x1,
                x1,
                x0,
                0.5 * (x0 + x1),
                0.5 * (x0 + x1),
                x0,
                x1,
                x0 + 0.25 * (x1 - x0),
                x0 + 0.75 * (x1 - x0),
            ]
        )
        by = np.array([y0, y0, y1, y1, y0, y1, 0.0, 0.0, y0, y1])
        c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
        pts = np.stack(
            [poses[:, 0, None] + c * bx - s * by, poses[:, 1, None] + s * bx + c * by], -1
        )
        iy, ix = self.field._cell(pts)
        d = np.minimum(self.field.edt[iy, ix], self.field._region_distance(pts))
        return d.min(axis=1)

    def exact(self, poses: np.ndarray) -> np.ndarray:
        """Exact test of the grown rectangle against the region edge and the obstacle edges.

        A rectangle meets a polygon iff an edge meets it or one contains the other. Inside the
        search every pose is reached by a continuous motion, sampled densely, from a pose that
        was free, so a car cannot be wholly inside an obstacle without an earlier sample
        crossing its edge; an obstacle wholly inside the car has its edges inside, which the
        edge test finds. So edges suffice (slab clipping in each rectangle's frame).
        """
        k = poses.shape[0]
        self.n_exact += k
        om = self.omap
        x0, x1, y0, y1 = self.box
        c = np.cos(poses[:, 2])[:, None]
        s = np.sin(poses[:, 2])[:, None]
        px = poses[:, 0, None]
        py = poses[:, 1, None]
        # region: the four corners inside the region box
        cx = px + c * self._cx - s * self._cy
        cy = py + s * self._cx + c * self._cy
        r = om.region
        hit = np.any((cx < r[0]) | (cx > r[2]) | (cy < r[1]) | (cy > r[3]), axis=1)
        if len(om.p0) == 0:
            return hit
        lo = poses[:, :2].min(axis=0) - self.reach
        hi = poses[:, :2].max(axis=0) + self.reach
        sel = np.nonzero(np.all(om.edge_hi >= lo, axis=1) & np.all(om.edge_lo <= hi, axis=1))[0]
        if len(sel) == 0:
            return hit
        a, b = om.p0[sel], om.p1[sel]
        ax, ay = a[None, :, 0] - px, a[None, :, 1] - py
        bx, by = b[None, :, 0] - px, b[None, :, 1] - py
        u0, v0 = c * ax + s * ay, c * ay - s * ax
        du, dv = c * bx + s * by - u0, c * by - s * bx - v0
        t0 = np.zeros_like(u0)
        t1 = np.ones_like(u0)
        with np.errstate(divide="ignore", invalid="ignore"):
            for p0, d, lo_, hi_ in ((u0, du, x0, x1), (v0, dv, y0, y1)):
                par = np.abs(d) < 1e-12
                ta = (lo_ - p0) / d
                tb = (hi_ - p0) / d
                t0 = np.maximum(t0, np.where(par, -np.inf, np.minimum(ta, tb)))
                t1 = np.minimum(t1, np.where(par, np.inf, np.maximum(ta, tb)))
                t1 = np.where(par & ((p0 < lo_) | (p0 > hi_)), -1.0, t1)
        return hit | np.any(t0 <= t1, axis=1)

    def exact_any(self, poses: np.ndarray) -> bool:
        return bool(np.any(self.exact(poses)))

    def collides(self, poses: np.ndarray) -> np.ndarray:
        """(K,) bool for poses (K, 3)."""
        hit, undecided = self.classify(poses)
        if np.any(undecided):
            idx = np.nonzero(undecided)[0]
            hit[idx] = self.exact(poses[idx])
        return hit

    def any_collides(self, poses: np.ndarray) -> bool:
        """Whether any pose (K, 3) collides; no exact test after a certain hit."""
        hit, undecided = self.classify(poses)
        if np.any(hit):
            return True
        return bool(np.any(undecided)) and self.exact_any(poses[undecided])


def _arc(pose, phi: float, direction: int, s: np.ndarray, wheelbase: float) -> np.ndarray:
    """Poses (len(s), 3) after travelling ``s`` metres (>= 0) with constant steer ``phi``."""
    x, y, th = pose
    k = math.tan(phi) / wheelbase
    sd = direction * s
    if abs(k) < 1e-12:
        return np.stack([x + sd * math.cos(th), y + sd * math.sin(th), np.full_like(sd, th)], -1)
    t2 = th + k * sd
    return np.stack(
        [x + (np.sin(t2) - math.sin(th)) / k, y - (np.cos(t2) - math.cos(th)) / k, t2], -1
    )


class _Tree:
    """A search's nodes and a growing array of their poses (for the other search's bridge)."""

    def __init__(self) -> None:
        self.nodes: list = []
        self.poses = np.zeros((1024, 3))
        self.count = 0

    def add(self, node) -> None:
        if self.count == len(self.poses):
            self.poses = np.concatenate([self.poses, np.zeros_like(self.poses)])
        self.poses[self.count] = node.pose
        self.count += 1
        self.nodes.append(node)


@dataclass
class _Node:
    pose: np.ndarray  # (3,) theta continuous
    g: float
    h: float
    parent: int  # index into the node list, -1 for the root
    direction: int  # search gear of the motion that led here (0 at the root)
    phi: float  # steer of that motion
    length: float  # travel of that motion [m]
    key: int
    rs_done: bool = False


class HybridAStar:
    """Hybrid A* over one scenario's obstacles; reuse it for several searches (caches heuristics).

    ``scenario`` should be in a local frame (coordinates of moderate size): see
    :meth:`Scenario.to_local`. :meth:`search` plans from ``scenario.start`` to
    ``scenario.goal`` (or given poses). After a search, ``last_tree`` holds the poses of every
    node it generated (for plots).
    """

    def __init__(
        self,
        scenario: Scenario,
        vehicle: VehicleParams | None = None,
        config: HybridAStarConfig | None = None,
    ):
        self.scenario = scenario
        self.vehicle = vehicle or VehicleParams()
        self.config = config or HybridAStarConfig()
        if not isinstance(self.config, HybridAStarConfig):
            raise ValueError(f"config must be a HybridAStarConfig, got {type(config).__name__}")
        if not isinstance(self.vehicle, VehicleParams):
            raise ValueError(f"vehicle must be a VehicleParams, got {type(vehicle).__name__}")
        self.omap = ObstacleMap(scenario)
        self.field = DistanceField(scenario, self.config.field_resolution)
        self.radius = self.vehicle.min_turn_radius
        self._h2d_cache: dict[tuple, tuple[np.ndarray, tuple]] = {}
        self.last_tree = np.zeros((0, 3))
        self.last_trees: dict[bool, np.ndarray] = {}

    # ---------------------------------------------------------------- helpers
    def _sample_step(self, margin: float) -> float:
        """Travel of P between the poses that are collision-checked, for a margin ``margin``.

        Between two samples ``ds`` apart every body point moves along an arc about the
        instantaneous centre of rotation. Points on an edge stay inside the union of the two
        sampled rectangles to first order, but a corner that moves out through one side of
        the earlier rectangle and into the later one through another leaves a notch: a corner
        at (x, y) in the car frame moves ``a = kappa |x| ds`` across the side edges and
        ``b = |1 -/+ kappa y| ds`` across the end edges, and the notch is at most
        ``a b / (a + b)`` deep. The step keeps the deepest notch (over corners, both steering
        directions, kappa up to kappa_max) below 0.9 ``margin``, so a path whose samples
        clear the obstacles by ``margin`` clears them everywhere.
        """
        v = self.vehicle
        k = v.max_curvature
        x0, x1, y0, y1 = v.body_box(margin)
        depth = 0.0
        for x in (x0, x1):
            for y in (y0, y1):
                for sk in (k, -k):
                    a = abs(sk * x)
                    b = abs(1.0 - sk * y)
                    if a + b > 0:
                        depth = max(depth, a * b / (a + b))
        return min(self.config.path_step, 0.9 * margin / max(depth, 1e-12))

    def _primitives(self, ds: float, step: float | None = None, n_steer: int | None = None):
        """Sampled primitives in the car frame: poses (P, n, 3), steer (P,), gear (P,)."""
        cfg, v = self.config, self.vehicle
        step = cfg.step if step is None else step
        n_steer = cfg.n_steer if n_steer is None else n_steer
        steer = np.linspace(-v.phi_max, v.phi_max, n_steer) if n_steer > 1 else np.zeros(1)
        n = max(1, math.ceil(step / ds - 1e-9))
        s = np.arange(1, n + 1) / n * step
        prims, phis, dirs = [], [], []
        for d in (1, -1):
            for phi in steer:
                prims.append(_arc((0.0, 0.0, 0.0), float(phi), d, s, v.wheelbase))
                phis.append(phi)
                dirs.append(d)
        return np.stack(prims), np.array(phis), np.array(dirs)

    def _heuristic_grid(self, target: np.ndarray, root: np.ndarray, margin: float):
        """Grid distances (m) from the target's reference point P; cached per (target, root).

        Two grids of ``heuristic_resolution`` cells, both searched with Dijkstra from the
        target's cell (8-connected):

        * ``reach``: cells that P may occupy at all. P lies at least ``r_P = min(L_R, L_B/2)``
          inside the body, so a cell is blocked only when no point of it can be that far from
          every obstacle (distance-field upper bound). A root with no finite distance here
          cannot reach the target: the search stops at once with NO_COARSE_PATH.
        * ``guide``: cells where the car fits sideways (clearance at least ``L_B/2 + margin +
          passage_slack`` somewhere in the cell), except near the two ends (within one car
          length), where tight slots must stay open. Gaps the car could only pass in perfect
          alignment do not lure the search. Cells the guide grid does not reach take the
          reach distance plus ``detour_penalty``. This heuristic is not admissible; the search
          is weighted anyway.
        """
        key = (
            tuple(round(float(c), 6) for c in target[:2]),
            tuple(round(float(c), 6) for c in root[:2]),
            round(margin, 6),
        )
        if key in self._h2d_cache:
            return self._h2d_cache[key]
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        cfg, v, fld = self.config, self.vehicle, self.field
        x0, y0, x1, y1 = self.scenario.region
        hr = cfg.heuristic_resolution
        nx = max(1, math.ceil((x1 - x0) / hr))
        ny = max(1, math.ceil((y1 - y0) / hr))
        k = max(1, int(round(hr / fld.h)))
        fine = fld.edt
        py, px = ny * k - fine.shape[0], nx * k - fine.shape[1]
        if py > 0 or px > 0:
            fine = np.pad(fine, ((0, max(0, py)), (0, max(0, px))), mode="edge")
        fine = fine[: ny * k, : nx * k]
        dmax = fine.reshape(ny, k, nx, k).max(axis=(1, 3))
        cx = x0 + (np.arange(nx) + 0.5) * hr
        cy = y0 + (np.arange(ny) + 0.5) * hr
        dreg = (
            np.minimum(
                np.minimum(cx[None, :] - x0, x1 - cx[None, :]),
                np.minimum(cy[:, None] - y0, y1 - cy[:, None]),
            )
            + 0.5 * math.sqrt(2.0) * hr
        )
        r_p = min(v.rear_hang, 0.5 * v.width, v.wheelbase + v.front_hang)
        reach_free = np.minimum(dmax + fld.hi_err, dreg) >= r_p
        near = np.zeros((ny, nx), dtype=bool)
        for e in (target, root):
            near |= np.hypot(cx[None, :] - e[0], cy[:, None] - e[1]) <= v.length
        guide_free = reach_free & (
            (np.minimum(dmax, dreg) >= 0.5 * v.width + margin + cfg.passage_slack) | near
        )
        ti = min(nx - 1, max(0, int((target[0] - x0) / hr)))
        tj = min(ny - 1, max(0, int((target[1] - y0) / hr)))
        reach_free[tj, ti] = guide_free[tj, ti] = True
        idx = np.arange(nx * ny).reshape(ny, nx)

        def grid_distance(free: np.ndarray) -> np.ndarray:
            rows, cols, wts = [], [], []
            for dj, di in ((0, 1), (1, 0), (1, 1), (1, -1)):
                sa = (slice(max(0, -dj), ny - max(0, dj)), slice(max(0, -di), nx - max(0, di)))
                sb = (slice(max(0, dj), ny - max(0, -dj)), slice(max(0, di), nx - max(0, -di)))
                m = free[sa] & free[sb]
                rows.append(idx[sa][m])
                cols.append(idx[sb][m])
                wts.append(np.full(int(m.sum()), hr * math.hypot(dj, di)))
            r = np.concatenate(rows)
            c = np.concatenate(cols)
            w = np.concatenate(wts)
            graph = coo_matrix(
                (np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))),
                shape=(nx * ny, nx * ny),
            ).tocsr()
            return dijkstra(graph, directed=True, indices=int(idx[tj, ti])).reshape(ny, nx)

        reach = grid_distance(reach_free)
        guide = grid_distance(guide_free)
        ri = min(nx - 1, max(0, int((root[0] - x0) / hr)))
        rj = min(ny - 1, max(0, int((root[1] - y0) / hr)))
        if math.isfinite(guide[rj, ri]):
            h = np.where(np.isfinite(guide), guide, reach + cfg.detour_penalty)
        else:
            h = reach
        out = (h, (x0, y0, hr, nx, ny))
        self._h2d_cache[key] = out
        return out

    # ---------------------------------------------------------------- search
    def search(self, start=None, goal=None, deadline: float | None = None) -> SearchResult:
        """Plan from ``start`` to ``goal`` (poses (3,); default the scenario's).

        ``deadline`` is an absolute ``time.perf_counter()`` value; the search also stops after
        ``config.time_budget`` seconds. An infeasible task is not an exception: the outcome is
        in :class:`SearchResult` (START_IN_COLLISION, GOAL_IN_COLLISION, NO_COARSE_PATH,
        TIMEOUT).
        """
        t0 = time.perf_counter()
        cfg, v = self.config, self.vehicle
        budget_end = t0 + cfg.time_budget
        deadline = budget_end if deadline is None else min(deadline, budget_end)
        start = np.asarray(self.scenario.start.pose if start is None else start, dtype=float)
        goal = np.asarray(self.scenario.goal.pose if goal is None else goal, dtype=float)
        for name, p in (("start", start), ("goal", goal)):
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise ValueError(f"{name} must be a finite pose (x, y, theta), got {p!r}")
        ends = np.stack([start, goal])
        hit = self.omap.collides(ends, v)
        if hit[0]:
            return SearchResult(PlanStatus.START_IN_COLLISION, None, 0, "the start pose collides")
        if hit[1]:
            return SearchResult(PlanStatus.GOAL_IN_COLLISION, None, 0, "the goal pose collides")
        clear = self.omap.clearance(ends, v)
        margin = min(cfg.margin, 0.5 * float(clear.min()))
        if margin <= 1e-6:
            return SearchResult(
                PlanStatus.NO_COARSE_PATH,
                None,
                0,
                f"an end pose touches an obstacle (clearance {float(clear.min()):.2e} m)",
            )
        if cfg.direction is SearchDirection.FROM_START:
            order = [False]
        elif cfg.direction is SearchDirection.FROM_GOAL:
            order = [True]
        else:  # the tighter end first, the other joins after `solo_expansions`
            first = bool(clear[1] < clear[0])
            order = [first, not first]
        ds = self._sample_step(margin)
        checker = CarChecker(self.omap, self.field, v, margin)
        trees: dict[bool, _Tree] = {}

        def make_run(fg: bool, run_cfg: HybridAStarConfig, chk: CarChecker, run_ds: float):
            root_clear = float(clear[1] if fg else clear[0])
            return self._run(
                start, goal, fg, root_clear, chk.margin, run_ds, chk, deadline, t0, trees, run_cfg
            )

        runs = [(make_run(fg, cfg, checker, ds), fg, False) for fg in order]
        active = [runs[0]]
        pending = runs[1:]
        escape = None  # an escape run has the machine to itself while it lasts
        done: list[SearchResult] = []
        total = 0
        while active or escape is not None:
            for entry in [escape] if escape is not None else list(active):
                run, fg, is_escape = entry
                try:
                    n = next(run)
                except StopIteration as stop:
                    result = stop.value
                    if result.success:
                        result = self._postprocess(result, deadline)
                    if result.success or result.status is PlanStatus.TIMEOUT:
                        return self._merge(result, done, checker, t0, trees)
                    done.append(result)
                    if is_escape:
                        escape = None
                        continue
                    active.remove(entry)
                    if (
                        cfg.escape_clearance > 0
                        and result.info.get("reason") == "exhausted"
                        and result.expansions <= cfg.escape_after
                        and cfg.tight_clearance < cfg.escape_clearance
                    ):
                        # the root is boxed in at the normal resolution: search again with
                        # fine cells and short moves where the car is tight
                        e_cfg = cfg.with_(
                            tight_clearance=cfg.escape_clearance,
                            margin=min(cfg.margin, cfg.escape_margin),
                        )
                        e_margin = min(e_cfg.margin, 0.5 * float(clear.min()))
                        e_chk = CarChecker(self.omap, self.field, v, e_margin)
                        escape = (make_run(fg, e_cfg, e_chk, self._sample_step(e_margin)), fg, True)
                    continue
                total += n
            if pending and (total >= cfg.solo_expansions or not active):
                active.append(pending.pop(0))
        best = done[0]
        return self._merge(best, done[1:], checker, t0, trees)

    def _merge(self, result: SearchResult, others, checker, t0, trees=None) -> SearchResult:
        if trees:
            self.last_trees = {fg: t.poses[: t.count].copy() for fg, t in trees.items()}
        info = dict(result.info)
        info.update(
            expansions=result.expansions + sum(o.expansions for o in others),
            poses_checked=checker.n_checked,
            exact_checks=checker.n_exact,
            search_time=time.perf_counter() - t0,
        )
        return SearchResult(result.status, result.path, info["expansions"], result.message, info)

    def _run(
        self, start, goal, from_goal, root_clear, margin, ds, checker, deadline, t0, trees, cfg
    ):
        """One search rooted at the goal (``from_goal``) or the start: a generator that yields
        the number of expansions done since the last yield and returns a SearchResult."""
        v = self.vehicle
        root, target = (goal, start) if from_goal else (start, goal)
        info = {"margin": margin, "from_goal": from_goal, "sample_step": ds}
        grid, (gx0, gy0, ghr, gnx, gny) = self._heuristic_grid(target, root, margin)

        def h2d(p):
            ix = np.minimum(np.maximum(((p[..., 0] - gx0) / ghr).astype(np.int64), 0), gnx - 1)
            iy = np.minimum(np.maximum(((p[..., 1] - gy0) / ghr).astype(np.int64), 0), gny - 1)
            return grid[iy, ix]

        if not math.isfinite(float(h2d(root))):
            info["reason"] = "no corridor"
            if False:  # a generator even when it returns at once
                yield 0
            return SearchResult(
                PlanStatus.NO_COARSE_PATH,
                None,
                0,
                "no corridor connects start and goal (grid search for the rear-axle point)",
                info,
            )

        prims, prim_phi, prim_dir = self._primitives(ds)
        n_samp = prims.shape[1]
        seg_len = cfg.step / n_samp
        real_sign = -1 if from_goal else 1  # real gear = real_sign * search gear
        per_m = np.where(prim_dir * real_sign < 0, cfg.reverse_cost, 1.0) + cfg.steer_cost * (
            np.abs(prim_phi) / v.phi_max
        )
        min_samples = max(1, math.ceil(cfg.min_step / seg_len - 1e-9))
        # where the car is tight (fine cells): short primitives, finely sampled
        prims_f, phi_f, dir_f = self._primitives(
            cfg.fine_sample_step, cfg.fine_step, cfg.fine_n_steer
        )
        per_m_f = np.where(dir_f * real_sign < 0, cfg.reverse_cost, 1.0) + cfg.steer_cost * (
            np.abs(phi_f) / v.phi_max
        )
        coarse_set = (prims, prim_phi, prim_dir, per_m, cfg.step / n_samp, min_samples)
        fine_set = (prims_f, phi_f, dir_f, per_m_f, cfg.fine_step / prims_f.shape[1], 2)
        stages = self._staging(target, checker)

        res = cfg.xy_resolution
        nb = cfg.heading_bins
        bin_w = 2.0 * math.pi / nb

        fres = cfg.fine_xy_resolution
        fnb = cfg.fine_heading_bins
        fbin_w = 2.0 * math.pi / fnb

        def keys(p):
            """Cell keys (even), or fine-cell keys (odd) where the car is tight."""
            p = np.atleast_2d(p)
            if cfg.tight_clearance <= 0.0:
                tight = np.zeros(p.shape[0], dtype=bool)
            else:
                tight = checker.tight(p, cfg.tight_clearance)
            ix = np.floor(p[:, 0] / res).astype(np.int64)
            iy = np.floor(p[:, 1] / res).astype(np.int64)
            it = np.floor(np.mod(p[:, 2], 2.0 * math.pi) / bin_w).astype(np.int64) % nb
            coarse = ((ix + 100_000) * 200_003 + (iy + 100_000)) * nb + it
            fx = np.floor(p[:, 0] / fres).astype(np.int64)
            fy = np.floor(p[:, 1] / fres).astype(np.int64)
            ft = np.floor(np.mod(p[:, 2], 2.0 * math.pi) / fbin_w).astype(np.int64) % fnb
            fine = ((fx + 1_000_000) * 2_000_003 + (fy + 1_000_000)) * fnb + ft
            return np.where(tight, 2 * fine + 1, 2 * coarse)

        w = cfg.heuristic_weight
        tx, ty = float(target[0]), float(target[1])

        def motion_cost(parent: _Node, d: int, phi: float, length: float) -> float:
            c = length * (
                (cfg.reverse_cost if d * real_sign < 0 else 1.0)
                + cfg.steer_cost * abs(phi) / v.phi_max
            )
            if parent.direction != 0 and d != parent.direction:
                c += cfg.gear_change_cost
            return c + cfg.steer_change_cost * abs(phi - parent.phi) / v.phi_max

        tree = _Tree()
        trees[from_goal] = tree
        nodes: list[_Node] = tree.nodes
        heap: list = []
        best_g: dict[int, float] = {}
        closed: set[int] = set()
        counter = 0

        def push(node: _Node) -> None:
            nonlocal counter
            tree.add(node)
            best_g[node.key] = node.g
            heapq.heappush(heap, (node.g + w * node.h, counter, len(nodes) - 1))
            counter += 1

        h0 = max(float(h2d(root)), math.hypot(root[0] - tx, root[1] - ty))
        push(_Node(root.copy(), 0.0, h0, -1, 0, 0.0, 0.0, int(keys(root)[0])))
        if root_clear < 0.5 and cfg.shuffle_moves > 0:
            self._shuffle_seeds(nodes, push, checker, ds, motion_cost, keys, h2d, target)
        expansions = 0
        attempts = 0
        last_near = -1
        near_failures = 0
        status = PlanStatus.NO_COARSE_PATH
        message = "search space exhausted"
        info["reason"] = "exhausted"
        rs_r2 = cfg.rs_heuristic_radius**2
        while heap:
            _, _, ni = heapq.heappop(heap)
            node = nodes[ni]
            if node.key in closed:
                continue
            if not node.rs_done:
                node.rs_done = True
                dx, dy = node.pose[0] - tx, node.pose[1] - ty
                # (no Reeds-Shepp heuristic where the car is boxed in: odd keys)
                if not (node.key & 1) and dx * dx + dy * dy < rs_r2:
                    h_rs = rs_length_one(node.pose, target, self.radius)
                    if h_rs > node.h + 1e-9:
                        node.h = h_rs
                        heapq.heappush(heap, (node.g + w * h_rs, counter, ni))
                        counter += 1
                        continue
            closed.add(node.key)
            expansions += 1
            if expansions % cfg.slice_expansions == 0:
                yield cfg.slice_expansions
            if time.perf_counter() > deadline:
                status = PlanStatus.TIMEOUT
                message = f"time budget hit after {expansions} expansions"
                break
            if expansions > cfg.max_expansions:
                message = f"expansion limit {cfg.max_expansions} reached"
                info["reason"] = "expansion_limit"
                break
            # ------------------------------------------------ analytic expansion
            d_t = math.hypot(node.pose[0] - tx, node.pose[1] - ty)
            periodic = (expansions - 1) % cfg.analytic_every == 0
            # near the target every expansion tries, backing off while attempts keep failing
            near_turn = expansions - last_near >= 1 + near_failures // 8
            path = None
            if (
                (periodic or (d_t < cfg.analytic_radius and near_turn))
                and not (node.key & 1)
                and (float(h2d(node.pose)) <= cfg.analytic_detour * d_t + 2.0 * ghr)
            ):
                attempts += 1
                if d_t < cfg.analytic_radius:
                    last_near = expansions
                    near_failures += 1
                conn = self._connect(node, stages, checker, ds, real_sign)
                if conn is not None:
                    path = self._assemble(nodes, ni, conn, target, from_goal, ds)
            if path is None and (not from_goal) in trees and not (node.key & 1):
                other = trees[not from_goal]
                bridge = self._connect_trees(node, other, checker, ds, real_sign, periodic)
                if bridge is not None:
                    rs_path, j = bridge
                    pieces = self._chain(nodes, ni, ds) + self._rs_pieces(rs_path, ds)
                    pieces += self._reversed(self._chain(other.nodes, j, ds))
                    path = self._close(pieces, target, from_goal)
                    info["bridged"] = True
            if path is not None:
                info.update(expansions=expansions, analytic_attempts=attempts, nodes=len(nodes))
                self.last_tree = np.array([n.pose for n in nodes])
                return SearchResult(PlanStatus.OK, path, expansions, "", info)
            # ------------------------------------------------ expand
            x, y, th = node.pose
            c, s = math.cos(th), math.sin(th)
            pr, p_phi, p_dir, p_cost, seg_len, min_n = fine_set if node.key & 1 else coarse_set
            n_pr, n_samp = pr.shape[0], pr.shape[1]
            wp = np.empty_like(pr)
            wp[..., 0] = x + c * pr[..., 0] - s * pr[..., 1]
            wp[..., 1] = y + s * pr[..., 0] + c * pr[..., 1]
            wp[..., 2] = th + pr[..., 2]
            if node.key & 1:  # boxed in: the pre-test decides nothing, go exact at once
                hit = np.zeros((n_pr, n_samp), dtype=bool)
                und = np.ones((n_pr, n_samp), dtype=bool)
            else:
                hit, und = checker.classify(wp.reshape(-1, 3))
                hit = hit.reshape(n_pr, n_samp)
                und = und.reshape(n_pr, n_samp)
            # only samples before a primitive's first certain hit can matter
            first_hit = np.where(hit.any(axis=1), np.argmax(hit, axis=1), n_samp)
            und &= np.arange(n_samp)[None, :] < first_hit[:, None]
            certain = hit.copy()
            stride = max(1, int(ds / seg_len + 1e-9))  # checkpoints at most ds apart
            if stride > 1 and n_samp > stride:
                # fine primitives: exact test every ds (as the coarse ones are), then
                # only between the last free and the first colliding checkpoint
                idx = np.arange(n_samp)
                ck_mask = ((idx % stride) == stride - 1) | (idx == n_samp - 1)
                u1 = und & ck_mask[None, :]
                if np.any(u1):
                    hit[u1] = checker.exact(wp[u1])
                hc = hit & ck_mask[None, :]
                first_c = np.where(hc.any(axis=1), np.argmax(hc, axis=1), n_samp)
                first_any = np.minimum(first_c, first_hit)
                # last checkpoint strictly before the first known collision
                last_ck = ((first_any + 1) // stride) * stride - 1
                last_ck = np.where(last_ck >= first_any, last_ck - stride, last_ck)
                u2 = und & (idx[None, :] > last_ck[:, None]) & (idx[None, :] < first_any[:, None])
                u2 &= ~ck_mask[None, :]
                if np.any(u2):
                    hit[u2] = checker.exact(wp[u2])
                # samples between free checkpoints count as free (spacing <= ds)
                hit &= ck_mask[None, :] | (idx[None, :] > last_ck[:, None])
                hit |= certain
            elif np.any(und):
                hit[und] = checker.exact(wp[und])
            n_free = np.where(hit.any(axis=1), np.argmax(hit, axis=1), n_samp)
            ok = np.nonzero(n_free >= min_n)[0]
            if len(ok) == 0:
                continue
            used = n_free[ok]
            ends_ = wp[ok, used - 1]
            lengths = used * seg_len
            ck = keys(ends_)
            hh = np.maximum(h2d(ends_), np.hypot(ends_[:, 0] - tx, ends_[:, 1] - ty))
            g_new = node.g + p_cost[ok] * lengths
            tight_node = bool(node.key & 1)
            if tight_node:  # in tight places, prefer moves that gain clearance
                clr = checker.clearance_estimate(ends_)
                hh = hh + cfg.tight_pull * np.maximum(0.0, cfg.tight_clearance - clr)
            if node.direction != 0:
                gc = cfg.tight_gear_change_cost if tight_node else cfg.gear_change_cost
                g_new = g_new + gc * (p_dir[ok] != node.direction)
            g_new = g_new + cfg.steer_change_cost * np.abs(p_phi[ok] - node.phi) / v.phi_max
            for j, p_idx in enumerate(ok.tolist()):
                k = int(ck[j])
                if k in closed:
                    continue
                gj = float(g_new[j])
                hj = float(hh[j])
                if not math.isfinite(hj) or gj >= best_g.get(k, math.inf):
                    continue
                push(
                    _Node(
                        ends_[j].copy(),
                        gj,
                        hj,
                        ni,
                        int(p_dir[p_idx]),
                        float(p_phi[p_idx]),
                        float(lengths[j]),
                        k,
                    )
                )
        info.update(expansions=expansions, analytic_attempts=attempts, nodes=len(nodes))
        self.last_tree = np.array([n.pose for n in nodes])
        return SearchResult(status, None, expansions, message, info)

    # ---------------------------------------------------------------- tight starts
    def _shuffle_seeds(self, nodes, push, checker, ds, motion_cost, keys, h2d, target):
        """Seed the search with back-and-forth manoeuvres out of a tight root.

        Four sequences (turning either way, first gear forward or backward) alternate full
        steer forward and the opposite full steer backward — both turn the car the same way —
        each move driven until the car would touch (at most ``shuffle_length``).
        """
        cfg, v = self.config, self.vehicle
        s = np.arange(1, max(2, math.ceil(cfg.shuffle_length / ds)) + 1) * ds
        s = s[s <= cfg.shuffle_length + 1e-9]
        tx, ty = float(target[0]), float(target[1])
        for turn in (1, -1):
            for first in (1, -1):
                parent = 0
                gear = first
                stalls = 0
                for _ in range(cfg.shuffle_moves):
                    phi = turn * gear * v.phi_max
                    par = nodes[parent]
                    poses = _arc(par.pose, phi, gear, s, v.wheelbase)
                    coll = checker.collides(poses)
                    n_free = int(np.argmax(coll)) if coll.any() else len(s)
                    gear = -gear
                    if n_free * ds < cfg.min_step:
                        stalls += 1
                        if stalls >= 2:
                            break
                        continue
                    stalls = 0
                    end = poses[n_free - 1]
                    length = float(s[n_free - 1])
                    g = par.g + motion_cost(par, -gear, phi, length)
                    h = max(float(h2d(end)), math.hypot(end[0] - tx, end[1] - ty))
                    if not math.isfinite(h):
                        break
                    push(_Node(end.copy(), g, h, parent, -gear, phi, length, int(keys(end)[0])))
                    parent = len(nodes) - 1

    # ---------------------------------------------------------------- analytic expansion
    def _staging(self, target: np.ndarray, checker: CarChecker):
        """Targets of the connection: the target itself and collision-free poses straight
        ahead of or behind it (offset d along its heading, with a free straight to it)."""
        out = [(target.copy(), 0.0)]
        c, s = math.cos(target[2]), math.sin(target[2])
        step = 0.05
        for sign in (1.0, -1.0):
            for d in self.config.staging_offsets:
                n = max(1, math.ceil(d / step))
                t = np.linspace(0.0, d, n + 1)[1:] * sign
                poses = np.stack(
                    [target[0] + t * c, target[1] + t * s, np.full_like(t, target[2])], -1
                )
                if checker.any_collides(poses):
                    break
                out.append((poses[-1].copy(), sign * d))
        return out

    def _connect(
        self,
        node: _Node,
        stages,
        checker: CarChecker,
        ds: float,
        real_sign: int,
        bridge: bool = False,
    ):
        """Try Reeds-Shepp connections from ``node`` to the target or a staging pose.

        The candidates are ranked by the search's cost (travel, reversing, steering, steering
        changes, gear changes including those at both joints) and the best
        ``analytic_candidates`` are collision-checked, all of them in one pre-test. A candidate
        with a gear change next to a stretch shorter than ``min_stretch`` (counting the node's
        own last move, the staging straight and, unless ``bridge``, the end at the target) is
        not taken: the search goes on for a cleaner connection.
        """
        cfg, v = self.config, self.vehicle
        goals = np.stack([st[0] for st in stages])
        batch = rs_batch(node.pose, goals, self.radius)
        ln = batch.lengths  # (W, T, 5)
        a = np.abs(ln)
        sign = np.sign(ln)
        turns = batch.turns[:, None, :]
        cost = np.sum(a * np.where(sign * real_sign < 0, cfg.reverse_cost, 1.0), axis=2)
        cost = cost + cfg.steer_cost * np.sum(a * (turns != 0), axis=2)
        shape = ln.shape[:2]
        last = np.full(shape, float(node.direction))
        last_phi = np.full(shape, node.phi)
        run = np.full(shape, node.length if node.direction != 0 else 0.0)
        shortest = np.full(shape, np.inf)  # shortest stretch next to a gear change
        cusps = np.zeros(shape)
        steer_change = np.zeros(shape)
        for k in range(5):
            ak = a[..., k]
            sk = np.where(ak > 1e-9, sign[..., k], 0.0)
            nz = sk != 0
            new = nz & (last != 0) & (sk != last)
            cusps += new
            shortest = np.where(new, np.minimum(shortest, run), shortest)
            run = np.where(nz, np.where(new, ak, run + ak), run)
            phk = turns[..., k] * v.phi_max
            steer_change += np.where(nz, np.abs(phk - last_phi), 0.0)
            last_phi = np.where(nz, phk, last_phi)
            last = np.where(nz, sk, last)
        offs = np.array([st[1] for st in stages])[None, :]
        sdir = -np.sign(offs)  # gear of the staging straight into the target
        staged = offs != 0
        new = staged & (last != 0) & (sdir != last)
        cusps += new
        shortest = np.where(new, np.minimum(shortest, run), shortest)
        run = np.where(staged, np.where(new, np.abs(offs), run + np.abs(offs)), run)
        steer_change += np.where(staged, np.abs(last_phi), 0.0)
        if not bridge:
            shortest = np.where(cusps > 0, np.minimum(shortest, run), shortest)
        cost = cost + np.abs(offs) * np.where(sdir * real_sign < 0, cfg.reverse_cost, 1.0)
        cost = cost + cfg.gear_change_cost * cusps
        cost = cost + cfg.steer_change_cost * steer_change / v.phi_max
        cost = np.where(np.isnan(cost) | (shortest < cfg.min_stretch - 1e-9), np.inf, cost)
        n_t = ln.shape[1]
        order = np.argsort(cost, axis=None)[: cfg.analytic_candidates]
        order = order[np.isfinite(cost.flat[order])]
        if len(order) == 0:
            return None
        which = np.stack(np.divmod(order, n_t), -1)
        poses, owner = batch.sample_many(which, ds)
        hit, undecided = checker.classify(poses)
        bad = np.zeros(len(which), dtype=bool)
        np.logical_or.at(bad, owner, hit)
        u = undecided & ~bad[owner]
        if np.any(u):  # one exact call for every candidate still in the running
            np.logical_or.at(bad, owner[u], checker.exact(poses[u]))
        for r in np.nonzero(~bad)[0].tolist():
            wi, ti = int(which[r, 0]), int(which[r, 1])
            path = batch.path(wi, ti)
            e = path.end
            if math.hypot(e[0] - goals[ti, 0], e[1] - goals[ti, 1]) > 1e-6:
                continue
            return path, stages[ti]
        return None

    # ---------------------------------------------------------------- path assembly
    def _chain(self, nodes, ni, ds):
        """Pieces (poses incl. their first, search gear, steer) from the root to node ``ni``."""
        v = self.vehicle
        chain = []
        while ni > 0:
            chain.append(ni)
            ni = nodes[ni].parent
        chain.reverse()
        pieces = []
        for k in chain:
            nd = nodes[k]
            par = nodes[nd.parent]
            n = max(1, math.ceil(nd.length / ds - 1e-9))
            s = np.arange(1, n + 1) / n * nd.length
            wp = _arc(par.pose, nd.phi, nd.direction, s, v.wheelbase)
            wp[-1] = nd.pose
            pieces.append((np.vstack([par.pose[None], wp]), nd.direction, nd.phi))
        return pieces

    def _rs_pieces(self, rs_path: RSPath, ds):
        pieces = []
        pose = np.asarray(rs_path.start, dtype=float)
        for seg in rs_path.segments:
            sub = RSPath(tuple(pose), (seg,), rs_path.radius)
            p = sub.sample(ds)[0]
            pieces.append(
                (p, 1 if seg.length > 0 else -1, float(int(seg.turn)) * self.vehicle.phi_max)
            )
            pose = p[-1]
        return pieces

    @staticmethod
    def _reversed(pieces):
        """The same motion driven backwards in time (order, poses and gears reversed)."""
        return [(p[::-1].copy(), -d, phi) for p, d, phi in reversed(pieces)]

    def _close(self, pieces, target, from_goal):
        """Snap the end onto ``target`` exactly, orient start -> goal, build the CoarsePath."""
        end = pieces[-1][0]
        end[-1, :2] = target[:2]
        end[-1, 2] = end[-1, 2] + float(wrap_angle(target[2] - end[-1, 2]))
        root = pieces[0][0][0].copy()
        if from_goal:
            pieces = self._reversed(pieces)
        return self._finish(pieces, self.vehicle, target if from_goal else root)

    def _assemble(self, nodes, ni, conn, target, from_goal, ds):
        """Root -> node (primitives) -> Reeds-Shepp -> staging straight -> target."""
        pieces = self._chain(nodes, ni, ds)
        rs_path, (_, offset) = conn
        pieces += self._rs_pieces(rs_path, ds)
        if offset != 0.0:
            n = max(1, math.ceil(abs(offset) / ds - 1e-9))
            last = pieces[-1][0][-1]
            t = np.linspace(0.0, 1.0, n + 1)[:, None]
            sp = last[None] + t * (np.append(target[:2], last[2]) - last)[None]
            sp[:, 2] = last[2]
            pieces.append((sp, int(-np.sign(offset)), 0.0))
        return self._close(pieces, target, from_goal)

    def _connect_trees(self, node, other, checker, ds, real_sign, periodic=True):
        """Reeds-Shepp connection from ``node`` to one of the other search's nearest nodes
        (in position and heading). Tried when ``periodic`` or when a node of the other search
        is within ``bridge_close`` in that pose metric."""
        cfg = self.config
        n_other = other.count
        if n_other < 2:
            return None
        op = other.poses[:n_other]
        d2 = (op[:, 0] - node.pose[0]) ** 2 + (op[:, 1] - node.pose[1]) ** 2
        near = np.nonzero(d2 < cfg.bridge_radius**2)[0]
        if len(near) == 0:
            return None
        # nearest in pose: position and heading (a turn of dtheta costs about r dtheta)
        dth = (op[near, 2] - node.pose[2] + math.pi) % (2.0 * math.pi) - math.pi
        score = d2[near] + (self.radius * dth) ** 2
        if not periodic and score.min() > cfg.bridge_close**2:
            return None
        near = near[np.argsort(score)[: cfg.bridge_candidates]]
        stages = [(op[j].copy(), 0.0) for j in near]
        conn = self._connect(node, stages, checker, ds, real_sign, bridge=True)
        if conn is None:
            return None
        path, (pose, _) = conn
        j = int(near[[k for k, st in enumerate(stages) if st[0] is pose][0]])
        return path, j

    # ---------------------------------------------------------------- post-processing
    def _postprocess(self, result: SearchResult, deadline: float) -> SearchResult:
        """Reeds-Shepp shortcuts on a found path (see :meth:`_shortcut_pass`): sweeps that
        merge back-and-forth shuffles (fewer gear changes) while they find any, then sweeps
        that shorten the path and smooth zig-zag steering.

        Deterministic: the work is bounded by ``shortcut_evaluations`` trials, never by the
        clock; passing ``deadline`` turns the result into TIMEOUT (no path).
        """
        cfg = self.config
        path = result.path
        if cfg.shortcut_time <= 0 or cfg.shortcut_evaluations <= 0 or path is None:
            return result
        if path.n_gear_changes > cfg.shortcut_max_cusps:
            return result
        chk = CarChecker(self.omap, self.field, self.vehicle, result.info["margin"])
        ds = result.info["sample_step"]
        budget = cfg.shortcut_evaluations
        gc0, len0 = path.n_gear_changes, path.length
        sweeps = [True] * cfg.shortcut_passes + [False] * cfg.smooth_passes
        while sweeps:
            merge = sweeps.pop(0)
            if budget <= 0:
                break
            if merge and path.n_gear_changes == 0:
                continue
            m = len(path)
            knots = {0, m - 1, *path.gear_changes}
            if cfg.smooth_steering:
                f = path.phi
                knots.update((np.nonzero(f[1:-1] != f[:-2])[0] + 1).tolist())
            spacing = cfg.shortcut_spacing if merge else cfg.smooth_spacing
            if spacing > 0:  # and points along the stretches
                marks = np.arange(0.0, path.s[-1], spacing)
                knots.update(np.searchsorted(path.s, marks).tolist())
            knots = sorted(k for k in knots if 0 <= k <= m - 1)
            out = self._shortcut_pass(path, knots, chk, ds, deadline, budget, merge)
            if out is None:
                info = dict(result.info)
                info["reason"] = "timeout"
                return SearchResult(
                    PlanStatus.TIMEOUT,
                    None,
                    result.expansions,
                    "time budget hit while shortening the path",
                    info,
                )
            new, used = out
            budget -= used
            if new is path:  # this kind of sweep has nothing more to give
                sweeps = [k for k in sweeps if k != merge]
            path = new
        info = dict(result.info)
        info["shortcut_evaluations"] = cfg.shortcut_evaluations - budget
        if path is result.path:
            return SearchResult(result.status, path, result.expansions, result.message, info)
        info["gear_changes_before_shortcut"] = gc0
        info["length_before_shortcut"] = len0
        fit = self.omap.discs_fit(path.poses, self.vehicle, 2)
        path = CoarsePath(path.poses, path.directions, path.phi, path.s, fit)
        return SearchResult(result.status, path, result.expansions, result.message, info)

    def _rs_costs(self, ln: np.ndarray, turns: np.ndarray, before, after, min_run) -> tuple:
        """Search cost of Reeds-Shepp words spliced into a path.

        ``ln`` (W, T, 5): signed segment lengths of W words to T targets; ``turns`` (W, 5):
        their turn signs. ``before``: (gear, steer, length of the same-gear run that ends at
        the joint) of the motion before the start, or None at the path's start. ``after``:
        arrays (T,) of the same for the motion after each target (gear 0: the path's end).
        A word that leaves a stretch shorter than ``min_run`` (T,) beside a gear change
        costs inf. Returns the costs (W, T) and the gear changes (W, T), joints included.
        """
        cfg, v = self.config, self.vehicle
        a_gear, a_phi, a_run = after
        a = np.abs(ln)
        sign = np.sign(ln)
        nz = a > 1e-9
        tk = turns[:, None, :]
        per_m = np.where(sign < 0, cfg.reverse_cost, 1.0) + cfg.steer_cost * (tk != 0)
        cost = np.sum(a * per_m, 2)
        shape = ln.shape[:2]
        last_d = np.full(shape, float(before[0]) if before else 0.0)
        last_phi = np.full(shape, float(before[1]) if before else np.nan)
        run = np.full(shape, float(before[2]) if before else 0.0)
        shortest = np.full(shape, np.inf)
        cusps = np.zeros(shape, dtype=int)
        for k in range(5):
            z = nz[..., k]
            new = z & (last_d != 0) & (sign[..., k] != last_d)
            cusps += new
            shortest = np.where(new, np.minimum(shortest, run), shortest)
            run = np.where(z, np.where(new, a[..., k], run + a[..., k]), run)
            pk = tk[..., k] * v.phi_max
            dphi = np.where(z & np.isfinite(last_phi), np.abs(pk - last_phi), 0.0)
            cost = cost + cfg.steer_change_cost * dphi / v.phi_max
            last_d = np.where(z, sign[..., k], last_d)
            last_phi = np.where(z, pk, last_phi)
        has = (a_gear != 0)[None, :]
        new = has & (last_d != 0) & (last_d != a_gear[None, :])
        cusps += new
        end_run = np.where(new, np.minimum(run, a_run[None, :]), run)
        # the run into the target counts where it borders a gear change (or ends the path)
        border = new | (~has & (cusps > 0))
        shortest = np.where(border, np.minimum(shortest, end_run), shortest)
        dphi = np.where(has & np.isfinite(last_phi), np.abs(a_phi[None, :] - last_phi), 0.0)
        cost = cost + cfg.steer_change_cost * dphi / v.phi_max + cfg.gear_change_cost * cusps
        ok = np.all(np.isfinite(ln), axis=2) & nz.any(axis=2)
        ok &= shortest >= min_run[None, :] - 1e-9
        return np.where(ok, cost, np.inf), cusps

    def _shortcut_pass(self, path: CoarsePath, knots, chk, ds, deadline, budget, merge=False):
        """One greedy sweep over ``knots`` (sample indices, increasing).

        From each knot every Reeds-Shepp word to each of the next ``shortcut_window`` knots
        (within ``shortcut_reach`` of travel) is costed as the search costs motion (travel,
        reversing, steering, steering changes, gear changes, the joints with the neighbouring
        motions included); a word may not leave a stretch shorter than ``min_stretch`` beside
        a gear change (nor shorter than the stretches it replaces). The
        ``shortcut_candidates`` words that save the most (at least ``shortcut_min_saving``)
        over the stretch they would replace are collision-checked, most-saving first, 16 at
        a time (a trial), and the first free one is spliced in; the sweep goes on from its
        end. With ``merge`` only words with fewer gear changes than the stretch they replace
        count.

        Returns ``(path, trials used)`` (``path`` itself when nothing improves), or None when
        ``deadline`` passes. The path returned has no disc-fit record yet (see
        :meth:`_postprocess`).
        """
        cfg, v = self.config, self.vehicle
        P, D, S, F = path.poses, path.directions, path.s, path.phi
        m = len(path)
        seg = np.diff(S)
        per_m = np.where(D[:-1] < 0, cfg.reverse_cost, 1.0)
        per_m = per_m + cfg.steer_cost * np.abs(F[:-1]) / v.phi_max
        chg = np.zeros(m)
        chg[1 : m - 1] = cfg.steer_change_cost * np.abs(np.diff(F[:-1])) / v.phi_max
        chg[1 : m - 1] += cfg.gear_change_cost * (D[1 : m - 1] != D[: m - 2])
        cum_len = np.concatenate([[0.0], np.cumsum(seg * per_m)])
        cum_chg = np.concatenate([[0.0], np.cumsum(chg)])
        flip = np.zeros(m, dtype=int)  # a gear change at sample k
        flip[1 : m - 1] = D[1 : m - 1] != D[: m - 2]
        cum_flip = np.concatenate([[0], np.cumsum(flip)])
        # the stretch (run of one gear) of each interval: its first and last sample
        cuts = np.array([0, *path.gear_changes, m - 1])
        sid = np.searchsorted(cuts, np.arange(m - 1), side="right") - 1
        run_lo, run_hi = cuts[sid], cuts[sid + 1]
        run_len = S[run_hi] - S[run_lo]
        cusped = len(path.gear_changes) > 0
        n = len(knots)
        kn = np.asarray(knots)
        # every pair of knots at most shortcut_window apart (and within reach); a pair can
        # only gain when the stretch costs more than the shortest Reeds-Shepp length (a
        # lower bound on any word's cost), all pairs in one vectorised call
        gap = np.arange(2, max(3, min(n, cfg.shortcut_window + 1)))
        ii, gg = np.meshgrid(np.arange(n), gap, indexing="ij")
        jj = ii + gg
        inside = jj < n
        jj = np.minimum(jj, n - 1)
        ka, kb = kn[ii], kn[jj]
        inside &= S[kb] - S[ka] <= cfg.shortcut_reach
        bound = np.full(ii.shape, -np.inf)
        if np.any(inside):
            lo = rs_length(P[ka[inside]], P[kb[inside]], self.radius)
            orig_ab = cum_len[kb[inside]] - cum_len[ka[inside]]
            orig_ab = orig_ab + cum_chg[kb[inside] + 1] - cum_chg[ka[inside]]
            bound[inside] = orig_ab - lo
        promising = bound > max(cfg.shortcut_min_saving, 1e-6)
        pieces = []
        changed = False
        used = 0
        i = 0
        while i < n - 1:
            if time.perf_counter() > deadline:
                return None
            a = knots[i]
            taken = None
            js = (i + gap[promising[i]]).tolist()
            if js and used < budget:
                bs = np.array([knots[j] for j in js])
                before = None
                if a > 0:
                    before = (int(D[a - 1]), float(F[a - 1]), float(S[a] - S[run_lo[a - 1]]))
                batch = rs_batch(P[a], P[bs], self.radius)
                bl = bs < m - 1
                after = (
                    np.where(bl, D[np.minimum(bs, m - 2)], 0),
                    F[bs],
                    S[run_hi[np.minimum(bs, m - 2)]] - S[bs],
                )
                orig = cum_len[bs] - cum_len[a] + cum_chg[bs + 1] - cum_chg[a]
                # no new stretch shorter than min_stretch, nor than those it replaces
                if cusped:  # the shortest stretch over intervals a - 1 .. b
                    lo = max(0, a - 1)
                    floor = np.minimum.accumulate(run_len[lo:])[np.minimum(bs, m - 2) - lo]
                else:
                    floor = np.full(len(bs), math.inf)
                cost, cusps = self._rs_costs(
                    batch.lengths, batch.turns, before, after, np.minimum(cfg.min_stretch, floor)
                )
                good = np.isfinite(cost)
                if merge:
                    good &= cusps < (cum_flip[bs + 1] - cum_flip[a])[None, :]
                save = np.where(good, orig[None, :] - cost, -1e300)  # (W, T)
                # the three most-saving distinct words to each knot (the word table repeats
                # some paths), then the most-saving of those
                order = np.argsort(-save, axis=0, kind="stable")
                vals = np.take_along_axis(save, order, axis=0)
                dup = np.zeros_like(vals, dtype=bool)
                dup[1:] = np.abs(np.diff(vals, axis=0)) < 1e-9
                pick = ~dup & (np.cumsum(~dup, axis=0) <= 3)
                keep = np.zeros_like(save, dtype=bool)
                np.put_along_axis(keep, order, pick, axis=0)
                save = np.where(keep, save, -1e300)
                flat = np.argsort(-save, axis=None, kind="stable")[: cfg.shortcut_candidates]
                flat = flat[save.flat[flat] > max(cfg.shortcut_min_saving, 1e-6)]
                for c0 in range(0, len(flat), _CHECK_CHUNK):  # most-saving first, in chunks
                    if used >= budget or taken is not None:
                        break
                    used += 1
                    chunk = flat[c0 : c0 + _CHECK_CHUNK]
                    which = np.stack(np.unravel_index(chunk, save.shape), -1)
                    # most candidates collide somewhere: a sparse pre-test drops them cheaply
                    poses, owner = batch.sample_many(which, _SPARSE_STEP)
                    hit, _ = chk.classify(poses)
                    gone = np.zeros(len(which), dtype=bool)
                    np.logical_or.at(gone, owner, hit)
                    which = which[~gone]
                    if len(which) == 0:
                        continue
                    poses, owner = batch.sample_many(which, ds)
                    hit, und = chk.classify(poses)
                    bad = np.zeros(len(which), dtype=bool)
                    np.logical_or.at(bad, owner, hit)
                    u = und & ~bad[owner]
                    if np.any(u):
                        np.logical_or.at(bad, owner[u], chk.exact(poses[u]))
                    for r in np.nonzero(~bad)[0].tolist():
                        w, t = int(which[r, 0]), int(which[r, 1])
                        rs = batch.path(w, t)
                        b = int(bs[t])
                        e = rs.end
                        if math.hypot(e[0] - P[b, 0], e[1] - P[b, 1]) < 1e-6:
                            taken = (js[t], rs)
                            break
            if taken is not None:
                j, rs = taken
                pieces += self._rs_pieces(rs, ds)
                changed = True
                i = j
            else:
                b = knots[i + 1]
                for k in range(a, b):
                    pieces.append((P[k : k + 2].copy(), int(D[k]), float(F[k])))
                i += 1
        if not changed:
            return path, used
        end = pieces[-1][0]
        end[-1, :2] = P[-1, :2]
        end[-1, 2] = end[-1, 2] + float(wrap_angle(P[-1, 2] - end[-1, 2]))
        return self._finish(pieces, v, P[0].copy(), fit=False), used

    def _finish(self, pieces, v: VehicleParams, start: np.ndarray, fit=True) -> CoarsePath:
        """The path through ``pieces`` from ``start``; ``fit=False`` skips the disc-fit record
        (all False) for intermediate paths."""
        poses = [pieces[0][0][:1]]
        dirs, phis = [], []
        for p, d, phi in pieces:
            if len(p) < 2:
                continue
            poses.append(p[1:])
            dirs.append(np.full(len(p) - 1, d))
            phis.append(np.full(len(p) - 1, phi))
        P = np.concatenate(poses)
        P[:, 2] = np.unwrap(P[:, 2])
        # the first pose is the start exactly (a search from the goal ends there within
        # rounding and a multiple of 2 pi)
        P[:, 2] += start[2] - P[0, 2]
        P[0] = start
        d = np.concatenate(dirs)
        ph = np.concatenate(phis)
        d = np.append(d, d[-1])
        ph = np.append(ph, ph[-1])
        s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(P[:, 0]), np.diff(P[:, 1])))])
        fit = self.omap.discs_fit(P, v, 2) if fit else np.zeros(len(P), dtype=bool)
        return CoarsePath(P, d, ph, s, fit)


def hybrid_astar(
    scenario: Scenario,
    vehicle: VehicleParams | None = None,
    config: HybridAStarConfig | None = None,
    deadline: float | None = None,
) -> SearchResult:
    """One search from ``scenario.start`` to ``scenario.goal`` (see :class:`HybridAStar`)."""
    return HybridAStar(scenario, vehicle, config).search(deadline=deadline)
