"""DAgger with the planner expert: roll the learner out, label every visited state, retrain
(:func:`run_dagger`, behind ``python -m experiments.train_dagger``).

Round 0 trains on the initial data: the ``--init-dataset`` Minari datasets / ``.npz`` files,
or else ``--init-episodes`` expert episodes per family driven by the expert with Gaussian
noise ``--noise`` on the executed action (DART; the labels are the expert's clean actions).
``--init-model MODEL`` (a ``train_bc`` model trained on the ``--init-dataset`` data) skips
that first fit: round 0 is MODEL (its standardisation taken out of its first layers again,
:func:`tunnelpark_gym.learning.model.load_for_training`; its ``val_mse`` is measured on DAgger's own
validation split, which may hold episodes MODEL was trained on).
Round r = 1..R rolls out round r-1's policy on ``--episodes-per-round`` fresh scenarios PER
FAMILY, executing the expert's action with probability ``beta_r = beta0 * beta_decay**(r-1)``
at each step and the learner's otherwise; EVERY visited state is labelled with the expert's
action from that state (:class:`tunnelpark_gym.expert.PlannerExpert` follows the env from any
state, re-solving its plan when the car is off it: the expensive part, spread over
``--workers`` processes). The labelled states are aggregated with all earlier ones and the
policy is retrained (warm-started from the previous round unless ``--from-scratch``).
Episodes whose expert's first plan failed teach nothing and are counted.

The learner's success in its own rollouts (``beta = 0``) is the success rate of the previous
round's policy on fresh scenarios; ``--eval-episodes`` adds an evaluation of every round's
policy on a fixed set of validation scenarios (never used for data) through the given
``evaluate_fn`` (``train_dagger``'s runs them in one batched env). How a round shares its
rollouts between families and difficulties is :mod:`tunnelpark_gym.learning.shares`.

Writes to DIR: ``round_XX.zip`` (each round's policy, a vanilla SB3 PPO), ``final.zip`` (the
last round's), ``data.npz`` (the aggregated labelled states), ``rounds.csv`` and
``dagger.json`` (per-round figures, the command, seeds), ``success_per_round.png``,
``round_XX_curves.png`` (the loss curves of each retraining). A finished round is never lost:
its checkpoint, ``data.npz`` and the summaries are written before the next round starts; a
run stopped by SIGINT / SIGTERM raises :class:`DaggerInterrupted` naming the last round kept.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from planners.validation import check_choice, check_int, check_number, check_type

from .bc import BCConfig, BCHistory, action_mse, plot_curves, seed_everything, train_bc
from .data import ENV_ID, Demonstrations, data_seeds, with_mirror
from .model import (
    ObsNormalizer,
    PolicySpec,
    attach_normalizer,
    export_ppo,
    fold_normalizer,
    make_ppo,
    unfold_normalizer,
)
from .rollout import Collector, EpisodeRecord, RolloutSettings, records_to_demos
from .shares import FAMILY_WEIGHTS, cell_name, family_shares, round_plan
from .workers import Interrupted

__all__ = [
    "DaggerConfig",
    "RoundStats",
    "DaggerInterrupted",
    "LABELLER_NAMES",
    "FAMILY_WEIGHTS",
    "family_shares",
    "cell_name",
    "run_dagger",
    "plot_success",
]

#: the labellers DAgger can use (:data:`tunnelpark_gym.learning.labeller.LABELLERS`)
LABELLER_NAMES = ("expert", "follow", "replan", "restart")


class DaggerInterrupted(Interrupted):
    """:func:`run_dagger` stopped by SIGINT / SIGTERM: ``last_round`` is the last finished
    round (its checkpoint, ``data.npz`` and summaries are in ``out``; -1: none)."""

    def __init__(self, last_round: int, out: Path, signum: int):
        super().__init__({}, signum)
        self.last_round = last_round
        self.out = out


@dataclass(frozen=True)
class DaggerConfig:
    """A DAgger run (see the module doc). ``families``: scenario families, ``rounds`` >= 0
    (0: behaviour cloning on the initial data only), ``episodes_per_round`` per family,
    ``init_episodes`` expert episodes per family when no initial dataset is given, ``noise``
    (normalised action units) on the expert's executed actions in those, ``beta0`` and
    ``beta_decay`` the expert-mixture schedule, ``epochs`` of the first training and
    ``epochs_per_round`` of each retraining, ``max_episode_steps`` the step limit of the
    collection rollouts (the expert parks within 180 steps; a learner still driving after 300
    is lost, and labelling its wandering is the costliest part), ``label_budget`` (s of expert
    time after which a rollout is cut, its states kept), ``from_scratch`` to retrain a fresh network (with
    a re-fitted observation normaliser) every round, ``eval_episodes`` validation episodes per
    family for each round's policy. Every visited state of rounds >= 1 is kept, also in
    rollouts that ended in a collision; round 0 keeps the successful expert episodes (all of
    them with ``noise > 0``: the labels stay the expert's). ``labels`` (:data:`LABELLER_NAMES`): ``"expert"`` labels with the expert's own actions (tracking by the
    clock, re-solves off the plan), ``"follow"`` with its tracking law at the plan point
    nearest the car (:mod:`tunnelpark_gym.learning.labeller`: the same label for the same state in any
    episode), ``"replan"`` the same law on a plan made afresh from the car's state every
    :data:`tunnelpark_gym.learning.labeller.REPLAN_EVERY` labels (a state-only expert; ~20x the labelling
    time), ``"restart"`` the follow law on a plan made afresh where the car leaves the tube
    or stands where its plan moves (:attr:`tunnelpark_gym.learning.labeller.LabellerConfig.restart`:
    off the plan the label is what the expert would do from there); ``plan_margins``: the
    labelling expert's first-plan clearances
    (:attr:`tunnelpark_gym.expert.ExpertConfig.plan_margins`; use the demonstrations' own),
    ``speed_cap`` its plans' speed limit (:attr:`~tunnelpark_gym.expert.ExpertConfig.speed_cap`,
    m/s, 0: the car's v_max; use the demonstrations' own), ``coarse_margins`` whether its search
    grows the car by the plan margin too (:attr:`~tunnelpark_gym.expert.ExpertConfig.
    coarse_margins`; use the demonstrations' own). ``init_fit``: with an initial model, round 0
    still fits it (warm-started, ``epochs``) on the initial data, e.g. a policy of two families
    on the demonstrations of five; its input standardisation is refitted to that data first
    (the first layers re-scaled so that it acts as before). ``difficulties``: the rounds' rollouts take these in turn
    (empty: ``difficulty``; validation stays at ``difficulty``). ``family_weights``
    (:data:`FAMILY_WEIGHTS`): ``"equal"`` gives every family ``episodes_per_round`` rollouts,
    ``"weakest"`` shares the same total by the last measured failure rate of each family
    (:func:`family_shares`), so the labelling budget goes where the learner fails;
    ``"weakest-cell"`` shares it by the failure rate of each (family, rollout difficulty) cell
    (validation then runs at every one of ``difficulties``; needs ``eval_episodes`` > 0), and
    each cell's rollouts are at its difficulty: a family solved at one difficulty and failing
    at another gets its rollouts where it fails. ``shield``: the rounds' rollouts run behind
    the lidar braking shield (:attr:`RolloutSettings.shield`), so the states a shielded
    learner stands in (blocked at a bay's mouth, say) get the expert's labels."""

    families: tuple[str, ...] = ("parallel", "perpendicular")
    rounds: int = 6
    episodes_per_round: int = 100
    seed: int = 0
    init_episodes: int = 200
    noise: float = 0.0
    beta0: float = 0.5
    beta_decay: float = 0.5
    epochs: int = 60
    epochs_per_round: int = 30
    from_scratch: bool = False
    difficulty: float = 0.5
    bc: BCConfig = field(default_factory=BCConfig)
    policy: PolicySpec = field(default_factory=PolicySpec)
    eval_episodes: int = 0
    max_episode_steps: int = 300
    label_budget: float = 60.0
    labels: str = "expert"
    plan_margins: tuple[float, ...] = (0.0,)
    speed_cap: float = 0.0
    coarse_margins: bool = False
    init_fit: bool = False
    difficulties: tuple[float, ...] = ()
    family_weights: str = "equal"
    shield: bool = False

    def __post_init__(self) -> None:
        from tunnelpark_gym.scenarios import FAMILIES

        own = "DaggerConfig"
        fams = tuple(self.families)
        if not fams:
            raise ValueError(f"{own}.families must name at least one family")
        for f in fams:
            if f not in FAMILIES or f == "mixed":
                raise ValueError(
                    f"{own}.families: unknown family {f!r}; choose from {FAMILIES[:-1]}"
                )
        if len(set(fams)) != len(fams):
            raise ValueError(f"{own}.families has duplicates: {fams}")
        if len(fams) > 10:
            raise ValueError(f"{own}.families: at most 10, got {len(fams)}")
        object.__setattr__(self, "families", fams)
        for name, lo, hi in (
            ("rounds", 0, 99),
            ("episodes_per_round", 1, 1000),
            ("seed", 0, 10**6),
            ("init_episodes", 0, 1000),
            ("epochs", 1, 10**5),
            ("epochs_per_round", 1, 10**5),
            ("eval_episodes", 0, 1000),
            ("max_episode_steps", 1, 10**5),
        ):
            check_int(own, name, getattr(self, name), lo, hi)
        for name, lo, hi in (
            ("noise", 0.0, 2.0),
            ("beta0", 0.0, 1.0),
            ("beta_decay", 0.0, 1.0),
            ("difficulty", 0.0, 1.0),
            ("label_budget", 1.0, 1e6),
        ):
            check_number(own, name, getattr(self, name), lo, hi)
        check_choice(own, "labels", self.labels, LABELLER_NAMES)
        check_type(own, "from_scratch", self.from_scratch, bool)
        check_type(own, "init_fit", self.init_fit, bool)
        check_type(own, "shield", self.shield, bool)
        check_choice(own, "family_weights", self.family_weights, FAMILY_WEIGHTS)
        diffs = tuple(self.difficulties)
        for d in diffs:
            check_number(own, "difficulties[i]", d, 0.0, 1.0)
        object.__setattr__(self, "difficulties", tuple(float(d) for d in diffs))
        if self.family_weights == "weakest-cell":
            if self.eval_episodes == 0:
                raise ValueError(
                    f"{own}.family_weights 'weakest-cell' needs the per-round validation "
                    "(eval_episodes > 0)"
                )
            if len(set(self.difficulties)) != len(self.difficulties):
                raise ValueError(
                    f"{own}.difficulties has duplicates {self.difficulties}: with "
                    "'weakest-cell' each difficulty is one cell"
                )
        from tunnelpark_gym.expert import ExpertConfig

        try:  # the expert's own checks (margins: a non-empty sequence of finite numbers >= 0)
            checked = ExpertConfig(**self.expert_fields())
            margins = checked.plan_margins
        except ValueError as exc:
            raise ValueError(f"{own}: {exc}") from None
        if max(margins) > 1.0:
            raise ValueError(
                f"{own}.plan_margins must be numbers in [0, 1] (m), got {self.plan_margins!r}"
            )
        object.__setattr__(self, "plan_margins", margins)
        object.__setattr__(self, "speed_cap", checked.speed_cap)
        check_type(own, "bc", self.bc, BCConfig)
        check_type(own, "policy", self.policy, PolicySpec)

    def expert_fields(self) -> dict[str, Any]:
        """The labelling expert's :class:`~tunnelpark_gym.expert.ExpertConfig` fields."""
        return {
            "plan_margins": self.plan_margins,
            "speed_cap": self.speed_cap,
            "coarse_margins": self.coarse_margins,
        }

    @property
    def cell_difficulties(self) -> tuple[float, ...]:
        """The rollout difficulties (``difficulties``, else ``(difficulty,)``)."""
        return self.difficulties or (self.difficulty,)

    def rollout_difficulty(self, j: int) -> float:
        """The difficulty of a round's ``j``-th episode of a family: ``difficulties`` in turn
        (empty: ``difficulty``)."""
        ds = self.difficulties
        return ds[j % len(ds)] if ds else self.difficulty

    def beta(self, round_: int) -> float:
        """The expert's share of executed actions in round ``round_`` >= 1."""
        return float(self.beta0 * self.beta_decay ** (round_ - 1))

    def round_seeds(self, round_: int, family_index: int, n: int) -> list[int]:
        """Env seeds of round ``round_``'s episodes of the ``family_index``-th family."""
        return data_seeds(self.seed, 10 * round_ + family_index, n)

    def validation_seeds(self, family_index: int) -> list[int]:
        """Env seeds of the per-round validation (stage 999: never a data stage)."""
        return data_seeds(self.seed, 990 + family_index, self.eval_episodes)


@dataclass
class RoundStats:
    """What one round collected and how its policy did."""

    round: int
    beta: float
    episodes: int = 0
    new_states: int = 0
    total_states: int = 0
    total_episodes: int = 0
    rollout_success: dict[str, float] = field(default_factory=dict)
    rollout_collision: dict[str, float] = field(default_factory=dict)
    expert_failures: int = 0
    errors: int = 0
    error_messages: list[str] = field(default_factory=list)  # "seed S (family): message"
    cut: int = 0
    label_seconds: float = 0.0
    collect_seconds: float = 0.0
    train_seconds: float = 0.0
    val_mse: float = math.nan
    eval_success: dict[str, float] = field(default_factory=dict)
    eval_cells: dict[str, float] = field(default_factory=dict)  # weakest-cell: per cell_name
    model: str = ""
    label_counts: dict[str, int] = field(default_factory=dict)  # labels of each kind, summed
    episodes_per_family: dict[str, int] = field(default_factory=dict)  # this round's rollouts
    episodes_per_cell: dict[str, int] = field(default_factory=dict)  # the same per cell_name


def _family_rates(records: Sequence[EpisodeRecord], families) -> tuple[dict, dict]:
    succ, coll = {}, {}
    for f in families:
        rr = [r for r in records if r.family == f and not r.error]
        succ[f] = float(np.mean([r.success for r in rr])) if rr else math.nan
        coll[f] = float(np.mean([r.collision for r in rr])) if rr else math.nan
    return succ, coll


def run_dagger(
    config: DaggerConfig,
    out: Path,
    collector: Collector,
    init_data: Demonstrations | None = None,
    evaluate_fn: Callable[[Path, str, list[int]], float] | None = None,
    progress: bool = True,
    command: str = "",
    init_model: tuple[Any, ObsNormalizer] | None = None,
) -> list[RoundStats]:
    """Run DAgger (module doc) with ``collector``'s workers, writing to the folder ``out``
    (made if missing). ``init_data`` replaces the round-0 expert rollouts; ``evaluate_fn(model
    path, family, seeds) -> success rate`` scores each round's policy on validation seeds.
    ``init_model``: ``(model, normalizer)`` (:func:`tunnelpark_gym.learning.model.load_for_training`)
    trained on ``init_data`` already: round 0 does not fit, it is that model (saved as
    ``round_00.zip``); the later rounds warm-start from it (or retrain from scratch).
    SIGINT / SIGTERM (within :func:`~tunnelpark_gym.learning.workers.interruptible`, as the
    CLI runs it) raise :class:`DaggerInterrupted` with the last finished round."""
    stats: list[RoundStats] = []
    try:
        return _run(config, out, collector, init_data, evaluate_fn, progress, command,
                    init_model, stats)  # fmt: skip
    except DaggerInterrupted:
        raise
    except KeyboardInterrupt as exc:  # stopped while training or evaluating a round
        signum = getattr(exc, "signum", signal.SIGINT)
        raise DaggerInterrupted(len(stats) - 1, out, signum) from None


def _run(config, out, collector, init_data, evaluate_fn, progress, command, init_model, stats):
    out.mkdir(parents=True, exist_ok=True)
    rng = seed_everything(config.seed)
    env = gym.make(ENV_ID)
    obs_space, act_space = env.observation_space, env.action_space
    env.close()
    t0 = time.perf_counter()
    # ---------------------------------------------------------------- round 0: initial data
    st0 = RoundStats(0, 1.0)
    if init_data is None:
        tasks = []
        for k, fam in enumerate(config.families):
            s = RolloutSettings(
                fam, config.difficulty, beta=1.0, noise=config.noise,
                label_budget=config.label_budget,
            )  # fmt: skip
            tasks += [(seed, s) for seed in config.round_seeds(0, k, config.init_episodes)]
        try:
            recs = collector.run(
                tasks, None, rng_seed=config.seed, progress=progress, desc="round 0 (expert)"
            )
        except Interrupted as exc:
            raise DaggerInterrupted(-1, out, exc.signum) from None
        st0 = _record_stats(st0, recs, config.families)
        keep = recs if config.noise > 0 else [r for r in recs if r.success]
        data = records_to_demos(keep)
    else:
        data = init_data
        st0.episodes = data.n_episodes
    if len(data) == 0:
        raise RuntimeError("round 0 produced no labelled states (every expert episode failed?)")
    st0.collect_seconds = time.perf_counter() - t0
    # ---------------------------------------------------------------- round 0: first fit
    bc0 = BCConfig(**{**_fields(config.bc), "epochs": config.epochs, "seed": config.seed})
    if init_model is None:
        normalizer = _fit_normalizer(data, config.bc.mirror)
        model = make_ppo(obs_space, act_space, config.policy, config.seed)
        attach_normalizer(model.policy, normalizer)
        model_path = _fit_round(model, normalizer, data, bc0, st0, out, config, progress, command)
    else:
        model, normalizer = init_model
        if model.observation_space.shape != obs_space.shape:
            raise ValueError(
                f"init_model acts on observations of shape {model.observation_space.shape}, "
                f"the env gives {obs_space.shape}"
            )
        if config.init_fit:  # standardise for the new data; the policy's function is kept
            fold_normalizer(model.policy, normalizer)
            normalizer = _fit_normalizer(data, config.bc.mirror)
            unfold_normalizer(model.policy, normalizer)
        model_path = _fit_round(
            model, normalizer, data, bc0, st0, out, config, progress, command,
            fit=config.init_fit,
        )  # fmt: skip
    if evaluate_fn is not None:
        st0.eval_success, st0.eval_cells = _evaluate(evaluate_fn, model_path, config)
    data.save(out / "data.npz")  # a stop later loses at most the round under way
    stats.append(st0)
    _write_summary(out, stats, config, command)
    # ---------------------------------------------------------------- rounds 1..R
    for r in range(1, config.rounds + 1):
        beta = config.beta(r)
        st = RoundStats(r, beta)
        t1 = time.perf_counter()
        plan = round_plan(config, stats)
        st.episodes_per_family = {f: len(ds) for f, ds in plan.items()}
        if config.family_weights == "weakest-cell":
            st.episodes_per_cell = {
                cell_name(f, d): ds.count(d)
                for f, ds in plan.items()
                for d in config.cell_difficulties
            }
        tasks = []
        for k, fam in enumerate(config.families):
            seeds = config.round_seeds(r, k, len(plan[fam]))
            for seed, d in zip(seeds, plan[fam], strict=True):
                s = RolloutSettings(
                    fam, d, beta=beta, label_budget=config.label_budget, shield=config.shield
                )
                tasks.append((seed, s))
        try:
            recs = collector.run(
                tasks, model_path, rng_seed=config.seed + 7919 * r, progress=progress,
                desc=f"round {r} (beta {beta:.2f})",
            )  # fmt: skip
        except Interrupted as exc:
            raise DaggerInterrupted(r - 1, out, exc.signum) from None
        st = _record_stats(st, recs, config.families)
        new = records_to_demos(recs)
        data = data.concat(new)
        st.new_states = len(new)
        st.collect_seconds = time.perf_counter() - t1
        if config.from_scratch:
            normalizer = _fit_normalizer(data, config.bc.mirror)
            model = make_ppo(obs_space, act_space, config.policy, config.seed + r)
            attach_normalizer(model.policy, normalizer)
            epochs = config.epochs
        else:
            epochs = config.epochs_per_round
        bcr = BCConfig(**{**_fields(config.bc), "epochs": epochs, "seed": config.seed + r})
        model_path = _fit_round(model, normalizer, data, bcr, st, out, config, progress, command)
        if evaluate_fn is not None:
            st.eval_success, st.eval_cells = _evaluate(evaluate_fn, model_path, config)
        data.save(out / "data.npz")  # a stop later loses at most the next round
        stats.append(st)
        _write_summary(out, stats, config, command)
        rng.random()  # keep the generator in use (documents that draws come from it only)
    data.save(out / "data.npz")
    shutil.copyfile(model_path, out / "final.zip")
    final_meta = json.loads(model_path.with_suffix(".json").read_text())
    final_meta["model"] = "final.zip"
    (out / "final.json").write_text(json.dumps(final_meta, indent=2) + "\n")
    plot_success(stats, config, out / "success_per_round.png")
    return stats


def _fit_normalizer(data: Demonstrations, mirror: bool) -> ObsNormalizer:
    return ObsNormalizer.fit((with_mirror(data) if mirror else data).observations)


def _fields(obj) -> dict[str, Any]:
    return {k: getattr(obj, k) for k in obj.__dataclass_fields__}


def _record_stats(st: RoundStats, recs: Sequence[EpisodeRecord], families) -> RoundStats:
    st.episodes = len(recs)
    st.rollout_success, st.rollout_collision = _family_rates(recs, families)
    st.expert_failures = sum(r.expert_failed for r in recs)
    st.errors = sum(bool(r.error) for r in recs)
    st.error_messages = [f"seed {r.seed} ({r.family}): {r.error}" for r in recs if r.error]
    st.cut = sum(r.cut for r in recs)
    st.label_seconds = float(sum(r.label_seconds for r in recs))
    st.label_counts = {}
    for r in recs:
        for k, v in r.label_counts.items():
            st.label_counts[k] = st.label_counts.get(k, 0) + v
    return st


def _fit_round(
    model, normalizer, data, bc, st, out, config, progress, command, fit: bool = True
) -> Path:
    """Train ``model`` on ``data`` (unless ``not fit``: a given model is kept as it is) and
    export it as this round's checkpoint."""
    train, val = data.split_by_seed(bc.val_fraction, key=config.seed)
    t = time.perf_counter()
    if fit:
        hist = train_bc(
            model.policy, normalizer, train, val, bc, progress, desc=f"train {st.round}"
        )
    else:
        hist = BCHistory()
    st.train_seconds = time.perf_counter() - t
    st.val_mse = action_mse(model.policy, normalizer, val)
    st.total_states = len(data)
    st.total_episodes = data.n_episodes
    name = f"round_{st.round:02d}"
    meta = {
        "kind": "dagger",
        "round": st.round,
        "trained_this_round": bool(fit),
        "command": command,
        "seed": config.seed,
        "families": list(config.families),
        "difficulty": config.difficulty,
        "bc_config": _fields(bc),
        "policy_spec": _fields(config.policy),
        "train_episodes": train.n_episodes,
        "val_episodes": val.n_episodes,
        "train_steps": len(train),
        "val_steps": len(val),
        "val_mse": st.val_mse,
        "history": hist.to_dict(),
        "normalizer": normalizer.to_dict(),
        "data_seed_range": [
            min(data.seeds.values(), default=-1),
            max(data.seeds.values(), default=-1),
        ],
    }
    path = export_ppo(model, normalizer, out / f"{name}.zip", meta)
    if fit:
        plot_curves(hist, out / f"{name}_curves.png", f"DAgger round {st.round}", bc.loss)
    st.model = path.name
    return path


def _evaluate(evaluate_fn, model_path: Path, config: DaggerConfig) -> tuple[dict, dict]:
    """Validation success per family at ``difficulty``, and with ``"weakest-cell"`` per cell
    (``evaluate_fn(model_path, family, seeds, difficulty)`` for the other difficulties)."""
    main = {
        fam: float(evaluate_fn(model_path, fam, config.validation_seeds(k)))
        for k, fam in enumerate(config.families)
    }
    cells: dict[str, float] = {}
    if config.family_weights == "weakest-cell":
        for d in config.cell_difficulties:
            for k, fam in enumerate(config.families):
                cells[cell_name(fam, d)] = (
                    main[fam] if d == config.difficulty
                    else float(evaluate_fn(model_path, fam, config.validation_seeds(k), d))
                )  # fmt: skip
    return main, cells


_CSV_FIELDS = (
    "round", "beta", "episodes", "new_states", "total_states", "total_episodes",
    "expert_failures", "errors", "cut", "label_seconds", "collect_seconds", "train_seconds", "val_mse",
    "model",
)  # fmt: skip


def _write_summary(out: Path, stats: Sequence[RoundStats], config: DaggerConfig, command: str):
    fams = config.families
    with open(out / "rounds.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        head = list(_CSV_FIELDS)
        head += [f"rollout_success_{f}" for f in fams] + [f"rollout_collision_{f}" for f in fams]
        head += [f"eval_success_{f}" for f in fams] + [f"episodes_{f}" for f in fams]
        head += ["episodes_per_minute", "label_seconds_per_episode"]
        kinds = sorted({k for s in stats for k in s.label_counts})
        head += [f"labels_{k}" for k in kinds]
        cells = [cell_name(f, d) for f in fams for d in config.cell_difficulties]
        by_cell = config.family_weights == "weakest-cell"
        if by_cell:
            head += [f"eval_success_{c}" for c in cells] + [f"episodes_{c}" for c in cells]
        w.writerow(head)
        for s in stats:
            row = [getattr(s, k) for k in _CSV_FIELDS]
            row += [s.rollout_success.get(f, math.nan) for f in fams]
            row += [s.rollout_collision.get(f, math.nan) for f in fams]
            row += [s.eval_success.get(f, math.nan) for f in fams]
            row += [s.episodes_per_family.get(f, 0) for f in fams]
            rollouts = s.round >= 1 or s.label_seconds > 0  # round 0 ran episodes itself
            row += [
                60.0 * s.episodes / s.collect_seconds if s.collect_seconds > 0 and rollouts
                else math.nan,
                s.label_seconds / s.episodes if s.episodes and s.label_seconds else math.nan,
            ]  # fmt: skip
            row += [s.label_counts.get(k, 0) for k in kinds]
            if by_cell:
                row += [s.eval_cells.get(c, math.nan) for c in cells]
                row += [s.episodes_per_cell.get(c, 0) for c in cells]
            w.writerow(row)
    summary = {
        "command": command,
        "config": {
            **{k: v for k, v in _fields(config).items() if k not in ("bc", "policy")},
            "bc": _fields(config.bc),
            "policy": _fields(config.policy),
        },
        "rounds": [s.__dict__ for s in stats],
    }
    (out / "dagger.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")


def plot_success(stats: Sequence[RoundStats], config: DaggerConfig, path: Path) -> None:
    """Success per round: each round's policy on the validation scenarios (when evaluated) and
    the previous round's policy in its own rollouts (solid where ``beta = 0``)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4), layout="constrained")
    ax = fig.subplots()
    colors = ["C0", "C1", "C2", "C3", "C4", "C5", "C6", "C7", "C8", "C9"]
    rounds = [s.round for s in stats]
    for k, fam in enumerate(config.families):
        c = colors[k % len(colors)]
        ev = [s.eval_success.get(fam, math.nan) for s in stats]
        if any(math.isfinite(v) for v in ev):
            ax.plot(rounds, [100 * v for v in ev], "o-", color=c, label=f"{fam}: policy of round")
        # rollouts of round r are driven by the policy of round r - 1 (mixed with beta)
        xs = [s.round - 1 for s in stats if s.round >= 1]
        ys = [100 * s.rollout_success.get(fam, math.nan) for s in stats if s.round >= 1]
        if xs:
            ax.plot(xs, ys, "s--", color=c, alpha=0.6, label=f"{fam}: its next rollouts (beta mix)")
        if stats and stats[0].rollout_success.get(fam) is not None and stats[0].episodes:
            v = stats[0].rollout_success.get(fam, math.nan)
            if math.isfinite(v):
                ax.axhline(100 * v, color=c, ls=":", lw=1, label=f"{fam}: expert (round-0 demos)")
    ax.set_xlabel("DAgger round (0 = behaviour cloning on the initial data)")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-2, 102)
    ax.set_xticks(rounds)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="lower right")
    else:  # no validation, no rollouts (--rounds 0 --eval-episodes 0)
        ax.text(0.5, 0.5, "nothing measured", ha="center", transform=ax.transAxes)
    ax.set_title("DAgger: success per round")
    fig.savefig(path, dpi=110)
