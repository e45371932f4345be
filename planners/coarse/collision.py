"""Collision tests of the coarse search: a distance field with bounded error and the car check.

:class:`DistanceField` bounds the distance from points to the obstacles (a rasterised
Euclidean distance transform); :class:`CarChecker` tests the car rectangle grown by a margin
at many poses, settling most of them on the distance field (the car's circumscribing circle or
a three-disc cover certainly free: free; a disc inscribed in the body certainly touching:
collides) and sending only the rest to the exact edge test.
"""

from __future__ import annotations

import math

import numpy as np

from ..datatypes import Scenario
from ..geometry import ObstacleMap, clip_segments
from ..vehicle import VehicleParams
from .raster import distance_transform

__all__ = ["DistanceField", "CarChecker"]


class DistanceField:
    """Bounds on the distance from points to the obstacles and the region edge.

    The obstacles are rasterised on cells of ``resolution`` h (every cell that holds a
    boundary point, sampled every h/4, or whose centre lies inside a polygon) and a Euclidean
    distance transform gives, for the cell centre g nearest to a point p, the distance E(g) to
    the nearest occupied centre. Then ``E(g) - (sqrt(2) + 1/8) h <= d(p) <= E(g) + sqrt(2) h``
    for the distance d(p) from p to the obstacles; the region edge is added exactly.
    """

    def __init__(self, scenario: Scenario, resolution: float = 0.1):
        h = float(resolution)
        self.h = h
        self._inv_h = 1.0 / h
        x0, y0, x1, y1 = scenario.region
        self.region = (x0, y0, x1, y1)
        nx = max(1, math.ceil((x1 - x0) / h))
        ny = max(1, math.ceil((y1 - y0) / h))
        self.shape = (ny, nx)
        occ = self._rasterise_all(ny, nx, scenario.obstacles)
        if occ.any():
            self.edt = distance_transform(occ) * h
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

    def _rasterise_all(self, ny: int, nx: int, polys) -> np.ndarray:
        """The occupied cells of all polygons: boundary samples every h/4, interior by scanline parity."""
        occ = np.zeros((ny, nx), dtype=bool)
        polys = [np.asarray(p, dtype=float) for p in polys]
        if not polys:
            return occ
        h = self.h
        x0, y0 = self.region[0], self.region[1]
        a = np.concatenate(polys)
        b = np.concatenate([np.roll(p, -1, axis=0) for p in polys])
        # boundary: samples every h/4 along each edge (t = j / k)
        seg = np.hypot(*(b - a).T)
        n = np.maximum(1, np.ceil(seg / (0.25 * h)).astype(int))
        start = np.cumsum(n + 1) - (n + 1)
        j = np.arange(int((n + 1).sum())) - np.repeat(start, n + 1)
        t = j / np.repeat(n, n + 1)
        ea = np.repeat(a, n + 1, axis=0)
        eb = np.repeat(b, n + 1, axis=0)
        pts = ea + t[:, None] * (eb - ea)
        ix = np.floor((pts[:, 0] - x0) / h).astype(np.int64)
        iy = np.floor((pts[:, 1] - y0) / h).astype(np.int64)
        ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        occ[iy[ok], ix[ok]] = True
        # interior: scanline parity over cell centres, per polygon and row ("virtual rows")
        ne = np.array([len(p) for p in polys])
        e0 = np.cumsum(ne) - ne  # first edge of each polygon
        ylo = np.array([p[:, 1].min() for p in polys])
        yhi = np.array([p[:, 1].max() for p in polys])
        r0 = np.maximum(0, np.floor((ylo - y0) / h - 0.5)).astype(np.int64)
        r1 = np.minimum(ny - 1, np.ceil((yhi - y0) / h - 0.5)).astype(np.int64)
        nrow = np.maximum(0, r1 - r0 + 1)
        if nrow.sum() == 0:
            return occ
        vpoly = np.repeat(np.arange(len(polys)), nrow)
        vrow = np.arange(int(nrow.sum())) - np.repeat(np.cumsum(nrow) - nrow, nrow) + r0[vpoly]
        # every (virtual row, edge of its polygon) pair
        npair = ne[vpoly]
        pv = np.repeat(np.arange(len(vpoly)), npair)
        pe = np.arange(int(npair.sum())) - np.repeat(np.cumsum(npair) - npair, npair)
        pe = pe + e0[vpoly[pv]]
        yc = y0 + (vrow[pv] + 0.5) * h
        ay, by = a[pe, 1], b[pe, 1]
        cross = (ay > yc) != (by > yc)
        pv, pe, yc, ay, by = pv[cross], pe[cross], yc[cross], ay[cross], by[cross]
        if pv.size == 0:
            return occ
        with np.errstate(divide="ignore", invalid="ignore"):
            xi = a[pe, 0] + (yc - ay) * (b[pe, 0] - a[pe, 0]) / (by - ay)
        col = np.clip(np.floor((xi - x0) / h - 0.5).astype(np.int64) + 1, 0, nx)
        # the toggles of each virtual row in order: cells [c1, c2), [c3, c4), ... are inside
        order = np.lexsort((col, pv))
        pv, col = pv[order], col[order]
        first = np.r_[True, pv[1:] != pv[:-1]]
        rank = np.arange(pv.size) - np.maximum.accumulate(np.where(first, np.arange(pv.size), 0))
        opens = rank % 2 == 0
        last = np.r_[pv[1:] != pv[:-1], True]
        lo = col[opens]
        hi = np.where(last[opens], nx, np.r_[col[1:], nx][opens])
        rows = vrow[pv[opens]]
        diff = np.zeros((ny, nx + 1), dtype=np.int32)
        np.add.at(diff, (rows, lo), 1)
        np.add.at(diff, (rows, hi), -1)
        occ |= np.cumsum(diff, axis=1)[:, :nx] > 0
        return occ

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
        t0, t1 = clip_segments(((u0, du, x0, x1), (v0, dv, y0, y1)))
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
