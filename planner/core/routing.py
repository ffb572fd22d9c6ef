"""Paths between planned points: the leg check, detours, and the visiting order.

A vehicle flies straight legs between mission items, so a leg can cross a region both
of whose ends avoid. This module owns the geometry of method `safe`:

* `leg_crosses(mask, extent, a, b)`: does the straight leg a -> b pass over a True cell
  of `mask` (an image over the test grid, rows = y)?
* `detour(mask, extent, a, b, blocked=None)`: via-points that lead from a to b around
  the mask (and never over `blocked`, the no-fly cells), from a
  shortest path on the grid (scipy's Dijkstra over an 8-connected cell graph), pulled
  tight into a few straight legs. A cell of the mask costs `weight` times its length
  on top of its length, so a route crosses the mask only where no way around it is
  shorter than `weight` times the crossing; a route through a mask that walls off b
  still exists, it just crosses as little of it as it can.
* `order(start, points)`: a visiting order for the remaining points, by nearest
  neighbour and then 2-opt, as an open path from the vehicle's position.

Grids finer than `ROUTE_SIDE` cells a side are routed on a coarser copy (a coarse cell
is masked if any of its fine cells is), so a 500 x 500 test grid costs no more per
detour than a 64 x 64 one; the leg check always reads the full-resolution mask.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from planner.scenario.grid import Extent

ROUTE_SIDE = 64
DETOUR_WEIGHT = 20.0  # extra cost per unit length inside the mask, in units of length
BLOCKED_COST = 1e6  # per unit length over a blocked cell: taken only when nothing else is


def cell_of(points: np.ndarray, extent: Extent, shape: tuple[int, int]) -> np.ndarray:
    """Nearest grid cell (row, col) of each point (m, 2), clipped into the grid."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    ny, nx = shape
    x0, x1, y0, y1 = extent
    col = np.clip(np.rint((p[:, 0] - x0) / (x1 - x0) * (nx - 1)).astype(int), 0, nx - 1)
    row = np.clip(np.rint((p[:, 1] - y0) / (y1 - y0) * (ny - 1)).astype(int), 0, ny - 1)
    return np.column_stack([row, col])


def _spacing(extent: Extent, shape: tuple[int, int]) -> float:
    ny, nx = shape
    return min((extent[1] - extent[0]) / (nx - 1), (extent[3] - extent[2]) / (ny - 1))


def _samples(a: np.ndarray, b: np.ndarray, step: float) -> np.ndarray:
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return a + t * (b - a)


def leg_crosses(mask: np.ndarray, extent: Extent, a: np.ndarray, b: np.ndarray) -> bool:
    """True if the straight leg a -> b passes over a True cell of `mask` (sampled at half
    the grid spacing, so no cell the leg cuts through is skipped)."""
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return False
    pts = _samples(np.asarray(a, float), np.asarray(b, float), 0.5 * _spacing(extent, mask.shape))
    rc = cell_of(pts, extent, mask.shape)
    return bool(mask[rc[:, 0], rc[:, 1]].any())


@lru_cache(maxsize=8)
def _grid_graph(ny: int, nx: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edges (u, v, length in cells) of the 8-connected ny x nx grid, both directions."""
    idx = np.arange(ny * nx).reshape(ny, nx)
    us, vs, ls = [], [], []
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        r0, r1 = max(0, -dr), ny - max(0, dr)
        c0, c1 = max(0, -dc), nx - max(0, dc)
        u = idx[r0:r1, c0:c1].ravel()
        v = idx[r0 + dr:r1 + dr, c0 + dc:c1 + dc].ravel()
        us += [u, v]
        vs += [v, u]
        ls += [np.full(2 * len(u), np.hypot(dr, dc))]
    return np.concatenate(us), np.concatenate(vs), np.concatenate(ls)


def _coarsen(mask: np.ndarray, extent: Extent) -> tuple[np.ndarray, Extent]:
    """A masked-if-any-fine-cell-is copy with at most ROUTE_SIDE cells a side, and the
    extent spanned by its cell centres."""
    ny, nx = mask.shape
    f = int(np.ceil(max(ny, nx) / ROUTE_SIDE))
    if f <= 1:
        return mask, extent
    py, px = -ny % f, -nx % f
    padded = np.pad(mask, ((0, py), (0, px)), mode="edge")
    m = np.asarray(padded.reshape(padded.shape[0] // f, f, padded.shape[1] // f, f)
                   .any(axis=(1, 3)))
    x0, x1, y0, y1 = extent
    dx, dy = (x1 - x0) / (nx - 1), (y1 - y0) / (ny - 1)
    # Coarse cell centres: the mean of each block's fine centres, clamped to the grid.
    cx0, cy0 = x0 + 0.5 * (f - 1) * dx, y0 + 0.5 * (f - 1) * dy
    cx1 = min(x1, cx0 + (m.shape[1] - 1) * f * dx)
    cy1 = min(y1, cy0 + (m.shape[0] - 1) * f * dy)
    return m, (float(cx0), float(cx1), float(cy0), float(cy1))


def _centres(rc: np.ndarray, extent: Extent, shape: tuple[int, int]) -> np.ndarray:
    ny, nx = shape
    x0, x1, y0, y1 = extent
    return np.column_stack([x0 + rc[:, 1] * (x1 - x0) / (nx - 1),
                            y0 + rc[:, 0] * (y1 - y0) / (ny - 1)])


def _inside(mask: np.ndarray, extent: Extent, a: np.ndarray, b: np.ndarray) -> float:
    """Length of the straight leg a -> b over the mask (sampled as `leg_crosses` does)."""
    pts = _samples(a, b, 0.5 * _spacing(extent, mask.shape))
    rc = cell_of(pts, extent, mask.shape)
    return float(np.linalg.norm(b - a)) * float(mask[rc[:, 0], rc[:, 1]].mean())


def detour(
    mask: np.ndarray, extent: Extent, a: np.ndarray, b: np.ndarray,
    weight: float = DETOUR_WEIGHT, blocked: np.ndarray | None = None,
) -> np.ndarray:
    """Via-points (k, 2), not including a and b, for a route from a to b that keeps off
    the True cells of `mask` where it can and never crosses a True cell of `blocked`
    (no-fly zones, outside the area: impassable, not costly). Empty when the straight
    leg is already best. With `blocked`, a route that must cross it anyway (b walled
    off, or a or b on a blocked cell) is the grid path of least crossing."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    fine = np.asarray(mask, dtype=bool)
    hard = None if blocked is None else np.asarray(blocked, dtype=bool)
    if hard is not None and not hard.any():
        hard = None
    m, ext = _coarsen(fine, extent)
    ny, nx = m.shape
    u, v, length = _grid_graph(ny, nx)
    cell_cost = 1.0 + weight * m.ravel().astype(float)
    w = length * _spacing(ext, m.shape) * 0.5 * (cell_cost[u] + cell_cost[v])
    if hard is not None:
        # A coarse cell is passable only if none of its fine cells is blocked, and a
        # diagonal step only if neither cell beside it is (it would cut their corner).
        # A huge finite cost rather than none keeps a route to a walled-off point.
        shut = _coarsen(hard, extent)[0].ravel()
        ur, uc = np.divmod(u, nx)
        vr, vc = np.divmod(v, nx)
        side = shut[vr * nx + uc] | shut[ur * nx + vc]
        w = w + BLOCKED_COST * length * (shut[u] | shut[v] | side)
    graph = csr_matrix((w, (u, v)), shape=(ny * nx, ny * nx))
    src, dst = (int(r * nx + c) for r, c in cell_of(np.array([a, b]), ext, m.shape))
    _, pred = dijkstra(graph, indices=src, return_predecessors=True)
    cells = [dst]
    while cells[-1] != src and pred[cells[-1]] >= 0:
        cells.append(int(pred[cells[-1]]))
    if cells[-1] != src:
        return np.zeros((0, 2))
    cells.reverse()
    path = np.vstack([a, _centres(np.column_stack(np.divmod(cells, nx)), ext, m.shape)[1:-1], b])
    # String pulling: from each kept vertex go straight to the farthest later vertex the
    # route reaches over no more of the mask than the grid path it replaces.
    inside = np.array([_inside(fine, extent, path[i], path[i + 1])
                       for i in range(len(path) - 1)])
    along = np.concatenate([[0.0], np.cumsum(inside)])
    # A shortcut may not cross more of the blocked cells than the grid path it replaces.
    crossed = np.zeros(len(path)) if hard is None else np.concatenate([[0.0], np.cumsum(
        [_inside(hard, extent, path[i], path[i + 1]) for i in range(len(path) - 1)])])
    kept, i = [], 0
    while i < len(path) - 1:
        j = i + 1
        while j + 1 < len(path) and _inside(fine, extent, path[i], path[j + 1]) \
                <= along[j + 1] - along[i] + 1e-12 and (
                    hard is None or _inside(hard, extent, path[i], path[j + 1])
                    <= crossed[j + 1] - crossed[i] + 1e-12):
            j += 1
        kept.append(j)
        i = j
    route = np.vstack([a, path[kept[:-1]], b])

    def cost(legs_from: np.ndarray) -> float:
        return float(np.sum([
            np.linalg.norm(legs_from[k + 1] - legs_from[k])
            + weight * _inside(fine, extent, legs_from[k], legs_from[k + 1])
            + (0.0 if hard is None else
               BLOCKED_COST * _inside(hard, extent, legs_from[k], legs_from[k + 1]))
            for k in range(len(legs_from) - 1)]))

    if cost(np.vstack([a, b])) <= cost(route) + 1e-12:
        return np.zeros((0, 2))  # the straight leg costs no more than going round
    return route[1:-1]


def path_length(start: np.ndarray, points: np.ndarray) -> float:
    """Length of the open path start -> points[0] -> points[1] -> ..."""
    p = np.vstack([np.asarray(start, dtype=float).reshape(1, 2),
                   np.asarray(points, dtype=float).reshape(-1, 2)])
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))


def nearest_neighbour(start: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The greedy order: always on to the closest point not yet visited."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    left = np.ones(len(p), dtype=bool)
    here, out = np.asarray(start, dtype=float), []
    for _ in range(len(p)):
        d = np.where(left, np.sum((p - here) ** 2, axis=1), np.inf)
        k = int(np.argmin(d))
        out.append(k)
        left[k] = False
        here = p[k]
    return np.array(out, dtype=int)


def two_opt(start: np.ndarray, points: np.ndarray, order: np.ndarray,
            max_passes: int = 50) -> np.ndarray:
    """Improve an open-path order by 2-opt: reverse a stretch whenever that shortens the
    path; the start is fixed and the end is free. Never returns a longer order."""
    p = np.vstack([np.asarray(start, dtype=float).reshape(1, 2),
                   np.asarray(points, dtype=float).reshape(-1, 2)])
    n = len(p) - 1
    if n < 2:
        return np.asarray(order, dtype=int)
    D = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    tour = np.concatenate([[0], np.asarray(order, dtype=int) + 1])
    for _ in range(max_passes):
        improved = False
        for i in range(1, n):
            # Reverse tour[i..j]: edges (i-1, i) and (j, j+1) become (i-1, j) and (i, j+1);
            # for j = n there is no edge after, which is what lets the free end move.
            j = np.arange(i + 1, n + 1)
            a, b, c = tour[i - 1], tour[i], tour[j]
            nxt = np.where(j < n, tour[np.minimum(j + 1, n)], -1)
            old_next = np.where(nxt >= 0, D[c, np.maximum(nxt, 0)], 0.0)
            new_next = np.where(nxt >= 0, D[b, np.maximum(nxt, 0)], 0.0)
            gain = D[a, b] + old_next - D[a, c] - new_next
            k = int(np.argmax(gain))
            if gain[k] > 1e-12:
                jj = int(j[k])
                tour[i:jj + 1] = tour[i:jj + 1][::-1]
                improved = True
        if not improved:
            break
    return tour[1:] - 1


def order(start: np.ndarray, points: np.ndarray, current: np.ndarray | None = None
          ) -> np.ndarray:
    """A short visiting order of `points` from `start`: 2-opt from `current` if given
    (an order already near-optimal after small moves), else from nearest neighbour."""
    init = nearest_neighbour(start, points) if current is None else np.asarray(current)
    return two_opt(start, points, init)
