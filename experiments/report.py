"""The comparison report: planner, BC, DAgger, RL baselines and random on held-out scenarios.

    python -m experiments.report --out DIR --episodes N --seed S
        [--families perpendicular parallel angled cluttered] [--bc bc] [--dagger dagger]
        [--ppo RUN] [--ppo-bc RUN] [--sac-her RUN] [--no-random] [--difficulty 0.5]
        [--workers K] [--overwrite] [--no-progress]

Every policy meets the same scenarios: episode i of every family resets the env with seed
S + i (:mod:`tunnelpark_gym.learning.evaluation` runs and summarises the episodes: there is no
second evaluation loop here). Held out: the seeds must lie below
``tunnelpark_gym.learning.data.DATA_SEED_BASE`` (10**6), where no dataset of ``train_dagger`` or the
documented ``generate_demos`` commands draws its scenarios, and the data seeds recorded in each
learned policy's JSON are checked against them (an overlap stops the report).

``--bc`` / ``--dagger``: a model path or a shipped name (default: the shipped ``bc`` and
``dagger``). ``--ppo``, ``--ppo-bc`` (PPO fine-tuned from BC) and ``--sac-her``: a
``train_rl`` output folder (its ``model.zip`` and ``run.json``, whose step budget labels the
row) or a model file; rows without a model are left out and said so.

Writes to DIR: ``report.md`` (the success table: policies x families, with the planner's rate
on the same episodes; then the full evaluation table), ``success.png`` (the chart),
``results.csv`` / ``episodes.csv`` / ``rates.png`` / ``trajectories_<family>.png``
(``experiments.evaluate``'s outputs) and ``report.json`` (the command, seeds, budgets, rows).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tunnelpark_gym.learning.data import DATA_SEED_BASE
from tunnelpark_gym.learning.evaluation import (
    EVAL_FAMILIES,
    evaluate,
    markdown_table,
    summary_rows,
    write_outputs,
)
from tunnelpark_gym.learning.policy import load_policy

__all__ = ["RowSpec", "resolve_rows", "check_held_out", "success_table", "plot_success", "main"]

DEFAULT_FAMILIES = ("perpendicular", "parallel", "angled", "cluttered")


class RowSpec:
    """One row of the report: a label, the :func:`~tunnelpark_gym.learning.policy.load_policy` spec (name or path) and
    what is known of how it was made (its JSON, the RL step budget)."""

    def __init__(self, label: str, spec: str, meta: dict[str, Any] | None = None):
        self.label = label
        self.spec = spec
        self.meta = dict(meta or {})

    @property
    def budget(self) -> int | None:
        steps = self.meta.get("timesteps")
        return int(steps) if steps is not None else None

    def data_seeds(self) -> set[int]:
        """Env seeds of the data that trained this policy, as far as its JSON records them."""
        seeds = set(int(s) for s in self.meta.get("data_seeds", []) if int(s) >= 0)
        lo_hi = self.meta.get("data_seed_range")
        if lo_hi and min(lo_hi) >= 0:
            seeds.add(int(lo_hi[0]))
            seeds.add(int(lo_hi[1]))
        return seeds

    def data_seed_min(self) -> int | None:
        s = self.data_seeds()
        return min(s) if s else None


def _model_meta(path: Path) -> dict[str, Any]:
    side = path.with_suffix(".json")
    if side.is_file():
        try:
            return json.loads(side.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{str(side)!r} is not valid JSON: {exc}") from None
    return {}


def _learned(label: str, spec: str) -> RowSpec:
    """A BC / DAgger row: a shipped name or a model path."""
    from tunnelpark_gym.policies import SHIPPED, shipped_path

    if spec in SHIPPED:
        path = shipped_path(spec)
    else:
        path = Path(spec)
        if not path.is_file():
            raise ValueError(f"--{label}: no such model file {spec!r}")
    return RowSpec(label, str(path) if spec not in SHIPPED else spec, _model_meta(path))


def _rl(label: str, spec: str) -> RowSpec:
    """An RL row from a ``train_rl`` folder (``model.zip`` + ``run.json``) or a model file."""
    p = Path(spec)
    if p.is_dir():
        model, run = p / "model.zip", p / "run.json"
        if not model.is_file():
            raise ValueError(f"--{label}: {spec!r} has no model.zip (a train_rl output folder?)")
        meta = json.loads(run.read_text()) if run.is_file() else {}
    elif p.is_file():
        model, meta = p, _model_meta(p)
        run = p.parent / "run.json"
        if not meta and run.is_file():
            meta = json.loads(run.read_text())
    else:
        raise ValueError(f"--{label}: no such train_rl folder or model {spec!r}")
    budget = meta.get("timesteps")
    name = {"ppo": "PPO", "ppo-bc": "PPO from BC", "sac-her": "SAC+HER"}[label]
    if budget is not None:
        name += f" ({_steps(int(budget))} steps)"
    return RowSpec(name, str(model), meta)


def _steps(n: int) -> str:
    return f"{n / 1e6:g}M" if n >= 1_000_000 else (f"{n / 1e3:g}k" if n >= 1000 else str(n))


def resolve_rows(args: argparse.Namespace) -> tuple[list[RowSpec], list[str]]:
    """The rows to evaluate (planner first) and notes on the rows left out."""
    rows = [RowSpec("planner", "planner")]
    notes = []
    for label in ("bc", "dagger"):
        spec = getattr(args, label)
        if spec:
            try:
                rows.append(_learned(label, spec))
            except FileNotFoundError as exc:
                notes.append(f"{label}: left out ({exc})")
    for label, attr in (("ppo", "ppo"), ("ppo-bc", "ppo_bc"), ("sac-her", "sac_her")):
        spec = getattr(args, attr)
        if spec:
            rows.append(_rl(label, spec))
        else:
            notes.append(f"{label}: no model given (--{label} RUN), row left out")
    if not args.no_random:
        rows.append(RowSpec("random", "random"))
    return rows, notes


def check_held_out(rows: Sequence[RowSpec], seeds: Sequence[int]) -> None:
    """Raise if an evaluation seed is a data seed of a learned policy (or >= the data base)."""
    if max(seeds) >= DATA_SEED_BASE:
        raise ValueError(
            f"evaluation seeds reach {max(seeds)}; held-out seeds must stay below "
            f"{DATA_SEED_BASE} (data seeds start there)"
        )
    test = set(int(s) for s in seeds)
    for r in rows:
        clash = test & r.data_seeds()
        if clash:
            raise ValueError(
                f"{r.label}: evaluation seeds {sorted(clash)[:5]} were used for its training data"
            )
        lo = r.data_seed_min()
        if lo is not None and lo <= max(seeds) and r.meta.get("data_seed_range"):
            hi = max(r.meta["data_seed_range"])
            if any(lo <= s <= hi for s in seeds):
                raise ValueError(
                    f"{r.label}: evaluation seeds overlap its data seed range [{lo}, {hi}]"
                )


def success_table(rows: Sequence[dict[str, Any]], labels: Sequence[str], families) -> str:
    """Markdown: success rate (%) per policy (rows) and family (columns), with collision and
    time-out rates in brackets; the planner's row is the reference on the same episodes."""
    by = {(r["policy"], r["family"]): r for r in rows}
    head = "| policy | " + " | ".join(families) + " |"
    rule = "|---|" + "|".join("---:" for _ in families) + "|"
    lines = [head, rule]
    for lab in labels:
        cells = []
        for f in families:
            r = by.get((lab, f))
            if r is None:
                cells.append("-")
                continue
            cells.append(
                f"**{100 * r['success_rate']:.1f}** "
                f"({100 * r['collision_rate']:.0f} / {100 * r['timeout_rate']:.0f})"
            )
        lines.append(f"| {lab} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_success(path: Path, rows: Sequence[dict[str, Any]], labels, families, n: int) -> None:
    """Grouped bars: success rate per family, one bar per policy, with 95 % Wilson intervals."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    by = {(r["policy"], r["family"]): r for r in rows}
    fig = Figure(figsize=(max(7.0, 1.9 * len(families) + 2.5), 4.4))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    width = 0.82 / max(1, len(labels))
    for pi, lab in enumerate(labels):
        xs, ys, lo, hi = [], [], [], []
        for fi, f in enumerate(families):
            r = by.get((lab, f))
            if r is None:
                continue
            p = r["success_rate"]
            a, b = _wilson(p, r["episodes"])
            xs.append(fi + (pi - (len(labels) - 1) / 2) * width)
            ys.append(100 * p)
            lo.append(100 * max(0.0, p - a))  # the bounds hold p up to rounding
            hi.append(100 * max(0.0, b - p))
        ax.bar(xs, ys, width * 0.92, yerr=[lo, hi], capsize=2, label=lab, color=f"C{pi % 10}")
    ax.set_xticks(range(len(families)), families)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="upper right", bbox_to_anchor=(1.0, -0.08))
    ax.set_title(f"Success on {n} held-out seeded episodes per family (95 % Wilson intervals)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def _wilson(p: float, n: int, z: float = 1.96) -> tuple[float, float]:
    if n <= 0 or not math.isfinite(p):
        return 0.0, 0.0
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def _finite(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


def write_figures(row: RowSpec, summary, args: argparse.Namespace, command: str) -> Path:
    """Add ``figures`` (per family: seed, episodes, success / collision / time-out rates and
    the planner's success on the same episodes) and ``figures_command`` to the row's model
    JSON; returns its path."""
    from tunnelpark_gym.policies import SHIPPED, shipped_path

    model = shipped_path(row.spec) if row.spec in SHIPPED else Path(row.spec)
    side = model.with_suffix(".json")
    meta = _model_meta(model)
    by = {(s["policy"], s["family"]): s for s in summary}
    figures = dict(meta.get("figures", {}))
    for f in args.families:
        s = by[(row.label, f)]
        planner = by.get(("planner", f))
        figures[f] = {
            "seed": args.seed,
            "episodes": args.episodes,
            "difficulty": args.difficulty,
            "success_rate": s["success_rate"],
            "collision_rate": s["collision_rate"],
            "timeout_rate": s["timeout_rate"],
            "mean_time_to_park": _finite(s["mean_time_to_park"]),
            "planner_success_rate": None if planner is None else planner["success_rate"],
        }
    meta["figures"] = figures
    meta["figures_command"] = command
    side.write_text(json.dumps(meta, indent=2) + "\n")
    return side


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m experiments.report",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--out", required=True, type=Path, help="output folder (must not exist)")
    p.add_argument("--episodes", type=int, required=True, help="episodes per family")
    p.add_argument("--seed", type=int, default=0, help="episode i uses seed SEED + i")
    p.add_argument("--families", nargs="+", default=list(DEFAULT_FAMILIES))
    p.add_argument("--difficulty", type=float, default=0.5)
    p.add_argument("--bc", default="bc", help="BC model path or shipped name ('' leaves it out)")
    p.add_argument("--dagger", default="dagger", help="DAgger model path or shipped name")
    p.add_argument("--ppo", default=None, help="train_rl output folder (or model) of PPO")
    p.add_argument("--ppo-bc", default=None, help="train_rl folder of PPO fine-tuned from BC")
    p.add_argument("--sac-her", default=None, help="train_rl output folder (or model) of SAC+HER")
    p.add_argument("--no-random", action="store_true", help="leave the random policy out")
    p.add_argument(
        "--write-figures", action="store_true",
        help="record the BC / DAgger rows' measured success (and the planner's on the same "
        "episodes) in their model JSON files, with this command",
    )  # fmt: skip
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import shutil

    command = "python -m experiments.report " + shlex.join(
        list(sys.argv[1:] if argv is None else argv)
    )
    try:
        if args.episodes < 1 or args.workers < 1:
            raise ValueError(
                f"--episodes and --workers must be >= 1, got {args.episodes}, {args.workers}"
            )
        if not 0.0 <= args.difficulty <= 1.0:
            raise ValueError(f"--difficulty must be in [0, 1], got {args.difficulty}")
        for f in args.families:
            if f not in EVAL_FAMILIES:
                raise ValueError(f"unknown scenario family {f!r}; choose from {EVAL_FAMILIES}")
        if args.out.exists() and not args.overwrite:
            raise ValueError(f"output folder {str(args.out)!r} exists; pass --overwrite")
        seeds = list(range(args.seed, args.seed + args.episodes))
        rows, notes = resolve_rows(args)
        check_held_out(rows, seeds)
        policies = []
        for r in rows:
            pol = load_policy(r.spec)
            pol.name = r.label
            policies.append(pol)
    except ValueError as exc:
        raise SystemExit(f"report: {exc}") from None
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    t0 = time.perf_counter()
    results = evaluate(
        policies, args.families, seeds, args.difficulty, args.workers,
        progress=not args.no_progress,
    )  # fmt: skip
    seconds = time.perf_counter() - t0
    summary = summary_rows(results)
    labels = [r.label for r in rows]

    table = success_table(summary, labels, args.families)
    text = [
        f"# TunnelPark: planner vs learned policies ({args.episodes} held-out episodes per family)",
        "",
        f"Seeds {seeds[0]}..{seeds[-1]} (episode i: seed {args.seed} + i; no training data "
        f"below {DATA_SEED_BASE}), difficulty {args.difficulty}. Success rate in % (collision "
        "/ time-out rates in brackets); the planner row is the expert on the same episodes.",
        "",
        table,
        "",
    ]
    for r in rows:
        if r.meta.get("command"):
            text.append(f"- {r.label}: `{r.meta['command']}`")
    text += [f"- {n}" for n in notes]
    text += ["", "## Full evaluation table", "", markdown_table(summary), ""]
    text.append(f"Evaluated in {seconds:.0f} s with {args.workers} workers. Command: `{command}`")
    (args.out / "report.md").write_text("\n".join(text) + "\n")
    write_outputs(args.out, summary, results, policies, args.difficulty)
    plot_success(args.out / "success.png", summary, labels, args.families, args.episodes)
    (args.out / "report.json").write_text(
        json.dumps(
            {
                "command": command,
                "seeds": [seeds[0], seeds[-1]],
                "difficulty": args.difficulty,
                "rows": [
                    {
                        "label": r.label,
                        "spec": r.spec,
                        "budget": r.budget,
                        "made_by": r.meta.get("command"),
                    }
                    for r in rows
                ],  # fmt: skip
                "notes": notes,
                "summary": [
                    {
                        k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                        for k, v in s.items()
                    }
                    for s in summary
                ],  # fmt: skip
                "seconds": seconds,
            },
            indent=2,
        )
        + "\n"
    )
    if args.write_figures:
        for r in rows:
            if r.label in ("bc", "dagger"):
                write_figures(r, summary, args, command)
    print(table)
    for n in notes:
        print(f"note: {n}", file=sys.stderr)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
