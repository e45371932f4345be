"""The generated scene families of :mod:`tunnelpark_gym.scenarios`, compiled with numba.

Each family's numpy generator there (``_perpendicular``, ``_parallel``, ``_angled``,
``_cluttered`` and their helpers) is written here again as a compiled function that draws the
same random numbers from the same generator (:mod:`tunnelpark_gym.vector.rng`), in the same
order, and does the same float arithmetic in the same order, so a seed gives the same scene bit
for bit (``tests/test_env_scene_kernels.py`` compares them); :func:`draw_scene` is
``sample_scenario``'s loop around them, with the same exact start/goal check (the vector
kernel's footprint test). A scene comes out as flat arrays: ``meta`` (start, goal, region, the
numbers of its name, its family), the obstacle vertices and the edges and owners that the
vector kernel uses (what ``vector.ahead.scene_arrays`` makes of the scene).

The numpy generators use ``np.cos``, ``np.sin`` and ``np.hypot``, the compiled ones libm's
``cos``, ``sin`` and ``hypot``; :data:`EXACT` says whether they agree on this machine (checked
once on import), and the compiled generators are only used where they do.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..scenarios import GENERATED_FAMILIES, GOAL_CLEARANCE, START_CLEARANCE
from . import kernels
from .rng import integers, random, random_n, uniform, uniform_n

__all__ = ["EXACT", "FAMILIES", "MIXED", "MIXED_COMPILED", "draw_scene"]

FAMILIES = ("perpendicular", "parallel", "angled", "cluttered")  # family codes 0-3
MIXED = len(FAMILIES)  # family code of "mixed": one of FAMILIES, drawn as sample_scenario does
# "mixed" is compiled only while it means these four (sample_scenario: GENERATED_FAMILIES)
MIXED_COMPILED = tuple(GENERATED_FAMILIES) == FAMILIES
_RAD45 = math.radians(45.0)
_RAD60 = math.radians(60.0)
_KERB_EXTENT = 22.0
_NAN = math.nan
_jit = numba.njit(cache=True)


# --------------------------------------------------------------------- geometry helpers


@_jit
def _room(out, k, n):
    """``out`` with room for ``n`` more rectangles after the first ``k``."""
    if k + n <= out.shape[0]:
        return out
    grown = np.empty((max(2 * out.shape[0], k + n), 4, 2))
    grown[:k] = out[:k]
    return grown


@_jit
def _rects(cx, cy, heading, length, width, present, out, k):
    """``scenarios._rects(...)[present]`` appended to ``out[:k]`` (corners (4, 2) each,
    counter-clockwise, the same arithmetic): ``(out, new count)``."""
    out = _room(out, k, heading.shape[0])
    for j in range(heading.shape[0]):
        if not present[j]:
            continue
        c = math.cos(heading[j])
        s = math.sin(heading[j])
        for q, (ux, uy) in enumerate(((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5))):
            a = ux * length[j]
            b = uy * width[j]
            out[k, q, 0] = (cx[j] + c * a) - s * b
            out[k, q, 1] = (cy[j] + s * a) + c * b
        k += 1
    return out, k


@_jit
def _edges(verts, starts, n_polys, region):
    """``oriented_edges`` of the polygons ``verts[starts[j]:starts[j + 1]]`` and the region
    as ``vector.ahead.scene_arrays`` gives them: edges (E, 4) [p0, p1], owners (-1: region)."""
    nv = starts[n_polys]
    edges = np.empty((nv + 4, 4))
    owner = np.empty(nv + 4, dtype=np.int64)
    for j in range(n_polys):
        a, b = starts[j], starts[j + 1]
        x0, y0 = verts[a, 0], verts[a, 1]
        area = 0.0  # twice the signed area, summed in oriented_edges' order
        for v in range(a, b):
            w = v + 1 if v + 1 < b else a
            rx, ry = verts[v, 0] - x0, verts[v, 1] - y0
            area += rx * (verts[w, 1] - y0) - ry * (verts[w, 0] - x0)
        flip = area < 0.0
        for v in range(a, b):
            w = v + 1 if v + 1 < b else a
            p, q = (w, v) if flip else (v, w)
            edges[v, 0], edges[v, 1] = verts[p, 0], verts[p, 1]
            edges[v, 2], edges[v, 3] = verts[q, 0], verts[q, 1]
            owner[v] = j
    x0, y0, x1, y1 = region[0], region[1], region[2], region[3]
    wall = ((x0, y0), (x0, y1), (x1, y1), (x1, y0))  # clockwise
    for q in range(4):
        e = nv + q
        edges[e, 0], edges[e, 1] = wall[q]
        edges[e, 2], edges[e, 3] = wall[(q + 1) % 4]
        owner[e] = -1
    return edges, owner


@_jit
def _aisle_start(r, x_lo, x_hi, y_centre, y_noise, heading, heading_noise, off, meta):
    """``scenarios._aisle_start`` into ``meta[0:3]`` (P of a body centred in the lane)."""
    cx = uniform(r, x_lo, x_hi)
    cy = y_centre + uniform(r, -y_noise, y_noise)
    h = heading + uniform(r, -heading_noise, heading_noise)
    meta[0] = cx - off * math.cos(h)
    meta[1] = cy - off * math.sin(h)
    meta[2] = h


@_jit
def _goal_from_centre(cx, cy, heading, off, meta):
    """``scenarios._p_from_centre`` of the goal into ``meta[3:6]``."""
    meta[3] = cx - off * math.cos(heading)
    meta[4] = cy - off * math.sin(heading)
    meta[5] = heading


@_jit
def _row_along(r, start, direction, extent, occupancy, kerb_y, max_width, first_always, out, k):
    """``scenarios._row_along`` appended to ``out[:k]``: ``(out, new count)``."""
    n = int(math.ceil(max(0.0, extent - start) / 4.8)) + 1
    length = uniform_n(r, 4.2, 4.9, n)
    width = np.minimum(uniform_n(r, 1.75, 1.95, n), max_width)
    gaps = uniform_n(r, 0.6, 1.4, n)
    u = random_n(r, n)
    present = np.empty(n, dtype=np.bool_)
    acc = 0.0  # np.cumsum(length + gaps), in order
    cx = np.empty(n)
    for j in range(n):
        edge = start + (0.0 if j == 0 else acc)
        acc = length[j] + gaps[j] if j == 0 else acc + (length[j] + gaps[j])
        present[j] = (u[j] < occupancy) and (edge < extent)
        cx[j] = direction * (edge + length[j] / 2.0)
    if first_always:
        present[0] = True
    lift = uniform_n(r, 0.0, 0.1, n)
    heading = uniform_n(r, -0.02, 0.02, n)
    cy = np.empty(n)
    for j in range(n):
        cy[j] = (kerb_y + width[j] / 2.0) + lift[j]
    return _rects(cx, cy, heading, length, width, present, out, k)


@_jit
def _bay_cars(r, n_side, occupancy, bay_width, skip_centre):
    """The draws of a row of ``2 n_side + 1`` bays' parked cars, in the numpy generators'
    order: present, length, width, lateral and gap fractions, heading jitter."""
    n = 2 * n_side + 1
    present = random_n(r, n) <= occupancy
    if skip_centre:
        present[n_side] = False
    length = uniform_n(r, 4.2, 4.9, n)
    width = np.minimum(uniform_n(r, 1.75, 1.95, n), bay_width - 0.3)
    lat = uniform_n(r, -1.0, 1.0, n)
    g = random_n(r, n)
    hdg = uniform_n(r, -0.03, 0.03, n)
    return present, length, width, lat, g, hdg


@_jit
def _row_of_bays(
    r, n_side, bay_width, depth, mouth_y, inward, occupancy, skip_centre, lateral_room, out, k
):
    """``scenarios._row_of_bays`` appended to ``out[:k]``: ``(out, new count)``."""
    n = 2 * n_side + 1
    present, length, width, lat, g, hdg = _bay_cars(r, n_side, occupancy, bay_width, skip_centre)
    cx = np.empty(n)
    cy = np.empty(n)
    heading = np.empty(n)
    for j in range(n):
        room = min(max((bay_width - width[j]) / 2.0 - 0.05, 0.0), lateral_room)
        cx[j] = float(j - n_side) * bay_width + lat[j] * room
        slack = max(0.2, depth - length[j] - 0.15)
        gap = 0.15 + g[j] * (slack - 0.15)
        cy[j] = mouth_y + inward * (depth - gap - length[j] / 2.0)
        heading[j] = math.pi / 2.0 + hdg[j]
    return _rects(cx, cy, heading, length, width, present, out, k)


# --------------------------------------------------------------------- the families
# Each writes its rectangles to ``out`` and the start, goal, region and name numbers to
# ``meta`` ([start x, y, theta, goal x, y, theta, region x0, y0, x1, y1, name numbers...]);
# it returns ``(out, count)``, count -1 where the numpy generator returns None.


@_jit
def _perpendicular(r, d, kn, veh, meta, out):
    width_v, length_v, off = veh[0], veh[1], veh[2]
    margin = kn[0] * uniform(r, 0.9, 1.1)
    bay = width_v + 2.0 * margin
    depth = max(5.3, length_v + 0.6)
    aisle = kn[1] * uniform(r, 0.95, 1.05)
    occ = kn[2]
    n_side = integers(r, 4, 7)
    out, k = _row_of_bays(r, n_side, bay, depth, 0.0, -1.0, occ, True, margin / 3.0, out, 0)
    top = aisle
    if random(r) < 0.5 + 0.4 * d:  # a row of cars across the aisle, shifted along it
        offset = uniform(r, -bay / 2, bay / 2)
        k0 = k
        out, k = _row_of_bays(r, n_side, bay, depth, aisle, 1.0, occ, False, margin / 2, out, k)
        for q in range(k0, k):
            for v in range(4):
                out[q, v, 0] += offset
                out[q, v, 1] += 0.0
        top = aisle + depth
    x_half = (n_side + 0.5) * bay + 1.0
    meta[6], meta[7], meta[8], meta[9] = -x_half, -depth - 0.3, x_half, top + 0.3
    reverse = random(r) < 0.5
    _goal_from_centre(0.0, -depth / 2.0, math.pi / 2.0 if reverse else -math.pi / 2.0, off, meta)
    direction = 1.0 if random(r) < 0.5 else -1.0
    lo, hi = 2.0, max(2.5, kn[4])
    side = -direction
    x_lo, x_hi = (side * hi, side * lo) if side < 0 else (side * lo, side * hi)
    x_lo = max(x_lo, -x_half + length_v)
    x_hi = min(x_hi, x_half - length_v)
    if x_lo >= x_hi:
        return out, -1
    y_noise = max(0.0, aisle / 2.0 - width_v / 2.0 - START_CLEARANCE - 0.6)
    heading = 0.0 if direction > 0 else math.pi
    _aisle_start(r, x_lo, x_hi, aisle / 2.0, min(0.4, y_noise), heading, kn[3], off, meta)
    meta[10], meta[11], meta[12] = 1.0 if reverse else 0.0, bay, aisle
    return out, k


@_jit
def _parallel(r, d, kn, veh, meta, out):
    width_v, length_v, off = veh[0], veh[1], veh[2]
    slot = kn[0] * length_v * uniform(r, 0.97, 1.03)
    kerb_gap = 0.25
    lane_w = 2.2
    road = kn[1] * uniform(r, 0.95, 1.05)
    occ = kn[2]
    extent = _KERB_EXTENT
    mw = lane_w - kerb_gap
    out, k = _row_along(r, slot / 2.0, 1.0, extent, occ, kerb_gap, mw, True, out, 0)
    out, k = _row_along(r, slot / 2.0, -1.0, extent, occ, kerb_gap, mw, True, out, k)
    out = _room(out, k, 1)
    kerb = ((-24.0, -0.5), (24.0, -0.5), (24.0, 0.0), (-24.0, 0.0))  # scenarios._KERB
    for v in range(4):
        out[k, v, 0], out[k, v, 1] = kerb[v]
    k += 1
    far = lane_w + road
    top = far
    if random(r) < 0.5 + 0.4 * d:
        x = -extent + uniform(r, 0.0, 2.0)
        out, k = _row_along(r, x, 1.0, extent, occ, far + 0.25, 2.0, False, out, k)
        top = far + lane_w
    meta[6], meta[7], meta[8], meta[9] = -extent, -0.5, extent, top + 0.3
    _goal_from_centre(0.0, kerb_gap + width_v / 2.0 + 0.05, 0.0, off, meta)
    lane_y = lane_w + min(road / 2.0, width_v / 2.0 + 0.9)
    ahead = random(r) < 0.8
    dist = kn[4]
    if ahead:
        x_lo, x_hi = slot / 2.0, slot / 2.0 + dist
    else:
        x_lo, x_hi = -slot / 2.0 - dist, -slot / 2.0 - 1.0
    y_noise = max(0.0, min(0.3, road / 2.0 - width_v / 2.0 - START_CLEARANCE - 0.3))
    _aisle_start(r, x_lo, x_hi, lane_y, y_noise, 0.0, kn[3], off, meta)
    meta[10], meta[11] = slot, road
    return out, k


@_jit
def _angled(r, d, kn, veh, meta, out):
    width_v, length_v, off = veh[0], veh[1], veh[2]
    alpha = uniform(r, _RAD45, _RAD60)
    margin = kn[0] * uniform(r, 0.9, 1.1)
    bay = width_v + 2.0 * margin
    pitch = bay / math.sin(alpha)
    setback = (bay / 2.0) / math.tan(alpha)
    depth = setback + max(5.3, length_v + 0.6)
    aisle = kn[1] * uniform(r, 0.95, 1.05)
    occ = kn[2]
    n_side = integers(r, 4, 7)
    into = -alpha
    ux, uy = math.cos(into), math.sin(into)
    n = 2 * n_side + 1
    present, length, width, lat, g, hdg = _bay_cars(r, n_side, occ, bay, True)
    cx = np.empty(n)
    cy = np.empty(n)
    heading = np.empty(n)
    for j in range(n):
        room = min(max((bay - width[j]) / 2.0 - 0.05, 0.0), margin / 3.0)
        la = lat[j] * room
        slack = max(0.2, depth - setback - length[j] - 0.15)
        along = setback + 0.15 + g[j] * (slack - 0.15) + length[j] / 2.0
        cx[j] = float(j - n_side) * pitch + along * ux - la * uy
        cy[j] = along * uy + la * ux
        heading[j] = into + hdg[j]
    out, k = _rects(cx, cy, heading, length, width, present, out, 0)
    bottom = depth * uy - (bay / 2.0) * math.cos(alpha) - 0.3
    top = aisle
    if random(r) < 0.5 + 0.4 * d:  # cars parked along the far side of the aisle
        start = float(-n_side) * pitch
        out, k = _row_along(
            r, start, 1.0, n_side * pitch + depth, occ, aisle + 0.2, 2.0, False, out, k
        )
        top = aisle + 2.2
    x_lo = -(n_side + 0.5) * pitch - 1.0
    x_hi = (n_side + 0.5) * pitch + depth * ux + 1.0
    meta[6], meta[7], meta[8], meta[9] = x_lo, bottom, x_hi, top + 0.3
    centre = setback + (depth - setback) / 2.0
    _goal_from_centre(centre * ux, centre * uy, into, off, meta)
    dist = kn[4]
    s_lo = max(-dist, x_lo + length_v)
    s_hi = max(-4.0, x_lo + length_v + 0.5)
    if s_lo >= s_hi:
        return out, -1
    y_noise = max(0.0, min(0.4, aisle / 2.0 - width_v / 2.0 - START_CLEARANCE - 0.5))
    _aisle_start(r, s_lo, s_hi, aisle / 2.0, y_noise, 0.0, kn[3], off, meta)
    meta[10], meta[11], meta[12] = alpha, bay, aisle
    return out, k


@_jit
def _convex_polygon(r, cx, cy, radius, verts, k):
    """``scenarios._convex_polygon`` into ``verts[k:]``: the new vertex count."""
    n = integers(r, 3, 7)
    two_pi = 2.0 * math.pi
    while True:
        ang = np.sort(uniform_n(r, 0.0, two_pi, n))
        widest = ang[0] + two_pi - ang[n - 1]
        for j in range(n - 1):
            widest = max(widest, ang[j + 1] - ang[j])
        if widest < math.pi * 0.95:  # keeps the centre inside: a fat polygon
            break
    rad = uniform_n(r, 0.75, 1.0, n)
    for j in range(n):
        rj = radius * rad[j]
        verts[k + j, 0] = cx + rj * math.cos(ang[j])
        verts[k + j, 1] = cy + rj * math.sin(ang[j])
    return k + n


@_jit
def _cluttered(r, d, kn, veh, meta, geom10):
    """``scenarios._cluttered``: ``(verts, starts, count, edges, owner)``, count -1: None."""
    half = 20.0
    n_obs = int(kn[0])
    gap = kn[1]
    px = np.empty(n_obs)
    py = np.empty(n_obs)
    pr = np.empty(n_obs)
    nc = 0
    none = (np.empty((0, 2)), np.zeros(1, np.int64), -1, np.empty((0, 4)), np.empty(0, np.int64))
    for _ in range(4):
        radii = uniform_n(r, 3.0, 5.5, 64)
        u = uniform_n(r, -1.0, 1.0, 128)  # (64, 2), row by row
        fx = np.empty(64)
        fy = np.empty(64)
        fr = np.empty(64)
        nf = 0
        for j in range(64):
            scale = half - radii[j] - gap
            x = u[2 * j] * scale
            y = u[2 * j + 1] * scale
            free = True
            for c in range(nc):
                dx = x - px[c]
                dy = y - py[c]
                rr = radii[j] + pr[c] + gap
                if dx * dx + dy * dy < rr * rr:
                    free = False
                    break
            if free:
                fx[nf], fy[nf], fr[nf] = x, y, radii[j]
                nf += 1
        if nf == 0:
            continue
        # greedy, in order: each candidate clear of every circle taken before it
        left = np.ones(nf, dtype=np.bool_)
        a = 0
        while nc < n_obs:
            while a < nf and not left[a]:
                a += 1
            if a == nf:
                break
            px[nc], py[nc], pr[nc] = fx[a], fy[a], fr[a]
            nc += 1
            for b in range(a + 1, nf):
                dx = fx[b] - fx[a]
                dy = fy[b] - fy[a]
                rr = fr[b] + fr[a] + gap
                if dx * dx + dy * dy < rr * rr:
                    left[b] = False
            a += 1
        if nc == n_obs:
            break
    if nc < n_obs:
        return none
    verts = np.empty((6 * n_obs, 2))
    starts = np.zeros(n_obs + 1, np.int64)
    for c in range(n_obs):
        starts[c + 1] = _convex_polygon(r, px[c], py[c], pr[c], verts, starts[c])
    verts = verts[: starts[n_obs]]
    region = np.array([-half, -half, half, half])
    meta[6], meta[7], meta[8], meta[9] = -half, -half, half, half
    edges, owner = _edges(verts, starts, n_obs, region)
    clearance = max(kn[2], START_CLEARANCE, GOAL_CLEARANCE)
    lim = half - veh[3] - clearance
    cand = np.empty((24, 3))
    xy = uniform_n(r, -lim, lim, 48)
    th = uniform_n(r, -math.pi, math.pi, 24)
    for j in range(24):
        cand[j, 0], cand[j, 1], cand[j, 2] = xy[2 * j], xy[2 * j + 1], th[j]
    # the start: the first candidate clear by ``clearance``; the goal: the first clear one at
    # least min_travel from it (the start itself included, as there); at least two clear.
    # Candidates are tested in order, only until both are known: the same answer.
    margin = np.full(1, clearance)
    first = -1
    goal = -1
    n_ok = 0
    for j in range(24):
        pose = cand[j : j + 1]
        if kernels._footprint_jit(pose, margin, edges, edges.shape[0], owner, region, geom10)[0]:
            continue
        n_ok += 1
        if first < 0:
            first = j
        far = math.hypot(cand[j, 0] - cand[first, 0], cand[j, 1] - cand[first, 1]) >= kn[3]
        if goal < 0 and far:
            goal = j
        if goal >= 0 and n_ok >= 2:
            break
    if n_ok < 2 or goal < 0:
        return none
    meta[0], meta[1], meta[2] = cand[first, 0], cand[first, 1], cand[first, 2]
    meta[3], meta[4], meta[5] = cand[goal, 0], cand[goal, 1], cand[goal, 2]
    meta[10] = n_obs
    return verts, starts, n_obs, edges, owner


# --------------------------------------------------------------------- one scene


@_jit
def draw_scene(code, r, knobs, d, veh, geom, geom10, check, tries):
    """``sample_scenario``'s loop for a generated family (``code``: 0-3, or MIXED: one drawn
    first, as there): ``(ok, meta, verts, starts, edges, owner)``, ``meta[15]`` the family.
    With ``check`` the start and goal footprints grown by their clearances are tested with
    ``geom`` (as ``valid_scene`` / ``scenarios._valid``) and a failed draw is drawn again, up
    to ``tries`` draws; without it, the first draw is returned (ok False: None)."""
    meta = np.full(16, _NAN)
    if code == MIXED:
        code = integers(r, 0, MIXED)
    meta[15] = code
    kn = knobs[code]
    out = np.empty((32, 4, 2))
    empty = np.empty((0, 2))
    for _ in range(tries):
        if code == 3:
            verts, starts, m, edges, owner = _cluttered(r, d, kn, veh, meta, geom10)
            if m >= 0:
                return True, meta, verts, starts, edges, owner
            continue
        if code == 0:
            out, m = _perpendicular(r, d, kn, veh, meta, out)
        elif code == 1:
            out, m = _parallel(r, d, kn, veh, meta, out)
        else:
            out, m = _angled(r, d, kn, veh, meta, out)
        if m < 0:
            if not check:
                break
            continue
        verts = out[:m].copy().reshape(4 * m, 2) if m else empty
        starts = np.arange(0, 4 * m + 1, 4)
        region = meta[6:10].copy()
        edges, owner = _edges(verts, starts, m, region)
        if not check:
            return True, meta, verts, starts, edges, owner
        poses = np.empty((2, 3))
        poses[0, :] = meta[0:3]
        poses[1, :] = meta[3:6]
        margins = np.array([START_CLEARANCE, GOAL_CLEARANCE])
        hits = kernels._footprint_jit(poses, margins, edges, edges.shape[0], owner, region, geom)
        if not (hits[0] or hits[1]):
            return True, meta, verts, starts, edges, owner
    return False, meta, empty, np.zeros(1, np.int64), np.empty((0, 4)), np.empty(0, np.int64)


@_jit
def _libm(x):
    """cos, sin and hypot(x, 0.7 x - 1) of every x, as the compiled generators compute them."""
    c = np.empty_like(x)
    s = np.empty_like(x)
    h = np.empty_like(x)
    for i in range(x.shape[0]):
        c[i] = math.cos(x[i])
        s[i] = math.sin(x[i])
        h[i] = math.hypot(x[i], 0.7 * x[i] - 1.0)
    return c, s, h


def _exact() -> bool:
    """Do numba's ``cos``, ``sin`` and ``hypot`` give numpy's floats here (as the generators'
    ``np.cos``, ``np.sin`` and ``np.hypot``)? Checked on 20k values of the generators' ranges."""
    x = np.random.default_rng(12345).uniform(-7.0, 7.0, 20000)
    c, s, h = _libm(x)
    return bool(
        np.array_equal(c, np.cos(x))
        and np.array_equal(s, np.sin(x))
        and np.array_equal(h, np.hypot(x, 0.7 * x - 1.0))
    )


EXACT = _exact()
