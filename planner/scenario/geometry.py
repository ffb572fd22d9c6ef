"""Points against straight segments, the one copy of that geometry: the field
generators' ridges and plumes, and the flight's placing of readings on the track."""

from __future__ import annotations

import numpy as np


def project(px, py, ax, ay, bx, by) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The points of the segments a -> b nearest to the points p, broadcast against each
    other (many points and one segment, or one point and many segments).

    Returns (u, qx, qy, distance): u in 0..1 along each segment, q = a + u (b - a) the
    nearest point, and |p - q|. A segment of length zero is its start (u = 0)."""
    dx, dy = np.subtract(bx, ax), np.subtract(by, ay)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = ((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy)
    u = np.clip(np.nan_to_num(u), 0.0, 1.0)
    return u, ax + u * dx, ay + u * dy, np.hypot(px - ax - u * dx, py - ay - u * dy)
