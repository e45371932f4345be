"""Path assembly of the coarse search: pieces of motion joined into a :class:`CoarsePath`.

A *piece* is ``(poses (n, 3) including the first, gear, steer)``: one primitive of the search
tree, one Reeds-Shepp segment or a staging straight. The search chains them from its root,
reverses them for a search rooted at the goal, snaps the end onto the target and records where
the paper's two-disc cover fits.
"""

from __future__ import annotations

import math

import numpy as np

from ..datatypes import wrap_angle
from ..geometry import ObstacleMap
from ..vehicle import VehicleParams
from .path import CoarsePath
from .primitives import arc
from .reeds_shepp import RSPath

__all__ = ["chain", "rs_pieces", "reversed_pieces", "close", "assemble", "finish"]


def chain(nodes, ni: int, ds: float, wheelbase: float) -> list:
    """Pieces (poses incl. their first, search gear, steer) from the root to node ``ni``."""
    order = []
    while ni > 0:
        order.append(ni)
        ni = nodes[ni].parent
    order.reverse()
    pieces = []
    for k in order:
        nd = nodes[k]
        par = nodes[nd.parent]
        n = max(1, math.ceil(nd.length / ds - 1e-9))
        s = np.arange(1, n + 1) / n * nd.length
        wp = arc(par.pose, nd.phi, nd.direction, s, wheelbase)
        wp[-1] = nd.pose
        pieces.append((np.vstack([par.pose[None], wp]), nd.direction, nd.phi))
    return pieces


def rs_pieces(rs_path: RSPath, ds: float, phi_max: float) -> list:
    """Pieces of a Reeds-Shepp path, one per segment, sampled every ``ds`` or less."""
    pieces = []
    pose = np.asarray(rs_path.start, dtype=float)
    for seg in rs_path.segments:
        sub = RSPath(tuple(pose), (seg,), rs_path.radius)
        p = sub.sample(ds)[0]
        pieces.append((p, 1 if seg.length > 0 else -1, float(int(seg.turn)) * phi_max))
        pose = p[-1]
    return pieces


def reversed_pieces(pieces: list) -> list:
    """The same motion driven backwards in time (order, poses and gears reversed)."""
    return [(p[::-1].copy(), -d, phi) for p, d, phi in reversed(pieces)]


def close(pieces: list, target, from_goal: bool, omap: ObstacleMap, vehicle: VehicleParams):
    """Snap the end onto ``target`` exactly, orient start -> goal, build the CoarsePath."""
    end = pieces[-1][0]
    end[-1, :2] = target[:2]
    end[-1, 2] = end[-1, 2] + float(wrap_angle(target[2] - end[-1, 2]))
    root = pieces[0][0][0].copy()
    if from_goal:
        pieces = reversed_pieces(pieces)
    return finish(pieces, target if from_goal else root, omap, vehicle)


def assemble(nodes, ni, conn, target, from_goal, ds, omap: ObstacleMap, vehicle: VehicleParams):
    """Root -> node (primitives) -> Reeds-Shepp -> staging straight -> target."""
    pieces = chain(nodes, ni, ds, vehicle.wheelbase)
    rs_path, (_, offset) = conn
    pieces += rs_pieces(rs_path, ds, vehicle.phi_max)
    if offset != 0.0:
        n = max(1, math.ceil(abs(offset) / ds - 1e-9))
        last = pieces[-1][0][-1]
        t = np.linspace(0.0, 1.0, n + 1)[:, None]
        sp = last[None] + t * (np.append(target[:2], last[2]) - last)[None]
        sp[:, 2] = last[2]
        pieces.append((sp, int(-np.sign(offset)), 0.0))
    return close(pieces, target, from_goal, omap, vehicle)


def finish(
    pieces: list, start: np.ndarray, omap: ObstacleMap, vehicle: VehicleParams, fit: bool = True
) -> CoarsePath:
    """The path through ``pieces`` from ``start``; ``fit=False`` skips the disc-fit record
    (all False) for intermediate paths."""
    poses = [pieces[0][0][:1]]
    dirs, phis = [], []
    for p, d, phi in pieces:
        if len(p) < 2:
            continue
        poses.append(p[1:])
        dirs.append(np.full(len(p) - 1, d))
        phis.append(np.full(len(p) - 1, phi))
    P = np.concatenate(poses)
    P[:, 2] = np.unwrap(P[:, 2])
    # the first pose is the start exactly (a search from the goal ends there within
    # rounding and a multiple of 2 pi)
    P[:, 2] += start[2] - P[0, 2]
    P[0] = start
    d = np.concatenate(dirs)
    ph = np.concatenate(phis)
    d = np.append(d, d[-1])
    ph = np.append(ph, ph[-1])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(P[:, 0]), np.diff(P[:, 1])))])
    fit = omap.discs_fit(P, vehicle, 2) if fit else np.zeros(len(P), dtype=bool)
    return CoarsePath(P, d, ph, s, fit)
