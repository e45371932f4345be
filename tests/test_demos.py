"""Demonstration datasets: Minari round trip, seeds independent of the workers, rejected and
crashed episodes reported, bad input."""

import json
import os

import gymnasium as gym
import numpy as np
import pytest

import tunnelpark_gym  # noqa: F401
from experiments.generate_demos import generate, load_demos, main
from tunnelpark_gym.expert import PLAN_STATUS_CODES


def _die_on_seed_11(seed):
    if seed == 11:
        os._exit(3)  # the worker process dies without a word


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


def test_an_episode_that_raises_is_reported(tmp_path):
    report = generate(
        "angled", 2, 10, tmp_path / "d", workers=1, difficulty=0.0, crash_hook=_raise_on_seed_10
    )
    assert report["rejected_seeds"] == {"10": "error"}
    assert "a bug in this episode" in report["errors"]["10"]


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
