"""Demonstration datasets: Minari round trip, seeds independent of the workers, rejected and
crashed episodes reported, bad input."""

import json
import os

import gymnasium as gym
import numpy as np
import pytest

import tunnelpark_gym  # noqa: F401
from experiments.generate_demos import main
from tunnelpark_gym.expert import PLAN_STATUS_CODES
from tunnelpark_gym.learning.demos import generate, load_demos


def _die_on_seed_11(seed):
    if seed == 11:
        os._exit(3)  # the worker process dies without a word


def _hang_on_seed_11(seed):
    if seed == 11:
        import time

        time.sleep(3600)  # an expert that stops answering


def _raise_on_seed_10(seed):
    if seed == 10:
        raise RuntimeError("a bug in this episode")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos") / "angled"
    report = generate("angled", 2, 10, out, workers=1, difficulty=0.0)
    return out, report


def test_dataset_round_trips_through_minari(dataset):
    out, report = dataset
    assert report["requested"] == 2 and report["kept"] == 2 and report["rejected"] == {}
    written = json.loads((out / "report.json").read_text())
    assert written["kept"] == 2
    assert written["plan_margins_kept"] == {"0": 2}  # the default expert: the paper's tunnels
    # the whole call (preparation and writing included) takes longer than its episodes
    assert written["seconds_total"] >= written["seconds"] > 0
    assert written["episodes_per_minute_total"] == pytest.approx(120.0 / written["seconds_total"])
    ds = load_demos(out)
    assert ds.total_episodes == 2 and ds.total_steps == report["steps"]
    env = ds.recover_environment()
    assert env.spec.id == "TunnelPark-v0" and env.spec.kwargs["family"] == "angled"
    seeds = [m["seed"] for m in ds.storage.get_episode_metadata(ds.episode_indices)]
    assert seeds == [10, 11]
    for ep, seed in zip(ds.iterate_episodes(), seeds, strict=True):
        n = len(ep)
        assert ep.observations.shape == (n + 1, env.observation_space.shape[0])
        assert ep.actions.shape == (n, 2) and np.all(np.abs(ep.actions) <= 1.0)
        assert ep.terminations[-1] and not ep.truncations.any()
        assert bool(ep.infos["is_success"][-1])
        assert ep.infos["state"].shape == (n + 1, 5)
        assert np.all(ep.infos["plan_status"] == PLAN_STATUS_CODES["ok"])
        assert np.all(ep.infos["planned_tf"] > 0)
        # the recovered env replays the episode exactly from its seed
        obs, _ = env.reset(seed=int(seed), options={"difficulty": 0.0})
        assert np.array_equal(obs, ep.observations[0])
        for k in range(n):
            obs, r, term, trunc, _ = env.step(ep.actions[k])
            assert np.array_equal(obs, ep.observations[k + 1])
            assert r == pytest.approx(ep.rewards[k])
        assert term


def test_workers_give_the_same_episodes_and_a_crash_loses_only_itself(dataset, tmp_path):
    out1, _ = dataset
    out2 = tmp_path / "two"
    report = generate("angled", 3, 10, out2, workers=2, difficulty=0.0, crash_hook=_die_on_seed_11)
    assert report["requested"] == 3 and report["kept"] == 2
    assert report["rejected"] == {"error": 1} and list(report["rejected_seeds"]) == ["11"]
    assert "died" in report["errors"]["11"]
    a = {
        m["seed"]: e
        for m, e in zip(
            load_demos(out1).storage.get_episode_metadata([0, 1]),
            load_demos(out1).iterate_episodes(),
            strict=True,
        )
    }
    ds2 = load_demos(out2)
    b = {
        m["seed"]: e
        for m, e in zip(
            ds2.storage.get_episode_metadata(ds2.episode_indices),
            ds2.iterate_episodes(),
            strict=True,
        )
    }
    assert sorted(b) == [10, 12]
    assert np.array_equal(a[10].observations, b[10].observations)
    assert np.array_equal(a[10].actions, b[10].actions)


def test_a_hung_episode_is_stopped_and_rejected_while_the_others_are_kept(tmp_path):
    report = generate(
        "angled", 3, 10, tmp_path / "d", workers=2, difficulty=0.0, crash_hook=_hang_on_seed_11,
        episode_timeout=8.0,
    )  # fmt: skip
    assert report["kept"] == 2 and report["rejected_seeds"] == {"11": "error"}
    assert "timed out" in report["errors"]["11"]
    assert main(["--family", "angled", "--episodes", "1", "--episode-timeout", "0",
                 "--workers", "2", "--out", str(tmp_path / "z")]) == 2  # fmt: skip


def test_an_episode_that_raises_is_reported(tmp_path):
    report = generate(
        "angled", 2, 10, tmp_path / "d", workers=1, difficulty=0.0, crash_hook=_raise_on_seed_10
    )
    assert report["rejected_seeds"] == {"10": "error"}
    assert "a bug in this episode" in report["errors"]["10"]


def test_a_relative_out_folder_is_written(tmp_path, monkeypatch):
    # minari 0.5.4 doubled a relative staging path when it sized the file it had written
    monkeypatch.chdir(tmp_path)
    report = generate("angled", 1, 10, os.path.join("rel", "d"), workers=1, difficulty=0.0)
    assert report["kept"] == 1
    assert load_demos(tmp_path / "rel" / "d").total_episodes == 1
    assert not any(p.name.startswith(".demos-") for p in (tmp_path / "rel").iterdir())


def test_bad_input(tmp_path, capsys):
    with pytest.raises(ValueError, match="unknown scenario family 'diagonal'"):
        generate("diagonal", 1, 0, tmp_path / "x")
    existing = tmp_path / "exists"
    existing.mkdir()
    with pytest.raises(ValueError, match="exists"):
        generate("angled", 1, 0, existing)
    assert main(["--family", "angled", "--episodes", "1", "--out", str(existing)]) == 2
    assert "exists" in capsys.readouterr().err
    with pytest.raises(ValueError, match="not a Minari dataset"):
        load_demos(tmp_path)
    corrupt = tmp_path / "corrupt" / "data"
    corrupt.mkdir(parents=True)
    (corrupt / "metadata.json").write_text("{ not json")
    with pytest.raises(ValueError, match="corrupt"):
        load_demos(corrupt.parent)
    with pytest.raises(SystemExit):
        main(["--help"])


@pytest.mark.slow
def test_ray_gives_the_same_episodes(dataset, tmp_path):
    pytest.importorskip("ray")
    out1, _ = dataset
    report = generate("angled", 2, 10, tmp_path / "ray", ray="local", difficulty=0.0)
    assert report["kept"] == 2
    e1 = list(load_demos(out1).iterate_episodes())
    e2 = list(load_demos(tmp_path / "ray").iterate_episodes())
    for a, b in zip(e1, e2, strict=True):
        assert np.array_equal(a.observations, b.observations)
        assert np.array_equal(a.actions, b.actions)


def test_env_is_the_datasets(dataset):
    out, _ = dataset
    spec = load_demos(out).spec.env_spec
    env = gym.make(spec)
    assert env.unwrapped.family == "angled"


def test_clean_demos_label_with_the_executed_action(dataset):
    out, _ = dataset
    for ep in load_demos(out).iterate_episodes():
        assert np.array_equal(ep.infos["expert_action"][1:], ep.actions)


def test_noisy_demos_execute_noise_and_label_the_experts_clean_action(dataset, tmp_path):
    from tunnelpark_gym.expert import PlannerExpert
    from tunnelpark_gym.learning.data import load_minari

    noise = 0.1
    out = tmp_path / "dart"
    report = generate("angled", 1, 10, out, difficulty=0.0, noise=noise)
    assert report["kept"] == 1 and report["noise"] == noise
    (ep,) = load_demos(out).iterate_episodes()
    labels = ep.infos["expert_action"]
    n = len(ep)
    assert labels.shape == (n + 1, 2) and np.array_equal(labels[0], labels[1])
    # executed = clip(label + N(0, noise^2)): the unclipped differences have the noise's spread
    diff = (ep.actions - labels[1:])[np.abs(ep.actions) < 1.0]
    assert diff.size > 40
    assert abs(np.std(diff) - noise) < 0.35 * noise and abs(np.mean(diff)) < 0.05
    # the clean run of the same seed is another trajectory: the noise was executed
    (clean,) = load_demos(dataset[0]).iterate_episodes(episode_indices=[0])
    m = min(n, len(clean))
    assert not np.array_equal(clean.observations[: m + 1], ep.observations[: m + 1])
    # independent check: a fresh expert that sees the visited states in order (the recorded
    # executed actions replayed) answers with exactly the recorded labels
    env = gym.make("TunnelPark-v0", family="angled", difficulty=0.0)
    expert = PlannerExpert(env)
    obs, _ = env.reset(seed=10)
    expert.reset()
    for k in range(n):
        assert np.array_equal(obs, ep.observations[k])
        act, _ = expert.predict(obs, deterministic=True)
        np.testing.assert_array_equal(np.asarray(act, np.float32), labels[k + 1].astype(np.float32))
        obs, *_ = env.step(ep.actions[k])
    # behaviour cloning reads the clean labels, not the executed actions
    demos, summary = load_minari(out)
    assert summary["labelled_by_expert_action"] == 1
    np.testing.assert_array_equal(demos.actions, labels[1:].astype(np.float32))
    # the same seed draws the same noise
    again = generate("angled", 1, 10, tmp_path / "again", difficulty=0.0, noise=noise)
    assert again["steps"] == report["steps"]
    (ep2,) = load_demos(tmp_path / "again").iterate_episodes()
    assert np.array_equal(ep2.actions, ep.actions)


def test_noise_out_of_range_is_refused(tmp_path):
    with pytest.raises(ValueError, match="noise must be a number in \\[0, 2\\], got -0.1"):
        generate("angled", 1, 10, tmp_path / "x", noise=-0.1)


def test_near_goal_demos_start_on_a_walk_out_of_the_goal_and_park(tmp_path):
    from tunnelpark_gym.learning.curricula import walk_start

    out = tmp_path / "near"
    report = generate("perpendicular", 2, 10, out, difficulty=0.0, near_goal=2.0)
    assert report["kept"] == 2
    env = gym.make("TunnelPark-v0", family="perpendicular", difficulty=0.0)
    for ep, seed in zip(load_demos(out).iterate_episodes(), (10, 11), strict=True):
        _, info = env.reset(seed=seed)  # the scene's own start and goal
        first = ep.infos["state"][0]
        expected = walk_start("perpendicular", 0.0, seed, 2.0)
        np.testing.assert_allclose(first[:3], expected, atol=1e-9)  # seeded: the same walk
        assert first[3] == first[4] == 0.0  # at rest
        assert 0.2 < ep.infos["distance"][0] <= 2.0  # a walk of 1..2 m ends within 2 m
        assert info["distance"] > 4.0  # the scene's own start is farther out
        assert bool(ep.infos["is_success"][-1])
    with pytest.raises(ValueError, match="near_goal"):
        generate("perpendicular", 1, 10, tmp_path / "bad", near_goal=-1.0)
