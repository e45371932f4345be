"""Types validate their input; the TPCAP case format round-trips exactly."""

import math

import numpy as np
import pytest

from planners.cases import (
    case_vector,
    load_case,
    read_trajectory_csv,
    write_case,
    write_trajectory_csv,
)
from planners.datatypes import Configuration, PlanResult, PlanStatus, Scenario, Trajectory, Tunnel
from planners.vehicle import VehicleParams, preset

SQUARE = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)


def test_vehicle_presets_and_discs():
    p = VehicleParams()
    assert (p.front_hang, p.wheelbase, p.rear_hang, p.width) == (0.96, 2.80, 0.929, 1.942)
    assert (p.a_max, p.v_max, p.phi_max, p.omega_max) == (4.0, 3.0, 0.7, 0.5)
    t = preset("tpcap")
    assert (t.v_max, t.a_max, t.phi_max, t.omega_max) == (2.5, 1.0, 0.7, 0.5)
    # eq. (6a) / (6b)
    off = p.disc_offsets(2)
    assert off[1] == pytest.approx((3 * p.wheelbase + 3 * p.front_hang - p.rear_hang) / 4)
    assert off[0] == pytest.approx((p.wheelbase + p.front_hang - 3 * p.rear_hang) / 4)
    assert p.disc_radius(2) == pytest.approx(0.5 * math.hypot(p.length / 2, p.width))
    assert p.disc_radius(2) == pytest.approx(1.522, abs=1e-3)
    with pytest.raises(ValueError, match="v_max"):
        VehicleParams(v_max=-1)
    with pytest.raises(ValueError, match="preset"):
        preset("nope")


def test_configuration_validation():
    with pytest.raises(ValueError, match="theta"):
        Configuration(0, 0, float("nan"))
    c = Configuration(1, 2, 3)
    assert (c.v, c.phi, c.a, c.omega) == (0, 0, 0, 0)


def test_scenario_validation():
    start, goal = Configuration(-5, 0, 0), Configuration(5, 0, 0)
    with pytest.raises(ValueError, match=r"obstacles\[0\].*3 vertices"):
        Scenario(start, goal, (SQUARE[:2],), (-10, -10, 10, 10))
    with pytest.raises(ValueError, match="region"):
        Scenario(start, goal, (SQUARE,), (10, -10, -10, 10))
    with pytest.raises(ValueError, match="non-finite"):
        Scenario(start, goal, (SQUARE * np.nan,), (-10, -10, 10, 10))
    s = Scenario.create(start, goal, [SQUARE])
    assert s.region[0] < -5 and s.region[2] > 5
    assert not s.obstacles[0].flags.writeable


def test_trajectory_validation_and_sampling():
    t = np.linspace(0, 2, 5)
    states = np.zeros((5, 5))
    states[:, 0] = t
    traj = Trajectory(t, states, np.zeros((5, 2)))
    assert traj.duration == 2 and traj.path_length == pytest.approx(2)
    s, _ = traj.sample([0.25])
    assert s[0, 0] == pytest.approx(0.25)
    times, poses = traj.densified_poses(0.02)
    assert np.max(np.diff(poses[:, 0])) <= 0.02 + 1e-12
    with pytest.raises(ValueError, match="increase"):
        Trajectory(t[::-1], states, np.zeros((5, 2)))
    with pytest.raises(ValueError, match="lengths"):
        Trajectory(t, states[:4], np.zeros((5, 2)))


def test_tunnel_halfplanes_match_eq8():
    # a rotated box; its centre satisfies all four inequalities, a point outside violates one
    th = 0.7
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    local = np.array([[-1, -0.5], [2, -0.5], [2, 0.5], [-1, 0.5]])
    verts = (local @ R.T + [3, 4])[None]
    tun = Tunnel(verts)
    A, b = tun.halfplanes()
    inside = np.array([3.0, 4.0]) + R @ [1.9, 0.4]
    outside = np.array([3.0, 4.0]) + R @ [2.1, 0.0]
    assert np.all(A[0] @ inside <= b[0])
    assert np.sum(A[0] @ outside > b[0]) == 1
    # clockwise vertex order gives the same half-planes (sign chosen by the centre)
    A2, b2 = Tunnel(verts[:, ::-1]).halfplanes()
    assert np.all(A2[0] @ inside <= b2[0]) and np.any(A2[0] @ outside > b2[0])


def test_plan_result_contract():
    with pytest.raises(ValueError):
        PlanResult(PlanStatus.OK)
    with pytest.raises(ValueError):
        PlanResult(PlanStatus.OCP_FAILED)
    r = PlanResult(PlanStatus.NO_COARSE_PATH, failed_stage="coarse")
    assert not r.success and r.tf is None


def test_every_shipped_case_parses_and_round_trips(tmp_path, tpcap_files, liom_files):
    for f in tpcap_files + liom_files:
        s = load_case(f)
        out = write_case(s, tmp_path / f.name)
        s2 = load_case(out)
        assert case_vector(s2) == case_vector(s)  # exact, bit for bit
        raw = [float(x) for x in f.read_text().strip().split(",")]
        assert case_vector(s) == raw


def test_far_from_origin_cases_keep_precision(tmp_path, tpcap_files):
    f = [p for p in tpcap_files if p.stem == "Case13"][0]
    s = load_case(f)
    assert abs(s.start.x) > 1e9
    loc = s.to_local()
    assert loc.start.x == 0 and loc.start.y == 0
    assert max(np.abs(p).max() for p in loc.obstacles) < 100
    back = loc.to_file_frame()
    assert case_vector(back) == case_vector(s)
    # a local trajectory exported in the file frame keeps the file's digits
    t = np.array([0.0, 1.0])
    states = np.array([[0, 0, s.start.theta, 0, 0], [loc.goal.x, loc.goal.y, s.goal.theta, 0, 0]])
    path = write_trajectory_csv(
        Trajectory(t, states, np.zeros((2, 2))), tmp_path / "t.csv", origin=loc.origin
    )
    tr = read_trajectory_csv(path)
    assert tr.x[0] == s.start.x and tr.y[0] == s.start.y
    assert abs(tr.x[-1] - s.goal.x) < 1e-6 and abs(tr.y[-1] - s.goal.y) < 1e-6
    with pytest.raises(FileExistsError):
        write_trajectory_csv(tr, path)


@pytest.mark.parametrize(
    "content, match",
    [
        ("1,2,3", "at least 7"),
        ("0,0,0,1,1,0,1,4,0,0,1,0,1,1", "need 16 values"),
        ("0,0,0,1,1,0,1,2,0,0,1,0", "integer >= 3"),
        ("0,0,0,1,1,0,1,3,0,0,1,0,nan,1", "not finite"),
        ("0,0,0,1,1,0,1,3,0,0,1,0,abc,1", "not a number"),
        ("0,0,0,1,1,0,1.5,3,0,0,1,0,1,1", "non-negative integer"),
        ("0,0,0,1,1,0,1,3,0,0,1,0,2,0", "zero area"),
    ],
)
def test_malformed_case_files_name_the_problem(tmp_path, content, match):
    p = tmp_path / "bad.csv"
    p.write_text(content)
    with pytest.raises(ValueError, match=match) as exc:
        load_case(p)
    assert "bad.csv" in str(exc.value)


def test_missing_case_file(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_case(tmp_path / "none.csv")
