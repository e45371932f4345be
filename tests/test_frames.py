"""Frame invariance: the planning frame (planners.frames) and rigidly transformed copies."""

import math

import numpy as np
import pytest

from planners.benchmark_modes import (
    invariance_section,
    random_transform,
    rigid_transform,
    transformed_cases,
)
from planners.benchmarking import CaseRow
from planners.cases import benchmark_dir, load_case
from planners.datatypes import Scenario, wrap_angle
from planners.frames import PlanningFrame
from planners.geometry import ObstacleMap, verify_trajectory
from planners.pipeline import PlannerConfig, plan
from planners.vehicle import VehicleParams

VEH = VehicleParams()


def test_frame_round_trip_and_alignment():
    scen = load_case(benchmark_dir("tpcap") / "Case2.csv")
    moved = rigid_transform(scen, rotation=2.0, mirror=True, shift=(800.0, -300.0), turns=(1, -1))
    for s in (scen, moved):
        fr = PlanningFrame.for_scenario(s)
        local = fr.to_local(s)
        # start at the origin, goal heading along +x, start on the goal's left
        assert np.allclose([local.start.x, local.start.y], 0.0, atol=1e-12)
        assert abs(float(wrap_angle(local.goal.theta))) < 1e-9
        assert -math.pi <= local.start.theta < math.pi
        back = fr.poses_back(np.array([local.start.pose, local.goal.pose]))
        np.testing.assert_allclose(back[0], s.start.pose, atol=1e-9)
        np.testing.assert_allclose(back[1, :2], s.goal.pose[:2], atol=1e-9)
        assert abs(float(wrap_angle(back[1, 2] - s.goal.theta))) < 1e-9
    # the two are the same problem in the planning frame
    a = PlanningFrame.for_scenario(scen).to_local(scen)
    b = PlanningFrame.for_scenario(moved).to_local(moved)
    np.testing.assert_allclose(a.start.pose, b.start.pose, atol=1e-9)
    np.testing.assert_allclose(a.goal.pose[:2], b.goal.pose[:2], atol=1e-9)
    n = len(scen.obstacles)
    for pa, pb in zip(a.obstacles[:n], b.obstacles[:n], strict=True):
        assert np.allclose(np.sort(pa, axis=0), np.sort(pb, axis=0), atol=1e-9)
    # the scenario's own region stands as walls just outside it where they reach into the
    # planning region: the band just outside the scenario's region is not free
    om = ObstacleMap(local)  # the last frame: `moved`'s
    assert len(local.obstacles) > n
    rng = np.random.default_rng(0)
    x0, y0, x1, y1 = local.region
    pts = rng.uniform([x0, y0], [x1, y1], size=(4000, 2))
    world = fr.points_back(pts)
    r = moved.region
    dx = np.maximum.reduce([r[0] - world[:, 0], np.zeros(len(world)), world[:, 0] - r[2]])
    dy = np.maximum.reduce([r[1] - world[:, 1], np.zeros(len(world)), world[:, 1] - r[3]])
    gap = np.hypot(dx, dy)
    outside = (gap > 1e-6) & (gap < 0.99)  # within the walls' thickness of the region
    assert outside.any()
    assert np.all(om.point_distance(pts[outside]) <= 1e-9)


def test_explicit_region_is_only_shifted():
    box = np.array([[5.0, -1.0], [6.0, -1.0], [6.0, 1.0], [5.0, 1.0]])
    scen = Scenario.create((0, 0, 0.3), (10, 2, 1.0), [box], region=(-5, -5, 20, 8))
    fr = PlanningFrame.for_scenario(scen)
    assert fr.rotation == 0.0 and not fr.mirror
    local = fr.to_local(scen)
    assert local.region == (-5.0, -5.0, 20.0, 8.0)
    assert local.start.theta == 0.3  # kept exactly


@pytest.mark.parametrize("case", ["tpcap/Case1", "liom115/CaseNo_3"])
def test_transformed_copies_plan_the_same_way(case):
    scen = load_case(benchmark_dir(case.split("/")[0]) / f"{case.split('/')[1]}.csv")
    rng = np.random.default_rng(5)
    base = plan(scen, VEH, stage="coarse")
    assert base.success, base.message
    for j in (1, 2, 3):
        moved = rigid_transform(scen, **random_transform(rng, j))
        res = plan(moved, VEH, stage="coarse")
        assert res.success, res.message
        assert verify_trajectory(res.trajectory, ObstacleMap(moved), VEH).ok
        # the same search in the planning frame: the same nodes, the same path
        assert res.info["expansions"] == base.info["expansions"]
        assert res.info["path_length"] == pytest.approx(base.info["path_length"], abs=1e-6)
        assert res.tf == pytest.approx(base.tf, abs=1e-6)
        np.testing.assert_allclose(res.trajectory.states[0, :3], moved.start.pose, atol=1e-9)
        np.testing.assert_allclose(res.trajectory.states[-1, :2], moved.goal.pose[:2], atol=1e-6)


def test_unaligned_planning_is_still_available():
    scen = load_case(benchmark_dir("tpcap") / "Case2.csv")
    res = plan(scen, VEH, PlannerConfig(align_frame=False), stage="coarse")
    assert res.success
    with pytest.raises(ValueError, match="align_frame"):
        PlannerConfig(align_frame=1)


def test_transformed_cases_and_the_invariance_summary(tmp_path):
    files = [(str(benchmark_dir("tpcap") / "Case2.csv"), "tpcap")]
    jobs = transformed_cases(files, 3, 7, tmp_path)
    assert [j for *_, j in jobs] == [0, 1, 2, 3]
    again = transformed_cases(files, 3, 7, tmp_path / "again")
    for (a, _, _), (b, _, _) in zip(jobs[1:], again[1:], strict=True):
        assert open(a).read() == open(b).read()  # seeded: the same copies
    moved = [load_case(f) for f, *_ in jobs[1:]]
    assert max(abs(m.start.x) for m in moved) > 10.0
    rows = [
        CaseRow("tpcap", name, "", {"success": True, "t_total": t})
        for name, t in (("Case2", 1.0), ("Case2~t1", 1.1), ("Case2~t2", 0.9), ("Case2~t3", 1.2))
    ]
    text = "\n".join(invariance_section(rows))
    assert "| tpcap | 1 | 1/1 | 3/3 | 0 | 1.000 | 1.100 | 1.10 |" in text


def test_cold_run_of_one_case_reports_the_process(tmp_path):
    from planners.benchmark_modes import run_case_cold, stage_section
    from planners.benchmarking import BenchSettings

    settings = BenchSettings(stage="coarse", time_budget=20.0)
    row = run_case_cold(str(benchmark_dir("tpcap") / "Case2.csv"), "tpcap", settings)
    assert row.values["success"] and row.values["status"] == "ok"
    assert row.values["t_process"] >= row.values["t_total"] > 0
    assert row.values["min_clearance"] > 0
    text = "\n".join(stage_section([row], settings, cold=True))
    assert "| tpcap |" in text and "process" in text
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2,3")
    row = run_case_cold(str(bad), "x", settings)
    assert row.values["status"] == "bad_input" and "at least 7 values" in row.values["message"]


def test_a_retry_in_the_own_frame_reports_the_first_frame_s_time(monkeypatch):
    """When the plan in the aligned frame fails, the stages' times are the retry's and the
    failed first frame's wall time is ``times["first_frame"]``, so that the stages add up."""
    import planners.pipeline as pipeline

    case = load_case(benchmark_dir("tpcap") / "Case1.csv")
    real = pipeline._plan_in
    calls = []

    def first_fails(frame, scenario, *args):
        res = real(frame, scenario, *args)
        calls.append(frame)
        if len(calls) == 1:
            from dataclasses import replace

            from planners.datatypes import PlanStatus

            return replace(res, status=PlanStatus.OCP_FAILED, trajectory=None, failed_stage="ocp")
        return res

    monkeypatch.setattr(pipeline, "_plan_in", first_fails)
    res = plan(case, stage="coarse")
    assert len(calls) == 2 and res.success
    assert calls[0].rotation != 0.0 or calls[0].mirror
    assert res.info["first_frame"]["status"] == "ocp_failed"
    first = res.times["first_frame"]
    assert first > 0 and first == res.info["first_frame"]["total"]
    assert res.times["total"] >= first + res.times["coarse"]
