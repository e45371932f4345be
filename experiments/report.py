"""The comparison report: planner, BC, DAgger, RL policies and random on held-out scenarios,
at several difficulties and on out-of-distribution case sets (the generalisation table).

    python -m experiments.report --out DIR --episodes N --seed S
        [--families perpendicular parallel angled cluttered] [--difficulties 0.5 0.9]
        [--cases-sets tpcap liom DIR ...] [--bc bc] [--dagger dagger] [--rl RUN|MODEL|NAME]
        [--rl-ft RUN|MODEL|NAME] [--generalist RUN|MODEL|NAME] [--generalist-shield MODEL|NAME]
        [--ppo RUN] [--ppo-bc RUN]
        [--sac-her RUN] [--shield ROW ...] [--rl-curve RUN_DIR] [--no-random]
        [--max-episode-steps N]
        [--workers K] [--overwrite] [--no-progress]

Every policy meets the same scenarios: episode i of every family resets the env with seed
S + i (:mod:`tunnelpark_gym.learning.evaluation` runs and summarises the episodes: there is no
second evaluation loop here). Held out: the seeds must lie below
``tunnelpark_gym.learning.data.DATA_SEED_BASE`` (10**6), where no dataset of ``train_dagger`` or the
documented ``generate_demos`` commands draws its scenarios, and the data seeds recorded in each
learned policy's JSON are checked against them (an overlap stops the report).

Every family is evaluated at every ``--difficulties`` value (default 0.5; ``--difficulty D``
is the one-value form). ``--cases-sets``: out-of-distribution columns, each a shipped set by
name (``tpcap``: the 20 TPCAP cases, ``liom``: the 115 LIOM cases, ``lot``; found by
:func:`planners.cases.benchmark_dir`) or a folder of TPCAP-format case files; every policy
drives each case once, from the case's start (not the env families ``tpcap`` / ``liom``,
which draw a case per seed), case k with seed S + k.

``--bc`` / ``--dagger``: a model path or a shipped name (default: the shipped ``bc`` and
``dagger``). ``--rl``, ``--rl-ft`` (RL fine-tuned), ``--generalist`` and
``--generalist-shield`` (a checkpoint with the shield inside): a ``train_rl`` output
folder, a model file or a shipped name; a shipped name this installation does not have leaves
the row out, said so (a path that does not exist is an error). ``--ppo``, ``--ppo-bc`` (PPO
fine-tuned from BC) and ``--sac-her``: a ``train_rl`` output folder (its ``model.zip`` and
``run.json``, whose step budget labels the row) or a model file; rows without a model are
left out and said so. ``--shield generalist ...``: those rows again, behind the lidar braking
shield (``NAME+shield``, :mod:`tunnelpark_gym.learning.shield`). ``--rl-curve RUN_DIR``: the
success-vs-steps curve of a ``train_rl`` run (drawn from ``RUN_DIR/eval.csv``, columns ``timesteps`` and ``success_rate``; else its
``success_vs_steps.png``) goes into the report as ``success_vs_steps.png``.

Writes to DIR: ``report.md`` (the generalisation table: policies x (family, difficulty) and
the case sets, success % with its 95 % Wilson interval and the collision / time-out %, the
planner first; then the full evaluation tables), ``success.png`` (the chart),
``results.csv`` / ``episodes.csv`` / ``rates.png`` / ``trajectories_<family>.png``
(``experiments.evaluate``'s outputs; with several difficulties the CSVs get a ``difficulty``
column and the pictures ``trajectories_<family>_d<D>.png``), ``success_vs_steps.png`` (with
``--rl-curve``) and ``report.json`` (the command, seeds, difficulties, case sets, budgets,
rows). Bad input stops the report with one line naming it, before any episode runs.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tunnelpark_gym.learning.data import DATA_SEED_BASE
from tunnelpark_gym.learning.evaluation import (
    EVAL_FAMILIES,
    SUMMARY_FIELDS,
    CaseSet,
    case_sets,
    evaluate,
    markdown_table,
    summary_rows,
    write_csv,
    write_outputs,
    write_trajectories,
)
from tunnelpark_gym.learning.policy import load_policy
from tunnelpark_gym.learning.tables import (
    Column,
    column_header,
    generalisation_table,
    plot_rl_curve,
    plot_success,
    read_curve,
    success_table,
    wilson_interval,
)

__all__ = [
    "RowSpec",
    "resolve_rows",
    "check_held_out",
    "success_table",
    "generalisation_table",
    "wilson_interval",
    "plot_success",
    "plot_rl_curve",
    "main",
]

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
    name = _RL_NAMES[label]
    if budget is not None:
        name += f" ({_steps(int(budget))} steps)"
    return RowSpec(name, str(model), meta)


_RL_NAMES = {
    "ppo": "PPO",
    "ppo-bc": "PPO from BC",
    "sac-her": "SAC+HER",
    "rl": "RL",
    "rl-ft": "RL fine-tuned",
    "generalist": "generalist",
    "generalist-shield": "generalist_shield",
}


class _LeftOut(Exception):
    """A row whose model this installation does not have (the message says why)."""


def _is_name(spec: str) -> bool:
    """A bare word (a shipped name), not a path."""
    return "/" not in spec and "\\" not in spec and "." not in spec


def _rl_or_shipped(label: str, spec: str) -> RowSpec:
    """An ``--rl`` / ``--rl-ft`` / ``--generalist`` row: a ``train_rl`` folder, a model file or
    a shipped name (:mod:`tunnelpark_gym.policies`); raises :class:`_LeftOut` for a shipped
    name that is not there and ``ValueError`` for a path that does not exist."""
    p = Path(spec)
    if p.exists() or not _is_name(spec):
        return _rl(label, spec)
    from tunnelpark_gym.policies import SHIPPED, shipped_path

    if spec not in SHIPPED:
        raise _LeftOut(
            f"no shipped policy {spec!r} in this installation (shipped: {list(SHIPPED)})"
        )
    try:
        path = shipped_path(spec)
    except FileNotFoundError as exc:
        raise _LeftOut(str(exc)) from None
    return _rl(label, str(path))


def _steps(n: int) -> str:
    return f"{n / 1e6:g}M" if n >= 1_000_000 else (f"{n / 1e3:g}k" if n >= 1000 else str(n))


def resolve_rows(args: argparse.Namespace) -> tuple[list[RowSpec], list[str]]:
    """The rows to evaluate (planner first) and notes on the rows left out."""
    rows = [RowSpec("planner", "planner")]
    notes = []
    made: dict[str, RowSpec] = {}  # the rows of bc, dagger, rl, rl-ft, generalist
    for label in ("bc", "dagger"):
        spec = getattr(args, label)
        if spec:
            try:
                rows.append(made.setdefault(label, _learned(label, spec)))
            except FileNotFoundError as exc:
                notes.append(f"{label}: left out ({exc})")
    for label, attr in (("rl", "rl"), ("rl-ft", "rl_ft"), ("generalist", "generalist"),
                        ("generalist-shield", "generalist_shield")):  # fmt: skip
        spec = getattr(args, attr, None)
        if spec:
            try:
                rows.append(made.setdefault(label, _rl_or_shipped(label, spec)))
            except _LeftOut as exc:
                notes.append(f"{label}: left out ({exc})")
        else:
            notes.append(f"{label}: no model given (--{label} RUN|MODEL|NAME), row left out")
    for label, attr in (("ppo", "ppo"), ("ppo-bc", "ppo_bc"), ("sac-her", "sac_her")):
        spec = getattr(args, attr)
        if spec:
            rows.append(_rl(label, spec))
        else:
            notes.append(f"{label}: no model given (--{label} RUN), row left out")
    for label in args.shield:  # the same policies again, behind the lidar braking shield
        if label in made:
            base = made[label]
            rows.append(RowSpec(f"{base.label}+shield", f"{base.spec}+shield", base.meta))
        else:
            notes.append(f"{label}+shield: left out (no {label} row)")
    if not args.no_random:
        rows.append(RowSpec("random", "random"))
    seen: dict[str, int] = {}
    for r in rows:  # labels name the rows of every table: one each
        seen[r.label] = seen.get(r.label, 0) + 1
        if seen[r.label] > 1:
            r.label += f" #{seen[r.label]}"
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


def _curve_source(run: Path) -> Path:
    """What ``--rl-curve RUN_DIR`` draws from (``eval.csv``, checked now) or copies; also an
    ``eval.csv``-format file, or a shipped policy's name (its ``NAME_eval.csv``)."""
    from tunnelpark_gym.policies import SHIPPED, shipped_path

    if not run.exists() and str(run) in SHIPPED:
        try:
            run = shipped_path(str(run)).with_name(f"{run}_eval.csv")
        except FileNotFoundError as exc:
            raise ValueError(f"--rl-curve: {exc}") from None
    if run.is_file() and run.suffix == ".csv":
        read_curve(run)
        return run
    if not run.is_dir():
        raise ValueError(f"--rl-curve: no such train_rl folder {str(run)!r}")
    if (run / "eval.csv").is_file():
        read_curve(run / "eval.csv")
        return run / "eval.csv"
    if (run / "success_vs_steps.png").is_file():
        return run / "success_vs_steps.png"
    raise ValueError(f"--rl-curve: {str(run)!r} has neither eval.csv nor success_vs_steps.png")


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
    by = {(s["policy"], s["family"]): s for s in summary if s.get("difficulty") is not None}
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
    p.add_argument("--episodes", type=int, required=True, help="episodes per family and difficulty")
    p.add_argument("--seed", type=int, default=0, help="episode i uses seed SEED + i")
    p.add_argument("--families", nargs="+", default=list(DEFAULT_FAMILIES))
    p.add_argument(
        "--difficulties", nargs="+", type=float, default=None, metavar="D",
        help="scenario difficulties in [0, 1], each a column per family (None: 0.5)",
    )  # fmt: skip
    p.add_argument(
        "--difficulty", type=float, default=None, help="one difficulty (as --difficulties D)"
    )
    p.add_argument(
        "--cases-sets", nargs="+", default=[], metavar="SET",
        help="out-of-distribution columns: shipped case sets (tpcap, liom, lot) or folders of "
        "TPCAP-format case files; each case once, from its start",
    )  # fmt: skip
    p.add_argument("--bc", default="bc", help="BC model path or shipped name ('' leaves it out)")
    p.add_argument("--dagger", default="dagger", help="DAgger model path or shipped name")
    p.add_argument(
        "--rl", default=None, help="RL policy: train_rl folder, model file or shipped name"
    )
    p.add_argument(
        "--rl-ft", default=None, help="fine-tuned RL policy: train_rl folder, model or shipped name"
    )
    p.add_argument(
        "--generalist",
        default=None,
        help="generalist policy: train_rl folder, model or shipped name",
    )
    p.add_argument(
        "--generalist-shield",
        default=None,
        help="a shielded checkpoint (tunnelpark_gym.learning.shielded_policy): model file or "
        "shipped name (generalist_shield)",
    )
    p.add_argument(
        "--shield", nargs="+", default=[], metavar="ROW",
        choices=["bc", "dagger", "rl", "rl-ft", "generalist"],
        help="add these rows again behind the lidar braking shield (NAME+shield, "
        "tunnelpark_gym.learning.shield)",
    )  # fmt: skip
    p.add_argument("--ppo", default=None, help="train_rl output folder (or model) of PPO")
    p.add_argument("--ppo-bc", default=None, help="train_rl folder of PPO fine-tuned from BC")
    p.add_argument("--sac-her", default=None, help="train_rl output folder (or model) of SAC+HER")
    p.add_argument(
        "--rl-curve", type=Path, default=None, metavar="RUN_DIR",
        help="train_rl run (its eval.csv), an eval.csv file, or a shipped name (rl, rl_ft): the "
        "success-vs-steps curve that goes into the report",
    )  # fmt: skip
    p.add_argument("--no-random", action="store_true", help="leave the random policy out")
    p.add_argument(
        "--max-episode-steps", type=int, default=None, metavar="N",
        help="step limit of every episode (None: the registration's 600)",
    )  # fmt: skip
    p.add_argument(
        "--write-figures", action="store_true",
        help="record the BC / DAgger rows' measured success (and the planner's on the same "
        "episodes) in their model JSON files, with this command (one difficulty)",
    )  # fmt: skip
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    return p


def _difficulties(args: argparse.Namespace) -> list[float]:
    """The difficulties to evaluate (``--difficulties``, ``--difficulty`` or 0.5), checked."""
    if args.difficulties is not None and args.difficulty is not None:
        raise ValueError("give --difficulties or --difficulty, not both")
    if args.difficulties is not None:
        diffs = list(args.difficulties)
    else:
        diffs = [0.5 if args.difficulty is None else args.difficulty]
    for d in diffs:
        if not (math.isfinite(d) and 0.0 <= d <= 1.0):
            raise ValueError(f"difficulties must be in [0, 1], got {d}")
    diffs = list(dict.fromkeys(diffs))
    if args.write_figures and len(diffs) > 1:
        raise ValueError("--write-figures records one difficulty; give one")
    return diffs


def _chart_group(col: Column) -> str:
    """The chart's group of a column with one difficulty: the family's own name (as before)."""
    return col[0] if col[1] is not None else column_header(col)


def _finite_row(s: dict[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in s.items()}


def _write_by_difficulty(out, blocks, policies, sets, rows) -> None:
    """The evaluation's outputs for several difficulties: the CSVs with a ``difficulty``
    column, the tables and rates with the difficulty in the family label, a trajectory
    picture per family and difficulty."""
    from tunnelpark_gym.learning.plots import plot_rates

    fields = list(SUMMARY_FIELDS)
    fields.insert(fields.index("family") + 1, "difficulty")
    write_csv(out / "results.csv", rows, fields)
    ep_rows = []
    for d, res in blocks:
        ep_rows += [dict(r.as_row(), difficulty=d) for r in res]
    ep_fields = list(ep_rows[0]) if ep_rows else ["policy"]
    write_csv(out / "episodes.csv", ep_rows, ep_fields)
    named = [dict(r, family=column_header((r["family"], r["difficulty"]))) for r in rows]
    (out / "results.md").write_text(markdown_table(named) + "\n")
    plot_rates(out / "rates.png", named)
    for d, res in blocks:
        if d is None:
            write_trajectories(out, res, policies, 0.5, sets)
        else:
            write_trajectories(out, res, policies, d, (), suffix=f"_d{d:g}")


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    command = "python -m experiments.report " + shlex.join(
        list(sys.argv[1:] if argv is None else argv)
    )
    try:
        if args.episodes < 1 or args.workers < 1:
            raise ValueError(
                f"--episodes and --workers must be >= 1, got {args.episodes}, {args.workers}"
            )
        diffs = _difficulties(args)
        args.difficulty = diffs[0]  # the recorded figures' difficulty (write_figures)
        if args.max_episode_steps is not None and args.max_episode_steps < 1:
            raise ValueError(f"--max-episode-steps must be >= 1, got {args.max_episode_steps}")
        for f in args.families:
            if f not in EVAL_FAMILIES:
                raise ValueError(f"unknown scenario family {f!r}; choose from {EVAL_FAMILIES}")
        if args.out.exists() and not args.overwrite:
            raise ValueError(f"output folder {str(args.out)!r} exists; pass --overwrite")
        sets: list[CaseSet] = case_sets(args.cases_sets, taken=args.families)
        curve = _curve_source(args.rl_curve) if args.rl_curve is not None else None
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
    run = dict(progress=not args.no_progress, max_episode_steps=args.max_episode_steps)
    blocks: list[tuple[float | None, list]] = [
        (d, evaluate(policies, args.families, seeds, d, args.workers, **run)) for d in diffs
    ]
    if sets:
        blocks.append(
            (None, evaluate(policies, [], [], diffs[0], args.workers, cases=sets,
                            case_seed=args.seed, **run))
        )  # fmt: skip
    seconds = time.perf_counter() - t0
    summary = []
    for d, res in blocks:
        for s in summary_rows(res):
            summary.append(dict(s, difficulty=d))
    labels = [r.label for r in rows]
    columns = [(f, d) for f in args.families for d in diffs] + [(c.label, None) for c in sets]

    table = generalisation_table(summary, labels, columns)
    n_cases = ", ".join(f"{c.label} ({len(c.cases)} cases)" for c in sets)
    text = [
        f"# TunnelPark: planner vs learned policies ({args.episodes} held-out episodes per "
        "family and difficulty)",
        "",
        f"Seeds {seeds[0]}..{seeds[-1]} (episode i: seed {args.seed} + i; no training data "
        f"below {DATA_SEED_BASE}), difficulties {', '.join(f'{d:g}' for d in diffs)}."
        + (
            f" Out-of-distribution columns: {n_cases}, each case once from its start (case k: "
            f"seed {args.seed} + k)."
            if sets
            else ""
        ),
        "Success rate in % with its 95 % Wilson interval [in brackets], then the collision / "
        "time-out rates in %; the planner row is the expert on the same episodes.",
        "",
        "## Generalisation",
        "",
        table,
        "",
    ]
    for r in rows:
        if r.meta.get("command"):
            text.append(f"- {r.label}: `{r.meta['command']}`")
    text += [f"- {n}" for n in notes]
    if curve is not None:
        dest = args.out / "success_vs_steps.png"
        if curve.suffix == ".csv":
            plot_rl_curve(curve, dest, f"success vs steps: {args.rl_curve.name}")
        else:
            shutil.copyfile(curve, dest)
        text += [
            "",
            "## RL: success against training steps",
            "",
            f"![success vs steps ({args.rl_curve})](success_vs_steps.png)",
        ]
    text += ["", "## Full evaluation table", ""]
    for d, _ in blocks:
        part = [s for s in summary if s["difficulty"] == d]
        if len(blocks) > 1:
            text += [f"### {'difficulty ' + format(d, 'g') if d is not None else 'case sets'}", ""]
        text += [markdown_table(part), ""]
    text.append(f"Evaluated in {seconds:.0f} s with {args.workers} workers. Command: `{command}`")
    (args.out / "report.md").write_text("\n".join(text) + "\n")
    if len(diffs) == 1:
        results = [r for _, res in blocks for r in res]
        write_outputs(args.out, summary, results, policies, diffs[0], sets)
    else:
        _write_by_difficulty(args.out, blocks, policies, sets, summary)

    group = _chart_group if len(diffs) == 1 else column_header
    named = [dict(s, family=group((s["family"], s["difficulty"]))) for s in summary]
    heads = [group(c) for c in columns]
    title = f"Success on {args.episodes} held-out seeded episodes per family" + (
        ", each case once" if sets else ""
    )
    plot_success(args.out / "success.png", named, labels, heads, args.episodes, title)
    (args.out / "report.json").write_text(
        json.dumps(
            {
                "command": command,
                "seeds": [seeds[0], seeds[-1]],
                "difficulty": diffs[0],
                "difficulties": diffs,
                "case_sets": [
                    {"label": c.label, "cases": len(c.cases), "first_seed": args.seed} for c in sets
                ],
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
                "summary": [_finite_row(s) for s in summary],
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
