"""The comparison report's tables and charts: success per policy and family, the
generalisation table (policy x family and difficulty, with case-set columns and 95 % Wilson
intervals), the success chart and the RL success-vs-steps curve
(``python -m experiments.report`` puts them together).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "Column",
    "column_header",
    "success_table",
    "generalisation_table",
    "wilson_interval",
    "plot_success",
    "plot_rl_curve",
    "plot_success_curve",
    "read_curve",
    "read_curve_rows",
]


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


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a success rate of ``successes`` out of ``n`` (95 % with
    ``z = 1.96``), as fractions in [0, 1]; (0, 0) for ``n = 0``."""
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, n], got {successes} of {n}")
    return _wilson(successes / n, n, z) if n > 0 else (0.0, 0.0)


#: a column of the generalisation table: (family or case-set label, difficulty or None)
Column = tuple[str, float | None]


def column_header(col: Column) -> str:
    fam, d = col
    return f"{fam} (cases)" if d is None else f"{fam} d={d:g}"


def generalisation_table(
    rows: Sequence[dict[str, Any]], labels: Sequence[str], columns: Sequence[Column]
) -> str:
    """Markdown: per policy (rows, in ``labels`` order: the planner first) and column (a
    family at a difficulty, or a case set: ``difficulty`` None) the success rate in % with
    its 95 % Wilson interval, then the collision / time-out rates in %."""
    by = {(r["policy"], r["family"], r.get("difficulty")): r for r in rows}
    head = "| policy | " + " | ".join(column_header(c) for c in columns) + " |"
    rule = "|---|" + "|".join("---:" for _ in columns) + "|"
    lines = [head, rule]
    for lab in labels:
        cells = []
        for fam, d in columns:
            r = by.get((lab, fam, d))
            if r is None:
                cells.append("-")
                continue
            n = int(r["episodes"])
            lo, hi = wilson_interval(round(r["success_rate"] * n), n)
            cells.append(
                f"**{100 * r['success_rate']:.1f}** [{100 * lo:.1f}, {100 * hi:.1f}] "
                f"({100 * r['collision_rate']:.0f} / {100 * r['timeout_rate']:.0f})"
            )
        lines.append(f"| {lab} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_success(
    path: Path, rows: Sequence[dict[str, Any]], labels, families, n: int, title: str | None = None
) -> None:
    """Grouped bars: success rate per family, one bar per policy, with 95 % Wilson intervals
    (``title``: default, "Success on ``n`` held-out seeded episodes per family")."""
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
    if title is None:
        title = f"Success on {n} held-out seeded episodes per family"
    ax.set_title(f"{title} (95 % Wilson intervals)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def read_curve_rows(path: Path) -> list[dict[str, float]]:
    """The rows of a ``train_rl`` ``eval.csv`` as floats (an empty cell is NaN); it must
    hold ``timesteps`` and ``success_rate``. Errors name the file."""
    try:
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            fields = reader.fieldnames or []
            missing = [c for c in ("timesteps", "success_rate") if c not in fields]
            if missing:
                raise ValueError(f"{path}: no column {missing[0]!r} (columns: {fields})")
            rows = [{k: float(v) if v not in ("", None) else math.nan for k, v in r.items()}
                    for r in reader]  # fmt: skip
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path} cannot be read: {exc}") from None
    except (TypeError, ValueError) as exc:
        if str(exc).startswith(str(path)):
            raise
        raise ValueError(f"{path}: a value is not a number ({exc})") from None
    if not rows:
        raise ValueError(f"{path} holds no evaluation rows")
    if any(math.isnan(r["timesteps"]) or math.isnan(r["success_rate"]) for r in rows):
        raise ValueError(f"{path}: a timesteps or success_rate cell is empty")
    return rows


def read_curve(path: Path) -> list[tuple[float, float]]:
    """(timesteps, success_rate) rows of a ``train_rl`` ``eval.csv``; errors name the file."""
    return [(r["timesteps"], r["success_rate"]) for r in read_curve_rows(path)]


def plot_success_curve(rows: Sequence[dict[str, float]], path: Path, title: str) -> None:
    """The success-vs-steps curve of evaluation rows (``train_rl``'s ``eval.csv``): the
    mean success, one thin line per family where there are several, and the mean return on
    a second axis where the rows have it."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 3.8), layout="constrained")
    ax = fig.subplots()
    x = [r["timesteps"] for r in rows]
    ax.plot(x, [100 * r["success_rate"] for r in rows], "o-", label="success rate")
    fams = [k[len("success_"):] for k in rows[0] if k.startswith("success_")
            and k not in ("success_rate", "success_train_difficulty")]  # fmt: skip
    if len(fams) > 1:  # one thin line per family beside the mean
        for j, f in enumerate(fams):
            ax.plot(x, [100 * r.get(f"success_{f}", math.nan) for r in rows], ":",
                    color=f"C{j + 2}", lw=1.2, label=f)  # fmt: skip
    ax.set_xlabel("environment steps")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    lines = ax.get_lines()
    if all("mean_reward" in r for r in rows):
        ax2 = ax.twinx()
        ax2.plot(x, [r["mean_reward"] for r in rows], "s--", color="C1", alpha=0.6,
                 label="return")  # fmt: skip
        ax2.set_ylabel("mean episode return")
        lines = lines + ax2.get_lines()
    ax.legend(lines, [ln.get_label() for ln in lines], fontsize=8, loc="upper left")
    ax.set_title(title)
    fig.savefig(path, dpi=110)


def plot_rl_curve(csv_path: Path, path: Path, title: str) -> None:
    """:func:`plot_success_curve` of a ``train_rl`` ``eval.csv``."""
    plot_success_curve(read_curve_rows(csv_path), path, title)


def _wilson(p: float, n: int, z: float = 1.96) -> tuple[float, float]:
    if n <= 0 or not math.isfinite(p):
        return 0.0, 0.0
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)
