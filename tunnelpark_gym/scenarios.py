"""Scenario families for TunnelPark: parking lots sampled from a ``np.random.Generator``.

Every family returns a :class:`planners.datatypes.Scenario` (SI units, radians; poses are of the
rear-axle mid-point P) whose start and goal are collision-free by construction and checked
with an exact rectangle test, grown by a clearance margin (the vector env's compiled footprint
test where numba is installed, else :class:`planners.geometry.ObstacleMap`; both exact).
A seed gives the same scene whichever runs: the generators are written for speed (whole rows
of parked cars per array operation, scenarios built without re-validating what they built)
but draw the same random numbers in the same order and do the same arithmetic. Where numba is
installed the generated families are drawn by their compiled twins in
:mod:`tunnelpark_gym.vector.scenes` (the same draws and arithmetic again, one compiled call per
scene); the functions below are the reference and the fallback.

========================  ===================================================================
family                    what is sampled
========================  ===================================================================
``perpendicular``         a bay in a row of parked cars, entered in reverse or forwards from an
                          aisle; across the aisle another row of cars or a wall.
``parallel``              a kerb-side slot between two parked cars; the car starts in the
                          lane beside the row; across the road more parked cars or a wall.
``angled``                a bay of a row slanted by 45-60 degrees, entered forwards from a
                          one-way aisle.
``cluttered``             5 random convex polygons in a 40 m x 40 m map (as the LIOM set),
                          random start and goal poses.
``tpcap`` / ``liom``      a case of the shipped public benchmark sets (``planners/data``),
                          shifted so that the start lies at the origin (``Scenario.to_local``).
``lot``                   a dense real-lot-like scene (:func:`planners.scenes.lot_scenario`:
                          rows of 20-100 parked cars with jitter, a few badly parked, aisles,
                          an optional boundary, the start in an aisle 15-60 m from the free
                          bay or kerb slot, in a random world frame), drawn afresh per seed;
                          difficulty sets the most parked cars, ``20 + 80 d``.
``mixed``                 one of the four generated families above, uniformly.
========================  ===================================================================

``difficulty`` in [0, 1] interpolates every knob between an easy and a hard value (default
0.5, realistic lots). At 0.5: perpendicular/angled bays 1.05 m wider than the car, aisles
7.25 m (perpendicular) and 6 m (angled); parallel slots 1.475 car lengths; cluttered maps with
5 obstacles; parked neighbours present with probability 0.8. The ``Knob`` table below gives
the ends of each range. Random jitter is kept inside the slot margins, so that the goal
clearance is never below ``GOAL_CLEARANCE`` and the start clearance never below
``START_CLEARANCE``.

(A little over 600 lines: the four generators are the reference the compiled twins in
:mod:`tunnelpark_gym.vector.scene_kernels` are checked against, and read best side by side.)
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from planners.cases import benchmark_dir, list_cases, load_case
from planners.datatypes import Configuration, Scenario
from planners.geometry import obstacle_map
from planners.vehicle import VehicleParams

__all__ = [
    "FAMILIES",
    "GENERATED_FAMILIES",
    "PUBLIC_FAMILIES",
    "LOT_FAMILIES",
    "GOAL_CLEARANCE",
    "START_CLEARANCE",
    "Knob",
    "KNOBS",
    "sample_scenario",
    "load_scenario",
    "public_cases",
    "check_scenario",
]

GENERATED_FAMILIES = ("perpendicular", "parallel", "angled", "cluttered")
PUBLIC_FAMILIES = ("tpcap", "liom")
#: dense lots (planners.scenes.lot_scenario): not in "mixed", which keeps its four families
LOT_FAMILIES = ("lot",)
FAMILIES = GENERATED_FAMILIES + PUBLIC_FAMILIES + LOT_FAMILIES + ("mixed",)
GOAL_CLEARANCE = 0.10  # m: least gap between the goal footprint and any obstacle
START_CLEARANCE = 0.40  # m: least gap between the start footprint and any obstacle
_PUBLIC_DIRS = {"tpcap": "tpcap", "liom": "liom115"}
_MAX_TRIES = 50


@dataclass(frozen=True)
class Knob:
    """A quantity that difficulty moves linearly from ``easy`` (0) to ``hard`` (1)."""

    easy: float
    hard: float

    def at(self, difficulty: float) -> float:
        return self.easy + (self.hard - self.easy) * difficulty


#: every difficulty knob, by family (lengths in metres, angles in radians); read-only
_KNOBS = {
    "perpendicular": {
        "side_margin": Knob(0.80, 0.25),  # bay width = car width + 2 x this
        "aisle": Knob(9.0, 5.5),  # aisle width
        "occupancy": Knob(0.6, 1.0),  # probability that a neighbouring bay holds a car
        "start_heading_noise": Knob(0.05, 0.35),
        "start_distance": Knob(5.0, 12.0),  # along the aisle from the bay (upper bound)
    },
    "parallel": {
        "slot_factor": Knob(1.70, 1.25),  # slot length = this x car length
        "road": Knob(7.0, 4.0),  # from the parked row's outer edge to the far side
        "occupancy": Knob(0.6, 1.0),
        "start_heading_noise": Knob(0.03, 0.2),
        "start_distance": Knob(4.0, 10.0),
    },
    "angled": {
        "side_margin": Knob(0.80, 0.25),
        "aisle": Knob(7.5, 4.5),
        "occupancy": Knob(0.6, 1.0),
        "start_heading_noise": Knob(0.05, 0.3),
        "start_distance": Knob(6.0, 14.0),
    },
    "cluttered": {
        "obstacles": Knob(3.0, 7.0),
        "gap": Knob(5.0, 2.5),  # least gap between obstacles' bounding circles
        "pose_clearance": Knob(1.5, 0.6),  # start and goal clearance
        "min_travel": Knob(8.0, 20.0),  # least start-goal distance
    },
}
KNOBS = MappingProxyType({fam: MappingProxyType(k) for fam, k in _KNOBS.items()})


# ------------------------------------------------------------------------ public API
def sample_scenario(
    family: str,
    rng: np.random.Generator,
    difficulty: float = 0.5,
    vehicle: VehicleParams | None = None,
    check=None,
) -> Scenario:
    """A scenario of ``family`` drawn with ``rng`` (see the module docstring).

    Generated scenarios are valid by construction and checked before they are returned: by
    default with an exact footprint test (the start and goal footprints, grown by
    ``START_CLEARANCE`` and ``GOAL_CLEARANCE``, miss everything); ``check`` may replace that
    test by another exact one, ``check(scenario, vehicle) -> bool`` (the env uses its own
    world's footprint test, which it builds anyway). A draw that fails is drawn again.
    """
    if family not in FAMILIES:
        raise ValueError(f"unknown scenario family {family!r}; choose one of {FAMILIES}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    difficulty = _check_difficulty(difficulty)
    vehicle = VehicleParams() if vehicle is None else vehicle
    if not isinstance(vehicle, VehicleParams):
        raise ValueError(f"vehicle must be VehicleParams, got {type(vehicle).__name__}")
    if _compiled(family, rng):
        return _scenes.sample(family, rng, difficulty, vehicle, check)
    return _sample_numpy(family, rng, difficulty, vehicle, check)


def _sample_numpy(family: str, rng, difficulty: float, vehicle: VehicleParams, check) -> Scenario:
    """``sample_scenario`` with the numpy generators below (checked arguments)."""
    if family == "mixed":
        family = GENERATED_FAMILIES[int(rng.integers(len(GENERATED_FAMILIES)))]
    if family in PUBLIC_FAMILIES:
        cases = public_cases(family)
        return load_scenario(cases[int(rng.integers(len(cases)))])
    valid = _valid if check is None else check
    if family == "lot":
        return _lot(rng, difficulty, vehicle, valid)
    gen, checked = _GENERATORS[family]
    for _ in range(_MAX_TRIES):
        scen = gen(rng, difficulty, vehicle)
        if scen is not None and (checked or valid(scen, vehicle)):
            return scen
    raise RuntimeError(  # a bug in a generator, not a caller mistake
        f"{family}: no valid scenario in {_MAX_TRIES} draws (difficulty {difficulty})"
    )


def _lot(rng, difficulty: float, vehicle: VehicleParams, valid) -> Scenario:
    """A ``lot`` scene: up to ``20 + 80 difficulty`` parked cars, checked like the others."""
    from planners.scenes import lot_scenario

    most = max(20, round(20 + 80 * difficulty))
    for _ in range(_MAX_TRIES):
        scen = lot_scenario(rng, vehicle=vehicle, n_cars=(20, most))
        if valid(scen, vehicle):
            return scen
    raise RuntimeError(f"lot: no valid scenario in {_MAX_TRIES} draws (difficulty {difficulty})")


@functools.lru_cache(maxsize=256)
def _load_local(path: str) -> Scenario:
    return load_case(path).to_local()


def load_scenario(path: str | os.PathLike) -> Scenario:
    """A TPCAP-format case file as a scenario in its local frame (start at the origin).

    Parsed once per process (cached); the scenario keeps the file's offset in ``origin``.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"case file {str(p)!r} does not exist")
    return _load_local(str(p.resolve()))


@functools.cache
def public_cases(family: str) -> tuple[Path, ...]:
    """The case files of a shipped benchmark family ("tpcap": 20, "liom": 115)."""
    if family not in _PUBLIC_DIRS:
        raise ValueError(f"unknown benchmark family {family!r}; choose one of {PUBLIC_FAMILIES}")
    return tuple(list_cases(benchmark_dir(_PUBLIC_DIRS[family])))


def check_scenario(scenario: Scenario, vehicle: VehicleParams, margin: float = 0.0) -> None:
    """Raise ``ValueError`` if the start or goal footprint (grown by ``margin``) collides."""
    omap = obstacle_map(scenario)
    poses = np.array([scenario.start.pose, scenario.goal.pose])
    hit = omap.collides(poses, vehicle, margin)
    for name, h in zip(("start", "goal"), hit, strict=True):
        if h:
            raise ValueError(
                f"scenario {scenario.name!r}: the {name} pose "
                f"{getattr(scenario, name).pose.round(3).tolist()} collides with an obstacle "
                f"or leaves the region {scenario.region}"
            )


# ------------------------------------------------------------------------ helpers
def _check_difficulty(d) -> float:
    try:
        val = float(d)
    except (TypeError, ValueError):
        raise ValueError(f"difficulty must be a number in [0, 1], got {d!r}") from None
    if not (0.0 <= val <= 1.0):
        raise ValueError(f"difficulty must be in [0, 1], got {d!r}")
    return val


_scenes = None  # tunnelpark_gym.vector.scenes once imported (numba installed), else False


def _compiled(family: str, rng: np.random.Generator) -> bool:
    """Draw with the compiled generators (:mod:`tunnelpark_gym.vector.scenes`: numba installed,
    ``rng`` on one of numpy's bit generators)? They give the same scenes as the code below."""
    global _scenes
    if _scenes is None:
        from .vector import kernels  # here: the vector package imports this module

        if kernels.HAVE_NUMBA:
            from .vector import scenes as _scenes
        else:
            _scenes = False
    return bool(_scenes) and _scenes.compiled(family) and _scenes.supported(rng)


def _valid(scen: Scenario, vehicle: VehicleParams) -> bool:
    """Start and goal footprints, grown by their clearances, miss everything (exact test)."""
    poses = np.array([scen.start.pose, scen.goal.pose])
    return not _footprints_collide(scen, poses, vehicle, _CLEARANCES).any()


_CLEARANCES = np.array([START_CLEARANCE, GOAL_CLEARANCE])


def _footprints_collide(scen: Scenario, poses: np.ndarray, vehicle: VehicleParams, margins):
    """Exact: does the car rectangle grown by ``margins`` (a number or one per pose) at each
    pose (m, 3) of P hit an obstacle or leave the region?

    The vector env's compiled footprint test where numba is there (exact, as
    :meth:`planners.geometry.ObstacleMap.rects_collide` is, at a fraction of its cost), else
    that method.
    """
    from .vector import kernels  # here: the vector package imports this module

    margins = np.broadcast_to(np.asarray(margins, dtype=float), (len(poses),))
    if not kernels.HAVE_NUMBA:
        extents = np.array([vehicle.body_box(m) for m in margins.tolist()])
        return obstacle_map(scen).rects_collide(poses, extents)
    from .vector.ahead import scene_arrays

    edges, owner, region = scene_arrays(scen)
    hl, hw = vehicle.length / 2.0, vehicle.width / 2.0
    geom = np.array([vehicle.centre_offset, hl, hw, 0.0, 10.0, 0.0, 0.0, 1.0])
    return kernels.footprint_hits(edges, len(edges), owner, region, geom, poses, margins)


_UNIT_X = np.array([[-0.5, 0.5, 0.5, -0.5]])  # the unit box's corners, counter-clockwise
_UNIT_Y = np.array([[-0.5, -0.5, 0.5, 0.5]])


def _rects(cx, cy, heading, length, width) -> np.ndarray:
    """Corners (m, 4, 2), counter-clockwise, of m rectangles (arguments: (m,) arrays)."""
    a = _UNIT_X * length[:, None]
    b = _UNIT_Y * width[:, None]
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    out = np.empty((len(heading), 4, 2))
    np.subtract(cx[:, None] + c * a, s * b, out=out[..., 0])
    np.add(cy[:, None] + s * a, c * b, out=out[..., 1])
    return out


_KERB_EXTENT = 22.0  # m: half the length of the parallel family's street
_KERB = np.array([[[-24.0, -0.5], [24.0, -0.5], [24.0, 0.0], [-24.0, 0.0]]])
# (1, 4, 2): the kerb along the parallel family's street, 2 m beyond it at either end
_KERB.setflags(write=False)


_ORIGIN = Configuration(0.0, 0.0, 0.0)


def _frozen_rects(rows: list[np.ndarray]) -> tuple[np.ndarray, ...]:
    """The rectangles of ``rows`` (each ``(m_i, 4, 2)``), in order, as read-only arrays."""
    rects = np.concatenate(rows)
    rects.setflags(write=False)
    return tuple(rects)


def _scene(start, goal, obstacles, region, name: str) -> Scenario:
    """A generated scenario: valid by construction, so built without re-validation."""
    region = (float(region[0]), float(region[1]), float(region[2]), float(region[3]))
    return Scenario._trusted(start, goal, obstacles, region, name)


def _p_from_centre(cx: float, cy: float, heading: float, veh: VehicleParams) -> Configuration:
    """The configuration of P for a body centred at (cx, cy) with ``heading``."""
    off = veh.centre_offset
    return Configuration(cx - off * math.cos(heading), cy - off * math.sin(heading), heading)


def _aisle_start(
    rng: np.random.Generator,
    x_range: tuple[float, float],
    y_centre: float,
    y_noise: float,
    heading: float,
    heading_noise: float,
    veh: VehicleParams,
) -> Configuration:
    """A standing start in a lane: body centre at x in ``x_range``, near ``y_centre``."""
    cx = float(rng.uniform(*x_range))
    cy = y_centre + float(rng.uniform(-y_noise, y_noise))
    h = heading + float(rng.uniform(-heading_noise, heading_noise))
    return _p_from_centre(cx, cy, h, veh)


def _row_along(
    rng: np.random.Generator,
    start: float,
    direction: float,
    extent: float,
    occupancy: float,
    kerb_y: float,
    max_width: float,
    first_always: bool,
) -> np.ndarray:
    """Cars parked one behind the other along x, from ``start`` outwards in ``direction``
    (+1 or -1) while they begin before ``extent``; sides from ``kerb_y`` (+ up to 0.1 m).
    Corners ``(m, 4, 2)``."""
    n = math.ceil(max(0.0, extent - start) / 4.8) + 1  # 4.8 m: the shortest car plus gap
    length = rng.uniform(4.2, 4.9, n)
    width = np.minimum(rng.uniform(1.75, 1.95, n), max_width)
    gaps = rng.uniform(0.6, 1.4, n)
    edges = start + np.concatenate([[0.0], np.cumsum(length + gaps)[:-1]])
    present = (rng.random(n) < occupancy) & (edges < extent)
    if first_always:
        present[0] = True
    cx = direction * (edges + length / 2.0)
    cy = kerb_y + width / 2.0 + rng.uniform(0.0, 0.1, n)
    heading = rng.uniform(-0.02, 0.02, n)
    return _rects(cx, cy, heading, length, width)[present]


# ------------------------------------------------------------------------ perpendicular
def _row_of_bays(
    rng: np.random.Generator,
    n_side: int,
    bay_width: float,
    depth: float,
    mouth_y: float,
    inward: float,
    occupancy: float,
    skip_centre: bool,
    lateral_room: float,
) -> np.ndarray:
    """Parked cars in perpendicular bays centred at x = i * bay_width, i = -n_side..n_side.

    Bays open at ``mouth_y`` and extend ``depth`` in direction ``inward`` (+1 or -1 in y). A
    car may sit up to ``lateral_room`` off its bay's centre line. Corners ``(m, 4, 2)``.
    """
    n = 2 * n_side + 1
    idx = np.arange(-n_side, n_side + 1)
    present = rng.random(n) <= occupancy
    if skip_centre:
        present[n_side] = False
    length = rng.uniform(4.2, 4.9, n)
    width = np.minimum(rng.uniform(1.75, 1.95, n), bay_width - 0.3)
    room = np.minimum(np.maximum((bay_width - width) / 2.0 - 0.05, 0.0), lateral_room)
    cx = idx * bay_width + rng.uniform(-1.0, 1.0, n) * room
    slack = np.maximum(0.2, depth - length - 0.15)
    gap = 0.15 + rng.random(n) * (slack - 0.15)
    cy = mouth_y + inward * (depth - gap - length / 2.0)
    heading = math.pi / 2.0 + rng.uniform(-0.03, 0.03, n)
    return _rects(cx, cy, heading, length, width)[present]


def _perpendicular(rng: np.random.Generator, d: float, veh: VehicleParams) -> Scenario | None:
    k = KNOBS["perpendicular"]
    margin = k["side_margin"].at(d) * float(rng.uniform(0.9, 1.1))
    bay = veh.width + 2.0 * margin
    depth = max(5.3, veh.length + 0.6)
    aisle = k["aisle"].at(d) * float(rng.uniform(0.95, 1.05))
    occ = k["occupancy"].at(d)
    n_side = int(rng.integers(4, 7))
    # neighbours stay clear of the target bay: at most a third of the margin of lateral slop
    rows = [_row_of_bays(rng, n_side, bay, depth, 0.0, -1.0, occ, True, margin / 3.0)]
    far_row = rng.random() < 0.5 + 0.4 * d
    top = aisle
    if far_row:
        offset = float(rng.uniform(-bay / 2, bay / 2))
        far = _row_of_bays(rng, n_side, bay, depth, aisle, 1.0, occ, False, margin / 2)
        rows.append(far + np.array([offset, 0.0]))
        top = aisle + depth
    x_half = (n_side + 0.5) * bay + 1.0
    region = (-x_half, -depth - 0.3, x_half, top + 0.3)
    reverse = rng.random() < 0.5
    heading = math.pi / 2.0 if reverse else -math.pi / 2.0
    goal = _p_from_centre(0.0, -depth / 2.0, heading, veh)
    # start: standing in the aisle, heading along it, a few metres to one side of the bay
    direction = 1.0 if rng.random() < 0.5 else -1.0
    dist_hi = k["start_distance"].at(d)
    lo, hi = 2.0, max(2.5, dist_hi)
    side = -direction  # approach: come from the side opposite to the heading
    x_range = (side * hi, side * lo) if side < 0 else (side * lo, side * hi)
    x_range = (max(x_range[0], -x_half + veh.length), min(x_range[1], x_half - veh.length))
    if x_range[0] >= x_range[1]:
        return None
    y_noise = max(0.0, aisle / 2.0 - veh.width / 2.0 - START_CLEARANCE - 0.6)
    start = _aisle_start(
        rng,
        x_range,
        aisle / 2.0,
        min(0.4, y_noise),
        0.0 if direction > 0 else math.pi,
        k["start_heading_noise"].at(d),
        veh,
    )
    name = f"perpendicular:{'reverse' if reverse else 'forward'}:bay={bay:.2f}m:aisle={aisle:.2f}m"
    return _scene(start, goal, _frozen_rects(rows), region, name)


# ------------------------------------------------------------------------ parallel
def _parallel(rng: np.random.Generator, d: float, veh: VehicleParams) -> Scenario | None:
    k = KNOBS["parallel"]
    slot = k["slot_factor"].at(d) * veh.length * float(rng.uniform(0.97, 1.03))
    kerb_gap = 0.25  # parked cars stand this far from the kerb
    lane_w = 2.2  # the parked lane, from the kerb
    road = k["road"].at(d) * float(rng.uniform(0.95, 1.05))
    occ = k["occupancy"].at(d)
    # the slot spans x in [-slot/2, slot/2]; the cars bounding it are always there
    extent = _KERB_EXTENT
    rows = [
        _row_along(rng, slot / 2.0, 1.0, extent, occ, kerb_gap, lane_w - kerb_gap, True),
        _row_along(rng, slot / 2.0, -1.0, extent, occ, kerb_gap, lane_w - kerb_gap, True),
        _KERB,
    ]
    far = lane_w + road
    top = far
    if rng.random() < 0.5 + 0.4 * d:  # across the road: more parked cars
        x = -extent + float(rng.uniform(0.0, 2.0))
        rows.append(_row_along(rng, x, 1.0, extent, occ, far + 0.25, 2.0, False))
        top = far + lane_w
    region = (-extent, -0.5, extent, top + 0.3)
    goal = _p_from_centre(0.0, kerb_gap + veh.width / 2.0 + 0.05, 0.0, veh)
    # start in the driving lane, usually alongside or ahead of the slot (as a driver stops)
    lane_y = lane_w + min(road / 2.0, veh.width / 2.0 + 0.9)
    ahead = rng.random() < 0.8
    dist = k["start_distance"].at(d)
    x_range = (slot / 2.0, slot / 2.0 + dist) if ahead else (-slot / 2.0 - dist, -slot / 2.0 - 1.0)
    y_noise = max(0.0, min(0.3, road / 2.0 - veh.width / 2.0 - START_CLEARANCE - 0.3))
    start = _aisle_start(rng, x_range, lane_y, y_noise, 0.0, k["start_heading_noise"].at(d), veh)
    name = f"parallel:slot={slot:.2f}m:road={road:.2f}m"
    return _scene(start, goal, _frozen_rects(rows), region, name)


# ------------------------------------------------------------------------ angled
def _angled(rng: np.random.Generator, d: float, veh: VehicleParams) -> Scenario | None:
    k = KNOBS["angled"]
    alpha = float(rng.uniform(math.radians(45.0), math.radians(60.0)))  # bay to aisle angle
    margin = k["side_margin"].at(d) * float(rng.uniform(0.9, 1.1))
    bay = veh.width + 2.0 * margin  # across the bay axis
    pitch = bay / math.sin(alpha)  # along the aisle
    # a bay is a parallelogram: its corner on the aisle line is set back by (bay/2) cot(alpha)
    # from the mouth point along the bay axis, so that no parked car pokes into the aisle
    setback = (bay / 2.0) / math.tan(alpha)
    depth = setback + max(5.3, veh.length + 0.6)  # along the bay axis from the mouth point
    aisle = k["aisle"].at(d) * float(rng.uniform(0.95, 1.05))
    occ = k["occupancy"].at(d)
    n_side = int(rng.integers(4, 7))
    into = -alpha  # heading of a car driven forwards into a bay (aisle traffic runs +x)
    ux, uy = math.cos(into), math.sin(into)
    n = 2 * n_side + 1
    idx = np.arange(-n_side, n_side + 1)
    present = (rng.random(n) <= occ) & (idx != 0)
    length = rng.uniform(4.2, 4.9, n)
    width = np.minimum(rng.uniform(1.75, 1.95, n), bay - 0.3)
    room = np.minimum(np.maximum((bay - width) / 2.0 - 0.05, 0.0), margin / 3.0)
    lat = rng.uniform(-1.0, 1.0, n) * room
    slack = np.maximum(0.2, depth - setback - length - 0.15)  # along the axis
    along = setback + 0.15 + rng.random(n) * (slack - 0.15) + length / 2.0
    cx = idx * pitch + along * ux - lat * uy
    cy = along * uy + lat * ux
    heading = into + rng.uniform(-0.03, 0.03, n)
    rows = [_rects(cx, cy, heading, length, width)[present]]
    bottom = depth * uy - (bay / 2.0) * math.cos(alpha) - 0.3
    top = aisle
    if rng.random() < 0.5 + 0.4 * d:
        # across the aisle: cars parked along it, bodies in a 2.2 m strip
        start = -n_side * pitch
        rows.append(
            _row_along(rng, start, 1.0, n_side * pitch + depth, occ, aisle + 0.2, 2.0, False)
        )
        top = aisle + 2.2
    x_lo = -(n_side + 0.5) * pitch - 1.0
    x_hi = (n_side + 0.5) * pitch + depth * ux + 1.0
    region = (x_lo, bottom, x_hi, top + 0.3)
    centre = setback + (depth - setback) / 2.0
    goal = _p_from_centre(centre * ux, centre * uy, into, veh)
    dist = k["start_distance"].at(d)
    x_range = (max(-dist, x_lo + veh.length), max(-4.0, x_lo + veh.length + 0.5))
    if x_range[0] >= x_range[1]:
        return None
    y_noise = max(0.0, min(0.4, aisle / 2.0 - veh.width / 2.0 - START_CLEARANCE - 0.5))
    start = _aisle_start(
        rng, x_range, aisle / 2.0, y_noise, 0.0, k["start_heading_noise"].at(d), veh
    )
    name = f"angled:alpha={math.degrees(alpha):.0f}deg:bay={bay:.2f}m:aisle={aisle:.2f}m"
    return _scene(start, goal, _frozen_rects(rows), region, name)


# ------------------------------------------------------------------------ cluttered
def _convex_polygon(rng: np.random.Generator, cx: float, cy: float, radius: float) -> np.ndarray:
    """A random convex polygon (3-6 vertices) inscribed in the circle of ``radius``."""
    n = int(rng.integers(3, 7))
    while True:
        ang = np.sort(rng.uniform(0.0, 2.0 * math.pi, n))
        a = ang.tolist()
        widest = max(
            a[0] + 2.0 * math.pi - a[-1], *(q - p for p, q in zip(a[:-1], a[1:], strict=True))
        )
        if widest < math.pi * 0.95:  # keeps the centre inside: a fat polygon
            break
    r = radius * rng.uniform(0.75, 1.0, n)
    poly = np.empty((n, 2))
    poly[:, 0] = cx + r * np.cos(ang)
    poly[:, 1] = cy + r * np.sin(ang)
    poly.setflags(write=False)
    return poly


def _cluttered(rng: np.random.Generator, d: float, veh: VehicleParams) -> Scenario | None:
    k = KNOBS["cluttered"]
    half = 20.0
    n_obs = int(round(k["obstacles"].at(d)))
    gap = k["gap"].at(d)
    # greedy placement of bounding circles, at least ``gap`` apart and from the region's edge
    # (candidates are taken in order: each one clear of every circle taken before it)
    circles: list[tuple[float, float, float]] = []
    for _ in range(4):
        radii = rng.uniform(3.0, 5.5, 64)  # extents of 5-10 m, as in the LIOM set
        centres = rng.uniform(-1.0, 1.0, (64, 2)) * (half - radii - gap)[:, None]
        cx, cy = centres[:, 0], centres[:, 1]
        if circles:
            x, y, rr = (np.array(v)[:, None] for v in zip(*circles, strict=True))
            free = ~np.any((cx - x) ** 2 + (cy - y) ** 2 < (radii + rr + gap) ** 2, axis=0)
        else:
            free = np.ones(64, dtype=bool)
        idx = np.flatnonzero(free)
        if len(idx) == 0:
            continue
        # among the candidates still free, in order: clash[a, b] = b is too near a
        fx, fy, fr = cx[idx], cy[idx], radii[idx]
        clash = (fx - fx[:, None]) ** 2 + (fy - fy[:, None]) ** 2 < (fr + fr[:, None] + gap) ** 2
        left = np.ones(len(idx), dtype=bool)
        while len(circles) < n_obs and left.any():
            a = int(np.argmax(left))
            circles.append((float(fx[a]), float(fy[a]), float(fr[a])))
            left[: a + 1] = False
            left &= ~clash[a]
        if len(circles) == n_obs:
            break
    else:
        return None
    obstacles = tuple(_convex_polygon(rng, cx, cy, r) for cx, cy, r in circles)
    region = (-half, -half, half, half)
    scen0 = _scene(_ORIGIN, _ORIGIN, obstacles, region, "scenario")
    clearance = max(k["pose_clearance"].at(d), START_CLEARANCE, GOAL_CLEARANCE)
    lim = half - veh.half_diagonal - clearance
    cand = np.column_stack([rng.uniform(-lim, lim, (24, 2)), rng.uniform(-math.pi, math.pi, 24)])
    ok = np.flatnonzero(~_footprints_collide(scen0, cand, veh, clearance))
    if len(ok) < 2:
        return None
    start = cand[ok[0]]
    far = ok[np.hypot(*(cand[ok, :2] - start[:2]).T) >= k["min_travel"].at(d)]
    if len(far) == 0:
        return None
    goal = cand[far[0]]
    name = f"cluttered:obstacles={n_obs}"
    return _scene(Configuration(*start), Configuration(*goal), obstacles, region, name)


# family -> (generator, whether the generator already ran the exact clearance check)
_GENERATORS = {
    "perpendicular": (_perpendicular, False),
    "parallel": (_parallel, False),
    "angled": (_angled, False),
    "cluttered": (_cluttered, True),  # start and goal drawn from poses checked with clearance
}
