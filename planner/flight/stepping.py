"""One measurement through the agent step: stored first, then acted on, then recorded.

`Stepping` is one job of `planner.flight.fly.Planner` (a mixin: it uses the planner's
state, store, tagger, peers and Rerun logger). `measure` takes a reading as the
measurement of a planned point; `take_step` runs the same `planner.core.agent.step` the
offline simulator runs and stores what it produced (peers' measurements, priors, refits,
the new plan, the snapshot a restarted planner resumes from) before anything acts on it.
Recording to Rerun waits until after the upload the step may need (`log_step`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.core.agent import snapshot, step
from planner.core.sharing import Measurement, PeerMessage
from planner.flight.readings import Tagged, plausible


@dataclass(kw_only=True)
class Stepping:
    """The agent step on each stored measurement (see the module)."""

    # peers' messages since the last step
    inbox: list[PeerMessage] = field(default_factory=list, init=False)
    unlogged: tuple | None = field(default=None, init=False)  # the step not yet recorded to Rerun

    def measure(self, point: np.ndarray, tag: Tagged, since: float) -> bool:
        """Take `tag` as the measurement of planned `point`: store it, step the agent.
        Returns whether the plan changed (the mission must go up again)."""
        st = self.state
        slot = self.slot_of(point)
        assert slot is not None
        if slot > 0:
            st.plan = st.plan[[slot, *range(slot), *range(slot + 1, len(st.plan))]]
            self.save_plan("reached out of order")
        self.tagger.use(tag)
        value = tag.value
        if not plausible(value, self.scenario.field.bounds):
            self.event("bad-reading", f"reading {value} at measurement {st.step} "
                                      "kept out of the GP")
            value = math.nan
        m = Measurement(self.config.agent, st.step, tag.x, tag.y, value)
        sim_time = tag.time_boot_ms / 1000.0
        lat, lon, _ = self.frame.to_geodetic(tag.x, tag.y)
        self.store.add_measurement(m, st.step, float(lat), float(lon), sim_time)
        return self.take_step(m, since, sim_time)

    def take_step(self, m: Measurement, since: float, sim_time: float) -> bool:
        """The agent step on a stored measurement; returns whether the plan changed.
        Its Rerun record is written by `log_steps`, after the upload that it may need:
        recording is not part of the decision, so it does not delay it."""
        self.log_step()  # the previous step, before the state moves on
        st = self.state
        known_before = set(st.known)
        prior_before = st.prior_version
        refits_before = len(st.hypers)
        inbox, self.inbox = self.inbox, []
        result = step(st, np.array([m.x, m.y]), m.value, inbox)
        for key, pm in st.known.items():  # peers' measurements, in conditioning order
            if key not in known_before and pm.origin != st.config.agent:
                self.store.add_measurement(pm, result.step)
        if st.prior_version != prior_before:
            self.store.add_prior(st.prior_grid, result.step)
        for refit in st.hypers[refits_before:]:
            self.store.add_hyper(refit)
            self.event("refit", f"alpha {refit.alpha:.4g}, beta {refit.beta:.4g}, "
                                f"noise {refit.noise:.3g} from {refit.n} measurements")
        if result.peers:
            self.event("peers", f"met {', '.join(map(str, result.peers))}")
        if result.reordered:
            self.event("reorder", f"visiting order of {len(st.plan)} points shortened")
        if result.route:
            self.event("route", f"leg to the next point routed round the unsafe set or no-fly "
                                f"zones by {result.route} via-point(s)")
        if self.peer_link is not None:
            self.peer_link.send(result.outbox)
        if result.plan_changed:
            self.save_plan(f"relocated {result.moved}")
        self.store.set_snapshot(snapshot(st))  # for a restart: see `restore.rebuild`
        if self.options.rerun is not None:
            self.unlogged = (result, sim_time)
        return result.plan_changed

    def log_step(self) -> None:
        """Record the last step taken (see `take_step`); call before the next step."""
        rerun = self.options.rerun
        if rerun is None or self.unlogged is None:
            return
        result, sim_time = self.unlogged
        self.unlogged = None
        rerun.log_step(self.state, result, sim_time, self.metrics())
        rerun.flush()  # a killed planner keeps every step it stored

    def metrics(self) -> dict[str, float]:
        lat = self.latencies_ms
        return {"uploads": float(len(self.uploads)),
                "latency_ms": float(lat[-1]) if lat else math.nan}
