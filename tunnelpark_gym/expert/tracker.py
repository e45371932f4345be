"""The expert's per-env state and its decision loop: one :class:`Tracker` per env.

A tracker recognises a new episode, plans it (:mod:`tunnelpark_gym.expert.planning`), and
answers each step with ``u = u_ff - K (s - s_ref)`` on its reference; off the plan it predicts
its closed loop (:mod:`tunnelpark_gym.expert.prediction`) and re-solves along the ladder of
:mod:`tunnelpark_gym.expert.rungs`. It reads the env (``env.unwrapped``) only through its public
attributes: ``scenario``, ``state``, ``time``, ``vehicle``, ``dt``, ``substeps``,
``success_criteria``, ``control_to_action`` and ``set_overlay``.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from planners.datatypes import PlanResult, Scenario
from planners.session import CarChecker, ObstacleMap, PlanningSession

from .config import PLAN_STATUS_CODES, REPLAN_RUNGS, ExpertConfig
from .planning import FirstPlan
from .prediction import ClosedLoop
from .reference import Reference
from .rungs import Rungs

__all__ = ["Tracker"]


class Tracker(FirstPlan, Rungs, ClosedLoop):
    """The expert's state for one env: the current reference, its episode and counters.

    ``env``: the env as given (any wrappers), ``base``: ``env.unwrapped``; ``session``: the
    episode's :class:`planners.session.PlanningSession` (None before the first decision);
    ``ref``: the :class:`Reference` followed; ``result``: the episode's first plan; ``info``:
    what the last decision did (see :class:`tunnelpark_gym.expert.PlannerExpert`).
    """

    def __init__(self, env, config: ExpertConfig):
        self.env = env
        self.base = env.unwrapped
        self.config = config
        self.scenario: Scenario | None = None
        self.session: PlanningSession | None = None
        self.ref: Reference | None = None
        self.result: PlanResult | None = None
        self.failed = False
        self.last_t: float | None = None
        self.last_state: np.ndarray | None = None
        self.last_action: np.ndarray | None = None
        self.cooldown = 0
        self.n_replans = 0
        self.n_replan_failures = 0
        self.rung_counts = dict.fromkeys(REPLAN_RUNGS, 0)
        self.margin = 0.0  # the first plan's extra clearance (of plan_margins)
        self.predicted_safe = False
        self.attempts: list[tuple[str, str, float]] = []
        self.checked_dev = 0.0
        #: whether the last re-solve found that no braking manoeuvre stays clear
        self.doomed = False
        #: the last accepted closed-loop prediction: (env time of its first state, states)
        self.certified: tuple[float, np.ndarray] | None = None
        self._prediction: tuple[float, np.ndarray] | None = None
        self.info: dict[str, Any] = {}

    @property
    def omap(self) -> ObstacleMap | None:
        """The episode's obstacle map (the session's; None before the first decision)."""
        return None if self.session is None else self.session.omap

    def checker(self) -> CarChecker:
        """The exact car rectangle's pre-test on this episode's distance field (built once)."""
        return self.session.checker(0.0, self.base.vehicle)

    # ---------------------------------------------------------------- episode
    def _new_episode(self, scen: Scenario, state: np.ndarray, t: float) -> None:
        """Forget the last episode and plan ``scen`` from ``state`` at env time ``t``."""
        self.scenario = scen
        self.session = PlanningSession(scen, self.base.vehicle)
        self.ref = None
        self.result = None
        self.failed = False
        self.predicted_safe = False
        self.certified = None
        self.cooldown = 0
        self.n_replans = 0
        self.n_replan_failures = 0
        self.rung_counts = dict.fromkeys(REPLAN_RUNGS, 0)
        self._plan_episode(state, t)

    # ---------------------------------------------------------------- decision
    def _is_new_episode(self, scen: Scenario, state: np.ndarray, t: float, start: bool) -> bool:
        """A new scenario object, time running backwards, a different state at the same time,
        or a flagged episode start at t = 0 off the current reference's start."""
        same_t = self.last_t is not None and abs(t - self.last_t) < 1e-9
        same_state = self.last_state is not None and np.array_equal(state, self.last_state)
        new = (
            self.scenario is not scen
            or self.last_t is None
            or t < self.last_t - 1e-9
            or (same_t and not same_state)
        )
        if not new and start and t < 1e-9 and self.ref is not None:
            new = self.ref.t0 != 0.0 or not np.allclose(self.ref.states[0], state)
        return new

    def decide(self, episode_start: bool) -> np.ndarray:
        """The normalised action for the env's current state (planning or re-solving first
        where needed); :attr:`info` says what was done."""
        t_start = time.perf_counter()
        base = self.base
        scen = base.scenario
        state = base.state
        t = float(base.time)
        same_t = self.last_t is not None and abs(t - self.last_t) < 1e-9
        same_state = self.last_state is not None and np.array_equal(state, self.last_state)
        if same_t and same_state and self.last_action is not None and self.scenario is scen:
            return self.last_action  # the same query again
        decision = "track"
        rung = None
        if self._is_new_episode(scen, state, t, episode_start):
            self._new_episode(scen, state, t)
            decision = "plan"
        if self.failed:
            action = self._brake(state)
            decision = "failed"
            self.info = self._info(decision, None, math.nan, math.nan, 0)
        else:
            action, decision, rung = self._track(state, t, decision)
        self.info["decision_time"] = time.perf_counter() - t_start
        self.last_t, self.last_state, self.last_action = t, state, action
        return action

    def _track(self, state: np.ndarray, t: float, decision: str):
        """One tracking step on the reference: check or re-solve where the car is off it, then
        the feed-forward with LQR feedback. Returns (action, decision, rung)."""
        cfg = self.config
        rung = None
        ref = self.ref
        j, err, pos_err = self._error(state, t)
        lim_p, lim_h, lim_v = cfg.thresholds
        # where an accepted prediction has the car, that prediction (checked clear and
        # parking) still holds: nothing to check or re-solve, however far from the plan
        active = cfg.feedback != "none" and decision == "track" and not self.on_certified(state, t)
        off = active and (pos_err > lim_p or abs(err[2]) > lim_h or abs(err[3]) > lim_v)
        # a smaller deviation: will the tracker still park clear from here? (checked again
        # when the deviation has grown by check_growth)
        dev = max(pos_err / cfg.check_position, abs(err[2]) / cfg.check_heading)
        checked = False
        if active and not off and cfg.check_execution and dev > max(1.0, self.checked_dev):
            decision = "check"
            self.checked_dev = dev * cfg.check_growth
            checked = True
            off = not self.predict_execution(ref, state, t, clearance=False)[0]
            if not off:
                self.certified = self._prediction
        if off and self.cooldown <= 0:
            # a failed check has just predicted the plan as it is: no "keep" rung again
            skip = ("keep",) if checked else ()
            rung = self.replan(state, t, tuple(r for r in cfg.rungs if r not in skip))
            decision = "replan"
            if rung is not None:
                ref = self.ref
                j, err, pos_err = self._error(state, t)
            else:
                self.cooldown = cfg.replan_cooldown
        elif self.cooldown > 0:
            self.cooldown -= 1
        u = ref.controls[j].copy()
        if ref.gains is not None:
            u -= ref.gains[j] @ err
        action = self.base.control_to_action(u)
        self.info = self._info(decision, rung, pos_err, abs(err[2]), j)
        return action, decision, rung

    def _error(self, state: np.ndarray, t: float) -> tuple[int, np.ndarray, float]:
        """(reference step, state error with the heading wrapped, position error of P in m)."""
        ref = self.ref
        j = ref.index(t)
        err = state - ref.states[j]
        err[2] = (err[2] + math.pi) % (2.0 * math.pi) - math.pi
        return j, err, math.hypot(err[0], err[1])

    def _brake(self, state: np.ndarray) -> np.ndarray:
        v = float(state[3])
        a = -math.copysign(min(abs(v) / self.base.dt, self.base.vehicle.a_max), v) if v else 0.0
        return self.base.control_to_action(np.array([a, 0.0]))

    def _info(self, decision, rung, pos_err, head_err, j) -> dict[str, Any]:
        res = self.result
        status = "none" if res is None else res.status.value
        return {
            "decision": decision,
            "rung": rung,
            "plan_status": status,
            "plan_status_code": PLAN_STATUS_CODES.get(status, -1),
            "planned_tf": math.nan if res is None or res.tf is None else float(res.tf),
            "plan_time": math.nan if res is None else float(res.times.get("total", math.nan)),
            "plan_margin": float(self.margin),
            "expert_failed": self.failed,
            "tracking_error": float(pos_err),
            "heading_error": float(head_err),
            "reference_step": int(j),
            "n_replans": self.n_replans,
            "n_replan_failures": self.n_replan_failures,
            "source": None if self.ref is None else self.ref.source,
            "reference": None if self.ref is None else self.ref.variant,
            "predicted_safe": bool(self.predicted_safe),
        }
