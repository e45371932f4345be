"""Recovery manoeuvres of the planner expert: stop, then a drivable shot back onto the plan.

A push can leave the car where its plan has no continuation: moving at 3 m/s in a turn at
full lock, say, with the steering rate bounded by Omega_max, the turn the plan makes next is out
of reach, and the answer needs a new gear sequence, which only a new search finds (a search and
an OCP take a second or so). This module finds such answers without a search or an optimiser,
from the plan the expert already has:

1. **Stop.** Brake at the planning car's ``a_max`` to rest, the steering moving at its
   ``Omega_max`` towards one of a few targets (held, straight, full lock either way;
   :func:`brake_to_rest`, integrated with the env's own step). A stop whose sweep touches an
   obstacle is dropped.
2. **Words.** From each stop pose, every Reeds-Shepp word (:func:`planners.session.rs_batch`,
   turning radius at ``steer_fraction`` of Phi_max) to the reference's state at each of its
   joints (:func:`joint_steps`: steps from ``behind`` s before the car's step on, about
   ``joint_spacing`` m apart, every gear change and the goal). Ranked by length plus
   ``gear_change_cost`` per gear change plus the reference's travel left after the joint; only
   the best ``words_per_joint`` per stop and joint are kept, and a word that joins a moving
   reference in the other gear, has a stretch shorter than ``min_stretch`` next to a gear
   change, cannot reach the joint's speed or has no room for the steer ramp to the joint's
   steer is dropped. The rest are screened in chunks, best first, against the obstacles with
   the car rectangle grown by ``screen_margin`` (a distance-field pre-test, then exact).
3. **Drivable shot.** A Reeds-Shepp word has curvature jumps; a car does not. The steer turns
   at standstill at the start, at every gear change and at a joint at rest; where the gear
   stays, it ramps at ``steer_slope`` rad per metre of travel centred on the segment joint (the
   time such a ramp takes, Delta phi / Omega_max, does not depend on the slope; a steep one
   keeps the path close to the word); a moving joint is reached with a ramp to its steer at
   ``Omega_max / speed``. The poses are integrated from that steer (eq. 1 in the travel) and the
   segment lengths corrected by damped Gauss-Newton until the shot ends exactly at the joint's
   pose (:func:`drivable_shot`). Its speed is the minimum-time profile under ``v_max``,
   ``a_max`` and ``|v| <= Omega_max / |d phi / ds|`` (:class:`planners.session.GridProfile`)
   from rest, stopping at its gear changes and reaching the joint's speed (:func:`_timed`). The
   shot is checked exactly with ``margin``.

:func:`recovery_shots` yields the candidates best first as :class:`Shot` (the stop and the shot
as one trajectory, and the joint it ends at); the expert follows its own reference after the
joint and certifies the whole by its predicted closed loop. The scene is given as a
:class:`planners.session.PlanningSession` (or an obstacle map, of which one is made). Units:
metres, seconds, radians. (Its one job is the recover rung's manoeuvre; it is a few lines over
600 because the shot's fit, time course and screening belong together.)
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from planners.datatypes import Trajectory
from planners.session import (
    DistanceField,
    GridProfile,
    ObstacleMap,
    PlanningSession,
    relative_pose,
    rs_batch,
)
from planners.validation import check_int, check_number
from planners.vehicle import VehicleParams

from ..dynamics import integrate_control

__all__ = [
    "RecoveryConfig",
    "Shot",
    "brake_to_rest",
    "clear_stops",
    "drivable_shot",
    "joint_steps",
    "recovery_shots",
]


@dataclass(frozen=True)
class RecoveryConfig:
    """Settings of the recovery shot (see the module docstring; a bad value raises).

    ``screen_margin`` / ``margin`` (m): clearance kept by the Reeds-Shepp words in the
    screening and by the drivable shot in its exact check (the closed loop that follows is
    checked without margin); ``behind`` (s): how far back along the reference from the car's
    step the joints start, ``joint_spacing`` (m of the reference's travel) between them
    (:func:`joint_steps`); ``steer_fraction``: the words' turning radius is that of
    ``steer_fraction * Phi_max``; ``steer_slope`` (rad/m): the steer ramps of the shot;
    ``gear_change_cost`` (m) per gear change in the ranking; ``min_stretch`` (m): shortest
    stretch next to a gear change; ``words_per_joint``: the best words kept per stop and joint;
    ``chunk``: words screened together (the first chunk holds 16), at most ``max_screened`` in
    all; ``tries``: shots handed on (each certified by the caller); ``step`` (m): integration
    step of the shot; ``screen_step`` (m): sampling of the words in the screening;
    ``brake_step`` / ``sample_dt`` (s): sampling of the stop and of the shot's time course.
    """

    screen_margin: float = 0.05
    margin: float = 0.03
    behind: float = 1.0
    joint_spacing: float = 0.7
    steer_fraction: float = 0.9
    steer_slope: float = 4.0
    gear_change_cost: float = 2.0
    min_stretch: float = 0.3
    words_per_joint: int = 4
    chunk: int = 96
    max_screened: int = 2000
    tries: int = 2
    step: float = 0.02
    screen_step: float = 0.1
    brake_step: float = 0.02
    sample_dt: float = 0.02

    def __post_init__(self) -> None:
        own = "RecoveryConfig"
        for name in ("screen_margin", "margin", "behind", "gear_change_cost", "min_stretch"):
            check_number(own, name, getattr(self, name), lo=0.0)
        for name in (
            "joint_spacing",
            "steer_slope",
            "step",
            "screen_step",
            "brake_step",
            "sample_dt",
        ):
            check_number(own, name, getattr(self, name), lo=0.0, lo_open=True)
        check_number(own, "steer_fraction", self.steer_fraction, lo=0.0, hi=1.0, lo_open=True)
        for name in ("words_per_joint", "chunk", "max_screened", "tries"):
            check_int(own, name, getattr(self, name), lo=1)


@dataclass(frozen=True, eq=False)
class Shot:
    """A recovery candidate: ``trajectory`` from the car's state (time 0) through the stop
    (at rest from ``t_stop`` s on) and the shot to the state of joint number ``joint``;
    ``word``: the Reeds-Shepp word it came from and the stop's number (e.g. ``"L-S-R+@0"``);
    ``rank``: its place in the ranking of all words (0: the best)."""

    trajectory: Trajectory
    t_stop: float
    joint: int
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
def _ramps(lengths, held, phi_end, slope, end_slope, moving_end):
    """The shot's steer along segments of signed ``lengths`` with the ``held`` steer each, as
    ramps per segment (n, 4): [steer at its start, length of the ramp in from it, steer at its
    end, length of the ramp out to it] (m, rad). Ramps at ``slope`` (rad/m) centred on the
    joints where the gear stays (cut to half of either neighbouring segment: steeper, the time
    course slows down for them), none at gear changes, at the start or at a joint at rest (the
    steer turns at standstill there); for a moving joint (``moving_end``) a ramp to ``phi_end``
    at ``end_slope`` closing the last segment. None where the ramps do not fit."""
    a = np.abs(lengths)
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
    out = np.empty((n, 4))
    for i in range(n):
        h_in = half[i]
        p_a = 0.5 * (held[i - 1] + held[i]) if h_in > 0 else held[i]
        if i < n - 1:
            h_out = half[i + 1]
            p_b = 0.5 * (held[i] + held[i + 1]) if h_out > 0 else held[i]
        else:
            h_out = tail
            p_b = phi_end if tail > 0 else held[i]
        out[i] = (p_a, h_in, p_b, h_out)
    return out


def _drive(start, lengths, ramps, held, cells, wheelbase, full=False):
    """Integrate eq. (1) in the travel for a batch of B shots of one word: signed ``lengths``
    (B, n), their :func:`_ramps` (B, n, 4), segment by segment on ``cells`` equal cells each
    (fixed counts keep the end pose smooth in the lengths). Returns the end poses (B, 3), or
    with ``full`` per segment of the first shot (poses (m+1, 3), steer (m+1,), travel (m+1,);
    consecutive segments share their joint pose)."""
    lengths = np.atleast_2d(lengths)
    bsz = lengths.shape[0]
    pose = np.broadcast_to(np.asarray(start, float), (bsz, 3)).copy()
    s0 = np.zeros(bsz)
    out = []
    for i, m in enumerate(cells):
        ln = lengths[:, i : i + 1]
        g = np.sign(ln)
        a = np.abs(ln)
        loc = a * np.linspace(0.0, 1.0, m + 1)[None, :]  # (B, m+1)
        p_a, h_in, p_b, h_out = (ramps[:, i, k : k + 1] for k in range(4))
        with np.errstate(divide="ignore", invalid="ignore"):
            r_in = np.where(h_in > 0, np.maximum(0.0, 1.0 - loc / h_in), 0.0)
            r_out = np.where(h_out > 0, np.maximum(0.0, 1.0 - (a - loc) / h_out), 0.0)
        phi = held[i] + (p_a - held[i]) * r_in + (p_b - held[i]) * r_out
        kappa = np.tan(phi) / wheelbase
        ds = a / m
        dth = g * 0.5 * (kappa[:, 1:] + kappa[:, :-1]) * ds
        th = pose[:, 2:3] + np.concatenate([np.zeros((bsz, 1)), np.cumsum(dth, axis=1)], 1)
        th_mid = 0.5 * (th[:, 1:] + th[:, :-1])  # exact for a linear heading to O(ds^3)
        zero = np.zeros((bsz, 1))
        x = pose[:, 0:1] + np.concatenate([zero, np.cumsum(g * ds * np.cos(th_mid), 1)], 1)
        y = pose[:, 1:2] + np.concatenate([zero, np.cumsum(g * ds * np.sin(th_mid), 1)], 1)
        if full:
            out.append((np.stack([x[0], y[0], th[0]], -1), phi[0], s0[0] + loc[0]))
        pose = np.stack([x[:, -1], y[:, -1], th[:, -1]], -1)
        s0 = s0 + a[:, 0]
    return out if full else pose


def drivable_shot(
    start,
    target,
    lengths,
    turns,
    vehicle: VehicleParams,
    phi_arc: float,
    phi_end: float,
    v_end: float,
    steer_slope: float = 4.0,
    step: float = 0.02,
    iterations: int = 8,
    tol: float = 1e-4,
):
    """The Reeds-Shepp word (signed ``lengths``, curvature signs ``turns``) from the ``start``
    pose made drivable (module docstring): the steer of :func:`_ramps`, the poses integrated
    from it, the segment lengths corrected by damped Gauss-Newton until the end pose is
    ``target`` (to ``tol`` m / rad). ``v_end`` (m/s): the speed at the end (0: a joint at rest;
    else the end ramp's slope is at most ``Omega_max / v_end``). Returns (segments as
    :func:`_drive` gives them with ``full``, lengths) or None (no convergence, ramps that do not
    fit, a segment that would change its gear)."""
    start = np.asarray(start, float)
    target = np.asarray(target, float)
    ln = np.asarray(lengths, float).copy()
    n = len(ln)
    held = np.asarray(turns, float) * phi_arc
    moving = v_end > 1e-9
    end_slope = min(steer_slope, vehicle.omega_max / v_end) if moving else steer_slope
    sign = np.sign(ln)
    cells = [max(2, int(math.ceil(abs(v) / step))) for v in ln]
    wb = vehicle.wheelbase
    h = 1e-6
    batch = np.vstack([np.zeros(n), h * np.diag(sign)])  # the point and its n perturbations

    floor = 0.02  # shortest segment (m) the correction may leave
    last = math.inf
    for it in range(iterations + 1):
        lv = ln[None, :] + batch
        ramps = [_ramps(row, held, phi_end, steer_slope, end_slope, moving) for row in lv]
        if any(r is None for r in ramps):
            return None
        ends = _drive(start, lv, np.stack(ramps), held, cells, wb)
        e = ends - target
        e[:, 2] = (e[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
        r = e[0]
        err = float(np.max(np.abs(r)))
        if err <= tol:
            segs = _drive(start, ln[None, :], ramps[0][None], held, cells, wb, full=True)
            return segs, ln
        # no convergence in sight: the residual must at least halve every second step
        if it == iterations or (it >= 2 and err > 0.5 * last):
            return None
        if it % 2 == 0:
            last = err
        jac = ((e[1:] - r) / (h * sign[:, None])).T  # (3, n)
        # damped Gauss-Newton, at most 0.5 m per segment and step
        d = np.linalg.solve(jac.T @ jac + 1e-4 * np.eye(n), -jac.T @ r)
        d *= min(1.0, 0.5 / max(float(np.max(np.abs(d))), 1e-12))
        ln = np.where(sign * (ln + d) < floor, sign * floor, ln + d)
    return None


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
    steer at ``Omega_max / speed`` (:func:`_ramps`)."""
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


def joint_steps(states: np.ndarray, first: int, spacing: float) -> np.ndarray:
    """Steps of a reference (``states`` (M+1, 5) on the control grid) where a shot may join it:
    from step ``first`` on, about ``spacing`` m of travel of P apart, with every gear change
    (the step of least speed between two of opposite gear) and the step where the reference
    reaches its final state (its goal hold begins)."""
    st = np.asarray(states, float)
    first = min(max(int(first), 0), len(st) - 1)
    moves = np.any(np.abs(np.diff(st, axis=0)) > 1e-12, axis=1)
    end = int(np.nonzero(moves)[0][-1]) + 1 if np.any(moves) else 0
    end = max(end, first)
    travel = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(st[:, :2], axis=0).T))])
    idx = np.arange(first, end + 1)
    marks = np.floor((travel[idx] - travel[first]) / spacing)
    keep = idx[np.concatenate([[True], np.diff(marks) > 0])]
    v = st[first : end + 1, 3]
    sg = np.sign(np.where(np.abs(v) > 1e-6, v, 0.0))
    nz = np.nonzero(sg)[0]
    flips = nz[1:][sg[nz[1:]] != sg[nz[:-1]]]
    cusps = [first + int(k - 1 + np.argmin(np.abs(v[k - 1 : k + 1]))) for k in flips]
    return np.union1d(np.union1d(keep, cusps), [end]).astype(int)


def _world(poses: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Poses (K, 3) given in the frames (K, 3) of their stops, in the world frame."""
    c, sn = np.cos(frames[:, 2]), np.sin(frames[:, 2])
    return np.stack(
        [
            frames[:, 0] + c * poses[:, 0] - sn * poses[:, 1],
            frames[:, 1] + sn * poses[:, 0] + c * poses[:, 1],
            frames[:, 2] + poses[:, 2],
        ],
        -1,
    )


def _after(first: Trajectory | None, second: Trajectory) -> Trajectory:
    """``first`` (ending at rest) then ``second`` (starting there at its time 0)."""
    if first is None:
        return second
    t = np.concatenate([first.t, second.t[1:] + first.t[-1]])
    states = np.concatenate([first.states, second.states[1:]])
    controls = np.concatenate([first.controls[:-1], second.controls])
    return Trajectory(t, states, controls)


def _session(scene: PlanningSession | ObstacleMap, vehicle, field=None) -> PlanningSession:
    """``scene`` as a planning session (one made on it when it is an obstacle map)."""
    if isinstance(scene, PlanningSession):
        return scene
    return PlanningSession.of_map(scene, vehicle, field)


def clear_stops(
    state,
    scene: PlanningSession | ObstacleMap,
    vehicle: VehicleParams,
    config: RecoveryConfig | None = None,
) -> list[tuple[Trajectory | None, np.ndarray]]:
    """The stops of ``state`` [x, y, theta, v, phi] whose sweep misses every obstacle (exact
    car rectangle every ``brake_step`` s, at most 6 cm of travel at 3 m/s): braking at
    ``vehicle.a_max`` with the steering moving towards its held value, straight, and full lock
    either way (:func:`brake_to_rest`), in ``scene`` (a planning session or an obstacle map).
    Each as (the braking trajectory or None for a car at rest, the state at rest). Empty when
    the car cannot stop clear of everything."""
    cfg = config or RecoveryConfig()
    state = np.asarray(state, float)
    if abs(state[3]) < 1e-9:
        return [(None, state)]
    session = _session(scene, vehicle)
    stops = []
    seen: set[float] = set()
    for target in (state[4], 0.0, vehicle.phi_max, -vehicle.phi_max):
        key = round(float(target), 9)
        if key in seen:
            continue
        seen.add(key)
        brake = brake_to_rest(state, vehicle, float(target), cfg.brake_step)
        if not np.any(session.collides(brake.states[:, :3], 0.0, vehicle)):
            stops.append((brake, brake.states[-1]))
    return stops


def recovery_shots(
    state,
    joint_states: np.ndarray,
    rest: np.ndarray,
    scene: PlanningSession | ObstacleMap,
    vehicle: VehicleParams,
    config: RecoveryConfig | None = None,
    field: DistanceField | None = None,
    stops: list | None = None,
) -> Iterator[Shot]:
    """Recovery candidates from ``state`` [x, y, theta, v, phi] back onto a reference, best
    first (module docstring). ``joint_states`` (T, 5): the states of the reference where the
    shot may join it (x, y, theta, v, phi; :func:`joint_steps`), ``rest`` (T,): the
    reference's travel (m) left after each. ``vehicle``: the car the shots are made for (the
    expert's planning car: its a_max and Omega_max bound the stop and the time course).
    ``scene``: the scene's planning session (or its obstacle map, with ``field`` its distance
    field if the caller has one; a caller that recovers often keeps one session per scene, so
    that the distance field of the screening's pre-test is built once); ``stops``: the
    :func:`clear_stops` of ``state`` if the caller has them already. Every yielded shot has been
    checked exactly with the config's ``margin`` along its samples; the caller certifies it as
    driven."""
    cfg = config or RecoveryConfig()
    state = np.asarray(state, float)
    js = np.atleast_2d(np.asarray(joint_states, float))
    rest = np.asarray(rest, float)
    if len(js) == 0:
        return
    speed = np.abs(js[:, 3])
    moving = speed > 0.05
    gear_at = np.where(js[:, 3] >= 0.0, 1.0, -1.0)
    session = _session(scene, vehicle, field)
    checker = session.checker(cfg.screen_margin, vehicle)
    phi_arc = cfg.steer_fraction * vehicle.phi_max
    radius = vehicle.wheelbase / math.tan(phi_arc)

    # 1. the stops
    stops = clear_stops(state, session, vehicle, cfg) if stops is None else stops
    if not stops:
        return

    # 2. the words, ranked over every stop together (one batch: the joints in each stop's
    # frame, the words from the origin), screened in chunks, best first
    n_t = len(js)
    stop_poses = np.array([end[:3] for _, end in stops])  # (S, 3)
    local = relative_pose(stop_poses[:, None, :], js[None, :, :3]).reshape(-1, 3)
    batch = rs_batch(np.zeros(3), local, radius)
    tile = (np.tile(gear_at, len(stops)), np.tile(speed, len(stops)))
    info = (*tile, np.tile(js[:, 4], len(stops)), np.tile(rest, len(stops)))
    cost = _ranking(batch, info, cfg, vehicle, phi_arc)  # (W, S * T)
    # only the best few words of every (stop, joint): the long detours rarely drive better
    per = min(cfg.words_per_joint, cost.shape[0])
    kth = np.partition(cost, per - 1, axis=0)[per - 1 : per, :]
    cost = np.where(cost <= kth, cost, np.inf)
    order = np.argsort(cost, axis=None)
    order = order[np.isfinite(cost.flat[order])][: cfg.max_screened]
    wi, ci = np.unravel_index(order, cost.shape)
    si, ti = np.divmod(ci, n_t)
    seen_paths: set[tuple] = set()
    yielded = 0
    c0, size = 0, min(16, cfg.chunk)  # a small first chunk: the best word is often free
    while c0 < len(order):
        rows = np.arange(c0, min(c0 + size, len(order)))
        c0, size = c0 + size, cfg.chunk
        which = np.stack([wi[rows], ci[rows]], -1)
        # a sparse pre-test first (most words that hit, hit over a long stretch), then the
        # words still in the running at screen_step
        poses, owner = batch.sample_many(which, 0.5)
        bad = np.zeros(len(rows), bool)
        np.logical_or.at(
            bad, owner, checker.classify(_world(poses, stop_poses[si[rows[owner]]]))[0]
        )
        live = np.nonzero(~bad)[0]
        if len(live):
            poses, owner = batch.sample_many(which[live], cfg.screen_step)
            poses = _world(poses, stop_poses[si[rows[live[owner]]]])
            hit, undecided = checker.classify(poses)
            bad_l = np.zeros(len(live), bool)
            np.logical_or.at(bad_l, owner, hit)
            u = undecided & ~bad_l[owner]
            if np.any(u):  # one exact call for every word still in the running
                np.logical_or.at(bad_l, owner[u], checker.exact(poses[u]))
            bad[live] = bad_l
        free = ~bad
        # 3. drivable shots of the free words, best first
        for r in rows[free]:
            s, w, k = int(si[r]), int(wi[r]), int(ti[r])
            word = batch.path(w, int(ci[r]))
            key = (s, word.word)  # one try per stop and word: the next tries differ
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
            if np.any(session.collides(poses[::2], cfg.margin, vehicle)):
                seen_paths.add(key)  # the same word to the next joints bulges the same way
                continue
            timed = _timed(segs, fitted, float(end[4]), float(js[k, 4]), vehicle, v_end,
                           cfg.sample_dt)  # fmt: skip
            if timed is None:
                continue
            seen_paths.add(key)
            t_stop = 0.0 if brake is None else float(brake.duration)
            yield Shot(_after(brake, timed), t_stop, k, f"{word.word}@{s}", int(r))
            yielded += 1
            if yielded >= cfg.tries:
                return
