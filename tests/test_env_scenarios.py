"""Scenario families: valid by construction over many seeds, the difficulty knob, the files."""

import gymnasium as gym
import numpy as np
import pytest

import tunnelpark_gym  # noqa: F401  (registers the ids)
from planners.cases import benchmark_dir, list_cases
from planners.geometry import ObstacleMap
from planners.vehicle import VehicleParams
from tunnelpark_gym.scenarios import (
    FAMILIES,
    GENERATED_FAMILIES,
    GOAL_CLEARANCE,
    START_CLEARANCE,
    load_scenario,
    public_cases,
    sample_scenario,
)

VEH = VehicleParams()


@pytest.mark.parametrize("family", GENERATED_FAMILIES)
@pytest.mark.parametrize("difficulty", [0.0, 0.5, 1.0])
def test_generated_families_have_free_start_and_goal(family, difficulty):
    rng = np.random.default_rng(100 * GENERATED_FAMILIES.index(family) + int(10 * difficulty))
    for _ in range(40):
        scen = sample_scenario(family, rng, difficulty, VEH)
        omap = ObstacleMap(scen)
        start, goal = scen.start.pose[None], scen.goal.pose[None]
        assert not omap.collides(start, VEH, START_CLEARANCE - 1e-9)[0], scen.name
        assert not omap.collides(goal, VEH, GOAL_CLEARANCE - 1e-9)[0], scen.name
        assert scen.name.startswith(family)
        assert scen.start.v == 0.0 and scen.start.phi == 0.0
        # the goal is a real parking task: not where the car starts
        assert np.hypot(*(scen.goal.pose[:2] - scen.start.pose[:2])) > 2.0


def _gap_along_x(scen, y_lo, y_hi):
    """Free length around x = goal centre between obstacles overlapping the band [y_lo, y_hi]."""
    cx = scen.goal.x + VEH.centre_offset
    left, right = -np.inf, np.inf
    for p in scen.obstacles:
        if p[:, 1].max() <= y_lo or p[:, 1].min() >= y_hi or np.ptp(p[:, 0]) > 20:
            continue  # not in the band, or the kerb
        if p[:, 0].min() >= cx:
            right = min(right, p[:, 0].min())
        elif p[:, 0].max() <= cx:
            left = max(left, p[:, 0].max())
    return right - left


def test_parallel_slots_at_default_difficulty_are_realistic_but_roomy():
    rng = np.random.default_rng(11)
    for _ in range(30):
        scen = sample_scenario("parallel", rng, 0.5, VEH)
        gap = _gap_along_x(scen, 0.3, 2.0)
        assert 1.3 * VEH.length <= gap <= 1.7 * VEH.length, scen.name


def test_difficulty_tightens_the_slots():
    def mean_gap(d):
        rng = np.random.default_rng(5)
        return np.mean(
            [_gap_along_x(sample_scenario("parallel", rng, d, VEH), 0.3, 2.0) for _ in range(10)]
        )

    assert mean_gap(0.0) > mean_gap(0.5) > mean_gap(1.0)

    def n_obstacles(d):
        rng = np.random.default_rng(5)
        return np.mean([len(sample_scenario("cluttered", rng, d, VEH).obstacles) for _ in range(5)])

    assert n_obstacles(0.0) < n_obstacles(0.5) < n_obstacles(1.0)
    assert n_obstacles(0.5) == 5  # as the LIOM set


def test_perpendicular_has_both_entries_and_cluttered_is_40_by_40():
    rng = np.random.default_rng(2)
    kinds = {sample_scenario("perpendicular", rng).name.split(":")[1] for _ in range(30)}
    assert kinds == {"reverse", "forward"}
    scen = sample_scenario("cluttered", rng)
    assert scen.region == (-20.0, -20.0, 20.0, 20.0)


def test_same_generator_state_same_scenario():
    for family in FAMILIES:
        a = sample_scenario(family, np.random.default_rng(42))
        b = sample_scenario(family, np.random.default_rng(42))
        assert a.name == b.name
        assert len(a.obstacles) == len(b.obstacles)
        for pa, pb in zip(a.obstacles, b.obstacles, strict=True):
            np.testing.assert_array_equal(pa, pb)
        np.testing.assert_array_equal(a.start.state, b.start.state)


@pytest.mark.parametrize(
    ("family", "folder", "n"), [("tpcap", "tpcap", 20), ("liom", "liom115", 115)]
)
def test_public_families_are_the_shipped_files_in_a_local_frame(family, folder, n):
    assert len(public_cases(family)) == n == len(list_cases(benchmark_dir(folder)))
    rng = np.random.default_rng(0)
    names = set()
    for _ in range(10):
        scen = sample_scenario(family, rng)
        names.add(scen.name)
        assert (scen.start.x, scen.start.y) == (0.0, 0.0)
        omap = ObstacleMap(scen)
        assert not omap.collides(np.array([scen.start.pose, scen.goal.pose]), VEH).any()
    assert len(names) > 3
    first = load_scenario(public_cases(family)[0])
    assert first.origin != (0.0, 0.0) or first.start.x == 0.0


def test_bad_arguments_raise():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="'diagonal'"):
        sample_scenario("diagonal", rng)
    with pytest.raises(ValueError, match="difficulty"):
        sample_scenario("parallel", rng, 1.5)
    with pytest.raises(ValueError, match="Generator"):
        sample_scenario("parallel", 3)
    with pytest.raises(ValueError, match="does not exist"):
        load_scenario("/no/such/case.csv")


# (family, seed, name, start x y theta, goal x y theta, obstacles, coordinate sum, |.| sum) of
# sample_scenario(family, np.random.default_rng(seed)) as the generators drew them before they
# were made faster: a seed must keep giving the same scene (the shipped figures depend on it)
# fmt: off
_SCENES = [
    ("perpendicular", 0, "perpendicular:reverse:bay=3.02m:aisle=7.08m", -7.26699, 3.53104, -0.163699, -0.0, -4.0655, 1.570796, 4, -41.115355, 162.648569),
    ("perpendicular", 1, "perpendicular:forward:bay=2.99m:aisle=7.58m", -8.131782, 3.311506, 0.058288, -0.0, -1.2345, -1.570796, 6, -2.150352, 241.554074),
    ("perpendicular", 2, "perpendicular:reverse:bay=2.94m:aisle=7.10m", 5.267948, 2.95689, 2.942867, -0.0, -4.0655, 1.570796, 19, 304.933925, 1102.856494),
    ("perpendicular", 3, "perpendicular:reverse:bay=2.90m:aisle=7.06m", -9.289037, 3.329508, 0.168571, -0.0, -4.0655, 1.570796, 15, 151.275643, 778.690151),
    ("perpendicular", 4, "perpendicular:forward:bay=3.09m:aisle=7.26m", 6.113435, 3.412081, 3.089974, -0.0, -1.2345, -1.570796, 21, 384.346977, 1517.390246),
    ("perpendicular", 5, "perpendicular:forward:bay=3.06m:aisle=7.47m", -7.530187, 3.568001, 0.072137, -0.0, -1.2345, -1.570796, 15, 38.837129, 930.494978),
    ("perpendicular", 6, "perpendicular:forward:bay=3.00m:aisle=7.14m", -5.191721, 3.604744, 0.148897, -0.0, -1.2345, -1.570796, 8, -158.755862, 398.136699),
    ("perpendicular", 7, "perpendicular:forward:bay=3.02m:aisle=7.54m", 9.242277, 4.008862, 3.173854, -0.0, -1.2345, -1.570796, 14, 208.166772, 873.896122),
    ("parallel", 0, "parallel:slot=6.97m:road=5.37m", 3.765598, 4.393059, -0.06305, -1.4155, 1.271, 0.0, 11, 318.759304, 788.240859),
    ("parallel", 1, "parallel:slot=6.92m:road=5.75m", 4.622283, 3.93338, -0.068254, -1.4155, 1.271, 0.0, 16, 428.862056, 1167.341143),
    ("parallel", 2, "parallel:slot=6.82m:road=5.39m", -8.185441, 4.499808, -0.104883, -1.4155, 1.271, 0.0, 16, 179.592249, 1119.476726),
    ("parallel", 3, "parallel:slot=6.74m:road=5.36m", 8.40883, 3.780348, 0.080707, -1.4155, 1.271, 0.0, 8, 75.036273, 541.53194),
    ("parallel", 4, "parallel:slot=7.10m:road=5.51m", 4.291837, 4.382849, -0.090282, -1.4155, 1.271, 0.0, 8, 83.412438, 544.177912),
    ("parallel", 5, "parallel:slot=7.04m:road=5.67m", 7.269553, 4.009724, 0.043878, -1.4155, 1.271, 0.0, 12, 241.883829, 771.918282),
    ("parallel", 6, "parallel:slot=6.93m:road=5.41m", 6.631686, 4.220408, -0.066509, -1.4155, 1.271, 0.0, 8, -11.670802, 538.427427),
    ("parallel", 7, "parallel:slot=6.97m:road=5.72m", -8.457643, 4.04939, -0.052549, -1.4155, 1.271, 0.0, 14, 304.869386, 1050.489104),
    ("angled", 0, "angled:alpha=55deg:bay=2.94m:aisle=5.72m", -11.319536, 3.062332, 0.004466, 1.323536, -1.859262, -0.952154, 7, 151.660007, 387.433355),
    ("angled", 1, "angled:alpha=53deg:bay=3.09m:aisle=5.79m", -10.128906, 3.374063, -0.153049, 1.461884, -1.917423, -0.919393, 11, 29.720696, 733.741267),
    ("angled", 2, "angled:alpha=49deg:bay=2.95m:aisle=6.19m", -10.256082, 3.237523, -0.073753, 1.655778, -1.899672, -0.853888, 17, 478.029626, 1142.435911),
    ("angled", 3, "angled:alpha=46deg:bay=2.94m:aisle=6.18m", -7.879526, 2.697016, 0.093741, 1.823366, -1.907026, -0.807821, 19, 384.880827, 1412.497541),
    ("angled", 4, "angled:alpha=59deg:bay=2.99m:aisle=6.29m", -11.013198, 3.387328, 0.067594, 1.091828, -1.827628, -1.03229, 15, 316.718056, 1037.30601),
    ("angled", 5, "angled:alpha=57deg:bay=3.06m:aisle=6.01m", -10.51364, 2.922276, -0.103875, 1.208925, -1.866929, -0.996147, 14, 119.79301, 787.748904),
    ("angled", 6, "angled:alpha=53deg:bay=2.96m:aisle=5.92m", -8.211925, 3.190993, 0.045809, 1.409779, -1.875771, -0.926289, 6, -104.248231, 261.77765),
    ("angled", 7, "angled:alpha=54deg:bay=3.08m:aisle=6.17m", -5.585239, 2.999237, -0.035604, 1.360823, -1.899126, -0.949048, 18, 536.413215, 1296.675757),
    ("cluttered", 0, "cluttered:obstacles=5", 14.902529, -9.57618, -1.889755, 14.993589, 10.104489, -1.516901, 5, -29.714904, 304.242571),
    ("cluttered", 1, "cluttered:obstacles=5", -8.15153, -12.774714, -1.424112, -2.093172, 10.078092, -0.984923, 5, -61.76022, 401.022282),
    ("cluttered", 2, "cluttered:obstacles=5", -6.549152, -14.558549, 1.389689, 8.389537, -4.468663, 0.331012, 5, 58.287192, 329.965758),
    ("cluttered", 3, "cluttered:obstacles=5", -13.069666, -11.511891, -0.026917, 10.78734, 13.34085, 0.650046, 5, -42.972599, 329.452199),
    ("cluttered", 4, "cluttered:obstacles=5", -0.541091, -15.904318, 2.714737, 10.769722, -6.466325, 0.360539, 5, 5.809296, 396.391419),
    ("cluttered", 5, "cluttered:obstacles=5", -3.613237, -9.922112, -2.521084, 1.373198, 13.817612, 1.781986, 5, 50.365792, 396.50271),
    ("cluttered", 6, "cluttered:obstacles=5", 1.038362, 12.730089, -1.192612, -13.453146, -0.316921, -2.089219, 5, -18.145732, 302.642574),
    ("cluttered", 7, "cluttered:obstacles=5", -8.810829, -0.243334, 2.209527, 4.413396, 9.754783, 1.476939, 5, 3.554799, 320.665238),
    ("mixed", 0, "cluttered:obstacles=5", -14.199212, 8.969844, -1.989531, 10.544185, -3.337111, -1.282229, 5, 1.483959, 388.230026),
    ("mixed", 1, "parallel:slot=7.10m:road=5.30m", -10.27511, 3.854777, 0.032046, -1.4155, 1.271, 0.0, 8, 79.74324, 548.277588),
    ("mixed", 2, "cluttered:obstacles=5", -11.201533, -7.97474, -1.654193, -4.468663, 5.118312, 2.635254, 5, 4.99323, 343.656184),
    ("mixed", 3, "cluttered:obstacles=5", -5.828799, -13.069666, -2.277745, 13.34085, -10.35467, -0.026917, 5, 18.361006, 310.599817),
    ("mixed", 4, "angled:alpha=53deg:bay=3.09m:aisle=5.75m", -7.644989, 3.225462, -0.029625, 1.463576, -1.919126, -0.919263, 15, 138.1759, 978.010272),
    ("mixed", 5, "angled:alpha=57deg:bay=3.00m:aisle=5.87m", -11.11272, 2.55529, 0.010487, 1.1958, -1.849778, -0.996917, 17, 328.735451, 1252.267111),
    ("mixed", 6, "parallel:slot=6.85m:road=5.43m", 7.661139, 3.887455, -0.064625, -1.4155, 1.271, 0.0, 15, 267.792461, 1140.722906),
    ("mixed", 7, "cluttered:obstacles=5", 4.453471, 7.892013, 2.944041, -15.544091, 15.195017, -0.677322, 5, 116.145405, 381.122244),
]
# fmt: on


@pytest.mark.parametrize("row", _SCENES, ids=lambda r: f"{r[0]}-{r[1]}")
def test_a_seed_gives_the_same_scene_as_before(row):
    family, seed, name, *poses, n_obs, total, total_abs = row
    scen = sample_scenario(family, np.random.default_rng(seed), 0.5)
    assert scen.name == name and len(scen.obstacles) == n_obs
    np.testing.assert_allclose([*scen.start.pose, *scen.goal.pose], poses, rtol=0, atol=2e-6)
    obs = np.concatenate(scen.obstacles)
    assert abs(obs.sum() - total) < 1e-5 and abs(np.abs(obs).sum() - total_abs) < 1e-5


@pytest.mark.parametrize("family", GENERATED_FAMILIES)
def test_generated_scenarios_are_what_the_public_constructor_makes(family):
    """The generators build their scenarios without re-validation: the result must be the
    one the validating constructor gives (read-only float arrays, float tuples)."""
    from planners.datatypes import Scenario

    rng = np.random.default_rng(7)
    for _ in range(10):
        scen = sample_scenario(family, rng, 0.5)
        again = Scenario(scen.start, scen.goal, scen.obstacles, scen.region, scen.name)
        assert again.region == scen.region and again.origin == scen.origin
        assert all(type(v) is float for v in scen.region + scen.origin)
        assert len(again.obstacles) == len(scen.obstacles)
        for a, b in zip(scen.obstacles, again.obstacles, strict=True):
            assert a.dtype == np.float64 and a.ndim == 2 and a.shape[1] == 2
            assert not a.flags.writeable
            np.testing.assert_array_equal(a, b)


def test_the_compiled_and_the_obstacle_map_footprint_tests_agree():
    """``_footprints_collide`` (compiled where numba is there) against ObstacleMap."""
    from tunnelpark_gym.scenarios import _footprints_collide

    rng = np.random.default_rng(3)
    for family in GENERATED_FAMILIES + ("tpcap", "liom"):
        scen = sample_scenario(family, rng, 0.5)
        centre = np.array([scen.goal.x, scen.goal.y])
        poses = np.column_stack(
            [centre + rng.normal(0.0, 3.0, (200, 2)), rng.uniform(-np.pi, np.pi, 200)]
        )
        margins = rng.uniform(0.0, 1.0, 200)
        extents = np.array([VEH.body_box(m) for m in margins])
        expected = ObstacleMap(scen).rects_collide(poses, extents)
        got = _footprints_collide(scen, poses, VEH, margins)
        assert 0 < expected.sum() < len(poses), family  # both outcomes are exercised
        np.testing.assert_array_equal(got, expected, err_msg=family)


def test_lot_family_draws_dense_seeded_lots_in_a_world_frame():
    from tunnelpark_gym.scenarios import FAMILIES, check_scenario

    assert "lot" in FAMILIES
    a = sample_scenario("lot", np.random.default_rng(5), 0.9)
    b = sample_scenario("lot", np.random.default_rng(5), 0.9)
    assert a.name == b.name and len(a.obstacles) == len(b.obstacles) >= 20
    assert all(np.array_equal(p, q) for p, q in zip(a.obstacles, b.obstacles, strict=True))
    check_scenario(a, VehicleParams(), margin=0.05)
    easy = sample_scenario("lot", np.random.default_rng(5), 0.0)
    assert len(easy.obstacles) <= len(a.obstacles)
    env = gym.make("TunnelPark-v0", family="lot")
    obs, _ = env.reset(seed=2)
    assert obs.shape == env.observation_space.shape and np.isfinite(obs).all()
