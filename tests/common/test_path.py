"""The reference path (common/path.py), on hand-computed geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.path import Path, make_path

L_PATH = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)]  # an L: along x, then up


@pytest.fixture
def lpath():
    return Path.from_points(L_PATH)


def test_arc_length(lpath):
    np.testing.assert_allclose(lpath.s, [0.0, 1.0, 2.0])
    assert lpath.length == 2.0
    np.testing.assert_array_equal(lpath.start, [0, 0])
    np.testing.assert_array_equal(lpath.end, [1, 1])
    assert lpath.heading_at_start() == 0.0


@pytest.mark.parametrize(
    "p, d",
    [
        ((0.5, 0.2), 0.2),  # above the first segment
        ((0.5, -0.3), 0.3),  # below it
        ((2.0, 0.5), 1.0),  # right of the second segment
        ((0.7, 0.6), 0.3),  # inside the L: 0.3 from x = 1, 0.6 from y = 0
        ((1.3, -0.4), 0.5),  # beyond the corner: to the vertex (1, 0), 3-4-5
        ((-0.3, 0.4), 0.5),  # before the start: to (0, 0)
        ((1.6, 1.8), 1.0),  # beyond the end: to (1, 1), 0.6-0.8-1
        ((1.0, 0.25), 0.0),  # on the path
    ],
)
def test_distance_by_hand(lpath, p, d):
    assert lpath.distance(np.array(p))[0] == pytest.approx(d, abs=1e-12)


def test_distance_is_vectorised(lpath):
    pts = np.array([(0.5, 0.2), (2.0, 0.5), (1.3, -0.4)])
    np.testing.assert_allclose(lpath.distance(pts), [0.2, 1.0, 0.5], atol=1e-12)


def test_project_without_window(lpath):
    assert lpath.project(np.array([0.5, 0.2])) == pytest.approx(0.5)
    assert lpath.project(np.array([1.2, 0.7])) == pytest.approx(1.7)
    assert lpath.project(np.array([-1.0, 0.0])) == pytest.approx(0.0)
    assert lpath.project(np.array([1.0, 3.0])) == pytest.approx(2.0)


def test_project_with_windows(lpath):
    p = np.array([0.9, 0.9])  # nearest overall: (1, 0.9) on the second side, s = 1.9
    assert lpath.project(p) == pytest.approx(1.9)
    # Window [0, 0.5]: only the first half of the first side; nearest is its end (0.5, 0).
    assert lpath.project(p, 0.0, 0.5) == pytest.approx(0.5)
    # Window [0.2, 1.4]: (1, 0.4) at s = 1.4 (distance 0.51) beats (0.9, 0) (0.9).
    assert lpath.project(p, 0.2, 1.4) == pytest.approx(1.4)
    q = np.array([0.5, 0.2])
    assert lpath.project(q, 1.5) == pytest.approx(1.5)  # clamped to the window start
    assert lpath.project(q, 0.0, 10.0) == pytest.approx(0.5)  # s_max beyond the end is fine


def test_project_window_stops_a_closed_path_from_jumping_to_its_end():
    sq = make_path("square", 1.0)  # starts and ends at (0, 0)
    near_start = np.array([0.05, 0.01])
    assert sq.project(near_start, 0.0, 0.3) == pytest.approx(0.05)
    near_end = np.array([-0.05, 0.01])
    assert sq.project(near_end, sq.length - 0.3, sq.length) == pytest.approx(sq.length - 0.05)


def test_point_at(lpath):
    np.testing.assert_allclose(lpath.point_at(0.0), [0, 0])
    np.testing.assert_allclose(lpath.point_at(0.25), [0.25, 0])
    np.testing.assert_allclose(lpath.point_at(1.0), [1, 0])
    np.testing.assert_allclose(lpath.point_at(1.5), [1, 0.5])
    np.testing.assert_allclose(lpath.point_at(2.0), [1, 1])
    # Beyond the end: on the extension of the last segment ...
    np.testing.assert_allclose(lpath.point_at(2.5), [1, 1.5])
    np.testing.assert_allclose(lpath.point_at(3.2), [1, 2.2])
    # ... or the end itself when asked not to extend.
    np.testing.assert_allclose(lpath.point_at(2.5, extend=False), [1, 1])


def _turns(path):
    d = np.diff(path.points, axis=0)
    ang = np.arctan2(d[:, 1], d[:, 0])
    return np.degrees((np.diff(ang) + math.pi) % (2 * math.pi) - math.pi)


def test_square_has_four_left_right_angles_and_closes():
    sq = make_path("square", 0.48)
    np.testing.assert_allclose(_turns(sq), [90, 90, 90, 90], atol=1e-9)
    np.testing.assert_allclose(np.diff(sq.s), [0.24, 0.48, 0.48, 0.48, 0.24], atol=1e-12)
    assert sq.length == pytest.approx(4 * 0.48)
    np.testing.assert_allclose(sq.start, sq.end)
    assert sq.heading_at_start() == 0.0


def test_staircase_has_four_alternating_right_angles():
    st = make_path("staircase", 0.3, origin=(1.0, -2.0))
    np.testing.assert_allclose(_turns(st), [90, -90, 90, -90], atol=1e-9)
    np.testing.assert_allclose(np.diff(st.s), [0.3] * 5, atol=1e-12)
    np.testing.assert_allclose(st.start, [1.0, -2.0])
    np.testing.assert_allclose(st.end, [1.9, -1.4])


def test_origin_shifts_the_square():
    a = make_path("square", 0.5)
    b = make_path("square", 0.5, origin=(2.0, 3.0))
    np.testing.assert_allclose(b.points - a.points, np.tile([2.0, 3.0], (len(a.points), 1)))


@pytest.mark.parametrize(
    "pts",
    [
        [(0, 0)],  # one point
        [],  # none
        [(0, 0, 0), (1, 1, 1)],  # not 2-D points
        [(0, 0), (0, 0), (1, 0)],  # repeated point
        [(0, 0), (math.nan, 1.0)],  # not finite
        [(0, 0), (math.inf, 1.0)],
    ],
)
def test_bad_points_raise(pts):
    with pytest.raises(ValueError):
        Path.from_points(pts)


@pytest.mark.parametrize("kind, size", [("square", 0.0), ("square", -1.0), ("circle", 1.0),
                                        ("square", math.nan)])
def test_bad_make_path_raises(kind, size):
    with pytest.raises(ValueError):
        make_path(kind, size)
