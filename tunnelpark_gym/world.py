"""The env's world: obstacles, the car's exact rectangle, collision and lidar.

Two interchangeable backends answer the same two questions for a pose (x, y, theta) of the
car's reference point P (the rear-axle mid-point):

* ``"numpy"`` (the default, and the faster): exact, vectorised ray-versus-edge and
  segment-versus-rectangle tests on edge arrays precomputed once per scenario;
* ``"pymunk"``: a :class:`pymunk.Space` per scenario with every obstacle as static convex
  shapes (non-convex polygons are cut by shapely's constrained Delaunay triangulation), the
  region's edge as four static segments, and the car as a kinematic body carrying the exact
  rectangle; collision by ``Space.shape_query``, lidar by ``Space.segment_query_first``.

Both are exact (nothing is rasterised); the tests hold them to 1e-6 m of each other on random
layouts. pymunk 7 notes: sensor shapes *are* returned by ``segment_query_first`` since 7.0, so
the car is kept out of its own lidar by a :class:`pymunk.ShapeFilter` category, not by making
it a sensor; ``shape_query`` recomputes the query shape's bounding box from its body, so moving
the kinematic body needs no reindexing.

The lidar
---------
``n_rays`` rays leave the geometric centre of the body at body-frame angles spread evenly over
``fov`` (a full circle: ``-pi + 2 pi k / n``; otherwise ``linspace(-fov/2, fov/2, n)``). A ray
reports the **clearance measured from the body's edge**: the distance from where it leaves the
car rectangle to the first obstacle or region edge, capped at ``range`` metres. 0 means
touching, ``range`` means nothing within range.

How the numpy backend stays exact and fast
------------------------------------------
Obstacle polygons are oriented counter-clockwise and the region's edge clockwise, so every
edge's outward normal points into free space. When the sensor (the body centre) is in free
space, the first hit of every ray is on an edge that faces the sensor. Edges are therefore
kept per 2 m grid cell: those within reach whose free side meets the cell (the cell tests are
separable in x and y and precomputed per scenario; a cell's edge list is built on its first
visit). Everything a query needs is affine in the centre, so one ``(3,) @ (3, 8k)`` product
gives, for the k kept edges, ``(p0 - c) x e`` and the perpendiculars of ``e``, ``p0 - c`` and
``p1 - c``; a 2 x 2 rotation brings them into the body frame; a ``(3k, 2) @ (2, rays)``
product gives each ray's wedge tests (is the ray between the edge's end points?) and inverse
hit distance. Four extra rays point at the body's corners.

Collision, exactly: with the centre free, the car rectangle R overlaps an obstacle if and only
if an end point of a kept edge lies in R, or a corner ray's first hit is inside R. (If no
obstacle vertex is in R, some sensor-facing edge crosses R completely; its chord cuts off a
corner of R, and the segment from the centre to that corner crosses it. If a vertex is in R
and neither of its edges faces the sensor, the segment from the centre to it enters the
obstacle through a facing edge inside R, which either ends in R or cuts off a corner.) If the
centre itself is not in free space (only possible once a collision has already happened) the
car collides by definition. The tests compare all of this with
:class:`planners.geometry.ObstacleMap` on random layouts and the public cases.

(A little over 600 lines: one class whose two backends share its precomputed edges.)
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from planners.datatypes import Scenario
from planners.vehicle import VehicleParams

__all__ = ["LidarSpec", "World", "BACKENDS", "convex_parts", "oriented_edges"]

BACKENDS = ("numpy", "pymunk")

_CELL = 2.0  # m: grid cell of the numpy backend's per-cell edge lists
_MAX_CELLS = 20000  # cached cells per world (bounds memory for poses far outside the region)


# constants as 0-d arrays: numpy takes them faster than Python floats in ufunc calls
def _constant(value: float, dtype=np.float64) -> np.ndarray:
    arr = np.array(value, dtype=dtype)
    arr.setflags(write=False)
    return arr


_TINY = _constant(1e-300)
_ZERO = _constant(0.0)
_ZERO32 = _constant(0.0, np.float32)
_CAR_CATEGORY = 0b1
_OBSTACLE_CATEGORY = 0b10


@dataclass(frozen=True)
class LidarSpec:
    """Lidar layout: ``n_rays`` rays over ``fov`` radians, clearances up to ``range`` metres.

    The rays start at the geometric centre of the body; the reported clearance counts from the
    body's edge (see the module docstring). ``n_rays = 0`` switches the lidar off.
    """

    n_rays: int = 64
    range: float = 10.0
    fov: float = 2.0 * math.pi

    def __post_init__(self) -> None:
        n = self.n_rays
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"LidarSpec.n_rays must be an integer >= 0, got {n!r}")
        object.__setattr__(self, "n_rays", int(n))
        for name in ("range", "fov"):
            val = getattr(self, name)
            ok = isinstance(val, (int, float, np.floating)) and not isinstance(val, bool)
            if not (ok and math.isfinite(val) and val > 0):
                raise ValueError(f"LidarSpec.{name} must be a finite positive number, got {val!r}")
            object.__setattr__(self, name, float(val))
        if self.fov > 2.0 * math.pi + 1e-12:
            raise ValueError(f"LidarSpec.fov must be at most 2 pi rad, got {self.fov!r}")

    @property
    def full_circle(self) -> bool:
        return self.fov >= 2.0 * math.pi - 1e-12

    @property
    def angles(self) -> np.ndarray:
        """Body-frame ray angles (rad), counter-clockwise from the heading."""
        n = self.n_rays
        if n == 0:
            return np.zeros(0)
        if self.full_circle:
            return -math.pi + 2.0 * math.pi * np.arange(n) / n
        if n == 1:
            return np.zeros(1)
        return np.linspace(-self.fov / 2.0, self.fov / 2.0, n)


def convex_parts(polygon: np.ndarray) -> list[np.ndarray]:
    """Convex pieces whose union is the (simple) polygon: itself if convex, else triangles.

    Non-convex polygons go through shapely's constrained Delaunay triangulation, which keeps
    every polygon edge, so the pieces tile the polygon exactly.
    """
    poly = np.asarray(polygon, dtype=float)
    if _is_convex(poly):
        return [poly]
    import shapely

    tri = shapely.constrained_delaunay_triangles(shapely.Polygon(poly))
    parts = [np.asarray(g.exterior.coords)[:-1] for g in shapely.get_parts(tri)]
    return [p for p in parts if abs(_signed_area(p)) > 1e-12]


def _signed_area(p: np.ndarray) -> float:
    rel = p - p[0]
    x, y = rel[:, 0], rel[:, 1]
    return 0.5 * float(x[:-1] @ y[1:] - y[:-1] @ x[1:])


def _is_convex(p: np.ndarray) -> bool:
    e = np.concatenate([p[1:], p[:1]]) - p
    e2 = np.concatenate([e[1:], e[:1]])
    cross = e[:, 0] * e2[:, 1] - e[:, 1] * e2[:, 0]
    nz = cross[np.abs(cross) > 1e-12]
    return bool(np.all(nz > 0) or np.all(nz < 0))


@functools.lru_cache(maxsize=32)
def _ray_geometry(vehicle: VehicleParams, lidar: LidarSpec):
    """Body-frame ray directions and where each ray leaves the car (shared by every world)."""
    half_length = vehicle.length / 2.0
    half_width = vehicle.width / 2.0
    ang = lidar.angles
    c, s = np.cos(ang), np.sin(ang)
    with np.errstate(divide="ignore"):
        ex = np.where(np.abs(c) > 1e-15, half_length / np.abs(c), np.inf)
        ey = np.where(np.abs(s) > 1e-15, half_width / np.abs(s), np.inf)
    exit_ = np.minimum(ex, ey)
    # four more rays, at the body's corners, serve the collision test (see _sense_numpy)
    cc = np.array([half_length, half_length, -half_length, -half_length])
    cs = np.array([half_width, -half_width, -half_width, half_width])
    norm = np.hypot(cc, cs)
    c_all = np.concatenate([c, cc / norm])
    s_all = np.concatenate([s, cs / norm])
    # directions (2, R + 4) carrying the inverse of the body frame's column scale and the
    # range, so that products with them give range / (hit distance)
    rng = lidar.range
    dirs_scaled = rng * np.stack([c_all * (2.0 * half_width), s_all * (2.0 * half_length)])
    inv_tmax = rng / (exit_ + rng)
    arrays = (ang, exit_, dirs_scaled, inv_tmax)
    for a in arrays:
        a.setflags(write=False)
    return arrays


class World:
    """Collision and lidar queries for one scenario, the car's exact rectangle and a lidar.

    ``sense(x, y, theta)`` returns ``(collision, clearances)`` for a pose of P; ``collides``
    and ``lidar`` give one of the two. Clearances are metres, shape ``(n_rays,)``;
    ``sense_normalised`` writes them divided by the range into a given array (the env's
    observation) and returns the collision flag. ``footprint_collides(x, y, theta, margin)``
    tests the rectangle grown by a clearance margin. The region's edge is an obstacle. The
    pymunk space is built on first use (``backend="pymunk"`` or the ``space`` property) and
    is not pickled (it is rebuilt after unpickling).
    """

    def __init__(
        self,
        scenario: Scenario,
        vehicle: VehicleParams,
        lidar: LidarSpec | None = None,
        backend: str = "numpy",
    ):
        if not isinstance(scenario, Scenario):
            raise ValueError(f"World scenario must be a Scenario, got {type(scenario).__name__}")
        if not isinstance(vehicle, VehicleParams):
            raise ValueError(f"World vehicle must be VehicleParams, got {type(vehicle).__name__}")
        lidar = LidarSpec() if lidar is None else lidar
        if not isinstance(lidar, LidarSpec):
            raise ValueError(f"World lidar must be a LidarSpec, got {lidar!r}")
        if backend not in BACKENDS:
            raise ValueError(f"unknown world backend {backend!r}; choose one of {BACKENDS}")
        self.scenario = scenario
        self.vehicle = vehicle
        self.lidar_spec = lidar
        self.backend = backend
        self._space = None
        self.centre_offset = vehicle.centre_offset  # P -> body centre along the heading (m)
        self.half_length = vehicle.length / 2.0
        self.half_width = vehicle.width / 2.0
        self.ray_angles, self.ray_exit, self._dirs_scaled, self._inv_tmax = _ray_geometry(
            vehicle, lidar
        )
        self._n_rays = len(self.ray_angles)
        self._corner_hit = lidar.range / vehicle.half_diagonal  # a corner ray hits in the body
        self._exit_n = self.ray_exit / lidar.range
        self._tbuf = np.empty(self._n_rays)
        self._reach = float(vehicle.half_diagonal + lidar.range)
        self._prepare_edges()

    # ---------------------------------------------------------------- precomputation
    def _prepare_edges(self) -> None:
        scen = self.scenario
        x0, y0, x1, y1 = scen.region
        self._region = (float(x0), float(y0), float(x1), float(y1))
        self._polys = list(scen.obstacles)
        p0, p1, owner = oriented_edges(scen)
        verts = np.concatenate(self._polys) if self._polys else np.zeros((0, 2))
        starts = np.flatnonzero(np.diff(owner, prepend=-1))[: len(self._polys)]
        e = p1 - p0
        n = len(p0)
        self.n_edges = n
        self.edge_p0 = p0
        self.edge_p1 = p1
        self._edge_lo = np.minimum(p0, p1)
        self._edge_hi = np.maximum(p0, p1)
        if self._polys:
            self._poly_lo = np.minimum.reduceat(verts, starts, axis=0)
            self._poly_hi = np.maximum.reduceat(verts, starts, axis=0)
        else:
            self._poly_lo = self._poly_hi = np.zeros((0, 2))
        # Every per-edge quantity that a query needs is affine in the sensor position c:
        #   val = (p0 - c) x e                            (E,) < 0: c on the edge's free side
        #   val / (2 hl hw)                               (E,) for the separating-axis test
        #   perp(e), perp(p0 - c), -perp(p1 - c)          (3 blocks, E, 2), perp(v) = (v_y, -v_x)
        # so [1, cx, cy] @ lin gives them all; lin is (3, 8E) with these columns in this order.
        lin_val = np.zeros((3, 2, n))
        lin_val[0, 0] = p0[:, 0] * e[:, 1] - p0[:, 1] * e[:, 0]
        lin_val[1, 0] = -e[:, 1]
        lin_val[2, 0] = e[:, 0]
        lin_val[:, 1] = lin_val[:, 0] * (0.5 / (self.half_length * self.half_width))
        lin_w = np.zeros((3, 3, n, 2))  # (coefficient of 1 / cx / cy, block, edge, row)
        lin_w[0, 0, :, 0], lin_w[0, 0, :, 1] = e[:, 1], -e[:, 0]
        lin_w[0, 1, :, 0], lin_w[0, 1, :, 1] = p0[:, 1], -p0[:, 0]
        lin_w[0, 2, :, 0], lin_w[0, 2, :, 1] = -p1[:, 1], p1[:, 0]
        lin_w[2, 1, :, 0], lin_w[1, 1, :, 1] = -1.0, 1.0  # perp(p0 - c) = (p0y - cy, cx - p0x)
        lin_w[2, 2, :, 0], lin_w[1, 2, :, 1] = 1.0, -1.0  # -perp(p1 - c) = (cy - p1y, p1x - cx)
        self._lin_val = lin_val
        self._lin_w = lin_w
        self._cells: dict[tuple[int, int], tuple] = {}
        self._vec = np.ones(3)  # scratch: [1, cx, cy]
        self._rot_t = np.zeros((2, 2))  # scratch: (world -> scaled body frame) transposed
        # body-frame rows are scaled by 1 / (2 half-width) and 1 / (2 half-length), so the
        # separating-axis tests compare with 1 (the lidar directions carry the inverse scale)
        self._row_scale = (0.5 / self.half_width, 0.5 / self.half_length)
        self._prepare_grid()

    def _axis_masks(self, lo: np.ndarray, axis: int):
        """The x (axis 0) or y (axis 1) halves of the per-cell edge tests, for cells whose lower
        bounds along that axis are ``lo`` (n,) and whose size is ``_CELL``.

        Returns ``(front (n, E), reach (n, E), body (n, E), poly (n, P))``: the part of
        ``min over the cell of (p0 - c) x e = K - cx e_y + cy e_x`` from this axis, whether the
        edge's bounding box comes within reach (and within the body's half-diagonal) of the
        cell along this axis, and whether the obstacle's bounding box meets the cell along it.
        """
        g = _CELL
        lo = lo[:, None]
        coef = self._lin_val[axis + 1, 0]  # -e_y for x, e_x for y
        front = np.minimum(lo * coef, (lo + g) * coef)
        elo, ehi = self._edge_lo[:, axis], self._edge_hi[:, axis]
        r = self._reach
        rb = self.vehicle.half_diagonal + 1e-6
        reach = (elo <= lo + g + r) & (ehi >= lo - r)
        body = (elo <= lo + g + rb) & (ehi >= lo - rb)
        poly = (self._poly_lo[:, axis] <= lo + g) & (self._poly_hi[:, axis] >= lo)
        return front, reach, body, poly

    def _prepare_grid(self) -> None:
        x0, y0, x1, y1 = self._region
        nx = max(1, math.ceil((x1 - x0) / _CELL))
        ny = max(1, math.ceil((y1 - y0) / _CELL))
        self._grid_shape = (nx, ny)
        self._grid_x = self._axis_masks(x0 + _CELL * np.arange(nx), 0)
        self._grid_y = self._axis_masks(y0 + _CELL * np.arange(ny), 1)

    def _cell(self, i: int, j: int) -> tuple:
        """What matters for a centre anywhere in grid cell (i, j): ``(k, lin, polygons, near)``.

        Kept: the k edges whose bounding box comes within reach of the cell (Chebyshev) and
        whose free side meets the cell; ``lin`` is their ``(3, 8k)`` slice; ``polygons`` are
        the obstacles whose bounding box meets the cell (for the centre-in-obstacle test);
        ``near`` is False when no kept edge comes within the body's half-diagonal of the cell
        (then no collision is possible from it).
        """
        nx, ny = self._grid_shape
        x0, y0 = self._region[0], self._region[1]
        if 0 <= i < nx:
            fx, rx, bx, px = (m[i] for m in self._grid_x)
        else:  # outside the region (the car has already collided): the same tests
            fx, rx, bx, px = (m[0] for m in self._axis_masks(np.array([x0 + i * _CELL]), 0))
        if 0 <= j < ny:
            fy, ry, by, py = (m[j] for m in self._grid_y)
        else:
            fy, ry, by, py = (m[0] for m in self._axis_masks(np.array([y0 + j * _CELL]), 1))
        keep = (self._lin_val[0, 0] + fx + fy < 0.0) & rx & ry
        near = bool(np.any(keep & bx & by))
        idx = np.flatnonzero(keep)
        k = len(idx)
        sub = np.concatenate(
            [
                self._lin_val.take(idx, axis=2).reshape(3, 2 * k),
                self._lin_w.take(idx, axis=2).reshape(3, 6 * k),
            ],
            axis=1,
        )
        entry = (k, sub, np.flatnonzero(px & py).tolist(), near)
        if len(self._cells) < _MAX_CELLS:
            self._cells[(i, j)] = entry
        return entry

    # ---------------------------------------------------------------- queries
    def centre(self, x: float, y: float, theta: float) -> tuple[float, float]:
        """The geometric centre of the body (the lidar origin) for a pose of P."""
        return (
            x + self.centre_offset * math.cos(theta),
            y + self.centre_offset * math.sin(theta),
        )

    def sense(self, x: float, y: float, theta: float) -> tuple[bool, np.ndarray]:
        """``(collision, clearances)`` for the car at pose (x, y, theta) of P."""
        if self.backend == "pymunk":
            return self._sense_pymunk(float(x), float(y), float(theta))
        return self._sense_numpy(float(x), float(y), float(theta))

    def collides(self, x: float, y: float, theta: float) -> bool:
        return self.sense(x, y, theta)[0]

    def lidar(self, x: float, y: float, theta: float) -> np.ndarray:
        return self.sense(x, y, theta)[1]

    def ray_segments(self, x: float, y: float, theta: float, clearances: np.ndarray) -> np.ndarray:
        """World-frame ray segments ``(n_rays, 2, 2)``: from the body edge to the reported hit."""
        cx, cy = self.centre(x, y, theta)
        ang = self.ray_angles + theta
        d = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        start = np.array([cx, cy]) + d * self.ray_exit[:, None]
        end = start + d * np.asarray(clearances, dtype=float)[:, None]
        return np.stack([start, end], axis=1)

    # ---------------------------------------------------------------- numpy backend
    def _sense_numpy(self, x: float, y: float, theta: float, out: np.ndarray | None = None):
        c, s = math.cos(theta), math.sin(theta)
        cx = x + self.centre_offset * c
        cy = y + self.centre_offset * s
        x0, y0, x1, y1 = self._region
        key = (int((cx - x0) // _CELL), int((cy - y0) // _CELL))
        cell = self._cells.get(key)
        if cell is None:
            cell = self._cell(*key)
        k, lin, polys, near = cell
        # the centre must be in free space for the edge tests below to be exact
        free = x0 < cx < x1 and y0 < cy < y1
        if free and polys:
            free = not any(_point_in_polygon(cx, cy, self._polys[m]) for m in polys)
        if k == 0:
            if out is None:
                return (not free), np.full(self._n_rays, self.lidar_spec.range)
            out.fill(1.0)
            return (not free), out
        vec = self._vec
        vec[1] = cx
        vec[2] = cy
        flat = np.dot(vec, lin)
        val = flat[:k]  # (p0 - c) x e
        w = flat[2 * k :].reshape(3 * k, 2)  # rows: blocks of perp(e), perp(P0), -perp(P1)
        # den / val is the inverse hit distance along a ray; val / (val^2 + tiny) is 1 / val
        # without a division by zero for an edge seen edge-on (val = 0), which hides nothing
        inv = val * val
        np.add(inv, _TINY, out=inv)
        np.divide(val, inv, out=inv)
        w[:k] *= inv[:, None]
        rot_t = self._rot_t
        sx, sy = self._row_scale
        rot_t[0, 0] = sx * c
        rot_t[1, 0] = sx * s
        rot_t[0, 1] = -sy * s
        rot_t[1, 1] = sy * c
        # (3k, 2) in the body frame (centre at the origin), columns scaled by 1/(2 hw), 1/(2 hl)
        xb = np.dot(w, rot_t)
        # per ray (the lidar's, then four at the body's corners): range / first-hit distance
        y_all = np.dot(xb, self._dirs_scaled)  # (3k, R + 4): q, wedge tests A and B
        ok = np.minimum(y_all[k : 2 * k], y_all[2 * k :]) >= _ZERO  # ray between the end points
        best = np.maximum.reduce(y_all[:k], axis=0, where=ok, initial=0.0)
        collision = not free
        if near and not collision:
            # With the centre free, the rectangle meets an obstacle exactly when an end point of
            # a kept edge lies in it (|P'_y| <= hw and |P'_x| <= hl: both scaled columns of
            # perp(P') within 1/2) or a corner ray hits an edge inside the body.
            collision = max(best[-4:].tolist()) >= self._corner_hit
            if not collision:
                ends = np.abs(xb[k:])
                collision = bool(np.maximum(ends[:, 0], ends[:, 1]).min() <= 0.5)
        if self._n_rays == 0:
            return collision, (np.zeros(0) if out is None else out)
        t = np.maximum(best[:-4], self._inv_tmax, out=self._tbuf)
        np.reciprocal(t, out=t)  # first-hit distance from the centre / range
        if out is None:
            clear = t - self._exit_n
            np.clip(clear, 0.0, 1.0, out=clear)  # hits inside the body (a collision) read as 0
            clear *= self.lidar_spec.range
            return collision, clear
        np.subtract(t, self._exit_n, out=out, casting="same_kind")
        np.maximum(out, _ZERO32, out=out)
        return collision, out

    def footprint_collides(self, x: float, y: float, theta: float, margin: float = 0.0) -> bool:
        """Does the car rectangle grown by ``margin`` metres on every side hit anything?

        Exact, by the same end-point and corner-ray argument as the collision test of
        ``sense`` (the grown rectangle is convex and contains the centre); used to check a
        scenario's start and goal with a clearance.
        """
        m = float(margin)
        if not (math.isfinite(m) and m >= 0.0):
            raise ValueError(f"margin must be a finite number >= 0, got {margin!r}")
        x, y, theta = float(x), float(y), float(theta)
        c, s = math.cos(theta), math.sin(theta)
        cx = x + self.centre_offset * c
        cy = y + self.centre_offset * s
        x0, y0, x1, y1 = self._region
        if not (x0 < cx < x1 and y0 < cy < y1):
            return True
        key = (int((cx - x0) // _CELL), int((cy - y0) // _CELL))
        k, lin, polys, _ = self._cells.get(key) or self._cell(*key)
        if any(_point_in_polygon(cx, cy, self._polys[j]) for j in polys):
            return True
        hl, hw = self.half_length + m, self.half_width + m
        if hw + hl >= self._reach:  # beyond what the cells keep: ask the slow way
            from planners.geometry import obstacle_map

            pose = np.array([[x, y, theta]])
            return bool(obstacle_map(self.scenario).collides(pose, self.vehicle, m)[0])
        if k == 0:  # no edge within reach of the centre, and the centre is free
            return False
        flat = np.dot(np.array([1.0, cx, cy]), lin)
        w = flat[2 * k :].reshape(3 * k, 2)
        rot_t = np.array([[c, -s], [s, c]])  # world -> body frame (unscaled)
        xb = np.dot(w[k:], rot_t)  # perp(P0'), -perp(P1'): (P'_y, -P'_x) and (-P'_y, P'_x)
        ends = np.abs(xb)
        if np.any((ends[:, 0] <= hw) & (ends[:, 1] <= hl)):
            return True
        corners = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
        dist = np.hypot(corners[:, 0], corners[:, 1])
        d = (corners / dist[:, None]).T  # (2, 4) body-frame directions
        # the same wedge tests and hit distances as the lidar, for the four corner rays
        val = flat[:k]
        inv = val / (val * val + 1e-300)
        y_all = np.dot(np.dot(w, rot_t), d)
        y_all[:k] *= inv[:, None]
        ok = np.minimum(y_all[k : 2 * k], y_all[2 * k :]) >= 0.0
        best = np.maximum.reduce(y_all[:k], axis=0, where=ok, initial=0.0)
        return bool(np.any(best * dist >= 1.0))

    def sense_normalised(self, x: float, y: float, theta: float, out: np.ndarray) -> bool:
        """Collision, and the clearances divided by the range written into ``out`` (n_rays,)."""
        if self.backend == "pymunk":
            collision, clear = self._sense_pymunk(float(x), float(y), float(theta))
            np.multiply(clear, 1.0 / self.lidar_spec.range, out=out, casting="same_kind")
            return collision
        return self._sense_numpy(x, y, theta, out)[0]  # (math and numpy take any real)

    # ---------------------------------------------------------------- pymunk backend
    @property
    def space(self):
        """The pymunk Space of this scenario (built on first use)."""
        if self._space is None:
            self._build_space()
        return self._space

    def _build_space(self) -> None:
        import pymunk

        space = pymunk.Space()
        static = space.static_body
        obstacle_filter = pymunk.ShapeFilter(categories=_OBSTACLE_CATEGORY)
        shapes = []
        for poly in self._polys:
            for part in convex_parts(poly):
                sh = pymunk.Poly(static, [tuple(map(float, v)) for v in part], radius=0.0)
                sh.filter = obstacle_filter
                shapes.append(sh)
        x0, y0, x1, y1 = self._region
        corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        for i in range(4):
            sh = pymunk.Segment(static, corners[i], corners[(i + 1) % 4], 0.0)
            sh.filter = obstacle_filter
            shapes.append(sh)
        space.add(*shapes)
        body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        bx0, bx1, by0, by1 = self.vehicle.body_box()
        car = pymunk.Poly(body, [(bx0, by0), (bx1, by0), (bx1, by1), (bx0, by1)], radius=0.0)
        car.filter = pymunk.ShapeFilter(categories=_CAR_CATEGORY)
        space.add(body, car)
        self._space = space
        self._car_body = body
        self._car_shape = car
        self._ray_filter = pymunk.ShapeFilter(mask=pymunk.ShapeFilter.ALL_MASKS() ^ _CAR_CATEGORY)

    def _sense_pymunk(self, x: float, y: float, theta: float) -> tuple[bool, np.ndarray]:
        space = self.space
        self._car_body.position = (x, y)
        self._car_body.angle = theta
        cx, cy = self.centre(x, y, theta)
        x0, y0, x1, y1 = self._region
        # the region's edge is four segments: a car wholly outside touches none of them
        collision = not (x0 < cx < x1 and y0 < cy < y1) or any(
            h.contact_point_set.points for h in space.shape_query(self._car_shape)
        )
        rng = self.lidar_spec.range
        clear = np.empty(self._n_rays)
        for j, (a, t0) in enumerate(
            zip(self.ray_angles.tolist(), self.ray_exit.tolist(), strict=True)
        ):
            dx, dy = math.cos(a + theta), math.sin(a + theta)
            start = (cx + t0 * dx, cy + t0 * dy)
            end = (start[0] + rng * dx, start[1] + rng * dy)
            hit = space.segment_query_first(start, end, 0.0, self._ray_filter)
            clear[j] = rng if hit is None else hit.alpha * rng
        return collision, clear

    # ---------------------------------------------------------------- pickling
    def __getstate__(self):
        state = self.__dict__.copy()
        for key in ("_car_body", "_car_shape", "_ray_filter"):
            state.pop(key, None)
        state["_space"] = None  # rebuilt on use
        state["_cells"] = {}  # a cache: rebuilt on use
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)


def oriented_edges(scenario: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every obstacle edge and the region's edge as ``(p0 (E, 2), p1 (E, 2), owner (E,))``.

    Obstacle polygons are oriented counter-clockwise and the region's edge clockwise, so that
    every edge's outward normal (the right of p0 -> p1) points into free space; ``owner`` is
    the obstacle's index, ``len(scenario.obstacles)`` for the four edges of the region.
    """
    x0, y0, x1, y1 = scenario.region
    polys = list(scenario.obstacles)
    wall = np.array([[x0, y0], [x0, y1], [x1, y1], [x1, y0]], dtype=float)
    if polys and all(len(p) == len(polys[0]) for p in polys):  # as the generators' rectangles
        ring = np.array(polys, dtype=float)  # the same edges, in fewer array operations
        m, k = ring.shape[:2]
        nxt = ring[:, _ring_next(k)]
        rel, rel_n = ring - ring[:, :1], nxt - ring[:, :1]
        cross = rel[..., 0] * rel_n[..., 1] - rel[..., 1] * rel_n[..., 0]
        flip = np.add.reduce(cross, axis=1) < 0
        if flip.any():
            ring, nxt = ring.copy(), nxt.copy()
            ring[flip], nxt[flip] = nxt[flip], ring[flip]
        p0 = np.concatenate([ring.reshape(m * k, 2), wall])
        p1 = np.concatenate([nxt.reshape(m * k, 2), wall[_ring_next(4)]])
        return p0, p1, np.repeat(np.arange(m + 1), [k] * m + [4])
    rings = polys + [wall]
    verts = np.concatenate(rings)
    sizes = np.array([len(r) for r in rings])
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    nxt = np.arange(len(verts)) + 1
    nxt[starts + sizes - 1] = starts
    owner = np.repeat(np.arange(len(rings)), sizes)
    rel = verts - verts[starts][owner]  # relative to each ring's first vertex
    cross = rel[:, 0] * rel[nxt, 1] - rel[:, 1] * rel[nxt, 0]
    flip = (np.add.reduceat(cross, starts) < 0)[owner]
    flip[owner == len(rings) - 1] = False  # the wall is already clockwise
    p0 = np.where(flip[:, None], verts[nxt], verts)
    p1 = np.where(flip[:, None], verts, verts[nxt])
    return p0, p1, owner


@functools.lru_cache(maxsize=64)
def _ring_next(k: int) -> np.ndarray:
    return np.roll(np.arange(k), -1)  # the next vertex of each vertex of a k-gon


def _point_in_polygon(px: float, py: float, poly: np.ndarray) -> bool:
    """Crossing-number test of one point against one polygon."""
    a = poly
    b = np.concatenate([poly[1:], poly[:1]])
    cond = (a[:, 1] > py) != (b[:, 1] > py)
    if not cond.any():
        return False
    a = a[cond]
    b = b[cond]
    xint = a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return bool(np.count_nonzero(px < xint) % 2)
