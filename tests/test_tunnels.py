"""Representative boxes: eq. (8) half-planes, Algorithm 1 against its literal transcription,
and the properties the paper relies on (each box holds its node, misses the dilated map, stays
within L_limit), checked with independent geometry (exact rectangle distances and shapely)."""

import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planners.datatypes import Configuration, Scenario, Trajectory, Tunnel
from planners.geometry import ObstacleMap, car_corners, rect_corners
from planners.tunnels import (
    TunnelConfig,
    algorithm1_reference,
    build_tunnels,
    disc_references,
    finite_difference_heading,
    grow_boxes,
    node_times,
)
from planners.vehicle import VehicleParams

VEH = VehicleParams()
FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def square(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def make_map(obstacles, region=(-30.0, -30.0, 30.0, 30.0)):
    return ObstacleMap(
        Scenario(Configuration(0, 0, 0), Configuration(1, 0, 0), tuple(obstacles), region)
    )


@st.composite
def polygon_maps(draw, n_max=5):
    """A few random convex polygons in [-10, 10]^2."""
    n = draw(st.integers(1, n_max))
    polys = []
    for _ in range(n):
        cx = draw(st.floats(-10, 10))
        cy = draw(st.floats(-10, 10))
        r = draw(st.floats(0.3, 2.5))
        k = draw(st.integers(3, 7))
        ang = np.sort(
            draw(st.lists(st.floats(0, 2 * math.pi), min_size=k, max_size=k, unique=True))
        )
        poly = np.c_[cx + r * np.cos(ang), cy + r * np.sin(ang)]
        hull = shapely.Polygon(poly).convex_hull
        if hull.geom_type != "Polygon" or hull.area < 1e-3:
            continue
        polys.append(np.asarray(hull.exterior.coords)[:-1])
    if not polys:
        polys.append(square(8, 8, 9, 9))
    return polys


frames_st = st.tuples(st.floats(-8, 8), st.floats(-8, 8), st.floats(-math.pi, math.pi))


# --------------------------------------------------------------------------- eq. (8)
@given(
    st.floats(-20, 20),
    st.floats(-20, 20),
    st.floats(-math.pi, math.pi),
    st.floats(0.05, 5),
    st.floats(0.05, 5),
    st.floats(0.05, 5),
    st.floats(0.05, 5),
    st.floats(-1.5, 1.5),
    st.floats(-1.5, 1.5),
)
def test_halfplanes_hold_inside_and_one_fails_outside(x, y, th, l0, l1, l2, l3, u, w):
    """A point inside a box meets the four inequalities; a point outside violates one."""
    ext = np.array([-l2, l0, -l3, l1])
    tun = Tunnel(rect_corners(np.array([[x, y, th]]), ext[None]))
    A, b = tun.halfplanes()
    # the point at local (u, w) scaled to the box: |u|, |w| <= 1 is inside
    lx = (u + 1) / 2 * (l0 + l2) - l2
    ly = (w + 1) / 2 * (l1 + l3) - l3
    p = np.array(
        [x + math.cos(th) * lx - math.sin(th) * ly, y + math.sin(th) * lx + math.cos(th) * ly]
    )
    r = A[0] @ p - b[0]
    inside = abs(u) <= 1 and abs(w) <= 1
    # distance outside the box along the box axes (metres)
    gap = max(lx - l0, -l2 - lx, ly - l1, -l3 - ly)
    if inside:
        assert np.all(r <= 1e-9)
    if gap > 1e-6:
        assert np.any(r > 0)
        # rows are unit normals: the largest violation is the distance beyond that edge
        assert r.max() == pytest.approx(gap, abs=1e-6)


def test_halfplanes_sign_follows_the_box_centre_for_either_orientation():
    v = square(0, 0, 2, 1)
    for verts in (v, v[::-1]):  # counter-clockwise and clockwise
        A, b = Tunnel(verts[None]).halfplanes()
        assert np.all(A[0] @ np.array([1.0, 0.5]) < b[0])
        assert np.any(A[0] @ np.array([2.5, 0.5]) > b[0])


# ----------------------------------------------------------------------- Algorithm 1
@FAST
@given(polygon_maps(), st.lists(frames_st, min_size=1, max_size=6), st.floats(0.0, 1.6))
def test_vectorised_algorithm1_makes_the_literal_algorithms_decisions(polys, frames, clearance):
    om = make_map(polys)
    cfg = TunnelConfig(step=0.25, l_limit=3.0)
    fr = np.array(frames)
    _, steps, ok = grow_boxes(om, fr, np.zeros(4), clearance, cfg)
    for i in range(len(fr)):
        ref = algorithm1_reference(om, fr[i], np.zeros(4), clearance, cfg)
        np.testing.assert_array_equal(steps[i], ref)
        if not ok[i]:
            assert np.all(steps[i] == 0)


@FAST
@given(polygon_maps(), st.lists(frames_st, min_size=1, max_size=6), st.floats(0.2, 1.6))
def test_disc_boxes_contain_the_node_miss_the_dilated_map_and_respect_l_limit(
    polys, frames, radius
):
    om = make_map(polys)
    cfg = TunnelConfig(step=0.2, l_limit=2.5)
    fr = np.array(frames)
    ext, steps, ok = grow_boxes(om, fr, np.zeros(4), radius, cfg)
    dilated = shapely.union_all([shapely.Polygon(p) for p in polys])
    for i in np.nonzero(ok)[0]:
        # the node (the frame origin) lies in its box
        assert ext[i, 0] <= 0 <= ext[i, 1] and ext[i, 2] <= 0 <= ext[i, 3]
        # exact distance of the whole box to the original obstacles exceeds R (= misses the
        # map dilated by R), checked by the foundation's rectangle routine and by shapely
        assert om.rects_clearance(fr[i : i + 1], ext[i : i + 1])[0] > radius - 1e-9
        poly = shapely.Polygon(rect_corners(fr[i], ext[i]))
        assert poly.distance(dilated) > radius - 1e-7
        # L_limit: Algorithm 1 drops a direction at the first length beyond L_limit
        lengths = steps[i] * cfg.step
        assert np.all(lengths <= cfg.l_limit + cfg.step + 1e-9)
        # maximal: every direction short of the limit is blocked one step further out
        for j in range(4):
            if steps[i, j] < cfg.max_steps:
                grown = ext[i].copy()
                grown[[1, 3, 0, 2][j]] += cfg.step * (1 if j in (0, 1) else -1)
                assert om.rects_clearance(fr[i : i + 1], grown[None])[0] <= radius + 1e-9


def test_open_space_boxes_stop_at_the_first_length_beyond_l_limit():
    om = make_map([square(25, 25, 26, 26)], region=(-50, -50, 50, 50))
    cfg = TunnelConfig()  # Table I: 0.1 m steps, 8 m
    ext, steps, ok = grow_boxes(om, np.zeros((1, 3)), np.zeros(4), 1.5, cfg)
    assert ok[0]
    np.testing.assert_array_equal(steps[0], [81, 81, 81, 81])  # 8.1 m > 8 m, 8.0 m is not
    np.testing.assert_allclose(ext[0], [-8.1, 8.1, -8.1, 8.1])


def test_wall_blocks_one_direction_at_the_dilated_distance():
    # wall 3 m ahead of the node; dilated by R = 1 it is 2 m ahead: 19 steps of 0.1 fit
    # (the 20th strip would touch the dilated wall), the other directions run to the limit
    om = make_map([square(3.0, -40, 4.0, 40)], region=(-50, -50, 50, 50))
    ext, steps, _ = grow_boxes(om, np.zeros((1, 3)), np.zeros(4), 1.0, TunnelConfig())
    assert steps[0, 0] == 19
    assert ext[0, 1] == pytest.approx(1.9)
    np.testing.assert_array_equal(steps[0, 1:], [81, 81, 81])


def test_node_inside_the_dilated_map_gets_no_box():
    om = make_map([square(0.5, -1, 1.5, 1)])
    ext, steps, ok = grow_boxes(om, np.zeros((1, 3)), np.zeros(4), 1.0, TunnelConfig())
    assert not ok[0] and np.all(steps == 0) and np.all(ext == 0)


@FAST
@given(polygon_maps(), st.lists(frames_st, min_size=1, max_size=4))
def test_footprint_boxes_contain_the_car_and_miss_the_original_map(polys, frames):
    om = make_map(polys)
    fr = np.array(frames)
    core = np.array(VEH.body_box())
    ext, steps, ok = grow_boxes(om, fr, core, 0.0, TunnelConfig(step=0.2, l_limit=2.0))
    for i in range(len(fr)):
        assert ok[i] == (not om.collides(fr[i : i + 1], VEH)[0])
        if not ok[i]:
            continue
        tun = Tunnel(rect_corners(fr[i : i + 1], ext[i : i + 1]))
        corners = car_corners(fr[i], VEH)
        A, b = tun.halfplanes()
        assert np.all(corners @ A[0].T <= b[0] + 1e-9)
        assert not om.rects_collide(fr[i : i + 1], ext[i : i + 1])[0]
        ref = algorithm1_reference(om, fr[i], core, 0.0, TunnelConfig(step=0.2, l_limit=2.0))
        np.testing.assert_array_equal(steps[i], ref)


# ------------------------------------------------------------------------- references
def straight_traj(length=12.0, tf=6.0, n=121, heading=0.3):
    t = np.linspace(0, tf, n)
    s = length * (t / tf)
    st_ = np.zeros((n, 5))
    st_[:, 0] = s * math.cos(heading)
    st_[:, 1] = s * math.sin(heading)
    st_[:, 2] = heading
    st_[:, 3] = length / tf
    return Trajectory(t, st_, np.zeros((n, 2)))


def test_nodes_are_even_in_time_and_discs_follow_eq_6a():
    tr = straight_traj()
    t = node_times(tr, 61)
    np.testing.assert_allclose(np.diff(t), tr.duration / 60)
    c = disc_references(tr, VEH, 2, t)
    lw, lf, lr = VEH.wheelbase, VEH.front_hang, VEH.rear_hang
    pose = tr.sample(t)[0]
    d_front = (3 * lw + 3 * lf - lr) / 4
    d_rear = (lw + lf - 3 * lr) / 4
    np.testing.assert_allclose(c[:, 1, 0], pose[:, 0] + d_front * np.cos(pose[:, 2]))
    np.testing.assert_allclose(c[:, 1, 1], pose[:, 1] + d_front * np.sin(pose[:, 2]))
    np.testing.assert_allclose(c[:, 0, 0], pose[:, 0] + d_rear * np.cos(pose[:, 2]))
    assert VEH.disc_radius(2) == pytest.approx(0.5 * math.hypot((lr + lw + lf) / 2, VEH.width))


def test_finite_difference_heading_of_a_line_and_at_rest():
    pts = np.c_[np.linspace(0, 3, 7), np.linspace(0, -3, 7)]
    np.testing.assert_allclose(finite_difference_heading(pts, np.zeros(7)), -math.pi / 4)
    still = np.zeros((5, 2))
    fb = np.full(5, 0.7)
    np.testing.assert_allclose(finite_difference_heading(still, fb), 0.7)


def test_build_tunnels_forms_and_labels():
    om = make_map([square(-5, 4, 15, 6), square(-5, -6, 15, -4)])
    tr = straight_traj(length=8, heading=0.0)
    ts = build_tunnels(tr, om, VEH, TunnelConfig(), form="discs")
    assert ts.form == "discs" and ts.ok and len(ts.tunnels) == 2
    assert [t.label for t in ts.tunnels] == ["disc 0", "disc 1"]
    # every box holds its reference disc centre
    c = disc_references(tr, VEH, 2, ts.times)
    for j, tun in enumerate(ts.tunnels):
        assert np.all(tun.contains(c[:, j]))
    fp = build_tunnels(tr, om, VEH, TunnelConfig(), form="footprint")
    assert fp.form == "footprint" and len(fp.tunnels) == 4
    corners = car_corners(fp.poses, VEH)
    for j, tun in enumerate(fp.tunnels):
        assert np.all(tun.contains(corners[:, j]))
        # the offset is that corner in the vehicle frame
        ox, oy = tun.offset
        th = fp.poses[:, 2]
        world = (
            fp.poses[:, :2]
            + np.c_[ox * np.cos(th) - oy * np.sin(th), ox * np.sin(th) + oy * np.cos(th)]
        )
        np.testing.assert_allclose(world, corners[:, j], atol=1e-12)
    # a corridor 8 m wide: the discs fit with room, the automatic form keeps them
    mixed = build_tunnels(tr, om, VEH, TunnelConfig(), form="mixed")
    assert mixed.form == "discs" and mixed.n_footprint_nodes == 0


def test_mixed_form_switches_to_the_footprint_where_discs_do_not_fit():
    # a corridor 2.4 m wide: the car (1.94 m) fits, the discs (2 x 1.52 m radius) do not
    om = make_map([square(-5, 1.2, 15, 3), square(-5, -3, 15, -1.2)])
    tr = straight_traj(length=8, heading=0.0)
    mixed = build_tunnels(tr, om, VEH, TunnelConfig(), form="mixed")
    assert mixed.form == "footprint" and mixed.ok
    discs = build_tunnels(tr, om, VEH, TunnelConfig(), form="discs")
    assert not discs.ok and not discs.fits.any()


@pytest.mark.parametrize(
    "field, value",
    [
        ("n_boxes", 1),
        ("step", 0.0),
        ("l_limit", -1.0),
        ("n_discs", 0),
        ("margin", -0.1),
        ("step", 9.0),
    ],
)
def test_tunnel_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        TunnelConfig(**{field: value})


def test_unknown_form_is_a_caller_mistake():
    with pytest.raises(ValueError, match="form"):
        build_tunnels(straight_traj(), make_map([square(5, 5, 6, 6)]), VEH, form="hexagons")


@FAST
@given(polygon_maps(), st.lists(frames_st, min_size=1, max_size=20), st.floats(0.0, 12.0))
def test_rectangle_clearance_is_exact_near_and_far(polys, frames, spread):
    """The clearance routine the boxes and the verification rely on matches shapely, for
    rectangles close to the obstacles and beyond its 2 m pruning distance alike."""
    om = make_map(polys, region=(-60, -60, 60, 60))
    fr = np.array(frames) * (1 + spread / 8)
    ext = np.array([-0.9, 3.7, -0.97, 0.97])
    got, hit = om.rects_clearance_and_collide(fr, ext)
    union = shapely.union_all([shapely.Polygon(p) for p in polys])
    for i in range(len(fr)):
        rect = shapely.Polygon(rect_corners(fr[i], ext))
        region_gap = 60 - np.abs(rect_corners(fr[i], ext)).max()
        expected = min(rect.distance(union), max(region_gap, 0.0))
        assert got[i] == pytest.approx(expected, abs=1e-9)
        if hit[i]:
            assert rect.distance(union) < 1e-9
        else:
            assert rect.intersection(union).area < 1e-9
