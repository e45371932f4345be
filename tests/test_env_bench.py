"""The benchmark program runs, and says how to install highway-env when it is missing."""

import sys

import pytest

from experiments import bench_env


def test_bench_env_runs_small(capsys):
    argv = ["--steps", "60", "--resets", "2", "--rays", "16", "--no-vector", "--native-sizes"]
    assert bench_env.main(argv) == 0
    out = capsys.readouterr().out
    assert "steps/s total" in out and "reset perpendicular" in out


def test_bench_env_native_table_has_the_ratio(capsys):
    argv = ["--steps", "64", "--resets", "1", "--rays", "8", "--no-vector", "--native-sizes", "1",
            "4", "--native-steps", "5", "--native-warmup", "2", "--scene-workers", "0"]  # fmt: skip
    assert bench_env.main(argv) == 0
    out = capsys.readouterr().out
    assert "native batch" in out and "vs single" in out and "load average" in out
    rows = [line.split() for line in out.splitlines() if line.strip().startswith(("1 ", "4 "))]
    assert [r[0] for r in rows] == ["1", "4"] and all(r[-1].endswith("x") for r in rows)


def test_vs_highway_without_highway_env_names_the_fix(monkeypatch):
    monkeypatch.setitem(sys.modules, "highway_env", None)  # import fails
    with pytest.raises(SystemExit, match="pip install highway-env"):
        bench_env.main(["--steps", "10", "--vs-highway", "--no-vector", "--native-sizes"])


def test_bad_arguments_fail_with_usage():
    with pytest.raises(SystemExit):
        bench_env.main(["--steps", "0"])
