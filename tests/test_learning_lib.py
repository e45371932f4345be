"""The learning library's frame: light imports, deprecated aliases, the one task runner (local
processes and Ray), interrupted and resumed demonstrations, TOML run settings, the programs."""

from __future__ import annotations

import ast
import json
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tunnelpark_gym.learning import config as C
from tunnelpark_gym.learning.workers import Interrupted, TaskError, TaskPool, run_tasks

ROOT = Path(__file__).resolve().parents[1]
PROGRAMS = ("generate_demos", "evaluate", "train_bc", "train_dagger", "train_rl", "report",
            "demo", "bench_expert", "bench_shield")  # fmt: skip


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )


# ---------------------------------------------------------------------------- imports
def test_importing_the_library_imports_no_torch():
    code = (
        "import sys, tunnelpark_gym.learning as L\n"
        "from tunnelpark_gym.learning import data, model, bc, policy, rollout, workers, "
        "evaluation, plots, demos, dagger, rl, config\n"
        "L.Demonstrations, L.TaskPool, L.run_episode, L.DaggerConfig, L.PolicySpec\n"
        "print(sorted(m for m in ('torch', 'stable_baselines3') if m in sys.modules))"
    )
    res = _python(code)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"


def test_no_experiment_imports_another():
    for path in sorted((ROOT / "experiments").glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                bad = node.level > 0 or (node.module or "").startswith("experiments")
            elif isinstance(node, ast.Import):
                bad = any(a.name.startswith("experiments") for a in node.names)
            else:
                continue
            assert not bad, f"{path.name} imports another experiment (line {node.lineno})"


#: actions of the shipped dagger.zip on the reset observations of parallel seeds 0..3, from the
#: code before the move (GoalZoom at tunnelpark_gym.features)
DAGGER_ACTIONS = np.array(
    [[0.284161, 0.02109579], [-0.08335901, -0.10117907],
     [0.11397806, -0.05941894], [-0.10351109, 0.10925458]], np.float32,
)  # fmt: skip


def test_shipped_dagger_loads_through_the_old_features_path_with_the_same_actions():
    import gymnasium as gym
    from stable_baselines3 import PPO

    from tunnelpark_gym.learning.features import GoalZoom
    from tunnelpark_gym.policies import load_shipped, shipped_path

    env = gym.make("TunnelPark-v0", family="parallel")
    obs = np.array([env.reset(seed=s)[0] for s in range(4)])
    for model in (PPO.load(shipped_path("dagger"), device="cpu"), load_shipped("dagger")):
        assert isinstance(model.policy.features_extractor, GoalZoom)
        got, _ = model.predict(obs, deterministic=True)
        np.testing.assert_allclose(got, DAGGER_ACTIONS, atol=1e-5)


@pytest.mark.parametrize(
    "old, new",
    [
        ("tunnelpark_gym.features", "tunnelpark_gym.learning.features"),
        ("tunnelpark_gym.labeller", "tunnelpark_gym.learning.labeller"),
        ("experiments.policies", "tunnelpark_gym.learning.policy"),
        ("experiments.rollout", "tunnelpark_gym.learning.rollout"),
        ("experiments.workers", "tunnelpark_gym.learning.workers"),
        ("experiments.learning", "tunnelpark_gym.learning"),
    ],
)
def test_old_module_paths_warn_and_give_the_new_names(old, new):
    code = (
        "import warnings, importlib\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        f"    old = importlib.import_module({old!r})\n"
        "print(any(issubclass(x.category, DeprecationWarning) for x in w))\n"
        f"new = importlib.import_module({new!r})\n"
        "names = [n for n in getattr(old, '__all__', []) if hasattr(new, n)]\n"
        "print(bool(names) and all(getattr(old, n) is getattr(new, n) for n in names))"
    )
    res = _python(code)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["True", "True"]


# ---------------------------------------------------------------------------- task runner
class _Counter:
    """A worker state that counts its tasks (to see that it is kept warm)."""

    def __init__(self, tag):
        self.tag = tag
        self.pid = os.getpid()
        self.n = 0


def _count_init(tag):
    return _Counter(tag)


def _square(state: _Counter, x):
    state.n += 1
    if x == 3:
        raise RuntimeError("three is bad")
    if x == 5:
        os._exit(7)  # the worker dies without a word
    return x * x, state.pid, state.n


def test_local_pool_keeps_order_reports_failures_and_stays_warm():
    with TaskPool(_count_init, ("t",), workers=2) as pool:
        out = pool.map(_square, [0, 1, 2, 3, 4, 5, 6])
        assert [o[0] for o in out if not isinstance(o, TaskError)] == [0, 1, 4, 16, 36]
        assert "three is bad" in out[3].message and "died (exit code 7)" in out[5].message
        pids = {o[1] for o in out if not isinstance(o, TaskError)}
        again = pool.map(_square, [7, 8])
        assert {o[1] for o in again} <= pids | {p.proc.pid for p in pool._procs}
        assert max(o[2] for o in again) >= 2  # a worker's state counted earlier tasks too
    here = run_tasks(_square, [0, 1, 2], _count_init, ("t",), workers=1)
    assert [o[2] for o in here] == [1, 2, 3]  # one state in this process


def test_ray_actors_use_every_cpu_and_keep_their_state():
    ray = pytest.importorskip("ray")
    from ray import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # Ray workers lack tests/
    with TaskPool(_count_init, ("r",), workers=None, backend="ray") as pool:
        out = pool.map(_square, [0, 1, 2, 4, 6, 7, 8, 9])
        cpus = int(ray.cluster_resources().get("CPU", 1))
        assert pool.workers == cpus
        assert [o[0] for o in out] == [0, 1, 4, 16, 36, 49, 64, 81]
        assert len({o[1] for o in out}) == min(cpus, 8)  # one process per actor
        assert sum(o[2] for o in out) > len(out) - 1 or cpus >= 8  # states reused
        bad = pool.map(_square, [3])
        assert isinstance(bad[0], TaskError) and "three is bad" in bad[0].message


def _slow(state, x):
    time.sleep(0.4)
    return x


def test_sigint_stops_the_pool_and_keeps_what_finished():
    timer = threading.Timer(1.5, lambda: os.kill(os.getpid(), signal.SIGINT))
    with TaskPool(_count_init, ("s",), workers=2) as pool:
        timer.start()
        with pytest.raises(Interrupted) as info:
            pool.map(_slow, list(range(40)))
    timer.cancel()
    done = info.value.done
    assert 0 < len(done) < 40 and all(done[i] == i for i in done)
    assert info.value.signum == signal.SIGINT


# ---------------------------------------------------------------------------- demos: stop, resume
def _wait_for_progress(proc: subprocess.Popen, done: int, total: int, timeout: float) -> str:
    """Read the progress bar on stderr until at least ``done`` of ``total`` episodes are
    reported (the bar may jump over a count)."""
    import re

    buf = ""
    pattern = re.compile(rf" (\d+)/{total} ")
    t0 = time.time()
    while time.time() - t0 < timeout:
        ch = proc.stderr.read(1)
        if not ch:
            break
        buf += ch
        if ch == " " and any(
            done <= int(k) < total for k in pattern.findall(buf[-200:].replace("|", " "))
        ):
            return buf
    raise AssertionError(f"no {done}/{total} progress within {timeout} s: {buf[-500:]}")


def test_generate_demos_stops_on_sigint_keeps_a_dataset_and_resumes(tmp_path):
    from tunnelpark_gym.learning.demos import load_demos

    out = tmp_path / "d"
    cmd = [sys.executable, "-m", "experiments.generate_demos", "--family", "angled",
           "--episodes", "12", "--seed", "10", "--difficulty", "0", "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True)  # fmt: skip
    try:
        _wait_for_progress(proc, 2, 12, timeout=240)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    ds = load_demos(out)
    first = [int(m["seed"]) for m in ds.storage.get_episode_metadata(ds.episode_indices)]
    assert len(first) >= 2 and first == sorted(set(first))
    assert "Traceback" not in err and "resume with" in err.strip().splitlines()[-1]
    res = subprocess.run(
        [sys.executable, "-m", "experiments.generate_demos", "--resume", "--out", str(out),
         "--no-progress"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    ds = load_demos(out)
    seeds = [int(m["seed"]) for m in ds.storage.get_episode_metadata(ds.episode_indices)]
    assert seeds == list(range(10, 22)) and set(first) <= set(seeds)
    assert "kept 12 of 12" in res.stdout


def test_sigterm_writes_what_finished_with_one_line_and_no_traceback(tmp_path):
    from tunnelpark_gym.learning.demos import load_demos

    out = tmp_path / "t"
    cmd = [sys.executable, "-m", "experiments.generate_demos", "--family", "angled",
           "--episodes", "50", "--seed", "10", "--difficulty", "0", "--out", str(out),
           "--workers", "2"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True)  # fmt: skip
    try:
        _wait_for_progress(proc, 1, 50, timeout=240)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    last = err.strip().splitlines()[-1]
    assert "Traceback" not in err and last.startswith("interrupted (SIGTERM): kept"), err
    report = json.loads((out / "report.json").read_text())
    ds = load_demos(out)
    assert ds.total_episodes == report["kept"] >= 1 and report["interrupted"] == "SIGTERM"
    assert report["remaining"] == 50 - len(report["episodes"]) > 0


# ---------------------------------------------------------------------------- TOML settings
def _parser():
    from experiments import train_dagger

    return train_dagger.build_parser()


def test_config_file_sets_defaults_and_flags_override(tmp_path):
    f = tmp_path / "run.toml"
    f.write_text('out = "o"\nrounds = 3\nnet-arch = [64, 32]\n[expert]\nspeed-cap = 1.5\n')
    args = C.parse_args(_parser(), ["--config", str(f), "--rounds", "4"])
    assert (args.out, args.rounds, args.net_arch, args.speed_cap) == ("o", 4, [64, 32], 1.5)
    from experiments import generate_demos

    g = tmp_path / "g.toml"
    g.write_text('family = "angled"\nepisodes = 3\nout = "x"\nplan_margins = [0.1, 0]\n')
    a = C.parse_args(generate_demos.build_parser(), ["--config", str(g)])  # required: in file
    assert (a.family, a.episodes, a.out, a.plan_margins) == ("angled", 3, Path("x"), [0.1, 0.0])


@pytest.mark.parametrize(
    "text, match",
    [
        ("roundz = 3\n", "unknown setting 'roundz'"),
        ("[expert]\nrounds = 3\n", "expert.rounds: unknown setting"),
        ("[nope]\nrounds = 3\n", r"unknown table \[nope\]"),
        ('rounds = "3"\n', "rounds must be an integer"),
        ("rounds = 2.5\n", "rounds must be an integer"),
        ('labels = "oracle"\n', "labels must be one of"),
        ("from-scratch = 1\n", "from-scratch must be true or false"),
        ("out = [1\n", "not valid TOML"),
    ],
)
def test_bad_config_files_name_the_key(tmp_path, text, match):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ValueError, match=match):
        C.parse_args(_parser(), ["--config", str(f), "--out", "o"])


def test_resolved_settings_read_back_to_the_same_run(tmp_path):
    parser = _parser()
    argv = ["--out", "o", "--family", "parallel", "--plan-margins", "0.2", "0",
            "--coarse-margins", "--goal-zoom", "0.5", "--labels", "restart"]  # fmt: skip
    for extra in ([], ["--lidar-conv", "8", "16"]):  # list options empty (default) and set
        args = C.parse_args(parser, argv + extra)
        path = C.write_settings(tmp_path / "settings.toml", parser, args, note="a note")
        again = C.parse_args(_parser(), ["--config", str(path)])
        for k, v in vars(args).items():
            if k not in ("config", "settings_from"):
                assert getattr(again, k) == v, k
        path.unlink()


@pytest.mark.parametrize("name, program", [("bc", "train_bc"), ("dagger", "train_dagger")])
def test_example_configs_reproduce_the_shipped_commands(name, program):
    import importlib
    import json

    mod = importlib.import_module(f"experiments.{program}")
    meta = json.loads((ROOT / "tunnelpark_gym" / "policies" / f"{name}.json").read_text())
    flags = shlex.split(meta["command"])[3:]
    want = vars(C.parse_args(mod.build_parser(), flags))
    cfg = ROOT / "experiments" / "configs" / f"{program}.toml"
    got = vars(C.parse_args(mod.build_parser(), ["--config", str(cfg)]))
    for k in ("config", "settings_from"):
        want.pop(k)
        got.pop(k)
    assert got == want


def test_every_example_config_parses():
    import importlib

    for cfg in sorted((ROOT / "experiments" / "configs").glob("*.toml")):
        mod = importlib.import_module(f"experiments.{cfg.stem}")
        args = C.parse_args(mod.build_parser(), ["--config", str(cfg)])
        assert args.out


# ---------------------------------------------------------------------------- programs
@pytest.mark.parametrize("program", PROGRAMS)
def test_every_program_has_help(program):
    res = subprocess.run(
        [sys.executable, "-m", f"experiments.{program}", "--help"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 0 and "usage:" in res.stdout, res.stderr


# ---------------------------------------------------------------------------- DAgger: stop
class _StoppingCollector:
    """A collector whose rollouts are stopped by a signal (as Ctrl-C in round 1 would)."""

    def run(self, tasks, learner_path=None, rng_seed=0, progress=True, desc=""):
        raise Interrupted({}, signal.SIGINT)


def test_dagger_stopped_in_a_round_keeps_the_rounds_before(tmp_path):
    from tunnelpark_gym.learning import BCConfig, Demonstrations, PolicySpec
    from tunnelpark_gym.learning.dagger import DaggerConfig, DaggerInterrupted, run_dagger

    rng = np.random.default_rng(0)
    n = 60
    demos = Demonstrations(
        rng.normal(size=(n, 70)), rng.uniform(-1, 1, (n, 2)), np.repeat(np.arange(6), 10),
        {k: 2_000_000 + k for k in range(6)},
    )  # fmt: skip
    cfg = DaggerConfig(
        families=("parallel",), rounds=2, episodes_per_round=2, epochs=1, seed=1,
        bc=BCConfig(epochs=1, batch_size=32, seed=1), policy=PolicySpec((8,)),
    )  # fmt: skip
    out = tmp_path / "dg"
    with pytest.raises(DaggerInterrupted) as info:
        run_dagger(cfg, out, _StoppingCollector(), demos, progress=False)
    assert info.value.last_round == 0 and info.value.signum == signal.SIGINT
    for name in ("round_00.zip", "data.npz", "rounds.csv", "dagger.json"):
        assert (out / name).is_file(), name
    assert Demonstrations.load(out / "data.npz").n_episodes == 6
    assert not (out / "final.zip").exists()


def _wrapped_stop():
    """What a Ctrl-C inside a compiled call looks like: a SystemError caused by the stop."""
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt as stop:
        raise SystemError("CPUDispatcher(...) returned a result with an exception set") from stop


def test_a_stop_inside_compiled_code_stays_a_stop_not_a_task_error():
    from planners.interrupts import reraise_interrupt
    from tunnelpark_gym.learning import workers

    with pytest.raises(SystemError) as caught:
        _wrapped_stop()
    with pytest.raises(KeyboardInterrupt):
        reraise_interrupt(caught.value)
    assert reraise_interrupt(ValueError("an ordinary failure")) is None

    def task(state, payload):
        _wrapped_stop()

    with pytest.raises(KeyboardInterrupt):
        workers._call(task, None, 0)
    err = workers._call(lambda s, p: 1 / 0, None, 0)
    assert isinstance(err, workers.TaskError) and "ZeroDivisionError" in err.message


def test_a_rounds_record_names_the_rollouts_that_raised():
    """An errored rollout is counted and its message kept for dagger.json (not only a count)."""
    from tunnelpark_gym.learning.dagger import RoundStats, _record_stats
    from tunnelpark_gym.learning.rollout import _error_record

    recs = [_error_record(17, "lot", "ValueError: boom"), _error_record(18, "parallel", "")]
    st = _record_stats(RoundStats(round=1, beta=0.5), recs, ("lot", "parallel"))
    assert st.errors == 1 and st.episodes == 2
    assert st.error_messages == ["seed 17 (lot): ValueError: boom"]
