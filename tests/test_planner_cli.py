"""The pipeline (planners.pipeline.plan) and the command line (python -m planners plan)."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest

import planners.pipeline as planner_mod
from planners.__main__ import main
from planners.cases import benchmark_dir, load_case, read_trajectory_csv, write_case
from planners.datatypes import PlanStatus, Scenario
from planners.geometry import ObstacleMap, verify_trajectory
from planners.pipeline import PlannerConfig, plan
from planners.vehicle import VehicleParams

VEH = VehicleParams()


def box(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def test_tpcap_case_end_to_end_passes_the_exact_check():
    scen = load_case(benchmark_dir("tpcap") / "Case2.csv")
    res = plan(scen, VEH, stage="coarse")
    assert res.success, res.message
    traj = res.trajectory
    # in the scenario's own frame, from the start exactly to the goal exactly, at rest
    np.testing.assert_allclose(traj.states[0, :3], scen.start.pose, atol=1e-9)
    np.testing.assert_allclose(traj.states[-1, :2], scen.goal.pose[:2], atol=1e-9)
    assert traj.v[0] == 0 and traj.v[-1] == 0
    # an independent exact check in the file frame agrees with the reported clearance
    rep = verify_trajectory(traj, ObstacleMap(scen), VEH)
    assert rep.ok
    assert rep.min_clearance == pytest.approx(res.info["min_clearance"], abs=1e-6)
    for k in ("coarse", "time_course", "verify", "total"):
        assert res.times[k] >= 0
    assert res.times["total"] >= res.times["coarse"]
    for k in ("path_length", "gear_changes", "min_clearance", "expansions", "disc_fit_fraction"):
        assert k in res.info
    assert res.tf == pytest.approx(traj.duration)


def test_far_from_origin_case_is_planned_in_a_local_frame():
    scen = load_case(benchmark_dir("tpcap") / "Case13.csv")
    assert abs(scen.start.x) > 1e8
    res = plan(scen, VEH, stage="coarse")
    assert res.success, res.message
    # no precision lost: the ends match the file's values to float64 resolution at 1e9
    np.testing.assert_allclose(res.trajectory.states[0, :2], scen.start.pose[:2], rtol=0, atol=1e-6)
    np.testing.assert_allclose(res.trajectory.states[-1, :2], scen.goal.pose[:2], rtol=0, atol=1e-6)
    local = scen.to_local()
    back = res.trajectory.shifted(-scen.start.x, -scen.start.y)
    assert verify_trajectory(back, ObstacleMap(local), VEH).ok


def test_bad_tasks_are_statuses_not_exceptions():
    blk = box(-1, -1, 1, 1)
    t = time.perf_counter()
    r = plan(Scenario.create((0, 0, 0), (10, 0, 0), [blk]), VEH, stage="coarse")
    assert r.status is PlanStatus.START_IN_COLLISION and r.failed_stage == "coarse"
    r = plan(Scenario.create((-8, 0, 0), (0, 0, 0), [blk]), VEH)
    assert r.status is PlanStatus.GOAL_IN_COLLISION
    assert time.perf_counter() - t < 2.0
    walls = [box(6, -4, 16, -3), box(6, 3, 16, 4), box(6, -4, 7, 4), box(15, -4, 16, 4)]
    t = time.perf_counter()
    r = plan(Scenario.create((-5, 0, 0), (9.5, 0, 0), walls), VEH, time_budget=2.0)
    assert r.status is PlanStatus.NO_COARSE_PATH and r.trajectory is None
    assert time.perf_counter() - t < 3.0


def test_wrong_arguments_raise():
    scen = Scenario.create((0, 0, 0), (8, 2, 0), [])
    with pytest.raises(ValueError, match="stage"):
        plan(scen, stage="fast")
    with pytest.raises(ValueError, match="time_budget"):
        plan(scen, time_budget=-1)
    with pytest.raises(ValueError, match="PlannerConfig.time_budget"):
        PlannerConfig(time_budget=0)
    with pytest.raises(ValueError, match="search"):
        PlannerConfig(search={"margin": 0.1})


def test_full_stage_without_its_module(monkeypatch):
    monkeypatch.setattr(planner_mod, "_tunnel_stage_available", lambda: False)
    with pytest.raises(ValueError, match="tunnel_stage"):
        plan(Scenario.create((0, 0, 0), (8, 2, 0), []), stage="full")


# ----------------------------------------------------------------------------------- CLI
def test_cli_plans_and_writes_the_trajectory(tmp_path, capsys):
    case = benchmark_dir("tpcap") / "Case5.csv"
    out = tmp_path / "traj.csv"
    assert main(["plan", str(case), "--json", "--out", str(out)]) == 0
    d = json.loads(capsys.readouterr().out)
    for k in ("success", "status", "tf", "times", "min_clearance"):
        assert k in d
    assert d["success"] and d["status"] == "ok" and d["times"]["total"] > 0
    traj = read_trajectory_csv(out)
    scen = load_case(case)
    np.testing.assert_allclose(traj.states[0, :3], scen.start.pose, atol=1e-9)
    assert traj.duration == pytest.approx(d["tf"])
    # an existing output is not overwritten without --overwrite
    assert main(["plan", str(case), "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["plan", str(case), "--out", str(out), "--overwrite", "--preset", "tpcap"]) == 0


def test_cli_failure_status_exits_zero(tmp_path, capsys):
    scen = Scenario.create((0, 0, 0), (10, 0, 0), [box(-1, -1, 1, 1)])
    f = write_case(scen, tmp_path / "blocked.csv")
    assert main(["plan", str(f), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["success"] is False and d["status"] == "start_in_collision"


@pytest.mark.parametrize(
    "content,needle",
    [
        ("1,2,3,abc\n", "not a number"),
        ("0,0,0,5,5,0,1,3,0,0,1\n", "values"),
        ("0,0,0,5,5,0,1,2,0,0,1,1\n", "vertex count"),
        ("0,0,nan,5,5,0,0\n", "not finite"),
    ],
)
def test_cli_malformed_csv_exits_two_naming_the_file(tmp_path, capsys, content, needle):
    f = tmp_path / "broken_case.csv"
    f.write_text(content)
    assert main(["plan", str(f)]) == 2
    err = capsys.readouterr().err
    assert "broken_case.csv" in err and needle in err
    assert err.count("\n") == 1


def test_cli_missing_file_and_help():
    r = subprocess.run(
        [sys.executable, "-m", "planners", "plan", "/no/such/case.csv"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "/no/such/case.csv" in r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "planners", "plan", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0 and "--time-budget" in r.stdout


def test_time_budget_is_respected():
    # a wall across the way: the search must expand; a 1 ms budget is gone before it can
    scen = Scenario.create((0, 0, 0), (12, 0, 0), [box(5, -12, 6, 4)])
    t = time.perf_counter()
    r = plan(scen, VEH, time_budget=0.001)
    assert time.perf_counter() - t < 1.5
    assert r.status is PlanStatus.TIMEOUT and r.failed_stage == "coarse"
    # the same task with the default budget succeeds
    assert plan(scen, VEH, stage="coarse").success


def test_n_fe_and_verify_step_are_handed_on_to_the_optimiser(monkeypatch):
    from planners import tunnel_stage
    from planners.tunnel_stage import OptimiserConfig

    # resolution rules: set here overrides the optimiser's, None keeps the optimiser's
    assert PlannerConfig().optimiser_config() == OptimiserConfig()
    cfg = PlannerConfig(n_fe=40, verify_step=0.01).optimiser_config()
    assert (cfg.n_fe, cfg.verify_step) == (40, 0.01)
    own = OptimiserConfig(n_fe=120, verify_step=0.03)
    assert PlannerConfig(optimiser=own).optimiser_config() is own
    assert PlannerConfig(optimiser=own).coarse_verify_step == 0.03
    both = PlannerConfig(n_fe=30, optimiser=own).optimiser_config()
    assert (both.n_fe, both.verify_step) == (30, 0.03)
    for bad in ({"n_fe": 1}, {"n_fe": 2.5}, {"verify_step": 0.0}, {"optimiser": {"n_fe": 3}}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            PlannerConfig(**bad)

    # and plan() really hands them on: the stage receives them (a spy around the real optimiser)
    seen = {}
    real = tunnel_stage.optimise

    def spy(*args, config=None, **kw):
        seen["config"] = config
        return real(*args, config=config.with_(refine=False), **kw)

    monkeypatch.setattr(tunnel_stage, "optimise", spy)
    scen = Scenario.create((0, 0, 0), (8, 0, 0), [box(3, 3, 5, 4)])
    res = plan(scen, VEH, PlannerConfig(n_fe=24, verify_step=0.015), stage="full")
    assert (seen["config"].n_fe, seen["config"].verify_step) == (24, 0.015)
    assert res.success, res.message
    assert res.info["n_fe"] == 24 and len(res.trajectory) == 25
