"""Exact strip tests of Algorithm 1: obstacle and region edges in each node's frame, whether a
box comes within a clearance of them, and how far a box side can still move.

Segment-box tests use the project's one clipping routine, :func:`planners.geometry.clip_segments`.
"""

from __future__ import annotations

import numpy as np

from ..geometry import ObstacleMap, clip_segments

__all__ = ["LocalEdges", "free_extension"]


class LocalEdges:
    """Obstacle and region edges near each node, expressed in each node's frame.

    Only edges within ``reach`` of a node matter to it (every box of that node lies within
    ``reach``); the rest are dropped and the remainder padded into (K, E) arrays of end
    coordinates ``ax, ay, bx, by`` with their bounding boxes.
    """

    def __init__(self, omap: ObstacleMap, frames: np.ndarray, reach: float):
        p0 = [omap.p0]
        p1 = [omap.p1]
        if omap.use_region:
            r = omap.region
            c = np.array([[r[0], r[1]], [r[2], r[1]], [r[2], r[3]], [r[0], r[3]]])
            p0.append(c)
            p1.append(np.roll(c, -1, axis=0))
        a = np.concatenate(p0)
        b = np.concatenate(p1)
        k = len(frames)
        if len(a) == 0 or k == 0:
            far = np.full((k, 1), 1e9)
            self.ax = self.ay = self.bx = self.by = far
        else:
            d = _point_segment_distance(frames[:, None, :2], a[None], b[None])  # (K, E)
            near = d <= reach
            e_max = max(1, int(near.sum(axis=1).max()))
            order = np.argsort(~near, axis=1, kind="stable")[:, :e_max]
            keep = np.take_along_axis(near, order, axis=1)
            c_, s_ = np.cos(frames[:, 2])[:, None], np.sin(frames[:, 2])[:, None]

            def local(pts):
                q = pts[order]  # (K, e_max, 2)
                dx = q[..., 0] - frames[:, 0, None]
                dy = q[..., 1] - frames[:, 1, None]
                lx = c_ * dx + s_ * dy
                ly = -s_ * dx + c_ * dy
                lx[~keep] = 1e9  # padding: a degenerate segment far away
                ly[~keep] = 1e9
                return lx, ly

            self.ax, self.ay = local(a)
            self.bx, self.by = local(b)
        self.lox = np.minimum(self.ax, self.bx)
        self.hix = np.maximum(self.ax, self.bx)
        self.loy = np.minimum(self.ay, self.by)
        self.hiy = np.maximum(self.ay, self.by)

    def blocked(self, rows: np.ndarray, boxes: np.ndarray, clearance: np.ndarray) -> np.ndarray:
        """Whether each box (R, 4) of node ``rows`` comes within ``clearance`` (R,) of an edge."""
        x0, x1, y0, y1 = (boxes[:, i, None] for i in range(4))
        c = clearance[:, None]
        cand = (
            (self.lox[rows] <= x1 + c)
            & (self.hix[rows] >= x0 - c)
            & (self.loy[rows] <= y1 + c)
            & (self.hiy[rows] >= y0 - c)
        )
        ri, ei = np.nonzero(cand)
        out = np.zeros(len(rows), bool)
        if len(ri) == 0:
            return out
        g = rows[ri]
        args = (self.ax[g, ei], self.ay[g, ei], self.bx[g, ei], self.by[g, ei])
        args += tuple(boxes[ri, i] for i in range(4))
        cl = clearance[ri]
        touch = cl <= 0.0  # no clearance asked: "within 0" is "meets", a cheaper test
        hit = np.empty(len(ri), bool)
        if touch.all():
            hit[:] = _segment_box_meets(*args)
        else:
            hit[:] = _segment_box_distance(*args) <= cl
        out[ri[hit]] = True
        return out


def _point_segment_distance(p, a, b):
    """Distance from points p (..., 2) to segments a->b (..., 2), broadcasting."""
    d = b - a
    dd = np.maximum(np.einsum("...j,...j->...", d, d), 1e-300)
    rel = p - a
    t = np.clip(np.einsum("...j,...j->...", rel, d) / dd, 0.0, 1.0)
    q = rel - t[..., None] * d
    return np.sqrt(np.einsum("...j,...j->...", q, q))


def _segment_box_meets(ax, ay, bx, by, x0, x1, y0, y1):
    """Whether segments meet (intersect or touch) axis-aligned boxes, element-wise.

    Liang-Barsky clipping of the segment's parameter interval [0, 1] to the box slab by slab:
    they meet exactly when the interval stays non-empty (same answer as a zero distance).
    """
    tmin, tmax = clip_segments(((ax, bx - ax, x0, x1), (ay, by - ay, y0, y1)), parallel=0.0)
    return tmin <= tmax


def _segment_box_distance(ax, ay, bx, by, x0, x1, y0, y1):
    """Exact distance between segments and axis-aligned boxes, element-wise (1-D arrays).

    0 when they meet. The boxes may be degenerate (a segment or a point).
    """

    def pt_box(px, py):
        dx = np.maximum(np.maximum(x0 - px, px - x1), 0.0)
        dy = np.maximum(np.maximum(y0 - py, py - y1), 0.0)
        return dx * dx + dy * dy

    best = np.minimum(pt_box(ax, ay), pt_box(bx, by))
    dx = bx - ax
    dy = by - ay
    inv = 1.0 / np.maximum(dx * dx + dy * dy, 1e-300)
    for cx, cy in ((x0, y0), (x1, y0), (x1, y1), (x0, y1)):
        rx = cx - ax
        ry = cy - ay
        t = np.clip((rx * dx + ry * dy) * inv, 0.0, 1.0)
        qx = rx - t * dx
        qy = ry - t * dy
        best = np.minimum(best, qx * qx + qy * qy)
    # a segment crossing the box with both ends outside: Liang-Barsky clipping
    tmin, tmax = clip_segments(((ax, dx, x0, x1), (ay, dy, y0, y1)), parallel=1e-15)
    return np.where(tmin <= tmax, 0.0, np.sqrt(best))


def free_extension(
    edges: LocalEdges, rows: np.ndarray, ext: np.ndarray, d: int, clearance: np.ndarray
) -> np.ndarray:
    """How far side ``d`` (+x, +y, -x, -y) of each box (R, 4) can move before the strip it sweeps
    comes within ``clearance`` of an edge (R,), exact for a zero clearance and a lower bound
    otherwise (the strip's slab is widened by the clearance as a square, not a disc)."""
    x0, x1, y0, y1 = (ext[:, i, None] for i in range(4))
    c = clearance[:, None]
    ax, ay, bx, by = edges.ax[rows], edges.ay[rows], edges.bx[rows], edges.by[rows]
    if d == 0:
        ua, va, ub, vb, face, lo, hi = ax, ay, bx, by, x1, y0, y1
    elif d == 1:
        ua, va, ub, vb, face, lo, hi = ay, ax, by, bx, y1, x0, x1
    elif d == 2:
        ua, va, ub, vb, face, lo, hi = -ax, ay, -bx, by, -x0, y0, y1
    else:
        ua, va, ub, vb, face, lo, hi = -ay, ax, -by, bx, -y0, x0, x1
    lo, hi = lo - c, hi + c
    # the part of each segment inside the slab lo <= v <= hi (one-slab clipping)
    tmin, tmax = clip_segments(((va, vb - va, lo, hi),), parallel=0.0)
    seen = tmin <= tmax  # part of the segment lies in the slab
    u1 = ua + np.where(seen, tmin, 0.0) * (ub - ua)
    u2 = ua + np.where(seen, tmax, 0.0) * (ub - ua)
    umin, umax = np.minimum(u1, u2), np.maximum(u1, u2)
    gap = np.where(umin >= face, umin - face - c, np.where(umax >= face, 0.0, np.inf))
    gap = np.where(seen, gap, np.inf)
    return gap.min(axis=1) if gap.shape[1] else np.full(len(rows), np.inf)
