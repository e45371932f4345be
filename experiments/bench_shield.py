"""How often the lidar braking shield stops a car that drives blind at obstacles.

    python -m experiments.bench_shield [--family F ...] [--scenes 8] [--seed 0]
        [--speed 1 2] [--steering -0.3 0 0.3] [--memory 5] [--margin 0.05] [--json]

A "driver" that sees nothing holds a set speed (forward and reverse) with a constant steering
rate, from each scene's start, until it collides or 200 steps (20 s) pass. Every (scene,
steering rate, direction) is run twice: bare and behind
:class:`tunnelpark_gym.learning.shield.LidarShield` (``--memory`` frames remembered; 0: none).
Printed per family and speed: the collisions of each, out of the runs. A bare driver collides
in nearly every run; what the shielded one still hits is what the 64 rays saw too late.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

import numpy as np

__all__ = ["main", "collisions"]


def _driver(speed: float, steer: float):
    from planners.vehicle import VehicleParams
    from tunnelpark_gym.learning.policy import Policy

    v_max = VehicleParams().v_max  # the env's default car: obs[0] = v / v_max

    class HeldSpeed(Policy):
        """Hold ``speed`` m/s (negative: reverse) and steer at ``steer`` (normalised rate)."""

        def act(self, obs):
            v = float(obs[0]) * v_max
            return np.array([np.clip((speed - v) / 0.4, -1.0, 1.0), steer], np.float32)

    return HeldSpeed(name=f"held {speed:+g} m/s")


def collisions(family: str, speed: float, scenes: Sequence[int], steering: Sequence[float],
               memory: int, margin: float) -> tuple[int, int, int]:  # fmt: skip
    """``(bare collisions, shielded collisions, runs)`` for one family and speed."""
    import gymnasium as gym

    import tunnelpark_gym  # noqa: F401
    from tunnelpark_gym.learning.rollout import run_episode
    from tunnelpark_gym.learning.shield import ShieldedPolicy

    env = gym.make("TunnelPark-v0", family=family, max_episode_steps=200)
    bare = shielded = runs = 0
    for seed in scenes:
        for steer in steering:
            for sign in (1.0, -1.0):
                drv = _driver(sign * speed, steer)
                bare += run_episode(env, drv, seed, family).outcome == "collision"
                pol = ShieldedPolicy(name="shielded", inner=_driver(sign * speed, steer),
                                     shield_kwargs={"margin": margin}, memory=memory)  # fmt: skip
                shielded += run_episode(env, pol, seed, family).outcome == "collision"
                runs += 1
    env.close()
    return bare, shielded, runs


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m experiments.bench_shield",
        description="Collisions of a blind driver at a held speed, bare and behind the lidar "
        "braking shield.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--family", nargs="+", default=["perpendicular", "parallel", "cluttered", "lot"])
    p.add_argument("--scenes", type=int, default=8, help="scenes per family (seeds S..S+N-1)")
    p.add_argument("--seed", type=int, default=0, help="first scene seed")
    p.add_argument("--speed", nargs="+", type=float, default=[1.0, 2.0], help="held speeds, m/s")
    p.add_argument("--steering", nargs="+", type=float, default=[-0.3, 0.0, 0.3],
                   help="constant steering rates (normalised, [-1, 1])")  # fmt: skip
    p.add_argument("--memory", type=int, default=5, help="frames the shield remembers (0: none)")
    p.add_argument("--margin", type=float, default=0.05, help="shield margin, m")
    p.add_argument("--json", action="store_true", help="one JSON line per family and speed")
    args = p.parse_args(argv)
    if args.scenes < 1 or args.memory < 0 or not all(0 < s <= 3 for s in args.speed):
        p.error("--scenes must be >= 1, --memory >= 0 and every --speed in (0, 3] m/s")
    if not all(-1 <= s <= 1 for s in args.steering):
        p.error("--steering rates must lie in [-1, 1]")
    from tunnelpark_gym.learning.evaluation import check_family

    try:
        for f in args.family:
            check_family(f)
    except ValueError as exc:
        p.error(str(exc))
    scenes = range(args.seed, args.seed + args.scenes)
    if not args.json:
        print("| family | held speed (m/s) | runs | collisions, bare | collisions, shielded |")
        print("|---|---:|---:|---:|---:|")
    for f in args.family:
        for v in args.speed:
            bare, sh, n = collisions(f, v, scenes, args.steering, args.memory, args.margin)
            if args.json:
                print(json.dumps({"family": f, "speed": v, "runs": n, "bare": bare,
                                  "shielded": sh, "memory": args.memory}))  # fmt: skip
            else:
                print(f"| {f} | {v:g} | {n} | {bare} | {sh} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
