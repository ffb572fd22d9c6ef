"""Geodesy between the field domain and WGS84.

The domain's lower-left corner (x0, y0) sits at the scenario's origin (lat, lon, alt);
x grows east and y grows north, and `side_m` metres span the longer side of the domain.
Conversions go through a local East-North-Up frame at the origin (pymap3d). GIS files
describe the same mapping as a projected CRS (`GeoFrame.ortho`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GeoFrame:
    """Maps domain points (x, y) to WGS84 and back."""

    lat0: float
    lon0: float
    alt0: float
    x_range: tuple[float, float]
    y_range: tuple[float, float]
    side_m: float

    @classmethod
    def from_scenario(cls, scenario) -> GeoFrame:
        # Any object with the tables of planner.scenario.Scenario (vehicle_io imports
        # nothing of ours): world.origin, world.side_m, domain.x and domain.y.
        w, d = scenario.world, scenario.domain
        lat, lon, alt = w.origin
        return cls(lat, lon, alt, tuple(d.x), tuple(d.y), w.side_m)

    @property
    def metres_per_unit(self) -> float:
        span = max(self.x_range[1] - self.x_range[0], self.y_range[1] - self.y_range[0])
        return self.side_m / span

    def to_enu(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        s = self.metres_per_unit
        return (np.asarray(x) - self.x_range[0]) * s, (np.asarray(y) - self.y_range[0]) * s

    def from_enu(self, east, north) -> tuple[np.ndarray, np.ndarray]:
        s = self.metres_per_unit
        return self.x_range[0] + np.asarray(east) / s, self.y_range[0] + np.asarray(north) / s

    def to_geodetic(self, x, y, up=0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Domain point (and height above the origin) to (lat, lon, alt AMSL)."""
        import pymap3d  # here, not at the top: `gpht sim` needs only the scale (20 ms)

        e, n = self.to_enu(x, y)
        return pymap3d.enu2geodetic(e, n, up, self.lat0, self.lon0, self.alt0)

    def ortho(self) -> tuple[str, float, float]:
        """This frame as a projected CRS, for GIS files: a PROJ string for the orthographic
        projection at the origin on the WGS84 ellipsoid, and the factors (kx, ky) that take
        ENU metres (`to_enu`) east and north to that CRS's metres.

        Both planes are tangent at the origin, but the ENU plane touches it at `alt0` and
        the projection's at the ellipsoid, so the projection's metres are shorter by
        R / (R + alt0), R being the radius of curvature: the prime vertical's east and the
        meridian's north. Without the factors the two disagree by 13 cm 1 km from the
        origin at alt0 = 584 m; with them, by 0.04 mm at any height (tests/test_gis.py).
        """
        from pymap3d import rcurve

        n, m = rcurve.transverse(self.lat0), rcurve.meridian(self.lat0)
        proj = (f"+proj=ortho +lat_0={float(self.lat0)!r} +lon_0={float(self.lon0)!r} "
                "+x_0=0 +y_0=0 +datum=WGS84 +units=m +no_defs")
        return proj, float(n / (n + self.alt0)), float(m / (m + self.alt0))

    def from_geodetic(self, lat, lon, alt=None) -> tuple[np.ndarray, np.ndarray]:
        """(lat, lon) to the domain point below it."""
        import pymap3d

        e, n, _ = pymap3d.geodetic2enu(
            lat, lon, self.alt0 if alt is None else alt, self.lat0, self.lon0, self.alt0
        )
        return self.from_enu(e, n)

    def contains(self, x, y, margin_m: float = 0.0) -> bool:
        """Whether a domain point lies in the domain grown by `margin_m` on every side."""
        m = margin_m / self.metres_per_unit
        return bool(
            self.x_range[0] - m <= x <= self.x_range[1] + m
            and self.y_range[0] - m <= y <= self.y_range[1] + m
        )

    def waypoints(self, xy, rel_alt: float) -> list[tuple[float, float, float]]:
        """Domain points [(x, y), ...] as [(lat, lon, rel_alt), ...] for
        `items.build_waypoint_mission` (altitude relative to home, not AMSL)."""
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        lat, lon, _ = self.to_geodetic(pts[:, 0], pts[:, 1], 0.0)
        return [(float(a), float(o), float(rel_alt)) for a, o in zip(lat, lon, strict=True)]
