"""The time course along the coarse path (Section III-B): Traj_P, the optimiser's initial guess.

With the path fixed and no moving obstacles, attaching a time course is a one-dimensional
minimum-time problem on each stretch between gear changes: drive a distance ``d`` from rest to
rest with ``|a| <= a_max`` and ``|v| <= v_max``. Pontryagin's maximum principle gives the
bang-bang answer: accelerate at ``a_max``, cruise at ``v_max``, brake at ``a_max``; when
``d < v_max^2 / a_max`` the cruise vanishes and the profile is a triangle with peak
``sqrt(a_max d)``. The stretch takes ``d / v_max + v_max / a_max`` (trapezoid) or
``2 sqrt(d / a_max)`` (triangle). The car stops at every gear change and at both ends.

The paper's profile bounds only ``a`` and ``v``. The hybrid A* path's steer is piecewise
constant, so following it exactly would need an unbounded steering rate ``omega`` at every steer
change. By default (``limit_steer_rate``) every bound of eq. (2) holds instead: the steer is
the path's zero-order hold smoothed by a moving average over ``steer_ramp`` metres of travel
(continuous, piecewise linear in the travel ``s``, equal to ``phi_start`` / ``phi_end`` at the
ends), and the speed obeys the limit ``|v| <= Omega_max / |d phi / ds|`` as well as ``v_max``.
On a stretch whose steer does not change, this is the analytic bang-bang profile above; on the
others the minimum-time profile under the limit curve is the classic forward/backward pass
over a grid of at most ``grid_step`` metres (``v^2`` linear in ``s`` on every cell, i.e.
constant acceleration), exact for the piecewise-linear steer.

``omega = d phi / dt`` and ``a = d v / dt`` by forward differences, so the 7 profiles are
consistent with the explicit Euler form of eq. (1) in v and phi. Positions and headings are
those of the path at the travelled distance ``s(t)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._numeric import unique
from ..datatypes import Trajectory
from ..vehicle import VehicleParams
from .path import CoarsePath

__all__ = ["SpeedProfile", "GridProfile", "TimeCourse", "time_course", "min_time"]


def min_time(distance: float, v_max: float, a_max: float) -> float:
    """Minimum time (s) to drive ``distance`` (m) from rest to rest under the bounds."""
    if distance < 0 or not math.isfinite(distance):
        raise ValueError(f"distance must be finite and >= 0, got {distance!r}")
    if distance * a_max >= v_max * v_max:
        return distance / v_max + v_max / a_max
    return 2.0 * math.sqrt(distance / a_max)


@dataclass(frozen=True)
class SpeedProfile:
    """Bang-bang speed profile of one stretch of ``distance`` metres (rest to rest).

    ``t_acc`` = ``t_brake`` (s) is the length of the accelerating and braking phases,
    ``t_cruise`` (s) that of the cruise at ``v_peak`` (m/s); ``t0`` and ``s0`` place the
    stretch on the whole path's time and travel; ``direction`` is its gear (+1/-1).
    """

    distance: float
    v_peak: float
    t_acc: float
    t_cruise: float
    a_max: float
    t0: float
    s0: float
    direction: int

    @classmethod
    def build(cls, distance, v_max, a_max, t0=0.0, s0=0.0, direction=1) -> SpeedProfile:
        if distance * a_max >= v_max * v_max:
            v_peak = v_max
            t_acc = v_max / a_max
            t_cruise = (distance - v_max * v_max / a_max) / v_max
        else:
            v_peak = math.sqrt(a_max * distance)
            t_acc = v_peak / a_max
            t_cruise = 0.0
        return cls(float(distance), v_peak, t_acc, t_cruise, a_max, t0, s0, int(direction))

    @property
    def duration(self) -> float:
        return 2.0 * self.t_acc + self.t_cruise

    @property
    def switch_travel(self) -> tuple[float, float]:
        """Travel (from the stretch start, m) where acceleration ends and braking begins."""
        s_acc = 0.5 * self.a_max * self.t_acc**2
        return s_acc, self.distance - s_acc

    @property
    def breakpoints(self) -> np.ndarray:
        """Local travel where the acceleration changes."""
        return np.array(self.switch_travel)

    def travel(self, tau):
        """Travel (m) after local time ``tau`` (s), element-wise."""
        tau = np.clip(np.asarray(tau, dtype=float), 0.0, self.duration)
        a, ta, tc, vp = self.a_max, self.t_acc, self.t_cruise, self.v_peak
        s_acc = 0.5 * a * ta * ta
        t_end = self.duration
        return np.where(
            tau <= ta,
            0.5 * a * tau * tau,
            np.where(
                tau <= ta + tc,
                s_acc + vp * (tau - ta),
                self.distance - 0.5 * a * (t_end - tau) ** 2,
            ),
        )

    def speed(self, tau):
        """Speed magnitude (m/s) at local time ``tau`` (s)."""
        tau = np.clip(np.asarray(tau, dtype=float), 0.0, self.duration)
        a, ta, tc = self.a_max, self.t_acc, self.t_cruise
        return np.where(
            tau <= ta, a * tau, np.where(tau <= ta + tc, self.v_peak, a * (self.duration - tau))
        )

    def time_at(self, s):
        """Local time (s) at which the travel reaches ``s`` (m): the inverse of :meth:`travel`."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.distance)
        a, ta, vp = self.a_max, self.t_acc, self.v_peak
        s_acc, s_brk = self.switch_travel
        with np.errstate(invalid="ignore", divide="ignore"):
            t_a = np.sqrt(2.0 * s / a)
            t_c = ta + (s - s_acc) / vp if vp > 0 else np.zeros_like(s)
            t_b = self.duration - np.sqrt(np.maximum(0.0, 2.0 * (self.distance - s) / a))
        return np.where(s <= s_acc, t_a, np.where(s <= s_brk, t_c, t_b))


@dataclass(frozen=True)
class GridProfile:
    """Minimum-time speed profile of one stretch under a speed limit curve (rest to rest).

    ``nodes`` (M+1,) travel from the stretch start (m), ``speeds`` (M+1,) speed magnitude there
    (m/s), ``times`` (M+1,) local time (s); the acceleration is constant on every cell (``v^2``
    linear in the travel). Same interface as :class:`SpeedProfile`.
    """

    distance: float
    nodes: np.ndarray
    speeds: np.ndarray
    times: np.ndarray
    t0: float
    s0: float
    direction: int

    @classmethod
    def build(
        cls, nodes, limit, a_max, t0=0.0, s0=0.0, direction=1, v_start=0.0, v_end=0.0
    ) -> GridProfile:
        """``nodes`` (M+1,) increasing local travel from 0; ``limit`` (M+1,) the speed limit at
        each node (m/s). Forward pass (accelerate at ``a_max`` under the limit), backward pass
        (brake at ``a_max``), speed ``v_start`` / ``v_end`` (m/s, default 0: rest to rest) at
        the ends, or less where the limit or ``a_max`` does not allow them."""
        x = np.asarray(nodes, dtype=float)
        ds = np.diff(x)
        if x.ndim != 1 or len(x) < 2 or np.any(ds <= 0):
            raise ValueError("GridProfile nodes must be increasing, at least two")
        for name, val in (("v_start", v_start), ("v_end", v_end)):
            if not (math.isfinite(val) and val >= 0.0):
                raise ValueError(f"GridProfile {name} must be a finite speed >= 0, got {val!r}")
        w = np.asarray(limit, dtype=float) ** 2
        w[0] = min(w[0], v_start * v_start)
        w[-1] = min(w[-1], v_end * v_end)
        # forward pass w_i = min_j<=i (w_j + 2 a (x_i - x_j)), backward likewise: running minima
        two_a = 2.0 * a_max
        w = two_a * x + np.minimum.accumulate(w - two_a * x)
        w = np.minimum(w, -two_a * x + np.minimum.accumulate((w + two_a * x)[::-1])[::-1])
        v = np.sqrt(np.maximum(w, 0.0))
        dt = 2.0 * ds / (v[:-1] + v[1:])
        times = np.concatenate([[0.0], np.cumsum(dt)])
        for arr in (x, v, times):
            arr.setflags(write=False)
        return cls(float(x[-1]), x, v, times, t0, s0, int(direction))

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    @property
    def breakpoints(self) -> np.ndarray:
        """Local travel of the interior nodes where the acceleration changes."""
        acc = self._acc(np.arange(len(self.nodes) - 1))
        change = np.abs(np.diff(acc)) > 1e-9 * max(1.0, float(np.max(np.abs(acc))))
        return self.nodes[1:-1][change]

    def _cell_t(self, tau):
        tau = np.clip(np.asarray(tau, dtype=float), 0.0, self.duration)
        i = np.clip(np.searchsorted(self.times, tau, side="right") - 1, 0, len(self.nodes) - 2)
        return tau - self.times[i], i

    def _acc(self, i):
        ds = self.nodes[i + 1] - self.nodes[i]
        return (self.speeds[i + 1] ** 2 - self.speeds[i] ** 2) / (2.0 * ds)

    def travel(self, tau):
        """Travel (m) after local time ``tau`` (s), element-wise."""
        d, i = self._cell_t(tau)
        s = self.nodes[i] + self.speeds[i] * d + 0.5 * self._acc(i) * d * d
        return np.minimum(s, self.nodes[i + 1])

    def speed(self, tau):
        """Speed magnitude (m/s) at local time ``tau`` (s)."""
        d, i = self._cell_t(tau)
        return np.maximum(self.speeds[i] + self._acc(i) * d, 0.0)

    def time_at(self, s):
        """Local time (s) at which the travel reaches ``s`` (m): the inverse of :meth:`travel`."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.distance)
        i = np.clip(np.searchsorted(self.nodes, s, side="right") - 1, 0, len(self.nodes) - 2)
        d = s - self.nodes[i]
        w = np.maximum(self.speeds[i] ** 2 + 2.0 * self._acc(i) * d, 0.0)
        # d = (v_i + v(s)) / 2 * tau on a constant-acceleration cell
        den = self.speeds[i] + np.sqrt(w)
        with np.errstate(invalid="ignore", divide="ignore"):
            tau = np.where(den > 0, 2.0 * d / den, 0.0)
        return self.times[i] + tau


def _held_steer(path: CoarsePath, vehicle: VehicleParams) -> np.ndarray:
    """The steer of the motion from each path sample on, clipped to Phi_max; the last sample
    repeats its predecessor's (so at s = s_end the last interval's steer holds)."""
    phi = np.clip(path.phi, -vehicle.phi_max, vehicle.phi_max)
    return phi[np.minimum(np.arange(len(phi)), len(phi) - 2)]


class TimeCourse:
    """Traj_P: the path with its minimum-time speed profile (one :class:`SpeedProfile` or
    :class:`GridProfile` per stretch between gear changes). Times in seconds from 0, travel in
    metres.

    ``limit_steer_rate`` (default True): keep ``|omega| <= Omega_max`` too (see the module
    docstring), with the steer ramped over ``steer_ramp`` metres and the limit-curve grid no
    coarser than ``grid_step`` metres; ``phi_start`` / ``phi_end`` (rad): the steer at the
    ends (None: the path's own first and last steer). False: the paper's profile, the steer of
    the path's samples held constant between them (``omega`` unbounded at steer changes).
    """

    def __init__(
        self,
        path: CoarsePath,
        vehicle: VehicleParams,
        *,
        limit_steer_rate: bool = True,
        steer_ramp: float = 1.0,
        grid_step: float = 0.02,
        phi_start: float | None = None,
        phi_end: float | None = None,
    ):
        if not isinstance(path, CoarsePath):
            raise ValueError(f"path must be a CoarsePath, got {type(path).__name__}")
        for name, val in (("steer_ramp", steer_ramp), ("grid_step", grid_step)):
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ValueError(f"TimeCourse {name} must be a positive number, got {val!r}")
        for name, val in (("phi_start", phi_start), ("phi_end", phi_end)):
            if val is not None and not (math.isfinite(val) and abs(val) <= vehicle.phi_max + 1e-12):
                raise ValueError(
                    f"TimeCourse {name} must be within +-Phi_max = {vehicle.phi_max}, got {val!r}"
                )
        self.path = path
        self.vehicle = vehicle
        self.limit_steer_rate = bool(limit_steer_rate)
        self._grid = self._phi_grid = None
        if self.limit_steer_rate:
            self._grid, self._phi_grid = self._smoothed_steer(
                path, vehicle, float(steer_ramp), float(grid_step), phi_start, phi_end
            )
        profiles = []
        t = 0.0
        for a, b, d in path.segments():
            dist = float(path.s[b] - path.s[a])
            if dist <= 1e-12:
                continue
            prof = self._stretch(float(path.s[a]), float(path.s[b]), t, d)
            profiles.append(prof)
            t += prof.duration
        if not profiles:
            raise ValueError("the path has no travel: start and goal coincide")
        self.profiles: tuple[SpeedProfile, ...] = tuple(profiles)
        self.duration = t
        self._t0 = np.array([p.t0 for p in profiles])
        self._s0 = np.array([p.s0 for p in profiles])
        self._theta = np.unwrap(path.poses[:, 2])

    @staticmethod
    def _smoothed_steer(path, vehicle, ramp, grid_step, phi_start, phi_end):
        """The moving average (window ``ramp``) of the zero-order-hold steer, on a grid that
        holds every breakpoint of it: the path's samples shifted by +-ramp/2 and the ends."""
        ps = path.s
        s_end = float(ps[-1])
        hold = _held_steer(path, vehicle)
        p0 = float(hold[0] if phi_start is None else phi_start)
        p1 = float(hold[-2] if phi_end is None else phi_end)
        h = 0.5 * ramp
        # the held steer on [s_k, s_{k+1}), with p0 on [0, h) and p1 on (s_end - h, s_end]:
        # then the average over [s - h, s + h] equals p0 at s = 0 and p1 at s = s_end.
        knots = unique(np.concatenate([ps, [min(h, s_end), max(s_end - h, 0.0)]]))
        mid = 0.5 * (knots[:-1] + knots[1:])
        k = np.clip(np.searchsorted(ps, mid, side="right") - 1, 0, len(ps) - 2)
        val = hold[k]
        val = np.where(mid < h, p0, val)
        val = np.where(mid > s_end - h, p1, val)
        integral = np.concatenate([[0.0], np.cumsum(val * np.diff(knots))])

        def cum(x):  # integral of the held steer from 0 to x, extended by p0 / p1 outside
            inside = np.interp(np.clip(x, 0.0, s_end), knots, integral)
            return inside + p0 * np.minimum(x, 0.0) + p1 * np.maximum(x - s_end, 0.0)

        grid = np.concatenate(
            [knots - h, knots + h, knots, np.linspace(0.0, s_end, int(s_end / grid_step) + 2)]
        )
        grid = unique(np.clip(grid, 0.0, s_end))  # the linspace keeps every gap <= grid_step
        grid = grid[np.concatenate([[True], np.diff(grid) > 1e-9])]
        grid[-1] = s_end
        phi = (cum(grid + h) - cum(grid - h)) / ramp
        phi[0], phi[-1] = p0, p1
        return grid, np.clip(phi, -vehicle.phi_max, vehicle.phi_max)

    def _stretch(self, s_a: float, s_b: float, t0: float, direction: int):
        veh = self.vehicle
        if self._grid is not None:
            g, ph = self._grid, self._phi_grid
            lo = np.searchsorted(g, s_a - 1e-9)
            hi = np.searchsorted(g, s_b + 1e-9, side="right")
            x = unique(np.concatenate([[s_a], g[lo:hi], [s_b]]))
            x = x[(x >= s_a) & (x <= s_b)]
            phi = np.interp(x, g, ph)
            slope = np.abs(np.diff(phi)) / np.diff(x)
            if np.any(slope > 1e-12):
                with np.errstate(divide="ignore"):
                    cell = np.where(slope > 1e-12, veh.omega_max / slope, np.inf)
                limit = np.minimum(veh.v_max, np.minimum(np.r_[cell, np.inf], np.r_[np.inf, cell]))
                return GridProfile.build(x - s_a, limit, veh.a_max, t0, s_a, direction)
        return SpeedProfile.build(s_b - s_a, veh.v_max, veh.a_max, t0, s_a, direction)

    # ------------------------------------------------------------------ sampling
    def _which(self, t: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(self._t0, t, side="right") - 1, 0, len(self.profiles) - 1)

    def travel(self, t) -> np.ndarray:
        """Total travel s(t) (m) at times ``t`` (s)."""
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        idx = self._which(t)
        out = np.empty_like(t)
        for i, p in enumerate(self.profiles):
            m = idx == i
            if np.any(m):
                out[m] = p.s0 + p.travel(t[m] - p.t0)
        return out

    def velocity(self, t) -> np.ndarray:
        """Signed speed v(t) (m/s): negative while reversing."""
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        idx = self._which(t)
        out = np.empty_like(t)
        for i, p in enumerate(self.profiles):
            m = idx == i
            if np.any(m):
                out[m] = p.direction * p.speed(t[m] - p.t0)
        return out

    def time_at(self, s) -> np.ndarray:
        """Time (s) at which the travel reaches ``s`` (m)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        idx = np.clip(np.searchsorted(self._s0, s, side="right") - 1, 0, len(self.profiles) - 1)
        out = np.empty_like(s)
        for i, p in enumerate(self.profiles):
            m = idx == i
            if np.any(m):
                out[m] = p.t0 + p.time_at(s[m] - p.s0)
        return out

    def _pose_at(self, s: np.ndarray) -> np.ndarray:
        ps = self.path.s
        return np.stack(
            [
                np.interp(s, ps, self.path.poses[:, 0]),
                np.interp(s, ps, self.path.poses[:, 1]),
                np.interp(s, ps, self._theta),
            ],
            -1,
        )

    def _phi_at(self, s: np.ndarray) -> np.ndarray:
        """The steer at travel ``s``: the smoothed steer (``limit_steer_rate``), else the steer
        of the path sample at or before ``s`` (zero-order hold), clipped."""
        if self._grid is not None:
            return np.interp(s, self._grid, self._phi_grid)
        k = np.clip(np.searchsorted(self.path.s, s, side="right") - 1, 0, len(self.path.s) - 1)
        return _held_steer(self.path, self.vehicle)[k]

    def _assemble(self, t: np.ndarray, s: np.ndarray, v: np.ndarray) -> Trajectory:
        poses = self._pose_at(s)
        phi = self._phi_at(s)
        states = np.column_stack([poses, v, phi])
        dt = np.diff(t)
        a = np.diff(v) / dt
        omega = np.diff(phi) / dt
        controls = np.column_stack([np.append(a, 0.0), np.append(omega, 0.0)])
        return Trajectory(t, states, controls)

    def trajectory(self) -> Trajectory:
        """Traj_P with a node at every path sample and wherever the acceleration changes (so
        that ``controls[k]`` is the acceleration over [t_k, t_{k+1}), exactly where the profile
        is analytic; elsewhere the mean over the interval, bounded as the profile is)."""
        s = [self.path.s]
        for p in self.profiles:
            s.append(p.s0 + p.breakpoints)
        s = unique(np.concatenate(s))
        t = self.time_at(s)
        keep = np.concatenate([[True], np.diff(t) > 1e-9])
        s, t = s[keep], t[keep]
        t[0] = 0.0
        t[-1] = self.duration
        v = self.velocity(t)
        v[0] = v[-1] = 0.0
        return self._assemble(t, s, v)

    def resampled(self, n_intervals: int = 60) -> Trajectory:
        """Traj_P on ``n_intervals + 1`` nodes evenly spaced in time (the OCP's N_fe = 60).

        States are exact samples of the profile; ``a_k = (v_{k+1} - v_k) / dt`` and
        ``omega_k = (phi_{k+1} - phi_k) / dt`` over each interval (both bounded as the
        profile is), and the terminal controls are zero.
        """
        if not isinstance(n_intervals, (int, np.integer)) or n_intervals < 1:
            raise ValueError(f"n_intervals must be a positive integer, got {n_intervals!r}")
        t = np.linspace(0.0, self.duration, n_intervals + 1)
        s = self.travel(t)
        v = self.velocity(t)
        v[0] = v[-1] = 0.0
        return self._assemble(t, s, v)

    def __repr__(self) -> str:
        return f"TimeCourse(tf={self.duration:.3f}, stretches={len(self.profiles)})"


def time_course(path: CoarsePath, vehicle: VehicleParams | None = None, **options) -> TimeCourse:
    """The minimum-time course along ``path`` for ``vehicle`` (default Table I); ``options``
    go to :class:`TimeCourse`."""
    return TimeCourse(path, vehicle or VehicleParams(), **options)
