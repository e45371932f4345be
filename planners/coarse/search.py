"""The search loop of the coarse stage: one hybrid A* search rooted at the start or the goal.

:class:`RootedSearch` grows one tree of :class:`Node` s over continuous poses binned into cells
(fine cells where the car is tight). Each step pops the cheapest node, tightens its heuristic
with the Reeds-Shepp length once, tries to close the search analytically (to the target, or
across to the other search's tree), and otherwise expands it by every motion primitive that
stays free. :meth:`RootedSearch.run` is a generator: it yields the number of expansions done
since its last yield (so that two searches can take turns) and returns a
:class:`~planners.coarse.path.SearchResult`.
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass

import numpy as np

from ..datatypes import PlanStatus
from ..geometry import ObstacleMap
from ..vehicle import VehicleParams
from .analytic import AnalyticExpansion
from .assembly import assemble, chain, close, reversed_pieces, rs_pieces
from .collision import CarChecker
from .config import HybridAStarConfig
from .heuristic import GridDistance, GridHeuristic, rs_heuristic
from .path import CoarsePath, SearchResult
from .primitives import arc, primitives

__all__ = ["Node", "Tree", "RootedSearch"]


@dataclass
class Node:
    """A node of the search tree."""

    pose: np.ndarray  # (3,) theta continuous
    g: float
    h: float
    parent: int  # index into the node list, -1 for the root
    direction: int  # search gear of the motion that led here (0 at the root)
    phi: float  # steer of that motion
    length: float  # travel of that motion [m]
    key: int
    rs_done: bool = False


class Tree:
    """A search's nodes and a growing array of their poses (for the other search's bridge)."""

    def __init__(self) -> None:
        self.nodes: list[Node] = []
        self.poses = np.zeros((1024, 3))
        self.count = 0

    def add(self, node: Node) -> None:
        if self.count == len(self.poses):
            self.poses = np.concatenate([self.poses, np.zeros_like(self.poses)])
        self.poses[self.count] = node.pose
        self.count += 1
        self.nodes.append(node)


@dataclass(frozen=True)
class _PrimitiveSet:
    """Primitives in the car frame with their search cost per metre and sampling."""

    poses: np.ndarray  # (P, n, 3)
    phi: np.ndarray  # (P,)
    gear: np.ndarray  # (P,) search gear
    cost_per_m: np.ndarray  # (P,)
    seg_len: float  # travel between samples [m]
    min_samples: int  # shortest prefix kept when cut short


class RootedSearch:
    """One search from ``start`` to ``goal`` (or back, ``from_goal``) with settings ``config``.

    ``trees`` is shared by the searches of one plan: this search registers its tree there and
    bridges to the other direction's tree when there is one. After :meth:`run` has finished,
    ``node_poses`` holds the poses of every node generated (None when the search never began).
    """

    def __init__(
        self,
        *,
        start: np.ndarray,
        goal: np.ndarray,
        from_goal: bool,
        root_clear: float,
        checker: CarChecker,
        ds: float,
        deadline: float,
        trees: dict[bool, Tree],
        config: HybridAStarConfig,
        vehicle: VehicleParams,
        omap: ObstacleMap,
        heuristic: GridHeuristic,
        analytic: AnalyticExpansion,
    ):
        self.config = config
        self.vehicle = vehicle
        self.omap = omap
        self.checker = checker
        self.ds = ds
        self.deadline = deadline
        self.trees = trees
        self.analytic = analytic
        self.from_goal = from_goal
        self.root_clear = root_clear
        self.root, self.target = (goal, start) if from_goal else (start, goal)
        self.real_sign = -1 if from_goal else 1  # real gear = real_sign * search gear
        self.heuristic = heuristic
        self.info: dict = {"margin": checker.margin, "from_goal": from_goal, "sample_step": ds}
        self.node_poses: np.ndarray | None = None

    # ---------------------------------------------------------------- set-up
    def _primitive_set(self, prims, phi, gear, step: float, min_samples: int | None):
        cfg, v = self.config, self.vehicle
        per_m = np.where(gear * self.real_sign < 0, cfg.reverse_cost, 1.0) + cfg.steer_cost * (
            np.abs(phi) / v.phi_max
        )
        seg_len = step / prims.shape[1]
        if min_samples is None:
            min_samples = max(1, math.ceil(cfg.min_step / seg_len - 1e-9))
        return _PrimitiveSet(prims, phi, gear, per_m, seg_len, min_samples)

    def _set_up(self) -> None:
        """Primitives, staging poses, the cell grids and an empty tree with the root."""
        cfg = self.config
        coarse = primitives(self.vehicle, self.ds, cfg.step, cfg.n_steer)
        self.coarse_set = self._primitive_set(*coarse, cfg.step, None)
        # where the car is tight (fine cells): short primitives, finely sampled
        fine = primitives(self.vehicle, cfg.fine_sample_step, cfg.fine_step, cfg.fine_n_steer)
        self.fine_set = self._primitive_set(*fine, cfg.fine_step, 2)
        self.stages = self.analytic.staging(self.target, self.checker)
        self.weight = cfg.heuristic_weight
        self.tx, self.ty = float(self.target[0]), float(self.target[1])
        self.tree = Tree()
        self.trees[self.from_goal] = self.tree
        self.nodes = self.tree.nodes
        self.heap: list = []
        self.best_g: dict[int, float] = {}
        self.closed: set[int] = set()
        self.counter = 0
        root = self.root
        h0 = max(float(self.h2d(root)), math.hypot(root[0] - self.tx, root[1] - self.ty))
        self.push(Node(root.copy(), 0.0, h0, -1, 0, 0.0, 0.0, int(self.keys(root)[0])))
        if self.root_clear < 0.5 and cfg.shuffle_moves > 0:
            self._seed_shuffles()

    def keys(self, p: np.ndarray) -> np.ndarray:
        """Cell keys (even), or fine-cell keys (odd) where the car is tight."""
        cfg = self.config
        p = np.atleast_2d(p)
        if cfg.tight_clearance <= 0.0:
            tight = np.zeros(p.shape[0], dtype=bool)
        else:
            tight = self.checker.tight(p, cfg.tight_clearance)
        res, nb = cfg.xy_resolution, cfg.heading_bins
        bin_w = 2.0 * math.pi / nb
        ix = np.floor(p[:, 0] / res).astype(np.int64)
        iy = np.floor(p[:, 1] / res).astype(np.int64)
        it = np.floor(np.mod(p[:, 2], 2.0 * math.pi) / bin_w).astype(np.int64) % nb
        coarse = ((ix + 100_000) * 200_003 + (iy + 100_000)) * nb + it
        fres, fnb = cfg.fine_xy_resolution, cfg.fine_heading_bins
        fbin_w = 2.0 * math.pi / fnb
        fx = np.floor(p[:, 0] / fres).astype(np.int64)
        fy = np.floor(p[:, 1] / fres).astype(np.int64)
        ft = np.floor(np.mod(p[:, 2], 2.0 * math.pi) / fbin_w).astype(np.int64) % fnb
        fine = ((fx + 1_000_000) * 2_000_003 + (fy + 1_000_000)) * fnb + ft
        return np.where(tight, 2 * fine + 1, 2 * coarse)

    def motion_cost(self, parent: Node, d: int, phi: float, length: float) -> float:
        """Search cost of one motion after ``parent`` (gear ``d``, steer ``phi``)."""
        cfg, v = self.config, self.vehicle
        c = length * (
            (cfg.reverse_cost if d * self.real_sign < 0 else 1.0)
            + cfg.steer_cost * abs(phi) / v.phi_max
        )
        if parent.direction != 0 and d != parent.direction:
            c += cfg.gear_change_cost
        return c + cfg.steer_change_cost * abs(phi - parent.phi) / v.phi_max

    def push(self, node: Node) -> None:
        self.tree.add(node)
        self.best_g[node.key] = node.g
        heapq.heappush(
            self.heap, (node.g + self.weight * node.h, self.counter, len(self.nodes) - 1)
        )
        self.counter += 1

    def _seed_shuffles(self) -> None:
        """Seed the search with back-and-forth manoeuvres out of a tight root.

        Four sequences (turning either way, first gear forward or backward) alternate full
        steer forward and the opposite full steer backward — both turn the car the same way —
        each move driven until the car would touch (at most ``shuffle_length``).
        """
        cfg, v, ds, nodes = self.config, self.vehicle, self.ds, self.nodes
        s = np.arange(1, max(2, math.ceil(cfg.shuffle_length / ds)) + 1) * ds
        s = s[s <= cfg.shuffle_length + 1e-9]
        tx, ty = self.tx, self.ty
        for turn in (1, -1):
            for first in (1, -1):
                parent = 0
                gear = first
                stalls = 0
                for _ in range(cfg.shuffle_moves):
                    phi = turn * gear * v.phi_max
                    par = nodes[parent]
                    poses = arc(par.pose, phi, gear, s, v.wheelbase)
                    coll = self.checker.collides(poses)
                    n_free = int(np.argmax(coll)) if coll.any() else len(s)
                    gear = -gear
                    if n_free * ds < cfg.min_step:
                        stalls += 1
                        if stalls >= 2:
                            break
                        continue
                    stalls = 0
                    end = poses[n_free - 1]
                    length = float(s[n_free - 1])
                    g = par.g + self.motion_cost(par, -gear, phi, length)
                    h = max(float(self.h2d(end)), math.hypot(end[0] - tx, end[1] - ty))
                    if not math.isfinite(h):
                        break
                    self.push(
                        Node(end.copy(), g, h, parent, -gear, phi, length, int(self.keys(end)[0]))
                    )
                    parent = len(nodes) - 1

    # ---------------------------------------------------------------- the loop
    def run(self):
        """The search: yields expansion counts, returns a SearchResult."""
        cfg, info = self.config, self.info
        self.h2d: GridDistance = self.heuristic.grid(self.target, self.root, self.checker.margin)
        if not math.isfinite(float(self.h2d(self.root))):
            info["reason"] = "no corridor"
            if False:  # a generator even when it returns at once
                yield 0
            return SearchResult(
                PlanStatus.NO_COARSE_PATH,
                None,
                0,
                "no corridor connects start and goal (grid search for the rear-axle point)",
                info,
            )
        self._set_up()
        self.expansions = 0
        self.attempts = 0
        self.last_near = -1
        self.near_failures = 0
        status = PlanStatus.NO_COARSE_PATH
        message = "search space exhausted"
        info["reason"] = "exhausted"
        while self.heap:
            _, _, ni = heapq.heappop(self.heap)
            node = self.nodes[ni]
            if node.key in self.closed or self._deferred_by_reeds_shepp(node, ni):
                continue
            self.closed.add(node.key)
            self.expansions += 1
            if self.expansions % cfg.slice_expansions == 0:
                yield cfg.slice_expansions
            if time.perf_counter() > self.deadline:
                status = PlanStatus.TIMEOUT
                message = f"time budget hit after {self.expansions} expansions"
                break
            if self.expansions > cfg.max_expansions:
                message = f"expansion limit {cfg.max_expansions} reached"
                info["reason"] = "expansion_limit"
                break
            path = self._try_to_close(node, ni)
            if path is not None:
                return self._finish(PlanStatus.OK, path, "")
            self._expand(node, ni)
        return self._finish(status, None, message)

    def _finish(self, status: PlanStatus, path: CoarsePath | None, message: str) -> SearchResult:
        self.info.update(
            expansions=self.expansions, analytic_attempts=self.attempts, nodes=len(self.nodes)
        )
        self.node_poses = np.array([n.pose for n in self.nodes])
        return SearchResult(status, path, self.expansions, message, self.info)

    def _deferred_by_reeds_shepp(self, node: Node, ni: int) -> bool:
        """The lazy Reeds-Shepp heuristic: on a node's first pop, raise its h to the
        obstacle-free Reeds-Shepp length; when that raises it, push it back (True)."""
        if node.rs_done:
            return False
        node.rs_done = True
        dx, dy = node.pose[0] - self.tx, node.pose[1] - self.ty
        # (no Reeds-Shepp heuristic where the car is boxed in: odd keys)
        if not (node.key & 1) and dx * dx + dy * dy < self.config.rs_heuristic_radius**2:
            h_rs = rs_heuristic(node.pose, self.target, self.analytic.radius)
            if h_rs > node.h + 1e-9:
                node.h = h_rs
                heapq.heappush(self.heap, (node.g + self.weight * h_rs, self.counter, ni))
                self.counter += 1
                return True
        return False

    def _try_to_close(self, node: Node, ni: int) -> CoarsePath | None:
        """Analytic expansion: a free Reeds-Shepp connection to the target (or a staging pose),
        else a bridge to the other search's tree; the whole path when one is found.

        Tried every ``analytic_every`` expansions, and near the target at every expansion,
        backing off while attempts keep failing; never where the car is boxed in (odd keys)
        nor where the grid distance says the straight way is a detour."""
        cfg, v = self.config, self.vehicle
        d_t = math.hypot(node.pose[0] - self.tx, node.pose[1] - self.ty)
        periodic = (self.expansions - 1) % cfg.analytic_every == 0
        near_turn = self.expansions - self.last_near >= 1 + self.near_failures // 8
        tight = bool(node.key & 1)
        path = None
        if (
            (periodic or (d_t < cfg.analytic_radius and near_turn))
            and not tight
            and (
                float(self.h2d(node.pose)) <= cfg.analytic_detour * d_t + 2.0 * self.h2d.resolution
            )
        ):
            self.attempts += 1
            if d_t < cfg.analytic_radius:
                self.last_near = self.expansions
                self.near_failures += 1
            conn = self.analytic.connect(node, self.stages, self.checker, self.ds, self.real_sign)
            if conn is not None:
                path = assemble(
                    self.nodes, ni, conn, self.target, self.from_goal, self.ds, self.omap, v
                )
        if path is None and (not self.from_goal) in self.trees and not tight:
            other = self.trees[not self.from_goal]
            bridge = self.analytic.connect_trees(
                node, other, self.checker, self.ds, self.real_sign, periodic
            )
            if bridge is not None:
                rs_path, j = bridge
                pieces = chain(self.nodes, ni, self.ds, v.wheelbase)
                pieces += rs_pieces(rs_path, self.ds, v.phi_max)
                pieces += reversed_pieces(chain(other.nodes, j, self.ds, v.wheelbase))
                path = close(pieces, self.target, self.from_goal, self.omap, v)
                self.info["bridged"] = True
        return path

    def _free_prefixes(self, node: Node, ps: _PrimitiveSet) -> tuple[np.ndarray, np.ndarray]:
        """Every primitive from ``node`` in world poses (P, n, 3) and how many of its samples
        are free before the first collision (P,)."""
        checker, ds = self.checker, self.ds
        x, y, th = node.pose
        c, s = math.cos(th), math.sin(th)
        pr = ps.poses
        n_pr, n_samp = pr.shape[0], pr.shape[1]
        wp = np.empty_like(pr)
        wp[..., 0] = x + c * pr[..., 0] - s * pr[..., 1]
        wp[..., 1] = y + s * pr[..., 0] + c * pr[..., 1]
        wp[..., 2] = th + pr[..., 2]
        if node.key & 1:  # boxed in: the pre-test decides nothing, go exact at once
            hit = np.zeros((n_pr, n_samp), dtype=bool)
            und = np.ones((n_pr, n_samp), dtype=bool)
        else:
            hit, und = checker.classify(wp.reshape(-1, 3))
            hit = hit.reshape(n_pr, n_samp)
            und = und.reshape(n_pr, n_samp)
        # only samples before a primitive's first certain hit can matter
        first_hit = np.where(hit.any(axis=1), np.argmax(hit, axis=1), n_samp)
        und &= np.arange(n_samp)[None, :] < first_hit[:, None]
        certain = hit.copy()
        stride = max(1, int(ds / ps.seg_len + 1e-9))  # checkpoints at most ds apart
        if stride > 1 and n_samp > stride:
            # fine primitives: exact test every ds (as the coarse ones are), then
            # only between the last free and the first colliding checkpoint
            idx = np.arange(n_samp)
            ck_mask = ((idx % stride) == stride - 1) | (idx == n_samp - 1)
            u1 = und & ck_mask[None, :]
            if np.any(u1):
                hit[u1] = checker.exact(wp[u1])
            hc = hit & ck_mask[None, :]
            first_c = np.where(hc.any(axis=1), np.argmax(hc, axis=1), n_samp)
            first_any = np.minimum(first_c, first_hit)
            # last checkpoint strictly before the first known collision
            last_ck = ((first_any + 1) // stride) * stride - 1
            last_ck = np.where(last_ck >= first_any, last_ck - stride, last_ck)
            u2 = und & (idx[None, :] > last_ck[:, None]) & (idx[None, :] < first_any[:, None])
            u2 &= ~ck_mask[None, :]
            if np.any(u2):
                hit[u2] = checker.exact(wp[u2])
            # samples between free checkpoints count as free (spacing <= ds)
            hit &= ck_mask[None, :] | (idx[None, :] > last_ck[:, None])
            hit |= certain
        elif np.any(und):
            hit[und] = checker.exact(wp[und])
        n_free = np.where(hit.any(axis=1), np.argmax(hit, axis=1), n_samp)
        return wp, n_free

    def _expand(self, node: Node, ni: int) -> None:
        """Push the free part of every primitive from ``node`` (when long enough) as a child."""
        cfg, v = self.config, self.vehicle
        tight_node = bool(node.key & 1)
        ps = self.fine_set if tight_node else self.coarse_set
        wp, n_free = self._free_prefixes(node, ps)
        ok = np.nonzero(n_free >= ps.min_samples)[0]
        if len(ok) == 0:
            return
        used = n_free[ok]
        ends_ = wp[ok, used - 1]
        lengths = used * ps.seg_len
        ck = self.keys(ends_)
        hh = np.maximum(self.h2d(ends_), np.hypot(ends_[:, 0] - self.tx, ends_[:, 1] - self.ty))
        g_new = node.g + ps.cost_per_m[ok] * lengths
        if tight_node:  # in tight places, prefer moves that gain clearance
            clr = self.checker.clearance_estimate(ends_)
            hh = hh + cfg.tight_pull * np.maximum(0.0, cfg.tight_clearance - clr)
        if node.direction != 0:
            gc = cfg.tight_gear_change_cost if tight_node else cfg.gear_change_cost
            g_new = g_new + gc * (ps.gear[ok] != node.direction)
        g_new = g_new + cfg.steer_change_cost * np.abs(ps.phi[ok] - node.phi) / v.phi_max
        for j, p_idx in enumerate(ok.tolist()):
            k = int(ck[j])
            if k in self.closed:
                continue
            gj = float(g_new[j])
            hj = float(hh[j])
            if not math.isfinite(hj) or gj >= self.best_g.get(k, math.inf):
                continue
            self.push(
                Node(
                    ends_[j].copy(),
                    gj,
                    hj,
                    ni,
                    int(ps.gear[p_idx]),
                    float(ps.phi[p_idx]),
                    float(lengths[j]),
                    k,
                )
            )
