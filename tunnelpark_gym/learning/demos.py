"""Demonstrations of the planner expert in TunnelPark-v0, written as a Minari dataset
(:func:`generate`, behind ``python -m experiments.generate_demos``), and reading them back.

Episode i is the expert (:class:`tunnelpark_gym.expert.PlannerExpert`) in
``gym.make("TunnelPark-v0", family=F, difficulty=D)`` reset with seed S + i, whatever the
number of workers (``--workers K`` processes on this machine, or a Ray cluster with
``--ray ADDRESS``; ``local`` starts a local Ray instance; ``pip install 'tunnelpark[ray]'``).

``--near-goal R`` (m): the episode starts instead at rest at the end of a drivable walk of
R/2..R m out of its goal (:func:`tunnelpark_gym.learning.curricula.walk_start`, seeded by the
episode's seed; ``infos["state"][0]`` holds the start): how the expert finishes from where a
learner tends to stand, short of the goal or misaligned.

``--noise SIGMA`` (DART, Laskey et al. 2017): the EXECUTED action is the expert's action plus
Gaussian noise of std SIGMA (normalised action units, then clipped to [-1, 1]), drawn from
``np.random.default_rng([seed of the episode, NOISE_STREAM])`` (the same for any number of
workers); the expert answers from the states actually visited, so the data shows how it
recovers from small errors. The dataset's ``actions`` are the executed (noisy) ones (the
recovered env replays the episode from them); the LABELS are the expert's clean actions, in
``infos["expert_action"]``: row k + 1 holds the clean action of step k (row 0 repeats step
0's), which :func:`tunnelpark_gym.learning.data.load_minari` trains on.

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
counts, the rejected seeds and why, every attempted seed's outcome (``episodes``), the
throughput and the command.

Interrupted (SIGINT / SIGTERM, :class:`DemosInterrupted`): the workers are stopped and the
episodes that finished are written as a valid dataset (``report.json`` says
``"interrupted"``); ``resume=True`` on that folder runs the seeds not attempted yet (and those
whose episode errored) up to the requested count, and writes the whole dataset again, in seed
order, as one uninterrupted run would have.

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

import contextlib
import dataclasses
import json
import os
import shutil
import signal
import sys
import tempfile
import time
import warnings
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from planners.validation import check_int, check_number

from ..scenarios import FAMILIES
from .policy import NoisyExpertPolicy
from .rollout import EpisodeResult, failed_episode, run_episode
from .workers import Interrupted, TaskError, TaskPool, interruptible

__all__ = [
    "DemoReport",
    "DemosInterrupted",
    "generate",
    "load_demos",
    "episode_buffer",
    "DEMO_FAMILIES",
    "ENV_ID",
]

ENV_ID = "TunnelPark-v0"
DEMO_FAMILIES = FAMILIES  # every scenario family of the env
#: what a resumed run must share with the run it continues (report.json keys)
_IDENTITY = ("family", "difficulty", "noise", "seed", "keep_failed", "expert")


class DemosInterrupted(Interrupted):
    """:func:`generate` stopped by SIGINT / SIGTERM after writing what finished: ``report``
    (the :class:`DemoReport` written, ``kept`` episodes in the dataset, ``remaining`` seeds)."""

    def __init__(self, report: DemoReport, signum: int):
        super().__init__({}, signum)
        self.report = report


class _State:
    def __init__(self, family: str, difficulty: float, expert_config, noise: float = 0.0,
                 near_goal: float = 0.0):  # fmt: skip
        import gymnasium as gym

        import tunnelpark_gym  # noqa: F401

        self.family = family
        self.difficulty = difficulty
        self.near_goal = near_goal
        self.env = gym.make(ENV_ID, family=family, difficulty=difficulty)
        self.policy = NoisyExpertPolicy(noise, "planner", expert_config)


def _init(family, difficulty, expert_config, noise=0.0, near_goal=0.0):
    return _State(family, difficulty, expert_config, noise, near_goal)


def _episode(state: _State, payload) -> EpisodeResult:
    seed, crash = payload
    if crash is not None:
        crash(seed)  # a test hook: may raise or kill the worker for this seed
    options = None
    if state.near_goal > 0:  # a start near the goal (the scene's own where no walk leaves it)
        from .curricula import walk_start

        start = walk_start(state.family, state.difficulty, seed, state.near_goal)
        options = None if start is None else {"start": start}
    res = run_episode(state.env, state.policy, seed, family=state.family, options=options,
                      record=True)  # fmt: skip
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


def _expert_fields(expert_config) -> dict[str, Any] | None:
    if expert_config is None:
        return None
    return {
        "plan_margins": list(expert_config.plan_margins),
        "speed_cap": float(expert_config.speed_cap),
        "coarse_margins": bool(expert_config.coarse_margins),
    }


def _episode_summary(res: EpisodeResult, kept: bool) -> dict[str, Any]:
    """What report.json keeps of an attempted episode (to count it again after a resume)."""
    return {
        "outcome": res.outcome,
        "kept": kept,
        "reason": None if kept else _reason(res),
        "plan_status": res.plan_status,
        "plan_margin": None if not np.isfinite(res.plan_margin) else float(res.plan_margin),
        "tracking_error": (
            None if not np.isfinite(res.tracking_error) else float(res.tracking_error)
        ),
        "error": (res.error or "").splitlines()[0] if res.outcome == "error" else None,
    }


def _stored_buffers(out: Path) -> dict[int, Any]:
    """The episodes of the dataset in ``out`` as Minari episode buffers, by env seed."""
    from minari.data_collector import EpisodeBuffer

    if not (out / "data" / "metadata.json").is_file():
        return {}
    ds = load_demos(out)
    meta = list(ds.storage.get_episode_metadata(ds.episode_indices))
    buffers = {}
    for m, ep in zip(meta, ds.iterate_episodes(), strict=True):
        seed = int(np.asarray(m["seed"]).reshape(-1)[0])
        buffers[seed] = EpisodeBuffer(
            id=0,
            seed=seed,
            observations=np.asarray(ep.observations, np.float32),
            actions=np.asarray(ep.actions, np.float32),
            rewards=list(map(float, ep.rewards)),
            terminations=list(map(bool, ep.terminations)),
            truncations=list(map(bool, ep.truncations)),
            infos={k: np.asarray(v) for k, v in ep.infos.items()},
        )
    return buffers


def _previous_run(out: Path, identity: dict[str, Any]) -> tuple[dict[int, dict], dict[int, Any]]:
    """``(episode summaries, stored buffers)`` of the interrupted run in ``out`` that a resumed
    run with ``identity`` continues; raises ``ValueError`` when there is none or it differs."""
    path = out / "report.json"
    if not path.is_file():
        raise ValueError(f"cannot resume: {str(out)!r} holds no report.json of a generate run")
    old = json.loads(path.read_text())
    for key in _IDENTITY:
        if old.get(key) != identity[key]:
            raise ValueError(
                f"cannot resume {str(out)!r}: it was made with {key}={old.get(key)!r}, this run "
                f"asks for {key}={identity[key]!r}"
            )
    summaries = {int(k): v for k, v in old.get("episodes", {}).items() if v["outcome"] != "error"}
    buffers = _stored_buffers(out)
    missing = sorted(s for s, v in summaries.items() if v["kept"] and s not in buffers)
    if missing:
        raise ValueError(f"cannot resume {str(out)!r}: the dataset lacks kept seeds {missing[:5]}")
    return summaries, buffers


@contextlib.contextmanager
def _signals_deferred():
    """SIGINT / SIGTERM wait while a dataset is being written (a half-written one is lost)."""
    got: list[int] = []
    old = {}
    try:
        for s in (signal.SIGINT, signal.SIGTERM):
            old[s] = signal.signal(s, lambda signum, frame: got.append(signum))
    except ValueError:  # not the main thread: nothing to defer
        old = {}
    try:
        yield got
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def generate(
    family: str,
    episodes: int,
    seed: int,
    out: str | os.PathLike,
    workers: int | None = 1,
    ray: str | None = None,
    difficulty: float = 0.5,
    noise: float = 0.0,
    keep_failed: bool = False,
    overwrite: bool = False,
    progress: bool = False,
    expert_config=None,
    command: str = "",
    crash_hook=None,
    resume: bool = False,
    episode_timeout: float | None = 300.0,
    near_goal: float = 0.0,
) -> DemoReport:
    """Run the expert on seeds ``seed .. seed + episodes - 1`` and write the dataset to ``out``.

    See the module docstring. ``workers``: local worker processes, or with ``ray`` (an address;
    ``"local"`` starts Ray here) Ray actors (None: every CPU of the cluster).
    ``crash_hook(seed)`` (tests) runs in the worker before an episode. ``noise``: std of the
    Gaussian noise on the executed actions (normalised units). ``resume``: continue the
    interrupted run in ``out`` (module docstring). ``episode_timeout`` (s; None: none): with
    worker processes or Ray, an episode still running after that long has its worker killed
    and is rejected as an error (an expert that stops answering costs one episode, not the
    run). ``near_goal`` (m; 0: off): every episode starts at the end of a drivable walk out of
    its goal of ``near_goal / 2`` to ``near_goal`` m
    (:func:`tunnelpark_gym.learning.curricula.walk_start`), at rest, instead of the scene's
    start: demonstrations of how to finish from near the goal. Raises ``ValueError`` for bad
    arguments (an unknown family, a noise outside [0, 2], an existing ``out`` without ``overwrite`` or
    ``resume``) and when no episode can be kept; :class:`DemosInterrupted` after writing
    what finished when SIGINT / SIGTERM stop the run.
    """
    import gymnasium as gym

    import tunnelpark_gym  # noqa: F401

    if family not in DEMO_FAMILIES:
        raise ValueError(f"unknown scenario family {family!r}; choose from {DEMO_FAMILIES}")
    check_int("generate", "episodes", episodes, lo=1)
    difficulty = check_number("generate", "difficulty", difficulty, 0.0, 1.0)
    if not (isinstance(noise, (int, float)) and 0.0 <= float(noise) <= 2.0):
        raise ValueError(f"noise must be a number in [0, 2], got {noise!r}")
    out = Path(out)
    if out.exists() and not (overwrite or resume):
        raise ValueError(f"output folder {str(out)!r} exists; pass --overwrite to replace it")
    identity = {
        "family": family,
        "difficulty": float(difficulty),
        "noise": float(noise),
        "seed": int(seed),
        "keep_failed": bool(keep_failed),
        "expert": _expert_fields(expert_config),
    }
    near_goal = check_number("generate", "near_goal", near_goal, 0.0, 100.0)
    if near_goal > 0:  # absent when off: the folders of earlier runs still resume
        identity["near_goal"] = near_goal
    summaries: dict[int, dict] = {}
    buffers: dict[int, Any] = {}
    if resume and out.exists():
        summaries, buffers = _previous_run(out, identity)
    seeds = list(range(int(seed), int(seed) + episodes))
    todo = [s for s in seeds if s not in summaries]
    pool = TaskPool(
        _init,
        (family, float(difficulty), expert_config, float(noise), near_goal),
        workers,
        "ray" if ray is not None else "local",
        ray,
        task_timeout=episode_timeout,
    )
    t_call = time.perf_counter()
    keep_outcomes = ("success", "collision", "timeout") if keep_failed else ("success",)
    interrupted = None
    done: dict[int, Any] = {}
    bar = None
    t0 = time.perf_counter()
    try:
        with interruptible():
            if workers is not None and workers > 1 and ray is None and todo:
                from tunnelpark_gym.expert import PlannerExpert

                PlannerExpert.prepare(expert_config)  # forked workers inherit the solvers
            if progress:
                from tqdm.auto import tqdm

                bar = tqdm(total=len(todo), desc=f"{family} demos", unit="ep", file=sys.stderr)
            t0 = time.perf_counter()
            with pool:
                done = dict(enumerate(pool.map(_episode, [(s, crash_hook) for s in todo], bar)))
    except Interrupted as exc:
        done, interrupted = exc.done, exc.signum
    except KeyboardInterrupt as exc:  # before the first task: nothing ran
        interrupted = getattr(exc, "signum", signal.SIGINT)
    finally:
        if bar is not None:
            bar.close()
    seconds = time.perf_counter() - t0
    for i, r in sorted(done.items()):
        s = todo[i]
        if isinstance(r, TaskError):
            r = failed_episode("planner", family, s, r.message)
        kept = r.outcome in keep_outcomes and r.transitions is not None
        summaries[s] = _episode_summary(r, kept)
        if kept:
            buffers[s] = episode_buffer(r, 0)
    attempted = [s for s in seeds if s in summaries]
    kept_seeds = sorted(s for s in attempted if summaries[s]["kept"])
    rejected = {s: summaries[s]["reason"] for s in attempted if not summaries[s]["kept"]}
    if not kept_seeds and interrupted is None:
        raise ValueError(
            f"no episode of {family} could be kept: {dict(Counter(rejected.values()))}"
        )
    ran = len(done)
    report = _report(summaries, attempted, kept_seeds, rejected, buffers, identity, seeds)
    report.update(
        seconds=seconds,
        episodes_per_minute=60.0 * ran / seconds if seconds > 0 and ran else None,
        workers=pool.workers,
        ray=ray,
        command=command,
        dataset=str(out),
        resumed=bool(resume and len(attempted) > ran),
    )
    if interrupted is not None:
        report["interrupted"] = signal.Signals(interrupted).name
        report["remaining"] = len(seeds) - len(attempted)
    with _signals_deferred() as late:
        if kept_seeds:
            _write_dataset(out, [buffers[s] for s in kept_seeds], family, difficulty, noise,
                           seeds, keep_outcomes, rejected, gym)  # fmt: skip
        else:  # interrupted before any episode was kept: the report alone, for --resume
            if out.exists() and not resume:
                shutil.rmtree(out)
            out.mkdir(parents=True, exist_ok=True)
        total = time.perf_counter() - t_call
        report["seconds_total"] = total
        report["episodes_per_minute_total"] = 60.0 * ran / total if total > 0 and ran else None
        (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    if interrupted is None and late:
        interrupted = late[0]
    if interrupted is not None:
        raise DemosInterrupted(report, interrupted)
    return report


def _report(summaries, attempted, kept_seeds, rejected, buffers, identity, seeds) -> DemoReport:
    ok = [s for s in attempted if summaries[s]["plan_status"] == "ok"]
    trk = [summaries[s]["tracking_error"] for s in kept_seeds]
    trk = [t for t in trk if t is not None]
    margins = Counter(
        summaries[s]["plan_margin"] for s in kept_seeds if summaries[s]["plan_margin"] is not None
    )
    return DemoReport(
        family=identity["family"],
        difficulty=identity["difficulty"],
        noise=identity["noise"],
        seed=identity["seed"],
        keep_failed=identity["keep_failed"],
        expert=identity["expert"],
        seeds=[seeds[0], seeds[-1]],
        requested=len(seeds),
        kept=len(kept_seeds),
        kept_outcomes=dict(Counter(summaries[s]["outcome"] for s in kept_seeds)),
        rejected=dict(Counter(rejected.values())),
        rejected_seeds={str(k): v for k, v in rejected.items()},
        errors={
            str(s): summaries[s]["error"] for s in attempted if summaries[s]["outcome"] == "error"
        },
        plan_success=len(ok) / len(attempted) if attempted else 0.0,
        success_among_planned=(
            sum(summaries[s]["outcome"] == "success" for s in ok) / max(1, len(ok))
        ),
        mean_tracking_error=float(np.mean(trk)) if trk else None,
        plan_margins_kept={f"{m:g}": n for m, n in sorted(margins.items())},
        steps=int(sum(len(buffers[s]) for s in kept_seeds)),
        episodes={str(s): summaries[s] for s in attempted},
    )


def _write_dataset(out, buffers, family, difficulty, noise, seeds, keep_outcomes, rejected, gym):
    """The Minari dataset of ``buffers`` (in seed order) at ``out``: written to a staging
    folder beside it, then moved in place of what was there."""
    import minari

    from tunnelpark_gym.expert import DECISIONS, PLAN_STATUS_CODES

    buffers = [dataclasses.replace(b, id=i) for i, b in enumerate(buffers)]
    env = gym.make(ENV_ID, family=family, difficulty=float(difficulty))
    description = (
        f"Planner-expert demonstrations in {ENV_ID} (family {family}, difficulty {difficulty}); "
        f"episode i reset with seed {seeds[0]} + i; executed-action noise std {float(noise)} "
        "(labels: infos expert_action, row k + 1 for step k); "
        f"{len(buffers)} of {len(seeds)} episodes kept "
        f"({', '.join(keep_outcomes)}); rejected: {dict(Counter(rejected.values()))}. "
        f"infos: plan_status codes {PLAN_STATUS_CODES}; expert_decision indexes {list(DECISIONS)}."
    )
    parent = out.parent if out.parent.exists() else None
    # absolute: minari 0.5.4 joins a relative data path onto itself when it sizes the file
    staging = Path(tempfile.mkdtemp(prefix=".demos-", dir=parent)).resolve()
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
        old = None
        if out.exists():
            old = staging / "previous"
            shutil.move(str(out), str(old))
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(staging / dataset_id), str(out))
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        env.close()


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
