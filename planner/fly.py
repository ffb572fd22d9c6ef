"""`gpht plan`: one vehicle's planner process, flying its agent's part of Algorithm 1.

The loop: take off, upload the remaining plan as a waypoint mission and start it; then,
at each MISSION_ITEM_REACHED, take the reading there, run the agent step (the same
`planner.agent.step` the offline simulator runs) and, if the remaining plan changed,
upload it again and make its first point the current item, so the vehicle flies on
without stopping and never goes back to a point it has measured. Peers' messages are
read without waiting and given to the next step. Everything is written to the SQLite
store before the planner acts on it; a restarted planner resumes from it.

Mission numbering: each upload holds the remaining plan. A reached event names an item
of the upload that was on the vehicle when the event arrived (by receive time against
the upload's ACK), and so a planned point; that point is then found in the remaining
plan. So an event that races an upload, comes twice or late, or follows a lost one, is
never misread.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner import safe
from planner.agent import AgentConfig, AgentState, new_agent, step
from planner.errors import GphtError
from planner.peers import PeerLink
from planner.rerun_log import AgentLogger
from planner.restore import rebuild
from planner.scenario import Scenario, field_of, homes, initial_plans
from planner.sharing import Measurement, PeerMessage
from planner.store import Store
from vehicle_io.client import Vehicle
from vehicle_io.errors import CommandError, MissionRejectedError
from vehicle_io.geodesy import GeoFrame
from vehicle_io.items import waypoint_seq
from vehicle_io.mav import mavlink
from vehicle_io.missionfiles import write_plan
from vehicle_io.telemetry import DEFAULT_RATES_HZ, Reached, Rebooted

UPLOAD_ATTEMPTS = 5
COMMAND_ATTEMPTS = 5
# Error ACKs that say "try again" (the vehicle gave up on a lossy transfer), not "no".
TRANSIENT_RESULTS = (mavlink.MAV_MISSION_OPERATION_CANCELLED, mavlink.MAV_MISSION_ERROR)
LINK_TIMEOUT_S = 3.0  # no HEARTBEAT for this long: the link is down (MAVSDK uses 3 s)
AHEAD_GRACE_S = 1.0  # how long the vehicle must be seen past our next point to act
FRESH_MS = 50  # a reading and a position this close in vehicle time were taken together
NEAR_M = 2.0  # a reading this close to the reached waypoint was taken there
WINDOW_REFILL = 4  # top the mission up when this many planned points are left on board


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


def plausible(value: float, bounds: tuple[float, float] | None) -> bool:
    """A finite reading, and not far outside the field's stated bounds (more than one
    bounds' width beyond them): anything else is a sensor fault, not the field."""
    if not math.isfinite(value):
        return False
    if bounds is None:
        return True
    lo, hi = bounds
    return lo - (hi - lo) <= value <= hi + (hi - lo)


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


@dataclass
class Upload:
    """A mission that is (or was) on the vehicle: when it was accepted and what it holds."""

    accepted: float
    points: np.ndarray  # its waypoints in domain units

    @property
    def count(self) -> int:
        return len(self.points)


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
    rebooted: bool = False
    last_reached: tuple[int, float] | None = None  # (seq, receive time) of the newest
    plan_version: int = 0  # the stored plan version the state's plan is

    def __post_init__(self) -> None:
        s, o = self.scenario, self.options
        if not 1 <= o.agent <= s.scenario["agents"]:
            raise GphtError(f"--agent: must be 1..{s.scenario['agents']}, got {o.agent}")
        o.out.mkdir(parents=True, exist_ok=True)
        self.frame = GeoFrame.from_scenario(s)
        self.config = AgentConfig.from_scenario(s, o.agent)
        self.altitude = s.world["altitude_m"]
        self.virtual_field = field_of(s) if s.vehicle["sensor"] == "virtual" else None
        self.store = Store(o.out / f"agent-{o.agent}.sqlite")
        self.store.set_meta(agent=o.agent, run_id=o.run_id, connect=o.connect,
                            config=str(s.path) if s.path else None, status="starting")
        plan0 = initial_plans(s)[o.agent - 1]
        home0 = homes(s)[o.agent - 1]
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
        alt = min(self.altitude, self.scenario.world["max_altitude_m"])
        return self.frame.waypoints(pts, alt)

    # --- the mission ---------------------------------------------------------------------
    def upload(self, reason: str, since: float | None = None) -> None:
        """Upload the remaining plan and make its first waypoint current.

        Only MISSION_ACK(ACCEPTED) counts. A transfer that times out leaves the outcome in
        doubt (the vehicle may hold the mission and its ACK got lost), so the planner
        downloads the mission and compares; if that fails too it uploads again, up to
        UPLOAD_ATTEMPTS times. An error ACK (the vehicle refuses the mission) is final."""
        v = self.vehicle
        assert v is not None
        # The route's via-points (method `safe`) come first; they are flown, not measured:
        # a reached via-point is not in the plan, so `on_reached` passes it by.
        points, _ = safe.mission(self.state)
        window = self.scenario.vehicle["mission_window"]
        if window:
            # A window of the plan, topped up as the vehicle flies it (`watch_progress`):
            # an upload costs a round trip per item, which on a slow or lossy link is
            # what delays a relocation reaching the vehicle.
            points = points[:window]
        items = v.waypoint_mission(self.mission_points(points),
                                   self.scenario.vehicle["acceptance_m"])
        record = lambda outcome, latency=None: self.store.add_upload(  # noqa: E731
            self.plan_version, self.state.step, len(items), outcome, latency)
        for attempt in range(1, UPLOAD_ATTEMPTS + 1):
            try:
                v.upload_mission(items)
                outcome = "accepted"
                break
            except MissionRejectedError as exc:
                if exc.result not in TRANSIENT_RESULTS or attempt == UPLOAD_ATTEMPTS:
                    record(f"failed: {exc}")
                    raise
                record(f"retry {attempt}: {exc}")
            except GphtError as exc:
                if self.holds(items):
                    outcome = "verified"
                    break
                record(f"retry {attempt}: {exc}")
                if attempt == UPLOAD_ATTEMPTS:
                    raise GphtError(f"mission upload failed {attempt} times: {exc}") from None
        accepted = time.monotonic()
        latency = None if since is None else (accepted - since) * 1e3
        self.uploads.append(Upload(accepted, points.copy()))
        record(outcome, latency)
        if latency is not None:
            self.latencies_ms.append(latency)
        self.set_current_first()
        self.event("upload", f"{reason}: {len(points)} waypoints for {len(self.state.plan)} "
                             f"planned points from measurement {self.state.step}, {outcome}"
                             + ("" if latency is None else f", {latency:.1f} ms"))

    def holds(self, items: list) -> bool:
        """Whether the vehicle's mission is `items` (ArduPilot reports its own home as
        item 0, so that one is not compared)."""
        assert self.vehicle is not None
        try:
            got = self.vehicle.download_mission()
        except GphtError:
            return False
        skip = 1 if self.vehicle.autopilot.home_is_item0 else 0
        return len(got) == len(items) and got[skip:] == list(items[skip:])

    def set_current_first(self) -> None:
        """Make the first waypoint current; on a lossy link the command may be lost, and
        then `watch_progress` notices the vehicle heading elsewhere and uploads again."""
        v = self.vehicle
        assert v is not None
        try:
            v.set_current(waypoint_seq(v.autopilot, 0))
        except GphtError as exc:
            self.event("set-current", f"not confirmed: {exc}")

    def waypoint_of(self, ev: Reached) -> np.ndarray | None:
        """The planned point of the mission item a reached event names, in the upload
        that was on the vehicle when the event arrived; None for home or no such item."""
        assert self.vehicle is not None
        mission = None
        for u in self.uploads:
            if u.accepted <= ev.received:
                mission = u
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

    def observe(self, ev: Reached, planned: np.ndarray) -> tuple[float, float, float] | None:
        """(x, y, value) of the reading taken at a reached item, or None if it was lost.

        The stub (like a sensor-carrying autopilot) sends the position and the reading,
        stamped with the same vehicle time, at the moment it reaches an item, then
        MISSION_ITEM_REACHED. On a lossy link either may be lost, and the newest ones
        received are then streamed ones from elsewhere. So a reading counts only with a
        position taken with it (within FRESH_MS of vehicle time) that lies at the
        reached waypoint (within NEAR_M, or three acceptance radii); else the point
        stays in the plan to be flown again. (With the virtual sensor the field is
        sampled at the planned point.)"""
        if self.virtual_field is not None:
            x, y = float(planned[0]), float(planned[1])
            return x, y, float(self.virtual_field(np.array([x, y])))
        r, p = ev.reading, ev.position
        if r is None or p is None or abs(p.time_boot_ms - r.time_boot_ms) > FRESH_MS:
            return None
        x, y = (float(c) for c in self.frame.from_geodetic(p.lat, p.lon))
        near = max(NEAR_M, 3 * self.scenario.vehicle["acceptance_m"])
        if np.hypot(x - planned[0], y - planned[1]) * self.frame.metres_per_unit > near:
            return None
        return x, y, r.value

    def on_reached(self, ev: Reached) -> None:
        """A measurement point reached: read, step, and upload if the plan changed.
        (Every reached item, via-points included, also tells `watch_progress` where the
        vehicle is in its mission.)

        Events are matched to plan points, not to positions in the plan, so an event
        that arrives late, twice, or after a lost one is never misread: a point no
        longer in the plan was measured (or moved) already and is ignored; a point
        further down the plan means the ones before it were passed unseen (their
        events lost): it is measured now, and the ones passed stay in the plan until
        `watch_progress` sends the vehicle back for them."""
        self.last_reached = (ev.seq, ev.received)
        planned = self.waypoint_of(ev)
        slot = None if planned is None else self.slot_of(planned)
        if slot is None:
            return
        st = self.state
        seen = self.observe(ev, planned)
        if seen is None:
            # Fly it again later: to the end of the plan, after what the vehicle is
            # flying now, so the mission on board still matches the plan's order.
            self.event("no-reading", "reading lost at a reached point; flown again later")
            st.plan = st.plan[[*range(slot), *range(slot + 1, len(st.plan)), slot]]
            self.save_plan("reading lost")
            return
        if slot > 0:
            self.event("gap", f"reached a point {slot} ahead of the next; the {slot} "
                              "passed unseen stay in the plan")
            st.plan = st.plan[[slot, *range(slot), *range(slot + 1, len(st.plan))]]
            self.save_plan("reached out of order")
        x, y, value = seen
        if not plausible(value, self.scenario.field["bounds"]):
            self.event("bad-reading", f"reading {value} at measurement {st.step} "
                                      "kept out of the GP")
            value = math.nan
        m = Measurement(self.config.agent, st.step, x, y, value)
        clock = ev.reading or ev.position
        sim_time = clock.time_boot_ms / 1000.0 if clock else 0.0
        lat, lon, _ = self.frame.to_geodetic(x, y)
        self.store.add_measurement(m, st.step, float(lat), float(lon), sim_time)
        self.take_step(m, ev.received, sim_time)

    def take_step(self, m: Measurement, since: float, sim_time: float) -> None:
        st = self.state
        known_before = set(st.known)
        prior_before = st.prior_version
        inbox, self.inbox = self.inbox, []
        result = step(st, np.array([m.x, m.y]), m.value, inbox)
        for key, pm in st.known.items():  # peers' measurements, in conditioning order
            if key not in known_before and pm.origin != st.config.agent:
                self.store.add_measurement(pm, result.step)
        if st.prior_version != prior_before:
            self.store.add_prior(st.prior_grid, result.step)
        if result.peers:
            self.event("peers", f"met {', '.join(map(str, result.peers))}")
        if result.reordered:
            self.event("reorder", f"visiting order of {len(st.plan)} points shortened")
        if result.route:
            self.event("route", f"leg to the next point routed round the unsafe set by "
                                f"{result.route} via-points")
        if self.peer_link is not None:
            self.peer_link.send(result.outbox)
        if result.plan_changed:
            self.save_plan(f"relocated {result.moved}")
        if self.options.rerun is not None:
            # Written in batches (see planner.rerun_log); the store keeps every step.
            self.options.rerun.log_step(st, result, sim_time, self.metrics())
        if result.plan_changed and not self.done:
            self.upload(f"relocated {result.moved}", since)

    def metrics(self) -> dict[str, float]:
        lat = self.latencies_ms
        return {"uploads": float(len(self.uploads)),
                "latency_ms": float(lat[-1]) if lat else math.nan}

    # --- the process ---------------------------------------------------------------------
    def run(self) -> int:
        s, o = self.scenario, self.options
        self.peer_link = PeerLink(o.listen, list(o.peers), o.peer_key) if o.listen else None
        try:
            self.vehicle = Vehicle.connect(
                o.connect, target_system=o.system_id or o.agent, timeout=o.heartbeat_timeout,
                sensor_name=s.vehicle["sensor_name"] if self.virtual_field is None else None,
                signing_key=o.signing_key)
            self.store.set_meta(status="flying", autopilot=self.vehicle.autopilot.name)
            if not self.done:
                self.fly()
            self.finish()
            self.store.set_meta(status="done")
            return 0
        except GphtError as exc:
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
            self.retry(lambda: v.takeoff(self.altitude), done=lambda: v.telemetry.in_air)
            self.event("takeoff", f"at {self.altitude:g} m")
        self.upload(reason)
        self.retry(v.start_mission, done=lambda: v.telemetry.mode_role == "mission")

    def retry(self, action, done, attempts: int = COMMAND_ATTEMPTS) -> None:
        """Run a command sequence again when its acknowledgement never came (a lossy
        link), unless `done()` shows it took effect anyway; a refusal is final."""
        for attempt in range(1, attempts + 1):
            try:
                action()
                return
            except CommandError as exc:
                if done():
                    return  # the command got through; only its ACK was lost
                if exc.result is not None or attempt == attempts:
                    raise
                self.event("retry", f"{exc}; attempt {attempt + 1}")

    def fly(self) -> None:
        v = self.vehicle
        assert v is not None
        if self.options.rerun is not None:
            self.options.rerun.log_start(self.state)
        self.start_flying("initial" if self.state.step == 0 else "resume")
        while not self.done:
            for ev in v.poll(0.05):
                if isinstance(ev, Reached):
                    self.on_reached(ev)
                elif isinstance(ev, Rebooted):
                    self.event("reboot", f"vehicle clock went back to {ev.time_boot_ms} ms")
                    self.rebooted = True
            if self.peer_link is not None:
                self.inbox.extend(self.peer_link.receive())
            self.watch_link()
            if self.rebooted and not self.link_down:
                self.rebooted = False
                self.start_flying("after reboot")
            self.watch_progress()

    def watch_link(self) -> None:
        """Notice a silent link, and when it is back ask for the telemetry streams again
        (a vehicle that rebooted or a link that was re-established has forgotten them)."""
        v = self.vehicle
        assert v is not None
        age = v.telemetry.heartbeat_age()
        if not self.link_down and age > LINK_TIMEOUT_S:
            self.link_down = time.monotonic() - age
            self.event("link", f"no heartbeat for {age:.1f} s")
        elif self.link_down and age < LINK_TIMEOUT_S:
            self.event("link", f"back after {time.monotonic() - self.link_down:.1f} s")
            self.link_down = None
            try:
                v.request_rates(DEFAULT_RATES_HZ)
            except GphtError as exc:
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
        if 0 < left <= WINDOW_REFILL and left < len(self.state.plan):
            self.upload("next window")
            return
        if left:
            self.ahead_since = None
            return
        now = time.monotonic()
        if self.ahead_since is None:
            self.ahead_since = now
        elif now - self.ahead_since > AHEAD_GRACE_S:
            self.ahead_since = None
            self.event("gap", f"vehicle at item {t.mission_seq}"
                              f"{' (complete)' if complete else ''} with "
                              f"{len(self.state.plan)} points unmeasured; flying back")
            self.upload("catch up")

    def finish(self) -> None:
        """Plan done: come home, land, and write the executed mission."""
        v = self.vehicle
        assert v is not None
        if v.telemetry.in_air:
            v.rtl()
            v.wait_landed()
            self.event("landed", "after RTL")
        executed = np.array(self.state.executed).reshape(-1, 2)
        items = v.waypoint_mission(self.mission_points(executed),
                                   self.scenario.vehicle["acceptance_m"])
        write_plan(self.options.out / f"agent-{self.options.agent}.plan", items,
                   v.autopilot.mav_autopilot,
                   home=v.telemetry.home)
        np.save(self.options.out / f"agent-{self.options.agent}-mean.npy", self.state.mean)
