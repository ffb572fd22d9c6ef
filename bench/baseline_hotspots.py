"""The baseline of `make bench`'s detect_circles figure: planner.core.hotspots.detect_circles as it
was before issue 15 (commit 0c5c509), kept verbatim so that each run of the bench measures
the current code against it on the same maps, as the GP figure measures against
scikit-learn. Not used by gpht itself."""

from __future__ import annotations

import heapq

import cv2
import numpy as np

Extent = tuple[float, float, float, float]  # (x_min, x_max, y_min, y_max) of the grid
MAX_DETECT_SIDE = 160


def _cell(binary_map: np.ndarray, extent: Extent) -> tuple[float, float]:
    ny, nx = binary_map.shape
    return (extent[1] - extent[0]) / (nx - 1), (extent[3] - extent[2]) / (ny - 1)


def _outside_counts(B: np.ndarray, circles_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per circle (rounded to whole pixels): the grid cells inside it, and those of them
    outside the region. Each disc is a stack of row spans, and each span's count is a
    difference of row-wise prefix sums, so the cost is O(candidates x radius)."""
    ny, nx = B.shape
    cx = np.clip(np.rint(circles_px[:, 0]).astype(int), 0, nx - 1)
    cy = np.clip(np.rint(circles_px[:, 1]).astype(int), 0, ny - 1)
    r = np.rint(circles_px[:, 2]).astype(int)
    pad = int(r.max()) + 1
    # Zero padding: cells off the grid count neither as area nor as spill.
    planes = np.zeros((2, ny + 2 * pad, nx + 2 * pad))
    planes[0, pad:-pad, pad:-pad] = 1.0
    planes[1, pad:-pad, pad:-pad] = ~B
    prefix = np.concatenate([np.zeros((2, ny + 2 * pad, 1)), np.cumsum(planes, axis=2)], axis=2)
    dy = np.arange(-pad + 1, pad)[None, :]  # offsets of the rows a disc may touch
    half = np.sqrt(np.maximum(r[:, None] ** 2 - dy**2, 0)).astype(int)
    valid = np.abs(dy) <= r[:, None]
    rows = cy[:, None] + dy + pad
    right = cx[:, None] + half + 1 + pad
    left = cx[:, None] - half + pad
    spans = prefix[:, rows, right] - prefix[:, rows, left]
    counts = np.where(valid[None], spans, 0.0).sum(axis=2)
    return counts[0], counts[1]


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

    # Which region cells each kept candidate covers (candidates x region cells).
    ry, rx = np.nonzero(B)
    d2 = (rx[None, :] - cand[:, :1]) ** 2 + (ry[None, :] - cand[:, 1:2]) ** 2
    member = d2 <= cand[:, 2:3] ** 2

    # Lazy greedy set cover: a candidate's gain only shrinks as others are chosen.
    covered = np.zeros(len(rx), dtype=bool)
    heap = [(-int(g), k) for k, g in enumerate(member.sum(axis=1))]
    heapq.heapify(heap)
    chosen: list[int] = []
    while heap:
        _, k = heapq.heappop(heap)
        gain = int(np.count_nonzero(member[k] & ~covered))
        if gain < min_gain:
            continue
        if heap and gain < -heap[0][0]:
            heapq.heappush(heap, (-gain, k))
            continue
        chosen.append(k)
        covered |= member[k]

    px = cand[chosen]
    return np.column_stack([
        extent[0] + px[:, 0] * dx, extent[2] + px[:, 1] * dy, px[:, 2] * cell
    ]) if chosen else np.zeros((0, 3))
