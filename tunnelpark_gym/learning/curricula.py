"""What the lean PPO loop (:mod:`tunnelpark_gym.learning.ppo`) adds to the env's reward and
starts: the progress shaping (:class:`Shaping`), the difficulty curriculum
(:class:`Curriculum`) and the reverse curriculum of starts near the goal
(:class:`StartCurriculum`, run by ``_NearStarts`` through
:meth:`tunnelpark_gym.vector.TunnelParkVectorEnv.restart`). The env's reward and ``is_success``
are never changed. :func:`walk_start` gives one such walk start to a single env (the
near-goal demonstrations of ``generate_demos --near-goal``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planners.validation import check_number

__all__ = ["Shaping", "Curriculum", "StartCurriculum", "START_MODES", "scene_kind", "walk_start"]

#: where a reverse curriculum's near-goal starts lie (:class:`StartCurriculum`)
START_MODES = ("line", "cone", "walk")


def scene_kind(name: str) -> str:
    """The kind of a scenario from its name: the family and, where the name's second field is
    a word rather than a ``key=value``, that word (``"perpendicular:forward:bay=2.99m"`` ->
    ``"perpendicular:forward"``, ``"parallel:slot=6.9m"`` -> ``"parallel"``)."""
    parts = str(name).split(":")
    if len(parts) > 1 and parts[1] and "=" not in parts[1]:
        return f"{parts[0]}:{parts[1]}"
    return parts[0]


@dataclass(frozen=True)
class Shaping:
    """The potential ``Phi(s) = -(position d + lateral |y| + heading |e| + speed |v| / (1 + d))``
    (d in m; y the car's P sideways off the goal's axis, in m, i.e. its y in the goal frame; e
    the wrapped heading error in rad; v in m/s), added as ``scale (Phi(s') - Phi(s))``.
    ``lateral`` > 0 pays for lining up with the goal's axis first: in front of a bay, on the
    kerb line of a slot, where a car must be before it drives in (a car cannot move sideways
    once inside). With ``lateral_lead`` the offset is the leading axle's: in scenes entered
    forwards (:func:`scene_kind` ending ``":forward"``) the front axle, which enters the bay
    first and must be on its axis, with the heading right, before the car is in; elsewhere P
    (:meth:`lateral_ahead`). ``reeds_shepp`` > 0 also counts, per m, the length of the
    shortest Reeds-Shepp path from the car's pose to the goal's at the car's minimum turning
    radius (:meth:`path_length`; obstacles ignored): the distance a car that turns no tighter
    than it can still has to drive, forwards and backwards, so a heading error or a sideways
    offset costs the manoeuvre that removes it (0.3 m sideways: 2.8 m of path) and a nose-in
    approach pays for starting its turn one radius before the bay's axis. With it the other
    weights may be 0. ``geodesic`` > 0 counts, per m, the mean obstacle-aware distance of the
    car's rear and front axles from the goal's
    (:class:`~tunnelpark_gym.learning.geodesic.AxleDistances`): it goes round the parked cars
    and costs a car parked the wrong way round about a wheelbase. ``scale`` 0 switches shaping
    off."""

    scale: float = 1.0
    position: float = 1.0
    heading: float = 1.0
    speed: float = 0.5
    lateral: float = 0.0
    lateral_lead: bool = False
    reeds_shepp: float = 0.0
    geodesic: float = 0.0

    def __post_init__(self) -> None:
        for name in ("scale", "position", "heading", "speed", "lateral", "reeds_shepp",
                     "geodesic"):  # fmt: skip
            check_number("Shaping", name, getattr(self, name), lo=0.0)
        if not isinstance(self.lateral_lead, bool):
            raise ValueError(f"Shaping.lateral_lead must be a bool, got {self.lateral_lead!r}")

    def potential(
        self, distance, heading_error, speed, lateral=0.0, path=0.0, axles=0.0
    ) -> np.ndarray:
        d = np.asarray(distance, dtype=np.float64)
        phi = -(
            self.position * d
            + self.lateral * np.abs(np.asarray(lateral, dtype=np.float64))
            + self.heading * np.abs(np.asarray(heading_error, dtype=np.float64))
            + self.speed * np.asarray(speed, dtype=np.float64) / (1.0 + d)
        )
        if self.reeds_shepp:
            phi = phi - self.reeds_shepp * np.asarray(path, dtype=np.float64)
        if self.geodesic:
            phi = phi - self.geodesic * np.asarray(axles, dtype=np.float64)
        return phi

    @staticmethod
    def path_length(state, goal_pose, radius: float) -> np.ndarray:
        """Length (m) of the shortest Reeds-Shepp path from each car's pose to its goal's, at
        turning radius ``radius`` (m): ``state`` (n, >= 3) [x, y, theta, ...], ``goal_pose``
        (n, 4) [x, y, cos, sin]."""
        from planners.coarse.reeds_shepp import rs_length

        st = np.asarray(state, dtype=np.float64)
        g = np.asarray(goal_pose, dtype=np.float64)
        goal = np.column_stack([g[:, 0], g[:, 1], np.arctan2(g[:, 3], g[:, 2])])
        return rs_length(st[:, :3], goal, radius)

    def lateral_ahead(self, scenario_names, wheelbase: float) -> np.ndarray:
        """Per car, how far ahead of P (m) the lateral offset is measured: ``wheelbase`` for
        scenes entered forwards when ``lateral_lead`` is set, else 0."""
        names = np.asarray(scenario_names, dtype=object).reshape(-1)
        if not self.lateral_lead:
            return np.zeros(names.size)
        fwd = [scene_kind(n).endswith(":forward") for n in names]
        return np.where(fwd, float(wheelbase), 0.0)

    @staticmethod
    def lateral_offset(state, goal_pose, ahead=0.0) -> np.ndarray:
        """y in their goals' frames (m) of the cars' points ``ahead`` m ahead of P along their
        headings (0: P itself): ``state`` (n, >= 2) [x, y, theta, ...] (theta needed when
        ``ahead`` is not 0), ``goal_pose`` (n, 4) [x, y, cos, sin]."""
        st = np.asarray(state, dtype=np.float64)
        g = np.asarray(goal_pose, dtype=np.float64)
        dx, dy = st[:, 0] - g[:, 0], st[:, 1] - g[:, 1]
        ahead = np.asarray(ahead, dtype=np.float64)
        if np.any(ahead != 0.0):
            dx = dx + ahead * np.cos(st[:, 2])
            dy = dy + ahead * np.sin(st[:, 2])
        return g[:, 2] * dy - g[:, 3] * dx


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
      bay, need a full manoeuvre and were the hardest to learn);
    * ``"walk"``: the car driven away from the goal pose along a random path the car can follow
      (moves of 0.5 m along segments of 1-4 m, each straight, at full lock or at a random
      curvature, forwards or backwards; a move that would collide is not made and the next
      segment goes the other way), until the path is as long as a length drawn uniformly from
      ``[radius / 2, radius]`` or three moves per 0.5 m of ``radius`` were tried. Driven back, that path
      parks the car, so every start is one a car can reach the goal from; the starts turn out of
      the bay into the aisle as the radius grows, like the scenes' own starts, which the cone
      (always pointing along the bay) never does. Uses the goal, the car model and the
      collision test only: no planner, no demonstration.

    Starts that collide, or lie within 0.2 m of the goal, are refused (the scene's own start
    stays). ``radius`` starts at ``radius_start`` and grows by ``radius_step`` (up to
    ``radius_max``) whenever at least 200 near-goal episodes since the last change parked at
    a rate of ``threshold`` or more, and shrinks by a step (down to ``radius_start``) when they
    parked at a rate below ``shrink_below`` (0: never; a radius that only grows ratchets out on
    the binomial noise of its batches); each family of a run has its own radius, and with
    ``per_kind`` each kind of scene (:func:`scene_kind`: forward-in and reverse-in bays apart)
    has its own, so an easy kind does not pull a hard one's starts out before it parks from
    near ones. The share falls linearly to 0 over the last ``fade`` of the updates, so
    training ends on the env's own starts. ``fraction`` 0: off."""

    fraction: float = 0.0
    radius_start: float = 0.5
    radius_step: float = 1.0
    radius_max: float = 20.0
    threshold: float = 0.5
    shrink_below: float = 0.0
    fade: float = 0.25
    mode: str = "line"
    per_kind: bool = False

    def __post_init__(self) -> None:
        if self.mode not in START_MODES:
            raise ValueError(
                f"StartCurriculum.mode must be one of {START_MODES}, got {self.mode!r}"
            )
        check_number("StartCurriculum", "fraction", self.fraction, 0.0, 1.0)
        check_number("StartCurriculum", "radius_start", self.radius_start, 0.0, 100.0, lo_open=True)
        check_number("StartCurriculum", "radius_step", self.radius_step, 0.0, 100.0)
        check_number("StartCurriculum", "radius_max", self.radius_max, 0.0, 100.0, lo_open=True)
        check_number("StartCurriculum", "threshold", self.threshold, 0.0, 1.0)
        check_number("StartCurriculum", "shrink_below", self.shrink_below, 0.0, self.threshold)
        check_number("StartCurriculum", "fade", self.fade, 0.0, 1.0)

    def share(self, update: int, updates: int) -> float:
        """The share of near-goal starts at ``update`` (1-based) of ``updates``."""
        if self.fraction <= 0:
            return 0.0
        left = 1.0 - (update - 1) / updates
        return self.fraction * min(1.0, left / self.fade) if self.fade > 0 else self.fraction


class _NearStarts:
    """The state of a :class:`StartCurriculum` during a run: one radius per group of cars
    (``groups[i]`` of car i, named ``labels``; the training loop makes one group per family,
    so an easy family does not pull a hard one's starts out before it parks from near ones).
    With ``spec.per_kind`` the groups are the kinds of the cars' current scenes
    (:func:`scene_kind`), found as they come: a car's episode counts for the kind it started
    in."""

    def __init__(self, spec: StartCurriculum, n: int, seed: int, groups=None, labels=None):
        self.spec = spec
        self.group = np.zeros(n, dtype=np.int64) if groups is None else np.asarray(groups)
        if self.group.shape != (n,) or self.group.min() < 0:
            raise ValueError(f"_NearStarts: groups must be {n} non-negative group numbers")
        if spec.per_kind:  # no group yet: each car's is set at its restart
            self.group = np.full(n, -1, dtype=np.int64)
            self.labels: list[str] = []
        else:
            k = int(self.group.max()) + 1
            self.labels = [str(g) for g in range(k)] if labels is None else [str(x) for x in labels]
            if len(self.labels) != k:
                raise ValueError(f"_NearStarts: {len(self.labels)} labels for {k} groups")
        k = len(self.labels)
        self.radii = np.full(k, float(spec.radius_start))
        self.rates = np.full(k, math.nan)
        self.rng = np.random.default_rng([int(seed), 7])
        self.near = np.zeros(n, dtype=bool)
        self.results: list[list[float]] = [[] for _ in range(k)]

    @property
    def radius(self) -> float:
        """The smallest group radius (the one that holds the curriculum back)."""
        return float(self.radii.min()) if self.radii.size else float(self.spec.radius_start)

    @radius.setter
    def radius(self, value: float) -> None:
        self.radii[:] = float(value)

    @property
    def last_rate(self) -> float:
        """The last near-goal success rate of the group with the smallest radius."""
        return float(self.rates[int(np.argmin(self.radii))]) if self.radii.size else math.nan

    def _kind_groups(self, env, cand: np.ndarray) -> None:
        """``per_kind``: the group of each car in ``cand`` from its current scene's kind."""
        names = env.scenario_names[cand]
        for j, name in zip(cand, names, strict=True):
            kind = scene_kind(name)
            if kind not in self.labels:
                self.labels.append(kind)
                self.radii = np.append(self.radii, float(self.spec.radius_start))
                self.rates = np.append(self.rates, math.nan)
                self.results.append([])
            self.group[j] = self.labels.index(kind)

    def finished(self, done: np.ndarray, success: np.ndarray) -> None:
        m = done & self.near
        for i in np.flatnonzero(m):
            self.results[self.group[i]].append(float(success[i]))
        self.near[done] = False
        sp = self.spec
        for g, res in enumerate(self.results):
            if len(res) >= 200 and self.radii[g] < sp.radius_max:
                self.rates[g] = float(np.mean(res))
                if self.rates[g] >= sp.threshold:
                    self.radii[g] = min(sp.radius_max, self.radii[g] + sp.radius_step)
                elif self.rates[g] < sp.shrink_below:
                    self.radii[g] = max(sp.radius_start, self.radii[g] - sp.radius_step)
                self.results[g] = []

    def restart(self, env, done: np.ndarray, share: float):
        """Move a share of the just-reset sub-envs to near-goal starts; returns (obs or None,
        indices moved, their distances, heading errors)."""
        cand = np.flatnonzero(done)
        if share <= 0 or not cand.size:
            return None, cand[:0], None, None
        cand = cand[self.rng.random(cand.size) < share]
        if not cand.size:
            return None, cand, None, None
        if self.spec.per_kind:
            self._kind_groups(env, cand)
        r = self.radii[self.group[cand]]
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
        elif self.spec.mode == "walk":
            return self._walk(env, cand, r)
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

    def _walk(self, env, cand: np.ndarray, radius: np.ndarray):
        """``mode="walk"`` (the class doc): a random drivable path from the goal pose, 0.5 m
        per move; a move that would collide is not made and starts a new segment."""
        rng, k = self.rng, cand.size
        veh = env.vehicle
        kappa_max = math.tan(veh.phi_max) / veh.wheelbase
        own = env.state[cand].copy()  # the scenes' starts, back where a walk is refused
        x = env.goals_pose[cand, 0].astype(np.float64).copy()
        y = env.goals_pose[cand, 1].astype(np.float64).copy()
        th = env.goal_theta[cand].astype(np.float64).copy()
        r = np.maximum(0.4, radius)
        target = rng.uniform(0.5 * r, r, k)  # path length to drive: the outer half
        done_len = np.zeros(k)
        sign = np.where(rng.random(k) < 0.5, -1.0, 1.0)
        kap, left = self._segment(k, kappa_max)
        step_len = 0.5
        for _ in range(3 * int(math.ceil(r.max() / step_len)) + 4):  # moves, blocked included
            idx = np.flatnonzero(done_len < target - 1e-9)
            if not idx.size:
                break
            ds = sign[idx] * np.minimum(step_len, target[idx] - done_len[idx])
            kp, t0 = kap[idx], th[idx]
            dth = kp * ds
            small = np.abs(dth) < 1e-9
            safe = np.where(small, 1.0, kp)
            nx = x[idx] + np.where(small, ds * np.cos(t0), (np.sin(t0 + dth) - np.sin(t0)) / safe)
            ny = y[idx] + np.where(small, ds * np.sin(t0), (np.cos(t0) - np.cos(t0 + dth)) / safe)
            nth = t0 + dth
            zeros = np.zeros(idx.size)
            _, ok = env.restart(cand[idx], np.column_stack([nx, ny, nth, zeros, zeros]))
            go, stop = idx[ok], idx[~ok]
            x[go], y[go], th[go] = nx[ok], ny[ok], nth[ok]
            done_len[go] += np.abs(ds[ok])
            left[go] -= np.abs(ds[ok])
            # a blocked move, or a finished segment: a new segment (the other way if blocked)
            sign[stop] = -sign[stop]
            new = np.concatenate([stop, go[left[go] <= 0]])
            if new.size:
                kap[new], left[new] = self._segment(new.size, kappa_max)
                turn = go[left[go] <= 0]
                sign[turn] = np.where(rng.random(turn.size) < 0.5, -1.0, 1.0)
        gx, gy = env.goals_pose[cand, 0], env.goals_pose[cand, 1]
        dist = np.hypot(x - gx, y - gy)
        dth = np.mod(th - env.goal_theta[cand] + math.pi, 2 * math.pi) - math.pi
        keep = dist > 0.2
        if not keep.all():
            env.restart(cand[~keep], own[~keep])
        states = np.column_stack([x, y, th, np.zeros(k), np.zeros(k)])[keep]
        cand, dist, dth = cand[keep], dist[keep], dth[keep]
        obs, ok = env.restart(cand, states)
        moved = cand[ok]
        self.near[moved] = True
        return obs, moved, dist[ok], dth[ok]

    def _segment(self, k: int, kappa_max: float):
        """k new walk segments: curvature 0, full lock either way or uniform (a third each),
        length 1..4 m."""
        rng = self.rng
        kind = rng.integers(0, 3, k)
        kap = np.where(
            kind == 0, 0.0,
            np.where(kind == 1, kappa_max * np.where(rng.random(k) < 0.5, -1.0, 1.0),
                     rng.uniform(-kappa_max, kappa_max, k)),
        )  # fmt: skip
        return kap, rng.uniform(1.0, 4.0, k)


def walk_start(family: str, difficulty: float, seed: int, radius: float) -> list[float] | None:
    """A start near the goal of the scene ``gym.make("TunnelPark-v0", family=family,
    difficulty=difficulty).reset(seed=seed)`` makes: the end of one walk of
    :class:`StartCurriculum` ``mode="walk"`` (a drivable path out of the goal pose, of a length
    drawn from ``[radius / 2, radius]`` m, seeded by ``seed``), as ``[x, y, theta]`` for the
    env's ``options["start"]``; None when no walk left 0.2 m of the goal. For demonstrations
    of how to finish from near the goal (``generate_demos --near-goal``)."""
    from tunnelpark_gym.vector import TunnelParkVectorEnv

    check_number("walk_start", "radius", radius, 0.0, 100.0, lo_open=True)
    env = TunnelParkVectorEnv(1, family=family, difficulty=difficulty)
    try:
        env.reset(seed=[int(seed)])
        spec = StartCurriculum(fraction=1.0, radius_start=float(radius), mode="walk")
        near = _NearStarts(spec, 1, int(seed))
        _, moved, _, _ = near.restart(env, np.ones(1, dtype=bool), 1.0)
        if not moved.size:
            return None
        return [float(v) for v in env.state[0, :3]]
    finally:
        env.close()
