"""The time-free DAgger labeller: the plan point nearest the car, the tracking law there, the
same label for the same state at any time, the expert's own answer outside the tube."""

import math

import gymnasium as gym
import numpy as np
import pytest

import tunnelpark_gym  # noqa: F401  (registers the ids)
from tunnelpark_gym.expert import PlannerExpert, Reference
from tunnelpark_gym.learning.labeller import LabellerConfig, PlanFollowLabeller, interpolated, match


def _line_reference(n: int = 40, v: float = 1.0, dt: float = 0.1, stand: int = 0) -> Reference:
    """A straight reference along x at speed v after ``stand`` steps at rest at the origin."""
    xs = np.concatenate([np.zeros(stand), np.arange(n + 1 - stand) * v * dt])
    vs = np.concatenate([np.zeros(stand), np.full(n + 1 - stand, v)])
    states = np.zeros((n + 1, 5))
    states[:, 0], states[:, 3] = xs, vs
    controls = np.zeros((n, 2))
    gains = np.arange(n, dtype=float)[:, None, None] * np.ones((n, 2, 5))
    return Reference(None, 0.0, dt, states, controls, gains, (), "test")


def test_match_is_the_projection_on_the_reference():
    ref = _line_reference()
    cfg = LabellerConfig()
    # P at x = 1.23 m, 5 cm beside the line, at the reference's speed: 0.3 of the way 12 -> 13
    i, lam = match(ref, np.array([1.23, 0.05, 0.0, 1.0, 0.0]), 10, cfg)
    assert i == 12 and lam == pytest.approx(0.3, abs=1e-9)
    s, u, g = interpolated(ref, i, lam)
    assert s[0] == pytest.approx(1.23) and s[1] == 0.0
    assert np.allclose(g, 12.0)  # the gain of the nearer step, 12
    # only the window around the last match is searched: far ahead is out of reach
    i, _ = match(ref, np.array([3.9, 0.0, 0.0, 1.0, 0.0]), 0, cfg)
    assert i == cfg.ahead
    i, _ = match(ref, np.array([0.0, 0.0, 0.0, 1.0, 0.0]), 20, cfg)
    assert i == 20 - cfg.back


def test_a_standstill_matches_its_last_step():
    """The reference stands still for 6 steps, then moves: a car at rest there is matched to
    the last standing step (whose control moves on), not to the first (whose control is 0)."""
    ref = _line_reference(stand=6)
    i, lam = match(ref, np.zeros(5), 0, LabellerConfig())
    assert (i, lam) == (5, 0.0)


def test_config_rejects_bad_values():
    for bad in ({"back": -1}, {"ahead": 1.5}, {"tube_position": 0.0}, {"heading_weight": -1.0},
                {"speed_weight": math.nan}, {"back": True}):  # fmt: skip
        with pytest.raises(ValueError, match="LabellerConfig"):
            LabellerConfig(**bad)
    env = gym.make("TunnelPark-v0")
    with pytest.raises(ValueError, match="LabellerConfig"):
        PlanFollowLabeller(env, config={"back": 3})


@pytest.fixture(scope="module")
def prepared():
    PlannerExpert.prepare()


@pytest.mark.parametrize("family, seed", [("perpendicular", 11), ("parallel", 4)])
def test_on_the_plan_the_labels_are_the_experts(prepared, family, seed):
    """Driven by the clock's tracking law on the labeller's plan (the expert's "track"
    decision, written out here), the car is where the clock says: the labeller's label is that
    action (to the car's few mm of tracking error and the point between grid steps) wherever
    the reference moves; where it stands still the labeller does not wait out the clock. The
    car parks."""
    env = gym.make("TunnelPark-v0")
    base = env.unwrapped
    lab = PlanFollowLabeller(env)
    obs, _ = env.reset(seed=seed, options={"family": family})
    lab.predict(obs)
    ref = lab.expert.reference()
    diffs = []
    for _ in range(400):
        b, _ = lab.predict(obs)
        assert lab.info["decision"] == "follow"
        j = ref.index(base.time)
        err = base.state - ref.states[j]
        err[2] = (err[2] + math.pi) % (2 * math.pi) - math.pi
        a = base.control_to_action(ref.controls[j] - ref.gains[j] @ err)
        if np.abs(ref.states[j + 1] - ref.states[j]).max() > 0:
            diffs.append(np.abs(a - b).max())
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    assert info["is_success"]
    assert lab.expert.reference() is ref  # no re-solve: the car stayed on the plan
    diffs = np.array(diffs)
    assert len(diffs) > 30
    assert np.median(diffs) < 0.01 and np.percentile(diffs, 90) < 0.05


def test_the_same_state_gets_the_same_label_at_any_time(prepared):
    """A learner that waits at the start for 2 s: the expert's clock has run on (it re-solves
    or asks to catch up); the labeller's answer is the one it gave at t = 0."""
    env = gym.make("TunnelPark-v0")
    lab = PlanFollowLabeller(env)
    obs, _ = env.reset(seed=3, options={"family": "parallel"})
    first, _ = lab.predict(obs)
    ref = lab.expert.reference()
    assert np.abs(first).max() > 0.0  # the plan starts moving
    for _ in range(20):
        obs, *_ = env.step(np.zeros(2, np.float32))  # the car stays at rest where it started
    assert env.unwrapped.time == pytest.approx(2.0)
    later, _ = lab.predict(obs)
    assert lab.info["decision"] == "follow"
    np.testing.assert_allclose(later, first, atol=1e-6)
    # the expert by the clock: 2 s behind its plan, a different answer
    clock = ref.index(env.unwrapped.time)
    assert np.hypot(*(env.unwrapped.state[:2] - ref.states[clock, :2])) > 0.3


def test_outside_the_tube_the_expert_answers(prepared):
    env = gym.make("TunnelPark-v0")
    lab = PlanFollowLabeller(env, config=LabellerConfig(tube_position=0.05))
    obs, _ = env.reset(seed=3, options={"family": "perpendicular"})
    lab.predict(obs)
    for _ in range(15):  # full steer and throttle: off the plan
        obs, *_ = env.step(np.array([1.0, 1.0], np.float32))
    lab.predict(obs)
    assert lab.info["decision"] != "follow"
    assert lab.counts["expert"] == 1 and lab.counts["follow"] == 1


def test_replan_every_follows_a_plan_made_from_the_car(prepared):
    """``replan_every = 4``: the 5th label of the episode comes from a plan that starts at the
    car's state and time (the learner drove off the first one); between replans the plan is
    kept; a replan that fails leaves the followed plan as it was."""
    env = gym.make("TunnelPark-v0")
    base = env.unwrapped
    lab = PlanFollowLabeller(env, config=LabellerConfig(replan_every=4))
    obs, _ = env.reset(seed=3, options={"family": "perpendicular"})
    lab.predict(obs)
    first = lab.expert.reference()
    for k in range(4):  # a learner slower than the plan: half its throttle, no steering
        obs, *_ = env.step(np.array([0.3, 0.0], np.float32))
        lab.predict(obs)
        if k < 2:
            assert lab.expert.reference() is first
    new = lab.expert.reference()
    assert new is not first and lab.counts["replan"] == 1
    assert new.t0 == pytest.approx(base.time)
    np.testing.assert_allclose(new.states[0], base.state, atol=1e-6)
    assert lab.info["decision"] == "follow"
    # a replan that fails (the planner's failure stood in for) keeps the followed plan
    held = lab.expert.reference()
    tr = lab.expert._trackers[0]
    tr._new_episode, calls = (lambda *a: setattr(tr, "failed", True) or calls.append(a)), []
    for _ in range(4):
        obs, *_ = env.step(np.array([0.3, 0.0], np.float32))
        lab.predict(obs)
    assert len(calls) == 1 and lab.expert.reference() is held and not tr.failed
    assert lab.counts["replan"] == 1


def test_replan_every_rejects_bad_values():
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="replan_every"):
            LabellerConfig(replan_every=bad)


def _drive_then_stop(env, lab, obs, steps: int = 12):
    """Follow the labels for ``steps`` steps, then brake to a stop: the car stands where the
    plan moves on (a learner that stopped short)."""
    base = env.unwrapped
    for _ in range(steps):
        a, _ = lab.predict(obs)
        obs, *_ = env.step(a)
    assert abs(base.state[3]) > 0.3  # moving with the plan
    for _ in range(20):
        v = base.state[3]
        if abs(v) <= 0.02:
            break
        u0 = np.clip(-v / (base.dt * base.vehicle.a_max), -1.0, 1.0)  # brake to rest
        obs, *_ = env.step(np.array([u0, 0.0], np.float32))
    assert abs(base.state[3]) <= 0.05
    return obs


def _perpendicular_labeller(restart: bool):
    """``(env, its base env, a labeller with or without restart, first obs)`` of perpendicular
    scene 3."""
    env = gym.make("TunnelPark-v0")
    lab = PlanFollowLabeller(env, config=LabellerConfig(restart=restart))
    obs, _ = env.reset(seed=3, options={"family": "perpendicular"})
    return env, env.unwrapped, lab, obs


def test_restart_plans_afresh_where_the_car_stands_and_the_plan_moves(prepared):
    """``restart``: a car braked to rest on the plan's moving part gets the first control of a
    plan made from where it stands (which starts at rest and moves off), not the follow law of
    the old plan; without ``restart`` the old plan is kept."""
    labels = {}
    for restart in (False, True):
        env, base, lab, obs = _perpendicular_labeller(restart)
        lab.predict(obs)
        first = lab.expert.reference()
        obs = _drive_then_stop(env, lab, obs)
        assert lab.expert.reference() is first and lab.counts["restart"] == 0
        labels[restart], _ = lab.predict(obs)
        assert lab.info["decision"] == "follow"
        ref = lab.expert.reference()
        if not restart:
            assert ref is first
            continue
        assert ref is not first and lab.counts["restart"] == 1 and lab.counts["replan"] == 0
        assert ref.t0 == pytest.approx(base.time)
        np.testing.assert_allclose(ref.states[0], base.state, atol=1e-6)
        k = lab.info["reference_step"]  # the last step the new plan stands at the start
        assert np.abs(ref.states[: k + 1, 3]).max() < 1e-6 and abs(ref.states[k + 2, 3]) > 0
        err = base.state - ref.states[k]
        want = base.control_to_action(ref.controls[k] - ref.gains[k] @ err)
        np.testing.assert_allclose(labels[True], want, atol=1e-5)
        # the new plan moves off from rest the way its first control pushes
        moving = ref.states[np.abs(ref.states[:, 3]) > 0.05]
        assert np.sign(moving[0, 3]) == np.sign(labels[True][0])
        # standing at the new plan's start is no reason to plan again
        lab.predict(obs)
        assert lab.counts["restart"] == 1
    assert np.abs(labels[True] - labels[False]).max() > 0.05


def test_restart_plans_afresh_where_the_car_stands_unparked_at_the_plans_end(prepared):
    """``restart``: a car at rest 0.3 m to the side of the goal (aligned; outside the 0.25 m
    success tolerance, inside the tube) where the plan has only its standstill left gets the
    first control of a fresh plan from there (a manoeuvre to the goal); the old plan's follow
    law all but ignores the offset. No second plan while it stands at the new start."""
    labels = {}
    for restart in (False, True):
        env, base, lab, obs = _perpendicular_labeller(restart)
        goal = base.scenario.goal
        for _ in range(400):  # follow the labels to the goal
            a, _ = lab.predict(obs)
            obs, _, terminated, _, info = env.step(a)
            if terminated:
                break
        assert info["is_success"] and lab.counts["follow"] > 50  # parked on the first plan
        first, n0 = lab.expert.reference(), lab.counts["restart"]
        off = 0.3  # m to the left of the goal, aligned, at rest
        base._state = (
            goal.x - off * math.sin(goal.theta), goal.y + off * math.cos(goal.theta),
            goal.theta, 0.0, 0.0,
        )  # fmt: skip
        labels[restart], _ = lab.predict(obs)
        assert lab.info["decision"] == "follow"
        ref = lab.expert.reference()
        if not restart:
            assert ref is first
            continue
        assert ref is not first and lab.counts["restart"] == n0 + 1
        np.testing.assert_allclose(ref.states[0], base.state, atol=1e-6)
        assert np.abs(ref.states[:, 3]).max() > 0.3  # a manoeuvre, not a standstill
        end = ref.states[-1]
        assert math.hypot(end[0] - goal.x, end[1] - goal.y) < 0.05
        lab.predict(obs)  # standing at the new plan's start: no new plan
        assert lab.counts["restart"] == n0 + 1
    assert np.abs(labels[False]).max() < 0.15 < np.abs(labels[True]).max()


def test_restart_plans_afresh_outside_the_tube_and_backs_off_after_a_failure(prepared):
    """``restart``: off the tube the label follows a plan made from the car (not the expert's
    ladder of re-solves); when that plan fails the expert answers and no new plan is tried for
    ``back + ahead`` labels."""
    env = gym.make("TunnelPark-v0")
    base = env.unwrapped
    cfg = LabellerConfig(tube_position=0.05, restart=True, back=2, ahead=3)
    lab = PlanFollowLabeller(env, config=cfg)
    obs, _ = env.reset(seed=3, options={"family": "perpendicular"})
    lab.predict(obs)
    first = lab.expert.reference()
    for _ in range(8):  # half throttle, full steer: off the plan
        obs, *_ = env.step(np.array([0.5, 1.0], np.float32))
    lab.predict(obs)
    ref = lab.expert.reference()
    assert lab.info["decision"] == "follow" and lab.counts["restart"] == 1
    assert ref is not first and lab.counts["expert"] == 0
    np.testing.assert_allclose(ref.states[0], base.state, atol=1e-6)
    # the planner's failure stood in for: the expert answers, one try per back + ahead labels
    tr = lab.expert._trackers[0]
    tr._new_episode, calls = (lambda *a: setattr(tr, "failed", True) or calls.append(lab._n)), []
    for _ in range(3 * (cfg.back + cfg.ahead)):
        obs, *_ = env.step(np.array([-1.0, -1.0], np.float32))  # brake, reverse: off the plan
        lab.predict(obs)
    assert lab.counts["restart"] == 1 and lab.counts["expert"] >= len(calls)
    assert len(calls) >= 2 and min(np.diff(calls)) == cfg.back + cfg.ahead


def test_restart_must_be_a_bool():
    for bad in (1, "yes", None):
        with pytest.raises(ValueError, match="restart"):
            LabellerConfig(restart=bad)
