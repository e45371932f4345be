"""The project as an installed package: a wheel built from the source tree, installed into a
temporary folder and used from outside the source tree, has everything the code loads at run
time (the benchmark cases, the shipped policies) — issue 16 item 7.

The wheel is built from a copy of the packaged sources (so that a stale ``build/`` in the
working tree cannot leak into it) with ``pip wheel --no-deps --no-build-isolation`` (the
venv's setuptools, from the ``dev`` extra: no network), installed with
``pip install --no-deps --target``. The installed copy runs under ``python -S`` with
``PYTHONPATH=TARGET:SITE_PACKAGES``: without the site machinery the editable install's
``.pth`` finder (which points at this source tree) never loads, and every check asserts that
the project's modules came from the target folder.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from planners import cases

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("planners", "tunnelpark_gym", "experiments")
# what the build reads besides the packages (MANIFEST.in only if the project has one)
BUILD_FILES = ("pyproject.toml", "README.md", "MANIFEST.in", "LICENSE")
BUILD_TIMEOUT = 180
RUN_TIMEOUT = 240


def _run(cmd, timeout, **kw):
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)
    assert proc.returncode == 0, (
        f"{' '.join(map(str, cmd))} exited {proc.returncode}\n"
        f"stdout:\n{proc.stdout[-4000:]}\nstderr:\n{proc.stderr[-4000:]}"
    )
    return proc


def _pip(*args):
    """``python -m pip ARGS`` offline: no version check, no prompts."""
    env = {**os.environ, "PIP_DISABLE_PIP_VERSION_CHECK": "1", "PIP_NO_INPUT": "1"}
    return _run([sys.executable, "-m", "pip", *args], BUILD_TIMEOUT, env=env)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel built from a copy of the project's packaged sources."""
    src = tmp_path_factory.mktemp("src")
    for name in BUILD_FILES:
        if (ROOT / name).is_file():
            shutil.copy2(ROOT / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, src / pkg, ignore=ignore)
    out = tmp_path_factory.mktemp("wheel")
    _pip("wheel", "--no-deps", "--no-build-isolation", "-q", "--wheel-dir", str(out), str(src))
    (whl,) = out.glob("tunnelpark-*.whl")
    return whl


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory):
    """(target folder, environment, outside cwd) of the wheel installed with ``--target``."""
    target = tmp_path_factory.mktemp("site")
    _pip("install", "--no-deps", "--no-index", "-q", "--target", str(target), str(wheel))
    site = [sysconfig.get_paths()[k] for k in ("purelib", "platlib")]
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env["PYTHONPATH"] = os.pathsep.join([str(target), *dict.fromkeys(site)])
    env["MPLBACKEND"] = "Agg"
    cwd = tmp_path_factory.mktemp("elsewhere")
    return target, env, cwd


def _python(installed, *args, timeout=RUN_TIMEOUT):
    """Run the venv's python without site (no editable .pth) on the installed wheel."""
    target, env, cwd = installed
    return _run([sys.executable, "-S", *args], timeout, env=env, cwd=cwd)


def _from_target(target: Path) -> str:
    """Python source asserting that every project module imported so far came from ``target``."""
    return (
        "import sys\n"
        f"_pkgs, _target = {set(PACKAGES)!r}, {str(target)!r}\n"
        "_bad = sorted(\n"
        "    f'{n}: {m.__file__}' for n, m in list(sys.modules.items())\n"
        "    if n.split('.')[0] in _pkgs and getattr(m, '__file__', None)\n"
        "    and not m.__file__.startswith(_target)\n"
        ")\n"
        "assert not _bad, 'project modules loaded from outside the wheel: ' + ', '.join(_bad)\n"
    )


def test_wheel_holds_every_data_file_the_code_loads(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    data = [p for p in (ROOT / "planners" / "data").rglob("*") if p.is_file()]
    assert len(data) >= 135 + 3  # 20 TPCAP + 115 LIOM cases and their SOURCE notes
    missing = [
        str(p.relative_to(ROOT)) for p in data if p.relative_to(ROOT).as_posix() not in names
    ]
    assert not missing, f"{len(missing)} data files not in the wheel, e.g. {missing[:5]}"
    policies = ROOT / "tunnelpark_gym" / "policies"
    shipped = [p for p in policies.iterdir() if p.is_file() and p.suffix != ".pyc"]
    missing = [p.name for p in shipped if f"tunnelpark_gym/policies/{p.name}" not in names]
    assert not missing, f"shipped policy files not in the wheel: {missing}"
    configs = sorted((ROOT / "experiments" / "configs").glob("*.toml"))
    missing = [p.name for p in configs if f"experiments/configs/{p.name}" not in names]
    assert not missing, f"experiment configs not in the wheel: {missing}"
    assert not any(n.startswith("tests/") for n in names)


def test_installed_env_makes_resets_and_steps_every_family(installed):
    target = installed[0]
    script = f"""
import gymnasium as gym
import numpy as np
import tunnelpark_gym
from tunnelpark_gym.scenarios import FAMILIES
from tunnelpark_gym.policies import SHIPPED, shipped_path

assert tunnelpark_gym.__file__.startswith({str(target)!r}), tunnelpark_gym.__file__
for family in FAMILIES:
    env = gym.make("TunnelPark-v0", family=family)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs), family
    obs, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
    assert np.isfinite(reward), family
    env.close()
    print("ok", family)
for name in SHIPPED:
    p = shipped_path(name)
    assert str(p).startswith({str(target)!r}) and p.is_file() and p.with_suffix(".json").is_file()
{_from_target(target)}
"""
    out = _python(installed, "-c", script).stdout
    from tunnelpark_gym.scenarios import FAMILIES

    assert [line.split()[1] for line in out.splitlines() if line.startswith("ok ")] == list(
        FAMILIES
    )


def test_installed_planner_cli_plans_a_shipped_case(installed):
    target = installed[0]
    case = target / "planners" / "data" / "tpcap" / "Case1.csv"
    assert case.is_file()
    out = _python(installed, "-m", "planners", "plan", str(case), "--json").stdout
    res = json.loads(out.strip().splitlines()[-1])
    assert res["success"] is True, res
    # the module that ran is the installed one
    check = f"import planners.__main__, planners.pipeline\n{_from_target(target)}"
    _python(installed, "-c", check)


def test_installed_evaluate_runs_the_planner_and_a_shipped_policy(installed):
    target, _, cwd = installed
    out = _python(
        installed,
        "-m",
        "experiments.evaluate",
        "--policy",
        "planner",
        "dagger",
        "--family",
        "parallel",
        "--episodes",
        "1",
        "--seed",
        "0",
        "--json",
        "--no-progress",
        "--out",
        str(cwd / "eval"),
    ).stdout
    rows = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    assert sorted(r["policy"] for r in rows) == ["dagger", "planner"], out
    assert all(r["episodes"] == 1 for r in rows), rows
    planner = next(r for r in rows if r["policy"] == "planner")
    assert planner["success_rate"] == 1.0, planner
    assert (cwd / "eval" / "results.csv").is_file()
    _python(installed, "-c", f"import experiments.evaluate\n{_from_target(target)}")


def test_benchmark_dir_names_a_missing_data_folder(monkeypatch, tmp_path):
    assert cases.benchmark_dir("tpcap").is_dir()
    with pytest.raises(ValueError, match="unknown benchmark set 'nope'.*tpcap"):
        cases.benchmark_dir("nope")
    monkeypatch.setattr(cases, "_DATA", tmp_path / "data")
    with pytest.raises(cases.MissingCasesError, match="'liom115' is missing.*pip install"):
        cases.benchmark_dir("liom115")
    # the command-line programs report ValueErrors in one line; callers may catch either
    with pytest.raises(FileNotFoundError):
        cases.benchmark_dir("tpcap")
