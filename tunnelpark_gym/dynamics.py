"""The car's motion over one control period: eq. (1) of the paper under the bounds of eq. (2).

:func:`integrate_control` is the one integrator every part of the project steps the car with:
the env's ``step``, the expert's closed-loop prediction and its recovery manoeuvres. It lives
here, below both, so that the expert never imports the env to move a car.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from planners.kinematics import bicycle_rhs
from planners.vehicle import VehicleParams

__all__ = ["integrate_control"]


def _saturation_time(value: float, rate: float, bound: float) -> float:
    """Time (s) at which ``value + rate t`` reaches +-``bound``; 0 if already pushed past it."""
    if rate > 0.0:
        return 0.0 if value >= bound else (bound - value) / rate
    if rate < 0.0:
        return 0.0 if value <= -bound else (-bound - value) / rate
    return math.inf


def integrate_control(
    state: Sequence[float],
    a: float,
    omega: float,
    dt: float,
    vehicle: VehicleParams,
    substeps: int = 1,
) -> tuple[float, float, float, float, float]:
    """Advance [x, y, theta, v, phi] by ``dt`` seconds under constant controls (a, omega).

    The model is eq. (1) of the paper, :func:`planners.kinematics.bicycle_rhs`, evaluated with
    ``ns=math``. v and phi saturate at +-v_max and +-Phi_max (eq. 2) exactly: with constant
    controls they are piecewise linear in time, so the step is cut at the instants where they
    reach a bound, and on each piece the saturated one is held (its rate set to 0). Each piece
    is integrated by classical RK4 with ``ceil(substeps * piece / dt)`` steps, so without
    saturation this is exactly ``planners.kinematics.rollout(..., method="rk4", substeps)``.
    v and phi are then exact; the pose error is RK4's. Against the closed-form arc (constant v
    and phi: a circle of radius L_W / tan(phi)) at the tightest turn and top speed of Table I
    (phi = 0.7 rad, v = 3 m/s, dt = 0.1 s) the position error is 7e-9 m after one step and
    1.3e-7 m after 30 s with ``substeps=1``; 4e-10 m and 8e-9 m with ``substeps=2`` (the
    tests hold these bounds). Units: m, rad, s, m/s^2, rad/s.
    """
    x, y, th, v, phi = (float(s) for s in state)
    return _integrate(
        x, y, th, v, phi, float(a), float(omega), float(dt),
        vehicle.v_max, vehicle.phi_max, vehicle.wheelbase, int(substeps),
    )  # fmt: skip


def _integrate(x, y, th, v, phi, a, omega, dt, vmax, pmax, wb, substeps):
    """:func:`integrate_control` on plain floats (the env's hot path)."""
    v = vmax if v > vmax else (-vmax if v < -vmax else v)
    phi = pmax if phi > pmax else (-pmax if phi < -pmax else phi)
    v_end = v + a * dt
    phi_end = phi + omega * dt
    if -vmax <= v_end <= vmax and -pmax <= phi_end <= pmax:
        # linear v and phi stay inside their bounds: one piece (the common case)
        tv = tp = math.inf
        cuts: tuple[float, ...] = (dt,)
    else:
        tv = _saturation_time(v, a, vmax)
        tp = _saturation_time(phi, omega, pmax)
        cuts = tuple(sorted({t for t in (tv, tp) if 0.0 < t < dt})) + (dt,)
    t0 = 0.0
    for t1 in cuts:
        a_eff = a if tv > t0 else 0.0
        om_eff = omega if tp > t0 else 0.0
        span = t1 - t0
        n = substeps if t1 - t0 == dt else max(1, math.ceil(substeps * span / dt - 1e-9))
        h = span / n
        h2 = 0.5 * h
        h6 = h / 6.0
        for _ in range(n):
            k1 = bicycle_rhs(x, y, th, v, phi, a_eff, om_eff, wb, math)
            k2 = bicycle_rhs(
                x + h2 * k1[0], y + h2 * k1[1], th + h2 * k1[2], v + h2 * k1[3], phi + h2 * k1[4],
                a_eff, om_eff, wb, math,
            )  # fmt: skip
            k3 = bicycle_rhs(
                x + h2 * k2[0], y + h2 * k2[1], th + h2 * k2[2], v + h2 * k2[3], phi + h2 * k2[4],
                a_eff, om_eff, wb, math,
            )  # fmt: skip
            k4 = bicycle_rhs(
                x + h * k3[0], y + h * k3[1], th + h * k3[2], v + h * k3[3], phi + h * k3[4],
                a_eff, om_eff, wb, math,
            )  # fmt: skip
            x += h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
            y += h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
            th += h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
            v += h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3])
            phi += h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4])
        if tv == t1:  # v reached its bound on this piece: land on it exactly
            v = math.copysign(vmax, a)
        if tp == t1:
            phi = math.copysign(pmax, omega)
        t0 = t1
    v = vmax if v > vmax else (-vmax if v < -vmax else v)
    phi = pmax if phi > pmax else (-pmax if phi < -pmax else phi)
    return x, y, th, v, phi
