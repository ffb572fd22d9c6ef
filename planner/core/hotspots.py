r"""The high-intensity map (eq. 8) and the circles that summarise it (eq. 9).

`high_intensity_map` thresholds the GP mean on the test grid. `detect_circles` fits
circles (x, y, r) to the map with OpenCV's circular Hough transform.

Mapping the paper's MATLAB call onto OpenCV
-------------------------------------------
The paper calls `imfindcircles(map, [0.05 0.15] ./ cell, 'Sensitivity', 1)`. MATLAB's
sensitivity in [0, 1] lowers the accumulator threshold; at 1 it accepts every circle
that gets any vote, so the overlapping circles tile the whole region. OpenCV's
`HoughCircles(HOUGH_GRADIENT)` instead takes `param2`, an absolute vote count, and
`minDist`, a non-maximum suppression distance. We map them as follows:

* radius range: `r_min`, `r_max` in domain units become pixels via the grid spacing;
* sensitivity s: `param2 = 1 + round((1 - s) * 2 pi r_min_px)`, so s = 1 accepts a
  centre with a single vote and s = 0 asks for a full r_min circumference of votes;
* `minDist = 2` pixels, so near-duplicate centres survive, as with MATLAB at s = 1;
* the map is reflected by r_max pixels at the border first, so a region cut by the
  domain edge is seen as the half of a blob it is, and lightly blurred so that the
  gradient directions of a binary image are meaningful.

Maps larger than `MAX_DETECT_SIDE` cells a side are first reduced (area averaging) to
that size: radii of at least a few cells need no finer grid, and the Hough transform's
cost grows with the image and the radius range in pixels.

Because s = 1 yields many overlapping candidates, we then do what MATLAB's metric-based
ranking does implicitly: keep candidates with at most `max_spill` of their disc outside
the region, and choose among them greedily (lazy greedy set cover) the ones that add
the most uncovered region, until a circle adds fewer than `min_gain` cells.

`coverage` measures the result: the share of the region inside some circle, and the
share of the circles' area (their union, on the grid) that lies outside the region.
"""

from __future__ import annotations

import functools
import heapq

import numpy as np

from planner.scenario.grid import Extent

MAX_DETECT_SIDE = 160


def high_intensity_map(mean: np.ndarray, shape: tuple[int, int], threshold: float) -> np.ndarray:
    """Eq. 8: True where the estimate exceeds the threshold, as an image (rows = y)."""
    return np.asarray(mean).reshape(shape) > threshold


def _cell(binary_map: np.ndarray, extent: Extent) -> tuple[float, float]:
    ny, nx = binary_map.shape
    return (extent[1] - extent[0]) / (nx - 1), (extent[3] - extent[2]) / (ny - 1)


def _clamp(a: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """np.clip without its per-call checks, which cost more than the clipping here."""
    return np.minimum(np.maximum(a, lo), hi)


@functools.lru_cache(maxsize=16)
def _span_table(pad: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For discs of whole-pixel radius below `pad`: the row offsets of a window of
    2 pad - 1 rows (shifted by pad), and per radius and row offset the columns, relative
    to the centre, just right and just left of the disc's span (both 0 where the disc does
    not reach that row). The same for every map of a run, so it is made once."""
    dy = np.arange(-pad + 1, pad)
    h2 = np.arange(pad + 1)[:, None] ** 2 - dy[None, :] ** 2
    half = np.sqrt(np.maximum(h2, 0)).astype(np.intp)
    return dy + pad, np.where(h2 >= 0, half + 1, 0), np.where(h2 >= 0, -half, 0)


def _outside_counts(B: np.ndarray, circles_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per circle (rounded to whole pixels): the grid cells inside it, and those of them
    outside the region. Each disc is a stack of row spans, and each span's count is a
    difference of row-wise prefix sums, so the cost is O(candidates x radius)."""
    ny, nx = B.shape
    c = np.rint(circles_px).astype(np.intp)
    cx = _clamp(c[:, 0], 0, nx - 1)
    cy = _clamp(c[:, 1], 0, ny - 1)
    r = c[:, 2]
    pad = int(r.max()) + 1
    # Row prefix sums of "on the grid" (low 16 bits) and "outside the region" (high
    # bits) in one int32 image: one pass serves both counts, which stay below 2^16.
    # Zero padding, so cells off the grid count neither as area nor as spill.
    w = nx + 2 * pad + 1
    packed = np.zeros((ny + 2 * pad, w), np.int32)
    on_grid = packed[pad:-pad, pad + 1:pad + 1 + nx]
    on_grid[...] = 1 + (1 << 16)
    on_grid[B] = 1
    np.cumsum(packed, axis=1, out=packed)
    rows, right_of, left_of = _span_table(pad)
    at = (cy * w + cx + pad)[:, None] + rows * w
    flat = packed.ravel()
    s = (flat[at + right_of[r]] - flat[at + left_of[r]]).sum(axis=1)
    return s & 0xFFFF, s >> 16


def _disc_runs(B: np.ndarray, cand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The region cells (numbered in np.nonzero order) inside each candidate disc, by the
    test (x - cx)^2 + (y - cy)^2 <= r^2, as runs: candidate k holds the cells numbered
    a[k, j] <= i < b[k, j], one run j per grid row of a window about its centre. A disc
    meets each row in one run of columns, and a row's region cells are numbered left to
    right, so one run of columns is one run of numbers: the work is k x (rows of a disc),
    not k x region cells."""
    ny, nx = B.shape
    cx, cy, r2 = cand[:, :1], cand[:, 1:2], cand[:, 2:3] ** 2
    # Only the rows a disc can reach: a window of 2R + 1 rows about its centre row.
    reach = int(np.ceil(cand[:, 2].max())) + 1
    y = np.floor(cy).astype(np.intp) + np.arange(-reach, reach + 1)
    on_grid = (y >= 0) & (y < ny)
    y = _clamp(y, 0, ny - 1)
    dy2 = (y - cy) ** 2

    def inside(x: np.ndarray) -> np.ndarray:
        return (x - cx) ** 2 + dy2 <= r2

    h = np.sqrt(np.maximum(r2 - dy2, 0.0))
    lo, hi = np.ceil(cx - h), np.floor(cx + h)
    # The square root can be off by a cell where the test sits on the boundary: settle
    # each end with the test itself (inside a row the test is monotone in |x - cx|).
    lo -= inside(lo - 1)
    lo += ~inside(lo)
    hi += inside(hi + 1)
    hi -= ~inside(hi)
    # before[y, j]: the number of the first region cell at or right of (y, j), that is
    # the region cells of the rows below y and of row y left of column j.
    before = np.zeros((ny, nx + 1), np.intp)
    np.cumsum(B, axis=1, out=before[:, 1:])
    before[1:] += np.cumsum(before[:-1, -1])[:, None]
    flat, row = before.ravel(), y * (nx + 1)
    a = flat[row + _clamp(lo, 0, nx).astype(np.intp)]
    b = flat[row + _clamp(hi + 1, 0, nx).astype(np.intp)]
    b = np.where(on_grid, np.maximum(a, b), a)  # rows off the grid: empty runs
    return a, b


def _greedy_cover(a: np.ndarray, b: np.ndarray, min_gain: int) -> list[int]:
    """Lazy greedy set cover of the region cells by the candidate discs given as runs
    (`_disc_runs`): the indices of the candidates chosen, each the one that adds the most
    uncovered cells, until none adds `min_gain`.

    A candidate's gain only shrinks as others are chosen, so a heap of stale upper bounds
    finds the best without recounting every candidate. Between two choices nothing is
    covered, so each round recounts every candidate at once (prefix sums of the
    uncovered cells, summed over runs) and the heap then runs on those counts alone: the
    same choices as recounting on each pop."""
    uncovered = np.ones(int(b.max(initial=0)), np.intp)
    count = np.zeros(len(uncovered) + 1, np.intp)

    def gains() -> list[int]:
        np.cumsum(uncovered, out=count[1:])
        return (count[b] - count[a]).sum(axis=1).tolist()

    gain_of = gains()
    heap = [(-g, k) for k, g in enumerate(gain_of)]
    heapq.heapify(heap)
    chosen: list[int] = []
    while heap:
        while heap:
            _, k = heapq.heappop(heap)
            gain = gain_of[k]
            if gain < min_gain:
                continue
            if heap and gain < -heap[0][0]:
                heapq.heappush(heap, (-gain, k))
                continue
            break
        else:
            break
        chosen.append(k)
        for lo, hi in zip(a[k].tolist(), b[k].tolist(), strict=True):
            if hi > lo:
                uncovered[lo:hi] = 0
        gain_of = gains()
    return chosen


def detect_circles(
    binary_map: np.ndarray,
    extent: Extent,
    r_min: float,
    r_max: float,
    sensitivity: float = 1.0,
    max_spill: float = 0.1,
    min_gain: int = 3,
) -> np.ndarray:
    """Eq. 9: circles approximating the True regions of `binary_map`.

    Returns an array (k, 3) of (x, y, r) in domain units; k = 0 for an empty map.
    """
    import cv2  # here, not at the top: a planner process starts talking to its vehicle
    # before it needs OpenCV (40 ms of imports)

    B = np.asarray(binary_map, dtype=bool)
    if not B.any():
        return np.zeros((0, 3))
    if max(B.shape) > MAX_DETECT_SIDE:
        f = MAX_DETECT_SIDE / max(B.shape)
        size = (max(2, round(B.shape[1] * f)), max(2, round(B.shape[0] * f)))
        B = cv2.resize(B.astype(np.float32), size, interpolation=cv2.INTER_AREA) >= 0.5
    dx, dy = _cell(B, extent)
    cell = min(dx, dy)
    r_lo = max(1, int(round(r_min / cell)))
    r_hi = max(r_lo + 1, int(round(r_max / cell)))
    param2 = 1 + int(round((1.0 - sensitivity) * 2 * np.pi * r_lo))

    img = cv2.copyMakeBorder(
        B.astype(np.uint8) * 255, r_hi, r_hi, r_hi, r_hi, cv2.BORDER_REFLECT
    )
    img = cv2.GaussianBlur(img, (5, 5), 1.0)
    found = cv2.HoughCircles(
        img, cv2.HOUGH_GRADIENT, dp=1, minDist=2, param1=100, param2=param2,
        minRadius=r_lo, maxRadius=r_hi,
    )
    if found is None:
        return np.zeros((0, 3))
    cand = found[0].astype(float)
    cand[:, :2] -= r_hi

    # Keep candidates that stay mostly inside the region.
    area, outside = _outside_counts(B, cand)
    cand = cand[(area > 0) & (outside <= max_spill * area)]
    if len(cand) == 0:
        return np.zeros((0, 3))

    chosen = _greedy_cover(*_disc_runs(B, cand), min_gain)

    px = cand[chosen]
    return np.column_stack([
        extent[0] + px[:, 0] * dx, extent[2] + px[:, 1] * dy, px[:, 2] * cell
    ]) if chosen else np.zeros((0, 3))


def inside_any(points: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """Boolean per point: strictly inside at least one circle."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(circles) == 0:
        return np.zeros(len(p), dtype=bool)
    d2 = np.sum((p[:, None, :] - circles[None, :, :2]) ** 2, axis=-1)
    return np.any(d2 < circles[None, :, 2] ** 2, axis=1)


def coverage(circles: np.ndarray, binary_map: np.ndarray, extent: Extent) -> tuple[float, float]:
    """(coverage, spill): the share of the region's cells inside some circle, and the
    share of the cells inside some circle that are not in the region."""
    B = np.asarray(binary_map, dtype=bool)
    ny, nx = B.shape
    xs = np.linspace(extent[0], extent[1], nx)
    ys = np.linspace(extent[2], extent[3], ny)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    c = np.asarray(circles, dtype=float).reshape(-1, 3)
    if len(c):
        d2 = np.sum((pts[:, None, :] - c[None, :, :2]) ** 2, axis=-1)
        in_circle = np.any(d2 <= c[None, :, 2] ** 2, axis=1).reshape(B.shape)
    else:
        in_circle = np.zeros_like(B)
    region = B.sum()
    cov = float((in_circle & B).sum() / region) if region else 1.0
    spill = float((in_circle & ~B).sum() / in_circle.sum()) if in_circle.any() else 0.0
    return cov, spill
