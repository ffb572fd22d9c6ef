"""The planning methods behind one protocol, and the registry that names them.

After each step's GP update and hot-region map (eqs. 8, 9), an agent's method decides
what becomes of its remaining plan. A method is a small object with:

* `circles`: whether it needs eq. 9's circles (fitting them is the step's dearest part);
* `prepare(state)`: once, before the first leg;
* `replan(state) -> Replan`: after each step, changing `state.plan` (and the method's own
  fields of the state) in place, and saying what it did.

`gp` leaves the plan alone (the paper's baseline), `gpht` relocates the points inside the
circles (section III-C), `safe` keeps the plan off the GP's upper-confidence unsafe set
and routes the legs round it (`planner.core.safe`, docs/safe.md). A new method is one
more class here and its name in `planner.scenario.METHODS`, which the schema checks
(a test keeps the two the same).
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
    name: str
    circles: bool

    def prepare(self, state: AgentState) -> None: ...

    def replan(self, state: AgentState) -> Replan: ...


class Gp:
    """No avoidance: the plan is flown as drawn."""

    name, circles = "gp", False

    def prepare(self, state: AgentState) -> None:
        pass

    def replan(self, state: AgentState) -> Replan:
        return Replan(0, 0)


class Gpht:
    """The paper's method: points inside a circle are relocated out of it, seeded per
    agent and step so that a run is reproducible."""

    name, circles = "gpht", True

    def prepare(self, state: AgentState) -> None:
        pass

    def replan(self, state: AgentState) -> Replan:
        cfg = state.config
        if not len(state.circles):
            return Replan(0, 0)
        rng = np.random.default_rng([cfg.seed, cfg.agent, state.step, 3])
        rel = relocate(state.plan, state.circles, cfg.lo, cfg.hi, rng, cfg.max_tries)
        state.plan = rel.plan
        return Replan(int(rel.moved.sum()), rel.failed)


class Safe:
    """Upper-confidence avoidance with routed legs (`planner.core.safe`)."""

    name, circles = "safe", True

    def prepare(self, state: AgentState) -> None:
        from planner.core import safe  # scipy.ndimage and csgraph: loaded only when used

        safe.prepare(state)

    def replan(self, state: AgentState) -> Replan:
        from planner.core import safe

        return safe.replan(state)


METHODS: dict[str, Method] = {m.name: m for m in (Gp(), Gpht(), Safe())}


def method_of(name: str) -> Method:
    """The registered method called `name` (the scenario's `method`)."""
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r} (expected one of "
                         f"{', '.join(METHODS)})") from None
