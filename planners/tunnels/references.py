"""Reference points of the tunnels: the representative times and the disc centres along a
trajectory, with their finite-difference headings (the box axes of the paper's form)."""

from __future__ import annotations

import numpy as np

from ..datatypes import Trajectory
from ..vehicle import VehicleParams

__all__ = ["node_times", "disc_references", "finite_difference_heading"]


def node_times(traj: Trajectory, n_boxes: int) -> np.ndarray:
    """The N_R + 1 representative times ``t_k = t0 + k * duration / N_R`` (evenly in time)."""
    return np.linspace(traj.t[0], traj.t[-1], n_boxes)


def disc_references(
    traj: Trajectory, vehicle: VehicleParams, n: int = 2, times: np.ndarray | None = None
) -> np.ndarray:
    """Disc-centre trajectories of eq. (6a) (``n`` discs, rear first): (len(times), n, 2).

    ``times`` defaults to the trajectory's own grid; poses between grid points are interpolated
    linearly (heading unwrapped).
    """
    from ..geometry import disc_centres

    poses = traj.poses if times is None else traj.sample(times)[0][:, :3]
    return disc_centres(poses, vehicle, n)


def finite_difference_heading(points: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Heading of a sampled path by finite differences (central inside, one-sided at the ends).

    ``points`` (K, 2); where the difference is shorter than 1e-6 m (the point is at rest over
    the stencil) ``fallback`` (K,) is used.
    """
    p = np.asarray(points, float)
    d = np.empty_like(p)
    if len(p) == 1:
        return np.asarray(fallback, float).copy()
    d[1:-1] = p[2:] - p[:-2]
    d[0] = p[1] - p[0]
    d[-1] = p[-1] - p[-2]
    norm = np.hypot(d[:, 0], d[:, 1])
    head = np.arctan2(d[:, 1], d[:, 0])
    return np.where(norm > 1e-6, head, np.asarray(fallback, float))
