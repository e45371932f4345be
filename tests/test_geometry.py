"""Exact rectangle geometry against shapely, analytic layouts and hypothesis properties."""

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from planners.cases import load_case
from planners.datatypes import Configuration, Scenario, Trajectory
from planners.geometry import ObstacleMap, car_corners, disc_centres, verify_trajectory
from planners.vehicle import VehicleParams

VEH = VehicleParams()


def box(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def simple_map(obstacles, region=(-20, -20, 20, 20)):
    return ObstacleMap(
        Scenario(Configuration(0, 0, 0), Configuration(1, 0, 0), tuple(obstacles), region)
    )


def test_car_rectangle_at_origin():
    c = car_corners(np.array([0.0, 0.0, 0.0]), VEH)
    np.testing.assert_allclose(
        c, [[-0.929, -0.971], [3.76, -0.971], [3.76, 0.971], [-0.929, 0.971]]
    )


def test_discs_cover_the_body():
    # every point of the rectangle lies in one of the n discs
    rng = np.random.default_rng(0)
    pts = np.stack(
        [
            rng.uniform(-VEH.rear_hang, VEH.wheelbase + VEH.front_hang, 5000),
            rng.uniform(-VEH.width / 2, VEH.width / 2, 5000),
        ],
        -1,
    )
    for n in (1, 2, 3, 6):
        c = disc_centres(np.zeros(3), VEH, n)
        d = np.linalg.norm(pts[:, None, :] - c[None], axis=-1).min(axis=1)
        assert np.all(d <= VEH.disc_radius(n) + 1e-12)


def test_clearance_to_a_wall_is_analytic():
    # a wall 1.5 m ahead of the front bumper, and 2 m to the left side
    om = simple_map([box(3.76 + 1.5, -5, 7, 5), box(-5, 0.971 + 2.0, 3, 4)])
    assert om.clearance(np.zeros((1, 3)), VEH)[0] == pytest.approx(1.5)
    assert not om.collides(np.zeros((1, 3)), VEH)[0]
    assert om.collides(np.zeros((1, 3)), VEH, margin=1.6)[0]
    # rotated by 90 degrees: the left side now faces -x
    om2 = simple_map([box(-0.971 - 0.7, -3, -0.971 - 0.2, 3)])
    assert om2.clearance(np.array([[0, 0, math.pi / 2]]), VEH)[0] == pytest.approx(0.2)


def test_car_inside_a_large_obstacle_collides():
    om = simple_map([box(-10, -10, 10, 10)], region=(-30, -30, 30, 30))
    assert om.collides(np.zeros((1, 3)), VEH)[0]
    assert om.clearance(np.zeros((1, 3)), VEH)[0] == 0.0


def test_region_edge_counts_as_obstacle():
    om = simple_map([], region=(-2, -2, 4.5, 2))
    assert not om.collides(np.zeros((1, 3)), VEH)[0]
    assert om.clearance(np.zeros((1, 3)), VEH)[0] == pytest.approx(
        min(4.5 - 3.76, 2 - 0.971, 2 - 0.929)
    )
    assert om.collides(np.array([[0.8, 0, 0]]), VEH)[0]


def test_nonconvex_obstacle_notch():
    # a C-shaped obstacle open to the left: a point in the notch is outside, one in an arm inside,
    # and a car parked in the notch misses it while one shifted into the arm does not
    c_shape = np.array(
        [[-3, -3], [12, -3], [12, 6], [-3, 6], [-3, 3.2], [9, 3.2], [9, -0.2], [-3, -0.2]],
        dtype=float,
    )
    om = simple_map([c_shape], region=(-30, -30, 30, 30))
    assert om.point_distance(np.array([[5.0, 4.5]]))[0] < 0  # inside the top arm
    assert om.point_distance(np.array([[5.0, 1.5]]))[0] == pytest.approx(1.7)  # in the notch
    assert not om.collides(np.array([[1.0, 1.5, 0.0]]), VEH)[0]
    assert om.collides(np.array([[1.0, 2.5, 0.0]]), VEH)[0]
    assert om.clearance(np.array([[1.0, 1.5, 0.0]]), VEH)[0] == pytest.approx(
        min(1.7 - 0.971, 9 - 4.76)
    )


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-8, 8),
    y=st.floats(-8, 8),
    th=st.floats(-math.pi, math.pi),
    ox=st.floats(-8, 8),
    oy=st.floats(-8, 8),
    w=st.floats(0.1, 4),
    h=st.floats(0.1, 4),
    rot=st.floats(0, math.pi),
)
def test_matches_shapely(x, y, th, ox, oy, w, h, rot):
    c, s = math.cos(rot), math.sin(rot)
    poly = np.array(
        [
            [ox + c * px - s * py, oy + s * px + c * py]
            for px, py in [(0, 0), (w, 0), (w, h), (0, h)]
        ]
    )
    om = simple_map([poly], region=(-30, -30, 30, 30))
    pose = np.array([[x, y, th]])
    car = shapely.Polygon(car_corners(pose[0], VEH))
    obs = shapely.Polygon(poly)
    assert om.collides(pose, VEH)[0] == car.intersects(obs)
    ref = (
        0.0
        if car.intersects(obs)
        else min(car.distance(obs), car.distance(shapely.box(-30, -30, 30, 30).exterior))
    )
    assert om.clearance(pose, VEH)[0] == pytest.approx(ref, abs=1e-9)


def test_benchmark_start_and_goal_poses_are_free(tpcap_files, liom_files):
    for f in tpcap_files + liom_files:
        sc = load_case(f).to_local()
        om = ObstacleMap(sc)
        poses = np.array([sc.start.pose, sc.goal.pose])
        assert not om.collides(poses, VEH).any(), f.name
        assert np.all(om.clearance(poses, VEH) > 0.1), f.name


def test_disc_cover_misfit_is_detected(tpcap_files):
    # Case 2's goal slot: the exact rectangle has 0.42 m of clearance but two discs do not fit
    sc = load_case([p for p in tpcap_files if p.stem == "Case2"][0]).to_local()
    om = ObstacleMap(sc)
    assert om.clearance(sc.goal.pose[None], VEH)[0] == pytest.approx(0.422, abs=1e-3)
    assert not om.discs_fit(sc.goal.pose[None], VEH, 2)[0]
    assert om.discs_fit(sc.start.pose[None], VEH, 2)[0]


def test_verify_catches_collision_between_nodes():
    # two nodes on either side of a thin wall: both nodes are free, the motion between them is not
    om = simple_map([box(4.5, -5, 4.6, 5)])
    t = np.array([0.0, 1.0])
    states = np.array([[-1.0, 0, 0, 0, 0], [5.6 + 0.929 + 0.1, 0, 0, 0, 0]])
    traj = Trajectory(t, states, np.zeros((2, 2)))
    assert not om.collides(states[:, :3], VEH).any()
    rep = verify_trajectory(traj, om, VEH)
    assert not rep.ok and rep.first_collision_time is not None and rep.min_clearance == 0.0
    free = Trajectory(t, np.array([[-1.0, 0, 0, 0, 0], [-0.5, 0, 0, 0, 0]]), np.zeros((2, 2)))
    rep2 = verify_trajectory(free, om, VEH)
    # the closest approach is at the end: front bumper at -0.5 + 3.76 = 3.26, wall at 4.5
    assert rep2.ok and rep2.min_clearance == pytest.approx(4.5 - 3.26, abs=1e-9)
    assert rep2.worst_time == pytest.approx(1.0)


def test_verify_trajectory_two_passes_match_checking_every_sample():
    """The strided first pass of verify_trajectory and its refinement give exactly the result
    of checking every sample."""
    from planners.cases import benchmark_dir, load_case
    from planners.pipeline import plan

    veh = VehicleParams()
    for name in ("tpcap/Case1", "liom115/CaseNo_5"):
        folder, case = name.split("/")
        scen = load_case(benchmark_dir(folder) / f"{case}.csv")
        res = plan(scen, veh, stage="coarse")
        assert res.success
        om = ObstacleMap(scen)
        reach = max(
            np.hypot(veh.wheelbase + veh.front_hang, veh.width / 2),
            np.hypot(veh.rear_hang, veh.width / 2),
        )
        # a trajectory pushed into an obstacle too: the collisions must be found as well
        moved = res.trajectory.shifted(0.0, 0.4)
        for traj in (res.trajectory, moved):
            times, poses = traj.densified_poses(0.02, reach)
            clear, hit = om.rects_clearance_and_collide(poses, np.array(veh.body_box()))
            rep = verify_trajectory(traj, om, veh)
            assert rep.min_clearance == float(clear.min())
            assert rep.worst_time == float(times[np.argmin(clear)])
            assert rep.n_samples == len(times)
            if hit.any():
                assert rep.first_collision_time == float(times[np.argmax(hit)])
            else:
                assert rep.first_collision_time is None
