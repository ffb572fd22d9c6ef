"""A survey area's hard limits in the core, for every method: no planned point on a
forbidden cell (a zone grown by a margin), no leg of the flown path or of the uploaded
mission over a zone, whatever the field and the zones (hypothesis draws both)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.core import nofly, routing
from planner.core.agent import AgentConfig, mission, new_agent, step
from planner.scenario import validate

pytestmark = pytest.mark.unit

METHODS = ("gp", "gpht", "safe", "safe-noroute", "gpht+tour")
N = 40  # grid nodes a side
STEPS = 25


def _scenario(method: str, seed: int):
    return validate({"scenario": {"agents": 1, "n_trn": STEPS, "seed": seed, "method": method},
                     "domain": {"grid": N}})


def _zones(draw_discs: list[tuple[float, float, float]]) -> np.ndarray:
    """No-fly discs (x, y, r) on the unit square as a node mask (rows = y)."""
    g = np.linspace(0.0, 1.0, N)
    X, Y = np.meshgrid(g, g)
    out = np.zeros((N, N), dtype=bool)
    for x, y, r in draw_discs:
        out |= (X - x) ** 2 + (Y - y) ** 2 <= r * r
    return out


def _legs_clear(F: np.ndarray, extent, poly: np.ndarray) -> bool:
    return not nofly.crosses(F, extent, poly)


discs = st.lists(st.tuples(st.floats(0.15, 0.85), st.floats(0.15, 0.85),
                           st.floats(0.04, 0.12)), min_size=1, max_size=4)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(zones=discs, method=st.sampled_from(METHODS), seed=st.integers(0, 50))
def test_no_point_and_no_leg_on_a_forbidden_cell(zones, method, seed):
    s = _scenario(method, seed)
    outside = _zones(zones)
    outside[:3, :3] = False  # the home corner stays open
    cfg = AgentConfig.from_scenario(s, 1)
    F = nofly.forbidden_cells(outside)
    cfg = dataclasses.replace(cfg, forbidden=F, scored=~outside.ravel())
    rng = np.random.default_rng(seed)
    a = new_agent(cfg, rng.random((STEPS, 2)), np.array([0.02, 0.02]))
    field = lambda p: float(np.sin(6 * p[0]) + np.cos(5 * p[1]))  # noqa: E731
    for _ in range(STEPS):
        cells = routing.cell_of(a.plan, cfg.extent, F.shape)
        assert not F[cells[:, 0], cells[:, 1]].any(), "a planned point on a forbidden cell"
        pts, is_meas = mission(a)
        assert is_meas.sum() == len(a.plan)
        # Legs keep off the zones themselves; the margin of F is what makes sure of it.
        assert _legs_clear(outside, cfg.extent, np.vstack([a.position, pts])), \
            "a leg of the uploaded mission crosses a no-fly zone"
        leg = np.vstack([a.position, a.route.reshape(-1, 2), a.plan[0]])
        assert _legs_clear(outside, cfg.extent, leg), "the next leg crosses a no-fly zone"
        p = a.plan[0]
        step(a, p, field(p))


def test_without_an_area_nothing_changes():
    """No area: the plan and the mission are exactly the method's own."""
    s = _scenario("gpht", 3)
    cfg = AgentConfig.from_scenario(s, 1)
    assert cfg.forbidden is None and cfg.scored is None
    plan = np.random.default_rng(3).random((STEPS, 2))
    a = new_agent(cfg, plan, np.array([0.5, 0.5]))
    np.testing.assert_array_equal(a.plan, plan)
    pts, is_meas = mission(a)
    np.testing.assert_array_equal(pts, plan)
    assert is_meas.all()


def test_a_wall_is_routed_round_not_crossed():
    """A wall across most of the square: the leg from one side to the other goes round
    its open end, and every point put on it moves off."""
    s = _scenario("gp", 0)
    outside = np.zeros((N, N), dtype=bool)
    outside[18:22, : N - 6] = True  # rows are y: a wall at y ~ 0.5, open at the right
    cfg = AgentConfig.from_scenario(s, 1)
    F = nofly.forbidden_cells(outside)
    cfg = dataclasses.replace(cfg, forbidden=F, scored=~outside.ravel())
    plan = np.array([[0.3, 0.8], [0.5, 0.5], [0.2, 0.1]])  # the second lies on the wall
    a = new_agent(cfg, plan, np.array([0.3, 0.1]))
    cells = routing.cell_of(a.plan, cfg.extent, F.shape)
    assert not F[cells[:, 0], cells[:, 1]].any()
    assert len(a.route) > 0 and np.max(a.route[:, 0]) > 0.8  # round the open end
    pts, _ = mission(a)
    assert not nofly.crosses(outside, cfg.extent, np.vstack([a.position, pts]))
