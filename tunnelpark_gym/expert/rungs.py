"""The re-solve ladder: the answers of the expert when the car is off its plan, cheapest first.

``keep`` (the plan as it is), ``rejoin`` (the plan re-timed), ``recover`` (stop, then a
Reeds-Shepp shot back onto the plan, :mod:`tunnelpark_gym.expert.recovery`), ``slow`` (the
plan's path driven slower), ``window`` (a small OCP to the plan's node a few seconds ahead),
``remaining`` (the OCP stage to the goal on the rest of the plan) and ``full`` (the whole
planner from the car's state). The first four need no optimiser; every answer is adopted only
when the tracker's closed loop on it is certified (:mod:`tunnelpark_gym.expert.prediction`).

:class:`Rungs` is one of the pieces of :class:`tunnelpark_gym.expert.tracker.Tracker`; it reads
the tracker's ``base`` (the env), ``config``, ``session``, ``ref`` and updates its counters
(``n_replans``, ``n_replan_failures``, ``rung_counts``), ``attempts`` and ``doomed``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from planners.datatypes import Configuration, Trajectory

from .config import SOLVE_RUNGS
from .recovery import clear_stops, joint_steps, recovery_shots
from .reference import Reference, held, join, splice, time_scaled

__all__ = ["Rungs"]


class Rungs:
    """The re-solve ladder (see the module docstring)."""

    # ---------------------------------------------------------------- the ladder
    def replan(self, state: np.ndarray, t: float, rungs: Sequence[str] | None = None) -> str | None:
        """Answer from ``state`` at env time ``t`` along ``rungs`` (default: the configured
        ladder); the rung that succeeded, or None (the old plan is kept)."""
        self.n_replans += 1
        cfg = self.config
        rungs = cfg.rungs if rungs is None else tuple(rungs)
        traj = self.ref.trajectory
        tau = self.nearest_plan_time(state, t)
        j = self.ref.index(t)
        u0 = self._first_control(state, self.ref.controls[j])
        self.attempts = []
        self.doomed = False
        for rung in rungs:
            t0 = time.perf_counter()
            if self.doomed and rung in SOLVE_RUNGS and not cfg.solve_when_doomed:
                self.attempts.append((rung, "skipped: cannot stop clear", 0.0))
                continue
            if rung == "keep":
                ok = self.predict_execution(self.ref, state, t, clearance=False)[0]
                if ok:
                    self._adopt(self.ref, True)
                out = "ok" if ok else "closed loop unsafe"
            elif rung == "rejoin":
                out = self._rejoin(state, t)
            elif rung == "slow":
                out = self._slow(state, t)
            elif rung == "recover":
                out = self._recover(state, t)
            elif rung == "window":
                out = self._window(state, t, u0)
            elif rung == "remaining":
                out = self._remaining(state, tau, u0, traj)
            else:
                out = self._full(state, u0)
            if out == "ok":
                self.attempts.append((rung, "ok", time.perf_counter() - t0))
                self.rung_counts[rung] += 1
                return rung
            if isinstance(out, str):
                self.attempts.append((rung, out, time.perf_counter() - t0))
                continue
            new_traj, tunnels = out
            if self._commit(new_traj, t, tunnels, rung, state) is None:
                self.attempts.append((rung, "ok", time.perf_counter() - t0))
                self.rung_counts[rung] += 1
                return rung
            self.attempts.append((rung, "execution unsafe", time.perf_counter() - t0))
        self.n_replan_failures += 1
        return None

    def nearest_plan_time(self, state: np.ndarray, t: float, span: float = 2.0) -> float:
        """The plan time near ``t`` whose pose is nearest ``state`` (1 m per 1 rad of heading)."""
        ref = self.ref
        traj = ref.trajectory
        tau = t - ref.t0
        grid = np.arange(max(0.0, tau - span), min(traj.duration, tau + span) + 1e-9, 0.02)
        if len(grid) == 0:
            return min(max(tau, 0.0), traj.duration)
        poses, _ = traj.sample(grid)
        dth = (poses[:, 2] - state[2] + math.pi) % (2.0 * math.pi) - math.pi
        d = np.hypot(poses[:, 0] - state[0], poses[:, 1] - state[1]) + np.abs(dth)
        return float(grid[int(np.argmin(d))])

    def _first_control(self, state: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The first control of a re-solve (eq. 3 fixes it): ``u`` kept inside what the bounds
        on v and phi allow over a few periods (the OCP holds it over its first element)."""
        veh = self.base.vehicle
        span = 3.0 * self.base.dt
        v, phi = float(state[3]), float(state[4])
        a = min(max(u[0], (-veh.v_max - v) / span), (veh.v_max - v) / span)
        om = min(max(u[1], (-veh.phi_max - phi) / span), (veh.phi_max - phi) / span)
        return np.array([a, om])

    @staticmethod
    def _start(state: np.ndarray, u0: np.ndarray) -> Configuration:
        return Configuration(*state, a=float(u0[0]), omega=float(u0[1]))

    # ---------------------------------------------------------------- certified rungs
    def rejoin_steps(self, state: np.ndarray, t: float) -> list[int]:
        """Reference steps (of the current plan) to re-time the plan to, best first: local
        minima of the distance to ``state`` within ``rejoin_span`` s of now (position of P in m
        plus weighted heading and speed errors, see :class:`ExpertConfig`), at least 3 steps
        apart, the current step excluded; at most ``rejoin_candidates``."""
        cfg = self.config
        ref = self.ref
        j = ref.index(t)
        span = int(math.ceil(cfg.rejoin_span / ref.dt))
        lo, hi = max(0, j - span), min(ref.n_steps - 1, j + span)
        rs = ref.states[lo : hi + 1]
        dth = (rs[:, 2] - state[2] + math.pi) % (2.0 * math.pi) - math.pi
        d = (
            np.hypot(rs[:, 0] - state[0], rs[:, 1] - state[1])
            + cfg.rejoin_heading_weight * np.abs(dth)
            + cfg.rejoin_speed_weight * np.abs(rs[:, 3] - state[3])
        )
        out: list[int] = []
        for k in np.argsort(d, kind="stable"):
            i = int(k) + lo
            if i == j or any(abs(i - o) < 3 for o in out):
                continue
            out.append(i)
            if len(out) >= cfg.rejoin_candidates:
                break
        return out

    def _rejoin(self, state: np.ndarray, t: float):
        """Rejoin rung: the current plan re-timed (the same reference, states and gains, its
        clock shifted by whole control periods) so that the tracker aims at a reference step
        near the car (:meth:`rejoin_steps`); adopted when its predicted closed loop parks clear."""
        ref = self.ref
        for i in self.rejoin_steps(state, t):
            cand = replace(ref, t0=float(t) - i * ref.dt, source="rejoin")
            if self.predict_execution(cand, state, t, clearance=False)[0]:
                self._adopt(cand, True)
                return "ok"
        return "closed loop unsafe"

    def _slow(self, state: np.ndarray, t: float):
        """Slow rung: the plan's path from a little before the car on, time-scaled by each of
        ``slow_factors`` (:func:`time_scaled`), laid on the grid (:meth:`Reference.build`) and
        re-timed so that the tracker aims at the current or the best rejoin step (in path
        terms); adopted when its predicted closed loop parks clear."""
        cfg = self.config
        ref = self.ref
        dt = ref.dt
        steps = [ref.index(t)] + self.rejoin_steps(state, t)[:2]
        tau_lo = max(0.0, min(steps) * dt - 1.0)
        for kappa in cfg.slow_factors:
            piece, tau0 = time_scaled(ref.trajectory, tau_lo, kappa)
            if len(piece) < 2:
                continue
            slow = None
            for i in steps:
                js = int(round((i * dt - tau0) / kappa / dt))
                t0 = float(t) - js * dt
                if slow is None:
                    slow = Reference.build(
                        piece, t0, dt, self.base.vehicle, cfg, ref.tunnels, "slow", ref.variant
                    )
                cand = replace(slow, t0=t0)
                if self.predict_execution(cand, state, t, clearance=False)[0]:
                    self._adopt(cand, True)
                    return "ok"
        return "closed loop unsafe"

    def _recover(self, state: np.ndarray, t: float):
        """Recover rung: stop, then a drivable Reeds-Shepp shot to the state of the current
        reference at one of its steps (:func:`tunnelpark_gym.expert.recovery.recovery_shots`,
        made for the planning car), the reference itself from there on (its states, controls,
        gains and cost-to-go; the stop is held a fraction of a period so that the shot ends on
        the reference's grid); the first candidate whose predicted closed loop parks clear is
        adopted."""
        cfg = self.config
        rcfg = cfg.recovery
        ref = self.ref
        dt = self.base.dt
        veh = self.base.vehicle
        j_now = ref.index(t)
        steps = joint_steps(ref.states, j_now - int(round(rcfg.behind / dt)), rcfg.joint_spacing)
        travel = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(ref.states[:, :2], axis=0).T))])
        rest = travel[steps[-1]] - travel[steps]
        pveh = cfg.planning_vehicle(veh)
        stops = clear_stops(state, self.session, pveh, rcfg)
        if not stops:
            self.doomed = True
            return "cannot stop clear"
        tried = 0
        shots = recovery_shots(
            state, ref.states[steps], rest, self.session, pveh, rcfg, stops=stops
        )
        for shot in shots:
            tried += 1
            head = shot.trajectory
            n_head = int(math.ceil(head.duration / dt - 1e-9))
            pad = n_head * dt - head.duration  # held at rest after the stop
            tj = np.arange(n_head + 1) * dt
            tj = np.where(tj <= shot.t_stop, tj, np.maximum(tj - pad, shot.t_stop))
            head_states = head.sample(tj)[0]
            j = int(steps[shot.joint])
            turns = round((ref.states[j, 2] - head_states[-1, 2]) / (2.0 * math.pi))
            head_states[:, 2] += 2.0 * math.pi * turns  # on the reference's branch
            head_states[-1] = ref.states[j]
            new = Reference.from_states(
                join(held(head, shot.t_stop, pad), ref.trajectory, j * dt), t, dt, head_states,
                veh, cfg, (), "recover", ref.variant, tail=(ref, j),
            )  # fmt: skip
            if self.predict_execution(new, state, t, clearance=False)[0]:
                self._adopt(new, True)
                return "ok"
        return "closed loop unsafe" if tried else "no drivable shot"

    # ---------------------------------------------------------------- optimiser rungs
    def _window(self, state, t, u0):
        """Window rung: rejoin the plan at its node about ``window`` s ahead (or at the goal,
        when less than ``window_lead`` s would be left after it).

        The plan is minimum-time: along most of it a, omega and phi sit at their bounds, and it
        is feasible for explicit Euler at *its own* element length. The window's elements are
        therefore never longer than the plan's (:meth:`ExpertConfig.window_optimiser`): on
        coarser elements the heading answers the steering half an element later, the same
        saturated turn can no longer reach the joined node (fixed in x, y, theta, v, phi) and
        the window OCP is infeasible even from a state on the plan. The warm start and the
        tunnels around it: the plan's own verified nodes spliced onto the state (the boxes then
        have the clearance the plan had); the tracker's predicted closed loop (consistent with
        the car's actual dynamics) only where that tunnel cannot be grown (a second OCP after a
        failed one would double the cost of the states that need a new gear sequence)."""
        cfg = self.config
        ref = self.ref
        traj = ref.trajectory
        dt = self.base.dt
        now = min(max(t - ref.t0, 0.0), traj.duration)  # the plan time the tracker aims at
        k = int(np.searchsorted(traj.t, now + cfg.window))
        until = traj.duration if k >= len(traj.t) - 1 else float(traj.t[k])
        if traj.duration - until < cfg.window_lead:
            until = traj.duration
        span = until - now
        if span < 2.0 * dt:
            return "too little left of the plan"
        steps = max(2, int(round(span / dt)))
        pred, ctrl, _ = self.closed_loop(ref, state, t, steps)
        if len(pred) < 3:
            return "too little left of the plan"
        end_s, end_u = traj.sample([until])
        states = pred.copy()
        states[-1] = end_s[0]
        controls = np.concatenate([ctrl, end_u])
        controls[0] = u0
        predicted = Trajectory(np.linspace(0.0, span, len(states)), states, controls)
        plan_h = traj.duration / max(len(traj.t) - 1, 1)
        ocfg = cfg.window_optimiser(span, plan_h)
        goal = Configuration(*end_s[0], a=float(end_u[0, 0]), omega=float(end_u[0, 1]))
        start = self._start(state, u0)
        veh = self.base.vehicle
        pveh = cfg.planning_vehicle(veh)
        guesses = (splice(traj, state, now, until, control=u0), predicted)
        sol = self.session.solve_window(start, goal, guesses, pveh, ocfg)
        if not sol.success:
            return sol.status
        rep = self.session.verify(sol.trajectory, vehicle=veh, max_step=ocfg.verify_step)
        if not rep.ok:
            return "unsafe after verify"
        return join(sol.trajectory, traj, until), sol.tunnels

    def _remaining(self, state, tau, u0, traj):
        """Remaining rung: the OCP stage from the car's state to the goal on the rest of the
        plan spliced onto the state (tunnels re-grown, its recovery ladder, no refinement)."""
        cfg = self.config
        guess = splice(traj, state, tau, control=u0)
        ocfg = cfg.optimiser.with_(refine=False, time_budget=cfg.remaining_budget)
        pveh = cfg.planning_vehicle(self.base.vehicle)
        out = self.session.optimise_from(self._start(state, u0), guess, pveh, ocfg)
        if not out.success:
            return out.status.value
        return out.trajectory, out.tunnels

    def _full(self, state, u0):
        """Full rung: the whole planner (hybrid A* again) from the car's state."""
        cfg = self.config
        pveh = cfg.planning_vehicle(self.base.vehicle)
        res = self.session.plan(
            pveh, cfg.planner, start=self._start(state, u0), time_budget=cfg.full_budget
        )
        if not res.success:
            return res.status.value
        return res.trajectory, res.tunnels
