"""Method `safe`: the unsafe set by the GP's upper bound, nearest-safe moves, and the step."""

import numpy as np
import pytest

from planner.core import safe
from planner.core.agent import AgentConfig, mission, new_agent, step
from planner.core.gp import IncrementalGP
from planner.scenario import grid_points, validate

pytestmark = pytest.mark.unit

EXTENT = (0.0, 1.0, 0.0, 1.0)


def test_unsafe_set_is_the_upper_bound_above_the_threshold():
    mean = np.array([0.0, 0.9, 0.5, 1.2])
    var = np.array([0.0, 0.04, 0.36, 0.0])  # sigma = 0, 0.2, 0.6, 0
    # kappa = 1: bounds 0, 1.1, 1.1, 1.2
    np.testing.assert_array_equal(safe.unsafe_set(mean, var, (2, 2), 1.0, 1.0).ravel(),
                                  [False, True, True, True])
    # kappa = 0 is the paper's eq. 8 map on the mean alone
    np.testing.assert_array_equal(safe.unsafe_set(mean, var, (2, 2), 1.0, 0.0).ravel(),
                                  [False, False, False, True])


def test_unsafe_set_on_a_gp_marks_the_unvisited_prior_by_kappa():
    pts = grid_points((0, 1), (0, 1), 21)
    gp = IncrementalGP(pts, alpha=1.0, beta=0.1)
    gp.add(np.array([0.5, 0.5]), -1.5)  # a cold reading in the middle
    far, mid = 0, 10 * 21 + 10
    # Unvisited: sigma = alpha = 1, so the bound is kappa; near the reading it is low.
    U2 = safe.unsafe_set(gp.mean, gp.var, (21, 21), 1.0, 2.0).ravel()
    U05 = safe.unsafe_set(gp.mean, gp.var, (21, 21), 1.0, 0.5).ravel()
    assert U2[far] and not U2[mid]
    assert not U05[far] and not U05[mid]
    hot = IncrementalGP(pts, alpha=1.0, beta=0.1)
    hot.add(np.array([0.5, 0.5]), 1.8)
    assert safe.unsafe_set(hot.mean, hot.var, (21, 21), 1.0, 0.5).ravel()[mid]


def test_nearest_safe_moves_only_unsafe_points_to_the_closest_safe_cell():
    U = np.zeros((11, 11), dtype=bool)
    U[3:8, 2:9] = True  # rows = y in [0.3, 0.7], cols = x in [0.2, 0.8]
    pts = np.array([[0.5, 0.35], [0.25, 0.5], [0.9, 0.9], [0.5, 0.6]])
    m = safe.nearest_safe(pts, U, EXTENT)
    np.testing.assert_array_equal(m.moved, [True, True, False, True])
    np.testing.assert_allclose(m.points, [[0.5, 0.2], [0.1, 0.5], [0.9, 0.9], [0.5, 0.8]])
    assert m.failed == 0


def test_with_slack_a_point_goes_to_the_most_uncertain_safe_cell_near_the_edge():
    U = np.zeros((11, 11), dtype=bool)
    U[3:8, 2:9] = True
    pts = np.array([[0.5, 0.35], [0.9, 0.9]])
    var = np.zeros((11, 11))
    var[2, 6] = 0.5   # beside the nearest cell (0.5, 0.2), within 0.1 of it
    var[0, 5] = 0.9   # more uncertain, but 0.35 away: beyond the slack
    m = safe.nearest_safe(pts, U, EXTENT, var, slack=0.1)
    np.testing.assert_allclose(m.points, [[0.6, 0.2], [0.9, 0.9]])
    np.testing.assert_array_equal(m.moved, [True, False])
    # No slack, or equal variances: the nearest cell, as without `var`.
    nearest = safe.nearest_safe(pts, U, EXTENT).points
    np.testing.assert_allclose(safe.nearest_safe(pts, U, EXTENT, var, 0.0).points, nearest)
    np.testing.assert_allclose(
        safe.nearest_safe(pts, U, EXTENT, np.ones((11, 11)), 0.1).points, nearest)


def test_nearest_safe_with_nothing_safe_moves_nothing_and_counts_failures():
    m = safe.nearest_safe(np.array([[0.2, 0.2], [0.7, 0.1]]), np.ones((5, 5), bool), EXTENT)
    assert m.failed == 2 and not m.moved.any()


def _scenario(method, kappa=0.5):
    return validate({
        "scenario": {"agents": 1, "n_trn": 30, "method": method, "seed": 2},
        "domain": {"grid": 30},
        "hotspots": {"kappa": kappa},
        "sharing": {"mode": "none"},
    })


def test_safe_step_keeps_measurements_in_the_plan_and_via_points_in_the_route():
    s = _scenario("safe")
    plan = np.random.default_rng(0).random((30, 2))
    a = new_agent(AgentConfig.from_scenario(s, 1), plan, np.array([0.05, 0.05]))
    # The plan is the same set of points, in a shorter order.
    np.testing.assert_allclose(np.sort(a.plan, axis=0), np.sort(plan, axis=0))
    assert a.order_changes == 1
    g = lambda p: 3.0 * np.exp(-np.sum((np.asarray(p) - 0.5) ** 2) / 0.02)  # noqa: E731
    for _ in range(29):
        r = step(a, a.plan[0], g(a.plan[0]))
        assert r.route == len(a.route)
        if len(a.route):
            assert a.unsafe is not None
        pts, is_meas = mission(a)
        assert len(pts) == len(a.route) + len(a.plan) and is_meas.sum() == len(a.plan)
        assert not is_meas[: len(a.route)].any()
    assert len(a.plan) == 1 and a.gp.n == 29


def test_gp_and_gpht_never_route_or_reorder():
    for method in ("gp", "gpht"):
        s = _scenario(method)
        plan = np.random.default_rng(0).random((30, 2))
        a = new_agent(AgentConfig.from_scenario(s, 1), plan, np.array([0.05, 0.05]))
        np.testing.assert_array_equal(a.plan, plan)
        for _ in range(10):
            r = step(a, a.plan[0], 0.3)
            assert not r.reordered and r.route == 0 and len(a.route) == 0
        assert a.order_changes == 0 and a.intent is None
