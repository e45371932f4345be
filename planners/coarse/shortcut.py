"""Post-processing of a found coarse path: deterministic Reeds-Shepp shortcuts.

Sweeps over knots of the path (ends, cusps, steering changes, points every so much travel)
splice in the Reeds-Shepp word that saves the most search cost and is collision free: first
sweeps that merge back-and-forth shuffles (fewer gear changes), then sweeps that shorten the
path and smooth zig-zag steering. The work is bounded by a number of trials, never by the
clock, so the result does not depend on the machine.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..datatypes import PlanStatus, wrap_angle
from ..geometry import ObstacleMap
from ..vehicle import VehicleParams
from .assembly import finish, rs_pieces
from .collision import CarChecker, DistanceField
from .config import HybridAStarConfig
from .path import CoarsePath, SearchResult
from .reeds_shepp import rs_batch, rs_length

__all__ = ["Shortcutter"]

_CHECK_CHUNK = 16  # shortcut candidates collision-checked together (one trial)
_SPARSE_STEP = 0.5  # sample step of their pre-test [m]


class Shortcutter:
    """Reeds-Shepp shortcuts on the paths of one planner (its settings, map and field)."""

    def __init__(
        self,
        config: HybridAStarConfig,
        vehicle: VehicleParams,
        omap: ObstacleMap,
        field: DistanceField,
        radius: float,
    ):
        self.config = config
        self.vehicle = vehicle
        self.omap = omap
        self.field = field
        self.radius = radius

    def postprocess(self, result: SearchResult, deadline: float) -> SearchResult:
        """Reeds-Shepp shortcuts on a found path (see :meth:`shortcut_pass`): sweeps that
        merge back-and-forth shuffles (fewer gear changes) while they find any, then sweeps
        that shorten the path and smooth zig-zag steering.

        Deterministic: the work is bounded by ``shortcut_evaluations`` trials, never by the
        clock; passing ``deadline`` turns the result into TIMEOUT (no path).
        """
        cfg = self.config
        path = result.path
        if cfg.shortcut_time <= 0 or cfg.shortcut_evaluations <= 0 or path is None:
            return result
        if path.n_gear_changes > cfg.shortcut_max_cusps:
            return result
        chk = CarChecker(self.omap, self.field, self.vehicle, result.info["margin"])
        ds = result.info["sample_step"]
        budget = cfg.shortcut_evaluations
        gc0, len0 = path.n_gear_changes, path.length
        sweeps = [True] * cfg.shortcut_passes + [False] * cfg.smooth_passes
        while sweeps:
            merge = sweeps.pop(0)
            if budget <= 0:
                break
            if merge and path.n_gear_changes == 0:
                continue
            m = len(path)
            knots = {0, m - 1, *path.gear_changes}
            if cfg.smooth_steering:
                f = path.phi
                knots.update((np.nonzero(f[1:-1] != f[:-2])[0] + 1).tolist())
            spacing = cfg.shortcut_spacing if merge else cfg.smooth_spacing
            if spacing > 0:  # and points along the stretches
                marks = np.arange(0.0, path.s[-1], spacing)
                knots.update(np.searchsorted(path.s, marks).tolist())
            knots = sorted(k for k in knots if 0 <= k <= m - 1)
            out = self.shortcut_pass(path, knots, chk, ds, deadline, budget, merge)
            if out is None:
                info = dict(result.info)
                info["reason"] = "timeout"
                return SearchResult(
                    PlanStatus.TIMEOUT,
                    None,
                    result.expansions,
                    "time budget hit while shortening the path",
                    info,
                )
            new, used = out
            budget -= used
            if new is path:  # this kind of sweep has nothing more to give
                sweeps = [k for k in sweeps if k != merge]
            path = new
        info = dict(result.info)
        info["shortcut_evaluations"] = cfg.shortcut_evaluations - budget
        if path is result.path:
            return SearchResult(result.status, path, result.expansions, result.message, info)
        info["gear_changes_before_shortcut"] = gc0
        info["length_before_shortcut"] = len0
        fit = self.omap.discs_fit(path.poses, self.vehicle, 2)
        path = CoarsePath(path.poses, path.directions, path.phi, path.s, fit)
        return SearchResult(result.status, path, result.expansions, result.message, info)

    def rs_costs(self, ln: np.ndarray, turns: np.ndarray, before, after, min_run) -> tuple:
        """Search cost of Reeds-Shepp words spliced into a path.

        ``ln`` (W, T, 5): signed segment lengths of W words to T targets; ``turns`` (W, 5):
        their turn signs. ``before``: (gear, steer, length of the same-gear run that ends at
        the joint) of the motion before the start, or None at the path's start. ``after``:
        arrays (T,) of the same for the motion after each target (gear 0: the path's end).
        A word that leaves a stretch shorter than ``min_run`` (T,) beside a gear change
        costs inf. Returns the costs (W, T) and the gear changes (W, T), joints included.
        """
        cfg, v = self.config, self.vehicle
        a_gear, a_phi, a_run = after
        a = np.abs(ln)
        sign = np.sign(ln)
        nz = a > 1e-9
        tk = turns[:, None, :]
        per_m = np.where(sign < 0, cfg.reverse_cost, 1.0) + cfg.steer_cost * (tk != 0)
        cost = np.sum(a * per_m, 2)
        shape = ln.shape[:2]
        last_d = np.full(shape, float(before[0]) if before else 0.0)
        last_phi = np.full(shape, float(before[1]) if before else np.nan)
        run = np.full(shape, float(before[2]) if before else 0.0)
        shortest = np.full(shape, np.inf)
        cusps = np.zeros(shape, dtype=int)
        for k in range(5):
            z = nz[..., k]
            new = z & (last_d != 0) & (sign[..., k] != last_d)
            cusps += new
            shortest = np.where(new, np.minimum(shortest, run), shortest)
            run = np.where(z, np.where(new, a[..., k], run + a[..., k]), run)
            pk = tk[..., k] * v.phi_max
            dphi = np.where(z & np.isfinite(last_phi), np.abs(pk - last_phi), 0.0)
            cost = cost + cfg.steer_change_cost * dphi / v.phi_max
            last_d = np.where(z, sign[..., k], last_d)
            last_phi = np.where(z, pk, last_phi)
        has = (a_gear != 0)[None, :]
        new = has & (last_d != 0) & (last_d != a_gear[None, :])
        cusps += new
        end_run = np.where(new, np.minimum(run, a_run[None, :]), run)
        # the run into the target counts where it borders a gear change (or ends the path)
        border = new | (~has & (cusps > 0))
        shortest = np.where(border, np.minimum(shortest, end_run), shortest)
        dphi = np.where(has & np.isfinite(last_phi), np.abs(a_phi[None, :] - last_phi), 0.0)
        cost = cost + cfg.steer_change_cost * dphi / v.phi_max + cfg.gear_change_cost * cusps
        ok = np.all(np.isfinite(ln), axis=2) & nz.any(axis=2)
        ok &= shortest >= min_run[None, :] - 1e-9
        return np.where(ok, cost, np.inf), cusps

    def shortcut_pass(self, path: CoarsePath, knots, chk, ds, deadline, budget, merge=False):
        """One greedy sweep over ``knots`` (sample indices, increasing).

        From each knot every Reeds-Shepp word to each of the next ``shortcut_window`` knots
        (within ``shortcut_reach`` of travel) is costed as the search costs motion (travel,
        reversing, steering, steering changes, gear changes, the joints with the neighbouring
        motions included); a word may not leave a stretch shorter than ``min_stretch`` beside
        a gear change (nor shorter than the stretches it replaces). The
        ``shortcut_candidates`` words that save the most (at least ``shortcut_min_saving``)
        over the stretch they would replace are collision-checked, most-saving first, 16 at
        a time (a trial), and the first free one is spliced in; the sweep goes on from its
        end. With ``merge`` only words with fewer gear changes than the stretch they replace
        count.

        Returns ``(path, trials used)`` (``path`` itself when nothing improves), or None when
        ``deadline`` passes. The path returned has no disc-fit record yet (see
        :meth:`postprocess`).
        """
        cfg, v = self.config, self.vehicle
        P, D, S, F = path.poses, path.directions, path.s, path.phi
        m = len(path)
        seg = np.diff(S)
        per_m = np.where(D[:-1] < 0, cfg.reverse_cost, 1.0)
        per_m = per_m + cfg.steer_cost * np.abs(F[:-1]) / v.phi_max
        chg = np.zeros(m)
        chg[1 : m - 1] = cfg.steer_change_cost * np.abs(np.diff(F[:-1])) / v.phi_max
        chg[1 : m - 1] += cfg.gear_change_cost * (D[1 : m - 1] != D[: m - 2])
        cum_len = np.concatenate([[0.0], np.cumsum(seg * per_m)])
        cum_chg = np.concatenate([[0.0], np.cumsum(chg)])
        flip = np.zeros(m, dtype=int)  # a gear change at sample k
        flip[1 : m - 1] = D[1 : m - 1] != D[: m - 2]
        cum_flip = np.concatenate([[0], np.cumsum(flip)])
        # the stretch (run of one gear) of each interval: its first and last sample
        cuts = np.array([0, *path.gear_changes, m - 1])
        sid = np.searchsorted(cuts, np.arange(m - 1), side="right") - 1
        run_lo, run_hi = cuts[sid], cuts[sid + 1]
        run_len = S[run_hi] - S[run_lo]
        cusped = len(path.gear_changes) > 0
        n = len(knots)
        kn = np.asarray(knots)
        # every pair of knots at most shortcut_window apart (and within reach); a pair can
        # only gain when the stretch costs more than the shortest Reeds-Shepp length (a
        # lower bound on any word's cost), all pairs in one vectorised call
        gap = np.arange(2, max(3, min(n, cfg.shortcut_window + 1)))
        ii, gg = np.meshgrid(np.arange(n), gap, indexing="ij")
        jj = ii + gg
        inside = jj < n
        jj = np.minimum(jj, n - 1)
        ka, kb = kn[ii], kn[jj]
        inside &= S[kb] - S[ka] <= cfg.shortcut_reach
        bound = np.full(ii.shape, -np.inf)
        if np.any(inside):
            lo = rs_length(P[ka[inside]], P[kb[inside]], self.radius)
            orig_ab = cum_len[kb[inside]] - cum_len[ka[inside]]
            orig_ab = orig_ab + cum_chg[kb[inside] + 1] - cum_chg[ka[inside]]
            bound[inside] = orig_ab - lo
        promising = bound > max(cfg.shortcut_min_saving, 1e-6)
        pieces = []
        changed = False
        used = 0
        i = 0
        while i < n - 1:
            if time.perf_counter() > deadline:
                return None
            a = knots[i]
            taken = None
            js = (i + gap[promising[i]]).tolist()
            if js and used < budget:
                bs = np.array([knots[j] for j in js])
                before = None
                if a > 0:
                    before = (int(D[a - 1]), float(F[a - 1]), float(S[a] - S[run_lo[a - 1]]))
                batch = rs_batch(P[a], P[bs], self.radius)
                bl = bs < m - 1
                after = (
                    np.where(bl, D[np.minimum(bs, m - 2)], 0),
                    F[bs],
                    S[run_hi[np.minimum(bs, m - 2)]] - S[bs],
                )
                orig = cum_len[bs] - cum_len[a] + cum_chg[bs + 1] - cum_chg[a]
                # no new stretch shorter than min_stretch, nor than those it replaces
                if cusped:  # the shortest stretch over intervals a - 1 .. b
                    lo = max(0, a - 1)
                    floor = np.minimum.accumulate(run_len[lo:])[np.minimum(bs, m - 2) - lo]
                else:
                    floor = np.full(len(bs), math.inf)
                cost, cusps = self.rs_costs(
                    batch.lengths, batch.turns, before, after, np.minimum(cfg.min_stretch, floor)
                )
                good = np.isfinite(cost)
                if merge:
                    good &= cusps < (cum_flip[bs + 1] - cum_flip[a])[None, :]
                save = np.where(good, orig[None, :] - cost, -1e300)  # (W, T)
                # the three most-saving distinct words to each knot (the word table repeats
                # some paths), then the most-saving of those
                order = np.argsort(-save, axis=0, kind="stable")
                vals = np.take_along_axis(save, order, axis=0)
                dup = np.zeros_like(vals, dtype=bool)
                dup[1:] = np.abs(np.diff(vals, axis=0)) < 1e-9
                pick = ~dup & (np.cumsum(~dup, axis=0) <= 3)
                keep = np.zeros_like(save, dtype=bool)
                np.put_along_axis(keep, order, pick, axis=0)
                save = np.where(keep, save, -1e300)
                flat = np.argsort(-save, axis=None, kind="stable")[: cfg.shortcut_candidates]
                flat = flat[save.flat[flat] > max(cfg.shortcut_min_saving, 1e-6)]
                for c0 in range(0, len(flat), _CHECK_CHUNK):  # most-saving first, in chunks
                    if used >= budget or taken is not None:
                        break
                    used += 1
                    chunk = flat[c0 : c0 + _CHECK_CHUNK]
                    which = np.stack(np.unravel_index(chunk, save.shape), -1)
                    # most candidates collide somewhere: a sparse pre-test drops them cheaply
                    poses, owner = batch.sample_many(which, _SPARSE_STEP)
                    hit, _ = chk.classify(poses)
                    gone = np.zeros(len(which), dtype=bool)
                    np.logical_or.at(gone, owner, hit)
                    which = which[~gone]
                    if len(which) == 0:
                        continue
                    poses, owner = batch.sample_many(which, ds)
                    hit, und = chk.classify(poses)
                    bad = np.zeros(len(which), dtype=bool)
                    np.logical_or.at(bad, owner, hit)
                    u = und & ~bad[owner]
                    if np.any(u):
                        np.logical_or.at(bad, owner[u], chk.exact(poses[u]))
                    for r in np.nonzero(~bad)[0].tolist():
                        w, t = int(which[r, 0]), int(which[r, 1])
                        rs = batch.path(w, t)
                        b = int(bs[t])
                        e = rs.end
                        if math.hypot(e[0] - P[b, 0], e[1] - P[b, 1]) < 1e-6:
                            taken = (js[t], rs)
                            break
            if taken is not None:
                j, rs = taken
                pieces += rs_pieces(rs, ds, v.phi_max)
                changed = True
                i = j
            else:
                b = knots[i + 1]
                for k in range(a, b):
                    pieces.append((P[k : k + 2].copy(), int(D[k]), float(F[k])))
                i += 1
        if not changed:
            return path, used
        end = pieces[-1][0]
        end[-1, :2] = P[-1, :2]
        end[-1, 2] = end[-1, 2] + float(wrap_angle(P[-1, 2] - end[-1, 2]))
        return finish(pieces, P[0].copy(), self.omap, v, fit=False), used
