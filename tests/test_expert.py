"""The planner expert: parking closed loop, recovery from off-plan states, its linear algebra and
reference against analytic answers, failure reporting, configuration checks."""

import math
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import tunnelpark_gym  # noqa: F401  (registers the ids)
from planners.datatypes import Configuration, Scenario, Trajectory
from planners.kinematics import rk4_step
from planners.pipeline import PlannerConfig
from planners.vehicle import VehicleParams
from tunnelpark_gym.dynamics import integrate_control
from tunnelpark_gym.expert import (
    DECISIONS,
    ExpertConfig,
    PlannerExpert,
    Reference,
    executable_reference,
    linearise,
    lqr_gains,
    time_scaled,
)

VEH = VehicleParams()


def drive(env, expert, seed, disturb=None, max_steps=600):
    """Run one episode; ``disturb(k)`` may return an action that replaces the expert's."""
    obs, info = env.reset(seed=seed)
    decisions = []
    for k in range(max_steps):
        action, _ = expert.predict(obs)
        decisions.append(expert.info["decision"])
        if expert.info["expert_failed"]:
            return "expert_failure", decisions, info
        if disturb is not None and (d := disturb(k)) is not None:
            action = d
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            break
    outcome = "success" if info["is_success"] else ("collision" if info["collision"] else "timeout")
    return outcome, decisions, info


@pytest.fixture(scope="module", autouse=True)
def _solvers():
    PlannerExpert.prepare()


@pytest.mark.parametrize("family,seed", [("parallel", 3), ("perpendicular", 5)])
def test_expert_parks(family, seed):
    env = gym.make("TunnelPark-v0", family=family)
    expert = PlannerExpert(env)
    errs = []
    obs, _ = env.reset(seed=seed)
    while True:
        action, state = expert.predict(obs)
        assert state is None and action.shape == (2,) and action.dtype == np.float32
        assert np.all(np.abs(action) <= 1.0)
        errs.append(expert.info["tracking_error"])
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            break
    assert info["is_success"], info
    assert expert.info["plan_status"] == "ok"
    assert expert.info["predicted_safe"]
    # parked within the env's tolerances and close to the plan all along
    assert info["distance"] <= 0.25 and abs(info["heading_error"]) <= 0.1
    assert np.mean(errs) < 0.10
    # the plan's duration is what the car took (to the control period and the hold)
    tf = expert.info["planned_tf"]
    assert tf - 0.5 <= info["t"] <= tf + 1.0


def test_expert_recovers_from_a_push():
    """A DAgger-like query: the car is driven off the plan for a while, then the expert has to
    answer from where it is; it notices (a check or a re-solve) and still parks."""
    env = gym.make("TunnelPark-v0", family="perpendicular")
    expert = PlannerExpert(env)

    def push(k):  # full steering and throttle for 0.6 s, one second into the episode
        return np.array([1.0, 1.0], np.float32) if 10 <= k < 16 else None

    outcome, decisions, info = drive(env, expert, seed=5, disturb=push)
    assert outcome == "success", (outcome, info)
    after = decisions[10:]
    assert "replan" in after or "check" in after
    assert set(decisions) <= set(DECISIONS)


def test_expert_answers_from_an_off_plan_start():
    """Reset at a start the scenario does not have: the expert plans from the actual state."""
    env = gym.make("TunnelPark-v0", family="parallel")
    obs, _ = env.reset(seed=3)
    scen = env.unwrapped.scenario
    start = scen.start.state.copy()
    start[0] += 1.0
    start[2] += 0.1
    obs, _ = env.reset(seed=3, options={"scenario": scen, "start": start[:3]})
    expert = PlannerExpert(env)
    expert.predict(obs)
    ref = expert.reference()
    assert np.allclose(ref.trajectory.states[0, :3], start[:3])
    for _ in range(600):
        action, _ = expert.predict(obs)
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            break
    assert info["is_success"]


def test_explicit_replan_keeps_a_verified_plan():
    env = gym.make("TunnelPark-v0", family="perpendicular")
    expert = PlannerExpert(env)
    obs, _ = env.reset(seed=5)
    for _ in range(12):
        action, _ = expert.predict(obs)
        obs, *_ = env.step(action)
    rung = expert.replan()
    assert rung in ("window", "remaining", "full")
    ref = expert.reference()
    assert ref.source == rung
    # the new plan starts where the car is, at the env's clock
    assert np.allclose(ref.trajectory.states[0], env.unwrapped.state, atol=1e-6)
    assert ref.t0 == pytest.approx(env.unwrapped.time)


def _boxed_in_goal():
    walls = (
        np.array([[8.0, -3.0], [16.0, -3.0], [16.0, -2.5], [8.0, -2.5]]),
        np.array([[8.0, 2.5], [16.0, 2.5], [16.0, 3.0], [8.0, 3.0]]),
        np.array([[8.0, -2.5], [8.5, -2.5], [8.5, 2.5], [8.0, 2.5]]),
        np.array([[15.5, -2.5], [16.0, -2.5], [16.0, 2.5], [15.5, 2.5]]),
    )
    return Scenario(
        Configuration(0.0, 0.0, 0.0), Configuration(10.0, 0.0, 0.0), walls, (-8, -10, 24, 10)
    )


def test_failed_plan_is_reported_not_hidden():
    env = gym.make("TunnelPark-v0", family="parallel")
    cfg = ExpertConfig(planner=PlannerConfig(time_budget=1.0))
    expert = PlannerExpert(env, cfg)
    # moving at 1 m/s, to see it brake
    obs, _ = env.reset(options={"scenario": _boxed_in_goal(), "start": [0.0, 0.0, 0.0, 1.0, 0.0]})
    action, _ = expert.predict(obs)
    info = expert.info
    assert info["expert_failed"] and info["decision"] == "failed"
    assert info["plan_status"] != "ok" and info["plan_status_code"] >= 0
    assert not expert.plan_result().success
    # it brakes: a = -v / dt clipped to a_max (-1 normalised), no steering
    assert action[0] == pytest.approx(-1.0) and action[1] == 0.0


def test_new_episode_is_noticed():
    env = gym.make("TunnelPark-v0", family="angled")
    expert = PlannerExpert(env)
    obs, _ = env.reset(seed=1)
    expert.predict(obs)
    first = expert.plan_result()
    assert expert.info["decision"] == "plan"
    obs, _ = env.reset(seed=2)
    expert.predict(obs)
    assert expert.info["decision"] == "plan" and expert.plan_result() is not first
    # the same query twice gives the same action without deciding again
    a1, _ = expert.predict(obs)
    a2, _ = expert.predict(obs)
    assert np.array_equal(a1, a2)


def test_batched_predict_over_a_vector_env():
    envs = gym.vector.SyncVectorEnv(
        [lambda: gym.make("TunnelPark-v0", family="angled", difficulty=0.0) for _ in range(2)]
    )
    expert = PlannerExpert(envs)
    obs, _ = envs.reset(seed=[4, 5])
    actions, _ = expert.predict(obs)
    assert actions.shape == (2, 2)
    assert [i["decision"] for i in expert.infos] == ["plan", "plan"]
    with pytest.raises(ValueError):
        expert.predict(obs[0])  # one observation for two envs


def test_overlay_is_drawn():
    env = gym.make("TunnelPark-v0", family="angled", render_mode="rgb_array")
    obs, _ = env.reset(seed=1)
    bare = env.render()
    expert = PlannerExpert(env)
    expert.predict(obs)
    drawn = env.render()
    assert bare.shape == drawn.shape and np.any(bare != drawn)


def test_importing_the_env_does_not_import_the_expert():
    code = (
        "import sys, gymnasium as gym, tunnelpark_gym\n"
        "env = gym.make('TunnelPark-v0'); env.reset(seed=0)\n"
        "assert 'tunnelpark_gym.expert' not in sys.modules\n"
        "assert 'casadi' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_importing_the_expert_does_not_import_casadi_or_torch():
    """CasADi comes with the first solve's settings (inside planners.optim), torch never."""
    code = (
        "import sys, tunnelpark_gym.expert\n"
        "from tunnelpark_gym.expert import PlannerExpert, ExpertConfig, Reference\n"
        "assert 'casadi' not in sys.modules, 'casadi imported'\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# ------------------------------------------------------------------------------ analytics
def test_linearise_matches_the_analytic_jacobian_of_straight_driving():
    """At theta = 0, phi = 0, v, zero controls, RK4 integrates eq. (1) exactly (polynomials of
    degree <= 2 in t): dx/dv = dt, dy/dtheta = v dt, dy/dphi = v^2 dt^2 / (2 L), dtheta/dphi =
    v dt / L, dtheta/domega = v dt^2 / (2 L), dy/domega = v^2 dt^3 / (6 L)."""
    v, dt, L = 1.7, 0.1, VEH.wheelbase
    A, B = linearise(np.array([[0.0, 0.0, 0.0, v, 0.0]]), np.zeros((1, 2)), dt, L)
    A, B = A[0], B[0]
    assert A[0, 3] == pytest.approx(dt, rel=1e-6)
    assert A[1, 2] == pytest.approx(v * dt, rel=1e-6)
    assert A[1, 4] == pytest.approx(v**2 * dt**2 / (2 * L), rel=1e-5)
    assert A[2, 4] == pytest.approx(v * dt / L, rel=1e-6)
    assert B[2, 1] == pytest.approx(v * dt**2 / (2 * L), rel=1e-5)
    assert B[1, 1] == pytest.approx(v**2 * dt**3 / (6 * L), rel=1e-4)
    assert B[3, 0] == pytest.approx(dt, rel=1e-6) and B[0, 0] == pytest.approx(dt**2 / 2, rel=1e-5)
    # and agrees with a finite difference of the step itself
    s = np.array([1.0, 2.0, 0.4, -1.2, 0.3])
    u = np.array([0.5, -0.2])
    A2, _ = linearise(s[None], u[None], dt, L)
    e = np.array([0, 0, 1e-4, 0, 0])
    fd = (rk4_step(s + e, u, dt, L) - rk4_step(s - e, u, dt, L)) / 2e-4
    assert np.allclose(A2[0][:, 2], fd, atol=1e-7)


def test_lqr_gains_converge_to_the_riccati_solution():
    scipy = pytest.importorskip("scipy.linalg")
    rng = np.random.default_rng(0)
    a = np.eye(3) + 0.1 * rng.normal(size=(3, 3))
    b = rng.normal(size=(3, 2))
    q = np.diag([1.0, 2.0, 3.0])
    r = np.diag([0.5, 1.5])
    m = 400
    K = lqr_gains(np.repeat(a[None], m, 0), np.repeat(b[None], m, 0), q, r, q)
    P = scipy.solve_discrete_are(a, b, q, r)
    k_inf = np.linalg.solve(r + b.T @ P @ b, b.T @ P @ a)
    assert np.allclose(K[0], k_inf, atol=1e-8)
    # the last gain is the one-step answer with the terminal weight
    assert np.allclose(K[-1], np.linalg.solve(r + b.T @ q @ b, b.T @ q @ a))


def _euler_straight(a=2.0, n=30, dt=0.15):
    """An explicit-Euler plan along x: accelerate then brake at |a| (v_k = a k dt ...)."""
    v = np.concatenate([a * dt * np.arange(n // 2 + 1), a * dt * np.arange(n // 2 - 1, -1, -1)])
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * dt)])
    states = np.zeros((n + 1, 5))
    states[:, 0] = x
    states[:, 3] = v
    acc = np.append(np.diff(v) / dt, 0.0)
    return Trajectory(np.arange(n + 1) * dt, states, np.column_stack([acc, np.zeros(n + 1)]))


def test_executable_reference_is_what_the_car_does():
    """Straight Euler plan: the reference speed is v_k at the element midpoints, so the car that
    follows the feed-forward alone (v exact) is where the Euler nodes are to O(a dt^2): at the
    nodes it is a dt^2 / 8 ahead (v(t) = a (t - dt/2) gives a (t_k - dt/2)^2 / 2, Euler
    a dt^2 k (k - 1) / 2), plus a dt_env^2 / 8 as the reference's kink at dt/2 falls midway between
    two control steps; speeds read at the nodes would put it v_k dt / 2 ahead instead."""
    a, dt = 1.0, 0.15  # v stays below v_max (3 m/s)
    plan = _euler_straight(a=a, dt=dt)
    ref = Reference.build(plan, 0.0, 0.05, VEH, ExpertConfig(feedback="none"))
    x = np.zeros(5)
    xs = [x]
    for j in range(ref.n_steps):
        x = np.array(integrate_control(x, *ref.controls[j], 0.05, VEH))
        xs.append(x)
    xs = np.array(xs)
    # at the plan's node times, during the acceleration
    for k in range(2, 15):
        j = int(round(k * dt / 0.05))
        lead = xs[j, 0] - plan.x[k]
        assert lead == pytest.approx(a * dt**2 / 8 + a * 0.05**2 / 8, abs=1e-9)
        assert lead < 0.1 * plan.v[k] * dt / 2 or k < 3
    assert np.allclose(xs[:, 3], ref.states[:, 3], atol=1e-9)  # v is exact
    # the node variant keeps the plan's poses in time
    nodes = executable_reference(plan, plan.t, "nodes")
    assert np.allclose(nodes[:, 0], plan.x)


def test_feedback_holds_the_car_on_a_curved_plan():
    """An Euler circle at full speed: open loop the car drifts off, LQR keeps it within cm."""
    n, dt, v, phi = 60, 0.1, 2.5, 0.4
    st = np.zeros((n + 1, 5))
    st[:, 3] = v
    st[:, 4] = phi
    st[0, 3] = v
    for k in range(n):
        st[k + 1, :3] = st[k, :3] + dt * np.array(
            [v * math.cos(st[k, 2]), v * math.sin(st[k, 2]), v * math.tan(phi) / VEH.wheelbase]
        )
    plan = Trajectory(np.arange(n + 1) * dt, st, np.zeros((n + 1, 2)))

    def run(feedback):
        ref = Reference.build(plan, 0.0, 0.1, VEH, ExpertConfig(feedback=feedback, hold=0.5))
        x = ref.states[0].copy()
        worst = 0.0
        for j in range(int(n * dt / 0.1)):
            e = x - ref.states[j]
            e[2] = (e[2] + math.pi) % (2 * math.pi) - math.pi
            u = ref.controls[j] - (ref.gains[j] @ e if ref.gains is not None else 0.0)
            u = np.clip(u, [-VEH.a_max, -VEH.omega_max], [VEH.a_max, VEH.omega_max])
            x = np.array(integrate_control(x, *u, 0.1, VEH))
            worst = max(worst, math.hypot(*(x[:2] - ref.states[j + 1, :2])))
        return worst

    assert run("lqr") < 0.03
    assert run("none") > 3 * run("lqr")


def test_config_is_validated():
    with pytest.raises(ValueError, match="feedback"):
        ExpertConfig(feedback="pid")
    with pytest.raises(ValueError, match="q_position"):
        ExpertConfig(q_position=-1.0)
    with pytest.raises(ValueError, match="authority"):
        ExpertConfig(authority=1.5)
    with pytest.raises(ValueError, match="rungs"):
        ExpertConfig(rungs=("window", "teleport"))
    with pytest.raises(ValueError, match="references"):
        ExpertConfig(references=())
    with pytest.raises(ValueError, match="window_elements"):
        ExpertConfig(window_elements=(1,))
    with pytest.raises(ValueError, match="planner"):
        ExpertConfig(planner={"time_budget": 3})
    with pytest.raises(ValueError, match="slow_factors"):
        ExpertConfig(slow_factors=(0.8, 1.2))
    with pytest.raises(ValueError, match="rejoin_candidates"):
        ExpertConfig(rejoin_candidates=0)
    with pytest.raises(ValueError, match="certified_tolerance"):
        ExpertConfig(certified_tolerance=-1e-3)
    with pytest.raises(ValueError):
        PlannerExpert(object())
    cfg = ExpertConfig()
    assert cfg.planning_vehicle(VEH).omega_max == pytest.approx(0.8 * VEH.omega_max)
    assert cfg.retry_planner.optimiser.n_fe == 2 * cfg.optimiser.n_fe
    assert cfg.window_optimiser(2.5).n_fe == 20 and cfg.window_optimiser(5.0).n_fe == 40


# ------------------------------------------------------------------ certified (OCP-free) rungs
def _expert_at(family, seed, steps):
    env = gym.make("TunnelPark-v0", family=family)
    expert = PlannerExpert(env)
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        action, _ = expert.predict(obs)
        obs, *_ = env.step(action)
    expert.predict(obs)
    return env, expert, expert._trackers[0]


def test_time_scaled_plan_keeps_path_and_euler_consistency():
    """Driving an Euler plan kappa times as fast: same nodes (x, y, theta, phi), times / kappa,
    v * kappa, a * kappa^2, omega * kappa, and the Euler equations still hold exactly."""
    from planners.optim.common import euler_defects

    n, dt = 40, 0.15
    st = np.zeros((n + 1, 5))
    u = np.zeros((n + 1, 2))
    u[:n, 0] = 0.5
    u[:n, 1] = 0.2
    for k in range(n):
        x, y, th, v, phi = st[k]
        st[k + 1] = st[k] + dt * np.array(
            [
                v * math.cos(th),
                v * math.sin(th),
                v * math.tan(phi) / VEH.wheelbase,
                u[k, 0],
                u[k, 1],
            ]
        )
    plan = Trajectory(np.arange(n + 1) * dt, st, u)
    assert np.abs(euler_defects(plan, VEH.wheelbase)).max() < 1e-12
    for kappa in (0.8, 0.5):
        piece, tau0 = time_scaled(plan, 1.0, kappa)
        k0 = int(1.0 // dt)
        assert tau0 == pytest.approx(plan.t[k0])
        assert np.allclose(piece.t, (plan.t[k0:] - plan.t[k0]) / kappa)
        assert np.allclose(piece.states[:, [0, 1, 2, 4]], st[k0:, [0, 1, 2, 4]])
        assert np.allclose(piece.v, kappa * st[k0:, 3])
        assert np.allclose(piece.controls, u[k0:] * [kappa**2, kappa])
        assert np.abs(euler_defects(piece, VEH.wheelbase)).max() < 1e-12
    with pytest.raises(ValueError, match="kappa"):
        time_scaled(plan, 0.0, 0.0)


def test_rejoin_retimes_the_plan_to_where_the_car_is():
    """A car standing on the plan's reference 0.8 s ahead of the clock: the keep rung's loop
    would chase the clock; the rejoin rung shifts the plan's clock by those 8 control periods
    (the same reference arrays) and certifies the closed loop from there."""
    env, expert, tr = _expert_at("parallel", 3, 10)
    t = float(env.unwrapped.time)
    ref = tr.ref
    j = ref.index(t)
    state = ref.states[j + 8].copy()
    assert tr.rejoin_steps(state, t)[0] == j + 8
    rung = tr.replan(state, t, ("rejoin",))
    assert rung == "rejoin"
    new = tr.ref
    assert new.source == "rejoin" and new.index(t) == j + 8
    assert new.t0 == pytest.approx(ref.t0 - 8 * ref.dt)
    assert new.states is ref.states and new.gains is ref.gains
    assert tr.predicted_safe and tr.on_certified(state, t)


def test_slow_rung_drives_the_same_path_slower():
    env, expert, tr = _expert_at("perpendicular", 5, 10)
    t = float(env.unwrapped.time)
    old = tr.ref
    state = env.unwrapped.state
    rung = tr.replan(state, t, ("slow",))
    assert rung == "slow"
    new = tr.ref
    kappa = expert.config.slow_factors[0]
    assert new.source == "slow"
    # the path is the plan's (its nodes from a little before the car on), the speeds scaled
    tail = old.trajectory.states[-5:, :3]
    assert np.allclose(new.trajectory.states[-5:, :3], tail)
    assert np.abs(new.trajectory.v).max() == pytest.approx(
        kappa * np.abs(old.trajectory.v[old.trajectory.t >= new.trajectory.t[0]]).max(), rel=1e-9
    )
    assert new.trajectory.duration > old.trajectory.duration - (t - old.t0)


def test_accepted_prediction_is_what_the_env_does():
    """After a push the expert accepts a closed-loop prediction (a check or a certified rung);
    the env then reproduces it step for step, so no further check or re-solve is made."""
    env = gym.make("TunnelPark-v0", family="perpendicular")
    expert = PlannerExpert(env)
    obs, _ = env.reset(seed=2)
    rng = np.random.default_rng(0)
    after = []
    accepted_at = first = None
    for k in range(400):
        action, _ = expert.predict(obs)
        tr = expert._trackers[0]
        if k == 0:
            first = tr.certified  # the first plan's own prediction
        if 15 <= k < 19:
            action = rng.uniform(-0.5, 0.5, 2).astype(np.float32)
        elif k >= 19 and accepted_at is None and tr.certified is not first:
            assert expert.info["decision"] in ("check", "replan")
            accepted_at = k
        if accepted_at is not None and k > accepted_at:
            after.append(expert.info["decision"])
            t0, pred = tr.certified
            i = int(round((env.unwrapped.time - t0) / env.unwrapped.dt))
            assert np.allclose(env.unwrapped.state, pred[i], atol=1e-4)
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            break
    assert info["is_success"]
    assert accepted_at is not None and after and set(after) == {"track"}


def test_replan_rungs_are_checked():
    env, expert, tr = _expert_at("parallel", 3, 3)
    with pytest.raises(ValueError, match="rungs"):
        expert.replan(rungs=("teleport",))
    assert expert.replan(rungs=("keep",)) == "keep"
    assert expert.rung_counts()["keep"] == 1


def test_dense_retry_reuses_the_coarse_stage(monkeypatch):
    """The dense retry optimises the first plan's own Traj_P again (twice the elements,
    retry_margin of clearance) without searching the hybrid A* path again."""
    from planners import coarse as hybrid_astar
    from planners.geometry import ObstacleMap, verify_trajectory

    env = gym.make("TunnelPark-v0", family="parallel")
    obs, _ = env.reset(seed=3)
    expert = PlannerExpert(env)
    expert.predict(obs)
    tr = expert._trackers[0]
    first = tr.result
    assert first.success and first.coarse is not None

    def no_search(*args, **kwargs):
        raise AssertionError("the hybrid A* search ran again")

    monkeypatch.setattr(hybrid_astar.HybridAStar, "search", no_search)
    scen = env.unwrapped.scenario
    dense = tr._dense_retry(scen, first)
    cfg = expert.config
    assert dense.success
    assert len(dense.trajectory) >= 2 * cfg.optimiser.n_fe + 1
    assert np.allclose(dense.trajectory.states[0, :3], scen.start.state[:3], atol=1e-6)
    assert np.allclose(dense.trajectory.states[-1, :3], scen.goal.state[:3], atol=1e-6)
    rep = verify_trajectory(
        dense.trajectory,
        ObstacleMap(scen),
        env.unwrapped.vehicle,
        margin=cfg.retry_planner.optimiser.verify_margin,
    )
    assert rep.ok
    assert dense.times["total"] == pytest.approx(first.times["total"] + dense.times["dense_retry"])


# ------------------------------------------------------------------ window rung
def test_window_elements_never_longer_than_the_plans():
    cfg = ExpertConfig()
    assert cfg.window_optimiser(2.5).n_fe == 20
    # the plan's elements are shorter than window_element_time: the window follows them
    assert cfg.window_optimiser(2.5, element_time=0.08).n_fe == 40
    assert cfg.window_optimiser(1.5, element_time=0.08).n_fe == 20
    assert cfg.window_optimiser(2.5, element_time=0.5).n_fe == 20


@pytest.mark.parametrize(
    "family,seed,adopted", [("perpendicular", 4, True), ("perpendicular", 8, False)]
)
def test_window_from_an_on_plan_state_succeeds(family, seed, adopted):
    """From a state on the plan (a minimum-time plan, its controls at their bounds) the window
    OCP is feasible: its trajectory starts at the car's state, ends where the plan ends, is
    collision-free for the real car; where the tracker's closed loop on it parks clear it is
    adopted (seed 8: the exact check of that loop refuses it, and the expert goes on)."""
    from planners.geometry import verify_trajectory

    env, expert, tr = _expert_at(family, seed, 16)
    state, t = env.unwrapped.state.copy(), float(env.unwrapped.time)
    plan = tr.ref.trajectory
    assert np.hypot(*(state[:2] - tr.ref.states[tr.ref.index(t), :2])) < 0.03  # on the plan
    u0 = tr._first_control(state, tr.ref.controls[tr.ref.index(t)])
    out = tr._window(state, t, u0)
    assert not isinstance(out, str), out
    traj, tunnels = out
    assert np.allclose(traj.states[0], state, atol=1e-6)
    assert verify_trajectory(traj, tr.omap, env.unwrapped.vehicle, max_step=0.05).ok
    # the joined trajectory ends where the plan ends (the rest of the plan is kept)
    assert np.allclose(traj.states[-1], plan.states[-1], atol=1e-6)
    # adopted only when its predicted closed loop parks clear
    assert (tr._commit(traj, t, tunnels, "window", state) is None) == adopted
    assert (tr.ref.source == "window") == adopted


# ------------------------------------------------------------------ first-plan margins
def test_plan_margins_validate_and_set_the_clearance():
    for bad in ((), (-0.1,), (math.nan,), (True,)):
        with pytest.raises(ValueError, match="plan_margins"):
            ExpertConfig(plan_margins=bad)
    cfg = ExpertConfig(plan_margins=[0.1, 0])
    assert cfg.plan_margins == (0.1, 0.0)
    assert cfg.planner_for_margin(0.0) is cfg.planner
    opt = cfg.planner_for_margin(0.1).optimiser
    assert opt.tunnel.margin == pytest.approx(cfg.optimiser.tunnel.margin + 0.1)
    assert opt.verify_margin == pytest.approx(cfg.optimiser.verify_margin + 0.1)
    assert opt.n_fe == cfg.optimiser.n_fe


def test_the_first_plan_keeps_the_first_margin_that_succeeds():
    """(0.1, 0): where a 0.1 m plan exists the expert's plan keeps 0.1 m from every obstacle
    (the exact rectangle, an independent check); an impossible margin (3 m in a parking slot)
    falls back to the next one and the episode still parks."""
    from planners.geometry import ObstacleMap, verify_trajectory

    env = gym.make("TunnelPark-v0", family="perpendicular")
    obs, _ = env.reset(seed=0)
    expert = PlannerExpert(env, ExpertConfig(plan_margins=(0.1, 0.0)))
    expert.predict(obs)
    tr = expert._trackers[0]
    assert tr.margin == 0.1 and tr.result.success
    rep = verify_trajectory(tr.result.trajectory, ObstacleMap(env.unwrapped.scenario),
                            env.unwrapped.vehicle, margin=0.1)  # fmt: skip
    assert rep.ok and rep.min_clearance >= 0.1
    far = PlannerExpert(env, ExpertConfig(plan_margins=(3.0, 0.0)))
    for _ in range(400):
        a, _ = far.predict(obs)
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    assert far._trackers[0].margin == 0.0 and info["is_success"]
    assert far.plan_result().info.get("margin")  # the 0 m plan optimised the same coarse path


def test_coarse_margins_give_the_search_the_margin_and_the_plan_keeps_it():
    """coarse_margins: the hybrid A* of a margin's plan grows the car by that margin too. On
    perpendicular seed 1 the 5 cm search path leaves no room for a 0.3 m plan (the expert falls
    back to 0 m and passes ~7 cm from a car); with the margin in the search the plan keeps
    0.3 m from every obstacle (the exact rectangle, an independent check)."""
    from planners.geometry import ObstacleMap, verify_trajectory

    with pytest.raises(ValueError, match="coarse_margins"):
        ExpertConfig(coarse_margins=1)
    cfg = ExpertConfig(plan_margins=(0.3, 0.0), coarse_margins=True)
    base = cfg.planner.search.margin
    assert cfg.planner_for_margin(0.3).search.margin == pytest.approx(base + 0.3)
    assert ExpertConfig().planner_for_margin(0.3).search.margin == base
    assert cfg.planner_for_margin(0.0) is cfg.planner
    env = gym.make("TunnelPark-v0", family="perpendicular")
    obs, _ = env.reset(seed=1)
    omap = ObstacleMap(env.unwrapped.scenario)
    got = {}
    for coarse in (False, True):
        expert = PlannerExpert(env, cfg.with_(coarse_margins=coarse))
        expert.predict(obs)
        tr = expert._trackers[0]
        assert tr.result.success
        rep = verify_trajectory(tr.result.trajectory, omap, env.unwrapped.vehicle, margin=0.0)
        got[coarse] = (tr.margin, rep.min_clearance)
    assert got[False][0] == 0.0 and got[False][1] < 0.3
    assert got[True][0] == 0.3 and got[True][1] >= 0.3


def test_speed_cap_validates_and_limits_the_plans_speed():
    """speed_cap = 1.2 m/s: the planner is given a car with that v_max (the others' limits as
    without it), the plan never exceeds it, and the capped expert still parks (in more steps
    than the uncapped one on the same scenario)."""
    for bad in (-0.5, math.inf, math.nan, True, "1"):
        with pytest.raises(ValueError, match="speed_cap"):
            ExpertConfig(speed_cap=bad)
    env = gym.make("TunnelPark-v0", family="perpendicular")
    veh = env.unwrapped.vehicle
    assert ExpertConfig().planning_vehicle(veh).v_max == veh.v_max
    capped = ExpertConfig(speed_cap=1.2).planning_vehicle(veh)
    plain = ExpertConfig().planning_vehicle(veh)
    assert capped.v_max == 1.2 and capped.a_max == plain.a_max
    assert ExpertConfig(speed_cap=9.0).planning_vehicle(veh).v_max == veh.v_max
    steps = {}
    for cap in (0.0, 1.2):
        obs, _ = env.reset(seed=1)
        expert = PlannerExpert(env, ExpertConfig(speed_cap=cap))
        steps[cap] = 0
        for _ in range(600):
            a, _ = expert.predict(obs)
            obs, _, term, trunc, info = env.step(a)
            steps[cap] += 1
            if term or trunc:
                break
        assert info["is_success"]
        if cap:
            v = expert.plan_result().trajectory.states[:, 3]
            assert np.abs(v).max() <= 1.2 + 1e-6
    assert steps[1.2] > steps[0.0]
