"""Evaluation on the user's own case files (``experiments.evaluate --cases``), the step limit
(``--max-episode-steps``) and the generalisation report (``experiments.report
--difficulties / --cases-sets / --rl... / --rl-curve``, the Wilson interval)."""

from __future__ import annotations

import csv
import json
import math
import shutil

import numpy as np
import pytest

from experiments import evaluate as ev
from experiments import report
from planners.cases import benchmark_dir, load_case
from tunnelpark_gym.learning.evaluation import case_sets, evaluate, make_env
from tunnelpark_gym.learning.policy import RandomPolicy
from tunnelpark_gym.scenarios import load_scenario

CASE1 = benchmark_dir("tpcap") / "Case1.csv"
LOT1 = benchmark_dir("lot") / "Lot_1.csv"


def _csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# ------------------------------------------------------------------------ evaluate --cases
def test_cases_run_every_policy_once_per_case_labelled_cases(tmp_path, capsys):
    out = tmp_path / "eval"
    rc = ev.main(
        ["--policy", "random", "--cases", str(CASE1), str(LOT1), "--seed", "4", "--json",
         "--out", str(out), "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.strip().splitlines()]
    assert [(d["policy"], d["family"], d["episodes"]) for d in lines] == [
        ("planner", "cases", 2),
        ("random", "cases", 2),
    ]
    assert lines[0]["success_rate"] == 1.0  # the expert parks both shipped cases
    eps = _csv(out / "episodes.csv")
    assert [(e["policy"], e["family"], e["scenario"], e["seed"]) for e in eps] == [
        ("planner", "cases", "Case1.csv", "4"),
        ("planner", "cases", "Lot_1.csv", "5"),
        ("random", "cases", "Case1.csv", "4"),
        ("random", "cases", "Lot_1.csv", "5"),
    ]
    res = _csv(out / "results.csv")
    assert [(r["policy"], r["family"], r["episodes"]) for r in res] == [
        ("planner", "cases", "2"),
        ("random", "cases", "2"),
    ]
    assert "| planner | cases | 2 |" in (out / "results.md").read_text()
    assert (out / "trajectories_cases.png").stat().st_size > 1000
    assert (out / "rates.png").is_file()


def test_each_case_starts_from_its_start_and_a_folder_is_its_own_family(tmp_path):
    folder = tmp_path / "my_lot"
    folder.mkdir()
    for src in (LOT1, CASE1):
        shutil.copy(src, folder / src.name)
    (folder / "notes.txt").write_text("not a case")
    [cs] = case_sets([folder])
    assert cs.label == "my_lot" and cs.names() == ["Case1.csv", "Lot_1.csv"]  # sorted, csv only
    got = evaluate(["random"], [], [], cases=[folder], case_seed=10)
    assert [(r.family, r.scenario, r.seed) for r in got] == [
        ("my_lot", "Case1.csv", 10),
        ("my_lot", "Lot_1.csv", 11),
    ]
    for r in got:
        assert r.outcome in ("collision", "timeout") and r.states is not None
        file_case = load_case(folder / r.scenario)  # the file's own frame
        local = load_scenario(folder / r.scenario)  # the env's frame: start at the origin
        start = r.states[0]
        np.testing.assert_allclose(start, local.start.state, atol=1e-12)
        np.testing.assert_allclose(start[:2] + local.origin, file_case.start.pose[:2], atol=1e-6)
        assert start[2] == pytest.approx(file_case.start.theta)
        assert start[3] == 0.0 and start[4] == 0.0  # at rest
        assert r.steps > 0


def test_case_set_labels_names_and_clashes():
    [tp] = case_sets(["tpcap"])  # a shipped set by name
    assert (
        tp.label == "tpcap"
        and len(tp.cases) == 20
        and tp.names()[:2]
        == [
            "Case1.csv",
            "Case2.csv",
        ]
    )
    [li] = case_sets(["liom"])
    assert li.label == "liom" and len(li.cases) == 115
    # a folder named like a family of the same evaluation, or twice, gets its own label
    labels = [c.label for c in case_sets([benchmark_dir("tpcap")] * 2, taken=["tpcap"])]
    assert labels == ["tpcap-cases", "tpcap-cases-2"]
    with pytest.raises(ValueError, match="must differ"):
        evaluate(["random"], ["tpcap"], [0], cases=case_sets(["tpcap"]))


def test_bad_case_paths_exit_2_naming_the_file(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    garbage = tmp_path / "garbage.csv"
    garbage.write_text("0,0,0,1,1,0,1,4,zz\n")
    short = tmp_path / "short.csv"
    short.write_text("0,0,0,5,0,0,1,4,1,1,2,1\n")  # 4 vertices announced, 1 given
    cases = [
        (str(tmp_path / "nonesuch.csv"), "does not exist"),
        (str(tmp_path / "no_folder" / "x.csv"), "does not exist"),
        (str(empty), "holds no .csv files"),
        (str(garbage), "is not a number"),
        (str(short), "vertex counts"),
    ]
    for path, why in cases:
        assert ev.main(["--cases", str(CASE1), path, "--no-progress"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1, err
        assert why in err and path.split("/")[-1] in err, err
    assert ev.main(["--no-progress"]) == 2
    assert "--family, --cases or both" in capsys.readouterr().err
    assert ev.main(["--family", "parallel", "--no-progress"]) == 2
    assert "--family needs --episodes" in capsys.readouterr().err


# ------------------------------------------------------------------- --max-episode-steps
def test_max_episode_steps_cuts_every_episode(tmp_path):
    assert make_env(RandomPolicy(), "parallel").spec.max_episode_steps == 600  # registration
    assert make_env(RandomPolicy(), "parallel", max_episode_steps=5).spec.max_episode_steps == 5
    out = tmp_path / "eval"
    rc = ev.main(
        ["--policy", "random", "--family", "parallel", "--episodes", "1", "--difficulty", "0",
         "--max-episode-steps", "5", "--out", str(out), "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    eps = {e["policy"]: e for e in _csv(out / "episodes.csv")}
    for pol in ("random", "planner"):  # neither parks (nor hits anything) in 0.5 s
        assert eps[pol]["outcome"] == "timeout"
        assert int(eps[pol]["steps"]) == 5
        assert float(eps[pol]["episode_time"]) == pytest.approx(0.5)
    assert ev.main(["--family", "parallel", "--episodes", "1", "--max-episode-steps", "0"]) == 2


# ------------------------------------------------------------------------------ report
def test_wilson_interval_against_hand_computed_values():
    # 8 of 10, z = 1.96: centre (0.8 + 1.96^2/20) / (1 + 1.96^2/10) = 0.716738,
    # half-width 1.96 sqrt(0.016 + 1.96^2/400) / 1.38416 = 0.226581
    lo, hi = report.wilson_interval(8, 10)
    assert lo == pytest.approx(0.490157, abs=1e-6)
    assert hi == pytest.approx(0.943319, abs=1e-6)
    # 0 of 10: [0, z^2 / (n + z^2)] = [0, 3.8416 / 13.8416]
    lo, hi = report.wilson_interval(0, 10)
    assert lo == pytest.approx(0.0, abs=1e-12) and hi == pytest.approx(0.277540, abs=1e-6)
    with pytest.raises(ValueError):
        report.wilson_interval(11, 10)


def test_report_columns_per_difficulty_case_sets_and_optional_rows(tmp_path, capsys):
    folder = tmp_path / "ood"
    folder.mkdir()
    shutil.copy(CASE1, folder / CASE1.name)
    run = tmp_path / "run"
    run.mkdir()
    (run / "eval.csv").write_text("timesteps,success_rate,mean_reward\n1000,0.1,-3\n2000,0.5,-1\n")
    out = tmp_path / "rep"
    rc = report.main(
        ["--out", str(out), "--episodes", "1", "--seed", "3", "--families", "angled",
         "--difficulties", "0.5", "0.9", "--cases-sets", str(folder), "--bc", "", "--dagger", "",
         "--rl", "no_such_shipped_rl", "--rl-curve", str(run), "--workers", "1",
         "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    text = (out / "report.md").read_text()
    head = "| policy | angled d=0.5 | angled d=0.9 | ood (cases) |"
    assert head in text
    table = text[text.index(head) :].split("\n\n")[0].splitlines()
    assert [line.split("|")[1].strip() for line in table[2:]] == ["planner", "random"]
    assert "rl: left out (no shipped policy 'no_such_shipped_rl'" in text
    assert "![success vs steps" in text and (out / "success_vs_steps.png").stat().st_size > 1000
    summary = json.loads((out / "report.json").read_text())["summary"]
    cells = {(s["policy"], s["family"], s["difficulty"]): s["episodes"] for s in summary}
    assert cells == {
        (p, f, d): 1
        for p in ("planner", "random")
        for f, d in (("angled", 0.5), ("angled", 0.9), ("ood", None))
    }
    res = _csv(out / "results.csv")
    assert {(r["family"], r["difficulty"]) for r in res} == {
        ("angled", "0.5"),
        ("angled", "0.9"),
        ("ood", ""),
    }
    eps = [e for e in _csv(out / "episodes.csv") if e["policy"] == "planner"]
    by = {e["difficulty"]: e for e in eps}
    assert by[""]["scenario"] == "Case1.csv" and by[""]["seed"] == "3"
    # the difficulty reaches the scenes: the same seed draws another angled lot at 0.9
    assert by["0.5"]["seed"] == by["0.9"]["seed"] == "3"
    assert not math.isclose(float(by["0.5"]["path_length"]), float(by["0.9"]["path_length"]))
    for name in ("trajectories_angled_d0.5.png", "trajectories_angled_d0.9.png",
                 "trajectories_ood.png", "success.png", "rates.png"):  # fmt: skip
        assert (out / name).is_file(), name
    assert "angled d=0.9" in capsys.readouterr().out


def test_report_bad_input_names_it(tmp_path):
    base = ["--out", str(tmp_path / "r"), "--episodes", "1", "--bc", "", "--dagger", ""]
    with pytest.raises(SystemExit, match="nonesuch"):
        report.main([*base, "--cases-sets", str(tmp_path / "nonesuch")])
    with pytest.raises(SystemExit, match="no such train_rl folder or model"):
        report.main([*base, "--generalist", str(tmp_path / "missing.zip")])
    with pytest.raises(SystemExit, match="eval.csv"):
        report.main([*base, "--rl-curve", str(tmp_path)])
    with pytest.raises(SystemExit, match=r"difficulties must be in \[0, 1\]"):
        report.main([*base, "--difficulties", "0.5", "1.5"])
    assert not (tmp_path / "r").exists()  # nothing written before the input is good


def test_one_success_curve_reader_and_plotter(tmp_path):
    from tunnelpark_gym.learning import tables

    csv_path = tmp_path / "eval.csv"
    csv_path.write_text(
        "timesteps,success_rate,mean_reward,success_perpendicular,success_parallel,start_radius\n"
        "0,0.0,-40,0.0,0.0,\n2000,0.5,-1,0.25,0.75,2.5\n"
    )
    rows = tables.read_curve_rows(csv_path)
    assert rows[1]["success_parallel"] == 0.75 and math.isnan(rows[0]["start_radius"])
    assert tables.read_curve(csv_path) == [(0.0, 0.0), (2000.0, 0.5)]
    png = tmp_path / "curve.png"
    tables.plot_rl_curve(csv_path, png, "t")  # per-family lines and the return axis
    assert png.stat().st_size > 1000
    bare = tmp_path / "bare.csv"  # the curve of a run without returns still draws
    bare.write_text("timesteps,success_rate\n0,0.1\n")
    tables.plot_rl_curve(bare, tmp_path / "bare.png", "t")
    assert (tmp_path / "bare.png").stat().st_size > 1000
    gap = tmp_path / "gap.csv"
    gap.write_text("timesteps,success_rate\n0,\n")
    with pytest.raises(ValueError, match="gap.csv: a timesteps or success_rate cell is empty"):
        tables.read_curve(gap)
