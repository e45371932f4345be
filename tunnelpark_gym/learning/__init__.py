"""The learning library of TunnelPark: demonstrations, the learner's network, behaviour
cloning, DAgger, the RL baselines, one episode runner, one task runner and the evaluation.

=================  =========================================================================
module             job
=================  =========================================================================
``data``         demonstration arrays, seeds, Minari / npz reading
``model``        the learner's network, normaliser folding, saving and loading
``features``     GoalZoom and RingLidar, the features extractors (import torch)
``bc``           behaviour cloning
``policy``       the policy interface and loading policies by name or path
``rollout``      the one episode runner, DAgger's labelled rollouts and their Collector
``workers``      the one task runner: this process, local processes or Ray actors
``evaluation``   evaluate, summaries, the table, output files
``plots``        the evaluation's pictures and videos
``demos``        expert demonstrations written as Minari datasets
``labeller``     DAgger's labellers
``dagger``       DAgger
``shares``       how a DAgger round shares its rollouts between families and difficulties
``rl``           the RL baselines (SB3 PPO / SAC / SAC + HER; ``train_rl``'s work)
``ppo``          the lean PPO loop on the batched env, fine-tuning, batched validation
``curricula``    its progress shaping, difficulty curriculum and near-goal starts
``geodesic``     the shaping's obstacle-aware axle distances (per-scene grid fields)
``replay``       its replay of failed training scenes (prioritised level replay)
``tables``       the comparison report's tables and charts
``config``       CLI options and TOML run settings
=================  =========================================================================

The command-line programs in ``experiments/`` parse arguments, call into this library and print.
Every public name is also reachable here (``tunnelpark_gym.learning.Demonstrations``); the
submodules are imported on first use, so importing this package imports neither torch nor
stable-baselines3 nor the expert's solvers.
"""

from __future__ import annotations

import importlib
from typing import Any

#: public name -> the submodule that defines it
_WHERE: dict[str, str] = {
    # data: demonstration arrays, seeds, Minari / npz reading
    "ENV_ID": "data",
    "DATA_SEED_BASE": "data",
    "data_seeds": "data",
    "train_env_seed": "data",
    "mix_seed": "data",
    "Demonstrations": "data",
    "mirror_observations": "data",
    "mirror_actions": "data",
    "with_mirror": "data",
    "load_minari": "data",
    "load_datasets": "data",
    # model: the learner's network, normaliser folding, saving and loading
    "ObsNormalizer": "model",
    "PolicySpec": "model",
    "make_ppo": "model",
    "export_ppo": "model",
    "fold_normalizer": "model",
    "unfold_normalizer": "model",
    "attach_normalizer": "model",
    "widen_for_goal_zoom": "model",
    "load_ppo": "model",
    "load_for_training": "model",
    "quiet_alias_warnings": "model",
    # features: GoalZoom and RingLidar, the features extractors (import torch)
    "GoalZoom": "features",
    "RingLidar": "features",
    "GOAL_INDEX": "features",
    # bc: behaviour cloning
    "BCConfig": "bc",
    "BCHistory": "bc",
    "train_bc": "bc",
    "action_mse": "bc",
    "fit": "bc",
    "observation_space_for": "bc",
    "plot_curves": "bc",
    "seed_everything": "bc",
    # policy: the policy interface and loading policies by name or path
    "Policy": "policy",
    "ExpertPolicy": "policy",
    "NoisyExpertPolicy": "policy",
    "NOISE_STREAM": "policy",
    "RandomPolicy": "policy",
    "SB3Policy": "policy",
    "PolicyUnavailable": "policy",
    "load_policy": "policy",
    "register_policy": "policy",
    "policy_names": "policy",
    "detect_sb3_algorithm": "policy",
    "load_sb3": "policy",
    "ENV_FLAT": "policy",
    "ENV_GOAL": "policy",
    # rollout: the one episode runner, DAgger's labelled rollouts and their Collector
    "OUTCOMES": "rollout",
    "EpisodeResult": "rollout",
    "Transitions": "rollout",
    "run_episode": "rollout",
    "failed_episode": "rollout",
    "gear_changes": "rollout",
    "path_length": "rollout",
    "RolloutSettings": "rollout",
    "EpisodeRecord": "rollout",
    "LabelledPolicy": "rollout",
    "labelled_episode": "rollout",
    "records_to_demos": "rollout",
    "Collector": "rollout",
    "collect": "rollout",
    # workers: the one task runner: this process, local processes or Ray actors
    "TaskError": "workers",
    "Interrupted": "workers",
    "TaskPool": "workers",
    "run_tasks": "workers",
    "ray_available": "workers",
    "BACKENDS": "workers",
    "interruptible": "workers",
    # evaluation: evaluate, summaries, the table, output files
    "EVAL_FAMILIES": "evaluation",
    "SUMMARY_FIELDS": "evaluation",
    "evaluate": "evaluation",
    "summarise": "evaluation",
    "summary_rows": "evaluation",
    "success_rate": "evaluation",
    "markdown_table": "evaluation",
    "json_ready": "evaluation",
    "write_outputs": "evaluation",
    "prepare_out": "evaluation",
    "check_family": "evaluation",
    "make_env": "evaluation",
    # plots: the evaluation's pictures and videos
    "plot_rates": "plots",
    "plot_trajectories": "plots",
    "plot_case_trajectories": "plots",
    "record_videos": "plots",
    # demos: expert demonstrations written as Minari datasets
    "DemoReport": "demos",
    "DemosInterrupted": "demos",
    "generate": "demos",
    "load_demos": "demos",
    "episode_buffer": "demos",
    "DEMO_FAMILIES": "demos",
    # labeller: DAgger's labellers
    "LabellerConfig": "labeller",
    "PlanFollowLabeller": "labeller",
    "match": "labeller",
    "interpolated": "labeller",
    "expert_labeller": "labeller",
    "follow_labeller": "labeller",
    "REPLAN_EVERY": "labeller",
    "LABELLERS": "labeller",
    # dagger: DAgger
    "DaggerConfig": "dagger",
    "RoundStats": "dagger",
    "DaggerInterrupted": "dagger",
    "LABELLER_NAMES": "dagger",
    "run_dagger": "dagger",
    "plot_success": "dagger",
    "cell_name": "shares",
    # rl: the RL baselines
    "RLConfig": "rl",
    "FamilyMix": "rl",
    "make_vec_env": "rl",
    "train": "rl",
    # ppo: the lean PPO loop on the batched env
    "LeanPPOConfig": "ppo",
    "Shaping": "curricula",
    "Curriculum": "curricula",
    "StartCurriculum": "curricula",
    "AxleDistances": "geodesic",
    "SceneReplay": "replay",
    "evaluate_batched": "evaluation",
    # tables: the comparison report's tables and charts
    "wilson_interval": "tables",
    "success_table": "tables",
    "generalisation_table": "tables",
    "plot_rl_curve": "tables",
    "plot_success_curve": "tables",
    "train_lean_ppo": "ppo",
    # config: CLI options and TOML run settings
    "add_config_argument": "config",
    "parse_args": "config",
    "load_toml": "config",
    "write_settings": "config",
    "settings_toml": "config",
    "add_expert_arguments": "config",
    "expert_config": "config",
    "add_fit_arguments": "config",
    "fit_settings": "config",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
