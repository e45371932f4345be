"""Matplotlib rendering of TunnelPark scenes on a ``Figure`` with the Agg canvas.

No pyplot state is touched: :class:`Renderer` owns a :class:`matplotlib.figure.Figure` drawn
by :class:`matplotlib.backends.backend_agg.FigureCanvasAgg`; ``draw`` returns an H x W x 3
uint8 frame (``render_mode="rgb_array"``, so ``gymnasium.wrappers.RecordVideo`` works). In
``"human"`` mode the same figure is shown in a window of the interactive matplotlib backend
(created through the backend module, without pyplot); under a non-interactive backend
(headless) nothing is shown and a warning says so once.

:func:`draw_scene` is the plotting helper: it takes an ``Axes`` and never calls ``show``.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

from planners.datatypes import Scenario, Trajectory, Tunnel
from planners.geometry import car_corners
from planners.vehicle import VehicleParams

__all__ = ["Renderer", "draw_scene"]

_OBSTACLE = "#555555"
_GOAL = "#2e8b57"
_CAR = "#1f5fbf"
_RAY = "#e0a020"
_PLAN = "#c0392b"
_TUNNEL = "#8e44ad"


def draw_scene(
    ax,
    scenario: Scenario,
    vehicle: VehicleParams,
    state: np.ndarray | None = None,
    rays: np.ndarray | None = None,
    trajectory: Trajectory | None = None,
    tunnels: tuple[Tunnel, ...] = (),
) -> None:
    """Draw a scenario (region, obstacles, start and goal footprints) and optional extras.

    ``state`` [x, y, theta, ...] draws the car; ``rays`` (n, 2, 2) lidar segments;
    ``trajectory`` the path of P and a few footprints; ``tunnels`` their boxes. All in metres.
    """
    from matplotlib.collections import LineCollection, PolyCollection
    from matplotlib.patches import Polygon, Rectangle

    x0, y0, x1, y1 = scenario.region
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="black", lw=1.5))
    if scenario.obstacles:
        ax.add_collection(
            PolyCollection(
                list(scenario.obstacles), facecolors=_OBSTACLE, edgecolors="black", lw=0.5
            )
        )
    goal = car_corners(scenario.goal.pose, vehicle)
    ax.add_patch(Polygon(goal, closed=True, fill=False, ec=_GOAL, lw=1.5, ls="--"))
    ax.plot(*scenario.goal.pose[:2], marker="x", color=_GOAL, ms=6)
    start = car_corners(scenario.start.pose, vehicle)
    ax.add_patch(Polygon(start, closed=True, fill=False, ec="#888888", lw=0.8, ls=":"))
    for tn in tunnels:
        ax.add_collection(
            PolyCollection(
                list(tn.vertices), facecolors="none", edgecolors=_TUNNEL, lw=0.4, alpha=0.6
            )
        )
    if trajectory is not None:
        ax.plot(trajectory.x, trajectory.y, color=_PLAN, lw=1.2)
        idx = np.linspace(0, len(trajectory) - 1, min(len(trajectory), 12)).astype(int)
        ax.add_collection(
            PolyCollection(
                list(car_corners(trajectory.poses[idx], vehicle)),
                facecolors="none",
                edgecolors=_PLAN,
                lw=0.5,
                alpha=0.5,
            )
        )
    if rays is not None and len(rays):
        ax.add_collection(LineCollection(list(rays), colors=_RAY, lw=0.6, alpha=0.7))
    if state is not None:
        ax.add_patch(
            Polygon(
                car_corners(np.asarray(state)[:3], vehicle),
                closed=True,
                fc=_CAR,
                ec="black",
                lw=0.8,
                alpha=0.85,
            )
        )
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")


class Renderer:
    """Frames of the env: a Figure of ``size`` = (width, height) pixels on an Agg canvas.

    The static part (region, obstacles, goal, overlays) is drawn once per scenario; every frame
    moves the car and the lidar rays.
    """

    def __init__(self, size: tuple[int, int] = (480, 480), human: bool = False, dpi: int = 100):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.size = (int(size[0]), int(size[1]))
        self.dpi = dpi
        self.fig = Figure(figsize=(self.size[0] / dpi, self.size[1] / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0.0, 0.0, 1.0, 1.0))
        self.human = human
        self._manager = None
        self._warned = False
        self._key: tuple | None = None
        self._car = None
        self._rays = None
        self._text = None

    def _setup(self, scenario: Scenario, vehicle: VehicleParams, overlay: Mapping[str, Any]):
        from matplotlib.collections import LineCollection
        from matplotlib.patches import Polygon

        ax = self.ax
        ax.clear()
        ax.set_axis_off()
        draw_scene(
            ax,
            scenario,
            vehicle,
            trajectory=overlay.get("trajectory"),
            tunnels=tuple(overlay.get("tunnels", ())),
        )
        x0, y0, x1, y1 = scenario.region
        # fill the frame: widen the shorter side of the view to the figure's aspect
        w, h = x1 - x0, y1 - y0
        aspect = self.size[0] / self.size[1]
        if w / h < aspect:
            pad = (h * aspect - w) / 2.0
            ax.set_xlim(x0 - pad, x1 + pad)
            ax.set_ylim(y0, y1)
        else:
            pad = (w / aspect - h) / 2.0
            ax.set_xlim(x0, x1)
            ax.set_ylim(y0 - pad, y1 + pad)
        ax.set_aspect("equal", adjustable="datalim")
        self._car = Polygon(np.zeros((4, 2)), closed=True, fc=_CAR, ec="black", lw=0.8, alpha=0.85)
        ax.add_patch(self._car)
        self._rays = LineCollection([], colors=_RAY, lw=0.6, alpha=0.7)
        ax.add_collection(self._rays)
        self._text = ax.text(
            0.01,
            0.99,
            "",
            transform=ax.transAxes,
            va="top",
            ha="left",
            fontsize=8,
            family="monospace",
        )
        label = overlay.get("label", "")
        if label:
            ax.text(0.99, 0.99, label, transform=ax.transAxes, va="top", ha="right", fontsize=8)

    def draw(
        self,
        scenario: Scenario,
        vehicle: VehicleParams,
        state: np.ndarray,
        rays: np.ndarray | None = None,
        t: float = 0.0,
        overlay: Mapping[str, Any] | None = None,
    ) -> np.ndarray:
        """The frame (H, W, 3) uint8 of the car at ``state`` [x, y, theta, v, phi]."""
        overlay = overlay or {}
        key = (
            id(scenario),
            id(vehicle),
            id(overlay.get("trajectory")),
            len(overlay.get("tunnels", ())),
        )
        if key != self._key:
            self._setup(scenario, vehicle, overlay)
            self._key = key
        self._car.set_xy(car_corners(np.asarray(state, dtype=float)[:3], vehicle))
        self._rays.set_segments([] if rays is None else list(rays))
        self._text.set_text(
            f"t={t:5.1f}s  v={state[3]:+.2f}m/s  phi={state[4]:+.2f}rad\n{scenario.name}"
        )
        self.canvas.draw()
        buf = np.asarray(self.canvas.buffer_rgba())
        return np.ascontiguousarray(buf[..., :3])

    def show(self) -> None:
        """Show the last frame in a window of the interactive backend (human mode)."""
        import matplotlib

        if self._manager is None:
            from matplotlib.backends import backend_registry

            backend = matplotlib.get_backend()
            module = backend_registry.load_backend_module(backend)
            canvas_class = getattr(module, "FigureCanvas", None)
            interactive = canvas_class is not None and getattr(
                canvas_class, "required_interactive_framework", None
            )
            if not interactive:
                if not self._warned:
                    warnings.warn(
                        f"render_mode='human' needs an interactive matplotlib backend; "
                        f"{backend!r} shows nothing (set MPLBACKEND, e.g. to 'TkAgg')",
                        stacklevel=3,
                    )
                    self._warned = True
                return
            self._manager = module.new_figure_manager_given_figure(1, self.fig)
            self._manager.show()
        self.fig.canvas.draw_idle()
        self.fig.canvas.flush_events()

    def close(self) -> None:
        if self._manager is not None:
            try:
                self._manager.destroy()
            except Exception:  # the window may already be gone
                pass
            self._manager = None
