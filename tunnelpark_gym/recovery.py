"""Recovery manoeuvres of the planner expert: stop, then a steered shot back onto the plan.

A push can leave the car where its plan has no continuation: moving at 3 m/s in a turn at
full lock, say, with the steering rate bounded by Omega_max, the turn the plan makes next is out
of reach, and the answer needs a new gear sequence, which only a new search finds (a search and
an OCP take 0.3-1.5 s here). This module finds such answers in milliseconds, without an
optimiser, from the plan the expert already has:

1. **Stop.** Brake at the planning car's ``a_max`` to rest, the steering moving at its
   ``Omega_max`` towards one of a few targets (held, straight, full lock either way;
   :func:`brake_to_rest`, integrated with the env's own step). A stop whose sweep touches an
   obstacle is dropped.
2. **Words.** From each stop pose, every Reeds-Shepp word (:func:`planners.reeds_shepp.rs_batch`,
   turning radius at ``steer_fraction`` of Phi_max) to the state the tracker aims at at each of
   the plan's nodes from ``behind`` s before the car's nearest plan time to the goal. Ranked by
   length plus ``gear_change_cost`` per gear change plus the plan's travel left after the
   joint; a word that joins a moving plan in the other gear, or has a stretch shorter than
   ``min_stretch`` next to a gear change, is dropped. The best are screened in chunks against
   the obstacles with the exact car rectangle grown by ``screen_margin``.
3. **Drivable shot.** A Reeds-Shepp word has curvature jumps; a car does not. The word's steer
   is ramped at ``steer_slope`` rad per metre of travel (centred on each segment joint; from
   the stop's steer at the start; to the plan's steer at the joint, slowly enough that the
   joint's speed keeps ``|omega| <= Omega_max``), the poses are integrated from that steer
   (eq. 1 in the travel), and the segment lengths are corrected by Gauss-Newton until the shot
   ends exactly at the joint's pose (:func:`drivable_shot`). Its speed is the minimum-time
   profile under ``v_max``, ``a_max`` and ``|v| <= Omega_max / |d phi / ds|``
   (:class:`planners.time_course.GridProfile`), from rest, stopping at its gear changes and
   reaching the plan's speed at the joint. The smoothed shot is checked exactly with ``margin``.

:func:`recovery_shots` yields the candidates best first as :class:`Shot` (the stop and the shot
as one trajectory, and the plan time of the joint); the expert lays the plan after the joint
behind it and certifies the whole by its predicted closed loop. Units: metres, seconds, radians.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from planners.geometry import ObstacleMap
from planners.hybrid_astar import CarChecker, DistanceField
from planners.reeds_shepp import rs_batch
from planners.time_course import GridProfile
from planners.types import Trajectory
from planners.vehicle import VehicleParams

from .env import integrate_control

__all__ = ["RecoveryConfig", "Shot", "brake_to_rest", "drivable_shot", "recovery_shots"]


@dataclass(frozen=True)
class RecoveryConfig:
    """Settings of the recovery shot (see the module docstring; a bad value raises).

    ``screen_margin`` / ``margin`` (m): clearance kept by the Reeds-Shepp words in the
    screening and by the drivable shot in its exact check (the closed loop that follows is
    checked without margin); ``behind`` (s): how far back along the plan from the car's
    nearest plan time the joints start; ``steer_fraction``: the words' turning radius is that
    of ``steer_fraction * Phi_max``; ``steer_slope`` (rad/m): the steer ramps of the shot;
    ``gear_change_cost`` (m) per gear change in the ranking; ``min_stretch`` (m): shortest
    stretch next to a gear change; ``chunk``: words screened in one exact call, at most
    ``max_screened`` in all; ``tries``: shots handed on (each certified by the caller);
    ``step`` (m): integration step of the shot; ``screen_step`` (m): sampling of the words in
    the screening; ``brake_step`` / ``sample_dt`` (s): sampling of
    the stop and of the shot's time course.
    """

    screen_margin: float = 0.05
    margin: float = 0.03
    behind: float = 1.0
    steer_fraction: float = 0.9
    steer_slope: float = 1.0
    gear_change_cost: float = 2.0
    min_stretch: float = 0.3
    chunk: int = 48
    max_screened: int = 2000
    tries: int = 3
    step: float = 0.02
    screen_step: float = 0.1
    brake_step: float = 0.02
    sample_dt: float = 0.02

    def __post_init__(self) -> None:
        for name in ("screen_margin", "margin", "behind", "gear_change_cost", "min_stretch"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"RecoveryConfig.{name} must be a number >= 0, got {v!r}")
        for name in ("steer_slope", "step", "screen_step", "brake_step", "sample_dt"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"RecoveryConfig.{name} must be a positive number, got {v!r}")
        if not (isinstance(self.steer_fraction, (int, float)) and 0.0 < self.steer_fraction <= 1.0):
            raise ValueError(
                f"RecoveryConfig.steer_fraction must be in (0, 1], got {self.steer_fraction!r}"
            )
        for name in ("chunk", "max_screened", "tries"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise ValueError(f"RecoveryConfig.{name} must be an integer >= 1, got {v!r}")


@dataclass(frozen=True, eq=False)
class Shot:
    """A recovery candidate: ``trajectory`` from the car's state (time 0) through the stop and
    the shot to the plan's state at plan time ``tau``; ``word`` the Reeds-Shepp word it came
    from (e.g. ``"L-S-R+"``); ``rank``: its place in the ranking of all words (0: the best)."""

    trajectory: Trajectory
    tau: float
    word: str
    rank: int = 0


def brake_to_rest(
    state, vehicle: VehicleParams, steer_to: float, step: float = 0.02
) -> Trajectory | None:
    """The car braking from ``state`` [x, y, theta, v, phi] at ``vehicle.a_max`` until it is at
    rest, the steering moving at ``vehicle.omega_max`` towards ``steer_to`` (rad), integrated
    with the env's step every ``step`` s (the controls are constant over each, the last
    deceleration is cut so that v ends at exactly 0). None when the car is at rest already."""
    x = tuple(float(s) for s in state)
    if abs(x[3]) < 1e-9:
        return None
    a_max, om = vehicle.a_max, vehicle.omega_max
    target = min(max(float(steer_to), -vehicle.phi_max), vehicle.phi_max)
    ts, xs, us = [0.0], [x], []
    while abs(x[3]) > 1e-12:
        v = x[3]
        a = -v / step if abs(v) <= a_max * step + 1e-12 else -math.copysign(a_max, v)
        w = min(max((target - x[4]) / step, -om), om)
        x = integrate_control(x, a, w, step, vehicle)
        if abs(x[3]) < 1e-9 or math.copysign(1.0, x[3]) != math.copysign(1.0, v):
            x = (*x[:3], 0.0, x[4])
        ts.append(ts[-1] + step)
        xs.append(x)
        us.append((a, w))
    us.append((0.0, 0.0))
    return Trajectory(np.array(ts), np.array(xs), np.array(us))


# ------------------------------------------------------------------------------ the shot
def _steer_knots(lengths, held, phi_end, slope, end_slope, moving_end):
    """The shot's steer along segments of signed ``lengths`` with the ``held`` steer each, as
    knots (s, phi) per segment in the shot's travel: ramps at ``slope`` (rad/m) centred on the
    joints where the gear stays (cut to half of either neighbouring segment: steeper, the time
    course slows down for them), none at gear changes, the start and a joint at rest (there the
    steer turns at standstill); for a moving joint (``moving_end``) a ramp to ``phi_end`` at
    ``end_slope`` closing the last segment. None where the ramps do not fit."""
    a = np.abs(lengths)
    b = np.concatenate([[0.0], np.cumsum(a)])
    n = len(a)
    gear = np.sign(lengths)
    half = np.zeros(n + 1)
    for i in range(1, n):
        if gear[i] == gear[i - 1] and held[i] != held[i - 1]:
            half[i] = min(0.5 * abs(held[i] - held[i - 1]) / slope, 0.5 * a[i - 1], 0.5 * a[i])
            if half[i] < 0.01:
                return None
    tail = abs(phi_end - held[-1]) / end_slope if moving_end else 0.0
    if tail > a[-1] - half[n - 1] + 1e-12:
        return None
    out = []
    for i in range(n):
        ks, kp = [b[i]], [0.5 * (held[i - 1] + held[i]) if half[i] > 0 else held[i]]
        if half[i] > 0:
            ks.append(b[i] + half[i])
            kp.append(held[i])
        right = half[i + 1] if i < n - 1 else tail
        ks.append(b[i + 1] - right)
        kp.append(held[i])
        if right > 0:
            ks.append(b[i + 1])
            kp.append(0.5 * (held[i] + held[i + 1]) if i < n - 1 else phi_end)
        out.append((np.array(ks), np.array(kp)))
    return out


def _drive(start, lengths, knots, cells, wheelbase):
    """Integrate eq. (1) in the travel, segment by segment on ``cells`` equal cells each (fixed
    counts keep the end pose smooth in the lengths). Returns per segment (poses (m+1, 3),
    steer (m+1,), travel (m+1,)); consecutive segments share their joint pose."""
    pose = np.asarray(start, float)
    s0 = 0.0
    out = []
    for ln, (ks, kp), m in zip(lengths, knots, cells, strict=True):
        g = 1.0 if ln > 0 else -1.0
        s = s0 + np.linspace(0.0, abs(ln), m + 1)
        phi = np.interp(s, ks, kp)
        kappa = np.tan(phi) / wheelbase
        ds = np.diff(s)
        th = pose[2] + np.concatenate([[0.0], np.cumsum(g * 0.5 * (kappa[1:] + kappa[:-1]) * ds)])
        th_mid = 0.5 * (th[1:] + th[:-1])  # exact for a heading linear over the cell to O(ds^3)
        x = pose[0] + np.concatenate([[0.0], np.cumsum(g * ds * np.cos(th_mid))])
        y = pose[1] + np.concatenate([[0.0], np.cumsum(g * ds * np.sin(th_mid))])
        poses = np.stack([x, y, th], -1)
        out.append((poses, phi, s))
        pose = poses[-1]
        s0 = float(s[-1])
    return out


def drivable_shot(
    start,
    target,
    lengths,
    turns,
    vehicle: VehicleParams,
    phi_arc: float,
    phi_end: float,
    v_end: float,
    steer_slope: float = 1.0,
    step: float = 0.02,
    iterations: int = 10,
    tol: float = 1e-4,
):
    """The Reeds-Shepp word (signed ``lengths``, curvature signs ``turns``) from the ``start``
    pose made drivable (module docstring): the steer of :func:`_steer_knots`, the poses
    integrated from it, the segment lengths corrected by damped Gauss-Newton until the end pose
    is ``target`` (to ``tol`` m / rad). ``v_end`` (m/s): the speed at the end (0: a joint at
    rest; else the end ramp's slope is at most ``Omega_max / v_end``). Returns (segments as
    :func:`_drive` gives them, lengths) or None (no convergence, ramps that do not fit, a
    segment that would change its gear)."""
    start = np.asarray(start, float)
    target = np.asarray(target, float)
    ln = np.asarray(lengths, float).copy()
    held = np.asarray(turns, float) * phi_arc
    moving = v_end > 1e-9
    end_slope = min(steer_slope, vehicle.omega_max / v_end) if moving else steer_slope
    sign = np.sign(ln)
    cells = [max(2, int(math.ceil(abs(v) / step))) for v in ln]

    def residual(lv):
        knots = _steer_knots(lv, held, phi_end, steer_slope, end_slope, moving)
        if knots is None:
            return None, None
        segs = _drive(start, lv, knots, cells, vehicle.wheelbase)
        e = segs[-1][0][-1] - target
        e[2] = (e[2] + math.pi) % (2.0 * math.pi) - math.pi
        return e, segs

    floor = 0.02  # shortest segment (m) the correction may leave
    for _ in range(iterations):
        r, segs = residual(ln)
        if r is None:
            return None
        if np.max(np.abs(r)) <= tol:
            return segs, ln
        jac = np.empty((3, len(ln)))
        h = 1e-6
        for i in range(len(ln)):
            lp = ln.copy()
            lp[i] += h * sign[i]
            rp, _ = residual(lp)
            if rp is None:
                return None
            jac[:, i] = (rp - r) / (h * sign[i])
        # damped Gauss-Newton, at most 0.5 m per segment and step
        d = np.linalg.solve(jac.T @ jac + 1e-4 * np.eye(len(ln)), -jac.T @ r)
        d *= min(1.0, 0.5 / max(float(np.max(np.abs(d))), 1e-12))
        ln = np.where(sign * (ln + d) < floor, sign * floor, ln + d)
    r, segs = residual(ln)
    if r is None or np.max(np.abs(r)) > tol:
        return None
    return segs, ln


def _timed(segs, lengths, phi_start, phi_end, vehicle: VehicleParams, v_end: float, dt: float):
    """The minimum-time course of a drivable shot: the steer turned at standstill at the start,
    at every gear change and (for a joint at rest) at the end, at Omega_max; on each stretch of
    one gear the minimum-time speed under ``v_max``, ``a_max`` and
    ``|v| <= Omega_max / |d phi / ds|`` (:class:`GridProfile`), from rest to rest, the last to
    ``v_end``. Sampled every ``dt`` s (and at every phase end). Trajectory, or None when
    ``v_end`` cannot be reached (within 2 cm/s)."""
    om = vehicle.omega_max
    gear = np.sign(lengths)
    # stretches: runs of segments of one gear, their samples joined (shared joints dropped)
    stretches = []
    for i, (poses, phi, s) in enumerate(segs):
        if i > 0 and gear[i] == gear[i - 1]:
            p0, f0, s0 = stretches[-1][1:]
            stretches[-1] = (
                gear[i],
                np.vstack([p0, poses[1:]]),
                np.append(f0, phi[1:]),
                np.append(s0, s[1:]),
            )
        else:
            stretches.append((gear[i], poses, phi, s))
    phases = []  # (kind, duration, data)
    phi_now = phi_start
    for k, (g, poses, phi, s) in enumerate(stretches):
        turn = float(phi[0] - phi_now)
        if abs(turn) > 1e-9:
            phases.append(("turn", abs(turn) / om, (poses[0], phi_now, phi[0])))
        slope = np.abs(np.diff(phi)) / np.diff(s)
        with np.errstate(divide="ignore"):
            cell = np.where(slope > 1e-12, om / slope, np.inf)
        limit = np.minimum(vehicle.v_max, np.minimum(np.r_[cell, np.inf], np.r_[np.inf, cell]))
        last = k == len(stretches) - 1
        prof = GridProfile.build(
            s - s[0], limit, vehicle.a_max, 0.0, s[0], int(g), v_end=v_end if last else 0.0
        )
        if last and prof.speeds[-1] < v_end - 0.02:
            return None
        phases.append(("drive", prof.duration, (prof, poses, phi, s)))
        phi_now = float(phi[-1])
    if v_end <= 1e-9 and abs(phi_end - phi_now) > 1e-9:
        phases.append(
            ("turn", abs(phi_end - phi_now) / om, (stretches[-1][1][-1], phi_now, phi_end))
        )
    ts, xs = [], []
    t0 = 0.0
    for kind, dur, data in phases:
        tl = np.append(np.arange(0.0, dur, dt), dur)
        if len(tl) > 1 and tl[-1] - tl[-2] < 1e-6:
            tl = np.delete(tl, -2)
        if kind == "turn":
            pose, f0, f1 = data
            st = np.empty((len(tl), 5))
            st[:, :3] = pose
            st[:, 3] = 0.0
            st[:, 4] = f0 + (f1 - f0) * tl / max(dur, 1e-12)
        else:
            prof, poses, phi, s = data
            trav = prof.s0 + prof.travel(tl)
            st = np.column_stack(
                [np.interp(trav, s, poses[:, c]) for c in range(3)]
                + [prof.direction * prof.speed(tl), np.interp(trav, s, phi)]
            )
        start = 0 if not ts else 1  # phases share their end states
        ts.append(t0 + tl[start:])
        xs.append(st[start:])
        t0 += dur
    t = np.concatenate(ts)
    states = np.concatenate(xs)
    keep = np.concatenate([[True], np.diff(t) > 1e-9])
    t, states = t[keep], states[keep]
    if len(t) < 2:
        return None
    acc = np.diff(states[:, 3]) / np.diff(t)
    omg = np.diff(states[:, 4]) / np.diff(t)
    controls = np.column_stack([np.append(acc, 0.0), np.append(omg, 0.0)])
    return Trajectory(t, states, controls)


def _ranking(batch, joints, cfg: RecoveryConfig, vehicle: VehicleParams, phi_arc: float):
    """Ranking cost (W, T) of every word of ``batch`` to every joint (inf where excluded).

    ``joints``: (gear (T,), speed (T,), steer (T,), plan travel left (T,)) of the joints. A
    word is excluded where it joins a moving plan in the other gear, has a stretch shorter than
    ``min_stretch`` next to a gear change, or (moving joints) its last stretch is too short to
    reach the joint's speed or its last segment too short for the steer ramp to the joint's
    steer at ``Omega_max / speed`` (:func:`_steer_knots`)."""
    gear_at, speed, steer, rest = joints
    moving = speed > 0.05
    ln = batch.lengths  # (W, T, 5)
    a = np.abs(ln)
    shape = ln.shape[:2]
    last = np.zeros(shape)
    run = np.zeros(shape)
    shortest = np.full(shape, np.inf)
    cusps = np.zeros(shape)
    last_len = np.zeros(shape)
    last_turn = np.zeros(shape)
    for k in range(5):
        sk = np.where(a[..., k] > 1e-9, np.sign(ln[..., k]), 0.0)
        nz = sk != 0
        new = nz & (last != 0) & (sk != last)
        cusps += new
        shortest = np.where(new, np.minimum(shortest, run), shortest)
        run = np.where(nz, np.where(new, a[..., k], run + a[..., k]), run)
        last = np.where(nz, sk, last)
        last_len = np.where(nz, a[..., k], last_len)
        last_turn = np.where(nz, batch.turns[:, None, k], last_turn)
    wrong_gear = moving[None, :] & (last != gear_at[None, :])
    reach = moving[None, :] & (run < speed[None, :] ** 2 / (2.0 * vehicle.a_max))
    ramp = np.abs(steer[None, :] - last_turn * phi_arc) * speed[None, :] / vehicle.omega_max
    no_ramp = moving[None, :] & (ramp > last_len)
    cost = np.sum(a, axis=2) + cfg.gear_change_cost * cusps + rest[None, :]
    bad = np.isnan(cost) | wrong_gear | reach | no_ramp | (shortest < cfg.min_stretch - 1e-9)
    return np.where(bad, np.inf, cost)


def _after(first: Trajectory | None, second: Trajectory) -> Trajectory:
    """``first`` (ending at rest) then ``second`` (starting there at its time 0)."""
    if first is None:
        return second
    t = np.concatenate([first.t, second.t[1:] + first.t[-1]])
    states = np.concatenate([first.states, second.states[1:]])
    controls = np.concatenate([first.controls[:-1], second.controls])
    return Trajectory(t, states, controls)


def recovery_shots(
    state,
    plan: Trajectory,
    joints: np.ndarray,
    joint_states: np.ndarray,
    omap: ObstacleMap,
    vehicle: VehicleParams,
    config: RecoveryConfig | None = None,
    field: DistanceField | None = None,
) -> Iterator[Shot]:
    """Recovery candidates from ``state`` [x, y, theta, v, phi] back onto ``plan``, best first
    (module docstring). ``joints`` (T,): plan times where the shot may join, ``joint_states``
    (T, 5): the state the tracker aims at there (x, y, theta, v, phi). ``vehicle``: the car the
    shots are made for (the expert's planning car: its a_max and Omega_max bound the stop and
    the time course). ``field``: the scenario's distance field for the screening's pre-test
    (built here when None; a caller that recovers often keeps one per scenario). Every yielded
    shot has been checked exactly with the config's ``margin`` along its samples; the caller
    certifies it as driven."""
    cfg = config or RecoveryConfig()
    state = np.asarray(state, float)
    joints = np.asarray(joints, float)
    js = np.asarray(joint_states, float)
    if len(joints) == 0:
        return
    travel = np.concatenate(
        [[0.0], np.cumsum(np.hypot(np.diff(plan.x), np.diff(plan.y)))]
    )  # the plan's path length to each node
    rest = travel[-1] - np.interp(joints, plan.t, travel)
    speed = np.abs(js[:, 3])
    moving = speed > 0.05
    gear_at = np.where(js[:, 3] >= 0.0, 1.0, -1.0)
    if field is None:
        field = DistanceField(omap.scenario)
    checker = CarChecker(omap, field, vehicle, cfg.screen_margin)
    phi_arc = cfg.steer_fraction * vehicle.phi_max
    radius = vehicle.wheelbase / math.tan(phi_arc)

    # 1. the stops
    stops: list[tuple[Trajectory | None, np.ndarray]] = []
    if abs(state[3]) < 1e-9:
        stops.append((None, state))
    else:
        seen: set[float] = set()
        body = np.array(vehicle.body_box())
        for target in (state[4], 0.0, vehicle.phi_max, -vehicle.phi_max):
            key = round(float(target), 9)
            if key in seen:
                continue
            seen.add(key)
            brake = brake_to_rest(state, vehicle, float(target), cfg.brake_step)
            _, sweep = brake.densified_poses(cfg.step * 2.5, 4.0)
            if not np.any(omap.rects_collide(sweep, body)):
                stops.append((brake, brake.states[-1]))
    if not stops:
        return

    # 2. the words, ranked over every stop together, screened in chunks
    batches = [rs_batch(end[:3], js[:, :3], radius) for _, end in stops]
    info = (gear_at, speed, js[:, 4], rest)
    cost = np.stack([_ranking(b, info, cfg, vehicle, phi_arc) for b in batches])
    order = np.argsort(cost, axis=None)
    order = order[np.isfinite(cost.flat[order])][: cfg.max_screened]
    si, wi, ti = np.unravel_index(order, cost.shape)
    seen_paths: set[tuple] = set()
    fine_box = np.array(vehicle.body_box(cfg.margin))
    yielded = 0
    for c0 in range(0, len(order), cfg.chunk):
        rows = np.arange(c0, min(c0 + cfg.chunk, len(order)))
        free = np.zeros(len(rows), bool)
        for s in np.unique(si[rows]):
            sub = np.nonzero(si[rows] == s)[0]
            which = np.stack([wi[rows[sub]], ti[rows[sub]]], -1)
            poses, owner = batches[s].sample_many(which, cfg.screen_step)
            hit, undecided = checker.classify(poses)
            bad = np.zeros(len(sub), bool)
            np.logical_or.at(bad, owner, hit)
            u = undecided & ~bad[owner]
            if np.any(u):  # one exact call for every word still in the running
                np.logical_or.at(bad, owner[u], checker.exact(poses[u]))
            free[sub] = ~bad
        # 3. drivable shots of the free words, best first
        for r in rows[free]:
            s, w, k = int(si[r]), int(wi[r]), int(ti[r])
            word = batches[s].path(w, k)
            key = (s, word.word)  # one shot per stop and word: the next tries differ
            if key in seen_paths or not word.segments:
                continue
            brake, end = stops[s]
            lengths = np.array([g.length for g in word.segments])
            turns = np.array([int(g.turn) for g in word.segments], float)
            v_end = float(speed[k]) if moving[k] else 0.0
            fit = drivable_shot(
                end[:3], js[k, :3], lengths, turns, vehicle, phi_arc, float(js[k, 4]), v_end,
                cfg.steer_slope, cfg.step,
            )  # fmt: skip
            if fit is None:
                continue
            segs, fitted = fit
            poses = np.vstack([p for p, _, _ in segs])
            if np.any(omap.rects_collide(poses[::2], fine_box)):
                continue
            timed = _timed(segs, fitted, float(end[4]), float(js[k, 4]), vehicle, v_end,
                           cfg.sample_dt)  # fmt: skip
            if timed is None:
                continue
            seen_paths.add(key)
            yield Shot(_after(brake, timed), float(joints[k]), word.word, int(r))
            yielded += 1
            if yielded >= cfg.tries:
                return
