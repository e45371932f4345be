"""The planner-side entry point of the expert (:mod:`planners.session`): one scene's cached map
and distance field, its collision checks against each other, planning from the scene and from
another state, re-optimising a plan's coarse path, the OCP stage from a guess, the window OCP,
and its deferred CasADi import."""

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from planners import session as session_module
from planners.datatypes import Configuration, Scenario, Trajectory
from planners.geometry import obstacle_map
from planners.session import PlannerConfig, PlanningSession, WindowSolution
from planners.vehicle import VehicleParams

VEH = VehicleParams()


def _street() -> Scenario:
    """Straight ahead 10 m between two walls (and a block to drive around)."""
    walls = (
        np.array([[-5.0, -4.0], [20.0, -4.0], [20.0, -3.5], [-5.0, -3.5]]),
        np.array([[-5.0, 3.5], [20.0, 3.5], [20.0, 4.0], [-5.0, 4.0]]),
        np.array([[4.0, -3.5], [6.0, -3.5], [6.0, -1.5], [4.0, -1.5]]),
    )
    return Scenario(
        Configuration(0.0, 0.0, 0.0), Configuration(10.0, 0.0, 0.0), walls, (-6, -5, 21, 5)
    )


@pytest.fixture(scope="module")
def planned():
    scen = _street()
    s = PlanningSession(scen, VEH)
    res = s.plan(VEH, PlannerConfig())
    assert res.success, res.status
    return s, res


def test_session_shares_the_cached_map_and_builds_the_field_once():
    scen = _street()
    s = PlanningSession(scen, VEH)
    assert s.omap is obstacle_map(scen)
    assert s.field is s.field
    assert s.checker(0.05) is s.checker(0.05) and s.checker(0.05) is not s.checker(0.0)
    assert s.task() is scen
    moved = s.task(start=Configuration(1.0, 0.5, 0.1))
    assert moved.start.x == 1.0 and moved.goal == scen.goal
    assert all(np.array_equal(a, b) for a, b in zip(moved.obstacles, scen.obstacles, strict=True))
    on_map = PlanningSession.of_map(s.omap, VEH, s.field)
    assert on_map.omap is s.omap and on_map.field is s.field


def test_bad_arguments_name_the_field():
    with pytest.raises(ValueError, match="scenario"):
        PlanningSession("street", VEH)
    with pytest.raises(ValueError, match="vehicle"):
        PlanningSession(_street(), None)
    with pytest.raises(ValueError, match="omap"):
        PlanningSession.of_map(_street(), VEH)


def test_pre_test_and_exact_checks_agree():
    """The screen's certain hits collide exactly, its certain misses do not; the sweep test is
    the exact test's any()."""
    s = PlanningSession(_street(), VEH)
    rng = np.random.default_rng(0)
    poses = np.column_stack(
        [rng.uniform(-4, 19, 400), rng.uniform(-4.5, 4.5, 400), rng.uniform(-np.pi, np.pi, 400)]
    )
    exact = s.collides(poses)
    hit, undecided = s.screen(poses)
    assert np.all(exact[hit]) and not np.any(exact[~hit & ~undecided])
    assert np.any(exact) and not np.all(exact)
    assert s.sweep_collides(poses) == bool(np.any(exact))
    assert not s.sweep_collides(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    # a margin only adds collisions
    assert np.all(s.collides(poses, 0.3)[exact])


def test_plan_verify_and_plan_from_another_state(planned):
    s, res = planned
    traj = res.trajectory
    assert np.allclose(traj.states[0, :3], [0.0, 0.0, 0.0], atol=1e-6)
    assert np.allclose(traj.states[-1, :3], [10.0, 0.0, 0.0], atol=1e-6)
    assert s.verify(traj).ok
    assert not s.sweep_collides(traj.states[:, :3])
    other = s.plan(VEH, PlannerConfig(), start=Configuration(-1.0, 0.5, 0.0))
    assert other.success
    assert np.allclose(other.trajectory.states[0, :2], [-1.0, 0.5], atol=1e-6)


def test_reoptimise_reuses_the_coarse_path(planned, monkeypatch):
    from planners import coarse as hybrid_astar

    s, res = planned

    def no_search(*args, **kwargs):
        raise AssertionError("the hybrid A* search ran again")

    monkeypatch.setattr(hybrid_astar.HybridAStar, "search", no_search)
    cfg = PlannerConfig()
    opt = cfg.optimiser_config()
    dense = cfg.with_(optimiser=opt.with_(n_fe=2 * opt.n_fe))
    again = s.reoptimise(res, VEH, dense, name="again")
    assert again.success and again.info["again"] is True
    assert len(again.trajectory) >= 2 * opt.n_fe + 1
    assert again.times["total"] == pytest.approx(res.times["total"] + again.times["again"])
    assert s.verify(again.trajectory).ok


def test_optimise_from_a_state_on_a_guess(planned):
    s, res = planned
    traj = res.trajectory
    k = len(traj.t) // 3
    start = Configuration(*traj.states[k])
    rest = Trajectory(traj.t[k:] - traj.t[k], traj.states[k:], traj.controls[k:])
    out = s.optimise_from(start, rest, VEH, PlannerConfig().optimiser_config().with_(refine=False))
    assert out.success, out.status
    assert np.allclose(out.trajectory.states[0], traj.states[k], atol=1e-6)
    assert np.allclose(out.trajectory.states[-1, :3], [10.0, 0.0, 0.0], atol=1e-6)


def test_window_between_two_states_of_the_plan(planned):
    s, res = planned
    traj = res.trajectory
    n = len(traj.t) - 1
    i, j = n // 4, (3 * n) // 4
    piece = Trajectory(
        traj.t[i : j + 1] - traj.t[i], traj.states[i : j + 1], traj.controls[i : j + 1]
    )
    cfg = PlannerConfig().optimiser_config().with_(n_fe=20, refine=False, fallback_solver=None)
    cfg = cfg.with_(tunnel=replace(cfg.tunnel, n_boxes=21))
    start = Configuration(
        *traj.states[i], a=float(traj.controls[i, 0]), omega=float(traj.controls[i, 1])
    )
    goal = Configuration(
        *traj.states[j], a=float(traj.controls[j, 0]), omega=float(traj.controls[j, 1])
    )
    sol = s.solve_window(start, goal, [piece], VEH, cfg)
    assert isinstance(sol, WindowSolution)
    assert sol.success, sol.status
    assert np.allclose(sol.trajectory.states[0], traj.states[i], atol=1e-6)
    assert np.allclose(sol.trajectory.states[-1], traj.states[j], atol=1e-5)
    assert len(sol.tunnels) > 0


def test_importing_the_session_does_not_import_casadi():
    code = (
        "import sys\n"
        "import planners.session as s\n"
        "assert 'casadi' not in sys.modules, 'casadi on import'\n"
        "from planners.tunnel_stage import OptimiserConfig\n"
        "assert s.OptimiserConfig is OptimiserConfig\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    with pytest.raises(AttributeError):
        session_module.no_such_name  # noqa: B018
