"""The link and the vehicle watched: heartbeats, telemetry streams, the track, the mode.

`Watching` is one job of `planner.flight.fly.Planner` (a mixin: it uses the planner's
vehicle, store and clock). It notices a silent link and a stopped position stream and
asks for the streams again (a rebooted autopilot or a reconnected link has forgotten
them); it writes the reported positions to the store's track about once a second (the
scores of a flight whose simulator knows no field use it); and it stops the planner when
the autopilot takes the vehicle home or down by itself.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from planner.errors import GphtError
from vehicle_io.errors import VehicleIOError
from vehicle_io.telemetry import DEFAULT_RATES_HZ

LINK_TIMEOUT_S = 3.0  # no HEARTBEAT for this long: the link is down (MAVSDK uses 3 s)
TRACK_FLUSH_S = 1.0  # how often the reported positions are written to the store
STREAM_STALE_S = 2.0  # no position for this long while heartbeats come: ask again


@dataclass(kw_only=True)
class Watching:
    """The link's and the vehicle's health (see the module)."""

    # since when no heartbeat came (monotonic)
    link_down: float | None = field(default=None, init=False)
    # when the telemetry streams were last asked for
    streams_asked: float = field(default=0.0, init=False)
    # TCP reconnects of the link already answered
    reconnects_seen: int = field(default=0, init=False)
    # vehicle reboots seen (the track's clock restarts with each)
    boots: int = field(default=0, init=False)
    # vehicle time of the last position written to the track
    track_logged_ms: int = field(default=-1, init=False)
    track_flushed: float = field(default=0.0, init=False)

    def log_track(self, force: bool = False) -> None:
        """Write the positions reported since the last call to the store's track, about
        once a second: the scores of a flight whose simulator knows no field use it."""
        now = self.clock()
        if not force and now - self.track_flushed < TRACK_FLUSH_S:
            return
        self.track_flushed = now
        assert self.vehicle is not None
        new = self.vehicle.telemetry.position_history.after(self.track_logged_ms)
        if new:
            self.track_logged_ms = new[-1].time_boot_ms
            self.store.add_track([(self.boots, p.time_boot_ms, p.lat, p.lon, p.rel_alt)
                                  for p in new])

    def watch_link(self) -> None:
        """Notice a silent link, and when it is back ask for the telemetry streams again
        (a vehicle that rebooted or a link that was re-established has forgotten them)."""
        v = self.vehicle
        assert v is not None
        age = v.telemetry.heartbeat_age(self.clock())
        if not self.link_down and age > LINK_TIMEOUT_S:
            self.link_down = self.clock() - age
            self.event("link", f"no heartbeat for {age:.1f} s")
        elif self.link_down and age < LINK_TIMEOUT_S:
            self.event("link", f"back after {self.clock() - self.link_down:.1f} s")
            self.link_down = None
            self.ask_streams()
        elif not self.link_down and self.streams_stale():
            # Heartbeats come but the position stream stopped: an autopilot that rebooted
            # quickly (ArduPilot sends only HEARTBEATs until its streams are asked for
            # again), or a TCP link connected again. Its boot clock, and so the reboot,
            # shows only once the streams are back.
            self.event("link", "position stream stopped; asking for the streams again")
            self.ask_streams()

    def streams_stale(self) -> bool:
        assert self.vehicle is not None
        t = self.vehicle.telemetry
        now = self.clock()
        if now - self.streams_asked < STREAM_STALE_S:
            return False
        if self.vehicle.link.reconnects != self.reconnects_seen:
            self.reconnects_seen = self.vehicle.link.reconnects
            return True
        return t.position is None or now - t.position.received > STREAM_STALE_S

    def ask_streams(self) -> None:
        assert self.vehicle is not None
        self.streams_asked = self.clock()
        try:
            self.vehicle.request_rates(DEFAULT_RATES_HZ)
        except VehicleIOError as exc:
            self.event("link", f"stream request failed: {exc}")

    def watch_mode(self) -> None:
        """Stop when the autopilot takes the vehicle home or down by itself (a fence
        breach, a failsafe): the planner no longer flies it, and says why."""
        v = self.vehicle
        assert v is not None
        role = v.telemetry.mode_role
        if role in ("rtl", "land") and not self.rebooted and not self.link_down:
            said = f" ({self.last_text})" if self.last_text else ""
            raise GphtError(f"the vehicle left its mission for {v.telemetry.mode} by "
                            f"itself{said}; {len(self.state.plan)} points unmeasured")
