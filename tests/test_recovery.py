"""The expert's recover rung: braking, drivable Reeds-Shepp shots, their time course, the joints,
the reference that reuses its tail, and the rung answering a push the plan cannot absorb."""

import math

import numpy as np
import pytest

import tunnelpark_gym  # noqa: F401  (registers the ids)
from planners.datatypes import Configuration, Scenario, Trajectory
from planners.geometry import ObstacleMap, verify_trajectory
from planners.session import GridProfile, rs_batch
from planners.vehicle import VehicleParams
from tunnelpark_gym.expert import ExpertConfig, Reference
from tunnelpark_gym.expert import recovery as rc

VEH = VehicleParams()
PVEH = VehicleParams(a_max=3.2, omega_max=0.4)  # the expert's planning car (authority 0.8)


def test_brake_to_rest_is_the_analytic_stop():
    """Straight at 3 m/s: rest after v / a_max (to one step), after v^2 / (2 a_max) of travel
    (to the cut last step),
    every control within its bound, the steering at Omega_max towards its target."""
    out = rc.brake_to_rest([0.0, 0.0, 0.0, 3.0, 0.0], PVEH, 0.0, step=0.02)
    assert out.states[-1, 3] == 0.0
    assert out.duration == pytest.approx(3.0 / PVEH.a_max, abs=0.02 + 1e-9)
    # the last step's deceleration is cut (v ends at 0 exactly): at most a_max step^2 / 2 longer
    d = 9.0 / (2.0 * PVEH.a_max)
    assert d - 1e-9 <= out.states[-1, 0] <= d + 0.5 * PVEH.a_max * 0.02**2
    assert np.all(np.abs(out.controls[:, 0]) <= PVEH.a_max + 1e-9)
    back = rc.brake_to_rest([0.0, 0.0, 0.0, -2.0, 0.3], PVEH, -0.7, step=0.02)
    assert back.states[-1, 3] == 0.0 and back.states[-1, 0] < 0.0
    assert np.all(np.abs(back.controls[:, 1]) <= PVEH.omega_max + 1e-12)
    # the steer moved towards -0.7 at Omega_max for the whole stop
    assert back.states[-1, 4] == pytest.approx(0.3 - PVEH.omega_max * back.duration, abs=1e-9)
    assert rc.brake_to_rest([1.0, 2.0, 0.0, 0.0, 0.1], PVEH, 0.0) is None


def _shot(start, target, k=0):
    """The shortest Reeds-Shepp word from ``start`` to ``target`` at 0.9 Phi_max, drivable."""
    phi_arc = 0.9 * PVEH.phi_max
    batch = rs_batch(np.asarray(start), np.asarray([target]), PVEH.wheelbase / math.tan(phi_arc))
    tot = np.abs(batch.lengths[:, 0]).sum(axis=1)
    word = batch.path(int(np.argsort(np.where(np.isnan(tot), np.inf, tot))[k]), 0)
    lengths = np.array([g.length for g in word.segments])
    turns = np.array([int(g.turn) for g in word.segments], float)
    return word, lengths, turns, phi_arc


@pytest.mark.parametrize(
    "target", [(6.0, 3.0, 0.5), (-5.0, 4.0, 1.0), (4.0, -1.5, -0.4), (-3.0, -1.0, 0.3)]
)
def test_drivable_shot_ends_at_the_target_and_obeys_eq_1(target):
    start = np.array([0.0, 0.0, 0.0])
    word, lengths, turns, phi_arc = _shot(start, target)
    fit = rc.drivable_shot(start, target, lengths, turns, PVEH, phi_arc, 0.0, 0.0)
    assert fit is not None, word
    segs, fitted = fit
    assert np.all(np.sign(fitted) == np.sign(lengths))  # no segment changed its gear
    end = segs[-1][0][-1]
    assert np.allclose(end[:2], target[:2], atol=2e-4)
    assert abs((end[2] - target[2] + math.pi) % (2 * math.pi) - math.pi) < 2e-4
    # independent check of the poses: eq. (1) in the travel, the heading integrated with the
    # trapezoid rule and the position on a ten times finer grid from the same steer
    for (poses, phi, s), ln in zip(segs, fitted, strict=True):
        g = np.sign(ln)
        assert np.all(np.abs(phi) <= PVEH.phi_max + 1e-12)
        fine = np.linspace(s[0], s[-1], 10 * (len(s) - 1) + 1)
        kappa = np.tan(np.interp(fine, s, phi)) / PVEH.wheelbase
        dth = g * np.diff(fine) * 0.5 * (kappa[1:] + kappa[:-1])
        th = poses[0, 2] + np.concatenate([[0.0], np.cumsum(dth)])
        mid = 0.5 * (th[1:] + th[:-1])
        x = poses[0, 0] + np.sum(g * np.diff(fine) * np.cos(mid))
        y = poses[0, 1] + np.sum(g * np.diff(fine) * np.sin(mid))
        assert abs(th[-1] - poses[-1, 2]) < 1e-4
        assert np.hypot(x - poses[-1, 0], y - poses[-1, 1]) < 1e-3


def test_time_course_of_a_shot_keeps_every_bound_and_stops_at_gear_changes():
    start = np.array([0.0, 0.0, 0.0])
    target = (-5.0, 4.0, 1.0)  # a word with gear changes
    word, lengths, turns, phi_arc = _shot(start, target)
    assert word.n_cusps >= 1
    segs, fitted = rc.drivable_shot(start, target, lengths, turns, PVEH, phi_arc, 0.0, 0.0)
    traj = rc._timed(segs, fitted, 0.2, -0.3, PVEH, 0.0, 0.02)
    st, u = traj.states, traj.controls
    assert st[0, 3] == 0.0 and st[-1, 3] == pytest.approx(0.0, abs=1e-9)
    assert st[0, 4] == pytest.approx(0.2) and st[-1, 4] == pytest.approx(-0.3)
    assert np.all(np.abs(st[:, 3]) <= PVEH.v_max + 1e-9)
    assert np.all(np.abs(u[:-1, 0]) <= PVEH.a_max * 1.02)
    assert np.all(np.abs(u[:-1, 1]) <= PVEH.omega_max * 1.05)
    # the speed changes sign only through rest
    v = st[:, 3]
    flips = np.nonzero(np.sign(v[1:]) * np.sign(v[:-1]) < 0)[0]
    assert len(flips) == 0
    assert np.sum(np.diff(np.sign(v[np.abs(v) > 1e-9])) != 0) == word.n_cusps
    # positions follow from the speed and heading (midpoint rule on the 0.02 s samples)
    dt = np.diff(traj.t)
    th_mid = 0.5 * (st[1:, 2] + st[:-1, 2])
    v_mid = 0.5 * (v[1:] + v[:-1])
    step = np.stack([np.cos(th_mid), np.sin(th_mid)], -1) * (v_mid * dt)[:, None]
    drift = np.cumsum(step - np.diff(st[:, :2], axis=0), axis=0)
    assert np.max(np.hypot(*drift.T)) < 0.01


def test_time_course_reaches_a_moving_joint_at_its_speed():
    start = np.array([0.0, 0.0, 0.0])
    target = (8.0, 1.0, 0.3)
    word, lengths, turns, phi_arc = _shot(start, target)
    assert word.n_cusps == 0
    phi_end = 0.8 * turns[-1] * phi_arc  # the joint's steer: a ramp at Omega_max / 1.5 m/s
    fit = rc.drivable_shot(start, target, lengths, turns, PVEH, phi_arc, phi_end, 1.5)
    assert fit is not None, word
    traj = rc._timed(*fit, 0.0, phi_end, PVEH, 1.5, 0.02)
    assert traj.states[-1, 3] == pytest.approx(1.5, abs=0.02)
    assert traj.states[-1, 4] == pytest.approx(phi_end, abs=1e-9)
    # at the joint the steering rate it needs is within Omega_max at that speed
    assert np.all(np.abs(traj.controls[:-1, 1]) <= PVEH.omega_max * 1.05)


def test_grid_profile_end_speeds():
    """Constant limit 2 m/s over 10 m: reaches v_end = 1.5 exactly; v_end above what 0.5 m
    allows from rest is cut to sqrt(2 a d)."""
    nodes = np.linspace(0.0, 10.0, 1001)
    prof = GridProfile.build(nodes, np.full(nodes.shape, 2.0), 3.2, v_end=1.5)
    assert prof.speeds[0] == 0.0 and prof.speeds[-1] == pytest.approx(1.5)
    short = GridProfile.build(np.linspace(0, 0.5, 101), np.full(101, 3.0), 3.2, v_end=3.0)
    assert short.speeds[-1] == pytest.approx(math.sqrt(2 * 3.2 * 0.5), rel=1e-9)
    with pytest.raises(ValueError, match="v_end"):
        GridProfile.build(nodes, np.full(nodes.shape, 2.0), 3.2, v_end=-1.0)


def test_joint_steps_hold_the_gear_changes_and_the_end():
    t = np.arange(0.0, 8.0 + 1e-9, 0.1)
    v = np.where(t < 4.0, np.sin(np.pi * t / 4.0), -np.sin(np.pi * (t - 4.0) / 4.0))
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * 0.1)])
    st = np.zeros((len(t) + 20, 5))
    st[: len(t), 0], st[: len(t), 3] = x, v
    st[len(t) :] = st[len(t) - 1]  # the goal hold
    steps = rc.joint_steps(st, 5, 0.5)
    assert steps[0] == 5 and steps[-1] == len(t) - 1
    assert 40 in steps  # the gear change at t = 4 s
    travel = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(x)))])
    gaps = np.diff(travel[steps])
    assert np.all(gaps < 0.5 + 0.31 + 1e-9)  # about spacing apart (one step of travel more)


def test_tail_reference_reuses_the_gains_of_the_whole():
    """A reference built from a head and the tail of another has exactly the gains the
    Riccati recursion over the whole gives (the tail's cost-to-go starts the head's)."""
    t = np.linspace(0.0, 6.0, 61)
    v = 1.5 * np.sin(np.pi * t / 6.0)
    th = 0.1 * t
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * np.cos(th[:-1]) * 0.1)])
    y = np.concatenate([[0.0], np.cumsum(v[:-1] * np.sin(th[:-1]) * 0.1)])
    phi = np.full_like(t, math.atan(0.1 * VEH.wheelbase / 1.5))
    traj = Trajectory(t, np.column_stack([x, y, th, v, phi]), np.zeros((len(t), 2)))
    cfg = ExpertConfig()
    whole = Reference.build(traj, 0.0, 0.1, VEH, cfg)
    j = 25
    part = Reference.from_states(traj, 0.0, 0.1, whole.states[: j + 1], VEH, cfg, tail=(whole, j))
    np.testing.assert_allclose(part.states, whole.states)
    np.testing.assert_allclose(part.controls, whole.controls)
    np.testing.assert_allclose(part.gains, whole.gains, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(part.cost_to_go, whole.cost_to_go, rtol=1e-9, atol=1e-6)


def _open_scenario():
    # an open lot with one wall ahead of a car moving at 2.5 m/s; the goal is behind it
    wall = np.array([[12.0, -6.0], [13.0, -6.0], [13.0, 6.0], [12.0, 6.0]])
    return Scenario(
        start=Configuration(0.0, 0.0, 0.0),
        goal=Configuration(-6.0, 3.0, math.pi),
        obstacles=(wall,),
        region=(-15.0, -10.0, 15.0, 10.0),
    )


def test_recovery_shots_are_clear_and_join_the_reference():
    scen = _open_scenario()
    omap = ObstacleMap(scen)
    # a reference: straight ahead from (4, 2) heading pi at 1 m/s, then rest
    n = 60
    st = np.zeros((n + 20, 5))
    st[:n, 0] = 4.0 - np.arange(n) * 0.1
    st[:n, 1] = 2.0
    st[:n, 2] = math.pi
    st[: n - 1, 3] = 1.0
    st[n:] = st[n - 1]
    steps = rc.joint_steps(st, 0, 0.7)
    travel = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(st[:, :2], axis=0).T))])
    state = np.array([2.0, 0.0, 0.0, 2.5, 0.4])  # moving away from the reference, turning
    shots = list(rc.recovery_shots(state, st[steps], travel[steps[-1]] - travel[steps], omap, PVEH))
    assert shots
    for shot in shots:
        tr = shot.trajectory
        assert np.allclose(tr.states[0], state)
        joint = st[steps[shot.joint]]
        assert np.allclose(tr.states[-1, :2], joint[:2], atol=1e-3)
        assert tr.states[-1, 3] == pytest.approx(joint[3], abs=0.02)
        assert verify_trajectory(tr, omap, VEH, max_step=0.02).ok
        assert np.all(np.abs(tr.states[:, 3]) <= PVEH.v_max + 1e-9)
        # it stops first: the speed never grows before it reaches rest
        v = np.abs(tr.states[:, 3])
        k0 = int(np.argmax(v == 0.0))
        assert np.all(np.diff(v[: k0 + 1]) <= 1e-12)


def test_recovery_config_is_validated():
    for bad in (
        {"margin": -0.1},
        {"steer_fraction": 0.0},
        {"steer_slope": 0.0},
        {"tries": 0},
        {"chunk": 1.5},
    ):
        with pytest.raises(ValueError, match=next(iter(bad))):
            rc.RecoveryConfig(**bad)
    with pytest.raises(ValueError, match="recovery"):
        ExpertConfig(recovery={"margin": 0.1})


@pytest.mark.parametrize("family,seed", [("perpendicular", 4), ("perpendicular", 13)])
def test_recover_rung_answers_a_push_the_plan_cannot_absorb(family, seed):
    """Pushed at speed into a full-lock turn (the expert benchmark's push), the plan has no
    continuation; the recover rung answers without an optimiser and the car still parks."""
    from experiments.bench_expert import _init, push_episode

    state = _init(0.5)
    res = push_episode(state, (family, seed, 15, 4, 0.5))
    assert "recover" in res["rungs"]
    assert not {"window", "remaining", "full", "failed"} & set(res["rungs"])
    assert res["outcome"] == "success"


def test_a_car_that_cannot_stop_clear_skips_the_optimiser_rungs():
    """3 m/s straight at an obstacle 0.6 m ahead of the bumper: every braking manoeuvre hits
    (the stop needs 1.4 m), the recover rung says so and the optimiser rungs are skipped
    (unless solve_when_doomed); the cheap rungs were tried first."""
    import gymnasium as gym

    from tunnelpark_gym.expert import PlannerExpert

    env = gym.make("TunnelPark-v0", family="perpendicular")
    expert = PlannerExpert(env)
    obs, _ = env.reset(seed=5)
    expert.predict(obs)
    tr = expert._trackers[0]
    scen = env.unwrapped.scenario
    poly = max(scen.obstacles, key=lambda p: np.ptp(p[:, 0]) * np.ptp(p[:, 1]))
    cx, cy = poly.mean(axis=0)
    front = VEH.wheelbase + VEH.front_hang
    x0 = poly[:, 0].min() - 0.6 - front  # the bumper 0.6 m short of the obstacle's left side
    state = np.array([x0, cy, 0.0, 3.0, 0.0])
    assert not rc.clear_stops(state, ObstacleMap(scen), PVEH)
    assert tr.replan(state, float(env.unwrapped.time)) is None
    outcomes = dict((r, w) for r, w, _ in tr.attempts)
    assert outcomes["recover"] == "cannot stop clear"
    assert all(outcomes[r].startswith("skipped") for r in ("window", "remaining", "full"))
    assert "keep" in outcomes and "rejoin" in outcomes
