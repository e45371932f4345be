"""The vector env's per-car work for N cars in one call: integrate, sense, observe.

Two interchangeable implementations, chosen when this module is imported:

* ``"numba"`` (when numba imports, the ``[fast]`` extra): one compiled loop over the cars runs
  the single env's own integrator (:func:`tunnelpark_gym.dynamics._integrate`) and
  observation (:func:`tunnelpark_gym.transition.observe`), compiled by numba from the same
  Python functions, and an exact ray-versus-edge lidar and rectangle collision test on each
  scene's edge arrays (below);
* ``"numpy"`` (the fallback, chosen automatically where numba is missing or fails to
  compile, or asked for with ``TUNNELPARK_KERNEL=numpy``): a Python loop over the cars with
  exactly the single env's code, :class:`tunnelpark_gym.world.World` included.

:data:`KERNEL` says which one is in use.

The compiled collision and lidar test
-------------------------------------
Per car, every scene edge ``p0 -> p1`` (free space on its right, :func:`oriented_edges`) is
brought into the body frame (origin at the body centre, x along the heading) as a and b. An
edge faces the sensor when ``val = a x (b - a) < 0``. A ray of direction d hits a facing
edge when ``a x d <= 0 <= b x d``, at distance ``val / (d x (b - a))``; each ray keeps its
nearest hit. Collision, exactly as in :mod:`tunnelpark_gym.world`: with the centre in free
space, the rectangle overlaps an obstacle if and only if an end point of a facing edge lies
in it or a ray to one of its four corners hits an edge inside it; a centre outside the region
or inside an obstacle (crossing-number test) collides by definition. The same test with the
rectangle grown by a margin checks a scenario's start and goal (:func:`footprint_hits`).

What each car skips, without changing a bit of the result:

* an edge farther from the centre than the reach (half diagonal + range, widened by
  ``_CULL_MARGIN``): no ray's hit on it can be nearer than the range, nor inside the body;
* the end-point and corner-ray tests of an edge outside the body's bounding circle;
* rays outside a facing edge's wedge: a ray can only hit the edge between the directions of
  b and a (counter-clockwise from b, less than pi wide); with a full-circle lidar the rays in
  that wedge are found from the two directions' angles (:func:`_rough_angle`, within
  ``_ROUGH_ANGLE_ERROR``), widened by ``spare`` rays on either side, and only those get the
  exact hit test above. A partial field of view tests every ray.
"""

from __future__ import annotations

import math
import os
from collections import namedtuple

import numpy as np

from ..dynamics import _integrate
from ..transition import DESIRED_GOAL, OBS_DISTANCE_SCALE, observe, reward_terms

__all__ = ["KERNEL", "HAVE_NUMBA", "PARALLEL_MIN", "step_cars", "footprint_hits", "outcome"]

# the reward and success settings as the compiled reward_terms reads them (same field names)
RewardTerms = namedtuple(
    "RewardTerms", ["position", "heading", "distance_ref", "time", "success", "collision"]
)
SuccessTerms = namedtuple("SuccessTerms", ["position", "cos_heading", "speed"])


def _load_numba():
    if os.environ.get("TUNNELPARK_KERNEL", "").lower() == "numpy":
        return None
    try:
        import numba
    except ImportError:
        return None
    return numba


_numba = _load_numba()
HAVE_NUMBA = _numba is not None
#: the loop over the cars: numba's parallel range where numba is there (its threads split the
#: cars; each car writes only its own rows, so the result does not depend on the split)
prange = _numba.prange if HAVE_NUMBA else range
#: batches of at least this many cars are stepped on all of numba's threads (``NUMBA_NUM_THREADS``
#: sets how many; smaller batches run on one, where starting the threads would cost more)
PARALLEL_MIN = 64
_CULL_MARGIN = 1e-6  # m: culling distances are widened by this (no rounding can matter)
_ROUGH_ANGLE_ERROR = 0.01  # rad: a bound on the error of _rough_angle (about 0.004)


def _rough_angle(y, x):
    """``atan2(y, x)`` within ``_ROUGH_ANGLE_ERROR`` rad (a wedge's ray range; the hit test
    itself stays exact), several times cheaper than ``math.atan2``."""
    ay = abs(y)
    ax = abs(x)
    if ax >= ay:
        if ax == 0.0:
            return 0.0
        z = ay / ax
        a = z * (0.25 * math.pi + 0.273 * (1.0 - z))
    else:
        z = ax / ay
        a = 0.5 * math.pi - z * (0.25 * math.pi + 0.273 * (1.0 - z))
    if x < 0.0:
        a = math.pi - a
    return -a if y < 0.0 else a


def _sense_car(x, y, th, edges, n_edges, owner, region, geom, dirs, best):
    """Collision flag of one car; ``best[k]`` gets range / (nearest hit distance) of ray k
    (0 where nothing is hit). ``geom`` = [centre offset, half length, half width, reach,
    range, full circle (1.0 or 0.0), angle of ray 0, angle between rays]; ``dirs`` (R + 4, 2)
    are body-frame ray directions, the last four at the corners. The culling below only
    skips tests that cannot change the result (see the module docstring)."""
    off, hl, hw, reach, rng = geom[0], geom[1], geom[2], geom[3], geom[4]
    full, ang0, step = geom[5] > 0.5, geom[6], geom[7]
    spare = 1 + int(_ROUGH_ANGLE_ERROR / step)  # rays tested beyond either end of a wedge
    c = math.cos(th)
    s = math.sin(th)
    cx = x + off * c
    cy = y + off * s
    free = region[0] < cx < region[2] and region[1] < cy < region[3]
    if free:  # crossing-number test of the centre against each obstacle (edges by owner)
        cur = -1
        inside = False
        for j in range(n_edges):
            o = owner[j]
            if o != cur:
                if inside:
                    break
                cur = o
            if o < 0:
                continue
            ay, by = edges[j, 1], edges[j, 3]
            if (ay > cy) != (by > cy):
                ax, bx = edges[j, 0], edges[j, 2]
                if cx < ax + (cy - ay) * (bx - ax) / (by - ay):
                    inside = not inside
        free = not inside
    n_dirs = dirs.shape[0]
    n_rays = n_dirs - 4
    for k in range(n_dirs):
        best[k] = 0.0
    end_in_body = False
    body_r = math.sqrt(hl * hl + hw * hw) + _CULL_MARGIN  # bounding circle of the body
    body_r2 = body_r * body_r
    reach_r = reach + _CULL_MARGIN
    reach2 = reach_r * reach_r
    for j in range(n_edges):
        dx0 = edges[j, 0] - cx
        dy0 = edges[j, 1] - cy
        dx1 = edges[j, 2] - cx
        dy1 = edges[j, 3] - cy
        if (dx0 > reach and dx1 > reach) or (dx0 < -reach and dx1 < -reach):
            continue
        if (dy0 > reach and dy1 > reach) or (dy0 < -reach and dy1 < -reach):
            continue
        a_x = c * dx0 + s * dy0
        a_y = c * dy0 - s * dx0
        b_x = c * dx1 + s * dy1
        b_y = c * dy1 - s * dx1
        ex = b_x - a_x
        ey = b_y - a_y
        val = a_x * ey - a_y * ex
        if not val < 0.0:
            continue
        # squared distance from the centre to the edge: beyond reach nothing can change
        ee = ex * ex + ey * ey
        t = -(a_x * ex + a_y * ey) / ee if ee > 0.0 else 0.0
        t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
        px = a_x + t * ex
        py = a_y + t * ey
        d2 = px * px + py * py
        if d2 > reach2:
            continue
        inv = rng / val
        if d2 <= body_r2:  # only an edge this near can touch the body or hit a corner ray
            if (abs(a_x) <= hl and abs(a_y) <= hw) or (abs(b_x) <= hl and abs(b_y) <= hw):
                end_in_body = True
            for k in range(n_rays, n_dirs):
                ux = dirs[k, 0]
                uy = dirs[k, 1]
                q = (ux * ey - uy * ex) * inv
                hit = (a_x * uy - a_y * ux <= 0.0) & (b_x * uy - b_y * ux >= 0.0)
                q = q if hit else 0.0
                best[k] = q if q > best[k] else best[k]
        if n_rays == 0:
            continue
        if full:
            # the rays that can hit this edge lie in the wedge from b counter-clockwise to a
            # (less than pi wide for a facing edge); test those, one more on either side
            phi_b = _rough_angle_jit(b_y, b_x)
            phi_a = _rough_angle_jit(a_y, a_x)
            if phi_a < phi_b:
                phi_a += 2.0 * math.pi
            k0 = int(math.floor((phi_b - ang0) / step)) - spare
            k1 = int(math.floor((phi_a - ang0) / step)) + spare
            count = k1 - k0 + 1
            if count > n_rays:
                count = n_rays
        else:
            k0 = 0
            count = n_rays
        for kk in range(count):
            k = k0 + kk  # in [-spare, 2 n_rays - 1]: one wrap at most (no integer division)
            if k < 0:
                k += n_rays
            elif k >= n_rays:
                k -= n_rays
            ux = dirs[k, 0]
            uy = dirs[k, 1]
            q = (ux * ey - uy * ex) * inv
            hit = (a_x * uy - a_y * ux <= 0.0) & (b_x * uy - b_y * ux >= 0.0)
            q = q if hit else 0.0
            best[k] = q if q > best[k] else best[k]
    if not free or end_in_body:
        return True
    corner_hit = rng / math.sqrt(hl * hl + hw * hw)
    for k in range(n_dirs - 4, n_dirs):
        if best[k] >= corner_hit:
            return True
    return False


def _step_cars_numba(
    idx, advance, state, actions, params, edges, n_edges, owner, regions, goals_pose,
    geom, dirs, inv_tmax, exit_n, obs, goals, collision,
):  # fmt: skip
    """For each car i in ``idx``: advance its state by one control period under
    ``actions[i]`` (if ``advance``), then write its observation, achieved goal and collision
    flag. ``params`` = [a_max, omega_max, dt, v_max, phi_max, wheelbase, substeps,
    1 / v_max, 1 / phi_max]."""
    n_rays = inv_tmax.shape[0]
    scratch = np.empty((idx.shape[0], dirs.shape[0]))  # one row per car: no sharing
    for m in prange(idx.shape[0]):
        i = idx[m]
        best = scratch[m]
        x, y, th, v, phi = state[i, 0], state[i, 1], state[i, 2], state[i, 3], state[i, 4]
        if advance:
            x, y, th, v, phi = _integrate_jit(
                x, y, th, v, phi, params[0] * actions[i, 0], params[1] * actions[i, 1],
                params[2], params[3], params[4], params[5], int(params[6]),
            )  # fmt: skip
            state[i, 0], state[i, 1], state[i, 2], state[i, 3], state[i, 4] = x, y, th, v, phi
        collision[i] = _sense_car_jit(
            x, y, th, edges[i], n_edges[i], owner[i], regions[i], geom, dirs, best
        )
        for k in range(n_rays):
            t = best[k] if best[k] > inv_tmax[k] else inv_tmax[k]
            value = np.float32(1.0 / t - exit_n[k])
            obs[i, 6 + k] = value if value > 0.0 else np.float32(0.0)
        g = goals_pose[i]
        o = _observe_jit(x, y, th, v, phi, g[0], g[1], g[2], g[3], params[7], params[8])
        obs[i, 0], obs[i, 1], obs[i, 2], obs[i, 3], obs[i, 4], obs[i, 5] = o[:6]
        goals[i, 0], goals[i, 1], goals[i, 2], goals[i, 3] = o[6:]


def _outcome_numba(state, goals_pose, goal_theta, goals, collision, consts):
    """Per car: the single env's info numbers (speed, distance to the goal, heading error)
    and its reward and success flag from the float32 achieved goal (``reward_terms``).
    ``consts``: the desired goal (4), the ``RewardTerms`` (6) and ``SuccessTerms`` (3)."""
    dx, dy, dc, ds = consts[0], consts[1], consts[2], consts[3]
    rc = RewardTerms(consts[4], consts[5], consts[6], consts[7], consts[8], consts[9])
    sc = SuccessTerms(consts[10], consts[11], consts[12])
    n = state.shape[0]
    speed = np.empty(n)
    distance = np.empty(n)
    herr = np.empty(n)
    reward = np.empty(n)
    ok = np.empty(n, dtype=np.bool_)
    two_pi = 2.0 * math.pi
    for i in range(n):
        speed[i] = abs(state[i, 3])
        distance[i] = math.hypot(state[i, 0] - goals_pose[i, 0], state[i, 1] - goals_pose[i, 1])
        herr[i] = (state[i, 2] - goal_theta[i] + math.pi) % two_pi - math.pi
        ex = np.float64(goals[i, 0]) - dx
        ey = np.float64(goals[i, 1]) - dy
        d = OBS_DISTANCE_SCALE * math.sqrt(ex * ex + ey * ey)
        cos_err = np.float64(goals[i, 2]) * dc + np.float64(goals[i, 3]) * ds
        reward[i], ok[i] = _reward_terms_jit(d, cos_err, speed[i], collision[i], rc, sc)
    return speed, distance, herr, reward, ok


def _footprint_hits_numba(poses, margins, edges, n_edges, owner, region, geom):
    """Does the car rectangle at each pose (m, 3), grown by ``margins[m]``, hit anything?"""
    out = np.zeros(poses.shape[0], dtype=np.bool_)
    dirs = np.empty((4, 2))
    best = np.empty(4)
    g = geom.copy()
    for m in range(poses.shape[0]):
        hl = geom[1] + margins[m]
        hw = geom[2] + margins[m]
        r = math.sqrt(hl * hl + hw * hw)
        for k, (sx, sy) in enumerate(((1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0))):
            dirs[k, 0] = sx * hl / r
            dirs[k, 1] = sy * hw / r
        g[1] = hl
        g[2] = hw
        g[3] = r + 1e-6
        out[m] = _sense_car_jit(
            poses[m, 0], poses[m, 1], poses[m, 2], edges, n_edges, owner, region, g, dirs, best
        )
    return out


if HAVE_NUMBA:
    try:
        _rough_angle_jit = _numba.njit(cache=True)(_rough_angle)
        _integrate_jit = _numba.njit(cache=True)(_integrate)
        _observe_jit = _numba.njit(cache=True)(observe)
        _sense_car_jit = _numba.njit(cache=True)(_sense_car)
        _step_cars_jit = _numba.njit(cache=True)(_step_cars_numba)
        _step_cars_par_jit = _numba.njit(cache=True, parallel=True)(_step_cars_numba)
        _footprint_jit = _numba.njit(cache=True)(_footprint_hits_numba)
        _reward_terms_jit = _numba.njit(cache=True)(reward_terms)
        _outcome_jit = _numba.njit(cache=True)(_outcome_numba)
        _probe = np.zeros((1, 4))
        _footprint_jit(
            np.zeros((1, 3)),
            np.zeros(1),
            _probe,
            0,
            np.zeros(1, np.int64),
            np.array([-1.0, -1.0, 1.0, 1.0]),
            np.array([0.0, 0.1, 0.1, 1.0, 1.0, 0.0, 0.0, 1.0]),
        )  # fmt: skip  (compiles now: a failure falls back to numpy below)
    except Exception as exc:  # noqa: BLE001  (no C toolchain, an unsupported numpy, ...)
        import warnings

        warnings.warn(f"numba kernels failed to compile ({exc}); using numpy", stacklevel=1)
        HAVE_NUMBA = False

KERNEL = "numba" if HAVE_NUMBA else "numpy"


def step_cars(batch, idx: np.ndarray, advance: bool) -> None:
    """Advance (if ``advance``) and observe the cars ``idx`` of a
    :class:`~tunnelpark_gym.vector.env.TunnelParkVectorEnv`'s batch, in place."""
    if batch.kernel == "numba":
        fn = _step_cars_par_jit if len(idx) >= PARALLEL_MIN else _step_cars_jit
        fn(
            idx, advance, batch.state, batch.actions, batch.params, batch.edges,
            batch.n_edges, batch.owner, batch.regions, batch.goals_pose, batch.geom,
            batch.dirs, batch.inv_tmax, batch.exit_n, batch.obs, batch.goals, batch.collision,
        )  # fmt: skip
        return
    p = batch.params
    a_max, om_max, dt, vmax, pmax, wb, sub = p[0], p[1], p[2], p[3], p[4], p[5], int(p[6])
    inv_v, inv_p = p[7], p[8]
    state, obs, goals = batch.state, batch.obs, batch.goals
    for i in idx.tolist():
        x, y, th, v, phi = state[i].tolist()
        if advance:
            u0, u1 = batch.actions[i].tolist()
            x, y, th, v, phi = _integrate(
                x, y, th, v, phi, a_max * u0, om_max * u1, dt, vmax, pmax, wb, sub
            )
            state[i] = (x, y, th, v, phi)
        batch.collision[i] = batch.worlds[i].sense_normalised(x, y, th, obs[i, 6:])
        gx, gy, gc, gs = batch.goals_pose[i].tolist()
        o = observe(x, y, th, v, phi, gx, gy, gc, gs, inv_v, inv_p)
        obs[i, :6] = o[:6]
        goals[i] = o[6:]


def footprint_hits(edges, n_edges, owner, region, geom, poses, margins) -> np.ndarray:
    """Compiled footprint test of poses (m, 3) grown by ``margins`` (m,); numba only."""
    return _footprint_jit(
        np.ascontiguousarray(poses, dtype=float), np.asarray(margins, dtype=float),
        edges, int(n_edges), owner, region, geom,
    )  # fmt: skip


def outcome(batch):
    """``(speed, distance, heading error, reward, is_success)`` of every car of a
    :class:`~tunnelpark_gym.vector.env.TunnelParkVectorEnv`'s batch; numba only (the env's
    numpy path computes them with numpy)."""
    return _outcome_jit(
        batch.state, batch.goals_pose, batch.goal_theta, batch.goals, batch.collision,
        batch.outcome_consts,
    )  # fmt: skip


def outcome_consts(reward_config, success_criteria) -> np.ndarray:
    """The constants :func:`outcome` needs, as one array (see ``_outcome_numba``)."""
    values = list(DESIRED_GOAL)
    values += [float(getattr(reward_config, f)) for f in RewardTerms._fields]
    values += [float(getattr(success_criteria, f)) for f in SuccessTerms._fields]
    return np.array(values)
