"""Relocation out of circles (section III-C), as properties over random inputs."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.core.hotspots import inside_any
from planner.core.relocation import relocate

pytestmark = pytest.mark.unit

LO, HI = np.zeros(2), np.ones(2)
circle = st.tuples(st.floats(0, 1), st.floats(0, 1), st.floats(0.02, 0.15))


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(st.floats(0, 1), st.floats(0, 1)), min_size=1, max_size=30),
    st.lists(circle, min_size=0, max_size=6),
    st.integers(0, 2**32 - 1),
)
def test_relocated_points_are_outside_every_circle_and_inside_the_domain(pts, circles, seed):
    plan = np.array(pts)
    c = np.array(circles).reshape(-1, 3)
    r = relocate(plan, c, LO, HI, np.random.default_rng(seed), max_tries=100)
    assert np.all(r.plan >= LO) and np.all(r.plan <= HI)
    still_inside = inside_any(r.plan, c)
    # Every point is out of all circles, except the counted failures left in place.
    assert still_inside.sum() == r.failed
    np.testing.assert_array_equal(r.plan[still_inside], plan[still_inside])
    # Points outside every circle are not touched.
    outside = ~inside_any(plan, c)
    np.testing.assert_array_equal(r.plan[outside], plan[outside])
    assert not np.any(r.moved & outside)


def test_moves_by_the_radius_along_one_axis():
    c = np.array([[0.5, 0.5, 0.1]])
    r = relocate(np.array([[0.52, 0.5]]), c, LO, HI, np.random.default_rng(0))
    step = np.abs(r.plan[0] - [0.52, 0.5])
    assert r.moved[0]
    assert np.isclose(step.max() % 0.1, 0) or np.isclose(step.max() % 0.1, 0.1)
    assert np.count_nonzero(step > 1e-12) in (1, 2)


def test_reproducible_from_the_seed():
    c = np.array([[0.5, 0.5, 0.2], [0.3, 0.3, 0.1]])
    plan = np.random.default_rng(1).random((20, 2))
    a = relocate(plan, c, LO, HI, np.random.default_rng(9))
    b = relocate(plan, c, LO, HI, np.random.default_rng(9))
    np.testing.assert_array_equal(a.plan, b.plan)


def test_unescapable_point_is_left_and_counted():
    # One circle covering the whole domain: no move stays inside the domain and escapes.
    c = np.array([[0.5, 0.5, 5.0]])
    r = relocate(np.array([[0.5, 0.5]]), c, LO, HI, np.random.default_rng(0), max_tries=10)
    assert r.failed == 1 and not r.moved[0]
    np.testing.assert_array_equal(r.plan, [[0.5, 0.5]])
