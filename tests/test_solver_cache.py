"""The per-process solver cache of the tunnel OCP: a solver of another setting on a cached
structure shares its expression graph and gives the same bits as one built from scratch; no
compiled-library key is computed when the cache folder holds no library; a broken library is
ignored; the numpy helper that keeps numpy.ma out of a plan matches np.unique."""

import subprocess
import sys
from collections import OrderedDict
from dataclasses import replace

import numpy as np
import pytest

from planners._numeric import unique
from planners.optim import SolverSettings, box_constraints, codegen, solve_tunnel_ocp, tunnel_ocp
from planners.optim.stage_problem import StageProblem
from planners.tunnel_stage import TUNNEL_SOLVER
from tests.test_ocp import VEH, lane_change_case

WARM = replace(TUNNEL_SOLVER, mu_init=1e-3)  # the refinement's "regrow" settings


def _solve(settings):
    start, goal, tun, guess = lane_change_case()
    bc = box_constraints(tun, 60)
    return solve_tunnel_ocp(guess, start, goal, bc, VEH, settings=settings)


def _same_bits(a, b):
    assert a.success and b.success
    ta, tb = a.trajectory, b.trajectory
    assert np.array_equal(ta.t, tb.t)
    assert np.array_equal(ta.states, tb.states)
    assert np.array_equal(ta.controls, tb.controls)
    assert a.objective == b.objective and a.iterations == b.iterations


def test_a_second_setting_shares_the_graph_and_gives_the_same_bits(monkeypatch):
    monkeypatch.setattr(tunnel_ocp, "_problems", OrderedDict())
    first, t1 = tunnel_ocp.row_problem(60, 8, TUNNEL_SOLVER)
    twin, t2 = tunnel_ocp.row_problem(60, 8, WARM)
    assert t1 > 0 and t2 > 0 and twin is not first
    assert twin._oracle is first._oracle and twin._nlp is first._nlp  # only the solver built
    assert twin.settings == replace(WARM, time_limit=None)
    assert twin._opts["fatrop"]["mu_init"] == 1e-3 and first._opts["fatrop"]["mu_init"] == 1e-2
    assert tunnel_ocp.row_problem(60, 8, WARM) == (twin, 0.0)
    shared = _solve(WARM)

    monkeypatch.setattr(tunnel_ocp, "_problems", OrderedDict())
    alone, _ = tunnel_ocp.row_problem(60, 8, WARM)  # built from scratch
    assert alone._oracle is not first._oracle
    _same_bits(shared, _solve(WARM))
    # and the solver of the first setting is unchanged by its twin
    monkeypatch.setattr(tunnel_ocp, "_problems", OrderedDict())
    _same_bits(_solve(TUNNEL_SOLVER), _solve(TUNNEL_SOLVER))


def test_with_settings_builds_what_a_fresh_problem_would(monkeypatch):
    monkeypatch.setattr(tunnel_ocp, "_problems", OrderedDict())
    prob, _ = tunnel_ocp.row_problem(20, 8, SolverSettings(name="fatrop"))
    ip = prob.with_settings(SolverSettings(name="ipopt", max_iter=7))
    assert isinstance(ip, StageProblem) and ip.solver is not prob.solver
    assert (ip.nw, ip.ng, ip.np) == (prob.nw, prob.ng, prob.np)
    assert ip._opts["ipopt"]["max_iter"] == 7 and "fatrop" not in ip._opts
    assert ip.build_time > 0 and prob.settings.name == "fatrop"


def test_no_library_key_without_libraries_and_a_broken_library_is_ignored(monkeypatch, tmp_path):
    monkeypatch.setenv("TUNNELPARK_CACHE_DIR", str(tmp_path))
    folder = codegen.cache_dir()
    assert not codegen.has_libraries()
    calls = []
    real_key = codegen.library_key

    def key(*a, **k):
        calls.append(1)
        return real_key(*a, **k)

    monkeypatch.setattr(codegen, "library_key", key)
    monkeypatch.setattr(tunnel_ocp, "_problems", OrderedDict())
    prob, _ = tunnel_ocp.row_problem(10, 8, SolverSettings(name="fatrop"))
    assert calls == [] and not prob.compiled and prob.solver is not None
    assert prob.codegen_message == "no compiled library in the cache"
    # a corrupt library under this problem's key: looked up, fails to load, solver kept
    folder.mkdir(parents=True)
    (folder / f"nlp_{real_key(prob._oracle, 'fatrop')}.so").write_bytes(b"not a library")
    assert codegen.has_libraries()
    solver = prob.solver
    assert not prob.use_compiled()
    assert calls and prob.solver is solver and not prob.compiled and prob.codegen_message


def test_unique_is_np_unique():
    rng = np.random.default_rng(3)
    for t in range(400):
        n = int(rng.integers(0, 40))
        a = [
            rng.integers(-4, 4, n),
            np.round(rng.normal(size=n), 1),
            rng.choice([0.0, -0.0, 1.0, np.inf, -np.inf], n),
            np.where(rng.random(n) < 0.2, np.nan, rng.normal(size=n)),
        ][t % 4]
        u, v = np.unique(a), unique(a)
        assert u.dtype == v.dtype and np.array_equal(u, v, equal_nan=True)
        assert np.array_equal(np.signbit(u), np.signbit(v))
    assert unique(np.array([[3, 1], [1, 2]])).tolist() == [1, 2, 3]


@pytest.mark.parametrize("case", ["tpcap/Case2.csv", "lot/Lot_2.csv"])
def test_a_cold_plan_imports_no_scipy_matplotlib_or_numpy_ma(case):
    code = (
        "import sys\n"
        "from planners.cases import benchmark_dir, load_case\n"
        "from planners.pipeline import plan\n"
        f"folder, name = {case!r}.split('/')\n"
        "r = plan(load_case(benchmark_dir(folder) / name), stage='full')\n"
        "assert r.success, r.message\n"
        "bad = [m for m in ('scipy', 'matplotlib', 'numpy.ma') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
