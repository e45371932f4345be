"""The coarse search (Section III-B of the paper, step 1): :class:`HybridAStar` and
:func:`hybrid_astar`.

One planner per scene (it caches the obstacle map, the distance field and the grid
heuristics). A search checks both ends, picks the margin, runs one or two
:class:`~planners.coarse.search.RootedSearch` es (interleaved, the tighter end first), reruns
with fine cells when a root is boxed in, and post-processes the path found with Reeds-Shepp
shortcuts (:class:`~planners.coarse.shortcut.Shortcutter`). The package docstring
(:mod:`planners.coarse`) describes the method.
"""

from __future__ import annotations

import time

import numpy as np

from ..datatypes import PlanStatus, Scenario, wrap_angle
from ..geometry import obstacle_map
from ..validation import check_type
from ..vehicle import VehicleParams
from .analytic import AnalyticExpansion
from .collision import CarChecker, DistanceField
from .config import HybridAStarConfig, SearchDirection
from .heuristic import GridHeuristic
from .path import SearchResult
from .primitives import sample_step
from .search import RootedSearch, Tree
from .shortcut import Shortcutter

__all__ = ["HybridAStar", "hybrid_astar"]


class HybridAStar:
    """Hybrid A* over one scenario's obstacles; reuse it for several searches (caches heuristics).

    ``scenario`` should be in a local frame (coordinates of moderate size): see
    :meth:`Scenario.to_local`. :meth:`search` plans from ``scenario.start`` to
    ``scenario.goal`` (or given poses). After a search, ``last_tree`` holds the poses of every
    node it generated (for plots).
    """

    def __init__(
        self,
        scenario: Scenario,
        vehicle: VehicleParams | None = None,
        config: HybridAStarConfig | None = None,
    ):
        self.scenario = scenario
        self.vehicle = vehicle or VehicleParams()
        cfg = config or HybridAStarConfig()
        check_type("HybridAStar", "config", cfg, HybridAStarConfig)
        check_type("HybridAStar", "vehicle", self.vehicle, VehicleParams)
        self.omap = obstacle_map(scenario)
        self.field = DistanceField(scenario, cfg.field_resolution)
        self.radius = self.vehicle.min_turn_radius
        self.heuristic = GridHeuristic(scenario, self.vehicle, self.field, cfg)
        self.analytic = AnalyticExpansion(cfg, self.vehicle, self.radius)
        self.shortcuts = Shortcutter(cfg, self.vehicle, self.omap, self.field, self.radius)
        self.config = cfg
        self.last_tree = np.zeros((0, 3))
        self.last_trees: dict[bool, np.ndarray] = {}

    @property
    def config(self) -> HybridAStarConfig:
        """The settings; assigning new ones hands them to the heuristic, the analytic expansion
        and the shortcuts too (the distance field keeps its resolution, the grid cache its
        entries)."""
        return self._config

    @config.setter
    def config(self, cfg: HybridAStarConfig) -> None:
        check_type("HybridAStar", "config", cfg, HybridAStarConfig)
        self._config = cfg
        self.heuristic.config = self.analytic.config = self.shortcuts.config = cfg

    def search(self, start=None, goal=None, deadline: float | None = None) -> SearchResult:
        """Plan from ``start`` to ``goal`` (poses (3,); default the scenario's).

        ``deadline`` is an absolute ``time.perf_counter()`` value; the search also stops after
        ``config.time_budget`` seconds. An infeasible task is not an exception: the outcome is
        in :class:`SearchResult` (START_IN_COLLISION, GOAL_IN_COLLISION, NO_COARSE_PATH,
        TIMEOUT).
        """
        t0 = time.perf_counter()
        cfg, v = self.config, self.vehicle
        budget_end = t0 + cfg.time_budget
        deadline = budget_end if deadline is None else min(deadline, budget_end)
        start = np.asarray(self.scenario.start.pose if start is None else start, dtype=float)
        goal = np.asarray(self.scenario.goal.pose if goal is None else goal, dtype=float)
        for name, p in (("start", start), ("goal", goal)):
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise ValueError(f"{name} must be a finite pose (x, y, theta), got {p!r}")
        if np.allclose(start[:2], goal[:2], rtol=0.0, atol=1e-9) and (
            abs(float(wrap_angle(start[2] - goal[2]))) <= 1e-9
        ):
            # no motion to search for (planners.pipeline.plan answers this case itself)
            return SearchResult(
                PlanStatus.NO_COARSE_PATH, None, 0, "the goal pose is the start pose"
            )
        ends = np.stack([start, goal])
        hit = self.omap.collides(ends, v)
        if hit[0]:
            return SearchResult(PlanStatus.START_IN_COLLISION, None, 0, "the start pose collides")
        if hit[1]:
            return SearchResult(PlanStatus.GOAL_IN_COLLISION, None, 0, "the goal pose collides")
        clear = self.omap.clearance(ends, v)
        margin = min(cfg.margin, 0.5 * float(clear.min()))
        if margin <= 1e-6:
            return SearchResult(
                PlanStatus.NO_COARSE_PATH,
                None,
                0,
                f"an end pose touches an obstacle (clearance {float(clear.min()):.2e} m)",
            )
        if cfg.direction is SearchDirection.FROM_START:
            order = [False]
        elif cfg.direction is SearchDirection.FROM_GOAL:
            order = [True]
        else:  # the tighter end first, the other joins after `solo_expansions`
            first = bool(clear[1] < clear[0])
            order = [first, not first]
        ds = sample_step(v, margin, cfg.path_step)
        checker = CarChecker(self.omap, self.field, v, margin)
        trees: dict[bool, Tree] = {}

        def make_run(fg: bool, run_cfg: HybridAStarConfig, chk: CarChecker, run_ds: float):
            rooted = RootedSearch(
                start=start,
                goal=goal,
                from_goal=fg,
                root_clear=float(clear[1] if fg else clear[0]),
                checker=chk,
                ds=run_ds,
                deadline=deadline,
                trees=trees,
                config=run_cfg,
                vehicle=v,
                omap=self.omap,
                heuristic=self.heuristic,
                analytic=self.analytic,
            )
            return rooted, rooted.run()

        runs = [(*make_run(fg, cfg, checker, ds), fg, False) for fg in order]
        active = [runs[0]]
        pending = runs[1:]
        escape = None  # an escape run has the machine to itself while it lasts
        done: list[SearchResult] = []
        total = 0
        while active or escape is not None:
            for entry in [escape] if escape is not None else list(active):
                rooted, run, fg, is_escape = entry
                try:
                    n = next(run)
                except StopIteration as stop:
                    result = stop.value
                    if rooted.node_poses is not None:
                        self.last_tree = rooted.node_poses
                    if result.success:
                        result = self._postprocess(result, deadline)
                    if result.success or result.status is PlanStatus.TIMEOUT:
                        return self._merge(result, done, checker, t0, trees)
                    done.append(result)
                    if is_escape:
                        escape = None
                        continue
                    active.remove(entry)
                    if (
                        cfg.escape_clearance > 0
                        and result.info.get("reason") == "exhausted"
                        and result.expansions <= cfg.escape_after
                        and cfg.tight_clearance < cfg.escape_clearance
                    ):
                        # the root is boxed in at the normal resolution: search again with
                        # fine cells and short moves where the car is tight
                        e_cfg = cfg.with_(
                            tight_clearance=cfg.escape_clearance,
                            margin=min(cfg.margin, cfg.escape_margin),
                        )
                        e_margin = min(e_cfg.margin, 0.5 * float(clear.min()))
                        e_chk = CarChecker(self.omap, self.field, v, e_margin)
                        e_ds = sample_step(v, e_margin, cfg.path_step)
                        escape = (*make_run(fg, e_cfg, e_chk, e_ds), fg, True)
                    continue
                total += n
            if pending and (total >= cfg.solo_expansions or not active):
                active.append(pending.pop(0))
        best = done[0]
        return self._merge(best, done[1:], checker, t0, trees)

    def _merge(self, result: SearchResult, others, checker, t0, trees=None) -> SearchResult:
        if trees:
            self.last_trees = {fg: t.poses[: t.count].copy() for fg, t in trees.items()}
        info = dict(result.info)
        info.update(
            expansions=result.expansions + sum(o.expansions for o in others),
            poses_checked=checker.n_checked,
            exact_checks=checker.n_exact,
            search_time=time.perf_counter() - t0,
        )
        return SearchResult(result.status, result.path, info["expansions"], result.message, info)

    def _postprocess(self, result: SearchResult, deadline: float) -> SearchResult:
        """Reeds-Shepp shortcuts on a found path (see :meth:`Shortcutter.postprocess`)."""
        return self.shortcuts.postprocess(result, deadline)


def hybrid_astar(
    scenario: Scenario,
    vehicle: VehicleParams | None = None,
    config: HybridAStarConfig | None = None,
    deadline: float | None = None,
) -> SearchResult:
    """One search from ``scenario.start`` to ``scenario.goal`` (see :class:`HybridAStar`)."""
    return HybridAStar(scenario, vehicle, config).search(deadline=deadline)
