"""Path exposure on hand-made straight legs and sampled trajectories."""

import numpy as np
import pytest

from planner.core import exposure

pytestmark = pytest.mark.unit


def step_field(p):
    """3 for x > 0.5, else 0."""
    p = np.asarray(p, dtype=float)
    return np.where(p[..., 0] > 0.5, 3.0, 0.0)


def test_a_leg_half_over_a_hot_step():
    # 1 domain unit = 100 m, 10 m/s: the leg is 100 m and 10 s, half of it above.
    e = exposure.polyline(step_field, np.array([[0.0, 0.2], [1.0, 0.2]]), 1.0, 100.0, 10.0)
    assert e.distance == pytest.approx(100.0)
    assert e.time_above_s == pytest.approx(5.0, abs=0.01)
    assert e.path_exposure == pytest.approx(15.0, abs=0.03)


def test_legs_add_and_cold_legs_expose_nothing():
    legs = np.array([[0.1, 0.0], [0.1, 1.0], [0.9, 1.0], [0.9, 0.0]])
    e = exposure.polyline(step_field, legs, 1.0, 200.0, 10.0)
    assert e.distance == pytest.approx(3 * 1.0 * 200.0 - 0.2 * 200.0)
    # Only the last leg (x = 0.9, 1 unit = 20 s) and the right part of the middle one.
    assert e.time_above_s == pytest.approx(20.0 + 0.4 * 20.0, abs=0.02)
    cold = exposure.polyline(step_field, legs[:2], 1.0, 200.0, 10.0)
    assert cold.path_exposure == 0.0 and cold.time_above_s == 0.0


def test_a_linear_field_integrates_exactly():
    g = lambda p: 2.0 * np.asarray(p)[..., 0]  # noqa: E731
    # Over x in [0.5, 1] g > 1; int_{0.5}^{1} 2x dx = 0.75 units of (field x unit).
    e = exposure.polyline(g, np.array([[0.0, 0.0], [1.0, 0.0]]), 1.0, 1.0, 1.0)
    assert e.path_exposure == pytest.approx(0.75, abs=1e-3)


def test_a_sampled_trajectory_matches_the_straight_leg():
    t = np.linspace(0.0, 10.0, 2001)
    x, y = t / 10.0, np.full_like(t, 0.2)
    e = exposure.trajectory(step_field, t, x, y, 1.0, 100.0)
    assert e.distance == pytest.approx(100.0)
    assert e.time_above_s == pytest.approx(5.0, abs=0.01)
    assert e.path_exposure == pytest.approx(15.0, abs=0.03)
    # Hovering in the hot half: time passes, no distance.
    h = exposure.trajectory(step_field, np.array([0.0, 4.0]), np.array([0.8, 0.8]),
                            np.array([0.5, 0.5]), 1.0, 100.0)
    assert h.distance == 0.0 and h.time_above_s == 4.0 and h.path_exposure == 12.0


def test_degenerate_inputs():
    assert exposure.polyline(step_field, np.zeros((1, 2)), 1.0, 1.0, 1.0) == exposure.Exposure()
    assert exposure.trajectory(step_field, [0.0], [0.9], [0.0], 1.0, 1.0).distance == 0.0


def test_a_domain_in_metres_is_sampled_as_finely_as_the_unit_square():
    # The same flight, on the unit square (1 unit = 400 m) and on a 400 x 300 m survey
    # area (1 unit = 1 m): the same pieces, so the same figures from as many readings of g.
    asked: list[int] = []

    def counted(scale: float):
        def g(p):
            asked.append(np.asarray(p).shape[0])
            return step_field(np.asarray(p) / scale)
        return g

    legs = np.array([[0.1, 0.1], [0.9, 0.6], [0.2, 0.7]])
    unit = exposure.polyline(counted(1.0), legs, 1.0, 400.0, 10.0,
                             exposure.leg_step((0.0, 1.0, 0.0, 0.75)))
    metres = exposure.polyline(counted(400.0), legs * 400.0, 1.0, 1.0, 10.0,
                               exposure.leg_step((0.0, 400.0, 0.0, 300.0)))
    assert asked[0] == asked[1] < 2000
    for a, b in zip(unit.as_dict().values(), metres.as_dict().values(), strict=True):
        assert a == pytest.approx(b, rel=1e-9)
