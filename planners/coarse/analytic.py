"""Analytic expansion of the coarse search: Reeds-Shepp connections to the target or the other tree.

From a node, every Reeds-Shepp word to the target and to staging poses straight ahead of or
behind it (so that a slot is entered along its axis) is costed as the search costs motion; the
cheapest few are collision-checked together and the first free one closes the search. With two
searches running, the same connection to the other search's nearest nodes bridges the trees.
"""

from __future__ import annotations

import math

import numpy as np

from ..vehicle import VehicleParams
from .collision import CarChecker
from .config import HybridAStarConfig
from .reeds_shepp import rs_batch

__all__ = ["AnalyticExpansion"]


class AnalyticExpansion:
    """Reeds-Shepp connections for one planner's settings (``radius``: the turning radius)."""

    def __init__(self, config: HybridAStarConfig, vehicle: VehicleParams, radius: float):
        self.config = config
        self.vehicle = vehicle
        self.radius = radius

    def staging(self, target: np.ndarray, checker: CarChecker):
        """Targets of the connection: the target itself and collision-free poses straight
        ahead of or behind it (offset d along its heading, with a free straight to it)."""
        out = [(target.copy(), 0.0)]
        c, s = math.cos(target[2]), math.sin(target[2])
        step = 0.05
        for sign in (1.0, -1.0):
            for d in self.config.staging_offsets:
                n = max(1, math.ceil(d / step))
                t = np.linspace(0.0, d, n + 1)[1:] * sign
                poses = np.stack(
                    [target[0] + t * c, target[1] + t * s, np.full_like(t, target[2])], -1
                )
                if checker.any_collides(poses):
                    break
                out.append((poses[-1].copy(), sign * d))
        return out

    def connect(
        self,
        node,
        stages,
        checker: CarChecker,
        ds: float,
        real_sign: int,
        bridge: bool = False,
    ):
        """Try Reeds-Shepp connections from ``node`` to the target or a staging pose.

        The candidates are ranked by the search's cost (travel, reversing, steering, steering
        changes, gear changes including those at both joints) and the best
        ``analytic_candidates`` are collision-checked, all of them in one pre-test. A candidate
        with a gear change next to a stretch shorter than ``min_stretch`` (counting the node's
        own last move, the staging straight and, unless ``bridge``, the end at the target) is
        not taken: the search goes on for a cleaner connection.
        """
        cfg, v = self.config, self.vehicle
        goals = np.stack([st[0] for st in stages])
        batch = rs_batch(node.pose, goals, self.radius)
        ln = batch.lengths  # (W, T, 5)
        a = np.abs(ln)
        sign = np.sign(ln)
        turns = batch.turns[:, None, :]
        cost = np.sum(a * np.where(sign * real_sign < 0, cfg.reverse_cost, 1.0), axis=2)
        cost = cost + cfg.steer_cost * np.sum(a * (turns != 0), axis=2)
        shape = ln.shape[:2]
        last = np.full(shape, float(node.direction))
        last_phi = np.full(shape, node.phi)
        run = np.full(shape, node.length if node.direction != 0 else 0.0)
        shortest = np.full(shape, np.inf)  # shortest stretch next to a gear change
        cusps = np.zeros(shape)
        steer_change = np.zeros(shape)
        for k in range(5):
            ak = a[..., k]
            sk = np.where(ak > 1e-9, sign[..., k], 0.0)
            nz = sk != 0
            new = nz & (last != 0) & (sk != last)
            cusps += new
            shortest = np.where(new, np.minimum(shortest, run), shortest)
            run = np.where(nz, np.where(new, ak, run + ak), run)
            phk = turns[..., k] * v.phi_max
            steer_change += np.where(nz, np.abs(phk - last_phi), 0.0)
            last_phi = np.where(nz, phk, last_phi)
            last = np.where(nz, sk, last)
        offs = np.array([st[1] for st in stages])[None, :]
        sdir = -np.sign(offs)  # gear of the staging straight into the target
        staged = offs != 0
        new = staged & (last != 0) & (sdir != last)
        cusps += new
        shortest = np.where(new, np.minimum(shortest, run), shortest)
        run = np.where(staged, np.where(new, np.abs(offs), run + np.abs(offs)), run)
        steer_change += np.where(staged, np.abs(last_phi), 0.0)
        if not bridge:
            shortest = np.where(cusps > 0, np.minimum(shortest, run), shortest)
        cost = cost + np.abs(offs) * np.where(sdir * real_sign < 0, cfg.reverse_cost, 1.0)
        cost = cost + cfg.gear_change_cost * cusps
        cost = cost + cfg.steer_change_cost * steer_change / v.phi_max
        cost = np.where(np.isnan(cost) | (shortest < cfg.min_stretch - 1e-9), np.inf, cost)
        n_t = ln.shape[1]
        order = np.argsort(cost, axis=None)[: cfg.analytic_candidates]
        order = order[np.isfinite(cost.flat[order])]
        if len(order) == 0:
            return None
        which = np.stack(np.divmod(order, n_t), -1)
        poses, owner = batch.sample_many(which, ds)
        hit, undecided = checker.classify(poses)
        bad = np.zeros(len(which), dtype=bool)
        np.logical_or.at(bad, owner, hit)
        u = undecided & ~bad[owner]
        if np.any(u):  # one exact call for every candidate still in the running
            np.logical_or.at(bad, owner[u], checker.exact(poses[u]))
        for r in np.nonzero(~bad)[0].tolist():
            wi, ti = int(which[r, 0]), int(which[r, 1])
            path = batch.path(wi, ti)
            e = path.end
            if math.hypot(e[0] - goals[ti, 0], e[1] - goals[ti, 1]) > 1e-6:
                continue
            return path, stages[ti]
        return None

    def connect_trees(self, node, other, checker, ds, real_sign, periodic=True):
        """Reeds-Shepp connection from ``node`` to one of the other search's nearest nodes
        (in position and heading). Tried when ``periodic`` or when a node of the other search
        is within ``bridge_close`` in that pose metric."""
        cfg = self.config
        n_other = other.count
        if n_other < 2:
            return None
        op = other.poses[:n_other]
        d2 = (op[:, 0] - node.pose[0]) ** 2 + (op[:, 1] - node.pose[1]) ** 2
        near = np.nonzero(d2 < cfg.bridge_radius**2)[0]
        if len(near) == 0:
            return None
        # nearest in pose: position and heading (a turn of dtheta costs about r dtheta)
        dth = (op[near, 2] - node.pose[2] + math.pi) % (2.0 * math.pi) - math.pi
        score = d2[near] + (self.radius * dth) ** 2
        if not periodic and score.min() > cfg.bridge_close**2:
            return None
        near = near[np.argsort(score)[: cfg.bridge_candidates]]
        stages = [(op[j].copy(), 0.0) for j in near]
        conn = self.connect(node, stages, checker, ds, real_sign, bridge=True)
        if conn is None:
            return None
        path, (pose, _) = conn
        j = int(near[[k for k, st in enumerate(stages) if st[0] is pose][0]])
        return path, j
