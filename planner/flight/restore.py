"""Rebuild an agent from its durable record (the planner's SQLite store).

The GP is exact and deterministic, so conditioning the stored measurements again in
their stored order (and re-applying each stored prior, each refit of the
hyperparameters and each sentinel reading of a method that senses on the way, at the
point it was made) gives back the same estimate and safety model. A restarted planner
resumes from it, and `gpht run` uses it to recover the estimate after every step for the
error-per-step figures.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from planner.core import learn
from planner.core.agent import (
    AgentConfig,
    AgentState,
    add_sentinel,
    condition,
    new_agent,
    resume,
    set_prior,
    update_map,
)
from planner.flight.store import Store


def rebuild(
    config: AgentConfig,
    store: Store,
    initial_plan: np.ndarray,
    home: np.ndarray,
    on_step: Callable[[int, AgentState], None] | None = None,
) -> AgentState:
    """The agent as it was after its last stored step; `on_step(k, state)` is called as
    each step k's measurements are all in."""
    state = new_agent(config, initial_plan, home)
    stored = store.measurements()
    priors = store.priors()
    hypers = store.hypers()
    sentinels = store.sentinels()
    next_prior = next_hyper = next_sentinel = 0

    def sentinels_after(count: int) -> None:
        # A sentinel is read on the way to the next point: after the step's priors and
        # refits, as `planner.core.agent.sense` comes after `step`.
        nonlocal next_sentinel
        while next_sentinel < len(sentinels) and sentinels[next_sentinel][0] == count:
            _, x, y, value = sentinels[next_sentinel]
            add_sentinel(state, np.array([x, y]), value)
            next_sentinel += 1

    sentinels_after(0)
    for i, sm in enumerate(stored):
        condition(state, sm.measurement)
        if sm.measurement.origin == config.agent:
            state.own.append(sm.measurement)
            state.executed.append((sm.measurement.x, sm.measurement.y))
            state.position = np.array([sm.measurement.x, sm.measurement.y])
        while next_prior < len(priors) and priors[next_prior][0] == i + 1:
            set_prior(state, priors[next_prior][2])
            next_prior += 1
        # A refit comes after the step's priors, as in `planner.core.agent.step`; the stored
        # values are applied, not fitted again, so the restarted GP is the same.
        while next_hyper < len(hypers) and hypers[next_hyper][0] == i + 1:
            learn.apply(state, hypers[next_hyper][1])
            next_hyper += 1
        if on_step and (i + 1 == len(stored) or stored[i + 1].step != sm.step):
            on_step(sm.step, state)
        sentinels_after(i + 1)
    state.step = len(state.own)
    latest = store.latest_plan()
    if latest is not None:
        # A plan is stored with the step count at which it was made; the points before
        # the current step have been flown since.
        _, made_at, points = latest
        state.plan = points[max(0, state.step - made_at):]
    snap = store.snapshot()
    if snap is not None:
        resume(state, snap)
    update_map(state)
    return state
