"""Scenario families: valid by construction over many seeds, the difficulty knob, the files."""

import numpy as np
import pytest

from planners.geometry import ObstacleMap
from planners.cases import benchmark_dir, list_cases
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
