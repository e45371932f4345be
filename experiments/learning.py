"""Deprecated: the learning library moved to :mod:`tunnelpark_gym.learning` (0.2; this module
goes in 0.3). Every name this module had is re-exported from its new home."""

import warnings

from tunnelpark_gym.learning.bc import (
    BCConfig,
    BCHistory,
    action_mse,
    plot_curves,
    seed_everything,
    train_bc,
)
from tunnelpark_gym.learning.config import add_expert_arguments, add_fit_arguments, fit_settings
from tunnelpark_gym.learning.data import (
    DATA_SEED_BASE,
    ENV_ID,
    Demonstrations,
    data_seeds,
    load_minari,
    mirror_actions,
    mirror_observations,
    with_mirror,
)
from tunnelpark_gym.learning.labeller import LABELLERS, REPLAN_EVERY, follow_labeller
from tunnelpark_gym.learning.model import (
    ObsNormalizer,
    PolicySpec,
    attach_normalizer,
    export_ppo,
    fold_normalizer,
    load_for_training,
    load_ppo,
    make_ppo,
    unfold_normalizer,
    widen_for_goal_zoom,
)
from tunnelpark_gym.learning.rollout import (
    Collector,
    EpisodeRecord,
    RolloutSettings,
    collect,
    labelled_episode,
    records_to_demos,
)

warnings.warn(
    "experiments.learning is deprecated; import tunnelpark_gym.learning instead",
    DeprecationWarning,
    stacklevel=2,
)

#: the old name of :func:`tunnelpark_gym.learning.rollout.labelled_episode`
rollout_episode = labelled_episode

__all__ = [
    "ENV_ID", "DATA_SEED_BASE", "Demonstrations", "load_minari", "mirror_observations",
    "mirror_actions", "with_mirror", "ObsNormalizer", "PolicySpec", "BCConfig",
    "add_fit_arguments", "add_expert_arguments", "fit_settings", "BCHistory", "make_ppo",
    "export_ppo", "fold_normalizer", "unfold_normalizer", "attach_normalizer",
    "widen_for_goal_zoom", "load_ppo", "load_for_training", "train_bc", "action_mse",
    "EpisodeRecord", "RolloutSettings", "rollout_episode", "collect", "Collector",
    "records_to_demos", "data_seeds", "seed_everything", "plot_curves", "LABELLERS",
    "REPLAN_EVERY", "follow_labeller",
]  # fmt: skip
