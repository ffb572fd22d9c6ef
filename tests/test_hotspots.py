"""High-intensity map, Hough circles and their coverage."""

import numpy as np
import pytest

from planner.core.hotspots import coverage, detect_circles, high_intensity_map, inside_any
from planner.scenario import grid_points
from planner.scenario.fields import paper

pytestmark = pytest.mark.unit

EXTENT = (0.0, 1.0, 0.0, 1.0)


def disc_image(n, circles_px):
    yy, xx = np.mgrid[0:n, 0:n]
    img = np.zeros((n, n), dtype=bool)
    for cx, cy, r in circles_px:
        img |= (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
    return img


def test_map_thresholds_the_mean_strictly():
    m = np.array([0.5, 1.0, 1.5, 2.0])
    np.testing.assert_array_equal(high_intensity_map(m, (2, 2), 1.0), [[False, False],
                                                                       [True, True]])


def test_empty_map_gives_no_circles():
    assert detect_circles(np.zeros((50, 50), bool), EXTENT, 0.05, 0.15).shape == (0, 3)


@pytest.mark.parametrize("planted", [
    [(30, 40, 10)],
    [(25, 25, 8), (70, 60, 12), (40, 80, 6)],
])
def test_planted_circles_are_found_within_one_cell(planted):
    n = 100
    img = disc_image(n, planted)
    circles = detect_circles(img, (0, 99, 0, 99), 5, 15)
    for cx, cy, r in planted:
        d = np.hypot(circles[:, 0] - cx, circles[:, 1] - cy) + np.abs(circles[:, 2] - r)
        best = circles[np.argmin(d)]
        assert abs(best[0] - cx) <= 1 and abs(best[1] - cy) <= 1, (best, (cx, cy, r))
        assert abs(best[2] - r) <= 1


def test_paper_field_is_covered():
    """The issue's target: >= 90% of the true region covered, spill <= 25%."""
    T = grid_points((0, 1), (0, 1), 100)
    B = high_intensity_map(paper(T), (100, 100), 1.0)
    circles = detect_circles(B, EXTENT, 0.05, 0.15, sensitivity=1.0)
    cov, spill = coverage(circles, B, EXTENT)
    assert cov >= 0.90
    assert spill <= 0.25
    assert np.all((circles[:, 2] >= 0.05 - 0.01) & (circles[:, 2] <= 0.15 + 0.01))


def test_a_region_is_searched_on_its_own():
    """A circle gets no votes from the edges of another region: a region's circles are
    the same beside another region as alone, once they are far enough apart not to be
    one region (the blur's reach)."""
    left = disc_image(100, [(30, 50, 12)])
    right = disc_image(100, [(57, 47, 9), (63, 62, 7)])  # 6 cells from the left one
    both = detect_circles(left | right, EXTENT, 0.05, 0.15)
    alone = np.concatenate([detect_circles(left, EXTENT, 0.05, 0.15),
                            detect_circles(right, EXTENT, 0.05, 0.15)])
    key = np.lexsort(both.T)
    np.testing.assert_array_equal(both[key], alone[np.lexsort(alone.T)])


def test_the_memo_changes_nothing_and_keeps_unchanged_regions():
    """With a memo kept from call to call, the circles are those without it; a region
    whose cells did not change keeps its candidates, and one that changed is searched
    again."""
    T = grid_points((0, 1), (0, 1), 100)
    B = high_intensity_map(paper(T), (100, 100), 1.0)
    edge = B.copy()
    edge[60:, :] = False  # of the field's three regions (rows 0-14, 36-63, 85-99), the
    assert edge.sum() < B.sum()  # middle one shrinks and the top one goes
    memo: dict = {}
    kept = []
    for m in (B, B, edge):
        before = dict(memo)
        np.testing.assert_array_equal(detect_circles(m, EXTENT, 0.05, 0.15, memo=memo),
                                      detect_circles(m, EXTENT, 0.05, 0.15))
        kept.append(sum(memo[k] is before.get(k) for k in memo))
    assert kept == [0, 3, 1]  # the same map again: nothing searched; then one kept
    assert len(memo) == 2  # the last map's regions only


def test_lower_sensitivity_finds_fewer_circles():
    T = grid_points((0, 1), (0, 1), 100)
    B = high_intensity_map(paper(T), (100, 100), 1.0)
    many = detect_circles(B, EXTENT, 0.05, 0.15, sensitivity=1.0)
    few = detect_circles(B, EXTENT, 0.05, 0.15, sensitivity=0.5)
    assert len(few) < len(many)


def test_coverage_on_hand_made_cases():
    B = np.zeros((11, 11), bool)
    B[:, :6] = True  # left half, x <= 0.5
    assert coverage(np.zeros((0, 3)), B, EXTENT) == (0.0, 0.0)
    cov, spill = coverage(np.array([[0.0, 0.0, 10.0]]), B, EXTENT)
    assert cov == 1.0 and spill == pytest.approx(5 / 11)


def test_inside_any_is_strict():
    c = np.array([[0.5, 0.5, 0.25]])  # exact in binary, so the boundary point is exact
    assert inside_any(np.array([[0.5, 0.5], [0.75, 0.5], [0.9, 0.9]]), c).tolist() == [
        True, False, False]


def _brute_counts(B, c):
    """Cells of the grid in each disc rounded to whole pixels, and those outside B."""
    ny, nx = B.shape
    yy, xx = np.mgrid[0:ny, 0:nx]
    area, outside = [], []
    for x, y, r in c:
        cx, cy = np.clip(np.rint([x, y]).astype(int), 0, [nx - 1, ny - 1])
        r = int(np.rint(r))
        disc = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
        area.append(disc.sum())
        outside.append((disc & ~B).sum())
    return np.array(area), np.array(outside)


def _greedy_reference(member, min_gain):
    """The plain greedy on a boolean membership matrix: each round, the first candidate
    of the most uncovered cells, until none adds min_gain."""
    covered = np.zeros(member.shape[1], dtype=bool)
    chosen = []
    while True:
        gains = (member & ~covered).sum(axis=1)
        k = int(np.argmax(gains))
        if gains[k] < min_gain:
            return chosen
        chosen.append(k)
        covered |= member[k]


def _unpack_masks(B, top, masks):
    """Per candidate, the grid cells its row masks hold, as a boolean image."""
    ny, nx = B.shape
    bits = np.unpackbits(masks.view(np.uint8), axis=-1, bitorder="little")
    bits = bits.reshape(masks.shape[0], masks.shape[1], -1)[:, :, :nx].astype(bool)
    member = np.zeros((len(top), ny, nx), dtype=bool)
    for k in range(len(top)):
        for j in range(masks.shape[1]):
            if 0 <= top[k] + j < ny:  # rows off the grid hold nothing
                member[k, top[k] + j] = bits[k, j]
    return member


@pytest.mark.parametrize("seed", range(6))
def test_fast_counts_members_and_cover_match_the_direct_computation(seed):
    from planner.core.hotspots import _disc_masks, _greedy_cover, _outside_counts

    rng = np.random.default_rng(seed)
    n = int(rng.integers(20, 90))
    B = disc_image(n, [(rng.uniform(0, n), rng.uniform(0, n), rng.uniform(3, 15))
                       for _ in range(int(rng.integers(1, 5)))])
    B ^= rng.random(B.shape) < 0.03  # ragged edges and specks
    k = 80
    c = np.column_stack([rng.uniform(-10, n + 10, k), rng.uniform(-10, n + 10, k),
                         rng.uniform(1, 16, k)])
    c[: k // 2, :2] = np.floor(c[: k // 2, :2]) + 0.5  # Hough's half-pixel centres
    c[: k // 4, 2] = np.rint(c[: k // 4, 2])  # and radii exactly on cell boundaries
    c[k // 2: 3 * k // 4] = np.rint(c[k // 2: 3 * k // 4])  # whole-cell centres: 3-4-5 ties
    area, outside = _outside_counts(B, c)
    ref_area, ref_outside = _brute_counts(B, c)
    np.testing.assert_array_equal(area, ref_area)
    np.testing.assert_array_equal(outside, ref_outside)
    yy, xx = np.mgrid[0:n, 0:n]
    direct = ((xx[None] - c[:, 0, None, None]) ** 2 + (yy[None] - c[:, 1, None, None]) ** 2
              <= c[:, 2, None, None] ** 2)
    top, masks = _disc_masks(B, c)
    np.testing.assert_array_equal(_unpack_masks(B, top, masks), direct)
    for min_gain in (1, 3, 10):
        assert _greedy_cover(B, top, masks, min_gain) == _greedy_reference(direct[:, B],
                                                                             min_gain)


def test_a_region_image_four_cells_wide_gives_the_circles_of_one_as_wide_as_r_max(
        monkeypatch):
    """Each region's Hough image reaches 4 cells beyond its cells, not r_max (+ the blur):
    the circles are the same either way, on random maps of 2-8 discs with ragged edges
    and specks, near the border too. (Of these maps, 3 of 40 keep other candidates
    through the spill filter: circles of one region lying over another; the cover takes
    none of them.)"""
    from planner.core import hotspots

    r_max_cells = 15
    tight, wide = [], []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        B = disc_image(100, [(rng.uniform(-5, 105), rng.uniform(-5, 105), rng.uniform(4, 20))
                             for _ in range(int(rng.integers(2, 9)))])
        B ^= rng.random(B.shape) < 0.02
        tight.append(detect_circles(B, EXTENT, 0.05, 0.15))
        with monkeypatch.context() as m:
            m.setattr(hotspots, "_SEEN", r_max_cells + 2)
            wide.append(detect_circles(B, EXTENT, 0.05, 0.15))
    assert sum(len(c) for c in tight) > 200
    for a, b in zip(tight, wide, strict=True):
        np.testing.assert_array_equal(a, b)
