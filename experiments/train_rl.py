"""Reinforcement-learning baselines on TunnelPark with stable-baselines3: PPO, SAC, SAC + HER
(the command line of :func:`tunnelpark_gym.learning.rl.train`, whose docstring says what is
trained, evaluated and written).

    python -m experiments.train_rl --algo ppo|sac [--her] [--init MODEL] --timesteps T --seed S
        --out DIR [--n-envs K] [--vec dummy|subproc] [--family F [F ...]] [--difficulty 0.5]
        [--max-episode-steps N] [--eval-freq STEPS] [--eval-episodes N] [--threads N]
        [--overwrite] [--config FILE]

``--config FILE``: settings from a TOML file (flags override it); the resolved settings go to
``DIR/settings.toml``.
"""

from __future__ import annotations

import argparse
import shlex
import shutil
import sys
from pathlib import Path

from tunnelpark_gym.learning.config import add_config_argument, parse_args, write_settings
from tunnelpark_gym.learning.curricula import START_MODES
from tunnelpark_gym.learning.rl import (
    TRAINERS,
    VEC_KINDS,
    FamilyMix,
    RLConfig,
    make_vec_env,
    train,
)
from tunnelpark_gym.learning.workers import interruptible

__all__ = ["FamilyMix", "make_vec_env", "train", "build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m experiments.train_rl",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--algo", choices=("ppo", "sac"), required=True)
    p.add_argument("--her", action="store_true", help="SAC + HER on TunnelParkGoal-v0")
    p.add_argument("--init", default=None, help="PPO only: start from this BC/DAgger model")
    p.add_argument("--timesteps", type=int, required=True, help="environment steps (all envs)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--n-envs", type=int, default=4)
    p.add_argument(
        "--vec",
        choices=VEC_KINDS,
        default="native",
        help="native: all cars in one batched env (default); dummy/subproc: SB3 wrappers",
    )
    p.add_argument("--family", nargs="+", default=["parallel", "perpendicular"])
    p.add_argument("--difficulty", type=float, default=0.5)
    p.add_argument(
        "--max-episode-steps", type=int, default=None,
        help="step limit of the training envs (default: the registration's 600); evaluation "
        "always uses the registered limit",
    )  # fmt: skip
    p.add_argument("--eval-freq", type=int, default=10_000, help="env steps between evaluations")
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--n-steps", type=int, default=512, help="PPO: steps per env per update")
    p.add_argument("--learning-starts", type=int, default=5_000, help="SAC: random steps first")
    p.add_argument("--threads", type=int, default=1, help="torch threads (0: torch's default)")
    lean = p.add_argument_group("PPO's lean loop (--trainer lean; tunnelpark_gym.learning.ppo)")
    lean.add_argument(
        "--trainer", choices=TRAINERS, default=None,
        help="PPO: lean = the batched loop of tunnelpark_gym.learning.ppo (default with --vec "
        "native); sb3 = PPO.learn (default otherwise)",
    )  # fmt: skip
    lean.add_argument("--gamma", type=float, default=0.99, help="discount")
    lean.add_argument("--epochs", type=int, default=4, help="passes over each rollout")
    lean.add_argument("--minibatch", type=int, default=4096, help="states per gradient step")
    lean.add_argument("--ent-coef", type=float, default=0.0, help="entropy bonus")
    lean.add_argument(
        "--shaping", type=float, default=1.0,
        help="weight of the progress shaping Phi(s') - Phi(s) (0: the env's reward only)",
    )  # fmt: skip
    for name, default, unit, what in (
        ("lateral", 0.0, "m", "the car's offset sideways off the goal's axis"),
        ("heading", 1.0, "rad", "the heading error"),
        ("position", 1.0, "m", "the distance to the goal"),
        ("reeds-shepp", 0.0, "m", "the shortest Reeds-Shepp path to the goal pose (at the "
                                  "car's turning radius, obstacles ignored)"),
        ("geodesic", 0.0, "m", "the mean distance of the car's rear and front axles from the "
                               "goal's, round the obstacles"),
    ):  # fmt: skip
        lean.add_argument(f"--shaping-{name}", type=float, default=default,
                          help=f"the potential's weight (per {unit}) of {what}")  # fmt: skip
    lean.add_argument(
        "--shaping-lateral-lead", action="store_true",
        help="measure the sideways offset at the leading axle: the front axle in bays entered "
             "forwards",
    )  # fmt: skip
    lean.add_argument(
        "--difficulty-start", type=float, default=None,
        help="difficulty curriculum: start here, step up 0.1 at each validation whose success "
        "reaches --curriculum-threshold, up to --difficulty",
    )  # fmt: skip
    lean.add_argument("--curriculum-threshold", type=float, default=0.6)
    lean.add_argument(
        "--start-share", type=float, default=0.0,
        help="reverse curriculum: share of episodes started near the goal (fades out at the end)",
    )  # fmt: skip
    lean.add_argument("--start-radius", type=float, default=0.5, help="m: its first radius")
    lean.add_argument(
        "--start-mode", choices=START_MODES, default="line",
        help="line: between the goal and the scene's start; cone: around the goal's axis;"
        " walk: random drivable paths out of the goal (StartCurriculum)",
    )  # fmt: skip
    lean.add_argument(
        "--start-threshold", type=float, default=0.5,
        help="the radius grows by 1 m when the near-goal episodes park at this rate",
    )  # fmt: skip
    lean.add_argument(
        "--start-shrink-below", type=float, default=0.0,
        help="... and shrinks by 1 m when they park below this rate (0: never)",
    )  # fmt: skip
    lean.add_argument(
        "--start-per-kind", action="store_true",
        help="one start radius per kind of scene (forward-in and reverse-in bays apart), "
             "not per family",
    )  # fmt: skip
    lean.add_argument(
        "--anchor", type=float, default=0.0,
        help="weight of KL(initial policy || policy): keeps a fine-tuned --init policy close",
    )  # fmt: skip
    lean.add_argument(
        "--bc-data", nargs="+", default=[], metavar="DATASET",
        help="demonstrations (Minari folders or .npz) for a behaviour cloning term",
    )  # fmt: skip
    lean.add_argument(
        "--bc-coef", type=float, default=0.0,
        help="weight of the BC term: the expert actions' negative log-likelihood on --bc-data",
    )  # fmt: skip
    lean.add_argument(
        "--value-warmup", type=int, default=0,
        help="first updates fit the value net only (on the initial policy's own returns)",
    )  # fmt: skip
    lean.add_argument(
        "--stall-cut", type=int, default=0, metavar="K",
        help="cut a training episode (as a time limit) once its car has stayed within "
             "--stall-radius of one point for K steps (0: never)",
    )  # fmt: skip
    lean.add_argument("--stall-radius", type=float, default=0.3, metavar="M", help="m")
    lean.add_argument(
        "--shield", action="store_true",
        help="train (and validate) behind the lidar braking shield: it is part of the env's "
             "dynamics, PPO scores the policy's own sampled actions",
    )  # fmt: skip
    lean.add_argument(
        "--scene-replay", type=float, default=0.0, metavar="P",
        help="chance that a new training episode replays a scene that failed before "
             "(prioritised level replay; 0: never)",
    )  # fmt: skip
    lean.add_argument(
        "--scene-replay-tries", type=int, default=4, metavar="K",
        help="replays of one failed scene before it is dropped",
    )  # fmt: skip
    lean.add_argument("--net-arch", type=int, nargs="+", default=[256, 256])
    lean.add_argument("--activation", choices=("tanh", "relu"), default="tanh")
    lean.add_argument("--log-std-init", type=float, default=-0.5)
    lean.add_argument("--goal-zoom", type=float, default=0.5, help="m; 0: off (GoalZoom)")
    lean.add_argument(
        "--lidar-conv", type=int, nargs="*", default=[], metavar="C",
        help="channels of circular convolutions over the lidar ring (e.g. 16 32 32; "
             "tunnelpark_gym.learning.features.RingLidar); none: the rays are flat MLP inputs",
    )  # fmt: skip
    lean.add_argument("--lidar-kernel", type=int, default=5, metavar="K", help="rays (odd)")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    add_config_argument(p)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parse_args(parser, argv)
        fields = {k: getattr(args, k) for k in RLConfig.__dataclass_fields__}
        config = RLConfig(**fields)
    except ValueError as exc:
        raise SystemExit(f"train_rl: {exc}") from None
    out = Path(args.out)
    if out.exists():
        if not args.overwrite:
            raise SystemExit(f"train_rl: {str(out)!r} exists; pass --overwrite to replace it")
        shutil.rmtree(out)
    command = "python -m experiments.train_rl " + shlex.join(sys.argv[1:] if argv is None else argv)
    try:
        with interruptible():  # SIGTERM too stops at the next update, keeping everything
            s = train(config, command)
    except ValueError as exc:
        raise SystemExit(f"train_rl: {exc}") from None
    except KeyboardInterrupt:
        write_settings(out / "settings.toml", parser, args, note=command)
        kept = sorted(p.name for p in out.glob("*") if p.suffix in (".zip", ".csv", ".json"))
        print(f"train_rl: interrupted; kept {out}: {', '.join(kept) or 'nothing'}", file=sys.stderr)
        return 130
    write_settings(out / "settings.toml", parser, args, note=command)
    print(
        f"{s['algo']}{' + HER' if s['her'] else ''}: {s['timesteps']} steps in "
        f"{s['train_seconds']:.0f} s ({s['steps_per_second']:.0f} steps/s); success "
        + ", ".join(f"{r['timesteps']}: {100 * r['success_rate']:.0f}%" for r in s["eval"])
    )
    print(f"wrote {out / 'model.zip'}, {out / 'eval.csv'}, {out / 'success_vs_steps.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
