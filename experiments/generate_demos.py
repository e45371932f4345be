"""Demonstrations of the planner expert in TunnelPark-v0, saved as a Minari dataset.

    python -m experiments.generate_demos --family F --episodes N --seed S --out DIR
        [--workers K] [--ray ADDRESS] [--difficulty 0.5] [--noise SIGMA] [--keep-failed]
        [--plan-margins M [M ...]] [--speed-cap V] [--coarse-margins] [--overwrite] [--no-progress]

Episode i is the expert (:class:`tunnelpark_gym.expert.PlannerExpert`) in
``gym.make("TunnelPark-v0", family=F, difficulty=D)`` reset with seed S + i, whatever the
number of workers (``--workers K`` processes on this machine, or a Ray cluster with
``--ray ADDRESS``; ``local`` starts a local Ray instance; ``pip install 'tunnelpark[ray]'``).

``--noise SIGMA`` (DART, Laskey et al. 2017): the EXECUTED action is the expert's action plus
Gaussian noise of std SIGMA (normalised action units, then clipped to [-1, 1]), drawn from
``np.random.default_rng([seed of the episode, NOISE_STREAM])`` (the same for any number of
workers); the expert answers from the states actually visited, so the data shows how it
recovers from small errors. The dataset's ``actions`` are the executed (noisy) ones (the
recovered env replays the episode from them); the LABELS are the expert's clean actions, in
``infos["expert_action"]``: row k + 1 holds the clean action of step k (row 0 repeats step
0's), which :func:`experiments.learning.load_minari` trains on.

``--plan-margins M ...`` (m): the expert's first plan keeps the first of these extra
clearances that gives a plan (:attr:`tunnelpark_gym.expert.ExpertConfig.plan_margins`): a
learner that imitates a plan with 10 cm to spare may err by a few cm; the paper's tunnels
(the default, 0) leave the car a few cm in the default slots. ``--speed-cap V`` (m/s): the
expert plans for at most V instead of the car's v_max (:attr:`ExpertConfig.speed_cap`).
``--coarse-margins``: the hybrid A* search of each plan margin grows the car by that margin
too (:attr:`ExpertConfig.coarse_margins`); without it the tunnels around the 5 cm search path
rarely allow more than 0.1 m.

Kept: the episodes in which the expert parked (with ``--keep-failed`` also those that ended in a
collision or a time-out). Rejected, counted and reported (never silently dropped): episodes
whose first plan failed (an expert failure, with the planner's status), closed-loop failures
(without ``--keep-failed``) and episodes whose worker raised or died (each loses only itself).

``DIR`` (must not exist unless ``--overwrite``) is the Minari dataset's folder: ``DIR/data/``
holds its ``metadata.json`` and ``main_data.hdf5`` (``minari.MinariDataset(DIR / "data")`` or
:func:`load_demos` reads it; ``recover_environment()`` makes the env, and
``env.reset(seed=episode.id's seed)`` the episode's scenario). ``DIR/report.json`` has the
counts, the rejected seeds and why, the throughput and the command.

Every episode holds ``observations`` (T+1, 70) float32, ``actions`` (T, 2) float32 in
[-1, 1], ``rewards``, ``terminations``, ``truncations`` and ``infos`` (T+1 rows, the reset's
first): the env's ``is_success``, ``collision``, ``t`` (s), ``speed`` (m/s), ``distance`` (m),
``heading_error`` (rad), ``state`` ([x, y, theta, v, phi]) and the expert's ``planned_tf``
(s, of the episode's first plan), ``plan_status`` (code, :data:`PLAN_STATUS_CODES`),
``plan_time`` (s), ``expert_decision`` (index in ``DECISIONS``), ``expert_tracking_error`` (m),
``expert_replans`` and ``expert_decision_time`` (s), and ``expert_action`` (2,) (the clean
expert action, see ``--noise``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shlex
import shutil
import sys
import tempfile
import time
import warnings
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .learning import add_expert_arguments
from .policies import ExpertPolicy
from .rollout import EpisodeResult, failed_episode, run_episode
from .workers import TaskError, run_tasks

__all__ = [
    "DemoReport",
    "generate",
    "load_demos",
    "episode_buffer",
    "main",
    "DEMO_FAMILIES",
    "ENV_ID",
    "NOISE_STREAM",
    "NoisyExpertPolicy",
]

ENV_ID = "TunnelPark-v0"
DEMO_FAMILIES = ("perpendicular", "parallel", "angled", "cluttered", "tpcap", "liom", "mixed")
#: second entry of the noise generator's seed (the first is the episode's env seed)
NOISE_STREAM = 0xDA27


class NoisyExpertPolicy(ExpertPolicy):
    """The planner expert whose executed action carries Gaussian noise (DART).

    ``act(obs)`` returns ``clip(expert action + N(0, noise^2 I), -1, 1)`` (normalised action
    units); the clean expert action of that decision is kept in :attr:`label` and written to
    the dataset's infos as ``expert_action``. ``noise = 0`` gives the expert itself (and
    ``expert_action`` equal to the executed action). ``reset(seed)`` reseeds the noise from the
    episode's seed (:data:`NOISE_STREAM`).
    """

    def __init__(self, noise: float, name: str = "planner", config=None):
        noise = float(noise)
        if not (np.isfinite(noise) and 0.0 <= noise <= 2.0):
            raise ValueError(f"noise must be a number in [0, 2], got {noise!r}")
        super().__init__(name=name, config=config)
        self.noise = noise
        self.label = np.zeros(2, np.float32)
        self._rng = np.random.default_rng([0, NOISE_STREAM])

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._rng = np.random.default_rng([int(seed or 0), NOISE_STREAM])
        self.label = np.zeros(2, np.float32)

    def act(self, obs) -> np.ndarray:
        clean = np.asarray(super().act(obs), np.float32).reshape(-1)
        self.label = clean.copy()
        if self.noise == 0.0:
            return clean
        noisy = clean + self._rng.normal(0.0, self.noise, clean.shape)
        return np.clip(noisy, -1.0, 1.0).astype(np.float32)

    def dataset_info(self, info):
        row = super().dataset_info(info)
        row["expert_action"] = self.label.astype(np.float64).copy()
        return row


# ------------------------------------------------------------------------------ episodes
class _State:
    def __init__(self, family: str, difficulty: float, expert_config, noise: float = 0.0):
        import gymnasium as gym

        import tunnelpark_gym  # noqa: F401

        self.family = family
        self.env = gym.make(ENV_ID, family=family, difficulty=difficulty)
        self.policy = NoisyExpertPolicy(noise, "planner", expert_config)


def _init(family, difficulty, expert_config, noise=0.0):
    return _State(family, difficulty, expert_config, noise)


def _episode(state: _State, payload) -> EpisodeResult:
    seed, crash = payload
    if crash is not None:
        crash(seed)  # a test hook: may raise or kill the worker for this seed
    res = run_episode(state.env, state.policy, seed, family=state.family, record=True)
    res.states = None  # the transitions hold the states
    return res


def episode_buffer(res: EpisodeResult, episode_id: int):
    """The :class:`minari.data_collector.EpisodeBuffer` of a recorded episode."""
    from minari.data_collector import EpisodeBuffer

    tr = res.transitions
    if tr is None or not tr.actions:
        raise ValueError(f"episode of seed {res.seed} has no recorded steps")
    keys = list(tr.infos[0])
    infos: dict[str, Any] = {}
    for k in keys:
        vals = [row[k] for row in tr.infos]
        arr = np.asarray(vals)
        if arr.dtype == object:
            raise ValueError(f"info {k!r} is not numeric")
        infos[k] = arr
    return EpisodeBuffer(
        id=int(episode_id),
        seed=int(res.seed),
        observations=np.asarray(tr.observations, np.float32),
        actions=np.asarray(tr.actions, np.float32),
        rewards=list(map(float, tr.rewards)),
        terminations=list(map(bool, tr.terminations)),
        truncations=list(map(bool, tr.truncations)),
        infos=infos,
    )


class DemoReport(dict):
    """What a generation did (a dict, written as ``report.json``): ``requested``, ``kept``,
    ``rejected`` (by reason), ``rejected_seeds`` ({seed: reason}), ``seconds`` and
    ``episodes_per_minute`` (the episodes themselves: wall time from the first task handed out
    to the last result), ``seconds_total`` and ``episodes_per_minute_total`` (the whole call:
    solver preparation, worker start-up, episodes and writing the dataset),
    ``mean_tracking_error`` (m), ``plan_margins_kept`` ({margin in m: kept episodes whose first
    plan kept it}), ``dataset`` (its folder)."""


def _reason(res: EpisodeResult) -> str:
    if res.outcome == "expert_failure":
        return f"plan_failed:{res.plan_status}"
    if res.outcome == "error":
        return "error"
    return res.outcome


@contextlib.contextmanager
def _minari_root(path: Path):
    """Minari finds its datasets through MINARI_DATASETS_PATH: point it at ``path`` meanwhile."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def generate(
    family: str,
    episodes: int,
    seed: int,
    out: str | os.PathLike,
    workers: int = 1,
    ray: str | None = None,
    difficulty: float = 0.5,
    noise: float = 0.0,
    keep_failed: bool = False,
    overwrite: bool = False,
    progress: bool = False,
    expert_config=None,
    command: str = "",
    crash_hook=None,
) -> DemoReport:
    """Run the expert on seeds ``seed .. seed + episodes - 1`` and write the dataset to ``out``.

    See the module docstring. ``crash_hook(seed)`` (tests) runs in the worker before an
    episode. ``noise``: std of the Gaussian noise on the executed actions (normalised units;
    see the module docstring). Raises ``ValueError`` for bad arguments (an unknown family, a
    noise outside [0, 2], an existing ``out`` without ``overwrite``) and when no episode can
    be kept.
    """
    import gymnasium as gym
    import minari

    import tunnelpark_gym  # noqa: F401

    if family not in DEMO_FAMILIES:
        raise ValueError(f"unknown scenario family {family!r}; choose from {DEMO_FAMILIES}")
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    if not 0.0 <= float(difficulty) <= 1.0:
        raise ValueError(f"difficulty must be in [0, 1], got {difficulty!r}")
    if not (isinstance(noise, (int, float)) and 0.0 <= float(noise) <= 2.0):
        raise ValueError(f"noise must be a number in [0, 2], got {noise!r}")
    out = Path(out)
    if out.exists() and not overwrite:
        raise ValueError(f"output folder {str(out)!r} exists; pass --overwrite to replace it")
    seeds = list(range(int(seed), int(seed) + episodes))
    t_call = time.perf_counter()
    if workers > 1 and ray is None:
        from tunnelpark_gym.expert import PlannerExpert

        PlannerExpert.prepare(expert_config)  # forked workers inherit the built solvers
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(seeds), desc=f"{family} demos", unit="ep", file=sys.stderr)
    t0 = time.perf_counter()
    try:
        raw = run_tasks(
            _episode,
            [(s, crash_hook) for s in seeds],
            _init,
            (family, float(difficulty), expert_config, float(noise)),
            workers,
            ray,
            bar,
        )
    finally:
        if bar is not None:
            bar.close()
    seconds = time.perf_counter() - t0
    results = [
        failed_episode("planner", family, s, r.message) if isinstance(r, TaskError) else r
        for s, r in zip(seeds, raw, strict=True)
    ]
    keep_outcomes = ("success", "collision", "timeout") if keep_failed else ("success",)
    kept = [r for r in results if r.outcome in keep_outcomes and r.transitions is not None]
    rejected = {r.seed: _reason(r) for r in results if r not in kept}
    errors = {r.seed: (r.error or "").splitlines()[0] for r in results if r.outcome == "error"}
    if not kept:
        raise ValueError(
            f"no episode of {family} could be kept: {dict(Counter(rejected.values()))}"
        )
    buffers = [episode_buffer(r, i) for i, r in enumerate(kept)]
    trk = [r.tracking_error for r in kept if np.isfinite(r.tracking_error)]
    report = DemoReport(
        family=family,
        difficulty=float(difficulty),
        noise=float(noise),
        seeds=[seeds[0], seeds[-1]],
        requested=len(seeds),
        kept=len(kept),
        kept_outcomes=dict(Counter(r.outcome for r in kept)),
        rejected=dict(Counter(rejected.values())),
        rejected_seeds={str(k): v for k, v in rejected.items()},
        errors={str(k): v for k, v in errors.items()},
        plan_success=sum(r.plan_status == "ok" for r in results) / len(results),
        success_among_planned=(
            sum(r.outcome == "success" for r in results if r.plan_status == "ok")
            / max(1, sum(r.plan_status == "ok" for r in results))
        ),
        mean_tracking_error=float(np.mean(trk)) if trk else None,
        plan_margins_kept={
            f"{m:g}": n
            for m, n in sorted(
                Counter(r.plan_margin for r in kept if np.isfinite(r.plan_margin)).items()
            )
        },
        steps=int(sum(len(b) for b in buffers)),
        seconds=seconds,
        episodes_per_minute=60.0 * len(seeds) / seconds if seconds > 0 else None,
        workers=workers,
        ray=ray,
        command=command,
        dataset=str(out),
    )
    env = gym.make(ENV_ID, family=family, difficulty=float(difficulty))
    from tunnelpark_gym.expert import DECISIONS, PLAN_STATUS_CODES

    description = (
        f"Planner-expert demonstrations in {ENV_ID} (family {family}, difficulty {difficulty}); "
        f"episode i reset with seed {seeds[0]} + i; executed-action noise std {float(noise)} "
        "(labels: infos expert_action, row k + 1 for step k); "
        f"{len(kept)} of {len(seeds)} episodes kept "
        f"({', '.join(keep_outcomes)}); rejected: {dict(Counter(rejected.values()))}. "
        f"infos: plan_status codes {PLAN_STATUS_CODES}; expert_decision indexes {list(DECISIONS)}."
    )
    staging = Path(
        tempfile.mkdtemp(prefix=".demos-", dir=out.parent if out.parent.exists() else None)
    )
    try:
        dataset_id = f"tunnelpark/{family}-expert-v0"
        with _minari_root(staging), warnings.catch_warnings():
            for what in ("author_email", "code_permalink"):  # we have neither to give
                warnings.filterwarnings("ignore", message=f".*{what}.*")
            minari.create_dataset_from_buffers(
                dataset_id=dataset_id,
                buffer=buffers,
                env=env,
                eval_env=env.spec,
                algorithm_name="tunnelpark_gym.expert.PlannerExpert (tunnel OCP planner + TV-LQR)",
                author="TunnelPark",
                description=description,
                requirements=["tunnelpark"],
            )
        if out.exists():
            shutil.rmtree(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(staging / dataset_id), str(out))
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        env.close()
    total = time.perf_counter() - t_call
    report["seconds_total"] = total
    report["episodes_per_minute_total"] = 60.0 * len(seeds) / total if total > 0 else None
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


def load_demos(path: str | os.PathLike):
    """The :class:`minari.MinariDataset` in ``path`` (a folder written by :func:`generate`, or
    its ``data/`` folder). Raises ``ValueError`` naming the path when it is not one."""
    import minari

    root = Path(path)
    for cand in (root, root / "data"):
        if (cand / "metadata.json").is_file():
            try:
                return minari.MinariDataset(cand)
            except Exception as exc:  # damaged metadata or storage
                raise ValueError(f"dataset {str(root)!r} is corrupt: {exc}") from None
    raise ValueError(f"{str(root)!r} is not a Minari dataset (no metadata.json in it or data/)")


# ------------------------------------------------------------------------------ CLI
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.generate_demos",
        description="Planner-expert demonstrations in TunnelPark-v0 as a Minari dataset.",
    )
    ap.add_argument("--family", required=True, help=f"scenario family: {DEMO_FAMILIES}")
    ap.add_argument("--episodes", type=int, required=True, help="episodes to run")
    ap.add_argument("--seed", type=int, default=0, help="episode i uses seed SEED + i")
    ap.add_argument("--out", type=Path, required=True, help="dataset folder (must not exist)")
    ap.add_argument("--workers", type=int, default=1, help="worker processes")
    ap.add_argument("--ray", metavar="ADDRESS", help="run on Ray ('local' starts one here)")
    ap.add_argument("--difficulty", type=float, default=0.5, help="scenario difficulty in [0, 1]")
    ap.add_argument(
        "--noise", type=float, default=0.0,
        help="DART: std of Gaussian noise on the executed actions (normalised units); "
        "the labels (infos expert_action) stay the expert's clean actions",
    )  # fmt: skip
    add_expert_arguments(ap, "the expert's")
    ap.add_argument("--keep-failed", action="store_true", help="also keep collisions and time-outs")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    command = "python -m experiments.generate_demos " + " ".join(
        shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv)
    )
    if args.workers < 1:
        print(f"error: --workers must be >= 1, got {args.workers}", file=sys.stderr)
        return 2
    try:
        given = {}  # the ExpertConfig fields the command line sets (the rest: defaults)
        if args.plan_margins is not None:
            given["plan_margins"] = tuple(args.plan_margins)
        if args.speed_cap is not None:
            given["speed_cap"] = args.speed_cap
        if args.coarse_margins:
            given["coarse_margins"] = True
        expert_config = None
        if given:
            from tunnelpark_gym.expert import ExpertConfig

            expert_config = ExpertConfig(**given)
        report = generate(
            args.family,
            args.episodes,
            args.seed,
            args.out,
            workers=args.workers,
            ray=args.ray,
            difficulty=args.difficulty,
            noise=args.noise,
            keep_failed=args.keep_failed,
            overwrite=args.overwrite,
            progress=not args.no_progress,
            expert_config=expert_config,
            command=command,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(
        f"{report['family']}: kept {report['kept']} of {report['requested']} episodes "
        f"({report['steps']} steps); rejected {report['rejected'] or 'none'}; "
        f"plan success {report['plan_success']:.1%}, closed-loop success among planned "
        f"{report['success_among_planned']:.1%}; {report['seconds']:.1f} s, "
        f"{report['episodes_per_minute']:.1f} episodes/min with {args.workers} worker(s) "
        f"({report['seconds_total']:.1f} s, {report['episodes_per_minute_total']:.1f} "
        "episodes/min with start-up and writing); "
        f"wrote {args.out}"
    )
    for seed, msg in list(report["errors"].items())[:5]:
        print(f"note: seed {seed} failed: {msg}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
