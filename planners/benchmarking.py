"""Benchmarking the planner over folders of TPCAP-format cases: one row per case, summaries.

The library behind ``python -m experiments.benchmark``: :class:`BenchSettings` (what to run),
:func:`run_case` (plan one case in a worker and return its :class:`CaseRow`, timed around
:func:`planners.pipeline.plan`), :func:`write_csv`, :func:`summarise` (the markdown summary),
:func:`draw_sheet` and :func:`write_figures` (pictures). Workers warm up first
(:func:`warm_up`: one small plan and the OCP solvers) so one-off imports and solver builds are
not charged to a case. Columns: the common ones (folder, case, status, success, failed_stage,
tf, the stage's times) and the stage's own metrics in ``STAGE_COLUMNS`` — add an entry there
(and its times in ``STAGE_TIMES``) for a new stage.
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .cases import load_case
from .datatypes import Configuration, Scenario
from .pipeline import STAGES, PlannerConfig, plan
from .validation import check_number
from .vehicle import PRESETS, preset

__all__ = [
    "BenchSettings",
    "CaseRow",
    "FORMS",
    "COMPARES",
    "run_case",
    "summarise",
    "write_csv",
    "warm_up",
    "worker_init",
    "columns",
    "draw_sheet",
    "write_figures",
    "group_by_folder",
    "STAGE_COLUMNS",
    "STAGE_TIMES",
    "COMPARE_COLUMNS",
]

FORMS = ("footprint", "mixed", "paper")
COMPARES = ("full-ocp",)

# metrics written for each stage, in column order (keys of PlanResult.info, or derived ones
# filled in by run_case for the full stage)
STAGE_COLUMNS: dict[str, tuple[str, ...]] = {
    "coarse": ("path_length", "gear_changes", "min_clearance", "expansions", "disc_fit_fraction"),
    "full": (
        "n_obstacles",
        "form",
        "n_discs",
        "n_footprint_nodes",
        "tpcap_cost",
        "tf_before_refine",
        "refine_iterations",
        "recoveries",
        "n_solves",
        "ocp_first",
        "ocp_median",
        "ocp_median_cpu",
        "ocp_max",
        "iters_first",
        "iters_median",
        "iterations_total",
        "compiled",
        "solver",
        "min_clearance",
        "path_length",
        "gear_changes",
        "expansions",
        "disc_fit_fraction",
    ),
}
# per-stage wall times (keys of PlanResult.times), "total" last
STAGE_TIMES: dict[str, tuple[str, ...]] = {
    "coarse": ("coarse", "time_course", "verify", "first_frame", "total"),
    "full": (
        "coarse",
        "time_course",
        "tunnel",
        "ocp",
        "verify",
        "refine",
        "solver_build",
        "first_frame",
        "total",
    ),
}
# --compare full-ocp (see planners.comparison.full_ocp_fields)
COMPARE_COLUMNS = (
    "full_status",
    "full_tf",
    "full_verified",
    "full_solve",
    "full_build",
    "full_iterations",
    "full_pieces",
    "solve_ratio",
    "gap_first",
    "gap_refined",
)


@dataclass(frozen=True)
class BenchSettings:
    """What every case of one benchmark run is planned with.

    ``stage``: "coarse" or "full"; ``preset``: vehicle limits ("paper" = Table I, "tpcap");
    ``time_budget`` (s): per case; ``form`` (full stage): "footprint", "mixed" or "paper"
    (:meth:`planners.tunnel_stage.OptimiserConfig.paper`); ``compare``: None or "full-ocp"
    (full stage only); ``full_time_limit`` (s): wall-clock limit of each full-OCP solve;
    ``clearance`` (m): :attr:`PlannerConfig.clearance` of every plan.
    """

    stage: str = "coarse"
    preset: str = "paper"
    time_budget: float = 10.0
    form: str = "footprint"
    compare: str | None = None
    full_time_limit: float = 60.0
    clearance: float = 0.0

    def __post_init__(self) -> None:
        if self.stage not in STAGES:
            raise ValueError(f"BenchSettings.stage must be one of {STAGES}, got {self.stage!r}")
        if self.preset not in PRESETS:
            raise ValueError(
                f"BenchSettings.preset must be one of {sorted(PRESETS)}, got {self.preset!r}"
            )
        if self.form not in FORMS:
            raise ValueError(f"BenchSettings.form must be one of {FORMS}, got {self.form!r}")
        if self.compare is not None and self.compare not in COMPARES:
            raise ValueError(
                f"BenchSettings.compare must be None or one of {COMPARES}, got {self.compare!r}"
            )
        if self.compare is not None and self.stage != "full":
            raise ValueError(f"BenchSettings.compare needs stage 'full', got stage {self.stage!r}")
        for name in ("time_budget", "full_time_limit"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"BenchSettings.{name} must be a positive number, got {v!r}")
        check_number("BenchSettings", "clearance", self.clearance, lo=0.0)

    def optimiser(self):
        """The :class:`~planners.tunnel_stage.OptimiserConfig` of the full stage (imports
        casadi)."""
        from .tunnel_stage import OptimiserConfig

        return OptimiserConfig.paper() if self.form == "paper" else OptimiserConfig(form=self.form)

    def planner(self) -> PlannerConfig:
        return PlannerConfig(
            optimiser=self.optimiser() if self.stage == "full" else None,
            clearance=self.clearance,
        )


@dataclass(frozen=True)
class CaseRow:
    """One case's outcome: ``values`` for the CSV, the coarse path poses for the sheet and
    ``extra`` (full stage: ``solve_times`` (s) and ``solve_iterations`` of the case's solves at
    the configured N_fe)."""

    folder: str
    case: str
    file: str
    values: dict
    path_poses: np.ndarray | None = None
    path_dirs: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


def _scalar(v):
    if v is None:
        return None
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    return str(v)


def _solvecolumns(info: dict, n_fe: int) -> tuple[dict, dict]:
    """Per-solve OCP figures of one plan: CSV values and the raw lists (base N_fe only)."""
    times = list(info.get("solve_times") or ())
    iters = list(info.get("solve_iterations") or ())
    sizes = list(info.get("solve_n_fe") or ())
    cpus = list(info.get("solve_cpu_times") or ())
    base = [i for i, n in enumerate(sizes) if n == n_fe]
    bt = [times[i] for i in base]
    bc = [cpus[i] for i in base if i < len(cpus) and math.isfinite(cpus[i])]
    bi = [iters[i] for i in base if iters[i] >= 0]
    vals = {
        "n_solves": len(times),
        "ocp_first": times[0] if times else None,
        "ocp_median": float(np.median(bt)) if bt else None,
        "ocp_median_cpu": float(np.median(bc)) if bc else None,
        "ocp_max": max(times) if times else None,
        "iters_first": iters[0] if iters else None,
        "iters_median": float(np.median(bi)) if bi else None,
    }
    return vals, {
        "solve_times": bt,
        "solve_iterations": [iters[i] for i in base],
        "solve_cpu_times": bc,
    }


def run_case(file: str, folder: str, settings: BenchSettings | None = None) -> CaseRow:
    """Plan one case file; unusable files become a row with status ``bad_input``."""
    settings = BenchSettings() if settings is None else settings
    name = Path(file).stem
    try:
        scenario = load_case(file)
    except ValueError as exc:
        return CaseRow(
            folder, name, file, {"status": "bad_input", "success": False, "message": str(exc)}
        )
    vehicle = preset(settings.preset)
    config = settings.planner()
    res = plan(scenario, vehicle, config, stage=settings.stage, time_budget=settings.time_budget)
    vals = {
        "status": res.status.value,
        "success": res.success,
        "failed_stage": res.failed_stage or "",
        "tf": res.tf,
    }
    for k in STAGE_TIMES[settings.stage]:
        vals[f"t_{k}"] = res.times.get(k)
    extra: dict = {}
    derived: dict = {"n_obstacles": len(scenario.obstacles)}
    if settings.stage == "full":
        ocfg = config.optimiser_config()
        sv, extra = _solvecolumns(dict(res.info), ocfg.n_fe)
        derived.update(sv)
    for k in STAGE_COLUMNS[settings.stage]:
        vals[k] = _scalar(derived[k] if k in derived else res.info.get(k))
    if settings.compare == "full-ocp":
        vals.update(_compare_full_ocp(scenario, res, vehicle, config, settings))
    vals["message"] = res.message
    cp = res.info.get("coarse_path")
    return CaseRow(
        folder,
        name,
        file,
        vals,
        None if cp is None else np.asarray(cp.poses),
        None if cp is None else np.asarray(cp.directions),
        extra,
    )


def _compare_full_ocp(scenario, res, vehicle, config: PlannerConfig, settings) -> dict:
    """The full OCP from the tunnel stage's own initial guess (local frame), compared."""
    from .comparison import full_ocp_fields, initial_guess
    from .geometry import obstacle_map
    from .optim.full_ocp import FULL_OCP_SETTINGS

    if res.coarse is None:
        return {"full_status": "no_coarse_path"}
    local = scenario.to_local()
    coarse = res.coarse.shifted(-scenario.start.x, -scenario.start.y)
    ocfg = config.optimiser_config()
    guess = initial_guess(local, coarse, vehicle, ocfg)
    info = res.info
    row = full_ocp_fields(
        local,
        guess,
        vehicle,
        ocfg,
        obstacle_map(local),
        replace(FULL_OCP_SETTINGS, time_limit=settings.full_time_limit),
        info.get("ocp_time_first"),
        info.get("tf_before_refine") if res.success else None,
        res.tf if res.success else None,
    )
    return {k: _scalar(row.get(k)) for k in COMPARE_COLUMNS}


_WARM_CASE = (
    Configuration(0, 0, 0),
    Configuration(4, 2, 0.5),
    [np.array([[8.0, -1.0], [9.0, -1.0], [9.0, 1.0], [8.0, 1.0]])],
)


def warm_up(settings: BenchSettings, compile: bool = False) -> float:
    """Imports, caches and (full stage) every OCP solver size the stage may need, built before
    any case is timed (``compile``: with compiled NLP functions, see
    :func:`planners.tunnel_stage.prepare_solvers`). Returns the seconds spent."""
    t0 = time.perf_counter()
    scen = Scenario.create(*_WARM_CASE)
    plan(scen, stage="coarse")
    if settings.stage == "full":
        from .tunnel_stage import prepare_solvers

        prepare_solvers(settings.optimiser(), compile=compile)
        plan(scen, preset(settings.preset), settings.planner(), stage="full")
    return time.perf_counter() - t0


def worker_init(settings: BenchSettings, compile: bool = False) -> None:
    warm_up(settings, compile)


def columns(settings: BenchSettings, extra: tuple[str, ...] = ()) -> list[str]:
    """The CSV's columns; ``extra`` (e.g. ``t_process`` of a cold run) follow the times."""
    return (
        ["folder", "case", "status", "success", "failed_stage", "tf"]
        + [f"t_{k}" for k in STAGE_TIMES[settings.stage]]
        + list(extra)
        + list(STAGE_COLUMNS[settings.stage])
        + (list(COMPARE_COLUMNS) if settings.compare else [])
        + ["message"]
    )


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def write_csv(
    rows: list[CaseRow], settings: BenchSettings | str, path: Path, extra: tuple[str, ...] = ()
) -> None:
    """The per-case CSV (``settings`` may be a stage name, for the coarse columns)."""
    if isinstance(settings, str):
        settings = BenchSettings(stage=settings)
    cols = columns(settings, extra)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            d = dict(r.values, folder=r.folder, case=r.case)
            w.writerow([_fmt(d.get(c)) for c in cols])


def _stats(times: list[float]) -> tuple[float, float, float]:
    if not times:
        return (math.nan, math.nan, math.nan)
    a = np.asarray(times, dtype=float)
    return float(np.median(a)), float(np.percentile(a, 90)), float(a.max())


def group_by_folder(rows: list[CaseRow]) -> dict[str, list[CaseRow]]:
    groups: dict[str, list[CaseRow]] = {}
    for r in rows:
        groups.setdefault(r.folder, []).append(r)
    return groups


def summarise(
    rows: list[CaseRow], stage: str | BenchSettings, preset_name: str | None = None
) -> str:
    """Markdown: per folder and overall, successes and median / p90 / max total time (s);
    for the full stage also the per-solve OCP times, the refinement, the paper form's
    successes (``form="paper"``) and the full-OCP comparison (``compare="full-ocp"``)."""
    if isinstance(stage, BenchSettings):
        settings = stage
    else:
        settings = BenchSettings(stage=stage, preset=preset_name or "paper")
    groups = group_by_folder(rows)
    title = f"# Benchmark: stage `{settings.stage}`, preset `{settings.preset}`"
    if settings.stage == "full":
        title += f", form `{settings.form}`"
    lines = [
        title,
        "",
        "| folder | cases | success | median t [s] | p90 t [s] | max t [s] | median path [m] |",
        "|---|---|---|---|---|---|---|",
    ]

    def row(label, rs):
        ok = [r for r in rs if r.values.get("success")]
        t = [r.values["t_total"] for r in rs if r.values.get("t_total") is not None]
        med, p90, mx = _stats(t)
        pl = [r.values.get("path_length") for r in ok if r.values.get("path_length") is not None]
        mp = float(np.median(pl)) if pl else math.nan
        return f"| {label} | {len(rs)} | {len(ok)}/{len(rs)} | {med:.3f} | {p90:.3f} | {mx:.3f} | {mp:.2f} |"

    for name, rs in groups.items():
        lines.append(row(name, rs))
    if len(groups) > 1:
        lines.append(row("**all**", rows))
    if settings.stage == "full":
        lines += _full_sections(rows, groups, settings)
    fails = [r for r in rows if not r.values.get("success")]
    lines += ["", f"Failures: {len(fails)}"]
    for r in fails:
        lines.append(
            f"- {r.folder}/{r.case}: {r.values.get('status')} {r.values.get('message', '')}"
        )
    slow = sorted(rows, key=lambda r: -(r.values.get("t_total") or 0.0))[:5]
    lines += [
        "",
        "Slowest: "
        + ", ".join(f"{r.folder}/{r.case} {r.values.get('t_total') or 0:.2f} s" for r in slow),
    ]
    return "\n".join(lines) + "\n"


def _ms(v: float) -> str:
    return "" if v is None or not math.isfinite(v) else f"{1e3 * v:.1f}"


def _full_sections(rows, groups, settings: BenchSettings) -> list[str]:
    n_fe = settings.optimiser().n_fe
    lines = [
        "",
        f"## OCP solves (N_fe = {n_fe}; every solve: first, repairs, recoveries, refinement)",
        "",
        "| folder | solves | median per-solve [ms] | p90 [ms] | max [ms] | median first solve [ms] "
        "| median iterations | median ms/iteration | median CPU per-solve [ms] | cases compiled |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]

    def solves(label, rs):
        t = [x for r in rs for x in r.extra.get("solve_times", ())]
        it = [x for r in rs for x in r.extra.get("solve_iterations", ()) if x >= 0]
        first = [r.values["ocp_first"] for r in rs if r.values.get("ocp_first") is not None]
        per_it = [
            a / b
            for r in rs
            for a, b in zip(
                r.extra.get("solve_times", ()), r.extra.get("solve_iterations", ()), strict=True
            )
            if b > 0
        ]
        med, p90, mx = _stats(t)
        cpu = [x for r in rs for x in r.extra.get("solve_cpu_times", ())]
        comp = sum(1 for r in rs if r.values.get("compiled") is True)
        mi = f"{np.median(it):.0f}" if it else ""
        mpi = f"{1e3 * np.median(per_it):.3f}" if per_it else ""
        return (
            f"| {label} | {len(t)} | {_ms(med)} | {_ms(p90)} | {_ms(mx)} | "
            f"{_ms(_stats(first)[0])} | {mi} | {mpi} | {_ms(_stats(cpu)[0])} | {comp}/{len(rs)} |"
        )

    for name, rs in groups.items():
        lines.append(solves(name, rs))
    if len(groups) > 1:
        lines.append(solves("**all**", rows))
    # refinement
    ok = [r for r in rows if r.values.get("success") and r.values.get("tf_before_refine")]
    if ok:
        gain = [1.0 - r.values["tf"] / r.values["tf_before_refine"] for r in ok]
        forms: dict[str, int] = {}
        for r in ok:
            forms[str(r.values.get("form"))] = forms.get(str(r.values.get("form")), 0) + 1
        lines += [
            "",
            f"Refinement: t_f lower by {100 * np.median(gain):.2f} % (median), "
            f"{100 * max(gain):.2f} % (max) than before it; "
            f"{sum(g > 1e-9 for g in gain)}/{len(ok)} cases improved. Forms used: "
            + ", ".join(f"{k} {v}" for k, v in sorted(forms.items()))
            + ".",
        ]
    if settings.form == "paper":
        lines += [
            "",
            "## The paper's pure two-disc form",
            "",
            "| folder | successes | tunnel failed (no disc cover fits) | other failures |",
            "|---|---|---|---|",
        ]
        for name, rs in groups.items():
            okn = sum(bool(r.values.get("success")) for r in rs)
            tf_ = [r.case for r in rs if r.values.get("status") == "tunnel_failed"]
            other = len(rs) - okn - len(tf_)
            shown = ", ".join(tf_[:12]) + (" ..." if len(tf_) > 12 else "")
            lines.append(f"| {name} | {okn}/{len(rs)} | {len(tf_)}: {shown} | {other} |")
    if settings.compare == "full-ocp":
        from .comparison import summarise as compare_summary

        mapped = [
            dict(
                r.values,
                tunnel_status=r.values.get("status"),
                n_obstacles=r.values.get("n_obstacles") or 0,
            )
            for r in rows
            if r.values.get("full_status") not in (None, "no_coarse_path")
        ]
        lines += ["", compare_summary(mapped, heading="##").rstrip()]
        lines.append(
            f"Full OCP: ipopt (MUMPS), OBCA dual form, limit {settings.full_time_limit:g} s "
            "per solve."
        )
    return lines


def _figure_cases(rows: list[CaseRow], k: int) -> list[CaseRow]:
    """Up to ``k`` successful cases to draw: the first of each folder, then the slowest."""
    ok = [r for r in rows if r.values.get("success")]
    picks: list[CaseRow] = []
    for rs in group_by_folder(ok).values():
        picks.append(rs[0])
    for r in sorted(ok, key=lambda r: -(r.values.get("t_total") or 0.0)):
        if r not in picks:
            picks.append(r)
    return picks[:k]


def write_figures(rows: list[CaseRow], settings: BenchSettings, out: Path, k: int) -> list[Path]:
    """The paper-style Figs. 8-13 for up to ``k`` cases (full stage) into ``out``."""
    from .figures import coarse_stage, figures_for_case

    written: list[Path] = []
    if settings.stage != "full" or k <= 0:
        return written
    vehicle = preset(settings.preset)
    out.mkdir(parents=True, exist_ok=True)
    for r in _figure_cases(rows, k):
        scen = load_case(r.file).to_local()
        coarse, _ = coarse_stage(scen, vehicle)
        if coarse is None:
            continue
        paths = figures_for_case(
            scen,
            vehicle,
            coarse,
            out,
            settings.optimiser(),
            full=settings.compare == "full-ocp",
        )
        written += list(paths.values())
    return written


def draw_sheet(rows: list[CaseRow], vehicle, path: Path, cols: int = 5) -> None:
    """One panel per case: obstacles, start/goal footprints, coarse path by gear."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .plotting import BACKWARD_COLOUR, FORWARD_COLOUR, plot_scenario

    n = len(rows)
    cols = min(cols, n)
    nrows = math.ceil(n / cols)
    fig = Figure(figsize=(3.2 * cols, 3.0 * nrows))
    FigureCanvasAgg(fig)
    for i, r in enumerate(rows):
        ax = fig.add_subplot(nrows, cols, i + 1)
        try:
            scen = load_case(r.file)
        except ValueError:
            ax.set_title(f"{r.case}: bad input", fontsize=7)
            ax.axis("off")
            continue
        # drawn in the local frame (start at the origin): cases 13-15 lie ~1e9 m out
        ox, oy = scen.start.x, scen.start.y
        plot_scenario(ax, scen.to_local(), vehicle)
        if r.path_poses is not None:
            p, d = r.path_poses - np.array([ox, oy, 0.0]), r.path_dirs
            cut = np.nonzero(d[1:] != d[:-1])[0] + 1
            bounds = [0, *cut.tolist(), len(p) - 1]
            for a, b in zip(bounds, bounds[1:], strict=False):
                col = FORWARD_COLOUR if d[a] > 0 else BACKWARD_COLOUR
                ax.plot(p[a : b + 1, 0], p[a : b + 1, 1], color=col, lw=1.0)
        t = r.values.get("t_total")
        ax.set_title(
            f"{r.case}: {r.values.get('status')}" + (f" {t:.2f}s" if t is not None else ""),
            fontsize=7,
        )
        ax.tick_params(labelsize=5)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
