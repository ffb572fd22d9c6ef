"""Catching what the planner missed: points the vehicle passed unreported.

`Progress` is one job of `planner.flight.fly.Planner` (a mixin: it uses the planner's
vehicle, uploads, matching and measuring). MISSION_CURRENT says where the vehicle is in
its mission. When it shows that the vehicle will not visit a point still to be measured
(its reached event and reading were lost, or the vehicle flew on while the planner was
down), the points it passed are measured from the reading history where they can be,
and the remaining plan goes up again so it goes back for the others. It also tops up a
windowed mission before the vehicle runs out of it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vehicle_io.items import waypoint_seq

AHEAD_GRACE_S = 1.0  # how long the vehicle must be seen past our next point to act
WINDOW_REFILL = 4  # top the mission up when this many planned points are left on board


@dataclass(kw_only=True)
class Progress:
    """Watching MISSION_CURRENT for points passed unmeasured (see the module)."""

    # since when the vehicle is past our next point
    ahead_since: float | None = field(default=None, init=False)
    # since when a refill waits for late events
    refill_since: float | None = field(default=None, init=False)
    # after the last refill: (uploads so far, the first mission item seen then)
    refilled_at: tuple[int, int | None] | None = field(default=None, init=False)

    def watch_progress(self) -> None:
        """Catch what the planner missed. When MISSION_CURRENT keeps showing that the
        vehicle will not visit any point still to be measured (their reached events and
        readings were lost in a link outage, or it flew on while this planner was
        down), upload the remaining plan again so it goes back for them. Readings cannot
        be recovered after the fact, and each point is measured once: a point leaves
        the plan when its measurement is stored."""
        v = self.vehicle
        assert v is not None
        t = v.telemetry
        if self.done or not self.uploads or t.mission_seq is None or self.link_down:
            return
        if self.pending:
            return  # a reached point is still being measured
        last = self.uploads[-1]
        if t.mission_current_received is None or t.mission_current_received < last.accepted:
            return
        first = waypoint_seq(v.autopilot, 0)
        complete = t.mission_state == 5  # MISSION_STATE_COMPLETE
        seq = self.current_seq()
        if seq is None:
            return
        ahead = [] if complete else last.points[max(0, seq - first):]
        left = int(self.in_plan(ahead).sum())
        # Only via-points ahead (a routed leg filled the window): the point they lead to
        # is in the next window, which is due now.
        vias_only = left == 0 and len(ahead) > 0
        due = (0 < left <= WINDOW_REFILL or vias_only) and left < len(self.state.plan)
        if due and self.same_window(seq):
            return
        if due:
            # Points it passed unreported come first in the plan: measure them from the
            # reading history where it can, so the next window does not send it back;
            # and give their reached events, which may still be on the way, a moment.
            # The point it is flying to too, if a reading near it is there: it may be
            # reached already, its event and MISSION_CURRENT still on the way, and a
            # window starting with it would send the vehicle back.
            behind = max(0, seq - first)
            passed = last.points[:behind]
            self.measure_passed(last.points[:behind + 1], self.clock())
            if self.done:
                return
            now = self.clock()
            if self.in_plan(passed).any():
                if self.refill_since is None:
                    self.refill_since = now
                if now - self.refill_since < AHEAD_GRACE_S:
                    return
            self.refill_since = None
            self.upload("next window")
            self.refilled_at = (len(self.uploads), None)
            return
        if left and self.held_after_the_mission_before():
            self.event("fly-on", f"the vehicle finished its last mission and holds at item "
                                 f"{t.mission_seq} of the new one; flying it")
            self.fly_on()
            return
        if left:
            self.ahead_since = None
            return
        now = self.clock()
        if self.ahead_since is None:
            self.ahead_since = now
        elif now - self.ahead_since > AHEAD_GRACE_S:
            self.ahead_since = None
            # The points it passed unreported may have their readings in the history.
            self.measure_passed(last.points[:max(0, seq - first)], now)
            if self.done:
                return
            self.event("gap", f"vehicle at item {t.mission_seq}"
                              f"{' (complete)' if complete else ''} with "
                              f"{len(self.state.plan)} points unmeasured; flying back")
            at_end = complete or t.mission_seq >= waypoint_seq(v.autopilot, last.count - 1)
            self.upload("catch up")
            if at_end:  # fly the new one from its first point
                self.retry(lambda: v.set_current(first), done=lambda: False)
                self.fly_on()

    def fly_on(self) -> None:
        """Fly the mission on board where a finished one left the vehicle holding. A
        finished mission stays finished: ArduPilot loiters in AUTO and flies a new item
        made current, PX4 holds in AUTO.LOITER until mission mode is set again."""
        v = self.vehicle
        assert v is not None
        t = v.telemetry
        if t.mode == v.autopilot.mode_name("hold"):
            self.retry(v.start_mission, done=lambda: t.mode_role == "mission", unseen=True)

    def held_after_the_mission_before(self) -> bool:
        """Whether the vehicle holds because it finished the mission before the one on
        board: its newest reached item was that mission's last. A top-up that reached it
        only then (a slow link, a stalled simulator) was made current, but PX4 flies it
        only once told to, and the planner waited for it to move. A hold the pilot chose
        mid-mission is left alone."""
        v = self.vehicle
        assert v is not None
        # By name: PX4's hold is its "guided" mode too (AUTO.LOITER), so no one role
        if self.last_reached is None or v.telemetry.mode != v.autopilot.mode_name("hold"):
            return False
        seq, received = self.last_reached
        then = self.upload_of(received)
        return (then is not None and then is not self.uploads[-1]
                and seq == waypoint_seq(v.autopilot, then.count - 1))

    def same_window(self, seq: int) -> bool:
        """Whether a refill now would upload the window the last refill did: no other
        upload since, and the vehicle still flying to the item it was flying to then. A
        window that cannot hold more than WINDOW_REFILL planned points (via-points fill
        it) is due again as soon as it is up; sent again at every poll, it would send
        the vehicle back to its first item each time."""
        r = self.refilled_at
        if r is None or r[0] != len(self.uploads):
            return False
        if r[1] is None:
            self.refilled_at = (r[0], seq)
            return True
        return r[1] == seq

    def measure_passed(self, points: np.ndarray, since: float) -> None:
        """Measure the given planned points, still in the plan, that have a reading near
        them in the history (the vehicle passed them, their events lost)."""
        for p in points:
            tag = self.nearest_reading(p) if self.slot_of(p) is not None else None
            if tag is not None:
                self.event("gap", "measured a point passed unreported from the reading "
                                  "history")
                self.measure(p, tag, since)
