"""What the lean PPO loop (:mod:`tunnelpark_gym.learning.ppo`) adds to the env's reward and
starts: the progress shaping (:class:`Shaping`), the difficulty curriculum
(:class:`Curriculum`) and the reverse curriculum of starts near the goal
(:class:`StartCurriculum`, run by ``_NearStarts`` through
:meth:`tunnelpark_gym.vector.TunnelParkVectorEnv.restart`). The env's reward and ``is_success``
are never changed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planners.validation import check_number

__all__ = ["Shaping", "Curriculum", "StartCurriculum"]


@dataclass(frozen=True)
class Shaping:
    """The potential ``Phi(s) = -(position d + heading |e| + speed |v| / (1 + d))`` (d in m, e
    the wrapped heading error in rad, v in m/s), added as ``scale (gamma Phi(s') - Phi(s))``.
    ``scale`` 0 switches shaping off."""

    scale: float = 1.0
    position: float = 1.0
    heading: float = 1.0
    speed: float = 0.5

    def __post_init__(self) -> None:
        for name in ("scale", "position", "heading", "speed"):
            check_number("Shaping", name, getattr(self, name), lo=0.0)

    def potential(self, distance, heading_error, speed) -> np.ndarray:
        d = np.asarray(distance, dtype=np.float64)
        return -(
            self.position * d
            + self.heading * np.abs(np.asarray(heading_error, dtype=np.float64))
            + self.speed * np.asarray(speed, dtype=np.float64) / (1.0 + d)
        )


@dataclass(frozen=True)
class Curriculum:
    """Train at ``start`` difficulty; after each validation whose success at the current
    difficulty is at least ``threshold``, step up by ``step`` until the target difficulty.
    ``start`` None: no curriculum (train at the target from the first step)."""

    start: float | None = None
    step: float = 0.1
    threshold: float = 0.7

    def __post_init__(self) -> None:
        if self.start is not None:
            check_number("Curriculum", "start", self.start, 0.0, 1.0)
        check_number("Curriculum", "step", self.step, 0.0, 1.0, lo_open=True)
        check_number("Curriculum", "threshold", self.threshold, 0.0, 1.0)


@dataclass(frozen=True)
class StartCurriculum:
    """A reverse curriculum (Florensa et al. 2017): a share ``fraction`` of the new episodes
    start nearer the goal than the scene's start, standing. ``mode``:

    * ``"line"`` (default): on the segment from the goal pose to the scene's own start, at a
      distance from the goal drawn uniformly up to ``radius`` (heading interpolated the same
      way), so the starts grow towards the ones the policy is tested on;
    * ``"cone"``: the goal pose moved by ``a`` m along the goal's heading (``|a| <= radius``),
      up to ``|a| / 4`` m sideways and turned by up to ``0.15 |a|`` rad (at most pi): a cone that
      opens away from the goal (a car cannot move sideways: starts beside the goal, inside a
      bay, need a full manoeuvre and were the hardest to learn).

    Starts that collide, or lie within 0.2 m of the goal, are refused (the scene's own start
    stays). ``radius`` starts at ``radius_start`` and grows by ``radius_step`` (up to
    ``radius_max``) whenever at least 200 near-goal episodes since the last change parked at
    a rate of ``threshold`` or more. The share falls linearly to 0 over the last ``fade`` of
    the updates, so training ends on the env's own starts. ``fraction`` 0: off."""

    fraction: float = 0.0
    radius_start: float = 0.5
    radius_step: float = 1.0
    radius_max: float = 20.0
    threshold: float = 0.5
    fade: float = 0.25
    mode: str = "line"

    def __post_init__(self) -> None:
        if self.mode not in ("line", "cone"):
            raise ValueError(f"StartCurriculum.mode must be 'line' or 'cone', got {self.mode!r}")
        check_number("StartCurriculum", "fraction", self.fraction, 0.0, 1.0)
        check_number("StartCurriculum", "radius_start", self.radius_start, 0.0, 100.0, lo_open=True)
        check_number("StartCurriculum", "radius_step", self.radius_step, 0.0, 100.0)
        check_number("StartCurriculum", "radius_max", self.radius_max, 0.0, 100.0, lo_open=True)
        check_number("StartCurriculum", "threshold", self.threshold, 0.0, 1.0)
        check_number("StartCurriculum", "fade", self.fade, 0.0, 1.0)

    def share(self, update: int, updates: int) -> float:
        """The share of near-goal starts at ``update`` (1-based) of ``updates``."""
        if self.fraction <= 0:
            return 0.0
        left = 1.0 - (update - 1) / updates
        return self.fraction * min(1.0, left / self.fade) if self.fade > 0 else self.fraction


class _NearStarts:
    """The state of a :class:`StartCurriculum` during a run."""

    def __init__(self, spec: StartCurriculum, n: int, seed: int):
        self.spec = spec
        self.radius = spec.radius_start
        self.rng = np.random.default_rng([int(seed), 7])
        self.near = np.zeros(n, dtype=bool)
        self.results: list[float] = []
        self.last_rate = math.nan

    def finished(self, done: np.ndarray, success: np.ndarray) -> None:
        m = done & self.near
        if m.any():
            self.results.extend(success[m].astype(float).tolist())
        self.near[done] = False
        sp = self.spec
        if len(self.results) >= 200 and self.radius < sp.radius_max:
            self.last_rate = float(np.mean(self.results))
            if self.last_rate >= sp.threshold:
                self.radius = min(sp.radius_max, self.radius + sp.radius_step)
            self.results = []

    def restart(self, env, done: np.ndarray, share: float):
        """Move a share of the just-reset sub-envs to near-goal starts; returns (obs or None,
        indices moved, their distances, heading errors)."""
        cand = np.flatnonzero(done)
        if share <= 0 or not cand.size:
            return None, cand[:0], None, None
        cand = cand[self.rng.random(cand.size) < share]
        if not cand.size:
            return None, cand, None, None
        r = self.radius
        k = cand.size
        gx, gy, gc, gs = (env.goals_pose[cand, j] for j in range(4))
        gth = env.goal_theta[cand]
        if self.spec.mode == "line":
            sx, sy, sth = env.state[cand, 0], env.state[cand, 1], env.state[cand, 2]
            length = np.hypot(sx - gx, sy - gy)
            lam = np.minimum(1.0, self.rng.uniform(0.0, r, k) / np.maximum(length, 1e-9))
            turn = np.mod(sth - gth + math.pi, 2 * math.pi) - math.pi
            states = np.column_stack(
                [gx + lam * (sx - gx), gy + lam * (sy - gy), gth + lam * turn,
                 np.zeros(k), np.zeros(k)]
            )  # fmt: skip
            dist, dth = lam * length, lam * turn
        else:
            a = self.rng.uniform(-r, r, k)
            b = self.rng.uniform(-0.25, 0.25, k) * np.abs(a)
            dth = self.rng.uniform(-1.0, 1.0, k) * np.minimum(math.pi, 0.15 * np.abs(a))
            states = np.column_stack(
                [gx + a * gc - b * gs, gy + a * gs + b * gc, gth + dth, np.zeros(k), np.zeros(k)]
            )
            dist = np.hypot(a, b)
        keep = dist > 0.2
        cand, states, dist, dth = cand[keep], states[keep], dist[keep], dth[keep]
        obs, ok = env.restart(cand, states)
        moved = cand[ok]
        self.near[moved] = True
        return obs, moved, dist[ok], dth[ok]
