"""Relocation of planned points out of the detected circles (section III-C).

A planned point inside a circle is moved by adding or subtracting that circle's radius
to one of its coordinates, picked at random; the move is repeated, against whichever
circle it then lies in, until the point lies in no circle. A move that would leave the
domain (or land on a survey area's no-fly cell) is not taken. After `max_tries` moves
the point is left where it started and the failure is counted, so a point in an
unescapable spot cannot stall the planner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.core.hotspots import inside_any

_MOVES = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


@dataclass(frozen=True)
class Relocation:
    """The plan after relocation, which rows moved, and how many could not be moved."""

    plan: np.ndarray
    moved: np.ndarray  # bool per row
    failed: int


def _containing(p: np.ndarray, circles: np.ndarray) -> int:
    d2 = np.sum((circles[:, :2] - p) ** 2, axis=1)
    inside = np.nonzero(d2 < circles[:, 2] ** 2)[0]
    return int(inside[0]) if len(inside) else -1


def relocate(
    plan: np.ndarray,
    circles: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    rng: np.random.Generator,
    max_tries: int = 50,
    forbidden: np.ndarray | None = None,
    extent: tuple[float, float, float, float] | None = None,
) -> Relocation:
    """Move every point of `plan` (m, 2) that lies inside a circle (k, 3) out of all circles,
    keeping it within the box [lo, hi] and off the True cells of `forbidden` (a survey
    area's no-fly image over the grid of `extent`, `planner.core.nofly`)."""
    def fits(q: np.ndarray) -> bool:
        if not (np.all(q >= lo) and np.all(q <= hi)):
            return False
        if forbidden is None or extent is None:
            return True
        from planner.core.routing import cell_of  # scipy: loaded only for a survey area

        r, c = cell_of(q, extent, forbidden.shape)[0]
        return not forbidden[r, c]

    plan = np.array(plan, dtype=float, copy=True).reshape(-1, 2)
    moved = np.zeros(len(plan), dtype=bool)
    if len(circles) == 0 or len(plan) == 0:
        return Relocation(plan, moved, 0)
    failed = 0
    for i in np.nonzero(inside_any(plan, circles))[0]:
        p = plan[i].copy()
        for _ in range(max_tries):
            j = _containing(p, circles)
            if j < 0:
                break
            for move in rng.permutation(_MOVES):
                q = p + move * circles[j, 2]
                if fits(q):
                    p = q
                    break
        if _containing(p, circles) < 0:
            plan[i], moved[i] = p, True
        else:
            failed += 1
    return Relocation(plan, moved, failed)
