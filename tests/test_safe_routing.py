"""Routing for `safe`: the leg check, detours round a planted unsafe blob, and ordering."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from planner.core import routing

pytestmark = pytest.mark.unit

EXTENT = (0.0, 1.0, 0.0, 1.0)


def blob(n=50, centre=(0.5, 0.5), r=0.2):
    xs = np.linspace(0, 1, n)
    gx, gy = np.meshgrid(xs, xs)
    return (gx - centre[0]) ** 2 + (gy - centre[1]) ** 2 < r**2


def route_points(mask, a, b):
    via = routing.detour(mask, EXTENT, a, b)
    return via, np.vstack([a, via, b])


def test_leg_check():
    U = blob()
    assert routing.leg_crosses(U, EXTENT, np.array([0.1, 0.5]), np.array([0.9, 0.5]))
    assert not routing.leg_crosses(U, EXTENT, np.array([0.1, 0.9]), np.array([0.9, 0.9]))
    assert not routing.leg_crosses(np.zeros((50, 50), bool), EXTENT, np.zeros(2), np.ones(2))


def test_a_leg_across_a_blob_is_routed_round_it_inside_the_domain():
    U = blob()
    a, b = np.array([0.1, 0.5]), np.array([0.9, 0.5])
    via, route = route_points(U, a, b)
    assert 1 <= len(via) <= 6  # pulled tight into a few legs, not a staircase of cells
    assert np.all(route >= 0.0) and np.all(route <= 1.0)
    for p, q in zip(route[:-1], route[1:], strict=True):
        assert not routing.leg_crosses(U, EXTENT, p, q)
    # Round the blob, not a wide berth: about half its circumference plus the approach.
    length = routing.path_length(a, route[1:])
    assert 0.8 < length < 1.3


def test_a_route_into_a_wall_crosses_it_where_it_is_thinnest():
    U = np.zeros((40, 40), dtype=bool)
    U[:, 18:22] = True  # a wall from edge to edge, 4 cells thick
    U[10:30, 14:26] = True  # thicker in the middle
    a, b = np.array([0.1, 0.5]), np.array([0.9, 0.5])
    via, route = route_points(U, a, b)
    assert len(via) >= 1
    ys = np.linspace(0, 1, 40)
    crossing = [p[1] for p in route if 14 / 39 <= p[0] <= 26 / 39]
    assert all(c < ys[10] or c > ys[29] for c in crossing)


def test_no_detour_when_the_straight_leg_is_clear():
    U = blob()
    assert len(routing.detour(U, EXTENT, np.array([0.1, 0.9]), np.array([0.9, 0.9]))) == 0


def test_fine_grids_are_routed_on_a_coarse_copy():
    U = blob(n=300)
    a, b = np.array([0.1, 0.5]), np.array([0.9, 0.5])
    _, route = route_points(U, a, b)
    for p, q in zip(route[:-1], route[1:], strict=True):
        assert not routing.leg_crosses(U, EXTENT, p, q)


points = arrays(np.float64, st.tuples(st.integers(1, 25), st.just(2)),
                elements=st.floats(0, 1, allow_nan=False))


@settings(max_examples=60, deadline=None)
@given(points, st.tuples(st.floats(0, 1), st.floats(0, 1)), st.randoms(use_true_random=False))
def test_two_opt_never_lengthens_a_path(pts, start, rnd):
    start = np.array(start)
    init = np.arange(len(pts))
    rnd.shuffle(init)
    out = routing.two_opt(start, pts, init)
    assert sorted(out.tolist()) == list(range(len(pts)))
    assert routing.path_length(start, pts[out]) <= routing.path_length(start, pts[init]) + 1e-9


@settings(max_examples=30, deadline=None)
@given(points, st.tuples(st.floats(0, 1), st.floats(0, 1)))
def test_order_is_a_permutation_no_longer_than_nearest_neighbour(pts, start):
    start = np.array(start)
    nn = routing.nearest_neighbour(start, pts)
    out = routing.order(start, pts)
    assert sorted(out.tolist()) == list(range(len(pts)))
    assert routing.path_length(start, pts[out]) <= routing.path_length(start, pts[nn]) + 1e-9


def test_two_opt_untangles_a_crossing():
    pts = np.array([[1.0, 1.0], [1.0, 0.0], [2.0, 1.0], [2.0, 0.0]])
    out = routing.two_opt(np.array([0.0, 0.0]), pts, np.array([0, 1, 2, 3]))
    assert routing.path_length([0, 0], pts[out]) < routing.path_length([0, 0], pts)
