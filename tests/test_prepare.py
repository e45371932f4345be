"""`python -m planners prepare` and the compiled-solver cache it fills: the structure key (changes
with size, rows, solver, flags and the hashed sources; needs no expression graph), a corrupt or
mismatched library is ignored, prepare compiles / skips / fails cleanly without a compiler, and
a compiled solver gives the uncompiled one's numbers. The compiles use N_fe <= 10 (seconds)."""

import threading
from collections import OrderedDict
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from planners.__main__ import main
from planners.optim import box_constraints, codegen, solve_tunnel_ocp, tunnel_ocp
from planners.prepare import Size, parse_size, prepare
from planners.tunnel_stage import TUNNEL_SOLVER
from tests.test_ocp import VEH, lane_change_case

needs_cc = pytest.mark.skipif(not codegen.compiler_available(), reason="no C compiler")


@pytest.fixture
def cache(monkeypatch, tmp_path):
    """An empty cache folder and an empty per-process solver cache."""
    monkeypatch.setenv("TUNNELPARK_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(tunnel_ocp, "_problems", OrderedDict())
    return codegen.cache_dir()


def _key(n=10, rows=8, mid=0, settings=TUNNEL_SOLVER, ends_free=True):
    tunnel_ocp._problems.clear()
    prob, _ = tunnel_ocp.row_problem(n, rows, settings, ends_free=ends_free, n_mid=mid)
    return prob.library_key()


def test_the_key_changes_with_size_rows_solver_and_flags_not_with_runtime_options(cache):
    base = _key()
    assert base.startswith("s")  # a structure key
    others = {
        "n_fe": _key(n=11),
        "rows": _key(rows=16),
        "midpoint rows": _key(mid=16),
        "ends": _key(ends_free=False),
        "solver": _key(settings=replace(TUNNEL_SOLVER, name="ipopt")),
    }
    assert base not in others.values() and len(set(others.values())) == len(others)
    structure = tunnel_ocp.row_problem(10, 8, TUNNEL_SOLVER)[0]._structure
    assert codegen.structure_key(structure, "fatrop", flags=("-O0",)) != codegen.structure_key(
        structure, "fatrop"
    )
    # tolerances, iteration limits, the initial barrier parameter and the time limit are
    # options given when the library is loaded: the generated code is the same for them all
    for s in (
        replace(TUNNEL_SOLVER, mu_init=1e-3),
        replace(TUNNEL_SOLVER, tol=1e-8, max_iter=7, time_limit=None),
    ):
        assert _key(settings=s) == base


def test_the_key_hashes_the_sources_that_build_the_nlp(cache, monkeypatch, tmp_path):
    src = tmp_path / "rows.py"
    src.write_text("A = 1\n")
    s = ("tunnel_rows", 8, 0, True)
    monkeypatch.setattr(codegen, "_digests", {})
    k1 = codegen.structure_key(s, "fatrop", files=(src,))
    src.write_text("A = 2\n")
    monkeypatch.setattr(codegen, "_digests", {})  # (a process reads each source once)
    assert codegen.structure_key(s, "fatrop", files=(src,)) != k1
    prob = tunnel_ocp.row_problem(10, 8, TUNNEL_SOLVER)[0]
    hashed = {Path(p).name for p in (*codegen.KEY_SOURCES, *prob._structure_files)}
    assert {"stage_problem.py", "kinematics.py", "codegen.py", "tunnel_ocp.py"} <= hashed
    with pytest.raises(TypeError):
        codegen.structure_key((1.5,), "fatrop")


def test_no_graph_is_built_for_the_key_or_without_libraries(cache):
    prob, _ = tunnel_ocp.row_problem(10, 8, replace(TUNNEL_SOLVER, codegen="off"))
    assert prob.graph_built  # "off": the solver over the graph
    tunnel_ocp._problems.clear()
    cache.mkdir(parents=True)
    (cache / "nlp_unrelated.so").write_bytes(b"x")  # some library there: the key is looked up
    prob, _ = tunnel_ocp.row_problem(10, 8, TUNNEL_SOLVER)
    assert not prob.compiled and prob.codegen_message == "no compiled library in the cache"
    twin = prob.with_settings(replace(TUNNEL_SOLVER, mu_init=1e-3))
    assert twin._oracle is prob._oracle  # one graph, built once for both


def test_a_corrupt_library_is_ignored_and_prepare_compiles_it_again(cache, capsys):
    key = _key()
    cache.mkdir(parents=True)
    (cache / f"nlp_{key}.so").write_bytes(b"not a library")
    tunnel_ocp._problems.clear()
    prob, _ = tunnel_ocp.row_problem(10, 8, TUNNEL_SOLVER)
    assert not prob.compiled and prob.solver is not None and "Error" in prob.codegen_message
    start, goal, tun, guess = lane_change_case()
    sol = solve_tunnel_ocp(
        guess, start, goal, box_constraints(tun, 10), VEH, settings=TUNNEL_SOLVER
    )
    assert sol.success and sol.extra["compiled"] is False
    if codegen.compiler_available():
        assert prepare(["10:8"], bytecode=False) == 0
        out = capsys.readouterr().out
        assert "does not load" in out and "compiled in" in out


@needs_cc
def test_prepare_compiles_then_skips_and_a_plan_loads_it_without_a_graph(cache, capsys):
    start, goal, tun, guess = lane_change_case()
    bc = box_constraints(tun, 10)
    plain = solve_tunnel_ocp(guess, start, goal, bc, VEH, settings=TUNNEL_SOLVER)
    assert plain.success and plain.extra["compiled"] is False

    assert main(["prepare", "--sizes", "10:8", "--no-bytecode", "--jobs", "2"]) == 0
    out = capsys.readouterr().out
    assert "[1/1] N_fe 10, 8 rows per node (fatrop): compiled in" in out
    assert list(cache.glob("nlp_s*.so")) and not list(cache.glob("tp_codegen_*"))
    assert main(["prepare", "--sizes", "10:8", "--no-bytecode"]) == 0
    assert "already compiled, skipped" in capsys.readouterr().out

    tunnel_ocp._problems.clear()
    prob, _ = tunnel_ocp.row_problem(10, 8, TUNNEL_SOLVER)
    assert prob.compiled and not prob.graph_built  # loaded by its structure key alone
    twin = prob.with_settings(replace(TUNNEL_SOLVER, mu_init=1e-3))  # the same library
    assert twin.compiled and twin.library == prob.library and not twin.graph_built
    fast = solve_tunnel_ocp(guess, start, goal, bc, VEH, settings=TUNNEL_SOLVER)
    assert fast.success and fast.extra["compiled"] is True
    assert fast.iterations == plain.iterations
    assert abs(fast.tf - plain.tf) <= 1e-9 * plain.tf
    assert np.allclose(fast.trajectory.states, plain.trajectory.states, rtol=0, atol=1e-9)


@needs_cc
def test_a_library_of_other_sizes_under_a_key_is_rejected(cache):
    assert prepare(["3:4"], bytecode=False, echo=lambda s: None) == 0
    (lib,) = cache.glob("nlp_s*.so")
    key = _key()
    lib.rename(cache / f"nlp_{key}.so")  # a stale or copied file under this problem's name
    tunnel_ocp._problems.clear()
    prob, _ = tunnel_ocp.row_problem(10, 8, TUNNEL_SOLVER)
    # (fatrop refuses it at load time; the size check behind it catches any other solver)
    assert not prob.compiled and prob.codegen_message and prob.solver is not None


@needs_cc
def test_a_cancelled_build_leaves_nothing(cache):
    prob, _ = tunnel_ocp.row_problem(10, 8, replace(TUNNEL_SOLVER, codegen="off"))
    build = codegen.LibraryBuild(prob.library_key(), cache)
    build.generate(prob._graph_solver())
    errors = []

    def run():
        try:
            build.build()
        except RuntimeError as exc:
            errors.append(str(exc))

    t = threading.Thread(target=run)
    t.start()
    build.cancel()
    t.join(60)
    build.cleanup()
    assert errors == ["compilation cancelled"]
    assert not list(cache.glob("nlp_*")) and not list(cache.glob("tp_codegen_*"))


def test_prepare_without_a_compiler_is_one_clean_line(cache, monkeypatch, capsys):
    monkeypatch.setenv("CC", "/nonexistent/bin/cc")
    assert main(["prepare", "--no-bytecode"]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: no C compiler")
    assert "/nonexistent/bin/cc" in lines[0]
    assert not cache.exists() or not list(cache.iterdir())


def test_prepare_help_and_bad_options(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["prepare", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--sizes" in out and "--jobs" in out and "C compiler" in out
    assert main(["prepare", "--sizes", "60"]) == 2
    assert main(["prepare", "--jobs", "0"]) == 2
    assert "error:" in capsys.readouterr().err
    assert parse_size("60:8:16") == Size(60, 8, 16) and str(Size(60, 8)) == "60:8"


def test_the_cold_summary_counts_compiled_solves():
    from planners.benchmark_modes import COLD_COLUMNS, compiled_section
    from planners.benchmarking import CaseRow

    rows = [
        CaseRow(
            "f",
            "a",
            "a.csv",
            {"compiled_ocp": 2, "solves_ocp": 2, "compiled_refine": 3, "solves_refine": 4},
        ),
        CaseRow(
            "f",
            "b",
            "b.csv",
            {"compiled_ocp": 1, "solves_ocp": 1, "compiled_refine": 0, "solves_refine": 0},
        ),
        CaseRow("f", "c", "c.csv", {"status": "process_failed"}),
    ]
    text = "\n".join(compiled_section(rows))
    assert "- ocp: 3/3 solves compiled; every solve compiled in 2/2 cases" in text
    assert "- refine: 3/4 solves compiled; every solve compiled in 0/1 cases" in text
    assert {"t_process", "compiled_ocp", "solves_refine"} <= set(COLD_COLUMNS)
