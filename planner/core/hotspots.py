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
  gradient directions of a binary image are meaningful;
* each hot region (cells closer than the blur's reach count as one) is searched in an
  image of its own, so that a circle gets no votes from another region's edges. A
  caller that keeps a `memo` (an agent does) has a region unchanged since its last map
  keep its candidates: between two steps most regions are.

Maps larger than `MAX_DETECT_SIDE` cells a side are first reduced (area averaging) to
that size: radii of at least a few cells need no finer grid, and the Hough transform's
cost grows with the image and the radius range in pixels.

Because s = 1 yields many overlapping candidates, we then do what MATLAB's metric-based
ranking does implicitly: keep candidates with at most `max_spill` of their disc outside
the region, and choose among them greedily (greedy set cover) the ones that add
the most uncovered region (of equal gains, the one of least spill), until a circle adds
fewer than `min_gain` cells. The discs are bit masks of grid rows, so that each round
of the greedy counts every candidate's gain in a few array operations.

`coverage` measures the result: the share of the region inside some circle, and the
share of the circles' area (their union, on the grid) that lies outside the region.
"""

from __future__ import annotations

import functools

import numpy as np

from planner.scenario.grid import Extent

MAX_DETECT_SIDE = 160
# How far beyond a region's cells its image can differ from zero: the 5 x 5 blur (two
# cells), the edge filter's 3 x 3 gradient (one) and one cell to spare.
_SEEN = 4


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
    s = (flat.take(at + right_of[r]) - flat.take(at + left_of[r])).sum(axis=1)
    return s & 0xFFFF, s >> 16


# Bits per word of the disc masks: a grid row of nx cells is ceil(nx / 64) words.
_WORD = 64
# _PREFIX[t]: the word whose low t bits are set.
_PREFIX = np.array([(1 << t) - 1 for t in range(_WORD + 1)], dtype=np.uint64)


def _row_bits(B: np.ndarray, above: int, below: int) -> np.ndarray:
    """The map as bits, one row of words per grid row (cell x of a row is bit x % 64 of
    word x // 64), between `above` and `below` rows of zeros for rows off the grid."""
    ny, nx = B.shape
    padded = np.zeros((above + ny + below, -(-nx // _WORD) * _WORD), bool)
    padded[above:above + ny, :nx] = B
    return np.packbits(padded, axis=1, bitorder="little").view(np.uint64)


def _disc_masks(B: np.ndarray, cand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The grid cells inside each candidate disc, by the test
    (x - cx)^2 + (y - cy)^2 <= r^2, as bit masks of the rows they meet: candidate k
    holds, in grid row top[k] + j, the cells whose bits are set in masks[k, j] (in
    `_row_bits`'s layout; a row off the grid holds nothing, whatever its mask). A disc
    meets each row in one run of columns, so the work is k x (rows of a disc), not
    k x cells. Returns (top, masks)."""
    nx = B.shape[1]
    cx, cy, r2 = cand[:, :1], cand[:, 1:2], cand[:, 2:3] ** 2
    # Only the rows a disc can reach: a window of 2R + 1 rows about its centre row.
    reach = int(np.ceil(cand[:, 2].max())) + 1
    top = np.floor(cand[:, 1]).astype(np.intp) - reach
    dy2 = (top[:, None] + np.arange(2 * reach + 1) - cy) ** 2
    # The run of a row from the square root. Where the test sits exactly on the boundary
    # (the 3-4-5 cells of a whole-cell centre, say), both sides are exact; elsewhere they
    # could part only for a cell within rounding error (1e-13 cells) of the circle.
    d2 = r2 - dy2
    h = np.sqrt(np.maximum(d2, 0.0))
    lo, hi = np.ceil(cx - h), np.where(d2 >= 0, np.floor(cx + h), -1.0)  # -1: no run
    # Per word, the run's first bit and one past its last, clipped to the word: the
    # mask is the bits below the second and not below the first (none when empty).
    # Words come first here and last in the result: numpy is slow on a short last axis.
    start = np.arange(0, nx, _WORD)[:, None, None]
    first = _clamp(lo.astype(np.intp) - start, 0, _WORD)
    stop = _clamp(hi.astype(np.intp) + 1 - start, 0, _WORD)
    return top, np.stack(tuple(_PREFIX.take(stop) & ~_PREFIX.take(first)), axis=-1)


def _greedy_cover(B: np.ndarray, top: np.ndarray, masks: np.ndarray, min_gain: int) -> list[int]:
    """Greedy set cover of the region cells of `B` by the candidate discs given as row
    masks (`_disc_masks`): the indices of the candidates chosen, each the one that adds
    the most uncovered cells (the first of them on a tie), until none adds `min_gain`.

    Each round recounts every candidate at once, as the bits set both in its masks and
    in the uncovered rows: a few array operations on k x rows x words words, whatever
    the size of the region. (Cells off the grid are never in the region, so a mask may
    hold them.)"""
    k_all, height = masks.shape[:2]
    above = max(0, -int(top.min()))
    uncovered = _row_bits(B, above, max(0, int(top.max()) + height - B.shape[0]))
    first = top + above  # of each window, in `uncovered`
    rows = first[:, None] + np.arange(height)
    # Summing each candidate's counts as a product with ones: numpy's sum of uint8 is
    # slower, and the sums (a few thousand at most) are exact in float32.
    ones = np.ones(masks[0].size, np.float32)
    outside = ~masks
    chosen: list[int] = []
    while True:
        hits = uncovered.take(rows, axis=0)
        hits &= masks
        gain = np.bitwise_count(hits).reshape(k_all, -1).astype(np.float32) @ ones
        k = int(gain.argmax())
        if gain[k] < min_gain:
            return chosen
        chosen.append(k)
        # Rows off the grid are zeros, and ANDing keeps them so.
        uncovered[first[k]:first[k] + height] &= outside[k]


def _regions(cv2, B: np.ndarray, pad: int, margin: int) -> list[tuple[int, int, np.ndarray]]:
    """The hot regions of `B`, each as the image the Hough transform searches: the map
    reflected by `pad` cells at the border (see the module docstring), with only this
    region's cells set, cropped to them widened by `margin`; as (x0, y0, image), (x0, y0)
    being the crop's corner in the reflected map. Cells closer than the blur's reach
    (two cells) count as one region, as the blur would join their edges anyway."""
    u8 = B.view(np.uint8)
    image = cv2.copyMakeBorder(u8 * np.uint8(255), pad, pad, pad, pad, cv2.BORDER_REFLECT)
    n, labels = cv2.connectedComponents(cv2.dilate(u8, np.ones((5, 5), np.uint8)),
                                        connectivity=8, ltype=cv2.CV_16U)
    if n <= 2:
        x0, y0, win = _window(image, cv2.boundingRect(image), margin)
        return [(x0, y0, image[win])]
    labels = cv2.copyMakeBorder(labels, pad, pad, pad, pad, cv2.BORDER_REFLECT)
    out = []
    for i in range(1, n):
        mine = (labels == i).view(np.uint8)
        # `mine` is the region grown by two cells (the dilation above)
        x0, y0, win = _window(mine, cv2.boundingRect(mine), margin - 2)
        out.append((x0, y0, image[win] * mine[win]))
    return out


def _window(image: np.ndarray, bbox: tuple[int, int, int, int],
            margin: int) -> tuple[int, int, tuple[slice, slice]]:
    """The box `bbox` (x, y, w, h) widened by `margin`, clipped to `image`: its corner
    (x0, y0) and its slices."""
    x, y, w, h = bbox
    x0, y0 = max(0, x - margin), max(0, y - margin)
    return x0, y0, (slice(y0, y + h + margin), slice(x0, x + w + margin))


def _hough(cv2, image: np.ndarray, corner: tuple[int, int], r_lo: int, r_hi: int,
           param2: int) -> np.ndarray:
    """Candidate circles (x, y, r) found in `image`, in pixels of the map (float64):
    `corner` is where the image's pixel (0, 0) lies in the map. The image is blurred
    first so that the gradient directions of a binary image are meaningful."""
    found = cv2.HoughCircles(
        cv2.GaussianBlur(image, (5, 5), 1.0), cv2.HOUGH_GRADIENT, dp=1, minDist=2,
        param1=100, param2=param2, minRadius=r_lo, maxRadius=r_hi,
    )
    if found is None:
        return np.zeros((0, 3))
    return found[0] + np.array([corner[0], corner[1], 0.0])


def detect_circles(
    binary_map: np.ndarray,
    extent: Extent,
    r_min: float,
    r_max: float,
    sensitivity: float = 1.0,
    max_spill: float = 0.1,
    min_gain: int = 3,
    memo: dict | None = None,
) -> np.ndarray:
    """Eq. 9: circles approximating the True regions of `binary_map`.

    Returns an array (k, 3) of (x, y, r) in domain units; k = 0 for an empty map.

    `memo`, if given, is a dict that the caller keeps from one call to the next (an
    agent's, say): a hot region whose image is unchanged since the last call keeps its
    Hough candidates instead of being searched again. The circles are the same with or
    without it; it holds only the last call's regions.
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

    # Each hot region is searched on its own, so that a circle gets no votes from the
    # edges of another region.
    found, searched = [], {}
    # A region's image reaches `_SEEN` cells beyond its cells: all the blur and the edge
    # filter can see, and less area for the Hough transform to vote in (its cost grows
    # with it). A circle centred further out has over half its disc outside its region:
    # with a spill limit below one half it survives only where it lies over another
    # region, which has circles of its own search there. The cover took none of those:
    # the circles are the same as with the old reach on 1,068 maps, and a test says so.
    margin = _SEEN if max_spill < 0.5 else r_hi + 2
    for x0, y0, image in _regions(cv2, B, r_hi, margin):
        if memo is None:
            found.append(_hough(cv2, image, (x0 - r_hi, y0 - r_hi), r_lo, r_hi, param2))
            continue
        key = (x0, y0, image.shape, image.tobytes(), r_lo, r_hi, param2)
        c = memo.get(key)
        searched[key] = c if c is not None else _hough(
            cv2, image, (x0 - r_hi, y0 - r_hi), r_lo, r_hi, param2)
        found.append(searched[key])
    if memo is not None:
        memo.clear()
        memo.update(searched)
    cand = np.concatenate(found) if len(found) > 1 else found[0]
    if len(cand) == 0:
        return np.zeros((0, 3))

    # Keep candidates that stay mostly inside the region, the least spill first: the
    # greedy takes the first of equal gains.
    area, outside = _outside_counts(B, cand)
    keep = (area > 0) & (outside <= max_spill * area)
    if not keep.any():
        return np.zeros((0, 3))
    cand = cand[keep][np.argsort(outside[keep] / area[keep], kind="stable")]

    chosen = _greedy_cover(B, *_disc_masks(B, cand), min_gain)
    if not chosen:
        return np.zeros((0, 3))
    return cand[chosen] * np.array([dx, dy, cell]) + np.array([extent[0], extent[2], 0.0])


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
