"""DAgger's labellers: the expert's tracking law at the plan point nearest the car, and the
factories (:data:`LABELLERS`) that build each labeller in a worker.

:class:`~tunnelpark_gym.expert.PlannerExpert` tracks its plan in *time*: its action at step k
is ``u_ff(t_k) - K_k (s - s_ref(t_k))``. When the expert drives, the car is where the clock
says and this is the best it can do. When a learner drives (DAgger), the car is usually behind
or ahead of the plan's clock: the time-indexed label then says "catch up" (or "wait"), and past
the expert's thresholds the expert re-solves and answers with a new manoeuvre. Both depend on
the episode's history (the clock, earlier re-solves), not on the state the learner sees, so the
same observation gets different labels in different episodes, which a memoryless policy cannot
fit (``docs/notes/learning.md``).

:class:`PlanFollowLabeller` answers with the same tracking law, indexed by *where the car is*:

    sigma* = argmin_sigma  |P - P_ref(sigma)| + w_h |theta - theta_ref(sigma)|
                           + w_v |v - v_ref(sigma)| + w_phi |phi - phi_ref(sigma)|

over the reference steps in a window around the last match (``back`` steps behind, ``ahead``
in front: the match progresses along the plan and does not jump to a far part of it that
passes near), refined to a point between two steps by projecting P on the segment to the
neighbouring step, and

    u = u_ff(k) - K(k) (s - s_ref(sigma*))

with ``s_ref`` interpolated linearly between the grid steps that hold sigma*, and the
feed-forward and gain of the nearer of them, k (as the clock's tracker rounds its time). Near the plan this
is a function of the car's state and the episode's first plan (itself a function of the
scenario), so labels agree between episodes; on the plan it is the expert's own action (the
clock and the match coincide). Outside the tube (``tube_position`` m or ``tube_heading`` rad
from the matched point) the label is the expert's own answer (its ladder of re-solves), and
the match restarts on whatever reference the expert then holds.

With ``replan_every = k > 0`` the labels stop depending on the episode's start as well: every
k labels the expert plans afresh from the car's state (its whole first-plan procedure) and the
labels follow that plan, so a state's label is what the expert would do from (near) there.
Planning from a moving car is slow (``docs/notes/learning.md``).

With ``restart = True`` the expert plans afresh from the car's state (its first-plan
procedure) only where the follow law stops being the expert's answer from there, and the labels
follow the new plan (the expert's ladder answers only if that plan fails; it is not tried again
for ``back + ahead`` labels):

* the car leaves the tube: instead of the expert's ladder of re-solves around the old plan
  (labels that depend on the clock and on earlier re-solves);
* the car stands (``|v| <= stand_speed``) where the matched point moves
  (``|v_ref| >= stand_ref_speed``), e.g. a learner stopped short of the goal on the plan's
  braking run. There the follow law is weak and ambiguous: the feed-forward brakes while the
  feedback on the speed deficit accelerates. A plan from the standing car starts at rest, and its first
  control is the label until the car moves;
* the car stands at the plan's end (nothing but standstill left of the plan from the matched
  point on) without being parked (the env's success criteria), e.g. a learner that drove into
  the bay 0.3 m to one side of it. There the follow law is all but blind: at rest a lateral
  offset cannot be steered out, and its labels are near zero, which a learner fits by standing
  until the time limit. The fresh plan's
  manoeuvre (out and in again) is the label. After such a restart the next one of this kind
  waits ``back + ahead`` labels, so that a plan that leaves nothing to do is not re-made at
  every label.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from planners.datatypes import wrap_angle
from planners.validation import check_int, check_number, check_type
from tunnelpark_gym.expert import ExpertConfig, PlannerExpert, Reference

__all__ = [
    "LabellerConfig",
    "PlanFollowLabeller",
    "match",
    "interpolated",
    "expert_labeller",
    "follow_labeller",
    "REPLAN_EVERY",
    "LABELLERS",
]


@dataclass(frozen=True)
class LabellerConfig:
    """Settings of :class:`PlanFollowLabeller` (see the module doc); a bad value raises
    ``ValueError``. Weights in m per rad (``heading_weight``, ``steer_weight``) and m per m/s
    (``speed_weight``); window in reference steps; tube in m and rad. ``replan_every`` > 0:
    every that many labels of an episode the expert plans afresh from the car's state (its
    whole first-plan procedure, :attr:`ExpertConfig.plan_margins` included) and the labels
    follow the new plan, kept only if it succeeds (0: the episode's first plan throughout).
    ``restart``: the expert plans afresh where the car leaves the tube, stands (``|v|`` at most
    ``stand_speed`` m/s) where the matched point moves (``stand_ref_speed`` m/s or more), or
    stands at the plan's end (no reference speed of ``stand_ref_speed`` left) unparked."""

    heading_weight: float = 1.0
    speed_weight: float = 0.2
    steer_weight: float = 0.3
    back: int = 5
    ahead: int = 30
    tube_position: float = 0.5
    tube_heading: float = 0.35
    replan_every: int = 0
    restart: bool = False
    stand_speed: float = 0.05
    stand_ref_speed: float = 0.3

    def __post_init__(self) -> None:
        own = "LabellerConfig"
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "restart":
                check_type(own, f.name, v, (bool, np.bool_))
            elif f.name in ("back", "ahead", "replan_every"):
                check_int(own, f.name, v, lo=0)
            elif f.name.startswith("tube"):
                check_number(own, f.name, v, lo=0, lo_open=True)
            else:
                check_number(own, f.name, v, lo=0)


def match(ref: Reference, state: np.ndarray, around: int, cfg: LabellerConfig) -> tuple[int, float]:
    """The point of ``ref`` nearest ``state`` (module doc): ``(i, lam)`` for the point
    ``lam`` of the way from step ``i`` to step ``i + 1`` (``0 <= lam < 1``), searched among the
    steps ``around - back .. around + ahead``."""
    m = ref.n_steps  # steps 0..m-1 have controls (and gains)
    lo = min(max(0, around - cfg.back), m - 1)
    hi = min(m - 1, max(around, 0) + cfg.ahead)
    rs = ref.states[lo : hi + 1]
    d = (
        np.hypot(rs[:, 0] - state[0], rs[:, 1] - state[1])
        + cfg.heading_weight * np.abs(wrap_angle(rs[:, 2] - state[2]))
        + cfg.speed_weight * np.abs(rs[:, 3] - state[3])
        + cfg.steer_weight * np.abs(rs[:, 4] - state[4])
    )
    # the last of equally near steps: where the reference stands still (the plan's start, a
    # standstill before it moves on) the match must move on with the clock's controls
    i = lo + int(np.flatnonzero(d <= d.min() + 1e-6)[-1])
    # refine: P projected on the segment to the next step, or else on the one from the previous
    best = (i, 0.0)
    for a in (i, i - 1):
        if a < 0 or a + 1 > m - 1:
            continue
        p0, p1 = ref.states[a, :2], ref.states[a + 1, :2]
        seg = p1 - p0
        n2 = float(seg @ seg)
        if n2 < 1e-12:
            continue
        lam = float((state[:2] - p0) @ seg / n2)
        if 0.0 < lam < 1.0:
            best = (a, lam)
            break
    return best


def interpolated(ref: Reference, i: int, lam: float) -> tuple[np.ndarray, np.ndarray, Any]:
    """Reference state at ``lam`` of the way from step ``i`` to ``i + 1`` (linear), with the
    feed-forward control and gain (or None) of the nearer of the two steps: what the clock's
    tracker applies when the car is there (it holds step k's control from ``t0 + (k - 1/2) dt``
    to ``t0 + (k + 1/2) dt``)."""
    s = ref.states[i] if lam == 0.0 else (1.0 - lam) * ref.states[i] + lam * ref.states[i + 1]
    k = i + 1 if lam > 0.5 else i
    return s, ref.controls[k], None if ref.gains is None else ref.gains[k]


class PlanFollowLabeller:
    """Labels of the expert's tracking law at the plan point nearest the car (module doc).

    ``PlanFollowLabeller(env, expert_config=None, config=None)`` for one made env; SB3's
    ``predict(obs, state=None, episode_start=None, deterministic=True) -> (action, state)``
    like :class:`~tunnelpark_gym.expert.PlannerExpert` (which it wraps and which plans the
    episode and answers outside the tube). :attr:`info` is the expert's info with
    ``decision="follow"``, ``reference_step`` (the match) and the errors against the matched
    point for the followed labels. :attr:`counts` counts the labels of each kind this episode.
    """

    def __init__(self, env, expert_config: ExpertConfig | None = None,
                 config: LabellerConfig | None = None):  # fmt: skip
        self.config = LabellerConfig() if config is None else config
        if not isinstance(self.config, LabellerConfig):
            raise ValueError(f"config must be a LabellerConfig, got {type(config).__name__}")
        self.expert = PlannerExpert(env, expert_config)
        if self.expert.n_envs != 1:
            raise ValueError("PlanFollowLabeller labels one env")
        self._tr = self.expert._trackers[0]
        self._ref: Reference | None = None
        self._around = 0
        self._info: dict[str, Any] = {}
        self._new_counts()

    def _new_counts(self) -> None:
        self.counts = {"follow": 0, "expert": 0, "replan": 0, "restart": 0}
        self._n = 0  # labels this episode
        self._restart_after = 0  # no restart before this label (after a failed one)
        self._end_after = 0  # no restart at the plan's end before this label (after one)

    @staticmethod
    def prepare(config: ExpertConfig | None = None) -> float:
        return PlannerExpert.prepare(config)

    @property
    def info(self) -> dict[str, Any]:
        return self._info

    def reset(self) -> None:
        self.expert.reset()
        self._tr = self.expert._trackers[0]
        self._ref = None

    def _new_query(self) -> bool:
        tr, base = self._tr, self._tr.base
        t = float(base.time)
        return (
            tr.scenario is not base.scenario
            or tr.last_t is None
            or t < tr.last_t - 1e-9
            or tr.ref is None
            or tr.failed
        )

    def _replan(self, kind: str = "replan") -> bool:
        """Plan afresh from the car's state (the expert's first-plan procedure); the new plan
        is followed from here if it succeeds (True; counted as ``kind``), else everything
        stays as it was."""
        tr, base = self._tr, self._tr.base
        saved = dict(vars(tr))
        tr._new_episode(base.scenario, base.state.copy(), float(base.time))
        if tr.failed or tr.ref is None:
            vars(tr).clear()
            vars(tr).update(saved)
            ref = tr.ref  # the drawn plan is the followed one again
            base.set_overlay(ref.trajectory, ref.tunnels, f"planner expert ({ref.source})")
            return False
        self._ref = None
        self.counts[kind] += 1
        return True

    def _restart(self) -> bool:
        """A fresh plan from the car (``restart``), unless one failed within the last
        ``back + ahead`` labels."""
        if self._n < self._restart_after:
            return False
        if self._replan("restart"):
            return True
        self._restart_after = self._n + self.config.back + self.config.ahead
        return False

    def _parked(self, car: np.ndarray) -> bool:
        """Whether the car meets the env's success criteria (the episode would end)."""
        tr = self._tr
        goal, crit = tr.scenario.goal, tr.base.success_criteria
        return (
            abs(car[3]) <= crit.speed
            and math.hypot(car[0] - goal.x, car[1] - goal.y) <= crit.position
            and math.cos(car[2] - goal.theta) >= crit.cos_heading
        )

    def _stands_short(self, ref: Reference, car: np.ndarray, i: int) -> bool:
        """The car stands where the plan has only standstill left, not parked (module doc)."""
        cfg = self.config
        return (
            self._n >= self._end_after
            and abs(car[3]) <= cfg.stand_speed
            and float(np.abs(ref.states[i:, 3]).max()) < cfg.stand_ref_speed
            and not self._parked(car)
        )

    def _nearest(self, ref: Reference, car: np.ndarray, around: int):
        """``(i, s_ref, u_ff, gain, err, pos_err, outside)``: the match of ``car`` on ``ref``
        searched around step ``around``, the reference state, feed-forward and gain there, the
        car's error against it (heading wrapped), its distance and whether that is outside the
        tube."""
        cfg = self.config
        i, lam = match(ref, car, around, cfg)
        s_ref, u, gain = interpolated(ref, i, lam)
        err = car - s_ref
        err[2] = wrap_angle(err[2])
        pos_err = math.hypot(err[0], err[1])
        outside = pos_err > cfg.tube_position or abs(err[2]) > cfg.tube_heading
        return i, s_ref, u, gain, err, pos_err, outside

    def _expert(self, observation, count: bool = True) -> np.ndarray:
        action, _ = self.expert.predict(observation)
        self._info = dict(self.expert.info)
        self.counts["expert"] += int(count)
        return action

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """The label for the env's current state (see the class doc)."""
        tr = self._tr
        cfg = self.config
        if self._new_query():  # a new episode: the expert plans it (or fails)
            self._new_counts()
            self._ref = None
            action = self._expert(observation, count=False)
            if tr.failed or tr.ref is None:
                self.counts["expert"] += 1
                return action, state
            # the label is the follow law below
        elif cfg.replan_every and self._n % cfg.replan_every == 0:
            self._replan()
        self._n += 1
        base = tr.base
        car = base.state
        t = float(base.time)
        ref = tr.ref
        if ref is not self._ref:  # a new plan of the expert's: start matching at its clock
            self._ref, self._around = ref, ref.index(t)
        i, s_ref, u, gain, err, pos_err, outside = self._nearest(ref, car, self._around)
        standing = abs(car[3]) <= cfg.stand_speed and abs(s_ref[3]) >= cfg.stand_ref_speed
        short = cfg.restart and not (outside or standing) and self._stands_short(ref, car, i)
        if short:
            self._end_after = self._n + cfg.back + cfg.ahead
        if cfg.restart and (outside or standing or short) and self._restart():
            ref = self._ref = tr.ref  # starts where the car is, now
            i, s_ref, u, gain, err, pos_err, outside = self._nearest(ref, car, ref.index(t))
        if outside:
            # outside the tube: the expert's own answer (first re-timed to the match, so that
            # its ladder starts from the plan point nearest the car)
            tr.ref = replace(ref, t0=t - i * ref.dt)
            self._ref = None
            return self._expert(observation), state
        self._around = i
        u = u.copy()
        if gain is not None:
            u -= gain @ err
        action = base.control_to_action(u)
        info = dict(tr.info)
        info.update(
            decision="follow", rung=None, tracking_error=float(pos_err),
            heading_error=float(abs(err[2])), reference_step=int(i),
        )  # fmt: skip
        self._info = info
        self.counts["follow"] += 1
        return action, state

    def __call__(self, observation):
        return self.predict(observation)[0]


# ------------------------------------------------------------------ labeller factories
def expert_labeller(env, **expert):
    """The planner expert itself as the labeller, with the
    :class:`~tunnelpark_gym.expert.ExpertConfig` fields ``expert`` (e.g. ``plan_margins``,
    ``speed_cap``, ``coarse_margins``; picklable, for the worker processes)."""
    config = ExpertConfig(**expert)
    PlannerExpert.prepare(config)
    return PlannerExpert(env, config)


def follow_labeller(env, replan_every: int = 0, restart: bool = False, **expert):
    """The time-free labeller (:class:`PlanFollowLabeller`): the expert's tracking law at the
    plan point nearest the car, on a plan made afresh from the car's state every
    ``replan_every`` labels (0: the episode's first plan) and, with ``restart``, where the car
    leaves the tube or stands where the plan moves; ``expert``: the expert's
    :class:`~tunnelpark_gym.expert.ExpertConfig` fields (picklable, for the worker processes)."""
    config = ExpertConfig(**expert)
    PlanFollowLabeller.prepare(config)
    labeller = LabellerConfig(replan_every=replan_every, restart=restart)
    return PlanFollowLabeller(env, config, labeller)


#: labels per fresh plan of the "replan" labeller
REPLAN_EVERY = 5

#: DAgger's labellers by name (``factory(env, **expert_config_fields)``): the expert as it
#: drives (time-indexed tracking, re-solves off the plan) or its tracking law at the plan point
#: nearest the car, on the episode's first plan, on a fresh plan every few labels, or on a fresh
#: plan where the car leaves the tube or stands
LABELLERS: dict[str, Callable] = {
    "expert": expert_labeller,
    "follow": follow_labeller,
    "replan": functools.partial(follow_labeller, replan_every=REPLAN_EVERY),
    "restart": functools.partial(follow_labeller, restart=True),
}
