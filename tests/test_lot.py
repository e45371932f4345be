"""The `lot` scene family (planners.scenes.lot) and its shipped fixed-seed set."""

import math

import numpy as np
import pytest

from planners.__main__ import main
from planners.cases import SHIPPED_SETS, benchmark_dir, case_vector, list_cases, load_case
from planners.geometry import ObstacleMap, verify_trajectory
from planners.pipeline import plan
from planners.scenes import LOT_COUNT, LOT_SEED, lot_scenario, lot_seed, write_lot_set
from planners.vehicle import VehicleParams

VEH = VehicleParams()


def test_a_draw_is_a_pure_function_of_the_seed():
    a = case_vector(lot_scenario(lot_seed(3, 7)))
    b = case_vector(lot_scenario(lot_seed(3, 7)))
    c = case_vector(lot_scenario(lot_seed(3, 8)))
    assert a == b and a != c


@pytest.mark.parametrize("world", [False, True])
def test_scenes_look_like_lots(world):
    for i in range(40):
        s = lot_scenario(np.random.default_rng(i), world=world)
        cars = [p for p in s.obstacles if len(p) == 4 and 4.0 < _long_side(p) < 5.1]
        assert 15 <= len(cars) <= 100
        om = ObstacleMap(s)
        ends = np.stack([s.start.pose, s.goal.pose])
        assert not om.collides(ends, VEH).any()
        clear = om.clearance(ends, VEH)
        assert clear[1] >= 0.15  # room in the free bay or slot
        d = math.hypot(s.start.x - s.goal.x, s.start.y - s.goal.y)
        assert 15.0 <= d <= 60.0
        if world:
            assert abs(s.start.x) <= 1200.0 and abs(s.start.y) <= 1200.0
            assert -3 * math.pi <= s.start.theta < 3 * math.pi


def test_headings_are_unwrapped_and_frames_vary():
    th = [lot_scenario(np.random.default_rng(i)).start.theta for i in range(60)]
    assert max(th) > math.pi and min(th) < -math.pi
    xs = [lot_scenario(np.random.default_rng(i)).start.x for i in range(20)]
    assert max(xs) - min(xs) > 500.0


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="rng"):
        lot_scenario(0)
    with pytest.raises(ValueError, match="n_cars"):
        lot_scenario(np.random.default_rng(0), n_cars=(50, 10))
    with pytest.raises(ValueError, match="boundary"):
        lot_scenario(np.random.default_rng(0), boundary="yes")


def test_shipped_set_is_the_fixed_seed_draw(tmp_path):
    assert "lot" in SHIPPED_SETS
    files = list_cases(benchmark_dir("lot"))
    assert len(files) == LOT_COUNT >= 100
    again = write_lot_set(tmp_path, LOT_COUNT, LOT_SEED)
    for f, g in zip(files, again, strict=True):
        assert f.name == g.name
        np.testing.assert_allclose(
            case_vector(load_case(f)), case_vector(load_case(g)), rtol=0, atol=1e-9
        )


@pytest.mark.parametrize("name", ["Lot_1", "Lot_2", "Lot_3"])
def test_shipped_cases_plan_and_verify(name):
    scen = load_case(benchmark_dir("lot") / f"{name}.csv")
    res = plan(scen, VEH, stage="coarse")
    assert res.success, res.message
    assert verify_trajectory(res.trajectory, ObstacleMap(scen), VEH).ok


def test_cli_writes_the_set(tmp_path, capsys):
    out = tmp_path / "lots"
    assert main(["lot", "--out", str(out), "--count", "3", "--seed", "5"]) == 0
    assert sorted(p.name for p in out.glob("*.csv")) == ["Lot_1.csv", "Lot_2.csv", "Lot_3.csv"]
    assert main(["lot", "--out", str(out), "--count", "3", "--seed", "5"]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["lot", "--out", str(out), "--count", "0"]) == 2


def _long_side(p):
    e = np.hypot(*np.diff(np.vstack([p, p[:1]]), axis=0).T)
    return float(e.max())
