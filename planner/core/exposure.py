r"""Path exposure: what a vehicle's flight, not just its measurements, took from the field.

For a trajectory x(t) over the true field g and the threshold g_thresh,

    exposure   = \int g(x(t)) 1[g(x(t)) > g_thresh] dt      (field units x seconds)
    time_above = \int 1[g(x(t)) > g_thresh] dt               (seconds)
    distance   = \int |dx/dt| dt                             (metres)

which is the dose-like counterpart of the paper's inside intensity (the sum of g over
the measurements inside). Computed by whoever knows the truth (simulator, stub), never
by a planner.

* `polyline(g, points, threshold, metres_per_unit, speed_m_s)`: straight legs flown at
  constant speed, as the offline simulation assumes; each leg is split into pieces of
  at most `step` domain units (`leg_step`: a 500th of the domain's longer side) and g
  is read at their midpoints.
* `trajectory(g, t, x, y, threshold, metres_per_unit)`: a sampled trajectory (the
  stub's truth log), integrated by the trapezoid rule over its own time stamps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Field = Callable[[np.ndarray], np.ndarray]
STEP = 0.002  # of the domain's longer side; on the unit square a fiftieth of the paper's beta


@dataclass(frozen=True)
class Exposure:
    """Exposure (field x s), time above the threshold (s) and distance (m) of a flight."""

    path_exposure: float = 0.0
    time_above_s: float = 0.0
    distance: float = 0.0

    def __add__(self, other: Exposure) -> Exposure:
        return Exposure(self.path_exposure + other.path_exposure,
                        self.time_above_s + other.time_above_s, self.distance + other.distance)

    def as_dict(self) -> dict[str, float]:
        return {"path_exposure": self.path_exposure, "time_above_s": self.time_above_s,
                "distance": self.distance}


def leg_step(extent: tuple[float, float, float, float]) -> float:
    """The longest piece `polyline` integrates over, in domain units: STEP of the longer
    side, so that a domain in metres (a survey area) is sampled as finely as the unit
    square and not 500 times finer."""
    return STEP * max(extent[1] - extent[0], extent[3] - extent[2])


def polyline(
    g: Field, points: np.ndarray, threshold: float, metres_per_unit: float,
    speed_m_s: float, step: float = STEP,
) -> Exposure:
    """Exposure of flying straight legs through `points` (k, 2) at `speed_m_s`."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(p) < 2:
        return Exposure()
    seg = np.diff(p, axis=0)
    length = np.linalg.norm(seg, axis=1)
    pieces = np.maximum(1, np.ceil(length / step).astype(int))
    leg = np.repeat(np.arange(len(seg)), pieces)
    # Midpoint of piece k of n on each leg: fraction (k + 1/2) / n along it.
    k = np.arange(len(leg)) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    frac = (k + 0.5) / pieces[leg]
    mid = p[leg] + frac[:, None] * seg[leg]
    dt = (length[leg] / pieces[leg]) * metres_per_unit / speed_m_s
    v = np.asarray(g(mid), dtype=float)
    hot = v > threshold
    return Exposure(float(np.sum(v * hot * dt)), float(np.sum(hot * dt)),
                    float(length.sum() * metres_per_unit))


def trajectory(
    g: Field, t: np.ndarray, x: np.ndarray, y: np.ndarray, threshold: float,
    metres_per_unit: float,
) -> Exposure:
    """Exposure of a sampled trajectory: positions (x, y) in domain units at times t (s)."""
    t = np.asarray(t, dtype=float)
    xy = np.column_stack([np.asarray(x, dtype=float), np.asarray(y, dtype=float)])
    if len(t) < 2:
        return Exposure()
    v = np.asarray(g(xy), dtype=float)
    hot = v > threshold
    dt = np.diff(t)
    trap = lambda f: float(np.sum(0.5 * (f[1:] + f[:-1]) * dt))  # noqa: E731
    dist = float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)) * metres_per_unit)
    return Exposure(trap(v * hot), trap(hot.astype(float)), dist)
