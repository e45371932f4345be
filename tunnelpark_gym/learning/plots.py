"""The evaluation's pictures: outcome rates per family, each policy's paths, and videos.

Matplotlib (and moviepy, for MP4s) are imported inside the functions that draw.
"""

from __future__ import annotations

import importlib.util
import math
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .policy import Policy
from .rollout import EpisodeResult, run_episode

__all__ = ["plot_rates", "plot_trajectories", "record_videos"]

_COLOURS = {
    "success": "#2e8b57",
    "collision": "#c0392b",
    "timeout": "#e0a020",
    "expert_failure": "#7f7f7f",
    "error": "#000000",
}


def plot_rates(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """Stacked bars of the outcome rates: one group per family, one bar per policy."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    families = list(dict.fromkeys(r["family"] for r in rows))
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    fig = Figure(figsize=(max(5.0, 1.6 * len(families) * max(1, len(policies)) / 2 + 2), 4.2))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    width = 0.8 / max(1, len(policies))
    keys = ("success", "collision", "timeout", "expert_failure", "error")
    for pi, pol in enumerate(policies):
        for fi, fam in enumerate(families):
            row = next((r for r in rows if r["policy"] == pol and r["family"] == fam), None)
            if row is None:
                continue
            x = fi + (pi - (len(policies) - 1) / 2) * width
            bottom = 0.0
            for k in keys:
                v = row[f"{k}_rate"]
                ax.bar(
                    x,
                    100 * v,
                    width * 0.9,
                    bottom=100 * bottom,
                    color=_COLOURS[k],
                    label=k.replace("_", " ") if (pi == 0 and fi == 0) else None,
                )
                bottom += v
            ax.text(x, 101, pol, rotation=90, ha="center", va="bottom", fontsize=7)
    ax.set_xticks(range(len(families)), families)
    ax.set_ylabel("episodes (%)")
    ax.set_ylim(0, 135)
    ax.set_title("Outcomes per family (bars: policies)")
    ax.legend(loc="upper right", fontsize=7, ncol=5)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def plot_trajectories(
    path: Path,
    family: str,
    results: Sequence[EpisodeResult],
    policies: Sequence[Policy],
    difficulty: float,
) -> None:
    """Each policy's path of P on the first seeds of ``family`` (one panel per scenario)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from tunnelpark_gym.rendering import draw_scene

    eps = [r for r in results if r.family == family and r.states is not None]
    seeds = sorted({r.seed for r in eps})
    if not seeds:
        return
    cols = min(len(seeds), 2)
    rows = math.ceil(len(seeds) / cols)
    from .evaluation import make_env

    env = make_env(policies[0], family, difficulty)
    env.reset(seed=seeds[0])
    x0, y0, x1, y1 = env.unwrapped.scenario.region
    aspect = min(1.5, max(0.25, (y1 - y0) / (x1 - x0)))
    fig = Figure(figsize=(6.0 * cols, (6.0 * aspect + 0.9) * rows))
    FigureCanvasAgg(fig)
    names = list(dict.fromkeys(r.policy for r in eps))
    for k, seed in enumerate(seeds):
        ax = fig.add_subplot(rows, cols, k + 1)
        env.reset(seed=seed)
        draw_scene(ax, env.unwrapped.scenario, env.unwrapped.vehicle)
        _draw_paths(ax, [r for r in eps if r.seed == seed], names)
        ax.set_title(f"{family}, seed {seed}", fontsize=9)
    env.close()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


_PATH_COLOURS = ["#c0392b", "#1f5fbf", "#2e8b57", "#8e44ad", "#e0a020", "#17becf", "#7f7f7f"]


def _draw_paths(ax, episodes: Sequence[EpisodeResult], names: list[str]) -> None:
    """Each episode's path of P, coloured by policy, its end marked (o parked, x not)."""
    for r in episodes:
        c = _PATH_COLOURS[names.index(r.policy) % len(_PATH_COLOURS)]
        st = r.states
        ax.plot(st[:, 0], st[:, 1], color=c, lw=1.3, label=f"{r.policy} ({r.outcome})")
        ax.plot(st[-1, 0], st[-1, 1], marker="x" if r.outcome != "success" else "o", color=c)
    ax.legend(loc="best", fontsize=7)


def plot_case_trajectories(path: Path, case_set, results, policies: Sequence[Policy]) -> None:
    """Each policy's path of P on the cases of ``case_set`` (an evaluation ``CaseSet``), one
    panel per case (as :func:`plot_trajectories` for a family)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from tunnelpark_gym.rendering import draw_scene

    from .evaluation import make_env

    eps = [r for r in results if r.family == case_set.label and r.states is not None]
    case_of = dict(zip(case_set.names(), case_set.cases, strict=True))
    shown = [n for n in dict.fromkeys(r.scenario for r in eps) if n in case_of]
    if not shown:
        return
    cols = min(len(shown), 2)
    nrows = math.ceil(len(shown) / cols)
    env = make_env(policies[0], None)
    fig = Figure(figsize=(6.0 * cols, 6.9 * nrows))
    FigureCanvasAgg(fig)
    names = list(dict.fromkeys(r.policy for r in eps))
    for k, name in enumerate(shown):
        ax = fig.add_subplot(nrows, cols, k + 1)
        env.reset(seed=0, options={"scenario": case_of[name]})
        draw_scene(ax, env.unwrapped.scenario, env.unwrapped.vehicle)
        _draw_paths(ax, [r for r in eps if r.scenario == name], names)
        ax.set_title(f"{case_set.label}: {name}", fontsize=9)
    env.close()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def record_videos(
    out: Path,
    policies: Sequence[Policy],
    families: Sequence[str],
    seeds: Sequence[int],
    difficulty: float,
    backend: str = "auto",
) -> list[Path]:
    """A few episodes per policy and family as MP4 (RecordVideo; needs moviepy) or PNG strips.

    ``backend``: "mp4", "png" or "auto" (mp4 when moviepy is installed)."""
    if backend not in ("auto", "mp4", "png"):
        raise ValueError(f"video backend must be auto, mp4 or png, got {backend!r}")
    from .evaluation import make_env

    written = []
    use_mp4 = backend == "mp4" or (
        backend == "auto" and importlib.util.find_spec("moviepy") is not None
    )
    for pol in policies:
        for fam in families:
            folder = out / "videos" / _safe(pol.name) / fam
            folder.mkdir(parents=True, exist_ok=True)
            for seed in seeds:
                env = make_env(pol, fam, difficulty, render_mode="rgb_array")
                frames: list[np.ndarray] = []
                hook = None
                if use_mp4:
                    from gymnasium.wrappers import RecordVideo

                    with warnings.catch_warnings():  # the folder holds the other seeds' videos
                        warnings.filterwarnings("ignore", message=".*Overwriting existing videos")
                        env = RecordVideo(
                            env,
                            str(folder),
                            episode_trigger=lambda _: True,
                            name_prefix=f"seed{seed}",
                            disable_logger=True,
                        )
                else:

                    def hook(e, frames=frames):
                        frames.append(e.render())

                res = run_episode(env, pol, seed, family=fam, frame_hook=hook)
                env.close()
                if use_mp4:
                    written.extend(sorted(folder.glob(f"seed{seed}*.mp4")))
                else:
                    p = folder / f"seed{seed}_{res.outcome}.png"
                    _save_strip(p, frames, f"{pol.name} / {fam} / seed {seed}: {res.outcome}")
                    written.append(p)
    return written


def _save_strip(path: Path, frames: Sequence[np.ndarray], title: str, n: int = 8) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not frames:
        return
    idx = np.unique(np.linspace(0, len(frames) - 1, min(n, len(frames))).astype(int))
    fig = Figure(figsize=(2.2 * len(idx), 2.6))
    FigureCanvasAgg(fig)
    for k, i in enumerate(idx):
        ax = fig.add_subplot(1, len(idx), k + 1)
        ax.imshow(frames[i])
        ax.set_axis_off()
        ax.set_title(f"step {i}", fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.savefig(path, dpi=100)


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
