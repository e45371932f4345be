"""Hybrid A* on simple layouts, failure statuses, the distance field bounds, configuration."""

import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planners.cases import benchmark_dir, load_case
from planners.coarse import (
    CoarsePath,
    DistanceField,
    HybridAStar,
    HybridAStarConfig,
    SearchDirection,
    hybrid_astar,
)
from planners.coarse.time_course import time_course
from planners.datatypes import Configuration, PlanStatus, Scenario
from planners.geometry import ObstacleMap, verify_trajectory
from planners.vehicle import VehicleParams

VEH = VehicleParams()


def box(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def scenario(start, goal, obstacles, region=(-15, -15, 25, 20)):
    return Scenario(Configuration(*start), Configuration(*goal), tuple(obstacles), region)


def check_path(path: CoarsePath, scen: Scenario, margin_ok=True):
    """Endpoints exact, samples dense, motion consistent with the gears, collision free."""
    s, g = scen.start.pose, scen.goal.pose
    assert np.allclose(path.poses[0], s, atol=1e-12)
    assert np.hypot(*(path.poses[-1, :2] - g[:2])) < 1e-9
    assert abs((path.poses[-1, 2] - g[2] + math.pi) % (2 * math.pi) - math.pi) < 1e-9
    step = np.hypot(*np.diff(path.poses[:, :2], axis=0).T)
    assert np.all(step <= 0.1 + 1e-9)
    # the car moves along its heading in the recorded gear: d . (cos, sin) has the gear's sign
    d = np.diff(path.poses[:, :2], axis=0)
    along = d[:, 0] * np.cos(path.poses[:-1, 2]) + d[:, 1] * np.sin(path.poses[:-1, 2])
    moving = step > 1e-9
    assert np.all(np.sign(along[moving]) == path.directions[:-1][moving])
    # heading changes at most at the steer's curvature
    dth = np.abs(np.diff(path.poses[:, 2]))
    assert np.all(dth <= step * VEH.max_curvature * 1.001 + 1e-9)  # chord <= arc
    assert np.all(np.abs(path.phi) <= VEH.phi_max + 1e-12)
    # the exact check of the time-parametrised path
    traj = time_course(path, VEH).trajectory()
    rep = verify_trajectory(traj, ObstacleMap(scen), VEH)
    assert rep.ok, rep
    return rep


def test_open_field():
    scen = scenario((0, 0, 0), (12, 6, math.pi / 2), [])
    res = hybrid_astar(scen, VEH)
    assert res.success, res.message
    check_path(res.path, scen)
    assert res.path.discs_fit.all()  # nothing near: the two-disc cover fits everywhere
    # in open space the path is about as long as the Reeds-Shepp optimum
    from planners.coarse.reeds_shepp import rs_length

    assert (
        res.path.length
        <= 1.5 * float(rs_length(scen.start.pose, scen.goal.pose, VEH.min_turn_radius)) + 1.0
    )


def test_wall_to_go_around():
    # a wall across the straight line from start to goal, open at its upper end
    wall = box(5, -12, 6, 4)
    scen = scenario((0, 0, 0), (12, 0, 0), [wall])
    res = hybrid_astar(scen, VEH)
    assert res.success, res.message
    check_path(res.path, scen)
    # it had to pass above the wall's end (y > 4 + half a car width) while crossing x = 5.5
    cross = np.argmin(np.abs(res.path.poses[:, 0] - 5.5))
    assert res.path.poses[cross, 1] > 4.0 + VEH.width / 2
    # triangle inequality through the crossing point above the wall's end
    assert res.path.length >= 2 * math.hypot(5.5, 4.0 + VEH.width / 2) - 1e-6


def test_parallel_slot():
    # a kerb and two parked cars leave a slot 1.6 m longer than the car
    length = VEH.length
    kerb = box(-20, -3.0, 30, -2.0)
    rear = box(-6.0, -1.95, -0.929 - 0.8, 0.0)
    front = box(VEH.wheelbase + VEH.front_hang + 0.8, -1.95, 9.0, 0.0)
    goal = (0.0, -0.85, 0.0)
    scen = scenario((7.0, 2.5, 0.0), goal, [kerb, rear, front], region=(-20, -3, 30, 12))
    assert length < 5  # sanity of the layout
    res = hybrid_astar(scen, VEH)
    assert res.success, res.message
    rep = check_path(res.path, scen)
    assert rep.min_clearance > 0
    assert res.path.n_gear_changes >= 1  # a parallel slot is entered in reverse
    assert not res.path.discs_fit.all()  # the disc cover cannot fit in the slot


def test_tpcap_case_reaches_the_tight_slot(tpcap_files):
    scen = load_case(benchmark_dir("tpcap") / "Case5.csv").to_local()
    res = hybrid_astar(scen, VEH)
    assert res.success, res.message
    check_path(res.path, scen)
    # the goal of Case5 is one of those where no two-disc cover fits
    assert not res.path.discs_fit[-1]


def test_start_or_goal_in_collision_reported_at_once():
    blk = box(-1, -1, 1, 1)
    t = time.perf_counter()
    res = hybrid_astar(scenario((0, 0, 0), (10, 0, 0), [blk]), VEH)
    assert res.status is PlanStatus.START_IN_COLLISION and res.expansions == 0
    res = hybrid_astar(scenario((-8, 0, 0), (0, 0, 0), [blk]), VEH)
    assert res.status is PlanStatus.GOAL_IN_COLLISION and res.expansions == 0
    # outside the region counts as a collision too
    res = hybrid_astar(scenario((-8, 0, 0), (24.5, 0, 0), []), VEH)
    assert res.status is PlanStatus.GOAL_IN_COLLISION
    assert time.perf_counter() - t < 2.0


def test_walled_in_goal_is_no_coarse_path_within_budget():
    walls = [box(6, -4, 16, -3), box(6, 3, 16, 4), box(6, -4, 7, 4), box(15, -4, 16, 4)]
    scen = scenario((-5, 0, 0), (9.5, 0, 0), walls)
    cfg = HybridAStarConfig(time_budget=2.0)
    t = time.perf_counter()
    res = hybrid_astar(scen, VEH, cfg)
    assert res.status is PlanStatus.NO_COARSE_PATH
    assert time.perf_counter() - t < cfg.time_budget + 1.0


def test_budget_and_expansion_limits_stop_the_search():
    # a wall across the way: no Reeds-Shepp shot succeeds from the start
    scen = scenario((0, 0, 0), (12, 0, 0), [box(5, -12, 6, 4)])
    ha = HybridAStar(scen, VEH)
    t = time.perf_counter()
    res = ha.search(deadline=time.perf_counter() - 1.0)  # already past: stops at once
    assert res.status is PlanStatus.TIMEOUT and res.path is None
    assert time.perf_counter() - t < 1.0
    cfg = HybridAStarConfig(max_expansions=3, direction=SearchDirection.FROM_START)
    res = hybrid_astar(scen, VEH, cfg)
    assert res.status is PlanStatus.NO_COARSE_PATH
    assert res.info["reason"] == "expansion_limit"
    assert res.expansions <= 4
    # and with room to search the same task succeeds
    assert hybrid_astar(scen, VEH, cfg.with_(max_expansions=100_000)).success


def test_search_is_deterministic_and_directions_work():
    scen = scenario((0, 0, 0), (6, 4, math.pi), [box(2, 8, 4, 9)])
    a = hybrid_astar(scen, VEH)
    b = hybrid_astar(scen, VEH)
    np.testing.assert_array_equal(a.path.poses, b.path.poses)
    for d in SearchDirection:
        r = hybrid_astar(scen, VEH, HybridAStarConfig(direction=d))
        assert r.success
        check_path(r.path, scen)


def test_planner_object_is_reusable():
    scen = scenario((0, 0, 0), (10, 3, 0), [box(4, -3, 5, 0)])
    ha = HybridAStar(scen, VEH)
    r1 = ha.search()
    r2 = ha.search(start=np.array([0.0, 6.0, 0.0]))
    assert r1.success and r2.success
    assert np.allclose(r2.path.poses[0], [0, 6, 0])
    assert len(ha.last_tree) > 0


field_pts = st.tuples(st.floats(-14.9, 24.9), st.floats(-14.9, 19.9))


@settings(max_examples=30, deadline=None)
@given(st.lists(field_pts, min_size=20, max_size=60))
def test_distance_field_bounds_hold(pts):
    obs = [
        box(2, 2, 6, 3),
        np.array([[-5, -5], [0, -8], [3, -2], [-1, -4]], float),  # non-convex
        np.array([[10, 10], [10.05, 10], [14, 15], [13.95, 15]], float),  # thin
    ]
    scen = scenario((0, 0, 0), (1, 0, 0), obs)
    f = DistanceField(scen, 0.1)
    om = ObstacleMap(scen)
    p = np.array(pts)
    exact = np.maximum(om.point_distance(p), 0.0)
    lo, hi = f.bounds(p)
    assert np.all(lo <= exact + 1e-9)
    assert np.all(np.minimum(exact, 50) <= hi + 1e-9)


def test_coarse_path_validation_and_gear_changes():
    poses = np.array([[0, 0, 0], [1, 0, 0], [0.5, 0, 0], [2, 0, 0]], float)
    p = CoarsePath(poses, [1, -1, 1, 1], [0, 0, 0, 0], [0, 1, 1.5, 3], [True] * 4)
    assert p.gear_changes == (1, 2)
    assert p.segments() == [(0, 1, 1), (1, 2, -1), (2, 3, 1)]
    assert p.shifted(1, 2).poses[0].tolist() == [1, 2, 0]
    with pytest.raises(ValueError, match="directions"):
        CoarsePath(poses, [1, 0, 1, 1], [0] * 4, [0, 1, 2, 3], [True] * 4)
    with pytest.raises(ValueError, match="non-decreasing"):
        CoarsePath(poses, [1] * 4, [0] * 4, [0, 2, 1, 3], [True] * 4)


@pytest.mark.parametrize(
    "field,value",
    [
        ("xy_resolution", 0.0),
        ("heading_bins", 2),
        ("n_steer", 4),
        ("margin", -0.1),
        ("time_budget", float("nan")),
        ("reverse_cost", 0.5),
        ("step", 0.1),
        ("direction", "auto"),
        ("shortcut_evaluations", -1),
        ("shortcut_window", 1),
        ("min_stretch", -0.1),
        ("smooth_steering", 1),
        ("shortcut_reach", 0.0),
    ],
)
def test_config_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        HybridAStarConfig(**{field: value})


def test_boxed_in_goal_escapes_with_fine_cells():
    # TPCAP Case7: 0.17 m beside the car, 0.3 m ahead and 0.2 m behind the goal. At the normal
    # resolution the search from the goal is boxed in; the fine-cell rerun wriggles out.
    scen = load_case(benchmark_dir("tpcap") / "Case7.csv").to_local()
    res = hybrid_astar(scen, VEH, HybridAStarConfig(time_budget=20.0))
    assert res.success, res.message
    rep = check_path(res.path, scen)
    assert rep.min_clearance > 0
    # the slot is only 0.5 m longer than the car and flush with it on the lane side: it
    # takes many shuffles (a breadth-first search over constant-steer moves driven to contact
    # needs 22 moves at a 0.02 m margin), but not the 41 of the first version of this search
    assert 5 < res.path.n_gear_changes <= 25
    # the merging sweeps took gear changes out of the raw search path
    assert res.info["gear_changes_before_shortcut"] > res.path.n_gear_changes
    # without the rerun the same search gives up
    res = hybrid_astar(
        scen, VEH, HybridAStarConfig(escape_clearance=0.0, direction=SearchDirection.FROM_GOAL)
    )
    assert res.status is PlanStatus.NO_COARSE_PATH


@pytest.mark.slow
@pytest.mark.parametrize("bench", ["tpcap", "liom115"])
def test_every_benchmark_case_gets_a_verified_coarse_path(bench):
    from planners.cases import list_cases

    for f in list_cases(benchmark_dir(bench)):
        scen = load_case(f).to_local()
        res = hybrid_astar(scen, VEH, HybridAStarConfig(time_budget=20.0))
        assert res.success, (f.name, res.message)
        check_path(res.path, scen)


def search_cost(p: CoarsePath, cfg: HybridAStarConfig) -> float:
    """The search's cost of a path, from its samples: travel (reversing weighted), steering,
    steering changes and gear changes (costs in metres)."""
    ds = np.diff(p.s)
    d, f = p.directions[:-1], p.phi[:-1]
    travel = np.sum(ds * np.where(d < 0, cfg.reverse_cost, 1.0))
    steer = cfg.steer_cost * np.sum(ds * np.abs(f)) / VEH.phi_max
    change = cfg.steer_change_cost * np.sum(np.abs(np.diff(f))) / VEH.phi_max
    return float(travel + steer + change + cfg.gear_change_cost * p.n_gear_changes)


@pytest.mark.parametrize("name", ["tpcap/Case20", "tpcap/Case16", "liom115/CaseNo_41"])
def test_shortcuts_never_cost_more_and_stay_valid(name):
    bench, case = name.split("/")
    scen = load_case(benchmark_dir(bench) / f"{case}.csv").to_local()
    cfg = HybridAStarConfig()
    raw = hybrid_astar(scen, VEH, cfg.with_(shortcut_evaluations=0))
    cut = hybrid_astar(scen, VEH, cfg)
    assert raw.success and cut.success
    check_path(cut.path, scen)
    assert search_cost(cut.path, cfg) <= search_cost(raw.path, cfg) + 1e-9
    assert cut.path.n_gear_changes <= raw.path.n_gear_changes
    # the disc-fit record belongs to the final path
    om = ObstacleMap(scen)
    np.testing.assert_array_equal(cut.path.discs_fit, om.discs_fit(cut.path.poses, VEH, 2))


def test_merging_takes_out_a_needless_shuffle():
    # Case16: the raw search path backs and forth twice on the way to the slot; a Reeds-Shepp
    # shortcut between points inside two stretches (not cusps) merges the shuffle away
    scen = load_case(benchmark_dir("tpcap") / "Case16.csv").to_local()
    cfg = HybridAStarConfig()
    raw = hybrid_astar(scen, VEH, cfg.with_(shortcut_evaluations=0))
    cut = hybrid_astar(scen, VEH, cfg)
    assert cut.path.n_gear_changes < raw.path.n_gear_changes


@pytest.mark.parametrize("name", ["tpcap/Case20", "liom115/CaseNo_11", "liom115/CaseNo_70"])
def test_no_stretch_shorter_than_min_stretch_in_open_space(name):
    # these once ended with a 7.5-16 cm shuffle where the car had room for a clean approach
    bench, case = name.split("/")
    scen = load_case(benchmark_dir(bench) / f"{case}.csv").to_local()
    cfg = HybridAStarConfig()
    res = hybrid_astar(scen, VEH, cfg)
    assert res.success
    if res.path.n_gear_changes:
        p = res.path
        assert min(p.s[b] - p.s[a] for a, b, _ in p.segments()) >= cfg.min_stretch - 1e-9


def _busy(stop):
    while not stop.is_set():
        sum(i * i for i in range(2000))


def _spin(seconds):
    t = time.perf_counter()
    while time.perf_counter() - t < seconds:
        sum(i * i for i in range(2000))


def test_same_path_on_a_loaded_machine():
    # every decision of the search depends on expansion counts and trial budgets, never on
    # the clock: a second run, with a thread competing for the interpreter and a process
    # competing for the cores, gives the very same arrays
    import multiprocessing
    import threading

    cfg = HybridAStarConfig(time_budget=120.0)
    # two searches interleaved from both ends, merging and smoothing sweeps
    scens = [load_case(benchmark_dir("tpcap") / "Case20.csv").to_local()]
    first = [hybrid_astar(s, VEH, cfg) for s in scens]
    stop = threading.Event()
    hog = threading.Thread(target=_busy, args=(stop,), daemon=True)
    proc = multiprocessing.get_context("spawn").Process(target=_spin, args=(60.0,), daemon=True)
    hog.start()
    proc.start()
    try:
        loaded = [hybrid_astar(s, VEH, cfg) for s in scens]
    finally:
        stop.set()
        proc.terminate()
        hog.join()
        proc.join()
    for a, b in zip(first, loaded, strict=True):
        assert a.success and b.success
        np.testing.assert_array_equal(a.path.poses, b.path.poses)
        np.testing.assert_array_equal(a.path.phi, b.path.phi)
        np.testing.assert_array_equal(a.path.directions, b.path.directions)
        assert a.expansions == b.expansions
        assert a.info["shortcut_evaluations"] == b.info["shortcut_evaluations"]


def test_shortcut_trial_budget_bounds_the_work():
    scen = load_case(benchmark_dir("tpcap") / "Case20.csv").to_local()
    cfg = HybridAStarConfig()
    small = [hybrid_astar(scen, VEH, cfg.with_(shortcut_evaluations=2)) for _ in range(2)]
    assert small[0].info["shortcut_evaluations"] <= 2
    np.testing.assert_array_equal(small[0].path.poses, small[1].path.poses)
    full = hybrid_astar(scen, VEH, cfg)
    assert full.info["shortcut_evaluations"] > 2
    assert search_cost(full.path, cfg) <= search_cost(small[0].path, cfg) + 1e-9


def test_clock_only_aborts_the_post_processing():
    # past the deadline the post-processing gives TIMEOUT, never a half-shortened path
    scen = load_case(benchmark_dir("tpcap") / "Case20.csv").to_local()
    ha = HybridAStar(scen, VEH, HybridAStarConfig(shortcut_evaluations=0))
    raw = ha.search()
    assert raw.success
    ha.config = HybridAStarConfig()
    late = ha._postprocess(raw, deadline=time.perf_counter() - 1.0)
    assert late.status is PlanStatus.TIMEOUT and late.path is None
    done = ha._postprocess(raw, deadline=time.perf_counter() + 60.0)
    assert done.success and done.path.n_gear_changes <= raw.path.n_gear_changes
