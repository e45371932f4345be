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
    "read_curve",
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


def read_curve(path: Path) -> list[tuple[float, float]]:
    """(timesteps, success_rate) rows of a ``train_rl`` ``eval.csv``; errors name the file."""
    try:
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            fields = reader.fieldnames or []
            missing = [c for c in ("timesteps", "success_rate") if c not in fields]
            if missing:
                raise ValueError(f"{path}: no column {missing[0]!r} (columns: {fields})")
            pts = [(float(r["timesteps"]), float(r["success_rate"])) for r in reader]
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path} cannot be read: {exc}") from None
    except (TypeError, ValueError) as exc:
        if str(exc).startswith(str(path)):
            raise
        raise ValueError(f"{path}: a value is not a number ({exc})") from None
    if not pts:
        raise ValueError(f"{path} holds no evaluation rows")
    return pts


def plot_rl_curve(csv_path: Path, path: Path, title: str) -> None:
    """Success rate (%) against environment steps from a ``train_rl`` ``eval.csv``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    pts = read_curve(csv_path)
    fig = Figure(figsize=(6.5, 3.8))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    ax.plot([x for x, _ in pts], [100 * y for _, y in pts], "o-")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _wilson(p: float, n: int, z: float = 1.96) -> tuple[float, float]:
    if n <= 0 or not math.isfinite(p):
        return 0.0, 0.0
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)
