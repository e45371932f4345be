"""DAgger with the planner expert: roll the learner out, label every visited state, retrain
(the command line of :func:`tunnelpark_gym.learning.dagger.run_dagger`, whose docstring says
what each round does and writes).

    python -m experiments.train_dagger --family F [F ...] --rounds R --episodes-per-round N
        --seed S --out DIR [--init-dataset DIR ... [--init-model MODEL]] [--init-episodes M]
        [--noise SIGMA]
        [--beta0 B --beta-decay D] [--epochs E --epochs-per-round E2] [--from-scratch]
        [--workers K] [--ray ADDRESS] [--max-episode-steps 300] [--label-budget 60]
        [--difficulty 0.5] [--rollout-difficulties D [D ...]] [--family-weights weakest|weakest-cell]
        [--init-fit] [--eval-episodes N] [--labels expert|follow|replan|restart]
        [--plan-margins M [M ...]] [--speed-cap V] [--coarse-margins]
        [--overwrite] [--config FILE] [BC and network options of train_bc]

``--config FILE``: settings from a TOML file (flags override it;
``experiments/configs/train_dagger.toml`` is the shipped DAgger's last run); the resolved
settings go to ``DIR/settings.toml``. Ctrl-C or SIGTERM stops the run between or within
rounds; every finished round stays in DIR (its checkpoint, ``data.npz``, ``rounds.csv``), one
line says which and how to go on from it, and the exit code is 130 / 143.
"""

from __future__ import annotations

import argparse
import functools
import shlex
import shutil
import sys
import time
from pathlib import Path

from tunnelpark_gym.learning.config import (
    add_config_argument,
    add_expert_arguments,
    add_fit_arguments,
    fit_settings,
    parse_args,
    write_settings,
)
from tunnelpark_gym.learning.dagger import (
    LABELLER_NAMES,
    DaggerConfig,
    DaggerInterrupted,
    RoundStats,
    run_dagger,
)
from tunnelpark_gym.learning.data import load_datasets
from tunnelpark_gym.learning.rollout import Collector
from tunnelpark_gym.learning.workers import interruptible

__all__ = ["DaggerConfig", "RoundStats", "run_dagger", "build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    d = DaggerConfig()
    p = argparse.ArgumentParser(
        prog="python -m experiments.train_dagger",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--family", nargs="+", default=list(d.families), help="scenario families")
    p.add_argument("--rounds", type=int, default=d.rounds)
    p.add_argument(
        "--episodes-per-round", type=int, default=d.episodes_per_round, help="per family"
    )
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--init-dataset", nargs="+", default=None, help="Minari folders / .npz files")
    p.add_argument(
        "--init-model", default=None,
        help="a train_bc / train_dagger model already trained on --init-dataset: round 0 is "
        "that model (no first fit unless --init-fit); the rounds warm-start from it",
    )  # fmt: skip
    p.add_argument("--init-episodes", type=int, default=d.init_episodes, help="per family")
    p.add_argument("--noise", type=float, default=d.noise, help="DART noise in round 0")
    p.add_argument("--beta0", type=float, default=d.beta0)
    p.add_argument("--beta-decay", type=float, default=d.beta_decay)
    p.add_argument("--epochs", type=int, default=d.epochs, help="round 0 (and --from-scratch)")
    p.add_argument("--epochs-per-round", type=int, default=d.epochs_per_round)
    p.add_argument("--from-scratch", action="store_true", help="retrain a fresh net every round")
    p.add_argument(
        "--difficulty",
        type=float,
        default=d.difficulty,
        help="scenario difficulty of the rollouts and the validation",
    )
    p.add_argument(
        "--rollout-difficulties", type=float, nargs="+", default=None, metavar="D",
        help="the rounds' rollouts take these difficulties in turn (validation stays at "
        "--difficulty)",
    )  # fmt: skip
    p.add_argument(
        "--family-weights", choices=["equal", "weakest", "weakest-cell"],
        default=d.family_weights,
        help="'weakest': share the round's rollouts (episodes-per-round x families) by each "
        "family's last measured failure rate (its validation with --eval-episodes); "
        "'weakest-cell': by each (family, --rollout-difficulties) cell's, validated at every "
        "rollout difficulty, each cell's rollouts at its difficulty",
    )  # fmt: skip
    p.add_argument(
        "--init-fit", action="store_true",
        help="with --init-model: still fit it on --init-dataset in round 0 (--epochs, "
        "warm-started), e.g. a two-family policy on demonstrations of more families",
    )  # fmt: skip
    p.add_argument("--workers", type=int, default=None, help="workers (default 2; Ray: every CPU)")
    p.add_argument("--ray", metavar="ADDRESS", help="collect on Ray ('local' starts one here)")
    p.add_argument(
        "--max-episode-steps", type=int, default=d.max_episode_steps,
        help="step limit of the collection rollouts",
    )  # fmt: skip
    p.add_argument(
        "--label-budget", type=float, default=d.label_budget,
        help="seconds of expert time after which a rollout is cut (its states kept)",
    )  # fmt: skip
    p.add_argument("--eval-episodes", type=int, default=0, help="validation episodes per family")
    p.add_argument(
        "--labels", choices=sorted(LABELLER_NAMES), default=d.labels,
        help="labels of the rounds' states: the expert's own actions (time-indexed tracking, "
        "re-solves off the plan), 'follow': its tracking law at the plan point nearest the car, "
        "'replan': the same on a plan made afresh from the car's state every few labels, "
        "'restart': the follow law on a plan made afresh where the car leaves the tube or stands",
    )  # fmt: skip
    p.add_argument(
        "--shield", action="store_true",
        help="the rounds' rollouts run behind the lidar braking shield (the learner's "
        "blocked states get labelled)",
    )  # fmt: skip
    add_expert_arguments(p, "the labelling expert's", d.plan_margins, d.speed_cap)
    add_fit_arguments(p)
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    add_config_argument(p)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parse_args(parser, argv)
    except ValueError as exc:
        raise SystemExit(f"train_dagger: {exc}") from None
    import torch

    command = "python -m experiments.train_dagger " + shlex.join(
        sys.argv[1:] if argv is None else argv
    )
    try:
        bc, policy = fit_settings(args, seed=args.seed)
        config = DaggerConfig(
            families=tuple(args.family),
            rounds=args.rounds,
            episodes_per_round=args.episodes_per_round,
            seed=args.seed,
            init_episodes=args.init_episodes,
            noise=args.noise,
            beta0=args.beta0,
            beta_decay=args.beta_decay,
            epochs=args.epochs,
            epochs_per_round=args.epochs_per_round,
            from_scratch=args.from_scratch,
            difficulty=args.difficulty,
            difficulties=tuple(args.rollout_difficulties or ()),
            family_weights=args.family_weights,
            init_fit=args.init_fit,
            eval_episodes=args.eval_episodes,
            max_episode_steps=args.max_episode_steps,
            label_budget=args.label_budget,
            labels=args.labels,
            shield=args.shield,
            plan_margins=tuple(args.plan_margins),
            speed_cap=args.speed_cap,
            coarse_margins=args.coarse_margins,
            bc=bc,
            policy=policy,
        )
    except ValueError as exc:
        raise SystemExit(f"train_dagger: {exc}") from None
    if args.workers is not None and args.workers < 1:
        raise SystemExit(f"train_dagger: --workers must be >= 1, got {args.workers}")
    out = Path(args.out)
    if out.exists():
        if not args.overwrite:
            raise SystemExit(f"train_dagger: {str(out)!r} exists; pass --overwrite to replace it")
        shutil.rmtree(out)
    if args.threads < 0:
        raise SystemExit(f"train_dagger: --threads must be >= 0, got {args.threads}")
    if args.threads:
        torch.set_num_threads(args.threads)
    init = None
    if args.init_dataset:
        try:
            init, _ = load_datasets(args.init_dataset)
        except (FileNotFoundError, ValueError) as exc:
            raise SystemExit(f"train_dagger: {exc}") from None
    init_model = None
    if args.init_model is not None:
        if not args.init_dataset:
            raise SystemExit(
                "train_dagger: --init-model needs the --init-dataset it was trained on"
            )
        from tunnelpark_gym.learning.features import GoalZoom, RingLidar
        from tunnelpark_gym.learning.model import load_for_training, widen_for_goal_zoom

        try:
            init_model = load_for_training(args.init_model)
            model, norm = init_model
            if config.policy.goal_zoom and not isinstance(
                model.policy.features_extractor, (GoalZoom, RingLidar)
            ):
                model = widen_for_goal_zoom(model, norm, config.policy.goal_zoom, config.seed)
                init_model = (model, norm)
        except (FileNotFoundError, ValueError) as exc:
            raise SystemExit(f"train_dagger: {exc}") from None
    workers = args.workers if (args.workers is not None or args.ray) else 2
    evaluate_fn = None
    if config.eval_episodes:
        evaluate_fn = _validation_scorer(config.difficulty)
    t0 = time.perf_counter()
    env_kwargs = {"max_episode_steps": config.max_episode_steps}
    from tunnelpark_gym.learning.labeller import LABELLERS

    factory = functools.partial(LABELLERS[config.labels], **config.expert_fields())
    out.mkdir(parents=True)
    write_settings(out / "settings.toml", parser, args, note=command)
    backend = "ray" if args.ray else "local"
    try:
        with (
            interruptible(),
            Collector(workers, env_kwargs, factory, backend=backend, address=args.ray) as collector,
        ):
            stats = run_dagger(
                config, out, collector, init, evaluate_fn, not args.no_progress, command,
                init_model,
            )  # fmt: skip
    except DaggerInterrupted as stop:
        print(_stopped(stop), file=sys.stderr)
        return 128 + stop.signum
    for s in stats:
        parts = [f"round {s.round}: {s.total_episodes} episodes / {s.total_states} states"]
        if s.rollout_success:
            parts.append(
                "rollout success "
                + ", ".join(f"{f} {100 * v:.0f}%" for f, v in s.rollout_success.items())
            )
        if s.eval_success:
            parts.append(
                "validation success "
                + ", ".join(f"{f} {100 * v:.0f}%" for f, v in s.eval_success.items())
            )
        parts.append(f"val MSE {s.val_mse:.4f}")
        print("; ".join(parts))
    print(f"DAgger finished in {time.perf_counter() - t0:.0f} s; wrote {out}")
    return 0


def _stopped(stop: DaggerInterrupted) -> str:
    """The one line of an interrupted run: what was kept and how to go on."""
    if stop.last_round < 0:
        return f"interrupted during round 0: nothing trained yet in {stop.out}"
    last = stop.out / f"round_{stop.last_round:02d}.zip"
    return (
        f"interrupted: rounds 0..{stop.last_round} kept in {stop.out} ({last.name}, data.npz, "
        f"rounds.csv); go on with --init-dataset {stop.out / 'data.npz'} --init-model {last}"
    )


def _validation_scorer(difficulty: float):
    """Each round's validation: the success rate on the given seeds, all episodes at once in
    one batched env (:func:`tunnelpark_gym.learning.evaluation.evaluate_batched`: the same
    episodes as ``experiments.evaluate``, tested; minutes faster than one env per episode)."""
    from tunnelpark_gym.learning.evaluation import evaluate_batched
    from tunnelpark_gym.learning.model import load_ppo

    loaded: dict = {}  # the round's policy, read once for all its families

    def fn(model_path: Path, family: str, seeds: list[int], at: float | None = None) -> float:
        d = difficulty if at is None else at
        key = str(model_path)
        if key not in loaded:
            loaded.clear()
            loaded[key] = load_ppo(model_path).policy
        return float(evaluate_batched(loaded[key], [family], d, list(seeds))[family]["success"])

    return fn


if __name__ == "__main__":
    sys.exit(main())
