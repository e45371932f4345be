"""Scenes drawn by the compiled generators (:mod:`tunnelpark_gym.vector.scene_kernels`).

``sample_scenario`` draws the generated families and "mixed" through :func:`sample` where numba
is installed and the generator is on one of numpy's bit generators (:func:`supported`): the same
scenes, bit for bit, and the generator left in the same state, as the numpy generators of
:mod:`tunnelpark_gym.scenarios`. The vector env's resets call :func:`draw` instead and keep the
scene as arrays (:class:`Drawn`); :func:`scenario` builds the
:class:`planners.datatypes.Scenario` of a draw when one is needed.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from planners.datatypes import Configuration, Scenario

from ..scenarios import KNOBS
from .rng import NUMPY_BIT_GENERATORS, handle
from .scene_kernels import EXACT, FAMILIES, MIXED, MIXED_COMPILED, draw_scene

__all__ = [
    "FAMILIES", "MIXED", "Drawn", "supported", "compiled", "family_code", "knob_table",
    "vehicle_arrays", "draw", "name", "scenario", "sample",
]  # fmt: skip

_MAX_TRIES = 50  # as sample_scenario


def supported(rng) -> bool:
    """Can the compiled generators draw from ``rng`` (a ``np.random.Generator`` on one of
    numpy's own bit generators, and numba's float functions numpy's here)?"""
    return EXACT and type(rng.bit_generator) in NUMPY_BIT_GENERATORS


def family_code(family: str) -> int:
    """0-3 for ``scene_kernels.FAMILIES``, :data:`MIXED` for "mixed"."""
    return MIXED if family == "mixed" else FAMILIES.index(family)


def compiled(family: str) -> bool:
    """Is ``family`` drawn by the compiled generators (see :func:`supported` for the rng)?"""
    return family in FAMILIES or (family == "mixed" and MIXED_COMPILED)


@functools.lru_cache(maxsize=64)
def knob_table(difficulty: float) -> np.ndarray:
    """Every family's knobs at ``difficulty``, (4, 5), in ``KNOBS`` order (cluttered: the
    obstacle count already rounded, as ``_cluttered`` rounds it)."""
    table = np.zeros((len(FAMILIES), 5))
    for f, fam in enumerate(FAMILIES):
        values = [k.at(difficulty) for k in KNOBS[fam].values()]
        if fam == "cluttered":
            values[0] = int(round(values[0]))
        table[f, : len(values)] = values
    table.setflags(write=False)
    return table


@functools.lru_cache(maxsize=16)
def vehicle_arrays(vehicle) -> tuple[np.ndarray, np.ndarray]:
    """([width, length, centre offset, half diagonal], the footprint geometry of
    ``scenarios._footprints_collide``) of a ``VehicleParams``."""
    veh = np.array([vehicle.width, vehicle.length, vehicle.centre_offset, vehicle.half_diagonal])
    hl, hw = vehicle.length / 2.0, vehicle.width / 2.0
    geom10 = np.array([vehicle.centre_offset, hl, hw, 0.0, 10.0, 0.0, 0.0, 1.0])
    return veh, geom10


def draw(code: int, rng, difficulty: float, vehicle, geom=None, check: bool = True, tries=None):
    """One scene of family ``code`` (:func:`family_code`) drawn from ``rng`` as
    ``sample_scenario`` draws it: ``(ok, meta, verts, starts, edges, owner)`` (see
    ``scene_kernels.draw_scene``;
    :func:`scenario` builds the Scenario). ``vehicle``: a ``VehicleParams`` or its
    :func:`vehicle_arrays`; ``geom``: the footprint geometry of the check (default
    ``scenarios._valid``'s)."""
    veh, geom10 = vehicle if isinstance(vehicle, tuple) else vehicle_arrays(vehicle)
    tries = (_MAX_TRIES if check else 1) if tries is None else tries
    return draw_scene(
        code, handle(rng), knob_table(difficulty), difficulty, veh,
        geom10 if geom is None else geom, geom10, check, tries,
    )  # fmt: skip


def name(meta) -> str:
    """The scene's name, as the numpy generator spells it."""
    fam = int(meta[15])
    if fam == 0:
        way = "reverse" if meta[10] > 0.5 else "forward"
        return f"perpendicular:{way}:bay={meta[11]:.2f}m:aisle={meta[12]:.2f}m"
    if fam == 1:
        return f"parallel:slot={meta[10]:.2f}m:road={meta[11]:.2f}m"
    if fam == 2:
        deg = math.degrees(float(meta[10]))
        return f"angled:alpha={deg:.0f}deg:bay={meta[11]:.2f}m:aisle={meta[12]:.2f}m"
    return f"cluttered:obstacles={int(meta[10])}"


def scenario(meta, verts, starts, scene_name: str | None = None) -> Scenario:
    """The :class:`Scenario` of a draw (what the numpy generator returns for it)."""
    fam = int(meta[15])
    verts.setflags(write=False)
    bounds = starts.tolist()
    if fam == 3:
        obstacles = tuple(verts[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True))
    else:
        obstacles = tuple(verts.reshape(len(bounds) - 1, 4, 2))
    sx, sy, sth, gx, gy, gth, x0, y0, x1, y1 = meta[:10].tolist()
    return Scenario._trusted(
        Configuration(sx, sy, sth),
        Configuration(gx, gy, gth),
        obstacles,
        (x0, y0, x1, y1),
        name(meta) if scene_name is None else scene_name,
    )


def sample(family: str, rng, difficulty: float, vehicle, check=None) -> Scenario:
    """``sample_scenario`` for a generated family or "mixed" (``check``: as there)."""
    code = family_code(family)
    if check is None:
        ok, meta, verts, starts, edges, owner = draw(code, rng, difficulty, vehicle)
        if ok:
            return _remember(scenario(meta, verts, starts), edges, owner)
    else:
        for _ in range(_MAX_TRIES):
            ok, meta, verts, starts, edges, owner = draw(
                code, rng, difficulty, vehicle, None, False
            )
            code = int(meta[15])  # "mixed" draws its family once
            if ok:
                scen = _remember(scenario(meta, verts, starts), edges, owner)
                if code == 3 or check(scen, vehicle):  # cluttered: checked as it was drawn
                    return scen
    fam = FAMILIES[int(meta[15])]
    raise RuntimeError(  # a bug in a generator, not a caller mistake
        f"{fam}: no valid scenario in {_MAX_TRIES} draws (difficulty {difficulty})"
    )


def _remember(scen: Scenario, edges, owner) -> Scenario:
    """Keep the draw's edge arrays for ``scene_arrays(scen)`` (the vector kernel's input)."""
    from .ahead import remember_arrays

    remember_arrays(scen, edges, owner)
    return scen


class Drawn:
    """A drawn scene kept as its arrays (the vector env's resets); :meth:`scenario` builds the
    :class:`Scenario` on first use."""

    __slots__ = ("meta", "verts", "starts", "edges", "owner", "name", "_scenario")

    def __init__(self, meta, verts, starts, edges, owner, scene_name: str):
        self.meta, self.verts, self.starts = meta, verts, starts
        self.edges, self.owner, self.name = edges, owner, scene_name
        self._scenario = None

    def scenario(self) -> Scenario:
        if self._scenario is None:
            scen = scenario(self.meta, self.verts, self.starts, self.name)
            self._scenario = _remember(scen, self.edges, self.owner)
        return self._scenario
