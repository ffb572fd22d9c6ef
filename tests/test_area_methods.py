"""Every method on random survey areas with random holes (hypothesis): no measurement
point outside the area or in a no-fly zone, no flown leg and no leg of the first
uploaded mission over a no-fly zone or out of the area, judged on the real polygons
(shapely), not on the planner's grid."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_area import ALT, star_areas, to_lonlat

from planner.core.agent import AgentConfig, mission, new_agent
from planner.flight.simulate import simulate
from planner.scenario import homes, initial_plans, validate

pytestmark = pytest.mark.unit

METHODS = ("gp", "gpht", "safe", "safe-noroute", "gpht+tour")


def _scenario(case, method: str):
    shell, holes, anchor, seed = case
    rings = [to_lonlat(shell.exterior.coords, anchor)]
    rings += [to_lonlat(h.exterior.coords[::-1], anchor) for h in holes]
    with tempfile.TemporaryDirectory() as tmp:
        area = Path(tmp) / "area.geojson"
        area.write_text(json.dumps({"type": "Polygon", "coordinates": rings}))
        side = max(np.ptp(np.asarray(shell.exterior.coords), axis=0))
        # A field whose hot spot sits somewhere in the area, so methods move points.
        c = shell.representative_point()
        return validate({
            "scenario": {"agents": 2, "n_trn": 12, "seed": seed, "method": method},
            "area": {"file": str(area), "cell_m": side / 40},
            "world": {"origin": [0.0, 0.0, ALT]},
            "field": {"kind": "sources", "sources": [
                {"x": 0.0, "y": 0.0, "strength": 2.0, "width": 0.15 * side}]},
        }), c


def _clear(area, line: shapely.LineString) -> bool:
    """A flown polyline keeps off the no-fly zones and inside the area (a metre of
    slack for the vertices the planner puts on the area's edge)."""
    inside = shapely.union_all([area.allowed, area.nofly]).buffer(1.0)
    return not line.intersects(area.nofly) and inside.contains(line)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=star_areas(), method=st.sampled_from(METHODS))
def test_no_method_goes_where_the_area_forbids(case, method):
    s, _ = _scenario(case, method)
    area = s.area
    # The first mission each agent would upload: all its legs at once.
    plans, starts = initial_plans(s), homes(s)
    for i in range(2):
        a = new_agent(AgentConfig.from_scenario(s, i + 1), plans[i], starts[i])
        pts, _ = mission(a)
        assert area.contains(a.plan).all(), "a planned point is in a forbidden place"
        assert _clear(area, shapely.LineString(np.vstack([a.position, pts]))), \
            "a leg of the first mission crosses a no-fly zone or leaves the area"
    rec = simulate(s)
    for a in rec.agents:
        assert area.contains(a.executed).all(), "a measurement in a forbidden place"
        assert _clear(area, shapely.LineString(a.path)), "a flown leg crosses a zone"


def test_a_leg_forced_across_the_margin_still_keeps_off_the_zone():
    """A 100 m star with two 3.75 m holes: the margin round the edge and the holes (a
    vehicle's overshoot, 10 m, is large beside the area) walls off pockets of allowed
    cells, so a leg between two of them must cross it; it must not cut across a hole
    too (it did: the least crossing of the margin went straight through one)."""
    shell = shapely.Polygon([
        (50.475, 32.438), (39.292, 45.345), (8.539, 59.389), (-8.539, 59.389),
        (-39.292, 45.345), (-50.475, 32.438), (-30.0, 0.0), (-25.238, -16.219),
        (-39.292, -45.345), (-6.404, -44.542), (6.404, -44.542), (19.646, -22.672),
        (43.177, -12.678), (30.0, 0.0)])
    holes = [shapely.Point(0.0, y).buffer(3.75, quad_segs=2) for y in (0.0, -15.0)]
    for method in ("gp", "gpht"):
        s, _ = _scenario((shell, holes, (0.0, 0.0), 0), method)
        plans, starts = initial_plans(s), homes(s)
        for i in range(2):
            a = new_agent(AgentConfig.from_scenario(s, i + 1), plans[i], starts[i])
            pts, _ = mission(a)
            assert _clear(s.area, shapely.LineString(np.vstack([a.position, pts]))), \
                (method, i)
