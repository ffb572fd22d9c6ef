r"""Method `safe`: uncertainty-aware and path-aware avoidance.

GP-HT judges only the measurement points, and by the GP mean alone. `safe` changes
three things, and keeps the paper's circles as a logged summary:

1. The unsafe set is the upper confidence bound's level set (as in SafeOpt and
   level-set estimation):  U_t = { x : mu_t(x) + kappa sigma_t(x) > g_thresh }, with
   kappa = `hotspots.kappa`. Where the GP has not looked, sigma is large and so is U.
2. A planned point in U moves to the nearest grid cell outside U (an exact Euclidean
   distance transform), not by a random push along one axis. Method `safe-seek` moves
   it instead to the cell outside U of highest posterior variance among those at most
   `SLACK` length scales (beta) farther than the nearest one: the points of a small hot
   region then no longer pile onto one stretch of its edge. That pays on fields of
   small hot regions and costs on large ones (docs/safe.md has the figures), so it is
   a method of its own, not the default.
3. The leg from the vehicle to the next point is checked against U, and routed round
   it (`planner.core.nofly.detour`, which also keeps off a survey area's no-fly
   cells) when it crosses; the remaining points are visited in
   a short order (nearest neighbour, then 2-opt), re-optimised whenever points move.

Keeping the map while staying out
---------------------------------
At the start sigma = alpha everywhere, so for kappa alpha >= g_thresh - (prior mean)
every unvisited cell is in U and the method can only creep out from where it has
measured; kappa is therefore set below that (0.75 in the shipped scenarios, where
alpha = g_thresh = 1). Two rules keep the random, space-filling design of the plan,
and so the accuracy, while U changes under it:

* Moves are made from `intent`, where each point was meant to be, afresh at every
  step: a point pushed out of a region that later proves safe goes back.
* Deferral: when the next point is in U but one of the next `HORIZON` points is not,
  the vehicle flies on to that one and the unsafe ones go to the end of the plan (the
  `deferred` tail, visited in its own short order), once each, to be judged again when
  the map around them is known. Only a point that cannot be put off is moved now.

State (on `AgentState`)
-----------------------
* `plan` stays the measurement points only; a measurement is taken at plan[0] alone.
* `route` (k, 2) holds the via-points of the leg to plan[0], in flying order; they are
  not measurement points. A driver flies position -> route... -> plan[0] and measures
  at plan[0]; the mission it uploads is `mission(state)`: route then plan, with a
  parallel `is_measurement` mask. The route is recomputed at every step.
* `unsafe` is U on the test grid (rows = y), for logging next to the eq. 8 map.
* `intent` (parallel to `plan`) is where each point was meant to be; `deferred` is how
  many points at the end of the plan were put off; `deferred_once` their intents.
* `order_changes`, `detours` count the steps that reordered the plan and that routed a
  leg; `StepResult.reordered` and `StepResult.route` report them per step, and
  `StepResult.plan_changed` is True for any of moves, reordering or a route, so a
  driver re-uploads. `StepResult.moved` counts plan points whose position changed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.ndimage import distance_transform_edt

from planner.core import nofly, routing
from planner.core.methods import Replan
from planner.scenario.grid import Extent

if TYPE_CHECKING:
    from planner.core.agent import AgentState

HORIZON = 3  # how far ahead deferral looks for a safe next point
DEFER = True  # put off unsafe next points rather than move them at once
SLACK = 0.5  # a moved point may land this many length scales beyond the nearest safe cell


def unsafe_set(mean: np.ndarray, var: np.ndarray, shape: tuple[int, int], threshold: float,
               kappa: float) -> np.ndarray:
    """U: True where mu + kappa sigma exceeds the threshold, as an image (rows = y)."""
    ucb = np.asarray(mean) + kappa * np.sqrt(np.maximum(np.asarray(var), 0.0))
    return ucb.reshape(shape) > threshold


@dataclass(frozen=True)
class Moved:
    """Points after the move, which rows moved, and how many had nowhere to go."""

    points: np.ndarray
    moved: np.ndarray
    failed: int


def nearest_safe(points: np.ndarray, unsafe: np.ndarray, extent: Extent,
                 var: np.ndarray | None = None, slack: float = 0.0) -> Moved:
    """Move each point whose grid cell is in `unsafe` to the centre of the nearest cell
    that is not (Euclidean, in domain units). With `var` (the posterior variance as an
    image like `unsafe`) and `slack` > 0, it goes instead to the safe cell of highest
    variance (the nearer of equals) among those at most `slack` farther from the point
    than that nearest cell. With no safe cell at all, nothing moves and every unsafe
    point counts as failed."""
    p = np.array(points, dtype=float, copy=True).reshape(-1, 2)
    U = np.asarray(unsafe, dtype=bool)
    rc = routing.cell_of(p, extent, U.shape)
    bad = U[rc[:, 0], rc[:, 1]]
    if not bad.any():
        return Moved(p, bad, 0)
    if U.all():
        return Moved(p, np.zeros(len(p), dtype=bool), int(bad.sum()))
    ny, nx = U.shape
    dx, dy = (extent[1] - extent[0]) / (nx - 1), (extent[3] - extent[2]) / (ny - 1)
    _, (ri, ci) = distance_transform_edt(U, sampling=(dy, dx), return_indices=True)
    r, c = ri[rc[bad, 0], rc[bad, 1]], ci[rc[bad, 0], rc[bad, 1]]
    if var is not None and slack > 0:
        r, c = _most_uncertain(p[bad], r, c, U, np.asarray(var).reshape(U.shape), extent,
                               (dx, dy), slack)
    p[bad] = np.column_stack([extent[0] + c * dx, extent[2] + r * dy])
    return Moved(p, bad, 0)


def _most_uncertain(points: np.ndarray, r: np.ndarray, c: np.ndarray, U: np.ndarray,
                    var: np.ndarray, extent: Extent, spacing: tuple[float, float],
                    slack: float) -> tuple[np.ndarray, np.ndarray]:
    """For each point, with (r, c) its nearest safe cell: the safe cell of highest
    variance within that cell's distance plus `slack`, searched in the window of cells
    that distance can reach (so the nearest cell is always a candidate)."""
    ny, nx = U.shape
    dx, dy = spacing
    r, c = r.copy(), c.copy()
    for j, (x, y) in enumerate(points):
        reach = np.hypot(extent[0] + c[j] * dx - x, extent[2] + r[j] * dy - y) + slack
        c0, c1 = (max(0, int(np.floor((x - reach - extent[0]) / dx))),
                  min(nx, int(np.ceil((x + reach - extent[0]) / dx)) + 1))
        r0, r1 = (max(0, int(np.floor((y - reach - extent[2]) / dy))),
                  min(ny, int(np.ceil((y + reach - extent[2]) / dy)) + 1))
        gx = extent[0] + np.arange(c0, c1) * dx - x
        gy = extent[2] + np.arange(r0, r1) * dy - y
        d = np.hypot(gy[:, None], gx[None, :])
        ok = ~U[r0:r1, c0:c1] & (d <= reach * (1 + 1e-9))
        # Highest variance first, then the nearest: one lexicographic pick.
        rows, cols = np.nonzero(ok)
        best = np.lexsort((d[rows, cols], -var[r0:r1, c0:c1][rows, cols]))[0]
        r[j], c[j] = r0 + rows[best], c0 + cols[best]
    return r, c


def prepare(state: AgentState) -> None:
    """Before the first leg: put the initial plan in a short visiting order."""
    if len(state.plan) > 1:
        state.plan = state.plan[routing.order(state.position, state.plan)]
        state.order_changes += 1
    state.intent = state.plan.copy()


def _reorder(state: AgentState) -> bool:
    """2-opt the active part from the position and the deferred tail after it, each from
    its current order (nearly optimal already after small moves); the intended points
    are permuted with the plan."""
    n, k = len(state.plan), state.deferred
    idx = np.arange(n)
    head, tail = idx[: n - k], idx[n - k:]
    if len(head):
        head = head[routing.order(state.position, state.plan[head], np.arange(len(head)))]
    if len(tail):
        start = state.plan[head[-1]] if len(head) else state.position
        tail = tail[routing.order(start, state.plan[tail], np.arange(len(tail)))]
    perm = np.concatenate([head, tail])
    assert state.intent is not None  # `safe` keeps the intended points beside its plan
    state.plan, state.intent = state.plan[perm], state.intent[perm]
    return not np.array_equal(perm, idx)


def replan(state: AgentState, horizon: int = HORIZON, defer: bool = DEFER,
           upper_bound: bool = True, route: bool = True, seek: bool = False) -> Replan:
    """The `safe` part of a step, after the GP update: unsafe set, moves, order, route.
    Ablations: without `upper_bound` the unsafe set is the mean's alone (kappa = 0);
    without `route` the legs are flown straight. With `seek` (`safe-seek`) a point moves
    to the most uncertain safe cell near the nearest one."""
    cfg = state.config
    kappa = cfg.kappa if upper_bound else 0.0
    # A method that senses on the way judges U by its safety model (the measurements
    # and the sentinel readings); the estimate is the measurements' alone.
    model = state.safety if state.safety is not None else state.gp
    U = unsafe_set(model.mean, model.var, cfg.grid_shape, cfg.threshold, kappa)
    state.unsafe = U
    F = cfg.forbidden  # a survey area's no-fly cells: never a place to be or to cross
    off = U if F is None else U | F
    state.route = np.zeros((0, 2))
    n = len(state.plan)
    if n == 0:
        return Replan(0, 0, False, 0)
    if state.intent is None or len(state.intent) != n:
        state.intent = state.plan.copy()
    touched = False
    state.deferred = min(state.deferred, n)
    if state.deferred == n:  # only deferred points are left: they are due now
        state.deferred, touched = 0, True
    h = min(horizon, n - state.deferred)
    rc = routing.cell_of(state.intent[:h], cfg.extent, U.shape)
    ok = np.nonzero(~off[rc[:, 0], rc[:, 1]])[0]
    lead = [tuple(p) for p in state.intent[: ok[0]]] if defer and len(ok) else []
    if lead and not any(p in state.deferred_once for p in lead):
        # The next points are unsafe only for now: fly on to the first safe one and come
        # back to them at the end, when the map around them is known.
        j = len(lead)
        state.intent = np.vstack([state.intent[j:], state.intent[:j]])
        state.plan = np.vstack([state.plan[j:], state.plan[:j]])
        state.deferred += j
        state.deferred_once.update(lead)
        touched = True
    # Every point is placed afresh from where it was meant to be, so a point pushed out
    # of a region that later proves safe goes back.
    m = nearest_safe(state.intent, off, cfg.extent, model.var.reshape(U.shape),
                     SLACK * model.beta if seek else 0.0)
    changed = np.any(m.points != state.plan, axis=1)
    state.plan = m.points
    moved = int(changed.sum())
    reordered = False
    if moved or touched:
        reordered = _reorder(state) or touched
        state.order_changes += int(reordered)
    if route and routing.leg_crosses(off, cfg.extent, state.position, state.plan[0]):
        state.route = nofly.detour(cfg, state.position, state.plan[0], U)
        state.detours += int(len(state.route) > 0)
    return Replan(moved, m.failed, reordered, len(state.route))
