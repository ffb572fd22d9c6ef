"""The survey area's hard constraints, for every method: no planned point on a forbidden
cell, no leg over a no-fly zone.

`AgentConfig.forbidden` is an image over the test grid (rows = y), True where a node
lies outside the survey area or inside a no-fly zone, grown by `MARGIN` cells
(`forbidden_cells`): a leg is checked at half-cell samples and a cell is judged by its
centre, so the margin is what keeps a leg that passes every check off the zone itself.
Unlike method `safe`'s unsafe set, which a route may cross when nothing else is
shorter, these cells are impassable (`routing.detour(..., blocked=...)`).

* `keep_out(state)`: after a method's replan, a point on a forbidden cell moves to the
  nearest allowed one, and the leg to plan[0] is routed round the forbidden cells if it
  would cross them (method `safe` routes its leg itself, round both sets).
* `leg_vias(state, a, b)`: the via-points a later leg of the uploaded mission needs
  (`planner.core.agent.mission`), cached on the state: the zones never change.
* `detour(cfg, a, b, mask)`: the route all of these take. In a small area the margin
  can wall pockets of allowed cells off from each other (v^2 / 2a alone is 10 m at the
  defaults); a leg between two of them must cross it, and the route that crosses the
  fewest forbidden cells does not tell a margin cell from a zone's, so it may cut
  across the zone itself. Such a leg is routed again with the margin only costly and
  the cells the zones and the outside touch (`AgentConfig.core`) impassable.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from planner.core.agent import AgentConfig, AgentState

MARGIN = 1  # cells added round every forbidden node


def forbidden_cells(outside: np.ndarray) -> np.ndarray:
    """The planning mask: `outside` (True off the area or in a no-fly zone) grown by
    MARGIN cells."""
    from scipy.ndimage import binary_dilation

    return binary_dilation(np.asarray(outside, dtype=bool), iterations=MARGIN)


def crosses(forbidden: np.ndarray, extent, legs: np.ndarray) -> bool:
    """Whether any straight leg of the polyline `legs` (k, 2) passes a forbidden cell."""
    from planner.core import routing  # scipy: loaded only for a survey area

    return any(routing.leg_crosses(forbidden, extent, legs[i], legs[i + 1])
               for i in range(len(legs) - 1))


def detour(cfg: AgentConfig, a: np.ndarray, b: np.ndarray,
           mask: np.ndarray | None = None) -> np.ndarray:
    """Via-points (k, 2) for a -> b round `mask` (costly: method `safe`'s unsafe set)
    and never over the forbidden cells; if that is impossible, over the margin of the
    forbidden cells but never over the zones themselves (`cfg.core`), where it can.
    Without a survey area, simply round `mask`."""
    from planner.core import routing

    F = cfg.forbidden
    if F is None:
        assert mask is not None  # without an area only `safe` routes, round its mask
        return routing.detour(mask, cfg.extent, a, b)
    soft = np.zeros_like(F) if mask is None else np.asarray(mask, dtype=bool)
    route = routing.detour(soft, cfg.extent, a, b, blocked=F)
    if cfg.core is not None and crosses(cfg.core, cfg.extent, np.vstack([a, route, b])):
        route = routing.detour(soft | F, cfg.extent, a, b, blocked=cfg.core)
    return route


def keep_out(state: AgentState) -> tuple[int, int]:
    """Move plan points off forbidden cells and route the next leg round them; returns
    (points moved, via-points added). A no-op without a survey area."""
    cfg = state.config
    F = cfg.forbidden
    if F is None or not len(state.plan):
        return 0, 0
    from planner.core.safe import nearest_safe  # scipy: loaded only for a survey area
    m = nearest_safe(state.plan, F, cfg.extent)
    state.plan = m.points
    moved = int(m.moved.sum())
    legs = np.vstack([state.position, state.route.reshape(-1, 2), state.plan[0]])
    if not crosses(F, cfg.extent, legs):
        return moved, 0
    state.route = detour(cfg, state.position, state.plan[0])
    return moved, len(state.route)


def leg_vias(state: AgentState, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Via-points (k, 2) that keep the leg a -> b off the forbidden cells (none if the
    straight leg already is)."""
    cfg = state.config
    F = cfg.forbidden
    if F is None:
        return np.zeros((0, 2))
    from planner.core import routing
    key = np.concatenate([a, b]).astype(np.float64).tobytes()
    if key not in state.vias:
        state.vias[key] = (detour(cfg, a, b) if routing.leg_crosses(F, cfg.extent, a, b)
                           else np.zeros((0, 2)))
    return state.vias[key]
