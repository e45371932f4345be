"""experiments.benchmark: settings, the full-stage CSV and summary, --compare full-ocp, the CLI."""

import csv
import math

import numpy as np
import pytest

from experiments import benchmark as bm
from experiments.benchmark import BenchSettings, CaseRow, main, summarise
from planners.cases import load_case, write_case
from planners.datatypes import Scenario
from planners.tunnel_stage import tpcap_cost


def box(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


@pytest.fixture(scope="module")
def case_dir(tmp_path_factory):
    """Two small open cases (fast to plan), written as TPCAP files."""
    d = tmp_path_factory.mktemp("cases") / "small"
    d.mkdir()
    write_case(
        Scenario.create((0, 0, 0), (9, 1.5, 0), [box(3, 3, 6, 4), box(3, -3, 6, -2)], name="a"),
        d / "a.csv",
    )
    write_case(
        Scenario.create((0, 0, 0), (-7, 0.5, 0), [box(-4, 2.5, -2, 3.5)], name="b"), d / "b.csv"
    )
    return d


def _read(path):
    with path.open() as fh:
        return list(csv.DictReader(fh))


def _f(x):
    return float(x) if x not in ("", None) else None


# ----------------------------------------------------------------------------- settings
@pytest.mark.parametrize(
    "bad, field",
    [
        ({"stage": "fast"}, "stage"),
        ({"preset": "lorry"}, "preset"),
        ({"form": "circles"}, "form"),
        ({"stage": "full", "compare": "hybrid"}, "compare"),
        ({"stage": "coarse", "compare": "full-ocp"}, "compare"),
        ({"time_budget": 0.0}, "time_budget"),
        ({"full_time_limit": math.inf}, "full_time_limit"),
    ],
)
def test_settings_reject_bad_values_naming_the_field(bad, field):
    with pytest.raises(ValueError, match=f"BenchSettings.{field}"):
        BenchSettings(**bad)


def test_paper_form_is_the_papers_pure_two_disc_configuration():
    cfg = BenchSettings(stage="full", form="paper").optimiser()
    assert cfg.form == "discs" and cfg.tunnel.n_discs == 2 and not cfg.refine
    assert "footprint" not in cfg.recovery and "more_discs" not in cfg.recovery
    assert BenchSettings(stage="full", form="mixed").optimiser().form == "mixed"


# ----------------------------------------------------------------------------- the CLI
@pytest.fixture(scope="module")
def full_run(case_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "out"
    rc = main(
        [
            "--cases",
            str(case_dir),
            "--stage",
            "full",
            "--compare",
            "full-ocp",
            "--figures",
            "1",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    return out


def test_full_stage_csv_has_every_column_and_consistent_figures(full_run, case_dir):
    rows = _read(full_run / "results.csv")
    assert [r["case"] for r in rows] == ["a", "b"]
    settings = BenchSettings(stage="full", compare="full-ocp")
    assert list(rows[0]) == bm._columns(settings)
    for r in rows:
        assert r["status"] == "ok" and r["success"] == "True", r["message"]
        assert r["form"] == "footprint" and int(r["n_discs"]) == 2
        n = int(r["n_solves"])
        first, med, mx = _f(r["ocp_first"]), _f(r["ocp_median"]), _f(r["ocp_max"])
        assert n >= 1 and 0 < first <= mx and 0 < med <= mx
        assert 0 < _f(r["ocp_median_cpu"]) < 10 * mx
        # the solves are part of the OCP stage time, which is part of the whole plan
        assert first <= _f(r["t_ocp"]) <= _f(r["t_total"])
        assert int(r["iters_first"]) >= 1 and int(r["iterations_total"]) >= int(r["iters_first"])
        # refinement never makes t_f worse
        assert _f(r["tf"]) <= _f(r["tf_before_refine"]) + 1e-9
        assert int(r["n_obstacles"]) == len(load_case(case_dir / f"{r['case']}.csv").obstacles)
        # the full-OCP comparison: ratio and gaps recomputed from the row's own numbers
        assert r["full_status"] in ("ok", "ocp_failed", "timeout")
        assert _f(r["solve_ratio"]) == pytest.approx(first / _f(r["full_solve"]), rel=1e-9)
        if r["full_status"] == "ok":
            full_tf = _f(r["full_tf"])
            assert _f(r["gap_refined"]) == pytest.approx((_f(r["tf"]) - full_tf) / full_tf)
            assert _f(r["gap_first"]) == pytest.approx(
                (_f(r["tf_before_refine"]) - full_tf) / full_tf
            )
            assert r["full_verified"] in ("True", "False")


def test_tpcap_cost_column_is_the_cost_of_the_returned_trajectory(case_dir):
    row = bm.run_case(str(case_dir / "b.csv"), "small", BenchSettings(stage="full"))
    assert row.values["success"]
    from planners.pipeline import plan

    res = plan(load_case(case_dir / "b.csv"), config=BenchSettings(stage="full").planner())
    # the planner is deterministic: the same case gives the same trajectory and cost
    assert row.values["tf"] == pytest.approx(res.tf, rel=1e-9)
    assert row.values["tpcap_cost"] == pytest.approx(tpcap_cost(res.trajectory), rel=1e-9)
    assert row.values["tpcap_cost"] >= 100 * res.tf


def test_summary_and_pictures_are_written(full_run):
    text = (full_run / "summary.md").read_text()
    assert "stage `full`, preset `paper`, form `footprint`" in text
    assert "| small | 2 | 2/2 |" in text
    assert "## OCP solves (N_fe = 60" in text
    assert "## Tunnel OCP vs full collision-avoidance OCP" in text
    assert "load average" in text
    assert (full_run / "sheet_small.png").stat().st_size > 0
    figs = sorted(p.name for p in (full_run / "figures").iterdir())
    assert any("fig08" in f for f in figs) and any("fig13" in f for f in figs)


def test_existing_output_needs_overwrite_and_coarse_stage_is_unchanged(full_run, case_dir, capsys):
    assert main(["--cases", str(case_dir), "--stage", "full", "--out", str(full_run)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    out = full_run.parent / "coarse"
    assert main(["--cases", str(case_dir), "--out", str(out)]) == 0
    rows = _read(out / "results.csv")
    assert list(rows[0]) == bm._columns(BenchSettings(stage="coarse"))
    assert "ocp_first" not in rows[0] and all(r["success"] == "True" for r in rows)
    assert not (out / "figures").exists()


def test_compare_needs_the_full_stage(case_dir, tmp_path, capsys):
    rc = main(["--cases", str(case_dir), "--compare", "full-ocp", "--out", str(tmp_path / "x")])
    assert rc == 2 and "compare" in capsys.readouterr().err


# ----------------------------------------------------------------------------- summary maths
def _row(folder, case, times, iters, ok=True, **vals):
    base = {
        "status": "ok" if ok else "tunnel_failed",
        "success": ok,
        "t_total": vals.pop("t_total", 1.0),
        "ocp_first": times[0] if times else None,
        "tf": vals.pop("tf", 10.0),
        "tf_before_refine": vals.pop("tf_before_refine", 10.0),
        "form": "footprint",
        "compiled": True,
    }
    base.update(vals)
    return CaseRow(
        folder,
        case,
        f"{case}.csv",
        base,
        extra={
            "solve_times": list(times),
            "solve_iterations": list(iters),
            "solve_cpu_times": [t / 2 for t in times],
        },
    )


def test_summary_statistics_are_computed_over_every_solve():
    rows = [
        _row("A", "c1", [0.010, 0.030], [10, 30], t_total=0.5, tf=9.0, tf_before_refine=10.0),
        _row("A", "c2", [0.020], [20], t_total=2.5),
        _row("B", "c3", [0.004, 0.006, 0.008], [4, 6, 8], t_total=1.5),
    ]
    text = summarise(rows, BenchSettings(stage="full"))
    # folder A: solves 10, 30, 20 ms: median 20, max 30; first solves 10, 20: median 15
    # ms/iteration is 1.0 in every solve; the CPU times (half the wall times) 5 15 10 ms
    assert "| A | 3 | 20.0 | 28.0 | 30.0 | 15.0 | 20 | 1.000 | 10.0 | 2/2 |" in text
    assert "| B | 3 | 6.0 | 7.6 | 8.0 | 4.0 | 6 | 1.000 | 3.0 | 1/1 |" in text
    # all six solves: 4 6 8 10 20 30 -> median 9
    assert "| **all** | 6 | 9.0 |" in text
    # whole plan over the three cases: median 1.5, max 2.5
    assert "| **all** | 3 | 3/3 | 1.500 |" in text and "| 2.500 |" in text
    # refinement: one case went from 10 to 9 s (10 %), the others not at all
    assert "lower by 0.00 % (median), 10.00 % (max)" in text and "1/3 cases improved" in text


def test_summary_of_the_paper_form_lists_the_cases_it_cannot_fit():
    rows = [
        _row("tpcap", "Case1", [0.01], [10]),
        _row("tpcap", "Case2", [], [], ok=False),
        _row("tpcap", "Case3", [], [], ok=False),
    ]
    text = summarise(rows, BenchSettings(stage="full", form="paper"))
    assert "## The paper's pure two-disc form" in text
    assert "| tpcap | 1/3 | 2: Case2, Case3 | 0 |" in text


def test_summary_gaps_are_split_by_verified_full_ocp_solutions():
    def cmp_row(case, n_obs, ratio, g1, g2, verified):
        return _row(
            "F",
            case,
            [0.01],
            [10],
            n_obstacles=n_obs,
            full_status="ok",
            full_verified=verified,
            solve_ratio=ratio,
            gap_first=g1,
            gap_refined=g2,
        )

    rows = [
        cmp_row("a", 12, 0.02, 0.10, 0.02, True),
        cmp_row("b", 15, 0.04, 0.20, 0.05, False),
        cmp_row("c", 3, 0.30, 0.00, -0.01, True),
    ]
    text = summarise(rows, BenchSettings(stage="full", compare="full-ocp"))
    # >= 10 obstacles: ratios 0.02, 0.04 -> median 0.03, max 0.04; refined gaps 2 %, 5 %
    assert "| >= 10 obstacles | 2 | 0.0300 | 0.0400 | +15.00 % | +3.50 % | +5.00 % | 1/2 |" in text
    # verified full-OCP solutions only: a and c
    assert "| full OCP verified | 2 | 0.1600 | 0.3000 | +5.00 % | +0.50 % | +2.00 % | 2/2 |" in text
    assert "| full OCP verified, >= 10 obstacles | 1 | 0.0200 |" in text
    assert "passing the exact check between nodes: 2." in text


def test_transforms_cold_and_clearance_modes(case_dir, tmp_path, capsys):
    out = tmp_path / "frames"
    args = ["--cases", str(case_dir), "--limit", "1", "--transforms", "2", "--out", str(out)]
    assert main([*args, "--clearance", "0.05"]) == 0
    text = (out / "summary.md").read_text()
    assert "## Frame invariance" in text and "## Time by stage" in text
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [r["case"].count("~t") for r in rows] == [0, 1, 1]
    assert all(r["success"] == "True" and float(r["min_clearance"]) >= 0.05 for r in rows)
    assert len(list((out / "transformed").rglob("*.csv"))) == 2
    cold = tmp_path / "cold"
    assert main(["--cases", str(case_dir), "--limit", "1", "--cold", "--out", str(cold)]) == 0
    rows = list(csv.DictReader((cold / "results.csv").open()))
    assert float(rows[0]["t_process"]) >= float(rows[0]["t_total"]) > 0
    assert "one process per case" in (cold / "summary.md").read_text()
    assert main([*args[:-1], str(tmp_path / "x"), "--transforms", "-1"]) == 2
    assert "--transforms" in capsys.readouterr().err
