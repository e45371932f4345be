"""The compiled scene generators (tunnelpark_gym.vector.scenes) give the numpy generators' scenes.

Same seed -> the same scene bit for bit (start, goal, region, name, every obstacle vertex) and
the generator left in the same state, for every generated family and "mixed", at several
difficulties, with the default check and with a caller's check; the vector env's array draws
give the same scenes as the single env. Skipped where numba is not installed.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from planners.vehicle import VehicleParams
from tunnelpark_gym import scenarios
from tunnelpark_gym.vector import kernels

pytestmark = pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="numba is not installed")

FAMILIES = (*scenarios.GENERATED_FAMILIES, "mixed")
VEH = VehicleParams()


def _scenes():
    from tunnelpark_gym.vector import scenes

    return scenes


def assert_same_scene(a, b, frozen=True):
    assert a.name == b.name
    assert a.region == b.region
    assert a.start == b.start and a.goal == b.goal
    assert a.origin == b.origin
    assert len(a.obstacles) == len(b.obstacles)
    for p, q in zip(a.obstacles, b.obstacles, strict=True):
        assert p.shape == q.shape and p.dtype == q.dtype
        assert p.tobytes() == q.tobytes()  # bit for bit
        assert not frozen or not (p.flags.writeable or q.flags.writeable)


def assert_same_state(r1, r2):
    def flat(state):
        if isinstance(state, dict):
            return {k: flat(v) for k, v in state.items()}
        return state.tolist() if isinstance(state, np.ndarray) else state

    assert flat(r1.bit_generator.state) == flat(r2.bit_generator.state)


def test_float_functions_match_numpy_here():
    assert _scenes().EXACT  # else the compiled generators are not used at all


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("difficulty", [0.0, 0.5, 1.0])
def test_same_scenes_and_generator_state_as_numpy(family, difficulty):
    scenes = _scenes()
    for seed in range(60):
        r_np, r_nb = np.random.default_rng(seed), np.random.default_rng(seed)
        for _ in range(2):  # the second draw starts where the first left the generator
            ref = scenarios._sample_numpy(family, r_np, difficulty, VEH, None)
            got = scenes.sample(family, r_nb, difficulty, VEH)
            assert_same_scene(ref, got)
        assert_same_state(r_np, r_nb)


@pytest.mark.parametrize("family", FAMILIES)
def test_same_scenes_with_a_callers_check(family):
    """The caller's check (here one that also rejects every other scene) runs on each draw."""
    scenes = _scenes()
    calls = {"np": 0, "nb": 0}

    def picky(key):
        def check(scen, vehicle):
            calls[key] += 1
            return calls[key] % 2 == 0 and scenarios._valid(scen, vehicle)

        return check

    for seed in range(25):
        r_np, r_nb = np.random.default_rng(seed), np.random.default_rng(seed)
        ref = scenarios._sample_numpy(family, r_np, 0.5, VEH, picky("np"))
        got = scenes.sample(family, r_nb, 0.5, VEH, picky("nb"))
        assert_same_scene(ref, got)
        assert_same_state(r_np, r_nb)
    assert calls["np"] == calls["nb"]
    assert calls["np"] > 0 or family == "cluttered"


def test_other_numpy_bit_generators_and_other_vehicles():
    scenes = _scenes()
    wide = VehicleParams(width=2.3, wheelbase=3.4, front_hang=1.1)
    for bitgen in (np.random.MT19937, np.random.Philox, np.random.SFC64, np.random.PCG64DXSM):
        for seed in range(8):
            r_np, r_nb = np.random.Generator(bitgen(seed)), np.random.Generator(bitgen(seed))
            assert scenes.supported(r_nb)
            for fam in FAMILIES:
                for veh in (VEH, wide):
                    ref = scenarios._sample_numpy(fam, r_np, 0.3, veh, None)
                    assert_same_scene(ref, scenes.sample(fam, r_nb, 0.3, veh))
            assert_same_state(r_np, r_nb)


def test_sample_scenario_uses_the_compiled_generators():
    rng = np.random.default_rng(3)
    assert scenarios._compiled("mixed", rng) and not scenarios._compiled("tpcap", rng)
    ref = scenarios._sample_numpy("mixed", np.random.default_rng(3), 0.5, VEH, None)
    assert_same_scene(ref, scenarios.sample_scenario("mixed", rng, 0.5))


def test_draw_arrays_are_the_scenes_edges():
    """A draw's edge arrays are what the vector kernel gets from the Scenario itself."""
    from tunnelpark_gym.vector import ahead

    scenes = _scenes()
    rng = np.random.default_rng(11)
    for _ in range(40):
        ok, meta, verts, starts, edges, owner = scenes.draw(scenes.MIXED, rng, 0.5, VEH)
        assert ok
        scen = scenes.scenario(meta, verts, starts)
        ahead._ARRAYS.clear()
        e2, o2, region = ahead.scene_arrays(scen)
        assert edges.tobytes() == e2.tobytes()
        assert np.array_equal(owner, o2)
        assert tuple(region) == scen.region


def test_vector_env_draws_the_single_envs_scenes():
    import gymnasium as gym

    import tunnelpark_gym  # noqa: F401  (registers the envs)

    venv = gym.make_vec("tunnelpark_gym:TunnelPark-v0", num_envs=3, family="mixed")
    venv.reset(seed=5)
    singles = [gym.make("tunnelpark_gym:TunnelPark-v0", family="mixed") for _ in range(3)]
    for i, env in enumerate(singles):
        env.reset(seed=5 + i)
        assert_same_scene(env.unwrapped.scenario, venv.scenarios[i])
    assert venv.scenarios[0] is venv.scenarios[0]  # built once, then kept
    clone = pickle.loads(pickle.dumps(venv))
    assert_same_scene(clone.scenarios[1], venv.scenarios[1], frozen=False)  # (pickle)
    obs, *_ = venv.reset(options={"scenario": venv.scenarios[2]})
    assert obs.shape[0] == 3
    venv.close()
    for env in singles:
        env.close()
