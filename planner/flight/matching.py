"""Reached events matched to planned points, and each point to its reading.

`Matching` is one job of `planner.flight.fly.Planner` (a mixin: it uses the planner's
vehicle, state, tagger, uploads and clock). A MISSION_ITEM_REACHED names an item of the
upload that was on board when it arrived, and so a planned point; that point is then
found in the remaining plan, so an event that races an upload, comes twice or late, or
follows a lost one, is never misread. Readings are geotagged by vehicle time
(`planner.flight.readings`): a point is measured by the reading taken nearest to it. A
reached point with no such reading yet waits for one (a reordering link delivers it
late, and a reading is placed only once the position after it has come): at least
SETTLE_S, then until the streams have moved on past it, at most SETTLE_MAX_S.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.flight.readings import Tagged
from vehicle_io.items import waypoint_seq
from vehicle_io.telemetry import Reached

NEAR_M = 2.0  # a reading this close to a planned point measures it (or 3 acceptance radii)
SETTLE_S = 0.25  # a reached point waits at least this long for its reading (links reorder)
SETTLE_MAX_S = 3.0  # and at most this long, if the streams that would place it stall


@dataclass
class PendingReach:
    """A reached point whose reading has not come yet (a reordering link)."""

    event: Reached
    point: np.ndarray


@dataclass(kw_only=True)
class Matching:
    """Reached points matched to the plan and measured as their readings come."""

    pending: list[PendingReach] = field(default_factory=list, init=False)
    # (seq, receive time) of the newest reached event
    last_reached: tuple[int, float] | None = field(default=None, init=False)

    def current_seq(self) -> int | None:
        """The item of the mission on board that the vehicle is flying to: MISSION_CURRENT's,
        or one past the newest reached item if that is later (an autopilot reports an item
        reached before its MISSION_CURRENT moves on). None when not known: neither was
        received since that mission's first item was made current, so either may still
        count the items of the mission before (taken as this one's, a top-up once sent a
        vehicle from one end of its leg straight to an item far ahead, across a no-fly
        zone)."""
        assert self.vehicle is not None
        t = self.vehicle.telemetry
        if not self.uploads:
            return t.mission_seq
        since = self.uploads[-1].current_since
        seq = t.mission_seq if (t.mission_current_received or -math.inf) >= since else None
        if self.last_reached is not None and self.last_reached[1] >= since:
            seq = max(-1 if seq is None else seq, self.last_reached[0] + 1)
        return seq

    def waypoint_of(self, ev: Reached) -> np.ndarray | None:
        """The planned point of the mission item a reached event names, in the upload
        that was on the vehicle when the event arrived; None for home or no such item."""
        assert self.vehicle is not None
        mission = self.upload_of(ev.received)
        if mission is None:
            return None
        k = ev.seq - waypoint_seq(self.vehicle.autopilot, 0)
        if not 0 <= k < mission.count:
            return None
        return mission.points[k]

    def slot_of(self, point: np.ndarray) -> int | None:
        """Where a planned point sits in the remaining plan (None: measured already, or
        relocated since). Points are matched exactly: uploads hold copies of the plan."""
        hits = np.nonzero(np.all(self.state.plan == point, axis=1))[0]
        return int(hits[0]) if len(hits) else None

    def in_plan(self, points: np.ndarray) -> np.ndarray:
        """For each of `points`, whether it is still in the remaining plan (`slot_of` is
        not None), in one comparison: the progress watch asks this at every poll."""
        plan = self.state.plan
        if len(points) == 0 or len(plan) == 0:
            return np.zeros(len(points), dtype=bool)
        return np.all(points[:, None, :] == plan[None, :, :], axis=2).any(axis=1)

    def nearest_reading(self, point: np.ndarray, ev: Reached | None = None) -> Tagged | None:
        """The unused reading taken nearest to `point` (see `planner.flight.readings`), around
        the vehicle time of reached event `ev` (the newest sample received before it),
        or else around the vehicle's clock now."""
        assert self.vehicle is not None
        t = self.vehicle.telemetry
        return self.tagger.nearest(point, t.position_history, t.reading_history,
                                   self.vehicle_time(ev))  # fmt: skip

    def vehicle_time(self, ev: Reached | None) -> int:
        """The vehicle time of reached event `ev` (of the newest sample received before
        it), or else the vehicle's clock now."""
        assert self.vehicle is not None
        at = self.vehicle.telemetry.time_boot_ms or 0
        if ev is None:
            return at
        return max((s.time_boot_ms for s in (ev.reading, ev.position) if s is not None),
                   default=at)  # fmt: skip

    def gave_up(self, head: PendingReach) -> bool:
        """Whether reached point `head` has waited long enough for its reading."""
        assert self.vehicle is not None
        waited = self.clock() - head.event.received
        if waited < SETTLE_S:
            return False
        t = self.vehicle.telemetry
        return waited >= SETTLE_MAX_S or self.tagger.settled(
            t.position_history, t.reading_history, self.vehicle_time(head.event))

    def on_reached(self, ev: Reached) -> None:
        """A measurement point reached: queue it for its reading (`resolve`).
        (Every reached item, via-points included, also tells `watch_progress` where the
        vehicle is in its mission.)

        Events are matched to plan points, not to positions in the plan, so an event
        that arrives late, twice, or after a lost one is never misread: a point no
        longer in the plan was measured (or moved) already and is ignored."""
        self.last_reached = (ev.seq, ev.received)
        planned = self.waypoint_of(ev)
        if planned is None or self.slot_of(planned) is None:
            return
        if any(np.array_equal(p.point, planned) for p in self.pending):
            return  # the same point reached again (a repeated event)
        self.pending.append(PendingReach(ev, planned))
        self.resolve()

    def resolve(self) -> None:
        """Measure the queued reached points, oldest first, as their readings come: a
        point waits for its reading (`gave_up`), then is flown again later.
        Points before it in the plan were passed unreported (their events lost): each is
        measured from the history if a reading near it is there, and otherwise stays in
        the plan until `watch_progress` sends the vehicle back for it."""
        changed, since, keep = False, None, 0
        while self.pending:
            head = self.pending[0]
            if self.slot_of(head.point) is None:
                self.pending.pop(0)
                continue
            tag = self.nearest_reading(head.point, head.event)
            if tag is None and not self.gave_up(head):
                break  # wait: its reading may still be on the way
            self.pending.pop(0)
            slot = self.slot_of(head.point)
            assert slot is not None
            for p in self.state.plan[:slot].copy():
                passed = self.nearest_reading(p, head.event)
                if passed is not None and self.slot_of(p) is not None:
                    self.event("gap", "measured a point passed unreported from the "
                                      "reading history")
                    changed |= self.measure(p, passed, head.event.received)
            if self.slot_of(head.point) is None:
                continue  # a step above relocated it: it is no longer a planned point
            if tag is None:
                self.event("no-reading", "no reading near a reached point; flown again later")
                self.move_to_end(head.point)
                continue
            changed |= self.measure(head.point, tag, head.event.received)
            since = head.event.received
            board = self.upload_of(head.event.received)
            first = waypoint_seq(self.vehicle.autopilot, 0) if self.vehicle else 0
            if board is not None and board is self.uploads[-1]:
                keep = head.event.seq - first + 1
        if changed and not self.done:
            self.upload("relocated", since, keep=keep)
        self.log_step()

    def move_to_end(self, point: np.ndarray) -> None:
        """Fly a point again later: to the end of the plan, after what the vehicle is
        flying now, so the mission on board still matches the plan's order."""
        st = self.state
        slot = self.slot_of(point)
        if slot is None:
            return
        st.plan = st.plan[[*range(slot), *range(slot + 1, len(st.plan)), slot]]
        self.save_plan("reading lost")
