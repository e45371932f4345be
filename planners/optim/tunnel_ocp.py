"""The tunnel-based optimal control problem (5) of the paper with within-box constraints (7).

Problem (all units SI: m, s, rad)::

    minimise    t_f + w1 * sum_k a_k^2 dt + w2 * sum_k omega_k^2 dt          (4), dt = t_f / N
    subject to  s_{k+1} = s_k + dt * f(s_k, u_k)                            (1), explicit Euler
                |a|, |v|, |omega|, |phi| within the bounds                  (2)
                all 7 profiles fixed at both ends                           (3)
                A_{k,j} p_j(s_k) <= b_{k,j}   for every active slot j       (7a)/(7b) with (8)

where ``p_j(s) = (x, y) + R(theta) o_j`` is a point of the car at offset ``o_j`` in the vehicle
frame: a disc centre ``(d_j, 0)`` of eq. (6a) for the paper's form, or a body corner for the
exact-footprint form. Each slot holds the four half-planes of one oriented box
(``planners.datatypes.Tunnel.halfplanes``). OCP node ``i`` of ``N_fe`` uses representative box
``floor(i * N_R / N_fe)``, which keeps the constraints linear in the box data with a free t_f.

The rows reach the OCP linear in ``(x, y, cos theta, sin theta)`` with four coefficients each
(:class:`LinearRows`); for the footprint form the 8 of its 16 rows per node that cannot bind
are left out (:func:`linear_rows`), so every form costs 8 rows per node (discs: 2 x 4; mixed:
either). One solver is built per (N_fe, rows per node, solver settings) and cached (solvers of
one size with other settings, e.g. the refinement's initial barrier parameter, share its
expression graph); the row coefficients, boundary values and bounds are parameters, so a new
case costs no rebuild.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from ..datatypes import Configuration, Trajectory, Tunnel
from ..vehicle import VehicleParams
from .boundary import Boundary, boundary_from
from .settings import OcpSolution, OcpWeights, SolverSettings
from .stage_problem import StageProblem

__all__ = [
    "BoxConstraints",
    "LinearRows",
    "box_index",
    "box_constraints",
    "element_midpoints",
    "linear_rows",
    "row_problem",
    "solve_tunnel_ocp",
    "tunnel_problem",
]

_ROWS = 4  # half-planes per box
_PAD_BOUND = 1.0  # the bound of a padding row (its left-hand side is the constant 0)


def box_index(n_fe: int, n_r: int) -> np.ndarray:
    """Representative box of each OCP node: ``floor(i * N_R / N_fe)`` for i = 0..N_fe."""
    if n_fe < 1 or n_r < 1:
        raise ValueError(f"N_fe and N_R must be positive, got N_fe={n_fe!r}, N_R={n_r!r}")
    return (np.arange(n_fe + 1) * n_r) // n_fe


@dataclass(frozen=True, eq=False)
class BoxConstraints:
    """Point-in-box constraints per OCP node.

    ``offsets`` (N+1, S, 2): the constrained point of slot j at node k in the vehicle frame (m);
    ``A`` (N+1, S, 4, 2) and ``b`` (N+1, S, 4): ``A[k, j] @ p <= b[k, j]``; ``active`` (N+1, S).
    Inactive slots impose nothing. ``mid``: optional constraints of the same kind on the pose
    halfway through each element (N entries, see :func:`element_midpoints`).
    """

    offsets: np.ndarray
    A: np.ndarray
    b: np.ndarray
    active: np.ndarray
    mid: BoxConstraints | None = None

    def __post_init__(self) -> None:
        off = np.asarray(self.offsets, float)
        A = np.asarray(self.A, float)
        b = np.asarray(self.b, float)
        act = np.asarray(self.active, bool)
        if off.ndim != 3 or off.shape[2] != 2:
            raise ValueError(f"BoxConstraints.offsets must be (N+1, S, 2), got {off.shape}")
        n1, s = off.shape[:2]
        if A.shape != (n1, s, _ROWS, 2):
            raise ValueError(f"BoxConstraints.A must be {(n1, s, _ROWS, 2)}, got {A.shape}")
        if b.shape != (n1, s, _ROWS):
            raise ValueError(f"BoxConstraints.b must be {(n1, s, _ROWS)}, got {b.shape}")
        if act.shape != (n1, s):
            raise ValueError(f"BoxConstraints.active must be {(n1, s)}, got {act.shape}")
        if not np.all(np.isfinite(A)) or not np.all(np.isfinite(off)):
            raise ValueError("BoxConstraints.A and offsets must be finite")
        if np.any(np.isnan(b)) or not np.all(np.isfinite(b[act])):
            raise ValueError("BoxConstraints.b must be finite on active slots")
        for name, arr in (("offsets", off), ("A", A), ("b", b), ("active", act)):
            arr = arr.copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if self.mid is not None:
            if not isinstance(self.mid, BoxConstraints) or self.mid.mid is not None:
                raise ValueError("BoxConstraints.mid must be a BoxConstraints without its own mid")
            if self.mid.n_nodes != n1 - 1:
                raise ValueError(
                    f"BoxConstraints.mid must have {n1 - 1} entries (one per element), "
                    f"got {self.mid.n_nodes}"
                )

    @property
    def n_nodes(self) -> int:
        return self.offsets.shape[0]

    @property
    def n_slots(self) -> int:
        return self.offsets.shape[1]

    def points(self, states: np.ndarray) -> np.ndarray:
        """Constrained points (N+1, S, 2) at the given states (N+1, >=3)."""
        s = np.asarray(states, float)
        c, sn = np.cos(s[:, 2])[:, None], np.sin(s[:, 2])[:, None]
        ox, oy = self.offsets[..., 0], self.offsets[..., 1]
        return np.stack(
            [s[:, 0, None] + c * ox - sn * oy, s[:, 1, None] + sn * ox + c * oy], axis=-1
        )

    def violation(self, states: np.ndarray) -> np.ndarray:
        """Largest ``A p - b`` over the active slots of each node (N+1,); <= 0 means inside."""
        p = self.points(states)
        r = np.einsum("ksij,ksj->ksi", self.A, p) - np.where(np.isfinite(self.b), self.b, 0.0)
        r = np.where(self.active[..., None], r, -np.inf)
        return r.max(axis=(1, 2))

    def max_violation(self, states: np.ndarray) -> float:
        """Largest violation over the nodes and, if constrained, the element midpoints (m)."""
        v = float(np.max(self.violation(states), initial=-np.inf))
        if self.mid is not None:
            v = max(
                v, float(np.max(self.mid.violation(element_midpoints(states)), initial=-np.inf))
            )
        return v


def element_midpoints(states: np.ndarray) -> np.ndarray:
    """The states halfway through each element (N, 5): the average of its two nodes (heading
    unwrapped). Under explicit Euler this is the half step ``s_k + dt/2 f(s_k, u_k)``, and it is
    the pose the exact check (linear interpolation) meets there."""
    s = np.array(states, float)
    s[:, 2] = np.unwrap(s[:, 2])
    return 0.5 * (s[:-1] + s[1:])


def box_constraints(
    tunnels: Sequence[Tunnel],
    n_fe: int,
    active: np.ndarray | None = None,
    consecutive: bool = False,
    free_ends: bool = True,
    midpoints: bool | np.ndarray = False,
) -> BoxConstraints:
    """Constraints (7a)/(7b) from tunnels of ``N_R + 1`` boxes each, for ``N_fe`` elements.

    ``active`` (n_tunnels, N_R+1) switches boxes off (a node handled by another form).
    ``consecutive``: node i is also held in the box of node i-1, so that both ends of every
    element lie in one convex box (a recovery option; doubles the slots).
    ``free_ends``: no box constraint at nodes 0 and N, whose states eq. (3) fixes anyway.
    ``midpoints`` (a flag, or one per element): the pose halfway through element i (nodes
    i -> i+1) also lies in the box of node i and in that of node i+1 (``mid``). Each corner (or disc centre) then moves from box
    i into box i+1 through their common part: the first half-element within one convex box,
    the second within the other, so the car stays clear between the nodes too, up to the
    corners' arcs bulging off their chords (``r (1 - cos(dtheta/4))``, millimetres).
    The active (point, box) pairs of each node are packed into the fewest slots, so the paper's
    two-disc form needs 2 slots, the footprint form 4 and a mixed tunnel 4.
    """
    if not tunnels:
        raise ValueError("box_constraints needs at least one tunnel")
    n_box = tunnels[0].n_boxes
    for t in tunnels:
        if t.n_boxes != n_box:
            raise ValueError(f"tunnels differ in length: {t.n_boxes} vs {n_box}")
    m = len(tunnels)
    act = np.ones((m, n_box), bool) if active is None else np.asarray(active, bool)
    if act.shape != (m, n_box):
        raise ValueError(f"active must be {(m, n_box)}, got {act.shape}")
    idx = box_index(n_fe, n_box - 1)
    halves = [t.halfplanes() for t in tunnels]
    A_t = np.stack([h[0] for h in halves])  # (m, n_box, 4, 2)
    b_t = np.stack([h[1] for h in halves])  # (m, n_box, 4)
    off_t = np.array([t.offset for t in tunnels])  # (m, 2)
    sources = [idx]
    if consecutive:  # node i also in the box of node i-1 (where that is another box)
        sources.append(np.concatenate([[idx[0]], idx[:-1]]))
    # every (node, tunnel, source) that constrains: pack them into the fewest slots per node
    entries = []  # per node: list of (tunnel, box)
    for i in range(n_fe + 1):
        row = []
        if not (free_ends and (i == 0 or i == n_fe)):
            for si, src in enumerate(sources):
                if si > 0 and src[i] == idx[i]:
                    continue
                row += [(t, src[i]) for t in range(m) if act[t, src[i]]]
        entries.append(row)

    def pack(entries, mid=None):
        n_e = len(entries)
        n_slots = max(1, max(len(r) for r in entries))
        A = np.zeros((n_e, n_slots, 4, 2))
        b = np.full((n_e, n_slots, 4), np.inf)
        off = np.zeros((n_e, n_slots, 2))
        a_mask = np.zeros((n_e, n_slots), bool)
        for i, row in enumerate(entries):
            for j, (t, kb) in enumerate(row):
                A[i, j] = A_t[t, kb]
                b[i, j] = b_t[t, kb]
                off[i, j] = off_t[t]
                a_mask[i, j] = True
        return BoxConstraints(off, A, b, a_mask, mid)

    mid = None
    sel = np.broadcast_to(np.asarray(midpoints, bool), (n_fe,))
    if sel.any():  # element i: its midpoint in the boxes of nodes i and i+1
        mid_entries = []
        for i in range(n_fe):
            boxes = [idx[i]] if idx[i + 1] == idx[i] else [idx[i], idx[i + 1]]
            row = [(t, kb) for kb in boxes for t in range(m) if act[t, kb]] if sel[i] else []
            mid_entries.append(row)
        mid = pack(mid_entries)
    return pack(entries, mid)


# ---------------------------------------------------------------------------- row form
@dataclass(frozen=True, eq=False)
class LinearRows:
    """The constraints (7) as the OCP receives them: rows linear in ``(x, y, cos th, sin th)``.

    Row r of node k reads ``c[k,r,0] x + c[k,r,1] y + c[k,r,2] cos(th) + c[k,r,3] sin(th) <=
    ub[k,r]``: for a point at offset ``o`` in the vehicle frame and a box half-plane ``a.p <= b``,
    ``a.(x, y) + a.R(th) o = a.(x, y) + (a_x o_x + a_y o_y) cos th + (a_y o_x - a_x o_y) sin th``.
    ``mid_coef`` / ``mid_ub`` (N, R_mid): the same for the pose halfway through each element
    (``R_mid = 0``: none). Padding rows (``ub = inf``) impose nothing. ``pruned``: rows left out
    because a kept row dominates them (see :func:`linear_rows`); ``ends_free``: nodes 0 and N
    carry no node rows.
    """

    coef: np.ndarray  # (N+1, R, 4)
    ub: np.ndarray  # (N+1, R)
    pruned: int
    ends_free: bool
    mid_coef: np.ndarray | None = None  # (N, R_mid, 4)
    mid_ub: np.ndarray | None = None  # (N, R_mid)

    @property
    def n_rows(self) -> int:
        return int(self.coef.shape[1])

    @property
    def n_mid_rows(self) -> int:
        return 0 if self.mid_coef is None else int(self.mid_coef.shape[1])

    @staticmethod
    def _residual(coef, ub, states):
        s = np.asarray(states, float)
        basis = np.stack([s[:, 0], s[:, 1], np.cos(s[:, 2]), np.sin(s[:, 2])], axis=1)
        lhs = np.einsum("krj,kj->kr", coef, basis)
        fin = np.isfinite(ub)
        return np.where(fin, lhs - np.where(fin, ub, 0.0), -np.inf)

    def residual(self, states: np.ndarray) -> np.ndarray:
        """``lhs - ub`` of every node row (N+1, R) at the given states (N+1, >=3); <= 0 inside."""
        return self._residual(self.coef, self.ub, states)

    def max_residual(self, states: np.ndarray) -> float:
        """The largest residual over node rows and midpoint rows (m)."""
        v = float(np.max(self.residual(states), initial=-np.inf))
        if self.n_mid_rows:
            mid = element_midpoints(states)
            v = max(
                v, float(np.max(self._residual(self.mid_coef, self.mid_ub, mid), initial=-np.inf))
            )
        return v


def _rows_of(
    bc: BoxConstraints, headings: np.ndarray | None, prune: bool
) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """(coef, ub, number pruned, kept rows per entry) of one :class:`BoxConstraints`."""
    n1, n_s = bc.n_nodes, bc.n_slots
    A, b, off, act = bc.A, bc.b, bc.offsets, bc.active
    keep = np.broadcast_to(act[:, :, None], (n1, n_s, _ROWS)).copy()
    pruned = 0
    if prune and headings is not None:
        headings = np.asarray(headings, float).reshape(-1)
        if headings.shape != (n1,):
            raise ValueError(f"headings must have {n1} entries, got {headings.shape}")
        both = act[:, :, None] & act[:, None, :]
        same = both & np.all(A[:, :, None] == A[:, None, :], axis=(3, 4))
        same &= np.all(b[:, :, None] == b[:, None, :], axis=3)
        ox, oy = off[..., 0], off[..., 1]
        eqx = ox[:, :, None] == ox[:, None, :]
        eqy = oy[:, :, None] == oy[:, None, :]
        # four distinct corners of an axis-aligned rectangle: each member shares its x with
        # exactly one other member, its y with exactly one other, and no member coincides
        rect = (same.sum(axis=2) == 4) & ~np.any(same & eqx & eqy & ~np.eye(n_s, dtype=bool), 2)
        rect &= np.sum(same & eqx & ~eqy, axis=2) == 1
        rect &= np.sum(same & eqy & ~eqx, axis=2) == 1
        if rect.any():
            c, sn = np.cos(headings)[:, None, None], np.sin(headings)[:, None, None]
            mx = c * A[..., 0] + sn * A[..., 1]  # each row's normal in the car's frame
            my = -sn * A[..., 0] + c * A[..., 1]
            on_x = np.abs(mx) >= np.abs(my)
            q = np.where(on_x, np.sign(mx) * ox[..., None], np.sign(my) * oy[..., None])
            q_group = np.where(same[..., None], q[:, None, :, :], -np.inf).max(axis=2)
            drop = rect[..., None] & ~(q >= q_group)
            pruned = int(drop.sum())
            keep &= ~drop
    flat = keep.reshape(n1, n_s * _ROWS)
    counts = flat.sum(axis=1)
    n_rows = max(1, int(counts.max()))
    order = np.argsort(~flat, axis=1, kind="stable")[:, :n_rows]  # kept rows first, in order
    valid = np.take_along_axis(flat, order, axis=1)
    j, r = order // _ROWS, order % _ROWS
    k = np.arange(n1)[:, None]
    ax, ay = A[k, j, r, 0], A[k, j, r, 1]
    px, py = off[k, j, 0], off[k, j, 1]
    coef = np.stack([ax, ay, ax * px + ay * py, ay * px - ax * py], axis=-1)
    coef = np.where(valid[..., None], coef, 0.0)
    ub = np.where(valid, b[k, j, r], np.inf)
    return coef, ub, pruned, counts


def linear_rows(
    constraints: BoxConstraints, headings: np.ndarray | None = None, prune: bool = True
) -> LinearRows:
    """The rows of the OCP from point-in-box constraints, with dominated rows left out.

    Four slots of a node that hold the four corners of the car in one box (the footprint form)
    give 16 half-plane rows, but for a box side with normal ``n`` only the two corners of the
    car's side facing ``n`` can be outermost while the heading stays within 90 degrees of the
    heading they were picked for (``headings``, per node: the initial guess's). So 8 of the 16
    rows are dominated and dropped: the same feasible set for such headings, half the
    inequalities. :func:`solve_tunnel_ocp` checks every original row after the solve and
    solves again without pruning if one is violated. Other slots (discs, or anything that is
    not one box shared by four corners of an axis-aligned rectangle) keep their four rows.
    Midpoint constraints (``constraints.mid``) are pruned alike with the mean heading of the
    element's two nodes.
    """
    coef, ub, pruned, counts = _rows_of(constraints, headings, prune)
    mid_coef = mid_ub = None
    if constraints.mid is not None:
        mh = None
        if prune and headings is not None:
            h = np.unwrap(np.asarray(headings, float).reshape(-1))
            mh = 0.5 * (h[:-1] + h[1:])
        mid_coef, mid_ub, p_mid, _ = _rows_of(constraints.mid, mh, prune)
        pruned += p_mid
    ends_free = bool(counts[0] == 0 and counts[-1] == 0)
    return LinearRows(coef, ub, pruned, ends_free, mid_coef, mid_ub)


# ---------------------------------------------------------------------------- the problem
def _row_path(n: int, n_rows: int, n_mid: int):
    """Path rows of one stage: node rows, then (stages 0..N-1) the rows of the element's
    midpoint ``s + dt/2 f(s, u)`` (``dt = T / n``, eq. (1))."""

    def lin(p, off, x, y, th, count):
        c, sn = ca.cos(th), ca.sin(th)
        return [
            p[off + 4 * r] * x
            + p[off + 4 * r + 1] * y
            + p[off + 4 * r + 2] * c
            + p[off + 4 * r + 3] * sn
            for r in range(count)
        ]

    def path(is_last, s, u, p_k, glob):
        rows = lin(p_k, 0, s[0], s[1], s[2], n_rows)
        if n_mid and not is_last:
            h = s[5] / (2 * n)
            v = s[3]
            xm = s[0] + h * v * ca.cos(s[2])
            ym = s[1] + h * v * ca.sin(s[2])
            thm = s[2] + h * v * ca.tan(s[4]) / glob[0]
            rows += lin(p_k, 4 * n_rows, xm, ym, thm, n_mid)
        return ca.vertcat(*rows)

    return path


_CACHE_SIZE = 32  # built problems kept per process (the least recently used dropped first)
_problems: OrderedDict[tuple, StageProblem] = OrderedDict()
_lock = threading.Lock()  # guards _problems (a build runs outside it)


def _new_problem(
    n: int, n_rows: int, n_mid: int, ends_free: bool, settings: SolverSettings
) -> StageProblem:
    """A built problem. When one of the same structure with other solver settings is cached
    (e.g. the refinement's other initial barrier parameter), only the solver is built, on
    that problem's expression graph (:meth:`StageProblem.with_settings`: the same solver)."""
    with _lock:
        twin = next(
            (p for k, p in reversed(_problems.items()) if k[:4] == (n, n_rows, n_mid, ends_free)),
            None,
        )
    if twin is not None:
        return twin.with_settings(settings)
    n_path = n_rows + n_mid
    return StageProblem(
        n=n,
        n_aux=0,
        n_path=n_path,
        n_stage_param=4 * n_path,
        n_glob_param=0,
        path=_row_path(n, n_rows, n_mid),
        settings=settings,
        n_path_first=0 if ends_free and not n_mid else None,
        n_path_last=0 if ends_free else n_rows,
        path_with_controls=bool(n_mid),
        # with _row_path's source (hashed into the key) this determines the rows
        structure=("tunnel_rows", int(n_rows), int(n_mid), bool(ends_free)),
    )


def row_problem(
    n: int, n_rows: int, settings: SolverSettings, ends_free: bool = True, n_mid: int = 0
) -> tuple[StageProblem, float]:
    """The built solver for ``n`` elements, ``n_rows`` rows per node and ``n_mid`` rows per
    element midpoint, from the cache.

    ``ends_free``: nodes 0 and N have no node rows. Returns the problem and the time spent
    building it now (0 when it was cached).
    """
    key = (int(n), int(n_rows), int(n_mid), bool(ends_free), replace(settings, time_limit=None))
    with _lock:
        prob = _problems.get(key)
        if prob is not None:
            _problems.move_to_end(key)
            return prob, 0.0
    prob = _new_problem(*key)
    with _lock:
        _problems[key] = prob
        while len(_problems) > _CACHE_SIZE:
            _problems.popitem(last=False)
    return prob, prob.build_time


def tunnel_problem(n: int, n_slots: int, settings: SolverSettings) -> tuple[StageProblem, float]:
    """The built solver for ``n`` elements and ``n_slots`` boxes per node (4 rows each, free
    ends), from the cache. Returns the problem and the time spent building it now (0 when it
    was cached). With row pruning the footprint form needs only 2 slots' worth (8 rows)."""
    return row_problem(n, _ROWS * int(n_slots), settings, ends_free=True)


def solve_tunnel_ocp(
    guess: Trajectory,
    start: Configuration,
    goal: Configuration,
    constraints: BoxConstraints,
    vehicle: VehicleParams,
    weights: OcpWeights | None = None,
    settings: SolverSettings | None = None,
    time_limit: float | None = None,
    boundary: Boundary | None = None,
    prune: bool = True,
) -> OcpSolution:
    """Solve problem (5) with the within-box constraints, from the initial guess ``guess``.

    ``constraints.n_nodes - 1`` is N_fe. ``guess`` (e.g. Traj_P) is resampled to N_fe + 1
    nodes evenly in time. ``time_limit`` (s) overrides ``settings.time_limit`` for this call.
    ``prune``: leave out the rows the footprint form does not need (:func:`linear_rows`; the
    solution is checked against all of them). Solver failure, time-out and non-finite results
    come back as the solution's status. ``extra`` holds ``n_rows`` (rows per node),
    ``pruned_rows`` and ``compiled`` (whether compiled NLP functions ran).
    """
    weights = OcpWeights() if weights is None else weights
    settings = SolverSettings() if settings is None else settings
    n = constraints.n_nodes - 1
    limit = settings.time_limit if time_limit is None else time_limit
    bnd = boundary if boundary is not None else boundary_from(start, goal, guess)
    headings = np.unwrap(guess.resampled(n).theta) if prune else None
    rows = linear_rows(constraints, headings, prune=prune)
    sol = _solve_rows(guess, bnd, rows, vehicle, weights, settings, limit)
    if rows.pruned and sol.trajectory is not None:
        # a dropped row can only bind if the heading turned 90 degrees from the guess's
        kept = max(rows.max_residual(sol.trajectory.states), 0.0)
        every = max(constraints.max_violation(sol.trajectory.states), 0.0)
        if every > kept + 1e-7:
            full = linear_rows(constraints, None, prune=False)
            again = _solve_rows(guess, bnd, full, vehicle, weights, settings, limit)
            extra = dict(again.extra, unpruned_resolve=True)
            extra["cpu_time"] = sol.extra.get("cpu_time", 0.0) + again.extra.get("cpu_time", 0.0)
            return replace(
                again,
                solve_time=sol.solve_time + again.solve_time,
                build_time=sol.build_time + again.build_time,
                iterations=sol.iterations + again.iterations,
                extra=extra,
            )
    return sol


def _solve_rows(guess, bnd, rows: LinearRows, vehicle, weights, settings, limit) -> OcpSolution:
    n = rows.coef.shape[0] - 1
    n_mid = rows.n_mid_rows
    prob, build_time = row_problem(n, rows.n_rows, settings, rows.ends_free, n_mid)
    coef, ub = rows.coef, rows.ub
    if n_mid:  # stage k: node rows, then element k's midpoint rows (none at stage N)
        pad_c = np.zeros((1, n_mid, 4))
        pad_u = np.full((1, n_mid), np.inf)
        coef = np.concatenate([coef, np.concatenate([rows.mid_coef, pad_c])], axis=1)
        ub = np.concatenate([ub, np.concatenate([rows.mid_ub, pad_u])], axis=1)
    sp = coef.reshape(n + 1, -1)
    parts = []
    for k in range(n + 1):  # the bounds of the rows each stage has
        if k == n:
            parts.append(ub[k, : 0 if rows.ends_free else rows.n_rows])
        elif k == 0 and rows.ends_free and not n_mid:
            continue
        else:
            parts.append(ub[k])
    ubg = np.concatenate(parts) if parts else np.zeros(0)
    # padding rows read 0 <= ub: give them a finite bound. With both bounds infinite fatrop
    # keeps state of such rows from one solve to the next (results then depend on what the
    # same solver instance solved before); 0 <= 1 is always true and costs nothing.
    ubg = np.where(np.isfinite(ubg), ubg, _PAD_BOUND)
    lbg = np.full_like(ubg, -np.inf)
    sol = prob.solve(vehicle, weights, bnd, guess, sp, np.zeros(0), lbg, ubg, time_limit=limit)
    extra = dict(
        sol.extra,
        n_rows=rows.n_rows,
        n_mid_rows=n_mid,
        pruned_rows=rows.pruned,
        compiled=prob.compiled,
    )
    return replace(sol, build_time=build_time, extra=extra)
