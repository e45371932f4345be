"""A clearance the user asks for: PlannerConfig.clearance, the CLI's --clearance, min_clearance."""

import json

import numpy as np
import pytest

from planners.__main__ import main
from planners.cases import benchmark_dir, load_case, write_case
from planners.datatypes import PlanStatus, Scenario
from planners.geometry import ObstacleMap, verify_trajectory
from planners.pipeline import PlannerConfig, plan, result_summary
from planners.vehicle import VehicleParams

VEH = VehicleParams()


def box(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def corridor() -> Scenario:
    """A drive past two blocks, with about 1 m to spare on the way."""
    return Scenario.create(
        (0.0, 0.0, 0.0),
        (14.0, 0.0, 0.0),
        [box(5.0, 2.2, 9.0, 4.0), box(5.0, -4.0, 9.0, -2.2)],
    )


def test_status_order_is_kept_and_the_new_one_is_last():
    # tunnelpark_gym encodes a status by its position in the enum
    names = [s.name for s in PlanStatus]
    assert names[:8] == [
        "OK",
        "START_IN_COLLISION",
        "GOAL_IN_COLLISION",
        "NO_COARSE_PATH",
        "TUNNEL_FAILED",
        "OCP_FAILED",
        "UNSAFE_AFTER_VERIFY",
        "TIMEOUT",
    ]
    assert names[-1] == "CLEARANCE_UNMET"


def test_config_refuses_a_bad_clearance():
    for bad in (-0.1, float("nan"), float("inf"), "0.2", True):
        with pytest.raises(ValueError, match="PlannerConfig.clearance"):
            PlannerConfig(clearance=bad)
    assert PlannerConfig().clearance == 0.0


def test_grown_vehicle_keeps_the_kinematics():
    g = VEH.grown(0.3)
    assert g.wheelbase == VEH.wheelbase and g.phi_max == VEH.phi_max
    assert g.body_box() == pytest.approx(VEH.body_box(0.3))
    assert VEH.grown(0.0) is VEH
    with pytest.raises(ValueError, match="margin"):
        VEH.grown(-1.0)


@pytest.mark.parametrize("clearance", [0.0, 0.3, 0.6])
def test_coarse_plan_keeps_the_clearance_asked_for(clearance):
    scen = corridor()
    res = plan(scen, VEH, PlannerConfig(clearance=clearance), stage="coarse")
    assert res.success, res.message
    # an independent exact check (the car rectangle grown by the clearance, between nodes)
    rep = verify_trajectory(res.trajectory, ObstacleMap(scen), VEH, margin=clearance)
    assert rep.ok
    assert res.min_clearance >= clearance
    assert res.min_clearance == pytest.approx(rep.min_clearance, abs=1e-6)
    assert result_summary(res)["min_clearance"] == pytest.approx(res.min_clearance)
    assert result_summary(res)["clearance"] == clearance


def test_full_plan_keeps_the_clearance_asked_for():
    scen = load_case(benchmark_dir("liom115") / "CaseNo_1.csv")
    base = plan(scen, VEH, stage="full")
    assert base.success, base.message
    assert base.min_clearance < 0.2  # the paper's plan passes close to something
    res = plan(scen, VEH, PlannerConfig(clearance=0.2), stage="full")
    assert res.success, res.message
    rep = verify_trajectory(res.trajectory, ObstacleMap(scen), VEH, margin=0.2)
    assert rep.ok and res.min_clearance >= 0.2


def test_an_end_closer_than_the_clearance_is_a_distinct_failure():
    # the goal pose is 0.4 m from a block: a clearance of 0.5 m cannot be kept
    goal_side = 1.942 / 2 + 0.4
    scen = Scenario.create(
        (0.0, 0.0, 0.0), (12.0, 0.0, 0.0), [box(10.0, goal_side, 16.0, goal_side + 2.0)]
    )
    ok = plan(scen, VEH, PlannerConfig(clearance=0.3), stage="coarse")
    assert ok.success and ok.min_clearance >= 0.3
    res = plan(scen, VEH, PlannerConfig(clearance=0.5), stage="coarse")
    assert res.status is PlanStatus.CLEARANCE_UNMET
    assert res.trajectory is None and res.min_clearance is None
    assert "goal" in res.message and "0.5" in res.message


def test_no_path_with_the_clearance_is_a_failure_within_the_budget():
    # a gap 0.6 m wider than the car: passable with 0.2 m of clearance, not with 0.4 m (the
    # search may prove it or run out of time: either way no trajectory with less room)
    half = 1.942 / 2 + 0.3
    scen = Scenario.create(
        (0.0, 0.0, 0.0),
        (16.0, 0.0, 0.0),
        [box(7.0, half, 9.0, 30.0), box(7.0, -30.0, 9.0, -half)],
        region=(-6.0, -30.0, 24.0, 30.0),
    )
    ok = plan(scen, VEH, PlannerConfig(clearance=0.2, time_budget=5.0), stage="coarse")
    assert ok.success and ok.min_clearance >= 0.2, ok.message
    res = plan(scen, VEH, PlannerConfig(clearance=0.4, time_budget=2.0), stage="coarse")
    assert res.status in (PlanStatus.CLEARANCE_UNMET, PlanStatus.TIMEOUT), res.message
    assert res.trajectory is None
    assert res.times["total"] < 2.0 + 1.0


def test_cli_clearance_reports_min_clearance(tmp_path, capsys):
    case = write_case(corridor(), tmp_path / "corridor.csv")
    assert main(["plan", str(case), "--stage", "coarse", "--clearance", "0.4", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["success"] and out["min_clearance"] >= 0.4 and out["clearance"] == 0.4
    for bad in ("-1", "nan", "inf", "x"):
        with pytest.raises(SystemExit) as exc:
            main(["plan", str(case), "--clearance", bad])
        assert exc.value.code == 2
        assert "--clearance" in capsys.readouterr().err
