"""Reeds-Shepp shortest paths for a car that drives forward and backward at a bounded curvature.

Written from the geometry of Reeds & Shepp (1990), "Optimal paths for a car that goes both
forwards and backwards". Lengths here are in units of the turning radius ``r`` inside the
formulas and in metres at the API. A path is a word of at most five segments, each an arc of
the left (L, curvature +1/r) or right (R, -1/r) circle, or a straight (S), with a *signed*
length: positive forward, negative backward.

Every candidate family is solved through the centres of its turning circles. With the start at
the origin heading along +x, the start's left circle is centred at (0, 1); the final pose
(x, y, phi) has its left circle at (x - sin phi, y + cos phi) and its right circle at
(x + sin phi, y - cos phi). Consecutive arcs of opposite turn are tangent circles (centres 2
apart); a straight is a common tangent. Eight base words are solved in closed form:

========  =========================  ============================================
family    word (signed lengths)       closed form
========  =========================  ============================================
CSC       L S L   (t, u, v)          u e^{it} = w_L
CSC       L S R   (t, u, v)          |w_R|^2 = u^2 + 4
CCC       L R L   (t, u, v)          w_L = 4 sin(u/2) e^{i(t - u/2)}
CCCC      L R L R (t, u, -u, v)      |w_R| / 2 = 2 cos u - 1
CCCC      L R L R (t, s, s, v)       |w_R|^2 / 4 = 5 - 4 cos s
CCSC      L R S L (t, -pi/2, u, v)   w_L = e^{it} (-2 + i (u - 2))
CCSC      L R S R (t, -pi/2, u, v)   w_R = i (u - 2) e^{it}
CCSCC     L R S L R (t,-pi/2,u,-pi/2,v)  w_R = e^{it} (-2 + i (u - 4))
========  =========================  ============================================

and each is applied to eight transforms of the goal — time-flip (x, y, phi) -> (-x, y, -phi)
negates every length; reflection (x, -y, -phi) swaps L and R; "backwards"
(x cos phi + y sin phi, x sin phi - y cos phi, phi) reverses the order of the segments — which
together generate the 48 words of Reeds & Shepp (C|C|C, C|CC, CC|C, CSC, CC|CC, C|CC|C,
C|C_{pi/2}SC, CSC_{pi/2}|C, C|C_{pi/2}SC_{pi/2}|C with all turn and gear patterns). Candidates
are not filtered by sign patterns: every one is a feasible path that reaches the goal, so the
minimum over a superset of the optimal family is still the optimum.

Everything is vectorised over goals: :func:`rs_length` evaluates thousands of queries with a
few dozen numpy operations (the non-holonomic heuristic of the hybrid A*), :func:`rs_paths`
returns all distinct candidate paths of one query sorted by length (the analytic expansion
tries them in order), and :class:`RSPath` samples poses at a given step.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Turn",
    "RSSegment",
    "RSPath",
    "rs_length",
    "rs_length_one",
    "rs_paths",
    "rs_shortest",
    "rs_batch",
    "RSBatch",
    "relative_pose",
    "word_endpoint",
]

_HALF_PI = 0.5 * math.pi


class Turn(enum.IntEnum):
    """Turning direction of a segment; the value is the sign of its curvature."""

    R = -1
    S = 0
    L = 1


_L, _S, _R = Turn.L, Turn.S, Turn.R


@dataclass(frozen=True)
class RSSegment:
    """One segment: ``turn`` (L, S or R) and ``length`` in metres, negative when backward."""

    turn: Turn
    length: float

    def __post_init__(self) -> None:
        if not isinstance(self.turn, Turn):
            object.__setattr__(self, "turn", Turn(self.turn))
        if not math.isfinite(self.length):
            raise ValueError(f"RSSegment.length must be finite, got {self.length!r}")

    @property
    def direction(self) -> int:
        """+1 forward, -1 backward (0 for a zero-length segment)."""
        return int(np.sign(self.length))


def _wrap(a):
    """Wrap to (-pi, pi]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def relative_pose(start, goal) -> np.ndarray:
    """``goal`` in the frame of ``start`` (both (..., 3) as x, y, theta): returns (..., 3)."""
    s = np.asarray(start, dtype=float)
    g = np.asarray(goal, dtype=float)
    c, sn = np.cos(s[..., 2]), np.sin(s[..., 2])
    dx = g[..., 0] - s[..., 0]
    dy = g[..., 1] - s[..., 1]
    return np.stack([c * dx + sn * dy, -sn * dx + c * dy, _wrap(g[..., 2] - s[..., 2])], axis=-1)


# ------------------------------------------------------------------------- base words
# Each base solver takes x, y, phi arrays (M,) of goals in units of the turning radius and
# returns a list of (word, lengths (M, k)) with NaN where the word has no solution.


def _polar(x, y):
    return np.hypot(x, y), np.arctan2(y, x)


def _circles(x, y, phi):
    s, c = np.sin(phi), np.cos(phi)
    wl = (x - s, y - 1.0 + c)  # final left centre - start left centre
    wr = (x + s, y - 1.0 - c)  # final right centre - start left centre
    return wl, wr


def _base_words(x, y, phi):
    (wlx, wly), (wrx, wry) = _circles(x, y, phi)
    rl, al = _polar(wlx, wly)
    rr, ar = _polar(wrx, wry)
    out = []
    nan = np.nan
    with np.errstate(invalid="ignore"):
        # L S L: the straight joins two left circles, parallel to the line of centres.
        t = _wrap(al)
        out.append(((_L, _S, _L), np.stack([t, rl, _wrap(phi - t)], -1)))

        # L S R: inner tangent, |w_R|^2 = u^2 + 4.
        ok = rr >= 2.0
        u = np.sqrt(np.where(ok, rr * rr - 4.0, nan))
        t = _wrap(ar + np.arctan2(2.0, u))
        out.append(((_L, _S, _R), np.stack([t, u, _wrap(t - phi)], -1)))

        # L R L: w_L = 4 sin(u/2) e^{i(t - u/2)}, |w_L| <= 4; the middle arc either way.
        ok = rl <= 4.0
        a = np.arcsin(np.where(ok, 0.25 * rl, nan))
        for u, shift in ((-2.0 * a, np.pi), (2.0 * a, 0.0)):
            t = _wrap(al + shift + 0.5 * u)
            out.append(((_L, _R, _L), np.stack([t, u, _wrap(phi - t + u)], -1)))

        # L R L R with middle arcs (u, -u): |w_R|/2 = 2 cos u - 1.
        cu = 0.25 * (2.0 + rr)
        ok = cu <= 1.0
        a = np.arccos(np.where(ok, cu, nan))
        for u in (a, -a):
            t = _wrap(ar + _HALF_PI + u)
            out.append(((_L, _R, _L, _R), np.stack([t, u, -u, _wrap(t - 2.0 * u - phi)], -1)))

        # L R L R with middle arcs (s, s): |w_R|^2/4 = 5 - 4 cos s.
        cs = (20.0 - rr * rr) / 16.0
        ok = (cs >= -1.0) & (cs <= 1.0)
        a = np.arccos(np.where(ok, cs, nan))
        for s in (a, -a):
            beta = np.arctan2(np.sin(s), 2.0 - np.cos(s))  # angle of 2 - e^{-is}
            t = _wrap(ar + _HALF_PI - beta)
            out.append(((_L, _R, _L, _R), np.stack([t, s, s, _wrap(t - phi)], -1)))

        # L R(-pi/2) S L: w_L = e^{it} (-2 + i (u - 2)).
        ok = rl >= 2.0
        d = np.sqrt(np.where(ok, rl * rl - 4.0, nan))
        for u in (2.0 + d, 2.0 - d):
            t = _wrap(al - np.arctan2(u - 2.0, -2.0))
            q = np.full_like(t, -_HALF_PI)
            out.append(((_L, _R, _S, _L), np.stack([t, q, u, _wrap(phi - t - _HALF_PI)], -1)))

        # L R(-pi/2) S R: w_R = i (u - 2) e^{it}.
        for u, beta in ((2.0 + rr, _HALF_PI), (2.0 - rr, -_HALF_PI)):
            t = _wrap(ar - beta)
            q = np.full_like(t, -_HALF_PI)
            out.append(((_L, _R, _S, _R), np.stack([t, q, u, _wrap(t + _HALF_PI - phi)], -1)))

        # L R(-pi/2) S L(-pi/2) R: w_R = e^{it} (-2 + i (u - 4)).
        ok = rr >= 2.0
        d = np.sqrt(np.where(ok, rr * rr - 4.0, nan))
        for u in (4.0 + d, 4.0 - d):
            t = _wrap(ar - np.arctan2(u - 4.0, -2.0))
            q = np.full_like(t, -_HALF_PI)
            out.append(((_L, _R, _S, _L, _R), np.stack([t, q, u, q, _wrap(t - phi)], -1)))
    return out


def _transforms(q: np.ndarray) -> np.ndarray:
    """The 8 transformed goals (8, N, 3): index bits 1 = time-flip, 2 = reflect, 4 = backwards."""
    x, y, phi = q[..., 0], q[..., 1], q[..., 2]
    c, s = np.cos(phi), np.sin(phi)
    xb, yb = x * c + y * s, x * s - y * c
    out = []
    for back in (False, True):
        bx, by = (xb, yb) if back else (x, y)
        for refl in (False, True):
            for flip in (False, True):
                tx = -bx if flip else bx
                ty = -by if refl else by
                tp = phi * (-1.0 if flip else 1.0) * (-1.0 if refl else 1.0)
                out.append(np.stack([tx, ty, tp], -1))
    return np.stack(out)


def _unit_length(q: np.ndarray) -> np.ndarray:
    """Shortest length for goals q (N, 3) in units of the radius (start at the origin)."""
    tq = _transforms(q).reshape(-1, 3)
    best = np.full(tq.shape[0], np.inf)
    for _, lengths in _base_words(tq[:, 0], tq[:, 1], tq[:, 2]):
        tot = np.abs(lengths).sum(axis=1)
        best = np.fmin(best, tot)
    return best.reshape(8, -1).min(axis=0)


def rs_length(start, goal, radius: float) -> np.ndarray:
    """Length in metres of the shortest Reeds-Shepp path from each start to each goal.

    ``start`` and ``goal`` broadcast against each other, shape (..., 3) as (x, y, theta) with
    lengths in metres. ``radius`` is the minimum turning radius of the reference point.
    """
    if not (radius > 0 and math.isfinite(radius)):
        raise ValueError(f"radius must be a finite positive number, got {radius!r}")
    q = relative_pose(start, goal)
    shape = q.shape[:-1]
    q = q.reshape(-1, 3).copy()
    q[:, :2] /= radius
    return (_unit_length(q) * radius).reshape(shape)


# ----------------------------------------------------------------------------- paths
def _advance(pose, turn: int, length: float, radius: float):
    """Pose (3,) after one segment of signed ``length`` metres (exact)."""
    x, y, th = pose
    if turn == 0:
        return np.array([x + length * math.cos(th), y + length * math.sin(th), th])
    k = turn / radius
    th2 = th + k * length
    return np.array(
        [x + (math.sin(th2) - math.sin(th)) / k, y - (math.cos(th2) - math.cos(th)) / k, th2]
    )


def _sample_segment(pose, turn: int, s: np.ndarray, radius: float) -> np.ndarray:
    """Poses (len(s), 3) at signed travel ``s`` (metres) along one segment from ``pose``."""
    x, y, th = pose
    if turn == 0:
        return np.stack([x + s * math.cos(th), y + s * math.sin(th), np.full_like(s, th)], -1)
    k = turn / radius
    th2 = th + k * s
    return np.stack(
        [x + (np.sin(th2) - math.sin(th)) / k, y - (np.cos(th2) - math.cos(th)) / k, th2], -1
    )


def word_endpoint(start, segments: Sequence[RSSegment], radius: float) -> np.ndarray:
    """End pose (3,) of a word of segments driven from ``start`` (exact integration)."""
    pose = np.asarray(start, dtype=float).copy()
    for seg in segments:
        pose = _advance(pose, int(seg.turn), seg.length, radius)
    return pose


@dataclass(frozen=True, eq=False)
class RSPath:
    """A Reeds-Shepp path from ``start`` (x, y, theta) with turning radius ``radius`` (m).

    ``segments`` carry signed lengths in metres. ``length`` is the total travel (m) and
    ``n_cusps`` the number of gear changes (sign changes between non-empty segments).
    """

    start: tuple[float, float, float]
    segments: tuple[RSSegment, ...]
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", tuple(float(v) for v in self.start))
        object.__setattr__(self, "segments", tuple(self.segments))
        if not (self.radius > 0 and math.isfinite(self.radius)):
            raise ValueError(f"RSPath.radius must be a finite positive number, got {self.radius!r}")

    @property
    def length(self) -> float:
        return float(sum(abs(s.length) for s in self.segments))

    @property
    def n_cusps(self) -> int:
        dirs = [s.direction for s in self.segments if s.direction != 0]
        return sum(1 for a, b in zip(dirs, dirs[1:], strict=False) if a != b)

    @property
    def end(self) -> np.ndarray:
        """End pose (3,) by exact integration of the segments."""
        return word_endpoint(self.start, self.segments, self.radius)

    @property
    def word(self) -> str:
        """e.g. ``"L+R-S-L-"``."""
        return "".join(f"{s.turn.name}{'+' if s.length >= 0 else '-'}" for s in self.segments)

    def sample(self, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Poses at no more than ``step`` metres of travel apart, every segment end included.

        Returns ``(poses (M, 3), directions (M,), turns (M,), s (M,))``: ``directions[i]`` (+1/-1)
        and ``turns[i]`` (the curvature sign) describe the motion from sample i to i+1 (the
        last sample repeats the last segment's), ``s`` is the travel from the start (metres).
        Theta is continuous (not wrapped). Vectorised: one closed form for all samples.
        """
        if not (step > 0 and math.isfinite(step)):
            raise ValueError(f"step must be a finite positive number, got {step!r}")
        segs = [g for g in self.segments if abs(g.length) > 1e-12]
        start = np.asarray(self.start, dtype=float)
        if not segs:
            return start[None].copy(), np.ones(1, int), np.zeros(1, int), np.zeros(1)
        heads = [start]
        for g in segs[:-1]:
            heads.append(_advance(heads[-1], int(g.turn), g.length, self.radius))
        heads = np.array(heads)
        lengths = np.array([g.length for g in segs])
        turns = np.array([int(g.turn) for g in segs])
        counts = np.maximum(1, np.ceil(np.abs(lengths) / step - 1e-9).astype(int))
        seg_id = np.repeat(np.arange(len(segs)), counts)
        first = np.concatenate([[0], np.cumsum(counts)[:-1]])
        frac = (np.arange(seg_id.size) - first[seg_id] + 1) / counts[seg_id]
        sl = frac * lengths[seg_id]  # signed travel within the segment
        x0, y0, t0 = heads[seg_id, 0], heads[seg_id, 1], heads[seg_id, 2]
        k = turns[seg_id] / self.radius
        th = t0 + k * sl
        straight = turns[seg_id] == 0
        ks = np.where(straight, 1.0, k)
        x = np.where(straight, x0 + sl * np.cos(t0), x0 + (np.sin(th) - np.sin(t0)) / ks)
        y = np.where(straight, y0 + sl * np.sin(t0), y0 - (np.cos(th) - np.cos(t0)) / ks)
        poses = np.concatenate([start[None], np.stack([x, y, th], -1)])
        dirs = np.where(lengths[seg_id] > 0, 1, -1)
        trn = turns[seg_id]
        s_travel = np.concatenate([[0.0], np.cumsum(np.abs(lengths))[:-1]])[seg_id] + np.abs(sl)
        return (
            poses,
            np.append(dirs, dirs[-1]),
            np.append(trn, trn[-1]),
            np.concatenate([[0.0], s_travel]),
        )

    def __repr__(self) -> str:
        return f"RSPath({self.word}, length={self.length:.4f})"


def _candidates_unit(q: np.ndarray):
    """All candidate (word, lengths (k,)) for one goal q (3,) in unit radius, untransformed."""
    tq = _transforms(q[None])[:, 0, :]  # (8, 3)
    out = []
    for word, lengths in _base_words(tq[:, 0], tq[:, 1], tq[:, 2]):
        for j in range(8):
            ln = lengths[j]
            if not np.all(np.isfinite(ln)):
                continue
            flip, refl, back = bool(j & 1), bool(j & 2), bool(j & 4)
            w = [Turn(-int(c)) if refl else c for c in word]
            ln = -ln if flip else ln
            if back:
                w = w[::-1]
                ln = ln[::-1]
            out.append((tuple(w), ln))
    return out


def rs_paths(start, goal, radius: float, tol: float = 1e-6) -> list[RSPath]:
    """Every distinct candidate path from ``start`` to ``goal``, shortest first.

    Candidates whose integrated end misses the goal by more than ``tol`` (numerical corner
    cases) are dropped; zero-length segments are removed; duplicates are merged.
    """
    if not (radius > 0 and math.isfinite(radius)):
        raise ValueError(f"radius must be a finite positive number, got {radius!r}")
    start = np.asarray(start, dtype=float)
    goal = np.asarray(goal, dtype=float)
    q = relative_pose(start, goal).astype(float)
    q[:2] /= radius
    cands = _candidates_unit(q)
    cands.sort(key=lambda c: float(np.abs(c[1]).sum()))
    seen = set()
    out = []
    gx, gy, gth = goal
    for word, ln in cands:
        segs = tuple(
            RSSegment(t, float(v) * radius) for t, v in zip(word, ln, strict=True) if abs(v) > 1e-10
        )
        key = tuple((int(s.turn), round(s.length, 6)) for s in segs)
        if key in seen:
            continue
        seen.add(key)
        path = RSPath(tuple(start), segs, radius)
        e = path.end
        if math.hypot(e[0] - gx, e[1] - gy) > tol or abs(_wrap(e[2] - gth)) > tol / max(
            radius, 1.0
        ):
            continue
        out.append(path)
    return out


def rs_shortest(start, goal, radius: float) -> RSPath:
    """The shortest Reeds-Shepp path from ``start`` to ``goal`` (poses (3,), metres, radians)."""
    paths = rs_paths(start, goal, radius)
    if not paths:  # cannot happen for finite input (CSC always has a solution)
        raise ValueError(f"no Reeds-Shepp path from {start!r} to {goal!r}")
    return paths[0]


# ------------------------------------------------------------------ scalar length (fast path)
def _unit_length_one(x: float, y: float, phi: float) -> float:
    """Shortest length of one goal in unit radius; pure-Python twin of :func:`_unit_length`.

    The hybrid A* evaluates one node at a time, where numpy's per-call overhead would dominate;
    a test checks that both give the same numbers.
    """
    two_pi = 2.0 * math.pi
    pi = math.pi

    def wrap(a: float) -> float:  # |a wrapped to (-pi, pi]|: only magnitudes are summed
        return abs(pi - (pi - a) % two_pi)

    c, s = math.cos(phi), math.sin(phi)
    xb, yb = x * c + y * s, x * s - y * c
    best = math.inf
    for bx, by in ((x, y), (xb, yb)):
        for tx, ty, tp in ((bx, by, phi), (-bx, by, -phi), (bx, -by, -phi), (-bx, -by, phi)):
            st, ct = math.sin(tp), math.cos(tp)
            wlx, wly = tx - st, ty - 1.0 + ct
            wrx, wry = tx + st, ty - 1.0 - ct
            rl, al = math.hypot(wlx, wly), math.atan2(wly, wlx)
            rr, ar = math.hypot(wrx, wry), math.atan2(wry, wrx)
            # L S L
            t = wrap(al)
            best = min(best, t + rl + wrap(tp - al))
            # L S R
            if rr >= 2.0:
                u = math.sqrt(rr * rr - 4.0)
                t = ar + math.atan2(2.0, u)
                best = min(best, wrap(t) + u + wrap(t - tp))
            # L R L
            if rl <= 4.0:
                a = math.asin(0.25 * rl)
                for u, shift in ((-2.0 * a, pi), (2.0 * a, 0.0)):
                    t = al + shift + 0.5 * u
                    best = min(best, wrap(t) + abs(u) + wrap(tp - t + u))
            # L R L R (u, -u)
            cu = 0.25 * (2.0 + rr)
            if cu <= 1.0:
                a = math.acos(cu)
                for u in (a, -a):
                    t = ar + 0.5 * pi + u
                    best = min(best, wrap(t) + 2.0 * abs(u) + wrap(t - 2.0 * u - tp))
            # L R L R (s, s)
            cs = (20.0 - rr * rr) / 16.0
            if -1.0 <= cs <= 1.0:
                a = math.acos(cs)
                for sv in (a, -a):
                    t = ar + 0.5 * pi - math.atan2(math.sin(sv), 2.0 - math.cos(sv))
                    best = min(best, wrap(t) + 2.0 * abs(sv) + wrap(t - tp))
            # L R(-pi/2) S L
            if rl >= 2.0:
                d = math.sqrt(rl * rl - 4.0)
                for u in (2.0 + d, 2.0 - d):
                    t = al - math.atan2(u - 2.0, -2.0)
                    best = min(best, wrap(t) + 0.5 * pi + abs(u) + wrap(tp - t - 0.5 * pi))
            # L R(-pi/2) S R
            for u, beta in ((2.0 + rr, 0.5 * pi), (2.0 - rr, -0.5 * pi)):
                t = ar - beta
                best = min(best, wrap(t) + 0.5 * pi + abs(u) + wrap(t + 0.5 * pi - tp))
            # L R(-pi/2) S L(-pi/2) R
            if rr >= 2.0:
                d = math.sqrt(rr * rr - 4.0)
                for u in (4.0 + d, 4.0 - d):
                    t = ar - math.atan2(u - 4.0, -2.0)
                    best = min(best, wrap(t) + pi + abs(u) + wrap(t - tp))
    return best


def rs_length_one(start, goal, radius: float) -> float:
    """:func:`rs_length` for a single pair of poses, without numpy overhead (metres)."""
    sx, sy, sth = float(start[0]), float(start[1]), float(start[2])
    c, s = math.cos(sth), math.sin(sth)
    dx, dy = float(goal[0]) - sx, float(goal[1]) - sy
    return radius * _unit_length_one(
        (c * dx + s * dy) / radius, (-s * dx + c * dy) / radius, float(goal[2]) - sth
    )


# ------------------------------------------------------------------ batched candidate tables
@dataclass(frozen=True, eq=False)
class RSBatch:
    """Every candidate word from one start to each of ``T`` goals, as padded arrays.

    ``turns``: (W, 5) int curvature signs of W candidate words (zero-padded with S);
    ``lengths``: (W, T, 5) signed segment lengths in metres, NaN where a word has no solution
    for that goal. Row ``w`` of both describes the same word, segments in driving order.
    """

    start: np.ndarray
    goals: np.ndarray
    radius: float
    turns: np.ndarray
    lengths: np.ndarray

    def path(self, w: int, t: int) -> RSPath:
        """The candidate ``w`` towards goal ``t`` as an :class:`RSPath` (empty segments dropped)."""
        segs = tuple(
            RSSegment(Turn(int(k)), float(v))
            for k, v in zip(self.turns[w], self.lengths[w, t], strict=True)
            if abs(v) > 1e-10
        )
        return RSPath(tuple(self.start), segs, self.radius)

    def sample_many(self, which: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
        """Sample several candidates at once: ``which`` (n, 2) rows of (word, goal) indices.

        Returns ``(poses (M, 3), owner (M,))``: poses along every chosen path no more than
        ``step`` metres apart (the start pose excluded, every segment end included), and the
        row of ``which`` each pose belongs to.
        """
        which = np.asarray(which, dtype=int).reshape(-1, 2)
        ln = self.lengths[which[:, 0], which[:, 1]]  # (n, 5)
        tn = self.turns[which[:, 0]]  # (n, 5)
        n = ln.shape[0]
        k = tn / self.radius
        heads = np.empty((n, 5, 3))
        pose = np.broadcast_to(self.start, (n, 3)).copy()
        for j in range(5):
            heads[:, j] = pose
            th2 = pose[:, 2] + k[:, j] * ln[:, j]
            st = tn[:, j] == 0
            ks = np.where(st, 1.0, k[:, j])
            c0, s0 = np.cos(pose[:, 2]), np.sin(pose[:, 2])
            pose = np.stack(
                [
                    np.where(st, pose[:, 0] + ln[:, j] * c0, pose[:, 0] + (np.sin(th2) - s0) / ks),
                    np.where(st, pose[:, 1] + ln[:, j] * s0, pose[:, 1] - (np.cos(th2) - c0) / ks),
                    th2,
                ],
                -1,
            )
        counts = np.where(np.abs(ln) > 1e-12, np.ceil(np.abs(ln) / step - 1e-9), 0).astype(int)
        flat = counts.reshape(-1)
        seg = np.repeat(np.arange(n * 5), flat)
        first = np.concatenate([[0], np.cumsum(flat)[:-1]])
        frac = (np.arange(seg.size) - first[seg] + 1) / np.maximum(flat[seg], 1)
        row, col = np.divmod(seg, 5)
        sl = frac * ln[row, col]
        h = heads[row, col]
        kk = k[row, col]
        st = tn[row, col] == 0
        ks = np.where(st, 1.0, kk)
        th = h[:, 2] + kk * sl
        c0, s0 = np.cos(h[:, 2]), np.sin(h[:, 2])
        x = np.where(st, h[:, 0] + sl * c0, h[:, 0] + (np.sin(th) - s0) / ks)
        y = np.where(st, h[:, 1] + sl * s0, h[:, 1] - (np.cos(th) - c0) / ks)
        return np.stack([x, y, th], -1), row


def rs_batch(start, goals, radius: float) -> RSBatch:
    """All Reeds-Shepp candidates from ``start`` (3,) to each of ``goals`` (T, 3), vectorised."""
    if not (radius > 0 and math.isfinite(radius)):
        raise ValueError(f"radius must be a finite positive number, got {radius!r}")
    start = np.asarray(start, dtype=float)
    goals = np.atleast_2d(np.asarray(goals, dtype=float))
    q = relative_pose(start, goals)
    q[:, :2] /= radius
    n_goals = q.shape[0]
    tq = _transforms(q).reshape(-1, 3)  # (8 * T, 3), transform-major
    j = np.arange(8)
    flip = np.where(j & 1, -1.0, 1.0)[:, None, None]
    refl = np.where(j & 2, -1, 1)[:, None]
    back = (j & 4) > 0
    turns, lengths = [], []
    for word, ln in _base_words(tq[:, 0], tq[:, 1], tq[:, 2]):
        k = ln.shape[-1]
        lj = ln.reshape(8, n_goals, k) * (radius * flip)
        lj[back] = lj[back][..., ::-1]
        tw = np.zeros((8, 5), dtype=int)
        tw[:, :k] = np.array([int(c) for c in word])[None, :] * refl
        tw[back, :k] = tw[back, :k][:, ::-1]
        lp = np.zeros((8, n_goals, 5))
        lp[..., :k] = lj
        turns.append(tw)
        lengths.append(lp)
    return RSBatch(start, goals, float(radius), np.concatenate(turns), np.concatenate(lengths))
