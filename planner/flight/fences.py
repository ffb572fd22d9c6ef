"""A survey area as the vehicle's geofence (`vehicle_io.fence.Fence`, in lat/lon).

The area's polygons become inclusion polygons, its no-fly zones exclusion polygons and
circles, as they were read. Both autopilots keep a vehicle inside *every* inclusion
polygon, so several polygons drawn as one area (a .plan with overlapping inclusions)
go up as their union's outline; an area in separate pieces cannot be one fence.
"""

from __future__ import annotations

import numpy as np
import shapely

from planner.errors import InputError
from planner.scenario.area import Area
from vehicle_io.fence import Fence
from vehicle_io.geodesy import GeoFrame

# What the autopilot does on a breach (`Vehicle.enable_fence`): come back, as a field
# team expects of a vehicle that strayed; its way home is straight (see fly.route_home).
FENCE_ACTION = "rtl"


def fence_of(area: Area, frame: GeoFrame) -> Fence:
    """The geofence that keeps a vehicle in `area` and out of its no-fly zones."""
    inclusions = area.boundary_latlon
    if len(inclusions) > 1:
        rings = [shapely.Polygon(np.column_stack(frame.from_geodetic(
            np.array([p[0] for p in r]), np.array([p[1] for p in r])))) for r in inclusions]
        union = shapely.union_all(rings)
        if union.geom_type != "Polygon":
            raise InputError(f"area: {len(shapely.get_parts(union))} separate pieces cannot "
                             "be one geofence (both autopilots keep a vehicle inside every "
                             "inclusion polygon); draw the area as one polygon")
        x, y = np.asarray(union.exterior.coords).T[:, :-1]
        lat, lon, _ = frame.to_geodetic(x, y)
        inclusions = (tuple(zip(lat.tolist(), lon.tolist(), strict=True)),)
    return Fence(inclusions=tuple(tuple(r) for r in inclusions),
                 exclusions=tuple(z.polygon for z in area.nofly_latlon if z.polygon),
                 circles=tuple(z.circle for z in area.nofly_latlon if z.circle))
