"""Real-lot-like parking scenes: :func:`lot_scenario` draws one from a random generator.

A scene is laid out in a lot frame (aisles along x) and then placed in an arbitrary world
frame. It holds one or two aisles 6.5-8 m wide with a row of bays on each side (perpendicular
bays 2.6-3 m wide, or bays angled at 45-60 degrees), optionally a kerb-side row of parallel
slots along the first aisle instead; 20-100 parked cars of assorted sizes with jitter in
position and heading, some empty bays, a few badly parked cars; an optional lot boundary.
The task: drive from the centre line of an aisle, 15-60 m from a free bay or kerb slot, into
it (nose in or reversing in). The whole scene is rotated by any angle, shifted by up to
1 km and its headings are not wrapped (the start and goal headings may lie anywhere in
[-3 pi, 3 pi)).

Every draw is a pure function of the generator's state, so ``lot_scenario(
np.random.default_rng(seed))`` is reproducible; :func:`write_lot_set` writes a fixed-seed
folder of such cases (``planners/data/lot/``).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..cases import write_case
from ..datatypes import Configuration, Scenario, wrap_angle
from ..validation import check_int, check_number, check_type
from ..vehicle import VehicleParams

__all__ = ["lot_scenario", "lot_seed", "write_lot_set", "LOT_SEED", "LOT_COUNT"]

#: the seed and size of the shipped ``planners/data/lot`` set
LOT_SEED = 2026
LOT_COUNT = 120

_CAR_LEN = (4.2, 5.0)  # parked cars' lengths and widths [m]
_CAR_WID = (1.75, 1.95)
_BACK_GAP = 0.35  # a car's far end to the back of its bay [m]


@dataclass(frozen=True)
class _Row:
    """One row of bays along x in the lot frame: ``side`` +1 above its aisle, -1 below."""

    y_edge: float  # the row's edge on its aisle
    side: int
    kind: str  # "perpendicular", "angled" or "parallel"
    x0: float  # first bay's start
    pitch: float  # bay spacing along x
    n: int
    depth: float
    angle: float  # angled rows: bay axis angle from the x axis (rad, in (0, pi/2))


def lot_seed(seed: int, index: int) -> np.random.Generator:
    """The generator of case ``index`` of a set drawn with ``seed``."""
    return np.random.default_rng([int(seed), int(index)])


def lot_scenario(
    rng: np.random.Generator,
    *,
    vehicle: VehicleParams | None = None,
    n_cars: tuple[int, int] = (20, 100),
    boundary: bool | None = None,
    world: bool = True,
    name: str = "lot",
) -> Scenario:
    """Draw one parking-lot scene (see the module docstring).

    ``vehicle``: the car that parks (its size sets the free bay's room; default Table I).
    ``n_cars``: the range of parked cars. ``boundary``: a lot boundary (None: drawn, 40 % of
    scenes). ``world``: place the scene in a random world frame (rotation, shift up to 1 km,
    headings unwrapped); False keeps the lot frame (aisles along x).
    """
    check_type("lot_scenario", "rng", rng, np.random.Generator)
    vehicle = vehicle or VehicleParams()
    lo = check_int("lot_scenario", "n_cars[0]", n_cars[0], lo=1)
    hi = check_int("lot_scenario", "n_cars[1]", n_cars[1], lo=lo)
    if boundary is not None:
        check_type("lot_scenario", "boundary", boundary, bool)
    check_type("lot_scenario", "world", world, bool)
    target = int(rng.integers(lo, hi + 1))

    aisle_w = float(rng.uniform(6.5, 8.0))
    n_aisles = 1 if target < 45 or rng.random() < 0.3 else 2
    per_row = max(3, math.ceil(1.1 * target / (2 * n_aisles)))
    kerb = bool(rng.random() < 0.3)
    rows: list[_Row] = []
    aisles: list[tuple[float, float]] = []
    for a in range(n_aisles):
        kinds = []
        for side in (-1, 1):
            if a == 0 and side == -1 and kerb:
                kinds.append("parallel")
            elif rng.random() < 0.25:
                kinds.append("angled")
            else:
                kinds.append("perpendicular")
        low = _make_row(rng, kinds[0], -1, 0.0, per_row, vehicle)
        if rows:  # back to back with the last aisle's upper row, a kerb strip between
            top = rows[-1]
            low = replace(low, y_edge=top.y_edge + top.depth + 0.3 + low.depth)
        y = low.y_edge
        rows += [low, _make_row(rng, kinds[1], 1, y + aisle_w, per_row, vehicle)]
        aisles.append((y, y + aisle_w))

    # ---- cars, the free bay
    # enough bays for the target (parallel rows hold fewer): lengthen the other rows
    short = target + 1 - sum(r.n for r in rows)
    others = [i for i, r in enumerate(rows) if r.kind != "parallel"]
    for n, i in enumerate(others):
        if short > 0:
            rows[i] = replace(rows[i], n=rows[i].n + math.ceil(short / (len(others) - n)))
            short -= math.ceil(short / (len(others) - n))
    slots = [(r, k) for r, row in enumerate(rows) for k in range(row.n)]
    free = slots[int(rng.integers(len(slots)))]
    # the bays left empty: exactly those beyond the target number of cars
    rest = [s for s in slots if s != free]
    n_empty = max(0, len(rest) - target)
    empty = {rest[i] for i in rng.choice(len(rest), size=n_empty, replace=False)}
    bad = {s for s in slots if rng.random() < 0.05}
    obstacles = []
    for r, k in slots:
        if (r, k) == free or (r, k) in empty:
            continue
        near_free = r == free[0] and abs(k - free[1]) <= 1
        obstacles.append(_parked_car(rng, rows[r], k, (r, k) in bad and not near_free))
    for row in rows:
        if row.kind == "parallel":  # the kerb behind a row of parallel slots
            yk = row.y_edge + row.side * (row.depth + 0.1)
            obstacles.append(_rect(row.x0 - 3.0, row.x0 + row.n * row.pitch + 3.0, yk, 0.3))
    goal = _goal_pose(rng, rows[free[0]], free[1], vehicle)

    # ---- start: on the centre line of an aisle, 15-60 m from the free bay
    r_free = rows[free[0]]
    a_free = min(range(n_aisles), key=lambda a: abs(sum(aisles[a]) / 2 - r_free.y_edge))
    a_start = a_free if n_aisles == 1 or rng.random() < 0.75 else 1 - a_free
    ys = 0.5 * sum(aisles[a_start])
    x_lo = min(rw.x0 for rw in rows) - 6.0
    x_hi = max(rw.x0 + rw.n * rw.pitch for rw in rows) + 6.0
    start = None
    for _ in range(50):
        d = float(rng.uniform(15.0, 60.0))
        if d <= abs(ys - goal[1]):
            continue
        dx = math.sqrt(d * d - (ys - goal[1]) ** 2) * (1 if rng.random() < 0.5 else -1)
        xs = goal[0] + dx
        if x_lo <= xs <= x_hi:
            start = (xs, ys)
            break
    if start is None:  # the rows are short: the aisle's far end, at least 15 m away
        xs = x_hi if goal[0] - x_lo < x_hi - goal[0] else x_lo
        start = (xs, ys)
    heading = 0.0 if rng.random() < 0.5 else math.pi

    if boundary if boundary is not None else rng.random() < 0.4:
        y_lo = min(min(r.y_edge, r.y_edge + r.side * r.depth) for r in rows) - 1.0
        y_hi = max(max(r.y_edge, r.y_edge + r.side * r.depth) for r in rows) + 1.0
        bx_lo = min(x_lo, start[0] - 8.0) - 2.0
        bx_hi = max(x_hi, start[0] + 8.0) + 2.0
        t = 0.3
        obstacles += [
            _rect(bx_lo, bx_hi, y_lo - t / 2, t),
            _rect(bx_lo, bx_hi, y_hi + t / 2, t),
            _rect_xy(bx_lo - t, bx_lo, y_lo - t, y_hi + t),
            _rect_xy(bx_hi, bx_hi + t, y_lo - t, y_hi + t),
        ]

    start_pose = np.array([start[0], start[1], heading])
    goal_pose = np.array(goal)
    if world:
        rot = float(rng.uniform(0.0, 2.0 * math.pi))
        mirror = bool(rng.random() < 0.5)
        shift = rng.uniform(-1000.0, 1000.0, size=2)
        obstacles, start_pose, goal_pose = _place(
            obstacles, start_pose, goal_pose, rot, mirror, shift
        )
        for pose in (start_pose, goal_pose):  # a whole turn off, or none: not wrapped
            pose[2] = float(wrap_angle(pose[2])) + 2.0 * math.pi * int(rng.integers(-1, 2))
    return Scenario.create(
        Configuration(*start_pose), Configuration(*goal_pose), obstacles, name=name, vehicle=vehicle
    )


# ------------------------------------------------------------------------------- layout
def _make_row(rng, kind: str, side: int, edge: float, n: int, vehicle: VehicleParams) -> _Row:
    x0 = float(rng.uniform(-2.0, 2.0))
    if kind == "parallel":
        pitch = float(rng.uniform(vehicle.length + 1.6, vehicle.length + 2.6))
        n = max(3, math.ceil(n * 2.7 / pitch))
        return _Row(edge, side, kind, x0, pitch, n, float(rng.uniform(2.3, 2.6)), 0.0)
    longest = max(_CAR_LEN[1], vehicle.length)
    widest = max(_CAR_WID[1], vehicle.width)
    width = float(rng.uniform(max(2.6, vehicle.width + 0.66), max(3.0, vehicle.width + 1.0)))
    if kind == "angled":
        angle = float(rng.uniform(math.radians(45.0), math.radians(60.0)))
        # deep enough for the longest car at that angle, with room to spare
        depth = longest * math.sin(angle) + widest * math.cos(angle) + float(rng.uniform(0.3, 0.6))
        return _Row(edge, side, kind, x0, width / math.sin(angle), n, depth, angle)
    depth = float(rng.uniform(longest + 0.3, longest + 0.8))
    return _Row(edge, side, kind, x0, width, n, depth, math.pi / 2)


def _bay_centre(row: _Row, k: int, length: float) -> tuple[float, float, float]:
    """Where a car ``length`` long stands in bay ``k``: its centre and the bay's axis (the
    heading pointing out of the aisle; along x for parallel slots). Perpendicular bays: its
    far end ``_BACK_GAP`` from the back of the bay; parallel and angled: centred."""
    xc = row.x0 + (k + 0.5) * row.pitch
    if row.kind == "parallel":
        return xc, row.y_edge + row.side * row.depth / 2, 0.0
    out = math.atan2(row.side * math.sin(row.angle), math.cos(row.angle))
    if row.kind == "perpendicular":
        return xc, row.y_edge + row.side * (row.depth - _BACK_GAP - length / 2), out
    return xc, row.y_edge + row.side * row.depth / 2, out


def _parked_car(rng, row: _Row, k: int, badly: bool) -> np.ndarray:
    length = float(rng.uniform(*_CAR_LEN))
    width = float(rng.uniform(*_CAR_WID))
    xc, yc, th = _bay_centre(row, k, length)
    if row.kind == "parallel":
        along = float(rng.uniform(-0.4, 0.4))
        lateral = float(rng.normal(0.0, 0.08))
    else:
        along = float(rng.normal(0.0, 0.1))
        lateral = float(np.clip(rng.normal(0.0, 0.12), -0.25, 0.25))
    th += float(rng.normal(0.0, 0.03))
    if badly:
        th += float(rng.choice([-1.0, 1.0]) * rng.uniform(0.08, 0.2))
        lateral += float(rng.uniform(-0.3, 0.3))
    c, s = math.cos(th), math.sin(th)
    xc += along * c - lateral * s
    yc += along * s + lateral * c
    if rng.random() < 0.4:  # parked the other way round: the same rectangle
        th += math.pi
    return _oriented_rect(xc, yc, th, length, width)


def _goal_pose(rng, row: _Row, k: int, vehicle: VehicleParams) -> tuple[float, float, float]:
    """The rear-axle pose of the parking car in bay ``k`` of ``row``."""
    cx, cy, out = _bay_centre(row, k, vehicle.length)
    if row.kind == "parallel":
        th = 0.0 if rng.random() < 0.5 else math.pi
        cy -= row.side * 0.05
    else:
        th = out if rng.random() < 0.5 else out + math.pi  # nose in or reversed in
    # P (the rear axle) lies centre_offset behind the body's centre
    return (
        cx - vehicle.centre_offset * math.cos(th),
        cy - vehicle.centre_offset * math.sin(th),
        th,
    )


def _oriented_rect(xc, yc, th, length, width) -> np.ndarray:
    c, s = math.cos(th), math.sin(th)
    hl, hw = length / 2, width / 2
    loc = np.array([[-hl, -hw], [hl, -hw], [hl, hw], [-hl, hw]])
    return np.column_stack([xc + loc[:, 0] * c - loc[:, 1] * s, yc + loc[:, 0] * s + loc[:, 1] * c])


def _rect(x0, x1, yc, t) -> np.ndarray:
    return _rect_xy(x0, x1, yc - t / 2, yc + t / 2)


def _rect_xy(x0, x1, y0, y1) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def _place(obstacles, start, goal, rot: float, mirror: bool, shift):
    """Rotate by ``rot``, mirror (y -> -y first) when asked, then shift; polygons keep CCW."""
    c, s = math.cos(rot), math.sin(rot)
    R = np.array([[c, -s], [s, c]])
    fy = -1.0 if mirror else 1.0

    def pts(p):
        q = np.asarray(p, dtype=float) * np.array([1.0, fy])
        return q @ R.T + shift

    def pose(p):
        xy = pts(p[None, :2])[0]
        return np.array([xy[0], xy[1], fy * p[2] + rot])

    polys = [pts(p)[::-1] if mirror else pts(p) for p in obstacles]
    return polys, pose(start), pose(goal)


# ------------------------------------------------------------------------------- the set
def write_lot_set(
    out: str | os.PathLike,
    count: int = LOT_COUNT,
    seed: int = LOT_SEED,
    overwrite: bool = False,
    vehicle: VehicleParams | None = None,
) -> list[Path]:
    """Write ``count`` cases ``Lot_<i>.csv`` (i = 1..count) drawn with :func:`lot_seed`
    ``(seed, i)``: the same files on every machine."""
    check_int("write_lot_set", "count", count, lo=1)
    check_number("write_lot_set", "seed", seed)
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    files = []
    for i in range(1, count + 1):
        scen = lot_scenario(lot_seed(seed, i), vehicle=vehicle, name=f"Lot_{i}")
        files.append(write_case(scen, d / f"Lot_{i}.csv", overwrite=overwrite))
    return files
