"""Reading and writing the TPCAP flat CSV case format, and trajectory CSV export.

Case format (one row, a flat vector, see ``planners/data/tpcap/SOURCE.md``)::

    x0, y0, theta0, xf, yf, thetaf, m, n_1..n_m, x11, y11, ..., (vertices, polygon order)

Values are kept as float64 exactly as parsed; writing uses ``repr`` so a round trip is exact.
The cases 13-15 of TPCAP lie ~1e9 m from the origin: the planner works in a local frame
(``Scenario.to_local``) and returns results in the file's frame.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np

from .datatypes import Configuration, Scenario, Trajectory, infer_region

__all__ = [
    "load_case",
    "parse_case_vector",
    "write_case",
    "case_vector",
    "write_trajectory_csv",
    "read_trajectory_csv",
    "benchmark_dir",
    "list_cases",
    "MissingCasesError",
    "SHIPPED_SETS",
    "TRAJECTORY_HEADER",
]

TRAJECTORY_HEADER = ("t", "x", "y", "theta", "v", "phi", "a", "omega")

_DATA = Path(__file__).resolve().parent / "data"

#: the benchmark sets shipped in ``planners/data/`` (package data of the wheel)
SHIPPED_SETS = ("tpcap", "liom115", "lot")


class MissingCasesError(FileNotFoundError, ValueError):
    """A shipped benchmark folder is absent from this installation.

    Both a :class:`FileNotFoundError` (a file the package needs is missing) and a
    :class:`ValueError` (what the command-line programs report as a one-line error).
    """


def benchmark_dir(name: str) -> Path:
    """Folder of a shipped benchmark set: ``"tpcap"`` (20 cases) or ``"liom115"`` (115 cases).

    Raises :class:`ValueError` for an unknown name and :class:`MissingCasesError` (a
    ``FileNotFoundError`` and a ``ValueError``) with the remedy when the installation lacks
    the folder.
    """
    if name not in SHIPPED_SETS:
        raise ValueError(f"unknown benchmark set {name!r}; shipped: {list(SHIPPED_SETS)}")
    p = _DATA / name
    if not p.is_dir():
        raise MissingCasesError(
            f"the shipped benchmark set {name!r} is missing from this installation ({p} does "
            "not exist): the package was installed without planners' data files. Reinstall "
            "tunnelpark from the project (`pip install .`, or a wheel built by `pip wheel .`), "
            "or give your own case files (a folder of TPCAP CSVs, or "
            "`env.reset(options={'scenario': 'case.csv'})`)."
        )
    return p


def _case_sort_key(p: Path):
    digits = "".join(ch for ch in p.stem if ch.isdigit())
    return (p.stem.rstrip("0123456789_"), int(digits) if digits else -1, p.name)


def list_cases(directory: str | os.PathLike) -> list[Path]:
    """The ``*.csv`` case files of a folder, in natural order (Case2 before Case10)."""
    d = Path(directory)
    if not d.is_dir():
        raise ValueError(f"case folder {str(d)!r} does not exist")
    files = sorted(d.glob("*.csv"), key=_case_sort_key)
    if not files:
        raise ValueError(f"case folder {str(d)!r} holds no .csv files")
    return files


def parse_case_vector(
    values, name: str = "case", region_margin: float = 5.0, vehicle=None
) -> Scenario:
    """Build a :class:`Scenario` from the flat TPCAP vector; errors name ``name``."""
    v = [float(x) for x in values]
    if len(v) < 7:
        raise ValueError(
            f"{name}: expected at least 7 values (two poses and the obstacle count), got {len(v)}"
        )
    bad = [i for i, x in enumerate(v) if not math.isfinite(x)]
    if bad:
        raise ValueError(f"{name}: value {bad[0] + 1} is not finite ({v[bad[0]]!r})")
    m_raw = v[6]
    if m_raw != int(m_raw) or m_raw < 0:
        raise ValueError(
            f"{name}: obstacle count (value 7) must be a non-negative integer, got {m_raw!r}"
        )
    m = int(m_raw)
    if len(v) < 7 + m:
        raise ValueError(f"{name}: obstacle count {m} but only {len(v) - 7} values follow it")
    counts_raw = v[7 : 7 + m]
    counts = []
    for i, c in enumerate(counts_raw):
        if c != int(c) or c < 3:
            raise ValueError(
                f"{name}: polygon {i + 1} has vertex count {c!r}; each polygon needs an integer >= 3"
            )
        counts.append(int(c))
    expected = 7 + m + 2 * sum(counts)
    if len(v) != expected:
        raise ValueError(
            f"{name}: the vertex counts {counts} need {expected} values in all, the file has {len(v)}"
        )
    coords = np.array(v[7 + m :], dtype=float).reshape(-1, 2)
    polys = []
    k = 0
    for c in counts:
        polys.append(coords[k : k + c])
        k += c
    start = Configuration(v[0], v[1], v[2])
    goal = Configuration(v[3], v[4], v[5])
    try:
        region = infer_region(start, goal, polys, region_margin, vehicle)
        return Scenario(start, goal, tuple(polys), region, name)
    except ValueError as exc:
        raise ValueError(f"{name}: {exc}") from None


def load_case(path: str | os.PathLike, region_margin: float = 5.0, vehicle=None) -> Scenario:
    """Read a TPCAP flat CSV case file into a :class:`Scenario` in the file's own frame.

    The scenario's name is the file's stem. The planning region is inferred (the files give
    none): the bounding box of obstacles and start/goal footprints grown by ``region_margin``.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"case file {str(p)!r} does not exist")
    text = p.read_text(encoding="utf-8", errors="replace")
    tokens = [tok.strip() for tok in text.replace("\n", ",").replace("\r", ",").split(",")]
    tokens = [tok for tok in tokens if tok]
    values = []
    for i, tok in enumerate(tokens):
        try:
            values.append(float(tok))
        except ValueError:
            raise ValueError(f"{p}: value {i + 1} is not a number: {tok!r}") from None
    scen = parse_case_vector(values, name=str(p), region_margin=region_margin, vehicle=vehicle)
    return Scenario(scen.start, scen.goal, scen.obstacles, scen.region, p.stem)


def case_vector(scenario: Scenario) -> list[float]:
    """The flat TPCAP vector of a scenario, in the file frame (``origin`` added back)."""
    s = scenario.to_file_frame() if scenario.origin != (0.0, 0.0) else scenario
    out = [s.start.x, s.start.y, s.start.theta, s.goal.x, s.goal.y, s.goal.theta, len(s.obstacles)]
    out += [len(p) for p in s.obstacles]
    for p in s.obstacles:
        out += p.reshape(-1).tolist()
    return out


def _refuse_overwrite(p: Path, overwrite: bool) -> None:
    if p.exists() and not overwrite:
        raise FileExistsError(f"{p} exists; pass overwrite=True to replace it")


def write_case(scenario: Scenario, path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write a scenario as a one-row TPCAP CSV (exact round trip through ``load_case``)."""
    p = Path(path)
    _refuse_overwrite(p, overwrite)
    vals = case_vector(scenario)
    text = ",".join(
        repr(int(x)) if 6 <= i < 7 + len(scenario.obstacles) else repr(float(x))
        for i, x in enumerate(vals)
    )
    p.write_text(text + "\n", encoding="utf-8")
    return p


def write_trajectory_csv(
    traj: Trajectory,
    path: str | os.PathLike,
    origin: tuple[float, float] = (0.0, 0.0),
    overwrite: bool = False,
) -> Path:
    """Export with header ``t,x,y,theta,v,phi,a,omega`` (TPCAP's submission columns first).

    ``origin`` is added to x and y (pass ``scenario.origin`` for a local-frame trajectory).
    Numbers are written with ``repr`` (17 significant digits), so nothing is lost.
    """
    p = Path(path)
    _refuse_overwrite(p, overwrite)
    with p.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(TRAJECTORY_HEADER)
        for k in range(len(traj)):
            x, y, th, v, phi = traj.states[k]
            a, om = traj.controls[k]
            w.writerow(
                [
                    repr(float(c))
                    for c in (traj.t[k], x + origin[0], y + origin[1], th, v, phi, a, om)
                ]
            )
    return p


def read_trajectory_csv(path: str | os.PathLike) -> Trajectory:
    """Read a trajectory written by :func:`write_trajectory_csv` (file frame)."""
    p = Path(path)
    with p.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows or tuple(rows[0]) != TRAJECTORY_HEADER:
        raise ValueError(f"{p}: expected header {','.join(TRAJECTORY_HEADER)}")
    try:
        data = np.array([[float(c) for c in r] for r in rows[1:] if r], dtype=float)
    except ValueError as exc:
        raise ValueError(f"{p}: {exc}") from None
    if data.ndim != 2 or data.shape[1] != 8:
        raise ValueError(f"{p}: every row needs 8 columns")
    return Trajectory(data[:, 0], data[:, 1:6], data[:, 6:8])
