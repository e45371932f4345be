"""A lean PPO for the native batched env: the training loop of ``train_rl --algo ppo``.

Why not SB3's ``PPO.learn``: its rollout loop runs per step through callbacks, a
``RolloutBuffer`` of numpy copies and per-minibatch Python bookkeeping sized for a handful of
envs; on :class:`tunnelpark_gym.vector.TunnelParkVectorEnv` with hundreds of cars that loop,
not the simulator, is the cost (``docs/notes/rl.md`` has the side-by-side figures). This loop
keeps the same pieces, in tensors:

* the network is an SB3 ``ActorCriticPolicy`` (:func:`tunnelpark_gym.learning.model.make_ppo`),
  so every checkpoint is a plain ``PPO`` zip (``PPO.load``, ``experiments.evaluate``);
* rollouts of ``n_steps`` per car, GAE(lambda), clipped surrogate, clipped value loss (no),
  entropy bonus, global gradient clipping, linear learning-rate decay: PPO as in SB3 and
  CleanRL; a truncated episode bootstraps from the value of its final observation;
* :class:`~tunnelpark_gym.learning.curricula.Shaping`: the progress ``Phi(s') - Phi(s)`` of a
  potential of the goal distance, heading error, speed and (optionally) the offset sideways
  off the goal's axis, the Reeds-Shepp length or the obstacle-aware axle distances of
  :mod:`~tunnelpark_gym.learning.geodesic` (not ``gamma Phi(s') - Phi(s)``,
  which with ``gamma < 1`` pays for standing far from the goal), from the env's infos, added
  to the env's reward; then the reward is divided by a running standard deviation of the
  discounted return (as SB3's ``VecNormalize``);
* ``anchor_coef``: a KL(reference || policy) penalty towards a frozen copy of the starting
  policy (fine-tuning a BC / DAgger policy without wiping it out); ``bc_coef``: a behaviour
  cloning term, the negative log-likelihood of expert actions on ``bc_batch`` demonstration
  states per gradient step (the policy is kept near the expert, not near itself);
  ``value_warmup`` updates that fit the value net only, on the starting policy's own returns,
  before the policy moves;
* :mod:`~tunnelpark_gym.learning.curricula`: the difficulty curriculum and the reverse
  curriculum of starts near the goal (one radius per family, or per kind of scene);
* :mod:`~tunnelpark_gym.learning.replay`: a share of the new episodes replay training scenes
  that failed (prioritised level replay);
* validation every ``eval_every`` updates on fixed validation seeds (never test seeds),
  all episodes at once in one batched env
  (:func:`~tunnelpark_gym.learning.evaluation.evaluate_batched`).

The cars, the shaped reward, the curricula and the rollout buffers are
:class:`~tunnelpark_gym.learning.ppo_rollout.Rollouts`; this module is the settings, the update
and the driver. :func:`train_lean_ppo` runs it and writes ``model.zip`` (last), ``best.zip`` (best validation
success at the target difficulty), ``eval.csv``, ``success_vs_steps.png``, TensorBoard logs
(``tb/``, when tensorboard is installed) and ``run.json``. Ctrl-C stops at the next update and
keeps everything written so far plus the current model.
"""

from __future__ import annotations

import copy
import csv
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planners.validation import check_int, check_number, check_type
from tunnelpark_gym import MAX_EPISODE_STEPS

from .curricula import Curriculum, Shaping, StartCurriculum
from .evaluation import evaluate_batched
from .ppo_rollout import Rollouts
from .replay import SceneReplay

__all__ = [
    "LeanPPOConfig",
    "Shaping",
    "Curriculum",
    "StartCurriculum",
    "SceneReplay",
    "evaluate_batched",
    "train_lean_ppo",
]


# ============================================================================ settings
@dataclass(frozen=True)
class LeanPPOConfig:
    """One run. Sizes: ``n_envs`` cars, ``n_steps`` per car per update, ``epochs`` passes over
    each rollout in minibatches of ``minibatch`` states. The rest are PPO's usual knobs, plus
    ``anchor_coef`` / ``bc_coef`` / ``value_warmup`` (module doc), ``replay`` (scene replay,
    :mod:`~tunnelpark_gym.learning.replay`) and ``eval_every`` updates between validations of
    ``eval_episodes`` episodes. ``stall_cut`` K > 0: a training episode whose car
    has stayed within ``stall_radius`` m of one point for K steps is cut there like a time
    limit (bootstrapped from its value) and the car begins its next episode (0: off).
    ``shield``: the cars drive behind the lidar braking shield
    (:class:`~tunnelpark_gym.learning.shield.LidarShield` with its memory), which is then part
    of the env's dynamics: the policy's sampled action is what PPO scores, the shielded one is
    what the car does. The validations run behind it too."""

    total_steps: int = 10_000_000
    n_envs: int = 256
    n_steps: int = 64
    epochs: int = 4
    minibatch: int = 4096
    lr: float = 3e-4
    lr_decay: bool = True
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = None
    anchor_coef: float = 0.0
    bc_coef: float = 0.0
    bc_batch: int = 1024
    value_warmup: int = 0
    normalize_reward: bool = True
    eval_every: int = 10
    eval_episodes: int = 200
    threads: int = 2
    stall_cut: int = 0
    stall_radius: float = 0.3
    shield: bool = False
    shaping: Shaping = field(default_factory=Shaping)
    curriculum: Curriculum = field(default_factory=Curriculum)
    starts: StartCurriculum = field(default_factory=StartCurriculum)
    replay: SceneReplay = field(default_factory=SceneReplay)

    def __post_init__(self) -> None:
        for name, lo in (("total_steps", 1), ("n_envs", 1), ("n_steps", 1), ("epochs", 1),
                         ("minibatch", 1), ("eval_every", 1), ("eval_episodes", 1),
                         ("value_warmup", 0), ("threads", 0), ("stall_cut", 0),
                         ("bc_batch", 1)):  # fmt: skip
            check_int("LeanPPOConfig", name, getattr(self, name), lo=lo)
        check_number("LeanPPOConfig", "lr", self.lr, 0.0, 1.0, lo_open=True)
        check_number("LeanPPOConfig", "gamma", self.gamma, 0.0, 1.0, lo_open=True)
        check_number("LeanPPOConfig", "gae_lambda", self.gae_lambda, 0.0, 1.0)
        check_number("LeanPPOConfig", "clip", self.clip, 0.0, 1.0, lo_open=True)
        check_number("LeanPPOConfig", "stall_radius", self.stall_radius, 0.0, 100.0, lo_open=True)
        check_type("LeanPPOConfig", "shield", self.shield, bool)
        for name in ("ent_coef", "vf_coef", "max_grad_norm", "anchor_coef", "bc_coef"):
            check_number("LeanPPOConfig", name, getattr(self, name), lo=0.0)
        if self.target_kl is not None:
            check_number("LeanPPOConfig", "target_kl", self.target_kl, lo=0.0, lo_open=True)

    @property
    def updates(self) -> int:
        return max(1, math.ceil(self.total_steps / (self.n_envs * self.n_steps)))


# ============================================================================ helpers
def _gaussian_kl(mu_p, logstd_p, mu_q, logstd_q):
    """KL(p || q) of diagonal Gaussians, summed over the action dimensions."""
    var_p = (2 * logstd_p).exp()
    var_q = (2 * logstd_q).exp()
    return (logstd_q - logstd_p + (var_p + (mu_p - mu_q) ** 2) / (2 * var_q) - 0.5).sum(-1)


def _dist_params(policy, obs):
    dist = policy.get_distribution(obs).distribution
    return dist.mean, dist.stddev.log()


# ============================================================================ the loop
def train_lean_ppo(
    model,
    cfg: LeanPPOConfig,
    families: tuple[str, ...],
    difficulty: float,
    out: Path,
    seed: int,
    val_seeds: list[int],
    max_episode_steps: int | None = None,
    command: str = "",
    progress: bool = True,
    extra: dict | None = None,
    demos=None,
) -> dict[str, Any]:
    """Train ``model`` (an SB3 ``PPO`` whose policy is trained in place) with ``cfg`` on
    ``families`` (dealt round-robin over the cars) at ``difficulty`` (the curriculum's target);
    writes the module doc's files into ``out`` (which must exist) and returns the summary.
    ``demos`` (:class:`~tunnelpark_gym.learning.data.Demonstrations`): the behaviour cloning
    term's states and expert actions, needed when ``cfg.bc_coef > 0``."""
    import torch

    from .tables import plot_success_curve

    bc = None  # the BC term's states and labels
    if cfg.bc_coef > 0:
        if demos is None or len(demos) == 0:
            raise ValueError("LeanPPOConfig.bc_coef > 0 needs demonstrations (demos)")
        bc = (torch.as_tensor(demos.observations), torch.as_tensor(demos.actions))
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(seed)
    policy = model.policy
    policy.set_training_mode(True)
    opt = torch.optim.Adam(policy.parameters(), lr=cfg.lr, eps=1e-5)
    ref = None
    if cfg.anchor_coef > 0:
        ref = copy.deepcopy(policy)
        ref.set_training_mode(False)
        for p in ref.parameters():
            p.requires_grad_(False)
    limit = MAX_EPISODE_STEPS if max_episode_steps is None else max_episode_steps
    roll = Rollouts(cfg, families, difficulty, seed, limit)
    env, near = roll.env, roll.near
    tb = _tensorboard(out / "tb")
    rows: list[dict[str, Any]] = []
    best = -1.0
    t0 = time.perf_counter()
    t_upd = 0.0
    bar = _bar(cfg.updates, progress)
    stopped = False
    update = 0
    try:
        rows.append(_validate(policy, families, difficulty, env.difficulty, val_seeds, 0, 0.0,
                              cfg.shield))  # fmt: skip
        _write_csv(out / "eval.csv", rows)
        best = rows[0]["success_rate"]
        model.save(out / "best.zip")
        t0 = time.perf_counter()
        for update in range(1, cfg.updates + 1):
            frac = 1.0 - (update - 1) / cfg.updates
            lr_now = cfg.lr * frac if cfg.lr_decay else cfg.lr
            for g in opt.param_groups:
                g["lr"] = lr_now
            share = cfg.starts.share(update, cfg.updates)
            policy.set_training_mode(False)
            roll.collect(policy, share)
            td = time.perf_counter()
            adv, ret = roll.advantages(policy)
            stats = _update(policy, ref, opt, cfg, roll.obs_buf, roll.act_buf, roll.logp_buf,
                            adv, ret, value_only=update <= cfg.value_warmup, bc=bc)  # fmt: skip
            t_upd += time.perf_counter() - td
            policy.set_training_mode(False)
            elapsed = time.perf_counter() - t0
            stats.update(_train_stats(roll, share, lr_now, elapsed))
            if tb is not None:
                for k, v in stats.items():
                    tb.add_scalar(f"train/{k}", v, roll.steps)
            if update % cfg.eval_every == 0 or update == cfg.updates:
                row = _validate(policy, families, difficulty, env.difficulty, val_seeds,
                                roll.steps, elapsed, cfg.shield)  # fmt: skip
                if share > 0:  # the reverse curriculum's state, beside the validation
                    row.update(_start_stats(near))
                rows.append(row)
                _write_csv(out / "eval.csv", rows)
                model.num_timesteps = roll.steps
                if tb is not None:
                    for k, v in row.items():
                        if k not in ("timesteps",):
                            tb.add_scalar(f"eval/{k}", v, roll.steps)
                    tb.flush()
                if row["success_rate"] > best:
                    best = row["success_rate"]
                    model.save(out / "best.zip")
                model.save(out / "model.zip")
                cur = cfg.curriculum
                if cur.start is not None and env.difficulty < difficulty - 1e-9:
                    if row["success_train_difficulty"] >= cur.threshold:
                        env.difficulty = min(difficulty, env.difficulty + cur.step)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(
                    steps=roll.steps, sps=f"{roll.steps / elapsed:.0f}", d=f"{env.difficulty:.2f}",
                    r=f"{near.radius:.0f}" if share > 0 else "-",
                    ok=f"{stats.get('train_success', 0):.2f}",
                    val=f"{rows[-1]['success_rate']:.2f}" if rows else "-",
                )  # fmt: skip
    except KeyboardInterrupt:
        stopped = True
    finally:
        if bar is not None:
            bar.close()
    seconds = time.perf_counter() - t0
    steps = roll.steps
    model.num_timesteps = steps
    model.save(out / "model.zip")
    if rows:
        plot_success_curve(rows, out / "success_vs_steps.png", f"lean PPO on {', '.join(families)}")
    if tb is not None:
        tb.close()
    summary = {
        "command": command,
        "algo": "PPO",
        "trainer": "lean",
        "env_id": "TunnelPark-v0",
        "families": list(families),
        "difficulty": difficulty,
        "max_episode_steps": limit,
        "seed": seed,
        "timesteps": steps,
        "updates": update,
        "interrupted": stopped,
        "train_seconds": seconds,
        "steps_per_second": steps / max(seconds, 1e-9),
        "seconds_env": roll.t_env,
        "seconds_inference": roll.t_net,
        "seconds_update": t_upd,
        "config": asdict(cfg),
        "validation_seeds": [int(val_seeds[0]), int(val_seeds[-1])] if val_seeds else [],
        "eval": rows,
        "reward_scale": roll.scaler.std if roll.scaler is not None else 1.0,
        "stall_cuts": roll.cuts,
        "replays": roll.replay.replays if roll.replay is not None else 0,
        "best_success_rate": best,
        "final_success_rate": rows[-1]["success_rate"] if rows else math.nan,
        **(extra or {}),
    }
    (out / "run.json").write_text(json.dumps(summary, indent=2) + "\n")
    env.close()
    if stopped:
        raise KeyboardInterrupt
    return summary


def _train_stats(roll: Rollouts, share: float, lr_now: float, elapsed: float) -> dict[str, Any]:
    """The per-update training figures beside the update's losses (TensorBoard ``train/``)."""
    stats: dict[str, Any] = {
        "lr": lr_now,
        "train_difficulty": roll.env.difficulty,
        "start_radius": roll.near.radius if share > 0 else 0.0,
        "near_share": share,
        "stall_cuts": roll.cuts,
    }
    if roll.shield is not None:
        stats["shield_braked"] = roll.braked
    if roll.replay is not None:
        stats["replay_buffer"] = len(roll.replay.buffer)
        stats["replay_success"] = roll.replay.success_rate
    if share > 0:
        stats["near_success"] = roll.near.last_rate
    if roll.ep_success:
        stats["train_success"] = float(np.mean(roll.ep_success[-2000:]))
        stats["train_return"] = float(np.mean(roll.ep_returns[-2000:]))
    stats["steps_per_second"] = roll.steps / elapsed
    return stats


def _start_stats(near) -> dict[str, Any]:
    """The start curriculum's radius and success, overall and per family or scene kind."""
    row: dict[str, Any] = {"start_radius": near.radius, "near_success": near.last_rate}
    for g, label in enumerate(near.labels):
        key = label.replace(":", "_")
        row[f"start_radius_{key}"] = float(near.radii[g])
        row[f"near_success_{key}"] = float(near.rates[g])
    return row


def _values_only(policy, obs):
    """The value net's output with no gradient into a features extractor the policy shares
    (SB3's default): a value-only update then leaves the actions exactly as they were, also
    for extractors with weights (RingLidar's convolutions)."""
    import torch
    from stable_baselines3.common.policies import BasePolicy

    if getattr(policy, "share_features_extractor", False):
        with torch.no_grad():
            feats = BasePolicy.extract_features(policy, obs, policy.features_extractor)
    else:
        feats = BasePolicy.extract_features(policy, obs, policy.vf_features_extractor)
    return policy.value_net(policy.mlp_extractor.forward_critic(feats))


def _update(policy, ref, opt, cfg: LeanPPOConfig, b_obs, b_act, b_logp, adv, ret, value_only,
            bc=None):  # fmt: skip
    import torch

    policy.set_training_mode(True)
    T, n = adv.shape
    N = T * n
    obs = b_obs.reshape(N, -1)
    act = b_act.reshape(N, 2)
    old_logp = b_logp.reshape(N)
    advt = torch.as_tensor(adv.reshape(N), dtype=torch.float32)
    rett = torch.as_tensor(ret.reshape(N), dtype=torch.float32)
    mb = min(cfg.minibatch, N)
    clipfracs, kls, pls, vls, anchors, bcs = [], [], [], [], [], []
    for _ in range(cfg.epochs):
        perm = torch.randperm(N)
        for s in range(0, N - mb + 1, mb):
            idx = perm[s : s + mb]
            o = obs[idx]
            if value_only:
                v = _values_only(policy, o).squeeze(-1)
                loss = 0.5 * ((v - rett[idx]) ** 2).mean()
                vls.append(loss.item())
            else:
                v, logp, ent = policy.evaluate_actions(o, act[idx])
                v = v.squeeze(-1)
                ratio = (logp - old_logp[idx]).exp()
                a = advt[idx]
                a = (a - a.mean()) / (a.std() + 1e-8)
                pl = -torch.min(ratio * a, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * a).mean()
                vl = 0.5 * ((v - rett[idx]) ** 2).mean()
                loss = pl + cfg.vf_coef * vl
                if ent is not None and cfg.ent_coef:
                    loss = loss - cfg.ent_coef * ent.mean()
                if ref is not None:
                    with torch.no_grad():
                        mu_r, ls_r = _dist_params(ref, o)
                    mu, ls = _dist_params(policy, o)
                    anchor = _gaussian_kl(mu_r, ls_r, mu, ls).mean()
                    loss = loss + cfg.anchor_coef * anchor
                    anchors.append(anchor.item())
                if bc is not None:  # the expert's actions on demonstration states
                    j = torch.randint(bc[0].shape[0], (cfg.bc_batch,))
                    nll = -policy.get_distribution(bc[0][j]).log_prob(bc[1][j]).mean()
                    loss = loss + cfg.bc_coef * nll
                    bcs.append(nll.item())
                with torch.no_grad():
                    lr_ = logp - old_logp[idx]
                    kls.append(float(((lr_.exp() - 1) - lr_).mean()))
                    clipfracs.append(float(((ratio - 1).abs() > cfg.clip).float().mean()))
                pls.append(pl.item())
                vls.append(vl.item())
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
            opt.step()
        if cfg.target_kl is not None and kls and kls[-1] > cfg.target_kl:
            break
    out = {"value_loss": float(np.mean(vls)) if vls else 0.0}
    if pls:
        out.update(policy_loss=float(np.mean(pls)), approx_kl=float(np.mean(kls)),
                   clip_fraction=float(np.mean(clipfracs)))  # fmt: skip
    if anchors:
        out["anchor_kl"] = float(np.mean(anchors))
    if bcs:
        out["bc_nll"] = float(np.mean(bcs))
    with torch.no_grad():
        out["std"] = float(policy.log_std.exp().mean())
    return out


def _validate(policy, families, target_d, train_d, seeds, steps, elapsed,
              shield: bool = False) -> dict[str, Any]:  # fmt: skip
    families = tuple(dict.fromkeys(families))  # a family listed twice weights training only
    if shield:  # evaluate_batched's first step clears the memory of every car
        from .shield import LidarShield, ShieldedModel

        policy = ShieldedModel(policy, LidarShield())
    res = evaluate_batched(policy, families, target_d, seeds)
    row: dict[str, Any] = {
        "timesteps": steps,
        "seconds": round(elapsed, 1),
        "train_difficulty": train_d,
        "success_rate": res["all"]["success"],
        "collision_rate": res["all"]["collision"],
        "timeout_rate": res["all"]["timeout"],
        "mean_reward": res["all"]["mean_reward"],
    }
    for f in families:
        row[f"success_{f}"] = res[f]["success"]
    if abs(train_d - target_d) > 1e-9:
        row["success_train_difficulty"] = evaluate_batched(policy, families, train_d, seeds)["all"][
            "success"
        ]
    else:
        row["success_train_difficulty"] = row["success_rate"]
    return row


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)


def _tensorboard(path: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard not installed: the CSV and run.json still hold it all
        return None
    return SummaryWriter(str(path))


def _bar(total: int, progress: bool):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="update", dynamic_ncols=True)
