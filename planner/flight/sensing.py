"""Readings streamed on the way, for a method that senses (`safe-sense`, `safe-probe`).

`Sensing` is one job of `planner.flight.fly.Planner` (a mixin: it uses the planner's
vehicle, state, tagger, store, uploads and clock). Each round of the loop it places the
readings the sensor streamed since the last round where the vehicle was when it took
them (`vehicle_io.geotag.positions_at`, as a measurement's reading is placed) and hands
them, oldest first, to the same `planner.core.agent.sense` that the offline simulator
calls at each sample of a leg (one whose next position has not come yet at the last
position before it, `LEAD_MS`). A sentinel (a reading above `sentinel` x threshold) is
stored before anything acts on it (a restarted planner replays it); when it changes the
plan or the leg's route, the new mission goes up at once and the vehicle turns from
where it is.

As in the simulator, the sensor is read at `vehicle.sensor_rate_hz` (none on the way at
0): a faster stream, like the virtual sensor's (every reported position, 4-10 Hz on
SITL), is thinned to it, so that a flight adds as many sentinels to its models as the
simulator does.

Where flight differs from the simulator, and why:
* only readings of the leg being flown are sensed: taken after the mission started and
  after the reading of the last measurement, placed inside the domain, and none while a
  reached point waits for its reading (the plan's first point is then the point just
  reached). Before the mission starts an autopilot may report positions from before
  its GPS fix;
* readings taken while a sentinel's mission went up are passed over: the new plan was
  made from the sentinel's place, and the vehicle has flown past them since;
* as in the simulator, at most `MAX_TURNS` sentinels change one leg.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from planner.core.agent import MAX_TURNS, sense, snapshot
from planner.flight.readings import MAX_GAP_MS, plausible
from vehicle_io.geotag import positions_at
from vehicle_io.items import waypoint_seq

# A reading whose next position has not come yet is placed at the last one before it, if
# that is at most this much older (a metre or two of flight): waiting for the next one
# costs a round of the loop, which at a high speedup is metres more into the region.
LEAD_MS = 200


@dataclass(kw_only=True)
class Sensing:
    """Streamed readings handed to `planner.core.agent.sense` (see the module)."""

    # vehicle time of the last reading looked at (-1: none yet), and of the last sensed
    sensed_ms: int = field(default=-1, init=False)
    sampled_ms: int = field(default=-1, init=False)
    turns: int = field(default=0, init=False)  # sentinels that changed the current leg
    turns_step: int = field(default=0, init=False)  # the step whose leg `turns` counts

    def watch_sensor(self) -> None:
        """Sense the readings streamed since the last round (see the module)."""
        st, v = self.state, self.vehicle
        if st.safety is None or v is None or self.done or self.pending or not self.uploads:
            return
        t = v.telemetry
        rate = self.scenario.vehicle.sensor_rate_hz
        if not t.in_air or rate <= 0 or t.time_boot_ms is None:
            return
        if self.sensed_ms < 0:  # the mission starts now: nothing before it is a leg's
            self.sensed_ms = t.time_boot_ms
            return
        if self.turns_step != st.step:
            self.turns_step, self.turns = st.step, 0
        virtual = self.virtual_field is not None
        source = t.position_history if virtual else t.reading_history
        # The reading of the last measurement ends the leg before this one.
        start = max(self.sensed_ms, max(self.tagger.used, default=-1))
        new = source.after(start)
        if not new:
            return
        times = np.fromiter((r.time_boot_ms for r in new), np.int64, len(new))
        fixes = positions_at(t.position_history, times, MAX_GAP_MS)
        newest = t.position_history.latest
        for k, r in enumerate(new):
            lat, lon = fixes.lat[k], fixes.lon[k]
            if not fixes.ok[k]:
                before, _ = t.position_history.around(r.time_boot_ms)
                if before is not None and r.time_boot_ms - before.time_boot_ms <= LEAD_MS:
                    lat, lon = before.lat, before.lon
                elif newest is not None and newest.time_boot_ms > r.time_boot_ms + MAX_GAP_MS:
                    self.sensed_ms = r.time_boot_ms  # a gap in the positions: never placed
                    continue
                else:
                    return  # placed once the position after it comes
            self.sensed_ms = r.time_boot_ms
            # (a tenth of the period spare: a sensor's stamps jitter)
            if self.turns >= MAX_TURNS or r.time_boot_ms < self.sampled_ms + 900 / rate:
                continue
            self.sampled_ms = r.time_boot_ms
            x, y = (float(np.ravel(c)[0]) for c in self.frame.from_geodetic(lat, lon))
            point = np.array([x, y])
            if np.any(point < self.config.lo) or np.any(point > self.config.hi):
                continue
            value = float(self.virtual_field(point)) if virtual else float(r.value)
            if not plausible(value, self.scenario.field.bounds):
                continue
            taken = len(st.sentinels)
            changed = sense(st, point, value)
            if len(st.sentinels) == taken:
                continue
            self.store.add_sentinel(st.step, x, y, value, r.time_boot_ms)
            if not changed:
                continue
            self.turns += 1
            self.save_plan("sentinel")
            self.store.set_snapshot(snapshot(st))  # a probe, for a restart
            self.event("sentinel", f"reading {value:.3g} at ({x:.3f}, {y:.3f}) "
                       + ("probes the region once" if st.probing else "turns the leg away"))
            self.upload("sentinel", since=r.received, keep=self.flown_items())
            # What streamed while the mission went up is behind the vehicle now.
            self.sensed_ms = max(self.sensed_ms, t.time_boot_ms or 0)
            return

    def flown_items(self) -> int:
        """How many items of the mission on board the vehicle has flown: those before its
        current item (0 when not known). They stay as they are in an upload, so an
        autopilot with partial writes gets only what changed."""
        v = self.vehicle
        assert v is not None
        seq = v.telemetry.mission_seq
        if seq is None or not self.uploads or self.on_board is None:
            return 0
        k = seq - waypoint_seq(v.autopilot, 0)
        return k if 0 < k < self.uploads[-1].count else 0
