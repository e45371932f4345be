"""Reeds-Shepp paths: exact endpoints, optimality against feasible words, symmetries."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planners.coarse.reeds_shepp import (
    RSPath,
    RSSegment,
    Turn,
    relative_pose,
    rs_batch,
    rs_length,
    rs_length_one,
    rs_paths,
    rs_shortest,
    word_endpoint,
)

R = 3.3
coord = st.floats(-12, 12, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
pose = st.tuples(coord, coord, angle).map(np.array)


def _angle_err(a, b):
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


@settings(max_examples=150, deadline=None)
@given(pose, pose)
def test_every_candidate_reaches_the_goal_exactly(s, g):
    paths = rs_paths(s, g, R)
    assert paths, "CSC words always have a solution"
    for p in paths:
        e = p.end
        assert math.hypot(e[0] - g[0], e[1] - g[1]) < 1e-9
        assert _angle_err(e[2], g[2]) < 1e-9
    assert np.all(np.diff([p.length for p in paths]) >= -1e-9)


@settings(max_examples=60, deadline=None)
@given(pose, pose)
def test_sampled_path_ends_at_goal_with_bounded_spacing(s, g):
    p = rs_shortest(s, g, R)
    poses, dirs, turns, travel = p.sample(0.1)
    assert np.allclose(poses[0], s)
    assert math.hypot(poses[-1, 0] - g[0], poses[-1, 1] - g[1]) < 1e-9
    assert np.all(np.diff(travel) <= 0.1 + 1e-12)
    assert travel[-1] == pytest.approx(p.length, abs=1e-9)
    # consecutive samples are exactly the arc or straight of their segment
    step = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    assert np.all(step <= np.diff(travel) + 1e-9)
    assert set(np.unique(dirs)) <= {-1, 1}
    assert set(np.unique(turns)) <= {-1, 0, 1}


def _random_word(rng, k):
    return [RSSegment(Turn(int(rng.integers(-1, 2))), float(rng.uniform(-7, 7))) for _ in range(k)]


def test_never_longer_than_a_feasible_word():
    rng = np.random.default_rng(7)
    for _ in range(1500):
        segs = _random_word(rng, int(rng.integers(1, 6)))
        s = rng.uniform(-5, 5, 3)
        g = word_endpoint(s, segs, R)
        feasible = sum(abs(x.length) for x in segs)
        assert float(rs_length(s, g, R)) <= feasible + 1e-9


def test_never_longer_than_the_best_of_many_constructed_paths():
    # for one goal, many random 2- and 3-segment words ending nearby are perturbed into exact
    # hits by construction: word + closing CSC. The RS optimum must not exceed any of them.
    rng = np.random.default_rng(3)
    s = np.zeros(3)
    for _ in range(200):
        g = rng.uniform([-8, -8, -math.pi], [8, 8, math.pi])
        best = float(rs_length(s, g, R))
        for _ in range(10):
            head = _random_word(rng, 2)
            mid = word_endpoint(s, head, R)
            tail = float(rs_length(mid, g, R))
            assert best <= sum(abs(x.length) for x in head) + tail + 1e-9


@settings(max_examples=100, deadline=None)
@given(pose, pose, pose)
def test_triangle_inequality(a, b, c):
    ab, bc, ac = (float(rs_length(p, q, R)) for p, q in ((a, b), (b, c), (a, c)))
    assert ac <= ab + bc + 1e-9


@settings(max_examples=100, deadline=None)
@given(pose, pose)
def test_symmetries(s, g):
    d = float(rs_length(s, g, R))
    # reversing the path: the length from g back to s is the same
    assert float(rs_length(g, s, R)) == pytest.approx(d, abs=1e-9)
    # reflection about the x axis
    sr, gr = s * [1, -1, -1], g * [1, -1, -1]
    assert float(rs_length(sr, gr, R)) == pytest.approx(d, abs=1e-9)
    # rigid motion of both ends
    rot = 0.7
    c, sn = math.cos(rot), math.sin(rot)

    def move(p):
        return np.array([c * p[0] - sn * p[1] + 3, sn * p[0] + c * p[1] - 2, p[2] + rot])

    assert float(rs_length(move(s), move(g), R)) == pytest.approx(d, abs=1e-9)


def test_straight_line_is_the_distance():
    for d in (0.5, 3.0, 17.0):
        for th in (0.0, 1.0, -2.5):
            s = np.array([1.0, -2.0, th])
            g = s + [d * math.cos(th), d * math.sin(th), 0.0]
            assert float(rs_length(s, g, R)) == pytest.approx(d, abs=1e-9)
            assert float(rs_length(g, s, R)) == pytest.approx(d, abs=1e-9)  # reversing
            assert rs_shortest(s, g, R).n_cusps == 0


def test_half_turn_is_a_semicircle():
    # (0, 2r, pi) is reached by one left arc of length pi r, and nothing is shorter
    assert float(rs_length(np.zeros(3), [0.0, 2 * R, math.pi], R)) == pytest.approx(math.pi * R)


def test_lengths_scale_with_the_radius():
    rng = np.random.default_rng(1)
    s, g = rng.uniform(-4, 4, (2, 20, 3))
    g[:, 2] = rng.uniform(-3, 3, 20)
    a = rs_length(s, g, 1.0)
    b = rs_length(s * [2, 2, 1], g * [2, 2, 1], 2.0)
    np.testing.assert_allclose(b, 2 * a, atol=1e-9)


def test_scalar_and_vector_forms_agree():
    rng = np.random.default_rng(5)
    S = rng.uniform(-15, 15, (500, 3))
    G = rng.uniform(-15, 15, (500, 3))
    vec = rs_length(S, G, R)
    one = np.array([rs_length_one(a, b, R) for a, b in zip(S, G, strict=True)])
    np.testing.assert_allclose(one, vec, atol=1e-9)
    np.testing.assert_allclose(
        [rs_shortest(a, b, R).length for a, b in zip(S[:50], G[:50], strict=True)],
        vec[:50],
        atol=1e-9,
    )


def test_batch_sampling_matches_single_paths():
    rng = np.random.default_rng(2)
    s = rng.uniform(-3, 3, 3)
    goals = rng.uniform(-8, 8, (4, 3))
    b = rs_batch(s, goals, R)
    valid = np.argwhere(np.all(np.isfinite(b.lengths), axis=2))[:25]
    poses, owner = b.sample_many(valid, 0.1)
    for r, (w, t) in enumerate(valid):
        ref = b.path(w, t).sample(0.1)[0][1:]
        np.testing.assert_allclose(poses[owner == r], ref, atol=1e-9)
        e = b.path(w, t).end
        assert math.hypot(e[0] - goals[t, 0], e[1] - goals[t, 1]) < 1e-9


def test_relative_pose_and_word_integration():
    s = np.array([1.0, 2.0, 0.5])
    q = relative_pose(s, s)
    np.testing.assert_allclose(q, 0.0, atol=1e-12)
    # a full circle comes back
    e = word_endpoint(s, [RSSegment(Turn.L, 2 * math.pi * R)], R)
    np.testing.assert_allclose(e[:2], s[:2], atol=1e-9)
    p = RSPath(tuple(s), (RSSegment(Turn.R, 1.0), RSSegment(Turn.S, -2.0)), R)
    assert p.n_cusps == 1 and p.word == "R+S-" and p.length == pytest.approx(3.0)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="radius"):
        rs_length(np.zeros(3), np.ones(3), 0.0)
    with pytest.raises(ValueError, match="step"):
        rs_shortest(np.zeros(3), np.ones(3), R).sample(-1.0)
    with pytest.raises(ValueError, match="length"):
        RSSegment(Turn.S, float("nan"))
