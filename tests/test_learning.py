"""Behaviour cloning, DAgger and the RL baselines (tunnelpark_gym.learning / train_* / report).

Fast tests train on tiny data labelled by a stub expert whose action is a known function of
the observation, so that what the learner reproduces and what DAgger aggregates can be
checked against that function independently of the planner.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import tunnelpark_gym  # noqa: F401  (registers the envs)
import tunnelpark_gym.learning as L

ENV_ID = "tunnelpark_gym:TunnelPark-v0"
SHORT = {"max_episode_steps": 40}


def stub_action(obs: np.ndarray) -> np.ndarray:
    """A smooth, known policy of the observation (normalised action units)."""
    o = np.asarray(obs, dtype=np.float64)
    a0 = 0.6 * np.tanh(4.0 * o[..., 2]) - 0.3 * o[..., 0]
    a1 = 0.8 * np.tanh(3.0 * o[..., 3] + o[..., 5]) - 0.4 * o[..., 1]
    return np.stack([a0, a1], axis=-1).astype(np.float32)


class StubExpert:
    """The labeller of these tests: ``stub_action`` of the observation, counted."""

    def __init__(self, env):
        self.env = env
        self.calls = 0
        self.counts = {"stub": 0}  # labels of this episode
        self.info = {"expert_failed": False, "plan_status": "ok", "n_replans": 0}

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        if self.env.unwrapped.time == 0.0:  # a new episode
            self.counts = {"stub": 0}
        self.counts["stub"] += 1
        return stub_action(obs), state


def stub_factory(env):
    return StubExpert(env)


def _episodes(n: int, seed0: int, noise: float = 0.3):
    """Env rollouts driven by the stub policy plus noise (so that states vary)."""
    env = gym.make(ENV_ID, family="parallel", **SHORT)
    rng = np.random.default_rng(seed0)
    out = []
    for k in range(n):
        obs, info = env.reset(seed=seed0 + k)
        o_l, a_l, r_l, term_l, trunc_l, succ = [obs], [], [], [], [], [info["is_success"]]
        done = False
        while not done:
            label = stub_action(obs)
            act = np.clip(label + rng.normal(0, noise, 2), -1, 1).astype(np.float32)
            obs, r, term, trunc, info = env.step(act)
            o_l.append(obs)
            a_l.append(label)  # the dataset records the expert's (stub's) intended action
            r_l.append(r)
            term_l.append(term)
            trunc_l.append(trunc)
            succ.append(info["is_success"])
            done = term or trunc
        out.append((seed0 + k, o_l, a_l, r_l, term_l, trunc_l, succ))
    env.close()
    return env, out


@pytest.fixture(scope="module")
def minari_data(tmp_path_factory):
    """A tiny Minari dataset (6 episodes of at most 40 steps) written with Minari's public API."""
    import os

    from minari import create_dataset_from_buffers
    from minari.data_collector import EpisodeBuffer

    root = tmp_path_factory.mktemp("minari")
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        env = gym.make(ENV_ID, family="parallel", **SHORT)
        _, eps = _episodes(6, 123)
        buffers = []
        for i, (seed, o, a, r, te, tr, succ) in enumerate(eps):
            buffers.append(
                EpisodeBuffer(
                    id=i,
                    seed=seed,
                    observations=np.array(o, np.float32),
                    actions=np.array(a, np.float32),
                    rewards=list(map(float, r)),
                    terminations=list(te),
                    truncations=list(tr),
                    infos={"is_success": np.array(succ)},
                )
            )
        create_dataset_from_buffers("tunnelpark/test/stub-v0", buffers, env=env)
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old
    return root / "tunnelpark" / "test" / "stub-v0", [len(e[2]) for e in eps]


@pytest.fixture(scope="module")
def minari_dir(minari_data):
    return minari_data[0]


# ---------------------------------------------------------------------------- data
def test_load_minari_pairs_observations_with_actions(minari_data):
    minari_dir, lengths = minari_data
    demos, summary = L.load_minari(minari_dir, success_only=False)
    assert summary["kept"] == 6 and demos.n_episodes == 6
    assert len(demos) == summary["steps"] == sum(lengths) > 100
    # every label is the stub's action of the observation it is paired with (o_t, a_t)
    np.testing.assert_allclose(demos.actions, stub_action(demos.observations), atol=1e-6)
    assert sorted(demos.seeds.values()) == list(range(123, 129))
    with pytest.raises(ValueError, match="no usable"):
        L.load_minari(minari_dir, success_only=True)  # none of the stub episodes parked


def test_load_minari_rejects_a_folder_that_is_not_a_dataset(tmp_path):
    with pytest.raises(ValueError, match="not a Minari dataset"):
        L.load_minari(tmp_path)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        L.load_minari(tmp_path / "missing")


def test_split_is_by_episode():
    rng = np.random.default_rng(0)
    ep = np.repeat(np.arange(20), 7)
    d = L.Demonstrations(rng.normal(size=(140, 5)), rng.uniform(-1, 1, (140, 2)), ep)
    train, val = d.split(0.25, np.random.default_rng(1))
    assert val.n_episodes == 5 and train.n_episodes == 15
    assert not set(train.episodes.tolist()) & set(val.episodes.tolist())
    assert len(train) + len(val) == len(d)
    both = train.concat(val)
    assert both.n_episodes == 20 and len(both) == 140


def test_demonstrations_validate_and_round_trip(tmp_path):
    with pytest.raises(ValueError, match="actions"):
        L.Demonstrations(np.zeros((3, 4)), np.zeros((2, 2)), np.zeros(3))
    d = L.Demonstrations(np.ones((3, 4)), np.zeros((3, 2)), np.array([0, 0, 1]), {0: 5, 1: 9})
    d.save(tmp_path / "d.npz")
    e = L.Demonstrations.load(tmp_path / "d.npz")
    np.testing.assert_array_equal(e.observations, d.observations)
    assert e.seeds == {0: 5, 1: 9}
    (tmp_path / "bad.npz").write_bytes(b"nope")
    with pytest.raises(ValueError, match="not a Demonstrations"):
        L.Demonstrations.load(tmp_path / "bad.npz")


def test_data_seeds_never_reach_below_the_base():
    s = L.data_seeds(0, 0, 5) + L.data_seeds(3, 999, 1000)
    assert min(s) >= L.DATA_SEED_BASE
    assert len(set(L.data_seeds(0, 1, 1000)) & set(L.data_seeds(0, 2, 1000))) == 0
    with pytest.raises(ValueError, match="stage"):
        L.data_seeds(0, 1000, 1)


def test_configs_reject_bad_values():
    with pytest.raises(ValueError, match="BCConfig.loss"):
        L.BCConfig(loss="l1")
    with pytest.raises(ValueError, match="BCConfig.epochs"):
        L.BCConfig(epochs=0)
    with pytest.raises(ValueError, match="PolicySpec.net_arch"):
        L.PolicySpec(net_arch=())
    with pytest.raises(ValueError, match="RolloutSettings.beta"):
        L.RolloutSettings(beta=1.5)
    with pytest.raises(ValueError, match="unknown scenario family"):
        L.RolloutSettings(family="diagonal")


# ---------------------------------------------------------------------------- policy
def test_folded_normaliser_acts_on_raw_observations_as_before():
    rng = np.random.default_rng(0)
    env = gym.make(ENV_ID)
    obs = np.stack([env.observation_space.sample() for _ in range(64)])
    norm = L.ObsNormalizer(rng.normal(size=obs.shape[1]), rng.uniform(0.1, 3, obs.shape[1]))
    model = L.make_ppo(env.observation_space, env.action_space, L.PolicySpec((32, 32)), 0)
    with torch.no_grad():
        before = model.policy.get_distribution(torch.as_tensor(norm(obs))).distribution.mean
        value_before = model.policy.predict_values(torch.as_tensor(norm(obs)))
    L.fold_normalizer(model.policy, norm)
    with torch.no_grad():
        after = model.policy.get_distribution(torch.as_tensor(obs)).distribution.mean
        value_after = model.policy.predict_values(torch.as_tensor(obs))
    np.testing.assert_allclose(after.numpy(), before.numpy(), atol=1e-4)
    np.testing.assert_allclose(value_after.numpy(), value_before.numpy(), atol=1e-4)


def _near_goal_obs(env, n: int, rng) -> np.ndarray:
    """Observations with the goal within 1 m of the car (obs[2:4] are metres / 20)."""
    obs = np.stack([env.observation_space.sample() for _ in range(n)])
    obs[:, 2:4] = rng.uniform(-0.05, 0.05, (n, 2))
    return obs


def _acts_as_before(loaded, path, obs, x, before) -> None:
    """The exported model acts on raw ``obs`` as the trained one did on standardised ``x``
    (``before``: its mean actions), and so does the model loaded for further training."""
    got, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_allclose(got, np.clip(before, -1, 1), atol=1e-4)
    again, _ = L.load_for_training(path)
    with torch.no_grad():
        resumed = again.policy.get_distribution(x).distribution.mean.numpy()
    np.testing.assert_allclose(resumed, before, atol=1e-4)


def test_goal_zoom_reads_the_goal_in_metres_through_fold_export_and_load(tmp_path):
    """``PolicySpec.goal_zoom``: the network reads [obs, tanh(goal metres / zoom)] of the raw
    observation whether it is fed standardised observations (training) or, folded and saved,
    raw ones; the saved zip loads through SB3 and for further training with the same actions."""
    from stable_baselines3 import PPO

    from tunnelpark_gym.learning.features import GoalZoom

    rng = np.random.default_rng(4)
    env = gym.make(ENV_ID)
    obs = _near_goal_obs(env, 64, rng)
    n = obs.shape[1]
    norm = L.ObsNormalizer(rng.normal(0, 0.1, n), rng.uniform(0.1, 3, n))
    model = L.make_ppo(
        env.observation_space, env.action_space, L.PolicySpec((32, 32), goal_zoom=0.5), 0
    )
    ext = model.policy.features_extractor
    assert isinstance(ext, GoalZoom) and ext.features_dim == n + 2
    L.attach_normalizer(model.policy, norm)
    x = torch.as_tensor(norm(obs))
    with torch.no_grad():
        feats = ext(x).numpy()
        before = model.policy.get_distribution(x).distribution.mean.numpy()
    np.testing.assert_allclose(feats[:, :n], norm(obs), atol=1e-6)
    np.testing.assert_allclose(feats[:, n:], np.tanh(obs[:, 2:4] * 20.0 / 0.5), atol=1e-5)
    path = L.export_ppo(model, norm, tmp_path / "z", {})
    loaded = PPO.load(path, device="cpu")
    assert isinstance(loaded.policy.features_extractor, GoalZoom)
    with torch.no_grad():
        raw_feats = loaded.policy.features_extractor(torch.as_tensor(obs)).numpy()
    np.testing.assert_allclose(raw_feats[:, n:], feats[:, n:], atol=1e-5)
    _acts_as_before(loaded, path, obs, x, before)
    with pytest.raises(ValueError, match="goal_zoom"):
        L.PolicySpec(goal_zoom=-1.0)


def test_ring_lidar_sees_a_rotated_ring_the_same_and_keeps_its_actions_through_export(tmp_path):
    """``PolicySpec.lidar_conv``: circular convolutions over the rays (RingLidar). Rotating the
    ring by a multiple of the stride product rotates the feature maps (no seam behind the car);
    the extractor reads raw units whether fed standardised observations (training, its input
    map = the normaliser) or, exported, raw ones; the zip loads through SB3 and for training."""
    from stable_baselines3 import PPO

    from tunnelpark_gym.learning.features import RingLidar

    rng = np.random.default_rng(5)
    env = gym.make(ENV_ID)
    obs = _near_goal_obs(env, 32, rng)
    n = obs.shape[1]
    spec = L.PolicySpec((32, 32), goal_zoom=0.5, lidar_conv=(4, 8), lidar_kernel=3)
    model = L.make_ppo(env.observation_space, env.action_space, spec, 0)
    ext = model.policy.features_extractor
    rays = n - 6
    assert isinstance(ext, RingLidar) and ext.features_dim == 6 + 2 + 8 * (rays // 2)
    with torch.no_grad():
        maps = ext.conv(torch.as_tensor(obs[:, None, 6:] * 2 - 1))
        turned = ext.conv(torch.as_tensor(np.roll(obs[:, 6:], 4, axis=1)[:, None] * 2 - 1))
    np.testing.assert_allclose(torch.roll(maps, 2, dims=2).numpy(), turned.numpy(), atol=1e-5)
    norm = L.ObsNormalizer(rng.normal(0, 0.1, n), rng.uniform(0.1, 3, n))
    L.attach_normalizer(model.policy, norm)
    x = torch.as_tensor(norm(obs))
    with torch.no_grad():
        feats = ext(x).numpy()
        before = model.policy.get_distribution(x).distribution.mean.numpy()
    np.testing.assert_allclose(feats[:, :6], obs[:, :6], atol=1e-5)
    np.testing.assert_allclose(feats[:, 6:8], np.tanh(obs[:, 2:4] * 20.0 / 0.5), atol=1e-5)
    path = L.export_ppo(model, norm, tmp_path / "ring", {})
    loaded = PPO.load(path, device="cpu")
    assert isinstance(loaded.policy.features_extractor, RingLidar)
    _acts_as_before(loaded, path, obs, x, before)
    with pytest.raises(ValueError, match="lidar_kernel"):
        L.PolicySpec(lidar_conv=(8,), lidar_kernel=4)
    with pytest.raises(ValueError, match="lidar_conv"):
        L.PolicySpec(lidar_conv=(0,))


def test_widening_for_goal_zoom_keeps_the_actions_and_learns_the_new_inputs():
    """A model widened with :func:`widen_for_goal_zoom` acts exactly as before (the new inputs
    start with zero weights) and its loss has a gradient on the new weights."""
    rng = np.random.default_rng(5)
    env = gym.make(ENV_ID)
    obs = _near_goal_obs(env, 64, rng)
    n = obs.shape[1]
    norm = L.ObsNormalizer(rng.normal(0, 0.1, n), rng.uniform(0.1, 3, n))
    model = L.make_ppo(env.observation_space, env.action_space, L.PolicySpec((32, 16)), 1)
    wide = L.widen_for_goal_zoom(model, norm, 0.5, seed=2)
    x = torch.as_tensor(norm(obs))
    with torch.no_grad():
        want = model.policy.get_distribution(x).distribution.mean.numpy()
        got = wide.policy.get_distribution(x).distribution.mean.numpy()
        v_want, v_got = model.policy.predict_values(x), wide.policy.predict_values(x)
    np.testing.assert_allclose(got, want, atol=1e-5)
    np.testing.assert_allclose(v_got.numpy(), v_want.numpy(), atol=1e-5)
    first = wide.policy.mlp_extractor.policy_net[0]
    assert first.in_features == n + 2 and torch.all(first.weight[:, n:] == 0)
    target = torch.as_tensor(rng.uniform(-1, 1, (64, 2)), dtype=torch.float32)
    mean = wide.policy.get_distribution(x).distribution.mean
    ((mean - target) ** 2).mean().backward()
    assert first.weight.grad[:, n:].abs().max() > 0
    with pytest.raises(ValueError, match="already has"):
        L.widen_for_goal_zoom(wide, norm, 0.5, seed=2)


@pytest.mark.parametrize("loss", ["nll", "mse"])
def test_bc_loss_decreases_and_reproduces_the_labels(minari_dir, tmp_path, loss):
    from stable_baselines3 import PPO

    from experiments import train_bc

    out = tmp_path / "bc"
    rc = train_bc.main(
        ["--dataset", str(minari_dir), "--out", str(out), "--epochs", "150", "--seed", "0",
         "--net-arch", "64", "64", "--lr", "3e-3", "--batch-size", "64", "--all-episodes",
         "--val-fraction", "0", "--loss", loss, "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    meta = json.loads((tmp_path / "bc.json").read_text())
    hist = meta["history"]
    assert hist["train_loss"][-1] < hist["train_loss"][0]
    assert hist["train_mse"][-1] < 0.5 * hist["train_mse"][0]
    assert meta["val_episodes"] == 0 and meta["train_episodes"] == 6
    assert hist["best_epoch"] == 149  # without validation the last epoch is kept
    assert (tmp_path / "bc_curves.png").stat().st_size > 1000
    # the saved model (raw observations in, the normaliser folded in) reproduces the labels of
    # its own training states, compared with the known labelling function
    demos, _ = L.load_minari(minari_dir, success_only=False)
    model = PPO.load(tmp_path / "bc.zip", device="cpu")
    pred, _ = model.predict(demos.observations, deterministic=True)
    truth = stub_action(demos.observations)
    err = np.mean(np.sum((pred - truth) ** 2, axis=1))
    spread = np.mean(np.sum((truth - truth.mean(0)) ** 2, axis=1))
    assert err < 0.1 * spread, (err, spread)


def test_saved_model_loads_through_sb3_with_the_same_actions(minari_dir, tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.policies import ActorCriticPolicy

    from tunnelpark_gym.learning.bc import fit

    demos, _ = L.load_minari(minari_dir, success_only=False)
    env = gym.make(ENV_ID)
    cfg = L.BCConfig(epochs=3, batch_size=64, seed=1)
    model, norm, hist, train, val = fit(
        demos, env.observation_space, L.PolicySpec((32,)), cfg, False
    )
    path = L.export_ppo(model, norm, tmp_path / "m", {"note": "test"})
    assert path.name == "m.zip" and json.loads(path.with_suffix(".json").read_text())["note"]
    loaded = PPO.load(path, device="cpu")
    assert isinstance(loaded.policy, ActorCriticPolicy)
    mine = model.policy.get_distribution(torch.as_tensor(norm(demos.observations)))
    want = np.clip(mine.distribution.mean.detach().numpy(), -1, 1)
    got, _ = loaded.predict(demos.observations, deterministic=True)
    np.testing.assert_allclose(got, want, atol=1e-4)
    # the exporter copied: the in-memory model still expects normalised observations
    again = model.policy.get_distribution(torch.as_tensor(norm(demos.observations)))
    np.testing.assert_allclose(
        again.distribution.mean.detach().numpy(), mine.distribution.mean.detach().numpy()
    )
    with pytest.raises(FileNotFoundError, match="does not exist"):
        L.load_ppo(tmp_path / "nothing.zip")


def test_an_exported_model_loads_for_training_as_it_was_trained(minari_dir, tmp_path):
    from tunnelpark_gym.learning.bc import fit

    demos, _ = L.load_minari(minari_dir, success_only=False)
    env = gym.make(ENV_ID)
    cfg = L.BCConfig(epochs=2, batch_size=64, seed=2)
    model, norm, *_ = fit(demos, env.observation_space, L.PolicySpec((32, 16)), cfg, False)
    path = L.export_ppo(model, norm, tmp_path / "m", {})
    again, norm2 = L.load_for_training(path)
    np.testing.assert_allclose(norm2.mean, norm.mean)
    np.testing.assert_allclose(norm2.std, norm.std)
    x = torch.as_tensor(norm(demos.observations))
    with torch.no_grad():  # the unfolded network acts on normalised observations as before
        want = model.policy.get_distribution(x).distribution.mean.numpy()
        got = again.policy.get_distribution(x).distribution.mean.numpy()
        v_want, v_got = model.policy.predict_values(x), again.policy.predict_values(x)
    np.testing.assert_allclose(got, want, atol=1e-4)
    np.testing.assert_allclose(v_got.numpy(), v_want.numpy(), atol=1e-4)
    path.with_suffix(".json").write_text("{}")
    with pytest.raises(ValueError, match="no observation normaliser"):
        L.load_for_training(path)


@pytest.mark.parametrize("zoom", [0.0, 0.5])
def test_dagger_from_a_trained_model_starts_from_it(minari_dir, tmp_path, zoom):
    """Round 0 is the given model (widened for a goal zoom when asked: the same actions), and
    round 1 trains further from it on the aggregate."""
    from stable_baselines3 import PPO

    from tunnelpark_gym.learning.bc import fit
    from tunnelpark_gym.learning.dagger import DaggerConfig, run_dagger
    from tunnelpark_gym.learning.features import GoalZoom

    demos, _ = L.load_minari(minari_dir, success_only=False)
    env = gym.make(ENV_ID)
    bc = L.BCConfig(epochs=2, batch_size=32, val_fraction=0.2, seed=3)
    model, norm, *_ = fit(demos, env.observation_space, L.PolicySpec((16,)), bc, False)
    path = L.export_ppo(model, norm, tmp_path / "bc", {})
    cfg = DaggerConfig(
        families=("parallel",), rounds=1, episodes_per_round=2, beta0=0.0, epochs=2,
        epochs_per_round=2, seed=5, bc=bc, policy=L.PolicySpec((16,)),
    )  # fmt: skip
    out = tmp_path / "d"
    with L.Collector(1, SHORT, stub_factory) as col:
        init = L.load_for_training(path)
        if zoom:
            init = (L.widen_for_goal_zoom(*init, zoom, seed=5), init[1])
        stats = run_dagger(cfg, out, col, demos, progress=False, init_model=init)
    # round 0 is the given model, untrained: the same actions as the BC checkpoint
    r0, given = PPO.load(out / "round_00.zip"), PPO.load(path)
    a0, _ = r0.predict(demos.observations, deterministic=True)
    ag, _ = given.predict(demos.observations, deterministic=True)
    np.testing.assert_allclose(a0, ag, atol=1e-4)
    meta0 = json.loads((out / "round_00.json").read_text())
    assert meta0["trained_this_round"] is False and stats[0].train_seconds < 1.0
    # round 1 aggregated expert labels of the learner's states and trained further from it
    data = L.Demonstrations.load(out / "data.npz")
    assert len(data) == len(demos) + stats[1].new_states and stats[1].new_states > 0
    new = data.select(range(demos.n_episodes, data.n_episodes))
    np.testing.assert_allclose(
        new.actions, np.clip(stub_action(new.observations), -1, 1), atol=1e-6
    )
    assert json.loads((out / "round_01.json").read_text())["trained_this_round"] is True
    r1 = PPO.load(out / "round_01.zip")
    assert isinstance(r1.policy.features_extractor, GoalZoom) == bool(zoom)


def test_train_bc_refuses_to_overwrite(minari_dir, tmp_path):
    from experiments import train_bc

    (tmp_path / "x.zip").write_bytes(b"")
    with pytest.raises(SystemExit, match="exists"):
        train_bc.main(["--dataset", str(minari_dir), "--out", str(tmp_path / "x")])
    with pytest.raises(SystemExit, match="does not exist"):
        train_bc.main(["--dataset", str(tmp_path / "none"), "--out", str(tmp_path / "y")])


def _interrupt_at(monkeypatch, epoch: int, batch: int, batches_per_epoch: int) -> None:
    """Make the BC loss raise KeyboardInterrupt (as Ctrl-C would) at that epoch's batch."""
    import tunnelpark_gym.learning.bc as bc

    monkeypatch.undo()  # one interrupt at a time: wrap the real loss
    calls = {"n": 0}
    real = bc._loss

    def loss(policy, obs, act, kind):
        if torch.is_grad_enabled():  # training batches only, not the validation pass
            if calls["n"] == epoch * batches_per_epoch + batch:
                raise KeyboardInterrupt
            calls["n"] += 1
        return real(policy, obs, act, kind)

    monkeypatch.setattr(bc, "_loss", loss)


def test_an_interrupted_bc_fit_keeps_its_best_finished_epoch(minari_dir, monkeypatch):
    from tunnelpark_gym.learning.bc import fit

    demos, _ = L.load_minari(minari_dir, success_only=False)
    space = gym.make(ENV_ID).observation_space
    cfg = L.BCConfig(epochs=4, batch_size=64, seed=3, mirror=False)
    train, _ = demos.split(cfg.val_fraction, L.seed_everything(cfg.seed))
    per_epoch = math.ceil(len(train) / cfg.batch_size)
    assert per_epoch >= 3

    def weights(model):
        return {k: v.clone() for k, v in model.policy.state_dict().items()}

    # interrupted at the first batch of the third epoch: nothing of that epoch has run
    _interrupt_at(monkeypatch, 2, 0, per_epoch)
    m_clean, _, h_clean, *_ = fit(
        demos, space, L.PolicySpec((16,)), cfg, False, keep_on_interrupt=True
    )
    assert h_clean.interrupted and len(h_clean.seconds) == 2 and len(h_clean.val_mse) == 2
    assert h_clean.best_epoch == int(np.argmin(h_clean.val_mse))
    # interrupted two batches later: those updates are dropped, the weights are the same
    _interrupt_at(monkeypatch, 2, 2, per_epoch)
    m_late, _, h_late, *_ = fit(
        demos, space, L.PolicySpec((16,)), cfg, False, keep_on_interrupt=True
    )
    assert h_late.interrupted and len(h_late.seconds) == 2
    a, b = weights(m_clean), weights(m_late)
    assert all(torch.equal(a[k], b[k]) for k in a)
    # an uninterrupted fit does not say it was
    monkeypatch.undo()
    _, _, h_full, *_ = fit(demos, space, L.PolicySpec((16,)), cfg, False, keep_on_interrupt=True)
    assert not h_full.interrupted and len(h_full.seconds) == 4
    # without the flag (DAgger), or before the first epoch ends, the interrupt goes on up
    _interrupt_at(monkeypatch, 1, 1, per_epoch)
    with pytest.raises(KeyboardInterrupt):
        fit(demos, space, L.PolicySpec((16,)), cfg, False)
    _interrupt_at(monkeypatch, 0, 1, per_epoch)
    with pytest.raises(KeyboardInterrupt):
        fit(demos, space, L.PolicySpec((16,)), cfg, False, keep_on_interrupt=True)


def test_train_bc_writes_the_best_finished_epoch_when_interrupted(
    minari_dir, tmp_path, monkeypatch
):
    from experiments import train_bc

    demos, _ = L.load_minari(minari_dir, success_only=False)
    cfg_seed, val_fraction = 0, L.BCConfig().val_fraction
    train, _ = demos.split(val_fraction, L.seed_everything(cfg_seed))
    per_epoch = math.ceil(2 * len(train) / 64)  # mirrored
    args = ["--dataset", str(minari_dir), "--epochs", "5", "--batch-size", "64",
            "--net-arch", "16", "--seed", str(cfg_seed), "--no-progress", "--all-episodes"]  # fmt: skip
    _interrupt_at(monkeypatch, 0, 1, per_epoch)
    assert train_bc.main([*args, "--out", str(tmp_path / "a")]) == 130
    assert not (tmp_path / "a.zip").exists() and not (tmp_path / "a.json").exists()
    _interrupt_at(monkeypatch, 1, 1, per_epoch)
    assert train_bc.main([*args, "--out", str(tmp_path / "b")]) == 130
    meta = json.loads((tmp_path / "b.json").read_text())
    assert meta["interrupted"] is True and len(meta["history"]["seconds"]) == 1
    assert meta["history"]["best_epoch"] == 0
    L.load_ppo(tmp_path / "b.zip")  # a whole checkpoint


# ---------------------------------------------------------------------------- DAgger
def _random_learner(tmp_path: Path) -> Path:
    env = gym.make(ENV_ID)
    model = L.make_ppo(env.observation_space, env.action_space, L.PolicySpec((16,), "tanh", 0.0), 3)
    with torch.no_grad():  # a learner that clearly disagrees with the stub
        model.policy.action_net.bias.copy_(torch.tensor([0.7, -0.9]))
    return L.export_ppo(
        model, L.ObsNormalizer.identity(env.observation_space.shape[0]), tmp_path / "learner", {}
    )


def test_rollouts_label_every_visited_state_with_the_expert(tmp_path):
    from stable_baselines3 import PPO

    path = _random_learner(tmp_path)
    learner = PPO.load(path, device="cpu")
    tasks = [(L.DATA_SEED_BASE + k, L.RolloutSettings("perpendicular", beta=0.0)) for k in range(3)]
    recs = L.collect(
        tasks, path, workers=1, env_kwargs=SHORT, expert_factory=stub_factory, progress=False
    )
    assert [r.seed for r in recs] == [t[0] for t in tasks]
    for r in recs:
        assert 0 < r.steps <= 40 and not r.error
        assert r.steps == 40 or r.collision or r.success
        # labels: the expert's function of the visited observation ...
        np.testing.assert_allclose(r.labels, np.clip(stub_action(r.observations), -1, 1), atol=1e-6)
        # ... while beta = 0 executed the learner's actions (so these are its states)
        want, _ = learner.predict(r.observations, deterministic=True)
        np.testing.assert_allclose(r.executed, want, atol=1e-5)
        assert np.abs(r.executed - r.labels).max() > 0.1
    # the rollout from the seed is the learner's: replaying its actions gives its observations
    env = gym.make(ENV_ID, **SHORT)
    obs, _ = env.reset(seed=tasks[0][0], options={"family": "perpendicular", "difficulty": 0.5})
    for k in range(recs[0].steps):
        np.testing.assert_allclose(obs, recs[0].observations[k], atol=1e-6)
        obs, *_ = env.step(recs[0].executed[k])


def test_beta_one_executes_the_expert_and_noise_perturbs_it():
    tasks = [(L.DATA_SEED_BASE, L.RolloutSettings("parallel", beta=1.0))]
    (clean,) = L.collect(tasks, None, 1, SHORT, expert_factory=stub_factory, progress=False)
    np.testing.assert_allclose(clean.executed, clean.labels, atol=1e-6)
    tasks = [(L.DATA_SEED_BASE, L.RolloutSettings("parallel", beta=1.0, noise=0.2))]
    (noisy,) = L.collect(tasks, None, 1, SHORT, expert_factory=stub_factory, progress=False)
    dev = noisy.executed - np.clip(noisy.labels, -1, 1)
    assert 0.1 < dev.std() < 0.3
    np.testing.assert_allclose(
        noisy.labels, np.clip(stub_action(noisy.observations), -1, 1), atol=1e-6
    )


def test_dagger_aggregates_expert_labels_not_learner_actions(tmp_path):
    from tunnelpark_gym.learning.dagger import DaggerConfig, run_dagger

    cfg = DaggerConfig(
        families=("parallel", "perpendicular"), rounds=2, episodes_per_round=2, init_episodes=2,
        noise=0.2, beta0=0.0, epochs=2, epochs_per_round=2, seed=5,
        bc=L.BCConfig(batch_size=32, val_fraction=0.2), policy=L.PolicySpec((16,)),
    )  # fmt: skip
    with L.Collector(1, SHORT, stub_factory) as col:
        stats = run_dagger(cfg, tmp_path / "d", col, progress=False)
    out = tmp_path / "d"
    data = L.Demonstrations.load(out / "data.npz")
    # 2 families x 2 episodes x 3 rounds (round 0: noisy expert), 40 steps each
    assert data.n_episodes == 12
    round0 = data.select(range(4))  # round 0's episodes come first
    assert len(data) == len(round0) + stats[1].new_states + stats[2].new_states
    np.testing.assert_allclose(
        data.actions, np.clip(stub_action(data.observations), -1, 1), atol=1e-6
    )
    # rounds 1 and 2 were driven by the learner (beta 0): its actions are not what was stored
    from stable_baselines3 import PPO

    learner = PPO.load(out / "round_01.zip", device="cpu")
    late = data.select([k for k, s in data.seeds.items() if s >= cfg.round_seeds(2, 0, 1)[0]])
    pred, _ = learner.predict(late.observations, deterministic=True)
    assert np.abs(pred - late.actions).mean() > 0.05
    assert [s.round for s in stats] == [0, 1, 2] and stats[2].beta == 0.0
    assert all(0 < s.new_states <= 4 * 40 for s in stats[1:])
    # the labeller's counts of each episode are summed per round (every label counted once)
    assert [s.label_counts.get("stub") for s in stats[1:]] == [s.new_states for s in stats[1:]]
    with open(out / "rounds.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["labels_stub"]) for r in rows[1:]] == [s.new_states for s in stats[1:]]
    for name in ("round_00.zip", "round_01.zip", "round_02.zip", "final.zip", "rounds.csv",
                 "dagger.json", "success_per_round.png"):  # fmt: skip
        assert (out / name).is_file(), name
    seeds = set(data.seeds.values())
    assert min(seeds) >= L.DATA_SEED_BASE and len(seeds) == 12


def test_family_shares_follow_the_failures_and_add_up():
    from tunnelpark_gym.learning.dagger import family_shares

    fams = ("parallel", "angled", "lot")
    n = family_shares({"parallel": 0.0, "angled": 0.3, "lot": 0.6}, fams, 30)
    assert sum(n.values()) == 30 and n["lot"] > n["angled"] > n["parallel"] >= 1
    assert n == {"parallel": 2, "angled": 9, "lot": 19}  # weights 0.075 : 0.3 : 0.6 of 30
    # a family without a figure weighs as the mean; nothing measured: equal shares
    assert family_shares({"parallel": 0.2}, fams, 9) == {"parallel": 3, "angled": 3, "lot": 3}
    assert family_shares({}, fams, 7) == {"parallel": 3, "angled": 2, "lot": 2}
    assert sum(family_shares({"parallel": 1.0, "angled": 0.0, "lot": 0.0}, fams, 3).values()) == 3


def _spied_dagger(minari_dir, tmp_path, evaluate_fn, **cfg):
    """One DAgger round on the stub labeller from a small BC model, with ``cfg``'s settings;
    returns the stats, the rollout tasks the collector was given, the output folder, the
    BC model's path and the demonstrations."""
    from tunnelpark_gym.learning.bc import fit
    from tunnelpark_gym.learning.dagger import DaggerConfig, run_dagger

    demos, _ = L.load_minari(minari_dir, success_only=False)
    env = gym.make(ENV_ID)
    bc = L.BCConfig(epochs=1, batch_size=32, val_fraction=0.2, seed=3)
    model, norm, *_ = fit(demos, env.observation_space, L.PolicySpec((16,)), bc, False)
    path = L.export_ppo(model, norm, tmp_path / "bc", {})
    config = DaggerConfig(
        families=("parallel", "perpendicular"), rounds=1, beta0=0.0, epochs=1,
        epochs_per_round=1, seed=5, bc=bc, policy=L.PolicySpec((16,)), **cfg,
    )  # fmt: skip
    seen = []

    class Spy(L.Collector):
        def run(self, tasks, *a, **k):
            seen.extend(tasks)
            return super().run(tasks, *a, **k)

    out = tmp_path / "d"
    with Spy(1, SHORT, stub_factory) as col:
        stats = run_dagger(config, out, col, demos, evaluate_fn=evaluate_fn, progress=False,
                           init_model=L.load_for_training(path))  # fmt: skip
    return stats, seen, out, path, demos


def test_dagger_warm_fits_the_init_model_and_shares_rollouts_by_failure(minari_dir, tmp_path):
    """--init-fit trains the given model in round 0; --family-weights weakest gives the next
    round's rollouts to the families the last validation failed; --rollout-difficulties are
    taken in turn."""
    from stable_baselines3 import PPO

    from tunnelpark_gym.learning.dagger import DaggerConfig

    def fake_eval(model_path, family, seeds):  # round 0 fails perpendicular only
        return 1.0 if family == "parallel" else 0.0

    stats, seen, out, path, demos = _spied_dagger(
        minari_dir, tmp_path, fake_eval, episodes_per_round=3, init_fit=True,
        family_weights="weakest", difficulties=(0.1, 0.9), eval_episodes=1,
    )  # fmt: skip
    meta0 = json.loads((out / "round_00.json").read_text())
    assert meta0["trained_this_round"] is True and meta0["history"]["train_loss"]
    # the standardisation was refitted to the data (the given model's was fitted on a subset)
    assert not np.allclose(
        meta0["normalizer"]["mean"],
        json.loads(path.with_suffix(".json").read_text())["normalizer"]["mean"],
    )
    a0, _ = PPO.load(out / "round_00.zip").predict(demos.observations, deterministic=True)
    ag, _ = PPO.load(path).predict(demos.observations, deterministic=True)
    assert np.abs(a0 - ag).max() > 1e-4  # round 0 moved the given weights
    fams = [s.family for _, s in seen]
    assert stats[1].episodes_per_family == {"parallel": 1, "perpendicular": 5}
    assert fams.count("parallel") == 1 and fams.count("perpendicular") == 5
    perp = [s.difficulty for _, s in seen if s.family == "perpendicular"]
    assert perp == [0.1, 0.9, 0.1, 0.9, 0.1]
    with open(out / "rounds.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert rows[1]["episodes_perpendicular"] == "5"
    assert float(rows[1]["episodes_per_minute"]) > 0
    assert rows[0]["episodes_per_minute"] == "nan"  # round 0 loaded its data, ran nothing
    with pytest.raises(ValueError, match="family_weights"):
        DaggerConfig(family_weights="random")
    with pytest.raises(ValueError, match="difficulties"):
        DaggerConfig(difficulties=(0.5, 1.5))


def test_weakest_cell_puts_the_rollouts_at_the_difficulty_where_a_family_fails(
    minari_dir, tmp_path
):
    """--family-weights weakest-cell: validation at every rollout difficulty, and the next
    round's rollouts shared by (family, difficulty) failure, each at its cell's difficulty."""
    from tunnelpark_gym.learning.dagger import DaggerConfig, family_shares

    asked = []

    def fake_eval(model_path, family, seeds, at=None):  # parallel fails at 0.9 only
        asked.append((family, at))
        return 0.0 if (family, at) == ("parallel", 0.9) else 1.0

    stats, seen, out, _, _ = _spied_dagger(
        minari_dir, tmp_path, fake_eval, episodes_per_round=4, family_weights="weakest-cell",
        difficulties=(0.1, 0.9), difficulty=0.1, eval_episodes=1,
    )  # fmt: skip
    # each round: the main validation at --difficulty, then the other difficulty's cells
    assert asked[:4] == [("parallel", None), ("perpendicular", None),
                         ("parallel", 0.9), ("perpendicular", 0.9)]  # fmt: skip
    assert stats[0].eval_cells == {"parallel@0.1": 1.0, "perpendicular@0.1": 1.0,
                                   "parallel@0.9": 0.0, "perpendicular@0.9": 1.0}  # fmt: skip
    want = family_shares({"parallel@0.1": 0.0, "parallel@0.9": 1.0, "perpendicular@0.1": 0.0,
                          "perpendicular@0.9": 0.0},
                         ["parallel@0.1", "parallel@0.9", "perpendicular@0.1",
                          "perpendicular@0.9"], 8)  # fmt: skip
    assert want["parallel@0.9"] > want["parallel@0.1"]
    assert stats[1].episodes_per_cell == want
    got = {}
    for _, s in seen:
        key = f"{s.family}@{s.difficulty:g}"
        got[key] = got.get(key, 0) + 1
    assert got == {k: v for k, v in want.items() if v}
    with open(out / "rounds.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert rows[0]["eval_success_parallel@0.9"] == "0.0"
    assert rows[1]["episodes_parallel@0.9"] == str(want["parallel@0.9"])
    with pytest.raises(ValueError, match="eval_episodes"):
        DaggerConfig(family_weights="weakest-cell", difficulties=(0.5, 0.9))
    with pytest.raises(ValueError, match="duplicates"):
        DaggerConfig(family_weights="weakest-cell", difficulties=(0.5, 0.5), eval_episodes=1)


def test_dagger_validation_is_the_single_env_evaluation_batched():
    """train_dagger's per-round validation (one batched env) parks exactly the episodes
    experiments.evaluate's success_rate parks, at --difficulty and at another difficulty."""
    from experiments.train_dagger import _validation_scorer
    from tunnelpark_gym.learning.evaluation import success_rate

    path = Path(L.__file__).parent.parent / "policies" / "dagger.zip"
    score = _validation_scorer(0.5)
    seeds = [2900000, 2900001, 2900002, 2900003]
    for fam, at in (("parallel", None), ("perpendicular", 0.9)):
        want = success_rate(str(path), fam, seeds, 0.5 if at is None else at)
        assert score(path, fam, seeds, at) == want


def test_dagger_cli_validates(tmp_path):
    from experiments import train_dagger

    with pytest.raises(SystemExit, match="unknown family"):
        train_dagger.main(["--family", "diagonal", "--out", str(tmp_path / "o")])
    (tmp_path / "exists").mkdir()
    with pytest.raises(SystemExit, match="exists"):
        train_dagger.main(["--out", str(tmp_path / "exists")])
    with pytest.raises(SystemExit, match="plan_margins"):
        train_dagger.main(["--plan-margins", "-0.1", "--out", str(tmp_path / "o")])
    with pytest.raises(ValueError, match="labels"):
        train_dagger.DaggerConfig(labels="oracle")
    with pytest.raises(ValueError, match="coarse_margins"):
        train_dagger.DaggerConfig(coarse_margins="yes")


def test_labeller_factories_hand_the_expert_settings_on():
    """The labellers' experts plan with the settings DAgger was given (those of the data)."""
    env = gym.make("TunnelPark-v0", family="perpendicular")
    lab = L.follow_labeller(env, plan_margins=(0.3, 0.0), speed_cap=1.5, coarse_margins=True)
    cfg = lab.expert.config
    assert (cfg.plan_margins, cfg.speed_cap, cfg.coarse_margins) == ((0.3, 0.0), 1.5, True)
    assert lab.config.replan_every == 0 and not lab.config.restart
    rs = L.LABELLERS["restart"](env, plan_margins=(0.1,), speed_cap=1.5)
    assert rs.config.restart and rs.config.replan_every == 0
    assert (rs.expert.config.plan_margins, rs.expert.config.speed_cap) == ((0.1,), 1.5)
    ex = L.LABELLERS["expert"](env, plan_margins=(0.2,), coarse_margins=True)
    assert ex.config.plan_margins == (0.2,) and ex.config.coarse_margins


def test_labeller_factories_are_picklable_with_their_margins():
    """The Collector's spawned workers receive the factory by pickling."""
    import functools
    import pickle

    assert set(L.LABELLERS) == {"expert", "follow", "replan", "restart"}
    for name in ("expert", "follow"):
        f = functools.partial(L.LABELLERS[name], plan_margins=(0.05, 0.0))
        g = pickle.loads(pickle.dumps(f))
        assert g.func is L.LABELLERS[name] and g.keywords == {"plan_margins": (0.05, 0.0)}
    f = functools.partial(L.LABELLERS["replan"], plan_margins=(0.05, 0.0))
    g = pickle.loads(pickle.dumps(f))
    assert g.func is L.follow_labeller
    assert g.keywords == {"plan_margins": (0.05, 0.0), "replan_every": L.REPLAN_EVERY}
    f = functools.partial(L.LABELLERS["restart"], plan_margins=(0.05, 0.0))
    g = pickle.loads(pickle.dumps(f))
    assert g.func is L.follow_labeller
    assert g.keywords == {"plan_margins": (0.05, 0.0), "restart": True}


# ---------------------------------------------------------------------------- RL
@pytest.mark.parametrize(
    "extra",
    [
        ["--algo", "ppo", "--n-steps", "64"],
        ["--algo", "ppo", "--n-steps", "64", "--vec", "dummy"],
        ["--algo", "sac", "--her", "--learning-starts", "50", "--max-episode-steps", "40"],
    ],
    ids=["ppo-native", "ppo-dummy", "sac-her-native"],
)
def test_train_rl_runs_a_few_hundred_steps(tmp_path, extra):
    from experiments import train_rl

    out = tmp_path / "rl"
    rc = train_rl.main(
        extra + ["--timesteps", "256", "--n-envs", "2", "--eval-freq", "128", "--eval-episodes",
                 "1", "--seed", "0", "--out", str(out), "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    run = json.loads((out / "run.json").read_text())
    assert run["timesteps"] >= 256
    steps = [r["timesteps"] for r in run["eval"]]
    assert steps[0] == 0 and steps[-1] == run["timesteps"] and len(steps) >= 3
    assert all(0.0 <= r["success_rate"] <= 1.0 for r in run["eval"])
    assert (out / "eval.csv").is_file() and (out / "success_vs_steps.png").is_file()


def test_train_rl_passes_the_start_curriculum_options_on(tmp_path):
    from experiments import train_rl

    out = tmp_path / "walk"
    rc = train_rl.main(
        ["--algo", "ppo", "--n-steps", "16", "--timesteps", "64", "--n-envs", "4",
         "--eval-freq", "64", "--eval-episodes", "1", "--seed", "0", "--family", "perpendicular",
         "--start-share", "1", "--start-mode", "walk", "--start-per-kind",
         "--start-shrink-below", "0.2", "--max-episode-steps", "4", "--out", str(out),
         "--shaping-lateral", "0.5", "--shaping-lateral-lead", "--shaping-heading", "2",
         "--stall-cut", "40", "--stall-radius", "0.5", "--shaping-position", "0.5",
         "--shaping-reeds-shepp", "1.5", "--shaping-geodesic", "0.7", "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    config = json.loads((out / "run.json").read_text())["config"]
    assert config["stall_cut"] == 40 and config["stall_radius"] == 0.5
    starts = config["starts"]
    assert starts["per_kind"] is True and starts["mode"] == "walk"
    assert starts["shrink_below"] == 0.2 and starts["fraction"] == 1.0
    shaping = config["shaping"]
    assert shaping["lateral"] == 0.5 and shaping["lateral_lead"] is True
    assert shaping["heading"] == 2.0
    assert shaping["position"] == 0.5 and shaping["reeds_shepp"] == 1.5
    assert shaping["geodesic"] == 0.7


def test_train_rl_builds_the_ring_lidar_network(tmp_path):
    from stable_baselines3 import PPO

    from experiments import train_rl
    from tunnelpark_gym.learning.features import RingLidar

    out = tmp_path / "ring"
    rc = train_rl.main(
        ["--algo", "ppo", "--n-steps", "16", "--timesteps", "64", "--n-envs", "4",
         "--eval-freq", "64", "--eval-episodes", "1", "--seed", "0", "--family", "parallel",
         "--lidar-conv", "4", "8", "--lidar-kernel", "3", "--net-arch", "32",
         "--max-episode-steps", "4", "--out", str(out), "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    extractor = PPO.load(out / "model.zip").policy.features_extractor
    assert isinstance(extractor, RingLidar)
    convs = [m for m in extractor.modules() if m.__class__.__name__ == "Conv1d"]
    assert [c.out_channels for c in convs] == [4, 8] and convs[0].kernel_size == (3,)
    with pytest.raises(SystemExit, match="--lidar-conv cannot change the network of --init"):
        train_rl.main(["--algo", "ppo", "--init", str(out / "model.zip"), "--lidar-conv", "4",
                       "--timesteps", "64", "--out", str(tmp_path / "init")])  # fmt: skip
    with pytest.raises(SystemExit, match="lidar_kernel must be an odd number"):
        train_rl.main(["--algo", "ppo", "--lidar-conv", "4", "--lidar-kernel", "4",
                       "--timesteps", "64", "--out", str(tmp_path / "bad")])  # fmt: skip


def test_train_rl_ppo_starts_from_a_bc_model(tmp_path):
    from stable_baselines3 import PPO

    from experiments import train_rl

    init = _random_learner(tmp_path)
    out = tmp_path / "ft"
    train_rl.main(
        ["--algo", "ppo", "--init", str(init), "--timesteps", "64", "--n-steps", "32",
         "--n-envs", "2", "--eval-freq", "1000", "--eval-episodes", "1", "--lr", "1e-12",
         "--out", str(out), "--no-progress"]
    )  # fmt: skip
    a = PPO.load(init, device="cpu").policy.state_dict()
    b = PPO.load(out / "model.zip", device="cpu").policy.state_dict()
    assert a.keys() == b.keys()
    for k in a:  # a vanishing learning rate: the weights are the initial model's
        np.testing.assert_allclose(b[k].numpy(), a[k].numpy(), atol=1e-6)


def test_train_rl_rejects_bad_combinations(tmp_path):
    from experiments import train_rl

    with pytest.raises(SystemExit, match="--her needs"):
        train_rl.main(["--algo", "ppo", "--her", "--timesteps", "10", "--out", str(tmp_path / "a")])
    with pytest.raises(SystemExit, match="--init needs"):
        train_rl.main(
            ["--algo", "sac", "--init", "x.zip", "--timesteps", "10", "--out", str(tmp_path / "b")]
        )
    with pytest.raises(SystemExit, match="--bc-data: dataset .* does not exist"):
        train_rl.main(["--algo", "ppo", "--bc-data", str(tmp_path / "none"), "--bc-coef", "1",
                       "--timesteps", "10", "--out", str(tmp_path / "f")])  # fmt: skip
    assert not (tmp_path / "f").exists()  # nothing left behind to block a re-run
    from tunnelpark_gym.learning.data import Demonstrations

    small = tmp_path / "small.npz"  # observations of another env: 5 numbers a state
    Demonstrations(np.zeros((3, 5)), np.zeros((3, 2)), np.zeros(3, dtype=int)).save(small)
    with pytest.raises(SystemExit, match=r"--bc-data holds observations \(5,\)"):
        train_rl.main(["--algo", "ppo", "--bc-data", str(small), "--bc-coef", "1",
                       "--timesteps", "10", "--out", str(tmp_path / "g")])  # fmt: skip
    with pytest.raises(SystemExit, match="--bc-coef and --bc-data go together"):
        train_rl.main(["--algo", "ppo", "--bc-coef", "1", "--timesteps", "10",
                       "--out", str(tmp_path / "e")])  # fmt: skip
    with pytest.raises(SystemExit, match="--stall-cut needs the lean loop"):
        train_rl.main(["--algo", "sac", "--stall-cut", "50", "--timesteps", "10",
                       "--out", str(tmp_path / "c")])  # fmt: skip
    for flags in (["--shaping-geodesic", "1"], ["--start-share", "0.5"],
                  ["--shaping-heading", "2"], ["--shaping-lateral-lead"],
                  ["--scene-replay", "0.3"], ["--scene-replay-tries", "2"],
                  ["--bc-data", "x", "--bc-coef", "1"], ["--lidar-conv", "8"],
                  ["--net-arch", "64"]):  # fmt: skip
        with pytest.raises(SystemExit, match=f"{flags[0]} needs the lean loop"):
            train_rl.main(["--algo", "ppo", "--trainer", "sb3", *flags, "--timesteps", "10",
                           "--out", str(tmp_path / "d")])  # fmt: skip


def test_family_mix_draws_from_the_given_families():
    from tunnelpark_gym.learning.rl import FamilyMix

    env = FamilyMix(gym.make(ENV_ID), ("parallel", "angled"), 0.5)
    seen = set()
    env.reset(seed=0)
    for _ in range(12):
        _, info = env.reset()
        seen.add(info["family"])
    assert seen == {"parallel", "angled"}
    assert math.isfinite(env.reset(seed=1)[1]["distance"])


# ---------------------------------------------------------------------------- report
def _tiny_model(tmp_path: Path, name: str, meta: dict) -> Path:
    env = gym.make(ENV_ID)
    model = L.make_ppo(env.observation_space, env.action_space, L.PolicySpec((8,)), 0)
    norm = L.ObsNormalizer.identity(env.observation_space.shape[0])
    return L.export_ppo(model, norm, tmp_path / name, meta)


def test_report_runs_every_row_on_the_same_seeds(tmp_path):
    from experiments import report

    bc = _tiny_model(tmp_path, "bc", {"data_seeds": [L.DATA_SEED_BASE + 3]})
    dg = _tiny_model(tmp_path, "dg", {"data_seed_range": [L.DATA_SEED_BASE, L.DATA_SEED_BASE + 9]})
    out = tmp_path / "rep"
    rc = report.main(
        ["--out", str(out), "--episodes", "2", "--seed", "7", "--families", "parallel",
         "--bc", str(bc), "--dagger", str(dg), "--workers", "1", "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    text = (out / "report.md").read_text()
    for label in ("planner", "bc", "dagger", "random"):
        assert f"| {label} |" in text
    assert "ppo: no model given" in text
    res = json.loads((out / "report.json").read_text())
    assert res["seeds"] == [7, 8]
    assert {s["policy"] for s in res["summary"]} == {"planner", "bc", "dagger", "random"}
    assert all(s["episodes"] == 2 for s in res["summary"])
    import csv

    with open(out / "episodes.csv") as fh:
        rows = list(csv.DictReader(fh))
    by_policy: dict[str, list[int]] = {}
    for r in rows:
        by_policy.setdefault(r["policy"], []).append(int(r["seed"]))
    assert all(sorted(v) == [7, 8] for v in by_policy.values()) and len(by_policy) == 4
    assert (out / "success.png").stat().st_size > 1000


def test_report_adds_shielded_rows_of_the_policies_asked_for(tmp_path):
    from experiments import report
    from tunnelpark_gym.learning.shield import ShieldedPolicy

    dg = _tiny_model(tmp_path, "dg", {})
    argv = ["--out", str(tmp_path / "r"), "--episodes", "2", "--seed", "0", "--bc", "",
            "--dagger", str(dg), "--shield", "dagger", "rl"]  # fmt: skip
    args = report.build_parser().parse_args(argv)
    rows, notes = report.resolve_rows(args)
    labels = [r.label for r in rows]
    assert labels[:3] == ["planner", "dagger", "dagger+shield"]
    shielded = rows[2]
    assert shielded.spec == f"{dg}+shield"
    assert isinstance(L.load_policy(shielded.spec), ShieldedPolicy)
    assert "rl+shield: left out (no rl row)" in notes


def test_report_refuses_seeds_used_for_training(tmp_path):
    from experiments import report

    bc = _tiny_model(tmp_path, "bc", {"data_seeds": [3, 4]})
    with pytest.raises(SystemExit, match="used for its training data"):
        report.main(["--out", str(tmp_path / "r"), "--episodes", "5", "--seed", "0",
                     "--bc", str(bc), "--dagger", ""])  # fmt: skip
    with pytest.raises(SystemExit, match="held-out seeds must stay below"):
        report.main(["--out", str(tmp_path / "r"), "--episodes", "5", "--seed",
                     str(L.DATA_SEED_BASE), "--bc", "", "--dagger", ""])  # fmt: skip


def test_shipped_policy_names_are_checked():
    from tunnelpark_gym.policies import SHIPPED, shipped_path

    assert SHIPPED == ("bc", "dagger", "rl", "rl_ft", "generalist", "generalist_shield")
    with pytest.raises(ValueError, match="unknown shipped policy"):
        shipped_path("ppo")


# ---------------------------------------------------------------------------- shipped (slow)
SHIPPED_CHECK_EPISODES = 60  # per documented family


@pytest.mark.slow
@pytest.mark.parametrize("name", ["bc", "dagger", "rl", "rl_ft", "generalist", "generalist_shield"])
def test_shipped_checkpoint_reproduces_its_documented_figure(name):
    """The shipped model loads through SB3 and ``experiments.evaluate`` on the first
    ``SHIPPED_CHECK_EPISODES`` of the documented held-out seeds gives the documented success
    rate (measured on all of them) within 2.5 binomial standard errors of the smaller sample."""
    from stable_baselines3 import PPO

    from tunnelpark_gym.learning.evaluation import evaluate, summary_rows
    from tunnelpark_gym.policies import load_shipped, shipped_info, shipped_path

    model = load_shipped(name)
    assert isinstance(model, PPO)
    env = gym.make(ENV_ID)
    assert model.observation_space.shape == env.observation_space.shape
    info = shipped_info(name)
    figures = info["figures"]
    assert figures, "the JSON documents no figure"
    for family, fig in figures.items():
        assert fig["seed"] + fig["episodes"] <= L.DATA_SEED_BASE  # held out
        n = min(SHIPPED_CHECK_EPISODES, fig["episodes"])
        seeds = list(range(fig["seed"], fig["seed"] + n))
        # in-process: forked pool workers of a parent that already ran torch stall
        rows = summary_rows(evaluate([str(shipped_path(name))], [family], seeds, workers=1))
        got = rows[0]["success_rate"]
        p = fig["success_rate"]
        tol = 2.5 * math.sqrt(max(p * (1 - p), 0.01) / n)
        assert abs(got - p) <= tol, (family, got, p)


class HangingExpert(StubExpert):
    """Never answers in ``angled`` scenarios (as a solver call that does not return)."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        if self.env.unwrapped.scenario.name.startswith("angled"):
            import time

            time.sleep(3600)
        return super().predict(obs, state, episode_start, deterministic)


def hanging_factory(env):
    return HangingExpert(env)


def test_a_hung_episode_is_killed_and_reported_while_the_others_go_on():
    tasks = [
        (L.DATA_SEED_BASE + k, L.RolloutSettings(fam))
        for k, fam in enumerate(["parallel", "angled", "perpendicular", "parallel"])
    ]
    with L.Collector(2, SHORT, hanging_factory, task_timeout=3.0) as col:
        recs = col.run(tasks, None, progress=False)
        assert [r.seed for r in recs] == [t[0] for t in tasks]
        assert "timed out" in recs[1].error and recs[1].steps == 0
        for r in (recs[0], recs[2], recs[3]):
            assert not r.error and r.steps > 0
            np.testing.assert_allclose(
                r.labels, np.clip(stub_action(r.observations), -1, 1), atol=1e-6
            )
        # the pool is whole again: a second run works
        again = col.run(tasks[:1], None, progress=False)
        np.testing.assert_array_equal(again[0].observations, recs[0].observations)


def test_a_pool_kept_between_runs_serves_the_next_run():
    """Workers left idle by one run (all of them ready, none replaced) take the next run's
    episodes: DAgger calls ``run`` once per round on the same collector."""
    import threading

    tasks = [(L.DATA_SEED_BASE + k, L.RolloutSettings("parallel")) for k in range(3)]
    with L.Collector(2, SHORT, stub_factory, task_timeout=60.0) as col:
        first = col.run(tasks, None, progress=False)
        box: dict[str, list] = {}
        th = threading.Thread(target=lambda: box.update(r=col.run(tasks, None, progress=False)))
        th.daemon = True
        th.start()
        th.join(timeout=60.0)
        assert not th.is_alive(), "the second run never got its episodes done"
        second = box["r"]
    assert [r.seed for r in second] == [t[0] for t in tasks]
    for a, b in zip(first, second, strict=True):
        assert not b.error and b.steps > 0
        np.testing.assert_array_equal(a.observations, b.observations)
        np.testing.assert_allclose(b.labels, np.clip(stub_action(b.observations), -1, 1), atol=1e-6)


def test_mirrored_observations_are_those_of_the_mirrored_world():
    from dataclasses import replace

    from planners.datatypes import Configuration

    env = gym.make(ENV_ID)
    for fam, seed in (("perpendicular", 3), ("parallel", 4), ("cluttered", 5)):
        obs, _ = env.reset(seed=seed, options={"family": fam})
        sc = env.unwrapped.scenario

        def flip(c: Configuration) -> Configuration:
            return Configuration(c.x, -c.y, -c.theta, c.v, -c.phi)

        x0, y0, x1, y1 = sc.region
        twin = replace(
            sc,
            start=flip(sc.start),
            goal=flip(sc.goal),
            obstacles=tuple(np.asarray(p)[::-1] * [1.0, -1.0] for p in sc.obstacles),
            region=(x0, -y1, x1, -y0),
        )
        obs2, _ = env.reset(options={"scenario": twin})
        np.testing.assert_allclose(L.mirror_observations(obs), obs2, atol=2e-5)
        # and a step with mirrored actions stays mirrored
        env.reset(options={"scenario": sc})
        o1, *_ = env.step(np.array([0.5, 0.8], np.float32))
        env.reset(options={"scenario": twin})
        o2, *_ = env.step(L.mirror_actions(np.array([0.5, 0.8], np.float32)))
        np.testing.assert_allclose(L.mirror_observations(o1), o2, atol=2e-5)
    d = L.Demonstrations(
        np.ones((4, 70)), np.full((4, 2), 0.5), np.array([0, 0, 1, 1]), {0: 7, 1: 8}
    )
    both = L.with_mirror(d)
    assert both.n_episodes == 4 and sorted(both.seeds.values()) == [7, 7, 8, 8]
    np.testing.assert_array_equal(both.actions[4:, 1], -0.5)


def test_success_plot_of_a_run_with_nothing_measured_says_so(tmp_path, recwarn):
    from tunnelpark_gym.learning.dagger import DaggerConfig, RoundStats, plot_success

    path = tmp_path / "success_per_round.png"
    plot_success([RoundStats(round=0, beta=1.0)], DaggerConfig(), path)
    assert path.stat().st_size > 1000
    assert not [w for w in recwarn if "legend" in str(w.message)]  # no empty legend drawn
