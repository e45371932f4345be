"""Behaviour cloning of the planner expert: an SB3 PPO policy fitted to demonstrations.

    python -m experiments.train_bc --dataset DIR [DIR ...] --out MODEL [--epochs 60] [--seed 0]
        [--batch-size 256] [--lr 1e-3] [--val-fraction 0.1] [--loss nll|mse]
        [--net-arch 256 256] [--activation relu|tanh] [--log-std-init -1] [--weight-decay 0]
        [--no-mirror] [--threads N] [--all-episodes] [--overwrite] [--config FILE]

``--dataset``: Minari datasets of ``TunnelPark-v0`` (``experiments.generate_demos``; the
dataset's folder or its ``data/`` folder) and/or ``.npz`` files of labelled states written by
``experiments.train_dagger`` (``Demonstrations.save``). Only successful expert episodes are used
unless ``--all-episodes``. Datasets recorded with executed-action noise (``generate_demos
--noise``, DART) are labelled with the expert's clean actions (``infos["expert_action"]``). A fraction of the EPISODES (``--val-fraction``) is held out for
validation; the epoch with the lowest validation action error is kept. Every training state
is also used mirrored left-right (the task is symmetric; ``--no-mirror`` turns it off).

Writes ``MODEL.zip`` (a vanilla ``stable_baselines3.PPO``: ``PPO.load(MODEL)`` gives it back,
``experiments.train_rl --init MODEL`` fine-tunes it, ``experiments.evaluate --policy MODEL``
runs it; the observation standardisation is folded into its first layers), ``MODEL.json``
(the command, seeds, data summary, per-epoch losses, wall time) and ``MODEL_curves.png``
(training and validation loss per epoch) and ``MODEL_settings.toml`` (the resolved settings;
``--config FILE`` reads such a TOML file, flags override it). Ctrl-C or SIGTERM after the
first epoch stops the fit and writes all of these for the best finished epoch (its JSON says
``"interrupted": true``; exit status 130). The work is :mod:`tunnelpark_gym.learning.bc`'s.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

from tunnelpark_gym.learning.bc import BCConfig, action_mse, fit, observation_space_for, plot_curves
from tunnelpark_gym.learning.config import (
    add_config_argument,
    add_fit_arguments,
    fit_settings,
    parse_args,
    write_settings,
)
from tunnelpark_gym.learning.data import load_datasets
from tunnelpark_gym.learning.model import export_ppo
from tunnelpark_gym.learning.workers import interruptible

__all__ = ["build_parser", "main", "fit", "load_datasets", "observation_space_for"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m experiments.train_bc",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    d = BCConfig()
    p.add_argument(
        "--dataset", nargs="+", required=True, help="Minari dataset folders / .npz files"
    )
    p.add_argument("--out", required=True, help="model path (.zip added)")
    p.add_argument("--epochs", type=int, default=d.epochs)
    p.add_argument("--seed", type=int, default=d.seed)
    add_fit_arguments(p)
    p.add_argument(
        "--all-episodes", action="store_true", help="also learn from failed expert episodes"
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing model")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_argument(p)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parse_args(parser, argv)
    except ValueError as exc:
        raise SystemExit(f"train_bc: {exc}") from None
    import torch

    try:
        config, spec = fit_settings(args, epochs=args.epochs, seed=args.seed)
    except ValueError as exc:
        raise SystemExit(f"train_bc: {exc}") from None
    out = Path(args.out)
    if out.suffix != ".zip":
        out = out.with_name(out.name + ".zip")
    if out.exists() and not args.overwrite:
        raise SystemExit(f"train_bc: {str(out)!r} exists; pass --overwrite to replace it")
    if args.threads < 0:
        raise SystemExit(f"train_bc: --threads must be >= 0, got {args.threads}")
    if args.threads:
        torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    try:
        demos, summaries = load_datasets(args.dataset, success_only=not args.all_episodes)
    except (FileNotFoundError, ValueError) as exc:
        raise SystemExit(f"train_bc: {exc}") from None
    env_spec = next((s.get("env_spec") for s in summaries if s.get("env_spec")), None)
    space = observation_space_for(demos, env_spec)
    t_load = time.perf_counter() - t0
    t1 = time.perf_counter()
    try:
        with interruptible():  # Ctrl-C / SIGTERM: keep the best finished epoch (train_bc doc)
            model, normalizer, hist, train, val = fit(
                demos, space, spec, config, not args.no_progress, keep_on_interrupt=True
            )
    except KeyboardInterrupt:
        print(
            "train_bc: interrupted before the first epoch ended; nothing written", file=sys.stderr
        )
        return 130
    t_train = time.perf_counter() - t1
    command = "python -m experiments.train_bc " + shlex.join(sys.argv[1:] if argv is None else argv)
    meta = {
        "kind": "bc",
        "command": command,
        "seed": config.seed,
        "bc_config": {k: getattr(config, k) for k in config.__dataclass_fields__},
        "policy_spec": {k: getattr(spec, k) for k in spec.__dataclass_fields__},
        "datasets": summaries,
        "train_episodes": train.n_episodes,
        "val_episodes": val.n_episodes,
        "train_steps": len(train),
        "val_steps": len(val),
        "data_seeds": sorted(set(demos.seeds.values()) - {-1}),
        "normalizer": normalizer.to_dict(),
        "history": hist.to_dict(),
        "final_train_mse": action_mse(model.policy, normalizer, train),
        "final_val_mse": action_mse(model.policy, normalizer, val),
        "load_seconds": t_load,
        "train_seconds": t_train,
        "torch_threads": torch.get_num_threads(),
        "interrupted": hist.interrupted,
    }
    path = export_ppo(model, normalizer, out, meta)
    curves = path.with_name(path.stem + "_curves.png")
    plot_curves(hist, curves, f"BC on {train.n_episodes} episodes", config.loss)
    write_settings(path.with_name(path.stem + "_settings.toml"), parser, args, note=command)
    print(
        f"BC: {train.n_episodes} train / {val.n_episodes} validation episodes "
        f"({len(train)} / {len(val)} states); best epoch {hist.best_epoch + 1}/{config.epochs}; "
        f"validation action MSE {meta['final_val_mse']:.4f}; training {t_train:.1f} s"
    )
    print(f"wrote {path}, {path.with_suffix('.json')}, {curves}")
    if hist.interrupted:
        print(
            f"train_bc: interrupted after {len(hist.seconds)} of {config.epochs} epochs; the model"
            " is the best finished epoch's",
            file=sys.stderr,
        )
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
