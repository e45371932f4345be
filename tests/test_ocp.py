"""The OCP (5) with within-box constraints: a known optimum, both solvers, and that every
returned trajectory satisfies the Euler dynamics (1), the bounds (2), the boundary conditions
(3) and the box constraints (7) — plus solver trouble coming back as a status."""

import math

import numpy as np
import pytest

from planners.datatypes import Configuration, PlanStatus, Trajectory, Tunnel
from planners.geometry import rect_corners
from planners.kinematics import bound_violation
from planners.optim import (
    BoxConstraints,
    OcpWeights,
    SolverSettings,
    box_constraints,
    box_index,
    euler_defects,
    solve_tunnel_ocp,
    tunnel_problem,
)
from planners.vehicle import VehicleParams

VEH = VehicleParams()


def line_guess(d, tf, n=101, y=0.0):
    t = np.linspace(0, tf, n)
    s = np.zeros((n, 5))
    s[:, 0] = d * t / tf
    s[:, 1] = y
    s[:, 3] = d / tf
    return Trajectory(t, s, np.zeros((n, 2)))


def corridor_tunnels(vehicle, n_boxes=61, ext=(-10.0, 40.0, -3.0, 3.0), n_discs=2):
    frames = np.zeros((n_boxes, 3))
    verts = rect_corners(frames, np.array(ext))
    offs = vehicle.disc_offsets(n_discs)
    return [Tunnel(verts, label=f"disc {j}", offset=(offs[j], 0.0)) for j in range(n_discs)]


def check_solution(sol, start, goal, bc, vehicle, tol=1e-5):
    """Every property a returned trajectory must have, against the equations."""
    tr = sol.trajectory
    assert tr is not None
    n = bc.n_nodes - 1
    assert len(tr) == n + 1
    np.testing.assert_allclose(np.diff(tr.t), tr.duration / n, rtol=1e-9)
    # (1): explicit Euler defects
    assert np.abs(euler_defects(tr, vehicle.wheelbase)).max() < tol
    # (2): bounds
    assert max(bound_violation(tr.states, tr.controls[:-1], vehicle).values()) < tol
    # (3): all seven profiles at both ends
    np.testing.assert_allclose(tr.states[0], start.state, atol=tol)
    np.testing.assert_allclose(tr.controls[0], start.control, atol=tol)
    th_end = tr.states[-1].copy()
    th_end[2] = (th_end[2] - goal.theta + math.pi) % (2 * math.pi) - math.pi + goal.theta
    np.testing.assert_allclose(th_end, goal.state, atol=tol)
    np.testing.assert_allclose(tr.controls[-1], goal.control, atol=tol)
    # (7): every active box constraint at every node
    assert bc.violation(tr.states).max() < tol


@pytest.mark.parametrize("solver", ["fatrop", "ipopt"])
def test_straight_rest_to_rest_run_has_the_bang_bang_time(solver):
    """w1 = w2 = 0: t_f = d / v_max + v_max / a_max, up to the discretisation error."""
    d = 24.0
    start, goal = Configuration(0, 0, 0), Configuration(d, 0, 0)
    exact = d / VEH.v_max + VEH.v_max / VEH.a_max
    errors = []
    for n in (40, 80):
        bc = box_constraints(corridor_tunnels(VEH, n + 1), n)
        sol = solve_tunnel_ocp(
            line_guess(d, 12.0), start, goal, bc, VEH, OcpWeights(0, 0), SolverSettings(name=solver)
        )
        assert sol.status is PlanStatus.OK, sol.message
        check_solution(sol, start, goal, bc, VEH)
        dt = sol.tf / n
        # explicit Euler, a(0) = 0 over the first element and v_max reached in between
        assert abs(sol.tf - exact) < 3 * dt
        assert np.max(np.abs(sol.trajectory.v)) == pytest.approx(VEH.v_max, abs=1e-4)
        errors.append(abs(sol.tf - exact))
    assert errors[1] < errors[0]  # converges as the grid is refined


def test_weights_trade_time_for_effort():
    d = 15.0
    start, goal = Configuration(0, 0, 0), Configuration(d, 0, 0)
    bc = box_constraints(corridor_tunnels(VEH), 60)
    fast = solve_tunnel_ocp(line_guess(d, 10.0), start, goal, bc, VEH, OcpWeights(0, 0))
    soft = solve_tunnel_ocp(line_guess(d, 10.0), start, goal, bc, VEH, OcpWeights(1.0, 0.0))
    assert fast.success and soft.success
    assert soft.tf > fast.tf
    effort = lambda s: float(np.sum(s.trajectory.a[:-1] ** 2) * s.tf / 60)  # noqa: E731
    assert effort(soft) < effort(fast)


def lane_change_case():
    """A lane change of 3.5 m through two overlapping corridor boxes."""
    start = Configuration(0, 0, 0)
    goal = Configuration(20, 3.5, 0)
    n_b = 61
    frames = np.zeros((n_b, 3))
    ext = np.tile([-3.0, 27.0, -2.0, 2.0], (n_b, 1))
    k = np.arange(n_b)
    ext[k > 30, 2] = 1.5  # the second half of the tunnel lies in the left lane
    ext[k > 30, 3] = 5.5
    tun = [
        Tunnel(rect_corners(frames, ext), label=f"disc {j}", offset=(o, 0.0))
        for j, o in enumerate(VEH.disc_offsets(2))
    ]
    t = np.linspace(0, 12, 121)
    s = np.zeros((121, 5))
    s[:, 0] = 20 * t / 12
    s[:, 1] = 3.5 * (t > 6)
    s[:, 3] = 20 / 12
    return start, goal, tun, Trajectory(t, s, np.zeros((121, 2)))


def test_both_solvers_agree_on_a_lane_change():
    start, goal, tun, guess = lane_change_case()
    bc = box_constraints(tun, 60)
    sols = {
        name: solve_tunnel_ocp(guess, start, goal, bc, VEH, settings=SolverSettings(name=name))
        for name in ("fatrop", "ipopt")
    }
    for sol in sols.values():
        assert sol.status is PlanStatus.OK, sol.message
        check_solution(sol, start, goal, bc, VEH)
    a, b = sols["fatrop"], sols["ipopt"]
    assert a.tf == pytest.approx(b.tf, rel=1e-4)
    assert a.objective == pytest.approx(b.objective, rel=1e-4)
    np.testing.assert_allclose(a.trajectory.states, b.trajectory.states, atol=2e-3)


def test_consecutive_nodes_in_one_box_are_enforced():
    start, goal, tun, guess = lane_change_case()
    bc = box_constraints(tun, 60, consecutive=True)
    # the node after each box change is held in the previous box too
    assert bc.n_slots == 4
    sol = solve_tunnel_ocp(guess, start, goal, bc, VEH)
    assert sol.success
    check_solution(sol, start, goal, bc, VEH)


def test_box_index_maps_nodes_to_boxes():
    np.testing.assert_array_equal(box_index(60, 60), np.arange(61))
    np.testing.assert_array_equal(box_index(4, 2), [0, 0, 1, 1, 2])
    idx = box_index(60, 200)
    assert idx[0] == 0 and idx[-1] == 200 and np.all(np.diff(idx) >= 0)
    with pytest.raises(ValueError):
        box_index(0, 5)


def test_the_solver_is_built_once_and_reused():
    settings = SolverSettings(name="fatrop")
    p1, _ = tunnel_problem(60, 2, settings)
    p2, t2 = tunnel_problem(60, 2, settings.__class__(name="fatrop", time_limit=0.5))
    assert p1 is p2 and t2 == 0.0


def test_a_time_out_is_a_status_not_an_exception():
    start, goal, tun, guess = lane_change_case()
    bc = box_constraints(tun, 60)
    sol = solve_tunnel_ocp(
        guess, start, goal, bc, VEH, settings=SolverSettings(name="ipopt"), time_limit=1e-4
    )
    assert sol.status is PlanStatus.TIMEOUT
    few = solve_tunnel_ocp(
        guess, start, goal, bc, VEH, settings=SolverSettings(name="fatrop", max_iter=2)
    )
    assert few.status is PlanStatus.OCP_FAILED


@pytest.mark.parametrize("solver", ["fatrop", "ipopt"])
def test_an_unreachable_goal_fails_as_a_status(solver):
    """The goal lies outside the last boxes: the problem is infeasible."""
    start = Configuration(0, 0, 0)
    goal = Configuration(20, 12.0, 0)  # 12 m to the side of a 6 m wide corridor
    bc = box_constraints(corridor_tunnels(VEH), 60, free_ends=False)
    sol = solve_tunnel_ocp(
        line_guess(20, 10), start, goal, bc, VEH, settings=SolverSettings(name=solver, max_iter=150)
    )
    assert sol.status in (PlanStatus.OCP_FAILED, PlanStatus.TIMEOUT)
    assert not sol.success


def test_box_constraints_validate_their_shapes():
    with pytest.raises(ValueError, match="A"):
        BoxConstraints(
            np.zeros((3, 1, 2)), np.zeros((3, 2, 4, 2)), np.zeros((3, 1, 4)), np.ones((3, 1))
        )
    with pytest.raises(ValueError, match="b"):
        BoxConstraints(
            np.zeros((3, 1, 2)), np.zeros((3, 1, 4, 2)), np.full((3, 1, 4), np.nan), np.ones((3, 1))
        )


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"name": "snopt"}, "name"),
        ({"max_iter": 0}, "max_iter"),
        ({"time_limit": -1.0}, "time_limit"),
    ],
)
def test_solver_settings_reject_bad_values(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SolverSettings(**kwargs)


def test_weights_reject_negative():
    with pytest.raises(ValueError, match="w1"):
        OcpWeights(w1=-1.0)


# --------------------------------------------------------------------- full OCP baseline
def test_convex_pieces_tile_a_non_convex_polygon():
    import shapely

    from planners.optim.full_ocp import convex_pieces, halfplanes_of

    ell = np.array([[0, 0], [4, 0], [4, 1], [1, 1], [1, 3], [0, 3]], dtype=float)
    pieces = convex_pieces(ell)
    assert len(pieces) >= 2
    union = shapely.union_all([shapely.Polygon(p) for p in pieces])
    assert union.symmetric_difference(shapely.Polygon(ell)).area < 1e-9
    assert sum(shapely.Polygon(p).area for p in pieces) == pytest.approx(shapely.Polygon(ell).area)
    for p in pieces:
        poly = shapely.Polygon(p)
        assert poly.convex_hull.area == pytest.approx(poly.area)
        A, b = halfplanes_of(p)
        # every vertex satisfies A y <= b, the centroid strictly
        assert np.all(p @ A.T <= b + 1e-9)
        c = np.array(poly.centroid.coords[0])
        assert np.all(A @ c < b)
        np.testing.assert_allclose(np.linalg.norm(A, axis=1), 1.0)
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    assert len(convex_pieces(square)) == 1


def test_full_ocp_matches_the_tunnel_ocp_when_nothing_is_close():
    """Far-away obstacles: neither form's constraints bind, both OCPs have the same optimum."""
    from planners.datatypes import Scenario
    from planners.optim.full_ocp import solve_full_ocp

    d = 15.0
    start, goal = Configuration(0, 0, 0), Configuration(d, 0, 0)
    far = (np.array([[0, 20], [15, 20], [15, 22], [0, 22]], float),)
    sc = Scenario(start, goal, far, (-15.0, -15.0, 35.0, 30.0))
    guess = line_guess(d, 10.0)
    full = solve_full_ocp(sc, guess, VEH, n_fe=60)
    bc = box_constraints(corridor_tunnels(VEH, ext=(-12.0, 30.0, -8.0, 8.0)), 60)
    tun = solve_tunnel_ocp(guess, start, goal, bc, VEH)
    assert full.status is PlanStatus.OK and tun.status is PlanStatus.OK
    assert full.tf == pytest.approx(tun.tf, rel=1e-4)
    assert full.build_time > 0 and full.extra["n_pieces"] == 1


def test_full_ocp_keeps_every_node_clear_of_every_obstacle():
    from planners.datatypes import Scenario
    from planners.geometry import ObstacleMap
    from planners.optim.full_ocp import solve_full_ocp

    # a block in the middle of a straight run: the guess goes around it on the left
    block = np.array([[6, -1.5], [9, -1.5], [9, 0.8], [6, 0.8]], float)
    start, goal = Configuration(0, 0, 0), Configuration(16, 0, 0)
    sc = Scenario(start, goal, (block,), (-6.0, -8.0, 24.0, 8.0))
    t = np.linspace(0, 10, 101)
    s = np.zeros((101, 5))
    s[:, 0] = 16 * t / 10
    s[:, 1] = 2.6 * np.sin(np.pi * t / 10) ** 2
    s[:, 2] = np.arctan2(np.gradient(s[:, 1]), np.gradient(s[:, 0]))
    s[[0, -1], 2] = 0.0
    s[:, 3] = 1.6
    s[[0, -1], 3] = 0.0
    guess = Trajectory(t, s, np.zeros((101, 2)))
    omap = ObstacleMap(sc)
    assert not omap.collides(guess.poses, VEH).any()
    full = solve_full_ocp(sc, guess, VEH, n_fe=40)
    assert full.status is PlanStatus.OK, full.message
    tr = full.trajectory
    assert np.abs(euler_defects(tr, VEH.wheelbase)).max() < 1e-5
    assert max(bound_violation(tr.states, tr.controls[:-1], VEH).values()) < 1e-5
    # OBCA with d_min = 0 at the nodes: clearance >= 0 up to the solver tolerance
    assert omap.clearance(tr.poses, VEH).min() >= 0.0
    assert not omap.collides(tr.poses[1:-1], VEH, margin=-1e-4).any()


def test_errors_inside_casadi_and_non_finite_results_become_statuses(monkeypatch):
    """A solver that raises, or returns NaN, gives OCP_FAILED, not an exception."""

    start, goal, tun, guess = lane_change_case()
    bc = box_constraints(tun, 60)
    settings = SolverSettings(name="fatrop")
    prob, _ = tunnel_problem(60, bc.n_slots, settings)
    real = prob.solver

    class Raising:
        def __call__(self, **kw):
            raise RuntimeError("Error in Function::call for 'ocp' [FatropInterface]: NaN detected")

        def stats(self):
            return {}

    class NaNs:
        def __call__(self, **kw):
            out = real(**kw)
            out["x"] = out["x"] * np.nan
            return out

        def stats(self):
            return real.stats()

    for fake, text in ((Raising(), "RuntimeError"), (NaNs(), "non-finite")):
        monkeypatch.setattr(prob, "solver", fake)
        sol = solve_tunnel_ocp(guess, start, goal, bc, VEH, settings=settings)
        assert sol.status is PlanStatus.OCP_FAILED and text in sol.message
        assert sol.trajectory is None
    monkeypatch.setattr(prob, "solver", real)
    assert solve_tunnel_ocp(guess, start, goal, bc, VEH, settings=settings).success
