"""Types that cross module boundaries: configurations, scenarios, trajectories, tunnels, results.

Frozen dataclasses over read-only numpy arrays, SI units, radians. Each validates itself in
``__post_init__`` and raises ``ValueError`` naming the field and the bad value. Solver outcomes
are data (a :class:`PlanResult`), caller mistakes are exceptions.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

__all__ = [
    "Configuration",
    "Scenario",
    "Trajectory",
    "Tunnel",
    "PlanStatus",
    "PlanResult",
    "STATE_NAMES",
    "CONTROL_NAMES",
    "wrap_angle",
]

STATE_NAMES = ("x", "y", "theta", "v", "phi")
CONTROL_NAMES = ("a", "omega")


def wrap_angle(a):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def _frozen_array(value, name: str, shape_tail: tuple[int, ...] | None = None, ndim=None):
    arr = np.array(value, dtype=float, copy=True)
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {arr.shape}")
    if shape_tail is not None and arr.shape[-len(shape_tail) :] != shape_tail:
        raise ValueError(f"{name} must have trailing shape {shape_tail}, got {arr.shape}")
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(
            f"{name} has a non-finite value at index {tuple(bad)}: {arr[tuple(bad)]!r}"
        )
    arr.setflags(write=False)
    return arr


# ---------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class Configuration:
    """One end of the boundary conditions (3): pose of P plus v, phi, a, omega."""

    x: float
    y: float
    theta: float
    v: float = 0.0
    phi: float = 0.0
    a: float = 0.0
    omega: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x", "y", "theta", "v", "phi", "a", "omega"):
            val = getattr(self, name)
            try:
                fval = float(val)
            except (TypeError, ValueError):
                raise ValueError(f"Configuration.{name} must be a number, got {val!r}") from None
            if not math.isfinite(fval):
                raise ValueError(f"Configuration.{name} must be finite, got {val!r}")
            object.__setattr__(self, name, fval)

    @property
    def pose(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta])

    @property
    def state(self) -> np.ndarray:
        """[x, y, theta, v, phi]."""
        return np.array([self.x, self.y, self.theta, self.v, self.phi])

    @property
    def control(self) -> np.ndarray:
        """[a, omega]."""
        return np.array([self.a, self.omega])

    def shifted(self, dx: float, dy: float) -> Configuration:
        return replace(self, x=self.x + dx, y=self.y + dy)


# --------------------------------------------------------------------------------- scenario
@dataclass(frozen=True, eq=False)
class Scenario:
    """A parking task: start and goal configurations, obstacle polygons, planning region.

    ``obstacles`` is a tuple of ``(k_i, 2)`` vertex arrays (not closed, may be non-convex).
    ``region`` is the axis-aligned planning box ``(x_min, y_min, x_max, y_max)``; its edge
    counts as an obstacle. ``origin`` is the offset of this scenario's frame in the frame of
    the file it came from (non-zero after :meth:`to_local`): file coordinates are
    ``local + origin``.
    """

    start: Configuration
    goal: Configuration
    obstacles: tuple[np.ndarray, ...]
    region: tuple[float, float, float, float]
    name: str = "scenario"
    origin: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if not isinstance(self.start, Configuration):
            raise ValueError(
                f"Scenario.start must be a Configuration, got {type(self.start).__name__}"
            )
        if not isinstance(self.goal, Configuration):
            raise ValueError(
                f"Scenario.goal must be a Configuration, got {type(self.goal).__name__}"
            )
        obs = []
        for i, poly in enumerate(self.obstacles):
            arr = _frozen_array(poly, f"Scenario.obstacles[{i}]", ndim=2)
            if arr.shape[1] != 2:
                raise ValueError(
                    f"Scenario.obstacles[{i}] must be (k, 2) vertices, got {arr.shape}"
                )
            if arr.shape[0] < 3:
                raise ValueError(
                    f"Scenario.obstacles[{i}] needs at least 3 vertices, got {arr.shape[0]}"
                )
            cross = _self_crossing(arr)
            if cross is not None:
                raise ValueError(
                    f"Scenario.obstacles[{i}] is self-intersecting: its edges {cross[0]} and "
                    f"{cross[1]} cross (give its vertices in boundary order, or split it)"
                )
            if abs(_signed_area(arr)) < 1e-12:
                raise ValueError(f"Scenario.obstacles[{i}] has zero area")
            obs.append(arr)
        object.__setattr__(self, "obstacles", tuple(obs))
        region = tuple(float(v) for v in self.region)
        if len(region) != 4 or not all(math.isfinite(v) for v in region):
            raise ValueError(f"Scenario.region must be 4 finite numbers, got {self.region!r}")
        if not (region[0] < region[2] and region[1] < region[3]):
            raise ValueError(
                f"Scenario.region must satisfy x_min < x_max, y_min < y_max, got {region}"
            )
        object.__setattr__(self, "region", region)
        origin = tuple(float(v) for v in self.origin)
        if len(origin) != 2 or not all(math.isfinite(v) for v in origin):
            raise ValueError(f"Scenario.origin must be 2 finite numbers, got {self.origin!r}")
        object.__setattr__(self, "origin", origin)
        if not isinstance(self.name, str):
            raise ValueError(f"Scenario.name must be a string, got {self.name!r}")

    @classmethod
    def _trusted(
        cls,
        start: Configuration,
        goal: Configuration,
        obstacles: tuple[np.ndarray, ...],
        region: tuple[float, float, float, float],
        name: str = "scenario",
        origin: tuple[float, float] = (0.0, 0.0),
    ) -> Scenario:
        """A scenario from a generator's own output, without validating it again.

        For project code whose output is valid by construction (``tunnelpark_gym.scenarios``):
        ``obstacles`` a tuple of read-only float ``(k, 2)`` arrays, ``k >= 3``, simple and of
        non-zero area; ``region`` 4 finite floats with ``x_min < x_max``, ``y_min < y_max``;
        ``origin`` 2 finite floats. Anything else goes through the public constructor.
        """
        self = object.__new__(cls)
        for key, value in (
            ("start", start),
            ("goal", goal),
            ("obstacles", obstacles),
            ("region", region),
            ("name", name),
            ("origin", origin),
        ):
            object.__setattr__(self, key, value)
        return self

    @classmethod
    def create(
        cls,
        start: Configuration | Sequence[float],
        goal: Configuration | Sequence[float],
        obstacles: Sequence[Any],
        region: Sequence[float] | None = None,
        name: str = "scenario",
        region_margin: float = 5.0,
        vehicle=None,
    ) -> Scenario:
        """Build a scenario, inferring the region when none is given.

        The inferred region is the bounding box of every obstacle vertex and of the start and
        goal car footprints, grown by ``region_margin`` metres.
        """
        start = start if isinstance(start, Configuration) else Configuration(*start)
        goal = goal if isinstance(goal, Configuration) else Configuration(*goal)
        if region is None:
            region = infer_region(start, goal, obstacles, region_margin, vehicle)
        return cls(start, goal, tuple(obstacles), tuple(region), name)

    # ------------------------------------------------------------------ frames
    def shifted(self, dx: float, dy: float) -> Scenario:
        """The same scenario translated by (dx, dy); ``origin`` moves the other way."""
        return Scenario(
            self.start.shifted(dx, dy),
            self.goal.shifted(dx, dy),
            tuple(p + np.array([dx, dy]) for p in self.obstacles),
            (self.region[0] + dx, self.region[1] + dy, self.region[2] + dx, self.region[3] + dy),
            self.name,
            (self.origin[0] - dx, self.origin[1] - dy),
        )

    def to_local(self) -> Scenario:
        """Shift so that the start lies at the origin (the file frame is kept in ``origin``)."""
        return self.shifted(-self.start.x, -self.start.y)

    def to_file_frame(self) -> Scenario:
        return self.shifted(self.origin[0], self.origin[1])

    @property
    def size(self) -> tuple[float, float]:
        return (self.region[2] - self.region[0], self.region[3] - self.region[1])

    def __repr__(self) -> str:
        return (
            f"Scenario(name={self.name!r}, obstacles={len(self.obstacles)}, region={self.region}, "
            f"start={self.start.pose.round(3).tolist()}, goal={self.goal.pose.round(3).tolist()})"
        )


def _signed_area(poly: np.ndarray) -> float:
    """Shoelace area, relative to the first vertex (no cancellation far from the origin)."""
    if len(poly) <= 32:  # plain floats beat numpy's per-call overhead on small polygons
        pts = poly.tolist()
        x0, y0 = pts[0]
        s = px = py = 0.0
        for x, y in pts[1:]:
            x -= x0
            y -= y0
            s += px * y - py * x
            px, py = x, y
        return 0.5 * s
    rel = poly - poly[0]
    x, y = rel[:, 0], rel[:, 1]
    # consecutive vertices; the closing edge ends at the first vertex, (0, 0) here
    return 0.5 * float(x[:-1] @ y[1:] - y[:-1] @ x[1:])


def _self_crossing(poly: np.ndarray) -> tuple[int, int] | None:
    """The first pair of non-adjacent edges of a polygon that properly cross, else None.

    Edge ``i`` runs from vertex ``i`` to vertex ``i + 1`` (the last one closes the polygon).
    Coordinates are taken relative to the first vertex, so a polygon far from the origin is
    judged as precisely as one near it; edges that only touch do not count.
    """
    k = len(poly)
    if k < 4:
        return None
    rel = np.asarray(poly, dtype=float) - poly[0]
    scale = float(np.abs(rel).max()) or 1.0
    eps = 1e-12 * scale * scale
    if k <= 16:  # plain floats beat numpy's per-call overhead on small polygons
        pts = rel.tolist()
        for i in range(k - 2):
            ax, ay = pts[i]
            bx, by = pts[i + 1]
            for j in range(i + 2, k if i > 0 else k - 1):
                cx, cy = pts[j]
                dx, dy = pts[(j + 1) % k]
                d1 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
                d2 = (bx - ax) * (dy - ay) - (by - ay) * (dx - ax)
                if not ((d1 > eps and d2 < -eps) or (d1 < -eps and d2 > eps)):
                    continue
                d3 = (dx - cx) * (ay - cy) - (dy - cy) * (ax - cx)
                d4 = (dx - cx) * (by - cy) - (dy - cy) * (bx - cx)
                if (d3 > eps and d4 < -eps) or (d3 < -eps and d4 > eps):
                    return i, j
        return None
    a = rel
    b = np.roll(rel, -1, axis=0)
    i, j = np.triu_indices(k, 2)
    keep = ~((i == 0) & (j == k - 1))  # the first and last edges share vertex 0
    i, j = i[keep], j[keep]

    def orient(p, q, r):
        return (q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0])

    d1 = orient(a[i], b[i], a[j])
    d2 = orient(a[i], b[i], b[j])
    d3 = orient(a[j], b[j], a[i])
    d4 = orient(a[j], b[j], b[i])
    hit = (((d1 > eps) & (d2 < -eps)) | ((d1 < -eps) & (d2 > eps))) & (
        ((d3 > eps) & (d4 < -eps)) | ((d3 < -eps) & (d4 > eps))
    )
    if not hit.any():
        return None
    n = int(np.argmax(hit))
    return int(i[n]), int(j[n])


def infer_region(start, goal, obstacles, margin: float = 5.0, vehicle=None):
    """Bounding box of obstacle vertices and the start/goal footprints, grown by ``margin``."""
    from .vehicle import VehicleParams

    vehicle = vehicle or VehicleParams()
    r = vehicle.half_diagonal + abs(vehicle.centre_offset)
    pts = [np.array([[start.x - r, start.y - r], [start.x + r, start.y + r]])]
    pts.append(np.array([[goal.x - r, goal.y - r], [goal.x + r, goal.y + r]]))
    pts.extend(np.asarray(p, dtype=float).reshape(-1, 2) for p in obstacles)
    allp = np.concatenate(pts)
    lo = allp.min(axis=0) - margin
    hi = allp.max(axis=0) + margin
    return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


# ------------------------------------------------------------------------------- trajectory
@dataclass(frozen=True, eq=False)
class Trajectory:
    """The paper's 7 profiles on a time grid.

    ``t``: ``(N+1,)`` strictly increasing from 0; ``states``: ``(N+1, 5)`` as
    [x, y, theta, v, phi]; ``controls``: ``(N+1, 2)`` as [a, omega]. ``controls[k]`` acts over
    ``[t_k, t_{k+1})`` (explicit first-order Runge-Kutta); ``controls[N]`` is the terminal value
    of (a, omega) that eq. (3) constrains.
    """

    t: np.ndarray
    states: np.ndarray
    controls: np.ndarray

    def __post_init__(self) -> None:
        t = _frozen_array(self.t, "Trajectory.t", ndim=1)
        states = _frozen_array(self.states, "Trajectory.states", shape_tail=(5,), ndim=2)
        controls = _frozen_array(self.controls, "Trajectory.controls", shape_tail=(2,), ndim=2)
        if t.shape[0] < 2:
            raise ValueError(f"Trajectory.t needs at least 2 samples, got {t.shape[0]}")
        if states.shape[0] != t.shape[0] or controls.shape[0] != t.shape[0]:
            raise ValueError(
                f"Trajectory lengths differ: t {t.shape[0]}, states {states.shape[0]}, "
                f"controls {controls.shape[0]}"
            )
        if np.any(np.diff(t) <= 0):
            k = int(np.argmax(np.diff(t) <= 0))
            raise ValueError(
                f"Trajectory.t must increase strictly; t[{k}]={t[k]}, t[{k + 1}]={t[k + 1]}"
            )
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "controls", controls)

    # ---------------------------------------------------------------- accessors
    def __len__(self) -> int:
        return self.t.shape[0]

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def x(self) -> np.ndarray:
        return self.states[:, 0]

    @property
    def y(self) -> np.ndarray:
        return self.states[:, 1]

    @property
    def theta(self) -> np.ndarray:
        return self.states[:, 2]

    @property
    def v(self) -> np.ndarray:
        return self.states[:, 3]

    @property
    def phi(self) -> np.ndarray:
        return self.states[:, 4]

    @property
    def a(self) -> np.ndarray:
        return self.controls[:, 0]

    @property
    def omega(self) -> np.ndarray:
        return self.controls[:, 1]

    @property
    def poses(self) -> np.ndarray:
        return self.states[:, :3]

    @property
    def path_length(self) -> float:
        return float(np.sum(np.hypot(np.diff(self.x), np.diff(self.y))))

    def gear_changes(self, v_eps: float = 1e-3) -> int:
        """Number of sign changes of v, ignoring samples with |v| <= v_eps."""
        s = np.sign(self.v[np.abs(self.v) > v_eps])
        return int(np.count_nonzero(s[1:] != s[:-1]))

    # ---------------------------------------------------------------- sampling
    def sample(self, times) -> tuple[np.ndarray, np.ndarray]:
        """States (interpolated linearly; theta unwrapped) and controls (held) at ``times``."""
        times = np.clip(np.asarray(times, dtype=float), self.t[0], self.t[-1])
        th = np.unwrap(self.theta)
        cols = [np.interp(times, self.t, c) for c in (self.x, self.y, th, self.v, self.phi)]
        states = np.stack(cols, axis=-1)
        idx = np.clip(np.searchsorted(self.t, times, side="right") - 1, 0, len(self.t) - 1)
        return states, self.controls[idx]

    def resampled(self, n_intervals: int) -> Trajectory:
        """Evenly spaced in time with ``n_intervals`` intervals (controls interpolated)."""
        t = np.linspace(self.t[0], self.t[-1], n_intervals + 1)
        states, _ = self.sample(t)
        controls = np.stack([np.interp(t, self.t, c) for c in self.controls.T], axis=-1)
        return Trajectory(t, states, controls)

    def densified_poses(
        self, max_step: float = 0.02, reach: float = 4.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Times and poses (linear interpolation) with at most ``max_step`` of travel apart.

        Travel counts the motion of every point of the body: between two samples no body point
        moves further than ``max_step`` (translation of P plus the heading change times
        ``reach``, the distance from P to the farthest body point).
        """
        th = np.unwrap(self.theta)
        seg = np.hypot(np.diff(self.x), np.diff(self.y)) + np.abs(np.diff(th)) * reach
        n_sub = np.maximum(1, np.ceil(seg / max_step).astype(int))
        # n_sub[k] samples evenly over [t_k, t_k+1) for every interval k, then t_N (vectorised)
        k = np.repeat(np.arange(len(n_sub)), n_sub)
        first = np.concatenate([[0], np.cumsum(n_sub)[:-1]])
        frac = (np.arange(k.size) - first[k]) / n_sub[k]
        dt = np.diff(self.t)
        times = np.append(self.t[k] + frac * dt[k], self.t[-1])
        poses = np.stack(
            [
                np.interp(times, self.t, self.x),
                np.interp(times, self.t, self.y),
                np.interp(times, self.t, th),
            ],
            axis=-1,
        )
        return times, poses

    # ---------------------------------------------------------------- frames
    def shifted(self, dx: float, dy: float) -> Trajectory:
        s = self.states.copy()
        s[:, 0] += dx
        s[:, 1] += dy
        return Trajectory(self.t, s, self.controls)

    def __repr__(self) -> str:
        return f"Trajectory(N={len(self.t) - 1}, tf={self.duration:.4f}, length={self.path_length:.3f})"


# ----------------------------------------------------------------------------------- tunnel
@dataclass(frozen=True, eq=False)
class Tunnel:
    """Representative boxes for one constrained point (a disc centre or a body corner).

    ``vertices``: ``(N_R+1, 4, 2)`` corners of each oriented box, counter-clockwise. The
    half-plane form of eq. (8) is ``A[k] @ p <= b[k]`` with ``A``: ``(N_R+1, 4, 2)`` and ``b``:
    ``(N_R+1, 4)``; ``A`` rows are outward unit normals of the edges.
    ``label`` names the point ("disc 0", "corner FL", ...); ``offset`` is its position in the
    vehicle frame (P at the origin, x along the heading).
    """

    vertices: np.ndarray
    label: str = ""
    offset: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        v = _frozen_array(self.vertices, "Tunnel.vertices", shape_tail=(4, 2), ndim=3)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "offset", tuple(float(c) for c in self.offset))

    @property
    def n_boxes(self) -> int:
        return self.vertices.shape[0]

    @property
    def centres(self) -> np.ndarray:
        return self.vertices.mean(axis=1)

    def halfplanes(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, b) with ``A[k] @ p <= b[k]`` exactly when p lies in box k (eq. 8).

        Each edge P_i P_{i+1} gives the line a x + b y + c = 0 with a = y2 - y1, b = x1 - x2,
        c = x2 y1 - x1 y2; the sign is chosen so that the box centre satisfies it, as the paper
        prescribes, and rows are normalised so that the slack reads in metres.
        """
        p1 = self.vertices
        p2 = np.roll(self.vertices, -1, axis=1)
        a = p2[..., 1] - p1[..., 1]
        bcoef = p1[..., 0] - p2[..., 0]
        c = p2[..., 0] * p1[..., 1] - p1[..., 0] * p2[..., 1]
        g = self.centres
        side = a * g[:, None, 0] + bcoef * g[:, None, 1] + c  # sign at the centre
        sgn = np.where(side > 0, -1.0, 1.0)  # want sgn*(a x + b y + c) <= 0
        norm = np.hypot(a, bcoef)
        norm = np.where(norm > 0, norm, 1.0)
        A = np.stack([sgn * a, sgn * bcoef], axis=-1) / norm[..., None]
        b = -sgn * c / norm
        return A, b

    def contains(self, points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Whether ``points[k]`` lies in box k, for ``points`` of shape (N_R+1, 2)."""
        A, b = self.halfplanes()
        return np.all(np.einsum("kij,kj->ki", A, points) <= b + tol, axis=1)


# ----------------------------------------------------------------------------------- result
class PlanStatus(enum.Enum):
    OK = "ok"
    START_IN_COLLISION = "start_in_collision"
    GOAL_IN_COLLISION = "goal_in_collision"
    NO_COARSE_PATH = "no_coarse_path"
    TUNNEL_FAILED = "tunnel_failed"
    OCP_FAILED = "ocp_failed"
    UNSAFE_AFTER_VERIFY = "unsafe_after_verify"
    TIMEOUT = "timeout"
    # new members go last: tunnelpark_gym encodes a status by its position
    CLEARANCE_UNMET = "clearance_unmet"


class Outcome:
    """``success`` and ``tf`` of any result with a ``status`` and an optional ``trajectory``
    (:class:`PlanResult`, the tunnel stage's outcome, an OCP solution): written once here."""

    status: PlanStatus
    trajectory: Trajectory | None

    @property
    def success(self) -> bool:
        return self.status is PlanStatus.OK

    @property
    def tf(self) -> float | None:
        return None if self.trajectory is None else self.trajectory.duration


@dataclass(frozen=True, eq=False)
class PlanResult(Outcome):
    """Outcome of one planning call.

    ``times`` maps stage names ("coarse", "time_course", "tunnel", "ocp", "verify", "total") to
    wall seconds. ``failed_stage`` is None on success. ``trajectory`` is the verified optimised
    trajectory (or, with ``stage="coarse"``, the verified coarse trajectory Traj_P).
    ``info`` carries stage details (iterations, tunnel form, number of discs, min clearance...).
    CLEARANCE_UNMET: the plan could not keep the clearance asked for
    (``PlannerConfig.clearance``); no trajectory is returned with a smaller margin.
    """

    status: PlanStatus
    trajectory: Trajectory | None = None
    coarse: Trajectory | None = None
    tunnels: tuple[Tunnel, ...] = ()
    failed_stage: str | None = None
    message: str = ""
    times: Mapping[str, float] = field(default_factory=dict)
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.status, PlanStatus):
            raise ValueError(f"PlanResult.status must be a PlanStatus, got {self.status!r}")
        if self.status is PlanStatus.OK and self.trajectory is None:
            raise ValueError("PlanResult with status OK must carry a trajectory")
        if self.status is not PlanStatus.OK and self.failed_stage is None:
            raise ValueError(f"PlanResult with status {self.status.name} must name failed_stage")

    @property
    def min_clearance(self) -> float | None:
        """Exact least distance (m) from the car rectangle to any obstacle or the region edge
        over the returned trajectory, between its nodes too (samples <= ``verify_step`` of
        travel apart); None when the result carries no trajectory."""
        v = self.info.get("min_clearance")
        if v is None or self.trajectory is None:
            return None
        return float(v)
