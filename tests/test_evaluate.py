"""Evaluation: counts and means against hand-made episodes, outcomes of scripted policies,
workers against one process, policy loading and bad input."""

import json
import math
import zipfile

import gymnasium as gym
import numpy as np
import pytest

import tunnelpark_gym  # noqa: F401
from experiments import evaluate as ev
from planners.datatypes import Configuration, Scenario
from tunnelpark_gym.learning.evaluation import summarise
from tunnelpark_gym.learning.policy import (
    Policy,
    PolicyUnavailable,
    RandomPolicy,
    detect_sb3_algorithm,
    load_policy,
)
from tunnelpark_gym.learning.rollout import EpisodeResult, gear_changes, path_length, run_episode


def ep(outcome, **kw):
    base = dict(policy="p", family="f", seed=0, outcome=outcome)
    base.update(kw)
    return EpisodeResult(**base)


def test_summary_counts_match_hand_made_episodes():
    eps = [
        ep("success", time_to_park=5.0, path_length=10.0, gear_changes=1,
           final_position_error=0.1, final_heading_error=0.02, decision_times=[0.001, 0.003],
           decision_kinds=["plan", "track"], plan_status="ok", tracking_error=0.02),
        ep("success", time_to_park=7.0, path_length=14.0, gear_changes=3,
           final_position_error=0.2, final_heading_error=0.04, decision_times=[0.002],
           decision_kinds=["replan"], plan_status="ok", tracking_error=0.04),
        ep("collision", path_length=3.0, gear_changes=0, final_position_error=4.0,
           final_heading_error=1.0, plan_status="ok"),
        ep("expert_failure", plan_status="no_coarse_path"),
        ep("timeout", path_length=1.0, gear_changes=2, final_position_error=6.0,
           final_heading_error=0.5, plan_status="ok"),
    ]  # fmt: skip
    s = summarise(eps)
    assert s["episodes"] == 5
    assert s["success_rate"] == pytest.approx(0.4)
    assert s["collision_rate"] == pytest.approx(0.2)
    assert s["timeout_rate"] == pytest.approx(0.2)
    assert s["expert_failure_rate"] == pytest.approx(0.2)
    assert s["error_rate"] == 0.0
    assert s["mean_time_to_park"] == pytest.approx(6.0)
    # means over the episodes that ran (not the expert failure)
    assert s["mean_path_length"] == pytest.approx((10 + 14 + 3 + 1) / 4)
    assert s["mean_gear_changes"] == pytest.approx(6 / 4)
    assert s["mean_final_position_error"] == pytest.approx((0.1 + 0.2 + 4.0 + 6.0) / 4)
    assert s["decision_ms_median"] == pytest.approx(2.0)
    assert s["track_ms_median"] == pytest.approx(3.0)
    assert s["replan_ms_p95"] == pytest.approx(2.0)
    assert s["plan_s_median"] == pytest.approx(0.001)
    assert s["mean_tracking_error"] == pytest.approx(0.03)
    assert s["success_among_planned"] == pytest.approx(2 / 4)
    rates = sum(
        s[f"{k}_rate"] for k in ("success", "collision", "timeout", "expert_failure", "error")
    )
    assert rates == pytest.approx(1.0)
    with pytest.raises(ValueError):
        summarise([ep("success"), ep("success", policy="q")])
    with pytest.raises(ValueError):
        summarise([])


def test_path_and_gear_helpers():
    st = np.array([[0, 0, 0, 1, 0], [3, 4, 0, -1, 0], [3, 4, 0, 0.0005, 0], [6, 8, 0, 1, 0]])
    assert path_length(st) == pytest.approx(10.0)
    assert gear_changes(st[:, 3]) == 2  # +, -, (ignored), +


class Scripted(Policy):
    """Constant actions; gives up at once when told to."""

    def __init__(self, action, give_up=False):
        super().__init__(name="scripted")
        self.action = np.asarray(action, np.float32)
        self.give_up = give_up

    def act(self, obs):
        return self.action

    def gave_up(self):
        return self.give_up


def corridor():
    wall = np.array([[6.0, -3.0], [7.0, -3.0], [7.0, 3.0], [6.0, 3.0]])
    return Scenario(
        Configuration(0.0, 0.0, 0.0), Configuration(-6.0, 0.0, 0.0), (wall,), (-12, -6, 12, 6)
    )


def test_outcomes_of_scripted_episodes():
    env = gym.make("TunnelPark-v0", family="parallel", max_episode_steps=20)
    opts = {"scenario": corridor()}
    crash = run_episode(env, Scripted([1.0, 0.0]), 0, "f", options=opts)
    assert crash.outcome == "collision" and crash.steps < 20 and crash.gear_changes == 0
    # the wall's face is 6 m - (L_W + L_F) = 2.24 m ahead of P: the car stops about there
    assert crash.path_length == pytest.approx(2.24, abs=0.4)
    wait = run_episode(env, Scripted([0.0, 0.0]), 0, "f", options=opts)
    assert wait.outcome == "timeout" and wait.steps == 20 and wait.path_length == 0.0
    assert wait.final_position_error == pytest.approx(6.0)
    quit_ = run_episode(env, Scripted([0.0, 0.0], give_up=True), 0, "f", options=opts)
    assert quit_.outcome == "expert_failure" and quit_.steps == 0
    s = summarise([crash, wait, quit_])
    assert (s["collision_rate"], s["timeout_rate"], s["expert_failure_rate"]) == pytest.approx(
        (1 / 3, 1 / 3, 1 / 3)
    )

    class Broken(Scripted):
        def act(self, obs):
            raise RuntimeError("no")

    bad = run_episode(env, Broken([0, 0]), 0, "f", options=opts)
    assert bad.outcome == "error" and "RuntimeError: no" in bad.error


def test_workers_give_the_same_numbers_as_one_process():
    seeds = [0, 1, 2]
    one = ev.evaluate(["planner", "random"], ["angled"], seeds, difficulty=0.0, workers=1)
    two = ev.evaluate(["planner", "random"], ["angled"], seeds, difficulty=0.0, workers=2)
    for a, b in zip(one, two, strict=True):
        assert (a.policy, a.family, a.seed, a.outcome, a.steps) == (
            b.policy, b.family, b.seed, b.outcome, b.steps,
        )  # fmt: skip
        assert a.path_length == b.path_length
        assert a.final_position_error == b.final_position_error
    assert [r.outcome for r in one if r.policy == "planner"] == ["success"] * 3
    rows = ev.summary_rows(one)
    assert [(r["policy"], r["episodes"]) for r in rows] == [("planner", 3), ("random", 3)]
    assert rows[0]["success_rate"] == 1.0


def test_random_policy_is_seeded_per_episode():
    p = RandomPolicy()
    p.reset(seed=7)
    a = [p.act(None) for _ in range(3)]
    p.reset(seed=7)
    assert np.array_equal(a, [p.act(None) for _ in range(3)])


def test_policy_loading_and_bad_input(tmp_path, capsys):
    with pytest.raises(ValueError, match="unknown policy 'nonesuch'"):
        load_policy("nonesuch")
    text = tmp_path / "model.zip"
    text.write_text("not a model")
    with pytest.raises(ValueError, match="not a stable-baselines3 model"):
        load_policy(str(text))
    corrupt = tmp_path / "corrupt.zip"
    with zipfile.ZipFile(corrupt, "w") as zf:
        zf.writestr("data", "{ broken json")
    with pytest.raises(ValueError, match="corrupt"):
        load_policy(str(corrupt))
    assert ev.main(["--policy", str(text), "--family", "parallel", "--episodes", "1"]) == 2
    assert "not a stable-baselines3 model" in capsys.readouterr().err
    assert ev.main(["--family", "diagonal", "--episodes", "1"]) == 2
    assert "unknown scenario family 'diagonal'" in capsys.readouterr().err
    out = tmp_path / "exists"
    out.mkdir()
    assert ev.main(["--family", "angled", "--episodes", "1", "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    for name in ("bc", "dagger"):  # shipped later: present or missing, never a crash
        try:
            p = load_policy(name)
        except PolicyUnavailable as exc:
            assert name in str(exc)
        else:
            assert p.name == name


def test_sb3_models_load_and_act(tmp_path):
    from stable_baselines3 import PPO, SAC

    env = gym.make("TunnelPark-v0", family="angled")
    ppo = PPO("MlpPolicy", env, n_steps=64, seed=0)
    ppo.save(tmp_path / "ppo.zip")
    sac = SAC("MlpPolicy", env, buffer_size=100, seed=0)
    sac.save(tmp_path / "sac.zip")
    ppo.policy.save(tmp_path / "bare.zip")
    assert detect_sb3_algorithm(tmp_path / "ppo.zip") == "PPO"
    assert detect_sb3_algorithm(tmp_path / "sac.zip") == "SAC"
    assert detect_sb3_algorithm(tmp_path / "bare.zip") is None
    obs, _ = env.reset(seed=0)
    for name in ("ppo.zip", "sac.zip", "bare.zip"):
        pol = load_policy(str(tmp_path / name))
        assert pol.env_id == "TunnelPark-v0"
        pol.bind(env)
        a = pol.act(obs)
        assert a.shape == (2,) and np.all(np.abs(a) <= 1)
    # the same actions as the model itself
    assert np.allclose(
        load_policy(str(tmp_path / "ppo.zip")).act(obs), ppo.predict(obs, deterministic=True)[0]
    )
    # a Dict-observation model asks for the goal env
    genv = gym.make("TunnelParkGoal-v0", family="angled")
    SAC("MultiInputPolicy", genv, buffer_size=100).save(tmp_path / "her.zip")
    assert load_policy(str(tmp_path / "her.zip")).env_id == "TunnelParkGoal-v0"
    # a model of another observation size is refused with a message naming it
    small = gym.make("TunnelPark-v0", family="angled", lidar={"n_rays": 8})
    PPO("MlpPolicy", small, n_steps=64).save(tmp_path / "small.zip")
    with pytest.raises(ValueError, match="shape"):
        load_policy(str(tmp_path / "small.zip")).bind(env)
    (tmp_path / "small.json").write_text(json.dumps({"env_kwargs": {"lidar": {"n_rays": 8}}}))
    assert load_policy(str(tmp_path / "small.zip")).env_kwargs == {"lidar": {"n_rays": 8}}


def test_cli_json_table_and_pictures(tmp_path, capsys):
    out = tmp_path / "eval"
    rc = ev.main(
        ["--policy", "random", "--family", "angled", "--episodes", "2", "--seed", "3",
         "--difficulty", "0", "--json", "--out", str(out), "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.strip().splitlines()]
    assert [(d["policy"], d["family"]) for d in lines] == [
        ("planner", "angled"),
        ("random", "angled"),
    ]
    for d in lines:
        for key in (
            "episodes",
            "success_rate",
            "collision_rate",
            "timeout_rate",
            "mean_time_to_park",
        ):
            assert key in d
        assert d["episodes"] == 2
    assert lines[0]["success_rate"] == 1.0 and math.isfinite(lines[0]["mean_time_to_park"])
    for name in (
        "results.md",
        "results.csv",
        "episodes.csv",
        "rates.png",
        "trajectories_angled.png",
    ):
        assert (out / name).is_file()
    assert "| planner | angled |" in (out / "results.md").read_text()


@pytest.mark.slow
def test_cli_videos(tmp_path):
    pytest.importorskip("moviepy")
    out = tmp_path / "eval"
    rc = ev.main(
        ["--family", "angled", "--episodes", "1", "--difficulty", "0", "--out", str(out),
         "--no-progress", "--video", "--video-episodes", "1"]
    )  # fmt: skip
    assert rc == 0
    assert list((out / "videos" / "planner" / "angled").glob("*.mp4"))


def test_png_strips_without_a_video_backend(tmp_path):
    written = ev.record_videos(tmp_path, [RandomPolicy()], ["angled"], [0], 0.0, backend="png")
    assert len(written) == 1 and written[0].suffix == ".png" and written[0].is_file()
