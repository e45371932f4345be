"""The tracker's closed loop predicted and certified: what the env will do if the expert
tracks a reference from the car's state, and whether that parks clear of everything.

:class:`ClosedLoop` is one of the pieces of :class:`tunnelpark_gym.expert.tracker.Tracker`; it
reads the tracker's ``base`` (the env), ``scenario``, ``session`` (the scene's
:class:`planners.session.PlanningSession`), ``config``, ``certified`` and writes
``_prediction`` (the last prediction, which an adopted plan keeps as its certificate).
"""

from __future__ import annotations

import math

import numpy as np

from planners.datatypes import Trajectory
from planners.vehicle import VehicleParams

from ..dynamics import integrate_control
from .reference import Reference

__all__ = ["ClosedLoop"]


def _reach(vehicle: VehicleParams) -> float:
    """Distance (m) from P to the farthest point of the car body."""
    front = math.hypot(vehicle.wheelbase + vehicle.front_hang, vehicle.width / 2.0)
    return max(front, math.hypot(vehicle.rear_hang, vehicle.width / 2.0))


class ClosedLoop:
    """Prediction and certification of the tracker's closed loop (see the module docstring)."""

    def closed_loop(
        self, ref: Reference, state: np.ndarray, t: float, steps: int | None = None
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """The tracker's closed loop on ``ref`` from ``state`` at env time ``t``, integrated with
        the env's own step (:func:`tunnelpark_gym.dynamics.integrate_control`: the numbers the env
        will produce), for ``steps`` steps or to the reference's end, stopping once parked
        (the env's success criteria). Returns states (K+1, 5), controls (K, 2), parked."""
        base = self.base
        veh = base.vehicle
        dt = base.dt
        goal = self.scenario.goal
        crit = base.success_criteria
        cos_h = math.cos(crit.heading)
        a_max, om_max = veh.a_max, veh.omega_max
        x = tuple(float(v) for v in state)
        xs, us = [x], []
        parked = False
        gains = ref.gains
        j0 = ref.index(t)
        j1 = ref.n_steps if steps is None else min(ref.n_steps, j0 + int(steps))
        for j in range(j0, j1):
            r = ref.states[j]
            u0, u1 = ref.controls[j]
            if gains is not None:
                e0, e1, e3, e4 = x[0] - r[0], x[1] - r[1], x[3] - r[3], x[4] - r[4]
                e2 = (x[2] - r[2] + math.pi) % (2.0 * math.pi) - math.pi
                k = gains[j]
                u0 -= k[0, 0] * e0 + k[0, 1] * e1 + k[0, 2] * e2 + k[0, 3] * e3 + k[0, 4] * e4
                u1 -= k[1, 0] * e0 + k[1, 1] * e1 + k[1, 2] * e2 + k[1, 3] * e3 + k[1, 4] * e4
            u0 = min(max(u0, -a_max), a_max)
            u1 = min(max(u1, -om_max), om_max)
            x = integrate_control(x, u0, u1, dt, veh, base.substeps)
            xs.append(x)
            us.append((u0, u1))
            if (
                abs(x[3]) <= crit.speed
                and math.hypot(x[0] - goal.x, x[1] - goal.y) <= crit.position
                and math.cos(x[2] - goal.theta) >= cos_h
            ):
                parked = True
                break
        return np.array(xs), np.array(us).reshape(-1, 2), parked

    def predict_execution(
        self, ref: Reference, state: np.ndarray, t: float, clearance: bool = True
    ) -> tuple[bool, float]:
        """Will tracking ``ref`` from ``state`` at env time ``t`` park without touching
        anything? The closed loop (:meth:`closed_loop`) checked exactly (the car rectangle
        against every obstacle at <= ``check_step`` m of travel, between the steps too: the test
        of :meth:`planners.session.PlanningSession.verify` with no margin). Returns (clear and
        parked, least clearance in m); the clearance is only computed where the loop fails and
        ``clearance`` is asked for (else it is ``inf``). The prediction is kept (an adopted one
        certifies the states it predicts)."""
        states, _, parked = self.closed_loop(ref, state, t)
        self._prediction = (float(t), states)
        if len(states) < 2:
            return parked, math.inf
        run = Trajectory(np.arange(len(states)) * self.base.dt, states, np.zeros((len(states), 2)))
        veh = self.base.vehicle
        _, poses = run.densified_poses(self.config.check_step, _reach(veh))
        # the distance-field pre-test decides the poses far from everything; the rest exactly
        hit = self.session.sweep_collides(poses, veh)
        if not hit and parked:
            return True, math.inf
        if not clearance:
            return False, math.inf
        rep = self.session.verify(run, vehicle=veh, max_step=self.config.check_step)
        return False, float(rep.min_clearance)

    def on_certified(self, state: np.ndarray, t: float) -> bool:
        """Is the car where the last accepted closed-loop prediction has it at env time ``t``?
        (Then that prediction, checked clear and parking, still holds from here.)"""
        if self.certified is None:
            return False
        t0, states = self.certified
        i = int(round((t - t0) / self.base.dt))
        if not 0 <= i < len(states):
            return False
        d = np.asarray(state, float) - states[i]
        d[2] = (d[2] + math.pi) % (2.0 * math.pi) - math.pi
        return bool(np.max(np.abs(d)) <= self.config.certified_tolerance)
