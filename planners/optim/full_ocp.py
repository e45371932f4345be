"""The full collision-avoidance OCP: the paper's baseline (its Fig. 12 and reference [21]).

The same problem (5) as the tunnel OCP — cost (4), explicit-Euler kinematics (1), bounds (2),
boundary conditions (3), free t_f, the same initial guess — with the within-tunnel conditions
replaced by collision avoidance between the exact car rectangle and *every* obstacle at every
node, plus the car's corners inside the planning region.

Collision avoidance in OBCA's dual form (Zhang, Liniger, Borrelli, "Optimization-based
collision avoidance", IEEE TCST 2021). For a convex obstacle ``{y : A y <= b}`` (unit-normal
rows) and the car ``{R(theta) e + t : G e <= g}`` (``t`` the body centre, ``G = [I; -I]``,
``g = (L/2, W/2, L/2, W/2)``), their distance is at least ``d_min`` if and only if there are
``lambda >= 0`` and ``mu >= 0`` with::

    -g' mu + (A t - b)' lambda >= d_min,    G' mu + R(theta)' A' lambda = 0,    |A' lambda|^2 <= 1.

Why this form rather than the triangle-area point-in-polygon test of ref. [21]: it is exact for
the rectangle (no vertex-only test that two crossing rectangles can slip through), smooth (the
area test needs absolute values, non-differentiable wherever a vertex crosses an edge's line),
and it is the standard full-avoidance baseline of the parking literature. Non-convex obstacles
are split into convex pieces first (constrained Delaunay triangles, merged while convex).
The dual variables are per-stage auxiliary controls, so the problem keeps the stage structure.
Their initial guess comes from the best separating obstacle facet at each guessed pose:
``lambda = e_i``, ``mu`` from ``G' mu = -R' a_i``, which makes the first constraint read the
separation of the car from facet i.

Units: metres, seconds, radians.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace

import casadi as ca
import numpy as np
import shapely

from ..datatypes import Scenario, Trajectory
from ..vehicle import VehicleParams
from .boundary import boundary_from
from .settings import OcpSolution, OcpWeights, SolverSettings
from .stage_problem import StageProblem

__all__ = ["convex_pieces", "halfplanes_of", "solve_full_ocp", "FULL_OCP_SETTINGS"]

FULL_OCP_SETTINGS = SolverSettings(name="ipopt", max_iter=3000, time_limit=120.0)


# ------------------------------------------------------------------------ convex pieces
def _is_convex(poly) -> bool:
    return poly.area >= poly.convex_hull.area * (1.0 - 1e-9)


def convex_pieces(vertices: np.ndarray) -> list[np.ndarray]:
    """Split a simple polygon (k, 2) into convex pieces (each (m, 2), counter-clockwise).

    A convex polygon is returned as it is. Otherwise its constrained Delaunay triangles are
    merged greedily across shared edges while the union stays convex (Hertel-Mehlhorn style).
    """
    poly = shapely.Polygon(np.asarray(vertices, float)).buffer(0)
    if poly.geom_type != "Polygon":
        raise ValueError(f"obstacle is not a simple polygon ({poly.geom_type})")
    if _is_convex(poly):
        return [_ccw(np.asarray(shapely.normalize(poly).exterior.coords)[:-1])]
    tris = list(shapely.get_parts(shapely.constrained_delaunay_triangles(poly)))
    pieces = [t for t in tris if t.area > 1e-12]
    merged = True
    while merged:
        merged = False
        for i in range(len(pieces)):
            for j in range(i + 1, len(pieces)):
                shared = pieces[i].boundary.intersection(pieces[j].boundary)
                if shared.length <= 1e-9:
                    continue
                u = shapely.union(pieces[i], pieces[j]).buffer(0)
                if u.geom_type == "Polygon" and _is_convex(u):
                    pieces[i] = shapely.simplify(u, 0.0)
                    del pieces[j]
                    merged = True
                    break
            if merged:
                break
    return [_ccw(np.asarray(p.exterior.coords)[:-1]) for p in pieces]


def _ccw(v: np.ndarray) -> np.ndarray:
    x, y = v[:, 0], v[:, 1]
    area = 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    return v if area > 0 else v[::-1]


def halfplanes_of(piece: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward unit normals ``A`` (m, 2) and offsets ``b`` (m,) of a CCW convex polygon."""
    p1 = piece
    p2 = np.roll(piece, -1, axis=0)
    d = p2 - p1
    n = np.stack([d[:, 1], -d[:, 0]], axis=1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return n, np.einsum("ij,ij->i", n, p1)


# ---------------------------------------------------------------------------- dual guess
def _dual_guess(poses, pieces, vehicle):
    """lambda = e_i of the best separating facet, mu balancing it (see the module docstring)."""
    c_off = vehicle.centre_offset
    half = np.array([vehicle.length / 2, vehicle.width / 2])
    th = poses[:, 2]
    cen = poses[:, :2] + c_off * np.stack([np.cos(th), np.sin(th)], axis=1)
    out = []
    for A, b in pieces:
        # separation along facet i: a_i . t - b_i - (L/2 |r_x| + W/2 |r_y|), r = R' a_i
        rx = A[None, :, 0] * np.cos(th)[:, None] + A[None, :, 1] * np.sin(th)[:, None]
        ry = -A[None, :, 0] * np.sin(th)[:, None] + A[None, :, 1] * np.cos(th)[:, None]
        sep = cen @ A.T - b[None] - (half[0] * np.abs(rx) + half[1] * np.abs(ry))
        best = np.argmax(sep, axis=1)
        k = np.arange(len(poses))
        lam = np.zeros((len(poses), len(b)))
        lam[k, best] = 1.0
        r = np.stack([rx[k, best], ry[k, best]], axis=1)
        mu = np.concatenate([np.maximum(-r, 0.0), np.maximum(r, 0.0)], axis=1)
        out.append(np.concatenate([lam, mu], axis=1))
    return np.concatenate(out, axis=1) if out else np.zeros((len(poses), 0))


# ------------------------------------------------------------------------------ problem
def _path_fn(pieces: Sequence[tuple[np.ndarray, np.ndarray]], vehicle: VehicleParams):
    c_off = vehicle.centre_offset
    g = ca.DM([vehicle.length / 2, vehicle.width / 2, vehicle.length / 2, vehicle.width / 2])
    G = ca.DM([[1, 0], [0, 1], [-1, 0], [0, -1]])
    corners = np.array(
        [[x, y] for x, y in ((0, 2), (1, 2), (1, 3), (0, 3))], dtype=int
    )  # index pairs into body_box
    bb = vehicle.body_box()

    def path(is_last, s, aux, p_k, glob):
        x, y, th = s[0], s[1], s[2]
        c, sn = ca.cos(th), ca.sin(th)
        Rt = ca.vertcat(ca.horzcat(c, sn), ca.horzcat(-sn, c))  # R(theta)'
        t = ca.vertcat(x + c_off * c, y + c_off * sn)
        rows = []
        off = 0
        for A, b in pieces:
            m = len(b)
            lam = aux[off : off + m]
            mu = aux[off + m : off + m + 4]
            off += m + 4
            Ad = ca.DM(A)
            bd = ca.DM(b)
            rows.append(-ca.dot(g, mu) + ca.dot(Ad @ t - bd, lam))
            rows.append(G.T @ mu + Rt @ (Ad.T @ lam))
            v = Ad.T @ lam
            rows.append(ca.dot(v, v))
        # the four corners inside the planning region
        for ix, iy in corners:
            ox, oy = bb[ix], bb[iy]
            rows.append(x + c * ox - sn * oy)
            rows.append(y + sn * ox + c * oy)
        return ca.vertcat(*rows)

    return path


def solve_full_ocp(
    scenario: Scenario,
    guess: Trajectory,
    vehicle: VehicleParams | None = None,
    weights: OcpWeights | None = None,
    settings: SolverSettings | None = None,
    n_fe: int = 60,
    d_min: float = 0.0,
    time_limit: float | None = None,
) -> OcpSolution:
    """Solve problem (5) with collision avoidance against every obstacle (see module docstring).

    ``scenario`` in the local frame; ``guess`` (Traj_P) is resampled to ``n_fe + 1`` nodes.
    ``d_min`` (m): the clearance demanded between the car and each obstacle. The solver is built
    for this case (its size depends on the obstacles); ``build_time`` reports that separately
    from ``solve_time``. ``extra["n_pieces"]`` counts the convex obstacle pieces.
    """
    vehicle = VehicleParams() if vehicle is None else vehicle
    weights = OcpWeights() if weights is None else weights
    settings = FULL_OCP_SETTINGS if settings is None else settings
    if not (np.isfinite(d_min) and d_min >= 0):
        raise ValueError(f"d_min must be >= 0 m, got {d_min!r}")
    t0 = time.perf_counter()
    pieces = [halfplanes_of(pc) for poly in scenario.obstacles for pc in convex_pieces(poly)]
    n_aux = int(sum(len(b) + 4 for _, b in pieces))
    rows_per_stage = 4 * len(pieces) + 8
    prob = StageProblem(
        n=n_fe,
        n_aux=n_aux,
        n_path=rows_per_stage,
        n_stage_param=0,
        n_glob_param=0,
        path=_path_fn(pieces, vehicle),
        settings=replace(settings, time_limit=None),
    )
    build_time = time.perf_counter() - t0
    bnd = boundary_from(scenario.start, scenario.goal, guess)
    nodes = guess.resampled(n_fe)
    aux0 = _dual_guess(nodes.poses, pieces, vehicle).reshape(-1)
    lo = np.zeros(n_aux * (n_fe + 1))
    hi = np.full_like(lo, np.inf)
    region = scenario.region
    lb_stage, ub_stage = [], []
    for _A, _b in pieces:
        lb_stage += [d_min, 0.0, 0.0, -np.inf]
        ub_stage += [np.inf, 0.0, 0.0, 1.0]
    for _ in range(4):
        lb_stage += [region[0], region[1]]
        ub_stage += [region[2], region[3]]
    lbg = np.tile(lb_stage, n_fe + 1)
    ubg = np.tile(ub_stage, n_fe + 1)
    limit = settings.time_limit if time_limit is None else time_limit
    sol = prob.solve(
        vehicle,
        weights,
        bnd,
        guess,
        np.zeros((n_fe + 1, 0)),
        np.zeros(0),
        lbg,
        ubg,
        aux_guess=aux0,
        aux_bounds=(lo, hi),
        time_limit=limit,
    )
    extra = dict(sol.extra)
    extra.update(n_pieces=len(pieces), n_variables=prob.nw, n_constraints=prob.ng)
    extra.pop("aux", None)
    return replace(sol, build_time=build_time, extra=extra)
