"""Scenes drawn ahead for the vector env, in worker processes, exactly as a reset draws them.

A reset draws its scenario from its sub-env's generator (``sample_scenario(family, rng, ...)``
with the exact start/goal check), Python code that at hundreds of cars is much of the batch's
time. :class:`SceneAhead` moves the draws to ``workers`` processes: for every
sub-env it keeps a queue of the *next* scenes of that sub-env's own generator stream (the
worker gets the generator's state, draws ``chunk`` scenes in order and returns them with the
generator's state after each), so the scenes an autoreset pops are the ones a separate
``TunnelPark-v0`` would draw, and the generator's position after each is known. Anything else
(an explicit ``reset``, pickling, ``close``) drops the queues and puts every generator back at
the position after its last used scene.
"""

from __future__ import annotations

import multiprocessing
from collections import deque
from concurrent.futures import Future, ProcessPoolExecutor

import numpy as np

from ..scenarios import GOAL_CLEARANCE, START_CLEARANCE, sample_scenario
from ..world import World, oriented_edges
from . import kernels

__all__ = ["SceneAhead", "scene_arrays", "remember_arrays", "valid_scene"]


def scene_arrays(scen):
    """Edges (E, 4) [p0x, p0y, p1x, p1y], owners (E,) (-1: the region) and the region (4,).

    The last few are kept by the identity of the obstacle tuple and the region (a generator
    that tests poses against its obstacles first asks for the same arrays again): callers
    must not write to them.
    """
    key = id(scen.obstacles)
    hit = _ARRAYS.get(key)
    if hit is not None and hit[0] is scen.obstacles and hit[1] == scen.region:
        return hit[2]
    p0, p1, owner = oriented_edges(scen)
    owner = np.where(owner == len(scen.obstacles), -1, owner)
    edges = np.ascontiguousarray(np.concatenate([p0, p1], axis=1))
    return remember_arrays(scen, edges, owner)


def remember_arrays(scen, edges, owner):
    """Keep ``scene_arrays(scen)`` = (edges, owner, region), built elsewhere (the compiled
    generators build them with the scene); returns them."""
    arrays = (edges, owner, np.array(scen.region, dtype=float))
    if len(_ARRAYS) >= _ARRAYS_KEPT:
        _ARRAYS.pop(next(iter(_ARRAYS)))
    _ARRAYS[id(scen.obstacles)] = (scen.obstacles, scen.region, arrays)
    return arrays


_ARRAYS: dict[int, tuple] = {}  # id(obstacles) -> (obstacles, region, scene_arrays)
_ARRAYS_KEPT = 8


def valid_scene(scen, vehicle, kernel: str, geom, lidar):
    """The single env's exact validity test of a generated scenario (start and goal
    footprints, grown by their clearances, miss everything): ``(ok, what it built)``."""
    if kernel == "numpy":
        world = World(scen, vehicle, lidar, "numpy")
        ok = not (
            world.footprint_collides(*scen.start.pose, START_CLEARANCE)
            or world.footprint_collides(*scen.goal.pose, GOAL_CLEARANCE)
        )
        return ok, world
    arrays = edges, owner, region = scene_arrays(scen)
    poses = np.array([scen.start.pose, scen.goal.pose])
    margins = [START_CLEARANCE, GOAL_CLEARANCE]
    hits = kernels.footprint_hits(edges, len(edges), owner, region, geom, poses, margins)
    return not hits.any(), arrays


def _draw(family, difficulty, vehicle, kernel, geom, lidar, state, count):
    """``count`` scenes from a generator at ``state``: [(scenario, built, state after)]."""
    rng = np.random.default_rng()
    rng.bit_generator.state = state
    built = {}

    def check(scen, veh):
        ok, built["x"] = valid_scene(scen, veh, kernel, geom, lidar)
        return ok

    out = []
    for _ in range(count):
        built.clear()
        scen = sample_scenario(family, rng, difficulty, vehicle, check)
        payload = built.get("x") if kernel == "numba" else None  # Worlds are rebuilt
        out.append((scen, payload, rng.bit_generator.state))
    return out


class SceneAhead:
    """Per-sub-env queues of scenes drawn ahead by ``workers`` processes (see the module)."""

    def __init__(self, workers: int, chunk: int = 4):
        self.workers = workers
        self.chunk = chunk
        self._pool: ProcessPoolExecutor | None = None
        self._queues: dict[int, deque] = {}
        self._pending: dict[int, Future] = {}
        self._stale: dict[int, int] = {}  # scenes of a pending job the caller drew itself

    def refill(self, i: int, job: tuple, after) -> None:
        """Ask for sub-env i's next scenes if its queue runs low; ``job`` = (family,
        difficulty, vehicle, kernel, geom, lidar) and ``after`` the generator state after
        the last scene used (or queued)."""
        q = self._queues.setdefault(i, deque())
        if self.workers == 0 or i in self._pending or len(q) > self.chunk // 2:
            return
        start = q[-1][2] if q else after
        if self._pool is None:
            ctx = multiprocessing.get_context("spawn")
            self._pool = ProcessPoolExecutor(self.workers, mp_context=ctx)
        self._pending[i] = self._pool.submit(_draw, *job, start, self.chunk)

    def pop(self, i: int):
        """Sub-env i's next scene ``(scenario, built, state after)``, or None when none is
        ready (then the caller draws it itself, and the first scene of the job still coming
        for it, the same one, is dropped when the job arrives)."""
        q = self._queues.get(i)
        fut = self._pending.get(i)
        if fut is not None and fut.done():
            del self._pending[i]
            try:
                scenes = fut.result()
            except Exception as exc:  # noqa: BLE001  (a worker died: draw in-process from now)
                import warnings

                warnings.warn(
                    f"scene worker failed ({exc!r}); drawing scenes in-process", stacklevel=2
                )
                self.close()
                self.workers = 0
                return None
            q = self._queues.setdefault(i, deque())
            q.extend(scenes[self._stale.pop(i, 0) :])
        if q:
            return q.popleft()
        if fut is not None and not fut.done():
            self._stale[i] = self._stale.get(i, 0) + 1
        return None

    def drop(self) -> None:
        """Forget every queued and coming scene (the generators' positions are the caller's)."""
        for fut in self._pending.values():
            fut.cancel()
        self._pending.clear()
        self._queues.clear()
        self._stale.clear()

    def close(self) -> None:
        self.drop()
        if self._pool is not None:
            # wait for the job a worker is on (milliseconds), so that no worker outlives close
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
