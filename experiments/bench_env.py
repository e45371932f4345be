"""Throughput of TunnelPark-v0: steps per second for one env and for a vector of envs.

    python -m experiments.bench_env [--steps N] [--num-envs K] [--rays 64] [--family mixed]
                                    [--backend numpy|pymunk] [--vs-highway] [--seed S]

Random actions (drawn up front from ``np.random.default_rng(seed)``), no rendering, envs made
with ``gymnasium.make`` (so with the registered wrappers) and reset whenever an episode ends.
Printed: steps/s counting everything (``total``), counting only ``step`` calls
(``step-only``) and per second of this process's CPU time (everything; less sensitive to other
work on the machine), the median ``reset`` time per generated family, and the same loop for
``SyncVectorEnv`` and ``AsyncVectorEnv`` of K envs, and a table of the natively batched env
(``gym.make_vec("TunnelPark-v0", num_envs=N)``, autoreset included) at N = 1, 16, 64, 256, 1024
(``--native-sizes``) with its ratio to the single env's total steps/s of the same run, the same
ratio per CPU-second of this process (in-process scenes), and the load average (other work on
the machine moves all of them; the CPU-second ratio least). With ``--vs-highway`` highway-env's
``parking-v0`` runs the same single-env loop in the same process and the ratio is printed
(highway-env is an optional extra: ``pip install highway-env``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from tunnelpark_gym.scenarios import FAMILIES, GENERATED_FAMILIES
from tunnelpark_gym.world import BACKENDS, LidarSpec

ENV_ID = "tunnelpark_gym:TunnelPark-v0"


def run_single(env: gym.Env, actions: np.ndarray, seed: int, desc: str) -> dict:
    """Step ``env`` through ``actions``, resetting when an episode ends; time it."""
    env.reset(seed=seed)
    n = len(actions)
    chunks = np.array_split(np.arange(n), min(n, 20))
    reset_time = 0.0
    episodes = 0
    step = env.step
    c0 = time.process_time()
    t0 = time.perf_counter()
    for chunk in tqdm(chunks, desc=desc, leave=False, file=sys.stderr):
        for i in chunk.tolist():
            _, _, terminated, truncated, _ = step(actions[i])
            if terminated or truncated:
                t1 = time.perf_counter()
                env.reset()
                reset_time += time.perf_counter() - t1
                episodes += 1
    total = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return {
        "steps": n,
        "seconds": total,
        "total_sps": n / total,
        "step_sps": n / max(total - reset_time, 1e-12),
        "cpu_sps": n / max(cpu, 1e-12),
        "episodes": episodes,
    }


def run_vector(env: gym.vector.VectorEnv, actions: np.ndarray, seed: int, desc: str) -> dict:
    """Step a vector env through ``actions`` (T, K, 2); autoreset is the vector env's."""
    env.reset(seed=seed)
    steps = actions.shape[0] * actions.shape[1]
    c0 = time.process_time()
    t0 = time.perf_counter()
    for a in tqdm(actions, desc=desc, leave=False, file=sys.stderr, mininterval=0.5):
        env.step(a)
    total = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return {
        "steps": steps,
        "seconds": total,
        "total_sps": steps / total,
        "cpu_sps": steps / max(cpu, 1e-12),
    }


def run_native(
    n: int, steps: int, family: str, rays: int, seed: int, workers: int, warmup: int
) -> dict:
    """Steps/s of the natively batched env of ``n`` cars over ``steps`` batch steps after
    ``warmup`` untimed ones (episodes under way, scene workers started), autoresets included."""
    venv = gym.make_vec(
        ENV_ID, num_envs=n, family=family, lidar={"n_rays": rays}, scene_workers=workers
    )
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, (warmup + steps, n, 2)).astype(np.float32)
    venv.reset(seed=seed)
    for a in actions[:warmup]:  # the first call also compiles the kernels (cached on disk)
        venv.step(a)
    res = run_vector(venv, actions[warmup:], seed, f"native x{n}")
    venv.close()
    return res


def reset_times(env: gym.Env, family: str, n: int, seed: int) -> float:
    """Median wall time (s) of ``reset`` with scenarios of ``family``."""
    env.reset(seed=seed, options={"family": family})
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        env.reset(options={"family": family})
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def make_highway():
    try:
        import highway_env  # noqa: F401  (registers parking-v0)
    except ImportError:
        raise SystemExit(
            "--vs-highway needs highway-env, an optional extra: pip install highway-env"
        ) from None
    return gym.make("parking-v0")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.bench_env",
        description="Steps per second of TunnelPark-v0 (one env and a vector of envs), "
        "random actions, no rendering; optionally against highway-env's parking-v0.",
    )
    ap.add_argument(
        "--steps", type=int, default=20000, help="steps per measurement (default 20000)"
    )
    ap.add_argument("--num-envs", type=int, default=2, help="envs in the vector runs (default 2)")
    ap.add_argument("--rays", type=int, default=64, help="lidar rays (default 64)")
    ap.add_argument("--family", default="mixed", choices=FAMILIES, help="scenario family")
    ap.add_argument("--backend", default="numpy", choices=BACKENDS, help="world backend")
    ap.add_argument("--resets", type=int, default=200, help="resets timed per family (default 200)")
    ap.add_argument(
        "--vs-highway",
        action="store_true",
        help="also run highway-env's parking-v0 and print the ratio",
    )
    ap.add_argument(
        "--highway-steps",
        type=int,
        default=2000,
        help="steps of parking-v0 (default 2000; it is slow)",
    )
    ap.add_argument("--no-vector", action="store_true", help="skip the vector-env runs")
    ap.add_argument(
        "--native-sizes",
        type=int,
        nargs="*",
        default=[1, 16, 64, 256, 1024],
        help="batch sizes of the native vector env (default 1 16 64 256 1024; none: skip)",
    )
    ap.add_argument(
        "--native-steps", type=int, default=300, help="timed batch steps per size (default 300)"
    )
    ap.add_argument(
        "--native-warmup", type=int, default=150, help="untimed batch steps first (default 150)"
    )
    ap.add_argument(
        "--scene-workers",
        type=int,
        default=1,
        help="also measure with this many scene workers (default 1; 0: in-process only)",
    )
    ap.add_argument("--seed", type=int, default=0, help="seed of actions and scenarios")
    return ap


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.steps < 1 or args.num_envs < 1 or args.rays < 0 or args.resets < 1:
        parser.error("--steps, --num-envs and --resets must be >= 1, --rays >= 0")
    if any(n < 1 for n in args.native_sizes) or args.native_steps < 1 or args.native_warmup < 1:
        parser.error("--native-sizes, --native-steps and --native-warmup must be >= 1")
    if args.scene_workers < 0:
        parser.error("--scene-workers must be >= 0")
    if args.vs_highway:
        highway = make_highway()  # fail early, before the long runs
    rng = np.random.default_rng(args.seed)
    kwargs = {"family": args.family, "lidar": LidarSpec(n_rays=args.rays), "backend": args.backend}
    env = gym.make(ENV_ID, **kwargs)
    actions = rng.uniform(-1.0, 1.0, (args.steps, 2)).astype(np.float32)
    single = run_single(env, actions, args.seed, "TunnelPark-v0")
    print(
        f"TunnelPark-v0 ({args.family}, {args.rays} rays, {args.backend}): "
        f"{single['total_sps']:,.0f} steps/s total, {single['step_sps']:,.0f} steps/s step-only, "
        f"{single['cpu_sps']:,.0f} steps per CPU-second "
        f"({single['steps']} steps, {single['episodes']} episodes ended)"
    )
    for fam in GENERATED_FAMILIES:
        med = reset_times(env, fam, args.resets, args.seed)
        print(f"reset {fam:13s}: median {med * 1e3:.2f} ms over {args.resets}")
    env.close()
    if not args.no_vector:
        k = args.num_envs
        vec_actions = rng.uniform(-1.0, 1.0, (max(1, args.steps // k), k, 2)).astype(np.float32)
        for mode in ("sync", "async"):
            venv = gym.make_vec(ENV_ID, num_envs=k, vectorization_mode=mode, **kwargs)
            res = run_vector(venv, vec_actions, args.seed, f"{mode} x{k}")
            venv.close()
            print(
                f"{mode:5s} vector of {k}: {res['total_sps']:,.0f} steps/s ({res['steps']} steps)"
            )
    if args.native_sizes:
        from tunnelpark_gym.vector import KERNEL

        load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
        print(
            f"native batch (gym.make_vec, kernel {KERNEL}, {args.native_steps} batch steps "
            f"after {args.native_warmup}, autoresets included; load average {load}):"
        )
        cols = [0] + ([args.scene_workers] if args.scene_workers else [])
        head = "".join(f" {'steps/s w=' + str(w):>14s} {'vs single':>9s}" for w in cols)
        print(f"{'N':>6s}{head} {'CPU-s w=0':>10s}")
        for n in args.native_sizes:
            row = f"{n:6d}"
            for w in cols:
                res = run_native(
                    n, args.native_steps, args.family, args.rays, args.seed, w, args.native_warmup
                )
                ratio = res["total_sps"] / single["total_sps"]
                row += f" {res['total_sps']:14,.0f} {ratio:8.1f}x"
                if w == 0:
                    cpu_ratio = res["cpu_sps"] / single["cpu_sps"]
            print(f"{row} {cpu_ratio:9.1f}x")
        print(
            "(w: scene_workers, processes drawing the autoresets' scenes ahead; CPU-s: the same "
            "ratio per second of this process's CPU time, less moved by other work)"
        )
    if args.vs_highway:
        h_actions = rng.uniform(-1.0, 1.0, (args.highway_steps, 2)).astype(np.float32)
        hw = run_single(highway, h_actions, args.seed, "parking-v0")
        highway.close()
        n = min(args.steps, args.highway_steps)
        ours = run_single(gym.make(ENV_ID, **kwargs), actions[:n], args.seed, "TunnelPark-v0")
        print(f"highway-env parking-v0: {hw['total_sps']:,.0f} steps/s total ({hw['steps']} steps)")
        print(
            f"ratio TunnelPark-v0 / parking-v0: {ours['total_sps'] / hw['total_sps']:.1f}x "
            f"(same loop, same process, {n} vs {hw['steps']} steps)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
