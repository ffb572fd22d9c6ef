"""`gpht plan`: one vehicle's planner process, flying its agent's part of Algorithm 1.

The loop: take off, upload the remaining plan as a waypoint mission and start it; then,
at each MISSION_ITEM_REACHED, take the reading there, run the agent step (the same
`planner.core.agent.step` the offline simulator runs) and, if the remaining plan changed,
upload it again and make its first point the current item, so the vehicle flies on
without stopping and never goes back to a point it has measured. Peers' messages are
read without waiting and given to the next step. Everything is written to the SQLite
store before the planner acts on it; a restarted planner resumes from it.

Mission numbering: an upload holds the remaining plan (a window of it). A reached event
names an item of the upload that was on the vehicle when the event arrived (by receive
time against the upload's ACK), and so a planned point; that point is then found in the
remaining plan. So an event that races an upload, comes twice or late, or follows a lost
one, is never misread. A relocation keeps the items already flown in place and rewrites
the rest, so that an autopilot with partial writes (ArduPilot) gets only what changed.

Readings are geotagged by vehicle time (`planner.flight.readings`): a point is measured by the
reading taken nearest to it, wherever the link put it in the stream. A reached point
with no such reading yet waits for one (a reordering link delivers it late, and a
reading is placed only once the position after it has come): at least SETTLE_S, then
until the streams have moved on past it, at most SETTLE_MAX_S. Points the vehicle
passed unreported are measured from the history too.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner.core import nofly
from planner.core.agent import AgentConfig, AgentState, mission, new_agent, snapshot, step
from planner.core.sharing import Measurement, PeerMessage
from planner.errors import GphtError, InputError
from planner.flight.fences import FENCE_ACTION, fence_of
from planner.flight.peers import PeerLink
from planner.flight.readings import Tagged, Tagger, plausible
from planner.flight.restore import rebuild
from planner.flight.store import Store
from planner.recording.rerun_log import AgentLogger
from planner.scenario import Scenario, field_of, homes, initial_plans
from vehicle_io.client import Vehicle
from vehicle_io.errors import CommandError, MissionRejectedError, NotReachedError, VehicleIOError
from vehicle_io.geodesy import GeoFrame
from vehicle_io.items import MissionItem, waypoint_seq
from vehicle_io.link import Link
from vehicle_io.mav import mavlink
from vehicle_io.missionfiles import write_plan
from vehicle_io.telemetry import DEFAULT_RATES_HZ, Reached, Rebooted, StatusText

UPLOAD_ATTEMPTS = 5
COMMAND_ATTEMPTS = 5
# Error ACKs that say "try again" (the vehicle gave up on a lossy transfer), not "no".
# DENIED is "another transfer is running": on a link that delays and repeats datagrams,
# a late copy of our own earlier request can start one, and an ACK carries no transfer id.
TRANSIENT_RESULTS = (mavlink.MAV_MISSION_OPERATION_CANCELLED, mavlink.MAV_MISSION_ERROR,
                     mavlink.MAV_MISSION_DENIED)
LINK_TIMEOUT_S = 3.0  # no HEARTBEAT for this long: the link is down (MAVSDK uses 3 s)
AHEAD_GRACE_S = 1.0  # how long the vehicle must be seen past our next point to act
NEAR_M = 2.0  # a reading this close to a planned point measures it (or 3 acceptance radii)
SETTLE_S = 0.25  # a reached point waits at least this long for its reading (links reorder)
SETTLE_MAX_S = 3.0  # and at most this long, if the streams that would place it stall
PASSED_LOOKBACK_MS = 3000  # vehicle time before an upload in which a point counts as passed
WINDOW_REFILL = 4  # top the mission up when this many planned points are left on board
TRACK_FLUSH_S = 1.0  # how often the reported positions are written to the store
STREAM_STALE_S = 2.0  # no position for this long while heartbeats come: ask again


def bounded(plan: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Plan points forced into the box [lo, hi], whatever computed them (the GP, a peer,
    a bug): infinities go to the nearest edge, NaN to the centre, the rest is clipped.
    Points are never dropped, since waypoint k must stay measurement k."""
    pts = np.array(plan, dtype=float).reshape(-1, 2)
    centre = (lo + hi) / 2.0
    for axis in (0, 1):
        pts[:, axis] = np.nan_to_num(pts[:, axis], nan=centre[axis], posinf=hi[axis],
                                     neginf=lo[axis])
    return np.clip(pts, lo, hi)


@dataclass(frozen=True)
class PlanOptions:
    """How to reach the vehicle and the peers, and where to write."""

    agent: int
    connect: str
    out: Path
    system_id: int | None = None  # the vehicle's MAVLink system id (default: the agent)
    listen: tuple[str, int] | None = None
    peers: tuple[tuple[str, int], ...] = ()
    peer_key: bytes | None = None
    signing_key: bytes | None = None
    run_id: str = "local"
    heartbeat_timeout: float = 15.0
    rerun: AgentLogger | None = None  # Rerun recording, or None when it is off
    virtual_sensor: bool = False  # sample the scenario's field (a vehicle without sensor)
    arm_timeout: float = 60.0  # how long pre-arm refusals are waited out
    link: Link | None = None  # `connect` already opened (see `gpht plan`), else opened here


@dataclass
class Upload:
    """A mission that is (or was) on the vehicle: when it was accepted and what it holds."""

    accepted: float
    points: np.ndarray  # its waypoints in domain units
    items: list[MissionItem]  # as uploaded (home first on ArduPilot)

    @property
    def count(self) -> int:
        return len(self.points)


@dataclass
class PendingReach:
    """A reached point whose reading has not come yet (a reordering link)."""

    event: Reached
    point: np.ndarray


@dataclass
class Planner:
    scenario: Scenario
    options: PlanOptions
    store: Store = field(init=False)
    state: AgentState = field(init=False)
    vehicle: Vehicle | None = None
    uploads: list[Upload] = field(default_factory=list)
    inbox: list[PeerMessage] = field(default_factory=list)
    latencies_ms: list[float] = field(default_factory=list)
    link_down: float | None = None  # since when no heartbeat came (monotonic)
    ahead_since: float | None = None  # since when the vehicle is past our next point
    refill_since: float | None = None  # since when a refill waits for late events
    rebooted: bool = False
    last_text: str | None = None  # the vehicle's latest STATUSTEXT: why it left, if it did
    last_reached: tuple[int, float] | None = None  # (seq, receive time) of the newest
    plan_version: int = 0  # the stored plan version the state's plan is
    pending: list[PendingReach] = field(default_factory=list)
    unlogged: tuple | None = None  # the step not yet recorded to Rerun
    on_board: list[MissionItem] | None = None  # the vehicle's mission, when known exactly
    boots: int = 0  # vehicle reboots seen (the track's clock restarts with each)
    track_logged_ms: int = -1  # vehicle time of the last position written to the track
    track_flushed: float = 0.0
    streams_asked: float = 0.0  # when the telemetry streams were last asked for
    reconnects_seen: int = 0  # TCP reconnects of the link already answered
    # Seconds, on the clock the vehicle's receive times use (vehicle_io stamps messages
    # with time.monotonic): a test gives its own, so timing logic runs without sleeping.
    clock: Callable[[], float] = time.monotonic

    def __post_init__(self) -> None:
        s, o = self.scenario, self.options
        if not 1 <= o.agent <= s.scenario.agents:
            raise GphtError(f"--agent: must be 1..{s.scenario.agents}, got {o.agent}")
        o.out.mkdir(parents=True, exist_ok=True)
        self.frame = GeoFrame.from_scenario(s)
        self.config = AgentConfig.from_scenario(s, o.agent)
        self.altitude = s.world.altitude_m
        self.virtual_field = (field_of(s) if s.vehicle.sensor == "virtual"
                              or o.virtual_sensor else None)
        near = max(NEAR_M, 3 * s.vehicle.acceptance_m)
        self.tagger = Tagger(self.frame, near, self.virtual_field)
        self.store = Store(o.out / f"agent-{o.agent}.sqlite")
        self.store.set_meta(agent=o.agent, run_id=o.run_id, connect=o.connect,
                            config=str(s.path) if s.path else None, status="starting")
        plan0 = initial_plans(s)[o.agent - 1]
        home0 = homes(s)[o.agent - 1]
        self.home = np.asarray(home0, dtype=float)
        latest = self.store.latest_plan()
        if latest is not None:
            self.plan_version = latest[0]
            self.state = rebuild(self.config, self.store, plan0, home0)
            self.event("resume", f"resumed at step {self.state.step} with "
                                 f"{self.state.gp.n} measurements")
        else:
            self.state = new_agent(self.config, plan0, home0)
            self.save_plan("initial")

    # --- helpers -------------------------------------------------------------------------
    def save_plan(self, reason: str) -> None:
        """Store the remaining plan as a new version, before anything acts on it."""
        self.plan_version = self.store.add_plan(self.state.step, reason, self.state.plan)

    def event(self, kind: str, text: str) -> None:
        self.store.add_event(self.state.step, kind, text)
        if self.options.rerun is not None:
            self.options.rerun.log_event(kind, text)

    @property
    def done(self) -> bool:
        return len(self.state.plan) == 0

    def mission_points(self, plan: np.ndarray) -> list[tuple[float, float, float]]:
        """The plan as (lat, lon, rel_alt) inside the operating area (see `bounded`)."""
        pts = bounded(plan, self.config.lo, self.config.hi)
        alt = min(self.altitude, self.scenario.world.max_altitude_m)
        return self.frame.waypoints(pts, alt)

    # --- the mission ---------------------------------------------------------------------
    def upload(self, reason: str, since: float | None = None, keep: int = 0) -> None:
        """Upload the remaining plan and make its first waypoint current.

        With `keep = k`, the first k items of the mission on board (flown already) stay
        as they are and the plan follows them, so the mission keeps its length and an
        autopilot with partial writes gets only the items that changed
        (`Vehicle.update_mission`); else the plan goes up as a new mission.

        Only MISSION_ACK(ACCEPTED) counts. A transfer that times out leaves the outcome in
        doubt (the vehicle may hold the mission and its ACK got lost), so the planner
        downloads the mission and compares; if that fails too it uploads again, up to
        UPLOAD_ATTEMPTS times. An error ACK (the vehicle refuses the mission) is final."""
        v = self.vehicle
        assert v is not None
        # The route's via-points (method `safe`) come first; they are flown, not measured:
        # a reached via-point is not in the plan, so `on_reached` passes it by.
        window = self.scenario.vehicle.mission_window
        points, measured = mission(self.state, limit=window or None)
        lead = self.lead_in(points)
        points = np.vstack([lead, points])
        measured = np.concatenate([np.zeros(len(lead), dtype=bool), measured])
        if window:
            # A window of the plan, topped up as the vehicle flies it (`watch_progress`):
            # an upload costs a round trip per item, which on a slow or lossy link is
            # what delays a relocation reaching the vehicle.
            points, measured = points[:window], measured[:window]
        board = self.uploads[-1] if self.uploads and self.on_board is not None else None
        first = 0
        if board is not None and 0 < keep < board.count and len(points) >= board.count - keep:
            points = np.vstack([board.points[:keep], points[:board.count - keep]])
            measured = np.concatenate([np.ones(keep, dtype=bool),
                                       measured[:board.count - keep]])
            first = keep
        items = v.waypoint_mission(self.mission_points(points),
                                   self.scenario.vehicle.acceptance_m)
        how = "full"
        started_ms = v.telemetry.time_boot_ms or 0
        record = lambda outcome, latency=None: self.store.add_upload(  # noqa: E731
            self.plan_version, self.state.step, len(items), outcome, latency, how)
        for attempt in range(1, UPLOAD_ATTEMPTS + 1):
            try:
                how = v.update_mission(self.on_board, items)
                outcome = "accepted"
                break
            except MissionRejectedError as exc:
                self.on_board = None  # a refused partial write: the next try sends it all
                if exc.result not in TRANSIENT_RESULTS or attempt == UPLOAD_ATTEMPTS:
                    record(f"failed: {exc}")
                    raise
                record(f"retry {attempt}: {exc}")
            except VehicleIOError as exc:
                self.on_board = None
                if self.holds(items):
                    outcome = "verified"
                    break
                record(f"retry {attempt}: {exc}")
                if attempt == UPLOAD_ATTEMPTS:
                    raise GphtError(f"mission upload failed {attempt} times: {exc}") from None
        self.on_board = list(items)
        accepted = self.clock()
        latency = None if since is None else (accepted - since) * 1e3
        self.uploads.append(Upload(accepted, points.copy(), list(items)))
        record(outcome, latency)
        if latency is not None:
            self.latencies_ms.append(latency)
        # The vehicle flew the old mission during the transfer (seconds, on a lossy
        # link), and just before it: making a point it passed then current would send it
        # back. Such a point is measured from the history instead (`watch_progress`),
        # once its readings are placed.
        t, since = v.telemetry, started_ms - PASSED_LOOKBACK_MS
        # In a survey area only measurement points are skipped: a via-point skipped
        # would be a corner cut, across what it was there to go round.
        area = self.config.forbidden is not None
        while first < len(points) and (measured[first] or not area) and \
                self.tagger.passed_near(points[first], t.position_history, since):
            first += 1
        if first == len(points):
            self.event("set-current", "the vehicle passed every waypoint of the upload "
                                      "while it went up; not sent")  # fmt: skip
        else:
            self.set_current(first)
        self.event("upload", f"{reason}: {len(points) - first} waypoints for "
                             f"{len(self.state.plan)} planned points from measurement "
                             f"{self.state.step}, {outcome} ({how})"
                             + ("" if latency is None else f", {latency:.1f} ms"))

    def holds(self, items: list) -> bool:
        """Whether the vehicle's mission is `items` (ArduPilot reports its own home as
        item 0, so that one is not compared)."""
        assert self.vehicle is not None
        try:
            got = self.vehicle.download_mission()
        except VehicleIOError:
            return False
        skip = 1 if self.vehicle.autopilot.home_is_item0 else 0
        return len(got) == len(items) and got[skip:] == list(items[skip:])

    def set_current(self, index: int) -> None:
        """Make waypoint `index` of the mission current; on a lossy link the command may
        be lost, and then `watch_progress` notices the vehicle heading elsewhere and
        uploads again."""
        v = self.vehicle
        assert v is not None
        try:
            v.set_current(waypoint_seq(v.autopilot, index))
        except VehicleIOError as exc:
            self.event("set-current", f"not confirmed: {exc}")

    def upload_of(self, received: float) -> Upload | None:
        """The upload that was on the vehicle at local time `received`."""
        mission = None
        for u in self.uploads:
            if u.accepted <= received:
                mission = u
        return mission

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
        self.store.set_meta(agent=snapshot(st))  # for a restart: see `restore.rebuild`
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

    # --- the process ---------------------------------------------------------------------
    def run(self) -> int:
        s, o = self.scenario, self.options
        self.peer_link = PeerLink(o.listen, list(o.peers), o.peer_key) if o.listen else None
        try:
            link = o.link or Link(o.connect, signing_key=o.signing_key)
            self.vehicle = Vehicle.attach(
                link, target_system=o.system_id or o.agent, timeout=o.heartbeat_timeout,
                sensor_name=s.vehicle.sensor_name if self.virtual_field is None else None)
            self.store.set_meta(sensor="virtual" if self.virtual_field else "vehicle")
            self.store.set_meta(status="flying", autopilot=self.vehicle.autopilot.name)
            if not self.done:
                self.upload_fence()
                self.fly()
            self.finish()
            self.store.set_meta(status="done")
            return 0
        except (GphtError, VehicleIOError) as exc:
            self.store.set_meta(status=f"failed: {exc}")
            self.event("error", str(exc))
            raise
        finally:
            if self.peer_link is not None:
                self.peer_link.close()
            if self.vehicle is not None:
                self.vehicle.close()

    def start_flying(self, reason: str) -> None:
        """Get the vehicle airborne and flying the remaining plan: after start-up, after
        a restart of this planner, or after the vehicle rebooted."""
        v = self.vehicle
        assert v is not None
        if not v.telemetry.in_air:
            if v.telemetry.time_boot_ms is not None and self.state.step == 0:
                self.store.set_meta(mission_start_s=v.telemetry.time_boot_ms / 1000.0)
            self.retry(lambda: v.takeoff(self.altitude, arm_timeout=self.options.arm_timeout),
                       done=lambda: v.telemetry.in_air)
            self.event("takeoff", f"at {self.altitude:g} m")
        self.upload(reason)
        self.retry(v.start_mission, done=lambda: v.telemetry.mode_role == "mission",
                   unseen=True)
        # The scenario's speed, not the autopilot's default (5 m/s on PX4, 10 on
        # ArduCopter): mission times then compare across vehicles and the simulator.
        try:
            v.set_speed(self.scenario.vehicle.speed_m_s)
        except CommandError as exc:
            self.event("speed", f"cruise speed not set: {exc}")

    def retry(self, action, done, attempts: int = COMMAND_ATTEMPTS,
              unseen: bool = False) -> None:
        """Run a command sequence again when its acknowledgement never came (a lossy
        link), unless `done()` shows it took effect anyway; a refusal is final. With
        `unseen`, also when the state it asked for did not show in time (a busy
        autopilot: PX4 SITL on a loaded machine was seen taking over 5 s for a mode)."""
        again = (CommandError, NotReachedError) if unseen else (CommandError,)
        for attempt in range(1, attempts + 1):
            try:
                action()
                return
            except again as exc:
                if done():
                    return  # the command got through; only its ACK was lost
                if getattr(exc, "result", None) is not None or attempt == attempts:
                    raise  # a refusal (a NotReachedError has no result)
                self.event("retry", f"{exc}; attempt {attempt + 1}")

    def fly(self) -> None:
        v = self.vehicle
        assert v is not None
        if self.options.rerun is not None:
            self.options.rerun.log_start(self.state)
        self.start_flying("initial" if self.state.step == 0 else "resume")
        while not self.done:
            for ev in v.poll(0.02 if self.pending else 0.05):
                if isinstance(ev, StatusText):
                    self.last_text = ev.text
                if isinstance(ev, Reached):
                    self.on_reached(ev)
                elif isinstance(ev, Rebooted):
                    self.event("reboot", f"vehicle clock went back to {ev.time_boot_ms} ms")
                    self.on_reboot()
            if self.pending:
                self.resolve()
            if self.peer_link is not None:
                self.inbox.extend(self.peer_link.receive())
            self.log_track()
            self.watch_link()
            if self.rebooted and not self.link_down:
                self.rebooted = False
                self.start_flying("after reboot")
            self.watch_progress()
            self.watch_mode()
            self.log_step()  # after any upload this round led to
        self.log_step()
        self.log_track(force=True)

    def on_reboot(self) -> None:
        """The autopilot restarted: its clock, and maybe its mission, are new."""
        self.log_track(force=True)
        self.rebooted = True
        self.boots += 1
        self.track_logged_ms = -1
        self.on_board = None
        self.pending.clear()  # their readings' times belong to the old clock
        self.tagger.forget()
        # A rebooted autopilot streams only its defaults: ask again now, not when the
        # position stream is seen stale.
        self.ask_streams()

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
        seq = t.mission_seq
        if self.last_reached is not None and self.last_reached[1] >= last.accepted:
            seq = max(seq, self.last_reached[0] + 1)  # reached events are more current
        ahead = [] if complete else last.points[max(0, seq - first):]
        left = sum(self.slot_of(p) is not None for p in ahead)
        # Only via-points ahead (a routed leg filled the window): the point they lead to
        # is in the next window, which is due now.
        vias_only = left == 0 and len(ahead) > 0
        if (0 < left <= WINDOW_REFILL or vias_only) and left < len(self.state.plan):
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
            if any(self.slot_of(p) is not None for p in passed):
                if self.refill_since is None:
                    self.refill_since = now
                if now - self.refill_since < AHEAD_GRACE_S:
                    return
            self.refill_since = None
            self.upload("next window")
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
            if at_end:
                # A finished mission stays finished (ArduPilot loiters in AUTO, PX4 holds
                # in AUTO.LOITER): fly the new one from its first point.
                self.retry(lambda: v.set_current(first), done=lambda: False)
                if t.mode == v.autopilot.mode_name("hold"):
                    self.retry(v.start_mission, done=lambda: t.mode_role == "mission",
                               unseen=True)

    def measure_passed(self, points: np.ndarray, since: float) -> None:
        """Measure the given planned points, still in the plan, that have a reading near
        them in the history (the vehicle passed them, their events lost)."""
        for p in points:
            tag = self.nearest_reading(p) if self.slot_of(p) is not None else None
            if tag is not None:
                self.event("gap", "measured a point passed unreported from the reading "
                                  "history")
                self.measure(p, tag, since)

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

    def lead_in(self, points: np.ndarray) -> np.ndarray:
        """In a survey area, the via-points (k, 2) that start a new mission from where
        the vehicle is going rather than from where it last measured: by the time a
        mission is accepted the vehicle has flown on along its old leg, and a straight
        line from there to the new first point was never checked. So the mission first
        goes to a point on that old, checked path, then round the no-fly zones to its
        first point. Outside a survey area: none."""
        t = self.vehicle.telemetry if self.vehicle is not None else None
        if self.config.forbidden is None or t is None or t.position is None \
                or not len(points) or not t.in_air:
            return np.zeros((0, 2))
        here = np.array(self.frame.from_geodetic(t.position.lat, t.position.lon),
                        dtype=float).ravel()
        # Better still, the item it is flying to: it gets there along a checked leg, and
        # if it passes it before the upload lands it comes back along one.
        board = self.uploads[-1] if self.uploads else None
        k = None if t.mission_seq is None or self.vehicle is None else \
            t.mission_seq - waypoint_seq(self.vehicle.autopilot, 0)
        if board is not None and k is not None and 0 <= k < len(board.points):
            here = np.asarray(board.points[k], dtype=float)
        return np.vstack([here, nofly.leg_vias(self.state, here, points[0])])

    def upload_fence(self) -> None:
        """A survey area goes to the vehicle as its geofence, enabled, before take-off,
        so that the autopilot keeps to the same limits if this planner fails. A fence
        the vehicle refuses stops the planner here, on the ground."""
        area = self.scenario.area
        if area is None:
            return
        v = self.vehicle
        assert v is not None
        fence = fence_of(area, self.frame)
        try:
            n = v.upload_fence(fence)
            v.enable_fence(FENCE_ACTION)
        except (MissionRejectedError, CommandError) as exc:
            raise InputError(f"the vehicle refused the survey area's fence: {exc}") from None
        self.event("fence", f"{n} fence item(s) uploaded and enabled (breach: "
                            f"{FENCE_ACTION})")

    def route_home(self) -> None:
        """In a survey area, fly round the no-fly zones to where the straight way home
        is clear (RTL flies straight): a mission of the way's via-points, flown to its
        last, before RTL. Nothing to do when the straight way home is clear already."""
        v = self.vehicle
        assert v is not None
        vias = nofly.leg_vias(self.state, self.state.position, self.home)
        if not len(vias):
            return
        items = v.waypoint_mission(self.mission_points(vias),
                                   self.scenario.vehicle.acceptance_m)
        v.update_mission(None, items)
        self.on_board = None  # not the plan's mission: a later upload sends it whole
        since = time.monotonic()
        # From its first via-point: a finished mission would otherwise stay finished.
        self.retry(lambda: v.set_current(1 if v.autopilot.home_is_item0 else 0),
                   done=lambda: False)
        self.retry(v.start_mission, done=lambda: v.telemetry.mode_role == "mission",
                   unseen=True)
        last = len(items) - 1
        speed = self.scenario.vehicle.speed_m_s
        length_m = float(np.sum(np.linalg.norm(np.diff(
            np.vstack([self.state.position, vias]), axis=0), axis=1)))
        length_m *= self.frame.metres_per_unit
        v.wait_until(lambda t: any(r.seq == last and r.received >= since
                                   for r in t.reached_history),
                     timeout=30.0 + 3.0 * length_m / speed, what="the way home round the "
                     "no-fly zones")
        self.event("route", f"flew {len(vias)} via-point(s) round the no-fly zones "
                            "before RTL")

    def finish(self) -> None:
        """Plan done: come home, land, and write the executed mission."""
        v = self.vehicle
        assert v is not None
        if v.telemetry.in_air:
            self.route_home()
            v.rtl()
            v.wait_landed()
            self.event("landed", "after RTL")
        executed = np.array(self.state.executed).reshape(-1, 2)
        items = v.waypoint_mission(self.mission_points(executed),
                                   self.scenario.vehicle.acceptance_m)
        write_plan(self.options.out / f"agent-{self.options.agent}.plan", items,
                   v.autopilot.mav_autopilot,
                   home=v.telemetry.home)
        np.save(self.options.out / f"agent-{self.options.agent}-mean.npy", self.state.mean)
