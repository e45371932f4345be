"""Bad input stays a clean answer: exit 2 with one line, or a failure status, in its budget.

Every case a new user may bring: unreadable files, impossible counts, degenerate polygons,
ends inside obstacles, far-away frames, huge or crowded scenes. Never a traceback, a hang or
a success that is not safe.
"""

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from planners.__main__ import main
from planners.cases import benchmark_dir, case_vector, load_case, write_case
from planners.datatypes import PlanStatus, Scenario
from planners.geometry import ObstacleMap, verify_trajectory
from planners.pipeline import STAY_DURATION, PlannerConfig, plan
from planners.vehicle import VehicleParams

VEH = VehicleParams()
QUAD = "8,-1,9,-1,9,1,8,1"


def box(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def run_cli(capsys, *args):
    rc = main(["plan", *map(str, args)])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def write(tmp_path, name, content, binary=False):
    p = tmp_path / name
    if binary:
        p.write_bytes(content)
    else:
        p.write_text(content)
    return p


@pytest.mark.parametrize(
    "name, content, needle",
    [
        ("empty", "", "at least 7 values"),
        ("blank", "\n\n  \n", "at least 7 values"),
        ("truncated", f"0,0,0,4,2,0.5,1,4,{QUAD[:9]}", "need"),
        ("nan", f"0,0,nan,4,2,0.5,1,4,{QUAD}", "not finite"),
        ("inf", f"0,0,0,inf,2,0.5,1,4,{QUAD}", "not finite"),
        ("neg_count", f"0,0,0,4,2,0.5,-1,4,{QUAD}", "non-negative integer"),
        ("frac_count", f"0,0,0,4,2,0.5,1.5,4,{QUAD}", "non-negative integer"),
        ("huge_count", f"0,0,0,4,2,0.5,1e12,4,{QUAD}", "only"),
        ("huge_vertices", f"0,0,0,4,2,0.5,1,1e12,{QUAD}", "need"),
        ("zero_area", "0,0,0,4,2,0.5,1,4,8,-1,9,-1,10,-1,11,-1", "zero area"),
        ("bow_tie", "0,0,0,4,2,0.5,1,4,8,-1,9,1,9,-1,8,1", "self-intersecting"),
        ("two_vertices", "0,0,0,4,2,0.5,1,2,8,-1,9,-1", "integer >= 3"),
        ("text", "hello, world", "not a number"),
    ],
)
def test_unusable_file_exits_two_with_one_line(tmp_path, capsys, name, content, needle):
    case = write(tmp_path, f"{name}.csv", content)
    rc, out, err = run_cli(capsys, case)
    assert rc == 2
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert needle in lines[0]


def test_binary_file_exits_two(tmp_path, capsys):
    case = write(tmp_path, "noise.csv", bytes(range(256)) * 4, binary=True)
    rc, _, err = run_cli(capsys, case)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "not a number" in err


def test_bow_tie_is_refused_as_self_intersecting_not_zero_area():
    tie = np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    with pytest.raises(ValueError, match="self-intersecting"):
        Scenario.create((5, 5, 0), (9, 5, 0), [tie])
    # lopsided, so its signed area is not zero either
    tie2 = np.array([[0.0, 0.0], [3.0, 1.0], [3.0, 0.0], [0.0, 2.0]])
    with pytest.raises(ValueError, match="self-intersecting"):
        Scenario.create((5, 5, 0), (9, 5, 0), [tie2])
    # far from the origin too; a plain (non-convex) polygon is accepted there
    with pytest.raises(ValueError, match="self-intersecting"):
        Scenario.create((5e8, 5, 0), (5e8 + 4, 5, 0), [tie + 5e8])
    ell = np.array([[0, 0], [4, 0], [4, 1], [1, 1], [1, 4], [0, 4]], dtype=float) + 1e9
    Scenario.create((1e9 + 8, 0, 0), (1e9 + 14, 0, 0), [ell])
    star = np.array([[np.cos(a), np.sin(a)] for a in np.arange(5) * 4 * np.pi / 5])
    with pytest.raises(ValueError, match="self-intersecting"):
        Scenario.create((5, 5, 0), (9, 5, 0), [star])
    big = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 40)[:-1]])
    Scenario.create((5, 5, 0), (9, 5, 0), [big])
    with pytest.raises(ValueError, match=r"obstacles\[1\] is self-intersecting"):
        Scenario.create((5, 5, 0), (9, 5, 0), [big, big[[0, 2, 1, *range(3, 39)]]])


def test_goal_equal_to_start_is_a_success_that_stays_put(tmp_path, capsys):
    case = write(tmp_path, "same.csv", f"0,0,0,0,0,0,1,4,{QUAD}")
    for stage in ("coarse", "full"):
        rc, out, err = run_cli(capsys, case, "--stage", stage, "--json")
        assert rc == 0, err
        d = json.loads(out)
        assert d["success"] and d["tf"] == pytest.approx(STAY_DURATION)
        assert d["path_length"] == 0.0 and d["min_clearance"] > 0
    # heading equal modulo 2 pi counts as the same pose; far from the origin too
    scen = Scenario.create(
        (1e9, 3.0, 0.5), (1e9, 3.0, 0.5 + 4 * np.pi), [box(1e9 + 8, 0, 1e9 + 9, 2)]
    )
    res = plan(scen, VEH, stage="full")
    assert res.success
    np.testing.assert_allclose(res.trajectory.states[:, :3], [scen.start.pose] * 2, atol=1e-9)
    assert np.all(res.trajectory.v == 0)
    # ... but not when the pose collides, nor when the clearance asked for is not there
    inside = Scenario.create((8.5, 0.0, 0.0), (8.5, 0.0, 0.0), [box(8, -1, 9, 1)])
    assert plan(inside, VEH).status is PlanStatus.START_IN_COLLISION
    near = Scenario.create((5.0, 0.0, 0.0), (5.0, 0.0, 0.0), [box(9.0, -1, 10, 1)])
    assert plan(near, VEH, PlannerConfig(clearance=0.2)).success
    assert plan(near, VEH, PlannerConfig(clearance=1.0)).status is PlanStatus.CLEARANCE_UNMET


@pytest.mark.parametrize(
    "end, status", [("start", "start_in_collision"), ("goal", "goal_in_collision")]
)
def test_end_inside_an_obstacle_is_a_status(tmp_path, capsys, end, status):
    poses = {"start": "8.5,0,0,0,5,0", "goal": "0,5,0,8.5,0,0"}[end]
    case = write(tmp_path, f"{end}.csv", f"{poses},1,4,{QUAD}")
    rc, out, _ = run_cli(capsys, case, "--json")
    assert rc == 0
    d = json.loads(out)
    assert d["status"] == status and not d["success"]


def _timed_plan(scen, budget, stage="full"):
    t0 = time.perf_counter()
    res = plan(scen, VEH, stage=stage, time_budget=budget)
    return res, time.perf_counter() - t0


def _safe(res, scen):
    if res.success:
        assert verify_trajectory(res.trajectory, ObstacleMap(scen), VEH).ok


def test_walled_in_goal_is_a_quick_failure():
    walls = [box(14, -4, 26, -3.5), box(14, 3.5, 26, 4), box(14, -3.5, 14.5, 3.5)]
    walls.append(box(25.5, -3.5, 26, 3.5))
    scen = Scenario.create((0, 0, 0), (20, 0, 0), walls, region=(-10, -10, 40, 10))
    res, wall = _timed_plan(scen, 5.0)
    assert res.status is PlanStatus.NO_COARSE_PATH and wall < 5.0 + 1.0


def test_five_hundred_small_obstacles_within_the_budget():
    rng = np.random.default_rng(0)
    obs = []
    while len(obs) < 500:
        c = rng.uniform([-40, -40], [40, 40])
        if np.hypot(*c) < 5 or np.hypot(c[0] - 20, c[1] - 10) < 5:
            continue
        obs.append(box(c[0], c[1], c[0] + 0.3, c[1] + 0.3))
    scen = Scenario.create((0, 0, 0), (20, 10, 0), obs)
    res, wall = _timed_plan(scen, 3.0)
    assert wall < 3.0 + 1.5
    _safe(res, scen)


def test_goal_400_m_away_within_the_budget():
    scen = Scenario.create((0, 0, 0), (400, 0, 0), [box(200, -20, 201, -10)])
    res, wall = _timed_plan(scen, 3.0)
    assert wall < 3.0 + 1.5
    _safe(res, scen)


@pytest.mark.parametrize("shift", [1e6, 1e9])
def test_shifted_public_case_plans_like_the_original(tmp_path, capsys, shift):
    scen = load_case(benchmark_dir("tpcap") / "Case2.csv")
    s = scen.shifted(shift, -shift)
    moved = Scenario(s.start, s.goal, s.obstacles, s.region, "moved")  # its own frame moved
    case = write_case(moved, tmp_path / "moved.csv")
    rc, out, _ = run_cli(capsys, case, "--stage", "coarse", "--json")
    assert rc == 0
    d = json.loads(out)
    assert d["success"], d["message"]
    assert load_case(case).start.x == pytest.approx(scen.start.x + shift, abs=1e-6)
    res = plan(moved, VEH, stage="coarse")
    assert res.success
    assert verify_trajectory(res.trajectory, ObstacleMap(moved), VEH).ok
    assert len(case_vector(moved)) == len(case_vector(scen))


def test_no_traceback_from_a_fresh_process(tmp_path):
    """The real command line on the crash of issue 18 (goal equal to start) and a bow-tie."""
    same = write(tmp_path, "same.csv", f"0,0,0,0,0,0,1,4,{QUAD}")
    tie = write(tmp_path, "tie.csv", "0,0,0,4,2,0.5,1,4,8,-1,9,1,9,-1,8,1")
    for case, rc_want in ((same, 0), (tie, 2)):
        p = subprocess.run(
            [sys.executable, "-m", "planners", "plan", str(case), "--stage", "coarse"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert p.returncode == rc_want, p.stderr
        assert "Traceback" not in p.stderr


def test_search_from_a_pose_to_itself_is_a_status():
    from planners.coarse import HybridAStar

    scen = Scenario.create((0, 0, 0.4), (0, 0, 0.4 + 2 * np.pi), [box(8, -1, 9, 1)])
    res = HybridAStar(scen, VEH).search()
    assert res.status is PlanStatus.NO_COARSE_PATH and "start" in res.message
