"""Motion primitives of the coarse search: constant-steer arcs of P, and how densely to sample them.

A primitive drives P ``step`` metres at one of ``n_steer`` constant steering angles, forward or
backward; :func:`sample_step` picks the travel between collision-checked samples so that the
car swept between two samples stays within the margin of the checked rectangles.
"""

from __future__ import annotations

import math

import numpy as np

from ..vehicle import VehicleParams

__all__ = ["arc", "primitives", "sample_step"]


def arc(pose, phi: float, direction: int, s: np.ndarray, wheelbase: float) -> np.ndarray:
    """Poses (len(s), 3) after travelling ``s`` metres (>= 0) with constant steer ``phi``."""
    x, y, th = pose
    k = math.tan(phi) / wheelbase
    sd = direction * s
    if abs(k) < 1e-12:
        return np.stack([x + sd * math.cos(th), y + sd * math.sin(th), np.full_like(sd, th)], -1)
    t2 = th + k * sd
    return np.stack(
        [x + (np.sin(t2) - math.sin(th)) / k, y - (np.cos(t2) - math.cos(th)) / k, t2], -1
    )


def sample_step(vehicle: VehicleParams, margin: float, path_step: float) -> float:
    """Travel of P between the poses that are collision-checked, for a margin ``margin``.

    Between two samples ``ds`` apart every body point moves along an arc about the
    instantaneous centre of rotation. Points on an edge stay inside the union of the two
    sampled rectangles to first order, but a corner that moves out through one side of
    the earlier rectangle and into the later one through another leaves a notch: a corner
    at (x, y) in the car frame moves ``a = kappa |x| ds`` across the side edges and
    ``b = |1 -/+ kappa y| ds`` across the end edges, and the notch is at most
    ``a b / (a + b)`` deep. The step keeps the deepest notch (over corners, both steering
    directions, kappa up to kappa_max) below 0.9 ``margin``, so a path whose samples
    clear the obstacles by ``margin`` clears them everywhere. At most ``path_step``.
    """
    k = vehicle.max_curvature
    x0, x1, y0, y1 = vehicle.body_box(margin)
    depth = 0.0
    for x in (x0, x1):
        for y in (y0, y1):
            for sk in (k, -k):
                a = abs(sk * x)
                b = abs(1.0 - sk * y)
                if a + b > 0:
                    depth = max(depth, a * b / (a + b))
    return min(path_step, 0.9 * margin / max(depth, 1e-12))


def primitives(vehicle: VehicleParams, ds: float, step: float, n_steer: int):
    """Sampled primitives in the car frame: poses (P, n, 3), steer (P,), gear (P,).

    Forward first, then backward; steering angles evenly over [-Phi_max, Phi_max] (only
    straight when ``n_steer`` is 1); each sampled every ``ds`` or less, its end included.
    """
    steer = np.linspace(-vehicle.phi_max, vehicle.phi_max, n_steer) if n_steer > 1 else np.zeros(1)
    n = max(1, math.ceil(step / ds - 1e-9))
    s = np.arange(1, n + 1) / n * step
    prims, phis, dirs = [], [], []
    for d in (1, -1):
        for phi in steer:
            prims.append(arc((0.0, 0.0, 0.0), float(phi), d, s, vehicle.wheelbase))
            phis.append(phi)
            dirs.append(d)
    return np.stack(prims), np.array(phis), np.array(dirs)
