"""Benchmark modes beyond one warm process: rigidly transformed copies of the cases (frame
invariance) and one command-line process per case (cold), with their summaries.

:func:`rigid_transform` moves a scenario to another world frame (rotation, optional mirror,
shift, headings offset by whole turns); :func:`transformed_cases` writes seeded copies of case
files; :func:`run_case_cold` plans a case with ``python -m planners plan --json`` in a fresh
process, as a user would; :func:`invariance_section` and :func:`stage_section` are the
summary's frame-invariance and per-stage tables.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np

from .benchmarking import STAGE_COLUMNS, STAGE_TIMES, BenchSettings, CaseRow, _scalar
from .cases import load_case, write_case
from .datatypes import Configuration, Scenario
from .validation import check_int, check_number, check_type

__all__ = [
    "rigid_transform",
    "random_transform",
    "transformed_cases",
    "run_case_cold",
    "invariance_section",
    "stage_section",
    "compiled_section",
    "TRANSFORM_SEP",
    "COLD_COLUMNS",
]

#: a transformed copy of case ``C`` is named ``C~t<j>`` (j = 1, 2, ...)
TRANSFORM_SEP = "~t"
#: the optimisation stage's phases whose compiled solves a cold row counts
COMPILED_PHASES = ("ocp", "refine")
#: the cold rows' own columns
COLD_COLUMNS = ("t_process",) + tuple(
    f"{what}_{phase}" for phase in COMPILED_PHASES for what in ("compiled", "solves")
)


def rigid_transform(
    scenario: Scenario,
    rotation: float = 0.0,
    mirror: bool = False,
    shift: tuple[float, float] = (0.0, 0.0),
    turns: tuple[int, int] = (0, 0),
    name: str | None = None,
) -> Scenario:
    """The same task in another world frame: mirrored (y -> -y) when asked, rotated by
    ``rotation`` (rad) about the origin, then shifted; the start and goal headings get
    ``turns`` whole turns added (unwrapped). Polygons keep their orientation (a mirror reverses
    their vertex order); the region is inferred anew, as for a case file."""
    check_number("rigid_transform", "rotation", rotation)
    check_type("rigid_transform", "mirror", mirror, bool)
    c, s = math.cos(rotation), math.sin(rotation)
    R = np.array([[c, -s], [s, c]])
    fy = -1.0 if mirror else 1.0
    off = np.array([check_number("rigid_transform", "shift", v) for v in shift])
    base = scenario.to_file_frame() if scenario.origin != (0.0, 0.0) else scenario

    def pts(p):
        return (np.asarray(p, dtype=float) * np.array([1.0, fy])) @ R.T + off

    def conf(q: Configuration, k: int) -> Configuration:
        x, y = pts(np.array([[q.x, q.y]]))[0]
        return Configuration(
            x, y, fy * q.theta + rotation + 2.0 * math.pi * k, q.v, fy * q.phi, q.a, fy * q.omega
        )

    polys = [pts(p)[::-1] if mirror else pts(p) for p in base.obstacles]
    return Scenario.create(
        conf(base.start, int(turns[0])),
        conf(base.goal, int(turns[1])),
        polys,
        name=base.name if name is None else name,
    )


def random_transform(rng: np.random.Generator, j: int = 1, max_shift: float = 1000.0) -> dict:
    """Seeded keyword arguments of :func:`rigid_transform`: any rotation, a shift of up to
    ``max_shift`` m per axis, headings off by -1..1 turns; the even-numbered copies
    (``j`` = 2, 4, ...) are mirrored, so that three copies hold both handednesses."""
    check_int("random_transform", "j", j, lo=1)
    return {
        "rotation": float(rng.uniform(0.0, 2.0 * math.pi)),
        "mirror": j % 2 == 0,
        "shift": tuple(float(v) for v in rng.uniform(-max_shift, max_shift, size=2)),
        "turns": tuple(int(v) for v in rng.integers(-1, 2, size=2)),
    }


def transformed_cases(
    jobs: list[tuple[str, str]], k: int, seed: int, out: Path
) -> list[tuple[str, str, int]]:
    """``(file, folder, j)`` for every case as given (j = 0) and its ``k`` seeded copies
    (j = 1..k, written to ``out/<folder>/<case>~t<j>.csv``); a file that does not load is kept
    once, as given (its row says why)."""
    check_int("transformed_cases", "k", k, lo=0)
    result: list[tuple[str, str, int]] = []
    for file, folder in jobs:
        result.append((file, folder, 0))
        try:
            scen = load_case(file)
        except ValueError:
            continue
        rng = np.random.default_rng([int(seed), _stable_hash(f"{folder}/{Path(file).stem}")])
        d = out / folder
        d.mkdir(parents=True, exist_ok=True)
        for j in range(1, k + 1):
            name = f"{Path(file).stem}{TRANSFORM_SEP}{j}"
            moved = rigid_transform(scen, **random_transform(rng, j), name=name)
            result.append((str(write_case(moved, d / f"{name}.csv", overwrite=True)), folder, j))
    return result


def _stable_hash(text: str) -> int:
    """A hash of ``text`` that is the same in every process (``hash`` is salted)."""
    return zlib.crc32(text.encode("utf-8"))


# ------------------------------------------------------------------------------ cold runs
def run_case_cold(file: str, folder: str, settings: BenchSettings) -> CaseRow:
    """Plan one case in a fresh ``python -m planners plan --json`` process: the row holds the
    process's own stage times and ``t_process``, the wall time of the whole process (start,
    imports, solver set-up and the plan)."""
    name = Path(file).stem
    cmd = [
        sys.executable,
        "-m",
        "planners",
        "plan",
        file,
        "--json",
        "--stage",
        settings.stage,
        "--preset",
        settings.preset,
        "--time-budget",
        repr(float(settings.time_budget)),
        "--clearance",
        repr(float(settings.clearance)),
    ]
    t0 = time.perf_counter()
    try:
        p = subprocess.run(
            cmd, capture_output=True, text=True, timeout=settings.time_budget + 120.0
        )
    except subprocess.TimeoutExpired:
        vals = {"status": "process_timeout", "success": False, "message": "the process hung"}
        return CaseRow(folder, name, file, vals)
    wall = time.perf_counter() - t0
    if p.returncode != 0 or not p.stdout.strip():
        last = (p.stderr.strip().splitlines() or ["no output"])[-1]
        vals = {"status": "bad_input" if p.returncode == 2 else "process_failed"}
        vals.update(success=False, message=last, t_process=wall)
        return CaseRow(folder, name, file, vals)
    d = json.loads(p.stdout.strip().splitlines()[-1])
    vals = {
        "status": d["status"],
        "success": d["success"],
        "failed_stage": d.get("failed_stage") or "",
        "tf": d.get("tf"),
    }
    for k in STAGE_TIMES[settings.stage]:
        vals[f"t_{k}"] = d["times"].get(k)
    for k in STAGE_COLUMNS[settings.stage]:
        vals[k] = _scalar(d.get(k))
    if "n_obstacles" in vals:
        vals["n_obstacles"] = len(load_case(file).obstacles)
    vals["t_process"] = wall
    for phase in COMPILED_PHASES:  # solves on compiled NLP functions, and all solves
        k_n = (d.get("compiled_solves") or {}).get(phase)
        vals[f"compiled_{phase}"], vals[f"solves_{phase}"] = (None, None) if k_n is None else k_n
    vals["message"] = d.get("message", "")
    return CaseRow(folder, name, file, vals)


# ------------------------------------------------------------------------------ summaries
def _base_and_copy(case: str) -> tuple[str, int]:
    if TRANSFORM_SEP in case:
        base, j = case.rsplit(TRANSFORM_SEP, 1)
        if j.isdigit():
            return base, int(j)
    return case, 0


def invariance_section(rows: list[CaseRow]) -> list[str]:
    """Markdown: per folder, the successes of the cases as given and of their transformed
    copies, the cases whose outcome differs between frames, and the ratio of the copies'
    median whole-plan time to the originals'."""
    lines = [
        "",
        "## Frame invariance (each case as given and in rigidly transformed copies)",
        "",
        "| folder | cases | success as given | success of copies | outcome differs | "
        "median t as given [s] | median t of copies [s] | ratio | p90 ratio |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    by_folder: dict[str, dict[str, dict[int, CaseRow]]] = {}
    for r in rows:
        base, j = _base_and_copy(r.case)
        by_folder.setdefault(r.folder, {}).setdefault(base, {})[j] = r
    every_diff = []
    for folder, cases in by_folder.items():
        orig = [c[0] for c in cases.values() if 0 in c]
        copies = [r for c in cases.values() for j, r in c.items() if j > 0]
        if not copies:
            continue
        diff = [
            f"{folder}/{b}"
            for b, c in cases.items()
            if len({bool(r.values.get("success")) for r in c.values()}) > 1
        ]
        every_diff += diff
        t0 = [r.values["t_total"] for r in orig if r.values.get("t_total") is not None]
        t1 = [r.values["t_total"] for r in copies if r.values.get("t_total") is not None]
        m0 = float(np.median(t0)) if t0 else math.nan
        m1 = float(np.median(t1)) if t1 else math.nan
        p0 = float(np.percentile(t0, 90)) if t0 else math.nan
        p1 = float(np.percentile(t1, 90)) if t1 else math.nan
        ok0 = sum(bool(r.values.get("success")) for r in orig)
        ok1 = sum(bool(r.values.get("success")) for r in copies)
        lines.append(
            f"| {folder} | {len(orig)} | {ok0}/{len(orig)} | {ok1}/{len(copies)} | {len(diff)} | "
            f"{m0:.3f} | {m1:.3f} | {m1 / m0:.2f} | {p1 / p0:.2f} |"
        )
    if every_diff:
        lines += ["", "Outcome differs between frames: " + ", ".join(every_diff[:30])]
    return lines


def stage_section(rows: list[CaseRow], settings: BenchSettings, cold: bool = False) -> list[str]:
    """Markdown: per folder, the median and p90 of every stage's wall time (s); with
    ``cold`` also the whole process (``t_process``)."""
    keys = [f"t_{k}" for k in STAGE_TIMES[settings.stage]] + (["t_process"] if cold else [])
    head = " | ".join(k[2:] for k in keys)
    lines = [
        "",
        "## Time by stage (median / p90, s)",
        "",
        f"| folder | {head} |",
        "|---|" + "---|" * len(keys),
    ]
    groups: dict[str, list[CaseRow]] = {}
    for r in rows:
        groups.setdefault(r.folder, []).append(r)
    if len(groups) > 1:
        groups["**all**"] = list(rows)
    for folder, rs in groups.items():
        cells = []
        for k in keys:
            v = [r.values[k] for r in rs if isinstance(r.values.get(k), (int, float))]
            cells.append(f"{np.median(v):.3f} / {np.percentile(v, 90):.3f}" if v else "")
        lines.append(f"| {folder} | " + " | ".join(cells) + " |")
    return lines


def compiled_section(rows: list[CaseRow]) -> list[str]:
    """Markdown: per optimisation phase, how many OCP solves ran compiled NLP functions (from
    the on-disk cache that ``python -m planners prepare`` fills) in how many cases."""
    lines = ["", "## Compiled solvers (OCP solves on compiled NLP functions)", ""]
    for phase in COMPILED_PHASES:
        pairs = [
            (r.values.get(f"compiled_{phase}"), r.values.get(f"solves_{phase}"))
            for r in rows
            if isinstance(r.values.get(f"solves_{phase}"), int)
        ]
        k = sum(a for a, _ in pairs)
        n = sum(b for _, b in pairs)
        cases = [a == b for a, b in pairs if b]
        lines.append(
            f"- {phase}: {k}/{n} solves compiled; every solve compiled in "
            f"{sum(cases)}/{len(cases)} cases with {phase} solves"
        )
    if all(not isinstance(r.values.get("solves_ocp"), int) for r in rows):
        lines.append("- (no plan reported its solves)")
    return lines
