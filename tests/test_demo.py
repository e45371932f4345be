"""The demo program: plans a TPCAP case, draws it, writes the trajectory, never overwrites."""

import csv

import numpy as np

from experiments import demo
from planners.cases import benchmark_dir, load_case


def test_demo_plans_draws_and_writes_the_case(tmp_path, capsys):
    out = tmp_path / "demo"
    assert demo.main(["--out", str(out), "--stage", "coarse", "--skip-episodes"]) == 0
    assert (out / "case1.png").stat().st_size > 10_000
    with open(out / "case1.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t", "x", "y", "theta", "v", "phi", "a", "omega"]
    data = np.array(rows[1:], float)
    case = load_case(benchmark_dir("tpcap") / "Case1.csv")
    shift = np.asarray(case.origin)
    np.testing.assert_allclose(
        data[0, 1:3], [case.start.x + shift[0], case.start.y + shift[1]], atol=1e-6
    )
    np.testing.assert_allclose(
        data[-1, 1:3], [case.goal.x + shift[0], case.goal.y + shift[1]], atol=1e-6
    )
    assert '"status": "ok"' in capsys.readouterr().out


def test_demo_refuses_an_existing_folder(tmp_path):
    out = tmp_path / "demo"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert demo.main(["--out", str(out), "--stage", "coarse", "--skip-episodes"]) == 2
    assert (out / "keep.txt").read_text() == "mine"
