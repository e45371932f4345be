"""Obstacle-aware distances of the cars' two axles from their goals' (a shaping term).

:class:`AxleDistances` keeps, for each car of a
:class:`~tunnelpark_gym.vector.TunnelParkVectorEnv`, two distance fields over its scene's
region: from the goal's rear axle P and from the goal's front axle F (P + wheelbase along the
goal's heading). Each is an 8-connected Dijkstra search on the nodes of a square grid of
``resolution`` m, seeded at the four nodes around the goal point with their straight-line
distances. A node within ``margin`` of an obstacle edge, or inside a parked car, costs
``penalty`` times its length, so the distances go round the parked cars instead of through
them (the region's walls and kerbs count by their margin only). A point's distance is the
bilinear interpolation of its cell's four nodes less the goal point's own, and never less
than the straight line: 0 at the goal, the straight-line distance near it and in the open.

``distance(states)`` is the mean of the car's P and F distances. Two points fix a pose, so
the mean tells a car parked the wrong way round (P where F belongs: about one wheelbase each)
from one parked right, and both points are pulled round the neighbours into the bay rather
than through them. Only the scene's obstacle edges and goal are used: no planner, no
demonstration. The fields are rebuilt with :meth:`AxleDistances.refresh` whenever cars begin
new scenes. With numba (the ``[fast]`` extra) the search is compiled; without it the same
code runs in Python (slowly).
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from planners.validation import check_number

from ..vector import kernels

__all__ = ["AxleDistances"]


def _mark_blocked(edges, owner, n_edges, x0, y0, res, nx, ny, margin, cost, penalty):
    """``cost`` (ny, nx) := ``penalty`` at nodes within ``margin`` of an edge or inside an
    obstacle polygon (edges of one owner >= 0 in a row), else 1."""
    for j in range(ny):
        for i in range(nx):
            cost[j, i] = 1.0
    for k in range(n_edges):
        ax, ay, bx, by = edges[k, 0], edges[k, 1], edges[k, 2], edges[k, 3]
        i0 = max(0, int(math.floor((min(ax, bx) - margin - x0) / res)))
        i1 = min(nx - 1, int(math.ceil((max(ax, bx) + margin - x0) / res)))
        j0 = max(0, int(math.floor((min(ay, by) - margin - y0) / res)))
        j1 = min(ny - 1, int(math.ceil((max(ay, by) + margin - y0) / res)))
        dx, dy = bx - ax, by - ay
        ll = dx * dx + dy * dy
        for j in range(j0, j1 + 1):
            py = y0 + j * res
            for i in range(i0, i1 + 1):
                px = x0 + i * res
                t = 0.0
                if ll > 0.0:
                    t = min(1.0, max(0.0, ((px - ax) * dx + (py - ay) * dy) / ll))
                ex, ey = px - ax - t * dx, py - ay - t * dy
                if ex * ex + ey * ey < margin * margin:
                    cost[j, i] = penalty
    k = 0
    while k < n_edges:  # the polygons: runs of edges of one owner >= 0
        o = owner[k]
        e = k
        while e < n_edges and owner[e] == o:
            e += 1
        if o >= 0:
            xmin = xmax = edges[k, 0]
            ymin = ymax = edges[k, 1]
            for q in range(k, e):
                xmin = min(xmin, edges[q, 0], edges[q, 2])
                xmax = max(xmax, edges[q, 0], edges[q, 2])
                ymin = min(ymin, edges[q, 1], edges[q, 3])
                ymax = max(ymax, edges[q, 1], edges[q, 3])
            i0 = max(0, int(math.floor((xmin - x0) / res)))
            i1 = min(nx - 1, int(math.ceil((xmax - x0) / res)))
            j0 = max(0, int(math.floor((ymin - y0) / res)))
            j1 = min(ny - 1, int(math.ceil((ymax - y0) / res)))
            for j in range(j0, j1 + 1):
                py = y0 + j * res
                for i in range(i0, i1 + 1):
                    px = x0 + i * res
                    inside = False
                    for q in range(k, e):
                        ax, ay, bx, by = edges[q, 0], edges[q, 1], edges[q, 2], edges[q, 3]
                        if (ay > py) != (by > py):
                            if px < ax + (py - ay) * (bx - ax) / (by - ay):
                                inside = not inside
                    if inside:
                        cost[j, i] = penalty
        k = e


def _dijkstra(cost, nx, ny, res, x0, y0, gx, gy, out):
    """``out`` (ny, nx) := the least cost-weighted 8-connected path length (m) from the goal
    point (gx, gy), seeded at its cell's four nodes."""
    for j in range(ny):
        for i in range(nx):
            out[j, i] = np.inf
    gi = min(nx - 2, max(0, int(math.floor((gx - x0) / res))))
    gj = min(ny - 2, max(0, int(math.floor((gy - y0) / res))))
    heap = [(0.0, 0)]
    heap.pop()
    for dj in range(2):
        for di in range(2):
            j, i = gj + dj, gi + di
            d = math.hypot(x0 + i * res - gx, y0 + j * res - gy) * cost[j, i]
            if d < out[j, i]:
                out[j, i] = d
                heapq.heappush(heap, (d, j * nx + i))
    diag = res * math.sqrt(2.0)
    while len(heap) > 0:
        d, node = heapq.heappop(heap)
        j, i = node // nx, node % nx
        if d > out[j, i]:
            continue
        for dj in range(-1, 2):
            for di in range(-1, 2):
                if dj == 0 and di == 0:
                    continue
                jj, ii = j + dj, i + di
                if jj < 0 or jj >= ny or ii < 0 or ii >= nx:
                    continue
                step = diag if dj != 0 and di != 0 else res
                nd = d + step * 0.5 * (cost[j, i] + cost[jj, ii])
                if nd < out[jj, ii]:
                    out[jj, ii] = nd
                    heapq.heappush(heap, (nd, jj * nx + ii))


def _build(edges, owner, n_edges, box, pts, res, margin, penalty, cost, out):
    """The two fields of one car over ``box`` [x0, y0, x1, y1]: ``pts`` (2, 2) its goal's P
    and F; returns (nx, ny)."""
    x0, y0 = box[0], box[1]
    nx = min(out.shape[2], int(math.ceil((box[2] - x0) / res)) + 1)
    ny = min(out.shape[1], int(math.ceil((box[3] - y0) / res)) + 1)
    _mark_blocked(edges, owner, n_edges, x0, y0, res, nx, ny, margin, cost, penalty)
    for f in range(2):
        _dijkstra(cost, nx, ny, res, x0, y0, pts[f, 0], pts[f, 1], out[f])
    return nx, ny


def _build_many(idx, edges, owner, n_edges, boxes, pts, res, margin, penalty, fields, shape):
    """:func:`_build` for cars ``idx`` (row k of ``boxes`` and ``pts`` is car ``idx[k]``'s)."""
    for k in prange(idx.shape[0]):
        i = idx[k]
        cost = np.empty((fields.shape[2], fields.shape[3]))
        nx, ny = _build(edges[i], owner[i], n_edges[i], boxes[k], pts[k], res, margin,
                        penalty, cost, fields[i])  # fmt: skip
        shape[i, 0] = nx
        shape[i, 1] = ny


prange = range
if kernels.HAVE_NUMBA:
    _nb = kernels._numba
    prange = _nb.prange
    _mark_blocked = _nb.njit(cache=True)(_mark_blocked)
    _dijkstra = _nb.njit(cache=True)(_dijkstra)
    _build = _nb.njit(cache=True)(_build)
    _build_many = _nb.njit(cache=True, parallel=True)(_build_many)


class AxleDistances:
    """The module doc's axle distances for ``n`` cars (fields of ``resolution`` m; nodes within
    ``margin`` m of an obstacle cost ``penalty`` times their length)."""

    def __init__(
        self,
        n: int,
        wheelbase: float,
        resolution: float = 0.4,
        margin: float = 0.6,
        penalty: float = 10.0,
        reach: float = 15.0,
    ):
        check_number("AxleDistances", "wheelbase", wheelbase, lo=0.0, lo_open=True)
        check_number("AxleDistances", "resolution", resolution, lo=0.0, lo_open=True)
        check_number("AxleDistances", "margin", margin, lo=0.0)
        check_number("AxleDistances", "penalty", penalty, lo=1.0)
        check_number("AxleDistances", "reach", reach, lo=0.0, lo_open=True)
        self.n, self.wheelbase = int(n), float(wheelbase)
        self.res, self.margin, self.penalty = float(resolution), float(margin), float(penalty)
        self.reach = float(reach)
        self.fields = np.zeros((self.n, 2, 2, 2))
        self.shape = np.full((self.n, 2), 2, dtype=np.int64)  # nx, ny per car
        self.origin = np.zeros((self.n, 2))
        self.goal_pts = np.zeros((self.n, 2, 2))
        self.offset = np.zeros((self.n, 2))  # each field's interpolated value at its goal point

    def axles(self, states) -> tuple[np.ndarray, np.ndarray]:
        """P and F (m, 2 each) of cars in ``states`` (k, >= 3) [x, y, theta, ...]."""
        st = np.asarray(states, dtype=np.float64)
        p = st[:, :2]
        f = p + self.wheelbase * np.column_stack([np.cos(st[:, 2]), np.sin(st[:, 2])])
        return p, f

    def refresh(self, env, idx=None) -> None:
        """Rebuild the fields of cars ``idx`` (default all) from ``env``'s current scenes."""
        idx = np.arange(self.n) if idx is None else np.asarray(idx, dtype=np.int64).reshape(-1)
        if idx.size == 0:
            return
        reg = env.regions[idx]
        g = env.goals_pose[idx]
        pts = np.stack([g[:, :2], g[:, :2] + self.wheelbase * g[:, 2:4]], axis=1)
        mid = pts.mean(axis=1)
        box = np.column_stack([np.maximum(reg[:, :2], mid - self.reach),
                               np.minimum(reg[:, 2:], mid + self.reach)])  # fmt: skip
        need = np.ceil((box[:, 2:] - box[:, :2]) / self.res).astype(np.int64) + 1
        nx, ny = int(need[:, 0].max()), int(need[:, 1].max())
        if nx > self.fields.shape[3] or ny > self.fields.shape[2]:
            grow = np.full((self.n, 2, max(ny, self.fields.shape[2]),
                            max(nx, self.fields.shape[3])), np.inf)  # fmt: skip
            grow[:, :, : self.fields.shape[2], : self.fields.shape[3]] = self.fields
            self.fields = grow
        _build_many(idx, env.edges, env.owner, env.n_edges, box, pts, self.res, self.margin,
                    self.penalty, self.fields, self.shape)  # fmt: skip
        self.origin[idx] = box[:, :2]
        self.goal_pts[idx] = pts
        for f in range(2):
            self.offset[idx, f] = self._interp(pts[:, f], idx, f)

    def _interp(self, pts, idx, f) -> np.ndarray:
        """Bilinear interpolation of field ``f`` of cars ``idx`` at ``pts`` (k, 2)."""
        nx, ny = self.shape[idx, 0], self.shape[idx, 1]
        u = (pts[:, 0] - self.origin[idx, 0]) / self.res
        v = (pts[:, 1] - self.origin[idx, 1]) / self.res
        u = np.clip(u, 0.0, nx - 1.0 - 1e-9)
        v = np.clip(v, 0.0, ny - 1.0 - 1e-9)
        i, j = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
        a, b = u - i, v - j
        h = self.fields[idx, f]
        rows = np.arange(idx.size)
        return ((1 - a) * (1 - b) * h[rows, j, i] + a * (1 - b) * h[rows, j, i + 1]
                + (1 - a) * b * h[rows, j + 1, i] + a * b * h[rows, j + 1, i + 1])  # fmt: skip

    def point_distance(self, pts, idx, f) -> np.ndarray:
        """Distance (m) of ``pts`` (k, 2) from field ``f``'s goal point (0: P, 1: F)."""
        straight = np.hypot(*(pts - self.goal_pts[idx, f]).T)
        return np.maximum(self._interp(pts, idx, f) - self.offset[idx, f], straight)

    def distance(self, states, idx=None) -> np.ndarray:
        """The mean of the P and F distances (m) of cars ``idx`` (default all) in ``states``."""
        idx = np.arange(self.n) if idx is None else np.asarray(idx, dtype=np.int64).reshape(-1)
        p, f = self.axles(states)
        return 0.5 * (self.point_distance(p, idx, 0) + self.point_distance(f, idx, 1))
