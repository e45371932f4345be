"""The planning frame: where :func:`planners.pipeline.plan` puts a scenario before planning it.

The planning frame has the start at the origin (TPCAP cases 13-15 lie about 1e9 m out, where a
float64 keeps only ~1e-7 m) and, for a scenario whose region is the one a case file gets (the
bounding box inferred by :func:`planners.datatypes.infer_region`), its x axis along the goal's
heading: the search grid, its heading cells and every box of the later stages are then laid
out the same way whatever the world frame, so planning time and outcome do not depend on the
rotation, the shift or the unwrapping of the headings a user's map happens to use. A scenario
with a region of its own (an axis-aligned box that means something, e.g. a lot's fence) is only
shifted, since its box would not stay axis-aligned under a rotation. Headings are wrapped to
[-pi, pi) in the planning frame; a trajectory taken back starts at the start's own heading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .datatypes import Configuration, Scenario, Trajectory, Tunnel, infer_region, wrap_angle

__all__ = ["PlanningFrame"]

_INFERRED_MARGIN = 5.0  # the region margin of case files (planners.cases.load_case)
_WALL = 1.0  # thickness of the walls that stand for the region in a rotated frame [m]


@dataclass(frozen=True)
class PlanningFrame:
    """A rigid map from the scenario's frame to the planning frame.

    A point p of the scenario maps to ``M R(-rotation) (p - (dx, dy))`` with ``M`` the mirror
    ``y -> -y`` when ``mirror``; a heading theta to ``m (theta - rotation)`` wrapped to
    [-pi, pi) (``m = -1`` when mirrored), steering and steering rate to ``m phi``, ``m omega``.
    ``turns`` (a multiple of 2 pi) is what the wrapping took off the start's heading.
    :meth:`to_local` maps a scenario in, the ``*_back`` methods map results out.
    """

    dx: float
    dy: float
    rotation: float = 0.0
    mirror: bool = False
    turns: float = 0.0

    @classmethod
    def for_scenario(
        cls, scenario: Scenario, align: bool = True, anchor: str = "goal"
    ) -> PlanningFrame:
        """The frame :func:`plan` uses: the start at the origin; when ``align`` and the
        scenario's region is its inferred one, also the heading of the ``anchor`` ("goal" or
        "start") along +x and the other end on its left (+y side), mirrored if need be, so
        that a scene and its mirror image are planned alike."""
        if anchor not in ("goal", "start"):
            raise ValueError(f"PlanningFrame.anchor must be 'goal' or 'start', got {anchor!r}")
        s = scenario
        rot, mirror = 0.0, False
        if align and _region_is_inferred(s):
            a, b = (s.goal, s.start) if anchor == "goal" else (s.start, s.goal)
            rot = float(wrap_angle(a.theta))
            c, sn = math.cos(rot), math.sin(rot)
            rx, ry = b.x - a.x, b.y - a.y
            side = -sn * rx + c * ry  # the other end's offset left of the anchor's heading
            if abs(side) > 1e-6:
                mirror = side < 0
            else:  # straight behind or ahead: by the side the other end heads to
                mirror = _wrapped(b.theta - rot) < 0
        m = -1.0 if mirror else 1.0
        turns = (s.start.theta - rot) - m * _wrapped(m * (s.start.theta - rot))
        return cls(s.start.x, s.start.y, rot, mirror, turns)

    @property
    def _m(self) -> float:
        return -1.0 if self.mirror else 1.0

    # ------------------------------------------------------------------ into the frame
    def _pts_in(self, p: np.ndarray) -> np.ndarray:
        q = np.asarray(p, dtype=float) - np.array([self.dx, self.dy])
        if self.rotation == 0.0 and not self.mirror:
            return q
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        x = c * q[..., 0] + s * q[..., 1]
        y = self._m * (-s * q[..., 0] + c * q[..., 1])
        return np.stack([x, y], axis=-1)

    def _conf_in(self, q: Configuration) -> Configuration:
        x, y = self._pts_in(np.array([q.x, q.y]))
        m = self._m
        th = _wrapped(m * (q.theta - self.rotation))
        return Configuration(float(x), float(y), th, q.v, m * q.phi, q.a, m * q.omega)

    def to_local(self, scenario: Scenario) -> Scenario:
        """The scenario in the planning frame (``origin`` records the shift, as
        :meth:`Scenario.to_local` does). In a rotated or mirrored frame the planning region is
        the one :func:`infer_region` gives there, and the scenario's own region is kept by
        walls (1 m thick) just outside it where they reach into the planning region: the car
        keeps to both, exactly."""
        start = self._conf_in(scenario.start)
        goal = self._conf_in(scenario.goal)
        if self.rotation == 0.0 and not self.mirror:
            local = scenario.shifted(-self.dx, -self.dy)
            return Scenario(start, goal, local.obstacles, local.region, local.name, local.origin)
        polys = tuple(
            self._pts_in(p)[::-1] if self.mirror else self._pts_in(p) for p in scenario.obstacles
        )
        # The planning region is the one inferred here (the same for every world frame); the
        # scenario's own region, a box at an angle here, adds the walls just outside it that
        # reach into the planning region: the car keeps to both boxes.
        region = infer_region(start, goal, polys, _INFERRED_MARGIN)
        lo, hi = np.array(region[:2]), np.array(region[2:])
        walls = [
            w
            for w in self._region_walls(scenario.region)
            if np.all(w.max(axis=0) > lo) and np.all(w.min(axis=0) < hi)
        ]
        polys = polys + tuple(walls)
        origin = (scenario.origin[0] + self.dx, scenario.origin[1] + self.dy)
        return Scenario(start, goal, polys, region, scenario.name, origin)

    def _region_walls(self, region) -> list[np.ndarray]:
        x0, y0, x1, y1 = region
        w = _WALL
        bands = [
            (x0 - w, y0 - w, x1 + w, y0),  # below
            (x0 - w, y1, x1 + w, y1 + w),  # above
            (x0 - w, y0 - w, x0, y1 + w),  # left
            (x1, y0 - w, x1 + w, y1 + w),  # right
        ]
        out = []
        for a, b, c, d in bands:
            q = self._pts_in(np.array([[a, b], [c, b], [c, d], [a, d]]))
            out.append(q[::-1] if self.mirror else q)
        return out

    # ------------------------------------------------------------------ back out of it
    def points_back(self, p: np.ndarray) -> np.ndarray:
        q = np.asarray(p, dtype=float)
        if self.rotation != 0.0 or self.mirror:
            c, s = math.cos(self.rotation), math.sin(self.rotation)
            x, y = q[..., 0], self._m * q[..., 1]
            q = np.stack([c * x - s * y, s * x + c * y], axis=-1)
        return q + np.array([self.dx, self.dy])

    def poses_back(self, poses: np.ndarray) -> np.ndarray:
        out = np.array(poses, dtype=float, copy=True)
        out[..., :2] = self.points_back(out[..., :2])
        if self.rotation != 0.0 or self.mirror or self.turns != 0.0:
            out[..., 2] = self._m * out[..., 2] + self.rotation + self.turns
        return out

    def trajectory_back(self, traj: Trajectory) -> Trajectory:
        s = np.array(traj.states, copy=True)
        s[:, :3] = self.poses_back(s[:, :3])
        u = traj.controls
        if self.mirror:
            s[:, 4] = -s[:, 4]
            u = np.array(u, copy=True)
            u[:, 1] = -u[:, 1]
        return Trajectory(traj.t, s, u)

    def tunnel_back(self, tunnel: Tunnel) -> Tunnel:
        v = self.points_back(tunnel.vertices)
        if self.mirror:  # keep the corners counter-clockwise
            v = v[:, ::-1]
        return Tunnel(v, tunnel.label, (tunnel.offset[0], self._m * tunnel.offset[1]))

    def path_back(self, path):
        """A :class:`~planners.coarse.CoarsePath` in the scenario's frame."""
        from .coarse import CoarsePath

        phi = -np.asarray(path.phi) if self.mirror else path.phi
        return CoarsePath(self.poses_back(path.poses), path.directions, phi, path.s, path.discs_fit)


def _wrapped(theta: float) -> float:
    """``theta`` in [-pi, pi): itself when it lies there already (not even rounded)."""
    theta = float(theta)
    return theta if -math.pi <= theta < math.pi else float(wrap_angle(theta))


def _region_is_inferred(s: Scenario) -> bool:
    """Whether the region is the one a case file gets (see :func:`infer_region`)."""
    try:
        inferred = infer_region(s.start, s.goal, s.obstacles, _INFERRED_MARGIN)
    except ValueError:  # pragma: no cover - a valid scenario always has one
        return False
    return all(
        math.isclose(a, b, rel_tol=0.0, abs_tol=1e-9 * max(1.0, abs(b)))
        for a, b in zip(inferred, s.region, strict=True)
    )
