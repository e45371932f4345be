"""Exact geometry: the car rectangle, covering discs, obstacle maps and trajectory verification.

The core is a vectorised, exact test of oriented rectangles against polygon obstacles (convex
or not) and the planning region: a rectangle meets a polygon iff an edge of the polygon meets
the rectangle (slab clipping of each edge in the rectangle's frame) or the rectangle lies
inside the polygon (crossing-number test of one of its points). Distances between disjoint
shapes are the minimum over vertex-to-edge distances both ways, which is exact for polygons.

The same routines serve the hybrid A* (the car at many poses), Algorithm 1 (trial boxes at a
distance ``R_C`` from the obstacles is the same as missing the dilated map), and the final
verification of a trajectory at samples no more than 2 cm of travel apart.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from ._numeric import unique
from .datatypes import Scenario, Trajectory
from .vehicle import VehicleParams

__all__ = [
    "ObstacleMap",
    "obstacle_map",
    "VerifyReport",
    "car_corners",
    "disc_centres",
    "rect_corners",
    "verify_trajectory",
    "dilated_obstacles",
    "CHUNK",
    "clip_segments",
]

CHUNK = 256  # rectangles per vectorised batch (bounds memory at CHUNK x edges)
_PRUNE_RADII = (2.0, 6.0, 18.0)  # m: clearance queries look at features this close first (exact)


# ------------------------------------------------------------------------- shapes of the car
def rect_corners(frames: np.ndarray, extents: np.ndarray) -> np.ndarray:
    """Corners (..., 4, 2), counter-clockwise, of rectangles given in local frames.

    ``frames[..., 3]`` = (x, y, heading) of each rectangle's frame; ``extents[..., 4]`` =
    (x_lo, x_hi, y_lo, y_hi) along the frame's axes.
    """
    frames = np.asarray(frames, dtype=float)
    ext = np.broadcast_to(np.asarray(extents, dtype=float), frames.shape[:-1] + (4,))
    c, s = np.cos(frames[..., 2]), np.sin(frames[..., 2])
    lx = np.stack([ext[..., 0], ext[..., 1], ext[..., 1], ext[..., 0]], axis=-1)
    ly = np.stack([ext[..., 2], ext[..., 2], ext[..., 3], ext[..., 3]], axis=-1)
    x = frames[..., 0, None] + c[..., None] * lx - s[..., None] * ly
    y = frames[..., 1, None] + s[..., None] * lx + c[..., None] * ly
    return np.stack([x, y], axis=-1)


def car_corners(poses: np.ndarray, vehicle: VehicleParams, margin: float = 0.0) -> np.ndarray:
    """The exact car rectangle at poses (..., 3) of P: corners (..., 4, 2), CCW from rear-right."""
    return rect_corners(poses, np.array(vehicle.body_box(margin)))


def disc_centres(poses: np.ndarray, vehicle: VehicleParams, n: int = 2) -> np.ndarray:
    """Centres (..., n, 2) of the ``n`` covering discs (eq. 6a for n = 2), rear disc first."""
    poses = np.asarray(poses, dtype=float)
    off = vehicle.disc_offsets(n)
    c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    x = poses[..., 0, None] + off * c[..., None]
    y = poses[..., 1, None] + off * s[..., None]
    return np.stack([x, y], axis=-1)


def dilated_obstacles(scenario: Scenario, radius: float, resolution: int = 16):
    """Shapely polygons of the obstacles grown by ``radius`` (the paper's dilated map), unioned."""
    import shapely

    polys = [shapely.Polygon(p).buffer(0) for p in scenario.obstacles]
    return shapely.union_all([p.buffer(radius, quad_segs=resolution) for p in polys])


# ------------------------------------------------------------------- segment clipping
def clip_segments(slabs, parallel: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Liang-Barsky (slab) clipping of segments to axis-aligned boxes, vectorised.

    ``slabs`` holds one ``(p, q, lo, hi)`` per axis: the segments ``p + t q`` (t in [0, 1])
    along that axis and the box's extent ``[lo, hi]`` on it, arrays that broadcast together.
    Returns ``(t_in, t_out)``: the part of [0, 1] inside every slab, so a segment meets (or
    touches) its box exactly where ``t_in <= t_out``. A segment with ``|q| <= parallel`` on an
    axis is parallel to that slab: inside it wholly or not at all. The one clipping routine of
    the project (rectangle tests here and in the coarse search, the tunnels' strip tests).
    """
    t_in: np.ndarray | float = 0.0
    t_out: np.ndarray | float = 1.0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # masked below
        for p, q, lo, hi in slabs:
            par = np.abs(q) <= parallel
            t1 = (lo - p) / q
            t2 = (hi - p) / q
            t_in = np.maximum(t_in, np.where(par, -np.inf, np.minimum(t1, t2)))
            t_out = np.minimum(t_out, np.where(par, np.inf, np.maximum(t1, t2)))
            t_out = np.where(par & ((p < lo) | (p > hi)), -1.0, t_out)
    return np.asarray(t_in), np.asarray(t_out)


# ------------------------------------------------------------------------------ obstacle map
class ObstacleMap:
    """Obstacle polygons and the planning region in a form for fast exact queries.

    Every query takes rectangles as ``frames (K, 3)`` + ``extents (K, 4)`` or the car at
    ``poses (K, 3)``. Work is chunked and edges are pre-filtered by bounding boxes, so the cost
    is about K x (edges near the rectangles).
    """

    def __init__(self, scenario: Scenario, use_region: bool = True):
        self.scenario = scenario
        self.use_region = use_region
        self.region = np.array(scenario.region, dtype=float)
        polys = scenario.obstacles
        self.n_polygons = len(polys)
        if polys:
            p0 = np.concatenate(polys)
            p1 = np.concatenate([np.concatenate([p[1:], p[:1]]) for p in polys])
            owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(polys)])
        else:
            p0 = p1 = np.zeros((0, 2))
            owner = np.zeros(0, dtype=int)
        self.p0 = p0
        self.p1 = p1
        self.owner = owner
        self.vertices = p0  # every vertex once (polygons are not closed)
        self.edge_lo = np.minimum(p0, p1)
        self.edge_hi = np.maximum(p0, p1)
        if polys:
            self.poly_lo = np.array([p.min(axis=0) for p in polys])
            self.poly_hi = np.array([p.max(axis=0) for p in polys])
        else:
            self.poly_lo = self.poly_hi = np.zeros((0, 2))
        # indicator (edges, polygons) to count crossings per polygon
        self._owner_onehot = np.zeros((len(owner), max(1, self.n_polygons)))
        if len(owner):
            self._owner_onehot[np.arange(len(owner)), owner] = 1.0

    # ------------------------------------------------------------------ helpers
    def _edges_near(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Indices of edges whose bounding box meets the box [lo, hi]."""
        m = np.all(self.edge_hi >= lo, axis=1) & np.all(self.edge_lo <= hi, axis=1)
        return np.nonzero(m)[0]

    @staticmethod
    def _to_local(points: np.ndarray, frames: np.ndarray) -> np.ndarray:
        """Points (E, 2) in each frame (K, 3): returns (K, E, 2)."""
        c = np.cos(frames[:, 2])[:, None]
        s = np.sin(frames[:, 2])[:, None]
        dx = points[None, :, 0] - frames[:, 0, None]
        dy = points[None, :, 1] - frames[:, 1, None]
        return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)

    def _points_in_polygons(self, pts: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Whether each point (K, 2) lies inside any polygon, using only edges ``idx``."""
        if len(idx) == 0:
            return np.zeros(len(pts), dtype=bool)
        a = self.p0[idx]
        b = self.p1[idx]
        py = pts[:, 1, None]
        px = pts[:, 0, None]
        cond = (a[None, :, 1] > py) != (b[None, :, 1] > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            xint = a[None, :, 0] + (py - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (
                b[None, :, 1] - a[None, :, 1]
            )
        cross = cond & (px < xint)
        counts = cross.astype(float) @ self._owner_onehot[idx]
        return np.any(np.mod(counts, 2.0) > 0.5, axis=1)

    def _chunks(self, k: int):
        for i in range(0, k, CHUNK):
            yield slice(i, min(k, i + CHUNK))

    # -------------------------------------------------------------- collision
    def rects_collide(self, frames: np.ndarray, extents: np.ndarray) -> np.ndarray:
        """Exact: does each rectangle overlap an obstacle, or leave the region? (K,) bool."""
        frames = np.atleast_2d(np.asarray(frames, dtype=float))
        ext = np.broadcast_to(np.asarray(extents, dtype=float), (len(frames), 4))
        out = np.zeros(len(frames), dtype=bool)
        for sl in self._chunks(len(frames)):
            out[sl] = self._rects_collide_chunk(frames[sl], ext[sl])
        return out

    def _rects_collide_chunk(self, frames, ext):
        corners = rect_corners(frames, ext)  # (K, 4, 2)
        hit = np.zeros(len(frames), dtype=bool)
        if self.use_region:
            r = self.region
            hit |= np.any(
                (corners[..., 0] < r[0])
                | (corners[..., 0] > r[2])
                | (corners[..., 1] < r[1])
                | (corners[..., 1] > r[3]),
                axis=1,
            )
        if len(self.p0) == 0:
            return hit
        lo = corners.reshape(-1, 2).min(axis=0)
        hi = corners.reshape(-1, 2).max(axis=0)
        idx = self._edges_near(lo, hi)
        if len(idx) == 0:
            return hit | self._inside_polygon(corners[:, 0, :], lo, hi)
        a = self._to_local(self.p0[idx], frames)  # (K, E, 2)
        b = self._to_local(self.p1[idx], frames)
        d = b - a
        tmin, tmax = clip_segments(
            (
                (a[..., 0], d[..., 0], ext[:, 0, None], ext[:, 1, None]),
                (a[..., 1], d[..., 1], ext[:, 2, None], ext[:, 3, None]),
            )
        )
        hit |= np.any(tmin <= tmax, axis=1)
        rest = ~hit
        if np.any(rest):
            hit[rest] = self._inside_polygon(corners[rest, 0, :], lo, hi)
        return hit

    def _inside_polygon(self, pts: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """A rectangle that meets no edge is wholly inside a polygon or wholly outside: test one
        of its points against every edge of the polygons whose bounding box meets [lo, hi] (the
        crossing parity needs whole polygons)."""
        near = np.all(self.poly_hi >= lo, axis=1) & np.all(self.poly_lo <= hi, axis=1)
        if not np.any(near):
            return np.zeros(len(pts), dtype=bool)
        return self._points_in_polygons(pts, np.nonzero(near[self.owner])[0])

    def collides(
        self, poses: np.ndarray, vehicle: VehicleParams, margin: float = 0.0
    ) -> np.ndarray:
        """Does the exact car rectangle (grown by ``margin``) at each pose hit anything?"""
        return self.rects_collide(poses, np.array(vehicle.body_box(margin)))

    # -------------------------------------------------------------- clearance
    def rects_clearance(self, frames: np.ndarray, extents: np.ndarray) -> np.ndarray:
        """Exact distance from each rectangle to the nearest obstacle or region edge; 0 on overlap."""
        return self.rects_clearance_and_collide(frames, extents)[0]

    def rects_clearance_and_collide(
        self, frames: np.ndarray, extents: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(rects_clearance, rects_collide)`` in one pass (the overlap test is shared)."""
        frames = np.atleast_2d(np.asarray(frames, dtype=float))
        ext = np.broadcast_to(np.asarray(extents, dtype=float), (len(frames), 4))
        out = np.empty(len(frames))
        for sl in self._chunks(len(frames)):
            out[sl] = self._rects_clearance_chunk(frames[sl], ext[sl])
        hit = self.rects_collide(frames, ext)
        out[hit] = 0.0
        return out, hit

    def _rects_clearance_chunk(self, frames, ext):
        corners = rect_corners(frames, ext)  # (K, 4, 2)
        best = np.full(len(frames), np.inf)
        if self.use_region:
            r = self.region
            dreg = np.minimum.reduce(
                [
                    corners[..., 0] - r[0],
                    r[2] - corners[..., 0],
                    corners[..., 1] - r[1],
                    r[3] - corners[..., 1],
                ]
            )
            best = np.minimum(best, np.maximum(dreg.min(axis=1), 0.0))
        if len(self.p0) == 0:
            return best
        # Only edges and vertices within r of the rectangles' bounding box can be the nearest
        # when the distance found is <= r; rectangles with nothing that close are redone with
        # the next radius, and at last against every edge, so the result stays exact (the same
        # value: the least of the same per-feature distances).
        obs = np.full(len(frames), np.inf)
        todo = np.arange(len(frames))
        for r in _PRUNE_RADII:
            c = corners[todo].reshape(-1, 2)
            lo = c.min(axis=0) - r
            hi = c.max(axis=0) + r
            e_idx = self._edges_near(lo, hi)
            v_idx = np.nonzero(np.all((self.vertices >= lo) & (self.vertices <= hi), axis=1))[0]
            d = self._obstacle_distance(frames[todo], ext[todo], corners[todo], v_idx, e_idx)
            done = d <= r
            obs[todo[done]] = d[done]
            todo = todo[~done]
            if todo.size == 0:
                break
        if todo.size:
            every = np.arange(len(self.p0))
            obs[todo] = self._obstacle_distance(
                frames[todo], ext[todo], corners[todo], every, every
            )
        return np.minimum(best, obs)

    def _obstacle_distance(self, frames, ext, corners, v_idx, e_idx):
        """Distance from rectangles to obstacle boundaries using vertices ``v_idx``, edges ``e_idx``."""
        best = np.full(len(frames), np.inf)
        if len(v_idx):
            # obstacle vertices to each rectangle (in the rectangle's frame)
            v = self._to_local(self.vertices[v_idx], frames)  # (K, V, 2)
            dx = np.maximum.reduce(
                [ext[:, 0, None] - v[..., 0], np.zeros(v.shape[:2]), v[..., 0] - ext[:, 1, None]]
            )
            dy = np.maximum.reduce(
                [ext[:, 2, None] - v[..., 1], np.zeros(v.shape[:2]), v[..., 1] - ext[:, 3, None]]
            )
            best = np.minimum(best, np.hypot(dx, dy).min(axis=1))
        if len(e_idx):
            # rectangle corners to obstacle edges
            d = _points_to_segments(corners, self.p0[e_idx], self.p1[e_idx])
            best = np.minimum(best, d.min(axis=(1, 2)))
        return best

    def clearance(self, poses: np.ndarray, vehicle: VehicleParams) -> np.ndarray:
        """Exact distance from the car rectangle at each pose to the nearest obstacle / region edge."""
        return self.rects_clearance(poses, np.array(vehicle.body_box()))

    # -------------------------------------------------------------- points
    def _unsigned_point_distance(self, p: np.ndarray) -> np.ndarray:
        """Distance from points (K, 2) to the nearest edge, looking at near edges first (the
        same pruning as the rectangle clearance: exact)."""
        d = np.full(len(p), np.inf)
        todo = np.arange(len(p))
        for r in _PRUNE_RADII:
            q = p[todo]
            idx = self._edges_near(q.min(axis=0) - r, q.max(axis=0) + r)
            if len(idx):
                dq = _points_to_segments(q[:, None, :], self.p0[idx], self.p1[idx])[:, 0, :]
                dq = dq.min(axis=1)
                done = dq <= r
                d[todo[done]] = dq[done]
                todo = todo[~done]
            if todo.size == 0:
                return d
        q = p[todo]
        d[todo] = _points_to_segments(q[:, None, :], self.p0, self.p1)[:, 0, :].min(axis=1)
        return d

    def point_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of points (..., 2) to the obstacles and region edge (negative inside)."""
        pts = np.asarray(points, dtype=float)
        shape = pts.shape[:-1]
        flat = pts.reshape(-1, 2)
        out = np.full(len(flat), np.inf)
        for sl in self._chunks(len(flat)):
            p = flat[sl]
            d = np.full(len(p), np.inf)
            if len(self.p0):
                d = self._unsigned_point_distance(p)
                lo, hi = p.min(axis=0), p.max(axis=0)
                near = np.all(self.poly_hi >= lo, axis=1) & np.all(self.poly_lo <= hi, axis=1)
                if np.any(near):
                    inside = self._points_in_polygons(p, np.nonzero(near[self.owner])[0])
                    d = np.where(inside, -d, d)
            if self.use_region:
                r = self.region
                dreg = np.minimum.reduce(
                    [p[:, 0] - r[0], r[2] - p[:, 0], p[:, 1] - r[1], r[3] - p[:, 1]]
                )
                d = np.minimum(d, dreg)
            out[sl] = d
        return out.reshape(shape)

    def discs_fit(
        self, poses: np.ndarray, vehicle: VehicleParams, n: int = 2, margin: float = 0.0
    ) -> np.ndarray:
        """Whether every one of the ``n`` covering discs at each pose misses the obstacles."""
        centres = disc_centres(poses, vehicle, n)
        return np.all(self.point_distance(centres) >= vehicle.disc_radius(n) + margin, axis=-1)


_MAP_CACHE: OrderedDict[tuple[int, bool], ObstacleMap] = OrderedDict()
_MAP_CACHE_SIZE = 32


def obstacle_map(scenario: Scenario, use_region: bool = True) -> ObstacleMap:
    """The :class:`ObstacleMap` of ``scenario``: the one place the project builds one.

    Cached per scene object (the last 32, keyed by identity: a ``Scenario`` is frozen, so
    the same object always has the same map), so the planner's stages, the expert and the
    env's scene checks share one map per scene instead of rebuilding it.
    """
    key = (id(scenario), bool(use_region))
    omap = _MAP_CACHE.get(key)
    if omap is not None and omap.scenario is scenario:
        _MAP_CACHE.move_to_end(key)
        return omap
    omap = ObstacleMap(scenario, use_region)
    _MAP_CACHE[key] = omap
    if len(_MAP_CACHE) > _MAP_CACHE_SIZE:
        _MAP_CACHE.popitem(last=False)
    return omap


def _points_to_segments(points: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Distances from points (K, M, 2) to segments p0->p1 (E, 2): returns (K, M, E)."""
    d = p1 - p0  # (E, 2)
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
    rel = points[..., None, :] - p0  # (K, M, E, 2)
    t = np.clip(np.einsum("...j,...j->...", rel, d) / dd, 0.0, 1.0)
    closest = rel - t[..., None] * d
    return np.sqrt(np.einsum("...j,...j->...", closest, closest))


# ------------------------------------------------------------------------------ verification
@dataclass(frozen=True)
class VerifyReport:
    """Outcome of the exact check of a trajectory."""

    ok: bool
    min_clearance: float
    n_samples: int
    first_collision_time: float | None
    worst_time: float

    def as_dict(self) -> dict:
        return {
            "ok": self.ok,
            "min_clearance": self.min_clearance,
            "n_samples": self.n_samples,
            "first_collision_time": self.first_collision_time,
            "worst_time": self.worst_time,
        }


def verify_trajectory(
    traj: Trajectory,
    omap: ObstacleMap,
    vehicle: VehicleParams,
    max_step: float = 0.02,
    margin: float = 0.0,
) -> VerifyReport:
    """The exact car rectangle against every obstacle, at samples <= ``max_step`` of travel apart.

    Between the trajectory's nodes the pose is interpolated linearly (theta unwrapped); no body
    point moves more than ``max_step`` between samples. ``ok`` means no sample collides and the
    clearance is at least ``margin``.
    """
    reach = float(np.hypot(vehicle.wheelbase + vehicle.front_hang, vehicle.width / 2.0))
    reach = max(reach, float(np.hypot(vehicle.rear_hang, vehicle.width / 2.0)))
    times, poses = traj.densified_poses(max_step, reach)
    box = np.array(vehicle.body_box())
    n = len(poses)
    # Every _VERIFY_STRIDE-th sample first: no body point moves more than max_step from one
    # sample to the next, so the clearance (1-Lipschitz in that motion) of a sample j steps
    # from a first-pass one is at least that one's minus j * max_step. Only the samples whose
    # bound does not rule them out (as the minimum, or as a collision) are checked; the
    # result is the one of checking every sample.
    coarse = unique(np.append(np.arange(0, n, _VERIFY_STRIDE), n - 1))
    c_clear, c_hit = omap.rects_clearance_and_collide(poses[coarse], box)
    clear = np.full(n, np.inf)
    hit = np.zeros(n, dtype=bool)
    clear[coarse] = c_clear
    hit[coarse] = c_hit
    if len(coarse) < n:
        i = np.arange(n)
        j = np.clip(np.searchsorted(coarse, i, side="right") - 1, 0, len(coarse) - 1)
        j1 = np.minimum(j + 1, len(coarse) - 1)
        lb = np.maximum(
            c_clear[j] - (i - coarse[j]) * max_step, c_clear[j1] - (coarse[j1] - i) * max_step
        )
        best = float(c_clear.min())
        todo = np.nonzero((lb <= best) & np.isinf(clear))[0]
        if len(todo):
            clear[todo], hit[todo] = omap.rects_clearance_and_collide(poses[todo], box)
    k_worst = int(np.argmin(clear))
    first = float(times[np.argmax(hit)]) if np.any(hit) else None
    min_c = float(clear[k_worst])
    return VerifyReport(
        ok=(first is None) and min_c >= margin,
        min_clearance=min_c,
        n_samples=len(times),
        first_collision_time=first,
        worst_time=float(times[k_worst]),
    )


_VERIFY_STRIDE = 8  # the first pass of verify_trajectory checks every this many samples
