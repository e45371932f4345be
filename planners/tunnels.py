"""Disc references and representative boxes (Section III of the paper, Algorithm 1).

Two forms of tunnel, both grown by Algorithm 1 exactly as the paper writes it:

- **discs** (the paper's): the ``n`` covering discs of eq. (6a)/(6b) (``n = 2`` is the paper's)
  shrink to their centres and the obstacles dilate by the disc radius ``R``. For each disc, the
  ``N_R + 1`` representative nodes are its centre at ``t_k = k * t~_f / N_R`` along Traj_P; the
  core of box k is the node (a point) and the box axes follow the finite-difference heading
  ``theta_f(t_k)`` of the disc's reference trajectory. A trial strip "does not overlap the dilated
  map" exactly when its distance to the original obstacles (and the region edge) is at least
  ``R``, which is what is tested here, exactly, for oriented rectangles.
- **footprint** (beyond the paper, for slots no disc cover fits): the core of box k is the exact
  car rectangle at the reference pose of node k, the box axes follow the car's heading, the map
  is the original (undilated) one, and the OCP holds the car's four corners inside the box.
  A box is convex and contains the four corners, so it contains the whole car.

Algorithm 1 (per node): directions ``theta_f + j pi/2`` (j = 0..3); Omega = {0,1,2,3};
``length = 0``; while Omega is not empty, for each j in Omega in order: expand the approved
region by ``Delta_s`` in direction j (the trial strip); if the strip misses the (dilated) map,
accept it and ``length_j += Delta_s``, and drop j once ``length_j > L_limit``; otherwise drop j.
As written, a direction stops at the first length beyond ``L_limit``: every length is at most
``L_limit + Delta_s``. The loop runs over all nodes at once: each round-robin step tests the
trial strips of every node still growing in that direction in one vectorised call.

Units: metres, radians, seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .geometry import ObstacleMap, rect_corners
from .datatypes import Trajectory, Tunnel
from .vehicle import VehicleParams

__all__ = [
    "TunnelConfig",
    "TunnelSet",
    "FORMS",
    "CORNER_LABELS",
    "node_times",
    "disc_references",
    "finite_difference_heading",
    "grow_boxes",
    "build_tunnels",
    "algorithm1_reference",
]

FORMS = ("discs", "footprint", "mixed")
_PROBES = 8  # trials tested per search round in grow_boxes
CORNER_LABELS = ("corner RR", "corner FR", "corner FL", "corner RL")


# ---------------------------------------------------------------------------------- config
@dataclass(frozen=True)
class TunnelConfig:
    """Settings of the tunnel stage (Table I defaults).

    ``n_boxes``: N_R + 1 representative boxes per tunnel (61). ``step``: Delta_s (m, 0.1).
    ``l_limit``: L_limit (m, 8.0). ``n_discs``: discs of the cover (2, the paper's).
    ``margin``: extra clearance (m) every box keeps: ``R + margin`` from the obstacles for
    discs, ``margin`` for the footprint form (0: exactly the paper's dilated map).
    ``fit_margin``: in the automatic choice, a node uses discs only where each disc centre
    is at least ``R + margin + fit_margin`` from the obstacles (a disc node closer than that
    gets a box too thin to move in).
    ``fill`` (beyond the paper; footprint boxes only): after Algorithm 1 each side of a box that
    stopped at an obstacle moves on by the part of a step ``Delta_s`` that is still free, less
    ``fill_gap`` (m). Algorithm 1 leaves up to ``Delta_s`` unused on every such side; in a slot
    with less than that to spare on all four sides its box is the bare car and pins the node
    to its reference pose. The paper's disc boxes are always grown exactly as Algorithm 1 says.
    """

    n_boxes: int = 61
    step: float = 0.1
    l_limit: float = 8.0
    n_discs: int = 2
    margin: float = 0.0
    fit_margin: float = 0.1
    fill: bool = True
    fill_gap: float = 1e-3

    def __post_init__(self) -> None:
        if not (isinstance(self.n_boxes, (int, np.integer)) and self.n_boxes >= 2):
            raise ValueError(f"TunnelConfig.n_boxes must be an integer >= 2, got {self.n_boxes!r}")
        if not (isinstance(self.n_discs, (int, np.integer)) and self.n_discs >= 1):
            raise ValueError(f"TunnelConfig.n_discs must be an integer >= 1, got {self.n_discs!r}")
        for name in ("step", "l_limit"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and v > 0):
                raise ValueError(f"TunnelConfig.{name} must be a positive number, got {v!r}")
        if not isinstance(self.fill, (bool, np.bool_)):
            raise ValueError(f"TunnelConfig.fill must be True or False, got {self.fill!r}")
        for name in ("margin", "fit_margin", "fill_gap"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"TunnelConfig.{name} must be a number >= 0, got {v!r}")
        if self.step > self.l_limit:
            raise ValueError(
                f"TunnelConfig.step ({self.step!r}) must not exceed l_limit ({self.l_limit!r})"
            )

    @property
    def n_r(self) -> int:
        """N_R (boxes minus one)."""
        return self.n_boxes - 1

    @property
    def max_steps(self) -> int:
        """Steps after which a direction is dropped: the first count with count * step > l_limit."""
        return int(math.floor(self.l_limit / self.step + 1e-9)) + 1


# ------------------------------------------------------------------------------ references
def node_times(traj: Trajectory, n_boxes: int) -> np.ndarray:
    """The N_R + 1 representative times ``t_k = t0 + k * duration / N_R`` (evenly in time)."""
    return np.linspace(traj.t[0], traj.t[-1], n_boxes)


def disc_references(
    traj: Trajectory, vehicle: VehicleParams, n: int = 2, times: np.ndarray | None = None
) -> np.ndarray:
    """Disc-centre trajectories of eq. (6a) (``n`` discs, rear first): (len(times), n, 2).

    ``times`` defaults to the trajectory's own grid; poses between grid points are interpolated
    linearly (heading unwrapped).
    """
    from .geometry import disc_centres

    poses = traj.poses if times is None else traj.sample(times)[0][:, :3]
    return disc_centres(poses, vehicle, n)


def finite_difference_heading(points: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Heading of a sampled path by finite differences (central inside, one-sided at the ends).

    ``points`` (K, 2); where the difference is shorter than 1e-6 m (the point is at rest over
    the stencil) ``fallback`` (K,) is used.
    """
    p = np.asarray(points, float)
    d = np.empty_like(p)
    if len(p) == 1:
        return np.asarray(fallback, float).copy()
    d[1:-1] = p[2:] - p[:-2]
    d[0] = p[1] - p[0]
    d[-1] = p[-1] - p[-2]
    norm = np.hypot(d[:, 0], d[:, 1])
    head = np.arctan2(d[:, 1], d[:, 0])
    return np.where(norm > 1e-6, head, np.asarray(fallback, float))


# --------------------------------------------------------------------- exact strip tests
class _LocalEdges:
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
    tmin = np.zeros(len(ax))
    tmax = np.ones(len(ax))
    with np.errstate(divide="ignore", invalid="ignore"):
        for p, q, lo, hi in ((ax, bx - ax, x0, x1), (ay, by - ay, y0, y1)):
            par = q == 0.0
            t1 = (lo - p) / q
            t2 = (hi - p) / q
            tmin = np.maximum(tmin, np.where(par, -np.inf, np.minimum(t1, t2)))
            tmax = np.minimum(tmax, np.where(par, np.inf, np.maximum(t1, t2)))
            tmax = np.where(par & ((p < lo) | (p > hi)), -1.0, tmax)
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
    tmin = np.zeros_like(best)
    tmax = np.ones_like(best)
    with np.errstate(divide="ignore", invalid="ignore"):
        for p, q, lo, hi in ((ax, dx, x0, x1), (ay, dy, y0, y1)):
            par = np.abs(q) < 1e-15
            t1 = (lo - p) / q
            t2 = (hi - p) / q
            tmin = np.maximum(tmin, np.where(par, -np.inf, np.minimum(t1, t2)))
            tmax = np.minimum(tmax, np.where(par, np.inf, np.maximum(t1, t2)))
            tmax = np.where(par & ((p < lo) | (p > hi)), -1.0, tmax)
    return np.where(tmin <= tmax, 0.0, np.sqrt(best))


# ------------------------------------------------------------------------ Algorithm 1
def algorithm1_reference(
    omap: ObstacleMap,
    frame: np.ndarray,
    core: np.ndarray,
    clearance: float,
    config: TunnelConfig,
) -> np.ndarray:
    """Algorithm 1 for one node, transcribed literally (slow; the reference for tests).

    ``frame`` (3,): node position and heading theta_f; ``core`` (4,): (x_lo, x_hi, y_lo, y_hi)
    in the node frame. Returns the step counts (4,) in directions theta_f + j pi/2.
    """
    frame = np.asarray(frame, float)
    ext = np.asarray(core, float).copy()  # approved region Upsilon
    if omap.rects_clearance(frame[None], ext[None])[0] <= clearance and np.any(ext != 0):
        return np.zeros(4, int)
    if np.all(ext == 0) and omap.point_distance(frame[None, :2])[0] <= clearance:
        return np.zeros(4, int)
    omega = [0, 1, 2, 3]  # line 2
    steps = np.zeros(4, int)  # line 3 (length = steps * Delta_s)
    ds = config.step
    while omega:  # line 5
        for i in list(omega):  # line 6
            trial = ext.copy()  # line 7: the strip added in direction i
            if i == 0:
                trial[0], trial[1] = ext[1], ext[1] + ds
            elif i == 1:
                trial[2], trial[3] = ext[3], ext[3] + ds
            elif i == 2:
                trial[0], trial[1] = ext[0] - ds, ext[0]
            else:
                trial[2], trial[3] = ext[2] - ds, ext[2]
            if omap.rects_clearance(frame[None], trial[None])[0] > clearance:  # line 8
                steps[i] += 1  # line 9
                ext = np.array(  # line 10: merge
                    [
                        min(ext[0], trial[0]),
                        max(ext[1], trial[1]),
                        min(ext[2], trial[2]),
                        max(ext[3], trial[3]),
                    ]
                )
                if steps[i] * ds > config.l_limit + 1e-9 * ds:  # line 11
                    omega.remove(i)  # line 12
            else:
                omega.remove(i)  # line 15
    return steps


def _schedule_steps(steps, remaining, first, t):
    """Step counts after virtual trial ``t`` of the round-robin schedule (rows vectorised).

    Virtual trial ``t = 4 q + j`` is direction j's trial in pass q. Direction i (still active)
    makes trials in passes ``first[i] .. first[i] + remaining[i] - 1`` (``remaining`` 0 when
    inactive); a virtual trial of a direction not due in that pass changes nothing. Returns the
    steps (R, 4) after trials 0..t have all passed.
    """
    q = (t // 4)[:, None]
    j = (t % 4)[:, None]
    idx = np.arange(4)[None, :]
    before = np.clip(q - first, 0, remaining)  # trials in passes < q
    due = (first <= q) & (q < first + remaining)
    return steps + before + (due & (idx <= j))


def grow_boxes(
    omap: ObstacleMap,
    frames: np.ndarray,
    core: np.ndarray,
    clearance: float | np.ndarray,
    config: TunnelConfig,
    fill: bool | np.ndarray = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Algorithm 1 for K nodes at once, with the same decisions as :func:`algorithm1_reference`.

    ``frames`` (K, 3): node position and the heading of its four directions; ``core`` (K, 4) or
    (4,): the core in the node frame as (x_lo, x_hi, y_lo, y_hi) (zeros: the node point). A trial
    strip is accepted when its exact distance to the map exceeds ``clearance`` (``R`` for the
    dilated map, 0 for the original map; a scalar or one per node). Returns ``(extents (K, 4),
    steps (K, 4) int, ok (K,))`` where ``steps`` counts the accepted expansions in directions
    (+x, +y, -x, -y) of each frame and ``ok`` says the core itself keeps the clearance (where not,
    its box is the bare core). ``fill`` (a flag, or one per node): afterwards push each side that
    stopped at the map on by what is left free of its last step (``TunnelConfig.fill``); the
    extents include that, the step counts do not.

    How it is fast and still exact: the approved regions after successive trials are nested
    boxes, and a trial passes exactly when the box it produces clears the map (the region
    before it already did). So "trial t fails" is monotone in t along the round-robin schedule,
    and the first failing trial is found by a search with whole-box tests instead of one test
    per trial (up to 4 x 81), for all nodes at once: each round tests ``_PROBES`` trials spread
    over the interval still in doubt (a 9-ary search: about 3 rounds per direction, each one
    vectorised call). After a failure the schedule goes on without that direction, from the
    next one in the same pass.
    """
    frames = np.atleast_2d(np.asarray(frames, float))
    k = len(frames)
    core = np.broadcast_to(np.asarray(core, float), (k, 4)).copy()
    ds = float(config.step)
    max_steps = config.max_steps
    core_reach = float(np.max(np.abs(core))) if k else 0.0
    clearance = np.broadcast_to(np.asarray(clearance, float), (k,)).copy()
    c_max = float(clearance.max()) if k else 0.0
    reach = c_max + (core_reach + ds * max_steps) * math.sqrt(2.0) + 1e-6
    edges = _LocalEdges(omap, frames, reach)
    # the core itself, exactly (a point core: signed distance, so a node inside an obstacle fails)
    point = np.all(core == 0.0, axis=1)
    ok = np.zeros(k, bool)
    if point.any():
        ok[point] = omap.point_distance(frames[point, :2]) > clearance[point]
    if (~point).any():
        ok[~point] = omap.rects_clearance(frames[~point], core[~point]) > clearance[~point]
    steps = np.zeros((k, 4), dtype=int)
    remaining = np.broadcast_to(np.where(ok, max_steps, 0)[:, None], (k, 4)).copy()
    first = np.zeros((k, 4), dtype=int)
    idx4 = np.arange(4)[None, :]

    def box(st, rows):
        s = st * ds
        c = core[rows]
        return np.stack(
            [c[:, 0] - s[:, 2], c[:, 1] + s[:, 0], c[:, 2] - s[:, 3], c[:, 3] + s[:, 1]], 1
        )

    def horizon(rows):
        # virtual trials of the schedule: 4 per pass up to the last pass any direction is due
        return 4 * np.max(np.where(remaining[rows] > 0, first[rows] + remaining[rows], 0), axis=1)

    total = horizon(np.arange(k))
    lo = np.full(k, -1)  # last virtual trial known to pass
    hi = total.copy()  # first known to fail (total: none known yet)
    live = total > 0
    probe = np.arange(1, _PROBES + 1)[None, :]
    while live.any():
        rows = np.nonzero(live)[0]
        n_r = len(rows)
        # _PROBES trials spread over (lo, hi - 1], the last one hi - 1: the first round tests the
        # end of the schedule (if that box clears, every trial passes)
        span = (hi[rows] - lo[rows] - 1)[:, None]
        t = lo[rows, None] + -(-(span * probe) // _PROBES)
        rr = np.repeat(rows, _PROBES)
        st = _schedule_steps(steps[rr], remaining[rr], first[rr], t.reshape(-1))
        free = ~edges.blocked(rr, box(st, rr), clearance[rr]).reshape(n_r, _PROBES)
        n_free = np.where(free.all(axis=1), _PROBES, np.argmin(free, axis=1))  # monotone
        ar = np.arange(n_r)
        lo[rows] = np.where(n_free > 0, t[ar, np.maximum(n_free - 1, 0)], lo[rows])
        hi[rows] = np.where(n_free < _PROBES, t[ar, np.minimum(n_free, _PROBES - 1)], hi[rows])
        conv = hi[rows] == lo[rows] + 1
        done = conv & (hi[rows] == total[rows])  # the whole schedule passes
        r = rows[done]
        if len(r):
            steps[r] = _schedule_steps(steps[r], remaining[r], first[r], total[r] - 1)
            remaining[r] = 0
            live[r] = False
        r = rows[conv & ~done]
        if len(r) == 0:
            continue
        # the first failure is virtual trial hi = 4 q + j: keep what passed, drop direction j
        t_fail = hi[r]
        q = (t_fail // 4)[:, None]
        j = (t_fail % 4)[:, None]
        new_steps = _schedule_steps(steps[r], remaining[r], first[r], t_fail - 1)
        new_steps = np.where((t_fail > 0)[:, None], new_steps, steps[r])
        rem = remaining[r] - (new_steps - steps[r])
        due = (first[r] <= q) & (q < first[r] + remaining[r])
        # the next schedule starts at pass q: directions after j still due there go now,
        # the rest from the next pass on (or later, if they were not due yet)
        new_first = np.where(due, np.where(idx4 > j, 0, 1), np.maximum(first[r] - q, 0))
        rem = np.where(idx4 == j, 0, rem)
        steps[r] = new_steps
        remaining[r] = np.maximum(rem, 0)
        first[r] = new_first
        total[r] = horizon(r)
        lo[r] = -1
        hi[r] = total[r]
        live[r] = total[r] > 0
    ext = box(steps, np.arange(k))
    fill = np.broadcast_to(np.asarray(fill, bool), (k,)) & ok
    if fill.any():
        rows = np.nonzero(fill)[0]
        e = ext[rows]
        for d in range(4):  # the round-robin order; each side sees the others' final extents
            grow = _free_extension(edges, rows, e, d, clearance[rows]) - config.fill_gap
            grow = np.clip(grow, 0.0, ds)
            grow[steps[rows, d] >= max_steps] = 0.0  # stopped by L_limit, not by the map
            if d < 2:
                e[:, 1 if d == 0 else 3] += grow
            else:
                e[:, 0 if d == 2 else 2] -= grow
        ext[rows] = e
    return ext, steps, ok


def _free_extension(
    edges: _LocalEdges, rows: np.ndarray, ext: np.ndarray, d: int, clearance: np.ndarray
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
    dv = vb - va
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - va) / dv
        t2 = (hi - va) / dv
    flat = dv == 0.0
    inside = (va >= lo) & (va <= hi)
    tmin = np.where(flat, np.where(inside, 0.0, 2.0), np.maximum(0.0, np.minimum(t1, t2)))
    tmax = np.where(flat, np.where(inside, 1.0, -1.0), np.minimum(1.0, np.maximum(t1, t2)))
    seen = tmin <= tmax  # part of the segment lies in the slab
    u1 = ua + np.where(seen, tmin, 0.0) * (ub - ua)
    u2 = ua + np.where(seen, tmax, 0.0) * (ub - ua)
    umin, umax = np.minimum(u1, u2), np.maximum(u1, u2)
    gap = np.where(umin >= face, umin - face - c, np.where(umax >= face, 0.0, np.inf))
    gap = np.where(seen, gap, np.inf)
    return gap.min(axis=1) if gap.shape[1] else np.full(len(rows), np.inf)


# ------------------------------------------------------------------------------ tunnels
@dataclass(frozen=True, eq=False)
class TunnelSet:
    """The tunnels of one case: what the OCP constrains and what the figures draw.

    ``tunnels``: the disc tunnels (rear disc first, labelled "disc j") followed, when the
    footprint form is used anywhere, by four corner tunnels (the same box, one per corner).
    ``active`` (n_tunnels, N_R+1): which boxes constrain their point. ``node_form`` (N_R+1,):
    "discs" or "footprint" per node. ``times`` (N_R+1,) and ``poses`` (N_R+1, 3): the
    representative times and reference poses of P. ``frames`` / ``extents``: each box as its
    local frame and (x_lo, x_hi, y_lo, y_hi), shapes (n_tunnels, N_R+1, 3) / (..., 4).
    ``fits`` (N_R+1,): where every disc centre keeps ``R + margin`` (the paper's form applies).
    """

    form: str
    tunnels: tuple[Tunnel, ...]
    active: np.ndarray
    node_form: np.ndarray
    times: np.ndarray
    poses: np.ndarray
    frames: np.ndarray
    extents: np.ndarray
    fits: np.ndarray
    core_ok: np.ndarray
    n_discs: int
    radius: float
    config: TunnelConfig

    @property
    def n_boxes(self) -> int:
        return int(self.times.shape[0])

    @property
    def ok(self) -> bool:
        """Every active box contains its core (no node lies inside the dilated map)."""
        return bool(np.all(self.core_ok))

    @property
    def n_footprint_nodes(self) -> int:
        return int(np.count_nonzero(self.node_form == "footprint"))


def _corner_offsets(vehicle: VehicleParams) -> np.ndarray:
    x0, x1, y0, y1 = vehicle.body_box()
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def build_tunnels(
    reference: Trajectory,
    omap: ObstacleMap,
    vehicle: VehicleParams,
    config: TunnelConfig | None = None,
    form: str = "mixed",
) -> TunnelSet:
    """Grow the tunnels around ``reference`` (Traj_P, or an optimised trajectory).

    ``form``: "discs" (the paper's, every node), "footprint" (the exact car rectangle, every
    node) or "mixed" (discs where they fit with ``fit_margin`` to spare, footprint elsewhere).
    Whether every box is usable is in ``TunnelSet.ok``; nothing is raised for a bad reference.
    """
    config = TunnelConfig() if config is None else config
    if form not in FORMS:
        raise ValueError(f"tunnel form must be one of {FORMS}, got {form!r}")
    if not isinstance(reference, Trajectory):
        raise ValueError(f"reference must be a Trajectory, got {type(reference).__name__}")
    n_b = config.n_boxes
    n = config.n_discs
    radius = vehicle.disc_radius(n)
    times = node_times(reference, n_b)
    poses = reference.sample(times)[0][:, :3]
    centres = disc_references(reference, vehicle, n, times)  # (n_b, n, 2)
    dist = omap.point_distance(centres)  # (n_b, n)
    fits = np.all(dist >= radius + config.margin, axis=1)
    if form == "discs":
        use_fp = np.zeros(n_b, bool)
    elif form == "footprint":
        use_fp = np.ones(n_b, bool)
    else:
        use_fp = ~np.all(dist >= radius + config.margin + config.fit_margin, axis=1)

    tunnels: list[Tunnel] = []
    frames_all, ext_all, active_rows = [], [], []
    offs = vehicle.disc_offsets(n)
    disc_nodes = np.nonzero(~use_fp)[0]
    fp_nodes = np.nonzero(use_fp)[0]
    with_discs = len(disc_nodes) > 0 or form == "discs"
    # disc boxes: the node is the core, axes along theta_f, clearance R (+ margin)
    fr_d = np.zeros((n, n_b, 3))
    for j in range(n):
        fr_d[j, :, :2] = centres[:, j]
        fr_d[j, :, 2] = finite_difference_heading(centres[:, j], poses[:, 2])
    fr_f = poses.copy()  # footprint boxes: the car is the core, axes along its heading
    body = np.array(vehicle.body_box())
    # ---------------------------------------------- Algorithm 1, every box in one call
    f_rows = [fr_d[:, disc_nodes].reshape(-1, 3), fr_f[fp_nodes]]
    c_rows = [np.zeros((n * len(disc_nodes), 4)), np.tile(body, (len(fp_nodes), 1))]
    cl_rows = [
        np.full(n * len(disc_nodes), radius + config.margin),
        np.full(len(fp_nodes), config.margin),
    ]
    fill_rows = np.concatenate([np.zeros(n * len(disc_nodes), bool), np.full(len(fp_nodes), True)])
    e_all, _, ok_all = grow_boxes(
        omap,
        np.concatenate(f_rows),
        np.concatenate(c_rows),
        np.concatenate(cl_rows),
        config,
        fill=fill_rows & config.fill,
    )
    n_disc_rows = n * len(disc_nodes)
    core_ok = np.ones(n_b, bool)
    core_ok[disc_nodes] &= ok_all[:n_disc_rows].reshape(n, len(disc_nodes)).all(axis=0)
    core_ok[fp_nodes] &= ok_all[n_disc_rows:]
    if with_discs:
        ex = np.zeros((n, n_b, 4))
        ex[:, disc_nodes] = e_all[:n_disc_rows].reshape(n, len(disc_nodes), 4)
        for j in range(n):
            tunnels.append(
                Tunnel(rect_corners(fr_d[j], ex[j]), label=f"disc {j}", offset=(offs[j], 0.0))
            )
            frames_all.append(fr_d[j])
            ext_all.append(ex[j])
            active_rows.append(~use_fp)
    if len(fp_nodes):
        ex = np.tile(body, (n_b, 1))
        ex[fp_nodes] = e_all[n_disc_rows:]
        verts = rect_corners(fr_f, ex)
        for lab, off in zip(CORNER_LABELS, _corner_offsets(vehicle), strict=True):
            tunnels.append(Tunnel(verts, label=lab, offset=tuple(off)))
            frames_all.append(fr_f)
            ext_all.append(ex)
            active_rows.append(use_fp.copy())
    node_form = np.where(use_fp, "footprint", "discs")
    actual = "discs" if not use_fp.any() else ("footprint" if use_fp.all() else "mixed")
    return TunnelSet(
        form=actual,
        tunnels=tuple(tunnels),
        active=np.array(active_rows, bool),
        node_form=node_form,
        times=times,
        poses=poses,
        frames=np.array(frames_all),
        extents=np.array(ext_all),
        fits=fits,
        core_ok=core_ok,
        n_discs=n,
        radius=radius,
        config=config,
    )
