"""The first plan of an episode and the adoption of plans: plan for the planning car, lay the
plan on the env's grid, certify its closed loop, and make it again denser or with more
clearance where the closed loop would not stay clear.

:class:`FirstPlan` is one of the pieces of :class:`tunnelpark_gym.expert.tracker.Tracker`; it
reads the tracker's ``base`` (the env), ``config`` and ``session`` and sets its ``ref``,
``result``, ``margin``, ``failed``, ``predicted_safe``, ``certified`` and ``checked_dev``.
"""

from __future__ import annotations

import math

import numpy as np

from planners.datatypes import Configuration, PlanResult
from planners.session import PlannerConfig

from .reference import Reference

__all__ = ["FirstPlan"]


class FirstPlan:
    """Planning an episode and adopting plans (see the module docstring)."""

    def _plan_episode(self, state: np.ndarray, t: float) -> None:
        """Plan the episode from ``state`` at env time ``t``: the first of ``plan_margins``
        whose plan succeeds (its coarse path reused for the next margins), adopted when its
        closed loop is certified, else made again densely (:meth:`_dense_retry`)."""
        scen = self.session.scenario
        start = None
        if not np.allclose(state, scen.start.state, atol=1e-9):
            start = Configuration(*state)
        cfg = self.config
        pveh = cfg.planning_vehicle(self.base.vehicle)
        res = None
        for extra in cfg.plan_margins:  # the first margin whose plan succeeds
            pc = cfg.planner_for_margin(extra)
            if res is None or res.coarse is None or cfg.coarse_margins:
                res = self.session.plan(pveh, pc, start=start)
            else:  # the same coarse path (the hybrid A* search is deterministic)
                res = self._reoptimise(start, res, pc, "margin")
            if res.success:
                break
        self.margin = extra
        self.result = res
        if not res.success:
            self.failed = True
            return
        best = self._commit(res.trajectory, t, res.tunnels, "plan", state)
        if best is not None and cfg.dense_retry:
            # the closed loop would not stay clear of this plan: plan again on twice the elements
            # (the Euler chords' headings then differ half as much from the smooth car's) and
            # with each of retry_margins of clearance in the tunnels and the exact check
            for margin in cfg.retry_margins:
                res2 = self._dense_retry(start, res, extra + margin)
                if res2.success:
                    best2 = self._commit(res2.trajectory, t, res2.tunnels, "plan (dense)", state)
                    if best2 is None:
                        self.result = res2
                        return
        if best is not None:  # nothing better: track it and say so
            self._adopt(best)

    def _dense_retry(self, start, res: PlanResult, margin: float | None = None) -> PlanResult:
        """The plan again with :meth:`ExpertConfig.retry_planner_for`'s optimiser (twice the
        elements, ``margin`` of clearance, default the first of ``retry_margins``) from the
        first plan's own coarse stage (:meth:`planners.session.PlanningSession.reoptimise`: the
        hybrid A* search is not run again), with the planner's whole time budget of its own.
        ``start``: the state planned from (a ``Configuration``, a ``Scenario`` whose start it
        is, or None for the scene's start). Returns a PlanResult whose times add up both
        calls."""
        cfg = self.config
        dense = cfg.retry_planner_for(cfg.retry_margins[0] if margin is None else margin)
        return self._reoptimise(start, res, dense, "dense_retry")

    def _reoptimise(self, start, res: PlanResult, pc: PlannerConfig, name: str) -> PlanResult:
        """``res``'s coarse path optimised again with the settings ``pc`` for the planning car
        (:meth:`planners.session.PlanningSession.reoptimise`; ``start`` as in
        :meth:`_dense_retry`)."""
        if start is self.session.scenario:
            start = None
        elif start is not None and not isinstance(start, Configuration):
            start = start.start  # a task (a Scenario): its start
        pveh = self.config.planning_vehicle(self.base.vehicle)
        return self.session.reoptimise(res, pveh, pc, start=start, name=name)

    def _commit(self, traj, t0: float, tunnels, source: str, state) -> Reference | None:
        """Adopt ``traj`` if the tracker's predicted closed loop from ``state`` on one of the
        reference variants stays clear and parks; else return the safest variant (not adopted)."""
        cfg = self.config
        best, best_clear = None, -math.inf
        for variant in cfg.references:
            ref = Reference.build(
                traj, t0, self.base.dt, self.base.vehicle, cfg, tunnels, source, variant
            )
            if not cfg.check_execution:
                self._adopt(ref, True)
                return None
            ok, clearance = self.predict_execution(ref, state, t0)
            if ok:
                self._adopt(ref, True)
                return None
            if clearance > best_clear:
                best, best_clear = ref, clearance
        return best

    def _adopt(self, ref: Reference, safe: bool = False) -> None:
        """Follow ``ref`` from now on (``safe``: its last prediction certified it) and draw it."""
        self.ref = ref
        self.checked_dev = 0.0
        self.predicted_safe = safe
        self.certified = self._prediction if safe else None
        self.base.set_overlay(
            trajectory=ref.trajectory, tunnels=ref.tunnels, label=f"planner expert ({ref.source})"
        )
