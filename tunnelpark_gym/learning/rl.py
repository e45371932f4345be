"""Reinforcement-learning baselines on TunnelPark with stable-baselines3: PPO, SAC, SAC + HER
(:func:`train` with an :class:`RLConfig`, behind ``python -m experiments.train_rl``).

* ``ppo``: ``PPO("MlpPolicy")`` on ``TunnelPark-v0`` (flat observations) on K vectorised envs;
  ``--init MODEL`` starts from a behaviour-cloning / DAgger policy (``experiments.train_bc``:
  the same network shape, its weights copied, the value net included as saved).
* ``sac``: ``SAC("MlpPolicy")`` on ``TunnelPark-v0``; with ``--her`` ``SAC("MultiInputPolicy")``
  on ``TunnelParkGoal-v0`` (its registration wraps it in ``GoalEnvCompat``, which exposes
  ``compute_reward`` to SB3) with a ``HerReplayBuffer`` (4 future goals per transition,
  ``copy_info_dict=True``: the reward reads the step's speed and collision flag); learning
  starts after at least one full episode per env (HER samples finished episodes only).
* ``--family``: one family, or several drawn uniformly at every reset (:class:`FamilyMix`).

Every ``--eval-freq`` environment steps (summed over the K envs) the policy runs
``--eval-episodes`` deterministic episodes on the same validation scenarios (seeds from
:func:`tunnelpark_gym.learning.data.data_seeds`, stage 980+: never used by any dataset nor by the report)
with SB3's ``evaluate_policy``; the success rate against environment steps goes to
``DIR/eval.csv`` and ``DIR/success_vs_steps.png``. The final model is ``DIR/model.zip``
(``PPO.load`` / ``SAC.load``), ``DIR/run.json`` holds the command, seed, budget and figures.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from planners.validation import check_choice, check_int, check_number, check_type
from tunnelpark_gym import MAX_EPISODE_STEPS

from .curricula import START_MODES
from .data import data_seeds, train_env_seed
from .model import load_ppo
from .tables import plot_success_curve

__all__ = [
    "VEC_KINDS",
    "TRAINERS",
    "RLConfig",
    "FamilyMix",
    "make_vec_env",
    "train",
    "plot_success_curve",
]

ENV_FLAT = "tunnelpark_gym:TunnelPark-v0"
#: how the training envs are batched (RLConfig.vec)
VEC_KINDS = ("native", "dummy", "subproc")
#: PPO's training loops (RLConfig.trainer): this package's lean loop or SB3's ``learn``
TRAINERS = ("lean", "sb3")
ENV_GOAL = "tunnelpark_gym:TunnelParkGoal-v0"


#: RLConfig fields only the lean PPO loop reads (another trainer refuses them when set)
_LEAN_ONLY = (
    "shaping", "shaping_lateral", "shaping_lateral_lead", "shaping_heading", "shaping_position",
    "shaping_reeds_shepp", "shaping_geodesic", "difficulty_start", "start_share",
    "start_shrink_below", "start_per_kind", "anchor", "value_warmup", "stall_cut",
    "shield", "scene_replay", "scene_replay_tries", "bc_data", "bc_coef", "net_arch", "activation",
    "log_std_init", "goal_zoom", "lidar_conv", "lidar_kernel",
)  # fmt: skip
_NETWORK = ("net_arch", "activation", "log_std_init", "goal_zoom", "lidar_conv", "lidar_kernel")


@dataclass(frozen=True)
class RLConfig:
    """A baseline run (module doc): ``algo`` "ppo" or "sac", ``her`` (SAC only), ``init`` (PPO
    only: a BC / DAgger model to start from), ``timesteps`` (env steps, all envs), ``seed``,
    ``out`` (folder), ``n_envs`` vectorised as ``vec`` ("native": the batched
    :class:`tunnelpark_gym.vector.TunnelParkVectorEnv` behind SB3's ``VecEnv`` interface, one
    call steps every car, the families dealt round-robin over the cars; "dummy" or "subproc":
    SB3's wrappers of single envs, the family drawn per reset), ``family``, ``difficulty``, ``max_episode_steps`` (training envs' limit;
    None: the registration's), ``eval_freq`` / ``eval_episodes``, ``lr``, ``n_steps`` (PPO),
    ``learning_starts`` (SAC), ``threads`` (torch; 0: its default), ``no_progress``. A bad
    value raises ``ValueError`` naming the option."""

    algo: str
    timesteps: int
    out: str
    her: bool = False
    init: str | None = None
    seed: int = 0
    n_envs: int = 4
    vec: str = "native"
    family: tuple[str, ...] = ("parallel", "perpendicular")
    difficulty: float = 0.5
    max_episode_steps: int | None = None
    eval_freq: int = 10_000
    eval_episodes: int = 20
    lr: float = 3e-4
    n_steps: int = 512
    learning_starts: int = 5_000
    threads: int = 1
    no_progress: bool = False
    trainer: str | None = None
    gamma: float = 0.99
    epochs: int = 4
    minibatch: int = 4096
    ent_coef: float = 0.0
    shaping: float = 1.0
    shaping_lateral: float = 0.0
    shaping_lateral_lead: bool = False
    shaping_heading: float = 1.0
    shaping_position: float = 1.0
    shaping_reeds_shepp: float = 0.0
    shaping_geodesic: float = 0.0
    difficulty_start: float | None = None
    curriculum_threshold: float = 0.6
    start_share: float = 0.0
    start_radius: float = 0.5
    start_threshold: float = 0.5
    start_shrink_below: float = 0.0
    start_mode: str = "line"
    start_per_kind: bool = False
    anchor: float = 0.0
    value_warmup: int = 0
    net_arch: tuple[int, ...] = (256, 256)
    activation: str = "tanh"
    log_std_init: float = -0.5
    goal_zoom: float = 0.5
    lidar_conv: tuple[int, ...] = ()
    lidar_kernel: int = 5
    stall_cut: int = 0
    stall_radius: float = 0.3
    shield: bool = False
    scene_replay: float = 0.0
    scene_replay_tries: int = 4
    bc_data: tuple[str, ...] = ()
    bc_coef: float = 0.0

    @property
    def lean(self) -> bool:
        """Whether this run uses :mod:`tunnelpark_gym.learning.ppo`'s loop (PPO only)."""
        return self.algo == "ppo" and self.trainer == "lean"

    def __post_init__(self) -> None:
        from tunnelpark_gym.scenarios import FAMILIES

        own = "RLConfig"
        check_choice(own, "algo", self.algo, ("ppo", "sac"))
        check_choice(own, "vec", self.vec, VEC_KINDS)
        if self.trainer is None:  # the lean loop steps the batched env only
            object.__setattr__(self, "trainer", "lean" if self.vec == "native" else "sb3")
        check_choice(own, "trainer", self.trainer, TRAINERS)
        if self.lean and self.vec != "native":
            raise ValueError("--trainer lean needs --vec native (use --trainer sb3 otherwise)")
        check_number(own, "gamma", self.gamma, 0.0, 1.0, lo_open=True)
        check_int(own, "epochs", self.epochs, lo=1)
        check_int(own, "minibatch", self.minibatch, lo=1)
        check_int(own, "value_warmup", self.value_warmup, lo=0)
        check_int(own, "stall_cut", self.stall_cut, lo=0)
        check_number(own, "stall_radius", self.stall_radius, 0.0, 100.0, lo_open=True)
        check_type(own, "shield", self.shield, bool)
        check_number(own, "scene_replay", self.scene_replay, 0.0, 1.0)
        check_int(own, "scene_replay_tries", self.scene_replay_tries, lo=1)
        object.__setattr__(self, "bc_data", tuple(str(x) for x in self.bc_data or ()))
        check_number(own, "bc_coef", self.bc_coef, lo=0.0)
        if (self.bc_coef > 0) != bool(self.bc_data):
            raise ValueError("--bc-coef and --bc-data go together (the BC term's weight and data)")
        object.__setattr__(self, "net_arch", tuple(self.net_arch))
        object.__setattr__(self, "lidar_conv", tuple(self.lidar_conv or ()))
        if not self.lean:  # options only the lean loop reads: never ignored silently
            defaults = {f.name: f.default for f in fields(self)}
            for name in _LEAN_ONLY:
                if getattr(self, name) != defaults[name]:
                    flag = "--" + name.replace("_", "-")
                    raise ValueError(f"{flag} needs the lean loop (--algo ppo --vec native)")
        for name in ("ent_coef", "shaping", "shaping_lateral", "shaping_heading",
                     "shaping_position", "shaping_reeds_shepp", "shaping_geodesic",
                     "anchor"):  # fmt: skip
            check_number(own, name, getattr(self, name), lo=0.0)
        check_number(own, "curriculum_threshold", self.curriculum_threshold, 0.0, 1.0)
        check_number(own, "start_share", self.start_share, 0.0, 1.0)
        check_number(own, "start_radius", self.start_radius, 0.0, 100.0, lo_open=True)
        check_number(own, "start_threshold", self.start_threshold, 0.0, 1.0)
        check_number(own, "start_shrink_below", self.start_shrink_below, 0.0, self.start_threshold)
        check_choice(own, "start_mode", self.start_mode, START_MODES)
        if self.difficulty_start is not None:
            check_number(own, "difficulty_start", self.difficulty_start, 0.0, 1.0)
        if self.her and self.algo != "sac":
            raise ValueError("--her needs --algo sac")
        if self.init and self.algo != "ppo":
            raise ValueError("--init needs --algo ppo (a BC policy is a PPO policy)")
        for name in ("timesteps", "n_envs", "eval_freq", "eval_episodes", "n_steps"):
            check_int(own, name, getattr(self, name), lo=1)
        check_int(own, "eval_episodes", self.eval_episodes, 1, 1000)
        if self.max_episode_steps is not None:
            check_int(own, "max_episode_steps", self.max_episode_steps, lo=1)
        check_int(own, "threads", self.threads, lo=0)
        check_int(own, "learning_starts", self.learning_starts, lo=0)
        check_number(own, "difficulty", self.difficulty, 0.0, 1.0)
        check_number(own, "lr", self.lr, lo=0, lo_open=True)
        object.__setattr__(self, "family", tuple(self.family))
        for f in self.family:
            if f not in FAMILIES:
                raise ValueError(f"unknown family {f!r}; choose from {FAMILIES}")
        if self.init and not Path(self.init).is_file():
            raise ValueError(f"--init {self.init!r} does not exist")
        if self.init:  # the network is the --init model's: its options would be ignored
            defaults = {f.name: f.default for f in fields(self)}
            for name in _NETWORK:
                if getattr(self, name) != defaults[name]:
                    flag = "--" + name.replace("_", "-")
                    raise ValueError(f"{flag} cannot change the network of --init {self.init!r}")
        from .model import PolicySpec  # the network's options, checked before any work

        PolicySpec(self.net_arch, self.activation, self.log_std_init, self.goal_zoom,
                   self.lidar_conv, self.lidar_kernel)  # fmt: skip


class FamilyMix(gym.Wrapper):
    """Draw the scenario family of every episode uniformly from ``families`` (reset option).

    The draw uses a generator seeded at the first seeded reset (from that seed), so seeded
    runs repeat. With one family it only passes it on."""

    def __init__(self, env: gym.Env, families: tuple[str, ...], difficulty: float):
        super().__init__(env)
        self.families = tuple(families)
        self.difficulty = float(difficulty)
        self._rng = np.random.default_rng(0)

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self._rng = np.random.default_rng([int(seed), 17])
        opts = dict(options or {})
        if "scenario" not in opts:
            fam = self.families[int(self._rng.integers(len(self.families)))]
            opts.setdefault("family", fam)
            opts.setdefault("difficulty", self.difficulty)
        return self.env.reset(seed=seed, options=opts)

    def compute_reward(self, achieved_goal, desired_goal, info):
        return self.env.compute_reward(achieved_goal, desired_goal, info)


def _make_env(env_id: str, families: tuple[str, ...], difficulty: float, max_steps: int | None):
    def thunk():
        kwargs = {} if max_steps is None else {"max_episode_steps": int(max_steps)}
        env = gym.make(env_id, **kwargs)
        return FamilyMix(env, families, difficulty)

    return thunk


def make_vec_env(
    env_id: str,
    n_envs: int,
    families,
    difficulty: float,
    vec: str,
    seed: int,
    max_steps: int | None = None,
):
    """K envs of ``env_id`` as one SB3 ``VecEnv``, monitored and seeded ``seed, seed + 1,
    ...``; ``max_steps`` replaces the registered step limit. ``vec="native"``: the batched env
    (:func:`tunnelpark_gym.vector.sb3.make_vec_env`, car i of family ``families[i % len]``);
    "dummy" / "subproc": SB3's ``DummyVecEnv`` / ``SubprocVecEnv`` over single envs."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor

    if vec == "native":
        from tunnelpark_gym import MAX_EPISODE_STEPS as limit
        from tunnelpark_gym.vector.sb3 import make_vec_env as native

        fams = tuple(families)
        return native(
            n_envs,
            seed=seed,
            goal=env_id == ENV_GOAL,
            family=[fams[i % len(fams)] for i in range(n_envs)],
            difficulty=difficulty,
            max_episode_steps=limit if max_steps is None else int(max_steps),
        )

    fns = [_make_env(env_id, tuple(families), difficulty, max_steps) for _ in range(n_envs)]
    if vec == "subproc" and n_envs > 1:
        venv = VecMonitor(SubprocVecEnv(fns, start_method="spawn"), info_keywords=("is_success",))
    else:
        venv = DummyVecEnv([lambda f=f: Monitor(f(), info_keywords=("is_success",)) for f in fns])
    venv.seed(seed)
    return venv


class SuccessCurve:
    """An SB3 callback (built lazily so that importing this module stays light) that evaluates
    the policy every ``eval_freq`` env steps on fixed seeded scenarios and keeps the rows."""

    @staticmethod
    def make(eval_env, eval_freq: int, n_episodes: int, seeds: list[int], csv_path: Path):
        from stable_baselines3.common.callbacks import BaseCallback
        from stable_baselines3.common.evaluation import evaluate_policy

        class _Callback(BaseCallback):
            def __init__(self):
                super().__init__()
                self.rows: list[dict[str, float]] = []
                self._next = 0

            def _evaluate(self) -> None:
                successes: list[bool] = []

                def grab(locals_: dict[str, Any], _globals) -> None:
                    if locals_["done"]:
                        successes.append(bool(locals_["info"].get("is_success", False)))

                eval_env.seed(seeds[0])
                t0 = time.perf_counter()
                rewards, lengths = evaluate_policy(
                    self.model, eval_env, n_eval_episodes=n_episodes, deterministic=True,
                    callback=grab, warn=False, return_episode_rewards=True,
                )  # fmt: skip
                row = {
                    "timesteps": int(self.num_timesteps),
                    "success_rate": float(np.mean(successes)) if successes else math.nan,
                    "mean_reward": float(np.mean(rewards)),
                    "mean_length": float(np.mean(lengths)),
                    "episodes": len(rewards),
                    "eval_seconds": time.perf_counter() - t0,
                    "wall_seconds": time.perf_counter() - self._t0,
                }
                self.rows.append(row)
                with open(csv_path, "w", newline="") as fh:
                    w = csv.DictWriter(fh, fieldnames=list(row))
                    w.writeheader()
                    w.writerows(self.rows)
                if self.verbose:
                    print(f"{row['timesteps']} steps: success {100 * row['success_rate']:.0f}%")

            def _on_training_start(self) -> None:
                self._t0 = time.perf_counter()
                self._evaluate()
                self._next = self.num_timesteps + eval_freq

            def _on_step(self) -> bool:
                if self.num_timesteps >= self._next:
                    self._evaluate()
                    self._next += eval_freq
                return True

            def _on_training_end(self) -> None:
                if not self.rows or self.rows[-1]["timesteps"] != self.num_timesteps:
                    self._evaluate()

        return _Callback()


def train(args: RLConfig, command: str) -> dict[str, Any]:
    """Build, (optionally) initialise, train and save the model in ``args.out`` (made here;
    it must not exist); returns the run summary (also written as ``run.json``)."""
    import torch
    from stable_baselines3 import PPO, SAC, HerReplayBuffer

    out = Path(args.out)
    out.mkdir(parents=True)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.lean:
        try:
            return _train_lean(args, command, out)
        except ValueError:  # bad input found before anything was written: no empty folder left
            if not any(out.iterdir()):
                out.rmdir()
            raise
    env_id = ENV_GOAL if args.her else ENV_FLAT
    fams = tuple(args.family)
    limit = args.max_episode_steps
    # training scenes from data seeds (never the evaluation seeds below DATA_SEED_BASE)
    venv = make_vec_env(
        env_id, args.n_envs, fams, args.difficulty, args.vec, train_env_seed(args.seed), limit
    )
    # evaluation always on the registered env (the step limit of the report)
    eval_env = make_vec_env(env_id, 1, fams, args.difficulty, "dummy", 0)
    if args.algo == "ppo":
        kwargs: dict[str, Any] = {
            "n_steps": args.n_steps,
            "batch_size": min(args.minibatch, args.n_envs * args.n_steps),
            "n_epochs": args.epochs,
            "gamma": args.gamma,
            "gae_lambda": 0.95,
            "learning_rate": args.lr,
            "ent_coef": 0.0,
            "clip_range": 0.2,
        }
        if args.init:
            init = load_ppo(args.init)
            model = PPO(
                "MlpPolicy", venv, policy_kwargs=init.policy_kwargs, seed=args.seed,
                device="cpu", verbose=0, **kwargs,
            )  # fmt: skip
            if init.observation_space.shape != venv.observation_space.shape:
                raise ValueError(
                    f"--init {args.init!r} has observations {init.observation_space.shape},"
                    f" the env {venv.observation_space.shape}"
                )
            model.policy.load_state_dict(init.policy.state_dict())
        else:
            model = PPO(
                "MlpPolicy", venv, policy_kwargs={"net_arch": {"pi": [256, 256], "vf": [256, 256]}},
                seed=args.seed, device="cpu", verbose=0, **kwargs,
            )  # fmt: skip
    else:
        learning_starts = min(args.learning_starts, args.timesteps // 2)
        if args.her:  # HER samples finished episodes only: let every env finish one first
            episode = limit or MAX_EPISODE_STEPS
            learning_starts = max(learning_starts, args.n_envs * (episode + 1))
        kwargs = {
            "learning_rate": args.lr,
            "buffer_size": min(1_000_000, max(10_000, args.timesteps)),
            "learning_starts": learning_starts,
            "batch_size": 256,
            "gamma": 0.99,
            "tau": 0.005,
            "train_freq": 1,
            "gradient_steps": 1,
            "policy_kwargs": {"net_arch": [256, 256]},
        }
        if args.her:
            kwargs["replay_buffer_class"] = HerReplayBuffer
            kwargs["replay_buffer_kwargs"] = {
                "n_sampled_goal": 4,
                "goal_selection_strategy": "future",
                "copy_info_dict": True,
            }
        model = SAC(
            "MultiInputPolicy" if args.her else "MlpPolicy", venv, seed=args.seed, device="cpu",
            verbose=0, **kwargs,
        )  # fmt: skip
    seeds = data_seeds(args.seed, 980, args.eval_episodes)
    cb = SuccessCurve.make(eval_env, args.eval_freq, args.eval_episodes, seeds, out / "eval.csv")
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.timesteps, callback=cb, progress_bar=not args.no_progress)
    seconds = time.perf_counter() - t0
    model.save(out / "model.zip")
    name = args.algo.upper() + (" + HER" if args.her else "") + (" (BC init)" if args.init else "")
    plot_success_curve(cb.rows, out / "success_vs_steps.png", f"{name} on {', '.join(fams)}")
    summary = {
        "command": command,
        "algo": args.algo,
        "her": bool(args.her),
        "init": args.init,
        "env_id": env_id,
        "families": list(fams),
        "difficulty": args.difficulty,
        "max_episode_steps": limit or MAX_EPISODE_STEPS,
        "timesteps": int(model.num_timesteps),
        "n_envs": args.n_envs,
        "seed": args.seed,
        "train_seconds": seconds,
        "steps_per_second": model.num_timesteps / max(seconds, 1e-9),
        "eval": cb.rows,
        "final_success_rate": cb.rows[-1]["success_rate"] if cb.rows else math.nan,
    }
    (out / "run.json").write_text(json.dumps(summary, indent=2) + "\n")
    venv.close()
    eval_env.close()
    return summary


def _train_lean(args: RLConfig, command: str, out: Path) -> dict[str, Any]:
    """PPO with :func:`tunnelpark_gym.learning.ppo.train_lean_ppo` (``--trainer lean``)."""
    from .model import PolicySpec, make_ppo
    from .ppo import Curriculum, LeanPPOConfig, Shaping, StartCurriculum, train_lean_ppo
    from .replay import SceneReplay

    probe = gym.make(ENV_FLAT)
    demos = summaries = None
    if args.bc_data:  # the expert's labels, mirrored as the BC fits use them
        from .data import load_datasets, with_mirror

        try:
            demos, summaries = load_datasets(args.bc_data)
        except (OSError, KeyError) as exc:
            raise ValueError(f"--bc-data: {exc}") from None
        if demos.observations.shape[1:] != probe.observation_space.shape:
            raise ValueError(
                f"--bc-data holds observations {demos.observations.shape[1:]}, the env"
                f" {probe.observation_space.shape}"
            )
        demos = with_mirror(demos)
    if args.init:
        model = load_ppo(args.init)
        if model.observation_space.shape != probe.observation_space.shape:
            raise ValueError(
                f"--init {args.init!r} has observations {model.observation_space.shape},"
                f" the env {probe.observation_space.shape}"
            )
    else:
        spec = PolicySpec(
            args.net_arch, args.activation, args.log_std_init, args.goal_zoom,
            args.lidar_conv, args.lidar_kernel,
        )  # fmt: skip
        model = make_ppo(probe.observation_space, probe.action_space, spec, args.seed)
    probe.close()
    per_update = args.n_envs * args.n_steps
    cfg = LeanPPOConfig(
        total_steps=args.timesteps,
        n_envs=args.n_envs,
        n_steps=args.n_steps,
        epochs=args.epochs,
        minibatch=args.minibatch,
        lr=args.lr,
        gamma=args.gamma,
        ent_coef=args.ent_coef,
        anchor_coef=args.anchor,
        bc_coef=args.bc_coef,
        value_warmup=args.value_warmup,
        eval_every=max(1, args.eval_freq // per_update),
        eval_episodes=args.eval_episodes,
        threads=args.threads,
        stall_cut=args.stall_cut,
        stall_radius=args.stall_radius,
        shield=args.shield,
        shaping=Shaping(
            scale=args.shaping,
            lateral=args.shaping_lateral,
            lateral_lead=args.shaping_lateral_lead,
            heading=args.shaping_heading,
            position=args.shaping_position,
            reeds_shepp=args.shaping_reeds_shepp,
            geodesic=args.shaping_geodesic,
        ),
        curriculum=Curriculum(start=args.difficulty_start, threshold=args.curriculum_threshold),
        starts=StartCurriculum(
            fraction=args.start_share,
            radius_start=args.start_radius,
            threshold=args.start_threshold,
            shrink_below=args.start_shrink_below,
            mode=args.start_mode,
            per_kind=args.start_per_kind,
        ),
        replay=SceneReplay(share=args.scene_replay, tries=args.scene_replay_tries),
    )
    seeds = data_seeds(args.seed, 980, args.eval_episodes)
    extra = {"init": args.init, "n_envs": args.n_envs, "her": False}
    if demos is not None:
        extra["bc_data"] = summaries
        extra["bc_states"] = len(demos)
    return train_lean_ppo(
        model, cfg, tuple(args.family), args.difficulty, out, args.seed, seeds,
        max_episode_steps=args.max_episode_steps, command=command,
        progress=not args.no_progress, extra=extra, demos=demos,
    )  # fmt: skip
