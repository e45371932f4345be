"""The car's motion over one control period: eq. (1) of the paper under the bounds of eq. (2).

:func:`integrate_control` is the one integrator every part of the project steps the car with:
the env's ``step``, the expert's closed-loop prediction and its recovery manoeuvres. It lives
here, below both, so that the expert never imports the env to move a car.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from planners.vehicle import VehicleParams

__all__ = ["integrate_control"]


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
    """:func:`integrate_control` on plain floats (the env's hot path).

    Written with nothing but arithmetic and ``math`` so that the vector env compiles this very
    function with numba (:mod:`tunnelpark_gym.vector.kernels`): one integrator for both envs.
    """
    v = vmax if v > vmax else (-vmax if v < -vmax else v)
    phi = pmax if phi > pmax else (-pmax if phi < -pmax else phi)
    v_end = v + a * dt
    phi_end = phi + omega * dt
    tv = math.inf  # when v (phi) reaches its bound; inf: not within this step
    tp = math.inf
    if not (-vmax <= v_end <= vmax and -pmax <= phi_end <= pmax):
        # the instants where linear v or phi reach +-bound (0 if already pushed past it)
        if a > 0.0:
            tv = 0.0 if v >= vmax else (vmax - v) / a
        elif a < 0.0:
            tv = 0.0 if v <= -vmax else (-vmax - v) / a
        if omega > 0.0:
            tp = 0.0 if phi >= pmax else (pmax - phi) / omega
        elif omega < 0.0:
            tp = 0.0 if phi <= -pmax else (-pmax - phi) / omega
    # the pieces end at the cuts inside (0, dt), in time order, then at dt
    ca = tv if 0.0 < tv < dt else dt
    cb = tp if 0.0 < tp < dt else dt
    t0 = 0.0
    for t1 in (min(ca, cb), max(ca, cb), dt):
        if t1 <= t0:
            continue
        a_eff = a if tv > t0 else 0.0
        om_eff = omega if tp > t0 else 0.0
        span = t1 - t0
        n = substeps if span == dt else max(1, math.ceil(substeps * span / dt - 1e-9))
        h = span / n
        h2 = 0.5 * h
        h6 = h / 6.0
        for _ in range(n):
            # classical RK4 on eq. (1): d/dt (x, y, theta) = v (cos theta, sin theta,
            # tan(phi) / L_W), d/dt (v, phi) = (a, omega)  (planners.kinematics.bicycle_rhs)
            k1x, k1y, k1t = v * math.cos(th), v * math.sin(th), v * math.tan(phi) / wb
            t2, v2, p2 = th + h2 * k1t, v + h2 * a_eff, phi + h2 * om_eff
            k2x, k2y, k2t = v2 * math.cos(t2), v2 * math.sin(t2), v2 * math.tan(p2) / wb
            t3, v3, p3 = th + h2 * k2t, v + h2 * a_eff, phi + h2 * om_eff
            k3x, k3y, k3t = v3 * math.cos(t3), v3 * math.sin(t3), v3 * math.tan(p3) / wb
            t4, v4, p4 = th + h * k3t, v + h * a_eff, phi + h * om_eff
            k4x, k4y, k4t = v4 * math.cos(t4), v4 * math.sin(t4), v4 * math.tan(p4) / wb
            x += h6 * (k1x + 2.0 * (k2x + k3x) + k4x)
            y += h6 * (k1y + 2.0 * (k2y + k3y) + k4y)
            th += h6 * (k1t + 2.0 * (k2t + k3t) + k4t)
            v += h6 * (a_eff + 2.0 * (a_eff + a_eff) + a_eff)
            phi += h6 * (om_eff + 2.0 * (om_eff + om_eff) + om_eff)
        if tv == t1:  # v reached its bound on this piece: land on it exactly
            v = math.copysign(vmax, a)
        if tp == t1:
            phi = math.copysign(pmax, omega)
        t0 = t1
    v = vmax if v > vmax else (-vmax if v < -vmax else v)
    phi = pmax if phi > pmax else (-pmax if phi < -pmax else phi)
    return x, y, th, v, phi
