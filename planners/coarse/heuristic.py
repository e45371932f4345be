"""The coarse search's heuristics: obstacle-aware grid distances and the Reeds-Shepp length.

The search's heuristic is the larger of an 8-connected grid distance of the rear-axle point P
from the target (:class:`GridHeuristic`, one Dijkstra search per target, cached) and the
obstacle-free Reeds-Shepp length (:func:`rs_heuristic`, evaluated lazily when a node is popped).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..datatypes import Scenario
from ..vehicle import VehicleParams
from .collision import DistanceField
from .config import HybridAStarConfig
from .raster import grid_distances
from .reeds_shepp import rs_length_one

__all__ = ["GridDistance", "GridHeuristic", "rs_heuristic"]


@dataclass(frozen=True, eq=False)
class GridDistance:
    """Grid distances ``h`` (ny, nx) [m] on cells of ``resolution`` from the corner (x0, y0)."""

    h: np.ndarray
    x0: float
    y0: float
    resolution: float
    nx: int
    ny: int

    def __call__(self, p: np.ndarray) -> np.ndarray:
        """The distance at points ``p`` (..., >= 2) (their cell's; clamped to the grid)."""
        ix = ((p[..., 0] - self.x0) / self.resolution).astype(np.int64)
        iy = ((p[..., 1] - self.y0) / self.resolution).astype(np.int64)
        ix = np.minimum(np.maximum(ix, 0), self.nx - 1)
        iy = np.minimum(np.maximum(iy, 0), self.ny - 1)
        return self.h[iy, ix]


class GridHeuristic:
    """Obstacle-aware grid distances from a target, for one scene; cached per (target, root)."""

    def __init__(
        self,
        scenario: Scenario,
        vehicle: VehicleParams,
        field: DistanceField,
        config: HybridAStarConfig,
    ):
        self.region = scenario.region
        self.vehicle = vehicle
        self.field = field
        self.config = config
        self._cache: dict[tuple, GridDistance] = {}

    def grid(self, target: np.ndarray, root: np.ndarray, margin: float) -> GridDistance:
        """Grid distances (m) from the target's reference point P; cached per (target, root).

        Two grids of ``heuristic_resolution`` cells, both searched with Dijkstra from the
        target's cell (8-connected):

        * ``reach``: cells that P may occupy at all. P lies at least ``r_P = min(L_R, L_B/2)``
          inside the body, so a cell is blocked only when no point of it can be that far from
          every obstacle (distance-field upper bound). A root with no finite distance here
          cannot reach the target: the search stops at once with NO_COARSE_PATH.
        * ``guide``: cells where the car fits sideways (clearance at least ``L_B/2 + margin +
          passage_slack`` somewhere in the cell), except near the two ends (within one car
          length), where tight slots must stay open. Gaps the car could only pass in perfect
          alignment do not lure the search. Cells the guide grid does not reach take the
          reach distance plus ``detour_penalty``. This heuristic is not admissible; the search
          is weighted anyway.
        """
        key = (
            tuple(round(float(c), 6) for c in target[:2]),
            tuple(round(float(c), 6) for c in root[:2]),
            round(margin, 6),
        )
        if key in self._cache:
            return self._cache[key]
        cfg, v, fld = self.config, self.vehicle, self.field
        x0, y0, x1, y1 = self.region
        hr = cfg.heuristic_resolution
        nx = max(1, math.ceil((x1 - x0) / hr))
        ny = max(1, math.ceil((y1 - y0) / hr))
        k = max(1, int(round(hr / fld.h)))
        fine = fld.edt
        py, px = ny * k - fine.shape[0], nx * k - fine.shape[1]
        if py > 0 or px > 0:
            fine = np.pad(fine, ((0, max(0, py)), (0, max(0, px))), mode="edge")
        fine = fine[: ny * k, : nx * k]
        dmax = fine.reshape(ny, k, nx, k).max(axis=(1, 3))
        cx = x0 + (np.arange(nx) + 0.5) * hr
        cy = y0 + (np.arange(ny) + 0.5) * hr
        dreg = (
            np.minimum(
                np.minimum(cx[None, :] - x0, x1 - cx[None, :]),
                np.minimum(cy[:, None] - y0, y1 - cy[:, None]),
            )
            + 0.5 * math.sqrt(2.0) * hr
        )
        r_p = min(v.rear_hang, 0.5 * v.width, v.wheelbase + v.front_hang)
        reach_free = np.minimum(dmax + fld.hi_err, dreg) >= r_p
        near = np.zeros((ny, nx), dtype=bool)
        for e in (target, root):
            near |= np.hypot(cx[None, :] - e[0], cy[:, None] - e[1]) <= v.length
        guide_free = reach_free & (
            (np.minimum(dmax, dreg) >= 0.5 * v.width + margin + cfg.passage_slack) | near
        )
        ti = min(nx - 1, max(0, int((target[0] - x0) / hr)))
        tj = min(ny - 1, max(0, int((target[1] - y0) / hr)))
        reach_free[tj, ti] = guide_free[tj, ti] = True
        reach = grid_distances(reach_free, (tj, ti), hr)
        guide = grid_distances(guide_free, (tj, ti), hr)
        ri = min(nx - 1, max(0, int((root[0] - x0) / hr)))
        rj = min(ny - 1, max(0, int((root[1] - y0) / hr)))
        if math.isfinite(guide[rj, ri]):
            h = np.where(np.isfinite(guide), guide, reach + cfg.detour_penalty)
        else:
            h = reach
        out = GridDistance(h, x0, y0, hr, nx, ny)
        self._cache[key] = out
        return out


def rs_heuristic(pose: np.ndarray, target: np.ndarray, radius: float) -> float:
    """The obstacle-free Reeds-Shepp length [m] from ``pose`` to ``target`` at turning radius."""
    return rs_length_one(pose, target, radius)
