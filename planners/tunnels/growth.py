"""Algorithm 1 of the paper: boxes grown step by step from their cores until they meet the
(dilated) map or reach ``L_limit`` — one node as the paper writes it
(:func:`algorithm1_reference`) and every node at once (:func:`grow_boxes`)."""

from __future__ import annotations

import math

import numpy as np

from ..geometry import ObstacleMap
from .config import TunnelConfig
from .strips import LocalEdges, free_extension

__all__ = ["algorithm1_reference", "grow_boxes"]

_PROBES = 8  # trials tested per search round in grow_boxes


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
    edges = LocalEdges(omap, frames, reach)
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
            grow = free_extension(edges, rows, e, d, clearance[rows]) - config.fill_gap
            grow = np.clip(grow, 0.0, ds)
            grow[steps[rows, d] >= max_steps] = 0.0  # stopped by L_limit, not by the map
            if d < 2:
                e[:, 1 if d == 0 else 3] += grow
            else:
                e[:, 0 if d == 2 else 2] -= grow
        ext[rows] = e
    return ext, steps, ok
