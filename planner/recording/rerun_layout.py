"""What a gpht recording looks like in the Rerun viewer: the blueprint, the colours, and
the geometry that puts domain points, images and outlines in one pixel space.

Images are in pixel coordinates (u right, v down; test-grid node (i, j) is the centre of
pixel (j, ny - 1 - i)), so every point, outline and circle is converted to pixels and
one Spatial2DView lines them up. Nothing here logs; `planner.recording.rerun_log` does.

The blueprint (one per run kind, the same in every file and live stream of a run):

    left:  one row per agent: its estimate | its sigma | the truth, each with the agent's
           hot-region outline, its circles (clipped to the domain) and its position
    right: the team view (every agent's measurements coloured by the value read, each
           vehicle's trail over the last TRAIL_STEPS steps), one plot per quantity in
           its own units, and the event log with an agent column
"""

from __future__ import annotations

from typing import Any

import numpy as np

from planner.scenario.grid import Extent

COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
          (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
TEAM_COLOR = (235, 235, 235)
HOT_COLOR = (255, 60, 60)  # the hot-region outline
CIRCLE_COLOR = (255, 255, 255)
FIELD_COLORMAP = "viridis"  # estimate, truth and the measurement cloud
SIGMA_COLORMAP = "magma"
FIELD_LEVELS = 1024  # colour classes of the estimate and truth: tooltips to 0.1% of range
SIGMA_LEVELS = 256  # sigma is read off its colour, not its digits
TRAIL_STEPS = 3  # the team view shows each vehicle's last few legs, not the whole tangle

# One plot per quantity: (entity leaf under /metrics, title, unit). A run kind lists the
# quantities its drivers record, so no plot is left empty.
# The legend goes in the corner its curves leave free: errors fall, counts rise.
PLOTS: dict[str, tuple[str, str, str]] = {
    "rmse": ("rmse", "field units", "LeftBottom"),
    "inside_count": ("measurements inside hot regions", "count", "LeftTop"),
    "path_exposure": ("path exposure", "field units x s", "LeftTop"),
    "uploads": ("mission uploads", "count", "LeftTop"),
    "latency_ms": ("upload latency", "ms", "RightTop"),
    "peers_met": ("peers met", "count", "LeftTop"),
}
RUN_KINDS: dict[str, tuple[str, ...]] = {
    # the offline simulator knows the truth while it runs
    "sim": ("rmse", "inside_count", "path_exposure", "peers_met"),
    # a flight: planners record uploads, latency and sharing; `gpht run` adds the
    # truth-based scores after the flight
    "flight": ("rmse", "inside_count", "uploads", "latency_ms", "peers_met"),
}


def color(agent: int) -> tuple[int, int, int]:
    return COLORS[(agent - 1) % len(COLORS)]


def to_pixels(points: np.ndarray, grid_shape: tuple[int, int], extent: Extent) -> np.ndarray:
    """Domain points (m, 2) to image pixel coordinates (u right, v down)."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    x0, x1, y0, y1 = extent
    ny, nx = grid_shape
    u = (p[:, 0] - x0) / (x1 - x0) * (nx - 1) + 0.5
    v = (y1 - p[:, 1]) / (y1 - y0) * (ny - 1) + 0.5
    return np.column_stack([u, v])


def to_image(values: np.ndarray, grid_shape: tuple[int, int]) -> np.ndarray:
    """Test-grid values (rows = y up) as an image (rows = y down)."""
    return np.ascontiguousarray(np.asarray(values).reshape(grid_shape)[::-1])


def from_image(image: np.ndarray) -> np.ndarray:
    """The inverse of `to_image`, flattened back to test-grid order."""
    return np.ascontiguousarray(image[::-1]).ravel()


def level_ids(values: np.ndarray, value_range: tuple[float, float],
              levels: int) -> np.ndarray:
    """Values as colour classes 0..levels-1 spread evenly over `value_range` (clipped to
    it): uint8 up to 256 levels, else uint16. A field image is a SegmentationImage of
    these classes, so that its tooltip names the quantity and its value (`field 0.117`),
    where a DepthImage's says "Depth"; Rerun 0.46's `Image` takes no colormap."""
    lo, hi = value_range
    t = (np.asarray(values, dtype=np.float64) - lo) / max(hi - lo, 1e-12)
    ids = np.rint(np.clip(t, 0.0, 1.0) * (levels - 1))
    return ids.astype(np.uint8 if levels <= 256 else np.uint16)


def level_values(ids: np.ndarray, value_range: tuple[float, float],
                 levels: int) -> np.ndarray:
    """The value each class stands for: the inverse of `level_ids` to half a level."""
    lo, hi = value_range
    return lo + np.asarray(ids, dtype=np.float64) * ((hi - lo) / (levels - 1))


def level_classes(name: str, value_range: tuple[float, float], colormap: str,
                  levels: int) -> list[tuple[int, str, tuple[int, int, int]]]:
    """(class id, tooltip label, colour) of every level: the annotation context that
    draws a `level_ids` image on `colormap` over `value_range`."""
    values = level_values(np.arange(levels), value_range, levels)
    rgb = value_colors(values, value_range, colormap)
    return [(i, f"{name} {v:.4g}", (int(r), int(g), int(b)))
            for i, (v, (r, g, b)) in enumerate(zip(values, rgb, strict=True))]


def value_colors(values: np.ndarray, value_range: tuple[float, float],
                 colormap: str = FIELD_COLORMAP) -> np.ndarray:
    """RGB (m, 3) uint8 of `values` on `colormap` over `value_range`. The colours are
    OpenCV's tables of matplotlib's colormaps (the same 256 colours, to a unit): a
    planner has OpenCV loaded for its circles, and matplotlib would cost it 0.4 s of
    start-up for the colours alone."""
    import cv2

    lo, hi = value_range
    t = np.clip((np.asarray(values, dtype=float) - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    index = np.minimum((t * 256).astype(np.int64), 255).astype(np.uint8)  # as matplotlib
    table = getattr(cv2, f"COLORMAP_{colormap.upper()}")
    return cv2.applyColorMap(index.reshape(-1, 1), table)[:, 0, ::-1].copy()  # BGR to RGB


def circle_strips(circles: np.ndarray, grid_shape: tuple[int, int], extent: Extent,
                  vertices: int = 40) -> list[np.ndarray]:
    """Circles (k, 3: x, y, r in domain units) as pixel polylines, cut where they leave
    the domain, so a circle past the edge neither shows outside the map nor stretches
    the view."""
    x0, x1, y0, y1 = extent
    t = np.linspace(0.0, 2.0 * np.pi, vertices + 1)
    strips: list[np.ndarray] = []
    for cx, cy, r in np.asarray(circles, dtype=float).reshape(-1, 3):
        pts = np.column_stack([cx + r * np.cos(t), cy + r * np.sin(t)])
        inside = (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
        if inside.all():
            strips.append(to_pixels(pts, grid_shape, extent))
            continue
        # Start at a point outside so that each run of inside points is one piece.
        shift = int(np.argmin(inside))
        pts, inside = np.roll(pts[:-1], -shift, axis=0), np.roll(inside[:-1], -shift)
        edges = np.flatnonzero(np.diff(np.r_[0, inside.astype(int), 0]))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            if b - a >= 2:
                strips.append(to_pixels(pts[a:b], grid_shape, extent))
    return strips


def hot_outline(binary_map: np.ndarray | None, grid_shape: tuple[int, int]) -> list[np.ndarray]:
    """The hot region's boundary as closed pixel polylines (image rows = y down)."""
    import cv2

    if binary_map is None:
        return []
    img = to_image(np.asarray(binary_map, dtype=np.uint8), grid_shape)
    contours, _ = cv2.findContours(img, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
    # A contour runs through pixel indices; pixel centres are at +0.5.
    return [np.vstack([c[:, 0, :], c[:1, 0, :]]).astype(np.float32) + 0.5
            for c in contours if len(c) >= 2]


# --- the blueprint -------------------------------------------------------------------

def _pairs(rrb: Any, views: list[Any]) -> Any:
    """Views two to a row, so an odd count leaves no empty cell."""
    rows = [rrb.Horizontal(*views[i:i + 2]) for i in range(0, len(views), 2)]
    return rows[0] if len(rows) == 1 else rrb.Vertical(*rows)


def _map_view(rrb: Any, name: str, background: str, agent: int, agents: list[int]) -> Any:
    return rrb.Spatial2DView(
        name=name, origin="/",
        contents=[background, f"/agents/{agent}/hot", f"/agents/{agent}/circles",
                  f"/agents/{agent}/plan", *(f"/agents/{j}/position" for j in agents)],
    )


def views(agents: list[int], kind: str = "sim") -> Any:
    """The viewport container for a run of `kind` (see RUN_KINDS) with `agents`."""
    import rerun.blueprint as rrb

    rows = [rrb.Horizontal(
        _map_view(rrb, f"agent {i}: estimate", f"/agents/{i}/estimate", i, agents),
        _map_view(rrb, f"agent {i}: sigma", f"/agents/{i}/sigma", i, agents),
        _map_view(rrb, f"agent {i}: truth", "/world/truth", i, agents),
    ) for i in agents]
    team = rrb.Spatial2DView(
        name="team: measurements and trails", origin="/",
        contents=["/world/frame", *(f"/agents/{i}/{leaf}" for i in agents
                                    for leaf in ("measurements", "trail", "position"))],
    )
    plots = []
    for q in RUN_KINDS[kind]:
        title, unit, corner = PLOTS[q]
        plots.append(rrb.TimeSeriesView(
            name=f"{title} [{unit}]", origin=f"/metrics/{q}",
            plot_legend=rrb.PlotLegend(corner=corner),
        ))
    # The body starts with the agent (`planner.recording.rerun_log`): the viewer's entity-path
    # column is too narrow to show which agent a line is from.
    events = rrb.TextLogView(
        name="events", origin="/events",
        columns=rrb.TextLogColumns(timeline_columns=["step"],
                                   text_log_columns=["LogLevel", "Body"]),
    )
    return rrb.Horizontal(
        rrb.Vertical(*rows),
        rrb.Vertical(team, _pairs(rrb, plots), events, row_shares=[3, 6, 2]),
        column_shares=[5, 4],
    )


def blueprint(agents: list[int], kind: str = "sim", *, shot: bool = False):
    """The default blueprint. `shot`: the variant `planner.recording.rerun_shot` renders: side
    panels hidden, and playback so fast that the viewer's autoplay ends on the last step
    at once (a blueprint cannot set the time cursor)."""
    import rerun.blueprint as rrb

    if shot:
        return rrb.Blueprint(
            views(agents, kind), rrb.BlueprintPanel(state="hidden"),
            rrb.SelectionPanel(state="hidden"),
            rrb.TimePanel(state="collapsed", timeline="step", fps=100000.0, loop_mode="off"),
        )
    return rrb.Blueprint(views(agents, kind), rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(timeline="step"))
