"""Behaviour cloning: fitting the learner's Gaussian policy to labelled states.

:class:`BCConfig` and :func:`train_bc`: our supervised loop (the ``imitation`` library cannot
be installed beside gymnasium 1.x): negative log-likelihood of the expert's action under the
policy's Gaussian (``loss="nll"``) or squared error of its mean (``loss="mse"``); the weights
of the best validation epoch are kept. :func:`fit` is the whole of ``train_bc``: split by
episode, fit the normaliser, build the network, train.

Seeds: every random draw comes from ``np.random.Generator`` / seeded torch
(:func:`seed_everything`). torch is imported inside the functions that use it.
"""

from __future__ import annotations

import copy
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from planners.validation import check_choice, check_int, check_number, check_type

from .data import Demonstrations, with_mirror
from .model import ObsNormalizer, PolicySpec, attach_normalizer, make_ppo

__all__ = [
    "BCConfig",
    "BCHistory",
    "train_bc",
    "action_mse",
    "fit",
    "observation_space_for",
    "plot_curves",
    "seed_everything",
]


def seed_everything(seed: int) -> np.random.Generator:
    """Seed torch (CPU) and return ``np.random.default_rng(seed)``; no global numpy state."""
    import torch

    torch.manual_seed(int(seed))
    return np.random.default_rng(int(seed))


_LOSSES = ("nll", "mse")


@dataclass(frozen=True)
class BCConfig:
    """Supervised training: ``epochs`` passes over the training split in minibatches of
    ``batch_size`` states, Adam with learning rate ``lr`` (cosine-decayed to 5 % over the
    epochs) and ``weight_decay``, gradient norm clipped at ``grad_clip``; ``loss`` "nll"
    (negative log-likelihood of the expert action under the policy's Gaussian; trains the
    std too) or "mse" (squared error of the mean action). ``val_fraction`` of the EPISODES is
    held out for validation; the weights of the epoch with the lowest validation action MSE
    are kept. ``mirror``: train on every state and its left-right mirror image
    (:func:`with_mirror`; the task is symmetric), doubling the data."""

    epochs: int = 60
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 0.0
    grad_clip: float = 5.0
    loss: str = "nll"
    val_fraction: float = 0.1
    seed: int = 0
    mirror: bool = True

    def __post_init__(self) -> None:
        own = "BCConfig"
        check_type(own, "mirror", self.mirror, bool)
        check_int(own, "epochs", self.epochs, 1)
        check_int(own, "batch_size", self.batch_size, 1)
        check_int(own, "seed", self.seed, 0)
        check_number(own, "lr", self.lr, 0.0, 1.0, lo_open=True)
        check_number(own, "weight_decay", self.weight_decay, 0.0, 1.0)
        check_number(own, "grad_clip", self.grad_clip, 0.0, 1e6, lo_open=True)
        check_number(own, "val_fraction", self.val_fraction, 0.0, 0.9)
        check_choice(own, "loss", self.loss, _LOSSES)


@dataclass
class BCHistory:
    """Per-epoch figures: the training objective, validation objective and validation MSE of
    the mean action (normalised action units squared), wall seconds per epoch; ``interrupted``:
    the fit was stopped (SIGINT / SIGTERM) after ``len(seconds)`` finished epochs."""

    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    val_mse: list[float] = field(default_factory=list)
    train_mse: list[float] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    best_epoch: int = -1
    interrupted: bool = False

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _loss(policy, obs, act, kind: str):
    dist = policy.get_distribution(obs)
    mean = dist.distribution.mean
    mse = ((mean - act) ** 2).sum(dim=1).mean()
    if kind == "mse":
        return mse, mse
    return -dist.log_prob(act).mean(), mse


def action_mse(policy, normalizer: ObsNormalizer, demos: Demonstrations, batch: int = 8192):
    """Mean over states of the squared error (summed over the 2 action entries) between the
    policy's mean action on normalised observations and the labels."""
    import torch

    if len(demos) == 0:
        return math.nan
    total = 0.0
    with torch.no_grad():
        for i in range(0, len(demos), batch):
            obs = torch.as_tensor(normalizer(demos.observations[i : i + batch]))
            act = torch.as_tensor(demos.actions[i : i + batch])
            mean = policy.get_distribution(obs).distribution.mean
            total += float(((mean - act) ** 2).sum())
    return total / len(demos)


def train_bc(
    policy,
    normalizer: ObsNormalizer,
    train: Demonstrations,
    val: Demonstrations,
    config: BCConfig,
    progress: bool = True,
    desc: str = "BC",
    keep_on_interrupt: bool = False,
) -> BCHistory:
    """Fit ``policy`` (an SB3 ``ActorCriticPolicy``, acting on normalised observations) to the
    labels of ``train``; validation on ``val`` after every epoch (skipped when empty). Keeps
    the best validation epoch's weights (the last epoch's without validation).

    ``keep_on_interrupt``: a ``KeyboardInterrupt`` (Ctrl-C; SIGTERM too within
    :func:`~tunnelpark_gym.learning.workers.interruptible`) after at least one finished epoch
    ends the fit there instead of propagating: the epoch in progress is dropped, the best
    finished epoch's weights are kept and ``history.interrupted`` is set. Before the first
    epoch ends, or without the flag (DAgger stops its whole run), the interrupt propagates."""
    import torch
    from tqdm import tqdm

    if len(train) == 0:
        raise ValueError("train_bc: the training set is empty")
    if config.mirror:
        train = with_mirror(train)
    gen = torch.Generator().manual_seed(config.seed)
    obs_t = torch.as_tensor(normalizer(train.observations))
    act_t = torch.as_tensor(train.actions)
    val_obs = torch.as_tensor(normalizer(val.observations)) if len(val) else None
    val_act = torch.as_tensor(val.actions) if len(val) else None
    params = [p for n, p in policy.named_parameters() if not n.startswith(("value_net",))]
    opt = torch.optim.Adam(params, lr=config.lr, weight_decay=config.weight_decay)
    n = len(train)
    steps_per_epoch = max(1, math.ceil(n / config.batch_size))
    total_steps = steps_per_epoch * config.epochs
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt,
        lambda k: 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(k, total_steps) / total_steps)),
    )
    hist = BCHistory()
    best, best_state = math.inf, None
    policy.set_training_mode(True)
    bar = tqdm(range(config.epochs), desc=desc, disable=not progress, file=sys.stderr)
    try:
        for epoch in bar:
            t0 = time.perf_counter()
            perm = torch.randperm(n, generator=gen)
            run_loss = run_mse = 0.0
            for k in range(steps_per_epoch):
                idx = perm[k * config.batch_size : (k + 1) * config.batch_size]
                loss, mse = _loss(policy, obs_t[idx], act_t[idx], config.loss)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
                opt.step()
                sched.step()
                run_loss += float(loss.detach()) * len(idx)
                run_mse += float(mse.detach()) * len(idx)
            hist.train_loss.append(run_loss / n)
            hist.train_mse.append(run_mse / n)
            if val_obs is not None:
                policy.set_training_mode(False)
                with torch.no_grad():
                    vl, vm = _loss(policy, val_obs, val_act, config.loss)
                policy.set_training_mode(True)
                hist.val_loss.append(float(vl))
                hist.val_mse.append(float(vm))
                score = float(vm)
            else:
                score = -epoch  # keep the last
            if score < best:  # the copy first: an interrupt leaves a consistent pair
                state = copy.deepcopy(policy.state_dict())
                best, best_state, hist.best_epoch = score, state, epoch
            hist.seconds.append(time.perf_counter() - t0)
            post = {"loss": f"{hist.train_loss[-1]:.4f}"}
            if hist.val_mse:
                post["val_mse"] = f"{hist.val_mse[-1]:.4f}"
            bar.set_postfix(post)
    except KeyboardInterrupt:
        if not keep_on_interrupt or best_state is None:
            raise
        hist.interrupted = True
    finally:
        bar.close()
    if best_state is not None:
        policy.load_state_dict(best_state)
    policy.set_training_mode(False)
    return hist


def plot_curves(history: BCHistory, path: str | os.PathLike, title: str, loss_name: str) -> None:
    """Training / validation loss and validation action MSE per epoch, as a PNG."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3.6), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    ep = np.arange(1, len(history.train_loss) + 1)
    ax1.plot(ep, history.train_loss, label="train")
    if history.val_loss:
        ax1.plot(ep, history.val_loss, label="validation")
    ax1.set_xlabel("epoch")
    ax1.set_ylabel("NLL of expert action" if loss_name == "nll" else "action MSE")
    ax1.set_title(f"{title}: objective ({loss_name})")
    ax1.legend()
    ax1.grid(alpha=0.3)
    ax2.semilogy(ep, history.train_mse, label="train")
    if history.val_mse:
        ax2.semilogy(ep, history.val_mse, label="validation")
        if history.best_epoch >= 0:
            ax2.axvline(history.best_epoch + 1, color="k", ls=":", lw=1, label="kept")
    ax2.set_xlabel("epoch")
    ax2.set_ylabel("mean-action squared error")
    ax2.set_title("action error (normalised units)")
    ax2.legend()
    ax2.grid(alpha=0.3, which="both")
    fig.savefig(path, dpi=110)


def observation_space_for(demos: Demonstrations, env_spec_json: str | None) -> gym.Space:
    """The env's observation space (from the dataset's env spec when it has one)."""
    if env_spec_json:
        from gymnasium.envs.registration import EnvSpec

        spec = EnvSpec.from_json(env_spec_json)
        env = gym.make(spec)
        try:
            space = env.observation_space
        finally:
            env.close()
        if space.shape != (demos.observations.shape[1],):
            raise ValueError(
                f"the dataset's env has observations of shape {space.shape}, its arrays "
                f"{demos.observations.shape[1:]}"
            )
        return space
    env = gym.make("tunnelpark_gym:TunnelPark-v0")
    space = env.observation_space
    env.close()
    if space.shape != (demos.observations.shape[1],):
        raise ValueError(
            f"observations of width {demos.observations.shape[1]} do not match TunnelPark-v0's "
            f"default {space.shape}; give a Minari dataset that records its env spec"
        )
    return space


def fit(
    demos: Demonstrations,
    observation_space: gym.Space,
    spec: PolicySpec,
    config: BCConfig,
    progress: bool = True,
    keep_on_interrupt: bool = False,
):
    """Split by episode, fit a normaliser on the training split, train (``keep_on_interrupt``:
    as :func:`train_bc`). Returns ``(model, normalizer, history, train, val)``."""
    rng = seed_everything(config.seed)
    train, val = demos.split(config.val_fraction, rng)
    normalizer = ObsNormalizer.fit((with_mirror(train) if config.mirror else train).observations)
    model = make_ppo(
        observation_space, gym.spaces.Box(-1.0, 1.0, (2,), np.float32), spec, config.seed
    )
    attach_normalizer(model.policy, normalizer)
    history = train_bc(
        model.policy,
        normalizer,
        train,
        val,
        config,
        progress=progress,
        keep_on_interrupt=keep_on_interrupt,
    )
    return model, normalizer, history, train, val
