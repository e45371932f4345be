"""Collision and lidar of the env's world: hand-made layouts, pymunk vs numpy, ObstacleMap."""

import math
import pickle

import numpy as np
import pytest
import shapely

from planners.cases import benchmark_dir, list_cases, load_case
from planners.datatypes import Configuration, Scenario
from planners.geometry import ObstacleMap
from planners.vehicle import VehicleParams
from tunnelpark_gym.world import LidarSpec, World, convex_parts

VEH = VehicleParams()
HL, HW = VEH.length / 2.0, VEH.width / 2.0
OFF = VEH.centre_offset  # P -> body centre


def box(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def scene(obstacles, region=(-50.0, -50.0, 50.0, 50.0)):
    return Scenario(Configuration(0, 0, 0), Configuration(1, 0, 0), tuple(obstacles), region)


def ray_index(spec: LidarSpec, angle: float) -> int:
    k = int(np.argmin(np.abs((spec.angles - angle + np.pi) % (2 * np.pi) - np.pi)))
    assert abs(spec.angles[k] - angle) < 1e-12
    return k


@pytest.mark.parametrize("backend", ["numpy", "pymunk"])
def test_ray_hits_a_wall_at_a_known_distance(backend):
    spec = LidarSpec(n_rays=64, range=20.0)
    w = World(scene([box(10.0, -3.0, 12.0, 3.0)]), VEH, spec, backend)
    collision, clear = w.sense(0.0, 0.0, 0.0)
    assert not collision
    # straight ahead: from the front bumper (P + L_W + L_F) to the wall at x = 10
    assert clear[ray_index(spec, 0.0)] == pytest.approx(
        10.0 - (VEH.wheelbase + VEH.front_hang), abs=1e-12
    )
    # straight left: nothing but the region's edge at y = 50, from the body side
    assert clear[ray_index(spec, math.pi / 2)] == pytest.approx(20.0, abs=1e-12)  # capped at range
    w2 = World(scene([], region=(-50, -5, 50, 8)), VEH, spec, backend)
    _, clear2 = w2.sense(0.0, 0.0, 0.0)
    assert clear2[ray_index(spec, math.pi / 2)] == pytest.approx(8.0 - HW, abs=1e-12)
    assert clear2[ray_index(spec, -math.pi / 2)] == pytest.approx(5.0 - HW, abs=1e-12)
    # a diagonal ray at 45 deg meets a long wall x = 10 at (10 - cx) / cos 45 from the centre;
    # it leaves the body through the side, at HW / sin 45
    w3 = World(scene([box(10.0, -30.0, 12.0, 30.0)]), VEH, spec, backend)
    _, clear3 = w3.sense(0.0, 0.0, 0.0)
    t_exit = min(HL / math.cos(math.pi / 4), HW / math.sin(math.pi / 4))
    expected = (10.0 - OFF) / math.cos(math.pi / 4) - t_exit
    assert clear3[ray_index(spec, math.pi / 4)] == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("backend", ["numpy", "pymunk"])
def test_rotated_car_and_known_hit(backend):
    spec = LidarSpec(n_rays=8, range=30.0)
    w = World(scene([box(-1.0, 15.0, 1.0, 16.0)]), VEH, spec, backend)
    # heading +90 deg with the body centre at the origin: the forward ray hits y = 15
    x, y = 0.0, -OFF
    _, clear = w.sense(x, y, math.pi / 2)
    assert clear[ray_index(spec, 0.0)] == pytest.approx(15.0 - HL, abs=1e-12)


@pytest.mark.parametrize("backend", ["numpy", "pymunk"])
def test_collision_cases(backend):
    cases = {
        # a pillar wholly inside the body: no car corner inside it, no edge crossing
        "pillar inside": (box(1.0, -0.2, 1.4, 0.2), True),
        # a thin bar crossing the body: no vertex inside, no corner inside the bar
        "bar across": (box(0.8, -10.0, 1.0, 10.0), True),
        # a sliver cutting a corner off the front-left
        "corner sliver": (np.array([[3.70, 0.90], [3.85, 0.90], [3.85, 1.2]]), True),
        # one centimetre beside the body
        "near miss side": (box(-1.0, HW + 0.01, 3.0, HW + 1.0), False),
        "near miss front": (box(3.76 + 0.01, -0.5, 5.0, 0.5), False),
    }
    for name, (poly, expected) in cases.items():
        scen = scene([poly])
        w = World(scen, VEH, LidarSpec(n_rays=16), backend)
        assert w.collides(0.0, 0.0, 0.0) == expected, name
        assert ObstacleMap(scen).collides(np.zeros((1, 3)), VEH)[0] == expected, name


@pytest.mark.parametrize("backend", ["numpy", "pymunk"])
def test_region_edge_is_an_obstacle(backend):
    w = World(scene([], region=(-2.0, -5.0, 20.0, 5.0)), VEH, LidarSpec(n_rays=4), backend)
    assert not w.collides(0.0, 0.0, 0.0)  # rear bumper at -0.929, 1.07 m inside
    assert w.collides(-1.1, 0.0, 0.0)  # rear bumper at -2.029: outside
    assert w.collides(-30.0, 0.0, 0.0)  # wholly outside


def random_layout(rng, n_poly=8, nonconvex=True):
    polys = []
    for _ in range(n_poly):
        c = rng.uniform(-15, 15, 2)
        if nonconvex and rng.random() < 0.4:  # an L shape
            a, b = rng.uniform(1.5, 4, 2)
            p = np.array([[0, 0], [a, 0], [a, 0.8], [0.8, 0.8], [0.8, b], [0, b]])
        else:
            k = rng.integers(3, 7)
            ang = np.sort(rng.uniform(0, 2 * np.pi, k))
            p = np.column_stack([np.cos(ang), np.sin(ang)]) * rng.uniform(0.5, 3.0)
        th = rng.uniform(-np.pi, np.pi)
        rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        poly = p @ rot.T + c
        if shapely.Polygon(poly).is_valid and shapely.Polygon(poly).area > 0.05:
            polys.append(poly)
    return scene(polys, region=(-20.0, -18.0, 21.0, 19.0))


@pytest.mark.parametrize("seed", range(6))
def test_numpy_and_pymunk_agree_on_random_layouts(seed):
    rng = np.random.default_rng(seed)
    scen = random_layout(rng)
    spec = LidarSpec(n_rays=48, range=12.0)
    wn = World(scen, VEH, spec, "numpy")
    wp = World(scen, VEH, spec, "pymunk")
    omap = ObstacleMap(scen)
    poses = np.column_stack(
        [rng.uniform(-20, 21, 300), rng.uniform(-18, 19, 300), rng.uniform(-np.pi, np.pi, 300)]
    )
    truth = omap.collides(poses, VEH)
    clearance = omap.clearance(poses, VEH)
    n_free = 0
    for p, hit, clr in zip(poses, truth, clearance, strict=True):
        cn, ln = wn.sense(*p)
        cp, lp = wp.sense(*p)
        if clr > 1e-6 or hit:  # skip exact touching, where the answer is a rounding matter
            assert cn == hit, p
            assert cp == hit, p
        if not hit:
            n_free += 1
            np.testing.assert_allclose(ln, lp, rtol=0, atol=1e-6)
            assert np.all((ln >= 0) & (ln <= spec.range))
    assert n_free > 50


@pytest.mark.parametrize("name", ["tpcap", "liom115"])
def test_numpy_and_pymunk_agree_on_public_cases(name):
    rng = np.random.default_rng(7)
    files = list_cases(benchmark_dir(name))
    for f in [files[i] for i in rng.choice(len(files), 4, replace=False)]:
        scen = load_case(f).to_local()
        wn = World(scen, VEH, LidarSpec(n_rays=32), "numpy")
        wp = World(scen, VEH, LidarSpec(n_rays=32), "pymunk")
        omap = ObstacleMap(scen)
        x0, y0, x1, y1 = scen.region
        poses = np.column_stack(
            [rng.uniform(x0, x1, 80), rng.uniform(y0, y1, 80), rng.uniform(-np.pi, np.pi, 80)]
        )
        poses = np.vstack([scen.start.pose, scen.goal.pose, poses])
        truth = omap.collides(poses, VEH)
        for p, hit in zip(poses, truth, strict=True):
            cn, ln = wn.sense(*p)
            cp, lp = wp.sense(*p)
            assert cn == hit and cp == hit
            if not hit:
                np.testing.assert_allclose(ln, lp, atol=1e-6)
        assert not truth[0] and not truth[1]


def test_convex_parts_tile_the_polygon():
    poly = np.array([[0, 0], [4, 0], [4, 1], [1, 1], [1, 3], [0, 3]], dtype=float)
    parts = convex_parts(poly)
    assert len(parts) > 1
    union = shapely.union_all([shapely.Polygon(p) for p in parts])
    assert union.symmetric_difference(shapely.Polygon(poly)).area < 1e-9
    assert sum(shapely.Polygon(p).area for p in parts) == pytest.approx(shapely.Polygon(poly).area)
    square = box(0, 0, 1, 1)
    assert len(convex_parts(square)) == 1


def test_lidar_layout_and_validation():
    full = LidarSpec(n_rays=4)
    np.testing.assert_allclose(full.angles, [-np.pi, -np.pi / 2, 0.0, np.pi / 2])
    front = LidarSpec(n_rays=3, fov=np.pi)
    np.testing.assert_allclose(front.angles, [-np.pi / 2, 0.0, np.pi / 2])
    for bad in (
        {"n_rays": -1},
        {"n_rays": 2.5},
        {"range": 0.0},
        {"fov": 7.0},
        {"range": float("nan")},
    ):
        with pytest.raises(ValueError, match=next(iter(bad))):
            LidarSpec(**bad)
    w = World(scene([]), VEH, LidarSpec(n_rays=0))
    c, clear = w.sense(0.0, 0.0, 0.0)
    assert not c and clear.shape == (0,)
    with pytest.raises(ValueError, match="backend"):
        World(scene([]), VEH, backend="box2d")


def test_world_pickles_and_answers_the_same():
    rng = np.random.default_rng(3)
    scen = random_layout(rng)
    for backend in ("numpy", "pymunk"):
        w = World(scen, VEH, LidarSpec(n_rays=16), backend)
        before = w.sense(1.0, 2.0, 0.3)
        w2 = pickle.loads(pickle.dumps(w))
        after = w2.sense(1.0, 2.0, 0.3)
        assert before[0] == after[0]
        np.testing.assert_array_equal(before[1], after[1])


@pytest.mark.parametrize("seed", range(3))
def test_grown_footprint_test_equals_obstacle_map(seed):
    rng = np.random.default_rng(100 + seed)
    scen = random_layout(rng)
    w = World(scen, VEH, LidarSpec(n_rays=8))
    omap = ObstacleMap(scen)
    for margin in (0.0, 0.1, 0.4, 1.5):
        poses = np.column_stack(
            [rng.uniform(-20, 21, 200), rng.uniform(-18, 19, 200), rng.uniform(-np.pi, np.pi, 200)]
        )
        truth = omap.collides(poses, VEH, margin)
        clearance = omap.clearance(poses, VEH)
        for p, hit, clr in zip(poses, truth, clearance, strict=True):
            if abs(clr - margin) > 1e-6:  # not exactly at the margin
                assert w.footprint_collides(*p, margin) == hit, (p, margin)
    with pytest.raises(ValueError, match="margin"):
        w.footprint_collides(0.0, 0.0, 0.0, -1.0)
