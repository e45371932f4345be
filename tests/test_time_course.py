"""The minimum-time course (Section III-B): bounds, stops at cusps, analytic times."""

import math

import numpy as np
import pytest

from planners.coarse import CoarsePath
from planners.coarse.time_course import GridProfile, SpeedProfile, TimeCourse, min_time, time_course
from planners.vehicle import VehicleParams

VEH = VehicleParams()
TOL = 1e-9


def straight_path(d, step=0.1, direction=1, heading=0.3):
    n = max(1, math.ceil(d / step))
    s = np.linspace(0.0, d, n + 1)
    poses = np.stack(
        [
            direction * s * math.cos(heading),
            direction * s * math.sin(heading),
            np.full_like(s, heading),
        ],
        -1,
    )
    m = len(s)
    return CoarsePath(poses, np.full(m, direction), np.zeros(m), s, np.ones(m, bool))


def shuttle_path(lengths, step=0.1):
    """Straight forward/backward stretches along x with a cusp between each."""
    poses, dirs, ss = [np.zeros(3)], [], [0.0]
    x, s_tot, gear = 0.0, 0.0, 1
    for L in lengths:
        n = max(1, math.ceil(L / step))
        for k in range(1, n + 1):
            poses.append(np.array([x + gear * L * k / n, 0.0, 0.0]))
            ss.append(s_tot + L * k / n)
            dirs.append(gear)
        x += gear * L
        s_tot += L
        gear = -gear
    dirs.append(dirs[-1])
    m = len(poses)
    return CoarsePath(
        np.array(poses), np.array(dirs), np.full(m, 0.2), np.array(ss), np.ones(m, bool)
    )


@pytest.mark.parametrize("d", [0.3, 1.0, 2.25, 2.26, 5.0, 40.0])
@pytest.mark.parametrize("veh", [VEH, VehicleParams.tpcap()])
def test_single_straight_is_the_analytic_minimum_time(d, veh):
    tc = time_course(straight_path(d), veh)
    v, a = veh.v_max, veh.a_max
    expected = d / v + v / a if d >= v * v / a else 2.0 * math.sqrt(d / a)
    assert tc.duration == pytest.approx(expected, rel=1e-12)
    assert min_time(d, v, a) == pytest.approx(expected, rel=1e-12)
    traj = tc.trajectory()
    peak = np.max(np.abs(traj.v))
    assert peak == pytest.approx(min(v, math.sqrt(a * d)), rel=1e-9)


def test_every_bound_and_stop_holds_on_a_shuttle():
    path = shuttle_path([4.0, 1.0, 12.0, 0.4])
    for veh in (VEH, VehicleParams.tpcap()):
        tc = TimeCourse(path, veh)
        for traj in (tc.trajectory(), tc.resampled(60), tc.resampled(7)):
            assert np.all(np.abs(traj.v) <= veh.v_max + TOL)
            assert np.all(np.abs(traj.a) <= veh.a_max + TOL)
            assert np.all(np.abs(traj.phi) <= veh.phi_max + TOL)
            assert traj.v[0] == 0.0 and traj.v[-1] == 0.0
            assert np.all(np.diff(traj.t) > 0)
        traj = tc.trajectory()
        # v = 0 at each cusp, and the sign of v follows the gear in between
        t_cusp = tc.time_at(path.s[list(path.gear_changes)])
        assert len(t_cusp) == 3
        np.testing.assert_allclose(tc.velocity(t_cusp), 0.0, atol=1e-12)
        assert traj.gear_changes() == path.n_gear_changes
        # total time is the sum of the per-stretch analytic minimum times
        expected = sum(min_time(L, veh.v_max, veh.a_max) for L in (4.0, 1.0, 12.0, 0.4))
        assert tc.duration == pytest.approx(expected, rel=1e-12)


def test_acceleration_is_bang_bang_and_consistent_with_v():
    tc = time_course(straight_path(10.0), VEH)
    traj = tc.trajectory()
    # explicit Euler in v is exact: v_{k+1} = v_k + a_k dt
    np.testing.assert_allclose(traj.v[1:], traj.v[:-1] + traj.a[:-1] * np.diff(traj.t), atol=1e-9)
    levels = np.unique(np.round(traj.a[:-1], 9))
    assert set(levels) <= {-VEH.a_max, 0.0, VEH.a_max}
    assert traj.a[-1] == 0.0 and traj.omega[-1] == 0.0


def test_positions_follow_the_path():
    path = shuttle_path([3.0, 2.0])
    tc = time_course(path, VEH)
    for traj in (tc.trajectory(), tc.resampled(60)):
        # every node lies on the x axis between the path's extremes, heading unchanged
        np.testing.assert_allclose(traj.y, 0.0, atol=1e-12)
        assert np.all(traj.x >= -1e-12) and np.all(traj.x <= 3.0 + 1e-12)
        # the travel s(t) agrees with the integral of |v|
        s = tc.travel(traj.t)
        x_expected = np.where(s <= 3.0, s, 3.0 - (s - 3.0))
        np.testing.assert_allclose(traj.x, x_expected, atol=1e-9)
    np.testing.assert_allclose(tc.trajectory().states[-1, :3], path.poses[-1], atol=1e-12)


def test_resampled_has_even_nodes_and_the_same_duration():
    tc = time_course(shuttle_path([5.0, 3.0]), VEH)
    r = tc.resampled(60)
    assert len(r) == 61
    np.testing.assert_allclose(np.diff(r.t), tc.duration / 60, rtol=1e-9)
    np.testing.assert_allclose(r.phi[:-1], 0.2)


def test_profile_inverse():
    p = SpeedProfile.build(7.0, 3.0, 4.0)
    tau = np.linspace(0, p.duration, 50)
    np.testing.assert_allclose(p.time_at(p.travel(tau)), tau, atol=1e-9)
    assert p.travel(p.duration) == pytest.approx(7.0)


def test_bad_input_raises():
    with pytest.raises(ValueError, match="distance"):
        min_time(-1.0, 3.0, 4.0)
    with pytest.raises(ValueError, match="CoarsePath"):
        TimeCourse("path", VEH)
    with pytest.raises(ValueError, match="n_intervals"):
        time_course(straight_path(2.0), VEH).resampled(0)


def steering_path(pieces, step=0.05, wheelbase=2.8):
    """A path of (travel m, steer rad, gear) pieces integrated exactly (arcs and straights)."""
    x = y = th = s_tot = 0.0
    poses, dirs, phis, ss = [(0.0, 0.0, 0.0)], [], [], [0.0]
    for length, phi, gear in pieces:
        n = max(1, math.ceil(length / step))
        ds = length / n
        kappa = math.tan(phi) / wheelbase
        for _ in range(n):
            if abs(kappa) < 1e-12:
                x += gear * ds * math.cos(th)
                y += gear * ds * math.sin(th)
            else:
                th1 = th + gear * ds * kappa
                x += (math.sin(th1) - math.sin(th)) / kappa
                y -= (math.cos(th1) - math.cos(th)) / kappa
                th = th1
            poses.append((x, y, th))
            dirs.append(gear)
            phis.append(phi)
            s_tot += ds
            ss.append(s_tot)
    dirs.append(dirs[-1])
    phis.append(phis[-1])
    m = len(poses)
    return CoarsePath(
        np.array(poses), np.array(dirs), np.array(phis), np.array(ss), np.ones(m, bool)
    )


WIGGLE = [(3.0, 0.5, 1), (2.0, 0.0, 1), (3.0, -0.7, 1), (2.5, 0.7, -1), (1.5, 0.0, -1)]


@pytest.mark.parametrize("veh", [VEH, VehicleParams.tpcap()])
def test_steer_rate_bound_holds_where_the_path_steer_jumps(veh):
    path = steering_path(WIGGLE)
    tc = TimeCourse(path, veh, phi_start=0.0, phi_end=0.0)
    for traj in (tc.trajectory(), tc.resampled(60)):
        assert np.all(np.abs(traj.omega) <= veh.omega_max + TOL)
        assert np.all(np.abs(traj.a) <= veh.a_max + TOL)
        assert np.all(np.abs(traj.v) <= veh.v_max + TOL)
        assert np.all(np.abs(traj.phi) <= veh.phi_max + TOL)
        assert traj.phi[0] == 0.0 and traj.phi[-1] == 0.0
        assert traj.v[0] == 0.0 and traj.v[-1] == 0.0
        # explicit Euler in v and phi holds node to node
        dt = np.diff(traj.t)
        np.testing.assert_allclose(traj.v[1:], traj.v[:-1] + traj.a[:-1] * dt, atol=1e-9)
        np.testing.assert_allclose(traj.phi[1:], traj.phi[:-1] + traj.omega[:-1] * dt, atol=1e-9)
    traj = tc.trajectory()
    np.testing.assert_allclose(
        tc.velocity(tc.time_at(path.s[list(path.gear_changes)])), 0.0, atol=1e-12
    )
    assert traj.gear_changes() == 1
    # the paper's profile (steer held per sample) needs an unbounded rate at the jumps, and is
    # faster: the bound costs time, never saves it
    paper = TimeCourse(path, veh, limit_steer_rate=False)
    assert np.max(np.abs(paper.trajectory().omega)) > 10 * veh.omega_max
    assert tc.duration > paper.duration


def test_steer_is_the_moving_average_of_the_held_steer():
    """Far from the ends the steer at travel s is the mean of the held steer over s +- ramp/2."""
    path = steering_path(WIGGLE)
    ramp = 1.2
    tc = TimeCourse(path, VEH, steer_ramp=ramp)
    s = np.linspace(1.0, path.s[-1] - 1.0, 37)
    fine = np.linspace(-0.5 * ramp, 0.5 * ramp, 24001)

    def held(q):
        return path.phi[np.clip(np.searchsorted(path.s, q, side="right") - 1, 0, len(path.s) - 2)]

    expected = [np.mean(held(si + fine)) for si in s]
    np.testing.assert_allclose(tc._phi_at(s), expected, atol=2e-4)


def test_grid_profile_under_a_constant_limit_is_the_analytic_minimum_time():
    for d, lim in ((10.0, 1.5), (0.8, 3.0), (25.0, 0.3)):
        nodes = np.linspace(0.0, d, 2001)
        prof = GridProfile.build(nodes, np.full(nodes.shape, lim), VEH.a_max)
        assert prof.duration == pytest.approx(min_time(d, lim, VEH.a_max), rel=2e-3)
        assert prof.duration >= min_time(d, lim, VEH.a_max) - 1e-12
        tau = np.linspace(0.0, prof.duration, 101)
        np.testing.assert_allclose(prof.time_at(prof.travel(tau)), tau, atol=1e-9)
        assert np.all(prof.speed(tau) <= lim + 1e-12)


def test_the_coarse_stage_result_keeps_every_bound_of_eq_2():
    from planners.cases import benchmark_dir, load_case
    from planners.pipeline import plan

    for veh in (VEH, VehicleParams.tpcap()):
        res = plan(load_case(benchmark_dir("tpcap") / "Case1.csv"), veh, stage="coarse")
        traj = res.trajectory
        assert res.status.value == "ok"
        for arr, bound in ((traj.v, veh.v_max), (traj.phi, veh.phi_max), (traj.a, veh.a_max)):
            assert np.max(np.abs(arr)) <= bound + TOL
        assert np.max(np.abs(traj.omega)) <= veh.omega_max + TOL
        assert traj.phi[0] == 0.0 and traj.phi[-1] == 0.0  # the case's rest configurations
