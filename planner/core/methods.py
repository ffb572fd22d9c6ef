"""The planning methods behind one protocol, and the registry that names them.

After each step's GP update and hot-region map (eqs. 8, 9), an agent's method decides
what becomes of its remaining plan. A method is a small object with:

* `circles`: whether it needs eq. 9's circles (fitting them is the step's dearest part);
* `senses`: whether it reads the sensor on the way too (`planner.core.agent.sense`);
* `probes`: whether the first sentinel of a region sends the vehicle in to measure it once;
* `stream_noise`: with a method that senses, the noise variance (x alpha^2) with which
  its sentinels join the estimate too, or 0 for the estimate to be the measurements' alone;
* `prepare(state)`: once, before the first leg;
* `replan(state) -> Replan`: after each step, changing `state.plan` (and the method's own
  fields of the state) in place, and saying what it did.

`gp` leaves the plan alone (the paper's baseline), `gpht` relocates the points inside the
circles (section III-C), `safe` keeps the plan off the GP's upper-confidence unsafe set
and routes the legs round it (`planner.core.safe`, docs/safe.md). A new method is one
more entry in `METHODS` here and its name in `planner.scenario.METHODS`, which the
schema checks (a test keeps the two the same). The ablations of docs/ablation.md are
variants of the three: `gp+tour`, `gpht+tour`, `safe-mean`, `safe-noroute`; and
`safe-seek`, `safe` moving points to uncertain cells rather than the nearest, and
`safe-sense`, `safe-seek` that also heeds the readings streamed on the way, and
`safe-probe`, `safe-sense` that measures each region its sentinels find once (docs/safe.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from planner.core.relocation import relocate

if TYPE_CHECKING:
    from planner.core.agent import AgentState


@dataclass(frozen=True)
class Replan:
    """What a method did to the plan in one step."""

    moved: int  # points moved
    failed: int  # points it could not move
    reordered: bool = False  # the visiting order changed
    route: int = 0  # via-points on the leg to the next point


class Method(Protocol):
    @property
    def name(self) -> str: ...

    @property
    def circles(self) -> bool: ...

    @property
    def senses(self) -> bool: ...

    @property
    def probes(self) -> bool: ...

    @property
    def stream_noise(self) -> float: ...

    def prepare(self, state: AgentState) -> None: ...

    def replan(self, state: AgentState) -> Replan: ...


def tour(state: AgentState, current: np.ndarray | None = None) -> bool:
    """The plan put in `safe`'s short visiting order (nearest neighbour, then 2-opt, from
    `current` if given); whether it changed."""
    from planner.core import routing

    if len(state.plan) < 2:
        return False
    perm = routing.order(state.position, state.plan, current)
    state.plan = state.plan[perm]
    changed = not np.array_equal(perm, np.arange(len(perm)))
    state.order_changes += int(changed)
    return changed


@dataclass(frozen=True)
class Gp:
    """No avoidance: the plan is flown as drawn. `gp+tour` (an ablation) visits it in
    `safe`'s short order."""

    name: str = "gp"
    with_tour: bool = False
    circles = False
    senses = False
    probes = False
    stream_noise = 0.0

    def prepare(self, state: AgentState) -> None:
        if self.with_tour:
            tour(state)

    def replan(self, state: AgentState) -> Replan:
        return Replan(0, 0)


@dataclass(frozen=True)
class Gpht:
    """The paper's method: points inside a circle are relocated out of it, seeded per
    agent and step so that a run is reproducible. `gpht+tour` (an ablation) visits the
    plan in `safe`'s short order, optimised again after every move."""

    name: str = "gpht"
    with_tour: bool = False
    circles = True
    senses = False
    probes = False
    stream_noise = 0.0

    def prepare(self, state: AgentState) -> None:
        if self.with_tour:
            tour(state)

    def replan(self, state: AgentState) -> Replan:
        cfg = state.config
        if not len(state.circles):
            return Replan(0, 0)
        rng = np.random.default_rng([cfg.seed, cfg.agent, state.step, 3])
        rel = relocate(state.plan, state.circles, cfg.lo, cfg.hi, rng, cfg.max_tries,
                       forbidden=cfg.forbidden, extent=cfg.extent)
        state.plan = rel.plan
        moved = int(rel.moved.sum())
        reordered = self.with_tour and moved > 0 and tour(state, np.arange(len(state.plan)))
        return Replan(moved, rel.failed, bool(reordered))


@dataclass(frozen=True)
class Safe:
    """Upper-confidence avoidance with routed legs (`planner.core.safe`). Its ablations:
    `safe-mean` judges the unsafe set by the mean alone, `safe-noroute` flies straight.
    `safe-seek` moves a point to the most uncertain safe cell near the nearest one
    (docs/safe.md says when that pays). `safe-sense` is `safe-seek` that also judges the
    unsafe set by the readings streamed on the way (`planner.core.agent.sense`), and
    `safe-probe` is `safe-sense` that measures each region those readings find once, and
    whose estimate takes those readings too, as noisy ones (`STREAM_NOISE`)."""

    name: str = "safe"
    upper_bound: bool = True
    route: bool = True
    seek: bool = False
    senses: bool = False
    probes: bool = False
    stream_noise: float = 0.0
    circles = True

    def prepare(self, state: AgentState) -> None:
        from planner.core import safe  # scipy.ndimage and csgraph: loaded only when used

        safe.prepare(state)

    def replan(self, state: AgentState) -> Replan:
        from planner.core import safe

        return safe.replan(state, upper_bound=self.upper_bound, route=self.route,
                           seek=self.seek)


# A sentinel is read on the move and lies with many others along a line: taken as exact,
# under a fixed length scale, they make the estimate ring between legs (RMSE +75.5% on the
# family, docs/safe.md). A noise of a tenth of the prior's sd smooths that.
STREAM_NOISE = 0.01

# The three methods, then ablations that each add or remove one part (docs/ablation.md).
METHODS: dict[str, Method] = {m.name: m for m in (
    Gp(), Gpht(), Safe(),
    Gp("gp+tour", with_tour=True), Gpht("gpht+tour", with_tour=True),
    Safe("safe-mean", upper_bound=False), Safe("safe-noroute", route=False),
    Safe("safe-seek", seek=True), Safe("safe-sense", seek=True, senses=True),
    Safe("safe-probe", seek=True, senses=True, probes=True, stream_noise=STREAM_NOISE),
)}


def method_of(name: str) -> Method:
    """The registered method called `name` (the scenario's `method`)."""
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r} (expected one of "
                         f"{', '.join(METHODS)})") from None
