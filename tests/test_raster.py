"""The coarse search's raster algorithms (planners.coarse.raster, the vectorised rasteriser and
the pruned exact clearance queries): the same numbers as scipy and as the per-item references."""

import math

import numpy as np
import pytest
from scipy import ndimage

from planners.coarse import raster
from planners.coarse.collision import DistanceField
from planners.datatypes import Configuration, Scenario
from planners.geometry import ObstacleMap, _points_to_segments, rect_corners


@pytest.mark.parametrize("seed", range(6))
def test_numpy_distance_transform_equals_scipy(seed):
    rng = np.random.default_rng(seed)
    for _ in range(25):
        shape = tuple(int(s) for s in rng.integers(1, 70, 2))
        occ = rng.random(shape) < rng.choice([0.001, 0.02, 0.2, 0.8])
        got = raster._distance_transform_numpy(occ) if occ.any() else None
        if occ.any():
            assert np.array_equal(got, ndimage.distance_transform_edt(~occ))
    # a column without any occupied cell, and a single occupied cell
    occ = np.zeros((9, 13), dtype=bool)
    occ[4, 0] = True
    assert np.array_equal(
        raster._distance_transform_numpy(occ), ndimage.distance_transform_edt(~occ)
    )
    assert np.isinf(raster.distance_transform(np.zeros((3, 4), dtype=bool))).all()


def test_distance_transform_refuses_non_2d():
    with pytest.raises(ValueError, match="occ must be 2-D"):
        raster.distance_transform(np.zeros(5, dtype=bool))


@pytest.mark.parametrize("seed", range(6))
def test_grid_distances_bit_equal_to_dijkstra(seed):
    rng = np.random.default_rng(100 + seed)
    for _ in range(20):
        shape = tuple(int(s) for s in rng.integers(1, 60, 2))
        free = rng.random(shape) >= rng.choice([0.0, 0.2, 0.45])
        src = (int(rng.integers(shape[0])), int(rng.integers(shape[1])))
        want = raster._grid_distances_scipy(free, src, 0.5)  # the old scipy path
        got = raster.grid_distances(free, src, 0.5)
        assert np.array_equal(got, want)
        assert np.array_equal(raster._grid_distances_scipy(free, src, 0.5), want)


def test_grid_distances_refuses_a_source_outside():
    with pytest.raises(ValueError, match="source"):
        raster.grid_distances(np.ones((3, 3), dtype=bool), (3, 0), 1.0)


def _random_polygons(rng, n):
    polys = []
    for _ in range(n):
        c = rng.uniform(-8, 8, 2)
        k = int(rng.integers(3, 9))
        ang = (np.arange(k) + rng.uniform(0.1, 0.9, k)) * (2 * np.pi / k)
        rad = rng.uniform(0.05, 2.5, k)  # star-shaped, often concave
        polys.append(c + np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1))
    return polys


def _scenario(polys):
    return Scenario(
        start=Configuration(-9.5, -9.5, 0.0),
        goal=Configuration(9.5, 9.5, 0.0),
        obstacles=polys,
        region=(-10.0, -10.0, 10.0, 10.0),
    )


def _rasterise_one(fld, occ: np.ndarray, poly: np.ndarray) -> None:
    """The per-polygon rasteriser DistanceField used before ``_rasterise_all``: the reference."""
    h = fld.h
    x0, y0 = fld.region[0], fld.region[1]
    ny, nx = occ.shape
    a = poly
    b = np.roll(poly, -1, axis=0)
    # boundary: samples every h/4 along each edge
    seg = np.hypot(*(b - a).T)
    n = np.maximum(1, np.ceil(seg / (0.25 * h)).astype(int))
    t = np.concatenate([np.arange(k + 1) / k for k in n])
    ea = np.repeat(a, n + 1, axis=0)
    eb = np.repeat(b, n + 1, axis=0)
    pts = ea + t[:, None] * (eb - ea)
    ix = np.floor((pts[:, 0] - x0) / h).astype(np.int64)
    iy = np.floor((pts[:, 1] - y0) / h).astype(np.int64)
    ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    occ[iy[ok], ix[ok]] = True
    # interior: scanline parity over cell centres
    r0 = max(0, math.floor((poly[:, 1].min() - y0) / h - 0.5))
    r1 = min(ny - 1, math.ceil((poly[:, 1].max() - y0) / h - 0.5))
    if r1 < r0:
        return
    yc = y0 + (np.arange(r0, r1 + 1) + 0.5) * h
    ay, by = a[:, 1][None, :], b[:, 1][None, :]
    cross = (ay > yc[:, None]) != (by > yc[:, None])
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = a[:, 0][None, :] + (yc[:, None] - ay) * (b[:, 0] - a[:, 0])[None, :] / (by - ay)
    rows, cols = np.nonzero(cross)
    if len(rows) == 0:
        return
    col = np.clip(np.floor((xi[rows, cols] - x0) / h - 0.5).astype(np.int64) + 1, 0, nx)
    tog = np.zeros((r1 - r0 + 1, nx + 1), dtype=np.int64)
    np.add.at(tog, (rows, col), 1)
    inside = (np.cumsum(tog, axis=1)[:, :nx] % 2) == 1
    occ[r0 : r1 + 1] |= inside


def test_rasterise_all_marks_the_cells_of_the_per_polygon_rasteriser():
    rng = np.random.default_rng(7)
    for n in (1, 5, 40):
        polys = _random_polygons(rng, n)
        fld = DistanceField(_scenario(polys), 0.1)
        ny, nx = fld.shape
        ref = np.zeros((ny, nx), dtype=bool)
        for p in polys:
            _rasterise_one(fld, ref, p)
        assert np.array_equal(fld._rasterise_all(ny, nx, polys), ref)


def test_pruned_clearance_queries_equal_the_unpruned_ones():
    rng = np.random.default_rng(3)
    polys = _random_polygons(rng, 30)
    omap = ObstacleMap(_scenario(polys))
    frames = np.column_stack([rng.uniform(-10, 10, (600, 2)), rng.uniform(-4, 4, 600)])
    ext = np.array([-1.0, 3.8, -0.9, 0.9])
    got = omap.rects_clearance(frames, ext)
    every = np.arange(len(omap.p0))
    want = np.empty(len(frames))
    for i in range(len(frames)):
        f = frames[i : i + 1]
        e = ext[None]
        c = rect_corners(f, e)
        d = omap._obstacle_distance(f, e, c, every, every)[0]
        r = omap.region
        dreg = max(
            0.0,
            min(
                c[0, :, 0].min() - r[0],
                r[2] - c[0, :, 0].max(),
                c[0, :, 1].min() - r[1],
                r[3] - c[0, :, 1].max(),
            ),
        )
        want[i] = min(d, dreg)
    want[omap.rects_collide(frames, ext)] = 0.0
    assert np.array_equal(got, want)
    pts = rng.uniform(-10, 10, (700, 2))
    pd = omap.point_distance(pts)
    unsigned = _points_to_segments(pts[:, None, :], omap.p0, omap.p1)[:, 0, :].min(axis=1)
    inside = omap._points_in_polygons(pts, every)
    r = omap.region
    dreg = np.minimum.reduce(
        [pts[:, 0] - r[0], r[2] - pts[:, 0], pts[:, 1] - r[1], r[3] - pts[:, 1]]
    )
    assert np.array_equal(pd, np.minimum(np.where(inside, -unsigned, unsigned), dreg))


def test_distance_transform_gives_the_same_numbers_on_either_path(monkeypatch):
    occ = np.random.default_rng(11).random((40, 55)) < 0.05
    monkeypatch.setattr(raster, "_numpy_seconds", 0.0)
    monkeypatch.setattr(raster, "_scipy_loaded", lambda name: False)
    by_numpy = raster.distance_transform(occ)
    assert raster._numpy_seconds > 0.0  # the numpy path ran and was counted
    monkeypatch.setattr(raster, "_numpy_seconds", raster.SCIPY_IMPORT_SECONDS)
    by_scipy = raster.distance_transform(occ)
    assert np.array_equal(by_numpy, by_scipy)
    assert np.array_equal(by_numpy, ndimage.distance_transform_edt(~occ))
