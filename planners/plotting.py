"""Matplotlib helpers that draw on a given ``Axes`` (never pyplot state, never ``show()``).

Lengths in metres in the scenario's frame. Each helper returns the artists it added.
"""

from __future__ import annotations

import numpy as np

from .datatypes import Scenario, Trajectory
from .geometry import car_corners
from .vehicle import VehicleParams

__all__ = [
    "plot_obstacles",
    "plot_region",
    "plot_footprint",
    "plot_start_goal",
    "plot_footprints",
    "plot_coarse_path",
    "plot_scenario",
]

FORWARD_COLOUR = "tab:blue"
BACKWARD_COLOUR = "tab:orange"


def plot_obstacles(ax, scenario: Scenario, color="0.45", **kw):
    """Filled obstacle polygons."""
    return [ax.fill(p[:, 0], p[:, 1], color=color, lw=0, **kw)[0] for p in scenario.obstacles]


def plot_region(ax, scenario: Scenario, color="k", lw=0.8, **kw):
    """The planning region's edge."""
    x0, y0, x1, y1 = scenario.region
    return ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color=color, lw=lw, **kw)


def plot_footprint(ax, pose, vehicle: VehicleParams, color="k", lw=1.0, arrow=True, **kw):
    """The car rectangle at ``pose`` (x, y, theta) with an arrow along its heading."""
    c = car_corners(np.asarray(pose, dtype=float), vehicle)
    c = np.vstack([c, c[:1]])
    arts = ax.plot(c[:, 0], c[:, 1], color=color, lw=lw, **kw)
    if arrow:
        x, y, th = pose
        arts.append(
            ax.annotate(
                "",
                xy=(
                    x + 0.6 * vehicle.wheelbase * np.cos(th),
                    y + 0.6 * vehicle.wheelbase * np.sin(th),
                ),
                xytext=(x, y),
                arrowprops={"arrowstyle": "->", "color": color, "lw": lw},
            )
        )
    return arts


def plot_start_goal(ax, scenario: Scenario, vehicle: VehicleParams, lw=1.2):
    """Start (green) and goal (red) footprints."""
    return plot_footprint(ax, scenario.start.pose, vehicle, "tab:green", lw) + plot_footprint(
        ax, scenario.goal.pose, vehicle, "tab:red", lw
    )


def plot_footprints(
    ax, trajectory: Trajectory | np.ndarray, vehicle: VehicleParams, every: float = 1.0, **kw
):
    """Car rectangles along a trajectory (or poses (M, 3)) about every ``every`` metres."""
    poses = trajectory.poses if isinstance(trajectory, Trajectory) else np.asarray(trajectory)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poses[:, :2], axis=0).T))])
    marks = np.arange(0.0, s[-1] + 1e-9, every) if s[-1] > 0 else np.zeros(1)
    idx = np.unique(np.append(np.searchsorted(s, marks), len(poses) - 1))
    kw.setdefault("color", "0.2")
    kw.setdefault("lw", 0.4)
    kw.setdefault("alpha", 0.6)
    arts = []
    for i in idx:
        arts += plot_footprint(ax, poses[i], vehicle, arrow=False, **kw)
    return arts


def plot_coarse_path(ax, path, lw=1.5, label=True):
    """A :class:`~planners.hybrid_astar.CoarsePath` coloured by gear (forward / backward)."""
    arts = []
    p = path.poses
    seen = set()
    for a, b, gear in path.segments():
        col = FORWARD_COLOUR if gear > 0 else BACKWARD_COLOUR
        name = "forward" if gear > 0 else "backward"
        lab = name if label and name not in seen else None
        seen.add(name)
        arts += ax.plot(p[a : b + 1, 0], p[a : b + 1, 1], color=col, lw=lw, label=lab)
    cusps = list(path.gear_changes)
    if cusps:
        arts.append(ax.scatter(p[cusps, 0], p[cusps, 1], s=12, color="k", zorder=3))
    return arts


def plot_scenario(ax, scenario: Scenario, vehicle: VehicleParams | None = None, title=None):
    """Obstacles, region and start/goal footprints, equal aspect."""
    vehicle = vehicle or VehicleParams()
    arts = plot_obstacles(ax, scenario) + plot_region(ax, scenario)
    arts += plot_start_goal(ax, scenario, vehicle)
    ax.set_aspect("equal")
    if title is not None:
        ax.set_title(title)
    return arts
