"""The optimisation stage: verified results only, statuses for every failure, recovery,
refinement, the TPCAP cost, and the end-to-end exact check on a benchmark case."""

import math

import numpy as np
import pytest

from planners.datatypes import Configuration, PlanStatus, Scenario, Trajectory
from planners.geometry import ObstacleMap, verify_trajectory
from planners.kinematics import bound_violation
from planners.optim import euler_defects
from planners.tunnel_stage import (
    OptimiserConfig,
    optimise,
    tpcap_cost,
    with_start_dwell,
)
from planners.vehicle import VehicleParams

VEH = VehicleParams()


def square(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def timed_path(poses, vehicle=VEH, v=1.5):
    """A rest-to-rest trapezoidal time course along sampled poses (a stand-in for Traj_P)."""
    poses = np.asarray(poses, float)
    seg = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    s = np.concatenate([[0], np.cumsum(seg)])
    length = s[-1]
    a = vehicle.a_max / 2
    ta = v / a
    tc = max(0.0, (length - v * ta) / v)
    tf = 2 * ta + tc
    t = np.linspace(0, tf, 200)
    sv = np.where(
        t < ta,
        0.5 * a * t**2,
        np.where(t < ta + tc, 0.5 * v * ta + v * (t - ta), length - 0.5 * a * (tf - t) ** 2),
    )
    vel = np.where(t < ta, a * t, np.where(t < ta + tc, v, a * (tf - t)))
    st = np.stack(
        [
            np.interp(sv, s, poses[:, 0]),
            np.interp(sv, s, poses[:, 1]),
            np.interp(sv, s, poses[:, 2]),
        ],
        axis=1,
    )
    states = np.c_[st, vel, np.zeros(len(t))]
    return Trajectory(t, states, np.zeros((len(t), 2)))


def corridor(width, length=16.0):
    """A straight corridor along x, ``width`` metres wide, start (0, 0, 0), goal (length, 0, 0)."""
    h = width / 2
    obstacles = (square(-6, h, length + 6, h + 2), square(-6, -h - 2, length + 6, -h))
    sc = Scenario(
        Configuration(0, 0, 0),
        Configuration(length, 0, 0),
        obstacles,
        (-8, -h - 3, length + 8, h + 3),
    )
    x = np.linspace(0, length, 50)
    guess = timed_path(np.c_[x, np.zeros(50), np.zeros(50)])
    return sc, guess


def corner_turn():
    """A 90-degree left turn around the corner of a block; the guess is a 5 m arc."""
    block = square(-10, 2.4, 6.9, 20)
    sc = Scenario(
        Configuration(0, 0, 0), Configuration(10, 11, math.pi / 2), (block,), (-12, -4, 16, 16)
    )
    pts = [(x, 0.0, 0.0) for x in np.linspace(0, 5, 20, endpoint=False)]
    for phi in np.linspace(0, math.pi / 2, 40, endpoint=False):
        pts.append((5 + 5 * math.sin(phi), 5 - 5 * math.cos(phi), phi))
    pts += [(10.0, y, math.pi / 2) for y in np.linspace(5, 11, 20)]
    return sc, timed_path(pts)


def assert_verified(out, sc, vehicle=VEH):
    """An OK outcome must pass the exact check, the dynamics, the bounds and eq. (3)."""
    assert out.status is PlanStatus.OK, out.message
    tr = out.trajectory
    rep = verify_trajectory(tr, ObstacleMap(sc), vehicle, max_step=0.02)
    assert rep.ok
    assert out.info["min_clearance"] == pytest.approx(rep.min_clearance, abs=1e-9)
    assert np.abs(euler_defects(tr, vehicle.wheelbase)).max() < 1e-5
    assert max(bound_violation(tr.states, tr.controls[:-1], vehicle).values()) < 1e-5
    np.testing.assert_allclose(tr.states[0], sc.start.state, atol=1e-6)
    end = tr.states[-1].copy()
    end[2] = (end[2] - sc.goal.theta + math.pi) % (2 * math.pi) - math.pi + sc.goal.theta
    np.testing.assert_allclose(end, sc.goal.state, atol=1e-6)


def test_paper_form_in_a_wide_corridor():
    sc, guess = corridor(6.0)
    out = optimise(sc, guess, None, VEH, None, OptimiserConfig.paper())
    assert_verified(out, sc)
    assert out.info["form"] == "discs" and out.info["n_discs"] == 2
    assert len(out.tunnels) == 2 and out.tunnels[0].n_boxes == 61
    assert out.failed_stage is None
    # faster than the guess, which cruises at 1.5 m/s
    assert out.tf < guess.duration
    for key in ("tunnel", "ocp", "verify", "optimise"):
        assert out.times[key] >= 0


def test_unfittable_slot_fails_the_paper_form_and_passes_with_the_footprint():
    # 2.5 m wide: the 1.94 m car fits, the two discs of radius 1.52 m do not
    sc, guess = corridor(2.5)
    paper = optimise(sc, guess, None, VEH, None, OptimiserConfig.paper())
    assert paper.status is PlanStatus.TUNNEL_FAILED
    assert paper.failed_stage == "tunnel" and paper.trajectory is None
    auto = optimise(sc, guess, None, VEH, None, OptimiserConfig())
    assert_verified(auto, sc)
    assert auto.info["form"] == "footprint"


def test_a_colliding_reference_gives_a_tunnel_failure():
    sc, guess = corridor(6.0)
    wall = Scenario(sc.start, sc.goal, (*sc.obstacles, square(7, -3, 8, 3)), sc.region)
    out = optimise(wall, guess, None, VEH, None, OptimiserConfig())
    assert out.status is PlanStatus.TUNNEL_FAILED and out.failed_stage == "tunnel"


def test_a_past_deadline_is_a_timeout():
    import time

    sc, guess = corridor(6.0)
    out = optimise(sc, guess, None, VEH, None, OptimiserConfig(), deadline=time.perf_counter() - 1)
    assert out.status is PlanStatus.TIMEOUT and out.trajectory is None


def test_a_solver_time_out_is_a_status():
    sc, guess = corridor(6.0)
    cfg = OptimiserConfig(fallback_solver=None, recovery=())
    cfg = cfg.with_(solver=cfg.solver.__class__(name="ipopt", time_limit=1e-4))
    out = optimise(sc, guess, None, VEH, None, cfg)
    assert out.status is PlanStatus.TIMEOUT and out.failed_stage == "ocp"


def test_unsafe_candidates_are_never_returned_and_recovery_fixes_them():
    """Few elements and footprint boxes that touch the block's corner at the nodes: between
    the nodes the car sweeps over the corner. That candidate must come back as unsafe; the
    local repair (midpoints of the colliding elements held in both their boxes) fixes it, and
    so does the recovery ladder (a margin, more elements, both ends of an element in one box)."""
    sc, guess = corner_turn()
    coarse = OptimiserConfig(
        form="footprint", n_fe=8, tunnel=OptimiserConfig().tunnel.__class__(n_boxes=9)
    )
    bare = optimise(
        sc, guess, None, VEH, None, coarse.with_(recovery=(), refine=False, repair_rounds=0)
    )
    assert bare.status is PlanStatus.UNSAFE_AFTER_VERIFY
    assert bare.trajectory is None and bare.failed_stage == "verify"
    assert "clearance" in bare.message
    repaired = optimise(sc, guess, None, VEH, None, coarse.with_(recovery=(), refine=False))
    assert_verified(repaired, sc)
    first = repaired.info["attempts"][0]
    assert first["n_solves"] >= 2 and first["repaired_elements"] >= 1
    laddered = optimise(sc, guess, None, VEH, None, coarse.with_(repair_rounds=0))
    assert_verified(laddered, sc)
    assert laddered.info["recoveries"] >= 1
    assert laddered.info["attempts"][0]["status"] == "unsafe_after_verify"


def test_prepared_solvers_cover_the_repair_sizes():
    """After prepare_solvers no solve of the stage (first attempt and local repair) builds."""
    from planners.tunnel_stage import prepare_solvers

    sc, guess = corner_turn()
    cfg = OptimiserConfig(
        form="footprint", n_fe=8, tunnel=OptimiserConfig().tunnel.__class__(n_boxes=9)
    ).with_(recovery=(), refine=False)
    assert prepare_solvers(cfg, max_denser=0) >= 0
    out = optimise(sc, guess, None, VEH, None, cfg)
    assert_verified(out, sc)
    assert out.info["attempts"][0]["repaired_elements"] >= 1
    assert out.times["solver_build"] == 0.0


def test_refinement_never_worsens_t_f():
    sc, guess = corner_turn()
    out = optimise(sc, guess, None, VEH, None, OptimiserConfig())
    assert_verified(out, sc)
    hist = out.info["tf_history"]
    assert hist[0] == pytest.approx(out.info["tf_before_refine"])
    assert np.all(np.diff(hist) <= 1e-12)
    assert out.tf == pytest.approx(hist[-1])
    plain = optimise(sc, guess, None, VEH, None, OptimiserConfig(refine=False))
    assert plain.tf == pytest.approx(out.info["tf_before_refine"], rel=1e-6)


def test_refinement_time_limit_and_the_per_solve_log():
    sc, guess = corner_turn()
    full = optimise(sc, guess, None, VEH, None, OptimiserConfig())
    info = full.info
    # one entry per solve, in call order; their sum is part of the stage's OCP time
    n = info["n_solves"]
    assert n == len(info["solve_times"]) == len(info["solve_iterations"]) == len(info["solve_n_fe"])
    assert n >= 1 + info["refine_iterations"]
    assert info["solve_times"][0] == pytest.approx(info["ocp_time_first"])
    assert sum(info["solve_times"]) <= full.times["ocp"] + 1e-9
    assert sum(info["solve_iterations"]) == info["iterations_total"]
    assert set(info["solve_n_fe"]) == {OptimiserConfig().n_fe}
    # no refinement solve starts once the refinement has used its time
    cut = optimise(sc, guess, None, VEH, None, OptimiserConfig(refine_time=1e-9))
    assert_verified(cut, sc)
    assert cut.info["refine_iterations"] == 0
    assert cut.tf == pytest.approx(cut.info["tf_before_refine"])
    assert cut.tf == pytest.approx(full.info["tf_before_refine"], rel=1e-6)


def test_the_stage_respects_its_deadline():
    import time

    sc, guess = corner_turn()
    cfg = OptimiserConfig()
    optimise(sc, guess, None, VEH, None, cfg)  # solvers built, not part of the timing
    # a budget that ends during the refinement: the best verified trajectory so far, on time
    for budget in (0.05, 0.3):
        t0 = time.perf_counter()
        out = optimise(sc, guess, None, VEH, None, cfg, deadline=t0 + budget)
        took = time.perf_counter() - t0
        # the overrun is at most the verification of the last started solve (fatrop cannot be
        # interrupted; a solve only starts when its worst case fits), well under a second
        assert took < budget + 0.5, took
        assert out.status in (PlanStatus.OK, PlanStatus.TIMEOUT)
        if out.success:
            assert_verified(out, sc)


def test_tpcap_cost_matches_hand_computation():
    n = 10
    t = np.linspace(0, 5, n + 1)
    states = np.zeros((n + 1, 5))
    states[:, 3] = 2.0  # v
    states[:, 4] = 0.1  # phi
    controls = np.zeros((n + 1, 2))
    controls[:, 0] = 0.5  # a
    controls[:, 1] = 0.2  # omega
    tr = Trajectory(t, states, controls)
    expected = 100 * 5 + 10 * (0.5**2 + (2.0 * 0.2) ** 2) * 5 + 10 * 0.1**2 * 5
    assert tpcap_cost(tr) == pytest.approx(expected)
    states[6:, 3] = -2.0  # one gear change
    assert tpcap_cost(Trajectory(t, states, controls)) == pytest.approx(expected + 5)


def test_start_dwell_delays_by_one_element():
    _, guess = corridor(6.0)
    d = with_start_dwell(guess, 60)
    step = d.duration / 60
    assert step == pytest.approx(guess.duration / 59)
    np.testing.assert_allclose(d.sample([0.0, step])[0][:, :3], guess.states[[0, 0], :3])
    np.testing.assert_allclose(d.sample([step + 1.0])[0], guess.sample([1.0])[0])


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"form": "circles"}, "form"),
        ({"n_fe": 1}, "n_fe"),
        ({"recovery": ("pray",)}, "recovery"),
        ({"verify_step": 0.0}, "verify_step"),
        ({"fallback_solver": "snopt"}, "fallback_solver"),
        ({"refine_iters": -1}, "refine_iters"),
        ({"refine_modes": ("teleport",)}, "refine_modes"),
        ({"time_budget": 0.0}, "time_budget"),
        ({"refine_time": 0.0}, "refine_time"),
        ({"refine_mu_init": -1e-3}, "refine_mu_init"),
    ],
)
def test_config_rejects_bad_values(kwargs, field):
    with pytest.raises(ValueError, match=field):
        OptimiserConfig(**kwargs)


def test_steering_waits_at_rest_take_dphi_over_omega_max():
    from planners.tunnel_stage import with_steering_dwells

    n = 50
    t = np.linspace(0, 5, n)
    st = np.zeros((n, 5))
    st[:, 0] = np.linspace(0, 5, n)
    st[1:-1, 3] = 1.0
    st[:, 4] = 0.4  # the path's steering; the car starts and must end with phi = 0
    tr = Trajectory(t, st, np.zeros((n, 2)))
    w = with_steering_dwells(tr, 0.0, 0.0, VEH)
    wait = 0.4 / VEH.omega_max
    assert w.duration == pytest.approx(tr.duration + 2 * wait)
    # the first wait: pose held, at rest, phi ramped from 0 to the path's 0.4
    first = w.sample([0.0, wait])[0]
    np.testing.assert_allclose(first[:, :4], [[0, 0, 0, 0]] * 2, atol=1e-12)
    np.testing.assert_allclose(first[:, 4], [0.0, 0.4])
    assert w.phi[-1] == pytest.approx(0.0) and w.v[-1] == 0.0
    # nothing to wait for: unchanged
    same = with_steering_dwells(tr, 0.4, 0.4, VEH)
    assert same is tr


def test_steering_aware_retime_respects_every_bound_and_is_bang_bang_on_a_line():
    from planners.tunnel_stage import steering_aware_retime

    d = 20.0
    n = 401
    st = np.zeros((n, 5))
    st[:, 0] = np.linspace(0, d, n)
    st[1:-1, 3] = 1.0
    tr = Trajectory(np.linspace(0, 20, n), st, np.zeros((n, 2)))
    r = steering_aware_retime(tr, VEH)
    exact = d / VEH.v_max + VEH.v_max / VEH.a_max
    assert r.duration == pytest.approx(exact, rel=2e-3)
    np.testing.assert_allclose(r.poses, tr.poses)  # same path samples
    # a slalom with steering changes and a gear change: bounds (2) hold, rest at the cusp
    x = np.concatenate([np.linspace(0, 10, 101), np.linspace(10, 4, 61)[1:]])
    st = np.zeros((len(x), 5))
    st[:, 0] = x
    st[:, 4] = 0.6 * np.sin(x)
    st[1:100, 3] = 1.0
    st[101:-1, 3] = -1.0
    tr = Trajectory(np.linspace(0, 20, len(x)), st, np.zeros((len(x), 2)))
    r = steering_aware_retime(tr, VEH)
    v = bound_violation(r.states, r.controls[:-1], VEH)
    assert max(v.values()) < 1e-9
    assert np.abs(np.diff(r.phi) / np.diff(r.t)).max() <= VEH.omega_max + 1e-9
    assert r.v[0] == 0 and r.v[-1] == 0 and r.v[100] == 0
    assert np.all(r.v[1:100] > 0) and np.all(r.v[101:-1] < 0)


def test_steering_aware_retime_takes_a_dwell_as_rest_not_as_hours():
    """An OCP dwell steers over ~0 m (7e-8 m): its speed limit ds / t_steer is ~3e-7 m/s, and
    the next interval (to a cusp) took 2 ds / vsum = 9 hours (parallel seed 7200491 of the
    expert's demos; fatrop then stalled on that guess). It starts from rest instead."""
    from planners.tunnel_stage import steering_aware_retime

    st = np.zeros((5, 5))
    st[:, 0] = [0.0, 7e-8, 7e-8 + 0.0047, 7e-8 + 0.004, 7e-8 - 0.002]
    st[:, 3] = [0.0, 0.0, 0.005, -0.01, 0.0]
    st[:, 4] = [0.1, 0.0, 0.0, 0.0, 0.0]
    tr = Trajectory(np.linspace(0, 4, 5), st, np.zeros((5, 2)))
    r = steering_aware_retime(tr, VEH)
    assert r.duration < 5.0, np.diff(r.t)
    assert np.abs(np.diff(r.phi) / np.diff(r.t)).max() <= VEH.omega_max + 1e-9


# ------------------------------------------------------------------------- end to end
def _plan_full(case_path, vehicle=VEH):
    from planners.cases import load_case
    from planners.pipeline import plan

    scenario = load_case(case_path)
    return scenario, plan(scenario, vehicle, stage="full")


def test_a_tpcap_case_end_to_end_passes_the_exact_check(tpcap_files):
    """Hybrid A* -> time course -> tunnels -> OCP -> verify, through planners.pipeline.plan,
    checked again here in the file's own frame."""
    case = next(f for f in tpcap_files if f.stem == "Case11")
    scenario, res = _plan_full(case)
    assert res.status is PlanStatus.OK, res.message
    tr = res.trajectory
    rep = verify_trajectory(tr, ObstacleMap(scenario), VEH, max_step=0.02)
    assert rep.ok and rep.min_clearance > 0
    np.testing.assert_allclose(tr.states[0, :3], scenario.start.pose, atol=1e-6)
    end = tr.states[-1, :3].copy()
    end[2] = (
        (end[2] - scenario.goal.theta + math.pi) % (2 * math.pi) - math.pi + scenario.goal.theta
    )
    np.testing.assert_allclose(end, scenario.goal.pose, atol=1e-6)
    assert res.tf < res.coarse.duration + 5.0
    assert res.info["tpcap_cost"] > 100 * res.tf
    assert res.times["ocp"] > 0 and res.times["tunnel"] > 0
    assert len(res.tunnels) >= 2


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["paper", "tpcap"])
def test_every_tpcap_case_that_has_a_coarse_path_is_planned_and_verified(tpcap_files, preset):
    from planners.cases import load_case
    from planners.pipeline import plan
    from planners.vehicle import preset as vehicle_preset

    vehicle = vehicle_preset(preset)
    for f in tpcap_files:
        scenario = load_case(f)
        res = plan(scenario, vehicle, stage="full")
        if res.failed_stage == "coarse":
            continue
        if res.status is PlanStatus.OK:
            assert verify_trajectory(res.trajectory, ObstacleMap(scenario), vehicle).ok, f.stem
        else:
            assert res.trajectory is None, f.stem


def test_denser_attempts_get_more_iterations():
    from planners.tunnel_stage import attempt_max_iter, attempt_settings

    assert attempt_max_iter(100, 60, 60) == 100
    assert attempt_max_iter(100, 30, 60) == 100  # never below the configured limit
    assert attempt_max_iter(100, 240, 60) == 200  # sqrt(4) = 2
    assert attempt_max_iter(100, 120, 60) == math.ceil(100 * math.sqrt(2))
    cfg = OptimiserConfig()
    assert attempt_settings(cfg, cfg.n_fe) is cfg.solver
    dense = attempt_settings(cfg, 4 * cfg.n_fe, "ipopt")
    assert (dense.name, dense.max_iter) == ("ipopt", 2 * cfg.solver.max_iter)
    assert dense.tol == cfg.solver.tol
