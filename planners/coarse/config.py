"""Settings of the coarse search: :class:`HybridAStarConfig` and :class:`SearchDirection`.

Every field is checked on construction with :mod:`planners.validation`, so a bad value fails
with a ``ValueError`` that names ``HybridAStarConfig.<field>``.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace

from ..validation import check_int, check_number, check_type

__all__ = ["SearchDirection", "HybridAStarConfig"]

_OWNER = "HybridAStarConfig"


class SearchDirection(enum.Enum):
    """Which end roots the search: the tighter one (AUTO), the start, or the goal."""

    AUTO = "auto"
    FROM_START = "from_start"
    FROM_GOAL = "from_goal"


@dataclass(frozen=True)
class HybridAStarConfig:
    """Settings of the hybrid A* (lengths in metres, times in seconds).

    Costs are in metres of equivalent forward travel.
    """

    xy_resolution: float = 0.5  # cell size of the search grid [m]
    heading_bins: int = 72  # heading cells over 2 pi (5 degrees)
    step: float = 1.0  # travel of P per motion primitive [m]
    n_steer: int = 5  # steering samples over [-Phi_max, Phi_max] (odd: includes 0)
    reverse_cost: float = 1.0  # multiplier on backward travel (1: the OCP times both alike)
    gear_change_cost: float = 1.5  # per change of direction [m]
    steer_cost: float = 0.1  # per metre of travel at full steer [m/m]
    steer_change_cost: float = 0.3  # per change of steer by Phi_max [m]
    heuristic_weight: float = 3.0  # f = g + w h
    margin: float = 0.05  # growth of the car rectangle in the collision test [m]
    path_step: float = 0.1  # largest travel of P between samples of the output path [m]
    field_resolution: float = 0.1  # cell of the distance field of the pre-test [m]
    heuristic_resolution: float = 0.5  # cell of the 2-D heuristic grid [m]
    passage_slack: float = 0.1  # the 2-D guide needs L_B/2 + margin + this of clearance [m]
    detour_penalty: float = 10.0  # added where only narrower passages lead on [m]
    rs_heuristic_radius: float = math.inf  # Reeds-Shepp heuristic within this distance [m]
    analytic_every: int = 5  # Reeds-Shepp connection tried every k expansions...
    analytic_radius: float = 8.0  # ...and at every expansion within this distance [m]
    analytic_candidates: int = 6  # candidate connections collision-checked per attempt
    analytic_detour: float = 1.3  # ...when the grid distance is at most this times the straight one
    bridge_radius: float = 8.0  # AUTO: connect to the other search's nodes within this [m]
    bridge_candidates: int = 6  # nearest nodes of the other search tried per attempt
    bridge_close: float = 2.5  # ...at every expansion when one is this close in pose [m]
    min_step: float = 0.2  # shortest move kept when a primitive is cut short by an obstacle [m]
    min_stretch: float = 0.3  # Reeds-Shepp connections: shortest stretch beside a gear change [m]
    tight_clearance: float = 0.0  # poses this close to obstacles use fine cells (0: never) [m]
    escape_clearance: float = 0.3  # ...in a rerun after a search from a boxed-in end (0: none)
    escape_margin: float = 0.01  # collision margin of that rerun [m]
    escape_after: int = 300  # ...when the search gave up within this many expansions
    fine_xy_resolution: float = 0.03  # cell size where the car is tight [m]
    fine_heading_bins: int = 1200  # heading cells over 2 pi where the car is tight
    fine_step: float = 0.5  # primitive length where the car is tight [m]
    fine_n_steer: int = 5  # steering samples there
    tight_pull: float = 200.0  # heuristic per metre of clearance missing in tight places
    tight_gear_change_cost: float = 0.3  # gear change cost in tight places [m]
    fine_sample_step: float = 0.02  # their sampling (the shortest move) [m]
    shuffle_moves: int = 14  # moves per back-and-forth sequence out of a tight root
    shuffle_length: float = 2.0  # longest move of such a sequence [m]
    staging_offsets: tuple[float, ...] = (1.5, 3.0, 4.5, 6.0)  # straight approach lengths [m]
    time_budget: float = 5.0  # wall-clock limit of one search [s]
    max_expansions: int = 100_000
    direction: SearchDirection = SearchDirection.AUTO
    # deprecated: 0 disables the post-processing; any positive value leaves it on (it is
    # bounded by `shortcut_evaluations`, never by the clock, so that it is deterministic)
    shortcut_time: float = 0.15
    shortcut_max_cusps: int = 80  # Reeds-Shepp shortcuts on paths with at most this many cusps
    shortcut_evaluations: int = 600  # Reeds-Shepp shortcut trials after a search (0: none)
    shortcut_window: int = 40  # a shortcut reaches at most this many knots ahead
    shortcut_candidates: int = 64  # most-saving Reeds-Shepp words collision-checked per knot
    shortcut_spacing: float = 1.0  # merging: knots every this much travel, and the cusps [m]
    smooth_spacing: float = 0.0  # smoothing: the same (0: only at cusps and steering changes)
    shortcut_passes: int = 3  # sweeps that merge gear changes, while they find any
    smooth_passes: int = 2  # then sweeps that shorten and smooth, while they improve
    shortcut_reach: float = 40.0  # a shortcut replaces at most this much travel [m]
    shortcut_min_saving: float = 0.05  # ...and saves at least this much cost [m]
    smooth_steering: bool = True  # knots at the steering changes too
    solo_expansions: int = 150  # AUTO: expansions from the tighter end before the other joins
    slice_expansions: int = 10  # expansions per turn when both directions run

    def __post_init__(self) -> None:
        check_number(_OWNER, "xy_resolution", self.xy_resolution, lo=0, lo_open=True)
        check_int(_OWNER, "heading_bins", self.heading_bins, lo=4)
        check_number(_OWNER, "step", self.step, lo=0, lo_open=True)
        check_int(_OWNER, "n_steer", self.n_steer, lo=1)
        check_number(_OWNER, "reverse_cost", self.reverse_cost, lo=1.0)
        check_number(_OWNER, "gear_change_cost", self.gear_change_cost, lo=0.0)
        check_number(_OWNER, "steer_cost", self.steer_cost, lo=0.0)
        check_number(_OWNER, "steer_change_cost", self.steer_change_cost, lo=0.0)
        check_number(_OWNER, "heuristic_weight", self.heuristic_weight, lo=1.0)
        check_number(_OWNER, "margin", self.margin, lo=0, lo_open=True)
        check_number(_OWNER, "path_step", self.path_step, lo=0, lo_open=True)
        check_number(_OWNER, "field_resolution", self.field_resolution, lo=0, lo_open=True)
        check_number(_OWNER, "heuristic_resolution", self.heuristic_resolution, lo=0, lo_open=True)
        check_number(_OWNER, "passage_slack", self.passage_slack, lo=0.0)
        check_number(_OWNER, "detour_penalty", self.detour_penalty, lo=0.0)
        if self.rs_heuristic_radius != math.inf:  # inf: everywhere
            check_number(_OWNER, "rs_heuristic_radius", self.rs_heuristic_radius, lo=0.0)
        check_int(_OWNER, "analytic_every", self.analytic_every, lo=1)
        check_number(_OWNER, "analytic_radius", self.analytic_radius, lo=0.0)
        check_int(_OWNER, "analytic_candidates", self.analytic_candidates, lo=1)
        check_number(_OWNER, "analytic_detour", self.analytic_detour, lo=1.0)
        check_number(_OWNER, "bridge_radius", self.bridge_radius, lo=0.0)
        check_int(_OWNER, "bridge_candidates", self.bridge_candidates, lo=1)
        check_number(_OWNER, "bridge_close", self.bridge_close, lo=0.0)
        check_number(_OWNER, "min_step", self.min_step, lo=0, lo_open=True)
        check_number(_OWNER, "min_stretch", self.min_stretch, lo=0.0)
        check_number(_OWNER, "tight_clearance", self.tight_clearance, lo=0.0)
        check_number(_OWNER, "escape_clearance", self.escape_clearance, lo=0.0)
        check_number(_OWNER, "escape_margin", self.escape_margin, lo=0, lo_open=True)
        check_int(_OWNER, "escape_after", self.escape_after, lo=0)
        check_number(_OWNER, "fine_xy_resolution", self.fine_xy_resolution, lo=0, lo_open=True)
        check_int(_OWNER, "fine_heading_bins", self.fine_heading_bins, lo=4)
        check_number(_OWNER, "fine_step", self.fine_step, lo=0, lo_open=True)
        check_int(_OWNER, "fine_n_steer", self.fine_n_steer, lo=1)
        check_number(_OWNER, "tight_pull", self.tight_pull, lo=0.0)
        check_number(_OWNER, "tight_gear_change_cost", self.tight_gear_change_cost, lo=0.0)
        check_number(_OWNER, "fine_sample_step", self.fine_sample_step, lo=0, lo_open=True)
        check_int(_OWNER, "shuffle_moves", self.shuffle_moves, lo=0)
        check_number(_OWNER, "shuffle_length", self.shuffle_length, lo=0, lo_open=True)
        check_number(_OWNER, "time_budget", self.time_budget, lo=0, lo_open=True)
        check_int(_OWNER, "max_expansions", self.max_expansions, lo=1)
        check_int(_OWNER, "solo_expansions", self.solo_expansions, lo=0)
        check_number(_OWNER, "shortcut_time", self.shortcut_time, lo=0.0)
        check_int(_OWNER, "shortcut_max_cusps", self.shortcut_max_cusps, lo=0)
        check_int(_OWNER, "shortcut_evaluations", self.shortcut_evaluations, lo=0)
        check_int(_OWNER, "shortcut_window", self.shortcut_window, lo=2)
        check_int(_OWNER, "shortcut_candidates", self.shortcut_candidates, lo=1)
        check_number(_OWNER, "shortcut_spacing", self.shortcut_spacing, lo=0.0)
        check_number(_OWNER, "smooth_spacing", self.smooth_spacing, lo=0.0)
        check_int(_OWNER, "shortcut_passes", self.shortcut_passes, lo=0)
        check_int(_OWNER, "smooth_passes", self.smooth_passes, lo=0)
        check_number(_OWNER, "shortcut_reach", self.shortcut_reach, lo=0, lo_open=True)
        check_number(_OWNER, "shortcut_min_saving", self.shortcut_min_saving, lo=0.0)
        check_type(_OWNER, "smooth_steering", self.smooth_steering, bool)
        check_int(_OWNER, "slice_expansions", self.slice_expansions, lo=1)
        if self.n_steer % 2 == 0:
            raise ValueError(
                f"HybridAStarConfig.n_steer must be odd (straight included), got {self.n_steer}"
            )
        if self.step < math.sqrt(2.0) * self.xy_resolution:
            raise ValueError(
                f"HybridAStarConfig.step ({self.step}) must be at least sqrt(2) * xy_resolution "
                f"({math.sqrt(2.0) * self.xy_resolution:.3f}) so that every primitive leaves its cell"
            )
        offs = tuple(
            check_number(_OWNER, "staging_offsets", v, lo=0, lo_open=True)
            for v in self.staging_offsets
        )
        object.__setattr__(self, "staging_offsets", offs)
        check_type(_OWNER, "direction", self.direction, SearchDirection)

    def with_(self, **changes) -> HybridAStarConfig:
        return replace(self, **changes)
